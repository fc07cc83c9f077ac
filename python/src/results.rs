//! Results databases, read-only through the read layer (`dha-db`): the jobs as `dha results
//! --format csv` lays them out, a job's metric points. Safe while a coordinator writes the same
//! file (WAL; committed data only).

use std::path::PathBuf;

use dha_db::{Db, JobFilter, JobStatus};
use pyo3::prelude::*;

use crate::errors::Error;

/// The jobs of `db` (`sweep`: only that sweep; `filter_json`: `{key: value}` of job parameters,
/// as `--filter key=value`; `status`: only jobs in that state) as `(header, rows)` JSON text.
#[pyfunction]
#[pyo3(signature = (db, sweep=None, filter_json=None, status=None))]
pub fn results_table(
    py: Python<'_>,
    db: PathBuf,
    sweep: Option<String>,
    filter_json: Option<String>,
    status: Option<String>,
) -> PyResult<String> {
    let mut equals = Vec::new();
    if let Some(text) = filter_json {
        let map: serde_json::Map<String, serde_json::Value> =
            serde_json::from_str(&text).map_err(|e| Error::arg("filter", format!("expected {{key: value}}: {e}")))?;
        for (k, v) in map {
            let value = match v {
                serde_json::Value::String(s) => s,
                serde_json::Value::Bool(b) => b.to_string(),
                other => other.to_string(),
            };
            equals.push((k, value));
        }
    }
    let status = match status.as_deref() {
        None => None,
        Some(s) if JobStatus::KNOWN.iter().any(|k| k.as_str() == s) => Some(JobStatus::parse(s)),
        Some(other) => {
            let known: Vec<&str> = JobStatus::KNOWN.iter().map(JobStatus::as_str).collect();
            return Err(Error::arg("status", format!("`{other}`: expected one of {}", known.join(", "))).into());
        }
    };
    let filter = JobFilter { sweep, status, equals };
    let text = py.detach(|| {
        crate::runtime()?.block_on(async {
            let reader = Db::open(&db).await?;
            let jobs = reader.jobs(&filter).await;
            reader.close().await;
            let (header, rows) = dha_db::table::results_table(&jobs?);
            Ok::<String, Error>(serde_json::json!({ "columns": header, "rows": rows }).to_string())
        })
    })?;
    Ok(text)
}

/// The metric points of `job` in `db` (of the attempt whose result was kept, else the latest,
/// or of `attempt`) as `[(step, name, value)]` JSON text, with the attempt.
#[pyfunction]
#[pyo3(signature = (db, job, attempt=None))]
pub fn metric_points(py: Python<'_>, db: PathBuf, job: i64, attempt: Option<i64>) -> PyResult<String> {
    let text = py.detach(|| {
        crate::runtime()?.block_on(async {
            let reader = Db::open(&db).await?;
            let found = async {
                let attempt = match attempt {
                    Some(a) => a,
                    None => match reader.metrics_attempt(job).await? {
                        Some(a) => a,
                        None => {
                            return Err(Error::new(
                                crate::errors::Kind::NotFound,
                                format!("no job {job} in {}", db.display()),
                            ));
                        }
                    },
                };
                let points = reader.metric_points(job, attempt, 0, i64::MAX).await?;
                let rows: Vec<serde_json::Value> =
                    points.into_iter().map(|p| serde_json::json!([p.step, p.name, p.value])).collect();
                Ok(serde_json::json!({ "attempt": attempt, "points": rows }).to_string())
            }
            .await;
            reader.close().await;
            found
        })
    })?;
    Ok(text)
}
