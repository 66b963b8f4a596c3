//! What a real-time run records of its own timing, beyond `grants.csv` and the
//! receivers' `<role>.deliveries.csv`, so that `teleop replay` can drive the model
//! through exactly the decisions the run took:
//!
//! - `samples.csv` (the scheduler): per sampling instant k, which instant's sample
//!   of the master and of the granted slave the deliveries of k carried (−1: none
//!   yet; in real time a sample can be missing, and the scheduler then sends the
//!   latest it has) and their values: `k, master_k, slave_k, qm_1..qm_n, qs_1..qs_n`
//!   (`qs` NaN when no slave was granted).
//! - `<role>.held.csv` (each robot process): every catch-up after a late wake-up,
//!   `from_step, steps`: the steps integrated with the torque held, without a
//!   control tick and without taking a delivery.
//!
//! - `<role>.start.json` (each robot process of a real-time run, before its loop):
//!   its role, incarnation, first step and pid, so that a process killed before
//!   its trace's first block still tells where it began.
//!
//! The two CSV files are written off the loop by a [`crate::trace::RowSink`] that hands over
//! every row at once (they are rare), so a killed process loses none its trace
//! already shows. Values go through `f64`; step and instant numbers are integers
//! below 2^53, exact.

/// The header of `samples.csv` for `dof` joints.
pub fn samples_header(dof: usize) -> Vec<String> {
    let mut h: Vec<String> = ["k", "master_k", "slave_k"].map(String::from).into();
    h.extend((1..=dof).map(|j| format!("qm_{j}")));
    h.extend((1..=dof).map(|j| format!("qs_{j}")));
    h
}

/// `<role>.start.json`.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct StartRecord {
    /// `master` or `slave<i>`.
    pub role: String,
    /// Joins before this process (0: from the start).
    pub incarnation: u32,
    /// The first step it ran.
    pub first_step: i64,
    /// Its pid.
    pub pid: u32,
}

/// The header of `<role>.held.csv`.
pub const HELD_HEADER: [&str; 2] = ["from_step", "steps"];

/// The header of `<role>.held.csv` as [`crate::trace::RowSink::create`] takes it.
pub fn held_header() -> Vec<String> {
    HELD_HEADER.map(String::from).into()
}

/// One line of `samples.csv`.
#[derive(Debug, Clone, PartialEq)]
pub struct SampleRecord {
    /// The sampling instant.
    pub k: u64,
    /// The instant of the master's sample its deliveries to the slaves carried.
    pub master_k: Option<u64>,
    /// The instant of the granted slave's sample its delivery to the master carried.
    pub slave_k: Option<u64>,
    /// q_m as sent.
    pub qm: Vec<f64>,
    /// The granted slave's q as sent (`None` when no slave was granted).
    pub qs: Option<Vec<f64>>,
}

impl SampleRecord {
    /// The record of a row of `samples.csv` with `dof` joints; `None` if the row is
    /// not one.
    pub fn of_row(row: &[f64], dof: usize) -> Option<Self> {
        if row.len() != 3 + 2 * dof || row[0] < 0.0 || row[0].fract() != 0.0 {
            return None;
        }
        let instant = |v: f64| (v >= 0.0).then_some(v as u64);
        let qs = &row[3 + dof..];
        Some(SampleRecord {
            k: row[0] as u64,
            master_k: instant(row[1]),
            slave_k: instant(row[2]),
            qm: row[3..3 + dof].to_vec(),
            qs: (!qs.iter().all(|v| v.is_nan())).then(|| qs.to_vec()),
        })
    }
}

/// One catch-up of `<role>.held.csv`: `steps` steps from `from_step` on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HeldSpan {
    /// The first step run with the torque held.
    pub from_step: i64,
    /// How many.
    pub steps: i64,
}

impl HeldSpan {
    /// Whether step `j` is in the span.
    pub fn contains(&self, j: i64) -> bool {
        (self.from_step..self.from_step + self.steps).contains(&j)
    }

    /// The span of `spans` (in order of step, as a process writes them) that holds
    /// step `j`, by bisection: a long run has thousands.
    pub fn at(spans: &[HeldSpan], j: i64) -> Option<&HeldSpan> {
        let i = spans.partition_point(|h| h.from_step + h.steps <= j);
        spans.get(i).filter(|h| h.contains(j))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A row of samples.csv reads back: none granted is NaN, none yet is −1.
    #[test]
    fn sample_rows_read_back() {
        let h = samples_header(2);
        assert_eq!(
            h,
            ["k", "master_k", "slave_k", "qm_1", "qm_2", "qs_1", "qs_2"]
        );
        let r = SampleRecord::of_row(&[4.0, 3.0, -1.0, 0.5, 0.25, f64::NAN, f64::NAN], 2)
            .expect("a row");
        assert_eq!((r.k, r.master_k, r.slave_k), (4, Some(3), None));
        assert_eq!((r.qm, r.qs), (vec![0.5, 0.25], None));
        assert!(SampleRecord::of_row(&[1.0, 0.0], 2).is_none());
        assert!(
            HeldSpan {
                from_step: 5,
                steps: 2
            }
            .contains(6)
        );
        assert!(
            !HeldSpan {
                from_step: 5,
                steps: 2
            }
            .contains(7)
        );
        let spans =
            [(5, 2), (10, 1), (20, 5)].map(|(from_step, steps)| HeldSpan { from_step, steps });
        let found: Vec<i64> = (0..30)
            .filter(|j| HeldSpan::at(&spans, *j).is_some())
            .collect();
        assert_eq!(found, [5, 6, 10, 20, 21, 22, 23, 24]);
    }
}
