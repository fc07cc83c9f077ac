//! Evaluation on whole trajectories: the validation loss, the test metrics and the Koopman
//! spectrum.
//!
//! Every window of `H + 1` consecutive states of a trajectory is evaluated (stride 1, as the
//! reference's context windows). Windows overlap, so each state is encoded and reconstructed
//! once per trajectory; only the predictions `dec(K^t z_s (+ affine terms))`, one per window and
//! step, are computed per window, all windows of a chunk advancing together.

use faer::Par;

use crate::data::{Observable, ObservableKind, Standardization};
use crate::model::Model;
use crate::nn::NetWork;
use crate::real::Real;

/// A trajectory in model coordinates and precision: `dim x len`, column-major.
#[derive(Clone, Debug, PartialEq)]
pub struct Series<T> {
    pub len: usize,
    pub data: Vec<T>,
}

impl<T: Real> Series<T> {
    /// From f64 states, optionally mapped by the `dim x dim` column-major matrix `map`.
    pub fn from_f64(dim: usize, states: &[f64], map: Option<&[f64]>) -> Series<T> {
        let len = states.len() / dim;
        let data = match map {
            None => states.iter().map(|&v| T::of(v)).collect(),
            Some(m) => {
                let mut out = vec![T::ZERO; states.len()];
                for (x, y) in states.chunks_exact(dim).zip(out.chunks_exact_mut(dim)) {
                    for (i, yi) in y.iter_mut().enumerate() {
                        *yi = T::of((0..dim).map(|j| m[j * dim + i] * x[j]).sum());
                    }
                }
                out
            }
        };
        Series { len, data }
    }
}

/// Buffers for evaluating trajectories of up to `max_len` states, `cap` columns at a time.
#[derive(Clone, Debug)]
pub struct EvalWork<T> {
    cap: usize,
    z_all: Vec<T>,
    za: Vec<T>,
    zb: Vec<T>,
    xhat: Vec<T>,
    enc: NetWork<T>,
    dec: NetWork<T>,
}

impl<T: Real> EvalWork<T> {
    pub fn new(model: &Model<T>, cap: usize, max_len: usize) -> EvalWork<T> {
        let (dx, dz) = (model.state_dim(), model.latent_dim());
        EvalWork {
            cap,
            z_all: vec![T::ZERO; dz * max_len],
            za: vec![T::ZERO; dz * cap],
            zb: vec![T::ZERO; dz * cap],
            xhat: vec![T::ZERO; dx * cap],
            enc: model.encoder().workspace(cap),
            dec: model.decoder().workspace(cap),
        }
    }
}

/// One evaluated state of a trajectory.
pub enum Visit<'a, T> {
    /// The reconstruction `dec(enc(x_f))` of frame `f`.
    Reconstruction { frame: usize, truth: &'a [T], estimate: &'a [T] },
    /// The prediction of window `window` (first state `window`) at step `t >= 1`, and the latent
    /// error `||z_{window + t} - z_hat_t||`.
    Prediction { window: usize, t: usize, truth: &'a [T], estimate: &'a [T], latent_error: f64 },
}

/// Evaluates every window of `h + 1` states of `traj` (`len > h`), calling `visit` for every
/// reconstruction (frames in order) and then every prediction (windows in chunks, steps in order).
pub fn visit_trajectory<T: Real>(
    model: &Model<T>,
    params: &[T],
    traj: &Series<T>,
    h: usize,
    work: &mut EvalWork<T>,
    par: Par,
    visit: &mut dyn FnMut(Visit<'_, T>),
) {
    let (dx, dz) = (model.state_dim(), model.latent_dim());
    let len = traj.len;
    assert!(len > h && work.z_all.len() >= dz * len, "trajectory longer than the evaluation buffers");
    let cap = work.cap;
    let mut f0 = 0;
    while f0 < len {
        let n = cap.min(len - f0);
        let x = &traj.data[f0 * dx..(f0 + n) * dx];
        model.encode(params, x, &mut work.z_all[f0 * dz..(f0 + n) * dz], n, &mut work.enc, par);
        model.decode(params, &work.z_all[f0 * dz..(f0 + n) * dz], &mut work.xhat[..n * dx], n, &mut work.dec, par);
        for j in 0..n {
            visit(Visit::Reconstruction {
                frame: f0 + j,
                truth: &x[j * dx..(j + 1) * dx],
                estimate: &work.xhat[j * dx..(j + 1) * dx],
            });
        }
        f0 += n;
    }
    let windows = len - h;
    let mut s0 = 0;
    while s0 < windows {
        let nw = cap.min(windows - s0);
        work.za[..nw * dz].copy_from_slice(&work.z_all[s0 * dz..(s0 + nw) * dz]);
        for t in 1..=h {
            model.advance(params, &work.za[..nw * dz], &mut work.zb[..nw * dz], nw, par);
            std::mem::swap(&mut work.za, &mut work.zb);
            model.decode(params, &work.za[..nw * dz], &mut work.xhat[..nw * dx], nw, &mut work.dec, par);
            for w in 0..nw {
                let f = s0 + w + t;
                let zt = &work.z_all[f * dz..(f + 1) * dz];
                let zh = &work.za[w * dz..(w + 1) * dz];
                let latent_error = zt.iter().zip(zh).map(|(&a, &b)| (a - b).f64().powi(2)).sum::<f64>().sqrt();
                visit(Visit::Prediction {
                    window: s0 + w,
                    t,
                    truth: &traj.data[f * dx..(f + 1) * dx],
                    estimate: &work.xhat[w * dx..(w + 1) * dx],
                    latent_error,
                });
            }
        }
        s0 += nw;
    }
}

pub(crate) fn dist<T: Real>(a: &[T], b: &[T]) -> f64 {
    a.iter().zip(b).map(|(&x, &y)| (x - y).f64().powi(2)).sum::<f64>().sqrt()
}

/// The training loss of SPEC 2 averaged over every window of `h + 1` states of every
/// trajectory (the validation loss).
pub fn window_loss<T: Real>(
    model: &Model<T>,
    params: &[T],
    trajs: &[Series<T>],
    h: usize,
    latent_weight: f64,
    work: &mut EvalWork<T>,
    par: Par,
) -> f64 {
    let coef = latent_weight * model.gamma();
    let mut total = 0.0;
    let mut count = 0usize;
    for traj in trajs {
        let windows = traj.len - h;
        let mut sum = 0.0;
        visit_trajectory(model, params, traj, h, work, par, &mut |v| match v {
            Visit::Reconstruction { frame, truth, estimate } => {
                // Frame f is state t = f - s of the windows s in [f - h, f]; window f counts its
                // reconstruction twice (t = 0 of both terms).
                let uses = frame.min(windows - 1) + 1 - frame.saturating_sub(h) + usize::from(frame < windows);
                sum += uses as f64 * dist(truth, estimate);
            }
            Visit::Prediction { truth, estimate, latent_error, .. } => {
                sum += dist(truth, estimate) + coef * latent_error;
            }
        });
        total += sum;
        count += windows * (h + 1);
    }
    total / count as f64
}

/// The Koopman eigenvalues `(re, im, isotypic subspace)`, one block of `K` per isotypic
/// subspace of the latent space (one block `"all"` for a model without symmetry).
pub fn koopman_eigenvalues<T: Real>(model: &Model<T>, params: &[T]) -> Result<Vec<(f64, f64, String)>, String> {
    let k = model.koopman();
    let w = k.dense_matrix(params);
    let dz = model.latent_dim();
    let layout = model.latent_layout();
    let mut out = Vec::new();
    for b in layout.blocks() {
        let n = b.dim();
        let block = faer::Mat::<f64>::from_fn(n, n, |i, j| w[(b.offset + j) * dz + b.offset + i]);
        let eig = block.eigenvalues().map_err(|e| format!("eigenvalues of the {} block of K: {e:?}", layout.irreps().irreps[b.irrep].id))?;
        let id = &layout.irreps().irreps[b.irrep].id;
        out.extend(eig.into_iter().map(|c| (c.re, c.im, id.clone())));
    }
    Ok(out)
}

/// How to bring model coordinates back to original units, for per-observable errors.
#[derive(Clone, Debug)]
pub struct Units<'a> {
    /// `dim x dim` column-major: dataset coordinates = `to_dataset` model coordinates (`None`:
    /// the model reads dataset coordinates).
    pub to_dataset: Option<&'a [f64]>,
    pub standardization: Option<&'a Standardization>,
    pub observables: &'a [Observable],
}

impl Units<'_> {
    fn original<T: Real>(&self, x: &[T], out: &mut [f64]) {
        let d = x.len();
        match self.to_dataset {
            None => {
                for (o, &v) in out.iter_mut().zip(x) {
                    *o = v.f64();
                }
            }
            Some(m) => {
                for (i, o) in out.iter_mut().enumerate() {
                    *o = (0..d).map(|j| m[j * d + i] * x[j].f64()).sum();
                }
            }
        }
        if let Some(s) = self.standardization {
            s.undo(out);
        }
    }
}

/// Test metrics over every window of `h + 1` states (t = 0 included).
#[derive(Clone, Debug, PartialEq)]
pub struct TestMetrics {
    /// Mean over windows and t = 0..=h of `||x_t - x_hat_t||` (the paper's metric).
    pub state_pred_loss: f64,
    /// Mean over windows, steps and coordinates of the squared error.
    pub mse: f64,
    /// Mean over windows of `||x_t - x_hat_t||`, for each t.
    pub per_step: Vec<f64>,
    /// `(name, mse, mean error)` in original units, for structured states.
    pub observables: Vec<(String, f64, f64)>,
    pub windows: usize,
}

fn wrap(a: f64) -> f64 {
    let two_pi = 2.0 * std::f64::consts::PI;
    let r = a.rem_euclid(two_pi);
    if r > std::f64::consts::PI { r - two_pi } else { r }
}

/// Errors of one observable: `(sum of squared errors, coordinates, error norm)`.
fn observable_error(o: &Observable, truth: &[f64], est: &[f64]) -> (f64, usize, f64) {
    let (t, e) = (&truth[o.range.clone()], &est[o.range.clone()]);
    match o.kind {
        ObservableKind::Plain => {
            let sq: f64 = t.iter().zip(e).map(|(a, b)| (a - b).powi(2)).sum();
            (sq, t.len(), sq.sqrt())
        }
        ObservableKind::AnglePairs => {
            let sq: f64 = t
                .chunks_exact(2)
                .zip(e.chunks_exact(2))
                .map(|(a, b)| wrap(b[1].atan2(b[0]) - a[1].atan2(a[0])).powi(2))
                .sum();
            (sq, t.len() / 2, sq.sqrt())
        }
    }
}

/// The test metrics of `params` on `trajs` with windows of horizon `h`.
pub fn test_metrics<T: Real>(
    model: &Model<T>,
    params: &[T],
    trajs: &[Series<T>],
    h: usize,
    units: &Units<'_>,
    work: &mut EvalWork<T>,
    par: Par,
) -> TestMetrics {
    let dx = model.state_dim();
    let mut norm = vec![0.0; h + 1];
    let mut sq = 0.0;
    let n_obs = units.observables.len();
    let mut obs_sq = vec![0.0; n_obs];
    let mut obs_norm = vec![0.0; n_obs];
    let mut obs_coords = vec![0usize; n_obs];
    let mut windows = 0;
    let (mut a, mut b) = (vec![0.0; dx], vec![0.0; dx]);
    for traj in trajs {
        let w = traj.len - h;
        windows += w;
        let mut record = |t: usize, truth: &[T], est: &[T]| {
            let e = dist(truth, est);
            norm[t] += e;
            sq += e * e;
            if n_obs > 0 {
                units.original(truth, &mut a);
                units.original(est, &mut b);
                for (i, o) in units.observables.iter().enumerate() {
                    let (s, c, n) = observable_error(o, &a, &b);
                    obs_sq[i] += s;
                    obs_coords[i] = c;
                    obs_norm[i] += n;
                }
            }
        };
        visit_trajectory(model, params, traj, h, work, par, &mut |v| match v {
            Visit::Reconstruction { frame, truth, estimate } => {
                if frame < w {
                    record(0, truth, estimate);
                }
            }
            Visit::Prediction { t, truth, estimate, .. } => record(t, truth, estimate),
        });
    }
    let per_window = windows as f64;
    let samples = per_window * (h + 1) as f64;
    TestMetrics {
        state_pred_loss: norm.iter().sum::<f64>() / samples,
        mse: sq / (samples * dx as f64),
        per_step: norm.iter().map(|n| n / per_window).collect(),
        observables: units
            .observables
            .iter()
            .enumerate()
            .map(|(i, o)| (o.name.clone(), obs_sq[i] / (samples * obs_coords[i].max(1) as f64), obs_norm[i] / samples))
            .collect(),
        windows,
    }
}
