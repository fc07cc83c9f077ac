//! Drawing planned figures with plotters, once into a PNG and once into an SVG.
//!
//! Every chart uses linear f64 coordinates in display space (log10 of the value on a log
//! axis) with tick positions chosen here, so one drawing routine serves every combination of
//! log and linear axes and the ticks are round numbers of the data's own scale.

use std::path::Path;

use plotters::coord::Shift;
use plotters::coord::ranged1d::{DefaultFormatting, KeyPointHint, Ranged};
use plotters::element::DashedPathElement;
use plotters::prelude::*;
use plotters::style::FontStyle;

use crate::data::{BarsChart, Body, EigenChart, EnergyChart, FigureSpec, LinesChart, Stat};
use crate::style::{FONT, Marker, SeriesStyle, Stroke, category_color};

type DrawResult<T = ()> = std::result::Result<T, Box<dyn std::error::Error + Send + Sync>>;

const LEGEND_WIDTH: u32 = 340;
const TITLE_SIZE: f64 = 30.0;
const SUBTITLE_SIZE: f64 = 17.0;
const DESC_SIZE: f64 = 20.0;
const TICK_SIZE: f64 = 17.0;
const LEGEND_SIZE: f64 = 18.0;
const GREY: RGBColor = RGBColor(90, 90, 90);

/// Writes `spec` to `png` and to `svg`; an error is plotters' message with the file it was
/// drawing.
pub(crate) fn figure(spec: &FigureSpec, png: &Path, svg: &Path) -> Result<(), String> {
    let size = canvas_size(spec);
    {
        let root = BitMapBackend::new(png, size).into_drawing_area();
        draw(&root, spec).map_err(|e| format!("{}: {e}", png.display()))?;
        root.present().map_err(|e| format!("cannot write {}: {e}", png.display()))?;
    }
    {
        let root = SVGBackend::new(svg, size).into_drawing_area();
        draw(&root, spec).map_err(|e| format!("{}: {e}", svg.display()))?;
        root.present().map_err(|e| format!("cannot write {}: {e}", svg.display()))?;
    }
    Ok(())
}

fn canvas_size(spec: &FigureSpec) -> (u32, u32) {
    let header = header_height(spec);
    match &spec.body {
        Body::Lines(_) | Body::Energy(_) => (1280, 720 + header),
        Body::Bars(b) => {
            (LEGEND_WIDTH + 60 + 290 * b.columns.len().max(1) as u32, 360 * b.rows.len().max(1) as u32 + header)
        }
        Body::Eigen(_) => (LEGEND_WIDTH + 2 * 640, 660 + header),
    }
}

fn header_height(spec: &FigureSpec) -> u32 {
    58 + 24 * spec.subtitle.len() as u32
}

fn draw<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, spec: &FigureSpec) -> DrawResult
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE)?;
    let (head, body) = root.split_vertically(header_height(spec));
    head.draw_text(&spec.title, &TextStyle::from(bold(TITLE_SIZE)).color(&BLACK), (24, 14))?;
    for (i, line) in spec.subtitle.iter().enumerate() {
        head.draw_text(
            line,
            &TextStyle::from((FONT, SUBTITLE_SIZE).into_font()).color(&GREY),
            (26, 56 + 24 * i as i32),
        )?;
    }
    match &spec.body {
        Body::Lines(chart) => lines(&body, chart),
        Body::Bars(chart) => bars(&body, chart),
        Body::Energy(chart) => energy(&body, chart),
        Body::Eigen(chart) => eigen(&body, chart),
    }
}

/// DejaVu Sans Bold at `size`. (`FontDesc::style` keeps the regular face's glyphs: the face
/// must be chosen when the font is made.)
fn bold<'a>(size: f64) -> FontDesc<'a> {
    FontDesc::new(FontFamily::Name(FONT), size, FontStyle::Bold)
}

// ---------------------------------------------------------------------------------------------
// Axes

/// One axis in display space.
struct Axis {
    log: bool,
    lo: f64,
    hi: f64,
    ticks: Vec<f64>,
    minor: Vec<f64>,
    categories: Option<Vec<String>>,
}

impl Axis {
    fn to_display(&self, v: f64) -> Option<f64> {
        if self.log { (v > 0.0 && v.is_finite()).then(|| v.log10()) } else { v.is_finite().then_some(v) }
    }

    fn clamp(&self, d: f64) -> f64 {
        d.clamp(self.lo, self.hi)
    }

    fn label(&self, d: f64) -> String {
        if let Some(c) = &self.categories {
            let i = d.round();
            return if (d - i).abs() < 1e-9 && i >= 0.0 {
                c.get(i as usize).cloned().unwrap_or_default()
            } else {
                String::new()
            };
        }
        format_number(if self.log { 10f64.powf(d) } else { d })
    }

    /// An axis over `values` (data units), padded by `pad` of its span, with ticks at
    /// `preferred` when they are not too close for labels `pixels` long on `pixels` of axis.
    fn fit(values: &[f64], log: bool, pad: f64, preferred: &[f64], pixels: f64) -> Axis {
        let shown: Vec<f64> = values
            .iter()
            .filter(|v| v.is_finite() && (!log || **v > 0.0))
            .map(|v| if log { v.log10() } else { *v })
            .collect();
        let (mut lo, mut hi) =
            shown.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(*v), b.max(*v)));
        if !lo.is_finite() {
            (lo, hi) = if log { (-1.0, 1.0) } else { (0.0, 1.0) };
        }
        if hi - lo < 1e-12 {
            let half = if log { 0.5 } else { (lo.abs() * 0.1).max(0.5) };
            lo -= half;
            hi += half;
        }
        let span = hi - lo;
        lo -= pad * span;
        hi += pad * span;
        let (ticks, minor) = if log { log_ticks(lo, hi) } else { (nice_ticks(lo, hi, 6), Vec::new()) };
        let mut axis = Axis { log, lo, hi, ticks, minor, categories: None };
        let preferred: Vec<f64> = preferred.iter().filter_map(|v| axis.to_display(*v)).collect();
        if preferred.len() >= 2 {
            let per_unit = pixels / (axis.hi - axis.lo);
            let fits = preferred.windows(2).all(|w| {
                let room = (w[1] - w[0]) * per_unit;
                let need = (axis.label(w[0]).len() + axis.label(w[1]).len()) as f64 * 0.5 * TICK_SIZE * 0.62 + 10.0;
                room >= need
            });
            if fits {
                if axis.log {
                    axis.minor.extend(axis.ticks.iter().copied());
                }
                axis.ticks = preferred;
            }
        }
        axis
    }

    fn categorical(names: Vec<String>) -> Axis {
        let n = names.len().max(1) as f64;
        Axis {
            log: false,
            lo: -0.5,
            hi: n - 0.5,
            ticks: (0..names.len()).map(|i| i as f64).collect(),
            minor: Vec::new(),
            categories: Some(names),
        }
    }
}

/// Round tick positions, about `target` of them, inside [lo, hi].
fn nice_ticks(lo: f64, hi: f64, target: usize) -> Vec<f64> {
    let raw = (hi - lo) / target.max(1) as f64;
    let magnitude = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 2.5, 5.0, 10.0].iter().map(|m| m * magnitude).find(|s| *s >= raw).unwrap_or(10.0 * magnitude);
    let mut ticks = Vec::new();
    let mut t = (lo / step).ceil() * step;
    while t <= hi + step * 1e-9 && ticks.len() < 50 {
        ticks.push(if t.abs() < step * 1e-9 { 0.0 } else { t });
        t += step;
    }
    ticks
}

/// Ticks of a log axis in display space (log10): decades, or 1-2-5 steps on short ranges;
/// minor lines at every integer multiple of a decade.
fn log_ticks(lo: f64, hi: f64) -> (Vec<f64>, Vec<f64>) {
    let first = lo.floor() as i32;
    let last = hi.ceil() as i32;
    let within = |v: f64| v >= lo - 1e-12 && v <= hi + 1e-12;
    let mut all = Vec::new();
    let mut decades = Vec::new();
    let mut one_two_five = Vec::new();
    let mut one_two_three_five = Vec::new();
    for e in first..=last {
        for m in 1..10 {
            let d = (m as f64).log10() + e as f64;
            if !within(d) {
                continue;
            }
            all.push(d);
            if m == 1 {
                decades.push(d);
            }
            if [1, 2, 5].contains(&m) {
                one_two_five.push(d);
            }
            if [1, 2, 3, 5].contains(&m) {
                one_two_three_five.push(d);
            }
        }
    }
    let ticks = if decades.len() >= 3 {
        // Many decades: label every k-th so at most ~8 labels.
        let k = decades.len().div_ceil(8);
        decades.iter().copied().step_by(k).collect()
    } else if one_two_five.len() >= 4 {
        one_two_five
    } else if one_two_three_five.len() >= 4 {
        one_two_three_five
    } else if (2..=12).contains(&all.len()) {
        all.clone()
    } else if one_two_three_five.len() >= 2 {
        one_two_three_five
    } else {
        nice_ticks(lo, hi, 4)
    };
    (ticks, all)
}

/// A tick label: at most four significant digits, no trailing zeros, scientific when tiny or
/// huge.
pub(crate) fn format_number(v: f64) -> String {
    if v == 0.0 || !v.is_finite() {
        return if v == 0.0 { "0".to_owned() } else { v.to_string() };
    }
    let a = v.abs();
    if !(1e-3..1e5).contains(&a) {
        let text = format!("{v:.1e}");
        return text.replace(".0e", "e");
    }
    let decimals = (3 - a.log10().floor() as i32).clamp(0, 6) as usize;
    let text = format!("{v:.decimals$}");
    if text.contains('.') { text.trim_end_matches('0').trim_end_matches('.').to_owned() } else { text }
}

/// A linear f64 axis with tick positions given, not computed.
struct Ticked {
    lo: f64,
    hi: f64,
    bold: Vec<f64>,
    light: Vec<f64>,
}

impl Ranged for Ticked {
    type FormatOption = DefaultFormatting;
    type ValueType = f64;

    fn map(&self, value: &f64, limit: (i32, i32)) -> i32 {
        let t = (value - self.lo) / (self.hi - self.lo);
        limit.0 + ((limit.1 - limit.0) as f64 * t).round() as i32
    }

    fn key_points<H: KeyPointHint>(&self, hint: H) -> Vec<f64> {
        if hint.weight().allow_light_points() { self.light.clone() } else { self.bold.clone() }
    }

    fn range(&self) -> std::ops::Range<f64> {
        self.lo..self.hi
    }
}

impl Axis {
    fn coord(&self) -> Ticked {
        Ticked { lo: self.lo, hi: self.hi, bold: self.ticks.clone(), light: self.minor.clone() }
    }
}

type Chart<'a, DB> = ChartContext<'a, DB, Cartesian2d<Ticked, Ticked>>;

struct Frame<'l> {
    x: &'l Axis,
    y: &'l Axis,
    x_desc: &'l str,
    y_desc: &'l str,
    caption: Option<&'l str>,
    x_label_area: u32,
    y_label_area: u32,
    tick_size: f64,
}

fn build_chart<'a, DB: DrawingBackend>(area: &'a DrawingArea<DB, Shift>, frame: &Frame<'_>) -> DrawResult<Chart<'a, DB>>
where
    DB::ErrorType: 'static,
{
    let mut builder = ChartBuilder::on(area);
    builder
        .margin_top(12)
        .margin_right(24)
        .margin_left(8)
        .margin_bottom(8)
        .x_label_area_size(frame.x_label_area)
        .y_label_area_size(frame.y_label_area);
    if let Some(caption) = frame.caption {
        builder.caption(caption, bold(DESC_SIZE));
    }
    let mut chart = builder.build_cartesian_2d(frame.x.coord(), frame.y.coord())?;
    let x_fmt = |v: &f64| frame.x.label(*v);
    let y_fmt = |v: &f64| frame.y.label(*v);
    chart
        .configure_mesh()
        .x_desc(frame.x_desc)
        .y_desc(frame.y_desc)
        .x_label_formatter(&x_fmt)
        .y_label_formatter(&y_fmt)
        .axis_desc_style((FONT, DESC_SIZE))
        .label_style((FONT, frame.tick_size))
        .bold_line_style(RGBColor(205, 205, 205))
        .light_line_style(RGBColor(238, 238, 238))
        .axis_style(RGBColor(60, 60, 60))
        .draw()?;
    Ok(chart)
}

// ---------------------------------------------------------------------------------------------
// Marks

fn line_style(style: &SeriesStyle, width: u32) -> ShapeStyle {
    style.color.stroke_width(width)
}

fn draw_line<DB: DrawingBackend>(chart: &mut Chart<'_, DB>, points: &[(f64, f64)], style: &SeriesStyle) -> DrawResult
where
    DB::ErrorType: 'static,
{
    if points.len() < 2 {
        return Ok(());
    }
    let shape = line_style(style, 3);
    let pts = points.iter().copied();
    match style.dash {
        Stroke::Solid => {
            chart.draw_series(LineSeries::new(pts, shape))?;
        }
        Stroke::Dashed => {
            chart.draw_series(DashedLineSeries::new(pts, 12, 7, shape))?;
        }
        Stroke::Dotted => {
            chart.draw_series(DashedLineSeries::new(pts, 3, 6, shape))?;
        }
        Stroke::LongDashed => {
            chart.draw_series(DashedLineSeries::new(pts, 20, 5, shape))?;
        }
    }
    Ok(())
}

/// A marker at a pixel position of `area` (screen coordinates).
fn marker<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, at: (i32, i32), style: &SeriesStyle, r: i32) -> DrawResult
where
    DB::ErrorType: 'static,
{
    let fills: Vec<ShapeStyle> = if style.hollow {
        vec![WHITE.filled(), style.color.stroke_width(2)]
    } else {
        vec![style.color.filled(), WHITE.stroke_width(1)]
    };
    for fill in fills {
        match style.marker {
            Marker::Circle => area.draw(&Circle::new(at, r, fill))?,
            Marker::Triangle => {
                let h = r + 2;
                if fill.filled {
                    area.draw(&Polygon::new(
                        vec![(at.0, at.1 - h), (at.0 + h, at.1 + h - 2), (at.0 - h, at.1 + h - 2)],
                        fill,
                    ))?;
                } else {
                    area.draw(&PathElement::new(
                        vec![(at.0, at.1 - h), (at.0 + h, at.1 + h - 2), (at.0 - h, at.1 + h - 2), (at.0, at.1 - h)],
                        fill,
                    ))?;
                }
            }
            Marker::Square => {
                area.draw(&Rectangle::new([(at.0 - r + 1, at.1 - r + 1), (at.0 + r - 1, at.1 + r - 1)], fill))?
            }
            Marker::Diamond => {
                let h = r + 1;
                let pts = vec![(at.0, at.1 - h), (at.0 + h, at.1), (at.0, at.1 + h), (at.0 - h, at.1)];
                if fill.filled {
                    area.draw(&Polygon::new(pts, fill))?;
                } else {
                    let mut closed = pts.clone();
                    closed.push(pts[0]);
                    area.draw(&PathElement::new(closed, fill))?;
                }
            }
        }
    }
    Ok(())
}

enum LegendMark {
    Series(SeriesStyle),
    Swatch(RGBColor),
}

/// A legend in its own area beside the chart, so it never covers data.
fn legend<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    heading: &str,
    entries: &[(String, LegendMark)],
    footer: &[String],
) -> DrawResult
where
    DB::ErrorType: 'static,
{
    // Text positions are relative to the area (plotters adds the area's offset to text even
    // on a screen-coordinate area), and so are the shapes here.
    let screen = area;
    let x0 = 16;
    let mut y = 24;
    screen.draw_text(heading, &TextStyle::from(bold(LEGEND_SIZE)).color(&BLACK), (x0, y))?;
    y += 34;
    let text = TextStyle::from((FONT, LEGEND_SIZE).into_font()).color(&BLACK);
    for (label, mark) in entries {
        let mid = y + 10;
        match mark {
            LegendMark::Series(style) => {
                screen.draw(&Rectangle::new([(x0, mid - 8), (x0 + 52, mid + 8)], style.color.mix(0.18).filled()))?;
                let shape = line_style(style, 3);
                let pts = vec![(x0, mid), (x0 + 52, mid)];
                match style.dash {
                    Stroke::Solid => screen.draw(&PathElement::new(pts, shape))?,
                    Stroke::Dashed => screen.draw(&DashedPathElement::new(pts, 12, 7, shape))?,
                    Stroke::Dotted => screen.draw(&DashedPathElement::new(pts, 3, 6, shape))?,
                    Stroke::LongDashed => screen.draw(&DashedPathElement::new(pts, 20, 5, shape))?,
                }
                marker(screen, (x0 + 26, mid), style, 6)?;
            }
            LegendMark::Swatch(color) => {
                screen.draw(&Rectangle::new([(x0 + 8, mid - 9), (x0 + 44, mid + 9)], color.filled()))?;
            }
        }
        screen.draw_text(label, &text, (x0 + 64, mid - 10))?;
        y += 32;
    }
    y += 14;
    let small = TextStyle::from((FONT, 15.0).into_font()).color(&GREY);
    for line in footer {
        screen.draw_text(line, &small, (x0, y))?;
        y += 22;
    }
    Ok(())
}

fn split_legend<DB: DrawingBackend>(body: &DrawingArea<DB, Shift>) -> (DrawingArea<DB, Shift>, DrawingArea<DB, Shift>) {
    let (w, _) = body.dim_in_pixel();
    body.split_horizontally(w.saturating_sub(LEGEND_WIDTH))
}

// ---------------------------------------------------------------------------------------------
// Lines with bands

fn lines<DB: DrawingBackend>(body: &DrawingArea<DB, Shift>, c: &LinesChart) -> DrawResult
where
    DB::ErrorType: 'static,
{
    let (plot, side) = split_legend(body);
    let (w, h) = plot.dim_in_pixel();
    let x_axis = match &c.x_categories {
        Some(names) => Axis::categorical(names.clone()),
        None => {
            let xs: Vec<f64> = c.series.iter().flat_map(|s| s.points.iter().map(|p| p.0)).collect();
            Axis::fit(&xs, c.log_x, 0.04, &c.x_ticks, w as f64 - 140.0)
        }
    };
    let ys: Vec<f64> =
        c.series.iter().flat_map(|s| s.points.iter().flat_map(|(_, st)| [st.mean, st.lo, st.hi])).collect();
    let y_axis = Axis::fit(&ys, c.log_y, 0.05, &[], h as f64 - 100.0);
    let mut chart = build_chart(
        &plot,
        &Frame {
            x: &x_axis,
            y: &y_axis,
            x_desc: &c.x_label,
            y_desc: &c.y_label,
            caption: None,
            x_label_area: 64,
            y_label_area: 96,
            tick_size: TICK_SIZE,
        },
    )?;

    // In display space; bands clamped into the axis (a +-std band may reach below zero).
    let shown = |p: &(f64, Stat)| -> Option<(f64, f64, f64, f64)> {
        let x = x_axis.to_display(p.0)?;
        let m = y_axis.to_display(p.1.mean)?;
        let lo = y_axis.to_display(p.1.lo).unwrap_or(y_axis.lo);
        let hi = y_axis.to_display(p.1.hi).unwrap_or(y_axis.hi);
        Some((x, y_axis.clamp(m), y_axis.clamp(lo), y_axis.clamp(hi)))
    };
    for s in &c.series {
        let pts: Vec<_> = s.points.iter().filter_map(shown).collect();
        if pts.len() >= 2 {
            let mut poly: Vec<(f64, f64)> = pts.iter().map(|p| (p.0, p.3)).collect();
            poly.extend(pts.iter().rev().map(|p| (p.0, p.2)));
            chart.draw_series(std::iter::once(Polygon::new(poly, s.style.color.mix(0.16).filled())))?;
        }
    }
    for s in &c.series {
        let pts: Vec<_> = s.points.iter().filter_map(shown).collect();
        // A single point has no band polygon: show its spread as a whisker.
        if pts.len() == 1 {
            let p = pts[0];
            chart.draw_series(std::iter::once(PathElement::new(
                vec![(p.0, p.2), (p.0, p.3)],
                s.style.color.stroke_width(2),
            )))?;
        }
        let line: Vec<(f64, f64)> = pts.iter().map(|p| (p.0, p.1)).collect();
        draw_line(&mut chart, &line, &s.style)?;
    }
    let screen = plot.use_screen_coord();
    for s in &c.series {
        let pts: Vec<_> = s.points.iter().filter_map(shown).collect();
        for (i, p) in pts.iter().enumerate() {
            if i % c.marker_every == 0 || i + 1 == pts.len() {
                marker(&screen, chart.backend_coord(&(p.0, p.1)), &s.style, 6)?;
            }
        }
    }
    let entries: Vec<(String, LegendMark)> =
        c.series.iter().map(|s| (s.label.clone(), LegendMark::Series(s.style))).collect();
    let seeds = c
        .series
        .iter()
        .flat_map(|s| s.points.iter().map(|p| p.1.n))
        .fold((usize::MAX, 0), |(a, b), n| (a.min(n), b.max(n)));
    let mut footer = vec!["line: mean; shade: band".to_owned()];
    if seeds.1 > 0 {
        footer.push(if seeds.0 == seeds.1 {
            format!("{} seeds per point", seeds.0)
        } else {
            format!("{} to {} seeds per point", seeds.0, seeds.1)
        });
    }
    legend(&side, "series", &entries, &footer)
}

// ---------------------------------------------------------------------------------------------
// Grouped bars

fn bars<DB: DrawingBackend>(body: &DrawingArea<DB, Shift>, c: &BarsChart) -> DrawResult
where
    DB::ErrorType: 'static,
{
    let (grid, side) = split_legend(body);
    let rows = c.rows.len().max(1);
    let cols = c.columns.len().max(1);
    // One band of panels per row, under a header naming the row (the x value, a terrain).
    let mut cells = Vec::new();
    for (row, band) in grid.split_evenly((rows, 1)).into_iter().enumerate() {
        let name = c.rows.get(row).map_or("", String::as_str);
        let panels = if name.is_empty() {
            band
        } else {
            let (head, panels) = band.split_vertically(34);
            head.draw_text(name, &TextStyle::from(bold(DESC_SIZE)).color(&BLACK), (12, 8))?;
            panels
        };
        cells.extend(panels.split_evenly((1, cols)));
    }
    let n = c.series.len();
    for (col, (name, unit)) in c.columns.iter().enumerate() {
        // One scale per observable, shared by its rows (terrains) so they compare.
        let vals: Vec<f64> =
            c.values.iter().flat_map(|row| row[col].iter().flatten().flat_map(|s| [s.mean, s.lo, s.hi])).collect();
        let mut with_zero = vals.clone();
        if !c.log_y {
            with_zero.push(0.0);
        }
        let y_axis = Axis::fit(&with_zero, c.log_y, 0.06, &[], 240.0);
        let y_axis = if c.log_y {
            y_axis
        } else {
            Axis { lo: 0.0, ticks: y_axis.ticks.into_iter().filter(|t| *t >= 0.0).collect(), ..y_axis }
        };
        let x_axis =
            Axis { log: false, lo: -0.7, hi: n as f64 - 0.3, ticks: Vec::new(), minor: Vec::new(), categories: None };
        for row in 0..c.rows.len() {
            let cell = &cells[row * cols + col];
            let caption = match unit {
                Some(u) => format!("{name} [{u}]"),
                None => name.clone(),
            };
            let y_desc = if col == 0 { c.y_label.as_str() } else { "" };
            let mut chart = build_chart(
                cell,
                &Frame {
                    x: &x_axis,
                    y: &y_axis,
                    x_desc: "",
                    y_desc,
                    caption: Some(&caption),
                    x_label_area: 14,
                    y_label_area: if col == 0 { 84 } else { 64 },
                    tick_size: 15.0,
                },
            )?;
            let base = if c.log_y { y_axis.lo } else { 0.0 };
            for (i, (_, style)) in c.series.iter().enumerate() {
                let Some(stat) = c.values[row][col][i] else {
                    continue;
                };
                let Some(m) = y_axis.to_display(stat.mean) else {
                    continue;
                };
                let x = i as f64;
                let fill = if style.hollow { style.color.mix(0.35).filled() } else { style.color.filled() };
                chart.draw_series(std::iter::once(Rectangle::new(
                    [(x - 0.4, base), (x + 0.4, y_axis.clamp(m))],
                    fill,
                )))?;
                chart.draw_series(std::iter::once(Rectangle::new(
                    [(x - 0.4, base), (x + 0.4, y_axis.clamp(m))],
                    style.color.stroke_width(1),
                )))?;
                let lo = y_axis.clamp(y_axis.to_display(stat.lo).unwrap_or(y_axis.lo));
                let hi = y_axis.clamp(y_axis.to_display(stat.hi).unwrap_or(y_axis.hi));
                let whisker = RGBColor(30, 30, 30).stroke_width(2);
                chart.draw_series([
                    PathElement::new(vec![(x, lo), (x, hi)], whisker),
                    PathElement::new(vec![(x - 0.18, lo), (x + 0.18, lo)], whisker),
                    PathElement::new(vec![(x - 0.18, hi), (x + 0.18, hi)], whisker),
                ])?;
            }
        }
    }
    let entries: Vec<(String, LegendMark)> =
        c.series.iter().map(|(label, style)| (label.clone(), LegendMark::Swatch(style.color))).collect();
    legend(&side, "series (bars left to right)", &entries, &["bar: mean; whisker: band".to_owned()])
}

// ---------------------------------------------------------------------------------------------
// DHA figures

fn energy<DB: DrawingBackend>(body: &DrawingArea<DB, Shift>, c: &EnergyChart) -> DrawResult
where
    DB::ErrorType: 'static,
{
    let (plot, side) = split_legend(body);
    let frames = c.subspaces.iter().map(|s| s.1.len()).max().unwrap_or(0);
    // Block averages keep the shares summing to 1 and the files small.
    let block = frames.div_ceil(1200).max(1);
    let blocks = frames.div_ceil(block);
    let share = |k: usize, b: usize| -> f64 {
        let s = &c.subspaces[k].1;
        let range = b * block..((b + 1) * block).min(frames);
        let len = range.len().max(1) as f64;
        range.map(|t| s.get(t).copied().filter(|v| v.is_finite()).unwrap_or(0.0)).sum::<f64>() / len
    };
    let dt = if c.dt.is_finite() && c.dt > 0.0 { c.dt } else { 1.0 };
    let time = |b: usize| (b * block) as f64 * dt;
    let end = (frames.max(2) - 1) as f64 * dt;
    let x_axis =
        Axis { log: false, lo: 0.0, hi: end, ticks: nice_ticks(0.0, end, 8), minor: Vec::new(), categories: None };
    let y_axis = Axis {
        log: false,
        lo: 0.0,
        hi: 1.0,
        ticks: vec![0.0, 0.2, 0.4, 0.6, 0.8, 1.0],
        minor: Vec::new(),
        categories: None,
    };
    let y_desc = format!("share of {}", c.energy);
    let x_desc = if dt == c.dt { "time (s)" } else { "frame" };
    let mut chart = build_chart(
        &plot,
        &Frame {
            x: &x_axis,
            y: &y_axis,
            x_desc,
            y_desc: &y_desc,
            caption: None,
            x_label_area: 64,
            y_label_area: 90,
            tick_size: TICK_SIZE,
        },
    )?;
    let mut below = vec![0.0; blocks];
    for k in 0..c.subspaces.len() {
        let above: Vec<f64> = (0..blocks).map(|b| below[b] + share(k, b)).collect();
        let mut poly: Vec<(f64, f64)> = (0..blocks).map(|b| (time(b), above[b].min(1.0))).collect();
        poly.extend((0..blocks).rev().map(|b| (time(b), below[b].min(1.0))));
        chart.draw_series(std::iter::once(Polygon::new(poly, category_color(k).mix(0.85).filled())))?;
        below = above;
    }
    let entries: Vec<(String, LegendMark)> = c
        .subspaces
        .iter()
        .enumerate()
        .map(|(k, (name, s))| {
            let finite: Vec<f64> = s.iter().copied().filter(|v| v.is_finite()).collect();
            let mean = finite.iter().sum::<f64>() / finite.len().max(1) as f64;
            (format!("{name} (mean {:.0}%)", 100.0 * mean), LegendMark::Swatch(category_color(k)))
        })
        .collect();
    let mut footer = vec!["stacked bottom to top".to_owned()];
    if block > 1 {
        footer.push(format!("drawn as means of {block} frames"));
    }
    legend(&side, "isotypic subspace", &entries, &footer)
}

fn eigen<DB: DrawingBackend>(body: &DrawingArea<DB, Shift>, c: &EigenChart) -> DrawResult
where
    DB::ErrorType: 'static,
{
    let (panels, side) = split_legend(body);
    let (w, _) = panels.dim_in_pixel();
    let (left, right) = panels.split_horizontally(w / 2);

    let full = (-1.15, 1.15, -1.15, 1.15);
    let (mut x0, mut x1, mut y0, mut y1) = c
        .values
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY), |(a, b, p, q), (re, im, _)| {
            (a.min(*re), b.max(*re), p.min(*im), q.max(*im))
        });
    if !x0.is_finite() {
        (x0, x1, y0, y1) = full;
    }
    let half = ((x1 - x0).max(y1 - y0) * 0.5 * 1.15).max(0.02);
    let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
    let zoom = (cx - half, cx + half, cy - half, cy + half);

    for (area, (a, b, p, q), title) in [(&left, full, "complex plane"), (&right, zoom, "zoom on the eigenvalues")] {
        // Equal scales on both axes: widen the shorter side to the pixel aspect ratio.
        let (pw, ph) = area.dim_in_pixel();
        let (inner_w, inner_h) = (pw as f64 - 80.0 - 32.0, ph as f64 - 60.0 - 50.0);
        let (mut a, mut b, mut p, mut q) = (a, b, p, q);
        let per_x = (b - a) / inner_w;
        let per_y = (q - p) / inner_h;
        if per_x > per_y {
            let extra = (per_x * inner_h - (q - p)) / 2.0;
            p -= extra;
            q += extra;
        } else {
            let extra = (per_y * inner_w - (b - a)) / 2.0;
            a -= extra;
            b += extra;
        }
        let x_axis = Axis { log: false, lo: a, hi: b, ticks: nice_ticks(a, b, 5), minor: Vec::new(), categories: None };
        let y_axis = Axis { log: false, lo: p, hi: q, ticks: nice_ticks(p, q, 6), minor: Vec::new(), categories: None };
        let mut chart = build_chart(
            area,
            &Frame {
                x: &x_axis,
                y: &y_axis,
                x_desc: "Re(lambda)",
                y_desc: "Im(lambda)",
                caption: Some(title),
                x_label_area: 60,
                y_label_area: 80,
                tick_size: 16.0,
            },
        )?;
        let inside = |x: f64, y: f64| x >= a && x <= b && y >= p && y <= q;
        let axis_style = RGBColor(150, 150, 150).stroke_width(1);
        if p < 0.0 && q > 0.0 {
            chart.draw_series(std::iter::once(PathElement::new(vec![(a, 0.0), (b, 0.0)], axis_style)))?;
        }
        if a < 0.0 && b > 0.0 {
            chart.draw_series(std::iter::once(PathElement::new(vec![(0.0, p), (0.0, q)], axis_style)))?;
        }
        // The unit circle, in the pieces that fall inside the panel.
        let mut piece: Vec<(f64, f64)> = Vec::new();
        let circle = BLACK.stroke_width(2);
        for i in 0..=2000 {
            let t = i as f64 / 2000.0 * std::f64::consts::TAU;
            let (x, y) = (t.cos(), t.sin());
            if inside(x, y) {
                piece.push((x, y));
            } else if !piece.is_empty() {
                chart.draw_series(std::iter::once(PathElement::new(std::mem::take(&mut piece), circle)))?;
            }
        }
        if !piece.is_empty() {
            chart.draw_series(std::iter::once(PathElement::new(piece, circle)))?;
        }
        let screen = area.use_screen_coord();
        for (re, im, k) in &c.values {
            if inside(*re, *im) {
                let at = chart.backend_coord(&(*re, *im));
                screen.draw(&Circle::new(at, 5, category_color(*k).mix(0.85).filled()))?;
                screen.draw(&Circle::new(at, 5, BLACK.mix(0.5).stroke_width(1)))?;
            }
        }
    }
    let entries: Vec<(String, LegendMark)> = c
        .subspaces
        .iter()
        .enumerate()
        .map(|(k, name)| {
            let count = c.values.iter().filter(|v| v.2 == k).count();
            (format!("{name} ({count})"), LegendMark::Swatch(category_color(k)))
        })
        .collect();
    legend(&side, "isotypic subspace", &entries, &["black: unit circle |lambda| = 1".to_owned()])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tick_labels_are_short() {
        assert_eq!(format_number(0.05), "0.05");
        assert_eq!(format_number(1.0), "1");
        assert_eq!(format_number(10f64.powf(0.05f64.log10())), "0.05");
        assert_eq!(format_number(250.0), "250");
        assert_eq!(format_number(1e-4), "1e-4");
        assert_eq!(format_number(0.0), "0");
        assert_eq!(format_number(-0.25), "-0.25");
    }

    #[test]
    fn ticks_cover_the_range() {
        let t = nice_ticks(0.03, 1.02, 6);
        assert!(t.first().is_some_and(|v| *v >= 0.03) && t.len() >= 4, "{t:?}");
        let (major, minor) = log_ticks(-2.2, 0.1);
        assert_eq!(major.len(), 3, "{major:?}");
        assert!(minor.len() > major.len());
        let (major, _) = log_ticks(-0.9, -0.5);
        assert!(major.len() >= 2, "{major:?}");
    }
}
