//! How series look: one colour per model kind, one line style and marker per group, the
//! embedded font.

use std::sync::OnceLock;

use crate::error::{FigureError, Result};
use dha_proto::ModelKind;
use plotters::style::{FontStyle, RGBColor};

/// The font family every text element uses. Registered from the embedded DejaVu Sans, so no
/// system font or fontconfig is needed; SVG viewers substitute their own sans-serif.
pub(crate) const FONT: &str = "sans-serif";

/// Registers DejaVu Sans (regular, bold, oblique) as [`FONT`] once per process.
pub(crate) fn register_fonts() -> Result<()> {
    static DONE: OnceLock<Result<(), ()>> = OnceLock::new();
    DONE.get_or_init(|| {
        for (style, bytes) in [
            (FontStyle::Normal, dejavu::sans::regular()),
            (FontStyle::Bold, dejavu::sans::bold()),
            (FontStyle::Oblique, dejavu::sans::oblique()),
            (FontStyle::Italic, dejavu::sans::oblique()),
        ] {
            plotters::style::register_font(FONT, style, bytes).map_err(|_| ())?;
        }
        Ok(())
    })
    .map_err(|()| FigureError::Font)
}

/// A line's dash pattern.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Stroke {
    Solid,
    Dashed,
    Dotted,
    LongDashed,
}

/// A marker shape at each data point.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Marker {
    Circle,
    Triangle,
    Square,
    Diamond,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct SeriesStyle {
    pub color: RGBColor,
    pub dash: Stroke,
    pub marker: Marker,
    /// Hollow markers tell apart series that share model and group (extra settings).
    pub hollow: bool,
}

/// The paper's model names.
pub(crate) fn model_name(kind: ModelKind) -> &'static str {
    match kind {
        ModelKind::Dae => "DAE",
        ModelKind::DaeAug => "DAE_aug",
        ModelKind::Edae => "eDAE",
    }
}

fn model_color(kind: ModelKind) -> RGBColor {
    match kind {
        ModelKind::Dae => RGBColor(31, 119, 180),
        ModelKind::DaeAug => RGBColor(44, 160, 44),
        ModelKind::Edae => RGBColor(214, 39, 40),
    }
}

/// `color` moved a share `t` of the way to mid grey.
pub(crate) fn mix_grey(color: RGBColor, t: f64) -> RGBColor {
    mix(color, RGBColor(128, 128, 128), t)
}

fn mix(a: RGBColor, b: RGBColor, t: f64) -> RGBColor {
    let m = |x: u8, y: u8| (x as f64 * (1.0 - t) + y as f64 * t).round() as u8;
    RGBColor(m(a.0, b.0), m(a.1, b.1), m(a.2, b.2))
}

/// The look of a series: colour by model; dash, marker and a shade by the group's rank in
/// the sweep (first group solid with circles, then dashed with triangles, dotted with
/// squares, ...); `variant` counts earlier series with the same model and group.
pub(crate) fn series_style(kind: ModelKind, group_rank: usize, variant: usize) -> SeriesStyle {
    let base = model_color(kind);
    let color = match group_rank % 4 {
        0 => base,
        1 => mix(base, RGBColor(0, 0, 0), 0.35),
        2 => mix(base, RGBColor(255, 255, 255), 0.35),
        _ => mix(base, RGBColor(128, 128, 128), 0.5),
    };
    let (dash, marker) = match group_rank % 4 {
        0 => (Stroke::Solid, Marker::Circle),
        1 => (Stroke::Dashed, Marker::Triangle),
        2 => (Stroke::Dotted, Marker::Square),
        _ => (Stroke::LongDashed, Marker::Diamond),
    };
    let color = if variant >= 2 { mix(color, RGBColor(128, 128, 128), 0.3 * (variant - 1) as f64) } else { color };
    SeriesStyle { color, dash, marker, hollow: variant % 2 == 1 }
}

/// Colours of isotypic subspaces (and other categories without a model), in order.
pub(crate) fn category_color(index: usize) -> RGBColor {
    const PALETTE: [RGBColor; 10] = [
        RGBColor(31, 119, 180),
        RGBColor(255, 127, 14),
        RGBColor(44, 160, 44),
        RGBColor(214, 39, 40),
        RGBColor(148, 103, 189),
        RGBColor(140, 86, 75),
        RGBColor(227, 119, 194),
        RGBColor(127, 127, 127),
        RGBColor(188, 189, 34),
        RGBColor(23, 190, 207),
    ];
    PALETTE[index % PALETTE.len()]
}
