//! The client side of the coordinator's user requests: submit, status, cancel, retry.

use std::path::Path;
use std::time::{Duration, Instant};

use dha_proto::net::NetSettings;
use dha_proto::{
    CancelRequest, ChangedReply, DecodeError, ErrorReply, Keys, Reply, RetryRequest, StatusReply, StatusRequest,
    SubmitReply, SubmitSweep, decode, encode,
};
use serde::Serialize;
use serde::de::DeserializeOwned;

use dha_zenoh::ConfigError;

/// Why a request did not get its answer.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error(
        "cannot reach a router at {endpoints}: {message}; check --connect, that the coordinator runs, and the credentials"
    )]
    Connect { endpoints: String, message: String },
    #[error(
        "no coordinator answered on {key} within {seconds} s; check --namespace, that the coordinator runs, and that your user may send this request"
    )]
    NoAnswer { key: String, seconds: u64 },
    #[error("the coordinator refused: {0}")]
    Refused(ErrorReply),
    #[error("unreadable answer from the coordinator: {0}")]
    Decode(#[from] DecodeError),
    #[error("zenoh: {0}")]
    Zenoh(String),
}

impl ClientError {
    /// Whether the same request may succeed later.
    pub fn retryable(&self) -> bool {
        match self {
            ClientError::Connect { .. } | ClientError::NoAnswer { .. } => true,
            ClientError::Refused(e) => e.code.retryable(),
            _ => false,
        }
    }
}

/// A session that talks to one coordinator.
#[derive(Debug)]
pub struct Client {
    session: zenoh::Session,
    keys: Keys,
    /// How long a request keeps trying.
    pub timeout: Duration,
}

impl Client {
    /// Connects as a Zenoh client. `settings.connect_timeout_ms` bounds the wait for the
    /// router (default 10 s).
    pub async fn connect(
        mut settings: NetSettings,
        keys: Keys,
        zenoh_file: Option<&Path>,
    ) -> Result<Client, ClientError> {
        if settings.connect_timeout_ms.is_none() {
            settings.connect_timeout_ms = Some(10_000);
        }
        let endpoints = settings.connect.join(", ");
        let config = dha_zenoh::config(&settings, &keys, zenoh_file)?;
        let session =
            zenoh::open(config).await.map_err(|e| ClientError::Connect { endpoints, message: e.to_string() })?;
        Ok(Client { session, keys, timeout: Duration::from_secs(10) })
    }

    pub fn session(&self) -> &zenoh::Session {
        &self.session
    }

    /// Sends a request until a reply arrives or `timeout` passes; a coordinator not (yet)
    /// listening answers nothing, so the request is repeated with backoff.
    pub async fn request<Req: Serialize, Resp: DeserializeOwned>(
        &self,
        key: &str,
        request: &Req,
        timeout: Duration,
    ) -> Result<Resp, ClientError> {
        let payload = encode(request);
        let start = Instant::now();
        let mut backoff = Duration::from_millis(50);
        loop {
            let left = timeout.saturating_sub(start.elapsed());
            let replies = self
                .session
                .get(key)
                .payload(payload.clone())
                .timeout(left.max(Duration::from_millis(100)))
                .await
                .map_err(|e| ClientError::Zenoh(e.to_string()))?;
            if let Ok(reply) = replies.recv_async().await {
                match reply.result() {
                    Ok(sample) => {
                        let reply: Reply<Resp> = decode(&sample.payload().to_bytes())?;
                        return reply.map_err(ClientError::Refused);
                    }
                    Err(e) => {
                        return Err(ClientError::Zenoh(format!(
                            "error reply: {}",
                            String::from_utf8_lossy(&e.payload().to_bytes())
                        )));
                    }
                }
            }
            if start.elapsed() + backoff >= timeout {
                return Err(ClientError::NoAnswer { key: key.to_owned(), seconds: timeout.as_secs().max(1) });
            }
            tokio::time::sleep(backoff).await;
            backoff = (backoff * 2).min(Duration::from_secs(1));
        }
    }

    pub async fn submit(&self, file_name: &str, source: &str) -> Result<SubmitReply, ClientError> {
        self.submit_estimated(file_name, source, Vec::new()).await
    }

    /// [`Client::submit`] with each job's estimated seconds (see [`SubmitSweep::estimates`]).
    pub async fn submit_estimated(
        &self,
        file_name: &str,
        source: &str,
        estimates: Vec<f64>,
    ) -> Result<SubmitReply, ClientError> {
        let request = SubmitSweep { file_name: file_name.to_owned(), source: source.to_owned(), estimates };
        self.request(&self.keys.submit(), &request, self.timeout).await
    }

    pub async fn status(&self, sweep: Option<&str>) -> Result<StatusReply, ClientError> {
        let request = StatusRequest { sweep: sweep.map(str::to_owned) };
        self.request(&self.keys.status(), &request, self.timeout).await
    }

    pub async fn cancel(&self, sweep: &str) -> Result<ChangedReply, ClientError> {
        let request = CancelRequest { sweep: sweep.to_owned() };
        self.request(&self.keys.cancel(), &request, self.timeout).await
    }

    pub async fn retry(&self, sweep: &str, include_cancelled: bool) -> Result<ChangedReply, ClientError> {
        let request = RetryRequest { sweep: sweep.to_owned(), include_cancelled };
        self.request(&self.keys.retry(), &request, self.timeout).await
    }

    pub async fn close(self) {
        let _ = tokio::time::timeout(Duration::from_secs(3), self.session.close()).await;
    }
}
