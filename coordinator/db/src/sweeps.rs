//! Sweeps: their status (the coordinator's status queryable, `dha run`'s progress), their
//! progress (the dashboard), their stored files, and rows per table.

use dha_proto::{JobCounts, ResumeCounts, StatusReply, SweepStatus, WorkerStatus};

use crate::decode::get;
use crate::error::DbError;
use crate::{Db, JobStatus};

/// Rows in each table, for checks.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct TableCounts {
    pub sweeps: i64,
    pub jobs: i64,
    pub attempts: i64,
    pub workers: i64,
    pub metrics: i64,
    pub results: i64,
}

/// Jobs of a sweep in one status.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StatusCount {
    pub status: JobStatus,
    pub jobs: i64,
    /// The latest `updated_at` of these jobs.
    pub last_update: Option<i64>,
}

/// A sweep's progress, as the dashboard shows it.
#[derive(Debug, Clone, PartialEq)]
pub struct SweepProgress {
    pub id: i64,
    pub name: String,
    pub description: Option<String>,
    pub created_at: i64,
    /// Jobs done at or after the `since` of the query.
    pub done_since: i64,
    /// Workers running one of its jobs now.
    pub workers: i64,
    /// Jobs per status (only the statuses that have jobs).
    pub counts: Vec<StatusCount>,
    /// The estimated seconds still to run of its queued and running jobs that have an
    /// estimate (`jobs.est_seconds`, less the time a running job has run, at least 0), and the
    /// queued or running jobs without one.
    pub estimated_left: f64,
    pub unestimated: i64,
}

/// A sweep's file as it was submitted.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SweepFile {
    pub name: String,
    pub file_name: String,
    /// The sweep TOML.
    pub source: String,
}

impl Db {
    /// Job counts per sweep (one sweep, or all in creation order) and every known worker.
    pub async fn status(&self, sweep: Option<&str>) -> Result<StatusReply, DbError> {
        let rows = sqlx::query(
            "SELECT s.name, j.status, count(j.id) FROM sweeps s
             LEFT JOIN jobs j ON j.sweep_id = s.id
             WHERE ?1 IS NULL OR s.name = ?1
             GROUP BY s.id, j.status ORDER BY s.id",
        )
        .bind(sweep)
        .fetch_all(&self.pool)
        .await?;
        let mut sweeps: Vec<SweepStatus> = Vec::new();
        for row in &rows {
            let name: String = get(row, 0)?;
            let status: Option<String> = get(row, 1)?;
            let n = get::<i64>(row, 2)?.max(0) as u64;
            if sweeps.last().is_none_or(|s| s.name != name) {
                sweeps.push(SweepStatus {
                    name,
                    counts: JobCounts::default(),
                    resumed: ResumeCounts::default(),
                    waiting: Vec::new(),
                });
            }
            let Some(last) = sweeps.last_mut() else { continue };
            let counts = &mut last.counts;
            match status.as_deref().map(JobStatus::parse) {
                Some(JobStatus::Queued) => counts.queued = n,
                Some(JobStatus::Running) => counts.running = n,
                Some(JobStatus::Done) => counts.done = n,
                Some(JobStatus::Failed) => counts.failed = n,
                Some(JobStatus::Cancelled) => counts.cancelled = n,
                Some(JobStatus::Paused) => counts.paused = n,
                Some(JobStatus::Pruned) => counts.pruned = n,
                Some(JobStatus::Other(_)) | None => {}
            }
        }
        if let Some(name) = sweep
            && sweeps.is_empty()
        {
            return Err(DbError::UnknownSweep(name.to_owned()));
        }
        let resumed: Vec<(String, i64, i64)> = sqlx::query_as(
            "SELECT s.name, count(*), coalesce(sum(a.resumed_epoch), 0) FROM attempts a
             JOIN jobs j ON j.id = a.job_id JOIN sweeps s ON s.id = j.sweep_id
             WHERE a.resumed_from IS NOT NULL AND (?1 IS NULL OR s.name = ?1) GROUP BY s.id",
        )
        .bind(sweep)
        .fetch_all(&self.pool)
        .await?;
        for (name, attempts, epochs) in resumed {
            if let Some(s) = sweeps.iter_mut().find(|s| s.name == name) {
                s.resumed = ResumeCounts { attempts: attempts.max(0) as u64, epochs_saved: epochs.max(0) as u64 };
            }
        }
        let workers: Vec<WorkerStatus> = self
            .workers()
            .await?
            .into_iter()
            .map(|w| {
                let number = |what: &str, v: i64| {
                    u32::try_from(v).map_err(|_| DbError::Decode(format!("worker `{}` has {v} {what}", w.id)))
                };
                Ok(WorkerStatus {
                    slots: number("slots", w.slots)?,
                    running: number("running attempts", w.running)?,
                    completed: w.completed.max(0) as u64,
                    alive: w.alive,
                    worker_id: w.id,
                    host: w.host,
                    capabilities: w.capabilities,
                })
            })
            .collect::<Result<_, DbError>>()?;
        self.waiting(sweep, &mut sweeps, &workers).await?;
        Ok(StatusReply { sweeps, workers, models: self.model_store().await? })
    }

    /// Fills in what the queued jobs of `sweeps` wait for: the requirements no alive worker
    /// meets (`dha_proto::caps::waiting_reason`), and the jobs every alive worker gave back as
    /// unfit.
    async fn waiting(&self, sweep: Option<&str>, sweeps: &mut [SweepStatus], workers: &[WorkerStatus]) -> Result<(), DbError> {
        if sweeps.iter().all(|s| s.counts.queued == 0) {
            return Ok(());
        }
        let alive: Vec<(&str, &dha_proto::Capabilities)> =
            workers.iter().filter(|w| w.alive).filter_map(|w| Some((w.worker_id.as_str(), w.capabilities.as_ref()?))).collect();
        let caps: Vec<&dha_proto::Capabilities> = alive.iter().map(|(_, c)| *c).collect();
        if caps.is_empty() {
            // Nothing attached: every queued job waits for a worker.
            for s in sweeps.iter_mut().filter(|s| s.counts.queued > 0) {
                // The oldest queued job, found from the front of the (status, id) index.
                let first: Option<i64> = sqlx::query_scalar(
                    "SELECT j.id FROM jobs j INDEXED BY jobs_by_status JOIN sweeps s ON s.id = j.sweep_id
                     WHERE j.status = 'queued' AND s.name = ?1 ORDER BY j.id LIMIT 1",
                )
                .bind(&s.name)
                .fetch_optional(&self.pool)
                .await?;
                if let Some(first_job) = first {
                    let jobs = s.counts.queued;
                    s.waiting.push(dha_proto::Waiting { jobs, first_job, reason: "no worker attached".to_owned() });
                }
            }
            return Ok(());
        }
        // Only jobs some attached worker cannot run may wait: those needing bf16 when a worker
        // lacks it, more memory than the smallest worker allows, or a dataset not every worker
        // has. Each kind is read through its index; a homogeneous cluster reads nothing.
        let all_bf16 = caps.iter().all(|c| c.bf16.is_some());
        let smallest = caps.iter().map(|c| c.max_memory).min().unwrap_or(0).min(i64::MAX as u64) as i64;
        let common: Vec<&String> =
            caps[0].datasets.iter().filter(|d| caps.iter().all(|c| c.datasets.contains(d))).collect();
        let common = serde_json::to_string(&common).unwrap_or_else(|_| "[]".to_owned());
        // The three kinds, each excluding the ones before (so no job is counted twice), each
        // read through its own index (the planner, left alone, scans every queued job).
        const SELECT: [&str; 3] = [
            "SELECT s.name, j.needs_bf16, COALESCE(j.mem_bytes, 0), j.dataset, count(*), min(j.id) FROM jobs j INDEXED BY jobs_queued_by_bf16
             JOIN sweeps s ON s.id = j.sweep_id WHERE j.status = 'queued' AND (?1 IS NULL OR s.name = ?1)
               AND j.needs_bf16 = 1 AND ?2 = 0
             GROUP BY s.id, j.needs_bf16, j.mem_bytes, j.dataset",
            "SELECT s.name, j.needs_bf16, COALESCE(j.mem_bytes, 0), j.dataset, count(*), min(j.id) FROM jobs j INDEXED BY jobs_queued_by_memory
             JOIN sweeps s ON s.id = j.sweep_id WHERE j.status = 'queued' AND (?1 IS NULL OR s.name = ?1)
               AND j.mem_bytes > ?3 AND NOT (j.needs_bf16 = 1 AND ?2 = 0)
             GROUP BY s.id, j.needs_bf16, j.mem_bytes, j.dataset",
            "SELECT s.name, j.needs_bf16, COALESCE(j.mem_bytes, 0), j.dataset, count(*), min(j.id) FROM jobs j INDEXED BY jobs_queued_by_dataset
             JOIN sweeps s ON s.id = j.sweep_id WHERE j.status = 'queued' AND (?1 IS NULL OR s.name = ?1)
               AND j.dataset IS NOT NULL AND j.dataset NOT IN (SELECT value FROM json_each(?4))
               AND NOT (j.needs_bf16 = 1 AND ?2 = 0) AND NOT (COALESCE(j.mem_bytes, 0) > ?3)
             GROUP BY s.id, j.needs_bf16, j.mem_bytes, j.dataset",
        ];
        let mut groups = Vec::new();
        for sql in SELECT {
            let rows =
                sqlx::query(sql).bind(sweep).bind(all_bf16).bind(smallest).bind(&common).fetch_all(&self.pool).await?;
            groups.extend(rows);
        }

        for row in &groups {
            let name: String = get(row, 0)?;
            let needs = dha_proto::Requirements {
                bf16: get::<i64>(row, 1)? == 1,
                memory: dha_proto::memory::MemoryEstimate { bytes: get::<i64>(row, 2)?.max(0) as u64, ..Default::default() },
                dataset: get(row, 3)?,
            };
            let Some(reason) = dha_proto::caps::waiting_reason(&needs, &caps) else { continue };
            if let Some(s) = sweeps.iter_mut().find(|s| s.name == name) {
                let (jobs, first_job) = (get::<i64>(row, 4)?.max(0) as u64, get::<i64>(row, 5)?);
                match s.waiting.iter_mut().find(|w| w.reason == reason) {
                    Some(w) => {
                        w.jobs += jobs;
                        w.first_job = w.first_job.min(first_job);
                    }
                    None => s.waiting.push(dha_proto::Waiting { jobs, first_job, reason }),
                }
            }
        }
        // Jobs some worker gave back: waiting when every alive worker did, or cannot run them.
        let unfit = sqlx::query(
            "SELECT s.name, j.id, a.worker_id, a.unfit FROM attempts a JOIN jobs j ON j.id = a.job_id
             JOIN sweeps s ON s.id = j.sweep_id
             WHERE a.unfit IS NOT NULL AND j.status = 'queued' AND (?1 IS NULL OR s.name = ?1)
             ORDER BY j.id, a.attempt",
        )
        .bind(sweep)
        .fetch_all(&self.pool)
        .await?;
        // (sweep, job, [(worker, why)]) in job order.
        type GaveBack = (String, i64, Vec<(String, String)>);
        let mut by_job: Vec<GaveBack> = Vec::new();
        for row in &unfit {
            let (name, job): (String, i64) = (get(row, 0)?, get(row, 1)?);
            let entry = (get::<String>(row, 2)?, get::<String>(row, 3)?);
            match by_job.last_mut() {
                Some((_, j, list)) if *j == job => list.push(entry),
                _ => by_job.push((name, job, vec![entry])),
            }
        }
        for (name, job, gave_back) in by_job {
            if !alive.iter().all(|(id, _)| gave_back.iter().any(|(w, _)| w == id)) {
                continue;
            }
            let Some(s) = sweeps.iter_mut().find(|s| s.name == name) else { continue };
            let last = gave_back.last().map(|(w, why)| format!("`{w}`: {why}")).unwrap_or_default();
            let reason = format!("every attached worker gave it back as unfit (last {last})");
            match s.waiting.iter_mut().find(|w| w.reason == reason) {
                Some(w) => {
                    w.jobs += 1;
                    w.first_job = w.first_job.min(job);
                }
                None => s.waiting.push(dha_proto::Waiting { jobs: 1, first_job: job, reason }),
            }
        }
        Ok(())
    }

    /// Rows in each table.
    pub async fn table_counts(&self) -> Result<TableCounts, DbError> {
        let row = sqlx::query(
            "SELECT (SELECT count(*) FROM sweeps), (SELECT count(*) FROM jobs),
               (SELECT count(*) FROM attempts), (SELECT count(*) FROM workers),
               (SELECT count(*) FROM metrics), (SELECT count(*) FROM results)",
        )
        .fetch_one(&self.pool)
        .await?;
        Ok(TableCounts {
            sweeps: get(&row, 0)?,
            jobs: get(&row, 1)?,
            attempts: get(&row, 2)?,
            workers: get(&row, 3)?,
            metrics: get(&row, 4)?,
            results: get(&row, 5)?,
        })
    }

    /// Every sweep's id, in creation order.
    pub async fn sweep_ids(&self) -> Result<Vec<i64>, DbError> {
        Ok(sqlx::query_scalar("SELECT id FROM sweeps ORDER BY id").fetch_all(&self.pool).await?)
    }

    /// Sweep `id`'s progress, counting the jobs done at or after `since` (unix milliseconds);
    /// `None` when there is no such sweep.
    /// Sweep `id`'s progress at unix milliseconds `now`, with the jobs done since `since`.
    pub async fn sweep_progress(&self, id: i64, since: i64, now: i64) -> Result<Option<SweepProgress>, DbError> {
        let Some(row) = sqlx::query(
            "SELECT s.id, s.name, s.description, s.created_at,
               (SELECT count(*) FROM jobs j WHERE j.sweep_id = s.id AND j.status = 'done' AND j.updated_at >= ?2),
               (SELECT count(DISTINCT a.worker_id) FROM attempts a JOIN jobs j ON j.id = a.job_id
                  WHERE a.outcome IS NULL AND j.sweep_id = s.id)
             FROM sweeps s WHERE s.id = ?1",
        )
        .bind(id)
        .bind(since)
        .fetch_optional(&self.pool)
        .await?
        else {
            return Ok(None);
        };
        let groups =
            sqlx::query("SELECT status, count(*), max(updated_at) FROM jobs WHERE sweep_id = ?1 GROUP BY status")
                .bind(id)
                .fetch_all(&self.pool)
                .await?;
        let counts = groups
            .iter()
            .map(|g| {
                Ok(StatusCount {
                    status: JobStatus::parse(&get::<String>(g, 0)?),
                    jobs: get(g, 1)?,
                    last_update: get(g, 2)?,
                })
            })
            .collect::<Result<_, DbError>>()?;
        let left = sqlx::query(
            "SELECT coalesce(sum(CASE WHEN j.status = 'queued' THEN j.est_seconds
                                 ELSE max(0.0, j.est_seconds - (?2 - coalesce(a.started_at, ?2)) / 1000.0) END), 0.0),
               count(*) - count(j.est_seconds)
             FROM jobs j INDEXED BY jobs_by_sweep
             LEFT JOIN attempts a ON a.job_id = j.id AND a.attempt = j.attempts AND a.outcome IS NULL
             WHERE j.sweep_id = ?1 AND j.status IN ('queued', 'running')",
        )
        .bind(id)
        .bind(now)
        .fetch_one(&self.pool)
        .await?;
        Ok(Some(SweepProgress {
            id: get(&row, 0)?,
            name: get(&row, 1)?,
            description: get(&row, 2)?,
            created_at: get(&row, 3)?,
            done_since: get(&row, 4)?,
            workers: get(&row, 5)?,
            counts,
            estimated_left: get(&left, 0)?,
            unestimated: get(&left, 1)?,
        }))
    }

    /// Sweep `id`'s name and file; `None` when there is no such sweep.
    pub async fn sweep_file(&self, id: i64) -> Result<Option<SweepFile>, DbError> {
        let row = sqlx::query("SELECT name, file_name, source FROM sweeps WHERE id = ?1")
            .bind(id)
            .fetch_optional(&self.pool)
            .await?;
        row.map(|r| Ok(SweepFile { name: get(&r, 0)?, file_name: get(&r, 1)?, source: get(&r, 2)? })).transpose()
    }
}
