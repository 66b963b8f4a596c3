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

pub mod bell;
pub mod iox;
pub mod ports;
pub mod udp;

pub use bell::Bell;
pub use iox::{
    ServiceNames, TELEMETRY_READERS, alive_nodes, cleanup_dead_nodes, dead_nodes_among, live_node,
    node_name, services_of_run, telemetry_prefixes,
};
pub use ports::{RobotPorts, SchedulerPorts, TelemetryReader};

use iceoryx2::node::NodeCreationFailure;
use iceoryx2::port::listener::ListenerCreateError;
use iceoryx2::port::notifier::NotifierCreateError;
use iceoryx2::port::publisher::PublisherCreateError;
use iceoryx2::port::subscriber::SubscriberCreateError;
use iceoryx2::port::{LoanError, ReceiveError, SendError};
use iceoryx2::prelude::SemanticStringError;
use iceoryx2::service::builder::event::EventOpenOrCreateError;
use iceoryx2::service::builder::publish_subscribe::{
    PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError,
};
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
    /// A live process of another run (or of this one) already holds this role on the
    /// prefix: a second scheduler, or a second process of one robot.
    PrefixInUse {
        /// The run prefix.
        prefix: String,
        /// The role (`scheduler`, `master`, `slave2`).
        role: String,
        /// pid of the live process holding it, from its iceoryx2 node's details.
        pid: u32,
    },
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
    /// iceoryx2 refused to open an existing service (a reader's).
    Open(PublishSubscribeOpenError),
    /// iceoryx2 refused an event service: the tunnel's wake-up (`iceoryx2+zenoh`),
    /// lockstep's hand-off.
    Event(EventOpenOrCreateError),
}

/// Why a port could not be created.
#[derive(Debug)]
pub enum PortError {
    /// A publisher.
    Publisher(PublisherCreateError),
    /// A subscriber.
    Subscriber(SubscriberCreateError),
    /// A notifier of an event: the tunnel's wake-up (`iceoryx2+zenoh`), lockstep's
    /// hand-off.
    Notifier(NotifierCreateError),
    /// A listener of lockstep's hand-off.
    Listener(ListenerCreateError),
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
            TransportError::PrefixInUse { prefix, role, pid } => write!(
                f,
                "--prefix `{prefix}` is in use: the {role} of a live run is pid {pid}; pick another --prefix or stop that run"
            ),
            TransportError::Service { name, source } => {
                let reason = match source {
                    ServiceError::Name(e) => format!("{e:?}"),
                    ServiceError::OpenOrCreate(e) => format!("{e:?}"),
                    ServiceError::Open(e) => format!("{e:?}"),
                    ServiceError::Event(e) => format!("{e:?}"),
                };
                write!(
                    f,
                    "cannot open service {name}: {reason} (a run with a different number of slaves on the same --prefix?)"
                )
            }
            TransportError::Port { name, source } => match source {
                PortError::Publisher(e) => write!(f, "cannot create a port on {name}: {e:?}"),
                PortError::Subscriber(e) => write!(f, "cannot create a port on {name}: {e:?}"),
                PortError::Notifier(e) => write!(f, "cannot create a port on {name}: {e:?}"),
                PortError::Listener(e) => write!(f, "cannot create a port on {name}: {e:?}"),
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
    /// Zero-copy shared memory.
    Iceoryx2,
    /// UDP on 127.0.0.1.
    Udp,
    /// iceoryx2 to a Zenoh tunnel on this host (`run.sh --netns`): every publisher
    /// also notifies the event service `teleop-wake/<prefix>` after each send, which
    /// the tunnel listens to (`--listener`), so that it forwards at once instead of
    /// at its next poll. The event service's name is outside `teleop/<prefix>/*`:
    /// the tunnel does not carry it to other hosts.
    #[value(name = "iceoryx2+zenoh")]
    Iceoryx2Zenoh,
}

impl Transport {
    /// The name `--transport` takes.
    pub fn name(self) -> &'static str {
        match self {
            Transport::Iceoryx2 => "iceoryx2",
            Transport::Udp => "udp",
            Transport::Iceoryx2Zenoh => "iceoryx2+zenoh",
        }
    }
}

/// The wake-up event service of run `prefix` under `iceoryx2+zenoh`.
pub fn wake_service(prefix: &str) -> String {
    format!("teleop-wake/{prefix}")
}

/// Publishes `T` to the subscribers of one service: iceoryx2's
/// ([`iox::IoxPub`]) or UDP's ([`udp::UdpPub`]), picked once at start.
pub trait Publish<T> {
    /// Publishes `msg` to every subscriber; returns how many received it.
    fn send(&self, msg: T) -> Result<usize, TransportError>;
}

/// Takes `T` from one service, never blocking: iceoryx2's ([`iox::IoxSub`]) or
/// UDP's ([`udp::UdpSub`]).
pub trait Subscribe<T> {
    /// The next message, if any.
    fn try_recv(&self) -> Result<Option<T>, TransportError>;
}

/// A publisher of `T` over whichever transport the run uses, picked at start.
/// An enum rather than a boxed trait object: the port sits inline in the ports
/// struct, so the 1 kHz loop, which runs cache-cold after every sleep, does not
/// chase a pointer and a vtable per port.
// The iceoryx2 variant is the larger (it holds a sample loaned ahead): a port is
// made once at start-up, never moved in the loop, so the size costs nothing there,
// and boxing it would put the pointer chase back.
#[allow(clippy::large_enum_variant)]
pub enum Pub<T: std::fmt::Debug + iceoryx2::prelude::ZeroCopySend + 'static> {
    /// Over iceoryx2.
    Iox(iox::IoxPub<T>),
    /// Over UDP loopback.
    Udp(udp::UdpPub),
}

impl<T: std::fmt::Debug + iceoryx2::prelude::ZeroCopySend + Copy + 'static> Pub<T> {
    /// Publishes `msg` to every subscriber; returns how many received it.
    pub fn send(&self, msg: T) -> Result<usize, TransportError> {
        match self {
            Pub::Iox(p) => p.send(msg),
            Pub::Udp(p) => Publish::<T>::send(p, msg),
        }
    }

    /// Readies the next send where the transport can (iceoryx2 loans its sample
    /// ahead: [`iox::IoxPub::prepare`]; a socket has nothing to ready).
    pub fn prepare(&self) {
        if let Pub::Iox(p) = self {
            p.prepare();
        }
    }
}

/// A subscriber of `T` over whichever transport the run uses (see [`Pub`]).
pub enum Sub<T: std::fmt::Debug + iceoryx2::prelude::ZeroCopySend + 'static> {
    /// Over iceoryx2.
    Iox(iox::IoxSub<T>),
    /// Over UDP loopback.
    Udp(udp::UdpSub),
}

impl<T: std::fmt::Debug + iceoryx2::prelude::ZeroCopySend + Copy + 'static> Sub<T> {
    /// The next message, if any; never blocks.
    pub fn try_recv(&self) -> Result<Option<T>, TransportError> {
        match self {
            Sub::Iox(s) => s.try_recv(),
            Sub::Udp(s) => Subscribe::<T>::try_recv(s),
        }
    }
}
