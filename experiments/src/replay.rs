//! What a `[prune]` rule would have done to a model search whose trials all ran in full: the
//! rule of `dha_proto::search` replayed on the stored validation curves (`dha replay`).
//!
//! A search's decisions depend on its trials' numbers alone, so the replay takes exactly the
//! decisions a live pruned search of the same trials takes: it tells, from one search run in
//! full (a pilot), which `grace` and `reduction` would have kept the configuration that turned
//! out best, and at what share of the work.

use std::collections::BTreeMap;
use std::path::Path;

use dha_db::{Db, JobFilter, JobStatus};
use dha_proto::search::Prune;
use serde::Serialize;

use crate::error::FigureError;

/// A trial of a bracket: its number, its validation curve, its best validation loss and its
/// test error.
type Member = (i64, Vec<f64>, f64, f64);

/// One bracket replayed.
#[derive(Debug, Clone, Serialize)]
pub struct BracketReplay {
    pub bracket: i64,
    pub trials: usize,
    /// Trials the rule stops early.
    pub pruned: usize,
    /// Validation checks the pruned search runs, of those the full search ran.
    pub share: f64,
    /// The trial the pruned search chooses (the lowest best validation loss among those it
    /// does not stop) and its test error (`state_pred_loss`).
    pub chosen: (i64, f64),
    /// The trial the full search chooses the same way, and its test error.
    pub chosen_in_full: (i64, f64),
    /// The lowest test error of all the trials, and its trial.
    pub best: (i64, f64),
}

/// A sweep's brackets replayed under one rule.
#[derive(Debug, Clone, Serialize)]
pub struct Replay {
    pub sweep: String,
    pub rule: Prune,
    pub brackets: Vec<BracketReplay>,
}

/// Replays `prune` on the done trials of `sweep` (a search) in the database at `db`.
pub async fn replay(db: &Path, sweep: &str, prune: &Prune) -> Result<Replay, FigureError> {
    let pool = Db::open(db).await.map_err(FigureError::Open)?;
    let read = |error| FigureError::Read { path: db.to_owned(), error };
    let filter = JobFilter { sweep: Some(sweep.to_owned()), status: Some(JobStatus::Done), ..JobFilter::default() };
    let jobs = pool.jobs(&filter).await.map_err(read)?;
    // Per bracket, in trial order: (trial, curve, best validation loss, test error).
    let mut brackets: BTreeMap<i64, Vec<Member>> = BTreeMap::new();
    let mut rungs_of = BTreeMap::new();
    for j in &jobs {
        let Some(t) = &j.trial else { continue };
        let attempt = j.result_attempt.unwrap_or(j.attempts);
        let points = pool.metric_points(j.id, attempt, 0, i64::MAX).await.map_err(read)?;
        let curve: Vec<f64> =
            points.iter().filter(|p| p.name == prune.metric).map(|p| p.value.unwrap_or(f64::NAN)).collect();
        let number = |k: &str| j.result.as_ref().and_then(|r| r.get(k)).and_then(serde_json::Value::as_f64);
        let (val, test) = (number("best_val_loss").unwrap_or(f64::NAN), j.state_pred_loss.unwrap_or(f64::NAN));
        // The rungs of its budget (its curve may end sooner, by early stopping).
        let param = |k: &str| j.params.iter().find(|(c, _)| *c == k).and_then(|(_, v)| v.as_u64());
        if let (Some(epochs), Some(every)) = (param("epochs"), param("val_every")) {
            rungs_of.insert(t.bracket, prune.rungs_within(dha_proto::search::checks_of(epochs as u32, every as u32)));
        }
        brackets.entry(t.bracket).or_default().push((t.trial, curve, val, test));
    }
    pool.close().await;
    if brackets.is_empty() {
        return Err(FigureError::NoSearch { sweep: sweep.to_owned() });
    }
    let chosen = |members: &[Member], keep: &dyn Fn(usize) -> bool| {
        members
            .iter()
            .enumerate()
            .filter(|(i, m)| keep(*i) && m.2.is_finite())
            .min_by(|a, b| a.1.2.total_cmp(&b.1.2).then(a.1.0.cmp(&b.1.0)))
            .map_or((-1, f64::NAN), |(_, m)| (m.0, m.3))
    };
    let brackets = brackets
        .into_iter()
        .map(|(bracket, mut members)| {
            members.sort_by_key(|m| m.0);
            let rungs = rungs_of.get(&bracket).cloned().unwrap_or_default();
            let curves: Vec<Vec<f64>> = members.iter().map(|m| m.1.clone()).collect();
            let pruned_at = dha_proto::search::replay(prune, &rungs, &curves);
            let ran: usize =
                members.iter().zip(&pruned_at).map(|(m, p)| p.map_or(m.1.len(), |k| rungs[k] as usize)).sum();
            let full: usize = members.iter().map(|m| m.1.len()).sum();
            let best = members
                .iter()
                .filter(|m| m.3.is_finite())
                .min_by(|a, b| a.3.total_cmp(&b.3))
                .map_or((-1, f64::NAN), |m| (m.0, m.3));
            BracketReplay {
                bracket,
                trials: members.len(),
                pruned: pruned_at.iter().filter(|p| p.is_some()).count(),
                share: ran as f64 / full.max(1) as f64,
                chosen: chosen(&members, &|i| pruned_at[i].is_none()),
                chosen_in_full: chosen(&members, &|_| true),
                best,
            }
        })
        .collect();
    Ok(Replay { sweep: sweep.to_owned(), rule: prune.clone(), brackets })
}
