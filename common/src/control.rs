//! The P+d controllers `eq:taum` (master) and `eq:taus` (slaves).
//!
//! The paper prints the master's law as
//! τ_m = −(1/N) Σ_i [K_i^p (q_m − q̂_si) + K_i^d q̇_m] + G_m(q_m),
//! but its proof's functional V₂ and its control objective use the error
//! e_i = q_m − (q̂_si − γ_i). The two agree only when Σ_i K_i^p γ_i = 0, which
//! Σ_i γ_i = 0 guarantees for equal gains and not otherwise: with K^p = 10/20/30 I the
//! printed law settles with q_m offset from the formation centre. [`MasterLaw`] lets a
//! run choose; the default is the formation-corrected law the proof analyses.

use crate::model::Manipulator;
use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

/// Which form of `eq:taum` the master uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum MasterLaw {
    /// τ_m = −(1/N) Σ_i [K_i^p (q_m − (q̂_si − γ_i)) + K_i^d q̇_m] + G_m: the law of the
    /// proof (V₂); q_si → q_m + γ_i for any positive gains.
    #[default]
    FormationCorrected,
    /// `eq:taum` exactly as printed, acting on q_m − q̂_si.
    AsPrinted,
}

/// Gains and formation offset of one master–slave pair i.
#[derive(Debug, Clone, PartialEq)]
pub struct PairGains {
    /// Proportional gain K_i^p (n×n, symmetric positive definite).
    pub kp: DMatrix<f64>,
    /// Damping gain K_i^d (n×n, symmetric positive definite).
    pub kd: DMatrix<f64>,
    /// Formation offset γ_i of slave i from the formation centre (rad, joint space).
    pub gamma: DVector<f64>,
}

/// The master's controller, `eq:taum`.
#[derive(Debug, Clone)]
pub struct MasterController {
    pairs: Vec<PairGains>,
    law: MasterLaw,
    err: DVector<f64>,
    tmp: DVector<f64>,
    grav: DVector<f64>,
}

impl MasterController {
    /// A controller for the N pairs in `pairs`.
    pub fn new(pairs: Vec<PairGains>, law: MasterLaw) -> Self {
        let n = pairs.first().map_or(0, |p| p.gamma.len());
        MasterController {
            pairs,
            law,
            err: DVector::zeros(n),
            tmp: DVector::zeros(n),
            grav: DVector::zeros(n),
        }
    }

    /// Writes τ_m into `out` from the master's state and its holds q̂_si. `holds`
    /// yields one q̂_si per slave, in slave order; `weights[i]` is 1 for a slave
    /// taking part in the average and 0 for one left out of it.
    pub fn torque<'a>(
        &mut self,
        arm: &dyn Manipulator,
        q: &DVector<f64>,
        dq: &DVector<f64>,
        holds: impl Iterator<Item = &'a DVector<f64>>,
        out: &mut DVector<f64>,
    ) {
        out.fill(0.0);
        let n_pairs = self.pairs.len() as f64;
        for (pair, q_hat) in self.pairs.iter().zip(holds) {
            // err = q_m − (q̂_si − γ_i)   (or q_m − q̂_si as printed)
            self.err.copy_from(q);
            self.err -= q_hat;
            if self.law == MasterLaw::FormationCorrected {
                self.err += &pair.gamma;
            }
            pair.kp.mul_to(&self.err, &mut self.tmp);
            *out += &self.tmp;
            pair.kd.mul_to(dq, &mut self.tmp);
            *out += &self.tmp;
        }
        *out /= -n_pairs;
        arm.gravity(q, &mut self.grav);
        *out += &self.grav;
    }
}

/// Slave i's controller, `eq:taus`:
/// τ_si = −K_i^p (q̌_si − q̂_m) − K_i^d q̇_si + G_si(q_si), with q̌_si = q_si − γ_i.
#[derive(Debug, Clone)]
pub struct SlaveController {
    pair: PairGains,
    err: DVector<f64>,
    tmp: DVector<f64>,
    grav: DVector<f64>,
}

impl SlaveController {
    /// The controller of the pair `pair`.
    pub fn new(pair: PairGains) -> Self {
        let n = pair.gamma.len();
        SlaveController {
            pair,
            err: DVector::zeros(n),
            tmp: DVector::zeros(n),
            grav: DVector::zeros(n),
        }
    }

    /// The pair's gains.
    pub fn gains(&self) -> &PairGains {
        &self.pair
    }

    /// Writes τ_si into `out`, given the slave's state and the held q̂_m.
    pub fn torque(
        &mut self,
        arm: &dyn Manipulator,
        q: &DVector<f64>,
        dq: &DVector<f64>,
        q_master_hat: &DVector<f64>,
        out: &mut DVector<f64>,
    ) {
        self.err.copy_from(q);
        self.err -= &self.pair.gamma;
        self.err -= q_master_hat;
        self.pair.kp.mul_to(&self.err, out);
        self.pair.kd.mul_to(dq, &mut self.tmp);
        *out += &self.tmp;
        out.neg_mut();
        arm.gravity(q, &mut self.grav);
        *out += &self.grav;
    }
}

/// Safe hold: damping and gravity compensation only, τ = −K^d q̇ + G(q), for a robot
/// that has lost its link and must not chase a stale command.
pub fn safe_hold_torque(
    arm: &dyn Manipulator,
    kd: &DMatrix<f64>,
    q: &DVector<f64>,
    dq: &DVector<f64>,
    grav: &mut DVector<f64>,
    out: &mut DVector<f64>,
) {
    kd.mul_to(dq, out);
    out.neg_mut();
    arm.gravity(q, grav);
    *out += &*grav;
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::PlanarArm;

    fn pair(kp: f64, gamma: [f64; 2]) -> PairGains {
        PairGains {
            kp: DMatrix::identity(2, 2) * kp,
            kd: DMatrix::identity(2, 2) * 20.0,
            gamma: DVector::from_row_slice(&gamma),
        }
    }

    /// At the formation (q̂_si = q_m + γ_i, at rest) the corrected law applies only
    /// gravity compensation, and the printed one does not when gains differ.
    #[test]
    fn corrected_law_is_at_equilibrium_on_the_formation() {
        let arm = PlanarArm::default();
        let pairs = vec![
            pair(10.0, [0.1, -0.3]),
            pair(20.0, [-0.3, 0.15]),
            pair(30.0, [0.2, 0.15]),
        ];
        let q = DVector::from_row_slice(&[0.4, 0.2]);
        let dq = DVector::zeros(2);
        let holds: Vec<_> = pairs.iter().map(|p| &q + &p.gamma).collect();
        let mut g = DVector::zeros(2);
        arm.gravity(&q, &mut g);
        let mut tau = DVector::zeros(2);
        let mut c = MasterController::new(pairs.clone(), MasterLaw::FormationCorrected);
        c.torque(&arm, &q, &dq, holds.iter(), &mut tau);
        assert!((&tau - &g).amax() < 1e-12, "{tau} vs {g}");
        let mut p = MasterController::new(pairs, MasterLaw::AsPrinted);
        p.torque(&arm, &q, &dq, holds.iter(), &mut tau);
        // Σ K_i^p γ_i / N = (10·0.1 − 20·0.3 + 30·0.2, −10·0.3 + 20·0.15 + 30·0.15)/3
        let expect = DVector::from_row_slice(&[1.0 / 3.0, 1.5]) + &g;
        assert!((&tau - &expect).amax() < 1e-12, "{tau} vs {expect}");
    }

    #[test]
    fn slave_law_matches_taus() {
        let arm = PlanarArm::default();
        let p = pair(10.0, [0.1, -0.3]);
        let mut c = SlaveController::new(p.clone());
        let q = DVector::from_row_slice(&[0.5, 0.1]);
        let dq = DVector::from_row_slice(&[0.2, -0.1]);
        let qm = DVector::from_row_slice(&[0.3, 0.3]);
        let mut tau = DVector::zeros(2);
        c.torque(&arm, &q, &dq, &qm, &mut tau);
        let mut g = DVector::zeros(2);
        arm.gravity(&q, &mut g);
        let expect = -(&p.kp * (&q - &p.gamma - &qm)) - &p.kd * &dq + g;
        assert!((tau - expect).amax() < 1e-12);
    }
}
