//! `teleop-launch soak` (behind `scripts/soak.sh`): one real-time session of
//! --duration seconds while slaves are killed (SIGKILL, then restarted), stalled
//! (SIGSTOP, then SIGCONT) and restarted (SIGTERM, then started again) on a schedule
//! drawn from --seed; with `--faults all` the master is killed (and restarted) and
//! stalled, the scheduler stalled, and one slave's link cut off (one `--outage`,
//! drawn from the seed: the testbed takes one per run), and at the end, 8 s before
//! the session's, the scheduler SIGKILLed. Then it checks that:
//!   - no process hung: every process ends within duration + 60 s (watchdog);
//!   - the scheduler and the master exit 0, and every slave process that was not
//!     killed by the soak exits 0; with `--faults all`, every robot process running
//!     when the scheduler was SIGKILLed holds safely and exits 3 (link lost for the
//!     grace period) within the grace period and the link timeout, plus 1.5 s;
//!   - `teleop check` holds: every grant accounted for, in order, none to a lost
//!     slave, no stale delivery, every rejoin granted again within one RR cycle;
//!   - the resident memory of the long-lived processes (scheduler, master) grows by
//!     less than --rss-bound KiB between 10 s into the run and its end;
//!   - nothing of the run is left in shared memory.
//!
//! Writes DIR/soak.json (the figures and the schedule) and DIR/rss.csv. Exit code: 0
//! when every check holds, 1 when one fails, 2 for bad options, 130/143 after
//! SIGINT/SIGTERM (every process killed, no checks).

use crate::layout::{self, Layout};
use crate::rss::{self, RssGrowth, RssSample};
use crate::schedule::{Action, Fault, Faults, LinkOutage, Plan, Target};
use crate::signal::{self, Signal};
use crate::testbed::{LaunchError, LogNaming, Output, Role, Spec, Testbed};
use serde::Serialize;
use std::collections::BTreeMap;
use std::fmt;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode, ExitStatus};
use std::time::{Duration, Instant};
use teleop_files::stats::SchedulerStats;

/// The name messages start with: the command users type.
const NAME: &str = "soak.sh";
/// Faults stop this long before the end: a restarted slave needs time to join.
const QUIET_END_S: u64 = 10;
/// With `--faults all`, faults stop this long before the end: a stall (at most 3 s)
/// begun before then is over before the scheduler's final SIGKILL.
const QUIET_END_ALL_S: u64 = 12;
/// With `--faults all`, the scheduler is SIGKILLed this long before the end: more
/// than the robots' grace period (5 s in the default scenario) and link timeout
/// (0.3 s), so that a robot that holds safely and exits 3 is told apart from one
/// that runs to its end and exits 0.
const FINAL_KILL_BEFORE_END_S: u64 = 8;
/// Slack on the exit-3 bound after the final kill: the soak polls every 100 ms and a
/// robot writes its files before it exits.
const FINAL_KILL_SLACK_MS: u64 = 1500;

/// The last second faults may start at.
fn quiet_from(set: &Settings) -> u64 {
    let quiet = match set.faults {
        Faults::All => QUIET_END_ALL_S,
        Faults::Slaves => QUIET_END_S,
    };
    set.duration.saturating_sub(quiet)
}
/// Every process ends within this long after the session.
const WATCHDOG_S: u64 = 60;
/// RSS is sampled this often during the session.
const RSS_EVERY_S: u64 = 5;
/// RSS growth is measured from this second on (after start-up allocations).
const RSS_FROM_S: u64 = 10;

/// `teleop-launch soak`: the flags of `scripts/soak.sh`, checked as it checked them.
#[derive(Debug, Clone, clap::Args)]
pub struct SoakArgs {
    /// Seconds of real time, a whole number ≥ 20 (required).
    #[arg(long, value_name = "S", allow_hyphen_values = true)]
    pub duration: Option<String>,
    /// Number of slaves, ≥ 2.
    #[arg(
        long,
        default_value = "3",
        value_name = "N",
        allow_hyphen_values = true
    )]
    pub slaves: String,
    /// rr or tod.
    #[arg(
        long,
        default_value = "rr",
        value_name = "rr|tod",
        allow_hyphen_values = true
    )]
    pub protocol: String,
    /// Seed of the fault schedule.
    #[arg(
        long,
        default_value = "1",
        value_name = "N",
        allow_hyphen_values = true
    )]
    pub seed: String,
    /// Run directory (must be empty or absent; default runs/<prefix>).
    #[arg(long, value_name = "DIR", allow_hyphen_values = true)]
    pub out: Option<PathBuf>,
    /// Bound on the RSS growth of the scheduler and the master (KiB).
    #[arg(
        long,
        default_value = "8192",
        value_name = "KIB",
        allow_hyphen_values = true
    )]
    pub rss_bound: String,
    /// A fault every 2 to S + 1 s.
    #[arg(
        long,
        default_value = "6",
        value_name = "S",
        allow_hyphen_values = true
    )]
    pub every: String,
    /// slaves: fault only the slaves; all: the master (SIGKILL, SIGSTOP) and the
    /// scheduler (SIGSTOP) too, and one slave's link cut off (`--outage`).
    #[arg(
        long,
        default_value = "slaves",
        value_name = "slaves|all",
        allow_hyphen_values = true
    )]
    pub faults: String,
    /// The script's: use the binaries in target/release as they are (no-op here).
    #[arg(long)]
    pub no_build: bool,
}

/// The soak's settings once checked.
#[derive(Debug, Clone, PartialEq)]
pub struct Settings {
    pub duration: u64,
    pub slaves: usize,
    pub protocol: String,
    pub seed: u64,
    pub rss_bound: u64,
    pub every: u64,
    pub faults: Faults,
}

/// Why a soak did not run to its checks.
#[derive(Debug)]
pub enum SoakError {
    /// A flag's value is not allowed (exit 2).
    BadOption(String),
    /// --out has files in it (exit 2).
    OutNotEmpty(PathBuf),
    /// A binary is not built (exit 2).
    MissingBinary(PathBuf),
    /// A file of the run directory could not be written (exit 1).
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
    /// The launcher's own set-up failed (exit 1).
    Setup(std::io::Error),
    /// A process could not be started or waited for (exit 1).
    Launch(LaunchError),
    /// SIGINT or SIGTERM: every process was killed (exit 130 or 143).
    Interrupted(Signal),
}

impl fmt::Display for SoakError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SoakError::BadOption(m) => f.write_str(m),
            SoakError::OutNotEmpty(p) => write!(
                f,
                "--out '{}' is not empty: a soak's checks read every file of its run directory",
                p.display()
            ),
            SoakError::MissingBinary(p) => {
                write!(f, "{} is missing (run without --no-build)", p.display())
            }
            SoakError::Write { path, source } => {
                write!(f, "cannot write {}: {source}", path.display())
            }
            SoakError::Setup(e) => write!(f, "{e}"),
            SoakError::Launch(e) => write!(f, "{e}"),
            SoakError::Interrupted(sig) => {
                write!(
                    f,
                    "{}: stopped; every process of the soak killed",
                    sig.name()
                )
            }
        }
    }
}

impl std::error::Error for SoakError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            SoakError::Write { source, .. } | SoakError::Setup(source) => Some(source),
            SoakError::Launch(e) => Some(e),
            _ => None,
        }
    }
}

impl teleop_cli::ExitStatus for SoakError {
    fn exit_code(&self) -> u8 {
        match self {
            SoakError::BadOption(_) | SoakError::OutNotEmpty(_) | SoakError::MissingBinary(_) => 2,
            SoakError::Write { .. } | SoakError::Setup(_) | SoakError::Launch(_) => 1,
            SoakError::Interrupted(Signal::Int) => 130,
            SoakError::Interrupted(_) => 143,
        }
    }
}

impl From<LaunchError> for SoakError {
    fn from(e: LaunchError) -> SoakError {
        SoakError::Launch(e)
    }
}

fn whole_at_least(value: &str, min: u64) -> Option<u64> {
    if value.is_empty() || !value.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    value.parse().ok().filter(|&v| v >= min)
}

impl SoakArgs {
    /// Checks every flag, in the order soak.sh did, with its messages.
    pub fn settings(&self) -> Result<Settings, SoakError> {
        let bad = |m: String| SoakError::BadOption(m);
        let d = self.duration.as_deref().ok_or_else(|| {
            bad("--duration S is required (seconds of real time, at least 20)".into())
        })?;
        let duration = whole_at_least(d, 20).ok_or_else(|| {
            bad(format!(
                "--duration '{d}': a whole number of seconds ≥ 20 is allowed"
            ))
        })?;
        let slaves = whole_at_least(&self.slaves, 2).ok_or_else(|| {
            bad(format!(
                "--slaves '{}': a whole number ≥ 2 is allowed",
                self.slaves
            ))
        })?;
        if !matches!(self.protocol.as_str(), "rr" | "tod") {
            return Err(bad(format!(
                "--protocol '{}': allowed are rr, tod",
                self.protocol
            )));
        }
        let seed = whole_at_least(&self.seed, 0)
            .ok_or_else(|| bad(format!("--seed '{}': a whole number is allowed", self.seed)))?;
        let rss_bound = whole_at_least(&self.rss_bound, 0).ok_or_else(|| {
            bad(format!(
                "--rss-bound '{}': KiB, a whole number",
                self.rss_bound
            ))
        })?;
        let every = whole_at_least(&self.every, 2).ok_or_else(|| {
            bad(format!(
                "--every '{}': seconds between faults, a whole number ≥ 2",
                self.every
            ))
        })?;
        let faults = match self.faults.as_str() {
            "slaves" => Faults::Slaves,
            "all" => Faults::All,
            f => return Err(bad(format!("--faults '{f}': allowed are slaves, all"))),
        };
        Ok(Settings {
            faults,
            duration,
            slaves: slaves as usize,
            protocol: self.protocol.clone(),
            seed,
            rss_bound,
            every,
        })
    }
}

/// soak.json.
#[derive(Debug, Serialize)]
pub struct SoakReport {
    pub duration_s: u64,
    pub slaves: usize,
    pub protocol: String,
    pub seed: u64,
    pub kills: u64,
    pub stops: u64,
    pub stopped_s: u64,
    pub restarts: u64,
    pub rejoins: usize,
    pub grants: usize,
    pub processes: usize,
    pub hung: usize,
    pub rss_kib: BTreeMap<String, RssGrowth>,
    pub rss_bound_kib: u64,
    pub services_left: usize,
    pub passed: bool,
    /// `--faults`.
    pub faults: Faults,
    /// Faults done, per role (`master`, `scheduler`, `slaves`) and kind (`kill`,
    /// `stop`, `term`, `outage`).
    pub faults_by_role: BTreeMap<String, BTreeMap<String, u64>>,
    /// The link outage given to every process (`--faults all`).
    pub outage: Option<LinkOutage>,
    /// The scheduler's SIGKILL at the end and each robot's exit after it
    /// (`--faults all`).
    pub final_scheduler_kill: Option<FinalKillReport>,
    /// The fault schedule drawn from the seed.
    pub schedule: Vec<Fault>,
}

/// `teleop-launch soak`: the exit code as documented above.
pub fn main(args: SoakArgs) -> ExitCode {
    match soak(args) {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::from(1),
        Err(e) => {
            teleop_cli::say!("{NAME}: {e}");
            ExitCode::from(teleop_cli::ExitStatus::exit_code(&e))
        }
    }
}

/// rss.csv, written as it is sampled.
struct RssLog {
    path: PathBuf,
    csv: csv::Writer<File>,
    samples: Vec<RssSample>,
}

impl RssLog {
    fn create(path: PathBuf) -> Result<RssLog, SoakError> {
        let csv = csv::Writer::from_path(&path).map_err(|e| SoakError::Write {
            path: path.clone(),
            source: e.into(),
        })?;
        Ok(RssLog {
            path,
            csv,
            samples: Vec::new(),
        })
    }

    /// Samples the scheduler and the master (the first two processes) while they run.
    fn sample(&mut self, tb: &mut Testbed, t: u64) -> Result<(), SoakError> {
        for p in tb.procs.iter_mut().take(2) {
            // A process not reaped yet keeps its pid, so /proc/<pid> is still its own.
            if p.status().is_some() {
                continue;
            }
            let Some(rss_kib) = rss::vm_rss_kib(p.pid()) else {
                continue;
            };
            let row = RssSample {
                t,
                role: p.role.to_string(),
                rss_kib,
            };
            let write = self.csv.serialize(&row).map_err(std::io::Error::from);
            write
                .and_then(|()| self.csv.flush())
                .map_err(|source| SoakError::Write {
                    path: self.path.clone(),
                    source,
                })?;
            self.samples.push(row);
        }
        Ok(())
    }
}

/// The figures of the session.
#[derive(Debug, Default)]
struct Counts {
    kills: u64,
    stops: u64,
    stopped_s: u64,
    restarts: u64,
    term_failures: Vec<String>,
    early: Vec<String>,
    by_role: BTreeMap<String, BTreeMap<String, u64>>,
}

impl Counts {
    /// One more fault of `kind` done to `role`.
    fn done(&mut self, role: Target, kind: &str) {
        let role = match role {
            Target::Slave => "slaves",
            Target::Master => "master",
            Target::Scheduler => "scheduler",
        };
        *self
            .by_role
            .entry(role.into())
            .or_default()
            .entry(kind.into())
            .or_default() += 1;
    }
}

/// How a process ended, as soak.sh's figures say it (a number, or the signal).
fn status_text(st: ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (st.code(), st.signal()) {
        (Some(c), _) => c.to_string(),
        (None, Some(s)) => signal::name_of(s),
        (None, None) => st.to_string(),
    }
}

/// The scheduler's final SIGKILL (`--faults all`) and what followed.
struct FinalKill {
    at: Instant,
    at_s: u64,
    /// Indices of the robot processes running at the kill.
    robots: Vec<usize>,
    /// For each, how long after the kill it was seen to have exited.
    exited: Vec<Option<Duration>>,
}

/// What `soak.json` says of the scheduler's final SIGKILL.
#[derive(Debug, Clone, Serialize)]
pub struct FinalKillReport {
    /// Seconds into the session.
    pub at_s: u64,
    /// The bound on each robot's exit after it (s): grace + link timeout + slack.
    pub bound_s: f64,
    /// Each robot process running at the kill.
    pub robots: Vec<FinalKillRobot>,
}

/// One robot process after the scheduler's final SIGKILL.
#[derive(Debug, Clone, Serialize)]
pub struct FinalKillRobot {
    pub robot: String,
    /// Its exit (`3` expected), or `running`.
    pub exit: String,
    /// Seconds from the kill to its exit, to 0.1 s.
    pub after_s: Option<f64>,
}

/// The session with its faults: processes started, faults applied on schedule,
/// RSS sampled; returns whether each process was killed on purpose.
struct Session<'a> {
    tb: Testbed,
    /// Per process, whether the soak ended it on purpose.
    killed: Vec<bool>,
    /// Each role → index of its current process.
    current: BTreeMap<Role, usize>,
    rss: RssLog,
    counts: Counts,
    begin: Instant,
    set: &'a Settings,
    final_kill: Option<FinalKill>,
}

impl Session<'_> {
    fn spawn(&mut self, role: Role) -> Result<usize, SoakError> {
        let i = self.tb.spawn(role)?;
        self.killed.push(false);
        self.current.insert(role, i);
        Ok(i)
    }

    fn now(&self) -> u64 {
        self.begin.elapsed().as_secs()
    }

    fn reap(&mut self, idx: usize) -> Result<ExitStatus, SoakError> {
        let p = &mut self.tb.procs[idx];
        let role = p.role;
        p.child
            .wait()
            .map_err(|source| SoakError::Launch(LaunchError::Wait { role, source }))
    }

    fn apply(&mut self, fault: &Fault, now: u64) -> Result<(), SoakError> {
        let who = match fault.role {
            Target::Slave => Role::Slave(fault.slave),
            Target::Master => Role::Master,
            Target::Scheduler => Role::Scheduler,
        };
        let Some(&idx) = self.current.get(&who) else {
            return Ok(());
        };
        let pid = self.tb.procs[idx].pid();
        let mut action = fault.action;
        if let Some(st) = self.tb.procs[idx].status() {
            // It ended on its own before the session did: a failure to report, and a
            // slave to restart, not a process to signal.
            self.counts.early.push(format!(
                "{} (pid {pid}) exited {} on its own",
                who,
                status_text(st)
            ));
            if who == Role::Scheduler {
                // A session has one scheduler: nothing to restart.
                return Ok(());
            }
            if !matches!(action, Action::Kill { .. }) {
                action = Action::Kill {
                    restart_after_ms: 200,
                };
            }
        }
        let p = &self.tb.procs[idx];
        match action {
            Action::Kill { restart_after_ms } => {
                self.sigkill(idx, fault.role)?;
                std::thread::sleep(Duration::from_millis(restart_after_ms));
                self.spawn(who)?;
                self.counts.restarts += 1;
                teleop_cli::say!(
                    "{NAME}: t = {now} s: SIGKILL {} (pid {pid}), restarted",
                    who
                );
            }
            Action::Stop { stall_s } => {
                p.signal(Signal::Stop)?;
                std::thread::sleep(Duration::from_secs(stall_s));
                self.tb.procs[idx].signal(Signal::Cont)?;
                self.counts.stops += 1;
                self.counts.done(fault.role, "stop");
                self.counts.stopped_s += stall_s;
                teleop_cli::say!(
                    "{NAME}: t = {now} s: SIGSTOP {} (pid {pid}) for {stall_s} s",
                    who
                );
            }
            Action::Term => {
                p.signal(Signal::Term)?;
                let st = match self
                    .tb
                    .wait_until(idx, Instant::now() + Duration::from_secs(5))
                {
                    Some(st) => st,
                    None => {
                        self.counts.term_failures.push(format!(
                            "{} (pid {pid}) still running 5 s after SIGTERM",
                            who
                        ));
                        self.tb.procs[idx].signal(Signal::Kill)?;
                        self.reap(idx)?
                    }
                };
                if !st.success() {
                    self.counts.term_failures.push(format!(
                        "{} (pid {pid}) exited {} after SIGTERM",
                        who,
                        status_text(st)
                    ));
                }
                self.killed[idx] = true;
                self.spawn(who)?;
                self.counts.restarts += 1;
                self.counts.done(fault.role, "term");
                teleop_cli::say!(
                    "{NAME}: t = {now} s: SIGTERM {} (pid {pid}), restarted",
                    who
                );
            }
        }
        Ok(())
    }

    /// The session: faults on schedule until the quiet end, RSS every 5 s.
    fn run(&mut self, schedule: &[Fault]) -> Result<(), SoakError> {
        let quiet_from = quiet_from(self.set);
        let mut next = schedule.iter().peekable();
        let mut next_rss = 0;
        let kill_at = self.set.duration.saturating_sub(FINAL_KILL_BEFORE_END_S);
        while self.now() < self.set.duration {
            interrupted()?;
            self.watch_final_kill();
            let now = self.now();
            if self.set.faults == Faults::All && self.final_kill.is_none() && now >= kill_at {
                self.kill_scheduler(now)?;
                continue;
            }
            if now >= next_rss {
                self.rss.sample(&mut self.tb, now)?;
                next_rss = now + RSS_EVERY_S;
            }
            if let Some(f) = next.next_if(|f| now >= f.at_s) {
                if now < quiet_from {
                    self.apply(f, now)?;
                } else {
                    let quiet = self.set.duration - quiet_from;
                    teleop_cli::say!("{NAME}: t = {now} s: skipped, in the last {quiet} s: {f}");
                }
                continue;
            }
            // After the final kill, robots' exits are timed to 100 ms.
            let nap = if self.final_kill.is_some() { 100 } else { 500 };
            std::thread::sleep(Duration::from_millis(nap));
        }
        Ok(())
    }

    /// The final fault of `--faults all`: SIGKILL the scheduler and note which robot
    /// processes are running, each of which must then exit 3 within the bound.
    fn kill_scheduler(&mut self, now: u64) -> Result<(), SoakError> {
        let Some(&idx) = self.current.get(&Role::Scheduler) else {
            return Ok(());
        };
        let pid = self.tb.procs[idx].pid();
        let robots: Vec<usize> = self
            .current
            .iter()
            .filter(|(role, _)| **role != Role::Scheduler)
            .map(|(_, &i)| i)
            .filter(|&i| self.tb.procs[i].status().is_none())
            .collect();
        if self.tb.procs[idx].status().is_some() {
            // Already gone: reported as ended early by the exit-code check.
            return Ok(());
        }
        self.sigkill(idx, Target::Scheduler)?;
        teleop_cli::say!(
            "{NAME}: t = {now} s: SIGKILL scheduler (pid {pid}), the final fault: {} robot processes must hold safely and exit 3",
            robots.len()
        );
        self.final_kill = Some(FinalKill {
            at: Instant::now(),
            at_s: now,
            exited: vec![None; robots.len()],
            robots,
        });
        Ok(())
    }

    /// SIGKILLs process `idx`, reaps it and counts the kill against `role`.
    fn sigkill(&mut self, idx: usize, role: Target) -> Result<(), SoakError> {
        self.tb.procs[idx].signal(Signal::Kill)?;
        self.reap(idx)?;
        self.killed[idx] = true;
        self.counts.kills += 1;
        self.counts.done(role, "kill");
        Ok(())
    }

    /// The final kill's report, and a failure for each robot that did not hold
    /// safely and exit 3 within `bound` of it.
    fn final_kill_report(&mut self, bound: Duration) -> Option<(FinalKillReport, Vec<String>)> {
        let fk = self.final_kill.as_ref()?;
        let mut held = Vec::new();
        let robots = fk
            .robots
            .iter()
            .zip(&fk.exited)
            .map(|(&i, after)| {
                let p = &mut self.tb.procs[i];
                let st = p.status();
                let exit = st.map_or("running".to_string(), status_text);
                let log = p.log().map(|l| l.display().to_string()).unwrap_or_default();
                match (st.and_then(|x| x.code()), after) {
                    (Some(3), Some(a)) if *a <= bound => {}
                    (Some(3), Some(a)) => held.push(format!(
                        "{}#{i} exited 3 {:.1} s after the scheduler's SIGKILL (bound {:.1} s)",
                        p.role,
                        a.as_secs_f64(),
                        bound.as_secs_f64()
                    )),
                    _ => held.push(format!(
                        "{}#{i} exit {exit} after the scheduler's SIGKILL, not 3 (see {log})",
                        p.role
                    )),
                }
                FinalKillRobot {
                    robot: p.role.to_string(),
                    exit,
                    after_s: after.map(|a| (a.as_secs_f64() * 10.0).round() / 10.0),
                }
            })
            .collect();
        let report = FinalKillReport {
            at_s: fk.at_s,
            bound_s: bound.as_secs_f64(),
            robots,
        };
        Some((report, held))
    }

    /// Notes when each robot running at the final kill has exited.
    fn watch_final_kill(&mut self) {
        let Some(fk) = self.final_kill.as_mut() else {
            return;
        };
        for (slot, &i) in fk.exited.iter_mut().zip(&fk.robots) {
            if slot.is_none() && self.tb.procs[i].status().is_some() {
                *slot = Some(fk.at.elapsed());
            }
        }
    }

    /// Watchdog: every process ends within a minute of the session's end; those that
    /// do not are killed and named.
    fn finish(&mut self) -> Result<Vec<String>, SoakError> {
        let deadline = self.begin + Duration::from_secs(self.set.duration + WATCHDOG_S);
        let mut hung = Vec::new();
        for idx in 0..self.tb.procs.len() {
            while self.tb.procs[idx].status().is_none() && Instant::now() < deadline {
                interrupted()?;
                self.watch_final_kill();
                let t = self.now();
                self.rss.sample(&mut self.tb, t)?;
                std::thread::sleep(Duration::from_millis(100));
            }
            self.watch_final_kill();
            if self.tb.procs[idx].status().is_none() {
                let p = &self.tb.procs[idx];
                hung.push(format!("{} (pid {})", p.role, p.pid()));
                self.tb.kill_hung(idx)?;
            }
        }
        Ok(hung)
    }
}

/// A soak stops on SIGINT or SIGTERM: its checks would be meaningless, and the
/// [`Testbed`]'s drop kills and reaps every process (none is left behind).
fn interrupted() -> Result<(), SoakError> {
    match signal::take_pending().last() {
        Some(&sig) => Err(SoakError::Interrupted(sig)),
        None => Ok(()),
    }
}

fn soak(args: SoakArgs) -> Result<bool, SoakError> {
    let set = args.settings()?;
    let lay = Layout::discover().map_err(SoakError::Setup)?;
    let prefix = layout::default_prefix("soak");
    let out = lay.out_dir(
        args.out.as_deref().filter(|p| !p.as_os_str().is_empty()),
        &prefix,
    );
    if std::fs::read_dir(&out).is_ok_and(|mut d| d.next().is_some()) {
        return Err(SoakError::OutNotEmpty(out));
    }
    std::fs::create_dir_all(&out).map_err(|source| SoakError::Write {
        path: out.clone(),
        source,
    })?;
    for b in ["scheduler", "master", "slave", "teleop"] {
        if !lay.bin(b).is_file() {
            return Err(SoakError::MissingBinary(lay.bin(b)));
        }
    }

    let plan = Plan {
        seed: set.seed,
        slaves: set.slaves,
        every: set.every,
        quiet_from: quiet_from(&set),
        faults: set.faults,
    };
    let schedule = plan.draw();
    let outage = plan.outage();
    teleop_cli::say!(
        "{NAME}: schedule of seed {} ({} faults):",
        set.seed,
        schedule.len()
    );
    for f in &schedule {
        teleop_cli::say!("{NAME}:   {f}");
    }
    if let Some(o) = &outage {
        teleop_cli::say!(
            "{NAME}:   t = {} s to {} s: slave{}'s link cut off (--outage {})",
            o.from_s,
            o.to_s,
            o.slave,
            o.flag()
        );
    }

    // Every process: the default scenario, this protocol and N, a trace row every
    // 100 ms (a 30 min trace at 1 kHz would be gigabytes), no live line.
    let mut flags: Vec<String> = vec![
        "--prefix".into(),
        prefix.clone(),
        "--out".into(),
        out.display().to_string(),
        "--duration".into(),
        set.duration.to_string(),
        "--slaves".into(),
        set.slaves.to_string(),
        "--protocol".into(),
        set.protocol.clone(),
        "--trace-every".into(),
        "100".into(),
        "--quiet".into(),
    ];
    if let Some(o) = &outage {
        flags.extend(["--outage".into(), o.flag()]);
    }
    signal::catch_stop_signals().map_err(SoakError::Setup)?;
    let spec = Spec {
        bin_dir: lay.bin_dir.clone(),
        cwd: Some(lay.root.clone()),
        flags: flags.into_iter().map(Into::into).collect(),
        output: Output::Logs {
            dir: out.clone(),
            naming: LogNaming::RoleAndIndex,
        },
        env: Vec::new(),
        enter: Default::default(),
    };
    let mut s = Session {
        tb: Testbed::new(spec),
        killed: Vec::new(),
        current: BTreeMap::new(),
        rss: RssLog::create(out.join("rss.csv"))?,
        counts: Counts::default(),
        begin: Instant::now(),
        set: &set,
        final_kill: None,
    };
    s.spawn(Role::Scheduler)?;
    s.spawn(Role::Master)?;
    for i in 1..=set.slaves {
        s.spawn(Role::Slave(i))?;
    }
    s.begin = Instant::now();
    teleop_cli::say!(
        "{NAME}: {} s, N = {}, {}, seed {}, prefix {prefix}; run in {}",
        set.duration,
        set.slaves,
        set.protocol,
        set.seed,
        out.display()
    );
    if outage.is_some() {
        s.counts.done(Target::Slave, "outage");
    }
    s.run(&schedule)?;
    let hung = s.finish()?;

    let mut failed = Vec::new();
    if !hung.is_empty() {
        failed.push(format!("hung: {}", hung.join(" ")));
    }
    if !s.counts.term_failures.is_empty() {
        failed.push(format!("SIGTERM: {}", s.counts.term_failures.join(" ")));
    }
    if !s.counts.early.is_empty() {
        failed.push(format!("ended early: {}", s.counts.early.join(" ")));
    }
    // Every robot running at the scheduler's final SIGKILL: exit 3 within the bound.
    let grace = teleop_common::config::Scenario::builtin(teleop_common::config::DEFAULT_SCENARIO)
        .map_or(5.0, |sc| {
            sc.link.grace + f64::from(sc.link.timeout) * sc.sampling
        });
    let bound = Duration::from_secs_f64(grace) + Duration::from_millis(FINAL_KILL_SLACK_MS);
    let (final_kill, held) = s.final_kill_report(bound).unzip();
    let held = held.unwrap_or_default();
    if !held.is_empty() {
        failed.push(format!("safe hold: {}", held.join(" ")));
    }
    let after_kill: Vec<usize> = s
        .final_kill
        .iter()
        .flat_map(|fk| fk.robots.clone())
        .collect();
    let mut bad_exit = Vec::new();
    for (idx, p) in s.tb.procs.iter_mut().enumerate() {
        if s.killed[idx] || after_kill.contains(&idx) {
            continue;
        }
        let st = p.status();
        if !st.is_some_and(|st| st.success()) {
            let how = st.map_or("unknown".to_string(), status_text);
            let log = p.log().map(Path::display);
            let log = log.map(|l| l.to_string()).unwrap_or_default();
            bad_exit.push(format!("{}#{idx} exit {how} (see {log})", p.role));
        }
    }
    if !bad_exit.is_empty() {
        failed.push(format!("exit codes: {}", bad_exit.join(" ")));
    }

    // `scheduler cleanup` removes what dead processes left; then count what is left.
    let cleanup = Command::new(lay.bin("scheduler"))
        .args(["cleanup", "--prefix", &prefix])
        .output()
        .map(|o| String::from_utf8_lossy(&o.stderr).trim_end().to_string())
        .unwrap_or_else(|e| format!("scheduler cleanup: cannot run: {e}"));
    let left = teleop_runtime::transport::services_of_run(&prefix);
    if !left.is_empty() {
        failed.push(format!("leftovers: {}", left.join(" ")));
    }

    let check_path = out.join("check.txt");
    let check_rc = run_check(&lay, &out, &check_path)?;
    teleop_cli::out!(
        "{}",
        std::fs::read_to_string(&check_path).unwrap_or_default()
    );
    if check_rc != Some(0) {
        let rc = check_rc.map_or("signal".to_string(), |c| c.to_string());
        failed.push(format!("teleop check failed (exit {rc})"));
    }

    let growth = rss::growth(&s.rss.samples, RSS_FROM_S);
    for (role, g) in &growth {
        if g.growth >= set.rss_bound as i64 {
            failed.push(format!(
                "{role} RSS grew by {} KiB (bound {} KiB)",
                g.growth, set.rss_bound
            ));
        }
    }

    let grants = std::fs::read_to_string(out.join("grants.csv"))
        .map(|t| t.lines().count().saturating_sub(1))
        .unwrap_or(0);
    // The scheduler's count; after its final SIGKILL (no stats), the restarted
    // processes that left files, each of which joined.
    let rejoins = std::fs::read_to_string(out.join("scheduler.stats.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<SchedulerStats>(&t).ok())
        .map(|st| st.rejoins.len())
        .or_else(|| {
            let dir = teleop_files::run_dir::RunDir::open(&out).ok()?;
            let robots = teleop_common::RobotId::all(set.slaves);
            Some(robots.map(|r| dir.restarts(r).len()).sum())
        })
        .unwrap_or(0);
    let c = &s.counts;
    let report = SoakReport {
        duration_s: set.duration,
        slaves: set.slaves,
        protocol: set.protocol.clone(),
        seed: set.seed,
        kills: c.kills,
        stops: c.stops,
        stopped_s: c.stopped_s,
        restarts: c.restarts,
        rejoins,
        grants,
        processes: s.tb.procs.len(),
        hung: hung.len(),
        rss_kib: growth.clone(),
        rss_bound_kib: set.rss_bound,
        services_left: left.len(),
        passed: failed.is_empty(),
        faults: set.faults,
        faults_by_role: c.by_role.clone(),
        outage,
        final_scheduler_kill: final_kill,
        schedule,
    };
    let json = out.join("soak.json");
    teleop_files::write_json(&json, &report).map_err(|source| SoakError::Write {
        path: json.clone(),
        source,
    })?;

    teleop_cli::say!(
        "{NAME}: {} s: {} kills, {} stops ({} s stalled), {} restarts, {rejoins} rejoins, {grants} grants",
        set.duration,
        c.kills,
        c.stops,
        c.stopped_s,
        c.restarts
    );
    for (role, g) in &growth {
        teleop_cli::say!(
            "{NAME}: {role} RSS {} KiB at 10 s → {} KiB at the end ({} KiB, bound {})",
            g.at_10s,
            g.end,
            g.growth,
            set.rss_bound
        );
    }
    teleop_cli::say!("{NAME}: {cleanup}");
    if !failed.is_empty() {
        for f in &failed {
            teleop_cli::say!("{NAME}: FAILED: {f}");
        }
        return Ok(false);
    }
    teleop_cli::say!("{NAME}: passed; figures in {}", json.display());
    Ok(true)
}

/// `teleop check OUT > check.txt 2>&1`; its exit code (`None` for a signal).
fn run_check(lay: &Layout, out: &Path, check_path: &Path) -> Result<Option<i32>, SoakError> {
    let write_err = |source| SoakError::Write {
        path: check_path.to_path_buf(),
        source,
    };
    let file = File::create(check_path).map_err(write_err)?;
    let err = file.try_clone().map_err(write_err)?;
    let st = Command::new(lay.bin("teleop"))
        .arg("check")
        .arg(out)
        .stdout(file)
        .stderr(err)
        .status()
        .map_err(|source| SoakError::Write {
            path: check_path.to_path_buf(),
            source,
        })?;
    Ok(st.code())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    fn args(extra: &[&str]) -> SoakArgs {
        #[derive(Parser)]
        struct Cli {
            #[command(flatten)]
            soak: SoakArgs,
        }
        let mut argv = vec!["soak"];
        argv.extend(extra);
        Cli::try_parse_from(argv).expect("parse").soak
    }

    /// Defaults as soak.sh had them.
    #[test]
    fn defaults() {
        let s = args(&["--duration", "30"]).settings().expect("ok");
        assert_eq!(
            s,
            Settings {
                duration: 30,
                slaves: 3,
                protocol: "rr".into(),
                seed: 1,
                rss_bound: 8192,
                every: 6,
                faults: Faults::Slaves,
            }
        );
    }

    /// Each bad value is refused naming the flag, the value and what is allowed.
    #[test]
    fn bad_options_are_named() {
        let msg = |a: &[&str]| args(a).settings().expect_err("bad").to_string();
        assert_eq!(
            msg(&[]),
            "--duration S is required (seconds of real time, at least 20)"
        );
        assert_eq!(
            msg(&["--duration", "19"]),
            "--duration '19': a whole number of seconds ≥ 20 is allowed"
        );
        assert_eq!(
            msg(&["--duration", "30", "--slaves", "1"]),
            "--slaves '1': a whole number ≥ 2 is allowed"
        );
        assert_eq!(
            msg(&["--duration", "30", "--protocol", "fifo"]),
            "--protocol 'fifo': allowed are rr, tod"
        );
        assert_eq!(
            msg(&["--duration", "30", "--seed", "-1"]),
            "--seed '-1': a whole number is allowed"
        );
        assert_eq!(
            msg(&["--duration", "30", "--rss-bound", "1.5"]),
            "--rss-bound '1.5': KiB, a whole number"
        );
        assert_eq!(
            msg(&["--duration", "30", "--every", "1"]),
            "--every '1': seconds between faults, a whole number ≥ 2"
        );
        assert_eq!(
            msg(&["--duration", "30", "--faults", "master"]),
            "--faults 'master': allowed are slaves, all"
        );
        let e = args(&["--duration", "x"]).settings().expect_err("bad");
        assert_eq!(teleop_cli::ExitStatus::exit_code(&e), 2);
    }
}
