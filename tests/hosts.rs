//! `scripts/run.sh --hosts FILE --host NAME`: one run across real machines, the same
//! command on each. Two machines are emulated here by two network namespaces joined
//! by a veth pair, each with a private mount namespace (tmpfs on `/dev/shm` and
//! `/tmp/iceoryx2`, so no shared memory reaches across and every message crosses the
//! hosts' Zenoh tunnels); each host runs `scripts/run.sh` with its own `--out`, and
//! the test copies one run directory into the other and merges. These need root and
//! the tunnel (`scripts/deps.sh --netns`); without them they say so and pass. The
//! hosts file's refusals are checked as anyone.

use crate::faults::{finish, repo_root};
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;
use teleop_tests::{Run, TempDir, assert_no_leftovers, read_json, run_in};

/// One two-host run at a time (scripts/test.sh runs this module apart, with the
/// `--netns` tests, one test at a time: two tunnels beside the suite starve).
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner())
}

/// Why the two-host tests cannot run here, if they cannot.
fn cannot_run() -> Option<String> {
    // SAFETY: geteuid has no preconditions and cannot fail.
    if unsafe { libc::geteuid() } != 0 {
        return Some("needs root (network and mount namespaces)".into());
    }
    let tunnel = teleop_launch::netns::TUNNEL;
    if teleop_launch::netns::find_tool(tunnel).is_none() {
        return Some(format!(
            "`{tunnel}` is not installed (scripts/deps.sh --netns)"
        ));
    }
    None
}

fn ip(args: &[&str]) {
    let st = Command::new("ip").args(args).stdin(Stdio::null()).status();
    assert!(st.is_ok_and(|s| s.success()), "ip {}", args.join(" "));
}

fn ip_text(args: &[&str]) -> String {
    Command::new("ip")
        .args(args)
        .output()
        .map(|o| String::from_utf8_lossy(&o.stdout).into_owned())
        .unwrap_or_default()
}

/// Two emulated machines, alpha (10.211.0.1) and beta (10.211.0.2): a network
/// namespace each, joined by one veth pair. Dropping it kills whatever still runs
/// in them and deletes both (the veth pair goes with them).
struct TwoHosts {
    /// The namespaces' names, alpha's then beta's.
    netns: [String; 2],
    /// The prefix of every name made for them (namespaces and veths).
    mark: String,
}

const ADDRS: [&str; 2] = ["10.211.0.1", "10.211.0.2"];

impl TwoHosts {
    fn create(tag: char) -> TwoHosts {
        let mark = format!("th{}{tag}", std::process::id());
        let hosts = TwoHosts {
            netns: [format!("{mark}-alpha"), format!("{mark}-beta")],
            mark: mark.clone(),
        };
        let veth = [format!("{mark}a"), format!("{mark}b")];
        for ns in &hosts.netns {
            ip(&["netns", "add", ns]);
        }
        ip(&[
            "link", "add", &veth[0], "type", "veth", "peer", "name", &veth[1],
        ]);
        for k in 0..2 {
            let ns = &hosts.netns[k];
            ip(&["link", "set", &veth[k], "netns", ns]);
            let cidr = format!("{}/24", ADDRS[k]);
            ip(&["-n", ns, "addr", "add", &cidr, "dev", &veth[k]]);
            ip(&["-n", ns, "link", "set", &veth[k], "up"]);
            ip(&["-n", ns, "link", "set", "lo", "up"]);
        }
        hosts
    }

    /// Starts `scripts/run.sh ARGS` on host `k`: in its network namespace, in a new
    /// private mount namespace with its own tmpfs shared memory, and with `skew_s` >
    /// 0 in a time namespace whose CLOCK_MONOTONIC runs that far ahead.
    fn run_sh(&self, k: usize, skew_s: u64, cwd: &Path, args: &[&str]) -> Child {
        let script = "mount -t tmpfs tmpfs /dev/shm && mkdir -p /tmp/iceoryx2 \
             && mount -t tmpfs tmpfs /tmp/iceoryx2 && exec \"$@\"";
        let mut cmd = Command::new("ip");
        cmd.args(["netns", "exec", &self.netns[k], "unshare", "--mount"])
            .args(["--propagation", "private"]);
        if skew_s > 0 {
            cmd.args(["--time", "--monotonic", &skew_s.to_string(), "--fork"]);
        }
        // A test run started in the background inherits SIGINT ignored: give run.sh
        // the default back (as faults::run_sh does).
        cmd.args(["sh", "-c", script, "sh", "env", "--default-signal=INT,TERM"])
            .arg("bash")
            .arg(repo_root().join("scripts/run.sh"))
            .args(["--no-report", "--quiet"])
            .args(args)
            .current_dir(cwd)
            .env("IOX2_LOG_LEVEL", "Warn")
            // The hosts have no route out: run.sh's build must not look for one.
            .env("CARGO_NET_OFFLINE", "true")
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        cmd.spawn().expect("start run.sh in a host")
    }

    /// The pids still in host `k`'s network namespace.
    fn pids(&self, k: usize) -> Vec<i32> {
        ip_text(&["netns", "pids", &self.netns[k]])
            .split_whitespace()
            .filter_map(|p| p.parse().ok())
            .collect()
    }

    /// Namespaces and links of these hosts still present (none once dropped).
    fn left(mark: &str) -> Vec<String> {
        let names = ip_text(&["netns", "list"]) + &ip_text(&["-o", "link", "show"]);
        names
            .split_whitespace()
            .filter(|w| w.trim_end_matches(':').starts_with(mark))
            .map(str::to_string)
            .collect()
    }
}

impl Drop for TwoHosts {
    fn drop(&mut self) {
        for k in 0..2 {
            for p in self.pids(k) {
                // SAFETY: kill(2) on a pid the kernel just listed in our namespace;
                // at worst it has exited (ESRCH).
                unsafe { libc::kill(p, libc::SIGKILL) };
            }
        }
        for ns in &self.netns {
            let _ = Command::new("ip").args(["netns", "del", ns]).status();
        }
    }
}

/// The hosts file: alpha at ADDRS[0] with `alpha_roles`, beta at ADDRS[1] with
/// `beta_roles`.
fn hosts_file(dir: &Path, prefix: &str, alpha_roles: &str, beta_roles: &str) -> PathBuf {
    let path = dir.join("hosts.toml");
    let text = format!(
        "prefix = \"{prefix}\"\n\n[[host]]\nname = \"alpha\"\nzenoh = \"tcp/{}:7447\"\nroles = [{alpha_roles}]\n\n[[host]]\nname = \"beta\"\nzenoh = \"tcp/{}:7447\"\nroles = [{beta_roles}]\n",
        ADDRS[0], ADDRS[1]
    );
    std::fs::write(&path, text).expect("write hosts.toml");
    path
}

/// The file names in `dir`.
fn names(dir: &Path) -> BTreeSet<String> {
    std::fs::read_dir(dir)
        .map(|rd| {
            rd.filter_map(|e| e.ok()?.file_name().into_string().ok())
                .collect()
        })
        .unwrap_or_default()
}

/// Runs alpha's and beta's `scripts/run.sh` with `args` (beta's host `beta_skew_s`
/// ahead), both to the end; checks what each says and leaves, and that no process
/// is left in either host. Returns alpha's and beta's run directories.
fn run_both(
    hosts: &TwoHosts,
    dir: &Path,
    file: &Path,
    beta_skew_s: u64,
    args: &[&str],
) -> (PathBuf, PathBuf) {
    let outs = [dir.join("alpha-run"), dir.join("beta-run")];
    let start = |k: usize, name: &str, skew: u64| {
        let mut a: Vec<&str> = vec!["--hosts", file.to_str().expect("utf-8 path")];
        a.extend([
            "--host",
            name,
            "--out",
            outs[k].to_str().expect("utf-8 path"),
        ]);
        a.extend(args);
        hosts.run_sh(k, skew, dir, &a)
    };
    let alpha = start(0, "alpha", 0);
    let beta = start(1, "beta", beta_skew_s);
    let ra = finish(alpha, Duration::from_secs(240));
    let rb = finish(beta, Duration::from_secs(240));
    let both = |r: &Run| r.describe();
    assert_eq!(ra.code(), 0, "alpha:\n{}\nbeta:\n{}", both(&ra), both(&rb));
    assert_eq!(rb.code(), 0, "beta:\n{}\nalpha:\n{}", both(&rb), both(&ra));
    // Alpha has the scheduler but not beta's files: it says what to do next and
    // merges nothing; beta names its run directory and where it goes.
    let (sa, sb) = (ra.stdout(), rb.stdout());
    assert!(
        sa.contains("copy host beta's run directory")
            && sa.contains(&format!("merge {}", outs[0].display())),
        "{}",
        ra.describe()
    );
    assert!(
        !outs[0].join("trace.csv").exists(),
        "alpha merged without beta's files"
    );
    assert!(
        sb.contains(&format!("run directory: {}", outs[1].display()))
            && sb.contains("copy it into the run directory of host alpha"),
        "{}",
        rb.describe()
    );
    for k in 0..2 {
        assert_eq!(
            hosts.pids(k),
            Vec::<i32>::new(),
            "processes left in host {k}"
        );
    }
    (outs[0].clone(), outs[1].clone())
}

/// Copies every file of beta's run directory into alpha's, after checking that the
/// only name they share is `hosts.json` and that it is the same bytes (so the copy
/// overwrites nothing of alpha's).
fn copy_beta_into_alpha(alpha: &Path, beta: &Path) {
    let (a, b) = (names(alpha), names(beta));
    let shared: Vec<&String> = a.intersection(&b).collect();
    assert_eq!(shared, ["hosts.json"], "alpha: {a:?}\nbeta: {b:?}");
    let ja = std::fs::read(alpha.join("hosts.json")).expect("alpha's hosts.json");
    let jb = std::fs::read(beta.join("hosts.json")).expect("beta's hosts.json");
    assert!(ja == jb, "the hosts' hosts.json differ");
    for name in &b {
        std::fs::copy(beta.join(name), alpha.join(name)).expect("copy");
    }
}

/// Lockstep across two hosts, the master and two slaves on beta, the scheduler and
/// slave 2 on alpha (every sample and delivery between them through the hosts'
/// Zenoh tunnels): each host's `scripts/run.sh` exits 0 having started its own roles
/// only; the two run directories share no file but the same hosts.json; copied
/// together and merged (`teleop merge`, exit 0) they give trace.csv and grants.csv
/// byte-identical to `teleop sim`'s; summary.json names each role's host; each
/// host's host-<name>.json records its roles and beta's connects to alpha; nothing
/// of the hosts is left (no process in them, no namespace, no veth, no service).
#[test]
fn lockstep_across_two_hosts_equals_sim() {
    if let Some(why) = cannot_run() {
        teleop_cli::say!("hosts: skipped, {why}");
        return;
    }
    let _one = serial();
    let tmp = TempDir::new("hosts-lockstep");
    let dir = tmp.path();
    let prefix = format!("t{}-hosts-ls", std::process::id());
    let file = hosts_file(
        dir,
        &prefix,
        "\"scheduler\", \"slave2\"",
        "\"master\", \"slave1\", \"slave3\"",
    );
    let hosts = TwoHosts::create('l');
    let mark = hosts.mark.clone();
    let (alpha, beta) = run_both(
        &hosts,
        dir,
        &file,
        0,
        &["--clock", "lockstep", "--duration", "2"],
    );
    drop(hosts);
    // Each host ran its own roles only.
    for (out, here, not) in [
        (&alpha, ["scheduler", "slave2"], "master"),
        (&beta, ["master", "slave1"], "slave2"),
    ] {
        for role in here {
            assert!(
                out.join(format!("{role}.log")).exists(),
                "{role} in {}",
                out.display()
            );
        }
        assert!(
            !out.join(format!("{not}.log")).exists(),
            "{not} in {}",
            out.display()
        );
    }
    let ha = read_json(&alpha.join("host-alpha.json"));
    assert_eq!(
        ha["roles"],
        serde_json::json!(["scheduler", "slave2"]),
        "{ha}"
    );
    assert_eq!(ha["connect"], serde_json::json!([]), "{ha}");
    let hb = read_json(&beta.join("host-beta.json"));
    assert_eq!(
        hb["connect"],
        serde_json::json!([format!("tcp/{}:7447", ADDRS[0])]),
        "{hb}"
    );
    copy_beta_into_alpha(&alpha, &beta);
    let alpha_s = alpha.to_str().expect("utf-8 path");
    run_in(dir, "teleop", &["merge", alpha_s]).expect_code(0);
    run_in(
        dir,
        "teleop",
        &["sim", "--duration", "2", "--out", "sim", "--quiet"],
    )
    .expect_code(0);
    for f in ["trace.csv", "grants.csv"] {
        let a = std::fs::read(alpha.join(f)).expect("run file");
        let b = std::fs::read(dir.join("sim").join(f)).expect("sim file");
        assert!(a == b, "{f} across two hosts differs from teleop sim's");
    }
    let summary = read_json(&alpha.join("summary.json"));
    let where_: Vec<(String, String)> = summary["hosts"]["hosts"]
        .as_array()
        .expect("summary.json hosts")
        .iter()
        .map(|h| (h["role"].to_string(), h["host"].to_string()))
        .collect();
    let want: Vec<(String, String)> = [
        ("scheduler", "alpha"),
        ("master", "beta"),
        ("slave1", "beta"),
        ("slave2", "alpha"),
        ("slave3", "beta"),
    ]
    .iter()
    .map(|(r, h)| (format!("\"{r}\""), format!("\"{h}\"")))
    .collect();
    assert_eq!(where_, want);
    assert!(
        TwoHosts::left(&mark).is_empty(),
        "{:?}",
        TwoHosts::left(&mark)
    );
    assert_no_leftovers(&prefix);
}

/// A real-time run across two hosts, the scheduler and the master on alpha, the
/// three slaves on beta, whose CLOCK_MONOTONIC runs 1000 s ahead of alpha's (a time
/// namespace: the hosts' clocks are not synchronised): both hosts exit 0; merged,
/// the run is complete (`teleop merge` exit 0) and passes `teleop check`; every
/// slave's estimate of the scheduler's clock is within its uncertainty of the true
/// −1000 s, the master's of 0; nothing of the hosts is left.
#[test]
fn realtime_across_two_hosts_passes_check() {
    if let Some(why) = cannot_run() {
        teleop_cli::say!("hosts: skipped, {why}");
        return;
    }
    let _one = serial();
    let tmp = TempDir::new("hosts-rt");
    let dir = tmp.path();
    let prefix = format!("t{}-hosts-rt", std::process::id());
    let file = hosts_file(
        dir,
        &prefix,
        "\"scheduler\", \"master\"",
        "\"slave1\", \"slave2\", \"slave3\"",
    );
    let hosts = TwoHosts::create('r');
    let mark = hosts.mark.clone();
    let (alpha, beta) = run_both(&hosts, dir, &file, 1000, &["--duration", "8"]);
    drop(hosts);
    copy_beta_into_alpha(&alpha, &beta);
    let alpha_s = alpha.to_str().expect("utf-8 path");
    run_in(dir, "teleop", &["merge", alpha_s]).expect_code(0);
    run_in(dir, "teleop", &["check", alpha_s]).expect_code(0);
    for (role, skew_s) in [
        ("master", 0),
        ("slave1", 1000),
        ("slave2", 1000),
        ("slave3", 1000),
    ] {
        let stats = read_json(&alpha.join(format!("{role}.stats.json")));
        let offset = stats["clock_offset_ns"].as_i64().expect("clock_offset_ns");
        let bound = stats["clock_uncertainty_ns"].as_i64().expect("uncertainty");
        let error = offset + skew_s * 1_000_000_000;
        assert!(
            error.abs() <= bound + 1,
            "{role}: offset {offset} ns, {error} ns from the true one, uncertainty {bound} ns"
        );
    }
    let summary = read_json(&alpha.join("summary.json"));
    assert_eq!(summary["complete"], true, "{summary}");
    assert!(
        TwoHosts::left(&mark).is_empty(),
        "{:?}",
        TwoHosts::left(&mark)
    );
    assert_no_leftovers(&prefix);
}

/// A hosts file or flags that cannot make a run are refused before anything is
/// started or written: exit 2 and one line naming the field, the value and what is
/// allowed (an unknown key, a role twice, a role on no host, a role the scenario
/// has not, a bad endpoint, a host name twice, an unknown `--host`, `--hosts` with
/// `--netns` or UDP, `--host` alone, another `--prefix`, a run directory holding
/// this host's files of an earlier run, which is left as it was).
#[test]
fn hosts_bad_input_is_refused_naming_the_field() {
    let tmp = TempDir::new("hosts-bad");
    let dir = tmp.path();
    let good = "prefix = \"lab\"\n\
        [[host]]\nname = \"alpha\"\nzenoh = \"tcp/10.0.0.1:7447\"\nroles = [\"scheduler\", \"master\"]\n\
        [[host]]\nname = \"beta\"\nzenoh = \"tcp/10.0.0.2:7447\"\nroles = [\"slave1\", \"slave2\", \"slave3\"]\n";
    let run = ["run", "--hosts", "hosts.toml", "--host"];
    let cases: Vec<(&str, String, Vec<&str>, &str)> = vec![
        (
            "unknown key",
            good.replace(
                "zenoh = \"tcp/10.0.0.2",
                "adress = \"x\"\nzenoh = \"tcp/10.0.0.2",
            ),
            vec!["beta"],
            "run.sh: hosts.toml: line 8, column 1: unknown field `adress`, expected one of `name`, `zenoh`, `listen`, `roles`",
        ),
        (
            "role twice",
            good.replace("\"slave3\"]", "\"slave3\", \"master\"]"),
            vec!["alpha"],
            "run.sh: hosts.toml: host[1].roles 'master': also on host[0] ('alpha') (allowed: each role on exactly one host)",
        ),
        (
            "role missing",
            good.replace(", \"slave3\"]", "]"),
            vec!["alpha"],
            "run.sh: hosts.toml: roles: 'slave3' is on no host (allowed: every role of the run, scheduler, master, slave1..slave3, on exactly one host)",
        ),
        (
            "role beyond N",
            good.to_string(),
            vec!["alpha", "--slaves", "2"],
            "run.sh: hosts.toml: host[1].roles 'slave3': the scenario has 2 slaves (allowed: scheduler, master, slave1..slave2)",
        ),
        (
            "scheduler missing",
            good.replace("\"scheduler\", ", ""),
            vec!["alpha"],
            "run.sh: hosts.toml: roles: 'scheduler' is on no host (allowed: every role of the run, scheduler, master, slave1..slave3, on exactly one host)",
        ),
        (
            "bad endpoint",
            good.replace("tcp/10.0.0.2:7447", "tcp/10.0.0.2"),
            vec!["alpha"],
            "run.sh: hosts.toml: host[1].zenoh 'tcp/10.0.0.2': allowed: tcp/<address>:<port>, the address an IPv4 address, [an IPv6 address] or a host name, the port in 1–65535",
        ),
        (
            "host name twice",
            good.replace("\"beta\"", "\"alpha\""),
            vec!["alpha"],
            "run.sh: hosts.toml: host[1].name 'alpha': host[0] has that name too (allowed: each name once)",
        ),
        (
            "unknown --host",
            good.to_string(),
            vec!["gamma"],
            "run.sh: --host 'gamma': allowed are alpha, beta (the hosts of hosts.toml)",
        ),
        (
            "--netns",
            good.to_string(),
            vec!["alpha", "--netns"],
            "run.sh: --hosts with --netns: real hosts, or one machine as several hosts (allowed: one of them)",
        ),
        (
            "--transport udp",
            good.to_string(),
            vec!["alpha", "--transport", "udp"],
            "run.sh: --transport udp with --hosts: the hosts reach each other through the Zenoh tunnel, which carries iceoryx2 (allowed: --transport iceoryx2)",
        ),
        (
            "another --prefix",
            good.to_string(),
            vec!["alpha", "--prefix", "other"],
            "run.sh: --prefix 'other' with --hosts: the run's prefix is the hosts file's, 'lab' (allowed: no --prefix, or 'lab')",
        ),
    ];
    let out = dir.join("run");
    for (what, text, args, want) in &cases {
        std::fs::write(dir.join("hosts.toml"), text).expect("write hosts.toml");
        let mut a: Vec<&str> = run.to_vec();
        a.extend(args.iter());
        a.extend(["--out", "run"]);
        let r = run_in(dir, "teleop-launch", &a);
        assert_eq!(r.code(), 2, "{what}: {}", r.describe());
        assert_eq!(r.stderr().trim_end(), *want, "{what}: {}", r.describe());
        assert!(!out.exists(), "{what}: the run directory was written");
    }
    // Without --hosts, --host means nothing.
    let r = run_in(
        dir,
        "teleop-launch",
        &["run", "--host", "alpha", "--out", "run"],
    );
    assert_eq!(r.code(), 2, "{}", r.describe());
    assert_eq!(
        r.stderr().trim_end(),
        "run.sh: --host 'alpha' without --hosts: the name is of a host in a hosts file (allowed: with --hosts FILE)"
    );
    assert!(!out.exists(), "--host alone: the run directory was written");
    // A run directory with this host's files of an earlier run is left alone.
    std::fs::write(dir.join("hosts.toml"), good).expect("write hosts.toml");
    std::fs::create_dir_all(&out).expect("mkdir");
    std::fs::write(out.join("slave2.stats.json"), "{}").expect("write");
    let r = run_in(
        dir,
        "teleop-launch",
        &[
            "run",
            "--hosts",
            "hosts.toml",
            "--host",
            "beta",
            "--out",
            "run",
        ],
    );
    assert_eq!(r.code(), 2, "{}", r.describe());
    assert_eq!(
        r.stderr().trim_end(),
        format!(
            "run.sh: --out '{}': holds slave2.stats.json of an earlier run (allowed: a directory without this host's files; leave --out out for a fresh one)",
            out.display()
        )
    );
    assert_eq!(
        names(&out),
        BTreeSet::from(["slave2.stats.json".to_string()])
    );
}
