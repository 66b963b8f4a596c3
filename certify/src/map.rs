//! The certified region against the simulated one, over a grid of sampling interval h
//! (= MATI) × delay bound MAD (`teleop certify map`).
//!
//! Each cell gets the solver's verdict at (h, MAD) and a run of the deterministic
//! reference simulator (`teleop_common::sim`) of the base scenario with that h, that
//! MAD and a delay model that stays within it ([`CellDelay`]). A run is *converged* if
//! max_i |e_i|∞ settled below the simulator's threshold before the horizon, *slow* if
//! it is still above it at the end without diverging, *diverged* by the simulator's
//! own criterion. The certified boundary MATI_max(MAD) is drawn from a finer set of
//! bisections.

use std::fmt;
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Mutex, OnceLock};

use plotters::prelude::*;
use serde::Serialize;
use teleop_common::config::{ProtocolKind, Scenario};
use teleop_common::delay::DelayModel;
use teleop_common::sim::Simulation;

use crate::problem::Problem;
use crate::verdict::Verdict;

/// The grid: sampling intervals (each a whole multiple of the simulator's dt) and MADs.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Grid {
    /// h values, increasing, seconds.
    pub sampling: Vec<f64>,
    /// MAD values, increasing, seconds.
    pub mad: Vec<f64>,
}

/// Why a map could not be made.
#[derive(Debug, Clone, PartialEq)]
pub enum MapError {
    /// The grid's description is unusable; the message names the parameter.
    Grid(String),
    /// The scenario's protocol differs from the problem's.
    ProtocolMismatch,
    /// The solver refused a problem (a bug here, not a verdict).
    Solver(String),
    /// A worker thread panicked.
    Worker,
    /// Drawing or writing the plot failed.
    Plot(String),
}

impl fmt::Display for MapError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            MapError::Grid(m) => f.write_str(m),
            MapError::ProtocolMismatch => {
                f.write_str("the scenario's protocol differs from the certification problem's")
            }
            MapError::Solver(m) => write!(f, "the SDP solver refused the problem: {m}"),
            MapError::Worker => f.write_str("a worker thread panicked"),
            MapError::Plot(m) => write!(f, "cannot draw the map: {m}"),
        }
    }
}

impl std::error::Error for MapError {}

impl Grid {
    /// `count_h` sampling intervals evenly up to `h_max` (the first at h_max/count_h),
    /// each rounded to a whole multiple of `dt` (at least dt, duplicates dropped), and
    /// `count_mad` delay bounds evenly in [0, mad_max] (just 0 when count_mad = 1),
    /// each rounded to a whole multiple of `dt` too (duplicates dropped): a scenario's
    /// MAD must be one (`Scenario::validate`).
    pub fn new(
        h_max: f64,
        count_h: usize,
        mad_max: f64,
        count_mad: usize,
        dt: f64,
    ) -> Result<Grid, MapError> {
        let bad = |m: String| Err(MapError::Grid(m));
        if !(h_max.is_finite() && h_max > 0.0) {
            return bad(format!(
                "h-max {h_max} is not allowed: a number of seconds > 0"
            ));
        }
        if !(mad_max.is_finite() && mad_max >= 0.0) {
            return bad(format!(
                "mad-max {mad_max} is not allowed: a number of seconds ≥ 0"
            ));
        }
        if !(1..=200).contains(&count_h) || !(1..=200).contains(&count_mad) {
            return bad(format!(
                "grid {count_h}x{count_mad} is not allowed: 1 to 200 values on each axis"
            ));
        }
        if !(dt.is_finite() && dt > 0.0) {
            return bad(format!("dt {dt} is not allowed: a number of seconds > 0"));
        }
        let mut sampling: Vec<f64> = (1..=count_h)
            .map(|j| {
                let steps = (h_max * j as f64 / count_h as f64 / dt).round().max(1.0);
                // Rounded to the nanosecond so the simulator's whole-multiple check of
                // h against dt sees the exact value it will use.
                (steps * dt * 1e9).round() / 1e9
            })
            .collect();
        sampling.dedup();
        let mut mad: Vec<f64> = if count_mad == 1 {
            vec![0.0]
        } else {
            (0..count_mad)
                .map(|k| {
                    let steps = (mad_max * k as f64 / (count_mad - 1) as f64 / dt).round();
                    (steps * dt * 1e9).round() / 1e9
                })
                .collect()
        };
        mad.dedup();
        Ok(Grid { sampling, mad })
    }
}

/// The delays T_k of a cell's run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum CellDelay {
    /// T_k = MAD for every sample: the largest delay the cell allows.
    Max,
    /// T_k uniform in [0, MAD] from a seeded generator.
    Uniform {
        /// The generator's seed.
        seed: u64,
    },
}

/// What the simulator did in a cell.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "outcome", rename_all = "snake_case")]
pub enum SimOutcome {
    /// Settled (max_i |e_i|∞ below the threshold from this time to the end).
    Converged {
        /// Settling time, seconds.
        settling_time: f64,
    },
    /// Neither settled within the horizon nor diverged.
    Slow,
    /// The simulator's divergence criterion fired.
    Diverged {
        /// When, seconds.
        at: Option<f64>,
    },
    /// The cell could not be simulated (e.g. the scenario rejects it).
    Failed {
        /// Why.
        reason: String,
    },
}

impl SimOutcome {
    /// "converged", "slow", "diverged" or "failed".
    pub fn name(&self) -> &'static str {
        match self {
            SimOutcome::Converged { .. } => "converged",
            SimOutcome::Slow => "slow",
            SimOutcome::Diverged { .. } => "diverged",
            SimOutcome::Failed { .. } => "failed",
        }
    }
}

/// One cell of the map.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MapCell {
    /// h, seconds.
    pub sampling: f64,
    /// MAD, seconds.
    pub mad: f64,
    /// The solver's verdict: "feasible", "infeasible" or "inconclusive", or
    /// "inner-loop-unstable" where the theorem holds but a robot's sampled inner loop
    /// at its dt does not (see [`crate::sampled`]), or "master-law-not-covered" where
    /// it holds for the formation-corrected master law but the scenario uses the
    /// printed one with unequal gains (see [`crate::LawCheck`]).
    pub verdict: &'static str,
    /// The certificate's slack when feasible.
    pub slack: Option<f64>,
    /// The simulation's outcome.
    pub sim: SimOutcome,
    /// ∫ Σ_i |e_i|² dt of the run (rad²·s).
    pub cost: Option<f64>,
    /// max over slaves of max |e_i|∞ over the last second (rad).
    pub final_error: Option<f64>,
}

/// A point of the certified boundary.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct BoundaryPoint {
    /// MAD, seconds.
    pub mad: f64,
    /// Largest certified MATI there (`None`: nothing certifiable).
    pub mati_max: Option<f64>,
}

/// Everything a map shows.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MapResult {
    /// The base scenario's name.
    pub scenario: String,
    /// The protocol.
    pub protocol: ProtocolKind,
    /// The grid.
    pub grid: Grid,
    /// The delays of each run.
    pub delay: CellDelay,
    /// Simulated horizon, seconds.
    pub horizon: f64,
    /// Cells, MAD-major (all h for the first MAD, then the next …).
    pub cells: Vec<MapCell>,
    /// MATI_max(MAD) on a finer MAD grid.
    pub boundary: Vec<BoundaryPoint>,
    /// The base scenario's own (h, MAD), marked on the plot.
    pub scenario_point: (f64, f64),
}

/// Counts so far, for a progress display.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Progress {
    /// Cells finished.
    pub done: usize,
    /// Cells in all.
    pub total: usize,
    /// Finished cells the solver certified.
    pub certified: usize,
    /// Finished cells that converged.
    pub converged: usize,
    /// Finished cells that were slow.
    pub slow: usize,
    /// Finished cells that diverged.
    pub diverged: usize,
    /// Finished cells that could not be simulated.
    pub failed: usize,
}

fn simulate(
    base: &Scenario,
    h: f64,
    mad: f64,
    delay: CellDelay,
) -> (SimOutcome, Option<f64>, Option<f64>) {
    let mut s = base.clone();
    s.sampling = h;
    s.mad = mad;
    s.delay = match delay {
        CellDelay::Max => DelayModel::Constant { value: mad },
        CellDelay::Uniform { seed } => DelayModel::Uniform {
            lo: 0.0,
            hi: mad,
            seed,
        },
    };
    if let Err(e) = s.validate() {
        return (
            SimOutcome::Failed {
                reason: e.to_string(),
            },
            None,
            None,
        );
    }
    let mut sim = match Simulation::new(&s) {
        Ok(sim) => sim,
        Err(e) => {
            return (
                SimOutcome::Failed {
                    reason: e.to_string(),
                },
                None,
                None,
            );
        }
    };
    let summary = sim.run(&mut ());
    let final_error = summary
        .max_error_last_second
        .iter()
        .copied()
        .fold(0.0, f64::max);
    let outcome = if summary.diverged {
        SimOutcome::Diverged {
            at: summary.diverged_at,
        }
    } else {
        match summary.settling_time {
            Some(t) => SimOutcome::Converged { settling_time: t },
            None => SimOutcome::Slow,
        }
    };
    (outcome, Some(summary.cost), Some(final_error))
}

/// Certifies and simulates every cell on `threads` threads (0: one per core), calling
/// `progress` after each cell, then computes the certified boundary on
/// `boundary_points` MADs evenly in the grid's MAD range plus the grid's own MADs.
///
/// `base` is the scenario every cell starts from; its protocol must be `problem`'s.
pub fn run_map(
    base: &Scenario,
    problem: &Problem,
    grid: &Grid,
    delay: CellDelay,
    threads: usize,
    boundary_points: usize,
    progress: &(dyn Fn(&Progress) + Sync),
) -> Result<MapResult, MapError> {
    if base.protocol != problem.protocol() {
        return Err(MapError::ProtocolMismatch);
    }
    let points: Vec<(f64, f64)> = grid
        .mad
        .iter()
        .flat_map(|&d| grid.sampling.iter().map(move |&h| (h, d)))
        .collect();
    let threads = match threads {
        0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
        t => t,
    }
    .clamp(1, points.len().max(1));
    // A cell whose theorem holds is still not certified when a robot's sampled inner
    // loop is unstable at its dt (`certify check` refuses it the same way); the loops
    // do not depend on (h, MAD), so once for the grid.
    let inner_stable = crate::sampled::scenario_loops(base)
        .iter()
        .all(|l| l.stable);
    let law_covered = crate::law::LawCheck::of(base).covered;
    let next = AtomicUsize::new(0);
    let counts = Mutex::new(Progress {
        total: points.len(),
        ..Progress::default()
    });
    let cells: Mutex<Vec<Option<Result<MapCell, MapError>>>> = Mutex::new(vec![None; points.len()]);
    let joined = std::thread::scope(|scope| {
        let workers: Vec<_> = (0..threads)
            .map(|_| {
                scope.spawn(|| {
                    loop {
                        let index = next.fetch_add(1, Ordering::Relaxed);
                        let Some(&(h, mad)) = points.get(index) else {
                            break;
                        };
                        let cell =
                            one_cell(base, problem, h, mad, delay, (inner_stable, law_covered));
                        if let Ok(mut c) = counts.lock() {
                            c.done += 1;
                            if let Ok(cell) = &cell {
                                c.certified += usize::from(cell.verdict == "feasible");
                                match cell.sim {
                                    SimOutcome::Converged { .. } => c.converged += 1,
                                    SimOutcome::Slow => c.slow += 1,
                                    SimOutcome::Diverged { .. } => c.diverged += 1,
                                    SimOutcome::Failed { .. } => c.failed += 1,
                                }
                            }
                            progress(&c);
                        }
                        if let Ok(mut all) = cells.lock() {
                            all[index] = Some(cell);
                        }
                    }
                })
            })
            .collect();
        let joined: Vec<bool> = workers.into_iter().map(|w| w.join().is_ok()).collect();
        joined.into_iter().all(|ok| ok)
    });
    if !joined {
        return Err(MapError::Worker);
    }
    let cells = cells
        .into_inner()
        .map_err(|_| MapError::Worker)?
        .into_iter()
        .map(|c| c.ok_or(MapError::Worker)?)
        .collect::<Result<Vec<_>, _>>()?;

    // The grid's own MADs are included so that every row has its exact bound.
    let top = grid.mad.last().copied().unwrap_or(0.0);
    let n = boundary_points.max(2);
    let mut mads: Vec<f64> = (0..n)
        .map(|k| top * k as f64 / (n - 1) as f64)
        .chain(grid.mad.iter().copied())
        .collect();
    mads.sort_by(f64::total_cmp);
    mads.dedup_by(|a, b| (*a - *b).abs() <= 1e-12);
    let boundary = mads
        .into_iter()
        .map(|mad| {
            problem
                .max_mati(mad)
                .map(|b| BoundaryPoint {
                    mad,
                    mati_max: b.mati_max,
                })
                .map_err(|e| MapError::Solver(e.to_string()))
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok(MapResult {
        scenario: base.name.clone(),
        protocol: problem.protocol(),
        grid: grid.clone(),
        delay,
        horizon: base.duration,
        cells,
        boundary,
        scenario_point: (base.sampling, base.mad),
    })
}

fn one_cell(
    base: &Scenario,
    problem: &Problem,
    h: f64,
    mad: f64,
    delay: CellDelay,
    (inner_stable, law_covered): (bool, bool),
) -> Result<MapCell, MapError> {
    let verdict = problem
        .certify(h, mad)
        .map_err(|e| MapError::Solver(e.to_string()))?;
    let (sim, cost, final_error) = simulate(base, h, mad, delay);
    Ok(MapCell {
        sampling: h,
        mad,
        verdict: match verdict.name() {
            "feasible" if !inner_stable => "inner-loop-unstable",
            "feasible" if !law_covered => "master-law-not-covered",
            name => name,
        },
        slack: match &verdict {
            Verdict::Feasible(c) => Some(c.slack),
            _ => None,
        },
        sim,
        cost,
        final_error,
    })
}

/// The grid as CSV: one row per cell.
pub fn to_csv(result: &MapResult) -> String {
    let mut out = String::from(
        "sampling,mad,certified,verdict,slack,sim,settling_time,diverged_at,cost,final_error\n",
    );
    let opt = |v: Option<f64>| v.map_or(String::new(), |x| format!("{x}"));
    for c in &result.cells {
        let (settle, diverged) = match &c.sim {
            SimOutcome::Converged { settling_time } => (Some(*settling_time), None),
            SimOutcome::Diverged { at } => (None, *at),
            _ => (None, None),
        };
        out.push_str(&format!(
            "{},{},{},{},{},{},{},{},{},{}\n",
            c.sampling,
            c.mad,
            c.verdict == "feasible",
            c.verdict,
            opt(c.slack),
            c.sim.name(),
            opt(settle),
            opt(diverged),
            opt(c.cost),
            opt(c.final_error)
        ));
    }
    out
}

/// Candidate locations of a TrueType font for the plot's text, tried when no font has
/// been registered (plotters draws text only with a font registered from bytes).
/// `TELEOP_PLOT_FONT` comes first.
const FONT_PATHS: [&str; 3] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
];

/// Registers `bytes` (a TrueType/OpenType font) as the plot's "sans-serif" family;
/// false if they are not a font. A caller that embeds a font calls this before
/// [`render`].
pub fn register_plot_font(bytes: &'static [u8]) -> bool {
    plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).is_ok()
}

fn text_works() -> bool {
    ("sans-serif", 12).into_font().box_size("0").is_ok()
}

/// Whether the plot can have text: a font registered before, or one found on disk
/// (registered once per process).
fn font_available() -> bool {
    static FROM_DISK: OnceLock<bool> = OnceLock::new();
    if text_works() {
        return true;
    }
    *FROM_DISK.get_or_init(|| {
        let env = std::env::var("TELEOP_PLOT_FONT").ok();
        let candidates = env.iter().map(String::as_str).chain(FONT_PATHS);
        for path in candidates {
            if let Ok(bytes) = std::fs::read(path) {
                // plotters keeps fonts for the whole process and wants 'static bytes;
                // this runs at most once per process.
                let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                if register_plot_font(bytes) && text_works() {
                    return true;
                }
            }
        }
        false
    })
}

const CONVERGED: RGBColor = RGBColor(134, 203, 134);
const SLOW: RGBColor = RGBColor(246, 196, 92);
const DIVERGED: RGBColor = RGBColor(219, 96, 86);
const FAILED: RGBColor = RGBColor(190, 190, 190);

/// Draws the map as SVG and PNG. Returns whether text (title, axes, legend) was
/// drawn: without a font ([`register_plot_font`], `TELEOP_PLOT_FONT` or a system
/// DejaVu Sans) the plot has shapes only.
pub fn render(result: &MapResult, svg: &Path, png: &Path) -> Result<bool, MapError> {
    let text = font_available();
    {
        let root = SVGBackend::new(svg, (960, 680)).into_drawing_area();
        draw(&root, result, text)?;
        root.present().map_err(|e| MapError::Plot(e.to_string()))?;
    }
    {
        let root = BitMapBackend::new(png, (960, 680)).into_drawing_area();
        draw(&root, result, text)?;
        root.present().map_err(|e| MapError::Plot(e.to_string()))?;
    }
    Ok(text)
}

fn draw<DB: DrawingBackend>(
    root: &DrawingArea<DB, plotters::coord::Shift>,
    r: &MapResult,
    text: bool,
) -> Result<(), MapError> {
    let plot = |e: &dyn fmt::Display| MapError::Plot(e.to_string());
    root.fill(&WHITE).map_err(|e| plot(&e))?;
    let hs = &r.grid.sampling;
    let ds = &r.grid.mad;
    let dh = spacing(hs);
    let dd = if ds.len() > 1 { spacing(ds) } else { 0.1 };
    // From h = 0, so that a certified region left of the first grid column shows.
    let x0 = 0.0;
    let x1 = hs.last().copied().unwrap_or(1.0) + dh / 2.0;
    let y0 = (ds.first().copied().unwrap_or(0.0) - dd / 2.0).min(0.0);
    let y1 = ds.last().copied().unwrap_or(0.0) + dd / 2.0;
    let mut builder = ChartBuilder::on(root);
    builder.margin(16);
    if text {
        builder
            .caption(
                format!(
                    "{} / {}: certified (dots, boundary line) vs simulated ({} s horizon)",
                    r.scenario,
                    r.protocol.as_str().to_uppercase(),
                    r.horizon
                ),
                ("sans-serif", 20),
            )
            .x_label_area_size(44)
            .y_label_area_size(60);
    }
    let mut chart = builder
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(|e| plot(&e))?;
    let mut mesh = chart.configure_mesh();
    mesh.disable_mesh();
    if text {
        mesh.x_desc("sampling interval h = MATI (s)")
            .y_desc("MAD (s)")
            .label_style(("sans-serif", 14));
    } else {
        mesh.x_labels(0).y_labels(0);
    }
    mesh.draw().map_err(|e| plot(&e))?;

    for c in &r.cells {
        let colour = match c.sim {
            SimOutcome::Converged { .. } => CONVERGED,
            SimOutcome::Slow => SLOW,
            SimOutcome::Diverged { .. } => DIVERGED,
            SimOutcome::Failed { .. } => FAILED,
        };
        let rect = [
            (c.sampling - dh / 2.0, c.mad - dd / 2.0),
            (c.sampling + dh / 2.0, c.mad + dd / 2.0),
        ];
        chart
            .draw_series(std::iter::once(Rectangle::new(rect, colour.filled())))
            .map_err(|e| plot(&e))?;
        chart
            .draw_series(std::iter::once(Rectangle::new(rect, WHITE.stroke_width(1))))
            .map_err(|e| plot(&e))?;
    }
    let legend_box = |c: RGBColor| {
        move |(x, y): (i32, i32)| Rectangle::new([(x, y - 5), (x + 12, y + 5)], c.filled())
    };
    for (colour, name) in [
        (CONVERGED, "simulated: converged"),
        (SLOW, "simulated: slow (not settled)"),
        (DIVERGED, "simulated: diverged"),
    ] {
        let series = chart
            .draw_series(std::iter::empty::<Rectangle<(f64, f64)>>())
            .map_err(|e| plot(&e))?;
        if text {
            series.label(name).legend(legend_box(colour));
        }
    }
    let certified = chart
        .draw_series(
            r.cells
                .iter()
                .filter(|c| c.verdict == "feasible")
                .map(|c| Circle::new((c.sampling, c.mad), 4, BLACK.filled())),
        )
        .map_err(|e| plot(&e))?;
    if text {
        certified
            .label("certified (solver: feasible)")
            .legend(|(x, y)| Circle::new((x + 6, y), 4, BLACK.filled()));
    }
    let undecided = chart
        .draw_series(
            r.cells
                .iter()
                .filter(|c| c.verdict == "inconclusive")
                .map(|c| Circle::new((c.sampling, c.mad), 4, BLACK.stroke_width(1))),
        )
        .map_err(|e| plot(&e))?;
    if text {
        undecided
            .label("solver inconclusive")
            .legend(|(x, y)| Circle::new((x + 6, y), 4, BLACK.stroke_width(1)));
    }
    let line: Vec<(f64, f64)> = r
        .boundary
        .iter()
        .filter_map(|b| b.mati_max.map(|m| (m, b.mad)))
        .collect();
    let boundary = chart
        .draw_series(LineSeries::new(line, BLACK.stroke_width(2)))
        .map_err(|e| plot(&e))?;
    if text {
        boundary
            .label("certified boundary MATI_max(MAD)")
            .legend(|(x, y)| PathElement::new([(x, y), (x + 14, y)], BLACK.stroke_width(2)));
    }
    let (sh, sd) = r.scenario_point;
    let point = chart
        .draw_series(std::iter::once(Cross::new(
            (sh, sd),
            7,
            BLUE.stroke_width(3),
        )))
        .map_err(|e| plot(&e))?;
    if text {
        point
            .label(format!("scenario (h = {sh} s, MAD = {sd} s)"))
            .legend(|(x, y)| Cross::new((x + 6, y), 5, BLUE.stroke_width(2)));
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 13))
            .draw()
            .map_err(|e| plot(&e))?;
    }
    Ok(())
}

/// The smallest gap between consecutive values (1 for fewer than two).
fn spacing(v: &[f64]) -> f64 {
    if v.len() < 2 {
        return 1.0;
    }
    v.windows(2)
        .map(|w| w[1] - w[0])
        .fold(f64::INFINITY, f64::min)
}
