//! `dha dashboard`: a web application over a results database, live while a coordinator
//! writes it.
//!
//! - [`db`]: the answers of the API, from the read layer's typed queries ([`dha_db`]: a pool
//!   opened read-only, every request parameter bound, column names only from fixed lists); the
//!   figures are drawn from the same pool;
//! - `api`: the routes, the JSON API under `/api/` (documented in the README) and the pages;
//! - `auth`: the token every request must carry when one is configured (header, cookie, or
//!   `?token=` on the first page load);
//! - `assets`: the HTML, JavaScript (a small chart library of our own) and CSS, compiled into
//!   the binary.
//!
//! Deliberately absent: any route that writes, any asset or font loaded from elsewhere (the
//! pages work air-gapped; the content security policy forbids other origins), any SQL text
//! built from request data.

mod api;
mod assets;
mod auth;
pub mod db;

use std::future::Future;
use std::net::SocketAddr;
use std::path::PathBuf;

use axum::Json;
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};

pub use api::router;
pub use db::Db;

/// What `dha dashboard` serves, and where.
#[derive(Debug, Clone)]
pub struct DashboardConfig {
    /// The results database (opened read-only).
    pub db: PathBuf,
    pub listen: SocketAddr,
    /// Required on every request when set. Listening on a non-loopback address needs one.
    pub token: Option<String>,
}

/// Why a request failed. Bad ids are 404 and bad parameters 400; 500 only when the database
/// itself fails.
#[derive(Debug, thiserror::Error)]
pub enum ApiError {
    #[error("{0}")]
    NotFound(String),
    #[error("{0}")]
    BadRequest(String),
    #[error("database error: {0}")]
    Database(String),
}

impl ApiError {
    pub(crate) fn not_found(what: &str, id: impl std::fmt::Display) -> ApiError {
        ApiError::NotFound(format!("no {what} {id} in this database"))
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let status = match &self {
            ApiError::NotFound(_) => StatusCode::NOT_FOUND,
            ApiError::BadRequest(_) => StatusCode::BAD_REQUEST,
            ApiError::Database(_) => StatusCode::INTERNAL_SERVER_ERROR,
        };
        if status.is_server_error() {
            tracing::warn!(error = %self, "a dashboard request failed");
        }
        (status, Json(serde_json::json!({ "error": self.to_string() }))).into_response()
    }
}

/// Why a dashboard cannot start or stopped serving. Each is fixed by the user (another token,
/// address or database), none by waiting, except [`ServeError::Listen`] when another program
/// frees the address.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    #[error(
        "a dashboard token needs at least 12 characters of A-Z a-z 0-9 - . _ ~; make one with \
         `head -c 18 /dev/urandom | base64 | tr '+/' '-_'`"
    )]
    BadToken,
    #[error(
        "--listen {0} would show the results to anyone who can reach this machine: pass --token-file FILE \
         (or --token T) so every request needs it, or keep the default 127.0.0.1 and open it from elsewhere \
         through an SSH port forward (`ssh -L 8080:127.0.0.1:8080 HOST`)"
    )]
    OpenWithoutToken(SocketAddr),
    #[error(transparent)]
    Database(#[from] dha_db::DbError),
    #[error("cannot listen on {addr}; is another dashboard running there?: {error}")]
    Listen { addr: SocketAddr, error: std::io::Error },
    #[error("the dashboard server failed: {0}")]
    Serve(std::io::Error),
}

/// Checks that a token can be sent in a header, a cookie and a URL as it is.
pub fn check_token(token: &str) -> Result<(), ServeError> {
    let ok = token.len() >= 12 && token.bytes().all(|b| b.is_ascii_alphanumeric() || b"-._~".contains(&b));
    if !ok {
        return Err(ServeError::BadToken);
    }
    Ok(())
}

/// A dashboard bound to its address, ready to serve.
#[derive(Debug)]
pub struct Dashboard {
    listener: tokio::net::TcpListener,
    app: axum::Router,
    addr: SocketAddr,
    has_token: bool,
}

impl Dashboard {
    /// Opens the database read-only and binds the address. Refuses a non-loopback address
    /// without a token.
    pub async fn bind(config: &DashboardConfig) -> Result<Dashboard, ServeError> {
        if let Some(t) = &config.token {
            check_token(t)?;
        }
        if !config.listen.ip().is_loopback() && config.token.is_none() {
            return Err(ServeError::OpenWithoutToken(config.listen));
        }
        let db = Db::open(&config.db).await?;
        let listen = |error| ServeError::Listen { addr: config.listen, error };
        let listener = tokio::net::TcpListener::bind(config.listen).await.map_err(listen)?;
        let addr = listener.local_addr().map_err(listen)?;
        Ok(Dashboard { listener, app: router(db, config.token.clone()), addr, has_token: config.token.is_some() })
    }

    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    /// The address to open, with a placeholder for the token when one is needed.
    pub fn url(&self) -> String {
        let host = if self.addr.ip().is_unspecified() {
            format!("<this host>:{}", self.addr.port())
        } else {
            self.addr.to_string()
        };
        let query = if self.has_token { "?token=<your token>" } else { "" };
        format!("http://{host}/{query}")
    }

    /// Serves until `shutdown` completes.
    pub async fn serve(self, shutdown: impl Future<Output = ()> + Send + 'static) -> Result<(), ServeError> {
        axum::serve(self.listener, self.app).with_graceful_shutdown(shutdown).await.map_err(ServeError::Serve)
    }
}
