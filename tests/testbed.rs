//! The multi-process testbed: scheduler, master and N slaves over iceoryx2.
//!
//! Each test uses its own run prefix (`teleop/<prefix>/…` services), so tests run in
//! parallel without meeting, and checks that nothing of its prefix is left after.

use std::path::Path;
use teleop_tests::{
    ProcResult, Role, Signal, TempDir, Testbed, assert_no_leftovers, expect_all_ok, read_csv,
    read_grants, run_in,
};

/// Starts scheduler, master and slaves with the same flags; waits for all (a
/// minute at most) and returns how each one ended.
fn run_testbed(dir: &Path, prefix: &str, slaves: usize, flags: &[&str]) -> Vec<ProcResult> {
    Testbed::start(dir, prefix, slaves, flags).wait(std::time::Duration::from_secs(60))
}

/// Every process's own trace equals `teleop sim`'s columns, value for value, and the
/// scheduler's grants.csv equals the simulator's.
fn assert_lockstep_matches_sim(
    dir: &Path,
    scenario: &str,
    protocol: &str,
    slaves: usize,
    duration: &str,
) {
    let n = slaves.to_string();
    run_in(
        dir,
        "teleop",
        &[
            "sim",
            "--scenario",
            scenario,
            "--protocol",
            protocol,
            "--slaves",
            &n,
            "--duration",
            duration,
            "--out",
            "sim",
            "--quiet",
        ],
    )
    .expect_code(0);
    let (sim_header, sim_rows) = read_csv(&dir.join("sim/trace.csv"));
    let mut roles = vec!["master".to_string()];
    roles.extend((1..=slaves).map(|i| format!("slave{i}")));
    for role in roles {
        let (header, rows) = read_csv(&dir.join(format!("run/{role}.trace.csv")));
        assert_eq!(
            rows.len(),
            sim_rows.len(),
            "{scenario}/{protocol}/N={slaves}: {role} rows"
        );
        let idx: Vec<usize> = header
            .iter()
            .map(|h| {
                sim_header
                    .iter()
                    .position(|s| s == h)
                    .unwrap_or_else(|| panic!("{role}: column {h}"))
            })
            .collect();
        for (r, (mine, sim)) in rows.iter().zip(&sim_rows).enumerate() {
            for (c, i) in idx.iter().enumerate() {
                assert!(
                    mine[c].to_bits() == sim[*i].to_bits(),
                    "{scenario}/{protocol}/N={slaves}: {role} row {r} column {}: {} vs sim {}",
                    header[c],
                    mine[c],
                    sim[*i]
                );
            }
        }
    }
    // And `teleop merge` joins them into the simulator's trace.csv, byte for byte.
    run_in(dir, "teleop", &["merge", "run"]).expect_code(0);
    let merged = std::fs::read(dir.join("run/trace.csv")).expect("merged trace");
    let reference = std::fs::read(dir.join("sim/trace.csv")).expect("sim trace");
    assert!(
        merged == reference,
        "{scenario}/{protocol}/N={slaves}: merged trace differs from teleop sim's"
    );
    let a = std::fs::read_to_string(dir.join("sim/grants.csv")).expect("sim grants");
    let b = std::fs::read_to_string(dir.join("run/grants.csv")).expect("run grants");
    assert_eq!(a, b, "{scenario}/{protocol}/N={slaves}: grants differ");
}

/// Lockstep equals `teleop sim` bit for bit: three scenarios × two protocols at N = 3.
#[test]
fn lockstep_equals_sim_for_every_scenario_and_protocol() {
    for scenario in ["free-motion", "bounded-force", "wall-contact"] {
        for protocol in ["rr", "tod"] {
            let dir = TempDir::new(&format!("lockstep-{scenario}-{protocol}"));
            let prefix = format!("t{}-ls-{scenario}-{protocol}", std::process::id());
            let flags = [
                "--clock",
                "lockstep",
                "--scenario",
                scenario,
                "--protocol",
                protocol,
                "--duration",
                "4",
                "--slaves",
                "3",
            ];
            expect_all_ok(&run_testbed(dir.path(), &prefix, 3, &flags));
            assert_no_leftovers(&prefix);
            assert_lockstep_matches_sim(dir.path(), scenario, protocol, 3, "4");
        }
    }
}

/// And for N = 2 and N = 5.
#[test]
fn lockstep_equals_sim_for_two_and_five_slaves() {
    for n in [2usize, 5] {
        let dir = TempDir::new(&format!("lockstep-n{n}"));
        let prefix = format!("t{}-ls-n{n}", std::process::id());
        let ns = n.to_string();
        let flags = [
            "--clock",
            "lockstep",
            "--slaves",
            &ns,
            "--protocol",
            "tod",
            "--duration",
            "3",
        ];
        expect_all_ok(&run_testbed(dir.path(), &prefix, n, &flags));
        assert_no_leftovers(&prefix);
        assert_lockstep_matches_sim(dir.path(), "free-motion", "tod", n, "3");
        // The report of a lockstep run: non-empty SVG and PNG pictures.
        run_in(dir.path(), "teleop", &["report", "run"]).expect_code(0);
        let svg = std::fs::read_to_string(dir.path().join("run/errors.svg")).expect("errors.svg");
        assert!(
            svg.contains("<svg") && svg.contains("</svg>"),
            "errors.svg is not SVG"
        );
        let png = std::fs::read(dir.path().join("run/errors.png")).expect("errors.png");
        assert!(
            png.starts_with(b"\x89PNG\r\n\x1a\n") && png.len() > 1000,
            "errors.png is not a PNG"
        );
        assert!(
            std::fs::read_to_string(dir.path().join("run/report.md"))
                .is_ok_and(|m| m.contains("errors.svg"))
        );
    }
}

/// Lockstep's hand-off wakes a waiting process when the other side has answered,
/// and a wake-up is only a hint: a robot that is slow at every event (slave 2 stopped
/// for 10 ms, then let run for 1 ms, again and again until it ends), so that the
/// scheduler and the other robots block on their listeners past their poll bound,
/// still gives the simulator's run bit for bit, and so does lockstep over UDP,
/// whose waits poll without wake-ups.
#[test]
fn lockstep_with_a_slow_robot_and_over_udp_equals_sim() {
    for transport in ["iceoryx2", "udp"] {
        let dir = TempDir::new(&format!("lockstep-slow-{transport}"));
        let prefix = format!("t{}-ls-slow-{transport}", std::process::id());
        let flags = [
            "--clock",
            "lockstep",
            "--protocol",
            "tod",
            "--duration",
            "6",
            "--slaves",
            "3",
            "--transport",
            transport,
        ];
        let mut tb = Testbed::start(dir.path(), &prefix, 3, &flags);
        if transport == "iceoryx2" {
            let mut stalls = 0;
            // `Ok(false)`: slave 2 has ended and been reaped.
            while tb.reap() > 0 && (*tb).signal(Role::Slave(2), Signal::Stop).expect("SIGSTOP") {
                std::thread::sleep(std::time::Duration::from_millis(10));
                let _ = (*tb).signal(Role::Slave(2), Signal::Cont);
                std::thread::sleep(std::time::Duration::from_millis(1));
                stalls += 1;
            }
            assert!(stalls > 10, "slave 2 was stalled only {stalls} times");
        }
        expect_all_ok(&tb.wait(std::time::Duration::from_secs(60)));
        assert_no_leftovers(&prefix);
        assert_lockstep_matches_sim(dir.path(), "free-motion", "tod", 3, "6");
    }
}

/// A shortened real-time free-motion run converges and stays near `teleop sim`.
///
/// Tolerance: 0.1 rad on every joint. In real time a delivery takes effect at its
/// step, as in the simulator, unless it is late; a cycle delayed by the VM
/// integrates with its held torque (and applies what was due meanwhile a few steps
/// late); both perturb the transient by far less than the 0.1 rad bound, and the
/// formation still converges, which the final check asserts.
#[test]
fn realtime_run_converges_and_tracks_the_simulator() {
    let tmp = TempDir::new("realtime");
    let dir = tmp.path();
    let prefix = format!("t{}-rt", std::process::id());
    let flags = ["--clock", "realtime", "--duration", "6"];
    expect_all_ok(&run_testbed(dir, &prefix, 3, &flags));
    assert_no_leftovers(&prefix);
    run_in(
        dir,
        "teleop",
        &["sim", "--duration", "6", "--out", "sim", "--quiet"],
    )
    .expect_code(0);
    // One host, one clock: every robot's estimate of the scheduler's clock is within
    // its uncertainty of 0, and so is not applied.
    for role in ["master", "slave1", "slave2", "slave3"] {
        let stats = teleop_tests::read_json(&dir.join(format!("run/{role}.stats.json")));
        let offset = stats["clock_offset_ns"].as_i64().expect("clock_offset_ns");
        let bound = stats["clock_uncertainty_ns"].as_i64().expect("uncertainty");
        assert!(stats["clock_rounds"].as_u64() >= Some(8), "{stats}");
        assert!(
            offset.abs() <= bound + 1,
            "{role}: {offset} ns ± {bound} ns on one clock"
        );
    }
    let (sim_header, sim_rows) = read_csv(&dir.join("sim/trace.csv"));
    let (mh, master) = read_csv(&dir.join("run/master.trace.csv"));
    assert_eq!(
        master.len(),
        sim_rows.len(),
        "one row per step, late steps included"
    );
    let mut slaves = Vec::new();
    for i in 1..=3 {
        slaves.push(read_csv(&dir.join(format!("run/slave{i}.trace.csv"))));
    }
    let col = |h: &[String], name: &str| h.iter().position(|x| x == name).expect("column");
    let mut worst: f64 = 0.0;
    for (r, sim) in sim_rows.iter().enumerate() {
        for j in 1..=2 {
            let name = format!("qm_{j}");
            worst = worst.max((master[r][col(&mh, &name)] - sim[col(&sim_header, &name)]).abs());
            for (i, (h, rows)) in slaves.iter().enumerate() {
                let name = format!("qs{}_{j}", i + 1);
                worst = worst.max((rows[r][col(h, &name)] - sim[col(&sim_header, &name)]).abs());
            }
        }
    }
    assert!(
        worst < 0.1,
        "real-time trace departs from the simulator by {worst} rad"
    );
    // Converged: e_i = q_m − (q_si − γ_i) small at the end.
    let gammas = [[0.1, -0.3], [-0.3, 0.15], [0.2, 0.15]];
    let last = master.len() - 1;
    for (i, (h, rows)) in slaves.iter().enumerate() {
        for j in 1..=2 {
            let e = master[last][col(&mh, &format!("qm_{j}"))]
                - (rows[last][col(h, &format!("qs{}_{j}", i + 1))] - gammas[i][j - 1]);
            assert!(
                e.abs() < 0.01,
                "slave {} joint {j}: e = {e} at the end",
                i + 1
            );
        }
    }
    // Deliveries: sent at their grant, ahead of t_k, in order, one slave per instant
    // (when each took effect, the receivers say: `teleop check` and the test below).
    let grants = read_grants(&dir.join("run"), 3);
    let mut last_sent = i64::MIN;
    for g in grants.records() {
        let Some(sent) = g.sent_ns else {
            continue; // due after the end
        };
        assert!(sent >= g.grant.s_k_ns, "sent before its s_k: {g:?}");
        assert!(sent >= last_sent, "out of order: {g:?}");
        last_sent = sent;
        assert!(
            g.slave_number().is_some_and(|i| (1..=3).contains(&i)),
            "one granted slave per instant: {g:?}"
        );
    }
    let stats: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("run/master.stats.json")).expect("stats"),
    )
    .expect("json");
    let delivered = grants
        .records()
        .iter()
        .filter(|g| g.sent_ns.is_some())
        .count() as u64;
    let got =
        stats["deliveries"].as_u64().unwrap_or(0) + stats["stale_deliveries"].as_u64().unwrap_or(0);
    assert_eq!(
        got, delivered,
        "the master received exactly one slave sample per delivered instant"
    );
}

/// In real time the scheduler sends ahead of t_k and every receiver applies a
/// delivery at its first step at or after t_k: each on-time line of
/// `<role>.deliveries.csv` took effect exactly at that step (as in the simulator),
/// each late one after it, and the stats count the late ones.
#[test]
fn deliveries_sent_ahead_take_effect_at_their_step() {
    let tmp = TempDir::new("ahead");
    let dir = tmp.path();
    let prefix = format!("t{}-ahead", std::process::id());
    let flags = ["--clock", "realtime", "--duration", "3", "--slaves", "2"];
    expect_all_ok(&run_testbed(dir, &prefix, 2, &flags));
    assert_no_leftovers(&prefix);
    assert_applied_at_their_step(dir);
}

/// `--rt-profile strict` lays the processes out as documented (robot r of R on CPU
/// r mod C at phase r·dt/R, SCHED_FIFO 2 over the scheduler's 1, mlockall,
/// dma-latency; as root, else each refusal is recorded), the file writers are not
/// the loop, and the staggered deadlines keep the step semantics: every delivery
/// takes effect at its t_k's step, one trace row per step. The robots record
/// `pickup`, only the scheduler `transport`; `--attribute-late` lists only the
/// wake-ups later than 100 µs.
#[test]
fn strict_profile_lays_out_the_processes_and_keeps_step_semantics() {
    let tmp = TempDir::new("strict");
    let dir = tmp.path();
    let prefix = format!("t{}-strict", std::process::id());
    let flags = [
        "--clock",
        "realtime",
        "--duration",
        "3",
        "--slaves",
        "2",
        "--rt-profile",
        "strict",
        "--attribute-late",
    ];
    expect_all_ok(&run_testbed(dir, &prefix, 2, &flags));
    assert_no_leftovers(&prefix);
    let cpus = teleop_runtime::rt::allowed_cpus();
    // SAFETY: geteuid has no preconditions.
    let root = unsafe { libc::geteuid() } == 0;
    for (r, role) in ["master", "slave1", "slave2"].iter().enumerate() {
        let stats = teleop_tests::read_json(&dir.join(format!("run/{role}.stats.json")));
        let rt = &stats["rt"];
        assert_eq!(rt["profile"], "strict", "{role}: {rt}");
        assert_eq!(rt["phase_ns"], r as i64 * 1_000_000 / 3, "{role}: {rt}");
        assert_eq!(rt["cpu"], cpus[r % cpus.len()], "{role}: {rt}");
        match root {
            true => {
                assert_eq!(rt["policy"], "SCHED_FIFO 2", "{role}: {rt}");
                assert_eq!(rt["mlockall"], true, "{role}: {rt}");
            }
            false => assert!(!rt["failures"].as_array().expect("failures").is_empty()),
        }
        assert_eq!(stats["steps"], 3001, "{role}: one row per step");
        assert!(dir.join(format!("run/{role}.pickup.hgrm")).exists());
        // --attribute-late: only wake-ups later than 100 µs, each with a CPU.
        let (h, late) = read_csv(&dir.join(format!("run/{role}.late.csv")));
        assert_eq!(
            h,
            [
                "step",
                "wake_ns",
                "runqueue_ns",
                "cpu",
                "cpu_before",
                "mono_ns"
            ]
        );
        for r in &late {
            assert!(
                r[1] > 100_000.0 && r[2] >= 0.0 && r[3] >= 0.0,
                "{role}: {r:?}"
            );
        }
        assert!(!dir.join(format!("run/{role}.transport.hgrm")).exists());
    }
    let sch = teleop_tests::read_json(&dir.join("run/scheduler.stats.json"));
    assert_eq!(sch["rt"]["cpu"], cpus[cpus.len() - 1], "{sch}");
    if root {
        assert_eq!(sch["rt"]["policy"], "SCHED_FIFO 1", "{sch}");
    }
    assert!(dir.join("run/scheduler.transport.hgrm").exists());
    assert_applied_at_their_step(dir);
}

/// Every delivery of `dir/run` not marked late took effect at its t_k's step, a
/// late one after it, and the robots' stats count the late ones.
fn assert_applied_at_their_step(dir: &Path) {
    let dt = 1_000_000_i64;
    for role in ["master", "slave1", "slave2"] {
        let (h, rows) = read_csv(&dir.join(format!("run/{role}.deliveries.csv")));
        assert_eq!(
            h,
            ["k", "s_k_ns", "t_k_ns", "received_ns", "applied_ns", "late"]
        );
        assert!(
            rows.len() >= 25,
            "{role}: {} deliveries in 3 s at h = 0.1 s",
            rows.len()
        );
        let mut late = 0;
        for r in &rows {
            let (t_k, applied) = (r[2] as i64, r[4] as i64);
            let step = (t_k + dt - 1).div_euclid(dt) * dt;
            match r[5] == 1.0 {
                false => assert_eq!(applied, step, "{role}: on time, at t_k's step: {r:?}"),
                true => {
                    late += 1;
                    assert!(applied > step, "{role}: late, after t_k's step: {r:?}");
                }
            }
        }
        let stats = teleop_tests::read_json(&dir.join(format!("run/{role}.stats.json")));
        assert_eq!(stats["late_deliveries"].as_u64(), Some(late), "{role}");
    }
}

/// With `[delay] model = "network"` the scheduler adds no delay (T_k = 0): every
/// delivery is late by definition and takes effect when it arrives, its effective
/// delay the transport's, far below MAD on one host; `teleop certify check --run`
/// finds the run inside its certificate, and one delivery tampered past MAD takes
/// it outside (exit 1, naming the count).
#[test]
fn network_delays_are_measured_by_the_receivers_and_checked_against_mad() {
    let tmp = TempDir::new("network");
    let dir = tmp.path();
    let shown = run_in(dir, "teleop", &["scenarios", "show", "free-motion"]).expect_code(0);
    let toml = shown.stdout().replace(
        "model = \"paper\"\noffset = 0.04\namplitude = 0.06\n",
        "model = \"network\"\n",
    );
    assert!(toml.contains("model = \"network\""), "{toml}");
    std::fs::write(dir.join("net.toml"), toml).expect("write");
    let prefix = format!("t{}-net", std::process::id());
    let flags = ["--scenario", "net.toml", "--duration", "3"];
    expect_all_ok(&run_testbed(dir, &prefix, 3, &flags));
    assert_no_leftovers(&prefix);
    let grants = read_grants(&dir.join("run"), 3);
    assert!(grants.records().iter().all(|g| g.grant.delay_ns == 0));
    let (_, rows) = read_csv(&dir.join("run/slave2.deliveries.csv"));
    assert!(
        rows.iter().all(|r| r[5] == 1.0 && r[4] > r[1]),
        "late, after s_k"
    );
    assert!(
        rows.iter().all(|r| r[4] - r[1] < 50e6),
        "far below MAD = 0.1 s"
    );
    let ok = run_in(
        dir,
        "teleop",
        &["certify", "check", "--run", "run", "--json"],
    );
    let report: serde_json::Value = serde_json::from_str(&ok.stdout()).expect("json");
    assert_eq!(report["run"]["over_mad"], 0, "{report}");
    assert_eq!(report["run"]["source"], "receivers");
    // Inside exactly when no assumption broke: on a busy host a loop may overrun,
    // which is an assumption of its own (the torque held past dt), named in the list.
    let broken = report["run"]["assumptions"]
        .as_array()
        .map_or(0, |list| list.len());
    assert_eq!(report["run"]["inside"], broken == 0, "{report}");
    assert_eq!(
        ok.code(),
        if broken == 0 { 0 } else { 1 },
        "{}",
        ok.describe()
    );
    // One delivery applied 0.2 s after its s_k: past MAD.
    let path = dir.join("run/slave2.deliveries.csv");
    let text = std::fs::read_to_string(&path).expect("read");
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    let f: Vec<i64> = lines[3]
        .split(',')
        .map(|x| x.parse().expect("int"))
        .collect();
    lines[3] = format!(
        "{},{},{},{},{},1",
        f[0],
        f[1],
        f[2],
        f[3],
        f[1] + 200_000_000
    );
    std::fs::write(&path, lines.join("\n") + "\n").expect("write");
    let out = run_in(dir, "teleop", &["certify", "check", "--run", "run"]);
    assert_eq!(out.code(), 1, "{}", out.describe());
    assert!(
        out.stdout()
            .contains("OUTSIDE the certificate: 1 deliveries took effect more than MAD = 0.1 s after their s_k"),
        "{}",
        out.describe()
    );
}
