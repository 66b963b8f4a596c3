//! `--trace-sched`: the kernel's scheduler events of a real-time run, and `teleop
//! late`'s attribution of each late wake-up from them.

use std::path::Path;
use teleop_tests::{TempDir, assert_no_leftovers, run_in};

/// Whether this machine lets us create an ftrace instance (root, tracefs).
fn tracefs_writable() -> Result<(), String> {
    let probe = Path::new(teleop_launch::kernel_trace::TRACEFS)
        .join("instances")
        .join(format!("teleop-probe-{}", std::process::id()));
    std::fs::create_dir(&probe).map_err(|e| format!("{}: {e}", probe.display()))?;
    std::fs::remove_dir(&probe).map_err(|e| format!("{}: {e}", probe.display()))
}

/// A 2 s real-time run with `--trace-sched` leaves `sched.trace` naming the run's
/// processes, removes its ftrace instance and iceoryx2 services, and `teleop late`
/// attributes every late wake-up of its `<role>.late.csv` files to one cause (the
/// trace can lose an event, so a few may be `untraced`), each traced one with its
/// waker. Skipped, saying why, where tracefs is not writable.
#[test]
fn trace_sched_attributes_every_late_wake_up() {
    if let Err(why) = tracefs_writable() {
        teleop_cli::say!("skipped: cannot create an ftrace instance ({why})");
        return;
    }
    let tmp = TempDir::new("trace-sched");
    let dir = tmp.path().join("run");
    let prefix = format!("t{}-trace", std::process::id());
    let out = dir.display().to_string();
    let args = [
        "run",
        "--duration",
        "2",
        "--slaves",
        "2",
        "--no-report",
        "--quiet",
        "--trace-sched",
        "--out",
        &out,
        "--prefix",
        &prefix,
    ];
    run_in(tmp.path(), "teleop-launch", &args).expect_code(0);
    assert_no_leftovers(&prefix);
    let text = std::fs::read_to_string(dir.join("sched.trace")).expect("sched.trace");
    let trace = teleop_files::sched_trace::SchedTrace::parse(&text);
    let roles: Vec<&str> = trace.meta.processes.values().map(String::as_str).collect();
    for r in ["scheduler", "master", "slave1", "slave2", "launcher"] {
        assert!(roles.contains(&r), "{r} not in {roles:?}");
    }
    let launcher = trace
        .meta
        .processes
        .iter()
        .find(|(_, r)| *r == "launcher")
        .map(|(p, _)| *p as u32)
        .expect("launcher");
    let instance = teleop_launch::kernel_trace::instance_of(launcher);
    assert!(!instance.exists(), "{} left behind", instance.display());

    let late: usize = ["master", "slave1", "slave2"]
        .iter()
        .map(|r| {
            let (h, rows) = teleop_tests::read_csv(&dir.join(format!("{r}.late.csv")));
            assert_eq!(h, teleop_files::late::HEADER);
            rows.len()
        })
        .sum();
    let r = run_in(tmp.path(), "teleop", &["late", &out, "--json"]).expect_code(0);
    let report: serde_json::Value = serde_json::from_str(&r.stdout()).expect("json");
    let wake_ups = report["wake_ups"].as_array().expect("wake_ups");
    assert_eq!(wake_ups.len(), late, "one attribution per late wake-up");
    let known = |c: &str| {
        teleop_files::wakers::FAMILIES
            .iter()
            .any(|f| c == *f || c.starts_with(&format!("{f} (")))
    };
    let mut untraced = 0;
    for w in wake_ups {
        let cause = w["cause_label"].as_str().expect("cause");
        assert!(known(cause), "{w}");
        match cause {
            "untraced" => untraced += 1,
            "loop behind" => {}
            _ => assert!(w["waker_class"].is_string() || cause == "timer/VM", "{w}"),
        }
    }
    assert!(
        untraced <= 2 + late / 10,
        "{untraced} of {late} late wake-ups untraced"
    );
    let shares: f64 = report["causes"]
        .as_array()
        .expect("causes")
        .iter()
        .map(|c| c["count"].as_u64().unwrap_or(0) as f64)
        .sum();
    assert_eq!(shares as usize, late);
}

/// `--trace-sched` in lockstep is refused before anything starts: exit 2 naming the
/// flag, the value and what is allowed, no run directory.
#[test]
fn trace_sched_in_lockstep_is_refused() {
    let tmp = TempDir::new("trace-sched-lockstep");
    let out = tmp.path().join("run").display().to_string();
    let r = run_in(
        tmp.path(),
        "teleop-launch",
        &["run", "--clock", "lockstep", "--trace-sched", "--out", &out],
    )
    .expect_code(2);
    assert!(
        r.stderr().contains(
            "--trace-sched with --clock lockstep: a lockstep run has no wake-ups to attribute (allowed: with --clock realtime)"
        ),
        "{}",
        r.describe()
    );
    assert!(!tmp.path().join("run").exists());
}
