//! The vocabulary of a job: the words the wire types (`dha-proto`) and the trainer
//! (`dha-koopman`) both speak, defined once.
//!
//! - [`ModelKind`], [`Activation`], [`Precision`]: the choices a job names.
//! - [`ModelSpec`], [`TrainingSpec`]: the model's and the training's hyper-parameters, with the
//!   loss weight, as a job file and the wire carry them. The trainer takes them as they are, so a
//!   new hyper-parameter is a field here (and its default and validation where jobs are resolved,
//!   `dha_proto::job`), not a copy in every layer.
//! - [`sizes`]: the training step's and the evaluation's fixed sizes, which the trainer
//!   allocates by and the memory estimate counts by.
//!
//! Serde types and arithmetic only: no I/O, no wire format (the canonical form of a job and its
//! `config_hash` are `dha-proto`'s; the field order of these types is part of that form, so
//! reordering, renaming or retyping a field changes every job's identity and the pinned-hash
//! test of `dha-proto` fails).

use serde::{Deserialize, Serialize};

pub mod sizes;

/// The three models of the paper.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ModelKind {
    /// Dynamics autoencoder, no symmetry.
    Dae,
    /// The DAE trained with one uniformly drawn group element applied to every state of each
    /// mini-batch.
    DaeAug,
    /// Equivariant DAE.
    Edae,
}

impl ModelKind {
    pub const ALL: [ModelKind; 3] = [ModelKind::Dae, ModelKind::DaeAug, ModelKind::Edae];

    /// The name job files use: `dae`, `dae_aug`, `edae`.
    pub fn as_str(self) -> &'static str {
        match self {
            ModelKind::Dae => "dae",
            ModelKind::DaeAug => "dae_aug",
            ModelKind::Edae => "edae",
        }
    }

    pub fn parse(name: &str) -> Option<ModelKind> {
        ModelKind::ALL.into_iter().find(|k| k.as_str() == name)
    }
}

/// The pointwise activation of the hidden layers (its math is `dha-koopman`'s `nn::act`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Activation {
    /// `x` for `x > 0`, `exp(x) - 1` otherwise.
    Elu,
    /// `max(x, 0)`.
    Relu,
}

impl Activation {
    pub const ALL: [Activation; 2] = [Activation::Elu, Activation::Relu];

    pub fn as_str(self) -> &'static str {
        match self {
            Activation::Elu => "elu",
            Activation::Relu => "relu",
        }
    }

    pub fn parse(name: &str) -> Option<Activation> {
        Activation::ALL.into_iter().find(|a| a.as_str() == name)
    }
}

/// The precision of the training step's matrix products.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Precision {
    /// f32 operands and sums everywhere (the default).
    #[default]
    F32,
    /// Operands of the encoder's and decoder's products and of the Koopman operator's weight
    /// gradient rounded to bf16 (round to nearest even), products summed in f32, on AMX tiles or
    /// AVX-512 BF16, for the products whose sizes make bf16 pay on the machine's instruction set
    /// (`dha_koopman::bf16::pays`; the others stay f32). The Koopman rollout (its forward
    /// products and input gradients), the changes of basis, activations, losses, gradients'
    /// sums, Adam, the master weights, validation and evaluation stay f32.
    Bf16,
}

impl Precision {
    pub const ALL: [Precision; 2] = [Precision::F32, Precision::Bf16];

    pub fn as_str(self) -> &'static str {
        match self {
            Precision::F32 => "f32",
            Precision::Bf16 => "bf16",
        }
    }

    pub fn parse(name: &str) -> Option<Precision> {
        Precision::ALL.into_iter().find(|p| p.as_str() == name)
    }

    /// Whether this is the default (`f32`): left out of a spec's serialised form, so jobs
    /// written before the field existed keep their identity (`config_hash`).
    pub fn is_default(&self) -> bool {
        *self == Precision::F32
    }
}

impl std::fmt::Display for Precision {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The model's hyper-parameters, as a job names them. The sizes a model is built with follow
/// from these and the state's dimension ([`ModelSpec::latent_dim`],
/// [`ModelSpec::effective_hidden`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelSpec {
    pub kind: ModelKind,
    /// |Z| = ceil(latent_ratio |X|).
    pub latent_ratio: f64,
    /// Hidden width before the power-of-two rule (raised to the next power of two when |Z| is
    /// larger). The eDAE uses floor(hidden / |G|) copies of the regular representation.
    pub hidden: usize,
    /// Linear maps of the encoder and of the decoder: layers - 1 hidden layers, then a linear
    /// head.
    pub layers: usize,
    pub activation: Activation,
    /// Weight w of the latent prediction loss (the loss's third term is w gamma times the mean
    /// latent error, gamma = sqrt(|Z| / |X|)).
    pub latent_weight: f64,
}

impl ModelSpec {
    /// |Z| = ceil(latent_ratio |X|) (at least 1).
    pub fn latent_dim(&self, state_dim: usize) -> usize {
        (self.latent_ratio * state_dim as f64 - 1e-9).ceil().max(1.0) as usize
    }

    /// The hidden width actually used: `hidden`, raised to the next power of two when |Z|
    /// exceeds it (|Z| = 150 with hidden 128 gives 256), as the paper's code does.
    pub fn effective_hidden(&self, state_dim: usize) -> usize {
        let latent = self.latent_dim(state_dim);
        if latent > self.hidden { latent.next_power_of_two() } else { self.hidden }
    }
}

/// The training's hyper-parameters, as a job names them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainingSpec {
    pub epochs: u32,
    pub batch_size: usize,
    pub lr: f64,
    /// Prediction horizon H of the training windows (H + 1 states).
    pub horizon: usize,
    /// Horizon of the validation windows.
    pub eval_horizon: usize,
    /// Horizon of the test windows.
    pub test_horizon: usize,
    /// Early-stopping patience, counted in validation checks.
    pub patience: u32,
    /// Epochs between validation checks.
    pub val_every: u32,
    /// Precision of the training step's products (omitted when `f32`).
    #[serde(default, skip_serializing_if = "Precision::is_default")]
    pub precision: Precision,
    /// Precision of the validation pass's products, which early stopping reads (omitted when
    /// `f32`). The test pass is always f32.
    #[serde(default, skip_serializing_if = "Precision::is_default")]
    pub validation_precision: Precision,
    /// A checkpoint every this many epochs (a worker's `--checkpoint-secs` sets the least time
    /// between two); 0 turns checkpoints off; absent: every 10. Operational: it changes no
    /// number, so it is not part of a job's identity (`config_hash`) and the trainer never reads
    /// it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub checkpoint_every: Option<u32>,
}

impl TrainingSpec {
    /// Epochs between checkpoints (0: none).
    pub fn checkpoint_every(&self) -> u32 {
        self.checkpoint_every.unwrap_or(10)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_through_serde_and_parse() {
        for k in ModelKind::ALL {
            assert_eq!(serde_json::to_string(&k).unwrap(), format!("\"{}\"", k.as_str()));
            assert_eq!(ModelKind::parse(k.as_str()), Some(k));
        }
        for a in Activation::ALL {
            assert_eq!(serde_json::to_string(&a).unwrap(), format!("\"{}\"", a.as_str()));
            assert_eq!(Activation::parse(a.as_str()), Some(a));
        }
        for p in Precision::ALL {
            assert_eq!(serde_json::to_string(&p).unwrap(), format!("\"{}\"", p.as_str()));
            assert_eq!(Precision::parse(p.as_str()), Some(p));
        }
        assert_eq!(ModelKind::parse("DAE"), None);
    }

    #[test]
    fn sizes_follow_the_papers_rules() {
        let spec = ModelSpec {
            kind: ModelKind::Edae,
            latent_ratio: 3.0,
            hidden: 128,
            layers: 5,
            activation: Activation::Elu,
            latent_weight: 0.1,
        };
        assert_eq!(spec.latent_dim(50), 150);
        assert_eq!(spec.effective_hidden(50), 256);
        assert_eq!(spec.latent_dim(30), 90);
        assert_eq!(spec.effective_hidden(30), 128);
        // ceil, robust to the ratio's rounding: 1.1 * 10 is 11.000000000000002.
        assert_eq!(ModelSpec { latent_ratio: 1.1, ..spec.clone() }.latent_dim(10), 11);
        assert_eq!(ModelSpec { latent_ratio: 0.01, ..spec }.latent_dim(10), 1);
    }
}
