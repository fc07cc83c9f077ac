//! One run from a [`RunConfig`]: dataset, model, training, test evaluation, spectrum and DHA.

use crate::config::{ModelKind, RunConfig, SystemConfig, build_model};
use crate::data::{Dataset, linear, mini_cheetah, trajectories};
use crate::energy::{EnergyShares, energy_shares};
use crate::error::KoopmanError;
use crate::eval::{EvalWork, Series, Units, koopman_eigenvalues, test_metrics};
use crate::hooks::{EpochReport, Hooks};
use crate::par::Threads;
use crate::train::{TrainingData, train};

/// Everything a run reports.
#[derive(Clone, Debug)]
pub struct RunReport {
    /// Mean over test windows and t = 0..=H_test of `||x_t - x_hat_t||` (paper metric).
    pub state_pred_loss: f64,
    /// Mean squared error over test windows, steps and coordinates.
    pub mse: f64,
    /// Mean over test windows of `||x_t - x_hat_t||` per t = 0..=H_test.
    pub pred_loss_per_step: Vec<f64>,
    /// Seconds between states.
    pub dt: f64,
    pub epochs: u32,
    pub best_epoch: u32,
    pub best_val_loss: f64,
    pub train_seconds: f64,
    pub params: usize,
    pub state_dim: usize,
    pub latent_dim: usize,
    /// Hidden width used (for the eDAE: copies of the regular representation times |G|).
    pub hidden: usize,
    /// `(re, im, isotypic subspace)`.
    pub eigenvalues: Vec<(f64, f64, String)>,
    /// `(name, mse, mean error)` in original units (mini-cheetah).
    pub observables: Vec<(String, f64, f64)>,
    pub energy: Option<EnergyShares>,
    pub history: Vec<EpochReport>,
    /// Windows of the (orbit-augmented) test set.
    pub test_windows: usize,
}

/// The dataset of a system; `train_horizon` sets the window count for `train_ratio` of the
/// mini-cheetah.
pub fn load_dataset(system: &SystemConfig, train_horizon: usize) -> Result<Dataset, KoopmanError> {
    match system {
        SystemConfig::Linear(c) => linear::dataset(c),
        SystemConfig::MiniCheetah(c) => mini_cheetah::dataset(c, train_horizon),
        SystemConfig::Trajectories(c) => trajectories::dataset(c),
    }
}

/// Runs `config` end to end.
pub fn run(config: &RunConfig, hooks: &mut Hooks<'_>) -> Result<RunReport, KoopmanError> {
    let data = load_dataset(&config.system, config.train.horizon)?;
    run_on(&data, config, hooks)
}

/// Runs `config` on an already loaded dataset (its `system` part is ignored).
pub fn run_on(data: &Dataset, config: &RunConfig, hooks: &mut Hooks<'_>) -> Result<RunReport, KoopmanError> {
    let sym = &data.symmetry;
    let dim = data.state_dim();
    let model = build_model::<f32>(&config.model, sym)?;
    let edae = config.model.kind == ModelKind::Edae;
    let map = edae.then(|| sym.to_model());
    let series = |ts: &[crate::data::Trajectory]| -> Vec<Series<f32>> {
        ts.iter().map(|t| Series::from_f64(dim, t.as_slice(), map)).collect()
    };
    // The eDAE is exactly equivariant and every error it is scored by is invariant under the
    // group (orthogonal actions, observables mapped to themselves), so on a set augmented with
    // the orbit of the model's own group each transformed copy scores what its original scores,
    // up to float rounding: the eDAE is then evaluated on the originals only, |G| times cheaper.
    let reduce = edae && data.orbit == sym.order();
    let originals = |ts: &[crate::data::Trajectory]| -> Vec<crate::data::Trajectory> {
        if reduce { ts.iter().step_by(data.orbit.max(1)).cloned().collect() } else { ts.to_vec() }
    };
    let (train_s, val_s, test_s) = (series(&data.train), series(&originals(&data.val)), series(&originals(&data.test)));
    let test_h = config.train.test_horizon;
    if let Some(short) = test_s.iter().find(|t| t.len <= test_h) {
        return Err(KoopmanError::config(
            "training.test_horizon",
            format!("a test trajectory has {} states, too few for windows of {}", short.len, test_h + 1),
        ));
    }
    let augment: Vec<Vec<f32>> = if config.model.kind == ModelKind::DaeAug {
        sym.representation().matrices().iter().map(|m| m.iter().map(|&v| v as f32).collect()).collect()
    } else {
        Vec::new()
    };
    let training = TrainingData { train: &train_s, val: &val_s, augment: &augment };
    let trained = train(&model, training, &config.train, config.model.latent_weight, hooks)?;
    if (hooks.cancelled)() {
        return Err(KoopmanError::Cancelled);
    }
    let to_dataset: Option<Vec<f64>> = map.map(|m| {
        let mut t = vec![0.0; dim * dim];
        for j in 0..dim {
            for i in 0..dim {
                t[i * dim + j] = m[j * dim + i];
            }
        }
        t
    });
    let units = Units {
        to_dataset: to_dataset.as_deref(),
        standardization: data.standardization.as_ref(),
        observables: &data.observables,
    };
    let mut eval = EvalWork::new(&model, test_h);
    let metrics = Threads::new(config.train.threads)?
        .install(|par| test_metrics(&model, &trained.params, &test_s, &units, &mut eval, par));
    let eigenvalues = koopman_eigenvalues(&model, &trained.params).map_err(KoopmanError::Numerics)?;
    let energy = energy_shares(&data.energy, data.dt)?;
    Ok(RunReport {
        state_pred_loss: metrics.state_pred_loss,
        mse: metrics.mse,
        pred_loss_per_step: metrics.per_step,
        dt: data.dt,
        epochs: trained.epochs,
        best_epoch: trained.best_epoch,
        best_val_loss: trained.best_val_loss,
        train_seconds: trained.seconds,
        params: model.n_params(),
        state_dim: dim,
        latent_dim: model.latent_dim(),
        hidden: model.hidden_dim(),
        eigenvalues,
        observables: metrics.observables,
        energy: Some(energy),
        history: trained.history,
        test_windows: metrics.windows * if reduce { data.orbit } else { 1 },
    })
}
