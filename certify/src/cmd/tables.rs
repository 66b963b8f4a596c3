//! `teleop certify tables`: the paper's Tables I–IV, recomputed.

use std::time::Instant;

use serde::Serialize;
use teleop_cli::CliError;
use teleop_common::config::ProtocolKind;

use super::flags::ReadingArg;
use super::print::{print_json, seconds};
use crate::problem::DEFAULT_TOLERANCE;
use crate::tables::{
    PAPER_PRECISION, PaperTables, TableCell, TablesOptions, caption, paper_tables,
};

/// Arguments of `teleop certify tables`.
#[derive(Debug, clap::Args)]
pub(super) struct TablesArgs {
    /// Print JSON instead of text.
    #[arg(long)]
    json: bool,
    /// Reading of eq:LMI_TOD's index sets for the Theorem 2 rows.
    #[arg(long, value_enum, default_value_t = ReadingArg::Paper)]
    reading: ReadingArg,
}

#[derive(Serialize)]
struct Report<'a> {
    command: &'static str,
    /// Cells agree when |ours − paper| ≤ this (one unit of the paper's 4th decimal).
    precision: f64,
    agreeing: usize,
    differing: usize,
    elapsed_s: f64,
    #[serde(flatten)]
    tables: &'a PaperTables,
}

/// Runs `teleop certify tables`.
pub(super) fn run(a: TablesArgs) -> Result<(), CliError> {
    let started = Instant::now();
    let tables = paper_tables(&TablesOptions {
        reading: a.reading.into(),
        ..TablesOptions::default()
    })
    .map_err(|e| CliError::Failed(e.to_string()))?;
    let elapsed = started.elapsed().as_secs_f64();
    let differing = tables.disagreements().count();
    let agreeing = tables.cells.len() - differing;
    if a.json {
        return print_json(&Report {
            command: "tables",
            precision: PAPER_PRECISION,
            agreeing,
            differing,
            elapsed_s: elapsed,
            tables: &tables,
        });
    }
    for table in 1..=4u8 {
        teleop_cli::outln!("{}", caption(table));
        teleop_cli::outln!(
            "  {:<12} {:>2} {:>5}  {:>8}  {:>9}  {:>9}  ",
            "theorem",
            "N",
            "MAD",
            "quantity",
            "ours",
            "paper"
        );
        for c in tables.cells.iter().filter(|c| c.table == table) {
            teleop_cli::outln!("  {}", row(c));
        }
        teleop_cli::outln!();
    }
    teleop_cli::outln!(
        "{agreeing} of {} cells agree with the paper to {PAPER_PRECISION} s (an h_S cell to N times that: the paper computes it from its own four-decimal MATI); {differing} differ (marked DIFFERS).",
        tables.cells.len()
    );
    teleop_cli::outln!(
        "Ours are certified lower bounds (bisection to {} s), truncated to 5 decimals; \"-\" means not certifiable.",
        DEFAULT_TOLERANCE
    );
    teleop_cli::outln!(
        "Theorem 2 reading: {:?}. Computed in {:.3} s.",
        tables.reading,
        elapsed
    );
    Ok(())
}

fn row(c: &TableCell) -> String {
    let theorem = match c.protocol {
        ProtocolKind::Rr => "Thm 1 (RR)",
        ProtocolKind::Tod => "Thm 2 (TOD)",
    };
    let value = |v: Option<f64>, digits: usize| match v {
        Some(x) if digits == 5 => seconds(x),
        Some(x) => format!("{x}"),
        None => "-".into(),
    };
    let verdict = if c.agrees {
        "agrees".to_string()
    } else {
        match c.difference {
            Some(d) => format!("DIFFERS by {d:+.5}"),
            None if c.ours.is_some() => "DIFFERS: we certify, the paper says -".into(),
            None => "DIFFERS: not certifiable, the paper prints a value".into(),
        }
    };
    format!(
        "{theorem:<12} {:>2} {:>5}  {:>8}  {:>9}  {:>9}  {verdict}",
        c.slaves,
        c.mad,
        c.quantity.to_string(),
        value(c.ours, 5),
        value(c.paper, 4)
    )
}
