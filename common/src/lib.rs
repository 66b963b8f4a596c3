//! The teleoperation core of "Bilateral Teleoperation of Multiple Robots under
//! Scheduling Communication" (Li, Liu, He, Yin, Johansson, Zhang): one master and
//! N ≥ 2 slave manipulators whose slaves share one network slot per sampling instant.
//!
//! One module per concept of the paper; the reference simulator [`sim`] composes them
//! the same way the process testbed does, step function by step function.

#[cfg(feature = "cli")]
pub mod cli;
pub mod config;
pub mod control;
pub mod delay;
pub mod fault;
pub mod force;
pub mod hold;
#[cfg(feature = "ipc")]
pub mod ipc;
#[cfg(feature = "jitter")]
pub mod jitter;
pub mod link;
pub mod model;
pub mod network;
#[cfg(feature = "process")]
pub mod process;
pub mod protocol;
pub mod record;
#[cfg(feature = "ipc")]
pub mod rt;
pub mod sim;
#[cfg(feature = "ipc")]
pub mod timing;
pub mod trace;
#[cfg(feature = "ipc")]
pub mod udp;
