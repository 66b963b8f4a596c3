//! `teleop merge` on fake run directories made from a `teleop sim` run: its trace
//! split into the per-process traces the testbed's processes write, its grants.csv
//! as the scheduler's, and hand-written stats files. Merging them back must give
//! `teleop sim`'s trace.csv byte for byte and its summary.json field for field, and
//! a crashed process must show as an incomplete run.

use serde_json::Value;
use std::fs;
use std::path::Path;
use teleop_tests::{TempDir, read_csv, read_json, run_in};

/// The keys `teleop merge` adds to `teleop sim`'s summary.json, and `provenance`,
/// which both write but whose transport, clock and set-up differ.
const MERGE_KEYS: [&str; 4] = ["complete", "incomplete", "processes", "provenance"];

/// Writes built-in scenario `name`, with `edits` applied to its `key = value` lines, to
/// `dir/scen.toml`, runs `teleop sim` on it into `dir/sim` and returns the TOML.
fn simulate(dir: &Path, name: &str, edits: &[(&str, &str)]) -> String {
    let shown = run_in(dir, "teleop", &["scenarios", "show", name]).expect_code(0);
    let mut toml = shown.stdout();
    for (key, value) in edits {
        let prefix = format!("{key} = ");
        assert!(
            toml.lines().any(|l| l.starts_with(&prefix)),
            "no line `{prefix}…` in the shown scenario"
        );
        toml = toml
            .lines()
            .map(|l| {
                if l.starts_with(&prefix) {
                    format!("{prefix}{value}")
                } else {
                    l.to_string()
                }
            })
            .collect::<Vec<_>>()
            .join("\n")
            + "\n";
    }
    fs::write(dir.join("scen.toml"), &toml).expect("write scen.toml");
    run_in(
        dir,
        "teleop",
        &["sim", "--scenario", "scen.toml", "--out", "sim", "--quiet"],
    )
    .expect_code(0);
    toml
}

/// Builds `dir/run` as the processes would leave it: scenario.toml, grants.csv,
/// `<role>.trace.csv` for master and slaves 1..=n (t and the role's own columns,
/// copied as text so no value is reformatted), and `<role>.stats.json`. `pad` more
/// rows are appended to every trace (the processes run on after a divergence the
/// simulator stops at).
fn fake_run(dir: &Path, toml: &str, slaves: usize, pad: usize) {
    let run = dir.join("run");
    fs::create_dir_all(&run).expect("mkdir run");
    fs::write(run.join("scenario.toml"), toml).expect("write scenario.toml");
    fs::copy(dir.join("sim/grants.csv"), run.join("grants.csv")).expect("copy grants.csv");
    let text = fs::read_to_string(dir.join("sim/trace.csv")).expect("read sim trace");
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().expect("header").split(',').collect();
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    let mut roles = vec![("master".to_string(), "m".to_string())];
    roles.extend((1..=slaves).map(|i| (format!("slave{i}"), format!("s{i}"))));
    for (role, tag) in &roles {
        let cols: Vec<usize> = std::iter::once(0)
            .chain(header.iter().enumerate().filter_map(|(c, name)| {
                let own = ["q", "dq", "tau", "f", "p"]
                    .iter()
                    .any(|q| name.starts_with(&format!("{q}{tag}_")));
                own.then_some(c)
            }))
            .collect();
        let mut out = String::new();
        let pick = |r: &[&str]| cols.iter().map(|&c| r[c]).collect::<Vec<_>>().join(",");
        out += &(pick(&header) + "\n");
        for r in &rows {
            out += &(pick(r) + "\n");
        }
        let last_step = rows.len() - 1;
        for extra in 1..=pad {
            let t = ((last_step + extra) as i64 * 1_000_000) as f64 * 1e-9;
            let mut v = vec![t.to_string()];
            v.resize(cols.len(), "NaN".to_string());
            out += &(v.join(",") + "\n");
        }
        fs::write(run.join(format!("{role}.trace.csv")), out).expect("write trace");
        let robot =
            format!(r#"{{"role": "{role}", "overruns": 2, "missed_steps": 3, "extra": [1]}}"#);
        fs::write(run.join(format!("{role}.stats.json")), robot).expect("write stats");
    }
    fs::write(
        run.join("scheduler.stats.json"),
        r#"{"role": "scheduler", "overruns": 1, "late_deliveries": 0}"#,
    )
    .expect("write scheduler stats");
}

/// summary.json without the keys merge adds or sets otherwise.
fn without_merge_keys(mut v: Value) -> Value {
    if let Some(m) = v.as_object_mut() {
        for k in MERGE_KEYS {
            m.remove(k);
        }
    }
    v
}

/// A complete run merges back to `teleop sim`'s files, for both protocols.
#[test]
fn merged_trace_is_byte_identical_to_teleop_sim() {
    for protocol in ["\"rr\"", "\"tod\""] {
        let tmp = TempDir::new(&format!("merge-identical-{}", protocol.trim_matches('"')));
        let dir = tmp.path();
        let toml = simulate(
            dir,
            "wall-contact",
            &[("duration", "1.5"), ("protocol", protocol)],
        );
        fake_run(dir, &toml, 3, 0);
        let merged = run_in(dir, "teleop", &["merge", "run"]).expect_code(0);
        let ours = fs::read(dir.join("run/trace.csv")).expect("merged trace");
        let sims = fs::read(dir.join("sim/trace.csv")).expect("sim trace");
        assert!(
            ours == sims,
            "trace.csv differs from teleop sim's\n{}",
            merged.describe()
        );
        let (header, rows) = read_csv(&dir.join("run/trace.csv"));
        assert_eq!(rows.len(), 1501);
        assert_eq!(header.last().map(String::as_str), Some("e3_2"));

        let summary = read_json(&dir.join("run/summary.json"));
        assert_eq!(summary["complete"], true, "{summary:#}");
        assert_eq!(summary["incomplete"], serde_json::json!([]));
        let p = &summary["processes"];
        assert_eq!(p["master"]["overruns"], 2);
        assert_eq!(p["slave3"]["missed_steps"], 3);
        assert_eq!(p["slave1"]["extra"], serde_json::json!([1]), "copied whole");
        assert_eq!(p["scheduler"]["late_deliveries"], 0);
        let keys: Vec<&String> = p.as_object().expect("processes object").keys().collect();
        assert_eq!(keys.len(), 5);
        let sim = read_json(&dir.join("sim/summary.json"));
        // The same scenario, so the same verdict and build; the wire is not.
        let (ours_p, sims_p) = (&summary["provenance"], &sim["provenance"]);
        assert_eq!(ours_p["certification"], sims_p["certification"]);
        assert_eq!(ours_p["commit"], sims_p["commit"]);
        assert_eq!(sims_p["transport"], "simulator");
        assert_ne!(ours_p["transport"], "simulator", "{ours_p}");
        assert_eq!(
            without_merge_keys(summary),
            without_merge_keys(sim),
            "summary.json differs from teleop sim's beyond the merge keys"
        );
        let out = merged.stdout();
        for needle in ["settling", "diverged: no", "scheduler", "slave3"] {
            assert!(out.contains(needle), "no `{needle}` in the table:\n{out}");
        }
    }
}

/// A slave that died mid-run: its trace is short and its last line cut off. The
/// rows every trace has are merged (and equal the simulator's), the rest with the
/// dead slave's columns NaN and left out of the summary; the run is marked
/// incomplete, and the exit code is 1.
#[test]
fn truncated_slave_trace_is_merged_as_incomplete() {
    let tmp = TempDir::new("merge-truncated");
    let dir = tmp.path();
    let toml = simulate(dir, "free-motion", &[("duration", "1.0")]);
    fake_run(dir, &toml, 3, 0);
    let path = dir.join("run/slave2.trace.csv");
    let text = fs::read_to_string(&path).expect("read slave2");
    // Header and 400 rows, then half of row 401 with no end of line.
    let lines: Vec<&str> = text.lines().collect();
    let cut = &lines[401][..lines[401].len() / 2];
    fs::write(&path, lines[..401].join("\n") + "\n" + cut).expect("truncate");
    fs::remove_file(dir.join("run/slave3.stats.json")).expect("remove stats");

    let merged = run_in(dir, "teleop", &["merge", "run"]).expect_code(1);
    let summary = read_json(&dir.join("run/summary.json"));
    assert_eq!(summary["complete"], false, "{}", merged.describe());
    assert_eq!(
        summary["incomplete"],
        serde_json::json!(["slave2.trace.csv", "slave3.stats.json"])
    );
    assert_eq!(summary["processes"]["slave3"], Value::Null);
    assert_eq!(summary["processes"]["slave2"]["overruns"], 2);
    assert!((summary["end_time"].as_f64().expect("end_time") - 0.399).abs() < 1e-12);
    let ours = fs::read_to_string(dir.join("run/trace.csv")).expect("merged trace");
    let sims = fs::read_to_string(dir.join("sim/trace.csv")).expect("sim trace");
    let ours: Vec<&str> = ours.lines().collect();
    let sims: Vec<&str> = sims.lines().collect();
    assert_eq!(ours.len(), 1002, "header and every step");
    assert_eq!(ours[..401], sims[..401], "the rows every trace has");
    let qs2 = ours[0]
        .split(',')
        .position(|c| c == "qs2_1")
        .expect("qs2_1");
    let qm = ours[0].split(',').position(|c| c == "qm_1").expect("qm_1");
    for (mine, sim) in ours[401..].iter().zip(&sims[401..]) {
        let (a, b): (Vec<&str>, Vec<&str>) = (mine.split(',').collect(), sim.split(',').collect());
        assert_eq!(a[qs2], "NaN", "{mine}");
        assert_eq!(a[qm], b[qm], "the master's columns go on");
    }
    assert_eq!(summary["grants"]["count"], 11);
    assert!(
        merged.stderr().contains("slave2.trace.csv"),
        "{}",
        merged.describe()
    );
    assert!(merged.stdout().contains("cut off"), "{}", merged.describe());
}

/// A diverged run: the processes run on, the merge stops at the row the simulator
/// stops at, and the exit code is 1 although every file is complete.
#[test]
fn diverged_run_stops_where_the_simulator_stops() {
    let tmp = TempDir::new("merge-diverged");
    let dir = tmp.path();
    // A gain far beyond what RK4 at dt = 1 ms can integrate.
    let toml = simulate(
        dir,
        "free-motion",
        &[("duration", "0.5"), ("kp", "100000000.0")],
    );
    let sim = read_json(&dir.join("sim/summary.json"));
    assert_eq!(
        sim["diverged"], true,
        "the scenario must diverge for this test"
    );
    let sim_rows = fs::read_to_string(dir.join("sim/trace.csv"))
        .expect("sim trace")
        .lines()
        .count()
        - 1;
    fake_run(dir, &toml, 3, 501 - sim_rows);
    let merged = run_in(dir, "teleop", &["merge", "run"]).expect_code(1);
    assert_eq!(
        fs::read(dir.join("run/trace.csv")).expect("merged"),
        fs::read(dir.join("sim/trace.csv")).expect("sim"),
        "{}",
        merged.describe()
    );
    let summary = read_json(&dir.join("run/summary.json"));
    assert_eq!(summary["complete"], true);
    assert_eq!(without_merge_keys(summary), without_merge_keys(sim));
    assert!(
        merged.stderr().contains("diverged"),
        "{}",
        merged.describe()
    );
}

/// A directory that is not a run directory: exit 2, and the message names the file.
#[test]
fn bad_run_dir_is_bad_input() {
    let tmp = TempDir::new("merge-bad");
    let dir = tmp.path();
    let r = run_in(dir, "teleop", &["merge", "nowhere"]).expect_code(2);
    assert!(r.stderr().contains("nowhere"), "{}", r.describe());
    fs::create_dir_all(dir.join("empty")).expect("mkdir");
    let r = run_in(dir, "teleop", &["merge", "empty"]).expect_code(2);
    assert!(r.stderr().contains("scenario.toml"), "{}", r.describe());

    // A trace whose header belongs to another scenario (N = 2 instead of 3).
    let toml = simulate(dir, "free-motion", &[("duration", "0.2")]);
    fake_run(dir, &toml, 3, 0);
    let path = dir.join("run/slave1.trace.csv");
    let text = fs::read_to_string(&path).expect("read");
    fs::write(&path, text.replace("qs1_1", "qs9_1")).expect("write");
    let r = run_in(dir, "teleop", &["merge", "run"]).expect_code(2);
    assert!(
        r.stderr().contains("slave1.trace.csv") && r.stderr().contains("qs9_1"),
        "{}",
        r.describe()
    );
}
