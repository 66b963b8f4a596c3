//! Provenance: every summary.json says what produced it (transport, clock, each
//! process's real-time set-up, the certification verdict, the build), report.md
//! shows it, and `teleop sim` and `teleop report` warn on an uncertified
//! configuration as `scripts/run.sh --uncertified` does.

use crate::faults::{finish, repo_root, run_sh};
use std::path::Path;
use std::time::Duration;
use teleop_tests::{TempDir, assert_no_leftovers, read_json, run_in};

/// What `git describe` says of the workspace, or `unknown` without git: what the
/// summary's `commit` must be.
fn described_commit() -> String {
    std::process::Command::new("git")
        .arg("-C")
        .arg(repo_root())
        .args(["describe", "--always", "--dirty", "--abbrev=12"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
        .unwrap_or_else(|| "unknown".into())
}

/// The `provenance` object of `dir`'s summary.json.
fn provenance(dir: &Path) -> serde_json::Value {
    let s = read_json(&dir.join("summary.json"));
    let p = s["provenance"].clone();
    assert!(p.is_object(), "no provenance in {}: {s}", dir.display());
    p
}

/// A simulation of the default scenario is certified, names the simulator as its
/// transport and clock, has no real-time set-up, and the build's commit; the
/// paper's h = 1.14 s case is simulated with a warning on stderr, `not-certified`
/// in summary.json, and a warning in report.md and from `teleop report`.
#[test]
fn sim_records_its_provenance_and_warns_when_not_certified() {
    let tmp = TempDir::new("prov-sim");
    let ok = tmp.path().join("ok");
    let r = run_in(
        tmp.path(),
        "teleop",
        &[
            "sim",
            "--quiet",
            "--duration",
            "2",
            "--out",
            ok.to_str().unwrap_or(""),
        ],
    )
    .expect_code(0);
    assert!(!r.stderr().contains("WARNING"), "{}", r.describe());
    let p = provenance(&ok);
    assert_eq!(p["transport"], "simulator");
    assert_eq!(p["clock"], "simulator");
    assert_eq!(p["rt"], serde_json::json!({}));
    assert_eq!(p["certification"], "certified");
    assert_eq!(p["commit"], described_commit().as_str());

    let bad = tmp.path().join("bad");
    let r = run_in(
        tmp.path(),
        "teleop",
        &[
            "sim",
            "--quiet",
            "--sampling",
            "1.14",
            "--duration",
            "3",
            "--out",
            bad.to_str().unwrap_or(""),
        ],
    )
    .expect_code(0);
    assert!(
        r.stderr()
            .contains("teleop sim: WARNING: running an uncertified configuration"),
        "{}",
        r.describe()
    );
    assert_eq!(provenance(&bad)["certification"], "not-certified");
    let r = run_in(
        tmp.path(),
        "teleop",
        &["report", bad.to_str().unwrap_or("")],
    )
    .expect_code(0);
    assert!(
        r.stderr().contains("WARNING") && r.stderr().contains("not-certified"),
        "{}",
        r.describe()
    );
    let md = std::fs::read_to_string(bad.join("report.md")).unwrap_or_default();
    assert!(md.contains("**Warning:**"), "{md}");
    assert!(md.contains("| certification | **not certified**"), "{md}");
}

/// A lockstep run over UDP records `udp` and `lockstep` from its processes' stats
/// and each process's real-time set-up under its stem; forced with --uncertified,
/// its verdict is `forced`, and report.md says so and names the transport.
#[test]
fn a_testbed_run_records_transport_clock_rt_and_a_forced_verdict() {
    let tmp = TempDir::new("prov-run");
    let prefix = format!("t{}-prov", std::process::id());
    let (child, out) = run_sh(
        tmp.path(),
        &prefix,
        &[
            "--clock",
            "lockstep",
            "--transport",
            "udp",
            "--duration",
            "3",
            "--sampling",
            "1.14",
            "--uncertified",
        ],
    );
    let r = finish(child, Duration::from_secs(120));
    assert_no_leftovers(&prefix);
    assert_eq!(r.code(), 0, "{}", r.describe());
    let p = provenance(&out);
    assert_eq!(p["transport"], "udp", "{p}");
    assert_eq!(p["clock"], "lockstep", "{p}");
    assert_eq!(p["certification"], "forced", "{p}");
    assert_eq!(p["commit"], described_commit().as_str());
    for stem in ["master", "slave1", "slave2", "slave3", "scheduler"] {
        assert_eq!(p["rt"][stem]["profile"], "none", "{stem}: {p}");
        assert!(p["rt"][stem]["policy"].is_string(), "{stem}: {p}");
    }
    let r = run_in(
        tmp.path(),
        "teleop",
        &["report", out.to_str().unwrap_or("")],
    )
    .expect_code(0);
    assert!(r.stderr().contains("forced"), "{}", r.describe());
    let md = std::fs::read_to_string(out.join("report.md")).unwrap_or_default();
    assert!(md.contains("| transport | udp |"), "{md}");
    assert!(md.contains("| clock | lockstep |"), "{md}");
    assert!(md.contains("run anyway (`--uncertified`)"), "{md}");
}
