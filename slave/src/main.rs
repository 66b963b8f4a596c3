//! `slave --id I`: slave manipulator I's process (`teleop_runtime::robot`).
//!
//! Exit codes (`teleop_runtime::error`): 0 success (also after SIGINT/SIGTERM, with
//! everything flushed), 1 failure (I/O, iceoryx2, timeout), 2 bad input or a
//! mismatched peer, 3 the link stayed lost for the grace period.

use clap::Parser;
use std::process::ExitCode;
use teleop_common::RobotId;
use teleop_common::node::SlaveNode;
use teleop_runtime::args::ProcessArgs;
use teleop_runtime::robot::RobotProcess;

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

fn main() -> ExitCode {
    teleop_runtime::init();
    teleop_cli::main_with("slave", || {
        let args = Args::parse();
        RobotProcess::<SlaveNode>::new(&args.process, RobotId::Slave(args.id as usize))?.run()
    })
}
