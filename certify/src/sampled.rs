//! The sampled inner loop: what Theorems 1–2 do not cover.
//!
//! The theorems are continuous-time in the robots' dynamics; every robot of the
//! testbed (and `teleop sim` with `control_update = "step"`) computes its P+d torque
//! once per integration step dt and holds it. Near a set point, with gravity
//! compensated and the Coriolis term second order, one robot's loop is
//! M(q) q̈ = u, u = −K^p (q − r) − K^d q̇ held over [t, t + dt]. RK4 integrates this
//! exactly (q is quadratic in t), so one step maps x = (q − r, q̇) to A x with
//!
//! A = [[I − dt²/2·M⁻¹K^p, dt·(I − dt/2·M⁻¹K^d)], [−dt·M⁻¹K^p, I − dt·M⁻¹K^d]],
//!
//! and the loop is stable iff the spectral radius ρ(A) < 1 for every reachable M(q).
//! For scalar gains the modes decouple along M's eigenvectors (mass m = λ_j(M)):
//! with α = K^p·dt²/m, β = K^d·dt/m, the characteristic polynomial is
//! z² − (2 − α/2 − β) z + (1 − β + α/2), and Jury's test gives
//!
//! ρ(A) < 1 ⇔ K^d·dt < 2·m and K^p·dt < 2·K^d,
//!
//! the first binding at m = λ_min(M(q)). For the paper's 2-link arm M depends on q₂
//! only; the minimum over q₂ ∈ [−π, π] is at q₂ = 0 (0.0189 kg·m², so K^d < 37.7 at
//! dt = 1 ms). With `control_update = "stage"` the torque follows the stage state and
//! A is RK4's amplification matrix of the continuous loop ẋ = F x,
//! I + X + X²/2 + X³/6 + X⁴/24 with X = dt·F.

use nalgebra::DMatrix;
use serde::Serialize;
use teleop_common::RobotId;
use teleop_common::config::Scenario;
use teleop_common::control::ControlUpdate;
use teleop_common::model::Manipulator;

/// Points of the q₂ grid over [−π, π] (q₂ = 0 is one of them).
pub const GRID: usize = 721;

/// One robot's sampled inner loop over the grid.
#[derive(Debug, Clone, Serialize)]
pub struct InnerLoop {
    /// The robot ("master", "slave1", …).
    pub robot: String,
    /// Largest eigenvalue of its effective K^d (the mean over the pairs for the
    /// master, whose `eq:taum` averages them).
    pub kd: f64,
    /// Largest eigenvalue of its effective K^p.
    pub kp: f64,
    /// The integration step dt (s).
    pub dt: f64,
    /// λ_min(M(q)) over the grid (kg·m²).
    pub lambda_min: f64,
    /// The q₂ where it is reached (rad).
    pub q2_at_lambda_min: f64,
    /// 2·λ_min(M)/dt: the K^d below which the held damping torque is stable.
    pub kd_max: f64,
    /// Largest spectral radius of the one-step map over the grid.
    pub spectral_radius: f64,
    /// Whether ρ < 1 everywhere on the grid.
    pub stable: bool,
}

impl InnerLoop {
    /// Why the loop is not stable, naming the gain, dt and the bound (`None` if it is).
    pub fn refusal(&self) -> Option<String> {
        if self.stable {
            return None;
        }
        let who = &self.robot;
        let dt = self.dt;
        if self.kd * dt >= 2.0 * self.lambda_min {
            return Some(format!(
                "{who}: K^d = {} with dt = {dt} s: the held damping torque is unstable for K^d·dt ≥ 2·λ_min(M) = {:.4} (K^d < {:.1}; λ_min(M) = {:.4} kg·m² at q₂ = {:.3} rad)",
                self.kd,
                2.0 * self.lambda_min,
                floor1(self.kd_max),
                self.lambda_min,
                self.q2_at_lambda_min
            ));
        }
        if self.kp * dt >= 2.0 * self.kd {
            return Some(format!(
                "{who}: K^p = {} with dt = {dt} s: the held proportional torque is unstable for K^p·dt ≥ 2·K^d = {} (K^p < {})",
                self.kp,
                2.0 * self.kd,
                2.0 * self.kd / dt
            ));
        }
        Some(format!(
            "{who}: K^p = {}, K^d = {} with dt = {dt} s: the held P+d loop's one-step map has spectral radius {:.6} ≥ 1",
            self.kp, self.kd, self.spectral_radius
        ))
    }
}

/// Rounded down to one decimal, so that "K^d < 37.7" is true as printed.
fn floor1(x: f64) -> f64 {
    (x * 10.0).floor() / 10.0
}

/// The one-step map A of the loop M q̈ = −K^p q − K^d q̇ (see the module doc).
pub fn step_matrix(
    m: &DMatrix<f64>,
    kp: &DMatrix<f64>,
    kd: &DMatrix<f64>,
    dt: f64,
    update: ControlUpdate,
) -> Option<DMatrix<f64>> {
    let n = m.nrows();
    let minv = m.clone().try_inverse()?;
    let (p, d) = (&minv * kp, &minv * kd);
    let id = DMatrix::<f64>::identity(n, n);
    let mut a = DMatrix::zeros(2 * n, 2 * n);
    match update {
        ControlUpdate::Step => {
            a.view_mut((0, 0), (n, n))
                .copy_from(&(&id - &p * (0.5 * dt * dt)));
            a.view_mut((0, n), (n, n))
                .copy_from(&((&id - &d * (0.5 * dt)) * dt));
            a.view_mut((n, 0), (n, n)).copy_from(&(-&p * dt));
            a.view_mut((n, n), (n, n)).copy_from(&(&id - &d * dt));
        }
        ControlUpdate::Stage => {
            let mut x = DMatrix::zeros(2 * n, 2 * n);
            x.view_mut((0, n), (n, n)).copy_from(&(&id * dt));
            x.view_mut((n, 0), (n, n)).copy_from(&(-&p * dt));
            x.view_mut((n, n), (n, n)).copy_from(&(-&d * dt));
            let big = DMatrix::<f64>::identity(2 * n, 2 * n);
            let x2 = &x * &x;
            let x3 = &x2 * &x;
            let x4 = &x3 * &x;
            a = big + &x + x2 * 0.5 + x3 * (1.0 / 6.0) + x4 * (1.0 / 24.0);
        }
    }
    Some(a)
}

/// ρ(A): the largest modulus of its eigenvalues (infinite if A is not finite).
pub fn spectral_radius(a: &DMatrix<f64>) -> f64 {
    if a.iter().any(|v| !v.is_finite()) {
        return f64::INFINITY;
    }
    a.complex_eigenvalues()
        .iter()
        .map(|z| z.norm())
        .fold(0.0, f64::max)
}

fn top_eigen(m: &DMatrix<f64>) -> f64 {
    m.clone().symmetric_eigen().eigenvalues.max()
}

/// One robot's loop with gains (kp, kd) on `arm` at step dt, over the q₂ grid.
pub fn inner_loop(
    robot: String,
    arm: &dyn Manipulator,
    kp: &DMatrix<f64>,
    kd: &DMatrix<f64>,
    dt: f64,
    update: ControlUpdate,
) -> InnerLoop {
    let n = arm.dof();
    let mut m = DMatrix::zeros(n, n);
    let mut q = nalgebra::DVector::zeros(n);
    let (mut lambda_min, mut q2_at, mut rho) = (f64::INFINITY, 0.0, 0.0_f64);
    for g in 0..GRID {
        // q₂ from −π to π; q₁ (and any joint before the last) does not enter M.
        let q2 = -std::f64::consts::PI + 2.0 * std::f64::consts::PI * g as f64 / (GRID - 1) as f64;
        if n >= 2 {
            q[n - 1] = q2;
        }
        arm.mass_matrix(&q, &mut m);
        let l = m.clone().symmetric_eigen().eigenvalues.min();
        if l < lambda_min {
            (lambda_min, q2_at) = (l, q2);
        }
        rho = rho.max(match step_matrix(&m, kp, kd, dt, update) {
            Some(a) => spectral_radius(&a),
            None => f64::INFINITY,
        });
    }
    // The grid's q₂ = 0 is computed as −π + π, which is 0 exactly; keep it exact.
    let (kd_top, kp_top) = (top_eigen(kd), top_eigen(kp));
    InnerLoop {
        robot,
        kd: kd_top,
        kp: kp_top,
        dt,
        lambda_min,
        q2_at_lambda_min: q2_at,
        kd_max: 2.0 * lambda_min / dt,
        spectral_radius: rho,
        stable: rho < 1.0,
    }
}

/// Every robot's inner loop in scenario `s`, the master first. The master's
/// `eq:taum` averages the pairs' gains over the slaves in the average; with all of
/// them in, its effective gains are the means.
pub fn scenario_loops(s: &Scenario) -> Vec<InnerLoop> {
    let n = s.n_slaves();
    let mean = |f: &dyn Fn(usize) -> DMatrix<f64>| {
        (0..n)
            .map(f)
            .fold(DMatrix::zeros(s.dof, s.dof), |a, b| a + b)
            / n.max(1) as f64
    };
    let (kp_m, kd_m) = (mean(&|i| s.kp(i)), mean(&|i| s.kd(i)));
    let mut loops = vec![inner_loop(
        RobotId::Master.name(),
        s.master.arm.build().as_ref(),
        &kp_m,
        &kd_m,
        s.dt,
        s.control_update,
    )];
    for (i, c) in s.slaves.iter().enumerate() {
        loops.push(inner_loop(
            RobotId::slave(i).name(),
            c.arm.build().as_ref(),
            &s.kp(i),
            &s.kd(i),
            s.dt,
            s.control_update,
        ));
    }
    loops
}

#[cfg(test)]
mod tests {
    use super::*;
    use teleop_common::model::PlanarArm;

    /// For scalar gains the spectral radius crosses 1 where the closed form says:
    /// K^d·dt = 2·λ_min(M) (the K^p term far from binding).
    #[test]
    fn spectral_radius_agrees_with_the_closed_form() {
        let arm = PlanarArm::default();
        let id = DMatrix::identity(2, 2);
        let probe = inner_loop(
            "x".into(),
            &arm,
            &(&id * 20.0),
            &(&id * 20.0),
            1e-3,
            ControlUpdate::Step,
        );
        let bound = probe.kd_max;
        assert!((bound - 37.7).abs() < 0.1, "bound {bound}");
        for (kd, stable) in [(bound * 0.99, true), (bound * 1.01, false)] {
            let l = inner_loop(
                "x".into(),
                &arm,
                &(&id * 20.0),
                &(&id * kd),
                1e-3,
                ControlUpdate::Step,
            );
            assert_eq!(l.stable, stable, "K^d = {kd}: ρ = {}", l.spectral_radius);
        }
        // K^p·dt < 2·K^d: with K^d = 1, K^p = 2001 breaks it at dt = 1 ms.
        let l = inner_loop(
            "x".into(),
            &arm,
            &(&id * 2100.0),
            &(&id * 1.0),
            1e-3,
            ControlUpdate::Step,
        );
        assert!(!l.stable);
        assert!(l.refusal().unwrap_or_default().contains("K^p = 2100"));
        // The continuous loop under RK4 tolerates K^d = 40 at 1 ms.
        let l = inner_loop(
            "x".into(),
            &arm,
            &(&id * 20.0),
            &(&id * 40.0),
            1e-3,
            ControlUpdate::Stage,
        );
        assert!(l.stable, "ρ = {}", l.spectral_radius);
    }
}
