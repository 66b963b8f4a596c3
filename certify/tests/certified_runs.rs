//! Every certified configuration runs without diverging: a seeded random sample over
//! the three scenarios, walls of 10³–10⁵ N/m at varied heights, dt ∈ {1, 2, 5} ms,
//! gains up to the sampled inner loop's edge, N ∈ {2, 3, 5}, RR and TOD.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use teleop_certify::Assessment;
use teleop_common::config::{Gain, ProtocolKind, Scenario};
use teleop_common::delay::DelayModel;
use teleop_common::force::Wall;
use teleop_common::sim::Simulation;

/// The paper's arm's λ_min(M) (kg·m²): K^d·dt < 2·λ_min is the held damping's edge.
const LAMBDA_MIN: f64 = 0.0189;

/// One random configuration of seed `k`'s stream.
fn configuration(rng: &mut ChaCha8Rng) -> Scenario {
    let name = ["free-motion", "bounded-force", "wall-contact"][rng.random_range(0..3)];
    let mut s = Scenario::builtin(name).expect("built in");
    let n = [2, 3, 5][rng.random_range(0..3)];
    s.set_slave_count(n).expect("N");
    s.protocol = if rng.random_bool(0.5) {
        ProtocolKind::Rr
    } else {
        ProtocolKind::Tod
    };
    s.dt = [0.001, 0.002, 0.005][rng.random_range(0..3)];
    s.sampling = [0.02, 0.05, 0.1][rng.random_range(0..3)];
    s.mad = [0.01, 0.02, 0.05][rng.random_range(0..3)];
    // The paper's delay shape scaled to MAD: T_k ∈ [0.4, 1]·MAD.
    s.delay = DelayModel::Paper {
        offset: 0.4 * s.mad,
        amplitude: 0.6 * s.mad,
    };
    // A wall for every wall-contact run and for a third of the others.
    if name == "wall-contact" || rng.random_bool(1.0 / 3.0) {
        s.wall = Some(Wall {
            y: rng.random_range(0.2..0.4),
            stiffness: 10f64.powf(rng.random_range(3.0..5.0)),
        });
    }
    // K^d up to 10 % past the held damping's edge, K^p up to a few times K^d (the theorems
    // bound K^p/K^d by about 2/(h_M + h_S)); one pair for all, or one per slave.
    let edge = 2.0 * LAMBDA_MIN / s.dt;
    let gains = |rng: &mut ChaCha8Rng| {
        let kd = edge * rng.random_range(0.2..1.1);
        (kd * rng.random_range(0.2..4.0), kd)
    };
    let shared = gains(rng);
    let each = rng.random_bool(0.3);
    for c in &mut s.slaves {
        let (kp, kd) = if each { gains(rng) } else { shared };
        c.kp = Gain::Scalar(kp);
        c.kd = Gain::Scalar(kd);
    }
    s.duration = 10.0;
    s.validate().expect("a valid configuration");
    s
}

/// 200 seeded configurations: each certified one runs its 10 s in the simulator
/// without diverging (asserted from its summary). At least a quarter of them are
/// certified, and some are refused by the sampled inner loop alone, so the claim is
/// about both kinds of verdict.
#[test]
fn every_certified_configuration_runs_without_diverging() {
    let mut rng = ChaCha8Rng::seed_from_u64(22);
    let (mut certified, mut loop_refused) = (0, 0);
    let mut failures = Vec::new();
    for k in 0..200 {
        let s = configuration(&mut rng);
        let a = Assessment::of(&s).expect("certification computed");
        if a.verdict.is_feasible() && !a.inner_loops.iter().all(|l| l.stable) {
            loop_refused += 1;
        }
        if !a.certified() {
            continue;
        }
        certified += 1;
        let summary = Simulation::new(&s).expect("sim").run(&mut ());
        if summary.diverged {
            failures.push(format!(
                "#{k}: {} {:?} N = {} dt = {} h = {} MAD = {} wall = {:?} K^p = {:?} K^d = {:?}: diverged at {:?} ({})",
                s.name,
                s.protocol,
                s.n_slaves(),
                s.dt,
                s.sampling,
                s.mad,
                s.wall,
                s.slaves.iter().map(|c| c.kp.clone()).collect::<Vec<_>>(),
                s.slaves.iter().map(|c| c.kd.clone()).collect::<Vec<_>>(),
                summary.diverged_at,
                summary.divergence_criterion
            ));
        }
    }
    teleop_cli::say!(
        "certified {certified} of 200, refused by the inner loop alone {loop_refused}"
    );
    assert!(failures.is_empty(), "{}", failures.join("\n"));
    assert!(certified >= 50, "only {certified} of 200 certified");
    assert!(
        loop_refused >= 10,
        "only {loop_refused} refused by the loop"
    );
}
