//! A run directory read back, typed: the one place that knows which file holds what
//! and how its name is built, so that `teleop merge`, `check`, `report` and
//! `bench-table` read the same schema and never look a statistic up by name.
//!
//! | file | reader |
//! |---|---|
//! | `scenario.toml` | [`RunDir::scenario`] |
//! | `grants.csv` | [`RunDir::grants`] |
//! | `<role>.trace.csv`, `<role>.r<n>.trace.csv` | [`RunDir::trace_parts`] |
//! | `<role>.stats.json`, `<role>.r<n>.stats.json` | [`RunDir::robot_stats`], [`RunDir::stats_json`] |
//! | `scheduler.stats.json` | [`RunDir::scheduler_stats`] |
//! | `summary.json` | [`RunDir::summary`] |
//! | `<stem>.<metric>.hgrm`, `cyclictest.hgrm` | [`RunDir::hgrm_files`], [`RunDir::hgrm`] |
//! | `<stem>.hlog`, `<stem>.cyclictest` | [`RunDir::hlog`], [`RunDir::cyclictest`] |

use crate::grants::{GRANTS_HEADER, GrantFieldError, GrantLog};
use crate::hdr::{HgrmRow, parse_hgrm, read_cyclictest, read_hlog};
use crate::stats::{RobotStats, SchedulerStats};
use crate::summary::SummaryFile;
use hdrhistogram::Histogram;
use serde::Deserialize;
use serde::de::DeserializeOwned;
use std::fmt;
use std::fs;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use teleop_common::RobotId;
use teleop_common::config::{ConfigError, Scenario};

use crate::deliveries::{DELIVERIES_HEADER, DELIVERIES_HEADER_LINE, DeliveryRecord};
use crate::replay::{HeldSpan, SampleRecord, StartRecord, held_header, samples_header};

/// Why a file of a run directory cannot be read. Each variant names the file, and
/// the line and field where there is one; [`RunDirError::why`] says it without the
/// file, for messages that name the file already.
#[derive(Debug)]
pub enum RunDirError {
    /// The run directory is not a directory.
    NotADirectory {
        /// The path given.
        dir: PathBuf,
    },
    /// The file cannot be opened (most often: it is not there).
    Open {
        /// The file.
        file: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// Reading failed (at `line`, when it is known).
    Read {
        /// The file.
        file: PathBuf,
        /// 1-based line, if reading had got past the header.
        line: Option<usize>,
        /// Why.
        source: std::io::Error,
    },
    /// The file has no complete header line.
    NoHeader {
        /// The file.
        file: PathBuf,
    },
    /// The header is not the one this file has.
    Header {
        /// The file.
        file: PathBuf,
        /// The header found.
        found: String,
        /// The header expected.
        expected: &'static str,
    },
    /// A line has no end of line: its writer stopped mid-write.
    CutOff {
        /// The file.
        file: PathBuf,
        /// 1-based line.
        line: usize,
    },
    /// A field of a line does not parse.
    Field {
        /// The file.
        file: PathBuf,
        /// 1-based line.
        line: usize,
        /// The field and what is wrong with it.
        source: GrantFieldError,
    },
    /// A JSON file does not parse into its type (serde_json names line and column,
    /// and the field for a missing or mistyped one).
    Json {
        /// The file.
        file: PathBuf,
        /// Why.
        source: serde_json::Error,
    },
    /// A JSON file parses, but a field of it does not fit its type (is missing,
    /// or has a value of another type).
    Schema {
        /// The file.
        file: PathBuf,
        /// Where: `grants.count`, `faults.outages[0].from`, `processes.slave2`
        /// (the object a missing field belongs in); empty when it cannot be told.
        field: String,
        /// What serde found wrong there.
        source: serde_json::Error,
    },
    /// A JSON file parses but is not an object.
    NotAnObject {
        /// The file.
        file: PathBuf,
    },
    /// A histogram file does not parse.
    Histogram {
        /// The file.
        file: PathBuf,
        /// Why, naming the line and the field.
        message: String,
    },
    /// `scenario.toml` does not parse into a scenario (the message names the file).
    ScenarioParse {
        /// Why.
        source: ConfigError,
    },
    /// `scenario.toml` parses but is not a valid scenario.
    ScenarioInvalid {
        /// The file.
        file: PathBuf,
        /// Which field, and what is allowed.
        source: ConfigError,
    },
}

impl RunDirError {
    /// The file (or directory) the error is about.
    pub fn file(&self) -> &Path {
        use RunDirError::*;
        match self {
            NotADirectory { dir } => dir,
            Open { file, .. }
            | Read { file, .. }
            | NoHeader { file }
            | Header { file, .. }
            | CutOff { file, .. }
            | Field { file, .. }
            | Json { file, .. }
            | Schema { file, .. }
            | NotAnObject { file }
            | Histogram { file, .. }
            | ScenarioInvalid { file, .. } => file,
            ScenarioParse { .. } => Path::new("scenario.toml"),
        }
    }

    /// What is wrong, without the file's name.
    pub fn why(&self) -> String {
        use RunDirError::*;
        match self {
            NotADirectory { .. } => "not a directory".into(),
            Open { source, .. } => format!("cannot open: {source}"),
            Read {
                line: None, source, ..
            } => format!("cannot read: {source}"),
            Read {
                line: Some(l),
                source,
                ..
            } => format!("cannot read line {l}: {source}"),
            NoHeader { .. } => "no header: the file is empty or cut off".into(),
            Header {
                found, expected, ..
            } => format!("header `{found}` is not `{expected}`"),
            CutOff { line, .. } => format!("line {line} is cut off (no end of line)"),
            Field { line, source, .. } => format!("line {line}: {source}"),
            Json { source, .. } if source.is_syntax() || source.is_eof() => {
                format!("not JSON ({source}): the process stopped mid-write?")
            }
            Json { source, .. } => format!("not a stats file of this build: {source}"),
            Schema { field, source, .. } if field.is_empty() => {
                format!("not a file of this build: {source}")
            }
            Schema { field, source, .. } => format!("field `{field}`: {source}"),
            NotAnObject { .. } => "not a JSON object".into(),
            Histogram { message, .. } => message.clone(),
            ScenarioParse { source } => source.to_string(),
            ScenarioInvalid { source, .. } => source.to_string(),
        }
    }
}

impl fmt::Display for RunDirError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            RunDirError::NotADirectory { dir } => {
                write!(f, "RUN_DIR {}: not a directory", dir.display())
            }
            RunDirError::Read {
                file,
                line: None,
                source,
            } => write!(f, "cannot read {}: {source}", file.display()),
            RunDirError::ScenarioParse { source } => write!(f, "{source}"),
            e => write!(f, "{}: {}", e.file().display(), e.why()),
        }
    }
}

impl std::error::Error for RunDirError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        use RunDirError::*;
        match self {
            Open { source, .. } | Read { source, .. } => Some(source),
            Field { source, .. } => Some(source),
            Json { source, .. } | Schema { source, .. } => Some(source),
            ScenarioParse { source } | ScenarioInvalid { source, .. } => Some(source),
            _ => None,
        }
    }
}

/// One process of a run: a robot's n-th incarnation, or the scheduler.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Process {
    /// A robot process: 0 the first, n its n-th restart (`<role>.r<n>`).
    Robot(RobotId, u32),
    /// The scheduler.
    Scheduler,
}

impl Process {
    /// Its files' stem: `master`, `slave2.r1`, `scheduler`.
    pub fn stem(self) -> String {
        match self {
            Process::Robot(r, n) => r.stem(n),
            Process::Scheduler => "scheduler".into(),
        }
    }

    /// Parses a stem back (`None` for one no process has).
    pub fn parse(stem: &str) -> Option<Self> {
        if stem == "scheduler" {
            return Some(Process::Scheduler);
        }
        let (name, n) = match stem.split_once(".r") {
            Some((name, n)) => (name, n.parse().ok().filter(|n| *n > 0)?),
            None => (stem, 0),
        };
        Some(Process::Robot(RobotId::parse(name)?, n))
    }
}

impl fmt::Display for Process {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.stem())
    }
}

/// `grants.csv` read back, with what was wrong with it.
#[derive(Debug, Default)]
pub struct Grants {
    /// The lines before the first problem, in file order.
    pub log: GrantLog,
    /// The first problem, if any: the file is missing, cut off or malformed there.
    pub problem: Option<RunDirError>,
}

/// One trace file of a robot: its first process's or a restart's.
#[derive(Debug, Clone, PartialEq)]
pub struct TracePart {
    /// Which process wrote it.
    pub process: Process,
    /// Its file name inside the run directory.
    pub name: String,
}

/// One `.hgrm` of a run directory, by name: `<stem>.<metric>.hgrm`, or the OS
/// baseline `cyclictest.hgrm`.
#[derive(Debug, Clone, PartialEq)]
pub struct HgrmFile {
    /// The file name.
    pub name: String,
    /// The process stem (`master`, `slave2.r1`, `scheduler`) or `cyclictest`.
    pub stem: String,
    /// The metric (`wake`, `exec`, …); empty for the baseline.
    pub metric: String,
}

/// A run directory.
#[derive(Debug, Clone)]
pub struct RunDir {
    path: PathBuf,
}

/// A run file's text; the error names the file.
fn read_text(file: &Path) -> Result<String, RunDirError> {
    fs::read_to_string(file).map_err(|source| RunDirError::Read {
        file: file.to_path_buf(),
        line: None,
        source,
    })
}

impl RunDir {
    /// The run directory at `path`, which must be a directory.
    pub fn open(path: &Path) -> Result<Self, RunDirError> {
        if !path.is_dir() {
            return Err(RunDirError::NotADirectory {
                dir: path.to_path_buf(),
            });
        }
        Ok(RunDir {
            path: path.to_path_buf(),
        })
    }

    /// Its path, as given.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The path of a file in it.
    pub fn file(&self, name: &str) -> PathBuf {
        self.path.join(name)
    }

    /// `scenario.toml`, the effective scenario the processes wrote, validated;
    /// relative paths in it (a CSV delay file) resolve against the run directory.
    pub fn scenario(&self) -> Result<Scenario, RunDirError> {
        let file = self.file("scenario.toml");
        let text = read_text(&file)?;
        let mut s = Scenario::from_toml(&text, &file.display().to_string())
            .map_err(|source| RunDirError::ScenarioParse { source })?;
        s.base_dir = self.path.clone();
        s.validate()
            .map_err(|source| RunDirError::ScenarioInvalid { file, source })?;
        Ok(s)
    }

    /// Reads `grants.csv` line by line; a missing, cut-off or malformed file yields
    /// the lines before the problem, and the problem. With `slaves` (N) the file is
    /// read as the run's: slave numbers within 1..=N, k contiguous from 0, a last line
    /// without end of line a problem (a crashed writer can cut a line anywhere, even
    /// inside a number that still parses). Without it, as any run's: blank lines are
    /// skipped and a last line is taken as it is. Only a header that is not
    /// [`GRANTS_HEADER`] is an error: the file belongs to something else.
    pub fn grants(&self, slaves: Option<usize>) -> Result<Grants, RunDirError> {
        let file = self.file("grants.csv");
        let mut out = Grants::default();
        let f = match fs::File::open(&file) {
            Ok(f) => f,
            Err(source) => {
                out.problem = Some(RunDirError::Open { file, source });
                return Ok(out);
            }
        };
        let mut r = BufReader::new(f);
        let mut line = String::new();
        let complete = match read_line(&mut r, &mut line) {
            Err(source) => {
                out.problem = Some(RunDirError::Read {
                    file,
                    line: None,
                    source,
                });
                return Ok(out);
            }
            Ok(c) => c,
        };
        if !complete && (slaves.is_some() || line.is_empty()) {
            out.problem = Some(RunDirError::NoHeader { file });
            return Ok(out);
        }
        if line != GRANTS_HEADER {
            return Err(RunDirError::Header {
                file,
                found: line,
                expected: GRANTS_HEADER,
            });
        }
        let mut line_no = 1;
        loop {
            line_no += 1;
            let complete = match read_line(&mut r, &mut line) {
                Ok(c) => c,
                Err(source) => {
                    out.problem = Some(RunDirError::Read {
                        file,
                        line: Some(line_no),
                        source,
                    });
                    break;
                }
            };
            if line.is_empty() && !complete {
                break;
            }
            let expected_k = match slaves {
                Some(_) if !complete => {
                    out.problem = Some(RunDirError::CutOff {
                        file,
                        line: line_no,
                    });
                    break;
                }
                Some(_) => Some(out.log.records().len() as u64),
                None if line.trim().is_empty() => continue,
                None => None,
            };
            if let Err(source) = out.log.push_line(&line, slaves, expected_k) {
                out.problem = Some(RunDirError::Field {
                    file,
                    line: line_no,
                    source,
                });
                break;
            }
        }
        Ok(out)
    }

    /// Incarnations n ≥ 1 of `robot` that left `<role>.r<n>.stats.json` or
    /// `<role>.r<n>.trace.csv` (a restart killed in turn left a trace but no stats:
    /// either file counts), in order.
    pub fn restarts(&self, robot: RobotId) -> Vec<u32> {
        let prefix = format!("{}.r", robot.name());
        let mut ns: Vec<u32> = self
            .names()
            .iter()
            .filter_map(|f| {
                let rest = f.strip_prefix(&prefix)?;
                rest.strip_suffix(".stats.json")
                    .or_else(|| rest.strip_suffix(".trace.csv"))
            })
            .filter_map(|n| n.parse().ok())
            .collect();
        ns.sort_unstable();
        ns.dedup();
        ns
    }

    /// A robot's trace files: its first process's (`<role>.trace.csv`, there or not),
    /// then each restart's, in order.
    pub fn trace_parts(&self, robot: RobotId) -> Vec<TracePart> {
        std::iter::once(0)
            .chain(self.restarts(robot))
            .map(|n| {
                let process = Process::Robot(robot, n);
                TracePart {
                    name: format!("{}.trace.csv", process.stem()),
                    process,
                }
            })
            .collect()
    }

    /// Every robot process of a run of `slaves` slaves: the master and slaves 1..=N,
    /// then the restarts, robot by robot.
    pub fn robot_processes(&self, slaves: usize) -> Vec<Process> {
        let robots: Vec<RobotId> = RobotId::all(slaves).collect();
        let first = robots.iter().map(|r| Process::Robot(*r, 0));
        let again = robots.iter().flat_map(|r| {
            self.restarts(*r)
                .into_iter()
                .map(move |n| Process::Robot(*r, n))
        });
        first.chain(again).collect()
    }

    /// The robot processes whose `<stem>.stats.json` is in the directory, in order of
    /// file name (what `teleop check` counts).
    pub fn robot_stats_files(&self) -> Vec<String> {
        let mut names: Vec<String> = self
            .names()
            .into_iter()
            .filter(|f| f.ends_with(".stats.json") && !f.starts_with("scheduler"))
            .collect();
        names.sort();
        names
    }

    /// The robots' `<stem>.deliveries.csv` files (real time), sorted by name.
    pub fn delivery_files(&self) -> Vec<String> {
        let mut names: Vec<String> = self
            .names()
            .into_iter()
            .filter(|f| f.ends_with(".deliveries.csv"))
            .collect();
        names.sort();
        names
    }

    /// The lines of a robot's deliveries file (`slave2.deliveries.csv`). A last line
    /// cut off (its process was killed mid-write) is left out: what it had written
    /// before is whole.
    pub fn deliveries(&self, name: &str) -> Result<Vec<DeliveryRecord>, RunDirError> {
        let file = self.file(name);
        let text = read_text(&file)?;
        let mut lines = text.split_inclusive('\n');
        let expected = DELIVERIES_HEADER.join(",");
        match lines.next().map(|l| l.trim_end_matches('\n')) {
            Some(h) if h == expected => {}
            Some(h) if text.contains('\n') => {
                return Err(RunDirError::Header {
                    file,
                    found: h.to_string(),
                    expected: DELIVERIES_HEADER_LINE,
                });
            }
            _ => return Err(RunDirError::NoHeader { file }),
        }
        let mut out = Vec::new();
        for (i, line) in lines.enumerate() {
            let Some(line) = line.strip_suffix('\n') else {
                break;
            };
            let d = DeliveryRecord::parse(line).map_err(|source| RunDirError::Field {
                file: file.clone(),
                line: i + 2,
                source,
            })?;
            out.push(d);
        }
        Ok(out)
    }

    /// The rows of a CSV file of numbers whose header is `header` (a row of a trace
    /// or of a record the robots write through their `RowSink`). A last line cut off
    /// (its process was killed mid-write) is left out.
    pub fn number_rows(&self, name: &str, header: &[String]) -> Result<Vec<Vec<f64>>, RunDirError> {
        let file = self.file(name);
        let text = read_text(&file)?;
        let mut lines = text.split_inclusive('\n');
        let expected = header.join(",");
        match lines.next() {
            Some(h) if h.trim_end_matches('\n') == expected => {}
            Some(h) if h.ends_with('\n') => {
                return Err(RunDirError::Field {
                    file,
                    line: 1,
                    source: GrantFieldError {
                        field: "header",
                        message: format!("header `{}` is not `{expected}`", h.trim_end()),
                    },
                });
            }
            _ => return Err(RunDirError::NoHeader { file }),
        }
        let mut rows = Vec::new();
        for (i, line) in lines.enumerate() {
            let Some(line) = line.strip_suffix('\n') else {
                break;
            };
            let row: Result<Vec<f64>, _> = line.split(',').map(str::parse::<f64>).collect();
            match row {
                Ok(r) if r.len() == header.len() => rows.push(r),
                _ => {
                    return Err(RunDirError::Field {
                        file,
                        line: i + 2,
                        source: GrantFieldError {
                            field: "line",
                            message: format!(
                                "`{line}` is not {} numbers ({expected})",
                                header.len()
                            ),
                        },
                    });
                }
            }
        }
        Ok(rows)
    }

    /// `samples.csv` (real time) for `dof` joints, by instant.
    pub fn samples(&self, dof: usize) -> Result<Vec<SampleRecord>, RunDirError> {
        let rows = self.number_rows("samples.csv", &samples_header(dof))?;
        Ok(rows
            .iter()
            .filter_map(|r| SampleRecord::of_row(r, dof))
            .collect())
    }

    /// A robot process's `<stem>.held.csv`: its catch-ups, in order; none when the
    /// file is not there (a lockstep run, or a process killed before it made one).
    pub fn held(&self, stem: &str) -> Result<Vec<HeldSpan>, RunDirError> {
        let name = format!("{stem}.held.csv");
        if !self.file(&name).exists() {
            return Ok(Vec::new());
        }
        let rows = match self.number_rows(&name, &held_header()) {
            Err(RunDirError::NoHeader { .. }) => return Ok(Vec::new()),
            r => r?,
        };
        Ok(rows
            .iter()
            .map(|r| HeldSpan {
                from_step: r[0] as i64,
                steps: r[1] as i64,
            })
            .collect())
    }

    /// A robot process's `<stem>.start.json` (real time), if it wrote one.
    pub fn start(&self, stem: &str) -> Option<StartRecord> {
        self.json(&format!("{stem}.start.json")).ok()
    }

    /// The stats file name of a process.
    pub fn stats_name(process: Process) -> String {
        format!("{}.stats.json", process.stem())
    }

    /// A robot process's `<stem>.stats.json`, typed.
    pub fn robot_stats(&self, process: Process) -> Result<RobotStats, RunDirError> {
        self.json(&Self::stats_name(process))
    }

    /// A robot's stats by file name (`slave2.r1.stats.json`), typed.
    pub fn robot_stats_named(&self, name: &str) -> Result<RobotStats, RunDirError> {
        self.json(name)
    }

    /// `scheduler.stats.json`, typed.
    pub fn scheduler_stats(&self) -> Result<SchedulerStats, RunDirError> {
        self.json(&Self::stats_name(Process::Scheduler))
    }

    /// A process's stats file whole, as the JSON object it is: what `summary.json`
    /// copies, fields of other builds included.
    pub fn stats_json(&self, process: Process) -> Result<serde_json::Value, RunDirError> {
        let v: serde_json::Value = self.json(&Self::stats_name(process))?;
        if v.is_object() {
            Ok(v)
        } else {
            Err(RunDirError::NotAnObject {
                file: self.file(&Self::stats_name(process)),
            })
        }
    }

    /// `summary.json`, typed: `teleop sim`'s, or a merged run's with its processes.
    /// A field that does not fit its type is named in the error, however deep.
    pub fn summary(&self) -> Result<SummaryFile, RunDirError> {
        let file = self.file("summary.json");
        let text = read_text(&file)?;
        let v: serde_json::Value =
            serde_json::from_str(&text).map_err(|source| RunDirError::Json {
                file: file.clone(),
                source,
            })?;
        if !v.is_object() {
            return Err(RunDirError::NotAnObject { file });
        }
        SummaryFile::deserialize(&v).map_err(|source| RunDirError::Schema {
            field: schema::locate::<SummaryFile>(&v, &schema::summary_template(), &source),
            file,
            source,
        })
    }

    /// The `.hgrm` files, by file name, with their stem and metric; names that are
    /// neither `<stem>.<metric>.hgrm` nor `cyclictest.hgrm` come back as `Err(name)`.
    pub fn hgrm_files(&self) -> Result<Vec<Result<HgrmFile, String>>, RunDirError> {
        let entries = fs::read_dir(&self.path).map_err(|source| RunDirError::Open {
            file: self.path.clone(),
            source,
        })?;
        let mut names: Vec<String> = entries
            .filter_map(Result::ok)
            .filter_map(|e| e.file_name().into_string().ok())
            .filter(|n| n.ends_with(".hgrm"))
            .collect();
        names.sort();
        Ok(names
            .into_iter()
            .map(|name| {
                let stem = &name[..name.len() - ".hgrm".len()];
                // A restarted process is `<role>.r<n>`; metrics have no dot.
                match stem.rsplit_once('.') {
                    Some((r, m)) if !r.is_empty() && !m.is_empty() => Ok(HgrmFile {
                        stem: r.to_string(),
                        metric: m.to_string(),
                        name,
                    }),
                    None if stem == "cyclictest" => Ok(HgrmFile {
                        stem: stem.to_string(),
                        metric: String::new(),
                        name,
                    }),
                    _ => Err(name),
                }
            })
            .collect())
    }

    /// The rows of an `.hgrm` by file name.
    pub fn hgrm(&self, name: &str) -> Result<Vec<HgrmRow>, RunDirError> {
        let file = self.file(name);
        let text = read_text(&file)?;
        parse_hgrm(&text).map_err(|message| RunDirError::Histogram { file, message })
    }

    /// A process's `<stem>.hlog`: the sum of the intervals of `metric`.
    pub fn hlog(&self, process: Process, metric: &str) -> Result<Histogram<u64>, RunDirError> {
        let file = self.file(&format!("{}.hlog", process.stem()));
        let bytes = fs::read(&file).map_err(|source| RunDirError::Read {
            file: file.clone(),
            line: None,
            source,
        })?;
        read_hlog(&bytes, metric).map_err(|message| RunDirError::Histogram { file, message })
    }

    /// A process's `<stem>.cyclictest`: (bucket µs, count) rows and the overflows.
    pub fn cyclictest(&self, process: Process) -> Result<(Vec<(u64, u64)>, u64), RunDirError> {
        let file = self.file(&format!("{}.cyclictest", process.stem()));
        let text = read_text(&file)?;
        Ok(read_cyclictest(&text))
    }

    /// Reads a JSON file of the directory into `T`.
    fn json<T: DeserializeOwned>(&self, name: &str) -> Result<T, RunDirError> {
        let file = self.file(name);
        let text = read_text(&file)?;
        serde_json::from_str(&text).map_err(|source| RunDirError::Json { file, source })
    }

    /// The file names in the directory (none if it cannot be listed).
    fn names(&self) -> Vec<String> {
        fs::read_dir(&self.path)
            .map(|rd| {
                rd.filter_map(|e| e.ok())
                    .filter_map(|e| e.file_name().into_string().ok())
                    .collect()
            })
            .unwrap_or_default()
    }
}

mod schema;

/// Reads one line without its end of line; true if it was complete.
pub fn read_line(r: &mut impl BufRead, line: &mut String) -> std::io::Result<bool> {
    line.clear();
    r.read_line(line)?;
    let complete = line.ends_with('\n');
    while line.ends_with('\n') || line.ends_with('\r') {
        line.pop();
    }
    Ok(complete)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hdr::{histogram, write_hgrm};
    use crate::stats::Rejoin;
    use teleop_common::network::Grant;
    use teleop_common::sim::{Observer, Simulation};

    /// A fresh directory under the system's temporary directory, removed on drop.
    struct Temp(PathBuf);

    impl Temp {
        fn new(name: &str) -> Self {
            let p = std::env::temp_dir().join(format!("run-dir-{name}-{}", std::process::id()));
            let _ = fs::remove_dir_all(&p);
            fs::create_dir_all(&p).expect("mkdir");
            Temp(p)
        }
    }

    impl Drop for Temp {
        fn drop(&mut self) {
            let _ = fs::remove_dir_all(&self.0);
        }
    }

    struct Grants(GrantLog);

    impl Observer for Grants {
        fn grant(&mut self, g: &Grant, lost: &[bool]) {
            self.0.granted(*g, lost);
        }
        fn delivered(&mut self, g: &Grant, _step: i64, at_ns: i64) {
            self.0.sent(g.k, at_ns);
        }
    }

    /// Writes what `teleop sim` writes of a short free-motion run (scenario.toml,
    /// grants.csv), plus hand-written stats, traces and a histogram; returns the
    /// scenario and the grants written.
    fn sim_run(dir: &Path) -> (Scenario, GrantLog) {
        let mut s = Scenario::builtin("free-motion").expect("built-in");
        s.duration = 0.5;
        let mut sim = Simulation::new(&s).expect("simulation");
        let mut g = Grants(GrantLog::default());
        sim.run(&mut g);
        g.0.write_csv(&dir.join("grants.csv")).expect("grants");
        fs::write(dir.join("scenario.toml"), s.to_toml()).expect("scenario");
        let robot = |role: &str, incarnation: u32| RobotStats {
            role: role.into(),
            clock: "lockstep".into(),
            incarnation,
            overruns: 4,
            stale_deliveries: 1,
            ..RobotStats::default()
        };
        crate::write_json(&dir.join("master.stats.json"), &robot("master", 0)).expect("w");
        crate::write_json(&dir.join("slave2.r1.stats.json"), &robot("slave2", 1)).expect("w");
        // A restart killed in turn: a trace, no stats.
        fs::write(dir.join("slave2.r3.trace.csv"), "t\n").expect("w");
        let sch = SchedulerStats {
            role: "scheduler".into(),
            rejoins: vec![Rejoin {
                robot: "slave2".into(),
                pid: 7,
                incarnation: 1,
                k: 3,
            }],
            ..SchedulerStats::default()
        };
        crate::write_json(&dir.join("scheduler.stats.json"), &sch).expect("w");
        let mut h = histogram();
        h.record_n(5_000, 10).expect("record");
        write_hgrm(&dir.join("master.wake.hgrm"), &h).expect("hgrm");
        fs::write(dir.join("slave1.oops.hgrm.txt"), "").expect("w");
        fs::write(dir.join("odd.hgrm"), "").expect("w");
        (s, g.0)
    }

    /// Every file comes back typed as it was written: the scenario, each grant with
    /// its times in ns, the stats, the restarts found from either file, a histogram.
    #[test]
    fn a_simulated_run_reads_back_typed() {
        let tmp = Temp::new("typed");
        let (s, log) = sim_run(&tmp.0);
        let dir = RunDir::open(&tmp.0).expect("open");
        let back = dir.scenario().expect("scenario");
        assert_eq!(back.fingerprint(), s.fingerprint());
        assert_eq!(back.base_dir, tmp.0);
        let g = dir.grants(Some(s.n_slaves())).expect("grants");
        assert!(g.problem.is_none(), "{:?}", g.problem);
        assert_eq!(g.log.records(), log.records());
        let lenient = dir.grants(None).expect("grants");
        assert_eq!(lenient.log.records(), log.records());

        let m = dir
            .robot_stats(Process::Robot(RobotId::Master, 0))
            .expect("master stats");
        assert_eq!(
            (m.role.as_str(), m.overruns, m.stale_deliveries),
            ("master", 4, 1)
        );
        let r = dir
            .robot_stats(Process::Robot(RobotId::Slave(2), 1))
            .expect("restart stats");
        assert_eq!(r.incarnation, 1);
        assert_eq!(dir.scheduler_stats().expect("scheduler").rejoins[0].k, 3);
        assert_eq!(dir.restarts(RobotId::Slave(2)), [1, 3]);
        let parts: Vec<String> = dir
            .trace_parts(RobotId::Slave(2))
            .into_iter()
            .map(|p| p.name)
            .collect();
        assert_eq!(
            parts,
            [
                "slave2.trace.csv",
                "slave2.r1.trace.csv",
                "slave2.r3.trace.csv"
            ]
        );
        let stems: Vec<String> = dir.robot_processes(3).iter().map(|p| p.stem()).collect();
        assert_eq!(
            stems,
            [
                "master",
                "slave1",
                "slave2",
                "slave3",
                "slave2.r1",
                "slave2.r3"
            ]
        );
        assert_eq!(
            dir.robot_stats_files(),
            ["master.stats.json", "slave2.r1.stats.json"]
        );
        assert!(matches!(
            dir.robot_stats(Process::Robot(RobotId::Slave(1), 0)),
            Err(RunDirError::Read { line: None, .. })
        ));

        let files = dir.hgrm_files().expect("list");
        assert_eq!(files.len(), 2, "{files:?}");
        assert_eq!(files[1], Err("odd.hgrm".to_string()));
        let wake = files[0].as_ref().expect("master.wake.hgrm");
        assert_eq!(
            (wake.stem.as_str(), wake.metric.as_str()),
            ("master", "wake")
        );
        let rows = dir.hgrm(&wake.name).expect("rows");
        assert_eq!(rows.last().map(|r| r.2), Some(10));
    }

    /// A bad line names the file, the line and the field; the lines before it are
    /// kept. A header of another file is an error, not a problem.
    #[test]
    fn a_bad_grant_line_names_file_line_and_field() {
        let tmp = Temp::new("bad");
        sim_run(&tmp.0);
        let path = tmp.0.join("grants.csv");
        let text = fs::read_to_string(&path).expect("read");
        let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
        let mut fields: Vec<&str> = lines[4].split(',').collect();
        fields[6] = "drop";
        lines[4] = fields.join(",");
        fs::write(&path, lines.join("\n") + "\n").expect("write");
        let dir = RunDir::open(&tmp.0).expect("open");
        let g = dir.grants(Some(3)).expect("grants");
        assert_eq!(g.log.records().len(), 3, "the lines before the bad one");
        let e = g.problem.expect("a problem");
        match &e {
            RunDirError::Field { file, line, source } => {
                assert_eq!(
                    (file.as_path(), *line, source.field),
                    (path.as_path(), 5, "fault")
                );
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(
            e.to_string(),
            format!(
                "{}: line 5: fault = `drop` is not loss, spike or empty",
                path.display()
            )
        );

        fs::write(&path, "k,s_k\n").expect("write");
        let e = dir.grants(Some(3)).expect_err("another file");
        assert_eq!(
            e.to_string(),
            format!(
                "{}: header `k,s_k` is not `k,s_k,slave,T_k,t_k,sent,fault,lost`",
                path.display()
            )
        );
        // Cut off mid-line: the run's reader does not trust it; any run's takes it.
        fs::write(&path, format!("{GRANTS_HEADER}\n0,0,1,0,0,0,,")).expect("write");
        let g = dir.grants(Some(3)).expect("grants");
        assert!(matches!(
            g.problem,
            Some(RunDirError::CutOff { line: 2, .. })
        ));
        assert_eq!(dir.grants(None).expect("grants").log.records().len(), 1);

        fs::write(tmp.0.join("slave1.stats.json"), r#"{"role": "slave1""#).expect("w");
        let e = dir
            .robot_stats(Process::Robot(RobotId::Slave(1), 0))
            .expect_err("cut off");
        assert!(e.why().starts_with("not JSON ("), "{e}");
        fs::write(tmp.0.join("slave1.stats.json"), r#"{"role": 3}"#).expect("w");
        let e = dir
            .robot_stats(Process::Robot(RobotId::Slave(1), 0))
            .expect_err("mistyped");
        assert!(e.to_string().contains("slave1.stats.json"), "{e}");
        assert!(matches!(e, RunDirError::Json { .. }));
    }

    /// Stems parse back to the process that writes them.
    #[test]
    fn process_stems_round_trip() {
        for p in [
            Process::Robot(RobotId::Master, 0),
            Process::Robot(RobotId::Slave(12), 3),
            Process::Scheduler,
        ] {
            assert_eq!(Process::parse(&p.stem()), Some(p));
        }
        assert_eq!(Process::parse("slave2.r0"), None);
        assert_eq!(Process::parse("cyclictest"), None);
    }
}
