//! The robot process runtime shared by the `master` and `slave` binaries.
//!
//! A robot process runs exactly the step functions of [`crate::sim`] on its own
//! [`MasterNode`] or [`SlaveNode`]; only where its inputs come from differs:
//! deliveries arrive over iceoryx2 and its samples leave over iceoryx2. In lockstep
//! the scheduler says how far to run; in real time the robot follows its own 1/dt
//! deadlines on CLOCK_MONOTONIC.

use crate::ipc::{
    ClockMode, Command, ControlMsg, DeliveryMsg, Header, IpcError, MASTER_FRESH, MAX_DOF,
    MAX_SLAVES, PAYLOAD_LAYOUT, RobotPorts, SENDER_MASTER, SampleMsg, Status, StatusMsg,
    TARGET_ALL, Transport, cleanup_dead_nodes,
};
use crate::jitter::JitterRecorder;
use crate::rt::RtRequest;
use crate::timing::{now_ns, sleep_for, sleep_until};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use teleop_cli::ScenarioArgs;
use teleop_common::config::Scenario;
use teleop_common::sim::{MasterNode, Robot, SlaveNode};
use teleop_common::time::{step_at_or_after, step_time};
use teleop_common::trace::TraceLayout;
use teleop_files::hdr::LatencyFiles;
use teleop_files::stats::RobotStats;
use teleop_files::trace::RowSink;

/// `--clock`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Clock {
    /// Fixed-rate loops on CLOCK_MONOTONIC deadlines.
    Realtime,
    /// Event to event, driven by the scheduler, as fast as the machine goes.
    Lockstep,
}

impl Clock {
    /// The wire value.
    pub fn mode(self) -> ClockMode {
        match self {
            Clock::Realtime => ClockMode::Realtime,
            Clock::Lockstep => ClockMode::Lockstep,
        }
    }
}

/// Flags every process of the testbed takes besides the scenario's.
#[derive(Debug, Clone, clap::Args)]
pub struct ProcessArgs {
    /// Scenario and overrides, as for `teleop sim`.
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// Run prefix: the iceoryx2 services are `teleop/<PREFIX>/…`. All processes of
    /// a run must share it; `scripts/run.sh` picks a unique one per run.
    #[arg(long, default_value = "teleop", value_name = "PREFIX")]
    pub prefix: String,
    /// Run directory, shared by all processes of a run.
    #[arg(long, default_value = "runs/latest", value_name = "DIR")]
    pub out: PathBuf,
    /// realtime (1/dt deadlines) or lockstep (event-driven, bit-identical to teleop sim).
    #[arg(long, value_enum, default_value = "realtime")]
    pub clock: Clock,
    /// Seconds to wait for the other processes before giving up.
    #[arg(long, default_value_t = 30.0, value_name = "S")]
    pub join_timeout: f64,
    /// Run the loop under SCHED_FIFO at this priority (1–99; needs privilege).
    #[arg(long, value_name = "PRIO", value_parser = clap::value_parser!(i32).range(1..=99))]
    pub fifo: Option<i32>,
    /// Pin the process to this CPU.
    #[arg(long, value_name = "N")]
    pub cpu: Option<usize>,
    /// Lock all memory (no page faults in the loop).
    #[arg(long)]
    pub mlockall: bool,
    /// Hold /dev/cpu_dma_latency at 0 µs for the run.
    #[arg(long)]
    pub dma_latency: bool,
    /// No live status line (the scheduler prints one per second otherwise).
    #[arg(long)]
    pub quiet: bool,
    /// iceoryx2 (shared memory) or udp (loopback datagrams, the baseline).
    #[arg(long, value_enum, default_value = "iceoryx2")]
    pub transport: TransportArg,
    /// Robots write every K-th step to their trace (long soaks); `teleop merge` needs
    /// every step.
    #[arg(long, default_value_t = 1, value_name = "K", value_parser = clap::value_parser!(i64).range(1..))]
    pub trace_every: i64,
}

/// `--transport`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum TransportArg {
    /// Zero-copy shared memory.
    Iceoryx2,
    /// UDP on 127.0.0.1.
    Udp,
}

impl TransportArg {
    /// The transport.
    pub fn transport(self) -> Transport {
        match self {
            TransportArg::Iceoryx2 => Transport::Iceoryx2,
            TransportArg::Udp => Transport::Udp,
        }
    }
}

impl ProcessArgs {
    /// The real-time set-up these flags ask for.
    pub fn rt_request(&self) -> RtRequest {
        RtRequest {
            fifo: self.fifo,
            cpu: self.cpu,
            mlockall: self.mlockall,
            dma_latency: self.dma_latency,
        }
    }
}

/// Why a robot process stopped with an error.
#[derive(Debug)]
pub enum ProcessError {
    /// The scenario or a flag is invalid (exit code 2).
    BadInput(String),
    /// iceoryx2 failed.
    Ipc(IpcError),
    /// Writing the run directory failed.
    Io(String),
    /// The scheduler did not answer in time.
    Timeout(String),
    /// The scheduler runs another scenario or payload layout (exit code 2).
    Mismatch(String),
    /// The link stayed lost for the grace period; files were written (exit code 3).
    LinkLost(String),
}

impl std::fmt::Display for ProcessError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ProcessError::BadInput(m)
            | ProcessError::Io(m)
            | ProcessError::Timeout(m)
            | ProcessError::LinkLost(m) => f.write_str(m),
            ProcessError::Mismatch(m) => write!(f, "refusing to join: {m}"),
            ProcessError::Ipc(e) => write!(f, "{e}"),
        }
    }
}

impl std::error::Error for ProcessError {}

impl ProcessError {
    /// The documented exit code: 2 for bad input or a mismatch, 3 for a link lost
    /// past the grace period (everything recorded is written), 1 otherwise.
    pub fn exit_code(&self) -> u8 {
        match self {
            ProcessError::BadInput(_)
            | ProcessError::Mismatch(_)
            | ProcessError::Ipc(IpcError::BadPrefix(_)) => 2,
            ProcessError::LinkLost(_) => 3,
            _ => 1,
        }
    }
}

impl From<IpcError> for ProcessError {
    fn from(e: IpcError) -> Self {
        ProcessError::Ipc(e)
    }
}

/// Refuses a scenario the payloads cannot carry: more joints than [`MAX_DOF`] or
/// more slaves than [`MAX_SLAVES`] (bad input).
pub fn check_testbed_limits(s: &Scenario) -> Result<(), ProcessError> {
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

/// Metrics a robot records, in [`JitterRecorder`] order.
const ROBOT_METRICS: [&str; 4] = ["wake", "exec", "period", "transport"];
const WAKE: usize = 0;
const EXEC: usize = 1;
const PERIOD: usize = 2;
const TRANSPORT: usize = 3;

enum NodeKind {
    Master(Box<MasterNode>),
    Slave(Box<SlaveNode>),
}

/// One robot process.
pub struct RobotProcess {
    node: NodeKind,
    sender: u32,
    role: String,
    scenario: Scenario,
    layout: TraceLayout,
    ports: RobotPorts,
    row: Vec<f64>,
    trace: Option<RowSink>,
    /// Column tag of the trace header (`m`, `s<i>`).
    tag: String,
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
}

impl RobotProcess {
    /// Sets up robot `sender` (0 master, i ≥ 1 slave i) from the flags.
    pub fn new(args: &ProcessArgs, sender: u32) -> Result<Self, ProcessError> {
        let scenario = args
            .scenario
            .load()
            .map_err(|e| ProcessError::BadInput(e.to_string()))?;
        let n = scenario.n_slaves();
        if sender as usize > n {
            return Err(ProcessError::BadInput(format!(
                "--id {sender} is out of range: the scenario has {n} slaves (allowed: 1..={n})"
            )));
        }
        check_testbed_limits(&scenario)?;
        let (node, role) = if sender == SENDER_MASTER {
            (
                NodeKind::Master(Box::new(MasterNode::new(&scenario))),
                "master".to_string(),
            )
        } else {
            let i = sender as usize - 1;
            (
                NodeKind::Slave(Box::new(SlaveNode::new(&scenario, i))),
                format!("slave{sender}"),
            )
        };
        // A bad prefix is bad input: refuse it before touching shared memory.
        crate::ipc::ServiceNames::new(&args.prefix)?;
        cleanup_dead_nodes();
        let ports = RobotPorts::open(&args.prefix, n, sender, args.transport.transport())?;
        std::fs::create_dir_all(&args.out)
            .map_err(|e| ProcessError::Io(format!("cannot create {}: {e}", args.out.display())))?;
        let layout = TraceLayout {
            dof: scenario.dof,
            slaves: n,
            task: 2,
        };
        let tag = if sender == SENDER_MASTER {
            "m".to_string()
        } else {
            format!("s{sender}")
        };
        Ok(RobotProcess {
            node,
            sender,
            stats: RobotStats {
                role: role.clone(),
                clock: format!("{:?}", args.clock).to_lowercase(),
                ..RobotStats::default()
            },
            role,
            row: vec![0.0; layout.robot_row_width()],
            layout,
            ports,
            trace: None,
            tag,
            stem: String::new(),
            out: args.out.clone(),
            stop: stop_flag(),
            last_control_seq: 0,
            fingerprint: scenario.fingerprint(),
            jitter: None,
            rt_request: args.rt_request(),
            trace_every: args.trace_every,
            dt_ns: scenario.dt_ns(),
            steps_per_sample: scenario.steps_per_sample(),
            total_steps: scenario.total_steps(),
            scenario,
        })
    }

    fn robot(&self) -> &Robot {
        match &self.node {
            NodeKind::Master(m) => &m.robot,
            NodeKind::Slave(s) => &s.robot,
        }
    }

    fn robot_mut(&mut self) -> &mut Robot {
        match &mut self.node {
            NodeKind::Master(m) => &mut m.robot,
            NodeKind::Slave(s) => &mut s.robot,
        }
    }

    /// Applies a delivery that takes effect at step `step`, as the simulator's step
    /// does with a packet.
    fn apply(&mut self, d: &DeliveryMsg, step: i64) {
        let n = self.scenario.dof;
        let fresh = match &mut self.node {
            NodeKind::Master(m) => {
                m.delivered(
                    step,
                    (0..m.in_average().len()).map(|i| d.members >> i & 1 == 1),
                );
                // slave = 0: no slave was live at s_k; nothing for the master.
                d.slave == 0 || m.receive(d.slave as usize - 1, d.header.k, &d.q[..n])
            }
            NodeKind::Slave(s) => {
                let cut = (d.cut as usize).checked_sub(1);
                if !s.is_for_me(d.flags & MASTER_FRESH != 0, cut) {
                    return;
                }
                s.receive(step, d.header.k, &d.q[..n])
            }
        };
        if fresh {
            self.stats.deliveries += 1;
        } else {
            self.stats.stale_deliveries += 1;
        }
    }

    /// Applies every delivery received so far at step `step`; returns the largest k
    /// seen.
    fn drain_deliveries(&mut self, step: i64) -> Result<Option<u64>, ProcessError> {
        let mut last = None;
        while let Some(d) = self.ports.deliveries.try_recv()? {
            if let Some(j) = self.jitter.as_mut() {
                j.record(TRANSPORT, now_ns() - d.header.send_ns);
            }
            self.apply(&d, step);
            last = Some(d.header.k);
        }
        Ok(last)
    }

    fn link_up(&mut self, step: i64) -> bool {
        match &mut self.node {
            NodeKind::Master(m) => m.link.check(step),
            NodeKind::Slave(s) => s.link.check(step),
        }
    }

    fn link(&self) -> &teleop_common::link::LinkWatch {
        match &self.node {
            NodeKind::Master(m) => &m.link,
            NodeKind::Slave(s) => &s.link,
        }
    }

    fn status(&self, kind: Status, step: i64) -> Result<(), ProcessError> {
        self.ports.status.send(StatusMsg {
            sender: self.sender,
            kind: kind as u32,
            fingerprint: self.fingerprint,
            layout: PAYLOAD_LAYOUT,
            pid: std::process::id(),
            reserved: 0,
            step,
            send_ns: now_ns(),
        })?;
        Ok(())
    }

    fn publish_sample(&mut self, step: i64) -> Result<(), ProcessError> {
        let mut q = [0.0; MAX_DOF];
        let state = &self.robot().plant.state.q;
        q[..state.len()].copy_from_slice(state.as_slice());
        let k = (step / self.steps_per_sample) as u64;
        self.ports.samples.send(SampleMsg {
            header: Header {
                k,
                s_k_ns: step * self.dt_ns,
                send_ns: now_ns(),
                sender: self.sender,
                reserved: 0,
            },
            step,
            dof: self.scenario.dof as u32,
            reserved: 0,
            q,
        })?;
        self.stats.samples += 1;
        Ok(())
    }

    /// One integration step j with a fresh control tick (or, when `hold_torque`, with
    /// the torque held from the last tick: a late loop's arm keeps moving, as a drive
    /// holds its last command, until the link timeout makes the drive hold safely).
    fn run_step(&mut self, j: i64, hold_torque: bool) {
        let t = step_time(j, self.dt_ns);
        if hold_torque && self.link_up(j) {
            self.robot_mut().sense(t);
        } else {
            match &mut self.node {
                NodeKind::Master(m) => m.control(j, t),
                NodeKind::Slave(s) => s.control(j, t),
            }
        }
        self.row[0] = t;
        let (layout, row) = (self.layout, &mut self.row);
        match &self.node {
            NodeKind::Master(m) => m.robot.record(&layout, 1, row),
            NodeKind::Slave(s) => s.robot.record(&layout, 1, row),
        }
        if let Some(sink) = self.trace.as_mut()
            && j % self.trace_every == 0
        {
            sink.push(&self.row);
        }
        if j < self.total_steps {
            let dt = self.dt_ns as f64 * 1e-9;
            self.robot_mut().integrate(t, dt);
        }
        self.stats.steps = j + 1;
    }

    fn next_control(&mut self) -> Result<Option<ControlMsg>, ProcessError> {
        while let Some(c) = self.ports.control.try_recv()? {
            if c.seq > self.last_control_seq {
                self.last_control_seq = c.seq;
                return Ok(Some(c));
            }
        }
        Ok(None)
    }

    fn check_peer(&self, c: &ControlMsg) -> Result<(), ProcessError> {
        if c.layout != PAYLOAD_LAYOUT {
            return Err(ProcessError::Mismatch(format!(
                "the scheduler's payload layout is {:016x}, ours is {PAYLOAD_LAYOUT:016x} (binaries built from different sources)",
                c.layout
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

    /// Joins the session: says hello until the scheduler's Start arrives.
    fn join(&mut self, timeout_s: f64) -> Result<ControlMsg, ProcessError> {
        let deadline = now_ns() + (timeout_s * 1e9) as i64;
        let mut next_hello = 0;
        loop {
            if self.stop.load(Ordering::SeqCst) {
                return Err(ProcessError::Timeout(
                    "stopped before the session started".into(),
                ));
            }
            if let Some(c) = self.next_control()?
                && Command::from_u32(c.command) == Some(Command::Start)
                && (c.target == TARGET_ALL || c.target == self.sender)
            {
                self.check_peer(&c)?;
                return Ok(c);
            }
            let now = now_ns();
            if now >= deadline {
                return Err(ProcessError::Timeout(format!(
                    "{}: no Start from the scheduler within {timeout_s} s (is it running with the same --prefix?)",
                    self.role
                )));
            }
            if now >= next_hello {
                self.status(Status::Hello, 0)?;
                next_hello = now + 50_000_000;
            }
            sleep_for(200_000);
        }
    }

    /// Opens the trace once the session is joined: a restarted robot must not
    /// overwrite what its previous incarnation recorded.
    fn open_trace(&mut self, incarnation: u32) -> Result<(), ProcessError> {
        self.stem = match incarnation {
            0 => self.role.clone(),
            n => format!("{}.r{n}", self.role),
        };
        self.stats.incarnation = incarnation;
        let path = self.out.join(format!("{}.trace.csv", self.stem));
        let trace = RowSink::create(&path, &self.layout.robot_header(&self.tag))
            .map_err(|e| ProcessError::Io(format!("cannot write {}: {e}", path.display())))?;
        self.trace = Some(trace);
        Ok(())
    }

    /// Runs the whole session and writes this process's files.
    pub fn run(mut self, join_timeout: f64) -> Result<(), ProcessError> {
        let (rt, _guard) = crate::rt::apply(&self.role, self.rt_request);
        self.stats.rt = rt;
        let start = self.join(join_timeout)?;
        let lockstep = ClockMode::Lockstep as u32 == start.mode;
        if lockstep && start.incarnation > 0 {
            return Err(ProcessError::Mismatch(
                "a lockstep session cannot be rejoined: it runs event by event with every robot"
                    .into(),
            ));
        }
        self.open_trace(start.incarnation)?;
        let result = match lockstep {
            true => self.run_lockstep(join_timeout),
            false => self.run_realtime(start.epoch_ns, start.incarnation > 0),
        };
        self.stats.ended = match &result {
            Err(ProcessError::LinkLost(_)) => "link-lost",
            _ if self.stats.stopped_early => "stopped",
            _ => "finished",
        }
        .into();
        self.stats.safe_holds = self.link().spans().to_vec();
        let finished = self.finish();
        result.and(finished)
    }

    fn run_lockstep(&mut self, timeout_s: f64) -> Result<(), ProcessError> {
        let mut current = 0;
        let mut applied_through: i64 = -1;
        let timeout_ns = (timeout_s * 1e9) as i64;
        loop {
            // Wait for the next Advance (or Stop), watching the clock only as a
            // watchdog: nothing computed depends on it.
            let waited_from = now_ns();
            let c = loop {
                if self.stop.load(Ordering::SeqCst) {
                    self.stats.stopped_early = true;
                    return Ok(());
                }
                if let Some(c) = self.next_control()? {
                    break c;
                }
                if now_ns() - waited_from > timeout_ns {
                    return Err(ProcessError::Timeout(format!(
                        "{}: lockstep: no word from the scheduler for {timeout_s} s at step {current}",
                        self.role
                    )));
                }
                sleep_for(20_000);
            };
            match Command::from_u32(c.command) {
                Some(Command::Stop) => {
                    self.stats.stopped_early = current <= self.total_steps;
                    return Ok(());
                }
                Some(Command::Advance) => {}
                _ => continue,
            }
            // Every delivery that takes effect at `current` must be applied first.
            let waited_from = now_ns();
            while applied_through < c.deliveries_through {
                if let Some(k) = self.drain_deliveries(current)? {
                    applied_through = applied_through.max(k as i64);
                    continue;
                }
                if now_ns() - waited_from > timeout_ns {
                    return Err(ProcessError::Timeout(format!(
                        "{}: lockstep: delivery k = {} never arrived",
                        self.role, c.deliveries_through
                    )));
                }
                sleep_for(10_000);
            }
            let to = c.to_step.min(self.total_steps + 1);
            for j in current..to {
                self.run_step(j, false);
            }
            current = to;
            if current > self.total_steps {
                self.status(Status::Done, current)?;
                return Ok(());
            }
            if current % self.steps_per_sample == 0 {
                self.publish_sample(current)?;
            } else {
                self.status(Status::Ack, current)?;
            }
        }
    }

    /// The fixed-rate loop from step 0, or, for a robot that `rejoins` a running
    /// session, from the next step, holding safely until its first delivery.
    fn run_realtime(&mut self, epoch_ns: i64, rejoins: bool) -> Result<(), ProcessError> {
        let files = LatencyFiles {
            dir: self.out.clone(),
            role: self.stem.clone(),
        };
        self.jitter = Some(
            JitterRecorder::new(&ROBOT_METRICS, epoch_ns, files)
                .map_err(|e| ProcessError::Io(format!("{}: latency log: {e}", self.stem)))?,
        );
        let mut j = 0;
        if rejoins {
            j = step_at_or_after(now_ns() - epoch_ns + 1_000_000, self.dt_ns)
                .clamp(0, self.total_steps + 1);
            match &mut self.node {
                NodeKind::Master(m) => m.rejoin(j),
                NodeKind::Slave(s) => s.rejoin(j),
            }
        }
        self.stats.first_step = j;
        let grace_steps = (self.scenario.link.grace * 1e9) as i64 / self.dt_ns;
        let mut last_wake = None;
        while j <= self.total_steps {
            let deadline = epoch_ns + j * self.dt_ns;
            sleep_until(deadline);
            let wake = now_ns();
            self.stats.max_wake_latency_ns = self.stats.max_wake_latency_ns.max(wake - deadline);
            if let Some(rec) = self.jitter.as_mut() {
                rec.record(WAKE, wake - deadline);
                if let Some(prev) = last_wake {
                    rec.record(PERIOD, wake - prev);
                }
            }
            last_wake = Some(wake);
            // Woke past later deadlines: integrate through them with the held torque,
            // so that simulated time keeps up with wall time.
            let behind = ((wake - deadline) / self.dt_ns).min(self.total_steps - j);
            if behind > 0 {
                self.stats.overruns += 1;
                for _ in 0..behind {
                    if j % self.steps_per_sample == 0 {
                        self.publish_sample(j)?;
                    }
                    self.run_step(j, true);
                    self.stats.missed_steps += 1;
                    j += 1;
                }
            }
            self.drain_deliveries(j)?;
            if j % self.steps_per_sample == 0 {
                self.publish_sample(j)?;
            }
            self.run_step(j, false);
            if self.link().is_lost() && self.link().lost_for(j) >= grace_steps {
                self.status(Status::Done, j + 1)?;
                return Err(ProcessError::LinkLost(format!(
                    "{}: no link for {} s (the grace period) at t = {} s: held safely, files written",
                    self.stem,
                    self.scenario.link.grace,
                    step_time(j, self.dt_ns)
                )));
            }
            j += 1;
            if let Some(rec) = self.jitter.as_mut() {
                let now = now_ns();
                rec.record(EXEC, now - wake);
                rec.tick(now);
            }
            if self.stop.load(Ordering::SeqCst) {
                self.stats.stopped_early = true;
                break;
            }
            if let Some(c) = self.next_control()?
                && Command::from_u32(c.command) == Some(Command::Stop)
            {
                self.stats.stopped_early = j <= self.total_steps;
                break;
            }
        }
        self.status(Status::Done, j)?;
        Ok(())
    }

    fn finish(&mut self) -> Result<(), ProcessError> {
        let trace = self.trace.take().map(RowSink::finish).transpose();
        if let Some(rec) = self.jitter.take() {
            let summaries = rec
                .finish(now_ns())
                .map_err(|e| ProcessError::Io(format!("{}: latency files: {e}", self.stem)))?;
            for (name, s) in summaries {
                self.stats.latency.insert(name.to_string(), s);
            }
        }
        let path = self.out.join(format!("{}.stats.json", self.stem));
        write_json(&path, &self.stats)?;
        trace.map_err(|e| ProcessError::Io(format!("{}: trace: {e}", self.stem)))?;
        Ok(())
    }
}

/// Writes `value` as pretty JSON to `path`.
pub fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<(), ProcessError> {
    teleop_files::write_json(path, value)
        .map_err(|e| ProcessError::Io(format!("cannot write {}: {e}", path.display())))
}
