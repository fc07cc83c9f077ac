//! The network flags every networked command shares, and the client session they open.

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::Context;
use clap::Args;
use dha_coordinator::{Client, ClientOptions};
use dha_proto::Keys;
use dha_proto::net::{NetSettings, parse_credentials};

/// Namespace, credentials, TLS and Zenoh config: shared by every networked command.
#[derive(Debug, Clone, Args)]
pub struct NetArgs {
    /// Namespace of the deployment: every key lives under dha/<NS>, so several deployments
    /// can share one router network
    #[arg(long, value_name = "NS", default_value = Keys::DEFAULT_NAMESPACE, env = "DHA_NAMESPACE")]
    pub namespace: String,
    /// Username to authenticate with (Zenoh username/password authentication)
    #[arg(long, env = "DHA_USER", requires = "password")]
    pub user: Option<String>,
    /// Password of --user (prefer the DHA_PASSWORD variable or --credentials: arguments are
    /// visible to other local users)
    #[arg(long, env = "DHA_PASSWORD", hide_env_values = true, requires = "user")]
    pub password: Option<String>,
    /// File whose first line is `user:password`, instead of --user and --password
    #[arg(long, value_name = "FILE", conflicts_with_all = ["user", "password"])]
    pub credentials: Option<PathBuf>,
    /// CA certificate (PEM) that signed the router's TLS certificate (use tls/HOST:PORT
    /// endpoints)
    #[arg(long, value_name = "PEM")]
    pub tls_ca: Option<PathBuf>,
    /// Zenoh configuration file (JSON5) applied first; the flags of dha override it
    #[arg(long, value_name = "FILE")]
    pub zenoh_config: Option<PathBuf>,
    /// Client commands: how long to wait for the router and for the coordinator's answer, in
    /// seconds (raise it to submit sweeps of hundreds of thousands of jobs)
    #[arg(long, value_name = "SECS", default_value = "10", value_parser = parse_secs)]
    pub timeout: Duration,
}

impl NetArgs {
    pub fn keys(&self) -> anyhow::Result<Keys> {
        Keys::new(&self.namespace).context("--namespace")
    }

    pub fn credentials(&self) -> anyhow::Result<Option<(String, String)>> {
        if let Some(path) = &self.credentials {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("cannot read the credentials file {}", path.display()))?;
            let pair = parse_credentials(&text)
                .with_context(|| format!("{}: expected a first line `user:password`", path.display()))?;
            return Ok(Some(pair));
        }
        Ok(self.user.clone().zip(self.password.clone()))
    }

    /// How a client command reaches the coordinator at `connect` (or the default endpoint).
    pub fn client_options(&self, connect: &[String]) -> anyhow::Result<ClientOptions> {
        self.keys()?;
        Ok(ClientOptions {
            connect: connect.to_vec(),
            namespace: self.namespace.clone(),
            credentials: self.credentials()?,
            tls_ca: self.tls_ca.as_deref().map(path_string).transpose()?,
            zenoh_config: self.zenoh_config.clone(),
            timeout: self.timeout,
        })
    }
}

impl NetArgs {
    /// Client-side session settings (a worker's): connect to `connect` (or the default
    /// endpoint).
    pub fn client_settings(&self, connect: &[String]) -> anyhow::Result<NetSettings> {
        Ok(self.client_options(connect)?.settings())
    }
}

/// `p` made absolute, as UTF-8 text (for Zenoh's settings).
pub fn path_string(p: &Path) -> anyhow::Result<String> {
    let abs = std::path::absolute(p).with_context(|| format!("path {}", p.display()))?;
    abs.to_str().map(str::to_owned).with_context(|| format!("path {} is not UTF-8", p.display()))
}

/// `0`, or a number of seconds in (0, 86400].
pub fn parse_secs_or_zero(s: &str) -> Result<Duration, String> {
    if s.trim() == "0" { Ok(Duration::ZERO) } else { parse_secs(s) }
}

/// A number of seconds in (0, 86400].
pub fn parse_secs(s: &str) -> Result<Duration, String> {
    let v: f64 = s.parse().map_err(|_| format!("`{s}` is not a number of seconds"))?;
    if !(v.is_finite() && v > 0.0 && v <= 86_400.0) {
        return Err(format!("`{s}`: expected seconds in (0, 86400]"));
    }
    Ok(Duration::from_secs_f64(v))
}

/// A client session to the coordinator at `connect` (or the default endpoint), with the
/// answer timeout of `--timeout`.
pub async fn client(net: &NetArgs, connect: &[String]) -> anyhow::Result<Client> {
    Ok(Client::open(&net.client_options(connect)?).await?)
}
