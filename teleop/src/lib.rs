//! The testbed's offline front-end: the reference simulator, the scenario
//! catalogue, merging and checking testbed runs, reports, and the certification of
//! Theorems 1 and 2. Two thin binaries use it: `teleop`, and `teleop-certify`, which
//! `teleop certify` runs. The certification links OpenBLAS, whose loading alone costs
//! a `teleop sim` run a few milliseconds of its ~20: kept in its own binary, nothing
//! else pays for it.
//!
//! Exit codes of both: 0 success, 1 failure, 2 bad input (see [`error`]).

pub mod baseline_cmd;
pub mod certify_cmd;
pub mod check_cmd;
pub mod error;
pub mod merge_cmd;
pub mod report_cmd;
pub mod sim_cmd;

use error::CliError;
use std::process::ExitCode;

/// Runs a binary's `run` and turns its result into the documented exit code, the
/// error on stderr prefixed with `name`.
pub fn main_with(name: &str, run: impl FnOnce() -> Result<(), CliError>) -> ExitCode {
    // Rust ignores SIGPIPE, so `teleop sim | head -1` would panic on the closed pipe;
    // like any Unix filter, end quietly instead.
    // SAFETY: restoring a signal's default disposition before any thread exists.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("{name}: {e}");
            ExitCode::from(e.exit_code())
        }
    }
}
