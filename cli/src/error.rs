//! Exit codes of `teleop` and `teleop-certify`, shared by every subcommand, and the
//! trait every binary's error implements so that [`crate::main_with`] maps it.
//!
//! | code | meaning |
//! |------|---------|
//! | 0    | success |
//! | 1    | the command ran but failed (I/O error, solver failure, a diverged or uncertified run where that is an error) |
//! | 2    | bad input: a flag, a scenario file or a value out of range; nothing was written |

use std::fmt;

/// Why a `teleop` subcommand stopped.
#[derive(Debug)]
pub enum CliError {
    /// The user's input is invalid (exit code 2). The message names the field or flag,
    /// the value and what is allowed.
    BadInput(String),
    /// The command itself failed (exit code 1).
    Failed(String),
}

/// An error that knows its documented exit code: the one place a binary maps its
/// errors to codes.
pub trait ExitStatus {
    /// The process exit code.
    fn exit_code(&self) -> u8;
}

impl ExitStatus for CliError {
    /// The process exit code documented in the module table.
    fn exit_code(&self) -> u8 {
        match self {
            CliError::BadInput(_) => 2,
            CliError::Failed(_) => 1,
        }
    }
}

impl fmt::Display for CliError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CliError::BadInput(m) | CliError::Failed(m) => f.write_str(m),
        }
    }
}

impl std::error::Error for CliError {}
