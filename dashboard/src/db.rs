//! The dashboard's answers: the read layer's typed rows ([`dha_db`]) as the JSON documents of
//! the API. Every query is the read layer's: read-only, every request value bound, column names
//! only from [`dha_proto::params::PARAMS`] and the job columns it allows.

use std::collections::HashMap;
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use dha_db::schema::METRICS;
use dha_db::{DbError, JobPageQuery, JobStatus, OpenOptions};
use dha_proto::Sweep;
use dha_proto::params::lookup;
use serde_json::{Map, Value, json};
use sqlx::sqlite::SqlitePool;

use crate::ApiError;

/// Window over which the recent rate of completed jobs is measured.
const RATE_WINDOW_MS: i64 = 60_000;
/// Most jobs one page of a sweep's table holds.
pub const MAX_PAGE: i64 = 1000;
/// Most metric points one answer holds.
const MAX_POINTS: i64 = 200_000;

/// A read-only pool on a results database, and what the dashboard remembers of its sweeps.
#[derive(Debug, Clone)]
pub struct Db {
    db: dha_db::Db,
    /// Varied columns and metric per sweep source text: parsing a big sweep file takes long.
    columns: Arc<Mutex<HashMap<String, Columns>>>,
}

type Columns = (Vec<String>, &'static str);

pub fn now_ms() -> i64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_millis() as i64)
}

impl From<DbError> for ApiError {
    fn from(e: DbError) -> Self {
        match e {
            DbError::Filter(f) => ApiError::BadRequest(f.to_string()),
            other => ApiError::Database(other.to_string()),
        }
    }
}

impl Db {
    /// Opens `path` read-only. Fails when it is missing, not a dha results database, or of
    /// another schema version than this release's.
    pub async fn open(path: &Path) -> Result<Db, dha_db::DbError> {
        let options = OpenOptions { busy_timeout: Duration::from_secs(5), ..OpenOptions::default() };
        let db = dha_db::Db::open_with(path, &options).await?;
        Ok(Db { db, columns: Arc::default() })
    }

    pub fn path(&self) -> &Path {
        self.db.path()
    }

    /// The read layer's pool: the figures are drawn from it too.
    pub fn read(&self) -> &dha_db::Db {
        &self.db
    }

    /// The pool, for tests that check it cannot write.
    pub fn pool(&self) -> &SqlitePool {
        self.db.pool()
    }

    /// Every sweep with its progress, and the workers alive.
    pub async fn sweeps(&self) -> Result<Value, ApiError> {
        let now = now_ms();
        let ids = self.db.sweep_ids().await?;
        let mut sweeps = Vec::with_capacity(ids.len());
        for id in ids {
            // A sweep is never deleted: one listed a moment ago is still there.
            if let Some(progress) = self.sweep_progress(id, now).await? {
                sweeps.push(progress);
            }
        }
        let alive = self.db.workers_alive().await?;
        Ok(json!({ "now": now, "workers_alive": alive, "sweeps": sweeps }))
    }

    /// One sweep's progress: counts by status, rate, elapsed time, estimate of time left (and
    /// what it is from: `estimate` or `rate`).
    async fn sweep_progress(&self, id: i64, now: i64) -> Result<Option<Value>, ApiError> {
        let Some(p) = self.db.sweep_progress(id, now - RATE_WINDOW_MS, now).await? else {
            return Ok(None);
        };
        let mut counts = Map::new();
        for s in &JobStatus::KNOWN {
            counts.insert(s.as_str().into(), json!(0));
        }
        let (mut total, mut last_update, mut done) = (0i64, p.created_at, 0i64);
        for c in &p.counts {
            total += c.jobs;
            last_update = last_update.max(c.last_update.unwrap_or(p.created_at));
            if c.status == JobStatus::Done {
                done = c.jobs;
            }
            counts.insert(c.status.as_str().to_owned(), json!(c.jobs));
        }
        counts.insert("total".into(), json!(total));
        let pending = ["queued", "running", "paused"].iter().map(|s| counts[*s].as_i64().unwrap_or(0)).sum::<i64>();
        let end = if pending > 0 { now } else { last_update };
        let elapsed_ms = (end - p.created_at).max(0);
        // While jobs are pending: the rate of the last minute (or of the whole run when it is
        // younger); once finished: the whole run's.
        let rate = if pending > 0 {
            let window = elapsed_ms.clamp(1, RATE_WINDOW_MS);
            p.done_since as f64 / (window as f64 / 1000.0)
        } else if elapsed_ms > 0 {
            done as f64 / (elapsed_ms as f64 / 1000.0)
        } else {
            0.0
        };
        // Time left: the estimates of the jobs not finished (`dha estimate`, sent with the sweep)
        // spread over the jobs running now, when every such job has one; else the rate of the
        // last minute.
        let running = counts["running"].as_i64().unwrap_or(0);
        let (eta, eta_from) = if pending > 0 && p.unestimated == 0 {
            (Some(p.estimated_left / running.max(1) as f64), Some("estimate"))
        } else if pending > 0 && rate > 0.0 {
            (Some(pending as f64 / rate), Some("rate"))
        } else {
            (None, None)
        };
        Ok(Some(json!({
            "id": id,
            "name": p.name,
            "description": p.description,
            "created_at": p.created_at,
            "last_update": last_update,
            "counts": counts,
            "jobs_per_second": rate,
            "elapsed_seconds": elapsed_ms as f64 / 1000.0,
            "eta_seconds": eta,
            "eta_from": eta_from,
            "workers": p.workers,
        })))
    }

    /// One sweep: its progress, its file, the parameters it varies (as columns) and its metric.
    pub async fn sweep(&self, id: i64) -> Result<Value, ApiError> {
        let mut progress = self.sweep_progress(id, now_ms()).await?.ok_or_else(|| ApiError::not_found("sweep", id))?;
        let file = self.db.sweep_file(id).await?.ok_or_else(|| ApiError::not_found("sweep", id))?;
        let (varied, metric) = self.sweep_columns(&file.file_name, &file.source).await;
        progress["file_name"] = json!(file.file_name);
        progress["source"] = json!(file.source);
        progress["varied"] = json!(varied);
        progress["metric"] = json!(metric);
        // Queued jobs no attached worker can run, and why (as `dha status` says).
        let status = self.db.status(Some(&file.name)).await?;
        progress["waiting"] = json!(
            status
                .sweeps
                .first()
                .map(|s| s
                    .waiting
                    .iter()
                    .map(|w| json!({
                        "jobs": w.jobs, "first_job": w.first_job, "reason": w.reason,
                    }))
                    .collect::<Vec<_>>())
                .unwrap_or_default()
        );
        Ok(progress)
    }

    /// The name of sweep `id`, or 404.
    pub async fn sweep_name(&self, id: i64) -> Result<String, ApiError> {
        Ok(self.db.sweep_file(id).await?.ok_or_else(|| ApiError::not_found("sweep", id))?.name)
    }

    /// One page of a sweep's jobs, filtered and sorted.
    pub async fn sweep_jobs(&self, id: i64, query: &JobQuery) -> Result<Value, ApiError> {
        let file = self.db.sweep_file(id).await?.ok_or_else(|| ApiError::not_found("sweep", id))?;
        let (varied, metric) = self.sweep_columns(&file.file_name, &file.source).await;
        let page = JobPageQuery {
            status: query.status.clone(),
            filters: query.filters.clone(),
            sort: match query.sort.as_deref() {
                None => dha_db::Sort::Id,
                Some("metric") => dha_db::Sort::Metric,
                Some(key) => dha_db::Sort::Key(key.to_owned()),
            },
            descending: query.descending,
            offset: query.offset,
            limit: query.limit,
            columns: varied.clone(),
            metric: metric.to_owned(),
        };
        let page = self.db.job_page(id, &page).await?;
        let jobs: Vec<Value> = page
            .rows
            .into_iter()
            .map(|row| {
                let params: Map<String, Value> = row.params.into_iter().map(|(c, v)| (c.to_owned(), v)).collect();
                json!({
                    "id": row.id,
                    "seed": row.seed,
                    "status": row.status.as_str(),
                    "attempts": row.attempts,
                    "error": row.error,
                    "metric": row.metric,
                    "worker_id": row.worker_id,
                    "params": params,
                })
            })
            .collect();
        Ok(json!({
            "sweep": id, "metric": metric, "columns": varied, "matching": page.matching,
            "offset": query.offset, "limit": query.limit, "jobs": jobs,
        }))
    }

    /// One job: spec, attempts, result.
    pub async fn job(&self, id: i64) -> Result<Value, ApiError> {
        let job = self.db.job(id).await?.ok_or_else(|| ApiError::not_found("job", id))?;
        let attempts: Vec<Value> = self
            .db
            .job_attempts(id)
            .await?
            .into_iter()
            .map(|a| {
                json!({
                    "attempt": a.attempt,
                    "worker_id": a.worker_id,
                    "host": a.host,
                    "started_at": a.started_at,
                    "deadline": a.deadline,
                    "ended_at": a.ended_at,
                    "outcome": a.outcome.as_ref().map(|o| o.as_str()),
                    "error": a.error,
                    // It continued from a checkpoint: the attempt that saved it and its epochs.
                    "resumed": a.resumed.map(|r| json!({ "from_attempt": r.from_attempt, "epoch": r.epoch })),
                    "resume_note": a.resume_note,
                })
            })
            .collect();
        // A search's trial: the rungs it stopped at and what was decided there.
        let rungs: Vec<Value> = self
            .db
            .rungs(id)
            .await?
            .into_iter()
            .map(|r| {
                json!({
                    "rung": r.rung, "checks": r.checks, "epoch": r.epoch, "attempt": r.attempt,
                    "value": r.value, "decision": r.decision, "basis": r.basis, "decided_at": r.decided_at,
                })
            })
            .collect();
        Ok(json!({
            "rungs": rungs,
            "id": job.id,
            "sweep": { "id": job.sweep_id, "name": job.sweep },
            "status": job.status.as_str(),
            "seed": job.seed,
            "config_hash": job.config_hash,
            "attempt_count": job.attempts,
            "error": job.error,
            "spec": job.spec.value(),
            "created_at": job.created_at,
            "updated_at": job.updated_at,
            "result": job.result.as_ref().and_then(|r| r.value()),
            "result_attempt": job.result_attempt,
            // The attempt whose curves are shown: the one that delivered the result, else the latest.
            "metrics_attempt": job.result_attempt.unwrap_or(job.attempts),
            "attempts": attempts,
            // The model the result was computed with (GET /api/jobs/ID/model), when it has one.
            "model": job.model.as_ref().map(|m| json!({ "sha256": m.sha256, "size": m.size })),
            "spectral_radius": job.spectral_radius,
            "unstable": job.spectral_radius.is_some_and(|r| r > 1.0 + 1e-6),
            // Where the result was computed (null: a result of an older release).
            "provenance": job.provenance.as_ref().map(|p| json!({
                "host": p.host, "release": p.release, "isa": p.isa, "threads": p.threads,
            })),
        }))
    }

    /// The model file of a job's result: its SHA-256 and bytes, or 404 saying why there is none.
    pub async fn job_model(&self, id: i64) -> Result<(String, Vec<u8>), ApiError> {
        match self.db.job_model(id).await? {
            Ok(found) => Ok(found),
            Err(dha_db::NoModel::NoJob(_)) => Err(ApiError::not_found("job", id)),
            Err(why) => Err(ApiError::NotFound(why.to_string())),
        }
    }

    /// A job's metric points of one attempt (default: the result's, else the latest) from
    /// step `from` on, grouped by name.
    pub async fn metrics(&self, id: i64, attempt: Option<i64>, from: i64) -> Result<Value, ApiError> {
        let shown = self.db.metrics_attempt(id).await?.ok_or_else(|| ApiError::not_found("job", id))?;
        let attempt = attempt.unwrap_or(shown);
        let points = self.db.metric_points(id, attempt, from, MAX_POINTS).await?;
        let truncated = points.len() as i64 == MAX_POINTS;
        let mut series: Map<String, Value> = Map::new();
        let mut last_step = Value::Null;
        for p in points {
            last_step = json!(p.step);
            let entry = series.entry(p.name).or_insert_with(|| json!([]));
            if let Some(list) = entry.as_array_mut() {
                list.push(json!([p.step, p.value]));
            }
        }
        Ok(json!({
            "job": id, "attempt": attempt, "from": from, "last_step": last_step,
            "truncated": truncated, "series": series,
        }))
    }

    /// Every known worker.
    pub async fn workers(&self) -> Result<Value, ApiError> {
        let workers: Vec<Value> = self
            .db
            .workers()
            .await?
            .into_iter()
            .map(|w| {
                json!({
                    "id": w.id,
                    "host": w.host,
                    "pid": w.pid,
                    "slots": w.slots,
                    "release": w.release,
                    "first_seen": w.first_seen,
                    "last_seen": w.last_seen,
                    "alive": w.alive,
                    "running": w.running,
                    "completed": w.completed,
                })
            })
            .collect();
        Ok(json!({ "now": now_ms(), "workers": workers }))
    }
}

/// What a request for a sweep's jobs asks for.
#[derive(Debug, Clone, Default)]
pub struct JobQuery {
    pub status: Option<JobStatus>,
    /// `(column or parameter name, value)`, all of which must match.
    pub filters: Vec<(String, String)>,
    /// A column, a parameter or `metric`; by id when absent.
    pub sort: Option<String>,
    pub descending: bool,
    pub offset: i64,
    pub limit: i64,
}

impl Db {
    /// The columns of the parameters a sweep file varies, and the metric it plots.
    async fn sweep_columns(&self, file_name: &str, source: &str) -> Columns {
        if let Some(c) = self.columns.lock().expect("not poisoned").get(source) {
            return c.clone();
        }
        let c = parse_columns(file_name, source).await;
        self.columns.lock().expect("not poisoned").insert(source.to_owned(), c.clone());
        c
    }
}

async fn parse_columns(file_name: &str, source: &str) -> Columns {
    let (file_name, source) = (file_name.to_owned(), source.to_owned());
    // Parsing expands every job of the sweep: CPU work, off the async threads.
    let parsed = tokio::task::spawn_blocking(move || Sweep::parse(&file_name, &source).ok()).await.ok().flatten();
    let Some(sweep) = parsed else {
        return (Vec::new(), METRICS[0]);
    };
    let columns = sweep.varied.iter().filter_map(|p| lookup(p)).map(|p| p.column.to_owned()).collect();
    let metric = METRICS.iter().copied().find(|m| sweep.plot.metric.as_deref() == Some(*m)).unwrap_or(METRICS[0]);
    (columns, metric)
}
