//! Every query against a database written by the real coordinator's store; databases of other
//! schema versions, files that are not results databases and rows that do not decode.

use std::path::Path;

use dha_coordinator::store::{Store, StoreConfig, open};
use dha_db::{
    AttemptOutcome, Db, DbError, FilterError, JobFilter, JobPageQuery, JobStatus, MetricCount, NoModel, SchemaError,
    Sort,
};
use dha_proto::{
    AttemptRef, BlobRef, Delivery, Eigenvalue, FailureKind, JobResult, MetricBatch, MetricPoint, Outcome, Sweep,
    WorkerHello,
};
use dha_test_support::TempDb;
use sqlx::{ConnectOptions, Connection};

const SWEEP: &str = r#"
name = "s"
description = "read fixture"
seeds = [0, 1, 2]
[base]
system = { kind = "noop", sleep_ms = 0, metric_points = 3 }
[axes]
hidden = [8, 16]
[plot]
x = "hidden"
"#;

fn result(seed: f64) -> JobResult {
    JobResult {
        state_pred_loss: seed + 1.0,
        mse: seed * seed,
        pred_loss_per_step: vec![seed, seed + 0.5],
        dt: 0.1,
        epochs: 3,
        best_epoch: 2,
        best_val_loss: seed,
        train_seconds: 0.1,
        params: 10,
        state_dim: 2,
        latent_dim: 4,
        hidden: 8,
        eigenvalues: vec![Eigenvalue { re: 0.5, im: 0.1, isotypic: "A".into() }],
        observables: Vec::new(),
        energy: None,
        spectral_radius: Some(0.5),
        resumed_epochs: None,
    }
}

/// The stand-in model file the first done job delivers.
const MODEL: &[u8] = b"a model file's bytes";

fn points(n: u64) -> Vec<MetricPoint> {
    (0..n).map(|i| MetricPoint { step: i, name: "train_loss".into(), value: 1.0 / (i + 1) as f64 }).collect()
}

async fn deliver(store: &Store, a: AttemptRef, outcome: Outcome, metric_count: u64, model: Option<Vec<u8>>) {
    let d =
        Delivery { worker_id: "w1".into(), job_id: a.job_id, attempt: a.attempt, outcome, metric_count, metrics: None, provenance: None };
    store.deliver(d, model).await.unwrap();
}

/// The sweep `s` (6 jobs, written by the coordinator's store): 3 done with 3 metric points
/// each (the first with a model), 1 failed, 1 running with 2 points, 1 queued. The writer is
/// stopped before it returns.
async fn fixture() -> TempDb {
    let db = TempDb::new("results.db");
    let (store, task, reader) = open(db.path(), &StoreConfig::default()).await.unwrap();
    let writer = tokio::spawn(task.run());
    store.submit(Sweep::parse("s.toml", SWEEP).unwrap(), "s.toml", SWEEP).await.unwrap();
    let hello =
        WorkerHello { worker_id: "w1".into(), host: "node-a".into(), pid: 42, slots: 4, release: "test".into(), capabilities: dha_test_support::capabilities() };
    store.hello(hello).await.unwrap();
    let leases = store.lease("w1", 5).await.unwrap();
    for (i, lease) in leases.iter().enumerate() {
        let a = AttemptRef { job_id: lease.job_id, attempt: lease.attempt };
        let batch = |p| MetricBatch { worker_id: "w1".into(), job_id: a.job_id, attempt: a.attempt, points: p };
        match i {
            0..=2 => {
                store.ingest_wait(batch(points(3))).await.unwrap();
                let model = (i == 0).then(|| BlobRef { sha256: dha_coordinator::store::sha256_hex(MODEL), size: MODEL.len() as u64 });
                let outcome = Outcome::Done { result: result(lease.spec.seed as f64), model };
                deliver(&store, a, outcome, 3, (i == 0).then(|| MODEL.to_vec())).await;
            }
            3 => {
                let outcome = Outcome::Failed { kind: FailureKind::Diverged, error: "loss is NaN".into() };
                deliver(&store, a, outcome, 0, None).await;
            }
            _ => store.ingest_wait(batch(points(2))).await.unwrap(),
        }
    }
    reader.close().await;
    drop(store);
    writer.await.unwrap();
    db
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_query_reads_what_the_coordinator_wrote() {
    let file = fixture().await;
    let db = Db::open(file.path()).await.unwrap();

    let status = db.status(None).await.unwrap();
    let c = &status.sweeps[0].counts;
    assert_eq!((c.queued, c.running, c.done, c.failed, c.cancelled), (1, 1, 3, 1, 0));
    let w = &status.workers[0];
    assert_eq!((w.worker_id.as_str(), w.host.as_str(), w.slots, w.running, w.completed), ("w1", "node-a", 4, 1, 3));
    assert!(matches!(db.status(Some("nope")).await.unwrap_err(), DbError::UnknownSweep(s) if s == "nope"));

    let counts = db.table_counts().await.unwrap();
    assert_eq!((counts.sweeps, counts.jobs, counts.attempts, counts.workers), (1, 6, 5, 1));
    assert_eq!((counts.metrics, counts.results), (11, 3));

    let jobs = db.jobs(&JobFilter::default()).await.unwrap();
    assert_eq!(jobs.len(), 6);
    assert!(jobs.windows(2).all(|w| w[0].id < w[1].id));
    let done: Vec<_> = jobs.iter().filter(|j| j.status == JobStatus::Done).collect();
    assert_eq!(done.len(), 3);
    for j in &done {
        assert_eq!(j.result.as_ref().unwrap()["state_pred_loss"], j.seed as f64 + 1.0);
        assert_eq!(j.state_pred_loss, Some(j.seed as f64 + 1.0));
        assert_eq!((j.worker_id.as_deref(), j.result_attempt), (Some("w1"), Some(1)));
        assert!(j.params.iter().any(|(k, v)| *k == "hidden" && (v == 8 || v == 16)), "{:?}", j.params);
        assert!(j.params.iter().any(|(k, v)| *k == "system" && v == "noop"));
    }
    let failed = jobs.iter().find(|j| j.status == JobStatus::Failed).unwrap();
    assert!(failed.error.as_deref().unwrap().contains("loss is NaN"), "{failed:?}");
    assert_eq!(failed.result, None);

    let summary = db.summary("s").await.unwrap();
    assert_eq!(summary.len(), 2);
    assert_eq!(summary[0].params, vec![("hidden".to_owned(), "8".to_owned())]);
    assert_eq!(summary.iter().map(|s| s.jobs).sum::<u64>(), 6);
    assert_eq!(summary.iter().map(|s| s.done).sum::<u64>(), 3);

    let attempts = db.attempts().await.unwrap();
    assert_eq!(attempts.len(), 5);
    assert_eq!(attempts.iter().filter(|a| a.outcome == Some(AttemptOutcome::Done)).count(), 3);
    assert_eq!(attempts.iter().filter(|a| a.outcome.is_none()).count(), 1);
    let metric_counts = db.metric_counts().await.unwrap();
    assert_eq!(metric_counts.iter().map(|m| m.points).sum::<i64>(), 11);
    let running = jobs.iter().find(|j| j.status == JobStatus::Running).unwrap();
    assert!(metric_counts.contains(&MetricCount { job_id: running.id, attempt: 1, points: 2 }));

    let job = db.job(done[0].id).await.unwrap().unwrap();
    assert_eq!(
        (job.sweep.as_str(), job.status.clone(), job.attempts, job.result_attempt),
        ("s", JobStatus::Done, 1, Some(1))
    );
    assert_eq!(job.spec.value().unwrap()["system"]["kind"], "noop");
    assert_eq!(job.result.unwrap().decode::<JobResult>().unwrap().best_epoch, 2);
    assert!(db.job(999).await.unwrap().is_none());
    let tried = db.job_attempts(failed.id).await.unwrap();
    assert_eq!(tried.len(), 1);
    assert_eq!((tried[0].host.as_deref(), tried[0].outcome.clone()), (Some("node-a"), Some(AttemptOutcome::Failed)));
    assert!(tried[0].ended_at.is_some() && tried[0].deadline > tried[0].started_at);
    assert_eq!(db.metrics_attempt(running.id).await.unwrap(), Some(1));
    let pts = db.metric_points(running.id, 1, 1, 100).await.unwrap();
    assert_eq!(pts.iter().map(|p| p.step).collect::<Vec<_>>(), [1]);
    assert_eq!(pts[0].value, Some(0.5));
    assert!(db.metric_points(running.id, 1, 0, 1).await.unwrap().len() == 1);

    let store = db.model_store().await.unwrap();
    assert_eq!((store.models, store.bytes, store.results_with_model), (1, MODEL.len() as u64, 1));
    assert_eq!(status.models, store);
    let with_model: Vec<_> = done.iter().filter(|j| j.model_sha256.is_some()).collect();
    assert_eq!(with_model.len(), 1);
    let (sha, bytes) = db.job_model(with_model[0].id).await.unwrap().unwrap();
    assert_eq!((sha.as_str(), bytes.as_slice()), (with_model[0].model_sha256.as_deref().unwrap(), MODEL));
    let detail = db.job(with_model[0].id).await.unwrap().unwrap();
    assert_eq!(detail.model.map(|m| m.size), Some(MODEL.len() as u64));
    assert_eq!(detail.spectral_radius, Some(0.5));
    let without = done.iter().find(|j| j.model_sha256.is_none()).unwrap();
    assert_eq!(db.job_model(without.id).await.unwrap(), Err(NoModel::NotKept(without.id)));
    assert!(matches!(db.job_model(failed.id).await.unwrap(), Err(NoModel::NoResult { status, .. }) if status == "failed"));
    assert_eq!(db.job_model(999).await.unwrap(), Err(NoModel::NoJob(999)));
    assert_eq!(db.attempt_holder(running.id, 1).await.unwrap().as_deref(), Some("w1"));
    assert_eq!(db.attempt_holder(running.id, 2).await.unwrap(), None);
    assert_eq!(db.checkpoint_piece(running.id, 0, 10).await.unwrap(), None);
    assert!(attempts.iter().all(|a| a.resumed.is_none()));
    assert_eq!(status.sweeps[0].resumed, dha_proto::ResumeCounts::default());

    let workers = db.workers().await.unwrap();
    assert_eq!((workers[0].pid, workers[0].release.as_str(), workers[0].alive), (42, "test", true));
    assert_eq!(db.workers_alive().await.unwrap(), 1);

    let ids = db.sweep_ids().await.unwrap();
    let progress = db.sweep_progress(ids[0], 0, 0).await.unwrap().unwrap();
    assert_eq!((progress.name.as_str(), progress.description.as_deref()), ("s", Some("read fixture")));
    assert_eq!((progress.done_since, progress.workers), (3, 1));
    let per: Vec<(JobStatus, i64)> = progress.counts.iter().map(|c| (c.status.clone(), c.jobs)).collect();
    for want in [(JobStatus::Done, 3), (JobStatus::Failed, 1), (JobStatus::Running, 1), (JobStatus::Queued, 1)] {
        assert!(per.contains(&want), "{per:?}");
    }
    assert_eq!(db.sweep_progress(ids[0], i64::MAX, 0).await.unwrap().unwrap().done_since, 0);
    assert!(db.sweep_progress(99, 0, 0).await.unwrap().is_none());
    let file = db.sweep_file(ids[0]).await.unwrap().unwrap();
    assert_eq!((file.name.as_str(), file.file_name.as_str(), file.source.as_str()), ("s", "s.toml", SWEEP));

    let stored = db.stored_sweeps(None).await.unwrap();
    assert_eq!(stored.len(), 1);
    assert_eq!(stored[0].jobs.len(), 6);
    let decoded = stored[0].jobs.iter().filter(|j| matches!(j.result, Some(Ok(_)))).count();
    assert_eq!(decoded, 3);
    assert!(stored[0].jobs.iter().all(|j| j.spec.is_ok()));
    assert!(db.stored_sweeps(Some("other")).await.unwrap().is_empty());
    db.close().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn filters_and_sorts_are_typed_and_checked() {
    let file = fixture().await;
    let db = Db::open(file.path()).await.unwrap();
    let by = |k: &str, v: &str| JobFilter { equals: vec![(k.into(), v.into())], ..JobFilter::default() };
    assert_eq!(db.jobs(&by("hidden", "16")).await.unwrap().len(), 3);
    assert_eq!(db.jobs(&by("model.hidden", "8")).await.unwrap().len(), 3);
    assert_eq!(db.jobs(&by("lr", "0.001")).await.unwrap().len(), 6);
    assert_eq!(db.jobs(&by("system", "noop")).await.unwrap().len(), 6);
    assert_eq!(db.jobs(&by("seed", "1")).await.unwrap().len(), 2);
    assert_eq!(db.jobs(&by("job", "2")).await.unwrap()[0].id, 2);
    assert_eq!(db.jobs(&by("group", "x' OR 1=1 --")).await.unwrap().len(), 0, "values are bound");
    let failed = JobFilter { status: Some(JobStatus::Failed), sweep: Some("s".into()), ..JobFilter::default() };
    assert_eq!(db.jobs(&failed).await.unwrap().len(), 1);
    let e = db.jobs(&by("colour", "red")).await.unwrap_err();
    assert!(
        matches!(&e, DbError::Filter(FilterError::UnknownKey { key, known }) if key == "colour" && known.contains(&"config_hash")),
        "{e}"
    );
    let e = db.jobs(&by("hidden", "wide")).await.unwrap_err();
    assert_eq!(e.to_string(), "filter hidden=wide: `hidden` is an integer");

    let sweep = db.sweep_ids().await.unwrap()[0];
    let page = |q: JobPageQuery| {
        let db = db.clone();
        async move { db.job_page(sweep, &q).await }
    };
    let q = || JobPageQuery {
        limit: 100,
        columns: vec!["hidden".into()],
        metric: "state_pred_loss".into(),
        ..JobPageQuery::default()
    };
    let all = page(q()).await.unwrap();
    assert_eq!((all.matching, all.rows.len()), (6, 6));
    assert!(all.rows.iter().all(|r| r.params.len() == 1 && r.params[0].0 == "hidden"));
    let desc = page(JobPageQuery { sort: Sort::Metric, descending: true, status: Some(JobStatus::Done), ..q() })
        .await
        .unwrap();
    let metrics: Vec<f64> = desc.rows.iter().map(|r| r.metric.unwrap()).collect();
    assert_eq!(metrics, [3.0, 2.0, 1.0]);
    let wide = page(JobPageQuery { filters: vec![("hidden".into(), "16".into())], limit: 2, ..q() }).await.unwrap();
    assert_eq!((wide.matching, wide.rows.len()), (3, 2));
    let by_seed = page(JobPageQuery { sort: Sort::Key("seed".into()), ..q() }).await.unwrap();
    assert!(by_seed.rows.windows(2).all(|w| w[0].seed <= w[1].seed));
    // Only PARAMS columns are selected, whatever the caller hands over.
    let foreign = page(JobPageQuery { columns: vec!["spec".into(), "hidden; DROP TABLE jobs".into()], ..q() }).await;
    assert!(foreign.unwrap().rows.iter().all(|r| r.params.is_empty()));
    let e = page(JobPageQuery { sort: Sort::Key("config_hash".into()), ..q() }).await.unwrap_err();
    assert!(e.to_string().starts_with("unknown column `config_hash`"), "{e}");
    db.close().await;
}

fn write_conn(path: &Path) -> sqlx::sqlite::SqliteConnectOptions {
    sqlx::sqlite::SqliteConnectOptions::new().filename(path).create_if_missing(true)
}

/// Runs `sql` on a connection of its own, closed (and so checkpointed) before it returns.
async fn execute(path: &Path, sql: &str) {
    let mut conn = write_conn(path).connect().await.unwrap();
    sqlx::raw_sql(sqlx::AssertSqlSafe(sql.to_owned())).execute(&mut conn).await.unwrap();
    conn.close().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn other_schema_versions_are_refused_with_what_to_do() {
    let supported = dha_db::schema::supported_version();
    // Newer: a migration this release does not know was applied.
    let newer = fixture().await;
    execute(
        newer.path(),
        &format!(
            "INSERT INTO _sqlx_migrations (version, description, success, checksum, execution_time) \
             VALUES ({}, 'from the future', 1, x'00', 0)",
            supported + 1
        ),
    )
    .await;
    let e = Db::open(newer.path()).await.unwrap_err();
    assert!(matches!(&e, DbError::Schema(SchemaError::Newer { found, .. }) if *found == supported + 1), "{e}");
    let text = e.to_string();
    assert!(
        text.contains(&format!("version {}", supported + 1)) && text.contains(&format!("version {supported}")),
        "{text}"
    );
    // The coordinator refuses it too, and leaves it as it was.
    let before = std::fs::read(newer.path()).unwrap();
    let e = open(newer.path(), &StoreConfig::default()).await.unwrap_err().to_string();
    assert!(e.contains("newer") && e.contains(&format!("version {}", supported + 1)), "{e}");
    assert_eq!(std::fs::read(newer.path()).unwrap(), before);

    // Older: every migration but the last.
    let older = TempDb::new("older.db");
    let all: Vec<_> = dha_db::MIGRATOR.iter().cloned().collect();
    let first = sqlx::migrate::Migrator::with_migrations(all[..all.len() - 1].to_vec());
    let mut conn = write_conn(older.path()).connect().await.unwrap();
    first.run(&mut conn).await.unwrap();
    conn.close().await.unwrap();
    let e = Db::open(older.path()).await.unwrap_err();
    assert!(matches!(&e, DbError::Schema(SchemaError::Older { found, .. }) if *found == supported - 1), "{e}");
    assert!(e.to_string().contains(&format!("dha coordinator --db {}", older.path().display())), "{e}");
    // Doing what it says makes it readable.
    let (store, task, reader) = open(older.path(), &StoreConfig::default()).await.unwrap();
    let writer = tokio::spawn(task.run());
    reader.close().await;
    drop(store);
    writer.await.unwrap();
    assert_eq!(Db::open(older.path()).await.unwrap().table_counts().await.unwrap().jobs, 0);

    // A migration that did not complete.
    let dirty = fixture().await;
    execute(dirty.path(), &format!("UPDATE _sqlx_migrations SET success = 0 WHERE version = {supported}")).await;
    let e = Db::open(dirty.path()).await.unwrap_err();
    assert!(matches!(e, DbError::Schema(SchemaError::Incomplete { version, .. }) if version == supported), "{e}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn files_that_are_not_results_databases_are_refused() {
    let dir = TempDb::new("missing.db");
    let e = Db::open(dir.path()).await.unwrap_err().to_string();
    assert!(e.starts_with("no results database at") && e.contains("dha run"), "{e}");
    let other = dir.dir().join("other.db");
    execute(&other, "CREATE TABLE notes (text TEXT)").await;
    let e = Db::open(&other).await.unwrap_err();
    assert!(matches!(e, DbError::NotResults { .. }), "{e}");
    let text = dir.dir().join("text.db");
    std::fs::write(&text, "not a database at all, but long enough to have a header of sorts......").unwrap();
    assert!(Db::open(&text).await.is_err());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_value_of_another_type_is_an_error_naming_its_column_not_a_panic() {
    let file = fixture().await;
    // A foreign writer: a worker's slots as text, a worker's host as a blob.
    execute(file.path(), "UPDATE workers SET slots = 'many', host = x'00ff'").await;
    let db = Db::open(file.path()).await.unwrap();
    for e in [db.workers().await.unwrap_err(), db.status(None).await.unwrap_err()] {
        assert!(matches!(e, DbError::Decode(_)), "{e}");
        let text = e.to_string();
        assert!(text.contains("`host`") || text.contains("`slots`"), "{text}");
    }
    // The rest of the database still reads.
    assert_eq!(db.jobs(&JobFilter::default()).await.unwrap().len(), 6);
    db.close().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_pool_cannot_write() {
    let file = fixture().await;
    let db = Db::open(file.path()).await.unwrap();
    for sql in ["DELETE FROM jobs", "UPDATE jobs SET status = 'queued'", "CREATE TABLE x (y)"] {
        let err = sqlx::query(sql).execute(db.pool()).await.expect_err(sql).to_string();
        assert!(err.contains("readonly") || err.contains("read-only"), "{sql}: {err}");
    }
    db.close().await;
}
