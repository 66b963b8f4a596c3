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
use teleop_common::config::{Gain, ProtocolKind, Scenario};
use teleop_common::fault::{Fault, FaultInjector};
use teleop_common::node::{Delivery, MasterNode, Node, SlaveNode, integrate, tick};
use teleop_common::time::step_time;
use teleop_common::trace::TraceLayout;
use teleop_files::deliveries::DeliveryRecord;
use teleop_files::grants::GrantLog;
use teleop_files::replay::{HeldSpan, SampleRecord};
use teleop_files::run_dir::{Process, RunDir, RunDirError};

mod counterfactual;

/// Arguments of `teleop replay`.
#[derive(Debug, clap::Args)]
pub struct ReplayArgs {
    /// Run directory of a real-time run (`scripts/run.sh`).
    #[arg(value_name = "RUN_DIR")]
    run_dir: PathBuf,
    /// Where to write `replay.json` and, for a counterfactual, its trace.csv,
    /// grants.csv and summary.json (default: RUN_DIR/replay, RUN_DIR/replay-<change>).
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Counterfactual: the run's timing under another protocol (grants recomputed).
    #[arg(long, value_name = "rr|tod", group = "change")]
    protocol: Option<ProtocolKind>,
    /// Counterfactual: every slave's K^p = this·I.
    #[arg(
        long,
        value_name = "K",
        allow_negative_numbers = true,
        group = "change"
    )]
    kp: Option<f64>,
    /// Counterfactual: every slave's K^d = this·I.
    #[arg(
        long,
        value_name = "K",
        allow_negative_numbers = true,
        group = "change"
    )]
    kd: Option<f64>,
    /// Counterfactual: every effective delay capped at this bound (s).
    #[arg(
        long,
        value_name = "S",
        allow_negative_numbers = true,
        group = "change"
    )]
    mad: Option<f64>,
    /// Counterfactual: ideal timing (the scenario's own delay model, no overruns,
    /// every sample on time): what `teleop sim` does.
    #[arg(long, group = "change")]
    ideal: bool,
}

impl ReplayArgs {
    /// What the counterfactual changes, as a word for names and a phrase for
    /// `summary.json`; `None` without one.
    fn change(&self) -> Option<(String, String)> {
        if let Some(p) = self.protocol {
            return Some((
                format!("protocol-{p}"),
                format!("protocol {p} (grants recomputed)"),
            ));
        }
        if let Some(k) = self.kp {
            return Some((format!("kp-{k}"), format!("every K^p = {k}·I")));
        }
        if let Some(k) = self.kd {
            return Some((format!("kd-{k}"), format!("every K^d = {k}·I")));
        }
        if let Some(m) = self.mad {
            return Some((
                format!("mad-{m}"),
                format!("every effective delay capped at {m} s"),
            ));
        }
        self.ideal.then(|| {
            (
                "ideal".into(),
                "ideal timing: the scenario's delay model, no overruns (teleop sim)".into(),
            )
        })
    }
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
    /// The slaves in the master's average at instant k (not lost at s_k), into
    /// `members`: what the delivery of k carries.
    fn members(&self, k: u64, members: &mut [bool]) {
        let lost = self.grants.lost_at(k);
        for (i, m) in members.iter_mut().enumerate() {
            *m = !lost.get(i + 1).copied().unwrap_or(false);
        }
    }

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
        self.members(k, members);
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
    /// Its first step (`<stem>.start.json`, else its trace's first row).
    first: i64,
    /// The last step anything of it shows: its trace, a delivery it applied, a step
    /// it held (a killed process's trace is the last of its files to be written).
    last: i64,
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
    let (first, last) = (rec.first, rec.last);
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
        let held = HeldSpan::at(&rec.held, j);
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
fn read_record(
    dir: &RunDir,
    dt_ns: i64,
    process: Process,
    header: Vec<String>,
) -> Result<Record, CliError> {
    let stem = process.stem();
    // A process killed before its trace's first block left it empty: nothing of it
    // to replay.
    let rows = match dir.number_rows(&format!("{stem}.trace.csv"), &header) {
        Err(RunDirError::NoHeader { .. }) => Vec::new(),
        r => r.map_err(bad)?,
    };
    let deliveries = match dir.deliveries(&format!("{stem}.deliveries.csv")) {
        Err(RunDirError::NoHeader { .. }) => Vec::new(),
        r => r.map_err(bad)?,
    };
    let held = dir.held(&stem).map_err(bad)?;
    let step_of = |t: f64| (t * 1e9 / dt_ns as f64).round() as i64;
    let first = match dir.start(&stem) {
        Some(s) => s.first_step,
        None => rows.first().map_or(0, |r| step_of(r[0])),
    };
    let last = [
        rows.last().map_or(-1, |r| step_of(r[0])),
        deliveries.last().map_or(-1, |d| d.applied_ns / dt_ns),
        held.last().map_or(-1, |h| h.from_step + h.steps - 1),
    ]
    .into_iter()
    .max()
    .unwrap_or(-1);
    Ok(Record {
        process,
        header,
        rows,
        deliveries,
        held,
        first,
        last,
    })
}

/// A real-time run's records, read and checked, and its replay.
struct Loaded {
    s: Scenario,
    dir: RunDir,
    grants: GrantLog,
    samples: BTreeMap<u64, SampleRecord>,
    records: Vec<Record>,
    report: ReplayReport,
}

impl Loaded {
    fn decisions(&self) -> Decisions<'_> {
        Decisions {
            s: &self.s,
            grants: &self.grants,
            samples: &self.samples,
            faults: FaultInjector::new(&self.s.faults),
        }
    }
}

/// Whether `dir` holds what a replay needs: a real-time run of this build.
fn is_realtime_run(dir: &RunDir) -> bool {
    !dir.delivery_files().is_empty() && dir.file("samples.csv").exists()
}

/// Reads a real-time run and replays every robot process through its decisions.
fn load(run_dir: &Path) -> Result<Loaded, CliError> {
    let (dir, s) = read_scenario(run_dir)?;
    if !is_realtime_run(&dir) {
        return Err(CliError::BadInput(format!(
            "{}: not a real-time run of this build (no <role>.deliveries.csv or samples.csv; allowed: a run directory of scripts/run.sh --clock realtime; a lockstep run equals teleop sim bit for bit already)",
            run_dir.display()
        )));
    }
    let n = s.n_slaves();
    let grants = read_grants(&dir, n)?.log;
    let samples: BTreeMap<u64, SampleRecord> = dir
        .samples(s.dof)
        .map_err(bad)?
        .into_iter()
        .map(|r| (r.k, r))
        .collect();
    let mut loaded = Loaded {
        s,
        dir,
        grants,
        samples,
        records: Vec::new(),
        report: ReplayReport {
            source: run_dir.to_path_buf(),
            explained: false,
            processes: BTreeMap::new(),
            sample_mismatches: Vec::new(),
            samples_checked: 0,
            samples_unchecked: 0,
        },
    };
    let s = &loaded.s;
    let layout = TraceLayout {
        dof: s.dof,
        slaves: n,
        task: 2,
    };
    let decisions = loaded.decisions();
    let mut processes = BTreeMap::new();
    let mut sampled = BTreeMap::new();
    let mut records = Vec::new();
    for robot in RobotId::all(n) {
        for part in loaded.dir.trace_parts(robot) {
            if !loaded.dir.file(&part.name).exists() {
                continue;
            }
            let header = layout.robot_header(&robot.tag());
            let rec = read_record(&loaded.dir, s.dt_ns(), part.process, header)?;
            let replayed = match robot {
                RobotId::Master => {
                    replay(MasterNode::new(s), &rec, &decisions, &layout, &mut sampled)
                }
                RobotId::Slave(i) => replay(
                    SlaveNode::new(s, i - 1),
                    &rec,
                    &decisions,
                    &layout,
                    &mut sampled,
                ),
            };
            processes.insert(part.process.stem(), replayed);
            records.push(rec);
        }
    }
    // What the scheduler sent against what the senders had, where a trace shows it.
    let spp = s.steps_per_sample();
    let mut mismatches = Vec::new();
    let (mut checked, mut unchecked) = (0, 0);
    for (k, r) in &loaded.samples {
        let granted = loaded
            .grants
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
    loaded.report = ReplayReport {
        source: run_dir.to_path_buf(),
        explained,
        processes,
        sample_mismatches: mismatches,
        samples_checked: checked,
        samples_unchecked: unchecked,
    };
    loaded.records = records;
    Ok(loaded)
}

/// Runs `teleop replay`.
pub fn run(a: ReplayArgs) -> Result<(), CliError> {
    if let Some(out) = &a.out {
        teleop_files::output::check_out_dir(out, Some(&a.run_dir))
            .map_err(|e| CliError::BadInput(e.to_string()))?;
    }
    let loaded = load(&a.run_dir)?;
    if let Some((word, phrase)) = a.change() {
        let out = a
            .out
            .clone()
            .unwrap_or_else(|| a.run_dir.join(format!("replay-{word}")));
        return counterfactual_run(&a, &loaded, &out, phrase);
    }
    let report = &loaded.report;
    let out = a.out.clone().unwrap_or_else(|| a.run_dir.join("replay"));
    write_report(&out, report)?;
    print_report(report, &out);
    match report.explained {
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

/// `summary.json`'s `replay` of a counterfactual.
#[derive(Debug, Serialize)]
struct ReplayBlock {
    source: PathBuf,
    changed: String,
    /// Whether the run's own replay was bit-identical (its records explain it).
    explained: bool,
    /// The run as its records replay it, nothing changed: the run itself when they
    /// explain it, computed at every step.
    recorded: CostFigures,
    counterfactual: CostFigures,
}

/// The figures a counterfactual is compared by.
#[derive(Debug, Serialize)]
struct CostFigures {
    cost: f64,
    settling_time: Option<f64>,
    diverged: bool,
}

impl CostFigures {
    fn of(s: &teleop_common::trace::Summary) -> Self {
        CostFigures {
            cost: s.cost,
            settling_time: s.settling_time,
            diverged: s.diverged,
        }
    }
}

/// The counterfactual: the run's scenario with the change, its timing replayed;
/// trace.csv, grants.csv and summary.json (with `replay`) in `out`.
fn counterfactual_run(
    a: &ReplayArgs,
    loaded: &Loaded,
    out: &Path,
    changed: String,
) -> Result<(), CliError> {
    let (recorded_s, records, report) = (&loaded.s, &loaded.records, &loaded.report);
    let decisions = &loaded.decisions();
    let mut s = recorded_s.clone();
    let mut changed = changed;
    if let Some(p) = a.protocol {
        if p == recorded_s.protocol {
            changed = format!("protocol {p}, the run's own (its grants kept)");
        }
        s.protocol = p;
    }
    for slave in &mut s.slaves {
        if let Some(k) = a.kp {
            slave.kp = Gain::Scalar(k);
        }
        if let Some(k) = a.kd {
            slave.kd = Gain::Scalar(k);
        }
    }
    s.validate()
        .map_err(|e| CliError::BadInput(format!("--kp/--kd: {e}")))?;
    if let Some(m) = a.mad
        && !teleop_common::config::mad_in_range(m)
    {
        return Err(CliError::BadInput(format!(
            "--mad {m}: allowed is {}",
            teleop_common::config::MAD_RANGE
        )));
    }
    if let Some(m) = a.mad
        && let Some(allowed) = teleop_common::config::off_dt_grid(m, s.dt)
    {
        return Err(CliError::BadInput(format!(
            "--mad {m}: allowed is {allowed}: a delivery takes effect at a step, so a cap between steps is one the loop cannot keep"
        )));
    }
    // The run as its records replay it: the run itself when they explain it, and
    // computed at every step (a soak's trace may hold every K-th only).
    let recorded = {
        let layout = TraceLayout {
            dof: recorded_s.dof,
            slaves: recorded_s.n_slaves(),
            task: 2,
        };
        let mut sink = teleop_files::trace::TraceWriter::new(std::io::sink(), &layout)
            .map_err(|e| io_failed(out, e))?;
        let protocol = teleop_common::sim::build_protocol(recorded_s);
        let change = counterfactual::Change::default();
        counterfactual::run(recorded_s, records, decisions, &change, protocol, &mut sink)
            .map_err(|e| io_failed(out, e))?
            .0
    };
    std::fs::create_dir_all(out).map_err(|e| io_failed(out, e))?;
    let layout = TraceLayout {
        dof: s.dof,
        slaves: s.n_slaves(),
        task: 2,
    };
    let trace_path = out.join("trace.csv");
    let file = std::fs::File::create(&trace_path).map_err(|e| io_failed(&trace_path, e))?;
    let mut trace = teleop_files::trace::TraceWriter::new(std::io::BufWriter::new(file), &layout)
        .map_err(|e| io_failed(&trace_path, e))?;
    let (summary, log) = match a.ideal {
        true => counterfactual::ideal(&s, &mut trace).map_err(CliError::Failed)?,
        false => {
            let change = counterfactual::Change {
                recompute_grants: a.protocol.is_some_and(|p| p != recorded_s.protocol),
                mad_cap_ns: a.mad.map(teleop_common::time::secs_to_ns),
                ..Default::default()
            };
            let protocol = teleop_common::sim::build_protocol(&s);
            counterfactual::run(&s, records, decisions, &change, protocol, &mut trace)
                .map_err(|e| io_failed(&trace_path, e))?
        }
    };
    drop(trace);
    let grants_path = out.join("grants.csv");
    log.write_csv(&grants_path)
        .map_err(|e| io_failed(&grants_path, e))?;
    let faults = teleop_files::summary::FaultReport::new(&s, &log, Vec::new());
    // From the counterfactual's grants alone: the recorded processes' deaths and
    // overruns are the run's (its own summary lists them), not this one's.
    let broken = teleop_files::assumptions::of_simulation(&s, &log, &[], summary.end_time);
    let run = teleop_files::summary::RunSummary::new(
        &s,
        summary.clone(),
        teleop_files::summary::GrantStats::of(&log, s.n_slaves()),
        faults,
        broken,
    );
    let block = ReplayBlock {
        source: a.run_dir.clone(),
        changed: changed.clone(),
        explained: report.explained,
        recorded: CostFigures::of(&recorded),
        counterfactual: CostFigures::of(&summary),
    };
    #[derive(Serialize)]
    struct WithReplay<'a> {
        #[serde(flatten)]
        run: &'a teleop_files::summary::RunSummary,
        replay: &'a ReplayBlock,
    }
    let summary_path = out.join("summary.json");
    teleop_files::write_json(
        &summary_path,
        &WithReplay {
            run: &run,
            replay: &block,
        },
    )
    .map_err(|e| io_failed(&summary_path, e))?;
    let settle = |t: Option<f64>| t.map_or("not settled".to_string(), |t| format!("{t:.3} s"));
    teleop_cli::outln!(
        "{}: {changed}; the run's own records {} it",
        a.run_dir.display(),
        if report.explained {
            "explain"
        } else {
            "do NOT explain"
        }
    );
    teleop_cli::outln!(
        "  recorded:       cost {:.6}, settling {}",
        block.recorded.cost,
        settle(block.recorded.settling_time)
    );
    teleop_cli::outln!(
        "  counterfactual: cost {:.6}, settling {}{}",
        block.counterfactual.cost,
        settle(block.counterfactual.settling_time),
        if summary.diverged { ", diverged" } else { "" }
    );
    teleop_cli::outln!("wrote {}", out.display());
    Ok(())
}

fn io_failed(path: &Path, e: impl std::fmt::Display) -> CliError {
    CliError::Failed(format!("cannot write {}: {e}", path.display()))
}

/// What real time cost a real-time run: its recorded cost beside its replays with
/// each departure from the model removed in turn, and with all of them (ideal
/// timing, `teleop sim`).
#[derive(Debug, Clone)]
pub(crate) struct CostOfRealTime {
    /// Whether the run's records explain it bit for bit.
    pub explained: bool,
    /// The run's cost and settling time as its records replay it (the run itself
    /// when they explain it; computed at every step).
    pub recorded: (f64, Option<f64>),
    /// (what was removed, cost, settling time) per replay.
    pub removed: Vec<(&'static str, f64, Option<f64>)>,
    /// (what was changed, cost, settling time): the same timing under the other
    /// protocol, and with every delay capped at MAD.
    pub counterfactuals: Vec<(String, f64, Option<f64>)>,
    /// The ideal-timing trace, as `teleop sim` writes it.
    pub ideal_trace: Vec<u8>,
}

/// The cost of real time of the run in `dir`; `None` when it is not a real-time
/// run of this build (a simulation, lockstep) or has no `summary.json`.
pub(crate) fn cost_of_real_time(dir: &Path) -> Result<Option<CostOfRealTime>, String> {
    let Ok(run) = RunDir::open(dir) else {
        return Ok(None);
    };
    if !is_realtime_run(&run) {
        return Ok(None);
    }
    let loaded = load(dir).map_err(|e| e.to_string())?;
    let d = loaded.decisions();
    let s = &loaded.s;
    let layout = TraceLayout {
        dof: s.dof,
        slaves: s.n_slaves(),
        task: 2,
    };
    let replayed = |s: &Scenario, change: counterfactual::Change| -> Result<_, String> {
        let mut sink = teleop_files::trace::TraceWriter::new(std::io::sink(), &layout)
            .map_err(|e| e.to_string())?;
        let protocol = teleop_common::sim::build_protocol(s);
        let (summary, _) =
            counterfactual::run(s, &loaded.records, &d, &change, protocol, &mut sink)
                .map_err(|e| e.to_string())?;
        Ok((summary.cost, summary.settling_time))
    };
    // The run as its records replay it (the run itself when they explain it).
    let recorded = replayed(s, counterfactual::Change::default())?;
    let mut removed = Vec::new();
    let mut counterfactuals = Vec::new();
    for (what, change) in [
        (
            "overruns (no step with the torque held)",
            counterfactual::Change {
                no_overruns: true,
                ..Default::default()
            },
        ),
        (
            "late deliveries (each at its t_k's step)",
            counterfactual::Change {
                no_late: true,
                ..Default::default()
            },
        ),
        (
            "lost samples (every delivery carries its instant's samples)",
            counterfactual::Change {
                on_time_samples: true,
                ..Default::default()
            },
        ),
    ] {
        let (cost, settling) = replayed(s, change)?;
        removed.push((what, cost, settling));
    }
    let (cost, settling) = replayed(
        s,
        counterfactual::Change {
            no_deaths: true,
            ..Default::default()
        },
    )?;
    removed.push((
        "process deaths (every robot's first process lives the whole run)",
        cost,
        settling,
    ));
    // Safe holds removed: a link that never times out (the robots chase their last
    // command through every silence).
    let mut no_holds = s.clone();
    no_holds.link.timeout = u32::MAX;
    let (cost, settling) = replayed(&no_holds, counterfactual::Change::default())?;
    removed.push(("safe holds (the link never times out)", cost, settling));
    let mut other = s.clone();
    other.protocol = match s.protocol {
        teleop_common::config::ProtocolKind::Rr => teleop_common::config::ProtocolKind::Tod,
        teleop_common::config::ProtocolKind::Tod => teleop_common::config::ProtocolKind::Rr,
    };
    let (cost, settling) = replayed(
        &other,
        counterfactual::Change {
            recompute_grants: true,
            ..Default::default()
        },
    )?;
    counterfactuals.push((
        format!("under {} (grants recomputed)", other.protocol),
        cost,
        settling,
    ));
    let cap = counterfactual::Change {
        mad_cap_ns: Some(teleop_common::time::secs_to_ns(s.mad)),
        ..Default::default()
    };
    let (cost, settling) = replayed(s, cap)?;
    counterfactuals.push((
        format!("every delay capped at MAD = {} s", s.mad),
        cost,
        settling,
    ));
    let mut ideal_trace = Vec::new();
    let mut writer = teleop_files::trace::TraceWriter::new(&mut ideal_trace, &layout)
        .map_err(|e| e.to_string())?;
    let (ideal, _) = counterfactual::ideal(s, &mut writer)?;
    drop(writer);
    removed.push((
        "every departure: ideal timing (teleop sim)",
        ideal.cost,
        ideal.settling_time,
    ));
    Ok(Some(CostOfRealTime {
        explained: loaded.report.explained,
        recorded,
        removed,
        counterfactuals,
        ideal_trace,
    }))
}

/// `teleop sim --timing RUN_DIR`: scenario `s` run through the recorded timing of a
/// real-time run (its processes' lives, overruns, delays and sample instants, as
/// the counterfactual keeps them); grants recomputed when `s`'s protocol is not the
/// run's. `s` must be the run's system: the same N, n, dt and h.
pub(crate) fn timed_sim(
    run_dir: &Path,
    s: &Scenario,
    trace: &mut teleop_files::trace::TraceWriter<impl std::io::Write>,
) -> Result<(teleop_common::trace::Summary, GrantLog), CliError> {
    let loaded = load(run_dir)?;
    let r = &loaded.s;
    let same = [
        ("slaves", r.n_slaves() as f64, s.n_slaves() as f64),
        ("dof", r.dof as f64, s.dof as f64),
        ("dt", r.dt, s.dt),
        ("sampling", r.sampling, s.sampling),
        ("duration", r.duration, s.duration),
    ];
    if let Some((field, run, ours)) = same.iter().find(|(_, a, b)| a != b) {
        return Err(CliError::BadInput(format!(
            "--timing {}: the run has {field} = {run}, the scenario {field} = {ours} (allowed: the run's {field})",
            run_dir.display()
        )));
    }
    let change = counterfactual::Change {
        recompute_grants: s.protocol != r.protocol,
        ..Default::default()
    };
    let protocol = teleop_common::sim::build_protocol(s);
    counterfactual::run(
        s,
        &loaded.records,
        &loaded.decisions(),
        &change,
        protocol,
        trace,
    )
    .map_err(|e| CliError::Failed(format!("trace: {e}")))
}
