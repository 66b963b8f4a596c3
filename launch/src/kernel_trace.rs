//! `--trace-sched`: the kernel's scheduler events during a run, for naming who
//! delayed each late wake-up (`teleop late`, `teleop_files::wakers`).
//!
//! An ftrace instance of our own (`/sys/kernel/tracing/instances/teleop-<pid>`):
//! the global tracer and other runs' instances are left alone. On the `mono` clock
//! (the loops' `mono_ns`), with `record-tgid` (a thread's process), a bounded ring
//! buffer per CPU, and the fewest events that answer the question:
//! `sched_waking`/`sched_wakeup` filtered in the kernel to the robots' loops
//! (`comm == "master" || comm == "slave"`), every `sched_switch` (who held a CPU
//! meanwhile cannot be filtered: any task may), and `hrtimer_expire_entry` of
//! sleep timers only (`function == hrtimer_wakeup`). Nothing is read during the
//! run: after it, the buffer is read once and only the events around the late
//! wake-ups are written, as `sched.trace` in the run directory. The instance goes
//! when [`KernelTrace`] is dropped, on every path out of the run (Ctrl-C included:
//! the launcher forwards it and ends normally); one left by a killed launcher is
//! removed by the next ([`remove_stale`]).

use std::collections::BTreeSet;
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use teleop_files::run_dir::RunDir;
use teleop_files::sched_trace::{self, Coverage, Meta, Windows};

/// Where tracefs is mounted.
pub const TRACEFS: &str = "/sys/kernel/tracing";
/// Our instances' names start with this, the launcher's pid after it.
const PREFIX: &str = "teleop-";
/// The ring buffer per CPU is bounded by this (KiB).
const MAX_BUFFER_KB: u64 = 256 * 1024;
/// …and at least this.
const MIN_BUFFER_KB: u64 = 8 * 1024;
/// Bytes a loop's cycle leaves in the buffer: two switches, a waking, a wakeup and
/// its timer (measured: 52 k events for 3 s of N = 2 with a compiler running).
const BYTES_PER_CYCLE: u64 = 400;
/// …and what the rest of the machine leaves per second (switches of other tasks).
const BACKGROUND_BYTES_PER_S: u64 = 2 << 20;

/// An ftrace instance recording a run's scheduler events; removed on drop.
#[derive(Debug)]
pub struct KernelTrace {
    dir: PathBuf,
}

/// The buffer per CPU (KiB) for `loops` 1 kHz loops over `duration_s`.
pub fn buffer_kb(loops: usize, duration_s: f64, cpus: usize) -> u64 {
    let secs = duration_s.max(1.0) + 5.0;
    let bytes = (loops as f64 * 1000.0 * BYTES_PER_CYCLE as f64 + BACKGROUND_BYTES_PER_S as f64)
        * secs
        * 1.5;
    ((bytes / cpus.max(1) as f64 / 1024.0) as u64).clamp(MIN_BUFFER_KB, MAX_BUFFER_KB)
}

fn write(path: &Path, value: &str) -> Result<(), String> {
    std::fs::write(path, value)
        .map_err(|e| format!("cannot write '{value}' to {}: {e}", path.display()))
}

impl KernelTrace {
    /// Creates and starts the instance with `buffer_kb` per CPU; why not, in one
    /// line, where tracefs is absent or not ours to write.
    pub fn start(buffer_kb: u64) -> Result<KernelTrace, String> {
        let root = Path::new(TRACEFS);
        if !root.join("instances").is_dir() {
            return Err(format!("{TRACEFS} is not mounted (tracefs)"));
        }
        let dir = instance_of(std::process::id());
        std::fs::create_dir(&dir)
            .map_err(|e| format!("cannot create the ftrace instance {}: {e}", dir.display()))?;
        // From here on, dropping it removes the instance.
        let t = KernelTrace { dir };
        t.configure(buffer_kb)?;
        Ok(t)
    }

    fn configure(&self, buffer_kb: u64) -> Result<(), String> {
        let d = &self.dir;
        write(&d.join("tracing_on"), "0")?;
        write(&d.join("trace_clock"), "mono")?;
        write(&d.join("buffer_size_kb"), &buffer_kb.to_string())?;
        write(&d.join("options/record-tgid"), "1")?;
        let loops = r#"comm == "master" || comm == "slave""#;
        for e in ["sched_waking", "sched_wakeup"] {
            write(&d.join(format!("events/sched/{e}/filter")), loops)?;
            write(&d.join(format!("events/sched/{e}/enable")), "1")?;
        }
        write(&d.join("events/sched/sched_switch/enable"), "1")?;
        let timer = d.join("events/timer/hrtimer_expire_entry");
        write(&timer.join("filter"), "function.function == hrtimer_wakeup")?;
        write(&timer.join("enable"), "1")?;
        write(&d.join("tracing_on"), "1")
    }

    /// Stops recording (the buffer stays for [`Self::write_excerpt`]).
    pub fn stop(&self) {
        let _ = write(&self.dir.join("tracing_on"), "0");
    }

    /// Each CPU's buffer: its oldest event and how many were overwritten.
    fn coverage(&self) -> std::collections::BTreeMap<i32, Coverage> {
        let mut out = std::collections::BTreeMap::new();
        let Ok(cpus) = std::fs::read_dir(self.dir.join("per_cpu")) else {
            return out;
        };
        for entry in cpus.flatten() {
            let name = entry.file_name().to_string_lossy().into_owned();
            let Some(cpu) = name.strip_prefix("cpu").and_then(|c| c.parse().ok()) else {
                continue;
            };
            let text = std::fs::read_to_string(entry.path().join("stats")).unwrap_or_default();
            let value = |key: &str| {
                text.lines()
                    .find_map(|l| l.strip_prefix(key))
                    .map(str::trim)
                    .map(str::to_string)
            };
            let overrun = value("overrun:").and_then(|v| v.parse().ok()).unwrap_or(0);
            let oldest_ns = value("oldest event ts:")
                .and_then(|v| teleop_files::sched_trace::seconds_ns(&v))
                .unwrap_or(0);
            out.insert(cpu, Coverage { oldest_ns, overrun });
        }
        out
    }

    /// Writes `sched.trace` in the run directory: the header (`processes`: pid →
    /// role; the kernel threads seen; each CPU's coverage), then the events around
    /// every late wake-up of the run. Returns the lines kept and read.
    pub fn write_excerpt(
        &self,
        run: &Path,
        processes: &[(i32, String)],
    ) -> std::io::Result<(usize, usize)> {
        let late = RunDir::open(run)
            .and_then(|d| teleop_files::late::read_all(&d))
            .unwrap_or_default();
        let windows = Windows::new(late.iter().map(|l| (l.deadline_ns(), l.mono_ns)));
        let mut kept = Vec::new();
        let mut read = 0;
        let mut lost = 0;
        if !windows.is_empty() {
            let f = std::fs::File::open(self.dir.join("trace"))?;
            let mut reader = BufReader::with_capacity(1 << 20, f);
            let mut buf = Vec::new();
            // Bytes, not `lines()`: a comm need not be UTF-8.
            while reader.read_until(b'\n', &mut buf)? > 0 {
                read += 1;
                let line = String::from_utf8_lossy(&buf);
                let line = line.trim_end_matches('\n');
                lost += sched_trace::lost_events(line).unwrap_or(0);
                if windows.keeps(line) {
                    kept.push(line.to_string());
                }
                buf.clear();
            }
        }
        let mut meta = Meta {
            processes: processes.iter().cloned().collect(),
            coverage: self.coverage(),
            lost_events: lost,
            ..Meta::default()
        };
        let mut pids = BTreeSet::new();
        for e in kept.iter().filter_map(|l| sched_trace::parse_line(l)) {
            pids.insert(e.current.pid);
        }
        meta.kernel_threads = pids.into_iter().filter(|p| is_kernel_thread(*p)).collect();
        let path = run.join(sched_trace::FILE);
        let mut out = std::io::BufWriter::new(std::fs::File::create(&path)?);
        out.write_all(meta.lines().as_bytes())?;
        for line in &kept {
            writeln!(out, "{line}")?;
        }
        out.flush()?;
        Ok((kept.len(), read))
    }
}

impl Drop for KernelTrace {
    fn drop(&mut self) {
        self.stop();
        // The kernel refuses to remove an instance while one of its files is open;
        // ours are all closed by now.
        let _ = std::fs::remove_dir(&self.dir);
    }
}

/// Whether `pid` is a kernel thread (PF_KTHREAD in `/proc/<pid>/stat`'s flags).
fn is_kernel_thread(pid: i32) -> bool {
    const PF_KTHREAD: u64 = 0x0020_0000;
    if pid <= 0 {
        return false;
    }
    let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
        return false;
    };
    // After the comm's closing parenthesis: state, ppid, pgrp, session, tty_nr,
    // tpgid, flags.
    stat.rsplit_once(") ")
        .and_then(|(_, rest)| rest.split_whitespace().nth(6)?.parse::<u64>().ok())
        .is_some_and(|flags| flags & PF_KTHREAD != 0)
}

/// The instances of launchers no longer alive, removed; their names.
pub fn remove_stale() -> Vec<String> {
    let Ok(entries) = std::fs::read_dir(Path::new(TRACEFS).join("instances")) else {
        return Vec::new();
    };
    let mut removed = Vec::new();
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        let Some(pid) = name
            .strip_prefix(PREFIX)
            .and_then(|p| p.parse::<u32>().ok())
        else {
            continue;
        };
        if pid == std::process::id() || Path::new(&format!("/proc/{pid}")).exists() {
            continue;
        }
        if std::fs::remove_dir(e.path()).is_ok() {
            removed.push(name);
        }
    }
    removed
}

/// The instance a launcher of pid `pid` records in (the tests check it is gone).
pub fn instance_of(pid: u32) -> PathBuf {
    Path::new(TRACEFS)
        .join("instances")
        .join(format!("{PREFIX}{pid}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The buffer grows with the loops and the duration, within its bounds.
    #[test]
    fn buffer_is_sized_and_bounded() {
        let small = buffer_kb(4, 10.0, 2);
        let large = buffer_kb(33, 10.0, 2);
        assert!(small >= MIN_BUFFER_KB && small < large, "{small} {large}");
        assert_eq!(buffer_kb(64, 1e6, 1), MAX_BUFFER_KB);
        assert_eq!(buffer_kb(0, 0.0, 64), MIN_BUFFER_KB);
    }

    /// Our pid 1's kernel-thread flag is off, kthreadd's (pid 2) on.
    #[test]
    fn kernel_threads_by_flag() {
        assert!(!is_kernel_thread(1));
        assert!(!is_kernel_thread(std::process::id() as i32));
        if Path::new("/proc/2/stat").exists()
            && std::fs::read_to_string("/proc/2/comm").is_ok_and(|c| c.trim() == "kthreadd")
        {
            assert!(is_kernel_thread(2));
        }
    }
}
