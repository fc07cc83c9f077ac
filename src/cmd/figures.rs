//! `dha figures`: the paper's figures (PNG, SVG and their numbers as JSON) and an index.html,
//! from the results database alone.

use std::path::{Path, PathBuf};

use crate::cli::out::out;
use anyhow::Context;
use clap::Args;
use dha_experiments::{FigureOptions, Report};

/// Regenerate the figures of the sweeps in a results database: PNG, SVG and the plotted numbers
/// (JSON) per figure, and an index.html (the database is opened read-only; works while a
/// coordinator runs)
#[derive(Debug, Args)]
pub struct FiguresArgs {
    /// The results database
    #[arg(long, value_name = "FILE")]
    pub db: PathBuf,
    /// Directory for the figures and index.html (created if missing)
    #[arg(long, value_name = "DIR", default_value = "figures")]
    pub out: PathBuf,
    /// Only this sweep (repeatable); default: every sweep in the database
    #[arg(long, value_name = "NAME")]
    pub sweep: Vec<String>,
    /// Draw the paper's published points (mean and min-max band over its runs) beside ours on
    /// every panel whose runs have a paper point's settings (`dha compare --paper` lists them)
    #[arg(long)]
    pub paper: bool,
}

pub fn figures(args: &FiguresArgs) -> anyhow::Result<()> {
    let report = write(&args.db, &args.out, &FigureOptions { sweeps: args.sweep.clone(), paper: args.paper })?;
    out!("{report}")?;
    Ok(())
}

/// Renders the figures `options` names (every sweep when it names none) into `out` and returns what was drawn and
/// skipped; `Report` displays as the lines `dha figures` prints. Starts its own runtime: call
/// it from synchronous code, not from inside a Tokio runtime (there, await
/// `dha_experiments::render` instead).
pub fn write(db: &Path, out: &Path, options: &FigureOptions) -> anyhow::Result<Report> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    Ok(runtime.block_on(dha_experiments::render(db, out, options))?)
}
