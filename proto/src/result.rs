//! What a finished job reports, and the metric points it streams while it runs.
//!
//! Since protocol version 1.

use serde::{Deserialize, Deserializer, Serialize};

/// JSON has no NaN or infinity: serde_json writes them as `null`. Reading `null` back as NaN
/// keeps a message with a diverged loss readable (it would otherwise fail to parse and be
/// dropped, and its sender would retry for ever).
pub(crate) fn f64_or_nan<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

fn f64s_or_nan<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f64>, D::Error> {
    Ok(Vec::<Option<f64>>::deserialize(d)?.into_iter().map(|v| v.unwrap_or(f64::NAN)).collect())
}

/// One streamed measurement, keyed by (job, attempt, step, name) once stored.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MetricPoint {
    /// Epoch (training metrics) or point index (no-op jobs).
    pub step: u64,
    /// `train_loss`, `val_loss`, ...
    pub name: String,
    /// NaN travels as `null`.
    #[serde(deserialize_with = "f64_or_nan")]
    pub value: f64,
}

/// A Koopman eigenvalue and the isotypic subspace whose block of K it belongs to (`"all"` for
/// a model without symmetry).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Eigenvalue {
    #[serde(deserialize_with = "f64_or_nan")]
    pub re: f64,
    #[serde(deserialize_with = "f64_or_nan")]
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
    #[serde(deserialize_with = "f64_or_nan")]
    pub mse: f64,
    /// Mean over windows and steps of the Euclidean norm of the error.
    #[serde(deserialize_with = "f64_or_nan")]
    pub mean_error: f64,
}

/// Share of a quadratic energy in one isotypic subspace over time (paper Fig. 1c).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EnergyShare {
    pub isotypic: String,
    /// One value in [0, 1] per frame; the shares of all subspaces sum to 1.
    #[serde(deserialize_with = "f64s_or_nan")]
    pub share: Vec<f64>,
}

/// The energy decomposition of a trajectory over the isotypic subspaces.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EnergyDecomposition {
    /// What the energy is, e.g. `joint kinetic energy`.
    pub energy: String,
    /// Seconds between frames.
    #[serde(deserialize_with = "f64_or_nan")]
    pub dt: f64,
    pub subspaces: Vec<EnergyShare>,
}

/// The result of a completed training job.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JobResult {
    /// The paper's metric: mean over test windows and t = 0..=H_test of ||x_t - x_hat_t||.
    #[serde(deserialize_with = "f64_or_nan")]
    pub state_pred_loss: f64,
    /// Mean squared error over test windows, steps and coordinates.
    #[serde(deserialize_with = "f64_or_nan")]
    pub mse: f64,
    /// Mean over test windows of ||x_t - x_hat_t|| for each t = 0..=H_test.
    #[serde(deserialize_with = "f64s_or_nan")]
    pub pred_loss_per_step: Vec<f64>,
    /// Seconds between states, to turn steps into prediction time.
    #[serde(deserialize_with = "f64_or_nan")]
    pub dt: f64,
    /// Epochs trained (early stopping may end before the limit).
    pub epochs: u32,
    /// Epoch of the best validation check: the tested model.
    pub best_epoch: u32,
    #[serde(deserialize_with = "f64_or_nan")]
    pub best_val_loss: f64,
    #[serde(deserialize_with = "f64_or_nan")]
    pub train_seconds: f64,
    /// Trainable parameters.
    pub params: u64,
    pub state_dim: u32,
    pub latent_dim: u32,
    /// Hidden width used (after the power-of-two rule).
    pub hidden: u32,
    pub eigenvalues: Vec<Eigenvalue>,
    /// The largest `|lambda|` of K (since protocol version 2): above 1 the model's forecasts
    /// grow without bound. `None` when the job has no Koopman operator, or from older releases.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub spectral_radius: Option<f64>,
    /// The epochs this attempt did not train because it continued from a checkpoint of an
    /// earlier one (since protocol version 2; absent when it trained from epoch 0).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub resumed_epochs: Option<u32>,
    /// Per-observable errors for structured states (mini-cheetah); empty otherwise.
    #[serde(default)]
    pub observables: Vec<ObservableError>,
    /// Energy shares per isotypic subspace of the test trajectory, when the state has a
    /// meaningful quadratic energy (mini-cheetah joint kinetic energy).
    #[serde(default)]
    pub energy: Option<EnergyDecomposition>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nan_survives_the_wire_as_null() {
        let p = MetricPoint { step: 3, name: "train_loss".into(), value: f64::NAN };
        let text = serde_json::to_string(&p).unwrap();
        assert_eq!(text, r#"{"step":3,"name":"train_loss","value":null}"#);
        let back: MetricPoint = serde_json::from_str(&text).unwrap();
        assert!(back.value.is_nan());
        let ok: MetricPoint = serde_json::from_str(r#"{"step":1,"name":"x","value":2.5}"#).unwrap();
        assert_eq!(ok.value, 2.5);
    }
}
