//! A cluster on this machine, as `dha run` and the orchestrator's benchmarks start it: a
//! coordinator in this process, its embedded router on a free loopback port, and worker
//! processes connected to it.
//!
//! The coordinator is this crate's; a worker is whatever program the caller names (`dha worker`
//! of the running binary), given `--connect ENDPOINT --namespace NS` after its own arguments, so
//! this crate knows nothing of workers beyond how to start, count and stop them.

use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::Duration;

use dha_proto::Keys;
use dha_proto::net::{Mode, NetSettings};
use tokio::process::{Child, Command};

use crate::server::{Coordinator, CoordinatorConfig, StartError};

/// A loopback port that was free a moment ago.
pub fn free_port() -> std::io::Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port())
}

/// A namespace (and so a spool) per database, stable across runs and releases: an interrupted
/// run's undelivered outcomes are delivered by the next run on the same database.
pub fn namespace_for(db: &Path) -> String {
    let abs = std::path::absolute(db).unwrap_or_else(|_| db.to_owned());
    // FNV-1a: stable across releases, unlike DefaultHasher.
    let mut h: u64 = 0xcbf29ce484222325;
    for b in abs.to_string_lossy().bytes() {
        h = (h ^ u64::from(b)).wrapping_mul(0x100000001b3);
    }
    format!("run-{:012x}", h & 0xffff_ffff_ffff)
}

/// How a [`LocalCluster`]'s coordinator runs.
#[derive(Debug, Clone)]
pub struct LocalConfig {
    pub db: PathBuf,
    pub namespace: String,
    pub lease: Duration,
    pub grace: Duration,
    /// Model sizes and upload staging.
    pub uploads: crate::uploads::UploadLimits,
}

/// A coordinator on loopback, for worker processes of this machine.
#[derive(Debug)]
pub struct LocalCluster {
    coordinator: Coordinator,
    endpoint: String,
    namespace: String,
}

/// Why a local cluster could not start.
#[derive(Debug, thiserror::Error)]
pub enum LocalError {
    #[error("no free loopback port: {0}")]
    Port(std::io::Error),
    #[error("invalid namespace: {0}")]
    Namespace(String),
    #[error(transparent)]
    Start(#[from] StartError),
    #[error("cannot start a worker process {program}: {source}")]
    Spawn { program: String, source: std::io::Error },
}

/// The worker processes to start: `program args... --connect ENDPOINT --namespace NS`.
#[derive(Debug, Clone)]
pub struct WorkerCommand {
    pub program: PathBuf,
    pub args: Vec<String>,
    /// `RUST_LOG` of the workers, unless `DHA_WORKER_LOG` says otherwise.
    pub log: String,
}

impl LocalCluster {
    /// Starts the coordinator on `config.db` with its router on `tcp/127.0.0.1:<free port>`.
    pub async fn start(config: &LocalConfig) -> Result<LocalCluster, LocalError> {
        let endpoint = format!("tcp/127.0.0.1:{}", free_port().map_err(LocalError::Port)?);
        let keys = Keys::new(&config.namespace).map_err(|e| LocalError::Namespace(e.to_string()))?;
        let mut net = NetSettings::new(Mode::Router);
        net.listen = vec![endpoint.clone()];
        let coordinator = Coordinator::start(CoordinatorConfig {
            db: config.db.clone(),
            keys,
            net,
            zenoh_config: None,
            lease: config.lease,
            grace: config.grace,
            uploads: config.uploads.clone(),
        })
        .await?;
        Ok(LocalCluster { coordinator, endpoint, namespace: config.namespace.clone() })
    }

    pub fn coordinator(&self) -> &Coordinator {
        &self.coordinator
    }

    /// Where workers connect.
    pub fn endpoint(&self) -> &str {
        &self.endpoint
    }

    pub fn namespace(&self) -> &str {
        &self.namespace
    }

    /// Starts `n` worker processes of `command`, connected to this cluster; they are killed if
    /// the returned [`Workers`] is dropped.
    pub fn spawn_workers(&self, n: usize, command: &WorkerCommand) -> Result<Workers, LocalError> {
        let mut children = Vec::with_capacity(n);
        for _ in 0..n {
            let child = Command::new(&command.program)
                .args(&command.args)
                .args(["--connect", &self.endpoint, "--namespace", &self.namespace])
                .env("RUST_LOG", std::env::var("DHA_WORKER_LOG").unwrap_or_else(|_| command.log.clone()))
                // The embedded router has no users: credentials meant for a cluster would only
                // confuse the handshake.
                .env_remove("DHA_USER")
                .env_remove("DHA_PASSWORD")
                .env_remove("DHA_CONNECT")
                .stdin(Stdio::null())
                .stdout(Stdio::null())
                .kill_on_drop(true)
                .spawn()
                .map_err(|source| LocalError::Spawn { program: command.program.display().to_string(), source })?;
            children.push(child);
        }
        Ok(Workers { children })
    }

    /// Stops the coordinator (see [`Coordinator::shutdown`]).
    pub async fn shutdown(self) {
        self.coordinator.shutdown().await;
    }
}

/// Worker child processes, killed when dropped.
#[derive(Debug)]
pub struct Workers {
    children: Vec<Child>,
}

impl Workers {
    /// How many are still running.
    pub fn alive(&mut self) -> usize {
        self.children.iter_mut().map(|c| c.try_wait()).filter(|w| matches!(w, Ok(None))).count()
    }

    /// SIGTERM, then up to `grace` for a clean exit, then SIGKILL; returns once all are gone.
    pub async fn stop(mut self, grace: Duration) {
        for c in &self.children {
            if let Some(pid) = c.id() {
                terminate(pid);
            }
        }
        let all = async {
            for c in &mut self.children {
                let _ = c.wait().await;
            }
        };
        if tokio::time::timeout(grace, all).await.is_err() {
            for c in &mut self.children {
                let _ = c.start_kill();
                let _ = c.wait().await;
            }
        }
    }
}

/// SIGTERM through kill(1): the workspace denies unsafe code, so no libc::kill.
#[cfg(unix)]
fn terminate(pid: u32) {
    let _ = std::process::Command::new("kill").args(["-TERM", &pid.to_string()]).status();
}

#[cfg(not(unix))]
fn terminate(_pid: u32) {}

#[cfg(test)]
mod tests {
    use std::time::Instant;

    use super::*;

    #[test]
    fn a_database_s_namespace_is_stable_and_its_own() {
        let a = namespace_for(Path::new("/data/a.db"));
        assert_eq!(a, namespace_for(Path::new("/data/a.db")));
        assert_ne!(a, namespace_for(Path::new("/data/b.db")));
        // Pinned: a release that changed it would strand an interrupted run's spooled outcomes.
        assert_eq!(a, "run-14809da95a42");
        assert!(Keys::new(&a).is_ok());
    }

    fn shell(script: &str) -> WorkerCommand {
        // `sh -c SCRIPT sh --connect E --namespace N`: the cluster's arguments become $1...
        WorkerCommand { program: "sh".into(), args: vec!["-c".into(), script.into(), "sh".into()], log: "off".into() }
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_local_cluster_serves_on_loopback_and_stops_its_workers() {
        let dir = tempfile::tempdir().unwrap();
        let db = dir.path().join("local.db");
        let config = LocalConfig {
            db: db.clone(),
            namespace: namespace_for(&db),
            lease: Duration::from_secs(30),
            grace: Duration::from_secs(1),
            uploads: Default::default(),
        };
        let cluster = LocalCluster::start(&config).await.unwrap();
        assert!(cluster.endpoint().starts_with("tcp/127.0.0.1:"), "{}", cluster.endpoint());
        // The coordinator answers a client on the endpoint the workers are given.
        let mut net = NetSettings::new(Mode::Client);
        net.connect = vec![cluster.endpoint().to_owned()];
        net.connect_timeout_ms = Some(10_000);
        let client = crate::Client::connect(net, Keys::new(cluster.namespace()).unwrap(), None).await.unwrap();
        assert!(client.status(None).await.unwrap().sweeps.is_empty());
        client.close().await;

        // Workers that note their SIGTERM, and then their arguments (so a line in `seen` means
        // that worker's trap is set), then one that ignores SIGTERM.
        let seen = dir.path().join("args");
        let termed = dir.path().join("termed");
        let script = format!(
            "trap 'echo >> {}; exit 0' TERM; echo \"$@\" >> {}; while :; do sleep 0.05; done",
            termed.display(),
            seen.display()
        );
        let mut polite = cluster.spawn_workers(2, &shell(&script)).unwrap();
        let deaf = dir.path().join("deaf");
        let deaf_script = format!("trap '' TERM; echo > {}; while :; do sleep 0.05; done", deaf.display());
        let mut stubborn = cluster.spawn_workers(1, &shell(&deaf_script)).unwrap();
        let start = Instant::now();
        let ready = || std::fs::read_to_string(&seen).map_or(0, |s| s.lines().count());
        while ready() < 2 || !deaf.exists() || polite.alive() + stubborn.alive() < 3 {
            assert!(start.elapsed() < Duration::from_secs(10), "the workers did not start");
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        let args = std::fs::read_to_string(&seen).unwrap();
        for line in args.lines() {
            assert_eq!(line, format!("--connect {} --namespace {}", cluster.endpoint(), cluster.namespace()));
        }
        polite.stop(Duration::from_secs(30)).await;
        let terms = std::fs::read_to_string(&termed).unwrap_or_default();
        assert_eq!(terms.lines().count(), 2, "both workers got SIGTERM and exited on it");
        let t = Instant::now();
        stubborn.stop(Duration::from_millis(300)).await;
        let waited = t.elapsed();
        assert!(waited >= Duration::from_millis(300), "the grace period is given: {waited:?}");
        cluster.shutdown().await;
        assert!(db.exists());
    }
}
