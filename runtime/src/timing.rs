//! The real-time clock: the process's time base (CLOCK_MONOTONIC unless
//! `--time-base` says otherwise), absolute-deadline sleeps and timer slack.
//!
//! WaitSet intervals round to whole milliseconds and drop ticks, so every fixed-rate
//! loop sleeps with `clock_nanosleep(TIMER_ABSTIME)` on its own deadlines instead.

use crate::wire::TimeBase;
use std::sync::atomic::{AtomicU32, Ordering};

/// The process's [`TimeBase`] as u32: set once at start, before any time is read.
static TIME_BASE: AtomicU32 = AtomicU32::new(TimeBase::Monotonic as u32);

/// Reads every later time on `base`'s clock. Call it once, before the first
/// [`now_ns`]: times read on two clocks do not compare.
pub fn use_time_base(base: TimeBase) {
    TIME_BASE.store(base as u32, Ordering::Relaxed);
}

/// The process's time base.
pub fn time_base() -> TimeBase {
    TimeBase::try_from(TIME_BASE.load(Ordering::Relaxed)).unwrap_or_default()
}

/// The time base's clock now, in nanoseconds.
pub fn now_ns() -> i64 {
    clock_ns(time_base().clock_id())
}

/// CLOCK_MONOTONIC now (ns), whatever the time base: the clock of a kernel trace
/// (`--trace-sched`'s `mono`).
pub fn monotonic_ns() -> i64 {
    clock_ns(libc::CLOCK_MONOTONIC)
}

/// Clock `id` now, in nanoseconds.
fn clock_ns(id: libc::clockid_t) -> i64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; the clocks passed here
    // (CLOCK_MONOTONIC and the three a time base names) exist on every Linux this
    // runs on.
    unsafe { libc::clock_gettime(id, &mut ts) };
    ts.tv_sec * 1_000_000_000 + ts.tv_nsec
}

/// Sleeps until the time base's clock reaches `deadline_ns` (returns at once if past),
/// resuming after signals so a handler cannot shorten a cycle.
pub fn sleep_until(deadline_ns: i64) {
    let ts = libc::timespec {
        tv_sec: deadline_ns.div_euclid(1_000_000_000),
        tv_nsec: deadline_ns.rem_euclid(1_000_000_000),
    };
    loop {
        // SAFETY: `ts` is a valid timespec; the remainder pointer may be null with
        // TIMER_ABSTIME.
        let rc = unsafe {
            libc::clock_nanosleep(
                time_base().clock_id(),
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        if rc != libc::EINTR {
            return;
        }
    }
}

/// Sleeps for `ns` nanoseconds from now.
pub fn sleep_for(ns: i64) {
    sleep_until(now_ns() + ns);
}

/// Sets this thread's timer slack to 1 ns, so the kernel does not batch our wake-ups
/// (the default slack is 50 µs). Returns whether it took effect.
pub fn set_timer_slack_1ns() -> bool {
    // SAFETY: PR_SET_TIMERSLACK takes an unsigned long; no pointers involved.
    unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0) == 0 }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sleeps_until_the_deadline() {
        let start = now_ns();
        let deadline = start + 2_000_000;
        sleep_until(deadline);
        assert!(now_ns() >= deadline);
        // A past deadline returns at once: no reordering of the clock.
        sleep_until(start);
        assert!(now_ns() >= deadline);
    }
}
