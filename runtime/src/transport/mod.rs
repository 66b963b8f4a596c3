//! Transports: the run's services over iceoryx2 shared memory ([`iox`]) or, as the
//! baseline it is measured against, UDP loopback ([`udp`]), behind one publisher and
//! one subscriber type picked once, at start; the services' QoS and the ports each
//! role opens ([`ports`]).
//!
//! Every service of a run is named `teleop/<prefix>/<service>`, so that two runs (or
//! two tests) with different prefixes never meet, while `iox2 service list` with the
//! default iceoryx2 configuration still sees them. We never load an iceoryx2
//! configuration file (`Config::default()`, not `global_config()`), so a stray
//! `$PWD/config/iceoryx2.toml` cannot change a run.

pub mod iox;
pub mod ports;
pub mod udp;

pub use iox::{ServiceNames, alive_nodes, cleanup_dead_nodes, services_of_run};
pub use ports::{RobotPorts, SchedulerPorts};

use iceoryx2::node::NodeCreationFailure;
use iceoryx2::port::publisher::{Publisher, PublisherCreateError};
use iceoryx2::port::subscriber::{Subscriber, SubscriberCreateError};
use iceoryx2::port::{LoanError, ReceiveError, SendError};
use iceoryx2::prelude::*;
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenOrCreateError;
use iceoryx2::service::service_name::ServiceNameError;
use std::fmt;

/// Why a service or port could not be set up or used. Each variant keeps
/// iceoryx2's (or the socket's) own error as its source.
#[derive(Debug)]
pub enum TransportError {
    /// The run prefix is not usable in a service name.
    BadPrefix(String),
    /// The iceoryx2 node could not be created.
    Node(NodeError),
    /// A service could not be opened or created (e.g. a run with another N uses the
    /// same prefix).
    Service {
        /// Service name.
        name: String,
        /// iceoryx2's reason.
        source: ServiceError,
    },
    /// A publisher or subscriber could not be created.
    Port {
        /// Service name.
        name: String,
        /// iceoryx2's or the socket's reason.
        source: PortError,
    },
    /// Sending failed.
    Send {
        /// Service name.
        name: String,
        /// iceoryx2's reason.
        source: SendFailure,
    },
    /// Receiving failed.
    Receive {
        /// Service name (`udp` for a socket).
        name: String,
        /// iceoryx2's or the socket's reason.
        source: ReceiveFailure,
    },
}

/// Why the node could not be created.
#[derive(Debug)]
pub enum NodeError {
    /// The name is not a valid node name.
    Name(SemanticStringError),
    /// iceoryx2 refused.
    Create(NodeCreationFailure),
}

/// Why a service could not be opened or created.
#[derive(Debug)]
pub enum ServiceError {
    /// The name is not a valid service name.
    Name(ServiceNameError),
    /// iceoryx2 refused.
    OpenOrCreate(PublishSubscribeOpenOrCreateError),
}

/// Why a port could not be created.
#[derive(Debug)]
pub enum PortError {
    /// A publisher.
    Publisher(PublisherCreateError),
    /// A subscriber.
    Subscriber(SubscriberCreateError),
    /// A UDP socket.
    Udp(std::io::Error),
}

/// Why a send failed.
#[derive(Debug)]
pub enum SendFailure {
    /// No sample could be loaned.
    Loan(LoanError),
    /// The sample could not be delivered.
    Send(SendError),
}

/// Why a receive failed.
#[derive(Debug)]
pub enum ReceiveFailure {
    /// iceoryx2.
    Iceoryx2(ReceiveError),
    /// A UDP socket.
    Udp(std::io::Error),
}

impl fmt::Display for TransportError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            TransportError::BadPrefix(p) => write!(
                f,
                "--prefix `{p}` is not usable (allowed: 1–64 characters of a-z, A-Z, 0-9, '-', '_', '.')"
            ),
            TransportError::Node(NodeError::Name(e)) => {
                write!(f, "cannot create the iceoryx2 node: {e:?}")
            }
            TransportError::Node(NodeError::Create(e)) => {
                write!(f, "cannot create the iceoryx2 node: {e:?}")
            }
            TransportError::Service { name, source } => {
                let reason = match source {
                    ServiceError::Name(e) => format!("{e:?}"),
                    ServiceError::OpenOrCreate(e) => format!("{e:?}"),
                };
                write!(
                    f,
                    "cannot open service {name}: {reason} (a run with a different number of slaves on the same --prefix?)"
                )
            }
            TransportError::Port { name, source } => match source {
                PortError::Publisher(e) => write!(f, "cannot create a port on {name}: {e:?}"),
                PortError::Subscriber(e) => write!(f, "cannot create a port on {name}: {e:?}"),
                PortError::Udp(e) => write!(f, "cannot create a port on {name}: {e}"),
            },
            TransportError::Send { name, source } => match source {
                SendFailure::Loan(e) => write!(f, "send failed: {name}: {e:?}"),
                SendFailure::Send(e) => write!(f, "send failed: {name}: {e:?}"),
            },
            TransportError::Receive { name, source } => match source {
                ReceiveFailure::Iceoryx2(e) => write!(f, "receive failed: {name}: {e:?}"),
                ReceiveFailure::Udp(e) => write!(f, "receive failed: {name}: {e}"),
            },
        }
    }
}

impl std::error::Error for TransportError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            TransportError::Port {
                source: PortError::Udp(e),
                ..
            }
            | TransportError::Receive {
                source: ReceiveFailure::Udp(e),
                ..
            } => Some(e),
            TransportError::Send {
                source: SendFailure::Send(e),
                ..
            } => Some(e),
            TransportError::Receive {
                source: ReceiveFailure::Iceoryx2(e),
                ..
            } => Some(e),
            _ => None,
        }
    }
}

/// Which transport carries the samples: iceoryx2 shared memory, or UDP loopback
/// as the baseline it is measured against.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Transport {
    /// Zero-copy shared memory (the testbed's transport).
    Iceoryx2,
    /// Datagrams on 127.0.0.1 (the baseline).
    Udp,
}

/// Views a payload as its bytes. Payloads are `#[repr(C)]` with explicit
/// `reserved` fields, so they have no padding and every byte is initialised.
fn bytes_of<T: Copy>(msg: &T) -> &[u8] {
    // SAFETY: T is a padding-free repr(C) payload (see above); the slice covers
    // exactly the value and lives as long as the borrow.
    unsafe { std::slice::from_raw_parts((msg as *const T).cast::<u8>(), std::mem::size_of::<T>()) }
}

/// A publisher of `T`.
pub enum Pub<T: std::fmt::Debug + ZeroCopySend + 'static> {
    /// Over iceoryx2.
    Iox {
        /// The port.
        port: Publisher<ipc::Service, T, ()>,
        /// Service name, for errors.
        name: String,
    },
    /// Over UDP loopback.
    Udp(udp::UdpPub),
}

impl<T: std::fmt::Debug + ZeroCopySend + Copy + 'static> Pub<T> {
    /// Publishes `msg` to every subscriber; returns how many received it.
    pub fn send(&self, msg: T) -> Result<usize, TransportError> {
        match self {
            Pub::Iox { port, name } => {
                let failed = |source| TransportError::Send {
                    name: name.clone(),
                    source,
                };
                let sample = port
                    .loan_uninit()
                    .map_err(|e| failed(SendFailure::Loan(e)))?;
                sample
                    .write_payload(msg)
                    .send()
                    .map_err(|e| failed(SendFailure::Send(e)))
            }
            Pub::Udp(p) => Ok(p.send(bytes_of(&msg))),
        }
    }
}

/// A subscriber of `T`.
pub enum Sub<T: std::fmt::Debug + ZeroCopySend + 'static> {
    /// Over iceoryx2.
    Iox {
        /// The port.
        port: Subscriber<ipc::Service, T, ()>,
        /// Service name, for errors.
        name: String,
    },
    /// Over UDP loopback.
    Udp(udp::UdpSub),
}

impl<T: std::fmt::Debug + ZeroCopySend + Copy + 'static> Sub<T> {
    /// The next message, if any; never blocks.
    pub fn try_recv(&self) -> Result<Option<T>, TransportError> {
        match self {
            Sub::Iox { port, name } => match port.receive() {
                Ok(Some(s)) => Ok(Some(*s.payload())),
                Ok(None) => Ok(None),
                Err(e) => Err(TransportError::Receive {
                    name: name.clone(),
                    source: ReceiveFailure::Iceoryx2(e),
                }),
            },
            Sub::Udp(u) => loop {
                let mut buf = [0u8; 256];
                match u.try_recv(&mut buf) {
                    Ok(Some(n)) if n == std::mem::size_of::<T>() => {
                        // SAFETY: exactly size_of::<T>() bytes of a T sent by a
                        // process of the same build (the layout is checked at join);
                        // every bit pattern of our payloads is a valid value.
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
            },
        }
    }
}
