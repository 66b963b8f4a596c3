//! The run directory: every file a run leaves, its format, its writer and its
//! reader, in one place that `teleop sim`, the process runtimes, `teleop merge`,
//! `check`, `report`, the launcher and the tests all share.
//!
//! | file | module |
//! |---|---|
//! | `trace.csv`, `<role>.trace.csv` | [`trace`] (columns: [`teleop_common::trace::TraceLayout`]) |
//! | `grants.csv` | [`grants`] |
//! | `<role>.deliveries.csv`, `deliveries.csv` | [`deliveries`] |
//! | `samples.csv`, `<role>.held.csv` | [`replay`] |
//! | `summary.json` | [`summary`] (its `provenance`: [`provenance`]; its `certificate_assumptions`: [`assumptions`]) |
//! | `<role>.stats.json`, `scheduler.stats.json` | [`stats`] |
//! | `machine` of `scheduler.stats.json`, `teleop doctor --json` | [`machine`] |
//! | `<role>.<metric>.hgrm`, `<role>.hlog`, `<role>.cyclictest` | [`hdr`] |
//! | `<role>.late.csv` (`--attribute-late`) | [`late`] |
//! | `sched.trace` (`--trace-sched`) | [`sched_trace`]; joined with the late wake-ups by [`wakers`] |
//! | `scenario.toml` | [`teleop_common::config::Scenario`] |
//!
//! [`run_dir::RunDir`] reads them all back, typed.

pub mod assumptions;
pub mod deliveries;
pub mod float_text;
pub mod grants;
pub mod handoff;
pub mod hdr;
pub mod late;
pub mod machine;
pub mod output;
pub mod provenance;
pub mod replay;
pub mod run_dir;
pub mod sched_trace;
pub mod stats;
pub mod summary;
pub mod trace;
pub mod wakers;

use serde::Serialize;
use std::path::Path;
use std::sync::OnceLock;

/// What every writer thread of this crate runs first, set once per process by the
/// runtime (`teleop_runtime::rt`): the writers of a real-time process leave its
/// SCHED_FIFO priority and its CPU, so that they neither preempt its loop nor wait
/// behind it. Unset (the offline tools), writers run as spawned.
static WRITER_SETUP: OnceLock<fn()> = OnceLock::new();

/// Sets [`WRITER_SETUP`]; a second call is ignored.
pub fn set_writer_setup(setup: fn()) {
    let _ = WRITER_SETUP.set(setup);
}

/// Runs [`WRITER_SETUP`] on the calling (writer) thread.
pub fn writer_started() {
    if let Some(setup) = WRITER_SETUP.get() {
        setup();
    }
}

/// Writes `value` as pretty JSON with a final newline: every JSON file of a run.
/// The file appears whole or not at all: it is written beside as `<path>.tmp` and
/// renamed, and a failed write (a full disk) removes the `.tmp`, so that no reader
/// finds an empty or cut `stats.json`.
pub fn write_json<T: Serialize>(path: &Path, value: &T) -> std::io::Result<()> {
    let text = serde_json::to_string_pretty(value).map_err(std::io::Error::other)?;
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = std::path::PathBuf::from(tmp);
    let written = std::fs::write(&tmp, text + "\n").and_then(|()| std::fs::rename(&tmp, path));
    if written.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    written
}
