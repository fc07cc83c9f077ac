//! The training step: one fused forward and backward pass over a batch of windows, and Adam.
//!
//! # The step
//! [`Stepper::step`] splits a batch of `b` windows into chunks of `chunk_windows(B, H)` windows
//! (at most [`CHUNK_COLUMNS`] decoder columns, fewer where its windows share states, so a
//! layer's input and output stay in L2), and the chunks into at most [`MAX_GROUPS`] contiguous gradient groups. A group is a task: it runs the
//! fused forward/backward pass of its chunks one after the other, accumulating their gradient
//! into its own buffer. The batch gradient is then the sum of the group buffers in group order,
//! computed piecewise inside the Adam update. Chunks and groups depend on `B`, `H` and `b` only.
//! [`Stepper::step_on`] first sorts the batch's windows, so that a chunk's windows are
//! neighbours that share most of their states, each encoded and reconstructed once
//! ([`fill_states`]).
//! Nothing is allocated after the first step at a given parallelism.

use std::sync::RwLock;

use faer::{Accum, Par};

use crate::bf16::PackedLhs;
use crate::eval::Series;
use crate::model::{LossBatch, LossParts, LossSums, Model, States, StepWork};
use crate::nn::Weights;
use crate::nn::mat::{Buf, feature_major, feature_major_mut, gemm, mat, zeros};
use crate::optim::Adam;
use crate::par::{run_tasks, workers};
use crate::real::Real;

/// The step's sizes are the vocabulary's, which the memory estimate counts by too.
pub use dha_vocab::sizes::{CHUNK_COLUMNS, MAX_GROUPS, chunk_windows};

/// Chunks and groups of a step of `b` windows.
#[derive(Clone, Copy, Debug)]
struct Plan {
    b: usize,
    chunk: usize,
    chunks: usize,
    groups: usize,
}

impl Plan {
    fn new(b: usize, chunk: usize) -> Plan {
        let chunks = b.div_ceil(chunk);
        Plan { b, chunk, chunks, groups: dha_vocab::sizes::groups(chunks) }
    }

    /// Chunks of group `g`.
    fn group(&self, g: usize) -> std::ops::Range<usize> {
        g * self.chunks / self.groups..(g + 1) * self.chunks / self.groups
    }

    /// Windows of chunk `c`.
    fn windows(&self, c: usize) -> std::ops::Range<usize> {
        c * self.chunk..((c + 1) * self.chunk).min(self.b)
    }
}

/// The gradient and loss sums of one group.
#[derive(Debug)]
struct Slot<T> {
    grads: Buf<T>,
    sums: LossSums,
}

/// The buffers of one worker.
#[derive(Clone, Debug)]
struct Work<T> {
    step: StepWork<T>,
    /// A chunk's batch (filled from windows, or transformed by an augmentation).
    x: Buf<T>,
    xg: Buf<T>,
    /// The column of each window's first state in `x` (shared states).
    first: Vec<u32>,
}

/// Everything one optimisation step needs, allocated once.
#[derive(Debug)]
pub struct Stepper<T> {
    dim: usize,
    windows: usize,
    horizon: usize,
    chunk: usize,
    x: Buf<T>,
    dense: Buf<T>,
    /// The bf16 layers' weights, packed once per step (empty slots in f32).
    packed: Vec<PackedLhs>,
    slots: Vec<RwLock<Slot<T>>>,
    works: Vec<Work<T>>,
    /// The windows of a [`Stepper::step_on`] batch in `(trajectory, first state)` order.
    sorted: Vec<(u32, u32)>,
    pub(super) adam: Adam<T>,
}

/// How a step trains on its windows.
#[derive(Clone, Copy, Debug)]
pub struct StepOptions<'a, T> {
    /// The weight of the latent prediction term of the loss.
    pub latent_weight: f64,
    /// An `|X| x |X|` matrix (column-major) applied to every state first (DAE_aug's group
    /// element), or none.
    pub transform: Option<&'a [T]>,
}

impl<T> StepOptions<'_, T> {
    /// No transform.
    pub fn plain(latent_weight: f64) -> Self {
        StepOptions { latent_weight, transform: None }
    }
}

/// Where a step's windows come from.
#[derive(Clone, Copy)]
enum Source<'a, T> {
    /// The first windows of [`Stepper::batch_mut`], already filled.
    Buffer(usize),
    /// The windows in [`Stepper::sorted`], of these trajectories, gathered chunk by chunk as
    /// shared states.
    Sorted(&'a [Series<T>]),
}

impl<T: Real> Stepper<T> {
    pub fn new(model: &Model<T>, windows: usize, horizon: usize, lr: f64) -> Stepper<T> {
        let chunk = chunk_windows(windows, horizon);
        let plan = Plan::new(windows, chunk);
        let per_chunk = model.state_dim() * chunk * (horizon + 1);
        let mut s = Stepper {
            dim: model.state_dim(),
            windows,
            horizon,
            chunk,
            x: zeros(per_chunk * plan.chunks),
            dense: zeros(model.n_dense()),
            packed: vec![PackedLhs::default(); model.n_packs()],
            slots: (0..plan.groups)
                .map(|_| RwLock::new(Slot { grads: zeros(model.n_params()), sums: LossSums::default() }))
                .collect(),
            works: Vec::new(),
            sorted: Vec::with_capacity(windows),
            adam: Adam::new(model.n_params(), lr),
        };
        s.ensure_workers(model, 1);
        s
    }

    /// Values of one chunk's batch: `|X| C (H + 1)`.
    fn per_chunk(&self) -> usize {
        self.dim * self.chunk * (self.horizon + 1)
    }

    fn ensure_workers(&mut self, model: &Model<T>, n: usize) {
        let per_chunk = self.per_chunk();
        while self.works.len() < n {
            self.works.push(Work {
                step: model.step_work(self.chunk, self.horizon),
                x: zeros(per_chunk),
                xg: zeros(per_chunk),
                first: vec![0; self.chunk],
            });
        }
    }

    /// Windows per chunk.
    pub fn chunk_windows(&self) -> usize {
        self.chunk
    }

    /// The batch buffer for [`Stepper::step`], filled by [`Stepper::fill`] (or with anything,
    /// for benchmarks): chunk `c` (windows `c C .. (c + 1) C`, `C` = [`Stepper::chunk_windows`])
    /// at offset `c |X| C (H + 1)`, a feature-major `|X| x b_c(H+1)` matrix, time-major in its
    /// columns (column `t b_c + j` is `x_t` of the chunk's window `j`).
    pub fn batch_mut(&mut self) -> &mut [T] {
        &mut self.x
    }

    /// Fills the batch buffer with windows `(trajectory, first state)` of `trajs`.
    pub fn fill(&mut self, trajs: &[Series<T>], windows: &[(u32, u32)]) {
        let plan = Plan::new(windows.len(), self.chunk);
        let (dim, per_chunk) = (self.dim, self.per_chunk());
        for c in 0..plan.chunks {
            fill_batch(
                dim,
                trajs,
                &windows[plan.windows(c)],
                self.horizon,
                &mut self.x[c * per_chunk..(c + 1) * per_chunk],
            );
        }
    }

    /// One Adam step on the first `b` windows of the batch buffer, every state first
    /// transformed by `opts.transform` when given. Returns the batch loss (before the update).
    /// `par`: the current rayon pool's threads to use.
    pub fn step(
        &mut self,
        model: &Model<T>,
        params: &mut [T],
        b: usize,
        opts: StepOptions<'_, T>,
        par: Par,
    ) -> LossParts {
        self.run(model, params, Source::Buffer(b), opts, par)
    }

    /// As [`Stepper::step`] on the windows `(trajectory, first state)` of `trajs`, gathered by
    /// the chunks' tasks themselves. The step takes the windows in `(trajectory, first state)`
    /// order (the batch's gradient does not depend on it, up to the order of its sums), so
    /// that the windows of a chunk overlap: each state they share is gathered, encoded and
    /// reconstructed once ([`fill_states`], [`States::Shared`]).
    pub fn step_on(
        &mut self,
        model: &Model<T>,
        params: &mut [T],
        (trajs, windows): (&[Series<T>], &[(u32, u32)]),
        opts: StepOptions<'_, T>,
        par: Par,
    ) -> LossParts {
        self.sorted.clear();
        self.sorted.extend_from_slice(windows);
        self.sorted.sort_unstable();
        self.run(model, params, Source::Sorted(trajs), opts, par)
    }

    fn run(
        &mut self,
        model: &Model<T>,
        params: &mut [T],
        source: Source<'_, T>,
        StepOptions { latent_weight, transform: g }: StepOptions<'_, T>,
        par: Par,
    ) -> LossParts {
        let b = match source {
            Source::Buffer(b) => b,
            Source::Sorted(_) => self.sorted.len(),
        };
        assert!(b >= 1 && b <= self.windows, "a step of {b} windows on a stepper for {}", self.windows);
        let (h, dx) = (self.horizon, model.state_dim());
        let plan = Plan::new(b, self.chunk);
        self.ensure_workers(model, workers(par, plan.groups));
        model.expand(params, &mut self.dense);
        model.pack(params, &self.dense, &mut self.packed);
        let per_chunk = self.per_chunk();
        let Stepper { x, dense, packed, slots, works, sorted, adam, .. } = &mut *self;
        let (x, slots, sorted) = (&*x, &*slots, &*sorted);
        let w = Weights { params: &*params, dense, packed };
        run_tasks(par, works, plan.groups, |gi, work| {
            let mut slot = slots[gi].write().expect("no task panicked");
            let Slot { grads, sums } = &mut *slot;
            grads.fill(T::ZERO);
            *sums = LossSums::default();
            let Work { step, x: xbuf, xg, first } = work;
            for c in plan.group(gi) {
                let wins = plan.windows(c);
                let bc = wins.len();
                let (xc, states): (&[T], States<'_>) = match source {
                    Source::Buffer(_) => (&x[c * per_chunk..c * per_chunk + dx * bc * (h + 1)], States::TimeMajor),
                    Source::Sorted(trajs) => {
                        let count = fill_states(dx, trajs, &sorted[wins], h, xbuf, first);
                        (&xbuf[..dx * count], States::Shared { first: &first[..bc], count })
                    }
                };
                let n = states.count(bc, h);
                let xc = match g {
                    Some(g) => {
                        gemm(
                            feature_major_mut(xg, dx, n),
                            Accum::Replace,
                            mat(g, dx, dx),
                            feature_major(xc, dx, n),
                            T::ONE,
                            Par::Seq,
                        );
                        &xg[..dx * n]
                    }
                    None => xc,
                };
                let batch = LossBatch { x: xc, states, b: bc, total: b, latent_weight };
                sums.add(&model.loss_sums(w, Some(grads), batch, step, Par::Seq));
            }
        });
        // Only this step's groups: a smaller (last) batch leaves the later slots as they were.
        let mut total = LossSums::default();
        for s in &slots[..plan.groups] {
            total.add(&s.read().expect("no task panicked").sums);
        }
        let loss = total.parts(b, h, latent_weight * model.gamma());
        if loss.total.is_finite() {
            let groups = &slots[..plan.groups];
            adam.update_with(params, par, |start, out| {
                let n = out.len();
                out.copy_from_slice(&groups[0].read().expect("no task panicked").grads[start..start + n]);
                for s in &groups[1..] {
                    for (o, &v) in out.iter_mut().zip(&s.read().expect("no task panicked").grads[start..start + n]) {
                        *o += v;
                    }
                }
            });
        }
        loss
    }
}

/// Copies windows `(trajectory, first state)` of `h + 1` states into `out` as one feature-major
/// `dim x b(H+1)` matrix, time-major in its columns (the layout of [`Model::loss`]).
pub fn fill_batch<T: Real>(dim: usize, trajs: &[Series<T>], windows: &[(u32, u32)], h: usize, out: &mut [T]) {
    let b = windows.len();
    let n = b * (h + 1);
    for t in 0..=h {
        for (j, &(i, s)) in windows.iter().enumerate() {
            let f = s as usize + t;
            let src = &trajs[i as usize].data[f * dim..(f + 1) * dim];
            let col = t * b + j;
            for (r, &v) in src.iter().enumerate() {
                out[r * n + col] = v;
            }
        }
    }
}

/// Copies the distinct states of windows `(trajectory, first state)` of `h + 1` states, sorted
/// by trajectory and first state, into `out` as one feature-major `dim x n` matrix, in the
/// order of the trajectories and their states, and sets `first[j]` to the column of window
/// `j`'s first state (its state `t` is column `first[j] + t`, [`States::Shared`]). Returns `n`.
///
/// # Panics
/// If the windows are not sorted.
pub fn fill_states<T: Real>(
    dim: usize,
    trajs: &[Series<T>],
    windows: &[(u32, u32)],
    h: usize,
    out: &mut [T],
    first: &mut [u32],
) -> usize {
    let n = shared_columns(windows, h, Some(first));
    // The states themselves, each once: a window's columns past those written so far.
    let mut written = 0usize;
    for (j, &(i, s)) in windows.iter().enumerate() {
        let src = &trajs[i as usize].data;
        let c0 = first[j] as usize;
        for t in written.saturating_sub(c0)..=h {
            let f = s as usize + t;
            for (r, &v) in src[f * dim..(f + 1) * dim].iter().enumerate() {
                out[r * n + c0 + t] = v;
            }
        }
        written = written.max(c0 + h + 1);
    }
    n
}

/// The distinct states of windows of `h + 1` states sorted by `(trajectory, first state)`, and
/// with `first` the column of each window's first state in their order ([`fill_states`]).
///
/// # Panics
/// If the windows are not sorted.
fn shared_columns(windows: &[(u32, u32)], h: usize, mut first: Option<&mut [u32]>) -> usize {
    assert!(windows.is_sorted(), "fill_states takes windows in (trajectory, first state) order");
    // Runs of overlapping windows: each window adds its states past the run's end.
    let mut n = 0usize;
    let mut run: Option<(u32, usize, usize)> = None; // (trajectory, first frame, first column)
    let mut end = 0usize;
    for (j, &(i, s)) in windows.iter().enumerate() {
        let s = s as usize;
        let column = match run {
            Some((ri, f0, c0)) if ri == i && s < end => c0 + s - f0,
            _ => {
                run = Some((i, s, n));
                end = s;
                n
            }
        };
        if let Some(first) = first.as_deref_mut() {
            first[j] = column as u32;
        }
        n += (s + h + 1).saturating_sub(end);
        end = end.max(s + h + 1);
    }
    n
}

/// The states a training step of these windows encodes, on a [`Stepper`] for batches of up to
/// `capacity` windows: the distinct states of each chunk of the sorted batch. `sorted` is
/// scratch space.
pub fn step_states(batch: &[(u32, u32)], capacity: usize, h: usize, sorted: &mut Vec<(u32, u32)>) -> usize {
    sorted.clear();
    sorted.extend_from_slice(batch);
    sorted.sort_unstable();
    sorted.chunks(chunk_windows(capacity, h)).map(|c| shared_columns(c, h, None)).sum()
}

/// `(trajectory, first state)` of every window of `h + 1` states.
pub fn windows<T>(trajs: &[Series<T>], h: usize) -> Vec<(u32, u32)> {
    windows_of(trajs.iter().map(|t| t.len), h)
}

/// `(trajectory, first state)` of every window of `h + 1` states of trajectories of these lengths.
pub fn windows_of(lens: impl IntoIterator<Item = usize>, h: usize) -> Vec<(u32, u32)> {
    let mut out = Vec::new();
    for (i, len) in lens.into_iter().enumerate() {
        for s in 0..len.saturating_sub(h) {
            out.push((i as u32, s as u32));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn overlapping_windows_share_their_states() {
        let dim = 2;
        // State f of trajectory i is (10 i + f, -(10 i + f)).
        let trajs: Vec<Series<f32>> = (0..2)
            .map(|i| Series {
                len: 9,
                data: (0..9).flat_map(|f| [(10 * i + f) as f32, -((10 * i + f) as f32)]).collect(),
            })
            .collect();
        let (h, windows) = (2, [(0u32, 0u32), (0, 1), (0, 5), (0, 6), (1, 0)]);
        let mut out = vec![f32::NAN; dim * windows.len() * (h + 1)];
        let mut first = vec![0u32; windows.len()];
        let n = fill_states(dim, &trajs, &windows, h, &mut out, &mut first);
        // Frames 0..=3 and 5..=8 of trajectory 0, 0..=2 of trajectory 1.
        assert_eq!(n, 4 + 4 + 3);
        assert_eq!(first, [0, 1, 4, 5, 8]);
        let expected: Vec<f32> = [0, 1, 2, 3, 5, 6, 7, 8, 10, 11, 12].map(|v| v as f32).to_vec();
        assert_eq!(&out[..n], expected.as_slice());
        assert_eq!(out[n..2 * n].iter().map(|v| -v).collect::<Vec<_>>(), expected);
        // Every window's state t is column first + t.
        for (j, &(i, s)) in windows.iter().enumerate() {
            for t in 0..=h {
                assert_eq!(out[first[j] as usize + t], (10 * i + s) as f32 + t as f32);
            }
        }
    }

    #[test]
    #[should_panic(expected = "(trajectory, first state) order")]
    fn shared_states_need_sorted_windows() {
        let trajs = [Series { len: 5, data: vec![0.0f32; 5] }];
        fill_states(1, &trajs, &[(0, 2), (0, 1)], 1, &mut [0.0; 8], &mut [0; 2]);
    }
}
