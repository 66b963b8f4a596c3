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

    /// The arm as a [`PlanarArm`], whose closed form lets [`Plant::integrate`] run the
    /// RK4 stages on plain numbers instead of through this trait's buffers; `None`
    /// (the default) keeps any other arm on the generic path.
    fn as_planar(&self) -> Option<&PlanarArm> {
        None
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

/// sin and cos of q1, q2 and q1 + q2: all of q that the 2-link arm's terms depend on,
/// computed once per evaluation instead of once per term.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanarPose {
    /// sin q1.
    pub s1: f64,
    /// cos q1.
    pub c1: f64,
    /// sin q2.
    pub s2: f64,
    /// cos q2.
    pub c2: f64,
    /// sin(q1 + q2).
    pub s12: f64,
    /// cos(q1 + q2).
    pub c12: f64,
}

impl PlanarPose {
    /// The pose at joint angles (q1, q2).
    #[inline]
    pub fn new(q1: f64, q2: f64) -> Self {
        let (s1, c1) = sin_cos(q1);
        let (s2, c2) = sin_cos(q2);
        // The angle sum costs six flops where a third [`sin_cos`] costs ~100
        // instructions; its absolute error stays at ~1 ulp of 1.
        let s12 = s1 * c2 + c1 * s2;
        let c12 = c1 * c2 - s1 * s2;
        PlanarPose {
            s1,
            c1,
            s2,
            c2,
            s12,
            c12,
        }
    }

    fn of(q: &DVector<f64>) -> Self {
        PlanarPose::new(q[0], q[1])
    }

    /// The pose at (q1 + d1, q2 + d2) by rotating this one, if both increments are
    /// within ±1/32 rad; `None` otherwise (or if one is NaN).
    ///
    /// The RK4 stages sit within dt·|q̇| of the step's start, so rotating its pose by
    /// short Taylor series (remainders below 10⁻¹⁹) replaces two full [`sin_cos`]
    /// reductions per stage, at an error of about one more ulp. Only stages use it:
    /// each step's own pose is computed afresh, so nothing accumulates.
    #[inline]
    fn shifted(&self, d1: f64, d2: f64) -> Option<Self> {
        const LIMIT: f64 = 1.0 / 32.0;
        if !(d1.abs() <= LIMIT && d2.abs() <= LIMIT) {
            return None;
        }
        let (s1, c1) = rotate(self.s1, self.c1, d1);
        let (s2, c2) = rotate(self.s2, self.c2, d2);
        Some(PlanarPose {
            s1,
            c1,
            s2,
            c2,
            s12: s1 * c2 + c1 * s2,
            c12: c1 * c2 - s1 * s2,
        })
    }
}

/// (sin(a + d), cos(a + d)) from (sin a, cos a) for |d| ≤ 1/32, as
/// s + (s·(cos d − 1) + c·sin d) so that the small correction carries the rounding.
#[inline]
fn rotate(s: f64, c: f64, d: f64) -> (f64, f64) {
    let d2 = d * d;
    // sin d to d⁷ and cos d − 1 to d⁸: the next terms are < 10⁻¹⁹ at |d| = 1/32.
    let sin_d = d + d * d2 * (-1.0 / 6.0 + d2 * (1.0 / 120.0 + d2 * (-1.0 / 5040.0)));
    let cos_d_m1 = d2 * (-0.5 + d2 * (1.0 / 24.0 + d2 * (-1.0 / 720.0 + d2 * (1.0 / 40320.0))));
    (
        s + (s * cos_d_m1 + c * sin_d),
        c + (c * cos_d_m1 - s * sin_d),
    )
}

/// The pose of one joint configuration, remembered by its exact bits.
#[derive(Debug, Clone, Copy, PartialEq)]
struct PoseMemo {
    q: [u64; 2],
    pose: PlanarPose,
}

impl PoseMemo {
    fn new(q: [f64; 2]) -> Self {
        PoseMemo {
            q: q.map(f64::to_bits),
            pose: PlanarPose::new(q[0], q[1]),
        }
    }

    /// The pose at q: the remembered one if q is bit for bit the remembered q (so
    /// exactly what recomputing it would give), else computed afresh.
    #[inline]
    fn at(&self, q: [f64; 2]) -> PlanarPose {
        if q.map(f64::to_bits) == self.q {
            self.pose
        } else {
            PlanarPose::new(q[0], q[1])
        }
    }

    #[inline]
    fn at_dvector(&self, q: &DVector<f64>) -> PlanarPose {
        match <[f64; 2]>::try_from(q.as_slice()) {
            Ok(q) => self.at(q),
            Err(_) => PlanarPose::of(q),
        }
    }
}

/// The products of a [`PlanarArm`]'s parameters that its terms use, formed once.
///
/// Each is a leading subexpression of the formula it came from, evaluated in the
/// same order, so using it changes no bit of the result.
#[derive(Debug, Clone, Copy, PartialEq)]
struct PlanarTerms {
    /// l2² m2 = M22.
    m22: f64,
    /// M11 = `m11_0` + `m11_c` cos q2.
    m11_0: f64,
    m11_c: f64,
    /// l1 l2 m2: M12 = M22 + it · cos q2, and C's scale is it · sin q2.
    l1l2m2: f64,
    /// G1 = `g1` cos q1 + G2, G2 = `g2` cos(q1 + q2).
    g1: f64,
    g2: f64,
}

impl PlanarTerms {
    #[inline]
    fn new(a: &PlanarArm) -> Self {
        let PlanarArm { m1, m2, l1, l2, g } = *a;
        let m22 = l2 * l2 * m2;
        PlanarTerms {
            m22,
            m11_0: m22 + l1 * l1 * (m1 + m2),
            m11_c: 2.0 * l1 * l2 * m2,
            l1l2m2: l1 * l2 * m2,
            g1: (m1 + m2) * g * l1,
            g2: m2 * g * l2,
        }
    }

    /// (M11, M12, M22) for cos q2 = `c2`.
    #[inline]
    fn mass(&self, c2: f64) -> (f64, f64, f64) {
        (
            self.m11_0 + self.m11_c * c2,
            self.m22 + self.l1l2m2 * c2,
            self.m22,
        )
    }

    /// C(q, q̇) row-major (C11, C12, C21, C22) for sin q2 = `s2`.
    #[inline]
    fn coriolis(&self, s2: f64, dq: [f64; 2]) -> [f64; 4] {
        let a = self.l1l2m2 * s2;
        [-a * dq[1], -a * (dq[0] + dq[1]), a * dq[0], 0.0]
    }

    /// (G1, G2); see [`Manipulator::gravity`] for the paper's misprint.
    #[inline]
    fn gravity(&self, p: &PlanarPose) -> (f64, f64) {
        let g2 = self.g2 * p.c12;
        (self.g1 * p.c1 + g2, g2)
    }

    /// q̈ = M⁻¹ (u − C q̇ − G) by Cramer's rule.
    #[inline]
    fn acceleration(&self, p: &PlanarPose, dq: [f64; 2], u: [f64; 2]) -> [f64; 2] {
        let (m11, m12, m22) = self.mass(p.c2);
        let c = self.coriolis(p.s2, dq);
        let (g1, g2) = self.gravity(p);
        let r1 = u[0] - (c[0] * dq[0] + c[1] * dq[1]) - g1;
        let r2 = u[1] - (c[2] * dq[0] + c[3] * dq[1]) - g2;
        let det = m11 * m22 - m12 * m12;
        [(m22 * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det]
    }
}

impl PlanarArm {
    fn terms(&self) -> PlanarTerms {
        PlanarTerms::new(self)
    }

    /// G(q) at pose `p`.
    #[inline]
    pub fn gravity_at(&self, p: &PlanarPose) -> [f64; 2] {
        let (g1, g2) = self.terms().gravity(p);
        [g1, g2]
    }

    /// U(q) at pose `p`.
    pub fn potential_energy_at(&self, p: &PlanarPose) -> f64 {
        (self.m1 + self.m2) * self.g * self.l1 * p.s1 + self.m2 * self.g * self.l2 * p.s12
    }

    /// M(q) at pose `p` into `out`.
    fn mass_matrix_at(&self, p: &PlanarPose, out: &mut DMatrix<f64>) {
        let (m11, m12, m22) = self.terms().mass(p.c2);
        out[(0, 0)] = m11;
        out[(0, 1)] = m12;
        out[(1, 0)] = m12;
        out[(1, 1)] = m22;
    }

    /// C(q, q̇) at pose `p` into `out`.
    fn coriolis_at(&self, p: &PlanarPose, dq: &DVector<f64>, out: &mut DMatrix<f64>) {
        let c = self.terms().coriolis(p.s2, [dq[0], dq[1]]);
        out[(0, 0)] = c[0];
        out[(0, 1)] = c[1];
        out[(1, 0)] = c[2];
        out[(1, 1)] = c[3];
    }

    /// Writes an end-effector-sized array into a DVector.
    #[inline]
    fn put(v: [f64; 2], out: &mut DVector<f64>) {
        out.as_mut_slice()[..2].copy_from_slice(&v);
    }

    /// Writes a row-major 2×2 array into a DMatrix.
    fn put_matrix(m: [[f64; 2]; 2], out: &mut DMatrix<f64>) {
        for (i, row) in m.iter().enumerate() {
            for (j, v) in row.iter().enumerate() {
                out[(i, j)] = *v;
            }
        }
    }

    /// End-effector (x, y) at pose `p`.
    #[inline]
    pub fn end_effector_at(&self, p: &PlanarPose) -> [f64; 2] {
        [
            self.l1 * p.c1 + self.l2 * p.c12,
            self.l1 * p.s1 + self.l2 * p.s12,
        ]
    }

    /// Jacobian rows [[J11, J12], [J21, J22]] at pose `p`.
    #[inline]
    pub fn jacobian_at(&self, p: &PlanarPose) -> [[f64; 2]; 2] {
        [
            [-self.l1 * p.s1 - self.l2 * p.s12, -self.l2 * p.s12],
            [self.l1 * p.c1 + self.l2 * p.c12, self.l2 * p.c12],
        ]
    }

    /// q̈ = M⁻¹ (u − C q̇ − G) at pose `p` by Cramer's rule: the closed form of
    /// [`Manipulator::forward_dynamics`].
    #[inline]
    pub fn acceleration_at(&self, p: &PlanarPose, dq: [f64; 2], u: [f64; 2]) -> [f64; 2] {
        self.terms().acceleration(p, dq, u)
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
        self.mass_matrix_at(&PlanarPose::of(q), out);
    }

    fn coriolis(&self, q: &DVector<f64>, dq: &DVector<f64>, out: &mut DMatrix<f64>) {
        self.coriolis_at(&PlanarPose::of(q), dq, out);
    }

    /// G₁ = (m1 + m2) g l1 cos q1 + m2 g l2 cos(q1 + q2), G₂ = m2 g l2 cos(q1 + q2).
    ///
    /// The paper prints G₁'s second term as (1/l1)(l2² m2 + l1²(m1 + m2) − l2² m2) cos q1
    /// = l1 (m1 + m2) cos q1, without g: dimensionally a length times a mass, not a
    /// torque, and not ∂U/∂q₁ of the point-mass arm whose M(q) the paper gives. We use
    /// the gradient of U, so gravity compensation cancels gravity exactly.
    fn gravity(&self, q: &DVector<f64>, out: &mut DVector<f64>) {
        Self::put(self.gravity_at(&PlanarPose::of(q)), out);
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
        let a = self.acceleration_at(&PlanarPose::of(q), [dq[0], dq[1]], [u[0], u[1]]);
        Self::put(a, out);
    }

    fn potential_energy(&self, q: &DVector<f64>) -> f64 {
        self.potential_energy_at(&PlanarPose::of(q))
    }

    fn end_effector(&self, q: &DVector<f64>, out: &mut DVector<f64>) {
        Self::put(self.end_effector_at(&PlanarPose::of(q)), out);
    }

    /// J of the paper's Scenario 2 (J_{m11} = −l1 sin q1 − l2 sin(q1+q2), …).
    fn jacobian(&self, q: &DVector<f64>, out: &mut DMatrix<f64>) {
        Self::put_matrix(self.jacobian_at(&PlanarPose::of(q)), out);
    }

    fn as_planar(&self) -> Option<&PlanarArm> {
        Some(self)
    }
}

/// A [`PlanarArm`] that knows the pose of its plant's current state.
///
/// Within one step the controller's G(q), the sensed end-effector and the first RK4
/// stage all evaluate the state the previous step reached, where the integrator
/// already had to compute the pose; this serves them that pose. It is what
/// [`Plant::arm`] hands out for a planar arm, so callers need not know.
#[derive(Debug, Clone, Copy, PartialEq)]
struct PosedPlanarArm {
    arm: PlanarArm,
    terms: PlanarTerms,
    memo: PoseMemo,
}

impl Manipulator for PosedPlanarArm {
    fn dof(&self) -> usize {
        2
    }

    fn task_dim(&self) -> usize {
        2
    }

    fn mass_matrix(&self, q: &DVector<f64>, out: &mut DMatrix<f64>) {
        self.arm.mass_matrix_at(&self.memo.at_dvector(q), out);
    }

    fn coriolis(&self, q: &DVector<f64>, dq: &DVector<f64>, out: &mut DMatrix<f64>) {
        self.arm.coriolis_at(&self.memo.at_dvector(q), dq, out);
    }

    fn gravity(&self, q: &DVector<f64>, out: &mut DVector<f64>) {
        let (g1, g2) = self.terms.gravity(&self.memo.at_dvector(q));
        PlanarArm::put([g1, g2], out);
    }

    fn forward_dynamics(
        &self,
        q: &DVector<f64>,
        dq: &DVector<f64>,
        u: &DVector<f64>,
        _scratch: &mut DynamicsScratch,
        out: &mut DVector<f64>,
    ) {
        let p = self.memo.at_dvector(q);
        PlanarArm::put(
            self.terms.acceleration(&p, [dq[0], dq[1]], [u[0], u[1]]),
            out,
        );
    }

    fn potential_energy(&self, q: &DVector<f64>) -> f64 {
        self.arm.potential_energy_at(&self.memo.at_dvector(q))
    }

    fn end_effector(&self, q: &DVector<f64>, out: &mut DVector<f64>) {
        PlanarArm::put(self.arm.end_effector_at(&self.memo.at_dvector(q)), out);
    }

    fn jacobian(&self, q: &DVector<f64>, out: &mut DMatrix<f64>) {
        PlanarArm::put_matrix(self.arm.jacobian_at(&self.memo.at_dvector(q)), out);
    }

    fn as_planar(&self) -> Option<&PlanarArm> {
        Some(&self.arm)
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

    /// Whether f ≡ 0 for every t and q (free motion): then the integrator need not
    /// evaluate it at all. An environment is immutable, so this is asked once.
    fn is_free(&self) -> bool {
        false
    }

    /// f for a [`PlanarArm`] at pose `p` and time t, if this environment has a closed
    /// form for it; `None` (the default) makes the planar integrator fall back on
    /// [`Environment::torque`]. Must agree with `torque` for the same arm and q.
    fn planar_torque(&self, _arm: &PlanarArm, _t: f64, _p: &PlanarPose) -> Option<[f64; 2]> {
        None
    }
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
    /// `Some` for a planar arm: it then stands in for `arm` everywhere.
    planar: Option<PosedPlanarArm>,
    env: Box<dyn Environment>,
    /// `env.is_free()`.
    free: bool,
    /// Current joint state.
    pub state: JointState,
    scratch: DynamicsScratch,
    task: TaskScratch,
    k_q: [DVector<f64>; 4],
    k_dq: [DVector<f64>; 4],
    stage: JointState,
    /// τ at the current RK4 stage and G's buffer ([`Plant::integrate_staged`]).
    stage_tau: DVector<f64>,
    stage_grav: DVector<f64>,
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
        let planar = arm
            .as_planar()
            .filter(|_| q0.len() == 2)
            .map(|&arm| PosedPlanarArm {
                arm,
                terms: arm.terms(),
                memo: PoseMemo::new([q0[0], q0[1]]),
            });
        Plant {
            arm,
            planar,
            free: env.is_free(),
            env,
            state: JointState { q: q0, dq: dq0 },
            scratch,
            task,
            k_q: [z(), z(), z(), z()],
            k_dq: [z(), z(), z(), z()],
            stage: JointState { q: z(), dq: z() },
            stage_tau: z(),
            stage_grav: z(),
        }
    }

    /// The arm model.
    pub fn arm(&self) -> &dyn Manipulator {
        match &self.planar {
            Some(p) => p,
            None => self.arm.as_ref(),
        }
    }

    /// Environment torque f(t, q) at the current state.
    pub fn external_torque(&mut self, t: f64, out: &mut DVector<f64>) {
        if self.free {
            out.as_mut_slice().fill(0.0);
            return;
        }
        if let Some(p) = &self.planar {
            let q = &self.state.q;
            if let Some(f) = self.env.planar_torque(&p.arm, t, &p.memo.at_dvector(q)) {
                PlanarArm::put(f, out);
                return;
            }
        }
        let arm = match &self.planar {
            Some(p) => p as &dyn Manipulator,
            None => self.arm.as_ref(),
        };
        self.env.torque(arm, t, &self.state.q, &mut self.task, out);
    }

    /// End-effector position at the current state.
    pub fn end_effector(&self, out: &mut DVector<f64>) {
        self.arm().end_effector(&self.state.q, out);
    }

    /// Advances the state from t to t + dt with one classical RK4 step, the control
    /// torque τ held constant over the step.
    pub fn integrate(&mut self, t: f64, dt: f64, tau: &DVector<f64>) {
        let Plant {
            planar: Some(posed),
            env,
            free,
            state,
            stage,
            scratch,
            task,
            ..
        } = self
        else {
            return self.integrate_generic(t, dt, tau);
        };
        let (Ok(q), Ok(dq), Ok(tau)) = (
            <[f64; 2]>::try_from(state.q.as_slice()),
            <[f64; 2]>::try_from(state.dq.as_slice()),
            <[f64; 2]>::try_from(tau.as_slice()),
        ) else {
            // Only a state or τ that a caller resized gets here.
            return self.integrate_generic(t, dt, tau);
        };
        let mut st = PlanarStages {
            arm: &posed.arm,
            terms: &posed.terms,
            env: (!*free).then_some(env.as_ref()),
            tau,
            q,
            dq,
            base: posed.memo.at(q),
            stage_q: &mut stage.q,
            force: &mut scratch.force,
            task,
        };
        let (q, dq) = st.step(t, dt);
        for (x, v) in [(&mut state.q, q), (&mut state.dq, dq)] {
            if let [a, b] = x.as_mut_slice() {
                (*a, *b) = (v[0], v[1]);
            }
        }
        posed.memo = PoseMemo::new(q);
    }

    /// Advances the state from t to t + dt with one classical RK4 step, the control
    /// torque evaluated from `law` at every stage: the continuous-time closed loop
    /// (`eq:taum`/`eq:taus` with the holds fixed over the step), i.e.
    /// [`crate::control::ControlUpdate::Stage`]. Always the generic path.
    pub fn integrate_staged(&mut self, t: f64, dt: f64, law: &crate::control::LinearLaw) {
        let half = 0.5 * dt;
        let nodes = [0.0, half, half, dt];
        let arm = self.arm.as_ref();
        for s in 0..4 {
            self.stage.q.copy_from(&self.state.q);
            self.stage.dq.copy_from(&self.state.dq);
            if s > 0 {
                let c = nodes[s];
                self.stage.q.axpy(c, &self.k_q[s - 1], 1.0);
                self.stage.dq.axpy(c, &self.k_dq[s - 1], 1.0);
            }
            self.k_q[s].copy_from(&self.stage.dq);
            law.torque(
                arm,
                &self.stage.q,
                &self.stage.dq,
                &mut self.stage_grav,
                &mut self.stage_tau,
            );
            let (k_dq, _) = self.k_dq.split_at_mut(s + 1);
            acceleration(
                arm,
                self.env.as_ref(),
                &mut self.scratch,
                &mut self.task,
                t + nodes[s],
                &self.stage,
                &self.stage_tau,
                &mut k_dq[s],
            );
        }
        rk4_combine(&mut self.state, &self.k_q, &self.k_dq, dt);
        if let Some(posed) = &mut self.planar
            && let [a, b] = self.state.q.as_slice()
        {
            posed.memo = PoseMemo::new([*a, *b]);
        }
    }

    /// [`Plant::integrate`] for any n-DOF arm, through the trait's buffers.
    fn integrate_generic(&mut self, t: f64, dt: f64, tau: &DVector<f64>) {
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
        rk4_combine(&mut self.state, &self.k_q, &self.k_dq, dt);
    }
}

/// x ← x + dt/6 · (k₀ + 2k₁ + 2k₂ + k₃) for q and q̇: RK4's last line, in one order
/// of operations for every integrator (the determinism contract).
fn rk4_combine(state: &mut JointState, k_q: &[DVector<f64>; 4], k_dq: &[DVector<f64>; 4], dt: f64) {
    let w = dt / 6.0;
    for (x, k) in [(&mut state.q, k_q), (&mut state.dq, k_dq)] {
        for j in 0..x.len() {
            x[j] += w * (k[0][j] + 2.0 * k[1][j] + 2.0 * k[2][j] + k[3][j]);
        }
    }
}

/// What the RK4 stages of one planar step share: the step's start (q, q̇) and its
/// pose, τ, and the buffers of the generic environment fallback.
struct PlanarStages<'a> {
    arm: &'a PlanarArm,
    terms: &'a PlanarTerms,
    /// `None` for a free environment (f ≡ 0).
    env: Option<&'a dyn Environment>,
    tau: [f64; 2],
    q: [f64; 2],
    dq: [f64; 2],
    base: PlanarPose,
    stage_q: &'a mut DVector<f64>,
    force: &'a mut DVector<f64>,
    task: &'a mut TaskScratch,
}

impl PlanarStages<'_> {
    /// [`Plant::integrate`] for a [`PlanarArm`]: the generic path's operations in the
    /// same order, on stack arrays, with one [`PlanarPose`] per stage shared by M, C,
    /// G and f, so the same numbers up to the rounding of the closed forms and of
    /// [`PlanarPose::shifted`]. Returns the new (q, q̇).
    fn step(&mut self, t: f64, dt: f64) -> ([f64; 2], [f64; 2]) {
        let (q, dq, base) = (self.q, self.dq, self.base);
        // The four stages unrolled (the generic path's loop, node by node); a stage's
        // k_q is its q̇.
        let half = 0.5 * dt;
        let k1 = (dq, self.acceleration(t + 0.0, q, dq, &base));
        let (sq, sdq, p) = self.state(half, k1);
        let k2 = (sdq, self.acceleration(t + half, sq, sdq, &p));
        let (sq, sdq, p) = self.state(half, k2);
        let k3 = (sdq, self.acceleration(t + half, sq, sdq, &p));
        let (sq, sdq, p) = self.state(dt, k3);
        let k4 = (sdq, self.acceleration(t + dt, sq, sdq, &p));
        let w = dt / 6.0;
        let q_new = [0, 1].map(|j| q[j] + w * (k1.0[j] + 2.0 * k2.0[j] + 2.0 * k3.0[j] + k4.0[j]));
        let dq_new =
            [0, 1].map(|j| dq[j] + w * (k1.1[j] + 2.0 * k2.1[j] + 2.0 * k3.1[j] + k4.1[j]));
        (q_new, dq_new)
    }

    /// q̈ = M⁻¹ (τ + f − C q̇ − G) at time ts and stage state (sq, sdq) of pose p.
    // Inlined: called once per stage, each copy specialises to its node.
    #[inline(always)]
    fn acceleration(&mut self, ts: f64, sq: [f64; 2], sdq: [f64; 2], p: &PlanarPose) -> [f64; 2] {
        let f = match self.env {
            None => [0.0; 2],
            Some(env) => match env.planar_torque(self.arm, ts, p) {
                Some(f) => f,
                None => {
                    self.stage_q[0] = sq[0];
                    self.stage_q[1] = sq[1];
                    env.torque(self.arm, ts, self.stage_q, self.task, self.force);
                    [self.force[0], self.force[1]]
                }
            },
        };
        let tau = self.tau;
        self.terms
            .acceleration(p, sdq, [tau[0] + f[0], tau[1] + f[1]])
    }

    /// Stage state x + c · k for the previous stage's k = (k_q, k_dq), with its pose.
    #[inline(always)]
    fn state(&self, c: f64, k: ([f64; 2], [f64; 2])) -> ([f64; 2], [f64; 2], PlanarPose) {
        let (q, dq) = (self.q, self.dq);
        let sq = [c * k.0[0] + q[0], c * k.0[1] + q[1]];
        let sdq = [c * k.1[0] + dq[0], c * k.1[1] + dq[1]];
        let p = self
            .base
            .shifted(sq[0] - q[0], sq[1] - q[1])
            .unwrap_or_else(|| PlanarPose::new(sq[0], sq[1]));
        (sq, sdq, p)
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

/// sin x and cos x with one shared argument reduction.
///
/// The 2-link arm needs sin and cos of its joint angles at every RK4 stage, and as
/// two libm calls (`f64::sin_cos` is two) they were a third of the simulator's time.
/// The `libm` crate's `sincos` (musl's algorithm in Rust) reduces the argument once
/// for both, and being pure Rust it also makes traces independent of the platform's
/// libm.
#[inline]
pub fn sin_cos(x: f64) -> (f64, f64) {
    libm::sincos(x)
}

#[cfg(test)]
mod tests;
