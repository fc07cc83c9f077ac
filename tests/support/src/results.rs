//! A results database read from a test's (synchronous) code through the read layer, one
//! read-only pool per call, so a coordinator may be writing it meanwhile.

use std::collections::BTreeMap;
use std::path::Path;
use std::time::Duration;

use dha_db::{AttemptDetail, AttemptRow, Db, JobFilter, JobRecord, TableCounts};
use dha_proto::JobCounts;

use crate::wait_for;

fn read<T>(db: &Path, f: impl AsyncFnOnce(&Db) -> T) -> T {
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().expect("a runtime");
    rt.block_on(async {
        let r = Db::open(db).await.unwrap_or_else(|e| panic!("{e}"));
        let out = f(&r).await;
        r.close().await;
        out
    })
}

pub fn table_counts(db: &Path) -> TableCounts {
    read(db, async |r| r.table_counts().await.expect("table counts"))
}

/// Every attempt; none before the database exists.
pub fn attempts(db: &Path) -> Vec<AttemptRow> {
    if !db.exists() {
        return Vec::new();
    }
    read(db, async |r| r.attempts().await.expect("attempts"))
}

/// The attempts of job `job` with their hosts, times and where they resumed from.
pub fn job_attempts(db: &Path, job: i64) -> Vec<AttemptDetail> {
    read(db, async |r| r.job_attempts(job).await.expect("job attempts"))
}

/// The attempts `worker` runs now.
pub fn open_attempts_of(db: &Path, worker: &str) -> Vec<AttemptRow> {
    attempts(db).into_iter().filter(|a| a.worker_id == worker && a.outcome.is_none()).collect()
}

/// Metric points stored per `(job, attempt)`.
pub fn metric_counts(db: &Path) -> BTreeMap<(i64, i64), i64> {
    read(db, async |r| r.metric_counts().await.expect("metric counts"))
        .into_iter()
        .map(|m| ((m.job_id, m.attempt), m.points))
        .collect()
}

/// The jobs of `sweep`, by id.
pub fn jobs(db: &Path, sweep: &str) -> Vec<JobRecord> {
    let filter = JobFilter { sweep: Some(sweep.into()), ..JobFilter::default() };
    read(db, async |r| r.jobs(&filter).await.expect("jobs"))
}

/// `sweep`'s jobs per status; all zero before the database or the sweep exists.
pub fn status_counts(db: &Path, sweep: &str) -> JobCounts {
    if !db.exists() {
        return JobCounts::default();
    }
    read(db, async |r| r.status(Some(sweep)).await.map(|s| s.sweeps[0].counts.clone()).unwrap_or_default())
}

/// Waits until `sweep` has jobs and none of them is queued or running; its counts then.
pub fn wait_finished(db: &Path, sweep: &str, timeout: Duration) -> JobCounts {
    let mut last = JobCounts::default();
    wait_for(&format!("sweep {sweep} to finish"), timeout, || {
        last = status_counts(db, sweep);
        last.total() > 0 && last.finished()
    });
    last
}
