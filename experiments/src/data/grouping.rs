//! Which runs make which point of which series: grouping done jobs by their settings.

use std::collections::{BTreeMap, BTreeSet, HashMap, HashSet};

use dha_proto::sweep::short_name;
use dha_proto::{JobResult, JobSpec, ModelKind, Sweep};
use serde_json::Value;

use crate::style::{self, SeriesStyle};

/// A done job whose spec and result decode.
#[derive(Debug)]
pub(crate) struct Run {
    pub job_id: i64,
    pub seed: u64,
    pub spec: JobSpec,
    pub result: JobResult,
    pub hash: String,
    pub leaves: BTreeMap<String, Value>,
}

pub(crate) use crate::published::{settings as leaves, show};

/// One series of runs, grouped by every setting that tells configurations apart except x.
#[derive(Debug)]
pub(crate) struct Group<'a> {
    pub label: String,
    pub style: SeriesStyle,
    /// (x value, runs of one configuration), in x order.
    pub points: Vec<(Value, Vec<&'a Run>)>,
}

/// Runs split into series and points.
#[derive(Debug)]
pub(crate) struct Grouping<'a> {
    pub groups: Vec<Group<'a>>,
    /// Settings the sweep does not vary that nevertheless differ between runs of one point:
    /// they became part of the series key.
    pub extra: Vec<String>,
    /// x values in display order (numbers ascending, otherwise sweep order).
    pub x_values: Vec<Value>,
}

pub(crate) fn value_key(v: &Value) -> String {
    v.to_string()
}

/// Groups `runs` into series (one per combination of the varied settings other than
/// `x_path`) and points (one per x value). Configurations (spec minus seed) that the varied
/// settings do not tell apart are split on the settings that differ and reported in
/// [`Grouping::extra`]; two configurations never share a point (checked, an error otherwise).
pub(crate) fn group<'a>(sweep: &Sweep, runs: &'a [Run], x_path: Option<&str>) -> Result<Grouping<'a>, String> {
    let varied: Vec<String> = sweep.varied.clone();
    let get = |run: &Run, path: &str| run.leaves.get(path).cloned().unwrap_or(Value::Null);

    // Configurations that agree on every varied setting but differ otherwise.
    let mut by_varied: BTreeMap<Vec<String>, BTreeMap<&str, &Run>> = BTreeMap::new();
    for run in runs {
        let key = varied.iter().map(|p| value_key(&get(run, p))).collect();
        by_varied.entry(key).or_default().insert(run.hash.as_str(), run);
    }
    let mut extra = BTreeSet::new();
    for configs in by_varied.values() {
        if configs.len() < 2 {
            continue;
        }
        let all: Vec<&&Run> = configs.values().collect();
        let paths: BTreeSet<&String> = all.iter().flat_map(|r| r.leaves.keys()).collect();
        for path in paths {
            let first = all[0].leaves.get(path);
            if all.iter().any(|r| r.leaves.get(path) != first) {
                extra.insert(path.clone());
            }
        }
    }
    let extra: Vec<String> = extra.into_iter().collect();
    let key_paths: Vec<String> =
        varied.iter().filter(|p| Some(p.as_str()) != x_path).chain(extra.iter()).cloned().collect();

    // Orders from the sweep's own expansion: series, groups, x values.
    let sweep_leaves: Vec<BTreeMap<String, Value>> = sweep.jobs.iter().map(leaves).collect();
    let sweep_key = |l: &BTreeMap<String, Value>| -> Vec<String> {
        varied
            .iter()
            .filter(|p| Some(p.as_str()) != x_path)
            .map(|p| value_key(l.get(p).unwrap_or(&Value::Null)))
            .collect()
    };
    // Each in the order of first appearance, by its position (a sweep has up to a million jobs:
    // no scans of the lists seen so far).
    let mut series_order: HashMap<Vec<String>, usize> = HashMap::new();
    let mut group_order: HashMap<String, usize> = HashMap::new();
    let mut x_order: HashMap<String, usize> = HashMap::new();
    fn first_seen<K: std::hash::Hash + Eq>(order: &mut HashMap<K, usize>, k: K) {
        let next = order.len();
        order.entry(k).or_insert(next);
    }
    for l in &sweep_leaves {
        first_seen(&mut series_order, sweep_key(l));
        if let Some(g) = l.get("system.group").map(show) {
            first_seen(&mut group_order, g);
        }
        if let Some(p) = x_path {
            first_seen(&mut x_order, value_key(l.get(p).unwrap_or(&Value::Null)));
        }
    }

    // Series key -> x -> configuration hash -> runs.
    type Points<'r> = BTreeMap<String, (Value, BTreeMap<String, Vec<&'r Run>>)>;
    type Series<'r> = BTreeMap<Vec<String>, (Vec<(String, Value)>, Points<'r>)>;
    let mut series: Series<'a> = BTreeMap::new();
    for run in runs {
        let key: Vec<(String, Value)> = key_paths.iter().map(|p| (p.clone(), get(run, p))).collect();
        let id: Vec<String> = key.iter().map(|(_, v)| value_key(v)).collect();
        let x = x_path.map_or(Value::Null, |p| get(run, p));
        let entry = series.entry(id).or_insert_with(|| (key, BTreeMap::new()));
        entry
            .1
            .entry(value_key(&x))
            .or_insert_with(|| (x.clone(), BTreeMap::new()))
            .1
            .entry(run.hash.clone())
            .or_default()
            .push(run);
    }

    let numeric_x = x_path.is_some() && runs.iter().all(|r| x_path.is_some_and(|p| get(r, p).is_number()));
    let mut x_values: Vec<Value> = Vec::new();
    let mut x_seen: HashSet<String> = HashSet::new();
    let mut groups = Vec::new();
    for (id, (key, points)) in series {
        let mut pts = Vec::new();
        for (_, (x, configs)) in points {
            if configs.len() > 1 {
                let hashes: Vec<&str> = configs.keys().map(|h| &h[..12]).collect();
                return Err(format!(
                    "configurations {} land on one point ({}{}); refusing to pool them",
                    hashes.join(", "),
                    describe_key(&key),
                    x_path.map_or(String::new(), |p| format!(", {}={}", short_name(p), show(&x)))
                ));
            }
            if x_seen.insert(value_key(&x)) {
                x_values.push(x.clone());
            }
            let runs = configs.into_values().next().unwrap_or_default();
            pts.push((x, runs));
        }
        let first = pts.first().and_then(|(_, r)| r.first()).map(|r| &r.spec);
        let model = first.map_or(ModelKind::Dae, |s| s.model.kind);
        let group_name = first.and_then(|s| s.group()).unwrap_or("").to_owned();
        let order = series_order.get(&id[..id.len() - extra.len()]).copied().unwrap_or(usize::MAX);
        groups.push((order, id, key, model, group_name, pts));
    }
    groups.sort_by(|a, b| (a.0, &a.1).cmp(&(b.0, &b.1)));

    let x_rank =
        |x: &Value| -> (usize, String) { (x_order.get(&value_key(x)).copied().unwrap_or(usize::MAX), value_key(x)) };
    if numeric_x {
        x_values.sort_by(|a, b| a.as_f64().unwrap_or(0.0).total_cmp(&b.as_f64().unwrap_or(0.0)));
    } else {
        x_values.sort_by_key(|x| x_rank(x));
    }

    // Series so far per (model, group): the next one's variant.
    let mut seen: HashMap<(ModelKind, String), usize> = HashMap::new();
    let mut out = Vec::new();
    for (_, _, key, model, group_name, mut pts) in groups {
        if numeric_x {
            pts.sort_by(|a, b| a.0.as_f64().unwrap_or(0.0).total_cmp(&b.0.as_f64().unwrap_or(0.0)));
        } else {
            pts.sort_by_key(|p| x_rank(&p.0));
        }
        let group_rank = group_order.get(&group_name).copied().unwrap_or(group_order.len());
        let seen_before = seen.entry((model, group_name.clone())).or_insert(0);
        let variant = *seen_before;
        *seen_before += 1;
        let mut label = style::model_name(model).to_owned();
        if !group_name.is_empty() {
            label.push(' ');
            label.push_str(&group_name);
        }
        for (path, value) in &key {
            if path != "model.kind" && path != "system.group" {
                label.push_str(&format!(", {}={}", short_name(path), show(value)));
            }
        }
        out.push(Group { label, style: style::series_style(model, group_rank, variant), points: pts });
    }
    Ok(Grouping { groups: out, extra, x_values })
}

pub(crate) fn describe_key(key: &[(String, Value)]) -> String {
    key.iter().map(|(p, v)| format!("{}={}", short_name(p), show(v))).collect::<Vec<_>>().join(", ")
}

pub(crate) fn describe_run(run: &Run) -> String {
    let mut parts = vec![style::model_name(run.spec.model.kind).to_owned()];
    if let Some(g) = run.spec.group() {
        parts.push(g.to_owned());
    }
    if let Some(t) = run.leaves.get("system.terrain") {
        parts.push(show(t));
    }
    format!("job {}: {}, seed {}", run.job_id, parts.join(", "), run.seed)
}

/// The representative run: the first done eDAE job (lowest job id, the sweep's expansion
/// order), else the first run.
pub(crate) fn representative<'a>(runs: impl Iterator<Item = &'a Run> + Clone) -> Option<&'a Run> {
    runs.clone()
        .filter(|r| r.spec.model.kind == ModelKind::Edae)
        .min_by_key(|r| r.job_id)
        .or_else(|| runs.min_by_key(|r| r.job_id))
}

pub(crate) fn note_extra(grouping: &Grouping<'_>, notes: &mut Vec<String>) {
    if !grouping.extra.is_empty() {
        let names: Vec<&str> = grouping.extra.iter().map(|p| short_name(p)).collect();
        notes.push(format!(
            "runs that agree on every varied setting differ in {}, which the sweep file does not vary: drawn as separate series, never pooled",
            names.join(", ")
        ));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn leaves_are_dotted_paths_without_the_seed() {
        let spec =
            JobSpec::from_json(r#"{"system": {"kind": "linear", "group": "C5", "state_dim": 10}, "seed": 3}"#).unwrap();
        let l = leaves(&spec);
        assert_eq!(l.get("system.group"), Some(&Value::from("C5")));
        assert_eq!(l.get("model.kind"), Some(&Value::from("dae")));
        assert!(l.contains_key("training.epochs"));
        assert!(!l.contains_key("seed"));
    }
}
