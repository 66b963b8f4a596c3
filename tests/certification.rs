//! How `teleop` gets its certificates (`teleop/src/certificate.rs`): a verdict is
//! cached, so a `teleop sim` of a scenario already certified starts no process; a
//! sweep or a compare starts one `teleop-certify` for all its points; and a check
//! that fails says so, with the build hint only for a missing binary.
//!
//! Each test runs a hard link of `teleop` in a directory of its own, beside a
//! `teleop-certify` that is a script: one that logs each start and runs the real
//! binary, or one that fails. The cache is the test's own (`XDG_CACHE_HOME`).

use std::path::{Path, PathBuf};
use std::process::Command;
use teleop_tests::{Run, TempDir, bin, read_json};

/// `dir/bin/teleop` (a hard link of the built binary, so that it looks for its
/// `teleop-certify` in `dir/bin`) and, when `certify` is given, that script as its
/// `teleop-certify`. Returns the `teleop` path.
fn teleop_beside(dir: &Path, certify: Option<&str>) -> PathBuf {
    let bin_dir = dir.join("bin");
    std::fs::create_dir_all(&bin_dir).expect("create bin dir");
    let teleop = bin_dir.join("teleop");
    if std::fs::hard_link(bin("teleop"), &teleop).is_err() {
        std::fs::copy(bin("teleop"), &teleop).expect("copy teleop");
    }
    if let Some(script) = certify {
        use std::os::unix::fs::PermissionsExt;
        let path = bin_dir.join("teleop-certify");
        std::fs::write(&path, script).expect("write the teleop-certify script");
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o755))
            .expect("make it executable");
    }
    teleop
}

/// A `teleop-certify` that appends its arguments to `log` at each start, then runs
/// the real one.
fn logging_certify(log: &Path) -> String {
    format!(
        "#!/bin/sh\necho \"$*\" >> '{}'\nexec '{}' \"$@\"\n",
        log.display(),
        bin("teleop-certify").display()
    )
}

/// How many times the logging `teleop-certify` was started, and with what.
fn starts(log: &Path) -> Vec<String> {
    std::fs::read_to_string(log)
        .unwrap_or_default()
        .lines()
        .map(str::to_string)
        .collect()
}

/// Runs `teleop` with `args` in `cwd`, its cache in `cache`.
fn run(teleop: &Path, cwd: &Path, cache: &Path, args: &[&str]) -> Run {
    let output = Command::new(teleop)
        .args(args)
        .current_dir(cwd)
        .env("XDG_CACHE_HOME", cache)
        .env("IOX2_LOG_LEVEL", "Warn")
        .output()
        .unwrap_or_else(|e| panic!("cannot start {}: {e}", teleop.display()));
    Run {
        command: format!("{} {}", teleop.display(), args.join(" ")),
        output,
    }
}

/// The cache's files.
fn entries(cache: &Path) -> Vec<PathBuf> {
    std::fs::read_dir(cache.join("teleop").join("certify"))
        .map(|d| d.filter_map(|e| e.ok()).map(|e| e.path()).collect())
        .unwrap_or_default()
}

fn certification(out: &Path) -> String {
    read_json(&out.join("summary.json"))["provenance"]["certification"]
        .as_str()
        .unwrap_or("")
        .to_string()
}

/// The first `teleop sim` of a scenario starts one `teleop-certify check --batch`
/// and keeps its verdict in the cache; the same simulation again starts none and
/// records the same verdict; a corrupt entry is ignored, recomputed (one more
/// start) and replaced; another scenario is a miss of its own; a cache that cannot
/// be created means a check each time, and the runs still succeed.
#[test]
fn sim_certifies_once_then_from_the_cache() {
    let tmp = TempDir::new("certify-cache-sim");
    let log = tmp.path().join("starts.log");
    let teleop = teleop_beside(tmp.path(), Some(&logging_certify(&log)));
    let cache = tmp.path().join("cache");
    let sim = |out: &str, extra: &[&str]| {
        let out = tmp.path().join(out);
        let mut args = vec!["sim", "--quiet", "--duration", "1", "--out"];
        let out_s = out.to_string_lossy().to_string();
        args.push(&out_s);
        args.extend_from_slice(extra);
        let r = run(&teleop, tmp.path(), &cache, &args).expect_code(0);
        assert!(!r.stderr().contains("cannot certify"), "{}", r.describe());
        certification(&out)
    };
    assert_eq!(sim("a", &[]), "certified");
    assert_eq!(starts(&log), ["check --batch"]);
    let files = entries(&cache);
    assert_eq!(files.len(), 1, "{files:?}");
    assert_eq!(sim("b", &[]), "certified");
    assert_eq!(starts(&log).len(), 1, "a cached verdict started a process");

    std::fs::write(&files[0], "{\"key\": \"truncat").expect("corrupt the entry");
    assert_eq!(sim("c", &[]), "certified");
    assert_eq!(starts(&log).len(), 2, "a corrupt entry was not recomputed");
    let entry = read_json(&files[0]);
    assert_eq!(entry["certified"], true, "{entry}");

    assert_eq!(sim("d", &["--sampling", "1.14"]), "not-certified");
    assert_eq!(starts(&log).len(), 3);
    assert_eq!(sim("e", &["--sampling", "1.14"]), "not-certified");
    assert_eq!(starts(&log).len(), 3);
    assert_eq!(entries(&cache).len(), 2);

    // XDG_CACHE_HOME under a regular file: no cache can be made.
    let file = tmp.path().join("a-file");
    std::fs::write(&file, "").expect("write");
    for k in 0..2 {
        let out = tmp.path().join(format!("nocache{k}"));
        let out_s = out.to_string_lossy().to_string();
        run(
            &teleop,
            tmp.path(),
            &file,
            &["sim", "--quiet", "--duration", "1", "--out", &out_s],
        )
        .expect_code(0);
        assert_eq!(certification(&out), "certified");
    }
    assert_eq!(starts(&log).len(), 5);
}

/// A sweep of 2 × 3 points under two protocols (12 checks) starts one
/// `teleop-certify`, and none when it runs again (every verdict cached), with the
/// same sweep.csv; `teleop compare` certifies its two protocols with one process.
#[test]
fn a_sweep_and_a_compare_start_one_certify_process() {
    let tmp = TempDir::new("certify-cache-sweep");
    let log = tmp.path().join("starts.log");
    let teleop = teleop_beside(tmp.path(), Some(&logging_certify(&log)));
    let cache = tmp.path().join("cache");
    let sweep = |name: &str| {
        let out = tmp.path().join(name);
        let out_s = out.to_string_lossy().to_string();
        let args = [
            "sweep",
            "--vary",
            "kd=20:40:2",
            "--vary",
            "sampling=0.1:0.3:3",
            "--duration",
            "2",
            "--out",
            &out_s,
            "--quiet",
        ];
        run(&teleop, tmp.path(), &cache, &args).expect_code(0);
        std::fs::read_to_string(out.join("sweep.csv")).expect("sweep.csv")
    };
    let first = sweep("one");
    assert_eq!(first.lines().count(), 13, "{first}");
    assert_eq!(starts(&log), ["check --batch"]);
    assert_eq!(entries(&cache).len(), 12);
    // Both verdicts occur: K^d = 40 is refused (its inner loop), K^d = 20 at h = 0.1 s
    // is certified.
    assert!(
        first.contains(",true\n") && first.contains(",false\n"),
        "{first}"
    );
    let again = sweep("two");
    assert_eq!(again, first);
    assert_eq!(
        starts(&log).len(),
        1,
        "a cached sweep started teleop-certify"
    );

    let cmp_cache = tmp.path().join("cache-compare");
    let out = tmp.path().join("cmp");
    let out_s = out.to_string_lossy().to_string();
    run(
        &teleop,
        tmp.path(),
        &cmp_cache,
        &["compare", "--duration", "2", "--out", &out_s, "--quiet"],
    )
    .expect_code(0);
    assert_eq!(starts(&log).len(), 2, "compare: {:?}", starts(&log));
    assert_eq!(entries(&cmp_cache).len(), 2);
}

/// A `teleop-certify` that fails is named with its exit code and its last line on
/// stderr, and nothing tells the user to build it: `teleop sim` records the verdict
/// `unknown` and says why, `teleop sweep` fails (exit 1). One that answers nonsense
/// is named too. A missing `teleop-certify` is the one case that says how to build
/// it.
#[test]
fn a_failed_check_says_so_and_a_missing_binary_says_build_it() {
    let tmp = TempDir::new("certify-fails");
    let cache = tmp.path().join("cache");
    let cases = [
        (
            "fails",
            Some("#!/bin/sh\necho 'teleop: the LMI solver library is missing' >&2\nexit 3\n"),
            "ended before answering (exit 3): teleop: the LMI solver library is missing",
        ),
        (
            "nonsense",
            Some("#!/bin/sh\nread line\necho 'no JSON here'\n"),
            "its answer does not parse",
        ),
        (
            "missing",
            None,
            "(build it with `cargo build --release -p teleop-certify`)",
        ),
    ];
    for (name, script, says) in cases {
        let dir = tmp.path().join(name);
        let teleop = teleop_beside(&dir, script);
        let out = dir.join("run");
        let out_s = out.to_string_lossy().to_string();
        let r = run(
            &teleop,
            &dir,
            &cache,
            &["sim", "--quiet", "--duration", "1", "--out", &out_s],
        )
        .expect_code(0);
        let err = r.stderr();
        assert!(
            err.contains("teleop sim: cannot certify scenario `free-motion`: "),
            "{name}: {}",
            r.describe()
        );
        assert!(err.contains(says), "{name}: {}", r.describe());
        assert_eq!(
            err.contains("cargo build"),
            script.is_none(),
            "{name}: {err}"
        );
        assert!(
            err.contains("WARNING: the configuration's certification is unknown"),
            "{name}: {err}"
        );
        assert_eq!(certification(&out), "unknown", "{name}");

        let sweep_out = dir.join("sweep");
        let sweep_s = sweep_out.to_string_lossy().to_string();
        let r = run(
            &teleop,
            &dir,
            &cache,
            &[
                "sweep",
                "--vary",
                "kd=20:30:2",
                "--duration",
                "1",
                "--out",
                &sweep_s,
                "--quiet",
            ],
        )
        .expect_code(1);
        assert!(r.stderr().contains(says), "{name}: {}", r.describe());
        assert_eq!(
            r.stderr().contains("cargo build"),
            script.is_none(),
            "{name}: {}",
            r.describe()
        );
    }
    assert!(entries(&cache).is_empty(), "a failure was cached");
}
