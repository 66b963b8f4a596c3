//! `summary.json`: what `teleop sim` and `teleop merge` conclude of a run.

use crate::grants::{GrantLog, OutageSpan};
use serde::{Deserialize, Serialize};
use std::path::Path;
use teleop_common::config::Scenario;
use teleop_common::fault::Fault;
use teleop_common::link::RobotSafeHolds;
use teleop_common::time::secs_to_ns;
use teleop_common::trace::Summary;

/// The faults of a run in `summary.json`: what was injected and what the links did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct FaultReport {
    /// Packets lost by injection.
    pub lost_packets: usize,
    /// Delays replaced by a spike.
    pub delay_spikes: usize,
    /// Whether some effective delay exceeded MAD (a spike, or the queue behind one):
    /// the run left the assumptions the stability certificate rests on.
    pub outside_certified: bool,
    /// When the network counted a robot as lost.
    pub outages: Vec<OutageSpan>,
    /// When robots were in safe hold.
    pub safe_holds: Vec<RobotSafeHolds>,
}

impl FaultReport {
    /// The report of a grant log and the robots' safe-hold spans.
    pub fn new(s: &Scenario, log: &GrantLog, safe_holds: Vec<RobotSafeHolds>) -> Self {
        let r = log.records();
        let mad_ns = secs_to_ns(s.mad);
        FaultReport {
            lost_packets: r.iter().filter(|x| x.grant.fault == Fault::Loss).count(),
            delay_spikes: r.iter().filter(|x| x.grant.fault == Fault::Spike).count(),
            outside_certified: r.iter().any(|x| {
                x.grant.fault != Fault::Loss && x.grant.arrival_ns - x.grant.s_k_ns > mad_ns
            }),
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
                .map(|x| (x.grant.arrival_ns - x.grant.s_k_ns) as f64 * 1e-9)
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
    #[serde(flatten)]
    pub summary: Summary,
    /// Grant statistics.
    pub grants: GrantStats,
    /// Injected faults, lost links and safe holds.
    pub faults: FaultReport,
}

impl RunSummary {
    /// Assembles the summary of a run of `s`.
    pub fn new(s: &Scenario, summary: Summary, grants: GrantStats, faults: FaultReport) -> Self {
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
        }
    }

    /// Writes it as pretty JSON.
    pub fn write(&self, path: &Path) -> std::io::Result<()> {
        crate::write_json(path, self)
    }
}
