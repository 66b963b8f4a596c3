//! `scripts/bench-lockstep.sh`: the whole lockstep command timed, a benchmark whose
//! output and refusals are tested here (never its times).

use crate::faults::repo_root;
use std::path::Path;
use std::process::Command;
use teleop_tests::{Run, TempDir, assert_no_leftovers, is_empty_or_absent};

/// Runs the script with `args`, its scratch directory under `tmp`.
fn bench(tmp: &Path, args: &[&str]) -> Run {
    let script = repo_root().join("scripts/bench-lockstep.sh");
    let output = Command::new("bash")
        .arg(&script)
        .args(args)
        .env("TMPDIR", tmp)
        .output()
        .expect("run bench-lockstep.sh");
    Run {
        command: format!("{} {}", script.display(), args.join(" ")),
        output,
    }
}

/// Three timed runs of N = 2 print a row each with a positive wall time and a median
/// that is the middle one, with the real-time factor it implies; the runs used the
/// prefixes asked for and left no service behind, and the scratch directory (run
/// directories of ~1 MB here, ~460 MB by default) is gone.
#[test]
fn times_whole_runs_and_leaves_nothing() {
    let tmp = TempDir::new("bench-lockstep");
    let prefix = format!("t{}-bench-ls", std::process::id());
    let r = bench(
        tmp.path(),
        &[
            "--slaves",
            "2",
            "--duration",
            "0.3",
            "--runs",
            "3",
            "--prefix",
            &prefix,
        ],
    )
    .expect_code(0);
    let out = r.stdout();
    let walls: Vec<f64> = out
        .lines()
        .filter_map(|l| {
            let mut f = l.split_whitespace();
            let k: usize = f.next()?.parse().ok()?;
            let wall: f64 = f.next()?.parse().ok()?;
            (1..=3).contains(&k).then_some(wall)
        })
        .collect();
    assert_eq!(walls.len(), 3, "{}", r.describe());
    assert!(walls.iter().all(|w| *w > 0.0), "{}", r.describe());
    let mut sorted = walls.clone();
    sorted.sort_by(f64::total_cmp);
    let last = out.lines().last().unwrap_or("");
    let median = format!("median {:.3} s: ", sorted[1]);
    assert!(last.starts_with(&median), "{median}…\n{}", r.describe());
    let factor: f64 = last
        .trim_start_matches(&median)
        .trim_end_matches("× real time")
        .parse()
        .unwrap_or_else(|_| panic!("the real-time factor: {}", r.describe()));
    assert!(
        (factor - 0.3 / sorted[1]).abs() <= 0.051,
        "{factor} against 0.3 s / {} s\n{}",
        sorted[1],
        r.describe()
    );
    for tag in ["w", "1", "2", "3"] {
        assert_no_leftovers(&format!("{prefix}-{tag}"));
    }
    assert!(
        std::fs::read_dir(tmp.path())
            .expect("the test's TMPDIR")
            .next()
            .is_none(),
        "scratch left under {}",
        tmp.path().display()
    );
}

/// Every absurd flag exits 2 with one line naming the flag, the value and what is
/// allowed, before anything runs: no scratch directory is made.
#[test]
fn bad_flags_exit_2_naming_the_flag() {
    let tmp = TempDir::new("bench-lockstep-bad");
    let cases: &[(&[&str], &str)] = &[
        (
            &["--slaves", "1"],
            "--slaves `1`: a whole number from 2 to 64",
        ),
        (&["--slaves", "x"], "--slaves `x`"),
        (&["--duration", "0"], "--duration `0`: seconds, more than 0"),
        (&["--duration", "1e9"], "--duration `1e9`"),
        (&["--runs", "0"], "--runs `0`: a whole number from 1 to 100"),
        (&["--runs"], "--runs needs a value"),
        (&["--vs", "/nonexistent"], "--vs `/nonexistent`: a checkout"),
        (&["--prefix", "a b"], "--prefix `a b`"),
        (&["--bogus"], "unknown flag `--bogus` (allowed:"),
    ];
    for (args, says) in cases {
        let r = bench(tmp.path(), args).expect_code(2);
        assert!(r.stderr().contains(says), "{says}\n{}", r.describe());
        assert_eq!(r.stderr().lines().count(), 1, "{}", r.describe());
        assert!(r.stdout().is_empty(), "{}", r.describe());
    }
    assert!(is_empty_or_absent(tmp.path()));
}
