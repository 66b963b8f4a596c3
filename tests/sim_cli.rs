//! `teleop sim` and `teleop scenarios` as a user runs them.

use teleop_tests::{TempDir, read_csv, read_json, run_in};

/// All three scenarios under both protocols write trace.csv, grants.csv and
/// summary.json with the documented columns and consistent contents.
#[test]
fn sim_writes_three_files_for_every_scenario_and_protocol() {
    let dir = TempDir::new("sim-files");
    for scenario in ["free-motion", "bounded-force", "wall-contact"] {
        for protocol in ["rr", "tod"] {
            let out = dir.path().join(format!("{scenario}-{protocol}"));
            let out_s = out.to_string_lossy().to_string();
            let args = [
                "sim",
                "--scenario",
                scenario,
                "--protocol",
                protocol,
                "--duration",
                "2",
                "--out",
                &out_s,
                "--quiet",
            ];
            run_in(dir.path(), "teleop", &args).expect_code(0);
            let (header, rows) = read_csv(&out.join("trace.csv"));
            for col in [
                "t", "qm_1", "dqm_2", "qs1_1", "dqs3_2", "e2_1", "taum_1", "fs3_2",
            ] {
                assert!(
                    header.iter().any(|h| h == col),
                    "{scenario}/{protocol}: no column {col}"
                );
            }
            assert_eq!(
                rows.len(),
                2001,
                "one row per 1 ms step, both ends included"
            );
            assert_eq!(rows.last().map(|r| r[0]), Some(2.0));
            // e_i = q_m − (q_si − γ_i) with the paper's γ_2 = [−0.3, 0.15].
            let c = |name: &str| header.iter().position(|h| h == name).expect("column");
            for r in &rows {
                let e = r[c("qm_1")] - (r[c("qs2_1")] - -0.3);
                assert!((e - r[c("e2_1")]).abs() < 1e-12);
            }
            let (gh, grants) = read_csv(&out.join("grants.csv"));
            assert_eq!(
                gh,
                ["k", "s_k", "slave", "T_k", "t_k", "sent", "fault", "lost"]
            );
            assert_eq!(grants.len(), 21, "s_k = 0, 0.1, …, 2.0");
            for g in &grants {
                assert!(g[4] >= g[1] + g[3] - 1e-12 && g[4] - g[1] <= 0.1 + 1e-12);
            }
            let summary = read_json(&out.join("summary.json"));
            assert_eq!(summary["protocol"], protocol);
            assert_eq!(summary["scenario"], scenario);
            assert_eq!(summary["diverged"], false);
            assert_eq!(
                summary["max_error_last_second"].as_array().map(Vec::len),
                Some(3)
            );
            assert!(summary["cost"].as_f64().is_some_and(|c| c > 0.0));
        }
    }
}

/// `teleop scenarios show` prints TOML that `--scenario FILE` reads back to the very
/// same run.
#[test]
fn scenario_toml_round_trips_through_a_file() {
    let dir = TempDir::new("sim-roundtrip");
    let shown = run_in(dir.path(), "teleop", &["scenarios", "show", "wall-contact"]).expect_code(0);
    let file = dir.path().join("wall.toml");
    std::fs::write(&file, shown.stdout()).expect("write");
    let again = run_in(dir.path(), "teleop", &["scenarios", "show", "wall.toml"]).expect_code(0);
    assert_eq!(shown.stdout(), again.stdout());
    for (spec, out) in [("wall-contact", "a"), ("wall.toml", "b")] {
        run_in(
            dir.path(),
            "teleop",
            &[
                "sim",
                "--scenario",
                spec,
                "--duration",
                "1",
                "--out",
                out,
                "--quiet",
            ],
        )
        .expect_code(0);
    }
    let a = std::fs::read(dir.path().join("a/trace.csv")).expect("a");
    let b = std::fs::read(dir.path().join("b/trace.csv")).expect("b");
    assert!(a == b, "built-in and its TOML give different traces");
    let list = run_in(dir.path(), "teleop", &["scenarios"]).expect_code(0);
    for name in ["free-motion", "bounded-force", "wall-contact"] {
        assert!(list.stdout().contains(name));
    }
}

/// Bad input: exit code 2, a message naming the field, and no run directory.
#[test]
fn bad_input_exits_2_and_writes_nothing() {
    let dir = TempDir::new("sim-bad");
    std::fs::write(dir.path().join("syntax.toml"), "dof = [").expect("write");
    let cases: &[(&[&str], &str)] = &[
        (&["--sampling", "0"], "`sampling` = 0.0"),
        (&["--sampling", "0.1005"], "a whole multiple of dt"),
        (&["--slaves", "1"], "`--slaves` = 1"),
        (&["--duration", "-3"], "`duration` = -3.0"),
        (
            &["--protocol", "fifo"],
            "unknown protocol `fifo` (allowed: rr, tod)",
        ),
        (&["--scenario", "nope"], "neither a built-in scenario"),
        (
            &["--scenario", "syntax.toml"],
            "cannot read scenario syntax.toml",
        ),
    ];
    for (flags, expect) in cases {
        let mut args = vec!["sim", "--out", "out"];
        args.extend_from_slice(flags);
        let r = run_in(dir.path(), "teleop", &args).expect_code(2);
        assert!(
            r.stderr().contains(expect),
            "expected `{expect}`\n{}",
            r.describe()
        );
        assert!(!dir.path().join("out").exists(), "{}", r.describe());
    }
}

/// A MAD between two steps of dt (0.1005 s at dt = 1 ms: a delivery within it takes
/// effect at 0.101 s, past the bound) is refused at input by every command that
/// takes a scenario, with exit 2 naming the field, the value and what is allowed,
/// and nothing written; every built-in scenario's MAD is on its grid.
#[test]
fn a_mad_off_the_dt_grid_is_refused_by_every_command() {
    let dir = TempDir::new("sim-mad-grid");
    let shown = run_in(dir.path(), "teleop", &["scenarios", "show", "free-motion"]).expect_code(0);
    let text = shown.stdout();
    assert!(text.contains("mad = 0.1\n"), "{text}");
    std::fs::write(
        dir.path().join("off.toml"),
        text.replacen("mad = 0.1\n", "mad = 0.1005\n", 1),
    )
    .expect("write scenario");
    let expect = "invalid scenario: `mad` = 0.1005: a whole multiple of dt = 0.001 s (e.g. 0.1 s or 0.101 s)";
    let prefix = format!("mad-grid-{}", std::process::id());
    let cases: [(&str, Vec<&str>); 5] = [
        (
            "teleop",
            vec!["sim", "--scenario", "off.toml", "--out", "out"],
        ),
        ("teleop", vec!["certify", "check", "--scenario", "off.toml"]),
        (
            "teleop",
            vec![
                "sweep",
                "--scenario",
                "off.toml",
                "--vary",
                "kd=10:20:2",
                "--out",
                "out",
            ],
        ),
        (
            "teleop",
            vec!["compare", "--scenario", "off.toml", "--out", "out"],
        ),
        (
            "teleop-launch",
            vec![
                "run",
                "--scenario",
                "off.toml",
                "--prefix",
                &prefix,
                "--out",
                "out",
            ],
        ),
    ];
    for (bin, args) in &cases {
        let r = run_in(dir.path(), bin, args);
        assert_eq!(r.code(), 2, "{}", r.describe());
        assert!(r.stderr().contains(expect), "{}", r.describe());
        assert!(!dir.path().join("out").exists(), "{}", r.describe());
    }
    for name in ["free-motion", "bounded-force", "wall-contact"] {
        run_in(dir.path(), "teleop", &["scenarios", "show", name]).expect_code(0);
    }
}

/// `teleop certify check` with injected faults: the verdict stays the theorem's
/// (about the system without them), and each fault that a run will leave the
/// certificate by is named on stderr and in the JSON's
/// `faults_outside_certificate`; without faults the list is empty.
#[test]
fn certify_check_says_faults_leave_the_certificate() {
    let dir = TempDir::new("sim-certify-faults");
    let r = run_in(
        dir.path(),
        "teleop",
        &[
            "certify", "check", "--loss", "0.5", "--spike", "0.1:0.3", "--json",
        ],
    )
    .expect_code(0);
    let j: serde_json::Value = serde_json::from_str(&r.stdout()).expect("JSON");
    assert_eq!(j["certified"], true, "{j}");
    let kinds: Vec<&str> = j["faults_outside_certificate"]
        .as_array()
        .expect("faults_outside_certificate")
        .iter()
        .filter_map(|f| f["kind"].as_str())
        .collect();
    assert_eq!(kinds, ["lost-packet", "delay-past-mad"], "{j}");
    assert!(
        r.stderr().contains(
            "teleop certify check: note: faults.loss = 0.5: the certificate assumes a transmission at every sampling instant s_k"
        ) && r.stderr().contains("whose verdict above is for the same configuration without the fault"),
        "{}",
        r.describe()
    );
    // A spike within MAD breaks nothing.
    let r = run_in(
        dir.path(),
        "teleop",
        &["certify", "check", "--spike", "0.1:0.05", "--json"],
    )
    .expect_code(0);
    let j: serde_json::Value = serde_json::from_str(&r.stdout()).expect("JSON");
    assert_eq!(
        j["faults_outside_certificate"],
        serde_json::json!([]),
        "{j}"
    );
    assert!(!r.stderr().contains("note:"), "{}", r.describe());
}
