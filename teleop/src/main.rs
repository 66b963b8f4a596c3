//! `teleop`: the testbed's offline front-end — the reference simulator, the
//! scenario catalogue, and the certification of Theorems 1 and 2.
//!
//! Exit codes: 0 success, 1 failure, 2 bad input (see [`error`]).

mod baseline_cmd;
mod certify_cmd;
mod check_cmd;
mod error;
mod merge_cmd;
mod report_cmd;
mod sim_cmd;

use clap::{Parser, Subcommand};
use error::CliError;
use std::process::ExitCode;

/// Networked teleoperation of one master and N slaves under RR/TOD scheduling.
#[derive(Debug, Parser)]
#[command(name = "teleop", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run the deterministic reference simulation of a scenario.
    Sim(sim_cmd::SimArgs),
    /// List the built-in scenarios, or print one as TOML.
    Scenarios(sim_cmd::ScenariosArgs),
    /// Certify a sampling interval and delay bound with the paper's LMIs.
    Certify(certify_cmd::CertifyArgs),
    /// Merge a testbed run directory's per-process outputs into trace.csv and summary.json.
    Merge(merge_cmd::MergeArgs),
    /// Convert cyclictest's -h histogram output to an HdrHistogram .hgrm baseline.
    CyclictestHgrm(baseline_cmd::CyclictestArgs),
    /// Plot a run (or two, compared) as SVG and PNG, with tables in report.md.
    Report(report_cmd::ReportArgs),
    /// Check a testbed run's invariants: every grant accounted for, in order, none to
    /// a lost slave, no stale delivery, rejoins granted within one RR cycle.
    Check(check_cmd::CheckArgs),
}

fn run(cli: Cli) -> Result<(), CliError> {
    match cli.command {
        Command::Sim(a) => sim_cmd::run_sim(a),
        Command::Scenarios(a) => sim_cmd::run_scenarios(a),
        Command::Certify(a) => certify_cmd::run(a),
        Command::Merge(a) => merge_cmd::run(a),
        Command::CyclictestHgrm(a) => baseline_cmd::run(a),
        Command::Report(a) => report_cmd::run(a),
        Command::Check(a) => check_cmd::run(a),
    }
}

fn main() -> ExitCode {
    // Rust ignores SIGPIPE, so `teleop sim | head -1` would panic on the closed pipe;
    // like any Unix filter, end quietly instead.
    // SAFETY: restoring a signal's default disposition before any thread exists.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("teleop: {e}");
            ExitCode::from(e.exit_code())
        }
    }
}
