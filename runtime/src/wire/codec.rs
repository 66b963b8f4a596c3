//! Building and reading the payloads: every wire convention in one file, encoding
//! beside decoding. On the wire a slave is 1-based with 0 for none, the master's
//! average is a 64-bit mask (bit i − 1 for slave i), a robot is its
//! [`RobotId::wire`] value and `u32::MAX` the scheduler or "every robot"; in memory
//! a slave is a 0-based `Option<usize>` and the average a slice of flags.

use super::{
    ClockMode, Command, ControlMsg, DeliveryMsg, Header, MASTER_FRESH, MAX_DOF, PAYLOAD_LAYOUT,
    SENDER_SCHEDULER, SampleMsg, Status, StatusMsg, TARGET_ALL, TimeBase,
};
use std::fmt;
use teleop_common::RobotId;
use teleop_common::network::Packet;
use teleop_common::node::Delivery;
pub use teleop_common::node::Receivers;

/// A value on the wire that this build does not know.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WireError {
    /// A wire enum's value outside its variants.
    UnknownValue {
        /// The enum (`Command`, `Status`, `ClockMode`).
        field: &'static str,
        /// The value received.
        value: u32,
    },
}

impl fmt::Display for WireError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            WireError::UnknownValue { field, value } => {
                write!(f, "unknown {field} value {value} on the wire")
            }
        }
    }
}

impl std::error::Error for WireError {}

/// Copies the first `q.len()` (≤ [`MAX_DOF`]) values into a payload's array.
fn joints(q: &[f64]) -> [f64; MAX_DOF] {
    let mut out = [0.0; MAX_DOF];
    out[..q.len()].copy_from_slice(q);
    out
}

impl SampleMsg {
    /// Robot `from`'s sample q(s_k) of instant k, taken at integration step `step`
    /// (s_k = step · dt), published at `send_ns`.
    pub fn new(from: RobotId, k: u64, step: i64, dt_ns: i64, q: &[f64], send_ns: i64) -> Self {
        SampleMsg {
            header: Header {
                k,
                s_k_ns: step * dt_ns,
                send_ns,
                sender: from.wire(),
                reserved: 0,
            },
            step,
            dof: q.len() as u32,
            reserved: 0,
            q: joints(q),
        }
    }

    /// The robot that sent it (`None` for a sender no robot has).
    pub fn sender(&self) -> Option<RobotId> {
        RobotId::from_wire(self.header.sender)
    }
}

impl DeliveryMsg {
    /// The message that carries `packet` to `to` (the granted slave's sample for the
    /// master, q_m for the slaves), taking effect at `apply_step` in lockstep;
    /// `send_ns` is the scheduler's clock at send.
    pub fn from_packet(packet: &Packet, to: Receivers, apply_step: i64, send_ns: i64) -> Self {
        let g = packet.grant;
        let q = match to {
            Receivers::Master => packet.q_slave.as_slice(),
            Receivers::Slaves => packet.q_master.as_slice(),
        };
        let members = packet
            .members
            .iter()
            .enumerate()
            .filter(|(_, m)| **m)
            .fold(0_u64, |acc, (i, _)| acc | 1 << i);
        DeliveryMsg {
            header: Header {
                k: g.k,
                s_k_ns: g.s_k_ns,
                send_ns,
                sender: SENDER_SCHEDULER,
                reserved: 0,
            },
            slave: g.slave.map_or(0, |i| i as u32 + 1),
            dof: q.len() as u32,
            intended_ns: g.arrival_ns,
            apply_step,
            flags: if packet.master_fresh { MASTER_FRESH } else { 0 },
            cut: packet.cut.map_or(0, |i| i as u32 + 1),
            members,
            q: joints(q),
        }
    }

    /// The granted slave, 0-based; `None` when no slave was live at s_k.
    pub fn slave(&self) -> Option<usize> {
        (self.slave as usize).checked_sub(1)
    }

    /// The slave an outage cuts off at s_k, 0-based.
    pub fn cut(&self) -> Option<usize> {
        (self.cut as usize).checked_sub(1)
    }

    /// Whether q_m(s_k) reached the network.
    pub fn master_fresh(&self) -> bool {
        self.flags & MASTER_FRESH != 0
    }

    /// Whether slave `i` (0-based) is in the master's average.
    pub fn member(&self, i: usize) -> bool {
        i < 64 && self.members >> i & 1 == 1
    }

    /// The sample, its first `dof` joints.
    pub fn q(&self) -> &[f64] {
        &self.q[..(self.dof as usize).min(MAX_DOF)]
    }

    /// The delivery as a node applies it; `members` is the caller's buffer (one flag
    /// per slave, filled here), so that decoding allocates nothing.
    pub fn view<'a>(&'a self, members: &'a mut [bool]) -> Delivery<'a> {
        for (i, m) in members.iter_mut().enumerate() {
            *m = self.member(i);
        }
        Delivery {
            k: self.header.k,
            slave: self.slave(),
            master_fresh: self.master_fresh(),
            cut: self.cut(),
            members,
            q: self.q(),
        }
    }
}

/// What every control message of a session carries: the scheduler's scenario
/// fingerprint, its clock and (in real time) the epoch.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Session {
    /// The scheduler's scenario fingerprint.
    pub fingerprint: u64,
    /// The session's clock.
    pub mode: ClockMode,
    /// Step 0 on the time base's clock (real time), 0 in lockstep.
    pub epoch_ns: i64,
    /// The clock every time of the session is read on.
    pub time_base: TimeBase,
}

impl ControlMsg {
    fn of(seq: u64, command: Command, s: &Session) -> Self {
        ControlMsg {
            seq,
            command: command as u32,
            mode: s.mode as u32,
            epoch_ns: s.epoch_ns,
            fingerprint: s.fingerprint,
            layout: PAYLOAD_LAYOUT,
            to_step: 0,
            deliveries_through: -1,
            target: TARGET_ALL,
            incarnation: 0,
            target_pid: 0,
            time_base: s.time_base as u32,
            clock_t1_ns: 0,
            clock_t2_ns: 0,
            clock_t3_ns: 0,
        }
    }

    /// A Stop for process `pid` alone, refused while the session runs: it carries
    /// our fingerprint and layout, so that the process names both and exits 2
    /// instead of waiting out its join timeout.
    pub fn refusal(seq: u64, s: &Session, robot: u32, pid: u32) -> Self {
        ControlMsg {
            target: robot,
            target_pid: pid,
            ..Self::of(seq, Command::Stop, s)
        }
    }

    /// Whether process `pid` should read this message at all (a refusal names one
    /// process).
    pub fn is_for_process(&self, pid: u32) -> bool {
        self.target_pid == 0 || self.target_pid == pid
    }

    /// The answer to `robot`'s clock request sent at t₁ (its clock) and received at
    /// t₂ (ours); t₃ is taken now, as the answer is made to be sent.
    pub fn clock_reply(seq: u64, s: &Session, robot: u32, t1_ns: i64, t2_ns: i64) -> Self {
        ControlMsg {
            target: robot,
            clock_t1_ns: t1_ns,
            clock_t2_ns: t2_ns,
            clock_t3_ns: crate::timing::now_ns(),
            ..Self::of(seq, Command::Clock, s)
        }
    }

    /// The session starts, for every robot.
    pub fn start(seq: u64, s: &Session) -> Self {
        Self::of(seq, Command::Start, s)
    }

    /// A Start for one robot that joins the running session, its `incarnation`-th
    /// process (its files are `<role>.r<incarnation>.*`).
    pub fn rejoin(seq: u64, s: &Session, robot: RobotId, incarnation: u32) -> Self {
        ControlMsg {
            target: robot.wire(),
            incarnation,
            ..Self::of(seq, Command::Start, s)
        }
    }

    /// Lockstep: apply the deliveries through k = `through` first, then run the
    /// steps up to (not including) `to_step`.
    pub fn advance(seq: u64, s: &Session, to_step: i64, through: Option<u64>) -> Self {
        ControlMsg {
            to_step,
            deliveries_through: through.map_or(-1, |k| k as i64),
            ..Self::of(seq, Command::Advance, s)
        }
    }

    /// Stop now, flush, exit.
    pub fn stop(seq: u64, s: &Session) -> Self {
        Self::of(seq, Command::Stop, s)
    }

    /// The command (`None` for a value this build does not know).
    pub fn command(&self) -> Option<Command> {
        Command::try_from(self.command).ok()
    }

    /// The session's clock.
    pub fn clock(&self) -> Option<ClockMode> {
        ClockMode::try_from(self.mode).ok()
    }

    /// The session's time base (`None` for a value this build does not know).
    pub fn time_base(&self) -> Option<TimeBase> {
        TimeBase::try_from(self.time_base).ok()
    }

    /// Lockstep: the last k whose delivery must be applied first.
    pub fn deliveries_through(&self) -> Option<u64> {
        u64::try_from(self.deliveries_through).ok()
    }

    /// Whether this message is for `robot` (its own, or for every robot).
    pub fn is_for(&self, robot: RobotId) -> bool {
        self.target == TARGET_ALL || self.target == robot.wire()
    }
}

impl StatusMsg {
    /// Robot `from`'s status of `kind` at `step`, for scenario `fingerprint`.
    pub fn new(from: RobotId, kind: Status, fingerprint: u64, step: i64, send_ns: i64) -> Self {
        StatusMsg {
            sender: from.wire(),
            kind: kind as u32,
            fingerprint,
            layout: PAYLOAD_LAYOUT,
            pid: std::process::id(),
            reserved: 0,
            step,
            send_ns,
        }
    }

    /// The kind (`None` for a value this build does not know).
    pub fn kind(&self) -> Option<Status> {
        Status::try_from(self.kind).ok()
    }

    /// The robot that sent it.
    pub fn sender(&self) -> Option<RobotId> {
        RobotId::from_wire(self.sender)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::DVector;
    use teleop_common::fault::Fault;
    use teleop_common::network::Grant;

    fn packet(slave: Option<usize>, cut: Option<usize>, fresh: bool) -> Packet {
        Packet {
            grant: Grant {
                k: 7,
                s_k_ns: 700_000_000,
                slave,
                delay_ns: 50_000_000,
                arrival_ns: 750_000_000,
                fault: Fault::None,
            },
            q_master: DVector::from_vec(vec![0.1, 0.2]),
            q_slave: DVector::from_vec(vec![0.3, 0.4]),
            master_fresh: fresh,
            members: vec![true, false, true],
            cut,
        }
    }

    /// A packet encoded for either receiver decodes to the same delivery the
    /// simulator hands its nodes: same k, slave, cut, members, freshness and sample.
    #[test]
    fn delivery_round_trips_for_both_receivers() {
        for (slave, cut, fresh) in [
            (Some(2), None, true),
            (None, Some(0), false),
            (Some(0), Some(2), true),
        ] {
            let p = packet(slave, cut, fresh);
            for to in [Receivers::Master, Receivers::Slaves] {
                let msg = DeliveryMsg::from_packet(&p, to, 750, 1);
                let mut members = [false; 3];
                let got = msg.view(&mut members);
                let want = p.delivery(to);
                assert_eq!(
                    (got.k, got.slave, got.cut, got.master_fresh),
                    (want.k, want.slave, want.cut, want.master_fresh)
                );
                assert_eq!(got.members, want.members);
                assert_eq!(got.q, want.q);
                assert_eq!(msg.apply_step, 750);
            }
        }
    }

    /// Control messages say what they are built as, and the sentinels stay on the
    /// wire: no deliveries yet is −1, "every robot" is `u32::MAX`.
    #[test]
    fn control_constructors() {
        let s = Session {
            fingerprint: 42,
            mode: ClockMode::Lockstep,
            epoch_ns: 0,
            time_base: TimeBase::Tai,
        };
        assert_eq!(ControlMsg::start(1, &s).time_base(), Some(TimeBase::Tai));
        let a = ControlMsg::advance(3, &s, 100, None);
        assert_eq!(a.command(), Some(Command::Advance));
        assert_eq!((a.to_step, a.deliveries_through), (100, -1));
        assert_eq!(a.deliveries_through(), None);
        assert!(a.is_for(RobotId::Slave(2)) && a.is_for(RobotId::Master));
        let a = ControlMsg::advance(4, &s, 200, Some(5));
        assert_eq!(a.deliveries_through(), Some(5));
        let r = ControlMsg::rejoin(5, &s, RobotId::Slave(2), 1);
        assert_eq!(r.command(), Some(Command::Start));
        assert!(r.is_for(RobotId::Slave(2)) && !r.is_for(RobotId::Slave(1)));
        assert_eq!(
            (r.incarnation, r.fingerprint, r.layout),
            (1, 42, PAYLOAD_LAYOUT)
        );
        assert_eq!(ControlMsg::stop(6, &s).command(), Some(Command::Stop));
        assert_eq!(ControlMsg::start(1, &s).clock(), Some(ClockMode::Lockstep));
    }

    /// A status and a sample name their sender as a robot.
    #[test]
    fn status_and_sample_senders() {
        let st = StatusMsg::new(RobotId::Slave(3), Status::Ack, 9, 10, 0);
        assert_eq!(
            (st.sender(), st.kind()),
            (Some(RobotId::Slave(3)), Some(Status::Ack))
        );
        let sm = SampleMsg::new(RobotId::Master, 2, 200, 1_000_000, &[1.0, 2.0], 5);
        assert_eq!(sm.sender(), Some(RobotId::Master));
        assert_eq!((sm.header.s_k_ns, sm.dof, sm.q[1]), (200_000_000, 2, 2.0));
    }
}
