//! Bisection of a monotone feasibility predicate: the search every bound of
//! [`crate::bound`] runs, and the record of how it went.
//!
//! The invariant is "`lo` has a verified certificate, `hi` has none", so the value a
//! search reports is always one the solver certified, whatever it said elsewhere; an
//! inconclusive answer counts as "not certified" and is counted in
//! [`Search::inconclusive`].

use serde::Serialize;

use crate::verdict::{Certificate, Verdict};

/// How a bisection went. Under TOD the bisection runs over h_M once per [`crate::Problem`]
/// and is shared by every MAD (and MATI) asked about; its figures are then those of
/// that shared search, shifted to the quantity asked for.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Search {
    /// Solver calls behind this answer.
    pub solves: u32,
    /// How many of them were [`Verdict::Inconclusive`] (treated as "not certified").
    pub inconclusive: u32,
    /// The smallest value probed that was not certified (the bracket's upper end): the
    /// true bound of the LMIs lies in `[found, not_certified_at]` up to the tolerance,
    /// if every answer was conclusive.
    pub not_certified_at: f64,
    /// The bisection tolerance, seconds.
    pub tolerance: f64,
}

/// A finished bisection: the best certified value with its certificate, or the verdict
/// that refused the starting point.
#[derive(Debug, Clone)]
pub(crate) struct Outcome {
    pub(crate) best: Option<(f64, Certificate)>,
    pub(crate) refusal: Option<Verdict>,
    pub(crate) search: Search,
}

/// The shared TOD bisection over h_M.
pub(crate) type HmSearch = Outcome;

/// Bisection of a monotone predicate on [start, ∞): `probe(v)` must be certified at
/// `start` for any result; `upper` is where the necessary condition says it must fail.
pub(crate) fn bisect(
    start: f64,
    upper: f64,
    tolerance: f64,
    mut probe: impl FnMut(f64) -> Result<Verdict, String>,
) -> Result<Outcome, String> {
    let mut search = Search {
        solves: 0,
        inconclusive: 0,
        not_certified_at: f64::INFINITY,
        tolerance,
    };
    let mut call = |v: f64, search: &mut Search| -> Result<Verdict, String> {
        let verdict = probe(v)?;
        search.solves += 1;
        if matches!(verdict, Verdict::Inconclusive { .. }) {
            search.inconclusive += 1;
        }
        Ok(verdict)
    };
    let first = call(start, &mut search)?;
    let Verdict::Feasible(cert) = first else {
        search.not_certified_at = start;
        return Ok(Outcome {
            best: None,
            refusal: Some(first),
            search,
        });
    };
    let mut lo = start;
    let mut best = cert;
    // The necessary condition gives the bracket, but it is probed rather than trusted:
    // if it were ever certified the bracket grows, so a mistake in that derivation
    // could only cost solver calls, never a wrong bound. The probe sits 1 % beyond the
    // bound because exactly at it (where the homogeneous RR bound lies) the solver can
    // only stall; 1 % out, infeasibility is detected in about ten iterations.
    let mut hi = (1.01 * upper + tolerance).max(start + tolerance);
    for _ in 0..64 {
        match call(hi, &mut search)? {
            Verdict::Feasible(c) => {
                lo = hi;
                best = c;
                hi = 2.0 * hi + tolerance;
            }
            _ => break,
        }
    }
    while hi - lo > tolerance {
        let mid = 0.5 * (lo + hi);
        match call(mid, &mut search)? {
            Verdict::Feasible(c) => {
                lo = mid;
                best = c;
            }
            _ => hi = mid,
        }
    }
    search.not_certified_at = hi;
    Ok(Outcome {
        best: Some((lo, best)),
        refusal: None,
        search,
    })
}

impl Outcome {
    pub(crate) fn map_values(mut self, f: impl Fn(f64) -> f64) -> Outcome {
        if let Some((v, _)) = &mut self.best {
            *v = f(*v);
        }
        self.search.not_certified_at = f(self.search.not_certified_at);
        self
    }
}
