//! Sweep files: a base job, axes whose Cartesian product (times seeds) is the job set, and
//! optional cases that each add their own settings on top.
//!
//! ```toml
//! name = "fig2a_sample_efficiency"
//! seeds = [0, 1, 2, 3]
//!
//! [base]
//! system = { kind = "linear", state_dim = 50, noise_level = 2 }
//! model = { latent_ratio = 3 }
//!
//! [axes]
//! group = ["C5", "C10"]
//! model = ["dae", "edae"]
//! train_ratio = [0.05, 0.1, 0.25, 0.5, 1.0]
//!
//! [plot]
//! x = "train_ratio"
//! log_y = true
//! ```
//!
//! Axis and case keys are a short name (`group`, `model`, `train_ratio`, ..., see
//! [`axis_path`]) or a dotted path into the job (`system.group`, `model.kind`, `training.lr`).
//! With `[[cases]]`, the job set is cases x axes x seeds; each case is a table of such keys with
//! one value each. Every error names the file, the line and the key.

use std::collections::{BTreeMap, BTreeSet};
use std::ops::Range;

use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};
use toml::Spanned;
use toml::de::{DeTable, DeValue};

use crate::job::{JobDraft, JobSpec, SpecError};
use crate::params::SqlType;
use crate::search::{Dimension, PRUNE_METRICS, Prune, PruneKind, Sampler, Search, SearchPlan, Space, TrialOf};

/// A parsed and expanded sweep.
#[derive(Debug, Clone, PartialEq)]
pub struct Sweep {
    pub name: String,
    pub description: Option<String>,
    /// Attempts a job gets (first run plus re-queues after lost workers) before it is failed.
    pub max_attempts: u32,
    pub seeds: Vec<u64>,
    /// Job paths the sweep varies (`system.group`, `model.kind`, ...), in file order of first
    /// appearance, axes first, then case keys.
    pub varied: Vec<String>,
    pub plot: PlotSpec,
    /// Every job, in expansion order: cases, then axes (last axis fastest), then seeds (then
    /// the trials of a search).
    pub jobs: Vec<JobSpec>,
    /// A model search (`[search]`, `[prune]`): each job's bracket and trial, and the rule.
    pub search: Option<SearchPlan>,
}

/// How `dha figures` draws the sweep. Every field is optional.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlotSpec {
    /// What to draw: `axis` (the metric against the axis `x`, default), `horizon` (error
    /// against prediction time, paper Fig. 3b) or `observables` (per-observable errors in
    /// original units, Fig. 3d).
    pub kind: Option<String>,
    /// Axis (short name or path) on the x axis of an `axis` plot.
    pub x: Option<String>,
    /// `state_pred_loss` (the paper's metric, default) or `mse`.
    pub metric: Option<String>,
    pub log_x: Option<bool>,
    pub log_y: Option<bool>,
    /// Band around the mean over seeds: `minmax` (Fig. 2) or `std` (Fig. 3).
    pub band: Option<String>,
    pub title: Option<String>,
}

/// The kinds of [`PlotSpec::kind`].
pub const PLOT_KINDS: [&str; 3] = ["axis", "horizon", "observables"];

/// An error in a sweep file, located.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{file}:{line}:{column}: {key}: {message}")]
pub struct SweepError {
    pub file: String,
    /// 1-based.
    pub line: usize,
    /// 1-based, in characters.
    pub column: usize,
    /// The key at fault (`axes.group`, `base.system.noise_level`, ...).
    pub key: String,
    pub message: String,
}

/// Default attempts per job.
pub const DEFAULT_MAX_ATTEMPTS: u32 = 3;
/// A sweep may not expand to more jobs than this.
pub const MAX_JOBS: usize = 1_000_000;

const TOP_KEYS: [&str; 10] =
    ["name", "description", "seeds", "max_attempts", "base", "axes", "cases", "search", "prune", "plot"];
/// The job path a short axis name stands for (`group` -> `system.group`, `model` ->
/// `model.kind`, `lr` -> `training.lr`); dotted paths map to themselves when they exist. The
/// names are those of [`crate::params::PARAMS`].
pub fn axis_path(key: &str) -> Option<String> {
    crate::params::lookup(key).map(crate::params::Param::path)
}

/// The short name of a job path, for tables and legends (`model.kind` -> `model`).
pub fn short_name(path: &str) -> &str {
    if path == "model.kind" {
        return "model";
    }
    if path == "system.kind" {
        return "system";
    }
    path.split_once('.').map_or(path, |(_, field)| field)
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSweep {
    name: String,
    description: Option<String>,
    seeds: Vec<u64>,
    max_attempts: Option<u32>,
    #[serde(default)]
    base: toml::Table,
    #[serde(default)]
    axes: toml::Table,
    #[serde(default)]
    cases: Vec<toml::Table>,
    search: Option<toml::Table>,
    prune: Option<toml::Table>,
    #[serde(default)]
    plot: PlotSpec,
}

/// Where each key of the file is: dotted key path -> byte span of the key.
struct Spans {
    source_len: usize,
    keys: BTreeMap<String, Range<usize>>,
}

impl Spans {
    fn collect(root: &DeTable<'_>) -> Spans {
        fn walk(prefix: &str, table: &DeTable<'_>, out: &mut BTreeMap<String, Range<usize>>) {
            for (key, value) in table {
                let path =
                    if prefix.is_empty() { key.get_ref().to_string() } else { format!("{prefix}.{}", key.get_ref()) };
                out.insert(path.clone(), key.span());
                match value.get_ref() {
                    DeValue::Table(t) => walk(&path, t, out),
                    DeValue::Array(items) => {
                        for (i, item) in items.iter().enumerate() {
                            let item_path = format!("{path}[{i}]");
                            out.insert(item_path.clone(), item.span());
                            if let DeValue::Table(t) = item.get_ref() {
                                walk(&item_path, t, out);
                            }
                        }
                    }
                    _ => {}
                }
            }
        }
        let mut keys = BTreeMap::new();
        walk("", root, &mut keys);
        Spans { source_len: 0, keys }
    }

    fn get(&self, path: &str) -> Range<usize> {
        self.keys.get(path).cloned().unwrap_or(0..self.source_len.min(1))
    }
}

struct Locator<'a> {
    file: &'a str,
    source: &'a str,
    spans: Spans,
}

impl Locator<'_> {
    fn error(&self, key: &str, message: impl Into<String>) -> SweepError {
        self.at(self.spans.get(key), key, message)
    }

    fn at(&self, span: Range<usize>, key: &str, message: impl Into<String>) -> SweepError {
        let offset = span.start.min(self.source.len());
        let before = &self.source[..offset];
        let line = before.matches('\n').count() + 1;
        let column = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
        SweepError { file: self.file.to_owned(), line, column, key: key.to_owned(), message: message.into() }
    }
}

/// One setting of a job path, and the file key it came from.
#[derive(Clone)]
struct Setting {
    path: String,
    value: Value,
    origin: String,
}

impl Sweep {
    /// Parses and expands a sweep file. `file` names it in errors.
    pub fn parse(file: &str, source: &str) -> Result<Sweep, SweepError> {
        let toml_error = |e: toml::de::Error| {
            let locator = Locator { file, source, spans: Spans { source_len: source.len(), keys: BTreeMap::new() } };
            let span = e.span().unwrap_or(0..0);
            let key = key_near(source, span.start);
            locator.at(span, &key, e.message().trim().to_owned())
        };
        let doc: Spanned<DeTable<'_>> = DeTable::parse(source).map_err(toml_error)?;
        let mut spans = Spans::collect(doc.get_ref());
        spans.source_len = source.len();
        let loc = Locator { file, source, spans };

        for key in doc.get_ref().keys() {
            if !TOP_KEYS.contains(&key.get_ref().as_ref()) {
                return Err(loc.error(key.get_ref(), format!("unknown key; expected one of {}", TOP_KEYS.join(", "))));
            }
        }
        let raw: RawSweep = toml::from_str(source).map_err(toml_error)?;

        if raw.name.is_empty() || !raw.name.bytes().all(|b| b.is_ascii_alphanumeric() || b"-_.".contains(&b)) {
            return Err(loc.error("name", "use letters, digits, `-`, `_` and `.` only"));
        }
        if raw.seeds.is_empty() {
            return Err(loc.error("seeds", "list at least one seed"));
        }
        let unique: BTreeSet<_> = raw.seeds.iter().collect();
        if unique.len() != raw.seeds.len() {
            return Err(loc.error("seeds", "a seed is listed twice"));
        }
        let max_attempts = raw.max_attempts.unwrap_or(DEFAULT_MAX_ATTEMPTS);
        if max_attempts == 0 {
            return Err(loc.error("max_attempts", "must be at least 1"));
        }

        let base = base_settings(&raw.base, &loc)?;
        let mut varied = Vec::new();
        let mut axes: Vec<Vec<Setting>> = Vec::new();
        for (key, values) in &raw.axes {
            let origin = format!("axes.{key}");
            let path = axis_path(key).ok_or_else(|| {
                loc.error(&origin, "unknown axis; use a job field such as group, model, train_ratio, state_dim, noise_level, latent_ratio, or a path like training.lr")
            })?;
            let values = values
                .as_array()
                .ok_or_else(|| loc.error(&origin, "an axis is a list of values, e.g. [\"C5\", \"C10\"]"))?;
            if values.is_empty() {
                return Err(loc.error(&origin, "an axis needs at least one value"));
            }
            // By their JSON text (equal values, equal text): an axis may list a million values.
            let mut seen = BTreeSet::new();
            let mut settings = Vec::new();
            for value in values {
                let json = scalar_json(value).ok_or_else(|| {
                    loc.error(&origin, "axis values are strings, numbers, booleans or flat lists of these")
                })?;
                if !seen.insert(json.to_string()) {
                    return Err(loc.error(&origin, format!("the value {json} is listed twice")));
                }
                settings.push(Setting { path: path.clone(), value: json, origin: origin.clone() });
            }
            if varied.contains(&path) {
                return Err(loc.error(&origin, format!("`{path}` is set by another axis too")));
            }
            varied.push(path);
            axes.push(settings);
        }
        let mut cases: Vec<Vec<Setting>> = Vec::new();
        for (i, case) in raw.cases.iter().enumerate() {
            let mut settings = Vec::new();
            for (key, value) in case {
                let origin = format!("cases[{i}].{key}");
                let path = axis_path(key).ok_or_else(|| {
                    loc.error(
                        &origin,
                        "unknown key; use a job field such as group or model, or a path like training.lr",
                    )
                })?;
                if axes.iter().any(|a| a[0].path == path) {
                    return Err(loc.error(&origin, format!("`{path}` is an axis already")));
                }
                let json = scalar_json(value).ok_or_else(|| {
                    loc.error(&origin, "case values are strings, numbers, booleans or flat lists of these")
                })?;
                if !varied.contains(&path) {
                    varied.push(path.clone());
                }
                settings.push(Setting { path, value: json, origin });
            }
            cases.push(settings);
        }
        if cases.is_empty() {
            cases.push(Vec::new());
        }
        let combos = axes
            .iter()
            .try_fold(cases.len() * raw.seeds.len(), |n, a| n.checked_mul(a.len()).filter(|&n| n <= MAX_JOBS));
        if combos.is_none() {
            return Err(loc.error("axes", format!("the sweep expands to more than {MAX_JOBS} jobs")));
        }

        let search = match &raw.search {
            Some(table) => Some(parse_search(table, &loc, &varied)?),
            None => None,
        };
        let prune = match (&raw.prune, &search) {
            (Some(table), Some(_)) => Some(parse_prune(table, &loc)?),
            (Some(_), None) => {
                return Err(loc.error(
                    "prune",
                    "[prune] stops the trials of a [search]: add a [search] section with the settings to draw",
                ));
            }
            (None, _) => None,
        };
        let trials: Vec<Vec<Setting>> = match &search {
            None => vec![Vec::new()],
            Some(s) => s
                .draw()
                .into_iter()
                .map(|values| {
                    s.dimensions
                        .iter()
                        .zip(values)
                        .map(|(d, value)| Setting { path: d.path.clone(), value, origin: format!("search.{}", d.key) })
                        .collect()
                })
                .collect(),
        };
        if let Some(s) = &search {
            for d in &s.dimensions {
                if !varied.contains(&d.path) {
                    varied.push(d.path.clone());
                }
            }
            if combos.and_then(|n| n.checked_mul(trials.len())).is_none_or(|n| n > MAX_JOBS) {
                return Err(loc.error("search.trials", format!("the sweep expands to more than {MAX_JOBS} jobs")));
            }
        }

        let mut jobs = Vec::new();
        let mut of_job = Vec::new();
        let mut seen = BTreeSet::new();
        let mut bracket = 0u32;
        let points: usize = axes.iter().map(Vec::len).product();
        for case in &cases {
            for point in 0..points {
                let mut settings = base.clone();
                settings.extend(case.iter().cloned());
                // Mixed-radix digits of `point`, last axis fastest.
                let mut rest = point;
                let mut chosen = Vec::with_capacity(axes.len());
                for axis in axes.iter().rev() {
                    chosen.push(axis[rest % axis.len()].clone());
                    rest /= axis.len();
                }
                settings.extend(chosen.into_iter().rev());
                if search.is_none() {
                    let template = build_job(&settings, &loc)?;
                    for &seed in &raw.seeds {
                        let mut job = template.clone();
                        job.seed = seed;
                        if seen.insert((job.config_hash(), seed)) {
                            jobs.push(job);
                        }
                    }
                    continue;
                }
                // A search: each seed of each point is a bracket of its own, whose trials compete.
                let templates = trials
                    .iter()
                    .map(|trial| {
                        let mut s = settings.clone();
                        s.extend(trial.iter().cloned());
                        build_job(&s, &loc)
                    })
                    .collect::<Result<Vec<_>, _>>()?;
                for &seed in &raw.seeds {
                    for (t, template) in templates.iter().enumerate() {
                        let mut job = template.clone();
                        job.seed = seed;
                        // A trial drawn twice (a small discrete space) runs once.
                        if seen.insert((job.config_hash(), seed)) {
                            jobs.push(job);
                            of_job.push(TrialOf { bracket, trial: t as u32 });
                        }
                    }
                    bracket += 1;
                }
            }
        }

        if let Some(kind) = &raw.plot.kind
            && !PLOT_KINDS.contains(&kind.as_str())
        {
            return Err(loc.error("plot.kind", format!("expected one of {}", PLOT_KINDS.join(", "))));
        }
        if let Some(x) = &raw.plot.x
            && !axis_path(x).is_some_and(|p| varied.contains(&p))
        {
            return Err(loc.error("plot.x", format!("`{x}` is not an axis of this sweep")));
        }
        if let Some(metric) = &raw.plot.metric
            && !["state_pred_loss", "mse"].contains(&metric.as_str())
        {
            return Err(loc.error("plot.metric", "expected `state_pred_loss` or `mse`"));
        }
        if let Some(band) = &raw.plot.band
            && !["minmax", "std"].contains(&band.as_str())
        {
            return Err(loc.error("plot.band", "expected `minmax` or `std`"));
        }

        Ok(Sweep {
            name: raw.name,
            description: raw.description,
            max_attempts,
            seeds: raw.seeds,
            varied,
            plot: raw.plot,
            jobs,
            search: search.map(|search| SearchPlan { search, prune, of_job }),
        })
    }
}

const SEARCH_KEYS: [&str; 3] = ["trials", "sampler", "seed"];

/// Reads `[search]`: its trials, sampler and seed, and every other key a job setting with its
/// space. `fixed` are the paths axes and cases set already.
fn parse_search(table: &toml::Table, loc: &Locator<'_>, fixed: &[String]) -> Result<Search, SweepError> {
    let int = |key: &str, v: &toml::Value| -> Result<i64, SweepError> {
        v.as_integer().ok_or_else(|| loc.error(&format!("search.{key}"), "expected a whole number"))
    };
    let trials = match table.get("trials") {
        Some(v) => int("trials", v)?,
        None => return Err(loc.error("search", "set `trials`, the number of configurations to draw")),
    };
    if !(1..=i64::from(crate::search::MAX_TRIALS)).contains(&trials) {
        return Err(loc.error("search.trials", format!("must be in 1..={}", crate::search::MAX_TRIALS)));
    }
    let sampler = match table.get("sampler").map(|v| v.as_str()) {
        None | Some(Some("sobol")) => Sampler::Sobol,
        Some(Some("random")) => Sampler::Random,
        Some(_) => return Err(loc.error("search.sampler", "expected \"sobol\" or \"random\"")),
    };
    let seed = match table.get("seed") {
        Some(v) => u64::try_from(int("seed", v)?).map_err(|_| loc.error("search.seed", "must not be negative"))?,
        None => 0,
    };
    let mut dimensions = Vec::new();
    for (key, value) in table {
        if SEARCH_KEYS.contains(&key.as_str()) {
            continue;
        }
        let origin = format!("search.{key}");
        let param = crate::params::lookup(key).ok_or_else(|| {
            loc.error(&origin, "unknown key; use trials, sampler, seed or a job field such as lr, hidden, latent_ratio, batch_size, noise_level")
        })?;
        let path = param.path();
        if fixed.contains(&path) {
            return Err(
                loc.error(&origin, format!("`{path}` is an axis or case key already: search it or list it, not both"))
            );
        }
        if dimensions.iter().any(|d: &Dimension| d.path == path) {
            return Err(loc.error(&origin, format!("`{path}` is searched twice")));
        }
        let space = parse_space(value, param.sql, &origin, loc)?;
        dimensions.push(Dimension { key: key.clone(), path, space, whole: param.sql == SqlType::Integer });
    }
    if dimensions.is_empty() {
        return Err(
            loc.error("search", "name at least one setting to search, e.g. lr = { log_uniform = [1e-4, 1e-2] }")
        );
    }
    if dimensions.len() > crate::search::MAX_DIMENSIONS {
        return Err(loc.error("search", format!("at most {} settings may be searched", crate::search::MAX_DIMENSIONS)));
    }
    Ok(Search { trials: trials as u32, sampler, seed, dimensions })
}

/// One searched setting's space: `{ log_uniform = [lo, hi] }`, `{ uniform = [lo, hi] }`, `{ int =
/// [lo, hi] }` or `{ choice = [...] }`.
fn parse_space(value: &toml::Value, sql: SqlType, origin: &str, loc: &Locator<'_>) -> Result<Space, SweepError> {
    const FORMS: &str = "expected one of { log_uniform = [lo, hi] }, { uniform = [lo, hi] }, { int = [lo, hi] }, { choice = [a, b, ...] }";
    let table = value.as_table().filter(|t| t.len() == 1).ok_or_else(|| loc.error(origin, FORMS))?;
    let (form, args) = table.iter().next().expect("one entry");
    let items = args.as_array().ok_or_else(|| loc.error(origin, format!("`{form}` takes a list")))?;
    let pair = |what: &str| -> Result<(f64, f64), SweepError> {
        let nums: Option<Vec<f64>> =
            items.iter().map(|v| v.as_float().or_else(|| v.as_integer().map(|i| i as f64))).collect();
        match nums.as_deref() {
            Some([lo, hi]) if lo < hi && lo.is_finite() && hi.is_finite() => Ok((*lo, *hi)),
            Some([_, _]) => Err(loc.error(origin, format!("`{what}` needs lo < hi"))),
            _ => Err(loc.error(origin, format!("`{what}` takes two numbers, [lo, hi]"))),
        }
    };
    let numeric = |form: &str| {
        if sql == SqlType::Text {
            Err(loc
                .error(origin, format!("`{form}` draws numbers, and this field is not one: use {{ choice = [...] }}")))
        } else {
            Ok(())
        }
    };
    match form.as_str() {
        "log_uniform" => {
            numeric(form)?;
            let (lo, hi) = pair(form)?;
            if lo <= 0.0 {
                return Err(loc.error(origin, "`log_uniform` needs 0 < lo"));
            }
            Ok(Space::LogUniform { lo, hi })
        }
        "uniform" => {
            numeric(form)?;
            let (lo, hi) = pair(form)?;
            Ok(Space::Uniform { lo, hi })
        }
        "int" => {
            numeric(form)?;
            match items.iter().map(toml::Value::as_integer).collect::<Option<Vec<_>>>().as_deref() {
                Some([lo, hi]) if lo <= hi => Ok(Space::Int { lo: *lo, hi: *hi }),
                Some([_, _]) => Err(loc.error(origin, "`int` needs lo <= hi")),
                _ => Err(loc.error(origin, "`int` takes two whole numbers, [lo, hi]")),
            }
        }
        "choice" => {
            if items.is_empty() {
                return Err(loc.error(origin, "`choice` needs at least one value"));
            }
            let values = items
                .iter()
                .map(|v| scalar_json(v).ok_or_else(|| loc.error(origin, "choices are strings, numbers or booleans")))
                .collect::<Result<Vec<_>, _>>()?;
            Ok(Space::Choice(values))
        }
        other => Err(loc.error(origin, format!("unknown space `{other}`; {FORMS}"))),
    }
}

const PRUNE_KEYS: [&str; 6] = ["kind", "metric", "grace", "reduction", "interval", "startup"];

/// Reads `[prune]`.
fn parse_prune(table: &toml::Table, loc: &Locator<'_>) -> Result<Prune, SweepError> {
    for key in table.keys() {
        if !PRUNE_KEYS.contains(&key.as_str()) {
            return Err(
                loc.error(&format!("prune.{key}"), format!("unknown key; expected one of {}", PRUNE_KEYS.join(", ")))
            );
        }
    }
    let kind = match table.get("kind").map(|v| v.as_str()) {
        Some(Some("asha")) => PruneKind::Asha,
        Some(Some("median")) => PruneKind::Median,
        None => return Err(loc.error("prune", "set `kind`: \"asha\" or \"median\"")),
        Some(_) => return Err(loc.error("prune.kind", "expected \"asha\" or \"median\"")),
    };
    let metric = match table.get("metric") {
        None => "val_loss".to_owned(),
        Some(v) => match v.as_str() {
            Some(m) if PRUNE_METRICS.contains(&m) => m.to_owned(),
            _ => {
                return Err(loc.error(
                    "prune.metric",
                    format!("expected a validation metric the workers stream: {}", PRUNE_METRICS.join(", ")),
                ));
            }
        },
    };
    let count = |key: &str, default: u32, least: u32| -> Result<u32, SweepError> {
        match table.get(key) {
            None => Ok(default),
            Some(v) => v.as_integer().and_then(|i| u32::try_from(i).ok()).filter(|&i| i >= least).ok_or_else(|| {
                loc.error(&format!("prune.{key}"), format!("expected a whole number of at least {least}"))
            }),
        }
    };
    let grace = count("grace", 5, 1)?;
    let reduction = count("reduction", 3, 2)?;
    if kind == PruneKind::Median && table.contains_key("reduction") {
        return Err(loc.error("prune.reduction", "the median rule keeps the better half: `reduction` is asha's"));
    }
    if kind == PruneKind::Asha && table.contains_key("interval") {
        return Err(
            loc.error("prune.interval", "asha's rungs are grace * reduction^k: `interval` is the median rule's")
        );
    }
    let interval = count("interval", grace, 1)?;
    let startup = count("startup", 0, 0)?;
    Ok(Prune { kind, metric, grace, reduction, interval, startup })
}

/// Flattens `[base]` into settings, rejecting unknown keys where they are written.
fn base_settings(base: &toml::Table, loc: &Locator<'_>) -> Result<Vec<Setting>, SweepError> {
    let mut out = Vec::new();
    for (section, value) in base {
        let origin = format!("base.{section}");
        let known: Vec<&str> = match section.as_str() {
            "system" | "model" | "training" => {
                crate::params::fields(crate::params::Section::parse(section).expect("a section name")).collect()
            }
            "seed" => {
                return Err(loc.error(&origin, "seeds are set by the top-level `seeds` list"));
            }
            _ => {
                return Err(loc.error(&origin, "unknown section; expected system, model or training"));
            }
        };
        let table =
            value.as_table().ok_or_else(|| loc.error(&origin, "expected a table, e.g. { kind = \"linear\" }"))?;
        for (field, value) in table {
            let origin = format!("{origin}.{field}");
            if !known.contains(&field.as_str()) {
                return Err(loc.error(&origin, format!("unknown key; expected one of {}", known.join(", "))));
            }
            let json = scalar_json(value)
                .ok_or_else(|| loc.error(&origin, "expected a string, number, boolean or a list of these"))?;
            out.push(Setting { path: format!("{section}.{field}"), value: json, origin });
        }
    }
    Ok(out)
}

/// A setting's value: a string, number or boolean, or a flat list of these (such as
/// `train_trajectories = [45, 95, 56]`).
fn scalar_json(value: &toml::Value) -> Option<Value> {
    match value {
        toml::Value::Array(items) => items
            .iter()
            .map(|v| if v.is_array() { None } else { scalar_json(v) })
            .collect::<Option<Vec<_>>>()
            .map(Value::Array),
        toml::Value::String(s) => Some(Value::String(s.clone())),
        toml::Value::Integer(i) => Some(Value::from(*i)),
        toml::Value::Float(f) => serde_json::Number::from_f64(*f).map(Value::Number),
        toml::Value::Boolean(b) => Some(Value::Bool(*b)),
        _ => None,
    }
}

/// Assembles one job from its settings (later settings win) and resolves it; an error points
/// at the key that set the offending field.
fn build_job(settings: &[Setting], loc: &Locator<'_>) -> Result<JobSpec, SweepError> {
    let mut root = Map::new();
    for s in settings {
        let (section, field) = s.path.split_once('.').expect("paths are section.field");
        let entry = root.entry(section.to_owned()).or_insert_with(|| Value::Object(Map::new()));
        if let Value::Object(map) = entry {
            map.insert(field.to_owned(), s.value.clone());
        }
    }
    let origin_of = |path: &str| settings.iter().rev().find(|s| s.path == path).map(|s| s.origin.clone());
    let locate = |e: SpecError| {
        let key = origin_of(&e.field)
            .or_else(|| {
                // serde names the object for unknown fields: find the field in the message.
                let field = e.message.split('`').nth(1)?;
                origin_of(&format!("{}.{field}", e.field))
            })
            .or_else(|| {
                let section = e.field.split('.').next().unwrap_or("");
                settings.iter().find(|s| s.path.starts_with(section)).map(|s| s.origin.clone())
            })
            .unwrap_or_else(|| "base".to_owned());
        let value = settings
            .iter()
            .rev()
            .find(|s| s.origin == key)
            .map(|s| format!(" (value {})", s.value))
            .unwrap_or_default();
        loc.error(&key, format!("{}: {}{value}", e.field, e.message))
    };
    let text = Value::Object(root).to_string();
    let draft = JobDraft::from_json(&text).map_err(locate)?;
    draft.resolve().map_err(locate)
}

/// The key a TOML parse error is near, for messages: the text before `=` on its line.
fn key_near(source: &str, offset: usize) -> String {
    let offset = offset.min(source.len());
    let start = source[..offset].rfind('\n').map_or(0, |i| i + 1);
    let line = source[start..].lines().next().unwrap_or("");
    let key = line.split('=').next().unwrap_or("").trim();
    if key.is_empty() || key.len() > 64 { "(document)".to_owned() } else { key.to_owned() }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::job::{ModelKind, SystemSpec};

    const FIG2A: &str = r#"
name = "fig2a"
seeds = [0, 1, 2, 3]

[base]
system = { kind = "linear", state_dim = 50 }
model = { latent_ratio = 3 }

[axes]
group = ["C5", "C10"]
model = ["dae", "edae"]
train_ratio = [0.05, 0.1, 1.0]
"#;

    #[test]
    fn expands_the_cartesian_product() {
        let sweep = Sweep::parse("fig2a.toml", FIG2A).unwrap();
        assert_eq!(sweep.jobs.len(), 2 * 2 * 3 * 4);
        assert_eq!(sweep.varied, ["system.group", "model.kind", "system.train_ratio"]);
        let edae_c10 =
            sweep.jobs.iter().filter(|j| j.model.kind == ModelKind::Edae && j.group() == Some("C10")).count();
        assert_eq!(edae_c10, 12);
        assert!(
            sweep.jobs.iter().all(|j| j.model.latent_weight == if j.model.kind == ModelKind::Edae { 0.1 } else { 1.0 })
        );
        let hashes: BTreeSet<_> = sweep.jobs.iter().map(|j| (j.config_hash(), j.seed)).collect();
        assert_eq!(hashes.len(), sweep.jobs.len());
    }

    #[test]
    fn cases_combine_with_axes() {
        let src = r#"
name = "fig3a"
seeds = [1, 2]
[base]
system = { kind = "mini_cheetah", terrain = "flat" }
[axes]
train_ratio = [0.5, 1.0]
[[cases]]
model = "dae"
group = "K4xC2"
[[cases]]
model = "edae"
group = "K4"
"#;
        let sweep = Sweep::parse("f.toml", src).unwrap();
        assert_eq!(sweep.jobs.len(), 2 * 2 * 2);
        assert!(sweep.jobs.iter().any(|j| j.model.kind == ModelKind::Edae
            && matches!(&j.system, SystemSpec::MiniCheetah { group, .. } if group == "K4")));
        assert!(!sweep.jobs.iter().any(|j| j.model.kind == ModelKind::Dae && j.group() == Some("K4")));
    }

    fn err(src: &str) -> SweepError {
        Sweep::parse("bad.toml", src).unwrap_err()
    }

    #[test]
    fn errors_name_file_line_and_key() {
        let e = err(&FIG2A.replace("state_dim = 50", "state_dim = 50, nosie_level = 2"));
        assert_eq!((e.file.as_str(), e.line, e.key.as_str()), ("bad.toml", 6, "base.system.nosie_level"));
        let e = err(&FIG2A.replace("\"C10\"]", "\"Q8\"]"));
        assert_eq!((e.line, e.key.as_str()), (10, "axes.group"));
        assert!(e.message.contains("Q8"), "{e}");
        let e = err(&FIG2A.replace("train_ratio = [", "train_ration = ["));
        assert_eq!((e.line, e.key.as_str()), (12, "axes.train_ration"));
        let e = err(&FIG2A.replace("1.0]", "1.5]"));
        assert_eq!((e.line, e.key.as_str()), (12, "axes.train_ratio"));
        let e = err(&FIG2A.replace("seeds = [0, 1, 2, 3]", "seeds = [0, 1, 2, 3]\nsweeps = 2"));
        assert_eq!((e.line, e.key.as_str()), (4, "sweeps"));
        let e = err(&FIG2A.replace("state_dim = 50", "state_dim = 52"));
        assert_eq!(e.key, "base.system.state_dim");
        let e = err("name = \"x\"\nseeds = [0\n");
        assert_eq!(e.line, 2);
        let e = err(&FIG2A.replace("seeds = [0, 1, 2, 3]", "seeds = [0, 0]"));
        assert_eq!(e.key, "seeds");
        let e = err(&FIG2A.replace("model = [\"dae\", \"edae\"]", "model = [\"dae\", \"transformer\"]"));
        assert_eq!((e.line, e.key.as_str()), (11, "axes.model"));
        let e = err(&(FIG2A.to_owned() + "[plot]\nx = \"noise_level\"\n"));
        assert_eq!(e.key, "plot.x");
    }

    #[test]
    fn precision_is_an_axis() {
        let src = "name = \"p\"\nseeds = [0]\n[base]\nsystem = { kind = \"linear\", group = \"C5\", state_dim = 10 }\n[axes]\nprecision = [\"f32\", \"bf16\"]\n";
        let sweep = Sweep::parse("p.toml", src).unwrap();
        let precisions: Vec<_> = sweep.jobs.iter().map(|j| j.training.precision).collect();
        assert_eq!(precisions, [crate::Precision::F32, crate::Precision::Bf16]);
        assert_ne!(sweep.jobs[0].config_hash(), sweep.jobs[1].config_hash());
        let e = err(&src.replace("\"bf16\"]", "\"fp8\"]"));
        assert_eq!((e.line, e.key.as_str()), (6, "axes.precision"));
    }

    #[test]
    fn the_validation_precision_is_an_axis() {
        let src = "name = \"v\"\nseeds = [0]\n[base]\nsystem = { kind = \"linear\", group = \"C5\", state_dim = 10 }\ntraining = { precision = \"bf16\" }\n[axes]\nvalidation_precision = [\"f32\", \"bf16\"]\n";
        let sweep = Sweep::parse("v.toml", src).unwrap();
        let got: Vec<_> = sweep.jobs.iter().map(|j| (j.training.precision, j.training.validation_precision)).collect();
        use crate::Precision::{Bf16, F32};
        assert_eq!(got, [(Bf16, F32), (Bf16, Bf16)]);
        assert_ne!(sweep.jobs[0].config_hash(), sweep.jobs[1].config_hash());
        let e = err(&src.replace("\"bf16\"]", "\"fp8\"]"));
        assert_eq!((e.line, e.key.as_str()), (7, "axes.validation_precision"));
    }

    #[test]
    fn a_sweep_without_axes_is_its_seeds() {
        let src = "name = \"one\"\nseeds = [5]\n[base]\nsystem = { kind = \"noop\", sleep_ms = 1 }\n";
        let sweep = Sweep::parse("one.toml", src).unwrap();
        assert_eq!(sweep.jobs.len(), 1);
        assert_eq!(sweep.jobs[0].seed, 5);
    }

    const SEARCH: &str = r#"
name = "pick"
seeds = [0]
[base]
system = { kind = "linear", group = "C5", state_dim = 10 }
training = { epochs = 40, val_every = 1 }
[axes]
model = ["dae", "edae"]
[search]
trials = 8
sampler = "sobol"
lr = { log_uniform = [1e-4, 1e-2] }
hidden = { choice = [64, 128] }
latent_ratio = { int = [1, 3] }
noise_level = { uniform = [0.0, 4.0] }
[prune]
kind = "asha"
metric = "val_loss"
grace = 5
reduction = 3
"#;

    #[test]
    fn a_search_draws_its_trials_for_every_bracket() {
        let sweep = Sweep::parse("pick.toml", SEARCH).unwrap();
        let plan = sweep.search.as_ref().unwrap();
        assert_eq!(sweep.jobs.len(), plan.of_job.len());
        // Two brackets (the model axis, one seed), the same trials in each.
        let brackets: BTreeSet<u32> = plan.of_job.iter().map(|t| t.bracket).collect();
        assert_eq!(brackets.len(), 2);
        let lrs = |b: u32| -> Vec<f64> {
            sweep.jobs.iter().zip(&plan.of_job).filter(|(_, t)| t.bracket == b).map(|(j, _)| j.training.lr).collect()
        };
        assert_eq!(lrs(0), lrs(1));
        assert!(lrs(0).len() <= 8 && lrs(0).len() >= 6, "{:?}", lrs(0));
        assert!(sweep.jobs.iter().all(|j| (1e-4..=1e-2).contains(&j.training.lr)));
        assert!(sweep.jobs.iter().all(|j| [64, 128].contains(&j.model.hidden)));
        assert!(sweep.varied.contains(&"training.lr".to_owned()));
        let prune = plan.prune.as_ref().unwrap();
        assert_eq!(prune.rungs(&sweep.jobs[0].training), [5, 15]);
        // Seeded: the same file, the same jobs.
        assert_eq!(Sweep::parse("pick.toml", SEARCH).unwrap(), sweep);
        let other = Sweep::parse("pick.toml", &SEARCH.replace("trials = 8", "trials = 8\nseed = 1")).unwrap();
        assert_ne!(other.jobs, sweep.jobs);
        // Without [prune], a search of trials run in full.
        let full = Sweep::parse("pick.toml", SEARCH.split("[prune]").next().unwrap()).unwrap();
        assert_eq!(full.jobs, sweep.jobs);
        assert!(full.search.unwrap().prune.is_none());
    }

    #[test]
    fn search_errors_name_file_line_and_key() {
        let e = err(&SEARCH.replace("lr = { log_uniform = [1e-4, 1e-2] }", "lr = { log_uniform = [0.0, 1e-2] }"));
        assert_eq!((e.line, e.key.as_str()), (12, "search.lr"), "{e}");
        let e = err(&SEARCH.replace("hidden = { choice", "hidden = { pick"));
        assert_eq!((e.line, e.key.as_str()), (13, "search.hidden"), "{e}");
        let e = err(&SEARCH.replace("hidden = { choice", "hiden = { choice"));
        assert_eq!(e.key, "search.hiden");
        let e = err(&SEARCH.replace("sampler = \"sobol\"", "sampler = \"tpe\""));
        assert_eq!((e.line, e.key.as_str()), (11, "search.sampler"));
        let e = err(&SEARCH.replace("trials = 8", "trials = 0"));
        assert_eq!(e.key, "search.trials");
        let e = err(&SEARCH.replace("kind = \"asha\"", "kind = \"hyperband\""));
        assert_eq!((e.line, e.key.as_str()), (17, "prune.kind"));
        let e = err(&SEARCH.replace("metric = \"val_loss\"", "metric = \"test_loss\""));
        assert_eq!(e.key, "prune.metric");
        assert!(e.message.contains("val_prediction"), "{e}");
        let e = err(&SEARCH.replace("reduction = 3", "reduction = 1"));
        assert_eq!(e.key, "prune.reduction");
        let e = err(&SEARCH.replace("grace = 5", "grace = 5\npatience = 3"));
        assert_eq!(e.key, "prune.patience");
        let e = err(&SEARCH.replace("[axes]\nmodel = [\"dae\", \"edae\"]", "[axes]\nlr = [0.001, 0.01]"));
        assert_eq!(e.key, "search.lr");
        let e = err(&SEARCH.replace("hidden = { choice = [64, 128] }", "activation = { uniform = [0, 1] }"));
        assert_eq!(e.key, "search.activation");
        // A drawn value the job refuses: located at the searched key.
        let e = err(&SEARCH.replace("hidden = { choice = [64, 128] }", "hidden = { choice = [64, 0] }"));
        assert_eq!(e.key, "search.hidden", "{e}");
        let no_search = SEARCH.replace("[search]", "[nosearch]");
        let e = err(&no_search);
        assert_eq!(e.key, "nosearch");
        let only_prune = format!("{}{}", SEARCH.split("[search]").next().unwrap(), "[prune]\nkind = \"asha\"\n");
        let e = err(&only_prune);
        assert_eq!(e.key, "prune");
        assert!(e.message.contains("[search]"), "{e}");
    }

    #[test]
    fn axis_names() {
        assert_eq!(axis_path("group").as_deref(), Some("system.group"));
        assert_eq!(axis_path("model").as_deref(), Some("model.kind"));
        assert_eq!(axis_path("lr").as_deref(), Some("training.lr"));
        assert_eq!(axis_path("training.lr").as_deref(), Some("training.lr"));
        assert_eq!(axis_path("training.nope"), None);
        assert_eq!(axis_path("kind"), None);
        assert_eq!(short_name("model.kind"), "model");
        assert_eq!(short_name("system.train_ratio"), "train_ratio");
    }
}
