//! The process testbed's runtime: what touches the operating system or the wire.
//! The robots' and the network's behaviour is the pure core's
//! ([`teleop_common`]); this crate carries it across processes.

pub mod ipc;
pub mod jitter;
pub mod process;
pub mod rt;
pub mod timing;
pub mod udp;
