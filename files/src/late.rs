//! `<role>.late.csv` (`--attribute-late`): every wake-up of a robot's loop later
//! than 100 µs, one line each, written by the loop (`teleop_runtime::late`) and
//! read back here for `teleop bench-table`, `teleop late` and the launcher's
//! kernel-trace excerpt (`--trace-sched`).

use crate::run_dir::{Process, RunDir, RunDirError};

/// The columns: the step, its wake-up latency (ns), the run-queue wait between the
/// sleep and the wake-up (ns), the CPU it woke on and the one it slept on, and
/// CLOCK_MONOTONIC right after the wake-up (ns: what a kernel trace on the `mono`
/// clock is joined on).
pub const HEADER: [&str; 6] = [
    "step",
    "wake_ns",
    "runqueue_ns",
    "cpu",
    "cpu_before",
    "mono_ns",
];

/// [`HEADER`] as the row writers take it.
pub fn header() -> Vec<String> {
    HEADER.map(String::from).to_vec()
}

/// One late wake-up of one robot process.
#[derive(Debug, Clone, PartialEq)]
pub struct LateWake {
    /// The process's stem (`master`, `slave2`, `slave1.r1`).
    pub role: String,
    /// Its loop thread's id (`loop_tid` of its stats), `None` in runs before it.
    pub tid: Option<i32>,
    pub step: i64,
    /// Wake-up minus deadline (ns).
    pub late_ns: i64,
    /// The run-queue wait the loop read from its schedstat (ns).
    pub runqueue_ns: i64,
    pub cpu: i32,
    pub cpu_before: i32,
    /// CLOCK_MONOTONIC right after the wake-up (ns).
    pub mono_ns: i64,
}

impl LateWake {
    /// The deadline on CLOCK_MONOTONIC (ns): the wake-up less its latency.
    pub fn deadline_ns(&self) -> i64 {
        self.mono_ns - self.late_ns
    }
}

/// Every late wake-up of every robot process of `dir` that has a `<stem>.late.csv`
/// (a run without `--attribute-late` has none: an empty list), in process order.
pub fn read_all(dir: &RunDir) -> Result<Vec<LateWake>, RunDirError> {
    let slaves = dir.scenario()?.n_slaves();
    let mut out = Vec::new();
    for p in dir.robot_processes(slaves) {
        out.extend(read(dir, p)?);
    }
    Ok(out)
}

/// The late wake-ups of one robot process (none without its file).
pub fn read(dir: &RunDir, process: Process) -> Result<Vec<LateWake>, RunDirError> {
    let stem = process.stem();
    let name = format!("{stem}.late.csv");
    if !dir.file(&name).exists() {
        return Ok(Vec::new());
    }
    let tid = dir.robot_stats(process).ok().and_then(|s| s.loop_tid);
    let rows = dir.number_rows(&name, &header())?;
    Ok(rows
        .iter()
        .map(|r| LateWake {
            role: stem.clone(),
            tid,
            step: r[0] as i64,
            late_ns: r[1] as i64,
            runqueue_ns: r[2] as i64,
            cpu: r[3] as i32,
            cpu_before: r[4] as i32,
            mono_ns: r[5] as i64,
        })
        .collect())
}
