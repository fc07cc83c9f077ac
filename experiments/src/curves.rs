//! Learning curves drawn from data the caller hands over (not from the database): used by
//! `dha fidelity` to put `dha`'s curves beside the paper's own code's.

use std::path::Path;

use crate::error::{FigureError, Result};
use dha_proto::ModelKind;

use crate::data::{Body, FigureSpec, LinesChart, SeriesLine, Stat};
use crate::style::{self, Marker, SeriesStyle, Stroke};

/// One curve: a mean per epoch with a band (`lo`, `hi`; equal to the mean for a single run).
#[derive(Debug, Clone)]
pub struct Curve {
    pub label: String,
    pub model: ModelKind,
    /// Drawn dashed with hollow markers: the reference implementation's curve.
    pub reference: bool,
    /// `(epoch, mean, lo, hi, runs)`, epochs ascending.
    pub points: Vec<(f64, f64, f64, f64, usize)>,
}

/// A figure of [`Curve`]s against the epoch.
#[derive(Debug, Clone)]
pub struct CurvesPlot {
    /// File stem of the PNG and SVG.
    pub stem: String,
    pub title: String,
    pub subtitle: Vec<String>,
    pub y_label: String,
    pub log_y: bool,
    pub curves: Vec<Curve>,
}

/// Draws `plot` as `<out_dir>/<stem>.png` and `.svg` (the same content), its numbers in `.json`.
pub fn draw_curves(plot: &CurvesPlot, out_dir: &Path) -> Result<crate::Figure> {
    style::register_fonts()?;
    std::fs::create_dir_all(out_dir).map_err(|error| FigureError::Io {
        what: "create the figure directory",
        path: out_dir.to_owned(),
        error,
    })?;
    let series = plot
        .curves
        .iter()
        .map(|c| {
            let mut style = style::series_style(c.model, 0, 0);
            if c.reference {
                style = SeriesStyle { dash: Stroke::Dashed, marker: Marker::Square, hollow: true, ..style };
            }
            SeriesLine {
                label: c.label.clone(),
                style,
                points: c.points.iter().map(|&(x, mean, lo, hi, n)| (x, Stat { mean, lo, hi, n })).collect(),
                published: c.reference,
            }
        })
        .collect();
    let longest = plot.curves.iter().map(|c| c.points.len()).max().unwrap_or(1);
    let spec = FigureSpec {
        stem: plot.stem.clone(),
        caption: plot.title.clone(),
        title: plot.title.clone(),
        subtitle: plot.subtitle.clone(),
        body: Body::Lines(LinesChart {
            x_label: "epoch".to_owned(),
            y_label: plot.y_label.clone(),
            log_x: false,
            log_y: plot.log_y,
            x_categories: None,
            x_ticks: Vec::new(),
            marker_every: (longest / 12).max(1),
            series,
        }),
    };
    crate::write_figure(&spec, out_dir)
}
