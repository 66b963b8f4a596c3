//! sweep.svg and sweep.png: the swept metric beside the certified region.
//!
//! Two parameters: per protocol a heat map of the metric over the grid (one cell per
//! point, a colour scale shared by the protocols so that their maps compare), with
//! the certified region's boundary drawn on it, as Jitterbug draws its cost surfaces
//! with a stability boundary; diverged and unsettled points in greys. One parameter:
//! the metric against it, a line per protocol, certified points filled and the
//! others open — drawn by `teleop report`'s renderer.

use super::axis::Axis;
use super::{Metric, Outcome};
use crate::report_cmd::figure::{FONT, Figure, Panel, Scale, Series, Style, protocol_look};
use crate::report_cmd::markdown::num;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;
use teleop_common::config::ProtocolKind;

/// Diverged points.
const DIVERGED: RGBColor = RGBColor(90, 90, 90);
/// Points with no settling time (not settled by the end).
const UNSETTLED: RGBColor = RGBColor(200, 200, 200);
/// The certified region's boundary.
const BOUNDARY: RGBColor = RGBColor(0, 0, 0);

/// Viridis at six stops, interpolated linearly: perceptually ordered and readable in
/// grey, so that low cost (dark) to high (yellow) reads without a legend hunt.
const STOPS: [(u8, u8, u8); 6] = [
    (68, 1, 84),
    (65, 68, 135),
    (42, 120, 142),
    (34, 168, 132),
    (122, 209, 81),
    (253, 231, 37),
];

fn colormap(u: f64) -> RGBColor {
    let u = u.clamp(0.0, 1.0) * (STOPS.len() - 1) as f64;
    let k = (u.floor() as usize).min(STOPS.len() - 2);
    let f = u - k as f64;
    let mix = |a: u8, b: u8| (f64::from(a) + (f64::from(b) - f64::from(a)) * f).round() as u8;
    let (a, b) = (STOPS[k], STOPS[k + 1]);
    RGBColor(mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2))
}

/// How metric values map to [0, 1]: log₁₀ when they span more than a decade (costs
/// do, across a stability boundary), else linear.
#[derive(Debug, Clone, Copy)]
struct ColorScale {
    lo: f64,
    hi: f64,
    log: bool,
}

impl ColorScale {
    fn of(values: impl Iterator<Item = f64>) -> Option<ColorScale> {
        let (lo, hi) = values
            .filter(|v| v.is_finite())
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
                (lo.min(v), hi.max(v))
            });
        if !lo.is_finite() {
            return None;
        }
        let log = lo > 0.0 && hi / lo > 10.0;
        Some(ColorScale { lo, hi, log })
    }

    fn unit(&self, v: f64) -> f64 {
        let (lo, hi, v) = match self.log {
            true => (self.lo.log10(), self.hi.log10(), v.log10()),
            false => (self.lo, self.hi, v),
        };
        if hi > lo { (v - lo) / (hi - lo) } else { 0.5 }
    }

    fn value(&self, u: f64) -> f64 {
        match self.log {
            true => 10f64.powf(self.lo.log10() + u * (self.hi.log10() - self.lo.log10())),
            false => self.lo + u * (self.hi - self.lo),
        }
    }
}

fn metric_label(m: Metric) -> &'static str {
    match m {
        Metric::Cost => "cost ∫Σ|e_i|² dt (rad²·s)",
        Metric::Settling => "settling time (s)",
    }
}

/// The span of grid cell `k` in cell coordinates.
fn cell(k: usize) -> (f64, f64) {
    (k as f64 - 0.5, k as f64 + 0.5)
}

/// The grid value at cell coordinate `v` when `v` is a cell's centre, else nothing
/// (the ticks between cells).
fn grid_label(values: &[f64], v: f64) -> String {
    let k = v.round();
    if (v - k).abs() > 1e-6 || k < 0.0 {
        return String::new();
    }
    values
        .get(k as usize)
        .map_or(String::new(), |&x| Scale::Linear.label(x))
}

/// Writes `sweep.svg` and `sweep.png` into `dir`.
pub fn render(
    dir: &Path,
    scenario: &str,
    axes: &[Axis],
    protocols: &[ProtocolKind],
    rows: &[Outcome],
    metric: Metric,
) -> Result<(), String> {
    match axes {
        [x] => line_figure(scenario, x, protocols, rows, metric)
            .render(dir)
            .map(|_| ()),
        [x, y] => {
            let size = (800 * protocols.len() as u32 + 160, 760);
            let svg_path = dir.join("sweep.svg");
            let png_path = dir.join("sweep.png");
            let mut svg = String::new();
            {
                let root = SVGBackend::with_string(&mut svg, size).into_drawing_area();
                draw_maps(&root, scenario, (x, y), protocols, rows, metric)
                    .map_err(|e| format!("cannot draw {}: {e}", svg_path.display()))?;
            }
            std::fs::write(&svg_path, svg)
                .map_err(|e| format!("cannot write {}: {e}", svg_path.display()))?;
            let root = BitMapBackend::new(&png_path, size).into_drawing_area();
            draw_maps(&root, scenario, (x, y), protocols, rows, metric)
                .map_err(|e| format!("cannot write {}: {e}", png_path.display()))
        }
        _ => Ok(()),
    }
}

/// One parameter: the metric against it per protocol.
fn line_figure(
    scenario: &str,
    x: &Axis,
    protocols: &[ProtocolKind],
    rows: &[Outcome],
    metric: Metric,
) -> Figure {
    let mut p = Panel::new(
        format!(
            "{} against {} (filled: certified, open: not; gaps: diverged{})",
            metric_label(metric),
            x.param.name(),
            if metric == Metric::Settling {
                " or not settled"
            } else {
                ""
            }
        ),
        x.param.label(),
        metric_label(metric),
    );
    for (k, &proto) in protocols.iter().enumerate() {
        let (color, style) = protocol_look(k, 3);
        let mine: Vec<&Outcome> = rows.iter().filter(|r| r.protocol == proto).collect();
        let at = |r: &Outcome| (r.values[0], r.metric(metric).unwrap_or(f64::NAN));
        let name = proto.as_str().to_uppercase();
        p.series.push(Series::new(
            name.clone(),
            mine.iter().map(|r| at(r)).collect(),
            color,
            style,
        ));
        let (yes, no): (Vec<&Outcome>, Vec<&Outcome>) = mine.iter().partition(|r| r.certified);
        p.series.push(Series {
            label: None,
            points: yes.iter().map(|r| at(r)).collect(),
            color,
            style: Style::Points(6),
        });
        p.series.push(Series {
            label: None,
            points: no.iter().map(|r| at(r)).collect(),
            color,
            style: Style::Rings(7),
        });
    }
    Figure {
        columns: 1,
        stem: "sweep".into(),
        title: format!("{scenario}: sweep of {}", x.param.name()),
        panels: vec![p],
    }
}

fn draw_maps<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    scenario: &str,
    (x, y): (&Axis, &Axis),
    protocols: &[ProtocolKind],
    rows: &[Outcome],
    metric: Metric,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    root.fill(&WHITE)?;
    let title = format!(
        "{scenario}: {} over {} × {}",
        metric_label(metric),
        x.param.name(),
        y.param.name()
    );
    let body = root.titled(&title, (FONT, 28).into_font().color(&BLACK))?;
    let (maps, rest) = body.split_horizontally(800 * protocols.len() as u32);
    let (bar, _) = rest.split_vertically(620);
    let (maps, key) = maps.split_vertically(620);
    let scale = ColorScale::of(rows.iter().filter_map(|r| r.metric(metric)));
    let areas = maps.split_evenly((1, protocols.len().max(1)));
    let (nx, ny) = (x.values.len(), y.values.len());
    for (area, &proto) in areas.iter().zip(protocols) {
        let mine: Vec<&Outcome> = rows.iter().filter(|r| r.protocol == proto).collect();
        // In cell indices, so that every tick sits on a grid value.
        let mut chart = ChartBuilder::on(area)
            .caption(proto.as_str().to_uppercase(), (FONT, 24))
            .margin(14)
            .margin_right(30)
            .x_label_area_size(56)
            .y_label_area_size(90)
            .build_cartesian_2d(-0.5..nx as f64 - 0.5, -0.5..ny as f64 - 0.5)?;
        let x_fmt = |v: &f64| grid_label(&x.values, *v);
        let y_fmt = |v: &f64| grid_label(&y.values, *v);
        chart
            .configure_mesh()
            .disable_mesh()
            .x_desc(x.param.label())
            .y_desc(y.param.label())
            .label_style((FONT, 16))
            .axis_desc_style((FONT, 18))
            .x_labels(nx.clamp(2, 12))
            .y_labels(ny.clamp(2, 12))
            .x_label_formatter(&x_fmt)
            .y_label_formatter(&y_fmt)
            .draw()?;
        // Row-major: the point of (i, j) is the i-th x value's j-th y value.
        let at = |i: usize, j: usize| mine.get(i * ny + j).copied();
        let label_cells = nx <= 12 && ny <= 12;
        for i in 0..nx {
            for j in 0..ny {
                let Some(r) = at(i, j) else { continue };
                let (l, rt) = cell(i);
                let (b, t) = cell(j);
                let fill = match (r.diverged, r.metric(metric), scale) {
                    (true, ..) => DIVERGED,
                    (false, Some(v), Some(s)) => colormap(s.unit(v)),
                    _ => UNSETTLED,
                };
                chart.draw_series(std::iter::once(Rectangle::new(
                    [(l, b), (rt, t)],
                    fill.filled(),
                )))?;
                if label_cells {
                    let text = match (r.diverged, r.metric(metric)) {
                        (true, _) => "diverged".to_string(),
                        (false, Some(v)) => num(v),
                        (false, None) => "not settled".to_string(),
                    };
                    let light = fill.0 as u32 * 3 + fill.1 as u32 * 6 + fill.2 as u32 > 1200;
                    let color = if light { BLACK } else { WHITE };
                    let style = (FONT, 15).into_font().color(&color).pos(
                        plotters::style::text_anchor::Pos::new(
                            plotters::style::text_anchor::HPos::Center,
                            plotters::style::text_anchor::VPos::Center,
                        ),
                    );
                    chart.draw_series(std::iter::once(Text::new(
                        text,
                        ((l + rt) / 2.0, (b + t) / 2.0),
                        style,
                    )))?;
                }
            }
        }
        // The certified region's boundary: every edge between a certified cell and
        // an uncertified one or the grid's edge.
        let certified = |i: isize, j: isize| -> bool {
            i >= 0
                && j >= 0
                && (i as usize) < nx
                && (j as usize) < ny
                && at(i as usize, j as usize).is_some_and(|r| r.certified)
        };
        let mut edges = Vec::new();
        for i in 0..nx as isize {
            for j in 0..ny as isize {
                if !certified(i, j) {
                    continue;
                }
                let (l, r) = cell(i as usize);
                let (b, t) = cell(j as usize);
                if !certified(i - 1, j) {
                    edges.push(vec![(l, b), (l, t)]);
                }
                if !certified(i + 1, j) {
                    edges.push(vec![(r, b), (r, t)]);
                }
                if !certified(i, j - 1) {
                    edges.push(vec![(l, b), (r, b)]);
                }
                if !certified(i, j + 1) {
                    edges.push(vec![(l, t), (r, t)]);
                }
            }
        }
        for e in edges {
            chart.draw_series(std::iter::once(PathElement::new(
                e,
                BOUNDARY.stroke_width(4),
            )))?;
        }
    }
    key.draw(&Text::new(
        "thick black outline: the certified region (teleop certify check); dark grey: diverged; light grey: not settled",
        (100, 40),
        (FONT, 18).into_font().color(&BLACK),
    ))?;
    if let Some(s) = scale {
        draw_color_bar(&bar, s, metric)?;
    }
    root.present()
}

/// The colour scale at the right: a column of colours with its values.
fn draw_color_bar<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    s: ColorScale,
    metric: Metric,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let (top, bottom, left, width) = (60i32, 560i32, 20i32, 30i32);
    let steps = 100;
    for k in 0..steps {
        let u0 = k as f64 / steps as f64;
        let y_hi = bottom - ((bottom - top) as f64 * (k + 1) as f64 / steps as f64) as i32;
        let y_lo = bottom - ((bottom - top) as f64 * u0) as i32;
        area.draw(&Rectangle::new(
            [(left, y_hi), (left + width, y_lo)],
            colormap(u0 + 0.5 / steps as f64).filled(),
        ))?;
    }
    area.draw(&Rectangle::new(
        [(left, top), (left + width, bottom)],
        BLACK.stroke_width(1),
    ))?;
    for k in 0..=4 {
        let u = k as f64 / 4.0;
        let y = bottom - ((bottom - top) as f64 * u) as i32;
        area.draw(&Text::new(
            num(s.value(u)),
            (left + width + 6, y - 8),
            (FONT, 15).into_font().color(&BLACK),
        ))?;
    }
    let what = match (metric, s.log) {
        (Metric::Cost, true) => "cost (log)",
        (Metric::Cost, false) => "cost",
        (Metric::Settling, true) => "settling s (log)",
        (Metric::Settling, false) => "settling (s)",
    };
    area.draw(&Text::new(
        what,
        (left - 10, top - 30),
        (FONT, 16).into_font().color(&BLACK),
    ))
}
