//! `dha run`: the embedded default. A coordinator in this process on a free loopback port, N
//! worker child processes, a progress display, then the summary table (and, later, the
//! figures of the sweep).

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, bail};
use clap::Args;
use dha_coordinator::local::{LocalCluster, LocalConfig, WorkerCommand, namespace_for};
use dha_db::{Db, SummaryRow};

use crate::cli::out::out;
use crate::cli::runtime::{init_tracing, runtime, shutdown_signal};
use crate::cli::sweep_file::read_sweep;

/// Run a sweep on this machine: coordinator plus local workers, progress, summary table. Run
/// it again on the same database to resume an interrupted sweep; a finished one only prints
/// its table
#[derive(Debug, Args)]
pub struct RunArgs {
    /// The sweep file (TOML)
    pub sweep: PathBuf,
    /// Worker processes to start
    #[arg(long, value_name = "N", default_value_t = 2, value_parser = crate::cli::num::positive)]
    pub workers: usize,
    /// Results database (SQLite); created if missing
    #[arg(long, value_name = "FILE", default_value = "results.db")]
    pub db: PathBuf,
    /// Jobs each worker runs at once (default: the available cores / (workers x threads per
    /// job), at least 1)
    #[arg(long, value_name = "N", value_parser = crate::cli::num::positive)]
    pub slots_per_worker: Option<usize>,
    /// Threads each job uses (never changes a job's numbers)
    #[arg(long, value_name = "N", default_value_t = 1, value_parser = crate::cli::num::positive)]
    pub threads_per_job: usize,
    /// Threads a job may reach when cores are idle (a sweep's last jobs; `dha worker
    /// --max-threads-per-job`). Default: the machine's cores, at most 8; `--threads-per-job`'s
    /// value turns lending off
    #[arg(long, value_name = "N", value_parser = crate::cli::num::positive)]
    pub max_threads_per_job: Option<usize>,
    #[arg(long, value_name = "DIR", env = "DHA_DATA_DIR", help = crate::cli::data_dir::HELP)]
    pub data_dir: Option<PathBuf>,
    /// Directory for the sweep's figures (PNG, SVG, index.html), written at the end
    #[arg(long, value_name = "DIR", default_value = "figures")]
    pub figures: PathBuf,
    /// Do not write figures
    #[arg(long, conflicts_with = "figures")]
    pub no_figures: bool,
    /// Do not estimate the sweep's cost before starting (`dha estimate`; measuring a kind of
    /// job the calibration cache lacks takes a second or two)
    #[arg(long)]
    pub no_estimate: bool,
    /// Lease length in seconds (a hung worker's job is re-queued after this long)
    #[arg(long, value_name = "SECS", default_value_t = 30, value_parser = crate::cli::num::positive_u64)]
    pub lease_secs: u64,
    /// Also serve the live dashboard of the database while the sweep runs (on a loopback
    /// address, default 127.0.0.1:8080); without it, `dha dashboard --db FILE` in another
    /// terminal shows the same
    #[arg(long, value_name = "ADDR:PORT", num_args = 0..=1, default_missing_value = "127.0.0.1:8080")]
    pub dashboard: Option<std::net::SocketAddr>,
}

pub fn run(args: &RunArgs) -> anyhow::Result<()> {
    init_tracing("warn");
    let (file_name, source, sweep) = read_sweep(&args.sweep)?;
    let cores = dha_exec::policy::available_cores();
    let slots = args
        .slots_per_worker
        .unwrap_or_else(|| dha_exec::policy::default_slots(cores, args.workers, args.threads_per_job));
    if let Some(warning) = dha_exec::policy::oversubscription(cores, args.workers * slots, args.threads_per_job) {
        eprintln!("warning: {warning}");
    }
    let estimates = if args.no_estimate {
        Vec::new()
    } else {
        let opts = dha_exec::cost::Options::this_machine(
            args.workers,
            slots,
            args.threads_per_job,
            crate::cli::data_dir::resolve(args.data_dir.as_deref()),
            crate::cli::estimate::CALIBRATION_SECONDS,
        );
        crate::cli::estimate::announce(&sweep, &opts)
    };
    runtime(4)?.block_on(async {
        let cluster = LocalCluster::start(&LocalConfig {
            db: args.db.clone(),
            namespace: namespace_for(&args.db),
            lease: Duration::from_secs(args.lease_secs),
            grace: Duration::from_secs(5),
            uploads: Default::default(),
        })
        .await
        .context("cannot start the embedded coordinator")?;
        let (stop_dashboard, dashboard) = match args.dashboard {
            Some(listen) => {
                let config = dha_dashboard::DashboardConfig { db: args.db.clone(), listen, token: None };
                let dashboard = dha_dashboard::Dashboard::bind(&config).await?;
                eprintln!("live dashboard of this run at {}", dashboard.url());
                let (tx, rx) = tokio::sync::oneshot::channel::<()>();
                let task = tokio::spawn(dashboard.serve(async move {
                    let _ = rx.await;
                }));
                (Some(tx), Some(task))
            }
            None => {
                eprintln!("watch it live in a browser: dha dashboard --db {}", args.db.display());
                (None, None)
            }
        };
        let launch = Launch { file_name: &file_name, source: &source, sweep: &sweep.name, slots, estimates };
        let outcome = drive(&cluster, args, launch).await;
        let summary = cluster.coordinator().reader().summary(&sweep.name).await;
        cluster.shutdown().await;
        if let (Some(stop), Some(task)) = (stop_dashboard, dashboard) {
            let _ = stop.send(());
            let _ = task.await;
        }
        outcome?;
        out!("{}", summary_table(&summary.context("summary")?))?;
        if !args.no_figures {
            write_figures(&args.db, &args.figures, &sweep.name).await?;
        }
        Ok(())
    })
}

/// What `dha run` submits to its embedded coordinator.
struct Launch<'a> {
    file_name: &'a str,
    source: &'a str,
    sweep: &'a str,
    /// Job slots per worker process.
    slots: usize,
    /// Each job's estimated seconds (empty: none).
    estimates: Vec<f64>,
}

/// Submits the sweep, starts the worker processes and follows the sweep until it finishes, a
/// signal interrupts it, or the coordinator fails.
async fn drive(cluster: &LocalCluster, args: &RunArgs, launch: Launch<'_>) -> anyhow::Result<()> {
    let Launch { file_name, source, sweep, slots, estimates } = launch;
    let coordinator = cluster.coordinator();
    let reply = coordinator
        .submit_estimated(file_name, source, estimates)
        .await
        .map_err(|e| anyhow::anyhow!("{}", e.message))
        .context("submit")?;
    let reader = coordinator.reader();
    let before = counts(reader, sweep).await?;
    if before.finished() {
        eprintln!(
            "sweep {sweep}: nothing to do ({} done, {} failed, {} cancelled); `dha retry` re-queues failed jobs",
            before.done, before.failed, before.cancelled
        );
        return Ok(());
    }
    eprintln!(
        "sweep {sweep}: {} jobs ({} new), {} workers x {slots} slots, database {}",
        before.total(),
        reply.added,
        args.workers,
        args.db.display()
    );
    let worker = WorkerCommand {
        program: std::env::current_exe().context("cannot find the dha executable")?,
        args: vec![
            "worker".to_owned(),
            "--slots".to_owned(),
            slots.to_string(),
            "--threads-per-job".to_owned(),
            args.threads_per_job.to_string(),
            "--data-dir".to_owned(),
            crate::cli::data_dir::resolve(args.data_dir.as_deref()).display().to_string(),
        ]
        .into_iter()
        .chain(args.max_threads_per_job.map(|n| format!("--max-threads-per-job={n}")))
        .collect(),
        log: "warn".to_owned(),
    };
    let mut workers = cluster.spawn_workers(args.workers, &worker)?;
    let mut progress = crate::cli::progress::Progress::new(sweep);
    let interrupted = tokio::select! {
        r = async {
            loop {
                let c = counts(reader, sweep).await?;
                progress.update(&c);
                if c.finished() {
                    progress.finish(&c);
                    return anyhow::Ok(());
                }
                if workers.alive() == 0 {
                    bail!("every worker process exited before the sweep finished (run with DHA_WORKER_LOG=info to see why)");
                }
                tokio::time::sleep(Duration::from_millis(250)).await;
            }
        } => r,
        _ = shutdown_signal() => Err(anyhow::anyhow!("interrupted: run the same command again to resume")),
        why = coordinator.failure() => Err(anyhow::anyhow!("{why}; run the same command again to resume")),
    };
    workers.stop(Duration::from_secs(10)).await;
    interrupted
}

async fn counts(reader: &Db, sweep: &str) -> anyhow::Result<dha_proto::JobCounts> {
    let status = reader.status(Some(sweep)).await.context("status")?;
    Ok(status.sweeps.into_iter().next().map(|s| s.counts).unwrap_or_default())
}

/// Mean +- std over seeds of state_pred_loss per parameter combination.
pub fn summary_table(rows: &[SummaryRow]) -> String {
    let Some(first) = rows.first() else {
        return "no jobs\n".to_owned();
    };
    // A search's pruned trials: a column of their own when there are any.
    let pruned = rows.iter().any(|r| r.pruned > 0);
    let mut header: Vec<String> = first.params.iter().map(|(k, _)| k.clone()).collect();
    header.extend(["seeds done".to_owned(), "failed".into()]);
    if pruned {
        header.push("pruned".into());
    }
    header.push("state_pred_loss (mean ± std)".into());
    let mut out = vec![header];
    for r in rows {
        let mut row: Vec<String> = r.params.iter().map(|(_, v)| v.clone()).collect();
        row.push(format!("{}/{}", r.done, r.jobs));
        row.push(r.failed.to_string());
        if pruned {
            row.push(r.pruned.to_string());
        }
        row.push(match (r.mean, r.std) {
            (Some(m), Some(s)) => format!("{m:.6} ± {s:.6}"),
            (Some(m), None) => format!("{m:.6}"),
            _ => "-".to_owned(),
        });
        out.push(row);
    }
    crate::cli::table::render(&out)
}

/// The sweep's figures at the end of `dha run`, from the database alone, and where they are.
async fn write_figures(db: &Path, dir: &Path, sweep: &str) -> anyhow::Result<()> {
    let options = dha_experiments::FigureOptions { sweeps: vec![sweep.to_owned()], paper: false };
    let report = dha_experiments::render(db, dir, &options)
        .await
        .with_context(|| format!("cannot write the figures to {}", dir.display()))?;
    eprint!("{report}");
    Ok(())
}
