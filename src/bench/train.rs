//! `dha bench train`: speed of one training step at the paper's sizes, against this machine's
//! f32 matrix-product rate measured in the same run (issue 6).
//!
//! Cases: `synthetic` (C10 and C5, state 50 = copies of the regular representation, latent 150,
//! hidden 256, 5 layers, H = 2, batch 1024, ELU) and `mini_cheetah` (K4xC2, state 46, latent
//! 230 = ratio 5, hidden 256, 5 layers, H = 30, batch 512, ReLU). The eDAE uses the same widths:
//! floor(256 / |G|) copies of the regular representation and ceil(|Z| / |X|) copies of the state.

use super::median;
use crate::cli::out::outln;
use anyhow::Context;
use clap::{Args, ValueEnum};
use dha_harmonics::{Group, Representation, Robot};
use dha_koopman::bf16;
use dha_koopman::nn::Activation;
use dha_koopman::par::Threads;
use dha_koopman::perf::{
    Timing, eval_bf16_share, eval_flops, floor_seconds, matmul_gflops, matmul_gflops_bf16, register_peaks,
    step_bf16_share as bf16_share, step_flops_on, time_eval, time_step, time_step_on, timed_transform,
};
use dha_koopman::symmetry::StateSymmetry;
use dha_koopman::train::StepOptions;
use dha_koopman::{InitScheme, ModelConfig, ModelKind, Precision, build_model};
use serde::Serialize;

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum BenchModel {
    Dae,
    /// The DAE trained on batches transformed by a group element (a step with a non-identity
    /// element: the batch's states are mapped by its matrix first)
    #[value(name = "dae_aug", alias = "dae-aug")]
    DaeAug,
    Edae,
    /// DAE and eDAE
    Both,
    /// DAE, DAE_aug and eDAE
    All,
}

impl BenchModel {
    /// The models timed, with their names in the output.
    pub(super) fn kinds(self) -> &'static [(ModelKind, &'static str)] {
        match self {
            BenchModel::Dae => &[(ModelKind::Dae, "dae")],
            BenchModel::DaeAug => &[(ModelKind::DaeAug, "dae_aug")],
            BenchModel::Edae => &[(ModelKind::Edae, "edae")],
            BenchModel::Both => &[(ModelKind::Dae, "dae"), (ModelKind::Edae, "edae")],
            BenchModel::All => &[(ModelKind::Dae, "dae"), (ModelKind::DaeAug, "dae_aug"), (ModelKind::Edae, "edae")],
        }
    }
}

/// The sizes timed: the paper's synthetic systems (state 50, C10 and C5) or the mini-cheetah.
/// The names are those of the `case` field of the output.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum BenchCase {
    Synthetic,
    #[value(name = "mini_cheetah", alias = "mini-cheetah")]
    MiniCheetah,
    All,
}

/// Precisions of the training step's products.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum BenchPrecision {
    F32,
    Bf16,
    /// f32, and bf16 where this CPU has it.
    Both,
}

/// Time one training step (forward, backward, Adam) of DAE and eDAE at the paper's sizes
/// The windows of a benchmarked step.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum BenchWindows {
    Recording,
    Distinct,
}

#[derive(Debug, Args)]
pub struct TrainBenchArgs {
    #[arg(long, value_enum, default_value_t = BenchModel::Both)]
    pub model: BenchModel,
    #[arg(long, value_enum, default_value_t = BenchCase::All)]
    pub case: BenchCase,
    /// Precision of the products: f32, bf16 (AMX or AVX-512 BF16; an error on a CPU with
    /// neither) or both (bf16 only where available)
    #[arg(long, value_enum, default_value_t = BenchPrecision::Both)]
    pub precision: BenchPrecision,
    /// bf16 rows run every product of the encoder and decoder in bf16, also where the rule of
    /// `precision = "bf16"` keeps it in f32 (to measure the rule)
    #[arg(long)]
    pub bf16_everywhere: bool,
    /// Threads for the matrix products
    #[arg(long, value_name = "N", default_value_t = 1)]
    pub threads: usize,
    /// Seconds of timing per model
    #[arg(long, value_name = "S", default_value_t = 3.0)]
    pub seconds: f64,
    /// Also time the validation pass of each model at the row's precision (a job's
    /// `validation_precision`): its rate against the step's
    #[arg(long)]
    pub eval: bool,
    /// With --eval: trajectories of this many states (at least the horizon + 1) in place of the
    /// case's own (201 synthetic, 1,000 mini-cheetah), as many as hold the same windows: how
    /// the pass does on short recordings
    #[arg(long, value_name = "STATES", requires = "eval")]
    pub eval_len: Option<usize>,
    /// Which windows the steps train on: `recording` draws batches from every window at
    /// stride 1 of trajectories shaped as the paper's full training split (118 trajectories of
    /// 200 states; the flat recording's 5,439 states), as a job does, so that neighbouring
    /// windows share states that are encoded once; `distinct` gives every window its own
    /// states (what PyTorch and JAX compute, koopman/bench)
    #[arg(long, value_enum, default_value_t = BenchWindows::Recording)]
    pub windows: BenchWindows,
    /// Times each precision this many times, in alternation, and reports the medians (and,
    /// with both precisions, the median of each round's bf16 / f32 speed ratio): on a machine
    /// whose speed drifts, the ratio of one round is measured in one state
    #[arg(long, value_name = "R", default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..))]
    pub rounds: u32,
    /// One JSON object per line
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Serialize)]
struct Row {
    case: &'static str,
    group: String,
    model: &'static str,
    precision: &'static str,
    /// The bf16 instruction set (`amx-bf16`, `avx512-bf16`), for bf16 rows.
    isa: Option<&'static str>,
    threads: usize,
    windows_per_s: f64,
    step_ms: f64,
    gflops: f64,
    flop_fraction: f64,
    /// The step's floor over its time: its f32 products at `peak_gflops` plus its bf16
    /// products at `peak_bf16_gflops` (the split counted at distinct states), over the time it
    /// took. 1 is no implementation faster on this core.
    floor_fraction: f64,
    /// The share of the step's FLOPs that run in bf16 (0 on f32 rows).
    bf16_flop_share: f64,
    gflop_per_step: f64,
    machine_gflops: f64,
    /// This machine's bf16 product rate (bf16 operands, f32 sums) with the same kernels.
    machine_bf16_gflops: Option<f64>,
    /// This core's register-only f32 FMA rate (`koopman::perf::register_peaks`): the limit of
    /// any f32 product here.
    peak_gflops: f64,
    /// The same for `VDPBF16PS`, on CPUs with AVX-512 BF16.
    peak_bf16_gflops: Option<f64>,
    params: usize,
    batch: usize,
    horizon: usize,
    /// `recording` or `distinct` (`--windows`).
    windows: &'static str,
    /// The distinct states a step encodes (median over the rounds; `batch (horizon + 1)` with
    /// distinct windows): `gflop_per_step` counts the products these need.
    states_per_step: usize,
    steps_timed: usize,
    /// The validation pass at the row's precision (every window of the case's validation
    /// horizon of 8 trajectories of the case's length, or of as many windows of trajectories of
    /// `eval_len` states, as a job evaluates them): its matrix-product rate, for comparison
    /// with the step's `gflops`; with --eval.
    eval_gflops: Option<f64>,
    /// The validation pass's floor over its time, as `floor_fraction`.
    eval_floor_fraction: Option<f64>,
    eval_windows_per_s: Option<f64>,
    eval_len: Option<usize>,
    rounds: u32,
    /// On bf16 rows timed beside f32: the bf16 step's speed over the f32 step's, the median,
    /// least and greatest over the rounds.
    bf16_speedup: Option<[f64; 3]>,
}

pub(super) struct Case {
    pub(super) name: &'static str,
    pub(super) group: &'static str,
    pub(super) rep: Representation,
    pub(super) latent: usize,
    pub(super) batch: usize,
    pub(super) horizon: usize,
    pub(super) activation: Activation,
    /// The training split's trajectory lengths at train ratio 1.
    pub(super) train_lens: Vec<usize>,
    /// Validation windows' horizon and trajectory length, as the paper's jobs have them.
    pub(super) eval_horizon: usize,
    pub(super) eval_len: usize,
}

pub(super) fn cases(which: BenchCase) -> anyhow::Result<Vec<Case>> {
    let mut out = Vec::new();
    if matches!(which, BenchCase::Synthetic | BenchCase::All) {
        for group in ["C10", "C5"] {
            let g = Group::parse(group)?;
            let reg = Representation::regular(&g)?;
            let rep = Representation::direct_sum(std::iter::repeat_n(&reg, 50 / g.order()))?;
            out.push(Case {
                name: "synthetic",
                group,
                rep,
                latent: 150,
                batch: 1024,
                horizon: 2,
                activation: Activation::Elu,
                train_lens: vec![dha_koopman::data::linear::FRAMES; dha_koopman::data::linear::TRAIN_TRAJECTORIES],
                eval_horizon: 20,
                eval_len: 201,
            });
        }
    }
    if matches!(which, BenchCase::MiniCheetah | BenchCase::All) {
        let rep = Robot::builtin("mini_cheetah")?.representation("K4xC2")?.clone();
        out.push(Case {
            name: "mini_cheetah",
            group: "K4xC2",
            rep,
            latent: 230,
            batch: 512,
            horizon: 30,
            activation: Activation::Relu,
            // The training split of the flat recording's 7,771 frames (70%).
            train_lens: vec![5439],
            eval_horizon: 30,
            eval_len: 1000,
        });
    }
    Ok(out)
}

/// The model of a case: hidden 256, 5 layers.
pub(super) fn model_config(case: &Case, kind: ModelKind) -> ModelConfig {
    ModelConfig {
        kind,
        latent_dim: case.latent,
        hidden: 256,
        layers: 5,
        activation: case.activation,
        init: InitScheme::PAPER,
    }
}

pub fn bench_train(args: &TrainBenchArgs) -> anyhow::Result<()> {
    anyhow::ensure!(args.threads >= 1, "--threads must be at least 1");
    if let Some(len) = args.eval_len {
        let h = cases(args.case)?.iter().map(|c| c.eval_horizon).max().unwrap_or(0);
        anyhow::ensure!(
            len > h,
            "--eval-len {len}: a trajectory needs at least {} states for windows of horizon {h}",
            h + 1
        );
    }
    let threads = Threads::new(args.threads)?;
    let isa = bf16::isa();
    let precisions = match (args.precision, &isa) {
        (BenchPrecision::F32, _) => vec![Precision::F32],
        (BenchPrecision::Bf16, Err(e)) => anyhow::bail!("--precision bf16: {e}"),
        (BenchPrecision::Bf16, Ok(_)) => vec![Precision::Bf16],
        (BenchPrecision::Both, Err(_)) => vec![Precision::F32],
        (BenchPrecision::Both, Ok(_)) => vec![Precision::F32, Precision::Bf16],
    };
    let machine = threads.install(|par| matmul_gflops(par, 1.0));
    let machine_bf16 = isa.as_ref().ok().map(|&isa| threads.install(|_| matmul_gflops_bf16(isa, 1.0)));
    let (peak, peak_bf16) = threads.install(|_| register_peaks());
    if !args.json {
        let bf16_peak = peak_bf16.map(|p| format!(", VDPBF16PS {p:.1}")).unwrap_or_default();
        outln!(
            "register-only peak of one core: f32 FMA ({}) {peak:.1}{bf16_peak} GFLOP/s",
            dha_koopman::nn::f32_isa()
        )?;
        outln!("f32 matmul (512 x 512 x 2048, faer, {} thread(s)): {machine:.1} GFLOP/s", args.threads)?;
        match (&isa, machine_bf16) {
            (Ok(isa), Some(rate)) => outln!("bf16 matmul (512 x 512 x 2048, {isa}, one thread): {rate:.1} GFLOP/s")?,
            (Err(e), _) => outln!("bf16: {e}")?,
            _ => {}
        }
    }
    let models = args.model.kinds();
    for case in cases(args.case)? {
        let sym = StateSymmetry::new(&case.rep).context("decomposing the state representation")?;
        for &(kind, name) in models {
            let config = model_config(&case, kind);
            let f32_model = build_model::<f32>(&config, &sym)?;
            let element = timed_transform(kind, &sym);
            let latent_weight = dha_proto::job::default_latent_weight(config.kind);
            let options = StepOptions { latent_weight, transform: element.as_deref() };
            let models = precisions
                .iter()
                .map(|&precision| {
                    if args.bf16_everywhere && precision == Precision::Bf16 {
                        f32_model.with_bf16_everywhere()
                    } else {
                        f32_model.with_precision(precision)
                    }
                })
                .collect::<Result<Vec<_>, _>>()?;
            // Each precision timed `rounds` times in alternation: the ratio of each round is
            // taken on the machine in one state.
            let mut rounds = vec![Vec::new(); models.len()];
            for _ in 0..args.rounds {
                for (model, times) in models.iter().zip(&mut rounds) {
                    let (b, h) = (case.batch, case.horizon);
                    times.push(match args.windows {
                        BenchWindows::Distinct => {
                            (time_step(model, b, h, options, &threads, args.seconds), b * (h + 1))
                        }
                        BenchWindows::Recording => {
                            let (t, states) =
                                time_step_on(model, (&case.train_lens, b), h, options, &threads, args.seconds);
                            (t, states.round() as usize)
                        }
                    });
                }
            }
            let ratios: Vec<f64> = match &rounds[..] {
                [f, b] => f.iter().zip(b).map(|((f, _), (b, _))| f.seconds / b.seconds).collect(),
                _ => Vec::new(),
            };
            for ((&precision, model), times) in precisions.iter().zip(&models).zip(&rounds) {
                let t = Timing {
                    seconds: median(times.iter().map(|t| t.0.seconds).collect()),
                    best: times.iter().map(|t| t.0.best).fold(f64::INFINITY, f64::min),
                    reps: times.iter().map(|t| t.0.reps).sum(),
                };
                let states = median(times.iter().map(|t| t.1 as f64).collect()).round() as usize;
                let flops = step_flops_on(model, case.batch, case.horizon, states);
                let gflops = flops / t.seconds / 1e9;
                let peaks = (peak, peak_bf16.unwrap_or(peak));
                let share = bf16_share(model, case.batch, case.horizon);
                let eval = args.eval.then(|| {
                    let h = case.eval_horizon;
                    let len = args.eval_len.unwrap_or(case.eval_len);
                    // The windows of 8 trajectories of the case's own length.
                    let n = (8 * (case.eval_len - h)).div_ceil(len - h);
                    let e = time_eval(model, n, len, h, &threads, args.seconds);
                    let lens = vec![len; n];
                    let flops = eval_flops(model, &lens, h);
                    let floor = floor_seconds(flops, eval_bf16_share(model, &lens, h), peaks);
                    (flops / e.seconds / 1e9, (n * (len - h)) as f64 / e.seconds, len, floor / e.seconds)
                });
                let row = Row {
                    case: case.name,
                    group: case.group.to_owned(),
                    model: name,
                    precision: precision.as_str(),
                    isa: (precision == Precision::Bf16).then(|| isa.as_ref().map(|i| i.name()).unwrap_or("none")),
                    threads: args.threads,
                    windows_per_s: case.batch as f64 / t.seconds,
                    step_ms: t.seconds * 1e3,
                    gflops,
                    flop_fraction: gflops
                        / if precision == Precision::Bf16 { machine_bf16.unwrap_or(machine) } else { machine },
                    floor_fraction: floor_seconds(flops, share, peaks) / t.seconds,
                    bf16_flop_share: share,
                    gflop_per_step: flops / 1e9,
                    machine_gflops: machine,
                    machine_bf16_gflops: machine_bf16,
                    peak_gflops: peak,
                    peak_bf16_gflops: peak_bf16,
                    params: model.n_params(),
                    batch: case.batch,
                    horizon: case.horizon,
                    windows: match args.windows {
                        BenchWindows::Recording => "recording",
                        BenchWindows::Distinct => "distinct",
                    },
                    states_per_step: states,
                    steps_timed: t.reps,
                    eval_gflops: eval.map(|e| e.0),
                    eval_floor_fraction: eval.map(|e| e.3),
                    eval_windows_per_s: eval.map(|e| e.1),
                    eval_len: eval.map(|e| e.2),
                    rounds: args.rounds,
                    bf16_speedup: (precision == Precision::Bf16 && !ratios.is_empty()).then(|| {
                        let lo = ratios.iter().copied().fold(f64::INFINITY, f64::min);
                        let hi = ratios.iter().copied().fold(0.0, f64::max);
                        [median(ratios.clone()), lo, hi]
                    }),
                };
                if args.json {
                    outln!("{}", serde_json::to_string(&row)?)?;
                } else {
                    outln!(
                        "{:<12} {:<5} {:<7} {:<4} threads {}  {:>9.0} windows/s  step {:>8.2} ms  {:>6.1} GFLOP/s ({:>4.1}% of {} matmul, {:>4.1}% of the floor)  {:.2} GFLOP/step  {} params",
                        row.case,
                        row.group,
                        row.model,
                        row.precision,
                        row.threads,
                        row.windows_per_s,
                        row.step_ms,
                        row.gflops,
                        100.0 * row.flop_fraction,
                        row.precision,
                        100.0 * row.floor_fraction,
                        row.gflop_per_step,
                        row.params
                    )?;
                    if let Some([mid, lo, hi]) = row.bf16_speedup {
                        outln!(
                            "{:<12} {:<5} {:<7} bf16 / f32 speed: {mid:.2}x (median of {} alternated rounds, {lo:.2}x to {hi:.2}x)",
                            row.case,
                            row.group,
                            row.model,
                            row.rounds
                        )?;
                    }
                    if let (Some(g), Some(w), Some(f)) =
                        (row.eval_gflops, row.eval_windows_per_s, row.eval_floor_fraction)
                    {
                        outln!(
                            "{:<12} {:<5} {:<7} {:<4} validation pass  {w:>9.0} windows/s  {g:>6.1} GFLOP/s ({:.2}x the step's rate, {:>4.1}% of the floor)",
                            row.case,
                            row.group,
                            row.model,
                            row.precision,
                            g / row.gflops,
                            100.0 * f
                        )?;
                    }
                }
            }
        }
    }
    Ok(())
}
