//! The paper's published numbers and a sweep's results beside them.
//!
//! [`published`] (re-exported from `published`) is every point of the paper's Fig. 2(a)-(d)
//! and Fig. 3(a)-(d) and the curves of Fig. 3(b).
//!
//! [`compare`] sets a stored sweep's done jobs beside those points. A job meets a point when
//! it has the point's settings (system, group, sizes, noise, train ratio, model and latent
//! ratio: [`Point::matching`]), whatever its sweep is called; every other difference from
//! the paper's configuration is named on the row: the budget (epochs, early stopping), the
//! number of seeds, and any other setting (learning rate, precision, a system drawn from
//! another data seed). Configurations are never pooled: two configurations that meet one
//! point are two rows.

use std::collections::BTreeMap;

use dha_db::StoredSweep;
use dha_proto::JobDraft;
use dha_proto::JobSpec;
use dha_proto::sweep::short_name;
use serde::Serialize;
use serde_json::Value;

use crate::data::{Run, decode_runs, leaves, show};
use crate::published::same;
pub use crate::published::{Budget, Curve, CurveStep, Point, Published, meets, published, settings};

/// A setting of a point that a configuration does not have.
#[derive(Debug)]
struct Mismatch<'a> {
    key: &'a str,
    paper: &'a Value,
    ours: Value,
}

/// The keys of `matching` that `settings` does not have, with both values.
fn mismatches<'a>(matching: &'a BTreeMap<String, Value>, settings: &BTreeMap<String, Value>) -> Vec<Mismatch<'a>> {
    matching
        .iter()
        .filter(|(k, v)| !settings.get(*k).is_some_and(|s| same(s, v)))
        .map(|(k, v)| Mismatch { key: k, paper: v, ours: settings.get(k).cloned().unwrap_or(Value::Null) })
        .collect()
}

/// Where a mean lies against the paper's runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    /// Within the paper's min-max over its runs.
    Inside,
    /// Outside it, but within it widened by 10% (0.9 min to 1.1 max).
    Within10pct,
    /// Above 1.1 times the paper's max: worse.
    Above,
    /// Below 0.9 times the paper's min: better.
    Below,
}

impl Verdict {
    pub fn of(mean: f64, min: f64, max: f64) -> Verdict {
        if (min..=max).contains(&mean) {
            Verdict::Inside
        } else if (0.9 * min..=1.1 * max).contains(&mean) {
            Verdict::Within10pct
        } else if mean > max {
            Verdict::Above
        } else {
            Verdict::Below
        }
    }

    pub fn describe(self) -> &'static str {
        match self {
            Verdict::Inside => "inside",
            Verdict::Within10pct => "within 10%",
            Verdict::Above => "above (worse)",
            Verdict::Below => "below (better)",
        }
    }
}

/// One of our configurations beside one paper point.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    pub panel: String,
    /// The paper point in words ([`Point::label`]).
    pub point: String,
    /// The point without its model ([`Point::setting`]).
    pub setting: String,
    /// The model kind (`dae`, `dae_aug`, `edae`).
    pub model: String,
    pub metric: String,
    /// Mean, min and max over our done seeds (finite values).
    pub ours_mean: f64,
    pub ours_min: f64,
    pub ours_max: f64,
    pub ours_seeds: Vec<u64>,
    /// Our job ids behind the row.
    pub jobs: Vec<i64>,
    /// Seeds whose metric is not finite (diverged), left out of the mean.
    pub diverged: Vec<u64>,
    pub paper_mean: f64,
    pub paper_min: f64,
    pub paper_max: f64,
    pub paper_runs: usize,
    /// ours_mean / paper_mean.
    pub ratio: f64,
    pub verdict: Verdict,
    /// Epochs and patience where ours differ from the paper's (`epochs 30 (paper 300)`).
    pub budget: Vec<String>,
    /// Fewer seeds than the paper's runs, when so.
    pub seeds: Option<String>,
    /// Other settings that differ from the paper's configuration.
    pub settings: Vec<String>,
    /// Whether only the budget and the number of seeds differ from the paper's.
    pub paper_settings: bool,
    /// What limits the comparison (from the point).
    pub note: Option<String>,
    /// The export and our sweep file for the point.
    pub source: String,
    pub sweep_file: Option<String>,
}

/// A model against the DAE at one point, ours and the paper's: the paper's claim (the eDAE's
/// error a fraction of the DAE's) measured on both sides, each on its own system.
#[derive(Debug, Clone, Serialize)]
pub struct Claim {
    pub panel: String,
    /// The point without its model.
    pub setting: String,
    pub metric: String,
    /// `edae` or `dae_aug`, set against the DAE.
    pub model: String,
    /// ours_mean(model) / ours_mean(DAE).
    pub ours: f64,
    /// paper_mean(model) / paper_mean(DAE).
    pub paper: f64,
}

/// The claims of `rows`: every non-DAE row beside the DAE row of its point.
fn claims(rows: &[Row]) -> Vec<Claim> {
    let mut out = Vec::new();
    for r in rows.iter().filter(|r| r.model != "dae") {
        let dae = rows.iter().find(|d| {
            d.model == "dae"
                && d.panel == r.panel
                && d.setting == r.setting
                && d.metric == r.metric
                && d.budget == r.budget
                && d.settings == r.settings
        });
        if let Some(d) = dae {
            out.push(Claim {
                panel: r.panel.clone(),
                setting: r.setting.clone(),
                metric: r.metric.clone(),
                model: r.model.clone(),
                ours: r.ours_mean / d.ours_mean,
                paper: r.paper_mean / d.paper_mean,
            });
        }
    }
    out
}

/// A sweep against the paper.
#[derive(Debug, Clone, Serialize)]
pub struct Comparison {
    pub sweep: String,
    pub repository: String,
    pub commit: String,
    pub rows: Vec<Row>,
    /// The paper's claim at each point: a model's error against the DAE's, ours and the
    /// paper's, where the sweep has both models at the point.
    pub claims: Vec<Claim>,
    /// Our configurations that meet no paper point, with the nearest points' differences.
    pub unmatched: Vec<String>,
    /// Jobs not drawn from: not done yet, or done but undecodable.
    pub pending_jobs: usize,
    pub notes: Vec<String>,
}

impl Comparison {
    /// Counts of rows by verdict, in the order inside, within 10%, above, below.
    pub fn tally(&self) -> [usize; 4] {
        let mut t = [0; 4];
        for r in &self.rows {
            t[match r.verdict {
                Verdict::Inside => 0,
                Verdict::Within10pct => 1,
                Verdict::Above => 2,
                Verdict::Below => 3,
            }] += 1;
        }
        t
    }
}

/// The paper's configuration for a job's point: the job's system and model kind and latent
/// ratio, every other setting at dha's defaults (which are the paper's, SPEC 7).
fn paper_configuration(spec: &JobSpec) -> Option<JobSpec> {
    let draft = serde_json::json!({
        "system": serde_json::to_value(&spec.system).ok()?,
        "model": { "kind": spec.model.kind, "latent_ratio": spec.model.latent_ratio },
        "seed": spec.seed,
    });
    JobDraft::from_json(&draft.to_string()).ok()?.resolve().ok()
}

/// How a configuration differs from the paper's, apart from the point's own settings:
/// (budget, other settings).
fn differences(spec: &JobSpec, point: &Point) -> (Vec<String>, Vec<String>) {
    let mut budget = Vec::new();
    if spec.training.epochs != point.budget.epochs {
        budget.push(format!("epochs {} (paper {})", spec.training.epochs, point.budget.epochs));
    }
    if spec.training.patience != point.budget.patience {
        budget.push(format!("patience {} (paper {})", spec.training.patience, point.budget.patience));
    }
    let mut settings = Vec::new();
    let ours = leaves(spec);
    if let Some(seed) = ours.get("system.data_seed").and_then(Value::as_u64)
        && seed != 0
    {
        settings.push(format!("system drawn from data_seed {seed}"));
    }
    match paper_configuration(spec) {
        Some(paper) => {
            let theirs = leaves(&paper);
            for (path, value) in &ours {
                let section = path.split('.').next().unwrap_or("");
                if !matches!(section, "model" | "training")
                    || point.matching.contains_key(path)
                    || matches!(path.as_str(), "training.epochs" | "training.patience" | "training.checkpoint_every")
                {
                    continue;
                }
                let default = theirs.get(path).cloned().unwrap_or(Value::Null);
                if !same(value, &default) {
                    settings.push(format!("{} {} (paper {})", short_name(path), show(value), show(&default)));
                }
            }
        }
        None => settings.push("the paper's configuration for this job cannot be resolved".to_owned()),
    }
    (budget, settings)
}

/// Our done jobs of `stored` beside every paper point they meet.
pub fn compare(stored: &StoredSweep) -> Comparison {
    let paper = published();
    let (runs, unreadable) = decode_runs(stored);
    let mut notes = Vec::new();
    if !unreadable.is_empty() {
        notes.push(format!("{} done jobs do not decode and are left out", unreadable.len()));
    }
    let pending_jobs = stored.jobs.len() - runs.len();

    // Configurations (spec minus seed), in job order.
    let mut configs: Vec<(String, Vec<&Run>)> = Vec::new();
    for run in &runs {
        match configs.iter_mut().find(|(h, _)| *h == run.hash) {
            Some((_, rs)) => rs.push(run),
            None => configs.push((run.hash.clone(), vec![run])),
        }
    }

    let mut rows = Vec::new();
    let mut unmatched = Vec::new();
    for (_, config) in &configs {
        let first = config[0];
        let points: Vec<&Point> = paper.points.iter().filter(|p| meets(&p.matching, &first.leaves)).collect();
        if points.is_empty() {
            unmatched.push(nearest(first, &paper.points));
            continue;
        }
        for point in points {
            if let Some(row) = row(point, config) {
                rows.push(row);
            }
        }
    }
    notes.extend(disagreements(&rows));
    rows.sort_by(|a, b| a.panel.cmp(&b.panel));
    let claims = claims(&rows);
    Comparison {
        sweep: stored.name.clone(),
        repository: paper.repository.clone(),
        commit: paper.commit.clone(),
        rows,
        claims,
        unmatched,
        pending_jobs,
        notes,
    }
}

fn row(point: &Point, config: &[&Run]) -> Option<Row> {
    let mut values = Vec::new();
    let mut seeds = Vec::new();
    let mut diverged = Vec::new();
    for run in config {
        let v = point.value_in(&run.result)?;
        if v.is_finite() {
            values.push(v);
            seeds.push(run.seed);
        } else {
            diverged.push(run.seed);
        }
    }
    if values.is_empty() {
        return None;
    }
    let mean = values.iter().sum::<f64>() / values.len() as f64;
    let (budget, settings) = differences(&config[0].spec, point);
    let seeds_note = (seeds.len() < point.runs).then(|| {
        format!("{} seed{} (paper {} runs)", seeds.len(), if seeds.len() == 1 { "" } else { "s" }, point.runs)
    });
    Some(Row {
        panel: point.panel.clone(),
        point: point.label(),
        setting: point.setting(),
        model: point.case.get("model").map(show).unwrap_or_default(),
        metric: point.metric.clone(),
        ours_mean: mean,
        ours_min: values.iter().copied().fold(f64::INFINITY, f64::min),
        ours_max: values.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        ours_seeds: seeds,
        jobs: config.iter().map(|r| r.job_id).collect(),
        diverged,
        paper_mean: point.mean,
        paper_min: point.min,
        paper_max: point.max,
        paper_runs: point.runs,
        ratio: mean / point.mean,
        verdict: Verdict::of(mean, point.min, point.max),
        paper_settings: settings.is_empty(),
        budget,
        seeds: seeds_note,
        settings,
        note: point.note.clone(),
        source: point.source.clone(),
        sweep_file: point.sweep.clone(),
    })
}

/// Where one configuration meets points of several panels whose bands do not overlap: the
/// paper's own runs at the same settings disagree (its panels were trained on different draws
/// of the system, each band is model seeds on one draw).
fn disagreements(rows: &[Row]) -> Vec<String> {
    let mut out = Vec::new();
    let mut seen: Vec<&[i64]> = Vec::new();
    for r in rows {
        if seen.contains(&r.jobs.as_slice()) {
            continue;
        }
        seen.push(&r.jobs);
        let same: Vec<&Row> = rows.iter().filter(|o| o.jobs == r.jobs && o.metric == r.metric).collect();
        let lo = same.iter().map(|o| o.paper_max).fold(f64::INFINITY, f64::min);
        let hi = same.iter().map(|o| o.paper_min).fold(f64::NEG_INFINITY, f64::max);
        if same.len() > 1 && hi > lo {
            let listed: Vec<String> = same
                .iter()
                .map(|o| format!("{} {:.4} ({:.4}-{:.4})", o.point, o.paper_mean, o.paper_min, o.paper_max))
                .collect();
            out.push(format!(
                "the paper's own runs at these settings disagree beyond their bands: {} (its panels used different draws \
                 of the system; a band is model seeds on one draw)",
                listed.join(", ")
            ));
        }
    }
    out
}

/// A configuration that meets no point, in words, with the nearest point (fewest differing
/// settings; the first of those in the paper's order) and what it differs in.
fn nearest(run: &Run, points: &[Point]) -> String {
    let described: Vec<String> =
        ["system.kind", "system.group", "model.kind"].iter().filter_map(|k| run.leaves.get(*k).map(show)).collect();
    let scored: Vec<(&Point, Vec<Mismatch<'_>>)> =
        points.iter().map(|p| (p, mismatches(&p.matching, &run.leaves))).collect();
    let Some(fewest) = scored.iter().map(|(_, m)| m.len()).min() else {
        return format!("{} (job {}): the paper has no points", described.join(" "), run.job_id);
    };
    let ties: Vec<&(&Point, Vec<Mismatch<'_>>)> = scored.iter().filter(|(_, m)| m.len() == fewest).collect();
    let (point, diff) = ties[0];
    let diff: Vec<String> =
        diff.iter().map(|m| format!("{} {} (paper {})", short_name(m.key), show(&m.ours), show(m.paper))).collect();
    let others = match ties.len() - 1 {
        0 => String::new(),
        1 => " (and 1 other point as near)".to_owned(),
        n => format!(" (and {n} other points as near)"),
    };
    format!(
        "{} (job {}): no paper point has these settings; the nearest, {}, differs in {}{others}",
        described.join(" "),
        run.job_id,
        point.label(),
        diff.join(", ")
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_published_points_parse_and_hold_every_panel() {
        let p = published();
        assert_eq!(p.repository, "Danfoa/DynamicsHarmonicsAnalysis");
        assert_eq!(p.commit.len(), 40);
        let count = |panel: &str| p.points.iter().filter(|q| q.panel == panel).count();
        // 2 groups x 2 models x the x values of each Fig. 2 panel.
        assert_eq!(count("fig2a"), 28);
        assert_eq!(count("fig2b"), 20);
        assert_eq!(count("fig2c"), 24);
        assert_eq!(count("fig2d"), 24);
        // 7 model/group cases x 6 ratios x 2 terrains; x 5 latent ratios x 2 terrains.
        assert_eq!(count("fig3a"), 84);
        assert_eq!(count("fig3c"), 70);
        assert!(count("fig3b") > 0 && count("fig3d") > 0);
        assert_eq!(p.curves.len(), 7);
        for q in &p.points {
            assert_eq!(q.values.len(), q.runs, "{}", q.label());
            let mean = q.values.iter().sum::<f64>() / q.runs as f64;
            assert!((mean - q.mean).abs() <= 1e-12 * mean.abs(), "{}", q.label());
            assert!(q.min <= q.mean && q.mean <= q.max, "{}", q.label());
            assert!(q.values.iter().all(|v| v.is_finite() && *v > 0.0), "{}", q.label());
        }
    }

    #[test]
    fn the_verdict_is_the_band_then_the_band_widened_by_a_tenth() {
        assert_eq!(Verdict::of(1.0, 1.0, 2.0), Verdict::Inside);
        assert_eq!(Verdict::of(2.0, 1.0, 2.0), Verdict::Inside);
        assert_eq!(Verdict::of(2.19, 1.0, 2.0), Verdict::Within10pct);
        assert_eq!(Verdict::of(0.91, 1.0, 2.0), Verdict::Within10pct);
        assert_eq!(Verdict::of(2.21, 1.0, 2.0), Verdict::Above);
        assert_eq!(Verdict::of(0.89, 1.0, 2.0), Verdict::Below);
    }

    #[test]
    fn numbers_match_across_integer_and_float_spellings() {
        let matching: BTreeMap<String, Value> =
            [("system.train_ratio".to_owned(), serde_json::json!(1)), ("system.group".to_owned(), "C10".into())].into();
        let mut settings: BTreeMap<String, Value> = [
            ("system.train_ratio".to_owned(), serde_json::json!(1.0)),
            ("system.group".to_owned(), "C10".into()),
            ("model.kind".to_owned(), "dae".into()),
        ]
        .into();
        assert!(meets(&matching, &settings));
        settings.insert("system.group".to_owned(), "C5".into());
        assert!(!meets(&matching, &settings));
        settings.remove("system.train_ratio");
        assert_eq!(mismatches(&matching, &settings).len(), 2);
    }
}
