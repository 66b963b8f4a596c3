//! `slave --id I`: slave manipulator I's process.
//!
//! Exit codes: 0 success (also after SIGINT/SIGTERM, with everything flushed),
//! 1 failure (I/O, iceoryx2, timeout), 2 bad input or a mismatched peer.

use clap::Parser;
use std::process::ExitCode;
use teleop_runtime::process::{ProcessArgs, ProcessError, RobotProcess};

/// Slave robot I: simulates its plant (and the wall) and runs `eq:taus` at 1/dt,
/// exchanging samples with the scheduler over iceoryx2.
#[derive(Debug, Parser)]
#[command(name = "slave", version, about)]
struct Args {
    /// Which slave, 1..=N.
    #[arg(long, value_name = "I", value_parser = clap::value_parser!(u32).range(1..))]
    id: u32,
    #[command(flatten)]
    process: ProcessArgs,
}

fn run(args: Args) -> Result<(), ProcessError> {
    RobotProcess::new(&args.process, args.id)?.run(args.process.join_timeout)
}

fn main() -> ExitCode {
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Warn);
    match run(Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("slave: {e}");
            ExitCode::from(e.exit_code())
        }
    }
}
