//! What every transport of `teleop bench transport` provides: one end of a
//! ping-pong link ([`Link`]: send a message, wait for the next one), the measuring
//! end before its peer is up ([`Listening`]), the message header both ends read, and
//! the cases' axes ([`Transport`], [`Mode`]). A transport is one file beside this one
//! ([`super::iox`], [`super::udp`], [`super::uds`]); [`Transport`] is the one place
//! that picks it.
//!
//! Links are boxed trait objects: one indirect call per send and per receive costs
//! nanoseconds against round trips of a microsecond and more, and keeps the
//! measuring loop one loop for every transport.

use std::fmt;
use std::time::{Duration, Instant};

/// Bytes of the header at the start of every message: the sequence number and the
/// measuring end's send time, little-endian.
pub(crate) const HEADER: usize = 16;

/// The sequence number that tells the echo peer to exit.
pub(crate) const STOP: u64 = u64::MAX;

/// Longest a blocked socket call sleeps before its caller looks at its deadline
/// again (event mode: `SO_RCVTIMEO`). Waking this often costs nothing measurable
/// and never delays a message: a message ends the sleep at once.
pub(crate) const SLICE: Duration = Duration::from_millis(10);

/// Longest a send may stall (a full socket buffer that the peer does not drain)
/// before the peer is taken for gone.
pub(crate) const SEND_STALL: Duration = Duration::from_secs(5);

/// Whether a socket error only says "not yet" (non-blocking, or a timeout).
pub(crate) fn not_yet(e: &std::io::Error) -> bool {
    matches!(
        e.kind(),
        std::io::ErrorKind::WouldBlock
            | std::io::ErrorKind::TimedOut
            | std::io::ErrorKind::Interrupted
    )
}

/// Whether a socket error says the peer's end is gone.
pub(crate) fn peer_gone(e: &std::io::Error) -> bool {
    matches!(
        e.kind(),
        std::io::ErrorKind::ConnectionRefused
            | std::io::ErrorKind::ConnectionReset
            | std::io::ErrorKind::BrokenPipe
            | std::io::ErrorKind::NotConnected
    )
}

/// What a message carries that either end reads; the rest of the payload is filler
/// that the transport moves (or, over iceoryx2, does not).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Header {
    /// Round-trip number (0 for the start-up handshake, [`STOP`] to end the peer).
    pub(crate) seq: u64,
    /// When the measuring end sent it (ns since its start); the peer echoes it back.
    pub(crate) stamp_ns: u64,
}

impl Header {
    /// The header's bytes.
    pub(crate) fn to_bytes(self) -> [u8; HEADER] {
        let mut b = [0u8; HEADER];
        b[..8].copy_from_slice(&self.seq.to_le_bytes());
        b[8..].copy_from_slice(&self.stamp_ns.to_le_bytes());
        b
    }

    /// Writes the header at the start of `to` (at least [`HEADER`] bytes).
    pub(crate) fn write(self, to: &mut [u8]) {
        to[..HEADER].copy_from_slice(&self.to_bytes());
    }

    /// The header at the start of `from`, `None` if `from` is shorter.
    pub(crate) fn read(from: &[u8]) -> Option<Header> {
        let seq = from.get(..8)?.try_into().ok()?;
        let stamp = from.get(8..HEADER)?.try_into().ok()?;
        Some(Header {
            seq: u64::from_le_bytes(seq),
            stamp_ns: u64::from_le_bytes(stamp),
        })
    }
}

/// Why a link could not be set up or used: what was being done, and the
/// transport's own error kept as the source.
#[derive(Debug)]
pub(crate) enum LinkError {
    /// A call failed.
    Failed {
        /// What was being done (`udp: send`, `iceoryx2: open service …`).
        what: String,
        /// The transport's (iceoryx2's, the socket's) error.
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    /// The peer closed its end of the link (its process ended).
    Closed {
        /// The link (`uds`, `udp`).
        what: String,
    },
}

impl LinkError {
    /// A failure of `what` because of `source`.
    pub(crate) fn failed(
        what: impl Into<String>,
        source: impl Into<Box<dyn std::error::Error + Send + Sync>>,
    ) -> LinkError {
        LinkError::Failed {
            what: what.into(),
            source: source.into(),
        }
    }
}

impl fmt::Display for LinkError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            LinkError::Failed { what, source } => write!(f, "{what}: {source}"),
            LinkError::Closed { what } => write!(f, "{what}: the peer closed its end"),
        }
    }
}

impl std::error::Error for LinkError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            LinkError::Failed { source, .. } => Some(source.as_ref()),
            LinkError::Closed { .. } => None,
        }
    }
}

/// One end of a ping-pong link carrying messages of one payload size.
pub(crate) trait Link {
    /// Sends one message of the case's payload size with header `h`.
    fn send(&mut self, h: Header) -> Result<(), LinkError>;

    /// Waits for the next whole message, busy-polling or blocked in the kernel as
    /// the case's mode says, until `until`; its header, or `None` if none came.
    fn recv(&mut self, until: Instant) -> Result<Option<Header>, LinkError>;

    /// Whether a message can be lost on this link (UDP): a round trip that does not
    /// come back is then counted as lost, not taken for a dead peer.
    fn lossy(&self) -> bool {
        false
    }

    /// Whether the start-up hello may be sent again while an earlier one is still
    /// unanswered (its first may reach no one: iceoryx2 before the ports connect, a
    /// lost datagram). Not on a stream, where both ends writing a large message at
    /// once would each wait for the other to read.
    fn repeat_hello(&self) -> bool {
        true
    }
}

/// The measuring end of a link whose echo peer is not up yet.
pub(crate) trait Listening {
    /// Where the echo peer finds this end (given to it as `--address`).
    fn address(&self) -> String;

    /// Waits until the peer has joined, at most until `until` and only while
    /// `exited()` says the peer's process is running; the link.
    fn connect(
        self: Box<Self>,
        until: Instant,
        exited: &mut dyn FnMut() -> bool,
    ) -> Result<Box<dyn Link>, LinkError>;
}

/// How a receiver waits for a message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Mode {
    /// Polls without ever sleeping: the latency floor, one core spent.
    Busy,
    /// Sleeps in the kernel until woken: what a process that shares its core pays.
    Event,
}

impl Mode {
    /// Every mode, in the order the cases run.
    pub(crate) const ALL: [Mode; 2] = [Mode::Busy, Mode::Event];

    /// The name `--modes` takes and the report prints.
    pub(crate) fn name(self) -> &'static str {
        match self {
            Mode::Busy => "busy",
            Mode::Event => "event",
        }
    }
}

/// Which transport a case measures.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Transport {
    /// iceoryx2 publish-subscribe over shared memory ([`super::iox`]).
    Iceoryx2,
    /// UDP on 127.0.0.1 ([`super::udp`]).
    Udp,
    /// A Unix stream socket ([`super::uds`]).
    Uds,
}

impl Transport {
    /// Every transport, in the order the cases run.
    pub(crate) const ALL: [Transport; 3] = [Transport::Iceoryx2, Transport::Udp, Transport::Uds];

    /// The name `--transports` takes and the report prints.
    pub(crate) fn name(self) -> &'static str {
        match self {
            Transport::Iceoryx2 => "iceoryx2",
            Transport::Udp => "udp",
            Transport::Uds => "uds",
        }
    }

    /// Sets up the measuring end of `case`.
    pub(crate) fn listen(self, case: &Case, prefix: &str) -> Result<Box<dyn Listening>, LinkError> {
        match self {
            Transport::Iceoryx2 => super::iox::listen(case, prefix),
            Transport::Udp => super::udp::listen(case),
            Transport::Uds => super::uds::listen(case, prefix),
        }
    }

    /// Joins the measuring end of `case` at `address`, as its echo peer.
    pub(crate) fn join(
        self,
        case: &Case,
        prefix: &str,
        address: &str,
    ) -> Result<Box<dyn Link>, LinkError> {
        match self {
            Transport::Iceoryx2 => super::iox::join(case, prefix, address),
            Transport::Udp => super::udp::join(case, address),
            Transport::Uds => super::uds::join(case, address),
        }
    }
}

/// One measurement: a transport, a mode and a payload size.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Case {
    /// The transport.
    pub(crate) transport: Transport,
    /// How receivers wait.
    pub(crate) mode: Mode,
    /// Bytes per message, header included.
    pub(crate) payload: usize,
}

impl Case {
    /// `iceoryx2-busy-64`: names the case's services and socket.
    pub(crate) fn label(&self) -> String {
        format!(
            "{}-{}-{}",
            self.transport.name(),
            self.mode.name(),
            self.payload
        )
    }
}

impl fmt::Display for Case {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} {} {} B",
            self.transport.name(),
            self.mode.name(),
            self.payload
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A header reads back as written; a short buffer has none.
    #[test]
    fn header_round_trips() {
        let h = Header {
            seq: 7,
            stamp_ns: 1 << 40,
        };
        let mut b = [0u8; 20];
        h.write(&mut b);
        assert_eq!(Header::read(&b), Some(h));
        assert_eq!(Header::read(&b[..15]), None);
    }
}
