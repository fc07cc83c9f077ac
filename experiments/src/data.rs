//! From stored jobs to figure contents: which runs make which point of which series, and
//! what is missing. Pure data, no drawing.

use std::collections::{BTreeMap, BTreeSet};

use dha_proto::sweep::short_name;
use dha_proto::{JobResult, JobSpec, ModelKind, Sweep};
use serde_json::Value;

use crate::db::{Status, StoredSweep};
use crate::style::{self, SeriesStyle};

/// Everything known about a sweep's figures before drawing.
#[derive(Debug)]
pub(crate) struct Plan {
    pub sweep: Option<Sweep>,
    pub figures: Vec<FigureSpec>,
    pub skipped: Option<String>,
    pub notes: Vec<String>,
}

/// One figure's content.
#[derive(Debug)]
pub(crate) struct FigureSpec {
    pub stem: String,
    pub caption: String,
    pub title: String,
    /// Small lines under the title: what the lines and bands are, what is missing.
    pub subtitle: Vec<String>,
    pub body: Body,
}

#[derive(Debug)]
pub(crate) enum Body {
    Lines(LinesChart),
    Bars(BarsChart),
    Energy(EnergyChart),
    Eigen(EigenChart),
}

/// Mean and band of one point over seeds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Stat {
    pub mean: f64,
    pub lo: f64,
    pub hi: f64,
    /// Runs (seeds) behind the point.
    pub n: usize,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Band {
    MinMax,
    Std,
}

impl Band {
    fn describe(self) -> &'static str {
        match self {
            Band::MinMax => "band: min to max over seeds",
            Band::Std => "band: mean +- 1 sample std over seeds",
        }
    }
}

/// Mean, and min-max or +-std band, of the finite values; `None` when there are none.
pub(crate) fn stat(values: &[f64], band: Band) -> Option<Stat> {
    let finite: Vec<f64> = values.iter().copied().filter(|v| v.is_finite()).collect();
    if finite.is_empty() {
        return None;
    }
    let n = finite.len();
    let mean = finite.iter().sum::<f64>() / n as f64;
    let (lo, hi) = match band {
        Band::MinMax => (
            finite.iter().copied().fold(f64::INFINITY, f64::min),
            finite.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        ),
        Band::Std => {
            let var = if n > 1 { finite.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64 } else { 0.0 };
            (mean - var.sqrt(), mean + var.sqrt())
        }
    };
    Some(Stat { mean, lo, hi, n })
}

#[derive(Debug)]
pub(crate) struct SeriesLine {
    pub label: String,
    pub style: SeriesStyle,
    /// (x, stat), x ascending.
    pub points: Vec<(f64, Stat)>,
}

/// Lines with bands: `axis` and `horizon` plots.
#[derive(Debug)]
pub(crate) struct LinesChart {
    pub x_label: String,
    pub y_label: String,
    pub log_x: bool,
    pub log_y: bool,
    /// Categorical x: the names at positions 0, 1, ...
    pub x_categories: Option<Vec<String>>,
    /// Tick marks at the data's x values when they fit (sweep grids).
    pub x_ticks: Vec<f64>,
    /// Draw a marker at every n-th point (1 for sweep grids, more for long curves).
    pub marker_every: usize,
    pub series: Vec<SeriesLine>,
}

/// Grouped bars with error bars: per-observable errors, one row of panels per x value.
#[derive(Debug)]
pub(crate) struct BarsChart {
    /// Row names (values of x), or one unnamed row.
    pub rows: Vec<String>,
    /// Panel columns: (observable, unit).
    pub columns: Vec<(String, Option<&'static str>)>,
    pub series: Vec<(String, SeriesStyle)>,
    /// values[row][column][series].
    pub values: Vec<Vec<Vec<Option<Stat>>>>,
    pub y_label: String,
    pub log_y: bool,
}

#[derive(Debug)]
pub(crate) struct EnergyChart {
    pub dt: f64,
    pub energy: String,
    /// (isotypic subspace, share per frame), stacked in this order.
    pub subspaces: Vec<(String, Vec<f64>)>,
}

#[derive(Debug)]
pub(crate) struct EigenChart {
    pub subspaces: Vec<String>,
    /// (re, im, index into subspaces).
    pub values: Vec<(f64, f64, usize)>,
}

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

/// The scalar settings of a spec by dotted path (`system.group`, `model.kind`, ...), seed
/// left out.
pub(crate) fn leaves(spec: &JobSpec) -> BTreeMap<String, Value> {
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

/// A setting's value for labels: strings bare, numbers as written.
pub(crate) fn show(value: &Value) -> String {
    match value {
        Value::String(s) => s.clone(),
        Value::Null => "-".to_owned(),
        other => other.to_string(),
    }
}

fn file_safe(text: &str) -> String {
    text.chars().map(|c| if c.is_ascii_alphanumeric() || "-_.".contains(c) { c } else { '_' }).collect()
}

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

fn value_key(v: &Value) -> String {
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
    let mut series_order: Vec<Vec<String>> = Vec::new();
    let mut group_order: Vec<String> = Vec::new();
    let mut x_order: Vec<String> = Vec::new();
    for l in &sweep_leaves {
        let k = sweep_key(l);
        if !series_order.contains(&k) {
            series_order.push(k);
        }
        if let Some(g) = l.get("system.group").map(show)
            && !group_order.contains(&g)
        {
            group_order.push(g);
        }
        if let Some(p) = x_path {
            let x = value_key(l.get(p).unwrap_or(&Value::Null));
            if !x_order.contains(&x) {
                x_order.push(x);
            }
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
            if !x_values.contains(&x) {
                x_values.push(x.clone());
            }
            let runs = configs.into_values().next().unwrap_or_default();
            pts.push((x, runs));
        }
        let first = pts.first().and_then(|(_, r)| r.first()).map(|r| &r.spec);
        let model = first.map_or(ModelKind::Dae, |s| s.model.kind);
        let group_name = first.and_then(|s| s.group()).unwrap_or("").to_owned();
        let order = series_order.iter().position(|k| k[..] == id[..id.len() - extra.len()]).unwrap_or(usize::MAX);
        groups.push((order, id, key, model, group_name, pts));
    }
    groups.sort_by(|a, b| (a.0, &a.1).cmp(&(b.0, &b.1)));

    let x_rank = |x: &Value| -> (usize, String) {
        (x_order.iter().position(|k| *k == value_key(x)).unwrap_or(usize::MAX), value_key(x))
    };
    if numeric_x {
        x_values.sort_by(|a, b| a.as_f64().unwrap_or(0.0).total_cmp(&b.as_f64().unwrap_or(0.0)));
    } else {
        x_values.sort_by_key(|x| x_rank(x));
    }

    let mut seen: Vec<(ModelKind, String)> = Vec::new();
    let mut out = Vec::new();
    for (_, _, key, model, group_name, mut pts) in groups {
        if numeric_x {
            pts.sort_by(|a, b| a.0.as_f64().unwrap_or(0.0).total_cmp(&b.0.as_f64().unwrap_or(0.0)));
        } else {
            pts.sort_by_key(|p| x_rank(&p.0));
        }
        let group_rank = group_order.iter().position(|g| *g == group_name).unwrap_or(group_order.len());
        let variant = seen.iter().filter(|(m, g)| *m == model && *g == group_name).count();
        seen.push((model, group_name.clone()));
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

fn describe_key(key: &[(String, Value)]) -> String {
    key.iter().map(|(p, v)| format!("{}={}", short_name(p), show(v))).collect::<Vec<_>>().join(", ")
}

/// What a metric is called on axes: honest about what is measured, with the paper's name.
fn metric_label(metric: &str) -> &'static str {
    match metric {
        "mse" => "test mean squared error (per coordinate)",
        _ => "test state prediction error, mean ||x - x_pred|| (paper: \"MSE\")",
    }
}

fn metric_value(metric: &str, result: &JobResult) -> f64 {
    match metric {
        "mse" => result.mse,
        _ => result.state_pred_loss,
    }
}

fn x_label(path: &str, sweep: &Sweep) -> String {
    let mini_cheetah = sweep.jobs.iter().any(|j| j.system_kind() == "mini_cheetah");
    match path {
        "system.train_ratio" if mini_cheetah => "fraction of the training recording used (train_ratio)".to_owned(),
        "system.train_ratio" => "fraction of the 118 training trajectories used (train_ratio)".to_owned(),
        "system.state_dim" => "state dimension |X|".to_owned(),
        "model.latent_ratio" => "latent ratio |Z| / |X|".to_owned(),
        "system.noise_level" => "noise level (sigma = 0.0025 T x level)".to_owned(),
        other => short_name(other).to_owned(),
    }
}

fn unit(observable: &str) -> Option<&'static str> {
    match observable {
        "joint_pos" => Some("rad"),
        "joint_vel" => Some("rad/s"),
        "base_z" => Some("m"),
        "base_vel" => Some("m/s"),
        "base_ang_vel" => Some("rad/s"),
        _ => None,
    }
}

fn seeds_line(sweep: &Sweep) -> String {
    let seeds: Vec<String> = sweep.seeds.iter().map(u64::to_string).collect();
    format!("seeds {}", seeds.join(", "))
}

fn describe_run(run: &Run) -> String {
    let mut parts = vec![style::model_name(run.spec.model.kind).to_owned()];
    if let Some(g) = run.spec.group() {
        parts.push(g.to_owned());
    }
    if let Some(t) = run.leaves.get("system.terrain") {
        parts.push(show(t));
    }
    format!("job {}: {}, seed {}", run.job_id, parts.join(", "), run.seed)
}

/// Plans the figures of one stored sweep.
pub(crate) fn plan(stored: &StoredSweep) -> Plan {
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

    let mut runs = Vec::new();
    let mut unreadable = Vec::new();
    for job in &stored.jobs {
        if let Status::Other(s) = &job.status {
            notes.push(format!("job {} has an unknown status `{s}`", job.id));
        }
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

    let counts = stored.counts;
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
        "horizon" => horizon_figure(&sweep, &runs, band, &mut notes),
        "observables" => observables_figure(&sweep, &runs, band, &metric, &mut notes),
        _ => axis_figure(&sweep, &runs, band, &metric, &mut notes),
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

fn summarise(items: &[String], max: usize) -> String {
    let mut text = items[..items.len().min(max)].join("; ");
    if items.len() > max {
        text.push_str(&format!("; and {} more", items.len() - max));
    }
    text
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

type MainFigure = Option<(Body, Vec<String>, String)>;

fn note_extra(grouping: &Grouping<'_>, notes: &mut Vec<String>) {
    if !grouping.extra.is_empty() {
        let names: Vec<&str> = grouping.extra.iter().map(|p| short_name(p)).collect();
        notes.push(format!(
            "runs that agree on every varied setting differ in {}, which the sweep file does not vary: drawn as separate series, never pooled",
            names.join(", ")
        ));
    }
}

fn axis_figure(
    sweep: &Sweep,
    runs: &[Run],
    band: Band,
    metric: &str,
    notes: &mut Vec<String>,
) -> Result<MainFigure, String> {
    let x_path = match &sweep.plot.x {
        Some(x) => dha_proto::sweep::axis_path(x),
        None => sweep.varied.last().cloned(),
    };
    let grouping = group(sweep, runs, x_path.as_deref())?;
    note_extra(&grouping, notes);
    let numeric = x_path.is_some() && grouping.x_values.iter().all(Value::is_number);
    let categories = (!numeric).then(|| grouping.x_values.iter().map(show).collect::<Vec<_>>());
    let position = |x: &Value| -> f64 {
        if numeric {
            x.as_f64().unwrap_or(f64::NAN)
        } else {
            grouping.x_values.iter().position(|v| v == x).map_or(f64::NAN, |i| i as f64)
        }
    };
    let mut diverged = Vec::new();
    let mut series = Vec::new();
    for g in &grouping.groups {
        let mut points = Vec::new();
        for (x, runs) in &g.points {
            let values: Vec<f64> = runs.iter().map(|r| metric_value(metric, &r.result)).collect();
            for (r, v) in runs.iter().zip(&values) {
                if !v.is_finite() {
                    diverged.push(describe_run(r));
                }
            }
            if let Some(s) = stat(&values, band) {
                points.push((position(x), s));
            }
        }
        series.push(SeriesLine { label: g.label.clone(), style: g.style, points });
    }
    if !diverged.is_empty() {
        notes.push(format!(
            "{} runs with a non-finite {metric} (diverged) are left out of the means: {}",
            diverged.len(),
            summarise(&diverged, 3)
        ));
    }
    let x_ticks = if numeric { grouping.x_values.iter().filter_map(Value::as_f64).collect() } else { Vec::new() };
    let chart = LinesChart {
        x_label: x_path.as_deref().map_or_else(|| "configuration".to_owned(), |p| x_label(p, sweep)),
        y_label: metric_label(metric).to_owned(),
        log_x: sweep.plot.log_x.unwrap_or(false) && numeric,
        log_y: sweep.plot.log_y.unwrap_or(false),
        x_categories: categories,
        x_ticks,
        marker_every: 1,
        series,
    };
    let subtitle = vec![format!("line: mean over seeds; {}; {}", band.describe(), seeds_line(sweep))];
    let caption = format!(
        "{} against {}, one line per {}; mean over seeds with a {} band.",
        chart.y_label,
        chart.x_label,
        series_name(sweep, x_path.as_deref()),
        match band {
            Band::MinMax => "min-max",
            Band::Std => "+-1 std",
        }
    );
    Ok(Some((Body::Lines(chart), subtitle, caption)))
}

fn series_name(sweep: &Sweep, x_path: Option<&str>) -> String {
    let names: Vec<&str> = sweep.varied.iter().filter(|p| Some(p.as_str()) != x_path).map(|p| short_name(p)).collect();
    if names.is_empty() { "configuration".to_owned() } else { names.join(" x ") }
}

fn horizon_figure(sweep: &Sweep, runs: &[Run], band: Band, notes: &mut Vec<String>) -> Result<MainFigure, String> {
    let grouping = group(sweep, runs, None)?;
    note_extra(&grouping, notes);
    let mut series = Vec::new();
    let mut dts = BTreeSet::new();
    for g in &grouping.groups {
        let runs: Vec<&Run> = g.points.iter().flat_map(|(_, r)| r.iter().copied()).collect();
        let steps = runs.iter().map(|r| r.result.pred_loss_per_step.len()).max().unwrap_or(0);
        let dt = runs.first().map_or(1.0, |r| r.result.dt);
        for r in &runs {
            dts.insert(format!("{}", r.result.dt));
        }
        let mut points = Vec::new();
        for t in 0..steps {
            let values: Vec<f64> = runs.iter().filter_map(|r| r.result.pred_loss_per_step.get(t).copied()).collect();
            if let Some(s) = stat(&values, band) {
                points.push((t as f64 * dt, s));
            }
        }
        series.push(SeriesLine { label: g.label.clone(), style: g.style, points });
    }
    if dts.len() > 1 {
        notes.push(format!(
            "runs report different time steps ({}): each series uses its first run's",
            dts.into_iter().collect::<Vec<_>>().join(", ")
        ));
    }
    let steps = series.iter().map(|s| s.points.len()).max().unwrap_or(0);
    let chart = LinesChart {
        x_label: "prediction time (s)".to_owned(),
        y_label: "test state prediction error at t, mean ||x_t - x_pred(t)||".to_owned(),
        log_x: false,
        log_y: sweep.plot.log_y.unwrap_or(false),
        x_categories: None,
        x_ticks: Vec::new(),
        marker_every: (steps / 8).max(1),
        series,
    };
    let subtitle = vec![format!("line: mean over seeds; {}; {}", band.describe(), seeds_line(sweep))];
    let caption = format!(
        "Test state prediction error against prediction time (step x dt), one line per {}; mean over seeds with a {} band.",
        series_name(sweep, None),
        match band {
            Band::MinMax => "min-max",
            Band::Std => "+-1 std",
        }
    );
    Ok(Some((Body::Lines(chart), subtitle, caption)))
}

fn observables_figure(
    sweep: &Sweep,
    runs: &[Run],
    band: Band,
    metric: &str,
    notes: &mut Vec<String>,
) -> Result<MainFigure, String> {
    let x_path = sweep.plot.x.as_deref().and_then(dha_proto::sweep::axis_path);
    let grouping = group(sweep, runs, x_path.as_deref())?;
    note_extra(&grouping, notes);
    let mut columns: Vec<String> = Vec::new();
    for run in runs {
        for o in &run.result.observables {
            if !columns.contains(&o.name) {
                columns.push(o.name.clone());
            }
        }
    }
    if columns.is_empty() {
        notes.push("no result carries per-observable errors: no observables figure".to_owned());
        return Ok(None);
    }
    let rows: Vec<Value> = if x_path.is_some() { grouping.x_values.clone() } else { vec![Value::Null] };
    let mut values = Vec::new();
    for row in &rows {
        let mut per_column = Vec::new();
        for column in &columns {
            let mut per_series = Vec::new();
            for g in &grouping.groups {
                let runs = g.points.iter().find(|(x, _)| x == row).map(|(_, r)| r);
                let vals: Vec<f64> = runs
                    .into_iter()
                    .flatten()
                    .filter_map(|r| r.result.observables.iter().find(|o| &o.name == column))
                    .map(|o| if metric == "mse" { o.mse } else { o.mean_error })
                    .collect();
                per_series.push(stat(&vals, band));
            }
            per_column.push(per_series);
        }
        values.push(per_column);
    }
    let chart = BarsChart {
        rows: rows
            .iter()
            .map(|r| match x_path.as_deref() {
                Some(p) if !r.is_null() => format!("{} = {}", short_name(p), show(r)),
                _ => String::new(),
            })
            .collect(),
        columns: columns.iter().map(|c| (c.clone(), unit(c))).collect(),
        series: grouping.groups.iter().map(|g| (g.label.clone(), g.style)).collect(),
        values,
        y_label: if metric == "mse" { "mean squared error".to_owned() } else { "mean ||error||".to_owned() },
        log_y: sweep.plot.log_y.unwrap_or(false),
    };
    let subtitle = vec![format!(
        "bar: mean over seeds; whisker: {}; {}; {}",
        match band {
            Band::MinMax => "min to max",
            Band::Std => "+-1 sample std",
        },
        seeds_line(sweep),
        "each panel has its own scale"
    )];
    let caption = format!(
        "Per-observable test errors in original units ({}), one bar per {}{}.",
        chart.y_label,
        series_name(sweep, x_path.as_deref()),
        x_path.as_deref().map_or(String::new(), |p| format!(", one row of panels per {}", short_name(p)))
    );
    Ok(Some((Body::Bars(chart), subtitle, caption)))
}

/// The representative run: the first done eDAE job (lowest job id, the sweep's expansion
/// order), else the first run.
fn representative<'a>(runs: impl Iterator<Item = &'a Run> + Clone) -> Option<&'a Run> {
    runs.clone()
        .filter(|r| r.spec.model.kind == ModelKind::Edae)
        .min_by_key(|r| r.job_id)
        .or_else(|| runs.min_by_key(|r| r.job_id))
}

fn energy_figures(stem: &str, runs: &[Run]) -> Vec<FigureSpec> {
    let mut terrains: Vec<Option<Value>> = Vec::new();
    for r in runs.iter().filter(|r| r.result.energy.is_some()) {
        let t = r.leaves.get("system.terrain").cloned();
        if !terrains.contains(&t) {
            terrains.push(t);
        }
    }
    let mut out = Vec::new();
    for terrain in &terrains {
        let candidates =
            runs.iter().filter(|r| r.result.energy.is_some() && r.leaves.get("system.terrain") == terrain.as_ref());
        let Some(run) = representative(candidates) else {
            continue;
        };
        let Some(energy) = &run.result.energy else {
            continue;
        };
        let name = match terrain {
            Some(t) if terrains.len() > 1 => format!("{stem}_energy_{}", file_safe(&show(t))),
            _ => format!("{stem}_energy"),
        };
        let frames = energy.subspaces.iter().map(|s| s.share.len()).max().unwrap_or(0);
        let mut subtitle = vec![format!(
            "{}; {} frames of {} s; shares stacked, they sum to 1",
            describe_run(run),
            frames,
            seconds(energy.dt)
        )];
        let worst = (0..frames)
            .map(|t| {
                let sum: f64 = energy.subspaces.iter().map(|s| s.share.get(t).copied().unwrap_or(f64::NAN)).sum();
                (sum - 1.0).abs()
            })
            .fold(0.0_f64, |a, b| if b.is_nan() { f64::INFINITY } else { a.max(b) });
        if worst > 1e-6 {
            subtitle
                .push(format!("warning: the stored shares do not sum to 1 (off by up to {worst:.3}); drawn as stored"));
        }
        out.push(FigureSpec {
            stem: name,
            caption: format!(
                "Share of {} per isotypic subspace over the test trajectory (paper Fig. 1c), from {}.",
                energy.energy,
                describe_run(run)
            ),
            title: format!("{} per isotypic subspace", capitalise(&energy.energy)),
            subtitle,
            body: Body::Energy(EnergyChart {
                dt: energy.dt,
                energy: energy.energy.clone(),
                subspaces: energy.subspaces.iter().map(|s| (s.isotypic.clone(), s.share.clone())).collect(),
            }),
        });
    }
    out
}

fn capitalise(text: &str) -> String {
    let mut chars = text.chars();
    match chars.next() {
        Some(c) => c.to_uppercase().chain(chars).collect(),
        None => String::new(),
    }
}

fn eigen_figure(stem: &str, runs: &[Run]) -> Option<FigureSpec> {
    let run = runs
        .iter()
        .filter(|r| r.spec.model.kind == ModelKind::Edae && !r.result.eigenvalues.is_empty())
        .min_by_key(|r| r.job_id)?;
    let mut subspaces: Vec<String> = Vec::new();
    let mut values = Vec::new();
    let mut dropped = 0;
    for e in &run.result.eigenvalues {
        if !(e.re.is_finite() && e.im.is_finite()) {
            dropped += 1;
            continue;
        }
        let i = match subspaces.iter().position(|s| *s == e.isotypic) {
            Some(i) => i,
            None => {
                subspaces.push(e.isotypic.clone());
                subspaces.len() - 1
            }
        };
        values.push((e.re, e.im, i));
    }
    let mut subtitle = vec![format!(
        "{}; {} eigenvalues of K (discrete time, dt = {} s); unit circle drawn",
        describe_run(run),
        values.len(),
        seconds(run.result.dt)
    )];
    if dropped > 0 {
        subtitle.push(format!("{dropped} non-finite eigenvalues left out"));
    }
    Some(FigureSpec {
        stem: format!("{stem}_eigenvalues"),
        caption: format!(
            "Koopman eigenvalues of a trained eDAE in the complex plane, coloured by isotypic subspace (paper Fig. 3e), from {}.",
            describe_run(run)
        ),
        title: "Koopman eigenvalues per isotypic subspace".to_owned(),
        subtitle,
        body: Body::Eigen(EigenChart { subspaces, values }),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bands_are_min_max_or_sample_std_of_finite_values() {
        let v = [1.0, 2.0, f64::NAN, 3.0, 6.0];
        let mm = stat(&v, Band::MinMax).unwrap();
        assert_eq!((mm.mean, mm.lo, mm.hi, mm.n), (3.0, 1.0, 6.0, 4));
        let sd = stat(&v, Band::Std).unwrap();
        let std = (14.0_f64 / 3.0).sqrt();
        assert!((sd.lo - (3.0 - std)).abs() < 1e-12 && (sd.hi - (3.0 + std)).abs() < 1e-12);
        let one = stat(&[0.5], Band::Std).unwrap();
        assert_eq!((one.lo, one.hi), (0.5, 0.5));
        assert!(stat(&[f64::NAN, f64::INFINITY], Band::MinMax).is_none());
    }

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

/// A time step for a caption: four significant digits (`0.05527`, `0.003`, `12.5`).
fn seconds(dt: f64) -> String {
    if !dt.is_finite() || dt <= 0.0 {
        return format!("{dt}");
    }
    let digits = (3 - dt.log10().floor() as i32).max(0) as usize;
    let s = format!("{dt:.digits$}");
    if s.contains('.') { s.trim_end_matches('0').trim_end_matches('.').to_owned() } else { s }
}

#[cfg(test)]
mod caption_tests {
    #[test]
    fn time_steps_are_printed_with_four_significant_digits() {
        assert_eq!(super::seconds(0.055265203006453_98), "0.05527");
        assert_eq!(super::seconds(0.003), "0.003");
        assert_eq!(super::seconds(12.5), "12.5");
        assert_eq!(super::seconds(1.0), "1");
        assert_eq!(super::seconds(1234.0), "1234");
    }
}
