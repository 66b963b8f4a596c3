//! The certification problem: a protocol, the gains and the numerical knobs, evaluated
//! at a sampling bound MATI and a delay bound MAD.

use std::fmt;

use clarabel::solver::SolverStatus;
use nalgebra::DMatrix;
use serde::Serialize;
use teleop_common::config::ProtocolKind;

use crate::bisect::HmSearch;
use crate::gains::{GainKind, Gains, GainsError, max_eigenvalue, scalar_of, validated};
use crate::lmi::{MatrixVar, max_eigenvalue_over, solve_feasibility};
use crate::theorems::{self, TodReading};
use crate::verdict::{Certificate, SolverReport, Verdict};

/// The delay bounds of the theorems, in seconds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct DelayBounds {
    /// h_M: bound on the age of the master's sample at the slaves (and, under TOD, of
    /// every sample).
    pub h_m: f64,
    /// h_S: bound on the age of a slave's sample at the master under RR; `None` for TOD.
    pub h_s: Option<f64>,
}

impl DelayBounds {
    /// The delay bounds the theorem for `protocol` uses for a given MATI and MAD: RR
    /// is Theorem 1 (`eq:LMI_RR`), TOD Lemma 3 (`eq:Omega_TOD`) with Theorem 2
    /// (`eq:LMI_TOD`).
    ///
    /// RR: h_M = MATI + MAD (master-to-slave, `d_m`), h_S = N·MATI + MAD (slave i's
    /// sample can be up to N sampling intervals old, `d_si`). TOD: the paper replaces
    /// h_S by h_M, so only h_M exists (`eq:D_Bound_TOD`).
    pub fn of(protocol: ProtocolKind, slaves: usize, mati: f64, mad: f64) -> DelayBounds {
        let h_m = mati + mad;
        match protocol {
            ProtocolKind::Rr => DelayBounds {
                h_m,
                h_s: Some(slaves as f64 * mati + mad),
            },
            ProtocolKind::Tod => DelayBounds { h_m, h_s: None },
        }
    }
}

/// Why [`ProblemBuilder::build`] refused.
#[derive(Debug, Clone, PartialEq)]
pub enum BuildError {
    /// The strictness margin ε must be finite and in (0, 0.1].
    Margin(f64),
    /// The bisection tolerance must be finite and in (0, 0.01].
    Tolerance(f64),
    /// The solver needs at least one iteration.
    ZeroIterations,
    /// Theorem 2 divides by N − 1 (`eq:Omega_TOD`) and TOD schedules among several
    /// slaves: it needs N ≥ 2.
    TodNeedsTwoSlaves {
        /// The N that was given.
        slaves: usize,
    },
    /// [`ProblemBuilder::tod_weights`] got a different number of weights than slaves.
    TodWeightCount {
        /// Weights given.
        given: usize,
        /// N.
        slaves: usize,
    },
    /// A TOD weight is not a symmetric positive-definite n×n matrix.
    TodWeight(GainsError),
    /// TOD weights were given for a Round-Robin problem.
    WeightsWithoutTod,
}

impl fmt::Display for BuildError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            BuildError::Margin(m) => write!(
                f,
                "strictness margin {m} is not allowed: it must be a number in (0, 0.1]"
            ),
            BuildError::Tolerance(t) => write!(
                f,
                "bisection tolerance {t} is not allowed: it must be a number in (0, 0.01]"
            ),
            BuildError::ZeroIterations => {
                f.write_str("max iterations 0 is not allowed: it must be at least 1")
            }
            BuildError::TodNeedsTwoSlaves { slaves } => write!(
                f,
                "TOD with {slaves} slave(s) is not defined: Theorem 2 needs at least 2 slaves"
            ),
            BuildError::TodWeightCount { given, slaves } => write!(
                f,
                "{given} TOD weights given for {slaves} slaves: give exactly one per slave"
            ),
            BuildError::TodWeight(e) => write!(f, "{e}"),
            BuildError::WeightsWithoutTod => {
                f.write_str("TOD weights were given but the protocol is RR: they only apply to TOD")
            }
        }
    }
}

impl std::error::Error for BuildError {}

/// Why [`Problem::certify`] could not produce a verdict.
#[derive(Debug, Clone, PartialEq)]
pub enum CertifyError {
    /// MATI must be finite and > 0 (Assumption 1).
    Mati(f64),
    /// MAD must be finite and ≥ 0 (Assumption 1).
    Mad(f64),
    /// clarabel refused the problem data or settings (a bug here, not a verdict).
    SolverSetup(String),
}

impl fmt::Display for CertifyError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CertifyError::Mati(v) => {
                write!(
                    f,
                    "MATI {v} is not allowed: it must be a finite number > 0 (seconds)"
                )
            }
            CertifyError::Mad(v) => {
                write!(
                    f,
                    "MAD {v} is not allowed: it must be a finite number ≥ 0 (seconds)"
                )
            }
            CertifyError::SolverSetup(m) => write!(f, "the SDP solver refused the problem: {m}"),
        }
    }
}

impl std::error::Error for CertifyError {}

/// Default strictness margin ε, in units of the largest gain eigenvalue.
pub const DEFAULT_MARGIN: f64 = 1e-6;
/// Default bisection tolerance on MATI / MAD, in seconds.
pub const DEFAULT_TOLERANCE: f64 = 1e-5;
/// Default iteration cap of clarabel. Conclusive answers on these problems take 6–15
/// iterations; what runs longer is a point within ~1e-4 of the feasibility boundary on
/// its infeasible side, where the solver stalls and the answer would be inconclusive
/// anyway, so the cap only bounds the cost of those.
pub const DEFAULT_MAX_ITERATIONS: u32 = 50;

/// Builds a [`Problem`]. Start with [`Problem::builder`].
#[derive(Debug, Clone)]
pub struct ProblemBuilder {
    protocol: ProtocolKind,
    gains: Gains,
    margin: f64,
    reading: TodReading,
    tolerance: f64,
    max_iterations: u32,
    weights: Option<Vec<DMatrix<f64>>>,
}

impl ProblemBuilder {
    /// Fix the shape of the TOD weights: Q_i = c·W_i with the given W_i (e.g. the
    /// weights a scenario's scheduler uses) and only the common scale c > 0 free, which
    /// the protocol `eq:Def_TOD` cannot tell apart. Without this (the default) Q_i are
    /// free decision variables, as in Theorem 2, and the certificate says which Q_i the
    /// scheduler must use.
    pub fn tod_weights(mut self, weights: Vec<DMatrix<f64>>) -> Self {
        self.weights = Some(weights);
        self
    }

    /// Strictness margin ε (default [`DEFAULT_MARGIN`]).
    ///
    /// The strict LMIs `F < 0`, `X > 0` of the theorems are solved as `F ⪯ −ε s I` and
    /// `X ⪰ ε s I`, where s is the largest eigenvalue over all K_i^p, K_i^d (the
    /// normalisation: the LMIs are homogeneous of degree one in gains and variables, so
    /// the solver always sees gains of size ≤ 1). A larger ε makes every "feasible"
    /// more robust and every bound a little smaller; 1e-6 moves the tables' bounds by
    /// well under 1e-5 s.
    pub fn margin(mut self, epsilon: f64) -> Self {
        self.margin = epsilon;
        self
    }

    /// Index-set reading of `eq:LMI_TOD` (default [`TodReading::Paper`]); ignored for RR.
    pub fn tod_reading(mut self, reading: TodReading) -> Self {
        self.reading = reading;
        self
    }

    /// Bisection tolerance for [`Problem::max_mati`] / [`Problem::max_mad`], seconds
    /// (default [`DEFAULT_TOLERANCE`]).
    pub fn tolerance(mut self, seconds: f64) -> Self {
        self.tolerance = seconds;
        self
    }

    /// clarabel's iteration cap (default [`DEFAULT_MAX_ITERATIONS`]); reaching it gives
    /// [`Verdict::Inconclusive`].
    pub fn max_iterations(mut self, iterations: u32) -> Self {
        self.max_iterations = iterations;
        self
    }

    /// Checks the knobs and returns the problem.
    pub fn build(self) -> Result<Problem, BuildError> {
        if !(self.margin.is_finite() && self.margin > 0.0 && self.margin <= 0.1) {
            return Err(BuildError::Margin(self.margin));
        }
        if !(self.tolerance.is_finite() && self.tolerance > 0.0 && self.tolerance <= 0.01) {
            return Err(BuildError::Tolerance(self.tolerance));
        }
        if self.max_iterations == 0 {
            return Err(BuildError::ZeroIterations);
        }
        if self.protocol == ProtocolKind::Tod && self.gains.slaves() < 2 {
            return Err(BuildError::TodNeedsTwoSlaves {
                slaves: self.gains.slaves(),
            });
        }
        let n = self.gains.dof();
        let weights = match self.weights {
            None => None,
            Some(_) if self.protocol == ProtocolKind::Rr => {
                return Err(BuildError::WeightsWithoutTod);
            }
            Some(w) if w.len() != self.gains.slaves() => {
                return Err(BuildError::TodWeightCount {
                    given: w.len(),
                    slaves: self.gains.slaves(),
                });
            }
            Some(w) => {
                let checked = w
                    .iter()
                    .enumerate()
                    .map(|(i, m)| validated(GainKind::TodWeight, i + 1, n, m))
                    .collect::<Result<Vec<_>, _>>()
                    .map_err(BuildError::TodWeight)?;
                // Only the shape matters (c is free), so scale to a largest eigenvalue
                // of 1 for the solver's sake.
                let top = checked.iter().map(max_eigenvalue).fold(0.0, f64::max);
                Some(checked.into_iter().map(|m| m / top).collect::<Vec<_>>())
            }
        };
        let scale = self.gains.scale();
        let scalar_weights = match &weights {
            None => Some(None),
            Some(w) => w
                .iter()
                .map(|m| scalar_of(m).map(|k| DMatrix::from_element(1, 1, k)))
                .collect::<Option<Vec<_>>>()
                .map(Some),
        };
        let (normalized, weights, expand_to) = match (self.gains.as_scalar(), scalar_weights) {
            (Some(g), Some(w)) => (g.scaled(scale), w, n),
            _ => (self.gains.scaled(scale), weights, 1),
        };
        Ok(Problem {
            normalized,
            weights,
            expand_to,
            scale,
            protocol: self.protocol,
            gains: self.gains,
            margin: self.margin,
            reading: self.reading,
            tolerance: self.tolerance,
            max_iterations: self.max_iterations,
            tod_h_m: std::sync::OnceLock::new(),
        })
    }
}

/// Theorem 1 or 2 for fixed gains, ready to be evaluated at any (MATI, MAD).
#[derive(Debug, Clone)]
pub struct Problem {
    protocol: ProtocolKind,
    gains: Gains,
    /// The gains the solver sees: divided by `scale` and, when every gain is a multiple
    /// of I_n, reduced to n = 1 (see `Gains::as_scalar`).
    normalized: Gains,
    /// n to expand a reduced certificate back to (r ↦ r·I_n); 1 when not reduced.
    expand_to: usize,
    /// Fixed TOD weight shapes W_i (normalised, reduced like the gains), if any.
    weights: Option<Vec<DMatrix<f64>>>,
    scale: f64,
    margin: f64,
    reading: TodReading,
    pub(crate) tolerance: f64,
    max_iterations: u32,
    /// Under TOD the LMIs see MATI and MAD only through h_M = MATI + MAD, so one
    /// bisection over h_M answers `max_mati` for every MAD and `max_mad` for every MATI.
    pub(crate) tod_h_m: std::sync::OnceLock<Result<HmSearch, String>>,
}

impl Problem {
    /// A builder with the defaults for every knob.
    pub fn builder(protocol: ProtocolKind, gains: Gains) -> ProblemBuilder {
        ProblemBuilder {
            protocol,
            gains,
            margin: DEFAULT_MARGIN,
            reading: TodReading::Paper,
            tolerance: DEFAULT_TOLERANCE,
            max_iterations: DEFAULT_MAX_ITERATIONS,
            weights: None,
        }
    }

    /// The protocol.
    pub fn protocol(&self) -> ProtocolKind {
        self.protocol
    }

    /// The gains, as given.
    pub fn gains(&self) -> &Gains {
        &self.gains
    }

    /// Whether the TOD weights' shapes are fixed ([`ProblemBuilder::tod_weights`]).
    pub fn has_fixed_tod_weights(&self) -> bool {
        self.weights.is_some()
    }

    /// The TOD reading.
    pub fn tod_reading(&self) -> TodReading {
        self.reading
    }

    /// The strictness margin ε (relative to the gain scale).
    pub fn margin(&self) -> f64 {
        self.margin
    }

    /// The bisection tolerance in seconds.
    pub fn tolerance(&self) -> f64 {
        self.tolerance
    }

    /// h_M and h_S for this problem's protocol and N.
    pub fn delay_bounds(&self, mati: f64, mad: f64) -> DelayBounds {
        DelayBounds::of(self.protocol, self.gains.slaves(), mati, mad)
    }

    /// Asks the solver whether the theorem certifies sampling intervals ≤ `mati` and
    /// delays ≤ `mad` (seconds).
    pub fn certify(&self, mati: f64, mad: f64) -> Result<Verdict, CertifyError> {
        if !(mati.is_finite() && mati > 0.0) {
            return Err(CertifyError::Mati(mati));
        }
        if !(mad.is_finite() && mad >= 0.0) {
            return Err(CertifyError::Mad(mad));
        }
        self.solve_at(self.delay_bounds(mati, mad))
    }

    /// The verdict at given h_M (and h_S for RR); both are > 0 by construction.
    pub(crate) fn solve_at(&self, bounds: DelayBounds) -> Result<Verdict, CertifyError> {
        let (layout, lmis) = match self.protocol {
            ProtocolKind::Rr => theorems::round_robin(
                &self.normalized,
                bounds.h_m,
                bounds.h_s.unwrap_or(bounds.h_m),
            ),
            ProtocolKind::Tod => theorems::try_once_discard(
                &self.normalized,
                bounds.h_m,
                self.reading,
                self.weights.as_deref(),
            ),
        };
        let outcome = solve_feasibility(&lmis, layout.scalars, self.margin, self.max_iterations)
            .map_err(CertifyError::SolverSetup)?;
        let report = SolverReport {
            status: format!("{:?}", outcome.status),
            iterations: outcome.iterations,
            solve_time_s: outcome.solve_time,
        };
        match outcome.status {
            SolverStatus::Solved | SolverStatus::AlmostSolved => {
                let (worst, which) = max_eigenvalue_over(&lmis, &outcome.x);
                // Half the margin leaves room for the solver's own feasibility tolerance
                // while still proving the strict inequalities with room to spare.
                if worst.is_finite() && worst <= -0.5 * self.margin {
                    let s = self.scale;
                    let n = self.expand_to;
                    let full = |m: DMatrix<f64>| {
                        if n == 1 {
                            m * s
                        } else {
                            DMatrix::identity(n, n) * (m[(0, 0)] * s)
                        }
                    };
                    let un = |v: &MatrixVar| full(v.value(&outcome.x));
                    Ok(Verdict::Feasible(Certificate {
                        r_m: un(&layout.r_m),
                        r_s: layout.r_s.iter().map(un).collect(),
                        g: layout.g.iter().map(un).collect(),
                        q: (0..layout.q.len())
                            .map(|i| full(layout.q.value(i, &outcome.x)))
                            .collect(),
                        u: layout.u.iter().map(un).collect(),
                        slack: -worst * s,
                        demanded_margin: self.margin * s,
                        solver: report,
                    }))
                } else {
                    Ok(Verdict::Inconclusive {
                        solver: report,
                        reason: format!(
                            "the solver's point fails the check: {which} has eigenvalue {worst:.3e} (normalised), above −ε/2 = {:.3e}",
                            -0.5 * self.margin
                        ),
                    })
                }
            }
            SolverStatus::PrimalInfeasible => Ok(Verdict::Infeasible(report)),
            other => {
                let reason = match other {
                    SolverStatus::AlmostPrimalInfeasible => {
                        "infeasibility detected only to reduced accuracy"
                    }
                    SolverStatus::MaxIterations => "iteration limit reached",
                    SolverStatus::MaxTime => "time limit reached",
                    SolverStatus::NumericalError => match &outcome.panic {
                        Some(m) => {
                            return Ok(Verdict::Inconclusive {
                                solver: report,
                                reason: format!("the solver aborted on numerical trouble: {m}"),
                            });
                        }
                        None => "numerical error in the solver",
                    },
                    SolverStatus::InsufficientProgress => "the solver stopped making progress",
                    _ => "unexpected solver status for a feasibility problem",
                };
                Ok(Verdict::Inconclusive {
                    solver: report,
                    reason: reason.to_string(),
                })
            }
        }
    }
}
