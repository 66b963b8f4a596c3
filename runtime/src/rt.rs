//! Real-time set-up of a process: scheduling policy, CPU affinity, locked memory,
//! the CPU's wake-up latency, timer slack and the phase of its loop within the
//! period. Every step fails soft: a process without the privilege says so in one
//! line and runs on, and the stats record what was in effect, so a latency figure
//! is never read without its conditions.
//!
//! A [`RtProfile`] is resolved by each process on its own from its place in the
//! run ([`Place`]) and the CPUs it may use, so that every host of a run lays itself
//! out without a coordinator:
//!
//! | profile | what it asks for | privilege |
//! |---|---|---|
//! | `none` | timer slack 1 ns only (and what `--fifo`, `--cpu`, `--mlockall`, `--dma-latency`, `--stagger` ask) | none |
//! | `soft` | + each process pinned to its CPU, staggered deadlines | none |
//! | `strict` | + SCHED_FIFO ([`ROBOT_PRIORITY`] over [`SCHEDULER_PRIORITY`]), mlockall, `/dev/cpu_dma_latency` 0 | root or CAP_SYS_NICE + CAP_IPC_LOCK |
//!
//! The layout ([`plan`]): robot r (the master r = 0, slave i r = i) of R = N + 1 on
//! CPU `cpus[r mod C]` with its deadlines at phase r·dt/R within the period; the
//! scheduler on the last CPU. Round robin with the phases in order puts the robots
//! of one CPU as far apart in time as the period allows (two per CPU at N = 3: 500
//! µs), which is what `cyclictest -t R -a <cpus> --aligned=dt/R` does too, the
//! floor the bench compares against. Without staggering every robot wakes at the
//! same instant and waits behind the others due then (the latency probe measured
//! 1.4–1.75× even for cyclictest's own threads on one deadline).
//!
//! Priorities, who must preempt whom: a robot's cycle is a few µs every dt and
//! must never wait, so robots are above everything of ours; the scheduler runs
//! once per h and spins (yielding) for up to a quarter of h waiting for the
//! samples after s_k, so it is below the robots (its spin cannot delay a robot on
//! its CPU: the robot preempts it) and above SCHED_OTHER (a background load does
//! not delay the grant). The file writers of both run at SCHED_OTHER on any CPU
//! ([`demote_current_thread`]), off the real-time loop.

use teleop_files::stats::{RtReport, SchedCounters};

/// SCHED_FIFO priority of the robots' loops under `strict`.
pub const ROBOT_PRIORITY: i32 = 2;
/// SCHED_FIFO priority of the scheduler under `strict`: below the robots.
pub const SCHEDULER_PRIORITY: i32 = 1;

/// A real-time profile (`--rt-profile`); see the module documentation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum RtProfile {
    /// What the OS gives; timer slack 1 ns.
    #[default]
    None,
    /// What an unprivileged user can: affinity and staggered deadlines too.
    Soft,
    /// Everything: SCHED_FIFO, mlockall and dma-latency too.
    Strict,
}

impl RtProfile {
    /// The name on the command line and in the stats.
    pub fn name(self) -> &'static str {
        match self {
            RtProfile::None => "none",
            RtProfile::Soft => "soft",
            RtProfile::Strict => "strict",
        }
    }
}

/// A process's place in the run, which the profile lays out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Place {
    /// Robot `index` (master 0, slave i i) of `robots` = N + 1.
    Robot {
        /// 0 for the master, i for slave i.
        index: usize,
        /// N + 1.
        robots: usize,
    },
    /// The scheduler of a run with `robots` = N + 1 robots.
    Scheduler {
        /// N + 1.
        robots: usize,
    },
}

/// What `--rt-profile`, `--fifo`, `--cpu`, `--mlockall`, `--dma-latency` and
/// `--stagger` ask for, resolved for one process.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RtRequest {
    /// The profile it came from.
    pub profile: RtProfile,
    /// SCHED_FIFO priority (1–99).
    pub fifo: Option<i32>,
    /// CPU to pin to.
    pub cpu: Option<usize>,
    /// Lock current and future memory (no page faults in the loop).
    pub mlockall: bool,
    /// Hold `/dev/cpu_dma_latency` at 0 µs (no deep C-states).
    pub dma_latency: bool,
    /// The loop's deadlines are at epoch + j·dt + `phase_ns` (robots; 0 otherwise).
    pub phase_ns: i64,
}

/// The explicit flags, which win over the profile's choices.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RtFlags {
    /// `--fifo`.
    pub fifo: Option<i32>,
    /// `--cpu`.
    pub cpu: Option<usize>,
    /// `--mlockall`.
    pub mlockall: bool,
    /// `--dma-latency`.
    pub dma_latency: bool,
    /// `--stagger`.
    pub stagger: bool,
}

/// Resolves `profile` and `flags` for the process at `place`, with the CPUs `cpus`
/// (ascending; the process's affinity mask at start) and integration step `dt_ns`.
pub fn plan(
    profile: RtProfile,
    flags: RtFlags,
    place: Place,
    cpus: &[usize],
    dt_ns: i64,
) -> RtRequest {
    let laid_out = profile != RtProfile::None;
    let strict = profile == RtProfile::Strict;
    let (cpu, fifo, phase_ns) = match place {
        Place::Robot { index, robots } => {
            let robots = robots.max(1);
            let phase = (index % robots) as i64 * dt_ns / robots as i64;
            (
                (!cpus.is_empty()).then(|| cpus[index % cpus.len()]),
                ROBOT_PRIORITY,
                match laid_out || flags.stagger {
                    true => phase,
                    false => 0,
                },
            )
        }
        Place::Scheduler { .. } => (cpus.last().copied(), SCHEDULER_PRIORITY, 0),
    };
    RtRequest {
        profile,
        fifo: flags.fifo.or(strict.then_some(fifo)),
        cpu: flags.cpu.or(cpu.filter(|_| laid_out)),
        mlockall: flags.mlockall || strict,
        dma_latency: flags.dma_latency || strict,
        phase_ns,
    }
}

/// The CPUs this process may run on (its affinity mask), ascending; empty if the
/// mask cannot be read.
pub fn allowed_cpus() -> Vec<usize> {
    // SAFETY: cpu_set_t is plain data; sched_getaffinity fills at most its size, and
    // CPU_ISSET reads within it for i < CPU_SETSIZE.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        if libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) != 0 {
            return Vec::new();
        }
        (0..libc::CPU_SETSIZE as usize)
            .filter(|&i| libc::CPU_ISSET(i, &set))
            .collect()
    }
}

/// The CPUs the process was allowed before [`apply`] pinned it.
static ALLOWED_AT_START: std::sync::OnceLock<Vec<usize>> = std::sync::OnceLock::new();

/// The writers' set-up (`teleop_files::set_writer_setup`): SCHED_OTHER on the
/// process's CPUs at start.
fn demote_writer() {
    demote_current_thread(ALLOWED_AT_START.get().map_or(&[], Vec::as_slice));
}

/// Puts the calling thread back to SCHED_OTHER on every CPU in `cpus` (the
/// process's at start): a file writer spawned by a real-time thread inherits its
/// policy and CPU, and must neither preempt the loop nor queue behind it.
pub fn demote_current_thread(cpus: &[usize]) {
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: a valid sched_param for the calling thread (pid 0); failure leaves the
    // thread as it was, which is harmless.
    unsafe { libc::sched_setscheduler(0, libc::SCHED_OTHER, &param) };
    if cpus.is_empty() {
        return;
    }
    // SAFETY: as in `apply`; every cpu in `cpus` came from the affinity mask.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        for &c in cpus.iter().filter(|&&c| c < libc::CPU_SETSIZE as usize) {
            libc::CPU_SET(c, &mut set);
        }
        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set);
    }
}

/// The calling thread's schedstat file, which [`thread_counters`] and
/// [`crate::late::LateProbe`] read.
pub const SCHEDSTAT: &str = "/proc/thread-self/schedstat";

/// A schedstat line's three fields: time on a CPU, time waiting on the run queue
/// (both ns) and time slices. Parses bytes in place: the loop's probe reads it
/// into a stack buffer every cycle.
pub fn parse_schedstat(text: &[u8]) -> Option<[u64; 3]> {
    let mut f = text
        .split(|b| b.is_ascii_whitespace())
        .filter(|w| !w.is_empty())
        .map(|w| std::str::from_utf8(w).ok()?.parse::<u64>().ok());
    Some([f.next()??, f.next()??, f.next()??])
}

/// The calling thread's id (`gettid`).
pub fn thread_id() -> i32 {
    // SAFETY: gettid has no preconditions and cannot fail.
    unsafe { libc::gettid() }
}

/// The calling thread's [`SchedCounters`] now, `None` where /proc lacks them.
pub fn thread_counters() -> Option<SchedCounters> {
    let stat = std::fs::read(SCHEDSTAT).ok()?;
    let [run_ns, runqueue_wait_ns, timeslices] = parse_schedstat(&stat)?;
    let sched = std::fs::read_to_string("/proc/thread-self/sched").unwrap_or_default();
    let field = |name: &str| {
        sched
            .lines()
            .find(|l| l.split(':').next().map(str::trim) == Some(name))
            .and_then(|l| l.rsplit(':').next()?.trim().parse::<u64>().ok())
            .unwrap_or(0)
    };
    Some(SchedCounters {
        run_ns,
        runqueue_wait_ns,
        timeslices,
        voluntary_switches: field("nr_voluntary_switches"),
        involuntary_switches: field("nr_involuntary_switches"),
        migrations: field("se.nr_migrations"),
    })
}

/// `after` − `before`, counter by counter.
pub fn counters_since(after: SchedCounters, before: SchedCounters) -> SchedCounters {
    SchedCounters {
        run_ns: after.run_ns.saturating_sub(before.run_ns),
        runqueue_wait_ns: after
            .runqueue_wait_ns
            .saturating_sub(before.runqueue_wait_ns),
        timeslices: after.timeslices.saturating_sub(before.timeslices),
        voluntary_switches: after
            .voluntary_switches
            .saturating_sub(before.voluntary_switches),
        involuntary_switches: after
            .involuntary_switches
            .saturating_sub(before.involuntary_switches),
        migrations: after.migrations.saturating_sub(before.migrations),
    }
}

/// Keeps `/dev/cpu_dma_latency` open (the kernel honours the value while it is).
#[derive(Debug)]
pub struct RtGuard {
    _dma: Option<std::fs::File>,
}

/// Applies `req` to the calling thread and process; prints a line per failure to
/// stderr with `role`.
pub fn apply(role: &str, req: RtRequest) -> (RtReport, RtGuard) {
    let _ = ALLOWED_AT_START.set(allowed_cpus());
    teleop_files::set_writer_setup(demote_writer);
    let mut report = RtReport {
        profile: req.profile.name().into(),
        policy: "SCHED_OTHER".into(),
        phase_ns: req.phase_ns,
        ..RtReport::default()
    };
    let fail = |report: &mut RtReport, what: String| {
        teleop_cli::say!("{role}: {what}; continuing without it");
        report.failures.push(what);
    };
    if let Some(prio) = req.fifo {
        let param = libc::sched_param {
            sched_priority: prio,
        };
        // SAFETY: a valid sched_param for the calling thread (pid 0).
        if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } == 0 {
            report.policy = format!("SCHED_FIFO {prio}");
        } else {
            fail(
                &mut report,
                format!(
                    "SCHED_FIFO {prio} refused: {}",
                    std::io::Error::last_os_error()
                ),
            );
        }
    }
    if let Some(cpu) = req.cpu {
        // SAFETY: cpu_set_t is plain data; CPU_SET stays within it for cpu < CPU_SETSIZE.
        let ok = cpu < libc::CPU_SETSIZE as usize
            && unsafe {
                let mut set: libc::cpu_set_t = std::mem::zeroed();
                libc::CPU_SET(cpu, &mut set);
                libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) == 0
            };
        if ok {
            report.cpu = Some(cpu);
        } else {
            fail(
                &mut report,
                format!(
                    "pinning to CPU {cpu} refused: {}",
                    std::io::Error::last_os_error()
                ),
            );
        }
    }
    if req.mlockall {
        // SAFETY: flags only.
        if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } == 0 {
            report.mlockall = true;
        } else {
            fail(
                &mut report,
                format!("mlockall refused: {}", std::io::Error::last_os_error()),
            );
        }
    }
    let mut dma = None;
    if req.dma_latency {
        use std::io::Write;
        match std::fs::OpenOptions::new()
            .write(true)
            .open("/dev/cpu_dma_latency")
        {
            Ok(mut f) => match f.write_all(&0i32.to_ne_bytes()) {
                Ok(()) => {
                    report.dma_latency_zero = true;
                    dma = Some(f);
                }
                Err(e) => fail(&mut report, format!("/dev/cpu_dma_latency: {e}")),
            },
            Err(e) => fail(&mut report, format!("/dev/cpu_dma_latency: {e}")),
        }
    }
    if crate::timing::set_timer_slack_1ns() {
        report.timer_slack_ns = 1;
    } else {
        // SAFETY: PR_GET_TIMERSLACK takes no pointer.
        report.timer_slack_ns = unsafe { libc::prctl(libc::PR_GET_TIMERSLACK, 0, 0, 0, 0) } as u64;
        fail(&mut report, "timer slack of 1 ns refused".into());
    }
    (report, RtGuard { _dma: dma })
}

#[cfg(test)]
mod tests {
    use super::*;

    const DT: i64 = 1_000_000;

    fn robot(index: usize, robots: usize) -> Place {
        Place::Robot { index, robots }
    }

    /// `strict` lays N = 3 out round robin over two CPUs at phases dt/4 apart, with
    /// the robots above the scheduler, which goes on the last CPU.
    #[test]
    fn strict_lays_out_robots_round_robin_at_their_phases() {
        let f = RtFlags::default();
        let cpus = [0, 1];
        let got: Vec<_> = (0..4)
            .map(|r| plan(RtProfile::Strict, f, robot(r, 4), &cpus, DT))
            .map(|q| (q.cpu, q.phase_ns, q.fifo))
            .collect();
        assert_eq!(
            got,
            [
                (Some(0), 0, Some(2)),
                (Some(1), 250_000, Some(2)),
                (Some(0), 500_000, Some(2)),
                (Some(1), 750_000, Some(2)),
            ]
        );
        let s = plan(
            RtProfile::Strict,
            f,
            Place::Scheduler { robots: 4 },
            &cpus,
            DT,
        );
        assert_eq!((s.cpu, s.fifo, s.phase_ns), (Some(1), Some(1), 0));
        assert!(s.mlockall && s.dma_latency);
        const { assert!(ROBOT_PRIORITY > SCHEDULER_PRIORITY) };
    }

    /// `soft` asks for nothing that needs privilege; `none` for nothing but what the
    /// flags say, which win over any profile.
    #[test]
    fn soft_needs_no_privilege_and_flags_win() {
        let f = RtFlags::default();
        let q = plan(RtProfile::Soft, f, robot(1, 4), &[0, 1], DT);
        assert_eq!((q.fifo, q.mlockall, q.dma_latency), (None, false, false));
        assert_eq!((q.cpu, q.phase_ns), (Some(1), 250_000));
        let q = plan(RtProfile::None, f, robot(3, 4), &[0, 1], DT);
        assert_eq!(q, RtRequest::default());
        let flags = RtFlags {
            fifo: Some(7),
            cpu: Some(0),
            stagger: true,
            ..f
        };
        let q = plan(RtProfile::None, flags, robot(3, 4), &[0, 1], DT);
        assert_eq!((q.fifo, q.cpu, q.phase_ns), (Some(7), Some(0), 750_000));
        let q = plan(RtProfile::Strict, flags, robot(3, 4), &[0, 1], DT);
        assert_eq!((q.fifo, q.cpu), (Some(7), Some(0)));
    }

    /// The counters read from /proc grow with the thread's sleeps.
    #[test]
    fn thread_counters_count_sleeps() {
        let Some(before) = thread_counters() else {
            return; // a kernel without schedstat: nothing to count
        };
        for _ in 0..5 {
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
        let d = counters_since(thread_counters().expect("again"), before);
        assert!(d.voluntary_switches >= 5, "{d:?}");
        assert!(d.timeslices >= 5, "{d:?}");
    }

    /// Every robot's phase lies within the period, in robot order, also at N = 32 on
    /// one CPU.
    #[test]
    fn phases_lie_within_the_period() {
        let f = RtFlags::default();
        let phases: Vec<i64> = (0..33)
            .map(|r| plan(RtProfile::Soft, f, robot(r, 33), &[3], DT).phase_ns)
            .collect();
        assert!(phases.windows(2).all(|w| w[0] < w[1]));
        assert!(phases.iter().all(|&p| (0..DT).contains(&p)));
        assert_eq!(
            plan(RtProfile::Soft, f, robot(32, 33), &[3], DT).cpu,
            Some(3)
        );
    }
}
