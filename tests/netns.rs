//! `scripts/run.sh --netns`: every process on a host of its own (a network and a
//! mount namespace each, private shared memory, veth links on a bridge, a Zenoh
//! tunnel per host). These tests need root and the tunnel (`scripts/deps.sh
//! --netns`, which CI's `scripts/test.sh` runs as root); without root they say so
//! and pass, and only the refusal (exit 2) is checked.

use crate::faults::{finish, run_sh, wait_for_pids};
use std::path::Path;
use std::time::Duration;
use teleop_runtime::transport::services_of_run;
use teleop_tests::{TempDir, assert_no_leftovers, read_csv, run_in};

/// One `--netns` run at a time: each starts five hosts with a tunnel each, and two
/// at once on two cores starve the tunnels (scripts/test.sh also runs this module
/// apart from the rest of the suite).
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner())
}

fn root() -> bool {
    // SAFETY: geteuid has no preconditions and cannot fail.
    unsafe { libc::geteuid() == 0 }
}

/// Namespaces, veths and the bridge of launcher `pid` still present.
fn left_by(pid: u32) -> Vec<String> {
    let list = |args: &[&str]| {
        std::process::Command::new("ip")
            .args(args)
            .output()
            .map(|o| String::from_utf8_lossy(&o.stdout).into_owned())
            .unwrap_or_default()
    };
    let mark = format!("tb{pid}");
    let names = list(&["netns", "list"]) + &list(&["-o", "link", "show"]);
    names
        .split_whitespace()
        .filter(|w| w.trim_end_matches(':').starts_with(&mark))
        .map(str::to_string)
        .collect()
}

/// Without root, `--netns` is refused before anything is written or started
/// (exit 2, the reason named). As root, the launcher is run as `nobody`
/// (setpriv), so the refusal is tested either way.
#[test]
fn netns_without_root_is_refused_with_the_reason() {
    let tmp = TempDir::new("netns-noroot");
    let out = tmp.path().join("run");
    let launcher = teleop_tests::bin("teleop-launch");
    let mut cmd = match root() {
        true => {
            let mut c = std::process::Command::new("setpriv");
            c.args(["--reuid", "65534", "--regid", "65534", "--clear-groups"])
                .arg(&launcher);
            c
        }
        false => std::process::Command::new(&launcher),
    };
    let output = cmd
        .args(["run", "--netns", "--out"])
        .arg(&out)
        .output()
        .expect("teleop-launch");
    let r = teleop_tests::Run {
        command: "teleop-launch run --netns (not root)".into(),
        output,
    };
    assert_eq!(r.code(), 2, "{}", r.describe());
    assert!(
        r.stderr().contains("--netns needs root"),
        "{}",
        r.describe()
    );
    assert!(!out.exists(), "nothing written");
}

/// Lockstep across five hosts (the scheduler, the master, three slaves, each in its
/// own namespaces, every sample through Zenoh) equals `teleop sim` bit for bit:
/// the merged trace.csv and grants.csv are the simulator's bytes, and nothing of the
/// hosts is left; a namespace and a bridge left by a launcher that died (one made
/// here under a dead pid) are removed at the start.
#[test]
fn lockstep_across_hosts_equals_sim() {
    if !root() {
        teleop_cli::say!("netns: skipped, needs root");
        return;
    }
    let _one = serial();
    let tmp = TempDir::new("netns-lockstep");
    let dir = tmp.path();
    let prefix = format!("t{}-netns-ls", std::process::id());
    let mut gone = std::process::Command::new("true").spawn().expect("true");
    let dead = gone.id();
    gone.wait().expect("reap");
    let ip = |args: &[&str]| {
        let st = std::process::Command::new("ip").args(args).status();
        assert!(st.is_ok_and(|s| s.success()), "ip {args:?}");
    };
    ip(&["netns", "add", &format!("tb{dead}-0")]);
    ip(&["link", "add", &format!("tb{dead}br"), "type", "bridge"]);
    let (child, out) = run_sh(
        dir,
        &prefix,
        &["--netns", "--clock", "lockstep", "--duration", "2"],
    );
    let launcher = child.id();
    let r = finish(child, Duration::from_secs(180));
    assert_eq!(r.code(), 0, "{}", r.describe());
    run_in(
        dir,
        "teleop",
        &["sim", "--duration", "2", "--out", "sim", "--quiet"],
    )
    .expect_code(0);
    for file in ["trace.csv", "grants.csv"] {
        let a = std::fs::read(out.join(file)).expect("run file");
        let b = std::fs::read(dir.join("sim").join(file)).expect("sim file");
        assert!(a == b, "{file} across hosts differs from teleop sim's");
    }
    assert!(left_by(launcher).is_empty(), "{:?}", left_by(launcher));
    assert!(left_by(dead).is_empty(), "stale: {:?}", left_by(dead));
    assert!(
        r.stderr().contains(&format!("removed tb{dead}-0")),
        "{}",
        r.describe()
    );
    assert_no_leftovers(&prefix);
}

/// A real-time run across five hosts, slave i's CLOCK_MONOTONIC i·1000 s ahead
/// (`--netns-skew 1000`, time namespaces): while it runs, its five processes have
/// pairwise distinct network and mount namespaces (none the test's own), and the
/// root namespace's shared memory holds none of the run's services (they live in
/// the hosts' tmpfs and cross only through Zenoh); every robot's estimate of the
/// scheduler's clock is within its uncertainty of the true offset (−i·1000 s for
/// slave i, 0 for the master); the run ends with exit 0, passes `teleop check`,
/// converges and stays within 0.1 rad of `teleop sim` (the one-host real-time
/// test's tolerance) while it stays inside the simulator's assumptions (no safe
/// hold, no delivery stalled past h + MAD: see [`departure`]); summary.json names each process's host and each robot's
/// clock offset; nothing of the hosts is left.
#[test]
fn realtime_across_hosts_is_isolated_checked_and_tracks_the_simulator() {
    if !root() {
        teleop_cli::say!("netns: skipped, needs root");
        return;
    }
    let _one = serial();
    let tmp = TempDir::new("netns-rt");
    let dir = tmp.path();
    let prefix = format!("t{}-netns-rt", std::process::id());
    let (child, out) = run_sh(
        dir,
        &prefix,
        &["--netns", "--netns-skew", "1000", "--duration", "8"],
    );
    let launcher = child.id();
    let procs = wait_for_pids(&prefix, 5);
    // Every process has made its services by now if it is to make them at all.
    std::thread::sleep(Duration::from_millis(1500));
    let mine = teleop_launch::netns::Hosts::namespaces_of(std::process::id());
    let spaces: Vec<_> = procs
        .iter()
        .map(|(cmd, pid)| {
            let ns = teleop_launch::netns::Hosts::namespaces_of(*pid);
            assert!(ns.is_some(), "{cmd} ({pid}) has no namespaces to read");
            ns
        })
        .collect();
    for (i, a) in spaces.iter().enumerate() {
        let (net, mnt) = a.expect("namespaces");
        let own = mine.expect("own namespaces");
        assert!(
            net != own.0 && mnt != own.1,
            "{} is in the test's own",
            procs[i].0
        );
        for (j, b) in spaces.iter().enumerate().skip(i + 1) {
            let (net2, mnt2) = b.expect("namespaces");
            assert!(
                net != net2 && mnt != mnt2,
                "{} and {} share a namespace",
                procs[i].0,
                procs[j].0
            );
        }
    }
    assert_eq!(
        services_of_run(&prefix),
        Vec::<String>::new(),
        "the run's services are visible outside its hosts"
    );
    let r = finish(child, Duration::from_secs(180));
    assert_eq!(r.code(), 0, "{}", r.describe());
    run_in(dir, "teleop", &["check", "run"]).expect_code(0);
    for (role, skew) in [("master", 0), ("slave1", 1), ("slave2", 2), ("slave3", 3)] {
        let stats = teleop_tests::read_json(&out.join(format!("{role}.stats.json")));
        let offset = stats["clock_offset_ns"].as_i64().expect("clock_offset_ns");
        let bound = stats["clock_uncertainty_ns"].as_i64().expect("uncertainty");
        let error = offset + skew * 1_000_000_000_000;
        assert!(
            error.abs() <= bound + 1,
            "{role}: offset {offset} ns, {error} ns from the true one, uncertainty {bound} ns"
        );
    }
    // summary.json says where each process ran and what each robot estimated.
    let summary = teleop_tests::read_json(&out.join("summary.json"));
    assert_eq!(summary["hosts"]["transport"], "iceoryx2+zenoh", "{summary}");
    let hosts = summary["hosts"]["hosts"].as_array().expect("hosts");
    let names: std::collections::BTreeSet<&str> =
        hosts.iter().filter_map(|h| h["host"].as_str()).collect();
    assert_eq!((hosts.len(), names.len()), (5, 5), "{hosts:?}");
    assert_eq!(hosts[4]["monotonic_skew_s"], 3000, "{hosts:?}");
    let offsets = summary["clock_offsets"].as_object().expect("clock_offsets");
    assert_eq!(offsets.len(), 4, "{offsets:?}");
    run_in(
        dir,
        "teleop",
        &["sim", "--duration", "8", "--out", "sim", "--quiet"],
    )
    .expect_code(0);
    if let Some(worst) = departure(&out, &dir.join("sim/trace.csv")) {
        assert!(worst < 0.1, "across hosts, {worst} rad from the simulator");
    }
    assert!(left_by(launcher).is_empty(), "{:?}", left_by(launcher));
    assert_no_leftovers(&prefix);
}

/// With `--time-base realtime` every time is read on CLOCK_REALTIME, which time
/// namespaces do not shift: across five hosts whose CLOCK_MONOTONIC is skewed by
/// 1000·i s, no robot estimates an offset (no round, offset 0), and the run passes
/// `teleop check` and tracks the simulator as closely as with the estimate.
#[test]
fn realtime_time_base_needs_no_offset_across_skewed_hosts() {
    if !root() {
        teleop_cli::say!("netns: skipped, needs root");
        return;
    }
    let _one = serial();
    let tmp = TempDir::new("netns-tb");
    let dir = tmp.path();
    let prefix = format!("t{}-netns-tb", std::process::id());
    let flags = [
        "--netns",
        "--netns-skew",
        "1000",
        "--time-base",
        "realtime",
        "--duration",
        "6",
    ];
    let (child, out) = run_sh(dir, &prefix, &flags);
    let launcher = child.id();
    let r = finish(child, Duration::from_secs(180));
    assert_eq!(r.code(), 0, "{}", r.describe());
    run_in(dir, "teleop", &["check", "run"]).expect_code(0);
    for role in ["master", "slave1", "slave2", "slave3"] {
        let stats = teleop_tests::read_json(&out.join(format!("{role}.stats.json")));
        assert_eq!(stats["time_base"], "realtime", "{role}");
        assert_eq!(
            stats["clock_rounds"], 0,
            "{role}: no round on a shared clock"
        );
        assert_eq!(stats["clock_offset_ns"], 0, "{role}");
    }
    run_in(
        dir,
        "teleop",
        &["sim", "--duration", "6", "--out", "sim", "--quiet"],
    )
    .expect_code(0);
    if let Some(worst) = departure(&out, &dir.join("sim/trace.csv")) {
        assert!(worst < 0.1, "across hosts, {worst} rad from the simulator");
    }
    assert!(left_by(launcher).is_empty(), "{:?}", left_by(launcher));
    assert_no_leftovers(&prefix);
}

/// The largest |q| difference between a merged run (in `out`) and `teleop sim`'s
/// trace, over every joint column, while the run stayed inside the assumptions the
/// simulator shares: before its first safe hold, its first delivery applied more
/// than h + MAD after its s_k, a stall of a sampling interval or more, and its first
/// instant after start-up that granted no slave (the scheduler heard none live: a
/// stall again). iceoryx2's tunnel can stall under load on 2 cores (issue #21); a
/// loop's overrun delays a delivery by a step or two, not by h. Such a stall is
/// printed, not hidden; with less than 2 s inside, the comparison cannot be made
/// and is skipped with a line (`None`).
fn departure(out: &Path, sim: &Path) -> Option<f64> {
    let summary = teleop_tests::read_json(&out.join("summary.json"));
    let stall = summary["mad"].as_f64().expect("mad") + summary["sampling"].as_f64().expect("h");
    let holds = summary["faults"]["safe_holds"]
        .as_array()
        .cloned()
        .unwrap_or_default();
    let first_hold = holds
        .iter()
        .flat_map(|h| h["spans"].as_array().cloned().unwrap_or_default())
        .filter_map(|span| span["from"].as_f64())
        .fold(f64::INFINITY, f64::min);
    let (dh, deliveries) = read_csv(&out.join("deliveries.csv"));
    let col = |name: &str| dh.iter().position(|h| h == name).expect(name);
    let first_over = deliveries
        .iter()
        .filter(|d| d[col("delay_ns")] * 1e-9 > stall)
        .map(|d| d[col("applied_ns")] * 1e-9)
        .fold(f64::INFINITY, f64::min);
    let (gh, grants) = read_grants_rows(&out.join("grants.csv"));
    let g = |name: &str| gh.iter().position(|h| h == name).expect(name);
    let first_granted = grants.iter().position(|r| !r[g("slave")].is_empty());
    let first_ungranted = first_granted
        .and_then(|i| {
            grants[i..]
                .iter()
                .find(|r| r[g("slave")].is_empty() && r[g("fault")].is_empty())
        })
        .and_then(|r| r[g("s_k")].parse::<f64>().ok())
        .unwrap_or(f64::INFINITY);
    let until = first_hold.min(first_over).min(first_ungranted);
    if until.is_finite() {
        teleop_cli::say!(
            "netns: compared with teleop sim up to t = {until} s (first safe hold {first_hold} s, first delivery past h + MAD {first_over} s, first ungranted instant {first_ungranted} s; outages {})",
            summary["faults"]["outages"]
        );
    }
    if until < 2.0 {
        teleop_cli::say!(
            "netns: the comparison with teleop sim is skipped: the run left the assumptions it shares at t = {until} s, before 2 s (certificate_assumptions: {})",
            summary["certificate_assumptions"]
        );
        return None;
    }
    let (h, rows) = read_csv(&out.join("trace.csv"));
    let (hs, sim_rows) = read_csv(sim);
    assert_eq!(rows.len(), sim_rows.len(), "one row per step");
    let cols: Vec<(usize, usize)> = h
        .iter()
        .enumerate()
        .filter(|(_, n)| n.starts_with('q') && !n.starts_with("dq"))
        .map(|(i, n)| (i, hs.iter().position(|x| x == n).expect("sim column")))
        .collect();
    assert!(!cols.is_empty());
    Some(
        rows.iter()
            .zip(&sim_rows)
            .filter(|(a, _)| a[0] < until)
            .flat_map(|(a, b)| cols.iter().map(move |&(i, j)| (a[i] - b[j]).abs()))
            .fold(0.0, f64::max),
    )
}

/// grants.csv as its header and rows of text fields (its `slave` and `fault` may be
/// empty).
fn read_grants_rows(path: &Path) -> (Vec<String>, Vec<Vec<String>>) {
    let text = std::fs::read_to_string(path).expect("grants.csv");
    let mut lines = text.lines();
    let header = lines
        .next()
        .expect("a header")
        .split(',')
        .map(str::to_string)
        .collect();
    let rows = lines
        .map(|l| l.split(',').map(str::to_string).collect())
        .collect();
    (header, rows)
}

/// A link cut across hosts is an outage like any other: slave 2's veth down for 2 s,
/// 3 s after its processes are up, sends it to safe hold and the scheduler counts it
/// lost; when the link returns it is heard again and leaves its safe hold, no
/// delivery is stale, the run ends with exit 0 and passes `teleop check`.
///
/// Where the cut falls on the run's clock depends on how long the join took (CI's
/// clean clone once put it at 1.9 s), so the outage is recognised by its length and
/// by not being the start-up, not by a time of the test's guessing.
#[test]
fn a_link_cut_across_hosts_is_an_outage_and_heals() {
    if !root() {
        teleop_cli::say!("netns: skipped, needs root");
        return;
    }
    let _one = serial();
    let tmp = TempDir::new("netns-cut");
    let dir = tmp.path();
    let prefix = format!("t{}-netns-cut", std::process::id());
    let (child, out) = run_sh(dir, &prefix, &["--netns", "--duration", "14"]);
    let launcher = child.id();
    wait_for_pids(&prefix, 5);
    std::thread::sleep(Duration::from_secs(3));
    // Hosts: 0 the scheduler, 1 the master, 2 slave1, 3 slave2.
    let veth = format!("tb{launcher}v3");
    let link = |state: &str| {
        let st = std::process::Command::new("ip")
            .args(["link", "set", &veth, state])
            .status()
            .expect("ip link");
        assert!(st.success(), "ip link set {veth} {state}");
    };
    link("down");
    std::thread::sleep(Duration::from_secs(2));
    link("up");
    let r = finish(child, Duration::from_secs(180));
    assert_eq!(r.code(), 0, "{}", r.describe());
    run_in(dir, "teleop", &["check", "run"]).expect_code(0);
    let stats = teleop_tests::read_json(&out.join("slave2.stats.json"));
    let holds = stats["safe_holds"].as_array().expect("safe_holds");
    // The cut lasts 2 s; it is well past start-up (> 0.5 s) and healed before the end.
    let is_the_cut = |from: Option<f64>, to: Option<f64>, least: f64| match (from, to) {
        (Some(f), Some(t)) => f > 0.5 && t < 13.0 && t - f >= least,
        _ => false,
    };
    assert!(
        holds
            .iter()
            .any(|h| is_the_cut(h["from"].as_f64(), h["to"].as_f64(), 0.5)),
        "slave2 held safely during the cut and came back: {holds:?}"
    );
    assert_eq!(stats["stale_deliveries"], 0);
    let summary = teleop_tests::read_json(&out.join("summary.json"));
    let outages = summary["faults"]["outages"].as_array().expect("outages");
    assert!(
        outages.iter().any(
            |o| o["robot"] == "slave2" && is_the_cut(o["from"].as_f64(), o["to"].as_f64(), 1.0)
        ),
        "the scheduler counted slave2 lost, then back: {outages:?}"
    );
    assert!(left_by(launcher).is_empty(), "{:?}", left_by(launcher));
    assert_no_leftovers(&prefix);
}
