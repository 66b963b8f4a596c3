//! Writers that cannot destroy (issue #23's C1, C2, H1): an `--out` that is a device,
//! a FIFO or a link, the run being read, or another run's directory is refused with
//! exit 2 before anything is written, and a scenario's name never leaves `runs/`.

use std::ffi::CString;
use std::os::unix::ffi::OsStrExt;
use std::os::unix::fs::FileTypeExt;
use std::path::Path;
use teleop_tests::{TempDir, run_in};

fn c_path(p: &Path) -> CString {
    CString::new(p.as_os_str().as_bytes()).expect("no NUL in a temporary path")
}

/// A simulated run in `dir/name`, 1 s long.
fn sim_run(dir: &Path, name: &str) {
    run_in(
        dir,
        "teleop",
        &["sim", "--duration", "1", "--out", name, "--quiet"],
    )
    .expect_code(0);
}

/// `teleop export mcap --out` a FIFO, a link or (as root) a character device made
/// in the test's own directory: exit 2 naming it, and each is left as it was (the
/// device a device, the FIFO a FIFO, the link's target untouched); no hang.
#[test]
fn export_never_replaces_what_is_not_a_regular_file() {
    let tmp = TempDir::new("out-export");
    let dir = tmp.path();
    sim_run(dir, "run");
    let fifo = dir.join("fifo");
    // SAFETY: a valid NUL-terminated path; mkfifo only creates a node there.
    assert_eq!(unsafe { libc::mkfifo(c_path(&fifo).as_ptr(), 0o600) }, 0);
    let target = dir.join("target.mcap");
    std::fs::write(&target, "keep").expect("write");
    let link = dir.join("link.mcap");
    std::os::unix::fs::symlink(&target, &link).expect("symlink");
    let mut cases = vec![
        (fifo.clone(), "not a regular file"),
        (link, "symbolic link"),
    ];
    let device = dir.join("full");
    // SAFETY: as above; a character device 1:7 (what /dev/full is) in our own
    // directory, never a system device. Only root may make one.
    let made = unsafe {
        libc::mknod(
            c_path(&device).as_ptr(),
            libc::S_IFCHR | 0o600,
            libc::makedev(1, 7),
        )
    } == 0;
    if made {
        cases.push((device.clone(), "not a regular file"));
    } else {
        teleop_cli::say!("outputs: not root, the device-node case is skipped");
    }
    for (out, why) in &cases {
        let out_s = out.to_string_lossy().to_string();
        let r = run_in(dir, "teleop", &["export", "mcap", "run", "--out", &out_s]);
        assert_eq!(r.code(), 2, "{}", r.describe());
        assert!(
            r.stderr().contains(&format!("--out {out_s}")) && r.stderr().contains(why),
            "{}",
            r.describe()
        );
    }
    let kind = |p: &Path| {
        std::fs::symlink_metadata(p)
            .expect("still there")
            .file_type()
    };
    assert!(kind(&fifo).is_fifo());
    if made {
        assert!(kind(&device).is_char_device());
    }
    assert_eq!(std::fs::read_to_string(&target).expect("read"), "keep");
    // A regular file is still replaced, as before.
    let file = dir.join("run.mcap");
    std::fs::write(&file, "old").expect("write");
    run_in(
        dir,
        "teleop",
        &["export", "mcap", "run", "--out", "run.mcap"],
    )
    .expect_code(0);
    assert!(std::fs::metadata(&file).expect("written").len() > 3);
}

/// `teleop sim --out`, `sim --timing RUN --out RUN` and `replay RUN --out RUN` over a
/// run: exit 2 naming `--out`, and the run's files are as they were. A directory
/// holding a testbed run's files is another run; a simulation's own earlier output
/// is rewritten as before.
#[test]
fn a_run_is_never_written_over() {
    let tmp = TempDir::new("out-run");
    let dir = tmp.path();
    sim_run(dir, "sim");
    let before = std::fs::read(dir.join("sim/grants.csv")).expect("grants");
    for args in [
        &["sim", "--timing", "sim", "--out", "sim"][..],
        &["replay", "sim", "--protocol", "tod", "--out", "sim"][..],
    ] {
        let r = run_in(dir, "teleop", args);
        assert_eq!(r.code(), 2, "{}", r.describe());
        assert!(
            r.stderr().contains("is the run being read"),
            "{}",
            r.describe()
        );
    }
    assert_eq!(
        std::fs::read(dir.join("sim/grants.csv")).expect("grants"),
        before
    );
    // A testbed run's directory (its stats and per-process traces).
    let run = dir.join("testbed");
    std::fs::create_dir_all(&run).expect("dir");
    std::fs::write(run.join("grants.csv"), "original").expect("write");
    std::fs::write(run.join("slave1.stats.json"), "{}").expect("write");
    let r = run_in(
        dir,
        "teleop",
        &["sim", "--duration", "1", "--out", "testbed"],
    );
    assert_eq!(r.code(), 2, "{}", r.describe());
    assert!(
        r.stderr().contains("holds another run (slave1.stats.json)"),
        "{}",
        r.describe()
    );
    assert_eq!(
        std::fs::read_to_string(run.join("grants.csv")).expect("read"),
        "original"
    );
    // A link to a directory is not written through.
    std::os::unix::fs::symlink(dir.join("sim"), dir.join("via-link")).expect("symlink");
    let r = run_in(
        dir,
        "teleop",
        &["sim", "--duration", "1", "--out", "via-link"],
    );
    assert_eq!(r.code(), 2, "{}", r.describe());
    assert_eq!(
        std::fs::read(dir.join("sim/grants.csv")).expect("grants"),
        before
    );
    // The simulation's own earlier output is rewritten.
    run_in(
        dir,
        "teleop",
        &["sim", "--duration", "2", "--out", "sim", "--quiet"],
    )
    .expect_code(0);
    assert_ne!(
        std::fs::read(dir.join("sim/grants.csv")).expect("grants"),
        before
    );
}

/// A scenario named `../../escaped` writes `runs/sim-.._.._escaped-rr`: the name is one
/// path component, and nothing appears outside `runs/`.
#[test]
fn a_scenario_name_stays_in_runs() {
    let tmp = TempDir::new("out-name");
    let dir = tmp.path();
    let work = dir.join("a/b");
    std::fs::create_dir_all(&work).expect("dir");
    let show = run_in(&work, "teleop", &["scenarios", "show", "free-motion"]).expect_code(0);
    let text = show
        .stdout()
        .replacen("name = \"free-motion\"", "name = \"../../escaped\"", 1);
    assert!(text.contains("../../escaped"));
    std::fs::write(work.join("s.toml"), text).expect("write");
    run_in(
        &work,
        "teleop",
        &["sim", "--scenario", "s.toml", "--duration", "1", "--quiet"],
    )
    .expect_code(0);
    assert!(
        work.join("runs/sim-.._.._escaped-rr/summary.json")
            .is_file()
    );
    assert!(!dir.join("escaped-rr").exists() && !work.join("escaped-rr").exists());
}
