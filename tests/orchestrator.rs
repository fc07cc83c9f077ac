//! End-to-end tests of the orchestrator: real `dha coordinator` and `dha worker` processes on
//! loopback, a real SQLite file, no-op jobs. Each test has its own port, namespace and
//! temporary directory; every child process is killed when its test ends, pass or fail.

use std::collections::BTreeSet;
use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use dha_db::{AttemptOutcome, AttemptRow};
use dha_test_support::deployment::noop_sweep;
use dha_test_support::{Deployment, wait_for, wait_until};
use serde_json::Value;

const DHA: &str = env!("CARGO_BIN_EXE_dha");

fn cluster(test: &str) -> Deployment {
    Deployment::new(DHA, test)
}

/// A multi-threaded runtime for the tests' own Zenoh sessions (Zenoh needs one).
fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap()
}

/// Starts a one-slot worker `worker`, launches the no-op sweep `name` and waits until the
/// worker holds one of its jobs; returns that attempt.
fn worker_holding_a_job(
    c: &mut Deployment,
    worker: &str,
    name: &str,
    seeds: usize,
    sleep_ms: u64,
    points: u64,
) -> AttemptRow {
    c.start_worker(worker, &["--slots", "1"]);
    let sweep = c.write(&format!("{name}.toml"), &noop_sweep(name, seeds, sleep_ms, points, ""));
    assert!(c.launch(&sweep, &[]).status.success());
    wait_until(&format!("{worker} to hold a job"), Duration::from_secs(20), || c.open_attempts_of(worker).pop())
}

/// Every job done once: one result, exactly one `done` attempt (the result's), every metric
/// point of that attempt stored.
fn assert_exactly_once(c: &Deployment, jobs: usize, points: i64) -> Vec<Value> {
    let results = c.results_json(&[]);
    assert_eq!(results.len(), jobs);
    assert!(results.iter().all(|j| j["status"] == "done"), "{results:#?}");
    let counts = c.counts();
    assert_eq!(counts.results as usize, jobs);
    let attempts = c.attempts();
    let metrics = c.metric_counts();
    for j in &results {
        let id = j["job_id"].as_i64().unwrap();
        let done: Vec<&AttemptRow> =
            attempts.iter().filter(|a| a.job_id == id && a.outcome == Some(AttemptOutcome::Done)).collect();
        assert_eq!(done.len(), 1, "job {id}: {attempts:#?}");
        assert_eq!(done[0].attempt, j["result_attempt"].as_i64().unwrap());
        assert_eq!(j["result"]["state_pred_loss"], j["seed"].as_f64().unwrap());
        assert_eq!(metrics.get(&(id, done[0].attempt)).copied().unwrap_or(0), points, "metric points of job {id}");
    }
    assert!(attempts.iter().all(|a| a.outcome.is_some()), "{attempts:#?}");
    results
}

#[test]
fn two_workers_complete_a_sweep_exactly_once() {
    let mut c = cluster("happy");
    c.start_coordinator(&["--lease-secs", "10"]);
    c.start_worker("w1", &["--slots", "2"]);
    c.start_worker("w2", &["--slots", "2"]);
    let sweep = c.write("happy.toml", &noop_sweep("happy", 12, 40, 25, "[axes]\nhidden = [8, 16]\n"));
    let out = c.launch(&sweep, &["--wait"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stdout).contains("24 jobs added"));
    let results = assert_exactly_once(&c, 24, 25);
    assert_eq!(c.counts().metrics, 24 * 25);
    let by_worker: BTreeSet<&str> = results.iter().map(|j| j["worker_id"].as_str().unwrap()).collect();
    assert_eq!(by_worker, BTreeSet::from(["w1", "w2"]));
    assert!(results.iter().all(|j| j["attempts"] == 1));
    // Submitting again adds nothing.
    let out = c.launch(&sweep, &[]);
    assert!(String::from_utf8_lossy(&out.stdout).contains("0 jobs added, 24 already known"));
    // Filters, status and the other formats.
    let c5 = c.results_json(&["--filter", "hidden=16", "--filter", "seed=3"]);
    assert_eq!(c5.len(), 1);
    let out = c.client("status", &["--json"]);
    assert!(out.status.success());
    let status: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(status["sweeps"][0]["done"], 24);
    let csv = Command::new(DHA).args(["results", "--db", c.db.to_str().unwrap(), "--format", "csv"]).output().unwrap();
    assert_eq!(String::from_utf8_lossy(&csv.stdout).lines().count(), 25);
    let bad =
        Command::new(DHA).args(["results", "--db", c.db.to_str().unwrap(), "--filter", "colour=red"]).output().unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("unknown filter key `colour`"));
}

#[test]
fn a_third_worker_attached_mid_sweep_gets_jobs() {
    let mut c = cluster("third");
    c.start_coordinator(&["--lease-secs", "2", "--grace-secs", "1"]);
    c.start_worker("w1", &["--slots", "1"]);
    c.start_worker("w2", &["--slots", "1"]);
    // 30 jobs of 400 ms on two one-slot workers: at 3 done, more than 5 s of work is left.
    let sweep = c.write("third.toml", &noop_sweep("third", 30, 400, 3, ""));
    assert!(c.launch(&sweep, &[]).status.success());
    wait_for("a few jobs done", Duration::from_secs(30), || c.status_counts("third").done >= 3);
    // The first two workers stop mid-sweep (SIGSTOP: attached, but running nothing more), so
    // from here on only a worker that attaches now can finish a job: the jobs they hold expire
    // and the queued ones wait. Whatever the machine's speed, the sweep then finishes only if
    // the newcomer gets jobs.
    c.worker("w1").signal("STOP");
    c.worker("w2").signal("STOP");
    let at_stop = c.status_counts("third");
    assert!(!at_stop.finished(), "the sweep finished before the first workers were stopped: {at_stop:?}");
    c.start_worker("w3", &["--slots", "1"]);
    c.wait_finished("third", Duration::from_secs(60));
    let results = assert_exactly_once(&c, 30, 3);
    let by = |w: &str| results.iter().filter(|j| j["worker_id"] == w).count();
    assert!(by("w3") >= (at_stop.queued as usize).max(1), "w3 did {} jobs; at the stop: {at_stop:?}", by("w3"));
    assert_eq!(by("w1") + by("w2") + by("w3"), 30);
    // The stopped workers' jobs were taken from them, not waited for.
    let attempts = c.attempts();
    let taken: Vec<&AttemptRow> =
        attempts.iter().filter(|a| a.worker_id != "w3" && a.outcome != Some(AttemptOutcome::Done)).collect();
    assert!(
        taken.iter().all(|a| matches!(a.outcome, Some(AttemptOutcome::Expired | AttemptOutcome::Lost))),
        "{taken:#?}"
    );
}

#[test]
fn a_killed_worker_s_job_is_requeued_and_completed_by_the_other() {
    let mut c = cluster("kill9");
    c.start_coordinator(&["--lease-secs", "10", "--grace-secs", "1"]);
    let held = worker_holding_a_job(&mut c, "victim", "kill9", 6, 800, 16);
    c.start_worker("survivor", &["--slots", "1"]);
    c.worker("victim").kill9();
    c.wait_finished("kill9", Duration::from_secs(60));
    assert_exactly_once(&c, 6, 16);
    let attempts = c.attempts();
    let lost = attempts.iter().find(|a| a.job_id == held.job_id && a.attempt == held.attempt).unwrap();
    assert_eq!(lost.outcome, Some(AttemptOutcome::Lost), "{attempts:#?}");
    assert!(lost.error.as_deref().unwrap().contains("disappeared"));
    let redone = attempts.iter().find(|a| a.job_id == held.job_id && a.outcome == Some(AttemptOutcome::Done)).unwrap();
    assert_eq!(redone.worker_id, "survivor");
    assert_eq!(redone.attempt, held.attempt + 1);
}

#[test]
fn a_hung_worker_is_detected_through_its_lease() {
    let mut c = cluster("sigstop");
    c.start_coordinator(&["--lease-secs", "2", "--grace-secs", "1"]);
    let held = worker_holding_a_job(&mut c, "hung", "stop", 4, 600, 6);
    c.workers["hung"].signal("STOP");
    c.start_worker("healthy", &["--slots", "1"]);
    c.wait_finished("stop", Duration::from_secs(60));
    let attempts = c.attempts();
    let expired = attempts.iter().find(|a| a.job_id == held.job_id && a.attempt == held.attempt).unwrap();
    assert_eq!(expired.outcome, Some(AttemptOutcome::Expired), "{attempts:#?}");
    assert!(expired.error.as_deref().unwrap().contains("lease expired"));
    // Woken up, the hung worker learns its lease is gone; whatever it delivers is stale.
    c.workers["hung"].signal("CONT");
    wait_for("the woken worker's spool to drain", Duration::from_secs(20), || c.spooled() == 0);
    assert_exactly_once(&c, 4, 6);
}

#[test]
fn a_restarted_coordinator_resumes_and_gets_what_was_delivered_meanwhile() {
    let mut c = cluster("restart");
    c.start_coordinator(&["--lease-secs", "10", "--grace-secs", "3"]);
    c.start_worker("w1", &["--slots", "2"]);
    c.start_worker("w2", &["--slots", "2"]);
    let sweep = c.write("restart.toml", &noop_sweep("restart", 16, 700, 10, ""));
    assert!(c.launch(&sweep, &[]).status.success());
    wait_for("jobs done and running", Duration::from_secs(30), || {
        let s = c.status_counts("restart");
        s.done >= 4 && s.running >= 2
    });
    c.kill_coordinator();
    let running_at_kill: Vec<AttemptRow> = c.attempts().into_iter().filter(|a| a.outcome.is_none()).collect();
    assert!(!running_at_kill.is_empty());
    // Jobs finish while the coordinator is down: their outcomes wait in the spools.
    wait_for("outcomes spooled during the outage", Duration::from_secs(20), || c.spooled() >= 2);
    c.start_coordinator(&[]);
    c.wait_finished("restart", Duration::from_secs(60));
    assert_exactly_once(&c, 16, 10);
    let attempts = c.attempts();
    let delivered_late = running_at_kill
        .iter()
        .filter(|r| {
            attempts
                .iter()
                .any(|a| a.job_id == r.job_id && a.attempt == r.attempt && a.outcome == Some(AttemptOutcome::Done))
        })
        .count();
    assert!(delivered_late >= 1, "no attempt running at the kill was delivered after the restart: {attempts:#?}");
    wait_for("the spools to drain", Duration::from_secs(20), || c.spooled() == 0);
}

#[test]
fn a_failing_job_is_stored_failed_and_retry_reruns_only_it() {
    let mut c = cluster("fail");
    c.start_coordinator(&["--lease-secs", "10"]);
    c.start_worker("w1", &["--slots", "1"]);
    let mut src = "name = \"fail\"\nseeds = [0]\n[base]\nsystem = { kind = \"noop\", sleep_ms = 20 }\n".to_owned();
    for n in 1..=8 {
        src.push_str(&format!("[[cases]]\nmetric_points = {n}\n"));
    }
    src.push_str("[[cases]]\nmetric_points = 2\nfail = \"nan\"\n");
    let sweep = c.write("fail.toml", &src);
    let out = c.launch(&sweep, &["--wait"]);
    assert!(!out.status.success(), "a sweep with a failed job exits non-zero");
    assert!(String::from_utf8_lossy(&out.stderr).contains("1 failed"));
    let before = c.results_json(&[]);
    let failed: Vec<&Value> = before.iter().filter(|j| j["status"] == "failed").collect();
    assert_eq!(failed.len(), 1);
    assert_eq!(failed[0]["fail"], "nan");
    let error = "diverged: training loss is NaN at epoch 1";
    assert_eq!(failed[0]["error"], error);
    assert_eq!(before.iter().filter(|j| j["status"] == "done").count(), 8);
    let failed_id = failed[0]["job_id"].as_i64().unwrap();

    let out = c.client("retry", &["fail"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stdout).contains("1 jobs re-queued"));
    wait_for("the retried job to fail again", Duration::from_secs(30), || {
        c.attempts().iter().filter(|a| a.job_id == failed_id).count() == 2 && c.status_counts("fail").finished()
    });
    let after = c.results_json(&[]);
    for (b, a) in before.iter().zip(&after) {
        if b["job_id"].as_i64() == Some(failed_id) {
            assert_eq!(a["status"], "failed");
            assert_eq!(a["error"], error);
            assert_eq!(a["attempts"], 2);
        } else {
            assert_eq!(a, b, "a done job was touched by the retry");
        }
    }
    let attempts = c.attempts();
    let retried: Vec<&AttemptRow> = attempts.iter().filter(|a| a.job_id == failed_id).collect();
    assert!(retried.iter().all(|a| a.outcome == Some(AttemptOutcome::Failed) && a.error.as_deref() == Some(error)));
    let out = c.client("retry", &["nope"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("unknown sweep `nope`"));
}

#[test]
fn bad_input_gets_clear_errors_and_changes_nothing() {
    let mut c = cluster("bad");
    // Bad sweep files fail before anything is started or sent.
    let typo = c.write(
        "typo.toml",
        "name = \"typo\"\nseeds = [0]\n[base]\nsystem = { kind = \"noop\", sleep_ms = 1, nosie = 2 }\n",
    );
    let run = Command::new(DHA).args(["run", typo.to_str().unwrap(), "--db", c.db.to_str().unwrap()]).output().unwrap();
    assert!(!run.status.success());
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(err.contains("typo.toml:4:") && err.contains("base.system.nosie"), "{err}");
    assert!(!c.db.exists(), "dha run created a database for a bad sweep file");
    let group = c.write(
        "group.toml",
        "name = \"g\"\nseeds = [0]\n[base]\nsystem = { kind = \"linear\", state_dim = 10 }\n[axes]\ngroup = [\"C5\", \"Q8\"]\n",
    );
    let out = c.launch(&group, &["--timeout", "2"]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("group.toml:6:") && err.contains("axes.group") && err.contains("Q8"), "{err}");

    c.start_coordinator(&[]);
    let good = c.write("good.toml", &noop_sweep("good", 3, 1, 2, ""));
    assert!(c.launch(&good, &[]).status.success());
    let before = c.counts();
    assert_eq!(before.jobs, 3);

    let keys = dha_proto::Keys::new(&c.namespace).unwrap();
    let endpoint = c.endpoint();
    let typo_src = fs::read_to_string(&typo).unwrap();
    runtime().block_on(async move {
        let session = session(&endpoint, None).await;
        let other_version = br#"{"v": 999, "body": {"worker_id": "x", "max_jobs": 1}}"#.to_vec();
        let e = ask::<dha_proto::LeaseGrant>(&session, &keys.lease(), other_version).await;
        assert_eq!(e.unwrap_err().code, dha_proto::ErrorCode::Version);
        for key in [keys.deliver(), keys.submit(), keys.hello(), keys.renew()] {
            let e = ask::<Value>(&session, &key, b"\xff\x00garbage".to_vec()).await;
            assert_eq!(e.unwrap_err().code, dha_proto::ErrorCode::Malformed, "{key}");
        }
        let bad_sweep = dha_proto::encode(&dha_proto::SubmitSweep { file_name: "typo.toml".into(), source: typo_src, estimates: Vec::new() });
        let e = ask::<dha_proto::SubmitReply>(&session, &keys.submit(), bad_sweep).await.unwrap_err();
        assert_eq!(e.code, dha_proto::ErrorCode::Invalid);
        assert!(e.message.contains("typo.toml:4:") && e.message.contains("nosie"), "{e}");
        let bad_id = dha_proto::encode(&dha_proto::WorkerHello {
            worker_id: "a/b".into(),
            host: "h".into(),
            pid: 1,
            slots: 1,
            release: "x".into(),
            capabilities: dha_test_support::capabilities(),
        });
        let e = ask::<dha_proto::HelloAck>(&session, &keys.hello(), bad_id).await;
        assert_eq!(e.unwrap_err().code, dha_proto::ErrorCode::Invalid);
        let stranger = dha_proto::encode(&dha_proto::Delivery {
            worker_id: "nobody".into(),
            job_id: 1,
            attempt: 1,
            outcome: dha_proto::Outcome::Released,
            metric_count: 0,
            metrics: None,
            provenance: None,
        });
        let e = ask::<dha_proto::DeliveryAck>(&session, &keys.deliver(), stranger).await;
        assert_eq!(e.unwrap_err().code, dha_proto::ErrorCode::Invalid);
        // Garbage and strangers on the metrics keys are dropped.
        session.put(keys.metrics("w1"), b"garbage".to_vec()).await.unwrap();
        let orphan = dha_proto::encode(&dha_proto::MetricBatch {
            worker_id: "w1".into(),
            job_id: 1,
            attempt: 1,
            points: vec![dha_proto::MetricPoint { step: 0, name: "x".into(), value: 1.0 }],
        });
        session.put(keys.metrics("w1"), orphan.clone()).await.unwrap();
        session.put(keys.metrics("w2"), orphan).await.unwrap();
        // A request through the writer after the puts: they are processed by then.
        let sync = dha_proto::encode(&dha_proto::CancelRequest { sweep: "missing".into() });
        let e = ask::<dha_proto::ChangedReply>(&session, &keys.cancel(), sync).await;
        assert_eq!(e.unwrap_err().code, dha_proto::ErrorCode::Invalid);
        session.close().await.unwrap();
    });
    assert_eq!(c.counts(), before, "the database changed");
    let log = fs::read_to_string(&c.coordinator.as_ref().unwrap().log).unwrap();
    assert!(log.contains("unreadable metric batch dropped"), "{log}");
}

/// A client session to `endpoint`, built like every dha session (`dha_zenoh::config`).
async fn session(endpoint: &str, user: Option<(&str, &str)>) -> zenoh::Session {
    let mut net = dha_proto::net::NetSettings::new(dha_zenoh::Mode::Client);
    net.connect = vec![endpoint.to_owned()];
    net.connect_timeout_ms = Some(10_000);
    net.credentials = user.map(|(u, p)| (u.to_owned(), p.to_owned()));
    let keys = dha_proto::Keys::new("unused").unwrap();
    zenoh::open(dha_zenoh::config(&net, &keys, None).unwrap()).await.unwrap()
}

/// One query; `None` when nobody answers within a second.
async fn ask_raw(session: &zenoh::Session, key: &str, payload: Vec<u8>) -> Option<Vec<u8>> {
    let replies = session.get(key).payload(payload).timeout(Duration::from_secs(1)).await.unwrap();
    let reply = replies.recv_async().await.ok()?;
    Some(reply.result().ok()?.payload().to_bytes().into_owned())
}

async fn ask<T: serde::de::DeserializeOwned>(
    session: &zenoh::Session,
    key: &str,
    payload: Vec<u8>,
) -> dha_proto::Reply<T> {
    let bytes = ask_raw(session, key, payload).await.unwrap_or_else(|| panic!("no reply on {key}"));
    dha_proto::decode(&bytes).unwrap()
}

#[test]
fn with_authentication_only_the_worker_user_gets_and_delivers_jobs() {
    let mut c = cluster("auth");
    let users = c.write("users.txt", "worker:w-secret\nclient:c-secret\n");
    let users = users.to_str().unwrap().to_owned();
    c.start_coordinator(&["--users", &users, "--lease-secs", "10"]);
    let sweep = c.write("auth.toml", &noop_sweep("auth", 4, 20, 3, ""));
    // The client user may submit; nobody else may.
    let out = c.launch(&sweep, &["--timeout", "2"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("cannot reach"), "{}", String::from_utf8_lossy(&out.stderr));
    let out = c.launch(&sweep, &["--user", "worker", "--password", "w-secret", "--timeout", "2"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("no coordinator answered"));
    let creds = c.write("client.cred", "client:c-secret\n");
    let out = c.launch(&sweep, &["--credentials", creds.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));

    c.start_worker("anonymous", &[]);
    c.start_worker("wrong-password", &["--user", "worker", "--password", "nope"]);
    c.start_worker("as-client", &["--user", "client", "--password", "c-secret"]);
    let keys = dha_proto::Keys::new(&c.namespace).unwrap();
    let endpoint = c.endpoint();
    runtime().block_on(async {
        let delivery = dha_proto::encode(&dha_proto::Delivery {
            worker_id: "intruder".into(),
            job_id: 1,
            attempt: 1,
            outcome: dha_proto::Outcome::Released,
            metric_count: 0,
            metrics: None,
            provenance: None,
        });
        let batch = dha_proto::encode(&dha_proto::MetricBatch {
            worker_id: "intruder".into(),
            job_id: 1,
            attempt: 1,
            points: vec![dha_proto::MetricPoint { step: 0, name: "x".into(), value: 1.0 }],
        });
        // Authenticated but not authorised: the put is dropped, the query gets no reply.
        let client = session(&endpoint, Some(("client", "c-secret"))).await;
        client.put(keys.metrics("intruder"), batch).await.unwrap();
        assert!(ask_raw(&client, &keys.deliver(), delivery.clone()).await.is_none());
        let lease = dha_proto::encode(&dha_proto::LeaseRequest { worker_id: "intruder".into(), max_jobs: 4 });
        assert!(ask_raw(&client, &keys.lease(), lease).await.is_none());
        client.close().await.unwrap();
        // The worker user is answered (here: no such attempt).
        let worker = session(&endpoint, Some(("worker", "w-secret"))).await;
        let e = ask::<dha_proto::DeliveryAck>(&worker, &keys.deliver(), delivery).await;
        assert_eq!(e.unwrap_err().code, dha_proto::ErrorCode::Invalid);
        worker.close().await.unwrap();
    });
    // Wait until each unauthorised worker has demonstrably tried and been turned away: the
    // two without valid credentials cannot open a session, the client user's hello goes
    // unanswered (the ACL drops it).
    for (name, marker) in [
        ("anonymous", "not connected yet"),
        ("wrong-password", "not connected yet"),
        ("as-client", "waiting for the coordinator"),
    ] {
        let worker = &c.workers[name];
        wait_for(&format!("worker {name} to log `{marker}`"), Duration::from_secs(30), || worker.logged(marker));
    }
    let counts = c.counts();
    assert_eq!((counts.workers, counts.attempts, counts.metrics), (0, 0, 0));
    let log = fs::read_to_string(&c.workers["anonymous"].log).unwrap();
    assert!(!log.contains("worker ready"), "{log}");

    c.start_worker("authorised", &["--user", "worker", "--password", "w-secret", "--slots", "2"]);
    c.wait_finished("auth", Duration::from_secs(30));
    assert_exactly_once(&c, 4, 3);
    assert!(c.attempts().iter().all(|a| a.worker_id == "authorised"));
    let out = c.client("status", &["--user", "client", "--password", "c-secret"]);
    assert!(out.status.success());
    assert!(String::from_utf8_lossy(&out.stdout).contains("authorised"));
}

#[test]
fn dha_run_completes_a_sweep_and_a_second_run_changes_nothing() {
    let c = cluster("run");
    let sweep = c.write("run.toml", &noop_sweep("run", 3, 20, 4, "[axes]\nhidden = [8, 16]\n"));
    let run = || {
        Command::new(DHA)
            .args(["run", sweep.to_str().unwrap(), "--workers", "2"])
            .args(["--db", c.db.to_str().unwrap(), "--slots-per-worker", "2"])
            .arg("--no-figures")
            .env("RUST_LOG", "warn")
            .stdin(Stdio::null())
            .output()
            .unwrap()
    };
    let first = run();
    assert!(first.status.success(), "{}", String::from_utf8_lossy(&first.stderr));
    let table = String::from_utf8_lossy(&first.stdout).into_owned();
    assert!(table.contains("hidden") && table.contains("3/3"), "{table}");
    // Seeds 0, 1, 2: mean 1, sample std 1.
    assert!(table.contains("1.000000 ± 1.000000"), "{table}");
    assert_exactly_once(&c, 6, 4);
    let before = (c.counts(), c.attempts());
    let second = run();
    assert!(second.status.success());
    assert_eq!(String::from_utf8_lossy(&second.stdout), table);
    assert!(String::from_utf8_lossy(&second.stderr).contains("nothing to do"));
    assert_eq!((c.counts(), c.attempts()), before);
}

#[test]
fn a_coordinator_can_serve_through_an_existing_router_network() {
    // A plain router (here: another coordinator, on a namespace of its own) stands in for
    // zenohd; the coordinator under test connects to it as a client, and so do the workers.
    let mut c = cluster("routed");
    let router_db = c.dir.path().join("router.db");
    let router = c.spawn(
        "router",
        &[
            "coordinator".into(),
            "--db".into(),
            router_db.display().to_string(),
            "--listen".into(),
            c.endpoint(),
            "--namespace".into(),
            "router-only".into(),
        ],
    );
    wait_for("the router", Duration::from_secs(20), || router_db.exists());
    let args: Vec<String> = vec![
        "coordinator".into(),
        "--db".into(),
        c.db.display().to_string(),
        "--connect".into(),
        c.endpoint(),
        "--namespace".into(),
        c.namespace.clone(),
    ];
    c.coordinator = Some(c.spawn("coordinator", &args));
    wait_for("the coordinator's database", Duration::from_secs(20), || c.db.exists());
    c.start_worker("w1", &["--slots", "2"]);
    let sweep = c.write("routed.toml", &noop_sweep("routed", 6, 20, 5, ""));
    let out = c.launch(&sweep, &["--wait"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_exactly_once(&c, 6, 5);
    drop(router);
}

/// A CA and a server certificate for `localhost`, generated for this test only.
fn tls_files(dir: &Path) -> (PathBuf, PathBuf, PathBuf) {
    use rcgen::{BasicConstraints, CertificateParams, CertifiedIssuer, IsCa, KeyPair};
    let mut ca_params = CertificateParams::new(Vec::<String>::new()).unwrap();
    ca_params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    let ca = CertifiedIssuer::self_signed(ca_params, KeyPair::generate().unwrap()).unwrap();
    let key = KeyPair::generate().unwrap();
    let params = CertificateParams::new(vec!["localhost".to_owned()]).unwrap();
    let cert = params.signed_by(&key, &ca).unwrap();
    let paths = (dir.join("ca.pem"), dir.join("router.pem"), dir.join("router.key"));
    fs::write(&paths.0, ca.pem()).unwrap();
    fs::write(&paths.1, cert.pem()).unwrap();
    fs::write(&paths.2, key.serialize_pem()).unwrap();
    paths
}

#[test]
fn workers_and_clients_reach_the_coordinator_over_tls() {
    let mut c = cluster("tls");
    let (ca, cert, key) = tls_files(c.dir.path());
    let (ca, cert, key) = (ca.display().to_string(), cert.display().to_string(), key.display().to_string());
    let listen = format!("tls/localhost:{}", c.port);
    let args: Vec<String> = vec![
        "coordinator".into(),
        "--db".into(),
        c.db.display().to_string(),
        "--listen".into(),
        listen.clone(),
        "--namespace".into(),
        c.namespace.clone(),
        "--tls-cert".into(),
        cert,
        "--tls-key".into(),
        key,
    ];
    c.coordinator = Some(c.spawn("coordinator", &args));
    wait_for("the coordinator's database", Duration::from_secs(20), || c.db.exists());
    let sweep = c.write("tls.toml", &noop_sweep("tls", 4, 10, 3, ""));
    let launch = |extra: &[&str]| {
        Command::new(DHA)
            .arg("launch")
            .arg(&sweep)
            .args(["--connect", &listen, "--namespace", &c.namespace, "--timeout", "3"])
            .args(extra)
            .output()
            .unwrap()
    };
    // Without the CA the router's certificate is not trusted.
    assert!(!launch(&[]).status.success());
    let plain = c.launch(&sweep, &["--timeout", "2"]);
    assert!(!plain.status.success(), "plain TCP reached a TLS-only router");
    let out = launch(&["--tls-ca", &ca]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let worker: Vec<String> = vec![
        "worker".into(),
        "--connect".into(),
        listen.clone(),
        "--namespace".into(),
        c.namespace.clone(),
        "--worker-id".into(),
        "tls-worker".into(),
        "--spool".into(),
        c.spool_root().display().to_string(),
        "--tls-ca".into(),
        ca.clone(),
    ];
    let w = c.spawn("tls-worker", &worker);
    c.workers.insert("tls-worker".into(), w);
    c.wait_finished("tls", Duration::from_secs(30));
    assert_exactly_once(&c, 4, 3);
}

#[test]
fn the_example_zenoh_configs_parse() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("experiments/cluster");
    for name in ["tls-router.json5", "tls-client.json5"] {
        let config = zenoh::Config::from_file(dir.join(name));
        assert!(config.is_ok(), "{name}: {:?}", config.err());
    }
}

#[test]
fn a_worker_refuses_a_coordinator_of_another_protocol_version() {
    let mut c = cluster("version");
    let keys = dha_proto::Keys::new(&c.namespace).unwrap();
    let endpoint = c.endpoint();
    // A stand-in coordinator that speaks a later protocol version.
    let rt = runtime();
    let _router = rt.block_on(async {
        let mut net = dha_proto::net::NetSettings::new(dha_zenoh::Mode::Router);
        net.listen = vec![endpoint.clone()];
        let session = zenoh::open(dha_zenoh::config(&net, &keys, None).unwrap()).await.unwrap();
        let queryable = session.declare_queryable(keys.hello()).await.unwrap();
        tokio::spawn(async move {
            while let Ok(query) = queryable.recv_async().await {
                let future = br#"{"v": 99, "body": {"Ok": {"lease_ms": 1, "renew_every_ms": 1}}}"#;
                let _ = query.reply(query.key_expr().clone(), future.to_vec()).await;
            }
        });
        session
    });
    c.start_worker("old", &[]);
    let mut status = None;
    wait_for("the worker to exit", Duration::from_secs(20), || {
        status = c.worker("old").child.try_wait().unwrap();
        status.is_some()
    });
    assert!(!status.unwrap().success());
    let log = fs::read_to_string(&c.workers["old"].log).unwrap();
    assert!(log.contains("protocol version"), "{log}");
}

#[test]
fn sigterm_makes_a_worker_give_its_job_back_and_the_coordinator_stop_cleanly() {
    let mut c = cluster("sigterm");
    c.start_coordinator(&["--lease-secs", "10", "--grace-secs", "1"]);
    let held = worker_holding_a_job(&mut c, "leaving", "term", 3, 1500, 30);
    c.workers["leaving"].signal("TERM");
    let mut status = None;
    wait_for("the worker to exit", Duration::from_secs(20), || {
        status = c.worker("leaving").child.try_wait().unwrap();
        status.is_some()
    });
    assert!(status.unwrap().success(), "a worker stopped by SIGTERM exits 0");
    let released = c.attempts().into_iter().find(|a| a.job_id == held.job_id && a.attempt == held.attempt).unwrap();
    assert_eq!(released.outcome, Some(AttemptOutcome::Released));
    c.start_worker("staying", &["--slots", "3"]);
    c.wait_finished("term", Duration::from_secs(30));
    assert_exactly_once(&c, 3, 30);
    let coordinator = c.coordinator.as_mut().unwrap();
    coordinator.signal("TERM");
    let mut status = None;
    wait_for("the coordinator to exit", Duration::from_secs(20), || {
        status = coordinator.child.try_wait().unwrap();
        status.is_some()
    });
    assert!(status.unwrap().success());
}

#[test]
fn a_worker_restarted_after_a_coordinator_outage_delivers_from_its_spool() {
    let mut c = cluster("respool");
    c.start_coordinator(&["--lease-secs", "10", "--grace-secs", "1"]);
    c.start_worker("w1", &["--slots", "2"]);
    let sweep = c.write("respool.toml", &noop_sweep("respool", 6, 500, 5, ""));
    assert!(c.launch(&sweep, &[]).status.success());
    wait_for("two jobs running", Duration::from_secs(20), || c.open_attempts_of("w1").len() == 2);
    c.kill_coordinator();
    wait_for("outcomes spooled during the outage", Duration::from_secs(20), || c.spooled() >= 2);
    let spooled: Vec<(i64, i64)> = c.open_attempts_of("w1").iter().map(|a| (a.job_id, a.attempt)).collect();
    // The worker dies too; its spool stays on disk.
    c.worker("w1").kill9();
    c.start_coordinator(&[]);
    c.start_worker("w1", &["--slots", "2"]);
    c.wait_finished("respool", Duration::from_secs(60));
    assert_exactly_once(&c, 6, 5);
    let attempts = c.attempts();
    for (job, attempt) in spooled {
        let a = attempts.iter().find(|a| a.job_id == job && a.attempt == attempt).unwrap();
        assert_eq!(a.outcome, Some(AttemptOutcome::Done), "spooled {job}/{attempt}: {attempts:#?}");
    }
    wait_for("the spool to drain", Duration::from_secs(20), || c.spooled() == 0);
}

#[test]
fn a_coordinator_that_keeps_asking_for_metrics_is_not_hammered() {
    // A stand-in coordinator that hands out one no-op job and answers every delivery with
    // "metric points missing", as an overloaded coordinator whose queue drops them would: the
    // worker resends them all once at once, then waits longer and longer between resends.
    let mut c = cluster("resend");
    let keys = dha_proto::Keys::new(&c.namespace).unwrap();
    let endpoint = c.endpoint();
    // When each delivery arrived, and how many metric points it carried.
    type Arrivals = std::sync::Arc<std::sync::Mutex<Vec<(Instant, Option<usize>)>>>;
    let deliveries: Arrivals = Default::default();
    let counted = deliveries.clone();
    let rt = runtime();
    let _router = rt.block_on(async {
        let mut net = dha_proto::net::NetSettings::new(dha_zenoh::Mode::Router);
        net.listen = vec![endpoint.clone()];
        let session = zenoh::open(dha_zenoh::config(&net, &keys, None).unwrap()).await.unwrap();
        let spec = dha_proto::JobSpec::from_json(r#"{"system": {"kind": "noop", "sleep_ms": 10, "metric_points": 3}}"#)
            .unwrap();
        let leased = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        for key in [keys.hello(), keys.lease(), keys.renew(), keys.deliver()] {
            let (keys, spec, leased, counted) = (keys.clone(), spec.clone(), leased.clone(), counted.clone());
            let q = session.declare_queryable(key.clone()).await.unwrap();
            tokio::spawn(async move {
                while let Ok(query) = q.recv_async().await {
                    let body = if key == keys.hello() {
                        dha_proto::encode(&dha_proto::Reply::Ok(dha_proto::HelloAck {
                            lease_ms: 30_000,
                            renew_every_ms: 1000,
                            max_model_bytes: 1 << 20,
                            chunk_bytes: 1 << 16,
                        }))
                    } else if key == keys.lease() {
                        let jobs = if leased.swap(true, std::sync::atomic::Ordering::SeqCst) {
                            vec![]
                        } else {
                            vec![dha_proto::Lease {
                                job_id: 1,
                                attempt: 1,
                                sweep: "s".into(),
                                spec: spec.clone(),
                                lease_ms: 30_000,
                                resume: None,
                                until: None,
                            }]
                        };
                        dha_proto::encode(&dha_proto::Reply::Ok(dha_proto::LeaseGrant {
                            leases: jobs,
                            retry_after_ms: 200,
                        }))
                    } else if key == keys.renew() {
                        dha_proto::encode(&dha_proto::Reply::Ok(dha_proto::RenewReply { revoked: vec![] }))
                    } else {
                        let bytes = query.payload().map(|p| p.to_bytes().into_owned()).unwrap_or_default();
                        let points = dha_proto::decode::<dha_proto::Delivery>(&bytes)
                            .ok()
                            .and_then(|d| d.metrics.map(|m| m.len()));
                        counted.lock().unwrap().push((Instant::now(), points));
                        dha_proto::encode(&dha_proto::Reply::Ok(dha_proto::DeliveryAck::NeedMetrics { stored: 0 }))
                    };
                    let _ = query.reply(query.key_expr().clone(), body).await;
                }
            });
        }
        session
    });
    c.start_worker("w", &[]);
    // The worker's schedule: the first delivery without points; told they are missing, at once
    // a second with all of them; then pauses of 0.1, 0.2, 0.4, 0.8 s, ... between resends.
    let arrived = wait_until("six deliveries", Duration::from_secs(60), || {
        let d = deliveries.lock().unwrap();
        (d.len() >= 6).then(|| d.clone())
    });
    c.worker("w").kill9();
    assert_eq!(arrived[0].1, None, "the first delivery carries no points");
    assert!(arrived[1..].iter().all(|(_, p)| *p == Some(3)), "every resend carries all 3 points: {arrived:?}");
    // Lower bounds only (a loaded machine only lengthens the pauses): immediate or constant
    // resends would break them.
    for k in 2..arrived.len() {
        let gap = arrived[k].0 - arrived[k - 1].0;
        let pause = Duration::from_millis(100 << (k - 2));
        assert!(gap >= pause, "resend {k} came {gap:?} after the one before, less than the {pause:?} pause");
    }
}

#[test]
fn a_worker_with_no_router_says_so_and_stops_on_sigterm() {
    // Nothing listens at the endpoint: the worker keeps trying (a router may come up later),
    // tells the user after a few seconds, and still ends promptly on SIGTERM (Ctrl-C, Slurm's
    // scancel) although its session never opened.
    let mut c = cluster("norouter");
    c.start_worker("lonely", &[]);
    let log = c.workers["lonely"].log.clone();
    wait_for("the worker's not-connected warning", Duration::from_secs(30), || {
        fs::read_to_string(&log).is_ok_and(|l| l.contains("not connected yet"))
    });
    let worker = c.worker("lonely");
    worker.signal("TERM");
    let status = worker.wait_exit(Duration::from_secs(10));
    assert!(status.success(), "{status:?}: {}", fs::read_to_string(&log).unwrap());
}

#[test]
fn print_zenoh_config_needs_no_database() {
    // The README's zenohd recipe: no --db, users with the coordinator's own user.
    let c = cluster("printcfg");
    let users = c.write("users.txt", "worker:w\nclient:c\ncoord:k\n");
    let out = Command::new(DHA)
        .args(["coordinator", "--users", users.to_str().unwrap(), "--coordinator-user", "coord"])
        .args(["--print-zenoh-config", "--namespace", "printcfg"])
        .current_dir(c.dir.path())
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let config: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(config["mode"], "router");
    assert_eq!(config["listen"]["endpoints"][0], "tcp/0.0.0.0:7447");
    assert_eq!(config["access_control"]["default_permission"], "deny");
    assert!(config["transport"]["auth"]["usrpwd"]["dictionary_file"].as_str().unwrap().ends_with("users.txt"));
    let written: Vec<_> = fs::read_dir(c.dir.path()).unwrap().flatten().map(|e| e.file_name()).collect();
    assert_eq!(written, vec![std::ffi::OsString::from("users.txt")], "it wrote files");
    // Serving still needs a database.
    let out = Command::new(DHA).args(["coordinator", "--listen", "tcp/127.0.0.1:0"]).output().unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--db"));
}
