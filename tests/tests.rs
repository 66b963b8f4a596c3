//! The end-to-end tests, one module per concern, linked into one test binary (one
//! link instead of one per file); the helpers are the `teleop_tests` library
//! (support.rs). `cargo test --release -p teleop-tests faults::` runs one module.

mod bad_input;
mod bench_lockstep;
mod bench_transport;
mod certification;
mod check;
mod compare;
mod continuous_model;
mod doctor;
mod export;
mod faults;
mod hosts;
mod live;
mod merge;
mod netns;
mod outputs;
mod provenance;
mod replay;
mod report;
mod scenarios;
mod sim_cli;
mod sweep;
mod testbed;
mod trace_sched;
