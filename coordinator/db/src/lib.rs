//! The dha results database, read: its migrations, the check that a file is a results database
//! this release can read, and every query anything but the coordinator's writer runs on it.
//!
//! The coordinator's writer (`dha_coordinator::store`) is the only code that writes the
//! database; it migrates it with [`MIGRATOR`]. Everything else opens a [`Db`]: a pool of
//! connections opened with SQLite's read-only flag, so nothing through it can write. `dha
//! results`, `dha figures`, `dha run`'s summary, the dashboard, the coordinator's status
//! queryable, the benchmarks and the end-to-end tests all read through it: column names,
//! schema versions and row decoding are known here and nowhere else.
//!
//! # The read contract
//!
//! Every query sees committed data only (WAL: a running coordinator keeps writing meanwhile).
//! A value of an unexpected type or a missing column is [`DbError::Decode`], never a panic; a
//! busy database or an I/O failure is [`DbError::Query`] ([`DbError::retryable`]).
//!
//! | call | returns | raises |
//! | --- | --- | --- |
//! | [`Db::open`] | the pool, once the file is a results database at this release's schema version | `Missing`, `Open`, `NotResults`, `Schema` (older: how to migrate it; newer: both versions) |
//! | [`Db::status`] | job counts per sweep (one, or all in creation order) and every worker with its running and completed attempts | `UnknownSweep` |
//! | [`Db::jobs`] | the jobs a [`JobFilter`] selects, by id, with their parameters and result | `Filter` (unknown key, value of the wrong type) |
//! | [`Db::summary`] | mean and spread over seeds of `state_pred_loss` per combination of a sweep's varied parameters | `UnknownSweep` |
//! | [`Db::table_counts`], [`Db::attempts`], [`Db::metric_counts`] | rows per table; every attempt; metric points per attempt | |
//! | [`Db::sweep_ids`], [`Db::sweep_progress`], [`Db::sweep_file`] | sweeps in creation order; one sweep's counts by status, recent completions and running workers; its stored file | (`None`: no such sweep) |
//! | [`Db::job_page`] | one page of a sweep's jobs, filtered and sorted in SQL, and how many match | `Filter` |
//! | [`Db::job`], [`Db::job_attempts`], [`Db::metric_points`] | one job with its result; its attempts with the workers' hosts; its metric points of one attempt from a step on | (`None`: no such job) |
//! | [`Db::workers`], [`Db::workers_alive`] | every worker with its running and completed attempts; how many are alive | |
//! | [`Db::model_store`], [`Db::job_model`] | models stored, their bytes, results with a model; one job's model file and SHA-256 | ([`NoModel`]: no job, no result, no model kept, missing from the store) |
//! | [`Db::attempt_holder`], [`Db::checkpoint_piece`] | the worker holding an attempt; a byte range of a job's checkpoint | (`None`: no such attempt, no checkpoint) |
//! | [`Db::stored_sweeps`] | sweeps with every job's spec and result decoded as far as they decode, read in one transaction | |
//!
//! [`table::results_table`] lays the jobs of [`Db::jobs`] out as the columns of `dha results
//! --format csv`.
//!
//! Deliberately absent: any write, any SQL text built from a caller's values (values are bound;
//! column names come from [`dha_proto::params::PARAMS`] and [`schema::JOB_COLUMNS`] alone).
//!
//! # Where new kinds of data go
//! A new table or column is a migration under `migrations/` (the next number, never an edit of
//! an applied one), a row type and its query here, the writer's statements in the coordinator's
//! store, and a line in the README's schema table (a test checks the table against the
//! migrations).

mod decode;
mod error;
mod jobs;
mod models;
mod runs;
pub mod schema;
mod stored;
mod sweeps;
pub mod table;
mod workers;

use std::path::{Path, PathBuf};
use std::time::Duration;

use sqlx::sqlite::{SqliteConnectOptions, SqlitePool, SqlitePoolOptions};

pub use decode::Json;
pub use error::{DbError, FilterError, SchemaError};
pub use jobs::{JobDetail, JobFilter, JobPage, JobPageQuery, JobPageRow, JobRecord, PrunedAt, RungRow, Sort, SummaryRow, Trial, mean_std};
pub use models::NoModel;
pub use runs::{AttemptDetail, AttemptOutcome, AttemptRow, MetricCount, MetricPoint, Resumed};
pub use schema::{Column, ColumnType};
pub use stored::{StoredJob, StoredSweep};
pub use sweeps::{StatusCount, SweepFile, SweepProgress, TableCounts};
pub use workers::WorkerRow;

/// The migrations of the results database, applied by the coordinator's writer when it opens
/// the database (and by nothing else).
pub static MIGRATOR: sqlx::migrate::Migrator = sqlx::migrate!("./migrations");

/// A job's status as stored.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum JobStatus {
    Queued,
    Running,
    Done,
    Failed,
    Cancelled,
    /// A search's trial stopped at a rung, waiting for its decision.
    Paused,
    /// A search's trial stopped early by its sweep's rule.
    Pruned,
    /// A status this release does not know (a database of a newer coordinator).
    Other(String),
}

impl JobStatus {
    /// The statuses this release writes, in the order tables show them.
    pub const KNOWN: [JobStatus; 7] = [
        JobStatus::Queued,
        JobStatus::Running,
        JobStatus::Paused,
        JobStatus::Done,
        JobStatus::Pruned,
        JobStatus::Failed,
        JobStatus::Cancelled,
    ];

    pub fn parse(text: &str) -> JobStatus {
        match text {
            "queued" => JobStatus::Queued,
            "running" => JobStatus::Running,
            "done" => JobStatus::Done,
            "failed" => JobStatus::Failed,
            "cancelled" => JobStatus::Cancelled,
            "paused" => JobStatus::Paused,
            "pruned" => JobStatus::Pruned,
            other => JobStatus::Other(other.to_owned()),
        }
    }

    pub fn as_str(&self) -> &str {
        match self {
            JobStatus::Queued => "queued",
            JobStatus::Running => "running",
            JobStatus::Done => "done",
            JobStatus::Failed => "failed",
            JobStatus::Cancelled => "cancelled",
            JobStatus::Paused => "paused",
            JobStatus::Pruned => "pruned",
            JobStatus::Other(s) => s,
        }
    }
}

impl PartialEq<&str> for JobStatus {
    fn eq(&self, other: &&str) -> bool {
        self.as_str() == *other
    }
}

impl std::fmt::Display for JobStatus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// How a [`Db`] opens its connections.
#[derive(Debug, Clone)]
pub struct OpenOptions {
    /// How long a query waits for a lock held by the writer before it fails.
    pub busy_timeout: Duration,
    /// Connections the pool opens at most.
    pub max_connections: u32,
}

impl Default for OpenOptions {
    fn default() -> Self {
        OpenOptions { busy_timeout: Duration::from_secs(10), max_connections: 4 }
    }
}

/// A read-only pool on a results database (cheap to clone).
#[derive(Debug, Clone)]
pub struct Db {
    pool: SqlitePool,
    path: PathBuf,
}

impl Db {
    /// Opens the results database at `path` read-only with the default [`OpenOptions`].
    pub async fn open(path: &Path) -> Result<Db, DbError> {
        Db::open_with(path, &OpenOptions::default()).await
    }

    /// Opens the results database at `path` read-only. Fails when the file is missing, is not
    /// a results database, or is at another schema version than this release's ([`schema`]).
    pub async fn open_with(path: &Path, options: &OpenOptions) -> Result<Db, DbError> {
        let display = path.display().to_string();
        if !path.is_file() {
            return Err(DbError::Missing { path: display });
        }
        let connect = SqliteConnectOptions::new().filename(path).read_only(true).busy_timeout(options.busy_timeout);
        let pool = SqlitePoolOptions::new()
            .max_connections(options.max_connections.max(1))
            .min_connections(0)
            .connect_with(connect)
            .await
            .map_err(|source| DbError::Open { path: display.clone(), source })?;
        let db = Db { pool, path: path.to_owned() };
        let check = async {
            let mut conn = db.pool.acquire().await?;
            schema::check(&mut conn, &display).await
        };
        if let Err(e) = check.await {
            db.pool.close().await;
            return Err(e);
        }
        Ok(db)
    }

    /// The database file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The pool itself, opened read-only: for tests that check it refuses writes.
    #[doc(hidden)]
    pub fn pool(&self) -> &SqlitePool {
        &self.pool
    }

    /// Closes every connection; later queries fail.
    pub async fn close(&self) {
        self.pool.close().await;
    }
}
