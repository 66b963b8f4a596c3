//! The robots: the master and the slaves as the simulator and the process runtime
//! both drive them, through one trait ([`Node`]).
//!
//! A node owns its arm ([`Robot`]), its controller (`eq:taum` or `eq:taus`), its
//! zero-order holds (`eq:update_qsi`) and its view of the link ([`LinkWatch`]). Per
//! integration step j it is told what arrived ([`Node::apply`]), computes its torque
//! ([`Node::control`]), and its arm is integrated with that torque held over the
//! step ([`Robot::integrate`]). Where a delivery comes from (the simulator's
//! [`crate::network::Network`], or the wire) is not its concern: both hand it a
//! [`Delivery`].

use crate::RobotId;
use crate::config::{Scenario, dvec};
use crate::control::{ControlUpdate, LinearLaw, MasterController, PairGains, SlaveController};
use crate::force::RobotEnvironment;
use crate::hold::ZeroOrderHold;
use crate::link::LinkWatch;
use crate::model::Plant;
use crate::time::secs_to_ns;
use crate::trace::TraceLayout;
use nalgebra::DVector;

/// Who a delivery is for: the master gets the granted slave's sample q_si(s_k),
/// every slave gets the master's q_m(s_k).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Receivers {
    /// The master.
    Master,
    /// Every slave.
    Slaves,
}

/// What a packet of sampling instant k brings to its receivers when it lands.
#[derive(Debug, Clone, Copy)]
pub struct Delivery<'a> {
    /// Sampling index k.
    pub k: u64,
    /// The granted slave, 0-based (`None` when no slave was live at s_k).
    pub slave: Option<usize>,
    /// Whether q_m(s_k) reached the network (a stale q_m is not news to a slave).
    pub master_fresh: bool,
    /// The slave an outage cuts off at s_k (0-based): it ignores the delivery.
    pub cut: Option<usize>,
    /// One flag per slave: not lost at s_k, so in the master's average.
    pub members: &'a [bool],
    /// The sample for these receivers: q_si(s_k) for the master, q_m(s_k) for the
    /// slaves.
    pub q: &'a [f64],
}

/// What applying a delivery did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Applied {
    /// A sample newer than the hold took effect (or, for the master, the delivery
    /// carried no slave sample and only news of the network).
    Fresh,
    /// The sample was not newer than the hold: refused.
    Stale,
    /// Not for this node (a slave cut off, or a stale q_m).
    Ignored,
}

/// A robot the simulator and the process runtime drive the same way.
pub trait Node {
    /// Which robot.
    fn id(&self) -> RobotId;
    /// The arm and what its last control tick computed.
    fn robot(&self) -> &Robot;
    /// The arm, mutably (integration, sensing).
    fn robot_mut(&mut self) -> &mut Robot;
    /// The node's view of its link.
    fn link(&self) -> &LinkWatch;
    /// The node's view of its link, mutably.
    fn link_mut(&mut self) -> &mut LinkWatch;
    /// Joins a running session at step `step` (a restarted process).
    fn rejoin(&mut self, step: i64);
    /// A delivery takes effect at step `step`.
    fn apply(&mut self, d: &Delivery, step: i64) -> Applied;
    /// The control tick of step `step` at time t: the torque from the state and the
    /// holds (the safe hold while the link is lost), f and the position.
    fn control(&mut self, step: i64, t: f64);
    /// A control tick at `at_ns` within step `step`, between its tick and the next:
    /// a delivery that took effect there ([`crate::sim::DeliveryTiming::Exact`], the
    /// simulator only) re-evaluates the controller with the new holds.
    fn control_within(&mut self, step: i64, at_ns: i64);
}

/// The control half of integration step j of a robot, as every driver of one robot
/// runs it (the process runtime, `teleop replay`): a fresh control tick, or with
/// `held` (a late loop catching up) the torque of the last tick kept, as a drive
/// holds its last command, while the link is up; once the link timeout makes it
/// lost, the safe hold's tick.
pub fn tick<N: Node>(node: &mut N, j: i64, dt_ns: i64, held: bool) {
    let t = crate::time::step_time(j, dt_ns);
    if held && node.link_mut().check(j) {
        node.robot_mut().sense(t);
    } else {
        node.control(j, t);
    }
}

/// The plant half of step j: integrated over [t, t + dt] with the tick's torque,
/// except after the run's last step.
pub fn integrate<N: Node>(node: &mut N, j: i64, dt_ns: i64, total_steps: i64) {
    if j < total_steps {
        let t = crate::time::step_time(j, dt_ns);
        node.robot_mut().integrate(t, dt_ns as f64 * 1e-9);
    }
}

fn link_watch(s: &Scenario) -> LinkWatch {
    LinkWatch::new(&s.link, s.steps_per_sample(), secs_to_ns(s.mad), s.dt_ns())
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
    /// When τ is evaluated during a step (the scenario's `control_update`).
    pub update: ControlUpdate,
    /// The last tick's law as a function of the state, for
    /// [`ControlUpdate::Stage`] (unused with `Step`).
    pub law: LinearLaw,
}

impl Robot {
    fn new(plant: Plant, update: ControlUpdate) -> Self {
        let (n, task) = (plant.arm().dof(), plant.arm().task_dim());
        Robot {
            plant,
            tau: DVector::zeros(n),
            force: DVector::zeros(n),
            position: DVector::zeros(task),
            update,
            law: LinearLaw::zeros(n),
        }
    }

    /// Measures f and the end-effector position at time t.
    pub fn sense(&mut self, t: f64) {
        self.plant.external_torque(t, &mut self.force);
        self.plant.end_effector(&mut self.position);
    }

    /// Integrates over [t, t + dt]: with the τ of the last tick held
    /// ([`ControlUpdate::Step`]), or with its law evaluated at every RK4 stage
    /// ([`ControlUpdate::Stage`]).
    pub fn integrate(&mut self, t: f64, dt: f64) {
        match self.update {
            ControlUpdate::Step => self.plant.integrate(t, dt, &self.tau),
            ControlUpdate::Stage => self.plant.integrate_staged(t, dt, &self.law),
        }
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
            robot: Robot::new(plant, s.control_update),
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
    fn rejoin_at(&mut self, step: i64) {
        self.link.start_lost(step);
        self.awaiting.fill(true);
        self.in_average.fill(false);
    }

    /// A slave sample q_si(s_k) lands (`eq:update_qsi`); false if it was not newer.
    fn receive(&mut self, slave: usize, k: u64, q: &[f64]) -> bool {
        let fresh = self.holds.get_mut(slave).is_some_and(|h| h.update(k, q));
        if fresh && let Some(a) = self.awaiting.get_mut(slave) {
            *a = false;
            self.in_average[slave] = self.members[slave];
        }
        fresh
    }

    /// A delivery of step `step` landed: the network is heard, and `members` (one flag
    /// per slave, false for a lost one) is who the average is taken over.
    fn delivered(&mut self, step: i64, members: &[bool]) {
        self.link.heard(step);
        for (((m, a), avg), now) in self
            .members
            .iter_mut()
            .zip(&mut self.awaiting)
            .zip(&mut self.in_average)
            .zip(members.iter().copied())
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

    /// The control tick at time t, `live` the link's state there: τ_m from the state
    /// and the holds (the safe hold while the network is not heard), f_m, position.
    fn control_at(&mut self, live: bool, t: f64) {
        let r = &mut self.robot;
        let st = &r.plant.state;
        if live {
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
        if r.update == ControlUpdate::Stage {
            self.controller.linear_law(
                self.holds.iter().map(ZeroOrderHold::value),
                &self.in_average,
                !live,
                &mut r.law,
            );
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
            robot: Robot::new(plant, s.control_update),
            controller: SlaveController::new(pair_gains(s, index)),
            hold: ZeroOrderHold::zero(s.dof),
            index,
            link: link_watch(s),
        }
    }

    /// Joins a running session at step `step` (a restarted process): safe hold until
    /// the first q_m lands, rather than chase the initial q̂_m = 0.
    fn rejoin_at(&mut self, step: i64) {
        self.link.start_lost(step);
    }

    /// Whether a delivery reaches this slave: not while an outage cuts it off, and
    /// only with a q_m that reached the network at s_k (a stale one is not news).
    fn is_for_me(&self, master_fresh: bool, cut: Option<usize>) -> bool {
        master_fresh && cut != Some(self.index)
    }

    /// The master's sample q_m(s_k) lands at step `step`; false if it was not newer.
    fn receive(&mut self, step: i64, k: u64, q: &[f64]) -> bool {
        self.link.heard(step);
        self.hold.update(k, q)
    }

    /// The hold q̂_m.
    pub fn hold(&self) -> &ZeroOrderHold {
        &self.hold
    }

    /// The control tick at time t, `live` the link's state there: τ_si from the state
    /// and q̂_m (the safe hold while the master is not heard), f_si, position.
    fn control_at(&mut self, live: bool, t: f64) {
        let r = &mut self.robot;
        let st = &r.plant.state;
        if live {
            self.controller
                .torque(r.plant.arm(), &st.q, &st.dq, self.hold.value(), &mut r.tau);
        } else {
            self.controller
                .safe_hold(r.plant.arm(), &st.q, &st.dq, &mut r.tau);
        }
        if r.update == ControlUpdate::Stage {
            self.controller
                .linear_law(self.hold.value(), !live, &mut r.law);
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

/// The parts of [`Node`] both nodes implement alike: their `robot` and `link`
/// fields, `rejoin_at`, and the control ticks (the link's state, then `control_at`).
macro_rules! node_parts {
    () => {
        fn robot(&self) -> &Robot {
            &self.robot
        }
        fn robot_mut(&mut self) -> &mut Robot {
            &mut self.robot
        }
        fn link(&self) -> &LinkWatch {
            &self.link
        }
        fn link_mut(&mut self) -> &mut LinkWatch {
            &mut self.link
        }
        fn rejoin(&mut self, step: i64) {
            self.rejoin_at(step);
        }
        fn control(&mut self, step: i64, t: f64) {
            let live = self.link.check(step);
            self.control_at(live, t);
        }
        fn control_within(&mut self, step: i64, at_ns: i64) {
            let live = self.link.check_at(step, at_ns);
            self.control_at(live, crate::time::ns_to_secs(at_ns));
        }
    };
}

impl Node for MasterNode {
    fn id(&self) -> RobotId {
        RobotId::Master
    }
    node_parts!();
    /// Every delivery is news of the network and says who is in the average; its
    /// sample, if a slave was granted, updates that slave's hold.
    fn apply(&mut self, d: &Delivery, step: i64) -> Applied {
        self.delivered(step, d.members);
        match d.slave {
            // No slave was live at s_k: nothing for the holds.
            None => Applied::Fresh,
            Some(i) if self.receive(i, d.k, d.q) => Applied::Fresh,
            Some(_) => Applied::Stale,
        }
    }
}

impl Node for SlaveNode {
    fn id(&self) -> RobotId {
        RobotId::slave(self.index)
    }
    node_parts!();
    fn apply(&mut self, d: &Delivery, step: i64) -> Applied {
        if !self.is_for_me(d.master_fresh, d.cut) {
            return Applied::Ignored;
        }
        match self.receive(step, d.k, d.q) {
            true => Applied::Fresh,
            false => Applied::Stale,
        }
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
