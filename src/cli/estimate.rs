//! A sweep's estimate as `dha estimate`, `dha run` and `dha launch` show it: calibrating what the
//! cache lacks behind a progress bar, and the line printed before a sweep starts.

use dha_exec::cost::{Options, SweepEstimate, estimate};
use dha_proto::Sweep;
use indicatif::{ProgressBar, ProgressStyle};

use dha_exec::calibration;

/// This `dha` build, as the calibration cache names it (a rebuilt binary is measured again).
pub fn build() -> String {
    calibration::build_of("dha", std::env::current_exe().ok().as_deref())
}

/// Seconds of measurement per kind of job, by default.
pub const CALIBRATION_SECONDS: f64 = 2.0;

/// The estimate of `sweep`, calibrating what the cache lacks behind a progress bar (on stderr,
/// when `show`), the cache updated.
pub fn estimate_with_progress(sweep: &Sweep, opts: &Options, fresh: bool, show: bool) -> anyhow::Result<SweepEstimate> {
    let mut cal = calibration::load(fresh, &build());
    let bar = if show { ProgressBar::new_spinner() } else { ProgressBar::hidden() };
    bar.set_style(
        ProgressStyle::with_template("{spinner} calibrating this machine: {msg} ({elapsed})")
            .expect("a valid template"),
    );
    let mut progress = |what: &str| {
        bar.set_message(what.to_owned());
        bar.tick();
    };
    let result = estimate(sweep, opts, &mut cal, &mut progress);
    bar.finish_and_clear();
    if let Err(e) = calibration::save(&cal) {
        eprintln!("warning: the calibration was not cached: {e:#}");
    }
    Ok(result?)
}

/// Prints the estimate of `sweep` on stderr before it starts (`dha run`, `dha launch`) and
/// returns each job's seconds; an estimate that cannot be made is a warning, not an error.
pub fn announce(sweep: &Sweep, opts: &Options) -> Vec<f64> {
    match estimate_with_progress(sweep, opts, false, true) {
        Ok(e) => {
            eprintln!("{}", e.summary());
            e.per_job
        }
        Err(e) => {
            eprintln!("warning: no estimate of the sweep's cost: {e:#}");
            Vec::new()
        }
    }
}
