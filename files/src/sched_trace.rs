//! `sched.trace` (`--trace-sched`): the kernel's scheduler events around each late
//! wake-up of a run, as ftrace prints them (an instance of our own on the `mono`
//! clock, `record-tgid` on), after a header of `# teleop …` lines the launcher
//! writes: the run's processes, the kernel threads among the tasks seen, and each
//! CPU's buffer coverage. Events kept: `sched_waking`/`sched_wakeup` of the robots'
//! loops (the waker is the event's current task: for a timer, whatever the timer
//! interrupt hit), every `sched_switch` (who held a CPU), and
//! `hrtimer_expire_entry` of sleep timers (`hrtimer_wakeup`: when the timer fired).
//!
//! A line, for instance:
//!
//! ```text
//!       opt cgu.12-10913   (  10803) [000] dNh2. 39284.561537: sched_waking: comm=master pid=10918 prio=120 target_cpu=000
//! ```
//!
//! is the current task's comm (spaces allowed), its pid, its tgid, the CPU, the
//! flags, the time (s, µs resolution), the event and its fields.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;

/// The file's name in the run directory.
pub const FILE: &str = "sched.trace";
/// What a header line starts with.
pub const META: &str = "# teleop ";

/// A task as the trace names it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Task {
    pub comm: String,
    /// The kernel's pid: a thread's id (0: the CPU's idle task).
    pub pid: i32,
    /// Its process (thread group), when the trace recorded it.
    pub tgid: Option<i32>,
}

/// What happened.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Kind {
    /// The CPU went from the current task (`prev`) to `next`.
    Switch { next_comm: String, next_pid: i32 },
    /// The current task (or the interrupt on it) woke `pid`.
    Waking { pid: i32, target_cpu: i32 },
    /// `pid` was put on `target_cpu`'s run queue.
    Wakeup { pid: i32, target_cpu: i32 },
    /// A sleep timer fired; `now_ns` is the timer base's time (CLOCK_MONOTONIC, ns).
    TimerExpire { now_ns: i64 },
}

/// One event of the trace.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Event {
    /// The trace's time (CLOCK_MONOTONIC, ns, at µs resolution).
    pub ts_ns: i64,
    pub cpu: i32,
    /// The task running when it happened (for a switch: the one leaving).
    pub current: Task,
    pub kind: Kind,
}

/// The time of an ftrace line (`39284.561537:`) in ns, from its digits (no float).
fn parse_ts(s: &str) -> Option<i64> {
    seconds_ns(s.strip_suffix(':')?)
}

/// ftrace's `seconds.fraction` (`39284.561537`, as in a line or in `per_cpu/*/stats`)
/// in ns, from its digits (no float).
pub fn seconds_ns(s: &str) -> Option<i64> {
    let (secs, frac) = s.split_once('.')?;
    if frac.is_empty() || frac.len() > 9 || !frac.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    let scale = 10_i64.pow(9 - frac.len() as u32);
    Some(secs.parse::<i64>().ok()? * 1_000_000_000 + frac.parse::<i64>().ok()? * scale)
}

/// After the CPU column of `line` (at byte `at`): the flags, then the time (ns) and
/// the rest (the event and its fields).
fn time_and_rest(line: &str, at: usize) -> Option<(i64, &str)> {
    let rest = line[at..].split_once("] ")?.1.trim_start();
    let (ts, rest) = rest.split_once(' ')?.1.trim_start().split_once(' ')?;
    Some((parse_ts(ts)?, rest))
}

/// The value of `key=` in `fields`, up to `until` (the next key, with its space) or
/// the next space.
fn field<'a>(fields: &'a str, key: &str, until: Option<&str>) -> Option<&'a str> {
    let at = match fields.strip_prefix(key) {
        Some(_) => key.len(),
        None => fields.find(&format!(" {key}"))? + 1 + key.len(),
    };
    let rest = &fields[at..];
    let end = match until {
        Some(u) => rest.find(u)?,
        None => rest.find(' ').unwrap_or(rest.len()),
    };
    Some(&rest[..end])
}

fn number(fields: &str, key: &str) -> Option<i64> {
    field(fields, key, None)?.parse().ok()
}

/// The `[ddd]` CPU column: its byte offset and value.
fn cpu_column(line: &str) -> Option<(usize, i32)> {
    line.match_indices(" [").find_map(|(i, _)| {
        let rest = &line[i + 2..];
        let close = rest.find("] ")?;
        let digits = &rest[..close];
        (!digits.is_empty() && digits.bytes().all(|b| b.is_ascii_digit()))
            .then(|| Some((i, digits.parse().ok()?)))
            .flatten()
    })
}

/// The count of a `CPU:1 [LOST 12 EVENTS]` line of ftrace text.
pub fn lost_events(line: &str) -> Option<u64> {
    let rest = line.split_once("[LOST ")?.1;
    rest.strip_suffix(" EVENTS]")?.parse().ok()
}

/// One line of ftrace text, `None` for a comment, a header line or an event this
/// file does not keep.
pub fn parse_line(line: &str) -> Option<Event> {
    if line.starts_with('#') {
        return None;
    }
    let (at, cpu) = cpu_column(line)?;
    let task = line[..at].trim();
    let (task, tgid) = match task.strip_suffix(')').and_then(|t| t.rsplit_once('(')) {
        Some((t, g)) => (t.trim_end(), g.trim().parse().ok()),
        None => (task, None),
    };
    let (comm, pid) = task.rsplit_once('-')?;
    let mut current = Task {
        comm: comm.trim_start().to_string(),
        pid: pid.parse().ok()?,
        tgid,
    };
    let (ts_ns, rest) = time_and_rest(line, at)?;
    let (name, fields) = rest.split_once(": ").unwrap_or((rest, ""));
    let kind = match name {
        "sched_switch" => {
            // The line's comm is ftrace's cache of names ("<...>" when it lost it);
            // the event's own is exact.
            current.comm = field(fields, "prev_comm=", Some(" prev_pid="))?.to_string();
            Kind::Switch {
                next_comm: field(fields, "next_comm=", Some(" next_pid="))?.to_string(),
                next_pid: number(fields, "next_pid=")? as i32,
            }
        }
        "sched_waking" => Kind::Waking {
            pid: number(fields, "pid=")? as i32,
            target_cpu: number(fields, "target_cpu=")? as i32,
        },
        "sched_wakeup" => Kind::Wakeup {
            pid: number(fields, "pid=")? as i32,
            target_cpu: number(fields, "target_cpu=")? as i32,
        },
        "hrtimer_expire_entry" => Kind::TimerExpire {
            now_ns: number(fields, "now=")?,
        },
        _ => return None,
    };
    Some(Event {
        ts_ns,
        cpu,
        current,
        kind,
    })
}

/// One CPU's ring buffer at the end of the run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Coverage {
    /// Its oldest event still there (CLOCK_MONOTONIC, ns).
    pub oldest_ns: i64,
    /// Events overwritten because the buffer was full (the oldest go first).
    pub overrun: u64,
}

/// The header of `sched.trace`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Meta {
    /// The run's processes by pid: `scheduler`, `master`, `slave<i>`, `launcher`.
    pub processes: BTreeMap<i32, String>,
    /// The tasks of the trace that are kernel threads.
    pub kernel_threads: BTreeSet<i32>,
    /// Per CPU.
    pub coverage: BTreeMap<i32, Coverage>,
    /// Events ftrace said it lost (`[LOST n EVENTS]` lines) anywhere in the run.
    pub lost_events: u64,
}

impl Meta {
    /// The header lines.
    pub fn lines(&self) -> String {
        let mut s = String::new();
        for (pid, role) in &self.processes {
            let _ = writeln!(s, "{META}process {role} {pid}");
        }
        for pid in &self.kernel_threads {
            let _ = writeln!(s, "{META}kthread {pid}");
        }
        for (cpu, c) in &self.coverage {
            let _ = writeln!(
                s,
                "{META}cpu {cpu} oldest_ns {} overrun {}",
                c.oldest_ns, c.overrun
            );
        }
        if self.lost_events > 0 {
            let _ = writeln!(s, "{META}lost {}", self.lost_events);
        }
        s
    }

    /// Reads one header line into `self`; whether it was one.
    fn read_line(&mut self, line: &str) -> bool {
        let Some(rest) = line.strip_prefix(META) else {
            return false;
        };
        let w: Vec<&str> = rest.split_whitespace().collect();
        match w[..] {
            ["process", role, pid] => {
                if let Ok(pid) = pid.parse() {
                    self.processes.insert(pid, role.to_string());
                }
            }
            ["lost", n] => self.lost_events = n.parse().unwrap_or(0),
            ["kthread", pid] => {
                if let Ok(pid) = pid.parse() {
                    self.kernel_threads.insert(pid);
                }
            }
            ["cpu", cpu, "oldest_ns", oldest, "overrun", overrun] => {
                if let (Ok(cpu), Ok(oldest_ns), Ok(overrun)) =
                    (cpu.parse(), oldest.parse(), overrun.parse())
                {
                    self.coverage.insert(cpu, Coverage { oldest_ns, overrun });
                }
            }
            _ => {}
        }
        true
    }

    /// From when every CPU's events are all there: the latest oldest event of a CPU
    /// that overran (nothing was lost after it); `None` when none overran.
    pub fn complete_from_ns(&self) -> Option<i64> {
        self.coverage
            .values()
            .filter(|c| c.overrun > 0)
            .map(|c| c.oldest_ns)
            .max()
    }
}

/// `sched.trace` read back: its header and its events in time order.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SchedTrace {
    pub meta: Meta,
    pub events: Vec<Event>,
}

impl SchedTrace {
    /// Parses the file's text (lines it does not know are skipped).
    pub fn parse(text: &str) -> SchedTrace {
        let mut t = SchedTrace::default();
        for line in text.lines() {
            if t.meta.read_line(line) {
                continue;
            }
            if let Some(e) = parse_line(line) {
                t.events.push(e);
            }
        }
        // ftrace merges the CPUs' buffers in time order; stable, so that a CPU's
        // events of one µs keep their order.
        t.events.sort_by_key(|e| e.ts_ns);
        t
    }
}

/// The time spans around the late wake-ups that an excerpt keeps.
#[derive(Debug, Clone, Default)]
pub struct Windows(Vec<(i64, i64)>);

/// Kept before a late wake-up's deadline: the task that held the CPU then.
pub const BEFORE_NS: i64 = 500_000;
/// Kept after its wake-up: the switch back in, stamped before the loop's read.
pub const AFTER_NS: i64 = 100_000;

impl Windows {
    /// [deadline − [`BEFORE_NS`], wake-up + [`AFTER_NS`]] of each `(deadline, woke)`
    /// (ns), merged.
    pub fn new(spans: impl IntoIterator<Item = (i64, i64)>) -> Windows {
        let mut v: Vec<(i64, i64)> = spans
            .into_iter()
            .map(|(d, w)| (d - BEFORE_NS, w + AFTER_NS))
            .collect();
        v.sort_unstable();
        let mut merged: Vec<(i64, i64)> = Vec::with_capacity(v.len());
        for (a, b) in v {
            match merged.last_mut() {
                Some(last) if a <= last.1 => last.1 = last.1.max(b),
                _ => merged.push((a, b)),
            }
        }
        Windows(merged)
    }

    /// Whether a time (ns) falls in a window.
    pub fn contains(&self, ts_ns: i64) -> bool {
        let i = self.0.partition_point(|w| w.1 < ts_ns);
        self.0.get(i).is_some_and(|w| w.0 <= ts_ns)
    }

    /// Whether an ftrace line is an event in a window.
    pub fn keeps(&self, line: &str) -> bool {
        cpu_column(line)
            .and_then(|(at, _)| time_and_rest(line, at))
            .is_some_and(|(t, _)| self.contains(t))
    }

    /// No window at all.
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Lines captured from a real run parse into their fields: comms with spaces,
    /// the idle task without a tgid, the switch's own prev_comm, the timer's `now`.
    #[test]
    fn real_lines_parse() {
        let e = parse_line("      opt cgu.12-10913   (  10803) [000] dNh2. 39284.561537: sched_waking: comm=master pid=10918 prio=120 target_cpu=000").expect("waking");
        assert_eq!(e.ts_ns, 39_284_561_537_000);
        assert_eq!(e.cpu, 0);
        assert_eq!(
            e.current,
            Task {
                comm: "opt cgu.12".into(),
                pid: 10913,
                tgid: Some(10803)
            }
        );
        assert_eq!(
            e.kind,
            Kind::Waking {
                pid: 10918,
                target_cpu: 0
            }
        );
        let e = parse_line("          <idle>-0       (-------) [000] d..2. 39284.100095: sched_switch: prev_comm=swapper/0 prev_pid=0 prev_prio=120 prev_state=R ==> next_comm=opt cgu.12 next_pid=10913 next_prio=120").expect("switch");
        assert_eq!(e.current.pid, 0);
        assert_eq!(e.current.tgid, None);
        assert_eq!(e.current.comm, "swapper/0");
        assert_eq!(
            e.kind,
            Kind::Switch {
                next_comm: "opt cgu.12".into(),
                next_pid: 10913
            }
        );
        let e = parse_line("       scheduler-10917   (  10917) [001] d.h1. 39284.556441: hrtimer_expire_entry: hrtimer=000000004c682b4e function=hrtimer_wakeup now=39284556441191").expect("timer");
        assert_eq!(
            e.kind,
            Kind::TimerExpire {
                now_ns: 39_284_556_441_191
            }
        );
        assert_eq!(e.cpu, 1);
        assert_eq!(parse_line("# tracer: nop"), None);
        assert_eq!(
            parse_line("  bash-1 (1) [000] d..2. 1.000001: sched_migrate_task: comm=x pid=2"),
            None
        );
        assert_eq!(parse_line("garbage [00x] 1.2: sched_switch:"), None);
        assert_eq!(lost_events("CPU:1 [LOST 12 EVENTS]"), Some(12));
        assert_eq!(lost_events("# tracer: nop"), None);
    }

    /// The header lines read back as written, and only a CPU that overran limits
    /// the coverage.
    #[test]
    fn header_round_trips() {
        let mut m = Meta::default();
        m.processes.insert(7, "master".into());
        m.kernel_threads.insert(15);
        m.lost_events = 4;
        m.coverage.insert(
            0,
            Coverage {
                oldest_ns: 100,
                overrun: 0,
            },
        );
        assert_eq!(m.complete_from_ns(), None);
        m.coverage.insert(
            1,
            Coverage {
                oldest_ns: 200,
                overrun: 3,
            },
        );
        let t = SchedTrace::parse(&m.lines());
        assert_eq!(t.meta, m);
        assert_eq!(t.meta.complete_from_ns(), Some(200));
    }

    /// The windows keep what is within 500 µs before a deadline to 100 µs after the
    /// wake-up, merged, and nothing else.
    #[test]
    fn windows_keep_only_their_spans() {
        let w = Windows::new([(10_000_000, 10_200_000), (10_300_000, 10_400_000)]);
        assert!(!w.contains(9_499_999));
        assert!(w.contains(9_500_000));
        assert!(w.contains(10_250_000), "merged with the next");
        assert!(w.contains(10_500_000));
        assert!(!w.contains(10_500_001));
        let line = |t: &str| {
            format!(
                "  slave-5 (  5) [001] d..2. {t}: sched_switch: prev_comm=slave prev_pid=5 prev_prio=120 prev_state=S ==> next_comm=x next_pid=6 next_prio=120"
            )
        };
        assert!(w.keeps(&line("0.010100")));
        assert!(!w.keeps(&line("0.011000")));
        assert!(!w.keeps("# tracer: nop"));
    }
}
