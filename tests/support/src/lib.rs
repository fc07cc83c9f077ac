//! What the end-to-end tests share, written once: a free loopback port, waiting for a condition
//! with a deadline, child processes that are killed (and show their logs) when a test ends,
//! a deployment of `dha coordinator` and `dha worker` processes on loopback, temporary results
//! databases and their reads, and the module graph of a crate's sources.
//!
//! A dev-dependency only (`publish = false`): nothing here is part of `dha`.

pub mod deployment;
pub mod graph;
pub mod proc;
pub mod results;

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

pub use deployment::Deployment;
pub use proc::Proc;

/// A loopback port that was free a moment ago (bind to port 0, read it, let it go).
pub fn free_port() -> u16 {
    let listener = std::net::TcpListener::bind("127.0.0.1:0").expect("a free loopback port");
    listener.local_addr().expect("a bound listener has an address").port()
}

/// Polls `cond` every 50 ms until it holds; panics naming `what` once `timeout` has passed.
pub fn wait_for(what: &str, timeout: Duration, mut cond: impl FnMut() -> bool) {
    wait_until(what, timeout, || cond().then_some(()));
}

/// Polls `probe` every 50 ms until it returns a value; panics naming `what` once `timeout` has
/// passed.
pub fn wait_until<T>(what: &str, timeout: Duration, mut probe: impl FnMut() -> Option<T>) -> T {
    let start = Instant::now();
    loop {
        if let Some(v) = probe() {
            return v;
        }
        assert!(start.elapsed() < timeout, "timed out after {timeout:?} waiting for {what}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// A results database path in a temporary directory of its own (removed when dropped); the
/// file itself is not created.
#[derive(Debug)]
pub struct TempDb {
    dir: tempfile::TempDir,
    path: PathBuf,
}

impl TempDb {
    pub fn new(file_name: &str) -> TempDb {
        let dir = tempfile::tempdir().expect("a temporary directory");
        let path = dir.path().join(file_name);
        TempDb { dir, path }
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The directory, for other files beside the database.
    pub fn dir(&self) -> &Path {
        self.dir.path()
    }
}

/// A worker's capabilities for a test that speaks the protocol itself: every f32 job, no
/// bf16, 64 GiB, no datasets.
pub fn capabilities() -> dha_proto::Capabilities {
    dha_proto::Capabilities {
        cores: 2,
        threads_per_job: 1,
        f32_isa: "avx2".into(),
        bf16: None,
        max_memory: 64 << 30,
        datasets: Vec::new(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn waiting_returns_the_value_or_names_what_timed_out() {
        let mut n = 0;
        assert_eq!(
            wait_until("n to reach 3", Duration::from_secs(5), || {
                n += 1;
                (n >= 3).then_some(n)
            }),
            3
        );
        let e = std::panic::catch_unwind(|| wait_for("never", Duration::from_millis(120), || false)).unwrap_err();
        assert!(e.downcast_ref::<String>().unwrap().contains("waiting for never"));
        let p = free_port();
        assert!(std::net::TcpListener::bind(("127.0.0.1", p)).is_ok(), "port {p} is free again");
    }
}
