//! The SDP's bounds against the hand-derived closed forms of `teleop_certify::closed_form`
//! (derivations in that module's documentation).

use nalgebra::{DMatrix, Matrix2};
use teleop_certify::closed_form::{
    round_robin_mati_sup, round_robin_mati_sup_common_damping, tod_h_m_sup, tod_mati_sup,
};
use teleop_certify::{Gains, Problem, ProtocolKind, TodReading};

/// The bisection stops within 1e-5 s and the strictness margin (1e-6 of the gain scale)
/// costs well under that; 2.5e-5 leaves room for both without hiding a real error
/// (the smallest feature of the paper's tables is 1e-4).
const CLOSE: f64 = 2.5e-5;

fn problem(protocol: ProtocolKind, gains: Gains, reading: TodReading) -> Problem {
    Problem::builder(protocol, gains)
        .tod_reading(reading)
        .build()
        .expect("valid problem")
}

/// `found` is a certified value below the supremum `sup` and within CLOSE of it; a
/// supremum too small to resolve (< CLOSE) may come back as `None`.
fn check(what: &str, found: Option<f64>, sup: Option<f64>) {
    match (found, sup) {
        (Some(f), Some(s)) => {
            assert!(
                f <= s + 1e-9,
                "{what}: SDP certified {f} above the supremum {s}"
            );
            assert!(
                s - f <= CLOSE,
                "{what}: SDP {f} is {} below the supremum {s}",
                s - f
            );
        }
        (None, None) => {}
        (None, Some(s)) => assert!(s < CLOSE, "{what}: SDP certified nothing, supremum {s}"),
        (Some(f), None) => panic!("{what}: SDP certified {f} where nothing is certifiable"),
    }
}

#[test]
fn round_robin_scalar_gains_match_closed_form_over_a_grid() {
    for slaves in [1, 2, 3, 5] {
        for (kp, kd) in [(20.0, 20.0), (10.0, 30.0), (40.0, 8.0), (1.0, 2.5)] {
            let gains = Gains::scalar(slaves, 2, &[kp], &[kd]).expect("gains");
            let p = problem(ProtocolKind::Rr, gains, TodReading::Paper);
            // 0.2 = k_d / k_p for (40, 8): exactly on the edge of certifiability.
            for mad in [0.0, 0.15, 0.2, 0.4] {
                let b = p.max_mati(mad).expect("bisection");
                let what = format!("RR N={slaves} kp={kp} kd={kd} MAD={mad}");
                check(&what, b.mati_max, round_robin_mati_sup(slaves, kp, kd, mad));
                if let Some(m) = b.mati_max {
                    assert_eq!(b.h_m, Some(m + mad), "{what}");
                    assert_eq!(b.h_s, Some(slaves as f64 * m + mad), "{what}");
                }
            }
        }
    }
}

#[test]
fn round_robin_different_proportional_gains_common_damping() {
    for kps in [
        vec![10.0, 20.0, 30.0],
        vec![5.0, 40.0],
        vec![25.0, 25.0, 5.0, 15.0],
    ] {
        let gains = Gains::scalar(kps.len(), 1, &kps, &[20.0]).expect("gains");
        let p = problem(ProtocolKind::Rr, gains, TodReading::Paper);
        for mad in [0.0, 0.2] {
            let b = p.max_mati(mad).expect("bisection");
            check(
                &format!("RR kp={kps:?} MAD={mad}"),
                b.mati_max,
                round_robin_mati_sup_common_damping(&kps, 20.0, mad),
            );
        }
    }
}

/// K = U diag(k_1, k_2) Uᵀ with a rotation U: the LMIs are congruent to two decoupled
/// scalar problems, so the bound is the smaller of the two closed forms. This runs the
/// dense (non-reduced) path with off-diagonal entries.
#[test]
fn round_robin_rotated_diagonal_matrix_gains() {
    let (c, s) = (0.6_f64, 0.8_f64);
    let u = Matrix2::new(c, -s, s, c);
    let full = |a: f64, b: f64| {
        let m = u * Matrix2::new(a, 0.0, 0.0, b) * u.transpose();
        DMatrix::from_fn(2, 2, |r, k| m[(r, k)])
    };
    let slaves = 2;
    let (kp, kd) = ([20.0, 8.0], [12.0, 20.0]);
    let gains = Gains::new(
        vec![full(kp[0], kp[1]); slaves],
        vec![full(kd[0], kd[1]); slaves],
    )
    .expect("gains");
    let p = problem(ProtocolKind::Rr, gains, TodReading::Paper);
    for mad in [0.0, 0.1] {
        let sup = (0..2)
            .filter_map(|j| round_robin_mati_sup(slaves, kp[j], kd[j], mad))
            .fold(None, |m: Option<f64>, v| Some(m.map_or(v, |m| m.min(v))));
        let b = p.max_mati(mad).expect("bisection");
        check(&format!("RR rotated MAD={mad}"), b.mati_max, sup);
    }
}

#[test]
fn round_robin_max_mad_matches_closed_form() {
    let (slaves, kp, kd) = (3, 20.0, 20.0);
    let gains = Gains::scalar(slaves, 2, &[kp], &[kd]).expect("gains");
    let p = problem(ProtocolKind::Rr, gains, TodReading::Paper);
    for mati in [0.05, 0.2, 0.45] {
        // h_M + h_S = (N + 1)·MATI + 2·MAD < 2 k_d / k_p.
        let sup = (2.0 * kd / kp - (slaves as f64 + 1.0) * mati) / 2.0;
        let b = p.max_mad(mati).expect("bisection");
        check(&format!("RR max MAD at MATI={mati}"), b.mad_max, Some(sup));
    }
    let b = p.max_mad(0.6).expect("bisection");
    assert_eq!(
        b.mad_max, None,
        "(N+1)·0.6 > 2: not even MAD = 0 is certifiable"
    );
}

#[test]
fn tod_equal_scalar_gains_match_closed_form_in_both_readings() {
    // The any-scheduled reading has N² LMIs; N = 4 and the second gain pair run in the
    // paper's reading only, to keep the suite fast.
    type Case<'a> = (TodReading, &'a [usize], &'a [(f64, f64)]);
    let cases: [Case; 2] = [
        (TodReading::Paper, &[2, 3, 4], &[(20.0, 20.0), (10.0, 30.0)]),
        (TodReading::AnyScheduled, &[2, 3], &[(10.0, 30.0)]),
    ];
    for (reading, counts, pairs) in cases {
        for &slaves in counts {
            for &(kp, kd) in pairs {
                let gains = Gains::scalar(slaves, 2, &[kp], &[kd]).expect("gains");
                let p = problem(ProtocolKind::Tod, gains, reading);
                for mad in [0.0, 0.1] {
                    let b = p.max_mati(mad).expect("bisection");
                    let what = format!("TOD {reading:?} N={slaves} kp={kp} kd={kd} MAD={mad}");
                    check(&what, b.mati_max, tod_mati_sup(slaves, kp, kd, mad));
                    assert_eq!(b.h_s, None, "{what}: TOD has no h_S");
                }
                let hm = tod_h_m_sup(slaves, kp, kd);
                let b = p.max_mad(hm / 2.0).expect("bisection");
                check(
                    &format!("TOD {reading:?} N={slaves} max MAD"),
                    b.mad_max,
                    Some(hm / 2.0),
                );
            }
        }
    }
}

#[test]
fn closed_forms_reproduce_the_papers_homogeneous_numbers() {
    // Independent of the solver: the hand derivation against Table I/II as printed.
    assert!((round_robin_mati_sup(2, 20.0, 20.0, 0.0).unwrap_or(0.0) - 0.6666).abs() < 1e-4);
    assert!((round_robin_mati_sup(3, 20.0, 20.0, 0.5).unwrap_or(0.0) - 0.25).abs() < 1e-12);
    assert!((tod_h_m_sup(2, 20.0, 20.0) - 0.4531).abs() < 1e-4);
    assert!((tod_h_m_sup(3, 20.0, 20.0) - 0.2411).abs() < 1e-4);
    assert_eq!(tod_mati_sup(2, 20.0, 20.0, 0.5), None);
}

/// With equal gains the optimal Q_i are equal multiples of I (module documentation), so
/// fixing the weights to I loses nothing; a lopsided shape can only lose.
#[test]
fn tod_fixed_identity_weights_reach_the_closed_form() {
    let (slaves, kp, kd) = (3, 20.0, 20.0);
    let gains = Gains::scalar(slaves, 2, &[kp], &[kd]).expect("gains");
    let fixed = |w: Vec<DMatrix<f64>>| {
        Problem::builder(ProtocolKind::Tod, gains.clone())
            .tod_weights(w)
            .build()
            .expect("problem")
            .max_mati(0.0)
            .expect("bisection")
            .mati_max
    };
    let identity = fixed(vec![DMatrix::identity(2, 2) * 5.0; slaves]);
    check("TOD Q_i = c·I", identity, tod_mati_sup(slaves, kp, kd, 0.0));
    let mut lopsided = vec![DMatrix::identity(2, 2); slaves];
    lopsided[0] = DMatrix::from_row_slice(2, 2, &[1.0, 0.0, 0.0, 1e-3]);
    let l = fixed(lopsided).unwrap_or(0.0);
    assert!(l <= identity.unwrap_or(0.0) + 2e-5, "{l} vs {identity:?}");
}
