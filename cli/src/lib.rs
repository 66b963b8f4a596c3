//! The command-line layer every binary of the testbed shares: the scenario flags
//! ([`ScenarioArgs`]), the exit-code mapping ([`ExitStatus`]) and the entry point
//! ([`main_with`]), so that `teleop`, `teleop-certify`, `master`, `slave`,
//! `scheduler` and `teleop-launch` read a scenario the same way and map their errors
//! to the documented exit codes the same way (ripgrep's `main` → `run() -> Result`
//! → exit code).

pub mod error;
pub mod scenario;

pub use error::{CliError, ExitStatus};
pub use scenario::ScenarioArgs;

use std::process::ExitCode;

/// Runs a binary's `run` and turns its result into the documented exit code, the
/// error on stderr prefixed with `name`.
pub fn main_with<E: ExitStatus + std::fmt::Display>(
    name: &str,
    run: impl FnOnce() -> Result<(), E>,
) -> ExitCode {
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
