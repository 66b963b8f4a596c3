//! LMI certification of the scheduled teleoperation loop (Li et al., Sections III–IV).
//!
//! Given the slaves' gains K_i^p, K_i^d, a protocol and a delay bound MAD, this crate
//! decides with an SDP solver (clarabel, PSD cone) whether
//!
//! * Theorem 1 (`eq:LMI_RR`, Round-Robin): there are R_m > 0, R_si > 0 with Π_i < 0 for
//!   every slave, where h_M = MATI + MAD and h_S = N·MATI + MAD;
//! * Theorem 2 (`eq:LMI_TOD` with Lemma 3's `eq:Omega_TOD`, Try-Once-Discard): there are
//!   R_m, R_si, G_i, Q_i, U_i > 0 with Ω_i < 0 and Σ_i < 0, Π_i taken with h_S replaced
//!   by h_M; the Q_i found are weights the TOD protocol `eq:Def_TOD` can use;
//!
//! and finds the largest certified MATI (or MAD) by bisection.
//!
//! The verdict is the solver's, reported as it is ([`Verdict`]): a feasible point is
//! re-checked with our own eigen-decomposition before it is called a certificate;
//! anything the solver could not settle is [`Verdict::Inconclusive`], never rounded to
//! either side.
//!
//! The crate also holds the command line of the `teleop-certify` binary ([`cmd`]), which
//! `teleop certify …` runs: kept apart from `teleop`, only this binary links OpenBLAS.
//!
//! ```no_run
//! use teleop_certify::{Gains, Problem, ProtocolKind};
//! let gains = Gains::scalar(3, 2, &[20.0], &[20.0])?;
//! let problem = Problem::builder(ProtocolKind::Rr, gains).build()?;
//! let bound = problem.max_mati(0.2)?;
//! teleop_cli::outln!("{:?}", bound.mati_max); // ≈ 0.4, Table I
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

// clarabel's `sdp-openblas` feature needs a BLAS/LAPACK to link against; naming the
// crate pulls in the system OpenBLAS.
extern crate openblas_src as _;

mod assess;
mod bisect;
mod bound;
pub mod closed_form;
pub mod cmd;
mod gains;
mod law;
mod lmi;
pub mod map;
mod problem;
pub mod sampled;
mod tables;
mod theorems;
mod verdict;

pub use assess::Assessment;
pub use bisect::Search;
pub use bound::{MadBound, MatiBound, MaxMadError, MaxMatiError};
pub use gains::{GainKind, Gains, GainsError};
pub use law::LawCheck;
pub use problem::{
    BuildError, CertifyError, DEFAULT_MARGIN, DEFAULT_MAX_ITERATIONS, DEFAULT_TOLERANCE,
    DelayBounds, Problem, ProblemBuilder,
};
pub use tables::{
    PAPER_PRECISION, PaperTables, Quantity, TableCell, TablesError, TablesOptions, caption,
    paper_tables, tolerance,
};
/// The protocol decides the theorem: Round-Robin is Theorem 1 (`eq:LMI_RR`),
/// Try-Once-Discard Lemma 3 (`eq:Omega_TOD`) with Theorem 2 (`eq:LMI_TOD`).
pub use teleop_common::config::ProtocolKind;
pub use theorems::TodReading;
pub use verdict::{Certificate, SolverReport, Verdict};
