//! The iceoryx2 link of `teleop bench transport`: publish-subscribe of `[u8]`
//! slices of the case's payload size over shared memory, one service each way
//! (`teleop/<prefix>/bench/<case>/ping` and `…/pong`); in event mode each sender also
//! notifies an event service (`…/ping-wake`, `…/pong-wake`) and the receiver sleeps
//! in its listener until then.
//!
//! Zero copy, as an application would use it: the sender loans a sample of the
//! whole payload in the shared segment and writes only the header (sequence, send
//! time) into it; the receiver reads the header in place. The payload itself is
//! never copied, so the latency stays flat from 64 B to 1 MiB while the sockets,
//! which copy every byte into the kernel and out again, grow with the size. Each
//! chunk of the publisher's segment is filled once, the first time it is loaned
//! (see [`Written`]), so that every byte a sample hands over is initialised.
//!
//! The services, ports and nodes go with the processes: both ends drop theirs at
//! the end of the case (a killed peer's are removed by the runtime's dead-node
//! clean-up, which `teleop bench transport` runs before and after).

use super::link::{Case, HEADER, Header, Link, LinkError, Listening, Mode};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use std::mem::MaybeUninit;
use std::time::Instant;
use teleop_runtime::transport::ServiceNames;
use teleop_runtime::transport::iox::{node, node_name};

/// Samples a subscriber holds: one round trip is in flight at a time, and a second
/// slot keeps a stale start-up hello from displacing it.
const BUFFER: usize = 2;

/// The node name of the measuring end of run `prefix`.
pub(crate) fn ping_node(prefix: &str) -> String {
    node_name(prefix, "bench-ping")
}

/// The node name of the echo end of run `prefix`.
pub(crate) fn echo_node(prefix: &str) -> String {
    node_name(prefix, "bench-echo")
}

/// The case's services are under this name (`teleop/<prefix>/bench/<case>`).
fn base(case: &Case, prefix: &str) -> Result<String, LinkError> {
    let names = ServiceNames::new(prefix).map_err(|e| LinkError::failed("iceoryx2", e))?;
    Ok(names.name(&format!("bench/{}", case.label())))
}

/// Sets up the measuring end: it publishes on `ping` and subscribes to `pong`.
pub(crate) fn listen(case: &Case, prefix: &str) -> Result<Box<dyn Listening>, LinkError> {
    let base = base(case, prefix)?;
    let link = IoxLink::open(case, &ping_node(prefix), &base, "ping", "pong")?;
    Ok(Box::new(Pending { link, base }))
}

/// Joins as the echo end: it publishes on `pong` and subscribes to `ping`.
pub(crate) fn join(case: &Case, prefix: &str, address: &str) -> Result<Box<dyn Link>, LinkError> {
    let link = IoxLink::open(case, &echo_node(prefix), address, "pong", "ping")?;
    Ok(Box::new(link))
}

/// The measuring end with its ports up; the peer finds the services by name.
struct Pending {
    link: IoxLink,
    base: String,
}

impl Listening for Pending {
    fn address(&self) -> String {
        self.base.clone()
    }

    /// Waits until the peer's ports are on the services (its subscriber to `ping`,
    /// its publisher on `pong`, in event mode its listener of `ping-wake`), so that
    /// the first hello reaches it; iceoryx2 connects the ports on the next send.
    fn connect(
        self: Box<Self>,
        until: Instant,
        exited: &mut dyn FnMut() -> bool,
    ) -> Result<Box<dyn Link>, LinkError> {
        while !self.link.peer_ready() {
            if exited() || Instant::now() >= until {
                return Err(LinkError::Closed {
                    what: format!("iceoryx2: the peer never opened {}", self.base),
                });
            }
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
        Ok(Box::new(self.link))
    }
}

/// The payload addresses of the chunks of the publisher's segment that have been
/// filled once. A segment has `subscribers × (buffer + borrowed) + history +
/// loaned` = 4 chunks here; should there ever be more than fit, a chunk not
/// recorded is filled on every loan, which is slower but still correct.
#[derive(Debug, Default)]
struct Written {
    at: [usize; 16],
    len: usize,
}

impl Written {
    /// Whether the chunk at `at` has been filled.
    fn contains(&self, at: usize) -> bool {
        self.at[..self.len].contains(&at)
    }

    /// Records that the chunk at `at` has been filled.
    fn insert(&mut self, at: usize) {
        if let Some(slot) = self.at.get_mut(self.len) {
            *slot = at;
            self.len += 1;
        }
    }
}

/// Event mode's wake-ups: this end's notifier, after each send, and its listener,
/// where it sleeps.
struct Wake {
    notifier: Notifier<ipc::Service>,
    listener: Listener<ipc::Service>,
}

/// A publish-subscribe service of `[u8]`.
type PubSub =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, [u8], ()>;
/// An event service.
type Event = iceoryx2::service::port_factory::event::PortFactory<ipc::Service>;

/// One end of the link. The ports are declared before the services and these
/// before the node, so that they are dropped in that order.
struct IoxLink {
    publisher: Publisher<ipc::Service, [u8], ()>,
    subscriber: Subscriber<ipc::Service, [u8], ()>,
    wake: Option<Wake>,
    payload: usize,
    written: Written,
    /// The services this end publishes on (and notifies) and subscribes to: where
    /// it sees whether the peer's ports are up.
    out: PubSub,
    inp: PubSub,
    out_wake: Option<Event>,
    _node: Node<ipc::Service>,
}

/// Opens (or creates) the publish-subscribe service `name`; both ends ask for the
/// same QoS, as iceoryx2 requires on open.
fn pubsub(node: &Node<ipc::Service>, name: &str) -> Result<PubSub, LinkError> {
    let what = || format!("iceoryx2: open service {name}");
    let service_name = ServiceName::new(name).map_err(|e| LinkError::failed(what(), e))?;
    node.service_builder(&service_name)
        .publish_subscribe::<[u8]>()
        .max_publishers(1)
        .max_subscribers(1)
        .max_nodes(2)
        .subscriber_max_buffer_size(BUFFER)
        .subscriber_max_borrowed_samples(1)
        .history_size(0)
        // A peer that dies must never block the other end's publisher.
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| LinkError::failed(what(), e))
}

/// Opens (or creates) the event service `name`.
fn event(node: &Node<ipc::Service>, name: &str) -> Result<Event, LinkError> {
    let what = || format!("iceoryx2: open event service {name}");
    let service_name = ServiceName::new(name).map_err(|e| LinkError::failed(what(), e))?;
    node.service_builder(&service_name)
        .event()
        .max_notifiers(1)
        .max_listeners(1)
        .max_nodes(2)
        .open_or_create()
        .map_err(|e| LinkError::failed(what(), e))
}

impl IoxLink {
    /// The node `node_name` with a publisher on `<base>/<out>` and a subscriber on
    /// `<base>/<inp>` (and their wake-up events in event mode).
    fn open(
        case: &Case,
        node_name: &str,
        base: &str,
        out: &str,
        inp: &str,
    ) -> Result<IoxLink, LinkError> {
        let node = node(node_name).map_err(|e| LinkError::failed("iceoryx2", e))?;
        let (out_name, inp_name) = (format!("{base}/{out}"), format!("{base}/{inp}"));
        let out = pubsub(&node, &out_name)?;
        let inp = pubsub(&node, &inp_name)?;
        let publisher = out
            .publisher_builder()
            .initial_max_slice_len(case.payload)
            .allocation_strategy(AllocationStrategy::Static)
            .max_loaned_samples(1)
            .create()
            .map_err(|e| LinkError::failed(format!("iceoryx2: publisher on {out_name}"), e))?;
        let subscriber = inp
            .subscriber_builder()
            .buffer_size(BUFFER)
            .create()
            .map_err(|e| LinkError::failed(format!("iceoryx2: subscriber on {inp_name}"), e))?;
        let (wake, out_wake) = match case.mode {
            Mode::Busy => (None, None),
            Mode::Event => {
                let (out_name, inp_name) = (format!("{out_name}-wake"), format!("{inp_name}-wake"));
                let out_wake = event(&node, &out_name)?;
                let notifier = out_wake.notifier_builder().create().map_err(|e| {
                    LinkError::failed(format!("iceoryx2: notifier on {out_name}"), e)
                })?;
                let listener = event(&node, &inp_name)?
                    .listener_builder()
                    .create()
                    .map_err(|e| {
                        LinkError::failed(format!("iceoryx2: listener on {inp_name}"), e)
                    })?;
                (Some(Wake { notifier, listener }), Some(out_wake))
            }
        };
        Ok(IoxLink {
            publisher,
            subscriber,
            wake,
            payload: case.payload,
            written: Written::default(),
            out,
            inp,
            out_wake,
            _node: node,
        })
    }

    /// Whether the peer's ports are up: a subscriber on what this end publishes, a
    /// publisher on what it subscribes to, a listener of its wake-ups.
    fn peer_ready(&self) -> bool {
        self.out.dynamic_config().number_of_subscribers() > 0
            && self.inp.dynamic_config().number_of_publishers() > 0
            && self
                .out_wake
                .as_ref()
                .is_none_or(|e| e.dynamic_config().number_of_listeners() > 0)
    }
}

impl Link for IoxLink {
    fn send(&mut self, h: Header) -> Result<(), LinkError> {
        let mut sample = self
            .publisher
            .loan_slice_uninit(self.payload)
            .map_err(|e| LinkError::failed("iceoryx2: loan", e))?;
        let bytes = sample.payload_mut();
        // Zero copy: only the header is written per message (see the module's
        // doc); a chunk is filled once, the first time it is loaned.
        let at = bytes.as_ptr() as usize;
        if !self.written.contains(at) {
            bytes.fill(MaybeUninit::new(0));
            self.written.insert(at);
        }
        for (to, from) in bytes.iter_mut().zip(h.to_bytes()) {
            to.write(from);
        }
        // SAFETY: every byte of the slice is initialised. The first HEADER bytes were
        // written just above. The rest of the chunk was filled when this chunk was
        // first loaned (`written` records its address, which is fixed: the segment
        // is mapped once, `AllocationStrategy::Static` never moves it) or just now;
        // only this publisher writes its segment (a subscriber gets `&[u8]` views of
        // the samples), so what it wrote stays. A chunk not recorded (see `Written`)
        // was just filled.
        let sample = unsafe { sample.assume_init() };
        sample
            .send()
            .map_err(|e| LinkError::failed("iceoryx2: send", e))?;
        if let Some(w) = &self.wake {
            w.notifier
                .notify()
                .map_err(|e| LinkError::failed("iceoryx2: notify", e))?;
        }
        Ok(())
    }

    fn recv(&mut self, until: Instant) -> Result<Option<Header>, LinkError> {
        loop {
            if let Some(sample) = self
                .subscriber
                .receive()
                .map_err(|e| LinkError::failed("iceoryx2: receive", e))?
            {
                // Read in place: the payload is not copied.
                let payload: &[u8] = sample.payload();
                return match Header::read(payload) {
                    Some(h) => Ok(Some(h)),
                    None => Err(LinkError::failed(
                        "iceoryx2: receive",
                        format!(
                            "a sample of {} B, shorter than the {HEADER}-byte header",
                            payload.len()
                        ),
                    )),
                };
            }
            let now = Instant::now();
            if now >= until {
                return Ok(None);
            }
            if let Some(w) = &self.wake {
                // Sleeps until the peer's notify (sent after its sample) or `until`;
                // a wake-up without a sample (a stale notify) just loops.
                w.listener
                    .timed_wait(|_| {}, until - now)
                    .map_err(|e| LinkError::failed("iceoryx2: wait", e))?;
            }
        }
    }
}
