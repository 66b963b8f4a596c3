//! Signals: the few the launcher sends, their names, the handlers that let the
//! launcher forward Ctrl-C and SIGTERM to its processes, and the reset that gives
//! every process it starts the default disposition.

use std::io;
use std::sync::atomic::{AtomicU32, Ordering};

/// A signal the launcher sends to a process of the testbed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Signal {
    /// SIGINT: stop, flush and exit (Ctrl-C).
    Int,
    /// SIGTERM: stop, flush and exit.
    Term,
    /// SIGKILL: no flush.
    Kill,
    /// SIGSTOP: a stall.
    Stop,
    /// SIGCONT: the end of a stall.
    Cont,
}

impl Signal {
    /// The signal number.
    pub fn number(self) -> libc::c_int {
        match self {
            Signal::Int => libc::SIGINT,
            Signal::Term => libc::SIGTERM,
            Signal::Kill => libc::SIGKILL,
            Signal::Stop => libc::SIGSTOP,
            Signal::Cont => libc::SIGCONT,
        }
    }

    /// `SIGINT`, `SIGTERM`, …
    pub fn name(self) -> &'static str {
        match self {
            Signal::Int => "SIGINT",
            Signal::Term => "SIGTERM",
            Signal::Kill => "SIGKILL",
            Signal::Stop => "SIGSTOP",
            Signal::Cont => "SIGCONT",
        }
    }

    /// Parses `KILL` or `SIGKILL` (any of the five).
    pub fn parse(name: &str) -> Option<Signal> {
        let bare = name.strip_prefix("SIG").unwrap_or(name);
        [
            Signal::Int,
            Signal::Term,
            Signal::Kill,
            Signal::Stop,
            Signal::Cont,
        ]
        .into_iter()
        .find(|s| &s.name()[3..] == bare)
    }
}

/// The name of signal number `n` (`SIGSEGV`), or `signal n` for one without a name
/// here.
pub fn name_of(n: i32) -> String {
    let name = match n {
        libc::SIGHUP => "SIGHUP",
        libc::SIGINT => "SIGINT",
        libc::SIGQUIT => "SIGQUIT",
        libc::SIGILL => "SIGILL",
        libc::SIGTRAP => "SIGTRAP",
        libc::SIGABRT => "SIGABRT",
        libc::SIGBUS => "SIGBUS",
        libc::SIGFPE => "SIGFPE",
        libc::SIGKILL => "SIGKILL",
        libc::SIGUSR1 => "SIGUSR1",
        libc::SIGSEGV => "SIGSEGV",
        libc::SIGUSR2 => "SIGUSR2",
        libc::SIGPIPE => "SIGPIPE",
        libc::SIGALRM => "SIGALRM",
        libc::SIGTERM => "SIGTERM",
        libc::SIGSTKFLT => "SIGSTKFLT",
        libc::SIGCHLD => "SIGCHLD",
        libc::SIGCONT => "SIGCONT",
        libc::SIGSTOP => "SIGSTOP",
        libc::SIGTSTP => "SIGTSTP",
        libc::SIGTTIN => "SIGTTIN",
        libc::SIGTTOU => "SIGTTOU",
        libc::SIGURG => "SIGURG",
        libc::SIGXCPU => "SIGXCPU",
        libc::SIGXFSZ => "SIGXFSZ",
        libc::SIGVTALRM => "SIGVTALRM",
        libc::SIGPROF => "SIGPROF",
        libc::SIGWINCH => "SIGWINCH",
        libc::SIGIO => "SIGIO",
        libc::SIGPWR => "SIGPWR",
        libc::SIGSYS => "SIGSYS",
        _ => return format!("signal {n}"),
    };
    name.to_string()
}

/// SIGINTs and SIGTERMs received and not yet taken by [`take_pending`].
static PENDING_INT: AtomicU32 = AtomicU32::new(0);
static PENDING_TERM: AtomicU32 = AtomicU32::new(0);

extern "C" fn on_signal(sig: libc::c_int) {
    // Only an atomic add: async-signal-safe.
    match sig {
        libc::SIGINT => PENDING_INT.fetch_add(1, Ordering::SeqCst),
        _ => PENDING_TERM.fetch_add(1, Ordering::SeqCst),
    };
}

/// Catches SIGINT and SIGTERM from now on (even if the launcher was started with
/// them ignored: a launcher is told to stop by them whatever its parent did); the
/// supervision loop takes them with [`take_pending`] and forwards them.
pub fn catch_stop_signals() -> io::Result<()> {
    for sig in [libc::SIGINT, libc::SIGTERM] {
        // SAFETY: a zeroed sigaction is a valid value (empty mask, no flags); the
        // handler only touches atomics, which is async-signal-safe.
        let rc = unsafe {
            let mut action: libc::sigaction = std::mem::zeroed();
            action.sa_sigaction = on_signal as extern "C" fn(libc::c_int) as usize;
            action.sa_flags = libc::SA_RESTART;
            libc::sigemptyset(&mut action.sa_mask);
            libc::sigaction(sig, &action, std::ptr::null_mut())
        };
        if rc != 0 {
            return Err(io::Error::last_os_error());
        }
    }
    Ok(())
}

/// The stop signals received since the last call, SIGINTs first.
pub fn take_pending() -> Vec<Signal> {
    let ints = PENDING_INT.swap(0, Ordering::SeqCst);
    let terms = PENDING_TERM.swap(0, Ordering::SeqCst);
    let mut out = vec![Signal::Int; ints as usize];
    out.extend(std::iter::repeat_n(Signal::Term, terms as usize));
    out
}

/// Run in a forked child before exec: SIGINT and SIGTERM back to their default
/// disposition, so that a process started by a launcher that inherited them ignored
/// (a background job of a script) still stops on a forwarded Ctrl-C.
pub(crate) fn reset_in_child() -> io::Result<()> {
    for sig in [libc::SIGINT, libc::SIGTERM] {
        // SAFETY: signal(2) is async-signal-safe, so it may run between fork and exec.
        if unsafe { libc::signal(sig, libc::SIG_DFL) } == libc::SIG_ERR {
            return Err(io::Error::last_os_error());
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Names parse with and without the SIG prefix and round-trip.
    #[test]
    fn names_round_trip() {
        for s in [
            Signal::Int,
            Signal::Term,
            Signal::Kill,
            Signal::Stop,
            Signal::Cont,
        ] {
            assert_eq!(Signal::parse(s.name()), Some(s));
            assert_eq!(Signal::parse(&s.name()[3..]), Some(s));
            assert_eq!(name_of(s.number()), s.name());
        }
        assert_eq!(Signal::parse("HUP"), None);
        assert_eq!(name_of(1000), "signal 1000");
    }
}
