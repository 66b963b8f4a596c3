//! `scheduler`: the network process of the testbed (`teleop_runtime::scheduler`).
//!
//! `scheduler cleanup --prefix P` removes what dead processes left in shared memory;
//! `scheduler services --prefix P` lists the run's services on this host (one per
//! line), what `run.sh --netns` waits for before it starts a host's tunnel.
//!
//! Exit codes (`teleop_runtime::error`): 0 success (also after SIGINT/SIGTERM, with
//! everything flushed), 1 failure (I/O, iceoryx2, a robot that never joined or
//! finished), 2 bad input or a mismatched robot, 3 every robot lost for the grace
//! period.

use clap::{Parser, Subcommand};
use std::process::ExitCode;
use teleop_runtime::args::ProcessArgs;
use teleop_runtime::error::ProcessError;
use teleop_runtime::scheduler;

/// The network between the master and the slaves.
#[derive(Debug, Parser)]
#[command(
    name = "scheduler",
    version,
    about,
    args_conflicts_with_subcommands = true
)]
struct Args {
    #[command(subcommand)]
    command: Option<Cmd>,
    #[command(flatten)]
    process: ProcessArgs,
}

#[derive(Debug, Subcommand)]
enum Cmd {
    /// Remove iceoryx2 resources left by dead processes (of any run) and report what
    /// is left of run PREFIX.
    Cleanup {
        /// The run's prefix.
        #[arg(long, default_value = "teleop", value_name = "PREFIX")]
        prefix: String,
    },
    /// List the services of run PREFIX that exist on this host, one per line.
    Services {
        /// The run's prefix.
        #[arg(long, value_name = "PREFIX")]
        prefix: String,
    },
}

fn run(args: Args) -> Result<(), ProcessError> {
    match args.command {
        Some(Cmd::Cleanup { prefix }) => scheduler::cleanup(&prefix),
        Some(Cmd::Services { prefix }) => {
            for name in teleop_runtime::transport::services_of_run(&prefix) {
                teleop_cli::outln!("{name}");
            }
            Ok(())
        }
        None => scheduler::run(&args.process),
    }
}

fn main() -> ExitCode {
    teleop_runtime::init();
    teleop_cli::main_with("scheduler", || run(Args::parse()))
}
