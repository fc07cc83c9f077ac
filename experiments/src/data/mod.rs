//! From stored jobs to figure contents: which runs make which point of which series, and
//! what is missing. Pure data, no drawing.
//!
//! - [`plan`] (here): a sweep's figures and notes, and what its database lacks;
//! - `grouping`: done jobs grouped into series and points by their settings;
//! - `stats`: mean and band over seeds;
//! - `figures`: one builder per kind of figure;
//! - `labels`: names, units and captions;
//! - `spec`: what a figure holds (chart data), handed to the drawing code.

mod figures;
mod grouping;
mod labels;
mod overlay;
mod spec;
mod stats;

use std::collections::{BTreeMap, BTreeSet};

use dha_db::{JobStatus as Status, StoredSweep};
use dha_proto::Sweep;
use dha_proto::sweep::short_name;
use serde_json::Value;

use figures::{axis_figure, eigen_figure, energy_figures, horizon_figure, observables_figure};
pub(crate) use grouping::{Run, leaves, show};
use labels::{file_safe, summarise};
pub(crate) use spec::{BarsChart, Body, EigenChart, EnergyChart, FigureSpec, LinesChart, SeriesLine};
pub(crate) use stats::{Band, Stat};

/// Everything known about a sweep's figures before drawing.
#[derive(Debug)]
pub(crate) struct Plan {
    pub sweep: Option<Sweep>,
    pub figures: Vec<FigureSpec>,
    pub skipped: Option<String>,
    pub notes: Vec<String>,
}

/// Plans the figures of one stored sweep; `paper`: with the paper's published points and
/// curves beside ours where our runs have their settings.
pub(crate) fn plan(stored: &StoredSweep, paper: bool) -> Plan {
    let mut notes = Vec::new();
    let sweep = match Sweep::parse(&stored.file_name, &stored.source) {
        Ok(s) => s,
        Err(e) => {
            return Plan {
                sweep: None,
                figures: Vec::new(),
                skipped: Some(format!("its stored sweep file does not parse: {e}")),
                notes,
            };
        }
    };

    for job in &stored.jobs {
        if let Status::Other(s) = &job.status {
            notes.push(format!("job {} has an unknown status `{s}`", job.id));
        }
    }
    let (runs, unreadable) = decode_runs(stored);
    if !unreadable.is_empty() {
        notes.push(format!(
            "{} done jobs are left out, they do not decode: {}",
            unreadable.len(),
            summarise(&unreadable, 3)
        ));
    }
    notes.extend(missing(&sweep, stored, &runs));

    if runs.is_empty() {
        return Plan {
            sweep: Some(sweep),
            figures: Vec::new(),
            skipped: Some("no done results yet".to_owned()),
            notes,
        };
    }

    let counts = crate::JobCounts::of(&stored.jobs);
    let mut status_line = Vec::new();
    if counts.done < counts.total {
        status_line.push(format!("partial: {counts}; only done jobs are drawn",));
    }
    let band = match sweep.plot.band.as_deref() {
        Some("std") => Band::Std,
        _ => Band::MinMax,
    };
    let metric = sweep.plot.metric.clone().unwrap_or_else(|| "state_pred_loss".to_owned());
    let kind = sweep.plot.kind.clone().unwrap_or_else(|| "axis".to_owned());
    let title = sweep.plot.title.clone().unwrap_or_else(|| stored.name.clone());
    let stem = file_safe(&stored.name);

    let mut figures = Vec::new();
    let main = match kind.as_str() {
        "horizon" => horizon_figure(&sweep, &runs, band, paper, &mut notes),
        "observables" => {
            if paper {
                notes.push(
                    "the paper's per-observable errors are not drawn on bars: `dha compare --paper` lists them"
                        .to_owned(),
                );
            }
            observables_figure(&sweep, &runs, band, &metric, &mut notes)
        }
        _ => axis_figure(&sweep, &runs, band, &metric, paper.then_some(stored.file_name.as_str()), &mut notes),
    };
    match main {
        Ok(Some((body, mut subtitle, caption))) => {
            subtitle.extend(status_line.iter().cloned());
            figures.push(FigureSpec { stem: stem.clone(), caption, title: title.clone(), subtitle, body });
        }
        Ok(None) => {}
        Err(e) => notes.push(format!("main figure not drawn: {e}")),
    }
    figures.extend(energy_figures(&stem, &runs));
    figures.extend(eigen_figure(&stem, &runs));

    let skipped = figures.is_empty().then(|| "no drawable results (see the notes)".to_owned());
    Plan { sweep: Some(sweep), figures, skipped, notes }
}

/// The done jobs of `stored` whose spec and result decode, and why the others do not.
pub(crate) fn decode_runs(stored: &StoredSweep) -> (Vec<Run>, Vec<String>) {
    let mut runs = Vec::new();
    let mut unreadable = Vec::new();
    for job in &stored.jobs {
        if job.status != Status::Done {
            continue;
        }
        let spec = match &job.spec {
            Ok(s) => s.clone(),
            Err(e) => {
                unreadable.push(format!("job {}: spec: {e}", job.id));
                continue;
            }
        };
        let result = match &job.result {
            Some(Ok(r)) => r.clone(),
            Some(Err(e)) => {
                unreadable.push(format!("job {}: result: {e}", job.id));
                continue;
            }
            None => {
                unreadable.push(format!("job {}: done but has no result row", job.id));
                continue;
            }
        };
        runs.push(Run {
            job_id: job.id,
            seed: job.seed,
            hash: spec.config_hash(),
            leaves: leaves(&spec),
            spec,
            result,
        });
    }
    (runs, unreadable)
}

/// What the sweep file expands to but the database has no done result for.
fn missing(sweep: &Sweep, stored: &StoredSweep, runs: &[Run]) -> Vec<String> {
    let mut done: BTreeMap<&str, BTreeSet<u64>> = BTreeMap::new();
    for run in runs {
        done.entry(run.hash.as_str()).or_default().insert(run.seed);
    }
    let mut expected: Vec<(String, String, BTreeSet<u64>)> = Vec::new();
    for job in &sweep.jobs {
        let hash = job.config_hash();
        match expected.iter_mut().find(|(h, _, _)| *h == hash) {
            Some(e) => {
                e.2.insert(job.seed);
            }
            None => {
                let l = leaves(job);
                let label = sweep
                    .varied
                    .iter()
                    .map(|p| format!("{}={}", short_name(p), show(l.get(p).unwrap_or(&Value::Null))))
                    .collect::<Vec<_>>()
                    .join(" ");
                expected.push((hash, label, BTreeSet::from([job.seed])));
            }
        }
    }
    let mut notes = Vec::new();
    let mut empty = Vec::new();
    let mut short = 0;
    for (hash, label, seeds) in &expected {
        let have = done.get(hash.as_str()).map_or(0, |d| d.intersection(seeds).count());
        if have == 0 {
            empty.push(if label.is_empty() { "the only point".to_owned() } else { label.clone() });
        } else if have < seeds.len() {
            short += 1;
        }
    }
    if !empty.is_empty() && empty.len() < expected.len() {
        notes.push(format!(
            "{} of {} points have no done run yet: {}",
            empty.len(),
            expected.len(),
            summarise(&empty, 4)
        ));
    }
    if short > 0 {
        notes.push(format!(
            "{short} points have fewer than {} seeds done; their mean and band use the seeds done",
            sweep.seeds.len()
        ));
    }
    let known: BTreeSet<&str> = expected.iter().map(|(h, _, _)| h.as_str()).collect();
    let foreign = runs.iter().filter(|r| !known.contains(r.hash.as_str())).count();
    if foreign > 0 {
        notes.push(format!("{foreign} done jobs are not in the stored sweep file's expansion; they are drawn as well"));
    }
    let pruned = stored.jobs.iter().filter(|j| j.status == Status::Pruned).count();
    if pruned > 0 {
        notes.push(format!(
            "{pruned} trials pruned early are left out: their results are those of their rung, not of their full budget (`dha results --status pruned` lists them)"
        ));
    }
    let mut failed: Vec<(&str, Vec<String>)> = Vec::new();
    for job in stored.jobs.iter().filter(|j| j.status == Status::Failed) {
        let error = job.error.as_deref().unwrap_or("no error recorded");
        match failed.iter_mut().find(|(e, _)| *e == error) {
            Some((_, ids)) => ids.push(job.id.to_string()),
            None => failed.push((error, vec![job.id.to_string()])),
        }
    }
    if !failed.is_empty() {
        let total: usize = failed.iter().map(|(_, ids)| ids.len()).sum();
        let reasons: Vec<String> = failed
            .iter()
            .map(|(error, ids)| {
                let mut shown = ids[..ids.len().min(4)].join(", ");
                if ids.len() > 4 {
                    shown.push_str(&format!(" and {} more", ids.len() - 4));
                }
                format!("\"{error}\" (jobs {shown})")
            })
            .collect();
        notes.push(format!("{total} failed jobs: {}", summarise(&reasons, 3)));
    }
    notes
}
