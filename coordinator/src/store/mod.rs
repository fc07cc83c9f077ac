//! The job queue and results in SQLite.
//!
//! # The storage contract
//!
//! One [`Store`] handle (cheap to clone) talks to one writer task, the only code that writes
//! to the database. Every call is a command on a bounded channel; the writer applies commands
//! in arrival order, many per `BEGIN IMMEDIATE` transaction, each inside its own savepoint so a
//! failing command changes nothing and does not disturb its neighbours, and it answers a call
//! only after the transaction holding it has committed. So a successful return means the
//! change is durable (WAL, `synchronous = NORMAL`: durable across a process crash; the last
//! transactions may be lost on power loss) and every later call sees it.
//!
//! Every call returns `Err(StoreError::Closed)` once the writer has stopped, and
//! `Err(StoreError::Database(_))` when SQLite failed (the whole command was rolled back; a
//! retry may succeed: [`StoreError::retryable`]). The other errors are the caller's: retrying
//! the same call gives the same error. What each call returns and raises besides:
//!
//! | call | returns | raises |
//! | --- | --- | --- |
//! | [`Store::hello`] | `()`: the worker row exists, alive; an id seen before with another host or pid is a restarted worker, whose running attempts end `lost` and are re-queued (or failed) | |
//! | [`Store::lease`] | up to `max_jobs` queued jobs the worker can run (its capabilities meet the job's requirements: bf16, dataset, and memory beside what its running jobs hold; not one it gave back as unfit), oldest first, each now `running` on a new attempt held by the worker with a deadline `lease_ms` from now, with the job's checkpoint to resume from when it has one (recorded on the attempt); empty when nothing is queued for it. Queued jobs whose estimated memory exceeds the `--max-memory` of every worker attached (seen within `attached`) fail at once, naming their estimate | `UnknownWorker` (no hello yet) |
//! | [`Store::save_checkpoint`] | `true`: the checkpoint replaced the job's one (one statement); `false`: the attempt is not the job's open one, nothing changed | `UnknownJob` |
//! | [`Store::discard_checkpoint`] | `()`: that checkpoint (if still the job's) is deleted, the reason kept on the attempt | |
//! | [`Store::renew`] | the attempts the worker must stop (not its current lease any more: expired and re-queued, cancelled, finished elsewhere); the others' deadlines are pushed `lease_ms` from now | |
//! | [`Store::deliver`] | a [`DeliveryAck`]: `Committed` (the outcome is stored; a `machine` failure re-queues the job without counting the attempt, which is marked unfit for that worker; a done outcome with its model, in the same transaction), `Duplicate` (this attempt's outcome was stored before: nothing changed), `Stale` (the attempt is no longer current and its outcome is not wanted: nothing changed), `NeedMetrics` (fewer points stored than `metric_count`: nothing but the points sent along changed), `NeedModel` (the outcome names a model whose bytes neither came along nor are stored: nothing but the points changed) | `UnknownJob`, `UnknownAttempt`, `NotHolder` (the attempt belongs to another worker), `Invalid` (a training job's result without a model, or bytes that are not the named model) |
//! | [`Store::ingest`] | does not wait: points of an attempt held by the batch's worker are stored (a point already stored is kept), others are dropped and logged; `false` when the writer's queue is full and the batch was dropped | |
//! | [`Store::submit`] | jobs added and already present (a job is its (config hash, seed) within the sweep); the sweep's file and `max_attempts` are replaced by the latest submission's | `Invalid` (a seed above 2^63) |
//! | [`Store::cancel`] | jobs cancelled (queued or running before); their attempts end as `cancelled` | `UnknownSweep` |
//! | [`Store::retry`] | jobs re-queued: the failed ones (and the cancelled ones when asked), with a fresh budget of lost attempts | `UnknownSweep` |
//! | [`Store::expire`] | attempts whose deadline passed before `now`; each ends `expired` and its job is re-queued, or failed once `max_attempts` attempts were lost | |
//! | [`Store::worker_gone`] | the worker's running attempts, ended `lost` and re-queued (or failed) like expired ones; the worker is marked not alive | |
//! | [`Store::worker_alive`] | `()`: the worker's `alive` flag (unknown workers are ignored) | |
//! | [`Store::recover`] | running attempts given a fresh deadline `lease_ms` from now (their workers may still deliver); every worker is marked not alive until its liveliness token is seen again; jobs submitted by an older release get their requirements | |
//!
//! Invariant kept by every call: a job is `running` exactly when one of its attempts has no
//! outcome, and that attempt is its latest (`attempts`). A job is `done` at most once: its
//! result row (and, for a training job, its model) is written in the same transaction that
//! makes it `done`, and no call changes a `done` job. Models are stored once per content
//! (`models`, keyed by SHA-256) and never without a result naming them.
//!
//! Reads go through [`dha_db::Db`], a separate read-only pool; they see committed data only.

mod writer;

use std::path::Path;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use dha_proto::{
    AttemptRef, CheckpointDiscard, CheckpointSave, Delivery, DeliveryAck, Lease, MetricBatch, SubmitReply, Sweep,
    WorkerHello,
};
use sqlx::ConnectOptions;
use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode, SqliteSynchronous};
use tokio::sync::{mpsc, oneshot};

pub use dha_db::MIGRATOR;

/// Why a store call failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StoreError {
    #[error("unknown worker `{0}`: it must say hello first")]
    UnknownWorker(String),
    #[error("unknown job {0}")]
    UnknownJob(i64),
    #[error("job {job_id} has no attempt {attempt}")]
    UnknownAttempt { job_id: i64, attempt: u32 },
    #[error("attempt {attempt} of job {job_id} is held by worker `{holder}`, not `{worker}`")]
    NotHolder { job_id: i64, attempt: u32, holder: String, worker: String },
    #[error("unknown sweep `{0}`")]
    UnknownSweep(String),
    #[error("{0}")]
    Invalid(String),
    #[error("database error: {0}")]
    Database(String),
    #[error("the store is shut down")]
    Closed,
}

impl StoreError {
    /// Whether the same call may succeed later.
    pub fn retryable(&self) -> bool {
        matches!(self, StoreError::Database(_) | StoreError::Closed)
    }
}

impl From<sqlx::Error> for StoreError {
    fn from(e: sqlx::Error) -> Self {
        StoreError::Database(e.to_string())
    }
}

/// Why the database could not be opened.
#[derive(Debug, thiserror::Error)]
pub enum OpenError {
    #[error("cannot open the database {path}: {source}")]
    Open { path: String, source: sqlx::Error },
    #[error(transparent)]
    Schema(#[from] dha_db::SchemaError),
    #[error("cannot migrate the database {path}: {source}")]
    Migrate { path: String, source: sqlx::migrate::MigrateError },
    #[error(transparent)]
    Read(dha_db::DbError),
    #[error("cannot recover the database {path}: {source}")]
    Recover { path: String, source: StoreError },
}

/// How the store behaves.
#[derive(Debug, Clone)]
pub struct StoreConfig {
    /// How long a lease lasts without renewal.
    pub lease: Duration,
    /// Commands the writer's queue holds before `ingest` drops batches and other calls wait.
    pub queue: usize,
    /// Commands applied in one transaction at most.
    pub batch: usize,
    /// A worker seen this recently counts as attached when a job's memory is checked against
    /// every worker's (a coordinator just restarted has not heard from them all yet).
    pub attached: Duration,
}

impl Default for StoreConfig {
    fn default() -> Self {
        StoreConfig { lease: Duration::from_secs(30), queue: 8192, batch: 2048, attached: Duration::from_secs(60) }
    }
}

/// SHA-256 in lowercase hex, as model references name their content.
pub fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::Digest;
    sha2::Sha256::digest(bytes).iter().map(|b| format!("{b:02x}")).collect()
}

pub(crate) fn now_ms() -> i64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_millis() as i64)
}

pub(crate) fn options(path: &Path) -> SqliteConnectOptions {
    SqliteConnectOptions::new()
        .filename(path)
        .journal_mode(SqliteJournalMode::Wal)
        .synchronous(SqliteSynchronous::Normal)
        .busy_timeout(Duration::from_secs(10))
        .foreign_keys(true)
}

type Answer<T> = oneshot::Sender<Result<T, StoreError>>;

/// A sweep ready for the writer: its row, and its jobs as `(config_hash, seed, spec)` rows in
/// JSON chunks of [`PreparedSweep::CHUNK`] for `json_each` inserts.
#[derive(Debug)]
pub(crate) struct PreparedSweep {
    pub name: String,
    pub description: Option<String>,
    pub max_attempts: u32,
    pub file_name: String,
    pub source: String,
    pub jobs: u64,
    pub chunks: Vec<String>,
    /// The `[prune]` rule as JSON (`dha_proto::search::Prune`), stored with the sweep.
    pub prune: Option<String>,
}

impl PreparedSweep {
    const CHUNK: usize = 2000;

    fn new(sweep: &Sweep, file_name: String, source: String, estimates: &[f64]) -> Result<Self, StoreError> {
        if sweep.seeds.iter().any(|&s| s > i64::MAX as u64) {
            return Err(StoreError::Invalid("seeds must be below 2^63".into()));
        }
        if !estimates.is_empty() && estimates.len() != sweep.jobs.len() {
            return Err(StoreError::Invalid(format!(
                "{} job estimates for a sweep of {} jobs: estimate the same sweep file that is submitted",
                estimates.len(),
                sweep.jobs.len()
            )));
        }
        if let Some(bad) = estimates.iter().find(|e| !(e.is_finite() && **e >= 0.0)) {
            return Err(StoreError::Invalid(format!("a job estimate of {bad} seconds: estimates are finite and not negative")));
        }
        let chunks = sweep
            .jobs
            .chunks(Self::CHUNK)
            .enumerate()
            .map(|(c, chunk)| {
                type Row = (String, u64, String, bool, u64, Option<String>, Option<f64>, Option<u32>, Option<u32>);
                let rows: Vec<Row> = chunk
                    .iter()
                    .enumerate()
                    .map(|(i, j)| {
                        let needs = dha_proto::Requirements::of(j);
                        let n = c * Self::CHUNK + i;
                        let trial = sweep.search.as_ref().map(|s| s.of_job[n]);
                        (
                            j.config_hash(),
                            j.seed,
                            serde_json::to_string(j).expect("a job spec always serialises"),
                            needs.bf16,
                            needs.memory.bytes,
                            needs.dataset,
                            estimates.get(n).copied(),
                            trial.map(|t| t.bracket),
                            trial.map(|t| t.trial),
                        )
                    })
                    .collect();
                serde_json::to_string(&rows).expect("plain data serialises")
            })
            .collect();
        let prune = sweep
            .search
            .as_ref()
            .and_then(|s| s.prune.as_ref())
            .map(|p| serde_json::to_string(p).expect("plain data serialises"));
        Ok(PreparedSweep {
            prune,
            name: sweep.name.clone(),
            description: sweep.description.clone(),
            max_attempts: sweep.max_attempts,
            file_name,
            source,
            jobs: sweep.jobs.len() as u64,
            chunks,
        })
    }
}

/// A command for the writer task.
pub(crate) enum Command {
    Hello(WorkerHello, Answer<()>),
    Lease {
        worker_id: String,
        max_jobs: u32,
        answer: Answer<Vec<Lease>>,
    },
    Renew {
        worker_id: String,
        attempts: Vec<AttemptRef>,
        answer: Answer<Vec<AttemptRef>>,
    },
    Deliver(Box<(Delivery, Option<Vec<u8>>)>, Answer<DeliveryAck>),
    Metrics(MetricBatch),
    Submit(Box<PreparedSweep>, Answer<SubmitReply>),
    SaveCheckpoint(Box<(CheckpointSave, Vec<u8>)>, Answer<bool>),
    DiscardCheckpoint(Box<CheckpointDiscard>, Answer<()>),
    Cancel(String, Answer<u64>),
    Retry {
        sweep: String,
        include_cancelled: bool,
        answer: Answer<u64>,
    },
    Expire(i64, Answer<Vec<AttemptRef>>),
    WorkerGone(String, Answer<Vec<AttemptRef>>),
    WorkerAlive(String, bool, Answer<()>),
    Recover(Answer<u64>),
    /// Makes the writer panic: the fault that [`Store::crash_writer`] injects to test the
    /// coordinator's supervision of its writer.
    Crash,
}

/// The writer's handle: every write of the database goes through it.
#[derive(Debug, Clone)]
pub struct Store {
    tx: mpsc::Sender<Command>,
}

/// The writer task; run it with [`WriterTask::run`] (it ends once every [`Store`] handle is
/// dropped and the queue is drained).
pub struct WriterTask {
    inner: writer::Writer,
    rx: mpsc::Receiver<Command>,
}

impl std::fmt::Debug for WriterTask {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("WriterTask").finish_non_exhaustive()
    }
}

impl WriterTask {
    pub async fn run(self) {
        self.inner.run(self.rx).await
    }
}

/// Opens (creating if missing) and migrates the database at `path`, and returns the writer
/// handle, its task (not yet running) and a read-only pool on it. A database of a newer schema
/// than this release's is refused, naming both versions, and left unchanged.
pub async fn open(path: &Path, config: &StoreConfig) -> Result<(Store, WriterTask, dha_db::Db), OpenError> {
    let display = path.display().to_string();
    let conn = options(path)
        .create_if_missing(true)
        .connect()
        .await
        .map_err(|source| OpenError::Open { path: display.clone(), source })?;
    let mut conn = conn;
    let found = match dha_db::schema::version(&mut conn, &display).await {
        Ok(found) => found,
        Err(dha_db::DbError::Schema(e)) => return Err(e.into()),
        Err(e) => return Err(OpenError::Read(e)),
    };
    let supported = dha_db::schema::supported_version();
    if let Some(found) = found.filter(|&f| f > supported) {
        return Err(dha_db::SchemaError::Newer { path: display, found, supported }.into());
    }
    MIGRATOR.run(&mut conn).await.map_err(|source| OpenError::Migrate { path: display.clone(), source })?;
    let reader = dha_db::Db::open(path).await.map_err(OpenError::Read)?;
    let (tx, rx) = mpsc::channel(config.queue.max(16));
    let inner = writer::Writer::new(conn, config);
    Ok((Store { tx }, WriterTask { inner, rx }, reader))
}

impl Store {
    /// Makes the writer task panic, as a bug in it would. For tests of the coordinator's
    /// supervision only: a coordinator whose writer dies stops with an error.
    #[doc(hidden)]
    pub async fn crash_writer(&self) {
        let _ = self.tx.send(Command::Crash).await;
    }

    async fn call<T>(&self, make: impl FnOnce(Answer<T>) -> Command) -> Result<T, StoreError> {
        let (answer, rx) = oneshot::channel();
        self.tx.send(make(answer)).await.map_err(|_| StoreError::Closed)?;
        rx.await.map_err(|_| StoreError::Closed)?
    }

    pub async fn hello(&self, hello: WorkerHello) -> Result<(), StoreError> {
        self.call(|a| Command::Hello(hello, a)).await
    }

    pub async fn lease(&self, worker_id: &str, max_jobs: u32) -> Result<Vec<Lease>, StoreError> {
        let worker_id = worker_id.to_owned();
        self.call(|answer| Command::Lease { worker_id, max_jobs, answer }).await
    }

    pub async fn renew(&self, worker_id: &str, attempts: Vec<AttemptRef>) -> Result<Vec<AttemptRef>, StoreError> {
        let worker_id = worker_id.to_owned();
        self.call(|answer| Command::Renew { worker_id, attempts, answer }).await
    }

    /// Delivers an outcome; a done one that names a model comes with the model's bytes
    /// (checked against its reference by the caller), or without them when the caller has none
    /// (the store may already hold that content).
    pub async fn deliver(&self, delivery: Delivery, model: Option<Vec<u8>>) -> Result<DeliveryAck, StoreError> {
        self.call(|a| Command::Deliver(Box::new((delivery, model)), a)).await
    }

    /// Queues a metric batch without waiting; `false` if the queue is full (the batch is
    /// dropped: the delivery's metric count will reveal the gap).
    pub fn ingest(&self, batch: MetricBatch) -> bool {
        self.tx.try_send(Command::Metrics(batch)).is_ok()
    }

    /// Queues a metric batch, waiting for room in the queue.
    pub async fn ingest_wait(&self, batch: MetricBatch) -> Result<(), StoreError> {
        self.tx.send(Command::Metrics(batch)).await.map_err(|_| StoreError::Closed)
    }

    /// Stores a sweep and its jobs (those not already stored). Hashing and serialising up to a
    /// million job specs is CPU work: it runs on a blocking thread, and the writer only executes
    /// the inserts.
    pub async fn submit(&self, sweep: Sweep, file_name: &str, source: &str) -> Result<SubmitReply, StoreError> {
        self.submit_estimated(sweep, file_name, source, Vec::new()).await
    }

    /// [`Store::submit`] with each job's estimated seconds on one slot (in the sweep's job
    /// order; empty: none), kept for the dashboard's time left.
    pub async fn submit_estimated(
        &self,
        sweep: Sweep,
        file_name: &str,
        source: &str,
        estimates: Vec<f64>,
    ) -> Result<SubmitReply, StoreError> {
        let (file_name, source) = (file_name.to_owned(), source.to_owned());
        let prepared = tokio::task::spawn_blocking(move || PreparedSweep::new(&sweep, file_name, source, &estimates))
            .await
            .map_err(|e| StoreError::Invalid(format!("preparing the sweep's jobs failed: {e}")))??;
        self.call(|answer| Command::Submit(Box::new(prepared), answer)).await
    }

    /// Keeps a checkpoint (its bytes checked against its reference by the caller) as the job's
    /// newest; `false` when the attempt is not the job's current one (nothing changed).
    pub async fn save_checkpoint(&self, save: CheckpointSave, bytes: Vec<u8>) -> Result<bool, StoreError> {
        self.call(|a| Command::SaveCheckpoint(Box::new((save, bytes)), a)).await
    }

    /// Deletes a job's checkpoint that a worker could not use, recording why on its attempt.
    pub async fn discard_checkpoint(&self, discard: CheckpointDiscard) -> Result<(), StoreError> {
        self.call(|a| Command::DiscardCheckpoint(Box::new(discard), a)).await
    }

    pub async fn cancel(&self, sweep: &str) -> Result<u64, StoreError> {
        let sweep = sweep.to_owned();
        self.call(|a| Command::Cancel(sweep, a)).await
    }

    pub async fn retry(&self, sweep: &str, include_cancelled: bool) -> Result<u64, StoreError> {
        let sweep = sweep.to_owned();
        self.call(|answer| Command::Retry { sweep, include_cancelled, answer }).await
    }

    /// Ends the attempts whose deadline is before `now_ms` (unix milliseconds).
    pub async fn expire(&self, now_ms: i64) -> Result<Vec<AttemptRef>, StoreError> {
        self.call(|a| Command::Expire(now_ms, a)).await
    }

    pub async fn worker_gone(&self, worker_id: &str) -> Result<Vec<AttemptRef>, StoreError> {
        let worker_id = worker_id.to_owned();
        self.call(|a| Command::WorkerGone(worker_id, a)).await
    }

    pub async fn worker_alive(&self, worker_id: &str, alive: bool) -> Result<(), StoreError> {
        let worker_id = worker_id.to_owned();
        self.call(|a| Command::WorkerAlive(worker_id, alive, a)).await
    }

    pub async fn recover(&self) -> Result<u64, StoreError> {
        self.call(Command::Recover).await
    }
}

#[cfg(test)]
mod tests;
