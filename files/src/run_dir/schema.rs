//! Which field of a JSON file does not fit its type.
//!
//! serde names a missing field but not where a value of the wrong type sits, and
//! through `#[serde(flatten)]` (which `summary.json`'s types use) not even the line.
//! So the field is found by substitution: with the value at one place replaced by
//! the value a well-formed file has there, does the file still fail the same way?
//! If not, the fault is at that place or inside it, and the search goes on inside.

use crate::grants::OutageSpan;
use crate::hdr::LatencySummary;
use crate::stats::{Refused, Rejoin, RobotStats, SchedulerStats};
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
    'deeper: loop {
        let Some(here) = file.pointer(&pointer) else {
            break;
        };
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
        safe_holds: vec![span.clone()],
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
        },
        complete: Some(true),
        incomplete: Some(vec![String::new()]),
        processes: Some(Processes(vec![
            ("master".into(), Some(ProcessStats::Robot(robot))),
            ("scheduler".into(), Some(ProcessStats::Scheduler(scheduler))),
        ])),
    };
    // A struct of plain fields and string-keyed maps always converts.
    serde_json::to_value(file).unwrap_or(Value::Null)
}
