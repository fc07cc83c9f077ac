//! The paper's published numbers: every point of its Fig. 2(a)-(d) and Fig. 3(a)-(d) (mean,
//! min, max and count over the paper's own runs) and the per-time-step curves of Fig. 3(b), as
//! `experiments/paper/extract.py` extracted them from the paper's repository
//! (`experiments/paper/points.json`, compiled into the binary), and what it takes for a job's
//! settings to meet a point ([`meets`]). Pure data: no database, no figures.

use std::collections::BTreeMap;
use std::sync::OnceLock;

use dha_proto::{JobResult, JobSpec};
use serde::{Deserialize, Serialize};
use serde_json::Value;

/// The scalar settings of a spec by dotted path (`system.group`, `model.kind`, ...), seed
/// left out: what [`meets`] compares with a point's settings.
pub fn settings(spec: &JobSpec) -> BTreeMap<String, Value> {
    fn walk(prefix: &str, value: &Value, out: &mut BTreeMap<String, Value>) {
        match value {
            Value::Object(map) => {
                for (key, v) in map {
                    let path = if prefix.is_empty() { key.clone() } else { format!("{prefix}.{key}") };
                    walk(&path, v, out);
                }
            }
            other => {
                out.insert(prefix.to_owned(), other.clone());
            }
        }
    }
    let mut out = BTreeMap::new();
    if let Ok(value) = serde_json::to_value(spec) {
        walk("", &value, &mut out);
    }
    out.remove("seed");
    out
}

/// A setting's value for labels: strings bare, numbers as written, null as `-`.
pub(crate) fn show(value: &Value) -> String {
    match value {
        Value::String(s) => s.clone(),
        Value::Null => "-".to_owned(),
        other => other.to_string(),
    }
}

/// The paper's published numbers (see the module documentation).
#[derive(Debug, Deserialize)]
pub struct Published {
    /// What the file is and where it comes from.
    pub about: String,
    /// The paper's repository (`Danfoa/DynamicsHarmonicsAnalysis`).
    pub repository: String,
    /// The commit whose `data/results/*.csv` the points were extracted from.
    pub commit: String,
    pub points: Vec<Point>,
    pub curves: Vec<Curve>,
}

/// One point of a panel: the paper's runs of one model, group and x value.
#[derive(Debug, Clone, Deserialize)]
pub struct Point {
    /// `fig2a` .. `fig3d`.
    pub panel: String,
    /// The export it comes from, in the paper's repository.
    pub source: String,
    /// Our sweep file that reproduces it, when one can (`None` for runs on recordings that
    /// are not public).
    pub sweep: Option<String>,
    /// The axis values of that sweep file that give this point.
    pub case: BTreeMap<String, Value>,
    /// The job settings that identify the point, by dotted path (`system.group`, ...).
    #[serde(rename = "match")]
    pub matching: BTreeMap<String, Value>,
    /// The paper's training budget for the point.
    pub budget: Budget,
    /// `state_pred_loss`, or `observable:<name>` (the mean error of one observable).
    pub metric: String,
    pub runs: usize,
    pub mean: f64,
    pub min: f64,
    pub max: f64,
    /// Sample standard deviation over the runs.
    pub std: f64,
    pub values: Vec<f64>,
    pub seeds: Vec<u64>,
    /// What limits the comparison (the terrain of the paper's runs, ...).
    #[serde(default)]
    pub note: Option<String>,
}

/// Epochs and early-stopping patience (validation checks without improvement).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
pub struct Budget {
    pub epochs: u32,
    pub patience: u32,
}

/// The paper's error against prediction time (Fig. 3(b)) for one model and group.
#[derive(Debug, Clone, Deserialize)]
pub struct Curve {
    pub panel: String,
    pub source: String,
    #[serde(rename = "match")]
    pub matching: BTreeMap<String, Value>,
    pub budget: Budget,
    pub runs: usize,
    pub steps: Vec<CurveStep>,
    #[serde(default)]
    pub note: Option<String>,
}

/// One prediction time of a [`Curve`], over the paper's runs.
#[derive(Debug, Clone, Deserialize)]
pub struct CurveStep {
    pub time: f64,
    pub mean: f64,
    pub min: f64,
    pub max: f64,
}

const POINTS_JSON: &str = include_str!("../paper/points.json");

/// The paper's numbers, parsed once.
pub fn published() -> &'static Published {
    static PUBLISHED: OnceLock<Published> = OnceLock::new();
    // The file is part of the source tree and checked by this crate's tests.
    PUBLISHED.get_or_init(|| serde_json::from_str(POINTS_JSON).expect("experiments/paper/points.json parses"))
}

/// Numbers equal to 1e-9 relative (JSON writes 1 and 1.0 alike), anything else exactly.
pub(crate) fn same(a: &Value, b: &Value) -> bool {
    match (a.as_f64(), b.as_f64()) {
        (Some(x), Some(y)) => (x - y).abs() <= 1e-9 * x.abs().max(y.abs()).max(1.0),
        _ => a == b,
    }
}

/// Whether settings (by dotted path) have every value of `matching`.
pub fn meets(matching: &BTreeMap<String, Value>, settings: &BTreeMap<String, Value>) -> bool {
    matching.iter().all(|(k, v)| settings.get(k).is_some_and(|s| same(s, v)))
}

impl Point {
    /// The point in words: `fig2a C10 DAE train_ratio=1` (the panel, then its case).
    pub fn label(&self) -> String {
        self.label_with(true)
    }

    /// The point in words without its model: what the models of a panel share at this x.
    pub fn setting(&self) -> String {
        self.label_with(false)
    }

    fn label_with(&self, model: bool) -> String {
        let mut parts = vec![self.panel.clone()];
        for key in if model { &["group", "model"][..] } else { &["group"][..] } {
            if let Some(v) = self.case.get(*key) {
                parts.push(show(v));
            }
        }
        for (key, v) in &self.case {
            if key != "group" && key != "model" {
                parts.push(format!("{key}={}", show(v)));
            }
        }
        if let Some(o) = self.metric.strip_prefix("observable:") {
            parts.push(o.to_owned());
        }
        parts.join(" ")
    }

    /// This point's metric in a result, when the result has it.
    pub fn value_in(&self, result: &JobResult) -> Option<f64> {
        match self.metric.strip_prefix("observable:") {
            None => Some(result.state_pred_loss),
            Some(name) => result.observables.iter().find(|o| o.name == name).map(|o| o.mean_error),
        }
    }
}
