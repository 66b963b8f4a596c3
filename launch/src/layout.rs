//! Where things are: the repository root and binaries relative to the launcher's own
//! executable, a run's default prefix and directory, paths named by the caller.

use std::io;
use std::path::{Path, PathBuf};

/// The binaries' directory (the launcher's own, target/release) and the repository
/// root two levels up from it (where `runs/` goes).
#[derive(Debug, Clone)]
pub struct Layout {
    /// target/release: scheduler, master, slave, teleop.
    pub bin_dir: PathBuf,
    /// The repository root.
    pub root: PathBuf,
    /// The caller's working directory: relative paths on the command line mean it.
    pub caller: PathBuf,
}

impl Layout {
    /// Derived from the running executable and the working directory.
    pub fn discover() -> io::Result<Layout> {
        let bin_dir = crate::testbed::Spec::own_bin_dir()?;
        let root = bin_dir
            .parent()
            .and_then(Path::parent)
            .map(Path::to_path_buf)
            .unwrap_or_else(|| bin_dir.clone());
        Ok(Layout {
            bin_dir,
            root,
            caller: std::env::current_dir()?,
        })
    }

    /// Path of binary `name`.
    pub fn bin(&self, name: &str) -> PathBuf {
        self.bin_dir.join(name)
    }

    /// `--out` resolved: relative to the caller; `runs/<prefix>` under the root when
    /// not given.
    pub fn out_dir(&self, out: Option<&Path>, prefix: &str) -> PathBuf {
        match out {
            None => self.root.join("runs").join(prefix),
            Some(p) => self.caller.join(p),
        }
    }
}

/// `<kind>-YYYYmmdd-HHMMSS-<pid>` in local time: a fresh prefix per run.
pub fn default_prefix(kind: &str) -> String {
    format!("{kind}-{}-{}", local_stamp(), std::process::id())
}

/// The local time as `YYYYmmdd-HHMMSS`.
fn local_stamp() -> String {
    // SAFETY: time(NULL) has no preconditions; localtime_r writes only into `tm`,
    // which is a plain C struct for which all zeroes is valid.
    let tm = unsafe {
        let now = libc::time(std::ptr::null_mut());
        let mut tm: libc::tm = std::mem::zeroed();
        if libc::localtime_r(&now, &mut tm).is_null() {
            return "00000000-000000".to_string();
        }
        tm
    };
    format!(
        "{:04}{:02}{:02}-{:02}{:02}{:02}",
        tm.tm_year + 1900,
        tm.tm_mon + 1,
        tm.tm_mday,
        tm.tm_hour,
        tm.tm_min,
        tm.tm_sec
    )
}

/// The last `n` lines of a file (none when it cannot be read), as `tail -n`.
pub fn last_lines(path: &Path, n: usize) -> Vec<String> {
    let Ok(bytes) = std::fs::read(path) else {
        return Vec::new();
    };
    let text = String::from_utf8_lossy(&bytes);
    let lines: Vec<&str> = text.lines().collect();
    lines[lines.len().saturating_sub(n)..]
        .iter()
        .map(|s| s.to_string())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A default prefix is kind, date, time and pid.
    #[test]
    fn prefix_shape() {
        let p = default_prefix("run");
        let parts: Vec<&str> = p.split('-').collect();
        assert_eq!(parts[0], "run");
        assert_eq!(parts[1].len(), 8);
        assert_eq!(parts[2].len(), 6);
        assert_eq!(parts[3], std::process::id().to_string());
    }

    /// `--out` is the caller's relative path, an absolute one as given, or
    /// runs/<prefix> under the root.
    #[test]
    fn out_dir_resolution() {
        let l = Layout {
            bin_dir: "/r/target/release".into(),
            root: "/r".into(),
            caller: "/home/u".into(),
        };
        assert_eq!(l.out_dir(None, "p"), PathBuf::from("/r/runs/p"));
        assert_eq!(
            l.out_dir(Some(Path::new("x/y")), "p"),
            PathBuf::from("/home/u/x/y")
        );
        assert_eq!(l.out_dir(Some(Path::new("/t")), "p"), PathBuf::from("/t"));
    }

    /// The last lines of a file, fewer when it is short, none when missing.
    #[test]
    fn tail() {
        let p = std::env::temp_dir().join(format!("teleop-launch-tail-{}", std::process::id()));
        std::fs::write(&p, "a\nb\nc\nd").expect("write");
        assert_eq!(last_lines(&p, 3), ["b", "c", "d"]);
        assert_eq!(last_lines(&p, 9).len(), 4);
        let _ = std::fs::remove_file(&p);
        assert!(last_lines(&p, 3).is_empty());
    }
}
