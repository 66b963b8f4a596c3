//! Helpers for the end-to-end tests: find the workspace's binaries, run them, and on
//! failure print the command with its stdout and stderr.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::Mutex;

/// Serialises on-demand builds of missing binaries across test threads.
static BUILD: Mutex<()> = Mutex::new(());

/// The target profile directory these tests were built into (…/target/debug or
/// …/target/release).
pub fn profile_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    // …/target/<profile>/deps/<test-binary>
    exe.parent()
        .and_then(Path::parent)
        .map(Path::to_path_buf)
        .expect("test binary lives in target/<profile>/deps")
}

/// Path of a workspace binary, built (same profile) if it is not there yet: a test
/// run of this package alone does not build the other packages' binaries.
pub fn bin(name: &str) -> PathBuf {
    let path = profile_dir().join(name);
    let _guard = BUILD.lock().unwrap_or_else(|e| e.into_inner());
    if !path.exists() {
        let release = profile_dir().ends_with("release");
        let mut cmd = Command::new(env!("CARGO"));
        cmd.args(["build", "--bin", name]);
        if release {
            cmd.arg("--release");
        }
        let status = cmd.status().expect("run cargo build");
        assert!(status.success(), "cargo build --bin {name} failed");
    }
    path
}

/// A finished command with what it printed.
#[derive(Debug)]
pub struct Run {
    /// The command line, for messages.
    pub command: String,
    /// Its output.
    pub output: Output,
}

impl Run {
    /// Standard output as text.
    pub fn stdout(&self) -> String {
        String::from_utf8_lossy(&self.output.stdout).into_owned()
    }

    /// Standard error as text.
    pub fn stderr(&self) -> String {
        String::from_utf8_lossy(&self.output.stderr).into_owned()
    }

    /// The exit code (-1 when killed by a signal).
    pub fn code(&self) -> i32 {
        self.output.status.code().unwrap_or(-1)
    }

    /// Everything about the run, for assertion messages.
    pub fn describe(&self) -> String {
        format!(
            "command: {}\nexit: {:?}\n--- stdout ---\n{}\n--- stderr ---\n{}",
            self.command,
            self.output.status,
            self.stdout(),
            self.stderr()
        )
    }

    /// Panics with [`Run::describe`] unless the exit code is `code`.
    pub fn expect_code(self, code: i32) -> Run {
        assert_eq!(self.code(), code, "{}", self.describe());
        self
    }
}

/// Runs workspace binary `name` with `args` in `cwd`.
pub fn run_in(cwd: &Path, name: &str, args: &[&str]) -> Run {
    let path = bin(name);
    let output = Command::new(&path)
        .args(args)
        .current_dir(cwd)
        .env("IOX2_LOG_LEVEL", "Warn")
        .output()
        .unwrap_or_else(|e| panic!("cannot start {}: {e}", path.display()));
    Run {
        command: format!("{} {}", path.display(), args.join(" ")),
        output,
    }
}

/// A fresh, empty directory for one test, removed on drop unless the test failed.
pub struct TempDir {
    path: PathBuf,
}

impl TempDir {
    /// Creates `…/target/test-tmp/<name>-<pid>`.
    pub fn new(name: &str) -> TempDir {
        let path = profile_dir()
            .join("test-tmp")
            .join(format!("{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&path);
        std::fs::create_dir_all(&path).expect("create test dir");
        TempDir { path }
    }

    /// The directory.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        if !std::thread::panicking() {
            let _ = std::fs::remove_dir_all(&self.path);
        }
    }
}

/// Reads a CSV file into its header and rows of f64 (empty fields become NaN).
pub fn read_csv(path: &Path) -> (Vec<String>, Vec<Vec<f64>>) {
    let mut r = csv::Reader::from_path(path)
        .unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()));
    let header = r
        .headers()
        .expect("header")
        .iter()
        .map(str::to_string)
        .collect();
    let rows = r
        .records()
        .map(|rec| {
            rec.expect("record")
                .iter()
                .map(|f| f.parse().unwrap_or(f64::NAN))
                .collect()
        })
        .collect();
    (header, rows)
}

/// Reads a JSON file.
pub fn read_json(path: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// One robot or scheduler process of a [`Testbed`].
pub struct Proc {
    /// `scheduler`, `master`, `slave<i>` (a restarted slave has its role again).
    pub role: String,
    /// The process.
    pub child: std::process::Child,
}

/// A run of the process testbed, started process by process so that a test can kill,
/// stall and restart them; every process shares `--prefix`, `--out run` and the
/// test's flags.
pub struct Testbed {
    dir: PathBuf,
    common: Vec<String>,
    /// Every process started, in order (restarts appended).
    pub procs: Vec<Proc>,
}

impl Testbed {
    /// Starts the scheduler, the master and `slaves` slaves in `dir`.
    pub fn start(dir: &Path, prefix: &str, slaves: usize, flags: &[&str]) -> Testbed {
        let mut common: Vec<String> = ["--prefix", prefix, "--out", "run"]
            .iter()
            .map(|s| s.to_string())
            .collect();
        common.extend(flags.iter().map(|s| s.to_string()));
        let mut t = Testbed {
            dir: dir.to_path_buf(),
            common,
            procs: Vec::new(),
        };
        t.spawn("scheduler", &[]);
        t.spawn("master", &[]);
        for i in 1..=slaves {
            t.spawn_slave(i);
        }
        t
    }

    fn spawn(&mut self, name: &str, extra: &[String]) -> usize {
        let child = Command::new(bin(name))
            .args(extra)
            .args(&self.common)
            .current_dir(&self.dir)
            .env("IOX2_LOG_LEVEL", "Warn")
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {name}: {e}"));
        let role = match extra {
            [id_flag, i] if id_flag == "--id" => format!("slave{i}"),
            _ => name.to_string(),
        };
        self.procs.push(Proc { role, child });
        self.procs.len() - 1
    }

    /// Starts (or restarts) slave i; returns its index in [`Testbed::procs`].
    pub fn spawn_slave(&mut self, i: usize) -> usize {
        self.spawn("slave", &["--id".into(), i.to_string()])
    }

    /// Index of the latest process of `role`.
    pub fn index(&self, role: &str) -> usize {
        self.procs
            .iter()
            .rposition(|p| p.role == role)
            .unwrap_or_else(|| panic!("no process {role}"))
    }

    /// Sends `signal` (`KILL`, `STOP`, `CONT`, `TERM`) to the latest process of `role`.
    pub fn signal(&self, role: &str, signal: &str) {
        let pid = self.procs[self.index(role)].child.id().to_string();
        let ok = Command::new("kill")
            .args([format!("-{signal}"), pid])
            .status()
            .is_ok_and(|s| s.success());
        assert!(ok, "kill -{signal} {role}");
    }

    /// Waits for every process, killing any still running after `limit` (a hung
    /// process fails the test rather than the CI job); returns each one's role, exit
    /// code (−1 for a signal), stderr and whether the watchdog had to kill it.
    pub fn wait(self, limit: std::time::Duration) -> Vec<(String, i32, String, bool)> {
        let deadline = std::time::Instant::now() + limit;
        self.procs
            .into_iter()
            .map(|mut p| {
                let mut hung = false;
                while p.child.try_wait().ok().flatten().is_none() {
                    if std::time::Instant::now() > deadline {
                        let _ = p.child.kill();
                        hung = true;
                        break;
                    }
                    std::thread::sleep(std::time::Duration::from_millis(20));
                }
                let out = p.child.wait_with_output().expect("wait");
                (
                    p.role,
                    out.status.code().unwrap_or(-1),
                    String::from_utf8_lossy(&out.stderr).into_owned(),
                    hung,
                )
            })
            .collect()
    }
}
