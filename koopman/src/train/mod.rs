//! The training loop: Adam on random mini-batches of windows, validation every `val_every`
//! epochs, early stopping with patience counted in validation checks, and the parameters of the
//! best validation check returned.
//!
//! Reproducible: the initialisation, the batch order and the augmentation draws come from
//! `seed` (three ChaCha8 streams), and every reduction has a fixed order that does not depend
//! on the thread count (see [`crate::par`]), so a run repeats bit for bit on one machine at any
//! number of threads.
//!
//! - [`step`]: the allocation-free [`Stepper`] (one optimisation step over a batch of windows)
//!   and the windows it reads.
//! - [`state`]: the [`TrainState`] a checkpoint holds and the [`Checkpointing`] of a run.
//! - here: the loop (epochs, validation, early stopping, the best checkpoint).

mod state;
mod step;

pub use state::{Boundary, CheckpointSink, Checkpointing, EpochProgress, TrainState};
pub(crate) use state::{Snapshot, check_state, state_from_f32, state_to_f32};
pub use step::*;

use std::time::Instant;

use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::config::TrainConfig;
use crate::error::KoopmanError;
use crate::eval::{EvalWork, Series, window_loss};
use crate::hooks::{EpochReport, Flow, Hooks, Progress};
use crate::model::{LossParts, Model};
use crate::par::Threads;
use crate::real::Real;

/// The outcome of training.
#[derive(Clone, Debug)]
pub struct Trained<T> {
    /// Parameters of the best validation check.
    pub params: Vec<T>,
    /// Epochs run.
    pub epochs: u32,
    pub best_epoch: u32,
    pub best_val_loss: f64,
    pub seconds: f64,
    /// Of `seconds`, those spent in validation checks.
    pub validation_seconds: f64,
    /// Every epoch's report.
    pub history: Vec<EpochReport>,
    /// Epochs this run did not train itself: those of the checkpoint it resumed from.
    pub resumed_epochs: Option<u32>,
}

/// What [`train`] trains on.
#[derive(Clone, Copy, Debug)]
pub struct TrainingData<'a, T> {
    pub train: &'a [Series<T>],
    /// Validated on every `val_every` epochs (and the last).
    pub val: &'a [Series<T>],
    /// The group's matrices in model coordinates (column-major, identity first) for DAE_aug,
    /// one drawn per batch; empty otherwise.
    pub augment: &'a [Vec<T>],
}

/// The three random streams of a run.
pub(crate) fn stream(seed: u64, stream: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(stream);
    rng
}

/// Trains `model` on `data.train`, validating on `data.val` and augmenting with
/// `data.augment` (DAE_aug). Runs on
/// `config.threads` threads (a pool of its own when more than one; the hooks are still called
/// on the calling thread).
pub fn train<T: Real>(
    model: &Model<T>,
    data: TrainingData<'_, T>,
    config: &TrainConfig,
    hooks: &mut Hooks<'_>,
) -> Result<Trained<T>, KoopmanError> {
    train_with(model, data, config, hooks, Checkpointing::default())
}

/// [`train`] with checkpoints: `checkpoints.resume` continues a run from a state its sink saved
/// (the epochs before it are reported again, from the state's history), and the sink is asked at
/// every batch boundary. Checkpoints are of `f32` runs only.
pub fn train_with<T: Real>(
    model: &Model<T>,
    data: TrainingData<'_, T>,
    config: &TrainConfig,
    hooks: &mut Hooks<'_>,
    checkpoints: Checkpointing<'_>,
) -> Result<Trained<T>, KoopmanError> {
    let threads = Threads::with_spare(config.threads, config.extra_threads.max())?;
    threads.run_with_hooks(hooks, |progress, _| train_loop(model, data, config, (progress, checkpoints)))
}

fn train_loop<T: Real>(
    model: &Model<T>,
    TrainingData { train, val, augment }: TrainingData<'_, T>,
    config: &TrainConfig,
    (progress, checkpoints): (&mut dyn Progress, Checkpointing<'_>),
) -> Result<Trained<T>, KoopmanError> {
    let start = Instant::now();
    // The job's threads and those lent to it now: read at every batch and validation check.
    let par = || crate::par::parallelism(config.threads + config.extra_threads.granted());
    let latent_weight = config.latent_weight;
    let mut validation_seconds = 0.0;
    let h = config.hyper.horizon;
    let mut all = windows(train, h);
    if all.is_empty() {
        return Err(KoopmanError::config(
            "training.horizon",
            format!("no training window of {} states fits the data", h + 1),
        ));
    }
    if let Some(short) = val.iter().find(|v| v.len <= config.hyper.eval_horizon) {
        return Err(KoopmanError::config(
            "training.eval_horizon",
            format!(
                "a validation trajectory has {} states, too few for windows of {}",
                short.len,
                config.hyper.eval_horizon + 1
            ),
        ));
    }
    let batch = config.hyper.batch_size.min(all.len()).max(1);
    let mut params = model.init(&mut stream(config.seed, 1));
    // The step and the validation pass run at their configured precisions; the test pass (and
    // every later evaluation) in f32.
    let stepped = model.with_precision(config.hyper.precision)?;
    let validated = model
        .with_precision(config.hyper.validation_precision)
        .map_err(crate::nn::precision::naming("training.validation_precision"))?;
    let mut order_rng = stream(config.seed, 2);
    let mut aug_rng = stream(config.seed, 3);
    let mut stepper = Stepper::new(&stepped, batch, h, config.hyper.lr);
    let mut eval = EvalWork::new(&validated, config.hyper.eval_horizon);
    let mut best = params.clone();
    let mut best_val = f64::INFINITY;
    let mut best_epoch = 0;
    let mut bad_checks = 0;
    let mut history = Vec::new();
    let mut epoch = 0;
    let mut resumed: Option<EpochProgress> = None;
    if let Some(state) = checkpoints.resume {
        let state = state_from_f32::<T>(state);
        check_state(&state, model.n_params(), &all)?;
        params.copy_from_slice(&state.params);
        stepper.adam.restore(&state.adam);
        all.copy_from_slice(&state.order);
        order_rng.set_word_pos(state.order_rng);
        aug_rng.set_word_pos(state.aug_rng);
        best.copy_from_slice(&state.best);
        (best_val, best_epoch, bad_checks) = (state.best_val, state.best_epoch, state.bad_checks);
        // Replayed: the epochs are done, whatever the caller answers.
        for report in &state.history {
            let _ = progress.epoch(report);
        }
        history = state.history.clone();
        epoch = state.epochs_done;
        resumed = state.in_epoch;
        let stopped_here = config.stop.filter(|s| checks_in(&history) >= s.checks);
        if let (None, Some(stop)) = (resumed, stopped_here)
            && stop.pause
        {
            // Resumed at the pause itself: it is where the run stands.
            return Err(KoopmanError::Paused { checks: checks_in(&history), epoch });
        }
        if resumed.is_none()
            && epoch > 0
            && (epoch >= config.hyper.epochs || stopped_early(&history, config) || stopped_here.is_some())
        {
            // The run had ended: nothing left but its result.
            return Ok(Trained {
                params: best,
                epochs: epoch,
                best_epoch,
                best_val_loss: best_val,
                seconds: 0.0,
                validation_seconds: 0.0,
                history,
                resumed_epochs: Some(epoch),
            });
        }
    }
    // The run's state where the loop stands, for a checkpoint.
    macro_rules! now {
        () => {
            Snapshot {
                params: &params,
                adam: &stepper.adam.state(),
                order: &all,
                order_rng: order_rng.get_word_pos(),
                aug_rng: aug_rng.get_word_pos(),
                best: &best,
                best_val,
                best_epoch,
                bad_checks,
                history: &history,
            }
        };
    }
    let snapshot =
        |epochs_done: u32, in_epoch: Option<EpochProgress>, s: &Snapshot<'_, T>| -> Option<TrainState<f32>> {
            state_to_f32(TrainState {
                epochs_done,
                in_epoch,
                params: s.params.to_vec(),
                adam: s.adam.clone(),
                order: s.order.to_vec(),
                order_rng: s.order_rng,
                aug_rng: s.aug_rng,
                best: s.best.to_vec(),
                best_val: s.best_val,
                best_epoch: s.best_epoch,
                bad_checks: s.bad_checks,
                history: s.history.to_vec(),
            })
        };
    while epoch < config.hyper.epochs {
        epoch += 1;
        let (mut sum, mut seen, skip) = match resumed.take() {
            Some(p) => (p.sum, p.seen, p.batches),
            None => {
                all.shuffle(&mut order_rng);
                (LossParts::default(), 0usize, 0)
            }
        };
        for (bi, chunk) in all.chunks(batch).enumerate().skip(skip) {
            if progress.cancelled() {
                return Err(KoopmanError::Cancelled);
            }
            if bi > skip
                && let Some(sink) = checkpoints.sink
                && sink.due(Boundary { epochs_done: epoch - 1, end_of_epoch: false })
            {
                let s = now!();
                if let Some(state) = snapshot(epoch - 1, Some(EpochProgress { batches: bi, sum, seen }), &s) {
                    sink.save(&state);
                }
            }
            let b = chunk.len();
            let g = if augment.is_empty() {
                None
            } else {
                let i = aug_rng.random_range(0..augment.len());
                // The identity changes nothing: skip its product, as the reference does.
                (i != 0).then(|| augment[i].as_slice())
            };
            let loss = stepper.step_on(
                &stepped,
                &mut params,
                (train, chunk),
                StepOptions { latent_weight, transform: g },
                par(),
            );
            if !loss.total.is_finite() {
                return Err(KoopmanError::Diverged { epoch, what: "training loss", value: loss.total });
            }
            let wb = b as f64;
            sum.total += loss.total * wb;
            sum.reconstruction += loss.reconstruction * wb;
            sum.prediction += loss.prediction * wb;
            sum.latent += loss.latent * wb;
            seen += b;
        }
        let s = seen as f64;
        let parts = LossParts {
            total: sum.total / s,
            reconstruction: sum.reconstruction / s,
            prediction: sum.prediction / s,
            latent: sum.latent / s,
        };
        let validate = epoch % config.hyper.val_every == 0 || epoch == config.hyper.epochs;
        let mut val_loss = None;
        if validate {
            if progress.cancelled() {
                return Err(KoopmanError::Cancelled);
            }
            let checked = Instant::now();
            let parts = window_loss(&validated, &params, val, latent_weight, &mut eval, par());
            validation_seconds += checked.elapsed().as_secs_f64();
            let v = parts.total;
            if !v.is_finite() {
                return Err(KoopmanError::Diverged { epoch, what: "validation loss", value: v });
            }
            val_loss = Some(parts);
            if v < best_val {
                best_val = v;
                best_epoch = epoch;
                best.copy_from_slice(&params);
                bad_checks = 0;
            } else {
                bad_checks += 1;
            }
        }
        let report = EpochReport {
            epoch,
            train_loss: parts.total,
            parts,
            val_loss,
            best_val_loss: best_val,
            elapsed: start.elapsed().as_secs_f64(),
        };
        let flow = progress.epoch(&report);
        history.push(report);
        if flow == Flow::Stop || (validate && bad_checks >= config.hyper.patience) {
            break;
        }
        if validate
            && epoch < config.hyper.epochs
            && let Some(stop) = config.stop
            && checks_in(&history) >= stop.checks
        {
            if !stop.pause {
                break;
            }
            if let Some(sink) = checkpoints.sink {
                let s = now!();
                if let Some(state) = snapshot(epoch, None, &s) {
                    sink.save(&state);
                }
            }
            return Err(KoopmanError::Paused { checks: checks_in(&history), epoch });
        }
        if epoch < config.hyper.epochs
            && let Some(sink) = checkpoints.sink
            && sink.due(Boundary { epochs_done: epoch, end_of_epoch: true })
        {
            let s = now!();
            if let Some(state) = snapshot(epoch, None, &s) {
                sink.save(&state);
            }
        }
    }
    Ok(Trained {
        params: best,
        epochs: epoch,
        best_epoch,
        best_val_loss: best_val,
        seconds: start.elapsed().as_secs_f64(),
        validation_seconds,
        history,
        resumed_epochs: checkpoints.resume.map(|s| s.epochs_done),
    })
}

/// The validation checks a history holds.
fn checks_in(history: &[EpochReport]) -> u32 {
    history.iter().filter(|r| r.val_loss.is_some()).count() as u32
}

/// Whether a run with this history stopped early (patience used up at its last check).
fn stopped_early(history: &[EpochReport], config: &TrainConfig) -> bool {
    let mut bad = 0;
    let mut best = f64::INFINITY;
    for r in history {
        if let Some(v) = r.val_loss {
            if v.total < best {
                best = v.total;
                bad = 0;
            } else {
                bad += 1;
            }
        }
    }
    history.last().is_some_and(|r| r.val_loss.is_some()) && bad >= config.hyper.patience
}
