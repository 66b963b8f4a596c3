//! Try-Once-Discard, `eq:eta_TOD` and `eq:Def_TOD`.

use super::{GrantContext, Protocol};
use nalgebra::{DMatrix, DVector};

/// Grants the live slave with the greatest weighted error |√Q_i η_i|² = η_iᵀ Q_i η_i,
/// η_i = q̂_si(s_{k−1}) − q_si(s_k), the lowest index among equals (the paper allows
/// "any index"; a fixed rule keeps runs reproducible).
#[derive(Debug, Clone)]
pub struct TryOnceDiscard {
    weights: Vec<DMatrix<f64>>,
    eta: DVector<f64>,
    weighted: DVector<f64>,
}

impl TryOnceDiscard {
    /// A TOD protocol with weighting matrices Q_i (symmetric positive definite).
    pub fn new(weights: Vec<DMatrix<f64>>) -> Self {
        let n = weights.first().map_or(0, |q| q.nrows());
        TryOnceDiscard {
            weights,
            eta: DVector::zeros(n),
            weighted: DVector::zeros(n),
        }
    }

    /// η_iᵀ Q_i η_i for slave i, computed without allocating.
    fn score(&mut self, i: usize, ctx: &GrantContext<'_>) -> f64 {
        self.eta.copy_from(&ctx.last_sent[i]);
        self.eta -= &ctx.samples[i];
        self.weights[i].mul_to(&self.eta, &mut self.weighted);
        self.eta.dot(&self.weighted)
    }
}

impl Protocol for TryOnceDiscard {
    fn name(&self) -> &'static str {
        "tod"
    }

    fn select(&mut self, ctx: &GrantContext<'_>) -> Option<usize> {
        let mut best: Option<(usize, f64)> = None;
        for i in 0..self.weights.len() {
            if !ctx.live.get(i).copied().unwrap_or(false) {
                continue;
            }
            let s = self.score(i, ctx);
            // Strictly greater keeps the lowest index on ties.
            if best.is_none_or(|(_, b)| s > b) {
                best = Some((i, s));
            }
        }
        best.map(|(i, _)| i)
    }
}
