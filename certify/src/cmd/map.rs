//! `teleop certify map`: the certified region against the simulated one.
//!
//! Writes `map.csv` (one row per cell), `map.json` (cells, boundary, settings),
//! `map.svg` and `map.png` into the output directory. TOD cells are certified with the
//! scenario's own TOD weights (up to scale), the weights its simulated scheduler uses.

use std::io::{IsTerminal, Write};
use std::path::PathBuf;
use std::sync::Mutex;

use nalgebra::DMatrix;
use teleop_cli::{CliError, ScenarioArgs};
use teleop_common::config::ProtocolKind;

use super::flags::{SolverArgs, build_problem};
use super::print::seconds;
use crate::gains::Gains;
use crate::map::{
    CellDelay, Grid, MapResult, Progress, register_plot_font, render, run_map, to_csv,
};

/// The plot's font, the same file `teleop report` embeds for its figures (one copy in
/// the repository, one in each binary that draws).
static FONT_BYTES: &[u8] = include_bytes!("../../../teleop/assets/DejaVuSans.ttf");

/// `--delay`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum DelayArg {
    /// T_k = MAD for every sample (the largest delay the cell allows).
    Max,
    /// T_k uniform in [0, MAD], seed 1.
    Uniform,
}

/// Arguments of `teleop certify map`.
#[derive(Debug, clap::Args)]
pub(super) struct MapArgs {
    #[command(flatten)]
    scenario: ScenarioArgs,
    /// Output directory (created) [default: runs/map-<scenario>-<protocol>].
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Grid size: H sampling intervals × M delay bounds.
    #[arg(long, value_name = "HxM", default_value = "15x7")]
    grid: String,
    /// Largest sampling interval h on the grid, seconds.
    #[arg(
        long,
        value_name = "S",
        default_value_t = 3.0,
        allow_negative_numbers = true
    )]
    h_max: f64,
    /// Largest MAD on the grid, seconds.
    #[arg(
        long,
        value_name = "S",
        default_value_t = 1.2,
        allow_negative_numbers = true
    )]
    mad_max: f64,
    /// Delays of each simulated run.
    #[arg(long, value_enum, default_value_t = DelayArg::Max)]
    delay: DelayArg,
    /// Worker threads (0: one per core).
    #[arg(long, value_name = "N", default_value_t = 0)]
    threads: usize,
    #[command(flatten)]
    solver: SolverArgs,
}

fn parse_grid(text: &str) -> Result<(usize, usize), CliError> {
    let bad = || {
        CliError::BadInput(format!(
            "--grid `{text}` is not allowed: give HxM with 1 to 200 values each, e.g. 15x7"
        ))
    };
    let (h, m) = text.split_once(['x', 'X']).ok_or_else(bad)?;
    let h: usize = h.trim().parse().map_err(|_| bad())?;
    let m: usize = m.trim().parse().map_err(|_| bad())?;
    if !(1..=200).contains(&h) || !(1..=200).contains(&m) {
        return Err(bad());
    }
    Ok((h, m))
}

/// Runs `teleop certify map`.
pub(super) fn run(a: MapArgs) -> Result<(), CliError> {
    if a.scenario.protocol.is_none() {
        return Err(CliError::BadInput(
            "--protocol rr|tod is required for map".into(),
        ));
    }
    let (count_h, count_mad) = parse_grid(&a.grid)?;
    if !(a.h_max.is_finite() && a.h_max > 0.0) {
        return Err(CliError::BadInput(format!(
            "--h-max {} is not allowed: a number of seconds > 0",
            a.h_max
        )));
    }
    if !(a.mad_max.is_finite() && a.mad_max >= 0.0) {
        return Err(CliError::BadInput(format!(
            "--mad-max {} is not allowed: a number of seconds ≥ 0",
            a.mad_max
        )));
    }
    let s = a
        .scenario
        .load()
        .map_err(|e| CliError::BadInput(e.to_string()))?;
    let grid = Grid::new(a.h_max, count_h, a.mad_max, count_mad, s.dt)
        .map_err(|e| CliError::BadInput(format!("--grid/--h-max/--mad-max: {e}")))?;
    let n = s.n_slaves();
    let gains = Gains::new(
        (0..n).map(|i| s.kp(i)).collect(),
        (0..n).map(|i| s.kd(i)).collect(),
    )
    .map_err(|e| CliError::BadInput(format!("scenario `{}`: {e}", s.name)))?;
    let weights = match s.protocol {
        ProtocolKind::Rr => None,
        ProtocolKind::Tod => Some(
            (0..n)
                .map(|i| s.tod_weight(i))
                .collect::<Vec<DMatrix<f64>>>(),
        ),
    };
    let problem = build_problem(s.protocol, gains, &a.solver, weights)?;
    let delay = match a.delay {
        DelayArg::Max => CellDelay::Max,
        DelayArg::Uniform => CellDelay::Uniform { seed: 1 },
    };
    let out = a.out.clone().unwrap_or_else(|| {
        PathBuf::from(format!(
            "runs/map-{}-{}",
            teleop_files::output::path_component(&s.name),
            s.protocol
        ))
    });
    teleop_files::output::check_out_dir(&out, None)
        .map_err(|e| CliError::BadInput(e.to_string()))?;
    std::fs::create_dir_all(&out)
        .map_err(|e| CliError::Failed(format!("cannot create {}: {e}", out.display())))?;

    let terminal = std::io::stderr().is_terminal();
    let last_decile = Mutex::new(0usize);
    let show = |p: &Progress| {
        let line = format!(
            "map: {}/{} cells — certified {}, converged {}, slow {}, diverged {}{}",
            p.done,
            p.total,
            p.certified,
            p.converged,
            p.slow,
            p.diverged,
            if p.failed > 0 {
                format!(", failed {}", p.failed)
            } else {
                String::new()
            }
        );
        let mut err = std::io::stderr().lock();
        if terminal {
            let _ = write!(err, "\r{line}");
            if p.done == p.total {
                let _ = writeln!(err);
            }
        } else if let Ok(mut d) = last_decile.lock() {
            // Without a terminal, one line per tenth keeps logs short.
            let decile = 10 * p.done / p.total.max(1);
            if decile > *d || p.done == p.total {
                *d = decile;
                let _ = writeln!(err, "{line}");
            }
        }
    };
    let result = run_map(&s, &problem, &grid, delay, a.threads, 41, &show)
        .map_err(|e| CliError::Failed(e.to_string()))?;

    let write = |name: &str, text: String| {
        let path = out.join(name);
        std::fs::write(&path, text)
            .map_err(|e| CliError::Failed(format!("cannot write {}: {e}", path.display())))
    };
    write("map.csv", to_csv(&result))?;
    let json = serde_json::to_string_pretty(&result)
        .map_err(|e| CliError::Failed(format!("cannot encode JSON: {e}")))?;
    write("map.json", json)?;
    register_plot_font(FONT_BYTES);
    let text = render(&result, &out.join("map.svg"), &out.join("map.png"))
        .map_err(|e| CliError::Failed(e.to_string()))?;
    summarise(&result);
    if !text {
        teleop_cli::outln!(
            "  note: no TrueType font found (set TELEOP_PLOT_FONT to a .ttf file): the plot has no text"
        );
    }
    teleop_cli::outln!(
        "wrote {}/map.csv, map.json, map.svg, map.png",
        out.display()
    );
    Ok(())
}

fn summarise(r: &MapResult) {
    let certified = r.cells.iter().filter(|c| c.verdict == "feasible");
    let total_certified = certified.clone().count();
    let certified_ok = certified.filter(|c| c.sim.name() == "converged").count();
    let uncertified: Vec<_> = r.cells.iter().filter(|c| c.verdict != "feasible").collect();
    let uncertified_ok = uncertified
        .iter()
        .filter(|c| c.sim.name() == "converged")
        .count();
    teleop_cli::outln!(
        "{} / {}: {} cells (h ≤ {} s, MAD ≤ {} s, horizon {} s)",
        r.scenario,
        r.protocol.as_str().to_uppercase(),
        r.cells.len(),
        r.grid.sampling.last().copied().unwrap_or(0.0),
        r.grid.mad.last().copied().unwrap_or(0.0),
        r.horizon
    );
    teleop_cli::outln!(
        "  certified: {total_certified} cells, {certified_ok} of them converged in simulation"
    );
    teleop_cli::outln!(
        "  not certified: {} cells, {uncertified_ok} of them converged in simulation anyway",
        uncertified.len()
    );
    for &mad in &r.grid.mad {
        let row: Vec<_> = r.cells.iter().filter(|c| c.mad == mad).collect();
        let sim = row
            .iter()
            .filter(|c| c.sim.name() == "converged")
            .map(|c| c.sampling)
            .fold(None, |m: Option<f64>, h| Some(m.map_or(h, |m| m.max(h))));
        let cert = r
            .boundary
            .iter()
            .find(|b| (b.mad - mad).abs() <= 1e-12)
            .and_then(|b| b.mati_max);
        teleop_cli::outln!(
            "  MAD = {mad:.3} s: certified MATI {}; largest converged h on the grid {}",
            cert.map_or("none".to_string(), |m| format!("{} s", seconds(m))),
            sim.map_or("none".to_string(), |h| format!("{h} s"))
        );
    }
}

#[cfg(test)]
mod tests {
    use super::parse_grid;

    #[test]
    fn grid_flag() {
        assert_eq!(parse_grid("15x7").ok(), Some((15, 7)));
        assert_eq!(parse_grid(" 3 X 2").ok(), Some((3, 2)));
        for bad in ["15", "0x3", "3x201", "ax2", ""] {
            assert!(parse_grid(bad).is_err(), "{bad}");
        }
    }
}
