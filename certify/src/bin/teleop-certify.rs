//! `teleop-certify`: the certification subcommands, what `teleop certify …` runs
//! (see [`teleop_certify::cmd`]).

use clap::Parser;
use std::process::ExitCode;
use teleop_certify::cmd::{self, CertifyArgs};

/// Certify a sampling interval and delay bound with the paper's LMIs.
#[derive(Debug, Parser)]
#[command(
    name = "teleop certify",
    bin_name = "teleop certify",
    version = teleop_build_info::VERSION,
    about = "Certify a sampling interval and delay bound with the paper's LMIs (Theorems 1 and 2)",
    long_about = None
)]
struct Cli {
    #[command(flatten)]
    args: CertifyArgs,
}

fn main() -> ExitCode {
    teleop_cli::main_with("teleop", || cmd::run(Cli::parse().args))
}
