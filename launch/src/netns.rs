//! `scripts/run.sh --netns`: one machine as several hosts. Each process of the run
//! (the scheduler, the master, every slave) gets a host of its own: a network
//! namespace joined to the others by a veth pair on one bridge, and a private mount
//! namespace with tmpfs on `/dev/shm` and `/tmp/iceoryx2`, so that iceoryx2's shared
//! memory does not reach across (network namespaces alone share it, and the tunnel
//! would never be used). Per host, one Zenoh tunnel
//! (`iox2-link-tunnel-zenoh`, iceoryx2's link over Zenoh) bridges exactly the run's
//! services, `teleop/<prefix>/*`; the processes themselves keep iceoryx2 and link
//! no Zenoh.
//!
//! Per host, a holder process (`sleep infinity` in both namespaces) keeps the mount
//! namespace alive; the role's process and the tunnel enter it with `nsenter`. The
//! role's process starts first and creates every service it uses with the run's QoS;
//! the tunnel starts once they exist, since a tunnel that mirrors a remote service
//! first creates it with iceoryx2's defaults, which the role would then refuse.
//!
//! The Zenoh topology is a star around the scheduler's host, which every message
//! crosses once: each other host listens on its own address and connects to the
//! scheduler's; scouting is off.
//!
//! The tunnel ([`Tunnel`]), its Zenoh configuration ([`zenoh_config`]) and the
//! readiness rule ([`needed_services`], [`services_ready`]) are also those of
//! `--hosts` (`crate::hosts`), where each real machine is one such host.
//!
//! Names carry the launcher's pid (`tb<pid>-<k>`, bridge `tb<pid>br`, veth
//! `tb<pid>v<k>`/`tb<pid>p<k>`): [`remove_stale`] deletes those of a launcher that
//! is no longer alive, and [`Hosts`]'s drop removes its own, after Ctrl-C too.

use crate::testbed::Role;
use std::collections::BTreeSet;
use std::ffi::OsString;
use std::fmt;
use std::io;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The tunnel's executable (crate `iceoryx2-integrations-zenoh-link-tunnel-cli`,
/// installed by `scripts/deps.sh --netns`).
pub const TUNNEL: &str = "iox2-link-tunnel-zenoh";
/// The Zenoh port every host listens on (each on its own address).
const ZENOH_PORT: u16 = 7447;
/// How long a host's role has to create its services before its tunnel starts
/// anyway (the tunnel then mirrors with defaults, and the role's error says so).
pub const SERVICES_WAIT: Duration = Duration::from_secs(10);

/// The tunnel's wake-up flags: `$TELEOP_TUNNEL_FLAGS` (split on spaces) when set,
/// else [`DEFAULT_TUNNEL_FLAGS`].
fn tunnel_flags() -> Vec<String> {
    match std::env::var("TELEOP_TUNNEL_FLAGS") {
        Ok(f) if !f.trim().is_empty() => f.split_whitespace().map(str::to_string).collect(),
        _ => DEFAULT_TUNNEL_FLAGS.iter().map(|s| s.to_string()).collect(),
    }
}

/// Wake on remote data at once, and poll the local side every 10 ms (the probe:
/// reactive alone wedged under load).
pub const DEFAULT_TUNNEL_FLAGS: [&str; 3] = ["--reactive", "--poll", "10"];

/// Why the hosts could not be set up.
#[derive(Debug)]
pub enum NetnsError {
    /// Not root: namespaces, a bridge and mounts need CAP_SYS_ADMIN and CAP_NET_ADMIN
    /// (exit 2).
    NotRoot,
    /// A tool is missing (exit 2).
    Missing { tool: String, hint: String },
    /// A set-up command failed (exit 1).
    Step {
        what: String,
        command: String,
        stderr: String,
    },
    /// A process could not be started or looked at (exit 1).
    Io { what: String, source: io::Error },
}

impl fmt::Display for NetnsError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            NetnsError::NotRoot => f.write_str(
                "--netns needs root: it creates network namespaces, a bridge, veth links and tmpfs mounts",
            ),
            NetnsError::Missing { tool, hint } => write!(f, "--netns needs `{tool}`: {hint}"),
            NetnsError::Step {
                what,
                command,
                stderr,
            } => write!(f, "{what}: `{command}` failed: {}", stderr.trim_end()),
            NetnsError::Io { what, source } => write!(f, "{what}: {source}"),
        }
    }
}

impl std::error::Error for NetnsError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            NetnsError::Io { source, .. } => Some(source),
            _ => None,
        }
    }
}

impl NetnsError {
    /// 2 for what the user must fix before anything can start, 1 otherwise.
    pub fn exit_code(&self) -> u8 {
        match self {
            NetnsError::NotRoot | NetnsError::Missing { .. } => 2,
            _ => 1,
        }
    }
}

/// Runs `args` (the program first); its stderr in the error.
fn sh(what: &str, args: &[&str]) -> Result<(), NetnsError> {
    let out = Command::new(args[0])
        .args(&args[1..])
        .stdin(Stdio::null())
        .output()
        .map_err(|source| NetnsError::Io {
            what: format!("{what}: cannot run {}", args[0]),
            source,
        })?;
    if out.status.success() {
        return Ok(());
    }
    Err(NetnsError::Step {
        what: what.into(),
        command: args.join(" "),
        stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
    })
}

/// Where `tool` is: on PATH, or in `~/.cargo/bin` (where `cargo install` puts it).
pub fn find_tool(tool: &str) -> Option<PathBuf> {
    let home = std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cargo/bin"));
    std::env::var_os("PATH")
        .map(|p| std::env::split_paths(&p).collect::<Vec<_>>())
        .unwrap_or_default()
        .into_iter()
        .chain(home)
        .map(|d| d.join(tool))
        .find(|p| p.is_file())
}

/// Checks what `--netns` needs before anything is created: root, `ip`, `unshare`,
/// `nsenter` and the tunnel. Returns the tunnel's path.
pub fn preflight() -> Result<PathBuf, NetnsError> {
    // SAFETY: geteuid has no preconditions and cannot fail.
    if unsafe { libc::geteuid() } != 0 {
        return Err(NetnsError::NotRoot);
    }
    for (tool, package) in [
        ("ip", "iproute2"),
        ("unshare", "util-linux"),
        ("nsenter", "util-linux"),
    ] {
        if find_tool(tool).is_none() {
            return Err(NetnsError::Missing {
                tool: tool.into(),
                hint: format!("apt-get install {package}"),
            });
        }
    }
    find_tool(TUNNEL).ok_or_else(|| NetnsError::Missing {
        tool: TUNNEL.into(),
        hint: TUNNEL_HINT.into(),
    })
}

/// How to get the tunnel when it is missing.
pub const TUNNEL_HINT: &str = "scripts/deps.sh --netns installs it (cargo install --locked iceoryx2-integrations-zenoh-link-tunnel-cli --version 0.10.0, about 8 minutes on 2 cores)";

/// The Zenoh configuration of one host of the star: listen on `listen`, connect to
/// `connect` (the scheduler's host's endpoint; none on that host); scouting off, so
/// that no host connects to any but those named.
pub fn zenoh_config(listen: &str, connect: &[String]) -> String {
    let config = serde_json::json!({
        "mode": "peer",
        "listen": { "endpoints": [listen] },
        "connect": { "endpoints": connect },
        "scouting": { "multicast": { "enabled": false }, "gossip": { "enabled": false } },
    });
    // JSON is JSON5; a `Value` of strings and bools always serialises.
    serde_json::to_string_pretty(&config).unwrap_or_default() + "\n"
}

/// The services `roles` create between them (the service table of the README):
/// every process `samples`, `control`, `status`; the master and the scheduler
/// `deliver-master`, a slave and the scheduler `deliver-slaves`.
pub fn needed_services(prefix: &str, roles: &[Role], realtime: bool) -> BTreeSet<String> {
    let mut what = vec!["samples", "control", "status"];
    // In real time the live view's too: each host creates its services before its
    // tunnel mirrors them with iceoryx2's defaults (lockstep has none).
    if realtime {
        what.push("reports");
        if roles.contains(&Role::Scheduler) {
            what.push("telemetry");
        }
    }
    if roles
        .iter()
        .any(|r| matches!(r, Role::Scheduler | Role::Master))
    {
        what.push("deliver-master");
    }
    if roles
        .iter()
        .any(|r| matches!(r, Role::Scheduler | Role::Slave(_)))
    {
        what.push("deliver-slaves");
    }
    what.into_iter()
        .map(|w| format!("teleop/{prefix}/{w}"))
        .collect()
}

/// Whether every service of `want` exists where `enter` runs a program (here when
/// empty): `scheduler services --prefix P` lists them.
pub fn services_ready(
    enter: &[OsString],
    scheduler: &Path,
    prefix: &str,
    want: &BTreeSet<String>,
) -> bool {
    let mut cmd = match enter.split_first() {
        Some((program, args)) => {
            let mut c = Command::new(program);
            c.args(args).arg(scheduler);
            c
        }
        None => Command::new(scheduler),
    };
    cmd.args(["services", "--prefix", prefix])
        .stderr(Stdio::null())
        .output()
        .is_ok_and(|o| {
            let have: BTreeSet<String> = String::from_utf8_lossy(&o.stdout)
                .lines()
                .map(|l| l.trim().to_string())
                .collect();
            want.is_subset(&have)
        })
}

/// Waits until `ready` (a host's role has created its services), at most
/// [`SERVICES_WAIT`]; whether it became ready. The tunnel starts either way: one that
/// mirrors with defaults makes the role refuse the service, naming it.
pub fn await_services(ready: impl Fn() -> bool) -> bool {
    let deadline = Instant::now() + SERVICES_WAIT;
    loop {
        if ready() {
            return true;
        }
        if Instant::now() >= deadline {
            return false;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// One running tunnel, stopped on drop (SIGINT, then SIGKILL after 2 s).
#[derive(Debug)]
pub struct Tunnel {
    child: Child,
    /// Its log file.
    pub log: PathBuf,
}

impl Tunnel {
    /// Starts the tunnel (`enter` first, when it runs in a host of `--netns`) with
    /// Zenoh configuration `config`, bridging `teleop/<prefix>/*` and woken by the
    /// run's processes; output into `log`. In a process group of its own, so that a
    /// Ctrl-C at the terminal reaches only the launcher, which stops the tunnel once
    /// its processes have flushed (a tunnel gone first would cut a host's Stop off).
    pub fn start(
        enter: &[OsString],
        tunnel: &Path,
        prefix: &str,
        config: &Path,
        log_path: &Path,
    ) -> Result<Tunnel, NetnsError> {
        use std::os::unix::process::CommandExt;
        let io = |what: String| move |source| NetnsError::Io { what, source };
        let log = std::fs::File::create(log_path)
            .map_err(io(format!("create {}", log_path.display())))?;
        let err = log
            .try_clone()
            .map_err(io(format!("create {}", log_path.display())))?;
        let mut cmd = match enter.split_first() {
            Some((program, args)) => {
                let mut c = Command::new(program);
                c.args(args).arg(tunnel);
                c
            }
            None => Command::new(tunnel),
        };
        cmd.arg("--zenoh-config")
            .arg(config)
            .args(["--allow", &format!("teleop/{prefix}/*")])
            .args(tunnel_flags())
            // Our processes notify it after every send (transport iceoryx2+zenoh).
            .args([
                "--listener",
                &teleop_runtime::transport::wake_service(prefix),
            ])
            .env("IOX2_LOG_LEVEL", "Warn")
            .stdin(Stdio::null())
            .stdout(log)
            .stderr(err)
            .process_group(0);
        crate::testbed::die_with_launcher(&mut cmd);
        let child = cmd
            .spawn()
            .map_err(io(format!("start {}", tunnel.display())))?;
        Ok(Tunnel {
            child,
            log: log_path.to_path_buf(),
        })
    }

    /// How it ended, once it has (reaped); `None` while it runs.
    pub fn ended(&mut self) -> Option<std::process::ExitStatus> {
        self.child.try_wait().ok().flatten()
    }
}

impl Drop for Tunnel {
    fn drop(&mut self) {
        if self.ended().is_none() {
            // SAFETY: kill(2) on our own child, not reaped yet (`ended` said so).
            unsafe { libc::kill(self.child.id() as i32, libc::SIGINT) };
            let deadline = Instant::now() + Duration::from_secs(2);
            while self.ended().is_none() && Instant::now() < deadline {
                std::thread::sleep(Duration::from_millis(10));
            }
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Deletes the namespaces and bridges of launchers that are no longer alive (a run
/// killed with SIGKILL leaves them); returns their names.
pub fn remove_stale() -> Vec<String> {
    let Ok(out) = Command::new("ip").args(["netns", "list"]).output() else {
        return Vec::new();
    };
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    let mut removed = Vec::new();
    let mut dead_pids = std::collections::BTreeSet::new();
    for name in text.lines().filter_map(|l| l.split_whitespace().next()) {
        let Some(pid) = launcher_of(name) else {
            continue;
        };
        if Path::new(&format!("/proc/{pid}")).exists() {
            continue;
        }
        // Processes still inside it (a holder orphaned by SIGKILL) are killed first.
        if let Ok(o) = Command::new("ip").args(["netns", "pids", name]).output() {
            for p in String::from_utf8_lossy(&o.stdout).split_whitespace() {
                if let Ok(p) = p.parse::<i32>() {
                    // SAFETY: kill(2) on a pid the kernel just listed in this
                    // namespace; at worst it has exited (ESRCH).
                    unsafe { libc::kill(p, libc::SIGKILL) };
                }
            }
        }
        if sh("remove a stale namespace", &["ip", "netns", "del", name]).is_ok() {
            removed.push(name.to_string());
        }
        dead_pids.insert(pid);
    }
    for pid in dead_pids {
        let bridge = format!("tb{pid}br");
        if sh("remove a stale bridge", &["ip", "link", "del", &bridge]).is_ok() {
            removed.push(bridge);
        }
    }
    removed
}

/// The launcher pid in a namespace name `tb<pid>-<k>`.
fn launcher_of(name: &str) -> Option<u32> {
    let rest = name.strip_prefix("tb")?;
    let (pid, k) = rest.split_once('-')?;
    k.parse::<usize>().ok()?;
    pid.parse().ok()
}

/// One host: its namespace, address and holder.
#[derive(Debug)]
pub struct Host {
    /// The role whose process runs here.
    pub role: Role,
    /// The network namespace's name.
    pub netns: String,
    /// Its address on the bridge.
    pub addr: std::net::Ipv4Addr,
    /// CLOCK_MONOTONIC of this host minus the machine's (s): its time namespace's
    /// offset (`--netns-skew`).
    pub skew_s: u64,
    holder: Child,
    /// The pid in the host's namespaces: the holder itself, or with a time
    /// namespace (which only children enter) its child.
    inside: u32,
    tunnel: Option<Tunnel>,
}

impl Host {
    /// The pid whose namespaces the host's processes enter.
    pub fn holder_pid(&self) -> u32 {
        self.inside
    }
}

/// Every host of a run, removed on drop.
#[derive(Debug)]
pub struct Hosts {
    pid: u32,
    pub hosts: Vec<Host>,
    bridge: String,
    /// The processes' working directory inside the hosts (`nsenter -m` would
    /// otherwise put them in `/`).
    cwd: PathBuf,
}

impl Hosts {
    /// Creates a bridge and one host per role (the scheduler's first, at .1); slave
    /// i's host gets a time namespace whose CLOCK_MONOTONIC runs i·`skew_s` seconds
    /// ahead of the machine's when `skew_s` > 0.
    pub fn create(roles: &[Role], cwd: &Path, skew_s: u64) -> Result<Hosts, NetnsError> {
        let pid = std::process::id();
        let bridge = format!("tb{pid}br");
        let mut hosts = Hosts {
            pid,
            hosts: Vec::new(),
            bridge: bridge.clone(),
            cwd: cwd.to_path_buf(),
        };
        sh(
            "create the bridge",
            &["ip", "link", "add", &bridge, "type", "bridge"],
        )?;
        sh("bring the bridge up", &["ip", "link", "set", &bridge, "up"])?;
        // A /24 of 10.0.0.0/8 per launcher pid: concurrent runs do not collide.
        let (a, b) = (100 + (pid >> 8) % 100, pid & 0xff);
        for (k, &role) in roles.iter().enumerate() {
            let addr = std::net::Ipv4Addr::new(10, a as u8, b as u8, k as u8 + 1);
            let skew = match role {
                Role::Slave(i) => skew_s * i as u64,
                _ => 0,
            };
            let host = hosts.add(k, role, addr, skew)?;
            hosts.hosts.push(host);
        }
        Ok(hosts)
    }

    fn add(
        &self,
        k: usize,
        role: Role,
        addr: std::net::Ipv4Addr,
        skew_s: u64,
    ) -> Result<Host, NetnsError> {
        let (ns, pid) = (format!("tb{}-{k}", self.pid), self.pid);
        let (outer, inner) = (format!("tb{pid}v{k}"), format!("tb{pid}p{k}"));
        let cidr = format!("{addr}/24");
        sh("create a namespace", &["ip", "netns", "add", &ns])?;
        let steps: [(&str, Vec<&str>); 7] = [
            (
                "create a veth pair",
                vec![
                    "ip", "link", "add", &outer, "type", "veth", "peer", "name", &inner,
                ],
            ),
            (
                "move the veth into the namespace",
                vec!["ip", "link", "set", &inner, "netns", &ns],
            ),
            (
                "attach the veth to the bridge",
                vec!["ip", "link", "set", &outer, "master", &self.bridge, "up"],
            ),
            (
                "address the host",
                vec!["ip", "-n", &ns, "addr", "add", &cidr, "dev", &inner],
            ),
            (
                "bring the host's link up",
                vec!["ip", "-n", &ns, "link", "set", &inner, "up"],
            ),
            (
                "bring the host's loopback up",
                vec!["ip", "-n", &ns, "link", "set", "lo", "up"],
            ),
            ("check the namespace", vec!["ip", "netns", "pids", &ns]),
        ];
        for (what, args) in &steps {
            sh(what, args)?;
        }
        // The holder: enter the network namespace, make a private mount namespace
        // with its own shared memory, and sleep there for the run.
        let script = "mount -t tmpfs tmpfs /dev/shm && mkdir -p /tmp/iceoryx2 \
             && mount -t tmpfs tmpfs /tmp/iceoryx2 && exec sleep infinity";
        let mut cmd = Command::new("ip");
        cmd.args(["netns", "exec", &ns, "unshare", "--mount", "--propagation"])
            .arg("private");
        if skew_s > 0 {
            // A time namespace takes its children only: unshare forks, and the
            // host's processes enter the child's namespaces.
            cmd.args(["--time", "--monotonic", &skew_s.to_string(), "--fork"]);
        }
        cmd.args(["sh", "-c", script])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped());
        crate::testbed::die_with_launcher(&mut cmd);
        let mut holder = cmd.spawn().map_err(|source| NetnsError::Io {
            what: format!("start the holder of {ns}"),
            source,
        })?;
        // Ready once it is `sleep`: `ip`, `unshare` and `sh` each exec the next, so
        // the pid stays the same and its mounts are made by then.
        let deadline = Instant::now() + Duration::from_secs(10);
        let pid = holder.id();
        let inside = loop {
            let candidate = match skew_s {
                0 => Some(pid),
                _ => std::fs::read_to_string(format!("/proc/{pid}/task/{pid}/children"))
                    .ok()
                    .and_then(|c| c.split_whitespace().next()?.parse().ok()),
            };
            if let Some(c) = candidate {
                let comm = std::fs::read_to_string(format!("/proc/{c}/comm"));
                if comm.is_ok_and(|x| x.trim() == "sleep") {
                    break c;
                }
            }
            if let Ok(Some(st)) = holder.try_wait() {
                let mut stderr = String::new();
                if let Some(mut e) = holder.stderr.take() {
                    let _ = io::Read::read_to_string(&mut e, &mut stderr);
                }
                return Err(NetnsError::Step {
                    what: format!("make {ns}'s private /dev/shm and /tmp/iceoryx2 ({st})"),
                    command: format!("ip netns exec {ns} unshare --mount … {script}"),
                    stderr,
                });
            }
            if Instant::now() > deadline {
                let _ = holder.kill();
                return Err(NetnsError::Step {
                    what: format!("start the holder of {ns}"),
                    command: "ip netns exec … sleep infinity".into(),
                    stderr: "not ready within 10 s".into(),
                });
            }
            std::thread::sleep(Duration::from_millis(5));
        };
        Ok(Host {
            role,
            netns: ns,
            addr,
            skew_s,
            holder,
            inside,
            tunnel: None,
        })
    }

    /// The command prefix that runs a program in `role`'s host.
    pub fn enter(&self, role: Role) -> Option<Vec<OsString>> {
        let h = self.hosts.iter().find(|h| h.role == role)?;
        let mut wd = OsString::from("--wd=");
        wd.push(&self.cwd);
        let mut e: Vec<OsString> = vec![
            "nsenter".into(),
            "-t".into(),
            h.holder_pid().to_string().into(),
            "-m".into(),
            "-n".into(),
        ];
        if h.skew_s > 0 {
            // Entering a time namespace needs no fork (nsenter execs as before).
            e.push("-T".into());
        }
        e.extend([wd, "--".into()]);
        Some(e)
    }

    /// The Zenoh configuration of host `k`: listen on its own address; every host
    /// but the scheduler's (the first) also connects to the scheduler's.
    pub fn zenoh_config(&self, k: usize) -> String {
        let endpoint = |h: &Host| format!("tcp/{}:{ZENOH_PORT}", h.addr);
        let connect = match k {
            0 => Vec::new(),
            _ => vec![endpoint(&self.hosts[0])],
        };
        zenoh_config(&endpoint(&self.hosts[k]), &connect)
    }

    /// Starts the tunnel of host `k`, bridging `teleop/<prefix>/*`, once `ready`
    /// says its role's services exist (or after [`SERVICES_WAIT`]); its log and
    /// Zenoh configuration go to `dir`.
    pub fn start_tunnel(
        &mut self,
        k: usize,
        tunnel: &Path,
        prefix: &str,
        dir: &Path,
        ready: impl Fn() -> bool,
    ) -> Result<(), NetnsError> {
        await_services(ready);
        let host = &self.hosts[k];
        let name = format!("tunnel-{}", host.role);
        let config = dir.join(format!("{name}.json5"));
        let io = |what: String| move |source| NetnsError::Io { what, source };
        std::fs::write(&config, self.zenoh_config(k))
            .map_err(io(format!("write {}", config.display())))?;
        let log_path = dir.join(format!("{name}.log"));
        let enter = self.enter(host.role).unwrap_or_default();
        let child = Tunnel::start(&enter, tunnel, prefix, &config, &log_path)?;
        self.hosts[k].tunnel = Some(child);
        Ok(())
    }

    /// The (network, mount) namespace inodes of a pid, to tell hosts apart.
    pub fn namespaces_of(pid: u32) -> Option<(u64, u64)> {
        use std::os::unix::fs::MetadataExt;
        let ino = |ns: &str| {
            std::fs::metadata(format!("/proc/{pid}/ns/{ns}"))
                .ok()
                .map(|m| m.ino())
        };
        Some((ino("net")?, ino("mnt")?))
    }

    /// `hosts.json`, which `teleop merge` copies into `summary.json`: the transport
    /// and, per process, its host (namespace), address and clock skew.
    pub fn describe(&self) -> serde_json::Value {
        let hosts: Vec<serde_json::Value> = self
            .hosts
            .iter()
            .map(|h| {
                serde_json::json!({
                    "role": h.role.to_string(),
                    "host": h.netns,
                    "address": h.addr.to_string(),
                    "monotonic_skew_s": h.skew_s,
                })
            })
            .collect();
        serde_json::json!({ "transport": "iceoryx2+zenoh", "hosts": hosts })
    }
}

impl Drop for Hosts {
    /// Tunnels, holders, namespaces, bridge: everything the run created. The tmpfs
    /// mounts (and every iceoryx2 file in them) go with the last process of each
    /// mount namespace.
    fn drop(&mut self) {
        for h in &mut self.hosts {
            // Stopped (SIGINT, then SIGKILL) before its host's holder goes.
            drop(h.tunnel.take());
            if h.inside != h.holder.id() {
                // SAFETY: kill(2) on the holder's child, which ends with it anyway.
                unsafe { libc::kill(h.inside as i32, libc::SIGKILL) };
            }
            let _ = h.holder.kill();
            let _ = h.holder.wait();
        }
        for h in &self.hosts {
            let _ = sh("remove a namespace", &["ip", "netns", "del", &h.netns]);
        }
        let _ = sh("remove the bridge", &["ip", "link", "del", &self.bridge]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_carry_the_launcher() {
        assert_eq!(launcher_of("tb1234-0"), Some(1234));
        assert_eq!(launcher_of("tb1234-12"), Some(1234));
        assert_eq!(launcher_of("tb1234"), None);
        assert_eq!(launcher_of("other-1"), None);
        assert_eq!(launcher_of("tbx-1"), None);
    }
}
