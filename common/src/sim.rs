//! The reference simulator: the whole closed loop in one process, deterministic.
//!
//! It is built from the same pieces as the process testbed: a [`MasterNode`], N
//! [`SlaveNode`]s and a [`Network`]. Per integration step j (t = j·dt):
//! 1. if t is a sampling instant s_k, every robot's q(s_k) is sampled and the network
//!    grants one slave and puts the samples in flight;
//! 2. every packet whose arrival t_k ≤ t lands: the master's hold q̂_si of the granted
//!    slave and every slave's hold q̂_m are updated (a sample takes effect at the
//!    first step at or after its arrival);
//! 3. each robot computes its torque from its state and holds, the row is recorded,
//!    and each plant is integrated over [t, t + dt] with that torque held.
//!
//! Identical inputs give bit-identical outputs: every decision is taken on integer
//! nanoseconds and every floating-point operation happens in a fixed order.

use crate::RobotId;
use crate::config::{ProtocolKind, Scenario, dvec};
use crate::control::{MasterController, PairGains, SlaveController};
use crate::force::RobotEnvironment;
use crate::hold::ZeroOrderHold;
use crate::link::{LinkWatch, SafeHoldSpan};
use crate::model::Plant;
use crate::network::{Grant, Network};
use crate::protocol::{Protocol, RoundRobin, TryOnceDiscard};
use crate::time::step_time;
use crate::trace::{Summary, SummaryBuilder, TraceLayout};
use nalgebra::DVector;

fn link_watch(s: &Scenario) -> LinkWatch {
    LinkWatch::new(
        &s.link,
        s.steps_per_sample(),
        crate::time::secs_to_ns(s.mad),
        s.dt_ns(),
    )
}

fn pair_gains(s: &Scenario, i: usize) -> PairGains {
    PairGains {
        kp: s.kp(i),
        kd: s.kd(i),
        gamma: dvec(&s.slaves[i].gamma),
    }
}

/// One simulated robot with what its last control tick computed: the arm half
/// shared by the master and the slaves.
#[derive(Debug)]
pub struct Robot {
    /// The simulated arm.
    pub plant: Plant,
    /// Control torque τ of the last tick, held over the step.
    pub tau: DVector<f64>,
    /// External torque f at the last tick (for the trace; the integrator evaluates
    /// f at every stage).
    pub force: DVector<f64>,
    /// End-effector position at the last tick.
    pub position: DVector<f64>,
}

impl Robot {
    fn new(plant: Plant) -> Self {
        let (n, task) = (plant.arm().dof(), plant.arm().task_dim());
        Robot {
            plant,
            tau: DVector::zeros(n),
            force: DVector::zeros(n),
            position: DVector::zeros(task),
        }
    }

    /// Measures f and the end-effector position at time t.
    pub fn sense(&mut self, t: f64) {
        self.plant.external_torque(t, &mut self.force);
        self.plant.end_effector(&mut self.position);
    }

    /// Integrates over [t, t + dt] with the τ of the last tick.
    pub fn integrate(&mut self, t: f64, dt: f64) {
        self.plant.integrate(t, dt, &self.tau);
    }

    /// Writes this robot's q, q̇, τ, f and position into the block at `off`.
    pub fn record(&self, layout: &TraceLayout, off: usize, row: &mut [f64]) {
        let n = layout.dof;
        row[off..off + n].copy_from_slice(self.plant.state.q.as_slice());
        row[off + layout.dq()..][..n].copy_from_slice(self.plant.state.dq.as_slice());
        row[off + layout.tau()..][..n].copy_from_slice(self.tau.as_slice());
        row[off + layout.force()..][..n].copy_from_slice(self.force.as_slice());
        row[off + layout.position()..][..layout.task].copy_from_slice(self.position.as_slice());
    }
}

/// The master robot: arm, controller `eq:taum` and holds q̂_si.
#[derive(Debug)]
pub struct MasterNode {
    /// The arm and its last tick.
    pub robot: Robot,
    controller: MasterController,
    holds: Vec<ZeroOrderHold>,
    /// Slaves in the average: not lost, as the last delivery said, and heard since.
    members: Vec<bool>,
    /// Slaves back from being lost whose first new sample has not landed yet: their
    /// hold is from before the outage, so they stay out of the average until it does.
    awaiting: Vec<bool>,
    /// members ∧ ¬awaiting: who the average is taken over.
    in_average: Vec<bool>,
    /// Whether the network is heard.
    pub link: LinkWatch,
}

impl MasterNode {
    /// The master of a validated scenario.
    pub fn new(s: &Scenario) -> Self {
        let m = &s.master;
        let env = RobotEnvironment {
            push: m.force.clone(),
            wall: None,
        };
        let plant = Plant::new(m.arm.build(), Box::new(env), dvec(&m.q0), dvec(&m.dq0));
        let pairs = (0..s.n_slaves()).map(|i| pair_gains(s, i)).collect();
        MasterNode {
            robot: Robot::new(plant),
            controller: MasterController::new(pairs, s.master_law),
            holds: vec![ZeroOrderHold::zero(s.dof); s.n_slaves()],
            members: vec![true; s.n_slaves()],
            awaiting: vec![false; s.n_slaves()],
            in_average: vec![true; s.n_slaves()],
            link: link_watch(s),
        }
    }

    /// Joins a running session at step `step` (a restarted process): safe hold until
    /// the network is heard, and no slave in the average until its first sample
    /// lands, since every hold is still the paper's initial q̂ = 0.
    pub fn rejoin(&mut self, step: i64) {
        self.link.start_lost(step);
        self.awaiting.fill(true);
        self.in_average.fill(false);
    }

    /// A slave sample q_si(s_k) lands (`eq:update_qsi`); false if it was not newer.
    pub fn receive(&mut self, slave: usize, k: u64, q: &[f64]) -> bool {
        let fresh = self.holds.get_mut(slave).is_some_and(|h| h.update(k, q));
        if fresh && let Some(a) = self.awaiting.get_mut(slave) {
            *a = false;
            self.in_average[slave] = self.members[slave];
        }
        fresh
    }

    /// A delivery of step `step` landed: the network is heard, and `members` (one flag
    /// per slave, false for a lost one) is who the average is taken over.
    pub fn delivered(&mut self, step: i64, members: impl Iterator<Item = bool>) {
        self.link.heard(step);
        for (((m, a), avg), now) in self
            .members
            .iter_mut()
            .zip(&mut self.awaiting)
            .zip(&mut self.in_average)
            .zip(members)
        {
            if now && !*m {
                *a = true;
            }
            *m = now;
            *avg = now && !*a;
        }
    }

    /// The slaves in the master's average.
    pub fn in_average(&self) -> &[bool] {
        &self.in_average
    }

    /// The holds q̂_si.
    pub fn holds(&self) -> &[ZeroOrderHold] {
        &self.holds
    }

    /// The control tick of step `step` at time t: τ_m from the state and the holds
    /// (the safe hold while the network is not heard), f_m, position.
    pub fn control(&mut self, step: i64, t: f64) {
        let r = &mut self.robot;
        let st = &r.plant.state;
        if self.link.check(step) {
            self.controller.torque(
                r.plant.arm(),
                &st.q,
                &st.dq,
                self.holds.iter().map(ZeroOrderHold::value),
                &self.in_average,
                &mut r.tau,
            );
        } else {
            self.controller
                .safe_hold(r.plant.arm(), &st.q, &st.dq, &mut r.tau);
        }
        r.sense(t);
    }

    /// Writes the master's columns of a trace row.
    pub fn record(&self, layout: &TraceLayout, row: &mut [f64]) {
        self.robot.record(layout, layout.master(), row);
    }
}

/// Slave i: arm (with the wall, if any), controller `eq:taus`, hold q̂_m.
#[derive(Debug)]
pub struct SlaveNode {
    /// The arm and its last tick.
    pub robot: Robot,
    controller: SlaveController,
    hold: ZeroOrderHold,
    /// 0-based index i − 1.
    pub index: usize,
    /// Whether the master is heard.
    pub link: LinkWatch,
}

impl SlaveNode {
    /// Slave `index` (0-based) of a validated scenario.
    pub fn new(s: &Scenario, index: usize) -> Self {
        let c = &s.slaves[index];
        let env = RobotEnvironment {
            push: Default::default(),
            wall: s.wall,
        };
        let plant = Plant::new(c.arm.build(), Box::new(env), dvec(&c.q0), dvec(&c.dq0));
        SlaveNode {
            robot: Robot::new(plant),
            controller: SlaveController::new(pair_gains(s, index)),
            hold: ZeroOrderHold::zero(s.dof),
            index,
            link: link_watch(s),
        }
    }

    /// Joins a running session at step `step` (a restarted process): safe hold until
    /// the first q_m lands, rather than chase the initial q̂_m = 0.
    pub fn rejoin(&mut self, step: i64) {
        self.link.start_lost(step);
    }

    /// Whether a delivery reaches this slave: not while an outage cuts it off, and
    /// only with a q_m that reached the network at s_k (a stale one is not news).
    pub fn is_for_me(&self, master_fresh: bool, cut: Option<usize>) -> bool {
        master_fresh && cut != Some(self.index)
    }

    /// The master's sample q_m(s_k) lands at step `step`; false if it was not newer.
    pub fn receive(&mut self, step: i64, k: u64, q: &[f64]) -> bool {
        self.link.heard(step);
        self.hold.update(k, q)
    }

    /// The hold q̂_m.
    pub fn hold(&self) -> &ZeroOrderHold {
        &self.hold
    }

    /// The control tick of step `step` at time t: τ_si from the state and q̂_m (the
    /// safe hold while the master is not heard), f_si, position.
    pub fn control(&mut self, step: i64, t: f64) {
        let r = &mut self.robot;
        let st = &r.plant.state;
        if self.link.check(step) {
            self.controller
                .torque(r.plant.arm(), &st.q, &st.dq, self.hold.value(), &mut r.tau);
        } else {
            self.controller
                .safe_hold(r.plant.arm(), &st.q, &st.dq, &mut r.tau);
        }
        r.sense(t);
    }

    /// Writes slave i's columns of a trace row, e_i = q_m − (q_si − γ_i) included
    /// (`q_master` is q_m at the same step).
    pub fn record(&self, layout: &TraceLayout, q_master: &[f64], row: &mut [f64]) {
        self.robot.record(layout, layout.slave(self.index), row);
        write_error(
            layout,
            self.index,
            q_master,
            self.controller.gains().gamma.as_slice(),
            row,
        );
    }
}

/// e_i = q_m − (q_si − γ_i) into row, from the row's own q_si. One function so that
/// the simulator and the trace merger compute it with the same operations.
pub fn write_error(
    layout: &TraceLayout,
    slave: usize,
    q_master: &[f64],
    gamma: &[f64],
    row: &mut [f64],
) {
    let off = layout.slave(slave);
    for j in 0..layout.dof {
        row[off + layout.error() + j] = q_master[j] - (row[off + j] - gamma[j]);
    }
}

/// The protocol a scenario names, with its parameters.
pub fn build_protocol(s: &Scenario) -> Box<dyn Protocol> {
    match s.protocol {
        ProtocolKind::Rr => Box::new(RoundRobin::new(s.rr_order0())),
        ProtocolKind::Tod => Box::new(TryOnceDiscard::new(
            (0..s.n_slaves()).map(|i| s.tod_weight(i)).collect(),
        )),
    }
}

/// The network a validated scenario describes.
pub fn build_network(s: &Scenario) -> Result<Network, crate::delay::DelayError> {
    let delay = s.delay.build(s.mad, &s.base_dir)?;
    // FIFO keeps at most ⌈max delay/h⌉ + 1 packets in flight.
    let room = (s.faults.max_delay(s.mad) / s.sampling).ceil() as usize + 2;
    Ok(Network::new(
        build_protocol(s),
        delay,
        s.n_slaves(),
        s.dof,
        s.sampling_ns(),
        room,
        s.link.timeout,
        crate::fault::FaultInjector::new(&s.faults),
    ))
}

/// Receives what a simulation produces, as it produces it.
pub trait Observer {
    /// A sampling instant's grant, with the robots lost at its s_k (0 the master).
    fn grant(&mut self, _grant: &Grant, _lost: &[bool]) {}
    /// A packet took effect at step `step`.
    fn delivered(&mut self, _grant: &Grant, _step: i64) {}
    /// A trace row (every step).
    fn row(&mut self, _step: i64, _row: &[f64]) {}
}

/// An observer that ignores everything.
impl Observer for () {}

/// The closed loop of a scenario.
#[derive(Debug)]
pub struct Simulation {
    /// The master robot.
    pub master: MasterNode,
    /// The slave robots.
    pub slaves: Vec<SlaveNode>,
    /// The network.
    pub network: Network,
    layout: TraceLayout,
    dt_ns: i64,
    steps_per_sample: i64,
    total_steps: i64,
    slave_q: Vec<DVector<f64>>,
    row: Vec<f64>,
    summary: SummaryBuilder,
    next_step: i64,
    finished: bool,
}

/// Why a simulation cannot be set up.
#[derive(Debug, Clone, PartialEq)]
pub enum SimError {
    /// The scenario's delay model failed to build (see [`crate::delay::DelayError`]).
    Delay(crate::delay::DelayError),
}

impl std::fmt::Display for SimError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            SimError::Delay(e) => write!(f, "delay model: {e}"),
        }
    }
}

impl std::error::Error for SimError {}

impl Simulation {
    /// The closed loop of a validated scenario.
    pub fn new(s: &Scenario) -> Result<Self, SimError> {
        let master = MasterNode::new(s);
        let slaves: Vec<_> = (0..s.n_slaves()).map(|i| SlaveNode::new(s, i)).collect();
        let layout = TraceLayout {
            dof: s.dof,
            slaves: s.n_slaves(),
            task: master.robot.plant.arm().task_dim(),
        };
        Ok(Simulation {
            network: build_network(s).map_err(SimError::Delay)?,
            slave_q: vec![DVector::zeros(s.dof); s.n_slaves()],
            row: vec![0.0; layout.width()],
            summary: SummaryBuilder::new(layout, s.duration, s.dt),
            master,
            slaves,
            layout,
            dt_ns: s.dt_ns(),
            steps_per_sample: s.steps_per_sample(),
            total_steps: s.total_steps(),
            next_step: 0,
            finished: false,
        })
    }

    /// The trace layout.
    pub fn layout(&self) -> TraceLayout {
        self.layout
    }

    /// Runs to the end (or to divergence) and returns the summary.
    pub fn run(&mut self, obs: &mut dyn Observer) -> Summary {
        while self.step(obs) {}
        self.summary.finish()
    }

    /// The step about to run.
    pub fn current_step(&self) -> i64 {
        self.next_step
    }

    /// The summary of the steps run so far.
    pub fn summary(&self) -> Summary {
        self.summary.finish()
    }

    /// Every robot's safe-hold spans so far, the master first.
    pub fn safe_holds(&self) -> Vec<crate::link::RobotSafeHolds> {
        let hold = |robot: String, spans: &[SafeHoldSpan]| crate::link::RobotSafeHolds {
            robot,
            spans: spans.to_vec(),
        };
        std::iter::once(hold(RobotId::Master.name(), self.master.link.spans()))
            .chain(
                self.slaves
                    .iter()
                    .map(|s| hold(RobotId::slave(s.index).name(), s.link.spans())),
            )
            .collect()
    }

    /// Runs one integration step (sampling, arrivals, control, record, integrate);
    /// false once the run is over (its end, or divergence).
    pub fn step(&mut self, obs: &mut dyn Observer) -> bool {
        let step = self.next_step;
        if self.finished {
            return false;
        }
        let t = step_time(step, self.dt_ns);
        if step % self.steps_per_sample == 0 {
            for (buf, s) in self.slave_q.iter_mut().zip(&self.slaves) {
                buf.copy_from(&s.robot.plant.state.q);
            }
            let g = self
                .network
                .sample(&self.master.robot.plant.state.q, &self.slave_q);
            obs.grant(&g, self.network.lost());
        }
        while let Some(p) = self.network.pop_arrived(step * self.dt_ns) {
            let g = p.grant;
            self.master.delivered(step, p.members.iter().copied());
            if let Some(i) = g.slave {
                self.master.receive(i, g.k, p.q_slave.as_slice());
            }
            for s in &mut self.slaves {
                if s.is_for_me(p.master_fresh, p.cut) {
                    s.receive(step, g.k, p.q_master.as_slice());
                }
            }
            obs.delivered(&g, step);
            self.network.recycle(p);
        }
        self.master.control(step, t);
        for s in &mut self.slaves {
            s.control(step, t);
        }
        self.row[0] = t;
        self.master.record(&self.layout, &mut self.row);
        let qm = self.master.robot.plant.state.q.as_slice();
        for s in &self.slaves {
            s.record(&self.layout, qm, &mut self.row);
        }
        obs.row(step, &self.row);
        if self.summary.push(&self.row) || step >= self.total_steps {
            self.finished = true;
            return false;
        }
        let dt = self.dt_ns as f64 * 1e-9;
        self.master.robot.integrate(t, dt);
        for s in &mut self.slaves {
            s.robot.integrate(t, dt);
        }
        self.next_step += 1;
        true
    }
}
