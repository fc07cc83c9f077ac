//! Model search: a sweep's `[search]` (trials drawn from a space of job settings) and its
//! `[prune]` (which trials stop early), and the rule that decides, pure and deterministic.
//!
//! ```toml
//! [search]
//! trials = 32
//! sampler = "sobol"                          # or "random"
//! seed = 0                                   # the same file draws the same trials
//! lr = { log_uniform = [1e-4, 1e-2] }
//! hidden = { choice = [64, 128, 256] }
//! latent_ratio = { int = [1, 4] }
//! noise_level = { uniform = [0.0, 4.0] }     # a whole-number field: drawn values are rounded
//!
//! [prune]
//! kind = "asha"                              # or "median"
//! metric = "val_loss"
//! grace = 5                                  # validation checks before the first rung
//! reduction = 3                              # keep the best 1/3 at each rung
//! ```
//!
//! ## How decisions stay reproducible
//!
//! The trials of one *bracket* (one case, axes point and seed of the sweep) compete. A trial
//! stops at each rung (`grace * reduction^k` validation checks for `asha`; `grace`, `grace +
//! interval`, ... for `median`) with a checkpoint and waits, holding no worker. Its decision at
//! rung `k` is taken once every trial *before it in trial order* is resolved at that rung: has
//! reached it (its value is known) or can no longer reach it (pruned earlier, ended by early
//! stopping or its epochs, failed, cancelled). The rule then reads only those trials' values,
//! which are themselves deterministic (a job spec determines its numbers), so every run of the
//! same search takes the same decisions whatever the order in which workers finish, a
//! coordinator killed and restarted included. It is asynchronous successive halving as if the
//! trials had reported in trial order. What it costs: a trial may wait at a rung for a slower
//! one before it, and each rung is a stop and a resume from a checkpoint.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::job::TrainingSpec;

/// How trials are drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Sampler {
    /// An Owen-scrambled Sobol sequence (`sobol_burley`): the trials cover the space evenly.
    Sobol,
    /// Independent uniform draws (ChaCha8).
    Random,
}

/// The values one searched setting takes.
#[derive(Debug, Clone, PartialEq)]
pub enum Space {
    /// `lo * (hi / lo)^u`: for rates and other scales.
    LogUniform {
        lo: f64,
        hi: f64,
    },
    Uniform {
        lo: f64,
        hi: f64,
    },
    /// A whole number in `lo..=hi`, each equally likely.
    Int {
        lo: i64,
        hi: i64,
    },
    /// One of these values, each equally likely.
    Choice(Vec<Value>),
}

impl Space {
    /// The value of this space at `u` in `[0, 1)`; `whole` rounds a drawn real (a field that
    /// takes whole numbers).
    pub fn at(&self, u: f64, whole: bool) -> Value {
        let u = u.clamp(0.0, 1.0 - f64::EPSILON);
        let real = |x: f64| {
            if whole {
                Value::from(x.round() as i64)
            } else {
                serde_json::Number::from_f64(round_significant(x)).map_or(Value::Null, Value::Number)
            }
        };
        match self {
            Space::LogUniform { lo, hi } => real((lo.ln() + u * (hi.ln() - lo.ln())).exp()),
            Space::Uniform { lo, hi } => real(lo + u * (hi - lo)),
            Space::Int { lo, hi } => {
                let n = (hi - lo + 1) as f64;
                Value::from((lo + (u * n).floor() as i64).min(*hi))
            }
            Space::Choice(items) => items[((u * items.len() as f64).floor() as usize).min(items.len() - 1)].clone(),
        }
    }
}

/// Six significant digits: drawn values read well in tables and file names, and stay distinct.
fn round_significant(x: f64) -> f64 {
    if x == 0.0 || !x.is_finite() {
        return x;
    }
    let digits = 6 - 1 - x.abs().log10().floor() as i32;
    let scale = 10f64.powi(digits);
    (x * scale).round() / scale
}

/// One searched setting: the job path it sets and its space.
#[derive(Debug, Clone, PartialEq)]
pub struct Dimension {
    /// The key the file names it by (`lr`, or a path such as `training.lr`).
    pub key: String,
    /// `training.lr`.
    pub path: String,
    pub space: Space,
    /// The field takes whole numbers.
    pub whole: bool,
}

/// A `[search]` section.
#[derive(Debug, Clone, PartialEq)]
pub struct Search {
    pub trials: u32,
    pub sampler: Sampler,
    pub seed: u64,
    pub dimensions: Vec<Dimension>,
}

/// At most this many trials per search (the Sobol sequence's length).
pub const MAX_TRIALS: u32 = 1 << 16;
/// At most this many searched settings (the Sobol sequence's dimensions).
pub const MAX_DIMENSIONS: usize = 256;

impl Search {
    /// Every trial's values, one per dimension, in trial order: a function of the section alone.
    pub fn draw(&self) -> Vec<Vec<Value>> {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(self.seed);
        // The Sobol scramble takes 32 bits: fold the seed's halves.
        let seed32 = (self.seed as u32) ^ ((self.seed >> 32) as u32);
        (0..self.trials)
            .map(|t| {
                self.dimensions
                    .iter()
                    .enumerate()
                    .map(|(d, dim)| {
                        let u = match self.sampler {
                            Sampler::Sobol => f64::from(sobol_burley::sample(t, d as u32, seed32)),
                            Sampler::Random => rng.random::<f64>(),
                        };
                        dim.space.at(u, dim.whole)
                    })
                    .collect()
            })
            .collect()
    }
}

/// Which rule stops trials.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PruneKind {
    /// Asynchronous successive halving: at each rung, keep a trial if it is among the best
    /// `1/reduction` of the trials up to it that reached the rung.
    Asha,
    /// Stop a trial whose metric is worse than the median of the earlier trials at the same rung.
    Median,
}

impl PruneKind {
    pub fn as_str(self) -> &'static str {
        match self {
            PruneKind::Asha => "asha",
            PruneKind::Median => "median",
        }
    }
}

/// The validation metrics a worker streams at every check, which a `[prune]` may compare.
pub const PRUNE_METRICS: [&str; 4] = ["val_loss", "val_reconstruction", "val_prediction", "val_latent"];

/// A `[prune]` section; stored with its sweep, so the coordinator decides by the file's rule.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Prune {
    pub kind: PruneKind,
    /// One of [`PRUNE_METRICS`]; lower is better.
    pub metric: String,
    /// Validation checks before the first rung.
    pub grace: u32,
    /// `asha`: rungs at `grace * reduction^k` checks, the best `1/reduction` kept at each.
    pub reduction: u32,
    /// `median`: checks between rungs after the first.
    pub interval: u32,
    /// The first this many trials of each bracket are never stopped.
    pub startup: u32,
}

/// The validation checks a run of `training` makes: every `val_every` epochs, and the last.
pub fn total_checks(training: &TrainingSpec) -> u32 {
    checks_of(training.epochs, training.val_every)
}

/// The validation checks of `epochs` validated every `val_every` (and at the last).
pub fn checks_of(epochs: u32, val_every: u32) -> u32 {
    let every = val_every.max(1);
    epochs / every + u32::from(!epochs.is_multiple_of(every))
}

impl Prune {
    /// The checks at which a trial of `training` stops for a decision: those before its last
    /// check (a trial that reaches its last check has ended).
    pub fn rungs(&self, training: &TrainingSpec) -> Vec<u32> {
        self.rungs_within(total_checks(training))
    }

    /// The rungs of a trial that makes `total` validation checks.
    pub fn rungs_within(&self, total: u32) -> Vec<u32> {
        let mut out = Vec::new();
        let mut at = u64::from(self.grace.max(1));
        while at < u64::from(total) {
            out.push(at as u32);
            at = match self.kind {
                PruneKind::Asha => at * u64::from(self.reduction.max(2)),
                PruneKind::Median => at + u64::from(self.interval.max(1)),
            };
        }
        out
    }

    /// Decides a trial at a rung from its value and those of the earlier trials of its bracket
    /// that reached the rung (in trial order). `position` is the trial's place in its bracket.
    pub fn decide(&self, position: usize, me: Entry, earlier: &[Entry]) -> Decision {
        let value = me.value;
        let compared: Vec<Entry> = earlier.to_vec();
        let mut basis = Basis {
            rule: self.kind.as_str().to_owned(),
            metric: self.metric.clone(),
            value: finite(value),
            threshold: None,
            rank: None,
            keep: None,
            of: None,
            compared,
            note: None,
        };
        if position < self.startup as usize {
            basis.note = Some(format!("one of the first {} trials of its bracket (startup)", self.startup));
            return Decision { verdict: Verdict::Promote, basis };
        }
        // NaN or infinite loses to everything.
        let key = |v: f64| if v.is_finite() { v } else { f64::INFINITY };
        let verdict = match self.kind {
            PruneKind::Asha => {
                let mut all: Vec<(f64, u32)> = earlier.iter().map(|e| (key(e.value), e.trial)).collect();
                all.push((key(value), me.trial));
                all.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
                let rank = all.iter().position(|&(_, t)| t == me.trial).expect("the trial is among them");
                let keep = (all.len() / self.reduction.max(2) as usize).max(1);
                basis.rank = Some(rank + 1);
                basis.keep = Some(keep);
                basis.of = Some(all.len());
                basis.threshold = finite(all[keep - 1].0);
                if rank < keep && value.is_finite() { Verdict::Promote } else { Verdict::Prune }
            }
            PruneKind::Median => {
                let mut others: Vec<f64> = earlier.iter().map(|e| key(e.value)).collect();
                if others.is_empty() {
                    basis.note = Some("no earlier trial reached this rung".to_owned());
                    Verdict::Promote
                } else {
                    others.sort_by(f64::total_cmp);
                    let n = others.len();
                    let median = if n % 2 == 1 { others[n / 2] } else { 0.5 * (others[n / 2 - 1] + others[n / 2]) };
                    basis.threshold = finite(median);
                    basis.of = Some(n);
                    if value.is_finite() && key(value) <= median { Verdict::Promote } else { Verdict::Prune }
                }
            }
        };
        Decision { verdict, basis }
    }
}

fn finite(x: f64) -> Option<f64> {
    x.is_finite().then_some(x)
}

/// A trial's value at a rung.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Entry {
    pub job_id: i64,
    pub trial: u32,
    /// NaN travels as `null`.
    #[serde(deserialize_with = "crate::result::f64_or_nan")]
    pub value: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    Promote,
    Prune,
}

impl Verdict {
    pub fn as_str(self) -> &'static str {
        match self {
            Verdict::Promote => "promote",
            Verdict::Prune => "prune",
        }
    }
}

/// What a decision compared, stored with it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Basis {
    pub rule: String,
    pub metric: String,
    /// The trial's value (`None`: NaN or infinite).
    pub value: Option<f64>,
    /// The value it had to meet: the `keep`-th best (`asha`) or the median (`median`).
    pub threshold: Option<f64>,
    /// 1-based rank among `of` (`asha`).
    pub rank: Option<usize>,
    pub keep: Option<usize>,
    pub of: Option<usize>,
    /// The earlier trials of the bracket at this rung.
    pub compared: Vec<Entry>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub note: Option<String>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Decision {
    pub verdict: Verdict,
    pub basis: Basis,
}

/// Where one trial of a bracket stands, for [`decide_bracket`].
#[derive(Debug, Clone, PartialEq)]
pub struct TrialState {
    pub job_id: i64,
    pub trial: u32,
    /// Its values at rungs 0, 1, ... (it reports them in order).
    pub reported: Vec<f64>,
    /// How many of those rungs are decided (all but possibly the last).
    pub decided: usize,
    /// It reaches no rung beyond those reported: it ended (done, failed, cancelled) or was
    /// pruned.
    pub ended: bool,
}

impl TrialState {
    /// Whether the trial's place at `rung` is known: reached, or never will be.
    fn resolved_at(&self, rung: usize) -> bool {
        self.reported.len() > rung || self.ended
    }
}

/// Every decision a bracket can take now, in trial order: `(index into trials, rung,
/// decision)`. `trials` are in trial order. A trial's decision at rung `k` waits until every
/// earlier trial is resolved at `k`; a pruned trial is resolved at every later rung, so one pass
/// in trial order takes every decision that is possible.
pub fn decide_bracket(prune: &Prune, trials: &mut [TrialState]) -> Vec<(usize, usize, Decision)> {
    let mut out = Vec::new();
    for i in 0..trials.len() {
        let t = &trials[i];
        if t.decided >= t.reported.len() || t.ended {
            continue;
        }
        let rung = t.reported.len() - 1;
        if !trials[..i].iter().all(|e| e.resolved_at(rung)) {
            continue;
        }
        let earlier: Vec<Entry> = trials[..i]
            .iter()
            .filter(|e| e.reported.len() > rung)
            .map(|e| Entry { job_id: e.job_id, trial: e.trial, value: e.reported[rung] })
            .collect();
        let me = Entry { job_id: t.job_id, trial: t.trial, value: t.reported[rung] };
        let decision = prune.decide(i, me, &earlier);
        let t = &mut trials[i];
        t.decided = t.reported.len();
        if decision.verdict == Verdict::Prune {
            t.ended = true;
        }
        out.push((i, rung, decision));
    }
    out
}

/// The expected share of a search's full budget that pruning leaves, per trial position, by
/// simulation: trials of one bracket whose quality is a random draw that keeps its rank at every
/// rung, decided by `prune` in trial order. `rungs` are a trial's rung checks out of `total`.
/// Returns the mean over `runs` simulated brackets (seeded, so the estimate is reproducible) of
/// each position's checks run, over `total`.
pub fn expected_share(prune: &Prune, trials: usize, rungs: &[u32], total: u32, runs: usize) -> Vec<f64> {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0x5eed);
    let mut sum = vec![0.0; trials];
    // A curve as long as the last rung: a trial's quality at every check.
    let length = rungs.last().map_or(0, |&r| r as usize);
    for _ in 0..runs {
        let curves: Vec<Vec<f64>> = (0..trials).map(|_| vec![rng.random::<f64>(); length]).collect();
        for (t, pruned) in replay(prune, rungs, &curves).into_iter().enumerate() {
            let checks = pruned.map_or(total, |k| rungs[k]);
            sum[t] += f64::from(checks) / f64::from(total.max(1));
        }
    }
    sum.into_iter().map(|s| s / runs.max(1) as f64).collect()
}

/// What `prune` would have done to a bracket of trials run in full, from their validation
/// curves (`curves[i][c]`: trial i's metric at check c + 1, in trial order; a curve shorter than
/// a rung ended before it): for each trial, the rung index it would have been pruned at (`None`:
/// it runs to its end). The decisions are those a live search takes on the same numbers, for
/// they depend on nothing else.
pub fn replay(prune: &Prune, rungs: &[u32], curves: &[Vec<f64>]) -> Vec<Option<usize>> {
    let mut states: Vec<TrialState> = (0..curves.len())
        .map(|t| TrialState { job_id: t as i64, trial: t as u32, reported: Vec::new(), decided: 0, ended: false })
        .collect();
    let mut pruned_at = vec![None; curves.len()];
    for (k, &at) in rungs.iter().enumerate() {
        for (t, s) in states.iter_mut().enumerate() {
            if s.ended || s.reported.len() != k {
                continue;
            }
            match curves[t].get(at as usize - 1) {
                Some(&v) => s.reported.push(v),
                None => s.ended = true,
            }
        }
        for (t, _, d) in decide_bracket(prune, &mut states) {
            if d.verdict == Verdict::Prune {
                pruned_at[t] = Some(k);
            }
        }
    }
    pruned_at
}

/// A search sweep: the trials of its jobs and its pruning rule.
#[derive(Debug, Clone, PartialEq)]
pub struct SearchPlan {
    pub search: Search,
    /// The rule; none: every trial runs its full budget.
    pub prune: Option<Prune>,
    /// Per job of the sweep (in the sweep's job order): its bracket and its trial.
    pub of_job: Vec<TrialOf>,
}

/// Which bracket a job competes in and its trial number there.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct TrialOf {
    pub bracket: u32,
    pub trial: u32,
}

/// The trial values of a search as `path -> value` for each trial.
pub fn trial_settings(search: &Search) -> Vec<BTreeMap<String, Value>> {
    search
        .draw()
        .into_iter()
        .map(|values| search.dimensions.iter().map(|d| d.path.clone()).zip(values).collect())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn asha(grace: u32, reduction: u32) -> Prune {
        Prune { kind: PruneKind::Asha, metric: "val_loss".into(), grace, reduction, interval: 0, startup: 0 }
    }

    fn e(trial: u32, value: f64) -> Entry {
        Entry { job_id: i64::from(trial) + 100, trial, value }
    }

    #[test]
    fn asha_keeps_the_best_third_of_those_up_to_the_trial() {
        let p = asha(5, 3);
        // Alone: kept.
        assert_eq!(p.decide(0, e(0, 9.0), &[]).verdict, Verdict::Promote);
        // Two: only the better one.
        assert_eq!(p.decide(1, e(1, 2.0), &[e(0, 3.0)]).verdict, Verdict::Promote);
        assert_eq!(p.decide(1, e(1, 4.0), &[e(0, 3.0)]).verdict, Verdict::Prune);
        // Six: the best two.
        let earlier = [e(0, 1.0), e(1, 5.0), e(2, 3.0), e(3, 4.0), e(4, 6.0)];
        let d = p.decide(5, e(5, 2.0), &earlier);
        assert_eq!((d.verdict, d.basis.rank, d.basis.keep, d.basis.of), (Verdict::Promote, Some(2), Some(2), Some(6)));
        assert_eq!(d.basis.threshold, Some(2.0));
        let d = p.decide(5, e(5, 3.5), &earlier);
        assert_eq!((d.verdict, d.basis.rank), (Verdict::Prune, Some(3)));
        assert_eq!(d.basis.compared.len(), 5);
        // NaN loses.
        assert_eq!(p.decide(0, e(0, f64::NAN), &[]).verdict, Verdict::Prune);
    }

    #[test]
    fn median_stops_what_is_worse_than_the_earlier_trials_median() {
        let p = Prune { kind: PruneKind::Median, interval: 5, ..asha(5, 3) };
        assert_eq!(p.decide(0, e(0, 9.0), &[]).verdict, Verdict::Promote);
        let earlier = [e(0, 1.0), e(1, 3.0), e(2, 5.0), e(3, 7.0)];
        let d = p.decide(4, e(4, 4.0), &earlier);
        assert_eq!((d.verdict, d.basis.threshold), (Verdict::Promote, Some(4.0)));
        assert_eq!(p.decide(4, e(4, 4.5), &earlier).verdict, Verdict::Prune);
        let startup = Prune { startup: 5, ..p.clone() };
        assert_eq!(startup.decide(4, e(4, 100.0), &earlier).verdict, Verdict::Promote);
    }

    #[test]
    fn rungs_are_counted_in_validation_checks_before_the_last() {
        let mut t = crate::job::JobDraft::from_json(r#"{"system":{"kind":"linear","group":"C5","state_dim":10}}"#)
            .unwrap()
            .resolve()
            .unwrap()
            .training;
        t.epochs = 300;
        t.val_every = 2;
        assert_eq!(total_checks(&t), 150);
        assert_eq!(asha(5, 3).rungs(&t), [5, 15, 45, 135]);
        t.epochs = 301;
        assert_eq!(total_checks(&t), 151);
        let median = Prune { kind: PruneKind::Median, interval: 40, ..asha(10, 3) };
        assert_eq!(median.rungs(&t), [10, 50, 90, 130]);
        t.epochs = 10;
        assert!(asha(5, 3).rungs(&t).is_empty());
    }

    fn state(trial: u32, reported: &[f64], decided: usize, ended: bool) -> TrialState {
        TrialState { job_id: i64::from(trial), trial, reported: reported.to_vec(), decided, ended }
    }

    #[test]
    fn a_decision_waits_for_every_earlier_trial_at_its_rung() {
        let p = asha(1, 2);
        // Trial 1 reached rung 0 before trial 0: it waits.
        let mut b = vec![state(0, &[], 0, false), state(1, &[2.0], 0, false)];
        assert!(decide_bracket(&p, &mut b).is_empty());
        // Trial 0 reports: both are decided in one pass, 0 first.
        b[0].reported.push(3.0);
        let d = decide_bracket(&p, &mut b);
        let got: Vec<_> = d.iter().map(|(i, r, d)| (*i, *r, d.verdict)).collect();
        assert_eq!(got, [(0, 0, Verdict::Promote), (1, 0, Verdict::Promote)]);
        // Trial 2 at rung 0 worse than both: with 3 trials keep 1, pruned; and it is then
        // resolved at rung 1, where trial 3 is waiting on trial 0 and 1 only.
        b.push(state(2, &[9.0], 0, false));
        b.push(state(3, &[1.0, 0.5], 1, false));
        let d = decide_bracket(&p, &mut b);
        let got: Vec<_> = d.iter().map(|(i, r, d)| (*i, *r, d.verdict)).collect();
        assert_eq!(got, [(2, 0, Verdict::Prune)]);
        assert!(b[2].ended);
        // Trials 0 and 1 end by early stopping at rung 0: trial 3's rung 1 is decided alone.
        b[0].ended = true;
        b[1].ended = true;
        let d = decide_bracket(&p, &mut b);
        assert_eq!(d.len(), 1);
        assert_eq!((d[0].0, d[0].1, d[0].2.verdict), (3, 1, Verdict::Promote));
        // Nothing is decided twice.
        assert!(decide_bracket(&p, &mut b).is_empty());
    }

    #[test]
    fn decisions_do_not_depend_on_the_order_values_arrive_in() {
        use rand::seq::IndexedRandom;
        use rand::{Rng, SeedableRng};
        let p = asha(1, 3);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for _ in 0..50 {
            let n = rng.random_range(1..12);
            let values: Vec<Vec<f64>> = (0..n).map(|_| (0..3).map(|_| rng.random::<f64>()).collect()).collect();
            let mut reference: Option<Vec<(usize, usize, Verdict)>> = None;
            for _ in 0..8 {
                // Report (trial, rung) events in a random order that keeps each trial's rungs
                // in order and reports a rung only after the promotion to it.
                let mut states: Vec<TrialState> = (0..n).map(|t| state(t as u32, &[], 0, false)).collect();
                let mut taken = Vec::new();
                loop {
                    let ready: Vec<usize> = (0..n)
                        .filter(|&t| {
                            let s = &states[t];
                            !s.ended && s.decided == s.reported.len() && s.reported.len() < 3
                        })
                        .collect();
                    let Some(&t) = ready.choose(&mut rng) else { break };
                    let k = states[t].reported.len();
                    states[t].reported.push(values[t][k]);
                    for (i, r, d) in decide_bracket(&p, &mut states) {
                        taken.push((i, r, d.verdict));
                    }
                }
                taken.sort();
                match &reference {
                    None => reference = Some(taken),
                    Some(r) => assert_eq!(&taken, r),
                }
            }
        }
    }

    #[test]
    fn the_same_section_draws_the_same_trials() {
        let s = Search {
            trials: 16,
            sampler: Sampler::Sobol,
            seed: 3,
            dimensions: vec![
                Dimension {
                    key: "lr".into(),
                    path: "training.lr".into(),
                    space: Space::LogUniform { lo: 1e-4, hi: 1e-2 },
                    whole: false,
                },
                Dimension {
                    key: "hidden".into(),
                    path: "model.hidden".into(),
                    space: Space::Choice(vec![64.into(), 128.into(), 256.into()]),
                    whole: true,
                },
                Dimension {
                    key: "latent_ratio".into(),
                    path: "model.latent_ratio".into(),
                    space: Space::Int { lo: 1, hi: 4 },
                    whole: false,
                },
                Dimension {
                    key: "noise_level".into(),
                    path: "system.noise_level".into(),
                    space: Space::Uniform { lo: 0.0, hi: 4.0 },
                    whole: true,
                },
            ],
        };
        let a = s.draw();
        assert_eq!(a, s.draw());
        assert_eq!(a.len(), 16);
        for t in &a {
            let lr = t[0].as_f64().unwrap();
            assert!((1e-4..=1e-2).contains(&lr), "{lr}");
            assert!([64, 128, 256].contains(&t[1].as_i64().unwrap()));
            assert!((1..=4).contains(&t[2].as_i64().unwrap()));
            assert!((0..=4).contains(&t[3].as_i64().unwrap()));
        }
        // Sobol covers: 16 points put 4 in each quarter of log(lr).
        let mut quarters = [0; 4];
        for t in &a {
            let u = (t[0].as_f64().unwrap().ln() - 1e-4f64.ln()) / (1e-2f64.ln() - 1e-4f64.ln());
            quarters[((u * 4.0) as usize).min(3)] += 1;
        }
        assert_eq!(quarters, [4, 4, 4, 4]);
        let random = Search { sampler: Sampler::Random, ..s.clone() };
        assert_eq!(random.draw(), random.draw());
        assert_ne!(random.draw(), a);
        let other = Search { seed: 4, ..s.clone() };
        assert_ne!(other.draw(), a);
    }

    #[test]
    fn a_replay_takes_the_decisions_of_a_search_in_trial_order() {
        // Four trials, rungs at checks 1 and 2 of 3, reduction 2.
        let p = asha(1, 2);
        let curves = vec![vec![3.0, 2.0, 1.0], vec![2.0, 2.5, 0.5], vec![4.0, 1.0, 0.1], vec![1.0]];
        // Rung 0 (check 1): 0 alone kept; 1 better than 0, kept; 2 worst of 3, pruned; 3 best
        // of 4, kept. Rung 1 (check 2): 0 kept; 1 (2.5 > 2.0) pruned; 3 ended before it.
        assert_eq!(replay(&p, &[1, 2], &curves), [None, Some(1), Some(0), None]);
    }

    #[test]
    fn the_expected_share_is_below_the_budget_and_falls_with_the_reduction() {
        let rungs = [5, 15, 45, 135];
        let share3 = expected_share(&asha(5, 3), 32, &rungs, 150, 200);
        let share4 = expected_share(&asha(5, 4), 32, &rungs, 150, 200);
        let mean = |s: &[f64]| s.iter().sum::<f64>() / s.len() as f64;
        // The first trial of a bracket always runs in full.
        assert_eq!(share3[0], 1.0);
        assert!(mean(&share3) < 0.5, "{}", mean(&share3));
        assert!(mean(&share4) < mean(&share3));
        assert!(share3.iter().all(|&s| (5.0 / 150.0..=1.0).contains(&s)));
    }
}
