//! Measuring the training step and the evaluation: their floating-point operation counts, this
//! machine's f32 matrix-product rate, and their speed (for `dha bench train`).
//!
//! # What is counted
//! Matrix products only, 2 FLOPs per multiply-add, at the multiply-adds the products really do:
//! a linear map costs `sum_k M_out M_in nnz(Psi_k)` per sample (`(width_out)(width_in)` for a
//! dense layer; the real form of a complex block is one `2M x 2M` product, the same count as its
//! four `M x M` products), a change of basis of copies of the regular representation
//! `copies G^2` (two per activation of the eDAE: to the group-element basis and back).
//! Training step: encoder on `B(H+1)` states, `H` Koopman steps on `B`, decoder on `B(2H+1)`;
//! the backward pass costs two products per linear map (weights and inputs) except the
//! encoder's first map (no input gradient), and two changes of basis per activation again.
//! Not counted: activations (the ELU's `exp`), biases, norms, the fold of dense-block gradients
//! into `Theta_1, Theta_2`, the sum of the gradient groups and Adam, batch gathering, and
//! DAE_aug's transform of its batch's states by a group element (`|X|^2` multiply-adds per
//! state: 0.1% of the synthetic DAE step).

use std::time::Instant;

use faer::{Accum, Mat, MatMut, MatRef, Par};
use rand::Rng;
use rand::seq::SliceRandom;

use crate::eval::{EvalWork, Series, window_loss};
use crate::model::Model;
use crate::nn::Op;
use crate::nn::mat::{How, gemm};
use crate::par::Threads;
use crate::train::{StepOptions, Stepper, stream};

/// Multiply-adds of a forward pass of `net` on one sample: `(linear maps, changes of basis)`.
fn net_macs(ops: &[Op<f32>]) -> Vec<(f64, bool)> {
    ops.iter()
        .filter_map(|op| match op {
            Op::Linear(l) => Some((l.macs_per_sample() as f64, true)),
            Op::RegularAct(b, _) => Some((2.0 * b.macs_per_sample() as f64, false)),
            Op::Act(_) => None,
        })
        .collect()
}

/// Floating-point operations of the matrix products of one training step of `windows` windows
/// of horizon `horizon`, every state its own (see the module documentation).
pub fn step_flops(model: &Model<f32>, windows: usize, horizon: usize) -> f64 {
    step_flops_on(model, windows, horizon, windows * (horizon + 1))
}

/// As [`step_flops`] for a step that encodes and reconstructs `states` distinct states (the
/// windows share the others, [`crate::train::step_states`]).
pub fn step_flops_on(model: &Model<f32>, windows: usize, horizon: usize, states: usize) -> f64 {
    let (b, h, n) = (windows as f64, horizon as f64, states as f64);
    let net = |ops: &[Op<f32>], n: f64, first_needs_dx: bool| -> f64 {
        net_macs(ops)
            .iter()
            .enumerate()
            .map(|(i, &(m, linear))| {
                let passes = if linear && (i > 0 || first_needs_dx) { 3.0 } else { 2.0 };
                m * n * passes
            })
            .sum()
    };
    let enc = net(model.encoder().ops(), n, false);
    let dec = net(model.decoder().ops(), n + b * h, true);
    let k = 3.0 * model.koopman().macs_per_sample() as f64 * b * h;
    2.0 * (enc + dec + k)
}

/// Floating-point operations of the matrix products of the evaluation of every window of
/// horizon `h` of trajectories of these lengths: every state encoded and decoded once, every
/// window rolled out and decoded `h` times.
pub fn eval_flops(model: &Model<f32>, lens: &[usize], h: usize) -> f64 {
    let fwd = |ops: &[Op<f32>]| net_macs(ops).iter().map(|&(m, _)| m).sum::<f64>();
    let (enc, dec) = (fwd(model.encoder().ops()), fwd(model.decoder().ops()));
    let k = model.koopman().macs_per_sample() as f64;
    lens.iter().map(|&l| 2.0 * (l as f64 * (enc + dec) + ((l - h) * h) as f64 * (k + dec))).sum()
}

/// The share of the FLOPs of [`step_flops`] (every state its own) that `model` runs in bf16:
/// the products of [`step_products`] its precision and sizes put in bf16 (0 for an f32 model).
pub fn step_bf16_share(model: &Model<f32>, windows: usize, horizon: usize) -> f64 {
    let bf16: f64 = step_products(model, windows, horizon)
        .iter()
        .filter(|p| p.bf16)
        .map(|p| 2.0 * (p.rows * p.cols * p.n * p.products * p.chunks) as f64)
        // From +0 (an empty f64 sum is -0).
        .fold(0.0, |a, b| a + b);
    bf16 / step_flops(model, windows, horizon).max(1.0)
}

/// The share of the FLOPs of [`eval_flops`] that `model` runs in bf16: the encoder's and
/// decoder's products whose sizes put them in bf16 at an evaluation task's width (the rollout's
/// Koopman products and the changes of basis stay f32).
pub fn eval_bf16_share(model: &Model<f32>, lens: &[usize], h: usize) -> f64 {
    let how = How::new(Par::Seq, model.precision());
    let n = crate::eval::EVAL_WINDOWS;
    let bf16_macs = |ops: &[Op<f32>]| -> f64 {
        ops.iter()
            .filter_map(|op| match op {
                Op::Linear(l) => Some(l),
                _ => None,
            })
            .flat_map(|l| l.block_shapes())
            .filter(|b| How { bf16_everywhere: b.bf16_everywhere, ..how }.bf16(b.rows, b.cols, n))
            .map(|b| (b.rows * b.cols * b.products) as f64)
            .fold(0.0, |a, b| a + b)
    };
    let (enc, dec) = (bf16_macs(model.encoder().ops()), bf16_macs(model.decoder().ops()));
    let bf16: f64 = lens.iter().map(|&l| 2.0 * (l as f64 * (enc + dec) + ((l - h) * h) as f64 * dec)).sum();
    bf16 / eval_flops(model, lens, h).max(1.0)
}

/// The least time `flops` of products can take on this core when `bf16_share` of them run at
/// the bf16 peak and the rest at the f32 peak (`peaks`: the register-only rates of
/// [`register_peaks`], GFLOP/s): the floor a share of it is measured against.
pub fn floor_seconds(flops: f64, bf16_share: f64, (f32_peak, bf16_peak): (f64, f64)) -> f64 {
    flops * ((1.0 - bf16_share) / f32_peak + bf16_share / bf16_peak) / 1e9
}

/// This machine's f32 matrix-product rate in GFLOP/s with faer at parallelism `par`: the best of
/// repeated `512 x 512 x 2048` products over about `seconds`.
pub fn matmul_gflops(par: Par, seconds: f64) -> f64 {
    product_rate(seconds, |c, a, b| gemm(c, Accum::Replace, a, b, 1.0, par))
}

/// This machine's bf16 product rate (bf16 operands, f32 sums) in GFLOP/s on `isa`, on the
/// calling thread: the best of repeated `512 x 512 x 2048` products over about `seconds`, with
/// the operands' packing included (as in the training step).
pub fn matmul_gflops_bf16(isa: crate::bf16::Isa, seconds: f64) -> f64 {
    product_rate(seconds, |c, a, b| crate::bf16::gemm(isa, c, Accum::Replace, a, b, 1.0))
}

/// This core's register-only peaks in GFLOP/s, the limit any product here can reach: f32 fused
/// multiply-adds ([`crate::nn::f32_register_peak_gflops`], as many chains as the instruction
/// set's register file holds: [`crate::nn::f32_fitted_chains`]) and, on AVX-512 BF16,
/// `VDPBF16PS` ([`crate::bf16::register_peak_gflops`]; `None` without it). The best of 7 runs
/// of 4 million rounds each, on the calling thread.
pub fn register_peaks() -> (f64, Option<f64>) {
    const ITERS: usize = 1 << 22;
    let f32_peak = (0..7).map(|_| crate::nn::f32_register_peak_gflops(ITERS)).fold(0.0, f64::max);
    let bf16_peak = (0..7).filter_map(|_| crate::bf16::register_peak_gflops(ITERS)).reduce(f64::max);
    (f32_peak, bf16_peak)
}

/// GFLOP/s of the best of at least 3 repetitions of `product` on random `512 x 512` and
/// `512 x 2048` operands, over about `seconds`.
fn product_rate(seconds: f64, mut product: impl FnMut(MatMut<'_, f32>, MatRef<'_, f32>, MatRef<'_, f32>)) -> f64 {
    let (m, k, n) = (512, 512, 2048);
    let mut rng = stream(0, 9);
    let a = Mat::<f32>::from_fn(m, k, |_, _| rng.random_range(-1.0..1.0));
    let b = Mat::<f32>::from_fn(k, n, |_, _| rng.random_range(-1.0..1.0));
    let mut c = Mat::<f32>::zeros(m, n);
    let t = timed(3, seconds, || product(c.as_mut(), a.as_ref(), b.as_ref()));
    2.0 * (m * k * n) as f64 / t.best / 1e9
}

/// Timing of a repeated operation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Timing {
    /// Median seconds per repetition.
    pub seconds: f64,
    /// Fastest repetition.
    pub best: f64,
    pub reps: usize,
}

/// Runs `f` at least `min_reps` times and for at least `seconds`, timing each run.
pub(crate) fn timed(min_reps: usize, seconds: f64, mut f: impl FnMut()) -> Timing {
    let mut times = Vec::new();
    let start = Instant::now();
    while times.len() < min_reps.max(1) || start.elapsed().as_secs_f64() < seconds {
        let t = Instant::now();
        f();
        times.push(t.elapsed().as_secs_f64());
    }
    let seconds = median(&mut times);
    Timing { seconds, best: times[0], reps: times.len() }
}

/// The median of `values` (the upper one of an even count; NaN when empty), sorting them in
/// place: the one median of every benchmark and timing of the workspace.
pub fn median(values: &mut [f64]) -> f64 {
    values.sort_by(f64::total_cmp);
    values.get(values.len() / 2).copied().unwrap_or(f64::NAN)
}

/// The transform a timed step of `kind` applies to its batch: for DAE_aug a group element that
/// is not the identity (a training step skips the identity's product), for the other models
/// none. Pass it as [`StepOptions::transform`].
pub fn timed_transform(kind: crate::config::ModelKind, sym: &crate::symmetry::StateSymmetry) -> Option<Vec<f32>> {
    if kind != crate::config::ModelKind::DaeAug {
        return None;
    }
    sym.representation().matrices().get(1).map(|m| m.iter().map(|&v| v as f32).collect())
}

/// Times optimisation steps on random windows (the cost does not depend on the data) on
/// `threads` threads, as a job would run them: two warm-up steps, then at least 5 steps and
/// about `seconds`. Every step runs with `options` (a DAE_aug step: its group element's
/// `transform`).
pub fn time_step(
    model: &Model<f32>,
    windows: usize,
    horizon: usize,
    options: StepOptions<'_, f32>,
    threads: &Threads,
    seconds: f64,
) -> Timing {
    threads.install(|par| {
        let mut params = model.init(&mut stream(0, 1));
        let mut stepper = Stepper::new(model, windows, horizon, 1e-4);
        let mut rng = stream(0, 8);
        for v in stepper.batch_mut().iter_mut() {
            *v = rng.random_range(-1.0..1.0);
        }
        for _ in 0..2 {
            stepper.step(model, &mut params, windows, options, par);
        }
        timed(5, seconds, || {
            stepper.step(model, &mut params, windows, options, par);
        })
    })
}

/// Times optimisation steps as a job runs them on trajectories of lengths `lens` (random
/// states): batches of `batch` windows drawn from all their windows at stride 1, reshuffled
/// when used up, so the batches' windows share states as a job's do. Two warm-up steps, then
/// at least 5 steps and about `seconds` (with fewer windows than `batch`, every step trains on
/// all of them). Every step runs with `options`, as in [`time_step`]. Returns the timing and
/// the mean distinct states a step encoded ([`crate::train::step_states`]).
pub fn time_step_on(
    model: &Model<f32>,
    (lens, batch): (&[usize], usize),
    horizon: usize,
    options: StepOptions<'_, f32>,
    threads: &Threads,
    seconds: f64,
) -> (Timing, f64) {
    let mut rng = stream(0, 8);
    let trajs: Vec<Series<f32>> = lens
        .iter()
        .map(|&len| Series { len, data: (0..len * model.state_dim()).map(|_| rng.random_range(-1.0..1.0)).collect() })
        .collect();
    let mut all = crate::train::windows(&trajs, horizon);
    assert!(!all.is_empty(), "no windows of horizon {horizon} in trajectories of {lens:?} states");
    // A split with fewer windows than a batch trains on all of them in every step.
    let (capacity, batch) = (batch, batch.min(all.len()));
    let mut next = all.len();
    // The next batch: the next `batch` windows of the shuffled order (reshuffled when used up).
    let mut draw = |all: &mut Vec<(u32, u32)>| -> Vec<(u32, u32)> {
        if next + batch > all.len() {
            all.shuffle(&mut rng);
            next = 0;
        }
        next += batch;
        all[next - batch..next].to_vec()
    };
    let (mut states, mut steps, mut sorted) = (0usize, 0usize, Vec::new());
    threads.install(|par| {
        let mut params = model.init(&mut stream(0, 1));
        let mut stepper = Stepper::new(model, capacity, horizon, 1e-4);
        for _ in 0..2 {
            let w = draw(&mut all);
            stepper.step_on(model, &mut params, (&trajs, &w), options, par);
        }
        let timing = timed(5, seconds, || {
            let w = draw(&mut all);
            states += crate::train::step_states(&w, capacity, horizon, &mut sorted);
            steps += 1;
            stepper.step_on(model, &mut params, (&trajs, &w), options, par);
        });
        (timing, states as f64 / steps.max(1) as f64)
    })
}

/// Times the validation loss over every window of horizon `h` of `trajectories` random
/// trajectories of `len` states (the evaluation of a job), on `threads` threads.
pub fn time_eval(
    model: &Model<f32>,
    trajectories: usize,
    len: usize,
    h: usize,
    threads: &Threads,
    seconds: f64,
) -> Timing {
    let mut rng = stream(0, 10);
    let trajs: Vec<Series<f32>> = (0..trajectories)
        .map(|_| Series { len, data: (0..len * model.state_dim()).map(|_| rng.random_range(-1.0..1.0)).collect() })
        .collect();
    let params = model.init(&mut stream(0, 1));
    threads.install(|par| {
        let mut work = EvalWork::new(model, h);
        window_loss(model, &params, &trajs, 1.0, &mut work, par);
        timed(3, seconds, || {
            window_loss(model, &params, &trajs, 1.0, &mut work, par);
        })
    })
}

/// Which of a block's products.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Pass {
    /// `Y = W X`.
    Forward,
    /// `dX = W^T dY`.
    InputGrad,
    /// `dW = dY X^T`.
    WeightGrad,
}

impl Pass {
    pub fn name(self) -> &'static str {
        match self {
            Pass::Forward => "forward",
            Pass::InputGrad => "input grad",
            Pass::WeightGrad => "weight grad",
        }
    }
}

/// Products of one kind that a training step issues and whose precision follows the model's
/// (the encoder's and decoder's, and the Koopman operator's weight gradient): per chunk of the
/// batch, `products` products with a `rows x cols` weight over `n` samples. A batch that its
/// chunk size does not divide ends with a smaller chunk, whose products are their own entries.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct StepProduct {
    /// `encoder 0`, `decoder 2`, `koopman`: the net and its linear map's index.
    pub layer: String,
    pub pass: Pass,
    pub rows: usize,
    pub cols: usize,
    pub n: usize,
    /// Per chunk of the batch.
    pub products: usize,
    /// Chunks of this size per step.
    pub chunks: usize,
    /// Whether the model runs it in bf16 (a bf16 model: where [`crate::bf16::pays`] says so).
    pub bf16: bool,
}

/// The products of one training step of `windows` windows of horizon `horizon` whose precision
/// follows the model's, by layer, block and pass (blocks of equal sizes in one layer merged).
pub fn step_products(model: &Model<f32>, windows: usize, horizon: usize) -> Vec<StepProduct> {
    let c = crate::train::chunk_windows(windows, horizon);
    let h = horizon;
    let mut out: Vec<StepProduct> = Vec::new();
    // The full chunks, then the last one's remainder.
    for (c, chunks) in [(c, windows / c), (windows % c, 1)] {
        if c > 0 && chunks > 0 {
            chunk_products(model, c, h, chunks, &mut out);
        }
    }
    out
}

/// Adds to `out` the products of `chunks` chunks of `c` windows each.
fn chunk_products(model: &Model<f32>, c: usize, h: usize, chunks: usize, out: &mut Vec<StepProduct>) {
    let mut add = |layer: String, pass: Pass, shape: crate::nn::BlockShape, n: usize| {
        let same = |p: &&mut StepProduct| {
            p.layer == layer && p.pass == pass && (p.rows, p.cols, p.n) == (shape.rows, shape.cols, n)
        };
        // The product's own sizes (result rows, inner, result columns).
        let (m, k, nn) = match pass {
            Pass::Forward => (shape.rows, shape.cols, n),
            Pass::InputGrad => (shape.cols, shape.rows, n),
            Pass::WeightGrad => (shape.rows, n, shape.cols),
        };
        let how = How { bf16_everywhere: shape.bf16_everywhere, ..How::new(Par::Seq, model.precision()) };
        let bf16 = how.bf16(m, k, nn);
        match out.iter_mut().find(same) {
            Some(p) => p.products += shape.products,
            None => out.push(StepProduct {
                layer,
                pass,
                rows: shape.rows,
                cols: shape.cols,
                n,
                products: shape.products,
                chunks,
                bf16,
            }),
        }
    };
    for (name, net, n) in [("encoder", model.encoder(), c * (h + 1)), ("decoder", model.decoder(), c * (2 * h + 1))] {
        for (i, l) in net.linears().enumerate() {
            for shape in l.block_shapes() {
                add(format!("{name} {i}"), Pass::Forward, shape, n);
                add(format!("{name} {i}"), Pass::WeightGrad, shape, n);
                if name == "decoder" || i > 0 {
                    add(format!("{name} {i}"), Pass::InputGrad, shape, n);
                }
            }
        }
    }
    // The rollout's weight gradient in bf16: the first step's block and the other H - 1.
    for shape in model.koopman().block_shapes() {
        add("koopman".into(), Pass::WeightGrad, shape, c);
        if h > 1 {
            add("koopman".into(), Pass::WeightGrad, shape, c * (h - 1));
        }
    }
}

/// Times one product of `p`'s kind and sizes at `precision` (bf16 on this machine's
/// instruction set, with the weight packed beforehand as the training step packs it) on random
/// operands laid out as the training step lays them out: weights column-major, batches
/// feature-major. At least 5 repetitions and about `seconds`.
pub fn time_product(p: &StepProduct, precision: crate::Precision, seconds: f64) -> Timing {
    use crate::nn::mat::{Buf, padded, rows, rows_mut, zeros};
    let mut rng = stream(0, 11);
    // 64-byte aligned, as the step's work buffers are.
    let mut random = |len: usize| Buf::from_iter(64, (0..len).map(|_| rng.random_range(-1.0f32..1.0)));
    let (r, c, n, ld) = (p.rows, p.cols, p.n, padded(p.n));
    let w = random(r * c);
    let w = MatRef::from_column_major_slice(&w, r, c);
    let isa = crate::bf16::isa();
    let bf16 = match precision {
        crate::Precision::F32 => None,
        crate::Precision::Bf16 => Some(isa.unwrap_or_else(|e| panic!("{e}"))),
    };
    let mut packed = crate::bf16::PackedLhs::default();
    match p.pass {
        Pass::Forward | Pass::InputGrad => {
            let (wt, k, m) = if p.pass == Pass::Forward { (w, c, r) } else { (w.transpose(), r, c) };
            let x = random(k * ld);
            let mut y = zeros::<f32>(m * ld);
            if bf16.is_some() {
                packed.pack(wt);
            }
            timed(5, seconds, || {
                let (x, y) = (rows(&x, k, n, ld), rows_mut(&mut y, m, n, ld));
                match bf16 {
                    None => gemm(y, Accum::Replace, wt, x, 1.0, Par::Seq),
                    Some(isa) => crate::bf16::gemm_packed(isa, y, Accum::Replace, &packed, x, 1.0),
                }
            })
        }
        Pass::WeightGrad => {
            let (dy, x) = (random(r * ld), random(c * ld));
            let mut dw = Mat::<f32>::zeros(r, c);
            timed(5, seconds, || {
                let (dy, x) = (rows(&dy, r, n, ld), rows(&x, c, n, ld));
                match bf16 {
                    None => gemm(dw.as_mut(), Accum::Add, dy, x.transpose(), 1.0, Par::Seq),
                    Some(isa) => crate::bf16::gemm(isa, dw.as_mut(), Accum::Add, dy, x.transpose(), 1.0),
                }
            })
        }
    }
}
