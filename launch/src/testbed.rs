//! The process testbed as a set of child processes: start the scheduler, the master
//! and N slaves with the same flags, signal one, restart a slave, wait with a
//! watchdog, and reap them. The launcher (`run`), the soak and the end-to-end tests
//! all use this one type.
//!
//! Safety against pid reuse: a process is signalled through a pidfd opened right
//! after it was started (when its pid cannot be anyone else's yet), so a signal to a
//! process that has ended and been reaped fails with ESRCH instead of reaching
//! whatever process the OS gave that number next.

use crate::signal::{self, Signal};
use std::ffi::OsString;
use std::fmt;
use std::io::{self, Read};
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use teleop_common::RobotId;

/// What a process of the testbed is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Role {
    /// `scheduler`.
    Scheduler,
    /// `master`.
    Master,
    /// `slave --id i`, i 1-based.
    Slave(usize),
}

impl Role {
    /// The binary that plays the role.
    pub fn binary(self) -> &'static str {
        match self {
            Role::Scheduler => "scheduler",
            Role::Master => "master",
            Role::Slave(_) => "slave",
        }
    }

    /// The robot it is, `None` for the scheduler.
    pub fn robot(self) -> Option<RobotId> {
        match self {
            Role::Scheduler => None,
            Role::Master => Some(RobotId::Master),
            Role::Slave(i) => Some(RobotId::Slave(i)),
        }
    }

    /// Parses `scheduler`, `master`, `slave<i>`.
    pub fn parse(name: &str) -> Option<Role> {
        match name {
            "scheduler" => Some(Role::Scheduler),
            _ => RobotId::parse(name).map(|r| match r {
                RobotId::Master => Role::Master,
                RobotId::Slave(i) => Role::Slave(i),
            }),
        }
    }
}

/// A robot's role is its [`RobotId`]'s name, the scheduler's `scheduler`.
impl fmt::Display for Role {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.robot() {
            Some(r) => r.fmt(f),
            None => f.write_str("scheduler"),
        }
    }
}

/// Where a process's output goes.
#[derive(Debug, Clone)]
pub enum Output {
    /// Stdout discarded, stderr kept in memory and returned in its [`ProcResult`]
    /// (the tests').
    Capture,
    /// Stdout and stderr both into a log file in `dir`.
    Logs {
        /// The run directory.
        dir: PathBuf,
        /// How the file is named.
        naming: LogNaming,
    },
}

/// The name of a process's log file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LogNaming {
    /// `<role>.log` (a run, where no process is restarted).
    Role,
    /// `<role>.<n>.log`, n the process's index in [`Testbed::procs`] (a soak, where
    /// a role has many processes).
    RoleAndIndex,
}

/// How every process of a testbed is started.
#[derive(Debug, Clone)]
pub struct Spec {
    /// The directory holding `scheduler`, `master` and `slave`.
    pub bin_dir: PathBuf,
    /// The processes' working directory (the launcher's when `None`).
    pub cwd: Option<PathBuf>,
    /// Flags every process gets after its own (`--id i` for a slave).
    pub flags: Vec<OsString>,
    /// Where their output goes.
    pub output: Output,
    /// Environment variables set for every process.
    pub env: Vec<(OsString, OsString)>,
    /// Per role, a command that runs the process elsewhere (`nsenter …` into its
    /// host under `--netns`); the process runs directly when its role has none.
    pub enter: std::collections::BTreeMap<Role, Vec<OsString>>,
}

impl Spec {
    /// The directory the running executable lives in: the launcher's binaries sit
    /// beside it (target/release).
    pub fn own_bin_dir() -> io::Result<PathBuf> {
        let exe = std::env::current_exe()?;
        exe.parent()
            .map(Path::to_path_buf)
            .ok_or_else(|| io::Error::other(format!("{} has no directory", exe.display())))
    }
}

/// Why a process could not be started, signalled or waited for.
#[derive(Debug)]
pub enum LaunchError {
    /// The log file could not be created.
    Log { path: PathBuf, source: io::Error },
    /// The binary could not be started.
    Spawn {
        role: Role,
        binary: PathBuf,
        source: io::Error,
    },
    /// A signal could not be sent (other than to a process that has ended).
    Signal {
        role: Role,
        pid: u32,
        signal: Signal,
        source: io::Error,
    },
    /// Waiting for a process failed.
    Wait { role: Role, source: io::Error },
    /// No process of that role was started.
    NoSuchRole(Role),
}

impl fmt::Display for LaunchError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            LaunchError::Log { path, source } => {
                write!(f, "cannot create {}: {source}", path.display())
            }
            LaunchError::Spawn {
                role,
                binary,
                source,
            } => write!(f, "cannot start {role} ({}): {source}", binary.display()),
            LaunchError::Signal {
                role,
                pid,
                signal,
                source,
            } => write!(
                f,
                "cannot send {} to {role} (pid {pid}): {source}",
                signal.name()
            ),
            LaunchError::Wait { role, source } => write!(f, "cannot wait for {role}: {source}"),
            LaunchError::NoSuchRole(role) => write!(f, "no process {role} was started"),
        }
    }
}

impl std::error::Error for LaunchError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            LaunchError::Log { source, .. }
            | LaunchError::Spawn { source, .. }
            | LaunchError::Signal { source, .. }
            | LaunchError::Wait { source, .. } => Some(source),
            LaunchError::NoSuchRole(_) => None,
        }
    }
}

/// What a process left behind: its stderr, or the log file that has it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Captured {
    /// Its stderr ([`Output::Capture`]).
    Stderr(String),
    /// Its log file ([`Output::Logs`]).
    Log(PathBuf),
}

/// How one process ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ProcResult {
    /// Its role.
    pub role: Role,
    /// Its pid (for messages only: it may be someone else's by now).
    pub pid: u32,
    /// Its exit code, when it exited.
    pub code: Option<i32>,
    /// The signal that ended it, when one did.
    pub signal: Option<i32>,
    /// Its stderr or log file.
    pub output: Captured,
    /// Whether a watchdog had to kill it.
    pub hung: bool,
}

impl ProcResult {
    fn new(p: Proc, status: ExitStatus) -> ProcResult {
        let output = match p.capture {
            Capture::Log(path) => Captured::Log(path),
            Capture::Stderr(handle) => {
                let bytes = handle.and_then(|h| h.join().ok()).unwrap_or_default();
                Captured::Stderr(String::from_utf8_lossy(&bytes).into_owned())
            }
        };
        ProcResult {
            role: p.role,
            pid: p.child.id(),
            code: status.code(),
            signal: status.signal(),
            output,
            hung: p.hung,
        }
    }

    /// Whether it exited 0.
    pub fn success(&self) -> bool {
        self.code == Some(0)
    }

    /// The exit code, −1 when a signal ended it.
    pub fn exit_code(&self) -> i32 {
        self.code.unwrap_or(-1)
    }

    /// Its stderr, or empty when it went to a log file.
    pub fn stderr(&self) -> &str {
        match &self.output {
            Captured::Stderr(s) => s,
            Captured::Log(_) => "",
        }
    }
}

/// How a process ended, as the launcher's messages say it.
pub fn describe(status: ExitStatus) -> String {
    match (status.code(), status.signal()) {
        (Some(code), _) => format!("exited with status {code}"),
        (None, Some(sig)) => format!("died by signal {}", signal::name_of(sig)),
        (None, None) => format!("ended ({status})"),
    }
}

#[derive(Debug)]
enum Capture {
    Log(PathBuf),
    Stderr(Option<JoinHandle<Vec<u8>>>),
}

/// One process of a [`Testbed`].
#[derive(Debug)]
pub struct Proc {
    /// Its role (a restarted slave has its role again).
    pub role: Role,
    /// The process. `Child` remembers once it was reaped, so `child.kill()` never
    /// reaches a reused pid either.
    pub child: Child,
    pidfd: Option<OwnedFd>,
    capture: Capture,
    hung: bool,
}

impl Proc {
    /// Its pid.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Its log file, if it writes one.
    pub fn log(&self) -> Option<&Path> {
        match &self.capture {
            Capture::Log(p) => Some(p),
            Capture::Stderr(_) => None,
        }
    }

    /// How it ended, reaping it if it just did; `None` while it runs.
    pub fn status(&mut self) -> Option<ExitStatus> {
        // An error here (ECHILD) cannot happen for our own unreaped child.
        self.child.try_wait().ok().flatten()
    }

    /// Sends `signal`; `Ok(false)` when the process has already ended and been
    /// reaped (it is then not signalled: its pid may be someone else's).
    pub fn signal(&self, signal: Signal) -> Result<bool, LaunchError> {
        let error = |source| LaunchError::Signal {
            role: self.role,
            pid: self.pid(),
            signal,
            source,
        };
        let Some(fd) = &self.pidfd else {
            return Err(error(io::Error::other(
                "no pidfd for it (Linux ≥ 5.3 is needed to signal safely)",
            )));
        };
        // SAFETY: pidfd_send_signal(2) with a pidfd we own, no siginfo, no flags.
        let rc = unsafe {
            libc::syscall(
                libc::SYS_pidfd_send_signal,
                fd.as_raw_fd(),
                signal.number(),
                std::ptr::null::<libc::siginfo_t>(),
                0,
            )
        };
        if rc == 0 {
            return Ok(true);
        }
        let e = io::Error::last_os_error();
        if e.raw_os_error() == Some(libc::ESRCH) {
            Ok(false)
        } else {
            Err(error(e))
        }
    }
}

/// Run in a forked child before exec: SIGTERM when the launcher dies, so that a
/// SIGKILLed launcher does not leave its processes running unmonitored to the
/// scheduled end; each stops as on Ctrl-C, its files written. `launcher` is the pid
/// that forked us: if it died before the prctl took effect, we were already
/// re-parented and SIGTERM ourselves now. The signal follows the launcher's forking
/// *thread*, so a launcher spawns only from threads that live as long as the run.
/// Makes `cmd`'s process start with default signal handling and end with
/// SIGTERM when the launcher dies (PR_SET_PDEATHSIG survives exec, `nsenter`'s too).
pub(crate) fn die_with_launcher(cmd: &mut Command) {
    let launcher = std::process::id();
    // SAFETY: the closure only calls signal(2), prctl(2), getppid(2) and raise(3),
    // async-signal-safe, between fork and exec, and allocates nothing.
    unsafe {
        cmd.pre_exec(move || {
            signal::reset_in_child()?;
            die_with_parent(launcher)
        });
    }
}

fn die_with_parent(launcher: u32) -> io::Result<()> {
    // SAFETY: prctl(PR_SET_PDEATHSIG) only sets a flag of this process; it is
    // async-signal-safe.
    if unsafe { libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) } == -1 {
        return Err(io::Error::last_os_error());
    }
    // SAFETY: getppid(2) and raise(3) are async-signal-safe; SIGTERM is at its
    // default (reset_in_child ran first), so the raise ends this child before exec.
    if unsafe { libc::getppid() } as u32 != launcher && unsafe { libc::raise(libc::SIGTERM) } != 0 {
        return Err(io::Error::last_os_error());
    }
    Ok(())
}

fn open_pidfd(pid: u32) -> Option<OwnedFd> {
    // SAFETY: pidfd_open(2) takes a pid and flags and returns a new fd or −1.
    let fd = unsafe { libc::syscall(libc::SYS_pidfd_open, pid as libc::pid_t, 0) };
    if fd < 0 {
        return None;
    }
    // SAFETY: the kernel just gave us this fd, and nothing else owns it.
    Some(unsafe { OwnedFd::from_raw_fd(fd as i32) })
}

/// A run of the process testbed, started process by process so that a caller can
/// signal and restart them. Dropping it kills and reaps every process still running.
#[derive(Debug)]
pub struct Testbed {
    spec: Spec,
    /// Every process started, in order (restarts appended).
    pub procs: Vec<Proc>,
}

impl Testbed {
    /// A testbed with no process started yet.
    pub fn new(spec: Spec) -> Testbed {
        Testbed {
            spec,
            procs: Vec::new(),
        }
    }

    /// Starts the scheduler, the master and slaves 1..=`slaves`, in that order.
    pub fn start(spec: Spec, slaves: usize) -> Result<Testbed, LaunchError> {
        let mut t = Testbed::new(spec);
        t.spawn(Role::Scheduler)?;
        t.spawn(Role::Master)?;
        for i in 1..=slaves {
            t.spawn(Role::Slave(i))?;
        }
        Ok(t)
    }

    /// Starts one process of `role`; returns its index in [`Testbed::procs`].
    pub fn spawn(&mut self, role: Role) -> Result<usize, LaunchError> {
        let index = self.procs.len();
        let binary = self.spec.bin_dir.join(role.binary());
        let mut cmd = match self.spec.enter.get(&role).and_then(|e| e.split_first()) {
            Some((program, args)) => {
                let mut c = Command::new(program);
                c.args(args).arg(&binary);
                c
            }
            None => Command::new(&binary),
        };
        if let Role::Slave(i) = role {
            cmd.args(["--id".to_string(), i.to_string()]);
        }
        cmd.args(&self.spec.flags).stdin(Stdio::null());
        if let Some(cwd) = &self.spec.cwd {
            cmd.current_dir(cwd);
        }
        for (k, v) in &self.spec.env {
            cmd.env(k, v);
        }
        let log = match &self.spec.output {
            Output::Capture => {
                cmd.stdout(Stdio::null()).stderr(Stdio::piped());
                None
            }
            Output::Logs { dir, naming } => {
                let path = dir.join(match naming {
                    LogNaming::Role => format!("{role}.log"),
                    LogNaming::RoleAndIndex => format!("{role}.{index}.log"),
                });
                let file = std::fs::File::create(&path).map_err(|source| LaunchError::Log {
                    path: path.clone(),
                    source,
                })?;
                let err = file.try_clone().map_err(|source| LaunchError::Log {
                    path: path.clone(),
                    source,
                })?;
                cmd.stdout(file).stderr(err);
                Some(path)
            }
        };
        die_with_launcher(&mut cmd);
        let mut child = cmd.spawn().map_err(|source| LaunchError::Spawn {
            role,
            binary: binary.clone(),
            source,
        })?;
        // Not reaped yet, so the pid is still this child's.
        let pidfd = open_pidfd(child.id());
        let capture = match log {
            Some(path) => Capture::Log(path),
            None => Capture::Stderr(child.stderr.take().map(|mut pipe| {
                // Drained as it comes, so a chatty process never blocks on a full pipe.
                std::thread::spawn(move || {
                    let mut buf = Vec::new();
                    let _ = pipe.read_to_end(&mut buf);
                    buf
                })
            })),
        };
        self.procs.push(Proc {
            role,
            child,
            pidfd,
            capture,
            hung: false,
        });
        Ok(index)
    }

    /// Starts (or restarts) slave `i`; returns its index in [`Testbed::procs`].
    pub fn spawn_slave(&mut self, i: usize) -> Result<usize, LaunchError> {
        self.spawn(Role::Slave(i))
    }

    /// Index of the latest process of `role`.
    pub fn latest(&self, role: Role) -> Option<usize> {
        self.procs.iter().rposition(|p| p.role == role)
    }

    /// Sends `signal` to the latest process of `role`; `Ok(false)` when it has ended.
    pub fn signal(&self, role: Role, signal: Signal) -> Result<bool, LaunchError> {
        let i = self.latest(role).ok_or(LaunchError::NoSuchRole(role))?;
        self.procs[i].signal(signal)
    }

    /// Reaps every process that has ended; returns how many still run.
    pub fn reap(&mut self) -> usize {
        self.procs
            .iter_mut()
            .map(|p| usize::from(p.status().is_none()))
            .sum()
    }

    /// Sends `signal` to every process still running; returns their roles.
    pub fn signal_running(&mut self, signal: Signal) -> Vec<Role> {
        self.reap();
        let mut sent = Vec::new();
        for p in &mut self.procs {
            if p.status().is_none() && p.signal(signal).unwrap_or(false) {
                sent.push(p.role);
            }
        }
        sent
    }

    /// Waits until process `index` ends or `deadline` passes; its status if it ended.
    pub fn wait_until(&mut self, index: usize, deadline: Instant) -> Option<ExitStatus> {
        let p = &mut self.procs[index];
        loop {
            if let Some(st) = p.status() {
                return Some(st);
            }
            let now = Instant::now();
            if now >= deadline {
                return None;
            }
            std::thread::sleep((deadline - now).min(Duration::from_millis(20)));
        }
    }

    /// SIGKILLs process `index` as hung (its [`ProcResult::hung`] says so) and reaps it.
    pub fn kill_hung(&mut self, index: usize) -> Result<ExitStatus, LaunchError> {
        let p = &mut self.procs[index];
        p.hung = true;
        let _ = p.child.kill();
        p.child.wait().map_err(|source| LaunchError::Wait {
            role: p.role,
            source,
        })
    }

    /// Waits for every process, killing those still running after `limit` (a hung
    /// process fails its caller rather than blocking it); returns how each ended, in
    /// start order.
    pub fn wait(mut self, limit: Duration) -> Result<Vec<ProcResult>, LaunchError> {
        let deadline = Instant::now() + limit;
        while self.reap() > 0 && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(20));
        }
        for i in 0..self.procs.len() {
            if self.procs[i].status().is_none() {
                self.kill_hung(i)?;
            }
        }
        self.results()
    }

    /// How each process ended, in start order; blocks for any still running.
    pub fn results(mut self) -> Result<Vec<ProcResult>, LaunchError> {
        std::mem::take(&mut self.procs)
            .into_iter()
            .map(|mut p| match p.child.wait() {
                Ok(st) => Ok(ProcResult::new(p, st)),
                Err(source) => Err(LaunchError::Wait {
                    role: p.role,
                    source,
                }),
            })
            .collect()
    }
}

impl Drop for Testbed {
    /// Leaves no process running behind an early return or a panic.
    fn drop(&mut self) {
        for p in &mut self.procs {
            if p.status().is_none() {
                let _ = p.child.kill();
                let _ = p.child.wait();
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Role names are the run directory's file stems, and parse back.
    #[test]
    fn roles_round_trip() {
        for r in [
            Role::Scheduler,
            Role::Master,
            Role::Slave(1),
            Role::Slave(12),
        ] {
            assert_eq!(Role::parse(&r.to_string()), Some(r));
        }
        assert_eq!(Role::parse("slave0"), None);
        assert_eq!(Role::parse("slave"), None);
        assert_eq!(Role::parse("robot"), None);
    }

    fn sh_spec(dir: &Path) -> Spec {
        // `sh` plays every role: `scheduler` etc. are symlinks to it in `dir`.
        for role in ["scheduler", "master", "slave"] {
            let link = dir.join(role);
            let _ = std::fs::remove_file(&link);
            std::os::unix::fs::symlink("/bin/sh", &link).expect("symlink");
        }
        Spec {
            bin_dir: dir.to_path_buf(),
            cwd: None,
            flags: vec![],
            output: Output::Capture,
            env: vec![],
            enter: Default::default(),
        }
    }

    fn tmp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("teleop-launch-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).expect("tmp dir");
        d
    }

    /// A reaped process is never signalled again: the signal reports that it ended
    /// instead of reaching whatever holds its pid now.
    #[test]
    fn a_reaped_process_is_not_signalled() {
        let dir = tmp("reaped");
        let mut spec = sh_spec(&dir);
        spec.flags = vec!["-c".into(), "exit 3".into()];
        let mut tb = Testbed::new(spec);
        let i = tb.spawn(Role::Master).expect("spawn");
        let st = tb
            .wait_until(i, Instant::now() + Duration::from_secs(10))
            .expect("ended");
        assert_eq!(st.code(), Some(3));
        assert!(!tb.procs[i].signal(Signal::Kill).expect("no error"));
        assert!(tb.signal_running(Signal::Term).is_empty());
        let r = tb.results().expect("results");
        assert_eq!(r[0].code, Some(3));
        assert_eq!(r[0].signal, None);
        assert!(!r[0].hung);
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// The watchdog kills a process that outlives the limit and marks it hung; a
    /// signalled one reports its signal; stderr is captured; logs are written.
    #[test]
    fn watchdog_signals_and_logs() {
        let dir = tmp("watchdog");
        let mut spec = sh_spec(&dir);
        // `exec`, so that the signal reaches the sleep and no grandchild holds the
        // stderr pipe open.
        spec.flags = vec!["-c".into(), "echo to-stderr >&2; exec sleep 30".into()];
        let tb = Testbed::start(spec.clone(), 0).expect("start");
        assert!(tb.signal(Role::Master, Signal::Term).expect("signal"));
        let r = tb.wait(Duration::from_millis(500)).expect("wait");
        assert_eq!(r.len(), 2);
        assert_eq!(r[0].role, Role::Scheduler);
        assert!(r[0].hung, "{r:?}");
        assert_eq!(r[0].signal, Some(libc::SIGKILL));
        assert_eq!(r[0].stderr(), "to-stderr\n");
        assert_eq!(r[1].signal, Some(libc::SIGTERM), "{r:?}");
        assert!(!r[1].hung);
        assert_eq!(r[1].exit_code(), -1);

        spec.output = Output::Logs {
            dir: dir.clone(),
            naming: LogNaming::RoleAndIndex,
        };
        spec.flags = vec!["-c".into(), "echo hello".into()];
        let r = Testbed::start(spec, 0)
            .expect("start")
            .wait(Duration::from_secs(10))
            .expect("wait");
        assert!(r.iter().all(ProcResult::success), "{r:?}");
        assert_eq!(
            r[1].output,
            Captured::Log(dir.join("master.1.log")),
            "{r:?}"
        );
        let text = std::fs::read_to_string(dir.join("master.1.log")).expect("log");
        assert_eq!(text, "hello\n");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
