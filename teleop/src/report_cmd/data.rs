//! Reading a run directory: `trace.csv`, `grants.csv`, `summary.json` and the
//! latency histograms (`<role>.<metric>.hgrm`, `cyclictest.hgrm`).
//!
//! Everything is read and checked before anything is drawn, so that a malformed
//! input stops the command with exit code 2 and nothing written. Only `trace.csv`
//! can be long (one row per integration step of a long real-time run), so it is
//! streamed through a [`Decimator`] that keeps each plotted series' minimum and
//! maximum per bucket: a plot of a million rows keeps every spike and extreme while
//! holding a few thousand points.

use crate::provenance::{RanOn, certification};
use std::fs;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use teleop_cli::CliError;
use teleop_files::grants::GrantRecord;
use teleop_files::hdr::HgrmRow;
use teleop_files::provenance::Certification;
use teleop_files::run_dir::{Process, RunDir, RunDirError};
use teleop_files::summary::{RunSummary, SummaryFile};

/// At most this many buckets per series (two points each) are kept from the trace:
/// more than a 1200 px wide plot can show.
const MAX_BUCKETS: usize = 2000;

/// One bucket of a decimated series: its extreme points (t, v), in either order.
#[derive(Debug, Clone, Copy)]
struct Bucket {
    min: (f64, f64),
    max: (f64, f64),
}

impl Bucket {
    fn of(t: f64, v: f64) -> Self {
        Bucket {
            min: (t, v),
            max: (t, v),
        }
    }

    fn absorb(&mut self, o: &Bucket) {
        if o.min.1 < self.min.1 {
            self.min = o.min;
        }
        if o.max.1 > self.max.1 {
            self.max = o.max;
        }
    }
}

/// Min/max decimation of many series that share one time axis, in one pass and
/// without knowing the length in advance: rows are merged `stride` at a time into a
/// bucket per series; when a series reaches twice [`MAX_BUCKETS`] buckets, adjacent
/// pairs merge and the stride doubles. Non-finite values (a diverged run's last row,
/// or the NaN of a robot whose process was down in a merged run) are left out, so
/// they never stretch an axis to infinity; a run of them between finite values breaks
/// the line rather than bridge the gap.
#[derive(Debug)]
pub struct Decimator {
    series: Vec<Vec<Bucket>>,
    partial: Vec<Option<Bucket>>,
    /// Per series, the times at which a run of non-finite values began.
    gaps: Vec<Vec<f64>>,
    in_gap: Vec<bool>,
    stride: usize,
    in_partial: usize,
    limit: usize,
}

impl Decimator {
    /// A decimator of `width` series keeping at most `limit` buckets each.
    pub fn new(width: usize, limit: usize) -> Self {
        Decimator {
            series: vec![Vec::new(); width],
            partial: vec![None; width],
            gaps: vec![Vec::new(); width],
            in_gap: vec![false; width],
            stride: 1,
            in_partial: 0,
            limit: limit.max(1),
        }
    }

    /// Adds one row: the time and one value per series.
    pub fn push(&mut self, t: f64, values: &[f64]) {
        for (i, (p, &v)) in self.partial.iter_mut().zip(values).enumerate() {
            if !v.is_finite() || !t.is_finite() {
                if !self.in_gap[i] && t.is_finite() {
                    self.gaps[i].push(t);
                }
                self.in_gap[i] = true;
                continue;
            }
            self.in_gap[i] = false;
            let b = Bucket::of(t, v);
            match p {
                Some(p) => p.absorb(&b),
                None => *p = Some(b),
            }
        }
        self.in_partial += 1;
        if self.in_partial == self.stride {
            self.close_partial();
        }
    }

    fn close_partial(&mut self) {
        for (s, p) in self.series.iter_mut().zip(self.partial.iter_mut()) {
            if let Some(b) = p.take() {
                s.push(b);
            }
        }
        self.in_partial = 0;
        if self.series.iter().any(|s| s.len() >= 2 * self.limit) {
            for s in &mut self.series {
                let merged: Vec<Bucket> = s
                    .chunks(2)
                    .map(|c| {
                        let mut b = c[0];
                        if let Some(o) = c.get(1) {
                            b.absorb(o);
                        }
                        b
                    })
                    .collect();
                *s = merged;
            }
            self.stride *= 2;
        }
    }

    /// The decimated series, each as (t, v) points in time order.
    pub fn finish(mut self) -> Vec<Vec<(f64, f64)>> {
        if self.in_partial > 0 {
            self.close_partial();
        }
        self.series
            .into_iter()
            .zip(self.gaps)
            .map(|(s, gaps)| {
                let mut pts = Vec::with_capacity(2 * s.len() + gaps.len());
                let mut gaps = gaps.into_iter().peekable();
                for b in s {
                    let (a, c) = if b.min.0 <= b.max.0 {
                        (b.min, b.max)
                    } else {
                        (b.max, b.min)
                    };
                    // A point past the start of a gap: the line breaks there.
                    let mut broke = false;
                    while gaps.next_if(|g| *g < a.0).is_some() {
                        broke = true;
                    }
                    if broke && !pts.is_empty() {
                        pts.push((f64::NAN, f64::NAN));
                    }
                    pts.push(a);
                    if c.0 != a.0 {
                        pts.push(c);
                    }
                }
                pts
            })
            .collect()
    }
}

/// The plotted series of one run's `trace.csv`, decimated.
#[derive(Debug)]
pub struct Trace {
    /// Joints per robot (n).
    pub dof: usize,
    /// Slaves (N).
    pub slaves: usize,
    /// End-effector coordinates (`pm_1`, `pm_2`, …).
    pub task: usize,
    /// Rows read.
    pub rows: usize,
    /// Whether any slave's wall torque `fs<i>_j` is nonzero anywhere: the run had
    /// contact, so the force plot is drawn.
    pub has_wall_forces: bool,
    names: Vec<String>,
    points: Vec<Vec<(f64, f64)>>,
}

/// Name of the derived series mean_i q_si,j (the paper's q̄_s, the formation centre).
pub fn mean_qs(j: usize) -> String {
    format!("mean_qs_{j}")
}

/// Name of the derived series −(1/N) Σ_i f_si,j, which f_m,j tends to (Theorem 1,
/// claim 4).
pub fn neg_mean_fs(j: usize) -> String {
    format!("neg_mean_fs_{j}")
}

/// Name of the derived series max_i max_j |e_ij|, the settling criterion of
/// `summary.json`.
pub const MAX_ERROR: &str = "max_abs_e";

impl Trace {
    /// The decimated points of a column (or derived series), empty if absent.
    pub fn series(&self, name: &str) -> &[(f64, f64)] {
        self.names
            .iter()
            .position(|n| n == name)
            .map_or(&[], |i| self.points[i].as_slice())
    }

    /// Reads `path`. Errors name the file, the line and the field.
    pub fn read(path: &Path) -> Result<Trace, CliError> {
        let file = fs::File::open(path)
            .map_err(|e| CliError::BadInput(format!("cannot read {}: {e}", path.display())))?;
        Self::from_reader(
            BufReader::with_capacity(1 << 18, file),
            &path.display().to_string(),
        )
    }

    /// Reads a trace from `r`; `what` names it in errors.
    pub fn from_reader(mut r: impl BufRead, what: &str) -> Result<Trace, CliError> {
        let bad = |m: String| CliError::BadInput(format!("{what}: {m}"));
        let mut line = String::new();
        let n = r
            .read_line(&mut line)
            .map_err(|e| bad(format!("cannot read: {e}")))?;
        if n == 0 {
            return Err(bad("empty file: no header".into()));
        }
        let header: Vec<String> = line.trim_end().split(',').map(str::to_string).collect();
        let col = |name: &str| header.iter().position(|h| h == name);
        if col("t") != Some(0) {
            return Err(bad(format!(
                "the header must start with `t` (found `{}`): not a trace.csv of teleop",
                header[0]
            )));
        }
        let count =
            |f: &dyn Fn(usize) -> String| (1..).take_while(|&k| col(&f(k)).is_some()).count();
        let dof = count(&|j| format!("qm_{j}"));
        let slaves = count(&|i| format!("qs{i}_1"));
        let task = count(&|k| format!("pm_{k}"));
        if dof == 0 || slaves == 0 {
            return Err(bad(
                "no `qm_1` or `qs1_1` column: not a trace.csv of teleop".into(),
            ));
        }
        // Columns every figure needs, checked up front so that a trace of another
        // layout fails with the column's name rather than with an empty plot.
        let mut required = Vec::new();
        for j in 1..=dof {
            required.push(format!("dqm_{j}"));
            for i in 1..=slaves {
                for c in ["qs", "dqs", "e"] {
                    required.push(format!("{c}{i}_{j}"));
                }
            }
        }
        if let Some(missing) = required.iter().find(|c| col(c).is_none()) {
            return Err(bad(format!(
                "no column `{missing}` although there are {slaves} slaves with {dof} joints"
            )));
        }
        let idx = |name: String| col(&name);
        let qs: Vec<Vec<usize>> = (1..=dof)
            .map(|j| {
                (1..=slaves)
                    .filter_map(|i| idx(format!("qs{i}_{j}")))
                    .collect()
            })
            .collect();
        let fs: Vec<Vec<usize>> = (1..=dof)
            .map(|j| {
                (1..=slaves)
                    .filter_map(|i| idx(format!("fs{i}_{j}")))
                    .collect()
            })
            .collect();
        let e: Vec<usize> = (1..=slaves)
            .flat_map(|i| (1..=dof).map(move |j| (i, j)))
            .filter_map(|(i, j)| idx(format!("e{i}_{j}")))
            .collect();

        let mut names: Vec<String> = header[1..].to_vec();
        names.extend((1..=dof).map(mean_qs));
        names.extend((1..=dof).map(neg_mean_fs));
        names.push(MAX_ERROR.to_string());
        let width = header.len();
        let mut dec = Decimator::new(names.len(), MAX_BUCKETS);
        let mut row = vec![0.0; width];
        let mut values = vec![0.0; names.len()];
        let mut has_wall = false;
        let mut rows = 0;
        let mut line_no = 1;
        loop {
            line.clear();
            line_no += 1;
            let n = r
                .read_line(&mut line)
                .map_err(|e| bad(format!("cannot read line {line_no}: {e}")))?;
            if n == 0 {
                break;
            }
            let text = line.trim_end();
            if text.is_empty() {
                continue;
            }
            let mut k = 0;
            for field in text.split(',') {
                if k >= width {
                    k += 1;
                    break;
                }
                row[k] = field.parse().map_err(|_| {
                    bad(format!(
                        "line {line_no}, column `{}`: `{field}` is not a number",
                        header[k]
                    ))
                })?;
                k += 1;
            }
            if k != width {
                return Err(bad(format!(
                    "line {line_no} has {} fields, the header {width}",
                    text.split(',').count()
                )));
            }
            values[..width - 1].copy_from_slice(&row[1..]);
            let mut at = width - 1;
            for cols in &qs {
                values[at] = cols.iter().map(|&c| row[c]).sum::<f64>() / cols.len() as f64;
                at += 1;
            }
            for cols in &fs {
                let sum: f64 = cols.iter().map(|&c| row[c]).sum();
                has_wall |= cols.iter().any(|&c| row[c] != 0.0);
                values[at] = if cols.is_empty() {
                    f64::NAN
                } else {
                    -sum / cols.len() as f64
                };
                at += 1;
            }
            values[at] = e.iter().map(|&c| row[c].abs()).fold(0.0, f64::max);
            dec.push(row[0], &values);
            rows += 1;
        }
        if rows == 0 {
            return Err(bad("no rows after the header".into()));
        }
        Ok(Trace {
            dof,
            slaves,
            task,
            rows,
            has_wall_forces: has_wall,
            names,
            points: dec.finish(),
        })
    }
}

/// Reads `grants.csv` as any run's (see [`RunDir::grants`]); any problem is bad
/// input. Errors name the file, the line and the field.
pub fn read_grants(dir: &RunDir) -> Result<Vec<GrantRecord>, CliError> {
    let g = dir
        .grants(None)
        .map_err(|e| CliError::BadInput(e.to_string()))?;
    match g.problem {
        Some(e) => Err(CliError::BadInput(e.to_string())),
        None => Ok(g.log.records().to_vec()),
    }
}

/// One latency percentile distribution (`.hgrm`), values in µs.
#[derive(Debug, Clone, PartialEq)]
pub struct Hgrm {
    /// Process role (`master`, `slave2`, `scheduler`), or `cyclictest` for the baseline.
    pub role: String,
    /// Metric (`wake`, `exec`, …); empty for the baseline.
    pub metric: String,
    /// The file it came from.
    pub file: PathBuf,
    /// (value µs, percentile in [0, 1], total count up to it) per row.
    pub rows: Vec<HgrmRow>,
}

impl Hgrm {
    /// Values recorded (the last row's total count).
    pub fn count(&self) -> u64 {
        self.rows.last().map_or(0, |r| r.2)
    }

    /// The value at percentile `p`: the first row at or above it, as HdrHistogram's
    /// `valueAtPercentile` rounds up.
    pub fn value_at(&self, p: f64) -> Option<f64> {
        self.rows
            .iter()
            .find(|r| r.1 >= p - 1e-12)
            .or(self.rows.last())
            .map(|r| r.0)
    }

    /// The largest value (the last row).
    pub fn max(&self) -> Option<f64> {
        self.rows.last().map(|r| r.0)
    }
}

/// Order of roles in tables and legends: master, slaves by number, scheduler, rest
/// (restarted processes among them) by name.
pub fn role_key(role: &str) -> (u8, u64, String) {
    match Process::parse(role) {
        Some(Process::Robot(teleop_common::RobotId::Master, 0)) => (0, 0, String::new()),
        Some(Process::Robot(teleop_common::RobotId::Slave(i), 0)) => (1, i as u64, String::new()),
        Some(Process::Scheduler) => (2, 0, String::new()),
        _ => (3, 0, role.to_string()),
    }
}

/// Order of metrics: the loop's own timing first (wake-up latency is what cyclictest
/// measures too), then the network's; unknown metrics last, by name.
fn metric_key(metric: &str) -> (usize, String) {
    const KNOWN: [&str; 7] = [
        "wake",
        "period",
        "exec",
        "lateness",
        "delivery",
        "transport",
        "pickup",
    ];
    let rank = KNOWN
        .iter()
        .position(|k| *k == metric)
        .unwrap_or(KNOWN.len());
    (rank, metric.to_string())
}

/// The latency histograms of a run directory.
#[derive(Debug, Default)]
pub struct Latencies {
    /// Per-process histograms, by metric then role.
    pub processes: Vec<Hgrm>,
    /// `cyclictest.hgrm`, the OS's wake-up floor measured in the same run.
    pub baseline: Option<Hgrm>,
    /// Files that were there but could not be used, with why.
    pub skipped: Vec<(String, String)>,
}

impl Latencies {
    /// The metrics present, in order of first appearance after sorting.
    pub fn metrics(&self) -> Vec<&str> {
        let mut m: Vec<&str> = Vec::new();
        for h in &self.processes {
            if !m.contains(&h.metric.as_str()) {
                m.push(&h.metric);
            }
        }
        m
    }
}

/// Finds and reads the `.hgrm` files of `dir`. They are produced by the process
/// testbed only, so their absence is normal; a file that cannot be read or parsed is
/// skipped with a note rather than failing the report, since the trace figures do not
/// depend on it.
pub fn read_latencies(dir: &RunDir) -> Result<Latencies, CliError> {
    let files = dir.hgrm_files().map_err(|e| match e {
        RunDirError::Open { file, source } => {
            CliError::BadInput(format!("cannot list {}: {source}", file.display()))
        }
        e => CliError::BadInput(e.to_string()),
    })?;
    let mut out = Latencies::default();
    for f in files {
        let f = match f {
            Ok(f) => f,
            Err(name) => {
                out.skipped.push((
                    name,
                    "not named `<role>.<metric>.hgrm` or `cyclictest.hgrm`".into(),
                ));
                continue;
            }
        };
        match dir.hgrm(&f.name) {
            Ok(rows) => {
                let h = Hgrm {
                    role: f.stem,
                    metric: f.metric,
                    file: dir.file(&f.name),
                    rows,
                };
                if h.metric.is_empty() {
                    out.baseline = Some(h);
                } else {
                    out.processes.push(h);
                }
            }
            Err(e) => out.skipped.push((f.name, e.why())),
        }
    }
    out.processes
        .sort_by_key(|h| (metric_key(&h.metric), role_key(&h.role)));
    Ok(out)
}

/// Everything the report shows about one run directory.
#[derive(Debug)]
pub struct Run {
    /// The directory, as given.
    pub dir: PathBuf,
    /// `summary.json`, if present.
    pub summary: Option<SummaryFile>,
    /// `trace.csv`, if present.
    pub trace: Option<Trace>,
    /// `grants.csv`, if present.
    pub grants: Option<Vec<GrantRecord>>,
    /// Latency histograms.
    pub latencies: Latencies,
    /// What was absent, for the report.
    pub absent: Vec<String>,
    /// The certification verdict: `summary.json`'s provenance, or for a run of an
    /// older build `teleop certify check` on its `scenario.toml`; `None` without
    /// either.
    pub certification: Option<Certification>,
    /// `scenario.toml`, if present and valid: what the forces were.
    pub scenario: Option<teleop_common::config::Scenario>,
}

impl Run {
    /// Reads the run directory `dir`; `arg` names the argument (`RUN_DIR`,
    /// `RUN_DIR_B`) in errors. Each file is optional (a testbed run that stopped
    /// early may lack some), but a directory with none of them is not a run.
    pub fn read(dir: &Path, arg: &str) -> Result<Run, CliError> {
        if !dir.is_dir() {
            let why = if dir.exists() {
                "not a directory"
            } else {
                "no such directory"
            };
            return Err(CliError::BadInput(format!(
                "{arg} {}: {why}",
                dir.display()
            )));
        }
        let run_dir = RunDir::open(dir).map_err(|e| CliError::BadInput(e.to_string()))?;
        let mut absent = Vec::new();
        let summary = if run_dir.file("summary.json").is_file() {
            Some(
                run_dir
                    .summary()
                    .map_err(|e| CliError::BadInput(e.to_string()))?,
            )
        } else {
            absent.push("summary.json".to_string());
            None
        };
        let trace_path = dir.join("trace.csv");
        let trace = if trace_path.is_file() {
            Some(Trace::read(&trace_path)?)
        } else {
            absent.push("trace.csv".to_string());
            None
        };
        let grants_path = dir.join("grants.csv");
        let grants = if grants_path.is_file() {
            Some(read_grants(&run_dir)?)
        } else {
            absent.push("grants.csv".to_string());
            None
        };
        let latencies = read_latencies(&run_dir)?;
        if summary.is_none()
            && trace.is_none()
            && grants.is_none()
            && latencies.processes.is_empty()
            && latencies.baseline.is_none()
        {
            return Err(CliError::BadInput(format!(
                "{arg} {}: no summary.json, trace.csv, grants.csv or .hgrm file: not a run directory",
                dir.display()
            )));
        }
        let scenario = run_dir.scenario().ok();
        let certification = match summary.as_ref().and_then(|f| f.run.provenance.as_ref()) {
            Some(p) => Some(p.certification),
            None => {
                let on = if summary.as_ref().is_some_and(|f| f.processes.is_some()) {
                    RanOn::Testbed
                } else {
                    RanOn::Simulator
                };
                // A run without a readable scenario.toml has no verdict to give.
                scenario
                    .as_ref()
                    .map(|s| certification("teleop report", s, on))
            }
        };
        Ok(Run {
            dir: dir.to_path_buf(),
            summary,
            trace,
            grants,
            latencies,
            absent,
            certification,
            scenario,
        })
    }

    /// What `teleop sim` writes of `summary.json` (a merged run's too), if present.
    pub fn run_summary(&self) -> Option<&RunSummary> {
        self.summary.as_ref().map(|s| &s.run)
    }

    /// How plots and tables name this run: its protocol and scenario from
    /// `summary.json`, else the directory's name.
    pub fn label(&self) -> String {
        match self.run_summary() {
            Some(s) => format!("{} ({})", s.protocol.to_uppercase(), s.scenario),
            None => self.dir.file_name().map_or_else(
                || self.dir.display().to_string(),
                |n| n.to_string_lossy().into_owned(),
            ),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decimator_keeps_every_point_of_a_short_series() {
        let mut d = Decimator::new(1, 100);
        for k in 0..50 {
            d.push(k as f64, &[(k * k) as f64]);
        }
        let s = d.finish().remove(0);
        assert_eq!(s.len(), 50);
        assert_eq!(s[7], (7.0, 49.0));
    }

    #[test]
    fn decimator_bounds_points_and_keeps_extremes() {
        let mut d = Decimator::new(2, 10);
        for k in 0..10_000 {
            let spike = if k == 4321 { 1e6 } else { 0.0 };
            d.push(k as f64, &[spike, -(k as f64)]);
        }
        let s = d.finish();
        assert!(s[0].len() <= 40, "{} points", s[0].len());
        assert!(s[0].contains(&(4321.0, 1e6)), "the spike survives");
        assert!(
            s[1].contains(&(9999.0, -9999.0)),
            "the last extreme survives"
        );
        assert!(s[0].windows(2).all(|w| w[0].0 < w[1].0), "time order");
    }

    #[test]
    fn decimator_skips_non_finite_values() {
        let mut d = Decimator::new(1, 10);
        d.push(0.0, &[1.0]);
        d.push(1.0, &[f64::NAN]);
        d.push(2.0, &[f64::INFINITY]);
        assert_eq!(d.finish()[0], vec![(0.0, 1.0)]);
    }

    /// NaN between finite values (a robot that was down) breaks the line once.
    #[test]
    fn decimator_breaks_lines_at_gaps() {
        let mut d = Decimator::new(2, 1000);
        for k in 0..10 {
            let v = if (3..6).contains(&k) {
                f64::NAN
            } else {
                k as f64
            };
            d.push(k as f64, &[v, 1.0]);
        }
        let s = d.finish();
        let breaks = s[0].iter().filter(|p| p.0.is_nan()).count();
        assert_eq!(breaks, 1, "{:?}", s[0]);
        assert_eq!(s[0].len(), 8);
        assert!(s[0][3].0.is_nan() && s[0][2] == (2.0, 2.0) && s[0][4] == (6.0, 6.0));
        assert!(s[1].iter().all(|p| p.0.is_finite()));
    }

    #[test]
    fn hgrm_rows_answer_percentiles() {
        let text = "       Value     Percentile TotalCount 1/(1-Percentile)\n\n\
                    \x20     1.000 0.000000000000          1           1.00\n\
                    \x20     5.000 0.500000000000         50           2.00\n\
                    \x20    20.000 0.990000000000         99         100.00\n\
                    \x20    40.000 1.000000000000        100\n\
                    #[Mean    =        6.000, StdDeviation   =        3.000]\n\
                    #[Max     =       40.000, Total count    =          100]\n";
        let rows = teleop_files::hdr::parse_hgrm(text).expect("parses");
        assert_eq!(rows.len(), 4);
        let h = Hgrm {
            role: "master".into(),
            metric: "wake".into(),
            file: PathBuf::new(),
            rows,
        };
        assert_eq!(h.count(), 100);
        assert_eq!(h.value_at(0.5), Some(5.0));
        assert_eq!(h.value_at(0.9), Some(20.0));
        assert_eq!(h.max(), Some(40.0));
    }

    /// Restarted processes sort after the scheduler, by name, as they always did.
    #[test]
    fn roles_sort_master_slaves_scheduler_then_restarts() {
        let mut roles = ["slave2.r1", "scheduler", "slave10", "slave2", "master"];
        roles.sort_by_key(|r| role_key(r));
        assert_eq!(
            roles,
            ["master", "slave2", "slave10", "scheduler", "slave2.r1"]
        );
    }

    #[test]
    fn trace_derives_formation_centre_forces_and_max_error() {
        let text = "t,qm_1,dqm_1,fm_1,qs1_1,dqs1_1,fs1_1,e1_1,qs2_1,dqs2_1,fs2_1,e2_1\n\
                    0,0,0,0,1,0,0,-0.5,3,0,2,0.25\n\
                    0.001,0,0,0,1,0,0,0.1,3,0,4,-0.3\n";
        let t = Trace::from_reader(text.as_bytes(), "trace").expect("parses");
        assert_eq!((t.dof, t.slaves, t.rows), (1, 2, 2));
        assert_eq!(t.series(&mean_qs(1))[0], (0.0, 2.0));
        assert_eq!(t.series(&neg_mean_fs(1))[1], (0.001, -2.0));
        assert_eq!(t.series(MAX_ERROR), &[(0.0, 0.5), (0.001, 0.3)]);
        assert!(t.has_wall_forces);
    }

    #[test]
    fn trace_errors_name_line_and_column() {
        let text = "t,qm_1,dqm_1,qs1_1,dqs1_1,e1_1\n0,0,0,x,0,0\n";
        let e = Trace::from_reader(text.as_bytes(), "trace.csv")
            .expect_err("bad number")
            .to_string();
        assert!(e.contains("line 2") && e.contains("qs1_1"), "{e}");
        let e = Trace::from_reader("t,qm_1\n".as_bytes(), "trace.csv")
            .expect_err("no slaves")
            .to_string();
        assert!(e.contains("qs1_1"), "{e}");
    }
}
