//! The flags every process of the testbed takes besides the scenario's, resolved
//! once into what the runtimes use.

use crate::rt::{Place, RtFlags, RtProfile, RtRequest};
use crate::transport::Transport;
use crate::wire::{ClockMode, TimeBase};
use std::path::PathBuf;
use teleop_cli::ScenarioArgs;

/// The longest `--join-timeout` (s): a process that waits longer for its peers is
/// waiting for something that is not coming.
pub const MAX_JOIN_TIMEOUT_S: f64 = 3600.0;

/// Parses `--join-timeout`: a finite number of seconds in (0, [`MAX_JOIN_TIMEOUT_S`]],
/// so that NaN, ∞, 0 or a negative wait are refused once, here, and every later use
/// (`* 1e9` into ns) is in range.
pub fn join_timeout(s: &str) -> Result<f64, String> {
    let v: f64 = s.trim().parse().map_err(|e| format!("{e}"))?;
    if v.is_finite() && v > 0.0 && v <= MAX_JOIN_TIMEOUT_S {
        Ok(v)
    } else {
        Err(format!(
            "allowed: a finite number of seconds in (0, {MAX_JOIN_TIMEOUT_S}]"
        ))
    }
}

/// Flags every process of the testbed takes besides the scenario's.
#[derive(Debug, Clone, clap::Args)]
pub struct ProcessArgs {
    /// Scenario and overrides, as for `teleop sim`.
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// Run prefix: the iceoryx2 services are `teleop/<PREFIX>/…`. All processes of
    /// a run must share it; `scripts/run.sh` picks a unique one per run.
    #[arg(long, default_value = "teleop", value_name = "PREFIX")]
    pub prefix: String,
    /// Run directory, shared by all processes of a run.
    #[arg(long, default_value = "runs/latest", value_name = "DIR")]
    pub out: PathBuf,
    /// realtime (1/dt deadlines) or lockstep (event-driven, bit-identical to teleop sim).
    #[arg(long, value_enum, default_value = "realtime")]
    pub clock: ClockMode,
    /// The clock s_k, t_k and every latency are read on: monotonic (each host its
    /// own; the robots estimate their offset to the scheduler's), realtime or tai
    /// (hosts synchronised by PTP or chrony; no offset estimated). Every process of
    /// a run must use the same.
    #[arg(long, value_enum, default_value = "monotonic")]
    pub time_base: TimeBase,
    /// Seconds to wait for the other processes before giving up (at most an hour).
    #[arg(long, default_value_t = 30.0, value_name = "S", allow_negative_numbers = true,
          value_parser = join_timeout)]
    pub join_timeout: f64,
    /// Real-time set-up: none (timer slack only), soft (also CPU affinity and
    /// staggered deadlines: no privilege needed) or strict (also SCHED_FIFO, robots
    /// above the scheduler, mlockall, /dev/cpu_dma_latency 0). Each process lays
    /// itself out from its place in the run; the flags below win over it.
    #[arg(long, value_enum, default_value = "none", value_name = "PROFILE")]
    pub rt_profile: RtProfile,
    /// Robots: each loop's deadlines at its own phase within the period (robot r of
    /// R at r·dt/R) instead of all at once; part of soft and strict.
    #[arg(long)]
    pub stagger: bool,
    /// Robots: attribute every wake-up later than 100 µs (its run-queue wait, its
    /// CPU before and after) in `<role>.late.csv`; one /proc read per cycle.
    #[arg(long)]
    pub attribute_late: bool,
    /// Run the loop under SCHED_FIFO at this priority (1–99; needs privilege).
    #[arg(long, value_name = "PRIO", value_parser = clap::value_parser!(i32).range(1..=99))]
    pub fifo: Option<i32>,
    /// Pin the process to this CPU.
    #[arg(long, value_name = "N")]
    pub cpu: Option<usize>,
    /// Lock all memory (no page faults in the loop).
    #[arg(long)]
    pub mlockall: bool,
    /// Hold /dev/cpu_dma_latency at 0 µs for the run.
    #[arg(long)]
    pub dma_latency: bool,
    /// No live status line (the scheduler prints one per second otherwise).
    #[arg(long)]
    pub quiet: bool,
    /// iceoryx2 (shared memory) or udp (loopback datagrams, the baseline).
    #[arg(long, value_enum, default_value = "iceoryx2")]
    pub transport: Transport,
    /// Robots write every K-th step to their trace (long soaks); `teleop merge` needs
    /// every step.
    #[arg(long, default_value_t = 1, value_name = "K", value_parser = clap::value_parser!(i64).range(1..))]
    pub trace_every: i64,
}

impl ProcessArgs {
    /// The real-time set-up these flags ask for, for the process at `place` with
    /// integration step `dt_ns` (see [`crate::rt::plan`]).
    pub fn rt_request(&self, place: Place, dt_ns: i64) -> RtRequest {
        let flags = RtFlags {
            fifo: self.fifo,
            cpu: self.cpu,
            mlockall: self.mlockall,
            dma_latency: self.dma_latency,
            stagger: self.stagger,
        };
        crate::rt::plan(
            self.rt_profile,
            flags,
            place,
            &crate::rt::allowed_cpus(),
            dt_ns,
        )
    }

    /// `--join-timeout` in ns.
    pub fn join_timeout_ns(&self) -> i64 {
        (self.join_timeout * 1e9) as i64
    }
}
