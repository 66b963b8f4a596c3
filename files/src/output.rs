//! Where a command may write: outputs that cannot destroy. An `--out` directory is
//! refused when it is a link (never written through), something other than a
//! directory, the run the command reads, or another run's directory (a process
//! testbed's files: `*.stats.json`, `samples.csv`, `<role>.trace.csv`,
//! `<role>.deliveries.csv`); an `--out` file is refused unless it is absent or a
//! regular file. A default output path takes the scenario's name as one path
//! component ([`path_component`]): a name is not a path.

use std::fmt;
use std::path::{Path, PathBuf};

/// Why an output path is refused (bad input: exit 2, before anything is written).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum OutputError {
    /// The path is a symbolic link.
    Link(PathBuf),
    /// The path exists and is not a directory.
    NotADirectory(PathBuf),
    /// The path exists and is not a regular file (a device, a FIFO, a directory…).
    NotARegularFile(PathBuf),
    /// The path is the run directory the command reads.
    IsInput(PathBuf),
    /// The path holds another run's files; `file` is one of them.
    HoldsRun {
        /// The directory.
        dir: PathBuf,
        /// A run file found in it.
        file: String,
    },
}

impl fmt::Display for OutputError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            OutputError::Link(p) => write!(
                f,
                "--out {}: is a symbolic link, which is never written through (allowed: a directory or file of its own)",
                p.display()
            ),
            OutputError::NotADirectory(p) => write!(
                f,
                "--out {}: exists and is not a directory (allowed: a new or existing directory)",
                p.display()
            ),
            OutputError::NotARegularFile(p) => write!(
                f,
                "--out {}: exists and is not a regular file (a device, a FIFO or a directory is never replaced; allowed: a new path or a regular file)",
                p.display()
            ),
            OutputError::IsInput(p) => write!(
                f,
                "--out {}: is the run being read, whose files would be overwritten (allowed: another directory)",
                p.display()
            ),
            OutputError::HoldsRun { dir, file } => write!(
                f,
                "--out {}: holds another run ({file}), whose files would be overwritten or mixed with these (allowed: a directory without a testbed run's files)",
                dir.display()
            ),
        }
    }
}

impl std::error::Error for OutputError {}

/// Whether `name` is one of a process testbed run's own files.
fn is_run_file(name: &str) -> bool {
    name == "samples.csv"
        || name.ends_with(".stats.json")
        || name.ends_with(".trace.csv") && name != "trace.csv"
        || name.ends_with(".deliveries.csv")
}

/// Checks `out` as an output directory of a command that reads the run `input`
/// (if any): absent, or a directory (not a link) that is not `input` and holds no
/// testbed run's files. A directory of this command's own earlier output (trace.csv,
/// grants.csv, summary.json of a simulation) is allowed: writing again replaces it.
pub fn check_out_dir(out: &Path, input: Option<&Path>) -> Result<(), OutputError> {
    let Ok(meta) = std::fs::symlink_metadata(out) else {
        return Ok(());
    };
    if meta.file_type().is_symlink() {
        return Err(OutputError::Link(out.to_path_buf()));
    }
    if !meta.is_dir() {
        return Err(OutputError::NotADirectory(out.to_path_buf()));
    }
    if let Some(input) = input
        && let (Ok(a), Ok(b)) = (out.canonicalize(), input.canonicalize())
        && a == b
    {
        return Err(OutputError::IsInput(out.to_path_buf()));
    }
    let entries = std::fs::read_dir(out).into_iter().flatten().flatten();
    for entry in entries {
        let name = entry.file_name().to_string_lossy().to_string();
        if is_run_file(&name) {
            return Err(OutputError::HoldsRun {
                dir: out.to_path_buf(),
                file: name,
            });
        }
    }
    Ok(())
}

/// Checks `out` as an output file: absent, or a regular file (not a link).
pub fn check_out_file(out: &Path) -> Result<(), OutputError> {
    match std::fs::symlink_metadata(out) {
        Err(_) => Ok(()),
        Ok(m) if m.file_type().is_symlink() => Err(OutputError::Link(out.to_path_buf())),
        Ok(m) if !m.is_file() => Err(OutputError::NotARegularFile(out.to_path_buf())),
        Ok(_) => Ok(()),
    }
}

/// `name` as one path component of a default output path: every character but
/// ASCII letters, digits, `.`, `_` and `-` becomes `_`, and a name that would still
/// be `.`, `..` or empty becomes `_`, so that `runs/sim-<name>-rr` stays in `runs/`.
pub fn path_component(name: &str) -> String {
    let safe: String = name
        .chars()
        .map(|c| match c {
            'a'..='z' | 'A'..='Z' | '0'..='9' | '.' | '_' | '-' => c,
            _ => '_',
        })
        .collect();
    match safe.as_str() {
        "" | "." | ".." => "_".to_string(),
        _ => safe,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A name with separators, `..` or control characters becomes one component.
    #[test]
    fn a_name_is_one_component() {
        assert_eq!(path_component("free-motion"), "free-motion");
        assert_eq!(path_component("../../x"), ".._.._x");
        assert_eq!(path_component(".."), "_");
        assert_eq!(path_component("a/b\u{1b}c d"), "a_b_c_d");
        assert_eq!(path_component(""), "_");
        for n in ["../../x", "..", "a/b", "/etc"] {
            let p = PathBuf::from(format!("runs/sim-{}-rr", path_component(n)));
            assert_eq!(p.components().count(), 2, "{n}: {}", p.display());
        }
    }

    /// A testbed run's files make a directory a run; a simulation's do not.
    #[test]
    fn run_files_are_told_apart() {
        for f in [
            "master.stats.json",
            "slave2.r1.trace.csv",
            "samples.csv",
            "slave1.deliveries.csv",
        ] {
            assert!(is_run_file(f), "{f}");
        }
        for f in [
            "trace.csv",
            "grants.csv",
            "summary.json",
            "scenario.toml",
            "replay.json",
        ] {
            assert!(!is_run_file(f), "{f}");
        }
    }
}
