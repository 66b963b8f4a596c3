//! Tables I–IV: the cells where we agree with the paper, to its printed precision, and
//! the cells where we do not, held to the closed forms instead.

use teleop_certify::closed_form::{round_robin_mati_sup_common_damping, tod_h_m_sup};
use teleop_certify::{
    PAPER_PRECISION, ProtocolKind, Quantity, TableCell, TablesOptions, TodReading, paper_tables,
    tolerance,
};

use ProtocolKind::{Rr, Tod};

fn cell(cells: &[TableCell], table: u8, protocol: ProtocolKind, n: usize, mad: f64) -> &TableCell {
    cells
        .iter()
        .find(|c| c.table == table && c.protocol == protocol && c.slaves == n && c.mad == mad)
        .unwrap_or_else(|| panic!("no cell T{table} {protocol} N={n} MAD={mad}"))
}

/// (table, protocol, N, MAD) of every cell whose printed value we reproduce.
const AGREEING: &[(u8, ProtocolKind, usize, f64)] = &[
    (1, Rr, 2, 0.0),
    (1, Rr, 2, 0.2),
    (1, Rr, 2, 0.5),
    (1, Rr, 3, 0.0),
    (1, Rr, 3, 0.2),
    (1, Rr, 3, 0.5),
    (1, Tod, 2, 0.0),
    (1, Tod, 2, 0.5),
    (1, Tod, 3, 0.0),
    (1, Tod, 3, 0.2),
    (1, Tod, 3, 0.5),
    (2, Rr, 2, 0.0),
    (2, Rr, 2, 0.2),
    (2, Rr, 3, 0.0),
    (2, Rr, 3, 0.2),
    (2, Rr, 3, 0.5),
    (2, Tod, 2, 0.0),
    (2, Tod, 2, 0.2),
    (2, Tod, 2, 0.5),
    (2, Tod, 3, 0.0),
    (2, Tod, 3, 0.2),
    (2, Tod, 3, 0.5),
    (3, Rr, 3, 0.0),
    (3, Rr, 3, 0.2),
    (3, Tod, 3, 0.0),
    (3, Tod, 3, 0.2),
    (3, Tod, 3, 0.5),
    (4, Rr, 3, 0.0),
    (4, Rr, 3, 0.2),
    (4, Tod, 3, 0.0),
    (4, Tod, 3, 0.2),
    (4, Tod, 3, 0.5),
];

#[test]
fn tables_agree_with_the_paper_where_the_paper_is_right() {
    let t = paper_tables(&TablesOptions::default()).expect("tables");
    assert_eq!(t.cells.len(), 36);
    for &(table, protocol, n, mad) in AGREEING {
        let c = cell(&t.cells, table, protocol, n, mad);
        match (c.ours, c.paper) {
            (Some(o), Some(p)) => assert!(
                (o - p).abs() <= tolerance(c.quantity, n) + 1e-12,
                "T{table} {protocol} N={n} MAD={mad}: ours {o}, paper {p}"
            ),
            (None, None) => {}
            other => panic!("T{table} {protocol} N={n} MAD={mad}: {other:?}"),
        }
        assert!(c.agrees);
    }

    // Table II's h_S = 1.3332 is the paper's 2 × 0.6666 (its truncated 2/3): ours is
    // 4/3, within N times the paper's precision, and agrees.
    let c = cell(&t.cells, 2, Rr, 2, 0.0);
    assert_eq!(c.quantity, Quantity::HS);
    assert!(c.agrees && (c.ours.expect("certified") - 4.0 / 3.0).abs() < 1e-4);
    assert!((c.ours.expect("certified") - 1.3332).abs() > PAPER_PRECISION);

    // The other four cells, each against the hand-derived supremum, not the paper.
    let rr = |kps: &[f64], mad: f64| round_robin_mati_sup_common_damping(kps, 20.0, mad);
    let near = |found: Option<f64>, sup: f64| {
        let f = found.expect("certifiable");
        assert!(f <= sup + 1e-9 && sup - f <= 1e-4, "{f} vs {sup}");
    };
    let c = cell(&t.cells, 1, Tod, 2, 0.2);
    near(c.ours, tod_h_m_sup(2, 20.0, 20.0) - 0.2); // paper 0.2431
    assert!(!c.agrees);
    let c = cell(&t.cells, 2, Rr, 2, 0.5);
    near(c.ours, 2.0 * rr(&[20.0, 20.0], 0.5).expect("sup") + 0.5); // paper 1.6666
    let c = cell(&t.cells, 3, Rr, 3, 0.5);
    near(c.ours, rr(&[10.0, 20.0, 30.0], 0.5).expect("sup")); // paper 0.1
    let c = cell(&t.cells, 4, Rr, 3, 0.5);
    near(
        c.ours,
        3.0 * rr(&[10.0, 20.0, 30.0], 0.5).expect("sup") + 0.5,
    ); // paper 0.8
    assert_eq!(t.disagreements().count(), 36 - AGREEING.len());
}

#[test]
fn any_scheduled_reading_changes_only_heterogeneous_tod_cells() {
    let paper = paper_tables(&TablesOptions::default()).expect("tables");
    let any = paper_tables(&TablesOptions {
        reading: TodReading::AnyScheduled,
        ..TablesOptions::default()
    })
    .expect("tables");
    for (a, b) in paper.cells.iter().zip(&any.cells) {
        assert_eq!(
            (a.table, a.protocol, a.slaves, a.mad),
            (b.table, b.protocol, b.slaves, b.mad)
        );
        let heterogeneous_tod = a.table >= 3 && a.protocol == Tod;
        match (a.ours, b.ours) {
            (Some(x), Some(y)) if heterogeneous_tod => assert!(y <= x + 2e-5),
            (Some(x), Some(y)) => assert!((x - y).abs() <= 2e-5, "{a:?} vs {b:?}"),
            (None, None) | (Some(_), None) if heterogeneous_tod => {}
            (None, None) => {}
            other => panic!("{a:?} vs {b:?}: {other:?}"),
        }
    }
}
