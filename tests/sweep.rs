//! `teleop sweep`: a grid of one or two varied parameters under each protocol.

use std::path::Path;
use teleop_tests::{TempDir, assert_each_refused, bin, run_in};

/// Runs the 2 × 3 sweep of K^d ∈ {20, 40} and h ∈ {0.1, 0.2, 0.3} on `threads`
/// workers into `dir/<name>` and returns sweep.csv.
fn sweep_2x3(dir: &Path, name: &str, threads: &str) -> String {
    let out = dir.join(name);
    let out_s = out.to_string_lossy().to_string();
    let args = [
        "sweep",
        "--vary",
        "kd=20:40:2",
        "--vary",
        "sampling=0.1:0.3:3",
        "--duration",
        "6",
        "--threads",
        threads,
        "--out",
        &out_s,
        "--quiet",
    ];
    run_in(dir, "teleop", &args).expect_code(0);
    for f in ["sweep.json", "sweep.svg", "sweep.png"] {
        assert!(out.join(f).is_file(), "{name}: {f} missing");
    }
    std::fs::read_to_string(out.join("sweep.csv")).expect("sweep.csv")
}

/// A 2 × 3 sweep under both protocols writes one row per point and protocol, in grid
/// order (first --vary outer), with clean parameter values; K^d = 40 diverges at
/// every h (the held damping torque overshoots, as `scenarios::kd_40_diverges…`)
/// and K^d = 20 does not; the file is byte-identical on 1 and 2 threads; and the
/// `certified` column is what `teleop certify check` says of the same point.
#[test]
fn sweep_writes_every_point_deterministically_and_certifies_it() {
    bin("teleop-certify");
    let dir = TempDir::new("sweep-2x3");
    let one = sweep_2x3(dir.path(), "one", "1");
    let two = sweep_2x3(dir.path(), "two", "2");
    assert_eq!(one, two, "sweep.csv differs between 1 and 2 threads");
    let mut lines = one.lines();
    assert_eq!(
        lines.next(),
        Some("kd,sampling,protocol,cost,settling_time,diverged,certified")
    );
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    let expected_keys: Vec<(&str, &str, &str)> = ["20", "40"]
        .iter()
        .flat_map(|kd| {
            ["0.1", "0.2", "0.3"]
                .iter()
                .flat_map(move |h| ["rr", "tod"].map(|p| (*kd, *h, p)))
        })
        .collect();
    let keys: Vec<(&str, &str, &str)> = rows.iter().map(|r| (r[0], r[1], r[2])).collect();
    assert_eq!(keys, expected_keys);
    for r in &rows {
        assert_eq!(r.len(), 7, "{r:?}");
        let cost: f64 = r[3].parse().expect("cost is a number");
        assert!(cost.is_finite(), "{r:?}");
        let diverged = r[5] == "true";
        assert_eq!(diverged, r[0] == "40", "{r:?}");
        if !diverged {
            assert!(r[4].parse::<f64>().is_ok_and(f64::is_finite), "{r:?}");
        }
        assert!(r[6] == "true" || r[6] == "false", "{r:?}");
    }
    // K^d = 20 is the scenario's own: `teleop certify check` takes the point's h and
    // protocol as flags.
    for r in rows.iter().filter(|r| r[0] == "20") {
        let check = run_in(
            dir.path(),
            "teleop",
            &["certify", "check", "--sampling", r[1], "--protocol", r[2]],
        );
        assert!(matches!(check.code(), 0 | 1), "{}", check.describe());
        assert_eq!(
            r[6] == "true",
            check.code() == 0,
            "{r:?}: {}",
            check.describe()
        );
    }
    // K^d = 40 fails the sampled inner-loop check at dt = 1 ms.
    assert!(
        rows.iter()
            .filter(|r| r[0] == "40")
            .all(|r| r[6] == "false")
    );
}

/// Bad --vary, --protocols and scenario flags exit 2 naming the flag, the value and
/// what is allowed, and neither run nor write anything.
#[test]
fn sweep_bad_flags_exit_2_and_write_nothing() {
    let dir = TempDir::new("sweep-bad");
    let out = dir.path().join("sw");
    let cases: &[(&[&str], &str)] = &[
        (
            &["--vary", "foo=1:2:3"][..],
            "--vary `foo=1:2:3`: unknown parameter `foo` (allowed: sampling, mad, slaves, kp, kd, loss, delay.value",
        ),
        (
            &["--vary", "kd=5:1:3"][..],
            "--vary `kd=5:1:3`: FROM 5 > TO 1",
        ),
        (
            &["--vary", "kd=1:5:0"][..],
            "COUNT 0 is not allowed: a whole number from 1 to 100",
        ),
        (&["--vary", "kd=1:5:101"][..], "COUNT 101 is not allowed"),
        (&["--vary", "kd=1:5"][..], "not PARAM=FROM:TO:COUNT"),
        (
            &["--vary", "kd=x:5:2"][..],
            "FROM `x` is not a finite number",
        ),
        (
            &[
                "--vary",
                "kd=1:2:2",
                "--vary",
                "kp=1:2:2",
                "--vary",
                "mad=0.1:0.2:2",
            ][..],
            "--vary given 3 times: at most 2",
        ),
        (
            &["--vary", "kd=1:2:2", "--vary", "kd=3:4:2"][..],
            "--vary kd given twice",
        ),
        (
            &["--vary", "kd=1:2:2", "--protocols", "rr,xx"][..],
            "unknown protocol `xx` (allowed: rr, tod)",
        ),
        (&["--vary", "slaves=1:3:3"][..], "at least 2 slaves"),
        (
            &["--vary", "slaves=2:5:3"][..],
            "not a whole number of slaves",
        ),
        (
            &["--vary", "kd=1:2:2", "--slaves", "1"][..],
            "`--slaves` = 1: at least 2 slaves",
        ),
        (
            &["--vary", "mad=0:0.1:3"][..],
            "--vary at mad = 0: invalid scenario: `delay`",
        ),
        (
            &["--vary", "mad=0.1:0.1005:2"][..],
            "--vary at mad = 0.1005: invalid scenario: `mad` = 0.1005: a whole multiple of dt = 0.001 s",
        ),
        (
            &["--vary", "delay.lo=0:0.1:2"][..],
            "delay model is `paper`, which has parameters delay.offset, delay.amplitude",
        ),
        (
            &["--vary", "kd=1:2:2", "--protocol", "rr"][..],
            "--protocol rr: sweep runs every protocol",
        ),
    ];
    assert_each_refused(dir.path(), "sweep", &out, cases);
}
