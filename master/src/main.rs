//! `master`: the master manipulator's process.
//!
//! Exit codes: 0 success (also after SIGINT/SIGTERM, with everything flushed),
//! 1 failure (I/O, iceoryx2, timeout), 2 bad input or a mismatched peer.

use clap::Parser;
use std::process::ExitCode;
use teleop_runtime::ipc::SENDER_MASTER;
use teleop_runtime::process::{ProcessArgs, ProcessError, RobotProcess};

/// The master robot: simulates its plant and runs `eq:taum` at 1/dt, exchanging
/// samples with the scheduler over iceoryx2.
#[derive(Debug, Parser)]
#[command(name = "master", version, about)]
struct Args {
    #[command(flatten)]
    process: ProcessArgs,
}

fn run(args: Args) -> Result<(), ProcessError> {
    RobotProcess::new(&args.process, SENDER_MASTER)?.run(args.process.join_timeout)
}

fn main() -> ExitCode {
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Warn);
    match run(Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("master: {e}");
            ExitCode::from(e.exit_code())
        }
    }
}
