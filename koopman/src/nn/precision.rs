//! The precision a layer's products run at.

use serde::{Deserialize, Serialize};

use crate::error::KoopmanError;

/// The precision of the training step's matrix products.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Precision {
    /// f32 operands and sums.
    #[default]
    F32,
    /// Operands of the encoder's and decoder's products and of the Koopman operator's weight
    /// gradient rounded to bf16 (round to nearest even), products summed in f32
    /// ([`crate::bf16`]), for the products whose sizes make bf16 pay on this machine
    /// ([`crate::bf16::pays`]; the others stay f32); the Koopman rollout (its forward products
    /// and input gradients), the changes of basis, activations, losses, gradients' sums, Adam,
    /// the master weights, validation and evaluation stay f32.
    Bf16,
}

impl Precision {
    pub const ALL: [Precision; 2] = [Precision::F32, Precision::Bf16];

    pub fn name(self) -> &'static str {
        match self {
            Precision::F32 => "f32",
            Precision::Bf16 => "bf16",
        }
    }

    pub fn parse(name: &str) -> Option<Precision> {
        Precision::ALL.into_iter().find(|p| p.name() == name)
    }

    /// Whether this machine can train at this precision: a clear error when it cannot.
    pub fn check(self) -> Result<(), KoopmanError> {
        match self {
            Precision::F32 => Ok(()),
            Precision::Bf16 => {
                crate::bf16::isa().map(|_| ()).map_err(|e| KoopmanError::config("training.precision", e.to_string()))
            }
        }
    }
}

impl std::fmt::Display for Precision {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}
