//! What the machine offers a real-time loop: `teleop doctor --json`, and `machine`
//! in `scheduler.stats.json` (probed once by the scheduler before its loop, by
//! `teleop_runtime::doctor::probe`), so that a latency figure is read with the
//! kernel, clocks, idle states and permissions it was measured on.
//!
//! A value that could not be read is `null` (shown as "unknown"), a list that could
//! not be read is empty; nothing here is ever an error. Every struct reads with its
//! missing fields at their defaults, so a report of another build still parses.
//! [`MachineReport::checks`] holds the verdict of each item for a 1 kHz loop, as the
//! probe judged it.

use serde::{Deserialize, Serialize};

/// The whole report.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct MachineReport {
    /// Release, preemption model, tick, timer resolution.
    pub kernel: Kernel,
    /// The clock the kernel reads time from.
    pub clocksource: Clocksource,
    /// Online, isolated and tickless CPUs.
    pub cpus: Cpus,
    /// Idle states (C-states) and who picks them.
    pub cpuidle: CpuIdle,
    /// Frequency scaling.
    pub cpufreq: CpuFreq,
    /// The kernel's budget for real-time tasks.
    pub rt_throttling: RtThrottling,
    /// What this process may do: SCHED_FIFO, mlockall, `/dev/cpu_dma_latency`.
    pub permissions: Permissions,
    /// The timer slack of a thread.
    pub timer_slack: TimerSlack,
    /// Whether this is a virtual machine or a container.
    pub virtualization: Virtualization,
    /// Each item's value and verdict for a 1 kHz loop, in the order shown.
    pub checks: Vec<Check>,
}

/// The running kernel.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Kernel {
    /// `uname -r`.
    pub release: Option<String>,
    /// `uname -v` (build number, `SMP`, `PREEMPT…` flags, build date).
    pub version: Option<String>,
    /// The preemption model in effect: `none`, `voluntary`, `full`, `lazy` or `rt`.
    pub preempt: Option<String>,
    /// Where [`Kernel::preempt`] was read: `/sys/kernel/debug/sched/preempt`,
    /// `/sys/kernel/realtime`, `uname -v`, `preempt=` on the command line, or the
    /// kernel configuration (a `PREEMPT_DYNAMIC` kernel's build default).
    pub preempt_source: String,
    /// Whether the model is chosen at boot (`PREEMPT_DYNAMIC` in `uname -v`).
    pub preempt_dynamic: bool,
    /// `/sys/kernel/realtime` = 1 (a PREEMPT_RT kernel); `None` when absent.
    pub realtime: Option<bool>,
    /// `CONFIG_HZ`: the scheduler tick (Hz).
    pub hz: Option<u32>,
    /// Where the kernel configuration was read: `/boot/config-<release>` or
    /// `/proc/config.gz`.
    pub config: Option<String>,
    /// `clock_getres(CLOCK_MONOTONIC)` (ns): 1 with high-resolution timers.
    pub timer_resolution_ns: Option<u64>,
    /// The options of `/proc/cmdline` that bear on latency (`isolcpus=`,
    /// `nohz_full=`, `preempt=`, `idle=`, `…max_cstate=`, `haltpoll…`, …).
    pub cmdline: Vec<String>,
}

/// `/sys/devices/system/clocksource/clocksource0/`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Clocksource {
    /// `current_clocksource`.
    pub current: Option<String>,
    /// `available_clocksource`.
    pub available: Vec<String>,
}

/// `/sys/devices/system/cpu/`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Cpus {
    /// CPUs online.
    pub online: Option<usize>,
    /// `online`, as the kernel lists them (`0-3,6`).
    pub online_list: Option<String>,
    /// `model name` of `/proc/cpuinfo`.
    pub model: Option<String>,
    /// `isolated` (`isolcpus=`); empty when none is.
    pub isolated: Option<String>,
    /// `nohz_full`; empty when none is, `None` when the kernel has no `NO_HZ_FULL`.
    pub nohz_full: Option<String>,
}

/// `/sys/devices/system/cpu/cpuidle/` and each CPU's `cpuidle/state*/`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct CpuIdle {
    /// `current_driver` (`intel_idle`, `acpi_idle`, `haltpoll`, `none`).
    pub driver: Option<String>,
    /// `current_governor_ro`, else `current_governor` (`menu`, `teo`, `haltpoll`).
    pub governor: Option<String>,
    /// The idle states, one entry per set of CPUs with the same states.
    pub states: Vec<IdleStates>,
}

/// The idle states of some CPUs.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct IdleStates {
    /// The CPUs (`0-3`).
    pub cpus: String,
    /// Their states, shallowest first.
    pub states: Vec<IdleState>,
}

/// `cpu<i>/cpuidle/state<j>/`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct IdleState {
    /// `name` (`POLL`, `C1`, `C6`, `haltpoll idle`).
    pub name: String,
    /// `latency`: the exit latency (µs).
    pub latency_us: Option<u64>,
    /// `disable`.
    pub disabled: Option<bool>,
}

/// `cpu<i>/cpufreq/`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct CpuFreq {
    /// One entry per set of CPUs with the same driver and governor; empty when no
    /// CPU has `cpufreq/` (frequency scaling absent, as in most VMs).
    pub policies: Vec<FreqPolicy>,
}

/// The frequency scaling of some CPUs.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct FreqPolicy {
    /// The CPUs (`0-3`).
    pub cpus: String,
    /// `scaling_driver` (`intel_pstate`, `acpi-cpufreq`).
    pub driver: Option<String>,
    /// `scaling_governor` (`performance`, `powersave`, `schedutil`).
    pub governor: Option<String>,
}

/// `/proc/sys/kernel/sched_rt_runtime_us` and `sched_rt_period_us`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct RtThrottling {
    /// Real-time tasks may run this long per period (µs); −1: no limit.
    pub runtime_us: Option<i64>,
    /// The period (µs).
    pub period_us: Option<i64>,
}

/// What this process may do, probed.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Permissions {
    /// Effective user id.
    pub euid: Option<u32>,
    /// `CAP_SYS_NICE` in the effective set (`CapEff` of `/proc/self/status`).
    pub cap_sys_nice: Option<bool>,
    /// `CAP_IPC_LOCK` in the effective set.
    pub cap_ipc_lock: Option<bool>,
    /// `RLIMIT_RTPRIO`: the highest SCHED_FIFO priority without `CAP_SYS_NICE`.
    pub rlimit_rtprio: Option<Limit>,
    /// `RLIMIT_MEMLOCK` (bytes) without `CAP_IPC_LOCK`.
    pub rlimit_memlock: Option<Limit>,
    /// `sched_setscheduler(SCHED_FIFO, 1)` on a short-lived thread, then reset.
    pub sched_fifo: Probe,
    /// `mlockall(MCL_CURRENT)`, then `munlockall()`.
    pub mlockall: Probe,
    /// `/dev/cpu_dma_latency` opened for writing (and closed, nothing written).
    pub dma_latency: Probe,
}

/// A resource limit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Limit {
    /// `RLIM_INFINITY`.
    Unlimited,
    /// A number.
    #[serde(untagged)]
    Value(u64),
}

/// The outcome of trying something.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Probe {
    /// Whether it succeeded; `None` when it could not be tried.
    pub permitted: Option<bool>,
    /// What was done and, when refused, the error.
    pub detail: String,
}

/// `prctl(PR_GET_TIMERSLACK)`, `prctl(PR_SET_TIMERSLACK, 1)`, on a short-lived thread.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct TimerSlack {
    /// A new thread's timer slack (ns); the kernel's default is 50 000.
    pub current_ns: Option<u64>,
    /// Whether a thread can set it to 1 ns (what the loops do).
    pub one_ns: Option<bool>,
}

/// Virtual machine and container.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Virtualization {
    /// Whether this is a virtual machine, from any of the sources below.
    pub vm: Option<bool>,
    /// `systemd-detect-virt --vm` (`none`, `kvm`, `vmware`, …), if installed.
    pub detect_virt_vm: Option<String>,
    /// `systemd-detect-virt --container` (`none`, `docker`, …), if installed.
    pub detect_virt_container: Option<String>,
    /// The `hypervisor` flag of `/proc/cpuinfo` (x86).
    pub hypervisor_flag: Option<bool>,
    /// `/sys/class/dmi/id/product_name`.
    pub product_name: Option<String>,
    /// `/sys/class/dmi/id/sys_vendor`.
    pub sys_vendor: Option<String>,
}

/// One item's value and its verdict for a 1 kHz loop.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Check {
    /// What (`preempt`, `clocksource`, `SCHED_FIFO`, …).
    pub item: String,
    /// Its value, as shown.
    pub value: String,
    /// The verdict.
    pub verdict: Verdict,
    /// Why, in one line (empty when there is nothing to say).
    pub why: String,
}

/// How an item suits a 1 kHz loop.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Verdict {
    /// Fine as it is.
    Ok,
    /// Costs latency or refuses a real-time set-up flag; `why` says how.
    Warn,
    /// Could not be read.
    #[default]
    Unknown,
}

impl Verdict {
    /// `ok`, `warn` or `unknown`.
    pub fn name(self) -> &'static str {
        match self {
            Verdict::Ok => "ok",
            Verdict::Warn => "warn",
            Verdict::Unknown => "unknown",
        }
    }
}

impl std::fmt::Display for Limit {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Limit::Unlimited => f.write_str("unlimited"),
            Limit::Value(v) => write!(f, "{v}"),
        }
    }
}

impl MachineReport {
    /// A report with one element in every list and every option set: what the
    /// run directory's schema search ([`crate::run_dir`]) puts in place of a field.
    pub fn template() -> Self {
        let probe = Probe {
            permitted: Some(true),
            detail: String::new(),
        };
        MachineReport {
            kernel: Kernel {
                release: Some(String::new()),
                version: Some(String::new()),
                preempt: Some(String::new()),
                preempt_source: String::new(),
                preempt_dynamic: false,
                realtime: Some(false),
                hz: Some(0),
                config: Some(String::new()),
                timer_resolution_ns: Some(0),
                cmdline: vec![String::new()],
            },
            clocksource: Clocksource {
                current: Some(String::new()),
                available: vec![String::new()],
            },
            cpus: Cpus {
                online: Some(0),
                online_list: Some(String::new()),
                model: Some(String::new()),
                isolated: Some(String::new()),
                nohz_full: Some(String::new()),
            },
            cpuidle: CpuIdle {
                driver: Some(String::new()),
                governor: Some(String::new()),
                states: vec![IdleStates {
                    cpus: String::new(),
                    states: vec![IdleState {
                        name: String::new(),
                        latency_us: Some(0),
                        disabled: Some(false),
                    }],
                }],
            },
            cpufreq: CpuFreq {
                policies: vec![FreqPolicy {
                    cpus: String::new(),
                    driver: Some(String::new()),
                    governor: Some(String::new()),
                }],
            },
            rt_throttling: RtThrottling {
                runtime_us: Some(0),
                period_us: Some(0),
            },
            permissions: Permissions {
                euid: Some(0),
                cap_sys_nice: Some(false),
                cap_ipc_lock: Some(false),
                rlimit_rtprio: Some(Limit::Value(0)),
                rlimit_memlock: Some(Limit::Value(0)),
                sched_fifo: probe.clone(),
                mlockall: probe.clone(),
                dma_latency: probe,
            },
            timer_slack: TimerSlack {
                current_ns: Some(0),
                one_ns: Some(false),
            },
            virtualization: Virtualization {
                vm: Some(false),
                detect_virt_vm: Some(String::new()),
                detect_virt_container: Some(String::new()),
                hypervisor_flag: Some(false),
                product_name: Some(String::new()),
                sys_vendor: Some(String::new()),
            },
            checks: vec![Check::default()],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A report reads back as written, a limit as a number or `"unlimited"`, a
    /// verdict in lower case.
    #[test]
    fn a_report_round_trips_through_json() {
        let mut r = MachineReport::template();
        r.permissions.rlimit_rtprio = Some(Limit::Unlimited);
        r.checks[0].verdict = Verdict::Warn;
        let v = serde_json::to_value(&r).expect("json");
        assert_eq!(v["permissions"]["rlimit_rtprio"], "unlimited");
        assert_eq!(v["permissions"]["rlimit_memlock"], 0);
        assert_eq!(v["checks"][0]["verdict"], "warn");
        let back: MachineReport = serde_json::from_value(v).expect("reads back");
        assert_eq!(back, r);
    }

    /// A report of another build, with fields missing and one unknown to this
    /// one, still reads: the missing ones at their defaults.
    #[test]
    fn a_partial_report_reads_with_defaults() {
        let v = serde_json::json!({
            "kernel": { "release": "6.1.0" },
            "cpus": { "online": 4 },
            "future_field": 1
        });
        let r: MachineReport = serde_json::from_value(v).expect("reads");
        assert_eq!(r.kernel.release.as_deref(), Some("6.1.0"));
        assert_eq!(r.cpus.online, Some(4));
        assert_eq!(r.kernel.hz, None);
        assert!(r.checks.is_empty());
    }
}
