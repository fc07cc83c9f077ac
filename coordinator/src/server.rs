//! The running coordinator.
//!
//! Tasks and channels (everything ends on the shutdown signal, a `watch` channel):
//! - the **writer** ([`crate::store`]) owns every database write;
//! - the **queryable callbacks** (hello, lease, renew, upload, deliver, submit, status, cancel,
//!   retry) only `try_send` the query into the request channel; the **dispatcher** spawns one
//!   handler task per request (at most [`MAX_IN_FLIGHT`] at once), which decodes it, calls the
//!   store or the reader, and replies after the commit. A request that finds the channel full
//!   is dropped unanswered: its sender sees no reply and retries;
//! - the **metric subscriber** callback decodes each batch and `try_send`s it into the
//!   writer's queue (a full queue drops the batch; the delivery's metric count reveals the gap
//!   and the worker resends);
//! - the **liveliness** callback forwards worker token puts and deletes to the liveliness
//!   task, which marks a deleted worker suspect and, after the grace period, ends its running
//!   attempts as lost (re-queued);
//! - the **deadline scan** ends attempts whose lease passed (a hung worker keeps its token
//!   until the link lease, but stops renewing), and drops model uploads left idle.
//!
//! Model uploads are staged in memory ([`crate::uploads`]) until the delivery that names the
//! model hands their bytes to the writer, which commits result and model in one transaction.

use std::collections::HashMap;
use std::future::Future;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

use dha_proto::net::NetSettings;
use dha_proto::{
    CancelRequest, ChangedReply, DecodeError, Delivery, ErrorCode, ErrorReply, HelloAck, Keys, LeaseGrant,
    BlobKind, CheckpointAck, CheckpointDiscard, CheckpointFetch, CheckpointPiece, CheckpointSave, LeaseRequest,
    MetricBatch, UploadChunk, Outcome, RenewReply, RenewRequest, Reply, RetryRequest, StatusRequest,
    SubmitReply, SubmitSweep, Sweep, UploadAck, WorkerHello, decode, encode,
};
use serde::Serialize;
use serde::de::DeserializeOwned;
use tokio::sync::{Semaphore, mpsc, watch};
use tokio::task::JoinHandle;
use tracing::{Instrument, debug, info, info_span, warn};
use zenoh::query::Query;
use zenoh::sample::{Sample, SampleKind};

use dha_db::{Db, DbError};

use crate::store::{self, OpenError, Store, StoreConfig, StoreError, now_ms};
use crate::uploads::{UploadError, UploadLimits, Uploads};
use dha_zenoh::ConfigError;

/// Requests handled concurrently at most.
pub const MAX_IN_FLIGHT: usize = 512;

/// How a coordinator runs.
#[derive(Debug, Clone)]
pub struct CoordinatorConfig {
    pub db: PathBuf,
    pub keys: Keys,
    /// Mode, endpoints, credentials, TLS and access control of the session.
    pub net: NetSettings,
    /// A Zenoh config file applied before `net`.
    pub zenoh_config: Option<PathBuf>,
    /// How long a lease lasts without renewal.
    pub lease: Duration,
    /// How long a worker whose liveliness token vanished keeps its jobs.
    pub grace: Duration,
    /// Model sizes and upload staging.
    pub uploads: UploadLimits,
}

/// Why the coordinator could not start.
#[derive(Debug, thiserror::Error)]
pub enum StartError {
    #[error(transparent)]
    Database(#[from] OpenError),
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error("cannot start the Zenoh session: {0}")]
    Zenoh(String),
    #[error("cannot recover the database: {0}")]
    Recover(StoreError),
    #[error("cannot read the database: {0}")]
    Read(DbError),
}

#[derive(Debug, Clone, Copy)]
enum RequestKind {
    Hello,
    Lease,
    Renew,
    Upload,
    Checkpoint,
    Fetch,
    Discard,
    Deliver,
    Submit,
    Status,
    Cancel,
    Retry,
}

/// Shared by the handler tasks.
struct Handlers {
    store: Store,
    reader: Db,
    lease_ms: u64,
    uploads: Uploads,
}

/// A running coordinator; stop it with [`Coordinator::shutdown`].
pub struct Coordinator {
    shutdown: watch::Sender<bool>,
    tasks: Vec<JoinHandle<()>>,
    writer: JoinHandle<()>,
    /// Set (once) when the writer task ends before shutdown: why.
    writer_failed: watch::Receiver<Option<String>>,
    ctx: Arc<Handlers>,
    session: zenoh::Session,
    in_flight: Arc<Semaphore>,
    declarations: Vec<Box<dyn Send>>,
}

impl std::fmt::Debug for Coordinator {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Coordinator").finish_non_exhaustive()
    }
}

fn zenoh_error(e: zenoh::Error) -> StartError {
    StartError::Zenoh(e.to_string())
}

impl Coordinator {
    /// Opens the database (creating and migrating it), gives every running attempt a fresh
    /// deadline, opens the Zenoh session and serves.
    pub async fn start(config: CoordinatorConfig) -> Result<Coordinator, StartError> {
        let store_config = StoreConfig { lease: config.lease, ..StoreConfig::default() };
        let (store, writer_task, reader) = store::open(&config.db, &store_config).await?;
        let (writer, writer_failed) = supervise_writer(writer_task);
        let resumed = store.recover().await.map_err(StartError::Recover)?;
        let status = reader.status(None).await.map_err(StartError::Read)?;
        for s in &status.sweeps {
            if !s.counts.finished() {
                info!(sweep = %s.name, queued = s.counts.queued, running = s.counts.running, "resuming sweep");
            }
        }
        if resumed > 0 {
            info!(attempts = resumed, "running attempts given a fresh lease");
        }

        let keys = config.keys.clone();
        let zconfig = dha_zenoh::config(&config.net, &keys, config.zenoh_config.as_deref())?;
        let session = zenoh::open(zconfig).await.map_err(zenoh_error)?;
        let (shutdown, shutdown_rx) = watch::channel(false);
        let ctx = Arc::new(Handlers {
            store: store.clone(),
            reader: reader.clone(),
            lease_ms: config.lease.as_millis() as u64,
            uploads: Uploads::new(config.uploads.clone()),
        });
        let mut declarations: Vec<Box<dyn Send>> = Vec::new();

        let (req_tx, req_rx) = mpsc::channel::<(RequestKind, Query)>(4096);
        for (kind, key) in [
            (RequestKind::Hello, keys.hello()),
            (RequestKind::Lease, keys.lease()),
            (RequestKind::Renew, keys.renew()),
            (RequestKind::Upload, keys.upload()),
            (RequestKind::Checkpoint, keys.checkpoint()),
            (RequestKind::Fetch, keys.fetch()),
            (RequestKind::Discard, keys.discard()),
            (RequestKind::Deliver, keys.deliver()),
            (RequestKind::Submit, keys.submit()),
            (RequestKind::Status, keys.status()),
            (RequestKind::Cancel, keys.cancel()),
            (RequestKind::Retry, keys.retry()),
        ] {
            let tx = req_tx.clone();
            let queryable = session
                .declare_queryable(key.clone())
                .callback(move |query: Query| {
                    if let Err(e) = tx.try_send((kind, query)) {
                        warn!(?kind, "request queue full or closed: request dropped ({e})");
                    }
                })
                .await
                .map_err(zenoh_error)?;
            declarations.push(Box::new(queryable));
        }
        drop(req_tx);

        let metrics_store = store.clone();
        let metrics_keys = keys.clone();
        let subscriber = session
            .declare_subscriber(keys.all_metrics())
            .callback(move |sample: Sample| on_metrics(&metrics_keys, &metrics_store, &sample))
            .await
            .map_err(zenoh_error)?;
        declarations.push(Box::new(subscriber));

        let (live_tx, live_rx) = mpsc::channel::<(String, bool)>(4096);
        let live_keys = keys.clone();
        let liveliness = session
            .liveliness()
            .declare_subscriber(keys.workers_alive())
            .history(true)
            .callback(move |sample: Sample| {
                let Some(worker) = live_keys.worker_of_alive_key(sample.key_expr().as_str()) else {
                    return;
                };
                let alive = sample.kind() == SampleKind::Put;
                if live_tx.try_send((worker.to_owned(), alive)).is_err() {
                    warn!(worker_id = worker, alive, "liveliness queue full: event dropped");
                }
            })
            .await
            .map_err(zenoh_error)?;
        declarations.push(Box::new(liveliness));
        let token = session.liveliness().declare_token(keys.coordinator_alive()).await.map_err(zenoh_error)?;
        declarations.push(Box::new(token));

        let in_flight = Arc::new(Semaphore::new(MAX_IN_FLIGHT));
        let tasks = vec![
            tokio::spawn(dispatch(req_rx, ctx.clone(), in_flight.clone(), shutdown_rx.clone())),
            tokio::spawn(liveliness_task(live_rx, store.clone(), config.grace, shutdown_rx.clone())),
            tokio::spawn(deadline_task(ctx.clone(), config.lease, shutdown_rx)),
        ];
        info!(
            namespace = keys.prefix(),
            db = %config.db.display(),
            listen = ?config.net.listen,
            connect = ?config.net.connect,
            lease_ms = ctx.lease_ms,
            "coordinator ready"
        );
        Ok(Coordinator { shutdown, tasks, writer, writer_failed, ctx, session, in_flight, declarations })
    }

    /// Resolves when the database writer has died (a panic in it): every request would then be
    /// answered "unavailable" for ever, so the caller should stop the coordinator and exit with
    /// an error. The message says what happened. Never resolves while the writer runs.
    pub async fn failure(&self) -> String {
        let mut rx = self.writer_failed.clone();
        loop {
            if let Some(why) = rx.borrow_and_update().clone() {
                return why;
            }
            if rx.changed().await.is_err() {
                // The supervisor is gone without a verdict: the writer ended normally.
                std::future::pending::<()>().await;
            }
        }
    }

    /// The writer handle (for in-process submission and benchmarks).
    pub fn store(&self) -> &Store {
        &self.ctx.store
    }

    pub fn reader(&self) -> &Db {
        &self.ctx.reader
    }

    /// Parses and submits a sweep as the submit queryable would.
    pub async fn submit(&self, file_name: &str, source: &str) -> Reply<SubmitReply> {
        self.submit_estimated(file_name, source, Vec::new()).await
    }

    /// [`Coordinator::submit`] with each job's estimated seconds (see [`SubmitSweep::estimates`]).
    pub async fn submit_estimated(&self, file_name: &str, source: &str, estimates: Vec<f64>) -> Reply<SubmitReply> {
        submit(&self.ctx, SubmitSweep { file_name: file_name.to_owned(), source: source.to_owned(), estimates }).await
    }

    /// Stops serving, waits for the requests in flight, closes the session and lets the
    /// writer commit what it holds.
    pub async fn shutdown(self) {
        let _ = self.shutdown.send(true);
        for task in self.tasks {
            let _ = task.await;
        }
        let _ = tokio::time::timeout(Duration::from_secs(10), self.in_flight.acquire_many(MAX_IN_FLIGHT as u32)).await;
        drop(self.declarations);
        match tokio::time::timeout(Duration::from_secs(5), self.session.close()).await {
            Ok(Err(e)) => warn!(error = %e, "closing the Zenoh session failed"),
            Err(_) => warn!("closing the Zenoh session timed out"),
            Ok(Ok(())) => {}
        }
        drop(self.session);
        let reader = self.ctx.reader.clone();
        drop(self.ctx);
        if tokio::time::timeout(Duration::from_secs(10), self.writer).await.is_err() {
            warn!("the database writer did not stop in time");
        }
        reader.close().await;
        info!("coordinator stopped");
    }
}

/// Runs the writer task under a supervisor: when it panics, the returned receiver gets the
/// reason (the task's end is otherwise only seen at shutdown).
fn supervise_writer(task: store::WriterTask) -> (JoinHandle<()>, watch::Receiver<Option<String>>) {
    let (tx, rx) = watch::channel(None);
    let inner = tokio::spawn(task.run());
    let supervisor = tokio::spawn(async move {
        if let Err(e) = inner.await {
            let why = if e.is_panic() {
                let payload = e.into_panic();
                let text = payload
                    .downcast_ref::<&str>()
                    .map(|s| (*s).to_owned())
                    .or_else(|| payload.downcast_ref::<String>().cloned())
                    .unwrap_or_else(|| "a panic".to_owned());
                format!("the database writer panicked: {text}")
            } else {
                "the database writer was cancelled".to_owned()
            };
            tracing::error!(reason = %why, "the coordinator cannot store anything any more");
            let _ = tx.send(Some(why));
        }
    });
    (supervisor, rx)
}

fn on_metrics(keys: &Keys, store: &Store, sample: &Sample) {
    let key = sample.key_expr().as_str();
    let bytes = sample.payload().to_bytes();
    let batch: MetricBatch = match decode(&bytes) {
        Ok(b) => b,
        Err(e) => {
            warn!(key, error = %e, "unreadable metric batch dropped");
            return;
        }
    };
    if keys.metrics(&batch.worker_id) != key {
        warn!(key, worker_id = %batch.worker_id, "metric batch on another worker's key dropped");
        return;
    }
    let (job_id, attempt, n) = (batch.job_id, batch.attempt, batch.points.len());
    if !store.ingest(batch) {
        warn!(job_id, attempt, points = n, "writer queue full: metric batch dropped");
    }
}

async fn dispatch(
    mut rx: mpsc::Receiver<(RequestKind, Query)>,
    ctx: Arc<Handlers>,
    in_flight: Arc<Semaphore>,
    mut shutdown: watch::Receiver<bool>,
) {
    loop {
        let (kind, query) = tokio::select! {
            next = rx.recv() => match next {
                Some(next) => next,
                None => break,
            },
            _ = shutdown.changed() => break,
        };
        let Ok(permit) = in_flight.clone().acquire_owned().await else {
            break;
        };
        let ctx = ctx.clone();
        let span = info_span!("request", kind = ?kind);
        tokio::spawn(
            async move {
                handle(kind, query, &ctx).await;
                drop(permit);
            }
            .instrument(span),
        );
    }
}

async fn handle(kind: RequestKind, query: Query, ctx: &Handlers) {
    let payload = query.payload().map(|p| p.to_bytes().into_owned()).unwrap_or_default();
    let reply = match kind {
        RequestKind::Hello => answer(&payload, |h| hello(ctx, h)).await,
        RequestKind::Lease => answer(&payload, |r| lease(ctx, r)).await,
        RequestKind::Renew => answer(&payload, |r| renew(ctx, r)).await,
        RequestKind::Upload => answer(&payload, |c| upload(ctx, c)).await,
        RequestKind::Checkpoint => answer(&payload, |c| checkpoint(ctx, c)).await,
        RequestKind::Fetch => answer(&payload, |f| fetch(ctx, f)).await,
        RequestKind::Discard => answer(&payload, |d| discard(ctx, d)).await,
        RequestKind::Deliver => answer(&payload, |d| deliver(ctx, d)).await,
        RequestKind::Submit => answer(&payload, |s| submit(ctx, s)).await,
        RequestKind::Status => answer(&payload, |s| status(ctx, s)).await,
        RequestKind::Cancel => answer(&payload, |c| cancel(ctx, c)).await,
        RequestKind::Retry => answer(&payload, |r| retry(ctx, r)).await,
    };
    if let Err(e) = query.reply(query.key_expr().clone(), reply).await {
        debug!(error = %e, "reply not sent");
    }
}

/// Decodes a request, runs it, encodes the reply; a request of another protocol version or
/// one that does not parse gets an error reply and changes nothing.
async fn answer<Req, Resp, F, Fut>(payload: &[u8], f: F) -> Vec<u8>
where
    Req: DeserializeOwned,
    Resp: Serialize,
    F: FnOnce(Req) -> Fut,
    Fut: Future<Output = Reply<Resp>>,
{
    let reply: Reply<Resp> = match decode::<Req>(payload) {
        Ok(request) => f(request).await,
        Err(e) => {
            let code = match e {
                DecodeError::Version { .. } => ErrorCode::Version,
                DecodeError::Malformed(_) => ErrorCode::Malformed,
            };
            match &e {
                DecodeError::Version { got, release, .. } => warn!(
                    peer_protocol = got,
                    peer_release = release.as_deref().unwrap_or("unknown"),
                    error = %e,
                    "request of another protocol version refused"
                ),
                DecodeError::Malformed(_) => warn!(error = %e, "bad request"),
            }
            Err(ErrorReply { code, message: e.to_string() })
        }
    };
    encode(&reply)
}

fn refuse(e: StoreError) -> ErrorReply {
    ErrorReply { code: if e.retryable() { ErrorCode::Unavailable } else { ErrorCode::Invalid }, message: e.to_string() }
}

fn refuse_read(e: DbError) -> ErrorReply {
    ErrorReply { code: if e.retryable() { ErrorCode::Unavailable } else { ErrorCode::Invalid }, message: e.to_string() }
}

fn invalid(message: String) -> ErrorReply {
    ErrorReply { code: ErrorCode::Invalid, message }
}

fn check_worker_id(worker_id: &str) -> Result<(), ErrorReply> {
    if dha_proto::keys::is_key_chunk(worker_id) {
        Ok(())
    } else {
        Err(invalid(format!("invalid worker id `{worker_id}`: no `/`, `*`, `$`, `?`, `#` or spaces")))
    }
}

async fn hello(ctx: &Handlers, h: WorkerHello) -> Reply<HelloAck> {
    check_worker_id(&h.worker_id)?;
    let c = &h.capabilities;
    info!(
        worker_id = %h.worker_id,
        host = %h.host,
        pid = h.pid,
        slots = h.slots,
        release = %h.release,
        f32 = %c.f32_isa,
        bf16 = c.bf16.as_deref().unwrap_or("none"),
        max_memory = %dha_proto::memory::bytes(c.max_memory),
        datasets = c.datasets.len(),
        "worker hello"
    );
    ctx.store.hello(h).await.map_err(refuse)?;
    let limits = ctx.uploads.limits();
    Ok(HelloAck {
        lease_ms: ctx.lease_ms,
        renew_every_ms: (ctx.lease_ms / 3).max(50),
        max_model_bytes: limits.max_model_bytes,
        chunk_bytes: limits.chunk_bytes,
    })
}

async fn lease(ctx: &Handlers, r: LeaseRequest) -> Reply<LeaseGrant> {
    let leases = ctx.store.lease(&r.worker_id, r.max_jobs).await.map_err(refuse)?;
    for l in &leases {
        debug!(job_id = l.job_id, attempt = l.attempt, worker_id = %r.worker_id, "lease granted");
    }
    Ok(LeaseGrant { retry_after_ms: if leases.is_empty() { 250 } else { 0 }, leases })
}

async fn renew(ctx: &Handlers, r: RenewRequest) -> Reply<RenewReply> {
    let revoked = ctx.store.renew(&r.worker_id, r.attempts).await.map_err(refuse)?;
    for a in &revoked {
        info!(job_id = a.job_id, attempt = a.attempt, worker_id = %r.worker_id, "lease revoked");
    }
    Ok(RenewReply { revoked })
}

/// A piece of a model upload, from the worker that holds the attempt.
async fn upload(ctx: &Handlers, c: UploadChunk) -> Reply<UploadAck> {
    check_worker_id(&c.worker_id)?;
    let holder = ctx.reader.attempt_holder(c.job_id, c.attempt).await.map_err(refuse_read)?;
    match holder {
        Some(h) if h == c.worker_id => {}
        Some(h) => {
            return Err(invalid(format!(
                "attempt {} of job {} is held by worker `{h}`, not `{}`",
                c.attempt, c.job_id, c.worker_id
            )));
        }
        None => return Err(invalid(format!("job {} has no attempt {}", c.job_id, c.attempt))),
    }
    ctx.uploads.put(&c).map_err(|e| {
        let code = if e.retryable() { ErrorCode::Unavailable } else { ErrorCode::Invalid };
        if !matches!(e, UploadError::Busy { .. }) {
            warn!(job_id = c.job_id, attempt = c.attempt, worker_id = %c.worker_id, error = %e, "model upload refused");
        }
        ErrorReply { code, message: e.to_string() }
    })
}

/// Commits a checkpoint whose pieces were uploaded.
async fn checkpoint(ctx: &Handlers, c: CheckpointSave) -> Reply<CheckpointAck> {
    check_worker_id(&c.worker_id)?;
    let key = (c.job_id, c.attempt, BlobKind::Checkpoint);
    let bytes = match ctx.uploads.complete(key, &c.checkpoint) {
        Ok(bytes) => bytes,
        Err(received) => return Ok(CheckpointAck::NeedBytes { received }),
    };
    let (job_id, attempt, epochs) = (c.job_id, c.attempt, c.epochs_done);
    let stored = ctx.store.save_checkpoint(c, bytes).await.map_err(refuse)?;
    ctx.uploads.forget(key);
    if stored {
        debug!(job_id, attempt, epochs, "checkpoint saved");
        Ok(CheckpointAck::Stored)
    } else {
        Ok(CheckpointAck::NotCurrent)
    }
}

/// A piece of the checkpoint a worker's lease resumes from.
async fn fetch(ctx: &Handlers, f: CheckpointFetch) -> Reply<CheckpointPiece> {
    check_worker_id(&f.worker_id)?;
    let holder = ctx.reader.attempt_holder(f.job_id, f.attempt).await.map_err(refuse_read)?;
    if holder.as_deref() != Some(f.worker_id.as_str()) {
        return Err(invalid(format!("worker `{}` holds no attempt {} of job {}", f.worker_id, f.attempt, f.job_id)));
    }
    let len = f.len.clamp(1, ctx.uploads.limits().chunk_bytes);
    match ctx.reader.checkpoint_piece(f.job_id, f.offset, len).await.map_err(refuse_read)? {
        Some((checkpoint, data)) => {
            use base64::Engine;
            let data = base64::engine::general_purpose::STANDARD.encode(data);
            Ok(CheckpointPiece { checkpoint, offset: f.offset, data })
        }
        None => Err(invalid(format!("job {} has no checkpoint (any more)", f.job_id))),
    }
}

async fn discard(ctx: &Handlers, d: CheckpointDiscard) -> Reply<()> {
    check_worker_id(&d.worker_id)?;
    ctx.store.discard_checkpoint(d).await.map_err(refuse)
}

async fn deliver(ctx: &Handlers, d: Delivery) -> Reply<dha_proto::DeliveryAck> {
    let span = info_span!("deliver", job_id = d.job_id, attempt = d.attempt, worker_id = %d.worker_id);
    async {
        let key = (d.job_id, d.attempt, BlobKind::Model);
        let (bytes, held) = match &d.outcome {
            Outcome::Done { model: Some(r), .. } => match ctx.uploads.complete(key, r) {
                Ok(bytes) => (Some(bytes), r.size),
                Err(held) => (None, held),
            },
            _ => (None, 0),
        };
        let ack = ctx.store.deliver(d, bytes).await.map_err(refuse)?;
        let ack = match ack {
            dha_proto::DeliveryAck::NeedModel { .. } => dha_proto::DeliveryAck::NeedModel { received: held },
            dha_proto::DeliveryAck::NeedMetrics { stored } => dha_proto::DeliveryAck::NeedMetrics { stored },
            done => {
                ctx.uploads.forget(key);
                done
            }
        };
        debug!(?ack, "delivery answered");
        Ok(ack)
    }
    .instrument(span)
    .await
}

async fn submit(ctx: &Handlers, s: SubmitSweep) -> Reply<SubmitReply> {
    // Parsing expands the sweep into all its jobs (up to a million): CPU work, off the async
    // threads.
    let (file_name, source) = (s.file_name.clone(), s.source.clone());
    let sweep = tokio::task::spawn_blocking(move || Sweep::parse(&file_name, &source))
        .await
        .map_err(|e| invalid(format!("the coordinator failed to parse the sweep file: {e}")))?
        .map_err(|e| invalid(e.to_string()))?;
    ctx.store.submit_estimated(sweep, &s.file_name, &s.source, s.estimates).await.map_err(refuse)
}

async fn status(ctx: &Handlers, s: StatusRequest) -> Reply<dha_proto::StatusReply> {
    ctx.reader.status(s.sweep.as_deref()).await.map_err(refuse_read)
}

async fn cancel(ctx: &Handlers, c: CancelRequest) -> Reply<ChangedReply> {
    let changed = ctx.store.cancel(&c.sweep).await.map_err(refuse)?;
    Ok(ChangedReply { sweep: c.sweep, changed })
}

async fn retry(ctx: &Handlers, r: RetryRequest) -> Reply<ChangedReply> {
    let changed = ctx.store.retry(&r.sweep, r.include_cancelled).await.map_err(refuse)?;
    Ok(ChangedReply { sweep: r.sweep, changed })
}

async fn liveliness_task(
    mut rx: mpsc::Receiver<(String, bool)>,
    store: Store,
    grace: Duration,
    mut shutdown: watch::Receiver<bool>,
) {
    let mut suspects: HashMap<String, Instant> = HashMap::new();
    let mut tick = tokio::time::interval((grace / 4).clamp(Duration::from_millis(50), Duration::from_secs(1)));
    loop {
        tokio::select! {
            event = rx.recv() => {
                let Some((worker, alive)) = event else { break };
                if alive {
                    if suspects.remove(&worker).is_some() {
                        info!(worker_id = %worker, "worker back within the grace period");
                    }
                } else {
                    info!(worker_id = %worker, grace_ms = grace.as_millis() as u64, "worker token gone: suspect");
                    suspects.insert(worker.clone(), Instant::now() + grace);
                }
                if let Err(e) = store.worker_alive(&worker, alive).await {
                    warn!(worker_id = %worker, error = %e, "cannot record liveliness");
                }
            }
            _ = tick.tick() => {
                let now = Instant::now();
                let gone: Vec<String> = suspects
                    .iter()
                    .filter(|(_, due)| **due <= now)
                    .map(|(w, _)| w.clone())
                    .collect();
                for worker in gone {
                    match store.worker_gone(&worker).await {
                        Ok(requeued) => {
                            suspects.remove(&worker);
                            info!(worker_id = %worker, attempts = requeued.len(), "worker gone: its attempts are lost");
                        }
                        Err(e) => warn!(worker_id = %worker, error = %e, "cannot re-queue a lost worker's jobs; will retry"),
                    }
                }
            }
            _ = shutdown.changed() => break,
        }
    }
}

async fn deadline_task(ctx: Arc<Handlers>, lease: Duration, mut shutdown: watch::Receiver<bool>) {
    let every = (lease / 4).clamp(Duration::from_millis(100), Duration::from_secs(5));
    let mut tick = tokio::time::interval(every);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        tokio::select! {
            _ = tick.tick() => {
                let dropped = ctx.uploads.sweep_idle();
                if dropped > 0 {
                    info!(uploads = dropped, "idle model uploads dropped");
                }
                match ctx.store.expire(now_ms()).await {
                    Ok(expired) if !expired.is_empty() => {
                        info!(attempts = expired.len(), "expired leases re-queued");
                    }
                    Ok(_) => {}
                    Err(e) => warn!(error = %e, "lease scan failed"),
                }
            }
            _ = shutdown.changed() => break,
        }
    }
}
