//! The crate's error type. [`KoopmanError::retry`] says whether running the same work again
//! could end otherwise: only on another machine ([`KoopmanError::Unsupported`]), or after
//! starting over ([`KoopmanError::Checkpoint`]); everything else fails the same way every time
//! (a run is a function of its configuration), and [`KoopmanError::Cancelled`] is a request,
//! not a failure.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum KoopmanError {
    /// A data file is missing or malformed.
    #[error("{}: {message}", path.display())]
    Data { path: PathBuf, message: String },
    /// A configuration value that cannot be run (the field is named as in the job spec).
    #[error("{field}: {message}")]
    Config { field: String, message: String },
    /// A configuration value this machine cannot run and another may: bf16 products on a CPU
    /// with neither AMX nor AVX-512 BF16 (the field is named as in the job spec).
    #[error("{field}: {message}")]
    Unsupported { field: &'static str, message: String },
    /// A training state to resume from that does not fit the run (another model's sizes,
    /// another data's windows): the run can start over without it.
    #[error("checkpoint: {0}")]
    Checkpoint(String),
    /// The training loss became NaN or infinite.
    #[error("training diverged at epoch {epoch}: {what} is {value}")]
    Diverged { epoch: u32, what: &'static str, value: f64 },
    /// The caller asked to stop.
    #[error("cancelled")]
    Cancelled,
    /// The run stopped where [`crate::config::StopAt`] asked it to pause, after saving its
    /// checkpoint there: not a failure, and continued by resuming from that checkpoint.
    #[error("paused at validation check {checks} (epoch {epoch})")]
    Paused { checks: u32, epoch: u32 },
    /// The group-theoretic set-up failed.
    #[error("symmetry: {0}")]
    Symmetry(#[from] dha_harmonics::HarmonicsError),
    /// A numerical routine failed (e.g. the eigen-solver did not converge).
    #[error("numerics: {0}")]
    Numerics(String),
}

/// Whether doing the same work again could succeed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Retry {
    /// It fails the same way wherever and whenever it runs.
    Never,
    /// Another machine may run it (this one lacks an instruction set).
    Elsewhere,
    /// The same run without its checkpoint (from epoch 0).
    WithoutCheckpoint,
    /// Not a failure: the caller stopped it, and may run it again.
    Stopped,
}

impl KoopmanError {
    pub fn config(field: &str, message: impl Into<String>) -> KoopmanError {
        KoopmanError::Config { field: field.to_owned(), message: message.into() }
    }

    pub fn data(path: impl Into<PathBuf>, message: impl Into<String>) -> KoopmanError {
        KoopmanError::Data { path: path.into(), message: message.into() }
    }

    /// Whether running the same work again could end otherwise.
    pub fn retry(&self) -> Retry {
        match self {
            KoopmanError::Unsupported { .. } => Retry::Elsewhere,
            KoopmanError::Checkpoint(_) => Retry::WithoutCheckpoint,
            KoopmanError::Cancelled | KoopmanError::Paused { .. } => Retry::Stopped,
            KoopmanError::Data { .. }
            | KoopmanError::Config { .. }
            | KoopmanError::Diverged { .. }
            | KoopmanError::Symmetry(_)
            | KoopmanError::Numerics(_) => Retry::Never,
        }
    }
}
