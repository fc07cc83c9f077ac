//! `dha replay`: what a `[prune]` rule would have done to a model search run in full.

use std::path::PathBuf;

use crate::cli::out::{out, outln};
use anyhow::{Context, bail};
use clap::Args;

/// Replay a pruning rule on a model search whose trials all ran in full: which trials the rule
/// would have stopped and where, the share of the validation checks it would have run, and the
/// configuration it would have chosen (the lowest best validation loss among the trials it
/// keeps) beside the one the full search chose and the best test error of all. A search's
/// decisions depend on its trials' numbers alone, so these are the decisions a live pruned
/// search of the same trials takes: a search run in full once (a pilot) tells which grace and
/// reduction keep the best configuration. The database is opened read-only.
#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// The results database
    #[arg(long, value_name = "FILE")]
    pub db: PathBuf,
    /// The search that ran in full (a sweep with a [search] and no [prune])
    #[arg(long, value_name = "NAME")]
    pub sweep: String,
    /// A sweep file whose [prune] section is the rule to replay
    #[arg(value_name = "PRUNE.toml")]
    pub rule: PathBuf,
    /// Print the replay as JSON
    #[arg(long)]
    pub json: bool,
}

pub fn replay(args: &ReplayArgs) -> anyhow::Result<()> {
    crate::cli::runtime::init_tracing("warn,zenoh=off");
    let (_, _, sweep) = crate::cli::sweep_file::read_sweep(&args.rule)?;
    let Some(prune) = sweep.search.and_then(|s| s.prune) else {
        bail!("{}: no [prune] section to replay", args.rule.display());
    };
    let replay = crate::cli::runtime::runtime(1)?
        .block_on(dha_experiments::replay::replay(&args.db, &args.sweep, &prune))
        .context("replay")?;
    if args.json {
        outln!("{}", serde_json::to_string_pretty(&replay)?)?;
        return Ok(());
    }
    let mut rows = vec![
        [
            "bracket",
            "trials",
            "pruned",
            "checks run",
            "chosen (test error)",
            "chosen in full",
            "best of all",
            "chosen / best",
        ]
        .map(str::to_owned)
        .to_vec(),
    ];
    for b in &replay.brackets {
        rows.push(vec![
            b.bracket.to_string(),
            b.trials.to_string(),
            b.pruned.to_string(),
            format!("{:.1}%", 100.0 * b.share),
            format!("trial {} ({:.5})", b.chosen.0, b.chosen.1),
            format!("trial {} ({:.5})", b.chosen_in_full.0, b.chosen_in_full.1),
            format!("trial {} ({:.5})", b.best.0, b.best.1),
            format!("{:.3}", b.chosen.1 / b.best.1),
        ]);
    }
    out!("{}", crate::cli::table::render(&rows))?;
    let p = &replay.rule;
    outln!(
        "{}: {} on {} (grace {}, {}), replayed on the stored curves",
        replay.sweep,
        p.kind.as_str(),
        p.metric,
        p.grace,
        match p.kind {
            dha_proto::search::PruneKind::Asha => format!("reduction {}", p.reduction),
            dha_proto::search::PruneKind::Median => format!("every {} checks", p.interval),
        }
    )?;
    Ok(())
}
