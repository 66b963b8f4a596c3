//! A small description of a figure (stacked panels of series) and its rendering to
//! SVG and PNG with plotters.
//!
//! The figures of the report are built as data ([`Figure`]) and drawn by one generic
//! function, so that the SVG and the PNG of a figure are the same drawing and every
//! figure gets the same fonts, margins, legends and axis handling.

use plotters::coord::Shift;
use plotters::element::DashedPathElement;
use plotters::prelude::*;
use std::path::{Path, PathBuf};

/// The family name the embedded font is registered under (see [`register_font`]).
pub const FONT: &str = "sans-serif";

/// DejaVu Sans (Bitstream Vera licence, `teleop/assets/DejaVuSans-LICENSE.txt`):
/// embedded because CI machines have no system fonts, and plotters' `ab_glyph`
/// backend draws text only with fonts registered from bytes.
pub(crate) static FONT_BYTES: &[u8] = include_bytes!("../../assets/DejaVuSans.ttf");

/// Registers the embedded font for every style; plotters falls back to the normal
/// style, so one registration covers bold and italic text too.
pub fn register_font() -> Result<(), String> {
    plotters::style::register_font(FONT, FontStyle::Normal, FONT_BYTES)
        .map_err(|_| "the embedded font DejaVuSans.ttf is not a valid TrueType font".to_string())
}

/// Width of every figure (px; the SVG's user units are the same pixels).
pub const WIDTH: u32 = 1200;
/// Height of a figure of up to three panels (px).
pub const MIN_HEIGHT: u32 = 900;
/// Height per panel beyond three (px), so that panels stay legible for many joints.
const PANEL_HEIGHT: u32 = 280;
/// Width of one column of a figure drawn in columns (px).
pub const COLUMN_WIDTH: u32 = 800;
/// Height of one row of a figure drawn in columns (px).
pub const ROW_HEIGHT: u32 = 560;

/// The size of a figure of `panels` panels: [`WIDTH`] × max([`MIN_HEIGHT`],
/// 60 + 280·panels).
pub fn size_for(panels: usize) -> (u32, u32) {
    let panels = u32::try_from(panels).unwrap_or(u32::MAX / PANEL_HEIGHT);
    (
        WIDTH,
        MIN_HEIGHT.max(60u32.saturating_add(PANEL_HEIGHT.saturating_mul(panels))),
    )
}

/// How an axis maps data to the plot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Scale {
    /// As is.
    Linear,
    /// log₁₀; values ≤ 0 are left out. Ticks at powers of ten.
    Log,
    /// A percentile p ∈ [0, 1) at log₁₀ 1/(1 − p), as HdrHistogram's plotter draws
    /// it, so that the tail (99 %, 99.9 %, …) gets as much room as the body.
    /// Ticks labelled 0 %, 90 %, 99 %, 99.9 %, …
    Percentile,
}

impl Scale {
    fn map(self, v: f64) -> Option<f64> {
        let m = match self {
            Scale::Linear => v,
            Scale::Log if v > 0.0 => v.log10(),
            Scale::Log => return None,
            Scale::Percentile if (0.0..1.0).contains(&v) => -(1.0 - v).log10(),
            Scale::Percentile => return None,
        };
        m.is_finite().then_some(m)
    }

    /// The tick label of a mapped coordinate, without float noise; empty between
    /// the decades of the logarithmic scales.
    pub(crate) fn label(self, x: f64) -> String {
        let decade = x.round();
        let on_decade = (x - decade).abs() < 1e-9;
        match self {
            Scale::Linear => {
                let s = format!("{x:.6}");
                let s = s.trim_end_matches('0').trim_end_matches('.');
                if s == "-0" { "0".into() } else { s.into() }
            }
            Scale::Log if on_decade => {
                let k = decade as i32;
                if (-3..=4).contains(&k) {
                    let s = format!("{:.3}", 10f64.powi(k));
                    s.trim_end_matches('0').trim_end_matches('.').to_string()
                } else {
                    format!("1e{k}")
                }
            }
            Scale::Percentile if on_decade => {
                let k = decade as i32;
                if k <= 0 {
                    "0%".into()
                } else {
                    // 1 − 10^−k as a percentage: 90 %, 99 %, 99.9 %, …
                    let nines = "9".repeat((k as usize).saturating_sub(2));
                    if k == 1 {
                        "90%".into()
                    } else if nines.is_empty() {
                        "99%".into()
                    } else {
                        format!("99.{nines}%")
                    }
                }
            }
            Scale::Log | Scale::Percentile => String::new(),
        }
    }
}

/// How a series is drawn.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Style {
    /// A solid line of this width.
    Line(u32),
    /// A dashed line of this width.
    Dashed(u32),
    /// Filled circles of this radius, no line.
    Points(u32),
    /// Open circles of this radius, no line: visible around a filled point drawn at
    /// the same place.
    Rings(u32),
    /// A staircase through the points (the value holds until the next point).
    Step(u32),
}

/// One curve of a panel.
#[derive(Debug, Clone)]
pub struct Series {
    /// Legend entry; `None` to leave it out of the legend.
    pub label: Option<String>,
    /// Data (x, y), unmapped.
    pub points: Vec<(f64, f64)>,
    /// Colour.
    pub color: RGBColor,
    /// Line or marker style.
    pub style: Style,
}

impl Series {
    /// A labelled series.
    pub fn new(
        label: impl Into<String>,
        points: Vec<(f64, f64)>,
        color: RGBColor,
        style: Style,
    ) -> Self {
        Series {
            label: Some(label.into()),
            points,
            color,
            style,
        }
    }
}

/// A filled rectangle in data coordinates (x₀, x₁, y₀, y₁).
#[derive(Debug, Clone, Copy)]
pub struct Bar {
    /// Left, right, bottom, top.
    pub rect: (f64, f64, f64, f64),
    /// Fill colour.
    pub color: RGBColor,
}

/// One chart of a figure.
#[derive(Debug, Clone)]
pub struct Panel {
    /// Caption above the chart.
    pub title: String,
    /// x axis description, with unit.
    pub x_label: String,
    /// y axis description, with unit.
    pub y_label: String,
    /// x scale.
    pub x_scale: Scale,
    /// y scale.
    pub y_scale: Scale,
    /// Curves.
    pub series: Vec<Series>,
    /// Rectangles, drawn below the curves.
    pub bars: Vec<Bar>,
    /// Fixed x range (unmapped), else from the data.
    pub x_range: Option<(f64, f64)>,
    /// Fixed y range (unmapped), else from the data.
    pub y_range: Option<(f64, f64)>,
    /// Names of the integer y positions 0, 1, 2, … (e.g. `slave 1`), replacing the
    /// numeric y ticks.
    pub y_names: Option<Vec<String>>,
    /// Whether the solid lines of the panel each get their own dash pattern, in
    /// order (solid, long dashes, short dashes, dots, …): curves that coincide
    /// (slaves whose errors agree) stay distinguishable where colour alone would
    /// show only the last one drawn.
    pub distinguish: bool,
}

impl Panel {
    /// A linear panel with no data yet.
    pub fn new(
        title: impl Into<String>,
        x_label: impl Into<String>,
        y_label: impl Into<String>,
    ) -> Self {
        Panel {
            title: title.into(),
            x_label: x_label.into(),
            y_label: y_label.into(),
            x_scale: Scale::Linear,
            y_scale: Scale::Linear,
            series: Vec::new(),
            bars: Vec::new(),
            x_range: None,
            y_range: None,
            y_names: None,
            distinguish: false,
        }
    }

    /// The mapped range of one axis: the fixed range if set, else the data's, padded
    /// by 5 % and widened when the data are constant (a chart needs a nonzero span).
    fn range(&self, axis: usize) -> (f64, f64) {
        let (scale, fixed) = if axis == 0 {
            (self.x_scale, self.x_range)
        } else {
            (self.y_scale, self.y_range)
        };
        if let Some((a, b)) = fixed
            && let (Some(a), Some(b)) = (scale.map(a), scale.map(b))
            && b > a
        {
            return (a, b);
        }
        let coord = |p: &(f64, f64)| if axis == 0 { p.0 } else { p.1 };
        let bar_coords = self.bars.iter().flat_map(|b| {
            if axis == 0 {
                [b.rect.0, b.rect.1]
            } else {
                [b.rect.2, b.rect.3]
            }
        });
        let (lo, hi) = self
            .series
            .iter()
            .flat_map(|s| s.points.iter().map(coord))
            .chain(bar_coords)
            .filter_map(|v| scale.map(v))
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
                (lo.min(v), hi.max(v))
            });
        if !lo.is_finite() || !hi.is_finite() {
            return (0.0, 1.0);
        }
        if scale == Scale::Percentile {
            // From 0 % to the next decade of nines past the deepest row.
            return (0.0, hi.ceil().max(1.0));
        }
        if hi - lo < 1e-12 * lo.abs().max(1.0) {
            let w = if scale == Scale::Log {
                0.5
            } else {
                lo.abs().max(1e-3) * 0.1
            };
            return (lo - w, hi + w);
        }
        let pad = 0.05 * (hi - lo);
        if scale == Scale::Log {
            // Whole decades plus a margin, so that a curve or threshold on a decade
            // is not drawn on the frame.
            return (lo.floor() - pad.min(0.1), hi.ceil() + pad.min(0.1));
        }
        (lo - pad, hi + pad)
    }
}

/// A figure: a title, one legend for all its panels, and the panels in a grid.
#[derive(Debug, Clone)]
pub struct Figure {
    /// File name without extension (`positions` → positions.svg, positions.png).
    pub stem: String,
    /// Title above all panels.
    pub title: String,
    /// Panels, row by row.
    pub panels: Vec<Panel>,
    /// Panels per row: 1 stacks them; 2 sets joints (a) and (b) side by side, as
    /// the paper does.
    pub columns: usize,
}

/// One entry of a figure's legend: the label and how its series is drawn.
#[derive(Debug, Clone, PartialEq)]
struct LegendEntry {
    label: String,
    color: RGBColor,
    look: Look,
}

/// Legend entries per row at a figure width of `width` px.
fn legend_per_row(width: u32) -> usize {
    ((width.saturating_sub(40)) / LEGEND_ENTRY_WIDTH).max(1) as usize
}

/// Width of one legend entry (px): a line sample and a label of ~30 characters.
const LEGEND_ENTRY_WIDTH: u32 = 380;
/// Height of one row of the legend (px).
const LEGEND_ROW_HEIGHT: u32 = 26;

impl Figure {
    /// Panels per row, within 1 ..= the number of panels.
    fn grid_columns(&self) -> usize {
        self.columns.clamp(1, self.panels.len().max(1))
    }

    /// The figure's size in pixels: [`WIDTH`] for one column, [`COLUMN_WIDTH`] per
    /// column past one; the panels' rows, and the legend's.
    pub fn size(&self) -> (u32, u32) {
        let columns = self.grid_columns();
        let px = |k: usize, each: u32| u32::try_from(k).unwrap_or(1).saturating_mul(each);
        let (w, h) = match columns {
            1 => size_for(self.panels.len()),
            c => (
                px(c, COLUMN_WIDTH),
                60u32.saturating_add(px(self.panels.len().div_ceil(c), ROW_HEIGHT)),
            ),
        };
        (w, h.saturating_add(self.legend_height(w)))
    }

    /// Every labelled series once (the first of each label), in panel order: one
    /// legend for the figure, outside every plot, so that it never covers data.
    fn legend(&self) -> Vec<LegendEntry> {
        let mut out: Vec<LegendEntry> = Vec::new();
        for p in &self.panels {
            for (k, s) in p.series.iter().enumerate() {
                if let Some(label) = &s.label
                    && !out.iter().any(|e| &e.label == label)
                {
                    out.push(LegendEntry {
                        label: label.clone(),
                        color: s.color,
                        look: p.look(k),
                    });
                }
            }
        }
        out
    }

    /// Height of the legend band at width `w` (0 without labels).
    fn legend_height(&self, w: u32) -> u32 {
        let n = self.legend().len();
        if n == 0 {
            return 0;
        }
        let rows = u32::try_from(n.div_ceil(legend_per_row(w))).unwrap_or(1);
        12 + rows.saturating_mul(LEGEND_ROW_HEIGHT)
    }

    /// Writes `<stem>.svg` and `<stem>.png` into `dir`; returns both paths.
    pub fn render(&self, dir: &Path) -> Result<[PathBuf; 2], String> {
        let size = self.size();
        let svg_path = dir.join(format!("{}.svg", self.stem));
        let png_path = dir.join(format!("{}.png", self.stem));
        let mut svg = String::new();
        {
            let root = SVGBackend::with_string(&mut svg, size).into_drawing_area();
            self.draw(&root)
                .map_err(|e| format!("cannot draw {}: {e}", svg_path.display()))?;
        }
        std::fs::write(&svg_path, svg)
            .map_err(|e| format!("cannot write {}: {e}", svg_path.display()))?;
        {
            let root = BitMapBackend::new(&png_path, size).into_drawing_area();
            self.draw(&root)
                .map_err(|e| format!("cannot write {}: {e}", png_path.display()))?;
        }
        Ok([svg_path, png_path])
    }

    fn draw<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, Shift>,
    ) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
        root.fill(&WHITE)?;
        let body = root.titled(&self.title, (FONT, 30).into_font().color(&BLACK))?;
        let (w, _) = body.dim_in_pixel();
        let band = self.legend_height(w);
        let (legend, body) = body.split_vertically(band);
        draw_legend(&legend, &self.legend())?;
        if !self.panels.is_empty() {
            let columns = self.grid_columns();
            let rows = self.panels.len().div_ceil(columns);
            let areas = body.split_evenly((rows, columns));
            for (panel, area) in self.panels.iter().zip(&areas) {
                draw_panel(panel, area)?;
            }
        }
        root.present()
    }
}

/// The legend band: entries left to right, row by row, each a sample of its line or
/// marker and its label.
fn draw_legend<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    entries: &[LegendEntry],
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    if entries.is_empty() {
        return Ok(());
    }
    let (w, _) = area.dim_in_pixel();
    let per_row = legend_per_row(w);
    let row_h = LEGEND_ROW_HEIGHT as i32;
    let entry_w = LEGEND_ENTRY_WIDTH as i32;
    let used = i32::try_from(per_row.min(entries.len())).unwrap_or(1) * entry_w;
    let left = ((w as i32 - used) / 2).max(10);
    for (n, e) in entries.iter().enumerate() {
        let (row, col) = ((n / per_row) as i32, (n % per_row) as i32);
        let (x, y) = (left + col * entry_w, 6 + row * row_h + row_h / 2);
        let c = e.color;
        match e.look {
            Look::Solid(wd) => area.draw(&PathElement::new(
                vec![(x, y), (x + 40, y)],
                c.stroke_width(wd),
            ))?,
            Look::Dashes(wd, on, off) => area.draw(&DashedPathElement::new(
                vec![(x, y), (x + 40, y)],
                on,
                off,
                c.stroke_width(wd),
            ))?,
            Look::Dots(r) => area.draw(&Circle::new((x + 20, y), r.max(4), c.filled()))?,
            Look::Rings(r) => area.draw(&Circle::new((x + 20, y), r.max(4), c.stroke_width(2)))?,
        }
        area.draw(&Text::new(
            e.label.clone(),
            (x + 50, y - 9),
            (FONT, 17).into_font().color(&BLACK),
        ))?;
    }
    Ok(())
}

/// How a series is drawn once the panel's choices are applied.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Look {
    /// A solid line of this width (px).
    Solid(u32),
    /// Dashes: width, dash, gap (px).
    Dashes(u32, u32, u32),
    /// Filled circles of this radius.
    Dots(u32),
    /// Open circles of this radius.
    Rings(u32),
}

/// The dash patterns (dash, gap in px) the solid lines of a distinguishing panel
/// take in order, after the first, which stays solid.
const PATTERNS: [(u32, u32); 4] = [(14, 6), (6, 5), (2, 5), (20, 5)];

/// Lines are drawn one pixel wider than asked: the thinnest line of the report is
/// 2 px, thick enough to see and to tell its colour at 1200 px.
const WIDEN: u32 = 1;

impl Panel {
    /// How series `k` is drawn: its style, widened, and under
    /// [`Panel::distinguish`] the n-th solid line's pattern.
    fn look(&self, k: usize) -> Look {
        let Some(s) = self.series.get(k) else {
            return Look::Solid(2);
        };
        match s.style {
            Style::Line(w) | Style::Step(w) => {
                let n = self.series[..k]
                    .iter()
                    .filter(|x| matches!(x.style, Style::Line(_) | Style::Step(_)))
                    .count();
                match (self.distinguish, n) {
                    (true, n) if n > 0 => {
                        let (on, off) = PATTERNS[(n - 1) % PATTERNS.len()];
                        Look::Dashes(w + WIDEN, on, off)
                    }
                    _ => Look::Solid(w + WIDEN),
                }
            }
            Style::Dashed(w) => Look::Dashes(w + WIDEN, 10, 6),
            Style::Points(r) => Look::Dots(r),
            Style::Rings(r) => Look::Rings(r),
        }
    }
}

/// Splits mapped points into runs of consecutive drawable points, so that a value the
/// scale cannot show (≤ 0 on a log axis) breaks the line instead of bridging it.
fn segments(points: &[(f64, f64)], xs: Scale, ys: Scale) -> Vec<Vec<(f64, f64)>> {
    let mut out = vec![Vec::new()];
    for &(x, y) in points {
        match (xs.map(x), ys.map(y)) {
            (Some(x), Some(y)) => out.last_mut().map_or((), |s| s.push((x, y))),
            _ => {
                if out.last().is_some_and(|s| !s.is_empty()) {
                    out.push(Vec::new());
                }
            }
        }
    }
    out.retain(|s| !s.is_empty());
    out
}

/// A staircase through `pts`: each value holds until the next point's x.
fn staircase(pts: &[(f64, f64)]) -> Vec<(f64, f64)> {
    let mut out = Vec::with_capacity(2 * pts.len());
    for w in pts.windows(2) {
        out.push(w[0]);
        out.push((w[1].0, w[0].1));
    }
    out.extend(pts.last());
    out
}

fn draw_panel<DB: DrawingBackend>(
    panel: &Panel,
    area: &DrawingArea<DB, Shift>,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let (x0, x1) = panel.range(0);
    let (y0, y1) = panel.range(1);
    let mut chart = ChartBuilder::on(area)
        .caption(&panel.title, (FONT, 22))
        .margin(12)
        .margin_right(50)
        .x_label_area_size(50)
        .y_label_area_size(90)
        .build_cartesian_2d(x0..x1, y0..y1)?;

    let xs = panel.x_scale;
    let ys = panel.y_scale;
    let x_fmt = move |x: &f64| xs.label(*x);
    let names = panel.y_names.clone();
    let y_fmt = move |y: &f64| match &names {
        Some(names) => {
            let k = y.round();
            if (y - k).abs() < 1e-6 && k >= 0.0 {
                names.get(k as usize).cloned().unwrap_or_default()
            } else {
                String::new()
            }
        }
        None => ys.label(*y),
    };
    let decades = |lo: f64, hi: f64| ((hi - lo).round() as usize + 1).clamp(2, 12);
    let mut mesh = chart.configure_mesh();
    mesh.x_desc(panel.x_label.as_str())
        .y_desc(panel.y_label.as_str())
        .label_style((FONT, 16))
        .axis_desc_style((FONT, 18))
        .max_light_lines(1)
        .light_line_style(RGBColor(240, 240, 240))
        .bold_line_style(RGBColor(200, 200, 200))
        .x_label_formatter(&x_fmt)
        .y_label_formatter(&y_fmt);
    if xs != Scale::Linear {
        mesh.x_labels(decades(x0, x1));
    }
    if let Some(n) = &panel.y_names {
        // One tick per name position within the range.
        mesh.y_labels(((y1 - y0).ceil() as usize + 1).max(n.len().min(40)));
    } else if ys != Scale::Linear {
        mesh.y_labels(decades(y0, y1));
    }
    mesh.draw()?;

    for b in &panel.bars {
        let (l, r, bo, t) = b.rect;
        if let (Some(l), Some(r), Some(bo), Some(t)) = (xs.map(l), xs.map(r), ys.map(bo), ys.map(t))
        {
            chart.draw_series(std::iter::once(Rectangle::new(
                [(l, bo), (r, t)],
                b.color.mix(0.55).filled(),
            )))?;
        }
    }

    for (k, s) in panel.series.iter().enumerate() {
        let color = s.color;
        let step = matches!(s.style, Style::Step(_));
        let look = panel.look(k);
        for seg in segments(&s.points, xs, ys) {
            let seg = if step { staircase(&seg) } else { seg };
            match look {
                Look::Solid(w) => {
                    chart.draw_series(LineSeries::new(seg, color.stroke_width(w)))?;
                }
                Look::Dashes(w, on, off) => {
                    chart.draw_series(DashedLineSeries::new(
                        seg,
                        on,
                        off,
                        color.stroke_width(w),
                    ))?;
                }
                Look::Dots(r) => {
                    chart
                        .draw_series(seg.into_iter().map(|p| Circle::new(p, r, color.filled())))?;
                }
                Look::Rings(r) => {
                    chart.draw_series(
                        seg.into_iter()
                            .map(|p| Circle::new(p, r, color.stroke_width(2))),
                    )?;
                }
            }
        }
    }
    Ok(())
}

/// A protocol's colour and line, by its place in a comparison (`teleop compare`,
/// `teleop sweep`): the first solid blue, the second dashed orange, so that where
/// the curves coincide the dashes still show over the solid line.
pub(crate) fn protocol_look(k: usize, width: u32) -> (RGBColor, Style) {
    match k {
        0 => (RGBColor(31, 119, 180), Style::Line(width)),
        _ => (RGBColor(230, 110, 0), Style::Dashed(width)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentile_scale_puts_nines_on_decades() {
        let s = Scale::Percentile;
        assert_eq!(s.map(0.0), Some(0.0));
        assert!((s.map(0.99).unwrap_or(f64::NAN) - 2.0).abs() < 1e-12);
        assert_eq!(s.map(1.0), None, "the 100 % row has no finite position");
        assert_eq!(s.label(0.0), "0%");
        assert_eq!(s.label(1.0), "90%");
        assert_eq!(s.label(2.0), "99%");
        assert_eq!(s.label(4.0), "99.99%");
        assert_eq!(s.label(1.5), "");
    }

    #[test]
    fn log_scale_labels_decades_and_skips_non_positive() {
        assert_eq!(Scale::Log.map(-1.0), None);
        assert_eq!(Scale::Log.label(-2.0), "0.01");
        assert_eq!(Scale::Log.label(1.0), "10");
        assert_eq!(Scale::Log.label(-6.0), "1e-6");
        assert_eq!(Scale::Linear.label(0.25), "0.25");
    }

    #[test]
    fn segments_break_at_unmappable_points() {
        let pts = [(1.0, 1.0), (2.0, 0.0), (3.0, 10.0), (4.0, 100.0)];
        let segs = segments(&pts, Scale::Linear, Scale::Log);
        assert_eq!(segs, vec![vec![(1.0, 0.0)], vec![(3.0, 1.0), (4.0, 2.0)]]);
    }

    #[test]
    fn staircase_holds_each_value() {
        let s = staircase(&[(0.0, 1.0), (1.0, 2.0), (3.0, 0.0)]);
        assert_eq!(
            s,
            vec![(0.0, 1.0), (1.0, 1.0), (1.0, 2.0), (3.0, 2.0), (3.0, 0.0)]
        );
    }

    #[test]
    fn ranges_pad_data_and_widen_constants() {
        let mut p = Panel::new("t", "x", "y");
        p.series.push(Series::new(
            "a",
            vec![(0.0, 5.0), (10.0, 5.0)],
            BLACK,
            Style::Line(1),
        ));
        let (lo, hi) = p.range(0);
        assert!(lo < 0.0 && hi > 10.0);
        let (lo, hi) = p.range(1);
        assert!(lo < 5.0 && hi > 5.0);
    }

    #[test]
    fn sizes_grow_only_past_three_panels() {
        assert_eq!(size_for(1), (WIDTH, MIN_HEIGHT));
        assert_eq!(size_for(3), (WIDTH, MIN_HEIGHT));
        assert_eq!(size_for(4), (WIDTH, 60 + 4 * 280));
    }
}
