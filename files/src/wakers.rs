//! Who delayed each late wake-up: a robot's `<role>.late.csv` joined with the
//! run's kernel trace (`sched.trace`, `--trace-sched`) on CLOCK_MONOTONIC and the
//! loop thread's id (`loop_tid` of its stats).
//!
//! A late wake-up of latency L woke at W (the loop's read), so its deadline was
//! D = W − L. In the trace its loop thread is woken (`sched_waking`) at T_w and put
//! on a CPU (`sched_switch` to it) at T_s:
//!
//! - T_w − D is spent before the wake-up: the timer firing (`hrtimer_expire_entry`
//!   says when) and the CPU leaving idle, both the host's on a VM. No task of the
//!   guest is in the way: **timer/VM**.
//! - T_s − T_w is the wait on the run queue, behind the tasks the CPU ran
//!   meanwhile (each `sched_switch` on it names the one leaving): the **occupants**.
//!
//! The larger of the two is the wake-up's cause; for the run queue, the class of
//! the occupant that held the CPU longest: **our process** (which role, its loop or
//! a writer thread), the **scheduler spin** (the scheduler's loop, which spins from
//! before s_k), the **load** (`bench.sh`'s busy loops, `stress`, `yes`), a **kernel
//! thread**, or **another process** of the machine. The waker is reported too: for a
//! timer it is whatever the interrupt hit (`<idle>`: the CPU was idle).

use crate::late::LateWake;
use crate::run_dir::{RunDir, RunDirError};
use crate::sched_trace::{self, Event, Kind, Meta, SchedTrace, Task};
use serde::Serialize;
use std::collections::BTreeMap;

/// The trace's times are in µs: events this close to a bound are within it.
const SLACK_NS: i64 = 2_000;
/// A timer fired this long before the waking it caused, at most (same interrupt).
const TIMER_TO_WAKING_NS: i64 = 50_000;

/// The comm of `bench.sh`'s load (its busy loops name themselves so) and of the
/// usual load generators.
pub const LOAD_COMMS: [&str; 4] = ["teleop-load", "stress", "stress-ng", "yes"];

/// Kernel threads by name, where the trace's header does not list them (a trace
/// read without /proc).
const KERNEL_THREAD_PREFIXES: [&str; 14] = [
    "kworker/",
    "ksoftirqd/",
    "rcu_",
    "rcuc/",
    "rcuog/",
    "rcuop/",
    "migration/",
    "kthreadd",
    "irq/",
    "kswapd",
    "kcompactd",
    "khugepaged",
    "jbd2/",
    "cpuhp/",
];

/// What a task is to the run.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Class {
    /// The CPU's idle task (for a waker: the timer interrupted an idle CPU).
    Idle,
    /// A process of the run, by role (`master`, `slave2`, `scheduler`'s writer
    /// threads, `launcher`).
    Ours(String),
    /// The scheduler's loop.
    SchedulerSpin,
    Load,
    KernelThread,
    /// A process that is neither ours nor the load, by comm.
    Other(String),
}

impl Class {
    fn of(meta: &Meta, task: &Task) -> Class {
        if task.pid == 0 {
            return Class::Idle;
        }
        let group = task.tgid.unwrap_or(task.pid);
        let role = meta
            .processes
            .get(&group)
            .or_else(|| meta.processes.get(&task.pid));
        if let Some(role) = role {
            return match role == "scheduler" && task.comm == "scheduler" {
                true => Class::SchedulerSpin,
                false => Class::Ours(role.clone()),
            };
        }
        if meta.kernel_threads.contains(&task.pid)
            || KERNEL_THREAD_PREFIXES
                .iter()
                .any(|p| task.comm.starts_with(p))
        {
            return Class::KernelThread;
        }
        if LOAD_COMMS
            .iter()
            .any(|l| task.comm == *l || task.comm.starts_with(&format!("{l}-")))
        {
            return Class::Load;
        }
        Class::Other(task.comm.clone())
    }

    /// As the tables print it.
    pub fn label(&self) -> String {
        match self {
            Class::Idle => "idle".into(),
            Class::Ours(r) => format!("our process ({r})"),
            Class::SchedulerSpin => "scheduler spin".into(),
            Class::Load => "load".into(),
            Class::KernelThread => "kernel thread".into(),
            Class::Other(c) => format!("other process ({c})"),
        }
    }
}

/// Why a wake-up was late.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Cause {
    /// Waited behind another process of the run (role).
    Ours(String),
    SchedulerSpin,
    Load,
    KernelThread,
    /// Waited behind a process of the machine that is not the run's nor the load.
    Other,
    /// The delay is before the wake-up: the timer's delivery, the CPU leaving idle.
    TimerVm,
    /// The loop never slept: its previous cycle ended past this deadline (it was
    /// itself preempted or behind), so there is no wake-up to attribute.
    Behind,
    /// Not in the trace (its buffer overran, or no trace of this wake-up).
    Untraced,
}

impl Cause {
    /// As the tables print it.
    pub fn label(&self) -> String {
        match self {
            Cause::Ours(r) => format!("our process ({r})"),
            c => c.family().into(),
        }
    }

    /// The cause of a wait behind an occupant of this class.
    fn behind(class: &Class) -> Cause {
        match class {
            Class::Idle => Cause::TimerVm,
            Class::Ours(r) => Cause::Ours(r.clone()),
            Class::SchedulerSpin => Cause::SchedulerSpin,
            Class::Load => Cause::Load,
            Class::KernelThread => Cause::KernelThread,
            Class::Other(_) => Cause::Other,
        }
    }

    /// The cause's family for the tables across runs: every role of ours is one
    /// column, `our process`.
    pub fn family(&self) -> &'static str {
        match self {
            Cause::Ours(_) => "our process",
            Cause::SchedulerSpin => "scheduler spin",
            Cause::Load => "load",
            Cause::KernelThread => "kernel thread",
            Cause::Other => "other process",
            Cause::TimerVm => "timer/VM",
            Cause::Behind => "loop behind",
            Cause::Untraced => "untraced",
        }
    }
}

/// The families in the order the tables list them.
pub const FAMILIES: [&str; 8] = [
    "timer/VM",
    "our process",
    "scheduler spin",
    "load",
    "kernel thread",
    "other process",
    "loop behind",
    "untraced",
];

/// A task that held the robot's CPU while the robot waited, and for how long.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Occupant {
    pub comm: String,
    pub pid: i32,
    pub class: String,
    pub ns: i64,
}

/// One late wake-up, attributed.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Attribution {
    pub role: String,
    pub step: i64,
    pub late_ns: i64,
    /// The task current when the loop was woken (for a timer: the interrupted one).
    pub waker_comm: Option<String>,
    pub waker_pid: Option<i32>,
    pub waker_class: Option<String>,
    /// The sleep timer's firing minus the deadline (ns): the host's delivery.
    pub timer_late_ns: Option<i64>,
    /// The waking minus the deadline (ns).
    pub before_wake_ns: Option<i64>,
    /// The switch to the loop minus its waking (ns): the run-queue wait.
    pub runqueue_ns: Option<i64>,
    /// The CPU it was switched in on.
    pub cpu: Option<i32>,
    /// Who held that CPU meanwhile, longest first.
    pub occupants: Vec<Occupant>,
    pub cause: Cause,
    /// [`Cause::label`].
    pub cause_label: String,
}

fn time_range(events: &[Event], from: i64, to: i64) -> &[Event] {
    let a = events.partition_point(|e| e.ts_ns < from);
    let b = events.partition_point(|e| e.ts_ns <= to);
    &events[a..b.max(a)]
}

/// Attributes one late wake-up against the trace.
pub fn attribute(trace: &SchedTrace, late: &LateWake) -> Attribution {
    let deadline = late.deadline_ns();
    let mut a = Attribution {
        role: late.role.clone(),
        step: late.step,
        late_ns: late.late_ns,
        waker_comm: None,
        waker_pid: None,
        waker_class: None,
        timer_late_ns: None,
        before_wake_ns: None,
        runqueue_ns: None,
        cpu: None,
        occupants: Vec::new(),
        cause: Cause::Untraced,
        cause_label: Cause::Untraced.label(),
    };
    let complete = trace.meta.complete_from_ns().is_none_or(|t| t <= deadline);
    let Some(tid) = late.tid.filter(|_| complete) else {
        return a;
    };
    let events = time_range(&trace.events, deadline - SLACK_NS, late.mono_ns + SLACK_NS);
    let Some(waking) = events
        .iter()
        .rfind(|e| matches!(e.kind, Kind::Waking { pid, .. } if pid == tid))
    else {
        // On a CPU shortly before the deadline but never woken: it did not sleep
        // (its `clock_nanosleep` found the deadline past).
        let before = time_range(
            &trace.events,
            deadline - sched_trace::BEFORE_NS,
            late.mono_ns + SLACK_NS,
        );
        let seen = before.iter().any(|e| {
            e.current.pid == tid
                || matches!(e.kind, Kind::Switch { next_pid, .. } if next_pid == tid)
        });
        if seen {
            a.cause = Cause::Behind;
            a.cause_label = a.cause.label();
        }
        return a;
    };
    let switch_in = events.iter().find(|e| {
        e.ts_ns >= waking.ts_ns
            && matches!(e.kind, Kind::Switch { next_pid, .. } if next_pid == tid)
    });
    let Some(switch_in) = switch_in else {
        // The switch to it is missing (ftrace lost it): a wake-up itself later
        // than half the latency is still the timer's.
        let before = waking.ts_ns - deadline;
        if 2 * before > late.late_ns {
            a.before_wake_ns = Some(before);
            a.cause = Cause::TimerVm;
            a.cause_label = a.cause.label();
        }
        return a;
    };
    let waker = Class::of(&trace.meta, &waking.current);
    a.waker_comm = Some(waking.current.comm.clone());
    a.waker_pid = Some(waking.current.pid);
    a.waker_class = Some(waker.label());
    a.timer_late_ns = time_range(
        &trace.events,
        waking.ts_ns - TIMER_TO_WAKING_NS,
        waking.ts_ns,
    )
    .iter()
    .filter(|e| e.cpu == waking.cpu)
    .filter_map(|e| match e.kind {
        Kind::TimerExpire { now_ns } => Some(now_ns - deadline),
        _ => None,
    })
    .next_back();
    let before = (waking.ts_ns - deadline).max(0);
    let waited = switch_in.ts_ns - waking.ts_ns;
    a.before_wake_ns = Some(before);
    a.runqueue_ns = Some(waited);
    a.cpu = Some(switch_in.cpu);

    // Each switch on the CPU names the task leaving it: it ran since the last one.
    let mut held: BTreeMap<i32, (Task, i64)> = BTreeMap::new();
    let mut from = waking.ts_ns;
    for e in events.iter().filter(|e| {
        e.cpu == switch_in.cpu
            && e.ts_ns > waking.ts_ns
            && e.ts_ns <= switch_in.ts_ns
            && matches!(e.kind, Kind::Switch { .. })
    }) {
        let entry = held
            .entry(e.current.pid)
            .or_insert_with(|| (e.current.clone(), 0));
        entry.1 += e.ts_ns - from;
        from = e.ts_ns;
    }
    let mut occupants: Vec<(Task, Class, i64)> = held
        .into_values()
        .map(|(t, ns)| {
            let c = Class::of(&trace.meta, &t);
            (t, c, ns)
        })
        .collect();
    occupants.sort_by(|x, y| y.2.cmp(&x.2).then(x.0.pid.cmp(&y.0.pid)));
    // The class that held the CPU longest, summed over its tasks.
    let mut by_class: BTreeMap<&Class, i64> = BTreeMap::new();
    for (_, c, ns) in occupants.iter().filter(|o| o.1 != Class::Idle) {
        *by_class.entry(c).or_default() += ns;
    }
    let top = by_class
        .iter()
        .max_by(|x, y| x.1.cmp(y.1).then(y.0.cmp(x.0)))
        .map(|(c, _)| (*c).clone());
    a.cause = match top {
        Some(c) if waited > before => Cause::behind(&c),
        _ => Cause::TimerVm,
    };
    a.cause_label = a.cause.label();
    a.occupants = occupants
        .into_iter()
        .map(|(t, c, ns)| Occupant {
            comm: t.comm,
            pid: t.pid,
            class: c.label(),
            ns,
        })
        .collect();
    a
}

/// A cause's count among a run's late wake-ups.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CauseCount {
    pub cause: String,
    pub count: usize,
    /// Of every late wake-up (%).
    pub share_pct: f64,
}

/// Every late wake-up of a run, attributed, and the counts per cause.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Report {
    pub late: usize,
    /// Those the trace covers.
    pub traced: usize,
    /// By count, largest first.
    pub causes: Vec<CauseCount>,
    pub wake_ups: Vec<Attribution>,
}

impl Report {
    /// The attributions' counts.
    pub fn new(wake_ups: Vec<Attribution>) -> Report {
        let mut counts: BTreeMap<String, usize> = BTreeMap::new();
        for a in &wake_ups {
            *counts.entry(a.cause_label.clone()).or_default() += 1;
        }
        let late = wake_ups.len();
        let mut causes: Vec<CauseCount> = counts
            .into_iter()
            .map(|(cause, count)| CauseCount {
                cause,
                count,
                share_pct: round1(100.0 * count as f64 / late as f64),
            })
            .collect();
        causes.sort_by(|a, b| b.count.cmp(&a.count).then(a.cause.cmp(&b.cause)));
        Report {
            late,
            traced: wake_ups
                .iter()
                .filter(|a| a.cause != Cause::Untraced)
                .count(),
            causes,
            wake_ups,
        }
    }

    /// Per family ([`FAMILIES`]) the share of every late wake-up (%), `NaN` with
    /// none.
    pub fn family_shares(&self) -> [f64; FAMILIES.len()] {
        FAMILIES.map(|f| {
            let n = self
                .wake_ups
                .iter()
                .filter(|a| a.cause.family() == f)
                .count();
            match self.late {
                0 => f64::NAN,
                all => 100.0 * n as f64 / all as f64,
            }
        })
    }
}

/// One decimal, for the JSON people read.
fn round1(v: f64) -> f64 {
    (v * 10.0).round() / 10.0
}

/// Why a run's late wake-ups could not be attributed.
#[derive(Debug)]
pub enum WakersError {
    /// The run has no `sched.trace` (it ran without `--trace-sched`).
    NoTrace(std::path::PathBuf),
    Read(RunDirError),
}

impl std::fmt::Display for WakersError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            WakersError::NoTrace(p) => write!(
                f,
                "{}: no such file (the run was made without --trace-sched)",
                p.display()
            ),
            WakersError::Read(e) => write!(f, "{e}"),
        }
    }
}

impl std::error::Error for WakersError {}

impl From<RunDirError> for WakersError {
    fn from(e: RunDirError) -> Self {
        WakersError::Read(e)
    }
}

/// The run's late wake-ups against its `sched.trace`.
pub fn analyse(dir: &RunDir) -> Result<Report, WakersError> {
    let path = dir.file(sched_trace::FILE);
    let text = match std::fs::read_to_string(&path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(WakersError::NoTrace(path));
        }
        Err(e) => {
            return Err(WakersError::Read(RunDirError::Open {
                file: path,
                source: e,
            }));
        }
    };
    let trace = SchedTrace::parse(&text);
    let late = crate::late::read_all(dir)?;
    Ok(Report::new(
        late.iter().map(|l| attribute(&trace, l)).collect(),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Three late wake-ups of a real run (N = 2, `none`, a compiler of another
    /// user busy on both CPUs), captured with their trace
    /// (`files/fixtures/sched.trace`), and their `<role>.late.csv` lines.
    fn fixture() -> (SchedTrace, [LateWake; 3]) {
        let trace = SchedTrace::parse(include_str!("../fixtures/sched.trace"));
        let late = |role: &str, tid, step, late_ns, runqueue_ns, mono_ns| LateWake {
            role: role.into(),
            tid: Some(tid),
            step,
            late_ns,
            runqueue_ns,
            cpu: 0,
            cpu_before: 0,
            mono_ns,
        };
        (
            trace,
            [
                late("master", 10918, 0, 1_044_349, 970_888, 39_284_556_466_179),
                late("slave2", 10920, 1, 350_493, 323_862, 39_284_556_771_020),
                late("master", 10918, 6, 179_383, 56_419, 39_284_561_599_304),
            ],
        )
    }

    /// The master's step 0 waited 986 µs on the run queue, 800 of them behind
    /// another user's compiler: "other process"; the trace's run-queue wait agrees
    /// with the loop's own schedstat within the trace's µs.
    #[test]
    fn a_wait_behind_another_process() {
        let (t, l) = fixture();
        let a = attribute(&t, &l[0]);
        assert_eq!(a.cause, Cause::Other, "{a:#?}");
        assert_eq!(a.runqueue_ns, Some(986_000));
        assert_eq!(a.before_wake_ns, Some(45_170));
        assert_eq!(a.timer_late_ns, Some(39_943));
        assert_eq!(a.waker_class.as_deref(), Some("other process (opt cgu.12)"));
        assert_eq!(a.occupants[0].comm, "opt cgu.12");
        assert_eq!(a.occupants[0].ns, 26_000 + 799_000);
        assert_eq!(a.occupants[1].class, "our process (slave2)");
        assert!((a.runqueue_ns.unwrap_or(0) - l[0].runqueue_ns).abs() < 20_000);
    }

    /// Slave 2's step 1 waited behind the master's loop and its trace writer (238
    /// µs) more than behind the scheduler's writers or the compiler: "our process
    /// (master)".
    #[test]
    fn a_wait_behind_our_own_process() {
        let (t, l) = fixture();
        let a = attribute(&t, &l[1]);
        assert_eq!(a.cause, Cause::Ours("master".into()), "{a:#?}");
        assert_eq!(a.runqueue_ns, Some(325_000));
        let ours: i64 = a
            .occupants
            .iter()
            .filter(|o| o.class == "our process (master)")
            .map(|o| o.ns)
            .sum();
        assert_eq!(ours, 238_000);
        assert!(
            a.occupants
                .iter()
                .any(|o| o.comm == "grants-writer" && o.class == "our process (scheduler)"),
            "{a:#?}"
        );
    }

    /// The master's step 6: its timer fired 111 µs after the deadline, on a CPU busy
    /// with the compiler (the waker), and the run-queue wait after it was shorter:
    /// "timer/VM".
    #[test]
    fn a_late_timer() {
        let (t, l) = fixture();
        let a = attribute(&t, &l[2]);
        assert_eq!(a.cause, Cause::TimerVm, "{a:#?}");
        assert_eq!(a.timer_late_ns, Some(111_231));
        assert_eq!(a.waker_comm.as_deref(), Some("opt cgu.12"));
        assert_eq!(a.runqueue_ns, Some(58_000));
    }

    /// A wake-up the trace does not cover (before a CPU's buffer overran, or
    /// without the loop's tid) is "untraced", and the report counts it as such.
    #[test]
    fn untraced_and_counted() {
        let (mut t, l) = fixture();
        let mut no_tid = l[2].clone();
        no_tid.tid = None;
        assert_eq!(attribute(&t, &no_tid).cause, Cause::Untraced);
        t.meta.coverage.insert(
            1,
            sched_trace::Coverage {
                oldest_ns: 39_284_560_000_000,
                overrun: 10,
            },
        );
        let r = Report::new(l.iter().map(|x| attribute(&t, x)).collect());
        assert_eq!((r.late, r.traced), (3, 1));
        assert_eq!(r.causes[0].cause, "untraced");
        assert_eq!(r.causes[0].share_pct, 66.7);
        let shares = r.family_shares();
        assert_eq!(shares[0], 100.0 / 3.0, "timer/VM");
        assert_eq!(shares[7], 200.0 / 3.0, "untraced");
    }

    /// Tasks are classed by the run's pids, the scheduler's loop apart from its
    /// writers, the load and kernel threads by name.
    #[test]
    fn classes() {
        let (t, _) = fixture();
        let task = |comm: &str, pid, tgid| Task {
            comm: comm.into(),
            pid,
            tgid,
        };
        let of = |x: Task| Class::of(&t.meta, &x);
        assert_eq!(of(task("swapper/1", 0, None)), Class::Idle);
        assert_eq!(
            of(task("scheduler", 10917, Some(10917))),
            Class::SchedulerSpin
        );
        assert_eq!(
            of(task("trace-writer", 10935, Some(10917))),
            Class::Ours("scheduler".into())
        );
        assert_eq!(of(task("teleop-load", 99, Some(99))), Class::Load);
        assert_eq!(of(task("kworker/0:2", 26995, None)), Class::KernelThread);
        assert_eq!(of(task("sshd", 5, Some(5))), Class::Other("sshd".into()));
    }
}
