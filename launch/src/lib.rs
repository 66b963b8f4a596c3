//! The launcher of the process testbed: [`testbed::Testbed`] starts, signals,
//! restarts and reaps the scheduler, the master and the slaves (the launcher, the
//! soak and the end-to-end tests share it); [`run`] is `teleop-launch run`
//! (`scripts/run.sh`), [`soak`] is `teleop-launch soak` (`scripts/soak.sh`) with its
//! seeded fault [`schedule`] and [`rss`] sampling; [`live`] is the run's status
//! line on the terminal.

pub mod hosts;
pub mod kernel_trace;
pub mod layout;
pub mod live;
pub mod netns;
pub mod rss;
pub mod run;
pub mod schedule;
pub mod signal;
pub mod soak;
pub mod testbed;

pub use signal::Signal;
pub use testbed::{Captured, LaunchError, LogNaming, Output, ProcResult, Role, Spec, Testbed};
