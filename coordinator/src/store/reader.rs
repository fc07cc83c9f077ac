//! Read-only queries of the results database: status, job listings with filters, summaries.
//! Used by the coordinator's status queryable, by `dha results` and by `dha run`.

use std::collections::BTreeMap;
use std::path::Path;
use std::time::Duration;

use dha_proto::params::{PARAMS, SqlType};
use dha_proto::{BlobRef, JobCounts, ModelStoreStatus, StatusReply, Sweep, SweepStatus, WorkerStatus};
use serde_json::{Map, Value, json};
use sqlx::sqlite::{SqliteConnectOptions, SqlitePool, SqlitePoolOptions};
use sqlx::{QueryBuilder, Row, Sqlite};

use super::StoreError;

/// A read-only pool on the results database.
#[derive(Debug, Clone)]
pub struct Reader {
    pool: SqlitePool,
}

/// Job columns that are not parameters, filterable too.
const JOB_COLUMNS: [(&str, ColumnType); 7] = [
    ("id", ColumnType::Integer),
    ("config_hash", ColumnType::Text),
    ("seed", ColumnType::Integer),
    ("status", ColumnType::Text),
    ("attempts", ColumnType::Integer),
    ("created_at", ColumnType::Integer),
    ("updated_at", ColumnType::Integer),
];

/// Filterable job columns and their SQL types: a few job fields and every parameter of
/// [`dha_proto::params::PARAMS`] (generated from the spec). `group` is accepted for
/// `group_name`, `model.kind`-style paths for their short names.
pub fn filter_columns() -> impl Iterator<Item = (&'static str, ColumnType)> {
    JOB_COLUMNS.into_iter().chain(PARAMS.iter().map(|p| (p.column, ColumnType::of(p.sql))))
}

/// The parameter columns, in display order.
fn param_columns() -> impl Iterator<Item = &'static str> {
    PARAMS.iter().map(|p| p.column)
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ColumnType {
    Integer,
    Real,
    Text,
}

impl ColumnType {
    fn of(sql: SqlType) -> ColumnType {
        match sql {
            SqlType::Integer => ColumnType::Integer,
            SqlType::Real => ColumnType::Real,
            SqlType::Text => ColumnType::Text,
        }
    }
}

/// Which jobs to list.
#[derive(Debug, Clone, Default)]
pub struct JobFilter {
    pub sweep: Option<String>,
    pub status: Option<String>,
    /// `(column, value)` pairs, all of which must match.
    pub equals: Vec<(String, String)>,
}

/// Resolves a user's filter key to a column.
pub fn filter_column(key: &str) -> Option<(&'static str, ColumnType)> {
    if let Some(p) = dha_proto::params::lookup(key) {
        return Some((p.column, ColumnType::of(p.sql)));
    }
    let key = match key {
        "job" | "job_id" => "id",
        other => other,
    };
    filter_columns().find(|(c, _)| *c == key)
}

/// One job with its parameters and, when done, its result.
#[derive(Debug, Clone, PartialEq)]
pub struct JobRecord {
    pub id: i64,
    pub sweep: String,
    pub config_hash: String,
    pub seed: i64,
    pub status: String,
    pub attempts: i64,
    pub error: Option<String>,
    /// Non-null parameter columns, in display order.
    pub params: Vec<(&'static str, Value)>,
    /// The stored [`dha_proto::JobResult`] as JSON, when done.
    pub result: Option<Value>,
    pub state_pred_loss: Option<f64>,
    pub worker_id: Option<String>,
    pub result_attempt: Option<i64>,
    /// The SHA-256 of the result's model file, when it has one.
    pub model_sha256: Option<String>,
}

impl JobRecord {
    /// One JSON object: the job fields, the parameters flat, and `result` (null until done).
    pub fn to_json(&self) -> Value {
        let mut m = Map::new();
        m.insert("job_id".into(), json!(self.id));
        m.insert("sweep".into(), json!(self.sweep));
        m.insert("status".into(), json!(self.status));
        m.insert("seed".into(), json!(self.seed));
        m.insert("config_hash".into(), json!(self.config_hash));
        m.insert("attempts".into(), json!(self.attempts));
        m.insert("error".into(), json!(self.error));
        for (k, v) in &self.params {
            m.insert((*k).into(), v.clone());
        }
        m.insert("worker_id".into(), json!(self.worker_id));
        m.insert("result_attempt".into(), json!(self.result_attempt));
        m.insert("model_sha256".into(), json!(self.model_sha256));
        m.insert("result".into(), self.result.clone().unwrap_or(Value::Null));
        Value::Object(m)
    }
}

/// Mean and spread over seeds of one parameter combination of a sweep.
#[derive(Debug, Clone, PartialEq)]
pub struct SummaryRow {
    /// `(short name, value)` of each varied parameter.
    pub params: Vec<(String, String)>,
    pub jobs: u64,
    pub done: u64,
    pub failed: u64,
    /// Of `state_pred_loss` over the done seeds.
    pub mean: Option<f64>,
    /// Sample standard deviation (n - 1); `None` with fewer than two done seeds.
    pub std: Option<f64>,
}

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

/// One attempt row.
#[derive(Debug, Clone, PartialEq, Eq, sqlx::FromRow)]
pub struct AttemptRow {
    pub job_id: i64,
    pub attempt: i64,
    pub worker_id: String,
    pub outcome: Option<String>,
    pub error: Option<String>,
}

impl Reader {
    pub(crate) async fn open(path: &Path) -> Result<Reader, sqlx::Error> {
        let options = SqliteConnectOptions::new().filename(path).read_only(true).busy_timeout(Duration::from_secs(10));
        let pool = SqlitePoolOptions::new().max_connections(4).min_connections(0).connect_with(options).await?;
        let migrated: Option<i64> =
            sqlx::query_scalar("SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = 'jobs'")
                .fetch_optional(&pool)
                .await?;
        if migrated.is_none() {
            return Err(sqlx::Error::Configuration("not a dha results database (no jobs table)".into()));
        }
        Ok(Reader { pool })
    }

    pub async fn close(&self) {
        self.pool.close().await;
    }

    /// Job counts per sweep (one sweep, or all in creation order) and the known workers.
    /// Raises `UnknownSweep` for a sweep that is not in the database.
    pub async fn status(&self, sweep: Option<&str>) -> Result<StatusReply, StoreError> {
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
        for row in rows {
            let name: String = row.get(0);
            let status: Option<String> = row.get(1);
            let n: i64 = row.get(2);
            if sweeps.last().is_none_or(|s| s.name != name) {
                sweeps.push(SweepStatus { name: name.clone(), counts: JobCounts::default() });
            }
            let counts = &mut sweeps.last_mut().expect("pushed above").counts;
            let n = n as u64;
            match status.as_deref() {
                Some("queued") => counts.queued = n,
                Some("running") => counts.running = n,
                Some("done") => counts.done = n,
                Some("failed") => counts.failed = n,
                Some("cancelled") => counts.cancelled = n,
                _ => {}
            }
        }
        if let Some(name) = sweep
            && sweeps.is_empty()
        {
            return Err(StoreError::UnknownSweep(name.to_owned()));
        }
        let workers = sqlx::query(
            "SELECT w.id, w.host, w.slots, w.alive,
               (SELECT count(*) FROM attempts a WHERE a.worker_id = w.id AND a.outcome IS NULL),
               (SELECT count(*) FROM attempts a WHERE a.worker_id = w.id AND a.outcome = 'done')
             FROM workers w ORDER BY w.first_seen, w.id",
        )
        .fetch_all(&self.pool)
        .await?
        .into_iter()
        .map(|r| WorkerStatus {
            worker_id: r.get(0),
            host: r.get(1),
            slots: r.get(2),
            alive: r.get(3),
            running: r.get::<i64, _>(4) as u32,
            completed: r.get::<i64, _>(5) as u64,
        })
        .collect();
        Ok(StatusReply { sweeps, workers, models: self.model_store().await? })
    }

    /// How many models the store holds and their bytes.
    pub async fn model_store(&self) -> Result<ModelStoreStatus, StoreError> {
        let (models, bytes, with): (i64, i64, i64) = sqlx::query_as(
            "SELECT (SELECT count(*) FROM models), (SELECT coalesce(sum(size), 0) FROM models),
               (SELECT count(*) FROM results WHERE model_sha256 IS NOT NULL)",
        )
        .fetch_one(&self.pool)
        .await?;
        Ok(ModelStoreStatus { models: models as u64, bytes: bytes as u64, results_with_model: with as u64 })
    }

    /// `len` bytes from `offset` of the job's checkpoint, with its reference; `None` without one.
    pub async fn checkpoint_piece(&self, job_id: i64, offset: u64, len: u64) -> Result<Option<(BlobRef, Vec<u8>)>, StoreError> {
        let row: Option<(String, i64, Vec<u8>)> = sqlx::query_as(
            "SELECT sha256, size, substr(data, ?2 + 1, ?3) FROM checkpoints WHERE job_id = ?1",
        )
        .bind(job_id)
        .bind(offset as i64)
        .bind(len as i64)
        .fetch_optional(&self.pool)
        .await?;
        Ok(row.map(|(sha256, size, data)| (BlobRef { sha256, size: size as u64 }, data)))
    }

    /// The worker that holds attempt `attempt` of job `job_id`, if the attempt exists.
    pub async fn attempt_holder(&self, job_id: i64, attempt: u32) -> Result<Option<String>, StoreError> {
        Ok(sqlx::query_scalar("SELECT worker_id FROM attempts WHERE job_id = ?1 AND attempt = ?2")
            .bind(job_id)
            .bind(attempt)
            .fetch_optional(&self.pool)
            .await?)
    }

    /// The model file a job's result was computed with: `Ok(None)` when the job has no result
    /// or its result has no model (the error says which).
    pub async fn job_model(&self, job_id: i64) -> Result<Result<(String, Vec<u8>), String>, StoreError> {
        let row: Option<(String, Option<String>, Option<i64>)> = sqlx::query_as(
            "SELECT j.status, r.model_sha256, r.job_id FROM jobs j LEFT JOIN results r ON r.job_id = j.id WHERE j.id = ?1",
        )
        .bind(job_id)
        .fetch_optional(&self.pool)
        .await?;
        let Some((status, sha, result)) = row else {
            return Ok(Err(format!("no job {job_id} in this database")));
        };
        let sha = match (result, sha) {
            (None, _) => return Ok(Err(format!("job {job_id} has no result (it is {status}), so it has no model"))),
            (Some(_), None) => {
                return Ok(Err(format!(
                    "job {job_id}'s result has no model: it was computed by a release that kept no models, or it is a no-op job"
                )));
            }
            (Some(_), Some(sha)) => sha,
        };
        let data: Option<Vec<u8>> =
            sqlx::query_scalar("SELECT data FROM models WHERE sha256 = ?1").bind(&sha).fetch_optional(&self.pool).await?;
        Ok(data.map(|d| (sha.clone(), d)).ok_or_else(|| format!("job {job_id}'s model {sha} is missing from the store")))
    }

    /// Jobs matching the filter, by id. Raises `Invalid` for an unknown filter column or a
    /// value of the wrong type.
    pub async fn jobs(&self, filter: &JobFilter) -> Result<Vec<JobRecord>, StoreError> {
        let mut q: QueryBuilder<Sqlite> = QueryBuilder::new(format!(
            "SELECT j.id, s.name, j.config_hash, j.seed, j.status, j.attempts, j.error, {},
               r.result, r.state_pred_loss, r.worker_id, r.attempt, r.model_sha256
             FROM jobs j JOIN sweeps s ON s.id = j.sweep_id
             LEFT JOIN results r ON r.job_id = j.id WHERE 1",
            param_columns().map(|c| format!("j.{c}")).collect::<Vec<_>>().join(", ")
        ));
        if let Some(sweep) = &filter.sweep {
            q.push(" AND s.name = ").push_bind(sweep.clone());
        }
        if let Some(status) = &filter.status {
            q.push(" AND j.status = ").push_bind(status.clone());
        }
        for (key, value) in &filter.equals {
            let (column, ty) = filter_column(key).ok_or_else(|| {
                StoreError::Invalid(format!(
                    "unknown filter key `{key}`; use one of {}",
                    filter_columns().map(|(c, _)| c).collect::<Vec<_>>().join(", ")
                ))
            })?;
            let bad = |what: &str| StoreError::Invalid(format!("filter {key}={value}: `{column}` is {what}"));
            match ty {
                ColumnType::Text => {
                    q.push(format!(" AND j.{column} = ")).push_bind(value.clone());
                }
                ColumnType::Integer => {
                    let v: i64 = value.parse().map_err(|_| bad("an integer"))?;
                    q.push(format!(" AND j.{column} = ")).push_bind(v);
                }
                ColumnType::Real => {
                    let v: f64 = value.parse().map_err(|_| bad("a number"))?;
                    q.push(format!(" AND abs(j.{column} - "))
                        .push_bind(v)
                        .push(") <= 1e-9 * max(1.0, abs(")
                        .push_bind(v)
                        .push("))");
                }
            }
        }
        q.push(" ORDER BY j.id");
        let rows = q.build().fetch_all(&self.pool).await?;
        let first_param = 7;
        let mut out = Vec::with_capacity(rows.len());
        for row in rows {
            let mut params = Vec::new();
            for (i, name) in param_columns().enumerate() {
                let v = column_value(&row, first_param + i);
                if !v.is_null() {
                    params.push((name, v));
                }
            }
            let base = first_param + PARAMS.len();
            let result: Option<String> = row.get(base);
            out.push(JobRecord {
                id: row.get(0),
                sweep: row.get(1),
                config_hash: row.get(2),
                seed: row.get(3),
                status: row.get(4),
                attempts: row.get(5),
                error: row.get(6),
                params,
                result: result.and_then(|t| serde_json::from_str(&t).ok()),
                state_pred_loss: row.get(base + 1),
                worker_id: row.get(base + 2),
                result_attempt: row.get(base + 3),
                model_sha256: row.get(base + 4),
            });
        }
        Ok(out)
    }

    /// Mean +- std over seeds of `state_pred_loss` for each parameter combination of a sweep
    /// (the parameters the sweep file varies), in job order. Raises `UnknownSweep`.
    pub async fn summary(&self, sweep: &str) -> Result<Vec<SummaryRow>, StoreError> {
        let source: Option<(String, String)> = sqlx::query_as("SELECT file_name, source FROM sweeps WHERE name = ?1")
            .bind(sweep)
            .fetch_optional(&self.pool)
            .await?;
        let (file_name, source) = source.ok_or_else(|| StoreError::UnknownSweep(sweep.to_owned()))?;
        // Parsing expands every job of the sweep: CPU work, off the async threads.
        let varied = tokio::task::spawn_blocking(move || Sweep::parse(&file_name, &source).map(|s| s.varied))
            .await
            .ok()
            .and_then(Result::ok)
            .unwrap_or_default();
        let rows = sqlx::query(
            "SELECT j.config_hash, j.spec, j.status, r.state_pred_loss FROM jobs j
             JOIN sweeps s ON s.id = j.sweep_id LEFT JOIN results r ON r.job_id = j.id
             WHERE s.name = ?1 ORDER BY j.id",
        )
        .bind(sweep)
        .fetch_all(&self.pool)
        .await?;
        #[derive(Default)]
        struct Group {
            params: Vec<(String, String)>,
            jobs: u64,
            done: u64,
            failed: u64,
            values: Vec<f64>,
        }
        let mut order: Vec<String> = Vec::new();
        let mut groups: BTreeMap<String, Group> = BTreeMap::new();
        for row in rows {
            let hash: String = row.get(0);
            let group = groups.entry(hash.clone()).or_insert_with(|| {
                order.push(hash.clone());
                let spec: Value = serde_json::from_str(row.get::<&str, _>(1)).unwrap_or_default();
                let params = varied
                    .iter()
                    .map(|path| {
                        let v = path.split('.').try_fold(&spec, |v, k| v.get(k)).map_or("-".to_owned(), display_value);
                        (dha_proto::sweep::short_name(path).to_owned(), v)
                    })
                    .collect();
                Group { params, ..Group::default() }
            });
            group.jobs += 1;
            let status: &str = row.get(2);
            match status {
                "done" => {
                    group.done += 1;
                    if let Some(v) = row.get::<Option<f64>, _>(3) {
                        group.values.push(v);
                    }
                }
                "failed" => group.failed += 1,
                _ => {}
            }
        }
        Ok(order
            .into_iter()
            .filter_map(|h| groups.remove(&h))
            .map(|g| {
                let (mean, std) = mean_std(&g.values);
                SummaryRow { params: g.params, jobs: g.jobs, done: g.done, failed: g.failed, mean, std }
            })
            .collect())
    }

    pub async fn table_counts(&self) -> Result<TableCounts, StoreError> {
        let row = sqlx::query(
            "SELECT (SELECT count(*) FROM sweeps), (SELECT count(*) FROM jobs),
               (SELECT count(*) FROM attempts), (SELECT count(*) FROM workers),
               (SELECT count(*) FROM metrics), (SELECT count(*) FROM results)",
        )
        .fetch_one(&self.pool)
        .await?;
        Ok(TableCounts {
            sweeps: row.get(0),
            jobs: row.get(1),
            attempts: row.get(2),
            workers: row.get(3),
            metrics: row.get(4),
            results: row.get(5),
        })
    }

    /// Every attempt, by job and attempt number.
    pub async fn attempts(&self) -> Result<Vec<AttemptRow>, StoreError> {
        Ok(sqlx::query_as(
            "SELECT job_id, attempt, worker_id, outcome, error FROM attempts
             ORDER BY job_id, attempt",
        )
        .fetch_all(&self.pool)
        .await?)
    }

    /// Metric points stored per (job, attempt).
    pub async fn metric_counts(&self) -> Result<Vec<(i64, i64, i64)>, StoreError> {
        Ok(sqlx::query_as(
            "SELECT job_id, attempt, count(*) FROM metrics GROUP BY job_id, attempt
             ORDER BY job_id, attempt",
        )
        .fetch_all(&self.pool)
        .await?)
    }
}

fn column_value(row: &sqlx::sqlite::SqliteRow, i: usize) -> Value {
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

fn display_value(v: &Value) -> String {
    match v {
        Value::String(s) => s.clone(),
        Value::Null => "-".to_owned(),
        other => other.to_string(),
    }
}

/// Mean and sample standard deviation.
pub fn mean_std(values: &[f64]) -> (Option<f64>, Option<f64>) {
    let n = values.len();
    if n == 0 {
        return (None, None);
    }
    let mean = values.iter().sum::<f64>() / n as f64;
    if n < 2 {
        return (Some(mean), None);
    }
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
    (Some(mean), Some(var.sqrt()))
}
