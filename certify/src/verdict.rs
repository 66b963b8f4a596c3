//! The solver's verdict on one (MATI, MAD) and the certificate behind a feasible one.

use nalgebra::DMatrix;
use serde::Serialize;

/// What clarabel reported, verbatim.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SolverReport {
    /// clarabel's `SolverStatus`, e.g. "Solved", "PrimalInfeasible", "MaxIterations".
    pub status: String,
    /// Interior-point iterations.
    pub iterations: u32,
    /// Solve time in seconds as measured by clarabel.
    pub solve_time_s: f64,
}

/// A feasible point of the theorem's LMIs, in the units of the given gains.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Certificate {
    /// R_m > 0 (master velocity weight of V_3).
    #[serde(serialize_with = "rows")]
    pub r_m: DMatrix<f64>,
    /// R_si > 0, one per slave.
    #[serde(serialize_with = "rows_list")]
    pub r_s: Vec<DMatrix<f64>>,
    /// G_i > 0 of V_G (TOD only; empty for RR).
    #[serde(serialize_with = "rows_list")]
    pub g: Vec<DMatrix<f64>>,
    /// Q_i > 0: the weights of the TOD protocol `eq:Def_TOD` (TOD only; empty for RR).
    #[serde(serialize_with = "rows_list")]
    pub q: Vec<DMatrix<f64>>,
    /// U_i > 0 of W_e (TOD only; empty for RR).
    #[serde(serialize_with = "rows_list")]
    pub u: Vec<DMatrix<f64>>,
    /// min over every constraint (LMIs and variable positivity) of −λ_max(F(x)), checked
    /// with our own eigen-decomposition, in the units of the given gains: every LMI holds
    /// strictly with at least this much room.
    pub slack: f64,
    /// The strictness margin that was demanded, in the same units (ε · gain scale).
    pub demanded_margin: f64,
    /// The solver's own report.
    pub solver: SolverReport,
}

/// The solver's verdict on one (MATI, MAD), as it is.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "verdict", rename_all = "snake_case")]
pub enum Verdict {
    /// clarabel found a point (status Solved or AlmostSolved) and our independent
    /// eigenvalue check confirms every LMI holds with at least half the demanded margin.
    Feasible(Certificate),
    /// clarabel returned a certificate of primal infeasibility (status
    /// PrimalInfeasible): no point satisfies the LMIs with the demanded margin.
    Infeasible(SolverReport),
    /// Anything else: reduced-accuracy infeasibility, iteration limit, numerical error,
    /// lack of progress, or a "solved" point that failed our eigenvalue check. Neither
    /// stability nor its absence is claimed.
    Inconclusive {
        /// What clarabel said.
        solver: SolverReport,
        /// Why this is not a verdict.
        reason: String,
    },
}

impl Verdict {
    /// True only for [`Verdict::Feasible`].
    pub fn is_feasible(&self) -> bool {
        matches!(self, Verdict::Feasible(_))
    }

    /// The certificate, if feasible.
    pub fn certificate(&self) -> Option<&Certificate> {
        match self {
            Verdict::Feasible(c) => Some(c),
            _ => None,
        }
    }

    /// "feasible", "infeasible" or "inconclusive".
    pub fn name(&self) -> &'static str {
        match self {
            Verdict::Feasible(_) => "feasible",
            Verdict::Infeasible(_) => "infeasible",
            Verdict::Inconclusive { .. } => "inconclusive",
        }
    }
}

fn rows<S: serde::Serializer>(m: &DMatrix<f64>, s: S) -> Result<S::Ok, S::Error> {
    let rows: Vec<Vec<f64>> = (0..m.nrows())
        .map(|r| m.row(r).iter().copied().collect())
        .collect();
    rows.serialize(s)
}

fn rows_list<S: serde::Serializer>(list: &[DMatrix<f64>], s: S) -> Result<S::Ok, S::Error> {
    let all: Vec<Vec<Vec<f64>>> = list
        .iter()
        .map(|m| {
            (0..m.nrows())
                .map(|r| m.row(r).iter().copied().collect())
                .collect()
        })
        .collect();
    all.serialize(s)
}
