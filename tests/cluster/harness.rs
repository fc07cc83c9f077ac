//! Processes on hosts, the results database read from outside, the loopback reference run and
//! the checks every scenario makes.

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::Duration;

use dha_db::{AttemptOutcome, AttemptRow, JobRecord, JobStatus};
use dha_test_support::results;
pub use dha_test_support::{Proc, wait_for};
use serde_json::Value;

use crate::netns::{Host, Net};

pub const DHA: &str = env!("CARGO_BIN_EXE_dha");

/// The zenohd executable: `$ZENOHD`, else `zenohd` on the PATH, else `~/.cargo/bin/zenohd`.
pub fn zenohd_path() -> String {
    if let Ok(p) = std::env::var("ZENOHD") {
        return p;
    }
    let on_path = Command::new("zenohd").arg("--version").output().is_ok_and(|o| o.status.success());
    if on_path {
        return "zenohd".into();
    }
    let home = std::env::var("CARGO_HOME")
        .map(PathBuf::from)
        .unwrap_or_else(|_| PathBuf::from(std::env::var("HOME").unwrap_or_default()).join(".cargo"));
    let p = home.join("bin/zenohd");
    assert!(
        p.exists(),
        "zenohd is not installed: `cargo install zenohd --locked --version 1.10.2` (the zenoh version \
         of Cargo.lock; .ci/run does it), or point ZENOHD at it"
    );
    p.display().to_string()
}

/// One test's deployment: hosts, processes on them, a results database.
pub struct Site {
    // Drop order: processes first, then the namespaces they ran in, then the files.
    pub procs: BTreeMap<String, Proc>,
    pub net: Net,
    pub dir: tempfile::TempDir,
    pub db: PathBuf,
    /// The dha namespace (key prefix) of this test.
    pub namespace: String,
}

impl Drop for Site {
    fn drop(&mut self) {
        if std::env::var_os("DHA_CLUSTER_KEEP").is_some() {
            let dir = std::mem::replace(&mut self.dir, tempfile::tempdir().unwrap());
            eprintln!("logs and database kept in {}", dir.keep().display());
        }
        if std::thread::panicking() {
            for p in self.procs.values() {
                let text = p.log_text();
                let tail: Vec<&str> = text.lines().rev().take(30).collect();
                eprintln!("----- {} (last lines of {}) -----", p.name, p.log.display());
                for line in tail.iter().rev() {
                    eprintln!("{line}");
                }
            }
        }
    }
}

impl Site {
    pub fn new(tag: &str, hosts: &[&str]) -> Site {
        let net = Net::new(tag, hosts);
        let dir = tempfile::tempdir().unwrap();
        Site {
            procs: BTreeMap::new(),
            net,
            db: dir.path().join("results.db"),
            dir,
            namespace: format!("c-{tag}-{}", std::process::id()),
        }
    }

    pub fn host(&self, name: &str) -> Host {
        self.net.host(name).clone()
    }

    pub fn path(&self, name: &str) -> PathBuf {
        self.dir.path().join(name)
    }

    pub fn write(&self, name: &str, text: &str) -> PathBuf {
        let path = self.path(name);
        fs::write(&path, text).unwrap();
        path
    }

    /// Starts `program args` on `host` as process `name` (replacing one of that name).
    pub fn spawn(&mut self, host: &str, name: &str, program: &str, args: &[String]) {
        self.spawn_env(host, name, program, args, &[]);
    }

    /// [`Site::spawn`] with environment variables.
    pub fn spawn_env(&mut self, host: &str, name: &str, program: &str, args: &[String], env: &[(&str, &str)]) {
        let log = self.path(&format!("{name}.log"));
        let mut command = self.host(host).command(program);
        command
            .args(args)
            .env("RUST_LOG", "info,zenoh=warn")
            .env_remove("DHA_USER")
            .env_remove("DHA_PASSWORD")
            .env_remove("DHA_CONNECT")
            .envs(env.iter().copied());
        let mut proc = Proc::spawn(name, command, &log);
        // The site prints every process's log itself when a test fails.
        proc.tail = 0;
        self.procs.insert(name.to_owned(), proc);
    }

    pub fn proc(&mut self, name: &str) -> &mut Proc {
        self.procs.get_mut(name).unwrap_or_else(|| panic!("no process {name}"))
    }

    /// `dha coordinator` on `host` with this site's database and namespace.
    pub fn coordinator(&mut self, host: &str, args: &[&str]) {
        let mut all: Vec<String> = vec![
            "coordinator".into(),
            "--db".into(),
            self.db.display().to_string(),
            "--namespace".into(),
            self.namespace.clone(),
        ];
        all.extend(args.iter().map(|s| (*s).to_owned()));
        self.spawn(host, "coordinator", DHA, &all);
    }

    /// `dha worker` `id` on `host`, with a spool of the site's.
    pub fn worker(&mut self, host: &str, id: &str, args: &[&str]) {
        self.worker_env(host, id, args, &[]);
    }

    /// [`Site::worker`] with environment variables (`DHA_USER`, `DHA_PASSWORD`, ...).
    pub fn worker_env(&mut self, host: &str, id: &str, args: &[&str], env: &[(&str, &str)]) {
        let mut all: Vec<String> = vec![
            "worker".into(),
            "--namespace".into(),
            self.namespace.clone(),
            "--worker-id".into(),
            id.into(),
            "--spool".into(),
            self.path(&format!("spool-{host}")).display().to_string(),
            "--metric-flush-ms".into(),
            "50".into(),
        ];
        all.extend(args.iter().map(|s| (*s).to_owned()));
        self.spawn_env(host, id, DHA, &all, env);
    }

    /// Runs a client command (`launch`, `status`, ...) on `host` and returns its output.
    pub fn client(&self, host: &str, command: &str, args: &[&str]) -> Output {
        self.host(host)
            .command(DHA)
            .arg(command)
            .args(args)
            .args(["--namespace", &self.namespace])
            .env("RUST_LOG", "warn")
            .env_remove("DHA_USER")
            .env_remove("DHA_PASSWORD")
            .env_remove("DHA_CONNECT")
            .stdin(Stdio::null())
            .output()
            .unwrap()
    }

    pub fn attempts(&self) -> Vec<AttemptRow> {
        results::attempts(&self.db)
    }

    pub fn open_attempts_of(&self, worker: &str) -> Vec<AttemptRow> {
        results::open_attempts_of(&self.db, worker)
    }

    pub fn jobs(&self, sweep: &str) -> Vec<JobRecord> {
        results::jobs(&self.db, sweep)
    }

    pub fn status_counts(&self, sweep: &str) -> dha_proto::JobCounts {
        results::status_counts(&self.db, sweep)
    }

    pub fn wait_finished(&self, sweep: &str, timeout: Duration) -> dha_proto::JobCounts {
        results::wait_finished(&self.db, sweep, timeout)
    }

    /// Spooled (undelivered) outcomes on every host.
    pub fn spooled(&self) -> usize {
        let Ok(entries) = fs::read_dir(self.dir.path()) else { return 0 };
        entries
            .flatten()
            .filter(|e| e.file_name().to_string_lossy().starts_with("spool-"))
            .filter_map(|d| fs::read_dir(d.path()).ok())
            .flat_map(|dirs| dirs.flatten())
            .filter_map(|d| fs::read_dir(d.path()).ok())
            .flat_map(|files| files.flatten())
            .filter(|f| f.path().extension().is_some_and(|e| e == "json"))
            .count()
    }
}

/// The scenarios' sweep: real (tiny) training jobs, so results and metric streams are real
/// numbers that must come out bit-identical on any path; each job trains for about a second.
pub fn tiny_sweep(name: &str, seeds: usize) -> String {
    tiny_sweep_epochs(name, seeds, 40)
}

/// [`tiny_sweep`] with `epochs` epochs (about 30 ms each).
pub fn tiny_sweep_epochs(name: &str, seeds: usize, epochs: u32) -> String {
    let seeds: Vec<String> = (0..seeds).map(|s| s.to_string()).collect();
    format!(
        "name = \"{name}\"\nseeds = [{}]\n[base]\n\
         system = {{ kind = \"linear\", group = \"C5\", state_dim = 10, noise_level = 1, train_ratio = 0.5 }}\n\
         model = {{ latent_ratio = 1, hidden = 16 }}\n\
         training = {{ epochs = {epochs}, batch_size = 128, val_every = 5 }}\n\
         [axes]\nmodel = [\"dae\", \"edae\"]\n",
        seeds.join(", "),
    )
}

/// What a job must come out as: its result (without its timing) and its metric point count.
#[derive(Debug, Clone, PartialEq)]
pub struct Expected {
    pub result: Value,
    pub points: i64,
}

/// A job's identity across databases.
pub type JobKey = (String, i64);

fn comparable(result: &Value) -> Value {
    let mut r = result.clone();
    if let Some(m) = r.as_object_mut() {
        m.remove("train_seconds");
        // Provenance, not a number: the epochs a resumed attempt took from a checkpoint.
        m.remove("resumed_epochs");
    }
    r
}

/// Runs `sweep_src` with `dha run` (embedded coordinator, one worker, loopback) and returns what
/// each job came out as: the reference every scenario is compared with.
pub fn loopback_reference(sweep_name: &str, sweep_src: &str) -> BTreeMap<JobKey, Expected> {
    // Every scenario starts here: say at once what is missing.
    crate::netns::require_root();
    let dir = tempfile::tempdir().unwrap();
    let sweep = dir.path().join("ref.toml");
    fs::write(&sweep, sweep_src).unwrap();
    let db = dir.path().join("ref.db");
    let out = Command::new(DHA)
        .args(["run", sweep.to_str().unwrap(), "--workers", "1", "--slots-per-worker", "2", "--no-figures"])
        .args(["--db", db.to_str().unwrap()])
        .env("RUST_LOG", "warn")
        .stdin(Stdio::null())
        .output()
        .unwrap();
    assert!(out.status.success(), "loopback reference run: {}", String::from_utf8_lossy(&out.stderr));
    let jobs = results::jobs(&db, sweep_name);
    let counts = results::metric_counts(&db);
    jobs.iter()
        .map(|j| {
            let attempt = j.result_attempt.expect("reference job done");
            let e = Expected {
                result: comparable(j.result.as_ref().unwrap()),
                points: counts.get(&(j.id, attempt)).copied().unwrap_or(0),
            };
            ((j.config_hash.clone(), j.seed), e)
        })
        .collect()
}

/// The checks of every scenario: every job done exactly once (one result, exactly one `done`
/// attempt and it is the result's, every other attempt ended), every metric point of the
/// result's attempt stored, and results bit-identical to the loopback reference.
pub fn assert_exactly_once_and_identical(site: &Site, sweep: &str, reference: &BTreeMap<JobKey, Expected>) {
    assert_db(&site.db, sweep, reference);
}

/// [`assert_exactly_once_and_identical`] on a database file.
pub fn assert_db(db: &Path, sweep: &str, reference: &BTreeMap<JobKey, Expected>) {
    let (jobs, attempts, metrics) = (results::jobs(db, sweep), results::attempts(db), results::metric_counts(db));
    assert_eq!(jobs.len(), reference.len(), "jobs of sweep {sweep}");
    for j in &jobs {
        assert_eq!(j.status, JobStatus::Done, "job {}: {j:?}", j.id);
        let done: Vec<&AttemptRow> =
            attempts.iter().filter(|a| a.job_id == j.id && a.outcome == Some(AttemptOutcome::Done)).collect();
        assert_eq!(done.len(), 1, "job {} done {} times: {attempts:#?}", j.id, done.len());
        assert_eq!(Some(done[0].attempt), j.result_attempt, "job {}", j.id);
        let want = reference.get(&(j.config_hash.clone(), j.seed)).unwrap_or_else(|| panic!("job {} unknown", j.id));
        let got = comparable(j.result.as_ref().unwrap());
        assert_eq!(got, want.result, "job {} ({} seed {}) differs from the loopback run", j.id, j.config_hash, j.seed);
        let points = metrics.get(&(j.id, done[0].attempt)).copied().unwrap_or(0);
        assert_eq!(points, want.points, "metric points of job {} attempt {}", j.id, done[0].attempt);
    }
    let open: Vec<&AttemptRow> = attempts.iter().filter(|a| a.outcome.is_none()).collect();
    assert!(open.is_empty(), "attempts without an outcome: {open:#?}");
}

/// `dha coordinator ... --print-zenoh-config`: the zenohd configuration a user would make.
pub fn print_zenoh_config(site: &Site, args: &[&str]) -> PathBuf {
    let out = Command::new(DHA)
        .args(["coordinator", "--print-zenoh-config", "--namespace", &site.namespace])
        .args(args)
        .output()
        .unwrap();
    assert!(out.status.success(), "--print-zenoh-config: {}", String::from_utf8_lossy(&out.stderr));
    site.write("zenohd.json5", &String::from_utf8_lossy(&out.stdout))
}

/// Starts zenohd on `host` with `config` and waits until it accepts TCP connections there.
pub fn start_zenohd(site: &mut Site, host: &str, config: &Path) {
    let zenohd = zenohd_path();
    site.spawn(host, "zenohd", &zenohd, &["-c".into(), config.display().to_string()]);
    wait_listening(site, host, 7447);
}

/// Waits until something accepts TCP connections on `host`'s address at `port`.
pub fn wait_listening(site: &Site, host: &str, port: u16) {
    let addr = site.host(host).addr;
    wait_for(&format!("{host} to listen on port {port}"), Duration::from_secs(20), || {
        let probe = format!("exec 3<>/dev/tcp/{addr}/{port}");
        let up = site.host(host).command("bash").args(["-c", &probe]).output();
        up.is_ok_and(|o| o.status.success())
    });
}
