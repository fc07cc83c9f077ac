//! `dha compare`: a sweep's results beside the paper's published numbers, point by point.

use std::path::PathBuf;

use crate::cli::out::{out, outln};
use anyhow::{Context, bail};
use clap::Args;
use dha_experiments::paper::{Comparison, Row};

/// Set a sweep's results beside the paper's published runs: one row per paper point that the
/// sweep's jobs meet (matched by the jobs' settings: system, group, sizes, noise, train ratio,
/// model, latent ratio; not by the sweep's name), with our mean, min-max and seeds, the
/// paper's mean, min-max and runs, the ratio, and whether ours lies inside the paper's band,
/// inside it widened by 10% (0.9 min to 1.1 max), or outside (above: worse, below: better).
/// Where our jobs differ from the paper's configuration in their budget (epochs, early
/// stopping), their number of seeds or any other setting, the row says so. The paper's
/// numbers are compiled in (experiments/paper/points.json, extracted from its repository by
/// experiments/paper/extract.py). The database is opened read-only.
#[derive(Debug, Args)]
pub struct CompareArgs {
    /// The results database
    #[arg(long, value_name = "FILE")]
    pub db: PathBuf,
    /// The sweep to compare
    #[arg(long, value_name = "NAME")]
    pub sweep: String,
    /// Compare with the paper's published runs (the one reference there is; required, so
    /// that the command says what it compares with)
    #[arg(long, required = true)]
    pub paper: bool,
    /// Print the comparison as JSON: per row at least ours_mean, paper_mean, ratio and verdict
    #[arg(long)]
    pub json: bool,
}

pub fn compare(args: &CompareArgs) -> anyhow::Result<()> {
    crate::cli::runtime::init_tracing("warn,zenoh=off");
    if !args.paper {
        bail!("say what to compare with: --paper (the paper's published runs)");
    }
    let comparison = crate::cli::runtime::runtime(1)?
        .block_on(dha_experiments::compare_with_paper(&args.db, &args.sweep))
        .context("compare")?;
    if args.json {
        outln!("{}", serde_json::to_string_pretty(&comparison)?)?;
    } else {
        out!("{}", table(&comparison))?;
    }
    Ok(())
}

/// Four significant digits.
fn num(v: f64) -> String {
    if !v.is_finite() {
        return v.to_string();
    }
    let digits = (3 - v.abs().log10().floor() as i32).clamp(0, 8) as usize;
    format!("{v:.digits$}")
}

fn differs(row: &Row) -> String {
    let mut parts: Vec<String> = row.budget.clone();
    parts.extend(row.seeds.clone());
    parts.extend(row.settings.iter().cloned());
    if !row.diverged.is_empty() {
        parts.push(format!("diverged seeds {:?} left out", row.diverged));
    }
    if parts.is_empty() { "-".to_owned() } else { parts.join("; ") }
}

/// The comparison as the terminal shows it: the table, then what met no point and the notes.
fn table(c: &Comparison) -> String {
    let mut text = String::new();
    if c.rows.is_empty() {
        text.push_str(&format!(
            "sweep {}: none of its done jobs has the settings of a point of the paper ({} at {})\n",
            c.sweep,
            c.repository,
            &c.commit[..7]
        ));
    } else {
        let mut cells = vec![
            [
                "point",
                "ours",
                "min-max",
                "seeds",
                "paper",
                "min-max",
                "runs",
                "ratio",
                "verdict",
                "differs from the paper",
            ]
            .map(str::to_owned)
            .to_vec(),
        ];
        for r in &c.rows {
            cells.push(vec![
                r.point.clone(),
                num(r.ours_mean),
                format!("{}-{}", num(r.ours_min), num(r.ours_max)),
                r.ours_seeds.len().to_string(),
                num(r.paper_mean),
                format!("{}-{}", num(r.paper_min), num(r.paper_max)),
                r.paper_runs.to_string(),
                format!("{:.3}", r.ratio),
                r.verdict.describe().to_owned(),
                differs(r),
            ]);
        }
        text.push_str(&crate::cli::table::render(&cells));
        let [inside, near, above, below] = c.tally();
        text.push_str(&format!(
            "\n{} rows: {inside} inside the paper's band (min-max over its runs), {near} within it widened by 10%, \
             {above} above (worse), {below} below (better); the paper: {} at {}\n",
            c.rows.len(),
            c.repository,
            &c.commit[..7]
        ));
        if !c.claims.is_empty() {
            let mut cells =
                vec![["the paper's claim at", "model", "ours / DAE", "paper / DAE"].map(str::to_owned).to_vec()];
            for k in &c.claims {
                cells.push(vec![
                    k.setting.clone(),
                    k.model.clone(),
                    format!("{:.3}", k.ours),
                    format!("{:.3}", k.paper),
                ]);
            }
            text.push('\n');
            text.push_str(&crate::cli::table::render(&cells));
        }
        let mut notes: Vec<&str> = c.rows.iter().filter_map(|r| r.note.as_deref()).collect();
        notes.dedup();
        for n in notes {
            text.push_str(&format!("note: {n}\n"));
        }
    }
    for u in &c.unmatched {
        text.push_str(&format!("no point: {u}\n"));
    }
    if c.pending_jobs > 0 {
        text.push_str(&format!("{} jobs are not done (or do not decode) and are left out\n", c.pending_jobs));
    }
    for n in &c.notes {
        text.push_str(&format!("note: {n}\n"));
    }
    text
}
