//! The reference simulator: the whole closed loop in one process, deterministic.
//!
//! It is built from the same pieces as the process testbed: a [`MasterNode`], N
//! [`SlaveNode`]s (both [`Node`]s) and a [`Network`]. Per integration step j
//! (t = j·dt):
//! 1. if t is a sampling instant s_k, every robot's q(s_k) is sampled and the network
//!    grants one slave and puts the samples in flight;
//! 2. every packet whose arrival t_k ≤ t lands: the master's hold q̂_si of the granted
//!    slave and every slave's hold q̂_m are updated (a sample takes effect at the
//!    first step at or after its arrival);
//! 3. each robot computes its torque from its state and holds, the row is recorded,
//!    and each plant is integrated over [t, t + dt] with that torque held.
//!
//! Event timing ([`DeliveryTiming`]): by default (`delivery = "step"`) a delivery
//! takes effect at the first step at or after t_k, up to dt after it, as the process
//! testbed's fixed-rate loops apply it; the paper's holds (`eq:update_qsi`) change at
//! t_k itself. With `delivery = "exact"` step 3 is split at every t_k inside
//! (t, t + dt): the plants are integrated to t_k, the packet lands, its receivers
//! tick again at t_k (with `control_update = "stage"` only their laws' holds change),
//! and the integration goes on to t + dt. With "stage" that is the paper's
//! continuous closed loop up to RK4's error, so it converges to it as dt → 0.
//!
//! Identical inputs give bit-identical outputs: every decision is taken on integer
//! nanoseconds and every floating-point operation happens in a fixed order.

use crate::RobotId;
use crate::config::{ProtocolKind, Scenario};
use crate::link::SafeHoldSpan;
use crate::network::{Grant, Network};
use crate::node::Applied;
pub use crate::node::{MasterNode, Node, Receivers, Robot, SlaveNode, write_error};
use crate::protocol::{Protocol, RoundRobin, TryOnceDiscard};
use crate::time::{ns_to_secs, step_time};
use crate::trace::{Summary, SummaryBuilder, TraceLayout};
use nalgebra::DVector;
use serde::{Deserialize, Serialize};

/// When a delivery takes effect in the simulator (the scenario's `delivery`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum DeliveryTiming {
    /// At the first integration step at or after t_k (up to dt after it): what the
    /// process testbed does, whose loops step at a fixed rate, so lockstep equals
    /// `teleop sim` with it.
    #[default]
    Step,
    /// At t_k: the integration step is split there (`teleop sim` only; the process
    /// testbed refuses it, [`crate::config::Scenario::check_testbed`]).
    Exact,
}

impl DeliveryTiming {
    /// Whether this is the default (left out of a serialised scenario, so that its
    /// fingerprint and every written scenario stay as they were).
    pub fn is_step(&self) -> bool {
        *self == DeliveryTiming::Step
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
    /// A packet took effect at `at_ns`, at the start of step `step` or (with
    /// [`DeliveryTiming::Exact`]) within it.
    fn delivered(&mut self, _grant: &Grant, _step: i64, _at_ns: i64) {}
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
    delivery: DeliveryTiming,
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
            delivery: s.delivery,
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
        let start_ns = step * self.dt_ns;
        while let Some(p) = self.network.pop_arrived(start_ns) {
            self.land(&p, step, None);
            obs.delivered(&p.grant, step, start_ns);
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
        let end_ns = start_ns + self.dt_ns;
        let mut from_ns = start_ns;
        if self.delivery == DeliveryTiming::Exact {
            // Every arrival inside (t, t + dt) splits the step there; one at t + dt
            // is the next step's.
            while let Some(p) = self.network.pop_arrived(end_ns - 1) {
                let at_ns = p.grant.arrival_ns;
                self.integrate(from_ns, at_ns);
                from_ns = at_ns;
                self.land(&p, step, Some(at_ns));
                obs.delivered(&p.grant, step, at_ns);
                self.network.recycle(p);
            }
        }
        self.integrate(from_ns, end_ns);
        self.next_step += 1;
        true
    }

    /// Packet `p` lands at step `step`: at its start (`within` `None`), or at
    /// `within` inside it, where every robot it reached ticks again.
    fn land(&mut self, p: &crate::network::Packet, step: i64, within: Option<i64>) {
        let applied = self.master.apply(&p.delivery(Receivers::Master), step);
        if let Some(at_ns) = within
            && applied != Applied::Ignored
        {
            self.master.control_within(step, at_ns);
        }
        let to_slaves = p.delivery(Receivers::Slaves);
        for s in &mut self.slaves {
            let applied = s.apply(&to_slaves, step);
            if let Some(at_ns) = within
                && applied != Applied::Ignored
            {
                s.control_within(step, at_ns);
            }
        }
    }

    /// Integrates every plant from `from_ns` to `to_ns` with what its last tick
    /// computed (nothing for an empty interval). Over a whole step these are the
    /// operations of t = step_time(j), dt = dt_ns · 10⁻⁹, the default's only call.
    fn integrate(&mut self, from_ns: i64, to_ns: i64) {
        if to_ns <= from_ns {
            return;
        }
        let (t, dt) = (ns_to_secs(from_ns), (to_ns - from_ns) as f64 * 1e-9);
        self.master.robot.integrate(t, dt);
        for s in &mut self.slaves {
            s.robot.integrate(t, dt);
        }
    }
}
