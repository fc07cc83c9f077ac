//! `dha bench estimate SWEEP.toml`: `dha estimate`'s prediction of sample jobs of a sweep
//! against their measured wall time on this machine, each run as a worker runs it (one job at a
//! time on one slot).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use clap::Args;
use dha_exec::cost::{Options, job_costs};
use dha_exec::execute::{ExecContext, execute};
use dha_proto::JobSpec;
use serde::Serialize;

use dha_exec::calibration;
use crate::cli::out::outln;
use crate::cli::sweep_file::read_sweep;

/// Sample jobs of a sweep: their estimated against their measured seconds on this machine
#[derive(Debug, Args)]
pub struct EstimateBenchArgs {
    /// The sweep file (TOML)
    pub sweep: PathBuf,
    /// Jobs to run, spread evenly over the sweep's cases (every case when this is at least
    /// the number of cases); one seed each
    #[arg(long, value_name = "N", default_value_t = 4, value_parser = crate::cli::num::positive)]
    pub sample: usize,
    /// Run each sample job with this epoch budget instead of its own (the same sizes, a
    /// shorter run: the estimate is made for the same budget)
    #[arg(long, value_name = "E", value_parser = crate::cli::num::positive_u32)]
    pub epochs: Option<u32>,
    /// Threads each job uses
    #[arg(long, value_name = "N", default_value_t = 1, value_parser = crate::cli::num::positive)]
    pub threads: usize,
    #[arg(long, value_name = "DIR", env = "DHA_DATA_DIR", help = crate::cli::data_dir::HELP)]
    pub data_dir: Option<PathBuf>,
    /// One JSON object per line
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Serialize)]
struct Row {
    sweep: String,
    job: usize,
    case: String,
    epochs_budget: u32,
    epochs_run: u32,
    estimated_seconds: f64,
    /// The estimate for the epochs the job really ran (it may stop early).
    estimated_for_epochs_run: f64,
    measured_seconds: f64,
    /// measured / estimated.
    ratio: f64,
    ratio_for_epochs_run: f64,
    /// Seconds by part, measured, and estimated for the epochs run.
    measured_parts: Option<dha_koopman::cost::Cost>,
    estimated_parts: dha_koopman::cost::Cost,
    machine: String,
}

pub fn bench_estimate(args: &EstimateBenchArgs) -> anyhow::Result<()> {
    let (_, _, sweep) = read_sweep(&args.sweep)?;
    let data_dir = crate::cli::data_dir::resolve(args.data_dir.as_deref());
    // One job per case (the first seed), `sample` of them spread over the cases.
    let mut firsts: Vec<(usize, JobSpec)> = Vec::new();
    for (i, j) in sweep.jobs.iter().enumerate() {
        if j.seed == sweep.seeds[0] {
            firsts.push((i, j.clone()));
        }
    }
    let n = args.sample.min(firsts.len());
    let picked: Vec<(usize, JobSpec)> = (0..n).map(|k| firsts[k * firsts.len() / n].clone()).collect();
    let mut cal = calibration::load(false, &crate::cli::estimate::build());
    let opts = Options::this_machine(1, 1, args.threads, data_dir.clone(), crate::cli::estimate::CALIBRATION_SECONDS);
    let machine = cal.machine.clone();
    for (index, spec) in picked {
        let spec = match args.epochs {
            Some(e) => spec.modified(|s| s.training.epochs = e)?,
            None => spec,
        };
        let case = serde_json::to_string(&spec.model.kind)? + " " + &describe_system(&spec);
        let costs = job_costs(std::slice::from_ref(&spec), &opts, &mut cal, &mut |_| {})?.seconds;
        calibration::save(&cal)?;
        let estimated = costs[0].total();
        let ctx = ExecContext::new(data_dir.clone(), args.threads);
        let start = Instant::now();
        let done = execute(&spec, &ctx, &mut |_| {})
            .map_err(|e| anyhow::anyhow!("{}", e.message))
            .context("the sample job")?;
        let measured = start.elapsed().as_secs_f64();
        let epochs_run = done.result.epochs;
        let at_run = spec.modified(|s| s.training.epochs = epochs_run.max(1))?;
        let run_costs = job_costs(std::slice::from_ref(&at_run), &opts, &mut cal, &mut |_| {})?.seconds;
        let estimated_run = run_costs[0].total();
        let row = Row {
            sweep: sweep.name.clone(),
            job: index,
            case,
            epochs_budget: spec.training.epochs,
            epochs_run,
            estimated_seconds: estimated,
            estimated_for_epochs_run: estimated_run,
            measured_seconds: measured,
            ratio: measured / estimated,
            ratio_for_epochs_run: measured / estimated_run,
            measured_parts: done.timing.map(|t| dha_koopman::cost::Cost {
                data: t.data,
                steps: t.training - t.validation,
                validation: t.validation,
                test: t.test,
            }),
            estimated_parts: run_costs[0],
            machine: machine.clone(),
        };
        if args.json {
            outln!("{}", serde_json::to_string(&row)?)?;
        } else {
            outln!(
                "{} job {index} ({}): {} of {} epochs, measured {:.1} s, estimated {:.1} s ({:.2}x), for the epochs run {:.1} s ({:.2}x)",
                row.sweep,
                row.case,
                row.epochs_run,
                row.epochs_budget,
                row.measured_seconds,
                row.estimated_seconds,
                row.ratio,
                row.estimated_for_epochs_run,
                row.ratio_for_epochs_run
            )?;
            let part = |c: &dha_koopman::cost::Cost| {
                format!(
                    "data {:.1} s, steps {:.1} s, validation {:.1} s, test {:.1} s",
                    c.data, c.steps, c.validation, c.test
                )
            };
            if let Some(m) = &row.measured_parts {
                outln!("    measured  {}\n    estimated {}", part(m), part(&row.estimated_parts))?;
            }
        }
    }
    Ok(())
}

/// `linear C10 |X| 50 ratio 1` or `mini_cheetah K4xC2 ratio 0.5`.
fn describe_system(spec: &JobSpec) -> String {
    let v = serde_json::to_value(&spec.system).unwrap_or_default();
    let field = |k: &str| v.get(k).map(|x| x.to_string().trim_matches('"').to_owned());
    let mut out = spec.system_kind().to_owned();
    for (k, label) in [("group", ""), ("state_dim", "|X| "), ("train_ratio", "ratio ")] {
        if let Some(x) = field(k) {
            out.push_str(&format!(" {label}{x}"));
        }
    }
    out
}
