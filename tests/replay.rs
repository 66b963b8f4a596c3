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
