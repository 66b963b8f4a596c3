//! `teleop-launch run` (behind `scripts/run.sh`): one scenario on the process
//! testbed end to end. Resolves the scenario, runs the certification pre-flight,
//! starts the scheduler, the master and N slaves with logs in the run directory,
//! forwards Ctrl-C and SIGTERM, supervises them with a watchdog, names every process
//! that failed, cleans up shared memory, merges and reports. With `--hosts FILE
//! --host NAME` it starts only that host's roles and its Zenoh tunnel
//! ([`crate::hosts`]), and merges only on the scheduler's host once every role's
//! files are there.
//!
//! Exit code: 0 when every process exited 0 and the merged run is complete and did
//! not diverge (the merge's own code otherwise); 1 when a process failed, the
//! watchdog fired or the run was refused as uncertified; 2 for bad options;
//! 130/143 after SIGINT/SIGTERM.

use crate::hosts::{HostsError, HostsPlan};
use crate::kernel_trace::{self, KernelTrace};
use crate::layout::{self, Layout};
use crate::signal::{self, Signal};
use crate::testbed::{self, LaunchError, LogNaming, Output, Role, Spec, Testbed};
use clap::Parser;
use std::ffi::OsString;
use std::fmt;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode, Stdio};
use std::time::{Duration, Instant};
use teleop_cli::{ExitStatus, ScenarioArgs};
use teleop_common::config::{BUILTIN_NAMES, ConfigError};

/// The name messages start with: the command users type.
const NAME: &str = "run.sh";
/// A run directory with less room than this after a failed run is called full: a
/// process's last writes (a block of trace rows, its stats) did not fit.
const FULL_BELOW: u64 = 1 << 20;

/// Bytes an unprivileged process may still write on the filesystem of `path`.
fn free_bytes(path: &Path) -> Option<u64> {
    use std::os::unix::ffi::OsStrExt;
    let c = std::ffi::CString::new(path.as_os_str().as_bytes()).ok()?;
    // SAFETY: statvfs is plain old data, for which all-zero bytes are a valid value.
    let mut st: libc::statvfs = unsafe { std::mem::zeroed() };
    // SAFETY: `c` is a NUL-terminated path and `st` a properly sized, writable
    // statvfs that the call fills in; it is read only if the call returns 0.
    let rc = unsafe { libc::statvfs(c.as_ptr(), &mut st) };
    (rc == 0).then(|| st.f_bavail.saturating_mul(st.f_frsize))
}
/// Processes flush and exit on a signal; ones that have not within this are killed.
const STOP_GRACE: Duration = Duration::from_secs(15);
/// After the watchdog's SIGTERM, SIGKILL this much later.
const TERM_GRACE: Duration = Duration::from_secs(5);
/// How often the supervision loop looks at its processes and signals.
const POLL: Duration = Duration::from_millis(100);
/// … in lockstep, where a whole run can take less than a second: the merge starts
/// at most this long after the last process ended, not half of [`POLL`] on average.
/// A real-time run keeps [`POLL`]: the launcher wakes its cores less.
const LOCKSTEP_POLL: Duration = Duration::from_millis(5);

/// `teleop-launch run`: the flags of `scripts/run.sh`. Values are passed to the
/// processes exactly as given, so each process parses them itself.
#[derive(Debug, Clone, clap::Args)]
pub struct RunArgs {
    /// Built-in scenario (free-motion, bounded-force, wall-contact) or a TOML file
    /// (relative to the working directory; a built-in name wins).
    #[arg(long, default_value = teleop_common::config::DEFAULT_SCENARIO, value_name = "NAME|FILE")]
    pub scenario: String,
    /// Scheduling protocol.
    #[arg(long, value_name = "rr|tod", allow_hyphen_values = true)]
    pub protocol: Option<String>,
    /// Sampling interval h in seconds.
    #[arg(long, value_name = "S", allow_hyphen_values = true)]
    pub sampling: Option<String>,
    /// Duration in seconds (the scenario's when not given).
    #[arg(long, value_name = "S", allow_hyphen_values = true)]
    pub duration: Option<String>,
    /// Number of slaves N (the scenario's when not given).
    #[arg(long, value_name = "N", allow_hyphen_values = true)]
    pub slaves: Option<String>,
    /// realtime or lockstep.
    #[arg(long, default_value = "realtime", value_name = "realtime|lockstep")]
    pub clock: String,
    /// iceoryx2 service prefix of the run (default run-<date>-<time>-<pid>).
    #[arg(long, value_name = "P", allow_hyphen_values = true)]
    pub prefix: Option<String>,
    /// Run directory (relative to the working directory; default runs/<prefix> in
    /// the repository).
    #[arg(long, value_name = "DIR", allow_hyphen_values = true)]
    pub out: Option<PathBuf>,
    /// Run a configuration the certification check does not certify (with a warning).
    #[arg(long)]
    pub uncertified: bool,
    /// No plots or report.md.
    #[arg(long)]
    pub no_report: bool,
    /// Process flag: iceoryx2 or udp.
    #[arg(long, value_name = "iceoryx2|udp", allow_hyphen_values = true)]
    pub transport: Option<String>,
    /// Process flag: the clock every time is read on: monotonic (default; the robots
    /// estimate their offset to the scheduler's clock), realtime or tai (hosts
    /// synchronised by PTP or chrony).
    #[arg(
        long,
        value_name = "monotonic|realtime|tai",
        allow_hyphen_values = true
    )]
    pub time_base: Option<String>,
    /// Process flag: the real-time profile, none, soft or strict (see README,
    /// "Real-time notes").
    #[arg(long, value_name = "none|soft|strict", allow_hyphen_values = true)]
    pub rt_profile: Option<String>,
    /// Process flag: staggered deadlines (part of soft and strict).
    #[arg(long)]
    pub stagger: bool,
    /// Process flag: attribute each wake-up later than 100 µs (`<role>.late.csv`).
    #[arg(long)]
    pub attribute_late: bool,
    /// Record the kernel's scheduler events during the run (an ftrace instance of
    /// its own, as root) and keep those around each late wake-up in sched.trace, for
    /// `teleop late`; implies --attribute-late. Real time only.
    #[arg(long)]
    pub trace_sched: bool,
    /// Process flag: SCHED_FIFO priority.
    #[arg(long, value_name = "PRIO", allow_hyphen_values = true)]
    pub fifo: Option<String>,
    /// Process flag: CPU to pin to.
    #[arg(long, value_name = "N", allow_hyphen_values = true)]
    pub cpu: Option<String>,
    /// Process flag: lock memory.
    #[arg(long)]
    pub mlockall: bool,
    /// Process flag: hold /dev/cpu_dma_latency at 0.
    #[arg(long)]
    pub dma_latency: bool,
    /// Process flag: no live status line.
    #[arg(long)]
    pub quiet: bool,
    /// Process flag: seconds to wait for every process to join.
    #[arg(long, value_name = "S", allow_hyphen_values = true)]
    pub join_timeout: Option<String>,
    /// Fault: loss probability.
    #[arg(long, value_name = "P", allow_hyphen_values = true)]
    pub loss: Option<String>,
    /// Fault: delay spikes.
    #[arg(long, value_name = "P:DELAY", allow_hyphen_values = true)]
    pub spike: Option<String>,
    /// Fault: a slave's link down.
    #[arg(long, value_name = "I:FROM:TO", allow_hyphen_values = true)]
    pub outage: Option<String>,
    /// Fault: seed of the loss and spike draws.
    #[arg(long, value_name = "S", allow_hyphen_values = true)]
    pub fault_seed: Option<String>,
    /// Link supervision: sampling intervals of silence after which a link is lost.
    #[arg(long, value_name = "N", allow_hyphen_values = true)]
    pub link_timeout: Option<String>,
    /// Every process on a host of its own: a network namespace and private shared
    /// memory each, joined by veth links and a Zenoh tunnel per host (root only).
    #[arg(long)]
    pub netns: bool,
    /// With --netns: slave i's host gets a time namespace whose CLOCK_MONOTONIC runs
    /// i·S seconds ahead (a whole number ≥ 0), so that a missing or wrong time base
    /// shows on one machine.
    #[arg(long, value_name = "S", allow_hyphen_values = true)]
    pub netns_skew: Option<String>,
    /// Real hosts: a TOML hosts file (the run's prefix; per host its name, the Zenoh
    /// endpoint the others reach it on, and its roles). With --host: this machine runs
    /// that host's roles and a Zenoh tunnel; run the same command on every host.
    #[arg(long, value_name = "FILE", allow_hyphen_values = true)]
    pub hosts: Option<PathBuf>,
    /// With --hosts: which host of the file this machine is.
    #[arg(long, value_name = "NAME", allow_hyphen_values = true)]
    pub host: Option<String>,
}

/// Why `run` stopped before or around its processes.
#[derive(Debug)]
pub enum RunError {
    /// A flag's value is not allowed (exit 2).
    BadOption(String),
    /// The scenario with its overrides does not load (exit 2).
    Scenario { spec: String, source: ConfigError },
    /// The pre-flight could not be started (exit 2).
    CertifyStart(std::io::Error),
    /// The pre-flight failed other than by refusing (exit 2).
    CertifyFailed(String),
    /// The configuration is not certified and --uncertified was not given (exit 1).
    Uncertified,
    /// The run directory could not be created (exit 1).
    OutDir {
        path: PathBuf,
        source: std::io::Error,
    },
    /// The launcher's own set-up (its path, its signal handlers) failed (exit 1).
    Setup(std::io::Error),
    /// A process could not be started or waited for (exit 1).
    Launch(LaunchError),
    /// `--netns`: the hosts could not be set up (exit 2 when the user must fix
    /// something first: root, a missing tool; 1 otherwise).
    Netns(crate::netns::NetnsError),
    /// `--hosts`: the hosts file, `--host` or the run directory refused (exit 2), or
    /// a host's set-up failed (exit 1).
    Hosts(HostsError),
}

impl fmt::Display for RunError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            RunError::BadOption(m) => f.write_str(m),
            RunError::Scenario { spec, source } => {
                write!(f, "cannot read scenario '{spec}': {source}")
            }
            RunError::CertifyStart(e) => write!(f, "cannot run the certification check: {e}"),
            RunError::CertifyFailed(code) => {
                write!(f, "the certification check failed (exit {code})")
            }
            RunError::Uncertified => f.write_str(
                "refusing an uncertified configuration; pass --uncertified to run it anyway",
            ),
            RunError::OutDir { path, source } => {
                write!(f, "cannot create {}: {source}", path.display())
            }
            RunError::Setup(e) => write!(f, "{e}"),
            RunError::Launch(e) => write!(f, "{e}"),
            RunError::Netns(e) => write!(f, "{e}"),
            RunError::Hosts(e) => write!(f, "{e}"),
        }
    }
}

impl std::error::Error for RunError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            RunError::Scenario { source, .. } => Some(source),
            RunError::CertifyStart(e) | RunError::Setup(e) | RunError::OutDir { source: e, .. } => {
                Some(e)
            }
            RunError::Launch(e) => Some(e),
            RunError::Netns(e) => Some(e),
            RunError::Hosts(e) => Some(e),
            RunError::BadOption(_) | RunError::CertifyFailed(_) | RunError::Uncertified => None,
        }
    }
}

impl ExitStatus for RunError {
    fn exit_code(&self) -> u8 {
        match self {
            RunError::BadOption(_)
            | RunError::Scenario { .. }
            | RunError::CertifyStart(_)
            | RunError::CertifyFailed(_) => 2,
            RunError::Uncertified
            | RunError::OutDir { .. }
            | RunError::Setup(_)
            | RunError::Launch(_) => 1,
            RunError::Netns(e) => e.exit_code(),
            RunError::Hosts(e) => e.exit_code(),
        }
    }
}

impl From<LaunchError> for RunError {
    fn from(e: LaunchError) -> RunError {
        RunError::Launch(e)
    }
}

/// `--scenario` and its overrides alone, parsed exactly as every process parses them.
#[derive(Debug, Parser)]
#[command(no_binary_name = true)]
struct ScenarioOnly {
    #[command(flatten)]
    scenario: ScenarioArgs,
}

fn push(flags: &mut Vec<String>, name: &str, value: &Option<String>) {
    if let Some(v) = value {
        flags.extend([name.to_string(), v.clone()]);
    }
}

impl RunArgs {
    /// `--protocol`, `--sampling`, `--slaves` as given (the pre-flight's overrides).
    fn certify_overrides(&self) -> Vec<String> {
        let mut f = Vec::new();
        push(&mut f, "--protocol", &self.protocol);
        push(&mut f, "--sampling", &self.sampling);
        push(&mut f, "--slaves", &self.slaves);
        f
    }

    /// The scenario overrides every process gets.
    fn overrides(&self) -> Vec<String> {
        let mut f = Vec::new();
        push(&mut f, "--protocol", &self.protocol);
        push(&mut f, "--sampling", &self.sampling);
        push(&mut f, "--duration", &self.duration);
        push(&mut f, "--slaves", &self.slaves);
        f
    }

    /// Fault injection and link supervision: they change the scenario, so every
    /// process and the pre-flight get them and the fingerprints agree.
    fn faults(&self) -> Vec<String> {
        let mut f = Vec::new();
        push(&mut f, "--loss", &self.loss);
        push(&mut f, "--spike", &self.spike);
        push(&mut f, "--outage", &self.outage);
        push(&mut f, "--fault-seed", &self.fault_seed);
        push(&mut f, "--link-timeout", &self.link_timeout);
        f
    }

    /// The process flags passed through unchanged (see `scheduler --help`).
    fn passthrough(&self) -> Vec<String> {
        let mut f = Vec::new();
        // Across hosts, iceoryx2 wakes its host's tunnel after every send.
        let transport = match self.netns || self.hosts.is_some() {
            true => Some("iceoryx2+zenoh".to_string()),
            false => self.transport.clone(),
        };
        push(&mut f, "--transport", &transport);
        push(&mut f, "--time-base", &self.time_base);
        push(&mut f, "--rt-profile", &self.rt_profile);
        push(&mut f, "--fifo", &self.fifo);
        push(&mut f, "--cpu", &self.cpu);
        // Real hosts are started by hand, one after the other: a longer wait.
        let join = self.join_timeout.clone().or_else(|| {
            self.hosts
                .as_ref()
                .map(|_| crate::hosts::JOIN_TIMEOUT_S.to_string())
        });
        push(&mut f, "--join-timeout", &join);
        for (on, name) in [
            (self.mlockall, "--mlockall"),
            (self.dma_latency, "--dma-latency"),
            (self.stagger, "--stagger"),
            (self.attribute_late || self.trace_sched, "--attribute-late"),
            (self.quiet, "--quiet"),
        ] {
            if on {
                f.push(name.to_string());
            }
        }
        f
    }

    fn validate(&self) -> Result<(), RunError> {
        if !matches!(self.clock.as_str(), "realtime" | "lockstep") {
            return Err(RunError::BadOption(format!(
                "--clock '{}': allowed are realtime, lockstep",
                self.clock
            )));
        }
        if self.trace_sched && self.clock != "realtime" {
            return Err(RunError::BadOption(format!(
                "--trace-sched with --clock {}: a lockstep run has no wake-ups to attribute (allowed: with --clock realtime)",
                self.clock
            )));
        }
        if let Some(n) = &self.slaves
            && (n.is_empty() || !n.bytes().all(|b| b.is_ascii_digit()))
        {
            return Err(RunError::BadOption(format!(
                "--slaves '{n}': a whole number of slaves (at least 2) is allowed"
            )));
        }
        // An empty --prefix means the default, as in `run`.
        if let Some(p) = self.prefix.as_deref().filter(|p| !p.is_empty()) {
            check_prefix(p)?;
        }
        if let Some(t) = &self.join_timeout {
            teleop_runtime::args::join_timeout(t)
                .map_err(|e| RunError::BadOption(format!("--join-timeout '{t}': {e}")))?;
        }
        self.validate_process_flags()?;
        self.validate_hosts()
    }

    /// The process flags, parsed here by the processes' own parser, so that a bad
    /// `--rt-profile`, `--fifo`, `--cpu`, `--transport` or `--time-base` is refused
    /// before anything starts, with the processes' own words.
    fn validate_process_flags(&self) -> Result<(), RunError> {
        #[derive(clap::Parser)]
        struct Process {
            #[command(flatten)]
            args: teleop_runtime::args::ProcessArgs,
        }
        let argv = std::iter::once("process".to_string()).chain(self.passthrough());
        match <Process as clap::Parser>::try_parse_from(argv) {
            Ok(_) => Ok(()),
            Err(e) => {
                let text = e.render().to_string();
                let what: Vec<&str> = text
                    .lines()
                    .map(str::trim)
                    .filter(|l| !l.is_empty() && !l.starts_with("For more information"))
                    .collect();
                Err(RunError::BadOption(
                    what.join(" ").trim_start_matches("error: ").to_string(),
                ))
            }
        }
    }

    /// `--hosts` and `--host` come together, and without `--netns` or another
    /// transport than iceoryx2 (the hosts file's own content is checked on loading).
    fn validate_hosts(&self) -> Result<(), RunError> {
        let bad = |m: String| Err(RunError::BadOption(m));
        match (&self.hosts, &self.host) {
            (None, None) => return Ok(()),
            (None, Some(h)) => {
                return bad(format!(
                    "--host '{h}' without --hosts: the name is of a host in a hosts file (allowed: with --hosts FILE)"
                ));
            }
            (Some(f), None) => {
                return bad(format!(
                    "--hosts '{}' without --host: name the host of the file this machine is (allowed: --host NAME)",
                    f.display()
                ));
            }
            (Some(_), Some(_)) => {}
        }
        if self.netns {
            return bad(
                "--hosts with --netns: real hosts, or one machine as several hosts (allowed: one of them)".into(),
            );
        }
        if let Some(t) = self.transport.as_deref().filter(|t| *t != "iceoryx2") {
            return bad(format!(
                "--transport {t} with --hosts: the hosts reach each other through the Zenoh tunnel, which carries iceoryx2 (allowed: --transport iceoryx2)"
            ));
        }
        Ok(())
    }
}

/// `--prefix` names the run's iceoryx2 services and, by default, its run directory
/// `runs/<prefix>`: what every process accepts (1–64 of a-z, A-Z, 0-9, '-', '_',
/// '.'), and not starting with '.' (`..` would put the run directory outside runs/)
/// nor '-' (the processes would read it as a flag). Checked before anything starts.
fn check_prefix(p: &str) -> Result<(), RunError> {
    let usable = teleop_runtime::transport::ServiceNames::new(p).is_ok()
        && !p.starts_with('.')
        && !p.starts_with('-');
    if usable {
        Ok(())
    } else {
        Err(RunError::BadOption(format!(
            "--prefix '{p}': allowed are 1–64 characters of a-z, A-Z, 0-9, '-', '_', '.', not starting with '-' or '.'"
        )))
    }
}

/// The process testbed's N bound, checked before any process starts (each would
/// refuse it by itself, after the launcher had started N + 2 of them).
fn check_slaves(n: usize) -> Result<(), RunError> {
    use teleop_runtime::wire::MAX_SLAVES;
    if n > MAX_SLAVES {
        return Err(RunError::BadOption(format!(
            "{n} slaves: the process testbed runs at most {MAX_SLAVES} (teleop sim runs any N)"
        )));
    }
    Ok(())
}

/// A scenario file named relative to the caller: every process gets its absolute
/// path (they run from the repository root). A built-in name wins over a file of
/// the same name, as in `teleop sim`.
fn resolve_scenario(spec: &str, caller: &Path) -> String {
    let path = Path::new(spec);
    if !path.is_absolute() && !BUILTIN_NAMES.contains(&spec) && caller.join(path).exists() {
        caller.join(path).display().to_string()
    } else {
        spec.to_string()
    }
}

/// Seconds after which something hangs: the run's duration and a minute more.
fn watchdog_limit(duration: f64) -> u64 {
    (duration.max(0.0) + 60.999).floor() as u64
}

/// The certification pre-flight: Theorems 1 and 2 for the scenario's protocol, h and
/// MAD. An uncertified run is refused unless --uncertified, which warns and goes on.
fn preflight(lay: &Layout, args: &RunArgs, scenario: &str) -> Result<(), RunError> {
    let status = Command::new(lay.bin("teleop"))
        .args(["certify", "check", "--scenario", scenario])
        .args(args.certify_overrides())
        .args(args.faults())
        .status()
        .map_err(RunError::CertifyStart)?;
    match status.code() {
        Some(0) => Ok(()),
        Some(1) if args.uncertified => {
            teleop_cli::say!(
                "{NAME}: WARNING: running an uncertified configuration (--uncertified)"
            );
            Ok(())
        }
        Some(1) => Err(RunError::Uncertified),
        Some(c) => Err(RunError::CertifyFailed(c.to_string())),
        None => Err(RunError::CertifyFailed(testbed::describe(status))),
    }
}

/// Starts each host's tunnel once its process has created the services it uses
/// ([`crate::netns::needed_services`]), so that no tunnel creates one with defaults
/// first.
fn start_tunnels(
    hosts: &mut crate::netns::Hosts,
    tunnel: &Path,
    lay: &Layout,
    prefix: &str,
    out: &Path,
    realtime: bool,
) -> Result<(), RunError> {
    let scheduler = lay.bin("scheduler");
    for k in 0..hosts.hosts.len() {
        let role = hosts.hosts[k].role;
        let want = crate::netns::needed_services(prefix, &[role], realtime);
        let enter = hosts.enter(role).unwrap_or_default();
        let ready = || crate::netns::services_ready(&enter, &scheduler, prefix, &want);
        hosts
            .start_tunnel(k, tunnel, prefix, out, ready)
            .map_err(RunError::Netns)?;
    }
    Ok(())
}

/// The runs's exit code from how it went.
fn exit_code(interrupted: Option<Signal>, failed: bool, merge: i32) -> u8 {
    match interrupted {
        Some(Signal::Int) => 130,
        Some(_) => 143,
        None if failed => 1,
        None => u8::try_from(merge).unwrap_or(1),
    }
}

/// `teleop-launch run`: the exit code as documented above.
pub fn main(args: RunArgs) -> ExitCode {
    match run(args) {
        Ok(code) => ExitCode::from(code),
        Err(e) => {
            teleop_cli::say!("{NAME}: {e}");
            ExitCode::from(e.exit_code())
        }
    }
}

fn run(args: RunArgs) -> Result<u8, RunError> {
    args.validate()?;
    let lay = Layout::discover().map_err(RunError::Setup)?;
    let started = std::time::SystemTime::now();
    // --hosts: the file and --host checked before anything else is looked at.
    let plan = match (&args.hosts, &args.host) {
        (Some(file), Some(name)) => Some(
            HostsPlan::load(
                file,
                name,
                args.prefix.as_deref(),
                args.join_timeout.as_deref(),
                &lay.caller,
            )
            .map_err(RunError::Hosts)?,
        ),
        _ => None,
    };
    let prefix = match (&plan, args.prefix.as_deref()) {
        (Some(p), _) => p.file.prefix.clone(),
        (None, Some(p)) if !p.is_empty() => p.to_string(),
        _ => layout::default_prefix("run"),
    };
    // A host's default run directory is a fresh one: the file's prefix is the same
    // run after run, and a directory that still held another host's files of an
    // earlier run would be merged with them.
    let out = lay.out_dir(
        args.out.as_deref().filter(|p| !p.as_os_str().is_empty()),
        &match plan {
            Some(_) => layout::default_prefix(&prefix),
            None => prefix.clone(),
        },
    );

    let scenario = resolve_scenario(&args.scenario, &lay.caller);
    let mut scenario_flags = vec!["--scenario".to_string(), scenario.clone()];
    scenario_flags.extend(args.overrides());
    scenario_flags.extend(args.faults());
    let parsed = ScenarioOnly::try_parse_from(&scenario_flags).map_err(|e| {
        let text = e.to_string();
        let first = text.lines().next().unwrap_or_default();
        RunError::BadOption(first.trim_start_matches("error: ").to_string())
    })?;
    let loaded = parsed
        .scenario
        .load()
        .map_err(|source| RunError::Scenario {
            spec: scenario.clone(),
            source,
        })?;
    // What only `teleop sim` runs (exact delivery timing), before anything starts.
    loaded
        .check_testbed()
        .map_err(|e| RunError::BadOption(format!("--scenario '{}': {e}", args.scenario)))?;
    let n = loaded.n_slaves();
    check_slaves(n)?;
    let mut limit = watchdog_limit(loaded.duration);
    let mut host_tunnel = None;
    if let Some(p) = &plan {
        p.file
            .check_roles(n)
            .map_err(|m| RunError::Hosts(HostsError::BadInput(m)))?;
        p.check_out(&out).map_err(RunError::Hosts)?;
        // The processes may wait that long for the other hosts before the run.
        limit += p.join_timeout_s;
        host_tunnel = Some(
            crate::netns::find_tool(crate::netns::TUNNEL).ok_or_else(|| {
                RunError::BadOption(format!(
                    "--hosts needs `{}`: {}",
                    crate::netns::TUNNEL,
                    crate::netns::TUNNEL_HINT
                ))
            })?,
        );
    }

    // --netns: root and every tool checked before anything is written or started.
    let skew = match (&args.netns_skew, args.netns) {
        (None, _) => 0,
        (Some(v), false) => {
            return Err(RunError::BadOption(format!(
                "--netns-skew '{v}' without --netns: the skew is of the hosts' clocks (allowed: with --netns)"
            )));
        }
        (Some(v), true) => v
            .parse::<u64>()
            .ok()
            .filter(|s| *s <= 1_000_000)
            .ok_or_else(|| {
                RunError::BadOption(format!(
                    "--netns-skew '{v}': a whole number of seconds in [0, 1000000] is allowed"
                ))
            })?,
    };
    let tunnel = match args.netns {
        true => {
            if let Some(t) = args.transport.as_deref().filter(|t| *t != "iceoryx2") {
                return Err(RunError::BadOption(format!(
                    "--transport {t} with --netns: the hosts reach each other through the Zenoh tunnel, which carries iceoryx2 (allowed: --transport iceoryx2)"
                )));
            }
            Some(crate::netns::preflight().map_err(RunError::Netns)?)
        }
        false => None,
    };

    preflight(&lay, &args, &scenario)?;

    let mut flags: Vec<String> = vec![
        "--prefix".into(),
        prefix.clone(),
        "--out".into(),
        out.display().to_string(),
        "--clock".into(),
        args.clock.clone(),
        "--scenario".into(),
        scenario.clone(),
    ];
    flags.extend(args.overrides());
    flags.extend(args.passthrough());
    flags.extend(args.faults());
    std::fs::create_dir_all(&out).map_err(|source| RunError::OutDir {
        path: out.clone(),
        source,
    })?;

    signal::catch_stop_signals().map_err(RunError::Setup)?;
    // Before the processes, so that their first wake-ups are in it; dropped (the
    // instance removed) on every way out of this function.
    let kernel_trace = match args.trace_sched {
        true => start_kernel_trace(n, loaded.duration),
        false => None,
    };
    let mut spec = Spec {
        bin_dir: lay.bin_dir.clone(),
        cwd: Some(lay.root.clone()),
        flags: flags.into_iter().map(OsString::from).collect(),
        output: Output::Logs {
            dir: out.clone(),
            naming: LogNaming::Role,
        },
        env: Vec::new(),
        enter: Default::default(),
    };
    let mut hosts = None;
    if tunnel.is_some() {
        for name in crate::netns::remove_stale() {
            teleop_cli::say!("{NAME}: removed {name}, left by a run that was killed");
        }
        let roles: Vec<Role> = std::iter::once(Role::Scheduler)
            .chain(std::iter::once(Role::Master))
            .chain((1..=n).map(Role::Slave))
            .collect();
        let h = crate::netns::Hosts::create(&roles, &lay.root, skew).map_err(RunError::Netns)?;
        let hosts_json = out.join("hosts.json");
        teleop_files::write_json(&hosts_json, &h.describe()).map_err(|source| {
            RunError::OutDir {
                path: hosts_json.clone(),
                source,
            }
        })?;
        for &role in &roles {
            if let Some(e) = h.enter(role) {
                spec.enter.insert(role, e);
            }
        }
        hosts = Some(h);
    }
    let mut tb = match &plan {
        Some(p) => {
            p.write_descriptions(&out, n).map_err(RunError::Hosts)?;
            let mut tb = Testbed::new(spec);
            for role in crate::hosts::all_roles(n) {
                if p.me.roles.contains(&role) {
                    tb.spawn(role)?;
                }
            }
            tb
        }
        None => Testbed::start(spec, n)?,
    };
    let mut zenoh = None;
    if let (Some(p), Some(tunnel)) = (&plan, host_tunnel.as_deref()) {
        zenoh = Some(
            p.start_tunnel(
                tunnel,
                &lay.bin("scheduler"),
                &out,
                args.clock == "realtime",
            )
            .map_err(RunError::Hosts)?,
        );
    }
    if let (Some(h), Some(tunnel)) = (hosts.as_mut(), tunnel.as_deref()) {
        start_tunnels(h, tunnel, &lay, &prefix, &out, args.clock == "realtime")?;
        teleop_cli::say!(
            "{NAME}: {} hosts (network and mount namespaces {}…), a Zenoh tunnel each",
            h.hosts.len(),
            h.hosts[0].netns
        );
    }
    teleop_cli::say!(
        "{NAME}: {scenario}, N = {n}, clock {}, prefix {prefix}: {} processes started; logs in {}",
        args.clock,
        tb.procs.len(),
        out.display()
    );

    // The status line once a second, from the telemetry (real time; a --netns
    // scheduler's shared memory is in its own namespace, out of our sight).
    let live = (!args.quiet && args.clock != "lockstep" && tunnel.is_none())
        .then(|| crate::live::StatusLine::start(&prefix, NAME));
    let mut sup = Supervisor::new(limit);
    if args.clock == "lockstep" {
        sup.poll = LOCKSTEP_POLL;
    }
    match zenoh.as_mut() {
        // A tunnel that ends during the run (its endpoint refused, say) cuts the
        // host off: stop rather than wait out the join timeout.
        Some(t) => sup.watch_with(&mut tb, || {
            let st = t.ended()?;
            let mut why = format!(
                "{NAME}: the Zenoh tunnel {} during the run (see {}); stopping this host's processes",
                testbed::describe(st),
                t.log.display()
            );
            // The tunnel's own error line when it printed one (a backtrace follows).
            let lines = layout::last_lines(&t.log, 200);
            let error: Vec<&String> = lines.iter().filter(|l| l.starts_with("Error")).collect();
            let shown = match error.is_empty() {
                true => lines.iter().rev().take(3).rev().collect(),
                false => error,
            };
            for line in shown {
                why += &format!("\n    {line}");
            }
            Some(why)
        }),
        None => sup.watch(&mut tb),
    }
    drop(live);
    let mut failed = sup.failed;
    let results = tb.results()?;
    if let Some(t) = kernel_trace {
        finish_kernel_trace(&t, &out, &results);
    }
    for r in results {
        let how = match (r.code, r.signal) {
            (_, Some(sig)) => format!("died by signal {}", signal::name_of(sig)),
            (Some(0), None) => continue,
            (Some(c), None) => format!("exited with status {c}"),
            (None, None) => "ended".to_string(),
        };
        let log = out.join(format!("{}.log", r.role));
        teleop_cli::say!("{NAME}: {} {how} (see {})", r.role, log.display());
        failed = true;
        for line in layout::last_lines(&log, 3) {
            teleop_cli::say!("    {line}");
        }
    }

    if failed && let Some(free) = free_bytes(&out).filter(|&b| b < FULL_BELOW) {
        // The processes' own messages may be cut: their logs are on this filesystem.
        teleop_cli::say!(
            "{NAME}: the run directory {} is full ({free} bytes free): logs, traces and stats may be cut short; free space or give --out on another filesystem",
            out.display()
        );
    }
    // The hosts go before the merge: their shared memory with them.
    drop(hosts);
    // The tunnel once every process of this host has flushed and ended.
    drop(zenoh);
    // Per host, so that copying the hosts' run directories together keeps each.
    let cleanup_log = match &plan {
        Some(p) => format!("cleanup-{}.log", p.me.name),
        None => "cleanup.log".to_string(),
    };
    if !cleanup(&lay, &prefix, &out.join(&cleanup_log)) {
        teleop_cli::say!(
            "{NAME}: warning: 'scheduler cleanup --prefix {prefix}' failed (see {}); iceoryx2 resources may be left in /dev/shm",
            out.join(&cleanup_log).display()
        );
    }
    if let Some(p) = &plan {
        let code = p.finish(&lay, &out, started, args.no_report);
        sup.forward(None);
        return Ok(exit_code(sup.interrupted, failed, code));
    }
    let merge = match Command::new(lay.bin("teleop"))
        .arg("merge")
        .arg(&out)
        .status()
    {
        Ok(st) => st.code().unwrap_or(1),
        Err(e) => {
            teleop_cli::say!("{NAME}: cannot run teleop merge: {e}");
            1
        }
    };
    // Plots and report.md; a failure here does not hide the run's own result.
    if !args.no_report && out.join("trace.csv").is_file() {
        let ok = Command::new(lay.bin("teleop"))
            .arg("report")
            .arg(&out)
            .stdout(Stdio::null())
            .status()
            .is_ok_and(|s| s.success());
        if !ok {
            teleop_cli::say!("{NAME}: warning: teleop report failed");
        }
    }
    teleop_cli::outln!("run directory: {}", out.display());
    // A signal during the merge is honoured too: the caller asked to stop.
    sup.forward(None);
    Ok(exit_code(sup.interrupted, failed, merge))
}

/// `--trace-sched`: the instance for N slaves over `duration` s, or `None` (said in
/// one line: the run goes on without it).
fn start_kernel_trace(n: usize, duration: f64) -> Option<KernelTrace> {
    for name in kernel_trace::remove_stale() {
        teleop_cli::say!(
            "{NAME}: removed the ftrace instance {name}, left by a launcher that was killed"
        );
    }
    let cpus = teleop_runtime::rt::allowed_cpus().len();
    match KernelTrace::start(kernel_trace::buffer_kb(n + 1, duration, cpus)) {
        Ok(t) => Some(t),
        Err(why) => {
            teleop_cli::say!("{NAME}: --trace-sched: {why}; running without the kernel trace");
            None
        }
    }
}

/// Stops the trace and writes `sched.trace`, naming the run's processes.
fn finish_kernel_trace(t: &KernelTrace, out: &Path, results: &[testbed::ProcResult]) {
    t.stop();
    let mut processes: Vec<(i32, String)> = results
        .iter()
        .filter_map(|r| Some((i32::try_from(r.pid).ok()?, r.role.to_string())))
        .collect();
    processes.extend(
        i32::try_from(std::process::id())
            .ok()
            .map(|p| (p, "launcher".into())),
    );
    match t.write_excerpt(out, &processes) {
        Ok((kept, read)) => teleop_cli::say!(
            "{NAME}: sched.trace: {kept} of the {read} kernel events, those around the late wake-ups (teleop late {})",
            out.display()
        ),
        Err(e) => teleop_cli::say!("{NAME}: --trace-sched: cannot write sched.trace: {e}"),
    }
}

/// `scheduler cleanup --prefix P >> LOG`; whether it succeeded.
fn cleanup(lay: &Layout, prefix: &str, log: &Path) -> bool {
    let log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(log);
    let Ok(log) = log else { return false };
    let Ok(err) = log.try_clone() else {
        return false;
    };
    Command::new(lay.bin("scheduler"))
        .args(["cleanup", "--prefix", prefix])
        .stdout(log)
        .stderr(err)
        .status()
        .is_ok_and(|s| s.success())
}

/// The watchdog's state: armed → SIGTERM sent → SIGKILL sent.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Watchdog {
    Armed,
    Termed(Instant),
    Killed,
}

/// The deadline after a forwarded stop signal.
#[derive(Debug, Clone, Copy, PartialEq)]
enum StopDeadline {
    None,
    At(Instant),
    Fired,
}

/// The supervision loop's state.
struct Supervisor {
    limit_s: u64,
    deadline: Instant,
    watchdog: Watchdog,
    stop: StopDeadline,
    /// The last stop signal received.
    interrupted: Option<Signal>,
    /// A watchdog or the stop deadline had to intervene.
    failed: bool,
    /// How often it looks.
    poll: Duration,
}

fn roles(r: &[testbed::Role]) -> String {
    r.iter()
        .map(|r| r.to_string())
        .collect::<Vec<_>>()
        .join(" ")
}

impl Supervisor {
    fn new(limit_s: u64) -> Supervisor {
        Supervisor {
            limit_s,
            deadline: Instant::now() + Duration::from_secs(limit_s),
            watchdog: Watchdog::Armed,
            stop: StopDeadline::None,
            interrupted: None,
            failed: false,
            poll: POLL,
        }
    }

    /// Forwards the stop signals received since the last call to every process
    /// still running (none once the testbed is gone).
    fn forward(&mut self, mut tb: Option<&mut Testbed>) {
        for sig in signal::take_pending() {
            self.interrupted = Some(sig);
            let who = tb.as_mut().map(|t| roles(&t.signal_running(sig)));
            let who = who.unwrap_or_default();
            let who = if who.is_empty() { "nobody" } else { &who };
            teleop_cli::say!(
                "{NAME}: {}: forwarded to {who}; waiting for them to flush",
                sig.name()
            );
            if self.stop == StopDeadline::None {
                self.stop = StopDeadline::At(Instant::now() + STOP_GRACE);
            }
        }
    }

    /// Until every process has ended: forward signals, fire the watchdog, enforce
    /// the stop deadline.
    fn watch(&mut self, tb: &mut Testbed) {
        self.watch_with(tb, || None);
    }

    /// [`Supervisor::watch`], and once `gone` names something the run cannot go on
    /// without (a host's tunnel), that is said, every process is sent SIGTERM and the
    /// run failed.
    fn watch_with(&mut self, tb: &mut Testbed, mut gone: impl FnMut() -> Option<String>) {
        let mut told = false;
        loop {
            self.forward(Some(tb));
            if tb.reap() == 0 {
                return;
            }
            if !told && let Some(why) = gone() {
                told = true;
                teleop_cli::say!("{why}");
                tb.signal_running(Signal::Term);
                self.failed = true;
                if self.stop == StopDeadline::None {
                    self.stop = StopDeadline::At(Instant::now() + STOP_GRACE);
                }
            }
            let now = Instant::now();
            match (self.watchdog, self.stop) {
                (Watchdog::Armed, _) if now >= self.deadline => {
                    let who = roles(&tb.signal_running(Signal::Term));
                    teleop_cli::say!(
                        "{NAME}: watchdog: still running after {} s (duration + 60 s): {who}; sent SIGTERM",
                        self.limit_s
                    );
                    self.watchdog = Watchdog::Termed(now);
                    self.failed = true;
                }
                (Watchdog::Termed(at), _) if now >= at + TERM_GRACE => {
                    let who = roles(&tb.signal_running(Signal::Kill));
                    teleop_cli::say!(
                        "{NAME}: watchdog: still running 5 s after SIGTERM: {who}; sent SIGKILL"
                    );
                    self.watchdog = Watchdog::Killed;
                }
                (_, StopDeadline::At(at)) if now >= at => {
                    let sig = self.interrupted.map_or("SIGINT", Signal::name);
                    let who = roles(&tb.signal_running(Signal::Kill));
                    teleop_cli::say!("{NAME}: not stopped 15 s after {sig}: {who}; sent SIGKILL");
                    self.stop = StopDeadline::Fired;
                    self.failed = true;
                }
                _ => {}
            }
            std::thread::sleep(self.poll);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(extra: &[&str]) -> RunArgs {
        #[derive(Parser)]
        struct Cli {
            #[command(flatten)]
            run: RunArgs,
        }
        let mut argv = vec!["run"];
        argv.extend(extra);
        Cli::try_parse_from(argv).expect("parse").run
    }

    /// The limit is the duration plus a minute, rounded as run.sh did.
    #[test]
    fn watchdog_limit_is_duration_plus_a_minute() {
        assert_eq!(watchdog_limit(3.0), 63);
        assert_eq!(watchdog_limit(2.5), 63);
        assert_eq!(watchdog_limit(20.0), 80);
        assert_eq!(watchdog_limit(-1.0), 60);
    }

    /// Exit codes: a signal wins, then a failure, then the merge's own code.
    #[test]
    fn exit_codes_as_documented() {
        assert_eq!(exit_code(Some(Signal::Int), true, 0), 130);
        assert_eq!(exit_code(Some(Signal::Term), false, 1), 143);
        assert_eq!(exit_code(None, true, 0), 1);
        assert_eq!(exit_code(None, false, 0), 0);
        assert_eq!(exit_code(None, false, 1), 1);
    }

    /// Bad --clock and --slaves values are refused with the field, value and what
    /// is allowed, exit 2.
    #[test]
    fn bad_options_are_named() {
        let e = args(&["--clock", "wall"]).validate().expect_err("clock");
        assert_eq!(
            e.to_string(),
            "--clock 'wall': allowed are realtime, lockstep"
        );
        assert_eq!(e.exit_code(), 2);
        let e = args(&["--rt-profile", "hard"])
            .validate()
            .expect_err("profile");
        assert!(
            e.to_string().contains("'hard'") && e.to_string().contains("none, soft, strict"),
            "{e}"
        );
        let e = args(&["--fifo", "100"]).validate().expect_err("fifo");
        assert!(e.to_string().contains("--fifo"), "{e}");
        let e = args(&["--slaves", "3x"]).validate().expect_err("slaves");
        assert_eq!(
            e.to_string(),
            "--slaves '3x': a whole number of slaves (at least 2) is allowed"
        );
        assert!(
            args(&["--slaves", "3", "--clock=lockstep"])
                .validate()
                .is_ok()
        );
        let e = args(&["--clock", "lockstep", "--trace-sched"])
            .validate()
            .expect_err("trace in lockstep");
        assert_eq!(e.exit_code(), 2);
        assert!(
            e.to_string()
                .starts_with("--trace-sched with --clock lockstep"),
            "{e}"
        );
        // --trace-sched needs the late wake-ups: it passes --attribute-late on.
        assert_eq!(args(&["--trace-sched"]).passthrough(), ["--attribute-late"]);
    }

    /// Flags reach the processes as given, in groups: overrides, pass-through, faults.
    #[test]
    fn flags_pass_through_unchanged() {
        let a = args(&[
            "--sampling=0.10",
            "--duration",
            "3",
            "--quiet",
            "--transport",
            "udp",
            "--outage",
            "2:5:8",
            "--loss",
            "0.1",
        ]);
        assert_eq!(a.overrides(), ["--sampling", "0.10", "--duration", "3"]);
        assert_eq!(a.certify_overrides(), ["--sampling", "0.10"]);
        assert_eq!(a.passthrough(), ["--transport", "udp", "--quiet"]);
        assert_eq!(a.faults(), ["--loss", "0.1", "--outage", "2:5:8"]);
    }

    /// With --hosts the processes get the tunnel's transport and, unless given, a
    /// join timeout long enough to start the other hosts by hand.
    #[test]
    fn hosts_flags() {
        let a = args(&["--hosts", "h.toml", "--host", "a", "--quiet"]);
        assert_eq!(
            a.passthrough(),
            [
                "--transport",
                "iceoryx2+zenoh",
                "--join-timeout",
                "300",
                "--quiet"
            ]
        );
        let a = args(&["--hosts", "h.toml", "--host", "a", "--join-timeout", "9"]);
        assert_eq!(
            a.passthrough(),
            ["--transport", "iceoryx2+zenoh", "--join-timeout", "9"]
        );
        assert!(a.validate().is_ok());
        let e = args(&["--hosts", "h.toml"])
            .validate()
            .expect_err("no --host");
        assert_eq!(
            e.to_string(),
            "--hosts 'h.toml' without --host: name the host of the file this machine is (allowed: --host NAME)"
        );
        assert_eq!(e.exit_code(), 2);
    }

    /// A file in the caller's directory is made absolute; a built-in name wins over
    /// a file of that name; a missing file is left for the loader to name.
    #[test]
    fn scenario_resolution() {
        let dir = std::env::temp_dir().join(format!("teleop-launch-sc-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        std::fs::write(dir.join("mine.toml"), "").expect("write");
        std::fs::write(dir.join("free-motion"), "").expect("write");
        assert_eq!(
            resolve_scenario("mine.toml", &dir),
            dir.join("mine.toml").display().to_string()
        );
        assert_eq!(resolve_scenario("free-motion", &dir), "free-motion");
        assert_eq!(resolve_scenario("absent.toml", &dir), "absent.toml");
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// The watchdog SIGTERMs what outlives the limit, SIGKILLs what ignores that 5 s
    /// later, and marks the run failed; a process that ends in time is left alone.
    #[test]
    fn watchdog_terms_then_kills() {
        let dir = std::env::temp_dir().join(format!("teleop-launch-wd-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("dir");
        // `sh` plays every role; the scheduler ignores SIGTERM, the master does not.
        std::fs::write(
            dir.join("scheduler"),
            "#!/bin/sh\ntrap '' TERM\nwhile :; do sleep 0.1; done\n",
        )
        .expect("write");
        std::fs::write(dir.join("master"), "#!/bin/sh\nexec sleep 30\n").expect("write");
        std::fs::write(dir.join("slave"), "#!/bin/sh\nexit 0\n").expect("write");
        for b in ["scheduler", "master", "slave"] {
            use std::os::unix::fs::PermissionsExt;
            std::fs::set_permissions(dir.join(b), std::fs::Permissions::from_mode(0o755))
                .expect("chmod");
        }
        let spec = Spec {
            bin_dir: dir.clone(),
            cwd: None,
            flags: vec![],
            output: Output::Logs {
                dir: dir.clone(),
                naming: LogNaming::Role,
            },
            env: vec![],
            enter: Default::default(),
        };
        let mut tb = Testbed::start(spec, 1).expect("start");
        let begin = Instant::now();
        let mut sup = Supervisor::new(1);
        sup.watch(&mut tb);
        let took = begin.elapsed();
        assert!(sup.failed);
        assert_eq!(sup.watchdog, Watchdog::Killed);
        assert!(sup.interrupted.is_none());
        assert!(
            took >= Duration::from_secs(6) && took < Duration::from_secs(9),
            "{took:?}"
        );
        let r = tb.results().expect("results");
        assert_eq!(r[0].signal, Some(libc::SIGKILL), "{r:?}");
        assert_eq!(r[1].signal, Some(libc::SIGTERM), "{r:?}");
        assert_eq!(r[2].code, Some(0), "{r:?}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
