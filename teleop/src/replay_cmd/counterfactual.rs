//! The counterfactual: a real-time run's measured timing replayed as one closed
//! loop with one thing changed (`teleop replay RUN_DIR --protocol | --kp | --kd |
//! --mad`), to read off what that timing would have cost.
//!
//! What is kept, and how each is defined:
//! - **every robot process's life**: it runs from its first step
//!   (`<role>.start.json`) to the last step any of its files shows (a killed
//!   process's trace is the last to be flushed; a restart comes back at its own
//!   first step, fresh, as the process did); a robot with no process at a step has no state there (its columns are
//!   NaN, and the row is left out of the summary, as `teleop merge` does);
//! - **overruns**: the steps each process ran with the torque held (`held.csv`);
//! - **delays**: each receiver applies the delivery of instant k at the step it
//!   applied it in the run (its `deliveries.csv`), whatever the delivery now
//!   carries; a packet it never applied (lost, or it was dead) it does not get;
//!   with `--mad M` a delivery applied later than s_k + M takes effect at the first
//!   step at or after s_k + M instead (the delays capped at the bound);
//! - **samples**: the master's sample a delivery carried was of the instant it was
//!   in the run (`samples.csv`), taken now from the counterfactual's own master; the
//!   same for the granted slave when it is the run's; a slave the counterfactual
//!   grants in its place sends its sample of k if it was running (and not stalled)
//!   at s_k, else its latest;
//! - **the network's view**: who was lost at each s_k (`grants.csv`); a slave is live
//!   at s_k when it was not lost and its process ran, not stalled, at s_k.
//!
//! What is recomputed: every trajectory, and with `--protocol` the grant at every
//! instant (RR's cycle or TOD's largest weighted error over the live slaves); with
//! the run's own protocol the recorded grants are kept, so that with nothing
//! changed the counterfactual is the run itself (tested).

use super::{Decisions, Record};
use nalgebra::DVector;
use teleop_common::RobotId;
use teleop_common::config::Scenario;
use teleop_common::fault::Fault;
use teleop_common::network::Grant;
use teleop_common::node::{Delivery, MasterNode, Node, SlaveNode, integrate, tick};
use teleop_common::protocol::{GrantContext, Protocol};
use teleop_common::time::{step_at_or_after, step_time};
use teleop_common::trace::{Summary, SummaryBuilder, TraceLayout};
use teleop_files::grants::GrantLog;
use teleop_files::replay::HeldSpan;
use teleop_files::trace::TraceWriter;

/// What changes.
#[derive(Debug, Clone, Default)]
pub(super) struct Change {
    /// Another protocol: the grants are recomputed.
    pub recompute_grants: bool,
    /// Delays capped at this bound (ns).
    pub mad_cap_ns: Option<i64>,
    /// Overruns removed: no step runs with the torque held.
    pub no_overruns: bool,
    /// Late deliveries removed: each takes effect at the first step at or after its
    /// t_k, as the model has it.
    pub no_late: bool,
    /// Lost samples removed: every delivery carries its own instant's samples.
    pub on_time_samples: bool,
    /// Process deaths removed: every robot's first process lives the whole run
    /// (its restarts' held steps kept), takes every delivery the network did not
    /// lose (at the run's step where a process of it applied one, else at t_k's),
    /// and sends its own instant's sample while the run's robot was dead.
    pub no_deaths: bool,
}

/// One robot process's span of life and its catch-ups.
struct Life {
    incarnation: u32,
    first: i64,
    last: i64,
    held: Vec<HeldSpan>,
}

/// A robot: its node while a process of it runs.
enum Arm {
    Master(MasterNode),
    Slave(SlaveNode),
}

impl Arm {
    fn node(&mut self) -> &mut dyn NodeOps {
        match self {
            Arm::Master(m) => m,
            Arm::Slave(s) => s,
        }
    }

    fn q(&self) -> &[f64] {
        match self {
            Arm::Master(m) => m.robot.plant.state.q.as_slice(),
            Arm::Slave(s) => s.robot.plant.state.q.as_slice(),
        }
    }
}

/// The node operations the loop needs, object-safe over both robots.
trait NodeOps {
    fn apply_at(&mut self, d: &Delivery, step: i64);
    fn tick_at(&mut self, j: i64, dt_ns: i64, held: bool);
    fn integrate_at(&mut self, j: i64, dt_ns: i64, total: i64);
    fn rejoin_at(&mut self, step: i64);
}

impl<N: Node> NodeOps for N {
    fn apply_at(&mut self, d: &Delivery, step: i64) {
        self.apply(d, step);
    }
    fn tick_at(&mut self, j: i64, dt_ns: i64, held: bool) {
        tick(self, j, dt_ns, held);
    }
    fn integrate_at(&mut self, j: i64, dt_ns: i64, total: i64) {
        integrate(self, j, dt_ns, total);
    }
    fn rejoin_at(&mut self, step: i64) {
        self.rejoin(step);
    }
}

/// A packet of the counterfactual: what instant k's deliveries carry.
struct Packet {
    k: u64,
    s_k_ns: i64,
    slave: Option<usize>,
    master_fresh: bool,
    cut: Option<usize>,
    members: Vec<bool>,
    qm: Vec<f64>,
    qs: Vec<f64>,
    /// The step each robot applies it at (`None`: never).
    at: Vec<Option<i64>>,
}

/// Runs the counterfactual of scenario `s` (the run's, with the change applied) on
/// the run's records; writes `trace.csv` to `trace` and returns the summary and the
/// grants it made.
pub(super) fn run(
    s: &Scenario,
    records: &[Record],
    d: &Decisions,
    change: &Change,
    mut protocol: Box<dyn Protocol>,
    trace: &mut TraceWriter<impl std::io::Write>,
) -> std::io::Result<(Summary, GrantLog)> {
    let n = s.n_slaves();
    let robots = n + 1;
    let (dt_ns, spp, total) = (s.dt_ns(), s.steps_per_sample(), s.total_steps());
    let mut lives: Vec<Vec<Life>> = (0..robots).map(|_| Vec::new()).collect();
    let mut applied: Vec<std::collections::BTreeMap<u64, i64>> =
        (0..robots).map(|_| Default::default()).collect();
    for rec in records {
        let teleop_files::run_dir::Process::Robot(robot, incarnation) = rec.process else {
            continue;
        };
        if rec.last < rec.first {
            continue;
        }
        let r = robot.index();
        lives[r].push(Life {
            incarnation,
            first: rec.first,
            last: rec.last,
            held: match change.no_overruns {
                true => Vec::new(),
                false => rec.held.clone(),
            },
        });
        for dr in &rec.deliveries {
            applied[r].insert(dr.k, dr.applied_ns / dt_ns);
        }
    }
    for l in &mut lives {
        l.sort_by_key(|x| x.first);
        if change.no_deaths && !l.is_empty() {
            let mut held: Vec<HeldSpan> = l.iter().flat_map(|x| x.held.clone()).collect();
            held.sort_by_key(|h| h.from_step);
            *l = vec![Life {
                incarnation: 0,
                first: 0,
                last: total,
                held,
            }];
        }
    }
    // Where a robot was dead in the run: the instants whose sample it did not send.
    let dead_at = |r: usize, k: u64| -> bool {
        let j = k as i64 * spp;
        !records.iter().any(|rec| {
            matches!(rec.process, teleop_files::run_dir::Process::Robot(id, _) if id.index() == r)
                && (rec.first..=rec.last).contains(&j)
        })
    };
    let life_at = |r: usize, j: i64| lives[r].iter().find(|l| (l.first..=l.last).contains(&j));
    let layout = TraceLayout {
        dof: s.dof,
        slaves: n,
        task: 2,
    };
    let mut arms: Vec<Option<Arm>> = (0..robots).map(|_| None).collect();
    // Each robot's sample of each instant it ran at.
    let mut sampled: Vec<Vec<Option<Vec<f64>>>> = vec![Vec::new(); robots];
    let mut last_sent = vec![DVector::<f64>::zeros(s.dof); n];
    let mut slave_q = vec![DVector::<f64>::zeros(s.dof); n];
    let mut live = vec![false; n];
    let mut in_flight: Vec<Packet> = Vec::new();
    let mut log = GrantLog::with_capacity((total / spp) as usize + 2);
    let mut summary = SummaryBuilder::new(layout, s.duration, s.dt);
    let mut row = vec![0.0; layout.width()];
    for j in 0..=total {
        // Processes that start now come fresh; robots without one have no state.
        for (r, slot) in arms.iter_mut().enumerate() {
            match life_at(r, j) {
                Some(l) if l.first == j || slot.is_none() => {
                    let mut arm = match RobotId::from_index(r) {
                        RobotId::Master => Arm::Master(MasterNode::new(s)),
                        RobotId::Slave(i) => Arm::Slave(SlaveNode::new(s, i - 1)),
                    };
                    if l.incarnation > 0 {
                        arm.node().rejoin_at(j);
                    }
                    *slot = Some(arm);
                }
                Some(_) => {}
                None => *slot = None,
            }
        }
        let held_at = |r: usize| life_at(r, j).is_some_and(|l| HeldSpan::at(&l.held, j).is_some());
        if j % spp == 0 {
            let k = (j / spp) as u64;
            for r in 0..robots {
                let q = arms[r].as_ref().map(|a| a.q().to_vec());
                sampled[r].push(q);
            }
            let dead: Vec<bool> = (0..robots)
                .map(|r| change.no_deaths && dead_at(r, k))
                .collect();
            if let Some(p) = grant(
                s,
                d,
                change,
                &dead,
                k,
                j,
                &sampled,
                &held_at,
                &mut live,
                &mut slave_q,
                &mut last_sent,
                protocol.as_mut(),
                &applied,
                &mut log,
            ) {
                in_flight.push(p);
            }
        }
        for (r, slot) in arms.iter_mut().enumerate() {
            let held = held_at(r);
            let Some(arm) = slot.as_mut() else {
                continue;
            };
            if !held {
                for p in in_flight.iter_mut() {
                    if p.at[r].is_some_and(|a| a <= j) {
                        p.at[r] = None;
                        let q = match r {
                            0 => p.qs.as_slice(),
                            _ => p.qm.as_slice(),
                        };
                        let delivery = Delivery {
                            k: p.k,
                            slave: p.slave,
                            master_fresh: p.master_fresh,
                            cut: p.cut,
                            members: &p.members,
                            q,
                        };
                        arm.node().apply_at(&delivery, j);
                    }
                }
            }
            arm.node().tick_at(j, dt_ns, held);
        }
        in_flight.retain(|p| p.at.iter().any(Option::is_some) && p.s_k_ns <= total * dt_ns);
        // The row, as `teleop merge` joins it: NaN where a robot has no process.
        row.fill(f64::NAN);
        row[0] = step_time(j, dt_ns);
        let mut complete = true;
        let qm: Option<Vec<f64>> = match &arms[0] {
            Some(Arm::Master(m)) => {
                m.record(&layout, &mut row);
                Some(m.robot.plant.state.q.as_slice().to_vec())
            }
            _ => None,
        };
        for arm in arms.iter().skip(1) {
            match (arm, &qm) {
                (Some(Arm::Slave(sl)), Some(q)) => sl.record(&layout, q, &mut row),
                (Some(Arm::Slave(sl)), None) => {
                    sl.robot.record(&layout, layout.slave(sl.index), &mut row);
                    complete = false;
                }
                _ => complete = false,
            }
        }
        complete &= qm.is_some();
        trace.row(&row)?;
        if complete && summary.push(&row) {
            break;
        }
        for arm in arms.iter_mut().flatten() {
            arm.node().integrate_at(j, dt_ns, total);
        }
    }
    trace.flush()?;
    Ok((summary.finish(), log))
}

/// A robot's latest sample at or before instant k.
fn latest(hist: &[Option<Vec<f64>>], k: u64) -> Option<Vec<f64>> {
    hist[..=(k as usize).min(hist.len().saturating_sub(1))]
        .iter()
        .rev()
        .find_map(|q| q.clone())
}

/// Instant k's grant and its packet (`None` when the run lost it).
#[allow(clippy::too_many_arguments)]
fn grant(
    s: &Scenario,
    d: &Decisions,
    change: &Change,
    dead: &[bool],
    k: u64,
    j: i64,
    sampled: &[Vec<Option<Vec<f64>>>],
    held_at: &dyn Fn(usize) -> bool,
    live: &mut [bool],
    slave_q: &mut [DVector<f64>],
    last_sent: &mut [DVector<f64>],
    protocol: &mut dyn Protocol,
    applied: &[std::collections::BTreeMap<u64, i64>],
    log: &mut GrantLog,
) -> Option<Packet> {
    let n = s.n_slaves();
    let recorded = d
        .grants
        .records()
        .get(k as usize)
        .filter(|r| r.grant.k == k)?;
    let sample = d.samples.get(&k);
    let lost = d.grants.lost_at(k).to_vec();
    let running = |r: usize| sampled[r].get(k as usize).is_some_and(Option::is_some) && !held_at(r);
    for i in 0..n {
        live[i] = !lost.get(i + 1).copied().unwrap_or(false) && running(i + 1);
        if let Some(q) = latest(&sampled[i + 1], k) {
            slave_q[i].copy_from_slice(&q);
        }
    }
    let slave = match change.recompute_grants {
        false => recorded.grant.slave,
        true => protocol.select(&GrantContext {
            k,
            samples: slave_q,
            last_sent,
            live,
        }),
    };
    // The instants the samples were of: the run's for the master and for the run's
    // granted slave; for another slave, k when it ran at s_k, else its latest.
    let master_k = match change.on_time_samples || dead[0] {
        true => k,
        false => sample.and_then(|x| x.master_k).unwrap_or(k),
    };
    let slave_k = match slave {
        Some(i) if Some(i) == recorded.grant.slave && !change.on_time_samples && !dead[i + 1] => {
            sample.and_then(|x| x.slave_k).unwrap_or(k)
        }
        _ => k,
    };
    let qm = latest(&sampled[0], master_k).unwrap_or_else(|| vec![0.0; s.dof]);
    let qs = slave
        .and_then(|i| latest(&sampled[i + 1], slave_k))
        .unwrap_or_else(|| vec![f64::NAN; s.dof]);
    if let Some(i) = slave {
        // `eq:update_qsi`: what TOD measures its next errors from.
        last_sent[i].copy_from_slice(&qs);
    }
    let g = Grant {
        slave,
        ..recorded.grant
    };
    let lost_flags: Vec<bool> = (0..=n)
        .map(|r| lost.get(r).copied().unwrap_or(false))
        .collect();
    log.granted(g, &lost_flags);
    if recorded.grant.fault == Fault::Loss {
        return None;
    }
    let s_k_ns = recorded.grant.s_k_ns;
    let at: Vec<Option<i64>> = applied
        .iter()
        .map(|a| {
            let mut step = match (a.get(&k), change.no_deaths) {
                (Some(step), _) => *step,
                (None, true) => step_at_or_after(recorded.grant.arrival_ns, s.dt_ns()),
                (None, false) => return None,
            };
            if change.no_late {
                step = step.min(step_at_or_after(recorded.grant.arrival_ns, s.dt_ns()));
            }
            if let Some(mad) = change.mad_cap_ns {
                step = step.min(step_at_or_after(s_k_ns + mad, s.dt_ns()));
            }
            Some(step.max(j))
        })
        .collect();
    if let Some(first) = at.iter().flatten().min() {
        log.sent(k, *first * s.dt_ns());
    }
    Some(Packet {
        k,
        s_k_ns,
        slave,
        master_fresh: master_k == k,
        cut: d.faults.cut_at(s_k_ns),
        members: {
            let mut m = vec![false; n];
            d.members(k, &mut m);
            m
        },
        qm,
        qs,
        at,
    })
}

/// `--ideal`: the scenario's own delay model and no overruns, as `teleop sim` runs
/// it; the trace to `trace`.
pub(super) fn ideal(
    s: &Scenario,
    trace: &mut TraceWriter<impl std::io::Write>,
) -> Result<(Summary, GrantLog), String> {
    struct Rec<'a, W: std::io::Write> {
        trace: &'a mut TraceWriter<W>,
        grants: GrantLog,
        error: Option<std::io::Error>,
    }
    impl<W: std::io::Write> teleop_common::sim::Observer for Rec<'_, W> {
        fn grant(&mut self, g: &Grant, lost: &[bool]) {
            self.grants.granted(*g, lost);
        }
        fn delivered(&mut self, g: &Grant, _step: i64, at_ns: i64) {
            self.grants.sent(g.k, at_ns);
        }
        fn row(&mut self, _step: i64, row: &[f64]) {
            if self.error.is_none()
                && let Err(e) = self.trace.row(row)
            {
                self.error = Some(e);
            }
        }
    }
    let mut sim = teleop_common::sim::Simulation::new(s).map_err(|e| e.to_string())?;
    let mut rec = Rec {
        trace,
        grants: GrantLog::with_capacity((s.duration / s.sampling) as usize + 2),
        error: None,
    };
    let summary = sim.run(&mut rec);
    if let Some(e) = rec.error {
        return Err(e.to_string());
    }
    rec.trace.flush().map_err(|e| e.to_string())?;
    Ok((summary, rec.grants))
}
