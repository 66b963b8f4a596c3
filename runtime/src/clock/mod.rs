//! The clock seam: how a robot's loop gets from one integration step to the next
//! ([`RobotClock`]), and how the scheduler's loop gets from one event to the next
//! ([`network::NetworkClock`]).
//!
//! The robot runtime has one loop ([`crate::robot`]): at every step j it asks its
//! [`RobotClock`] to [`wait`](RobotClock::wait) for step j, then applies what the
//! clock says to apply, runs the step, and tells the clock it [`ran`](RobotClock::ran).
//! What waiting means is the clock's:
//!
//! - [`Realtime`]: sleep until the step's absolute deadline on CLOCK_MONOTONIC
//!   (`clock_nanosleep(TIMER_ABSTIME)`), record the wake-up latency, and after a late
//!   wake-up hand out the missed steps to be run with the torque held, so that
//!   simulated time keeps up with wall time.
//! - [`Lockstep`]: event to event, driven by the scheduler's Advance messages; no
//!   time is read but for the watchdog.
//!
//! A third clock (a replayed run's recorded timing, or a clock shared across hosts
//! with an estimated offset) is one more implementation of [`RobotClock`]: the loop,
//! the node and the files stay as they are.

use crate::error::ProcessError;
use crate::timing::{now_ns, sleep_until};
use crate::transport::Bell;
use crate::wire::{ClockMode, Command, ControlMsg, Status};
use teleop_common::time::step_at_or_after;

pub mod network;
pub mod offset;

/// The metrics a robot records, in the recorder's order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RobotMetric {
    /// Wake-up latency: actual wake minus deadline.
    Wake,
    /// Cycle execution time: wake to the end of the step's work.
    Exec,
    /// Period: wake to wake.
    Period,
    /// Pickup: the scheduler's send of a delivery to this robot's taking it, which
    /// happens at its first step after the delivery arrived: the transport (µs) plus
    /// the wait for that step (up to dt). Not the transport: the scheduler, which
    /// takes samples at once, measures that (its `transport`).
    Pickup,
    /// Effective delay: the step a delivery took effect at minus its s_k.
    Delay,
}

impl RobotMetric {
    /// Every metric, in recorder order.
    pub const ALL: [RobotMetric; 5] = [
        RobotMetric::Wake,
        RobotMetric::Exec,
        RobotMetric::Period,
        RobotMetric::Pickup,
        RobotMetric::Delay,
    ];

    /// The name in the files (`<role>.<name>.hgrm`, the `.hlog` tags, the stats).
    pub fn name(self) -> &'static str {
        match self {
            RobotMetric::Wake => "wake",
            RobotMetric::Exec => "exec",
            RobotMetric::Period => "period",
            RobotMetric::Pickup => "pickup",
            RobotMetric::Delay => "delay",
        }
    }

    /// Every name, in recorder order.
    pub fn names() -> [&'static str; 5] {
        RobotMetric::ALL.map(RobotMetric::name)
    }
}

/// What the robot offers its clock while the clock waits.
pub trait StepHost {
    /// The robot is at step j, its state q(j): it publishes its sample when j is a
    /// sampling step. Called exactly once per step, at the moment the clock says the
    /// robot is there.
    fn at_step(&mut self, j: i64) -> Result<(), ProcessError>;
    /// The next new control message from the scheduler, if any.
    fn next_control(&mut self) -> Result<Option<ControlMsg>, ProcessError>;
    /// Whether SIGINT or SIGTERM asked the process to stop.
    fn stop_requested(&self) -> bool;
    /// Tells the scheduler where the robot is.
    fn report(&mut self, kind: Status, step: i64) -> Result<(), ProcessError>;
    /// Records a latency.
    fn record(&mut self, metric: RobotMetric, ns: i64);
    /// A wake-up came after later deadlines: `missed` steps from step `from` on run
    /// with the torque held.
    fn overrun(&mut self, from: i64, missed: i64);
    /// The loop is about to sleep until step j's deadline (`--attribute-late`).
    fn sleeping(&mut self) {}
    /// The loop woke for step j, `late_ns` after its deadline.
    fn woke(&mut self, _j: i64, _late_ns: i64) {}
}

/// Which deliveries to apply before a step runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Drain {
    /// None: a step run with the torque held, or between two lockstep events.
    Nothing,
    /// Whatever has arrived.
    Arrived,
    /// Every delivery through k (`None`: none yet), waiting for them.
    Through(Option<u64>),
}

/// What the clock says about step j.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Tick {
    /// Run step j, after applying `drain`; `held`: with the torque of the last tick
    /// (a late loop's drive keeps its last command).
    Run {
        /// Keep the last torque.
        held: bool,
        /// Deliveries to apply first.
        drain: Drain,
    },
    /// Stop before step j; `early`: before the run's end.
    Stop {
        /// Whether the run ends before its last step.
        early: bool,
    },
}

/// How a robot's loop advances; see the module documentation. The loop is generic
/// over its clock and its node (no dynamic dispatch in the 1 kHz cycle: after a
/// 1 ms sleep its code runs cache-cold, and every indirection shows in `exec`).
pub trait RobotClock {
    /// The session's clock mode.
    fn mode(&self) -> ClockMode;
    /// The first step this process runs: 0, or for a process that `rejoins` a running
    /// session the next step it can make.
    fn first_step(&mut self, rejoins: bool) -> i64;
    /// Waits until step j may run (calling [`StepHost::at_step`] once the robot is at
    /// j) and says how.
    fn wait<H: StepHost>(&mut self, j: i64, host: &mut H) -> Result<Tick, ProcessError>;
    /// Step j − 1 ran (with a fresh tick); `next` = j.
    fn ran<H: StepHost>(&mut self, next: i64, host: &mut H);
    /// Whether a link lost past the grace period ends the loop: in real time the robot
    /// gives up on its own; in lockstep the scheduler drives it and decides.
    fn gives_up_on_lost_link(&self) -> bool;
    /// The robot's estimate of the scheduler's clock moved by `shift_ns` (it runs
    /// that much further ahead of ours): the steps' deadlines move the other way.
    fn retime(&mut self, _shift_ns: i64) {}
}

/// Fixed-rate steps on CLOCK_MONOTONIC deadlines (`--clock realtime`).
#[derive(Debug)]
pub struct Realtime {
    epoch_ns: i64,
    dt_ns: i64,
    total_steps: i64,
    last_wake: Option<i64>,
    wake: i64,
    /// Steps still to run with the held torque after a late wake-up.
    held_left: i64,
    /// After those, the step due now runs fresh without sleeping again.
    catching_up: bool,
}

impl Realtime {
    /// Steps of `dt_ns` from the session epoch `epoch_ns`, through `total_steps`.
    pub fn new(epoch_ns: i64, dt_ns: i64, total_steps: i64) -> Self {
        Realtime {
            epoch_ns,
            dt_ns,
            total_steps,
            last_wake: None,
            wake: 0,
            held_left: 0,
            catching_up: false,
        }
    }
}

impl RobotClock for Realtime {
    fn mode(&self) -> ClockMode {
        ClockMode::Realtime
    }

    fn first_step(&mut self, rejoins: bool) -> i64 {
        match rejoins {
            // A millisecond to set up before the first step.
            true => step_at_or_after(now_ns() - self.epoch_ns + 1_000_000, self.dt_ns)
                .clamp(0, self.total_steps + 1),
            false => 0,
        }
    }

    fn wait<H: StepHost>(&mut self, j: i64, host: &mut H) -> Result<Tick, ProcessError> {
        if self.held_left > 0 {
            self.held_left -= 1;
            host.at_step(j)?;
            return Ok(Tick::Run {
                held: true,
                drain: Drain::Nothing,
            });
        }
        if !self.catching_up {
            if host.stop_requested() {
                return Ok(Tick::Stop { early: true });
            }
            if let Some(c) = host.next_control()?
                && c.command() == Some(Command::Stop)
            {
                return Ok(Tick::Stop {
                    early: j <= self.total_steps,
                });
            }
            let deadline = self.epoch_ns + j * self.dt_ns;
            host.sleeping();
            sleep_until(deadline);
            let wake = now_ns();
            host.record(RobotMetric::Wake, wake - deadline);
            host.woke(j, wake - deadline);
            if let Some(prev) = self.last_wake {
                host.record(RobotMetric::Period, wake - prev);
            }
            self.last_wake = Some(wake);
            self.wake = wake;
            // Woke past later deadlines: those steps run with the held torque first.
            let behind = ((wake - deadline) / self.dt_ns).min(self.total_steps - j);
            if behind > 0 {
                host.overrun(j, behind);
                self.held_left = behind - 1;
                self.catching_up = true;
                host.at_step(j)?;
                return Ok(Tick::Run {
                    held: true,
                    drain: Drain::Nothing,
                });
            }
        }
        self.catching_up = false;
        host.at_step(j)?;
        Ok(Tick::Run {
            held: false,
            drain: Drain::Arrived,
        })
    }

    fn ran<H: StepHost>(&mut self, _next: i64, host: &mut H) {
        host.record(RobotMetric::Exec, now_ns() - self.wake);
    }

    fn gives_up_on_lost_link(&self) -> bool {
        true
    }

    fn retime(&mut self, shift_ns: i64) {
        // The epoch is the scheduler's, mapped onto our clock by the offset.
        self.epoch_ns -= shift_ns;
    }
}

/// Event to event, as the scheduler's Advance messages say (`--clock lockstep`).
#[derive(Debug)]
pub struct Lockstep {
    steps_per_sample: i64,
    total_steps: i64,
    timeout_ns: i64,
    timeout_s: f64,
    role: String,
    /// Steps below this may run without asking.
    bound: i64,
    /// Rings the scheduler once we are at an event, and wakes us at its Advance.
    bell: Bell,
}

/// How often a robot polls for the scheduler's word where its bell has no wake-ups
/// (UDP, across hosts).
pub const LOCKSTEP_POLL_NS: i64 = 20_000;

impl Lockstep {
    /// A lockstep clock for `role`, whose watchdog gives up after `timeout_s` of
    /// silence from the scheduler; `bell` is its end of the hand-off
    /// ([`Bell::robot`], or [`Bell::polling`] every [`LOCKSTEP_POLL_NS`]).
    pub fn new(
        role: &str,
        steps_per_sample: i64,
        total_steps: i64,
        timeout_s: f64,
        bell: Bell,
    ) -> Self {
        Lockstep {
            steps_per_sample,
            total_steps,
            timeout_ns: (timeout_s * 1e9) as i64,
            timeout_s,
            role: role.into(),
            bound: 0,
            bell,
        }
    }
}

impl RobotClock for Lockstep {
    fn mode(&self) -> ClockMode {
        ClockMode::Lockstep
    }

    fn first_step(&mut self, _rejoins: bool) -> i64 {
        0
    }

    fn wait<H: StepHost>(&mut self, j: i64, host: &mut H) -> Result<Tick, ProcessError> {
        host.at_step(j)?;
        if j < self.bound {
            // Between two events: every sampling instant and every arrival is an
            // event, so there is nothing to apply and nothing to say.
            return Ok(Tick::Run {
                held: false,
                drain: Drain::Nothing,
            });
        }
        // At an event: the sample (published by `at_step`) or an Ack says we are here.
        if j % self.steps_per_sample != 0 {
            host.report(Status::Ack, j)?;
        }
        self.bell.ring();
        // Watch the clock only as a watchdog (nothing computed depends on it): any
        // word from the scheduler, even one for another robot, restarts it.
        let mut waited_from = now_ns();
        loop {
            if host.stop_requested() {
                return Ok(Tick::Stop { early: true });
            }
            if let Some(c) = host.next_control()? {
                waited_from = now_ns();
                match c.command() {
                    Some(Command::Stop) => {
                        return Ok(Tick::Stop {
                            early: j <= self.total_steps,
                        });
                    }
                    // The session's first Advance (to step 0) finds us there already.
                    Some(Command::Advance) if c.to_step > j => {
                        self.bound = c.to_step.min(self.total_steps + 1);
                        self.bell.found();
                        return Ok(Tick::Run {
                            held: false,
                            drain: Drain::Through(c.deliveries_through()),
                        });
                    }
                    _ => continue,
                }
            }
            let silent = now_ns() - waited_from;
            if silent > self.timeout_ns {
                return Err(ProcessError::Timeout(format!(
                    "{}: lockstep: no word from the scheduler for {} s at step {j}",
                    self.role, self.timeout_s
                )));
            }
            self.bell.pause(self.timeout_ns - silent + 1);
        }
    }

    fn ran<H: StepHost>(&mut self, _next: i64, _host: &mut H) {}

    fn gives_up_on_lost_link(&self) -> bool {
        false
    }
}
