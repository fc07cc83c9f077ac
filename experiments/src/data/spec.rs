//! What a figure holds, before it is drawn: its title, captions and chart data.

use crate::style::SeriesStyle;

use super::stats::Stat;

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

#[derive(Debug)]
pub(crate) struct SeriesLine {
    pub label: String,
    pub style: SeriesStyle,
    /// (x, stat), x ascending.
    pub points: Vec<(f64, Stat)>,
    /// The paper's published runs, not ours (`dha figures --paper`, the dashboard).
    pub published: bool,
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

pub(crate) type MainFigure = Option<(Body, Vec<String>, String)>;

impl FigureSpec {
    /// The plotted numbers as JSON (written beside each figure as `<stem>.json`), so that a
    /// figure's values can be read, checked or re-plotted without parsing the image.
    pub(crate) fn data(&self) -> serde_json::Value {
        use serde_json::json;
        let stat = |s: &Stat| json!({ "mean": s.mean, "lo": s.lo, "hi": s.hi, "n": s.n });
        let body = match &self.body {
            Body::Lines(c) => json!({
                "kind": "lines",
                "x_label": c.x_label, "y_label": c.y_label, "log_x": c.log_x, "log_y": c.log_y,
                "x_categories": c.x_categories,
                "series": c.series.iter().map(|s| json!({
                    "label": s.label,
                    "paper": s.published,
                    "points": s.points.iter().map(|(x, p)| {
                        let mut v = stat(p);
                        v["x"] = json!(x);
                        v
                    }).collect::<Vec<_>>(),
                })).collect::<Vec<_>>(),
            }),
            Body::Bars(c) => json!({
                "kind": "bars",
                "y_label": c.y_label, "log_y": c.log_y, "rows": c.rows,
                "columns": c.columns.iter().map(|(name, unit)| json!({ "name": name, "unit": unit })).collect::<Vec<_>>(),
                "series": c.series.iter().map(|(label, _)| label).collect::<Vec<_>>(),
                "values": c.values.iter().map(|row| row.iter().map(|col| col.iter()
                    .map(|v| v.as_ref().map(stat)).collect::<Vec<_>>()).collect::<Vec<_>>()).collect::<Vec<_>>(),
            }),
            Body::Energy(c) => json!({
                "kind": "energy", "dt": c.dt, "energy": c.energy,
                "subspaces": c.subspaces.iter().map(|(name, share)| json!({ "name": name, "share": share })).collect::<Vec<_>>(),
            }),
            Body::Eigen(c) => json!({
                "kind": "eigenvalues",
                "subspaces": c.subspaces,
                "values": c.values.iter().map(|(re, im, k)| json!({ "re": re, "im": im, "subspace": c.subspaces[*k] })).collect::<Vec<_>>(),
            }),
        };
        json!({ "stem": self.stem, "title": self.title, "caption": self.caption, "notes": self.subtitle, "chart": body })
    }
}
