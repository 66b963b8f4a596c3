//! Deliveries that arrived ahead of their t_k, each waiting for its step.
//!
//! In real time the scheduler sends a sampling instant's deliveries right after its
//! grant (see `crate::scheduler`), and a receiver applies each at the first step at
//! or after its t_k (`apply_step`), as the simulator does: a network latency below
//! T_k is then absorbed, and the loop sees the model's delay, not the transport's.
//! Packets keep their order (`common/src/network.rs`: t_k never decreases with k),
//! so the queue is first in, first out.

use crate::wire::DeliveryMsg;
use std::collections::VecDeque;

/// The queue, of a capacity fixed at start-up: nothing allocates in the loop.
#[derive(Debug)]
pub struct Pending {
    queue: VecDeque<(DeliveryMsg, i64)>,
    capacity: usize,
}

impl Pending {
    /// Room for the deliveries of the sampling instants a delay bound of `mad_ns`
    /// keeps in flight at sampling interval `sampling_ns` (⌊MAD/h⌋ + 1, and two
    /// more).
    pub fn new(mad_ns: i64, sampling_ns: i64) -> Self {
        let capacity = (mad_ns / sampling_ns.max(1)).max(0) as usize + 3;
        Pending {
            queue: VecDeque::with_capacity(capacity),
            capacity,
        }
    }

    /// Queues `d`, received at `received_ns`. When the queue is full (more in flight
    /// than MAD allows: the scheduler's clock and ours disagree), the oldest is
    /// returned, to be applied at once rather than grow the queue.
    pub fn push(&mut self, d: DeliveryMsg, received_ns: i64) -> Option<(DeliveryMsg, i64)> {
        let oldest = match self.queue.len() >= self.capacity {
            true => self.queue.pop_front(),
            false => None,
        };
        self.queue.push_back((d, received_ns));
        oldest
    }

    /// The oldest delivery due at step `step`, if any.
    pub fn pop_due(&mut self, step: i64) -> Option<(DeliveryMsg, i64)> {
        match self.queue.front() {
            Some((d, _)) if d.apply_step <= step => self.queue.pop_front(),
            _ => None,
        }
    }

    /// Deliveries waiting.
    pub fn len(&self) -> usize {
        self.queue.len()
    }

    /// Whether none is waiting.
    pub fn is_empty(&self) -> bool {
        self.queue.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn due_at(k: u64, apply_step: i64) -> DeliveryMsg {
        let mut d = DeliveryMsg::default();
        d.header.k = k;
        d.apply_step = apply_step;
        d
    }

    /// A delivery waits for its step, in order, and a full queue hands back its
    /// oldest instead of growing.
    #[test]
    fn deliveries_wait_for_their_step_in_order() {
        // MAD = 2h: ⌊2⌋ + 3 = 5 places.
        let mut p = Pending::new(200, 100);
        assert!(p.push(due_at(0, 40), 1).is_none());
        assert!(p.push(due_at(1, 140), 101).is_none());
        assert_eq!(p.pop_due(39).map(|x| x.0.header.k), None);
        assert_eq!(p.pop_due(40).map(|x| x.0.header.k), Some(0));
        assert_eq!(p.pop_due(40).map(|x| x.0.header.k), None);
        assert_eq!(p.pop_due(500).map(|x| (x.0.header.k, x.1)), Some((1, 101)));
        for k in 0..5 {
            assert!(p.push(due_at(k, 1000), 0).is_none());
        }
        assert_eq!(p.push(due_at(5, 1000), 0).map(|x| x.0.header.k), Some(0));
        assert_eq!(p.len(), 5);
    }
}
