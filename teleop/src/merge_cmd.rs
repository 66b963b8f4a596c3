//! `teleop merge RUN_DIR`: turns the per-process outputs of a testbed run into the
//! files `teleop sim` writes, so that the two can be compared file for file.
//!
//! A run directory holds `scenario.toml` (the effective scenario), one trace per robot
//! process (`master.trace.csv`, `slave<i>.trace.csv`: `t` and that robot's block of
//! [`TraceLayout::header`], without the `e<i>_j` columns), the scheduler's
//! `grants.csv`, and one `<role>.stats.json` per process. This command writes
//! `trace.csv` (the full rows, e_i computed with [`write_error`], the simulator's own
//! function) and `summary.json` (as `teleop sim` does, plus `complete`, `incomplete`
//! and `processes`; its `certificate_assumptions` from the whole run's files,
//! [`teleop_files::assumptions::of_testbed`]), and prints them, the broken
//! assumptions last (or "none"): what `scripts/run.sh` ends with.
//!
//! Values are never reformatted through another precision: a robot's fields are
//! copied into the row as its [`TraceWriter`] wrote them, Rust's shortest round-trip
//! `{}` formatting, which the simulator's trace uses too; the fields the merge
//! computes with are parsed with `str::parse::<f64>`, which inverts that formatting
//! exactly, and `t` and e_i are formatted the same way. That is what makes the
//! merged trace of a lockstep run byte-identical to `teleop sim`'s.
//!
//! Exit codes: 0 merged and fine; 1 merged, but the run diverged or a file is missing
//! or short (everything is still written); 2 the run directory cannot be merged at all
//! (no or invalid `scenario.toml`, a header that does not belong to the scenario).

use serde::Serialize;
use serde::ser::SerializeMap;
use std::fs;
use std::io::{BufWriter, Write as _};
use std::path::{Path, PathBuf};
use teleop_cli::CliError;
use teleop_common::RobotId;
use teleop_common::config::Scenario;
use teleop_common::link::RobotSafeHolds;
use teleop_common::sim::write_error;
use teleop_common::time::step_time;
use teleop_common::trace::{SummaryBuilder, TraceLayout};
use teleop_files::deliveries::{DeliveriesReport, DeliveryRecord, MERGED_DELIVERIES_HEADER};
use teleop_files::grants::GrantLog;
use teleop_files::run_dir::{Grants, Process, RunDir, RunDirError, TracePart};
use teleop_files::stats::RobotStats;
use teleop_files::summary::{FaultReport, GrantStats, RunSummary};
use teleop_files::trace::{FieldText, TraceWriter};

mod traces;

use traces::{Next, RobotTraces, TraceSource};

/// Arguments of `teleop merge`.
#[derive(Debug, clap::Args)]
pub struct MergeArgs {
    /// Run directory written by the master, slave and scheduler processes; trace.csv
    /// and summary.json are written into it.
    #[arg(value_name = "RUN_DIR")]
    run_dir: PathBuf,
}

/// Reads `grants.csv` as the run's (N slaves, k contiguous), whose times come back
/// to the simulator's integer ns, so the grant statistics equal the simulator's. A
/// missing, cut-off or malformed file yields the grants before the problem; a header
/// of another file is bad input.
pub(crate) fn read_grants(dir: &RunDir, slaves: usize) -> Result<Grants, CliError> {
    dir.grants(Some(slaves))
        .map_err(|e| CliError::BadInput(e.to_string()))
}

/// One process's `<stem>.stats.json`: whole, as `summary.json` copies it (`None`
/// for a file that is missing or not a JSON object), and typed, for what merge
/// reads of it: a robot's (`None` also for the scheduler and for a file of another
/// build).
struct ProcessEntry {
    process: Process,
    whole: Option<serde_json::Value>,
    typed: Option<RobotStats>,
}

/// The per-process statistics, in process order (master, slave1…slaveN, scheduler,
/// then the restarts).
struct Processes(Vec<ProcessEntry>);

impl Serialize for Processes {
    /// A JSON object in process order (a map type would sort `slave10` before `slave2`).
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut m = s.serialize_map(Some(self.0.len()))?;
        for p in &self.0 {
            m.serialize_entry(&p.process.stem(), &p.whole)?;
        }
        m.end()
    }
}

impl Processes {
    /// Every robot process's clock-offset estimate from its stats.
    fn clock_offsets(&self) -> std::collections::BTreeMap<String, ClockOffset> {
        self.0
            .iter()
            .filter_map(|p| {
                let r = p.typed.as_ref()?;
                Some((
                    p.process.stem(),
                    ClockOffset {
                        offset_ns: r.clock_offset_ns,
                        uncertainty_ns: r.clock_uncertainty_ns,
                    },
                ))
            })
            .collect()
    }

    /// Every robot process's safe-hold spans from its stats.
    fn safe_holds(&self) -> Vec<RobotSafeHolds> {
        self.0
            .iter()
            .filter_map(|p| {
                p.typed.as_ref().map(|r| RobotSafeHolds {
                    robot: p.process.stem(),
                    spans: r.safe_holds.clone(),
                })
            })
            .collect()
    }

    /// A robot process's typed stats.
    fn robot(&self, process: Process) -> Option<&RobotStats> {
        self.0
            .iter()
            .find(|p| p.process == process)
            .and_then(|p| p.typed.as_ref())
    }
}

/// Reads `<stem>.stats.json` of every process; problems are appended to `incomplete`.
fn read_stats(
    dir: &RunDir,
    processes: &[Process],
    incomplete: &mut Vec<(String, String)>,
) -> Processes {
    let mut out = Vec::with_capacity(processes.len());
    for &process in processes {
        let name = RunDir::stats_name(process);
        match dir.stats_json(process) {
            Ok(v) => {
                let (typed, role) = match process {
                    Process::Robot(robot, _) => match dir.robot_stats(process) {
                        Ok(r) => {
                            let role = (r.role.clone(), robot.name());
                            (Some(r), Some(role))
                        }
                        Err(_) => (None, None),
                    },
                    Process::Scheduler => {
                        let role = dir.scheduler_stats().ok().map(|r| (r.role, process.stem()));
                        (None, role)
                    }
                };
                if let Some((found, own)) = role
                    && found != own
                {
                    teleop_cli::say!("teleop merge: warning: {name} says role `{found}`");
                }
                out.push(ProcessEntry {
                    process,
                    whole: Some(v),
                    typed,
                });
            }
            Err(e) => {
                incomplete.push((name, e.why()));
                out.push(ProcessEntry {
                    process,
                    whole: None,
                    typed: None,
                });
            }
        }
    }
    Processes(out)
}

/// `summary.json` of a merged run: `teleop sim`'s fields first, in its order.
#[derive(Serialize)]
struct MergedSummary<'a> {
    #[serde(flatten)]
    run: &'a RunSummary,
    /// Whether every expected file was there and long enough.
    complete: bool,
    /// The files that were missing, short or malformed.
    incomplete: Vec<&'a str>,
    /// Each process's `<role>.stats.json`, whole.
    processes: &'a Processes,
    /// Across hosts (`run.sh --netns`): `hosts.json` as the launcher wrote it (the
    /// transport, each process's host, address and clock skew).
    #[serde(skip_serializing_if = "Option::is_none")]
    hosts: Option<serde_json::Value>,
    /// Across hosts: each robot's estimate of the scheduler's clock (ns).
    #[serde(skip_serializing_if = "Option::is_none")]
    clock_offsets: Option<std::collections::BTreeMap<String, ClockOffset>>,
    /// Real time: what the receivers' `<role>.deliveries.csv` say (late deliveries,
    /// effective delays, whether one exceeded MAD).
    #[serde(skip_serializing_if = "Option::is_none")]
    deliveries: Option<DeliveriesReport>,
}

/// Joins the receivers' `<role>.deliveries.csv` (real time) into `deliveries.csv`,
/// one line per delivery and receiver in order of k, and reports them; `None` when
/// the run has none (the simulator, lockstep). A file that cannot be read is listed
/// in `incomplete` and left out.
fn merge_deliveries(
    dir: &RunDir,
    s: &Scenario,
    incomplete: &mut Vec<(String, String)>,
) -> Result<Option<DeliveriesReport>, CliError> {
    use std::io::Write;
    let files = dir.delivery_files();
    if files.is_empty() {
        return Ok(None);
    }
    let mad_ns = teleop_common::time::secs_to_ns(s.mad);
    let mut report = DeliveriesReport::default();
    let mut lines: Vec<(u64, usize, DeliveryRecord)> = Vec::new();
    let mut stems = Vec::new();
    for name in &files {
        let stem = name.trim_end_matches(".deliveries.csv");
        match dir.deliveries(name) {
            Ok(records) => {
                report.add(stem, &records, mad_ns);
                lines.extend(records.into_iter().map(|d| (d.k, stems.len(), d)));
                stems.push(stem.to_string());
            }
            Err(e) => incomplete.push((name.clone(), e.why())),
        }
    }
    lines.sort_by_key(|(k, r, _)| (*k, *r));
    let path = dir.file("deliveries.csv");
    let write = || -> std::io::Result<()> {
        let mut w = std::io::BufWriter::new(fs::File::create(&path)?);
        writeln!(w, "{MERGED_DELIVERIES_HEADER}")?;
        for (_, r, d) in &lines {
            writeln!(
                w,
                "{},{},{},{},{},{},{},{}",
                d.k,
                stems[*r],
                d.s_k_ns,
                d.t_k_ns,
                d.received_ns,
                d.applied_ns,
                d.effective_delay_ns(),
                u8::from(d.late)
            )?;
        }
        w.flush()
    };
    write().map_err(|e| io_failed(&path, e))?;
    Ok(Some(report))
}

/// A robot's estimate of the scheduler's clock, from its stats.
#[derive(Serialize)]
struct ClockOffset {
    offset_ns: i64,
    uncertainty_ns: Option<i64>,
}

fn io_failed(path: &Path, e: impl std::fmt::Display) -> CliError {
    CliError::Failed(format!("cannot write {}: {e}", path.display()))
}

/// Opens the run directory and reads the effective scenario the processes wrote.
pub(crate) fn read_scenario(dir: &Path) -> Result<(RunDir, Scenario), CliError> {
    let bad = |e: RunDirError| CliError::BadInput(e.to_string());
    let run = RunDir::open(dir).map_err(bad)?;
    let s = run.scenario().map_err(bad)?;
    Ok((run, s))
}

/// How far [`merge_rows`] got.
struct Merged {
    /// Rows written (steps 0..steps).
    steps: i64,
    /// It stopped at a row that shows divergence.
    diverged: bool,
    /// It stopped because a trace ended or failed.
    short: bool,
}

/// The merged rows gathered before a write: the size of trace.csv's `BufWriter`.
const FLUSH_AT: usize = 1 << 20;

/// Writes the full rows, step by step as the simulator does, until the last step or
/// the first row that shows divergence (the simulator writes that row and stops
/// there). A step at which some robot has no row (its process was dead, or had not
/// rejoined yet) is written with that robot's columns NaN and left out of the
/// summary; the merge stops early only once every trace has ended.
///
/// A robot's block is copied into the row as the robot wrote it: its
/// [`teleop_files::trace::RowSink`] formats with [`TraceWriter`], so the text is
/// what formatting the value again would give, and only `t` and e_i, which the merge
/// computes, are formatted here. The summary is fed the values it reads (t, q̇, f,
/// e_i) and, for τ and p, whether they are finite (see `traces::Field`).
fn merge_rows<W: std::io::Write>(
    s: &Scenario,
    layout: &TraceLayout,
    robots: &mut [RobotTraces],
    out: &mut W,
    summary: &mut SummaryBuilder,
) -> std::io::Result<Merged> {
    let (dt_ns, total_steps) = (s.dt_ns(), s.total_steps());
    let gammas: Vec<&[f64]> = s.slaves.iter().map(|c| c.gamma.as_slice()).collect();
    let block = layout.robot_row_width() - 1;
    let missing = vec!["NaN"; block].join(",");
    let mut row = vec![0.0; layout.width()];
    let mut q_master = vec![0.0; layout.dof];
    // Rows are gathered here and written a megabyte or more at a time: a write that
    // large goes past `out`'s buffer straight to the file, one copy fewer of every
    // byte of trace.csv.
    let mut text = String::with_capacity(FLUSH_AT + 32 * layout.width());
    // e_i's columns, slave by slave: most of their values repeat from step to step.
    let mut errors = vec![FieldText::default(); layout.slaves * layout.dof];
    let mut merged = Merged {
        steps: 0,
        diverged: false,
        short: false,
    };
    for step in 0..=total_steps {
        let t = step_time(step, dt_ns);
        let mut all = true;
        let row_start = text.len();
        teleop_files::float_text::push(&mut text, t);
        row[0] = t;
        for (r, robot) in robots.iter_mut().enumerate() {
            let off = robot.parts[0].offset;
            text.push(',');
            match robot.take(t) {
                Some(part) => {
                    row[off..off + block].copy_from_slice(&part.values()[1..]);
                    text.push_str(part.block_text());
                }
                None => {
                    all = false;
                    row[off..off + block].fill(f64::NAN);
                    text.push_str(&missing);
                }
            }
            // The master comes first; each slave's block is followed by its e_i.
            let Some(i) = r.checked_sub(1) else {
                q_master.copy_from_slice(&row[layout.master()..][..layout.dof]);
                continue;
            };
            write_error(layout, i, &q_master, gammas[i], &mut row);
            let values = &row[layout.slave(i) + layout.error()..][..layout.dof];
            for (e, column) in values.iter().zip(&mut errors[i * layout.dof..]) {
                text.push(',');
                text.push_str(column.text(*e));
            }
        }
        if !all {
            merged.short = true;
            if robots.iter().all(RobotTraces::exhausted) {
                text.truncate(row_start);
                break;
            }
        }
        text.push('\n');
        if text.len() >= FLUSH_AT {
            out.write_all(text.as_bytes())?;
            text.clear();
        }
        merged.steps = step + 1;
        if all && summary.push(&row) {
            merged.diverged = true;
            break;
        }
    }
    out.write_all(text.as_bytes())?;
    Ok(merged)
}

/// Runs `teleop merge`.
pub fn run(a: MergeArgs) -> Result<(), CliError> {
    let (run_dir, s) = read_scenario(&a.run_dir)?;
    // The certificate of the run's scenario (cached, or a `teleop-certify` process,
    // ~60 ms here) is asked for now and taken when the summary is written: it runs beside
    // the merge, not after it. An error before then leaves it to end on its own.
    let certify = |s: &Scenario| {
        crate::provenance::certification("teleop merge", s, crate::provenance::RanOn::Testbed)
    };
    let certifying = {
        let s = s.clone();
        std::thread::Builder::new()
            .name("certify".into())
            .spawn(move || certify(&s))
    };
    let dir = run_dir.path();
    let n = s.n_slaves();
    let layout = TraceLayout {
        dof: s.dof,
        slaves: n,
        task: s.master.arm.build().task_dim(),
    };
    // Each process writes `t` and its own block of the full header; e_i is ours.
    let header = layout.header();
    let block = layout.error();
    let expected = |off: usize| -> Vec<String> {
        std::iter::once(header[0].clone())
            .chain(header[off..off + block].iter().cloned())
            .collect()
    };
    // Restarted robots wrote `<role>.r<n>.*`: their traces continue the robot's, and
    // their stats join the processes, but are never required.
    let mut robots = Vec::with_capacity(n + 1);
    for robot in RobotId::all(n) {
        let offset = match robot.slave_index() {
            None => layout.master(),
            Some(i) => layout.slave(i),
        };
        let parts = run_dir
            .trace_parts(robot)
            .into_iter()
            .map(|TracePart { name, .. }| {
                TraceSource::open(&run_dir, name, &expected(offset), offset, &layout)
            })
            .collect::<Result<Vec<_>, _>>()?;
        robots.push(RobotTraces {
            parts,
            current: 0,
            pending: None,
        });
    }
    let grants = read_grants(&run_dir, n)?;

    let trace_path = dir.join("trace.csv");
    let file = fs::File::create(&trace_path).map_err(|e| io_failed(&trace_path, e))?;
    // The header by the simulator's writer; the rows, spliced, a megabyte at a time
    // (see [`merge_rows`]).
    let mut trace = TraceWriter::new(BufWriter::with_capacity(FLUSH_AT, file), &layout)
        .and_then(TraceWriter::finish)
        .map_err(|e| io_failed(&trace_path, e))?;
    let mut summary = SummaryBuilder::new(layout, s.duration, s.dt);
    let (dt_ns, total_steps) = (s.dt_ns(), s.total_steps());
    let Merged {
        steps: merged_steps,
        diverged,
        short,
    } = merge_rows(&s, &layout, &mut robots, &mut trace, &mut summary)
        .and_then(|m| trace.flush().map(|()| m))
        .map_err(|e| {
            io_failed(
                &trace_path,
                teleop_files::trace::mark_partial(&trace_path, e),
            )
        })?;

    // Which files fell short of what the run needed: every step unless it diverged.
    let needed_rows = usize::try_from(if diverged {
        merged_steps
    } else {
        total_steps + 1
    })
    .unwrap_or(0);
    let mut incomplete: Vec<(String, String)> = Vec::new();
    for robot in &mut robots {
        if short {
            for part in &mut robot.parts {
                part.count_rest();
            }
        }
        let rows = robot.rows();
        let first = &mut robot.parts[0];
        if rows < needed_rows {
            let mut why = first.problem.take().unwrap_or_else(|| "ends early".into());
            // The process's writer failed (a full disk) and kept what it had written
            // aside, where no reader takes it for the whole trace.
            if dir.join(format!("{}.partial", first.name)).exists() {
                why += &format!(
                    "; its writer failed and left {}.partial (see its log)",
                    first.name
                );
            }
            incomplete.push((
                first.name.clone(),
                format!("{rows} of {needed_rows} rows (restarts included); {why}"),
            ));
        } else if !short
            && !diverged
            && first.feed.is_some()
            && let Next::Row = first.next()
        {
            teleop_cli::say!(
                "teleop merge: warning: {} has rows after t = {} s (the scenario's end); ignored",
                first.name,
                s.duration
            );
        }
    }

    // The grants of the merged span: the simulator samples at every step it runs, so a
    // run cut at step j has the instants s_k ≤ j·dt.
    let last_ns = (merged_steps - 1).max(0) * dt_ns;
    let mut log = GrantLog::default();
    for r in grants.log.records() {
        if merged_steps > 0 && r.grant.s_k_ns <= last_ns {
            log.push(*r, grants.log.lost_at(r.grant.k));
        }
    }
    let needed_grants = if merged_steps > 0 {
        ((merged_steps - 1) / s.steps_per_sample().max(1) + 1) as usize
    } else {
        0
    };
    // A problem even past the merged span means the scheduler did not finish cleanly.
    if log.records().len() < needed_grants || grants.problem.is_some() {
        let why = grants
            .problem
            .as_ref()
            .map_or("ends early".to_string(), RunDirError::why);
        incomplete.push((
            "grants.csv".into(),
            format!(
                "{} of {needed_grants} sampling instants; {why}",
                log.records().len()
            ),
        ));
    }

    let mut processes: Vec<Process> = RobotId::all(n).map(|r| Process::Robot(r, 0)).collect();
    processes.push(Process::Scheduler);
    processes.extend(
        run_dir
            .robot_processes(n)
            .into_iter()
            .filter(|p| !matches!(p, Process::Robot(_, 0))),
    );
    let processes = read_stats(&run_dir, &processes, &mut incomplete);
    let holds = processes.safe_holds();
    // Faults are the whole run's, not only the merged span's: a run cut short by a
    // dead robot is exactly the one whose outages matter.
    let faults = FaultReport::new(&s, &grants.log, holds);
    let deliveries = merge_deliveries(&run_dir, &s, &mut incomplete)?;
    // Also the receivers' delays (what the loop saw: with the `network` model, the
    // network's delay itself), every process's death, restart and overruns.
    let broken = teleop_files::assumptions::of_testbed(&run_dir, &s, &grants.log);
    let certification = match certifying {
        Ok(handle) => handle
            .join()
            .unwrap_or(teleop_files::provenance::Certification::Unknown),
        // No thread to spare: asked for here instead.
        Err(_) => certify(&s),
    };
    let run = RunSummary::new(
        &s,
        summary.finish(),
        GrantStats::of(&log, n),
        faults,
        broken,
    )
    .with_provenance(crate::provenance::of_testbed(
        processes
            .0
            .iter()
            .filter_map(|p| p.whole.as_ref().map(|w| (p.process.stem(), w))),
        certification,
    ));
    let hosts = fs::read_to_string(dir.join("hosts.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok());
    let clock_offsets = hosts.as_ref().map(|_| processes.clock_offsets());
    let merged = MergedSummary {
        run: &run,
        complete: incomplete.is_empty(),
        incomplete: incomplete.iter().map(|(f, _)| f.as_str()).collect(),
        processes: &processes,
        hosts,
        clock_offsets,
        deliveries,
    };
    let summary_path = dir.join("summary.json");
    let text = serde_json::to_string_pretty(&merged).map_err(|e| io_failed(&summary_path, e))?;
    fs::write(&summary_path, text + "\n").map_err(|e| io_failed(&summary_path, e))?;

    print_table(&s, &run, &processes, merged_steps);
    for (file, why) in &incomplete {
        teleop_cli::outln!("  incomplete: {file}: {why}");
    }
    teleop_cli::outln!(
        "wrote {} and {}",
        trace_path.display(),
        summary_path.display()
    );

    let mut failures = Vec::new();
    if let Some(t) = run.summary.diverged_at {
        failures.push(format!("the run diverged at t = {t} s"));
    }
    if !incomplete.is_empty() {
        let files: Vec<&str> = incomplete.iter().map(|(f, _)| f.as_str()).collect();
        failures.push(format!("incomplete: {}", files.join(", ")));
    }
    if failures.is_empty() {
        Ok(())
    } else {
        Err(CliError::Failed(failures.join("; ")))
    }
}

/// The short table `scripts/run.sh` ends with.
fn print_table(s: &Scenario, r: &RunSummary, p: &Processes, rows: i64) {
    crate::summary_print::print_summary(s, r, crate::summary_print::Source::Merged { rows });
    let m = &r.summary;
    teleop_cli::outln!(
        "  {:<8} {:>22} {:>8}",
        "slave",
        "max |e| last 1 s (rad)",
        "grants"
    );
    for (i, e) in m.max_error_last_second.iter().enumerate() {
        let g = r.grants.per_slave.get(i).copied().unwrap_or(0);
        teleop_cli::outln!("  {:<8} {e:>22.3e} {g:>8}", i + 1);
    }
    teleop_cli::outln!(
        "  {:<10} {:>9} {:>13}",
        "process",
        "overruns",
        "missed steps"
    );
    let show = |v: Option<u64>| v.map_or("-".to_string(), |x| x.to_string());
    let first = RobotId::all(s.n_slaves()).map(|r| Process::Robot(r, 0));
    for process in first.chain([Process::Scheduler]) {
        let stats = p.robot(process);
        teleop_cli::outln!(
            "  {:<10} {:>9} {:>13}",
            process.stem(),
            show(stats.map(|x| x.overruns)),
            show(stats.map(|x| x.missed_steps))
        );
    }
    crate::summary_print::print_assumptions(&r.certificate_assumptions);
}
