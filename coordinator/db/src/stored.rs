//! Sweeps with all their jobs, specs and results, read in one transaction: what the figures
//! are drawn from. Relies on `sweeps(id, name, description, file_name, source)`, `jobs(id,
//! sweep_id, seed, status, error, spec)` and `results(job_id, result)` only; everything else is
//! derived from the stored sweep file and the JSON of each spec and result.

use std::collections::HashMap;

use dha_proto::{JobResult, JobSpec};
use sqlx::Connection;

use crate::decode::get;
use crate::error::DbError;
use crate::{Db, JobStatus};

/// One sweep and its jobs, decoded as far as they decode.
#[derive(Debug, Clone)]
pub struct StoredSweep {
    pub id: i64,
    pub name: String,
    pub description: Option<String>,
    pub file_name: String,
    /// The sweep TOML as launched.
    pub source: String,
    /// In job id order (the sweep's expansion order).
    pub jobs: Vec<StoredJob>,
}

/// One job of a [`StoredSweep`].
#[derive(Debug, Clone)]
pub struct StoredJob {
    pub id: i64,
    pub seed: u64,
    pub status: JobStatus,
    pub error: Option<String>,
    /// The spec, or why it does not decode.
    pub spec: Result<JobSpec, String>,
    /// The whole result when the job has one, or why it does not decode.
    pub result: Option<Result<JobResult, String>>,
}

impl Db {
    /// The sweep named `only` (every sweep when `None`) with its jobs and results, read in one
    /// read-only transaction; empty when no sweep has that name.
    pub async fn stored_sweeps(&self, only: Option<&str>) -> Result<Vec<StoredSweep>, DbError> {
        let mut conn = self.pool.acquire().await?;
        let mut tx = conn.begin().await?;
        let sweep_rows = sqlx::query(
            "SELECT id, name, description, file_name, source FROM sweeps WHERE ?1 IS NULL OR name = ?1 ORDER BY id",
        )
        .bind(only)
        .fetch_all(&mut *tx)
        .await?;
        let job_rows = sqlx::query(
            "SELECT j.id, j.sweep_id, j.seed, j.status, j.error, j.spec, r.result \
             FROM jobs j LEFT JOIN results r ON r.job_id = j.id \
             WHERE ?1 IS NULL OR j.sweep_id IN (SELECT id FROM sweeps WHERE name = ?1) ORDER BY j.id",
        )
        .bind(only)
        .fetch_all(&mut *tx)
        .await?;
        tx.commit().await?;

        let mut sweeps = Vec::with_capacity(sweep_rows.len());
        let mut index = HashMap::with_capacity(sweep_rows.len());
        for row in &sweep_rows {
            let id: i64 = get(row, 0)?;
            index.insert(id, sweeps.len());
            sweeps.push(StoredSweep {
                id,
                name: get(row, 1)?,
                description: get(row, 2)?,
                file_name: get(row, 3)?,
                source: get(row, 4)?,
                jobs: Vec::new(),
            });
        }
        for row in &job_rows {
            let Some(&at) = index.get(&get::<i64>(row, 1)?) else { continue };
            let spec = serde_json::from_str::<JobSpec>(&get::<String>(row, 5)?).map_err(|e| e.to_string());
            let result = get::<Option<String>>(row, 6)?
                .map(|text| serde_json::from_str::<JobResult>(&text).map_err(|e| e.to_string()));
            let stored_seed: i64 = get(row, 2)?;
            sweeps[at].jobs.push(StoredJob {
                id: get(row, 0)?,
                // Seeds are u64 in specs; SQLite stores i64. A negative value cannot come from a
                // valid spec: keep the spec's own seed then.
                seed: u64::try_from(stored_seed).ok().or_else(|| spec.as_ref().ok().map(|s| s.seed)).unwrap_or(0),
                status: JobStatus::parse(&get::<String>(row, 3)?),
                error: get(row, 4)?,
                spec,
                result,
            });
        }
        Ok(sweeps)
    }
}
