//! `teleop bench transport`: a short run reports every case it was asked for with
//! sane percentiles and leaves nothing of iceoryx2 behind; bad flags are refused
//! naming the flag; the echo peer dies with a killed parent. A benchmark's figures
//! vary with the machine: nothing here asserts a time or a ratio.

use std::collections::BTreeSet;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};
use teleop_runtime::transport::{cleanup_dead_nodes, dead_nodes_among, live_node, node_name};
use teleop_tests::{TempDir, assert_no_leftovers, bin, run_in};

/// Panics unless nothing of run `prefix` is left: no iceoryx2 service (static or
/// dynamic part) under `teleop/<prefix>/`, no node of it alive or dead (a node's
/// data segments, connections and event files in /dev/shm are removed with it),
/// and no /dev/shm entry named after it.
fn assert_nothing_left(prefix: &str) {
    assert_no_leftovers(prefix);
    let nodes = [
        node_name(prefix, "bench-ping"),
        node_name(prefix, "bench-echo"),
    ];
    for n in &nodes {
        assert_eq!(live_node(n, None), None, "live node {n} left");
    }
    let dead = dead_nodes_among(&nodes);
    assert!(dead.is_empty(), "dead nodes left: {dead:?}");
    let shm: Vec<String> = std::fs::read_dir("/dev/shm")
        .map(|d| {
            d.filter_map(Result::ok)
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.contains(prefix))
                .collect()
        })
        .unwrap_or_default();
    assert!(shm.is_empty(), "/dev/shm entries of {prefix} left: {shm:?}");
}

/// A 1 s run of every transport and mode at 64 B and 64 KiB (two UDP datagrams)
/// prints only JSON on stdout, with one result per (transport, mode, payload),
/// positive percentiles in order and round trips counted, and leaves no iceoryx2
/// service, node or shared memory of its prefix.
#[test]
fn a_short_run_reports_every_case_and_leaves_nothing() {
    let tmp = TempDir::new("bench-transport-short");
    let prefix = format!("t{}-bench", std::process::id());
    let run = run_in(
        tmp.path(),
        "teleop",
        &[
            "bench",
            "transport",
            "--duration",
            "1",
            "--json",
            "--payloads",
            "64,65536",
            "--transports",
            "iceoryx2,udp,uds",
            "--modes",
            "busy,event",
            "--prefix",
            &prefix,
        ],
    )
    .expect_code(0);
    let doc: serde_json::Value = serde_json::from_str(&run.stdout())
        .unwrap_or_else(|e| panic!("stdout is not JSON alone: {e}\n{}", run.describe()));
    let results = doc["results"].as_array().expect("results");
    let mut seen = BTreeSet::new();
    for r in results {
        let key = (
            r["transport"].as_str().expect("transport").to_string(),
            r["mode"].as_str().expect("mode").to_string(),
            r["payload"].as_u64().expect("payload"),
        );
        assert!(seen.insert(key.clone()), "{key:?} twice: {doc}");
        let get = |k: &str| r[k].as_u64().unwrap_or_else(|| panic!("{k} in {r}"));
        let (p50, p99, p999) = (
            get("one_way_p50_ns"),
            get("one_way_p99_ns"),
            get("one_way_p999_ns"),
        );
        assert!(0 < p50 && p50 <= p99 && p99 <= p999, "{r}");
        assert!(get("round_trips") > 0, "{r}");
        assert_eq!(r.as_object().map(|o| o.len()), Some(7), "{r}");
    }
    let mut expected = BTreeSet::new();
    for t in ["iceoryx2", "udp", "uds"] {
        for m in ["busy", "event"] {
            for p in [64, 65536] {
                expected.insert((t.to_string(), m.to_string(), p));
            }
        }
    }
    assert_eq!(seen, expected, "{doc}");
    assert_nothing_left(&prefix);
}

/// Bad flag values are refused with exit 2, a message naming the flag, the value
/// and what is allowed, and nothing on stdout.
#[test]
fn bad_flags_are_refused_naming_the_flag() {
    let tmp = TempDir::new("bench-transport-bad");
    let cases: [(&[&str], &str); 6] = [
        (
            &["--payloads", "0"],
            "--payloads `0`: `0` is not a payload size (allowed: 16 to 1048576 bytes",
        ),
        (
            &["--payloads", "64,2M"],
            "--payloads `64,2M`: `2M` is not a payload size",
        ),
        (
            &["--modes", "nope"],
            "--modes `nope`: `nope` is not one of busy, event",
        ),
        (
            &["--transports", "tcp"],
            "--transports `tcp`: `tcp` is not one of iceoryx2, udp, uds",
        ),
        (
            &["--duration", "0"],
            "--duration `0`: allowed: more than 0 and at most 3600 seconds",
        ),
        (
            &["--prefix", "a/b"],
            "--prefix `a/b` is not usable (allowed:",
        ),
    ];
    for (args, expect) in cases {
        let mut all = vec!["bench", "transport"];
        all.extend_from_slice(args);
        let run = run_in(tmp.path(), "teleop", &all).expect_code(2);
        assert!(
            run.stderr().contains(expect),
            "expected `{expect}`:\n{}",
            run.describe()
        );
        assert!(run.stdout().is_empty(), "{}", run.describe());
    }
}

/// pids of the processes whose parent is `parent`.
fn children_of(parent: u32) -> Vec<u32> {
    let Ok(dir) = std::fs::read_dir("/proc") else {
        return Vec::new();
    };
    dir.filter_map(Result::ok)
        .filter_map(|e| e.file_name().to_str()?.parse::<u32>().ok())
        .filter(|pid| {
            std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|s| {
                // pid (comm) state ppid …
                s.rsplit_once(") ")
                    .and_then(|(_, rest)| rest.split(' ').nth(1)?.parse::<u32>().ok())
                    == Some(parent)
            })
        })
        .collect()
}

/// Whether process `pid` still runs (a zombie has ended).
fn running(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|s| {
        s.rsplit_once(") ")
            .is_some_and(|(_, rest)| !rest.starts_with('Z'))
    })
}

/// A SIGKILLed benchmark takes its echo peer with it (the kernel's parent-death
/// signal): no orphan keeps running. What the two killed processes leave of
/// iceoryx2 goes with the runtime's dead-node clean-up, as the next run does it.
#[test]
fn the_echo_peer_dies_with_a_killed_parent() {
    let prefix = format!("t{}-bench-kill", std::process::id());
    let mut parent = Command::new(bin("teleop"))
        .args([
            "bench",
            "transport",
            "--duration",
            "60",
            "--transports",
            "iceoryx2",
            "--modes",
            "event",
            "--payloads",
            "64",
            "--prefix",
            &prefix,
        ])
        .env("IOX2_LOG_LEVEL", "Warn")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("start teleop bench transport");
    let deadline = Instant::now() + Duration::from_secs(20);
    let echo_up = node_name(&prefix, "bench-echo");
    let peers = loop {
        let peers = children_of(parent.id());
        if !peers.is_empty() && live_node(&echo_up, None).is_some() {
            break peers;
        }
        if Instant::now() > deadline || parent.try_wait().ok().flatten().is_some() {
            let _ = parent.kill();
            panic!("the echo peer never came up");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    // Kill it mid-measurement, not while the peer still creates its ports: a
    // process killed between creating a shared-memory file and sizing it leaves a
    // file of size 0, on which iceoryx2 0.10's dead-node clean-up would wait forever
    // (`posix_shared_memory.rs`: `MappingSizeIsZero` retried without a timeout).
    // `cleanup_dead_nodes` removes such files once they are 10 s old
    // (`remove_unsized_shm`), but this test would then wait those 10 s.
    std::thread::sleep(Duration::from_secs(2));
    parent.kill().expect("SIGKILL the benchmark");
    parent.wait().expect("reap the benchmark");
    let deadline = Instant::now() + Duration::from_secs(5);
    while peers.iter().any(|p| running(*p)) && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(20));
    }
    let left: Vec<u32> = peers.iter().copied().filter(|p| running(*p)).collect();
    for p in &left {
        let _ = Command::new("kill")
            .args(["-KILL", &p.to_string()])
            .status();
    }
    assert!(left.is_empty(), "echo peers still running: {left:?}");
    // A killed process shows as a zombie once its main thread has exited, but its
    // other threads may still be closing the files that hold its node's liveness
    // lock: until they have, iceoryx2 sees the node alive and will not clean it.
    let nodes = [node_name(&prefix, "bench-ping"), echo_up];
    let deadline = Instant::now() + Duration::from_secs(5);
    while nodes.iter().any(|n| live_node(n, None).is_some()) && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(20));
    }
    cleanup_dead_nodes();
    assert_nothing_left(&prefix);
}
