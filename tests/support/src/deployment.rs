//! A deployment on loopback for one test: `dha coordinator` and `dha worker` processes of the
//! binary under test, a port, a namespace, a results database and spools in a temporary
//! directory of the test's own.

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::Duration;

use dha_db::{AttemptRow, TableCounts};
use dha_proto::JobCounts;

use crate::{Proc, free_port, results, wait_for};

/// Processes of one test and their files; every process is killed when it is dropped.
#[derive(Debug)]
pub struct Deployment {
    /// The `dha` executable.
    pub exe: PathBuf,
    pub db: PathBuf,
    pub port: u16,
    pub namespace: String,
    pub coordinator: Option<Proc>,
    coordinator_args: Vec<String>,
    pub workers: BTreeMap<String, Proc>,
    // Last: the processes go before their directory.
    pub dir: tempfile::TempDir,
}

impl Deployment {
    /// A deployment of `exe` for the test `test` (its namespace), with nothing running yet.
    pub fn new(exe: &str, test: &str) -> Deployment {
        let dir = tempfile::tempdir().expect("a temporary directory");
        Deployment {
            exe: PathBuf::from(exe),
            db: dir.path().join("results.db"),
            port: free_port(),
            namespace: format!("t-{test}-{}", std::process::id()),
            coordinator: None,
            coordinator_args: Vec::new(),
            workers: BTreeMap::new(),
            dir,
        }
    }

    pub fn endpoint(&self) -> String {
        format!("tcp/127.0.0.1:{}", self.port)
    }

    /// Starts `dha ARGS` as `name`, logging to `<dir>/<name>.log` at `info` (zenoh at `warn`).
    pub fn spawn(&self, name: &str, args: &[String]) -> Proc {
        let mut command = Command::new(&self.exe);
        command.args(args).env("RUST_LOG", "info,zenoh=warn");
        Proc::spawn(name, command, &self.dir.path().join(format!("{name}.log")))
    }

    /// Starts (or restarts, with the same arguments when `extra` is empty) the coordinator on
    /// this deployment's database, port and namespace, and waits until its database exists.
    pub fn start_coordinator(&mut self, extra: &[&str]) {
        if !extra.is_empty() || self.coordinator_args.is_empty() {
            self.coordinator_args = extra.iter().map(|s| (*s).to_owned()).collect();
        }
        let mut args: Vec<String> =
            ["coordinator", "--db", &self.db.display().to_string(), "--listen", &self.endpoint()]
                .map(String::from)
                .into();
        args.extend(["--namespace".to_owned(), self.namespace.clone()]);
        args.extend(self.coordinator_args.iter().cloned());
        self.coordinator = Some(self.spawn("coordinator", &args));
        let db = self.db.clone();
        wait_for("the coordinator's database", Duration::from_secs(20), || db.exists());
    }

    /// SIGKILL to the coordinator.
    pub fn kill_coordinator(&mut self) {
        if let Some(mut c) = self.coordinator.take() {
            c.kill9();
        }
    }

    /// Starts worker `id` connected to the coordinator, with a shared spool root and metric
    /// batches flushed every 50 ms; `extra` are more `dha worker` arguments.
    pub fn start_worker(&mut self, id: &str, extra: &[&str]) {
        let mut args: Vec<String> = vec!["worker".into(), "--connect".into(), self.endpoint()];
        args.extend(["--namespace".into(), self.namespace.clone(), "--worker-id".into(), id.into()]);
        args.extend(["--spool".into(), self.spool_root().display().to_string()]);
        args.extend(["--metric-flush-ms".into(), "50".into()]);
        args.extend(extra.iter().map(|s| (*s).to_owned()));
        let proc = self.spawn(id, &args);
        self.workers.insert(id.to_owned(), proc);
    }

    pub fn worker(&mut self, id: &str) -> &mut Proc {
        self.workers.get_mut(id).unwrap_or_else(|| panic!("no worker {id}"))
    }

    pub fn spool_root(&self) -> PathBuf {
        self.dir.path().join("spool")
    }

    /// Spooled (undelivered) outcomes of every worker.
    pub fn spooled(&self) -> usize {
        let Ok(dirs) = fs::read_dir(self.spool_root()) else {
            return 0;
        };
        dirs.flatten()
            .filter_map(|d| fs::read_dir(d.path()).ok())
            .flat_map(|files| files.flatten())
            .filter(|f| f.path().extension().is_some_and(|e| e == "json"))
            .count()
    }

    /// Writes `<dir>/<name>`.
    pub fn write(&self, name: &str, text: &str) -> PathBuf {
        let path = self.dir.path().join(name);
        fs::write(&path, text).expect("a file in the test's directory");
        path
    }

    /// Runs a client command (`launch`, `status`, ...) against this deployment.
    pub fn client(&self, command: &str, args: &[&str]) -> Output {
        Command::new(&self.exe)
            .arg(command)
            .args(args)
            .args(["--connect", &self.endpoint(), "--namespace", &self.namespace])
            .env("RUST_LOG", "warn")
            .stdin(Stdio::null())
            .output()
            .expect("the dha binary runs")
    }

    /// `dha launch SWEEP EXTRA...`.
    pub fn launch(&self, sweep: &Path, extra: &[&str]) -> Output {
        let mut args = vec![sweep.to_str().expect("a UTF-8 path")];
        args.extend_from_slice(extra);
        self.client("launch", &args)
    }
}

/// The results database, read through the read layer (see [`crate::results`]).
impl Deployment {
    pub fn counts(&self) -> TableCounts {
        results::table_counts(&self.db)
    }

    pub fn attempts(&self) -> Vec<AttemptRow> {
        results::attempts(&self.db)
    }

    pub fn open_attempts_of(&self, worker: &str) -> Vec<AttemptRow> {
        results::open_attempts_of(&self.db, worker)
    }

    pub fn metric_counts(&self) -> BTreeMap<(i64, i64), i64> {
        results::metric_counts(&self.db)
    }

    pub fn status_counts(&self, sweep: &str) -> JobCounts {
        results::status_counts(&self.db, sweep)
    }

    pub fn wait_finished(&self, sweep: &str, timeout: Duration) -> JobCounts {
        results::wait_finished(&self.db, sweep, timeout)
    }

    /// `dha results --db DB --format json EXTRA...`, parsed.
    pub fn results_json(&self, extra: &[&str]) -> Vec<serde_json::Value> {
        let out = Command::new(&self.exe)
            .args(["results", "--db", self.db.to_str().expect("a UTF-8 path"), "--format", "json"])
            .args(extra)
            .output()
            .expect("the dha binary runs");
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        match serde_json::from_slice(&out.stdout) {
            Ok(serde_json::Value::Array(jobs)) => jobs,
            other => panic!("dha results --format json printed {other:?}"),
        }
    }
}

/// A sweep of `seeds` no-op jobs (each sleeping `sleep_ms` and streaming `points` metric
/// points), then `more` (axes, cases) as TOML.
pub fn noop_sweep(name: &str, seeds: usize, sleep_ms: u64, points: u64, more: &str) -> String {
    let seeds: Vec<String> = (0..seeds).map(|s| s.to_string()).collect();
    format!(
        "name = \"{name}\"\nseeds = [{}]\n[base]\nsystem = {{ kind = \"noop\", sleep_ms = {sleep_ms}, metric_points = {points} }}\n{more}",
        seeds.join(", ")
    )
}
