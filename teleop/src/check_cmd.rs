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
use std::fs;
use std::path::PathBuf;
use teleop_cli::CliError;
use teleop_common::config::ProtocolKind;
use teleop_common::fault::Fault;

/// Arguments of `teleop check`.
#[derive(Debug, clap::Args)]
pub struct CheckArgs {
    /// Run directory written by the testbed's processes.
    #[arg(value_name = "RUN_DIR")]
    run_dir: PathBuf,
}

/// Runs `teleop check`.
pub fn run(a: CheckArgs) -> Result<(), CliError> {
    let dir = a.run_dir.as_path();
    let s = read_scenario(dir)?;
    let n = s.n_slaves();
    let grants = read_grants(dir, n)?;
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
    let stopped_early = stat_bool(dir, "scheduler", "stopped_early");
    let mut counts = [0_usize; 4]; // granted+delivered, ungranted, lost, undelivered
    let accounted = grants.problem.clone().or_else(|| {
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
                (_, _, None) if g.arrival_ns > end_ns || stopped_early => 3,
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
    let mut robots = 0;
    if let Ok(rd) = fs::read_dir(dir) {
        let mut names: Vec<String> = rd
            .filter_map(|e| e.ok()?.file_name().into_string().ok())
            .filter(|f| f.ends_with(".stats.json") && !f.starts_with("scheduler"))
            .collect();
        names.sort();
        for name in names {
            robots += 1;
            let v = read_json(&dir.join(&name));
            match v.as_ref().and_then(|v| v.get("stale_deliveries")?.as_u64()) {
                Some(0) => {}
                Some(c) => {
                    stale.get_or_insert(format!("{name}: {c} stale deliveries"));
                }
                None => {
                    stale.get_or_insert(format!("{name}: no stale_deliveries field"));
                }
            }
        }
    }
    report("no stale delivery", stale);

    let rejoins = read_json(&dir.join("scheduler.stats.json"))
        .and_then(|v| v.get("rejoins").cloned())
        .and_then(|v| v.as_array().cloned())
        .unwrap_or_default();
    let mut late = None;
    if s.protocol == ProtocolKind::Rr {
        for j in &rejoins {
            let (Some(robot), Some(k)) = (
                j.get("robot").and_then(|r| r.as_str()),
                j.get("k").and_then(|k| k.as_u64()),
            ) else {
                continue;
            };
            let Some(i) = robot
                .strip_prefix("slave")
                .and_then(|i| i.parse::<usize>().ok())
            else {
                continue;
            };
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

fn read_json(path: &std::path::Path) -> Option<serde_json::Value> {
    serde_json::from_str(&fs::read_to_string(path).ok()?).ok()
}

fn stat_bool(dir: &std::path::Path, role: &str, key: &str) -> bool {
    read_json(&dir.join(format!("{role}.stats.json")))
        .and_then(|v| v.get(key)?.as_bool())
        .unwrap_or(false)
}
