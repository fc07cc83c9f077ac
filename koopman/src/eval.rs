//! Evaluation on whole trajectories: the validation loss, the test metrics and the Koopman
//! spectrum.
//!
//! Every window of `H + 1` consecutive states of a trajectory is evaluated (stride 1, as the
//! reference's context windows). Windows overlap, so each state is encoded and reconstructed
//! once; only the predictions `dec(K^t z_s (+ affine terms))`, one per window and step, are
//! computed per window, all windows of a task advancing together.
//!
//! The work is split into tasks of up to [`EVAL_WINDOWS`] windows: a part of a long trajectory,
//! or several consecutive short trajectories taken whole, so that a task's products are about
//! as wide whatever the trajectories' lengths (a task encodes the states its windows touch and
//! reconstructs the states it owns). Tasks run in parallel when asked, each into its own
//! partial sums, which are added in task order: the result does not depend on the thread count
//! (see [`crate::par`]).

use std::sync::Mutex;

use faer::prelude::ReborrowMut;
use faer::{MatRef, Par};

use crate::bf16::PackedLhs;
use crate::data::{Observable, ObservableKind, Standardization};
use crate::model::{LossParts, LossSums, Model};
use crate::nn::mat::{feature_major, feature_major_mut, row_of, to_feature_major};
use crate::nn::{NetWork, Weights};
use crate::par::{run_tasks, workers};
use crate::real::Real;

/// Windows per evaluation task, at most (the vocabulary's, which the memory estimate counts by).
pub use dha_vocab::sizes::EVAL_WINDOWS;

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

/// The buffers of one evaluation worker (a task of up to `EVAL_WINDOWS` windows and
/// `EVAL_WINDOWS + h` frames of horizon `h`).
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
    /// The bf16 layers' weights, packed once per pass for all its products (empty slots in f32).
    packed: Vec<PackedLhs>,
    bufs: Vec<EvalBufs<T>>,
}

impl<T: Real> EvalWork<T> {
    pub fn new(model: &Model<T>, h: usize) -> EvalWork<T> {
        EvalWork {
            h,
            dense: vec![T::ZERO; model.n_dense()],
            packed: vec![PackedLhs::default(); model.n_packs()],
            bufs: Vec::new(),
        }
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

/// Windows `s0 .. s1` of trajectory `traj`, part of a task; `last` when they are its last ones
/// (the segment then also reconstructs the trajectory's last `h` frames).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Segment {
    traj: usize,
    s0: usize,
    s1: usize,
    last: bool,
}

impl Segment {
    fn windows(&self) -> usize {
        self.s1 - self.s0
    }
}

/// The tasks of trajectories of these lengths: a trajectory of more than [`EVAL_WINDOWS`]
/// windows is split into tasks of that many (the last one shorter); shorter trajectories are
/// taken whole, consecutive ones together while their states add up to at most
/// `EVAL_WINDOWS + h` (the frames of a task of a long trajectory), so that the products of
/// every task are about as wide. Tasks and their segments are in trajectory and window order.
fn tasks(lens: impl IntoIterator<Item = usize>, h: usize) -> Vec<Vec<Segment>> {
    let mut tasks: Vec<Vec<Segment>> = Vec::new();
    let mut open: Vec<Segment> = Vec::new();
    let mut open_frames = 0;
    for (traj, len) in lens.into_iter().enumerate() {
        assert!(len > h, "a trajectory of {len} states for windows of {}", h + 1);
        let windows = len - h;
        if !open.is_empty() && (windows > EVAL_WINDOWS || open_frames + len > EVAL_WINDOWS + h) {
            tasks.push(std::mem::take(&mut open));
            open_frames = 0;
        }
        if windows > EVAL_WINDOWS {
            let mut s0 = 0;
            while s0 < windows {
                let s1 = (s0 + EVAL_WINDOWS).min(windows);
                tasks.push(vec![Segment { traj, s0, s1, last: s1 == windows }]);
                s0 = s1;
            }
        } else {
            open.push(Segment { traj, s0: 0, s1: windows, last: true });
            open_frames += len;
        }
    }
    if !open.is_empty() {
        tasks.push(open);
    }
    tasks
}

/// The segments of a task with where they start in its columns: `(segment, first frame column,
/// first window column)` (each segment's frames follow the previous one's, and so do its
/// windows).
fn placed(segs: &[Segment], h: usize) -> impl Iterator<Item = (&Segment, usize, usize)> {
    segs.iter().scan((0, 0), move |(off, woff), s| {
        let at = (s, *off, *woff);
        *off += s.windows() + h;
        *woff += s.windows();
        Some(at)
    })
}

/// One task: the windows of its segments (one part of a long trajectory, or several whole
/// trajectories), and the reconstruction of the frames each segment owns (its windows' first
/// frames, and all of the trajectory's remaining frames when `last`). Every product runs on
/// all of the task's columns at once; visits are per segment.
fn run_task<T: Real>(
    model: &Model<T>,
    w: Weights<'_, T>,
    trajs: &[Series<T>],
    segs: &[Segment],
    b: &mut EvalBufs<T>,
    visit: &mut dyn FnMut(Visit<'_, T>),
) {
    let h = b.h;
    let (dx, dz) = (model.state_dim(), model.latent_dim());
    let frames = |s: &Segment| s.windows() + h;
    let nf: usize = segs.iter().map(frames).sum();
    let nw: usize = segs.iter().map(Segment::windows).sum();
    assert!(nw <= EVAL_WINDOWS && nf <= EVAL_WINDOWS + h, "a task of {nw} windows and {nf} frames");
    let mut xm = feature_major_mut(&mut b.x, dx, nf);
    for (s, off, _) in placed(segs, h) {
        let traj = &trajs[s.traj];
        to_feature_major(&traj.data[s.s0 * dx..(s.s0 + frames(s)) * dx], xm.rb_mut().subcols_mut(off, frames(s)));
    }
    let x = feature_major(&b.x, dx, nf);
    model.encode(w, x, feature_major_mut(&mut b.z, dz, nf), &mut b.enc, Par::Seq);
    let z = feature_major(&b.z, dz, nf);
    // A segment reconstructs its windows' first frames, and the rest when it is its
    // trajectory's last; a task of several segments holds whole trajectories, so the frames it
    // reconstructs are a prefix of its columns (all of them, or one segment's windows).
    let owned = |s: &Segment| if s.last { frames(s) } else { s.windows() };
    assert!(segs.len() == 1 || segs.iter().all(|s| s.last), "a task of several segments holds whole trajectories");
    let nr: usize = segs.iter().map(owned).sum();
    model.decode(w, z.subcols(0, nr), feature_major_mut(&mut b.xhat, dx, nr), &mut b.dec, Par::Seq);
    col_dist(x.subcols(0, nr), feature_major(&b.xhat, dx, nr), &mut b.dist);
    for (s, off, _) in placed(segs, h) {
        let n = owned(s);
        visit(Visit::Reconstruction {
            traj: s.traj,
            first: s.s0,
            truth: x.subcols(off, n),
            estimate: feature_major(&b.xhat, dx, nr).subcols(off, n),
            dist: &b.dist[off..off + n],
        });
    }
    // The windows' first latents, gathered: the rollout advances all of them together.
    let mut start = feature_major_mut(&mut b.zb, dz, nw);
    for (s, off, woff) in placed(segs, h) {
        start.rb_mut().subcols_mut(woff, s.windows()).copy_from(z.subcols(off, s.windows()));
    }
    for t in 1..=h {
        model.advance(w, feature_major(&b.zb, dz, nw), feature_major_mut(&mut b.za, dz, nw), Par::Seq);
        let zh = feature_major(&b.za, dz, nw);
        model.decode(w, zh, feature_major_mut(&mut b.xhat, dx, nw), &mut b.dec, Par::Seq);
        let est = feature_major(&b.xhat, dx, nw);
        for (s, off, woff) in placed(segs, h) {
            let n = s.windows();
            col_dist(x.subcols(off + t, n), est.subcols(woff, n), &mut b.dist[woff..]);
            col_dist(z.subcols(off + t, n), zh.subcols(woff, n), &mut b.latent[woff..]);
            visit(Visit::Prediction {
                traj: s.traj,
                first: s.s0,
                t,
                truth: x.subcols(off + t, n),
                estimate: est.subcols(woff, n),
                dist: &b.dist[woff..woff + n],
                latent: &b.latent[woff..woff + n],
            });
        }
        std::mem::swap(&mut b.za, &mut b.zb);
    }
}

/// Evaluates every window of `h + 1` states of every trajectory (each `len > h`, `h` the
/// horizon of `work`): per task ([`EVAL_WINDOWS`]), a fresh accumulator from `init`, fed by
/// `visit` (reconstructions first, then predictions by step; per step, the task's segments in
/// order); returns the accumulators in task order (trajectories in order, windows in order).
pub fn visit_trajectories<T: Real, A: Send>(
    model: &Model<T>,
    params: &[T],
    trajs: &[Series<T>],
    work: &mut EvalWork<T>,
    par: Par,
    (init, visit): (impl Fn() -> A + Sync, impl Fn(&mut A, Visit<'_, T>) + Sync),
) -> Vec<A> {
    let tasks = tasks(trajs.iter().map(|t| t.len), work.h);
    work.ensure(model, workers(par, tasks.len()));
    model.expand(params, &mut work.dense);
    model.pack(params, &work.dense, &mut work.packed);
    let w = Weights { params, dense: &work.dense, packed: &work.packed };
    let results: Vec<Mutex<Option<A>>> = tasks.iter().map(|_| Mutex::new(None)).collect();
    run_tasks(par, &mut work.bufs, tasks.len(), |k, bufs| {
        let mut acc = init();
        run_task(model, w, trajs, &tasks[k], bufs, &mut |v| visit(&mut acc, v));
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tasks_cover_every_window_once_in_order_within_their_size() {
        let h = 20;
        let long = 2 * EVAL_WINDOWS + 50 + h;
        let lens = [201, 201, 30, long, 201, 21, 201, EVAL_WINDOWS + h, 201, 201, 201];
        let tasks = tasks(lens, h);
        let segs: Vec<Segment> = tasks.iter().flatten().copied().collect();
        // Every window of every trajectory once, in trajectory and window order.
        let mut expect = Vec::new();
        for (traj, &len) in lens.iter().enumerate() {
            expect.extend((0..len - h).map(|s| (traj, s)));
        }
        let got: Vec<(usize, usize)> = segs.iter().flat_map(|s| (s.s0..s.s1).map(move |w| (s.traj, w))).collect();
        assert_eq!(got, expect);
        for task in &tasks {
            let windows: usize = task.iter().map(Segment::windows).sum();
            let frames: usize = task.iter().map(|s| s.windows() + h).sum();
            assert!(windows <= EVAL_WINDOWS && frames <= EVAL_WINDOWS + h, "{task:?}");
            assert!(
                task.len() == 1 || task.iter().all(|s| s.last && s.s0 == 0),
                "only whole trajectories share: {task:?}"
            );
            for s in task {
                assert_eq!(s.last, s.s1 == lens[s.traj] - h, "{s:?}");
            }
        }
        // Short neighbours are taken together, long trajectories alone and split.
        let of = |traj: usize| tasks.iter().position(|t| t.iter().any(|s| s.traj == traj)).unwrap();
        assert_eq!(tasks.iter().filter(|t| t[0].traj == 3).count(), 3, "{tasks:?}");
        assert!(tasks.iter().filter(|t| t.iter().any(|s| s.traj == 3)).all(|t| t.len() == 1));
        assert_eq!(tasks.iter().filter(|t| t.iter().any(|s| s.traj == 7)).count(), 1, "exactly EVAL_WINDOWS windows");
        if 2 * 201 <= EVAL_WINDOWS + h {
            assert_eq!(of(0), of(1), "{tasks:?}");
            assert_eq!(of(8), of(9), "{tasks:?}");
        }
        assert_eq!(of(4), of(5), "a short one joins its neighbour: {tasks:?}");
    }
}
