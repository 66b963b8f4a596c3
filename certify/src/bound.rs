//! Largest certified MATI for a given MAD, and largest certified MAD for a given MATI,
//! by bisection.
//!
//! Feasibility is monotone: the LMIs only get harder as h_M, h_S grow (the scalar case
//! is in [`crate::closed_form`]; in general a Lyapunov–Krasovskii functional for a
//! larger delay bound also covers every smaller one). The bisection keeps the invariant
//! "`lo` has a verified certificate, `hi` has none", so the reported value is always one
//! the solver certified, whatever it said elsewhere; an inconclusive answer counts as
//! "not certified" and is counted in [`Search::inconclusive`].

use std::fmt;

use serde::Serialize;

use crate::problem::{Certificate, CertifyError, DelayBounds, Problem, Protocol, Verdict};

/// How a bisection went. Under TOD the bisection runs over h_M once per [`Problem`]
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

/// Result of [`Problem::max_mati`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MatiBound {
    /// The protocol.
    pub protocol: Protocol,
    /// The MAD the bound is for, seconds.
    pub mad: f64,
    /// Largest MATI with a verified certificate; `None` when not even MATI = tolerance is
    /// certified.
    pub mati_max: Option<f64>,
    /// h_M = mati_max + MAD.
    pub h_m: Option<f64>,
    /// h_S = N·mati_max + MAD (RR only).
    pub h_s: Option<f64>,
    /// The certificate at `mati_max`.
    pub certificate: Option<Certificate>,
    /// When `mati_max` is `None`: the verdict at the smallest MATI probed.
    pub refusal: Option<Verdict>,
    /// Bisection details.
    pub search: Search,
}

/// Result of [`Problem::max_mad`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MadBound {
    /// The protocol.
    pub protocol: Protocol,
    /// The sampling bound MATI the bound is for, seconds.
    pub mati: f64,
    /// Largest MAD with a verified certificate; `None` when not even MAD = 0 is
    /// certified.
    pub mad_max: Option<f64>,
    /// h_M = MATI + mad_max.
    pub h_m: Option<f64>,
    /// h_S = N·MATI + mad_max (RR only).
    pub h_s: Option<f64>,
    /// The certificate at `mad_max`.
    pub certificate: Option<Certificate>,
    /// When `mad_max` is `None`: the verdict at MAD = 0.
    pub refusal: Option<Verdict>,
    /// Bisection details.
    pub search: Search,
}

/// Why [`Problem::max_mati`] failed.
#[derive(Debug, Clone, PartialEq)]
pub enum MaxMatiError {
    /// MAD must be finite and ≥ 0.
    Mad(f64),
    /// The solver refused the problem data (a bug here, not a verdict).
    SolverSetup(String),
}

impl fmt::Display for MaxMatiError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            MaxMatiError::Mad(v) => {
                write!(
                    f,
                    "MAD {v} is not allowed: it must be a finite number ≥ 0 (seconds)"
                )
            }
            MaxMatiError::SolverSetup(m) => write!(f, "the SDP solver refused the problem: {m}"),
        }
    }
}

impl std::error::Error for MaxMatiError {}

/// Why [`Problem::max_mad`] failed.
#[derive(Debug, Clone, PartialEq)]
pub enum MaxMadError {
    /// MATI must be finite and > 0.
    Mati(f64),
    /// The solver refused the problem data (a bug here, not a verdict).
    SolverSetup(String),
}

impl fmt::Display for MaxMadError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            MaxMadError::Mati(v) => {
                write!(
                    f,
                    "MATI {v} is not allowed: it must be a finite number > 0 (seconds)"
                )
            }
            MaxMadError::SolverSetup(m) => write!(f, "the SDP solver refused the problem: {m}"),
        }
    }
}

impl std::error::Error for MaxMadError {}

/// A finished bisection: the best certified value with its certificate, or the verdict
/// that refused the starting point.
#[derive(Debug, Clone)]
pub(crate) struct Outcome {
    best: Option<(f64, Certificate)>,
    refusal: Option<Verdict>,
    search: Search,
}

/// The shared TOD bisection over h_M.
pub(crate) type HmSearch = Outcome;

/// Bisection of a monotone predicate on [start, ∞): `probe(v)` must be certified at
/// `start` for any result; `upper` is where the necessary condition says it must fail.
fn bisect(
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

fn setup_message(e: CertifyError) -> String {
    e.to_string()
}

impl Problem {
    /// The largest MATI that Theorem 1 (RR) or 2 (TOD) certifies for delays ≤ `mad`,
    /// to within the builder's tolerance.
    ///
    /// The search starts at MATI = tolerance; if that is not certified the answer is
    /// `None` with the solver's verdict in [`MatiBound::refusal`]. The bracket's upper
    /// end is the necessary condition h_M + h_S < 2λ* (RR) or h_M < λ* (TOD), with
    /// λ* = min_i λ_min((K_i^p)^{-1/2} K_i^d (K_i^p)^{-1/2}).
    pub fn max_mati(&self, mad: f64) -> Result<MatiBound, MaxMatiError> {
        if !(mad.is_finite() && mad >= 0.0) {
            return Err(MaxMatiError::Mad(mad));
        }
        let tol = self.tolerance;
        let lambda = self.gains().damping_ratio_bound();
        let slaves = self.gains().slaves() as f64;
        let outcome = match self.protocol() {
            Protocol::RoundRobin => {
                let upper = (2.0 * lambda - 2.0 * mad) / (slaves + 1.0);
                bisect(tol, upper, tol, |mati| {
                    self.certify(mati, mad).map_err(setup_message)
                })
                .map_err(MaxMatiError::SolverSetup)?
            }
            Protocol::TryOnceDiscard => {
                let hm = self.tod_h_m_search().map_err(MaxMatiError::SolverSetup)?;
                self.shift_tod(hm, mad, || self.certify(tol, mad))
                    .map_err(MaxMatiError::SolverSetup)?
            }
        };
        let (mati_max, certificate) = split(outcome.best);
        let bounds = mati_max.map(|m| self.delay_bounds(m, mad));
        Ok(MatiBound {
            protocol: self.protocol(),
            mad,
            mati_max,
            h_m: bounds.map(|b| b.h_m),
            h_s: bounds.and_then(|b| b.h_s),
            certificate,
            refusal: outcome.refusal,
            search: outcome.search,
        })
    }

    /// The largest MAD that Theorem 1 (RR) or 2 (TOD) certifies for sampling intervals
    /// ≤ `mati`, to within the builder's tolerance; `None` if MAD = 0 is not certified.
    pub fn max_mad(&self, mati: f64) -> Result<MadBound, MaxMadError> {
        if !(mati.is_finite() && mati > 0.0) {
            return Err(MaxMadError::Mati(mati));
        }
        let tol = self.tolerance;
        let lambda = self.gains().damping_ratio_bound();
        let slaves = self.gains().slaves() as f64;
        let outcome = match self.protocol() {
            Protocol::RoundRobin => {
                let upper = lambda - 0.5 * (slaves + 1.0) * mati;
                bisect(0.0, upper, tol, |mad| {
                    self.certify(mati, mad).map_err(setup_message)
                })
                .map_err(MaxMadError::SolverSetup)?
            }
            Protocol::TryOnceDiscard => {
                let hm = self.tod_h_m_search().map_err(MaxMadError::SolverSetup)?;
                // MAD may be 0 (not just ≥ tolerance): shift by MATI − tolerance, then
                // take the tolerance back off.
                self.shift_tod(hm, mati - tol, || self.certify(mati, 0.0))
                    .map_err(MaxMadError::SolverSetup)?
                    .map_values(|v| (v - tol).max(0.0))
            }
        };
        let (mad_max, certificate) = split(outcome.best);
        let bounds = mad_max.map(|d| self.delay_bounds(mati, d));
        Ok(MadBound {
            protocol: self.protocol(),
            mati,
            mad_max,
            h_m: bounds.map(|b| b.h_m),
            h_s: bounds.and_then(|b| b.h_s),
            certificate,
            refusal: outcome.refusal,
            search: outcome.search,
        })
    }

    /// The shared TOD bisection over h_M ∈ [tolerance, λ*], computed on first use.
    fn tod_h_m_search(&self) -> Result<&HmSearch, String> {
        let tol = self.tolerance;
        let lambda = self.gains().damping_ratio_bound();
        self.tod_h_m
            .get_or_init(|| {
                bisect(tol, lambda, tol, |h_m| {
                    self.solve_at(DelayBounds { h_m, h_s: None })
                        .map_err(setup_message)
                })
            })
            .as_ref()
            .map_err(|e| e.clone())
    }

    /// Turns the h_M search into a search over h_M − `offset` (MATI = h_M − MAD, or
    /// MAD = h_M − MATI), which must stay ≥ the tolerance. When it does not, the point
    /// at the smallest admissible value is asked directly, so a refusal always carries
    /// the solver's own verdict at that point.
    fn shift_tod(
        &self,
        hm: &HmSearch,
        offset: f64,
        smallest: impl FnOnce() -> Result<Verdict, CertifyError>,
    ) -> Result<Outcome, String> {
        let tol = self.tolerance;
        let mut search = Search {
            not_certified_at: hm.search.not_certified_at - offset,
            ..hm.search.clone()
        };
        if let Some((h, cert)) = &hm.best
            && h - offset >= tol
        {
            return Ok(Outcome {
                best: Some((h - offset, cert.clone())),
                refusal: None,
                search,
            });
        }
        let verdict = smallest().map_err(setup_message)?;
        search.solves += 1;
        if matches!(verdict, Verdict::Inconclusive { .. }) {
            search.inconclusive += 1;
        }
        Ok(match verdict {
            Verdict::Feasible(cert) => Outcome {
                best: Some((tol, cert)),
                refusal: None,
                search,
            },
            other => {
                search.not_certified_at = tol;
                Outcome {
                    best: None,
                    refusal: Some(other),
                    search,
                }
            }
        })
    }
}

impl Outcome {
    fn map_values(mut self, f: impl Fn(f64) -> f64) -> Outcome {
        if let Some((v, _)) = &mut self.best {
            *v = f(*v);
        }
        self.search.not_certified_at = f(self.search.not_certified_at);
        self
    }
}

fn split(best: Option<(f64, Certificate)>) -> (Option<f64>, Option<Certificate>) {
    match best {
        Some((v, c)) => (Some(v), Some(c)),
        None => (None, None),
    }
}
