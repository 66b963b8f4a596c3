//! `teleop check` catches what a tampered run directory hides: each test edits one
//! file of a real run and expects the check that must fail to name the line.

use std::path::Path;
use teleop_tests::{TempDir, Testbed, assert_no_leftovers, expect_all_ok, run_in};

/// A 2 s lockstep run of 3 slaves under Round-Robin in `dir/run`; `teleop check`
/// passes on it as written.
fn lockstep_run(dir: &Path, name: &str) {
    let prefix = format!("t{}-check-{name}", std::process::id());
    let flags = ["--clock", "lockstep", "--protocol", "rr", "--duration", "2"];
    let results = Testbed::start(dir, &prefix, 3, &flags).wait(std::time::Duration::from_secs(60));
    expect_all_ok(&results);
    assert_no_leftovers(&prefix);
    let ok = run_in(dir, "teleop", &["check", "run"]);
    assert_eq!(ok.code(), 0, "{}", ok.describe());
    assert!(
        ok.stdout().contains("21 instants: 20 delivered"),
        "{}",
        ok.describe()
    );
}

/// Lines of `dir/run/grants.csv`, edited by `edit`, written back.
fn edit_grants(dir: &Path, edit: impl Fn(&mut Vec<Vec<String>>)) {
    let path = dir.join("run/grants.csv");
    let text = std::fs::read_to_string(&path).expect("grants.csv");
    let mut lines: Vec<Vec<String>> = text
        .lines()
        .map(|l| l.split(',').map(str::to_string).collect())
        .collect();
    edit(&mut lines);
    let out: Vec<String> = lines.iter().map(|f| f.join(",")).collect();
    std::fs::write(&path, out.join("\n") + "\n").expect("write grants.csv");
}

/// `teleop check run` in `dir`: exit 1 and `expect` in its output.
fn expect_fail(dir: &Path, what: &str, expect: &str) -> String {
    let r = run_in(dir, "teleop", &["check", "run"]);
    assert_eq!(r.code(), 1, "{what}: {}", r.describe());
    assert!(r.stdout().contains(expect), "{what}: {}", r.describe());
    r.stdout()
}

/// A delivery sent before its t_k fails "sent at or after t_k" (lockstep), and the
/// closing line still counts every line of the file (it said "0 delivered" once a
/// check failed).
#[test]
fn check_catches_a_delivery_applied_before_its_arrival() {
    let tmp = TempDir::new("check-early");
    let dir = tmp.path();
    lockstep_run(dir, "early");
    // Line 6 is k = 5: s_k = 0.5 s; applied at s_k, before s_k + T_k.
    edit_grants(dir, |l| l[6][5] = l[6][1].clone());
    let out = expect_fail(
        dir,
        "applied early",
        "FAIL  sent at or after t_k: k = 5: sent at 0.5 s, before its t_k",
    );
    assert!(out.contains("21 instants: 20 delivered"), "{out}");
    // A line the accounting refuses is counted as what it is.
    edit_grants(dir, |l| l[6][5].clear());
    let out = expect_fail(dir, "never sent", "FAIL  accounted: k = 5");
    assert!(
        out.contains(
            "21 instants: 19 delivered, 0 ungranted, 0 lost, 1 due after the end, 1 never sent"
        ),
        "{out}"
    );
}

/// Two grants swapped break Round-Robin's cyclic order (no slave was lost), and a
/// slave passed over is accepted only while it is lost.
#[test]
fn check_catches_a_broken_round_robin_order() {
    let tmp = TempDir::new("check-rr");
    let dir = tmp.path();
    lockstep_run(dir, "rr");
    let original = std::fs::read_to_string(dir.join("run/grants.csv")).expect("grants");
    // k = 4 and 5 are granted slaves 2 and 3 (RR 1, 2, 3, …): swapped.
    edit_grants(dir, |l| {
        assert_eq!((l[5][2].as_str(), l[6][2].as_str()), ("2", "3"));
        l[5][2] = "3".into();
        l[6][2] = "2".into();
    });
    expect_fail(
        dir,
        "swapped",
        "FAIL  round-robin order: k = 4: granted slave 3 where slave 2's turn was",
    );
    // Slave 2 lost from k = 4 on (to the end: never granted again there) makes its
    // turns pass to slave 3 and slave 1: the order holds.
    std::fs::write(dir.join("run/grants.csv"), &original).expect("restore");
    edit_grants(dir, |l| {
        for (turn, f) in l.iter_mut().skip(5).enumerate() {
            f[2] = ["3", "1"][turn % 2].into();
            f[7] = "2".into();
        }
    });
    let r = run_in(dir, "teleop", &["check", "run"]);
    assert!(
        r.stdout().contains("ok    round-robin order"),
        "{}",
        r.describe()
    );
}

/// A grant to a slave after its process ended (its stats say it ran fewer steps)
/// fails "never an ended slave".
#[test]
fn check_catches_a_grant_to_an_ended_slave() {
    let tmp = TempDir::new("check-ended");
    let dir = tmp.path();
    lockstep_run(dir, "ended");
    let path = dir.join("run/slave2.stats.json");
    let mut stats: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).expect("stats")).expect("json");
    // Slave 2 ended at step 1000 (s = 1 s); k = 10 (s_k = 1 s) is granted slave 2.
    stats["steps"] = 1000.into();
    std::fs::write(&path, stats.to_string()).expect("write stats");
    expect_fail(
        dir,
        "ended",
        "FAIL  never an ended slave: k = 10: granted slave 2 at step 1000, after slave2 ended (steps = 1000)",
    );
}
