//! The live view of a running real-time testbed: `teleop top` (a table, `--once`,
//! `--json`) and `scripts/telemetry.py` read the telemetry the scheduler publishes
//! once a second, and a reader that comes late or is killed never disturbs the run.
//! Each test uses its own prefix and checks that nothing of it is left.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};
use teleop_tests::{
    TempDir, Testbed, assert_no_leftovers, bin, expect_all_ok, profile_dir, run_in,
};

/// A real-time run of free-motion with 2 slaves lasting `seconds`.
fn start(dir: &Path, prefix: &str, seconds: &str) -> Testbed {
    bin("teleop");
    Testbed::start(dir, prefix, 2, &["--duration", seconds, "--slaves", "2"])
}

/// `teleop top --once --json`, parsed.
fn top_json(dir: &Path, prefix: &str) -> serde_json::Value {
    let r = run_in(
        dir,
        "teleop",
        &[
            "top", "--prefix", prefix, "--once", "--json", "--wait", "10",
        ],
    )
    .expect_code(0);
    serde_json::from_str(r.stdout().trim())
        .unwrap_or_else(|e| panic!("not JSON ({e}):\n{}", r.describe()))
}

/// Waits for the run, which must end well, then merges and checks it and asserts
/// that nothing of it is left.
fn finish(tb: Testbed, dir: &Path, prefix: &str) {
    expect_all_ok(&tb.wait(Duration::from_secs(60)));
    run_in(dir, "teleop", &["merge", "run"]).expect_code(0);
    run_in(dir, "teleop", &["check", "run"]).expect_code(0);
    assert_no_leftovers(prefix);
}

/// Two `teleop top --once --json` a second and more apart on a running 5 s run show
/// k advancing, the run's duration, and a row for every robot with its own pid and
/// wake-up figures that are ordered (p50 ≤ p99 ≤ max) and below a second; no robot
/// is lost or held.
#[test]
fn top_once_json_shows_k_advancing_and_every_robot() {
    let tmp = TempDir::new("live-json");
    let dir = tmp.path();
    let prefix = format!("t{}-live-json", std::process::id());
    let tb = start(dir, &prefix, "5");
    let first = top_json(dir, &prefix);
    std::thread::sleep(Duration::from_millis(1500));
    let second = top_json(dir, &prefix);
    let k = |v: &serde_json::Value| v["k"].as_u64().expect("k");
    assert!(
        k(&second) > k(&first),
        "k did not advance: {first} then {second}"
    );
    assert!(second["seq"].as_u64() > first["seq"].as_u64());
    assert_eq!(second["duration_ns"], 5_000_000_000_i64);
    assert!(second["grants"].as_u64() <= Some(k(&second)));
    let robots = second["robots"].as_array().expect("robots");
    let names: Vec<&str> = robots.iter().filter_map(|r| r["robot"].as_str()).collect();
    assert_eq!(names, ["master", "slave1", "slave2"]);
    for r in robots {
        assert_eq!(r["reported"], true, "{r}");
        assert!(r["pid"].as_u64().is_some_and(|p| p > 0), "{r}");
        let ns = |key: &str| r[key].as_u64().unwrap_or_else(|| panic!("{key}: {r}"));
        let (p50, p99, max) = (ns("wake_p50_ns"), ns("wake_p99_ns"), ns("wake_max_ns"));
        assert!(0 < p50 && p50 <= p99 && p99 <= max, "{r}");
        assert!(max < 1_000_000_000, "{r}");
        assert_eq!(
            (r["lost"].as_bool(), r["held"].as_bool()),
            (Some(false), Some(false)),
            "{r}"
        );
    }
    finish(tb, dir, &prefix);
}

/// `teleop top` in a detached tmux session draws its table, with a row per robot and
/// the header's k, on a terminal (capture-pane shows them); the session is killed
/// mid-run and the run still ends well. Skipped, saying so, without tmux.
#[test]
fn top_draws_its_table_in_tmux() {
    if Command::new("tmux").arg("-V").output().is_err() {
        teleop_cli::say!("skipped: tmux is not installed");
        return;
    }
    let tmp = TempDir::new("live-tmux");
    let dir = tmp.path();
    let prefix = format!("t{}-live-tmux", std::process::id());
    // A tmux server of the test's own: nobody else's sessions are touched.
    let socket = format!("teleop-{prefix}");
    let tmux = |args: &[&str]| {
        Command::new("tmux")
            .args(["-L", &socket])
            .args(args)
            .output()
            .expect("run tmux")
    };
    let tb = start(dir, &prefix, "6");
    let top = format!(
        "{} top --prefix {prefix} --wait 10",
        bin("teleop").display()
    );
    let made = tmux(&[
        "new-session",
        "-d",
        "-s",
        "top",
        "-x",
        "160",
        "-y",
        "40",
        &top,
    ]);
    assert!(made.status.success(), "{made:?}");
    let deadline = Instant::now() + Duration::from_secs(15);
    let mut screen = String::new();
    while Instant::now() < deadline {
        let out = tmux(&["capture-pane", "-p", "-t", "top"]);
        screen = String::from_utf8_lossy(&out.stdout).into_owned();
        let row = |name: &str| {
            screen
                .lines()
                .any(|l| l.starts_with(name) && l.ends_with("ok"))
        };
        if screen.contains("k = ") && row("master") && row("slave1") && row("slave2") {
            break;
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    let _ = tmux(&["kill-server"]);
    for want in [
        "teleop top: --prefix",
        "k = ",
        "wake p99 µs",
        "master",
        "slave2",
    ] {
        assert!(
            screen.contains(want),
            "no `{want}` on the screen:\n{screen}"
        );
    }
    finish(tb, dir, &prefix);
}

/// A `teleop top` killed by SIGKILL while it reads (its node left dead, its port
/// never closed) does not disturb the run: every process exits 0, the merged run is
/// complete and `teleop check` passes, and nothing of the run is left.
#[test]
fn killed_top_does_not_disturb_the_run() {
    let tmp = TempDir::new("live-kill");
    let dir = tmp.path();
    let prefix = format!("t{}-live-kill", std::process::id());
    let tb = start(dir, &prefix, "5");
    let mut top = Command::new(bin("teleop"))
        .args(["top", "--prefix", &prefix, "--json", "--wait", "10"])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("start teleop top");
    let stdout = top.stdout.take().expect("stdout");
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    let line = rx.recv_timeout(Duration::from_secs(15));
    let _ = top.kill();
    let _ = top.wait();
    let line = line.expect("teleop top printed a second within 15 s");
    assert!(line.contains("\"robots\""), "{line}");
    finish(tb, dir, &prefix);
}

/// `teleop top` on a prefix no run uses exits 2 after its wait, saying so; a bad
/// prefix or `--wait` exits 2 naming the flag.
#[test]
fn top_without_a_run_exits_2() {
    let tmp = TempDir::new("live-none");
    let dir = tmp.path();
    let prefix = format!("t{}-live-none", std::process::id());
    let r = run_in(
        dir,
        "teleop",
        &["top", "--prefix", &prefix, "--wait", "0.5"],
    )
    .expect_code(2);
    assert!(
        r.stderr().contains(&format!(
            "--prefix `{prefix}`: no run with that prefix publishes telemetry"
        )),
        "{}",
        r.describe()
    );
    let r = run_in(dir, "teleop", &["top", "--prefix", "a/b"]).expect_code(2);
    assert!(r.stderr().contains("--prefix `a/b`"), "{}", r.describe());
    let r = run_in(dir, "teleop", &["top", "--prefix", &prefix, "--wait", "-1"]).expect_code(2);
    assert!(r.stderr().contains("--wait '-1'"), "{}", r.describe());
    assert_no_leftovers(&prefix);
}

/// The Python snippet of the README (`scripts/telemetry.py`, PyPI iceoryx2 0.10)
/// reads a running run's telemetry (k and every robot's wake-up figures) and its
/// samples (q of each robot). Skipped, saying so, when `python3` cannot import
/// iceoryx2.
#[test]
fn python_snippet_reads_telemetry_and_samples() {
    let python = std::env::var("TELEOP_PYTHON").unwrap_or_else(|_| "python3".into());
    let importable = Command::new(&python)
        .args(["-c", "import iceoryx2"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !importable {
        teleop_cli::say!(
            "skipped: {python} cannot import iceoryx2 (pip install 'iceoryx2==0.10.*')"
        );
        return;
    }
    let tmp = TempDir::new("live-python");
    let dir = tmp.path();
    let prefix = format!("t{}-live-python", std::process::id());
    let script: PathBuf = profile_dir().join("../../scripts/telemetry.py");
    let tb = start(dir, &prefix, "5");
    let py = |extra: &[&str]| {
        let out = Command::new(&python)
            .arg(&script)
            .args(["--prefix", &prefix, "--wait", "10"])
            .args(extra)
            .output()
            .expect("run python");
        let text = String::from_utf8_lossy(&out.stdout).into_owned();
        assert!(
            out.status.success(),
            "{extra:?}: {:?}\n{text}\n{}",
            out.status,
            String::from_utf8_lossy(&out.stderr)
        );
        text
    };
    let seconds = py(&["--count", "2"]);
    assert_eq!(seconds.lines().count(), 2, "{seconds}");
    for line in seconds.lines() {
        assert!(line.contains(" s: k = "), "{line}");
        for robot in ["master", "slave1", "slave2"] {
            let figures = line
                .split(&format!("{robot} wake p50 "))
                .nth(1)
                .unwrap_or_else(|| panic!("no {robot} in {line}"));
            let p50: f64 = figures
                .split(' ')
                .next()
                .and_then(|v| v.parse().ok())
                .unwrap_or_else(|| panic!("no wake p50 of {robot} in {line}"));
            assert!(p50 > 0.0, "{line}");
        }
    }
    let samples = py(&["--samples", "--count", "3"]);
    assert_eq!(samples.lines().count(), 3, "{samples}");
    assert!(samples.lines().all(|l| l.contains(" q = [")), "{samples}");
    finish(tb, dir, &prefix);
}

/// The launcher (`scripts/run.sh`) prints the status line on the terminal once a
/// second of a real-time run, and not with `--quiet`.
#[test]
fn launcher_prints_the_status_line_unless_quiet() {
    let tmp = TempDir::new("live-launch");
    let dir = tmp.path();
    let prefix = format!("t{}-live-launch", std::process::id());
    let out = dir.join("run").display().to_string();
    let common = [
        "run",
        "--duration",
        "3",
        "--no-report",
        "--prefix",
        &prefix,
        "--out",
        &out,
    ];
    let r = run_in(dir, "teleop-launch", &common).expect_code(0);
    assert!(
        r.stderr().contains("run.sh: 1 of 3 s: k = ") && r.stderr().contains("worst wake p99"),
        "{}",
        r.describe()
    );
    let quiet: Vec<&str> = common.iter().copied().chain(["--quiet"]).collect();
    let r = run_in(dir, "teleop-launch", &quiet).expect_code(0);
    assert!(!r.stderr().contains("of 3 s: k = "), "{}", r.describe());
    assert_no_leftovers(&prefix);
}
