//! The UDP loopback transport: the baseline that iceoryx2's transport latency is
//! measured against (`--transport udp`), carrying the same `#[repr(C)]` payloads as
//! datagrams. It never touches the iceoryx2 path: [`super::Pub`] and
//! [`super::Sub`] are one or the other, picked once at start.
//!
//! Every subscriber binds 127.0.0.1 at a port derived from the run prefix and its
//! role, and publishers send one datagram per subscriber, so two runs with
//! different prefixes use different ports.

use super::{Publish, ReceiveFailure, Subscribe, TransportError};
use std::net::{Ipv4Addr, SocketAddrV4, UdpSocket};

/// Base port of run `prefix`: 300 ports per run, between 20000 and 65000.
pub fn base_port(prefix: &str) -> u16 {
    let h = teleop_common::hash::fnv1a(prefix.as_bytes());
    20_000 + (h % 150) as u16 * 300
}

/// A sending socket and the subscribers' addresses.
#[derive(Debug)]
pub struct UdpPub {
    socket: UdpSocket,
    to: Vec<SocketAddrV4>,
}

/// A bound, non-blocking receiving socket.
#[derive(Debug)]
pub struct UdpSub {
    socket: UdpSocket,
}

fn loopback(port: u16) -> SocketAddrV4 {
    SocketAddrV4::new(Ipv4Addr::LOCALHOST, port)
}

impl UdpPub {
    /// A publisher to the subscribers at `ports`.
    pub fn new(ports: Vec<u16>) -> std::io::Result<Self> {
        let socket = UdpSocket::bind(loopback(0))?;
        Ok(UdpPub {
            socket,
            to: ports.into_iter().map(loopback).collect(),
        })
    }

    /// Sends `bytes` to every subscriber; returns how many sends succeeded (a
    /// subscriber that is not up yet just misses the datagram, as on a network).
    pub fn send(&self, bytes: &[u8]) -> usize {
        self.to
            .iter()
            .filter(|a| {
                self.socket
                    .send_to(bytes, *a)
                    .is_ok_and(|n| n == bytes.len())
            })
            .count()
    }
}

impl UdpSub {
    /// A subscriber bound at `port`.
    pub fn bind(port: u16) -> std::io::Result<Self> {
        let socket = UdpSocket::bind(loopback(port))?;
        socket.set_nonblocking(true)?;
        Ok(UdpSub { socket })
    }

    /// The next datagram into `buf`, if one is waiting; `Ok(None)` when none is.
    pub fn recv_into(&self, buf: &mut [u8]) -> std::io::Result<Option<usize>> {
        match self.socket.recv(buf) {
            Ok(n) => Ok(Some(n)),
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => Ok(None),
            Err(e) => Err(e),
        }
    }
}

/// Views a payload as its bytes. Payloads are `#[repr(C)]` with explicit
/// `reserved` fields, so they have no padding and every byte is initialised.
fn bytes_of<T: Copy>(msg: &T) -> &[u8] {
    // SAFETY: T is a padding-free repr(C) payload (see above); the slice covers
    // exactly the value and lives as long as the borrow.
    unsafe { std::slice::from_raw_parts((msg as *const T).cast::<u8>(), std::mem::size_of::<T>()) }
}

impl<T: Copy> Publish<T> for UdpPub {
    fn send(&self, msg: T) -> Result<usize, TransportError> {
        Ok(UdpPub::send(self, bytes_of(&msg)))
    }
}

impl<T: Copy> Subscribe<T> for UdpSub {
    fn try_recv(&self) -> Result<Option<T>, TransportError> {
        loop {
            let mut buf = [0u8; 256];
            match self.recv_into(&mut buf) {
                Ok(Some(n)) if n == std::mem::size_of::<T>() => {
                    // SAFETY: exactly size_of::<T>() bytes of a T sent by a process
                    // of the same build (the layout is checked at join); every bit
                    // pattern of our payloads is a valid value.
                    return Ok(Some(unsafe {
                        std::ptr::read_unaligned(buf.as_ptr().cast::<T>())
                    }));
                }
                // A datagram of another size is not ours: skip it.
                Ok(Some(_)) => continue,
                Ok(None) => return Ok(None),
                Err(e) => {
                    return Err(TransportError::Receive {
                        name: "udp".into(),
                        source: ReceiveFailure::Udp(e),
                    });
                }
            }
        }
    }
}

/// Port offsets of the services within a run's range (N slaves).
#[derive(Debug, Clone, Copy)]
pub struct PortPlan {
    base: u16,
    slaves: u16,
}

impl PortPlan {
    /// The plan of run `prefix` with `slaves` slaves.
    pub fn new(prefix: &str, slaves: usize) -> Self {
        PortPlan {
            base: base_port(prefix),
            slaves: slaves as u16,
        }
    }
    /// The scheduler's samples port.
    pub fn samples(&self) -> u16 {
        self.base
    }
    /// The scheduler's status port.
    pub fn status(&self) -> u16 {
        self.base + 1
    }
    /// The master's delivery port.
    pub fn deliver_master(&self) -> u16 {
        self.base + 2
    }
    /// Robot `sender`'s control port (0 master, i slave i).
    pub fn control(&self, sender: u32) -> u16 {
        self.base + 3 + sender as u16
    }
    /// Slave i's delivery port (1-based).
    pub fn deliver_slave(&self, i: u32) -> u16 {
        self.base + 3 + self.slaves + i as u16
    }
    /// Every robot's control port.
    pub fn all_controls(&self) -> Vec<u16> {
        (0..=u32::from(self.slaves))
            .map(|s| self.control(s))
            .collect()
    }
    /// Every slave's delivery port.
    pub fn all_slave_deliveries(&self) -> Vec<u16> {
        (1..=u32::from(self.slaves))
            .map(|i| self.deliver_slave(i))
            .collect()
    }
}
