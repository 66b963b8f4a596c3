//! Helpers for the end-to-end tests: find the workspace's binaries, run them, and on
//! failure print the command with its stdout and stderr.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::Mutex;
use teleop_files::grants::GrantLog;
use teleop_files::run_dir::RunDir;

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

/// Runs workspace binary `name` with `args` in `cwd`. Its certification cache
/// (`XDG_CACHE_HOME`) is the tests' own, under `target/…/test-tmp/cache`, never the
/// user's.
pub fn run_in(cwd: &Path, name: &str, args: &[&str]) -> Run {
    let path = bin(name);
    let output = Command::new(&path)
        .args(args)
        .current_dir(cwd)
        .env("IOX2_LOG_LEVEL", "Warn")
        .env(
            "XDG_CACHE_HOME",
            profile_dir().join("test-tmp").join("cache"),
        )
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

/// The keys every `machine` report has (`teleop doctor --json`, `machine` in
/// `scheduler.stats.json`), as JSON pointers.
pub const MACHINE_KEYS: [&str; 18] = [
    "/kernel/release",
    "/kernel/version",
    "/kernel/preempt",
    "/kernel/hz",
    "/kernel/timer_resolution_ns",
    "/clocksource/current",
    "/cpus/online",
    "/cpus/isolated",
    "/cpuidle/driver",
    "/cpuidle/states",
    "/cpufreq/policies",
    "/rt_throttling/runtime_us",
    "/rt_throttling/period_us",
    "/permissions/sched_fifo/permitted",
    "/permissions/mlockall/permitted",
    "/permissions/dma_latency/permitted",
    "/timer_slack/current_ns",
    "/virtualization/vm",
];

/// Panics unless `v` is a machine report (`what` names it in the message): every
/// key of [`MACHINE_KEYS`], a non-empty kernel release, a count of online CPUs, and
/// a verdict (`ok`, `warn` or `unknown`) for each of its checks; returns it typed.
pub fn assert_machine_report(
    v: &serde_json::Value,
    what: &str,
) -> teleop_files::machine::MachineReport {
    for key in MACHINE_KEYS {
        assert!(v.pointer(key).is_some(), "{what}: no {key} in {v:#}");
    }
    assert!(
        v["kernel"]["release"]
            .as_str()
            .is_some_and(|r| !r.is_empty()),
        "{what}: kernel.release {}",
        v["kernel"]["release"]
    );
    assert!(
        v["cpus"]["online"].as_u64().is_some_and(|n| n >= 1),
        "{what}: cpus.online"
    );
    let checks = v["checks"]
        .as_array()
        .unwrap_or_else(|| panic!("{what}: no checks"));
    assert!(!checks.is_empty(), "{what}: no checks");
    for c in checks {
        assert!(
            ["ok", "warn", "unknown"].contains(&c["verdict"].as_str().unwrap_or("")),
            "{what}: {c}"
        );
        assert!(
            c["item"].is_string() && c["value"].is_string() && c["why"].is_string(),
            "{what}: {c}"
        );
    }
    serde_json::from_value(v.clone()).unwrap_or_else(|e| panic!("{what}: {e}"))
}

/// The launcher's process table (`tb.procs`), how a process ended, and the roles and
/// signals the tests name.
pub use teleop_launch::testbed::Proc;
pub use teleop_launch::{ProcResult, Role, Signal};

/// A run of the process testbed, started process by process so that a test can kill,
/// stall and restart them; every process shares `--prefix`, `--out run` and the
/// test's flags. The launcher's [`teleop_launch::Testbed`] underneath (it derefs to
/// it): this facade only panics instead of returning errors and builds missing
/// binaries; [`Testbed::wait`] returns the launcher's own [`ProcResult`]s.
pub struct Testbed(teleop_launch::Testbed);

impl std::ops::Deref for Testbed {
    type Target = teleop_launch::Testbed;
    fn deref(&self) -> &teleop_launch::Testbed {
        &self.0
    }
}

impl std::ops::DerefMut for Testbed {
    fn deref_mut(&mut self) -> &mut teleop_launch::Testbed {
        &mut self.0
    }
}

impl Testbed {
    /// Starts the scheduler, the master and `slaves` slaves in `dir`.
    pub fn start(dir: &Path, prefix: &str, slaves: usize, flags: &[&str]) -> Testbed {
        for name in ["scheduler", "master", "slave"] {
            bin(name);
        }
        let mut common: Vec<std::ffi::OsString> = ["--prefix", prefix, "--out", "run"]
            .iter()
            .map(Into::into)
            .collect();
        common.extend(flags.iter().map(Into::into));
        let spec = teleop_launch::Spec {
            bin_dir: profile_dir(),
            cwd: Some(dir.to_path_buf()),
            flags: common,
            output: teleop_launch::Output::Capture,
            env: vec![("IOX2_LOG_LEVEL".into(), "Warn".into())],
            enter: Default::default(),
        };
        Testbed(teleop_launch::Testbed::start(spec, slaves).unwrap_or_else(|e| panic!("{e}")))
    }

    /// Starts (or restarts) slave i; returns its index in [`Testbed::procs`].
    pub fn spawn_slave(&mut self, i: usize) -> usize {
        self.0.spawn_slave(i).unwrap_or_else(|e| panic!("{e}"))
    }

    /// Sends `signal` to the latest process of `role`, which must still be running.
    pub fn signal(&self, role: Role, signal: Signal) {
        let sent = self
            .0
            .signal(role, signal)
            .unwrap_or_else(|e| panic!("{e}"));
        assert!(sent, "{} to {role}: it has ended", signal.name());
    }

    /// Waits for every process, killing any still running after `limit` (a hung
    /// process fails the test rather than the CI job); returns how each one ended, in
    /// start order (a restarted slave after its earlier incarnations).
    pub fn wait(self, limit: std::time::Duration) -> Vec<ProcResult> {
        self.0.wait(limit).unwrap_or_else(|e| panic!("{e}"))
    }
}

/// The `nth` process (0 the first, 1 its first restart, …) of `role` in `results`.
pub fn nth(results: &[ProcResult], role: Role, nth: usize) -> &ProcResult {
    results
        .iter()
        .filter(|r| r.role == role)
        .nth(nth)
        .unwrap_or_else(|| panic!("no process {role} #{nth} in {results:?}"))
}

/// Panics, with its stderr, unless the `nth` process of `role` exited with `code`
/// (−1: a signal ended it) and no watchdog had to kill it.
pub fn expect_exit(results: &[ProcResult], role: Role, n: usize, code: i32) {
    let r = nth(results, role, n);
    assert!(!r.hung, "{role} #{n} hung:\n{}", r.stderr());
    assert_eq!(
        r.exit_code(),
        code,
        "{role} #{n} exited {:?} (signal {:?}):\n{}",
        r.code,
        r.signal,
        r.stderr()
    );
}

/// Panics, with its stderr, unless every process exited 0 (and so none hung).
pub fn expect_all_ok(results: &[ProcResult]) {
    for r in results {
        assert!(
            r.success() && !r.hung,
            "{} exited {:?} (signal {:?}, hung: {}):\n{}",
            r.role,
            r.code,
            r.signal,
            r.hung,
            r.stderr()
        );
    }
}

/// Panics unless no iceoryx2 service of run `prefix` is left on this machine.
pub fn assert_no_leftovers(prefix: &str) {
    let left = teleop_runtime::transport::services_of_run(prefix);
    assert!(
        left.is_empty(),
        "services of {prefix} left behind: {left:?}"
    );
}

/// `grants.csv` of run directory `run` with `slaves` slaves, read by the typed reader
/// every other reader of a run uses ([`RunDir::grants`]): panics unless every line is
/// whole and parses, with k counting from 0 without a gap.
pub fn read_grants(run: &Path, slaves: usize) -> GrantLog {
    let grants = RunDir::open(run)
        .and_then(|d| d.grants(Some(slaves)))
        .unwrap_or_else(|e| panic!("{e}"));
    if let Some(problem) = grants.problem {
        panic!("{problem}");
    }
    grants.log
}

/// Whether `dir` is absent or empty: what a refused command leaves of its `--out`.
pub fn is_empty_or_absent(dir: &Path) -> bool {
    std::fs::read_dir(dir).map_or(true, |mut d| d.next().is_none())
}

/// Runs `teleop <command> --out <out> <flags>` in `cwd` for each `(flags, says)`
/// and panics, with the command and its output, unless each exits 2 with `says` on
/// stderr and leaves `out` absent or empty.
pub fn assert_each_refused(cwd: &Path, command: &str, out: &Path, cases: &[(&[&str], &str)]) {
    let out_s = out.to_string_lossy().to_string();
    for (flags, says) in cases {
        let mut args = vec![command, "--out", &out_s];
        args.extend_from_slice(flags);
        let r = run_in(cwd, "teleop", &args).expect_code(2);
        assert!(r.stderr().contains(says), "{flags:?}: {}", r.describe());
        assert!(is_empty_or_absent(out), "{flags:?} wrote {}", out.display());
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A grants.csv of 2 slaves: the header and k = 0, 1 whole.
    const WHOLE: &str = "k,s_k,slave,T_k,t_k,sent,fault,lost\n\
                         0,0,1,0.01,0.01,0.01,,\n\
                         1,0.1,2,0.01,0.11,0.11,,\n";

    fn write(name: &str, text: &str) -> TempDir {
        let dir = TempDir::new(name);
        std::fs::write(dir.path().join("grants.csv"), text).expect("write grants.csv");
        dir
    }

    /// Whole lines are read back, in order.
    #[test]
    fn read_grants_reads_whole_lines() {
        let dir = write("support-grants-whole", WHOLE);
        let log = read_grants(dir.path(), 2);
        let slaves: Vec<_> = log.records().iter().map(|r| r.slave_number()).collect();
        assert_eq!(slaves, [Some(1), Some(2)]);
    }

    /// Why `read_grants` refused `text` (it must); the directory goes, as the test
    /// passed.
    fn refusal(name: &str, text: &str) -> String {
        let dir = write(name, text);
        let path = dir.path().to_path_buf();
        let panic = std::panic::catch_unwind(|| read_grants(&path, 2))
            .expect_err("read_grants accepted it");
        panic.downcast_ref::<String>().cloned().unwrap_or_default()
    }

    /// A last line without its end of line fails the test that reads it: the claims
    /// "every line whole" rest on this.
    #[test]
    fn read_grants_refuses_a_cut_off_line() {
        let why = refusal("support-grants-cut", &format!("{WHOLE}2,0.2,1,0.01"));
        assert!(why.contains("line 4 is cut off"), "{why}");
    }

    /// A gap in k (a lost line) fails too.
    #[test]
    fn read_grants_refuses_a_gap() {
        let gap = WHOLE.replace("\n1,0.1,", "\n2,0.2,");
        let why = refusal("support-grants-gap", &gap);
        assert!(why.contains("k = 2 where 1 was expected"), "{why}");
    }
}
