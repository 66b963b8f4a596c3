//! `teleop replay RUN_DIR [--out DIR]`: explains a real-time run bit for bit.
//!
//! A real-time run differs from `teleop sim` by what real time decided: which
//! sample each delivery carried (a late sample is missing, and the scheduler sends
//! the latest it has), at which step each receiver applied each delivery (its
//! first step at or after t_k, or later when it came late or the loop was behind),
//! which steps a late loop ran with the torque held, and when a killed process was
//! restarted. The run records all of it (`grants.csv`, `samples.csv`,
//! `<role>.deliveries.csv`, `<role>.held.csv`, the restarts' trace files), and this
//! command drives every robot process's [`Node`] through exactly those decisions with
//! the runtime's own step functions ([`tick`], [`integrate`]), then compares each
//! row with the one the process wrote, column by column, bit for bit. Robots
//! interact only through deliveries, and every delivery's content is recorded, so
//! each process replays on its own; the samples the scheduler sent are then checked
//! against the replayed senders (where a trace shows the sending step).
//!
//! Exit codes: 0 explained (every row of every process bit-identical, every sample
//! sent what its sender had); 1 not explained, naming the first divergence (process,
//! step, t, column, recorded and replayed values) and the decision in force there;
//! 2 the directory is not a real-time run or cannot be read.
//!
//! Departure from the "replay clock on the clock seam": the runtime's loop
//! is bound to its transport, so the replay drives the same node and step functions
//! from the records instead of through a `RobotClock`; what each step does is the
//! runtime's code, not a copy.

use crate::merge_cmd::{read_grants, read_scenario};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use teleop_cli::CliError;
use teleop_common::RobotId;
use teleop_common::config::Scenario;
use teleop_common::fault::{Fault, FaultInjector};
use teleop_common::node::{Delivery, MasterNode, Node, SlaveNode, integrate, tick};
use teleop_common::time::step_time;
use teleop_common::trace::TraceLayout;
use teleop_files::deliveries::DeliveryRecord;
use teleop_files::grants::GrantLog;
use teleop_files::replay::{HeldSpan, SampleRecord};
use teleop_files::run_dir::{Process, RunDir, RunDirError};

/// Arguments of `teleop replay`.
#[derive(Debug, clap::Args)]
pub struct ReplayArgs {
    /// Run directory of a real-time run (`scripts/run.sh`).
    #[arg(value_name = "RUN_DIR")]
    run_dir: PathBuf,
    /// Where to write `replay.json` (default: RUN_DIR/replay).
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
}

/// The first place a replayed process departs from its recorded trace.
#[derive(Debug, Clone, Serialize)]
struct Divergence {
    step: i64,
    t: f64,
    column: String,
    recorded: f64,
    replayed: f64,
    /// The decisions in force at that step.
    decision: String,
}

/// How one process replayed.
#[derive(Debug, Clone, Serialize)]
struct ProcessReplay {
    /// Rows compared (every row its trace holds).
    rows: usize,
    first_step: i64,
    last_step: i64,
    deliveries: usize,
    held_steps: i64,
    /// `None`: every row bit-identical.
    divergence: Option<Divergence>,
}

/// `replay.json`.
#[derive(Debug, Serialize)]
struct ReplayReport {
    source: PathBuf,
    explained: bool,
    processes: BTreeMap<String, ProcessReplay>,
    /// Samples the scheduler sent whose sender's replayed q at that step differs.
    sample_mismatches: Vec<String>,
    /// Sent samples equal to their senders' replayed q.
    samples_checked: usize,
    /// Sent samples the check could not see (the sender had no trace at that step).
    samples_unchecked: usize,
}

/// What the recorded decisions say a delivery to one receiver carried.
struct Decisions<'a> {
    s: &'a Scenario,
    grants: &'a GrantLog,
    samples: &'a BTreeMap<u64, SampleRecord>,
    faults: FaultInjector,
}

impl Decisions<'_> {
    /// The delivery of instant k to `to`, with the members' flags in `members`.
    fn delivery<'b>(
        &'b self,
        k: u64,
        to: RobotId,
        members: &'b mut [bool],
    ) -> Result<Delivery<'b>, String> {
        let r = self
            .grants
            .records()
            .get(k as usize)
            .filter(|r| r.grant.k == k)
            .ok_or_else(|| format!("grants.csv has no line for k = {k}"))?;
        if r.grant.fault == Fault::Loss {
            return Err(format!("k = {k} was lost (grants.csv), yet applied"));
        }
        let sample = self
            .samples
            .get(&k)
            .ok_or_else(|| format!("samples.csv has no line for k = {k}"))?;
        let lost = self.grants.lost_at(k);
        for (i, m) in members.iter_mut().enumerate() {
            *m = !lost.get(i + 1).copied().unwrap_or(false);
        }
        let q = match to {
            RobotId::Master => match (&sample.qs, r.grant.slave) {
                (Some(q), Some(_)) => q.as_slice(),
                _ => sample.qm.as_slice(),
            },
            RobotId::Slave(_) => sample.qm.as_slice(),
        };
        Ok(Delivery {
            k,
            slave: r.grant.slave,
            master_fresh: sample.master_k == Some(k),
            cut: self.faults.cut_at(r.grant.s_k_ns),
            members,
            q,
        })
    }
}

/// The record of one robot process.
struct Record {
    process: Process,
    header: Vec<String>,
    rows: Vec<Vec<f64>>,
    deliveries: Vec<DeliveryRecord>,
    held: Vec<HeldSpan>,
}

/// Replays one process; its sampled q by step go to `sampled`.
fn replay<N: Node>(
    mut node: N,
    rec: &Record,
    d: &Decisions,
    layout: &TraceLayout,
    sampled: &mut BTreeMap<(usize, i64), Vec<f64>>,
) -> ProcessReplay {
    let s = d.s;
    let (dt_ns, spp, total) = (s.dt_ns(), s.steps_per_sample(), s.total_steps());
    let step_of = |t: f64| (t * 1e9 / dt_ns as f64).round() as i64;
    let first = rec.rows.first().map_or(0, |r| step_of(r[0]));
    let last = rec.rows.last().map_or(-1, |r| step_of(r[0]));
    let id = node.id();
    if let Process::Robot(_, n) = rec.process
        && n > 0
    {
        node.rejoin(first);
    }
    let mut out = ProcessReplay {
        rows: rec.rows.len(),
        first_step: first,
        last_step: last,
        deliveries: 0,
        held_steps: rec.held.iter().map(|h| h.steps).sum(),
        divergence: None,
    };
    let mut members = vec![false; s.n_slaves()];
    let mut row = vec![0.0; layout.robot_row_width()];
    let mut next_delivery = 0;
    let mut next_row = 0;
    let mut last_applied: Option<&DeliveryRecord> = None;
    for j in first..=last {
        let held = rec.held.iter().find(|h| h.contains(j));
        if j % spp == 0 {
            sampled.insert(
                (id.index(), j),
                node.robot().plant.state.q.as_slice().to_vec(),
            );
        }
        if held.is_none() {
            while let Some(dr) = rec.deliveries.get(next_delivery)
                && dr.applied_ns / dt_ns <= j
            {
                next_delivery += 1;
                match d.delivery(dr.k, id, &mut members) {
                    Ok(delivery) => {
                        node.apply(&delivery, dr.applied_ns / dt_ns);
                        out.deliveries += 1;
                        last_applied = Some(dr);
                    }
                    Err(why) => {
                        out.divergence = Some(Divergence {
                            step: j,
                            t: step_time(j, dt_ns),
                            column: "delivery".into(),
                            recorded: dr.k as f64,
                            replayed: f64::NAN,
                            decision: why,
                        });
                        return out;
                    }
                }
            }
        }
        tick(&mut node, j, dt_ns, held.is_some());
        row[0] = step_time(j, dt_ns);
        node.robot().record(layout, 1, &mut row);
        // Rows of a trace written every K-th step are the steps it shows.
        while next_row < rec.rows.len() && step_of(rec.rows[next_row][0]) < j {
            next_row += 1;
        }
        if let Some(recorded) = rec.rows.get(next_row).filter(|r| step_of(r[0]) == j) {
            let differs = recorded
                .iter()
                .zip(&row)
                .position(|(a, b)| a.to_bits() != b.to_bits());
            if let Some(c) = differs {
                let decision = match (held, last_applied) {
                    (Some(h), _) => format!(
                        "held: steps {}..{} run with the torque held (a late wake-up)",
                        h.from_step,
                        h.from_step + h.steps
                    ),
                    (None, Some(a)) => format!(
                        "last delivery applied: k = {} at step {} (t_k = {} s, received {} s)",
                        a.k,
                        a.applied_ns / dt_ns,
                        a.t_k_ns as f64 * 1e-9,
                        a.received_ns as f64 * 1e-9
                    ),
                    (None, None) => "no delivery applied yet".into(),
                };
                out.divergence = Some(Divergence {
                    step: j,
                    t: row[0],
                    column: rec.header[c].clone(),
                    recorded: recorded[c],
                    replayed: row[c],
                    decision,
                });
                return out;
            }
        }
        integrate(&mut node, j, dt_ns, total);
    }
    out
}

fn bad(e: RunDirError) -> CliError {
    CliError::BadInput(e.to_string())
}

/// Reads a robot process's record: its trace, its deliveries and its held steps.
fn read_record(dir: &RunDir, process: Process, header: Vec<String>) -> Result<Record, CliError> {
    let stem = process.stem();
    let rows = dir
        .number_rows(&format!("{stem}.trace.csv"), &header)
        .map_err(bad)?;
    let deliveries = match dir.deliveries(&format!("{stem}.deliveries.csv")) {
        Err(RunDirError::NoHeader { .. }) => Vec::new(),
        r => r.map_err(bad)?,
    };
    Ok(Record {
        process,
        header,
        rows,
        deliveries,
        held: dir.held(&stem).map_err(bad)?,
    })
}

/// Runs `teleop replay`.
pub fn run(a: ReplayArgs) -> Result<(), CliError> {
    let (dir, s) = read_scenario(&a.run_dir)?;
    if dir.delivery_files().is_empty() || !dir.file("samples.csv").exists() {
        return Err(CliError::BadInput(format!(
            "{}: not a real-time run of this build (no <role>.deliveries.csv or samples.csv; allowed: a run directory of scripts/run.sh --clock realtime; a lockstep run equals teleop sim bit for bit already)",
            a.run_dir.display()
        )));
    }
    let n = s.n_slaves();
    let grants = read_grants(&dir, n)?;
    let samples: BTreeMap<u64, SampleRecord> = dir
        .samples(s.dof)
        .map_err(bad)?
        .into_iter()
        .map(|r| (r.k, r))
        .collect();
    let decisions = Decisions {
        s: &s,
        grants: &grants.log,
        samples: &samples,
        faults: FaultInjector::new(&s.faults),
    };
    let layout = TraceLayout {
        dof: s.dof,
        slaves: n,
        task: 2,
    };
    let mut processes = BTreeMap::new();
    let mut sampled = BTreeMap::new();
    for robot in RobotId::all(n) {
        for part in dir.trace_parts(robot) {
            if !dir.file(&part.name).exists() {
                continue;
            }
            let header = layout.robot_header(&robot.tag());
            let rec = read_record(&dir, part.process, header)?;
            let replayed = match robot {
                RobotId::Master => {
                    replay(MasterNode::new(&s), &rec, &decisions, &layout, &mut sampled)
                }
                RobotId::Slave(i) => replay(
                    SlaveNode::new(&s, i - 1),
                    &rec,
                    &decisions,
                    &layout,
                    &mut sampled,
                ),
            };
            processes.insert(part.process.stem(), replayed);
        }
    }
    // What the scheduler sent against what the senders had, where a trace shows it.
    let spp = s.steps_per_sample();
    let mut mismatches = Vec::new();
    let (mut checked, mut unchecked) = (0, 0);
    for (k, r) in &samples {
        let granted = grants
            .log
            .records()
            .get(*k as usize)
            .and_then(|g| g.grant.slave);
        let sent = [
            (0, r.master_k, Some(&r.qm)),
            (
                granted.map_or(usize::MAX, |i| i + 1),
                r.slave_k,
                r.qs.as_ref(),
            ),
        ];
        for (robot, at, q) in sent {
            let (Some(at), Some(q)) = (at, q) else {
                continue;
            };
            match sampled.get(&(robot, at as i64 * spp)) {
                None => unchecked += 1,
                Some(had) if had.iter().zip(q).all(|(a, b)| a.to_bits() == b.to_bits()) => {
                    checked += 1
                }
                Some(_) => mismatches.push(format!(
                    "k = {k}: the scheduler sent {}'s sample of k = {at}, which its replay does not have",
                    RobotId::from_index(robot)
                )),
            }
        }
    }
    let explained = mismatches.is_empty()
        && processes
            .values()
            .all(|p: &ProcessReplay| p.divergence.is_none());
    let report = ReplayReport {
        source: a.run_dir.clone(),
        explained,
        processes,
        sample_mismatches: mismatches,
        samples_checked: checked,
        samples_unchecked: unchecked,
    };
    let out = a.out.clone().unwrap_or_else(|| a.run_dir.join("replay"));
    write_report(&out, &report)?;
    print_report(&report, &out);
    match explained {
        true => Ok(()),
        false => Err(CliError::Failed(format!(
            "{}: not explained by its recorded decisions",
            a.run_dir.display()
        ))),
    }
}

fn write_report(out: &Path, report: &ReplayReport) -> Result<(), CliError> {
    let path = out.join("replay.json");
    std::fs::create_dir_all(out)
        .and_then(|()| teleop_files::write_json(&path, report))
        .map_err(|e| CliError::Failed(format!("cannot write {}: {e}", path.display())))
}

fn print_report(r: &ReplayReport, out: &Path) {
    for (stem, p) in &r.processes {
        match &p.divergence {
            None => teleop_cli::outln!(
                "ok    {stem}: {} rows (steps {}..={}) bit-identical; {} deliveries, {} held steps",
                p.rows,
                p.first_step,
                p.last_step,
                p.deliveries,
                p.held_steps
            ),
            Some(d) => teleop_cli::outln!(
                "FAIL  {stem}: step {} (t = {} s), column {}: recorded {}, replayed {}; {}",
                d.step,
                d.t,
                d.column,
                d.recorded,
                d.replayed,
                d.decision
            ),
        }
    }
    for m in &r.sample_mismatches {
        teleop_cli::outln!("FAIL  samples.csv: {m}");
    }
    teleop_cli::outln!(
        "{}: {} processes; {} sent samples checked against their senders' replays, {} not (no trace at that step); wrote {}",
        if r.explained {
            "explained"
        } else {
            "NOT explained"
        },
        r.processes.len(),
        r.samples_checked,
        r.samples_unchecked,
        out.join("replay.json").display()
    );
}
