//! The testbed's offline front-end: the reference simulator, the scenario
//! catalogue, merging and checking testbed runs, reports, and the transport
//! benchmark (`teleop bench transport`); the `teleop` binary uses it. `teleop certify` runs the sibling binary `teleop-certify` of the package
//! `teleop-certify`: the certification links OpenBLAS, whose loading alone costs a
//! `teleop sim` run a few milliseconds of its ~20, so nothing here links it.
//!
//! Exit codes: 0 success, 1 failure, 2 bad input (see [`teleop_cli::error`]).

pub mod baseline_cmd;
pub mod bench_cmd;
pub mod bench_transport;
pub mod certificate;
pub mod check_cmd;
pub mod compare_cmd;
pub mod doctor_cmd;
pub mod export_cmd;
pub mod late_cmd;
pub mod merge_cmd;
pub mod provenance;
pub mod replay_cmd;
pub mod report_cmd;
pub mod sim_cmd;
pub mod summary_print;
pub mod sweep_cmd;
pub mod top_cmd;

pub use teleop_cli::main_with;
