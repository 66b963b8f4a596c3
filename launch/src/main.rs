//! `teleop-launch run|soak`: the process testbed's launcher (see the library).

use clap::{Parser, Subcommand};
use std::process::ExitCode;
use teleop_launch::{run, soak};

/// Starts, supervises and reaps a run of the process testbed, or soaks it.
#[derive(Debug, Parser)]
#[command(name = "teleop-launch", version)]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Debug, Subcommand)]
enum Cmd {
    /// One scenario end to end: the scheduler, the master and N slaves, then merge
    /// and report (scripts/run.sh). Exit 0 ok, 1 a process failed, the watchdog
    /// fired, or the run is incomplete, diverged or uncertified; 2 bad options;
    /// 130/143 after SIGINT/SIGTERM.
    #[command(override_usage = "scripts/run.sh [OPTIONS]   (teleop-launch run [OPTIONS])")]
    Run(Box<run::RunArgs>),
    /// A real-time session with slaves killed, stalled and restarted on a seeded
    /// schedule, then its checks (scripts/soak.sh). Exit 0 every check holds, 1 one
    /// failed, 2 bad options; 130/143 after SIGINT/SIGTERM (every process killed).
    #[command(override_usage = "scripts/soak.sh --duration S [OPTIONS]   (teleop-launch soak …)")]
    Soak(soak::SoakArgs),
}

fn main() -> ExitCode {
    // Rust ignores SIGPIPE; `teleop-launch run | head` should end quietly instead.
    // SAFETY: restoring a signal's default disposition before any thread exists.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    match Cli::parse().command {
        Cmd::Run(a) => run::main(*a),
        Cmd::Soak(a) => soak::main(a),
    }
}
