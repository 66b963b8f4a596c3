//! Certificates checked against the paper's matrices, rebuilt here from the printed
//! formulas independently of the crate's assembly code.

mod common;
use common::{mixed_gains as gains, spd};

use nalgebra::DMatrix;
use teleop_certify::{Certificate, Gains, Problem, ProtocolKind, TodReading, Verdict};

/// A block matrix from n×n blocks, `blocks[r][c]`, None = 0.
fn assemble(blocks: &[Vec<Option<DMatrix<f64>>>], n: usize) -> DMatrix<f64> {
    let m = blocks.len();
    let mut out = DMatrix::zeros(m * n, m * n);
    for (r, row) in blocks.iter().enumerate() {
        for (c, b) in row.iter().enumerate() {
            if let Some(b) = b {
                out.view_mut((r * n, c * n), (n, n)).copy_from(b);
            }
        }
    }
    out
}

fn max_eig(m: &DMatrix<f64>) -> f64 {
    let sym = (m + m.transpose()) * 0.5;
    sym.symmetric_eigen().eigenvalues.max()
}

fn min_eig(m: &DMatrix<f64>) -> f64 {
    m.clone().symmetric_eigen().eigenvalues.min()
}

/// Π_i of `eq:LMI_RR`, as printed, with the given h_M, h_S.
fn pi(g: &Gains, c: &Certificate, i: usize, h_m: f64, h_s: f64) -> Vec<Vec<Option<DMatrix<f64>>>> {
    let (kp, kd) = (g.proportional(i), g.damping(i));
    let (rm, rs) = (&c.r_m, &c.r_s[i]);
    let z = None;
    vec![
        vec![Some(kd * -2.0 + rm * h_m), z.clone(), z.clone(), Some(-kp)],
        vec![z.clone(), Some(kd * -2.0 + rs * h_s), Some(-kp), z.clone()],
        vec![z.clone(), Some(-kp), Some(rm * (-1.0 / h_m)), z.clone()],
        vec![Some(-kp), z.clone(), z.clone(), Some(rs * (-1.0 / h_s))],
    ]
}

fn certificate(v: Verdict) -> Certificate {
    match v {
        Verdict::Feasible(c) => c,
        other => panic!("expected a certificate, got {other:?}"),
    }
}

#[test]
fn round_robin_certificate_satisfies_the_printed_lmi() {
    let g = gains();
    let p = Problem::builder(ProtocolKind::Rr, g.clone())
        .build()
        .expect("problem");
    let (mati, mad) = (0.05, 0.05);
    let c = certificate(p.certify(mati, mad).expect("solve"));
    let (h_m, h_s) = (mati + mad, 3.0 * mati + mad);
    assert!(min_eig(&c.r_m) > 0.0);
    assert_eq!(c.r_s.len(), 3);
    assert!(c.g.is_empty() && c.q.is_empty() && c.u.is_empty());
    for i in 0..3 {
        assert!(min_eig(&c.r_s[i]) > 0.0);
        let m = assemble(&pi(&g, &c, i, h_m, h_s), 2);
        let top = max_eig(&m);
        assert!(top < 0.0, "Π_{} has eigenvalue {top}", i + 1);
        assert!(
            -top >= c.slack * (1.0 - 1e-6),
            "reported slack {} > {}",
            c.slack,
            -top
        );
    }
}

fn check_tod(reading: TodReading, weights: Option<Vec<DMatrix<f64>>>) {
    let g = gains();
    let mut builder = Problem::builder(ProtocolKind::Tod, g.clone()).tod_reading(reading);
    if let Some(w) = &weights {
        builder = builder.tod_weights(w.clone());
    }
    let p = builder.build().expect("problem");
    let (mati, mad) = (0.04, 0.03);
    let h = mati + mad;
    let c = certificate(p.certify(mati, mad).expect("solve"));
    let n_slaves = 3;
    for list in [&c.r_s, &c.g, &c.q, &c.u] {
        assert_eq!(list.len(), n_slaves);
        assert!(list.iter().all(|m| min_eig(m) > 0.0));
    }
    if let Some(w) = &weights {
        // Q_i = c·W_i with one common c > 0.
        let c0 = c.q[0][(0, 0)] / w[0][(0, 0)];
        assert!(c0 > 0.0);
        for (q, w) in c.q.iter().zip(w) {
            assert!(
                (q - w * c0).amax() <= 1e-9 * q.amax(),
                "{q} is not {c0}·{w}"
            );
        }
    }
    for i in 0..n_slaves {
        // Ω_i of `eq:Omega_TOD`.
        let (q, u, gi) = (&c.q[i], &c.u[i], &c.g[i]);
        let omega = assemble(
            &[
                vec![
                    Some(q * (-1.0 / (n_slaves as f64 - 1.0)) + u),
                    Some(q.clone()),
                ],
                vec![Some(q.clone()), Some(-gi + q)],
            ],
            2,
        );
        assert!(max_eig(&omega) < 0.0, "Ω_{}", i + 1);
        // Σ_i of `eq:LMI_TOD` for every scheduled slave the reading requires.
        let stars: Vec<usize> = match reading {
            TodReading::Paper => vec![i],
            TodReading::AnyScheduled => (0..n_slaves).collect(),
        };
        for star in stars {
            let others: Vec<usize> = (0..n_slaves).filter(|&j| j != star).collect();
            let mut blocks = pi(&g, &c, i, h, h);
            blocks[1][1] = blocks[1][1].take().map(|b| b + gi * h);
            let size = 4 + others.len();
            for row in &mut blocks {
                row.resize(size, None);
            }
            for (t, &j) in others.iter().enumerate() {
                let mut row = vec![None; size];
                row[0] = Some(g.proportional(j).clone());
                row[4 + t] = Some(&c.u[j] * (-1.0 / h));
                blocks[0][4 + t] = Some(g.proportional(j).clone());
                blocks.push(row);
            }
            let sigma = assemble(&blocks, 2);
            let top = max_eig(&sigma);
            assert!(
                top < 0.0,
                "Σ_{} (i*={}) has eigenvalue {top}",
                i + 1,
                star + 1
            );
        }
    }
}

#[test]
fn tod_certificate_satisfies_the_printed_lmis_paper_reading() {
    check_tod(TodReading::Paper, None);
}

#[test]
fn tod_certificate_satisfies_the_printed_lmis_any_scheduled_reading() {
    check_tod(TodReading::AnyScheduled, None);
}

#[test]
fn tod_certificate_with_fixed_weight_shapes() {
    let w = vec![spd(1.0, 0.1, 2.0), spd(3.0, 0.0, 3.0), spd(2.0, -0.5, 1.0)];
    check_tod(TodReading::Paper, Some(w));
}

/// With gains k·I the solver works on the scalar problem; the certificate it returns
/// must still be n×n and satisfy the n×n LMIs.
#[test]
fn reduced_scalar_problem_gives_full_size_certificate() {
    let g = Gains::scalar(2, 3, &[20.0], &[20.0]).expect("gains");
    let p = Problem::builder(ProtocolKind::Rr, g.clone())
        .build()
        .expect("problem");
    let c = certificate(p.certify(0.3, 0.1).expect("solve"));
    assert_eq!(c.r_m.shape(), (3, 3));
    for i in 0..2 {
        let m = assemble(&pi(&g, &c, i, 0.4, 0.7), 3);
        assert!(max_eig(&m) < 0.0);
    }
}
