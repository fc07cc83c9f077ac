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
