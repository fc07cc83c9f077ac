//! `dha cancel`: cancel a sweep's queued and running jobs.

use anyhow::Context;
use clap::Args;

use crate::cli::net::{NetArgs, client};
use crate::cli::out::outln;
use crate::cli::runtime::{init_tracing, runtime};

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
