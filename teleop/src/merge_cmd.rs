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
use std::io::{BufRead, BufReader, BufWriter, Write as _};
use std::path::{Path, PathBuf};
use std::sync::mpsc;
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

/// Arguments of `teleop merge`.
#[derive(Debug, clap::Args)]
pub struct MergeArgs {
    /// Run directory written by the master, slave and scheduler processes; trace.csv
    /// and summary.json are written into it.
    #[arg(value_name = "RUN_DIR")]
    run_dir: PathBuf,
}

/// One robot process's trace, read line by line in step with the others so that a
/// long run is merged without holding any trace in memory. Its lines are read and
/// parsed on a thread of its own ([`read_rows`]), a batch of rows ahead of the
/// merge, which then only places and copies them: on 2 cores the parsing and the
/// writing of the merged rows overlap.
struct TraceSource {
    /// File name inside the run directory (for messages and `incomplete`).
    name: String,
    /// `None` once the file is missing, has ended or has failed.
    feed: Option<Feed>,
    /// Where the block's columns go in the full row (the `t` column excluded).
    offset: usize,
    /// Rows read successfully.
    rows: usize,
    /// Why the file ended before the merge needed it to, if it did.
    problem: Option<String>,
    /// Fields per line, `t` included.
    width: usize,
}

/// The rows a trace's reader thread hands over.
struct Feed {
    rows: mpsc::Receiver<Batch>,
    /// Batches taken, for the reader to fill again.
    spent: mpsc::SyncSender<Batch>,
    /// The batch being taken.
    batch: Batch,
    /// Its row after the current one.
    next: usize,
}

/// Rows per batch: a reader thread is woken once per this many.
const BATCH_ROWS: usize = 512;

/// A run of parsed rows of one trace, and how the trace went on after them.
#[derive(Default)]
struct Batch {
    /// Each row's fields (`t`, then the block), row after row. A field the merge
    /// only needs to know finite (see [`Field::Finite`]) holds 0 when it is.
    values: Vec<f64>,
    /// Each row's block as the robot wrote it (everything after `t,`), one after
    /// the other; `ends` says where each ends.
    text: String,
    ends: Vec<usize>,
    /// After the last row: `Some(None)` the file ended there cleanly, `Some(Some(why))`
    /// it failed there; `None` more rows follow.
    end: Option<Option<String>>,
}

impl Batch {
    fn clear(&mut self) {
        self.values.clear();
        self.text.clear();
        self.ends.clear();
        self.end = None;
    }
}

/// What the merge needs of one field of a robot's row.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Field {
    /// Its value: `t` (to place the row), q (for e_i), q̇ and f (for the summary).
    Value,
    /// Only whether it is a number and whether it is finite (the summary's bound on
    /// non-finite states): τ and p.
    Finite,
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
        dir: &RunDir,
        name: String,
        expected: &[String],
        offset: usize,
        layout: &TraceLayout,
    ) -> Result<Self, CliError> {
        let path = dir.file(&name);
        let dof = layout.dof;
        // `t`, then the block: q, q̇, τ, f (dof each), p.
        let fields: Vec<Field> = (0..expected.len())
            .map(|i| match i.checked_sub(1) {
                Some(b) if (2 * dof..3 * dof).contains(&b) || b >= 4 * dof => Field::Finite,
                _ => Field::Value,
            })
            .collect();
        let mut src = TraceSource {
            name,
            feed: None,
            offset,
            rows: 0,
            problem: None,
            width: expected.len(),
        };
        let file = match fs::File::open(&path) {
            Ok(f) => f,
            Err(e) => {
                src.problem = Some(format!("cannot open: {e}"));
                return Ok(src);
            }
        };
        let mut reader = BufReader::with_capacity(1 << 18, file);
        let mut header = String::new();
        match read_full_line(&mut reader, &mut header) {
            Err(e) => src.problem = Some(format!("cannot read: {e}")),
            Ok(false) => src.problem = Some("no header: the file is empty or cut off".into()),
            Ok(true) => {
                let found: Vec<&str> = header.split(',').collect();
                if found != expected {
                    return Err(CliError::BadInput(format!(
                        "{}: {}",
                        path.display(),
                        header_mismatch(expected, &found)
                    )));
                }
                let (tx, rows) = mpsc::sync_channel(2);
                let (spent, back) = mpsc::sync_channel(3);
                let reader = std::thread::Builder::new()
                    .name("trace-reader".into())
                    .spawn(move || read_rows(reader, &fields, &tx, &back));
                match reader {
                    Ok(_) => {
                        src.feed = Some(Feed {
                            rows,
                            spent,
                            batch: Batch::default(),
                            next: 0,
                        })
                    }
                    Err(e) => src.problem = Some(format!("cannot start its reader: {e}")),
                }
            }
        }
        Ok(src)
    }

    /// Moves on to the next row, or records why there is none.
    fn next(&mut self) -> Next {
        let Some(feed) = self.feed.as_mut() else {
            return Next::End;
        };
        loop {
            if feed.next < feed.batch.ends.len() {
                feed.next += 1;
                self.rows += 1;
                return Next::Row;
            }
            if let Some(end) = feed.batch.end.take() {
                self.feed = None;
                if let Some(why) = end {
                    self.fail(why);
                }
                return Next::End;
            }
            let Ok(batch) = feed.rows.recv() else {
                self.fail("its reader stopped".into());
                return Next::End;
            };
            let spent = std::mem::replace(&mut feed.batch, batch);
            // Full: the reader has batches enough, this one is dropped.
            let _ = feed.spent.try_send(spent);
            feed.next = 0;
        }
    }

    /// The current row's fields: `t`, then the block.
    fn values(&self) -> &[f64] {
        match &self.feed {
            Some(f) if f.next > 0 => &f.batch.values[(f.next - 1) * self.width..][..self.width],
            _ => &[],
        }
    }

    /// The current row's `t`.
    fn t(&self) -> f64 {
        self.values().first().copied().unwrap_or(f64::NAN)
    }

    /// The current row's block as the robot wrote it (everything after `t,`).
    fn block_text(&self) -> &str {
        match &self.feed {
            Some(f) if f.next > 0 => {
                let from = match f.next {
                    1 => 0,
                    n => f.batch.ends[n - 2],
                };
                &f.batch.text[from..f.batch.ends[f.next - 1]]
            }
            _ => "",
        }
    }

    /// Stops reading this file and records why.
    fn fail(&mut self, why: String) {
        // Dropping the feed ends its reader at its next hand-over.
        self.feed = None;
        self.problem.get_or_insert(why);
    }

    /// Reads (and discards) what is left, so a short file reports how short it is
    /// even when another file ended first.
    fn count_rest(&mut self) {
        while let Next::Row = self.next() {}
    }
}

/// A trace's reader thread: reads and parses the lines after the header, hands them
/// over [`BATCH_ROWS`] at a time, and ends after the batch that says how the file
/// ended, or once the merge no longer takes its rows.
fn read_rows(
    mut reader: BufReader<fs::File>,
    fields: &[Field],
    rows: &mpsc::SyncSender<Batch>,
    spent: &mpsc::Receiver<Batch>,
) {
    let width = fields.len();
    let mut lines = Lines::default();
    let mut values = vec![0.0; width];
    let mut read = 0;
    loop {
        let mut batch = spent.try_recv().unwrap_or_else(|_| Batch {
            values: Vec::with_capacity(width * BATCH_ROWS),
            text: String::with_capacity(lines.line.len() * BATCH_ROWS),
            ends: Vec::with_capacity(BATCH_ROWS),
            end: None,
        });
        batch.clear();
        while batch.ends.len() < BATCH_ROWS && batch.end.is_none() {
            let line_no = read + 2;
            lines.advance();
            let row = match read_full_line(&mut reader, &mut lines.line) {
                Err(e) => Err(Some(format!("cannot read line {line_no}: {e}"))),
                Ok(false) if lines.line.is_empty() => Err(None),
                Ok(false) => Err(Some(format!(
                    "line {line_no} is cut off (no end of line): the process stopped mid-write"
                ))),
                Ok(true) => lines.parse(fields, line_no, &mut values).map_err(Some),
            };
            match row {
                Ok(start) => {
                    batch.values.extend_from_slice(&values);
                    batch.text.push_str(&lines.line[start..]);
                    batch.ends.push(batch.text.len());
                    read += 1;
                }
                Err(end) => batch.end = Some(end),
            }
        }
        let last = batch.end.is_some();
        if rows.send(batch).is_err() || last {
            return;
        }
    }
}

/// One robot's traces: its first process's, then each restart's (`<role>.r<n>`), in
/// order. A restart begins at a later step than its predecessor ended, so between the
/// two the robot has no row: a gap.
struct RobotTraces {
    parts: Vec<TraceSource>,
    current: usize,
    /// The `t` of a row read ahead of its step (the first row after a gap), held in
    /// the current part.
    pending: Option<f64>,
}

impl RobotTraces {
    /// This robot's row for time `t`, if it has one: `None` in a gap, or once every
    /// part has ended.
    fn take(&mut self, t: f64) -> Option<&TraceSource> {
        loop {
            let part = self.parts.get_mut(self.current)?;
            if self.pending.is_none() {
                match part.next() {
                    Next::Row => self.pending = Some(part.t()),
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
                self.pending = None;
                return self.parts.get(self.current);
            }
            if tt > t {
                return None;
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
    teleop_files::run_dir::read_line(r, line)
}

/// A robot's line split into its fields, and the line before it: a field whose text
/// is the same as the line before's keeps the value parsed then (most do, see
/// [`FieldText`]).
#[derive(Default)]
struct Lines {
    line: String,
    /// Each field's byte range in `line`.
    spans: Vec<(usize, usize)>,
    prev: String,
    prev_spans: Vec<(usize, usize)>,
    /// The commas of `line`.
    commas: Vec<usize>,
}

impl Lines {
    /// Makes the current line the one before, for the next to be read into `line`.
    fn advance(&mut self) {
        std::mem::swap(&mut self.line, &mut self.prev);
        std::mem::swap(&mut self.spans, &mut self.prev_spans);
    }

    /// Parses `line`, a CSV line of exactly `fields.len()` numbers, into `values`,
    /// which hold the line before's: a [`Field::Finite`] field as 0 when it is a
    /// plain finite decimal, else as its value. Returns where the second field
    /// starts.
    fn parse(
        &mut self,
        fields: &[Field],
        line_no: usize,
        values: &mut [f64],
    ) -> Result<usize, String> {
        let width = fields.len();
        let line = self.line.as_str();
        self.commas.clear();
        comma_offsets(line.as_bytes(), &mut self.commas);
        let total = self.commas.len() + 1;
        self.spans.clear();
        let mut from = 0;
        for (i, &to) in self
            .commas
            .iter()
            .chain([&line.len()])
            .enumerate()
            .take(width)
        {
            // A comma is ASCII: the pieces between commas are `str`s.
            let field = &line[from..to];
            self.spans.push((from, to));
            from = to + 1;
            let same = self
                .prev_spans
                .get(i)
                .is_some_and(|&(a, b)| self.prev.as_bytes()[a..b] == *field.as_bytes());
            if same {
                continue;
            }
            let v = match fields[i] {
                Field::Finite if plain_finite(field.as_bytes()) => Some(0.0),
                _ => field.parse::<f64>().ok(),
            };
            values[i] = v.ok_or_else(|| {
                format!("line {line_no}, field {}: `{field}` is not a number", i + 1)
            })?;
        }
        if total != width {
            return Err(format!(
                "line {line_no} has {total} fields, expected {width}"
            ));
        }
        Ok(self.spans.get(1).map_or(line.len(), |&(a, _)| a))
    }
}

/// Pushes the byte offset of every comma of `s` onto `out`, eight bytes at a time:
/// a robot's trace is mostly short fields, and finding their ends byte by byte was
/// a fifth of the merge's time.
fn comma_offsets(s: &[u8], out: &mut Vec<usize>) {
    const ONES: u64 = 0x0101_0101_0101_0101;
    const LOW7: u64 = 0x7f7f_7f7f_7f7f_7f7f;
    let (words, rest) = s.as_chunks::<8>();
    for (w, word) in words.iter().enumerate() {
        let v = u64::from_le_bytes(*word) ^ (ONES * u64::from(b','));
        // The high bit of every byte of v that is zero, and only of those: the low
        // seven bits are added without a carry out of their byte.
        let mut zeros = !(((v & LOW7) + LOW7) | v | LOW7);
        while zeros != 0 {
            out.push(8 * w + (zeros.trailing_zeros() / 8) as usize);
            zeros &= zeros - 1;
        }
    }
    let base = 8 * words.len();
    out.extend(
        rest.iter()
            .enumerate()
            .filter(|(_, b)| **b == b',')
            .map(|(i, _)| base + i),
    );
}

/// Whether `s` is a plain decimal, `-?d+(.d+)?` with at most 308 integer digits: a
/// number that `str::parse::<f64>` reads as finite (under 10^308), known without
/// computing it. `{}` writes every finite f64 so.
fn plain_finite(s: &[u8]) -> bool {
    let s = s.strip_prefix(b"-").unwrap_or(s);
    let int = s.iter().take_while(|b| b.is_ascii_digit()).count();
    if int == 0 || int > 308 {
        return false;
    }
    match &s[int..] {
        [] => true,
        [b'.', frac @ ..] => !frac.is_empty() && frac.iter().all(u8::is_ascii_digit),
        _ => false,
    }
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
/// e_i) and, for τ and p, whether they are finite (see [`Field`]).
fn merge_rows<W: std::io::Write>(
    s: &Scenario,
    layout: &TraceLayout,
    robots: &mut [RobotTraces],
    out: &mut W,
    summary: &mut SummaryBuilder,
) -> std::io::Result<Merged> {
    use std::fmt::Write as _;
    let (dt_ns, total_steps) = (s.dt_ns(), s.total_steps());
    let gammas: Vec<&[f64]> = s.slaves.iter().map(|c| c.gamma.as_slice()).collect();
    let block = layout.robot_row_width() - 1;
    let missing = vec!["NaN"; block].join(",");
    let mut row = vec![0.0; layout.width()];
    let mut q_master = vec![0.0; layout.dof];
    let mut text = String::with_capacity(32 * layout.width());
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
        text.clear();
        // Writing to a String cannot fail.
        let _ = write!(text, "{t}");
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
                break;
            }
        }
        text.push('\n');
        out.write_all(text.as_bytes())?;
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
    let (run_dir, s) = read_scenario(&a.run_dir)?;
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
    // The header by the simulator's writer; the rows, spliced, straight into the
    // buffer (see [`merge_rows`]).
    let mut trace = TraceWriter::new(BufWriter::with_capacity(1 << 20, file), &layout)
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
    let mut faults = FaultReport::new(&s, &grants.log, holds);
    let deliveries = merge_deliveries(&run_dir, &s, &mut incomplete)?;
    if let Some(d) = &deliveries {
        // The receivers measured what the loop saw: with the `network` model, the
        // network's delay itself.
        faults.outside_certified |= d.outside_certified;
    }
    let run = RunSummary::new(&s, summary.finish(), GrantStats::of(&log, n), faults);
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
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Parses `text` as the next line of `lines`.
    fn parse(
        lines: &mut Lines,
        text: &str,
        fields: &[Field],
        values: &mut [f64],
    ) -> Result<usize, String> {
        lines.advance();
        lines.line = text.to_string();
        lines.parse(fields, 2, values)
    }

    #[test]
    fn fields_round_trip_the_exact_bits() {
        for v in [0.1 + 0.2, -0.0, 1e-300, f64::MAX, 5e-324, -1.0 / 3.0] {
            let text = format!("{v}");
            let mut got = [0.0];
            parse(&mut Lines::default(), &text, &[Field::Value], &mut got).expect("parses");
            assert_eq!(got[0].to_bits(), v.to_bits(), "{text}");
        }
    }

    #[test]
    fn fields_count_is_checked() {
        let two = [Field::Value, Field::Finite];
        let mut v = [0.0; 2];
        let mut lines = Lines::default();
        assert!(parse(&mut lines, "1,2,3", &two, &mut v).is_err());
        assert!(parse(&mut lines, "1", &two, &mut v).is_err());
        assert!(parse(&mut lines, "1,x", &two, &mut v).is_err());
        assert_eq!(parse(&mut lines, "1,2", &two, &mut v), Ok(2));
        assert_eq!(parse(&mut lines, "10,-2.5", &two, &mut v), Ok(3));
    }

    /// A field the merge only checks is 0 when finite and its value otherwise; a
    /// field whose text repeats the line before's keeps that line's value; anything
    /// else is parsed, or refused when it is no number.
    #[test]
    fn finite_fields_and_repeated_text() {
        let fields = [Field::Value, Field::Finite, Field::Finite];
        let mut v = [0.0; 3];
        let mut lines = Lines::default();
        parse(&mut lines, "0.5,-12.25,NaN", &fields, &mut v).expect("parses");
        assert_eq!(v[..2], [0.5, 0.0]);
        assert!(v[2].is_nan());
        parse(&mut lines, "0.5,inf,1e400", &fields, &mut v).expect("parses");
        assert_eq!(v, [0.5, f64::INFINITY, f64::INFINITY]);
        // A plain decimal of 309 digits may be past f64::MAX: parsed, not assumed.
        let big = "9".repeat(309);
        parse(&mut lines, &format!("0.25,{big},7"), &fields, &mut v).expect("parses");
        assert_eq!(v, [0.25, f64::INFINITY, 0.0]);
        let e = parse(&mut lines, "0.25,1.5.1,7", &fields, &mut v).expect_err("no number");
        assert_eq!(e, "line 2, field 2: `1.5.1` is not a number");
        for bad in ["", "-", "1.", ".5", "--1"] {
            assert!(!plain_finite(bad.as_bytes()), "{bad}");
        }
        for good in ["0", "-0", "12.5", "-0.000001", "100000000000000000000"] {
            assert!(plain_finite(good.as_bytes()), "{good}");
        }
    }

    /// Commas are found wherever they fall in the eight-byte words and the rest.
    #[test]
    fn commas_are_found_in_words_and_the_rest() {
        for text in [
            "",
            ",",
            "1,2",
            ",,,,,,,,,,",
            "0.123456,7,89,-1.5e3,,x,",
            "abcdefgh,",
        ] {
            let want: Vec<usize> = text
                .bytes()
                .enumerate()
                .filter(|(_, b)| *b == b',')
                .map(|(i, _)| i)
                .collect();
            let mut got = Vec::new();
            comma_offsets(text.as_bytes(), &mut got);
            assert_eq!(got, want, "{text:?}");
        }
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
