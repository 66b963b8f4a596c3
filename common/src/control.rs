//! The P+d controllers `eq:taum` (master) and `eq:taus` (slaves).
//!
//! The paper prints the master's law as
//! τ_m = −(1/N) Σ_i [K_i^p (q_m − q̂_si) + K_i^d q̇_m] + G_m(q_m),
//! but its proof's functional V₂ and its control objective use the error
//! e_i = q_m − (q̂_si − γ_i). The two agree only when Σ_i K_i^p γ_i = 0, which
//! Σ_i γ_i = 0 guarantees for equal gains and not otherwise: with K^p = 10/20/30 I the
//! printed law has no rest point, and the formation drifts for ever with the errors held
//! off zero (`teleop-certify`'s `LawCheck` derives the drift and refuses to certify it).
//! [`MasterLaw`] lets a run choose; the default is the formation-corrected law the proof
//! analyses.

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

/// When a robot's control torque is evaluated during an integration step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum ControlUpdate {
    /// Once per integration step, held over it: what a digital controller (and every
    /// robot process) does. The sampled loop this makes is what `certify check`
    /// certifies on top of Theorems 1–2.
    #[default]
    Step,
    /// At every RK4 stage from the stage state, the holds fixed over the step: the
    /// paper's continuous-time controller `eq:taum`/`eq:taus`.
    Stage,
}

impl ControlUpdate {
    /// Whether this is the default (left out of a serialised scenario, so that its
    /// fingerprint and every written scenario stay as they were).
    pub fn is_step(&self) -> bool {
        *self == ControlUpdate::Step
    }
}

/// A P+d law affine in the state with the holds fixed:
/// τ(q, q̇) = −K^p q + b − K^d q̇ + G(q). Both `eq:taum` and `eq:taus` have this form
/// between two deliveries, which is what lets the plant evaluate them at every RK4
/// stage ([`ControlUpdate::Stage`]).
#[derive(Debug, Clone, PartialEq)]
pub struct LinearLaw {
    /// Effective proportional gain.
    pub kp: DMatrix<f64>,
    /// Effective damping gain.
    pub kd: DMatrix<f64>,
    /// Offset b = K^p · (the set point).
    pub b: DVector<f64>,
}

impl LinearLaw {
    /// The zero law for n joints.
    pub fn zeros(n: usize) -> Self {
        LinearLaw {
            kp: DMatrix::zeros(n, n),
            kd: DMatrix::zeros(n, n),
            b: DVector::zeros(n),
        }
    }

    /// τ(q, q̇) into `out`; `grav` is scratch.
    pub fn torque(
        &self,
        arm: &dyn Manipulator,
        q: &DVector<f64>,
        dq: &DVector<f64>,
        grav: &mut DVector<f64>,
        out: &mut DVector<f64>,
    ) {
        self.kp.mul_to(q, out);
        out.gemv(1.0, &self.kd, dq, 1.0);
        out.neg_mut();
        *out += &self.b;
        arm.gravity(q, grav);
        *out += &*grav;
    }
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
    /// yields one q̂_si per slave, in slave order; `members[i]` says whether slave i
    /// takes part in the average. A lost slave is dropped from it rather than held:
    /// holding would pull the master towards where a dead slave last was, for ever,
    /// while dropping leaves the paper's system with the live slaves, whose
    /// certificate (Theorems 1 and 2 with N − 1) is, if anything, easier to meet. With
    /// no member left the master holds safely ([`MasterController::safe_hold`]).
    pub fn torque<'a>(
        &mut self,
        arm: &dyn Manipulator,
        q: &DVector<f64>,
        dq: &DVector<f64>,
        holds: impl Iterator<Item = &'a DVector<f64>>,
        members: &[bool],
        out: &mut DVector<f64>,
    ) {
        out.fill(0.0);
        let mut count = 0_usize;
        for ((pair, q_hat), _) in self
            .pairs
            .iter()
            .zip(holds)
            .zip(members)
            .filter(|(_, m)| **m)
        {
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
            count += 1;
        }
        if count == 0 {
            return self.safe_hold(arm, q, dq, out);
        }
        *out /= -(count as f64);
        arm.gravity(q, &mut self.grav);
        *out += &self.grav;
    }

    /// [`MasterController::torque`] (`safe` false) or [`MasterController::safe_hold`]
    /// (`safe` true) as a [`LinearLaw`], for the same holds and members.
    pub fn linear_law<'a>(
        &mut self,
        holds: impl Iterator<Item = &'a DVector<f64>>,
        members: &[bool],
        safe: bool,
        out: &mut LinearLaw,
    ) {
        out.kp.fill(0.0);
        out.kd.fill(0.0);
        out.b.fill(0.0);
        let mut count = 0_usize;
        if !safe {
            for ((pair, q_hat), _) in self
                .pairs
                .iter()
                .zip(holds)
                .zip(members)
                .filter(|(_, m)| **m)
            {
                // K^p (q − (q̂ − γ)) = K^p q − K^p (q̂ − γ); into scratch, since in
                // "stage" mode this runs at every step.
                self.err.copy_from(q_hat);
                if self.law == MasterLaw::FormationCorrected {
                    self.err -= &pair.gamma;
                }
                out.kp += &pair.kp;
                out.kd += &pair.kd;
                pair.kp.mul_to(&self.err, &mut self.tmp);
                out.b += &self.tmp;
                count += 1;
            }
        }
        if count == 0 {
            for pair in &self.pairs {
                out.kd += &pair.kd;
            }
            out.kd /= self.pairs.len().max(1) as f64;
            return;
        }
        let c = count as f64;
        out.kp /= c;
        out.kd /= c;
        out.b /= c;
    }

    /// The master's safe hold: τ_m = −(1/N) Σ_i K_i^d q̇_m + G_m(q_m), `eq:taum` with
    /// every position term removed.
    pub fn safe_hold(
        &mut self,
        arm: &dyn Manipulator,
        q: &DVector<f64>,
        dq: &DVector<f64>,
        out: &mut DVector<f64>,
    ) {
        out.fill(0.0);
        for pair in &self.pairs {
            pair.kd.mul_to(dq, &mut self.tmp);
            *out += &self.tmp;
        }
        *out /= -(self.pairs.len().max(1) as f64);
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

    /// [`SlaveController::torque`] (`safe` false) or [`SlaveController::safe_hold`]
    /// (`safe` true) as a [`LinearLaw`].
    pub fn linear_law(&mut self, q_master_hat: &DVector<f64>, safe: bool, out: &mut LinearLaw) {
        out.kd.copy_from(&self.pair.kd);
        if safe {
            out.kp.fill(0.0);
            out.b.fill(0.0);
        } else {
            // K^p (q − γ − q̂_m) = K^p q − K^p (q̂_m + γ)
            out.kp.copy_from(&self.pair.kp);
            self.err.copy_from(q_master_hat);
            self.err += &self.pair.gamma;
            self.pair.kp.mul_to(&self.err, &mut out.b);
        }
    }

    /// The slave's safe hold, τ_si = −K_i^d q̇_si + G_si(q_si).
    pub fn safe_hold(
        &mut self,
        arm: &dyn Manipulator,
        q: &DVector<f64>,
        dq: &DVector<f64>,
        out: &mut DVector<f64>,
    ) {
        safe_hold_torque(arm, &self.pair.kd, q, dq, &mut self.grav, out);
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

    /// The paper's arm and γ_i with K^p = 10/20/30 I, at q = (0.4, 0.2).
    fn three_pairs() -> (PlanarArm, Vec<PairGains>, DVector<f64>) {
        let pairs = vec![
            pair(10.0, [0.1, -0.3]),
            pair(20.0, [-0.3, 0.15]),
            pair(30.0, [0.2, 0.15]),
        ];
        (
            PlanarArm::default(),
            pairs,
            DVector::from_row_slice(&[0.4, 0.2]),
        )
    }

    /// At the formation (q̂_si = q_m + γ_i, at rest) the corrected law applies only
    /// gravity compensation, and the printed one does not when gains differ.
    #[test]
    fn corrected_law_is_at_equilibrium_on_the_formation() {
        let (arm, pairs, q) = three_pairs();
        let dq = DVector::zeros(2);
        let holds: Vec<_> = pairs.iter().map(|p| &q + &p.gamma).collect();
        let mut g = DVector::zeros(2);
        arm.gravity(&q, &mut g);
        let mut tau = DVector::zeros(2);
        let mut c = MasterController::new(pairs.clone(), MasterLaw::FormationCorrected);
        c.torque(&arm, &q, &dq, holds.iter(), &[true; 3], &mut tau);
        assert!((&tau - &g).amax() < 1e-12, "{tau} vs {g}");
        let mut p = MasterController::new(pairs, MasterLaw::AsPrinted);
        p.torque(&arm, &q, &dq, holds.iter(), &[true; 3], &mut tau);
        // Σ K_i^p γ_i / N = (10·0.1 − 20·0.3 + 30·0.2, −10·0.3 + 20·0.15 + 30·0.15)/3
        let expect = DVector::from_row_slice(&[1.0 / 3.0, 1.5]) + &g;
        assert!((&tau - &expect).amax() < 1e-12, "{tau} vs {expect}");
    }

    /// A slave left out of the average changes τ_m to the law of the others, and with
    /// no member left the master only damps and compensates gravity.
    #[test]
    fn lost_slaves_leave_the_average() {
        let (arm, pairs, q) = three_pairs();
        let dq = DVector::from_row_slice(&[0.3, -0.2]);
        let holds: Vec<_> = (0..3)
            .map(|i| DVector::from_row_slice(&[0.1 * i as f64, -0.2]))
            .collect();
        let mut g = DVector::zeros(2);
        arm.gravity(&q, &mut g);
        let mut tau = DVector::zeros(2);
        let mut c = MasterController::new(pairs.clone(), MasterLaw::FormationCorrected);
        c.torque(&arm, &q, &dq, holds.iter(), &[true, false, true], &mut tau);
        let term =
            |i: usize| &pairs[i].kp * (&q - (&holds[i] - &pairs[i].gamma)) + &pairs[i].kd * &dq;
        let expect = -(term(0) + term(2)) / 2.0 + &g;
        assert!((&tau - &expect).amax() < 1e-12, "{tau} vs {expect}");
        c.torque(&arm, &q, &dq, holds.iter(), &[false; 3], &mut tau);
        let expect = -(&pairs[0].kd * &dq) + &g;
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
