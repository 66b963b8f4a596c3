//! `teleop compare`: one scenario under RR and TOD, as a user runs it.

use teleop_tests::{TempDir, assert_each_refused, bin, is_empty_or_absent, read_json, run_in};

/// The files every comparison writes beside the two run directories.
const FILES: [&str; 8] = [
    "compare.md",
    "compare.json",
    "positions.svg",
    "positions.png",
    "errors.svg",
    "errors.png",
    "compare.svg",
    "compare.png",
];

/// compare.json holds both protocols with finite numbers, and each equals what
/// `teleop sim` alone gives for that protocol (`summary.json`'s cost, settling time
/// and max error over the last second, bit for bit); compare.md and the figures are
/// written, and compare.md's table names both runs' costs.
#[test]
fn compare_equals_sim_for_each_protocol() {
    bin("teleop-certify");
    let dir = TempDir::new("compare-equals-sim");
    let out = dir.path().join("cmp");
    let out_s = out.to_string_lossy().to_string();
    run_in(
        dir.path(),
        "teleop",
        &["compare", "--duration", "4", "--out", &out_s, "--quiet"],
    )
    .expect_code(0);
    for f in FILES {
        let len = std::fs::metadata(out.join(f)).map_or(0, |m| m.len());
        assert!(len > 0, "{f} missing or empty");
    }
    let cmp = read_json(&out.join("compare.json"));
    let runs = cmp["runs"].as_array().expect("runs is an array");
    let protocols: Vec<&str> = runs.iter().filter_map(|r| r["protocol"].as_str()).collect();
    assert_eq!(protocols, ["rr", "tod"]);
    let md = std::fs::read_to_string(out.join("compare.md")).expect("compare.md");
    for row in [
        "| metric | RR | TOD |",
        "| cost (rad²·s) |",
        "| settling time |",
    ] {
        assert!(md.contains(row), "compare.md lacks `{row}`:\n{md}");
    }
    for r in runs {
        let p = r["protocol"].as_str().expect("protocol");
        let cost = r["cost"].as_f64().expect("cost is a number");
        assert!(cost.is_finite() && cost > 0.0, "{p}: cost {cost}");
        assert_eq!(
            r["certified"], true,
            "{p}: the default scenario is certified"
        );
        let sim = dir.path().join(format!("sim-{p}"));
        let sim_s = sim.to_string_lossy().to_string();
        run_in(
            dir.path(),
            "teleop",
            &[
                "sim",
                "--protocol",
                p,
                "--duration",
                "4",
                "--out",
                &sim_s,
                "--quiet",
            ],
        )
        .expect_code(0);
        let summary = read_json(&sim.join("summary.json"));
        for key in ["cost", "settling_time", "max_error_last_second", "diverged"] {
            assert_eq!(r[key], summary[key], "{p}: {key}");
        }
        let errors = r["max_error_last_second"].as_array().expect("array");
        assert_eq!(errors.len(), 3, "{p}: one per slave");
        assert!(
            errors
                .iter()
                .all(|e| e.as_f64().is_some_and(f64::is_finite))
        );
        assert!(r["settling_time"].as_f64().is_some_and(f64::is_finite));
        // The run directory is `teleop sim`'s.
        assert!(out.join(p).join("trace.csv").is_file(), "{p}/trace.csv");
    }
}

/// The paper's own h = 1.14 s is certified under neither protocol: compare refuses it
/// (exit 1, naming --uncertified, nothing written) as scripts/run.sh does; with
/// --uncertified it warns, runs it and marks both runs uncertified.
#[test]
fn compare_refuses_an_uncertified_configuration_unless_told() {
    bin("teleop-certify");
    let dir = TempDir::new("compare-uncertified");
    let out = dir.path().join("cmp");
    let out_s = out.to_string_lossy().to_string();
    let args = [
        "compare",
        "--sampling",
        "1.14",
        "--duration",
        "3",
        "--out",
        &out_s,
    ];
    let refused = run_in(dir.path(), "teleop", &args).expect_code(1);
    assert!(
        refused.stderr().contains("pass --uncertified"),
        "{}",
        refused.describe()
    );
    assert!(
        is_empty_or_absent(&out),
        "a refused comparison wrote {}",
        out.display()
    );
    let mut told = args.to_vec();
    told.push("--uncertified");
    let ran = run_in(dir.path(), "teleop", &told).expect_code(0);
    assert!(ran.stderr().contains("WARNING"), "{}", ran.describe());
    let cmp = read_json(&out.join("compare.json"));
    for r in cmp["runs"].as_array().expect("runs") {
        assert_eq!(r["certified"], false, "{r}");
    }
}

/// Bad flags exit 2 with a message naming the flag, the value and what is allowed,
/// and write nothing.
#[test]
fn compare_bad_flags_exit_2_and_write_nothing() {
    let dir = TempDir::new("compare-bad");
    let out = dir.path().join("cmp");
    let cases: &[(&[&str], &str)] = &[
        (
            &["--protocols", "rr"][..],
            "--protocols `rr`: give at least 2",
        ),
        (&["--protocols", "rr,rr"][..], "`rr` is given twice"),
        (
            &["--protocols", "rr,udp"][..],
            "unknown protocol `udp` (allowed: rr, tod)",
        ),
        (
            &["--protocol", "tod"][..],
            "--protocol tod: compare runs every protocol",
        ),
        (&["--slaves", "1"][..], "`--slaves` = 1: at least 2 slaves"),
        (&["--sampling", "0.0005"][..], "`sampling` = 0.0005"),
    ];
    assert_each_refused(dir.path(), "compare", &out, cases);
}
