//! Measuring the training step: its floating-point operation count, this machine's f32
//! matrix-product rate, and the step's speed (for `dha bench train`).

use std::time::Instant;

use faer::{Accum, Mat, Par};
use rand::Rng;

use crate::model::Model;
use crate::nn::Op;
use crate::nn::mat::gemm;
use crate::train::{Stepper, stream};

/// `Par::Seq` for one thread, faer's rayon parallelism for more.
pub fn parallelism(threads: usize) -> Par {
    if threads <= 1 { Par::Seq } else { Par::rayon(threads) }
}

/// Floating-point operations (2 per multiply-add) of the matrix products of one training step of
/// `windows` windows of horizon `horizon`: encoder on `B(H+1)` states, `H` Koopman steps on `B`,
/// decoder on `B(2H+1)`; backward passes cost two products per linear map (weights and inputs)
/// except the encoder's first map (no input gradient), one per change of basis. Elementwise work
/// (activations, norms, Adam) is not counted.
pub fn step_flops(model: &Model<f32>, windows: usize, horizon: usize) -> f64 {
    let (b, h) = (windows as f64, horizon as f64);
    let net = |ops: &[Op<f32>], n: f64, first_needs_dx: bool| -> f64 {
        let mut macs = 0.0;
        for (i, op) in ops.iter().enumerate() {
            match op {
                Op::Linear(l) => {
                    let m = l.macs_per_sample() as f64 * n;
                    macs += m * if i == 0 && !first_needs_dx { 2.0 } else { 3.0 };
                }
                Op::ToIso(basis) | Op::FromIso(basis) => macs += 2.0 * basis.macs_per_sample() as f64 * n,
                Op::Act(_) => {}
            }
        }
        macs
    };
    let enc = net(model.encoder().ops(), b * (h + 1.0), false);
    let dec = net(model.decoder().ops(), b * (2.0 * h + 1.0), true);
    let k = 3.0 * model.koopman().macs_per_sample() as f64 * b * h;
    2.0 * (enc + dec + k)
}

/// This machine's f32 matrix-product rate in GFLOP/s with faer at parallelism `par`: the best of
/// repeated `512 x 512 x 2048` products over about `seconds`.
pub fn matmul_gflops(par: Par, seconds: f64) -> f64 {
    let (m, k, n) = (512, 512, 2048);
    let mut rng = stream(0, 9);
    let a = Mat::<f32>::from_fn(m, k, |_, _| rng.random_range(-1.0..1.0));
    let b = Mat::<f32>::from_fn(k, n, |_, _| rng.random_range(-1.0..1.0));
    let mut c = Mat::<f32>::zeros(m, n);
    let flops = 2.0 * (m * k * n) as f64;
    let start = Instant::now();
    let mut best = f64::INFINITY;
    let mut reps = 0;
    while reps < 3 || start.elapsed().as_secs_f64() < seconds {
        let t = Instant::now();
        gemm(c.as_mut(), Accum::Replace, a.as_ref(), b.as_ref(), 1.0, par);
        best = best.min(t.elapsed().as_secs_f64());
        reps += 1;
    }
    flops / best / 1e9
}

/// Timing of the training step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepTiming {
    /// Median seconds per step.
    pub seconds: f64,
    pub steps: usize,
}

/// Times optimisation steps on random windows (the cost does not depend on the data): two
/// warm-up steps, then at least 5 steps and about `seconds`; reports the median.
pub fn time_step(model: &Model<f32>, windows: usize, horizon: usize, latent_weight: f64, par: Par, seconds: f64) -> StepTiming {
    let mut params = model.init(&mut stream(0, 1));
    let mut stepper = Stepper::new(model, windows, horizon, 1e-4);
    let mut rng = stream(0, 8);
    for v in stepper.batch_mut().iter_mut() {
        *v = rng.random_range(-1.0..1.0);
    }
    for _ in 0..2 {
        stepper.step(model, &mut params, windows, latent_weight, None, par);
    }
    let mut times = Vec::new();
    let start = Instant::now();
    while times.len() < 5 || start.elapsed().as_secs_f64() < seconds {
        let t = Instant::now();
        stepper.step(model, &mut params, windows, latent_weight, None, par);
        times.push(t.elapsed().as_secs_f64());
    }
    times.sort_by(f64::total_cmp);
    StepTiming { seconds: times[times.len() / 2], steps: times.len() }
}
