//! `dha bench checkpoint`: what checkpoints cost a training job. Each job (the first seed of
//! each configuration of a sweep) is trained the way a worker trains it, alternately without
//! checkpoints and with one every `--every` epochs (the checkpoint files are made exactly as a
//! worker makes them, then dropped: the upload runs on the worker's network tasks, off the
//! training thread). Reported per job: parameters, checkpoint size, the time to write and to
//! read one, epoch time, and the cost at the default interval, from the write time and from the
//! difference of the two runs' times.

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use clap::Args;
use dha_exec::execute::{CheckpointPlan, ExecContext, execute, provenance};
use dha_proto::{JobSpec, Sweep};
use serde::Serialize;

use super::median;
use crate::cli::out::outln;

/// The paper's synthetic sizes (C10, state 50, latent ratio 3, hidden 256, 5 layers), DAE and
/// eDAE, and the mini-cheetah's (K4xC2, state 46, latent ratio 5).
const DEFAULT_SWEEPS: [&str; 2] = [
    r#"
name = "bench-checkpoint-synthetic"
seeds = [0]
[base]
system = { kind = "linear", group = "C10", state_dim = 50, noise_level = 1 }
model = { latent_ratio = 3 }
training = { epochs = 4 }
[axes]
model = ["dae", "edae"]
"#,
    r#"
name = "bench-checkpoint-mini-cheetah"
seeds = [0]
[base]
system = { kind = "mini_cheetah", terrain = "flat" }
model = { latent_ratio = 5 }
training = { epochs = 2, horizon = 30, batch_size = 512 }
[axes]
model = ["dae", "edae"]
"#,
];

/// Time what checkpoints cost a training job: their size, the time to write and read one, and
/// the cost at an interval of `--every` epochs
#[derive(Debug, Args)]
pub struct CheckpointBenchArgs {
    /// A sweep file; its jobs' first seeds are timed at their own settings. Default: the
    /// paper's synthetic sizes (C10, state 50) and the mini-cheetah's, DAE and eDAE, a few
    /// epochs each
    #[arg(value_name = "SWEEP")]
    pub sweep: Option<PathBuf>,
    /// A checkpoint every this many epochs in the timed runs (the default of
    /// `training.checkpoint_every`)
    #[arg(long, value_name = "N", default_value_t = 1)]
    pub every: u32,
    /// The interval the cost is reported at, in epochs
    #[arg(long, value_name = "N", default_value_t = 10)]
    pub at: u32,
    /// Runs of each job with and without checkpoints (alternated)
    #[arg(long, value_name = "N", default_value_t = 2)]
    pub repeats: usize,
    #[arg(long, value_name = "DIR", env = "DHA_DATA_DIR", help = crate::cli::data_dir::HELP)]
    pub data_dir: Option<PathBuf>,
    /// One JSON object per line
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Serialize)]
struct Row {
    job: String,
    params: u64,
    epochs: u32,
    checkpoints: usize,
    checkpoint_bytes: u64,
    /// Median time to make one checkpoint file (state to bytes, checksums), in milliseconds.
    write_ms: f64,
    /// Median time to read and check one, in milliseconds.
    read_ms: f64,
    /// Median epoch time without checkpoints.
    epoch_ms: f64,
    /// The write time over `at` epochs.
    cost_at_interval: f64,
    /// (with - without) / without, over the whole timed runs (noise included).
    measured_cost_per_checkpoint_ms: f64,
    at: u32,
}

fn describe(spec: &JobSpec) -> String {
    let system = serde_json::to_value(&spec.system).ok();
    let kind = system.as_ref().and_then(|s| s.get("kind")).and_then(|k| k.as_str()).unwrap_or("?").to_owned();
    let group = system.as_ref().and_then(|s| s.get("group")).and_then(|k| k.as_str()).map(|g| format!(" {g}"));
    format!("{kind}{} {:?}", group.unwrap_or_default(), spec.model.kind).to_lowercase()
}

pub fn checkpoint(a: &CheckpointBenchArgs) -> anyhow::Result<()> {
    if a.every == 0 || a.at == 0 || a.repeats == 0 {
        bail!("--every, --at and --repeats must be at least 1");
    }
    let sources: Vec<(String, String)> = match &a.sweep {
        Some(p) => vec![(
            p.display().to_string(),
            std::fs::read_to_string(p).with_context(|| format!("cannot read {}", p.display()))?,
        )],
        None => DEFAULT_SWEEPS.iter().map(|s| ("(built-in)".to_owned(), (*s).to_owned())).collect(),
    };
    let mut jobs = Vec::new();
    for (file, source) in &sources {
        let sweep = Sweep::parse(file, source)?;
        let first_seed = sweep.seeds.first().copied();
        jobs.extend(sweep.jobs.into_iter().filter(|j| Some(j.seed) == first_seed));
    }
    let data_dir = crate::cli::data_dir::resolve(a.data_dir.as_deref());
    let mut rows = Vec::new();
    for spec in &jobs {
        let row = time_job(spec, a, &data_dir)?;
        if a.json {
            outln!("{}", serde_json::to_string(&row)?)?;
        } else {
            outln!(
                "{}: {} parameters, checkpoint {:.2} MiB, write {:.2} ms, read {:.2} ms, epoch {:.1} ms: {:.3}% of the job every {} epochs (measured over the runs: {:+.2} ms per checkpoint)",
                row.job,
                row.params,
                row.checkpoint_bytes as f64 / f64::from(1 << 20),
                row.write_ms,
                row.read_ms,
                row.epoch_ms,
                100.0 * row.cost_at_interval,
                row.at,
                row.measured_cost_per_checkpoint_ms
            )?;
        }
        rows.push(row);
    }
    if rows.is_empty() {
        bail!("the sweep has no jobs");
    }
    Ok(())
}

fn time_job(spec: &JobSpec, a: &CheckpointBenchArgs, data_dir: &std::path::Path) -> anyhow::Result<Row> {
    let spec = spec.modified(|s| s.training.checkpoint_every = Some(a.every))?;
    let saved: Arc<Mutex<Vec<Vec<u8>>>> = Arc::new(Mutex::new(Vec::new()));
    let plan = {
        let saved = saved.clone();
        CheckpointPlan {
            every: a.every,
            min_interval: Duration::ZERO,
            preempt: Arc::new(AtomicBool::new(false)),
            save: Arc::new(move |bytes, _, _| saved.lock().expect("the checkpoint list").push(bytes)),
            resume: None,
            discard: Arc::new(|why| tracing::warn!(why, "checkpoint discarded")),
        }
    };
    let run = |with: bool| -> anyhow::Result<(f64, u32, u64)> {
        let mut ctx = ExecContext::new(data_dir.to_owned(), 1);
        if with {
            ctx.checkpoints = Some(plan.clone());
        }
        let done =
            execute(&spec, &ctx, &mut |_| {}).map_err(|f| anyhow::anyhow!("{}: {}", describe(&spec), f.message))?;
        // The training's own time: data loading and the test evaluation are not checkpointed.
        Ok((done.result.train_seconds, done.result.epochs, done.result.params))
    };
    let (mut without, mut with) = (Vec::new(), Vec::new());
    let (mut epochs, mut params) = (0, 0);
    let mut per_run = 0;
    for _ in 0..a.repeats {
        let (t, e, p) = run(false)?;
        without.push(t);
        (epochs, params) = (e, p);
        saved.lock().expect("the checkpoint list").clear();
        let (t, _, _) = run(true)?;
        with.push(t);
        per_run = saved.lock().expect("the checkpoint list").len();
    }
    let files = saved.lock().expect("the checkpoint list").clone();
    let last = files.last().context("the timed run made no checkpoint: raise the epochs or lower --every")?;
    let job = provenance(&spec);
    // Write and read the last checkpoint again, as the training thread and a resuming worker do.
    let state = dha_koopman::artifact::load_checkpoint(last, &job)?;
    let (mut write, mut read) = (Vec::new(), Vec::new());
    for _ in 0..9 {
        let t = Instant::now();
        let bytes = dha_koopman::artifact::save_checkpoint(&state, job.clone(), env!("CARGO_PKG_VERSION"))?;
        write.push(t.elapsed().as_secs_f64() * 1000.0);
        let t = Instant::now();
        std::hint::black_box(dha_koopman::artifact::load_checkpoint(&bytes, &job)?);
        read.push(t.elapsed().as_secs_f64() * 1000.0);
    }
    let (without, with) = (median(without), median(with));
    let epoch_ms = without * 1000.0 / f64::from(epochs.max(1));
    let write_ms = median(write);
    Ok(Row {
        job: describe(&spec),
        params,
        epochs,
        checkpoints: per_run,
        checkpoint_bytes: last.len() as u64,
        write_ms,
        read_ms: median(read),
        epoch_ms,
        cost_at_interval: write_ms / (epoch_ms * f64::from(a.at)),
        measured_cost_per_checkpoint_ms: (with - without) * 1000.0 / per_run.max(1) as f64,
        at: a.at,
    })
}
