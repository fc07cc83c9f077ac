//! Running one job: the bridge from a [`JobSpec`] to the numerics and back to a
//! [`JobResult`]. Synchronous and blocking; the worker calls it on a blocking thread, and
//! `dha train` calls it directly.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use dha_proto::{FailureKind, JobResult, JobSpec, MetricPoint, NoopFailure, SystemSpec};

/// Where and how a job runs.
#[derive(Debug, Clone)]
pub struct ExecContext {
    /// Directory holding the recorded datasets (`mini_cheetah/<terrain>/*.npy`).
    pub data_dir: PathBuf,
    /// Threads the job may use for its matrix products.
    pub threads: usize,
    /// Set to stop the job early (lease revoked, shutdown); the job then fails with
    /// [`JobFailure::interrupted`].
    pub cancel: Arc<AtomicBool>,
}

impl ExecContext {
    pub fn new(data_dir: PathBuf, threads: usize) -> ExecContext {
        ExecContext { data_dir, threads: threads.max(1), cancel: Arc::new(AtomicBool::new(false)) }
    }

    fn cancelled(&self) -> bool {
        self.cancel.load(Ordering::Relaxed)
    }
}

/// Why a job did not produce a result.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{message}")]
pub struct JobFailure {
    pub kind: FailureKind,
    pub message: String,
    /// The job was stopped through [`ExecContext::cancel`], not failed by itself.
    pub interrupted: bool,
}

impl JobFailure {
    pub fn new(kind: FailureKind, message: impl Into<String>) -> JobFailure {
        JobFailure { kind, message: message.into(), interrupted: false }
    }

    pub fn interrupted() -> JobFailure {
        JobFailure {
            kind: FailureKind::Internal,
            message: "interrupted".to_owned(),
            interrupted: true,
        }
    }
}

/// Runs a job to completion. `metric` receives every metric point as it is produced, in order.
pub fn execute(
    spec: &JobSpec,
    ctx: &ExecContext,
    metric: &mut dyn FnMut(MetricPoint),
) -> Result<JobResult, JobFailure> {
    match &spec.system {
        SystemSpec::Noop { sleep_ms, metric_points, fail } => {
            run_noop(spec.seed, *sleep_ms, *metric_points, *fail, ctx, metric)
        }
        SystemSpec::Linear { .. } | SystemSpec::MiniCheetah { .. } => Err(JobFailure::new(
            FailureKind::Internal,
            format!("training {} systems is not available in this build", spec.system_kind()),
        )),
    }
}

/// Sleeps `sleep_ms` in all, emitting `points` metric points evenly (`noop_value` with
/// step = index, value = index), then returns a result whose numbers are a function of the
/// seed, so tests can tell which job a stored result came from.
fn run_noop(
    seed: u64,
    sleep_ms: u64,
    points: u64,
    fail: Option<NoopFailure>,
    ctx: &ExecContext,
    metric: &mut dyn FnMut(MetricPoint),
) -> Result<JobResult, JobFailure> {
    let start = Instant::now();
    let total = Duration::from_millis(sleep_ms);
    let slices = points.max(1);
    for i in 0..points.max(1) {
        if ctx.cancelled() {
            return Err(JobFailure::interrupted());
        }
        let due = total.mul_f64((i + 1) as f64 / slices as f64);
        if let Some(wait) = due.checked_sub(start.elapsed()) {
            std::thread::sleep(wait);
        }
        if i < points {
            metric(MetricPoint { step: i, name: "noop_value".to_owned(), value: i as f64 });
        }
    }
    match fail {
        Some(NoopFailure::Nan) => {
            return Err(JobFailure::new(FailureKind::Diverged, "training loss is NaN at epoch 1"));
        }
        Some(NoopFailure::BadData) => {
            return Err(JobFailure::new(FailureKind::BadInput, "no-op job asked to fail on bad data"));
        }
        None => {}
    }
    Ok(JobResult {
        state_pred_loss: seed as f64,
        mse: (seed as f64) * (seed as f64),
        pred_loss_per_step: vec![seed as f64; 3],
        dt: 1.0,
        epochs: 0,
        best_epoch: 0,
        best_val_loss: seed as f64,
        train_seconds: start.elapsed().as_secs_f64(),
        params: 0,
        state_dim: 0,
        latent_dim: 0,
        hidden: 0,
        eigenvalues: Vec::new(),
        observables: Vec::new(),
        energy: None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noop_emits_its_points_and_fails_on_request() {
        let spec = JobSpec::from_json(
            r#"{"system": {"kind": "noop", "sleep_ms": 20, "metric_points": 5}, "seed": 7}"#,
        )
        .unwrap();
        let ctx = ExecContext::new(PathBuf::from("/nonexistent"), 1);
        let mut points = Vec::new();
        let result = execute(&spec, &ctx, &mut |p| points.push(p)).unwrap();
        assert_eq!(points.len(), 5);
        assert_eq!(points[4].step, 4);
        assert_eq!(result.state_pred_loss, 7.0);

        let failing = JobSpec::from_json(
            r#"{"system": {"kind": "noop", "metric_points": 2, "fail": "nan"}}"#,
        )
        .unwrap();
        let err = execute(&failing, &ctx, &mut |_| {}).unwrap_err();
        assert_eq!(err.kind, FailureKind::Diverged);

        ctx.cancel.store(true, Ordering::Relaxed);
        let err = execute(&spec, &ctx, &mut |_| {}).unwrap_err();
        assert!(err.interrupted);
    }
}
