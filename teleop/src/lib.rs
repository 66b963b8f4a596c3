//! The testbed's offline front-end: the reference simulator, the scenario
//! catalogue, merging and checking testbed runs, reports, and the certification of
//! Theorems 1 and 2. Two thin binaries use it: `teleop`, and `teleop-certify`, which
//! `teleop certify` runs. The certification links OpenBLAS, whose loading alone costs
//! a `teleop sim` run a few milliseconds of its ~20: kept in its own binary, nothing
//! else pays for it.
//!
//! Exit codes of both: 0 success, 1 failure, 2 bad input (see [`error`]).

pub mod baseline_cmd;
pub mod bench_cmd;
pub mod certify_cmd;
pub mod check_cmd;
pub mod merge_cmd;
pub mod report_cmd;
pub mod sim_cmd;
pub mod summary_print;

pub use teleop_cli::main_with;
