//! `summary.json`: what `teleop sim` and `teleop merge` conclude of a run.

use crate::assumptions::BrokenAssumption;
use crate::grants::{GrantLog, OutageSpan};
use crate::provenance::Provenance;
use crate::stats::{RobotStats, SchedulerStats};
use serde::de::{MapAccess, Visitor};
use serde::ser::SerializeMap;
use serde::{Deserialize, Serialize};
use std::path::Path;
use teleop_common::config::Scenario;
use teleop_common::fault::Fault;
use teleop_common::link::RobotSafeHolds;
use teleop_common::trace::Summary;

/// The faults of a run in `summary.json`: what was injected and what the links did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct FaultReport {
    /// Packets lost by injection.
    pub lost_packets: usize,
    /// Delays replaced by a spike.
    pub delay_spikes: usize,
    /// Whether the run left an assumption the stability certificate rests on:
    /// true exactly when `summary.json`'s `certificate_assumptions` is not empty
    /// (set by [`RunSummary::new`]; a delay past MAD, a lost packet, an ungranted
    /// instant, an outage, a safe hold, a process death or restart, an overrun). In
    /// the files of builds before the list: some effective delay exceeded MAD.
    pub outside_certified: bool,
    /// When the network counted a robot as lost.
    pub outages: Vec<OutageSpan>,
    /// When robots were in safe hold.
    pub safe_holds: Vec<RobotSafeHolds>,
}

impl FaultReport {
    /// The report of a grant log and the robots' safe-hold spans;
    /// `outside_certified` is left false for [`RunSummary::new`] to set from the
    /// list of broken assumptions.
    pub fn new(s: &Scenario, log: &GrantLog, safe_holds: Vec<RobotSafeHolds>) -> Self {
        let r = log.records();
        FaultReport {
            lost_packets: r.iter().filter(|x| x.grant.fault == Fault::Loss).count(),
            delay_spikes: r.iter().filter(|x| x.grant.fault == Fault::Spike).count(),
            outside_certified: false,
            outages: log.outages(s.sampling_ns()),
            safe_holds: safe_holds
                .into_iter()
                .filter(|h| !h.spans.is_empty())
                .collect(),
        }
    }
}

/// Statistics of the grants in `summary.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GrantStats {
    /// Sampling instants granted.
    pub count: usize,
    /// Grants per slave, slave 1 first.
    pub per_slave: Vec<u64>,
    /// Packets held back by the in-order rule (t_k > s_k + T_k).
    pub held_back: usize,
    /// Largest effective delay t_k − s_k of a delivered packet (s).
    pub max_effective_delay: f64,
    /// Instants at which no slave was grantable.
    pub ungranted: usize,
}

impl GrantStats {
    /// Statistics of a log.
    pub fn of(log: &GrantLog, slaves: usize) -> Self {
        let r = log.records();
        GrantStats {
            count: r.len(),
            per_slave: log.per_slave(slaves),
            held_back: r
                .iter()
                .filter(|x| x.grant.arrival_ns > x.grant.s_k_ns + x.grant.delay_ns)
                .count(),
            max_effective_delay: r
                .iter()
                .filter(|x| x.grant.fault != Fault::Loss)
                .map(|x| teleop_common::time::ns_to_secs(x.grant.arrival_ns - x.grant.s_k_ns))
                .fold(0.0, f64::max),
            ungranted: r.iter().filter(|x| x.grant.slave.is_none()).count(),
        }
    }
}

/// `summary.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunSummary {
    /// Scenario name.
    pub scenario: String,
    /// `rr` or `tod`.
    pub protocol: String,
    /// N.
    pub slaves: usize,
    /// n.
    pub dof: usize,
    /// h (s).
    pub sampling: f64,
    /// MAD (s).
    pub mad: f64,
    /// dt (s).
    pub dt: f64,
    /// Requested duration (s).
    pub duration: f64,
    /// The scenario's fingerprint (hex).
    pub fingerprint: String,
    /// Tracking results.
    #[serde(flatten, deserialize_with = "nan_for_null::summary")]
    pub summary: Summary,
    /// Grant statistics.
    pub grants: GrantStats,
    /// Injected faults, lost links and safe holds.
    pub faults: FaultReport,
    /// Every assumption of Theorems 1–2 the run broke ([`crate::assumptions`]):
    /// empty for a run inside its certificate; absent (read as empty) in the files
    /// of older builds, whose `faults.outside_certified` is the delays' alone.
    #[serde(default)]
    pub certificate_assumptions: Vec<BrokenAssumption>,
    /// What produced the run: transport, clock, real-time set-up, certification,
    /// build; `None` in the files of older builds.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub provenance: Option<Provenance>,
}

impl RunSummary {
    /// Assembles the summary of a run of `s` that broke `assumptions`:
    /// `faults.outside_certified` is whether it broke any.
    pub fn new(
        s: &Scenario,
        summary: Summary,
        grants: GrantStats,
        mut faults: FaultReport,
        assumptions: Vec<BrokenAssumption>,
    ) -> Self {
        faults.outside_certified = !assumptions.is_empty();
        RunSummary {
            scenario: s.name.clone(),
            protocol: s.protocol.to_string(),
            slaves: s.n_slaves(),
            dof: s.dof,
            sampling: s.sampling,
            mad: s.mad,
            dt: s.dt,
            duration: s.duration,
            fingerprint: format!("{:016x}", s.fingerprint()),
            summary,
            grants,
            faults,
            certificate_assumptions: assumptions,
            provenance: None,
        }
    }

    /// The same summary with its provenance.
    pub fn with_provenance(mut self, p: Provenance) -> Self {
        self.provenance = Some(p);
        self
    }

    /// Writes it as pretty JSON.
    pub fn write(&self, path: &Path) -> std::io::Result<()> {
        crate::write_json(path, self)
    }
}

/// One process's stats as `summary.json` copies them: a robot's or the scheduler's.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(untagged)]
pub enum ProcessStats {
    /// `<role>.stats.json` of a robot process (a restart's too).
    Robot(RobotStats),
    /// `scheduler.stats.json`.
    Scheduler(SchedulerStats),
}

/// The `processes` of a merged run's `summary.json`: each process's stats under its
/// file stem (`master`, `slave2`, `scheduler`, `slave2.r1`), `None` for a process
/// that left no stats file. The stem says which type the stats have: `scheduler`
/// the scheduler's, any other a robot's. Written in the list's order (`teleop
/// merge`'s: master, slaves, scheduler, restarts); [`crate::run_dir::RunDir::summary`]
/// reads them back sorted by stem, so a reader orders them as it shows them.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Processes(pub Vec<(String, Option<ProcessStats>)>);

impl Serialize for Processes {
    /// A JSON object in the list's order (a map type would sort `slave10` before
    /// `slave2`).
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut m = s.serialize_map(Some(self.0.len()))?;
        for (stem, stats) in &self.0 {
            m.serialize_entry(stem, stats)?;
        }
        m.end()
    }
}

impl<'de> Deserialize<'de> for Processes {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Visit;
        impl<'de> Visitor<'de> for Visit {
            type Value = Processes;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("an object of process stats by stem")
            }
            fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Processes, A::Error> {
                let mut out = Vec::new();
                while let Some(stem) = map.next_key::<String>()? {
                    let stats = if stem == SCHEDULER {
                        map.next_value::<Option<SchedulerStats>>()?
                            .map(ProcessStats::Scheduler)
                    } else {
                        map.next_value::<Option<RobotStats>>()?
                            .map(ProcessStats::Robot)
                    };
                    out.push((stem, stats));
                }
                Ok(Processes(out))
            }
        }
        d.deserialize_map(Visit)
    }
}

/// The stem of the scheduler's files.
const SCHEDULER: &str = "scheduler";

/// `summary.json` as either writer leaves it: `teleop sim`'s [`RunSummary`], and
/// after `teleop merge` also whether the run is complete and each process's stats
/// (the fields `teleop sim` does not write are `None`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SummaryFile {
    /// What both write, first and in `teleop sim`'s order.
    #[serde(flatten)]
    pub run: RunSummary,
    /// Whether every expected file was there and long enough.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub complete: Option<bool>,
    /// The files that were missing, short or malformed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub incomplete: Option<Vec<String>>,
    /// Each process's `<stem>.stats.json`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub processes: Option<Processes>,
    /// Across hosts: the transport and each process's host (`hosts.json`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hosts: Option<serde_json::Value>,
    /// Across hosts: each robot's estimate of the scheduler's clock.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub clock_offsets: Option<serde_json::Value>,
}

/// Reading [`Summary`] back with `null` for NaN: serde_json writes a non-finite
/// number as `null` (a diverged run's last state can be one), so a number field
/// that is `null` reads as NaN; an `Option` that is `null` stays `None`.
mod nan_for_null {
    use serde::de::{self, DeserializeSeed, IntoDeserializer, MapAccess, SeqAccess, Visitor};
    use serde::{Deserialize, Deserializer};
    use serde_json::Value;
    use teleop_common::trace::Summary;

    /// The flattened fields, read as a [`Summary`].
    pub fn summary<'de, D: Deserializer<'de>>(d: D) -> Result<Summary, D::Error> {
        let v = Value::deserialize(d)?;
        Summary::deserialize(NanForNull(&v)).map_err(de::Error::custom)
    }

    /// A JSON value read with `null` as NaN where a number is expected.
    struct NanForNull<'a>(&'a Value);

    impl<'de, 'a> Deserializer<'de> for NanForNull<'a> {
        type Error = serde_json::Error;

        fn deserialize_any<V: Visitor<'de>>(self, v: V) -> Result<V::Value, Self::Error> {
            match self.0 {
                Value::Array(a) => v.visit_seq(Seq(a.iter())),
                Value::Object(m) => v.visit_map(Entries(m.iter(), None)),
                other => other.clone().deserialize_any(v),
            }
        }

        fn deserialize_f64<V: Visitor<'de>>(self, v: V) -> Result<V::Value, Self::Error> {
            match self.0 {
                Value::Null => v.visit_f64(f64::NAN),
                other => other.clone().deserialize_f64(v),
            }
        }

        fn deserialize_option<V: Visitor<'de>>(self, v: V) -> Result<V::Value, Self::Error> {
            match self.0 {
                Value::Null => v.visit_none(),
                _ => v.visit_some(self),
            }
        }

        serde::forward_to_deserialize_any! {
            bool i8 i16 i32 i64 i128 u8 u16 u32 u64 u128 f32 char str string bytes
            byte_buf unit unit_struct newtype_struct seq tuple tuple_struct map struct
            enum identifier ignored_any
        }
    }

    struct Seq<'a>(std::slice::Iter<'a, Value>);

    impl<'de, 'a> SeqAccess<'de> for Seq<'a> {
        type Error = serde_json::Error;

        fn next_element_seed<T: DeserializeSeed<'de>>(
            &mut self,
            seed: T,
        ) -> Result<Option<T::Value>, Self::Error> {
            self.0
                .next()
                .map(|x| seed.deserialize(NanForNull(x)))
                .transpose()
        }
    }

    /// A map's entries, and the value of the key last handed out.
    struct Entries<'a>(serde_json::map::Iter<'a>, Option<&'a Value>);

    impl<'de, 'a> MapAccess<'de> for Entries<'a> {
        type Error = serde_json::Error;

        fn next_key_seed<K: DeserializeSeed<'de>>(
            &mut self,
            seed: K,
        ) -> Result<Option<K::Value>, Self::Error> {
            let Some((k, x)) = self.0.next() else {
                return Ok(None);
            };
            self.1 = Some(x);
            seed.deserialize(k.as_str().into_deserializer()).map(Some)
        }

        fn next_value_seed<V: DeserializeSeed<'de>>(
            &mut self,
            seed: V,
        ) -> Result<V::Value, Self::Error> {
            match self.1.take() {
                Some(x) => seed.deserialize(NanForNull(x)),
                None => Err(de::Error::custom("a value without its key")),
            }
        }
    }
}
