//! Tests of the arm model: properties P1–P2, G = ∂U/∂q, the Jacobian, the closed
//! form against the generic path, and the integrators.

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

/// The planar arm seen only through the trait's required methods: the generic
/// (Cholesky) dynamics and the generic integrator.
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

/// An environment seen only through [`Environment::torque`].
#[derive(Debug)]
struct GenericEnv(crate::force::RobotEnvironment);
impl Environment for GenericEnv {
    fn torque(
        &self,
        arm: &dyn Manipulator,
        t: f64,
        q: &DVector<f64>,
        s: &mut TaskScratch,
        out: &mut DVector<f64>,
    ) {
        self.0.torque(arm, t, q, s, out)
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
            let num = (arm.potential_energy(&(&q + &e)) - arm.potential_energy(&(&q - &e))) / 2e-6;
            assert!((num - g[j]).abs() < 1e-6, "∂U/∂q{j} = {num}, G = {}", g[j]);
        }
    }
}

#[test]
fn jacobian_matches_finite_differences() {
    let arm = PlanarArm::default();
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let (mut jac, mut p1, mut p2) = (DMatrix::zeros(2, 2), DVector::zeros(2), DVector::zeros(2));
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

/// The crate's sincos agrees with the system's libm to an ulp or so, next to
/// multiples of π/2 too, so the switch did not change the physics.
#[test]
fn sin_cos_matches_libm() {
    let close = |a: f64, b: f64| (a - b).abs() <= 2.0 * f64::EPSILON * b.abs().max(1e-300);
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let near = (-200..=200).flat_map(|k| {
        let x = k as f64 * std::f64::consts::FRAC_PI_2;
        [x, x.next_up(), x + 1e-9]
    });
    for x in (0..20_000)
        .map(|_| rng.random_range(-40.0..40.0))
        .chain(near)
    {
        let (s, c) = sin_cos(x);
        assert!(
            close(s, x.sin()) && close(c, x.cos()),
            "{x:e}: {s:e}, {c:e}"
        );
    }
}

/// A stage's pose rotated from the step's agrees with one computed afresh.
#[test]
fn rotated_pose_matches_fresh() {
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    for _ in 0..20_000 {
        let (q1, q2) = (rng.random_range(-7.0..7.0), rng.random_range(-7.0..7.0));
        let (sq1, sq2) = (
            q1 + rng.random_range(-0.03..0.03),
            q2 + rng.random_range(-0.03..0.03),
        );
        let base = PlanarPose::new(q1, q2);
        let r = base.shifted(sq1 - q1, sq2 - q2);
        let f = PlanarPose::new(sq1, sq2);
        let (r, f) = (
            r.map(|p| [p.s1, p.c1, p.s2, p.c2, p.s12, p.c12]),
            [f.s1, f.c1, f.s2, f.c2, f.s12, f.c12],
        );
        let r = r.unwrap_or([f64::NAN; 6]);
        for (a, b) in r.iter().zip(&f) {
            assert!((a - b).abs() < 5e-16, "{r:?} vs {f:?}");
        }
    }
    let p = PlanarPose::new(0.1, 0.2);
    assert!(p.shifted(0.04, 0.0).is_none());
    assert!(p.shifted(0.0, f64::NAN).is_none());
}

/// The planar fast path (its own stages, the closed-form environment torque, the
/// environment fallback) follows the generic integrator on M's Cholesky factor.
#[test]
fn planar_integrator_matches_generic() {
    use crate::force::{ForceProfile, RobotEnvironment, Wall};
    let env = RobotEnvironment {
        push: ForceProfile::Sinusoid {
            offset: 25.0,
            amplitude: 10.0,
            omega: 1.0,
        },
        wall: Some(Wall {
            y: 0.3,
            stiffness: 10_000.0,
        }),
    };
    let arm = PlanarArm::default();
    let (q0, dq0) = (
        DVector::from_vec(vec![0.3, 1.0]),
        DVector::from_vec(vec![1.0, -2.0]),
    );
    let mut plants = [
        Plant::new(
            Box::new(arm),
            Box::new(env.clone()),
            q0.clone(),
            dq0.clone(),
        ),
        Plant::new(
            Box::new(arm),
            Box::new(GenericEnv(env.clone())),
            q0.clone(),
            dq0.clone(),
        ),
        Plant::new(Box::new(Generic(arm)), Box::new(GenericEnv(env)), q0, dq0),
    ];
    let (mut g, mut f) = (DVector::zeros(2), DVector::zeros(2));
    let mut touched = false;
    for k in 0..1000 {
        let t = k as f64 * 1e-3;
        for p in &mut plants {
            // Gravity compensation, so the arm is pushed into the wall and stays.
            p.arm().gravity(&p.state.q, &mut g);
            p.integrate(t, 1e-3, &g);
        }
        plants[0].external_torque(t, &mut f);
        touched |= f.amax() > 0.0;
        for p in &plants[1..] {
            let (a, b) = (&plants[0].state, &p.state);
            let d = (&a.q - &b.q).amax().max((&a.dq - &b.dq).amax());
            assert!(d < 1e-9, "step {k}: {a:?} vs {b:?}");
        }
    }
    assert!(touched, "the arm must reach the wall");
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
