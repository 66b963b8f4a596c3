//! The payloads of the run's services, as they lie in shared memory and on the
//! wire: `#[repr(C)]`, little-endian, 8-byte aligned, no padding (every gap is an
//! explicit `reserved` field), each with a fixed iceoryx2 type name so that its Rust
//! path does not decide whether two processes can talk. What the fields mean, and
//! how to build and read them, is in [`super::codec`].

use super::MAX_DOF;
use iceoryx2::prelude::ZeroCopySend;

/// Common header of samples and deliveries.
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[type_name("teleop.Header")]
#[repr(C)]
pub struct Header {
    /// Sampling index k.
    pub k: u64,
    /// s_k, ns after the session epoch.
    pub s_k_ns: i64,
    /// CLOCK_MONOTONIC when the sender published this message (ns).
    pub send_ns: i64,
    /// 0 master, i ≥ 1 slave i, `u32::MAX` the scheduler.
    pub sender: u32,
    /// Zero.
    pub reserved: u32,
}

/// A robot's sample q(s_k), robot → scheduler (`samples`).
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("teleop.SampleMsg")]
#[repr(C)]
pub struct SampleMsg {
    /// k, s_k, send time, sender (0 master, i slave i).
    pub header: Header,
    /// Integration step of the sample, s_k / dt.
    pub step: i64,
    /// Joints used in `q`.
    pub dof: u32,
    /// Zero.
    pub reserved: u32,
    /// q_m(s_k) or q_si(s_k) (rad), the first `dof` entries.
    pub q: [f64; MAX_DOF],
}

/// A delivery at t_k, scheduler → master (`deliver-master`: the granted slave's
/// q_si(s_k)) or scheduler → slaves (`deliver-slaves`: q_m(s_k)).
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[type_name("teleop.DeliveryMsg")]
#[repr(C)]
pub struct DeliveryMsg {
    /// k, s_k, send time, sender = scheduler.
    pub header: Header,
    /// Granted slave, 1-based; 0 when no slave was live (the master's message then
    /// carries nothing to apply).
    pub slave: u32,
    /// Joints used in `q`.
    pub dof: u32,
    /// Intended arrival t_k, ns after the epoch.
    pub intended_ns: i64,
    /// In lockstep, the step at which it takes effect; in real time, the step the
    /// scheduler expected (robots apply it when it arrives).
    pub apply_step: i64,
    /// [`super::MASTER_FRESH`] or 0.
    pub flags: u32,
    /// Slave (1-based) an outage cuts off at s_k, which must ignore this message; 0
    /// for none.
    pub cut: u32,
    /// Bit i − 1 set: slave i is not lost at s_k and takes part in the master's
    /// average.
    pub members: u64,
    /// The sample (rad), the first `dof` entries.
    pub q: [f64; MAX_DOF],
}

/// Run control, scheduler → robots (`control`).
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("teleop.ControlMsg")]
#[repr(C)]
pub struct ControlMsg {
    /// Increases with every message.
    pub seq: u64,
    /// [`super::Command`] as u32.
    pub command: u32,
    /// [`super::ClockMode`] as u32.
    pub mode: u32,
    /// Session epoch: CLOCK_MONOTONIC (ns) of step 0 in real time, 0 in lockstep.
    pub epoch_ns: i64,
    /// Fingerprint of the scheduler's scenario.
    pub fingerprint: u64,
    /// [`super::PAYLOAD_LAYOUT`] of the scheduler's build.
    pub layout: u64,
    /// Lockstep: run steps up to (not including) this one.
    pub to_step: i64,
    /// Lockstep: apply deliveries up to this k first (−1: none yet).
    pub deliveries_through: i64,
    /// The robot this message is for (0 master, i slave i), [`super::TARGET_ALL`] for all:
    /// a robot that rejoins a running session gets its own Start.
    pub target: u32,
    /// Start: how many times this robot joined before (0 at the session start); its
    /// files are named `<role>.r<incarnation>.*` after a restart.
    pub incarnation: u32,
    /// The process this message is for (0: any process of `target`): the scheduler's
    /// refusal of a stray process during the run names its pid, so that the robot of
    /// the same role it competes with ignores it.
    pub target_pid: u32,
    /// [`super::TimeBase`] as u32: the clock the epoch and every time are on.
    pub time_base: u32,
    /// Clock: t₁, the request's send time on the robot's clock, echoed (ns).
    pub clock_t1_ns: i64,
    /// Clock: t₂, the request's receive time on the scheduler's clock (ns).
    pub clock_t2_ns: i64,
    /// Clock: t₃, this answer's send time on the scheduler's clock (ns).
    pub clock_t3_ns: i64,
}

/// Status, robot → scheduler (`status`).
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("teleop.StatusMsg")]
#[repr(C)]
pub struct StatusMsg {
    /// 0 master, i slave i.
    pub sender: u32,
    /// [`super::Status`] as u32.
    pub kind: u32,
    /// Fingerprint of the robot's scenario.
    pub fingerprint: u64,
    /// [`super::PAYLOAD_LAYOUT`] of the robot's build.
    pub layout: u64,
    /// Process id.
    pub pid: u32,
    /// Zero.
    pub reserved: u32,
    /// Step reached (acks, done).
    pub step: i64,
    /// CLOCK_MONOTONIC at send (ns).
    pub send_ns: i64,
}

/// A robot's second, robot → scheduler (`reports`): what only the robot measures,
/// for the live view ([`TelemetryMsg`]). Real time only, once a second.
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[type_name("teleop.ReportMsg")]
#[repr(C)]
pub struct ReportMsg {
    /// 0 master, i slave i.
    pub sender: u32,
    /// [`super::REPORT_HOLDING`] or 0.
    pub flags: u32,
    /// The one-second interval the wake-up figures are of, counted from the epoch.
    pub interval: u64,
    /// Wake-up latency over that interval (ns): median, 99th percentile, largest;
    /// −1 when no wake-up was recorded in it.
    pub wake_p50_ns: i64,
    /// See `wake_p50_ns`.
    pub wake_p99_ns: i64,
    /// See `wake_p50_ns`.
    pub wake_max_ns: i64,
    /// Overruns since the robot's process started.
    pub overruns: u64,
    /// The integration step the robot reached.
    pub step: i64,
    /// Process id.
    pub pid: u32,
    /// Zero.
    pub reserved: u32,
}

/// One robot's row of [`TelemetryMsg`].
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[type_name("teleop.TelemetryRow")]
#[repr(C)]
pub struct TelemetryRow {
    /// The robot's last report's wake-up median over its last second (ns), −1 none.
    pub wake_p50_ns: i64,
    /// Its 99th percentile (ns), −1 none.
    pub wake_p99_ns: i64,
    /// Its largest (ns), −1 none.
    pub wake_max_ns: i64,
    /// Overruns of its current process so far.
    pub overruns: u64,
    /// The second (from the epoch, 0 the first) the wake-up figures are of.
    pub interval: u64,
    /// [`super::ROW_LOST`], [`super::ROW_HELD`], [`super::ROW_REPORTED`] or'ed.
    pub state: u32,
    /// pid of its current process (0 before its first report).
    pub pid: u32,
}

/// The run's second, scheduler → anyone (`telemetry`): what `teleop top`, the
/// launcher's status line and `scripts/telemetry.py` show. Real time only, once a
/// second; rows past `robots` are zero.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("teleop.TelemetryMsg")]
#[repr(C)]
pub struct TelemetryMsg {
    /// Increases with every message, from 1.
    pub seq: u64,
    /// The next sampling index k.
    pub k: u64,
    /// Instants granted so far.
    pub grants: u64,
    /// Time since the epoch (ns).
    pub elapsed_ns: i64,
    /// The run's duration (ns).
    pub duration_ns: i64,
    /// Deliveries sent in the last second.
    pub deliveries: u64,
    /// Their mean lateness (ns; 0 with none).
    pub lateness_mean_ns: i64,
    /// Their largest lateness (ns; 0 with none).
    pub lateness_max_ns: i64,
    /// The largest lateness of the run so far (ns).
    pub lateness_run_max_ns: i64,
    /// Rows in use: N + 1 (row 0 the master, row i slave i).
    pub robots: u32,
    /// Zero.
    pub reserved: u32,
    /// Per robot.
    pub rows: [TelemetryRow; super::MAX_SLAVES + 1],
}
