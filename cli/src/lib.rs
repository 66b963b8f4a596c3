//! The command-line layer every binary of the testbed shares: the scenario flags
//! ([`ScenarioArgs`]), the exit-code mapping ([`ExitStatus`]) and the entry point
//! ([`main_with`]), so that `teleop`, `teleop-certify`, `master`, `slave`,
//! `scheduler` and `teleop-launch` read a scenario the same way and map their errors
//! to the documented exit codes the same way (ripgrep's `main` → `run() -> Result`
//! → exit code).

pub mod error;
pub mod output;
pub mod scenario;

pub use error::{CliError, ExitStatus};
pub use scenario::ScenarioArgs;

use std::process::ExitCode;

/// Runs a binary's `run` and turns its result into the documented exit code, the
/// error on stderr prefixed with `name`; 1 when stdout could not be written
/// (see [`output`]).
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
    let code = match run() {
        Ok(()) => 0,
        Err(e) => {
            crate::say!("{name}: {e}");
            e.exit_code()
        }
    };
    // Output that could not be written is a failure of the command, whatever it
    // computed.
    match output::stdout_error() {
        Some(e) if code == 0 => {
            crate::say!("{name}: cannot write standard output: {e}");
            ExitCode::from(1)
        }
        _ => ExitCode::from(code),
    }
}
