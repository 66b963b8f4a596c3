//! The run's services over iceoryx2: the node, the services with their QoS, ports,
//! and the clean-up of what dead processes left.

use super::{
    NodeError, PortError, Pub, Publish, ReceiveFailure, SendFailure, ServiceError, Sub, Subscribe,
    TransportError,
};
use iceoryx2::node::NodeView;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;

/// A publisher of `T` on an iceoryx2 service.
pub struct IoxPub<T: std::fmt::Debug + ZeroCopySend + 'static> {
    port: Publisher<ipc::Service, T, ()>,
    /// Service name, for errors.
    name: String,
    /// Under `iceoryx2+zenoh`, the tunnel's wake-up, notified after each send. Boxed:
    /// a notifier is 1.4 kB, which would sit inline in every port of the 1 kHz loop
    /// on one host, where it is `None`.
    wake: Option<Box<Notifier<ipc::Service>>>,
    /// A sample loaned ahead of its send ([`IoxPub::prepare`]).
    loaned: std::cell::RefCell<Option<Loaned<T>>>,
}

/// A loaned, not yet written sample of `T`.
type Loaned<T> =
    iceoryx2::sample_mut_uninit::SampleMutUninit<ipc::Service, std::mem::MaybeUninit<T>, ()>;

impl<T: std::fmt::Debug + ZeroCopySend + Copy + 'static> IoxPub<T> {
    /// Loans the next send's sample now. A loan is the costly part of a send after
    /// the loop slept (4–9 µs of cache and TLB misses in the shared memory's
    /// allocator, measured on this VM, against 1–3 µs for the send itself): a robot
    /// loans in the step before a sampling step, so that at s_k only the write and
    /// the send remain. Zero-copy's own pattern (loan, write in place, send); a
    /// failed loan is left to the send, which loans again and reports it.
    pub fn prepare(&self) {
        let mut loaned = self.loaned.borrow_mut();
        if loaned.is_none() {
            *loaned = self.port.loan_uninit().ok();
        }
    }
}

impl<T: std::fmt::Debug + ZeroCopySend + Copy + 'static> Publish<T> for IoxPub<T> {
    fn send(&self, msg: T) -> Result<usize, TransportError> {
        let failed = |source| TransportError::Send {
            name: self.name.clone(),
            source,
        };
        let ahead = self.loaned.borrow_mut().take();
        let sample = match ahead {
            Some(s) => s,
            None => self
                .port
                .loan_uninit()
                .map_err(|e| failed(SendFailure::Loan(e)))?,
        };
        let sent = sample
            .write_payload(msg)
            .send()
            .map_err(|e| failed(SendFailure::Send(e)))?;
        if let Some(w) = &self.wake {
            // A wake-up that fails only leaves the tunnel to its next poll.
            let _ = w.notify();
        }
        Ok(sent)
    }
}

/// A subscriber of `T` on an iceoryx2 service.
pub struct IoxSub<T: std::fmt::Debug + ZeroCopySend + 'static> {
    port: Subscriber<ipc::Service, T, ()>,
    /// Service name, for errors.
    name: String,
}

impl<T: std::fmt::Debug + ZeroCopySend + Copy + 'static> Subscribe<T> for IoxSub<T> {
    fn try_recv(&self) -> Result<Option<T>, TransportError> {
        match self.port.receive() {
            Ok(Some(s)) => Ok(Some(*s.payload())),
            Ok(None) => Ok(None),
            Err(e) => Err(TransportError::Receive {
                name: self.name.clone(),
                source: ReceiveFailure::Iceoryx2(e),
            }),
        }
    }
}

/// Subscriber slots kept free on every service for outside readers (`iox2`, tools,
/// and the Zenoh tunnel of `run.sh --netns`, which subscribes to every service).
pub const SPARE_SUBSCRIBERS: usize = 4;
/// Publisher slots kept free on every service for the Zenoh tunnel, which publishes
/// on every service it bridges into its host (`run.sh --netns`): without it the
/// scheduler's host, where the scheduler is a delivery service's one publisher,
/// would refuse the tunnel's (`ExceedsMaxSupportedPublishers`).
pub const TUNNEL_PUBLISHERS: usize = 1;

/// The service names of a run.
#[derive(Debug, Clone)]
pub struct ServiceNames {
    /// `teleop/<prefix>`.
    pub base: String,
}

impl ServiceNames {
    /// Names under `prefix`, checked.
    pub fn new(prefix: &str) -> Result<Self, TransportError> {
        let ok = !prefix.is_empty()
            && prefix.len() <= 64
            && prefix
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c));
        if !ok {
            return Err(TransportError::BadPrefix(prefix.into()));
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

/// The iceoryx2 configuration every process uses: the defaults, never a file, except
/// that a node does not clean up dead nodes on creation and destruction: iceoryx2
/// 0.10 would clean a dead node without details with the global configuration, whose
/// first use prints "No config file was loaded" on every process's stderr (pushing
/// the real error out of the launcher's tail); [`cleanup_dead_nodes`] does it instead.
pub fn config() -> Config {
    let mut c = Config::default();
    c.global.node.cleanup_dead_nodes_on_creation = false;
    c.global.node.cleanup_dead_nodes_on_destruction = false;
    c
}

/// The iceoryx2 node name of `role` (`scheduler`, `master`, `slave3`) in run
/// `prefix`: how one process of a run finds another in the node list.
pub fn node_name(prefix: &str, role: &str) -> String {
    format!("{prefix}-{role}")
}

/// A node of this process, with iceoryx2's own signal handling off (we use ctrlc).
pub fn node(name: &str) -> Result<Node<ipc::Service>, TransportError> {
    let node_name = NodeName::new(name).map_err(|e| TransportError::Node(NodeError::Name(e)))?;
    NodeBuilder::new()
        .name(&node_name)
        .config(&config())
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| TransportError::Node(NodeError::Create(e)))
}

/// How old an empty iceoryx2 shared-memory file must be to count as orphaned: a
/// creator sizes its file right after creating it (microseconds), so an empty one
/// this old was left by a process killed in between.
const UNSIZED_AGE: std::time::Duration = std::time::Duration::from_secs(10);

/// Removes the iceoryx2 shared-memory files in `dir` (`/dev/shm`) that are empty and
/// older than `age`; returns their names. A process SIGKILLed between creating such
/// a file and sizing it leaves one, and iceoryx2 0.10 opening it (which every
/// dead-node clean-up does) waits for it to be sized for ever: `MappingSizeIsZero`
/// is retried without the timeout its other cases have
/// (`iceoryx2-cal` `dynamic_storage/posix_shared_memory.rs`). Only `iox2_` files are
/// touched, none with content, none younger than `age`.
pub fn remove_unsized_shm(dir: &std::path::Path, age: std::time::Duration) -> Vec<String> {
    let mut removed = Vec::new();
    let Ok(entries) = std::fs::read_dir(dir) else {
        return removed;
    };
    for e in entries.filter_map(Result::ok) {
        let name = e.file_name().to_string_lossy().into_owned();
        if !name.starts_with("iox2_") {
            continue;
        }
        let stale = e.metadata().is_ok_and(|m| {
            m.is_file()
                && m.len() == 0
                && m.modified()
                    .ok()
                    .and_then(|t| t.elapsed().ok())
                    .is_some_and(|old| old >= age)
        });
        if stale && std::fs::remove_file(e.path()).is_ok() {
            removed.push(name);
        }
    }
    removed
}

/// Removes what dead nodes (SIGKILLed processes of any run) left behind; returns how
/// many were cleaned. Orphaned empty shared-memory files go first
/// ([`remove_unsized_shm`]): iceoryx2's own clean-up would hang on them.
pub fn cleanup_dead_nodes() -> usize {
    for name in remove_unsized_shm(std::path::Path::new("/dev/shm"), UNSIZED_AGE) {
        teleop_cli::say!("removed {name}: an empty iceoryx2 file a killed process left");
    }
    let mut cleaned = 0;
    let _ = Node::<ipc::Service>::list(&config(), |state| {
        // A node without details (its process was killed while creating it) is
        // skipped: iceoryx2 0.10 would clean it with the global configuration, whose
        // first use loads no file here and says so in a warning on every process's
        // stderr, and that clean-up fails anyway (nothing of a run was registered).
        if let NodeState::Dead(view) = state
            && view.details().is_some()
            && view.try_remove_stale_resources().is_ok()
        {
            cleaned += 1;
        }
        CallbackProgression::Continue
    });
    cleaned
}

/// pid of a live iceoryx2 node named `name` other than `own` (this process's own
/// node), if there is one: the process that owns that role of a live run.
pub fn live_node(name: &str, own: Option<&Node<ipc::Service>>) -> Option<u32> {
    let mut found = None;
    let _ = Node::<ipc::Service>::list(&config(), |state| {
        if let NodeState::Alive(view) = &state
            && own.is_none_or(|n| n.id() != view.id())
            && let Some(d) = view.details()
            && d.name().as_str() == name
        {
            found = Some(d.process_id().value() as u32);
            return CallbackProgression::Stop;
        }
        CallbackProgression::Continue
    });
    found
}

/// Those of `names` that are the names of dead iceoryx2 nodes (their process ended
/// without removing them: SIGKILLed, say), with the pid each had.
pub fn dead_nodes_among(names: &[String]) -> Vec<(String, u32)> {
    let mut dead = Vec::new();
    let _ = Node::<ipc::Service>::list(&config(), |state| {
        if let NodeState::Dead(view) = &state
            && let Some(d) = view.details()
            && names.iter().any(|n| n == d.name().as_str())
        {
            dead.push((d.name().as_str().to_string(), d.process_id().value() as u32));
        }
        CallbackProgression::Continue
    });
    dead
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
pub(crate) struct Qos {
    pub(crate) nodes: usize,
    pub(crate) publishers: usize,
    pub(crate) subscribers: usize,
    pub(crate) buffer: usize,
    pub(crate) history: usize,
}

pub(crate) fn open<T: std::fmt::Debug + ZeroCopySend + 'static>(
    node: &Node<ipc::Service>,
    name: &str,
    q: Qos,
) -> Result<
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>,
    TransportError,
> {
    let service_name = ServiceName::new(name).map_err(|e| TransportError::Service {
        name: name.into(),
        source: ServiceError::Name(e),
    })?;
    node.service_builder(&service_name)
        .publish_subscribe::<T>()
        .max_publishers(q.publishers + TUNNEL_PUBLISHERS)
        .max_subscribers(q.subscribers + SPARE_SUBSCRIBERS)
        .subscriber_max_buffer_size(q.buffer)
        .history_size(q.history)
        // iceoryx2's default of 20 nodes per service would cap N at 18.
        .max_nodes(q.nodes + SPARE_SUBSCRIBERS)
        // A subscriber that dies must never block a publisher: the oldest sample is
        // overwritten instead.
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| TransportError::Service {
            name: name.into(),
            source: ServiceError::OpenOrCreate(e),
        })
}

/// A notifier of the wake-up event service `name` (`iceoryx2+zenoh`).
pub(crate) fn wake_notifier(
    node: &Node<ipc::Service>,
    name: &str,
) -> Result<Notifier<ipc::Service>, TransportError> {
    let service_name = ServiceName::new(name).map_err(|e| TransportError::Service {
        name: name.into(),
        source: ServiceError::Name(e),
    })?;
    node.service_builder(&service_name)
        .event()
        .open_or_create()
        .map_err(|e| TransportError::Service {
            name: name.into(),
            source: ServiceError::Event(e),
        })?
        .notifier_builder()
        .create()
        .map_err(|e| TransportError::Port {
            name: name.into(),
            source: PortError::Notifier(e),
        })
}

pub(crate) fn publisher<T: std::fmt::Debug + ZeroCopySend + Copy + 'static>(
    node: &Node<ipc::Service>,
    name: String,
    q: Qos,
    wake: Option<&str>,
) -> Result<Pub<T>, TransportError> {
    let wake = wake
        .map(|w| wake_notifier(node, w).map(Box::new))
        .transpose()?;
    let port = open::<T>(node, &name, q)?
        .publisher_builder()
        .backpressure_strategy(BackpressureStrategy::DiscardData)
        .create()
        .map_err(|e| TransportError::Port {
            name: name.clone(),
            source: PortError::Publisher(e),
        })?;
    Ok(Pub::Iox(IoxPub {
        port,
        name,
        wake,
        loaned: std::cell::RefCell::new(None),
    }))
}

pub(crate) fn subscriber<T: std::fmt::Debug + ZeroCopySend + Copy + 'static>(
    node: &Node<ipc::Service>,
    name: String,
    q: Qos,
) -> Result<Sub<T>, TransportError> {
    let port = open::<T>(node, &name, q)?
        .subscriber_builder()
        .buffer_size(q.buffer)
        .create()
        .map_err(|e| TransportError::Port {
            name: name.clone(),
            source: PortError::Subscriber(e),
        })?;
    Ok(Sub::Iox(IoxSub { port, name }))
}

/// Services' QoS for N slaves.
pub(crate) struct RunQos {
    pub(crate) reports: Qos,
    pub(crate) telemetry: Qos,
    pub(crate) samples: Qos,
    pub(crate) deliver_master: Qos,
    pub(crate) deliver_slaves: Qos,
    pub(crate) control: Qos,
    pub(crate) status: Qos,
}

pub(crate) fn run_qos(slaves: usize) -> RunQos {
    let robots = slaves + 1;
    // Room for several sampling instants of every robot: a scheduler that stalls for
    // a few instants still finds every sample.
    let deliveries = 64;
    let nodes = robots + 1;
    RunQos {
        // Once a second from each robot: a few seconds' worth.
        reports: Qos {
            nodes,
            publishers: robots,
            subscribers: 1,
            buffer: 4 * robots,
            history: 0,
        },
        telemetry: telemetry_qos(),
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

/// Readers the telemetry service takes at once (`teleop top`, the launcher's status
/// line, `scripts/telemetry.py`), besides [`SPARE_SUBSCRIBERS`].
pub const TELEMETRY_READERS: usize = 8;

/// The telemetry's QoS, the same whatever N: a reader opens it without knowing the
/// run's N. History 1: a reader that comes late sees the last second at once; the
/// scheduler's publisher overwrites what a stalled reader has not taken (safe
/// overflow), so a reader that comes, stalls or goes never touches the run.
pub(crate) fn telemetry_qos() -> Qos {
    Qos {
        nodes: 1 + TELEMETRY_READERS,
        publishers: 1,
        subscribers: TELEMETRY_READERS,
        buffer: 2,
        history: 1,
    }
}

/// A subscriber of an existing service `name`, opened, never created: a reader that
/// outlives or predates the run must not leave a service of its own behind. `None`
/// while the service does not exist.
pub(crate) fn reader<T: std::fmt::Debug + ZeroCopySend + Copy + 'static>(
    node: &Node<ipc::Service>,
    name: &str,
    q: Qos,
) -> Result<Option<Sub<T>>, TransportError> {
    use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenError as E;
    let service_name = ServiceName::new(name).map_err(|e| TransportError::Service {
        name: name.into(),
        source: ServiceError::Name(e),
    })?;
    let service = match node
        .service_builder(&service_name)
        .publish_subscribe::<T>()
        .open()
    {
        Ok(s) => s,
        // Not there yet, or going away as the run ends.
        Err(E::DoesNotExist | E::IsMarkedForDestruction | E::HangsInCreation) => return Ok(None),
        Err(e) => {
            return Err(TransportError::Service {
                name: name.into(),
                source: ServiceError::Open(e),
            });
        }
    };
    let port = service
        .subscriber_builder()
        .buffer_size(q.buffer)
        .create()
        .map_err(|e| TransportError::Port {
            name: name.into(),
            source: PortError::Subscriber(e),
        })?;
    Ok(Some(Sub::Iox(IoxSub {
        port,
        name: name.into(),
    })))
}

/// The prefixes of the runs on this machine that publish telemetry
/// (`teleop/<prefix>/telemetry` exists), sorted.
pub fn telemetry_prefixes() -> Vec<String> {
    let mut found = Vec::new();
    let _ = <ipc::Service as iceoryx2::service::Service>::list(&config(), |s| {
        let name = s.static_details.name().as_str();
        if let Some(p) = name
            .strip_prefix("teleop/")
            .and_then(|r| r.strip_suffix("/telemetry"))
        {
            found.push(p.to_string());
        }
        CallbackProgression::Continue
    });
    found.sort();
    found.dedup();
    found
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
mod unsized_tests {
    use super::remove_unsized_shm;
    use std::time::Duration;

    /// Only an empty `iox2_` file older than the age is removed: not a young empty
    /// one (its creator may be sizing it), not one with content, not another
    /// program's.
    #[test]
    fn only_old_empty_iceoryx2_files_are_removed() {
        let dir = std::env::temp_dir().join(format!("unsized-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("dir");
        for (name, content) in [
            ("iox2_old_empty", &b""[..]),
            ("iox2_old_sized", &b"x"[..]),
            ("other_old_empty", &b""[..]),
        ] {
            std::fs::write(dir.join(name), content).expect("write");
        }
        std::thread::sleep(Duration::from_millis(1100));
        std::fs::write(dir.join("iox2_young_empty"), b"").expect("write");
        let removed = remove_unsized_shm(&dir, Duration::from_secs(1));
        assert_eq!(removed, vec!["iox2_old_empty".to_string()]);
        let mut left: Vec<String> = std::fs::read_dir(&dir)
            .expect("list")
            .filter_map(Result::ok)
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .collect();
        left.sort();
        assert_eq!(
            left,
            ["iox2_old_sized", "iox2_young_empty", "other_old_empty"]
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
}
