//! One run from a [`RunConfig`]: dataset, model, training, test evaluation, spectrum and DHA.

use crate::config::{ModelConfig, ModelKind, Precision, RunConfig, SystemConfig, build_model};
use crate::data::{Dataset, Horizons, Standardization, Trajectory, linear, mini_cheetah, trajectories};
use crate::energy::{EnergyShares, energy_shares};
use crate::error::KoopmanError;
use crate::eval::{EvalWork, Series, TestMetrics, Units, koopman_eigenvalues, test_metrics};
use crate::hooks::{EpochReport, Hooks};
use crate::model::Model;
use crate::par::Threads;
use crate::symmetry::StateSymmetry;
use crate::train::{Checkpointing, TrainingData, train_with};

/// Where a run's time went, in seconds.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Timing {
    /// Loading or generating the dataset.
    pub data: f64,
    /// The training loop, validation checks included.
    pub training: f64,
    /// Of `training`, the validation checks.
    pub validation: f64,
    /// The test evaluation.
    pub test: f64,
    /// The Koopman eigenvalues and the energy shares.
    pub analysis: f64,
}

impl Timing {
    /// `data 1.2 s, training steps 40.1 s, validation 30.2 s, test 10.3 s, analysis 0.1 s`.
    pub fn describe(&self) -> String {
        format!(
            "data {:.1} s, training steps {:.1} s, validation {:.1} s, test {:.1} s, analysis {:.1} s",
            self.data,
            self.training - self.validation,
            self.validation,
            self.test,
            self.analysis
        )
    }
}

/// Everything a run reports.
#[derive(Clone, Debug)]
pub struct RunReport {
    /// Where its time went.
    pub timing: Timing,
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
    /// The largest `|lambda|` of `eigenvalues`: above 1 the model's forecasts grow without bound.
    pub spectral_radius: f64,
    /// `(name, mse, mean error)` in original units (mini-cheetah).
    pub observables: Vec<(String, f64, f64)>,
    pub energy: Option<EnergyShares>,
    pub history: Vec<EpochReport>,
    /// Windows of the (orbit-augmented) test set.
    pub test_windows: usize,
    /// Epochs not trained by this run: those of the checkpoint it resumed from.
    pub resumed_epochs: Option<u32>,
    /// The tested model (the parameters of the best validation check).
    pub model: TrainedModel,
}

/// The dataset of a system; `train_horizon` sets the window count for `train_ratio` of the
/// mini-cheetah.
pub fn load_dataset(system: &SystemConfig, train_horizon: usize) -> Result<Dataset, KoopmanError> {
    match system {
        SystemConfig::Linear(c) => linear::dataset(c),
        SystemConfig::MiniCheetah(c) => mini_cheetah::dataset(c, train_horizon),
        SystemConfig::Trajectories(c) => trajectories::dataset(c),
        SystemConfig::Recorded(c) => c.data.dataset(c.group.as_deref(), &c.train),
    }
}

/// Runs `config` end to end: its dataset, then [`run_on`]. `checkpoints` are those of its
/// training (see [`crate::train::train_with`]; `Checkpointing::default()` for none).
pub fn run(
    config: &RunConfig,
    hooks: &mut Hooks<'_>,
    checkpoints: Checkpointing<'_>,
) -> Result<RunReport, KoopmanError> {
    let loading = std::time::Instant::now();
    let data = load_dataset(&config.system, config.train.hyper.horizon)?;
    let data_seconds = loading.elapsed().as_secs_f64();
    let mut report = run_on(&data, config, hooks, checkpoints)?;
    report.timing.data = data_seconds;
    Ok(report)
}

/// Runs `config` on an already loaded dataset (its `system` part is ignored): training,
/// the test evaluation of the best validation check, the spectrum and the energy shares.
pub fn run_on(
    data: &Dataset,
    config: &RunConfig,
    hooks: &mut Hooks<'_>,
    checkpoints: Checkpointing<'_>,
) -> Result<RunReport, KoopmanError> {
    let t = &config.train.hyper;
    data.check_horizons(Horizons { train: t.horizon, eval: t.eval_horizon, test: t.test_horizon })?;
    let sym = &data.symmetry;
    let model = build_model::<f32>(&config.model, sym)?;
    let kind = config.model.kind;
    let map = (kind == ModelKind::Edae).then(|| sym.to_model());
    let (train_s, val_s) =
        (series(&data.train, data.state_dim(), map), series(&evaluated(data, kind, &data.val), data.state_dim(), map));
    let test_h = config.train.hyper.test_horizon;
    check_test_horizon(data, kind, test_h)?;
    let augment: Vec<Vec<f32>> = if kind == ModelKind::DaeAug {
        sym.representation().matrices().iter().map(|m| m.iter().map(|&v| v as f32).collect()).collect()
    } else {
        Vec::new()
    };
    let training = TrainingData { train: &train_s, val: &val_s, augment: &augment };
    let trained = train_with(&model, training, &config.train, hooks, checkpoints)?;
    if (hooks.cancelled)() {
        return Err(KoopmanError::Cancelled);
    }
    let testing = std::time::Instant::now();
    let test = evaluate_test(
        &model,
        &trained.params,
        data,
        kind,
        Evaluation { horizon: test_h, threads: config.train.threads },
    )?;
    let test_seconds = testing.elapsed().as_secs_f64();
    let analysing = std::time::Instant::now();
    let eigenvalues = koopman_eigenvalues(&model, &trained.params).map_err(KoopmanError::Numerics)?;
    let energy = energy_shares(&data.energy, data.dt)?;
    let timing = Timing {
        data: 0.0,
        training: trained.seconds,
        validation: trained.validation_seconds,
        test: test_seconds,
        analysis: analysing.elapsed().as_secs_f64(),
    };
    Ok(RunReport {
        timing,
        state_pred_loss: test.metrics.state_pred_loss,
        mse: test.metrics.mse,
        pred_loss_per_step: test.metrics.per_step,
        dt: data.dt,
        epochs: trained.epochs,
        best_epoch: trained.best_epoch,
        best_val_loss: trained.best_val_loss,
        train_seconds: trained.seconds,
        params: model.n_params(),
        state_dim: data.state_dim(),
        latent_dim: model.latent_dim(),
        hidden: model.hidden_dim(),
        spectral_radius: spectral_radius(&eigenvalues),
        eigenvalues,
        observables: test.metrics.observables,
        energy: Some(energy),
        history: trained.history,
        test_windows: test.windows,
        resumed_epochs: trained.resumed_epochs,
        model: TrainedModel {
            config: config.model.clone(),
            latent_weight: config.train.latent_weight,
            precision: config.train.hyper.precision,
            params: trained.params,
            symmetry: sym.clone(),
            standardization: data.standardization.clone(),
            dt: data.dt,
        },
    })
}

/// A trained model with everything needed to run it again: its configuration, the parameters of
/// its best validation check, the state symmetry and standardisation of its dataset.
#[derive(Clone, Debug)]
pub struct TrainedModel {
    pub config: ModelConfig,
    /// The weight of its loss's latent term (recorded in its file; a forecast never reads it).
    pub latent_weight: f64,
    /// The precision of its training step's products (evaluation is always f32).
    pub precision: Precision,
    pub params: Vec<f32>,
    pub symmetry: StateSymmetry,
    pub standardization: Option<Standardization>,
    /// Seconds between states.
    pub dt: f64,
}

/// The largest `|lambda|` of the Koopman eigenvalues `(re, im, subspace)`: above 1 the latent
/// dynamics grow without bound.
pub fn spectral_radius(eigenvalues: &[(f64, f64, String)]) -> f64 {
    eigenvalues.iter().map(|(re, im, _)| re.hypot(*im)).fold(0.0, f64::max)
}

pub(crate) fn series(ts: &[Trajectory], dim: usize, map: Option<&[f64]>) -> Vec<Series<f32>> {
    ts.iter().map(|t| Series::from_f64(dim, t.as_slice(), map)).collect()
}

/// The validation or test trajectories a model of `kind` is evaluated on.
///
/// The eDAE is exactly equivariant and every error it is scored by is invariant under the group
/// (orthogonal actions, observables mapped to themselves), so on a set augmented with the orbit
/// of the model's own group each transformed copy scores what its original scores, up to float
/// rounding: the eDAE is then evaluated on the originals only, |G| times cheaper.
pub(crate) fn evaluated(data: &Dataset, kind: ModelKind, ts: &[Trajectory]) -> Vec<Trajectory> {
    if reduced(data, kind) { ts.iter().step_by(data.orbit.max(1)).cloned().collect() } else { ts.to_vec() }
}

fn reduced(data: &Dataset, kind: ModelKind) -> bool {
    kind == ModelKind::Edae && data.orbit == data.symmetry.order()
}

fn check_test_horizon(data: &Dataset, kind: ModelKind, test_h: usize) -> Result<(), KoopmanError> {
    if let Some(short) = evaluated(data, kind, &data.test).iter().find(|t| t.len() <= test_h) {
        return Err(KoopmanError::config(
            "training.test_horizon",
            format!("a test trajectory has {} states, too few for windows of {}", short.len(), test_h + 1),
        ));
    }
    Ok(())
}

/// How a test evaluation runs.
#[derive(Clone, Copy, Debug)]
pub struct Evaluation {
    /// Windows of `horizon + 1` states.
    pub horizon: usize,
    pub threads: usize,
}

/// The test metrics of a model and the windows they cover.
#[derive(Clone, Debug)]
pub struct TestEvaluation {
    pub metrics: TestMetrics,
    /// Windows of the (orbit-augmented) test set.
    pub windows: usize,
}

/// The test metrics of `params` on `data`'s test split: the evaluation of every job (and of `dha
/// predict` on a saved model), in f32 whatever the training precision.
pub fn evaluate_test(
    model: &Model<f32>,
    params: &[f32],
    data: &Dataset,
    kind: ModelKind,
    how: Evaluation,
) -> Result<TestEvaluation, KoopmanError> {
    let dim = data.state_dim();
    if model.state_dim() != dim {
        return Err(KoopmanError::config(
            "dataset",
            format!("its states have {dim} dimensions, the model's {}", model.state_dim()),
        ));
    }
    check_test_horizon(data, kind, how.horizon)?;
    let map = (kind == ModelKind::Edae).then(|| data.symmetry.to_model());
    let test_s = series(&evaluated(data, kind, &data.test), dim, map);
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
    let mut eval = EvalWork::new(model, how.horizon);
    let metrics =
        Threads::new(how.threads)?.install(|par| test_metrics(model, params, &test_s, &units, &mut eval, par));
    let windows = metrics.windows * if reduced(data, kind) { data.orbit } else { 1 };
    Ok(TestEvaluation { metrics, windows })
}
