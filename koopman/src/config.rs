//! Configuration of a run: the system (dataset), the model and the training. A [`RunConfig`]
//! fully determines a run's numbers on one machine.
//!
//! The hyper-parameters are the job's own words ([`ModelSpec`], [`TrainingSpec`] and the
//! choices in them, from `dha-vocab`), taken as they are: this module adds only what a run needs
//! beyond them (the sizes resolved for a state dimension, the initialisation, the seed and the
//! threads).

pub use dha_vocab::{Activation, ModelKind, ModelSpec, Precision, TrainingSpec};

use crate::data::linear::LinearConfig;
use crate::data::mini_cheetah::MiniCheetahConfig;
use crate::data::trajectories::{Recorded, TrainSelection, TrajectoriesConfig};
use crate::error::KoopmanError;
use crate::model::{Hidden, InitScheme, Model, ModelShape};
use crate::nn::IsoLayout;
use crate::real::Real;
use crate::symmetry::StateSymmetry;

/// The shape a model is built with: its kind and sizes, resolved from a job's
/// [`ModelSpec`] and the state's dimension ([`ModelConfig::of`]), and how it starts.
#[derive(Clone, Debug, PartialEq)]
pub struct ModelConfig {
    pub kind: ModelKind,
    /// `|Z|` for the DAE; the eDAE uses `ceil(|Z| / |X|)` copies of the state representation.
    pub latent_dim: usize,
    /// Hidden width for the DAE; the eDAE uses `floor(hidden / |G|)` copies of the regular
    /// representation.
    pub hidden: usize,
    /// Linear maps per encoder and per decoder (`layers - 1` hidden layers and a head).
    pub layers: usize,
    pub activation: Activation,
    /// How the encoder and decoder start.
    pub init: InitScheme,
}

impl ModelConfig {
    /// The model a job's `spec` names for states of `state_dim` dimensions: `|Z| = ceil(ratio
    /// |X|)` and the hidden width raised to the next power of two below `|Z|` (SPEC 7,
    /// [`ModelSpec::latent_dim`], [`ModelSpec::effective_hidden`]), started as the paper's code
    /// starts it.
    pub fn of(spec: &ModelSpec, state_dim: usize) -> ModelConfig {
        ModelConfig {
            kind: spec.kind,
            latent_dim: spec.latent_dim(state_dim),
            hidden: spec.effective_hidden(state_dim),
            layers: spec.layers,
            activation: spec.activation,
            init: InitScheme::PAPER,
        }
    }
}

/// How a model is trained: the job's training hyper-parameters as the job names them, the
/// weight of the loss's latent term, the seed and the threads.
#[derive(Clone, Debug, PartialEq)]
pub struct TrainConfig {
    pub hyper: TrainingSpec,
    /// Weight `w` of the latent prediction loss (a job's `model.latent_weight`).
    pub latent_weight: f64,
    /// Seed of the initialisation, the mini-batch order and the augmentation draws.
    pub seed: u64,
    /// Threads for the matrix products (1: sequential). No number depends on it.
    pub threads: usize,
    /// Threads the caller may lend the run beyond `threads` while it trains (none by default).
    /// No number depends on them either.
    pub extra_threads: crate::par::ExtraThreads,
    /// Where to stop before the epochs are done (a trial of a model search); none: run to the
    /// end. Not part of what the run computes: a run stopped at a check and resumed from its
    /// checkpoint there repeats the uninterrupted run bit for bit.
    pub stop: Option<StopAt>,
}

/// A stop at a validation check, counted from the run's first.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct StopAt {
    /// Stop right after this many validation checks (unless early stopping or the last epoch
    /// ends the run there anyway: then it ends as usual).
    pub checks: u32,
    /// Save a checkpoint at the stop and end with [`crate::KoopmanError::Paused`] (the run is to
    /// be continued); otherwise end as early stopping does (the best check so far is the
    /// run's model).
    pub pause: bool,
}

#[derive(Clone, Debug, PartialEq)]
pub enum SystemConfig {
    Linear(LinearConfig),
    MiniCheetah(MiniCheetahConfig),
    /// Recorded trajectories in a dataset directory.
    Trajectories(TrajectoriesConfig),
    /// Recorded trajectories already in memory (a dataset a caller handed over as arrays, or
    /// read once for several runs).
    Recorded(RecordedConfig),
}

/// A run on a recorded dataset in memory: its model group and training trajectories, as
/// [`TrajectoriesConfig`] chooses them for a directory.
#[derive(Clone, Debug)]
pub struct RecordedConfig {
    pub data: std::sync::Arc<Recorded>,
    pub group: Option<String>,
    pub train: TrainSelection,
}

impl PartialEq for RecordedConfig {
    /// The same data (the same allocation), group and selection.
    fn eq(&self, other: &RecordedConfig) -> bool {
        std::sync::Arc::ptr_eq(&self.data, &other.data) && self.group == other.group && self.train == other.train
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct RunConfig {
    pub system: SystemConfig,
    pub model: ModelConfig,
    pub train: TrainConfig,
}

impl TrainConfig {
    /// The training of a job: its `training` section, the latent weight of its `model`
    /// section, its seed.
    pub fn of(model: &ModelSpec, training: &TrainingSpec, seed: u64, threads: usize) -> TrainConfig {
        TrainConfig {
            hyper: training.clone(),
            latent_weight: model.latent_weight,
            seed,
            threads,
            extra_threads: Default::default(),
            stop: None,
        }
    }

    /// The parallelism of the matrix products.
    pub fn par(&self) -> faer::Par {
        crate::par::parallelism(self.threads)
    }
}

/// Builds the model of `config` for states acted on by `symmetry` (in dataset coordinates; the
/// eDAE reads them in the model coordinates of [`StateSymmetry::to_model`]).
pub fn build_model<T: Real>(config: &ModelConfig, symmetry: &StateSymmetry) -> Result<Model<T>, KoopmanError> {
    let state_dim = symmetry.representation().dim();
    if config.latent_dim == 0 {
        return Err(KoopmanError::config("model.latent_ratio", "gives an empty latent space"));
    }
    if config.layers < 2 {
        return Err(KoopmanError::config("model.layers", format!("must be at least 2, got {}", config.layers)));
    }
    let shape = match config.kind {
        ModelKind::Dae | ModelKind::DaeAug => ModelShape {
            state: IsoLayout::plain(state_dim),
            latent: IsoLayout::plain(config.latent_dim),
            hidden: Hidden::Plain(config.hidden),
            layers: config.layers,
            activation: config.activation,
            init: config.init,
        },
        ModelKind::Edae => {
            let order = symmetry.order();
            let copies = config.hidden / order;
            if copies == 0 {
                return Err(KoopmanError::config(
                    "model.hidden",
                    format!(
                        "{} is smaller than |G| = {order}: no copy of the regular representation fits",
                        config.hidden
                    ),
                ));
            }
            let latent_copies = config.latent_dim.div_ceil(state_dim);
            ModelShape {
                state: symmetry.state_layout().clone(),
                latent: symmetry.state_layout().repeated(latent_copies),
                hidden: Hidden::Regular {
                    layout: symmetry.regular_layout(copies),
                    basis: std::sync::Arc::new(symmetry.regular_basis(copies)),
                },
                layers: config.layers,
                activation: config.activation,
                init: config.init,
            }
        }
    };
    Ok(Model::new(&shape))
}
