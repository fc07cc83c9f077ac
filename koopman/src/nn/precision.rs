//! The precision a layer's products run at: the job's [`Precision`], and whether this machine
//! can train at it.

pub use dha_vocab::Precision;

use crate::error::KoopmanError;

/// Whether this machine can train at `precision`: a clear error when it cannot (bf16 products
/// need AMX or AVX-512 BF16; [`KoopmanError::Unsupported`], which another machine may not be).
pub fn check(precision: Precision) -> Result<(), KoopmanError> {
    match precision {
        Precision::F32 => Ok(()),
        Precision::Bf16 => crate::bf16::isa()
            .map(|_| ())
            .map_err(|e| KoopmanError::Unsupported { field: "training.precision", message: e.to_string() }),
    }
}

/// `e`, naming `field` if it is [`check`]'s error: for a precision set by another field than
/// `training.precision` (`training.validation_precision`).
pub(crate) fn naming(field: &'static str) -> impl FnOnce(KoopmanError) -> KoopmanError {
    move |e| match e {
        KoopmanError::Unsupported { message, .. } => KoopmanError::Unsupported { field, message },
        e => e,
    }
}
