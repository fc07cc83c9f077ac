//! Reading the results database: read-only, one transaction, as few columns as possible.
//!
//! Relies on `sweeps(id, name, description, file_name, source)`, `jobs(id, sweep_id, seed,
//! status, error, spec)` and `results(job_id, result)`; everything else is derived from the
//! stored sweep file, the job spec JSON and the whole-result JSON, so the renderer does not
//! depend on the coordinator's convenience columns.

use std::path::Path;
use std::time::Duration;

use anyhow::{Context, Result};
use dha_proto::{JobResult, JobSpec};
use sqlx::sqlite::{SqliteConnectOptions, SqliteConnection};
use sqlx::{Connection, FromRow};

use crate::JobCounts;

/// A job's status as stored.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) enum Status {
    Queued,
    Running,
    Done,
    Failed,
    Cancelled,
    /// A status this renderer does not know (a newer coordinator).
    Other(String),
}

impl Status {
    fn parse(text: &str) -> Status {
        match text {
            "queued" => Status::Queued,
            "running" => Status::Running,
            "done" => Status::Done,
            "failed" => Status::Failed,
            "cancelled" => Status::Cancelled,
            other => Status::Other(other.to_owned()),
        }
    }
}

/// One sweep and its jobs, decoded as far as they decode.
#[derive(Debug)]
pub(crate) struct StoredSweep {
    pub name: String,
    pub description: Option<String>,
    pub file_name: String,
    /// The sweep TOML as launched.
    pub source: String,
    pub counts: JobCounts,
    /// In job id order (the sweep's expansion order).
    pub jobs: Vec<StoredJob>,
}

#[derive(Debug)]
pub(crate) struct StoredJob {
    pub id: i64,
    pub seed: u64,
    pub status: Status,
    pub error: Option<String>,
    /// The spec, or why it does not decode.
    pub spec: Result<JobSpec, String>,
    /// The whole result when the job has one, or why it does not decode.
    pub result: Option<Result<JobResult, String>>,
}

#[derive(FromRow)]
struct SweepRow {
    id: i64,
    name: String,
    description: Option<String>,
    file_name: String,
    source: String,
}

#[derive(FromRow)]
struct JobRow {
    id: i64,
    sweep_id: i64,
    seed: i64,
    status: String,
    error: Option<String>,
    spec: String,
    result: Option<String>,
}

/// Every sweep with its jobs and results, read in one read-only transaction.
pub(crate) async fn load(path: &Path) -> Result<Vec<StoredSweep>> {
    load_some(path, None).await
}

/// The sweep named `only` (every sweep when `None`) with its jobs and results, read in one
/// read-only transaction; empty when no sweep has that name.
pub(crate) async fn load_some(path: &Path, only: Option<&str>) -> Result<Vec<StoredSweep>> {
    if !path.is_file() {
        anyhow::bail!("no results database at {}", path.display());
    }
    let options = SqliteConnectOptions::new().filename(path).read_only(true).busy_timeout(Duration::from_secs(10));
    let mut conn = SqliteConnection::connect_with(&options)
        .await
        .with_context(|| format!("cannot open the results database {}", path.display()))?;
    let context = || format!("cannot read the results database {}", path.display());
    let mut tx = conn.begin().await.with_context(context)?;
    let sweep_rows: Vec<SweepRow> = sqlx::query_as(
        "SELECT id, name, description, file_name, source FROM sweeps WHERE ?1 IS NULL OR name = ?1 ORDER BY id",
    )
    .bind(only)
    .fetch_all(&mut *tx)
    .await
    .with_context(context)?;
    let job_rows: Vec<JobRow> = sqlx::query_as(
        "SELECT j.id, j.sweep_id, j.seed, j.status, j.error, j.spec, r.result \
         FROM jobs j LEFT JOIN results r ON r.job_id = j.id \
         WHERE ?1 IS NULL OR j.sweep_id IN (SELECT id FROM sweeps WHERE name = ?1) ORDER BY j.id",
    )
    .bind(only)
    .fetch_all(&mut *tx)
    .await
    .with_context(context)?;
    tx.commit().await.with_context(context)?;
    conn.close().await.ok();

    let mut sweeps: Vec<(i64, StoredSweep)> = sweep_rows
        .into_iter()
        .map(|row| {
            (
                row.id,
                StoredSweep {
                    name: row.name,
                    description: row.description,
                    file_name: row.file_name,
                    source: row.source,
                    counts: JobCounts::default(),
                    jobs: Vec::new(),
                },
            )
        })
        .collect();
    for row in job_rows {
        let Some((_, sweep)) = sweeps.iter_mut().find(|(id, _)| *id == row.sweep_id) else {
            continue;
        };
        let job = decode(row);
        let counts = &mut sweep.counts;
        counts.total += 1;
        match job.status {
            Status::Queued => counts.queued += 1,
            Status::Running => counts.running += 1,
            Status::Done => counts.done += 1,
            Status::Failed => counts.failed += 1,
            Status::Cancelled => counts.cancelled += 1,
            Status::Other(_) => {}
        }
        sweep.jobs.push(job);
    }
    Ok(sweeps.into_iter().map(|(_, s)| s).collect())
}

fn decode(row: JobRow) -> StoredJob {
    let spec = serde_json::from_str::<JobSpec>(&row.spec).map_err(|e| e.to_string());
    let result = row.result.map(|text| serde_json::from_str::<JobResult>(&text).map_err(|e| e.to_string()));
    StoredJob {
        id: row.id,
        // Seeds are u64 in specs; SQLite stores i64. A negative value cannot come from a
        // valid spec: keep the spec's own seed then.
        seed: u64::try_from(row.seed).ok().or_else(|| spec.as_ref().ok().map(|s| s.seed)).unwrap_or(0),
        status: Status::parse(&row.status),
        error: row.error,
        spec,
        result,
    }
}
