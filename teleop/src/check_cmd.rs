//! `teleop check RUN_DIR`: the invariants every testbed run must keep, checked from
//! what its processes wrote, faults or not. The soak test ends with it; a researcher
//! can run it on any run directory.
//!
//! Checks (each printed as `ok` or `FAIL` with the first offending line):
//! - **accounted**: `grants.csv` has one line per sampling instant s_k ≤ duration, k
//!   contiguous from 0, and each line is granted to a slave, ungranted (no slave was
//!   live), lost by fault injection, or delivered;
//! - **in order**: effective arrivals t_k ≥ s_k + T_k never decrease with k, and no
//!   delivery was applied before an older one;
//! - **never a lost slave**: no instant is granted to a slave the network counted as
//!   lost at it;
//! - **no stale delivery**: no robot process refused a delivery as not newer than its
//!   hold (`stale_deliveries` = 0 in every `<role>*.stats.json`);
//! - **rejoin**: under Round-Robin, a slave that rejoined (`scheduler.stats.json`) is
//!   granted again within N + 1 instants of its Start.
//!
//! Exit codes: 0 every check holds; 1 some check fails; 2 the run directory cannot be
//! read (no or invalid `scenario.toml` or `grants.csv` header).

use crate::merge_cmd::{read_grants, read_scenario};
use std::path::PathBuf;
use teleop_cli::CliError;
use teleop_common::RobotId;
use teleop_common::config::ProtocolKind;
use teleop_common::fault::Fault;
use teleop_files::run_dir::RunDirError;

/// Arguments of `teleop check`.
#[derive(Debug, clap::Args)]
pub struct CheckArgs {
    /// Run directory written by the testbed's processes.
    #[arg(value_name = "RUN_DIR")]
    run_dir: PathBuf,
}

/// Runs `teleop check`.
pub fn run(a: CheckArgs) -> Result<(), CliError> {
    let (dir, s) = read_scenario(&a.run_dir)?;
    let n = s.n_slaves();
    let grants = read_grants(&dir, n)?;
    // A scheduler stats file that cannot be read counts as a run not stopped early,
    // with no rejoins: the grant checks still hold it to account.
    let scheduler = dir.scheduler_stats().ok();
    let records = grants.log.records();
    let end_ns = s.total_steps() * s.dt_ns();
    let mut failures = Vec::new();
    let mut report = |name: &str, problem: Option<String>| match problem {
        None => println!("ok    {name}"),
        Some(p) => {
            println!("FAIL  {name}: {p}");
            failures.push(name.to_string());
        }
    };

    let expected = (end_ns / s.sampling_ns() + 1) as usize;
    let stopped_early = scheduler.as_ref().is_some_and(|x| x.stopped_early);
    let mut counts = [0_usize; 4]; // granted+delivered, ungranted, lost, undelivered
    let accounted = grants.problem.as_ref().map(RunDirError::why).or_else(|| {
        if records.len() != expected && !stopped_early {
            return Some(format!(
                "{} sampling instants where the scenario has {expected}",
                records.len()
            ));
        }
        for r in records {
            let g = r.grant;
            let i = match (g.slave, g.fault, r.applied_ns) {
                (None, _, _) => 1,
                (_, Fault::Loss, None) => 2,
                (_, Fault::Loss, Some(_)) => {
                    return Some(format!("k = {}: lost, yet applied", g.k));
                }
                (_, _, Some(_)) => 0,
                // Due at the robots' last step (t_k after the last step that
                // integrates), a delivery the scheduler could not send before that
                // step came is due after the end too.
                (_, _, None) if g.arrival_ns > end_ns - s.dt_ns() || stopped_early => 3,
                (_, _, None) => {
                    return Some(format!(
                        "k = {}: granted, due at t_k = {} s within the run, never applied",
                        g.k,
                        g.arrival_ns as f64 * 1e-9
                    ));
                }
            };
            counts[i] += 1;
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
        if let Some((t, applied, k)) = last {
            if g.arrival_ns < t {
                order = Some(format!("k = {}: t_k earlier than k = {k}'s", g.k));
                break;
            }
            if let (Some(a), Some(b)) = (applied, r.applied_ns)
                && b < a
            {
                order = Some(format!("k = {}: applied before k = {k}", g.k));
                break;
            }
        }
        last = Some((g.arrival_ns, r.applied_ns.or(last.and_then(|l| l.1)), g.k));
    }
    report("in order", order);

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

    println!(
        "{} instants: {} delivered, {} ungranted, {} lost, {} due after the end; {} robot processes, {} rejoins",
        records.len(),
        counts[0],
        counts[1],
        counts[2],
        counts[3],
        robots,
        rejoins.len()
    );
    if failures.is_empty() {
        Ok(())
    } else {
        Err(CliError::Failed(format!("failed: {}", failures.join(", "))))
    }
}
