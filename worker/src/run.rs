//! The worker's life: connect, say hello, lease jobs into free slots, run each on a blocking
//! thread while its metrics stream out and its lease is renewed, spool and deliver its
//! outcome until acknowledged; on shutdown stop leasing, interrupt the running jobs and give
//! them back (`Released`), then close the session.
//!
//! Tasks: the lease loop (this function), one task per job (with a metric forwarder next to
//! its blocking thread), one delivery task per outcome, and the renewal task. They stop on the
//! shutdown signal (a `watch` channel). Beside them a thread lends the threads of idle slots to
//! the machine's running jobs and borrows idle threads for this worker's ([`crate::cores`]).

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use dha_proto::net::NetSettings;
use dha_proto::{
    AttemptRef, BlobKind, BlobRef, Capabilities, DecodeError, Delivery, DeliveryAck, ErrorCode, FailureKind, HelloAck,
    Keys, Lease, LeaseGrant, LeaseRequest, MetricPoint, Outcome, RenewReply, RenewRequest, UploadAck, UploadChunk,
    WorkerHello,
};
use serde::Serialize;
use tokio::sync::{Semaphore, mpsc, watch};
use tokio::task::JoinSet;
use tracing::{Instrument, debug, error, info, info_span, warn};
use zenoh::qos::CongestionControl;

use crate::rpc::{RpcError, request};
use crate::spool::{Spool, SpoolEntry};
use dha_exec::execute::{ExecContext, JobFailure, execute};

/// How a worker runs.
#[derive(Debug, Clone)]
pub struct WorkerConfig {
    pub keys: Keys,
    pub net: NetSettings,
    pub zenoh_config: Option<PathBuf>,
    /// Unique among the workers of a namespace; a key chunk (no `/`, `*`, spaces).
    pub worker_id: String,
    /// Jobs run at once.
    pub slots: usize,
    /// Threads each job may use.
    pub threads_per_job: usize,
    /// Threads a training job may reach with the idle cores of its machine lent to it
    /// ([`crate::cores`]); at most `threads_per_job` turns lending off for this worker's jobs.
    pub max_threads_per_job: usize,
    /// The machine's loan directory, shared by its workers (`None`: this worker neither lends
    /// its idle slots' threads nor borrows any).
    pub cores_dir: Option<PathBuf>,
    /// Datasets (`mini_cheetah/<terrain>/*.npy`).
    pub data_dir: PathBuf,
    /// The spool root; this worker uses `<spool>/<worker_id>`.
    pub spool: PathBuf,
    /// Metric points per published batch at most.
    pub metric_batch: usize,
    /// A partial batch is published after this long.
    pub metric_flush: Duration,
    /// The least time between two checkpoints of a job.
    pub checkpoint_interval: Duration,
    /// How long a shutdown waits for running jobs to checkpoint and deliveries to finish.
    pub grace: Duration,
    /// `--max-memory` (`None`: the machine's or cgroup's, [`dha_exec::machine::default_max_memory`]).
    pub max_memory: Option<u64>,
    /// `--no-bf16`: announce and behave as a CPU without bf16 products.
    pub no_bf16: bool,
}

impl WorkerConfig {
    /// `<host>-<pid>`, made a valid key chunk.
    pub fn default_worker_id() -> String {
        let host = gethostname::gethostname().to_string_lossy().into_owned();
        let host: String = host
            .chars()
            .map(|c| if c.is_ascii_alphanumeric() || c == '-' || c == '_' || c == '.' { c } else { '_' })
            .collect();
        format!("{host}-{}", std::process::id())
    }
}

/// Why a worker stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum WorkerError {
    #[error(transparent)]
    Config(#[from] dha_zenoh::ConfigError),
    #[error("cannot open the Zenoh session: {0}")]
    Zenoh(String),
    #[error("the coordinator refused this worker: {0}")]
    Version(String),
    #[error("the coordinator refused this worker: {0}")]
    Refused(String),
    #[error("spool: {0}")]
    Spool(#[from] std::io::Error),
    #[error("invalid worker id `{0}`: use letters, digits, `-`, `_` and `.`")]
    WorkerId(String),
}

impl WorkerError {
    /// Whether restarting the worker unchanged may help.
    pub fn retryable(&self) -> bool {
        matches!(self, WorkerError::Zenoh(_) | WorkerError::Spool(_))
    }
}

/// Control of one running attempt.
struct Running {
    cancel: Arc<AtomicBool>,
    revoked: AtomicBool,
    /// Set on shutdown when the job checkpoints: it saves one at its next batch boundary and
    /// stops (`None`: it is stopped through `cancel` at once).
    preempt: Option<Arc<AtomicBool>>,
    /// The threads lent to a training job (`None`: an attempt being delivered, a no-op job).
    extra: Option<dha_koopman::par::ExtraThreads>,
}

struct Shared {
    config: WorkerConfig,
    session: zenoh::Session,
    spool: Spool,
    running: Mutex<HashMap<AttemptRef, Arc<Running>>>,
    shutdown: watch::Receiver<bool>,
    /// The coordinator's model limits, from its last hello answer.
    max_model_bytes: AtomicU64,
    chunk_bytes: AtomicU64,
    /// What this worker told the coordinator it can run.
    caps: Capabilities,
    /// Estimated memory of each running attempt.
    memory: Mutex<HashMap<AttemptRef, u64>>,
}

impl Shared {
    fn limits(&self, ack: &HelloAck) {
        self.max_model_bytes.store(ack.max_model_bytes, Ordering::Relaxed);
        self.chunk_bytes.store(ack.chunk_bytes.max(1), Ordering::Relaxed);
    }

    /// Stops renewing an attempt.
    fn forget_memory(&self, key: AttemptRef) {
        if let Ok(mut m) = self.memory.lock() {
            m.remove(&key);
        }
    }

    fn forget(&self, key: AttemptRef) {
        if let Ok(mut running) = self.running.lock() {
            running.remove(&key);
        }
    }

    /// Renews an attempt of this worker until it is forgotten.
    fn hold(&self, key: AttemptRef) {
        if let Ok(mut running) = self.running.lock() {
            running.entry(key).or_insert_with(|| {
                Arc::new(Running {
                    cancel: Arc::new(AtomicBool::new(false)),
                    revoked: AtomicBool::new(false),
                    preempt: None,
                    extra: None,
                })
            });
        }
    }

    fn running_refs(&self) -> Vec<AttemptRef> {
        self.running.lock().map(|m| m.keys().copied().collect()).unwrap_or_default()
    }
}

const RPC_TIMEOUT: Duration = Duration::from_secs(10);

/// Sleeps, returning early (`false`) on shutdown.
async fn sleep_unless_shutdown(shutdown: &mut watch::Receiver<bool>, d: Duration) -> bool {
    if *shutdown.borrow() {
        return false;
    }
    tokio::select! {
        _ = tokio::time::sleep(d) => true,
        _ = shutdown.changed() => false,
    }
}

fn zenoh_error(e: zenoh::Error) -> WorkerError {
    WorkerError::Zenoh(e.to_string())
}

/// Runs a worker until `shutdown` becomes true (or an unrecoverable error).
pub async fn run(config: WorkerConfig, shutdown: watch::Receiver<bool>) -> Result<(), WorkerError> {
    if !dha_proto::keys::is_key_chunk(&config.worker_id) {
        return Err(WorkerError::WorkerId(config.worker_id.clone()));
    }
    let span = info_span!("worker", worker_id = %config.worker_id);
    run_inner(config, shutdown).instrument(span).await
}

async fn run_inner(config: WorkerConfig, mut shutdown: watch::Receiver<bool>) -> Result<(), WorkerError> {
    let spool = Spool::open(&config.spool, &config.worker_id)?;
    spool.adopt_orphans()?;
    let zconfig = dha_zenoh::config(&config.net, &config.keys, config.zenoh_config.as_deref())?;
    info!(connect = ?config.net.connect, "connecting");
    let endpoints = config.net.connect.join(", ");
    // Opening a client session waits (forever, by design) for the router, and zenoh's
    // `open(..).await` does that wait synchronously, blocking the task that awaits it. So it
    // runs on a thread of its own: meanwhile this task can still warn a user whose router is
    // down or whose credentials are wrong, and still stop on SIGTERM (Slurm's scancel). On
    // shutdown the thread is left behind; the process exit ends it.
    let (opened_tx, opened) = tokio::sync::oneshot::channel();
    let span = tracing::Span::current();
    std::thread::Builder::new()
        .name("zenoh-open".into())
        .spawn(move || {
            let _span = span.enter();
            let _ = opened_tx.send(zenoh::Wait::wait(zenoh::open(zconfig)));
        })
        .map_err(|e| WorkerError::Zenoh(format!("cannot start a thread: {e}")))?;
    let session = tokio::select! {
        s = opened => s.map_err(|_| WorkerError::Zenoh("the session opening thread panicked".into()))?.map_err(zenoh_error)?,
        _ = shutdown.changed() => return Ok(()),
        _ = async {
            tokio::time::sleep(Duration::from_secs(5)).await;
            warn!(%endpoints, "not connected yet: is the coordinator running there, and are the credentials right? still trying");
            std::future::pending::<()>().await
        } => unreachable!(),
    };
    let caps = crate::caps::detect(
        &crate::caps::CapsConfig {
            threads_per_job: config.threads_per_job,
            max_memory: config.max_memory,
            no_bf16: config.no_bf16,
        },
        &config.data_dir,
    );
    info!(
        cores = caps.cores,
        f32 = %caps.f32_isa,
        bf16 = caps.bf16.as_deref().unwrap_or("none"),
        max_memory = %dha_proto::memory::bytes(caps.max_memory),
        datasets = caps.datasets.len(),
        "capabilities"
    );
    let Some(ack) = say_hello(&session, &config, &caps, &mut shutdown).await? else {
        let _ = tokio::time::timeout(Duration::from_secs(3), session.close()).await;
        return Ok(());
    };
    let token =
        session.liveliness().declare_token(config.keys.worker_alive(&config.worker_id)).await.map_err(zenoh_error)?;
    let publisher = session
        .declare_publisher(config.keys.metrics(&config.worker_id))
        .congestion_control(CongestionControl::Block)
        .await
        .map_err(zenoh_error)?;
    let publisher = Arc::new(publisher);
    info!(slots = config.slots, lease_ms = ack.lease_ms, spool = %spool.dir().display(), "worker ready");

    let slots = Arc::new(Semaphore::new(config.slots.max(1)));
    let cores = match &config.cores_dir {
        Some(dir) => match crate::cores::Cores::open(dir, &config.worker_id) {
            Ok(c) => Some(c),
            Err(e) => {
                warn!(dir = %dir.display(), error = %e, "cannot use the machine's loan directory: idle cores are not lent");
                None
            }
        },
        None => None,
    };
    let shared = Arc::new(Shared {
        config,
        session,
        spool,
        running: Mutex::new(HashMap::new()),
        shutdown: shutdown.clone(),
        max_model_bytes: AtomicU64::new(ack.max_model_bytes),
        chunk_bytes: AtomicU64::new(ack.chunk_bytes.max(1)),
        caps,
        memory: Mutex::new(HashMap::new()),
    });
    let mut jobs: JoinSet<()> = JoinSet::new();
    let deliveries = Arc::new(Mutex::new(JoinSet::new()));
    for entry in shared.spool.pending()? {
        info!(job_id = entry.delivery.job_id, attempt = entry.delivery.attempt, "delivering a spooled outcome");
        spawn_delivery(&shared, &deliveries, entry, None);
    }
    let renewer = tokio::spawn(renew_loop(shared.clone(), Duration::from_millis(ack.renew_every_ms.max(20))));
    // Slots asking the coordinator for jobs: idle until it answers.
    let asking = Arc::new(AtomicUsize::new(0));
    let lending = cores.map(|cores| Lending::start(cores, shared.clone(), slots.clone(), asking.clone()));

    let mut backoff = Duration::from_millis(100);
    'lease: loop {
        let first = tokio::select! {
            p = slots.clone().acquire_owned() => match p { Ok(p) => p, Err(_) => break },
            _ = shutdown.changed() => break,
        };
        let mut permits = vec![first];
        while let Ok(p) = slots.clone().try_acquire_owned() {
            permits.push(p);
        }
        asking.store(permits.len(), Ordering::Relaxed);
        let req = LeaseRequest { worker_id: shared.config.worker_id.clone(), max_jobs: permits.len() as u32 };
        let lease_key = shared.config.keys.lease();
        let grant: Result<LeaseGrant, RpcError> = tokio::select! {
            r = request(&shared.session, &lease_key, &req, RPC_TIMEOUT) => r,
            _ = shutdown.changed() => break,
        };
        // The permits are held by granted jobs or about to be dropped: counted as they are.
        asking.store(0, Ordering::Relaxed);
        match grant {
            Ok(grant) => {
                backoff = Duration::from_millis(100);
                if grant.leases.is_empty() {
                    drop(permits);
                    let wait = Duration::from_millis(grant.retry_after_ms.clamp(10, 5000));
                    if !sleep_unless_shutdown(&mut shutdown, wait).await {
                        break;
                    }
                    continue;
                }
                for lease in grant.leases {
                    let Some(permit) = permits.pop() else {
                        warn!(job_id = lease.job_id, "granted more jobs than asked; the lease will expire");
                        continue;
                    };
                    let shared = shared.clone();
                    let publisher = publisher.clone();
                    let deliveries = deliveries.clone();
                    let span = info_span!("job", job_id = lease.job_id, attempt = lease.attempt, sweep = %lease.sweep);
                    jobs.spawn(
                        async move {
                            run_job(&shared, &publisher, &deliveries, lease).await;
                            drop(permit);
                        }
                        .instrument(span),
                    );
                }
                while jobs.try_join_next().is_some() {}
            }
            Err(RpcError::Refused(e)) if e.code == ErrorCode::Invalid && e.message.contains("unknown worker") => {
                info!("the coordinator does not know this worker (new database?): saying hello again");
                drop(permits);
                match say_hello(&shared.session, &shared.config, &shared.caps, &mut shutdown).await? {
                    Some(ack) => shared.limits(&ack),
                    None => break 'lease,
                }
            }
            Err(RpcError::Refused(e)) if e.code == ErrorCode::Version => {
                return Err(WorkerError::Version(e.message));
            }
            Err(RpcError::Decode(DecodeError::Version { got, release, .. })) => {
                return Err(WorkerError::Version(dha_proto::version_mismatch(got, release.as_deref())));
            }
            Err(e) => {
                drop(permits);
                debug!(error = %e, "no lease; backing off");
                if !sleep_unless_shutdown(&mut shutdown, backoff).await {
                    break;
                }
                backoff = (backoff * 2).min(Duration::from_secs(2));
            }
        }
    }

    info!("shutting down: running jobs checkpoint (when they can) and are given back");
    if let Ok(running) = shared.running.lock() {
        for r in running.values() {
            match &r.preempt {
                Some(p) => p.store(true, Ordering::Relaxed),
                None => r.cancel.store(true, Ordering::Relaxed),
            }
        }
    }
    let grace = shared.config.grace;
    // A job whose checkpoint takes too long is stopped outright halfway through the grace.
    let force = {
        let shared = shared.clone();
        tokio::spawn(async move {
            tokio::time::sleep(grace / 2).await;
            if let Ok(running) = shared.running.lock() {
                for r in running.values() {
                    r.cancel.store(true, Ordering::Relaxed);
                }
            }
        })
    };
    let drained = tokio::time::timeout(grace, async {
        while jobs.join_next().await.is_some() {}
        loop {
            let next = {
                let Ok(mut set) = deliveries.lock() else {
                    break;
                };
                if set.is_empty() {
                    break;
                }
                // Take the set out to await it without holding the lock.
                std::mem::take(&mut *set)
            };
            let mut next = next;
            while next.join_next().await.is_some() {}
        }
    })
    .await;
    force.abort();
    if drained.is_err() {
        warn!("deliveries still pending at shutdown stay in the spool for the next start");
    }
    renewer.abort();
    let _ = renewer.await;
    if let Some(lending) = lending {
        lending.stop();
    }
    drop(publisher);
    drop(token);
    if tokio::time::timeout(Duration::from_secs(3), shared.session.close()).await.is_err() {
        warn!("closing the Zenoh session timed out");
    }
    if let Ok(shared) = Arc::try_unwrap(shared)
        && let Err(e) = shared.spool.close()
    {
        warn!(error = %e, "cannot remove the spool directory");
    }
    info!("worker stopped");
    Ok(())
}

/// Says hello until the coordinator answers; `None` on shutdown.
async fn say_hello(
    session: &zenoh::Session,
    config: &WorkerConfig,
    caps: &Capabilities,
    shutdown: &mut watch::Receiver<bool>,
) -> Result<Option<HelloAck>, WorkerError> {
    let hello = WorkerHello {
        worker_id: config.worker_id.clone(),
        host: gethostname::gethostname().to_string_lossy().into_owned(),
        pid: std::process::id(),
        slots: config.slots as u32,
        release: env!("CARGO_PKG_VERSION").to_owned(),
        capabilities: caps.clone(),
    };
    let mut backoff = Duration::from_millis(50);
    let mut told = false;
    let hello_key = config.keys.hello();
    loop {
        let result = tokio::select! {
            r = request::<_, HelloAck>(session, &hello_key, &hello, Duration::from_secs(5)) => r,
            _ = shutdown.changed() => return Ok(None),
        };
        match result {
            Ok(ack) => return Ok(Some(ack)),
            Err(RpcError::Refused(e)) if e.code == ErrorCode::Version => {
                return Err(WorkerError::Version(e.message));
            }
            Err(RpcError::Decode(DecodeError::Version { got, release, .. })) => {
                return Err(WorkerError::Version(dha_proto::version_mismatch(got, release.as_deref())));
            }
            Err(RpcError::Refused(e)) if !e.code.retryable() => {
                return Err(WorkerError::Refused(e.to_string()));
            }
            Err(e) => {
                if !told {
                    info!(error = %e, "waiting for the coordinator");
                    told = true;
                }
                if !sleep_unless_shutdown(shutdown, backoff).await {
                    return Ok(None);
                }
                backoff = (backoff * 2).min(Duration::from_secs(2));
            }
        }
    }
}

/// The wire form of a [`dha_proto::MetricBatch`] without copying the points.
#[derive(Serialize)]
struct BatchRef<'a> {
    worker_id: &'a str,
    job_id: i64,
    attempt: u32,
    points: &'a [MetricPoint],
}

async fn publish(publisher: &zenoh::pubsub::Publisher<'static>, batch: &BatchRef<'_>) {
    if let Err(e) = publisher.put(dha_proto::encode(batch)).await {
        debug!(error = %e, points = batch.points.len(), "metric batch not published (the delivery will resend)");
    }
}

/// Publishes the points of one attempt in batches (by count and time); returns them all.
async fn forward_metrics(
    mut rx: mpsc::UnboundedReceiver<MetricPoint>,
    publisher: &zenoh::pubsub::Publisher<'static>,
    config: &WorkerConfig,
    job_id: i64,
    attempt: u32,
) -> Vec<MetricPoint> {
    let mut all: Vec<MetricPoint> = Vec::new();
    let mut sent = 0;
    let mut tick = tokio::time::interval(config.metric_flush);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let batch = config.metric_batch.max(1);
    loop {
        tokio::select! {
            p = rx.recv() => match p {
                Some(p) => {
                    all.push(p);
                    while all.len() - sent < batch {
                        match rx.try_recv() {
                            Ok(p) => all.push(p),
                            Err(_) => break,
                        }
                    }
                    if all.len() - sent >= batch {
                        publish(publisher, &BatchRef { worker_id: &config.worker_id, job_id, attempt, points: &all[sent..] }).await;
                        sent = all.len();
                    }
                }
                None => break,
            },
            _ = tick.tick() => {
                if all.len() > sent {
                    publish(publisher, &BatchRef { worker_id: &config.worker_id, job_id, attempt, points: &all[sent..] }).await;
                    sent = all.len();
                }
            }
        }
    }
    if all.len() > sent {
        publish(publisher, &BatchRef { worker_id: &config.worker_id, job_id, attempt, points: &all[sent..] }).await;
    }
    all
}

async fn run_job(
    shared: &Arc<Shared>,
    publisher: &zenoh::pubsub::Publisher<'static>,
    deliveries: &Arc<Mutex<JoinSet<()>>>,
    lease: Lease,
) {
    let key = AttemptRef { job_id: lease.job_id, attempt: lease.attempt };
    let in_use: u64 = shared.memory.lock().map(|m| m.values().sum()).unwrap_or(0);
    // Reads the dataset's headers: file I/O, off the async threads' budget like the spool's.
    let checked =
        tokio::task::block_in_place(|| crate::caps::check(&lease.spec, &shared.caps, &shared.config.data_dir, in_use));
    let estimate = match checked {
        Ok(bytes) => bytes,
        Err((why, busy)) => {
            // Before anything of the job is allocated: the machine's limit, not the job's fault.
            let outcome = if busy {
                info!(reason = %why, "job given back until the running ones end");
                Outcome::Released
            } else {
                warn!(reason = %why, "job given back: this worker cannot run it");
                Outcome::Failed { kind: FailureKind::Machine, error: why }
            };
            finish(shared, deliveries, key, (outcome, None), Vec::new(), None).await;
            return;
        }
    };
    // What this job holds of the worker's memory: the estimate with its data's real sizes.
    if let Ok(mut m) = shared.memory.lock() {
        m.insert(key, estimate);
    }
    // Training jobs checkpoint unless their spec says 0; no-op jobs when it asks for it.
    // A trial of a pruned search checkpoints at its rung whatever its spec says.
    let checkpoints = match lease.spec.system {
        dha_proto::SystemSpec::Noop { .. } => lease.spec.training.checkpoint_every.is_some_and(|e| e > 0),
        _ => lease.spec.training.checkpoint_every() > 0 || lease.until.is_some(),
    };
    let training = !matches!(lease.spec.system, dha_proto::SystemSpec::Noop { .. });
    let spare = shared.config.max_threads_per_job.saturating_sub(shared.config.threads_per_job.max(1));
    let extra = (training && spare > 0 && shared.config.cores_dir.is_some())
        .then(|| dha_koopman::par::ExtraThreads::new(spare));
    let control = Arc::new(Running {
        cancel: Arc::new(AtomicBool::new(*shared.shutdown.borrow())),
        revoked: AtomicBool::new(false),
        preempt: checkpoints.then(|| Arc::new(AtomicBool::new(false))),
        extra: extra.clone(),
    });
    if let Ok(mut running) = shared.running.lock() {
        running.insert(key, control.clone());
    }
    match &lease.resume {
        Some(r) => info!(
            system = lease.spec.system_kind(),
            seed = lease.spec.seed,
            from_attempt = r.attempt,
            epochs = r.epochs_done,
            "job started, resuming from a checkpoint"
        ),
        None => info!(system = lease.spec.system_kind(), seed = lease.spec.seed, "job started"),
    }
    let (tx, rx) = mpsc::unbounded_channel();
    let mut uploader = None;
    let plan = match (&control.preempt, checkpoints) {
        (Some(preempt), true) => {
            let resume = match &lease.resume {
                Some(r) => fetch_checkpoint(shared, key, r).await,
                None => None,
            };
            let (ctx_tx, ctx_rx) = mpsc::unbounded_channel::<(Vec<u8>, u32, bool)>();
            uploader = Some(tokio::spawn(upload_checkpoints(shared.clone(), key, ctx_rx)));
            let discard_to = (shared.clone(), key, lease.resume.clone(), tokio::runtime::Handle::current());
            Some(dha_exec::execute::CheckpointPlan {
                every: lease.spec.training.checkpoint_every(),
                min_interval: shared.config.checkpoint_interval,
                preempt: preempt.clone(),
                save: Arc::new(move |bytes, epochs, mid| {
                    let _ = ctx_tx.send((bytes, epochs, mid));
                }),
                resume,
                discard: Arc::new(move |reason| {
                    let (shared, key, resume, rt) = &discard_to;
                    if let Some(r) = resume {
                        error!(job_id = key.job_id, attempt = key.attempt, %reason, "the checkpoint cannot be used: starting from epoch 0");
                        let d = dha_proto::CheckpointDiscard {
                            worker_id: shared.config.worker_id.clone(),
                            job_id: key.job_id,
                            attempt: key.attempt,
                            checkpoint: r.checkpoint.clone(),
                            reason: format!(
                                "checkpoint of attempt {} (epoch {}) discarded: {reason}",
                                r.attempt, r.epochs_done
                            ),
                        };
                        let (shared, rt) = (shared.clone(), rt.clone());
                        rt.spawn(async move {
                            let _ =
                                request::<_, ()>(&shared.session, &shared.config.keys.discard(), &d, RPC_TIMEOUT).await;
                        });
                    }
                }),
            })
        }
        _ => None,
    };
    let ctx = ExecContext {
        data_dir: shared.config.data_dir.clone(),
        threads: shared.config.threads_per_job.max(1),
        extra_threads: extra.unwrap_or_default(),
        cancel: control.cancel.clone(),
        checkpoints: plan,
        dataset: None,
        observer: None,
        poll: None,
        until: lease.until,
    };
    let spec = lease.spec.clone();
    let blocking = tokio::task::spawn_blocking(move || {
        execute(&spec, &ctx, &mut |p| {
            let _ = tx.send(p);
        })
    });
    let points = forward_metrics(rx, publisher, &shared.config, key.job_id, key.attempt).await;
    let result = blocking.await;
    // The checkpoints still on their way matter only to a job that stops unfinished.
    if let Some(uploader) = uploader {
        // A pause's checkpoint is where the trial continues from: wait for it as for a
        // preemption's (without it, the trial would train from an earlier one again).
        if matches!(&result, Ok(Err(f)) if f.interrupted) && !control.revoked.load(Ordering::Relaxed) {
            if tokio::time::timeout(shared.config.grace, uploader).await.is_err() {
                warn!("the last checkpoint did not reach the coordinator in time");
            }
        } else {
            uploader.abort();
        }
    }
    // The attempt stays in the renewal set until its outcome is acknowledged: a slow delivery
    // (coordinator restarting, metrics resent) must not let the lease expire.
    let mut model = None;
    let outcome = match result {
        Ok(Ok(done)) => match done.model {
            Some(bytes) if bytes.len() as u64 > shared.max_model_bytes.load(Ordering::Relaxed) => {
                let error = format!(
                    "the trained model is {} bytes, above the coordinator's limit of {} bytes: start the coordinator with a larger --max-model-mb and retry the job",
                    bytes.len(),
                    shared.max_model_bytes.load(Ordering::Relaxed)
                );
                error!(%error, "model not sent");
                Outcome::Failed { kind: FailureKind::TooLarge, error }
            }
            Some(bytes) => {
                let reference = BlobRef { sha256: dha_koopman::artifact::sha256_hex(&bytes), size: bytes.len() as u64 };
                model = Some(bytes);
                Outcome::Done { result: done.result, model: Some(reference) }
            }
            None => Outcome::Done { result: done.result, model: None },
        },
        Ok(Err(JobFailure { paused: Some(rung), .. })) if !control.revoked.load(Ordering::Relaxed) => {
            info!(checks = rung.checks, epoch = rung.epoch, "trial paused at its rung");
            Outcome::Paused { rung }
        }
        Ok(Err(f)) if f.interrupted => {
            shared.forget(key);
            shared.forget_memory(key);
            if control.revoked.load(Ordering::Relaxed) {
                info!("job stopped: its lease was revoked");
                return;
            }
            Outcome::Released
        }
        Ok(Err(f)) => {
            warn!(kind = f.kind.as_str(), error = %f.message, "job failed");
            Outcome::Failed { kind: f.kind, error: f.message }
        }
        Err(e) => Outcome::Failed { kind: dha_proto::FailureKind::Internal, error: format!("the job panicked: {e}") },
    };
    shared.forget_memory(key);
    finish(shared, deliveries, key, (outcome, Some(crate::caps::provenance(&lease.spec, &shared.caps))), points, model)
        .await;
}

/// Hands an attempt's outcome to the coordinator: a release at once (best effort), anything
/// else through the spool until acknowledged.
async fn finish(
    shared: &Arc<Shared>,
    deliveries: &Arc<Mutex<JoinSet<()>>>,
    key: AttemptRef,
    (outcome, provenance): (Outcome, Option<dha_proto::Provenance>),
    points: Vec<MetricPoint>,
    model: Option<Vec<u8>>,
) {
    let released = matches!(outcome, Outcome::Released);
    let entry = SpoolEntry {
        delivery: Delivery {
            worker_id: shared.config.worker_id.clone(),
            job_id: key.job_id,
            attempt: key.attempt,
            outcome,
            metric_count: points.len() as u64,
            metrics: None,
            provenance,
        },
        metrics: points,
    };
    if released {
        // Best effort: if it does not arrive, the lease expires and the job is re-queued.
        let _ = request::<_, DeliveryAck>(
            &shared.session,
            &shared.config.keys.deliver(),
            &entry.delivery,
            Duration::from_secs(2),
        )
        .await;
        info!("job released");
        return;
    }
    let spool = &shared.spool;
    let written = tokio::task::block_in_place(|| spool.write(&entry, model.as_deref()));
    if let Err(e) = written {
        error!(error = %e, "cannot spool the outcome; delivering from memory only");
    }
    spawn_delivery(shared, deliveries, entry, model);
}

/// Delivers an outcome in a task of its own; `model`: its model's bytes when at hand (else read
/// from the spool).
fn spawn_delivery(
    shared: &Arc<Shared>,
    deliveries: &Arc<Mutex<JoinSet<()>>>,
    entry: SpoolEntry,
    model: Option<Vec<u8>>,
) {
    let shared = shared.clone();
    let span = info_span!("deliver", job_id = entry.delivery.job_id, attempt = entry.delivery.attempt);
    if let Ok(mut set) = deliveries.lock() {
        while set.try_join_next().is_some() {}
        set.spawn(async move { deliver(&shared, entry, model).await }.instrument(span));
    }
}

/// Delivers until acknowledged (or the coordinator refuses for good); then forgets the entry.
async fn deliver(shared: &Shared, mut entry: SpoolEntry, mut model: Option<Vec<u8>>) {
    let key = AttemptRef { job_id: entry.delivery.job_id, attempt: entry.delivery.attempt };
    // Outcomes adopted from another worker's spool are not ours to renew.
    if entry.delivery.worker_id == shared.config.worker_id {
        shared.hold(key);
    }
    if let Outcome::Done { model: Some(reference), .. } = &entry.delivery.outcome
        && model.is_none()
    {
        let spool = &shared.spool;
        match tokio::task::block_in_place(|| spool.model(key.job_id, key.attempt)) {
            Ok(Some(bytes)) if dha_koopman::artifact::sha256_hex(&bytes) == reference.sha256 => model = Some(bytes),
            found => {
                let why = match found {
                    Ok(Some(_)) => "damaged".to_owned(),
                    Ok(None) => "missing".to_owned(),
                    Err(e) => format!("unreadable ({e})"),
                };
                error!(why, "the spooled model of this result is lost: delivering the job as failed (retry it)");
                entry.delivery.outcome = Outcome::Failed {
                    kind: FailureKind::Internal,
                    error: format!("the trained model was {why} in the worker's spool before it was delivered"),
                };
            }
        }
    }
    deliver_until_acked(shared, entry, model.as_deref()).await;
    shared.forget(key);
}

/// Uploads `bytes` (the file `reference` of `kind`) of attempt `(worker, job, attempt)` from
/// `from` on, resuming where the coordinator says it is, until it holds all of it.
async fn upload(
    shared: &Shared,
    ids: (&str, i64, u32),
    (kind, reference, bytes): (BlobKind, &BlobRef, &[u8]),
    mut from: u64,
) -> Result<(), RpcError> {
    let chunk = shared.chunk_bytes.load(Ordering::Relaxed);
    let key = shared.config.keys.upload();
    if kind == BlobKind::Model {
        info!(bytes = reference.size, from, "uploading the model");
    }
    loop {
        let piece = UploadChunk::of(ids, (kind, reference), bytes, from, chunk);
        let ack: UploadAck = request(&shared.session, &key, &piece, RPC_TIMEOUT).await?;
        if ack.complete {
            return Ok(());
        }
        from = ack.received;
    }
}

/// Fetches the checkpoint a lease resumes from; `None` (reported to the coordinator) when it
/// cannot be had whole.
async fn fetch_checkpoint(shared: &Shared, key: AttemptRef, from: &dha_proto::ResumeFrom) -> Option<Vec<u8>> {
    let chunk = shared.chunk_bytes.load(Ordering::Relaxed);
    let mut reference = from.checkpoint.clone();
    let mut bytes: Vec<u8> = Vec::new();
    let mut failures = 0;
    let why = loop {
        if bytes.len() as u64 == reference.size {
            if dha_koopman::artifact::sha256_hex(&bytes) == reference.sha256 {
                info!(bytes = bytes.len(), epochs = from.epochs_done, "checkpoint fetched");
                return Some(bytes);
            }
            break "its bytes do not match its SHA-256".to_owned();
        }
        let req = dha_proto::CheckpointFetch {
            worker_id: shared.config.worker_id.clone(),
            job_id: key.job_id,
            attempt: key.attempt,
            offset: bytes.len() as u64,
            len: chunk,
        };
        match request::<_, dha_proto::CheckpointPiece>(&shared.session, &shared.config.keys.fetch(), &req, RPC_TIMEOUT)
            .await
        {
            Ok(piece) => {
                if piece.checkpoint != reference {
                    // A newer one replaced it meanwhile: start over with that.
                    reference = piece.checkpoint.clone();
                    bytes.clear();
                    continue;
                }
                match piece.bytes() {
                    Ok(data) if !data.is_empty() && piece.offset == bytes.len() as u64 => {
                        bytes.extend_from_slice(&data)
                    }
                    Ok(_) => break "the coordinator sent a piece that does not continue it".to_owned(),
                    Err(e) => break e.to_string(),
                }
            }
            Err(e @ RpcError::Refused(_)) if !e.retryable() => break e.to_string(),
            Err(e) => {
                failures += 1;
                if failures > 5 {
                    break format!("fetching it failed: {e}");
                }
                tokio::time::sleep(Duration::from_millis(200 * failures)).await;
            }
        }
    };
    error!(job_id = key.job_id, attempt = key.attempt, why, "the checkpoint cannot be fetched: starting from epoch 0");
    let d = dha_proto::CheckpointDiscard {
        worker_id: shared.config.worker_id.clone(),
        job_id: key.job_id,
        attempt: key.attempt,
        checkpoint: from.checkpoint.clone(),
        reason: format!("checkpoint of attempt {} (epoch {}) discarded: {why}", from.attempt, from.epochs_done),
    };
    let _ = request::<_, ()>(&shared.session, &shared.config.keys.discard(), &d, RPC_TIMEOUT).await;
    None
}

/// Sends a job's checkpoints to the coordinator as they come, newest first: one still waiting
/// when a newer one arrives is skipped. Ends when the job drops its sender (its last
/// checkpoint committed) or the attempt is not current any more.
async fn upload_checkpoints(
    shared: Arc<Shared>,
    key: AttemptRef,
    mut rx: mpsc::UnboundedReceiver<(Vec<u8>, u32, bool)>,
) {
    let worker_id = shared.config.worker_id.clone();
    while let Some(mut next) = rx.recv().await {
        while let Ok(newer) = rx.try_recv() {
            next = newer;
        }
        let (bytes, epochs_done, mid_epoch) = next;
        let reference = BlobRef { sha256: dha_koopman::artifact::sha256_hex(&bytes), size: bytes.len() as u64 };
        let save = dha_proto::CheckpointSave {
            worker_id: worker_id.clone(),
            job_id: key.job_id,
            attempt: key.attempt,
            epochs_done,
            mid_epoch,
            checkpoint: reference.clone(),
        };
        let mut from = 0;
        for tries in 1..=5u32 {
            let sent = match upload(
                &shared,
                (&worker_id, key.job_id, key.attempt),
                (BlobKind::Checkpoint, &reference, &bytes),
                from,
            )
            .await
            {
                Ok(()) => {
                    request::<_, dha_proto::CheckpointAck>(
                        &shared.session,
                        &shared.config.keys.checkpoint(),
                        &save,
                        RPC_TIMEOUT,
                    )
                    .await
                }
                Err(e) => Err(e),
            };
            match sent {
                Ok(dha_proto::CheckpointAck::Stored) => {
                    debug!(epochs_done, mid_epoch, bytes = bytes.len(), "checkpoint stored");
                    break;
                }
                Ok(dha_proto::CheckpointAck::NotCurrent) => return,
                Ok(dha_proto::CheckpointAck::NeedBytes { received }) => from = received,
                Err(e) if !e.retryable() => {
                    warn!(error = %e, "a checkpoint was refused");
                    break;
                }
                Err(e) => {
                    debug!(error = %e, tries, "checkpoint not stored yet; retrying");
                    tokio::time::sleep(Duration::from_millis(100 * u64::from(tries))).await;
                }
            }
        }
    }
}

/// The longest pause between two deliveries that resend every metric point.
const MAX_RESEND_BACKOFF: Duration = Duration::from_secs(10);

async fn deliver_until_acked(shared: &Shared, mut entry: SpoolEntry, model: Option<&[u8]>) {
    let (job_id, attempt) = (entry.delivery.job_id, entry.delivery.attempt);
    let mut shutdown = shared.shutdown.clone();
    let mut backoff = Duration::from_millis(100);
    let mut tries = 0u32;
    let reference = match &entry.delivery.outcome {
        Outcome::Done { model: Some(r), .. } => Some(r.clone()),
        _ => None,
    };
    // Upload the model from here before the next delivery.
    let mut upload_from = reference.as_ref().map(|_| 0);
    loop {
        tries += 1;
        let uploaded = match (upload_from, &reference, model) {
            (Some(from), Some(r), Some(bytes)) => {
                let d = &entry.delivery;
                upload(shared, (&d.worker_id, d.job_id, d.attempt), (BlobKind::Model, r, bytes), from)
                    .await
                    .map(|()| upload_from = None)
            }
            _ => Ok(()),
        };
        let sent = match uploaded {
            Ok(()) => {
                request::<_, DeliveryAck>(&shared.session, &shared.config.keys.deliver(), &entry.delivery, RPC_TIMEOUT)
                    .await
            }
            Err(e) => Err(e),
        };
        match sent {
            Ok(DeliveryAck::NeedModel { received }) => {
                info!(received, "the coordinator lacks this outcome's model (restarted?): uploading it again");
                upload_from = Some(received);
                continue;
            }
            Ok(DeliveryAck::NeedMetrics { stored }) => {
                if entry.delivery.metrics.is_some() {
                    // They were sent with the last delivery and still did not all arrive (a
                    // busy coordinator drops what its queue cannot hold): wait before the next,
                    // larger than usual, request.
                    warn!(
                        stored,
                        expected = entry.metrics.len(),
                        tries,
                        "metric points still missing; resending after a pause"
                    );
                    if !sleep_unless_shutdown(&mut shutdown, backoff).await {
                        return;
                    }
                    backoff = (backoff * 2).min(MAX_RESEND_BACKOFF);
                } else {
                    info!(
                        stored,
                        expected = entry.metrics.len(),
                        "coordinator lacks metric points: resending them all"
                    );
                    entry.delivery.metrics = Some(entry.metrics.clone());
                }
                continue;
            }
            Ok(ack) => {
                match ack {
                    DeliveryAck::Committed => info!(tries, "delivered"),
                    other => info!(?other, "delivery not needed any more"),
                }
                let spool = &shared.spool;
                if let Err(e) = tokio::task::block_in_place(|| spool.remove(job_id, attempt)) {
                    warn!(error = %e, "cannot remove a delivered spool entry");
                }
                return;
            }
            Err(e @ RpcError::Refused(_)) if !e.retryable() => {
                error!(error = %e, "the coordinator refused this outcome; kept as .rejected in the spool");
                let spool = &shared.spool;
                let _ = tokio::task::block_in_place(|| spool.reject(job_id, attempt));
                return;
            }
            Err(e) => {
                if tries == 1 || tries.is_multiple_of(10) {
                    warn!(error = %e, tries, "delivery not acknowledged; retrying");
                }
                let until_shutdown = if *shutdown.borrow() {
                    // Shutting down: keep trying a little, the spool keeps the rest.
                    tokio::time::sleep(backoff).await;
                    tries < 5
                } else {
                    let _ = sleep_unless_shutdown(&mut shutdown, backoff).await;
                    true
                };
                if !until_shutdown {
                    return;
                }
                backoff = (backoff * 2).min(Duration::from_secs(2));
            }
        }
    }
}

async fn renew_loop(shared: Arc<Shared>, every: Duration) {
    let mut tick = tokio::time::interval(every);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        tick.tick().await;
        let attempts = shared.running_refs();
        if attempts.is_empty() {
            continue;
        }
        let req = RenewRequest { worker_id: shared.config.worker_id.clone(), attempts };
        match request::<_, RenewReply>(
            &shared.session,
            &shared.config.keys.renew(),
            &req,
            every.max(Duration::from_secs(1)),
        )
        .await
        {
            Ok(reply) => {
                if let Ok(running) = shared.running.lock() {
                    for a in reply.revoked {
                        if let Some(r) = running.get(&a) {
                            warn!(job_id = a.job_id, attempt = a.attempt, "lease revoked: stopping the job");
                            r.revoked.store(true, Ordering::Relaxed);
                            r.cancel.store(true, Ordering::Relaxed);
                        }
                    }
                }
            }
            Err(e) => debug!(error = %e, "renewal not answered; the jobs go on"),
        }
    }
}

/// The thread that lends this worker's idle slots' threads to the machine's running jobs and
/// borrows idle threads for its own ([`crate::cores`]), every [`Lending::EVERY`].
struct Lending {
    stop: Arc<AtomicBool>,
    thread: std::thread::JoinHandle<()>,
}

impl Lending {
    const EVERY: Duration = Duration::from_millis(50);

    fn start(
        mut cores: crate::cores::Cores,
        shared: Arc<Shared>,
        slots: Arc<Semaphore>,
        asking: Arc<AtomicUsize>,
    ) -> Lending {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let span = tracing::Span::current();
        let thread = std::thread::Builder::new()
            .name("lending".into())
            .spawn(move || {
                let _span = span.enter();
                let per_slot = shared.config.threads_per_job.max(1);
                let mut loans: HashMap<AttemptRef, Vec<crate::cores::Loan>> = HashMap::new();
                let mut taken = std::collections::HashSet::new();
                let mut warned = false;
                while !flag.load(Ordering::Relaxed) {
                    let idle = slots.available_permits() + asking.load(Ordering::Relaxed);
                    let jobs: Vec<(AttemptRef, dha_koopman::par::ExtraThreads)> = shared
                        .running
                        .lock()
                        .map(|m| m.iter().filter_map(|(k, r)| Some((*k, r.extra.clone()?))).collect())
                        .unwrap_or_default();
                    let mut result = cores.lend(idle * per_slot);
                    loans.retain(|key, held| {
                        let running = jobs.iter().any(|(k, _)| k == key);
                        if !running {
                            let _ = cores.borrow(held, 0, &mut taken);
                        }
                        running
                    });
                    for (key, extra) in &jobs {
                        let held = loans.entry(*key).or_default();
                        result = result.and(cores.borrow(held, extra.max(), &mut taken));
                        if held.len() != extra.granted() {
                            debug!(
                                job_id = key.job_id,
                                attempt = key.attempt,
                                threads = per_slot + held.len(),
                                "threads lent to the job"
                            );
                            extra.grant(held.len());
                        }
                    }
                    match result {
                        Err(e) if !warned => {
                            warn!(error = %e, "lending idle cores failed; trying on");
                            warned = true;
                        }
                        _ => {}
                    }
                    std::thread::sleep(Self::EVERY);
                }
                for (_, mut held) in loans {
                    let _ = cores.borrow(&mut held, 0, &mut taken);
                }
            })
            .expect("a thread for lending idle cores");
        Lending { stop, thread }
    }

    /// Stops lending and borrowing: this worker's loans are recalled.
    fn stop(self) {
        self.stop.store(true, Ordering::Relaxed);
        let _ = self.thread.join();
    }
}
