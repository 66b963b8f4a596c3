//! The network between the master and the slaves: at each sampling instant s_k it
//! grants one slave (a [`Protocol`]), draws T_k (a [`DelaySource`]), and carries the
//! granted slave's sample to the master and the master's sample to every slave, both
//! arriving at t_k = s_k + T_k.
//!
//! Ordering: a link never lets a sample overtake an older one. When T_{k} is so much
//! shorter than T_{k−1} that t_k < t_{k−1}, sample k is held back and lands together
//! with (just after) sample k−1, i.e. its effective arrival is max(t_k, t_{k−1}). This
//! loses no data and keeps the bound: t_{k−1} ≤ s_{k−1} + MAD < s_k + MAD, so the
//! effective delay still lies in [0, MAD]. Both delays are kept in `grants.csv`.
//!
//! Times are integer nanoseconds from the session start, so that the simulator and the
//! process testbed, on any machine, make the same decisions at the same instants.

use crate::delay::DelaySource;
use crate::fault::{Fault, FaultInjector};
use crate::link::LinkMonitor;
use crate::node::{Delivery, Receivers};
use crate::protocol::{GrantContext, Protocol};
use crate::time::secs_to_ns;
use nalgebra::DVector;
use std::collections::VecDeque;

/// One sampling instant's decision, as `grants.csv` records it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Grant {
    /// Sampling index k.
    pub k: u64,
    /// s_k (ns since the session start).
    pub s_k_ns: i64,
    /// The granted slave, 0-based (`None` when no slave is live).
    pub slave: Option<usize>,
    /// T_k as the delay model drew it (ns).
    pub delay_ns: i64,
    /// Effective arrival t_k after the in-order rule (ns), ≥ s_k + T_k.
    pub arrival_ns: i64,
    /// The injected fault, if any (a lost packet never arrives).
    pub fault: Fault,
}

/// The samples of one instant in flight.
#[derive(Debug, Clone)]
pub struct Packet {
    /// The grant this packet carries out.
    pub grant: Grant,
    /// q_m(s_k), for every slave's hold q̂_m.
    pub q_master: DVector<f64>,
    /// q_si(s_k) of the granted slave, for the master's hold q̂_si.
    pub q_slave: DVector<f64>,
    /// Whether q_m(s_k) reached the network; a stale q_m is never delivered as new.
    pub master_fresh: bool,
    /// Which slaves take part in the master's average: those not lost at s_k.
    pub members: Vec<bool>,
    /// The slave cut off by an outage at s_k (0-based): it receives nothing.
    pub cut: Option<usize>,
}

impl Packet {
    /// What this packet brings to `to` when it lands.
    pub fn delivery(&self, to: Receivers) -> Delivery<'_> {
        Delivery {
            k: self.grant.k,
            slave: self.grant.slave,
            master_fresh: self.master_fresh,
            cut: self.cut,
            members: &self.members,
            q: match to {
                Receivers::Master => self.q_slave.as_slice(),
                Receivers::Slaves => self.q_master.as_slice(),
            },
        }
    }
}

/// The scheduler's state. Both `teleop sim` and the `scheduler` process drive one.
#[derive(Debug)]
pub struct Network {
    protocol: Box<dyn Protocol>,
    delay: DelaySource,
    sampling_ns: i64,
    last_sent: Vec<DVector<f64>>,
    live: Vec<bool>,
    /// Whether each robot's sample of the coming instant arrived (0 the master).
    heard: Vec<bool>,
    monitor: LinkMonitor,
    faults: FaultInjector,
    in_flight: VecDeque<Packet>,
    pool: Vec<Packet>,
    last_arrival_ns: i64,
    next_k: u64,
}

impl Network {
    /// A network for `slaves` slaves of `dof` joints sampled every `sampling_ns`, with
    /// room for `max_in_flight` packets before it must allocate. `link_timeout`
    /// silent instants make a robot lost; `faults` are injected as drawn.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        protocol: Box<dyn Protocol>,
        delay: DelaySource,
        slaves: usize,
        dof: usize,
        sampling_ns: i64,
        max_in_flight: usize,
        link_timeout: u32,
        faults: FaultInjector,
    ) -> Self {
        let blank = || Packet {
            grant: Grant {
                k: 0,
                s_k_ns: 0,
                slave: None,
                delay_ns: 0,
                arrival_ns: 0,
                fault: Fault::None,
            },
            q_master: DVector::zeros(dof),
            q_slave: DVector::zeros(dof),
            master_fresh: true,
            members: vec![true; slaves],
            cut: None,
        };
        Network {
            protocol,
            delay,
            sampling_ns,
            last_sent: vec![DVector::zeros(dof); slaves],
            live: vec![true; slaves],
            heard: vec![true; slaves + 1],
            monitor: LinkMonitor::new(slaves + 1, link_timeout),
            faults,
            in_flight: VecDeque::with_capacity(max_in_flight),
            pool: (0..max_in_flight).map(|_| blank()).collect(),
            last_arrival_ns: i64::MIN,
            next_k: 0,
        }
    }

    /// Index of the next sampling instant.
    pub fn next_k(&self) -> u64 {
        self.next_k
    }

    /// s_k of the next sampling instant (ns).
    pub fn next_sampling_ns(&self) -> i64 {
        self.next_k as i64 * self.sampling_ns
    }

    /// Records whether robot `robot`'s sample of the coming instant reached the
    /// network (0 the master, i slave i). Unheard robots are not granted at that
    /// instant and are lost after the link timeout. Every robot counts as heard
    /// again after each [`Network::sample`].
    pub fn set_heard(&mut self, robot: usize, heard: bool) {
        if let Some(h) = self.heard.get_mut(robot) {
            *h = heard;
        }
    }

    /// Which slaves were grantable at the last instant.
    pub fn live(&self) -> &[bool] {
        &self.live
    }

    /// Which robots are lost (0 the master, i slave i): see [`crate::link`].
    pub fn lost(&self) -> &[bool] {
        self.monitor.lost()
    }

    /// Samples instant k = [`Network::next_k`]: grants a slave from the fresh samples
    /// `slave_q` (q_si(s_k)), and puts the grant's packet in flight (unless the fault
    /// injector loses it).
    pub fn sample(&mut self, q_master: &DVector<f64>, slave_q: &[DVector<f64>]) -> Grant {
        let k = self.next_k;
        self.next_k += 1;
        let s_k_ns = k as i64 * self.sampling_ns;
        for (i, live) in self.live.iter_mut().enumerate() {
            if self.faults.in_outage(i, s_k_ns) {
                self.heard[i + 1] = false;
            }
            *live = self.heard[i + 1];
        }
        for (r, heard) in self.heard.iter().enumerate() {
            self.monitor.observe(r, *heard);
        }
        let ctx = GrantContext {
            k,
            samples: slave_q,
            last_sent: &self.last_sent,
            live: &self.live,
        };
        let slave = self.protocol.select(&ctx);
        let drawn = secs_to_ns(self.delay.next(k, s_k_ns as f64 * 1e-9));
        let (fault, delay_ns) = self.faults.draw(drawn);
        let mut grant = Grant {
            k,
            s_k_ns,
            slave,
            delay_ns,
            arrival_ns: s_k_ns + delay_ns,
            fault,
        };
        if let Some(i) = slave {
            // `eq:update_qsi`: q̂_si(s_k) = q_si(s_k) for the granted slave; TOD's η
            // is measured from this value, sent, whether or not it lands.
            self.last_sent[i].copy_from(&slave_q[i]);
        }
        let master_fresh = self.heard[0];
        self.heard.fill(true);
        if fault == Fault::Loss {
            return grant;
        }
        grant.arrival_ns = grant.arrival_ns.max(self.last_arrival_ns);
        self.last_arrival_ns = grant.arrival_ns;
        let mut packet = self.pool.pop().unwrap_or_else(|| Packet {
            grant,
            q_master: q_master.clone(),
            q_slave: q_master.clone(),
            master_fresh,
            members: vec![true; slave_q.len()],
            cut: None,
        });
        packet.grant = grant;
        packet.master_fresh = master_fresh;
        packet.cut = self.faults.cut_at(s_k_ns);
        for (m, lost) in packet.members.iter_mut().zip(&self.monitor.lost()[1..]) {
            *m = !lost;
        }
        packet.q_master.copy_from(q_master);
        if let Some(i) = slave {
            packet.q_slave.copy_from(&slave_q[i]);
        }
        self.in_flight.push_back(packet);
        grant
    }

    /// Earliest arrival time of a packet in flight (ns).
    pub fn next_arrival_ns(&self) -> Option<i64> {
        self.in_flight.front().map(|p| p.grant.arrival_ns)
    }

    /// The oldest packet in flight if it has arrived by `now_ns`. Hand it back with
    /// [`Network::recycle`] once applied, so the next sample reuses its buffers.
    pub fn pop_arrived(&mut self, now_ns: i64) -> Option<Packet> {
        if self.in_flight.front()?.grant.arrival_ns <= now_ns {
            self.in_flight.pop_front()
        } else {
            None
        }
    }

    /// Returns a delivered packet's buffers to the pool.
    pub fn recycle(&mut self, packet: Packet) {
        self.pool.push(packet);
    }

    /// Number of packets in flight.
    pub fn in_flight(&self) -> usize {
        self.in_flight.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::delay::DelayModel;
    use crate::protocol::RoundRobin;
    use std::path::Path;

    /// Random delays up to 3 sampling intervals: arrivals never go backwards in k,
    /// and every effective delay stays within [T_k, MAD].
    #[test]
    fn never_reorders_and_keeps_mad() {
        let mad = 0.3;
        let delay = DelayModel::Uniform {
            lo: 0.0,
            hi: mad,
            seed: 5,
        }
        .build(mad, Path::new("."))
        .expect("delay");
        let mut net = Network::new(
            Box::new(RoundRobin::new(vec![0, 1, 2])),
            delay,
            3,
            2,
            secs_to_ns(0.1),
            8,
            3,
            FaultInjector::new(&crate::fault::Faults::default()),
        );
        let qm = DVector::zeros(2);
        let qs = vec![DVector::zeros(2); 3];
        let mut last = i64::MIN;
        let mut held_back = 0;
        for _ in 0..2000 {
            let g = net.sample(&qm, &qs);
            assert!(g.arrival_ns >= g.s_k_ns + g.delay_ns);
            assert!(g.arrival_ns - g.s_k_ns <= secs_to_ns(mad));
            assert!(g.arrival_ns >= last);
            held_back += usize::from(g.arrival_ns > g.s_k_ns + g.delay_ns);
            last = g.arrival_ns;
            let now = net.next_sampling_ns();
            let mut prev_k = None;
            while let Some(p) = net.pop_arrived(now) {
                assert!(prev_k.is_none_or(|k| p.grant.k > k));
                prev_k = Some(p.grant.k);
                net.recycle(p);
            }
        }
        assert!(held_back > 100, "the test must exercise the in-order rule");
        assert!(net.in_flight() <= 4);
    }
}
