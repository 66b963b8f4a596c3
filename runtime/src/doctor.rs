//! `teleop doctor`: what this machine offers a real-time loop — the kernel's
//! preemption model and tick, the clocksource, idle states, frequency scaling,
//! isolated CPUs, RT throttling, and whether SCHED_FIFO, mlockall and
//! `/dev/cpu_dma_latency` are permitted — each with its verdict for a 1 kHz loop.
//! The scheduler probes once at start-up and records it in `scheduler.stats.json`.
//!
//! Everything fails soft: a file that cannot be read, a command that is not
//! installed, a probe that cannot run is "unknown" (`None`), never an error. The
//! probes leave nothing behind: SCHED_FIFO and the timer slack are tried on a
//! thread of their own that then ends, `mlockall` is undone at once (and not tried
//! when memory is already locked), `/dev/cpu_dma_latency` is opened and closed
//! without a value written.

use std::path::Path;
use teleop_files::machine::{
    Check, Clocksource, CpuFreq, CpuIdle, Cpus, FreqPolicy, IdleState, IdleStates, Kernel, Limit,
    MachineReport, Permissions, Probe, RtThrottling, TimerSlack, Verdict, Virtualization,
};

const CPU: &str = "/sys/devices/system/cpu";

/// Probes the machine (a few ms: sysfs and procfs reads, `systemd-detect-virt`, one
/// short-lived thread) and judges each item ([`assess`]).
pub fn probe() -> MachineReport {
    let (release, version) = uname();
    let config = KernelConfig::read(release.as_deref());
    let cmdline = read("/proc/cmdline").unwrap_or_default();
    let (preempt, preempt_source, preempt_dynamic) =
        preempt_model(version.as_deref(), &cmdline, config.as_ref());
    let kernel = Kernel {
        realtime: read("/sys/kernel/realtime").map(|s| s == "1"),
        hz: config
            .as_ref()
            .and_then(|c| c.value("CONFIG_HZ"))
            .and_then(|v| v.parse().ok()),
        config: config.as_ref().map(|c| c.source.clone()),
        timer_resolution_ns: timer_resolution_ns(),
        cmdline: latency_options(&cmdline),
        release,
        version,
        preempt,
        preempt_source,
        preempt_dynamic,
    };
    let cpu_ids = cpu_ids();
    let online_list = read(&format!("{CPU}/online"));
    let online = online_list
        .as_deref()
        .and_then(parse_cpu_list)
        .map(|c| c.len())
        .or_else(sysconf_online);
    let cpuinfo = read("/proc/cpuinfo").unwrap_or_default();
    let cpus = Cpus {
        online,
        online_list,
        model: cpuinfo_value(&cpuinfo, "model name").or_else(|| cpuinfo_value(&cpuinfo, "Model")),
        isolated: read(&format!("{CPU}/isolated")),
        nohz_full: read(&format!("{CPU}/nohz_full")).map(|s| match s.as_str() {
            "(null)" => String::new(),
            _ => s,
        }),
    };
    let mut m = MachineReport {
        kernel,
        clocksource: Clocksource {
            current: read("/sys/devices/system/clocksource/clocksource0/current_clocksource"),
            available: read("/sys/devices/system/clocksource/clocksource0/available_clocksource")
                .map(|s| s.split_whitespace().map(str::to_string).collect())
                .unwrap_or_default(),
        },
        cpus,
        cpuidle: CpuIdle {
            driver: read(&format!("{CPU}/cpuidle/current_driver")),
            governor: read(&format!("{CPU}/cpuidle/current_governor_ro"))
                .or_else(|| read(&format!("{CPU}/cpuidle/current_governor"))),
            states: idle_states(&cpu_ids),
        },
        cpufreq: CpuFreq {
            policies: freq_policies(&cpu_ids),
        },
        rt_throttling: RtThrottling {
            runtime_us: read("/proc/sys/kernel/sched_rt_runtime_us").and_then(|s| s.parse().ok()),
            period_us: read("/proc/sys/kernel/sched_rt_period_us").and_then(|s| s.parse().ok()),
        },
        permissions: Permissions::default(),
        timer_slack: TimerSlack::default(),
        virtualization: virtualization(&cpuinfo),
        checks: Vec::new(),
    };
    let (fifo, slack) = thread_probe();
    m.permissions = permissions(fifo);
    m.timer_slack = slack;
    m.checks = assess(&m);
    m
}

/// A file's text without its trailing whitespace; `None` when it cannot be read.
fn read(path: &str) -> Option<String> {
    std::fs::read_to_string(path)
        .ok()
        .map(|s| s.trim_end().to_string())
}

/// `uname -r` and `uname -v`, from uname(2), else from /proc/sys/kernel.
fn uname() -> (Option<String>, Option<String>) {
    // SAFETY: utsname is plain data (arrays of c_char), valid zeroed.
    let mut u: libc::utsname = unsafe { std::mem::zeroed() };
    // SAFETY: `u` is a valid, writable utsname.
    if unsafe { libc::uname(&mut u) } == 0 {
        let text = |field: &[libc::c_char]| {
            let bytes: Vec<u8> = field
                .iter()
                .take_while(|&&c| c != 0)
                .map(|&c| c as u8)
                .collect();
            Some(String::from_utf8_lossy(&bytes).into_owned()).filter(|s| !s.is_empty())
        };
        (text(&u.release), text(&u.version))
    } else {
        (
            read("/proc/sys/kernel/osrelease"),
            read("/proc/sys/kernel/version"),
        )
    }
}

/// The kernel's build configuration, where a distribution leaves it.
struct KernelConfig {
    /// Where it was read.
    source: String,
    text: String,
}

impl KernelConfig {
    /// `/boot/config-<release>`, else `/proc/config.gz` (`CONFIG_IKCONFIG_PROC`).
    fn read(release: Option<&str>) -> Option<KernelConfig> {
        if let Some(r) = release {
            let path = format!("/boot/config-{r}");
            if let Ok(text) = std::fs::read_to_string(&path) {
                return Some(KernelConfig { source: path, text });
            }
        }
        use std::io::Read;
        let file = std::fs::File::open("/proc/config.gz").ok()?;
        let mut text = String::new();
        flate2::read::GzDecoder::new(file)
            .read_to_string(&mut text)
            .ok()?;
        Some(KernelConfig {
            source: "/proc/config.gz".into(),
            text,
        })
    }

    /// The value of `KEY=value` (`y`, a number, a quoted string as written).
    fn value(&self, key: &str) -> Option<&str> {
        config_value(&self.text, key)
    }
}

fn config_value<'a>(text: &'a str, key: &str) -> Option<&'a str> {
    text.lines()
        .find_map(|l| l.strip_prefix(key)?.strip_prefix('='))
}

/// The preemption model, where it was read, and whether it is chosen at boot.
fn preempt_model(
    version: Option<&str>,
    cmdline: &str,
    config: Option<&KernelConfig>,
) -> (Option<String>, String, bool) {
    let words: Vec<&str> = version.unwrap_or("").split_whitespace().collect();
    let dynamic = words.contains(&"PREEMPT_DYNAMIC");
    const DEBUGFS: &str = "/sys/kernel/debug/sched/preempt";
    if let Some(m) = read(DEBUGFS).as_deref().and_then(debugfs_preempt) {
        return (Some(m), DEBUGFS.into(), true);
    }
    if read("/sys/kernel/realtime").as_deref() == Some("1") {
        return (Some("rt".into()), "/sys/kernel/realtime".into(), dynamic);
    }
    if version.is_none() {
        return (None, "uname -v unreadable".into(), false);
    }
    if words.contains(&"PREEMPT_RT") {
        return (Some("rt".into()), "uname -v".into(), dynamic);
    }
    if words.contains(&"PREEMPT_LAZY") {
        return (Some("lazy".into()), "uname -v".into(), dynamic);
    }
    if dynamic
        && let Some(m) = cmdline
            .split_whitespace()
            .find_map(|o| o.strip_prefix("preempt="))
    {
        return (
            Some(m.to_string()),
            "preempt= on the kernel command line".into(),
            true,
        );
    }
    if words.contains(&"PREEMPT") && !dynamic {
        return (Some("full".into()), "uname -v".into(), false);
    }
    // PREEMPT_DYNAMIC without preempt=: the build default; no PREEMPT: none or
    // voluntary. The configuration says which.
    let built = config.and_then(|c| {
        [
            ("CONFIG_PREEMPT_NONE", "none"),
            ("CONFIG_PREEMPT_VOLUNTARY", "voluntary"),
            ("CONFIG_PREEMPT", "full"),
            ("CONFIG_PREEMPT_LAZY", "lazy"),
        ]
        .into_iter()
        .find(|(k, _)| c.value(k) == Some("y"))
        .map(|(k, m)| (m, format!("{k} in {}", c.source)))
    });
    match (built, dynamic) {
        (Some((m, src)), true) => (
            Some(m.into()),
            format!("{src} (PREEMPT_DYNAMIC's build default; no preempt= on the command line)"),
            true,
        ),
        (Some((m, src)), false) => (Some(m.into()), src, false),
        (None, true) => (
            None,
            "PREEMPT_DYNAMIC: debugfs not mounted, no preempt=, no kernel configuration".into(),
            true,
        ),
        (None, false) => (
            None,
            "uname -v without PREEMPT: none or voluntary, no kernel configuration to tell".into(),
            false,
        ),
    }
}

/// The model marked in `/sys/kernel/debug/sched/preempt` (`none voluntary (full) lazy`).
fn debugfs_preempt(text: &str) -> Option<String> {
    let open = text.find('(')?;
    let close = text[open..].find(')')? + open;
    Some(text[open + 1..close].to_string()).filter(|s| !s.is_empty())
}

/// The options of the kernel command line that bear on latency.
fn latency_options(cmdline: &str) -> Vec<String> {
    const KEYS: [&str; 20] = [
        "preempt",
        "isolcpus",
        "nohz_full",
        "nohz",
        "rcu_nocbs",
        "rcu_nocb_poll",
        "irqaffinity",
        "kthread_cpus",
        "idle",
        "intel_idle.max_cstate",
        "processor.max_cstate",
        "cpuidle.off",
        "cpuidle.governor",
        "cpuidle_haltpoll.force",
        "intel_pstate",
        "threadirqs",
        "nosmt",
        "skew_tick",
        "tsc",
        "clocksource",
    ];
    cmdline
        .split_whitespace()
        // Past `--` the options are init's, not the kernel's.
        .take_while(|o| *o != "--")
        .filter(|o| {
            let key = o.split('=').next().unwrap_or(o);
            KEYS.contains(&key) || key.starts_with("haltpoll.") || key == "mitigations"
        })
        .map(str::to_string)
        .collect()
}

/// `clock_getres(CLOCK_MONOTONIC)` (ns).
fn timer_resolution_ns() -> Option<u64> {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec.
    let rc = unsafe { libc::clock_getres(libc::CLOCK_MONOTONIC, &mut ts) };
    (rc == 0).then(|| ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64)
}

/// A CPU list as the kernel writes it (`0-3,6`; empty: none).
pub fn parse_cpu_list(s: &str) -> Option<Vec<usize>> {
    let mut out = Vec::new();
    for part in s.trim().split(',').filter(|p| !p.is_empty()) {
        match part.split_once('-') {
            Some((a, b)) => {
                let (a, b): (usize, usize) = (a.parse().ok()?, b.parse().ok()?);
                if b < a {
                    return None;
                }
                out.extend(a..=b);
            }
            None => out.push(part.parse().ok()?),
        }
    }
    Some(out)
}

/// CPUs as the kernel lists them: `0-3,6`.
pub fn format_cpu_list(cpus: &[usize]) -> String {
    let mut parts = Vec::new();
    let mut i = 0;
    while i < cpus.len() {
        let mut j = i;
        while j + 1 < cpus.len() && cpus[j + 1] == cpus[j] + 1 {
            j += 1;
        }
        parts.push(match j > i {
            true => format!("{}-{}", cpus[i], cpus[j]),
            false => cpus[i].to_string(),
        });
        i = j + 1;
    }
    parts.join(",")
}

fn sysconf_online() -> Option<usize> {
    // SAFETY: sysconf takes a constant, no pointers.
    let n = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_ONLN) };
    (n > 0).then_some(n as usize)
}

/// The CPUs with a directory `cpu<i>` in sysfs, in order.
fn cpu_ids() -> Vec<usize> {
    numbered(Path::new(CPU), "cpu")
}

/// The `i` of the entries `<prefix><i>` of `dir`, in order.
fn numbered(dir: &Path, prefix: &str) -> Vec<usize> {
    let mut ids: Vec<usize> = std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| e.file_name().to_str()?.strip_prefix(prefix)?.parse().ok())
        .collect();
    ids.sort_unstable();
    ids
}

/// `(value, cpus)` groups: the CPUs of each distinct value, in order of first CPU.
fn group<T: PartialEq>(per_cpu: impl IntoIterator<Item = (usize, T)>) -> Vec<(T, Vec<usize>)> {
    let mut groups: Vec<(T, Vec<usize>)> = Vec::new();
    for (cpu, v) in per_cpu {
        match groups.iter_mut().find(|(g, _)| *g == v) {
            Some((_, cpus)) => cpus.push(cpu),
            None => groups.push((v, vec![cpu])),
        }
    }
    groups
}

/// Each CPU's idle states, grouped by CPUs with the same states.
fn idle_states(cpus: &[usize]) -> Vec<IdleStates> {
    let per_cpu = cpus.iter().filter_map(|&cpu| {
        let dir = format!("{CPU}/cpu{cpu}/cpuidle");
        let states: Vec<IdleState> = numbered(Path::new(&dir), "state")
            .into_iter()
            .map(|j| {
                let f = |name: &str| read(&format!("{dir}/state{j}/{name}"));
                IdleState {
                    name: f("name").unwrap_or_else(|| format!("state{j}")),
                    latency_us: f("latency").and_then(|s| s.parse().ok()),
                    disabled: f("disable").map(|s| s != "0"),
                }
            })
            .collect();
        (!states.is_empty()).then_some((cpu, states))
    });
    group(per_cpu)
        .into_iter()
        .map(|(states, cpus)| IdleStates {
            cpus: format_cpu_list(&cpus),
            states,
        })
        .collect()
}

/// Each CPU's frequency driver and governor, grouped; empty without cpufreq.
fn freq_policies(cpus: &[usize]) -> Vec<FreqPolicy> {
    let per_cpu = cpus.iter().filter_map(|&cpu| {
        let dir = format!("{CPU}/cpu{cpu}/cpufreq");
        Path::new(&dir).is_dir().then(|| {
            let f = |name: &str| read(&format!("{dir}/{name}"));
            (cpu, (f("scaling_driver"), f("scaling_governor")))
        })
    });
    group(per_cpu)
        .into_iter()
        .map(|((driver, governor), cpus)| FreqPolicy {
            cpus: format_cpu_list(&cpus),
            driver,
            governor,
        })
        .collect()
}

/// The value of the first `key : value` line of /proc/cpuinfo.
fn cpuinfo_value(cpuinfo: &str, key: &str) -> Option<String> {
    cpuinfo.lines().find_map(|l| {
        let (k, v) = l.split_once(':')?;
        (k.trim() == key).then(|| v.trim().to_string())
    })
}

/// `systemd-detect-virt`, `/proc/cpuinfo`'s hypervisor flag and DMI.
fn virtualization(cpuinfo: &str) -> Virtualization {
    let detect = |flag: &str| {
        let out = std::process::Command::new("systemd-detect-virt")
            .arg(flag)
            .stdin(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .output()
            .ok()?;
        Some(String::from_utf8_lossy(&out.stdout).trim().to_string()).filter(|s| !s.is_empty())
    };
    let flags = cpuinfo_value(cpuinfo, "flags");
    let mut v = Virtualization {
        vm: None,
        detect_virt_vm: detect("--vm"),
        detect_virt_container: detect("--container"),
        hypervisor_flag: flags.map(|f| f.split_whitespace().any(|x| x == "hypervisor")),
        product_name: read("/sys/class/dmi/id/product_name"),
        sys_vendor: read("/sys/class/dmi/id/sys_vendor"),
    };
    const VIRTUAL: [&str; 12] = [
        "KVM",
        "QEMU",
        "VirtualBox",
        "VMware",
        "Virtual Machine",
        "Xen",
        "HVM domU",
        "Bochs",
        "BHYVE",
        "Google Compute Engine",
        "Amazon EC2",
        "Parallels",
    ];
    let dmi = [&v.product_name, &v.sys_vendor]
        .into_iter()
        .flatten()
        .map(|s| VIRTUAL.iter().any(|x| s.contains(x)))
        .reduce(|a, b| a || b);
    let says = [
        v.detect_virt_vm.as_deref().map(|s| s != "none"),
        v.hypervisor_flag,
        dmi,
    ];
    v.vm = says.into_iter().flatten().reduce(|a, b| a || b);
    v
}

/// SCHED_FIFO 1 and a timer slack of 1 ns, tried on a thread that then ends, so
/// the caller's own threads keep their policy and slack.
fn thread_probe() -> (Probe, TimerSlack) {
    let run = || {
        let fifo = libc::sched_param { sched_priority: 1 };
        // SAFETY: a valid sched_param for the calling thread (pid 0).
        let fifo = match unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &fifo) } {
            0 => {
                let other = libc::sched_param { sched_priority: 0 };
                // SAFETY: as above; back to SCHED_OTHER (always permitted).
                unsafe { libc::sched_setscheduler(0, libc::SCHED_OTHER, &other) };
                Probe {
                    permitted: Some(true),
                    detail: "SCHED_FIFO 1 set and reset on a probe thread".into(),
                }
            }
            _ => Probe {
                permitted: Some(false),
                detail: format!("SCHED_FIFO 1: {}", std::io::Error::last_os_error()),
            },
        };
        // SAFETY: PR_GET_TIMERSLACK takes no pointer; it returns the slack.
        let current = unsafe { libc::prctl(libc::PR_GET_TIMERSLACK, 0, 0, 0, 0) };
        let one = crate::timing::set_timer_slack_1ns()
            // SAFETY: as above.
            && unsafe { libc::prctl(libc::PR_GET_TIMERSLACK, 0, 0, 0, 0) } == 1;
        let slack = TimerSlack {
            current_ns: u64::try_from(current).ok(),
            one_ns: Some(one),
        };
        (fifo, slack)
    };
    let not_run = |why: String| {
        (
            Probe {
                permitted: None,
                detail: why,
            },
            TimerSlack::default(),
        )
    };
    match std::thread::Builder::new()
        .name("doctor-probe".into())
        .spawn(run)
    {
        Ok(h) => h
            .join()
            .unwrap_or_else(|_| not_run("the probe thread panicked".into())),
        Err(e) => not_run(format!("no probe thread: {e}")),
    }
}

/// Credentials, limits, and the mlockall and `/dev/cpu_dma_latency` probes.
fn permissions(sched_fifo: Probe) -> Permissions {
    let status = read("/proc/self/status").unwrap_or_default();
    let field = |key: &str| {
        status
            .lines()
            .find_map(|l| l.strip_prefix(key)?.strip_prefix(':'))
            .map(str::trim)
    };
    let caps = field("CapEff").and_then(|h| u64::from_str_radix(h, 16).ok());
    let cap = |bit: u32| caps.map(|c| c & (1 << bit) != 0);
    // SAFETY: geteuid takes nothing and cannot fail.
    let euid = unsafe { libc::geteuid() };
    let locked_kb: Option<u64> = field("VmLck")
        .and_then(|v| v.trim_end_matches("kB").trim().parse().ok())
        .filter(|&kb| kb > 0);
    let mlockall = match locked_kb {
        Some(kb) => Probe {
            permitted: Some(true),
            detail: format!("memory already locked ({kb} kB): not probed"),
        },
        // SAFETY: flags only; undone at once by munlockall.
        None => match unsafe { libc::mlockall(libc::MCL_CURRENT) } {
            0 => {
                // SAFETY: takes nothing.
                unsafe { libc::munlockall() };
                Probe {
                    permitted: Some(true),
                    detail: "mlockall(MCL_CURRENT) and munlockall() succeeded".into(),
                }
            }
            _ => Probe {
                permitted: Some(false),
                detail: format!("mlockall(MCL_CURRENT): {}", std::io::Error::last_os_error()),
            },
        },
    };
    const DMA: &str = "/dev/cpu_dma_latency";
    let dma_latency = match std::fs::OpenOptions::new().write(true).open(DMA) {
        Ok(_) => Probe {
            permitted: Some(true),
            detail: format!("{DMA} opened for writing (and closed, nothing written)"),
        },
        Err(e) => Probe {
            permitted: Some(false),
            detail: format!("{DMA}: {e}"),
        },
    };
    Permissions {
        euid: Some(euid),
        cap_sys_nice: cap(23),
        cap_ipc_lock: cap(14),
        rlimit_rtprio: rlimit(libc::RLIMIT_RTPRIO),
        rlimit_memlock: rlimit(libc::RLIMIT_MEMLOCK),
        sched_fifo,
        mlockall,
        dma_latency,
    }
}

/// A resource's soft limit.
fn rlimit(resource: libc::__rlimit_resource_t) -> Option<Limit> {
    let mut r = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: `r` is a valid, writable rlimit.
    if unsafe { libc::getrlimit(resource, &mut r) } != 0 {
        return None;
    }
    Some(match r.rlim_cur {
        libc::RLIM_INFINITY => Limit::Unlimited,
        v => Limit::Value(v),
    })
}

/// "unknown" for what could not be read.
fn shown<T: std::fmt::Display>(v: Option<T>) -> String {
    v.map_or("unknown".into(), |v| v.to_string())
}

/// Bytes as KiB, MiB or GiB.
fn bytes(b: u64) -> String {
    match b {
        b if b >= 1 << 30 && b % (1 << 30) == 0 => format!("{} GiB", b >> 30),
        b if b >= 1 << 20 && b % (1 << 20) == 0 => format!("{} MiB", b >> 20),
        b if b >= 1 << 10 && b % (1 << 10) == 0 => format!("{} KiB", b >> 10),
        b => format!("{b} B"),
    }
}

/// The clocksources read in user space (vDSO): a clock read costs tens of ns.
const VDSO_CLOCKSOURCES: [&str; 6] = [
    "tsc",
    "kvm-clock",
    "hyperv_clocksource_tsc_page",
    "arch_sys_counter",
    "riscv_clocksource",
    "xen",
];

/// Each item of `m` with its value and verdict for a 1 kHz loop, in the order shown.
pub fn assess(m: &MachineReport) -> Vec<Check> {
    let mut out = Vec::new();
    let mut add = |item: &str, value: String, verdict: Verdict, why: String| {
        out.push(Check {
            item: item.into(),
            value,
            verdict,
            why,
        })
    };
    let k = &m.kernel;
    add(
        "kernel",
        match (&k.release, &k.version) {
            (Some(r), Some(v)) => format!("{r} ({v})"),
            (r, _) => shown(r.as_deref()),
        },
        match k.release {
            Some(_) => Verdict::Ok,
            None => Verdict::Unknown,
        },
        String::new(),
    );

    let dynamic = if k.preempt_dynamic {
        " (PREEMPT_DYNAMIC)"
    } else {
        ""
    };
    let (verdict, why) = match k.preempt.as_deref() {
        Some("rt") => (
            Verdict::Ok,
            "PREEMPT_RT: the loop preempts the kernel almost anywhere".into(),
        ),
        Some(model) => (
            Verdict::Warn,
            format!("no PREEMPT_RT ({model}): wake-up latency tails of a few 100 µs possible"),
        ),
        None => (Verdict::Unknown, k.preempt_source.clone()),
    };
    add(
        "preempt",
        format!("{}{dynamic}", shown(k.preempt.as_deref())),
        verdict,
        why,
    );

    let (verdict, why) = match k.hz {
        Some(hz) => (
            Verdict::Ok,
            format!(
                "a {} ms tick slices SCHED_OTHER time; the loops sleep on hrtimers",
                1000.0 / f64::from(hz.max(1))
            ),
        ),
        None => (
            Verdict::Unknown,
            "no kernel configuration (/boot/config-<release>, /proc/config.gz)".into(),
        ),
    };
    add("HZ", shown(k.hz), verdict, why);

    let (verdict, why) = match k.timer_resolution_ns {
        Some(r) if r <= 1000 => (
            Verdict::Ok,
            "clock_nanosleep wakes on time (high-resolution timers)".into(),
        ),
        Some(r) => (
            Verdict::Warn,
            format!("no high-resolution timers: every sleep rounds up to {r} ns"),
        ),
        None => (Verdict::Unknown, "clock_getres failed".into()),
    };
    add(
        "timers",
        k.timer_resolution_ns
            .map_or("unknown".into(), |r| format!("{r} ns resolution")),
        verdict,
        why,
    );

    let cs = &m.clocksource;
    let (verdict, why) = match cs.current.as_deref() {
        Some(c) if VDSO_CLOCKSOURCES.contains(&c) => (
            Verdict::Ok,
            "read in user space (vDSO), tens of ns a read".into(),
        ),
        Some(c) => (
            Verdict::Warn,
            format!(
                "{c} may be read by a system call (µs per read, several reads a cycle){}",
                if cs.available.iter().any(|a| a == "tsc") {
                    "; tsc is available (clocksource=tsc)"
                } else {
                    ""
                }
            ),
        ),
        None => (Verdict::Unknown, String::new()),
    };
    add(
        "clocksource",
        format!(
            "{} (available: {})",
            shown(cs.current.as_deref()),
            match cs.available.is_empty() {
                true => "unknown".into(),
                false => cs.available.join(" "),
            }
        ),
        verdict,
        why,
    );

    let idle = &m.cpuidle;
    let states = idle
        .states
        .iter()
        .map(|g| {
            let s: Vec<String> = g
                .states
                .iter()
                .map(|s| {
                    format!(
                        "{} {} µs{}",
                        s.name,
                        shown(s.latency_us),
                        if s.disabled == Some(true) {
                            " (disabled)"
                        } else {
                            ""
                        }
                    )
                })
                .collect();
            format!("CPU {}: {}", g.cpus, s.join(", "))
        })
        .collect::<Vec<_>>()
        .join("; ");
    let deepest = idle
        .states
        .iter()
        .flat_map(|g| &g.states)
        .filter(|s| s.disabled != Some(true))
        .filter_map(|s| Some((s.latency_us?, s.name.as_str())))
        .max();
    let vm = m.virtualization.vm == Some(true);
    let (verdict, why) = match (idle.driver.as_deref(), deepest) {
        (Some("haltpoll"), _) => (
            Verdict::Warn,
            "cpuidle haltpoll (an idle vCPU halts to the host, tens of µs to wake): hold /dev/cpu_dma_latency at 0 (--dma-latency)".into(),
        ),
        (_, Some((lat, name))) if lat > 10 => (
            Verdict::Warn,
            format!("deep C-states ({name}: {lat} µs exit latency): hold /dev/cpu_dma_latency at 0 (--dma-latency)"),
        ),
        (Some("none") | None, None) if vm => (
            Verdict::Warn,
            "no cpuidle driver in a VM: an idle vCPU halts to the host (idle=poll avoids it, at a busy CPU's cost)".into(),
        ),
        (Some("none"), None) => (
            Verdict::Ok,
            "no cpuidle driver: idle is the architecture's default".into(),
        ),
        (Some(_), Some((lat, _))) => (
            Verdict::Ok,
            format!("shallow states only (deepest exit latency {lat} µs)"),
        ),
        (_, None) => (Verdict::Unknown, "no idle states readable".into()),
        (None, Some(_)) => (Verdict::Unknown, "no cpuidle driver readable".into()),
    };
    add(
        "cpuidle",
        format!(
            "{} (governor {}){}",
            shown(idle.driver.as_deref()),
            shown(idle.governor.as_deref()),
            match states.is_empty() {
                true => String::new(),
                false => format!("; {states}"),
            }
        ),
        verdict,
        why,
    );

    let policies = &m.cpufreq.policies;
    let slow: Vec<&FreqPolicy> = policies
        .iter()
        .filter(|p| p.governor.as_deref() != Some("performance"))
        .collect();
    let (verdict, why) = match (policies.is_empty(), slow.first()) {
        (true, _) => (
            Verdict::Ok,
            match vm {
                true => "a VM: the host sets the frequency".into(),
                false => "the firmware sets the frequency (check its power settings)".into(),
            },
        ),
        (false, None) => (Verdict::Ok, "performance everywhere".into()),
        (false, Some(p)) => (
            Verdict::Warn,
            format!(
                "governor {} on CPU {}: the clock ramps up after idle, so the first cycles after a sleep run slow; set performance (cpupower frequency-set -g performance)",
                shown(p.governor.as_deref()),
                p.cpus
            ),
        ),
    };
    add(
        "cpufreq",
        match policies.is_empty() {
            true => "absent".into(),
            false => policies
                .iter()
                .map(|p| {
                    format!(
                        "CPU {}: {} ({})",
                        p.cpus,
                        shown(p.governor.as_deref()),
                        shown(p.driver.as_deref())
                    )
                })
                .collect::<Vec<_>>()
                .join("; "),
        },
        verdict,
        why,
    );

    let c = &m.cpus;
    let (verdict, why) = match c.online {
        Some(n) if n < 4 => (
            Verdict::Warn,
            format!("{n} CPUs for the N + 2 ≥ 4 processes of a run: a loop may wait for a CPU"),
        ),
        Some(n) => (Verdict::Ok, format!("{n} CPUs")),
        None => (Verdict::Unknown, String::new()),
    };
    add(
        "CPUs online",
        format!(
            "{}{}{}",
            shown(c.online),
            c.online_list
                .as_ref()
                .map_or(String::new(), |l| format!(" ({l})")),
            c.model.as_ref().map_or(String::new(), |m| format!(", {m}"))
        ),
        verdict,
        why,
    );

    let none = |s: &Option<String>, absent: &str| match s.as_deref() {
        Some("") => "none".to_string(),
        Some(s) => s.to_string(),
        None => absent.to_string(),
    };
    let (verdict, why) = match c.isolated.as_deref() {
        Some("") => (
            Verdict::Warn,
            "no isolated CPU: the loops share every CPU with the rest of the system (isolcpus=, nohz_full=, then --cpu)".into(),
        ),
        Some(l) => (
            Verdict::Ok,
            format!("pin the loops to CPU {l} with --cpu"),
        ),
        None => (Verdict::Unknown, String::new()),
    };
    add(
        "isolated CPUs",
        format!(
            "{}; nohz_full {}",
            none(&c.isolated, "unknown"),
            none(&c.nohz_full, "absent (no NO_HZ_FULL)")
        ),
        verdict,
        why,
    );

    let t = &m.rt_throttling;
    let (verdict, why) = match (t.runtime_us, t.period_us) {
        (Some(-1), _) => (
            Verdict::Ok,
            "off: nothing throttles a SCHED_FIFO loop (nor stops a runaway one)".into(),
        ),
        (Some(r), Some(p)) if p > 0 && r < p => (
            Verdict::Warn,
            format!(
                "a SCHED_FIFO spin loses {} % of each {} s (a loop that sleeps is not throttled)",
                fmt_pct(100.0 * (p - r) as f64 / p as f64),
                p as f64 / 1e6
            ),
        ),
        (Some(_), Some(_)) => (
            Verdict::Ok,
            "real-time tasks may take the whole period".into(),
        ),
        _ => (Verdict::Unknown, String::new()),
    };
    add(
        "RT throttling",
        match (t.runtime_us, t.period_us) {
            (Some(-1), _) => "off (-1)".into(),
            (r, p) => format!("{}/{} µs", shown(r), shown(p)),
        },
        verdict,
        why,
    );

    let p = &m.permissions;
    let who = {
        let mut w = Vec::new();
        if p.euid == Some(0) {
            w.push("root".to_string());
        }
        if p.cap_sys_nice == Some(true) {
            w.push("CAP_SYS_NICE".into());
        }
        w.push(format!("RLIMIT_RTPRIO {}", shown(p.rlimit_rtprio)));
        w.join(", ")
    };
    let (verdict, why) = match p.sched_fifo.permitted {
        Some(true) => (Verdict::Ok, "--fifo PRIO takes effect".into()),
        Some(false) => (
            Verdict::Warn,
            format!(
                "--fifo is refused ({}): the loops run SCHED_OTHER, behind any busy task",
                p.sched_fifo.detail
            ),
        ),
        None => (Verdict::Unknown, p.sched_fifo.detail.clone()),
    };
    add(
        "SCHED_FIFO",
        format!("{} ({who})", permitted(p.sched_fifo.permitted)),
        verdict,
        why,
    );

    let memlock = match p.rlimit_memlock {
        Some(Limit::Value(b)) => bytes(b),
        l => shown(l),
    };
    let cap = match p.cap_ipc_lock {
        Some(true) => ", CAP_IPC_LOCK",
        _ => "",
    };
    let (verdict, why) = match p.mlockall.permitted {
        Some(true) => (Verdict::Ok, "--mlockall takes effect".into()),
        Some(false) => (
            Verdict::Warn,
            format!(
                "--mlockall is refused ({}): page faults in the loop possible",
                p.mlockall.detail
            ),
        ),
        None => (Verdict::Unknown, p.mlockall.detail.clone()),
    };
    add(
        "mlockall",
        format!(
            "{} (RLIMIT_MEMLOCK {memlock}{cap})",
            permitted(p.mlockall.permitted)
        ),
        verdict,
        why,
    );

    let (verdict, why) = match p.dma_latency.permitted {
        Some(true) => (
            Verdict::Ok,
            "--dma-latency takes effect and keeps the CPUs out of deep idle states".into(),
        ),
        Some(false) => (
            Verdict::Warn,
            format!(
                "--dma-latency is refused ({}): the idle states stay as they are",
                p.dma_latency.detail
            ),
        ),
        None => (Verdict::Unknown, p.dma_latency.detail.clone()),
    };
    add(
        "/dev/cpu_dma_latency",
        match p.dma_latency.permitted {
            Some(true) => "writable".into(),
            Some(false) => "not writable".into(),
            None => "unknown".into(),
        },
        verdict,
        why,
    );

    let s = &m.timer_slack;
    let (verdict, why) = match s.one_ns {
        Some(true) => (
            Verdict::Ok,
            "the loops set 1 ns, so the kernel does not defer their wake-ups".into(),
        ),
        Some(false) => (
            Verdict::Warn,
            format!(
                "1 ns refused: wake-ups may be deferred by up to {} ns",
                shown(s.current_ns)
            ),
        ),
        None => (Verdict::Unknown, String::new()),
    };
    add(
        "timer slack",
        format!(
            "{} ns; 1 ns {}",
            shown(s.current_ns),
            match s.one_ns {
                Some(true) => "settable",
                Some(false) => "refused",
                None => "unknown",
            }
        ),
        verdict,
        why,
    );

    let v = &m.virtualization;
    let kind = v
        .detect_virt_vm
        .clone()
        .filter(|s| s != "none")
        .or_else(|| v.product_name.clone())
        .unwrap_or_else(|| "yes".into());
    let container = v
        .detect_virt_container
        .as_deref()
        .filter(|c| *c != "none")
        .map_or(String::new(), |c| format!(", in a {c} container"));
    let sources = {
        let mut s = Vec::new();
        if v.detect_virt_vm.is_some() {
            s.push("systemd-detect-virt");
        }
        if v.hypervisor_flag == Some(true) {
            s.push("hypervisor flag");
        }
        if v.product_name.is_some() {
            s.push("DMI");
        }
        s.join(", ")
    };
    let (value, verdict, why) = match v.vm {
        Some(true) => (
            format!("VM: {kind} ({sources}){container}"),
            Verdict::Warn,
            "a VM: the host's scheduling of the vCPUs adds tails that no guest setting removes"
                .into(),
        ),
        Some(false) => (format!("bare metal{container}"), Verdict::Ok, String::new()),
        None => (
            format!("unknown{container}"),
            Verdict::Unknown,
            "no systemd-detect-virt, DMI or hypervisor flag".into(),
        ),
    };
    add("virtualization", value, verdict, why);
    out
}

fn permitted(p: Option<bool>) -> &'static str {
    match p {
        Some(true) => "permitted",
        Some(false) => "refused",
        None => "unknown",
    }
}

/// A percentage without trailing zeros (`5`, `2.5`).
fn fmt_pct(x: f64) -> String {
    let s = format!("{x:.2}");
    s.trim_end_matches('0').trim_end_matches('.').to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One probe at a time: one's mlockall would show in the other's VmLck.
    static PROBE: std::sync::Mutex<()> = std::sync::Mutex::new(());

    fn probe() -> MachineReport {
        let _one = PROBE.lock().unwrap_or_else(|e| e.into_inner());
        super::probe()
    }

    /// The CPUs the kernel lists as online, counted.
    fn sys_online() -> Option<usize> {
        read(&format!("{CPU}/online"))
            .as_deref()
            .and_then(parse_cpu_list)
            .map(|c| c.len())
    }

    /// probe() counts the online CPUs as std or sysfs does, reads a non-empty kernel
    /// release, and judges every item it shows.
    #[test]
    fn probe_counts_the_online_cpus_and_reads_the_kernel_release() {
        let m = probe();
        let std_count = std::thread::available_parallelism().ok().map(|n| n.get());
        assert!(m.cpus.online.is_some(), "{m:#?}");
        assert!(
            m.cpus.online == std_count || m.cpus.online == sys_online(),
            "online {:?}; available_parallelism {std_count:?}, sysfs {:?}",
            m.cpus.online,
            sys_online()
        );
        assert!(
            m.kernel.release.as_deref().is_some_and(|r| !r.is_empty()),
            "{:?}",
            m.kernel
        );
        let items: Vec<&str> = m.checks.iter().map(|c| c.item.as_str()).collect();
        for item in ["kernel", "preempt", "clocksource", "SCHED_FIFO", "mlockall"] {
            assert!(items.contains(&item), "{items:?}");
        }
    }

    /// The probe leaves the calling thread as it found it: its policy and its
    /// timer slack, and no memory locked.
    #[test]
    fn probe_leaves_the_caller_as_it_was() {
        // SAFETY: no arguments; PR_GET_TIMERSLACK takes no pointer.
        let before = unsafe {
            (
                libc::sched_getscheduler(0),
                libc::prctl(libc::PR_GET_TIMERSLACK, 0, 0, 0, 0),
            )
        };
        let _one = PROBE.lock().unwrap_or_else(|e| e.into_inner());
        let _ = super::probe();
        // SAFETY: as above.
        let after = unsafe {
            (
                libc::sched_getscheduler(0),
                libc::prctl(libc::PR_GET_TIMERSLACK, 0, 0, 0, 0),
            )
        };
        assert_eq!(before, after);
        let status = read("/proc/self/status").unwrap_or_default();
        let locked = status.lines().find(|l| l.starts_with("VmLck"));
        assert!(
            locked.is_none_or(|l| l.split_whitespace().nth(1) == Some("0")),
            "{locked:?}"
        );
    }

    /// CPU lists read and write as the kernel's; a malformed one is refused.
    #[test]
    fn cpu_lists_round_trip() {
        assert_eq!(parse_cpu_list("0-3,6"), Some(vec![0, 1, 2, 3, 6]));
        assert_eq!(parse_cpu_list(""), Some(vec![]));
        assert_eq!(parse_cpu_list("3-1"), None);
        assert_eq!(parse_cpu_list("x"), None);
        assert_eq!(format_cpu_list(&[0, 1, 2, 3, 6, 8, 9]), "0-3,6,8-9");
        assert_eq!(format_cpu_list(&[]), "");
    }

    /// The preemption model: debugfs's marked one, else `uname -v`, else for a
    /// PREEMPT_DYNAMIC kernel `preempt=` or the build default in the configuration.
    #[test]
    fn the_preemption_model_is_read_from_where_it_is_said() {
        assert_eq!(
            debugfs_preempt("none voluntary (full) lazy").as_deref(),
            Some("full")
        );
        assert_eq!(debugfs_preempt("none voluntary full"), None);
        let config = KernelConfig {
            source: "/proc/config.gz".into(),
            text: "CONFIG_HZ=250\n# CONFIG_PREEMPT is not set\nCONFIG_PREEMPT_NONE=y\n".into(),
        };
        assert_eq!(config.value("CONFIG_HZ"), Some("250"));
        assert_eq!(config.value("CONFIG_PREEMPT"), None);
        // Unless debugfs is mounted on this machine, which would answer first.
        if read("/sys/kernel/debug/sched/preempt").is_none()
            && read("/sys/kernel/realtime").is_none()
        {
            let dynamic = Some("#1 SMP PREEMPT_DYNAMIC Debian");
            let (m, src, d) = preempt_model(dynamic, "ro quiet", Some(&config));
            assert_eq!((m.as_deref(), d), (Some("none"), true), "{src}");
            let (m, src, _) = preempt_model(dynamic, "ro preempt=full", Some(&config));
            assert_eq!(m.as_deref(), Some("full"), "{src}");
            let (m, _, _) = preempt_model(Some("#1 SMP PREEMPT_RT"), "", None);
            assert_eq!(m.as_deref(), Some("rt"));
            let (m, _, d) = preempt_model(Some("#1 SMP PREEMPT"), "", None);
            assert_eq!((m.as_deref(), d), (Some("full"), false));
            let (m, _, _) = preempt_model(Some("#1 SMP"), "", None);
            assert_eq!(m, None);
        }
    }

    /// Only the latency options of the command line are kept, and none of init's
    /// past `--`.
    #[test]
    fn the_command_line_keeps_the_latency_options() {
        let kept = latency_options(
            "console=ttyS0 isolcpus=2-3 cpuidle_haltpoll.force=1 haltpoll.guest_halt_poll_ns=0 quiet -- --nohz_full=1",
        );
        assert_eq!(
            kept,
            [
                "isolcpus=2-3",
                "cpuidle_haltpoll.force=1",
                "haltpoll.guest_halt_poll_ns=0"
            ]
        );
    }

    /// The verdicts of the brief's three examples: no PREEMPT_RT, RT throttling at
    /// 950000/1000000, cpuidle haltpoll; and a machine set up for real time passes.
    #[test]
    fn verdicts_name_the_cost_for_a_1_khz_loop() {
        let mut m = MachineReport::template();
        m.kernel.preempt = Some("voluntary".into());
        m.rt_throttling = RtThrottling {
            runtime_us: Some(950_000),
            period_us: Some(1_000_000),
        };
        m.cpuidle.driver = Some("haltpoll".into());
        let checks = assess(&m);
        let find = |item: &str| {
            checks
                .iter()
                .find(|c| c.item == item)
                .unwrap_or_else(|| panic!("{item}: {checks:?}"))
        };
        let p = find("preempt");
        assert_eq!(p.verdict, Verdict::Warn);
        assert!(p.why.contains("no PREEMPT_RT (voluntary)"), "{}", p.why);
        let t = find("RT throttling");
        assert_eq!(
            (t.verdict, t.value.as_str()),
            (Verdict::Warn, "950000/1000000 µs")
        );
        assert!(t.why.contains("loses 5 % of each 1 s"), "{}", t.why);
        let c = find("cpuidle");
        assert_eq!(c.verdict, Verdict::Warn);
        assert!(c.why.contains("--dma-latency"), "{}", c.why);

        m.kernel.preempt = Some("rt".into());
        m.rt_throttling.runtime_us = Some(-1);
        m.cpuidle.driver = Some("intel_idle".into());
        m.cpuidle.states[0].states = vec![
            IdleState {
                name: "POLL".into(),
                latency_us: Some(0),
                disabled: Some(false),
            },
            IdleState {
                name: "C6".into(),
                latency_us: Some(133),
                disabled: Some(true),
            },
        ];
        m.clocksource.current = Some("tsc".into());
        m.cpus.online = Some(8);
        m.cpus.isolated = Some("2-3".into());
        m.cpufreq.policies[0].governor = Some("performance".into());
        m.timer_slack.one_ns = Some(true);
        m.virtualization.vm = Some(false);
        let warned: Vec<Check> = assess(&m)
            .into_iter()
            .filter(|c| c.verdict != Verdict::Ok)
            .collect();
        assert!(warned.is_empty(), "{warned:#?}");
    }
}
