//! Child processes of a test: killed and reaped when dropped, pass or fail, and their logs'
//! last lines printed when the test is failing.

use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::Duration;

/// A child process whose stdout and stderr go to `log`.
#[derive(Debug)]
pub struct Proc {
    pub name: String,
    pub child: Child,
    pub log: PathBuf,
    /// Log lines shown when the test panics (0: none).
    pub tail: usize,
}

impl Proc {
    /// Starts `command` with stdin closed and its output appended to `log`.
    pub fn spawn(name: &str, mut command: Command, log: &Path) -> Proc {
        let file = fs::OpenOptions::new().create(true).append(true).open(log).expect("the log file");
        let child = command
            .stdin(Stdio::null())
            .stdout(file.try_clone().expect("the log file"))
            .stderr(file)
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {name}: {e}"));
        Proc { name: name.to_owned(), child, log: log.to_owned(), tail: 40 }
    }

    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Sends `signal` (`TERM`, `STOP`, `CONT`, ...) through kill(1).
    pub fn signal(&self, signal: &str) {
        let ok = Command::new("kill").args([&format!("-{signal}"), &self.pid().to_string()]).status();
        assert!(ok.is_ok_and(|s| s.success()), "kill -{signal} {}", self.name);
    }

    /// SIGKILL, and waits for the process to be gone.
    pub fn kill9(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    /// The exit status once it has exited.
    pub fn exited(&mut self) -> Option<ExitStatus> {
        self.child.try_wait().expect("the child can be waited for")
    }

    /// Waits up to `timeout` for the process to exit.
    pub fn wait_exit(&mut self, timeout: Duration) -> ExitStatus {
        let name = self.name.clone();
        crate::wait_until(&format!("{name} to exit"), timeout, || self.exited())
    }

    pub fn log_text(&self) -> String {
        fs::read_to_string(&self.log).unwrap_or_default()
    }

    /// Whether the log holds `text` yet.
    pub fn logged(&self, text: &str) -> bool {
        self.log_text().contains(text)
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
        if std::thread::panicking() && self.tail > 0 {
            let text = self.log_text();
            let tail: Vec<&str> = text.lines().rev().take(self.tail).collect();
            eprintln!("----- {} ({}, last lines) -----", self.name, self.log.display());
            for line in tail.iter().rev() {
                eprintln!("{line}");
            }
        }
    }
}
