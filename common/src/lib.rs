//! The teleoperation core of "Bilateral Teleoperation of Multiple Robots under
//! Scheduling Communication" (Li, Liu, He, Yin, Johansson, Zhang): one master and
//! N ≥ 2 slave manipulators whose slaves share one network slot per sampling instant.
//!
//! Pure: no operating system, no transport, no files but the scenario's own. One
//! module per concept of the paper; the reference simulator [`sim`] composes the
//! robots ([`node`]) and the network ([`network`]) the same way the process testbed
//! does, step function by step function.

pub mod config;
pub mod control;
pub mod delay;
pub mod fault;
pub mod force;
pub mod hash;
pub mod hold;
pub mod link;
pub mod model;
pub mod network;
pub mod node;
pub mod protocol;
pub mod robot_id;
pub mod sim;
pub mod time;
pub mod trace;

pub use robot_id::RobotId;
