//! What a finished job reports, and the metric points it streams while it runs.
//!
//! Since protocol version 1.

use serde::{Deserialize, Serialize};

/// One streamed measurement, keyed by (job, attempt, step, name) once stored.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MetricPoint {
    /// Epoch (training metrics) or point index (no-op jobs).
    pub step: u64,
    /// `train_loss`, `val_loss`, ...
    pub name: String,
    pub value: f64,
}

/// A Koopman eigenvalue and the isotypic subspace whose block of K it belongs to (`"all"` for
/// a model without symmetry).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Eigenvalue {
    pub re: f64,
    pub im: f64,
    pub isotypic: String,
}

/// Test error of one observable of a structured state, in the observable's original units.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObservableError {
    /// `joint_pos` (radians, recovered with atan2), `joint_vel`, `base_z`, ...
    pub name: String,
    /// Mean over windows, steps and coordinates of the squared error.
    pub mse: f64,
    /// Mean over windows and steps of the Euclidean norm of the error.
    pub mean_error: f64,
}

/// Share of a quadratic energy in one isotypic subspace over time (paper Fig. 1c).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EnergyShare {
    pub isotypic: String,
    /// One value in [0, 1] per frame; the shares of all subspaces sum to 1.
    pub share: Vec<f64>,
}

/// The energy decomposition of a trajectory over the isotypic subspaces.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EnergyDecomposition {
    /// What the energy is, e.g. `joint kinetic energy`.
    pub energy: String,
    /// Seconds between frames.
    pub dt: f64,
    pub subspaces: Vec<EnergyShare>,
}

/// The result of a completed training job.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JobResult {
    /// The paper's metric: mean over test windows and t = 0..=H_test of ||x_t - x_hat_t||.
    pub state_pred_loss: f64,
    /// Mean squared error over test windows, steps and coordinates.
    pub mse: f64,
    /// Mean over test windows of ||x_t - x_hat_t|| for each t = 0..=H_test.
    pub pred_loss_per_step: Vec<f64>,
    /// Seconds between states, to turn steps into prediction time.
    pub dt: f64,
    /// Epochs trained (early stopping may end before the limit).
    pub epochs: u32,
    /// Epoch of the best validation check: the tested model.
    pub best_epoch: u32,
    pub best_val_loss: f64,
    pub train_seconds: f64,
    /// Trainable parameters.
    pub params: u64,
    pub state_dim: u32,
    pub latent_dim: u32,
    /// Hidden width used (after the power-of-two rule).
    pub hidden: u32,
    pub eigenvalues: Vec<Eigenvalue>,
    /// Per-observable errors for structured states (mini-cheetah); empty otherwise.
    #[serde(default)]
    pub observables: Vec<ObservableError>,
    /// Energy shares per isotypic subspace of the test trajectory, when the state has a
    /// meaningful quadratic energy (mini-cheetah joint kinetic energy).
    #[serde(default)]
    pub energy: Option<EnergyDecomposition>,
}
