//! Real-time set-up of a process: scheduling policy, CPU affinity, locked memory and
//! the CPU's wake-up latency. Every step fails soft: a process without the
//! privilege says so in one line and runs on, and the summary records what was in
//! effect, so a latency figure is never read without its conditions.

use teleop_files::stats::RtReport;

/// What `--fifo`, `--cpu`, `--mlockall` and `--dma-latency` asked for.
#[derive(Debug, Clone, Copy, Default)]
pub struct RtRequest {
    /// SCHED_FIFO priority (1–99).
    pub fifo: Option<i32>,
    /// CPU to pin to.
    pub cpu: Option<usize>,
    /// Lock current and future memory (no page faults in the loop).
    pub mlockall: bool,
    /// Hold `/dev/cpu_dma_latency` at 0 µs (no deep C-states).
    pub dma_latency: bool,
}

/// Keeps `/dev/cpu_dma_latency` open (the kernel honours the value while it is).
#[derive(Debug)]
pub struct RtGuard {
    _dma: Option<std::fs::File>,
}

/// Applies `req` to the calling thread and process; prints a line per failure to
/// stderr with `role`.
pub fn apply(role: &str, req: RtRequest) -> (RtReport, RtGuard) {
    let mut report = RtReport {
        policy: "SCHED_OTHER".into(),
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
