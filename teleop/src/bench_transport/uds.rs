//! The Unix-socket link of `teleop bench transport`: one `SOCK_STREAM` connection
//! between the two processes; busy mode polls a non-blocking socket, event mode
//! sleeps in a blocking `read`.
//!
//! A stream has no message boundaries: every message is exactly the case's payload
//! size, read with a loop until it is whole (a 1 MiB message takes several reads,
//! the socket buffer being ~200 kB) and written with a loop until it is all sent;
//! both keep their place across calls, so a wait that ends mid-message never loses
//! the framing.
//!
//! The socket lives in Linux's abstract namespace (`@teleop-bench/<prefix>/<case>`):
//! no file to remove, gone with the last process that holds it.

use super::link::{
    Case, HEADER, Header, Link, LinkError, Listening, Mode, SEND_STALL, SLICE, not_yet, peer_gone,
};
use std::io::Read;
use std::os::fd::AsRawFd;
use std::os::linux::net::SocketAddrExt;
use std::os::unix::net::{SocketAddr, UnixListener, UnixStream};
use std::time::{Duration, Instant};

/// The abstract socket address `name`.
fn abstract_address(name: &str) -> Result<SocketAddr, LinkError> {
    SocketAddr::from_abstract_name(name)
        .map_err(|e| LinkError::failed(format!("uds: address @{name}"), e))
}

/// Sets up the measuring end: a listening socket at `@teleop-bench/<prefix>/<case>`.
pub(crate) fn listen(case: &Case, prefix: &str) -> Result<Box<dyn Listening>, LinkError> {
    let name = format!("teleop-bench/{prefix}/{}", case.label());
    let listener = UnixListener::bind_addr(&abstract_address(&name)?)
        .map_err(|e| LinkError::failed(format!("uds: listen at @{name}"), e))?;
    Ok(Box::new(Pending {
        listener,
        name,
        case: *case,
    }))
}

/// Joins as the echo end: connects to the measuring end's socket `address`.
pub(crate) fn join(case: &Case, address: &str) -> Result<Box<dyn Link>, LinkError> {
    let stream = UnixStream::connect_addr(&abstract_address(address)?)
        .map_err(|e| LinkError::failed(format!("uds: connect to @{address}"), e))?;
    Ok(Box::new(UdsLink::new(stream, case)?))
}

/// The measuring end, waiting for the peer to connect.
struct Pending {
    listener: UnixListener,
    name: String,
    case: Case,
}

impl Listening for Pending {
    fn address(&self) -> String {
        self.name.clone()
    }

    fn connect(
        self: Box<Self>,
        until: Instant,
        exited: &mut dyn FnMut() -> bool,
    ) -> Result<Box<dyn Link>, LinkError> {
        let failed = |e| LinkError::failed("uds: accept", e);
        self.listener.set_nonblocking(true).map_err(failed)?;
        let stream = loop {
            match self.listener.accept() {
                Ok((stream, _)) => break stream,
                Err(e) if not_yet(&e) => {}
                Err(e) => return Err(failed(e)),
            }
            if exited() || Instant::now() >= until {
                return Err(LinkError::Closed {
                    what: "uds: the peer never connected".into(),
                });
            }
            std::thread::sleep(Duration::from_millis(1));
        };
        // The listener (and its address) goes here: one peer per case.
        Ok(Box::new(UdsLink::new(stream, &self.case)?))
    }
}

/// One end of the link.
struct UdsLink {
    stream: UnixStream,
    /// The message sent, filled once; each send rewrites the header only.
    tx: Vec<u8>,
    /// The message being received, and how much of it is in.
    rx: Vec<u8>,
    got: usize,
}

impl UdsLink {
    /// The link over `stream`, set up for the case's mode.
    fn new(stream: UnixStream, case: &Case) -> Result<UdsLink, LinkError> {
        let failed = |e| LinkError::failed("uds: set up the socket", e);
        match case.mode {
            Mode::Busy => stream.set_nonblocking(true).map_err(failed)?,
            Mode::Event => {
                stream.set_nonblocking(false).map_err(failed)?;
                stream.set_read_timeout(Some(SLICE)).map_err(failed)?;
                stream.set_write_timeout(Some(SLICE)).map_err(failed)?;
            }
        }
        Ok(UdsLink {
            stream,
            tx: vec![0; case.payload],
            rx: vec![0; case.payload],
            got: 0,
        })
    }

    /// Writes `tx[from..]` once; how many bytes went. `send(2)` with `MSG_NOSIGNAL`
    /// rather than `write(2)`: a peer that died must be an error here, not a SIGPIPE
    /// that kills this process (`teleop` keeps SIGPIPE's default, see `main_with`).
    fn write_some(&self, from: usize) -> std::io::Result<usize> {
        let rest = &self.tx[from..];
        // SAFETY: `rest` is a live, initialised buffer of `rest.len()` bytes for the
        // duration of the call, and the descriptor is this link's open socket.
        let n = unsafe {
            libc::send(
                self.stream.as_raw_fd(),
                rest.as_ptr().cast::<libc::c_void>(),
                rest.len(),
                libc::MSG_NOSIGNAL,
            )
        };
        usize::try_from(n).map_err(|_| std::io::Error::last_os_error())
    }
}

impl Link for UdsLink {
    fn send(&mut self, h: Header) -> Result<(), LinkError> {
        h.write(&mut self.tx[..HEADER]);
        let mut sent = 0;
        let mut stalled: Option<Instant> = None;
        while sent < self.tx.len() {
            match self.write_some(sent) {
                Ok(0) => return Err(LinkError::Closed { what: "uds".into() }),
                Ok(n) => {
                    sent += n;
                    stalled = None;
                }
                Err(e) if peer_gone(&e) => return Err(LinkError::Closed { what: "uds".into() }),
                Err(e) if not_yet(&e) => {
                    let since = *stalled.get_or_insert_with(Instant::now);
                    if since.elapsed() > SEND_STALL {
                        return Err(LinkError::failed("uds: send", e));
                    }
                }
                Err(e) => return Err(LinkError::failed("uds: send", e)),
            }
        }
        Ok(())
    }

    fn recv(&mut self, until: Instant) -> Result<Option<Header>, LinkError> {
        loop {
            match self.stream.read(&mut self.rx[self.got..]) {
                Ok(0) => return Err(LinkError::Closed { what: "uds".into() }),
                Ok(n) => {
                    self.got += n;
                    if self.got == self.rx.len() {
                        self.got = 0;
                        return Ok(Header::read(&self.rx));
                    }
                    continue;
                }
                Err(e) if peer_gone(&e) => return Err(LinkError::Closed { what: "uds".into() }),
                Err(e) if not_yet(&e) => {}
                Err(e) => return Err(LinkError::failed("uds: receive", e)),
            }
            if Instant::now() >= until {
                return Ok(None);
            }
        }
    }

    fn repeat_hello(&self) -> bool {
        false
    }
}
