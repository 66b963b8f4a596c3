//! Printing that never panics. `std`'s `println!` and `eprintln!` panic when the
//! stream cannot be written (a full filesystem under a log file, `> /dev/full`), which
//! turned a documented exit code into 101 and left the logs empty. Here a message
//! that cannot go to stderr is dropped (there is nowhere left to say it), and a
//! failed write to stdout, which loses a command's output, is remembered so that
//! [`crate::main_with`] ends with exit code 1 and says why.
//!
//! The workspace's `clippy.toml` disallows `std`'s printing macros; use [`say!`]
//! (stderr, one line), [`out!`] and [`outln!`] (stdout).
//!
//! [`say!`]: crate::say
//! [`out!`]: crate::out
//! [`outln!`]: crate::outln

use std::fmt;
use std::io::{self, Write};
use std::sync::Mutex;

/// The first error writing stdout, if any.
static STDOUT_ERROR: Mutex<Option<io::Error>> = Mutex::new(None);

/// Writes one line to stderr; a failure is ignored.
pub fn say(args: fmt::Arguments<'_>) {
    let mut e = io::stderr().lock();
    let _ = e.write_fmt(args).and_then(|()| e.write_all(b"\n"));
}

/// Writes to stdout; the first failure is kept for [`stdout_error`].
pub fn out(args: fmt::Arguments<'_>, newline: bool) {
    let mut o = io::stdout().lock();
    let written = o.write_fmt(args).and_then(|()| match newline {
        true => o.write_all(b"\n"),
        false => Ok(()),
    });
    if let Err(e) = written {
        let mut first = STDOUT_ERROR.lock().unwrap_or_else(|p| p.into_inner());
        first.get_or_insert(e);
    }
}

/// Flushes stdout and takes the first error writing it, if any.
pub fn stdout_error() -> Option<io::Error> {
    if let Err(e) = io::stdout().lock().flush() {
        let mut first = STDOUT_ERROR.lock().unwrap_or_else(|p| p.into_inner());
        first.get_or_insert(e);
    }
    STDOUT_ERROR
        .lock()
        .unwrap_or_else(|p| p.into_inner())
        .take()
}

/// `eprintln!` that never panics: one line to stderr, dropped if it cannot be
/// written.
#[macro_export]
macro_rules! say {
    ($($arg:tt)*) => {
        $crate::output::say(format_args!($($arg)*))
    };
}

/// `print!` that never panics (see [`crate::output`]).
#[macro_export]
macro_rules! out {
    ($($arg:tt)*) => {
        $crate::output::out(format_args!($($arg)*), false)
    };
}

/// `println!` that never panics (see [`crate::output`]).
#[macro_export]
macro_rules! outln {
    () => {
        $crate::output::out(format_args!(""), true)
    };
    ($($arg:tt)*) => {
        $crate::output::out(format_args!($($arg)*), true)
    };
}
