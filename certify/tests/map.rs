//! The h × MAD map on a tiny grid: cells, verdicts, CSV and plot files.

use teleop_certify::closed_form::round_robin_mati_sup;
use teleop_certify::map::{CellDelay, Grid, MapError, render, run_map, to_csv};
use teleop_certify::{Gains, Problem};
use teleop_common::config::{ProtocolKind, Scenario};

fn scenario() -> Scenario {
    let mut s = Scenario::builtin("free-motion").expect("built-in scenario");
    s.duration = 2.0;
    s
}

fn rr_problem(s: &Scenario) -> Problem {
    let n = s.n_slaves();
    let gains = Gains::new(
        (0..n).map(|i| s.kp(i)).collect(),
        (0..n).map(|i| s.kd(i)).collect(),
    )
    .expect("gains");
    Problem::builder(ProtocolKind::Rr, gains)
        .build()
        .expect("problem")
}

#[test]
fn grid_snaps_sampling_to_the_step() {
    let g = Grid::new(1.0, 3, 0.4, 3, 0.001).expect("grid");
    assert_eq!(g.sampling, vec![0.333, 0.667, 1.0]);
    assert_eq!(g.mad, vec![0.0, 0.2, 0.4]);
    // MAD too: 0.1/3 s is no whole number of 1 ms steps.
    let g = Grid::new(1.0, 1, 0.1, 4, 0.001).expect("grid");
    assert_eq!(g.mad, vec![0.0, 0.033, 0.067, 0.1]);
    assert!(matches!(
        Grid::new(-1.0, 3, 0.4, 3, 0.001),
        Err(MapError::Grid(_))
    ));
    assert!(matches!(
        Grid::new(1.0, 0, 0.4, 3, 0.001),
        Err(MapError::Grid(_))
    ));
}

#[test]
fn tiny_map_marks_cells_and_writes_files() {
    let s = scenario();
    assert_eq!(s.protocol, ProtocolKind::Rr);
    let p = rr_problem(&s);
    // h = 0.45, 0.9 and MAD = 0, 0.3: every cell at least 0.025 s from the boundary.
    let grid = Grid::new(0.9, 2, 0.3, 2, s.dt).expect("grid");
    let calls = std::sync::atomic::AtomicUsize::new(0);
    let r = run_map(&s, &p, &grid, CellDelay::Max, 2, 5, &|_| {
        calls.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    })
    .expect("map");
    assert_eq!(r.cells.len(), 4);
    assert_eq!(calls.into_inner(), 4);
    for c in &r.cells {
        // Free-motion has K^p = K^d = 20 I and N = 3: the closed form decides.
        let sup = round_robin_mati_sup(3, 20.0, 20.0, c.mad).unwrap_or(0.0);
        let expected = if c.sampling < sup {
            "feasible"
        } else {
            "infeasible"
        };
        assert_eq!(c.verdict, expected, "h = {}, MAD = {}", c.sampling, c.mad);
    }
    assert_eq!(
        r.boundary.len(),
        5,
        "0, 0.075, …, 0.3 already contain the grid MADs 0 and 0.3"
    );
    let csv = to_csv(&r);
    assert_eq!(csv.lines().count(), 5, "{csv}");
    assert!(csv.starts_with("sampling,mad,certified,verdict"));

    let dir = std::env::temp_dir().join(format!("teleop-certify-map-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let (svg, png) = (dir.join("map.svg"), dir.join("map.png"));
    render(&r, &svg, &png).expect("render");
    let text = std::fs::read_to_string(&svg).expect("svg");
    assert!(text.contains("<svg"));
    let bytes = std::fs::read(&png).expect("png");
    assert_eq!(&bytes[1..4], b"PNG");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn protocol_must_match() {
    let mut s = scenario();
    s.protocol = ProtocolKind::Tod;
    let p = rr_problem(&s);
    let grid = Grid::new(0.2, 1, 0.0, 1, s.dt).expect("grid");
    let e = run_map(&s, &p, &grid, CellDelay::Max, 1, 2, &|_| {}).expect_err("mismatch");
    assert_eq!(e, MapError::ProtocolMismatch);
}

/// The certified region lies inside the simulated-stable one for K^d up to 100 at
/// dt = 1 ms: a cell certified (theorem and sampled inner loop) converges in the
/// simulator, and every cell with K^d·dt ≥ 2·λ_min(M) is marked
/// "inner-loop-unstable" rather than certified (the theorem alone certifies it).
#[test]
fn certified_region_is_inside_the_simulated_stable_one_up_to_kd_100() {
    use teleop_certify::map::SimOutcome;
    use teleop_common::config::Gain;
    for kd in [20.0, 35.0, 40.0, 60.0, 100.0] {
        let mut s = scenario();
        s.duration = 8.0;
        for c in &mut s.slaves {
            c.kd = Gain::Scalar(kd);
        }
        let p = rr_problem(&s);
        let grid = Grid::new(0.2, 2, 0.1, 2, s.dt).expect("grid");
        let r = run_map(&s, &p, &grid, CellDelay::Max, 2, 2, &|_| {}).expect("map");
        for c in &r.cells {
            if c.verdict == "feasible" {
                assert!(
                    matches!(c.sim, SimOutcome::Converged { .. }),
                    "K^d = {kd}, h = {}, MAD = {}: certified but {:?}",
                    c.sampling,
                    c.mad,
                    c.sim
                );
            }
            if kd >= 40.0 {
                assert_ne!(c.verdict, "feasible", "K^d = {kd} certified");
                assert!(
                    matches!(c.sim, SimOutcome::Diverged { .. }),
                    "K^d = {kd}: {:?}",
                    c.sim
                );
            }
        }
        if kd <= 35.0 {
            assert!(
                r.cells.iter().any(|c| c.verdict == "feasible"),
                "K^d = {kd}"
            );
        }
    }
}
