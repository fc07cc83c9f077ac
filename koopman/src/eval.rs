//! Evaluation on whole trajectories: the validation loss, the test metrics and the Koopman
//! spectrum.
//!
//! Every window of `H + 1` consecutive states of a trajectory is evaluated (stride 1, as the
//! reference's context windows). Windows overlap, so each state is encoded and reconstructed
//! once; only the predictions `dec(K^t z_s (+ affine terms))`, one per window and step, are
//! computed per window, all windows of a task advancing together.
//!
//! The work is split into tasks of [`EVAL_WINDOWS`] windows of one trajectory (a task encodes
//! the `EVAL_WINDOWS + H` states its windows touch and reconstructs the states it owns). Tasks
//! run in parallel when asked, each into its own partial sums, which are added in task order:
//! the result does not depend on the thread count (see [`crate::par`]).

use std::sync::Mutex;

use faer::{MatRef, Par};

use crate::data::{Observable, ObservableKind, Standardization};
use crate::model::{LossParts, LossSums, Model};
use crate::nn::mat::{feature_major, feature_major_mut, row_of, to_feature_major};
use crate::nn::{NetWork, Weights};
use crate::par::{run_tasks, workers};
use crate::real::Real;

/// Windows per evaluation task.
pub const EVAL_WINDOWS: usize = 256;

/// A trajectory in model coordinates and precision: `dim x len`, column-major (sample-major:
/// state `f` at `f dim ..`).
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

/// The buffers of one evaluation worker (a task of up to `EVAL_WINDOWS` windows of horizon `h`).
#[derive(Clone, Debug)]
struct EvalBufs<T> {
    /// The horizon the buffers are for.
    h: usize,
    x: Vec<T>,
    z: Vec<T>,
    za: Vec<T>,
    zb: Vec<T>,
    xhat: Vec<T>,
    dist: Vec<f64>,
    latent: Vec<f64>,
    enc: NetWork<T>,
    dec: NetWork<T>,
}

/// Buffers for evaluating windows of horizon `h` (per worker, made on first use).
#[derive(Clone, Debug)]
pub struct EvalWork<T> {
    h: usize,
    dense: Vec<T>,
    bufs: Vec<EvalBufs<T>>,
}

impl<T: Real> EvalWork<T> {
    pub fn new(model: &Model<T>, h: usize) -> EvalWork<T> {
        EvalWork { h, dense: vec![T::ZERO; model.n_dense()], bufs: Vec::new() }
    }

    pub fn horizon(&self) -> usize {
        self.h
    }

    fn ensure(&mut self, model: &Model<T>, n: usize) {
        let (dx, dz) = (model.state_dim(), model.latent_dim());
        let nf = EVAL_WINDOWS + self.h;
        while self.bufs.len() < n {
            self.bufs.push(EvalBufs {
                h: self.h,
                x: vec![T::ZERO; dx * nf],
                z: vec![T::ZERO; dz * nf],
                za: vec![T::ZERO; dz * EVAL_WINDOWS],
                zb: vec![T::ZERO; dz * EVAL_WINDOWS],
                xhat: vec![T::ZERO; dx * nf],
                dist: vec![0.0; nf],
                latent: vec![0.0; nf],
                enc: model.encoder().workspace(nf),
                dec: model.decoder().workspace(nf),
            });
        }
    }
}

/// A block of evaluated states of one trajectory (feature-major, one state per column).
pub enum Visit<'a, T> {
    /// The reconstructions `dec(enc(x_f))` of frames `first ..`; `dist[j]` is the error norm of
    /// column `j`.
    Reconstruction { traj: usize, first: usize, truth: MatRef<'a, T>, estimate: MatRef<'a, T>, dist: &'a [f64] },
    /// The predictions at step `t >= 1` of windows `first ..` (window = its first state), with
    /// error norms `dist` and latent errors `latent[j] = ||z_{first + j + t} - z_hat_t||`.
    Prediction {
        traj: usize,
        first: usize,
        t: usize,
        truth: MatRef<'a, T>,
        estimate: MatRef<'a, T>,
        dist: &'a [f64],
        latent: &'a [f64],
    },
}

/// `out[j] = ||a_j - b_j||` in f64.
fn col_dist<T: Real>(a: MatRef<'_, T>, b: MatRef<'_, T>, out: &mut [f64]) {
    let out = &mut out[..a.ncols()];
    out.fill(0.0);
    for f in 0..a.nrows() {
        for ((o, &x), &y) in out.iter_mut().zip(row_of(a, f)).zip(row_of(b, f)) {
            *o += (x - y).f64().powi(2);
        }
    }
    for o in out {
        *o = o.sqrt();
    }
}

/// One task: windows `s0 .. s1` of `traj`, and the reconstruction of frames `s0 .. s1` (of all
/// remaining frames when `last`).
fn run_task<T: Real>(
    model: &Model<T>,
    w: Weights<'_, T>,
    trajs: &[Series<T>],
    (i, s0, s1, last): (usize, usize, usize, bool),
    b: &mut EvalBufs<T>,
    visit: &mut dyn FnMut(Visit<'_, T>),
) {
    let h = b.h;
    let (dx, dz) = (model.state_dim(), model.latent_dim());
    let nf = s1 + h - s0;
    let nw = s1 - s0;
    let traj = &trajs[i];
    to_feature_major(&traj.data[s0 * dx..(s0 + nf) * dx], feature_major_mut(&mut b.x, dx, nf));
    let x = feature_major(&b.x, dx, nf);
    model.encode(w, x, feature_major_mut(&mut b.z, dz, nf), &mut b.enc, Par::Seq);
    let z = feature_major(&b.z, dz, nf);
    let nr = if last { nf } else { nw };
    model.decode(w, z.subcols(0, nr), feature_major_mut(&mut b.xhat, dx, nr), &mut b.dec, Par::Seq);
    col_dist(x.subcols(0, nr), feature_major(&b.xhat, dx, nr), &mut b.dist);
    visit(Visit::Reconstruction {
        traj: i,
        first: s0,
        truth: x.subcols(0, nr),
        estimate: feature_major(&b.xhat, dx, nr),
        dist: &b.dist[..nr],
    });
    for t in 1..=h {
        if t == 1 {
            model.advance(w, z.subcols(0, nw), feature_major_mut(&mut b.za, dz, nw), Par::Seq);
        } else {
            model.advance(w, feature_major(&b.zb, dz, nw), feature_major_mut(&mut b.za, dz, nw), Par::Seq);
        }
        let zh = feature_major(&b.za, dz, nw);
        model.decode(w, zh, feature_major_mut(&mut b.xhat, dx, nw), &mut b.dec, Par::Seq);
        let (truth, est) = (x.subcols(t, nw), feature_major(&b.xhat, dx, nw));
        col_dist(truth, est, &mut b.dist);
        col_dist(z.subcols(t, nw), zh, &mut b.latent);
        visit(Visit::Prediction {
            traj: i,
            first: s0,
            t,
            truth,
            estimate: est,
            dist: &b.dist[..nw],
            latent: &b.latent[..nw],
        });
        std::mem::swap(&mut b.za, &mut b.zb);
    }
}

/// Evaluates every window of `h + 1` states of every trajectory (each `len > h`, `h` the
/// horizon of `work`): per task, a fresh accumulator from `init`, fed by `visit`
/// (reconstructions first, then predictions by step); returns the accumulators in task order
/// (trajectories in order, windows in order).
pub fn visit_trajectories<T: Real, A: Send>(
    model: &Model<T>,
    params: &[T],
    trajs: &[Series<T>],
    work: &mut EvalWork<T>,
    par: Par,
    (init, visit): (impl Fn() -> A + Sync, impl Fn(&mut A, Visit<'_, T>) + Sync),
) -> Vec<A> {
    let h = work.h;
    let mut tasks = Vec::new();
    for (i, traj) in trajs.iter().enumerate() {
        assert!(traj.len > h, "a trajectory of {} states for windows of {}", traj.len, h + 1);
        let windows = traj.len - h;
        let mut s0 = 0;
        while s0 < windows {
            let s1 = (s0 + EVAL_WINDOWS).min(windows);
            tasks.push((i, s0, s1, s1 == windows));
            s0 = s1;
        }
    }
    work.ensure(model, workers(par, tasks.len()));
    model.expand(params, &mut work.dense);
    let w = Weights::new(params, &work.dense);
    let results: Vec<Mutex<Option<A>>> = tasks.iter().map(|_| Mutex::new(None)).collect();
    run_tasks(par, &mut work.bufs, tasks.len(), |k, bufs| {
        let mut acc = init();
        run_task(model, w, trajs, tasks[k], bufs, &mut |v| visit(&mut acc, v));
        *results[k].lock().expect("no task panicked") = Some(acc);
    });
    results.into_iter().map(|m| m.into_inner().expect("no task panicked").expect("every task ran")).collect()
}

/// The training loss of SPEC 2 and its three terms, averaged over every window of `h + 1`
/// states of every trajectory (the validation loss), `h` the horizon of `work`.
pub fn window_loss<T: Real>(
    model: &Model<T>,
    params: &[T],
    trajs: &[Series<T>],
    latent_weight: f64,
    work: &mut EvalWork<T>,
    par: Par,
) -> LossParts {
    let h = work.h;
    let sums = visit_trajectories(
        model,
        params,
        trajs,
        work,
        par,
        (LossSums::default, |sum: &mut LossSums, v| match v {
            Visit::Reconstruction { traj, first, dist, .. } => {
                // Frame f is state t = f - s of the windows s in [f - h, f]; it is the first
                // state (t = 0, where the prediction is the reconstruction) of window f.
                let windows = trajs[traj].len - h;
                for (j, &d) in dist.iter().enumerate() {
                    let frame = first + j;
                    let uses = frame.min(windows - 1) + 1 - frame.saturating_sub(h);
                    sum.reconstruction += uses as f64 * d;
                    if frame < windows {
                        sum.prediction += d;
                    }
                }
            }
            Visit::Prediction { dist, latent, .. } => {
                for (&d, &l) in dist.iter().zip(latent) {
                    sum.prediction += d;
                    sum.latent += l;
                }
            }
        }),
    );
    let mut total = LossSums::default();
    for s in &sums {
        total.add(s);
    }
    let windows: usize = trajs.iter().map(|t| t.len - h).sum();
    total.parts(windows, h, latent_weight * model.gamma())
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
        let eig = block
            .eigenvalues()
            .map_err(|e| format!("eigenvalues of the {} block of K: {e:?}", layout.irreps().irreps[b.irrep].id))?;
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

/// The test metrics of `params` on `trajs` with windows of the horizon of `work`.
pub fn test_metrics<T: Real>(
    model: &Model<T>,
    params: &[T],
    trajs: &[Series<T>],
    units: &Units<'_>,
    work: &mut EvalWork<T>,
    par: Par,
) -> TestMetrics {
    let h = work.h;
    let dx = model.state_dim();
    let n_obs = units.observables.len();
    /// One task's sums.
    struct Acc<T> {
        norm: Vec<f64>,
        sq: f64,
        obs_sq: Vec<f64>,
        obs_norm: Vec<f64>,
        obs_coords: Vec<usize>,
        col: (Vec<T>, Vec<T>),
        orig: (Vec<f64>, Vec<f64>),
    }
    let init = || Acc {
        norm: vec![0.0; h + 1],
        sq: 0.0,
        obs_sq: vec![0.0; n_obs],
        obs_norm: vec![0.0; n_obs],
        obs_coords: vec![0; n_obs],
        col: (vec![T::ZERO; dx], vec![T::ZERO; dx]),
        orig: (vec![0.0; dx], vec![0.0; dx]),
    };
    let record = |acc: &mut Acc<T>,
                  t: usize,
                  truth: MatRef<'_, T>,
                  est: MatRef<'_, T>,
                  dist: &[f64],
                  cols: std::ops::Range<usize>| {
        for j in cols {
            let e = dist[j];
            acc.norm[t] += e;
            acc.sq += e * e;
            if n_obs > 0 {
                for f in 0..dx {
                    acc.col.0[f] = truth[(f, j)];
                    acc.col.1[f] = est[(f, j)];
                }
                units.original(&acc.col.0, &mut acc.orig.0);
                units.original(&acc.col.1, &mut acc.orig.1);
                for (i, o) in units.observables.iter().enumerate() {
                    let (s, c, n) = observable_error(o, &acc.orig.0, &acc.orig.1);
                    acc.obs_sq[i] += s;
                    acc.obs_coords[i] = c;
                    acc.obs_norm[i] += n;
                }
            }
        }
    };
    let parts = visit_trajectories(
        model,
        params,
        trajs,
        work,
        par,
        (init, |acc: &mut Acc<T>, v| match v {
            Visit::Reconstruction { traj, first, truth, estimate, dist } => {
                // Frames from the first window on; the trajectory's last h frames start no window.
                let windows = trajs[traj].len - h;
                let n = dist.len().min(windows.saturating_sub(first));
                record(acc, 0, truth, estimate, dist, 0..n);
            }
            Visit::Prediction { t, truth, estimate, dist, .. } => record(acc, t, truth, estimate, dist, 0..dist.len()),
        }),
    );
    let mut norm = vec![0.0; h + 1];
    let mut sq = 0.0;
    let mut obs_sq = vec![0.0; n_obs];
    let mut obs_norm = vec![0.0; n_obs];
    let mut obs_coords = vec![0usize; n_obs];
    for p in &parts {
        for (a, b) in norm.iter_mut().zip(&p.norm) {
            *a += b;
        }
        sq += p.sq;
        for i in 0..n_obs {
            obs_sq[i] += p.obs_sq[i];
            obs_norm[i] += p.obs_norm[i];
            obs_coords[i] = obs_coords[i].max(p.obs_coords[i]);
        }
    }
    let windows: usize = trajs.iter().map(|t| t.len - h).sum();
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
