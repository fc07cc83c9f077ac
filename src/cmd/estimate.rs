//! `dha estimate SWEEP.toml`: what a sweep will cost on this machine before it runs.

use std::path::PathBuf;

use clap::Args;
use dha_exec::cost::{Options, SweepEstimate, duration};

use crate::cli::estimate::{CALIBRATION_SECONDS, estimate_with_progress};
use crate::cli::out::{out, outln};
use crate::cli::sweep_file::read_sweep;

/// Estimate a sweep's CPU-hours and wall time on this machine, per case and in all
///
/// Each job's work (training windows, epochs, validation checks, evaluated windows) is counted
/// from its configuration and dataset; this machine's speed on it is measured in real training
/// steps and evaluation passes, a second or two per kind of job (model, sizes, batch, horizons,
/// precision, threads), and cached (--cache-file) until the CPU or the dha build changes. The
/// estimate is that of the full epoch budgets: jobs that stop early take less. The last line is
/// the floor of the same work: every matrix product at this core's register-only peak of its
/// precision, which no implementation can beat, and how far the estimate is from it.
#[derive(Debug, Args)]
pub struct EstimateArgs {
    /// The sweep file (TOML)
    pub sweep: PathBuf,
    /// Worker processes on machines like this one
    #[arg(long, value_name = "N", default_value_t = 1, value_parser = crate::cli::num::positive)]
    pub workers: usize,
    /// Job slots per worker (default: the available cores / (workers x threads per job), at
    /// least 1, as `dha run` and `dha worker` choose)
    #[arg(long, value_name = "S", value_parser = crate::cli::num::positive)]
    pub slots: Option<usize>,
    /// Threads each job uses
    #[arg(long, value_name = "N", default_value_t = 1, value_parser = crate::cli::num::positive)]
    pub threads_per_job: usize,
    #[arg(long, value_name = "DIR", env = "DHA_DATA_DIR", help = crate::cli::data_dir::HELP)]
    pub data_dir: Option<PathBuf>,
    /// Measure again even when the cache holds this machine's speed
    #[arg(long)]
    pub recalibrate: bool,
    /// Seconds of measurement per kind of job not yet calibrated
    #[arg(long, value_name = "S", default_value_t = CALIBRATION_SECONDS)]
    pub calibration_seconds: f64,
    /// One JSON object: cpu_hours, wall_seconds, floor_cpu_hours, and the same per case
    #[arg(long)]
    pub json: bool,
}

pub fn estimate_command(args: &EstimateArgs) -> anyhow::Result<()> {
    if !(args.calibration_seconds > 0.0 && args.calibration_seconds.is_finite()) {
        anyhow::bail!("--calibration-seconds: give a positive number of seconds");
    }
    let (_, _, sweep) = read_sweep(&args.sweep)?;
    let cores = dha_exec::policy::available_cores();
    let slots =
        args.slots.unwrap_or_else(|| dha_exec::policy::default_slots(cores, args.workers, args.threads_per_job));
    let data_dir = crate::cli::data_dir::resolve(args.data_dir.as_deref());
    let opts = Options::this_machine(args.workers, slots, args.threads_per_job, data_dir, args.calibration_seconds);
    let e = estimate_with_progress(&sweep, &opts, args.recalibrate, !args.json)?;
    if args.json {
        outln!("{}", serde_json::to_string_pretty(&e)?)?;
        return Ok(());
    }
    out!("{}", table(&e))?;
    outln!("{}", e.summary())?;
    if e.floor_cpu_hours > 0.0 {
        outln!("{}", e.floor_line())?;
    }
    Ok(())
}

/// One row per case: its varied values, jobs, one job's time and its parts, CPU-hours, wall.
fn table(e: &SweepEstimate) -> String {
    let keys: Vec<String> = e.cases.first().map(|c| c.params.keys().cloned().collect()).unwrap_or_default();
    let mut header: Vec<String> = keys.iter().map(|k| dha_proto::sweep::short_name(k).to_owned()).collect();
    header.extend(["jobs", "one job", "steps", "validation", "test", "CPU-hours", "wall"].map(str::to_owned));
    let mut rows = vec![header];
    for c in &e.cases {
        let mut row: Vec<String> = keys
            .iter()
            .map(|k| match &c.params[k] {
                serde_json::Value::String(s) => s.clone(),
                v => v.to_string(),
            })
            .collect();
        row.extend([
            c.jobs.to_string(),
            duration(c.job_seconds),
            duration(c.parts.steps),
            duration(c.parts.validation),
            duration(c.parts.test),
            format!("{:.2}", c.cpu_hours),
            duration(c.wall_seconds),
        ]);
        rows.push(row);
    }
    crate::cli::table::render(&rows)
}
