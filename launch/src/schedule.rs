//! The soak's fault schedule: when, which slave and what, drawn up front from a
//! ChaCha8 generator seeded with `--seed`, so that a seed names one schedule on every
//! machine and every run.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::fmt;

/// What is done to a slave.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(tag = "action", rename_all = "lowercase")]
pub enum Action {
    /// SIGKILL, then a new process after `restart_after_ms`.
    Kill { restart_after_ms: u64 },
    /// SIGSTOP, then SIGCONT `stall_s` seconds later.
    Stop { stall_s: u64 },
    /// SIGTERM, wait for it to exit (5 s at most), then a new process.
    Term,
}

/// Which processes `--faults` faults.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Faults {
    /// Only the slaves (SIGKILL, SIGSTOP, SIGTERM).
    Slaves,
    /// The slaves, the master (SIGKILL and restart, SIGSTOP), the scheduler
    /// (SIGSTOP) and one link outage of a slave.
    All,
}

/// The process a fault is done to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Target {
    /// Slave [`Fault::slave`].
    Slave,
    /// The master.
    Master,
    /// The scheduler.
    Scheduler,
}

fn is_zero(n: &usize) -> bool {
    *n == 0
}

/// One fault of the schedule.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Fault {
    /// Seconds into the session it is due at.
    pub at_s: u64,
    /// The process.
    pub role: Target,
    /// The slave, 1-based (0, and left out of soak.json, for the others).
    #[serde(skip_serializing_if = "is_zero")]
    pub slave: usize,
    /// What is done to it.
    #[serde(flatten)]
    pub action: Action,
}

impl fmt::Display for Fault {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let at = self.at_s;
        let i = match self.role {
            Target::Slave => teleop_common::RobotId::Slave(self.slave).to_string(),
            Target::Master => "master".to_string(),
            Target::Scheduler => "scheduler".to_string(),
        };
        match self.action {
            Action::Kill { restart_after_ms } => write!(
                f,
                "t = {at} s: SIGKILL {i}, restarted {:.1} s later",
                restart_after_ms as f64 / 1000.0
            ),
            Action::Stop { stall_s } => write!(f, "t = {at} s: SIGSTOP {i} for {stall_s} s"),
            Action::Term => write!(f, "t = {at} s: SIGTERM {i}, restarted"),
        }
    }
}

/// The schedule's parameters.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Plan {
    /// `--seed`.
    pub seed: u64,
    /// Number of slaves N.
    pub slaves: usize,
    /// `--every S`: a fault every 2 to S + 1 s.
    pub every: u64,
    /// No fault at or after this second (a restarted slave needs time to join before
    /// the session ends).
    pub quiet_from: u64,
    /// `--faults`.
    pub faults: Faults,
}

/// A slave's link cut off from `from_s` to `to_s` (session seconds): the scenario's
/// `--outage I:FROM:TO`, given to every process at its start.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct LinkOutage {
    /// The slave, 1-based.
    pub slave: usize,
    pub from_s: u64,
    pub to_s: u64,
}

impl LinkOutage {
    /// The `--outage` flag's value.
    pub fn flag(&self) -> String {
        format!("{}:{}:{}", self.slave, self.from_s, self.to_s)
    }
}

/// The first fault is 5 s to 5 + every − 1 s in (every process has joined by then).
const FIRST_AT_S: u64 = 5;
/// At least this many seconds between two faults.
const MIN_GAP_S: u64 = 2;

impl Plan {
    /// Every fault, in time order: the first at 5 + U[0, every) s, each next one
    /// 2 + U[0, every) s after the one before; each picks a slave uniformly, then
    /// SIGKILL (restarted 0.2–0.9 s later), SIGSTOP (1–3 s) or SIGTERM uniformly.
    pub fn draw(&self) -> Vec<Fault> {
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        let every = self.every.max(1);
        let mut faults = Vec::new();
        let mut at = FIRST_AT_S + rng.random_range(0..every);
        while at < self.quiet_from {
            if self.faults == Faults::All {
                faults.push(self.draw_any(&mut rng, at));
                at += MIN_GAP_S + rng.random_range(0..every);
                continue;
            }
            let slave = 1 + rng.random_range(0..self.slaves.max(1));
            let action = match rng.random_range(0..3u8) {
                0 => Action::Kill {
                    restart_after_ms: 200 + 100 * rng.random_range(0..8u64),
                },
                1 => Action::Stop {
                    stall_s: 1 + rng.random_range(0..3u64),
                },
                _ => Action::Term,
            };
            faults.push(Fault {
                at_s: at,
                role: Target::Slave,
                slave,
                action,
            });
            at += MIN_GAP_S + rng.random_range(0..every);
        }
        faults
    }

    /// With `--faults all`: a process drawn uniformly among the N slaves, the master
    /// and the scheduler; a slave's fault as with `slaves`, the master's SIGKILL
    /// (restarted 0.2–0.9 s later) or SIGSTOP (1–3 s), the scheduler's SIGSTOP (1–3 s).
    fn draw_any(&self, rng: &mut ChaCha8Rng, at: u64) -> Fault {
        let n = self.slaves.max(1);
        let pick = rng.random_range(0..n + 2);
        let kill = |rng: &mut ChaCha8Rng| Action::Kill {
            restart_after_ms: 200 + 100 * rng.random_range(0..8u64),
        };
        let stop = |rng: &mut ChaCha8Rng| Action::Stop {
            stall_s: 1 + rng.random_range(0..3u64),
        };
        let (role, slave, action) = if pick < n {
            let action = match rng.random_range(0..3u8) {
                0 => kill(rng),
                1 => stop(rng),
                _ => Action::Term,
            };
            (Target::Slave, pick + 1, action)
        } else if pick == n {
            let action = match rng.random_range(0..2u8) {
                0 => kill(rng),
                _ => stop(rng),
            };
            (Target::Master, 0, action)
        } else {
            (Target::Scheduler, 0, stop(rng))
        };
        Fault {
            at_s: at,
            role,
            slave,
            action,
        }
    }

    /// With `--faults all`, the soak's one link outage (the testbed takes one
    /// `--outage` per run, fixed at start): a slave drawn uniformly, cut off for 1–3 s
    /// from 5 s to the quiet end. Drawn from its own generator of the seed, so that
    /// it does not move the process faults.
    pub fn outage(&self) -> Option<LinkOutage> {
        if self.faults != Faults::All || self.quiet_from < FIRST_AT_S + 4 {
            return None;
        }
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed ^ 0x6f75_7461_6765);
        let slave = 1 + rng.random_range(0..self.slaves.max(1));
        let from_s = rng.random_range(FIRST_AT_S..self.quiet_from - 3);
        let to_s = from_s + 1 + rng.random_range(0..3u64);
        Some(LinkOutage {
            slave,
            from_s,
            to_s,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plan(seed: u64) -> Plan {
        Plan {
            seed,
            slaves: 3,
            every: 6,
            quiet_from: 1790,
            faults: Faults::Slaves,
        }
    }

    /// With `--faults all` too, a seed names one schedule and one outage, and every
    /// process is faulted: the master killed and stopped, the scheduler stopped,
    /// the slaves all three ways; the outage lies within the faulted part.
    #[test]
    fn all_is_reproducible_and_faults_every_process() {
        let all = |seed| Plan {
            faults: Faults::All,
            ..plan(seed)
        };
        let a = all(7).draw();
        assert_eq!(a, all(7).draw());
        assert_eq!(all(7).outage(), all(7).outage());
        assert_ne!(a, all(8).draw());
        let count = |role, kill: bool| {
            a.iter()
                .filter(|f| f.role == role && matches!(f.action, Action::Kill { .. }) == kill)
                .count()
        };
        assert!(count(Target::Master, true) > 10);
        assert!(count(Target::Master, false) > 10);
        assert!(count(Target::Scheduler, false) > 10);
        assert_eq!(count(Target::Scheduler, true), 0);
        assert!(count(Target::Slave, true) > 10);
        assert!(a.iter().all(|f| (f.role == Target::Slave) == (f.slave > 0)));
        let o = all(7).outage().expect("an outage");
        assert!((1..=3).contains(&o.slave));
        assert!(o.from_s >= 5 && o.to_s < 1790 && (1..=3).contains(&(o.to_s - o.from_s)));
        assert_eq!(plan(7).outage(), None);
        // `slaves` draws as it did before `--faults` existed.
        assert!(plan(7).draw().iter().all(|f| f.role == Target::Slave));
    }

    /// The same seed gives the same schedule, fault for fault.
    #[test]
    fn same_seed_same_schedule() {
        let a = plan(7).draw();
        assert!(a.len() > 100, "{}", a.len());
        assert_eq!(a, plan(7).draw());
    }

    /// Different seeds give different schedules.
    #[test]
    fn different_seeds_differ() {
        let schedules: Vec<Vec<Fault>> = (0..8).map(|s| plan(s).draw()).collect();
        for i in 0..schedules.len() {
            for j in i + 1..schedules.len() {
                assert_ne!(schedules[i], schedules[j], "seeds {i} and {j}");
            }
        }
    }

    /// Every draw is within its documented range, and nothing falls in the quiet end.
    #[test]
    fn draws_stay_in_range() {
        let p = plan(1);
        let faults = p.draw();
        assert!((5..5 + p.every).contains(&faults[0].at_s));
        for w in faults.windows(2) {
            let gap = w[1].at_s - w[0].at_s;
            assert!((2..2 + p.every).contains(&gap), "{gap}");
        }
        let mut seen = [0usize; 3];
        for f in &faults {
            assert!(f.at_s < p.quiet_from);
            assert!((1..=p.slaves).contains(&f.slave));
            match f.action {
                Action::Kill { restart_after_ms } => {
                    assert!((200..=900).contains(&restart_after_ms));
                    assert_eq!(restart_after_ms % 100, 0);
                    seen[0] += 1;
                }
                Action::Stop { stall_s } => {
                    assert!((1..=3).contains(&stall_s));
                    seen[1] += 1;
                }
                Action::Term => seen[2] += 1,
            }
        }
        assert!(seen.iter().all(|&n| n > 20), "{seen:?}");
    }

    /// A session too short for the first fault gets none.
    #[test]
    fn short_session_has_no_fault() {
        let p = Plan {
            quiet_from: 5,
            ..plan(3)
        };
        assert!(p.draw().is_empty());
    }

    /// The schedule as soak.json records it.
    #[test]
    fn serialises_with_its_action() {
        let f = Fault {
            at_s: 8,
            role: Target::Slave,
            slave: 2,
            action: Action::Stop { stall_s: 2 },
        };
        let json = serde_json::to_string(&f).expect("json");
        assert_eq!(
            json,
            r#"{"at_s":8,"role":"slave","slave":2,"action":"stop","stall_s":2}"#
        );
        assert_eq!(f.to_string(), "t = 8 s: SIGSTOP slave2 for 2 s");
    }
}
