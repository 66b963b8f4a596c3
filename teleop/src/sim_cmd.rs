//! `teleop sim` and `teleop scenarios`.

use std::fs;
use std::path::{Path, PathBuf};
use std::time::Instant;
use teleop_cli::CliError;
use teleop_cli::ScenarioArgs;
use teleop_common::config::{BUILTIN_NAMES, Scenario};
use teleop_common::network::Grant;
use teleop_common::sim::{Observer, Simulation};
use teleop_common::trace::TraceLayout;
use teleop_files::assumptions;
use teleop_files::grants::GrantLog;
use teleop_files::provenance::Provenance;
use teleop_files::summary::{FaultReport, GrantStats, RunSummary};
use teleop_files::trace::TraceWriter;

/// Arguments of `teleop sim`.
#[derive(Debug, clap::Args)]
pub struct SimArgs {
    #[command(flatten)]
    scenario: ScenarioArgs,
    /// Output directory (created); default `runs/sim-<scenario>-<protocol>`.
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Write every K-th step to trace.csv (the summary uses every step).
    #[arg(long, default_value_t = 1, value_name = "K", value_parser = clap::value_parser!(u64).range(1..))]
    trace_every: u64,
    /// Print nothing but errors.
    #[arg(long)]
    quiet: bool,
    /// Run through the recorded timing of a real-time run (its processes' lives,
    /// overruns, delays and sample instants; `teleop replay`), not the scenario's
    /// delay model: the scenario must have the run's N, n, dt and h.
    #[arg(long, value_name = "RUN_DIR")]
    timing: Option<PathBuf>,
    /// Exit 1 (everything still written) when the run broke an assumption of the
    /// certificate or its configuration is not certified, each named.
    #[arg(long)]
    require_certified: bool,
}

/// Arguments of `teleop scenarios`.
#[derive(Debug, clap::Args)]
pub struct ScenariosArgs {
    #[command(subcommand)]
    action: Option<ScenariosAction>,
}

#[derive(Debug, clap::Subcommand)]
enum ScenariosAction {
    /// Print a scenario (built-in name or file) as TOML that --scenario FILE reads back.
    Show {
        /// Scenario name or file.
        name: String,
    },
}

struct Recorder<W: std::io::Write> {
    trace: TraceWriter<W>,
    every: i64,
    grants: GrantLog,
    io_error: Option<std::io::Error>,
}

impl<W: std::io::Write> Observer for Recorder<W> {
    fn grant(&mut self, g: &Grant, lost: &[bool]) {
        self.grants.granted(*g, lost);
    }
    fn delivered(&mut self, g: &Grant, _step: i64, at_ns: i64) {
        self.grants.sent(g.k, at_ns);
    }
    fn row(&mut self, step: i64, row: &[f64]) {
        if step % self.every == 0
            && self.io_error.is_none()
            && let Err(e) = self.trace.row(row)
        {
            self.io_error = Some(e);
        }
    }
}

fn io_failed(path: &Path, e: std::io::Error) -> CliError {
    CliError::Failed(format!("cannot write {}: {e}", path.display()))
}

/// Runs `teleop sim`.
pub fn run_sim(a: SimArgs) -> Result<(), CliError> {
    let s = a
        .scenario
        .load()
        .map_err(|e| CliError::BadInput(e.to_string()))?;
    let out = a.out.clone().unwrap_or_else(|| {
        PathBuf::from(format!(
            "runs/sim-{}-{}",
            teleop_files::output::path_component(&s.name),
            s.protocol
        ))
    });
    teleop_files::output::check_out_dir(&out, a.timing.as_deref())
        .map_err(|e| CliError::BadInput(e.to_string()))?;
    if let Some(run) = &a.timing {
        // Built first so that a scenario whose delay model cannot be built writes
        // nothing.
        Simulation::new(&s).map_err(|e| CliError::BadInput(e.to_string()))?;
        return timed(&a, &s, run, &out);
    }
    let (run, wall) = simulate_into(&s, &out, a.trace_every, sim_provenance(&s))?;
    if !a.quiet {
        print_summary(&s, &run, wall);
        teleop_cli::outln!("wrote {}", out.display());
    }
    required(&a, &run)
}

/// `--require-certified` on the summary written.
fn required(a: &SimArgs, r: &RunSummary) -> Result<(), CliError> {
    if !a.require_certified {
        return Ok(());
    }
    crate::check_cmd::require_certified(
        "teleop sim",
        &r.certificate_assumptions,
        r.provenance.as_ref().map(|p| p.certification),
    )
}

/// Simulates a validated scenario and writes what `teleop sim` writes into `out`
/// (created): trace.csv (every `trace_every`-th step), grants.csv, summary.json and
/// scenario.toml, the summary with `provenance`. Returns the summary and the
/// simulation's wall time (s). Nothing is
/// written when the scenario's delay model cannot be built (exit 2).
pub fn simulate_into(
    s: &Scenario,
    out: &Path,
    trace_every: u64,
    provenance: Provenance,
) -> Result<(RunSummary, f64), CliError> {
    let mut sim = Simulation::new(s).map_err(|e| CliError::BadInput(e.to_string()))?;
    fs::create_dir_all(out).map_err(|e| io_failed(out, e))?;
    let layout: TraceLayout = sim.layout();
    let trace_path = out.join("trace.csv");
    let file = fs::File::create(&trace_path).map_err(|e| io_failed(&trace_path, e))?;
    let trace = TraceWriter::new(std::io::BufWriter::with_capacity(1 << 20, file), &layout)
        .map_err(|e| io_failed(&trace_path, e))?;
    let mut rec = Recorder {
        trace,
        every: i64::try_from(trace_every).unwrap_or(i64::MAX),
        grants: GrantLog::with_capacity((s.duration / s.sampling) as usize + 2),
        io_error: None,
    };
    let started = Instant::now();
    let summary = sim.run(&mut rec);
    let wall = started.elapsed().as_secs_f64();
    if let Some(e) = rec.io_error.take() {
        return Err(io_failed(&trace_path, e));
    }
    rec.trace.finish().map_err(|e| io_failed(&trace_path, e))?;
    let grants_path = out.join("grants.csv");
    rec.grants
        .write_csv(&grants_path)
        .map_err(|e| io_failed(&grants_path, e))?;
    let faults = FaultReport::new(s, &rec.grants, sim.safe_holds());
    let broken = assumptions::of_simulation(s, &rec.grants, &faults.safe_holds, summary.end_time);
    // The effective scenario, as the testbed's run directories hold it: what
    // `teleop export`, `check` and `certify check --run` read.
    let scenario_path = out.join("scenario.toml");
    fs::write(&scenario_path, s.standalone_toml()).map_err(|e| io_failed(&scenario_path, e))?;
    let run = RunSummary::new(
        s,
        summary,
        GrantStats::of(&rec.grants, s.n_slaves()),
        faults,
        broken,
    )
    .with_provenance(provenance);
    let summary_path = out.join("summary.json");
    run.write(&summary_path)
        .map_err(|e| io_failed(&summary_path, e))?;
    Ok((run, wall))
}

/// A simulation's provenance; warns, as `scripts/run.sh --uncertified` does, when
/// the configuration is not certified (the simulator runs it: exploring what is not
/// certified is what it is for).
pub fn sim_provenance(scenario: &Scenario) -> Provenance {
    use crate::provenance::{RanOn, certification, of_sim, warn_if_uncertified};
    let c = certification("teleop sim", scenario, RanOn::Simulator);
    warn_if_uncertified("teleop sim", c);
    of_sim(c)
}

/// `--timing RUN_DIR`: the scenario through a run's recorded timing.
fn timed(a: &SimArgs, s: &Scenario, run: &Path, out: &Path) -> Result<(), CliError> {
    // Read and check the run before anything is written.
    let layout = TraceLayout {
        dof: s.dof,
        slaves: s.n_slaves(),
        task: 2,
    };
    let mut buffer = Vec::new();
    let mut trace = TraceWriter::new(&mut buffer, &layout).map_err(|e| io_failed(out, e))?;
    let started = Instant::now();
    let (summary, grants) = crate::replay_cmd::timed_sim(run, s, &mut trace)?;
    let wall = started.elapsed().as_secs_f64();
    drop(trace);
    fs::create_dir_all(out).map_err(|e| io_failed(out, e))?;
    let trace_path = out.join("trace.csv");
    fs::write(&trace_path, &buffer).map_err(|e| io_failed(&trace_path, e))?;
    let grants_path = out.join("grants.csv");
    grants
        .write_csv(&grants_path)
        .map_err(|e| io_failed(&grants_path, e))?;
    let faults = FaultReport::new(s, &grants, Vec::new());
    let broken = assumptions::of_simulation(s, &grants, &[], summary.end_time);
    let scenario_path = out.join("scenario.toml");
    fs::write(&scenario_path, s.standalone_toml()).map_err(|e| io_failed(&scenario_path, e))?;
    let r = RunSummary::new(
        s,
        summary,
        GrantStats::of(&grants, s.n_slaves()),
        faults,
        broken,
    )
    .with_provenance(sim_provenance(s));
    let summary_path = out.join("summary.json");
    r.write(&summary_path)
        .map_err(|e| io_failed(&summary_path, e))?;
    if !a.quiet {
        print_summary(s, &r, wall);
        teleop_cli::outln!("wrote {} (timing of {})", out.display(), run.display());
    }
    required(a, &r)
}

fn print_summary(s: &Scenario, r: &RunSummary, wall: f64) {
    crate::summary_print::print_summary(s, r, crate::summary_print::Source::Simulated { wall });
    for (i, e) in r.summary.max_error_last_second.iter().enumerate() {
        teleop_cli::outln!(
            "  slave {}: max |e| over the last second = {e:.3e} rad, grants = {}",
            i + 1,
            r.grants.per_slave[i]
        );
    }
    crate::summary_print::print_assumptions(&r.certificate_assumptions);
}

/// Runs `teleop scenarios`.
pub fn run_scenarios(a: ScenariosArgs) -> Result<(), CliError> {
    match a.action {
        None => {
            for name in BUILTIN_NAMES {
                if let Some(s) = Scenario::builtin(name) {
                    teleop_cli::outln!(
                        "{name:<14} N = {}, h = {} s, MAD = {} s, {}: {}",
                        s.n_slaves(),
                        s.sampling,
                        s.mad,
                        s.protocol,
                        s.description
                    );
                }
            }
            Ok(())
        }
        Some(ScenariosAction::Show { name }) => {
            let s = Scenario::load(&name).map_err(|e| CliError::BadInput(e.to_string()))?;
            teleop_cli::out!("{}", s.to_toml());
            Ok(())
        }
    }
}
