//! `<role>.stats.json`: what each process of the testbed reports of its run, written
//! by the process runtimes and read back, typed, by every reader of a run directory.

use crate::hdr::LatencySummary;
use crate::machine::MachineReport;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use teleop_common::link::SafeHoldSpan;

/// What a robot process reports in `<role>.stats.json` (`<role>.r<n>.stats.json`
/// after its n-th restart).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RobotStats {
    /// `master` or `slave<i>`.
    pub role: String,
    /// `realtime` or `lockstep`.
    pub clock: String,
    /// `--transport`: `iceoryx2`, `udp` or `iceoryx2+zenoh`; empty in runs before it.
    #[serde(default)]
    pub transport: String,
    /// Times this robot joined the session before this process (0: from the start).
    pub incarnation: u32,
    /// First step this process ran (0, or where it rejoined).
    pub first_step: i64,
    /// Steps run: the last step run + 1.
    pub steps: i64,
    /// `finished`, `stopped` (signal or Stop) or `link-lost` (safe hold past the
    /// grace period).
    pub ended: String,
    /// When this robot held safely because its link was lost (s).
    pub safe_holds: Vec<SafeHoldSpan>,
    /// Cycles that woke after the next cycle's deadline.
    pub overruns: u64,
    /// Steps integrated with the held torque because the loop was late.
    pub missed_steps: u64,
    /// Largest wake-up latency (ns), real time only.
    pub max_wake_latency_ns: i64,
    /// Deliveries applied.
    pub deliveries: u64,
    /// Deliveries refused as not newer than the hold.
    pub stale_deliveries: u64,
    /// Samples published.
    pub samples: u64,
    /// Whether the run was stopped early (signal or Stop).
    pub stopped_early: bool,
    /// Real time: the scheduler's clock minus ours (ns), estimated before the first
    /// hello (`runtime/src/clock/offset.rs`); applied to the session epoch only when
    /// larger than its uncertainty; 0 in lockstep.
    #[serde(default)]
    pub clock_offset_ns: i64,
    /// Half the best round trip of the estimate (ns): the offset's error bound.
    #[serde(default)]
    pub clock_uncertainty_ns: Option<i64>,
    /// Clock rounds taken, before the first hello and during the run.
    #[serde(default)]
    pub clock_rounds: u32,
    /// The clock the session's times are read on: `monotonic` (each robot estimates
    /// its offset to the scheduler's), `realtime` or `tai` (the hosts are taken to be
    /// synchronised, by PTP or chrony: no offset is estimated).
    #[serde(default)]
    pub time_base: String,
    /// Real time: the offset's drift over the run (ns per s: parts per billion),
    /// from the first to the last window estimate of the in-run rounds (one round a
    /// second, ten to a window); `None` when the run was too short for two windows.
    #[serde(default)]
    pub clock_drift_ppb: Option<f64>,
    /// The drift's error bound (ppb): the two estimates' uncertainties over the time
    /// between them.
    #[serde(default)]
    pub clock_drift_uncertainty_ppb: Option<f64>,
    /// Real time: times the run's rounds moved the applied offset (a new estimate
    /// outside the applied one's uncertainty).
    #[serde(default)]
    pub clock_resyncs: u32,
    /// Real time: deliveries applied at a step after the first at or after their
    /// t_k (received after t_k, or the loop was behind).
    #[serde(default)]
    pub late_deliveries: u64,
    /// Real time: the largest effective delay, applied − s_k, of a delivery (ns).
    #[serde(default)]
    pub max_effective_delay_ns: Option<i64>,
    /// Real time: deliveries whose effective delay exceeded MAD.
    #[serde(default)]
    pub over_mad_deliveries: u64,
    /// Real-time set-up in effect.
    pub rt: RtReport,
    /// Real time: the loop thread's id (the kernel's pid of the task), what a
    /// kernel trace names it by; absent in lockstep and in runs before it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub loop_tid: Option<i32>,
    /// The kernel's counters of the loop's thread over the session (real time;
    /// absent where /proc does not have them, and in runs before them).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sched: Option<SchedCounters>,
    /// Latency percentiles (ns), real time only: `wake` (wake-up minus deadline),
    /// `exec` (cycle work), `period` (wake to wake), `pickup` (the scheduler's
    /// send of a delivery to our taking it at our next step: transport plus the wait
    /// for the step; `transport` in runs before it), `delay` (a delivery's effective delay, applied
    /// − s_k).
    pub latency: BTreeMap<String, LatencySummary>,
}

/// `scheduler.stats.json`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SchedulerStats {
    pub role: String,
    pub clock: String,
    /// `--transport`, as a robot's; empty in runs before it.
    #[serde(default)]
    pub transport: String,
    pub grants: usize,
    /// Largest lateness of a send (ns), real time only: the deliveries of s_k leave
    /// right after its grant, so this is the send minus s_k (waiting for the samples
    /// included).
    pub max_delivery_lateness_ns: i64,
    /// Sampling instants at which some robot's sample was missing (real time).
    pub missing_samples: u64,
    /// Robots that did not report Done before the scheduler gave up (robots lost at
    /// the end are not waited for, and listed in `lost_at_end`).
    pub unfinished: Vec<String>,
    /// Robots the network counted as lost when the session ended.
    pub lost_at_end: Vec<String>,
    /// Robots that rejoined the running session (a restarted process each).
    pub rejoins: Vec<Rejoin>,
    /// Processes refused during the session (another scenario or build).
    pub refused: Vec<Refused>,
    pub stopped_early: bool,
    /// Real-time set-up in effect.
    pub rt: RtReport,
    /// Latency percentiles (ns), real time only: `lateness` (the send of s_k's
    /// deliveries minus s_k) and `transport` (a robot's publish of a sample to our take: the scheduler takes at once,
    /// so this is the transport's latency).
    pub latency: BTreeMap<String, LatencySummary>,
    /// What the machine offered a real-time loop (`teleop doctor`), probed once at
    /// start-up, before the real-time set-up; `None` in the files of older builds.
    /// Boxed: the report is ten times the size of the rest.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub machine: Option<Box<MachineReport>>,
}

/// A robot process that joined the running session.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Rejoin {
    pub robot: String,
    pub pid: u32,
    pub incarnation: u32,
    /// Sampling instant k at which its hello was answered.
    pub k: u64,
}

/// A process refused while the session ran.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Refused {
    pub pid: u32,
    pub reason: String,
}

/// What the kernel counted for a loop's thread over the session
/// (`/proc/thread-self/schedstat` and `/proc/thread-self/sched`): where its
/// wake-up latency went. A wake-up's latency is the timer's delivery (the host, on
/// a VM) plus leaving idle plus the wait on the run queue behind another task;
/// the kernel counts the last one, `runqueue_wait_ns`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct SchedCounters {
    /// Time on a CPU (ns).
    pub run_ns: u64,
    /// Time runnable but waiting for a CPU (ns): behind another of our processes,
    /// the load, or a kernel thread.
    pub runqueue_wait_ns: u64,
    /// Times it was put on a CPU.
    pub timeslices: u64,
    /// Switches away because it slept (one per cycle).
    pub voluntary_switches: u64,
    /// Switches away because something preempted it mid-cycle.
    pub involuntary_switches: u64,
    /// Wake-ups on another CPU than the last (cross-CPU wake-ups).
    pub migrations: u64,
}

/// What was in effect, recorded in `<role>.stats.json`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RtReport {
    /// The `--rt-profile` (`none`, `soft`, `strict`); empty in runs before it.
    #[serde(default)]
    pub profile: String,
    /// `SCHED_FIFO <prio>` or `SCHED_OTHER`.
    pub policy: String,
    /// Pinned CPU, if any.
    pub cpu: Option<usize>,
    /// Whether all memory is locked.
    pub mlockall: bool,
    /// Whether `/dev/cpu_dma_latency` is held at 0.
    pub dma_latency_zero: bool,
    /// Timer slack of the loop's thread (ns).
    pub timer_slack_ns: u64,
    /// The phase of the loop's deadlines within the period (ns; staggered
    /// deadlines), 0 when every robot wakes at the same instant.
    #[serde(default)]
    pub phase_ns: i64,
    /// One line per request that could not be met.
    pub failures: Vec<String>,
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A `scheduler.stats.json` of a build before `machine` reads with `machine`
    /// `None`, and one without a report is written without the key, as before.
    #[test]
    fn scheduler_stats_without_machine_read_and_write_as_before() {
        let old = SchedulerStats {
            role: "scheduler".into(),
            ..SchedulerStats::default()
        };
        let v = serde_json::to_value(&old).expect("json");
        assert!(v.get("machine").is_none(), "{v}");
        let back: SchedulerStats = serde_json::from_value(v).expect("reads");
        assert_eq!(back, old);

        let new = SchedulerStats {
            machine: Some(Box::new(MachineReport::template())),
            ..old
        };
        let v = serde_json::to_value(&new).expect("json");
        let back: SchedulerStats = serde_json::from_value(v).expect("reads");
        assert_eq!(back, new);
    }
}
