//! `dha coordinator`: serve the job queue.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, bail};
use clap::Args;
use dha_coordinator::{Coordinator, CoordinatorConfig};
use dha_proto::net::{AccessPolicy, Mode, NetSettings, TlsFiles};

use crate::cli::net::{NetArgs, parse_secs, path_string};
use crate::cli::out::outln;
use crate::cli::runtime::{init_tracing, runtime, shutdown_signal};

/// Serve the job queue: an embedded Zenoh router (or a session on an existing router network)
/// and the SQLite results database
#[derive(Debug, Args)]
pub struct CoordinatorArgs {
    /// Results database (SQLite); created if missing, resumed if it exists (not needed with
    /// --print-zenoh-config)
    #[arg(long, value_name = "FILE", required_unless_present = "print_zenoh_config")]
    pub db: Option<PathBuf>,
    /// Endpoint the embedded router listens on (repeatable); default tcp/0.0.0.0:7447 unless
    /// --connect or --zenoh-config is given
    #[arg(long, value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// Connect to an existing Zenoh router network instead (repeatable), e.g. tcp/zenohd:7447;
    /// without --listen the coordinator is then a client of it
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// How long a lease lasts without renewal, in seconds; a hung worker's job is re-queued
    /// after this long
    #[arg(long, value_name = "SECS", default_value = "30", value_parser = parse_secs)]
    pub lease_secs: Duration,
    /// How long a worker whose liveliness token vanished keeps its jobs, in seconds
    #[arg(long, value_name = "SECS", default_value = "5", value_parser = parse_secs)]
    pub grace_secs: Duration,
    /// The largest trained model (file) accepted with a result, in MiB; workers learn it when
    /// they say hello and fail a job whose model is larger, naming this flag. The paper's
    /// largest models are about 20 MiB
    #[arg(long, value_name = "MIB", default_value_t = 256, value_parser = clap::value_parser!(u64).range(1..=4096))]
    pub max_model_mb: u64,
    /// The pieces workers upload models in, in KiB
    #[arg(long, value_name = "KIB", default_value_t = 1024, value_parser = clap::value_parser!(u64).range(4..=16384))]
    pub upload_chunk_kib: u64,
    /// Users the router accepts: a file of `user:password` lines. Turns on authentication and
    /// a deny-by-default access-control list
    #[arg(long, value_name = "FILE")]
    pub users: Option<PathBuf>,
    /// With --users: the user workers authenticate as (hello, lease, renew, deliver, metrics)
    #[arg(long, value_name = "NAME", default_value = "worker", requires = "users")]
    pub worker_user: String,
    /// With --users: the user of `dha launch/status/cancel/retry`
    #[arg(long, value_name = "NAME", default_value = "client", requires = "users")]
    pub client_user: String,
    /// With --users: also allow this user everything under dha/<NS> (the coordinator's own
    /// user, for a zenohd config made with --print-zenoh-config)
    #[arg(long, value_name = "NAME", requires = "users")]
    pub coordinator_user: Option<String>,
    /// TLS certificate (PEM) the router presents; use tls/HOST:PORT endpoints
    #[arg(long, value_name = "PEM", requires = "tls_key")]
    pub tls_cert: Option<PathBuf>,
    /// Private key (PEM) of --tls-cert
    #[arg(long, value_name = "PEM", requires = "tls_cert")]
    pub tls_key: Option<PathBuf>,
    /// Print the Zenoh settings this coordinator would use (endpoints, authentication, the
    /// access-control list) as a JSON5 config and exit: a start for a zenohd router's config
    #[arg(long)]
    pub print_zenoh_config: bool,
    #[command(flatten)]
    pub net: NetArgs,
}

impl CoordinatorArgs {
    pub fn config(&self) -> anyhow::Result<CoordinatorConfig> {
        let keys = self.net.keys()?;
        let mode = if !self.connect.is_empty() && self.listen.is_empty() { Mode::Client } else { Mode::Router };
        let mut net = NetSettings::new(mode);
        net.deterministic = self.net.zenoh_config.is_none();
        net.listen = if self.listen.is_empty() && self.connect.is_empty() && net.deterministic {
            vec!["tcp/0.0.0.0:7447".to_owned()]
        } else {
            self.listen.clone()
        };
        net.connect = self.connect.clone();
        net.credentials = self.net.credentials()?;
        if let Some(users) = &self.users {
            let text = std::fs::read_to_string(users)
                .with_context(|| format!("cannot read the users file {}", users.display()))?;
            for user in [&self.worker_user, &self.client_user] {
                let listed = text.lines().any(|l| l.split_once(':').is_some_and(|(u, _)| u.trim() == user));
                if !listed {
                    bail!("{}: user `{user}` is not listed (expected `{user}:PASSWORD` lines)", users.display());
                }
            }
            net.users_file = Some(path_string(users)?);
            net.access = Some(AccessPolicy {
                worker_user: self.worker_user.clone(),
                client_user: self.client_user.clone(),
                coordinator_user: self.coordinator_user.clone(),
            });
        }
        if self.tls_cert.is_some() || self.net.tls_ca.is_some() {
            net.tls = Some(TlsFiles {
                ca: self.net.tls_ca.as_deref().map(path_string).transpose()?,
                cert: self.tls_cert.as_deref().map(path_string).transpose()?,
                key: self.tls_key.as_deref().map(path_string).transpose()?,
            });
        }
        Ok(CoordinatorConfig {
            // Clap requires --db unless only the Zenoh config is printed.
            db: self.db.clone().unwrap_or_default(),
            keys,
            net,
            zenoh_config: self.net.zenoh_config.clone(),
            lease: self.lease_secs,
            grace: self.grace_secs,
            uploads: dha_coordinator::uploads::UploadLimits {
                max_model_bytes: self.max_model_mb << 20,
                chunk_bytes: self.upload_chunk_kib << 10,
                ..Default::default()
            },
        })
    }
}

/// Nests `a/b/c = value` pairs into one JSON object.
fn nested_config(pairs: &[(String, String)]) -> serde_json::Value {
    let mut root = serde_json::Value::Object(serde_json::Map::new());
    for (key, value) in pairs {
        let value: serde_json::Value = serde_json::from_str(value).unwrap_or(serde_json::Value::String(value.clone()));
        let mut node = &mut root;
        let parts: Vec<&str> = key.split('/').collect();
        for (i, part) in parts.iter().enumerate() {
            let serde_json::Value::Object(map) = node else {
                break;
            };
            if i + 1 == parts.len() {
                map.insert((*part).to_owned(), value.clone());
                break;
            }
            node = map.entry((*part).to_owned()).or_insert_with(|| serde_json::Value::Object(serde_json::Map::new()));
        }
    }
    root
}

pub fn coordinator(args: &CoordinatorArgs) -> anyhow::Result<()> {
    init_tracing("info,zenoh=warn");
    let config = args.config()?;
    if args.print_zenoh_config {
        let pairs = config.net.json5_pairs(&config.keys);
        outln!("{}", serde_json::to_string_pretty(&nested_config(&pairs))?)?;
        return Ok(());
    }
    runtime(4)?.block_on(async {
        let coordinator = Coordinator::start(config).await.context("the coordinator could not start")?;
        let failed = tokio::select! {
            () = shutdown_signal() => None,
            why = coordinator.failure() => Some(why),
        };
        match &failed {
            None => tracing::info!("shutdown requested"),
            Some(why) => tracing::error!(reason = %why, "stopping"),
        }
        coordinator.shutdown().await;
        match failed {
            None => Ok(()),
            Some(why) => anyhow::bail!(
                "{why}; the database holds everything committed before it, restart the coordinator to resume"
            ),
        }
    })
}
