//! The flags every subcommand shares: `--protocol`, `--reading`, the solver's knobs, and
//! the problem they build.

use nalgebra::DMatrix;
use teleop_cli::CliError;
use teleop_common::config::ProtocolKind;

use crate::gains::Gains;
use crate::problem::{BuildError, DEFAULT_MARGIN, DEFAULT_TOLERANCE, Problem, ProblemBuilder};
use crate::theorems::TodReading;

/// `--protocol`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub(super) enum ProtocolArg {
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

/// The problem for these gains and knobs; a refused knob names its flag.
pub(super) fn build_problem(
    protocol: ProtocolKind,
    gains: Gains,
    solver: &SolverArgs,
    weights: Option<Vec<DMatrix<f64>>>,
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
pub(super) enum ReadingArg {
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
pub(super) struct SolverArgs {
    /// Reading of eq:LMI_TOD's index sets (TOD only).
    #[arg(long, value_enum, default_value_t = ReadingArg::Paper)]
    pub(super) reading: ReadingArg,
    /// Strictness margin ε: LMIs must hold as ≤ −ε·s·I, variables ≥ ε·s·I, where s is
    /// the largest gain eigenvalue.
    #[arg(long, value_name = "EPS", default_value_t = DEFAULT_MARGIN)]
    margin: f64,
    /// Bisection tolerance in seconds.
    #[arg(long, value_name = "S", default_value_t = DEFAULT_TOLERANCE)]
    tolerance: f64,
}

impl SolverArgs {
    fn configure(&self, b: ProblemBuilder) -> ProblemBuilder {
        b.tod_reading(self.reading.into())
            .margin(self.margin)
            .tolerance(self.tolerance)
    }
}
