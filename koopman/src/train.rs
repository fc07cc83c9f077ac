//! The training loop: Adam on random mini-batches of windows, validation every `val_every`
//! epochs, early stopping with patience counted in validation checks, and the parameters of the
//! best validation check returned.
//!
//! Reproducible: the initialisation, the batch order and the augmentation draws come from
//! `seed` (three ChaCha8 streams), every reduction has a fixed order, and the matrix products
//! are deterministic for a given thread count, so a run repeats bit for bit on one machine.
//!
//! The training step ([`Stepper::step`]) allocates nothing: every buffer is sized once for the
//! largest batch.

use std::time::Instant;

use faer::{Accum, Par};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::config::TrainConfig;
use crate::error::KoopmanError;
use crate::eval::{EvalWork, Series, window_loss};
use crate::model::{LossParts, Model, StepWork};
use crate::nn::mat::{gemm, mat, mat_mut};
use crate::optim::Adam;
use crate::real::Real;

/// Columns evaluated at once during validation and test.
pub const EVAL_CHUNK: usize = 2048;

/// Everything one optimisation step needs, allocated once.
#[derive(Clone, Debug)]
pub struct Stepper<T> {
    work: StepWork<T>,
    x: Vec<T>,
    xg: Vec<T>,
    grads: Vec<T>,
    adam: Adam<T>,
}

impl<T: Real> Stepper<T> {
    pub fn new(model: &Model<T>, windows: usize, horizon: usize, lr: f64) -> Stepper<T> {
        let n = model.state_dim() * windows * (horizon + 1);
        Stepper {
            work: model.step_work(windows, horizon),
            x: vec![T::ZERO; n],
            xg: vec![T::ZERO; n],
            grads: vec![T::ZERO; model.n_params()],
            adam: Adam::new(model.n_params(), lr),
        }
    }

    /// The batch buffer: `|X| x B(H+1)`, time-major (column `t B + b` is `x_t` of window `b`).
    pub fn batch_mut(&mut self) -> &mut [T] {
        &mut self.x
    }

    /// One Adam step on the first `b` windows of the batch buffer, first transformed by the
    /// `|X| x |X|` matrix `g` (column-major) when given. Returns the batch loss (before the
    /// update).
    pub fn step(&mut self, model: &Model<T>, params: &mut [T], b: usize, latent_weight: f64, g: Option<&[T]>, par: Par) -> LossParts {
        let dx = model.state_dim();
        let n = b * (self.work.horizon() + 1);
        let x: &[T] = match g {
            Some(g) => {
                gemm(mat_mut(&mut self.xg, dx, n), Accum::Replace, mat(g, dx, dx), mat(&self.x, dx, n), T::ONE, par);
                &self.xg
            }
            None => &self.x,
        };
        self.grads.fill(T::ZERO);
        let loss = model.loss(params, Some(&mut self.grads), x, b, latent_weight, &mut self.work, par);
        if loss.total.is_finite() {
            self.adam.update(params, &self.grads);
        }
        loss
    }
}

/// Copies windows `(trajectory, first state)` of `h + 1` states into `out`, time-major.
pub fn fill_batch<T: Real>(dim: usize, trajs: &[Series<T>], windows: &[(u32, u32)], h: usize, out: &mut [T]) {
    let b = windows.len();
    for t in 0..=h {
        for (j, &(i, s)) in windows.iter().enumerate() {
            let f = s as usize + t;
            let src = &trajs[i as usize].data[f * dim..(f + 1) * dim];
            out[(t * b + j) * dim..(t * b + j + 1) * dim].copy_from_slice(src);
        }
    }
}

/// `(trajectory, first state)` of every window of `h + 1` states.
pub fn windows<T>(trajs: &[Series<T>], h: usize) -> Vec<(u32, u32)> {
    let mut out = Vec::new();
    for (i, t) in trajs.iter().enumerate() {
        for s in 0..t.len.saturating_sub(h) {
            out.push((i as u32, s as u32));
        }
    }
    out
}

/// One epoch's summary, passed to the progress hook.
#[derive(Clone, Debug, PartialEq)]
pub struct EpochReport {
    /// 1-based.
    pub epoch: u32,
    /// Mean training loss over the epoch's windows.
    pub train_loss: f64,
    /// Mean of the three loss terms over the epoch.
    pub parts: LossParts,
    /// Set on the epochs with a validation check.
    pub val_loss: Option<f64>,
    /// Best validation loss so far (infinite before the first check).
    pub best_val_loss: f64,
    /// Seconds since training started.
    pub elapsed: f64,
}

/// How a caller follows and stops a run.
pub struct Hooks<'a> {
    /// Called after every epoch.
    pub on_epoch: &'a mut dyn FnMut(&EpochReport),
    /// Polled between mini-batches; `true` stops the run with [`KoopmanError::Cancelled`].
    pub cancelled: &'a dyn Fn() -> bool,
}

impl std::fmt::Debug for Hooks<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Hooks")
    }
}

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
    /// Every epoch's report.
    pub history: Vec<EpochReport>,
}

/// The three random streams of a run.
pub(crate) fn stream(seed: u64, stream: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(stream);
    rng
}

/// Trains `model` on `train`, validating on `val`; `augment` holds the group's matrices in
/// model coordinates (column-major, identity first) for DAE_aug, empty otherwise.
pub fn train<T: Real>(
    model: &Model<T>,
    train: &[Series<T>],
    val: &[Series<T>],
    config: &TrainConfig,
    latent_weight: f64,
    augment: &[Vec<T>],
    hooks: &mut Hooks<'_>,
) -> Result<Trained<T>, KoopmanError> {
    let start = Instant::now();
    let h = config.horizon;
    let mut all = windows(train, h);
    if all.is_empty() {
        return Err(KoopmanError::config("training.horizon", format!("no training window of {} states fits the data", h + 1)));
    }
    if let Some(short) = val.iter().find(|v| v.len <= config.eval_horizon) {
        return Err(KoopmanError::config(
            "training.eval_horizon",
            format!("a validation trajectory has {} states, too few for windows of {}", short.len, config.eval_horizon + 1),
        ));
    }
    let par = config.par();
    let batch = config.batch_size.min(all.len()).max(1);
    let mut params = model.init(&mut stream(config.seed, 1));
    let mut order_rng = stream(config.seed, 2);
    let mut aug_rng = stream(config.seed, 3);
    let mut stepper = Stepper::new(model, batch, h, config.lr);
    let max_len = val.iter().map(|v| v.len).max().unwrap_or(0);
    let mut eval = EvalWork::new(model, EVAL_CHUNK, max_len);
    let mut best = params.clone();
    let mut best_val = f64::INFINITY;
    let mut best_epoch = 0;
    let mut bad_checks = 0;
    let mut history = Vec::new();
    let mut epoch = 0;
    while epoch < config.epochs {
        epoch += 1;
        all.shuffle(&mut order_rng);
        let mut sum = LossParts::default();
        let mut seen = 0usize;
        for chunk in all.chunks(batch) {
            if (hooks.cancelled)() {
                return Err(KoopmanError::Cancelled);
            }
            let b = chunk.len();
            fill_batch(model.state_dim(), train, chunk, h, stepper.batch_mut());
            let g = if augment.is_empty() {
                None
            } else {
                let i = aug_rng.random_range(0..augment.len());
                // The identity changes nothing: skip its product, as the reference does.
                (i != 0).then(|| augment[i].as_slice())
            };
            let loss = stepper.step(model, &mut params, b, latent_weight, g, par);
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
        let validate = epoch % config.val_every == 0 || epoch == config.epochs;
        let mut val_loss = None;
        if validate {
            if (hooks.cancelled)() {
                return Err(KoopmanError::Cancelled);
            }
            let v = window_loss(model, &params, val, config.eval_horizon, latent_weight, &mut eval, par);
            if !v.is_finite() {
                return Err(KoopmanError::Diverged { epoch, what: "validation loss", value: v });
            }
            val_loss = Some(v);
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
        (hooks.on_epoch)(&report);
        history.push(report);
        if validate && bad_checks >= config.patience {
            break;
        }
    }
    Ok(Trained { params: best, epochs: epoch, best_epoch, best_val_loss: best_val, seconds: start.elapsed().as_secs_f64(), history })
}
