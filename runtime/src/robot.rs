//! The robot process runtime shared by the `master` and `slave` binaries.
//!
//! A robot process runs exactly the step functions of the pure core on its own
//! [`Node`] (the simulator's [`MasterNode`] or [`SlaveNode`]); only where its inputs
//! come from differs: deliveries arrive over the transport and its samples leave
//! over it. Its loop is one loop for every clock: per integration step j, the
//! [`RobotClock`] waits for j (real time: the step's deadline; lockstep: the
//! scheduler's Advance) and the robot publishes its sample q(s_k) at sampling steps,
//! applies the deliveries the clock says, runs its control tick and integrates.

use crate::args::ProcessArgs;
use crate::clock::offset::{
    CLOCK_REQUEST_EVERY_NS, CLOCK_ROUNDS, OffsetEstimate, OffsetTrack, Round, TRACK_EVERY_STEPS,
    TrackEstimate,
};
use crate::clock::{
    Drain, LOCKSTEP_POLL_NS, Lockstep, Realtime, RobotClock, RobotMetric, StepHost, Tick,
};
use crate::error::ProcessError;
use crate::jitter::JitterRecorder;
use crate::pending::Pending;
use crate::rt::{Place, RtRequest};
use crate::timing::{now_ns, sleep_for};
use crate::transport::{Bell, RobotPorts, ServiceNames, cleanup_dead_nodes};
use crate::wire::{ClockMode, Command, ControlMsg, MAX_DOF, MAX_SLAVES, PAYLOAD_LAYOUT};
use crate::wire::{DeliveryMsg, SampleMsg, Status, StatusMsg};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use teleop_common::RobotId;
use teleop_common::config::Scenario;
use teleop_common::node::{Applied, MasterNode, Node, SlaveNode};
use teleop_common::time::step_time;
use teleop_common::trace::TraceLayout;
use teleop_files::deliveries::{self, DeliveryRecord};
use teleop_files::hdr::LatencyFiles;
use teleop_files::stats::RobotStats;
use teleop_files::trace::RowSink;

/// Refuses a scenario the payloads cannot carry: more joints than [`MAX_DOF`] or
/// more slaves than [`MAX_SLAVES`], or one only `teleop sim` runs
/// ([`Scenario::check_testbed`]: exact delivery timing) (bad input).
pub fn check_testbed_limits(s: &Scenario) -> Result<(), ProcessError> {
    s.check_testbed()
        .map_err(|e| ProcessError::BadInput(e.to_string()))?;
    if s.dof > MAX_DOF {
        return Err(ProcessError::BadInput(format!(
            "`dof` = {}: the process testbed carries at most {MAX_DOF} joints",
            s.dof
        )));
    }
    if s.n_slaves() > MAX_SLAVES {
        return Err(ProcessError::BadInput(format!(
            "{} slaves: the process testbed runs at most {MAX_SLAVES} (teleop sim runs any N)",
            s.n_slaves()
        )));
    }
    Ok(())
}

/// Installs a SIGINT/SIGTERM handler that raises the returned flag.
pub fn stop_flag() -> Arc<AtomicBool> {
    let flag = Arc::new(AtomicBool::new(false));
    let f = flag.clone();
    // Only fails if a handler is already installed, which means one flag exists.
    let _ = ctrlc::set_handler(move || f.store(true, Ordering::SeqCst));
    flag
}

/// Writes `value` as pretty JSON to `path`.
pub fn write_json<T: serde::Serialize>(path: &Path, value: &T) -> Result<(), ProcessError> {
    teleop_files::write_json(path, value)
        .map_err(|e| ProcessError::io(format!("cannot write {}", path.display()), e))
}

/// A node a robot process can be: built from the scenario for its robot.
pub trait RobotNode: Node + Sized {
    /// The node of robot `id` (validated against the scenario) of `s`.
    fn of_scenario(s: &Scenario, id: RobotId) -> Self;
}

impl RobotNode for MasterNode {
    fn of_scenario(s: &Scenario, _id: RobotId) -> Self {
        MasterNode::new(s)
    }
}

impl RobotNode for SlaveNode {
    fn of_scenario(s: &Scenario, id: RobotId) -> Self {
        SlaveNode::new(s, id.slave_index().unwrap_or(0))
    }
}

/// One robot process, the master's (`RobotProcess<MasterNode>`) or a slave's
/// (`RobotProcess<SlaveNode>`).
pub struct RobotProcess<N: RobotNode> {
    node: N,
    id: RobotId,
    scenario: Scenario,
    layout: TraceLayout,
    ports: RobotPorts,
    row: Vec<f64>,
    /// One flag per slave: the decoded members of a delivery (no allocation per
    /// message).
    members: Vec<bool>,
    trace: Option<RowSink>,
    /// Real time: `<stem>.deliveries.csv`, one line per delivery applied.
    delivery_log: Option<RowSink>,
    /// Real time: `<stem>.held.csv`, one line per catch-up.
    held_log: Option<RowSink>,
    /// `--attribute-late`: `<stem>.late.csv` and the probe it is read with.
    late: Option<(crate::late::LateProbe, RowSink)>,
    /// Whether `--attribute-late` asked for it.
    attribute_late: bool,
    /// Deliveries received ahead of their step.
    pending: Pending,
    /// The session epoch on the scheduler's clock (real time): the origin of the
    /// delivery times we record.
    session_epoch_ns: i64,
    /// MAD (ns): an effective delay past it leaves the certificate.
    mad_ns: i64,
    /// File stem: the role, with `.r<n>` after a restart.
    stem: String,
    stats: RobotStats,
    out: PathBuf,
    stop: Arc<AtomicBool>,
    last_control_seq: u64,
    /// The scenario's fingerprint, computed once: it serialises the whole scenario,
    /// which no loop should do per message.
    fingerprint: u64,
    jitter: Option<JitterRecorder>,
    rt_request: RtRequest,
    trace_every: i64,
    dt_ns: i64,
    steps_per_sample: i64,
    total_steps: i64,
    join_timeout: f64,
    /// The last k received (lockstep waits for the deliveries an Advance names).
    received_through: Option<u64>,
    /// Real time: the scheduler's clock relative to ours (see [`crate::clock::offset`]).
    offset: OffsetEstimate,
    /// The offset in use (ns) and the uncertainty of the estimate that set it: the
    /// join's, or a later window's that disagreed with it.
    applied: TrackEstimate,
    /// The first in-run window's estimate, from which the drift is measured: the
    /// join's is finer, so the two would differ by their bias, not by drift.
    first_window: Option<TrackEstimate>,
    /// The in-run rounds.
    track: OffsetTrack,
    /// Whether the loop runs (clock answers then go to `track`).
    in_session: bool,
    /// A move of the applied offset the clock has yet to take (ns).
    retime_ns: i64,
    /// Whether to estimate it before the first hello (`--clock realtime`).
    sync_clock: bool,
    /// Our pid, read once: a refusal names the one process it is for.
    pid: u32,
    /// Lockstep's end of the hand-off (`--clock lockstep`), for its clock.
    bell: Option<Bell>,
}

impl<N: RobotNode> RobotProcess<N> {
    /// Sets up robot `id` from the flags.
    pub fn new(args: &ProcessArgs, id: RobotId) -> Result<Self, ProcessError> {
        crate::timing::use_time_base(args.time_base);
        let scenario = args
            .scenario
            .load()
            .map_err(|e| ProcessError::BadInput(e.to_string()))?;
        let n = scenario.n_slaves();
        if let RobotId::Slave(i) = id
            && !(1..=n).contains(&i)
        {
            return Err(ProcessError::BadInput(format!(
                "--id {i} is out of range: the scenario has {n} slaves (allowed: 1..={n})"
            )));
        }
        check_testbed_limits(&scenario)?;
        let node = N::of_scenario(&scenario, id);
        // A bad prefix is bad input: refuse it before touching shared memory.
        ServiceNames::new(&args.prefix)?;
        cleanup_dead_nodes();
        let mut ports = RobotPorts::open(&args.prefix, n, id, args.transport)?;
        if args.clock == ClockMode::Realtime {
            ports.open_reports(&args.prefix, n)?;
        }
        // Lockstep's wake-ups, listened to before the first hello: the scheduler's
        // first Advance then wakes us.
        let bell = match args.clock {
            ClockMode::Lockstep => Some(Bell::robot(
                &ports.iox_node,
                &args.prefix,
                n,
                args.transport,
                LOCKSTEP_POLL_NS,
            )?),
            ClockMode::Realtime => None,
        };
        std::fs::create_dir_all(&args.out)
            .map_err(|e| ProcessError::io(format!("cannot create {}", args.out.display()), e))?;
        let layout = TraceLayout {
            dof: scenario.dof,
            slaves: n,
            task: 2,
        };
        let mad_ns = teleop_common::time::secs_to_ns(scenario.mad);
        Ok(RobotProcess {
            node,
            id,
            stats: RobotStats {
                role: id.name(),
                clock: args.clock.name().into(),
                transport: args.transport.name().into(),
                time_base: args.time_base.name().into(),
                ..RobotStats::default()
            },
            row: vec![0.0; layout.robot_row_width()],
            members: vec![false; n],
            layout,
            ports,
            trace: None,
            delivery_log: None,
            held_log: None,
            late: None,
            attribute_late: args.attribute_late,
            pending: Pending::new(mad_ns, scenario.sampling_ns()),
            session_epoch_ns: 0,
            mad_ns,
            stem: String::new(),
            out: args.out.clone(),
            stop: stop_flag(),
            last_control_seq: 0,
            offset: OffsetEstimate::default(),
            applied: TrackEstimate {
                at_ns: 0,
                offset_ns: 0,
                uncertainty_ns: 0,
            },
            first_window: None,
            track: OffsetTrack::default(),
            in_session: false,
            retime_ns: 0,
            sync_clock: args.clock == ClockMode::Realtime && args.time_base.needs_offset(),
            pid: std::process::id(),
            fingerprint: scenario.fingerprint(),
            jitter: None,
            rt_request: args.rt_request(
                Place::Robot {
                    index: id.slave_index().map_or(0, |i| i + 1),
                    robots: n + 1,
                },
                scenario.dt_ns(),
            ),
            trace_every: args.trace_every,
            dt_ns: scenario.dt_ns(),
            steps_per_sample: scenario.steps_per_sample(),
            total_steps: scenario.total_steps(),
            join_timeout: args.join_timeout,
            received_through: None,
            bell,
            scenario,
        })
    }

    /// Takes every delivery received so far (with `through`, first waiting, bounded,
    /// until the delivery of that k has arrived), then applies those due at step
    /// `step`: each at the first step at or after its t_k.
    fn drain_deliveries(&mut self, step: i64, drain: Drain) -> Result<(), ProcessError> {
        let through = match drain {
            Drain::Nothing => return Ok(()),
            Drain::Arrived => None,
            Drain::Through(k) => k,
        };
        // Read the clock only to bound a lockstep wait: a real-time step's drain
        // reads it once per delivery, for its receive time.
        let waited_from = through.map(|_| now_ns());
        loop {
            while let Some(d) = self.ports.deliveries.try_recv()? {
                let received = match self.jitter.as_mut() {
                    Some(j) => {
                        // On the scheduler's clock, where send_ns was taken.
                        let now = now_ns() + self.applied.offset_ns;
                        j.record(RobotMetric::Pickup as usize, now - d.header.send_ns);
                        now - self.session_epoch_ns
                    }
                    None => d.intended_ns,
                };
                if let Some((oldest, at)) = self.pending.push(d, received) {
                    self.apply_delivery(&oldest, at, step);
                }
                self.received_through = Some(d.header.k);
            }
            let (Some(k), Some(from)) = (through, waited_from) else {
                break;
            };
            if self.received_through.is_some_and(|a| a >= k) {
                break;
            }
            if now_ns() - from > (self.join_timeout * 1e9) as i64 {
                return Err(ProcessError::Timeout(format!(
                    "{}: lockstep: delivery k = {k} never arrived",
                    self.id
                )));
            }
            sleep_for(10_000);
        }
        while let Some((d, received)) = self.pending.pop_due(step) {
            self.apply_delivery(&d, received, step);
        }
        Ok(())
    }

    /// Applies delivery `d`, received at `received_ns`, at step `step`; in real time
    /// records its effective delay and writes its line of `<stem>.deliveries.csv`.
    fn apply_delivery(&mut self, d: &DeliveryMsg, received_ns: i64, step: i64) {
        match self.node.apply(&d.view(&mut self.members), step) {
            Applied::Fresh => self.stats.deliveries += 1,
            Applied::Stale => self.stats.stale_deliveries += 1,
            Applied::Ignored => {}
        }
        let Some(j) = self.jitter.as_mut() else {
            return;
        };
        let record = DeliveryRecord {
            k: d.header.k,
            s_k_ns: d.header.s_k_ns,
            t_k_ns: d.intended_ns,
            received_ns,
            applied_ns: step * self.dt_ns,
            late: step > d.apply_step,
        };
        let delay = record.effective_delay_ns();
        j.record(RobotMetric::Delay as usize, delay);
        let st = &mut self.stats;
        st.late_deliveries += u64::from(record.late);
        st.over_mad_deliveries += u64::from(delay > self.mad_ns);
        st.max_effective_delay_ns = Some(st.max_effective_delay_ns.map_or(delay, |m| m.max(delay)));
        if let Some(log) = self.delivery_log.as_mut() {
            log.push(&record.row());
        }
    }

    /// A clock round's answer: before the session, to the join's estimate; during
    /// it, to the track, whose window estimates give the drift and move the applied
    /// offset when they disagree with it.
    fn take_round(&mut self, r: Round) {
        if !self.in_session {
            self.offset.add(r);
            return;
        }
        self.stats.clock_rounds += 1;
        let Some(e) = self.track.add(r) else {
            return;
        };
        match &self.first_window {
            None => self.first_window = Some(e),
            Some(first) => {
                self.stats.clock_drift_ppb = e.drift_ppb(first);
                let span = (e.at_ns - first.at_ns).max(1) as f64;
                self.stats.clock_drift_uncertainty_ppb =
                    Some((e.uncertainty_ns + first.uncertainty_ns) as f64 / span * 1e9);
            }
        }
        if e.disagrees_with(&self.applied) {
            self.retime_ns += e.offset_ns - self.applied.offset_ns;
            self.applied = e;
            self.stats.clock_resyncs += 1;
        }
    }

    fn status(&self, kind: Status, step: i64) -> Result<(), ProcessError> {
        let msg = StatusMsg::new(self.id, kind, self.fingerprint, step, now_ns());
        self.ports.status.send(msg)?;
        Ok(())
    }

    /// One integration step j with a fresh control tick (or, when `held`, with the
    /// torque of the last tick: a late loop's arm keeps moving, as a drive holds its
    /// last command, until the link timeout makes the drive hold safely).
    fn run_step(&mut self, j: i64, held: bool) {
        let t = step_time(j, self.dt_ns);
        teleop_common::node::tick(&mut self.node, j, self.dt_ns, held);
        self.row[0] = t;
        self.node.robot().record(&self.layout, 1, &mut self.row);
        if let Some(sink) = self.trace.as_mut()
            && j % self.trace_every == 0
        {
            sink.push(&self.row);
        }
        teleop_common::node::integrate(&mut self.node, j, self.dt_ns, self.total_steps);
        self.stats.steps = j + 1;
    }

    fn check_peer(&self, c: &ControlMsg) -> Result<(), ProcessError> {
        if c.layout != PAYLOAD_LAYOUT {
            return Err(ProcessError::Mismatch(format!(
                "the scheduler's payload layout is {:016x}, ours is {PAYLOAD_LAYOUT:016x} (binaries built from different sources)",
                c.layout
            )));
        }
        let base = crate::timing::time_base();
        if c.time_base() != Some(base) {
            return Err(ProcessError::Mismatch(format!(
                "the scheduler reads its times on time base {}, we were started with --time-base {} (every process of a run must use the same)",
                c.time_base()
                    .map_or(format!("#{}", c.time_base), |t| t.name().to_string()),
                base.name()
            )));
        }
        let ours = self.fingerprint;
        if c.fingerprint != ours {
            return Err(ProcessError::Mismatch(format!(
                "the scheduler runs scenario fingerprint {:016x}, we were started with {ours:016x} (different scenario file or overrides)",
                c.fingerprint
            )));
        }
        Ok(())
    }

    /// `<stem>.<name>.csv` of a real-time run's records, each line handed over at
    /// once (they are rare: one per sampling interval or catch-up), so that a killed
    /// robot loses none its trace already shows, which `teleop replay` needs.
    fn record_file(&self, name: &str, header: &[String]) -> Result<RowSink, ProcessError> {
        let path = self.out.join(format!("{}.{name}.csv", self.stem));
        RowSink::create_with_blocks(&path, header, 1)
            .map_err(|e| ProcessError::io(format!("cannot write {}", path.display()), e))
    }

    /// Joins the session: in real time, first [`CLOCK_ROUNDS`] rounds of the clock
    /// exchange (a request every 10 ms), then says hello until the scheduler's Start
    /// arrives (clock answers still count meanwhile).
    fn join(&mut self) -> Result<ControlMsg, ProcessError> {
        let timeout_s = self.join_timeout;
        let deadline = now_ns() + (timeout_s * 1e9) as i64;
        let mut next_hello = 0;
        let mut next_clock = 0;
        loop {
            if self.stop.load(Ordering::SeqCst) {
                return Err(ProcessError::Timeout(
                    "stopped before the session started".into(),
                ));
            }
            if let Some(c) = StepHost::next_control(self)? {
                // Every control message carries the scheduler's fingerprint: a robot
                // started for another scenario learns it from the first one it sees
                // (the scheduler's Stop when it refuses us), and names both.
                self.check_peer(&c)?;
                match c.command() {
                    Some(Command::Start) if c.is_for(self.id) => return Ok(c),
                    Some(Command::Stop) => {
                        return Err(ProcessError::Timeout(format!(
                            "{}: the scheduler stopped before the session started (it refused another process: see its log)",
                            self.id
                        )));
                    }
                    _ => {}
                }
            }
            let now = now_ns();
            if now >= deadline {
                return Err(ProcessError::Timeout(format!(
                    "{}: no Start from the scheduler within {timeout_s} s (is it running with the same --prefix?)",
                    self.id
                )));
            }
            if self.sync_clock && self.offset.rounds() < CLOCK_ROUNDS {
                if now >= next_clock {
                    self.status(Status::Clock, 0)?;
                    next_clock = now + CLOCK_REQUEST_EVERY_NS;
                }
            } else if now >= next_hello {
                self.status(Status::Hello, 0)?;
                next_hello = now + 50_000_000;
            }
            match self.bell.as_mut() {
                // Lockstep over iceoryx2: woken by the scheduler's Start, instead of
                // 33 robots of a run of 32 slaves polling every 0.2 ms while the
                // others start.
                Some(bell) if bell.wakes() => bell.pause(crate::transport::bell::BLOCK_NS),
                _ => sleep_for(200_000),
            }
        }
    }

    /// Opens the trace once the session is joined: a restarted robot must not
    /// overwrite what its previous incarnation recorded.
    fn open_trace(&mut self, incarnation: u32) -> Result<(), ProcessError> {
        self.stem = self.id.stem(incarnation);
        self.stats.incarnation = incarnation;
        let path = self.out.join(format!("{}.trace.csv", self.stem));
        let trace = RowSink::create(&path, &self.layout.robot_header(&self.id.tag()))
            .map_err(|e| ProcessError::io(format!("cannot write {}", path.display()), e))?;
        self.trace = Some(trace);
        Ok(())
    }

    /// Runs the whole session and writes this process's files.
    pub fn run(mut self) -> Result<(), ProcessError> {
        let (rt, _guard) = crate::rt::apply(&self.id.name(), self.rt_request);
        self.stats.rt = rt;
        let start = self.join()?;
        let rejoins = start.incarnation > 0;
        let result = match start.clock() {
            Some(ClockMode::Lockstep) if rejoins => {
                return Err(ProcessError::Mismatch(
                    "a lockstep session cannot be rejoined: it runs event by event with every robot"
                        .into(),
                ));
            }
            Some(ClockMode::Lockstep) => {
                let bell = self.bell.take();
                let clock = Lockstep::new(
                    &self.id.name(),
                    self.steps_per_sample,
                    self.total_steps,
                    self.join_timeout,
                    bell.unwrap_or_else(|| Bell::polling(LOCKSTEP_POLL_NS)),
                );
                self.session(clock, &start)
            }
            _ => {
                // The epoch is on the scheduler's clock: ours is θ behind it.
                self.applied = TrackEstimate {
                    at_ns: now_ns(),
                    offset_ns: self.offset.applied_ns(),
                    uncertainty_ns: self.offset.uncertainty_ns().unwrap_or(0),
                };
                let epoch = start.epoch_ns - self.applied.offset_ns;
                self.stats.clock_offset_ns = self.offset.offset_ns();
                self.stats.clock_uncertainty_ns = self.offset.uncertainty_ns();
                self.stats.clock_rounds = self.offset.rounds();
                // Staggered deadlines: the wall-clock instant of every step moves by
                // the phase; its step number, and so the physics, do not.
                let epoch = epoch + self.rt_request.phase_ns;
                let clock = Realtime::new(epoch, self.dt_ns, self.total_steps);
                self.session(clock, &start)
            }
        };
        self.stats.ended = match &result {
            Err(ProcessError::LinkLost(_)) => "link-lost",
            _ if self.stats.stopped_early => "stopped",
            _ => "finished",
        }
        .into();
        self.stats.safe_holds = self.node.link().spans().to_vec();
        let finished = self.finish();
        result.and(finished)
    }

    /// The session on `clock`: the trace and (in real time) the latency recorder,
    /// then the loop.
    fn session<C: RobotClock>(
        &mut self,
        mut clock: C,
        start: &ControlMsg,
    ) -> Result<(), ProcessError> {
        self.open_trace(start.incarnation)?;
        if clock.mode() == ClockMode::Realtime {
            let files = LatencyFiles {
                dir: self.out.clone(),
                role: self.stem.clone(),
            };
            let epoch = start.epoch_ns - self.applied.offset_ns;
            let recorder = JitterRecorder::new(&RobotMetric::names(), epoch, files)
                .map_err(|e| ProcessError::io(format!("{}: latency log", self.stem), e))?;
            self.jitter = Some(recorder);
            self.session_epoch_ns = start.epoch_ns;
            self.delivery_log = Some(self.record_file("deliveries", &deliveries::header())?);
            self.held_log = Some(self.record_file("held", &teleop_files::replay::held_header())?);
            if self.attribute_late {
                // On the loop's thread: the probe reads this thread's counters.
                match crate::late::LateProbe::open() {
                    Some(p) => {
                        self.late = Some((p, self.record_file("late", &crate::late::header())?))
                    }
                    None => teleop_cli::say!(
                        "{}: --attribute-late: no /proc/thread-self/schedstat; continuing without it",
                        self.stem
                    ),
                }
            }
        }
        let rejoins = start.incarnation > 0;
        let first = clock.first_step(rejoins);
        if rejoins {
            self.node.rejoin(first);
        }
        if clock.mode() == ClockMode::Realtime {
            // Before the loop, and whole: a process killed later has told its first
            // step all the same (`teleop replay` starts it there).
            let start = teleop_files::replay::StartRecord {
                role: self.id.name(),
                incarnation: start.incarnation,
                first_step: first,
                pid: self.pid,
            };
            write_json(&self.out.join(format!("{}.start.json", self.stem)), &start)?;
        }
        self.run_loop(&mut clock, first)
    }

    /// The loop, from step `first` to the end, a stop, or a link lost for the grace
    /// period; in real time with the kernel's counters of the loop's thread.
    fn run_loop<C: RobotClock>(&mut self, clock: &mut C, first: i64) -> Result<(), ProcessError> {
        let realtime = clock.mode() == ClockMode::Realtime;
        let before = realtime.then(crate::rt::thread_counters).flatten();
        self.stats.loop_tid = realtime.then(crate::rt::thread_id);
        let result = self.run_steps(clock, first);
        if let (Some(b), Some(a)) = (before, before.and(crate::rt::thread_counters())) {
            self.stats.sched = Some(crate::rt::counters_since(a, b));
        }
        result
    }

    /// The steps of [`Self::run_loop`].
    fn run_steps<C: RobotClock>(&mut self, clock: &mut C, first: i64) -> Result<(), ProcessError> {
        self.stats.first_step = first;
        self.in_session = true;
        let grace_steps = (self.scenario.link.grace * 1e9) as i64 / self.dt_ns;
        let mut j = first;
        while j <= self.total_steps {
            if self.retime_ns != 0 {
                clock.retime(std::mem::take(&mut self.retime_ns));
            }
            let held = match clock.wait(j, self)? {
                Tick::Stop { early } => {
                    self.stats.stopped_early = early;
                    break;
                }
                Tick::Run { held, drain } => {
                    self.drain_deliveries(j, drain)?;
                    self.run_step(j, held);
                    held
                }
            };
            if held {
                self.stats.missed_steps += 1;
                j += 1;
                continue;
            }
            let link = self.node.link();
            if clock.gives_up_on_lost_link() && link.is_lost() && link.lost_for(j) >= grace_steps {
                self.status(Status::Done, j + 1)?;
                return Err(ProcessError::LinkLost(format!(
                    "{}: no link for {} s (the grace period) at t = {} s: held safely, files written",
                    self.stem,
                    self.scenario.link.grace,
                    step_time(j, self.dt_ns)
                )));
            }
            j += 1;
            clock.ran(j, self);
            if j % self.steps_per_sample == 0 {
                // Off the sampling step's path: its sample's loan, now.
                self.ports.samples.prepare();
            }
            if let Some(rec) = self.jitter.as_mut() {
                rec.tick(now_ns());
                if let Some(f) = rec.fresh_figures() {
                    self.report_second(&f, j);
                }
            }
        }
        self.status(Status::Done, j)
    }

    /// Our last second to the scheduler, for the live view: the wake-up figures the
    /// jitter writer computed off the loop, our overruns and whether we hold safely.
    /// A report that cannot be sent costs the live view one second, never the run.
    fn report_second(&self, f: &crate::jitter::IntervalFigures, step: i64) {
        let Some(port) = self.ports.reports.as_ref() else {
            return;
        };
        let (p50, p99, max) = match f.count {
            0 => (-1, -1, -1),
            _ => (f.p50_ns, f.p99_ns, f.max_ns),
        };
        let msg = crate::wire::ReportMsg {
            sender: self.id.wire(),
            flags: if self.node.link().is_lost() {
                crate::wire::REPORT_HOLDING
            } else {
                0
            },
            interval: f.interval,
            wake_p50_ns: p50,
            wake_p99_ns: p99,
            wake_max_ns: max,
            overruns: self.stats.overruns,
            step,
            pid: self.pid,
            reserved: 0,
        };
        let _ = port.send(msg);
    }

    /// Writes every file it can: a failure of one (a full disk) does not keep the
    /// others from being tried; the first failure is reported.
    fn finish(&mut self) -> Result<(), ProcessError> {
        let trace = self.trace.take().map(RowSink::finish).transpose();
        let deliveries = self.delivery_log.take().map(RowSink::finish).transpose();
        let held = self.held_log.take().map(RowSink::finish).transpose();
        let late = self.late.take().map(|(_, s)| s.finish()).transpose();
        let latency = match self.jitter.take().map(|rec| rec.finish(now_ns())) {
            Some(Ok(summaries)) => {
                for (name, s) in summaries {
                    self.stats.latency.insert(name.to_string(), s);
                }
                Ok(())
            }
            Some(Err(e)) => Err(ProcessError::io(format!("{}: latency files", self.stem), e)),
            None => Ok(()),
        };
        let path = self.out.join(format!("{}.stats.json", self.stem));
        let stats = write_json(&path, &self.stats);
        trace.map_err(|e| ProcessError::io(format!("{}: trace", self.stem), e))?;
        deliveries.map_err(|e| ProcessError::io(format!("{}: deliveries", self.stem), e))?;
        held.map_err(|e| ProcessError::io(format!("{}: held steps", self.stem), e))?;
        late.map_err(|e| ProcessError::io(format!("{}: late wake-ups", self.stem), e))?;
        latency?;
        stats
    }
}

impl<N: RobotNode> StepHost for RobotProcess<N> {
    fn at_step(&mut self, j: i64) -> Result<(), ProcessError> {
        // An in-run clock round, asked for the step before a sampling instant: the
        // scheduler is then about to wake and poll.
        if self.in_session
            && self.sync_clock
            && (j + 1) % self.steps_per_sample == 0
            && (j + 1) % TRACK_EVERY_STEPS.max(self.steps_per_sample) == 0
        {
            self.status(Status::Clock, j)?;
        }
        if j % self.steps_per_sample != 0 {
            return Ok(());
        }
        let k = (j / self.steps_per_sample) as u64;
        let q = self.node.robot().plant.state.q.as_slice();
        // On the scheduler's clock (our estimate of it), so that its `transport`
        // latency (its take minus this) is the transport's across hosts too.
        let sent = now_ns() + self.applied.offset_ns;
        let msg = SampleMsg::new(self.id, k, j, self.dt_ns, q, sent);
        self.ports.samples.send(msg)?;
        self.stats.samples += 1;
        Ok(())
    }

    fn next_control(&mut self) -> Result<Option<ControlMsg>, ProcessError> {
        while let Some(c) = self.ports.control.try_recv()? {
            // A refusal of another process of our role is not ours to read.
            if !c.is_for_process(self.pid) {
                continue;
            }
            // A clock answer is taken as it is read: its t₄ is now.
            if c.command() == Some(Command::Clock) {
                if c.is_for(self.id) && c.seq > self.last_control_seq {
                    self.last_control_seq = c.seq;
                    self.take_round(Round {
                        t1: c.clock_t1_ns,
                        t2: c.clock_t2_ns,
                        t3: c.clock_t3_ns,
                        t4: now_ns(),
                    });
                }
                continue;
            }
            if c.seq > self.last_control_seq {
                self.last_control_seq = c.seq;
                return Ok(Some(c));
            }
        }
        Ok(None)
    }

    fn stop_requested(&self) -> bool {
        self.stop.load(Ordering::SeqCst)
    }

    fn report(&mut self, kind: Status, step: i64) -> Result<(), ProcessError> {
        self.status(kind, step)
    }

    fn record(&mut self, metric: RobotMetric, ns: i64) {
        if metric == RobotMetric::Wake {
            self.stats.max_wake_latency_ns = self.stats.max_wake_latency_ns.max(ns);
        }
        if let Some(rec) = self.jitter.as_mut() {
            rec.record(metric as usize, ns);
        }
    }

    fn sleeping(&mut self) {
        if let Some((p, _)) = self.late.as_mut() {
            p.before_sleep();
        }
    }

    fn woke(&mut self, j: i64, late_ns: i64) {
        if let Some((p, log)) = self.late.as_mut()
            && let Some(l) = p.after_wake(late_ns)
        {
            log.push(&[
                j as f64,
                late_ns as f64,
                l.runqueue_ns as f64,
                f64::from(l.cpu),
                f64::from(l.cpu_before),
                l.mono_ns as f64,
            ]);
        }
    }

    fn overrun(&mut self, from: i64, missed: i64) {
        self.stats.overruns += 1;
        if let Some(log) = self.held_log.as_mut() {
            log.push(&[from as f64, missed as f64]);
        }
    }
}
