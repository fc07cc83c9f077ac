//! `dha bench`: benchmarks, not tests; each prints its figures as lines (or JSON objects).
//!
//! - [`orchestrator`]: `dispatch` and `ingest`, the orchestrator's throughput through real Zenoh
//!   on loopback and the real SQLite writer;
//! - [`soak`]: worker and coordinator processes killed and restarted during a sweep;
//! - [`train`]: one training step at the paper's sizes;
//! - [`peaks`]: the core's register-only peaks per instruction set and FMA chain count;
//! - [`products`]: each of its matrix products in f32 and bf16, and which one the bf16 rule picks;
//! - [`checkpoint`]: what checkpoints cost a training job;
//! - [`dashboard`]: the dashboard's answers on a big database;
//! - [`estimate`]: `dha estimate`'s prediction of sample jobs against their measured time.

mod checkpoint;
mod dashboard;
mod estimate;
mod orchestrator;
mod peaks;
mod products;
mod soak;
mod train;

use clap::{Args, Subcommand};

use crate::cli::runtime::{init_tracing, runtime};

/// Measure the orchestrator's throughput on this machine
#[derive(Debug, Args)]
pub struct BenchArgs {
    #[command(subcommand)]
    pub what: BenchWhat,
}

#[derive(Debug, Subcommand)]
pub enum BenchWhat {
    /// No-op jobs leased, run and delivered per second, with worker processes on loopback
    Dispatch(orchestrator::DispatchArgs),
    /// Metric points ingested per second (published over Zenoh, stored in SQLite), checked by
    /// a count at the end
    Ingest(orchestrator::IngestArgs),
    /// One training step of DAE and eDAE at the paper's sizes, against this machine's f32
    /// matrix-product rate
    Train(train::TrainBenchArgs),
    /// Every matrix product of a training step whose precision follows the model's, timed in
    /// f32 and in bf16 at its own sizes: where bf16 pays on this CPU, and whether the rule
    /// that `precision = "bf16"` follows picks the faster one
    Products(products::ProductsBenchArgs),
    /// This core's register-only f32 and bf16 peaks (the limit every share of the peak is
    /// measured against) on each instruction set it runs and at each number of independent FMA
    /// chains, the fitted count marked
    Peaks(peaks::PeaksBenchArgs),
    /// Worker processes killed and restarted at random (and the coordinator once) during a
    /// sweep of no-op jobs with metric points: jobs lost, duplicated, points missing, the
    /// coordinator's memory, and `dha status` latency with many jobs in the database
    Soak(soak::SoakArgs),
    /// Checkpoints of training jobs: their size, the time to write and read one, and their
    /// cost at the default interval, from jobs trained with and without them
    Checkpoint(checkpoint::CheckpointBenchArgs),
    /// The dashboard's answers (sweeps page, job page, sweep page) on a database of 100,000
    /// jobs and 10 million metric points: median and p95 over repeated requests
    Dashboard(dashboard::DashboardBenchArgs),
    /// Sample jobs of a sweep trained here: `dha estimate`'s prediction against their measured
    /// wall time, in all and by part
    Estimate(estimate::EstimateBenchArgs),
}

/// The median of `v` (the upper one of an even count; NaN when empty): `koopman::perf`'s.
fn median(mut v: Vec<f64>) -> f64 {
    dha_koopman::perf::median(&mut v)
}

pub fn bench(args: &BenchArgs) -> anyhow::Result<()> {
    init_tracing("warn");
    match &args.what {
        BenchWhat::Dispatch(a) => runtime(4)?.block_on(orchestrator::dispatch(a)),
        BenchWhat::Ingest(a) => runtime(4)?.block_on(orchestrator::ingest(a)),
        BenchWhat::Train(a) => train::bench_train(a),
        BenchWhat::Products(a) => products::bench_products(a),
        BenchWhat::Peaks(a) => peaks::bench_peaks(a),
        BenchWhat::Soak(a) => runtime(4)?.block_on(soak::soak(a)),
        BenchWhat::Dashboard(a) => dashboard::bench_dashboard(a),
        BenchWhat::Checkpoint(a) => checkpoint::checkpoint(a),
        BenchWhat::Estimate(a) => estimate::bench_estimate(a),
    }
}
