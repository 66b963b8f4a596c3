//! `teleop-certify`: the certification subcommands, what `teleop certify …` runs
//! (see [`teleop::certify_cmd`]).

use clap::Parser;
use std::process::ExitCode;
use teleop::certify_cmd::{self, CertifyArgs};

/// Certify a sampling interval and delay bound with the paper's LMIs.
#[derive(Debug, Parser)]
#[command(
    name = "teleop certify",
    bin_name = "teleop certify",
    version,
    about = "Certify a sampling interval and delay bound with the paper's LMIs (Theorems 1 and 2)",
    long_about = None
)]
struct Cli {
    #[command(flatten)]
    args: CertifyArgs,
}

fn main() -> ExitCode {
    teleop::main_with("teleop", || certify_cmd::run(Cli::parse().args))
}
