//! The scheduler's side of the clock seam: how its one loop
//! ([`crate::scheduler`]) gets from one event (a sampling instant, arrivals, or
//! both) to the next.
//!
//! - [`Realtime`]: sampling instants at their times on CLOCK_MONOTONIC after the
//!   session epoch; each waits (bounded) for the robots' samples, and its
//!   deliveries leave right after the grant, ahead of t_k ([`NetworkClock::sends_ahead`]).
//! - [`Lockstep`]: events at integration steps, each announced to the robots by an
//!   Advance; the scheduler waits until every robot is there (its sample at a
//!   sampling instant, its Ack otherwise), so nothing depends on timing.
//!
//! A replayed run's clock or one shared across hosts is one more implementation of
//! [`NetworkClock`].

use crate::error::ProcessError;
use crate::timing::{now_ns, sleep_for, sleep_until};
use crate::transport::Bell;
use crate::wire::ClockMode;
use teleop_common::time::step_at_or_after;

/// One event of the scheduler's loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Event {
    /// When, ns after the epoch.
    pub at_ns: i64,
    /// The sampling instant k handled at this event, if any; arrivals due by then
    /// are delivered after its grant.
    pub sample: Option<u64>,
}

/// What the scheduler offers its clock while the clock waits.
pub trait NetworkHost {
    /// Whether SIGINT or SIGTERM asked the process to stop.
    fn stop_requested(&self) -> bool;
    /// Takes the samples that arrived.
    fn drain_samples(&mut self) -> Result<(), ProcessError>;
    /// Takes the robots' status messages (acks, done, hellos).
    fn drain_status(&mut self) -> Result<(), ProcessError>;
    /// Whether every robot the network counts as present has sent its sample of k.
    fn samples_in(&self, k: u64) -> bool;
    /// The robots not yet at the event: without their sample of k (`sample`), or
    /// without an Ack of `step`; empty when every robot is there.
    fn missing(&self, sample: Option<u64>, step: i64) -> Vec<String>;
    /// Whether [`NetworkHost::missing`] is empty, asked at every poll of an event:
    /// a host can answer it without naming anyone.
    fn all_there(&self, sample: Option<u64>, step: i64) -> bool {
        self.missing(sample, step).is_empty()
    }
    /// Lockstep: tells the robots to apply the deliveries through k = `through`, then
    /// run up to `to_step`.
    fn advance(&mut self, to_step: i64, through: Option<u64>) -> Result<(), ProcessError>;
}

/// Whether the clock let the event happen.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Waited {
    /// The event can be handled.
    Ready,
    /// A stop was asked for while waiting.
    Stopped,
}

/// How the scheduler's loop advances; see the module documentation.
pub trait NetworkClock {
    /// The session's clock mode.
    fn mode(&self) -> ClockMode;
    /// The next event from the next sampling instant `(k, s_k)` and the next arrival
    /// (both ns after the epoch, `None` past the run's end); `None` when neither is
    /// left.
    fn next_event(&self, sample: Option<(u64, i64)>, arrival: Option<i64>) -> Option<Event>;
    /// Waits until `ev` can be handled.
    fn wait(
        &mut self,
        ev: &Event,
        through: Option<u64>,
        host: &mut dyn NetworkHost,
    ) -> Result<Waited, ProcessError>;
    /// The session time (ns after the epoch) at `ev`, now: what is due by then is
    /// delivered, and a delivery's `sent` time.
    fn now(&self, ev: &Event) -> i64;
    /// Nothing is left to schedule: lockstep tells the robots to run to the end.
    fn finish(
        &mut self,
        through: Option<u64>,
        host: &mut dyn NetworkHost,
    ) -> Result<(), ProcessError>;
    /// Whether delivery lateness and the loop's latencies are measured (real time).
    fn measures_latency(&self) -> bool;
    /// Whether a sampling instant's deliveries are sent right after its grant, ahead
    /// of t_k, for the receivers to apply at their first step at or after it (real
    /// time: a network latency below T_k is then absorbed); otherwise they are sent
    /// at t_k, which is an event of the loop (lockstep: the robots apply what the
    /// Advance names).
    fn sends_ahead(&self) -> bool;
    /// Whether every robot lost for the grace period ends the session: in real time;
    /// in lockstep the robots run on under the scheduler's Advance.
    fn gives_up_on_lost_link(&self) -> bool;
}

/// Events at their times on CLOCK_MONOTONIC (`--clock realtime`).
#[derive(Debug)]
pub struct Realtime {
    epoch_ns: i64,
    spin_ns: i64,
    patience_ns: i64,
}

impl Realtime {
    /// Events after `epoch_ns` for sampling interval `sampling_ns`.
    pub fn new(epoch_ns: i64, sampling_ns: i64) -> Self {
        // Robots publish at s_k plus their wake-up latency. We start looking at s_k,
        // spinning (with sched_yield, so a robot of equal SCHED_FIFO priority on our
        // core still runs) for the first `spin` ns so that a sample's measured
        // transport latency is the transport's, not our polling period's; after that
        // we poll every 20 µs, at most half a sampling interval (or 20 ms) in all.
        Realtime {
            epoch_ns,
            spin_ns: 2_000_000.min(sampling_ns / 4),
            patience_ns: (sampling_ns / 2).min(20_000_000),
        }
    }
}

impl NetworkClock for Realtime {
    fn mode(&self) -> ClockMode {
        ClockMode::Realtime
    }

    fn next_event(&self, sample: Option<(u64, i64)>, arrival: Option<i64>) -> Option<Event> {
        match (sample, arrival) {
            (None, None) => None,
            (Some((_, s)), Some(a)) if a <= s => Some(Event {
                at_ns: a,
                sample: None,
            }),
            (None, Some(a)) => Some(Event {
                at_ns: a,
                sample: None,
            }),
            (Some((k, s)), _) => Some(Event {
                at_ns: s,
                sample: Some(k),
            }),
        }
    }

    fn wait(
        &mut self,
        ev: &Event,
        _through: Option<u64>,
        host: &mut dyn NetworkHost,
    ) -> Result<Waited, ProcessError> {
        let at = self.epoch_ns + ev.at_ns;
        sleep_until(at);
        let Some(k) = ev.sample else {
            return Ok(Waited::Ready);
        };
        let give_up = at + self.patience_ns;
        loop {
            host.drain_samples()?;
            // Robots ask for their in-run clock rounds just before s_k, so that the
            // answer's t₂ and t₃ are taken now, not after the grant.
            host.drain_status()?;
            let now = now_ns();
            if host.samples_in(k) || now >= give_up {
                return Ok(Waited::Ready);
            }
            if now < at + self.spin_ns {
                std::thread::yield_now();
            } else {
                sleep_for(20_000);
            }
        }
    }

    fn now(&self, _ev: &Event) -> i64 {
        now_ns() - self.epoch_ns
    }

    fn finish(&mut self, _: Option<u64>, _: &mut dyn NetworkHost) -> Result<(), ProcessError> {
        Ok(())
    }

    fn measures_latency(&self) -> bool {
        true
    }

    fn sends_ahead(&self) -> bool {
        true
    }

    fn gives_up_on_lost_link(&self) -> bool {
        true
    }
}

/// Events at integration steps, driven by Advance messages (`--clock lockstep`).
#[derive(Debug)]
pub struct Lockstep {
    dt_ns: i64,
    total_steps: i64,
    timeout_ns: i64,
    /// Rings the robots after each Advance, and wakes us at their answers.
    bell: Bell,
}

/// How often the scheduler polls for the robots' answers where its bell has no
/// wake-ups (UDP, across hosts).
pub const LOCKSTEP_POLL_NS: i64 = 10_000;

impl Lockstep {
    /// Steps of `dt_ns` through `total_steps`; a robot silent for `timeout_ns` at an
    /// event ends the session. `bell` is the scheduler's end of the hand-off
    /// ([`Bell::scheduler`], or [`Bell::polling`] every [`LOCKSTEP_POLL_NS`]).
    pub fn new(dt_ns: i64, total_steps: i64, timeout_ns: i64, bell: Bell) -> Self {
        Lockstep {
            dt_ns,
            total_steps,
            timeout_ns,
            bell,
        }
    }
}

impl NetworkClock for Lockstep {
    fn mode(&self) -> ClockMode {
        ClockMode::Lockstep
    }

    /// A packet takes effect at the first step at or after its arrival, as in the
    /// simulator; a sampling instant and arrivals at the same step are one event.
    fn next_event(&self, sample: Option<(u64, i64)>, arrival: Option<i64>) -> Option<Event> {
        let arrival = arrival.map(|a| step_at_or_after(a, self.dt_ns) * self.dt_ns);
        let at = match (sample, arrival) {
            (None, None) => return None,
            (Some((_, s)), Some(a)) => s.min(a),
            (Some((_, s)), None) => s,
            (None, Some(a)) => a,
        };
        Some(Event {
            at_ns: at,
            sample: sample.filter(|(_, s)| *s == at).map(|(k, _)| k),
        })
    }

    fn wait(
        &mut self,
        ev: &Event,
        through: Option<u64>,
        host: &mut dyn NetworkHost,
    ) -> Result<Waited, ProcessError> {
        let step = ev.at_ns / self.dt_ns;
        host.advance(step, through)?;
        self.bell.ring();
        let started = now_ns();
        loop {
            if host.stop_requested() {
                return Ok(Waited::Stopped);
            }
            host.drain_status()?;
            if ev.sample.is_some() {
                host.drain_samples()?;
            }
            if host.all_there(ev.sample, step) {
                self.bell.found();
                return Ok(Waited::Ready);
            }
            let waited = now_ns() - started;
            if waited > self.timeout_ns {
                return Err(ProcessError::Timeout(format!(
                    "lockstep: step {step}: no answer from {} within {:.1} s",
                    host.missing(ev.sample, step).join(", "),
                    self.timeout_ns as f64 * 1e-9
                )));
            }
            self.bell.pause(self.timeout_ns - waited + 1);
        }
    }

    fn now(&self, ev: &Event) -> i64 {
        ev.at_ns
    }

    fn finish(
        &mut self,
        through: Option<u64>,
        host: &mut dyn NetworkHost,
    ) -> Result<(), ProcessError> {
        host.advance(self.total_steps + 1, through)?;
        self.bell.ring();
        Ok(())
    }

    fn measures_latency(&self) -> bool {
        false
    }

    fn sends_ahead(&self) -> bool {
        false
    }

    fn gives_up_on_lost_link(&self) -> bool {
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Real time handles an arrival due at or before a sampling instant first, as
    /// its own event; lockstep rounds the arrival up to its step and handles it
    /// with a sampling instant at the same step, as the simulator does.
    #[test]
    fn events_are_ordered_as_each_clock_says() {
        let rt = Realtime::new(0, 100_000_000);
        let s = Some((3, 300_000_000));
        assert_eq!(
            rt.next_event(s, Some(300_000_000)),
            Some(Event {
                at_ns: 300_000_000,
                sample: None
            })
        );
        assert_eq!(
            rt.next_event(s, Some(300_000_001)).map(|e| e.sample),
            Some(Some(3))
        );
        assert_eq!(rt.next_event(None, None), None);
        let ls = Lockstep::new(1_000_000, 1000, 1, Bell::polling(LOCKSTEP_POLL_NS));
        assert_eq!(
            ls.next_event(s, Some(299_000_001)),
            Some(Event {
                at_ns: 300_000_000,
                sample: Some(3)
            })
        );
        assert_eq!(
            ls.next_event(s, Some(298_500_000)),
            Some(Event {
                at_ns: 299_000_000,
                sample: None
            })
        );
        assert_eq!(
            ls.next_event(None, Some(5)).map(|e| e.at_ns),
            Some(1_000_000)
        );
    }
}
