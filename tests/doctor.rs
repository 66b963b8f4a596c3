//! `teleop doctor`: what the machine offers a real-time loop, printed and recorded in
//! every run's `scheduler.stats.json` (and from there in `summary.json`).

use teleop_tests::{
    TempDir, Testbed, assert_machine_report, assert_no_leftovers, expect_all_ok, read_json, run_in,
};

/// `teleop doctor --json` exits 0 and prints a machine report with every key, one
/// that the typed reader reads; the plain table has a row per check.
#[test]
fn doctor_json_has_every_key_and_the_table_a_row_per_check() {
    let dir = TempDir::new("doctor-json");
    let run = run_in(dir.path(), "teleop", &["doctor", "--json"]).expect_code(0);
    let v: serde_json::Value =
        serde_json::from_str(&run.stdout()).unwrap_or_else(|e| panic!("{e}\n{}", run.describe()));
    let m = assert_machine_report(&v, "teleop doctor --json");

    let table = run_in(dir.path(), "teleop", &["doctor"])
        .expect_code(0)
        .stdout();
    for c in &m.checks {
        assert!(
            table.lines().any(|l| l.starts_with(c.item.as_str())),
            "no row {}:\n{table}",
            c.item
        );
    }
    let md = run_in(dir.path(), "teleop", &["doctor", "--markdown"])
        .expect_code(0)
        .stdout();
    let rows = md.lines().filter(|l| l.starts_with("| ")).count();
    assert_eq!(rows, m.checks.len() + 1, "{md}");
}

/// Bad flags are bad input (exit 2), as everywhere: an unknown one, and `--json`
/// with `--markdown`.
#[test]
fn doctor_refuses_bad_flags() {
    let dir = TempDir::new("doctor-flags");
    run_in(dir.path(), "teleop", &["doctor", "--bogus"]).expect_code(2);
    let r = run_in(dir.path(), "teleop", &["doctor", "--json", "--markdown"]).expect_code(2);
    assert!(
        r.stderr().contains("cannot be used with"),
        "{}",
        r.describe()
    );
}

/// A lockstep run of the testbed records the machine in scheduler.stats.json (read
/// by the typed reader too), and `teleop merge` carries it into summary.json with the
/// scheduler's stats.
#[test]
fn a_lockstep_run_records_the_machine() {
    let dir = TempDir::new("doctor-lockstep");
    let prefix = format!("t{}-doctor", std::process::id());
    let flags = ["--clock", "lockstep", "--slaves", "2", "--duration", "1"];
    let results =
        Testbed::start(dir.path(), &prefix, 2, &flags).wait(std::time::Duration::from_secs(60));
    expect_all_ok(&results);
    assert_no_leftovers(&prefix);
    let run = dir.path().join("run");
    let stats = read_json(&run.join("scheduler.stats.json"));
    assert_machine_report(&stats["machine"], "scheduler.stats.json");
    let typed = teleop_files::run_dir::RunDir::open(&run)
        .and_then(|d| d.scheduler_stats())
        .unwrap_or_else(|e| panic!("{e}"));
    assert!(typed.machine.is_some(), "{typed:?}");

    run_in(dir.path(), "teleop", &["merge", "run"]).expect_code(0);
    let summary = read_json(&run.join("summary.json"));
    assert_eq!(
        summary["processes"]["scheduler"]["machine"],
        stats["machine"]
    );
}
