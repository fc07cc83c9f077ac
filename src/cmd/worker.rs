//! `dha worker`: attach a worker to a coordinator.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use clap::Args;
use dha_worker::WorkerConfig;
use dha_worker::spool::Spool;
use tokio::sync::watch;

use crate::cli::net::NetArgs;
use crate::cli::runtime::{init_tracing, runtime, shutdown_signal};

/// Attach a worker: lease jobs from a coordinator and run them, any number at any time
#[derive(Debug, Args)]
pub struct WorkerArgs {
    /// Router endpoint of the coordinator (repeatable), e.g. tcp/HOST:7447; the worker waits
    /// for it and reconnects if it goes away
    #[arg(long, value_name = "ENDPOINT", env = "DHA_CONNECT")]
    pub connect: Vec<String>,
    /// Jobs run at once (default: the available cores / threads per job, so that the machine
    /// is busy and not oversubscribed)
    #[arg(long, value_name = "N", value_parser = crate::cli::num::positive)]
    pub slots: Option<usize>,
    /// Threads each job uses (a job's numbers do not depend on it; one job on 2 threads runs
    /// about 1.9x faster, 2 jobs on 1 thread each 2x)
    #[arg(long, value_name = "N", default_value_t = 1, value_parser = crate::cli::num::positive)]
    pub threads_per_job: usize,
    /// Threads a training job may reach when the machine has idle cores: the workers of a
    /// machine lend each other the threads of their idle slots, so that a sweep's last jobs
    /// do not run on one core each while the others wait (threads join and leave at batch
    /// boundaries; no number depends on them). Default: the machine's cores, at most 8;
    /// `--threads-per-job`'s value turns it off
    #[arg(long, value_name = "N", value_parser = crate::cli::num::positive)]
    pub max_threads_per_job: Option<usize>,
    /// The directory through which the workers of this machine lend each other idle cores
    /// (default: $XDG_RUNTIME_DIR/dha/cores, else a per-user one in the temporary directory)
    #[arg(long, value_name = "DIR")]
    pub cores_dir: Option<PathBuf>,
    #[arg(long, value_name = "DIR", env = "DHA_DATA_DIR", help = crate::cli::data_dir::HELP)]
    pub data_dir: Option<PathBuf>,
    /// Outcomes are kept here until the coordinator acknowledges them (default:
    /// <state dir>/dha/spool/<namespace>/<host>, the user's own state directory:
    /// $XDG_STATE_HOME, else ~/.local/state)
    #[arg(long, value_name = "DIR")]
    pub spool: Option<PathBuf>,
    /// This worker's id (default <host>-<pid>)
    #[arg(long, value_name = "ID")]
    pub worker_id: Option<String>,
    /// Metric points per published batch at most
    #[arg(long, value_name = "N", default_value_t = 1000, value_parser = crate::cli::num::positive)]
    pub metric_batch: usize,
    /// A partial metric batch is published after this many milliseconds
    #[arg(long, value_name = "MS", default_value_t = 200, value_parser = crate::cli::num::positive_u64)]
    pub metric_flush_ms: u64,
    /// The least time between two checkpoints of a running job, in seconds (a job checkpoints
    /// every `training.checkpoint_every` epochs, 10 unless its spec says otherwise, but not
    /// more often than this; 0: every time its spec says); a lost attempt's successor
    /// continues from the newest
    #[arg(long, value_name = "SECS", default_value = "60", value_parser = crate::cli::net::parse_secs_or_zero)]
    pub checkpoint_secs: Duration,
    /// On SIGTERM (Slurm's preemption signal): how long running jobs have to checkpoint and be
    /// given back, and outcomes to be delivered, before the worker exits anyway; a second
    /// SIGTERM exits at once (the spool keeps every undelivered outcome)
    #[arg(long, value_name = "SECS", default_value = "30", value_parser = crate::cli::net::parse_secs)]
    pub shutdown_grace_secs: Duration,
    /// Memory this worker's running jobs may use together, e.g. 16G or 512M (default: nine
    /// tenths of the machine's memory or of the cgroup's limit, as under Slurm, whichever is
    /// smaller). Each job's peak is estimated from its sizes: the coordinator leases a job only
    /// to a worker with room for it, and this worker gives back one that would not fit, so no
    /// job runs the machine out of memory
    #[arg(long, value_name = "SIZE", env = "DHA_MAX_MEMORY", value_parser = crate::cli::num::memory)]
    pub max_memory: Option<u64>,
    /// Announce and behave as a CPU without bf16 products (AMX, AVX-512 BF16): the coordinator
    /// leases this worker no `precision = "bf16"` job. Keeps bf16 jobs off a node, and tests a
    /// mixed cluster on one machine
    #[arg(long)]
    pub no_bf16: bool,
    #[command(flatten)]
    pub net: NetArgs,
}

pub fn worker(args: &WorkerArgs) -> anyhow::Result<()> {
    init_tracing("info,zenoh=warn");
    let keys = args.net.keys()?;
    let mut net = args.net.client_settings(&args.connect)?;
    net.connect_timeout_ms = None;
    let cores = dha_exec::policy::available_cores();
    let slots = args.slots.unwrap_or_else(|| dha_exec::policy::default_slots(cores, 1, args.threads_per_job));
    if let Some(warning) = dha_exec::policy::oversubscription(cores, slots, args.threads_per_job) {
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
        max_threads_per_job: args.max_threads_per_job.unwrap_or(cores.min(8)).max(args.threads_per_job),
        cores_dir: Some(args.cores_dir.clone().unwrap_or_else(dha_worker::cores::Cores::default_dir)),
        data_dir: crate::cli::data_dir::resolve(args.data_dir.as_deref()),
        metric_batch: args.metric_batch,
        metric_flush: Duration::from_millis(args.metric_flush_ms),
        checkpoint_interval: args.checkpoint_secs,
        grace: args.shutdown_grace_secs,
        max_memory: args.max_memory,
        no_bf16: args.no_bf16,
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
