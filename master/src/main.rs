//! `master`: the master manipulator's process (`teleop_runtime::robot`).
//!
//! Exit codes (`teleop_runtime::error`): 0 success (also after SIGINT/SIGTERM, with
//! everything flushed), 1 failure (I/O, iceoryx2, timeout), 2 bad input or a
//! mismatched peer, 3 the link stayed lost for the grace period.

use clap::Parser;
use std::process::ExitCode;
use teleop_common::RobotId;
use teleop_common::node::MasterNode;
use teleop_runtime::args::ProcessArgs;
use teleop_runtime::robot::RobotProcess;

/// The master robot: simulates its plant and runs `eq:taum` at 1/dt, exchanging
/// samples with the scheduler over iceoryx2.
#[derive(Debug, Parser)]
#[command(name = "master", version, about)]
struct Args {
    #[command(flatten)]
    process: ProcessArgs,
}

fn main() -> ExitCode {
    teleop_runtime::init();
    teleop_cli::main_with("master", || {
        RobotProcess::<MasterNode>::new(&Args::parse().process, RobotId::Master)?.run()
    })
}
