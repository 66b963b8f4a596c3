//! Faults: links lost and regained, processes killed, stalled and restarted, and
//! the faults the network injects. Each process test uses its own prefix and checks
//! that nothing of it is left; every wait is bounded by [`Testbed::wait`].

use std::path::Path;
use std::time::{Duration, Instant};
use teleop_common::RobotId;
use teleop_common::fault::Fault;
use teleop_files::grants::{GrantLog, GrantRecord};
use teleop_runtime::transport::services_of_run;
use teleop_tests::{
    Role, Run, Signal, TempDir, Testbed, assert_no_leftovers, expect_all_ok, expect_exit, nth,
    read_csv, read_grants, read_json, run_in,
};

/// A 20 s real-time run of free-motion with 2 slaves whose robots give up after
/// 1 s of safe hold.
fn start_with_short_grace(dir: &Path, prefix: &str) -> Testbed {
    let shown = run_in(dir, "teleop", &["scenarios", "show", "free-motion"]).expect_code(0);
    let text = shown.stdout().replace("grace = 5.0\n", "grace = 1.0\n");
    assert!(text.contains("grace = 1.0"), "{text}");
    std::fs::write(dir.join("grace.toml"), text).expect("write scenario");
    let flags = [
        "--scenario",
        "grace.toml",
        "--slaves",
        "2",
        "--duration",
        "20",
        "--quiet",
    ];
    Testbed::start(dir, prefix, 2, &flags)
}

/// The instants k at which `who` was lost.
fn lost_instants(g: &GrantLog, who: RobotId) -> Vec<u64> {
    g.records()
        .iter()
        .map(|r| r.grant.k)
        .filter(|&k| g.lost_at(k).get(who.index()).copied().unwrap_or(false))
        .collect()
}

/// `summary.json`'s `certificate_assumptions` as (kind, count) pairs, in order.
fn broken(s: &serde_json::Value) -> Vec<(String, u64)> {
    s["certificate_assumptions"]
        .as_array()
        .unwrap_or_else(|| panic!("no certificate_assumptions list: {s}"))
        .iter()
        .map(|b| {
            (
                b["kind"].as_str().unwrap_or("?").to_string(),
                b["count"].as_u64().unwrap_or(0),
            )
        })
        .collect()
}

/// The count of `kind` in [`broken`]'s list, 0 when it is not there.
fn count_of(list: &[(String, u64)], kind: &str) -> u64 {
    list.iter().find(|(k, _)| k == kind).map_or(0, |(_, c)| *c)
}

/// The sum of `field` over every robot process's stats (restarts included).
fn robots_sum(run: &Path, field: &str) -> u64 {
    std::fs::read_dir(run)
        .expect("run directory")
        .filter_map(Result::ok)
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".stats.json") && !n.starts_with("scheduler"))
        .map(|n| read_json(&run.join(n))[field].as_u64().unwrap_or(0))
        .sum()
}

/// The slave granted at this instant (1-based), 0 when no slave was live.
fn granted(r: &GrantRecord) -> usize {
    r.slave_number().unwrap_or(0)
}

/// A slave killed mid-run is lost within the timeout, never granted while lost,
/// and a restarted `slave --id 2` rejoins and is granted again within one RR cycle;
/// the others and the run finish normally, and `teleop check` holds; the merged
/// summary lists the death, the restart, the outage and the robots' overruns among
/// the broken assumptions, and `teleop check --require-certified` exits 1 on them.
#[test]
fn killed_slave_is_lost_then_rejoins_within_one_cycle() {
    let tmp = TempDir::new("fault-kill");
    let dir = tmp.path();
    let prefix = format!("t{}-kill", std::process::id());
    let mut tb = Testbed::start(dir, &prefix, 3, &["--duration", "8", "--quiet"]);
    std::thread::sleep(Duration::from_millis(2500));
    tb.signal(Role::Slave(2), Signal::Kill);
    std::thread::sleep(Duration::from_millis(1500));
    tb.spawn_slave(2);
    let results = tb.wait(Duration::from_secs(40));
    for role in [
        Role::Scheduler,
        Role::Master,
        Role::Slave(1),
        Role::Slave(3),
    ] {
        expect_exit(&results, role, 0, 0);
    }
    expect_exit(&results, Role::Slave(2), 0, -1);
    expect_exit(&results, Role::Slave(2), 1, 0);
    assert_no_leftovers(&prefix);

    let log = read_grants(&dir.join("run"), 3);
    let g = log.records();
    let lost = lost_instants(&log, RobotId::Slave(2));
    assert!(lost.len() >= 5, "slave 2 lost at {lost:?}");
    let (first, last) = (lost[0], lost[lost.len() - 1]);
    assert_eq!(
        lost,
        (first..=last).collect::<Vec<_>>(),
        "one outage, without holes"
    );
    // Lost after `timeout` = 3 silent instants: the last grant before is at most 3
    // instants before the outage (plus one for the instant the kill fell in).
    let last_grant = g
        .iter()
        .filter(|x| granted(x) == 2 && x.grant.k < first)
        .map(|x| x.grant.k)
        .max()
        .expect("granted before the kill");
    assert!(first - last_grant <= 3 + 3 + 1, "{last_grant} → {first}");
    assert!(
        g.iter()
            .all(|x| !(granted(x) == 2 && (first..=last).contains(&x.grant.k))),
        "granted while lost"
    );
    // RR gives the slot to the next live slave: 1 and 3 alternate meanwhile, but for
    // an instant at which a sample was late (the scheduler counts those, and on a
    // loaded machine one of 3's may be: then 1 goes twice, as `teleop check` allows).
    let stats = read_json(&dir.join("run/scheduler.stats.json"));
    let during: Vec<usize> = g
        .iter()
        .filter(|x| (first..=last).contains(&x.grant.k))
        .map(granted)
        .collect();
    let repeats = during.windows(2).filter(|w| w[0] == w[1]).count() as u64;
    let missing = stats["missing_samples"].as_u64().expect("missing_samples");
    assert!(
        during.iter().all(|s| *s != 0) && repeats <= missing,
        "{during:?} ({missing} instants with a sample missing)"
    );
    let rejoin = &stats["rejoins"][0];
    assert_eq!(rejoin["robot"], "slave2");
    assert_eq!(rejoin["incarnation"], 1);
    let k = rejoin["k"].as_u64().expect("k");
    let next = g
        .iter()
        .find(|x| granted(x) == 2 && x.grant.k >= k)
        .expect("granted after it rejoined");
    assert!(
        next.grant.k <= k + 4,
        "rejoined at {k}, granted at {}",
        next.grant.k
    );
    // The restart wrote its own files; the first incarnation's trace is kept.
    let restarted = read_json(&dir.join("run/slave2.r1.stats.json"));
    assert_eq!(restarted["incarnation"], 1);
    assert_eq!(restarted["ended"], "finished");
    assert!(restarted["first_step"].as_i64().is_some_and(|s| s > 3000));
    let (_, rows) = read_csv(&dir.join("run/slave2.trace.csv"));
    assert!(
        rows.len() >= 1500,
        "the killed slave's trace keeps what it had written: {} rows",
        rows.len()
    );
    let check = run_in(dir, "teleop", &["check", "run"]);
    assert_eq!(check.code(), 0, "{}", check.describe());
    // The merge goes on through the gap (slave 2's columns NaN while no process of it
    // ran) into the restart's rows; it reports the run incomplete (exit 1), and
    // summary.json names the outage.
    run_in(dir, "teleop", &["merge", "run"]).expect_code(1);
    let (h, merged) = read_csv(&dir.join("run/trace.csv"));
    assert_eq!(merged.len(), 8001, "every step is merged");
    let col = |n: &str| h.iter().position(|c| c == n).expect(n);
    let gap: Vec<usize> = (0..merged.len())
        .filter(|r| merged[*r][col("qs2_1")].is_nan())
        .collect();
    assert!(!gap.is_empty(), "a gap while slave 2 was dead");
    assert_eq!(
        gap,
        (gap[0]..=gap[gap.len() - 1]).collect::<Vec<_>>(),
        "one gap"
    );
    let first_step = restarted["first_step"].as_i64().unwrap_or(0) as usize;
    assert_eq!(
        gap[gap.len() - 1] + 1,
        first_step,
        "the restart fills the rest"
    );
    assert!(
        merged
            .iter()
            .all(|r| r[col("qm_1")].is_finite() && r[col("qs1_1")].is_finite())
    );
    assert!(merged[8000][col("e2_1")].is_finite());
    let summary = read_json(&dir.join("run/summary.json"));
    let outages = summary["faults"]["outages"].clone();
    assert_eq!(outages[0]["robot"], "slave2", "{outages}");
    assert_eq!(outages[0]["from_k"], first);
    assert_eq!(outages[0]["to_k"], last + 1);
    // The assumptions it broke: slave 2's death (it left no stats), its restart,
    // its outage, and every overrun the robots counted (none on an idle machine,
    // some on a busy one).
    let list = broken(&summary);
    assert_eq!(count_of(&list, "process-death"), 1, "{list:?}");
    assert_eq!(count_of(&list, "process-restart"), 1, "{list:?}");
    assert_eq!(
        count_of(&list, "outage"),
        outages.as_array().map_or(0, |o| o.len() as u64),
        "{list:?}"
    );
    assert_eq!(
        count_of(&list, "overrun"),
        robots_sum(&dir.join("run"), "overruns"),
        "{list:?}"
    );
    assert_eq!(summary["faults"]["outside_certified"], true);
    let death = &summary["certificate_assumptions"]
        .as_array()
        .and_then(|l| l.iter().find(|b| b["kind"] == "process-death").cloned())
        .unwrap_or_default();
    assert!(
        death["text"]
            .as_str()
            .is_some_and(|t| t.ends_with(": slave2")),
        "{death}"
    );
    // `teleop check` prints the same list; --require-certified makes it exit 1.
    let check = run_in(dir, "teleop", &["check", "run"]);
    assert!(
        check
            .stdout()
            .contains("  process-death: 1 process left no stats file")
            && check
                .stdout()
                .contains("  process-restart: 1 robot restarted"),
        "{}",
        check.describe()
    );
    let strict = run_in(dir, "teleop", &["check", "--require-certified", "run"]);
    assert_eq!(strict.code(), 1, "{}", strict.describe());
    assert!(
        strict
            .stderr()
            .contains("process-death (1), process-restart (1)"),
        "{}",
        strict.describe()
    );
}

/// Under TOD, a slave stalled by SIGSTOP for 2 s is lost while stalled (TOD leaves
/// it out) and granted again after SIGCONT; while its loop was stopped its drive held
/// safely (recorded), and the run finishes with every process exiting 0.
#[test]
fn stalled_slave_is_lost_while_stopped_and_back_after() {
    let tmp = TempDir::new("fault-stop");
    let dir = tmp.path();
    let prefix = format!("t{}-stop", std::process::id());
    let flags = ["--protocol", "tod", "--duration", "7", "--quiet"];
    let tb = Testbed::start(dir, &prefix, 3, &flags);
    std::thread::sleep(Duration::from_millis(2500));
    tb.signal(Role::Slave(3), Signal::Stop);
    std::thread::sleep(Duration::from_millis(2000));
    tb.signal(Role::Slave(3), Signal::Cont);
    let results = tb.wait(Duration::from_secs(40));
    for role in [
        Role::Scheduler,
        Role::Master,
        Role::Slave(1),
        Role::Slave(2),
        Role::Slave(3),
    ] {
        expect_exit(&results, role, 0, 0);
    }
    assert_no_leftovers(&prefix);
    let log = read_grants(&dir.join("run"), 3);
    let g = log.records();
    let lost = lost_instants(&log, RobotId::Slave(3));
    assert!(
        (10..=22).contains(&lost.len()),
        "a 2 s stall is about 17 lost instants: {lost:?}"
    );
    let after = g
        .iter()
        .filter(|x| granted(x) == 3 && x.grant.k > lost[lost.len() - 1]);
    assert!(after.count() >= 3, "granted again after SIGCONT");
    let stats = read_json(&dir.join("run/slave3.stats.json"));
    let holds = stats["safe_holds"].as_array().expect("safe_holds");
    assert_eq!(holds.len(), 1, "{holds:?}");
    let (from, to) = (holds[0]["from"].as_f64(), holds[0]["to"].as_f64());
    assert!(
        from.zip(to)
            .is_some_and(|(f, t)| t - f > 1.0 && t - f < 2.5),
        "{holds:?}"
    );
    let (_, rows) = read_csv(&dir.join("run/slave3.trace.csv"));
    assert_eq!(
        rows.len(),
        7001,
        "the stalled steps are integrated, not skipped"
    );
    let check = run_in(dir, "teleop", &["check", "run"]);
    assert_eq!(check.code(), 0, "{}", check.describe());
}

/// The scheduler killed: every robot holds safely after the link timeout, records
/// when, and exits with code 3 once the 1 s grace period is over, long before the
/// run's end; its trace and stats are written; `teleop check` lists the scheduler's
/// death and the robots' safe holds among the broken assumptions.
#[test]
fn killed_scheduler_sends_robots_to_safe_hold_then_exit() {
    let tmp = TempDir::new("fault-scheduler");
    let dir = tmp.path();
    let prefix = format!("t{}-sched", std::process::id());
    let started = Instant::now();
    let tb = start_with_short_grace(dir, &prefix);
    std::thread::sleep(Duration::from_millis(2500));
    tb.signal(Role::Scheduler, Signal::Kill);
    let results = tb.wait(Duration::from_secs(40));
    assert!(
        started.elapsed() < Duration::from_secs(10),
        "robots left after {:?}",
        started.elapsed()
    );
    expect_exit(&results, Role::Scheduler, 0, -1);
    for role in [Role::Master, Role::Slave(1), Role::Slave(2)] {
        expect_exit(&results, role, 0, 3);
        let stats = read_json(&dir.join(format!("run/{role}.stats.json")));
        assert_eq!(stats["ended"], "link-lost");
        let holds = stats["safe_holds"].as_array().expect("safe_holds");
        assert_eq!(holds.len(), 1, "{role}: {holds:?}");
        assert!(holds[0]["to"].is_null(), "{role}: never came back");
        let from = holds[0]["from"].as_f64().expect("from");
        let steps = stats["steps"].as_i64().expect("steps");
        // Held for the grace period (1 s) and then left.
        assert!(
            (steps as f64 * 1e-3 - from - 1.0).abs() < 0.01,
            "{role}: held from {from} s, left at step {steps}"
        );
        let (h, rows) = read_csv(&dir.join(format!("run/{role}.trace.csv")));
        assert_eq!(
            rows.len() as i64,
            steps,
            "{role}: every step run is written"
        );
        // Safe hold: damping and gravity compensation bring the arm to rest.
        let dq = h
            .iter()
            .position(|c| c.starts_with("dq"))
            .expect("dq column");
        let last = &rows[rows.len() - 1];
        assert!(
            last[dq].abs() < 0.05 && last[dq + 1].abs() < 0.05,
            "{role}: still moving at the end of its safe hold: {last:?}"
        );
    }
    // grants.csv is written as the run goes: what was final a second before the kill
    // is there, every line whole.
    let g = read_grants(&dir.join("run"), 2);
    let lines = g.records().len();
    assert!(lines >= 12, "{lines} lines of grants.csv survive");
    run_in(dir, "scheduler", &["cleanup", "--prefix", &prefix]).expect_code(0);
    assert_no_leftovers(&prefix);

    // `teleop check` holds the short log to account up to its last whole line, even
    // with the last line cut mid-write, and checks that every robot held safely.
    let check = run_in(dir, "teleop", &["check", "run"]);
    assert_eq!(check.code(), 0, "{}", check.describe());
    assert!(
        check.stdout().contains("note  no scheduler.stats.json")
            && check
                .stdout()
                .contains("ok    safe hold after the scheduler died"),
        "{}",
        check.describe()
    );
    // Not merged: the list comes from the files, the scheduler's death and every
    // robot's safe hold among it.
    assert!(
        check.stdout().contains(
            "  process-death: 1 process left no stats file (killed, or never started): scheduler"
        ) && check
            .stdout()
            .contains("  safe-hold: 3 safe holds (master, slave1, slave2)"),
        "{}",
        check.describe()
    );
    let path = dir.join("run/grants.csv");
    let text = std::fs::read_to_string(&path).expect("grants.csv");
    std::fs::write(&path, &text[..text.len() - 7]).expect("cut grants.csv");
    let check = run_in(dir, "teleop", &["check", "run"]);
    assert_eq!(check.code(), 0, "{}", check.describe());
    let whole = format!("{} instants", lines - 1);
    assert!(check.stdout().contains(&whole), "{}", check.describe());
    // A robot that ran on to its end with no scheduler is caught.
    let stats = dir.join("run/slave2.stats.json");
    let text = std::fs::read_to_string(&stats).expect("stats");
    std::fs::write(&stats, text.replace("\"link-lost\"", "\"finished\"")).expect("write");
    let check = run_in(dir, "teleop", &["check", "run"]);
    assert_eq!(check.code(), 1, "{}", check.describe());
    assert!(
        check
            .stdout()
            .contains("FAIL  safe hold after the scheduler died: slave2 ended `finished`"),
        "{}",
        check.describe()
    );
}

/// The master killed: the slaves hold safely and leave after the grace period, and
/// the scheduler, with every robot lost for the grace period, stops too (exit 3)
/// and still writes grants.csv.
#[test]
fn killed_master_sends_slaves_to_safe_hold_and_scheduler_gives_up() {
    let tmp = TempDir::new("fault-master");
    let dir = tmp.path();
    let prefix = format!("t{}-master", std::process::id());
    let tb = start_with_short_grace(dir, &prefix);
    std::thread::sleep(Duration::from_millis(2500));
    tb.signal(Role::Master, Signal::Kill);
    let results = tb.wait(Duration::from_secs(40));
    expect_exit(&results, Role::Master, 0, -1);
    expect_exit(&results, Role::Slave(1), 0, 3);
    expect_exit(&results, Role::Slave(2), 0, 3);
    expect_exit(&results, Role::Scheduler, 0, 3);
    let g = read_grants(&dir.join("run"), 2);
    let lost_m = lost_instants(&g, RobotId::Master);
    assert!(!lost_m.is_empty(), "the master is marked lost");
    let instants = g.records().len();
    assert!(
        instants < 100,
        "the scheduler stopped early: {instants} instants"
    );
    let stats = read_json(&dir.join("run/slave1.stats.json"));
    assert_eq!(stats["ended"], "link-lost");
    assert_no_leftovers(&prefix);
}

/// With faults injected (an outage of slave 2, 5 % loss, 2 % delay spikes past MAD)
/// the lockstep testbed still equals `teleop sim` bit for bit: the faults are drawn
/// and applied identically, and both summaries list the same broken assumptions.
#[test]
fn lockstep_with_faults_equals_sim() {
    let tmp = TempDir::new("fault-lockstep");
    let dir = tmp.path();
    let prefix = format!("t{}-flock", std::process::id());
    let faults = [
        "--outage",
        "2:1:2.5",
        "--loss",
        "0.05",
        "--spike",
        "0.02:0.35",
        "--fault-seed",
        "4",
        "--duration",
        "4",
    ];
    let mut flags = vec!["--clock", "lockstep", "--quiet"];
    flags.extend(faults);
    let results = Testbed::start(dir, &prefix, 3, &flags).wait(Duration::from_secs(60));
    expect_all_ok(&results);
    assert_no_leftovers(&prefix);
    let mut sim = vec!["sim", "--out", "sim", "--quiet"];
    sim.extend(faults);
    run_in(dir, "teleop", &sim).expect_code(0);
    run_in(dir, "teleop", &["merge", "run"]).expect_code(0);
    for file in ["trace.csv", "grants.csv"] {
        let a = std::fs::read(dir.join("sim").join(file)).expect("sim");
        let b = std::fs::read(dir.join("run").join(file)).expect("run");
        assert!(a == b, "{file} differs from teleop sim's");
    }
    let a = read_json(&dir.join("sim/summary.json"));
    let b = read_json(&dir.join("run/summary.json"));
    assert_eq!(a["faults"], b["faults"]);
    assert!(a["faults"]["lost_packets"].as_u64().is_some_and(|n| n > 0));
    // The merged run broke the assumptions the simulator's did, counted alike (no
    // death, restart or overrun in lockstep).
    assert_eq!(a["certificate_assumptions"], b["certificate_assumptions"]);
    let list = broken(&b);
    assert_eq!(
        count_of(&list, "lost-packet"),
        b["faults"]["lost_packets"].as_u64().unwrap_or(0)
    );
    assert_eq!(count_of(&list, "outage"), 1, "{list:?}");
    assert_eq!(b["faults"]["outside_certified"], true);
    assert!(
        a["faults"]["safe_holds"][0]["robot"] == "slave2",
        "{}",
        a["faults"]
    );
}

/// The simulator with an outage of slave 2 on [5, 8) s: slave 2 is lost three
/// instants in and never granted while lost, holds safely from the link timeout on
/// until the link is back, and the formation converges again afterwards; the run
/// is outside the certificate, listing exactly the outage (2.8 s) and the hold.
#[test]
fn sim_outage_drops_the_slave_and_the_team_reconverges() {
    let tmp = TempDir::new("fault-sim-outage");
    let dir = tmp.path();
    run_in(
        dir,
        "teleop",
        &["sim", "--outage", "2:5:8", "--out", "run", "--quiet"],
    )
    .expect_code(0);
    let log = read_grants(&dir.join("run"), 3);
    let lost = lost_instants(&log, RobotId::Slave(2));
    assert_eq!(lost, (52..80).collect::<Vec<_>>(), "s_k in [5.2, 8.0)");
    assert!(
        log.records()
            .iter()
            .all(|x| !(granted(x) == 2 && (50..80).contains(&x.grant.k)))
    );
    let s = read_json(&dir.join("run/summary.json"));
    let holds = &s["faults"]["safe_holds"];
    assert_eq!(holds.as_array().map(Vec::len), Some(1), "{holds}");
    assert_eq!(holds[0]["robot"], "slave2");
    let (from, to) = (
        holds[0]["spans"][0]["from"].as_f64().expect("from"),
        holds[0]["spans"][0]["to"].as_f64().expect("to"),
    );
    // Last delivery before the outage lands by 4.9 + MAD; the hold starts
    // timeout·h + MAD = 0.4 s of silence later, and ends with the first delivery.
    assert!(
        (5.3..5.5).contains(&from) && (8.0..8.11).contains(&to),
        "{from}..{to}"
    );
    // An outage and a safe hold: outside the certificate, with their times.
    assert_eq!(
        broken(&s),
        [("outage".to_string(), 1), ("safe-hold".to_string(), 1)]
    );
    assert_eq!(s["certificate_assumptions"][0]["total_time"], 2.8);
    let held = s["certificate_assumptions"][1]["total_time"].as_f64();
    assert!(
        held.is_some_and(|h| (h - (to - from)).abs() < 1e-6),
        "{held:?}"
    );
    assert_eq!(s["faults"]["outside_certified"], true);
    // The report lists the outage and the hold, and the assumptions they broke.
    run_in(dir, "teleop", &["report", "run"]).expect_code(0);
    let md = std::fs::read_to_string(dir.join("run/report.md")).expect("report.md");
    assert!(
        md.contains("| slave2 lost (instants 52 to 80) | 5.2 s to 8 s |")
            && md.contains("| slave2 in safe hold |")
            && md.contains("**Outside the certificate**")
            && md.contains("| `outage` | 1 | 2.8 | 1 outage (slave2), 2.8 s in all"),
        "{md}"
    );
    let max_err = s["max_error_last_second"].as_array().expect("errors");
    assert!(
        max_err.iter().all(|e| e.as_f64().is_some_and(|e| e < 1e-3)),
        "{max_err:?}"
    );
}

/// Loss and spikes in the simulator: a lost packet is never applied, a spike past
/// MAD flags the run as outside the certified assumptions, and arrivals still keep
/// their order; `certificate_assumptions` counts every lost packet and every instant
/// past MAD, `teleop check` prints them and exits 0, and with `--require-certified`
/// `teleop check` and `teleop sim` exit 1 naming them.
#[test]
fn sim_loss_and_spikes_are_counted_and_keep_order() {
    let tmp = TempDir::new("fault-sim-loss");
    let dir = tmp.path();
    run_in(
        dir,
        "teleop",
        &[
            "sim", "--loss", "0.1", "--spike", "0.05:0.3", "--out", "run", "--quiet",
        ],
    )
    .expect_code(0);
    // The typed reader refuses any fault but loss, spike and none.
    let grants = read_grants(&dir.join("run"), 3);
    let mut last_t = i64::MIN;
    let (mut lost, mut spikes) = (0, 0);
    for r in grants.records() {
        match r.grant.fault {
            Fault::Loss => {
                lost += 1;
                assert!(r.sent_ns.is_none(), "lost yet applied: {r:?}");
                continue;
            }
            Fault::Spike => {
                spikes += 1;
                assert!((r.delay() - 0.3).abs() < 1e-12, "{r:?}");
            }
            Fault::None => {}
        }
        assert!(r.grant.arrival_ns >= last_t, "reordered: {r:?}");
        last_t = r.grant.arrival_ns;
    }
    let s = read_json(&dir.join("run/summary.json"));
    assert_eq!(s["faults"]["lost_packets"], lost);
    assert_eq!(s["faults"]["delay_spikes"], spikes);
    assert!(lost > 5 && spikes > 3, "{lost} lost, {spikes} spikes");
    assert_eq!(s["faults"]["outside_certified"], true);
    assert!(
        s["grants"]["max_effective_delay"]
            .as_f64()
            .is_some_and(|d| d >= 0.3)
    );
    // Listed with their counts: every lost packet, and every instant that took
    // effect past MAD (a spike, or one queued behind it), counted here from grants.csv.
    let past_mad = grants
        .records()
        .iter()
        .filter(|r| r.grant.fault != Fault::Loss)
        .filter(|r| r.sent_ns.unwrap_or(r.grant.arrival_ns) - r.grant.s_k_ns > 100_000_000)
        .count() as u64;
    assert!(
        past_mad >= spikes as u64,
        "{past_mad} past MAD, {spikes} spikes"
    );
    let list = broken(&s);
    assert_eq!(count_of(&list, "lost-packet"), lost as u64, "{list:?}");
    assert_eq!(count_of(&list, "delay-past-mad"), past_mad, "{list:?}");
    // Exit 0 with the list printed; --require-certified turns it into exit 1, each
    // assumption named.
    let check = run_in(dir, "teleop", &["check", "run"]).expect_code(0);
    assert!(
        check
            .stdout()
            .contains(&format!("  lost-packet: {lost} transmissions lost")),
        "{}",
        check.describe()
    );
    let strict = run_in(dir, "teleop", &["check", "--require-certified", "run"]);
    assert_eq!(strict.code(), 1, "{}", strict.describe());
    assert!(
        strict.stderr().contains(&format!(
            "delay-past-mad ({past_mad}), lost-packet ({lost})"
        )),
        "{}",
        strict.describe()
    );
    let sim = run_in(
        dir,
        "teleop",
        &[
            "sim",
            "--loss",
            "0.1",
            "--out",
            "again",
            "--quiet",
            "--require-certified",
        ],
    );
    assert_eq!(sim.code(), 1, "{}", sim.describe());
    assert!(
        sim.stderr()
            .contains("teleop sim --require-certified: the run broke"),
        "{}",
        sim.describe()
    );
    assert!(
        dir.join("again/summary.json").is_file(),
        "written all the same"
    );
}

/// A clean run breaks no assumption: the list is empty, `outside_certified` false,
/// `teleop check` prints "none", and with `--require-certified` `teleop check` and
/// `teleop sim` exit 0.
#[test]
fn a_clean_run_breaks_no_assumption() {
    let tmp = TempDir::new("fault-sim-clean");
    let dir = tmp.path();
    run_in(
        dir,
        "teleop",
        &["sim", "--out", "run", "--quiet", "--require-certified"],
    )
    .expect_code(0);
    let s = read_json(&dir.join("run/summary.json"));
    assert_eq!(broken(&s), []);
    assert_eq!(s["faults"]["outside_certified"], false);
    let check = run_in(dir, "teleop", &["check", "--require-certified", "run"]).expect_code(0);
    assert!(
        check
            .stdout()
            .contains("\ncertificate assumptions broken: none\ncertification: certified\n"),
        "{}",
        check.describe()
    );
    // A configuration that is not certified (h = 2 s, past the largest certified
    // 0.45 s) fails --require-certified whatever the run broke.
    let sim = run_in(
        dir,
        "teleop",
        &[
            "sim",
            "--sampling",
            "2",
            "--out",
            "uncertified",
            "--quiet",
            "--require-certified",
        ],
    );
    assert_eq!(sim.code(), 1, "{}", sim.describe());
    assert!(
        sim.stderr()
            .contains("its configuration is not certified (simulated anyway)"),
        "{}",
        sim.describe()
    );
    let check = run_in(
        dir,
        "teleop",
        &["check", "--require-certified", "uncertified"],
    );
    assert_eq!(check.code(), 1, "{}", check.describe());
    assert!(
        check.stdout().contains("\ncertification: not-certified\n")
            && check
                .stderr()
                .contains("its configuration is not certified (simulated anyway)"),
        "{}",
        check.describe()
    );
}

/// Every process of a run SIGKILLed mid-run: a new run on the same prefix starts
/// cleanly (dead-node cleanup) and leaves nothing behind.
#[test]
fn a_new_run_starts_cleanly_after_every_process_was_killed() {
    let tmp = TempDir::new("fault-crash-restart");
    let dir = tmp.path();
    let prefix = format!("t{}-crash", std::process::id());
    let mut tb = Testbed::start(
        dir,
        &prefix,
        2,
        &["--slaves", "2", "--duration", "20", "--quiet"],
    );
    std::thread::sleep(Duration::from_millis(1500));
    for p in &mut tb.procs {
        let _ = p.child.kill();
    }
    let killed = tb.wait(Duration::from_secs(10));
    assert!(
        killed
            .iter()
            .all(|r| r.code.is_none() && r.signal.is_some()),
        "{killed:?}"
    );
    assert!(
        !services_of_run(&prefix).is_empty(),
        "SIGKILL leaves the run's services for the next run to clean"
    );
    std::fs::remove_dir_all(dir.join("run")).expect("clear the run directory");
    let flags = [
        "--slaves",
        "2",
        "--clock",
        "lockstep",
        "--duration",
        "1",
        "--quiet",
    ];
    let results = Testbed::start(dir, &prefix, 2, &flags).wait(Duration::from_secs(60));
    expect_all_ok(&results);
    assert_no_leftovers(&prefix);
}

pub(crate) fn repo_root() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("the tests crate sits in the workspace")
        .to_path_buf()
}

/// Starts `scripts/run.sh` with `args`; returns the child and its run directory.
pub(crate) fn run_sh(
    dir: &Path,
    prefix: &str,
    args: &[&str],
) -> (std::process::Child, std::path::PathBuf) {
    let out = dir.join("run");
    // A test run started in the background (CI's, say) inherits SIGINT ignored, and
    // a shell cannot trap a signal ignored on entry: give run.sh the default back.
    let child = std::process::Command::new("env")
        .args(["--default-signal=INT,TERM", "bash"])
        .arg(repo_root().join("scripts/run.sh"))
        .args(["--prefix", prefix, "--out"])
        .arg(&out)
        .args(["--no-report", "--quiet"])
        .args(args)
        .env("IOX2_LOG_LEVEL", "Warn")
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("start run.sh");
    (child, out)
}

/// Waits (bounded) for `child`, killing it at `limit`; returns what it printed.
pub(crate) fn finish(mut child: std::process::Child, limit: Duration) -> Run {
    let deadline = Instant::now() + limit;
    while child.try_wait().ok().flatten().is_none() {
        if Instant::now() > deadline {
            let _ = child.kill();
            break;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    Run {
        command: "scripts/run.sh".into(),
        output: child.wait_with_output().expect("wait run.sh"),
    }
}

/// Until every process of run `prefix` is up (each has its iceoryx2 node).
pub(crate) fn wait_for_pids(prefix: &str, count: usize) -> Vec<(String, u32)> {
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        let out = std::process::Command::new("pgrep")
            .args(["-a", "-f", &format!("prefix {prefix} ")])
            .output()
            .expect("pgrep");
        let found: Vec<(String, u32)> = String::from_utf8_lossy(&out.stdout)
            .lines()
            .filter(|l| !l.contains("run.sh"))
            .filter_map(|l| {
                let (pid, cmd) = l.split_once(' ')?;
                Some((cmd.to_string(), pid.parse().ok()?))
            })
            .collect();
        if found.len() >= count {
            return found;
        }
        assert!(
            Instant::now() < deadline,
            "processes of {prefix}: {found:?}"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// Ctrl-C on `scripts/run.sh`: every process flushes and leaves, the script exits
/// 130, the run directory holds what they recorded, and nothing of the run is left
/// in shared memory or /tmp/iceoryx2.
#[test]
fn run_sh_interrupted_leaves_nothing_behind() {
    let tmp = TempDir::new("fault-run-sh-int");
    let prefix = format!("t{}-runsh-int", std::process::id());
    let (child, out) = run_sh(tmp.path(), &prefix, &["--duration", "30"]);
    wait_for_pids(&prefix, 5);
    std::thread::sleep(Duration::from_millis(2000));
    let ok = std::process::Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .is_ok_and(|s| s.success());
    assert!(ok, "kill -INT run.sh");
    finish(child, Duration::from_secs(60)).expect_code(130);
    assert_no_leftovers(&prefix);
    let tmp_left: Vec<String> = std::fs::read_dir("/tmp/iceoryx2")
        .map(|rd| {
            rd.filter_map(|e| e.ok()?.file_name().into_string().ok())
                .filter(|n| n.contains(&prefix))
                .collect()
        })
        .unwrap_or_default();
    assert!(tmp_left.is_empty(), "{tmp_left:?}");
    let stats = read_json(&out.join("master.stats.json"));
    assert_eq!(stats["ended"], "stopped");
    let summary = read_json(&out.join("summary.json"));
    assert!(summary["processes"]["scheduler"].is_object(), "{summary}");
}

/// A slave SIGKILLed under `scripts/run.sh`: the run goes on without it, run.sh
/// names the dead process, exits 1, and still merges what the others recorded; its
/// last lines list the death among the certificate's broken assumptions.
#[test]
fn run_sh_names_a_dead_slave_and_gathers_the_rest() {
    let tmp = TempDir::new("fault-run-sh-kill");
    let prefix = format!("t{}-runsh-kill", std::process::id());
    let (child, out) = run_sh(tmp.path(), &prefix, &["--duration", "5"]);
    let pids = wait_for_pids(&prefix, 5);
    std::thread::sleep(Duration::from_millis(1500));
    let (_, pid) = pids
        .iter()
        .find(|(cmd, _)| cmd.contains("slave --id 2 "))
        .expect("slave 2");
    let ok = std::process::Command::new("kill")
        .args(["-KILL", &pid.to_string()])
        .status()
        .is_ok_and(|s| s.success());
    assert!(ok);
    let run = finish(child, Duration::from_secs(60)).expect_code(1);
    assert!(
        run.stderr().contains("slave2 died by signal SIGKILL"),
        "{}",
        run.describe()
    );
    for role in ["master", "slave1", "slave3", "scheduler"] {
        let stats = read_json(&out.join(format!("{role}.stats.json")));
        assert!(stats.is_object(), "{role}");
    }
    let summary = read_json(&out.join("summary.json"));
    assert_eq!(summary["complete"], false);
    assert_eq!(
        summary["faults"]["outages"][0]["robot"], "slave2",
        "{summary}"
    );
    // Its last lines say which assumptions the run broke: slave 2's death among them.
    let list = broken(&summary);
    assert_eq!(count_of(&list, "process-death"), 1, "{list:?}");
    assert!(
        run.stdout().contains("  certificate assumptions broken: ")
            && run.stdout().contains(
                "    process-death: 1 process left no stats file (killed, or never started): slave2"
            ),
        "{}",
        run.describe()
    );
    assert_no_leftovers(&prefix);
}

/// `teleop check` passes on a simulator run and fails, naming the check and the
/// line, on each kind of tampering.
#[test]
fn check_catches_unaccounted_reordered_and_lost_grants() {
    let tmp = TempDir::new("fault-check");
    let dir = tmp.path();
    run_in(
        dir,
        "teleop",
        &["sim", "--out", "run", "--duration", "2", "--quiet"],
    )
    .expect_code(0);
    // teleop sim writes its scenario.toml too; written again here, whole.
    let shown = run_in(dir, "teleop", &["scenarios", "show", "free-motion"]).expect_code(0);
    let toml = shown.stdout().replace("duration = 20.0", "duration = 2.0");
    std::fs::write(dir.join("run/scenario.toml"), toml).expect("scenario.toml");
    let ok = run_in(dir, "teleop", &["check", "run"]);
    assert_eq!(ok.code(), 0, "{}", ok.describe());
    assert!(
        ok.stdout().contains("21 instants: 20 delivered"),
        "{}",
        ok.describe()
    );
    let grants = std::fs::read_to_string(dir.join("run/grants.csv")).expect("grants");
    let lines: Vec<&str> = grants.lines().collect();
    let tamper = |what: &str, edit: &dyn Fn(&mut Vec<String>), expect: &str| {
        let mut l: Vec<String> = lines.iter().map(|s| s.to_string()).collect();
        edit(&mut l);
        std::fs::write(dir.join("run/grants.csv"), l.join("\n") + "\n").expect("write");
        let r = run_in(dir, "teleop", &["check", "run"]);
        assert_eq!(r.code(), 1, "{what}: {}", r.describe());
        assert!(r.stdout().contains(expect), "{what}: {}", r.describe());
    };
    // Line 6 is k = 5, granted to slave 3 (RR 1, 2, 3, …).
    tamper(
        "granted while lost",
        &|l| l[6].push('3'),
        "FAIL  never a lost slave: k = 5: granted slave 3 while it was lost",
    );
    tamper(
        "applied before an older one",
        &|l| {
            let f: Vec<String> = l[6].split(',').map(str::to_string).collect();
            l[6] = format!("{},{},{},{},{},0.01,,", f[0], f[1], f[2], f[3], f[4]);
        },
        "FAIL  in order: k = 5: sent before k = 4",
    );
    tamper(
        "a missing instant",
        &|l| {
            l.remove(8);
        },
        "FAIL  accounted: line 9: k = 8 where 7 was expected",
    );
    tamper(
        "never applied",
        &|l| {
            let f: Vec<String> = l[6].split(',').map(str::to_string).collect();
            l[6] = format!("{},{},{},{},{},,,", f[0], f[1], f[2], f[3], f[4]);
        },
        "FAIL  accounted: k = 5: granted, due at t_k",
    );
}

/// A slave restarted with another scenario (a forgotten override) says hello while
/// the session runs: it is named and ignored, not allowed to end the session, and
/// told so by pid: it exits 2 naming both fingerprints, long before its join
/// timeout (it used to wait it out and exit 1); and
/// `grace = 0` (robots give up as soon as their link is lost) ends no healthy robot.
#[test]
fn a_stray_process_is_refused_without_ending_the_session() {
    let tmp = TempDir::new("fault-stray");
    let dir = tmp.path();
    let prefix = format!("t{}-stray", std::process::id());
    let shown = run_in(dir, "teleop", &["scenarios", "show", "free-motion"]).expect_code(0);
    let text = shown.stdout().replace("grace = 5.0\n", "grace = 0.0\n");
    std::fs::write(dir.join("nograce.toml"), text).expect("write scenario");
    let flags = ["--scenario", "nograce.toml", "--duration", "5", "--quiet"];
    let tb = Testbed::start(dir, &prefix, 3, &flags);
    std::thread::sleep(Duration::from_millis(1500));
    tb.signal(Role::Slave(2), Signal::Kill);
    std::thread::sleep(Duration::from_millis(300));
    let began = Instant::now();
    let stray = std::process::Command::new(teleop_tests::bin("slave"))
        .args(["--id", "2", "--prefix", &prefix, "--out", "stray"])
        .args(["--loss", "0.5", "--join-timeout", "20", "--quiet"])
        .current_dir(dir)
        .env("IOX2_LOG_LEVEL", "Warn")
        .output()
        .expect("stray slave");
    let said = String::from_utf8_lossy(&stray.stderr);
    assert_eq!(
        stray.status.code(),
        Some(2),
        "the stray one is refused: {said}"
    );
    assert!(said.contains("scenario fingerprint"), "{said}");
    assert!(
        began.elapsed() < Duration::from_secs(10),
        "{:?}",
        began.elapsed()
    );
    let results = tb.wait(Duration::from_secs(40));
    for r in &results {
        let expected = if r.role == Role::Slave(2) { -1 } else { 0 };
        assert_eq!(r.exit_code(), expected, "{}:\n{}", r.role, r.stderr());
    }
    let stats = read_json(&dir.join("run/scheduler.stats.json"));
    let refused = stats["refused"].as_array().expect("refused");
    assert_eq!(refused.len(), 1, "{refused:?}");
    assert!(
        refused[0]["reason"]
            .as_str()
            .is_some_and(|r| r.contains("fingerprint")),
        "{refused:?}"
    );
    assert_no_leftovers(&prefix);
}

/// The scheduler stalled by SIGSTOP for 2 s: every robot holds safely from the link
/// timeout on, resumes once the scheduler is back and has caught up, and the run ends
/// normally, converged, with every instant accounted for.
#[test]
fn stalled_scheduler_robots_hold_then_resume() {
    let tmp = TempDir::new("fault-sched-stop");
    let dir = tmp.path();
    let prefix = format!("t{}-sstop", std::process::id());
    let tb = Testbed::start(dir, &prefix, 3, &["--duration", "10", "--quiet"]);
    std::thread::sleep(Duration::from_millis(2300));
    tb.signal(Role::Scheduler, Signal::Stop);
    std::thread::sleep(Duration::from_millis(2000));
    tb.signal(Role::Scheduler, Signal::Cont);
    let results = tb.wait(Duration::from_secs(40));
    expect_all_ok(&results);
    for role in ["master", "slave1", "slave2", "slave3"] {
        let stats = read_json(&dir.join(format!("run/{role}.stats.json")));
        let holds = stats["safe_holds"].as_array().expect("safe_holds");
        assert_eq!(holds.len(), 1, "{role}: {holds:?}");
        let (from, to) = (holds[0]["from"].as_f64(), holds[0]["to"].as_f64());
        assert!(
            from.zip(to)
                .is_some_and(|(f, t)| t - f > 1.0 && t - f < 2.5),
            "{role}: {holds:?}"
        );
    }
    let check = run_in(dir, "teleop", &["check", "run"]);
    assert_eq!(check.code(), 0, "{}", check.describe());
    run_in(dir, "teleop", &["merge", "run"]).expect_code(0);
    let s = read_json(&dir.join("run/summary.json"));
    assert!(
        s["settling_time"].as_f64().is_some(),
        "converged again: {s}"
    );
}

/// A slave restarted into a lockstep session is told the session's clock and refuses
/// (exit 2, naming why); the scheduler, missing that slave's answer, gives up after
/// its timeout and stops the others, which flush and exit 0.
#[test]
fn lockstep_cannot_be_rejoined() {
    let tmp = TempDir::new("fault-lockstep-rejoin");
    let dir = tmp.path();
    let prefix = format!("t{}-lsrejoin", std::process::id());
    let flags = [
        "--clock",
        "lockstep",
        "--slaves",
        "2",
        "--duration",
        "3000",
        "--join-timeout",
        "3",
        "--quiet",
    ];
    let mut tb = Testbed::start(dir, &prefix, 2, &flags);
    std::thread::sleep(Duration::from_millis(1000));
    tb.signal(Role::Slave(2), Signal::Kill);
    std::thread::sleep(Duration::from_millis(200));
    tb.spawn_slave(2);
    let results = tb.wait(Duration::from_secs(40));
    let restarted = nth(&results, Role::Slave(2), 1);
    assert_eq!(restarted.code, Some(2), "{}", restarted.stderr());
    assert!(
        restarted
            .stderr()
            .contains("a lockstep session cannot be rejoined"),
        "{}",
        restarted.stderr()
    );
    expect_exit(&results, Role::Scheduler, 0, 1);
    expect_exit(&results, Role::Master, 0, 0);
    expect_exit(&results, Role::Slave(1), 0, 0);
    assert_no_leftovers(&prefix);
}

/// Whether process `pid` still runs (a zombie has ended).
fn running(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|s| {
        s.rsplit_once(") ")
            .is_some_and(|(_, rest)| !rest.starts_with('Z'))
    })
}

/// A robot that said hello and is SIGKILLed before every robot joined (slave 2 of
/// this run never starts) ends the join at once: the scheduler exits 1 naming it
/// within seconds, not after its join timeout (8 s here, 30 s by default).
#[test]
fn a_robot_killed_before_the_join_ends_it_at_once() {
    let tmp = TempDir::new("fault-join-dead");
    let dir = tmp.path();
    let prefix = format!("t{}-joindead", std::process::id());
    let flags = ["--slaves", "2", "--duration", "5", "--join-timeout", "8"];
    let tb = Testbed::start(dir, &prefix, 1, &[&flags[..], &["--quiet"]].concat());
    std::thread::sleep(Duration::from_millis(1500));
    let scheduler = tb
        .latest(Role::Scheduler)
        .map(|i| tb.procs[i].pid())
        .expect("scheduler");
    tb.signal(Role::Slave(1), Signal::Kill);
    let killed = Instant::now();
    while running(scheduler) && killed.elapsed() < Duration::from_secs(20) {
        std::thread::sleep(Duration::from_millis(20));
    }
    let took = killed.elapsed();
    let results = tb.wait(Duration::from_secs(40));
    let sched = nth(&results, Role::Scheduler, 0);
    assert!(
        took < Duration::from_secs(3),
        "the scheduler took {took:?}: {}",
        sched.stderr()
    );
    assert_eq!(sched.code, Some(1), "{}", sched.stderr());
    assert!(
        sched.stderr().contains("slave1 (pid ")
            && sched.stderr().contains("died before every robot joined"),
        "{}",
        sched.stderr()
    );
    let master = nth(&results, Role::Master, 0);
    assert!(!master.hung, "{}", master.stderr());
    expect_exit(&results, Role::Slave(1), 0, -1);
    assert_no_leftovers(&prefix);
}

/// iceoryx2's "No config file was loaded" warning stays out of every process's
/// stderr, even with a dead node without details on the machine (a process killed
/// while creating its node), which iceoryx2 would clean with its global
/// configuration: a process's stderr holds only what the testbed says.
#[test]
fn no_iceoryx2_config_warning_in_the_logs() {
    let tmp = TempDir::new("fault-no-config-warning");
    let dir = tmp.path();
    let prefix = format!("t{}-nowarn", std::process::id());
    // What such a node leaves in iceoryx2's default root: its directory and a
    // service tag, no details. Removed at the end (nothing else can remove it).
    struct Fake(std::path::PathBuf);
    impl Drop for Fake {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
    let fake = Fake(
        Path::new("/tmp/iceoryx2/nodes")
            .join(format!("9999999999999999999999{:011}", std::process::id())),
    );
    std::fs::create_dir_all(&fake.0).expect("fake node");
    std::fs::write(fake.0.join(format!("iox2_{:040}.service_tag", 0)), "")
        .expect("fake service tag");
    let tb = Testbed::start(dir, &prefix, 2, &["--slaves", "2", "--duration", "1"]);
    let results = tb.wait(Duration::from_secs(40));
    expect_all_ok(&results);
    for r in &results {
        assert!(
            !r.stderr().contains("No config file was loaded"),
            "{}:\n{}",
            r.role,
            r.stderr()
        );
    }
    let cleanup = run_in(dir, "scheduler", &["cleanup", "--prefix", &prefix]).expect_code(0);
    assert!(
        !cleanup.stderr().contains("No config file"),
        "{}",
        cleanup.describe()
    );
    assert_no_leftovers(&prefix);
}

/// A SIGKILLed launcher (`scripts/run.sh`, a 30 s run) leaves no process running
/// unmonitored: each gets SIGTERM from the kernel, stops as on Ctrl-C within a few
/// seconds, and writes its stats.
#[test]
fn a_killed_launcher_stops_its_processes_cleanly() {
    let tmp = TempDir::new("fault-launcher-kill");
    let prefix = format!("t{}-lkill", std::process::id());
    let (child, out) = run_sh(tmp.path(), &prefix, &["--duration", "30"]);
    let pids = wait_for_pids(&prefix, 5);
    std::thread::sleep(Duration::from_millis(2000));
    let ok = std::process::Command::new("kill")
        .args(["-KILL", &child.id().to_string()])
        .status()
        .is_ok_and(|s| s.success());
    assert!(ok, "kill -KILL the launcher");
    finish(child, Duration::from_secs(5));
    let deadline = Instant::now() + Duration::from_secs(8);
    while pids.iter().any(|(_, p)| running(*p)) && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(50));
    }
    let left: Vec<&(String, u32)> = pids.iter().filter(|(_, p)| running(*p)).collect();
    for (_, p) in &left {
        let _ = std::process::Command::new("kill")
            .args(["-KILL", &p.to_string()])
            .status();
    }
    assert!(
        left.is_empty(),
        "still running after the launcher died: {left:?}"
    );
    for role in ["scheduler", "master", "slave1", "slave2", "slave3"] {
        let stats = read_json(&out.join(format!("{role}.stats.json")));
        assert!(stats.is_object(), "{role}");
    }
    let master = read_json(&out.join("master.stats.json"));
    assert_eq!(master["ended"], "stopped", "{master}");
    assert_no_leftovers(&prefix);
}

/// A live session owns its prefix: a second scheduler on it is refused (exit 2,
/// naming the live scheduler's pid) before it creates a port or its run directory,
/// a second master likewise, and the live run finishes untouched.
#[test]
fn a_second_run_on_a_live_prefix_is_refused() {
    let tmp = TempDir::new("fault-prefix-owned");
    let dir = tmp.path();
    let prefix = format!("t{}-owned", std::process::id());
    let tb = Testbed::start(dir, &prefix, 3, &["--duration", "4", "--quiet"]);
    std::thread::sleep(Duration::from_millis(1000));
    let live = tb
        .latest(Role::Scheduler)
        .map(|i| tb.procs[i].pid())
        .expect("scheduler");
    let second = |name: &str, extra: &[&str]| {
        std::process::Command::new(teleop_tests::bin(name))
            .args(extra)
            .args(["--prefix", &prefix, "--out", "second", "--quiet"])
            .args(["--join-timeout", "2"])
            .current_dir(dir)
            .env("IOX2_LOG_LEVEL", "Warn")
            .output()
            .expect("second process")
    };
    let sched = second("scheduler", &[]);
    let err = String::from_utf8_lossy(&sched.stderr);
    assert_eq!(sched.status.code(), Some(2), "{err}");
    assert!(
        err.contains(&format!("the scheduler of a live run is pid {live}")),
        "{err}"
    );
    assert!(!dir.join("second").exists(), "nothing written");
    let master = second("master", &[]);
    let err = String::from_utf8_lossy(&master.stderr);
    assert_ne!(master.status.code(), Some(0), "{err}");
    assert!(err.contains("the master of a live run is pid"), "{err}");
    let results = tb.wait(Duration::from_secs(40));
    expect_all_ok(&results);
    let stats = read_json(&dir.join("run/scheduler.stats.json"));
    assert_eq!(
        stats["rejoins"].as_array().map(Vec::len),
        Some(0),
        "{stats}"
    );
    assert_no_leftovers(&prefix);
}

/// A delivery due at the robots' last step (constant T_k = h, so t_k of k = 19 is the
/// end of a 2 s run) is sent ahead, at its grant, and takes effect at that last step
/// in every receiver, as in the simulator (sent only once that step had come, as it
/// was before deliveries went ahead, it reached some robots and not others); the
/// instant after it (t_k past the end) is due after the end and never sent; the
/// master applied exactly the deliveries grants.csv calls sent, and `teleop check`
/// counts one due after the end.
#[test]
fn a_delivery_due_at_the_end_is_not_marked_applied_after_it() {
    let tmp = TempDir::new("fault-due-at-end");
    let dir = tmp.path();
    let prefix = format!("t{}-dueend", std::process::id());
    let shown = run_in(dir, "teleop", &["scenarios", "show", "free-motion"]).expect_code(0);
    let paper = "[delay]\nmodel = \"paper\"\noffset = 0.04\namplitude = 0.06\n";
    let text = shown
        .stdout()
        .replace(paper, "[delay]\nmodel = \"constant\"\nvalue = 0.1\n");
    assert!(text.contains("value = 0.1"), "{text}");
    std::fs::write(dir.join("at-end.toml"), text).expect("write scenario");
    let flags = [
        "--scenario",
        "at-end.toml",
        "--slaves",
        "2",
        "--duration",
        "2",
    ];
    let tb = Testbed::start(dir, &prefix, 2, &[&flags[..], &["--quiet"]].concat());
    let results = tb.wait(Duration::from_secs(40));
    expect_all_ok(&results);
    assert_no_leftovers(&prefix);
    let log = read_grants(&dir.join("run"), 2);
    let end = 2_000_000_000;
    let at_end = log
        .records()
        .iter()
        .find(|r| r.grant.arrival_ns == end)
        .expect("a grant due at the end");
    assert!(at_end.sent_ns.is_some_and(|s| s < end), "{at_end:?}");
    for role in ["master", "slave1", "slave2"] {
        let (_, rows) = teleop_tests::read_csv(&dir.join(format!("run/{role}.deliveries.csv")));
        let last = rows.iter().find(|r| r[0] as u64 == at_end.grant.k);
        assert_eq!(
            last.map(|r| r[4] as i64),
            Some(end),
            "{role}: k = {}",
            at_end.grant.k
        );
    }
    let after = log.records().iter().filter(|r| r.grant.arrival_ns > end);
    assert!(
        after.clone().all(|r| r.sent_ns.is_none()),
        "due after the end"
    );
    assert_eq!(after.count(), 1);
    let applied: Vec<i64> = log.records().iter().filter_map(|r| r.sent_ns).collect();
    assert!(applied.iter().all(|a| *a < end), "{applied:?}");
    let master = read_json(&dir.join("run/master.stats.json"));
    assert_eq!(
        master["deliveries"].as_u64(),
        Some(applied.len() as u64),
        "{master}"
    );
    let check = run_in(dir, "teleop", &["check", "run"]);
    assert_eq!(check.code(), 0, "{}", check.describe());
    assert!(
        check.stdout().contains("1 due after the end"),
        "{}",
        check.describe()
    );
}

/// A run directory on a filesystem too small for the run (a 400 KiB tmpfs, mounted
/// in a mount namespace of the test's own that vanishes with it): no process panics
/// (exit 1, never 101, even with its log on the full disk), run.sh says the run
/// directory is full and exits 1, no stats file is left empty or cut (each is whole
/// JSON or absent), and a trace that could not be written whole is `.partial`, never
/// a short `.trace.csv`; nothing is left in shared memory.
#[test]
fn a_full_run_directory_is_reported_and_nothing_is_half_written() {
    let tmp = TempDir::new("fault-full");
    let dir = tmp.path();
    let prefix = format!("t{}-full", std::process::id());
    let tiny = dir.join("tiny");
    std::fs::create_dir(&tiny).expect("mount point");
    // SAFETY: geteuid has no preconditions and cannot fail.
    let root = unsafe { libc::geteuid() } == 0;
    let mut cmd = std::process::Command::new("unshare");
    if !root {
        cmd.arg("--map-root-user");
    }
    // run.sh on the tmpfs, then a copy of what it left, taken before the namespace
    // (and the tmpfs) goes.
    let script = r#"mount -t tmpfs -o size=400k tmpfs "$1" || exit 99
tiny=$1 copy=$2; shift 2
env --default-signal=INT,TERM bash "$@"; rc=$?
cp -a "$tiny/run" "$copy"; exit $rc"#;
    let copy = dir.join("copy");
    let output = cmd
        .args([
            "--mount",
            "--propagation",
            "private",
            "sh",
            "-c",
            script,
            "sh",
        ])
        .arg(&tiny)
        .arg(&copy)
        .arg(repo_root().join("scripts/run.sh"))
        .args(["--prefix", &prefix, "--out"])
        .arg(tiny.join("run"))
        .args([
            "--no-report",
            "--quiet",
            "--clock",
            "lockstep",
            "--duration",
            "2",
        ])
        .env("IOX2_LOG_LEVEL", "Warn")
        .output()
        .expect("unshare");
    let r = Run {
        command: format!("unshare … scripts/run.sh --prefix {prefix} (400 KiB tmpfs)"),
        output,
    };
    assert_eq!(r.code(), 1, "{}", r.describe());
    let err = r.stderr();
    assert!(
        err.contains("is full (") && !err.contains("101"),
        "{}",
        r.describe()
    );
    assert!(err.contains("exited with status 1"), "{}", r.describe());
    assert_no_leftovers(&prefix);
    assert!(
        std::fs::read_dir(&tiny).map_or(0, |d| d.count()) == 0,
        "the tmpfs went with the namespace"
    );
    let mut partial = 0;
    for role in ["master", "slave1", "slave2", "slave3", "scheduler"] {
        let stats = copy.join(format!("{role}.stats.json"));
        if stats.exists() {
            let text = std::fs::read_to_string(&stats).expect("stats");
            serde_json::from_str::<serde_json::Value>(&text)
                .unwrap_or_else(|e| panic!("{role}.stats.json is cut ({e}): {text:?}"));
        }
        if role == "scheduler" {
            continue;
        }
        let trace = copy.join(format!("{role}.trace.csv"));
        if trace.exists() {
            let rows = std::fs::read_to_string(&trace)
                .expect("trace")
                .lines()
                .count();
            assert_eq!(rows, 2002, "{role}.trace.csv is short and not marked");
        } else {
            assert!(copy.join(format!("{role}.trace.csv.partial")).exists());
            partial += 1;
        }
    }
    assert!(partial > 0, "400 KiB cannot hold four traces");
}

/// Every robot's trace file, made a link to /dev/full (a disk full for that file
/// alone), fails to write: each robot still writes its stats whole and exits 1
/// naming the full filesystem, the trace is renamed `.partial`, and `teleop merge`
/// says which trace is missing and why.
#[test]
fn a_trace_that_cannot_be_written_is_marked_partial() {
    let tmp = TempDir::new("fault-partial");
    let dir = tmp.path();
    let prefix = format!("t{}-partial", std::process::id());
    let out = dir.join("run");
    std::fs::create_dir(&out).expect("run dir");
    std::os::unix::fs::symlink("/dev/full", out.join("slave1.trace.csv")).expect("link");
    let (child, _) = run_sh(dir, &prefix, &["--clock", "lockstep", "--duration", "2"]);
    let r = finish(child, Duration::from_secs(120));
    assert_eq!(r.code(), 1, "{}", r.describe());
    let err = r.stderr();
    assert!(
        err.contains("slave1 exited with status 1")
            && err.contains("slave1: trace: No space left on device")
            && err.contains("slave1.trace.csv.partial")
            && err.contains("the run directory's filesystem is full"),
        "{}",
        r.describe()
    );
    assert!(!out.join("slave1.trace.csv").exists());
    assert!(out.join("slave1.trace.csv.partial").is_symlink());
    let stats = read_json(&out.join("slave1.stats.json"));
    assert_eq!(stats["steps"], 2001, "{stats}");
    let merge = run_in(dir, "teleop", &["merge", "run"]);
    assert!(
        merge.code() == 1
            && merge
                .stdout()
                .contains("its writer failed and left slave1.trace.csv.partial"),
        "{}",
        merge.describe()
    );
    assert_no_leftovers(&prefix);
}
