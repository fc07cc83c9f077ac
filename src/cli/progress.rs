//! Progress of a sweep on stderr: an indicatif bar on a terminal, plain lines otherwise (CI,
//! pipes, logs).

use std::io::IsTerminal;
use std::time::{Duration, Instant};

use dha_proto::JobCounts;
use indicatif::{ProgressBar, ProgressStyle};

#[derive(Debug)]
pub struct Progress {
    sweep: String,
    bar: Option<ProgressBar>,
    last_line: Option<(Instant, JobCounts)>,
}

impl Progress {
    pub fn new(sweep: &str) -> Progress {
        let bar = std::io::stderr().is_terminal().then(|| {
            let bar = ProgressBar::new(0);
            bar.set_style(
                ProgressStyle::with_template("{prefix} [{elapsed_precise}] {wide_bar} {pos}/{len} {msg} (eta {eta})")
                    .unwrap_or_else(|_| ProgressStyle::default_bar()),
            );
            bar.set_prefix(sweep.to_owned());
            bar
        });
        Progress { sweep: sweep.to_owned(), bar, last_line: None }
    }

    pub fn update(&mut self, c: &JobCounts) {
        let finished = c.done + c.failed + c.cancelled + c.pruned;
        if let Some(bar) = &self.bar {
            bar.set_length(c.total());
            bar.set_position(finished);
            bar.set_message(format!("running {} failed {}", c.running, c.failed));
            return;
        }
        let due = match &self.last_line {
            None => true,
            Some((at, last)) => last != c && at.elapsed() >= Duration::from_secs(2),
        };
        if due {
            eprintln!("{}", self.line(c));
            self.last_line = Some((Instant::now(), c.clone()));
        }
    }

    fn line(&self, c: &JobCounts) -> String {
        let mut line = format!(
            "{}: {}/{} finished (done {}, failed {}, cancelled {}",
            self.sweep,
            c.done + c.failed + c.cancelled + c.pruned,
            c.total(),
            c.done,
            c.failed,
            c.cancelled,
        );
        if c.pruned + c.paused > 0 {
            line.push_str(&format!(", pruned {}", c.pruned));
        }
        line.push_str(&format!("), running {}, queued {}", c.running, c.queued));
        if c.pruned + c.paused > 0 {
            line.push_str(&format!(", paused at a rung {}", c.paused));
        }
        line
    }

    pub fn finish(&mut self, c: &JobCounts) {
        if let Some(bar) = self.bar.take() {
            bar.finish_and_clear();
        }
        eprintln!("{}", self.line(c));
    }
}
