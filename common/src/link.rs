//! Link supervision: when a robot or the network is lost, and the safe hold a robot
//! falls back to. This is the testbed's, not the paper's: the paper assumes every
//! slave answers at every instant; a testbed whose processes can die cannot.
//!
//! Two views, both counted in the run's own time units so that the simulator and the
//! process testbed take the same decisions at the same steps:
//! - the network's ([`LinkMonitor`]): a robot whose sample q(s_k) has not reached the
//!   network for `timeout` consecutive sampling instants is *lost*. A lost slave is
//!   never granted and leaves the master's average; its first fresh sample brings it
//!   back, and Round-Robin grants it again within one cycle.
//! - a robot's ([`LinkWatch`]): a robot that has heard nothing for `timeout`·h + MAD
//!   (rounded up to steps) goes to a safe hold, τ = −K^d q̇ + G(q): no stale position
//!   command is chased. A live link is silent for at most h + MAD; the margin lets
//!   `timeout` − 1 instants in a row be lost before the robot gives up on it, as the
//!   network does. What counts as heard: for the master, any delivery (the network is
//!   there); for a slave, a delivery carrying a fresh q_m (the master is there).

use serde::{Deserialize, Serialize};

/// The scenario's `[link]` table.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinkConfig {
    /// Sampling intervals of silence after which a link counts as lost (≥ 1).
    #[serde(default = "default_timeout")]
    pub timeout: u32,
    /// Seconds a robot process waits in safe hold for its link to come back before
    /// it writes its files and exits (exit code 3).
    #[serde(default = "default_grace")]
    pub grace: f64,
}

fn default_timeout() -> u32 {
    3
}

fn default_grace() -> f64 {
    5.0
}

impl Default for LinkConfig {
    fn default() -> Self {
        LinkConfig {
            timeout: default_timeout(),
            grace: default_grace(),
        }
    }
}

/// The network's view of which robots are lost: robot 0 is the master, robot i
/// slave i.
#[derive(Debug, Clone)]
pub struct LinkMonitor {
    timeout: u32,
    missed: Vec<u32>,
    lost: Vec<bool>,
}

impl LinkMonitor {
    /// All `robots` heard, none lost; lost after `timeout` silent instants.
    pub fn new(robots: usize, timeout: u32) -> Self {
        LinkMonitor {
            timeout: timeout.max(1),
            missed: vec![0; robots],
            lost: vec![false; robots],
        }
    }

    /// Records whether `robot`'s sample of this instant arrived; returns true if the
    /// robot's lost state changed.
    pub fn observe(&mut self, robot: usize, heard: bool) -> bool {
        let (Some(missed), Some(lost)) = (self.missed.get_mut(robot), self.lost.get_mut(robot))
        else {
            return false;
        };
        *missed = if heard { 0 } else { missed.saturating_add(1) };
        let now_lost = *missed >= self.timeout;
        let changed = now_lost != *lost;
        *lost = now_lost;
        changed
    }

    /// Whether each robot is lost (index 0 the master).
    pub fn lost(&self) -> &[bool] {
        &self.lost
    }

    /// Whether every robot is lost.
    pub fn all_lost(&self) -> bool {
        self.lost.iter().all(|l| *l)
    }
}

/// One span a robot spent in safe hold (s; `to` is `None` if it never left it).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SafeHoldSpan {
    /// When the robot went to safe hold.
    pub from: f64,
    /// When its link came back.
    pub to: Option<f64>,
}

/// One robot's safe-hold spans, as `summary.json` lists them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RobotSafeHolds {
    /// `master`, `slave<i>`, or `slave<i>.r<n>` for a restarted process.
    pub robot: String,
    /// The spans.
    pub spans: Vec<SafeHoldSpan>,
}

/// A robot's view of its link: it is up while something fresh arrived within the
/// timeout.
#[derive(Debug, Clone)]
pub struct LinkWatch {
    timeout_steps: i64,
    dt_ns: i64,
    last_heard: i64,
    lost_since: Option<i64>,
    spans: Vec<SafeHoldSpan>,
}

impl LinkWatch {
    /// A link heard at step `start`, lost after `timeout`·h + MAD of silence
    /// (`steps_per_sample` = h/dt, `mad_ns` = MAD).
    pub fn new(cfg: &LinkConfig, steps_per_sample: i64, mad_ns: i64, dt_ns: i64) -> Self {
        let dt = dt_ns.max(1);
        LinkWatch {
            timeout_steps: i64::from(cfg.timeout.max(1)) * steps_per_sample
                + mad_ns.div_euclid(dt)
                + i64::from(mad_ns.rem_euclid(dt) != 0),
            dt_ns: dt,
            last_heard: 0,
            lost_since: None,
            spans: Vec::with_capacity(8),
        }
    }

    /// Starts at `step` without a link (a robot that rejoins a running session
    /// holds safely until its first fresh sample).
    pub fn start_lost(&mut self, step: i64) {
        self.last_heard = step - self.timeout_steps - 1;
        self.enter(step);
    }

    /// Something fresh arrived for the step `step`.
    pub fn heard(&mut self, step: i64) {
        self.last_heard = self.last_heard.max(step);
    }

    fn enter(&mut self, step: i64) {
        if self.lost_since.is_none() {
            self.lost_since = Some(step);
            // The loop's one allocation left on purpose: past the 8 spans reserved in
            // `new` this push grows the Vec. It runs only when the link is lost (a
            // fault transition, not every step), and a bounded list would have to drop
            // spans that `summary.json` must report.
            self.spans.push(SafeHoldSpan {
                from: crate::time::step_time(step, self.dt_ns),
                to: None,
            });
        }
    }

    /// Decides the link's state at step `step`; true while it is up.
    pub fn check(&mut self, step: i64) -> bool {
        self.check_at(step, step * self.dt_ns)
    }

    /// [`LinkWatch::check`] at time `at_ns` within step `step` (from its start up to
    /// the next step's): a safe hold that a delivery there ends ends at `at_ns`. Used
    /// by the simulator's exact delivery timing ([`crate::sim::DeliveryTiming`]),
    /// which acts between two steps.
    pub fn check_at(&mut self, step: i64, at_ns: i64) -> bool {
        if step - self.last_heard > self.timeout_steps {
            self.enter(step);
            false
        } else {
            if let Some(since) = self.lost_since.take() {
                if since * self.dt_ns == at_ns {
                    // Heard again at the very instant it started: no hold took place.
                    self.spans.pop();
                } else if let Some(span) = self.spans.last_mut() {
                    span.to = Some(crate::time::ns_to_secs(at_ns));
                }
            }
            true
        }
    }

    /// Whether the link is down, as of the last [`LinkWatch::check`].
    pub fn is_lost(&self) -> bool {
        self.lost_since.is_some()
    }

    /// Steps spent in the current safe hold at step `step` (0 while the link is up).
    pub fn lost_for(&self, step: i64) -> i64 {
        self.lost_since.map_or(0, |s| step - s)
    }

    /// The safe-hold spans so far.
    pub fn spans(&self) -> &[SafeHoldSpan] {
        &self.spans
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn monitor_loses_after_timeout_and_recovers_at_once() {
        let mut m = LinkMonitor::new(3, 3);
        assert!(!m.observe(1, false));
        assert!(!m.observe(1, false));
        assert!(m.observe(1, false), "third silent instant: lost");
        assert_eq!(m.lost(), &[false, true, false]);
        assert!(!m.observe(1, false));
        assert!(m.observe(1, true), "one fresh sample brings it back");
        assert_eq!(m.lost(), &[false, false, false]);
        assert!(!m.all_lost());
    }

    #[test]
    fn watch_holds_after_the_longest_live_silence() {
        // h = 100 steps, MAD = 0.1 s = 100 steps at dt = 1 ms, timeout 3: 400 steps.
        let cfg = LinkConfig {
            timeout: 3,
            grace: 1.0,
        };
        let mut w = LinkWatch::new(&cfg, 100, 100_000_000, 1_000_000);
        assert!(w.check(400));
        assert!(!w.check(401));
        assert!(w.is_lost());
        assert_eq!(w.lost_for(451), 50);
        w.heard(500);
        assert!(w.check(500));
        assert_eq!(
            w.spans(),
            &[SafeHoldSpan {
                from: 0.401,
                to: Some(0.5)
            }]
        );
        // Heard within the step the hold began at: it ends there, not at the step.
        assert!(!w.check(901));
        w.heard(901);
        assert!(w.check_at(901, 901_250_000));
        assert_eq!(
            w.spans()[1],
            SafeHoldSpan {
                from: 0.901,
                to: Some(0.90125)
            }
        );
        let mut r = LinkWatch::new(&cfg, 100, 100_000_000, 1_000_000);
        r.start_lost(2000);
        assert!(!r.check(2001));
        r.heard(2050);
        assert!(r.check(2050));
        assert_eq!(r.spans()[0].from, 2.0);
    }
}
