//! The storage contract, call by call, against a temporary-file database.

use std::time::Duration;

use dha_proto::{
    AttemptRef, Delivery, DeliveryAck, FailureKind, JobResult, MetricBatch, MetricPoint, Outcome, Sweep, WorkerHello,
};

use super::*;
use dha_db::{AttemptOutcome, Db, JobFilter, JobStatus, MetricCount};

struct Fixture {
    _dir: tempfile::TempDir,
    store: Store,
    reader: Db,
    writer: tokio::task::JoinHandle<()>,
    path: std::path::PathBuf,
}

async fn fixture() -> Fixture {
    fixture_with(Duration::from_secs(30)).await
}

async fn fixture_with(lease: Duration) -> Fixture {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("t.db");
    let config = StoreConfig { lease, ..StoreConfig::default() };
    let (store, task, reader) = open(&path, &config).await.unwrap();
    let writer = tokio::spawn(task.run());
    Fixture { _dir: dir, store, reader, writer, path }
}

const SWEEP: &str = r#"
name = "s"
seeds = [0, 1, 2]
max_attempts = 2
[base]
system = { kind = "noop", sleep_ms = 0, metric_points = 2 }
[axes]
hidden = [8, 16]
"#;

fn sweep(src: &str) -> Sweep {
    Sweep::parse("s.toml", src).unwrap()
}

fn hello(id: &str) -> WorkerHello {
    WorkerHello { worker_id: id.into(), host: "h".into(), pid: 1, slots: 2, release: "test".into(), capabilities: dha_test_support::capabilities() }
}

fn result(seed: f64) -> JobResult {
    JobResult {
        state_pred_loss: seed,
        mse: seed * seed,
        pred_loss_per_step: vec![seed, f64::NAN],
        dt: 1.0,
        epochs: 1,
        best_epoch: 1,
        best_val_loss: seed,
        train_seconds: 0.1,
        params: 10,
        state_dim: 2,
        latent_dim: 4,
        hidden: 8,
        eigenvalues: Vec::new(),
        observables: Vec::new(),
        energy: None,
        spectral_radius: None,
        resumed_epochs: None,
    }
}

fn points(n: u64) -> Vec<MetricPoint> {
    (0..n).map(|i| MetricPoint { step: i, name: "noop_value".into(), value: i as f64 }).collect()
}

fn done(worker: &str, a: AttemptRef, metric_count: u64) -> Delivery {
    Delivery {
        worker_id: worker.into(),
        job_id: a.job_id,
        attempt: a.attempt,
        outcome: Outcome::Done { result: result(1.0), model: None },
        metric_count,
        metrics: None,
        provenance: None,
    }
}

fn aref(l: &dha_proto::Lease) -> AttemptRef {
    AttemptRef { job_id: l.job_id, attempt: l.attempt }
}

/// Lets the writer apply what is queued (ingest does not wait).
async fn settle(store: &Store) {
    store.worker_alive("nobody", false).await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn submit_adds_jobs_once() {
    let f = fixture().await;
    let r = f.store.submit(sweep(SWEEP), "s.toml", SWEEP).await.unwrap();
    assert_eq!((r.added, r.existing), (6, 0));
    let r = f.store.submit(sweep(SWEEP), "s.toml", SWEEP).await.unwrap();
    assert_eq!((r.added, r.existing), (0, 6));
    let wider = SWEEP.replace("[0, 1, 2]", "[0, 1, 2, 3]");
    let r = f.store.submit(sweep(&wider), "s.toml", &wider).await.unwrap();
    assert_eq!((r.added, r.existing), (2, 6));
    let jobs = f.reader.jobs(&JobFilter::default()).await.unwrap();
    assert_eq!(jobs.len(), 8);
    assert!(jobs.iter().all(|j| j.status == "queued"));
    let hidden: Vec<_> = jobs
        .iter()
        .filter_map(|j| j.params.iter().find(|(k, _)| *k == "hidden"))
        .map(|(_, v)| v.as_i64().unwrap())
        .collect();
    assert_eq!(hidden.iter().filter(|&&h| h == 16).count(), 4);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn lease_needs_hello_and_hands_out_each_job_once() {
    let f = fixture().await;
    f.store.submit(sweep(SWEEP), "s.toml", SWEEP).await.unwrap();
    assert_eq!(f.store.lease("w1", 4).await.unwrap_err(), StoreError::UnknownWorker("w1".into()));
    f.store.hello(hello("w1")).await.unwrap();
    f.store.hello(hello("w2")).await.unwrap();
    let a = f.store.lease("w1", 4).await.unwrap();
    let b = f.store.lease("w2", 4).await.unwrap();
    assert_eq!((a.len(), b.len()), (4, 2));
    assert!(a.iter().chain(&b).all(|l| l.attempt == 1 && l.sweep == "s"));
    let ids: std::collections::BTreeSet<_> = a.iter().chain(&b).map(|l| l.job_id).collect();
    assert_eq!(ids.len(), 6, "a job was leased twice: {a:?} {b:?}");
    assert!(f.store.lease("w1", 4).await.unwrap().is_empty());
    let status = f.reader.status(Some("s")).await.unwrap();
    assert_eq!(status.sweeps[0].counts.running, 6);
    assert_eq!(status.workers.len(), 2);
    assert_eq!(status.workers[0].running, 4);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn deliver_is_exactly_once() {
    let f = fixture().await;
    f.store.submit(sweep(SWEEP), "s.toml", SWEEP).await.unwrap();
    f.store.hello(hello("w1")).await.unwrap();
    f.store.hello(hello("w2")).await.unwrap();
    let leases = f.store.lease("w1", 2).await.unwrap();
    let a = aref(&leases[0]);
    assert!(matches!(f.store.deliver(done("w2", a, 0), None).await.unwrap_err(), StoreError::NotHolder { .. }));
    assert_eq!(f.store.deliver(done("w1", a, 0), None).await.unwrap(), DeliveryAck::Committed);
    assert_eq!(f.store.deliver(done("w1", a, 0), None).await.unwrap(), DeliveryAck::Duplicate);
    let unknown = AttemptRef { job_id: 999, attempt: 1 };
    assert_eq!(f.store.deliver(done("w1", unknown, 0), None).await.unwrap_err(), StoreError::UnknownJob(999));
    let never = AttemptRef { job_id: a.job_id, attempt: 7 };
    assert!(matches!(f.store.deliver(done("w1", never, 0), None).await.unwrap_err(), StoreError::UnknownAttempt { .. }));
    let jobs = f.reader.jobs(&JobFilter::default()).await.unwrap();
    let job = jobs.iter().find(|j| j.id == a.job_id).unwrap();
    assert_eq!(job.status, "done");
    assert_eq!(job.result.as_ref().unwrap()["state_pred_loss"], 1.0);
    // NaN went in as null and comes back out as null.
    assert!(job.result.as_ref().unwrap()["pred_loss_per_step"][1].is_null());
    assert_eq!(f.reader.table_counts().await.unwrap().results, 1);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn metric_gaps_ask_for_a_resend() {
    let f = fixture().await;
    f.store.submit(sweep(SWEEP), "s.toml", SWEEP).await.unwrap();
    f.store.hello(hello("w1")).await.unwrap();
    f.store.hello(hello("w2")).await.unwrap();
    let a = aref(&f.store.lease("w1", 1).await.unwrap()[0]);
    let all = points(10);
    assert!(f.store.ingest(MetricBatch {
        worker_id: "w1".into(),
        job_id: a.job_id,
        attempt: a.attempt,
        points: all[..4].to_vec(),
    }));
    // Another worker's points for this attempt are dropped.
    assert!(f.store.ingest(MetricBatch {
        worker_id: "w2".into(),
        job_id: a.job_id,
        attempt: a.attempt,
        points: all.clone(),
    }));
    settle(&f.store).await;
    assert_eq!(f.store.deliver(done("w1", a, 10), None).await.unwrap(), DeliveryAck::NeedMetrics { stored: 4 });
    assert_eq!(f.reader.jobs(&JobFilter::default()).await.unwrap()[0].status, "running");
    let mut full = done("w1", a, 10);
    full.metrics = Some(all);
    assert_eq!(f.store.deliver(full, None).await.unwrap(), DeliveryAck::Committed);
    assert_eq!(f.reader.metric_counts().await.unwrap(), vec![MetricCount { job_id: a.job_id, attempt: 1, points: 10 }]);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn failures_are_final_and_retry_requeues_only_them() {
    let f = fixture().await;
    f.store.submit(sweep(SWEEP), "s.toml", SWEEP).await.unwrap();
    f.store.hello(hello("w1")).await.unwrap();
    let leases = f.store.lease("w1", 2).await.unwrap();
    let (a, b) = (aref(&leases[0]), aref(&leases[1]));
    let failed = Delivery {
        outcome: Outcome::Failed { kind: FailureKind::Diverged, error: "loss is NaN".into() },
        ..done("w1", a, 0)
    };
    assert_eq!(f.store.deliver(failed.clone(), None).await.unwrap(), DeliveryAck::Committed);
    assert_eq!(f.store.deliver(failed, None).await.unwrap(), DeliveryAck::Duplicate);
    f.store.deliver(done("w1", b, 0), None).await.unwrap();
    let filter = JobFilter { status: Some(JobStatus::Failed), ..JobFilter::default() };
    let failed_jobs = f.reader.jobs(&filter).await.unwrap();
    assert_eq!(failed_jobs.len(), 1);
    assert_eq!(failed_jobs[0].error.as_deref(), Some("diverged: loss is NaN"));
    assert_eq!(f.store.retry("nope", false).await.unwrap_err(), StoreError::UnknownSweep("nope".into()));
    assert_eq!(f.store.retry("s", false).await.unwrap(), 1);
    let again = f.store.lease("w1", 10).await.unwrap();
    assert_eq!(again.len(), 5);
    let retried = again.iter().find(|l| l.job_id == a.job_id).unwrap();
    assert_eq!(retried.attempt, 2);
    assert!(again.iter().all(|l| l.job_id != b.job_id));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn expiry_requeues_then_fails_after_max_attempts() {
    let f = fixture_with(Duration::from_millis(10)).await;
    f.store.submit(sweep(SWEEP), "s.toml", SWEEP).await.unwrap();
    f.store.hello(hello("w1")).await.unwrap();
    let first = aref(&f.store.lease("w1", 1).await.unwrap()[0]);
    // Renewed leases are not expired.
    assert!(f.store.renew("w1", vec![first]).await.unwrap().is_empty());
    let far = now_ms() + 60_000;
    assert_eq!(f.store.expire(far).await.unwrap(), vec![first]);
    assert_eq!(f.store.renew("w1", vec![first]).await.unwrap(), vec![first]);
    let second = aref(&f.store.lease("w1", 1).await.unwrap()[0]);
    assert_eq!((second.job_id, second.attempt), (first.job_id, 2));
    assert_eq!(f.store.expire(far).await.unwrap(), vec![second]);
    let jobs = f.reader.jobs(&JobFilter::default()).await.unwrap();
    let job = jobs.iter().find(|j| j.id == first.job_id).unwrap();
    assert_eq!(job.status, "failed");
    assert!(job.error.as_deref().unwrap().contains("gave up after 2 lost attempts"), "{:?}", job.error);
    // A late result of a lost attempt is still taken: the job is not done otherwise.
    assert_eq!(f.store.deliver(done("w1", second, 0), None).await.unwrap(), DeliveryAck::Committed);
    assert_eq!(f.store.deliver(done("w1", first, 0), None).await.unwrap(), DeliveryAck::Stale);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn late_result_supersedes_the_running_retry() {
    let f = fixture().await;
    f.store.submit(sweep(SWEEP), "s.toml", SWEEP).await.unwrap();
    f.store.hello(hello("w1")).await.unwrap();
    f.store.hello(hello("w2")).await.unwrap();
    let first = aref(&f.store.lease("w1", 1).await.unwrap()[0]);
    assert_eq!(f.store.worker_gone("w1").await.unwrap(), vec![first]);
    let second = aref(&f.store.lease("w2", 1).await.unwrap()[0]);
    assert_eq!(second.job_id, first.job_id);
    assert_eq!(f.store.deliver(done("w1", first, 0), None).await.unwrap(), DeliveryAck::Committed);
    assert_eq!(f.store.renew("w2", vec![second]).await.unwrap(), vec![second]);
    assert_eq!(f.store.deliver(done("w2", second, 0), None).await.unwrap(), DeliveryAck::Stale);
    let attempts = f.reader.attempts().await.unwrap();
    let outcomes: Vec<_> =
        attempts.iter().filter(|a| a.job_id == first.job_id).map(|a| a.outcome.clone().unwrap()).collect();
    assert_eq!(outcomes, [AttemptOutcome::Done, AttemptOutcome::Superseded]);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn release_requeues_without_using_the_budget() {
    let f = fixture().await;
    f.store.submit(sweep(SWEEP), "s.toml", SWEEP).await.unwrap();
    f.store.hello(hello("w1")).await.unwrap();
    let a = aref(&f.store.lease("w1", 1).await.unwrap()[0]);
    let released = Delivery { outcome: Outcome::Released, ..done("w1", a, 5) };
    assert_eq!(f.store.deliver(released, None).await.unwrap(), DeliveryAck::Committed);
    let again = f.store.lease("w1", 1).await.unwrap();
    assert_eq!((again[0].job_id, again[0].attempt), (a.job_id, 2));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cancel_stops_queued_and_running_jobs() {
    let f = fixture().await;
    f.store.submit(sweep(SWEEP), "s.toml", SWEEP).await.unwrap();
    f.store.hello(hello("w1")).await.unwrap();
    let a = aref(&f.store.lease("w1", 1).await.unwrap()[0]);
    assert_eq!(f.store.cancel("s").await.unwrap(), 6);
    assert_eq!(f.store.renew("w1", vec![a]).await.unwrap(), vec![a]);
    assert_eq!(f.store.deliver(done("w1", a, 0), None).await.unwrap(), DeliveryAck::Stale);
    assert!(f.store.lease("w1", 10).await.unwrap().is_empty());
    assert_eq!(f.store.retry("s", false).await.unwrap(), 0);
    assert_eq!(f.store.retry("s", true).await.unwrap(), 6);
    assert_eq!(f.store.cancel("zzz").await.unwrap_err(), StoreError::UnknownSweep("zzz".into()));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn restart_keeps_running_attempts_deliverable() {
    let f = fixture().await;
    f.store.submit(sweep(SWEEP), "s.toml", SWEEP).await.unwrap();
    f.store.hello(hello("w1")).await.unwrap();
    let a = aref(&f.store.lease("w1", 1).await.unwrap()[0]);
    let Fixture { _dir, store, reader, writer, path } = f;
    drop(store);
    writer.await.unwrap();
    reader.close().await;
    let (store, task, reader) = open(&path, &StoreConfig::default()).await.unwrap();
    tokio::spawn(task.run());
    assert_eq!(store.recover().await.unwrap(), 1);
    assert!(!reader.status(None).await.unwrap().workers[0].alive);
    assert!(store.expire(now_ms()).await.unwrap().is_empty());
    assert_eq!(store.deliver(done("w1", a, 0), None).await.unwrap(), DeliveryAck::Committed);
    let summary = reader.summary("s").await.unwrap();
    assert_eq!(summary.len(), 2);
    assert_eq!(summary[0].params, vec![("hidden".to_owned(), "8".to_owned())]);
    assert_eq!((summary[0].jobs, summary[0].done), (3, 1));
    assert_eq!(summary[0].mean, Some(1.0));
    assert_eq!(summary[0].std, None);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_restarted_worker_loses_its_running_attempts() {
    let f = fixture().await;
    f.store.submit(sweep(SWEEP), "s.toml", SWEEP).await.unwrap();
    f.store.hello(hello("w1")).await.unwrap();
    let a = aref(&f.store.lease("w1", 1).await.unwrap()[0]);
    // The same process again changes nothing.
    f.store.hello(hello("w1")).await.unwrap();
    assert!(f.store.renew("w1", vec![a]).await.unwrap().is_empty());
    let restarted = WorkerHello { pid: 2, ..hello("w1") };
    f.store.hello(restarted).await.unwrap();
    assert_eq!(f.store.renew("w1", vec![a]).await.unwrap(), vec![a]);
    let attempts = f.reader.attempts().await.unwrap();
    assert_eq!(attempts[0].outcome, Some(AttemptOutcome::Lost));
    assert!(attempts[0].error.as_deref().unwrap().contains("restarted"));
    let again = f.store.lease("w1", 1).await.unwrap();
    assert_eq!((again[0].job_id, again[0].attempt), (a.job_id, 2));
}
