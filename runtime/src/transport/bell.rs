//! Lockstep's hand-off: how a process that waits for the other side's next word
//! (a robot for the scheduler's Advance, the scheduler for the robots' samples and
//! Acks) learns at once that it has come, instead of finding it at its next poll.
//!
//! Over iceoryx2 two event services carry the wake-ups: `teleop/<prefix>/advance`
//! (the scheduler notifies, every robot listens) and `teleop/<prefix>/answers` (every
//! robot notifies, the scheduler listens). A sender notifies right after publishing
//! its message, so the waiter's poll after waking finds the message there. A wake-up
//! is only a hint: every message still travels on its own service, the waiter looks
//! there before it blocks and after it wakes, and it never blocks longer than
//! [`BLOCK_NS`], so a wake-up that is lost (a notify that failed, a listener made
//! after the notify) costs at most that long, never a message. iceoryx2 coalesces
//! notifications that the listener has not taken yet into one, so a waiter that
//! several senders ring while it works is woken once, and a sender whose listener is
//! already notified makes no system call.
//!
//! A lockstep robot waits on its bell while it joins too: the scheduler rings after
//! its Start, so that the robots that started first do not poll every 0.2 ms while
//! the last ones start (34 processes of a run of 32 slaves on 2 cores: the join took
//! 0.31 s instead of 0.42–0.52 s, measured).
//!
//! A waiter first spins for [`SPIN_ROUNDS`] rounds, yielding the core between its
//! polls, then blocks on its listener: on 2 cores shared by N + 2 processes a waiter
//! that spun for long would take the core from the processes it waits for, while a
//! yield hands it to them, and is cheaper than blocking (iceoryx2's timed wait is
//! several system calls) and than waking from an idle core.
//!
//! UDP (the baseline) and the hosts of `run.sh --netns` (whose notifications a Zenoh
//! tunnel would have to carry) keep polling with a short sleep ([`Bell::polling`]).

use super::iox::{ServiceNames, run_qos};
use super::{PortError, ServiceError, Transport, TransportError};
use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::*;
use std::time::Duration;

/// The longest a waiter blocks before it polls again: the bound on what a lost
/// wake-up costs, and how often a waiter's watchdog and stop flag are looked at.
pub const BLOCK_NS: i64 = 1_000_000;

/// Polls (each after a `sched_yield`) before a waiter blocks. Measured on 2 cores,
/// whole lockstep runs: 32 rounds took 0.77× the time of 4 at N = 3 (200 s) and
/// 0.90× at N = 32 (60 s); 128 were no faster.
pub const SPIN_ROUNDS: u32 = 32;

/// One side's end of the hand-off: it rings the other side and waits for its ring.
pub struct Bell {
    how: How,
    /// Polls since the waiter last found what it waited for.
    spun: u32,
}

enum How {
    /// iceoryx2 events. Boxed: the two ports are 2.8 kB, the polling bell a word.
    Events(Box<Events>),
    /// No wake-ups: poll every `period_ns`.
    Poll { period_ns: i64 },
}

struct Events {
    ring: Notifier<ipc::Service>,
    listen: Listener<ipc::Service>,
}

impl Bell {
    /// A bell without wake-ups: [`Bell::pause`] sleeps `period_ns`, as lockstep's
    /// waits always did.
    pub fn polling(period_ns: i64) -> Self {
        Bell {
            how: How::Poll { period_ns },
            spun: 0,
        }
    }

    /// The scheduler's bell of run `prefix` with `slaves` slaves: it rings the robots
    /// (`advance`) and waits for their answers (`answers`). Polling every `poll_ns`
    /// where there are no events (see the module documentation).
    pub fn scheduler(
        node: &Node<ipc::Service>,
        prefix: &str,
        slaves: usize,
        transport: Transport,
        poll_ns: i64,
    ) -> Result<Self, TransportError> {
        Self::open(
            node, prefix, slaves, transport, poll_ns, "advance", "answers",
        )
    }

    /// A robot's bell: it rings the scheduler (`answers`) and waits for its Advance
    /// (`advance`).
    pub fn robot(
        node: &Node<ipc::Service>,
        prefix: &str,
        slaves: usize,
        transport: Transport,
        poll_ns: i64,
    ) -> Result<Self, TransportError> {
        Self::open(
            node, prefix, slaves, transport, poll_ns, "answers", "advance",
        )
    }

    fn open(
        node: &Node<ipc::Service>,
        prefix: &str,
        slaves: usize,
        transport: Transport,
        poll_ns: i64,
        ring: &str,
        listen: &str,
    ) -> Result<Self, TransportError> {
        if transport != Transport::Iceoryx2 {
            return Ok(Self::polling(poll_ns));
        }
        let names = ServiceNames::new(prefix)?;
        let (ring_name, listen_name) = (names.name(ring), names.name(listen));
        let ring = event(node, &ring_name, slaves)?
            .notifier_builder()
            .create()
            .map_err(|e| TransportError::Port {
                name: ring_name,
                source: PortError::Notifier(e),
            })?;
        let listen = event(node, &listen_name, slaves)?
            .listener_builder()
            .create()
            .map_err(|e| TransportError::Port {
                name: listen_name,
                source: PortError::Listener(e),
            })?;
        Ok(Bell {
            how: How::Events(Box::new(Events { ring, listen })),
            spun: 0,
        })
    }

    /// Whether the other side's ring wakes this bell's waiter (iceoryx2), rather
    /// than its next poll.
    pub fn wakes(&self) -> bool {
        matches!(self.how, How::Events(_))
    }

    /// Tells the other side that a message is out. A failed notify is left alone:
    /// the waiter finds the message at its next poll, within [`BLOCK_NS`].
    pub fn ring(&self) {
        if let How::Events(e) = &self.how {
            let _ = e.ring.notify();
        }
    }

    /// The waiter found nothing yet: yield (the first [`SPIN_ROUNDS`] times since
    /// [`Bell::found`]), then block until the other side rings (a ring since the last
    /// block counts) or `max_ns` (at most [`BLOCK_NS`]) pass. Returns early on a
    /// signal; the caller looks at its messages, watchdog and stop flag again.
    pub fn pause(&mut self, max_ns: i64) {
        match &self.how {
            How::Poll { period_ns } => crate::timing::sleep_for(*period_ns),
            How::Events(_) if self.spun < SPIN_ROUNDS => {
                self.spun += 1;
                std::thread::yield_now();
            }
            How::Events(e) => {
                let ns = max_ns.clamp(1, BLOCK_NS);
                match e.listen.timed_wait(|_| {}, Duration::from_nanos(ns as u64)) {
                    Ok(_) | Err(ListenerWaitError::InterruptSignal) => {}
                    // A broken listener: poll at its pace rather than spin on it.
                    Err(_) => crate::timing::sleep_for(ns),
                }
            }
        }
    }

    /// The waiter found what it waited for: its next wait spins first again.
    pub fn found(&mut self) {
        self.spun = 0;
    }
}

impl std::fmt::Debug for Bell {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match &self.how {
            How::Events(_) => write!(f, "Bell(events, spun {})", self.spun),
            How::Poll { period_ns } => write!(f, "Bell(poll every {period_ns} ns)"),
        }
    }
}

/// The event service `name` of a run with `slaves` slaves, as every process opens it.
fn event(
    node: &Node<ipc::Service>,
    name: &str,
    slaves: usize,
) -> Result<iceoryx2::service::port_factory::event::PortFactory<ipc::Service>, TransportError> {
    let service_name = ServiceName::new(name).map_err(|e| TransportError::Service {
        name: name.into(),
        source: ServiceError::Name(e),
    })?;
    // Every process of the run: the scheduler and N + 1 robots, each one port.
    let nodes = run_qos(slaves).control.nodes;
    node.service_builder(&service_name)
        .event()
        .max_nodes(nodes)
        .max_notifiers(nodes)
        .max_listeners(nodes)
        .open_or_create()
        .map_err(|e| TransportError::Service {
            name: name.into(),
            source: ServiceError::Event(e),
        })
}
