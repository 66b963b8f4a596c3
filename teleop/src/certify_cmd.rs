//! `teleop certify …`: Theorems 1 and 2 of the paper as LMIs (crate `teleop_certify`).
//!
//! | subcommand | what it answers |
//! |------------|-----------------|
//! | `mati`     | the largest certified sampling bound MATI for given gains, N and MAD |
//! | `mad`      | the largest certified delay bound MAD for a given sampling interval |
//! | `tables`   | the paper's Tables I–IV recomputed, each cell beside the printed one |
//! | `check`    | whether a scenario's h and MAD are certified for its protocol |
//! | `map`      | certified vs simulated region over a grid of h × MAD |
//!
//! Exit codes: 0 answered (for `check`: certified); 1 `check` found the scenario not
//! certified, or something failed; 2 bad input.

mod bounds;
mod check;
mod gains;
mod map;
mod tables;

use teleop_certify::{BuildError, Gains, Problem, ProtocolKind, TodReading};
use teleop_cli::CliError;

/// Arguments of `teleop certify`.
#[derive(Debug, clap::Args)]
pub struct CertifyArgs {
    #[command(subcommand)]
    command: CertifyCommand,
}

#[derive(Debug, clap::Subcommand)]
enum CertifyCommand {
    /// Largest certified MATI for a protocol, N, gains and MAD.
    Mati(bounds::MatiArgs),
    /// Largest certified MAD for a protocol, N, gains and sampling interval.
    Mad(bounds::MadArgs),
    /// Recompute the paper's Tables I–IV and mark every cell that differs.
    Tables(tables::TablesArgs),
    /// Is a scenario's sampling interval and MAD certified for its protocol?
    Check(check::CheckArgs),
    /// Sweep h × MAD: certified or not, and what the simulator does there.
    Map(map::MapArgs),
}

/// `--protocol`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum ProtocolArg {
    /// Round-Robin: Theorem 1.
    Rr,
    /// Try-Once-Discard: Theorem 2.
    Tod,
}

impl From<ProtocolArg> for ProtocolKind {
    fn from(p: ProtocolArg) -> Self {
        match p {
            ProtocolArg::Rr => ProtocolKind::Rr,
            ProtocolArg::Tod => ProtocolKind::Tod,
        }
    }
}

/// The theorem and equations behind a protocol's verdict, for the reports.
fn theorem(protocol: ProtocolKind, reading: TodReading) -> String {
    match (protocol, reading) {
        (ProtocolKind::Rr, _) => "Theorem 1 (RR, eq:LMI_RR)".into(),
        (ProtocolKind::Tod, TodReading::Paper) => {
            "Theorem 2 (TOD, eq:Omega_TOD + eq:LMI_TOD, paper reading j ≠ i)".into()
        }
        (ProtocolKind::Tod, TodReading::AnyScheduled) => {
            "Theorem 2 (TOD, eq:Omega_TOD + eq:LMI_TOD, any-scheduled reading j ≠ i_k*)".into()
        }
    }
}

/// The problem for these gains and knobs; a refused knob names its flag.
fn build_problem(
    protocol: ProtocolKind,
    gains: Gains,
    solver: &SolverArgs,
    weights: Option<Vec<nalgebra::DMatrix<f64>>>,
) -> Result<Problem, CliError> {
    let slaves = gains.slaves();
    let mut builder = solver.configure(Problem::builder(protocol, gains));
    if let Some(w) = weights {
        builder = builder.tod_weights(w);
    }
    builder.build().map_err(|e| match e {
        BuildError::Margin(v) => CliError::BadInput(format!(
            "--margin {v} is not allowed: a strictness margin in (0, 0.1]"
        )),
        BuildError::Tolerance(v) => CliError::BadInput(format!(
            "--tolerance {v} is not allowed: a bisection tolerance in (0, 0.01] s"
        )),
        BuildError::TodNeedsTwoSlaves { .. } => CliError::BadInput(format!(
            "--slaves {slaves} is not allowed with --protocol tod: Theorem 2 needs at least 2 slaves"
        )),
        other => CliError::BadInput(other.to_string()),
    })
}

/// `--reading`: how to read the index sets of `eq:LMI_TOD`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
enum ReadingArg {
    /// As printed: L_i, Ψ_i over j ≠ i.
    #[default]
    Paper,
    /// Over j ≠ i_k* for every possible scheduled slave i_k* (N² LMIs).
    AnyScheduled,
}

impl From<ReadingArg> for TodReading {
    fn from(r: ReadingArg) -> Self {
        match r {
            ReadingArg::Paper => TodReading::Paper,
            ReadingArg::AnyScheduled => TodReading::AnyScheduled,
        }
    }
}

/// The numerical knobs every subcommand shares.
#[derive(Debug, Clone, clap::Args)]
struct SolverArgs {
    /// Reading of eq:LMI_TOD's index sets (TOD only).
    #[arg(long, value_enum, default_value_t = ReadingArg::Paper)]
    reading: ReadingArg,
    /// Strictness margin ε: LMIs must hold as ≤ −ε·s·I, variables ≥ ε·s·I, where s is
    /// the largest gain eigenvalue.
    #[arg(long, value_name = "EPS", default_value_t = teleop_certify::DEFAULT_MARGIN)]
    margin: f64,
    /// Bisection tolerance in seconds.
    #[arg(long, value_name = "S", default_value_t = teleop_certify::DEFAULT_TOLERANCE)]
    tolerance: f64,
}

impl SolverArgs {
    fn configure(&self, b: teleop_certify::ProblemBuilder) -> teleop_certify::ProblemBuilder {
        b.tod_reading(self.reading.into())
            .margin(self.margin)
            .tolerance(self.tolerance)
    }
}

/// Runs `teleop certify`.
pub fn run(args: CertifyArgs) -> Result<(), CliError> {
    quiet_solver_panics();
    match args.command {
        CertifyCommand::Mati(a) => bounds::run_mati(a),
        CertifyCommand::Mad(a) => bounds::run_mad(a),
        CertifyCommand::Tables(a) => tables::run(a),
        CertifyCommand::Check(a) => check::run(a),
        CertifyCommand::Map(a) => map::run(a),
    }
}

/// clarabel panics on some badly conditioned iterates; `teleop_certify` catches that
/// and reports the point as inconclusive, so the default hook's message and backtrace
/// would only alarm. Panics from anywhere else are still printed as usual.
fn quiet_solver_panics() {
    let previous = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let from_solver = info
            .location()
            .is_some_and(|l| l.file().contains("clarabel"));
        if !from_solver {
            previous(info);
        }
    }));
}

/// Prints `value` as pretty JSON on stdout.
fn print_json(value: &impl serde::Serialize) -> Result<(), CliError> {
    use std::io::Write;
    let text = serde_json::to_string_pretty(value)
        .map_err(|e| CliError::Failed(format!("cannot encode JSON: {e}")))?;
    match writeln!(std::io::stdout().lock(), "{text}") {
        // A reader that stopped early (`| head`) is not a failure of ours.
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => {
            Err(CliError::Failed(format!("cannot write to stdout: {e}")))
        }
        _ => Ok(()),
    }
}

/// A certified value (a lower bound of the supremum) printed without rounding up:
/// truncated to five decimals.
fn seconds(v: f64) -> String {
    format!("{:.5}", (v * 1e5).floor() / 1e5)
}
