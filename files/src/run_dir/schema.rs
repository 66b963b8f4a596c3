//! Which field of a JSON file does not fit its type.
//!
//! serde names a missing field but not where a value of the wrong type sits, and
//! through `#[serde(flatten)]` (which `summary.json`'s types use) not even the line.
//! So the field is found by substitution: with the value at one place replaced by
//! the value a well-formed file has there, does the file still fail the same way?
//! If not, the fault is at that place or inside it, and the search goes on inside.

use crate::assumptions::{AssumptionKind, BrokenAssumption};
use crate::grants::OutageSpan;
use crate::hdr::LatencySummary;
use crate::machine::MachineReport;
use crate::provenance::{Certification, Provenance};
use crate::stats::{Refused, Rejoin, RobotStats, RtReport, SchedulerStats};
use crate::summary::{FaultReport, GrantStats, ProcessStats, Processes, RunSummary, SummaryFile};
use serde::de::DeserializeOwned;
use serde_json::Value;
use std::collections::BTreeMap;
use teleop_common::link::{RobotSafeHolds, SafeHoldSpan};
use teleop_common::trace::Summary;

/// The path (`grants.count`, `faults.outages[0].from`) of the field of `file` that
/// makes it fail to read as `T` with `error`; `template` is a well-formed `T` with
/// one element in every list and map, whose values stand in for the file's. When
/// the fault is a missing field, the path is that of the object it belongs in
/// (serde's message names the field); empty when no place can be told (a missing
/// field at the top).
pub(super) fn locate<T: DeserializeOwned>(
    file: &Value,
    template: &Value,
    error: &serde_json::Error,
) -> String {
    let error = error.to_string();
    let fails_alike = |v: &Value| match T::deserialize(v) {
        Ok(_) => false,
        Err(e) => e.to_string() == error,
    };
    let mut pointer = String::new();
    let mut path = String::new();
    let mut template = template;
    'deeper: while let Some(here) = file.pointer(&pointer) {
        // Each child, with the template value that stands in for it: the one under
        // the same key, or the first element. Under a key the template lacks (a
        // map's: `slave2`, `slave3.r1`, `exec`) it is the template's first value,
        // which the template makes the right type (`master` sorts before
        // `scheduler`, and a robot's stats are what any other stem holds).
        let children: Vec<(String, String, &Value)> = match (here, template) {
            (Value::Object(m), Value::Object(t)) => m
                .keys()
                .filter_map(|k| {
                    let stand_in = t.get(k).or_else(|| t.values().next())?;
                    let name = if path.is_empty() {
                        k.clone()
                    } else {
                        format!("{path}.{k}")
                    };
                    Some((format!("{pointer}/{}", escape(k)), name, stand_in))
                })
                .collect(),
            (Value::Array(a), Value::Array(t)) => match t.first() {
                Some(x) => (0..a.len())
                    .map(|i| (format!("{pointer}/{i}"), format!("{path}[{i}]"), x))
                    .collect(),
                None => Vec::new(),
            },
            _ => Vec::new(),
        };
        for (child, name, stand_in) in children {
            let mut probe = file.clone();
            if let Some(slot) = probe.pointer_mut(&child) {
                *slot = stand_in.clone();
            }
            // Fixed, or failing at the next fault: this one is here or inside.
            if !fails_alike(&probe) {
                (pointer, path, template) = (child, name, stand_in);
                continue 'deeper;
            }
        }
        break;
    }
    path
}

/// A key as a JSON pointer step (RFC 6901).
fn escape(key: &str) -> String {
    key.replace('~', "~0").replace('/', "~1")
}

/// A well-formed `summary.json` of a merged run with one element in every list and
/// map, as a JSON value: the stand-ins of [`locate`].
pub(super) fn summary_template() -> Value {
    let span = SafeHoldSpan {
        from: 0.0,
        to: Some(0.0),
    };
    let latency = BTreeMap::from([("wake".to_string(), LatencySummary::default())]);
    let robot = RobotStats {
        safe_holds: vec![span],
        latency: latency.clone(),
        ..RobotStats::default()
    };
    let scheduler = SchedulerStats {
        unfinished: vec![String::new()],
        lost_at_end: vec![String::new()],
        rejoins: vec![Rejoin {
            robot: String::new(),
            pid: 0,
            incarnation: 0,
            k: 0,
        }],
        refused: vec![Refused {
            pid: 0,
            reason: String::new(),
        }],
        latency,
        machine: Some(Box::new(MachineReport::template())),
        ..SchedulerStats::default()
    };
    let file = SummaryFile {
        run: RunSummary {
            scenario: String::new(),
            protocol: String::new(),
            slaves: 0,
            dof: 0,
            sampling: 0.0,
            mad: 0.0,
            dt: 0.0,
            duration: 0.0,
            fingerprint: String::new(),
            summary: Summary {
                max_error_last_second: vec![0.0],
                settling_time: Some(0.0),
                settling_threshold: 0.0,
                cost: 0.0,
                final_velocity_master: vec![0.0],
                final_velocity_slaves: vec![vec![0.0]],
                force_residual: 0.0,
                diverged: false,
                diverged_at: Some(0.0),
                divergence_criterion: String::new(),
                end_time: 0.0,
            },
            grants: GrantStats {
                count: 0,
                per_slave: vec![0],
                held_back: 0,
                max_effective_delay: 0.0,
                ungranted: 0,
            },
            faults: FaultReport {
                outages: vec![OutageSpan {
                    robot: String::new(),
                    from_k: 0,
                    to_k: Some(0),
                    from: 0.0,
                    to: Some(0.0),
                }],
                safe_holds: vec![RobotSafeHolds {
                    robot: String::new(),
                    spans: vec![span],
                }],
                ..FaultReport::default()
            },
            certificate_assumptions: vec![BrokenAssumption {
                kind: AssumptionKind::Outage,
                count: 0,
                total_time: Some(0.0),
                text: String::new(),
            }],
            provenance: Some(Provenance {
                transport: String::new(),
                clock: String::new(),
                rt: BTreeMap::from([(String::new(), RtReport::default())]),
                certification: Certification::Certified,
                commit: String::new(),
            }),
        },
        complete: Some(true),
        incomplete: Some(vec![String::new()]),
        processes: Some(Processes(vec![
            ("master".into(), Some(ProcessStats::Robot(robot))),
            ("scheduler".into(), Some(ProcessStats::Scheduler(scheduler))),
        ])),
        hosts: Some(Value::Null),
        clock_offsets: Some(Value::Null),
    };
    // A struct of plain fields and string-keyed maps always converts.
    serde_json::to_value(file).unwrap_or(Value::Null)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::run_dir::{RunDir, RunDirError};
    use std::fs;
    use std::path::PathBuf;

    /// A run directory holding `summary.json` = `v`, removed on drop.
    struct Dir(PathBuf);

    impl Dir {
        fn with(name: &str, v: &Value) -> Self {
            let p = std::env::temp_dir().join(format!("schema-{name}-{}", std::process::id()));
            let _ = fs::remove_dir_all(&p);
            fs::create_dir_all(&p).expect("mkdir");
            let text = serde_json::to_string_pretty(v).expect("json");
            fs::write(p.join("summary.json"), text).expect("write");
            Dir(p)
        }

        fn read(&self) -> Result<SummaryFile, RunDirError> {
            RunDir::open(&self.0).expect("open").summary()
        }
    }

    impl Drop for Dir {
        fn drop(&mut self) {
            let _ = fs::remove_dir_all(&self.0);
        }
    }

    fn template() -> SummaryFile {
        serde_json::from_value(summary_template()).expect("the template reads back")
    }

    /// A merged run's summary reads back as written, its processes sorted by stem
    /// and typed by it; `teleop sim`'s, without merge's keys, reads with them `None`
    /// and writes back the same keys.
    #[test]
    fn summaries_of_sim_and_merge_read_back_typed() {
        let mut merged = template();
        let Some(p) = merged.processes.as_mut() else {
            panic!("the template has processes");
        };
        let robot = p.0[0].1.clone();
        p.0.insert(1, ("slave10".into(), None));
        p.0.push(("slave2".into(), robot));
        let dir = Dir::with("merged", &serde_json::to_value(&merged).expect("value"));
        let back = dir.read().expect("reads");
        if let Some(p) = merged.processes.as_mut() {
            p.0.sort_by(|a, b| a.0.cmp(&b.0));
        }
        assert_eq!(back, merged);
        let stems: Vec<&str> = back
            .processes
            .iter()
            .flat_map(|p| &p.0)
            .map(|e| e.0.as_str())
            .collect();
        assert_eq!(stems, ["master", "scheduler", "slave10", "slave2"]);
        assert!(matches!(
            back.processes.as_ref().map(|p| &p.0[1].1),
            Some(Some(ProcessStats::Scheduler(_)))
        ));

        let sim = serde_json::to_value(&merged.run).expect("value");
        let dir = Dir::with("sim", &sim);
        let back = dir.read().expect("reads");
        assert_eq!(
            (
                back.complete,
                back.incomplete.as_ref(),
                back.processes.as_ref()
            ),
            (None, None, None)
        );
        assert_eq!(back.run, merged.run);
        assert_eq!(serde_json::to_value(&back).expect("value"), sim);
    }

    /// A value of the wrong type is named by its path, however deep and through
    /// the flattened fields; a missing field by the object it belongs in.
    #[test]
    fn a_mistyped_field_is_named_with_its_file() {
        let good = summary_template();
        for (pointer, bad, field) in [
            ("/cost", Value::from("low"), "cost"),
            ("/grants/count", Value::from(-1), "grants.count"),
            (
                "/faults/outages/0/from",
                Value::from("then"),
                "faults.outages[0].from",
            ),
            ("/complete", Value::from(1), "complete"),
            (
                "/processes/master/overruns",
                Value::from("some"),
                "processes.master.overruns",
            ),
            (
                "/processes/scheduler/rejoins/0/k",
                Value::from(0.5),
                "processes.scheduler.rejoins[0].k",
            ),
            (
                "/processes/scheduler/machine/cpuidle/states/0/states/0/latency_us",
                Value::from("deep"),
                "processes.scheduler.machine.cpuidle.states[0].states[0].latency_us",
            ),
            (
                "/processes/master/latency/wake/p50",
                Value::from("x"),
                "processes.master.latency.wake.p50",
            ),
        ] {
            let mut v = good.clone();
            *v.pointer_mut(pointer).expect(pointer) = bad;
            let dir = Dir::with("mistyped", &v);
            let e = dir.read().expect_err(pointer);
            assert!(
                matches!(&e, RunDirError::Schema { field: f, .. } if f == field),
                "{pointer}: {e}"
            );
            let shown = e.to_string();
            assert!(
                shown.contains("summary.json: field `") && shown.contains(field),
                "{shown}"
            );
        }

        // Under a stem the template lacks, a robot's stats stand in.
        let mut v = good.clone();
        let master = v["processes"]["master"].clone();
        v["processes"]["slave3.r1"] = master;
        v["processes"]["slave3.r1"]["ended"] = Value::from(3);
        let e = Dir::with("restart", &v).read().expect_err("mistyped");
        assert!(
            matches!(&e, RunDirError::Schema { field, .. } if field == "processes.slave3.r1.ended"),
            "{e}"
        );

        let mut v = good.clone();
        v["faults"]
            .as_object_mut()
            .expect("faults")
            .remove("lost_packets");
        let e = Dir::with("missing", &v).read().expect_err("missing");
        assert_eq!(e.why(), "field `faults`: missing field `lost_packets`",);
    }

    /// serde_json writes a non-finite number as `null`: such a field reads as NaN,
    /// and a `null` that means `None` stays `None`.
    #[test]
    fn null_numbers_read_as_nan() {
        let mut v = summary_template();
        v["cost"] = Value::Null;
        v["final_velocity_slaves"][0][0] = Value::Null;
        v["settling_time"] = Value::Null;
        let s = Dir::with("nan", &v).read().expect("reads");
        assert!(s.run.summary.cost.is_nan());
        assert!(s.run.summary.final_velocity_slaves[0][0].is_nan());
        assert_eq!(s.run.summary.settling_time, None);
        assert_eq!(s.run.summary.diverged_at, Some(0.0));
    }
}
