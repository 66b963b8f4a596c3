//! The sampled inner loop: what Theorems 1–2 do not cover.
//!
//! The theorems are continuous-time in the robots' dynamics; every robot of the
//! testbed (and `teleop sim` with `control_update = "step"`) computes its P+d torque
//! once per integration step dt and holds it. Between two deliveries the holds q̂ are
//! constant, so one robot's loop is `eq:taum`/`eq:taus` with a fixed set point r:
//!
//! M(q) q̈ + C(q, q̇) q̇ + G(q) = τ_k + f(t, q),
//! τ_k = −K^p (q_k − r) − K^d q̇_k + G(q_k)   held over [t_k, t_k + dt].
//!
//! Linearised at a pose q* (at rest there, the Coriolis term is second order), with
//! x = (q − q*, q̇), what acts **while the torque is held** is the stiffness
//!
//! K_c(q*) = ∂G/∂q (gravity's gradient: G(q_k) compensates G(q(t)) only at q_k)
//!         + K_e(q*) = −∂f/∂q (the environment: a wall's spring k_w·J_yᵀJ_y in contact),
//!
//! and the held torque is u_k = −(K^p − ∂G/∂q) x_k − K^d q̇_k. So the step is the linear
//! system ẋ = F_c x + B u_k, F_c = [[0, I], [−M⁻¹K_c, 0]], B = [0; M⁻¹], with u_k
//! constant. RK4 (the integrator of the simulator and of every robot process) applied
//! to a linear system with a constant input is its degree-4 Taylor polynomial, so one
//! step maps x_k to A x_k exactly with X = dt·F_c and
//!
//! A = R(X) − dt·S(X)·B·K_h,   R = I + X + X²/2 + X³/6 + X⁴/24,   S = I + X/2 + X²/6 + X³/24,
//!
//! K_h = [K^p − ∂G/∂q, K^d]. Without gravity and environment X² = 0 and A is the
//! classical [[I − dt²/2·M⁻¹K^p, dt·(I − dt/2·M⁻¹K^d)], [−dt·M⁻¹K^p, I − dt·M⁻¹K^d]]:
//! for scalar gains its modes decouple along M's eigenvectors (mass m = λ_j(M)) and
//! Jury's test gives ρ(A) < 1 ⇔ K^d·dt < 2·m and K^p·dt < 2·K^d, the first binding at
//! m = λ_min(M(q)) (0.0189 kg·m² at q₂ = 0 for the paper's arm: K^d < 37.7 at 1 ms).
//! A wall in contact adds a stiff spring the held damping cannot follow: Scenario 3
//! at dt = 5 ms, K^p = K^d = 7.5, has ρ ≈ 0.995 without it and 1.017 with it.
//!
//! With `control_update = "stage"` the torque follows the stage state (gravity is
//! compensated at every stage, so only the environment adds stiffness) and A is
//! RK4's amplification matrix R(dt·F) of the continuous loop
//! F = [[0, I], [−M⁻¹(K^p + K_e), −M⁻¹K^d]].
//!
//! The loop is certified stable when ρ(A) < 1 at every pose checked: a grid of the
//! last joint q₂ over [−π, π] (where M varies) times a coarser grid of q₁ (where
//! gravity's gradient varies), and, for a robot with a wall, the poses along the wall
//! (for each q₂ of the grid, every q₁ whose end-effector is just inside it). What the
//! check leaves out, and why it is safe to: the master–slave coupling acts through
//! the holds q̂, constant over a step and changed only at the deliveries (Theorems 1–2
//! cover it); the Coriolis term is second order near rest; the wall is taken at a
//! penetration of [`PENETRATION`], so the Hessian of its kinematics times its force
//! (relative to k_w·J_yᵀJ_y, the penetration over a link's length) is left out; and the environment's
//! stiffness is taken by central differences of its torque, so any force model a
//! scenario sets enters as it is. Its conservatism: the linearisation is local, and
//! every pose of the grid counts, reachable by the run or not.

use nalgebra::{DMatrix, DVector, Matrix2, Matrix4};
use serde::Serialize;
use teleop_common::RobotId;
use teleop_common::config::{ArmModel, Scenario};
use teleop_common::control::ControlUpdate;
use teleop_common::force::RobotEnvironment;
use teleop_common::model::{Environment, Manipulator, TaskScratch};

/// Points of the q₂ grid over [−π, π] (q₂ = 0 is one of them).
pub const GRID: usize = 721;
/// Points of the q₁ grid over [−π, π) (30° apart), where gravity's gradient varies;
/// M does not depend on q₁.
pub const GRID_FIRST: usize = 12;
/// Intervals of q₁ scanned for the wall's contact poses at each q₂ of the grid.
const CONTACT_SCAN: usize = 72;
/// How far inside the wall (m) its contact poses are taken, so that the central
/// differences of [`DIFF_STEP`] stay in contact.
pub const PENETRATION: f64 = 1e-4;
/// The step (rad) of the central differences of gravity and the environment.
const DIFF_STEP: f64 = 1e-6;

/// One robot's sampled inner loop over the poses checked.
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
    /// 2·λ_min(M)/dt: the K^d below which the held damping torque alone is stable
    /// (without gravity's gradient and the environment).
    pub kd_max: f64,
    /// Poses checked: the grid and the environment's contact poses.
    pub poses: usize,
    /// Of those, poses in contact with the environment (a wall).
    pub contact_poses: usize,
    /// Largest eigenvalue of the environment's stiffness K_e over the contact poses
    /// (N·m/rad); 0 without a wall.
    pub environment_stiffness: f64,
    /// Largest spectral radius of the one-step map over the poses checked.
    pub spectral_radius: f64,
    /// The pose where it is reached (rad).
    pub worst_pose: Vec<f64>,
    /// Whether that pose is in contact with the environment.
    pub worst_in_contact: bool,
    /// The largest spectral radius at the same poses with the environment left out
    /// (what a model of M q̈ = u alone, plus gravity, would certify).
    pub spectral_radius_without_environment: f64,
    /// Whether ρ < 1 at every pose checked.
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
        let pose = pose_text(&self.worst_pose);
        if self.worst_in_contact {
            return Some(format!(
                "{who}: K^p = {}, K^d = {} with dt = {dt} s: in contact with the wall (stiffness up to {:.4e} N·m/rad in joint space, acting while the torque is held) the one-step map has spectral radius {:.6} ≥ 1 at q = {pose} ({:.6} without the wall)",
                self.kp,
                self.kd,
                self.environment_stiffness,
                self.spectral_radius,
                self.spectral_radius_without_environment
            ));
        }
        Some(format!(
            "{who}: K^p = {}, K^d = {} with dt = {dt} s: the held P+d loop's one-step map has spectral radius {:.6} ≥ 1 at q = {pose}",
            self.kp, self.kd, self.spectral_radius
        ))
    }
}

fn pose_text(q: &[f64]) -> String {
    let parts: Vec<String> = q.iter().map(|v| format!("{v:.3}")).collect();
    format!("({}) rad", parts.join(", "))
}

/// Rounded down to one decimal, so that "K^d < 37.7" is true as printed.
fn floor1(x: f64) -> f64 {
    (x * 10.0).floor() / 10.0
}

/// What acts on a robot at one pose while its torque is held (see the module doc).
#[derive(Debug, Clone)]
pub struct PoseTerms {
    /// M(q*).
    pub m: DMatrix<f64>,
    /// ∂G/∂q at q*.
    pub gravity_gradient: DMatrix<f64>,
    /// K_e = −∂f/∂q at q*.
    pub environment: DMatrix<f64>,
}

impl PoseTerms {
    /// M alone: no gravity, no environment (the loop M q̈ = u).
    pub fn mass_only(m: DMatrix<f64>) -> Self {
        let n = m.nrows();
        PoseTerms {
            m,
            gravity_gradient: DMatrix::zeros(n, n),
            environment: DMatrix::zeros(n, n),
        }
    }
}

/// The one-step map A of one robot's loop at one pose (see the module doc); `None`
/// when M is singular.
pub fn step_matrix(
    terms: &PoseTerms,
    kp: &DMatrix<f64>,
    kd: &DMatrix<f64>,
    dt: f64,
    update: ControlUpdate,
) -> Option<DMatrix<f64>> {
    let n = terms.m.nrows();
    let minv = terms.m.clone().try_inverse()?;
    let id = DMatrix::<f64>::identity(n, n);
    let mut f = DMatrix::zeros(2 * n, 2 * n);
    f.view_mut((0, n), (n, n)).copy_from(&id);
    let (stiffness, held_kp) = match update {
        ControlUpdate::Step => (
            &terms.gravity_gradient + &terms.environment,
            kp - &terms.gravity_gradient,
        ),
        // Gravity is compensated at every stage; the controller acts continuously.
        ControlUpdate::Stage => (kp + &terms.environment, DMatrix::zeros(n, n)),
    };
    f.view_mut((n, 0), (n, n)).copy_from(&(-&minv * &stiffness));
    if update == ControlUpdate::Stage {
        f.view_mut((n, n), (n, n)).copy_from(&(-&minv * kd));
    }
    let x = f * dt;
    let x2 = &x * &x;
    let x3 = &x2 * &x;
    let big = DMatrix::<f64>::identity(2 * n, 2 * n);
    let r = &big + &x + &x2 * 0.5 + &x3 * (1.0 / 6.0) + (&x3 * &x) * (1.0 / 24.0);
    if update == ControlUpdate::Stage {
        return Some(r);
    }
    let s = &big + &x * 0.5 + &x2 * (1.0 / 6.0) + &x3 * (1.0 / 24.0);
    // B·K_h: the held torque's gain, acting on the velocity rows.
    let mut bk = DMatrix::zeros(2 * n, 2 * n);
    bk.view_mut((n, 0), (n, n)).copy_from(&(&minv * &held_kp));
    bk.view_mut((n, n), (n, n)).copy_from(&(&minv * kd));
    Some(r - s * bk * dt)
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

/// [`step_matrix`] for two joints in fixed-size matrices: the same arithmetic
/// without allocating, for the thousands of poses of [`inner_loop`] (tested equal).
fn step_matrix_2(
    terms: &PoseTerms,
    kp: &Matrix2<f64>,
    kd: &Matrix2<f64>,
    dt: f64,
    update: ControlUpdate,
) -> Option<Matrix4<f64>> {
    let fixed = |m: &DMatrix<f64>| Matrix2::from_fn(|r, c| m[(r, c)]);
    let (m, dg, ke) = (
        fixed(&terms.m),
        fixed(&terms.gravity_gradient),
        fixed(&terms.environment),
    );
    let minv = m.try_inverse()?;
    let (stiffness, held_kp) = match update {
        ControlUpdate::Step => (dg + ke, kp - dg),
        ControlUpdate::Stage => (kp + ke, Matrix2::zeros()),
    };
    let mut f = Matrix4::zeros();
    f.fixed_view_mut::<2, 2>(0, 2)
        .copy_from(&Matrix2::identity());
    f.fixed_view_mut::<2, 2>(2, 0)
        .copy_from(&(-minv * stiffness));
    if update == ControlUpdate::Stage {
        f.fixed_view_mut::<2, 2>(2, 2).copy_from(&(-minv * kd));
    }
    let x = f * dt;
    let x2 = x * x;
    let x3 = x2 * x;
    let id = Matrix4::identity();
    let r = id + x + x2 * 0.5 + x3 * (1.0 / 6.0) + (x3 * x) * (1.0 / 24.0);
    if update == ControlUpdate::Stage {
        return Some(r);
    }
    let s = id + x * 0.5 + x2 * (1.0 / 6.0) + x3 * (1.0 / 24.0);
    let mut bk = Matrix4::zeros();
    bk.fixed_view_mut::<2, 2>(2, 0).copy_from(&(minv * held_kp));
    bk.fixed_view_mut::<2, 2>(2, 2).copy_from(&(minv * kd));
    Some(r - s * bk * dt)
}

/// ρ of the one-step map at one pose: the fixed-size path for two joints.
fn pose_radius(
    terms: &PoseTerms,
    kp: &DMatrix<f64>,
    kd: &DMatrix<f64>,
    dt: f64,
    update: ControlUpdate,
) -> f64 {
    if kp.shape() == (2, 2) && terms.m.shape() == (2, 2) {
        let fixed = |m: &DMatrix<f64>| Matrix2::from_fn(|r, c| m[(r, c)]);
        return match step_matrix_2(terms, &fixed(kp), &fixed(kd), dt, update) {
            Some(a) if a.iter().all(|v| v.is_finite()) => a
                .complex_eigenvalues()
                .iter()
                .map(|z| z.norm())
                .fold(0.0, f64::max),
            _ => f64::INFINITY,
        };
    }
    match step_matrix(terms, kp, kd, dt, update) {
        Some(a) => spectral_radius(&a),
        None => f64::INFINITY,
    }
}

fn top_eigen(m: &DMatrix<f64>) -> f64 {
    m.clone().symmetric_eigen().eigenvalues.max()
}

/// ∂g/∂q by central differences of `g` at `q`, into `out` (n×n); `a`, `b` scratch.
fn gradient(
    q: &DVector<f64>,
    out: &mut DMatrix<f64>,
    mut g: impl FnMut(&DVector<f64>, &mut DVector<f64>),
) {
    let n = q.len();
    let (mut a, mut b, mut p) = (DVector::zeros(n), DVector::zeros(n), q.clone());
    for j in 0..n {
        p[j] = q[j] + DIFF_STEP;
        g(&p, &mut a);
        p[j] = q[j] - DIFF_STEP;
        g(&p, &mut b);
        p[j] = q[j];
        out.set_column(j, &((&a - &b) / (2.0 * DIFF_STEP)));
    }
}

/// The terms of one pose of `arm` in `env`.
pub fn pose_terms(arm: &dyn Manipulator, env: &RobotEnvironment, q: &DVector<f64>) -> PoseTerms {
    let n = arm.dof();
    let mut m = DMatrix::zeros(n, n);
    arm.mass_matrix(q, &mut m);
    let mut gravity_gradient = DMatrix::zeros(n, n);
    gradient(q, &mut gravity_gradient, |p, out| arm.gravity(p, out));
    let mut environment = DMatrix::zeros(n, n);
    if !env.is_free() {
        let mut scratch = TaskScratch::new(arm);
        // The push F(t) does not depend on q; any t gives the same gradient.
        gradient(q, &mut environment, |p, out| {
            env.torque(arm, 0.0, p, &mut scratch, out)
        });
        environment.neg_mut();
    }
    PoseTerms {
        m,
        gravity_gradient,
        environment,
    }
}

/// `count` points from −π to π, the last included when `closed`.
fn angles(count: usize, closed: bool) -> impl Iterator<Item = f64> {
    let span = if closed { count - 1 } else { count }.max(1);
    (0..count)
        .map(move |g| -std::f64::consts::PI + 2.0 * std::f64::consts::PI * g as f64 / span as f64)
}

/// The poses where `arm`'s end-effector is [`PENETRATION`] inside `env`'s wall: for
/// each q₂ of the grid, every q₁ where the height crosses y_w + PENETRATION, found by
/// bisection. Empty without a wall or for an arm of another shape than 2 joints.
fn contact_poses(arm: &dyn Manipulator, env: &RobotEnvironment) -> Vec<DVector<f64>> {
    let (Some(wall), 2) = (env.wall, arm.dof()) else {
        return Vec::new();
    };
    let mut ee = DVector::zeros(arm.task_dim());
    let target = wall.y + PENETRATION;
    let mut height = |q1: f64, q2: f64| {
        arm.end_effector(&DVector::from_row_slice(&[q1, q2]), &mut ee);
        ee[1] - target
    };
    let step = 2.0 * std::f64::consts::PI / CONTACT_SCAN as f64;
    let mut poses = Vec::new();
    for q2 in angles(GRID, true) {
        let mut lo = -std::f64::consts::PI;
        let mut h_lo = height(lo, q2);
        for i in 1..=CONTACT_SCAN {
            let hi = -std::f64::consts::PI + step * i as f64;
            let h_hi = height(hi, q2);
            if (h_lo <= 0.0) != (h_hi <= 0.0) {
                let (mut a, mut b, mut ha) = (lo, hi, h_lo);
                for _ in 0..60 {
                    let mid = 0.5 * (a + b);
                    let hm = height(mid, q2);
                    if (hm <= 0.0) == (ha <= 0.0) {
                        (a, ha) = (mid, hm);
                    } else {
                        b = mid;
                    }
                }
                // The side inside the wall, so the differences see its spring.
                let q1 = if ha > 0.0 { a } else { b };
                poses.push(DVector::from_row_slice(&[q1, q2]));
            }
            (lo, h_lo) = (hi, h_hi);
        }
    }
    poses
}

/// The poses checked for one arm in one environment, with their terms (they do not
/// depend on the gains, so robots alike in arm and environment share them).
#[derive(Debug, Clone)]
pub struct Poses {
    /// The grid of the module doc, free of the environment's stiffness.
    grid: Vec<(DVector<f64>, PoseTerms)>,
    /// The wall's contact poses.
    contact: Vec<(DVector<f64>, PoseTerms)>,
    /// λ_min(M) over the grid and the q₂ where it is reached.
    lambda_min: (f64, f64),
    /// Largest eigenvalue of K_e over the contact poses.
    stiffness: f64,
}

impl Poses {
    /// The poses of `arm` in `env`.
    pub fn of(arm: &dyn Manipulator, env: &RobotEnvironment) -> Self {
        let n = arm.dof();
        // q₂ (the last joint) fine, q₁ (any joint before it) coarse.
        let firsts: Vec<f64> = if n >= 2 {
            angles(GRID_FIRST, false).collect()
        } else {
            vec![0.0]
        };
        // Away from the wall the environment is the push only, which is no stiffness.
        let away = RobotEnvironment::default();
        let mut grid = Vec::with_capacity(GRID * firsts.len());
        let mut lambda_min = (f64::INFINITY, 0.0);
        let mut q = DVector::zeros(n);
        for q2 in angles(GRID, true) {
            q[n - 1] = q2;
            for &q1 in &firsts {
                if n >= 2 {
                    q.rows_mut(0, n - 1).fill(q1);
                }
                let terms = pose_terms(arm, &away, &q);
                let l = terms.m.clone().symmetric_eigen().eigenvalues.min();
                if l < lambda_min.0 {
                    lambda_min = (l, q2);
                }
                grid.push((q.clone(), terms));
            }
        }
        let contact: Vec<(DVector<f64>, PoseTerms)> = contact_poses(arm, env)
            .into_iter()
            .map(|q| {
                let terms = pose_terms(arm, env, &q);
                (q, terms)
            })
            .collect();
        let stiffness = contact
            .iter()
            .map(|(_, t)| top_eigen(&t.environment))
            .fold(0.0, f64::max);
        Poses {
            grid,
            contact,
            lambda_min,
            stiffness,
        }
    }
}

/// One robot's loop with gains (kp, kd) on `arm` in `env` at step dt, over the
/// poses of the module doc.
pub fn inner_loop(
    robot: String,
    arm: &dyn Manipulator,
    env: &RobotEnvironment,
    kp: &DMatrix<f64>,
    kd: &DMatrix<f64>,
    dt: f64,
    update: ControlUpdate,
) -> InnerLoop {
    inner_loop_over(robot, &Poses::of(arm, env), kp, kd, dt, update)
}

/// [`inner_loop`] over poses already computed.
pub fn inner_loop_over(
    robot: String,
    poses: &Poses,
    kp: &DMatrix<f64>,
    kd: &DMatrix<f64>,
    dt: f64,
    update: ControlUpdate,
) -> InnerLoop {
    let rho = |terms: &PoseTerms| pose_radius(terms, kp, kd, dt, update);
    let mut worst: (f64, Option<&DVector<f64>>, bool) = (0.0, None, false);
    for (q, terms) in &poses.grid {
        let r = rho(terms);
        if r > worst.0 || r.is_nan() {
            worst = (r, Some(q), false);
        }
    }
    let mut worst_free = worst.0;
    for (q, terms) in &poses.contact {
        let r = rho(terms);
        if r > worst.0 || r.is_nan() {
            worst = (r, Some(q), true);
        }
        let without = PoseTerms {
            environment: DMatrix::zeros(terms.m.nrows(), terms.m.ncols()),
            ..terms.clone()
        };
        worst_free = worst_free.max(rho(&without));
    }
    let (lambda_min, q2_at) = poses.lambda_min;
    InnerLoop {
        robot,
        kd: top_eigen(kd),
        kp: top_eigen(kp),
        dt,
        lambda_min,
        q2_at_lambda_min: q2_at,
        kd_max: 2.0 * lambda_min / dt,
        poses: poses.grid.len() + poses.contact.len(),
        contact_poses: poses.contact.len(),
        environment_stiffness: poses.stiffness,
        spectral_radius: worst.0,
        worst_pose: worst
            .1
            .map_or_else(Vec::new, |q| q.iter().copied().collect()),
        worst_in_contact: worst.2,
        spectral_radius_without_environment: worst_free,
        // NaN is not stable.
        stable: worst.0 < 1.0,
    }
}

/// Every robot's inner loop in scenario `s`, the master first. The master's
/// `eq:taum` averages the pairs' gains over the slaves in the average; with all of
/// them in, its effective gains are the means. Robots alike in arm and environment
/// share their poses, and robots alike in gains too share the result.
pub fn scenario_loops(s: &Scenario) -> Vec<InnerLoop> {
    // A sweep's points (`check --batch`, `certify map`) differ in h and MAD, which the
    // loops do not depend on: the last few answers are kept for the process's life.
    // Debug prints every f64 so that it parses back to the same value: equal keys are
    // equal inputs.
    static MEMO: std::sync::Mutex<Vec<(String, Vec<InnerLoop>)>> =
        std::sync::Mutex::new(Vec::new());
    let slaves: Vec<_> = s.slaves.iter().map(|c| (&c.arm, &c.kp, &c.kd)).collect();
    let key = format!(
        "{:?} {:?} {:?} {:?} {:?} {:?} {:?}",
        s.master.arm, s.master.force, s.wall, slaves, s.dof, s.dt, s.control_update
    );
    if let Ok(memo) = MEMO.lock()
        && let Some((_, loops)) = memo.iter().find(|(k, _)| *k == key)
    {
        return loops.clone();
    }
    let loops = compute_loops(s);
    if let Ok(mut memo) = MEMO.lock() {
        if memo.len() >= 16 {
            memo.remove(0);
        }
        memo.push((key, loops.clone()));
    }
    loops
}

fn compute_loops(s: &Scenario) -> Vec<InnerLoop> {
    let n = s.n_slaves();
    let mean = |f: &dyn Fn(usize) -> DMatrix<f64>| {
        (0..n)
            .map(f)
            .fold(DMatrix::zeros(s.dof, s.dof), |a, b| a + b)
            / n.max(1) as f64
    };
    let master_env = RobotEnvironment {
        push: s.master.force.clone(),
        wall: None,
    };
    // As every slave node builds it (`SlaveNode::new`).
    let slave_env = RobotEnvironment {
        push: Default::default(),
        wall: s.wall,
    };
    let robots = std::iter::once((
        RobotId::Master.name(),
        &s.master.arm,
        &master_env,
        mean(&|i| s.kp(i)),
        mean(&|i| s.kd(i)),
    ))
    .chain(s.slaves.iter().enumerate().map(|(i, c)| {
        (
            RobotId::slave(i).name(),
            &c.arm,
            &slave_env,
            s.kp(i),
            s.kd(i),
        )
    }));
    let mut poses: Vec<(&ArmModel, &RobotEnvironment, Poses)> = Vec::new();
    // (poses' index, K^p, K^d) of each loop computed, by the loop's index.
    let mut computed: Vec<(usize, DMatrix<f64>, DMatrix<f64>)> = Vec::new();
    let mut loops: Vec<InnerLoop> = Vec::new();
    for (robot, arm, env, kp, kd) in robots {
        let at = match poses.iter().position(|(a, e, _)| *a == arm && *e == env) {
            Some(at) => at,
            None => {
                poses.push((arm, env, Poses::of(arm.build().as_ref(), env)));
                poses.len() - 1
            }
        };
        let same = computed
            .iter()
            .position(|(p, kp_o, kd_o)| *p == at && *kp_o == kp && *kd_o == kd);
        let l = match same {
            Some(j) => InnerLoop {
                robot,
                ..loops[j].clone()
            },
            None => inner_loop_over(robot, &poses[at].2, &kp, &kd, s.dt, s.control_update),
        };
        computed.push((at, kp, kd));
        loops.push(l);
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
        let free = RobotEnvironment::default();
        let id = DMatrix::identity(2, 2);
        let probe = inner_loop(
            "x".into(),
            &arm,
            &free,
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
                &free,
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
            &free,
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
            &free,
            &(&id * 20.0),
            &(&id * 40.0),
            1e-3,
            ControlUpdate::Stage,
        );
        assert!(l.stable, "ρ = {}", l.spectral_radius);
    }

    /// Scenario 3 at dt = 5 ms with K^p = K^d = 7.5 (the issue's "certified, yet
    /// diverges"): the wall's spring, acting while the damping torque is held, makes the
    /// slaves' loop unstable at a contact pose, while without it the same poses are
    /// stable; the master, which has no wall, stays stable.
    #[test]
    fn the_wall_makes_a_held_loop_unstable() {
        let mut s = Scenario::builtin("wall-contact").expect("built in");
        s.dt = 0.005;
        for c in &mut s.slaves {
            c.kp = teleop_common::config::Gain::Scalar(7.5);
            c.kd = teleop_common::config::Gain::Scalar(7.5);
        }
        let loops = scenario_loops(&s);
        assert!(loops[0].stable, "{:?}", loops[0]);
        assert_eq!(loops[0].contact_poses, 0);
        for l in &loops[1..] {
            assert!(!l.stable, "{l:?}");
            assert!(l.worst_in_contact, "{l:?}");
            assert!(
                l.contact_poses > 0 && l.environment_stiffness > 100.0,
                "{l:?}"
            );
            assert!(l.spectral_radius > 1.0, "{l:?}");
            assert!(l.spectral_radius_without_environment < 1.0, "{l:?}");
            let why = l.refusal().unwrap_or_default();
            assert!(why.contains("in contact with the wall"), "{why}");
        }
        // Without the wall the same gains are stable.
        s.wall = None;
        assert!(scenario_loops(&s).iter().all(|l| l.stable));
    }

    /// The one-step map is the simulator's own step, linearised: at a contact pose q*
    /// with the set point that makes it an equilibrium, the finite-difference Jacobian
    /// of `Plant::integrate` under the held torque `eq:taus` equals `step_matrix`, in
    /// both control-update modes (to the differences' accuracy).
    #[test]
    fn the_step_map_is_the_integrators_linearisation() {
        use teleop_common::control::LinearLaw;
        use teleop_common::force::Wall;
        use teleop_common::model::{Environment, Plant};
        let arm = PlanarArm::default();
        let env = RobotEnvironment {
            push: Default::default(),
            wall: Some(Wall {
                y: 0.3,
                stiffness: 10_000.0,
            }),
        };
        let poses = contact_poses(&arm, &env);
        assert!(!poses.is_empty());
        let q_star = poses[poses.len() / 3].clone();
        let (kp, kd) = (
            DMatrix::identity(2, 2) * 30.0,
            DMatrix::identity(2, 2) * 12.0,
        );
        let dt = 0.004;
        // r with K^p (q* − r) = f(q*): q* is at rest under the wall's push.
        let mut f = DVector::zeros(2);
        env.torque(&arm, 0.0, &q_star, &mut TaskScratch::new(&arm), &mut f);
        let kp_inv = kp.clone().try_inverse().expect("invertible");
        let r = &q_star - &kp_inv * &f;
        for update in [ControlUpdate::Step, ControlUpdate::Stage] {
            let step = |x: &DVector<f64>| -> DVector<f64> {
                let q = &q_star + x.rows(0, 2);
                let dq = x.rows(2, 2).into_owned();
                let mut plant =
                    Plant::new(Box::new(arm), Box::new(env.clone()), q.clone(), dq.clone());
                match update {
                    ControlUpdate::Step => {
                        let mut g = DVector::zeros(2);
                        arm.gravity(&q, &mut g);
                        let tau = -(&kp * (&q - &r)) - &kd * &dq + g;
                        plant.integrate(0.0, dt, &tau);
                    }
                    ControlUpdate::Stage => {
                        let law = LinearLaw {
                            kp: kp.clone(),
                            kd: kd.clone(),
                            b: &kp * &r,
                        };
                        plant.integrate_staged(0.0, dt, &law);
                    }
                }
                let mut out = DVector::zeros(4);
                out.rows_mut(0, 2).copy_from(&(&plant.state.q - &q_star));
                out.rows_mut(2, 2).copy_from(&plant.state.dq);
                out
            };
            let eps = 1e-7;
            let mut jac = DMatrix::zeros(4, 4);
            for j in 0..4 {
                let mut e = DVector::zeros(4);
                e[j] = eps;
                jac.set_column(j, &((step(&e) - step(&-&e)) / (2.0 * eps)));
            }
            let a = step_matrix(&pose_terms(&arm, &env, &q_star), &kp, &kd, dt, update)
                .expect("M invertible");
            let worst = (&a - &jac).amax();
            assert!(
                worst < 1e-5,
                "{update:?}: |A − J| = {worst}\nA = {a}\nJ = {jac}"
            );
        }
    }

    /// The fixed-size path computes the same map as the generic one.
    #[test]
    fn the_fixed_size_map_is_the_generic_one() {
        use teleop_common::force::Wall;
        let arm = PlanarArm::default();
        let env = RobotEnvironment {
            push: Default::default(),
            wall: Some(Wall {
                y: 0.3,
                stiffness: 50_000.0,
            }),
        };
        let kp = DMatrix::from_row_slice(2, 2, &[40.0, 3.0, 3.0, 25.0]);
        let kd = DMatrix::from_row_slice(2, 2, &[9.0, 1.0, 1.0, 7.0]);
        let fixed = |m: &DMatrix<f64>| Matrix2::from_fn(|r, c| m[(r, c)]);
        for q in contact_poses(&arm, &env).iter().step_by(97) {
            let terms = pose_terms(&arm, &env, q);
            for update in [ControlUpdate::Step, ControlUpdate::Stage] {
                let a = step_matrix(&terms, &kp, &kd, 0.002, update).expect("invertible");
                let b = step_matrix_2(&terms, &fixed(&kp), &fixed(&kd), 0.002, update)
                    .expect("invertible");
                let worst = (0..4)
                    .flat_map(|r| (0..4).map(move |c| (r, c)))
                    .map(|(r, c)| (a[(r, c)] - b[(r, c)]).abs())
                    .fold(0.0, f64::max);
                assert!(worst < 1e-12, "{update:?} at {q}: {worst}");
            }
        }
    }

    /// The memo answers only the inputs it was given: scenarios differing in a gain,
    /// the wall or dt alone, asked in turn, each get their own loops, equal to a fresh
    /// computation; h and MAD do not enter.
    #[test]
    fn the_memo_tells_inputs_apart() {
        let base = Scenario::builtin("wall-contact").expect("built in");
        let mut gain = base.clone();
        gain.slaves[1].kd = teleop_common::config::Gain::Scalar(21.0);
        let mut wall = base.clone();
        wall.wall = None;
        let mut dt = base.clone();
        dt.dt = 0.002;
        let mut h = base.clone();
        h.sampling = 0.05;
        h.mad = 0.05;
        let key = |l: &[InnerLoop]| {
            l.iter()
                .map(|x| (x.robot.clone(), x.kd, x.spectral_radius, x.contact_poses))
                .collect::<Vec<_>>()
        };
        for _ in 0..2 {
            for s in [&base, &gain, &wall, &dt] {
                assert_eq!(key(&scenario_loops(s)), key(&compute_loops(s)));
            }
        }
        assert_eq!(key(&scenario_loops(&h)), key(&scenario_loops(&base)));
        assert_ne!(key(&scenario_loops(&gain)), key(&scenario_loops(&base)));
    }
}
