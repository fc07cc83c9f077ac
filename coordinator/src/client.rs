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
    #[error("namespace: {0}")]
    Namespace(#[from] dha_proto::keys::NamespaceError),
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

/// The default router endpoint of clients and workers.
pub const DEFAULT_CONNECT: &str = "tcp/127.0.0.1:7447";

/// How a client reaches a coordinator: what `dha launch`, `dha status`, `dha cancel`, `dha
/// retry` and the Python package's `launch`, `status`, `cancel` and `retry` take, and one way
/// to open the session from it ([`Client::open`]).
#[derive(Debug, Clone)]
pub struct ClientOptions {
    /// Router endpoints (`tcp/HOST:7447`, `tls/HOST:7447`); none: [`DEFAULT_CONNECT`], unless a
    /// Zenoh configuration file says where.
    pub connect: Vec<String>,
    /// The deployment's namespace (keys under `dha/<namespace>`).
    pub namespace: String,
    /// `(user, password)` for Zenoh's username/password authentication.
    pub credentials: Option<(String, String)>,
    /// The CA certificate (PEM) that signed the router's TLS certificate, as an absolute path.
    pub tls_ca: Option<String>,
    /// A Zenoh configuration file (JSON5) applied first.
    pub zenoh_config: Option<std::path::PathBuf>,
    /// How long to wait for the router and for each answer.
    pub timeout: Duration,
}

impl ClientOptions {
    /// The client-side session settings.
    pub fn settings(&self) -> NetSettings {
        let mut s = NetSettings::new(dha_proto::net::Mode::Client);
        s.deterministic = self.zenoh_config.is_none();
        s.connect = if self.connect.is_empty() && self.zenoh_config.is_none() {
            vec![DEFAULT_CONNECT.to_owned()]
        } else {
            self.connect.clone()
        };
        s.credentials = self.credentials.clone();
        if let Some(ca) = &self.tls_ca {
            s.tls = Some(dha_proto::net::TlsFiles { ca: Some(ca.clone()), ..dha_proto::net::TlsFiles::default() });
        }
        s.connect_timeout_ms = Some(self.timeout.as_millis() as u64);
        s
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

    /// Connects as `options` say, with its timeout for every answer.
    pub async fn open(options: &ClientOptions) -> Result<Client, ClientError> {
        let keys = Keys::new(&options.namespace)?;
        let mut client = Client::connect(options.settings(), keys, options.zenoh_config.as_deref()).await?;
        client.timeout = options.timeout;
        Ok(client)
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
