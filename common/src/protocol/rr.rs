//! Round-Robin, `eq:ikstar_RR` and `eq:ik_RR`: i_k^* = i_{k+N}^* and no repetition
//! within a cycle.

use super::{GrantContext, Protocol};

/// Grants the slaves in a fixed cyclic order, the first of `order` at s_0.
///
/// A dead slave's turn passes to the next live slave in the order, so the live ones
/// share the cycle; when it comes back it is granted at its next turn.
#[derive(Debug, Clone)]
pub struct RoundRobin {
    order: Vec<usize>,
    /// Position in `order` of the next turn.
    next: usize,
}

impl RoundRobin {
    /// A schedule visiting 0-based slave indices in `order` (a permutation of 0..N).
    pub fn new(order: Vec<usize>) -> Self {
        RoundRobin { order, next: 0 }
    }
}

impl Protocol for RoundRobin {
    fn name(&self) -> &'static str {
        "rr"
    }

    fn select(&mut self, ctx: &GrantContext<'_>) -> Option<usize> {
        let n = self.order.len();
        for step in 0..n {
            let pos = (self.next + step) % n;
            let slave = self.order[pos];
            if ctx.live.get(slave).copied().unwrap_or(false) {
                self.next = (pos + 1) % n;
                return Some(slave);
            }
        }
        None
    }
}
