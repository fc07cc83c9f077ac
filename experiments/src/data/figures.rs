//! The figure builders: one per kind of figure (metric against an axis, error against
//! prediction time, per-observable errors, energy shares, Koopman eigenvalues).

use std::collections::BTreeSet;

use dha_proto::sweep::short_name;
use dha_proto::{ModelKind, Sweep};
use serde_json::Value;

use super::grouping::{Run, describe_run, group, note_extra, representative, show};
use super::labels::{
    capitalise, file_safe, metric_label, metric_value, seconds, seeds_line, series_name, summarise, unit, x_label,
};
use super::overlay;
use super::spec::{BarsChart, Body, EigenChart, EnergyChart, FigureSpec, LinesChart, MainFigure, SeriesLine};
use super::stats::{Band, stat};

/// `paper`: draw the paper's points beside ours, preferring those of this sweep file name.
pub(crate) fn axis_figure(
    sweep: &Sweep,
    runs: &[Run],
    band: Band,
    metric: &str,
    paper: Option<&str>,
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
        series.push(SeriesLine { label: g.label.clone(), style: g.style, points, published: false });
    }
    let published: Vec<SeriesLine> = match paper {
        Some(prefer) => {
            grouping.groups.iter().filter_map(|g| overlay::point_series(g, &position, metric, prefer)).collect()
        }
        None => Vec::new(),
    };
    let drawn_paper = !published.is_empty();
    series.extend(published);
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
    let mut subtitle = vec![format!("line: mean over seeds; {}; {}", band.describe(), seeds_line(sweep))];
    paper_line(paper, drawn_paper, &mut subtitle, notes);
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

/// `paper`: draw the paper's curves beside ours.
pub(crate) fn horizon_figure(
    sweep: &Sweep,
    runs: &[Run],
    band: Band,
    paper: bool,
    notes: &mut Vec<String>,
) -> Result<MainFigure, String> {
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
        series.push(SeriesLine { label: g.label.clone(), style: g.style, points, published: false });
    }
    let published: Vec<SeriesLine> =
        if paper { grouping.groups.iter().filter_map(overlay::curve_series).collect() } else { Vec::new() };
    let drawn_paper = !published.is_empty();
    series.extend(published);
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
    let mut subtitle = vec![format!("line: mean over seeds; {}; {}", band.describe(), seeds_line(sweep))];
    paper_line(paper.then_some(""), drawn_paper, &mut subtitle, notes);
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

/// The subtitle line for the paper's series, or the note that none meets our runs.
fn paper_line(paper: Option<&str>, drawn: bool, subtitle: &mut Vec<String>, notes: &mut Vec<String>) {
    match (paper, drawn) {
        (Some(_), true) => subtitle.push(overlay::DRAWN.to_owned()),
        (Some(_), false) => notes.push(overlay::NONE.to_owned()),
        (None, _) => {}
    }
}

pub(crate) fn observables_figure(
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

pub(crate) fn energy_figures(stem: &str, runs: &[Run]) -> Vec<FigureSpec> {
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

pub(crate) fn eigen_figure(stem: &str, runs: &[Run]) -> Option<FigureSpec> {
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
