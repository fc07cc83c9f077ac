//! Why figures cannot be drawn.

use std::path::PathBuf;

/// What stopped `dha figures` (or a figure of `dha fidelity`, `dha model analyze`). None of
/// these goes away by itself: each names the file or the sweep to fix.
#[derive(Debug, thiserror::Error)]
pub enum FigureError {
    /// The results database cannot be opened.
    #[error(transparent)]
    Open(dha_db::DbError),
    /// The results database cannot be read.
    #[error("cannot read the results database {}: {error}", path.display())]
    Read { path: PathBuf, error: dha_db::DbError },
    /// A sweep the caller asked for is not in the database.
    #[error("no sweep named `{name}` in {}; it holds: {held}", db.display())]
    NoSweep { name: String, db: PathBuf, held: String },
    /// `dha replay` of a sweep that is not a model search (or has no done trial).
    #[error("sweep `{sweep}` has no done trial of a model search: replay a sweep with a [search] section that ran in full")]
    NoSearch { sweep: String },
    /// A directory or file cannot be written.
    #[error("cannot {what} {}: {error}", path.display())]
    Io { what: &'static str, path: PathBuf, error: std::io::Error },
    /// Drawing a figure failed (plotters' message, with the file it was drawing).
    #[error("cannot draw {stem}: {message}")]
    Draw { stem: String, message: String },
    /// The font compiled into the binary does not load.
    #[error("the embedded DejaVu Sans is not a valid font")]
    Font,
    /// A drawing or planning task panicked.
    #[error("the figure {0} task panicked")]
    Panicked(&'static str),
}

impl FigureError {
    /// No sweep `name` in the database `db`, which holds the sweeps `held`.
    pub(crate) fn no_sweep(name: &str, db: &std::path::Path, held: &[&str]) -> FigureError {
        FigureError::NoSweep {
            name: name.to_owned(),
            db: db.to_owned(),
            held: if held.is_empty() { "no sweeps".to_owned() } else { held.join(", ") },
        }
    }
}

pub type Result<T, E = FigureError> = std::result::Result<T, E>;
