//! Manipulator dynamics, `eq:master` and `eq:slave`:
//! M(q) q̈ + C(q, q̇) q̇ + G(q) = f + τ.
//!
//! The integrator ([`Plant`]) holds the controller's torque τ over a step (a digital
//! controller writes its output once per tick) while the environment's force f is
//! evaluated at every RK4 stage, since the wall and the operator are physics, not
//! samples.

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

/// An n-DOF rigid manipulator with the structural properties P1–P4 of the paper.
///
/// Every method writes into caller-owned buffers so that the 1 kHz loop allocates
/// nothing after start-up.
pub trait Manipulator: Send + Sync + std::fmt::Debug {
    /// Number of joints n.
    fn dof(&self) -> usize;
    /// Dimension of the end-effector position (2 for a planar arm).
    fn task_dim(&self) -> usize;
    /// Inertia matrix M(q) (property P1: symmetric positive definite).
    fn mass_matrix(&self, q: &DVector<f64>, out: &mut DMatrix<f64>);
    /// Coriolis/centrifugal matrix C(q, q̇) chosen so that Ṁ − 2C is skew (P2).
    fn coriolis(&self, q: &DVector<f64>, dq: &DVector<f64>, out: &mut DMatrix<f64>);
    /// Gravity torque G(q) = ∂U/∂q.
    fn gravity(&self, q: &DVector<f64>, out: &mut DVector<f64>);
    /// Potential energy U(q), so that energy conservation can be checked.
    fn potential_energy(&self, q: &DVector<f64>) -> f64;
    /// End-effector position (x, y, …) in the robot's own base frame.
    fn end_effector(&self, q: &DVector<f64>, out: &mut DVector<f64>);
    /// Jacobian J(q) of [`Manipulator::end_effector`], task_dim × n.
    fn jacobian(&self, q: &DVector<f64>, out: &mut DMatrix<f64>);
    /// q̈ = M(q)⁻¹ (u − C(q, q̇) q̇ − G(q)) for a joint torque u, written into `out`.
    ///
    /// The default solves with M's Cholesky factor in `scratch`; an arm with a closed
    /// form may override it (the 1 kHz loops of many robots spend most of their time
    /// here), and must agree with the default to rounding.
    fn forward_dynamics(
        &self,
        q: &DVector<f64>,
        dq: &DVector<f64>,
        u: &DVector<f64>,
        scratch: &mut DynamicsScratch,
        out: &mut DVector<f64>,
    ) {
        self.mass_matrix(q, &mut scratch.mass);
        self.coriolis(q, dq, &mut scratch.coriolis);
        self.gravity(q, &mut scratch.gravity);
        scratch.coriolis.mul_to(dq, &mut scratch.rhs);
        for j in 0..out.len() {
            out[j] = u[j] - scratch.rhs[j] - scratch.gravity[j];
        }
        solve_spd_in_place(&mut scratch.mass, out);
    }
}

/// Parameters of the paper's 2-link planar arm (Section IV): point masses at the
/// link tips, joint 1 measured from the horizontal, gravity along −y.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlanarArm {
    /// Mass of link 1, m_{i1} (kg).
    pub m1: f64,
    /// Mass of link 2, m_{i2} (kg).
    pub m2: f64,
    /// Length of link 1, l_{i1} (m).
    pub l1: f64,
    /// Length of link 2, l_{i2} (m).
    pub l2: f64,
    /// Gravitational acceleration g (m/s²).
    pub g: f64,
}

impl Default for PlanarArm {
    /// The paper's values: m1 = 1 kg, m2 = 0.5 kg, l1 = 0.5 m, l2 = 0.3 m, g = 9.81.
    fn default() -> Self {
        PlanarArm {
            m1: 1.0,
            m2: 0.5,
            l1: 0.5,
            l2: 0.3,
            g: 9.81,
        }
    }
}

impl PlanarArm {
    /// (M11, M12, M22) for cos q2 = `c2`.
    fn mass_terms(&self, c2: f64) -> (f64, f64, f64) {
        let PlanarArm { m1, m2, l1, l2, .. } = *self;
        let m22 = l2 * l2 * m2;
        (
            m22 + l1 * l1 * (m1 + m2) + 2.0 * l1 * l2 * m2 * c2,
            m22 + l1 * l2 * m2 * c2,
            m22,
        )
    }

    /// C(q, q̇) row-major (C11, C12, C21, C22) for sin q2 = `s2`.
    fn coriolis_terms(&self, s2: f64, dq: &DVector<f64>) -> [f64; 4] {
        let a = self.l1 * self.l2 * self.m2 * s2;
        [-a * dq[1], -a * (dq[0] + dq[1]), a * dq[0], 0.0]
    }

    /// (G1, G2); see [`Manipulator::gravity`] for the paper's misprint.
    fn gravity_terms(&self, q: &DVector<f64>) -> (f64, f64) {
        let g2 = self.m2 * self.g * self.l2 * (q[0] + q[1]).cos();
        ((self.m1 + self.m2) * self.g * self.l1 * q[0].cos() + g2, g2)
    }
}

impl Manipulator for PlanarArm {
    fn dof(&self) -> usize {
        2
    }

    fn task_dim(&self) -> usize {
        2
    }

    fn mass_matrix(&self, q: &DVector<f64>, out: &mut DMatrix<f64>) {
        let (m11, m12, m22) = self.mass_terms(q[1].cos());
        out[(0, 0)] = m11;
        out[(0, 1)] = m12;
        out[(1, 0)] = m12;
        out[(1, 1)] = m22;
    }

    fn coriolis(&self, q: &DVector<f64>, dq: &DVector<f64>, out: &mut DMatrix<f64>) {
        let c = self.coriolis_terms(q[1].sin(), dq);
        out[(0, 0)] = c[0];
        out[(0, 1)] = c[1];
        out[(1, 0)] = c[2];
        out[(1, 1)] = c[3];
    }

    /// G₁ = (m1 + m2) g l1 cos q1 + m2 g l2 cos(q1 + q2), G₂ = m2 g l2 cos(q1 + q2).
    ///
    /// The paper prints G₁'s second term as (1/l1)(l2² m2 + l1²(m1 + m2) − l2² m2) cos q1
    /// = l1 (m1 + m2) cos q1, without g: dimensionally a length times a mass, not a
    /// torque, and not ∂U/∂q₁ of the point-mass arm whose M(q) the paper gives. We use
    /// the gradient of U, so gravity compensation cancels gravity exactly.
    fn gravity(&self, q: &DVector<f64>, out: &mut DVector<f64>) {
        let (g1, g2) = self.gravity_terms(q);
        out[0] = g1;
        out[1] = g2;
    }

    /// Closed-form 2×2 solve by Cramer's rule: no matrices touched.
    fn forward_dynamics(
        &self,
        q: &DVector<f64>,
        dq: &DVector<f64>,
        u: &DVector<f64>,
        _scratch: &mut DynamicsScratch,
        out: &mut DVector<f64>,
    ) {
        let (s2, c2) = q[1].sin_cos();
        let (m11, m12, m22) = self.mass_terms(c2);
        let c = self.coriolis_terms(s2, dq);
        let (g1, g2) = self.gravity_terms(q);
        let r1 = u[0] - (c[0] * dq[0] + c[1] * dq[1]) - g1;
        let r2 = u[1] - (c[2] * dq[0] + c[3] * dq[1]) - g2;
        let det = m11 * m22 - m12 * m12;
        out[0] = (m22 * r1 - m12 * r2) / det;
        out[1] = (m11 * r2 - m12 * r1) / det;
    }

    fn potential_energy(&self, q: &DVector<f64>) -> f64 {
        (self.m1 + self.m2) * self.g * self.l1 * q[0].sin()
            + self.m2 * self.g * self.l2 * (q[0] + q[1]).sin()
    }

    fn end_effector(&self, q: &DVector<f64>, out: &mut DVector<f64>) {
        let q12 = q[0] + q[1];
        out[0] = self.l1 * q[0].cos() + self.l2 * q12.cos();
        out[1] = self.l1 * q[0].sin() + self.l2 * q12.sin();
    }

    /// J of the paper's Scenario 2 (J_{m11} = −l1 sin q1 − l2 sin(q1+q2), …).
    fn jacobian(&self, q: &DVector<f64>, out: &mut DMatrix<f64>) {
        let q12 = q[0] + q[1];
        let (s1, c1) = q[0].sin_cos();
        let (s12, c12) = q12.sin_cos();
        out[(0, 0)] = -self.l1 * s1 - self.l2 * s12;
        out[(0, 1)] = -self.l2 * s12;
        out[(1, 0)] = self.l1 * c1 + self.l2 * c12;
        out[(1, 1)] = self.l2 * c12;
    }
}

/// Joint state (q, q̇) of one robot.
#[derive(Debug, Clone, PartialEq)]
pub struct JointState {
    /// Joint positions q (rad).
    pub q: DVector<f64>,
    /// Joint velocities q̇ (rad/s).
    pub dq: DVector<f64>,
}

/// Buffers for one evaluation of the forward dynamics; allocated once per robot.
#[derive(Debug, Clone)]
pub struct DynamicsScratch {
    mass: DMatrix<f64>,
    coriolis: DMatrix<f64>,
    gravity: DVector<f64>,
    force: DVector<f64>,
    rhs: DVector<f64>,
    input: DVector<f64>,
}

impl DynamicsScratch {
    /// Buffers for an n-joint arm.
    pub fn new(n: usize) -> Self {
        DynamicsScratch {
            mass: DMatrix::zeros(n, n),
            coriolis: DMatrix::zeros(n, n),
            gravity: DVector::zeros(n),
            force: DVector::zeros(n),
            rhs: DVector::zeros(n),
            input: DVector::zeros(n),
        }
    }
}

/// The force the environment applies at joint level, f_m or f_si (see
/// [`crate::force`]). Evaluated at every RK4 stage.
pub trait Environment: Send + Sync + std::fmt::Debug {
    /// Writes f(t, q) into `out` (joint torques). `ee` and `jac` are scratch.
    fn torque(
        &self,
        arm: &dyn Manipulator,
        t: f64,
        q: &DVector<f64>,
        scratch: &mut TaskScratch,
        out: &mut DVector<f64>,
    );
}

/// Scratch buffers for task-space computations (end-effector and Jacobian).
#[derive(Debug, Clone)]
pub struct TaskScratch {
    /// End-effector position buffer.
    pub ee: DVector<f64>,
    /// Jacobian buffer.
    pub jac: DMatrix<f64>,
}

impl TaskScratch {
    /// Buffers sized for `arm`.
    pub fn new(arm: &dyn Manipulator) -> Self {
        TaskScratch {
            ee: DVector::zeros(arm.task_dim()),
            jac: DMatrix::zeros(arm.task_dim(), arm.dof()),
        }
    }
}

/// A simulated robot: arm, environment, state and the RK4 integrator.
///
/// This is the plant half of every robot process; the controller half lives in
/// [`crate::control`]. Both the reference simulator and the process binaries call
/// [`Plant::integrate`] with the same arguments, which is what makes a lockstep run
/// bit-identical to `teleop sim`.
#[derive(Debug)]
pub struct Plant {
    arm: Box<dyn Manipulator>,
    env: Box<dyn Environment>,
    /// Current joint state.
    pub state: JointState,
    scratch: DynamicsScratch,
    task: TaskScratch,
    k_q: [DVector<f64>; 4],
    k_dq: [DVector<f64>; 4],
    stage: JointState,
}

impl Plant {
    /// A plant at rest in state (q0, dq0).
    pub fn new(
        arm: Box<dyn Manipulator>,
        env: Box<dyn Environment>,
        q0: DVector<f64>,
        dq0: DVector<f64>,
    ) -> Self {
        let n = arm.dof();
        let z = || DVector::zeros(n);
        let scratch = DynamicsScratch::new(n);
        let task = TaskScratch::new(arm.as_ref());
        Plant {
            arm,
            env,
            state: JointState { q: q0, dq: dq0 },
            scratch,
            task,
            k_q: [z(), z(), z(), z()],
            k_dq: [z(), z(), z(), z()],
            stage: JointState { q: z(), dq: z() },
        }
    }

    /// The arm model.
    pub fn arm(&self) -> &dyn Manipulator {
        self.arm.as_ref()
    }

    /// Environment torque f(t, q) at the current state.
    pub fn external_torque(&mut self, t: f64, out: &mut DVector<f64>) {
        self.env
            .torque(self.arm.as_ref(), t, &self.state.q, &mut self.task, out);
    }

    /// End-effector position at the current state.
    pub fn end_effector(&self, out: &mut DVector<f64>) {
        self.arm.end_effector(&self.state.q, out);
    }

    /// Advances the state from t to t + dt with one classical RK4 step, the control
    /// torque τ held constant over the step.
    pub fn integrate(&mut self, t: f64, dt: f64, tau: &DVector<f64>) {
        let half = 0.5 * dt;
        let nodes = [0.0, half, half, dt];
        for s in 0..4 {
            // Stage state x_s = x + c_s · k_{s-1}.
            if s == 0 {
                self.stage.q.copy_from(&self.state.q);
                self.stage.dq.copy_from(&self.state.dq);
            } else {
                let c = nodes[s];
                self.stage.q.copy_from(&self.state.q);
                self.stage.q.axpy(c, &self.k_q[s - 1], 1.0);
                self.stage.dq.copy_from(&self.state.dq);
                self.stage.dq.axpy(c, &self.k_dq[s - 1], 1.0);
            }
            self.k_q[s].copy_from(&self.stage.dq);
            let (k_dq, _) = self.k_dq.split_at_mut(s + 1);
            acceleration(
                self.arm.as_ref(),
                self.env.as_ref(),
                &mut self.scratch,
                &mut self.task,
                t + nodes[s],
                &self.stage,
                tau,
                &mut k_dq[s],
            );
        }
        let w = dt / 6.0;
        for (x, k) in [
            (&mut self.state.q, &self.k_q),
            (&mut self.state.dq, &self.k_dq),
        ] {
            for j in 0..x.len() {
                x[j] += w * (k[0][j] + 2.0 * k[1][j] + 2.0 * k[2][j] + k[3][j]);
            }
        }
    }
}

/// q̈ = M⁻¹ (τ + f − C q̇ − G) at stage state x.
#[allow(clippy::too_many_arguments)]
fn acceleration(
    arm: &dyn Manipulator,
    env: &dyn Environment,
    s: &mut DynamicsScratch,
    task: &mut TaskScratch,
    t: f64,
    x: &JointState,
    tau: &DVector<f64>,
    out: &mut DVector<f64>,
) {
    env.torque(arm, t, &x.q, task, &mut s.force);
    // u = τ + f; taken out of the scratch for the call (an empty DVector does not
    // allocate) and put back.
    let mut u = std::mem::replace(&mut s.input, DVector::zeros(0));
    u.copy_from(tau);
    u += &s.force;
    arm.forward_dynamics(&x.q, &x.dq, &u, s, out);
    s.input = u;
}

/// Solves A x = b for symmetric positive definite A in place: A's buffer becomes its
/// Cholesky factor and is handed back, b becomes x, so nothing is allocated.
fn solve_spd_in_place(a: &mut DMatrix<f64>, b: &mut DVector<f64>) {
    let owned = std::mem::replace(a, DMatrix::zeros(0, 0));
    match nalgebra::Cholesky::new(owned) {
        Some(chol) => {
            chol.solve_mut(b);
            *a = chol.unpack_dirty();
        }
        None => {
            // Only a non-finite state (a diverged run) can break P1; NaN propagates to
            // the simulator's divergence check. The buffer must be restored for reuse.
            *a = DMatrix::from_element(b.len(), b.len(), f64::NAN);
            b.fill(f64::NAN);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[derive(Debug)]
    struct Free;
    impl Environment for Free {
        fn torque(
            &self,
            _: &dyn Manipulator,
            _: f64,
            _: &DVector<f64>,
            _: &mut TaskScratch,
            out: &mut DVector<f64>,
        ) {
            out.fill(0.0);
        }
    }

    fn random_state(rng: &mut ChaCha8Rng) -> (DVector<f64>, DVector<f64>) {
        let q = DVector::from_fn(2, |_, _| rng.random_range(-3.2..3.2));
        let dq = DVector::from_fn(2, |_, _| rng.random_range(-5.0..5.0));
        (q, dq)
    }

    #[test]
    fn mass_matrix_is_symmetric_positive_definite() {
        let arm = PlanarArm::default();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut m = DMatrix::zeros(2, 2);
        for _ in 0..1000 {
            let (q, _) = random_state(&mut rng);
            arm.mass_matrix(&q, &mut m);
            assert_eq!(m[(0, 1)], m[(1, 0)]);
            let eig = m.clone().symmetric_eigen().eigenvalues;
            assert!(eig.min() > 0.0, "M({q:?}) has eigenvalues {eig:?}");
        }
    }

    /// Property P2: Ṁ − 2C is skew-symmetric. Ṁ by central differences along q̇.
    #[test]
    fn mdot_minus_2c_is_skew() {
        let arm = PlanarArm {
            m1: 1.3,
            m2: 0.7,
            l1: 0.4,
            l2: 0.6,
            g: 9.81,
        };
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let (mut mp, mut mm, mut c) = (
            DMatrix::zeros(2, 2),
            DMatrix::zeros(2, 2),
            DMatrix::zeros(2, 2),
        );
        for _ in 0..1000 {
            let (q, dq) = random_state(&mut rng);
            let eps = 1e-6;
            arm.mass_matrix(&(&q + &dq * eps), &mut mp);
            arm.mass_matrix(&(&q - &dq * eps), &mut mm);
            let mdot = (&mp - &mm) / (2.0 * eps);
            arm.coriolis(&q, &dq, &mut c);
            let n = &mdot - &c * 2.0;
            let sym = &n + n.transpose();
            assert!(
                sym.amax() < 1e-6,
                "Ṁ − 2C not skew at q={q:?} dq={dq:?}: {n}"
            );
        }
    }

    /// G is the gradient of U (which is what exposes the paper's missing g).
    #[test]
    fn gravity_is_gradient_of_potential() {
        let arm = PlanarArm::default();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut g = DVector::zeros(2);
        for _ in 0..200 {
            let (q, _) = random_state(&mut rng);
            arm.gravity(&q, &mut g);
            for j in 0..2 {
                let mut e = DVector::zeros(2);
                e[j] = 1e-6;
                let num =
                    (arm.potential_energy(&(&q + &e)) - arm.potential_energy(&(&q - &e))) / 2e-6;
                assert!((num - g[j]).abs() < 1e-6, "∂U/∂q{j} = {num}, G = {}", g[j]);
            }
        }
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let arm = PlanarArm::default();
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let (mut jac, mut p1, mut p2) =
            (DMatrix::zeros(2, 2), DVector::zeros(2), DVector::zeros(2));
        for _ in 0..200 {
            let (q, _) = random_state(&mut rng);
            arm.jacobian(&q, &mut jac);
            for j in 0..2 {
                let mut e = DVector::zeros(2);
                e[j] = 1e-6;
                arm.end_effector(&(&q + &e), &mut p1);
                arm.end_effector(&(&q - &e), &mut p2);
                let col = (&p1 - &p2) / 2e-6;
                assert!((col - jac.column(j)).amax() < 1e-6);
            }
        }
    }

    /// The free, unforced, undamped arm conserves ½ q̇ᵀMq̇ + U; RK4 at 1 ms keeps the
    /// drift over 10 s of swinging far below the energy's scale.
    #[test]
    fn rk4_energy_drift_is_small() {
        let arm = PlanarArm::default();
        let energy = |p: &Plant| {
            let mut m = DMatrix::zeros(2, 2);
            p.arm().mass_matrix(&p.state.q, &mut m);
            0.5 * p.state.dq.dot(&(&m * &p.state.dq)) + p.arm().potential_energy(&p.state.q)
        };
        let mut plant = Plant::new(
            Box::new(arm),
            Box::new(Free),
            DVector::from_vec(vec![0.3, 1.0]),
            DVector::from_vec(vec![1.0, -2.0]),
        );
        let tau = DVector::zeros(2);
        let e0 = energy(&plant);
        let mut worst: f64 = 0.0;
        for k in 0..10_000 {
            plant.integrate(k as f64 * 1e-3, 1e-3, &tau);
            worst = worst.max((energy(&plant) - e0).abs());
        }
        // The swing exchanges several joules between kinetic and potential energy.
        assert!(worst < 1e-7 * 10.0, "energy drift {worst} J from {e0} J");
        assert!(plant.state.dq.amax() > 0.5, "the arm must actually move");
    }

    /// The closed form agrees with the generic Cholesky path of the trait.
    #[test]
    fn closed_form_dynamics_match_generic() {
        #[derive(Debug)]
        struct Generic(PlanarArm);
        impl Manipulator for Generic {
            fn dof(&self) -> usize {
                2
            }
            fn task_dim(&self) -> usize {
                2
            }
            fn mass_matrix(&self, q: &DVector<f64>, o: &mut DMatrix<f64>) {
                self.0.mass_matrix(q, o)
            }
            fn coriolis(&self, q: &DVector<f64>, dq: &DVector<f64>, o: &mut DMatrix<f64>) {
                self.0.coriolis(q, dq, o)
            }
            fn gravity(&self, q: &DVector<f64>, o: &mut DVector<f64>) {
                self.0.gravity(q, o)
            }
            fn potential_energy(&self, q: &DVector<f64>) -> f64 {
                self.0.potential_energy(q)
            }
            fn end_effector(&self, q: &DVector<f64>, o: &mut DVector<f64>) {
                self.0.end_effector(q, o)
            }
            fn jacobian(&self, q: &DVector<f64>, o: &mut DMatrix<f64>) {
                self.0.jacobian(q, o)
            }
        }
        let arm = PlanarArm::default();
        let generic = Generic(arm);
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut s = DynamicsScratch::new(2);
        let (mut a, mut b) = (DVector::zeros(2), DVector::zeros(2));
        for _ in 0..1000 {
            let (q, dq) = random_state(&mut rng);
            let u = DVector::from_fn(2, |_, _| rng.random_range(-20.0..20.0));
            arm.forward_dynamics(&q, &dq, &u, &mut s, &mut a);
            generic.forward_dynamics(&q, &dq, &u, &mut s, &mut b);
            assert!((&a - &b).amax() < 1e-9 * a.amax().max(1.0), "{a} vs {b}");
        }
    }

    #[test]
    fn spd_solver_solves() {
        let a = DMatrix::from_row_slice(3, 3, &[4.0, 1.0, 0.5, 1.0, 3.0, 0.2, 0.5, 0.2, 2.0]);
        let x = DVector::from_vec(vec![1.0, -2.0, 0.5]);
        let mut b = &a * &x;
        let mut f = a.clone();
        solve_spd_in_place(&mut f, &mut b);
        assert!((b - x).amax() < 1e-12);
    }
}
