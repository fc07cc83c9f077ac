//! Attempts (runs of a job on a worker) and the metric points they streamed.

use crate::Db;
use crate::decode::get;
use crate::error::DbError;

/// How an attempt ended, as stored.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub enum AttemptOutcome {
    Done,
    Failed,
    /// Given back by its worker (SIGTERM).
    Released,
    /// Its lease ran out.
    Expired,
    /// Its worker disappeared or restarted.
    Lost,
    Cancelled,
    /// Another attempt's outcome was kept.
    Superseded,
    /// An outcome this release does not know (a database of a newer coordinator).
    Other(String),
}

impl AttemptOutcome {
    pub fn parse(text: &str) -> AttemptOutcome {
        match text {
            "done" => AttemptOutcome::Done,
            "failed" => AttemptOutcome::Failed,
            "released" => AttemptOutcome::Released,
            "expired" => AttemptOutcome::Expired,
            "lost" => AttemptOutcome::Lost,
            "cancelled" => AttemptOutcome::Cancelled,
            "superseded" => AttemptOutcome::Superseded,
            other => AttemptOutcome::Other(other.to_owned()),
        }
    }

    pub fn as_str(&self) -> &str {
        match self {
            AttemptOutcome::Done => "done",
            AttemptOutcome::Failed => "failed",
            AttemptOutcome::Released => "released",
            AttemptOutcome::Expired => "expired",
            AttemptOutcome::Lost => "lost",
            AttemptOutcome::Cancelled => "cancelled",
            AttemptOutcome::Superseded => "superseded",
            AttemptOutcome::Other(s) => s,
        }
    }
}

impl PartialEq<&str> for AttemptOutcome {
    fn eq(&self, other: &&str) -> bool {
        self.as_str() == *other
    }
}

impl std::fmt::Display for AttemptOutcome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// One attempt.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct AttemptRow {
    pub job_id: i64,
    pub attempt: i64,
    pub worker_id: String,
    /// `None` while it runs.
    pub outcome: Option<AttemptOutcome>,
    pub error: Option<String>,
    /// It continued from a checkpoint instead of epoch 0.
    pub resumed: Option<Resumed>,
}

/// One attempt of a job, with its times and its worker's host.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct AttemptDetail {
    pub attempt: i64,
    pub worker_id: String,
    /// `None` when the worker row is gone (never, with this release's writer).
    pub host: Option<String>,
    pub started_at: i64,
    /// The lease ends here unless renewed.
    pub deadline: i64,
    pub ended_at: Option<i64>,
    pub outcome: Option<AttemptOutcome>,
    pub error: Option<String>,
    /// It continued from a checkpoint instead of epoch 0.
    pub resumed: Option<Resumed>,
    /// Why a checkpoint it was handed was not used (it then trained from epoch 0).
    pub resume_note: Option<String>,
}

/// Where an attempt continued from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Resumed {
    /// The attempt that saved the checkpoint.
    pub from_attempt: i64,
    /// The epochs the checkpoint held: not trained again.
    pub epoch: i64,
}

impl Resumed {
    pub(crate) fn of(from_attempt: Option<i64>, epoch: Option<i64>) -> Option<Resumed> {
        Some(Resumed { from_attempt: from_attempt?, epoch: epoch.unwrap_or(0) })
    }
}

impl std::fmt::Display for Resumed {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "resumed at epoch {} from attempt {}", self.epoch, self.from_attempt)
    }
}

/// Metric points stored for one attempt.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MetricCount {
    pub job_id: i64,
    pub attempt: i64,
    pub points: i64,
}

/// One metric point.
#[derive(Debug, Clone, PartialEq)]
pub struct MetricPoint {
    pub step: i64,
    pub name: String,
    /// `None` for NaN (stored as NULL).
    pub value: Option<f64>,
}

fn outcome(text: Option<String>) -> Option<AttemptOutcome> {
    text.as_deref().map(AttemptOutcome::parse)
}

impl Db {
    /// The seconds the attempts of a sweep's jobs held a slot, times their threads (CPU
    /// seconds as the workers configured them), and how many attempts: what a sweep cost.
    pub async fn sweep_cpu_seconds(&self, sweep: &str) -> Result<(f64, i64), DbError> {
        let row = sqlx::query(
            "SELECT coalesce(sum((a.ended_at - a.started_at) * coalesce(r.threads, 1)), 0) / 1000.0, count(*)
             FROM attempts a JOIN jobs j ON j.id = a.job_id JOIN sweeps s ON s.id = j.sweep_id
             LEFT JOIN results r ON r.job_id = a.job_id
             WHERE s.name = ?1 AND a.ended_at IS NOT NULL",
        )
        .bind(sweep)
        .fetch_one(&self.pool)
        .await?;
        Ok((get(&row, 0)?, get(&row, 1)?))
    }

    /// Every attempt, by job and attempt number.
    pub async fn attempts(&self) -> Result<Vec<AttemptRow>, DbError> {
        let rows =
            sqlx::query("SELECT job_id, attempt, worker_id, outcome, error, resumed_from, resumed_epoch FROM attempts ORDER BY job_id, attempt")
                .fetch_all(&self.pool)
                .await?;
        rows.iter()
            .map(|r| {
                Ok(AttemptRow {
                    job_id: get(r, 0)?,
                    attempt: get(r, 1)?,
                    worker_id: get(r, 2)?,
                    outcome: outcome(get(r, 3)?),
                    error: get(r, 4)?,
                    resumed: Resumed::of(get(r, 5)?, get(r, 6)?),
                })
            })
            .collect()
    }

    /// The attempts of job `job`, by number, with their workers' hosts.
    pub async fn job_attempts(&self, job: i64) -> Result<Vec<AttemptDetail>, DbError> {
        let rows = sqlx::query(
            "SELECT a.attempt, a.worker_id, w.host, a.started_at, a.deadline, a.ended_at, a.outcome, a.error,
               a.resumed_from, a.resumed_epoch, a.resume_note
             FROM attempts a LEFT JOIN workers w ON w.id = a.worker_id WHERE a.job_id = ?1 ORDER BY a.attempt",
        )
        .bind(job)
        .fetch_all(&self.pool)
        .await?;
        rows.iter()
            .map(|a| {
                Ok(AttemptDetail {
                    attempt: get(a, 0)?,
                    worker_id: get(a, 1)?,
                    host: get(a, 2)?,
                    started_at: get(a, 3)?,
                    deadline: get(a, 4)?,
                    ended_at: get(a, 5)?,
                    outcome: outcome(get(a, 6)?),
                    error: get(a, 7)?,
                    resumed: Resumed::of(get(a, 8)?, get(a, 9)?),
                    resume_note: get(a, 10)?,
                })
            })
            .collect()
    }

    /// Metric points stored per attempt, by job and attempt.
    pub async fn metric_counts(&self) -> Result<Vec<MetricCount>, DbError> {
        let rows: Vec<(i64, i64, i64)> = sqlx::query_as(
            "SELECT job_id, attempt, count(*) FROM metrics GROUP BY job_id, attempt ORDER BY job_id, attempt",
        )
        .fetch_all(&self.pool)
        .await?;
        Ok(rows.into_iter().map(|(job_id, attempt, points)| MetricCount { job_id, attempt, points }).collect())
    }

    /// The metric points of attempt `attempt` of job `job` from step `from` on, by step and
    /// name, `limit` at most.
    pub async fn metric_points(
        &self,
        job: i64,
        attempt: i64,
        from: i64,
        limit: i64,
    ) -> Result<Vec<MetricPoint>, DbError> {
        let rows: Vec<(i64, String, Option<f64>)> = sqlx::query_as(
            "SELECT step, name, value FROM metrics WHERE job_id = ?1 AND attempt = ?2 AND step >= ?3
             ORDER BY step, name LIMIT ?4",
        )
        .bind(job)
        .bind(attempt)
        .bind(from)
        .bind(limit)
        .fetch_all(&self.pool)
        .await?;
        Ok(rows.into_iter().map(|(step, name, value)| MetricPoint { step, name, value }).collect())
    }
}
