//! The crate's error type. Each variant says whether a retry could help: none of these is
//! transient except [`KoopmanError::Cancelled`], which is a request, not a failure.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum KoopmanError {
    /// A data file is missing or malformed.
    #[error("{}: {message}", path.display())]
    Data { path: PathBuf, message: String },
    /// A configuration value that cannot be run (the field is named as in the job spec).
    #[error("{field}: {message}")]
    Config { field: String, message: String },
    /// The training loss became NaN or infinite.
    #[error("training diverged at epoch {epoch}: {what} is {value}")]
    Diverged { epoch: u32, what: &'static str, value: f64 },
    /// The caller asked to stop.
    #[error("cancelled")]
    Cancelled,
    /// The group-theoretic set-up failed.
    #[error("symmetry: {0}")]
    Symmetry(#[from] dha_harmonics::HarmonicsError),
    /// A numerical routine failed (e.g. the eigen-solver did not converge).
    #[error("numerics: {0}")]
    Numerics(String),
}

impl KoopmanError {
    pub fn config(field: &str, message: impl Into<String>) -> KoopmanError {
        KoopmanError::Config { field: field.to_owned(), message: message.into() }
    }

    pub fn data(path: impl Into<PathBuf>, message: impl Into<String>) -> KoopmanError {
        KoopmanError::Data { path: path.into(), message: message.into() }
    }
}
