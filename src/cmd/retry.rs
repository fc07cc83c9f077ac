//! `dha retry`: re-queue a sweep's failed jobs.

use anyhow::Context;
use clap::Args;

use crate::cli::net::{NetArgs, client};
use crate::cli::out::outln;
use crate::cli::runtime::{init_tracing, runtime};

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
