//! Fidelity to the paper's own code (`dha fidelity`): dha's models trained on a reference
//! dataset with the configuration of the reference runs stored beside it, and their learning
//! curves and test metrics compared with those runs, check by check.
//!
//! A [`Check`] is what is compared (a model's training or validation loss at an epoch, or its
//! test `state_pred_loss` for an epoch budget), the band dha's values must lie in, the values on
//! both sides and the [`Verdict`]:
//! - a curve point passes when every dha seed lies within the reference runs' range at that
//!   epoch or within [`CURVE_TOLERANCE`] of the reference's seed-0 curve, whichever is wider;
//! - a test metric passes when dha's mean over seeds is within [`TEST_TOLERANCE`] of the mean of
//!   the reference runs with the same epoch budget (seeds do not correspond between the two
//!   implementations: each draws its own initialisation).
//!
//! Training runs [`execute::run_config`] (the worker's own mapping of a job onto koopman), on
//! local threads; nothing here touches the network or a database.

use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use dha_koopman::data::reference::ReferenceRun;
use dha_koopman::{EpochReport, Flow, Hooks, InitScheme};
use dha_proto::{JobSpec, ModelKind};
use serde_json::{Value, json};

use crate::execute::{ExecContext, run_config};

/// Epochs at which curves are compared.
pub const CHECKPOINTS: [u32; 4] = [10, 20, 60, 120];
/// A curve point may differ from the reference's seed-0 curve by this much (or lie in its band).
pub const CURVE_TOLERANCE: f64 = 0.15;
/// A test metric's mean may differ from the reference's mean by this much.
pub const TEST_TOLERANCE: f64 = 0.10;

/// A loss recorded per epoch.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Curve {
    Train,
    Validation,
}

impl Curve {
    pub const ALL: [Curve; 2] = [Curve::Train, Curve::Validation];

    /// The name in tables and `fidelity.json`: `train_loss`, `val_loss`.
    pub fn name(self) -> &'static str {
        match self {
            Curve::Train => "train_loss",
            Curve::Validation => "val_loss",
        }
    }

    /// `(epoch, loss)` of a reference run (validation: on its validation epochs only).
    pub fn of_reference(self, r: &ReferenceRun) -> Vec<(u32, f64)> {
        r.history
            .iter()
            .filter_map(|h| {
                let v = match self {
                    Curve::Train => h.train_loss,
                    Curve::Validation => h.val?.loss,
                };
                Some((h.epoch, v))
            })
            .collect()
    }

    /// `(epoch, loss)` of one of dha's runs.
    pub fn of_run(self, run: &Run) -> Vec<(u32, f64)> {
        run.history
            .iter()
            .filter_map(|h| {
                let v = match self {
                    Curve::Train => h.train_loss,
                    Curve::Validation => h.val_loss?.total,
                };
                Some((h.epoch, v))
            })
            .collect()
    }
}

/// What a check compares, and the band dha's values must lie in.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Subject {
    /// A loss curve at one epoch: every dha seed's value must lie in `band`.
    Curve { curve: Curve, epoch: u32, band: Range },
    /// The test `state_pred_loss` of the best-validation model, for runs of this many epochs:
    /// dha's mean over seeds over the reference's mean must lie within `1 +- tolerance`.
    Test { epochs: u32, band: Ratio },
}

/// The values a curve point may take: `lo ..= hi`, the reference runs' range widened to
/// [`CURVE_TOLERANCE`] around the reference's seed-0 value `seed0`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Range {
    pub lo: f64,
    pub hi: f64,
    pub seed0: f64,
}

/// A test metric's means and their ratio, allowed within `1 +- tolerance`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ratio {
    pub tolerance: f64,
    pub reference_mean: f64,
    pub dha_mean: f64,
    /// `dha_mean / reference_mean`.
    pub ratio: f64,
}

/// Whether a check passed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    Within,
    Outside,
}

impl Verdict {
    pub fn ok(self) -> bool {
        self == Verdict::Within
    }

    fn of(within: bool) -> Verdict {
        if within { Verdict::Within } else { Verdict::Outside }
    }
}

/// One value of one seed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SeedValue {
    pub seed: u64,
    pub value: f64,
}

/// One comparison of dha with the reference: what is compared and its band, the values on both
/// sides, and the verdict.
#[derive(Debug, Clone, PartialEq)]
pub struct Check {
    pub model: ModelKind,
    pub subject: Subject,
    /// The reference runs' values, by seed.
    pub reference: Vec<SeedValue>,
    /// dha's values, by seed (for test checks with each run's best epoch).
    pub dha: Vec<(SeedValue, Option<u32>)>,
    pub verdict: Verdict,
}

/// One of dha's runs.
#[derive(Debug, Clone)]
pub struct Run {
    pub model: ModelKind,
    pub seed: u64,
    /// Epochs asked for (the reference run's budget).
    pub epochs_planned: u32,
    /// Epochs run (early stopping).
    pub epochs: u32,
    pub history: Vec<EpochReport>,
    /// Test `state_pred_loss` of the best-validation model.
    pub test: f64,
    pub best_epoch: u32,
}

/// A job to train: which model and seed, and its spec.
#[derive(Debug, Clone)]
pub struct Planned {
    pub model: ModelKind,
    pub seed: u64,
    pub spec: JobSpec,
}

/// Why the fidelity runs could not be planned or trained.
#[derive(Debug, thiserror::Error)]
pub enum FidelityError {
    #[error("{0}")]
    Plan(String),
    #[error("{} seed {seed}: {message}", model.as_str())]
    Run { model: ModelKind, seed: u64, message: String },
}

/// The reference run every seed of `model` trains like: its seed-0 run (the longest, when there
/// are several), else its first.
pub fn reference_for(reference: &[ReferenceRun], model: ModelKind) -> Option<&ReferenceRun> {
    let runs: Vec<&ReferenceRun> = reference.iter().filter(|r| r.model == model.as_str()).collect();
    runs.iter().filter(|r| r.seed == 0).max_by_key(|r| r.config.max_epochs).or(runs.first()).copied()
}

/// The job the reference run `r` describes, on `dataset` with the training trajectories
/// `subset`, for `kind`, `seed` and `epochs`.
pub fn job_for(
    r: &ReferenceRun,
    (dataset, subset): (&str, &[usize]),
    kind: ModelKind,
    seed: u64,
    epochs: u32,
) -> Result<JobSpec, FidelityError> {
    let c = &r.config;
    let job = json!({
        "system": { "kind": "trajectories", "path": dataset, "train_trajectories": subset },
        "model": {
            "kind": kind.as_str(),
            "latent_ratio": c.obs_state_ratio,
            "hidden": c.num_hidden_units,
            "layers": c.num_layers,
            "activation": c.activation.to_ascii_lowercase(),
            "latent_weight": r.latent_weight,
        },
        "training": {
            "epochs": epochs,
            "batch_size": c.batch_size,
            "lr": c.lr,
            "horizon": c.pred_horizon,
            "eval_horizon": c.eval_pred_horizon,
            "test_horizon": r.test_steps,
            "patience": c.early_stop_epochs,
            "val_every": c.check_val_every_n_epoch,
        },
        "seed": seed,
    });
    JobSpec::from_json(&job.to_string())
        .map_err(|e| FidelityError::Plan(format!("the reference configuration of {} seed {}: {e}", r.model, r.seed)))
}

/// Trains `plan` (at most `parallel` jobs at once, one thread each) with the initialisation
/// `init`, reporting every epoch to `on_epoch`; the runs in the order of `plan`.
pub fn train(
    plan: &[Planned],
    ctx: &ExecContext,
    init: InitScheme,
    parallel: usize,
    on_epoch: &(dyn Fn(&Planned, &EpochReport) + Sync),
) -> Result<Vec<Run>, FidelityError> {
    let results: Vec<Mutex<Option<Result<Run, FidelityError>>>> = plan.iter().map(|_| Mutex::new(None)).collect();
    let next = AtomicUsize::new(0);
    std::thread::scope(|s| {
        for _ in 0..parallel.clamp(1, plan.len().max(1)) {
            s.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(job) = plan.get(i) else { break };
                    let out = train_one(job, ctx, init, on_epoch);
                    *results[i].lock().expect("no job panicked") = Some(out);
                }
            });
        }
    });
    results.into_iter().map(|m| m.into_inner().expect("no job panicked").expect("every job ran")).collect()
}

fn train_one(
    job: &Planned,
    ctx: &ExecContext,
    init: InitScheme,
    on_epoch: &(dyn Fn(&Planned, &EpochReport) + Sync),
) -> Result<Run, FidelityError> {
    let failed = |message: String| FidelityError::Run { model: job.model, seed: job.seed, message };
    let mut config = run_config(&job.spec, ctx).map_err(|f| failed(f.message))?;
    config.model.init = init;
    let mut history = Vec::new();
    let mut record = |r: &EpochReport| {
        on_epoch(job, r);
        history.push(r.clone());
        Flow::Continue
    };
    let cancelled = || false;
    let report =
        dha_koopman::run(&config, &mut Hooks { on_epoch: &mut record, cancelled: &cancelled }, Default::default())
            .map_err(|e| failed(e.to_string()))?;
    Ok(Run {
        model: job.model,
        seed: job.seed,
        epochs_planned: job.spec.training.epochs,
        epochs: report.epochs,
        history,
        test: report.state_pred_loss,
        best_epoch: report.best_epoch,
    })
}

/// The value of `curve` at `epoch`.
fn at(curve: &[(u32, f64)], epoch: u32) -> Option<f64> {
    curve.iter().find(|p| p.0 == epoch).map(|p| p.1)
}

/// The smallest and largest of `values`.
fn range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)))
}

fn mean(values: impl Iterator<Item = f64>) -> f64 {
    let (sum, n) = values.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    sum / n as f64
}

/// The models of `runs`, in the order they first appear.
fn models(runs: &[Run]) -> Vec<ModelKind> {
    let mut out = Vec::new();
    for r in runs {
        if !out.contains(&r.model) {
            out.push(r.model);
        }
    }
    out
}

/// Every check of dha's `runs` against the `reference` runs: per model, the training and
/// validation loss at each of [`CHECKPOINTS`] where both sides have a value, then the test metric
/// per epoch budget where the reference has tested runs of that budget.
pub fn compare(reference: &[ReferenceRun], runs: &[Run]) -> Vec<Check> {
    let mut checks = Vec::new();
    for model in models(runs) {
        let refs: Vec<&ReferenceRun> = reference.iter().filter(|r| r.model == model.as_str()).collect();
        let mine: Vec<&Run> = runs.iter().filter(|o| o.model == model).collect();
        for curve in Curve::ALL {
            for epoch in CHECKPOINTS {
                let reference: Vec<SeedValue> = refs
                    .iter()
                    .filter_map(|r| Some(SeedValue { seed: r.seed, value: at(&curve.of_reference(r), epoch)? }))
                    .collect();
                let Some(seed0) = reference.iter().find(|r| r.seed == 0).or(reference.first()).map(|r| r.value) else {
                    continue;
                };
                let (ref_lo, ref_hi) = range(reference.iter().map(|r| r.value));
                let (lo, hi) =
                    (ref_lo.min((1.0 - CURVE_TOLERANCE) * seed0), ref_hi.max((1.0 + CURVE_TOLERANCE) * seed0));
                let dha: Vec<(SeedValue, Option<u32>)> = mine
                    .iter()
                    .filter_map(|o| Some((SeedValue { seed: o.seed, value: at(&curve.of_run(o), epoch)? }, None)))
                    .collect();
                if dha.is_empty() {
                    continue;
                }
                let within = dha.iter().all(|(v, _)| v.value >= lo && v.value <= hi);
                checks.push(Check {
                    model,
                    subject: Subject::Curve { curve, epoch, band: Range { lo, hi, seed0 } },
                    reference,
                    dha,
                    verdict: Verdict::of(within),
                });
            }
        }
        let mut budgets: Vec<u32> = mine.iter().map(|o| o.epochs_planned).collect();
        budgets.sort_unstable();
        budgets.dedup();
        for epochs in budgets {
            let reference: Vec<SeedValue> = refs
                .iter()
                .filter(|r| r.config.max_epochs == epochs)
                .filter_map(|r| r.test_state_pred_loss.map(|value| SeedValue { seed: r.seed, value }))
                .collect();
            if reference.is_empty() {
                continue;
            }
            let ours: Vec<&&Run> = mine.iter().filter(|o| o.epochs_planned == epochs).collect();
            let reference_mean = mean(reference.iter().map(|r| r.value));
            let dha_mean = mean(ours.iter().map(|o| o.test));
            let ratio = dha_mean / reference_mean;
            let within = (ratio - 1.0).abs() <= TEST_TOLERANCE;
            checks.push(Check {
                model,
                subject: Subject::Test {
                    epochs,
                    band: Ratio { tolerance: TEST_TOLERANCE, reference_mean, dha_mean, ratio },
                },
                reference,
                dha: ours.iter().map(|o| (SeedValue { seed: o.seed, value: o.test }, Some(o.best_epoch))).collect(),
                verdict: Verdict::of(within),
            });
        }
    }
    checks
}

fn seed_values(values: &[SeedValue]) -> Vec<Value> {
    values.iter().map(|v| json!({"seed": v.seed, "value": v.value})).collect()
}

impl Check {
    /// The check as `fidelity.json` holds it.
    pub fn to_json(&self) -> Value {
        let model = self.model.as_str();
        match self.subject {
            Subject::Curve { curve, epoch, band } => json!({
                "model": model, "metric": curve.name(), "epoch": epoch, "reference_seed0": band.seed0,
                "reference": seed_values(&self.reference),
                "allowed": [band.lo, band.hi],
                "dha": self.dha.iter().map(|(v, _)| json!({"seed": v.seed, "value": v.value})).collect::<Vec<_>>(),
                "ok": self.verdict.ok(),
            }),
            Subject::Test { epochs, band } => json!({
                "model": model, "metric": "test_state_pred_loss", "epochs": epochs,
                "reference": seed_values(&self.reference),
                "dha": self.dha.iter().map(|(v, best)| json!({"seed": v.seed, "value": v.value, "best_epoch": best})).collect::<Vec<_>>(),
                "reference_mean": band.reference_mean, "dha_mean": band.dha_mean, "ratio": band.ratio,
                "ok": self.verdict.ok(),
            }),
        }
    }
}

impl Run {
    /// The run as `fidelity.json` holds it: its metrics and every epoch's losses.
    pub fn to_json(&self) -> Value {
        json!({
            "model": self.model.as_str(), "seed": self.seed, "epochs": self.epochs, "best_epoch": self.best_epoch,
            "test_state_pred_loss": self.test,
            "history": self.history.iter().map(|h| json!({
                "epoch": h.epoch, "train_loss": h.train_loss,
                "val_loss": h.val_loss.map(|v| v.total),
                "val_prediction": h.val_loss.map(|v| v.prediction),
                "val_reconstruction": h.val_loss.map(|v| v.reconstruction),
                "val_latent": h.val_loss.map(|v| v.latent),
            })).collect::<Vec<_>>(),
        })
    }
}

/// One point of a curve over runs: the epoch, the mean, the smallest and largest value, and how
/// many runs have a value there.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BandPoint {
    pub epoch: u32,
    pub mean: f64,
    pub lo: f64,
    pub hi: f64,
    pub runs: usize,
}

/// Mean and min-max over `series` (one curve per run), per epoch where at least one run has a
/// value, epochs ascending.
pub fn band(series: &[Vec<(u32, f64)>]) -> Vec<BandPoint> {
    let mut epochs: Vec<u32> = series.iter().flat_map(|s| s.iter().map(|p| p.0)).collect();
    epochs.sort_unstable();
    epochs.dedup();
    epochs
        .into_iter()
        .map(|epoch| {
            let vs: Vec<f64> = series.iter().filter_map(|s| at(s, epoch)).collect();
            let (lo, hi) = range(vs.iter().copied());
            BandPoint { epoch, mean: mean(vs.iter().copied()), lo, hi, runs: vs.len() }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use dha_koopman::data::reference::{ReferenceConfig, ReferenceEpoch, ReferenceVal};
    use dha_koopman::model::LossParts;

    use super::*;

    fn config(max_epochs: u32) -> ReferenceConfig {
        ReferenceConfig {
            max_epochs,
            train_ratio: 0.1,
            obs_state_ratio: 2.0,
            num_hidden_units: 128,
            num_layers: 5,
            activation: "ELU".into(),
            batch_size: 1024,
            lr: 1e-3,
            pred_horizon: 2,
            eval_pred_horizon: 20,
            check_val_every_n_epoch: 1,
            early_stop_epochs: 50,
        }
    }

    /// A reference run whose losses are `scale / epoch` (validation: twice that).
    fn reference(model: &str, seed: u64, scale: f64, test: Option<f64>) -> ReferenceRun {
        let history = (1..=120)
            .map(|e| ReferenceEpoch {
                epoch: e,
                train_loss: scale / e as f64,
                val: Some(ReferenceVal {
                    loss: 2.0 * scale / e as f64,
                    state_pred_loss: 0.0,
                    state_rec_loss: 0.0,
                    obs_pred_loss: 0.0,
                }),
            })
            .collect();
        ReferenceRun {
            model: model.into(),
            seed,
            config: config(300),
            history,
            best_epoch: 100,
            test_state_pred_loss: test,
            test_steps: 99,
            latent_weight: 1.0,
        }
    }

    fn parts(total: f64) -> LossParts {
        LossParts { total, reconstruction: 0.0, prediction: 0.0, latent: 0.0 }
    }

    /// One of dha's runs with losses `scale / epoch`.
    fn run(model: ModelKind, seed: u64, scale: f64, test: f64) -> Run {
        let history = (1..=120)
            .map(|e| EpochReport {
                epoch: e,
                train_loss: scale / e as f64,
                parts: parts(0.0),
                val_loss: Some(parts(2.0 * scale / e as f64)),
                best_val_loss: 0.0,
                elapsed: 0.0,
            })
            .collect();
        Run { model, seed, epochs_planned: 300, epochs: 120, history, test, best_epoch: 90 }
    }

    fn refs() -> Vec<ReferenceRun> {
        vec![
            reference("dae", 0, 1.0, Some(0.2)),
            reference("dae", 1, 1.3, Some(0.24)),
            reference("edae", 0, 0.5, Some(0.1)),
        ]
    }

    #[test]
    fn a_run_inside_the_band_passes_every_check() {
        let runs = [run(ModelKind::Dae, 0, 1.1, 0.22), run(ModelKind::Dae, 1, 1.2, 0.22)];
        let checks = compare(&refs(), &runs);
        // 2 curves x 4 epochs + 1 test budget, for the one model trained.
        assert_eq!(checks.len(), 9);
        assert!(checks.iter().all(|c| c.model == ModelKind::Dae && c.verdict == Verdict::Within), "{checks:#?}");
        let Subject::Curve { curve: Curve::Train, epoch: 10, band } = checks[0].subject else {
            panic!("{:?}", checks[0])
        };
        // The reference range at epoch 10 is 0.1 .. 0.13; the seed-0 tolerance widens it below.
        assert!((band.seed0 - 0.1).abs() < 1e-12 && (band.lo - 0.085).abs() < 1e-12 && (band.hi - 0.13).abs() < 1e-12);
        let Subject::Test { epochs: 300, band } = checks[8].subject else { panic!("{:?}", checks[8]) };
        assert!((band.reference_mean - 0.22).abs() < 1e-12 && (band.dha_mean - 0.22).abs() < 1e-12);
    }

    #[test]
    fn values_outside_the_band_fail_and_its_edges_are_the_tolerances() {
        // Seed 1 at 1.6: above the reference range (1.3) and 15% above seed 0 (1.15) at every
        // epoch; the test mean 0.3 is 36% above the reference's 0.22.
        let runs = [run(ModelKind::Dae, 0, 1.0, 0.3), run(ModelKind::Dae, 1, 1.6, 0.3)];
        let checks = compare(&refs(), &runs);
        let failed: Vec<&Subject> = checks.iter().filter(|c| !c.verdict.ok()).map(|c| &c.subject).collect();
        assert_eq!(failed.len(), 9, "{checks:#?}");
        // Just inside the 15% of seed 0 passes; just outside fails.
        let edge = |scale: f64| {
            let checks = compare(&refs()[2..], &[run(ModelKind::Edae, 0, scale, 0.1)]);
            checks[0].verdict
        };
        assert_eq!(edge(0.5 * 1.149), Verdict::Within);
        assert_eq!(edge(0.5 * 1.151), Verdict::Outside);
        assert_eq!(edge(0.5 * 0.851), Verdict::Within);
        assert_eq!(edge(0.5 * 0.849), Verdict::Outside);
    }

    #[test]
    fn test_metrics_compare_means_of_the_same_budget() {
        let test = |ours: f64| {
            let checks = compare(&refs(), &[run(ModelKind::Edae, 0, 0.5, ours)]);
            checks.into_iter().find(|c| matches!(c.subject, Subject::Test { .. })).unwrap()
        };
        assert!(test(0.109).verdict.ok() && test(0.091).verdict.ok());
        assert!(!test(0.111).verdict.ok() && !test(0.089).verdict.ok());
        // No reference run with that budget: no test check.
        let mut short = run(ModelKind::Edae, 0, 0.5, 0.1);
        short.epochs_planned = 20;
        assert!(compare(&refs(), &[short]).iter().all(|c| matches!(c.subject, Subject::Curve { .. })));
        let json = test(0.1).to_json();
        assert_eq!(json["metric"], "test_state_pred_loss");
        assert_eq!(json["dha"][0]["best_epoch"], 90);
        assert_eq!(json["ok"], true);
    }

    #[test]
    fn curves_only_compare_epochs_both_sides_have() {
        let mut early = run(ModelKind::Dae, 0, 1.0, 0.2);
        early.history.truncate(30);
        let checks = compare(&refs(), &[early]);
        let epochs: Vec<u32> = checks
            .iter()
            .filter_map(|c| match c.subject {
                Subject::Curve { epoch, .. } => Some(epoch),
                Subject::Test { .. } => None,
            })
            .collect();
        assert_eq!(epochs, [10, 20, 10, 20]);
        let json = checks[0].to_json();
        assert_eq!((json["metric"].as_str(), json["epoch"].as_u64()), (Some("train_loss"), Some(10)));
        assert_eq!(json["reference"].as_array().unwrap().len(), 2);
    }

    #[test]
    fn bands_are_mean_and_range_per_epoch() {
        let b = band(&[vec![(1, 1.0), (2, 3.0)], vec![(2, 5.0), (3, 2.0)]]);
        assert_eq!(b.len(), 3);
        assert_eq!(b[1], BandPoint { epoch: 2, mean: 4.0, lo: 3.0, hi: 5.0, runs: 2 });
        assert_eq!(b[2].runs, 1);
    }

    #[test]
    fn the_reference_seed_zero_run_sets_the_configuration() {
        let mut r = refs();
        let mut long = reference("dae", 0, 1.0, None);
        long.config.max_epochs = 600;
        r.push(long);
        assert_eq!(reference_for(&r, ModelKind::Dae).unwrap().config.max_epochs, 600);
        assert!(reference_for(&r, ModelKind::DaeAug).is_none());
        let spec = job_for(&r[0], ("reference/c10_state30", &[3, 5]), ModelKind::Edae, 7, 40).unwrap();
        assert_eq!((spec.seed, spec.training.epochs, spec.model.kind), (7, 40, ModelKind::Edae));
        assert_eq!(spec.model.hidden, 128);
    }
}
