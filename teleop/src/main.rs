//! `teleop`: the testbed's offline front-end — the reference simulator, the
//! scenario catalogue, and the certification of Theorems 1 and 2.
//!
//! Exit codes: 0 success, 1 failure, 2 bad input (see [`error`]).

use clap::{Parser, Subcommand};
use std::ffi::OsString;
use std::process::ExitCode;
use teleop::{
    baseline_cmd, bench_cmd, bench_transport, check_cmd, compare_cmd, doctor_cmd, export_cmd,
    late_cmd, merge_cmd, replay_cmd, report_cmd, sim_cmd, sweep_cmd, top_cmd,
};
use teleop_cli::CliError;

/// Networked teleoperation of one master and N slaves under RR/TOD scheduling.
#[derive(Debug, Parser)]
// `--version`: the version, and the commit and dirty flag baked in at build time.
#[command(name = "teleop", version = teleop_build_info::VERSION, about, long_about = None)]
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
    /// Simulate one scenario under both protocols and compare them (figures per joint,
    /// compare.md, compare.json).
    Compare(compare_cmd::CompareArgs),
    /// Simulate a grid of one or two varied parameters under each protocol, in
    /// parallel, beside the certified region (sweep.csv, sweep.json, heat map).
    Sweep(sweep_cmd::SweepArgs),
    /// Certify a sampling interval and delay bound with the paper's LMIs (runs
    /// `teleop-certify`; `teleop certify --help` lists its subcommands).
    #[command(disable_help_flag = true)]
    Certify {
        /// The subcommand and its arguments.
        #[arg(trailing_var_arg = true, allow_hyphen_values = true, num_args = 0..)]
        args: Vec<OsString>,
    },
    /// Merge a testbed run directory's per-process outputs into trace.csv and summary.json.
    Merge(merge_cmd::MergeArgs),
    /// Export a run for the tools users open: `teleop export mcap RUN_DIR` (Foxglove, Lichtblick, PlotJuggler).
    Export(export_cmd::ExportArgs),
    /// Replay a real-time run through its recorded decisions and compare every row bit for bit.
    Replay(replay_cmd::ReplayArgs),
    /// Convert cyclictest's -h histogram output to an HdrHistogram .hgrm baseline.
    CyclictestHgrm(baseline_cmd::CyclictestArgs),
    /// Plot a run (or two, compared) as SVG and PNG, with tables in report.md.
    Report(report_cmd::ReportArgs),
    /// Check a testbed run's invariants: every grant accounted for, in order, none to
    /// a lost slave, no stale delivery, rejoins granted within one RR cycle.
    Check(check_cmd::CheckArgs),
    /// Who delayed each late wake-up of a run made with --trace-sched: the waker, the
    /// tasks on the loop's CPU, and the cause's counts and shares.
    Late(late_cmd::LateArgs),
    /// Print BENCHMARKS.md from the run directories scripts/bench.sh leaves.
    BenchTable(bench_cmd::BenchTableArgs),
    /// What this machine offers a real-time loop (preemption, clocksource, C-states,
    /// isolated CPUs, RT throttling, SCHED_FIFO, mlockall, ...), each with a verdict.
    Doctor(doctor_cmd::DoctorArgs),
    /// Benchmarks: `teleop bench transport` (iceoryx2, UDP and Unix-socket latency
    /// between two processes).
    Bench(bench_transport::BenchArgs),
    /// The live view of a running real-time testbed: a refreshing table of its
    /// telemetry (k, grants, lateness, each robot's wake-ups, overruns, lost, held).
    Top(top_cmd::TopArgs),
}

fn run(cli: Cli) -> Result<(), CliError> {
    match cli.command {
        Command::Sim(a) => sim_cmd::run_sim(a),
        Command::Scenarios(a) => sim_cmd::run_scenarios(a),
        Command::Compare(a) => compare_cmd::run(a),
        Command::Sweep(a) => sweep_cmd::run(a),
        Command::Certify { args } => certify(args),
        Command::Merge(a) => merge_cmd::run(a),
        Command::Replay(a) => replay_cmd::run(a),
        Command::Export(a) => export_cmd::run(a),
        Command::CyclictestHgrm(a) => baseline_cmd::run(a),
        Command::Report(a) => report_cmd::run(a),
        Command::Check(a) => check_cmd::run(a),
        Command::Late(a) => late_cmd::run(a),
        Command::BenchTable(a) => bench_cmd::run(a),
        Command::Doctor(a) => doctor_cmd::run(a),
        Command::Bench(a) => bench_transport::run(a),
        Command::Top(a) => top_cmd::run(a),
    }
}

/// Replaces this process with `teleop-certify` from the same directory, so its
/// output and exit code are the command's own.
fn certify(args: Vec<OsString>) -> Result<(), CliError> {
    use std::os::unix::process::CommandExt;
    let path = teleop::certificate::certify_binary()?;
    let e = std::process::Command::new(&path).args(args).exec();
    let hint = match e.kind() {
        std::io::ErrorKind::NotFound => {
            " (build it with `cargo build --release -p teleop-certify`)"
        }
        _ => "",
    };
    Err(CliError::Failed(format!(
        "cannot run {}: {e}{hint}",
        path.display()
    )))
}

fn main() -> ExitCode {
    teleop::main_with("teleop", || run(Cli::parse()))
}
