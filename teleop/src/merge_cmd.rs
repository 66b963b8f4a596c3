//! `teleop merge RUN_DIR`: turns the per-process outputs of a testbed run into the
//! files `teleop sim` writes, so that the two can be compared file for file.
//!
//! A run directory holds `scenario.toml` (the effective scenario), one trace per robot
//! process (`master.trace.csv`, `slave<i>.trace.csv`: `t` and that robot's block of
//! [`TraceLayout::header`], without the `e<i>_j` columns), the scheduler's
//! `grants.csv`, and one `<role>.stats.json` per process. This command writes
//! `trace.csv` (the full rows, e_i computed with [`write_error`], the simulator's own
//! function) and `summary.json` (as `teleop sim` does, plus `complete`, `incomplete`
//! and `processes`).
//!
//! Values are never reformatted through another precision: a field is parsed with
//! `str::parse::<f64>`, which inverts Rust's shortest round-trip `{}` formatting
//! exactly, and written back with the same [`TraceWriter`]. That is what makes the
//! merged trace of a lockstep run byte-identical to `teleop sim`'s.
//!
//! Exit codes: 0 merged and fine; 1 merged, but the run diverged or a file is missing
//! or short (everything is still written); 2 the run directory cannot be merged at all
//! (no or invalid `scenario.toml`, a header that does not belong to the scenario).

use serde::Serialize;
use serde::ser::SerializeMap;
use std::fs;
use std::io::{BufRead, BufReader, BufWriter};
use std::path::{Path, PathBuf};
use teleop_cli::CliError;
use teleop_common::config::Scenario;
use teleop_common::link::{RobotSafeHolds, SafeHoldSpan};
use teleop_common::sim::write_error;
use teleop_common::time::step_time;
use teleop_common::trace::{SummaryBuilder, TraceLayout};
use teleop_files::grants::{GRANTS_HEADER, GrantLine, GrantLog, parse_grant_line};
use teleop_files::summary::{FaultReport, GrantStats, RunSummary};
use teleop_files::trace::TraceWriter;

/// Arguments of `teleop merge`.
#[derive(Debug, clap::Args)]
pub struct MergeArgs {
    /// Run directory written by the master, slave and scheduler processes; trace.csv
    /// and summary.json are written into it.
    #[arg(value_name = "RUN_DIR")]
    run_dir: PathBuf,
}

/// One robot process's trace, read line by line in step with the others so that a
/// long run is merged without holding any trace in memory.
struct TraceSource {
    /// File name inside the run directory (for messages and `incomplete`).
    name: String,
    /// `None` once the file is missing or has failed.
    reader: Option<BufReader<fs::File>>,
    /// Where the block's columns go in the full row (the `t` column excluded).
    offset: usize,
    /// Fields per line, `t` included.
    width: usize,
    /// Rows read successfully.
    rows: usize,
    /// Why the file ended before the merge needed it to, if it did.
    problem: Option<String>,
    line: String,
}

/// What reading the next row of a trace gave.
enum Next {
    Row,
    End,
}

impl TraceSource {
    /// Opens `name` and checks its header against `expected`. A missing or empty file
    /// (a process that died before writing) is a short file, not an error; a complete
    /// header naming other columns means the file belongs to another scenario.
    fn open(
        dir: &Path,
        name: String,
        expected: &[String],
        offset: usize,
    ) -> Result<Self, CliError> {
        let path = dir.join(&name);
        let mut src = TraceSource {
            name,
            reader: None,
            offset,
            width: expected.len(),
            rows: 0,
            problem: None,
            line: String::new(),
        };
        let file = match fs::File::open(&path) {
            Ok(f) => f,
            Err(e) => {
                src.problem = Some(format!("cannot open: {e}"));
                return Ok(src);
            }
        };
        let mut reader = BufReader::with_capacity(1 << 18, file);
        match read_full_line(&mut reader, &mut src.line) {
            Err(e) => src.problem = Some(format!("cannot read: {e}")),
            Ok(false) => src.problem = Some("no header: the file is empty or cut off".into()),
            Ok(true) => {
                let found: Vec<&str> = src.line.split(',').collect();
                if found != expected {
                    return Err(CliError::BadInput(format!(
                        "{}: {}",
                        path.display(),
                        header_mismatch(expected, &found)
                    )));
                }
                src.reader = Some(reader);
            }
        }
        Ok(src)
    }

    /// Reads the next row into `row` (its `t` into `t`), or records why it cannot.
    fn next(&mut self, row: &mut [f64], t: &mut f64) -> Next {
        let Some(reader) = self.reader.as_mut() else {
            return Next::End;
        };
        let line_no = self.rows + 2;
        let failure = match read_full_line(reader, &mut self.line) {
            Err(e) => Some(format!("cannot read line {line_no}: {e}")),
            Ok(false) if self.line.is_empty() => None,
            Ok(false) => Some(format!(
                "line {line_no} is cut off (no end of line): the process stopped mid-write"
            )),
            Ok(true) => parse_fields(&self.line, self.width, line_no, |i, v| {
                if i == 0 {
                    *t = v;
                } else {
                    row[self.offset + i - 1] = v;
                }
            })
            .err(),
        };
        match failure {
            None if self.line.is_empty() => {
                self.reader = None;
                Next::End
            }
            None => {
                self.rows += 1;
                Next::Row
            }
            Some(f) => {
                self.fail(f);
                Next::End
            }
        }
    }

    /// Stops reading this file and records why.
    fn fail(&mut self, why: String) {
        self.reader = None;
        self.problem.get_or_insert(why);
    }

    /// Reads (and discards) what is left, so a short file reports how short it is
    /// even when another file ended first.
    fn count_rest(&mut self, scratch: &mut [f64]) {
        let mut t = 0.0;
        while let Next::Row = self.next(scratch, &mut t) {}
    }
}

/// One robot's traces: its first process's, then each restart's (`<role>.r<n>`), in
/// order. A restart begins at a later step than its predecessor ended, so between the
/// two the robot has no row: a gap.
struct RobotTraces {
    parts: Vec<TraceSource>,
    current: usize,
    /// A row read ahead of its step (the first row after a gap), held in `scratch`.
    pending: Option<f64>,
    scratch: Vec<f64>,
}

impl RobotTraces {
    /// Copies this robot's block for time `t` into `row`; false when it has none (a
    /// gap, or every part has ended).
    fn take(&mut self, t: f64, row: &mut [f64]) -> bool {
        loop {
            let Some(part) = self.parts.get_mut(self.current) else {
                return false;
            };
            if self.pending.is_none() {
                let mut tt = 0.0;
                match part.next(&mut self.scratch, &mut tt) {
                    Next::Row => self.pending = Some(tt),
                    Next::End => {
                        self.current += 1;
                        continue;
                    }
                }
            }
            let Some(tt) = self.pending else {
                continue;
            };
            if tt.to_bits() == t.to_bits() {
                let (off, width) = (part.offset, part.width - 1);
                row[off..off + width].copy_from_slice(&self.scratch[off..off + width]);
                self.pending = None;
                return true;
            }
            if tt > t {
                return false;
            }
            // Earlier than the step we are at: the row is out of place.
            part.rows -= 1;
            let why = format!("line {}: t = {tt} where step is at t = {t}", part.rows + 2);
            part.fail(why);
            self.pending = None;
            self.current += 1;
        }
    }

    /// Whether every part has ended.
    fn exhausted(&self) -> bool {
        self.current >= self.parts.len()
    }

    /// Rows read from every part.
    fn rows(&self) -> usize {
        self.parts.iter().map(|p| p.rows).sum()
    }
}

/// Reads one line without its end of line; true if it was complete. A crashed writer
/// can leave a last line cut anywhere, even inside a number that still parses, so
/// only a line ending in `\n` is trusted.
fn read_full_line(r: &mut impl BufRead, line: &mut String) -> std::io::Result<bool> {
    line.clear();
    r.read_line(line)?;
    let complete = line.ends_with('\n');
    while line.ends_with('\n') || line.ends_with('\r') {
        line.pop();
    }
    Ok(complete)
}

/// Parses a CSV line of exactly `width` numbers, handing each to `put(index, value)`.
fn parse_fields(
    line: &str,
    width: usize,
    line_no: usize,
    mut put: impl FnMut(usize, f64),
) -> Result<(), String> {
    let mut n = 0;
    for (i, field) in line.split(',').enumerate() {
        if i >= width {
            break;
        }
        let v = field
            .parse::<f64>()
            .map_err(|_| format!("line {line_no}, field {}: `{field}` is not a number", i + 1))?;
        put(i, v);
        n = i + 1;
    }
    let total = line.split(',').count();
    if n != width || total != width {
        return Err(format!(
            "line {line_no} has {total} fields, expected {width}"
        ));
    }
    Ok(())
}

/// Says where a header departs from the expected one.
fn header_mismatch(expected: &[String], found: &[&str]) -> String {
    let first = expected
        .iter()
        .zip(found)
        .position(|(e, f)| e != f)
        .unwrap_or(expected.len().min(found.len()));
    let at = |v: Option<&str>| v.map_or("nothing".to_string(), |s| format!("`{s}`"));
    format!(
        "the header does not match the scenario ({} columns expected, {} found; column {} is {} where {} was expected)",
        expected.len(),
        found.len(),
        first + 1,
        at(found.get(first).copied()),
        at(expected.get(first).map(String::as_str)),
    )
}

/// `grants.csv` parsed back into a [`GrantLog`], with what was wrong with it.
pub(crate) struct Grants {
    pub(crate) log: GrantLog,
    pub(crate) problem: Option<String>,
}

/// Parses `grants.csv` line by line with [`parse_grant_line`], whose times come back
/// to the simulator's integer ns, so the grant statistics equal the simulator's. A
/// missing, cut-off or malformed file yields the grants before the problem.
pub(crate) fn read_grants(dir: &Path, slaves: usize) -> Result<Grants, CliError> {
    let path = dir.join("grants.csv");
    let mut out = Grants {
        log: GrantLog::default(),
        problem: None,
    };
    let file = match fs::File::open(&path) {
        Ok(f) => f,
        Err(e) => {
            out.problem = Some(format!("cannot open: {e}"));
            return Ok(out);
        }
    };
    let mut r = BufReader::new(file);
    let mut line = String::new();
    match read_full_line(&mut r, &mut line) {
        Err(e) => out.problem = Some(format!("cannot read: {e}")),
        Ok(false) => out.problem = Some("no header: the file is empty or cut off".into()),
        Ok(true) if line != GRANTS_HEADER => {
            return Err(CliError::BadInput(format!(
                "{}: header `{line}` is not `{GRANTS_HEADER}`",
                path.display()
            )));
        }
        Ok(true) => loop {
            let line_no = out.log.records().len() + 2;
            let complete = match read_full_line(&mut r, &mut line) {
                Ok(c) => c,
                Err(e) => {
                    out.problem = Some(format!("cannot read line {line_no}: {e}"));
                    break;
                }
            };
            if line.is_empty() && !complete {
                break;
            }
            if !complete {
                out.problem = Some(format!("line {line_no} is cut off (no end of line)"));
                break;
            }
            let expected_k = out.log.records().len() as u64;
            match parse_grant_line(&line, Some(slaves), Some(expected_k)) {
                Ok(GrantLine {
                    grant,
                    applied_ns,
                    lost,
                }) => {
                    out.log.granted(grant, &lost);
                    if let Some(a) = applied_ns {
                        out.log.applied(grant.k, a);
                    }
                }
                Err(e) => {
                    out.problem = Some(format!("line {line_no}: {e}"));
                    break;
                }
            }
        },
    }
    Ok(out)
}

/// The per-process statistics, in role order (master, slave1…slaveN, scheduler);
/// `None` for a file that is missing or not a JSON object.
struct Processes(Vec<(String, Option<serde_json::Value>)>);

impl Serialize for Processes {
    /// A JSON object in role order (a map type would sort `slave10` before `slave2`).
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut m = s.serialize_map(Some(self.0.len()))?;
        for (role, v) in &self.0 {
            m.serialize_entry(role, v)?;
        }
        m.end()
    }
}

/// `<role>.r<n>` of every restarted robot process found in `dir`, in role order
/// and then by n.
fn restarted_roles(dir: &Path, roles: &[String]) -> Vec<String> {
    let names: Vec<String> = fs::read_dir(dir)
        .map(|rd| {
            rd.filter_map(|e| e.ok())
                .filter_map(|e| e.file_name().into_string().ok())
                .collect()
        })
        .unwrap_or_default();
    let mut found = Vec::new();
    for role in roles {
        // A restart killed in turn left a trace but no stats: either file counts.
        let mut ns: Vec<u32> = names
            .iter()
            .filter_map(|f| {
                let rest = f.strip_prefix(&format!("{role}.r"))?;
                rest.strip_suffix(".stats.json")
                    .or_else(|| rest.strip_suffix(".trace.csv"))
            })
            .filter_map(|n| n.parse().ok())
            .collect();
        ns.sort_unstable();
        ns.dedup();
        found.extend(ns.into_iter().map(|n| format!("{role}.r{n}")));
    }
    found
}

impl Processes {
    /// Every robot process's safe-hold spans from its stats.
    fn safe_holds(&self) -> Vec<RobotSafeHolds> {
        self.0
            .iter()
            .filter_map(|(role, v)| {
                let spans = v.as_ref()?.get("safe_holds")?.clone();
                let spans: Vec<SafeHoldSpan> = serde_json::from_value(spans).ok()?;
                Some(RobotSafeHolds {
                    robot: role.clone(),
                    spans,
                })
            })
            .collect()
    }

    /// An integer field of a role's stats, for the table.
    fn count(&self, role: &str, key: &str) -> Option<u64> {
        self.0
            .iter()
            .find(|(r, _)| r == role)
            .and_then(|(_, v)| v.as_ref())
            .and_then(|v| v.get(key))
            .and_then(serde_json::Value::as_u64)
    }
}

/// Reads `<role>.stats.json` for every role; problems are appended to `incomplete`.
fn read_stats(dir: &Path, roles: &[String], incomplete: &mut Vec<(String, String)>) -> Processes {
    let mut out = Vec::with_capacity(roles.len());
    for role in roles {
        let name = format!("{role}.stats.json");
        let parsed = fs::read_to_string(dir.join(&name))
            .map_err(|e| format!("cannot read: {e}"))
            .and_then(|text| {
                serde_json::from_str::<serde_json::Value>(&text)
                    .map_err(|e| format!("not JSON ({e}): the process stopped mid-write?"))
            })
            .and_then(|v| {
                if v.is_object() {
                    Ok(v)
                } else {
                    Err("not a JSON object".to_string())
                }
            });
        match parsed {
            Ok(v) => {
                let base = role.split_once(".r").map_or(role.as_str(), |(b, _)| b);
                if let Some(r) = v.get("role").and_then(serde_json::Value::as_str)
                    && r != base
                {
                    eprintln!("teleop merge: warning: {name} says role `{r}`");
                }
                out.push((role.clone(), Some(v)));
            }
            Err(why) => {
                incomplete.push((name, why));
                out.push((role.clone(), None));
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
}

fn io_failed(path: &Path, e: impl std::fmt::Display) -> CliError {
    CliError::Failed(format!("cannot write {}: {e}", path.display()))
}

/// Reads the effective scenario the processes wrote; relative paths in it (a CSV
/// delay file) resolve against the run directory.
pub(crate) fn read_scenario(dir: &Path) -> Result<Scenario, CliError> {
    if !dir.is_dir() {
        return Err(CliError::BadInput(format!(
            "RUN_DIR {}: not a directory",
            dir.display()
        )));
    }
    let path = dir.join("scenario.toml");
    let text = fs::read_to_string(&path)
        .map_err(|e| CliError::BadInput(format!("cannot read {}: {e}", path.display())))?;
    let mut s = Scenario::from_toml(&text, &path.display().to_string())
        .map_err(|e| CliError::BadInput(e.to_string()))?;
    s.base_dir = dir.to_path_buf();
    s.validate()
        .map_err(|e| CliError::BadInput(format!("{}: {e}", path.display())))?;
    Ok(s)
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

/// Writes the full rows, step by step as the simulator does, until the last step or
/// the first row that shows divergence (the simulator writes that row and stops
/// there). A step at which some robot has no row (its process was dead, or had not
/// rejoined yet) is written with that robot's columns NaN and left out of the
/// summary; the merge stops early only once every trace has ended.
fn merge_rows<W: std::io::Write>(
    s: &Scenario,
    layout: &TraceLayout,
    robots: &mut [RobotTraces],
    trace: &mut TraceWriter<W>,
    summary: &mut SummaryBuilder,
) -> std::io::Result<Merged> {
    let (dt_ns, total_steps) = (s.dt_ns(), s.total_steps());
    let gammas: Vec<&[f64]> = s.slaves.iter().map(|c| c.gamma.as_slice()).collect();
    let mut row = vec![0.0; layout.width()];
    let mut q_master = vec![0.0; layout.dof];
    let mut merged = Merged {
        steps: 0,
        diverged: false,
        short: false,
    };
    for step in 0..=total_steps {
        let t = step_time(step, dt_ns);
        let mut all = true;
        for r in robots.iter_mut() {
            if !r.take(t, &mut row) {
                all = false;
                let (off, width) = (r.parts[0].offset, r.parts[0].width - 1);
                row[off..off + width].fill(f64::NAN);
            }
        }
        if !all {
            merged.short = true;
            if robots.iter().all(RobotTraces::exhausted) {
                break;
            }
        }
        row[0] = t;
        q_master.copy_from_slice(&row[layout.master()..][..layout.dof]);
        for (i, gamma) in gammas.iter().enumerate() {
            write_error(layout, i, &q_master, gamma, &mut row);
        }
        trace.row(&row)?;
        merged.steps = step + 1;
        if all && summary.push(&row) {
            merged.diverged = true;
            break;
        }
    }
    Ok(merged)
}

/// Runs `teleop merge`.
pub fn run(a: MergeArgs) -> Result<(), CliError> {
    let dir = a.run_dir.as_path();
    let s = read_scenario(dir)?;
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
    let mut roles: Vec<String> = std::iter::once("master".to_string())
        .chain((1..=n).map(|i| format!("slave{i}")))
        .collect();
    // Restarted robots wrote `<role>.r<n>.*`: their traces continue the robot's, and
    // their stats join the processes, but are never required.
    let restarts = restarted_roles(dir, &roles);
    let mut robots = Vec::with_capacity(n + 1);
    for (r, role) in roles.iter().enumerate() {
        let offset = if r == 0 {
            layout.master()
        } else {
            layout.slave(r - 1)
        };
        let mut parts = vec![TraceSource::open(
            dir,
            format!("{role}.trace.csv"),
            &expected(offset),
            offset,
        )?];
        for again in restarts
            .iter()
            .filter(|x| x.starts_with(&format!("{role}.r")))
        {
            parts.push(TraceSource::open(
                dir,
                format!("{again}.trace.csv"),
                &expected(offset),
                offset,
            )?);
        }
        robots.push(RobotTraces {
            parts,
            current: 0,
            pending: None,
            scratch: vec![0.0; layout.width()],
        });
    }
    let grants = read_grants(dir, n)?;

    let trace_path = dir.join("trace.csv");
    let file = fs::File::create(&trace_path).map_err(|e| io_failed(&trace_path, e))?;
    let mut trace = TraceWriter::new(BufWriter::with_capacity(1 << 20, file), &layout)
        .map_err(|e| io_failed(&trace_path, e))?;
    let mut summary = SummaryBuilder::new(layout, s.duration, s.dt);
    let (dt_ns, total_steps) = (s.dt_ns(), s.total_steps());
    let Merged {
        steps: merged_steps,
        diverged,
        short,
    } = merge_rows(&s, &layout, &mut robots, &mut trace, &mut summary)
        .map_err(|e| io_failed(&trace_path, e))?;
    trace.finish().map_err(|e| io_failed(&trace_path, e))?;

    // Which files fell short of what the run needed: every step unless it diverged.
    let needed_rows = usize::try_from(if diverged {
        merged_steps
    } else {
        total_steps + 1
    })
    .unwrap_or(0);
    let mut incomplete: Vec<(String, String)> = Vec::new();
    let mut scratch = vec![0.0; layout.width()];
    for robot in &mut robots {
        if short {
            for part in &mut robot.parts {
                part.count_rest(&mut scratch);
            }
        }
        let rows = robot.rows();
        let first = &mut robot.parts[0];
        if rows < needed_rows {
            let why = first.problem.take().unwrap_or_else(|| "ends early".into());
            incomplete.push((
                first.name.clone(),
                format!("{rows} of {needed_rows} rows (restarts included); {why}"),
            ));
        } else if !short && !diverged && first.reader.is_some() {
            let mut t = 0.0;
            if let Next::Row = first.next(&mut scratch, &mut t) {
                eprintln!(
                    "teleop merge: warning: {} has rows after t = {} s (the scenario's end); ignored",
                    first.name, s.duration
                );
            }
        }
    }

    // The grants of the merged span: the simulator samples at every step it runs, so a
    // run cut at step j has the instants s_k ≤ j·dt.
    let last_ns = (merged_steps - 1).max(0) * dt_ns;
    let mut log = GrantLog::default();
    for r in grants.log.records() {
        if merged_steps > 0 && r.grant.s_k_ns <= last_ns {
            log.granted(r.grant, grants.log.lost_at(r.grant.k));
            if let Some(a) = r.applied_ns {
                log.applied(r.grant.k, a);
            }
        }
    }
    let needed_grants = if merged_steps > 0 {
        ((merged_steps - 1) / s.steps_per_sample().max(1) + 1) as usize
    } else {
        0
    };
    // A problem even past the merged span means the scheduler did not finish cleanly.
    if log.records().len() < needed_grants || grants.problem.is_some() {
        let why = grants.problem.as_deref().unwrap_or("ends early");
        incomplete.push((
            "grants.csv".into(),
            format!(
                "{} of {needed_grants} sampling instants; {why}",
                log.records().len()
            ),
        ));
    }

    roles.push("scheduler".into());
    let mut processes = read_stats(dir, &roles, &mut incomplete);
    processes
        .0
        .extend(read_stats(dir, &restarts, &mut incomplete).0);
    let holds = processes.safe_holds();
    // Faults are the whole run's, not only the merged span's: a run cut short by a
    // dead robot is exactly the one whose outages matter.
    let faults = FaultReport::new(&s, &grants.log, holds);
    let run = RunSummary::new(&s, summary.finish(), GrantStats::of(&log, n), faults);
    let merged = MergedSummary {
        run: &run,
        complete: incomplete.is_empty(),
        incomplete: incomplete.iter().map(|(f, _)| f.as_str()).collect(),
        processes: &processes,
    };
    let summary_path = dir.join("summary.json");
    let text = serde_json::to_string_pretty(&merged).map_err(|e| io_failed(&summary_path, e))?;
    fs::write(&summary_path, text + "\n").map_err(|e| io_failed(&summary_path, e))?;

    print_table(&s, &run, &processes, &roles, merged_steps);
    for (file, why) in &incomplete {
        println!("  incomplete: {file}: {why}");
    }
    println!(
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
fn print_table(s: &Scenario, r: &RunSummary, p: &Processes, roles: &[String], rows: i64) {
    let m = &r.summary;
    println!(
        "{} / {}: N = {}, h = {} s, MAD = {} s; {rows} rows merged, up to t = {:.3} s of {} s",
        s.name,
        s.protocol,
        s.n_slaves(),
        s.sampling,
        s.mad,
        m.end_time,
        s.duration
    );
    let settle = m
        .settling_time
        .map_or("not settled".to_string(), |t| format!("{t:.3} s"));
    let diverged = m
        .diverged_at
        .map_or("no".to_string(), |t| format!("YES at t = {t} s"));
    println!(
        "  settling (max |e_i| < {} rad): {settle}; cost = {:.6}; diverged: {diverged}",
        m.settling_threshold, m.cost
    );
    println!(
        "  {:<8} {:>22} {:>8}",
        "slave", "max |e| last 1 s (rad)", "grants"
    );
    for (i, e) in m.max_error_last_second.iter().enumerate() {
        let g = r.grants.per_slave.get(i).copied().unwrap_or(0);
        println!("  {:<8} {e:>22.3e} {g:>8}", i + 1);
    }
    println!(
        "  {:<10} {:>9} {:>13}",
        "process", "overruns", "missed steps"
    );
    let show = |v: Option<u64>| v.map_or("-".to_string(), |x| x.to_string());
    for role in roles {
        println!(
            "  {role:<10} {:>9} {:>13}",
            show(p.count(role, "overruns")),
            show(p.count(role, "missed_steps"))
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fields_round_trip_the_exact_bits() {
        for v in [0.1 + 0.2, -0.0, 1e-300, f64::MAX, 5e-324, -1.0 / 3.0] {
            let text = format!("{v}");
            let mut got = 0.0;
            parse_fields(&text, 1, 2, |_, x| got = x).expect("parses");
            assert_eq!(got.to_bits(), v.to_bits(), "{text}");
        }
    }

    #[test]
    fn fields_count_is_checked() {
        assert!(parse_fields("1,2,3", 2, 5, |_, _| {}).is_err());
        assert!(parse_fields("1", 2, 5, |_, _| {}).is_err());
        assert!(parse_fields("1,x", 2, 5, |_, _| {}).is_err());
        assert!(parse_fields("1,2", 2, 5, |_, _| {}).is_ok());
    }

    #[test]
    fn cut_line_is_not_trusted() {
        let mut r = std::io::Cursor::new(b"1,2\n3,4".to_vec());
        let mut line = String::new();
        assert!(read_full_line(&mut r, &mut line).expect("read"));
        assert_eq!(line, "1,2");
        assert!(!read_full_line(&mut r, &mut line).expect("read"));
        assert_eq!(line, "3,4");
    }
}
