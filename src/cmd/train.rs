//! `dha train JOB.json`: one job on this machine, no network. The job file is the same
//! `JobSpec` the orchestrator sends (partial specs get the paper's defaults); the result is the
//! same `JobResult` a worker delivers.

use std::io::Write;
use std::path::PathBuf;

use anyhow::{Context, bail};
use clap::Args;
use dha_exec::execute::{ExecContext, execute};
use dha_proto::JobSpec;

/// Train and evaluate one job locally and print its result as JSON
#[derive(Debug, Args)]
pub struct TrainArgs {
    /// The job: {"system": {...}, "model": {...}, "training": {...}, "seed": n}
    #[arg(value_name = "JOB.json")]
    pub job: PathBuf,
    /// Write the result JSON here instead of stdout
    #[arg(long, value_name = "RESULT.json")]
    pub out: Option<PathBuf>,
    /// Also write every metric point (train_loss, val_loss and their terms per epoch) here, one
    /// JSON object per line: {"step": epoch, "name": ..., "value": ...}
    #[arg(long, value_name = "METRICS.jsonl")]
    pub metrics: Option<PathBuf>,
    /// Also write the trained model (the parameters of the best validation check, tested) to
    /// this safetensors file: `dha model info`, `dha predict`, docs/model-format.md
    #[arg(long, value_name = "MODEL.safetensors")]
    pub save_model: Option<PathBuf>,
    /// Threads for the matrix products
    #[arg(long, value_name = "N", default_value_t = 1, value_parser = crate::cli::num::positive)]
    pub threads: usize,
    #[arg(long, value_name = "DIR", env = "DHA_DATA_DIR", help = crate::cli::data_dir::HELP)]
    pub data_dir: Option<PathBuf>,
}

pub fn train(args: &TrainArgs) -> anyhow::Result<()> {
    let text = std::fs::read_to_string(&args.job).with_context(|| format!("cannot read {}", args.job.display()))?;
    let spec = JobSpec::from_json(&text).map_err(|e| anyhow::anyhow!("{}: {e}", args.job.display()))?;
    // Refused before anything is allocated: a job larger than this machine would end the
    // process when an allocation fails.
    let estimate = dha_proto::memory::estimate(&spec, None);
    if let Some(why) = dha_exec::machine::too_large_here(&spec, &estimate) {
        bail!("{}: {why}", args.job.display());
    }
    let ctx = ExecContext::new(crate::cli::data_dir::resolve(args.data_dir.as_deref()), args.threads);
    let mut metrics = match &args.metrics {
        Some(path) => Some(std::io::BufWriter::new(
            std::fs::File::create(path).with_context(|| format!("cannot create {}", path.display()))?,
        )),
        None => None,
    };
    let mut write_error = None;
    let mut last_train = f64::NAN;
    let mut best = f64::INFINITY;
    let epochs = spec.training.epochs;
    let mut progress = |p: dha_proto::MetricPoint| {
        if let Some(w) = metrics.as_mut()
            && write_error.is_none()
            && let Err(e) =
                serde_json::to_writer(&mut *w, &p).map_err(std::io::Error::from).and_then(|()| w.write_all(b"\n"))
        {
            write_error = Some(e);
        }
        match p.name.as_str() {
            "train_loss" => last_train = p.value,
            "val_loss" => {
                best = best.min(p.value);
                eprintln!(
                    "epoch {:>4}/{epochs}  train_loss {:.6}  val_loss {:.6}  best {:.6}",
                    p.step, last_train, p.value, best
                );
            }
            _ => {}
        }
    };
    let result = execute(&spec, &ctx, &mut progress)
        .map_err(|f| anyhow::anyhow!("{}: training failed ({}): {}", args.job.display(), f.kind.as_str(), f.message));
    if let (Some(path), Some(e)) = (&args.metrics, write_error) {
        bail!("cannot write {}: {e}", path.display());
    }
    if let (Some(path), Some(mut w)) = (&args.metrics, metrics) {
        w.flush().with_context(|| format!("cannot write {}", path.display()))?;
    }
    let done = result?;
    if let Some(path) = &args.save_model {
        match &done.model {
            Some(bytes) => {
                dha_exec::model_file::write_atomically(path, bytes)?;
                eprintln!("model written to {} ({} bytes)", path.display(), bytes.len());
            }
            None => eprintln!("this job has no model to save (a no-op job without system.model_bytes)"),
        }
    }
    let timing = done.timing;
    let result = done.result;
    let json = serde_json::to_string_pretty(&result)?;
    match &args.out {
        Some(path) => std::fs::write(path, json + "\n").with_context(|| format!("cannot write {}", path.display()))?,
        None => writeln!(std::io::stdout().lock(), "{json}")?,
    }
    eprintln!(
        "state_pred_loss {:.6}  mse {:.6}  epochs {} (best {})  {:.1}s",
        result.state_pred_loss, result.mse, result.epochs, result.best_epoch, result.train_seconds
    );
    if let Some(t) = timing {
        eprintln!("time: {}", t.describe());
    }
    if let Some(peak) = peak_rss() {
        eprintln!("memory: peak {} resident, estimated {}", dha_proto::memory::bytes(peak), estimate.describe());
    }
    Ok(())
}

/// This process's peak resident memory (`VmHWM` of `/proc/self/status`), in bytes.
fn peak_rss() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    Some(line.split_whitespace().nth(1)?.parse::<u64>().ok()? * 1024)
}
