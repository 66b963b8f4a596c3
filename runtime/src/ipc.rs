//! The testbed's iceoryx2 services and their payloads.
//!
//! Every service of a run is named `teleop/<prefix>/<service>`, so that two runs (or
//! two tests) with different prefixes never meet, while `iox2 service list` with the
//! default iceoryx2 configuration still sees them. Payloads are `#[repr(C)]` and
//! defined only here: iceoryx2 identifies a payload type by its Rust path, so a copy
//! of a struct elsewhere would be `IncompatibleTypes`.
//!
//! We never load an iceoryx2 configuration file (`Config::default()`, not
//! `global_config()`), so a stray `$PWD/config/iceoryx2.toml` cannot change a run.

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use std::fmt;

/// Joints a payload can carry.
pub const MAX_DOF: usize = 8;

/// Slaves the process testbed can run: [`DeliveryMsg::members`] is a 64-bit mask.
pub const MAX_SLAVES: usize = 64;

/// [`DeliveryMsg::flags`]: q_m(s_k) reached the network (the slaves' message carries
/// a sample to apply).
pub const MASTER_FRESH: u32 = 1;

/// [`ControlMsg::target`] of a message for every robot.
pub const TARGET_ALL: u32 = u32::MAX;

/// `sender` of the master.
pub const SENDER_MASTER: u32 = 0;
/// `sender` of the scheduler.
pub const SENDER_SCHEDULER: u32 = u32::MAX;

/// Common header of samples and deliveries.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
pub struct Header {
    /// Sampling index k.
    pub k: u64,
    /// s_k, ns after the session epoch.
    pub s_k_ns: i64,
    /// CLOCK_MONOTONIC when the sender published this message (ns).
    pub send_ns: i64,
    /// 0 master, i ≥ 1 slave i, `u32::MAX` the scheduler.
    pub sender: u32,
    /// Zero.
    pub reserved: u32,
}

/// A robot's sample q(s_k), robot → scheduler (`samples`).
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
pub struct SampleMsg {
    /// k, s_k, send time, sender (0 master, i slave i).
    pub header: Header,
    /// Integration step of the sample, s_k / dt.
    pub step: i64,
    /// Joints used in `q`.
    pub dof: u32,
    /// Zero.
    pub reserved: u32,
    /// q_m(s_k) or q_si(s_k) (rad), the first `dof` entries.
    pub q: [f64; MAX_DOF],
}

/// A delivery at t_k, scheduler → master (`deliver-master`: the granted slave's
/// q_si(s_k)) or scheduler → slaves (`deliver-slaves`: q_m(s_k)).
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
pub struct DeliveryMsg {
    /// k, s_k, send time, sender = scheduler.
    pub header: Header,
    /// Granted slave, 1-based; 0 when no slave was live (the master's message then
    /// carries nothing to apply).
    pub slave: u32,
    /// Joints used in `q`.
    pub dof: u32,
    /// Intended arrival t_k, ns after the epoch.
    pub intended_ns: i64,
    /// In lockstep, the step at which it takes effect; in real time, the step the
    /// scheduler expected (robots apply it when it arrives).
    pub apply_step: i64,
    /// [`MASTER_FRESH`] or 0.
    pub flags: u32,
    /// Slave (1-based) an outage cuts off at s_k, which must ignore this message; 0
    /// for none.
    pub cut: u32,
    /// Bit i − 1 set: slave i is not lost at s_k and takes part in the master's
    /// average.
    pub members: u64,
    /// The sample (rad), the first `dof` entries.
    pub q: [f64; MAX_DOF],
}

/// Run control, scheduler → robots (`control`).
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
pub struct ControlMsg {
    /// Increases with every message.
    pub seq: u64,
    /// [`Command`] as u32.
    pub command: u32,
    /// [`ClockMode`] as u32.
    pub mode: u32,
    /// Session epoch: CLOCK_MONOTONIC (ns) of step 0 in real time, 0 in lockstep.
    pub epoch_ns: i64,
    /// Fingerprint of the scheduler's scenario.
    pub fingerprint: u64,
    /// [`PAYLOAD_LAYOUT`] of the scheduler's build.
    pub layout: u64,
    /// Lockstep: run steps up to (not including) this one.
    pub to_step: i64,
    /// Lockstep: apply deliveries up to this k first (−1: none yet).
    pub deliveries_through: i64,
    /// The robot this message is for (0 master, i slave i), [`TARGET_ALL`] for all:
    /// a robot that rejoins a running session gets its own Start.
    pub target: u32,
    /// Start: how many times this robot joined before (0 at the session start); its
    /// files are named `<role>.r<incarnation>.*` after a restart.
    pub incarnation: u32,
}

/// Status, robot → scheduler (`status`).
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
pub struct StatusMsg {
    /// 0 master, i slave i.
    pub sender: u32,
    /// [`Status`] as u32.
    pub kind: u32,
    /// Fingerprint of the robot's scenario.
    pub fingerprint: u64,
    /// [`PAYLOAD_LAYOUT`] of the robot's build.
    pub layout: u64,
    /// Process id.
    pub pid: u32,
    /// Zero.
    pub reserved: u32,
    /// Step reached (acks, done).
    pub step: i64,
    /// CLOCK_MONOTONIC at send (ns).
    pub send_ns: i64,
}

/// Commands of [`ControlMsg`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum Command {
    /// The session starts (real time: at `epoch_ns`).
    Start = 1,
    /// Lockstep: advance to `to_step`.
    Advance = 2,
    /// Stop now, flush, exit.
    Stop = 3,
}

impl Command {
    /// From the wire value.
    pub fn from_u32(v: u32) -> Option<Self> {
        match v {
            1 => Some(Command::Start),
            2 => Some(Command::Advance),
            3 => Some(Command::Stop),
            _ => None,
        }
    }
}

/// Kinds of [`StatusMsg`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum Status {
    /// Joined, waiting for Start.
    Hello = 1,
    /// Lockstep: reached `step`.
    Ack = 2,
    /// Finished the run.
    Done = 3,
}

/// How simulated time advances.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum ClockMode {
    /// Every loop on CLOCK_MONOTONIC deadlines.
    Realtime = 0,
    /// The scheduler advances time from event to event; no one reads the clock.
    Lockstep = 1,
}

/// A fingerprint of the payload layouts of this build: processes built with another
/// layout refuse to join.
pub const PAYLOAD_LAYOUT: u64 = {
    let sizes = [
        std::mem::size_of::<Header>() as u64,
        std::mem::size_of::<SampleMsg>() as u64,
        std::mem::size_of::<DeliveryMsg>() as u64,
        std::mem::size_of::<ControlMsg>() as u64,
        std::mem::size_of::<StatusMsg>() as u64,
        MAX_DOF as u64,
        2, // bump when a field changes meaning without changing a size
    ];
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut i = 0;
    while i < sizes.len() {
        h ^= sizes[i];
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
        i += 1;
    }
    h
};

/// Why a service or port could not be set up or used.
#[derive(Debug, Clone, PartialEq)]
pub enum IpcError {
    /// The run prefix is not usable in a service name.
    BadPrefix(String),
    /// The iceoryx2 node could not be created.
    Node(String),
    /// A service could not be opened or created (e.g. a run with another N uses the
    /// same prefix).
    Service {
        /// Service name.
        name: String,
        /// iceoryx2's reason.
        reason: String,
    },
    /// A publisher or subscriber could not be created.
    Port {
        /// Service name.
        name: String,
        /// iceoryx2's reason.
        reason: String,
    },
    /// Sending failed.
    Send(String),
    /// Receiving failed.
    Receive(String),
}

impl fmt::Display for IpcError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            IpcError::BadPrefix(p) => write!(
                f,
                "--prefix `{p}` is not usable (allowed: 1–64 characters of a-z, A-Z, 0-9, '-', '_', '.')"
            ),
            IpcError::Node(r) => write!(f, "cannot create the iceoryx2 node: {r}"),
            IpcError::Service { name, reason } => write!(
                f,
                "cannot open service {name}: {reason} (a run with a different number of slaves on the same --prefix?)"
            ),
            IpcError::Port { name, reason } => {
                write!(f, "cannot create a port on {name}: {reason}")
            }
            IpcError::Send(r) => write!(f, "send failed: {r}"),
            IpcError::Receive(r) => write!(f, "receive failed: {r}"),
        }
    }
}

impl std::error::Error for IpcError {}

/// Subscriber slots kept free on every service for outside readers (`iox2`, tools).
pub const SPARE_SUBSCRIBERS: usize = 4;

/// The service names of a run.
#[derive(Debug, Clone)]
pub struct ServiceNames {
    /// `teleop/<prefix>`.
    pub base: String,
}

impl ServiceNames {
    /// Names under `prefix`, checked.
    pub fn new(prefix: &str) -> Result<Self, IpcError> {
        let ok = !prefix.is_empty()
            && prefix.len() <= 64
            && prefix
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c));
        if !ok {
            return Err(IpcError::BadPrefix(prefix.into()));
        }
        Ok(ServiceNames {
            base: format!("teleop/{prefix}"),
        })
    }

    /// Name of service `what`.
    pub fn name(&self, what: &str) -> String {
        format!("{}/{what}", self.base)
    }
}

/// The iceoryx2 configuration every process uses: the defaults, never a file.
pub fn config() -> Config {
    Config::default()
}

/// A node of this process, with iceoryx2's own signal handling off (we use ctrlc).
pub fn node(name: &str) -> Result<Node<ipc::Service>, IpcError> {
    let node_name = NodeName::new(name).map_err(|e| IpcError::Node(format!("{e:?}")))?;
    NodeBuilder::new()
        .name(&node_name)
        .config(&config())
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| IpcError::Node(format!("{e:?}")))
}

/// Removes what dead nodes (SIGKILLed processes of any run) left behind; returns how
/// many were cleaned.
pub fn cleanup_dead_nodes() -> usize {
    let mut cleaned = 0;
    let _ = Node::<ipc::Service>::list(&config(), |state| {
        if let NodeState::Dead(view) = state
            && view.try_remove_stale_resources().is_ok()
        {
            cleaned += 1;
        }
        CallbackProgression::Continue
    });
    cleaned
}

/// Number of live iceoryx2 nodes on this machine.
pub fn alive_nodes() -> usize {
    let mut alive = 0;
    let _ = Node::<ipc::Service>::list(&config(), |state| {
        if let NodeState::Alive(_) = state {
            alive += 1;
        }
        CallbackProgression::Continue
    });
    alive
}

/// The QoS of the services of a run with `slaves` slaves. Every process derives the
/// same values from N, as iceoryx2 requires on open.
#[derive(Debug, Clone, Copy)]
struct Qos {
    nodes: usize,
    publishers: usize,
    subscribers: usize,
    buffer: usize,
    history: usize,
}

fn open<T: std::fmt::Debug + ZeroCopySend + 'static>(
    node: &Node<ipc::Service>,
    name: &str,
    q: Qos,
) -> Result<
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>,
    IpcError,
> {
    let service_name = ServiceName::new(name).map_err(|e| IpcError::Service {
        name: name.into(),
        reason: format!("{e:?}"),
    })?;
    node.service_builder(&service_name)
        .publish_subscribe::<T>()
        .max_publishers(q.publishers)
        .max_subscribers(q.subscribers + SPARE_SUBSCRIBERS)
        .subscriber_max_buffer_size(q.buffer)
        .history_size(q.history)
        // iceoryx2's default of 20 nodes per service would cap N at 18.
        .max_nodes(q.nodes + SPARE_SUBSCRIBERS)
        // A subscriber that dies must never block a publisher: the oldest sample is
        // overwritten instead.
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| IpcError::Service {
            name: name.into(),
            reason: format!("{e:?}"),
        })
}

/// Which transport carries the samples: iceoryx2 shared memory, or UDP loopback
/// as the baseline it is measured against.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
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
    Udp(crate::udp::UdpPub),
}

impl<T: std::fmt::Debug + ZeroCopySend + Copy + 'static> Pub<T> {
    /// Publishes `msg` to every subscriber; returns how many received it.
    pub fn send(&self, msg: T) -> Result<usize, IpcError> {
        match self {
            Pub::Iox { port, name } => {
                let sample = port
                    .loan_uninit()
                    .map_err(|e| IpcError::Send(format!("{name}: {e:?}")))?;
                sample
                    .write_payload(msg)
                    .send()
                    .map_err(|e| IpcError::Send(format!("{name}: {e:?}")))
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
    Udp(crate::udp::UdpSub),
}

impl<T: std::fmt::Debug + ZeroCopySend + Copy + 'static> Sub<T> {
    /// The next message, if any; never blocks.
    pub fn try_recv(&self) -> Result<Option<T>, IpcError> {
        match self {
            Sub::Iox { port, name } => match port.receive() {
                Ok(Some(s)) => Ok(Some(*s.payload())),
                Ok(None) => Ok(None),
                Err(e) => Err(IpcError::Receive(format!("{name}: {e:?}"))),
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
                    Err(e) => return Err(IpcError::Receive(format!("udp: {e}"))),
                }
            },
        }
    }
}

fn publisher<T: std::fmt::Debug + ZeroCopySend + Copy + 'static>(
    node: &Node<ipc::Service>,
    name: String,
    q: Qos,
) -> Result<Pub<T>, IpcError> {
    let port = open::<T>(node, &name, q)?
        .publisher_builder()
        .backpressure_strategy(BackpressureStrategy::DiscardData)
        .create()
        .map_err(|e| IpcError::Port {
            name: name.clone(),
            reason: format!("{e:?}"),
        })?;
    Ok(Pub::Iox { port, name })
}

fn subscriber<T: std::fmt::Debug + ZeroCopySend + Copy + 'static>(
    node: &Node<ipc::Service>,
    name: String,
    q: Qos,
) -> Result<Sub<T>, IpcError> {
    let port = open::<T>(node, &name, q)?
        .subscriber_builder()
        .buffer_size(q.buffer)
        .create()
        .map_err(|e| IpcError::Port {
            name: name.clone(),
            reason: format!("{e:?}"),
        })?;
    Ok(Sub::Iox { port, name })
}

fn udp_pub<T: std::fmt::Debug + ZeroCopySend + 'static>(
    ports: Vec<u16>,
) -> Result<Pub<T>, IpcError> {
    crate::udp::UdpPub::new(ports)
        .map(Pub::Udp)
        .map_err(|e| IpcError::Port {
            name: "udp".into(),
            reason: e.to_string(),
        })
}

fn udp_sub<T: std::fmt::Debug + ZeroCopySend + 'static>(port: u16) -> Result<Sub<T>, IpcError> {
    crate::udp::UdpSub::bind(port)
        .map(Sub::Udp)
        .map_err(|e| IpcError::Port {
            name: format!("udp 127.0.0.1:{port}"),
            reason: e.to_string(),
        })
}

/// Services' QoS for N slaves.
struct RunQos {
    samples: Qos,
    deliver_master: Qos,
    deliver_slaves: Qos,
    control: Qos,
    status: Qos,
}

fn run_qos(slaves: usize) -> RunQos {
    let robots = slaves + 1;
    // Room for several sampling instants of every robot: a scheduler that stalls for
    // a few instants still finds every sample.
    let deliveries = 64;
    let nodes = robots + 1;
    RunQos {
        samples: Qos {
            nodes,
            publishers: robots,
            subscribers: 1,
            buffer: 8 * robots,
            history: 0,
        },
        deliver_master: Qos {
            nodes,
            publishers: 1,
            subscribers: 1,
            buffer: deliveries,
            history: 0,
        },
        deliver_slaves: Qos {
            nodes,
            publishers: 1,
            subscribers: slaves,
            buffer: deliveries,
            history: 0,
        },
        // No history: every robot subscribes before its first hello, and the
        // scheduler only answers hellos, so nothing is missed; a robot restarted
        // mid-run must not take the session's first Start for its own.
        control: Qos {
            nodes,
            publishers: 1,
            subscribers: robots,
            buffer: 16,
            history: 0,
        },
        status: Qos {
            nodes,
            publishers: robots,
            subscribers: 1,
            buffer: 8 * robots,
            history: 0,
        },
    }
}

/// The scheduler's ports.
pub struct SchedulerPorts {
    /// Keeps the node alive.
    pub node: Node<ipc::Service>,
    /// Robots' samples.
    pub samples: Sub<SampleMsg>,
    /// Robots' status.
    pub status: Sub<StatusMsg>,
    /// Deliveries to the master.
    pub deliver_master: Pub<DeliveryMsg>,
    /// Deliveries to the slaves.
    pub deliver_slaves: Pub<DeliveryMsg>,
    /// Run control.
    pub control: Pub<ControlMsg>,
}

impl SchedulerPorts {
    /// Opens (or creates) the run's services as the scheduler.
    pub fn open(prefix: &str, slaves: usize, transport: Transport) -> Result<Self, IpcError> {
        let names = ServiceNames::new(prefix)?;
        let node = node(&format!("{prefix}-scheduler"))?;
        if transport == Transport::Udp {
            let plan = crate::udp::PortPlan::new(prefix, slaves);
            return Ok(SchedulerPorts {
                samples: udp_sub(plan.samples())?,
                status: udp_sub(plan.status())?,
                deliver_master: udp_pub(vec![plan.deliver_master()])?,
                deliver_slaves: udp_pub(plan.all_slave_deliveries())?,
                control: udp_pub(plan.all_controls())?,
                node,
            });
        }
        let q = run_qos(slaves);
        Ok(SchedulerPorts {
            samples: subscriber(&node, names.name("samples"), q.samples)?,
            status: subscriber(&node, names.name("status"), q.status)?,
            deliver_master: publisher(&node, names.name("deliver-master"), q.deliver_master)?,
            deliver_slaves: publisher(&node, names.name("deliver-slaves"), q.deliver_slaves)?,
            control: publisher(&node, names.name("control"), q.control)?,
            node,
        })
    }
}

/// A robot's ports (master or slave).
pub struct RobotPorts {
    /// Keeps the node alive.
    pub node: Node<ipc::Service>,
    /// Our samples to the scheduler.
    pub samples: Pub<SampleMsg>,
    /// Our status to the scheduler.
    pub status: Pub<StatusMsg>,
    /// Deliveries for us.
    pub deliveries: Sub<DeliveryMsg>,
    /// Run control.
    pub control: Sub<ControlMsg>,
}

impl RobotPorts {
    /// Opens (or creates) the run's services as robot `sender` (0 master, i slave i).
    pub fn open(
        prefix: &str,
        slaves: usize,
        sender: u32,
        transport: Transport,
    ) -> Result<Self, IpcError> {
        let names = ServiceNames::new(prefix)?;
        let role = if sender == SENDER_MASTER {
            "master".to_string()
        } else {
            format!("slave{sender}")
        };
        let node = node(&format!("{prefix}-{role}"))?;
        if transport == Transport::Udp {
            let plan = crate::udp::PortPlan::new(prefix, slaves);
            let deliveries = if sender == SENDER_MASTER {
                plan.deliver_master()
            } else {
                plan.deliver_slave(sender)
            };
            return Ok(RobotPorts {
                samples: udp_pub(vec![plan.samples()])?,
                status: udp_pub(vec![plan.status()])?,
                deliveries: udp_sub(deliveries)?,
                control: udp_sub(plan.control(sender))?,
                node,
            });
        }
        let q = run_qos(slaves);
        let (deliveries, dq) = if sender == SENDER_MASTER {
            ("deliver-master", q.deliver_master)
        } else {
            ("deliver-slaves", q.deliver_slaves)
        };
        Ok(RobotPorts {
            samples: publisher(&node, names.name("samples"), q.samples)?,
            status: publisher(&node, names.name("status"), q.status)?,
            deliveries: subscriber(&node, names.name(deliveries), dq)?,
            control: subscriber(&node, names.name("control"), q.control)?,
            node,
        })
    }
}

/// Names of the services of run `prefix` that still exist on this machine (empty once
/// every process of the run has ended).
pub fn services_of_run(prefix: &str) -> Vec<String> {
    let base = format!("teleop/{prefix}/");
    let mut found = Vec::new();
    let _ = <ipc::Service as iceoryx2::service::Service>::list(&config(), |s| {
        let name = s.static_details.name().as_str().to_string();
        if name.starts_with(&base) {
            found.push(name);
        }
        CallbackProgression::Continue
    });
    found
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The sizes the README's payload table gives, and no padding: `bytes_of` relies
    /// on every byte being a field.
    #[test]
    fn payload_sizes_match_the_documented_layout() {
        use std::mem::size_of;
        assert_eq!(size_of::<Header>(), 32);
        assert_eq!(size_of::<SampleMsg>(), 32 + 8 + 8 + 8 * MAX_DOF);
        assert_eq!(size_of::<DeliveryMsg>(), 32 + 8 + 16 + 16 + 8 * MAX_DOF);
        assert_eq!(size_of::<DeliveryMsg>(), 136);
        assert_eq!(size_of::<ControlMsg>(), 64);
        assert_eq!(size_of::<StatusMsg>(), 48);
    }
}
