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
use teleop_common::config::ProtocolKind;

use crate::bisect::{HmSearch, Outcome, Search, bisect};
use crate::problem::{CertifyError, DelayBounds, Problem};
use crate::verdict::{Certificate, Verdict};

/// Result of [`Problem::max_mati`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MatiBound {
    /// The protocol.
    pub protocol: ProtocolKind,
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
    pub protocol: ProtocolKind,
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
            ProtocolKind::Rr => {
                let upper = (2.0 * lambda - 2.0 * mad) / (slaves + 1.0);
                bisect(tol, upper, tol, |mati| {
                    self.certify(mati, mad).map_err(setup_message)
                })
                .map_err(MaxMatiError::SolverSetup)?
            }
            ProtocolKind::Tod => {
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
            ProtocolKind::Rr => {
                let upper = lambda - 0.5 * (slaves + 1.0) * mati;
                bisect(0.0, upper, tol, |mad| {
                    self.certify(mati, mad).map_err(setup_message)
                })
                .map_err(MaxMadError::SolverSetup)?
            }
            ProtocolKind::Tod => {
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

fn split(best: Option<(f64, Certificate)>) -> (Option<f64>, Option<Certificate>) {
    match best {
        Some((v, c)) => (Some(v), Some(c)),
        None => (None, None),
    }
}
