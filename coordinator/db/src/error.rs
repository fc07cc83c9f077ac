//! Why a read failed.

/// Why the database could not be opened or read.
#[derive(Debug, thiserror::Error)]
pub enum DbError {
    #[error(
        "no results database at {path}; start a sweep with `dha run SWEEP --db {path}` (or `dha coordinator --db {path}`) first"
    )]
    Missing { path: String },
    #[error("cannot open the results database {path}: {source}")]
    Open { path: String, source: sqlx::Error },
    #[error("{path} is not a dha results database (it has no jobs table)")]
    NotResults { path: String },
    #[error(transparent)]
    Schema(#[from] SchemaError),
    #[error("cannot read the results database: {0}")]
    Query(sqlx::Error),
    /// A row holds what this release does not expect (a column missing, a value of another
    /// type): a database this release cannot read, never a panic.
    #[error("the results database holds something this release cannot read: {0}")]
    Decode(String),
    #[error("unknown sweep `{0}`")]
    UnknownSweep(String),
    #[error(transparent)]
    Filter(#[from] FilterError),
}

impl DbError {
    /// Whether the same call may succeed later (the database was busy or failed to answer).
    pub fn retryable(&self) -> bool {
        matches!(self, DbError::Query(_) | DbError::Open { .. })
    }
}

impl From<sqlx::Error> for DbError {
    fn from(e: sqlx::Error) -> Self {
        match e {
            sqlx::Error::ColumnDecode { .. }
            | sqlx::Error::ColumnNotFound(_)
            | sqlx::Error::ColumnIndexOutOfBounds { .. }
            | sqlx::Error::Decode(_)
            | sqlx::Error::TypeNotFound { .. } => DbError::Decode(e.to_string()),
            other => DbError::Query(other),
        }
    }
}

/// A database whose schema is not the one this release reads.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SchemaError {
    #[error(
        "the results database {path} is at schema version {found}, newer than this release of dha reads (version {supported}): read it with the release that wrote it, or a newer one"
    )]
    Newer { path: String, found: i64, supported: i64 },
    #[error(
        "the results database {path} is at schema version {found}, older than this release of dha reads (version {supported}): open it once with `dha coordinator --db {path}` (it migrates the database, then stop it with Ctrl-C) and read it again"
    )]
    Older { path: String, found: i64, supported: i64 },
    #[error(
        "the results database {path}: migration {version} did not complete; restore the file from a copy, or open it with `dha coordinator --db {path}` to see why"
    )]
    Incomplete { path: String, version: i64 },
}

/// A filter or sort key that names no column, or a value of the wrong type for its column.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FilterError {
    #[error("unknown column `{key}`; use one of {}", known.join(", "))]
    UnknownKey { key: String, known: Vec<&'static str> },
    #[error("filter {key}={value}: `{column}` is {expected}")]
    BadValue { key: String, value: String, column: &'static str, expected: &'static str },
}
