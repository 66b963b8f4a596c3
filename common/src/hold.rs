//! Zero-order holds at the receivers, updated at arrival times t_k.
//!
//! The master keeps one hold per slave, q̂_si of `eq:update_qsi`; each slave keeps one
//! hold of the master's q̂_m(s_k). Initial holds are zero, as the paper sets
//! q̂(s₋₁) = 0 in `eq:eta_TOD`: before the first arrival a controller acts on a zero
//! remote position, which is why early transients are large.

use nalgebra::DVector;

/// The last sample a receiver accepted, with its sampling index k.
#[derive(Debug, Clone, PartialEq)]
pub struct ZeroOrderHold {
    value: DVector<f64>,
    k: Option<u64>,
}

impl ZeroOrderHold {
    /// A hold of dimension n holding q̂ = 0 and no sample yet.
    pub fn zero(n: usize) -> Self {
        ZeroOrderHold {
            value: DVector::zeros(n),
            k: None,
        }
    }

    /// The held value q̂.
    pub fn value(&self) -> &DVector<f64> {
        &self.value
    }

    /// Index k of the held sample, `None` before the first arrival.
    pub fn k(&self) -> Option<u64> {
        self.k
    }

    /// Accepts sample `k` unless the hold already has a newer or equal one; returns
    /// whether it changed. The network delivers in order, so a refusal would mean
    /// a reordering bug upstream, and the hold still never goes back in time.
    pub fn update(&mut self, k: u64, value: &[f64]) -> bool {
        if self.k.is_some_and(|held| held >= k) {
            return false;
        }
        self.value.copy_from_slice(value);
        self.k = Some(k);
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refuses_older_samples() {
        let mut h = ZeroOrderHold::zero(2);
        assert_eq!(h.value().as_slice(), &[0.0, 0.0]);
        assert!(h.update(3, &[1.0, 2.0]));
        assert!(!h.update(2, &[9.0, 9.0]));
        assert!(!h.update(3, &[9.0, 9.0]));
        assert_eq!(h.value().as_slice(), &[1.0, 2.0]);
        assert!(h.update(4, &[5.0, 6.0]));
        assert_eq!(h.k(), Some(4));
    }
}
