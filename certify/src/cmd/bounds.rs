//! `teleop certify mati` and `teleop certify mad`.

use nalgebra::DMatrix;
use serde::Serialize;
use teleop_cli::CliError;
use teleop_common::config::ProtocolKind;

use super::flags::{ProtocolArg, SolverArgs, build_problem};
use super::gains::GainArgs;
use super::print::{print_json, seconds, theorem};
use crate::bisect::Search;
use crate::bound::{MadBound, MatiBound, MaxMadError, MaxMatiError};
use crate::problem::Problem;
use crate::theorems::TodReading;
use crate::verdict::{Certificate, Verdict};

/// Arguments of `teleop certify mati`.
#[derive(Debug, clap::Args)]
pub(super) struct MatiArgs {
    /// Scheduling protocol: rr (Theorem 1) or tod (Theorem 2).
    #[arg(long, value_enum)]
    protocol: ProtocolArg,
    #[command(flatten)]
    gains: GainArgs,
    /// Maximum allowable delay MAD in seconds.
    #[arg(long, value_name = "S", allow_negative_numbers = true)]
    mad: f64,
    /// Print JSON instead of text.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    solver: SolverArgs,
}

/// Arguments of `teleop certify mad`.
#[derive(Debug, clap::Args)]
pub(super) struct MadArgs {
    /// Scheduling protocol: rr (Theorem 1) or tod (Theorem 2).
    #[arg(long, value_enum)]
    protocol: ProtocolArg,
    #[command(flatten)]
    gains: GainArgs,
    /// Sampling interval h (used as MATI) in seconds.
    #[arg(long, value_name = "H", allow_negative_numbers = true)]
    sampling: f64,
    /// Print JSON instead of text.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    solver: SolverArgs,
}

/// What both reports say besides the bound.
#[derive(Debug, Serialize)]
struct Context {
    theorem: String,
    slaves: usize,
    dof: usize,
    /// The TOD reading (absent for RR).
    #[serde(skip_serializing_if = "Option::is_none")]
    reading: Option<TodReading>,
    margin: f64,
    tolerance: f64,
    /// "feasible" when a bound was certified, else the refusing verdict's name.
    verdict: &'static str,
}

fn context(p: &Problem, certified: bool, refusal: Option<&Verdict>) -> Context {
    Context {
        theorem: theorem(p.protocol(), p.tod_reading()),
        slaves: p.gains().slaves(),
        dof: p.gains().dof(),
        reading: (p.protocol() == ProtocolKind::Tod).then_some(p.tod_reading()),
        margin: p.margin(),
        tolerance: p.tolerance(),
        verdict: if certified {
            "feasible"
        } else {
            refusal.map_or("inconclusive", Verdict::name)
        },
    }
}

#[derive(Serialize)]
struct MatiReport<'a> {
    command: &'static str,
    #[serde(flatten)]
    context: Context,
    #[serde(flatten)]
    bound: &'a MatiBound,
}

#[derive(Serialize)]
struct MadReport<'a> {
    command: &'static str,
    #[serde(flatten)]
    context: Context,
    #[serde(flatten)]
    bound: &'a MadBound,
}

/// Runs `teleop certify mati`.
pub(super) fn run_mati(a: MatiArgs) -> Result<(), CliError> {
    let p = build_problem(a.protocol.into(), a.gains.resolve()?, &a.solver, None)?;
    let b = p.max_mati(a.mad).map_err(|e| match e {
        MaxMatiError::Mad(v) => CliError::BadInput(format!(
            "--mad {v} is not allowed: a finite delay bound ≥ 0 s"
        )),
        MaxMatiError::SolverSetup(m) => CliError::Failed(m),
    })?;
    let ctx = context(&p, b.mati_max.is_some(), b.refusal.as_ref());
    if a.json {
        print_json(&MatiReport {
            command: "mati",
            context: ctx,
            bound: &b,
        })?;
        return nothing_certified(b.mati_max.is_none(), b.mad);
    }
    teleop_cli::outln!(
        "{}, N = {}, n = {}, MAD = {} s",
        ctx.theorem,
        ctx.slaves,
        ctx.dof,
        b.mad
    );
    match b.mati_max {
        Some(m) => {
            let hs = b.h_s.map_or(String::new(), |h| {
                format!(", h_S = N·MATI + MAD = {} s", seconds(h))
            });
            teleop_cli::outln!(
                "  max MATI = {} s   (h_M = MATI + MAD = {} s{hs})",
                seconds(m),
                seconds(b.h_m.unwrap_or(m + b.mad))
            );
        }
        None => teleop_cli::outln!(
            "  nothing certifiable: at MATI = {} s {}",
            p.tolerance(),
            describe(b.refusal.as_ref())
        ),
    }
    print_search(&b.search, b.mati_max.is_some(), "MATI");
    if let Some(c) = &b.certificate {
        print_certificate(c);
    }
    nothing_certified(b.mati_max.is_none(), b.mad)
}

/// Exit 1 when no MATI is certified, as `check` does for an uncertified scenario,
/// so a script can tell "certified" from "answered".
fn nothing_certified(none: bool, mad: f64) -> Result<(), CliError> {
    match none {
        true => Err(CliError::Failed(format!(
            "no MATI is certified at MAD = {mad} s"
        ))),
        false => Ok(()),
    }
}

/// Runs `teleop certify mad`.
pub(super) fn run_mad(a: MadArgs) -> Result<(), CliError> {
    let p = build_problem(a.protocol.into(), a.gains.resolve()?, &a.solver, None)?;
    let b = p.max_mad(a.sampling).map_err(|e| match e {
        MaxMadError::Mati(v) => CliError::BadInput(format!(
            "--sampling {v} is not allowed: a finite sampling interval > 0 s"
        )),
        MaxMadError::SolverSetup(m) => CliError::Failed(m),
    })?;
    let ctx = context(&p, b.mad_max.is_some(), b.refusal.as_ref());
    if a.json {
        return print_json(&MadReport {
            command: "mad",
            context: ctx,
            bound: &b,
        });
    }
    teleop_cli::outln!(
        "{}, N = {}, n = {}, h = MATI = {} s",
        ctx.theorem,
        ctx.slaves,
        ctx.dof,
        b.mati
    );
    match b.mad_max {
        Some(d) => {
            let hs = b
                .h_s
                .map_or(String::new(), |h| format!(", h_S = {} s", seconds(h)));
            teleop_cli::outln!(
                "  max MAD = {} s   (h_M = {} s{hs})",
                seconds(d),
                seconds(b.h_m.unwrap_or(d + b.mati))
            );
        }
        None => teleop_cli::outln!(
            "  nothing certifiable: even MAD = 0 {}",
            describe(b.refusal.as_ref())
        ),
    }
    print_search(&b.search, b.mad_max.is_some(), "MAD");
    if let Some(c) = &b.certificate {
        print_certificate(c);
    }
    Ok(())
}

/// "the solver reports infeasible (PrimalInfeasible after 9 iterations)".
pub(super) fn describe(v: Option<&Verdict>) -> String {
    match v {
        Some(Verdict::Infeasible(r)) => format!(
            "the solver reports infeasible ({} after {} iterations)",
            r.status, r.iterations
        ),
        Some(Verdict::Inconclusive { solver, reason }) => {
            format!("the solver is inconclusive ({}: {reason})", solver.status)
        }
        Some(Verdict::Feasible(_)) => "the solver reports feasible".into(),
        None => "no verdict".into(),
    }
}

fn print_search(s: &Search, found: bool, what: &str) {
    if found {
        teleop_cli::outln!(
            "  certified up to the value above, not at {:.6} s (bisection tolerance {} s; {} solver calls, {} inconclusive)",
            s.not_certified_at,
            s.tolerance,
            s.solves,
            s.inconclusive
        );
    } else {
        teleop_cli::outln!(
            "  ({} solver calls, {} inconclusive; no {what} is certified)",
            s.solves,
            s.inconclusive
        );
    }
}

pub(super) fn print_certificate(c: &Certificate) {
    teleop_cli::outln!(
        "  certificate: every LMI holds with slack {:.3e} (margin demanded {:.3e}); solver {} in {} iterations",
        c.slack,
        c.demanded_margin,
        c.solver.status,
        c.solver.iterations
    );
    for (i, q) in c.q.iter().enumerate() {
        teleop_cli::outln!("  TOD weight Q_{} = {}", i + 1, matrix(q));
    }
}

/// A small matrix on one line, row by row.
pub(super) fn matrix(m: &DMatrix<f64>) -> String {
    let rows: Vec<String> = (0..m.nrows())
        .map(|r| {
            let cells: Vec<String> = m.row(r).iter().map(|v| format!("{v:.6}")).collect();
            format!("[{}]", cells.join(", "))
        })
        .collect();
    format!("[{}]", rows.join(", "))
}
