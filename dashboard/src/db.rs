//! The dashboard's queries: read-only, every request parameter bound, column names only from
//! the fixed lists of [`dha_proto::params::PARAMS`] and [`JOB_COLUMNS`].

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use dha_proto::Sweep;
use dha_proto::params::{PARAMS, SqlType, lookup};
use serde_json::{Map, Value, json};
use sqlx::sqlite::{SqliteConnectOptions, SqlitePool, SqlitePoolOptions, SqliteRow};
use sqlx::{QueryBuilder, Row, Sqlite};

use crate::ApiError;

/// Window over which the recent rate of completed jobs is measured.
const RATE_WINDOW_MS: i64 = 60_000;
/// Most jobs one page of a sweep's table holds.
pub const MAX_PAGE: i64 = 1000;
/// Most metric points one answer holds.
const MAX_POINTS: i64 = 200_000;

/// Job columns that are not parameters: sortable and filterable like the parameters.
const JOB_COLUMNS: [(&str, SqlType); 4] =
    [("id", SqlType::Integer), ("seed", SqlType::Integer), ("status", SqlType::Text), ("attempts", SqlType::Integer)];

/// Result columns a sweep's table can show as its metric (`plot.metric`).
const METRICS: [&str; 2] = ["state_pred_loss", "mse"];

/// A read-only pool on a results database.
#[derive(Debug, Clone)]
pub struct Db {
    pool: SqlitePool,
    path: PathBuf,
    /// Varied columns and metric per sweep source text: parsing a big sweep file takes long.
    columns: Arc<Mutex<HashMap<String, Columns>>>,
}

type Columns = (Vec<String>, &'static str);

pub fn now_ms() -> i64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_millis() as i64)
}

impl Db {
    /// Opens `path` read-only. Fails when it is missing or not a dha results database.
    pub async fn open(path: &Path) -> anyhow::Result<Db> {
        if !path.is_file() {
            anyhow::bail!(
                "no results database at {}; start a sweep with `dha run SWEEP --db {}` (or `dha coordinator --db {}`) first",
                path.display(),
                path.display(),
                path.display()
            );
        }
        let options = SqliteConnectOptions::new().filename(path).read_only(true).busy_timeout(Duration::from_secs(5));
        let pool = SqlitePoolOptions::new()
            .max_connections(4)
            .min_connections(0)
            .connect_with(options)
            .await
            .map_err(|e| anyhow::anyhow!("cannot open the results database {}: {e}", path.display()))?;
        let migrated: Option<i64> =
            sqlx::query_scalar("SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = 'jobs'")
                .fetch_optional(&pool)
                .await
                .map_err(|e| anyhow::anyhow!("cannot read the results database {}: {e}", path.display()))?;
        if migrated.is_none() {
            anyhow::bail!("{} is not a dha results database (it has no jobs table)", path.display());
        }
        Ok(Db { pool, path: path.to_owned(), columns: Arc::default() })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The pool, for tests that check it cannot write.
    pub fn pool(&self) -> &SqlitePool {
        &self.pool
    }

    /// Every sweep with its progress, and the workers alive.
    pub async fn sweeps(&self) -> Result<Value, ApiError> {
        let now = now_ms();
        let ids: Vec<i64> = sqlx::query_scalar("SELECT id FROM sweeps ORDER BY id").fetch_all(&self.pool).await?;
        let mut sweeps = Vec::with_capacity(ids.len());
        for id in ids {
            sweeps.push(self.sweep_progress(id, now).await?.expect("listed above"));
        }
        let alive: i64 =
            sqlx::query_scalar("SELECT count(*) FROM workers WHERE alive = 1").fetch_one(&self.pool).await?;
        Ok(json!({ "now": now, "workers_alive": alive, "sweeps": sweeps }))
    }

    /// One sweep's progress: counts by status, rate, elapsed time, estimate of time left.
    async fn sweep_progress(&self, id: i64, now: i64) -> Result<Option<Value>, ApiError> {
        let Some(row) = sqlx::query(
            "SELECT s.id, s.name, s.description, s.created_at,
               (SELECT count(*) FROM jobs j WHERE j.sweep_id = s.id AND j.status = 'done' AND j.updated_at >= ?2),
               (SELECT count(DISTINCT a.worker_id) FROM attempts a JOIN jobs j ON j.id = a.job_id
                  WHERE a.outcome IS NULL AND j.sweep_id = s.id)
             FROM sweeps s WHERE s.id = ?1",
        )
        .bind(id)
        .bind(now - RATE_WINDOW_MS)
        .fetch_optional(&self.pool)
        .await?
        else {
            return Ok(None);
        };
        let created_at: i64 = row.get(3);
        let recent: i64 = row.get(4);
        let workers: i64 = row.get(5);
        let groups =
            sqlx::query("SELECT status, count(*), max(updated_at) FROM jobs WHERE sweep_id = ?1 GROUP BY status")
                .bind(id)
                .fetch_all(&self.pool)
                .await?;
        let mut counts = Map::new();
        for s in ["queued", "running", "done", "failed", "cancelled"] {
            counts.insert(s.into(), json!(0));
        }
        let (mut total, mut last_update, mut done) = (0i64, created_at, 0i64);
        for g in groups {
            let status: String = g.get(0);
            let n: i64 = g.get(1);
            let last: Option<i64> = g.get(2);
            total += n;
            last_update = last_update.max(last.unwrap_or(created_at));
            if status == "done" {
                done = n;
            }
            counts.insert(status, json!(n));
        }
        counts.insert("total".into(), json!(total));
        let pending = counts["queued"].as_i64().unwrap_or(0) + counts["running"].as_i64().unwrap_or(0);
        let end = if pending > 0 { now } else { last_update };
        let elapsed_ms = (end - created_at).max(0);
        // While jobs are pending: the rate of the last minute (or of the whole run when it is
        // younger); once finished: the whole run's.
        let rate = if pending > 0 {
            let window = elapsed_ms.clamp(1, RATE_WINDOW_MS);
            recent as f64 / (window as f64 / 1000.0)
        } else if elapsed_ms > 0 {
            done as f64 / (elapsed_ms as f64 / 1000.0)
        } else {
            0.0
        };
        let eta = (pending > 0 && rate > 0.0).then(|| pending as f64 / rate);
        Ok(Some(json!({
            "id": id,
            "name": row.get::<String, _>(1),
            "description": row.get::<Option<String>, _>(2),
            "created_at": created_at,
            "last_update": last_update,
            "counts": counts,
            "jobs_per_second": rate,
            "elapsed_seconds": elapsed_ms as f64 / 1000.0,
            "eta_seconds": eta,
            "workers": workers,
        })))
    }

    /// One sweep: its progress, its file, the parameters it varies (as columns) and its metric.
    pub async fn sweep(&self, id: i64) -> Result<Value, ApiError> {
        let mut progress = self.sweep_progress(id, now_ms()).await?.ok_or_else(|| ApiError::not_found("sweep", id))?;
        let (file_name, source): (String, String) =
            sqlx::query_as("SELECT file_name, source FROM sweeps WHERE id = ?1").bind(id).fetch_one(&self.pool).await?;
        let (varied, metric) = self.sweep_columns(&file_name, &source).await;
        progress["file_name"] = json!(file_name);
        progress["source"] = json!(source);
        progress["varied"] = json!(varied);
        progress["metric"] = json!(metric);
        Ok(progress)
    }

    /// The name of sweep `id`, or 404.
    pub async fn sweep_name(&self, id: i64) -> Result<String, ApiError> {
        sqlx::query_scalar("SELECT name FROM sweeps WHERE id = ?1")
            .bind(id)
            .fetch_optional(&self.pool)
            .await?
            .ok_or_else(|| ApiError::not_found("sweep", id))
    }

    /// One page of a sweep's jobs, filtered and sorted.
    pub async fn sweep_jobs(&self, id: i64, query: &JobQuery) -> Result<Value, ApiError> {
        let (file_name, source): (String, String) =
            sqlx::query_as("SELECT file_name, source FROM sweeps WHERE id = ?1")
                .bind(id)
                .fetch_optional(&self.pool)
                .await?
                .ok_or_else(|| ApiError::not_found("sweep", id))?;
        let (varied, metric) = self.sweep_columns(&file_name, &source).await;
        let filters = query.filters.iter().map(|(k, v)| resolve_filter(k, v)).collect::<Result<Vec<_>, _>>()?;
        let sort = match query.sort.as_deref() {
            None => "j.id".to_owned(),
            Some("metric") => format!("r.{metric}"),
            Some(key) => format!("j.{}", column(key).ok_or_else(|| unknown_column(key))?.0),
        };
        let order = if query.descending { "DESC" } else { "ASC" };
        let columns: String = varied.iter().map(|c| format!(", j.{c}")).collect();
        let mut q: QueryBuilder<Sqlite> = QueryBuilder::new(format!(
            "SELECT j.id, j.seed, j.status, j.attempts, j.error, r.{metric}, r.worker_id{columns}
             FROM jobs j LEFT JOIN results r ON r.job_id = j.id WHERE j.sweep_id = "
        ));
        q.push_bind(id);
        push_filters(&mut q, query.status.as_deref(), &filters);
        q.push(format!(" ORDER BY {sort} IS NULL, {sort} {order}, j.id {order} LIMIT "));
        q.push_bind(query.limit).push(" OFFSET ").push_bind(query.offset);
        let rows = q.build().fetch_all(&self.pool).await?;
        let jobs: Vec<Value> = rows
            .iter()
            .map(|row| {
                let mut params = Map::new();
                for (i, c) in varied.iter().enumerate() {
                    params.insert(c.clone(), column_value(row, 7 + i));
                }
                json!({
                    "id": row.get::<i64, _>(0),
                    "seed": row.get::<i64, _>(1),
                    "status": row.get::<String, _>(2),
                    "attempts": row.get::<i64, _>(3),
                    "error": row.get::<Option<String>, _>(4),
                    "metric": column_value(row, 5),
                    "worker_id": row.get::<Option<String>, _>(6),
                    "params": params,
                })
            })
            .collect();
        let mut count: QueryBuilder<Sqlite> = QueryBuilder::new("SELECT count(*) FROM jobs j WHERE j.sweep_id = ");
        count.push_bind(id);
        push_filters(&mut count, query.status.as_deref(), &filters);
        let matching: i64 = count.build_query_scalar().fetch_one(&self.pool).await?;
        Ok(json!({
            "sweep": id, "metric": metric, "columns": varied, "matching": matching,
            "offset": query.offset, "limit": query.limit, "jobs": jobs,
        }))
    }

    /// One job: spec, attempts, result.
    pub async fn job(&self, id: i64) -> Result<Value, ApiError> {
        let row = sqlx::query(
            "SELECT j.id, j.sweep_id, s.name, j.status, j.seed, j.config_hash, j.attempts, j.error, j.spec,
               j.created_at, j.updated_at, r.result, r.attempt, r.model_sha256,
               (SELECT m.size FROM models m WHERE m.sha256 = r.model_sha256), r.spectral_radius
             FROM jobs j JOIN sweeps s ON s.id = j.sweep_id LEFT JOIN results r ON r.job_id = j.id
             WHERE j.id = ?1",
        )
        .bind(id)
        .fetch_optional(&self.pool)
        .await?
        .ok_or_else(|| ApiError::not_found("job", id))?;
        let attempts: Vec<Value> = sqlx::query(
            "SELECT a.attempt, a.worker_id, w.host, a.started_at, a.deadline, a.ended_at, a.outcome, a.error
             FROM attempts a LEFT JOIN workers w ON w.id = a.worker_id WHERE a.job_id = ?1 ORDER BY a.attempt",
        )
        .bind(id)
        .fetch_all(&self.pool)
        .await?
        .iter()
        .map(|a| {
            json!({
                "attempt": a.get::<i64, _>(0),
                "worker_id": a.get::<String, _>(1),
                "host": a.get::<Option<String>, _>(2),
                "started_at": a.get::<i64, _>(3),
                "deadline": a.get::<i64, _>(4),
                "ended_at": a.get::<Option<i64>, _>(5),
                "outcome": a.get::<Option<String>, _>(6),
                "error": a.get::<Option<String>, _>(7),
            })
        })
        .collect();
        let parse = |text: Option<String>| text.and_then(|t| serde_json::from_str::<Value>(&t).ok());
        let latest: i64 = row.get(6);
        let result_attempt: Option<i64> = row.get(12);
        let model_sha256: Option<String> = row.get(13);
        let model_size: Option<i64> = row.get(14);
        let spectral_radius: Option<f64> = row.get(15);
        Ok(json!({
            "id": row.get::<i64, _>(0),
            "sweep": { "id": row.get::<i64, _>(1), "name": row.get::<String, _>(2) },
            "status": row.get::<String, _>(3),
            "seed": row.get::<i64, _>(4),
            "config_hash": row.get::<String, _>(5),
            "attempt_count": latest,
            "error": row.get::<Option<String>, _>(7),
            "spec": parse(row.get(8)),
            "created_at": row.get::<i64, _>(9),
            "updated_at": row.get::<i64, _>(10),
            "result": parse(row.get(11)),
            "result_attempt": result_attempt,
            // The attempt whose curves are shown: the one that delivered the result, else the latest.
            "metrics_attempt": result_attempt.unwrap_or(latest),
            "attempts": attempts,
            // The model the result was computed with (GET /api/jobs/ID/model), when it has one.
            "model": model_sha256.map(|sha| json!({ "sha256": sha, "size": model_size })),
            "spectral_radius": spectral_radius,
            "unstable": spectral_radius.is_some_and(|r| r > 1.0 + 1e-6),
        }))
    }

    /// The model file of a job's result: its SHA-256 and bytes, or 404 saying why there is none.
    pub async fn job_model(&self, id: i64) -> Result<(String, Vec<u8>), ApiError> {
        let row: Option<(String, Option<i64>, Option<String>)> = sqlx::query_as(
            "SELECT j.status, r.job_id, r.model_sha256 FROM jobs j LEFT JOIN results r ON r.job_id = j.id WHERE j.id = ?1",
        )
        .bind(id)
        .fetch_optional(&self.pool)
        .await?;
        let (status, result, sha) = row.ok_or_else(|| ApiError::not_found("job", id))?;
        let sha = match (result, sha) {
            (None, _) => return Err(ApiError::NotFound(format!("job {id} has no result (it is {status}), so no model"))),
            (Some(_), None) => {
                return Err(ApiError::NotFound(format!(
                    "job {id}'s result has no model (a no-op job, or computed by a release that kept none)"
                )));
            }
            (Some(_), Some(sha)) => sha,
        };
        let data: Option<Vec<u8>> =
            sqlx::query_scalar("SELECT data FROM models WHERE sha256 = ?1").bind(&sha).fetch_optional(&self.pool).await?;
        let data = data.ok_or_else(|| ApiError::NotFound(format!("job {id}'s model {sha} is missing from the store")))?;
        Ok((sha, data))
    }

    /// A job's metric points of one attempt (default: the result's, else the latest) from
    /// step `from` on, grouped by name.
    pub async fn metrics(&self, id: i64, attempt: Option<i64>, from: i64) -> Result<Value, ApiError> {
        let row: Option<(i64, Option<i64>)> = sqlx::query_as(
            "SELECT j.attempts, (SELECT attempt FROM results r WHERE r.job_id = j.id) FROM jobs j WHERE j.id = ?1",
        )
        .bind(id)
        .fetch_optional(&self.pool)
        .await?;
        let (latest, result_attempt) = row.ok_or_else(|| ApiError::not_found("job", id))?;
        let attempt = attempt.unwrap_or(result_attempt.unwrap_or(latest));
        let rows: Vec<(i64, String, Option<f64>)> = sqlx::query_as(
            "SELECT step, name, value FROM metrics WHERE job_id = ?1 AND attempt = ?2 AND step >= ?3
             ORDER BY step, name LIMIT ?4",
        )
        .bind(id)
        .bind(attempt)
        .bind(from)
        .bind(MAX_POINTS)
        .fetch_all(&self.pool)
        .await?;
        let truncated = rows.len() as i64 == MAX_POINTS;
        let mut series: Map<String, Value> = Map::new();
        let mut last_step = Value::Null;
        for (step, name, value) in rows {
            last_step = json!(step);
            let entry = series.entry(name).or_insert_with(|| json!([]));
            entry.as_array_mut().expect("an array").push(json!([step, value]));
        }
        Ok(json!({
            "job": id, "attempt": attempt, "from": from, "last_step": last_step,
            "truncated": truncated, "series": series,
        }))
    }

    /// Every known worker.
    pub async fn workers(&self) -> Result<Value, ApiError> {
        let rows = sqlx::query(
            "SELECT w.id, w.host, w.pid, w.slots, w.release, w.first_seen, w.last_seen, w.alive,
               (SELECT count(*) FROM attempts a WHERE a.worker_id = w.id AND a.outcome IS NULL),
               (SELECT count(*) FROM attempts a WHERE a.worker_id = w.id AND a.outcome = 'done')
             FROM workers w ORDER BY w.first_seen, w.id",
        )
        .fetch_all(&self.pool)
        .await?;
        let workers: Vec<Value> = rows
            .iter()
            .map(|r| {
                json!({
                    "id": r.get::<String, _>(0),
                    "host": r.get::<String, _>(1),
                    "pid": r.get::<i64, _>(2),
                    "slots": r.get::<i64, _>(3),
                    "release": r.get::<String, _>(4),
                    "first_seen": r.get::<i64, _>(5),
                    "last_seen": r.get::<i64, _>(6),
                    "alive": r.get::<i64, _>(7) == 1,
                    "running": r.get::<i64, _>(8),
                    "completed": r.get::<i64, _>(9),
                })
            })
            .collect();
        Ok(json!({ "now": now_ms(), "workers": workers }))
    }
}

/// What a request for a sweep's jobs asks for.
#[derive(Debug, Clone, Default)]
pub struct JobQuery {
    pub status: Option<String>,
    /// `(column or parameter name, value)`, all of which must match.
    pub filters: Vec<(String, String)>,
    /// A column, a parameter or `metric`; by id when absent.
    pub sort: Option<String>,
    pub descending: bool,
    pub offset: i64,
    pub limit: i64,
}

pub const STATUSES: [&str; 5] = ["queued", "running", "done", "failed", "cancelled"];

/// The job column a key names: a job column or any parameter (`group`, `model.kind`, a column).
fn column(key: &str) -> Option<(&'static str, SqlType)> {
    if let Some((c, t)) = JOB_COLUMNS.iter().find(|(c, _)| *c == key) {
        return Some((c, *t));
    }
    lookup(key).or_else(|| PARAMS.iter().find(|p| p.column == key)).map(|p| (p.column, p.sql))
}

fn unknown_column(key: &str) -> ApiError {
    let known: Vec<&str> = JOB_COLUMNS.iter().map(|(c, _)| *c).chain(PARAMS.iter().map(|p| p.column)).collect();
    ApiError::BadRequest(format!("unknown column `{key}`; use one of {}", known.join(", ")))
}

enum Bound {
    Text(String),
    Integer(i64),
    Real(f64),
}

fn resolve_filter(key: &str, value: &str) -> Result<(&'static str, Bound), ApiError> {
    let (column, ty) = column(key).ok_or_else(|| unknown_column(key))?;
    let bad = |what: &str| ApiError::BadRequest(format!("filter {key}={value}: `{column}` is {what}"));
    let bound = match ty {
        SqlType::Text => Bound::Text(value.to_owned()),
        SqlType::Integer => Bound::Integer(value.parse().map_err(|_| bad("an integer"))?),
        SqlType::Real => Bound::Real(value.parse().map_err(|_| bad("a number"))?),
    };
    Ok((column, bound))
}

fn push_filters(q: &mut QueryBuilder<Sqlite>, status: Option<&str>, filters: &[(&'static str, Bound)]) {
    if let Some(status) = status {
        q.push(" AND j.status = ").push_bind(status.to_owned());
    }
    for (column, value) in filters {
        match value {
            Bound::Text(v) => {
                q.push(format!(" AND j.{column} = ")).push_bind(v.clone());
            }
            Bound::Integer(v) => {
                q.push(format!(" AND j.{column} = ")).push_bind(*v);
            }
            Bound::Real(v) => {
                q.push(format!(" AND abs(j.{column} - "))
                    .push_bind(*v)
                    .push(") <= 1e-9 * max(1.0, abs(")
                    .push_bind(*v)
                    .push("))");
            }
        }
    }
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

fn column_value(row: &SqliteRow, i: usize) -> Value {
    use sqlx::{TypeInfo, ValueRef};
    let Ok(raw) = row.try_get_raw(i) else {
        return Value::Null;
    };
    if raw.is_null() {
        return Value::Null;
    }
    match raw.type_info().name() {
        "INTEGER" => json!(row.get::<i64, _>(i)),
        "REAL" => json!(row.get::<f64, _>(i)),
        _ => json!(row.get::<String, _>(i)),
    }
}
