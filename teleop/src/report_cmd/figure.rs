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

    /// The tick label of a mapped coordinate; empty between the decades of the
    /// logarithmic scales.
    fn label(self, x: f64) -> String {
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

/// Where a panel's legend goes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Legend {
    /// The corner that covers the fewest data points (see [`Panel::auto_legend`]):
    /// the curves' shapes differ from run to run, so no fixed corner stays clear.
    Auto,
    /// Top left corner (where percentile curves, rising to the right, leave room).
    UpperLeft,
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
    /// Legend placement.
    pub legend: Legend,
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
            legend: Legend::Auto,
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

impl Panel {
    /// The legend corner over the fewest points: each corner's box is 40 % of the
    /// width and as tall as the legend's rows; ties go to the upper right, then upper
    /// left, lower right, lower left.
    fn auto_legend(&self, (x0, x1): (f64, f64), (y0, y1): (f64, f64)) -> SeriesLabelPosition {
        let rows = self.series.iter().filter(|s| s.label.is_some()).count() as f64;
        let h = ((rows * 0.08) + 0.06).min(0.9) * (y1 - y0);
        let w = 0.4 * (x1 - x0);
        let corners = [
            (SeriesLabelPosition::UpperRight, x1 - w, x1, y1 - h, y1),
            (SeriesLabelPosition::UpperLeft, x0, x0 + w, y1 - h, y1),
            (SeriesLabelPosition::LowerRight, x1 - w, x1, y0, y0 + h),
            (SeriesLabelPosition::LowerLeft, x0, x0 + w, y0, y0 + h),
        ];
        let mut counts = [0usize; 4];
        let pts = self.series.iter().flat_map(|s| {
            s.points
                .iter()
                .filter_map(|&(x, y)| Some((self.x_scale.map(x)?, self.y_scale.map(y)?)))
        });
        let bars = self.bars.iter().filter_map(|b| {
            let (l, r, bo, t) = b.rect;
            Some((
                (self.x_scale.map(l)? + self.x_scale.map(r)?) / 2.0,
                (self.y_scale.map(bo)? + self.y_scale.map(t)?) / 2.0,
            ))
        });
        for (x, y) in pts.chain(bars) {
            for (k, c) in corners.iter().enumerate() {
                if (c.1..=c.2).contains(&x) && (c.3..=c.4).contains(&y) {
                    counts[k] += 1;
                }
            }
        }
        let best = (0..4).min_by_key(|&k| (counts[k], k)).unwrap_or(0);
        corners[best].0.clone()
    }
}

/// A figure: a title above panels stacked vertically.
#[derive(Debug, Clone)]
pub struct Figure {
    /// File name without extension (`positions` → positions.svg, positions.png).
    pub stem: String,
    /// Title above all panels.
    pub title: String,
    /// Panels, top to bottom.
    pub panels: Vec<Panel>,
}

impl Figure {
    /// The figure's size in pixels.
    pub fn size(&self) -> (u32, u32) {
        size_for(self.panels.len())
    }

    /// Writes `<stem>.svg` and `<stem>.png` into `dir`; returns both paths.
    pub fn render(&self, dir: &Path) -> Result<[PathBuf; 2], String> {
        self.render_in_columns(dir, 1)
    }

    /// [`Figure::render`] with the panels in `columns` columns, row by row (the
    /// paper sets its joints (a) and (b) side by side); each column
    /// [`COLUMN_WIDTH`] px wide past one, each row [`ROW_HEIGHT`] px tall.
    pub fn render_in_columns(&self, dir: &Path, columns: usize) -> Result<[PathBuf; 2], String> {
        let columns = columns.clamp(1, self.panels.len().max(1));
        let size = match columns {
            1 => self.size(),
            c => {
                let rows = self.panels.len().div_ceil(c);
                let px = |k: usize, each: u32| u32::try_from(k).unwrap_or(1).saturating_mul(each);
                (
                    px(c, COLUMN_WIDTH),
                    60u32.saturating_add(px(rows, ROW_HEIGHT)),
                )
            }
        };
        let svg_path = dir.join(format!("{}.svg", self.stem));
        let png_path = dir.join(format!("{}.png", self.stem));
        let mut svg = String::new();
        {
            let root = SVGBackend::with_string(&mut svg, size).into_drawing_area();
            self.draw(&root, columns)
                .map_err(|e| format!("cannot draw {}: {e}", svg_path.display()))?;
        }
        std::fs::write(&svg_path, svg)
            .map_err(|e| format!("cannot write {}: {e}", svg_path.display()))?;
        {
            let root = BitMapBackend::new(&png_path, size).into_drawing_area();
            self.draw(&root, columns)
                .map_err(|e| format!("cannot write {}: {e}", png_path.display()))?;
        }
        Ok([svg_path, png_path])
    }

    fn draw<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, Shift>,
        columns: usize,
    ) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
        root.fill(&WHITE)?;
        let body = root.titled(&self.title, (FONT, 30).into_font().color(&BLACK))?;
        if !self.panels.is_empty() {
            let rows = self.panels.len().div_ceil(columns);
            let areas = body.split_evenly((rows, columns));
            for (panel, area) in self.panels.iter().zip(&areas) {
                draw_panel(panel, area)?;
            }
        }
        root.present()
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

    let mut labelled = false;
    for s in &panel.series {
        let color = s.color;
        for (n, seg) in segments(&s.points, xs, ys).into_iter().enumerate() {
            let anno = match s.style {
                Style::Line(w) => chart.draw_series(LineSeries::new(seg, color.stroke_width(w)))?,
                Style::Step(w) => {
                    chart.draw_series(LineSeries::new(staircase(&seg), color.stroke_width(w)))?
                }
                Style::Dashed(w) => {
                    chart.draw_series(DashedLineSeries::new(seg, 10, 6, color.stroke_width(w)))?
                }
                Style::Points(r) => {
                    chart.draw_series(seg.into_iter().map(|p| Circle::new(p, r, color.filled())))?
                }
                Style::Rings(r) => chart.draw_series(
                    seg.into_iter()
                        .map(|p| Circle::new(p, r, color.stroke_width(2))),
                )?,
            };
            if n > 0 {
                continue;
            }
            let Some(label) = &s.label else { continue };
            labelled = true;
            let anno = anno.label(label.as_str());
            match s.style {
                Style::Line(w) | Style::Step(w) => {
                    anno.legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 28, y)], color.stroke_width(w.max(2)))
                    });
                }
                Style::Dashed(w) => {
                    anno.legend(move |(x, y)| {
                        DashedPathElement::new(
                            vec![(x, y), (x + 28, y)],
                            7,
                            4,
                            color.stroke_width(w.max(2)),
                        )
                    });
                }
                Style::Points(r) => {
                    anno.legend(move |(x, y)| Circle::new((x + 14, y), r.max(3), color.filled()));
                }
                Style::Rings(r) => {
                    anno.legend(move |(x, y)| {
                        Circle::new((x + 14, y), r.max(3), color.stroke_width(2))
                    });
                }
            }
        }
    }
    if labelled {
        let pos = match panel.legend {
            Legend::Auto => panel.auto_legend((x0, x1), (y0, y1)),
            Legend::UpperLeft => SeriesLabelPosition::UpperLeft,
        };
        chart
            .configure_series_labels()
            .position(pos)
            .label_font((FONT, 16))
            .background_style(WHITE.mix(0.85))
            .border_style(RGBColor(120, 120, 120))
            .margin(10)
            .legend_area_size(36)
            .draw()?;
    }
    Ok(())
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
