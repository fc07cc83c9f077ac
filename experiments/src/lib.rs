//! The paper's figures, regenerated from the dha results database alone.
//!
//! [`render`] opens the SQLite database read-only through the read layer ([`dha_db`]; the
//! coordinator is its only writer, and may still be running a sweep), re-parses every stored sweep file to learn what the sweep varies
//! and how to plot it, and draws each sweep's done results as a PNG and an SVG with the same
//! content, plus an `index.html` that shows them all with the sweep's parameters and job
//! counts.
//!
//! What is drawn, per [`dha_proto::PlotSpec::kind`]:
//! - `axis`: the metric against the sweep's `x` axis, one line per combination of the other
//!   varied settings, the mean over seeds with a min-max or +-std band (paper Fig. 2, 3a, 3c);
//! - `horizon`: the error against prediction time (Fig. 3b);
//! - `observables`: per-observable errors in original units (Fig. 3d);
//! - for every sweep with such results, the energy share per isotypic subspace over time
//!   (Fig. 1c) and the Koopman eigenvalues of one eDAE by isotypic subspace (Fig. 3e).
//!
//! Different settings are never pooled into one point: runs are grouped by their whole job
//! spec minus the seed, and configurations that the sweep's varied settings do not tell apart
//! become separate, labelled series, reported in [`SweepReport::notes`].
//!
//! [`draw_curves`] draws learning curves handed over by the caller (`dha fidelity`), with the
//! same look.
//!
//! Deliberately absent: any writing to the database, any system font (DejaVu Sans is
//! embedded), any network or JavaScript.

mod curves;
mod data;
mod draw;
mod error;
mod html;
pub mod paper;
mod published;
pub mod replay;
pub mod spectrum;
mod style;

use std::fmt;
use std::path::{Path, PathBuf};

use dha_db::{Db, JobStatus, StoredJob, StoredSweep};

pub use curves::{Curve, CurvesPlot, draw_curves};
pub use error::{FigureError, Result};

/// What [`render`] draws.
#[derive(Debug, Clone, Default)]
pub struct FigureOptions {
    /// Render only these sweeps (by name); empty renders every sweep in the database. A name
    /// that is not in the database is an error. `index.html` still lists every sweep.
    pub sweeps: Vec<String>,
    /// Draw the paper's published points and curves (`paper::published`) beside ours, on
    /// every panel whose runs have a paper point's settings.
    pub paper: bool,
}

/// What [`render`] did.
#[derive(Debug, Clone)]
pub struct Report {
    pub db: PathBuf,
    pub out_dir: PathBuf,
    /// `out_dir/index.html`.
    pub index: PathBuf,
    /// Every sweep in the database, in creation order.
    pub sweeps: Vec<SweepReport>,
}

/// What happened to one sweep.
#[derive(Debug, Clone)]
pub struct SweepReport {
    pub name: String,
    /// Whether this call rendered the sweep (see [`FigureOptions::sweeps`]).
    pub selected: bool,
    pub jobs: JobCounts,
    /// Figures written by this call.
    pub figures: Vec<Figure>,
    /// Why no figure was drawn, when none was.
    pub skipped: Option<String>,
    /// What the figures leave out or had to work around: missing seeds and points, diverged
    /// results, configurations drawn as extra series, unreadable rows.
    pub notes: Vec<String>,
}

/// One figure, written twice with the same content.
#[derive(Debug, Clone)]
pub struct Figure {
    /// File stem: `<sweep>` or `<sweep>_<what>`.
    pub stem: String,
    pub png: PathBuf,
    pub svg: PathBuf,
    /// The plotted numbers (series, means, bands, seed counts) as JSON.
    pub json: PathBuf,
    /// One sentence saying what it shows.
    pub caption: String,
}

/// Jobs of a sweep by status.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct JobCounts {
    pub total: usize,
    pub queued: usize,
    pub running: usize,
    pub done: usize,
    pub failed: usize,
    pub cancelled: usize,
    /// Trials of a search waiting at a rung for their decision.
    pub paused: usize,
    /// Trials a search stopped early (their results are those of their rung: not drawn beside
    /// the trials that ran in full).
    pub pruned: usize,
}

impl JobCounts {
    /// The counts of `jobs` by status (a status this release does not know counts in `total`
    /// only).
    pub fn of(jobs: &[StoredJob]) -> JobCounts {
        let mut counts = JobCounts { total: jobs.len(), ..JobCounts::default() };
        for job in jobs {
            match job.status {
                JobStatus::Queued => counts.queued += 1,
                JobStatus::Running => counts.running += 1,
                JobStatus::Done => counts.done += 1,
                JobStatus::Failed => counts.failed += 1,
                JobStatus::Cancelled => counts.cancelled += 1,
                JobStatus::Paused => counts.paused += 1,
                JobStatus::Pruned => counts.pruned += 1,
                JobStatus::Other(_) => {}
            }
        }
        counts
    }

    /// Jobs that may still complete: queued, running or paused at a rung.
    pub fn pending(&self) -> usize {
        self.queued + self.running + self.paused
    }
}

impl fmt::Display for JobCounts {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} of {} jobs done", self.done, self.total)?;
        let mut rest = Vec::new();
        if self.failed > 0 {
            rest.push(format!("{} failed", self.failed));
        }
        if self.pruned > 0 {
            rest.push(format!("{} pruned", self.pruned));
        }
        if self.pending() > 0 {
            rest.push(format!("{} pending", self.pending()));
        }
        if self.cancelled > 0 {
            rest.push(format!("{} cancelled", self.cancelled));
        }
        if !rest.is_empty() {
            write!(f, " ({})", rest.join(", "))?;
        }
        Ok(())
    }
}

impl fmt::Display for Report {
    /// Plain lines for a terminal: where the figures are, then one line per sweep with what
    /// was drawn or why it was skipped, then the notes.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let drawn: usize = self.sweeps.iter().map(|s| s.figures.len()).sum();
        writeln!(
            f,
            "{drawn} figures (PNG, SVG and the plotted numbers as JSON) in {}; open {}",
            self.out_dir.display(),
            self.index.display()
        )?;
        for sweep in &self.sweeps {
            if !sweep.selected {
                continue;
            }
            write!(f, "{}: {}", sweep.name, sweep.jobs)?;
            match &sweep.skipped {
                Some(why) => writeln!(f, ", skipped: {why}")?,
                None => {
                    let stems: Vec<&str> = sweep.figures.iter().map(|g| g.stem.as_str()).collect();
                    writeln!(f, ": {}", stems.join(", "))?;
                }
            }
            for note in &sweep.notes {
                writeln!(f, "  note: {note}")?;
            }
        }
        Ok(())
    }
}

/// Draws the figures of every (selected) sweep in the database at `db` into `out_dir`
/// (created if missing) and writes `out_dir/index.html`.
///
/// Reads the database in one read-only transaction, so a sweep that is still running is drawn
/// as of that moment. Fails when the database cannot be read, a requested sweep does not exist
/// or a file cannot be written; a sweep without done results, or whose stored sweep file no
/// longer parses, is skipped and says why in its [`SweepReport`].
pub async fn render(db: &Path, out_dir: &Path, options: &FigureOptions) -> Result<Report> {
    let pool = Db::open(db).await.map_err(FigureError::Open)?;
    let sweeps = pool.stored_sweeps(None).await;
    pool.close().await;
    let sweeps = sweeps.map_err(|error| FigureError::Read { path: db.to_owned(), error })?;
    let known: Vec<&str> = sweeps.iter().map(|s| s.name.as_str()).collect();
    for wanted in &options.sweeps {
        if !known.contains(&wanted.as_str()) {
            return Err(FigureError::no_sweep(wanted, db, &known));
        }
    }
    std::fs::create_dir_all(out_dir).map_err(|error| FigureError::Io {
        what: "create the figure directory",
        path: out_dir.to_owned(),
        error,
    })?;
    let db = db.to_path_buf();
    let out_dir = out_dir.to_path_buf();
    let options = options.clone();
    tokio::task::spawn_blocking(move || draw_all(db, out_dir, &options, sweeps))
        .await
        .map_err(|_| FigureError::Panicked("drawing"))?
}

/// The sweep `sweep` of the database at `db` beside the paper's published points
/// ([`paper::compare`]), read in one read-only transaction.
pub async fn compare_with_paper(db: &Path, sweep: &str) -> Result<paper::Comparison> {
    let pool = Db::open(db).await.map_err(FigureError::Open)?;
    let found = pool.stored_sweeps(Some(sweep)).await;
    // Only when the sweep is missing: the sweeps' names (their job counts, not their jobs), to
    // say what the database holds.
    let others = match &found {
        Ok(f) if f.is_empty() => Some(pool.status(None).await),
        _ => None,
    };
    pool.close().await;
    let read = |error| FigureError::Read { path: db.to_owned(), error };
    let mut found = found.map_err(read)?;
    let Some(stored) = found.pop() else {
        let held = others.transpose().map_err(read)?.map(|s| s.sweeps).unwrap_or_default();
        let names: Vec<&str> = held.iter().map(|s| s.name.as_str()).collect();
        return Err(FigureError::no_sweep(sweep, db, &names));
    };
    tokio::task::spawn_blocking(move || paper::compare(&stored)).await.map_err(|_| FigureError::Panicked("comparison"))
}

/// One sweep's figures as data, for a caller that draws them itself (the dashboard), with the
/// paper's published points and curves beside ours where they meet.
#[derive(Debug, Clone)]
pub struct SweepFigures {
    /// Each figure's plotted numbers, the same JSON `dha figures` writes beside it as
    /// `<stem>.json` (title, caption, notes and the chart: series of mean and band over seeds,
    /// axis labels, log axes).
    pub figures: Vec<serde_json::Value>,
    /// Why no figure can be drawn, when none can.
    pub skipped: Option<String>,
    /// What the figures leave out (as in [`SweepReport::notes`]).
    pub notes: Vec<String>,
}

/// The figures of the sweep `sweep` as data, read from `db` in one read-only transaction;
/// `None` when the database has no sweep of that name.
pub async fn figure_data(db: &Db, sweep: &str) -> Result<Option<SweepFigures>> {
    let mut sweeps =
        db.stored_sweeps(Some(sweep)).await.map_err(|error| FigureError::Read { path: db.path().to_owned(), error })?;
    let Some(stored) = sweeps.pop() else {
        return Ok(None);
    };
    // Planning parses the sweep file and groups every job: CPU work, off the async threads.
    let plan = tokio::task::spawn_blocking(move || {
        let plan = data::plan(&stored, true);
        SweepFigures {
            figures: plan.figures.iter().map(|f| f.data()).collect(),
            skipped: plan.skipped,
            notes: plan.notes,
        }
    })
    .await
    .map_err(|_| FigureError::Panicked("planning"))?;
    Ok(Some(plan))
}

/// Draws `figure` as `<out_dir>/<stem>.png` and `.svg` (the same content) and writes its
/// plotted numbers to `<stem>.json`.
fn write_figure(figure: &data::FigureSpec, out_dir: &Path) -> Result<Figure> {
    let png = out_dir.join(format!("{}.png", figure.stem));
    let svg = out_dir.join(format!("{}.svg", figure.stem));
    let json = out_dir.join(format!("{}.json", figure.stem));
    draw::figure(figure, &png, &svg).map_err(|message| FigureError::Draw { stem: figure.stem.clone(), message })?;
    let data = serde_json::to_string_pretty(&figure.data())
        .map_err(|e| FigureError::Draw { stem: figure.stem.clone(), message: format!("rendering its data: {e}") })?
        + "\n";
    std::fs::write(&json, data).map_err(|error| FigureError::Io { what: "write", path: json.clone(), error })?;
    Ok(Figure { stem: figure.stem.clone(), png, svg, json, caption: figure.caption.clone() })
}

fn draw_all(db: PathBuf, out_dir: PathBuf, options: &FigureOptions, sweeps: Vec<StoredSweep>) -> Result<Report> {
    style::register_fonts()?;
    let mut reports = Vec::new();
    let mut pages = Vec::new();
    for stored in &sweeps {
        let selected = options.sweeps.is_empty() || options.sweeps.contains(&stored.name);
        let plan = data::plan(stored, options.paper);
        let mut report = SweepReport {
            name: stored.name.clone(),
            selected,
            jobs: JobCounts::of(&stored.jobs),
            figures: Vec::new(),
            skipped: plan.skipped.clone(),
            notes: plan.notes.clone(),
        };
        if selected {
            for figure in &plan.figures {
                report.figures.push(write_figure(figure, &out_dir)?);
            }
        }
        pages.push(html::SweepPage { stored, plan, selected });
        reports.push(report);
    }
    let index = out_dir.join("index.html");
    let text = html::index(&db, &out_dir, &pages);
    std::fs::write(&index, text).map_err(|error| FigureError::Io { what: "write", path: index.clone(), error })?;
    Ok(Report { db, out_dir, index, sweeps: reports })
}
