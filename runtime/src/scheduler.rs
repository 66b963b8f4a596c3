//! The scheduler process runtime: the network between the master and the slaves.
//! At every sampling instant s_k it grants one slave (RR or TOD), and at
//! t_k = s_k + T_k delivers that slave's sample to the master and the master's
//! sample to every slave — the same [`Network`] the reference simulator drives.

use crate::args::ProcessArgs;
use crate::clock::network::{self, Lockstep, NetworkClock, NetworkHost, Realtime, Waited};
use crate::error::ProcessError;
use crate::jitter::JitterRecorder;
use crate::robot::{check_testbed_limits, stop_flag, write_json};
use crate::timing::{now_ns, sleep_for};
use crate::transport::{
    Bell, SchedulerPorts, ServiceNames, alive_nodes, cleanup_dead_nodes, dead_nodes_among,
    node_name, services_of_run,
};
use crate::wire::{
    ClockMode, ControlMsg, DeliveryMsg, MAX_DOF, PAYLOAD_LAYOUT, Receivers, Session, Status,
    StatusMsg,
};
use nalgebra::DVector;
use std::sync::atomic::Ordering;
use teleop_common::RobotId;
use teleop_common::config::Scenario;
use teleop_common::network::{Network, Packet};
use teleop_common::sim::build_network;
use teleop_common::time::step_at_or_after;
use teleop_files::grants::{GrantLog, GrantWriter};
use teleop_files::hdr::LatencyFiles;
use teleop_files::stats::{Refused, Rejoin, SchedulerStats};
use teleop_files::trace::RowSink;

/// Metrics the scheduler records, in [`JitterRecorder`] order.
pub const SCHEDULER_METRICS: [&str; 2] = ["lateness", "transport"];
const LATENESS: usize = 0;
const TRANSPORT: usize = 1;

/// The scheduler of one run.
pub struct Scheduler {
    s: Scenario,
    ports: SchedulerPorts,
    network: Network,
    log: GrantLog,
    /// `grants.csv`, written by its own thread as grants become final.
    grants: GrantWriter,
    grants_path: std::path::PathBuf,
    /// The last step each robot acknowledged (lockstep).
    acks: Vec<i64>,
    stats: SchedulerStats,
    /// Latest sample per robot: (k, q).
    latest: Vec<Option<(u64, [f64; MAX_DOF])>>,
    master_q: DVector<f64>,
    slave_q: Vec<DVector<f64>>,
    seq: u64,
    fingerprint: u64,
    timeout_ns: i64,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    done: Vec<bool>,
    /// pid of each robot's current process, from its hello.
    pids: Vec<u32>,
    /// Processes each robot has had.
    joins: Vec<u32>,
    /// Session epoch (real time), for the Start a rejoining robot gets.
    epoch: i64,
    /// Whether the session has started: a hello from a new process is then a rejoin.
    running: bool,
    /// The session's clock: a robot that rejoins a lockstep session is told so, and
    /// refuses (it cannot catch up event by event).
    mode: ClockMode,
    jitter: Option<JitterRecorder>,
    /// Real time: `samples.csv`, the samples each instant's deliveries carried.
    samples_log: Option<RowSink>,
    /// Its row, reused.
    samples_row: Vec<f64>,
    quiet: bool,
    out: std::path::PathBuf,
    /// The run's `--prefix`, which names its processes' iceoryx2 nodes.
    prefix: String,
    /// Real time: the live view's second, published once a second.
    telemetry: Option<crate::telemetry::Telemetry>,
}

/// How long a refusing scheduler stays after its Stop (ns): robots poll their
/// control port every 0.2 ms while they join.
const REFUSAL_LINGER_NS: i64 = 200_000_000;

fn role_name(sender: u32) -> String {
    RobotId::from_index(sender as usize).name()
}

impl Scheduler {
    fn robots(&self) -> usize {
        self.s.n_slaves() + 1
    }

    /// What every control message of this session carries.
    fn session(&self, mode: ClockMode, epoch_ns: i64) -> Session {
        Session {
            fingerprint: self.fingerprint,
            mode,
            epoch_ns,
            time_base: crate::timing::time_base(),
        }
    }

    /// Answers a robot's clock request, received at `received` on our clock (see
    /// `clock::offset`): t₁ echoed, t₂ = `received`, t₃ = now.
    fn answer_clock(&mut self, m: &StatusMsg, received: i64) -> Result<(), ProcessError> {
        let s = self.session(self.mode, self.epoch);
        let msg = ControlMsg::clock_reply(self.next_seq(), &s, m.sender, m.send_ns, received);
        self.ports.control.send(msg)?;
        Ok(())
    }

    /// The next sequence number.
    fn next_seq(&mut self) -> u64 {
        self.seq += 1;
        self.seq
    }

    fn send_control(&mut self, msg: ControlMsg) -> Result<(), ProcessError> {
        self.ports.control.send(msg)?;
        Ok(())
    }

    fn start(&mut self, mode: ClockMode, epoch_ns: i64) -> Result<(), ProcessError> {
        let msg = ControlMsg::start(self.next_seq(), &self.session(mode, epoch_ns));
        self.send_control(msg)
    }

    fn advance(&mut self, to_step: i64, through: Option<u64>) -> Result<(), ProcessError> {
        let s = self.session(ClockMode::Lockstep, 0);
        let msg = ControlMsg::advance(self.next_seq(), &s, to_step, through);
        self.send_control(msg)
    }

    fn stop_all(&mut self, mode: ClockMode) -> Result<(), ProcessError> {
        let msg = ControlMsg::stop(self.next_seq(), &self.session(mode, self.epoch));
        self.send_control(msg)
    }

    /// A hello during the session: a process we have not seen for this robot is a
    /// restart, and gets its own Start with the session's epoch.
    fn rejoin(&mut self, m: &StatusMsg) -> Result<(), ProcessError> {
        let r = m.sender as usize;
        if self.pids[r] == m.pid {
            // A hello of the current process sent before it saw its Start.
            return Ok(());
        }
        let incarnation = self.joins[r];
        self.joins[r] += 1;
        self.pids[r] = m.pid;
        self.done[r] = false;
        self.stats.rejoins.push(Rejoin {
            robot: role_name(m.sender),
            pid: m.pid,
            incarnation,
            k: self.network.next_k(),
        });
        if !self.quiet {
            teleop_cli::say!(
                "scheduler: {} rejoined (pid {}, incarnation {incarnation})",
                role_name(m.sender),
                m.pid
            );
        }
        let s = self.session(self.mode, self.epoch);
        let robot = RobotId::from_index(r);
        let msg = ControlMsg::rejoin(self.next_seq(), &s, robot, incarnation);
        self.send_control(msg)
    }

    fn check_robot(&self, m: &StatusMsg) -> Result<(), ProcessError> {
        let who = role_name(m.sender);
        if m.layout != PAYLOAD_LAYOUT {
            return Err(ProcessError::Mismatch(format!(
                "{who} (pid {}) was built with payload layout {:016x}, the scheduler with {PAYLOAD_LAYOUT:016x}",
                m.pid, m.layout
            )));
        }
        if m.fingerprint != self.fingerprint {
            return Err(ProcessError::Mismatch(format!(
                "{who} (pid {}) runs scenario fingerprint {:016x}, the scheduler {:016x}: start every process with the same --scenario and overrides",
                m.pid, m.fingerprint, self.fingerprint
            )));
        }
        if m.sender as usize >= self.robots() {
            return Err(ProcessError::Mismatch(format!(
                "{who} is not part of a run with {} slaves",
                self.s.n_slaves()
            )));
        }
        Ok(())
    }

    /// Drains status messages: hellos are checked, acks and done recorded.
    fn take_status(&mut self) -> Result<(), ProcessError> {
        while let Some(m) = self.ports.status.try_recv()? {
            let received = now_ns();
            match self.check_robot(&m) {
                Ok(()) => {}
                // Once the session runs, a stray or misconfigured process (a restart
                // with other overrides, say) must not end it for everyone: it is
                // refused, named once, and ignored.
                Err(e) if self.running => {
                    if !self.stats.refused.iter().any(|r| r.pid == m.pid) {
                        teleop_cli::say!("scheduler: ignoring pid {}: {e}", m.pid);
                        self.stats.refused.push(Refused {
                            pid: m.pid,
                            reason: e.to_string(),
                        });
                        // Told once, by pid: it names both fingerprints and exits 2.
                        let s = self.session(self.mode, self.epoch);
                        let msg = ControlMsg::refusal(self.next_seq(), &s, m.sender, m.pid);
                        self.ports.control.send(msg)?;
                    }
                    continue;
                }
                Err(e) => return Err(e),
            }
            let i = m.sender as usize;
            match m.kind() {
                Some(Status::Ack) => self.acks[i] = self.acks[i].max(m.step),
                Some(Status::Done) => self.done[i] = true,
                Some(Status::Hello) if self.running => self.rejoin(&m)?,
                // A robot restarted during the run estimates its offset too.
                Some(Status::Clock) => self.answer_clock(&m, received)?,
                _ => {}
            }
        }
        Ok(())
    }

    fn take_samples(&mut self) -> Result<(), ProcessError> {
        while let Some(m) = self.ports.samples.try_recv()? {
            if let Some(j) = self.jitter.as_mut() {
                j.record(TRANSPORT, now_ns() - m.header.send_ns);
            }
            if let Some(slot) = self.latest.get_mut(m.header.sender as usize)
                && slot.is_none_or(|(k, _)| m.header.k >= k)
            {
                *slot = Some((m.header.k, m.q));
            }
        }
        Ok(())
    }

    fn has_sample(&self, robot: usize, k: u64) -> bool {
        self.latest[robot].is_some_and(|(kk, _)| kk == k)
    }

    /// Lockstep: whether `robot` is at the event of `step`: it sent its sample of k
    /// (`sample`), or its Ack of the step.
    fn is_there(&self, robot: usize, sample: Option<u64>, step: i64) -> bool {
        match sample {
            Some(k) => self.has_sample(robot, k),
            None => self.acks[robot] >= step,
        }
    }

    /// Before the scheduler exits for a robot it refuses while the session forms:
    /// a Stop carrying the scheduler's fingerprint and layout, so that the refused
    /// robot names both and exits 2 (instead of waiting out its join timeout), and
    /// the others stop waiting. The pause lets them take it before our publisher goes.
    fn refuse_before_start(&mut self) {
        let mode = self.mode;
        // Best effort: the refusal itself is the error this process reports.
        if self.stop_all(mode).is_ok() {
            sleep_for(REFUSAL_LINGER_NS);
        }
    }

    /// A robot that died while the others join would make every process wait out
    /// the join timeout: one that said hello and whose process is gone, or one whose
    /// iceoryx2 node was left dead before its hello (SIGKILLed while starting), ends
    /// the join at once, named.
    fn check_joining_alive(&self, seen: &[bool]) -> Result<(), ProcessError> {
        let gone = |who: String, pid: u32| {
            Err(ProcessError::Timeout(format!(
                "{who} (pid {pid}) died before every robot joined: stopping the run"
            )))
        };
        for (r, pid) in self.pids.iter().enumerate() {
            if seen[r] && process_gone(*pid) {
                return gone(role_name(r as u32), *pid);
            }
        }
        let waiting: Vec<String> = (0..self.robots())
            .filter(|r| !seen[*r])
            .map(|r| node_name(&self.prefix, &role_name(r as u32)))
            .collect();
        if let Some((node, pid)) = dead_nodes_among(&waiting).into_iter().next() {
            let who = node
                .strip_prefix(&format!("{}-", self.prefix))
                .unwrap_or(&node)
                .to_string();
            return gone(who, pid);
        }
        Ok(())
    }

    /// Waits until every robot has said hello.
    fn join(&mut self) -> Result<(), ProcessError> {
        let deadline = now_ns() + self.timeout_ns;
        let mut seen = vec![false; self.robots()];
        // Listing the nodes takes a walk over shared memory: every 50 ms is enough.
        let mut next_check = now_ns();
        while !seen.iter().all(|x| *x) {
            if self.stop.load(Ordering::SeqCst) {
                return Err(ProcessError::Timeout(
                    "stopped before every robot joined".into(),
                ));
            }
            while let Some(m) = self.ports.status.try_recv()? {
                let received = now_ns();
                if let Err(e) = self.check_robot(&m) {
                    self.refuse_before_start();
                    return Err(e);
                }
                if m.kind() == Some(Status::Clock) {
                    self.answer_clock(&m, received)?;
                    continue;
                }
                seen[m.sender as usize] = true;
                self.pids[m.sender as usize] = m.pid;
                self.joins[m.sender as usize] = 1;
            }
            if now_ns() >= next_check {
                self.check_joining_alive(&seen)?;
                next_check = now_ns() + 50_000_000;
            }
            if now_ns() > deadline {
                let missing: Vec<String> = (0..self.robots())
                    .filter(|i| !seen[*i])
                    .map(|i| role_name(i as u32))
                    .collect();
                return Err(ProcessError::Timeout(format!(
                    "robots never joined within {:.1} s: {}",
                    self.timeout_ns as f64 / 1e9,
                    missing.join(", ")
                )));
            }
            sleep_for(1_000_000);
        }
        Ok(())
    }

    /// Builds the sample vectors for instant k and grants it. Robots whose sample
    /// of k is missing are not heard at this instant (see [`teleop_common::link`]).
    fn grant(&mut self, k: u64) {
        let n = self.s.dof;
        let mut missing = false;
        for r in 0..self.robots() {
            let fresh = self.has_sample(r, k);
            if let Some((_, q)) = self.latest[r] {
                let dst = if r == 0 {
                    &mut self.master_q
                } else {
                    &mut self.slave_q[r - 1]
                };
                dst.copy_from_slice(&q[..n]);
            }
            missing |= !fresh;
            self.network.set_heard(r, fresh);
        }
        if missing {
            self.stats.missing_samples += 1;
        }
        let g = self.network.sample(&self.master_q, &self.slave_q);
        self.log.granted(g, self.network.lost());
        if let Some(log) = self.samples_log.as_mut() {
            // The samples the deliveries of k carry, and which instant each was
            // taken at: what `teleop replay` feeds the receivers.
            let row = &mut self.samples_row;
            let sample_k = |r: usize| self.latest[r].map_or(-1.0, |(kk, _)| kk as f64);
            row[0] = k as f64;
            row[1] = sample_k(0);
            row[2] = g.slave.map_or(-1.0, |i| sample_k(i + 1));
            row[3..3 + n].copy_from_slice(self.master_q.as_slice());
            match g.slave {
                Some(i) => row[3 + n..].copy_from_slice(self.slave_q[i].as_slice()),
                None => row[3 + n..].fill(f64::NAN),
            }
            log.push(row);
        }
    }

    fn deliver(&mut self, p: &Packet, apply_step: i64) -> Result<(), ProcessError> {
        let now = now_ns();
        let to_master = DeliveryMsg::from_packet(p, Receivers::Master, apply_step, now);
        self.ports.deliver_master.send(to_master)?;
        let to_slaves = DeliveryMsg::from_packet(p, Receivers::Slaves, apply_step, now);
        self.ports.deliver_slaves.send(to_slaves)?;
        Ok(())
    }

    /// The session's one loop, whatever the clock: at each event, wait as the clock
    /// says, grant the sampling instant if it is one, deliver what is due, and hand
    /// the final grants to the writer.
    fn run_loop(&mut self, clock: &mut dyn NetworkClock) -> Result<(), ProcessError> {
        let h = self.s.sampling_ns();
        let dt_ns = self.s.dt_ns();
        let end = self.s.total_steps() * dt_ns;
        let grace_instants = (self.s.link.grace * 1e9) as i64 / h;
        let mut all_lost = 0_i64;
        let mut k: u64 = 0;
        let mut through: Option<u64> = None;
        let ahead = clock.sends_ahead();
        // The live line, like cyclictest's: delivery lateness in µs this second.
        let mut line = StatusLine::default();
        let mut next_line = self.epoch + 1_000_000_000;
        let mut next_telemetry = next_line + crate::telemetry::PUBLISH_AFTER_NS;
        loop {
            if self.stop.load(Ordering::SeqCst) {
                self.stats.stopped_early = true;
                return Ok(());
            }
            let s_k = k as i64 * h;
            let next_sample = (s_k <= end).then_some((k, s_k));
            // A packet landing after the robots' last step has no one to apply it.
            // Sent ahead, a packet is not an event of its own.
            let next_arrival = match ahead {
                true => None,
                false => self.network.next_arrival_ns().filter(|a| *a <= end),
            };
            let Some(ev) = clock.next_event(next_sample, next_arrival) else {
                break;
            };
            if clock.wait(&ev, through, self)? == Waited::Stopped {
                self.stats.stopped_early = true;
                return Ok(());
            }
            if let Some(k_now) = ev.sample {
                self.grant(k_now);
                k += 1;
                all_lost = match self.network.lost().iter().all(|l| *l) {
                    true => all_lost + 1,
                    false => 0,
                };
                if clock.gives_up_on_lost_link() && all_lost > grace_instants {
                    return Err(ProcessError::LinkLost(format!(
                        "every robot lost for the grace period ({} s) at s_k = {} s",
                        self.s.link.grace,
                        (k as i64 * h) as f64 * 1e-9
                    )));
                }
            }
            // Sent ahead, everything due within the run leaves now; otherwise what is
            // due by now.
            let due = match ahead {
                true => end,
                false => clock.now(&ev),
            };
            while let Some(p) = self.network.pop_arrived(due) {
                // Sent once the robots' last step has come (a late wake at t_k = the
                // end, a stall), a delivery may reach some robots and not others: it
                // is not sent, and is due after the end in grants.csv, not applied
                // at a time no robot ran. In lockstep the time is t_k itself, never
                // later, so every delivery is sent.
                let sent = clock.now(&ev);
                if sent >= end && sent > p.grant.arrival_ns {
                    self.network.recycle(p);
                    continue;
                }
                self.deliver(&p, step_at_or_after(p.grant.arrival_ns, dt_ns))?;
                let sent = clock.now(&ev);
                self.log.sent(p.grant.k, sent);
                if clock.measures_latency() {
                    // Late against when it was meant to leave: at its grant when sent
                    // ahead, at t_k otherwise.
                    let meant = match ahead {
                        true => p.grant.s_k_ns,
                        false => p.grant.arrival_ns,
                    };
                    let late = sent - meant;
                    self.stats.max_delivery_lateness_ns =
                        self.stats.max_delivery_lateness_ns.max(late);
                    line.add(late);
                    if let Some(t) = self.telemetry.as_mut() {
                        t.add_lateness(late);
                    }
                    if let Some(j) = self.jitter.as_mut() {
                        j.record(LATENESS, late);
                    }
                }
                through = Some(p.grant.k);
                self.network.recycle(p);
            }
            NetworkHost::drain_status(self)?;
            self.grants.hand_final(&self.log);
            if clock.measures_latency() {
                let now = now_ns();
                if let Some(j) = self.jitter.as_mut() {
                    j.tick(now);
                }
                if now >= next_line {
                    if !self.quiet {
                        line.print(self.log.records().len());
                    }
                    next_line += 1_000_000_000;
                }
                if now >= next_telemetry {
                    // Read once a second, just before they are published, not at
                    // every event: a take locks the subscriber's state, and each
                    // robot's connection keeps its latest reports (only the latest
                    // counts).
                    self.take_reports();
                    self.publish_telemetry(now, k);
                    next_telemetry += 1_000_000_000;
                }
            }
        }
        clock.finish(through, self)?;
        self.wait_done()
    }

    /// The robots' reports of their last second, into the telemetry's rows.
    fn take_reports(&mut self) {
        let (Some(port), Some(t)) = (self.ports.reports.as_ref(), self.telemetry.as_mut()) else {
            return;
        };
        // A report that cannot be read costs the live view a second, not the run.
        while let Ok(Some(r)) = port.try_recv() {
            t.take_report(&r);
        }
    }

    /// The second that ends at `now`, to whoever reads the telemetry (nobody, often:
    /// the publisher never waits for a reader).
    fn publish_telemetry(&mut self, now: i64, k: u64) {
        let (Some(port), Some(t)) = (self.ports.telemetry.as_ref(), self.telemetry.as_mut()) else {
            return;
        };
        let grants = self.log.records().len() as u64;
        let msg = t.close_second(now - self.epoch, k, grants, self.network.lost());
        let _ = port.send(msg);
    }

    fn finish_jitter(&mut self) -> Result<(), ProcessError> {
        if let Some(rec) = self.jitter.take() {
            let summaries = rec
                .finish(now_ns())
                .map_err(|e| ProcessError::io("scheduler: latency files", e))?;
            for (name, s) in summaries {
                self.stats.latency.insert(name.to_string(), s);
            }
        }
        Ok(())
    }

    /// Waits (bounded) for every robot's Done.
    fn wait_done(&mut self) -> Result<(), ProcessError> {
        let deadline = now_ns() + self.timeout_ns.min(10_000_000_000);
        // Lost, or killed too close to the end for the network to have noticed: a
        // robot whose process is gone will never say Done.
        let mut lost = self.network.lost().to_vec();
        loop {
            for (l, pid) in lost.iter_mut().zip(&self.pids) {
                *l |= process_gone(*pid);
            }
            let waited = self.done.iter().zip(&lost).all(|(d, l)| *d || *l);
            if waited || now_ns() >= deadline || self.stop.load(Ordering::SeqCst) {
                break;
            }
            self.take_status()?;
            sleep_for(1_000_000);
        }
        self.stats.unfinished = (0..self.robots())
            .filter(|r| !self.done[*r] && !lost[*r])
            .map(|r| role_name(r as u32))
            .collect();
        self.stats.lost_at_end = (0..self.robots())
            .filter(|r| lost[*r])
            .map(|r| role_name(r as u32))
            .collect();
        Ok(())
    }
}

impl NetworkHost for Scheduler {
    fn stop_requested(&self) -> bool {
        self.stop.load(Ordering::SeqCst)
    }

    fn drain_samples(&mut self) -> Result<(), ProcessError> {
        self.take_samples()
    }

    fn drain_status(&mut self) -> Result<(), ProcessError> {
        self.take_status()
    }

    /// A lost robot is not waited for.
    fn samples_in(&self, k: u64) -> bool {
        let lost = self.network.lost();
        (0..self.robots()).all(|r| lost[r] || self.has_sample(r, k))
    }

    fn missing(&self, sample: Option<u64>, step: i64) -> Vec<String> {
        (0..self.robots())
            .filter(|r| !self.is_there(*r, sample, step))
            .map(|r| role_name(r as u32))
            .collect()
    }

    fn all_there(&self, sample: Option<u64>, step: i64) -> bool {
        (0..self.robots()).all(|r| self.is_there(r, sample, step))
    }

    fn advance(&mut self, to_step: i64, through: Option<u64>) -> Result<(), ProcessError> {
        Scheduler::advance(self, to_step, through)
    }
}

/// Whether process `pid` has ended (exited, or a zombie not yet reaped); 0 is an
/// unknown pid.
fn process_gone(pid: u32) -> bool {
    if pid == 0 {
        return false;
    }
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        // The state follows the parenthesised command name.
        Ok(stat) => stat
            .rsplit_once(") ")
            .is_some_and(|(_, rest)| rest.starts_with('Z')),
        Err(_) => true,
    }
}

/// Min/Act/Avg/Max of delivery lateness, cyclictest style, over the whole run.
#[derive(Default)]
struct StatusLine {
    count: u64,
    min: i64,
    act: i64,
    sum: i64,
    max: i64,
}

impl StatusLine {
    fn add(&mut self, v: i64) {
        self.min = if self.count == 0 { v } else { self.min.min(v) };
        self.max = self.max.max(v);
        self.act = v;
        self.sum += v;
        self.count += 1;
    }

    fn print(&self, grants: usize) {
        let us = |v: i64| v / 1000;
        let avg = if self.count > 0 {
            self.sum / self.count as i64
        } else {
            0
        };
        teleop_cli::say!(
            "T: scheduler ({:>6}) C: {:>7} lateness µs Min: {:>6} Act: {:>6} Avg: {:>6} Max: {:>6}",
            std::process::id(),
            grants,
            us(self.min),
            us(self.act),
            us(avg),
            us(self.max)
        );
    }
}

/// `scheduler cleanup --prefix P`: removes what dead processes (of any run) left in
/// shared memory and reports what is left of run `prefix`.
pub fn cleanup(prefix: &str) -> Result<(), ProcessError> {
    {
        let cleaned = cleanup_dead_nodes();
        let left = services_of_run(prefix);
        teleop_cli::say!(
            "scheduler cleanup: removed {cleaned} dead node(s); {} iceoryx2 node(s) alive; {} service(s) of prefix {} left",
            alive_nodes(),
            left.len(),
            prefix
        );
        Ok(())
    }
}

/// Runs the scheduler of one run with the process flags `a`, and writes its files.
pub fn run(a: &ProcessArgs) -> Result<(), ProcessError> {
    crate::timing::use_time_base(a.time_base);
    let s = a
        .scenario
        .load()
        .map_err(|e| ProcessError::BadInput(e.to_string()))?;
    check_testbed_limits(&s)?;
    let network = build_network(&s).map_err(|e| ProcessError::BadInput(e.to_string()))?;
    // A bad prefix is bad input: refuse it before touching shared memory.
    ServiceNames::new(&a.prefix)?;
    cleanup_dead_nodes();
    // What the machine offers a real-time loop, once, before the loop and before the
    // real-time set-up (whose mlockall the probe's munlockall would undo).
    let machine = crate::doctor::probe();
    let place = crate::rt::Place::Scheduler {
        robots: s.n_slaves() + 1,
    };
    let (rt, _rt_guard) = crate::rt::apply("scheduler", a.rt_request(place, s.dt_ns()));
    // Another run's live prefix is refused here, before any port exists (exit 2).
    let mut ports = SchedulerPorts::open(&a.prefix, s.n_slaves(), a.transport)?;
    if a.clock == ClockMode::Realtime {
        // With the other services, before any tunnel of `--netns` starts: a tunnel
        // that saw `reports` first on a robot's host would mirror it here with
        // iceoryx2's default QoS, and our open would be refused.
        ports.open_live(&a.prefix, s.n_slaves())?;
    }
    std::fs::create_dir_all(&a.out)
        .map_err(|e| ProcessError::io(format!("cannot create {}", a.out.display()), e))?;
    let scenario_path = a.out.join("scenario.toml");
    std::fs::write(&scenario_path, s.standalone_toml())
        .map_err(|e| ProcessError::io(format!("cannot write {}", scenario_path.display()), e))?;
    let grants_path = a.out.join("grants.csv");
    let grants = GrantWriter::create(&grants_path)
        .map_err(|e| ProcessError::io(format!("cannot write {}", grants_path.display()), e))?;
    let n = s.n_slaves();
    let mut sch = Scheduler {
        ports,
        network,
        log: GrantLog::with_capacity((s.duration / s.sampling) as usize + 2),
        grants,
        grants_path,
        acks: vec![-1; n + 1],
        stats: SchedulerStats {
            role: "scheduler".into(),
            clock: a.clock.name().into(),
            transport: a.transport.name().into(),
            rt,
            machine: Some(Box::new(machine)),
            ..SchedulerStats::default()
        },
        jitter: None,
        samples_log: None,
        samples_row: Vec::new(),
        quiet: a.quiet,
        out: a.out.clone(),
        prefix: a.prefix.clone(),
        telemetry: None,
        latest: vec![None; n + 1],
        master_q: DVector::zeros(s.dof),
        slave_q: vec![DVector::zeros(s.dof); n],
        seq: 0,
        fingerprint: s.fingerprint(),
        timeout_ns: (a.join_timeout * 1e9) as i64,
        stop: stop_flag(),
        done: vec![false; n + 1],
        pids: vec![0; n + 1],
        joins: vec![0; n + 1],
        epoch: 0,
        running: false,
        mode: a.clock,
        s,
    };
    let result = sch.join().and_then(|()| {
        let mut clock: Box<dyn NetworkClock> = match a.clock {
            ClockMode::Lockstep => {
                let bell = Bell::scheduler(
                    &sch.ports.iox_node,
                    &a.prefix,
                    n,
                    a.transport,
                    network::LOCKSTEP_POLL_NS,
                )?;
                sch.start(ClockMode::Lockstep, 0)?;
                bell.ring();
                let (dt, total) = (sch.s.dt_ns(), sch.s.total_steps());
                Box::new(Lockstep::new(dt, total, sch.timeout_ns, bell))
            }
            ClockMode::Realtime => {
                // Leave the robots time to see Start before step 0.
                let epoch = now_ns() + 300_000_000;
                let duration = sch.s.total_steps() * sch.s.dt_ns();
                sch.telemetry = Some(crate::telemetry::Telemetry::new(n + 1, duration));
                sch.start(ClockMode::Realtime, epoch)?;
                sch.epoch = epoch;
                let files = LatencyFiles {
                    dir: sch.out.clone(),
                    role: "scheduler".into(),
                };
                let recorder = JitterRecorder::new(&SCHEDULER_METRICS, epoch, files)
                    .map_err(|e| ProcessError::io("scheduler: latency log", e))?;
                sch.jitter = Some(recorder);
                let path = sch.out.join("samples.csv");
                let header = teleop_files::replay::samples_header(sch.s.dof);
                // A row per instant, each written at once: a killed scheduler loses
                // none that a delivery already carried.
                let log = RowSink::create_with_blocks(&path, &header, 1)
                    .map_err(|e| ProcessError::io(format!("cannot write {}", path.display()), e))?;
                sch.samples_row = vec![0.0; header.len()];
                sch.samples_log = Some(log);
                Box::new(Realtime::new(epoch, sch.s.sampling_ns()))
            }
        };
        sch.running = true;
        sch.run_loop(clock.as_mut())
    });
    if result.is_err() || sch.stats.stopped_early {
        // Tell the robots to flush and leave rather than wait for their timeouts.
        let _ = sch.stop_all(a.clock);
    }
    let jitter = sch.finish_jitter();
    let samples = sch
        .samples_log
        .take()
        .map(RowSink::finish)
        .transpose()
        .map_err(|e| ProcessError::io("scheduler: samples.csv", e));
    sch.stats.grants = sch.log.records().len();
    let Scheduler {
        grants,
        log,
        grants_path,
        stats,
        ..
    } = sch;
    let written = grants
        .finish(&log)
        .map_err(|e| ProcessError::io(format!("cannot write {}", grants_path.display()), e))
        .and_then(|()| write_json(&a.out.join("scheduler.stats.json"), &stats));
    result.and(written).and(jitter).and(samples.map(|_| ()))?;
    if !stats.unfinished.is_empty() {
        return Err(ProcessError::Timeout(format!(
            "robots did not finish: {}",
            stats.unfinished.join(", ")
        )));
    }
    Ok(())
}
