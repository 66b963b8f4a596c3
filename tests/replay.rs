//! `teleop replay`: a real-time run, faults and all, is explained bit for bit by
//! what it recorded; a tampered record is not.

use std::time::Duration;
use teleop_tests::{Role, Signal, TempDir, Testbed, assert_no_leftovers, expect_exit, run_in};

/// A 10 s real-time run with N = 3, packet loss and delay spikes past MAD, slave 1
/// stalled by SIGSTOP for 1 s, and slave 2 SIGKILLed and restarted: `teleop replay`
/// drives every process (the restart too) through the run's recorded decisions and
/// finds every row of every trace bit-identical, and every sample the scheduler sent
/// equal to its sender's replayed q. Then one line of grants.csv changed (another
/// slave granted at one instant) is no longer explained: the master diverges, and
/// the report names the step, the column and the delivery in force.
#[test]
fn a_faulted_real_time_run_replays_bit_for_bit_and_a_tampered_one_does_not() {
    let tmp = TempDir::new("replay");
    let dir = tmp.path();
    let prefix = format!("t{}-replay", std::process::id());
    let flags = [
        "--duration",
        "10",
        "--loss",
        "0.05",
        "--spike",
        "0.05:0.3",
        "--fault-seed",
        "7",
        "--quiet",
    ];
    let mut tb = Testbed::start(dir, &prefix, 3, &flags);
    std::thread::sleep(Duration::from_millis(2500));
    tb.signal(Role::Slave(1), Signal::Stop);
    std::thread::sleep(Duration::from_millis(1000));
    tb.signal(Role::Slave(1), Signal::Cont);
    std::thread::sleep(Duration::from_millis(1000));
    tb.signal(Role::Slave(2), Signal::Kill);
    std::thread::sleep(Duration::from_millis(1500));
    tb.spawn_slave(2);
    let results = tb.wait(Duration::from_secs(60));
    expect_exit(&results, Role::Slave(2), 0, -1);
    expect_exit(&results, Role::Slave(2), 1, 0);
    assert_no_leftovers(&prefix);

    let r = run_in(dir, "teleop", &["replay", "run", "--out", "replay"]);
    assert_eq!(r.code(), 0, "{}", r.describe());
    let out = r.stdout();
    for stem in ["master", "slave1", "slave2", "slave2.r1", "slave3"] {
        assert!(out.contains(&format!("ok    {stem}: ")), "{stem}: {out}");
    }
    assert!(out.contains("explained: 5 processes"), "{out}");
    let report = teleop_tests::read_json(&dir.join("replay/replay.json"));
    assert_eq!(report["explained"], true);
    // The stall is in the record: slave 1 ran held steps when it woke.
    assert!(
        report["processes"]["slave1"]["held_steps"].as_i64() > Some(500),
        "{report}"
    );
    assert!(report["samples_checked"].as_u64() > Some(100), "{report}");

    // Another slave granted at k = 60 (RR: 1, 2, 3, …).
    let path = dir.join("run/grants.csv");
    let text = std::fs::read_to_string(&path).expect("grants.csv");
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    let mut f: Vec<String> = lines[61].split(',').map(str::to_string).collect();
    assert_eq!(f[0], "60");
    f[2] = match f[2].as_str() {
        "1" => "2".into(),
        _ => "1".into(),
    };
    lines[61] = f.join(",");
    std::fs::write(&path, lines.join("\n") + "\n").expect("write");
    let r = run_in(dir, "teleop", &["replay", "run", "--out", "tampered"]);
    assert_eq!(r.code(), 1, "{}", r.describe());
    let out = r.stdout();
    assert!(out.contains("FAIL  master: step "), "{out}");
    assert!(out.contains("last delivery applied: k = 60"), "{out}");
    assert!(out.contains("NOT explained"), "{out}");
}

/// A lockstep run has nothing to replay (it equals `teleop sim` bit for bit): exit
/// 2, saying what is allowed.
#[test]
fn a_lockstep_run_is_refused() {
    let tmp = TempDir::new("replay-lockstep");
    let dir = tmp.path();
    let prefix = format!("t{}-replay-ls", std::process::id());
    let flags = ["--clock", "lockstep", "--duration", "1", "--quiet"];
    let results = Testbed::start(dir, &prefix, 3, &flags).wait(Duration::from_secs(30));
    teleop_tests::expect_all_ok(&results);
    let r = run_in(dir, "teleop", &["replay", "run"]);
    assert_eq!(r.code(), 2, "{}", r.describe());
    assert!(
        r.stderr().contains("not a real-time run"),
        "{}",
        r.describe()
    );
    assert!(!dir.join("run/replay").exists(), "nothing written");
}

/// Counterfactuals on a real-time run's measured timing: with the run's own protocol
/// (nothing changed) the replayed closed loop is the run itself, its trace.csv byte
/// for byte the merged one and its cost the recorded cost; under TOD the grants are
/// recomputed (some instant granted otherwise) and summary.json's `replay` puts the
/// two costs side by side; `--ideal` is `teleop sim`'s cost; a gain that is no gain
/// is refused (exit 2, naming it).
#[test]
fn counterfactuals_keep_the_timing_and_change_one_thing() {
    let tmp = TempDir::new("replay-cf");
    let dir = tmp.path();
    let prefix = format!("t{}-replay-cf", std::process::id());
    let flags = ["--duration", "6", "--quiet"];
    let results = Testbed::start(dir, &prefix, 3, &flags).wait(Duration::from_secs(40));
    teleop_tests::expect_all_ok(&results);
    assert_no_leftovers(&prefix);
    run_in(dir, "teleop", &["merge", "run"]).expect_code(0);

    let same = run_in(
        dir,
        "teleop",
        &["replay", "run", "--protocol", "rr", "--out", "rr"],
    );
    assert_eq!(same.code(), 0, "{}", same.describe());
    let merged = std::fs::read(dir.join("run/trace.csv")).expect("merged trace");
    let replayed = std::fs::read(dir.join("rr/trace.csv")).expect("replayed trace");
    assert!(merged == replayed, "nothing changed, yet the trace differs");
    let s = teleop_tests::read_json(&dir.join("rr/summary.json"));
    assert_eq!(s["replay"]["explained"], true, "{s}");
    assert_eq!(
        s["replay"]["recorded"]["cost"], s["replay"]["counterfactual"]["cost"],
        "{s}"
    );

    run_in(
        dir,
        "teleop",
        &["replay", "run", "--protocol", "tod", "--out", "tod"],
    )
    .expect_code(0);
    let s = teleop_tests::read_json(&dir.join("tod/summary.json"));
    assert_eq!(s["protocol"], "tod", "{s}");
    assert!(
        s["replay"]["changed"]
            .as_str()
            .is_some_and(|c| c.contains("tod")),
        "{s}"
    );
    let rr = teleop_tests::read_grants(&dir.join("run"), 3);
    let tod = teleop_tests::read_grants(&dir.join("tod"), 3);
    assert_eq!(rr.records().len(), tod.records().len());
    let differ = rr
        .records()
        .iter()
        .zip(tod.records())
        .filter(|(a, b)| a.grant.slave != b.grant.slave)
        .count();
    assert!(differ > 0, "TOD granted exactly as RR did");
    assert!(
        s["replay"]["counterfactual"]["cost"]
            .as_f64()
            .is_some_and(f64::is_finite)
    );

    run_in(
        dir,
        "teleop",
        &["replay", "run", "--ideal", "--out", "ideal"],
    )
    .expect_code(0);
    run_in(
        dir,
        "teleop",
        &["sim", "--duration", "6", "--out", "sim", "--quiet"],
    )
    .expect_code(0);
    let ideal = teleop_tests::read_json(&dir.join("ideal/summary.json"));
    let sim = teleop_tests::read_json(&dir.join("sim/summary.json"));
    assert_eq!(
        ideal["replay"]["counterfactual"]["cost"], sim["cost"],
        "{ideal}"
    );

    // `teleop sim --timing`: the scenario through the run's timing is the run.
    run_in(
        dir,
        "teleop",
        &[
            "sim",
            "--duration",
            "6",
            "--timing",
            "run",
            "--out",
            "timed",
            "--quiet",
        ],
    )
    .expect_code(0);
    let timed = std::fs::read(dir.join("timed/trace.csv")).expect("timed trace");
    assert!(merged == timed, "sim --timing is not the run");

    // The report of a real-time run: what its timing cost, and the counterfactuals.
    run_in(dir, "teleop", &["report", "run"]).expect_code(0);
    let md = std::fs::read_to_string(dir.join("run/report.md")).expect("report.md");
    for row in [
        "### The cost of real time",
        "| recorded |",
        "| without overruns",
        "| without late deliveries",
        "| without lost samples",
        "| without process deaths",
        "| without safe holds",
        "| without every departure: ideal timing",
        "| under tod (grants recomputed) |",
        "| every delay capped at MAD = 0.1 s |",
        "cost_of_real_time.svg",
    ] {
        assert!(md.contains(row), "{row} not in report.md");
    }
    assert!(dir.join("run/cost_of_real_time.png").exists());

    let bad = run_in(dir, "teleop", &["replay", "run", "--kp", "-1"]);
    assert_eq!(bad.code(), 2, "{}", bad.describe());
    assert!(bad.stderr().contains("kp"), "{}", bad.describe());
    // A cap between two steps is one the loop cannot keep.
    let bad = run_in(
        dir,
        "teleop",
        &["replay", "run", "--mad", "0.1005", "--out", "off-grid"],
    );
    assert_eq!(bad.code(), 2, "{}", bad.describe());
    assert!(
        bad.stderr().contains(
            "--mad 0.1005: allowed is a whole multiple of dt = 0.001 s (e.g. 0.1 s or 0.101 s)"
        ),
        "{}",
        bad.describe()
    );
    assert!(!dir.join("off-grid").exists());
    // A cap past 1e6 s would overflow i64 ns (1e10 s gave cost 1.043 instead of the
    // run's 1.017).
    let bad = run_in(dir, "teleop", &["replay", "run", "--mad", "1e10"]);
    assert_eq!(bad.code(), 2, "{}", bad.describe());
    assert!(
        bad.stderr()
            .contains("--mad 10000000000: allowed is a finite delay bound in [0, 1e6] s"),
        "{}",
        bad.describe()
    );
}
