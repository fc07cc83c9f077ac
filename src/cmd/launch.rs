//! `dha launch`: submit a sweep file to a running coordinator, and follow it with `--wait`.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, bail};
use clap::Args;
use dha_coordinator::Client;

use crate::cli::net::{NetArgs, client};
use crate::cli::out::outln;
use crate::cli::runtime::{init_tracing, runtime};
use crate::cli::sweep_file::read_sweep;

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
    /// Do not estimate the sweep's cost on this machine before submitting it (`dha estimate`);
    /// the estimate assumes workers like this machine
    #[arg(long)]
    pub no_estimate: bool,
    #[arg(long, value_name = "DIR", env = "DHA_DATA_DIR", help = crate::cli::data_dir::HELP)]
    pub data_dir: Option<std::path::PathBuf>,
    #[command(flatten)]
    pub net: NetArgs,
}

pub fn launch(args: &LaunchArgs) -> anyhow::Result<()> {
    init_tracing("warn,zenoh=off");
    let (file_name, source, sweep) = read_sweep(&args.sweep)?;
    let estimates = if args.no_estimate {
        Vec::new()
    } else {
        let slots = dha_exec::policy::default_slots(dha_exec::policy::available_cores(), 1, 1);
        let data_dir = crate::cli::data_dir::resolve(args.data_dir.as_deref());
        let opts =
            dha_exec::cost::Options::this_machine(1, slots, 1, data_dir, crate::cli::estimate::CALIBRATION_SECONDS);
        crate::cli::estimate::announce(&sweep, &opts)
    };
    runtime(2)?.block_on(async {
        let client = client(&args.net, &args.connect).await?;
        let reply = client.submit_estimated(&file_name, &source, estimates).await.context("submit")?;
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
    let mut progress = crate::cli::progress::Progress::new(sweep);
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
