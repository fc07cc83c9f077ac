//! Checkpoints and resumption, end to end: real coordinator and worker processes on loopback,
//! a real SQLite file. A job whose worker is killed, or preempted with SIGTERM, continues on
//! another worker from its newest checkpoint, and the sweep ends with the bits of a run that was
//! never interrupted.

use std::collections::BTreeMap;
use std::fs;
use std::path::PathBuf;
use std::process::Command;
use std::time::{Duration, Instant};

use dha_test_support::{Proc, free_port, wait_for};

const DHA: &str = env!("CARGO_BIN_EXE_dha");

struct Cluster {
    dir: tempfile::TempDir,
    db: PathBuf,
    port: u16,
    namespace: String,
    procs: BTreeMap<String, Proc>,
    rt: tokio::runtime::Runtime,
}

/// A metric point with its value as bits: (step, name, value).
type PointBits = (i64, String, Option<u64>);
/// A result row: job, config_hash, seed, attempt, state_pred_loss, mse, epochs, best_epoch,
/// eigenvalues (JSON).
type ResultRow = (i64, String, i64, i64, f64, f64, i64, i64, String);

impl Cluster {
    fn new(test: &str) -> Cluster {
        let dir = tempfile::tempdir().unwrap();
        Cluster {
            db: dir.path().join("results.db"),
            dir,
            port: free_port(),
            namespace: format!("r-{test}-{}", std::process::id()),
            procs: BTreeMap::new(),
            rt: tokio::runtime::Builder::new_multi_thread().worker_threads(1).enable_all().build().unwrap(),
        }
    }

    fn endpoint(&self) -> String {
        format!("tcp/127.0.0.1:{}", self.port)
    }

    fn spawn(&mut self, name: &str, args: &[String]) {
        let mut command = Command::new(DHA);
        command.args(args).env("RUST_LOG", "info,zenoh=warn");
        let proc = Proc::spawn(name, command, &self.dir.path().join(format!("{name}.log")));
        self.procs.insert(name.to_owned(), proc);
    }

    fn coordinator(&mut self) {
        let args: Vec<String> = [
            "coordinator",
            "--db",
            self.db.to_str().unwrap(),
            "--listen",
            &self.endpoint(),
            "--namespace",
            &self.namespace,
            "--grace-secs",
            "1",
            "--lease-secs",
            "5",
        ]
        .iter()
        .map(|s| (*s).to_owned())
        .collect();
        self.spawn("coordinator", &args);
        wait_for("the database", Duration::from_secs(20), || self.db.exists());
    }

    fn worker(&mut self, id: &str) {
        let args: Vec<String> = [
            "worker",
            "--connect",
            &self.endpoint(),
            "--namespace",
            &self.namespace,
            "--worker-id",
            id,
            "--slots",
            "1",
            "--spool",
            self.dir.path().join("spool").to_str().unwrap(),
            "--checkpoint-secs",
            "0",
            "--metric-flush-ms",
            "20",
        ]
        .iter()
        .map(|s| (*s).to_owned())
        .collect();
        self.spawn(id, &args);
    }

    fn signal(&mut self, id: &str, sig: &str) {
        self.procs[id].signal(sig);
    }

    fn launch(&self, toml: &str) {
        let file = self.dir.path().join("sweep.toml");
        fs::write(&file, toml).unwrap();
        let out = Command::new(DHA)
            .args(["launch", file.to_str().unwrap(), "--connect", &self.endpoint(), "--namespace", &self.namespace])
            .output()
            .unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    }

    fn query<T: Send + Unpin + for<'r> sqlx::FromRow<'r, sqlx::sqlite::SqliteRow>>(&self, sql: &str) -> Vec<T> {
        self.rt.block_on(async {
            use sqlx::ConnectOptions;
            let mut conn =
                sqlx::sqlite::SqliteConnectOptions::new().filename(&self.db).read_only(true).connect().await.unwrap();
            sqlx::query_as(sqlx::AssertSqlSafe(sql.to_owned())).fetch_all(&mut conn).await.unwrap()
        })
    }

    fn finished(&self, jobs: usize) -> bool {
        let rows: Vec<(String,)> = self.query("SELECT status FROM jobs");
        rows.len() == jobs && rows.iter().all(|(s,)| s == "done" || s == "failed")
    }

    /// Per job (by config and seed): the result's numbers as bits, and the result attempt's
    /// metric stream.
    fn outcome(&self) -> BTreeMap<(String, i64), (Vec<u64>, Vec<PointBits>)> {
        let results: Vec<ResultRow> = self.query(
            "SELECT j.id, j.config_hash, j.seed, r.attempt, r.state_pred_loss, r.mse, r.epochs, r.best_epoch, r.eigenvalues
             FROM jobs j JOIN results r ON r.job_id = j.id",
        );
        let mut out = BTreeMap::new();
        for (id, hash, seed, attempt, spl, mse, epochs, best, eig) in results {
            let points: Vec<(i64, String, Option<f64>)> = self.query(&format!(
                "SELECT step, name, value FROM metrics WHERE job_id = {id} AND attempt = {attempt} ORDER BY step, name"
            ));
            let points = points.into_iter().map(|(s, n, v)| (s, n, v.map(f64::to_bits))).collect();
            let eig_bits = eig.bytes().map(u64::from).collect::<Vec<_>>();
            let mut numbers = vec![spl.to_bits(), mse.to_bits(), epochs as u64, best as u64];
            numbers.extend(eig_bits);
            out.insert((hash, seed), (numbers, points));
        }
        out
    }
}

const SWEEP: &str = r#"name = "resume"
seeds = [0, 1]
[base]
system = { kind = "linear", group = "C5", state_dim = 10, train_ratio = 0.1 }
model = { hidden = 20, layers = 3, latent_ratio = 2 }
training = { epochs = 120, batch_size = 64, eval_horizon = 5, test_horizon = 20, patience = 1000, checkpoint_every = 2 }
[axes]
model = ["dae", "edae"]
"#;

#[test]
fn a_killed_and_a_preempted_worker_cost_at_most_a_checkpoint_interval_and_change_no_number() {
    // The reference: the same sweep, never interrupted.
    let mut clean = Cluster::new("clean");
    clean.coordinator();
    clean.worker("c1");
    clean.launch(SWEEP);
    wait_for("the clean sweep", Duration::from_secs(300), || clean.finished(4));
    let reference = clean.outcome();
    assert_eq!(reference.len(), 4);

    let mut c = Cluster::new("faults");
    c.coordinator();
    c.worker("w1");
    c.worker("w2");
    c.launch(SWEEP);
    // Both workers past their first checkpoints, mid-job.
    wait_for("a checkpoint of each worker's job", Duration::from_secs(120), || {
        let rows: Vec<(String, i64)> = c.query(
            "SELECT a.worker_id, k.epochs_done FROM checkpoints k JOIN attempts a ON a.job_id = k.job_id AND a.attempt = k.attempt",
        );
        ["w1", "w2"].iter().all(|w| rows.iter().any(|(x, e)| x == w && *e >= 6))
    });
    c.signal("w1", "KILL");
    c.signal("w2", "TERM");
    let start = Instant::now();
    let mut status = None;
    while status.is_none() {
        status = c.procs.get_mut("w2").unwrap().exited();
        assert!(start.elapsed() < Duration::from_secs(40), "the preempted worker exits within its grace");
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(status.unwrap().success(), "a preempted worker exits 0");
    c.worker("w3");
    c.worker("w4");
    wait_for("the interrupted sweep", Duration::from_secs(300), || c.finished(4));
    assert_eq!(c.outcome(), reference, "the interrupted sweep ends with the bits of the clean one");

    // Two attempts were interrupted and continued from checkpoints; the epochs trained in all are
    // at most one checkpoint interval (2 epochs) per interruption above the clean run's.
    let resumed: Vec<(i64, i64, i64)> =
        c.query("SELECT job_id, resumed_from, resumed_epoch FROM attempts WHERE resumed_from IS NOT NULL");
    assert!(resumed.len() >= 2, "{resumed:?}");
    // What each attempt really trained: a delivered result says which epochs it took from a
    // checkpoint; a lost attempt trained from its start (none of these resumed) to its last
    // streamed epoch.
    let trained: Vec<(i64, i64, Option<i64>, Option<i64>)> = c.query(
        "SELECT a.job_id, a.attempt,
           CASE WHEN r.job_id IS NULL THEN NULL ELSE r.result ->> '$.resumed_epochs' END,
           (SELECT max(step) FROM metrics m WHERE m.job_id = a.job_id AND m.attempt = a.attempt AND m.name = 'train_loss')
         FROM attempts a LEFT JOIN results r ON r.job_id = a.job_id AND r.attempt = a.attempt",
    );
    let lost_resumed: Vec<(i64,)> = c.query(
        "SELECT count(*) FROM attempts a WHERE a.resumed_from IS NOT NULL
           AND NOT EXISTS (SELECT 1 FROM results r WHERE r.job_id = a.job_id AND r.attempt = a.attempt)",
    );
    assert_eq!(lost_resumed[0].0, 0, "no resumed attempt was itself interrupted");
    let total: i64 = trained.iter().map(|(_, _, from, last)| last.unwrap_or(0) - from.unwrap_or(0)).sum();
    let clean_total: i64 = reference.values().map(|(n, _)| n[2] as i64).sum();
    let interruptions = trained.len() as i64 - 4;
    assert!(interruptions >= 2, "{trained:?}");
    assert!(total <= clean_total + 2 * interruptions, "{total} epochs trained against {clean_total} ({trained:?})");
    // The preempted worker's attempt was given back, with a checkpoint taken at the signal.
    let released: Vec<(i64,)> =
        c.query("SELECT count(*) FROM attempts WHERE worker_id = 'w2' AND outcome = 'released'");
    assert_eq!(released[0].0, 1);
    let log = c.procs["w2"].log_text();
    assert!(log.contains("checkpointing and giving back"), "{log}");
}
