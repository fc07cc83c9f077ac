//! Configuration of a run: the system (dataset), the model and the training. A [`RunConfig`]
//! fully determines a run's numbers on one machine and thread count.

use serde::{Deserialize, Serialize};

use crate::data::linear::LinearConfig;
use crate::data::mini_cheetah::MiniCheetahConfig;
use crate::data::trajectories::TrajectoriesConfig;
use crate::error::KoopmanError;
use crate::model::{Hidden, InitScheme, Model, ModelShape};
pub use crate::nn::Precision;
use crate::nn::{Activation, IsoLayout};
use crate::real::Real;
use crate::symmetry::StateSymmetry;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ModelKind {
    /// Dynamics autoencoder without symmetry.
    Dae,
    /// DAE trained with one uniformly drawn group element applied to every state of each
    /// mini-batch.
    DaeAug,
    /// Equivariant DAE.
    Edae,
}

/// The architecture.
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
    /// Weight `w` of the latent prediction loss.
    pub latent_weight: f64,
    /// How the encoder and decoder start.
    pub init: InitScheme,
}

/// The optimisation.
#[derive(Clone, Debug, PartialEq)]
pub struct TrainConfig {
    pub epochs: u32,
    pub batch_size: usize,
    pub lr: f64,
    /// Horizon `H` of the training windows.
    pub horizon: usize,
    /// Horizon of the validation windows.
    pub eval_horizon: usize,
    /// Horizon of the test windows.
    pub test_horizon: usize,
    /// Early-stopping patience in validation checks.
    pub patience: u32,
    /// Epochs between validation checks.
    pub val_every: u32,
    /// Seed of the initialisation, the mini-batch order and the augmentation draws.
    pub seed: u64,
    /// Threads for the matrix products (1: sequential).
    pub threads: usize,
    /// Precision of the training step's products.
    pub precision: Precision,
}

#[derive(Clone, Debug, PartialEq)]
pub enum SystemConfig {
    Linear(LinearConfig),
    MiniCheetah(MiniCheetahConfig),
    Trajectories(TrajectoriesConfig),
}

#[derive(Clone, Debug, PartialEq)]
pub struct RunConfig {
    pub system: SystemConfig,
    pub model: ModelConfig,
    pub train: TrainConfig,
}

impl TrainConfig {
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
