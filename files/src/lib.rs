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
//! | `summary.json` | [`summary`] |
//! | `<role>.stats.json`, `scheduler.stats.json` | [`stats`] |
//! | `machine` of `scheduler.stats.json`, `teleop doctor --json` | [`machine`] |
//! | `<role>.<metric>.hgrm`, `<role>.hlog`, `<role>.cyclictest` | [`hdr`] |
//! | `scenario.toml` | [`teleop_common::config::Scenario`] |
//!
//! [`run_dir::RunDir`] reads them all back, typed.

pub mod deliveries;
pub mod grants;
pub mod handoff;
pub mod hdr;
pub mod machine;
pub mod replay;
pub mod run_dir;
pub mod stats;
pub mod summary;
pub mod trace;

use serde::Serialize;
use std::path::Path;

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
