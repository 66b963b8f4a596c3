//! Provenance: every summary.json says what produced it (transport, clock, each
//! process's real-time set-up, the certification verdict, the build), report.md
//! shows it, and `teleop sim` and `teleop report` warn on an uncertified
//! configuration as `scripts/run.sh --uncertified` does.

use crate::faults::{finish, repo_root, run_sh};
use std::path::Path;
use std::process::Command;
use std::time::Duration;
use teleop_tests::{TempDir, assert_no_leftovers, bin, read_json, run_in};

/// What `git describe` says of the workspace now, or `unknown` without git: what
/// the commit baked into the binaries must be, since they were built from this tree
/// (`teleop-build-info`). A binary left from another state of the tree fails the
/// comparison, as it should: build the workspace first (`scripts/test.sh` does).
fn described_commit() -> String {
    std::process::Command::new("git")
        .arg("-C")
        .arg(repo_root())
        .args(["describe", "--always", "--dirty", "--abbrev=12"])
        // No index write-back: it would make the next build rerun the commit's
        // build script.
        .env("GIT_OPTIONAL_LOCKS", "0")
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
        .unwrap_or_else(|| "unknown".into())
}

/// Why a baked commit may differ from the tree's.
const STALE: &str = "the binary's baked commit is not the tree's `git describe`: was it built from another state of the tree? (`cargo build --release` first)";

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
    assert_eq!(p["commit"], described_commit().as_str(), "{STALE}");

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
    assert_eq!(p["commit"], described_commit().as_str(), "{STALE}");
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

/// `--version` of `teleop` and of `teleop-certify` names the version, the commit
/// baked in at build time and whether the tree was clean, and they agree with `git
/// describe` of the tree the test was built from.
#[test]
fn version_names_the_baked_commit_and_dirty_flag() {
    let described = described_commit();
    let tmp = TempDir::new("prov-version");
    let version = env!("CARGO_PKG_VERSION");
    for (name, program) in [("teleop", "teleop"), ("teleop-certify", "teleop certify")] {
        let r = run_in(tmp.path(), name, &["--version"]).expect_code(0);
        let line = r.stdout().trim().to_string();
        let expected = match described.as_str() {
            "unknown" => format!("{program} {version} (commit unknown: not built from a git tree)"),
            d => match d.strip_suffix("-dirty") {
                Some(id) => format!(
                    "{program} {version} (commit {id}, dirty tree: built with uncommitted changes)"
                ),
                None => format!("{program} {version} (commit {d}, clean tree)"),
            },
        };
        assert_eq!(line, expected, "{STALE}\n{}", r.describe());
    }
}

/// No git at run time: with only a fake `git` on PATH, one that records any call,
/// `teleop sim` still names the commit it was built from and is certified (its
/// `teleop-certify` runs too), `--version` says the same, and the fake was never
/// called.
#[test]
fn the_binaries_never_run_git() {
    let tmp = TempDir::new("prov-no-git");
    let fake = tmp.path().join("fake-bin");
    std::fs::create_dir_all(&fake).expect("create fake bin");
    let called = tmp.path().join("git-was-called");
    let git = fake.join("git");
    std::fs::write(
        &git,
        format!("#!/bin/sh\necho \"$*\" >> '{}'\nexit 1\n", called.display()),
    )
    .expect("write the fake git");
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&git, std::fs::Permissions::from_mode(0o755))
            .expect("make it executable");
    }
    let out = tmp.path().join("run");
    let run = |args: &[&str]| {
        let o = Command::new(bin("teleop"))
            .args(args)
            .current_dir(tmp.path())
            .env("PATH", &fake)
            // A cache of its own: the verdict is asked of teleop-certify here.
            .env("XDG_CACHE_HOME", tmp.path().join("cache"))
            .output()
            .expect("run teleop");
        assert_eq!(
            o.status.code(),
            Some(0),
            "{args:?}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        String::from_utf8_lossy(&o.stdout).into_owned()
    };
    run(&[
        "sim",
        "--quiet",
        "--duration",
        "1",
        "--out",
        out.to_str().unwrap_or(""),
    ]);
    let version = run(&["--version"]);
    let p = provenance(&out);
    assert_eq!(p["commit"], described_commit().as_str(), "{p}: {STALE}");
    assert_eq!(p["certification"], "certified", "{p}");
    let id = described_commit().trim_end_matches("-dirty").to_string();
    assert!(version.contains(&format!("commit {id}")), "{version}");
    assert!(
        !called.exists(),
        "git was run: {}",
        std::fs::read_to_string(&called).unwrap_or_default()
    );
}
