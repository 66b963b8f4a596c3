//! Why a process of the testbed stopped, and the one place its exit code is decided.
//!
//! | code | meaning |
//! |---|---|
//! | 0 | finished (also after SIGINT/SIGTERM, everything flushed) |
//! | 1 | failure (I/O, iceoryx2, a timeout) |
//! | 2 | bad input or a mismatched peer |
//! | 3 | the link stayed lost for the grace period (everything recorded is written) |

use crate::transport::TransportError;
use teleop_cli::ExitStatus;

/// Why a process stopped with an error.
#[derive(Debug)]
pub enum ProcessError {
    /// The scenario or a flag is invalid (exit code 2).
    BadInput(String),
    /// The transport failed.
    Transport(TransportError),
    /// Writing the run directory failed.
    Io {
        /// What was being written.
        what: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// A peer did not answer in time.
    Timeout(String),
    /// A peer runs another scenario or payload layout (exit code 2).
    Mismatch(String),
    /// The link stayed lost for the grace period; files were written (exit code 3).
    LinkLost(String),
}

impl ProcessError {
    /// An I/O error while writing `what`.
    pub fn io(what: impl Into<String>, source: std::io::Error) -> Self {
        ProcessError::Io {
            what: what.into(),
            source,
        }
    }
}

impl std::fmt::Display for ProcessError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ProcessError::BadInput(m) | ProcessError::Timeout(m) | ProcessError::LinkLost(m) => {
                f.write_str(m)
            }
            ProcessError::Io { what, source }
                if source.kind() == std::io::ErrorKind::StorageFull =>
            {
                write!(
                    f,
                    "{what}: {source} (the run directory's filesystem is full: free space or give --out on another)"
                )
            }
            ProcessError::Io { what, source } => write!(f, "{what}: {source}"),
            ProcessError::Mismatch(m) => write!(f, "refusing to join: {m}"),
            ProcessError::Transport(e) => write!(f, "{e}"),
        }
    }
}

impl std::error::Error for ProcessError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            ProcessError::Transport(e) => Some(e),
            ProcessError::Io { source, .. } => Some(source),
            _ => None,
        }
    }
}

impl ExitStatus for ProcessError {
    /// 2 for bad input, a mismatch or a prefix a live run holds, 3 for a link lost
    /// past the grace period
    /// (everything recorded is written), 1 otherwise.
    fn exit_code(&self) -> u8 {
        match self {
            ProcessError::BadInput(_)
            | ProcessError::Mismatch(_)
            | ProcessError::Transport(TransportError::BadPrefix(_))
            | ProcessError::Transport(TransportError::PrefixInUse { .. }) => 2,
            ProcessError::LinkLost(_) => 3,
            _ => 1,
        }
    }
}

impl From<TransportError> for ProcessError {
    fn from(e: TransportError) -> Self {
        ProcessError::Transport(e)
    }
}
