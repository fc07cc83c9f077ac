//! The paper's published points and curves beside a figure's series (`dha figures --paper`,
//! the dashboard): one extra series per series of ours that meets a paper point.

use serde_json::Value;

use super::grouping::Group;
use super::spec::SeriesLine;
use super::stats::Stat;
use crate::published::{Point, meets, published};
use crate::style::{Marker, SeriesStyle, Stroke, mix_grey};

/// The paper's series look like ours, in a greyer shade, long-dashed with hollow diamonds.
fn paper_style(ours: SeriesStyle) -> SeriesStyle {
    SeriesStyle { color: mix_grey(ours.color, 0.45), dash: Stroke::LongDashed, marker: Marker::Diamond, hollow: true }
}

/// The paper point a run's settings meet for `metric`; among several (panels that share a
/// setting, such as Fig. 2(a) at all data and Fig. 2(b) at |X| 50), the one our sweep file
/// `prefer` reproduces, else the first.
fn point_for<'a>(
    settings: &std::collections::BTreeMap<String, Value>,
    metric: &str,
    prefer: &str,
) -> Option<&'a Point> {
    let all: Vec<&Point> =
        published().points.iter().filter(|p| p.metric == metric && meets(&p.matching, settings)).collect();
    all.iter().find(|p| p.sweep.as_deref().is_some_and(|s| s.ends_with(prefer))).or(all.first()).copied()
}

/// The paper's points beside series `g` of an axis figure: mean and min-max band over the
/// paper's runs at each x where we have runs, or `None` when none meets a point.
pub(crate) fn point_series(
    g: &Group<'_>,
    position: &dyn Fn(&Value) -> f64,
    metric: &str,
    prefer: &str,
) -> Option<SeriesLine> {
    let mut points = Vec::new();
    for (x, runs) in &g.points {
        let Some(run) = runs.first() else { continue };
        if let Some(p) = point_for(&run.leaves, metric, prefer) {
            points.push((position(x), Stat { mean: p.mean, lo: p.min, hi: p.max, n: p.runs }));
        }
    }
    points.sort_by(|a, b| a.0.total_cmp(&b.0));
    (!points.is_empty()).then(|| SeriesLine {
        label: format!("paper: {}", g.label),
        style: paper_style(g.style),
        points,
        published: true,
    })
}

/// The paper's error against prediction time beside series `g` of a horizon figure.
pub(crate) fn curve_series(g: &Group<'_>) -> Option<SeriesLine> {
    let run = g.points.first()?.1.first()?;
    let curve = published().curves.iter().find(|c| meets(&c.matching, &run.leaves))?;
    let points =
        curve.steps.iter().map(|s| (s.time, Stat { mean: s.mean, lo: s.min, hi: s.max, n: curve.runs })).collect();
    Some(SeriesLine { label: format!("paper: {}", g.label), style: paper_style(g.style), points, published: true })
}

/// The sentence under a figure's title when the paper's series are drawn, or the note when
/// none could be.
pub(crate) const DRAWN: &str = "paper (long dashes, hollow diamonds): its published runs, mean and min-max band";
pub(crate) const NONE: &str =
    "the paper has no point with these settings: no paper series drawn (`dha compare --paper` names the nearest)";
