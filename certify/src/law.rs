//! The master's law against the law Theorems 1–2 analyse.
//!
//! The proof's functional V₂ and the objective e_i → 0 are those of the
//! formation-corrected `eq:taum`, τ_m = −(1/N) Σ_i [K_i^p (q_m − (q̂_si − γ_i)) +
//! K_i^d q̇_m] + G_m. The law as printed acts on q_m − q̂_si, which is the proof's law
//! plus the constant torque d = (1/N) Σ_i K_i^p γ_i: zero when the gains are equal
//! (Σ_i γ_i = 0), not otherwise. With d ≠ 0 the theorems promise nothing about e_i,
//! and indeed there is no rest point: in free motion (no delay, Coriolis neglected)
//! every robot settles to the same velocity v with
//!
//! slave i:  K_i^p (q_si − γ_i − q_m) = −K_i^d v,
//! master:   (1/N) Σ_i K_i^p (q_si − q_m) = K̄^d v,   K̄^d = (1/N) Σ_i K_i^d,
//!
//! so d = 2 K̄^d v: the formation drifts at v = (2 K̄^d)⁻¹ d for ever, each error held
//! at e_i = (K_i^p)⁻¹ K_i^d v. (Free-motion with K^p = 10/20/30: v ≈ (0.008, 0.038)
//! rad/s and |e_1|∞ ≈ 0.075 rad by this estimate; `teleop sim` with the paper's delays
//! drifts a little slower.) Such a configuration is therefore not certified.

use nalgebra::{DMatrix, DVector};
use serde::Serialize;
use teleop_common::config::Scenario;
use teleop_common::control::MasterLaw;

/// The master's law of a scenario, checked.
#[derive(Debug, Clone, Serialize)]
pub struct LawCheck {
    /// The scenario's `master_law`.
    pub law: MasterLaw,
    /// d = (1/N) Σ_i K_i^p γ_i (N·m) for the printed law; zeros for the corrected one.
    pub extra_torque: Vec<f64>,
    /// The free-motion drift v = (2 K̄^d)⁻¹ d (rad/s), an estimate (module doc).
    pub drift_velocity: Vec<f64>,
    /// max_i |(K_i^p)⁻¹ K_i^d v|∞: the error the drift holds (rad), an estimate.
    pub offset: f64,
    /// Whether the law is the one the theorems analyse (d = 0 to rounding).
    pub covered: bool,
}

impl LawCheck {
    /// The check of `s`'s `master_law`.
    pub fn of(s: &Scenario) -> Self {
        let (n, dof) = (s.n_slaves(), s.dof);
        let mut d = DVector::zeros(dof);
        let mut kd_mean = DMatrix::zeros(dof, dof);
        let mut scale: f64 = 0.0;
        for (i, c) in s.slaves.iter().enumerate() {
            let gamma = DVector::from_column_slice(&c.gamma);
            let kp = s.kp(i);
            scale = scale.max(kp.amax() * gamma.amax());
            d += &kp * gamma;
            kd_mean += s.kd(i);
        }
        d /= n.max(1) as f64;
        kd_mean /= n.max(1) as f64;
        if s.master_law == MasterLaw::FormationCorrected {
            d.fill(0.0);
        }
        // Equal gains with Σ γ_i = 0 leave only rounding (1e-15 of the terms).
        let covered = d.amax() <= 1e-9 * scale.max(f64::MIN_POSITIVE);
        let v = (kd_mean * 2.0)
            .try_inverse()
            .map_or_else(|| DVector::from_element(dof, f64::INFINITY), |k| k * &d);
        let offset = (0..n)
            .map(|i| {
                s.kp(i)
                    .try_inverse()
                    .map_or(f64::INFINITY, |kp_inv| (kp_inv * s.kd(i) * &v).amax())
            })
            .fold(0.0, f64::max);
        LawCheck {
            law: s.master_law,
            extra_torque: d.iter().copied().collect(),
            drift_velocity: v.iter().copied().collect(),
            offset: if covered { 0.0 } else { offset },
            covered,
        }
    }

    /// Why the law is not covered (`None` if it is).
    pub fn refusal(&self) -> Option<String> {
        if self.covered {
            return None;
        }
        let vec = |v: &[f64], digits: usize| {
            let parts: Vec<String> = v.iter().map(|x| format!("{x:.digits$}")).collect();
            format!("({})", parts.join(", "))
        };
        Some(format!(
            "master_law = \"as-printed\" with unequal gains: the printed eq:taum is the law Theorems 1–2 analyse plus the constant torque (1/N)·Σ_i K_i^p γ_i = {} N·m, so e_i → 0 is not promised (in free motion the formation drifts at about {} rad/s with errors about {:.3} rad, for ever); master_law = \"formation-corrected\" is the proof's law",
            vec(&self.extra_torque, 3),
            vec(&self.drift_velocity, 4),
            self.offset
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use teleop_common::config::Gain;

    /// The printed law with K^p = 10/20/30 is not covered and its estimate is the
    /// module doc's; with equal gains (Σ γ_i = 0 in floating point only to rounding)
    /// and with the corrected law it is covered.
    #[test]
    fn unequal_gains_under_the_printed_law_are_not_covered() {
        let mut s = Scenario::builtin("free-motion").expect("built in");
        s.master_law = MasterLaw::AsPrinted;
        assert!(LawCheck::of(&s).covered, "{:?}", LawCheck::of(&s));
        for (c, kp) in s.slaves.iter_mut().zip([10.0, 20.0, 30.0]) {
            c.kp = Gain::Scalar(kp);
        }
        let c = LawCheck::of(&s);
        assert!(!c.covered);
        // d = (1/3, 1.5) N·m, K̄^d = 20: v = d / 40.
        assert!((c.extra_torque[0] - 1.0 / 3.0).abs() < 1e-12, "{c:?}");
        assert!((c.extra_torque[1] - 1.5).abs() < 1e-12, "{c:?}");
        assert!((c.drift_velocity[1] - 1.5 / 40.0).abs() < 1e-12, "{c:?}");
        assert!((c.offset - 2.0 * 1.5 / 40.0).abs() < 1e-12, "{c:?}");
        assert!(c.refusal().unwrap_or_default().contains("as-printed"));
        s.master_law = MasterLaw::FormationCorrected;
        assert!(LawCheck::of(&s).covered);
    }
}
