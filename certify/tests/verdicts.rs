//! Verdicts, invariances and input errors.

mod common;
use common::{mixed_gains, spd};

use nalgebra::DMatrix;
use teleop_certify::{
    BuildError, CertifyError, GainKind, Gains, GainsError, MaxMadError, MaxMatiError, Problem,
    ProtocolKind, TodReading, Verdict,
};

#[test]
fn large_mad_is_reported_infeasible_by_the_solver() {
    let gains = Gains::scalar(3, 2, &[20.0], &[20.0]).expect("gains");
    for protocol in [ProtocolKind::Rr, ProtocolKind::Tod] {
        let p = Problem::builder(protocol, gains.clone())
            .build()
            .expect("problem");
        // k_d / k_p = 1 s: a 2 s delay breaks even the necessary condition by far.
        let v = p.certify(0.01, 2.0).expect("solve");
        assert!(matches!(v, Verdict::Infeasible(_)), "{protocol}: {v:?}");
        let b = p.max_mati(2.0).expect("bisection");
        assert_eq!(b.mati_max, None, "{protocol}");
        assert!(b.certificate.is_none());
        assert!(
            matches!(b.refusal, Some(Verdict::Infeasible(_))),
            "{protocol}: {:?}",
            b.refusal
        );
    }
}

#[test]
fn small_intervals_are_certified_with_a_checked_certificate() {
    let p = Problem::builder(ProtocolKind::Tod, mixed_gains())
        .build()
        .expect("problem");
    let v = p.certify(0.01, 0.01).expect("solve");
    let c = v.certificate().expect("feasible");
    assert!(c.slack >= 0.5 * c.demanded_margin);
    assert_eq!(c.q.len(), 3);
    assert_eq!(v.name(), "feasible");
    let json = serde_json::to_value(&v).expect("json");
    assert_eq!(json["verdict"], "feasible");
    assert_eq!(json["q"][2].as_array().map(Vec::len), Some(2));
}

fn bound(protocol: ProtocolKind, reading: TodReading, gains: Gains, mad: f64) -> Option<f64> {
    Problem::builder(protocol, gains)
        .tod_reading(reading)
        .build()
        .expect("problem")
        .max_mati(mad)
        .expect("bisection")
        .mati_max
}

#[test]
fn bound_is_invariant_under_permuting_slaves() {
    let all = [
        [0, 1, 2],
        [0, 2, 1],
        [1, 0, 2],
        [1, 2, 0],
        [2, 0, 1],
        [2, 1, 0],
    ];
    // A transposition and a 3-cycle generate every permutation; the TOD cases use only
    // those and scalar (n = 1) gains to keep the suite fast; RR (cheap) runs the full
    // matrices through all six.
    let generators = [[0, 1, 2], [1, 0, 2], [1, 2, 0]];
    let scalar = Gains::scalar(3, 1, &[10.0, 20.0, 30.0], &[20.0, 18.0, 24.0]).expect("gains");
    let cases: [(ProtocolKind, TodReading, Gains, &[[usize; 3]]); 3] = [
        (ProtocolKind::Rr, TodReading::Paper, mixed_gains(), &all),
        (
            ProtocolKind::Tod,
            TodReading::Paper,
            mixed_gains(),
            &generators,
        ),
        (
            ProtocolKind::Tod,
            TodReading::AnyScheduled,
            scalar,
            &generators,
        ),
    ];
    for (protocol, reading, g, perms) in cases {
        let reference = bound(protocol, reading, g.clone(), 0.02).expect("certifiable");
        for perm in &perms[1..] {
            let permuted = g.permuted(perm).expect("permutation");
            let b = bound(protocol, reading, permuted, 0.02).expect("certifiable");
            // Two bisections of the same function stop within one tolerance each.
            assert!(
                (b - reference).abs() <= 2e-5,
                "{protocol} {reading:?} {perm:?}: {b} vs {reference}"
            );
        }
    }
}

#[test]
fn any_scheduled_reading_is_never_less_conservative() {
    let g = Gains::scalar(3, 1, &[10.0, 20.0, 30.0], &[20.0]).expect("gains");
    let paper = bound(ProtocolKind::Tod, TodReading::Paper, g.clone(), 0.0);
    let any = bound(ProtocolKind::Tod, TodReading::AnyScheduled, g, 0.0);
    match (paper, any) {
        (Some(p), Some(a)) => assert!(a <= p + 2e-5, "any-scheduled {a} > paper {p}"),
        (Some(_), None) | (None, None) => {}
        (None, Some(a)) => panic!("any-scheduled certified {a}, the paper's reading nothing"),
    }
}

#[test]
fn gains_errors_name_what_is_wrong() {
    let e = Gains::scalar(3, 2, &[10.0, 20.0], &[20.0]).expect_err("two values for 3 slaves");
    assert_eq!(
        e,
        GainsError::ScalarCount {
            kind: GainKind::Proportional,
            given: 2,
            slaves: 3
        }
    );
    assert!(e.to_string().contains("exactly 3"), "{e}");
    let e = Gains::scalar(2, 2, &[20.0], &[-1.0]).expect_err("negative");
    assert!(matches!(
        e,
        GainsError::NotPositiveDefinite {
            kind: GainKind::Damping,
            slave: 1,
            ..
        }
    ));
    let e = Gains::new(
        vec![spd(1.0, 0.0, 1.0)],
        vec![DMatrix::from_row_slice(2, 2, &[1.0, 0.5, 0.0, 1.0])],
    )
    .expect_err("asymmetric");
    assert!(matches!(e, GainsError::NotSymmetric { .. }), "{e:?}");
    let e = Gains::new(vec![spd(1.0, 0.0, 1.0)], vec![DMatrix::identity(3, 3)]).expect_err("shape");
    assert!(e.to_string().contains("must be 2×2"), "{e}");
    assert_eq!(
        Gains::scalar(0, 2, &[1.0], &[1.0]),
        Err(GainsError::NoSlaves)
    );
}

#[test]
fn builder_and_argument_errors() {
    let one = Gains::scalar(1, 2, &[20.0], &[20.0]).expect("gains");
    let e = Problem::builder(ProtocolKind::Tod, one.clone())
        .build()
        .expect_err("TOD with one slave");
    assert_eq!(e, BuildError::TodNeedsTwoSlaves { slaves: 1 });
    let e = Problem::builder(ProtocolKind::Rr, one.clone())
        .margin(0.0)
        .build()
        .expect_err("zero margin");
    assert_eq!(e, BuildError::Margin(0.0));
    let e = Problem::builder(ProtocolKind::Rr, one.clone())
        .tolerance(f64::NAN)
        .build()
        .expect_err("NaN tolerance");
    assert!(matches!(e, BuildError::Tolerance(t) if t.is_nan()));
    let p = Problem::builder(ProtocolKind::Rr, one)
        .build()
        .expect("RR with one slave");
    assert_eq!(p.certify(0.0, 0.1), Err(CertifyError::Mati(0.0)));
    assert_eq!(p.certify(0.1, -1.0), Err(CertifyError::Mad(-1.0)));
    assert!(matches!(
        p.max_mati(f64::INFINITY),
        Err(MaxMatiError::Mad(_))
    ));
    assert!(matches!(p.max_mad(-0.1), Err(MaxMadError::Mati(_))));
}
