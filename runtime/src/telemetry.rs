//! The live view's data: the scheduler gathers each second of the run (the
//! network's k, grants and lost robots, its deliveries' lateness, and what each
//! robot reports of its own second: wake-up percentiles, overruns, safe hold) into
//! one [`TelemetryMsg`], published once a second on `teleop/<prefix>/telemetry`,
//! and every reader (`teleop top`, the launcher's status line,
//! `scripts/telemetry.py`) reads that one message.
//!
//! Real time only: a lockstep run has no wall-clock second to report, no wake-ups
//! and no lateness, and runs hundreds of simulated seconds a second; it publishes
//! no telemetry. Under `--transport udp` the reports and the telemetry still go
//! over iceoryx2 on the scheduler's host (see `SchedulerPorts::open_live`).

use crate::wire::{
    REPORT_HOLDING, ROW_HELD, ROW_LOST, ROW_REPORTED, ReportMsg, TelemetryMsg, TelemetryRow,
};
use teleop_common::RobotId;

/// How long after each second of the run the scheduler publishes it (ns): a robot
/// closes its second on its own clock at the same boundary, and its jitter writer
/// needs a moment to compute the figures; a publish right at the boundary would
/// catch one robot's new second and another's old one.
pub const PUBLISH_AFTER_NS: i64 = 200_000_000;

/// The scheduler's gathering of one second after another.
pub struct Telemetry {
    msg: TelemetryMsg,
    /// Lateness of this second's deliveries: count and sum (ns).
    sent: u64,
    lateness_sum_ns: i64,
}

impl Telemetry {
    /// For a run of `robots` robots (N + 1, at most [`crate::wire::MAX_SLAVES`] + 1)
    /// lasting `duration_ns`.
    pub fn new(robots: usize, duration_ns: i64) -> Self {
        let mut msg = TelemetryMsg::empty();
        msg.robots = robots.min(msg.rows.len()) as u32;
        msg.duration_ns = duration_ns;
        for row in msg.rows.iter_mut() {
            row.wake_p50_ns = -1;
            row.wake_p99_ns = -1;
            row.wake_max_ns = -1;
        }
        Telemetry {
            msg,
            sent: 0,
            lateness_sum_ns: 0,
        }
    }

    /// A robot's report: its row takes the figures; a report of an older interval
    /// than the row's (a restarted process's first, say) still replaces it, the
    /// row being the current process's.
    pub fn take_report(&mut self, r: &ReportMsg) {
        let robots = self.msg.robots as usize;
        let Some(row) = self.msg.rows[..robots].get_mut(r.sender as usize) else {
            return;
        };
        row.wake_p50_ns = r.wake_p50_ns;
        row.wake_p99_ns = r.wake_p99_ns;
        row.wake_max_ns = r.wake_max_ns;
        row.overruns = r.overruns;
        row.interval = r.interval;
        row.pid = r.pid;
        row.state = (row.state & !ROW_HELD) | ROW_REPORTED;
        if r.flags & REPORT_HOLDING != 0 {
            row.state |= ROW_HELD;
        }
    }

    /// A delivery sent `late_ns` after it was meant to leave.
    pub fn add_lateness(&mut self, late_ns: i64) {
        self.sent += 1;
        self.lateness_sum_ns += late_ns;
        self.msg.lateness_max_ns = self.msg.lateness_max_ns.max(late_ns);
        self.msg.lateness_run_max_ns = self.msg.lateness_run_max_ns.max(late_ns);
    }

    /// The second that ends now, `elapsed_ns` after the epoch, with the network's
    /// next k, grants so far and lost robots; the lateness window starts again.
    pub fn close_second(
        &mut self,
        elapsed_ns: i64,
        k: u64,
        grants: u64,
        lost: &[bool],
    ) -> TelemetryMsg {
        let m = &mut self.msg;
        m.seq += 1;
        m.k = k;
        m.grants = grants;
        m.elapsed_ns = elapsed_ns;
        m.deliveries = self.sent;
        m.lateness_mean_ns = match self.sent {
            0 => 0,
            n => self.lateness_sum_ns / n as i64,
        };
        for (row, l) in m.rows.iter_mut().zip(lost) {
            row.state = match l {
                true => row.state | ROW_LOST,
                false => row.state & !ROW_LOST,
            };
        }
        let out = *m;
        m.lateness_max_ns = 0;
        self.sent = 0;
        self.lateness_sum_ns = 0;
        out
    }
}

impl TelemetryMsg {
    /// A message with no rows in use.
    pub fn empty() -> Self {
        TelemetryMsg {
            seq: 0,
            k: 0,
            grants: 0,
            elapsed_ns: 0,
            duration_ns: 0,
            deliveries: 0,
            lateness_mean_ns: 0,
            lateness_max_ns: 0,
            lateness_run_max_ns: 0,
            robots: 0,
            reserved: 0,
            rows: [TelemetryRow::default(); crate::wire::MAX_SLAVES + 1],
        }
    }

    /// The rows in use, with their robots (row 0 the master, row i slave i).
    pub fn robot_rows(&self) -> impl Iterator<Item = (RobotId, &TelemetryRow)> {
        let n = (self.robots as usize).min(self.rows.len());
        self.rows[..n]
            .iter()
            .enumerate()
            .map(|(i, r)| (RobotId::from_index(i), r))
    }

    /// The robots whose row has `flag` ([`ROW_LOST`], [`ROW_HELD`]), named, or
    /// `none`.
    pub fn named(&self, flag: u32) -> String {
        let names: Vec<String> = self
            .robot_rows()
            .filter(|(_, r)| r.state & flag != 0)
            .map(|(id, _)| id.name())
            .collect();
        match names.is_empty() {
            true => "none".into(),
            false => names.join(" "),
        }
    }

    /// One line for a terminal: where the run is, its lateness, the worst robot's
    /// wake-up p99, overruns, lost and held robots (what `scripts/run.sh` prints once
    /// a second).
    pub fn status_line(&self) -> String {
        let worst = self
            .robot_rows()
            .filter(|(_, r)| r.wake_p99_ns >= 0)
            .max_by_key(|(_, r)| r.wake_p99_ns);
        let wake = match worst {
            Some((id, r)) => format!("worst wake p99 {} µs ({id})", us(r.wake_p99_ns)),
            None => "wake p99 -".into(),
        };
        let overruns: u64 = self.robot_rows().map(|(_, r)| r.overruns).sum();
        format!(
            "{} of {} s: k = {}, {} grants, lateness mean {} µs max {} µs, {wake}, {overruns} overruns, lost: {}, held: {}",
            second_of(self.elapsed_ns),
            second_of(self.duration_ns),
            self.k,
            self.grants,
            us(self.lateness_mean_ns),
            us(self.lateness_max_ns),
            self.named(ROW_LOST),
            self.named(ROW_HELD)
        )
    }
}

/// The wall-clock second (from the epoch) that `elapsed_ns` is in.
pub fn second_of(elapsed_ns: i64) -> i64 {
    elapsed_ns.max(0) / 1_000_000_000
}

/// ns as whole µs, for people.
pub fn us(ns: i64) -> i64 {
    ns / 1000
}

#[cfg(test)]
mod tests {
    use super::*;

    fn report(sender: u32, p99: i64, holding: bool) -> ReportMsg {
        ReportMsg {
            sender,
            flags: if holding { REPORT_HOLDING } else { 0 },
            interval: 3,
            wake_p50_ns: 20_000,
            wake_p99_ns: p99,
            wake_max_ns: p99 + 1000,
            overruns: 2,
            step: 3000,
            pid: 42,
            reserved: 0,
        }
    }

    /// A second gathers the robots' reports into their rows, the lateness into a
    /// mean and a max that start again the next second (the run's max does not),
    /// and the network's lost robots; a report from a robot outside the run is
    /// ignored.
    #[test]
    fn a_second_gathers_reports_lateness_and_lost_robots() {
        let mut t = Telemetry::new(3, 20_000_000_000);
        t.take_report(&report(0, 50_000, false));
        t.take_report(&report(2, 80_000, true));
        t.take_report(&report(7, 1, false));
        t.add_lateness(10_000);
        t.add_lateness(30_000);
        let m = t.close_second(1_000_000_000, 11, 10, &[false, true, false]);
        assert_eq!((m.seq, m.k, m.grants, m.deliveries), (1, 11, 10, 2));
        assert_eq!((m.lateness_mean_ns, m.lateness_max_ns), (20_000, 30_000));
        assert_eq!(m.rows[0].wake_p99_ns, 50_000);
        assert_eq!(m.rows[1].wake_p99_ns, -1);
        assert_eq!(m.rows[1].state, ROW_LOST);
        assert_eq!(m.rows[2].state, ROW_HELD | ROW_REPORTED);
        assert_eq!(m.rows[3].wake_p99_ns, -1);
        assert_eq!(m.named(ROW_LOST), "slave1");
        assert_eq!(m.named(ROW_HELD), "slave2");
        assert_eq!(
            m.status_line(),
            "1 of 20 s: k = 11, 10 grants, lateness mean 20 µs max 30 µs, worst wake p99 80 µs (slave2), 4 overruns, lost: slave1, held: slave2"
        );
        t.add_lateness(5_000);
        t.take_report(&report(2, 80_000, false));
        let m = t.close_second(2_000_000_000, 21, 20, &[false; 3]);
        assert_eq!((m.seq, m.deliveries, m.lateness_max_ns), (2, 1, 5_000));
        assert_eq!(m.lateness_run_max_ns, 30_000);
        assert_eq!(
            (m.named(ROW_LOST), m.named(ROW_HELD)),
            ("none".into(), "none".into())
        );
    }
}
