//! `scripts/run.sh --hosts FILE --host NAME`: one run across real machines. The
//! hosts file names the run's prefix and, per host, its name, the Zenoh endpoint the
//! others reach it on and the roles it runs:
//!
//! ```toml
//! prefix = "lab"
//! [[host]]
//! name = "alpha"
//! zenoh = "tcp/192.168.1.10:7447"
//! roles = ["scheduler", "master"]
//! [[host]]
//! name = "beta"
//! zenoh = "tcp/192.168.1.11:7447"
//! listen = "tcp/0.0.0.0:7447"       # optional: where to listen, when not `zenoh`
//! roles = ["slave1", "slave2"]
//! ```
//!
//! Every machine runs the same command with its own `--host`; its launcher starts
//! that host's roles and one Zenoh tunnel, exactly as one host of `--netns` does (the
//! same star: every host listens, every host but the scheduler's connects to the
//! scheduler's; the same readiness rule), only without namespaces: the machine is the
//! host. Each host writes its own files into its own run directory; the file names
//! are per role, so the directories copied together are one run for `teleop merge`.
//!
//! Everything here is checked before anything is started or written: unknown keys,
//! names, endpoints, every role of the scenario exactly once, the `--host` name.

use crate::layout::Layout;
use crate::netns::Tunnel;
use crate::testbed::Role;
use serde::Deserialize;
use std::collections::BTreeSet;
use std::fmt;
use std::io;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::SystemTime;

/// What a run of `--join-timeout` becomes with `--hosts` when not given (s): the
/// hosts are started by hand, one after the other.
pub const JOIN_TIMEOUT_S: u32 = 300;

/// The hosts file as written (unknown keys refused).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct FileText {
    prefix: String,
    #[serde(default)]
    host: Vec<HostText>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct HostText {
    name: String,
    zenoh: String,
    listen: Option<String>,
    roles: Vec<String>,
}

/// One host of the file, checked.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct HostSpec {
    /// Its name (`--host NAME`).
    pub name: String,
    /// The endpoint the other hosts connect to.
    pub zenoh: String,
    /// Where its tunnel listens (`zenoh` unless the file says otherwise).
    pub listen: String,
    /// The roles it runs, in the file's order.
    pub roles: Vec<Role>,
}

/// A hosts file, checked: names, endpoints and roles are each used once.
#[derive(Debug, Clone)]
pub struct HostsFile {
    /// The path as given (for messages).
    pub path: PathBuf,
    /// The run's service prefix.
    pub prefix: String,
    /// The hosts, in the file's order.
    pub hosts: Vec<HostSpec>,
}

/// A TOML error as "line L, column C: what".
fn toml_message(text: &str, e: &toml::de::Error) -> String {
    let what = e.message().trim().replace('\n', " ");
    match e.span() {
        Some(span) => {
            let at = span.start.min(text.len());
            let before = &text[..at];
            let line = before.matches('\n').count() + 1;
            let column = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
            format!("line {line}, column {column}: {what}")
        }
        None => what,
    }
}

/// What the prefix and a host name may be: what every process accepts as a prefix,
/// not starting with '.' or '-' (the run directory, the flags).
pub fn usable_name(s: &str) -> bool {
    teleop_runtime::transport::ServiceNames::new(s).is_ok()
        && !s.starts_with('.')
        && !s.starts_with('-')
}

const NAME_RULE: &str =
    "allowed are 1–64 characters of a-z, A-Z, 0-9, '-', '_', '.', not starting with '-' or '.'";

const ENDPOINT_RULE: &str = "allowed: tcp/<address>:<port>, the address an IPv4 address, [an IPv6 address] or a host name, the port in 1–65535";

/// A Zenoh TCP endpoint `tcp/<address>:<port>`; the address as written. `reachable`:
/// one another host can connect to (not 0.0.0.0 or [::]).
fn check_endpoint(e: &str, reachable: bool) -> Result<(), String> {
    let rest = e.strip_prefix("tcp/").ok_or(ENDPOINT_RULE)?;
    let (addr, port) = match rest.strip_prefix('[') {
        Some(v6) => {
            let (a, p) = v6.split_once("]:").ok_or(ENDPOINT_RULE)?;
            let ip: std::net::Ipv6Addr = a.parse().map_err(|_| ENDPOINT_RULE)?;
            if reachable && ip.is_unspecified() {
                return Err(unreachable());
            }
            (a, p)
        }
        None => {
            let (a, p) = rest.rsplit_once(':').ok_or(ENDPOINT_RULE)?;
            if a.bytes().all(|b| b.is_ascii_digit() || b == b'.') {
                let ip: std::net::Ipv4Addr = a.parse().map_err(|_| ENDPOINT_RULE)?;
                if reachable && ip.is_unspecified() {
                    return Err(unreachable());
                }
            } else if !host_name(a) {
                return Err(ENDPOINT_RULE.into());
            }
            (a, p)
        }
    };
    let port_ok = !port.is_empty()
        && port.bytes().all(|b| b.is_ascii_digit())
        && port.parse::<u16>().is_ok_and(|p| p > 0);
    if addr.is_empty() || !port_ok {
        return Err(ENDPOINT_RULE.into());
    }
    Ok(())
}

fn unreachable() -> String {
    "an address the other hosts connect to, not 0.0.0.0 or [::] (listen on those with `listen`)"
        .into()
}

/// A DNS name: dot-separated labels of 1–63 letters, digits and '-', not starting
/// or ending with '-', 253 characters at most.
fn host_name(s: &str) -> bool {
    !s.is_empty()
        && s.len() <= 253
        && s.split('.').all(|l| {
            !l.is_empty()
                && l.len() <= 63
                && l.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'-')
                && !l.starts_with('-')
                && !l.ends_with('-')
        })
}

/// The address part of an endpoint (for the copy hints: `scp ADDRESS:…`).
pub fn address_of(endpoint: &str) -> &str {
    let rest = endpoint.strip_prefix("tcp/").unwrap_or(endpoint);
    rest.rsplit_once(':').map_or(rest, |(a, _)| a)
}

/// Every role of a run of `n` slaves, in start order.
pub fn all_roles(n: usize) -> Vec<Role> {
    [Role::Scheduler, Role::Master]
        .into_iter()
        .chain((1..=n).map(Role::Slave))
        .collect()
}

/// "scheduler, master, slave1..slave3": the roles of a run of `n` slaves.
fn roles_of_run(n: usize) -> String {
    match n {
        0 => "scheduler, master".into(),
        1 => "scheduler, master, slave1".into(),
        _ => format!("scheduler, master, slave1..slave{n}"),
    }
}

impl HostsFile {
    /// Reads and checks `path` (relative to `caller`): its keys, the prefix, each
    /// host's name, endpoints and roles, and that no name, endpoint or role is used
    /// twice. Whether the roles are the run's is [`HostsFile::check_roles`].
    pub fn load(path: &Path, caller: &Path) -> Result<HostsFile, String> {
        let shown = path.display().to_string();
        let text = std::fs::read_to_string(caller.join(path)).map_err(|e| {
            format!("--hosts '{shown}': cannot read it: {e} (allowed: a TOML hosts file)")
        })?;
        let raw: FileText =
            toml::from_str(&text).map_err(|e| format!("{shown}: {}", toml_message(&text, &e)))?;
        let bad =
            |field: String, value: &str, why: &str| format!("{shown}: {field} '{value}': {why}");
        if !usable_name(&raw.prefix) {
            return Err(bad("prefix".into(), &raw.prefix, NAME_RULE));
        }
        if raw.host.is_empty() {
            return Err(format!(
                "{shown}: host: no [[host]] table (allowed: one [[host]] per machine, each with name, zenoh and roles)"
            ));
        }
        let mut hosts: Vec<HostSpec> = Vec::with_capacity(raw.host.len());
        // Where each role is, to name both hosts of a role given twice.
        let mut placed: Vec<(Role, usize)> = Vec::new();
        for (k, h) in raw.host.iter().enumerate() {
            let field = |key: &str| format!("host[{k}].{key}");
            if !usable_name(&h.name) {
                return Err(bad(field("name"), &h.name, NAME_RULE));
            }
            if let Some(j) = hosts.iter().position(|o| o.name == h.name) {
                return Err(bad(
                    field("name"),
                    &h.name,
                    &format!("host[{j}] has that name too (allowed: each name once)"),
                ));
            }
            check_endpoint(&h.zenoh, true).map_err(|why| bad(field("zenoh"), &h.zenoh, &why))?;
            if let Some(j) = hosts.iter().position(|o| o.zenoh == h.zenoh) {
                return Err(bad(
                    field("zenoh"),
                    &h.zenoh,
                    &format!(
                        "host[{j}] ('{}') has that endpoint too (allowed: each host its own)",
                        hosts[j].name
                    ),
                ));
            }
            let listen = h.listen.clone().unwrap_or_else(|| h.zenoh.clone());
            check_endpoint(&listen, false).map_err(|why| bad(field("listen"), &listen, &why))?;
            if h.roles.is_empty() {
                return Err(format!(
                    "{shown}: {} []: allowed: at least one role (scheduler, master or slave<i>)",
                    field("roles")
                ));
            }
            let mut roles = Vec::with_capacity(h.roles.len());
            for r in &h.roles {
                let role = Role::parse(r)
                    .filter(|p| p.to_string() == *r)
                    .ok_or_else(|| {
                        bad(
                            field("roles"),
                            r,
                            "allowed are scheduler, master, slave<i> (i = 1, 2, …)",
                        )
                    })?;
                if let Some(&(_, j)) = placed.iter().find(|(p, _)| *p == role) {
                    let other = &raw.host[j].name;
                    let why = match j == k {
                        true => format!("named twice on host '{other}'"),
                        false => format!("also on host[{j}] ('{other}')"),
                    };
                    return Err(bad(
                        field("roles"),
                        r,
                        &format!("{why} (allowed: each role on exactly one host)"),
                    ));
                }
                placed.push((role, k));
                roles.push(role);
            }
            hosts.push(HostSpec {
                name: h.name.clone(),
                zenoh: h.zenoh.clone(),
                listen,
                roles,
            });
        }
        Ok(HostsFile {
            path: path.to_path_buf(),
            prefix: raw.prefix,
            hosts,
        })
    }

    /// Every role of a run of `n` slaves on exactly one host, and no other role.
    pub fn check_roles(&self, n: usize) -> Result<(), String> {
        let shown = self.path.display();
        let run: BTreeSet<Role> = all_roles(n).into_iter().collect();
        for (k, h) in self.hosts.iter().enumerate() {
            if let Some(r) = h.roles.iter().find(|r| !run.contains(r)) {
                return Err(format!(
                    "{shown}: host[{k}].roles '{r}': the scenario has {n} slaves (allowed: {})",
                    roles_of_run(n)
                ));
            }
        }
        if let Some(r) = run.iter().find(|r| self.host_of(**r).is_none()) {
            return Err(format!(
                "{shown}: roles: '{r}' is on no host (allowed: every role of the run, {}, on exactly one host)",
                roles_of_run(n)
            ));
        }
        Ok(())
    }

    /// The host `name` (`--host`), or what is allowed.
    pub fn host(&self, name: &str) -> Result<&HostSpec, String> {
        self.hosts.iter().find(|h| h.name == name).ok_or_else(|| {
            let names: Vec<&str> = self.hosts.iter().map(|h| h.name.as_str()).collect();
            format!(
                "--host '{name}': allowed are {} (the hosts of {})",
                names.join(", "),
                self.path.display()
            )
        })
    }

    /// The host that runs `role`.
    pub fn host_of(&self, role: Role) -> Option<&HostSpec> {
        self.hosts.iter().find(|h| h.roles.contains(&role))
    }

    /// The scheduler's host: the centre of the star. Present once
    /// [`HostsFile::check_roles`] has passed.
    pub fn centre(&self) -> Option<&HostSpec> {
        self.host_of(Role::Scheduler)
    }

    /// The endpoints host `h` connects to: the scheduler's host's, unless it is it.
    pub fn connect_of(&self, h: &HostSpec) -> Vec<String> {
        match self.centre() {
            Some(c) if c.name != h.name => vec![c.zenoh.clone()],
            _ => Vec::new(),
        }
    }

    /// `hosts.json`, the same bytes on every host (so that copying the run
    /// directories together loses nothing) and what `teleop merge` puts into
    /// summary.json's `hosts`: the transport, the prefix, per role its host and
    /// endpoint (the shape of `--netns`'s), and the hosts as the file has them.
    pub fn describe(&self, n: usize) -> serde_json::Value {
        let roles: Vec<serde_json::Value> = all_roles(n)
            .into_iter()
            .filter_map(|r| {
                let h = self.host_of(r)?;
                Some(serde_json::json!({
                    "role": r.to_string(),
                    "host": h.name,
                    "address": h.zenoh,
                }))
            })
            .collect();
        let machines: Vec<serde_json::Value> = self
            .hosts
            .iter()
            .map(|h| {
                serde_json::json!({
                    "name": h.name,
                    "zenoh": h.zenoh,
                    "listen": h.listen,
                    "roles": h.roles.iter().map(Role::to_string).collect::<Vec<_>>(),
                })
            })
            .collect();
        serde_json::json!({
            "transport": "iceoryx2+zenoh",
            "prefix": self.prefix,
            "hosts": roles,
            "machines": machines,
        })
    }

    /// `host-<name>.json`: what this host was and did (its name, roles, where its
    /// tunnel listened and what it connected to, the machine's hostname, the run
    /// directory and hosts file as seen here).
    pub fn describe_host(&self, h: &HostSpec, out: &Path, file: &Path) -> serde_json::Value {
        let hostname = std::fs::read_to_string("/proc/sys/kernel/hostname")
            .map(|s| s.trim().to_string())
            .unwrap_or_default();
        serde_json::json!({
            "name": h.name,
            "roles": h.roles.iter().map(Role::to_string).collect::<Vec<_>>(),
            "zenoh": h.zenoh,
            "listen": h.listen,
            "connect": self.connect_of(h),
            "scheduler_host": self.centre().map(|c| c.name.clone()),
            "hostname": hostname,
            "out": out.display().to_string(),
            "hosts_file": file.display().to_string(),
        })
    }
}

/// The run-directory files that show `role` ran and finished writing: its trace and
/// stats, and for the scheduler also the effective scenario and the grants.
pub fn files_of(role: Role) -> Vec<String> {
    match role {
        Role::Scheduler => vec![
            "scenario.toml".into(),
            "grants.csv".into(),
            "scheduler.stats.json".into(),
        ],
        r => vec![format!("{r}.trace.csv"), format!("{r}.stats.json")],
    }
}

/// Why a host of `--hosts` could not run.
#[derive(Debug)]
pub enum HostsError {
    /// The hosts file, `--host`, `--prefix` or the run directory is refused (exit 2).
    BadInput(String),
    /// Writing a file or starting the tunnel failed (exit 1).
    Io { what: String, source: io::Error },
    /// The tunnel could not be started (exit 1).
    Tunnel(crate::netns::NetnsError),
}

impl fmt::Display for HostsError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            HostsError::BadInput(m) => f.write_str(m),
            HostsError::Io { what, source } => write!(f, "{what}: {source}"),
            HostsError::Tunnel(e) => write!(f, "{e}"),
        }
    }
}

impl std::error::Error for HostsError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            HostsError::Io { source, .. } => Some(source),
            HostsError::Tunnel(e) => Some(e),
            HostsError::BadInput(_) => None,
        }
    }
}

impl HostsError {
    /// 2 for what the user must fix before anything starts, 1 otherwise.
    pub fn exit_code(&self) -> u8 {
        match self {
            HostsError::BadInput(_) => 2,
            HostsError::Io { .. } | HostsError::Tunnel(_) => 1,
        }
    }
}

/// A path as a shell word: as it is when it needs no quoting, else in single quotes.
fn shell_word(s: &str) -> String {
    let plain = !s.is_empty()
        && s.bytes()
            .all(|b| b.is_ascii_alphanumeric() || b"/._-+:@,=".contains(&b));
    match plain {
        true => s.to_string(),
        false => format!("'{}'", s.replace('\'', "'\\''")),
    }
}

/// One machine's part of a run across real hosts: the file and this host.
#[derive(Debug, Clone)]
pub struct HostsPlan {
    /// The hosts file, checked.
    pub file: HostsFile,
    /// This machine's host of it (`--host`).
    pub me: HostSpec,
    /// The hosts file's absolute path here.
    pub file_path: PathBuf,
    /// How long the processes wait for the other hosts (s, rounded up).
    pub join_timeout_s: u64,
}

impl HostsPlan {
    /// Loads `file` (relative to `caller`) and picks host `name`; a `--prefix` must
    /// be the file's (`prefix_flag`), `join_timeout` is `--join-timeout` as given
    /// (already checked) or [`JOIN_TIMEOUT_S`].
    pub fn load(
        file: &Path,
        name: &str,
        prefix_flag: Option<&str>,
        join_timeout: Option<&str>,
        caller: &Path,
    ) -> Result<HostsPlan, HostsError> {
        let hosts = HostsFile::load(file, caller).map_err(HostsError::BadInput)?;
        let me = hosts.host(name).map_err(HostsError::BadInput)?.clone();
        if let Some(p) = prefix_flag.filter(|p| !p.is_empty() && *p != hosts.prefix) {
            return Err(HostsError::BadInput(format!(
                "--prefix '{p}' with --hosts: the run's prefix is the hosts file's, '{}' (allowed: no --prefix, or '{}')",
                hosts.prefix, hosts.prefix
            )));
        }
        let join_timeout_s = join_timeout
            .and_then(|t| t.trim().parse::<f64>().ok())
            .map_or(u64::from(JOIN_TIMEOUT_S), |t| t.max(0.0).ceil() as u64);
        Ok(HostsPlan {
            file_path: caller.join(file),
            file: hosts,
            me,
            join_timeout_s,
        })
    }

    /// The run directory must not hold this host's roles' files of an earlier run:
    /// they would be overwritten, or merged as if of this one.
    pub fn check_out(&self, out: &Path) -> Result<(), HostsError> {
        let found: Vec<String> = self
            .me
            .roles
            .iter()
            .flat_map(|&r| files_of(r))
            .filter(|f| out.join(f).exists())
            .collect();
        if found.is_empty() {
            return Ok(());
        }
        Err(HostsError::BadInput(format!(
            "--out '{}': holds {} of an earlier run (allowed: a directory without this host's files; leave --out out for a fresh one)",
            out.display(),
            found.join(", ")
        )))
    }

    /// `hosts.json` (the run's, the same on every host) and `host-<name>.json` (this
    /// host's).
    pub fn write_descriptions(&self, out: &Path, n: usize) -> Result<(), HostsError> {
        let mine = format!("host-{}.json", self.me.name);
        for (name, value) in [
            ("hosts.json".to_string(), self.file.describe(n)),
            (
                mine.clone(),
                self.file.describe_host(&self.me, out, &self.file_path),
            ),
        ] {
            let path = out.join(&name);
            teleop_files::write_json(&path, &value).map_err(|source| HostsError::Io {
                what: format!("write {}", path.display()),
                source,
            })?;
        }
        Ok(())
    }

    /// Starts this host's tunnel (listen on its endpoint, connect to the scheduler's
    /// host's) once its processes have created every service they use, or after
    /// [`crate::netns::SERVICES_WAIT`]; its configuration and log go to `out` as
    /// `tunnel-<name>.json5` and `tunnel-<name>.log`.
    pub fn start_tunnel(
        &self,
        tunnel: &Path,
        scheduler: &Path,
        out: &Path,
        realtime: bool,
    ) -> Result<Tunnel, HostsError> {
        let prefix = &self.file.prefix;
        let want = crate::netns::needed_services(prefix, &self.me.roles, realtime);
        let ready = crate::netns::await_services(|| {
            crate::netns::services_ready(&[], scheduler, prefix, &want)
        });
        if !ready {
            teleop_cli::say!(
                "run.sh: host {}: its processes had not created every service within {} s; the tunnel starts anyway",
                self.me.name,
                crate::netns::SERVICES_WAIT.as_secs()
            );
        }
        let connect = self.file.connect_of(&self.me);
        let config = out.join(format!("tunnel-{}.json5", self.me.name));
        std::fs::write(
            &config,
            crate::netns::zenoh_config(&self.me.listen, &connect),
        )
        .map_err(|source| HostsError::Io {
            what: format!("write {}", config.display()),
            source,
        })?;
        let log = out.join(format!("tunnel-{}.log", self.me.name));
        let t = Tunnel::start(&[], tunnel, prefix, &config, &log).map_err(HostsError::Tunnel)?;
        let to = match connect.first() {
            Some(c) => format!(", connecting to {c}"),
            None => String::new(),
        };
        teleop_cli::say!(
            "run.sh: host {} of {} ({}): Zenoh tunnel listening on {}{to}",
            self.me.name,
            self.file.path.display(),
            self.roles_text(),
            self.me.listen
        );
        Ok(t)
    }

    fn roles_text(&self) -> String {
        let r: Vec<String> = self.me.roles.iter().map(Role::to_string).collect();
        r.join(", ")
    }

    /// After this host's processes: on the scheduler's host, `teleop merge`, `teleop
    /// check` (and `teleop report` unless `no_report`) when every role's files are in
    /// `out` and written since `started` (a shared run directory), else the exact next
    /// step; on another host, where its run directory is and how to copy it. Returns
    /// the exit code the merge and check give (0 when there is nothing to merge yet).
    pub fn finish(&self, lay: &Layout, out: &Path, started: SystemTime, no_report: bool) -> i32 {
        let dir = out.display().to_string();
        let teleop = lay.bin("teleop").display().to_string();
        let Some(centre) = self.file.centre() else {
            return 1;
        };
        if centre.name != self.me.name {
            teleop_cli::outln!("run directory: {dir}");
            teleop_cli::outln!(
                "next: copy it into the run directory of host {} (the scheduler's), e.g. from here: scp -p {}/* {}:<its run directory>/  — then on {}: teleop merge <its run directory>",
                centre.name,
                shell_word(&dir),
                address_of(&centre.zenoh),
                centre.name
            );
            return 0;
        }
        // Copies keep their times (cp -a, scp -p): only files of this run count.
        let since = started
            .checked_sub(std::time::Duration::from_secs(2))
            .unwrap_or(started);
        let fresh = |f: &str| {
            std::fs::metadata(out.join(f))
                .and_then(|m| m.modified())
                .is_ok_and(|t| t >= since)
        };
        let away: Vec<&HostSpec> = self
            .file
            .hosts
            .iter()
            .filter(|h| h.name != self.me.name)
            .filter(|h| {
                h.roles
                    .iter()
                    .any(|&r| !files_of(r).iter().all(|f| fresh(f)))
            })
            .collect();
        if !away.is_empty() {
            teleop_cli::outln!("run directory: {dir}");
            teleop_cli::outln!("next, to merge the run here:");
            for (k, h) in away.iter().enumerate() {
                let roles: Vec<String> = h.roles.iter().map(Role::to_string).collect();
                teleop_cli::outln!(
                    "  {}. copy host {}'s run directory ({} ran there; it printed the directory at its end) into this one: scp -p '{}:<its run directory>/*' {}/",
                    k + 1,
                    h.name,
                    roles.join(", "),
                    address_of(&h.zenoh),
                    shell_word(&dir)
                );
            }
            teleop_cli::outln!(
                "  {}. {} merge {dir} && {} check {dir}   ({} report {dir} draws the plots)",
                away.len() + 1,
                shell_word(&teleop),
                shell_word(&teleop),
                shell_word(&teleop)
            );
            return 0;
        }
        let step = |what: &str| match Command::new(&teleop).arg(what).arg(out).status() {
            Ok(st) => st.code().unwrap_or(1),
            Err(e) => {
                teleop_cli::say!("run.sh: cannot run teleop {what}: {e}");
                1
            }
        };
        let merge = step("merge");
        let check = match out.join("trace.csv").is_file() {
            true => step("check"),
            false => 1,
        };
        if !no_report && out.join("trace.csv").is_file() {
            let ok = Command::new(&teleop)
                .arg("report")
                .arg(out)
                .stdout(std::process::Stdio::null())
                .status()
                .is_ok_and(|s| s.success());
            if !ok {
                teleop_cli::say!("run.sh: warning: teleop report failed");
            }
        }
        teleop_cli::outln!("run directory: {dir}");
        if merge != 0 { merge } else { check }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn load(text: &str) -> Result<HostsFile, String> {
        let dir = std::env::temp_dir().join(format!("teleop-hosts-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join(format!("h{}.toml", count()));
        std::fs::write(&path, text).expect("write");
        let r = HostsFile::load(&path, &dir).map_err(|e| {
            e.replace(&format!("{}: ", path.display()), "F: ")
                .replace(&path.display().to_string(), "F")
        });
        let _ = std::fs::remove_file(&path);
        r
    }

    fn count() -> usize {
        static N: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
        N.fetch_add(1, std::sync::atomic::Ordering::Relaxed)
    }

    const TWO: &str = "prefix = \"lab\"\n\
        [[host]]\nname = \"alpha\"\nzenoh = \"tcp/192.168.1.10:7447\"\nroles = [\"scheduler\", \"master\"]\n\
        [[host]]\nname = \"beta\"\nzenoh = \"tcp/beta.lab:7447\"\nlisten = \"tcp/0.0.0.0:7447\"\nroles = [\"slave1\", \"slave2\"]\n";

    /// The README's two hosts load: roles, listen defaulting to zenoh, the star.
    #[test]
    fn two_hosts_load() {
        let f = load(TWO).expect("loads");
        assert_eq!(f.prefix, "lab");
        assert_eq!(f.hosts[0].roles, [Role::Scheduler, Role::Master]);
        assert_eq!(f.hosts[0].listen, "tcp/192.168.1.10:7447");
        assert_eq!(f.hosts[1].listen, "tcp/0.0.0.0:7447");
        assert!(f.check_roles(2).is_ok());
        assert_eq!(f.connect_of(&f.hosts[0]), Vec::<String>::new());
        assert_eq!(f.connect_of(&f.hosts[1]), ["tcp/192.168.1.10:7447"]);
        assert_eq!(address_of(&f.hosts[1].zenoh), "beta.lab");
        assert_eq!(
            f.host("gamma")
                .expect_err("gamma")
                .replace(&f.path.display().to_string(), "F"),
            "--host 'gamma': allowed are alpha, beta (the hosts of F)"
        );
        let d = f.describe(2);
        assert_eq!(d["hosts"][3]["role"], "slave2");
        assert_eq!(d["hosts"][3]["host"], "beta");
    }

    /// Each mistake is refused naming the field, the value and what is allowed.
    #[test]
    fn mistakes_are_named() {
        let cases: [(&str, &str); 9] = [
            (
                "prefix = \"lab\"\nfoo = 1\n",
                "F: line 2, column 1: unknown field `foo`, expected `prefix` or `host`",
            ),
            (
                "prefix = \"a/b\"\n[[host]]\nname = \"a\"\nzenoh = \"tcp/1.2.3.4:1\"\nroles = [\"scheduler\"]\n",
                "F: prefix 'a/b': allowed are 1–64 characters of a-z, A-Z, 0-9, '-', '_', '.', not starting with '-' or '.'",
            ),
            (
                "prefix = \"p\"\n",
                "F: host: no [[host]] table (allowed: one [[host]] per machine, each with name, zenoh and roles)",
            ),
            (
                &TWO.replace("beta\"", "alpha\""),
                "F: host[1].name 'alpha': host[0] has that name too (allowed: each name once)",
            ),
            (
                &TWO.replace("tcp/beta.lab:7447", "tcp/1.2.3:7447"),
                &format!("F: host[1].zenoh 'tcp/1.2.3:7447': {ENDPOINT_RULE}"),
            ),
            (
                &TWO.replace("tcp/beta.lab:7447", "tcp/10.0.0.2:70000"),
                &format!("F: host[1].zenoh 'tcp/10.0.0.2:70000': {ENDPOINT_RULE}"),
            ),
            (
                &TWO.replace("tcp/192.168.1.10:7447", "tcp/0.0.0.0:7447"),
                "F: host[0].zenoh 'tcp/0.0.0.0:7447': an address the other hosts connect to, not 0.0.0.0 or [::] (listen on those with `listen`)",
            ),
            (
                &TWO.replace("\"slave2\"", "\"master\""),
                "F: host[1].roles 'master': also on host[0] ('alpha') (allowed: each role on exactly one host)",
            ),
            (
                &TWO.replace("\"slave2\"", "\"slave02\""),
                "F: host[1].roles 'slave02': allowed are scheduler, master, slave<i> (i = 1, 2, …)",
            ),
        ];
        for (text, want) in cases {
            assert_eq!(load(text).expect_err(text), want, "{text}");
        }
        let f = load(TWO).expect("loads");
        let strip = |e: String| e.replace(&f.path.display().to_string(), "F");
        assert_eq!(
            strip(f.check_roles(3).expect_err("3")),
            "F: roles: 'slave3' is on no host (allowed: every role of the run, scheduler, master, slave1..slave3, on exactly one host)"
        );
        assert_eq!(
            strip(f.check_roles(1).expect_err("1")),
            "F: host[1].roles 'slave2': the scenario has 1 slaves (allowed: scheduler, master, slave1)"
        );
    }

    /// Endpoints: IPv4, [IPv6] and host names with a port; nothing else.
    #[test]
    fn endpoints() {
        for ok in ["tcp/10.0.0.1:7447", "tcp/[fe80::1]:1", "tcp/a-b.c:65535"] {
            assert!(check_endpoint(ok, true).is_ok(), "{ok}");
        }
        for bad in [
            "udp/10.0.0.1:7447",
            "tcp/10.0.0.1",
            "tcp/10.0.0.1:0",
            "tcp/:7447",
            "tcp/-a:7447",
            "tcp/[zz]:7447",
            "tcp/a b:7447",
            "tcp/10.0.0.1:7447#iface=eth0",
        ] {
            assert!(check_endpoint(bad, true).is_err(), "{bad}");
        }
        assert!(check_endpoint("tcp/[::]:7447", false).is_ok());
        assert!(check_endpoint("tcp/[::]:7447", true).is_err());
    }
}
