//! Rust errors as Python exceptions: the classes of `dha._errors`, a `dha.Error` hierarchy whose
//! classes are also the builtin a Python user expects (`ValueError` for configurations and data,
//! `FileNotFoundError` for missing files, `ConnectionError` for a cluster that does not answer).
//! The messages are the CLI's.

use std::path::Path;

use dha_exec::execute::JobFailure;
use dha_exec::model_file::ReadError;
use dha_koopman::KoopmanError;
use dha_koopman::error::Retry;
use pyo3::prelude::*;
use pyo3::types::PyType;

/// Which class of `dha._errors` an error is raised as.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Kind {
    /// A job, sweep or argument that cannot be run (`ValueError`).
    Config,
    /// A dataset or array that is malformed (`ValueError`).
    Data,
    /// A file or directory that does not exist (`FileNotFoundError`).
    NotFound,
    /// A model file that is damaged or not a dha model (`ValueError`).
    ModelFile,
    /// Training diverged (`RuntimeError`).
    Training,
    /// This machine lacks what the job needs (`RuntimeError`).
    Unsupported,
    /// A results database that cannot be read (`RuntimeError`).
    Database,
    /// A coordinator that cannot be reached or refused (`ConnectionError`).
    Cluster,
    /// Anything else (`RuntimeError`).
    Internal,
}

impl Kind {
    fn class(self) -> &'static str {
        match self {
            Kind::Config => "ConfigError",
            Kind::Data => "DataError",
            Kind::NotFound => "NotFoundError",
            Kind::ModelFile => "ModelFileError",
            Kind::Training => "TrainingError",
            Kind::Unsupported => "UnsupportedError",
            Kind::Database => "DatabaseError",
            Kind::Cluster => "ClusterError",
            Kind::Internal => "Error",
        }
    }
}

/// An error on its way to Python.
#[derive(Debug)]
pub(crate) struct Error {
    pub kind: Kind,
    pub message: String,
}

impl Error {
    pub fn new(kind: Kind, message: impl Into<String>) -> Error {
        Error { kind, message: message.into() }
    }

    pub fn config(message: impl Into<String>) -> Error {
        Error::new(Kind::Config, message)
    }

    /// A bad argument: `name: message`.
    pub fn arg(name: &str, message: impl std::fmt::Display) -> Error {
        Error::new(Kind::Config, format!("{name}: {message}"))
    }
}

impl From<Error> for PyErr {
    fn from(e: Error) -> PyErr {
        Python::attach(|py| {
            let class = py
                .import("dha._errors")
                .and_then(|m| m.getattr(e.kind.class()))
                .and_then(|c| c.cast_into::<PyType>().map_err(PyErr::from));
            match class {
                Ok(class) => PyErr::from_type(class, e.message),
                Err(lookup) => lookup,
            }
        })
    }
}

/// An error about a file that does not exist is `NotFound`, any other `kind`. (Errors about
/// arrays name their argument, not a file: `data::from_arrays` raises them as data errors.)
fn about_path(path: &Path, kind: Kind) -> Kind {
    if path.exists() { kind } else { Kind::NotFound }
}

impl From<KoopmanError> for Error {
    fn from(e: KoopmanError) -> Error {
        let kind = match (&e, e.retry()) {
            (_, Retry::Elsewhere) => Kind::Unsupported,
            (KoopmanError::Data { path, .. }, _) => about_path(path, Kind::Data),
            (KoopmanError::Config { .. } | KoopmanError::Checkpoint(_), _) => Kind::Config,
            (KoopmanError::Diverged { .. }, _) => Kind::Training,
            _ => Kind::Internal,
        };
        Error::new(kind, e.to_string())
    }
}

impl From<dha_proto::SpecError> for Error {
    fn from(e: dha_proto::SpecError) -> Error {
        Error::new(Kind::Config, e.to_string())
    }
}

impl From<dha_harmonics::HarmonicsError> for Error {
    fn from(e: dha_harmonics::HarmonicsError) -> Error {
        Error::new(Kind::Config, e.to_string())
    }
}

impl From<dha_db::DbError> for Error {
    fn from(e: dha_db::DbError) -> Error {
        let kind = match &e {
            dha_db::DbError::Missing { .. } => Kind::NotFound,
            dha_db::DbError::Filter(_) | dha_db::DbError::UnknownSweep(_) => Kind::Config,
            _ => Kind::Database,
        };
        Error::new(kind, e.to_string())
    }
}

impl From<ReadError> for Error {
    fn from(e: ReadError) -> Error {
        let kind = match &e {
            ReadError::Io { error, .. } if error.kind() == std::io::ErrorKind::NotFound => Kind::NotFound,
            ReadError::Io { .. } => Kind::Internal,
            ReadError::TooLarge { .. } | ReadError::Invalid { .. } | ReadError::Noop { .. } => Kind::ModelFile,
        };
        Error::new(kind, e.to_string())
    }
}

impl From<dha_coordinator::ClientError> for Error {
    fn from(e: dha_coordinator::ClientError) -> Error {
        let kind = match &e {
            dha_coordinator::ClientError::Config(_) | dha_coordinator::ClientError::Namespace(_) => Kind::Config,
            _ => Kind::Cluster,
        };
        Error::new(kind, e.to_string())
    }
}

impl From<JobFailure> for Error {
    fn from(f: JobFailure) -> Error {
        use dha_proto::FailureKind;
        let kind = match f.kind {
            FailureKind::BadInput => Kind::Config,
            FailureKind::Diverged => Kind::Training,
            FailureKind::Machine => Kind::Unsupported,
            _ => Kind::Internal,
        };
        Error::new(kind, format!("training failed ({}): {}", f.kind.as_str(), f.message))
    }
}
