//! `teleop check RUN_DIR`: the invariants every testbed run must keep, checked from
//! what its processes wrote, faults or not. The soak test ends with it; a researcher
//! can run it on any run directory.
//!
//! Checks (each printed as `ok` or `FAIL` with the first offending line):
//! - **accounted**: `grants.csv` has one line per sampling instant s_k ≤ duration, k
//!   contiguous from 0, and each line is granted to a slave, ungranted (no slave was
//!   live), lost by fault injection, or delivered;
//! - **in order**: effective arrivals t_k ≥ s_k + T_k never decrease with k, and no
//!   delivery was sent before an older one;
//! - **sent at or after t_k** (the simulator and lockstep, where a delivery is sent
//!   when it lands): none was sent before its effective arrival;
//! - **applied at or after t_k** (real time, where the scheduler sends ahead of t_k):
//!   in every receiver's `<role>.deliveries.csv`, k increases, no delivery took
//!   effect before its t_k, and none before an older one; the note line counts the
//!   late ones (received after t_k, or the loop behind);
//! - **never a lost slave**: no instant is granted to a slave the network counted as
//!   lost at it;
//! - **round-robin order** (RR only): consecutive grants follow the cyclic order,
//!   passing over only slaves that were not live (lost, or about to be);
//! - **never an ended slave**: no instant is granted to a slave after its process
//!   ended (the `[first_step, steps)` spans of its `slave<i>*.stats.json`);
//! - **no stale delivery**: no robot process refused a delivery as not newer than its
//!   hold (`stale_deliveries` = 0 in every `<role>*.stats.json`);
//! - **rejoin**: under Round-Robin, a slave that rejoined (`scheduler.stats.json`) is
//!   granted again within N + 1 instants of its Start.
//!
//! - **safe hold after the scheduler died** (only when `scheduler.stats.json` is
//!   missing: the scheduler did not finish, e.g. SIGKILLed): the last process of
//!   every robot ended `link-lost`, held safely past the grace period, or was itself
//!   killed (no stats).
//!
//! A scheduler that did not finish leaves `grants.csv` short of the run's instants
//! (its writer flushes once a second) and perhaps a last line cut off: then the file
//! is checked up to its last whole line, and a note says so.
//!
//! The closing line counts every line of `grants.csv` by kind, failed checks or not.
//! After it come the assumptions of Theorems 1–2 the run broke (or "none"), as
//! `summary.json`'s `certificate_assumptions` lists them (`teleop_files::assumptions`):
//! computed from the files for a testbed run (the grants, every process's stats,
//! the receivers' deliveries), so a run not merged yet has them too; for a
//! simulator's run (no process stats) read from its `summary.json`. Then the
//! configuration's certification, from `summary.json`'s provenance.
//!
//! A broken assumption is not a failed invariant: the run is what the testbed
//! should do under it. With `--require-certified` (for CI) it is one: a non-empty
//! list, or a configuration that is not `certified` (not certified, forced, or
//! unknown: no `summary.json` to say), makes the exit code 1, naming each.
//!
//! Exit codes: 0 every check holds (and, with `--require-certified`, no assumption
//! broken and the configuration certified); 1 some check fails (or the
//! `--require-certified` condition); 2 the run directory cannot be read (no or
//! invalid `scenario.toml` or `grants.csv` header).

use crate::merge_cmd::{read_grants, read_scenario};
use std::path::PathBuf;
use teleop_cli::CliError;
use teleop_common::RobotId;
use teleop_common::config::ProtocolKind;
use teleop_common::fault::Fault;
use teleop_files::assumptions::BrokenAssumption;
use teleop_files::grants::{GrantLog, GrantRecord};
use teleop_files::provenance::Certification;
use teleop_files::run_dir::{Process, RunDir, RunDirError};

/// Arguments of `teleop check`.
#[derive(Debug, clap::Args)]
pub struct CheckArgs {
    /// Run directory written by the testbed's processes.
    #[arg(value_name = "RUN_DIR")]
    run_dir: PathBuf,
    /// Exit 1 when the run broke an assumption of the certificate or its
    /// configuration is not certified (each named), not only when a check fails.
    #[arg(long)]
    require_certified: bool,
}

/// `--require-certified`: `Err` (exit 1) naming each broken assumption, and the
/// verdict when the configuration is not `certified` (`None`: nothing says).
pub fn require_certified(
    who: &str,
    list: &[BrokenAssumption],
    certification: Option<Certification>,
) -> Result<(), CliError> {
    let mut why = Vec::new();
    if !list.is_empty() {
        let kinds: Vec<String> = list
            .iter()
            .map(|b| format!("{} ({})", b.kind, b.count))
            .collect();
        why.push(format!(
            "the run broke {} of the certificate's assumptions: {}",
            list.len(),
            kinds.join(", ")
        ));
    }
    match certification {
        Some(Certification::Certified) => {}
        Some(Certification::NotCertified) => {
            why.push("its configuration is not certified (simulated anyway)".into())
        }
        Some(Certification::Forced) => {
            why.push("its configuration is not certified (run anyway with --uncertified)".into())
        }
        Some(Certification::Unknown) => {
            why.push("its certification is unknown (the check could not be run)".into())
        }
        None => why.push("its certification is unknown (no summary.json)".into()),
    }
    if why.is_empty() {
        Ok(())
    } else {
        Err(CliError::Failed(format!(
            "{who} --require-certified: {}",
            why.join("; and ")
        )))
    }
}

/// The assumptions the run broke and its certification: for a testbed run (it has
/// process stats) computed from its files, for a simulator's read from its
/// `summary.json` (`None` when there is none to read).
fn assumptions(
    dir: &RunDir,
    s: &teleop_common::config::Scenario,
    log: &GrantLog,
) -> (Option<Vec<BrokenAssumption>>, Option<Certification>) {
    let certification = dir
        .summary()
        .ok()
        .and_then(|f| f.run.provenance)
        .map(|p| p.certification);
    (
        teleop_files::assumptions::of_run(dir, s, log),
        certification,
    )
}

/// Runs `teleop check`.
pub fn run(a: CheckArgs) -> Result<(), CliError> {
    let (dir, s) = read_scenario(&a.run_dir)?;
    let n = s.n_slaves();
    let mut grants = read_grants(&dir, n)?;
    // A scheduler stats file that cannot be read counts as a run not stopped early,
    // with no rejoins: the grant checks still hold it to account.
    let scheduler = dir.scheduler_stats().ok();
    // One that is missing: the scheduler did not finish, and its grant log ends where
    // its writer last flushed.
    let scheduler_died = !dir.file("scheduler.stats.json").exists();
    if scheduler_died {
        if matches!(grants.problem, Some(RunDirError::CutOff { .. })) {
            grants.problem = None;
        }
        let last = grants.log.records().last().map(|r| r.grant);
        teleop_cli::outln!(
            "note  no scheduler.stats.json: the scheduler did not finish; grants.csv is checked up to its last whole line ({})",
            last.map_or("none".to_string(), |g| format!(
                "k = {}, s_k = {} s",
                g.k,
                g.s_k_ns as f64 / 1e9
            ))
        );
    }
    let records = grants.log.records();
    let end_ns = s.total_steps() * s.dt_ns();
    let mut failures = Vec::new();
    let mut report = |name: &str, problem: Option<String>| match problem {
        None => teleop_cli::outln!("ok    {name}"),
        Some(p) => {
            teleop_cli::outln!("FAIL  {name}: {p}");
            failures.push(name.to_string());
        }
    };

    let expected = (end_ns / s.sampling_ns() + 1) as usize;
    let stopped_early = scheduler.as_ref().is_some_and(|x| x.stopped_early);
    let last_ns = end_ns - s.dt_ns();
    let counts = tally(records, last_ns, stopped_early);
    let accounted = grants.problem.as_ref().map(RunDirError::why).or_else(|| {
        let short_ok = scheduler_died && records.len() < expected;
        if records.len() != expected && !stopped_early && !short_ok {
            return Some(format!(
                "{} sampling instants where the scenario has {expected}",
                records.len()
            ));
        }
        for r in records {
            let g = r.grant;
            match class_of(r, last_ns, stopped_early) {
                Class::LostSent => {
                    return Some(format!("k = {}: lost, yet sent", g.k));
                }
                Class::NeverSent => {
                    return Some(format!(
                        "k = {}: granted, due at t_k = {} s within the run, never sent",
                        g.k,
                        g.arrival_ns as f64 * 1e-9
                    ));
                }
                _ => {}
            }
        }
        None
    });
    report("accounted", accounted);

    let mut last: Option<(i64, Option<i64>, u64)> = None;
    let mut order = None;
    for r in records.iter().filter(|r| r.grant.fault != Fault::Loss) {
        let g = r.grant;
        if g.arrival_ns < g.s_k_ns + g.delay_ns {
            order = Some(format!("k = {}: t_k < s_k + T_k", g.k));
            break;
        }
        if let Some((t, sent, k)) = last {
            if g.arrival_ns < t {
                order = Some(format!("k = {}: t_k earlier than k = {k}'s", g.k));
                break;
            }
            if let (Some(a), Some(b)) = (sent, r.sent_ns)
                && b < a
            {
                order = Some(format!("k = {}: sent before k = {k}", g.k));
                break;
            }
        }
        last = Some((g.arrival_ns, r.sent_ns.or(last.and_then(|l| l.1)), g.k));
    }
    report("in order", order);
    // In real time the scheduler sends ahead of t_k, and the receivers say when each
    // delivery took effect.
    let realtime = scheduler
        .as_ref()
        .map_or(!dir.delivery_files().is_empty(), |x| x.clock == "realtime");
    if realtime {
        let (problem, late) = applied_before_arrival(&dir);
        report("applied at or after t_k", problem);
        if let Some(late) = late {
            teleop_cli::outln!("note  {late}");
        }
    } else {
        report("sent at or after t_k", sent_before_arrival(records));
    }

    let granted_lost = records.iter().find_map(|r| {
        let i = r.grant.slave?;
        (*grants.log.lost_at(r.grant.k).get(i + 1)?).then(|| {
            format!(
                "k = {}: granted slave {} while it was lost",
                r.grant.k,
                i + 1
            )
        })
    });
    report("never a lost slave", granted_lost);
    if s.protocol == ProtocolKind::Rr {
        // The scheduler's count of instants with a sample missing bounds the passes
        // over a slave that was unheard but not lost; one that died took it along.
        let missing = match (&scheduler, scheduler_died) {
            (Some(x), _) => x.missing_samples,
            (None, true) => {
                teleop_cli::outln!(
                    "note  round-robin order: passes over a slave unheard but not lost are not bounded (missing_samples died with the scheduler)"
                );
                u64::MAX
            }
            (None, false) => 0,
        };
        let order = s.rr_order0();
        let broken = rr_order_broken(&grants.log, &order, s.link.timeout, missing);
        report("round-robin order", broken);
    }
    report(
        "never an ended slave",
        granted_after_end(&dir, records, n, s.dt_ns()),
    );

    let mut stale = None;
    let names = dir.robot_stats_files();
    let robots = names.len();
    for name in names {
        match dir.robot_stats_named(&name).map(|x| x.stale_deliveries) {
            Ok(0) => {}
            Ok(c) => {
                stale.get_or_insert(format!("{name}: {c} stale deliveries"));
            }
            Err(_) => {
                stale.get_or_insert(format!("{name}: no stale_deliveries field"));
            }
        }
    }
    report("no stale delivery", stale);

    let rejoins = scheduler.map(|x| x.rejoins).unwrap_or_default();
    let mut late = None;
    if s.protocol == ProtocolKind::Rr {
        for j in &rejoins {
            let Some(RobotId::Slave(i)) = RobotId::parse(&j.robot) else {
                continue;
            };
            let (robot, k) = (&j.robot, j.k);
            let bound = k + n as u64 + 1;
            let next = records
                .iter()
                .skip(k as usize)
                .find(|r| r.grant.slave == Some(i - 1));
            let ok = match next {
                Some(r) => r.grant.k <= bound,
                None => (records.len() as u64) <= bound,
            };
            if !ok {
                late.get_or_insert(format!(
                    "{robot} rejoined at k = {k}, next granted at k = {} (bound {bound})",
                    next.map_or("never".to_string(), |r| r.grant.k.to_string())
                ));
            }
        }
    }
    report("rejoin", late);
    if scheduler_died {
        report("safe hold after the scheduler died", not_held(&dir, n));
    }

    // Lines a check refused are counted too, so that a failed run still says
    // what its file holds; "never sent" and "lost, yet sent" only when any.
    let mut odd = String::new();
    if counts.never_sent > 0 {
        odd += &format!(", {} never sent", counts.never_sent);
    }
    if counts.lost_sent > 0 {
        odd += &format!(", {} lost, yet sent", counts.lost_sent);
    }
    teleop_cli::outln!(
        "{} instants: {} delivered, {} ungranted, {} lost, {} due after the end{odd}; {} robot processes, {} rejoins",
        records.len(),
        counts.delivered,
        counts.ungranted,
        counts.lost,
        counts.after_end,
        robots,
        rejoins.len()
    );
    let (broken, certification) = assumptions(&dir, &s, &grants.log);
    match &broken {
        Some(list) => {
            for line in crate::summary_print::assumption_lines(list) {
                teleop_cli::outln!("{}", line.strip_prefix("  ").unwrap_or(&line));
            }
        }
        None => teleop_cli::outln!(
            "certificate assumptions broken: unknown (no process stats and no summary.json)"
        ),
    }
    teleop_cli::outln!(
        "certification: {}",
        certification.map_or("unknown (no summary.json: teleop merge writes it)", |c| c
            .name())
    );
    if !failures.is_empty() {
        return Err(CliError::Failed(format!("failed: {}", failures.join(", "))));
    }
    if a.require_certified {
        if broken.is_none() {
            return Err(CliError::Failed(
                "teleop check --require-certified: which assumptions the run broke is unknown (no process stats and no summary.json)".into(),
            ));
        }
        require_certified(
            "teleop check",
            broken.as_deref().unwrap_or_default(),
            certification,
        )?;
    }
    Ok(())
}

/// What one line of `grants.csv` is, for the `accounted` check and the counts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Class {
    /// Granted and sent.
    Delivered,
    /// No slave was live.
    Ungranted,
    /// Lost by fault injection, not sent.
    Lost,
    /// Lost by fault injection, yet sent (a failure).
    LostSent,
    /// Granted, due after the run's end (or the run stopped early), not sent.
    AfterEnd,
    /// Granted, due within the run, never sent (a failure).
    NeverSent,
}

/// The class of record `r` in a run ending at `end_ns`.
/// `last_ns`: the last instant a delivery can still take effect, the start of the
/// last step that integrates; a packet due later, never sent, is due after the end
/// (the scheduler does not send what it could only send once the robots' last step
/// had come).
fn class_of(r: &GrantRecord, last_ns: i64, stopped_early: bool) -> Class {
    let g = r.grant;
    match (g.slave, g.fault, r.sent_ns) {
        (None, _, _) => Class::Ungranted,
        (_, Fault::Loss, None) => Class::Lost,
        (_, Fault::Loss, Some(_)) => Class::LostSent,
        (_, _, Some(_)) => Class::Delivered,
        (_, _, None) if g.arrival_ns > last_ns || stopped_early => Class::AfterEnd,
        (_, _, None) => Class::NeverSent,
    }
}

/// How many lines of each class the file holds.
#[derive(Debug, Default)]
struct Counts {
    delivered: usize,
    ungranted: usize,
    lost: usize,
    lost_sent: usize,
    after_end: usize,
    never_sent: usize,
}

/// Counts every line read, whether or not a check fails on it.
fn tally(records: &[GrantRecord], last_ns: i64, stopped_early: bool) -> Counts {
    let mut c = Counts::default();
    for r in records {
        *match class_of(r, last_ns, stopped_early) {
            Class::Delivered => &mut c.delivered,
            Class::Ungranted => &mut c.ungranted,
            Class::Lost => &mut c.lost,
            Class::LostSent => &mut c.lost_sent,
            Class::AfterEnd => &mut c.after_end,
            Class::NeverSent => &mut c.never_sent,
        } += 1;
    }
    c
}

/// The first delivery sent before its effective arrival t_k (the simulator and
/// lockstep send a delivery when it lands).
fn sent_before_arrival(records: &[GrantRecord]) -> Option<String> {
    records.iter().find_map(|r| {
        let a = r.sent_ns?;
        (a < r.grant.arrival_ns).then(|| {
            format!(
                "k = {}: sent at {} s, before its t_k = {} s",
                r.grant.k,
                a as f64 * 1e-9,
                r.grant.arrival_ns as f64 * 1e-9
            )
        })
    })
}

/// In real time, from every receiver's `<role>.deliveries.csv`: the first delivery
/// that took effect before its t_k, before an older one, or out of the order of k
/// (or a file that cannot be read); and a note counting the late ones.
fn applied_before_arrival(dir: &RunDir) -> (Option<String>, Option<String>) {
    let files = dir.delivery_files();
    if files.is_empty() {
        return (
            Some("no <role>.deliveries.csv: the receivers did not record their deliveries".into()),
            None,
        );
    }
    let (mut total, mut late) = (0, 0);
    let mut problem = None;
    let mut empty = Vec::new();
    for name in &files {
        let records = match dir.deliveries(name) {
            Ok(r) => r,
            // Killed before its first block was written: nothing to check.
            Err(RunDirError::NoHeader { .. }) => {
                empty.push(name.as_str());
                continue;
            }
            Err(e) => {
                problem.get_or_insert(format!("{name}: {}", e.why()));
                continue;
            }
        };
        total += records.len();
        late += records.iter().filter(|d| d.late).count();
        let mut last: Option<(u64, i64)> = None;
        for d in &records {
            let ms = |ns: i64| ns as f64 * 1e-6;
            let wrong = if d.applied_ns < d.t_k_ns {
                Some(format!(
                    "applied at {} ms, before its t_k = {} ms",
                    ms(d.applied_ns),
                    ms(d.t_k_ns)
                ))
            } else {
                match last {
                    Some((k, _)) if d.k <= k => Some(format!("after k = {k}")),
                    Some((k, a)) if d.applied_ns < a => Some(format!("applied before k = {k}")),
                    _ => None,
                }
            };
            if let Some(w) = wrong {
                problem.get_or_insert(format!("{name}: k = {}: {w}", d.k));
                break;
            }
            last = Some((d.k, d.applied_ns));
        }
    }
    let mut note = format!(
        "{total} deliveries applied by {} receiver processes, {late} late (received after t_k, or the loop behind)",
        files.len() - empty.len()
    );
    if !empty.is_empty() {
        note += &format!("; empty (killed before writing): {}", empty.join(", "));
    }
    (problem, Some(note))
}

/// Round-Robin's order (`eq:ikstar_RR`): after a grant to the slave at position p of
/// `order`, the next grant goes to the first slave from p + 1 on, cyclically, that
/// is live at its instant; every slave passed over must not have been live. The log
/// says which slaves were *lost*, not which were unheard for a moment, so a slave
/// passed over while not lost is accepted when it is lost within the link
/// `timeout` instants that follow (its silence was the start of a loss), and
/// otherwise counted against the scheduler's `missing` sample instants (a sample
/// late for one instant); beyond those the order is broken.
fn rr_order_broken(log: &GrantLog, order: &[usize], timeout: u32, missing: u64) -> Option<String> {
    let n = order.len();
    let mut position = vec![usize::MAX; n];
    for (p, &i) in order.iter().enumerate() {
        if let Some(slot) = position.get_mut(i) {
            *slot = p;
        }
    }
    let records = log.records();
    let lost_soon = |slave: usize, k: u64| {
        (k..k + u64::from(timeout.max(1)))
            .take_while(|kk| (*kk as usize) < records.len())
            .any(|kk| log.lost_at(kk).get(slave + 1).copied().unwrap_or(false))
    };
    let mut unexplained = 0_u64;
    let mut next: Option<usize> = None; // position in `order` of the next turn
    for r in records {
        let Some(b) = r.grant.slave else { continue };
        let Some(&pb) = position.get(b) else {
            return Some(format!(
                "k = {}: slave {} is not in the order",
                r.grant.k,
                b + 1
            ));
        };
        let from = next.unwrap_or(0);
        let skipped = (0..n).map(|d| (from + d) % n).take_while(|p| *p != pb);
        let mut passed = false;
        for p in skipped {
            let j = order[p];
            if !lost_soon(j, r.grant.k) {
                passed = true;
                if unexplained >= missing {
                    return Some(format!(
                        "k = {}: granted slave {} where slave {}'s turn was (not lost at s_k; {} missing-sample instants)",
                        r.grant.k,
                        b + 1,
                        j + 1,
                        missing
                    ));
                }
            }
        }
        unexplained += u64::from(passed);
        next = Some((pb + 1) % n);
    }
    None
}

/// The first robot whose last process ended otherwise than `link-lost` although the
/// scheduler died: with no scheduler, a robot's link is lost, and it must hold safely
/// for the grace period and end so. A last process without stats (killed in turn)
/// says nothing.
fn not_held(dir: &RunDir, slaves: usize) -> Option<String> {
    RobotId::all(slaves).find_map(|robot| {
        let last = dir.restarts(robot).last().copied().unwrap_or(0);
        let stem = robot.stem(last);
        let st = dir.robot_stats(Process::Robot(robot, last)).ok()?;
        (st.ended != "link-lost").then(|| {
            format!(
                "{stem} ended `{}` at step {}, not `link-lost`",
                st.ended, st.steps
            )
        })
    })
}

/// The first grant to a slave at an instant no process of it was running: the
/// scheduler grants only a slave whose sample of s_k it holds, and a slave samples
/// s_k at step s_k / dt, so that step is in [first_step, steps) of one of its
/// processes. Only what the stats files bound is checked: after a process that
/// wrote its stats and before the next one's first step (or forever after the
/// last); a process killed before writing its stats bounds nothing.
fn granted_after_end(
    dir: &RunDir,
    records: &[GrantRecord],
    slaves: usize,
    dt_ns: i64,
) -> Option<String> {
    let mut ended: Vec<Vec<(i64, i64, String)>> = vec![Vec::new(); slaves];
    for (i, gaps) in ended.iter_mut().enumerate() {
        let robot = RobotId::Slave(i + 1);
        let incarnations: Vec<u32> = std::iter::once(0).chain(dir.restarts(robot)).collect();
        let spans: Vec<(u32, Option<(i64, i64)>)> = incarnations
            .iter()
            .map(|&n| {
                let st = dir.robot_stats(Process::Robot(robot, n)).ok();
                (n, st.map(|x| (x.first_step, x.steps)))
            })
            .collect();
        for (w, (n, span)) in spans.iter().enumerate() {
            let Some((_, end)) = span else { continue };
            let until = match spans.get(w + 1) {
                None => i64::MAX,
                Some((m, Some((first, _)))) if *m == n + 1 => *first,
                Some(_) => continue,
            };
            gaps.push((*end, until, robot.stem(*n)));
        }
    }
    records.iter().find_map(|r| {
        let i = r.grant.slave?;
        let step = r.grant.s_k_ns / dt_ns.max(1);
        let (end, _, stem) = ended
            .get(i)?
            .iter()
            .find(|(e, u, _)| step >= *e && step < *u)?;
        Some(format!(
            "k = {}: granted slave {} at step {step}, after {stem} ended (steps = {end})",
            r.grant.k,
            i + 1
        ))
    })
}
