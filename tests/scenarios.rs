//! The reference simulator on the paper's scenarios: convergence, the formation
//! correction, wall contact, holds, ordering and determinism.

use teleop_common::config::{Gain, Overrides, ProtocolKind, Scenario};
use teleop_common::control::MasterLaw;
use teleop_common::network::Grant;
use teleop_common::sim::{Observer, Simulation};
use teleop_common::time::step_at_or_after;
use teleop_common::trace::{Summary, TraceLayout};

fn scenario(name: &str, protocol: ProtocolKind) -> Scenario {
    let mut s = Scenario::builtin(name).expect("built-in");
    s.apply(&Overrides {
        protocol: Some(protocol),
        ..Overrides::default()
    })
    .expect("valid");
    s
}

#[derive(Default)]
struct Rows {
    every: i64,
    rows: Vec<Vec<f64>>,
    grants: Vec<Grant>,
    delivered: Vec<(Grant, i64)>,
}

impl Observer for Rows {
    fn grant(&mut self, g: &Grant, _lost: &[bool]) {
        self.grants.push(*g);
    }
    fn delivered(&mut self, g: &Grant, step: i64, _at_ns: i64) {
        self.delivered.push((*g, step));
    }
    fn row(&mut self, step: i64, row: &[f64]) {
        if self.every > 0 && step % self.every == 0 {
            self.rows.push(row.to_vec());
        }
    }
}

fn run(s: &Scenario, every: i64) -> (Summary, Rows, TraceLayout) {
    let mut sim = Simulation::new(s).expect("sim");
    let mut obs = Rows {
        every,
        ..Rows::default()
    };
    let summary = sim.run(&mut obs);
    (summary, obs, sim.layout())
}

/// Scenario 1 under both protocols: every |e_i| below 1e-3 rad by t = 20 s.
#[test]
fn free_motion_converges_under_both_protocols() {
    for p in [ProtocolKind::Rr, ProtocolKind::Tod] {
        let (summary, _, _) = run(&scenario("free-motion", p), 0);
        assert!(!summary.diverged, "{p}: {summary:?}");
        for (i, e) in summary.max_error_last_second.iter().enumerate() {
            assert!(*e < 1e-3, "{p}: slave {} ends with |e| = {e}", i + 1);
        }
        assert!(
            summary.settling_time.is_some_and(|t| t < 20.0),
            "{summary:?}"
        );
        assert!(summary.final_velocity_master.iter().all(|v| v.abs() < 1e-3));
    }
}

/// With K^p = 10/20/30 I the printed `eq:taum` leaves q_m off the formation; the
/// formation-corrected law makes q_si → q_m + γ_i.
#[test]
fn unequal_gains_need_the_formation_corrected_law() {
    let mut s = scenario("free-motion", ProtocolKind::Rr);
    for (i, k) in [10.0, 20.0, 30.0].into_iter().enumerate() {
        s.slaves[i].kp = Gain::Scalar(k);
    }
    s.validate().expect("valid");
    let (corrected, _, _) = run(&s, 0);
    assert!(
        corrected.max_error_last_second.iter().all(|e| *e < 1e-3),
        "corrected law: {:?}",
        corrected.max_error_last_second
    );
    s.master_law = MasterLaw::AsPrinted;
    let (printed, _, _) = run(&s, 0);
    assert!(!printed.diverged);
    let worst = printed
        .max_error_last_second
        .iter()
        .copied()
        .fold(0.0, f64::max);
    assert!(
        worst > 1e-2,
        "printed law should keep an offset, got {worst}"
    );
}

/// Scenario 3: the slaves reach the wall, their penetration stays of the order the
/// operator's force over k_w allows, and the force residual stays bounded.
#[test]
fn wall_contact_penetration_matches_stiffness() {
    for p in [ProtocolKind::Rr, ProtocolKind::Tod] {
        let s = scenario("wall-contact", p);
        let wall = s.wall.expect("wall");
        let (summary, obs, l) = run(&s, 10);
        assert!(!summary.diverged, "{p}");
        let mut deepest: f64 = 0.0;
        let mut residual_at_push: f64 = f64::NAN;
        for row in &obs.rows {
            let t = row[0];
            for i in 0..l.slaves {
                let y = row[l.slave(i) + l.position() + 1];
                deepest = deepest.max(y - wall.y);
                // f_si = −J_siᵀ [0,1]ᵀ k_w (y − y_w): the joint torque's size is at
                // most |J|·k_w·penetration; check through the recorded f_si.
                if y <= wall.y {
                    let f = &row[l.slave(i) + l.force()..][..l.dof];
                    assert!(
                        f.iter().all(|x| *x == 0.0),
                        "{p}: force without contact at t = {t}"
                    );
                }
            }
            if (t - 7.5).abs() < 1e-9 {
                let fm = &row[l.master() + l.force()..][..l.dof];
                let mut r2 = 0.0;
                let mut m2 = 0.0;
                for j in 0..l.dof {
                    let mean: f64 = (0..l.slaves)
                        .map(|i| row[l.slave(i) + l.force() + j])
                        .sum::<f64>()
                        / l.slaves as f64;
                    r2 += (fm[j] + mean).powi(2);
                    m2 += fm[j].powi(2);
                }
                residual_at_push = (r2 / m2).sqrt();
            }
        }
        // Force tracking: the mean wall force carries the operator's 25 N, so at
        // most N·25 N on one slave: penetration ≤ N·F/k_w, twice that for overshoot.
        let bound = 2.0 * l.slaves as f64 * 25.0 / wall.stiffness;
        assert!(deepest > 0.0, "{p}: no slave reached the wall");
        assert!(
            deepest < bound,
            "{p}: penetration {deepest} m exceeds {bound} m"
        );
        assert!(
            residual_at_push < 0.1,
            "{p}: |f_m + mean f_s| / |f_m| = {residual_at_push} at t = 7.5 s"
        );
        assert!(summary.force_residual.is_finite() && summary.force_residual < 5.0);
    }
}

/// Holds change only when a packet lands, every packet lands at the first step at
/// or after its t_k, and packets land in order of k.
#[test]
fn holds_change_only_at_arrivals_and_in_order() {
    let mut s = scenario("free-motion", ProtocolKind::Tod);
    // Uniform delays up to 3 h force the in-order rule to act.
    s.mad = 0.3;
    s.delay = teleop_common::delay::DelayModel::Uniform {
        lo: 0.0,
        hi: 0.3,
        seed: 3,
    };
    s.duration = 5.0;
    s.validate().expect("valid");
    let mut sim = Simulation::new(&s).expect("sim");
    let mut obs = Rows::default();
    let snapshot = |sim: &Simulation| {
        let mut v: Vec<f64> = sim
            .master
            .holds()
            .iter()
            .flat_map(|h| h.value().iter().copied())
            .collect();
        for sl in &sim.slaves {
            v.extend(sl.hold().value().iter());
        }
        v
    };
    let mut before = snapshot(&sim);
    loop {
        let step = sim.current_step();
        let delivered_before = obs.delivered.len();
        let more = sim.step(&mut obs);
        let after = snapshot(&sim);
        if after != before {
            assert!(
                obs.delivered.len() > delivered_before,
                "a hold changed at step {step} with no arrival"
            );
        }
        before = after;
        if !more {
            break;
        }
    }
    let dt_ns = s.dt_ns();
    let mut last_k = None;
    for (g, step) in &obs.delivered {
        assert_eq!(*step, step_at_or_after(g.arrival_ns, dt_ns), "grant {g:?}");
        assert!(last_k.is_none_or(|k| g.k > k), "out of order: {g:?}");
        assert!(g.arrival_ns - g.s_k_ns <= 300_000_000, "beyond MAD: {g:?}");
        last_k = Some(g.k);
    }
    let held = obs
        .grants
        .iter()
        .filter(|g| g.arrival_ns > g.s_k_ns + g.delay_ns)
        .count();
    assert!(held > 0, "the in-order rule was not exercised");
}

/// Identical inputs give bit-identical traces, and the two protocols really differ.
#[test]
fn runs_are_bit_identical() {
    let s = scenario("bounded-force", ProtocolKind::Tod);
    let short = Scenario { duration: 3.0, ..s };
    let (_, a, _) = run(&short, 1);
    let (_, b, _) = run(&short, 1);
    assert_eq!(a.rows.len(), 3001);
    let bits = |r: &Rows| -> Vec<u64> { r.rows.iter().flatten().map(|x| x.to_bits()).collect() };
    assert_eq!(bits(&a), bits(&b));
    let rr = Scenario {
        protocol: ProtocolKind::Rr,
        ..short
    };
    let (_, c, _) = run(&rr, 1);
    assert_ne!(bits(&a), bits(&c));
}

/// Round-Robin at the system level: slave order 1, 2, 3, … from s_0, for any N.
#[test]
fn rr_schedule_in_the_loop() {
    for n in [2, 5] {
        let mut s = scenario("free-motion", ProtocolKind::Rr);
        s.apply(&Overrides {
            slaves: Some(n),
            duration: Some(2.0),
            ..Overrides::default()
        })
        .expect("valid");
        let (_, obs, _) = run(&s, 0);
        for g in &obs.grants {
            assert_eq!(g.slave, Some(g.k as usize % n), "{g:?}");
        }
    }
}

/// q of every robot at every `every`-th step, for comparing runs at different dt.
struct Positions {
    every: i64,
    layout: TraceLayout,
    q: Vec<Vec<f64>>,
}

impl Observer for Positions {
    fn row(&mut self, step: i64, row: &[f64]) {
        if step % self.every == 0 {
            let l = self.layout;
            let blocks = std::iter::once(l.master()).chain((0..l.slaves).map(|i| l.slave(i)));
            self.q
                .push(blocks.flat_map(|o| row[o..o + l.dof].to_vec()).collect());
        }
    }
}

fn positions(s: &Scenario, every: i64) -> (Summary, Vec<Vec<f64>>) {
    let mut sim = Simulation::new(s).expect("sim");
    let mut obs = Positions {
        every,
        layout: sim.layout(),
        q: Vec::new(),
    };
    let summary = sim.run(&mut obs);
    (summary, obs.q)
}

fn max_gap(a: &[Vec<f64>], b: &[Vec<f64>]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .flat_map(|(x, y)| x.iter().zip(y).map(|(u, v)| (u - v).abs()))
        .fold(0.0, f64::max)
}

/// `control_update = "stage"` runs the paper's continuous controller: at dt = 1 ms it
/// agrees with the same law at dt = 1/8 ms (RK4 of the continuous loop, fourth order)
/// to better than 1e-5 rad (50 times closer than "step"), while the held torque of "step" (the default) is a first
/// order departure, 1e-5 to 1e-3 rad from both. A constant delay keeps every arrival
/// on both step grids.
#[test]
fn stage_is_the_continuous_law_and_step_departs_from_it_slightly() {
    use teleop_common::control::ControlUpdate;
    use teleop_common::delay::DelayModel;
    let mut s = scenario("free-motion", ProtocolKind::Rr);
    s.duration = 5.0;
    s.delay = DelayModel::Constant { value: 0.05 };
    let (_, step) = positions(&s, 1);
    s.control_update = ControlUpdate::Stage;
    s.validate().expect("stage is valid");
    let (_, stage) = positions(&s, 1);
    let mut fine = s.clone();
    fine.dt = 0.001 / 8.0;
    fine.validate().expect("fine dt is valid");
    let (_, reference) = positions(&fine, 8);
    let (gap_stage, gap_step) = (max_gap(&stage, &reference), max_gap(&step, &reference));
    let step_vs_stage = max_gap(&step, &stage);
    assert!(
        gap_stage < 1e-5 && gap_step > 50.0 * gap_stage,
        "stage vs continuous: {gap_stage}, step: {gap_step}"
    );
    assert!(
        (1e-5..1e-3).contains(&step_vs_stage) && gap_step > 1e-5,
        "step vs stage {step_vs_stage}, step vs continuous {gap_step}"
    );
}

/// `delivery = "exact"` only splits steps: with every t_k on the step grid (a constant
/// 50 ms delay at dt = 1 ms) its run equals the default's bit for bit, rows and the
/// step each delivery took effect at; with the paper's delays, off the grid, each
/// delivery acts at t_k itself, within the step before the default's, and the runs
/// differ.
#[test]
fn exact_delivery_only_splits_steps_at_arrivals_off_the_grid() {
    use teleop_common::delay::DelayModel;
    use teleop_common::sim::DeliveryTiming;
    let mut s = scenario("free-motion", ProtocolKind::Rr);
    s.duration = 2.0;
    s.delay = DelayModel::Constant { value: 0.05 };
    let mut exact = s.clone();
    exact.delivery = DeliveryTiming::Exact;
    let (a, ra, _) = run(&s, 1);
    let (b, rb, _) = run(&exact, 1);
    assert_eq!(ra.rows, rb.rows, "on the grid");
    assert_eq!(ra.delivered, rb.delivered);
    assert_eq!(format!("{a:?}"), format!("{b:?}"));
    for timing in [&mut s, &mut exact] {
        timing.delay = DelayModel::Paper {
            offset: 0.04,
            amplitude: 0.06,
        };
    }
    let (_, ra, _) = run(&s, 1);
    let (_, rb, _) = run(&exact, 1);
    assert_ne!(ra.rows, rb.rows, "off the grid");
    let dt_ns = s.dt_ns();
    let mut split = 0;
    for ((g, step), (h, exact_step)) in ra.delivered.iter().zip(&rb.delivered) {
        assert_eq!(g, h);
        assert_eq!(*step, step_at_or_after(g.arrival_ns, dt_ns));
        assert_eq!(*exact_step, g.arrival_ns.div_euclid(dt_ns), "{g:?}");
        split += usize::from(g.arrival_ns % dt_ns != 0);
    }
    assert!(split > 10, "{split} arrivals off the grid");
}

/// K^d = 40 at dt = 1 ms makes the held damping torque overshoot every step: the
/// simulator calls the sign-for-sign oscillation divergence, naming the criterion
/// (before, it reported `diverged: false`).
#[test]
fn kd_40_diverges_by_the_oscillation_criterion() {
    let mut s = scenario("free-motion", ProtocolKind::Rr);
    for c in &mut s.slaves {
        c.kd = Gain::Scalar(40.0);
    }
    let summary = Simulation::new(&s).expect("sim").run(&mut ());
    assert!(summary.diverged, "{summary:?}");
    assert!(
        summary
            .divergence_criterion
            .starts_with("a non-decaying oscillation"),
        "{}",
        summary.divergence_criterion
    );
    // The continuous controller with the same gains does not oscillate.
    s.control_update = teleop_common::control::ControlUpdate::Stage;
    let summary = Simulation::new(&s).expect("sim").run(&mut ());
    assert!(!summary.diverged, "{summary:?}");
}

/// K^p = 200, K^d = 37.6 with h = MAD = 0.05 s, every slave started at q₂ = 0 (where
/// M is smallest) at (20, −40) rad/s: the held damping torque is within 0.3 % of its
/// edge (K^d < 37.7 at 1 ms), so the slaves' velocities alternate in sign from step to
/// step above 1 rad/s for more than 100 steps, but the alternation decays (to half in
/// the first 100 steps): the run is not called diverged, it goes on to its end and
/// settles (before, it stopped at 0.1 s with `diverged: true`).
#[test]
fn a_decaying_step_to_step_oscillation_is_not_divergence() {
    let mut s = scenario("free-motion", ProtocolKind::Rr);
    s.duration = 5.0;
    s.sampling = 0.05;
    s.mad = 0.05;
    s.delay = teleop_common::delay::DelayModel::Constant { value: 0.05 };
    for c in &mut s.slaves {
        c.kp = Gain::Scalar(200.0);
        c.kd = Gain::Scalar(37.6);
        c.q0 = vec![0.4, 0.0];
        c.dq0 = vec![20.0, -40.0];
    }
    s.validate().expect("valid");
    let summary = Simulation::new(&s).expect("sim").run(&mut ());
    assert!(!summary.diverged, "{summary:?}");
    assert_eq!(summary.end_time, 5.0);
    assert!(summary.settling_time.is_some(), "{summary:?}");
    assert!(
        summary.max_error_last_second.iter().all(|e| *e < 1e-6),
        "{summary:?}"
    );
}

/// K^p = 100, K^d = 5 with delays up to 0.5 s is unstable, but more slowly than a
/// step: for 30 s its velocities stay at 10–800 rad/s and its error at 1–90 rad
/// without reaching the bounds (before, `diverged: false`). The stall criterion
/// calls it divergence within the first 10 s and names itself.
#[test]
fn a_slow_unstable_oscillation_diverges_by_the_stall_criterion() {
    use teleop_common::delay::DelayModel;
    let mut s = scenario("free-motion", ProtocolKind::Rr);
    s.duration = 30.0;
    s.mad = 0.5;
    s.delay = DelayModel::Paper {
        offset: 0.2,
        amplitude: 0.3,
    };
    for c in &mut s.slaves {
        c.kp = Gain::Scalar(100.0);
        c.kd = Gain::Scalar(5.0);
    }
    s.validate().expect("valid");
    let summary = Simulation::new(&s).expect("sim").run(&mut ());
    assert!(summary.diverged, "{summary:?}");
    assert!(
        summary
            .divergence_criterion
            .starts_with("a non-decaying motion"),
        "{}",
        summary.divergence_criterion
    );
    assert!(summary.diverged_at.is_some_and(|t| t < 10.0), "{summary:?}");
}
