//! Attributing each late wake-up (`--attribute-late`): how much of it the loop
//! spent on the run queue, runnable behind another task (another of our processes,
//! the load, the scheduler's spin, a kernel thread), and whether it woke on another
//! CPU than the one it slept on. What is left of a late wake-up is the timer's
//! delivery and the CPU leaving idle: the host's, on a VM.
//!
//! The loop reads its run-queue wait (`/proc/thread-self/schedstat`, second field,
//! through a file opened once and read with `pread`, no allocation) before every
//! sleep and again after a wake-up later than [`LATE_NS`]: the difference is that
//! wake-up's wait. One read per cycle (about a µs), after the cycle's work, so off
//! the measured wake-up and `exec`; hence opt-in.
//!
//! Each late wake-up also keeps its CLOCK_MONOTONIC time whatever the time base: a
//! kernel trace on the `mono` clock (`--trace-sched`) is joined on it, to name who
//! woke the loop and who held its CPU meanwhile (`teleop_files::wakers`).

use std::os::fd::AsRawFd;

/// A wake-up later than this (ns) is attributed.
pub const LATE_NS: i64 = 100_000;

/// The loop thread's schedstat, read before each sleep.
#[derive(Debug)]
pub struct LateProbe {
    file: std::fs::File,
    buf: [u8; 128],
    wait_before: u64,
    cpu_before: i32,
}

/// What a late wake-up was made of.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Late {
    /// Time runnable but waiting for a CPU between the sleep and the wake-up (ns).
    pub runqueue_ns: u64,
    /// The CPU it woke on.
    pub cpu: i32,
    /// The CPU it slept on.
    pub cpu_before: i32,
    /// CLOCK_MONOTONIC at the probe, right after the wake-up's own read (ns).
    pub mono_ns: i64,
}

impl LateProbe {
    /// Opens the calling thread's schedstat (call it on the loop's thread: the file
    /// is that thread's from then on); `None` where the kernel has none.
    pub fn open() -> Option<Self> {
        let file = std::fs::File::open(crate::rt::SCHEDSTAT).ok()?;
        let mut p = LateProbe {
            file,
            buf: [0; 128],
            wait_before: 0,
            cpu_before: -1,
        };
        p.read_wait()?;
        Some(p)
    }

    /// The run-queue wait so far (ns).
    fn read_wait(&mut self) -> Option<u64> {
        // SAFETY: `buf` is valid for writes of its length; the descriptor is open.
        let n = unsafe {
            libc::pread(
                self.file.as_raw_fd(),
                self.buf.as_mut_ptr().cast(),
                self.buf.len(),
                0,
            )
        };
        let [_, wait, _] = crate::rt::parse_schedstat(self.buf.get(..usize::try_from(n).ok()?)?)?;
        Some(wait)
    }

    /// Before the sleep.
    pub fn before_sleep(&mut self) {
        self.wait_before = self.read_wait().unwrap_or(self.wait_before);
        // SAFETY: no arguments; returns the calling thread's CPU or −1.
        self.cpu_before = unsafe { libc::sched_getcpu() };
    }

    /// After a wake-up `late_ns` after its deadline: its share if it was late.
    pub fn after_wake(&mut self, late_ns: i64) -> Option<Late> {
        if late_ns <= LATE_NS {
            return None;
        }
        let mono_ns = crate::timing::monotonic_ns();
        let wait = self.read_wait()?;
        Some(Late {
            runqueue_ns: wait.saturating_sub(self.wait_before),
            // SAFETY: as in `before_sleep`.
            cpu: unsafe { libc::sched_getcpu() },
            cpu_before: self.cpu_before,
            mono_ns,
        })
    }
}

/// The header of `<role>.late.csv` (its format: `teleop_files::late`).
pub fn header() -> Vec<String> {
    teleop_files::late::header()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A wake-up on time is not attributed; a late one reads a wait of its own.
    #[test]
    fn only_late_wake_ups_are_attributed() {
        let Some(mut p) = LateProbe::open() else {
            return; // no schedstat on this kernel
        };
        p.before_sleep();
        std::thread::sleep(std::time::Duration::from_millis(1));
        assert_eq!(p.after_wake(LATE_NS), None);
        let late = p.after_wake(LATE_NS + 1).expect("a late wake-up");
        assert!(late.cpu >= 0 && late.cpu_before >= 0, "{late:?}");
        assert!(late.mono_ns > 0, "{late:?}");
    }
}
