//! `summary.json`'s `certificate_assumptions`: every assumption of the paper's
//! Theorems 1–2 (`Thm:RR`, `Thm:TOD`) that a run broke, with counts, so that a
//! certified configuration's run says whether its certificate still speaks for it.
//!
//! What the theorems assume, and how a run can leave it:
//! - **Assumption 1** (`Amp:sampling`): 0 ≤ T_k ≤ MAD. A delivery that took effect
//!   more than MAD after its s_k (a delay spike, the queue behind one, a real-time
//!   loop that applied it late) is `delay-past-mad`, counted per sampling instant.
//! - **A transmission at every s_k** (the ZOH of `eq:update_qsi` is updated at every
//!   t_k, which with Assumption 1 bounds the age of every held sample by
//!   h_M = MATI + MAD, `eq:D_Bound_TOD`, and under RR every slave's by
//!   h_S = N·MATI + MAD): a packet lost by fault injection (`lost-packet`) or an
//!   instant at which no slave could be granted (`ungranted-instant`) leaves a hold
//!   older than the bound.
//! - **N robots in the loop, each under `eq:taum`/`eq:taus`**: a robot the network
//!   counted as lost (`outage`) leaves the closed loop `eq:clo_system_RR`, and a robot
//!   in safe hold (`safe-hold`) runs τ = −K^d q̇ + G(q), not the certified law; a
//!   process that died (`process-death`: it left no stats file) or was restarted from
//!   the initial state (`process-restart`) breaks both (testbed only).
//! - **A fixed-rate loop**: the sampled inner loop is certified at its step dt; a
//!   robot whose loop missed its period (`overrun`, from its stats) integrated steps
//!   with the torque held longer than dt (testbed only).
//!
//! An empty list is what a run inside its certificate has; `faults.outside_certified`
//! is true exactly when the list is not empty. The list says nothing of whether the
//! configuration itself is certified: that is `provenance.certification`.

use crate::deliveries::DeliveriesReport;
use crate::grants::GrantLog;
use crate::run_dir::{Process, RunDir};
use serde::{Deserialize, Serialize};
use std::collections::BTreeSet;
use std::fmt;
use teleop_common::config::Scenario;
use teleop_common::fault::Fault;
use teleop_common::link::RobotSafeHolds;
use teleop_common::time::{ns_to_secs, secs_to_ns};

/// Which assumption a run broke, as `summary.json` spells it (kebab-case).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum AssumptionKind {
    /// Some delivery took effect more than MAD after its s_k (Assumption 1).
    DelayPastMad,
    /// Some instant's transmission was lost (fault injection).
    LostPacket,
    /// Some instant granted no slave (none was live).
    UngrantedInstant,
    /// Some robot was counted as lost by the network.
    Outage,
    /// Some robot held safely instead of running the control law.
    SafeHold,
    /// Some process left no stats file: it was killed (or never started).
    ProcessDeath,
    /// Some robot process was started again mid-run.
    ProcessRestart,
    /// Some robot's fixed-rate loop missed its period.
    Overrun,
}

impl AssumptionKind {
    /// The name `summary.json` gives it.
    pub fn name(self) -> &'static str {
        match self {
            AssumptionKind::DelayPastMad => "delay-past-mad",
            AssumptionKind::LostPacket => "lost-packet",
            AssumptionKind::UngrantedInstant => "ungranted-instant",
            AssumptionKind::Outage => "outage",
            AssumptionKind::SafeHold => "safe-hold",
            AssumptionKind::ProcessDeath => "process-death",
            AssumptionKind::ProcessRestart => "process-restart",
            AssumptionKind::Overrun => "overrun",
        }
    }
}

impl fmt::Display for AssumptionKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// One assumption a run broke.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BrokenAssumption {
    /// Which.
    pub kind: AssumptionKind,
    /// How often: sampling instants (`delay-past-mad`, `lost-packet`,
    /// `ungranted-instant`), spans (`outage`, `safe-hold`), processes
    /// (`process-death`, `process-restart`) or missed periods (`overrun`).
    pub count: u64,
    /// `outage`, `safe-hold`: the spans' total time (s), a span open at the end
    /// counted to the end of the grant log (outage) or of its process (safe hold).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub total_time: Option<f64>,
    /// What happened and which assumption it breaks, in a sentence.
    pub text: String,
}

impl fmt::Display for BrokenAssumption {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.kind, self.text)
    }
}

/// One robot's safe holds, with when the robot stopped (s): a span still open
/// then lasted to that time.
pub struct Holds<'a> {
    /// The spans.
    pub holds: &'a RobotSafeHolds,
    /// The end of the robot's run: the simulation's end, or its process's last step.
    pub end: f64,
}

/// What a testbed run's processes did (from their stats files).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ProcessEvidence {
    /// Processes that left no `<stem>.stats.json`, by stem.
    pub dead: Vec<String>,
    /// Robot processes that were restarts (`slave2.r1`).
    pub restarts: Vec<String>,
    /// Per robot process with overruns: stem, overruns, steps integrated with the
    /// held torque.
    pub overruns: Vec<(String, u64, u64)>,
}

/// Everything the list is drawn from.
pub struct Evidence<'a> {
    /// The run's scenario (MAD, h).
    pub scenario: &'a Scenario,
    /// The whole run's grants.
    pub grants: &'a GrantLog,
    /// Each robot's safe holds.
    pub holds: Vec<Holds<'a>>,
    /// Real time: what the receivers applied.
    pub deliveries: Option<&'a DeliveriesReport>,
    /// The testbed: what the processes did.
    pub processes: Option<&'a ProcessEvidence>,
}

/// `n` and a noun, plural past one.
fn counted(n: u64, one: &str, many: &str) -> String {
    format!("{n} {}", if n == 1 { one } else { many })
}

/// Robots' names with a count each when more than once (`slave2 ×2, master`), in
/// order of first appearance.
fn tally<'a>(names: impl IntoIterator<Item = &'a str>) -> String {
    let mut seen: Vec<(&str, u64)> = Vec::new();
    for n in names {
        match seen.iter_mut().find(|(m, _)| *m == n) {
            Some((_, c)) => *c += 1,
            None => seen.push((n, 1)),
        }
    }
    seen.iter()
        .map(|(n, c)| match c {
            1 => n.to_string(),
            c => format!("{n} ×{c}"),
        })
        .collect::<Vec<_>>()
        .join(", ")
}

/// Every assumption the evidence shows broken, in the order of [`AssumptionKind`].
pub fn broken(e: &Evidence) -> Vec<BrokenAssumption> {
    let s = e.scenario;
    let records = e.grants.records();
    let mad_ns = secs_to_ns(s.mad);
    let mut out = Vec::new();
    let mut push = |kind, count: u64, total_time: Option<f64>, text: String| {
        if count > 0 {
            out.push(BrokenAssumption {
                kind,
                count,
                total_time,
                text,
            });
        }
    };

    // Assumption 1: the effective delay is the later of t_k and the network's
    // hand-over (in the simulator and lockstep the step it took effect at; in real
    // time the scheduler's send, normally ahead of t_k), and, in real time, each
    // receiver's own (`deliveries`).
    let mut late: BTreeSet<u64> = BTreeSet::new();
    let mut largest = 0_i64;
    for r in records.iter().filter(|r| r.grant.fault != Fault::Loss) {
        let g = r.grant;
        let delay = g.arrival_ns.max(r.sent_ns.unwrap_or(g.arrival_ns)) - g.s_k_ns;
        if delay > mad_ns {
            late.insert(g.k);
            largest = largest.max(delay);
        }
    }
    let mut receivers = "";
    if let Some(d) = e.deliveries {
        late.extend(d.over_mad_k.iter().copied());
        if !d.over_mad_k.is_empty() {
            receivers = " at some receiver";
        }
        let max = d
            .receivers
            .values()
            .filter(|r| r.over_mad > 0)
            .map(|r| secs_to_ns(r.max_effective_delay))
            .max()
            .unwrap_or(0);
        largest = largest.max(max);
    }
    push(
        AssumptionKind::DelayPastMad,
        late.len() as u64,
        None,
        format!(
            "{} took effect{receivers} more than MAD = {} s after s_k (largest effective delay {} s): Assumption 1, T_k ≤ MAD",
            counted(late.len() as u64, "sampling instant", "sampling instants"),
            s.mad,
            ns_to_secs(largest)
        ),
    );

    let lost = records
        .iter()
        .filter(|r| r.grant.fault == Fault::Loss)
        .count() as u64;
    push(
        AssumptionKind::LostPacket,
        lost,
        None,
        format!(
            "{} lost: no update of the holds at those s_k (the theorems assume a transmission at every instant)",
            counted(lost, "transmission", "transmissions")
        ),
    );
    let ungranted = records.iter().filter(|r| r.grant.slave.is_none()).count() as u64;
    push(
        AssumptionKind::UngrantedInstant,
        ungranted,
        None,
        format!(
            "{} granted no slave (none was live): no slave's sample reached the master (the theorems assume one at every instant)",
            counted(ungranted, "sampling instant", "sampling instants")
        ),
    );

    let h = s.sampling_ns();
    let outages = e.grants.outages(h);
    let end_k = records.len() as u64;
    let outage_ns: i64 = outages
        .iter()
        .map(|o| (o.to_k.unwrap_or(end_k).saturating_sub(o.from_k)) as i64 * h)
        .sum();
    push(
        AssumptionKind::Outage,
        outages.len() as u64,
        Some(ns_to_secs(outage_ns)),
        format!(
            "{} ({}), {} s in all: a robot out of the closed loop the theorems are about",
            counted(outages.len() as u64, "outage", "outages"),
            tally(outages.iter().map(|o| o.robot.as_str())),
            ns_to_secs(outage_ns)
        ),
    );

    let spans: Vec<(&str, f64)> = e
        .holds
        .iter()
        .flat_map(|h| {
            h.holds.spans.iter().map(move |sp| {
                (
                    h.holds.robot.as_str(),
                    (sp.to.unwrap_or(h.end) - sp.from).max(0.0),
                )
            })
        })
        .collect();
    let held: f64 = spans.iter().map(|(_, t)| t).sum();
    // To the microsecond: the spans' ends are step times, their sum is not.
    let held = (held * 1e6).round() / 1e6;
    push(
        AssumptionKind::SafeHold,
        spans.len() as u64,
        Some(held),
        format!(
            "{} ({}), {held} s in all: τ = −K^d q̇ + G(q) instead of the certified law",
            counted(spans.len() as u64, "safe hold", "safe holds"),
            tally(spans.iter().map(|(r, _)| *r)),
        ),
    );

    if let Some(p) = e.processes {
        push(
            AssumptionKind::ProcessDeath,
            p.dead.len() as u64,
            None,
            format!(
                "{} left no stats file (killed, or never started): {}",
                counted(p.dead.len() as u64, "process", "processes"),
                p.dead.join(", ")
            ),
        );
        push(
            AssumptionKind::ProcessRestart,
            p.restarts.len() as u64,
            None,
            format!(
                "{} from the initial state mid-run: {}",
                counted(
                    p.restarts.len() as u64,
                    "robot restarted",
                    "robots restarted"
                ),
                p.restarts.join(", ")
            ),
        );
        let overruns: u64 = p.overruns.iter().map(|(_, o, _)| o).sum();
        let missed: u64 = p.overruns.iter().map(|(_, _, m)| m).sum();
        push(
            AssumptionKind::Overrun,
            overruns,
            None,
            format!(
                "{} ({}; {} integrated with the torque held): the fixed-rate loop missed its period dt = {} s, which the sampled inner loop's certificate assumes",
                counted(overruns, "overrun", "overruns"),
                p.overruns
                    .iter()
                    .map(|(stem, o, _)| format!("{stem} {o}"))
                    .collect::<Vec<_>>()
                    .join(", "),
                counted(missed, "step", "steps"),
                s.dt
            ),
        );
    }
    out
}

/// The list of a `teleop sim` run (or a replay): its grants and safe holds, the
/// holds still open at `end` (s) counted to it.
pub fn of_simulation(
    s: &Scenario,
    grants: &GrantLog,
    safe_holds: &[RobotSafeHolds],
    end: f64,
) -> Vec<BrokenAssumption> {
    broken(&Evidence {
        scenario: s,
        grants,
        holds: safe_holds
            .iter()
            .map(|holds| Holds { holds, end })
            .collect(),
        deliveries: None,
        processes: None,
    })
}

/// The list of any run directory: a testbed run's (it has process stats, or its
/// summary says it merged processes) computed from its files with
/// [`of_testbed`], a simulator's read from its `summary.json`; `None` when neither
/// can be had (no process stats and no readable summary).
pub fn of_run(dir: &RunDir, s: &Scenario, grants: &GrantLog) -> Option<Vec<BrokenAssumption>> {
    let summary = dir.summary().ok();
    let testbed = summary.as_ref().is_some_and(|f| f.processes.is_some())
        || !dir.robot_stats_files().is_empty()
        || ["scheduler.stats.json", "master.trace.csv"]
            .iter()
            .any(|f| dir.file(f).exists());
    if testbed {
        Some(of_testbed(dir, s, grants))
    } else {
        summary.map(|f| f.run.certificate_assumptions)
    }
}

/// The list of a testbed run from its directory: `grants` (the whole run's), every
/// process's stats (a missing one is a death; overruns and safe holds from the
/// robots') and the receivers' `<role>.deliveries.csv` (a file that cannot be read
/// is left out: `teleop merge` lists it as incomplete). What `teleop merge` writes
/// and `teleop check` prints.
pub fn of_testbed(dir: &RunDir, s: &Scenario, grants: &GrantLog) -> Vec<BrokenAssumption> {
    let dt_ns = s.dt_ns();
    let mut processes = dir.robot_processes(s.n_slaves());
    processes.push(Process::Scheduler);
    let mut evidence = ProcessEvidence::default();
    let mut holds = Vec::new();
    for p in processes {
        if !dir.file(&RunDir::stats_name(p)).exists() {
            evidence.dead.push(p.stem());
            continue;
        }
        let Process::Robot(robot, n) = p else {
            continue;
        };
        if n > 0 {
            evidence.restarts.push(p.stem());
        }
        let Ok(st) = dir.robot_stats(p) else {
            continue;
        };
        if st.overruns > 0 {
            evidence
                .overruns
                .push((p.stem(), st.overruns, st.missed_steps));
        }
        if !st.safe_holds.is_empty() {
            holds.push((
                RobotSafeHolds {
                    robot: robot.stem(n),
                    spans: st.safe_holds,
                },
                ns_to_secs(st.steps * dt_ns),
            ));
        }
    }
    let mad_ns = secs_to_ns(s.mad);
    let mut deliveries = DeliveriesReport::default();
    for name in dir.delivery_files() {
        if let Ok(records) = dir.deliveries(&name) {
            deliveries.add(name.trim_end_matches(".deliveries.csv"), &records, mad_ns);
        }
    }
    broken(&Evidence {
        scenario: s,
        grants,
        holds: holds
            .iter()
            .map(|(holds, end)| Holds { holds, end: *end })
            .collect(),
        deliveries: Some(&deliveries),
        processes: Some(&evidence),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use teleop_common::link::SafeHoldSpan;
    use teleop_common::network::Grant;

    fn grant(k: u64, slave: Option<usize>, delay_ns: i64, fault: Fault) -> Grant {
        let s_k_ns = k as i64 * 100_000_000;
        Grant {
            k,
            s_k_ns,
            slave,
            delay_ns,
            arrival_ns: s_k_ns + delay_ns,
            fault,
        }
    }

    /// Each kind is counted from its evidence, and a clean run lists nothing.
    #[test]
    fn each_broken_assumption_is_counted() {
        let s = Scenario::builtin("free-motion").expect("built-in");
        let none = [false; 4];
        let mut clean = GrantLog::default();
        for k in 0..10 {
            clean.granted(
                grant(k, Some(k as usize % 3), 50_000_000, Fault::None),
                &none,
            );
        }
        assert_eq!(of_simulation(&s, &clean, &[], 1.0), Vec::new());

        let mut log = GrantLog::default();
        let lost2 = [false, false, true, false];
        log.granted(grant(0, Some(0), 50_000_000, Fault::None), &none);
        log.granted(grant(1, Some(1), 300_000_000, Fault::Spike), &none);
        log.granted(grant(2, Some(2), 50_000_000, Fault::Loss), &none);
        log.granted(grant(3, None, 50_000_000, Fault::None), &lost2);
        log.granted(grant(4, Some(0), 50_000_000, Fault::None), &lost2);
        log.granted(grant(5, Some(1), 50_000_000, Fault::None), &none);
        let holds = RobotSafeHolds {
            robot: "slave2".into(),
            spans: vec![
                SafeHoldSpan {
                    from: 0.3,
                    to: Some(0.5),
                },
                SafeHoldSpan {
                    from: 0.8,
                    to: None,
                },
            ],
        };
        let list = of_simulation(&s, &log, std::slice::from_ref(&holds), 1.0);
        let kinds: Vec<(AssumptionKind, u64, Option<f64>)> = list
            .iter()
            .map(|b| (b.kind, b.count, b.total_time))
            .collect();
        assert_eq!(
            kinds,
            [
                (AssumptionKind::DelayPastMad, 1, None),
                (AssumptionKind::LostPacket, 1, None),
                (AssumptionKind::UngrantedInstant, 1, None),
                (AssumptionKind::Outage, 1, Some(0.2)),
                (AssumptionKind::SafeHold, 2, Some(0.4)),
            ]
        );
        assert!(
            list[0].text.contains("largest effective delay 0.3 s"),
            "{}",
            list[0]
        );
        assert!(list[3].text.contains("(slave2)"), "{}", list[3]);
        assert!(
            list[4].text.contains("2 safe holds (slave2 ×2)"),
            "{}",
            list[4]
        );

        // The testbed's processes, and a receiver that applied a delivery late.
        let mut deliveries = DeliveriesReport::default();
        let d = crate::deliveries::DeliveryRecord {
            k: 7,
            s_k_ns: 700_000_000,
            t_k_ns: 750_000_000,
            received_ns: 710_000_000,
            applied_ns: 805_000_000,
            late: true,
        };
        deliveries.add("master", &[d], secs_to_ns(s.mad));
        let processes = ProcessEvidence {
            dead: vec!["slave2".into()],
            restarts: vec!["slave2.r1".into()],
            overruns: vec![("master".into(), 3, 4), ("slave1".into(), 1, 1)],
        };
        let list = broken(&Evidence {
            scenario: &s,
            grants: &clean,
            holds: Vec::new(),
            deliveries: Some(&deliveries),
            processes: Some(&processes),
        });
        let kinds: Vec<(AssumptionKind, u64)> = list.iter().map(|b| (b.kind, b.count)).collect();
        assert_eq!(
            kinds,
            [
                (AssumptionKind::DelayPastMad, 1),
                (AssumptionKind::ProcessDeath, 1),
                (AssumptionKind::ProcessRestart, 1),
                (AssumptionKind::Overrun, 4),
            ]
        );
        assert!(list[0].text.contains("at some receiver"), "{}", list[0]);
        assert!(list[0].text.contains("0.105 s"), "{}", list[0]);
        assert!(
            list[3]
                .text
                .contains("(master 3, slave1 1; 5 steps integrated"),
            "{}",
            list[3]
        );
    }

    /// The kinds are spelt as documented, and read back.
    #[test]
    fn kinds_round_trip_in_kebab_case() {
        for k in [
            AssumptionKind::DelayPastMad,
            AssumptionKind::LostPacket,
            AssumptionKind::UngrantedInstant,
            AssumptionKind::Outage,
            AssumptionKind::SafeHold,
            AssumptionKind::ProcessDeath,
            AssumptionKind::ProcessRestart,
            AssumptionKind::Overrun,
        ] {
            let text = serde_json::to_string(&k).unwrap_or_default();
            assert_eq!(text, format!("\"{}\"", k.name()));
            assert_eq!(serde_json::from_str::<AssumptionKind>(&text).ok(), Some(k));
        }
    }
}
