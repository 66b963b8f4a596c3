//! `<role>.deliveries.csv`: what a robot process of a real-time run received and
//! when each delivery took effect, and `deliveries.csv`, `teleop merge`'s join of
//! them with the receiver named on every line.
//!
//! In real time the scheduler sends a sampling instant's deliveries right after its
//! grant, ahead of t_k, and every receiver applies each one at its first step at or
//! after t_k (the paper's t_k = s_k + T_k, `eq:update_qsi`), so a network latency
//! below T_k is absorbed and the loop sees the model's delay. A delivery received
//! after t_k, or one the loop could only apply later (its steps ran late, with the
//! torque held), is *late*: applied at the next step it can, counted, and its
//! effective delay recorded. The scheduler cannot see any of this from its side,
//! and with the `network` delay model (T_k = 0) the effective delay is the network's
//! own: so the receivers record it, one line per delivery.
//!
//! Columns (integer nanoseconds after the session epoch, on the scheduler's clock):
//! `k`, `s_k_ns`, `t_k_ns` (the intended arrival), `received_ns` (taken off the
//! transport), `applied_ns` (the start of the step it took effect at), `late` (1 when
//! applied at a step after the first at or after t_k). The writer is the robot's
//! off-loop [`crate::trace::RowSink`], so the values go through `f64`: exact for
//! integers below 2^53 ns (104 days).

use crate::grants::GrantFieldError;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet};

/// The header of `<role>.deliveries.csv`.
pub const DELIVERIES_HEADER: [&str; 6] =
    ["k", "s_k_ns", "t_k_ns", "received_ns", "applied_ns", "late"];

/// [`DELIVERIES_HEADER`] as one line.
pub const DELIVERIES_HEADER_LINE: &str = "k,s_k_ns,t_k_ns,received_ns,applied_ns,late";

/// The header of the merged `deliveries.csv`: the receiver's file stem after `k`,
/// and the effective delay applied − s_k.
pub const MERGED_DELIVERIES_HEADER: &str =
    "k,receiver,s_k_ns,t_k_ns,received_ns,applied_ns,delay_ns,late";

/// The header as [`crate::trace::RowSink::create`] takes it.
pub fn header() -> Vec<String> {
    DELIVERIES_HEADER.iter().map(|s| s.to_string()).collect()
}

/// One line of `<role>.deliveries.csv`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DeliveryRecord {
    /// Sampling index k.
    pub k: u64,
    /// s_k (ns).
    pub s_k_ns: i64,
    /// t_k, the intended arrival (ns).
    pub t_k_ns: i64,
    /// When the receiver took it off the transport (ns).
    pub received_ns: i64,
    /// The start of the step it took effect at (ns).
    pub applied_ns: i64,
    /// Applied at a step after the first at or after t_k.
    pub late: bool,
}

impl DeliveryRecord {
    /// The row as the robot hands it to its writer.
    pub fn row(&self) -> [f64; 6] {
        [
            self.k as f64,
            self.s_k_ns as f64,
            self.t_k_ns as f64,
            self.received_ns as f64,
            self.applied_ns as f64,
            if self.late { 1.0 } else { 0.0 },
        ]
    }

    /// The delay the receiver's loop saw: applied − s_k (ns).
    pub fn effective_delay_ns(&self) -> i64 {
        self.applied_ns - self.s_k_ns
    }

    /// Parses one line (without its end of line).
    pub fn parse(line: &str) -> Result<Self, GrantFieldError> {
        let f: Vec<&str> = line.split(',').collect();
        if f.len() != DELIVERIES_HEADER.len() {
            return Err(GrantFieldError {
                field: "line",
                message: format!(
                    "{} fields, expected {} ({})",
                    f.len(),
                    DELIVERIES_HEADER.len(),
                    DELIVERIES_HEADER.join(",")
                ),
            });
        }
        let int = |i: usize| -> Result<i64, GrantFieldError> {
            let v = f[i].parse::<i64>().map_err(|_| GrantFieldError {
                field: DELIVERIES_HEADER[i],
                message: format!(
                    "{} = `{}` is not an integer number of nanoseconds",
                    DELIVERIES_HEADER[i], f[i]
                ),
            })?;
            Ok(v)
        };
        let k = int(0)?;
        let late = int(5)?;
        if k < 0 || !(0..=1).contains(&late) {
            return Err(GrantFieldError {
                field: if k < 0 { "k" } else { "late" },
                message: format!("k = {k}, late = {late} (allowed: k ≥ 0, late 0 or 1)"),
            });
        }
        Ok(DeliveryRecord {
            k: k as u64,
            s_k_ns: int(1)?,
            t_k_ns: int(2)?,
            received_ns: int(3)?,
            applied_ns: int(4)?,
            late: late == 1,
        })
    }
}

/// What one receiver's deliveries say, in `summary.json`'s `deliveries`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ReceiverDeliveries {
    /// Deliveries applied.
    pub count: usize,
    /// Of those, late.
    pub late: usize,
    /// The largest effective delay applied − s_k (s).
    pub max_effective_delay: f64,
    /// Deliveries whose effective delay exceeded MAD.
    pub over_mad: usize,
}

/// `summary.json`'s `deliveries` of a real-time run: per receiver process (file
/// stem), and whether any effective delay left the certificate's bound MAD.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct DeliveriesReport {
    /// Per receiver process.
    pub receivers: BTreeMap<String, ReceiverDeliveries>,
    /// Whether some receiver applied a delivery more than MAD after its s_k: the
    /// deliveries' part of the verdict only (their `delay-past-mad`). Whether the
    /// run as a whole stayed inside the certificate is `faults.outside_certified`,
    /// true whenever `certificate_assumptions` lists anything
    /// ([`crate::assumptions`]).
    pub outside_certified: bool,
    /// The sampling instants k some receiver applied more than MAD after s_k (not
    /// written: `certificate_assumptions` counts them once per instant, whatever
    /// the number of receivers).
    #[serde(skip)]
    pub over_mad_k: BTreeSet<u64>,
}

impl DeliveriesReport {
    /// Adds the deliveries of receiver `stem`, against the bound `mad_ns`.
    pub fn add(&mut self, stem: &str, records: &[DeliveryRecord], mad_ns: i64) {
        let r = self.receivers.entry(stem.to_string()).or_default();
        for d in records {
            let delay = d.effective_delay_ns();
            r.count += 1;
            r.late += usize::from(d.late);
            r.max_effective_delay = r
                .max_effective_delay
                .max(teleop_common::time::ns_to_secs(delay));
            if delay > mad_ns {
                r.over_mad += 1;
                self.outside_certified = true;
                self.over_mad_k.insert(d.k);
            }
        }
    }

    /// The largest effective delay over every receiver (s), if any delivery was.
    pub fn max_effective_delay(&self) -> Option<f64> {
        self.receivers
            .values()
            .filter(|r| r.count > 0)
            .map(|r| r.max_effective_delay)
            .reduce(f64::max)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The header's two spellings agree.
    #[test]
    fn header_line_is_the_header() {
        assert_eq!(DELIVERIES_HEADER.join(","), DELIVERIES_HEADER_LINE);
    }

    /// A row written by the robot (through f64, printed with `{}`) parses back to
    /// the same record, and a bad field is named.
    #[test]
    fn a_row_round_trips_and_a_bad_field_is_named() {
        let d = DeliveryRecord {
            k: 7,
            s_k_ns: 700_000_000,
            t_k_ns: 745_000_000,
            received_ns: 700_412_345,
            applied_ns: 745_000_000,
            late: false,
        };
        let line: Vec<String> = d.row().iter().map(|v| format!("{v}")).collect();
        assert_eq!(DeliveryRecord::parse(&line.join(",")), Ok(d));
        let e = DeliveryRecord::parse("7,1,2,3,x,0").expect_err("bad");
        assert_eq!(e.field, "applied_ns");
        assert!(e.message.contains("`x`"), "{}", e.message);
        assert_eq!(
            DeliveryRecord::parse("7,1,2,3,4,2")
                .expect_err("late")
                .field,
            "late"
        );
    }

    /// The report counts late deliveries and those past MAD, per receiver.
    #[test]
    fn the_report_flags_a_delay_past_mad() {
        let at = |k: u64, applied: i64, late: bool| DeliveryRecord {
            k,
            s_k_ns: k as i64 * 100,
            t_k_ns: k as i64 * 100 + 40,
            received_ns: k as i64 * 100 + 5,
            applied_ns: applied,
            late,
        };
        let mut r = DeliveriesReport::default();
        r.add("master", &[at(0, 40, false), at(1, 150, true)], 100);
        assert!(!r.outside_certified);
        r.add("slave1", &[at(2, 340, true)], 100);
        assert!(r.outside_certified);
        assert_eq!(r.receivers["master"].late, 1);
        assert_eq!(r.receivers["slave1"].over_mad, 1);
        assert_eq!(r.max_effective_delay(), Some(140e-9));
    }
}
