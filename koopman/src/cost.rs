//! What a run will cost before it runs: its work counted from its configuration and dataset,
//! this machine's speed on that work measured in a few steps, and the seconds they predict
//! (`dha estimate`).
//!
//! A run's time is, to within a few percent (koopman/BENCHMARKS.md, "Where a job's time goes"):
//! - the dataset (generated or read once),
//! - `epochs x windows / batch` training steps, each costing in proportion to the matrix-product
//!   FLOPs of its windows and of the distinct states they share
//!   ([`crate::train::step_states`]): the fewer states the windows of a training split have,
//!   the more of them a batch's windows share,
//! - one validation pass per check (every `val_every` epochs and after the last), and
//! - one test pass.
//!
//! The step is timed on the run's own model, batch, horizon, precision and thread count, on
//! batches drawn from windows of trajectories shaped as the run's training split
//! ([`crate::perf::time_step_on`]), and scaled by the FLOPs of the steps of each run
//! ([`crate::perf::step_flops_on`]), counted on its own split's batches (the step runs at the
//! same rate whether its windows share states or not: `dha bench train --windows`). The
//! validation and test passes are timed on a prefix of the run's own evaluated trajectories
//! and scaled by their matrix-product FLOPs ([`crate::perf::eval_flops`]). Early stopping
//! is not predicted: the estimate is that of the full epoch budget, an upper bound for runs that
//! stop early.

use crate::config::{RunConfig, build_model};
use crate::data::{Dataset, Trajectory};
use crate::error::KoopmanError;
use crate::eval::{EvalWork, window_loss};
use crate::experiment::{Evaluation, evaluate_test, evaluated, series};
use crate::par::Threads;
use crate::perf::{eval_bf16_share, eval_flops, step_bf16_share, step_flops_on, time_step_on};
use crate::train::{StepOptions, step_states, stream, windows_of};

/// States of each trajectory prefix a pass is timed on: about four evaluation tasks.
const SAMPLE_STATES: usize = 4 * crate::eval::EVAL_WINDOWS;

/// The work of a run, counted from its configuration and dataset.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Workload {
    /// Training windows per epoch.
    pub train_windows: usize,
    pub batch: usize,
    /// Matrix-product FLOPs of the training steps of one epoch, over the steps of a full batch
    /// it holds (`train_windows / batch`): a step's mean.
    pub step_flops: f64,
    /// The epoch budget (early stopping may end the run sooner).
    pub epochs: u32,
    /// Validation checks in `epochs`.
    pub checks: u32,
    /// Matrix-product FLOPs of one validation pass and of the test pass.
    pub val_flops: f64,
    pub test_flops: f64,
    /// The shares of the steps' and of the validation passes' FLOPs that run in bf16 on this
    /// machine (0 at f32; [`crate::perf::step_bf16_share`], [`crate::perf::eval_bf16_share`]).
    /// The test pass is f32.
    #[serde(default)]
    pub step_bf16_share: f64,
    #[serde(default)]
    pub val_bf16_share: f64,
}

impl Workload {
    /// GFLOP of matrix products of the whole epoch budget, by part (`data` is 0): what
    /// [`predict`] turns into seconds, and what bounds a run from below on any machine at its
    /// peak rate.
    pub fn gflop(&self) -> Cost {
        let steps_per_epoch = self.train_windows as f64 / self.batch.max(1) as f64;
        Cost {
            data: 0.0,
            steps: f64::from(self.epochs) * steps_per_epoch * self.step_flops / 1e9,
            validation: f64::from(self.checks) * self.val_flops / 1e9,
            test: self.test_flops / 1e9,
        }
    }

    /// The least seconds the work can take on one core whose register-only peaks are `peaks`
    /// (f32, bf16 GFLOP/s: [`crate::perf::register_peaks`]), by part: every product at the peak
    /// of its precision ([`crate::perf::floor_seconds`]). No implementation of the same work
    /// runs faster on that core.
    pub fn floor(&self, peaks: (f64, f64)) -> Cost {
        let g = self.gflop();
        let at = |gflop: f64, share: f64| crate::perf::floor_seconds(gflop * 1e9, share, peaks);
        Cost {
            data: 0.0,
            steps: at(g.steps, self.step_bf16_share),
            validation: at(g.validation, self.val_bf16_share),
            test: at(g.test, 0.0),
        }
    }
}

/// This machine's speed on a run's work.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Speed {
    /// Seconds per GFLOP of matrix products of the training step.
    pub step_seconds_per_gflop: f64,
    /// Seconds per GFLOP of matrix products of the validation pass and of the test pass.
    pub val_seconds_per_gflop: f64,
    pub test_seconds_per_gflop: f64,
}

/// A run's predicted seconds by part ([`predict`]), or its GFLOP ([`Workload::gflop`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Cost {
    pub data: f64,
    pub steps: f64,
    pub validation: f64,
    pub test: f64,
}

impl Cost {
    pub fn total(&self) -> f64 {
        self.data + self.steps + self.validation + self.test
    }
}

/// Validation checks of a run of `epochs` validated every `val_every` epochs and after the last.
pub fn checks(epochs: u32, val_every: u32) -> u32 {
    let every = val_every.max(1);
    epochs / every + u32::from(!epochs.is_multiple_of(every))
}

/// The work of `config` on `data` (the dataset [`crate::experiment::load_dataset`] gives it).
pub fn workload(config: &RunConfig, data: &Dataset) -> Result<Workload, KoopmanError> {
    let t = &config.train.hyper;
    let model = build_model::<f32>(&config.model, &data.symmetry)?;
    let kind = config.model.kind;
    let lens = |ts: &[Trajectory], h: usize| -> Vec<usize> {
        evaluated(data, kind, ts).iter().map(Trajectory::len).filter(|&l| l > h).collect()
    };
    let train: usize = data.train.iter().map(|tr| tr.len().saturating_sub(t.horizon)).sum();
    // The shares in bf16 where this machine runs bf16 (else the job cannot run here: 0).
    let share = |p: crate::Precision, f: &dyn Fn(&crate::model::Model<f32>) -> f64| {
        model.with_precision(p).map_or(0.0, |m| f(&m))
    };
    let val_lens = lens(&data.val, t.eval_horizon);
    Ok(Workload {
        step_bf16_share: share(t.precision, &|m| step_bf16_share(m, t.batch_size.min(train.max(1)), t.horizon)),
        val_bf16_share: share(t.validation_precision, &|m| eval_bf16_share(m, &val_lens, t.eval_horizon)),
        train_windows: train,
        batch: t.batch_size,
        step_flops: epoch_step_flops(&model, data, t.batch_size, t.horizon) * t.batch_size as f64 / train.max(1) as f64,
        epochs: t.epochs,
        checks: checks(t.epochs, t.val_every),
        val_flops: eval_flops(&model, &val_lens, t.eval_horizon),
        test_flops: eval_flops(&model, &lens(&data.test, t.test_horizon), t.test_horizon),
    })
}

/// Epochs whose batches [`epoch_step_flops`] counts (their mean).
const COUNTED_EPOCHS: usize = 2;

/// Matrix-product FLOPs of one epoch's training steps on `data`'s training split (the mean over
/// [`COUNTED_EPOCHS`] shuffles): every batch's windows and the distinct states they share.
fn epoch_step_flops(model: &crate::model::Model<f32>, data: &Dataset, batch: usize, h: usize) -> f64 {
    use rand::seq::SliceRandom;
    let mut all = windows_of(data.train.iter().map(Trajectory::len), h);
    let (mut rng, mut sorted, mut flops) = (stream(0, 2), Vec::new(), 0.0);
    for _ in 0..COUNTED_EPOCHS {
        all.shuffle(&mut rng);
        for b in all.chunks(batch.max(1)) {
            flops += step_flops_on(model, b.len(), h, step_states(b, batch, h, &mut sorted));
        }
    }
    flops / COUNTED_EPOCHS as f64
}

/// Measures this machine's speed on `config`'s work for about `seconds` in all: training steps
/// of a full batch on its model and precision, its validation pass and its test pass on a prefix
/// of its own trajectories, on `config.train.threads` threads.
pub fn measure(config: &RunConfig, data: &Dataset, seconds: f64) -> Result<Speed, KoopmanError> {
    let (t, train) = (&config.train.hyper, &config.train);
    let sym = &data.symmetry;
    let model = build_model::<f32>(&config.model, sym)?;
    let stepped = model.with_precision(t.precision)?;
    let threads = Threads::new(train.threads)?;
    let lens: Vec<usize> = data.train.iter().map(Trajectory::len).collect();
    let on = (lens.as_slice(), t.batch_size);
    let element = crate::perf::timed_transform(config.model.kind, sym);
    let options = StepOptions { latent_weight: train.latent_weight, transform: element.as_deref() };
    let (step, states) = time_step_on(&stepped, on, t.horizon, options, &threads, seconds / 2.0);
    let windows = lens.iter().map(|l| l.saturating_sub(t.horizon)).sum::<usize>().min(t.batch_size);
    let step_gflop = step_flops_on(&model, windows, t.horizon, states.round() as usize) / 1e9;
    let params = model.init(&mut stream(train.seed, 1));
    let kind = config.model.kind;
    let map = (kind == crate::config::ModelKind::Edae).then(|| sym.to_model());

    // Validation: the first evaluated trajectories (cut to prefixes) up to the sample's states.
    let val = sample(&evaluated(data, kind, &data.val), t.eval_horizon, 1);
    let val_series = series(&val, data.state_dim(), map);
    let val_lens: Vec<usize> = val.iter().map(Trajectory::len).collect();
    let validated = model
        .with_precision(t.validation_precision)
        .map_err(crate::nn::precision::naming("training.validation_precision"))?;
    let val_seconds = threads.install(|par| {
        let mut work = EvalWork::new(&validated, t.eval_horizon);
        window_loss(&validated, &params, &val_series, train.latent_weight, &mut work, par);
        median_of(seconds / 4.0, || {
            window_loss(&validated, &params, &val_series, train.latent_weight, &mut work, par);
        })
    });

    // Test: the same through the test evaluation itself, on whole orbits of prefixes.
    let orbit = data.orbit.max(1);
    let mut cut = data.clone();
    cut.test = sample(&data.test, t.test_horizon, orbit);
    let test_lens: Vec<usize> = evaluated(&cut, kind, &cut.test).iter().map(Trajectory::len).collect();
    let how = Evaluation { horizon: t.test_horizon, threads: train.threads };
    // Once for its errors (and as a warm-up), then timed: the same call cannot fail again.
    evaluate_test(&model, &params, &cut, kind, how)?;
    let test_seconds = median_of(seconds / 4.0, || {
        evaluate_test(&model, &params, &cut, kind, how).map(drop).expect("succeeded on the same inputs above");
    });
    let per_gflop = |s: f64, flops: f64| s / (flops / 1e9).max(1e-12);
    Ok(Speed {
        step_seconds_per_gflop: step.seconds / step_gflop.max(1e-12),
        val_seconds_per_gflop: per_gflop(val_seconds, eval_flops(&model, &val_lens, t.eval_horizon)),
        test_seconds_per_gflop: per_gflop(test_seconds, eval_flops(&model, &test_lens, t.test_horizon)),
    })
}

/// Seconds predicted for `work` at `speed`, plus `data_seconds` for the dataset.
pub fn predict(work: &Workload, speed: &Speed, data_seconds: f64) -> Cost {
    let gflop = work.gflop();
    Cost {
        data: data_seconds,
        steps: gflop.steps * speed.step_seconds_per_gflop,
        validation: gflop.validation * speed.val_seconds_per_gflop,
        test: gflop.test * speed.test_seconds_per_gflop,
    }
}

/// Prefixes of the first trajectories of `ts` (whole groups of `group` consecutive ones, as an
/// orbit-augmented split holds them) holding about [`SAMPLE_STATES`] states each group, every one
/// longer than `h`.
fn sample(ts: &[Trajectory], h: usize, group: usize) -> Vec<Trajectory> {
    let mut out = Vec::new();
    let mut states = 0;
    for chunk in ts.chunks(group) {
        if states >= SAMPLE_STATES {
            break;
        }
        let len = chunk.iter().map(Trajectory::len).min().unwrap_or(0);
        if len <= h {
            continue;
        }
        let keep = len.min(SAMPLE_STATES + h);
        out.extend(chunk.iter().map(|tr| tr.prefix(keep)));
        states += keep;
    }
    out
}

/// The median of at least 3 repetitions of `f` over about `seconds` (as the step's timing).
fn median_of(seconds: f64, f: impl FnMut()) -> f64 {
    crate::perf::timed(3, seconds, f).seconds
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn checks_count_every_val_every_epochs_and_the_last() {
        assert_eq!(checks(300, 2), 150);
        assert_eq!(checks(5, 2), 3);
        assert_eq!(checks(1, 2), 1);
        assert_eq!(checks(0, 2), 0);
    }
}
