//! The process testbed's runtime: what touches the operating system or the wire.
//! The robots' and the network's behaviour is the pure core's
//! ([`teleop_common`]); this crate carries it across processes.
//!
//! | module | what |
//! |---|---|
//! | [`wire`] | the payloads and their encoding, beside their decoding |
//! | [`transport`] | iceoryx2 and UDP behind one publisher/subscriber type; QoS; ports; clean-up |
//! | [`timing`] | CLOCK_MONOTONIC, absolute-deadline sleeps, timer slack |
//! | [`late`] | each late wake-up's run-queue wait (`--attribute-late`) |
//! | [`rt`] | real-time set-up (SCHED_FIFO, affinity, mlockall, dma-latency) |
//! | [`doctor`] | what the machine offers a real-time loop (`teleop doctor`, `machine` in the scheduler's stats) |
//! | [`jitter`] | the latency recorder of the loops |
//! | [`args`], [`error`] | the process flags; why a process stops, and its exit code |
//! | [`clock`] | the clock seam: real time or lockstep, one robot loop for both |
//! | [`robot`] | the robot process runtime |
//! | [`telemetry`] | the live view's second: gathered by the scheduler, read by `teleop top` |

pub mod args;
pub mod clock;
pub mod doctor;
pub mod error;
pub mod jitter;
pub mod late;
pub mod pending;
pub mod robot;
pub mod rt;
pub mod scheduler;
pub mod telemetry;
pub mod timing;
pub mod transport;
pub mod wire;

/// What every process of the testbed does first: iceoryx2 logs warnings and errors
/// only, unless `IOX2_LOG_LEVEL` says otherwise.
pub fn init() {
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Warn);
}
