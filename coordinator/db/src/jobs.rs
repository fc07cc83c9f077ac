//! Jobs: listings with filters (`dha results`), a sweep's summary over seeds (`dha run`), a page
//! of a sweep's jobs (the dashboard's table) and one job.

use std::collections::HashMap;

use dha_proto::Sweep;
use serde_json::Value;
use sqlx::{QueryBuilder, Sqlite};

use crate::decode::{Json, get, value};
use crate::error::DbError;
use crate::schema::{self, Column, METRICS, bind, param_columns, push_filter};
use crate::{Db, JobStatus};

/// Which jobs [`Db::jobs`] lists.
#[derive(Debug, Clone, Default)]
pub struct JobFilter {
    /// Only the jobs of this sweep (by name).
    pub sweep: Option<String>,
    pub status: Option<JobStatus>,
    /// `(key, value)` pairs, all of which must match: a key is any job column of
    /// [`schema::JOB_COLUMNS`] (`job` and `job_id` meaning `id`) or any parameter by column,
    /// short name or path.
    pub equals: Vec<(String, String)>,
}

/// The result columns of where it was computed that [`JobFilter::equals`] takes besides the job
/// columns and parameters: the worker's host, release, instruction set and threads.
pub const PROVENANCE_COLUMNS: [&str; 4] = ["host", "release", "isa", "threads"];

/// The job columns [`JobFilter::equals`] takes.
pub const FILTER_COLUMNS: [&str; 7] = ["id", "config_hash", "seed", "status", "attempts", "created_at", "updated_at"];

/// One job with its parameters and, when done, its result.
#[derive(Debug, Clone, PartialEq)]
pub struct JobRecord {
    pub id: i64,
    pub sweep: String,
    pub config_hash: String,
    pub seed: i64,
    pub status: JobStatus,
    pub attempts: i64,
    pub error: Option<String>,
    /// Non-null parameter columns, in [`dha_proto::params::PARAMS`] order.
    pub params: Vec<(&'static str, Value)>,
    /// The stored [`dha_proto::JobResult`] as JSON, when done.
    pub result: Option<Value>,
    pub state_pred_loss: Option<f64>,
    pub worker_id: Option<String>,
    /// The attempt whose result was kept.
    pub result_attempt: Option<i64>,
    /// The SHA-256 of the result's model file, when it has one.
    pub model_sha256: Option<String>,
    /// Where the result's attempt continued from, when it resumed from a checkpoint.
    pub resumed: Option<crate::Resumed>,
    /// Where the result was computed (`None`: not done, or a result of an older release).
    pub provenance: Option<dha_proto::Provenance>,
    /// A search's trial: its bracket and trial number (`None`: a grid's job).
    pub trial: Option<Trial>,
}

/// A job of a model search: where it competes, how far it got, and why it was stopped.
#[derive(Debug, Clone, PartialEq)]
pub struct Trial {
    pub bracket: i64,
    pub trial: i64,
    /// Rungs it reached (stopped at for a decision).
    pub rungs: i64,
    /// Where it was pruned, when it was.
    pub pruned: Option<PrunedAt>,
}

/// The rung a trial was pruned at and the decision's basis ([`dha_proto::search::Basis`]).
#[derive(Debug, Clone, PartialEq)]
pub struct PrunedAt {
    /// 0-based.
    pub rung: i64,
    /// The validation checks it had made, and the epoch.
    pub checks: i64,
    pub epoch: i64,
    pub basis: Value,
}

impl PrunedAt {
    /// One line: `rank 5 of 6 (keep 2): val_loss 0.0312 > 0.0274` or `val_loss 0.0312 > median 0.0274`.
    pub fn why(&self) -> String {
        let b = &self.basis;
        let num = |k: &str| b.get(k).and_then(Value::as_f64);
        let metric = b.get("metric").and_then(Value::as_str).unwrap_or("metric");
        let value = num("value").map_or("NaN".to_owned(), |v| format!("{v:.4}"));
        let threshold = num("threshold").map_or("-".to_owned(), |v| format!("{v:.4}"));
        match b.get("rule").and_then(Value::as_str) {
            Some("asha") => format!(
                "rank {} of {} (keep {}): {metric} {value} > {threshold}",
                num("rank").unwrap_or(0.0),
                num("of").unwrap_or(0.0),
                num("keep").unwrap_or(0.0)
            ),
            _ => format!("{metric} {value} > median {threshold} of {}", num("of").unwrap_or(0.0)),
        }
    }
}

/// A rung a search's trial reached, and the decision taken there (table `rungs`).
#[derive(Debug, Clone, PartialEq)]
pub struct RungRow {
    pub rung: i64,
    pub checks: i64,
    pub epoch: i64,
    pub attempt: i64,
    /// The pruning metric there (`None`: NaN).
    pub value: Option<f64>,
    /// `promote` or `prune`; `None` while the trial waits.
    pub decision: Option<String>,
    /// [`dha_proto::search::Basis`] as JSON.
    pub basis: Option<Value>,
    pub decided_at: Option<i64>,
}

/// Mean and spread over seeds of one parameter combination of a sweep.
#[derive(Debug, Clone, PartialEq)]
pub struct SummaryRow {
    /// `(short name, value)` of each varied parameter.
    pub params: Vec<(String, String)>,
    pub jobs: u64,
    pub done: u64,
    pub failed: u64,
    /// A search's trials stopped early (their results are not in the mean).
    pub pruned: u64,
    /// Of `state_pred_loss` over the done seeds.
    pub mean: Option<f64>,
    /// Sample standard deviation (n - 1); `None` with fewer than two done seeds.
    pub std: Option<f64>,
}

/// How a page of a sweep's jobs is sorted.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub enum Sort {
    #[default]
    Id,
    /// By the page's metric (jobs without a result last).
    Metric,
    /// By a column a key names (as in [`JobPageQuery::filters`]).
    Key(String),
}

/// The job columns a page of a sweep's jobs filters and sorts on (besides the parameters).
pub const PAGE_COLUMNS: [&str; 4] = ["id", "seed", "status", "attempts"];

/// What [`Db::job_page`] returns.
#[derive(Debug, Clone, Default)]
pub struct JobPageQuery {
    pub status: Option<JobStatus>,
    /// `(key, value)`, all of which must match: a key of [`PAGE_COLUMNS`] or any parameter.
    pub filters: Vec<(String, String)>,
    pub sort: Sort,
    pub descending: bool,
    pub offset: i64,
    pub limit: i64,
    /// Parameter columns (of [`dha_proto::params::PARAMS`]) each row carries.
    pub columns: Vec<String>,
    /// The result column each row carries as its metric (one of [`METRICS`]; the first when
    /// another name is given).
    pub metric: String,
}

/// One row of a page of a sweep's jobs.
#[derive(Debug, Clone, PartialEq)]
pub struct JobPageRow {
    pub id: i64,
    pub seed: i64,
    pub status: JobStatus,
    pub attempts: i64,
    pub error: Option<String>,
    /// The page's metric of the job's result; `None` until done.
    pub metric: Option<f64>,
    pub worker_id: Option<String>,
    /// The page's columns, in its order (null where the spec leaves a parameter out).
    pub params: Vec<(&'static str, Value)>,
}

/// A page of a sweep's jobs and how many jobs match in all.
#[derive(Debug, Clone)]
pub struct JobPage {
    pub matching: i64,
    pub rows: Vec<JobPageRow>,
}

/// One job with its spec and result.
#[derive(Debug, Clone, PartialEq)]
pub struct JobDetail {
    pub id: i64,
    pub sweep_id: i64,
    pub sweep: String,
    pub status: JobStatus,
    pub seed: i64,
    pub config_hash: String,
    /// Attempts started (the latest attempt's number).
    pub attempts: i64,
    pub error: Option<String>,
    pub spec: Json,
    pub created_at: i64,
    pub updated_at: i64,
    pub result: Option<Json>,
    /// The attempt whose result was kept.
    pub result_attempt: Option<i64>,
    /// The result's model file (its SHA-256 and size), when it has one.
    pub model: Option<dha_proto::BlobRef>,
    /// The largest `|lambda|` of the result's Koopman operator.
    pub spectral_radius: Option<f64>,
    /// Where the result was computed.
    pub provenance: Option<dha_proto::Provenance>,
}

/// A result's provenance columns (host, release, isa, threads from `at`), when it has them.
fn provenance(row: &sqlx::sqlite::SqliteRow, at: usize) -> Result<Option<dha_proto::Provenance>, DbError> {
    let host: Option<String> = get(row, at)?;
    let Some(host) = host else { return Ok(None) };
    Ok(Some(dha_proto::Provenance {
        host,
        release: get::<Option<String>>(row, at + 1)?.unwrap_or_default(),
        isa: get::<Option<String>>(row, at + 2)?.unwrap_or_default(),
        threads: get::<Option<i64>>(row, at + 3)?.unwrap_or(0).clamp(0, i64::from(u32::MAX)) as u32,
    }))
}

/// A row's trial columns (bracket, trial, rungs reached, pruned rung, its checks, epoch and
/// basis from `at`).
fn trial(row: &sqlx::sqlite::SqliteRow, at: usize) -> Result<Option<Trial>, DbError> {
    let Some(bracket) = get::<Option<i64>>(row, at)? else { return Ok(None) };
    let pruned = match get::<Option<i64>>(row, at + 3)? {
        Some(rung) => Some(PrunedAt {
            rung,
            checks: get::<Option<i64>>(row, at + 4)?.unwrap_or(0),
            epoch: get::<Option<i64>>(row, at + 5)?.unwrap_or(0),
            basis: get::<Option<String>>(row, at + 6)?
                .and_then(|t| serde_json::from_str(&t).ok())
                .unwrap_or(Value::Null),
        }),
        None => None,
    };
    Ok(Some(Trial { bracket, trial: get::<Option<i64>>(row, at + 1)?.unwrap_or(0), rungs: get(row, at + 2)?, pruned }))
}

impl Db {
    /// The rungs a job reached, in order (none for a grid's job).
    pub async fn rungs(&self, job: i64) -> Result<Vec<RungRow>, DbError> {
        let rows = sqlx::query(
            "SELECT rung, checks, epoch, attempt, value, decision, basis, decided_at FROM rungs
             WHERE job_id = ?1 ORDER BY rung",
        )
        .bind(job)
        .fetch_all(&self.pool)
        .await?;
        rows.iter()
            .map(|row| {
                Ok(RungRow {
                    rung: get(row, 0)?,
                    checks: get(row, 1)?,
                    epoch: get(row, 2)?,
                    attempt: get(row, 3)?,
                    value: get(row, 4)?,
                    decision: get(row, 5)?,
                    basis: get::<Option<String>>(row, 6)?.and_then(|t| serde_json::from_str(&t).ok()),
                    decided_at: get(row, 7)?,
                })
            })
            .collect()
    }

    /// Jobs matching the filter, by id.
    pub async fn jobs(&self, filter: &JobFilter) -> Result<Vec<JobRecord>, DbError> {
        let params: Vec<Column> = param_columns().collect();
        let mut q: QueryBuilder<Sqlite> = QueryBuilder::new(format!(
            "SELECT j.id, s.name, j.config_hash, j.seed, j.status, j.attempts, j.error, {},
               r.result, r.state_pred_loss, r.worker_id, r.attempt, r.model_sha256, a.resumed_from, a.resumed_epoch,
               r.host, r.release, r.isa, r.threads,
               j.bracket, j.trial, (SELECT count(*) FROM rungs x WHERE x.job_id = j.id),
               j.pruned_rung, pr.checks, pr.epoch, pr.basis
             FROM jobs j JOIN sweeps s ON s.id = j.sweep_id
             LEFT JOIN results r ON r.job_id = j.id
             LEFT JOIN attempts a ON a.job_id = r.job_id AND a.attempt = r.attempt
             LEFT JOIN rungs pr ON pr.job_id = j.id AND pr.rung = j.pruned_rung WHERE 1",
            params.iter().map(|c| format!("j.{}", c.name)).collect::<Vec<_>>().join(", ")
        ));
        if let Some(sweep) = &filter.sweep {
            q.push(" AND s.name = ").push_bind(sweep.clone());
        }
        if let Some(status) = &filter.status {
            q.push(" AND j.status = ").push_bind(status.as_str().to_owned());
        }
        for (key, text) in &filter.equals {
            let name = match key.as_str() {
                "job" | "job_id" => "id",
                other => other,
            };
            if let Some(&col) = PROVENANCE_COLUMNS.iter().find(|c| **c == name) {
                match col {
                    "threads" => {
                        let v: i64 = text.parse().map_err(|_| crate::FilterError::BadValue {
                            key: key.clone(),
                            value: text.clone(),
                            column: "threads",
                            expected: "an integer",
                        })?;
                        q.push(" AND r.threads = ").push_bind(v);
                    }
                    _ => {
                        q.push(format!(" AND r.{col} = ")).push_bind(text.clone());
                    }
                }
                continue;
            }
            let column = schema::resolve(name, &FILTER_COLUMNS).map_err(|e| match e {
                crate::FilterError::UnknownKey { key, mut known } => {
                    known.extend(PROVENANCE_COLUMNS);
                    crate::FilterError::UnknownKey { key, known }
                }
                other => other,
            })?;
            push_filter(&mut q, column.name, &bind(key, text, column)?);
        }
        q.push(" ORDER BY j.id");
        let rows = q.build().fetch_all(&self.pool).await?;
        let first = 7;
        let after = first + params.len();
        rows.iter()
            .map(|row| {
                let mut values = Vec::new();
                for (i, c) in params.iter().enumerate() {
                    let v = value(row, first + i)?;
                    if !v.is_null() {
                        values.push((c.name, v));
                    }
                }
                let result: Option<String> = get(row, after)?;
                Ok(JobRecord {
                    id: get(row, 0)?,
                    sweep: get(row, 1)?,
                    config_hash: get(row, 2)?,
                    seed: get(row, 3)?,
                    status: JobStatus::parse(&get::<String>(row, 4)?),
                    attempts: get(row, 5)?,
                    error: get(row, 6)?,
                    params: values,
                    result: result.and_then(|t| serde_json::from_str(&t).ok()),
                    state_pred_loss: get(row, after + 1)?,
                    worker_id: get(row, after + 2)?,
                    result_attempt: get(row, after + 3)?,
                    model_sha256: get(row, after + 4)?,
                    resumed: crate::Resumed::of(get(row, after + 5)?, get(row, after + 6)?),
                    provenance: provenance(row, after + 7)?,
                    trial: trial(row, after + 11)?,
                })
            })
            .collect()
    }

    /// Mean +- std over seeds of `state_pred_loss` for each parameter combination of a sweep
    /// (the parameters its sweep file varies), in job order.
    pub async fn summary(&self, sweep: &str) -> Result<Vec<SummaryRow>, DbError> {
        let source: Option<(String, String)> = sqlx::query_as("SELECT file_name, source FROM sweeps WHERE name = ?1")
            .bind(sweep)
            .fetch_optional(&self.pool)
            .await?;
        let (file_name, source) = source.ok_or_else(|| DbError::UnknownSweep(sweep.to_owned()))?;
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
            pruned: u64,
            values: Vec<f64>,
        }
        // In the order of each combination's first job.
        let mut groups: Vec<Group> = Vec::new();
        let mut index: HashMap<String, usize> = HashMap::new();
        for row in &rows {
            let hash: String = get(row, 0)?;
            let at = match index.get(&hash) {
                Some(&i) => i,
                None => {
                    let spec: Value = serde_json::from_str(&get::<String>(row, 1)?).unwrap_or_default();
                    let params = varied
                        .iter()
                        .map(|path| {
                            let v =
                                path.split('.').try_fold(&spec, |v, k| v.get(k)).map_or("-".to_owned(), display_value);
                            (dha_proto::sweep::short_name(path).to_owned(), v)
                        })
                        .collect();
                    groups.push(Group { params, ..Group::default() });
                    index.insert(hash, groups.len() - 1);
                    groups.len() - 1
                }
            };
            let group = &mut groups[at];
            group.jobs += 1;
            match JobStatus::parse(&get::<String>(row, 2)?) {
                JobStatus::Done => {
                    group.done += 1;
                    if let Some(v) = get::<Option<f64>>(row, 3)? {
                        group.values.push(v);
                    }
                }
                JobStatus::Failed => group.failed += 1,
                JobStatus::Pruned => group.pruned += 1,
                _ => {}
            }
        }
        Ok(groups
            .into_iter()
            .map(|g| {
                let (mean, std) = mean_std(&g.values);
                SummaryRow { params: g.params, jobs: g.jobs, done: g.done, failed: g.failed, pruned: g.pruned, mean, std }
            })
            .collect())
    }

    /// One page of the jobs of sweep `sweep_id`, filtered and sorted, and how many match.
    pub async fn job_page(&self, sweep_id: i64, query: &JobPageQuery) -> Result<JobPage, DbError> {
        let mut filters = Vec::with_capacity(query.filters.len());
        for (key, text) in &query.filters {
            let column = schema::resolve(key, &PAGE_COLUMNS)?;
            filters.push((column.name, bind(key, text, column)?));
        }
        let metric = METRICS.iter().copied().find(|m| *m == query.metric).unwrap_or(METRICS[0]);
        let sort = match &query.sort {
            Sort::Id => "j.id".to_owned(),
            Sort::Metric => format!("r.{metric}"),
            Sort::Key(key) => format!("j.{}", schema::resolve(key, &PAGE_COLUMNS)?.name),
        };
        // Column names from PARAMS alone, whatever the caller hands over.
        let columns: Vec<&'static str> =
            query.columns.iter().filter_map(|c| dha_proto::params::by_column(c)).map(|p| p.column).collect();
        let order = if query.descending { "DESC" } else { "ASC" };
        let selected: String = columns.iter().map(|c| format!(", j.{c}")).collect();
        let mut q: QueryBuilder<Sqlite> = QueryBuilder::new(format!(
            "SELECT j.id, j.seed, j.status, j.attempts, j.error, r.{metric}, r.worker_id{selected}
             FROM jobs j LEFT JOIN results r ON r.job_id = j.id WHERE j.sweep_id = "
        ));
        q.push_bind(sweep_id);
        let push_where = |q: &mut QueryBuilder<Sqlite>| {
            if let Some(status) = &query.status {
                q.push(" AND j.status = ").push_bind(status.as_str().to_owned());
            }
            for (column, value) in &filters {
                push_filter(q, column, value);
            }
        };
        push_where(&mut q);
        q.push(format!(" ORDER BY {sort} IS NULL, {sort} {order}, j.id {order} LIMIT "));
        q.push_bind(query.limit).push(" OFFSET ").push_bind(query.offset);
        let rows = q
            .build()
            .fetch_all(&self.pool)
            .await?
            .iter()
            .map(|row| {
                let mut params = Vec::with_capacity(columns.len());
                for (i, c) in columns.iter().enumerate() {
                    params.push((*c, value(row, 7 + i)?));
                }
                Ok(JobPageRow {
                    id: get(row, 0)?,
                    seed: get(row, 1)?,
                    status: JobStatus::parse(&get::<String>(row, 2)?),
                    attempts: get(row, 3)?,
                    error: get(row, 4)?,
                    metric: get(row, 5)?,
                    worker_id: get(row, 6)?,
                    params,
                })
            })
            .collect::<Result<Vec<_>, DbError>>()?;
        let mut count: QueryBuilder<Sqlite> = QueryBuilder::new("SELECT count(*) FROM jobs j WHERE j.sweep_id = ");
        count.push_bind(sweep_id);
        push_where(&mut count);
        let matching: i64 = count.build_query_scalar().fetch_one(&self.pool).await?;
        Ok(JobPage { matching, rows })
    }

    /// One job with its sweep, spec and result; `None` when there is no such job.
    pub async fn job(&self, id: i64) -> Result<Option<JobDetail>, DbError> {
        let Some(row) = sqlx::query(
            "SELECT j.id, j.sweep_id, s.name, j.status, j.seed, j.config_hash, j.attempts, j.error, j.spec,
               j.created_at, j.updated_at, r.result, r.attempt, r.model_sha256,
               (SELECT m.size FROM models m WHERE m.sha256 = r.model_sha256), r.spectral_radius,
               r.host, r.release, r.isa, r.threads
             FROM jobs j JOIN sweeps s ON s.id = j.sweep_id LEFT JOIN results r ON r.job_id = j.id
             WHERE j.id = ?1",
        )
        .bind(id)
        .fetch_optional(&self.pool)
        .await?
        else {
            return Ok(None);
        };
        Ok(Some(JobDetail {
            id: get(&row, 0)?,
            sweep_id: get(&row, 1)?,
            sweep: get(&row, 2)?,
            status: JobStatus::parse(&get::<String>(&row, 3)?),
            seed: get(&row, 4)?,
            config_hash: get(&row, 5)?,
            attempts: get(&row, 6)?,
            error: get(&row, 7)?,
            spec: Json(get(&row, 8)?),
            created_at: get(&row, 9)?,
            updated_at: get(&row, 10)?,
            result: get::<Option<String>>(&row, 11)?.map(Json),
            result_attempt: get(&row, 12)?,
            model: match (get::<Option<String>>(&row, 13)?, get::<Option<i64>>(&row, 14)?) {
                (Some(sha256), size) => Some(dha_proto::BlobRef { sha256, size: size.unwrap_or(0) as u64 }),
                (None, _) => None,
            },
            spectral_radius: get(&row, 15)?,
            provenance: provenance(&row, 16)?,
        }))
    }

    /// The attempt whose metric points a job's page shows: the one whose result was kept, else
    /// the latest; `None` when there is no such job.
    pub async fn metrics_attempt(&self, job: i64) -> Result<Option<i64>, DbError> {
        let row: Option<(i64, Option<i64>)> = sqlx::query_as(
            "SELECT j.attempts, (SELECT attempt FROM results r WHERE r.job_id = j.id) FROM jobs j WHERE j.id = ?1",
        )
        .bind(job)
        .fetch_optional(&self.pool)
        .await?;
        Ok(row.map(|(latest, result)| result.unwrap_or(latest)))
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
