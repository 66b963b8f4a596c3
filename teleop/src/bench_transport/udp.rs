//! The UDP loopback link of `teleop bench transport`: two sockets on 127.0.0.1,
//! connected to each other; busy mode polls a non-blocking socket, event mode
//! sleeps in a blocking `recv`.
//!
//! A datagram holds at most 65 507 bytes (65 535 less the IP and UDP headers), so a
//! larger message goes as several datagrams of equal size (64 KiB as 2 × 32 KiB,
//! 1 MiB as 17 × ~60 KiB), each starting with the message's header and, when there
//! are several, its fragment index; the receiver counts the message once, when its
//! last fragment has arrived in order. Each fragment is received into its place in
//! one message-sized buffer, as an application that needs the bytes contiguous would.
//!
//! UDP may drop a datagram when the receiver's buffer is full: both sockets ask for
//! 4 MiB of buffer (`SO_RCVBUFFORCE` when allowed, else `SO_RCVBUF`, which
//! `net.core.rmem_max` caps), enough for a 1 MiB message in flight. A message that
//! still loses a fragment is incomplete; its round trip is counted as lost and the
//! next one starts over (the receiver drops what it had on a fragment out of order).
//!
//! The start-up: the measuring end binds an ephemeral port and gives it to the peer
//! (`--address 127.0.0.1:PORT`); the peer binds its own, connects, and sends a
//! one-byte hello, from which the measuring end learns the peer's address.

use super::link::{
    Case, HEADER, Header, Link, LinkError, Listening, Mode, SEND_STALL, SLICE, not_yet, peer_gone,
};
use std::net::{Ipv4Addr, SocketAddr, UdpSocket};
use std::os::fd::AsRawFd;
use std::time::{Duration, Instant};

/// The largest UDP payload of one datagram over IPv4.
pub(crate) const MAX_DATAGRAM: usize = 65_507;

/// Socket buffer both ends ask for (bytes).
const SOCKET_BUFFER: usize = 4 << 20;

/// How a message of one size is cut into datagrams: `count` of `base` bytes, the
/// first `extra` of them one byte longer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Fragments {
    count: usize,
    base: usize,
    extra: usize,
}

impl Fragments {
    /// The cut of a `payload`-byte message (payload ≥ 1).
    fn new(payload: usize) -> Fragments {
        let count = payload.div_ceil(MAX_DATAGRAM).max(1);
        Fragments {
            count,
            base: payload / count,
            extra: payload % count,
        }
    }

    /// Bytes of fragment `k`.
    fn len(&self, k: usize) -> usize {
        self.base + usize::from(k < self.extra)
    }

    /// Where fragment `k` starts in the message.
    fn offset(&self, k: usize) -> usize {
        k * self.base + k.min(self.extra)
    }
}

/// Asks for `bytes` of send and receive buffer; what the kernel grants is what the
/// link gets (a smaller buffer can only make a large message lose a fragment).
fn set_buffers(socket: &UdpSocket, bytes: usize) {
    let value = libc::c_int::try_from(bytes).unwrap_or(libc::c_int::MAX);
    for (forced, plain) in [
        (libc::SO_RCVBUFFORCE, libc::SO_RCVBUF),
        (libc::SO_SNDBUFFORCE, libc::SO_SNDBUF),
    ] {
        for option in [forced, plain] {
            // SAFETY: `socket` is an open socket for the duration of the call, and
            // the option value is a c_int passed with its exact size, as
            // setsockopt(2) takes it for these options.
            let done = unsafe {
                libc::setsockopt(
                    socket.as_raw_fd(),
                    libc::SOL_SOCKET,
                    option,
                    (&value as *const libc::c_int).cast::<libc::c_void>(),
                    std::mem::size_of::<libc::c_int>() as libc::socklen_t,
                )
            } == 0;
            if done {
                break;
            }
        }
    }
}

/// A socket bound to an ephemeral port on 127.0.0.1.
fn bind() -> Result<UdpSocket, LinkError> {
    let socket = UdpSocket::bind((Ipv4Addr::LOCALHOST, 0))
        .map_err(|e| LinkError::failed("udp: bind 127.0.0.1", e))?;
    set_buffers(&socket, SOCKET_BUFFER);
    Ok(socket)
}

/// Sets up the measuring end: a bound socket the peer will send its hello to.
pub(crate) fn listen(case: &Case) -> Result<Box<dyn Listening>, LinkError> {
    let socket = bind()?;
    let address = socket
        .local_addr()
        .map_err(|e| LinkError::failed("udp: local address", e))?;
    Ok(Box::new(Pending {
        socket,
        address,
        case: *case,
    }))
}

/// Joins as the echo end: connects to the measuring end at `address` and says hello.
pub(crate) fn join(case: &Case, address: &str) -> Result<Box<dyn Link>, LinkError> {
    let to: SocketAddr = address.parse().map_err(|e| {
        LinkError::failed(format!("udp: --address `{address}` (allowed: IP:PORT)"), e)
    })?;
    let socket = bind()?;
    socket
        .connect(to)
        .map_err(|e| LinkError::failed(format!("udp: connect {to}"), e))?;
    socket
        .send(&[0])
        .map_err(|e| LinkError::failed(format!("udp: hello to {to}"), e))?;
    Ok(Box::new(UdpLink::new(socket, case)?))
}

/// The measuring end, waiting for the peer's hello.
struct Pending {
    socket: UdpSocket,
    address: SocketAddr,
    case: Case,
}

impl Listening for Pending {
    fn address(&self) -> String {
        self.address.to_string()
    }

    fn connect(
        self: Box<Self>,
        until: Instant,
        exited: &mut dyn FnMut() -> bool,
    ) -> Result<Box<dyn Link>, LinkError> {
        let failed = |e| LinkError::failed("udp: wait for the peer's hello", e);
        self.socket.set_nonblocking(true).map_err(failed)?;
        let mut hello = [0u8; 1];
        let peer = loop {
            match self.socket.recv_from(&mut hello) {
                Ok((_, from)) => break from,
                Err(e) if not_yet(&e) => {}
                Err(e) => return Err(failed(e)),
            }
            if exited() || Instant::now() >= until {
                return Err(LinkError::Closed {
                    what: "udp: no hello from the peer".into(),
                });
            }
            std::thread::sleep(Duration::from_millis(1));
        };
        self.socket
            .connect(peer)
            .map_err(|e| LinkError::failed(format!("udp: connect {peer}"), e))?;
        Ok(Box::new(UdpLink::new(self.socket, &self.case)?))
    }
}

/// One end of the link.
struct UdpLink {
    socket: UdpSocket,
    fragments: Fragments,
    /// The message sent, filled once; each send rewrites the headers only.
    tx: Vec<u8>,
    /// The message being received, fragment by fragment.
    rx: Vec<u8>,
    /// The fragment expected next, and the message it belongs to.
    next: usize,
    seq: u64,
}

impl UdpLink {
    /// The link over connected `socket`, set up for the case's mode.
    fn new(socket: UdpSocket, case: &Case) -> Result<UdpLink, LinkError> {
        let failed = |e| LinkError::failed("udp: set up the socket", e);
        match case.mode {
            Mode::Busy => socket.set_nonblocking(true).map_err(failed)?,
            Mode::Event => {
                socket.set_nonblocking(false).map_err(failed)?;
                socket.set_read_timeout(Some(SLICE)).map_err(failed)?;
                socket.set_write_timeout(Some(SLICE)).map_err(failed)?;
            }
        }
        Ok(UdpLink {
            socket,
            fragments: Fragments::new(case.payload),
            tx: vec![0; case.payload],
            rx: vec![0; case.payload],
            next: 0,
            seq: 0,
        })
    }

    /// Sends `tx[at..at + len]` as one datagram, waiting (at most [`SEND_STALL`])
    /// while the socket buffer is full.
    fn send_datagram(&self, at: usize, len: usize) -> Result<(), LinkError> {
        let datagram = &self.tx[at..at + len];
        let mut stalled: Option<Instant> = None;
        loop {
            match self.socket.send(datagram) {
                Ok(n) if n == len => return Ok(()),
                Ok(n) => {
                    return Err(LinkError::failed(
                        "udp: send",
                        format!("{n} of {len} bytes sent"),
                    ));
                }
                Err(e) if peer_gone(&e) => {
                    return Err(LinkError::Closed { what: "udp".into() });
                }
                Err(e) if not_yet(&e) => {
                    let since = *stalled.get_or_insert_with(Instant::now);
                    if since.elapsed() > SEND_STALL {
                        return Err(LinkError::failed("udp: send", e));
                    }
                }
                Err(e) => return Err(LinkError::failed("udp: send", e)),
            }
        }
    }

    /// Takes in a datagram of `n` bytes received at fragment `self.next`'s place;
    /// the message's header once its last fragment is in.
    fn take(&mut self, n: usize) -> Option<Header> {
        let f = self.fragments;
        let at = f.offset(self.next);
        let h = Header::read(&self.rx[at..at + n])?;
        let index = match f.count {
            1 => 0,
            _ => self.rx[at + HEADER..at + HEADER + 4]
                .try_into()
                .map_or(usize::MAX, |b| u32::from_le_bytes(b) as usize),
        };
        let in_order = index == self.next && (index == 0 || h.seq == self.seq);
        if in_order && n == f.len(index) {
            self.seq = h.seq;
            self.next += 1;
        } else if index == 0 && n == f.len(0) {
            // A new message after one that lost a fragment: it starts here.
            self.rx.copy_within(at..at + n, 0);
            self.seq = h.seq;
            self.next = 1;
        } else {
            // Out of order (a lost fragment): drop the message.
            self.next = 0;
            return None;
        }
        if self.next == f.count {
            self.next = 0;
            return Some(h);
        }
        None
    }
}

impl Link for UdpLink {
    fn send(&mut self, h: Header) -> Result<(), LinkError> {
        let f = self.fragments;
        for k in 0..f.count {
            let (at, len) = (f.offset(k), f.len(k));
            h.write(&mut self.tx[at..]);
            if f.count > 1 {
                // Fragments of a message of several are ≥ 32 KiB: room for the index.
                self.tx[at + HEADER..at + HEADER + 4].copy_from_slice(&(k as u32).to_le_bytes());
            }
            self.send_datagram(at, len)?;
        }
        Ok(())
    }

    fn recv(&mut self, until: Instant) -> Result<Option<Header>, LinkError> {
        loop {
            let at = self.fragments.offset(self.next);
            let room = (self.rx.len() - at).min(MAX_DATAGRAM);
            match self.socket.recv(&mut self.rx[at..at + room]) {
                Ok(n) => {
                    if let Some(h) = self.take(n) {
                        return Ok(Some(h));
                    }
                }
                Err(e) if peer_gone(&e) => {
                    return Err(LinkError::Closed { what: "udp".into() });
                }
                Err(e) if not_yet(&e) => {}
                Err(e) => return Err(LinkError::failed("udp: receive", e)),
            }
            if Instant::now() >= until {
                return Ok(None);
            }
        }
    }

    fn lossy(&self) -> bool {
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The fragments of a message tile it exactly, none above the datagram limit
    /// nor below the header and index; one datagram up to the limit.
    #[test]
    fn fragments_tile_the_message() {
        for payload in [16, 64, 65_507, 65_508, 65_536, 262_144, 1 << 20] {
            let f = Fragments::new(payload);
            assert_eq!(f.count == 1, payload <= MAX_DATAGRAM, "{payload}");
            let mut at = 0;
            for k in 0..f.count {
                assert_eq!(f.offset(k), at, "{payload} fragment {k}");
                assert!(f.len(k) <= MAX_DATAGRAM, "{payload} fragment {k}");
                assert!(f.count == 1 || f.len(k) >= HEADER + 4, "{payload}");
                at += f.len(k);
            }
            assert_eq!(at, payload);
        }
        assert_eq!(Fragments::new(65_536).count, 2);
        assert_eq!(Fragments::new(1 << 20).count, 17);
    }
}
