//! `dha coordinator`, `dha worker`, `dha launch`, `dha status`, `dha cancel`, `dha retry`:
//! argument parsing and the glue to the coordinator and worker crates.

use std::path::{Path, PathBuf};
use std::time::Duration;

use crate::out::{out, outln};
use anyhow::{Context, bail};
use clap::Args;
use dha_coordinator::{Client, Coordinator, CoordinatorConfig};
use dha_proto::net::{AccessPolicy, Mode, NetSettings, TlsFiles, parse_credentials};
use dha_proto::{Keys, StatusReply, Sweep};
use dha_worker::WorkerConfig;
use dha_worker::spool::Spool;
use tokio::sync::watch;

/// The default router endpoint of clients and workers.
pub const DEFAULT_CONNECT: &str = "tcp/127.0.0.1:7447";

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

    fn credentials(&self) -> anyhow::Result<Option<(String, String)>> {
        if let Some(path) = &self.credentials {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("cannot read the credentials file {}", path.display()))?;
            let pair = parse_credentials(&text)
                .with_context(|| format!("{}: expected a first line `user:password`", path.display()))?;
            return Ok(Some(pair));
        }
        Ok(self.user.clone().zip(self.password.clone()))
    }

    /// Client-side settings: connect to `connect` (or the default endpoint).
    pub fn client_settings(&self, connect: &[String]) -> anyhow::Result<NetSettings> {
        let mut s = NetSettings::new(Mode::Client);
        s.deterministic = self.zenoh_config.is_none();
        s.connect = if connect.is_empty() && self.zenoh_config.is_none() {
            vec![DEFAULT_CONNECT.to_owned()]
        } else {
            connect.to_vec()
        };
        s.credentials = self.credentials()?;
        if let Some(ca) = &self.tls_ca {
            s.tls = Some(TlsFiles { ca: Some(path_string(ca)?), ..TlsFiles::default() });
        }
        Ok(s)
    }
}

fn path_string(p: &Path) -> anyhow::Result<String> {
    let abs = std::path::absolute(p).with_context(|| format!("path {}", p.display()))?;
    abs.to_str().map(str::to_owned).with_context(|| format!("path {} is not UTF-8", p.display()))
}

/// Starts tracing on stderr: `RUST_LOG` if set, else `default`.
pub fn init_tracing(default: &str) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default));
    let _ =
        tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).with_target(false).try_init();
}

/// A multi-threaded runtime (Zenoh needs one).
pub fn runtime(blocking_threads: usize) -> anyhow::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .max_blocking_threads(blocking_threads.max(4))
        .build()
        .context("cannot start the async runtime")
}

/// Resolves on Ctrl-C or SIGTERM.
pub async fn shutdown_signal() {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{SignalKind, signal};
        match signal(SignalKind::terminate()) {
            Ok(mut term) => {
                tokio::select! {
                    _ = tokio::signal::ctrl_c() => {}
                    _ = term.recv() => {}
                }
            }
            Err(_) => {
                let _ = tokio::signal::ctrl_c().await;
            }
        }
    }
    #[cfg(not(unix))]
    {
        let _ = tokio::signal::ctrl_c().await;
    }
}

fn parse_secs_or_zero(s: &str) -> Result<Duration, String> {
    if s.trim() == "0" { Ok(Duration::ZERO) } else { parse_secs(s) }
}

fn parse_secs(s: &str) -> Result<Duration, String> {
    let v: f64 = s.parse().map_err(|_| format!("`{s}` is not a number of seconds"))?;
    if !(v.is_finite() && v > 0.0 && v <= 86_400.0) {
        return Err(format!("`{s}`: expected seconds in (0, 86400]"));
    }
    Ok(Duration::from_secs_f64(v))
}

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

/// Attach a worker: lease jobs from a coordinator and run them, any number at any time
#[derive(Debug, Args)]
pub struct WorkerArgs {
    /// Router endpoint of the coordinator (repeatable), e.g. tcp/HOST:7447; the worker waits
    /// for it and reconnects if it goes away
    #[arg(long, value_name = "ENDPOINT", env = "DHA_CONNECT")]
    pub connect: Vec<String>,
    /// Jobs run at once (default: the available cores / threads per job, so that the machine
    /// is busy and not oversubscribed)
    #[arg(long, value_name = "N")]
    pub slots: Option<usize>,
    /// Threads each job uses (a job's numbers do not depend on it; one job on 2 threads runs
    /// about 1.9x faster, 2 jobs on 1 thread each 2x)
    #[arg(long, value_name = "N", default_value_t = 1)]
    pub threads_per_job: usize,
    #[arg(long, value_name = "DIR", env = "DHA_DATA_DIR", help = crate::data_dir::HELP)]
    pub data_dir: Option<PathBuf>,
    /// Outcomes are kept here until the coordinator acknowledges them (default: under the
    /// temporary directory, per namespace)
    #[arg(long, value_name = "DIR")]
    pub spool: Option<PathBuf>,
    /// This worker's id (default <host>-<pid>)
    #[arg(long, value_name = "ID")]
    pub worker_id: Option<String>,
    /// Metric points per published batch at most
    #[arg(long, value_name = "N", default_value_t = 1000)]
    pub metric_batch: usize,
    /// A partial metric batch is published after this many milliseconds
    #[arg(long, value_name = "MS", default_value_t = 200)]
    pub metric_flush_ms: u64,
    /// The least time between two checkpoints of a running job, in seconds (a job checkpoints
    /// every `training.checkpoint_every` epochs, 10 unless its spec says otherwise, but not
    /// more often than this); a lost attempt's successor continues from the newest
    #[arg(long, value_name = "SECS", default_value = "60", value_parser = parse_secs_or_zero)]
    pub checkpoint_secs: Duration,
    /// On SIGTERM (Slurm's preemption signal): how long running jobs have to checkpoint and be
    /// given back, and outcomes to be delivered, before the worker exits anyway; a second
    /// SIGTERM exits at once (the spool keeps every undelivered outcome)
    #[arg(long, value_name = "SECS", default_value = "30", value_parser = parse_secs)]
    pub shutdown_grace_secs: Duration,
    #[command(flatten)]
    pub net: NetArgs,
}

pub fn worker(args: &WorkerArgs) -> anyhow::Result<()> {
    init_tracing("info,zenoh=warn");
    let keys = args.net.keys()?;
    let mut net = args.net.client_settings(&args.connect)?;
    net.connect_timeout_ms = None;
    if args.threads_per_job == 0 {
        bail!("--threads-per-job must be at least 1");
    }
    let cores = dha_worker::policy::available_cores();
    let slots = args.slots.unwrap_or_else(|| dha_worker::policy::default_slots(cores, 1, args.threads_per_job));
    if slots == 0 {
        bail!("--slots must be at least 1");
    }
    if let Some(warning) = dha_worker::policy::oversubscription(cores, slots, args.threads_per_job) {
        tracing::warn!("{warning}");
    }
    let config = WorkerConfig {
        spool: args.spool.clone().unwrap_or_else(|| Spool::default_root(&args.net.namespace)),
        keys,
        net,
        zenoh_config: args.net.zenoh_config.clone(),
        worker_id: args.worker_id.clone().unwrap_or_else(WorkerConfig::default_worker_id),
        slots,
        threads_per_job: args.threads_per_job,
        data_dir: crate::data_dir::resolve(args.data_dir.as_deref()),
        metric_batch: args.metric_batch,
        metric_flush: Duration::from_millis(args.metric_flush_ms.max(1)),
        checkpoint_interval: args.checkpoint_secs,
        grace: args.shutdown_grace_secs,
    };
    let grace = args.shutdown_grace_secs;
    runtime(slots + 4)?.block_on(async {
        let (tx, rx) = watch::channel(false);
        tokio::spawn(async move {
            shutdown_signal().await;
            tracing::info!(grace_secs = grace.as_secs_f64(), "shutdown requested: checkpointing and giving back the running jobs");
            let _ = tx.send(true);
            // A second signal, or the grace running out, ends the process at once; the spool
            // keeps what was not delivered.
            tokio::select! {
                _ = shutdown_signal() => tracing::warn!("second shutdown signal: exiting now"),
                _ = tokio::time::sleep(grace + Duration::from_secs(2)) => tracing::warn!("the shutdown grace ran out: exiting now"),
            }
            std::process::exit(143);
        });
        dha_worker::run(config, rx).await.context("the worker stopped")
    })
}

/// Submit a sweep file to a running coordinator
#[derive(Debug, Args)]
pub struct LaunchArgs {
    /// The sweep file (TOML)
    pub sweep: PathBuf,
    /// Router endpoint of the coordinator, e.g. tcp/HOST:7447
    #[arg(long, value_name = "ENDPOINT", env = "DHA_CONNECT")]
    pub connect: Vec<String>,
    /// Show progress until the sweep finishes; exits non-zero if a job failed
    #[arg(long)]
    pub wait: bool,
    #[command(flatten)]
    pub net: NetArgs,
}

/// Reads and checks a sweep file locally; errors name the file, line and key.
pub fn read_sweep(path: &Path) -> anyhow::Result<(String, String, Sweep)> {
    let source =
        std::fs::read_to_string(path).with_context(|| format!("cannot read the sweep file {}", path.display()))?;
    let file_name = path.display().to_string();
    let sweep = Sweep::parse(&file_name, &source).map_err(|e| anyhow::anyhow!("{e}")).context("invalid sweep file")?;
    Ok((file_name, source, sweep))
}

async fn client(net: &NetArgs, connect: &[String]) -> anyhow::Result<Client> {
    let mut settings = net.client_settings(connect)?;
    settings.connect_timeout_ms = Some(net.timeout.as_millis() as u64);
    let mut client = Client::connect(settings, net.keys()?, net.zenoh_config.as_deref()).await?;
    client.timeout = net.timeout;
    Ok(client)
}

pub fn launch(args: &LaunchArgs) -> anyhow::Result<()> {
    init_tracing("warn,zenoh=off");
    let (file_name, source, sweep) = read_sweep(&args.sweep)?;
    runtime(2)?.block_on(async {
        let client = client(&args.net, &args.connect).await?;
        let reply = client.submit(&file_name, &source).await.context("submit")?;
        outln!(
            "sweep {}: {} jobs added, {} already known ({} in the file)",
            reply.sweep,
            reply.added,
            reply.existing,
            sweep.jobs.len()
        )?;
        let result = if args.wait { wait_for(&client, &reply.sweep).await } else { Ok(()) };
        client.close().await;
        result
    })
}

async fn wait_for(client: &Client, sweep: &str) -> anyhow::Result<()> {
    let mut progress = crate::progress::Progress::new(sweep);
    loop {
        let status = client.status(Some(sweep)).await.context("status")?;
        let Some(s) = status.sweeps.first() else {
            bail!("the coordinator does not know sweep `{sweep}` any more");
        };
        progress.update(&s.counts);
        if s.counts.finished() {
            progress.finish(&s.counts);
            if s.counts.failed > 0 || s.counts.cancelled > 0 {
                bail!(
                    "sweep {sweep} finished with {} failed and {} cancelled jobs; see `dha results --status failed` and `dha retry {sweep}`",
                    s.counts.failed,
                    s.counts.cancelled
                );
            }
            return Ok(());
        }
        tokio::time::sleep(Duration::from_millis(500)).await;
    }
}

/// Show the sweeps and workers of a running coordinator
#[derive(Debug, Args)]
pub struct StatusArgs {
    /// Only this sweep
    #[arg(long, value_name = "NAME")]
    pub sweep: Option<String>,
    /// Print the status as JSON
    #[arg(long)]
    pub json: bool,
    /// Router endpoint of the coordinator
    #[arg(long, value_name = "ENDPOINT", env = "DHA_CONNECT")]
    pub connect: Vec<String>,
    #[command(flatten)]
    pub net: NetArgs,
}

pub fn status(args: &StatusArgs) -> anyhow::Result<()> {
    init_tracing("warn,zenoh=off");
    runtime(2)?.block_on(async {
        let client = client(&args.net, &args.connect).await?;
        let status = client.status(args.sweep.as_deref()).await;
        client.close().await;
        let status = status.context("status")?;
        if args.json {
            outln!("{}", status_json(&status))?;
        } else {
            out!("{}", status_table(&status))?;
        }
        Ok(())
    })
}

fn status_json(s: &StatusReply) -> serde_json::Value {
    serde_json::json!({
        "sweeps": s.sweeps.iter().map(|s| serde_json::json!({
            "name": s.name, "queued": s.counts.queued, "running": s.counts.running,
            "done": s.counts.done, "failed": s.counts.failed, "cancelled": s.counts.cancelled,
        })).collect::<Vec<_>>(),
        "workers": s.workers.iter().map(|w| serde_json::json!({
            "worker_id": w.worker_id, "host": w.host, "slots": w.slots, "alive": w.alive,
            "running": w.running, "completed": w.completed,
        })).collect::<Vec<_>>(),
        "models": {"stored": s.models.models, "bytes": s.models.bytes, "results_with_model": s.models.results_with_model},
    })
}

/// `1234567 bytes, 1.2 MiB`.
fn bytes(n: u64) -> String {
    let mib = n as f64 / f64::from(1 << 20);
    if mib >= 0.1 { format!("{n} bytes, {mib:.1} MiB") } else { format!("{n} bytes") }
}

fn status_table(s: &StatusReply) -> String {
    let mut rows = vec![vec![
        "sweep".to_owned(),
        "queued".into(),
        "running".into(),
        "done".into(),
        "failed".into(),
        "cancelled".into(),
    ]];
    for sw in &s.sweeps {
        let c = &sw.counts;
        rows.push(vec![
            sw.name.clone(),
            c.queued.to_string(),
            c.running.to_string(),
            c.done.to_string(),
            c.failed.to_string(),
            c.cancelled.to_string(),
        ]);
    }
    let mut out = crate::table::render(&rows);
    let mut workers = vec![vec![
        "worker".to_owned(),
        "host".into(),
        "slots".into(),
        "alive".into(),
        "running".into(),
        "completed".into(),
    ]];
    for w in &s.workers {
        workers.push(vec![
            w.worker_id.clone(),
            w.host.clone(),
            w.slots.to_string(),
            if w.alive { "yes" } else { "no" }.into(),
            w.running.to_string(),
            w.completed.to_string(),
        ]);
    }
    out.push('\n');
    out.push_str(&crate::table::render(&workers));
    let m = &s.models;
    out.push_str(&format!(
        "\nmodels: {} stored ({}) for {} results (identical models are stored once)\n",
        m.models,
        bytes(m.bytes),
        m.results_with_model
    ));
    out
}

/// Cancel the queued and running jobs of a sweep (running ones stop at their next renewal)
#[derive(Debug, Args)]
pub struct CancelArgs {
    /// The sweep's name
    pub sweep: String,
    /// Router endpoint of the coordinator
    #[arg(long, value_name = "ENDPOINT", env = "DHA_CONNECT")]
    pub connect: Vec<String>,
    #[command(flatten)]
    pub net: NetArgs,
}

pub fn cancel(args: &CancelArgs) -> anyhow::Result<()> {
    init_tracing("warn,zenoh=off");
    runtime(2)?.block_on(async {
        let client = client(&args.net, &args.connect).await?;
        let reply = client.cancel(&args.sweep).await;
        client.close().await;
        let reply = reply.context("cancel")?;
        outln!("sweep {}: {} jobs cancelled", reply.sweep, reply.changed)?;
        Ok(())
    })
}

/// Re-queue the failed jobs of a sweep (and only those), with a fresh attempt budget
#[derive(Debug, Args)]
pub struct RetryArgs {
    /// The sweep's name
    pub sweep: String,
    /// Re-queue the cancelled jobs too
    #[arg(long)]
    pub include_cancelled: bool,
    /// Router endpoint of the coordinator
    #[arg(long, value_name = "ENDPOINT", env = "DHA_CONNECT")]
    pub connect: Vec<String>,
    #[command(flatten)]
    pub net: NetArgs,
}

pub fn retry(args: &RetryArgs) -> anyhow::Result<()> {
    init_tracing("warn,zenoh=off");
    runtime(2)?.block_on(async {
        let client = client(&args.net, &args.connect).await?;
        let reply = client.retry(&args.sweep, args.include_cancelled).await;
        client.close().await;
        let reply = reply.context("retry")?;
        outln!("sweep {}: {} jobs re-queued", reply.sweep, reply.changed)?;
        Ok(())
    })
}
