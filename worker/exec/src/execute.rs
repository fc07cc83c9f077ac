//! Running one job: the bridge from a [`JobSpec`] to the numerics and back to a
//! [`JobResult`]. Synchronous and blocking; the worker calls it on a blocking thread, and
//! `dha train` calls it directly.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use dha_koopman::data::linear::LinearConfig;
use dha_koopman::data::mini_cheetah::MiniCheetahConfig;
use dha_koopman::data::trajectories::{self, OrbitLayout, Recorded, Summary, TrainSelection, TrajectoriesConfig};
use dha_koopman::error::Retry;
use dha_koopman::{
    Flow, Hooks, KoopmanError, ModelConfig, RecordedConfig, RunConfig, RunReport, SystemConfig, TrainConfig,
};
use dha_proto::job::cyclic_order;
use dha_proto::memory::{DataShape, MemoryEstimate};
use dha_proto::{
    Eigenvalue, EnergyDecomposition, EnergyShare, FailureKind, JobResult, JobSpec, MetricPoint, NoopFailure,
    ObservableError, SystemSpec,
};

/// Where and how a job runs.
#[derive(Debug, Clone)]
pub struct ExecContext {
    /// Directory holding the recorded datasets (`mini_cheetah/<terrain>/*.npy`).
    pub data_dir: PathBuf,
    /// Threads the job may use for its matrix products.
    pub threads: usize,
    /// Threads lent to the job while it trains, beyond `threads` (a worker lends it its
    /// machine's idle cores: [`dha_koopman::par::ExtraThreads`]). None by default.
    pub extra_threads: dha_koopman::par::ExtraThreads,
    /// Set to stop the job early (lease revoked, shutdown); the job then fails with
    /// [`JobFailure::interrupted`].
    pub cancel: Arc<AtomicBool>,
    /// Checkpoints of a training job: where they go, the one to resume from (none: no
    /// checkpoints, as `dha train`).
    pub checkpoints: Option<CheckpointPlan>,
    /// A recorded dataset in memory that a `trajectories` job trains on instead of reading its
    /// `path` (a dataset handed over as arrays; the Python package's `train(job, dataset)`).
    pub dataset: Option<Arc<Recorded>>,
    /// Told of every epoch after its metric points; [`Flow::Stop`] ends training as early
    /// stopping does (the best validation check so far is tested and kept).
    pub observer: Option<EpochObserver>,
    /// Polled between batches, on the thread that called [`execute`]; `true` stops the job as
    /// [`ExecContext::cancel`] does (an interpreter's Ctrl-C).
    pub poll: Option<Poll>,
    /// Where a trial of a pruned search stops (its lease's [`dha_proto::Until`]): a pause ends
    /// the job with [`JobFailure::paused`] set, after its checkpoint there; none: to the end.
    pub until: Option<dha_proto::Until>,
}

/// A caller's own cancellation check (see [`ExecContext::poll`]).
#[derive(Clone)]
pub struct Poll(pub Arc<dyn Fn() -> bool + Send + Sync>);

impl std::fmt::Debug for Poll {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Poll")
    }
}

/// Told of every epoch of a training job (on the training thread).
#[derive(Clone)]
pub struct EpochObserver(pub Arc<dyn Fn(&dha_koopman::EpochReport) -> Flow + Send + Sync>);

impl std::fmt::Debug for EpochObserver {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("EpochObserver")
    }
}

/// How a training job checkpoints, for the worker that runs it.
#[derive(Clone)]
pub struct CheckpointPlan {
    /// A checkpoint after every this many epochs (0: only on preemption)...
    pub every: u32,
    /// ...but not sooner than this after the last one.
    pub min_interval: Duration,
    /// Set to take a checkpoint at the next batch boundary and then stop (preemption).
    pub preempt: Arc<AtomicBool>,
    /// Receives each checkpoint file, with the epochs it holds and whether it was taken inside
    /// an epoch. Called on the training thread: it must not block for long.
    pub save: Arc<dyn Fn(Vec<u8>, u32, bool) + Send + Sync>,
    /// The checkpoint file to continue from.
    pub resume: Option<Vec<u8>>,
    /// Told why `resume` could not be used (the job then starts from epoch 0).
    pub discard: Arc<dyn Fn(String) + Send + Sync>,
}

impl std::fmt::Debug for CheckpointPlan {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CheckpointPlan")
            .field("every", &self.every)
            .field("min_interval", &self.min_interval)
            .field("resume", &self.resume.as_ref().map(Vec::len))
            .finish_non_exhaustive()
    }
}

/// The [`dha_koopman::CheckpointSink`] of a [`CheckpointPlan`].
struct PlanSink<'a> {
    plan: &'a CheckpointPlan,
    job: serde_json::Value,
    last: std::sync::Mutex<Instant>,
    cancel: &'a AtomicBool,
    /// The preemption's checkpoint is taken (then the job stops).
    preempted: AtomicBool,
}

impl dha_koopman::CheckpointSink for PlanSink<'_> {
    fn due(&self, at: dha_koopman::Boundary) -> bool {
        if self.plan.preempt.load(Ordering::Relaxed) {
            return !self.preempted.load(Ordering::Relaxed);
        }
        let every = self.plan.every;
        every > 0
            && at.end_of_epoch
            && at.epochs_done.is_multiple_of(every)
            && self.last.lock().is_ok_and(|t| t.elapsed() >= self.plan.min_interval)
    }

    fn save(&self, state: &dha_koopman::TrainState<f32>) {
        match dha_koopman::artifact::save_checkpoint(state, self.job.clone(), env!("CARGO_PKG_VERSION")) {
            Ok(bytes) => (self.plan.save)(bytes, state.epochs_done, state.in_epoch.is_some()),
            Err(e) => tracing::warn!(error = %e, "cannot write a checkpoint; training goes on"),
        }
        if let Ok(mut t) = self.last.lock() {
            *t = Instant::now();
        }
        if self.plan.preempt.load(Ordering::Relaxed) {
            self.preempted.store(true, Ordering::Relaxed);
            self.cancel.store(true, Ordering::Relaxed);
        }
    }
}

impl ExecContext {
    pub fn new(data_dir: PathBuf, threads: usize) -> ExecContext {
        ExecContext {
            data_dir,
            threads: threads.max(1),
            extra_threads: Default::default(),
            cancel: Arc::new(AtomicBool::new(false)),
            checkpoints: None,
            dataset: None,
            observer: None,
            poll: None,
            until: None,
        }
    }

    fn cancelled(&self) -> bool {
        if self.cancel.load(Ordering::Relaxed) {
            return true;
        }
        let stop = self.poll.as_ref().is_some_and(|p| (p.0)());
        if stop {
            self.cancel.store(true, Ordering::Relaxed);
        }
        stop
    }

    /// The directory of a `trajectories` dataset: `path` itself when absolute, else under the
    /// data directory.
    pub fn dataset_dir(&self, path: &str) -> PathBuf {
        let p = std::path::Path::new(path);
        if p.is_absolute() { p.to_owned() } else { self.data_dir.join(p) }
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
    /// The job paused where [`ExecContext::until`] asked ([`dha_proto::Until::Pause`]), after
    /// saving its checkpoint there: its validation metrics at the rung.
    pub paused: Option<dha_proto::RungReport>,
}

impl JobFailure {
    pub fn new(kind: FailureKind, message: impl Into<String>) -> JobFailure {
        JobFailure { kind, message: message.into(), interrupted: false, paused: None }
    }

    pub fn interrupted() -> JobFailure {
        JobFailure { kind: FailureKind::Internal, message: "interrupted".to_owned(), interrupted: true, paused: None }
    }

    /// A pause at a rung, with the validation report there.
    pub fn paused(rung: dha_proto::RungReport) -> JobFailure {
        JobFailure {
            kind: FailureKind::Internal,
            message: format!("paused at validation check {} (epoch {})", rung.checks, rung.epoch),
            interrupted: true,
            paused: Some(rung),
        }
    }
}

/// A finished job: its result and the model file it was computed with (see
/// `dha_koopman::artifact`; a no-op job has one only when its spec asks for `model_bytes`).
#[derive(Debug, Clone, PartialEq)]
pub struct Completed {
    pub result: JobResult,
    pub model: Option<Vec<u8>>,
    /// Where a training job's time went (none for a no-op job).
    pub timing: Option<dha_koopman::Timing>,
}

/// What a model file records of the job it came from: the spec (with its seed) and its config
/// hash, the job's identity in every results database.
pub fn provenance(spec: &JobSpec) -> serde_json::Value {
    serde_json::json!({ "spec": spec, "config_hash": spec.config_hash() })
}

/// Runs a job to completion. `metric` receives every metric point as it is produced, in order.
pub fn execute(
    spec: &JobSpec,
    ctx: &ExecContext,
    metric: &mut dyn FnMut(MetricPoint),
) -> Result<Completed, JobFailure> {
    match &spec.system {
        SystemSpec::Noop { sleep_ms, metric_points, fail, model_bytes } => {
            let noop = Noop { seed: spec.seed, sleep_ms: *sleep_ms, points: *metric_points, fail: *fail };
            let result = run_noop(&noop, provenance(spec), ctx, metric)?;
            let model = match model_bytes {
                Some(n) => Some(
                    dha_koopman::artifact::save_noop(
                        provenance(spec),
                        env!("CARGO_PKG_VERSION"),
                        *n as usize,
                        spec.seed,
                    )
                    .map_err(|e| JobFailure::new(FailureKind::Internal, format!("the stand-in model: {e}")))?,
                ),
                None => None,
            };
            Ok(Completed { result, model, timing: None })
        }
        SystemSpec::Linear { .. } | SystemSpec::MiniCheetah { .. } | SystemSpec::Trajectories { .. } => {
            run_training(spec, ctx, metric)
        }
    }
}

/// The koopman configuration of a training job: its system's dataset, and its `model` and
/// `training` sections as they are (the trainer speaks the job's vocabulary,
/// `dha_koopman::config`), with the sizes of SPEC 7 resolved for the state's dimension.
pub fn run_config(spec: &JobSpec, ctx: &ExecContext) -> Result<RunConfig, JobFailure> {
    let bad = |m: String| JobFailure::new(FailureKind::BadInput, m);
    let (system, state_dim) = match &spec.system {
        SystemSpec::Linear { group, state_dim, noise_level, n_constraints, train_ratio, data_seed } => {
            let order = cyclic_order(group)
                .ok_or_else(|| bad(format!("system.group: `{group}` is not a cyclic group C<n>")))?;
            let system = SystemConfig::Linear(LinearConfig {
                order,
                state_dim: *state_dim,
                noise_level: *noise_level,
                n_constraints: *n_constraints,
                train_ratio: *train_ratio,
                data_seed: *data_seed,
            });
            (system, *state_dim)
        }
        SystemSpec::MiniCheetah { terrain, group, train_ratio } => (
            SystemConfig::MiniCheetah(MiniCheetahConfig {
                data_dir: ctx.data_dir.clone(),
                terrain: terrain.clone(),
                group: group.clone(),
                train_ratio: *train_ratio,
            }),
            dha_proto::job::MINI_CHEETAH_STATE_DIM,
        ),
        SystemSpec::Trajectories { path, group, train_ratio, train_trajectories } => {
            let train = match train_trajectories {
                Some(idx) => TrainSelection::Indices(idx.iter().map(|&i| i as usize).collect()),
                None => TrainSelection::Ratio { ratio: *train_ratio, seed: spec.seed },
            };
            match &ctx.dataset {
                Some(data) => {
                    let config = RecordedConfig { data: data.clone(), group: group.clone(), train };
                    (SystemConfig::Recorded(config), data.state_dim())
                }
                None => {
                    let dir = ctx.dataset_dir(path);
                    let summary = trajectories::summary(&dir).map_err(failure)?;
                    (
                        SystemConfig::Trajectories(TrajectoriesConfig { dir, group: group.clone(), train }),
                        summary.state_dim,
                    )
                }
            }
        }
        SystemSpec::Noop { .. } => return Err(bad("a no-op job has no training configuration".to_owned())),
    };
    Ok(RunConfig {
        system,
        model: ModelConfig::of(&spec.model, state_dim),
        train: TrainConfig {
            extra_threads: ctx.extra_threads.clone(),
            stop: ctx.until.map(|u| match u {
                dha_proto::Until::Pause { checks } => dha_koopman::StopAt { checks, pause: true },
                dha_proto::Until::Stop { checks } => dha_koopman::StopAt { checks, pause: false },
            }),
            ..TrainConfig::of(&spec.model, &spec.training, spec.seed, ctx.threads)
        },
    })
}

/// The sizes of a recorded dataset for the memory estimate (`dha_proto::memory`), from its
/// summary: the model's `group` (none: the dataset's), `train_ratio` of its training states.
pub fn recorded_shape(summary: &Summary, group: Option<&str>, train_ratio: f64) -> DataShape {
    let name = group.or(summary.group.as_deref());
    let order = name.and_then(dha_koopman::data::trajectories::group_order).unwrap_or(1);
    // Orbit copies are made on loading unless the files hold them.
    let copies = if summary.orbit == OrbitLayout::Absent { order as u64 } else { 1 };
    let states = |(n, t): (usize, usize)| (n * t) as u64;
    DataShape {
        state_dim: summary.state_dim,
        group_order: order,
        orbit: copies,
        train_states: (states(summary.train) as f64 * train_ratio).ceil() as u64,
        val_states: states(summary.val),
        test_states: states(summary.test),
    }
}

/// The peak memory of `spec` run in `ctx`: with the sizes of the dataset in memory when the
/// context holds one, else as its spec tells them.
pub fn memory_estimate(spec: &JobSpec, ctx: &ExecContext) -> MemoryEstimate {
    match (&spec.system, &ctx.dataset) {
        (SystemSpec::Trajectories { group, train_ratio, .. }, Some(data)) => {
            dha_proto::memory::estimate(spec, Some(&recorded_shape(&data.summary(), group.as_deref(), *train_ratio)))
        }
        _ => dha_proto::memory::estimate(spec, None),
    }
}

/// Trains and evaluates a linear or mini-cheetah job, streaming `train_loss`,
/// `train_reconstruction`, `train_prediction`, `train_latent` every epoch and `val_loss`,
/// `val_reconstruction`, `val_prediction`, `val_latent` at every validation check (step =
/// epoch). The terms are those of the loss before weighting (SPEC 2): `prediction` is the
/// paper's `state_pred_loss`, `latent` its `obs_pred_loss`.
fn run_training(
    spec: &JobSpec,
    ctx: &ExecContext,
    metric: &mut dyn FnMut(MetricPoint),
) -> Result<Completed, JobFailure> {
    let config = run_config(spec, ctx)?;
    // The last validation check's report: what a pause at a rung reports.
    let mut last_check: Option<dha_koopman::EpochReport> = None;
    let mut on_epoch = |r: &dha_koopman::EpochReport| {
        if r.val_loss.is_some() {
            last_check = Some(r.clone());
        }
        let step = u64::from(r.epoch);
        let mut emit = |name: &str, value: f64| metric(MetricPoint { step, name: name.to_owned(), value });
        emit("train_loss", r.train_loss);
        emit("train_reconstruction", r.parts.reconstruction);
        emit("train_prediction", r.parts.prediction);
        emit("train_latent", r.parts.latent);
        if let Some(v) = r.val_loss {
            emit("val_loss", v.total);
            emit("val_reconstruction", v.reconstruction);
            emit("val_prediction", v.prediction);
            emit("val_latent", v.latent);
        }
        ctx.observer.as_ref().map_or(Flow::Continue, |o| (o.0)(r))
    };
    let cancelled = || ctx.cancelled();
    let report = match &ctx.checkpoints {
        None => {
            dha_koopman::run(&config, &mut Hooks { on_epoch: &mut on_epoch, cancelled: &cancelled }, Default::default())
        }
        Some(plan) => {
            let job = provenance(spec);
            let sink = PlanSink {
                plan,
                job: job.clone(),
                last: std::sync::Mutex::new(Instant::now()),
                cancel: &ctx.cancel,
                preempted: AtomicBool::new(false),
            };
            let resume =
                plan.resume.as_ref().and_then(|bytes| match dha_koopman::artifact::load_checkpoint(bytes, &job) {
                    Ok(state) => Some(state),
                    Err(e) => {
                        (plan.discard)(e.to_string());
                        None
                    }
                });
            let data =
                dha_koopman::experiment::load_dataset(&config.system, config.train.hyper.horizon).map_err(failure)?;
            let checkpoints = dha_koopman::Checkpointing { sink: Some(&sink), resume: resume.as_ref() };
            let mut hooks = Hooks { on_epoch: &mut on_epoch, cancelled: &cancelled };
            match dha_koopman::run_on(&data, &config, &mut hooks, checkpoints) {
                // A checkpoint that reads well but does not fit this run (another release's
                // window order, say): loudly start over.
                Err(KoopmanError::Checkpoint(message)) if resume.is_some() => {
                    (plan.discard)(format!("it does not fit this run: {message}"));
                    let checkpoints = dha_koopman::Checkpointing { sink: Some(&sink), resume: None };
                    dha_koopman::run_on(&data, &config, &mut hooks, checkpoints)
                }
                other => other,
            }
        }
    };
    let report = match report {
        Err(KoopmanError::Paused { checks, epoch }) => {
            let mut metrics = std::collections::BTreeMap::new();
            if let Some(v) = last_check.as_ref().and_then(|r| r.val_loss) {
                let finite = |x: f64| x.is_finite().then_some(x);
                metrics.insert("val_loss".to_owned(), finite(v.total));
                metrics.insert("val_reconstruction".to_owned(), finite(v.reconstruction));
                metrics.insert("val_prediction".to_owned(), finite(v.prediction));
                metrics.insert("val_latent".to_owned(), finite(v.latent));
            }
            return Err(JobFailure::paused(dha_proto::RungReport { checks, epoch, metrics }));
        }
        other => other.map_err(failure)?,
    };
    let model = save_model(spec, &config, &report)?;
    let timing = Some(report.timing);
    Ok(Completed { result: job_result(report), model: Some(model), timing })
}

/// The model file of a finished training job.
pub fn save_model(spec: &JobSpec, config: &RunConfig, report: &RunReport) -> Result<Vec<u8>, JobFailure> {
    use dha_koopman::artifact::{Record, SaveInput, finite, save};
    let record = Record {
        epochs: report.epochs,
        best_epoch: report.best_epoch,
        best_val_loss: finite(report.best_val_loss),
        test_horizon: config.train.hyper.test_horizon,
        test_windows: report.test_windows,
        state_pred_loss: finite(report.state_pred_loss),
        mse: finite(report.mse),
        spectral_radius: finite(report.spectral_radius),
    };
    let input =
        SaveInput { model: &report.model, record, job: provenance(spec), dha_version: env!("CARGO_PKG_VERSION") };
    save(&input).map_err(|e| JobFailure::new(FailureKind::Internal, format!("saving the trained model: {e}")))
}

/// How a koopman error is reported: by what a retry could do ([`KoopmanError::retry`]), then by
/// kind.
pub fn failure(e: KoopmanError) -> JobFailure {
    let kind = match (e.retry(), &e) {
        (Retry::Stopped, _) => return JobFailure::interrupted(),
        // bf16 products this CPU lacks: the machine's limit, another worker may run the job.
        (Retry::Elsewhere, _) => FailureKind::Machine,
        (_, KoopmanError::Diverged { .. }) => FailureKind::Diverged,
        (_, KoopmanError::Data { .. } | KoopmanError::Config { .. } | KoopmanError::Checkpoint(_)) => {
            FailureKind::BadInput
        }
        (_, _) => FailureKind::Internal,
    };
    JobFailure::new(kind, e.to_string())
}

/// The wire result of a run.
pub fn job_result(r: RunReport) -> JobResult {
    JobResult {
        spectral_radius: dha_koopman::artifact::finite(r.spectral_radius),
        resumed_epochs: r.resumed_epochs,
        state_pred_loss: r.state_pred_loss,
        mse: r.mse,
        pred_loss_per_step: r.pred_loss_per_step,
        dt: r.dt,
        epochs: r.epochs,
        best_epoch: r.best_epoch,
        best_val_loss: r.best_val_loss,
        train_seconds: r.train_seconds,
        params: r.params as u64,
        state_dim: r.state_dim as u32,
        latent_dim: r.latent_dim as u32,
        hidden: r.hidden as u32,
        eigenvalues: r.eigenvalues.into_iter().map(|(re, im, isotypic)| Eigenvalue { re, im, isotypic }).collect(),
        observables: r
            .observables
            .into_iter()
            .map(|(name, mse, mean_error)| ObservableError { name, mse, mean_error })
            .collect(),
        energy: r.energy.map(|e| EnergyDecomposition {
            energy: e.energy,
            dt: e.dt,
            subspaces: e.subspaces.into_iter().map(|(isotypic, share)| EnergyShare { isotypic, share }).collect(),
        }),
    }
}

/// Sleeps `sleep_ms` in all, emitting `points` metric points evenly (`noop_value` with
/// step = index, value = index), then returns a result whose numbers are a function of the
/// seed, so tests can tell which job a stored result came from.
///
/// With checkpoints (its spec's `training.checkpoint_every`), it saves its progress (the points
/// emitted) every that many points, and on preemption; resumed, it emits the points it had again
/// at once and sleeps only the rest.
fn run_noop(
    &Noop { seed, sleep_ms, points, fail }: &Noop,
    job: serde_json::Value,
    ctx: &ExecContext,
    metric: &mut dyn FnMut(MetricPoint),
) -> Result<JobResult, JobFailure> {
    let total = Duration::from_millis(sleep_ms);
    let slices = points.max(1);
    let due = |i: u64| total.mul_f64(i as f64 / slices as f64);
    let plan = ctx.checkpoints.as_ref();
    let mut done = 0;
    if let Some((plan, bytes)) = plan.and_then(|p| Some((p, p.resume.as_ref()?))) {
        match dha_koopman::artifact::load_progress(bytes, &job) {
            Ok(next) if next <= points => done = next,
            Ok(next) => (plan.discard)(format!("it says {next} points of {points} are done")),
            Err(e) => (plan.discard)(e.to_string()),
        }
    }
    let resumed = (done > 0).then_some(done as u32);
    for i in 0..done {
        metric(MetricPoint { step: i, name: "noop_value".to_owned(), value: i as f64 });
    }
    // The time of the points done is not slept again.
    let start = Instant::now().checked_sub(due(done)).unwrap_or_else(Instant::now);
    let mut last_saved = Instant::now();
    for i in done..points.max(1) {
        if let Some(plan) = plan
            && plan.preempt.load(Ordering::Relaxed)
        {
            if let Ok(bytes) = dha_koopman::artifact::save_progress(i, job.clone(), env!("CARGO_PKG_VERSION")) {
                (plan.save)(bytes, i as u32, false);
            }
            return Err(JobFailure::interrupted());
        }
        if ctx.cancelled() {
            return Err(JobFailure::interrupted());
        }
        if let Some(wait) = due(i + 1).checked_sub(start.elapsed()) {
            std::thread::sleep(wait);
        }
        if i < points {
            metric(MetricPoint { step: i, name: "noop_value".to_owned(), value: i as f64 });
            if let Some(plan) = plan
                && plan.every > 0
                && (i + 1).is_multiple_of(u64::from(plan.every))
                && i + 1 < points
                && last_saved.elapsed() >= plan.min_interval
                && let Ok(bytes) = dha_koopman::artifact::save_progress(i + 1, job.clone(), env!("CARGO_PKG_VERSION"))
            {
                (plan.save)(bytes, (i + 1) as u32, false);
                last_saved = Instant::now();
            }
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
        train_seconds: start.elapsed().saturating_sub(due(done)).as_secs_f64(),
        params: 0,
        state_dim: 0,
        latent_dim: 0,
        hidden: 0,
        eigenvalues: Vec::new(),
        observables: Vec::new(),
        energy: None,
        spectral_radius: None,
        resumed_epochs: resumed,
    })
}

/// What a no-op job does.
struct Noop {
    seed: u64,
    sleep_ms: u64,
    points: u64,
    fail: Option<NoopFailure>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noop_emits_its_points_and_fails_on_request() {
        let spec = JobSpec::from_json(r#"{"system": {"kind": "noop", "sleep_ms": 20, "metric_points": 5}, "seed": 7}"#)
            .unwrap();
        let ctx = ExecContext::new(PathBuf::from("/nonexistent"), 1);
        let mut points = Vec::new();
        let result = execute(&spec, &ctx, &mut |p| points.push(p)).unwrap().result;
        assert_eq!(points.len(), 5);
        assert_eq!(points[4].step, 4);
        assert_eq!(result.state_pred_loss, 7.0);

        let failing = JobSpec::from_json(r#"{"system": {"kind": "noop", "metric_points": 2, "fail": "nan"}}"#).unwrap();
        let err = execute(&failing, &ctx, &mut |_| {}).unwrap_err();
        assert_eq!(err.kind, FailureKind::Diverged);

        ctx.cancel.store(true, Ordering::Relaxed);
        let err = execute(&spec, &ctx, &mut |_| {}).unwrap_err();
        assert!(err.interrupted);
    }

    fn data_dir() -> PathBuf {
        PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../data"))
    }

    #[test]
    fn a_small_linear_job_trains_and_streams_its_losses() {
        let spec = JobSpec::from_json(
            r#"{"system": {"kind": "linear", "group": "C5", "state_dim": 10, "train_ratio": 0.1},
                "model": {"kind": "edae", "hidden": 20, "layers": 3},
                "training": {"epochs": 4, "batch_size": 256, "eval_horizon": 5, "test_horizon": 10}}"#,
        )
        .unwrap();
        let ctx = ExecContext::new(data_dir(), 1);
        let mut points = Vec::new();
        let done = execute(&spec, &ctx, &mut |p| points.push(p)).unwrap();
        let result = done.result;
        assert_eq!(result.epochs, 4);
        assert_eq!(result.state_dim, 10);
        assert_eq!(result.latent_dim, 30);
        // |Z| = 30 > 20 raises the width to 32; the eDAE fits 6 copies of C5's regular
        // representation in it.
        assert_eq!(result.hidden, 30);
        assert_eq!(result.pred_loss_per_step.len(), 11);
        assert!(result.state_pred_loss.is_finite() && result.state_pred_loss > 0.0);
        assert_eq!(result.eigenvalues.len(), 30);
        assert!(result.eigenvalues.iter().all(|e| e.isotypic.starts_with("C5:")));
        let energy = result.energy.as_ref().unwrap();
        assert_eq!(energy.subspaces.len(), 3);
        let train: Vec<_> = points.iter().filter(|p| p.name == "train_loss").collect();
        assert_eq!(train.iter().map(|p| p.step).collect::<Vec<_>>(), vec![1, 2, 3, 4]);
        let val: Vec<_> = points.iter().filter(|p| p.name == "val_loss").map(|p| p.step).collect();
        assert_eq!(val, vec![2, 4]);
        // The same job repeats exactly, its model file too.
        let again = execute(&spec, &ctx, &mut |_| {}).unwrap();
        assert_eq!(again.result.state_pred_loss.to_bits(), result.state_pred_loss.to_bits());
        assert_eq!(again.model, done.model);
        let Ok(dha_koopman::artifact::ModelFile::Koopman(m)) =
            dha_koopman::artifact::load(done.model.as_ref().unwrap(), u64::MAX)
        else {
            panic!("a Koopman model file");
        };
        assert_eq!(m.header.job["config_hash"], spec.config_hash());
        assert_eq!(m.header.record.state_pred_loss, Some(result.state_pred_loss));
        assert_eq!(result.spectral_radius, m.header.record.spectral_radius);
    }

    #[test]
    fn training_failures_are_classified() {
        let cheetah = JobSpec::from_json(r#"{"system": {"kind": "mini_cheetah"}, "training": {"epochs": 1}}"#).unwrap();
        let err = execute(&cheetah, &ExecContext::new(PathBuf::from("/no/such/dir"), 1), &mut |_| {}).unwrap_err();
        assert_eq!(err.kind, FailureKind::BadInput);
        assert!(err.message.contains("/no/such/dir/mini_cheetah/flat"), "{}", err.message);
        // A learning rate that blows up the loss.
        let wild = JobSpec::from_json(
            r#"{"system": {"kind": "linear", "group": "C5", "state_dim": 10, "train_ratio": 0.05},
                "model": {"hidden": 16, "layers": 3},
                "training": {"epochs": 30, "lr": 1e30, "eval_horizon": 5, "test_horizon": 5}}"#,
        )
        .unwrap();
        let err = execute(&wild, &ExecContext::new(data_dir(), 1), &mut |_| {}).unwrap_err();
        assert_eq!(err.kind, FailureKind::Diverged, "{}", err.message);
        let ctx = ExecContext::new(data_dir(), 1);
        ctx.cancel.store(true, Ordering::Relaxed);
        let err = execute(&wild, &ctx, &mut |_| {}).unwrap_err();
        assert!(err.interrupted);
    }
}
