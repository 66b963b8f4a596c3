//! `teleop sim` against the paper's continuous model, computed here independently.
//!
//! The model: `eq:master`/`eq:slave` for the two-link arms of Section IV (M, C from the
//! paper, G = ∂U/∂q as the README's departures say), free motion, the controllers
//! `eq:taum` (in the proof's formation-corrected form, the default `master_law`) and
//! `eq:taus` evaluated continuously in the state, their holds changed exactly at
//! t_k = s_k + T_k (`eq:update_qsi`: slave i_k^* = k mod N under Round-Robin sends
//! q_si(s_k) to the master, the master sends q_m(s_k) to every slave; every hold
//! starts at 0), T_k = 0.04 + 0.06 |sin s_k| counted in integer nanoseconds as the
//! testbed counts time. It is integrated by classical RK4 at 10 µs with every t_k a
//! step boundary, written below from the equations, not through the simulator's
//! code; its own error is estimated against the same integration at 5 µs.
//!
//! Measured against it on the 1 ms grid of a 2 s free-motion run (N = 3, RR,
//! `control_update = "stage"`): the default event timing (a delivery at the first
//! step at or after t_k, up to dt late) departs from it by what that lateness costs;
//! the exact timing (the step split at t_k) is RK4's own error, fourth order in dt.
//! The README quotes the numbers this test prints.

use std::path::Path;
use teleop_common::config::{ArmModel, Gain, Scenario};
use teleop_common::control::ControlUpdate;
use teleop_common::delay::DelayModel;
use teleop_common::sim::DeliveryTiming;
use teleop_tests::{TempDir, read_csv, run_in};

/// State of one robot: (q1, q2, q̇1, q̇2).
type State = [f64; 4];

/// What the reference needs of a scenario, read as plain data.
struct Model {
    /// m1, m2, l1, l2, g of every arm (the built-ins' arms are all alike).
    arm: [f64; 5],
    kp: f64,
    kd: f64,
    gamma: Vec<[f64; 2]>,
    /// The master first.
    x0: Vec<State>,
    h_ns: i64,
    /// T_k = offset + amplitude · |sin s_k|.
    offset: f64,
    amplitude: f64,
}

impl Model {
    fn of(s: &Scenario) -> Model {
        let ArmModel::Planar2Link(a) = s.master.arm;
        let scalar = |g: &Gain| match g {
            Gain::Scalar(k) => *k,
            Gain::Matrix(_) => panic!("the reference takes scalar gains"),
        };
        let DelayModel::Paper { offset, amplitude } = s.delay else {
            panic!("the reference takes the paper's delay model")
        };
        let state = |q: &[f64], dq: &[f64]| [q[0], q[1], dq[0], dq[1]];
        Model {
            arm: [a.m1, a.m2, a.l1, a.l2, a.g],
            kp: scalar(&s.slaves[0].kp),
            kd: scalar(&s.slaves[0].kd),
            gamma: s.slaves.iter().map(|c| [c.gamma[0], c.gamma[1]]).collect(),
            x0: std::iter::once(state(&s.master.q0, &s.master.dq0))
                .chain(s.slaves.iter().map(|c| state(&c.q0, &c.dq0)))
                .collect(),
            h_ns: s.sampling_ns(),
            offset,
            amplitude,
        }
    }

    /// t_k (ns) of sampling instant k.
    fn arrival_ns(&self, k: i64) -> i64 {
        let s_k = (k * self.h_ns) as f64 / 1e9;
        k * self.h_ns + ((self.offset + self.amplitude * s_k.sin().abs()) * 1e9).round() as i64
    }

    /// q̈ = M(q)⁻¹ (τ − C(q, q̇) q̇ − G(q)) of the paper's two-link arm, with τ the
    /// P+d law −K^p (q − r) − K^d q̇ + G(q) towards the set point r (`eq:taum` with
    /// r = the average of q̂_si − γ_i and equal gains, `eq:taus` with r = q̂_m + γ_i).
    fn derivative(&self, x: &State, r: [f64; 2]) -> State {
        let [m1, m2, l1, l2, g] = self.arm;
        let (q1, q2, dq1, dq2) = (x[0], x[1], x[2], x[3]);
        let m11 = l2 * l2 * m2 + l1 * l1 * (m1 + m2) + 2.0 * l1 * l2 * m2 * q2.cos();
        let m12 = l2 * l2 * m2 + l1 * l2 * m2 * q2.cos();
        let m22 = l2 * l2 * m2;
        let h = l1 * l2 * m2 * q2.sin();
        let (c11, c12, c21) = (-h * dq2, -h * (dq1 + dq2), h * dq1);
        let g2 = m2 * g * l2 * (q1 + q2).cos();
        let g1 = (m1 + m2) * g * l1 * q1.cos() + g2;
        let tau1 = -self.kp * (q1 - r[0]) - self.kd * dq1 + g1;
        let tau2 = -self.kp * (q2 - r[1]) - self.kd * dq2 + g2;
        let b1 = tau1 - (c11 * dq1 + c12 * dq2) - g1;
        let b2 = tau2 - c21 * dq1 - g2;
        let det = m11 * m22 - m12 * m12;
        [
            dq1,
            dq2,
            (m22 * b1 - m12 * b2) / det,
            (m11 * b2 - m12 * b1) / det,
        ]
    }

    /// The set points of the master and every slave from the holds.
    fn set_points(&self, master_holds: &[[f64; 2]], slave_hold: [f64; 2]) -> Vec<[f64; 2]> {
        let n = self.gamma.len() as f64;
        let mut r = vec![[0.0; 2]; self.gamma.len() + 1];
        for (hold, gamma) in master_holds.iter().zip(&self.gamma) {
            for j in 0..2 {
                r[0][j] += (hold[j] - gamma[j]) / n;
            }
        }
        for (i, gamma) in self.gamma.iter().enumerate() {
            r[i + 1] = [slave_hold[0] + gamma[0], slave_hold[1] + gamma[1]];
        }
        r
    }

    /// Every robot's q at t = 0, grid, 2·grid, … up to `end_ns` (the master first,
    /// then slave 1, 2, …, each (q1, q2)), integrated by RK4 with steps of at most
    /// `step_ns` between consecutive instants of {s_k, t_k, the grid}.
    fn positions(&self, grid_ns: i64, end_ns: i64, step_ns: i64) -> Vec<Vec<f64>> {
        let n = self.gamma.len();
        let mut x = self.x0.clone();
        let mut master_holds = vec![[0.0; 2]; n];
        let mut slave_hold = [0.0; 2];
        // Samples in flight: (t_k, k, q_m(s_k), q_{i_k}(s_k)).
        let mut flight: Vec<(i64, i64, [f64; 2], [f64; 2])> = Vec::new();
        let mut out = Vec::new();
        let (mut t_ns, mut k) = (0_i64, 0_i64);
        loop {
            // Events at t_ns: the state is continuous, so their order does not matter.
            if t_ns == k * self.h_ns {
                let granted = (k as usize) % n;
                let q = |s: &State| [s[0], s[1]];
                flight.push((self.arrival_ns(k), k, q(&x[0]), q(&x[granted + 1])));
                k += 1;
            }
            flight.retain(|&(at, kk, qm, qs)| {
                if at == t_ns {
                    slave_hold = qm;
                    master_holds[(kk as usize) % n] = qs;
                }
                at != t_ns
            });
            if t_ns % grid_ns == 0 {
                out.push(x.iter().flat_map(|s| [s[0], s[1]]).collect());
            }
            if t_ns >= end_ns {
                return out;
            }
            let next = [k * self.h_ns, (t_ns / grid_ns + 1) * grid_ns]
                .into_iter()
                .chain(flight.iter().map(|f| f.0))
                .filter(|&t| t > t_ns)
                .min()
                .unwrap_or(end_ns);
            let r = self.set_points(&master_holds, slave_hold);
            let pieces = (next - t_ns + step_ns - 1) / step_ns;
            let dt = (next - t_ns) as f64 / 1e9 / pieces as f64;
            for (xi, ri) in x.iter_mut().zip(&r) {
                for _ in 0..pieces {
                    *xi = rk4(|s| self.derivative(s, *ri), xi, dt);
                }
            }
            t_ns = next;
        }
    }
}

/// One classical RK4 step of ẋ = f(x) (the set point is constant between events).
fn rk4(f: impl Fn(&State) -> State, x: &State, dt: f64) -> State {
    let at = |k: &State, c: f64| std::array::from_fn(|j| x[j] + c * k[j]);
    let k1 = f(x);
    let k2 = f(&at(&k1, 0.5 * dt));
    let k3 = f(&at(&k2, 0.5 * dt));
    let k4 = f(&at(&k3, dt));
    std::array::from_fn(|j| x[j] + dt / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j]))
}

/// Largest |a − b| over every row and column.
fn max_gap(a: &[Vec<f64>], b: &[Vec<f64>]) -> f64 {
    assert_eq!(a.len(), b.len(), "rows");
    a.iter()
        .zip(b)
        .flat_map(|(x, y)| {
            assert_eq!(x.len(), y.len(), "columns");
            x.iter().zip(y).map(|(u, v)| (u - v).abs())
        })
        .fold(0.0, f64::max)
}

/// `teleop sim` of `s` written as a scenario file in `dir`: every robot's q on the
/// 1 ms grid (the master first), and the run's t_k (ns).
fn simulate(dir: &Path, name: &str, s: &Scenario) -> (Vec<Vec<f64>>, Vec<i64>) {
    let file = dir.join(format!("{name}.toml"));
    std::fs::write(&file, s.to_toml()).expect("write scenario");
    let out = dir.join(name);
    let every = (0.001 / s.dt).round().to_string();
    let (file, out_s) = (file.display().to_string(), out.display().to_string());
    let args = [
        "sim",
        "--scenario",
        &file,
        "--out",
        &out_s,
        "--trace-every",
        &every,
        "--quiet",
    ];
    run_in(dir, "teleop", &args).expect_code(0);
    let (header, rows) = read_csv(&out.join("trace.csv"));
    let mut columns = vec!["qm_1".to_string(), "qm_2".to_string()];
    for i in 1..=s.n_slaves() {
        columns.extend([format!("qs{i}_1"), format!("qs{i}_2")]);
    }
    let at: Vec<usize> = columns
        .iter()
        .map(|c| header.iter().position(|h| h == c).expect("column"))
        .collect();
    for (j, r) in rows.iter().enumerate() {
        assert_eq!(r[0], j as f64 / 1000.0, "{name}: row {j} is not t = {j} ms");
    }
    let (gh, grants) = read_csv(&out.join("grants.csv"));
    let t_k = gh.iter().position(|h| h == "t_k").expect("t_k");
    let arrivals = grants
        .iter()
        .map(|g| (g[t_k] * 1e9).round() as i64)
        .collect();
    (
        rows.iter()
            .map(|r| at.iter().map(|&c| r[c]).collect())
            .collect(),
        arrivals,
    )
}

/// `teleop sim` with `control_update = "stage"` against the independent continuous
/// model, at dt = 1 ms and 0.1 ms: the exact timing is closer at both steps and
/// converges at RK4's order (its gap at 0.1 ms at least 100 times smaller than at
/// 1 ms, where fourth order predicts about 10⁴); the default timing's gap shrinks with
/// dt, but by less than 100 (it follows each arrival's lateness ⌈t_k/dt⌉·dt − t_k,
/// below dt yet not proportional to it for a given t_k). The reference's own error
/// (10 µs against 5 µs) is at least 100 times below every gap it measures.
#[test]
fn exact_delivery_converges_to_the_papers_continuous_model() {
    let dir = TempDir::new("continuous-model");
    let mut s = Scenario::builtin("free-motion").expect("built-in");
    s.duration = 2.0;
    s.control_update = ControlUpdate::Stage;
    s.validate().expect("valid");
    let model = Model::of(&s);
    let end_ns = 2_000_000_000;
    let reference = model.positions(1_000_000, end_ns, 10_000);
    let finer = model.positions(1_000_000, end_ns, 5_000);
    let own_error = max_gap(&reference, &finer);

    let mut gaps = Vec::new();
    for (dt, label) in [(0.001, "1 ms"), (0.0001, "0.1 ms")] {
        for delivery in [DeliveryTiming::Step, DeliveryTiming::Exact] {
            let mut run = s.clone();
            run.dt = dt;
            run.delivery = delivery;
            run.validate().expect("valid");
            let name = format!("{delivery:?}-{}", (dt * 1e4).round());
            let (q, arrivals) = simulate(dir.path(), &name, &run);
            // The simulator's t_k are the reference's: the inputs agree.
            let expected: Vec<i64> = (0..arrivals.len() as i64)
                .map(|k| model.arrival_ns(k))
                .collect();
            assert_eq!(arrivals, expected, "{name}: t_k");
            let gap = max_gap(&q, &reference);
            teleop_cli::outln!(
                "dt = {label}, delivery = {delivery:?}: max |q − q_continuous| = {gap:.2e} rad"
            );
            gaps.push(gap);
        }
    }
    teleop_cli::outln!("reference: 10 µs against 5 µs: {own_error:.2e} rad");
    let [step_1, exact_1, step_01, exact_01] = gaps[..] else {
        unreachable!("four runs")
    };
    assert!(
        exact_1 < step_1 && exact_01 < step_01,
        "exact is closer: {gaps:?}"
    );
    assert!(
        exact_01 * 100.0 < exact_1,
        "exact converges at RK4's order: {exact_1:e} at 1 ms, {exact_01:e} at 0.1 ms"
    );
    assert!(
        step_01 < step_1 && step_01 * 100.0 > step_1,
        "the default timing converges, and no faster than first order: {step_1:e} at 1 ms, {step_01:e} at 0.1 ms"
    );
    assert!(
        own_error * 100.0 < exact_01,
        "the reference resolves the smallest gap: {own_error:e} against {exact_01:e}"
    );
}
