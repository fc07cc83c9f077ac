//! `dha predict`: forecasts of a saved model, from given initial states or over a dataset's
//! split, with the products of the worker's evaluation.

use std::path::PathBuf;

use anyhow::{Context, bail};
use clap::{Args, ValueEnum};
use dha_exec::execute::{ExecContext, run_config};
use dha_koopman::artifact::SavedModel;
use dha_koopman::data::trajectories::{self, TrainSelection, TrajectoriesConfig};
use dha_koopman::data::{Dataset, npy};
use dha_koopman::{Evaluation, evaluate_test, experiment};
use dha_proto::JobSpec;
use serde_json::json;

use crate::cli::out::outln;

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Split {
    Train,
    Val,
    Test,
}

/// Forecast with a saved model: from the initial states of an .npy file (`--initial`), or over
/// every trajectory of a dataset's split (`--split`), printing the split's state_pred_loss
/// exactly as the job's own evaluation computed it
#[derive(Debug, Args)]
#[command(group(clap::ArgGroup::new("from").required(true).args(["initial", "split"])))]
pub struct PredictArgs {
    /// The model file (`dha model export`, `dha train --save-model`)
    #[arg(long, value_name = "MODEL.safetensors")]
    pub model: PathBuf,
    /// Initial states: an .npy array of shape [n, state dim] (or [state dim]), float32 or
    /// float64, in the dataset's original units (the model standardises them itself)
    #[arg(long, value_name = "X0.npy")]
    pub initial: Option<PathBuf>,
    /// Steps to forecast; with --split, default the horizon of the job's test windows
    #[arg(long, value_name = "N", value_parser = crate::cli::num::positive)]
    pub steps: Option<usize>,
    /// Write the forecasts as float64 .npy of shape [n, N + 1, state dim], the initial states
    /// first, in original units (required with --initial)
    #[arg(long, value_name = "TRAJ.npy")]
    pub out: Option<PathBuf>,
    /// Evaluate on this split of the job's own dataset (rebuilt from the job spec in the model
    /// file), or of --dataset: prints the state_pred_loss over every window of N + 1 states,
    /// and with --out writes the forecast from each trajectory's first state
    #[arg(long, value_enum, value_name = "SPLIT")]
    pub split: Option<Split>,
    /// With --split: a trajectories dataset directory (train.npy, val.npy, test.npy,
    /// dataset.json; see the README) instead of the job's own dataset
    #[arg(long, value_name = "DIR", requires = "split")]
    pub dataset: Option<PathBuf>,
    #[arg(long, value_name = "DIR", env = "DHA_DATA_DIR", help = crate::cli::data_dir::HELP)]
    pub data_dir: Option<PathBuf>,
    /// Threads for the evaluation (the numbers do not depend on it)
    #[arg(long, value_name = "N", default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=1024))]
    pub threads: u64,
    /// Print the evaluation as JSON
    #[arg(long, requires = "split")]
    pub json: bool,
}

pub fn predict(args: &PredictArgs) -> anyhow::Result<()> {
    let m = dha_exec::model_file::read_koopman(&args.model)?;
    match (&args.initial, args.split) {
        (Some(x0), _) => from_initial(args, &m, x0),
        (None, Some(split)) => over_split(args, &m, split),
        (None, None) => unreachable!("clap requires --initial or --split"),
    }
}

fn from_initial(args: &PredictArgs, m: &SavedModel, path: &std::path::Path) -> anyhow::Result<()> {
    let Some(out) = &args.out else {
        bail!("--initial needs --out TRAJ.npy, where the forecasts go");
    };
    let steps = args.steps.context("--initial needs --steps N")?;
    let a = npy::read(path)?;
    let d = m.state_dim();
    let n = match a.shape.as_slice() {
        [x] if *x == d => 1,
        [n, x] if *x == d => *n,
        shape => bail!(
            "{}: shape {shape:?}; the model's states have {d} dimensions: give [n, {d}] (or [{d}])",
            path.display()
        ),
    };
    if let Some(i) = a.data.iter().position(|v| !v.is_finite()) {
        bail!("{}: value {i} (state {}, coordinate {}) is not finite", path.display(), i / d, i % d);
    }
    let total = n.checked_mul(steps + 1).and_then(|v| v.checked_mul(d)).filter(|&v| v <= 1 << 31);
    if total.is_none() {
        bail!("{n} states x {} steps x {d} dimensions is too large a forecast (at most 2^31 values)", steps + 1);
    }
    let traj = m.forecast(&a.data, steps);
    npy::write(out, &[n, steps + 1, d], &traj, false)?;
    outln!("{n} forecasts of {steps} steps ({} s each) written to {}", m.header.dt, out.display())?;
    Ok(())
}

/// The dataset a split is taken from: `--dataset`, else the job's own.
fn dataset(args: &PredictArgs, m: &SavedModel) -> anyhow::Result<(Dataset, String)> {
    let spec_value = m.header.job.get("spec").cloned();
    let spec = spec_value.map(serde_json::from_value::<JobSpec>).transpose().map_err(|e| {
        anyhow::anyhow!("{}: the job spec in the model file does not parse in this release: {e}", args.model.display())
    })?;
    let data_dir = crate::cli::data_dir::resolve(args.data_dir.as_deref());
    if let Some(dir) = &args.dataset {
        let group = match spec.as_ref().map(|s| &s.system) {
            Some(dha_proto::SystemSpec::Trajectories { group, .. }) => group.clone(),
            _ => None,
        };
        let config =
            TrajectoriesConfig { dir: dir.clone(), group, train: TrainSelection::Ratio { ratio: 1.0, seed: 0 } };
        return Ok((trajectories::dataset(&config)?, dir.display().to_string()));
    }
    let Some(spec) = spec else {
        bail!("{}: the model file names no job spec: give the data with --dataset DIR", args.model.display());
    };
    let ctx = ExecContext::new(data_dir, args.threads as usize);
    let config = run_config(&spec, &ctx).map_err(|f| anyhow::anyhow!("the model's job: {}", f.message))?;
    let data = experiment::load_dataset(&config.system, config.train.hyper.horizon)?;
    Ok((data, format!("the job's own dataset ({})", spec.system_kind())))
}

fn over_split(args: &PredictArgs, m: &SavedModel, split: Split) -> anyhow::Result<()> {
    let (mut data, source) = dataset(args, m)?;
    m.check_dataset(&data)?;
    let recorded = m.header.record.state_pred_loss;
    let horizon = args.steps.unwrap_or(m.header.record.test_horizon);
    let name = match split {
        Split::Train => {
            data.test = std::mem::take(&mut data.train);
            // Training trajectories hold no orbit copies.
            data.orbit = 1;
            "train"
        }
        Split::Val => {
            data.test = std::mem::take(&mut data.val);
            "val"
        }
        Split::Test => "test",
    };
    let how = Evaluation { horizon, threads: args.threads as usize };
    let e = evaluate_test(&m.model, &m.params, &data, m.kind(), how)
        .map_err(|e| anyhow::anyhow!("{source}, {name} split: {e}"))?;
    let same_windows = split == Split::Test && horizon == m.header.record.test_horizon && args.dataset.is_none();
    if let Some(out) = &args.out {
        let d = m.state_dim();
        let mut x0 = Vec::with_capacity(data.test.len() * d);
        for t in &data.test {
            let mut x = t.state(0).to_vec();
            if let Some(s) = &data.standardization {
                s.undo(&mut x);
            }
            x0.extend(x);
        }
        let traj = m.forecast(&x0, horizon);
        npy::write(out, &[data.test.len(), horizon + 1, d], &traj, false)?;
        eprintln!("{} forecasts of {horizon} steps written to {}", data.test.len(), out.display());
    }
    let relative = recorded
        .filter(|_| same_windows)
        .map(|r| (e.metrics.state_pred_loss - r).abs() / r.abs().max(f64::MIN_POSITIVE));
    if args.json {
        let doc = json!({
            "split": name,
            "dataset": source,
            "horizon": horizon,
            "windows": e.windows,
            "state_pred_loss": e.metrics.state_pred_loss,
            "mse": e.metrics.mse,
            "per_step": e.metrics.per_step,
            "recorded_state_pred_loss": recorded.filter(|_| same_windows),
            "relative_difference": relative,
        });
        outln!("{}", serde_json::to_string_pretty(&doc)?)?;
    } else {
        outln!(
            "{name} split of {source}: state_pred_loss {:.9} over {} windows of {} states (mse {:.6e})",
            e.metrics.state_pred_loss,
            e.windows,
            horizon + 1,
            e.metrics.mse
        )?;
        if let (Some(r), Some(rel)) = (recorded, relative) {
            outln!("recorded by the job: {r:.9} (relative difference {rel:.2e})")?;
        }
    }
    Ok(())
}
