//! iceoryx2 plumbing: nodes under a run's prefix, service names, sizing, send and drain.
//!
//! Every channel is an iceoryx2 publish-subscribe service of `[u8]` (postcard envelopes) paired
//! with an event service of the same name + `.ev`, so a receiver can block in a WaitSet until a
//! sender notifies it. Safe overflow is on: a full subscriber loses its oldest sample and the
//! publisher never blocks; receivers count the loss from gaps in the sender's sequence numbers.
//!
//! Channels of one run (one `prefix`):
//! * `ckbot/can<N>/tx`   nodes -> wire of segment N (many publishers, one subscriber);
//! * `ckbot/can<N>/rx`   wire -> every node of segment N (fan-out of what every registered
//!   acceptance filter takes);
//! * `ckbot/can<N>/rx/<id>` wire -> module `<id>` (its personal lane: frames only some take);
//! * `ckbot/can<N>/mon`  wire -> monitors (every frame not on the fan-out: position reports,
//!   addressed commands, what no module takes); see [`BusTap`];
//! * `ckbot/ir/tx`       modules -> world (IR blinks; every module of the run sends on it);
//! * `ckbot/ir/rx/<N>/<id>` world -> module `<id>` of segment N (IR bytes on its ports);
//! * `ckbot/world/ctl`   user -> world (what the broadcaster boards and the jammer send);
//! * `ckbot/camera/<c>/frames` world -> camera of cluster `<c>` (rendered frames);
//! * `ckbot/camera/led`  every camera -> world (its LED pattern, `Body::Led`);
//! * `ckbot/ctl/<N>/<id>` launcher or `ckbot chaos` -> module `<id>` of segment N (faults);
//! * `ckbot/can<N>/ctl`  launcher or `ckbot chaos` -> wire of segment N (cut and heal);
//! * `ckbot/ack`         every process with a control channel -> the launcher and the tools:
//!   one [`Body::Ack`] per control sample taken, naming the sample by its sender's origin and
//!   sequence number, with what came of it ([`Acker`] sends, [`AckReceiver`] waits).
//!
//! Why an acknowledgement channel and not iceoryx2's request-response: the control channels
//! stay the many-to-one publish-subscribe services every sender (launcher, tools, tests)
//! already uses; iceoryx2 0.10's clients and servers cannot be attached to a WaitSet (only
//! listeners can), so they would need an event service beside them anyway; and a response goes
//! only to the client that sent the request, while here the launcher sends on a tool's behalf
//! (`ckbot chaos`) and the tool, not the supervisor's loop, is the one that waits. One channel
//! per run, few subscribers, and acks are rare (one per control sample), so every waiter
//! seeing every ack costs nothing.

use std::cell::{Cell, RefCell};
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;

use bus::envelope::{AckOutcome, Body, DecodeError, Envelope, MAX_ENVELOPE_LEN, Origin};

pub type IpcNode = Node<ipc::Service>;
pub type IpcWaitSet = WaitSet<ipc::Service>;

/// Ports a channel holds beside its modules: the wire, world, launcher, a cluster's controller
/// and camera, tools, and a restarted process whose dead predecessor's port is not yet swept.
pub const SPARE_PROCESSES: usize = 32;
/// Modules one CAN segment holds at most (node ids are one byte).
const FULL_SEGMENT: usize = 256;
/// Upper bound of processes on one segment's channel: a full segment plus the spare.
pub const MAX_PROCESSES: usize = FULL_SEGMENT + SPARE_PROCESSES;
/// Upper bound of processes on a run-wide channel (IR to the world, acknowledgements): every
/// module of the run plus the spare.
pub const MAX_RUN_PROCESSES: usize = bus::MAX_RUN_MODULES + SPARE_PROCESSES;

/// What a run's channels must hold: its modules.
///
/// Every process of a run is told it (its [`crate::Context`]) and sets it before it opens a
/// channel ([`size_channels`]), so the services it creates hold the run's modules (a segment's
/// at most a full segment: clusters that dock share a bus, so any segment may come to carry
/// every module) plus [`SPARE_PROCESSES`], not the 288 and 544 ports of the largest run: a
/// publisher's shared memory holds a buffer per possible subscriber (quadruped16: 47 -> 37.5 MiB
/// PSS). A process opens an existing service as it finds it (tools need not know the run's
/// size); only a creator sizes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct ChannelSizing {
    pub modules: usize,
}

impl Default for ChannelSizing {
    /// The largest run: what a process that was told nothing creates.
    fn default() -> Self {
        ChannelSizing {
            modules: bus::MAX_RUN_MODULES,
        }
    }
}

/// The modules of this process's run ([`size_channels`]); the largest run until it is told.
static RUN_MODULES: AtomicUsize = AtomicUsize::new(bus::MAX_RUN_MODULES);

/// Sizes the channels this process creates from now on (at least one module, at most the
/// largest run).
pub fn size_channels(sizing: ChannelSizing) {
    RUN_MODULES.store(
        sizing.modules.clamp(1, bus::MAX_RUN_MODULES),
        Ordering::Relaxed,
    );
}
/// Samples a subscriber can hold per publisher before the oldest is lost.
pub const SUBSCRIBER_BUFFER: usize = 256;
/// Connection slots a subscriber keeps for publishers gone while it held their samples.
const EXPIRED_CONNECTION_SLOTS: usize = 4;
/// Side ports a channel allows beside its main senders or receivers (dump, replay, tests).
const SIDE_PORTS: usize = 8;

#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    #[error("iceoryx2 {what} failed for '{name}': {detail}")]
    Ipc {
        what: &'static str,
        name: String,
        detail: String,
    },
    #[error("invalid name '{0}' for iceoryx2")]
    Name(String),
}

fn ipc_err(what: &'static str, name: &str, e: impl std::fmt::Debug) -> TransportError {
    TransportError::Ipc {
        what,
        name: name.to_string(),
        detail: format!("{e:?}"),
    }
}

/// The shape of a channel: who may publish and who may subscribe.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Shape {
    /// Many senders, few receivers (node -> wire, module -> world).
    ManyToOne,
    /// Few senders, many receivers (wire fan-out).
    OneToMany,
    /// Few senders, few receivers (world -> one module, launcher -> one module's control).
    OneToOne,
    /// Every module of the run sends, few receive (modules -> world, acknowledgements).
    RunToOne,
}

impl Shape {
    /// (senders, receivers, nodes) the channel's services are sized for.
    fn limits(self) -> (usize, usize, usize) {
        let modules = RUN_MODULES.load(Ordering::Relaxed);
        let segment = modules.min(FULL_SEGMENT) + SPARE_PROCESSES;
        let run = modules + SPARE_PROCESSES;
        match self {
            Shape::ManyToOne => (segment, SIDE_PORTS, segment + SIDE_PORTS),
            Shape::OneToMany => (SIDE_PORTS, segment, segment + SIDE_PORTS),
            Shape::OneToOne => (SIDE_PORTS, SIDE_PORTS, segment + SIDE_PORTS),
            Shape::RunToOne => (run, SIDE_PORTS, run + SIDE_PORTS),
        }
    }
}

pub fn can_tx(segment: u8) -> String {
    format!("ckbot/can{segment}/tx")
}
pub fn can_rx(segment: u8) -> String {
    format!("ckbot/can{segment}/rx")
}
/// Segment `segment`'s personal lane of node `node` (wire -> that module): the frames only
/// some registered acceptance filters take, a command addressed to it among them.
pub fn can_rx_node(segment: u8, node: u8) -> String {
    format!("ckbot/can{segment}/rx/{node:02x}")
}
/// Segment `segment`'s monitors' lane (wire -> dump, views, the cluster's controller): every
/// frame that is not on the shared fan-out, so shared + monitors is the whole bus.
pub fn can_monitor(segment: u8) -> String {
    format!("ckbot/can{segment}/mon")
}
pub fn ir_tx() -> String {
    "ckbot/ir/tx".to_string()
}
pub fn ir_rx(module: bus::ModuleAddr) -> String {
    format!("ckbot/ir/rx/{}/{:02x}", module.segment, module.node)
}
/// Rendered frames for the camera of cluster `cluster` (world -> camera).
pub fn camera_frames(cluster: u8) -> String {
    format!("ckbot/camera/{cluster}/frames")
}
/// LED patterns of every camera box (cameras -> world).
pub fn camera_led() -> String {
    "ckbot/camera/led".to_string()
}
/// Faults for one module (launcher or `ckbot chaos` -> module).
pub fn module_ctl(module: bus::ModuleAddr) -> String {
    format!("ckbot/ctl/{}/{:02x}", module.segment, module.node)
}
/// Control of the world by the user: board commands, the jammer.
pub fn world_ctl() -> String {
    "ckbot/world/ctl".to_string()
}

/// Control of segment `segment`'s wire (launcher or `ckbot chaos` -> wire): cut and heal.
pub fn wire_ctl(segment: u8) -> String {
    format!("ckbot/can{segment}/ctl")
}

/// Acknowledgements of control samples (every process with a control channel -> the launcher
/// and the tools).
pub fn acks() -> String {
    "ckbot/ack".to_string()
}

/// Control of host `host`'s bridge (launcher or `ckbot chaos` -> that bridge): partition and
/// heal of a run across hosts.
pub fn bridge_ctl(host: u8) -> String {
    format!("ckbot/bridge/{host}/ctl")
}

/// Whether a channel carries the robot's own traffic (CAN, IR, cameras), which a partitioned
/// host's bridge stops carrying; the rest is the run's control plane (faults, cut and heal,
/// the world's commands, acknowledgements), which crosses a partition so the heal can too.
pub fn is_robot_traffic(channel: &str) -> bool {
    let channel = channel.strip_suffix(".ev").unwrap_or(channel);
    !(channel.ends_with("/ctl") || channel.starts_with("ckbot/ctl/") || channel == acks())
}

/// What a run is made of, as far as its channels go (a host's bridge holds and carries the
/// channels of it that cross hosts, each with the shape its services are sized for).
#[derive(Clone, Debug, Default, serde::Serialize, serde::Deserialize)]
pub struct RunLayout {
    /// Each CAN segment with the node ids of its members (their personal lanes).
    pub segments: Vec<(u8, Vec<u8>)>,
    /// Every module of the run.
    pub modules: Vec<bus::ModuleAddr>,
    /// The self-reassembly clusters that have a camera.
    pub cameras: Vec<u8>,
    /// Hosts of a run across hosts (1 on one machine).
    pub hosts: u8,
}

#[cfg(test)]
mod robot_traffic {
    use super::*;

    #[test]
    fn a_partition_stops_the_robots_traffic_and_lets_control_and_acks_through() {
        let m = bus::ModuleAddr::new(0, 0x12);
        for robot in [
            can_tx(0),
            can_rx(0),
            can_rx_node(0, 0x12),
            can_monitor(0),
            ir_tx(),
            ir_rx(m),
            camera_frames(1),
            camera_led(),
        ] {
            assert!(is_robot_traffic(&robot), "{robot}");
            assert!(is_robot_traffic(&format!("{robot}.ev")), "{robot}.ev");
        }
        for control in [
            module_ctl(m),
            wire_ctl(0),
            world_ctl(),
            acks(),
            bridge_ctl(1),
        ] {
            assert!(!is_robot_traffic(&control), "{control}");
            assert!(!is_robot_traffic(&format!("{control}.ev")), "{control}.ev");
        }
    }
}

/// A channel held open with its run sizing by a process that neither sends nor receives on
/// it (a host's bridge), with a listener on its event service to wake when a local process
/// notifies on it.
pub struct HeldChannel {
    _pubsub: PubSub,
    _event: Event,
    listener: Listener<ipc::Service>,
    notifier: Notifier<ipc::Service>,
}

impl HeldChannel {
    pub fn open(node: &IpcNode, name: &str, shape: Shape) -> Result<Self, TransportError> {
        let pubsub = open_pubsub(node, name, shape)?;
        let event = open_event(node, name, shape)?;
        let listener = listener_of(&event, name)?;
        let notifier = notifier_of(&event, name)?;
        Ok(HeldChannel {
            _pubsub: pubsub,
            _event: event,
            listener,
            notifier,
        })
    }

    /// Wakes the channel's receivers (samples were published on it by someone who may not
    /// have notified after them).
    pub fn notify(&self) {
        let _ = self.notifier.notify();
    }

    /// The listener to attach to a WaitSet.
    pub fn listener(&self) -> &Listener<ipc::Service> {
        &self.listener
    }

    /// Consumes pending wake-ups without blocking.
    pub fn consume(&self) {
        let _ = self.listener.try_wait(|_| {});
    }
}

/// The iceoryx2 config of a run: everything lives under `prefix`.
pub fn config_for(prefix: &str) -> Result<Config, TransportError> {
    let mut config = Config::default();
    // Each subscriber keeps slots for the connections of publishers that left while it still
    // held their samples, beside one per possible publisher; iceoryx2's default of 128 slots
    // of ~3.6 kB was 0.46 MB of every subscriber's heap, most of a module's memory. Ours hold
    // no sample past a drain. A process-local setting: no service's static config changes.
    config
        .defaults
        .publish_subscribe
        .subscriber_expired_connection_buffer = EXPIRED_CONNECTION_SLOTS;
    // A node leaving cleanly does not look through every other node of the run for dead ones:
    // that is a few files per node (iceoryx2's node monitors), so O(N) per exit and O(N^2)
    // for a swarm's stop. A module of chain:256x2 spent 7.5 s in it after SIGTERM (strace:
    // 2,900 stats and 1,300 opens of /tmp/iceoryx2/nodes). Dead nodes are cleaned when a
    // process is started again (`create_node`) and by every launch for dead runs.
    config.global.node.cleanup_dead_nodes_on_destruction = false;
    config.global.prefix =
        FileName::new(prefix.as_bytes()).map_err(|_| TransportError::Name(prefix.to_string()))?;
    Ok(config)
}

/// Creates this process's iceoryx2 node under the run's prefix, first removing what dead
/// nodes of the run left behind (a tool, a restarted process).
pub fn create_node(prefix: &str, name: &str) -> Result<IpcNode, TransportError> {
    create_node_with(prefix, name, true)
}

/// [`create_node`]; `scan_for_dead: false` skips the look for dead nodes, for a process that
/// starts with its run, when none can be dead yet (the scan is O(N) per process, so O(N^2)
/// for a swarm's start).
pub fn create_node_with(
    prefix: &str,
    name: &str,
    scan_for_dead: bool,
) -> Result<IpcNode, TransportError> {
    let mut config = config_for(prefix)?;
    config.global.node.cleanup_dead_nodes_on_creation = scan_for_dead;
    config.global.service.cleanup_dead_nodes_on_open = scan_for_dead;
    let node_name = NodeName::new(name).map_err(|_| TransportError::Name(name.to_string()))?;
    retry(name, || {
        NodeBuilder::new()
            .name(&node_name)
            .config(&config)
            .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
            .create::<ipc::Service>()
            .map_err(|e| ipc_err("node create", name, e))
    })
}

/// A WaitSet that returns on SIGTERM/SIGINT so processes can exit cleanly.
pub fn create_waitset() -> Result<IpcWaitSet, TransportError> {
    WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
        .create::<ipc::Service>()
        .map_err(|e| ipc_err("waitset create", "waitset", e))
}

/// What one wait of a process shell ended with.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Woken {
    /// SIGTERM/SIGINT: the process should stop.
    Stop,
    /// Something arrived or the timeout passed.
    Run,
}

/// Blocks in `waitset` until a notification or `timeout`: the one
/// wait every process shell (module, wire, world, controller) does per step. `fired[i]` is set
/// when `watched[i]` woke it (the others are cleared).
pub fn wait_once(
    waitset: &IpcWaitSet,
    watched: &[iceoryx2::waitset::WaitSetGuard<ipc::Service>],
    fired: &mut [bool],
    timeout: Duration,
) -> Result<Woken, TransportError> {
    fired.iter_mut().for_each(|f| *f = false);
    let result = waitset
        .wait_and_process_once_with_timeout(
            |id| {
                for (f, g) in fired.iter_mut().zip(watched) {
                    *f |= id.has_event_from(g);
                }
                CallbackProgression::Continue
            },
            timeout,
        )
        .map_err(|e| ipc_err("waitset wait", "waitset", e))?;
    Ok(match result {
        iceoryx2::waitset::WaitSetRunResult::TerminationRequest
        | iceoryx2::waitset::WaitSetRunResult::StopRequest => Woken::Stop,
        _ => Woken::Run,
    })
}

/// Retries an operation for a while: opening a service can fail transiently while another
/// process is creating it or cleaning up after a dead node.
fn retry<T>(
    name: &str,
    mut f: impl FnMut() -> Result<T, TransportError>,
) -> Result<T, TransportError> {
    let deadline = Instant::now() + Duration::from_secs(5);
    loop {
        match f() {
            Ok(v) => return Ok(v),
            Err(e) if Instant::now() >= deadline => {
                tracing::error!(name, error = %e, "giving up after retries");
                return Err(e);
            }
            Err(e) => {
                tracing::debug!(name, error = %e, "retrying iceoryx2 open");
                std::thread::sleep(Duration::from_millis(20));
            }
        }
    }
}

type PubSub =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, [u8], ()>;
type Event = iceoryx2::service::port_factory::event::PortFactory<ipc::Service>;

fn open_pubsub(node: &IpcNode, name: &str, shape: Shape) -> Result<PubSub, TransportError> {
    let service_name =
        ServiceName::new(name).map_err(|_| TransportError::Name(name.to_string()))?;
    let (pubs, subs, nodes) = shape.limits();
    retry(name, || {
        // Opened as found (see `ChannelSizing`); created, sized, only when it is not there.
        // Two creators at once: the second fails with "exists" and its retry opens.
        let builder = node.service_builder(&service_name);
        match builder.publish_subscribe::<[u8]>().open() {
            Ok(s) => return Ok(s),
            Err(iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenError::DoesNotExist) => {}
            Err(e) => return Err(ipc_err("publish-subscribe open", name, e)),
        }
        node.service_builder(&service_name)
            .publish_subscribe::<[u8]>()
            .max_publishers(pubs)
            .max_subscribers(subs)
            .max_nodes(nodes)
            .subscriber_max_buffer_size(SUBSCRIBER_BUFFER)
            .history_size(0)
            .enable_safe_overflow(true)
            .create()
            .map_err(|e| ipc_err("publish-subscribe create", name, e))
    })
}

fn open_event(node: &IpcNode, name: &str, shape: Shape) -> Result<Event, TransportError> {
    let ev_name = format!("{name}.ev");
    let service_name =
        ServiceName::new(&ev_name).map_err(|_| TransportError::Name(ev_name.clone()))?;
    let (pubs, subs, nodes) = shape.limits();
    retry(&ev_name, || {
        // As `open_pubsub`: opened as found, sized only by its creator.
        match node.service_builder(&service_name).event().open() {
            Ok(e) => return Ok(e),
            Err(iceoryx2::service::builder::event::EventOpenError::DoesNotExist) => {}
            Err(e) => return Err(ipc_err("event open", &ev_name, e)),
        }
        node.service_builder(&service_name)
            .event()
            .max_notifiers(pubs)
            .max_listeners(subs)
            .max_nodes(nodes)
            .create()
            .map_err(|e| ipc_err("event create", &ev_name, e))
    })
}

/// A listener on a channel's event service (what a WaitSet sleeps on).
fn listener_of(event: &Event, name: &str) -> Result<Listener<ipc::Service>, TransportError> {
    retry(name, || {
        event
            .listener_builder()
            .create()
            .map_err(|e| ipc_err("listener create", name, e))
    })
}

/// A notifier on a channel's event service (what wakes its receivers).
fn notifier_of(event: &Event, name: &str) -> Result<Notifier<ipc::Service>, TransportError> {
    retry(name, || {
        event
            .notifier_builder()
            .create()
            .map_err(|e| ipc_err("notifier create", name, e))
    })
}

/// The sending end of a channel: publisher + notifier, stamping origin and sequence numbers.
pub struct Sender {
    name: String,
    origin: Origin,
    seq: u32,
    publisher: Publisher<ipc::Service, [u8], ()>,
    notifier: Notifier<ipc::Service>,
    pub sent: u64,
}

impl Sender {
    pub fn open(
        node: &IpcNode,
        name: &str,
        shape: Shape,
        origin: Origin,
    ) -> Result<Self, TransportError> {
        let pubsub = open_pubsub(node, name, shape)?;
        let event = open_event(node, name, shape)?;
        let publisher = retry(name, || {
            pubsub
                .publisher_builder()
                .initial_max_slice_len(MAX_ENVELOPE_LEN)
                .create()
                .map_err(|e| ipc_err("publisher create", name, e))
        })?;
        let notifier = notifier_of(&event, name)?;
        Ok(Sender {
            name: name.to_string(),
            origin,
            seq: 0,
            publisher,
            notifier,
            sent: 0,
        })
    }

    /// Stamps origin and the next sequence number, then publishes (without waking anyone).
    /// Returns the sequence number: the receiver's [`Body::Ack`] names the sample by it.
    pub fn publish(&mut self, sim_us: u64, body: Body) -> Result<u32, TransportError> {
        self.seq = self.seq.wrapping_add(1);
        let env = Envelope {
            origin: self.origin,
            seq: self.seq,
            sim_us,
            body,
        };
        let mut buf = [0u8; MAX_ENVELOPE_LEN];
        let bytes = env.encode(&mut buf);
        self.publish_raw(bytes)?;
        Ok(self.seq)
    }

    /// The origin this sender stamps.
    pub fn origin(&self) -> Origin {
        self.origin
    }

    /// Publishes raw bytes as they are (tests and fuzzing use this to inject garbage).
    pub fn publish_raw(&mut self, bytes: &[u8]) -> Result<(), TransportError> {
        let sample = self
            .publisher
            .loan_slice_uninit(bytes.len())
            .map_err(|e| ipc_err("loan", &self.name, e))?;
        let sample = sample.write_from_slice(bytes);
        sample.send().map_err(|e| ipc_err("send", &self.name, e))?;
        self.sent += 1;
        Ok(())
    }

    /// Wakes every receiver of the channel. Call once after a batch of publishes.
    pub fn notify(&self) -> Result<(), TransportError> {
        self.notifier
            .notify()
            .map(|_| ())
            .map_err(|e| ipc_err("notify", &self.name, e))
    }
}

/// Counters of a receiving end.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct RxCounters {
    pub received: u64,
    pub decode_errors: u64,
    /// Samples lost before we read them (gaps in a sender's sequence numbers).
    pub dropped: u64,
    /// Times a sender's sequence started again (the sender restarted: a new life).
    pub sender_restarts: u64,
    /// Wake-ups in which samples were waiting on this channel although its listener had not
    /// fired: a notification still deferred by its sender (the wire's lazy frames), or one
    /// iceoryx2 lost (see [`Receiver::drain`]). Those samples were read all the same.
    pub unnotified: u64,
}

/// Two receivers' counters added up (one process reading two lanes of one segment).
impl std::ops::Add for RxCounters {
    type Output = RxCounters;
    fn add(self, b: RxCounters) -> RxCounters {
        RxCounters {
            received: self.received + b.received,
            decode_errors: self.decode_errors + b.decode_errors,
            dropped: self.dropped + b.dropped,
            sender_restarts: self.sender_restarts + b.sender_restarts,
            unnotified: self.unnotified + b.unnotified,
        }
    }
}

/// The receiving end of a channel: subscriber + listener, decoding and counting.
pub struct Receiver {
    name: String,
    subscriber: Subscriber<ipc::Service, [u8], ()>,
    listener: Listener<ipc::Service>,
    // Interior mutability: the WaitSet guard borrows the listener for the life of the loop,
    // so draining must work through a shared reference.
    /// Each sender's last sequence number. A BTreeMap: a few comparisons per sample where
    /// SipHash showed as ~13 % of the wire's CPU per frame (perf, latency bench).
    last_seq: RefCell<BTreeMap<Origin, u32>>,
    counters: RefCell<RxCounters>,
    /// Set by the event loop that sleeps on this receiver: whether its listener fired in the
    /// last wait. A receiver nobody manages always consumes its wake-ups (tools, tests).
    woken: Cell<Option<bool>>,
}

impl Receiver {
    pub fn open(node: &IpcNode, name: &str, shape: Shape) -> Result<Self, TransportError> {
        let pubsub = open_pubsub(node, name, shape)?;
        let event = open_event(node, name, shape)?;
        let subscriber = retry(name, || {
            pubsub
                .subscriber_builder()
                .buffer_size(SUBSCRIBER_BUFFER)
                .create()
                .map_err(|e| ipc_err("subscriber create", name, e))
        })?;
        let listener = listener_of(&event, name)?;
        Ok(Receiver {
            name: name.to_string(),
            subscriber,
            listener,
            last_seq: RefCell::new(BTreeMap::new()),
            counters: RefCell::new(RxCounters::default()),
            woken: Cell::new(None),
        })
    }

    /// The listener to attach to a WaitSet.
    pub fn listener(&self) -> &Listener<ipc::Service> {
        &self.listener
    }

    /// The event loop says whether this receiver's listener fired in its last wait: a drain
    /// then reads the listener's socket only when it did (one syscall less per channel that
    /// stayed quiet; the samples themselves are always read, they cost no syscall).
    pub fn set_woken(&self, fired: bool) {
        self.woken.set(Some(fired));
    }

    /// Consumes pending wake-ups and every waiting sample. Valid envelopes go to `on_envelope`;
    /// malformed ones are counted and dropped. Returns how many samples were read.
    pub fn drain(&self, mut on_envelope: impl FnMut(Envelope)) -> usize {
        // A managed receiver whose listener stayed quiet reads its listener's socket only if
        // samples are waiting (looking costs no syscall, the socket read does). It must look:
        // iceoryx2 0.10's listener can lose a wake-up for good. Its state word goes
        // notified -> idle *before* the socket is emptied, so a notifier that notifies in
        // between sets the state to notified again and its datagram is read with the old
        // ones; the socket is then empty, the state says notified, and every later notifier
        // skips its datagram. Only a `try_wait` resets it, and a quiet listener is never
        // waited on again: the channel goes deaf (found at --speed 40: the wire's inbox went
        // deaf and all 16 modules lost their peers at once). Reading the samples anyway at
        // the next wake-up (and the `try_wait` that comes with it) ends the deafness.
        if self.woken.get() == Some(false) {
            if !self.subscriber.has_samples().unwrap_or(false) {
                return 0;
            }
            self.counters.borrow_mut().unnotified += 1;
        }
        // Reset the event so the WaitSet blocks again; the count itself does not matter.
        let _ = self.listener.try_wait(|_| {});
        let mut n = 0;
        loop {
            let sample = match self.subscriber.receive() {
                Ok(Some(s)) => s,
                Ok(None) => break,
                Err(e) => {
                    tracing::warn!(channel = %self.name, error = ?e, "receive failed");
                    break;
                }
            };
            n += 1;
            self.counters.borrow_mut().received += 1;
            match Envelope::decode(sample.payload()) {
                Ok(env) => {
                    self.track_sequence(&env);
                    on_envelope(env);
                }
                Err(e) => {
                    self.counters.borrow_mut().decode_errors += 1;
                    tracing::debug!(channel = %self.name, error = %e, "dropped malformed sample");
                }
            }
        }
        n
    }

    pub fn counters(&self) -> RxCounters {
        self.counters.borrow().clone()
    }

    fn track_sequence(&self, env: &Envelope) {
        if let Some(prev) = self.last_seq.borrow_mut().insert(env.origin, env.seq) {
            let gap = env.seq.wrapping_sub(prev).wrapping_sub(1);
            // A restarted sender starts again at 1: that is a new life, not a loss.
            if env.seq > prev && gap < u32::MAX / 2 {
                self.counters.borrow_mut().dropped += gap as u64;
            } else if env.seq <= prev {
                self.counters.borrow_mut().sender_restarts += 1;
            }
        }
    }
}

/// A monitor of a whole segment (dump, views, a cluster's controller, the camera): the
/// shared fan-out and the monitors' lane together carry every frame the wire delivers once.
pub struct BusTap {
    pub shared: Receiver,
    pub rest: Receiver,
}

impl BusTap {
    pub fn open(node: &IpcNode, segment: u8) -> Result<Self, TransportError> {
        Ok(BusTap {
            shared: Receiver::open(node, &can_rx(segment), Shape::OneToMany)?,
            rest: Receiver::open(node, &can_monitor(segment), Shape::OneToMany)?,
        })
    }

    /// Both receivers, for an event loop to sleep on.
    pub fn receivers(&self) -> [&Receiver; 2] {
        [&self.shared, &self.rest]
    }

    /// Drains both lanes (the shared fan-out first).
    pub fn drain(&self, mut on_envelope: impl FnMut(Envelope)) -> usize {
        self.shared.drain(&mut on_envelope) + self.rest.drain(&mut on_envelope)
    }

    /// Both lanes' counters added up.
    pub fn counters(&self) -> RxCounters {
        self.shared.counters() + self.rest.counters()
    }
}

/// The acknowledging end of a process with a control channel (a module, a wire, the world).
///
/// The shell queues one ack per control sample it took ([`Acker::ack`], from inside a drain)
/// and sends them after the step ([`Acker::flush`]). The publisher is opened on the first ack,
/// so a module that is never sent a control costs the swarm no extra port. An ack that cannot
/// be sent is logged and dropped: the sender's wait times out, the process goes on.
pub struct Acker {
    node: IpcNode,
    origin: Origin,
    sender: Option<Sender>,
    pending: Vec<(Origin, u32, AckOutcome)>,
}

impl Acker {
    /// Takes the process's node, which the lazily opened publisher needs.
    pub fn new(node: IpcNode, origin: Origin) -> Self {
        Acker {
            node,
            origin,
            sender: None,
            pending: Vec::new(),
        }
    }

    /// Queues the acknowledgement of control sample `env`.
    pub fn ack(&mut self, env: &Envelope, outcome: AckOutcome) {
        self.pending.push((env.origin, env.seq, outcome));
    }

    /// Acks sent so far.
    pub fn sent(&self) -> u64 {
        self.sender.as_ref().map_or(0, |s| s.sent)
    }

    /// Sends the queued acks and wakes their receivers (once).
    pub fn flush(&mut self, sim_us: u64) {
        if self.pending.is_empty() {
            return;
        }
        if self.sender.is_none() {
            match Sender::open(&self.node, &acks(), Shape::RunToOne, self.origin) {
                Ok(s) => self.sender = Some(s),
                Err(e) => {
                    tracing::warn!(error = %e, dropped = self.pending.len(), "acks not sent");
                    self.pending.clear();
                    return;
                }
            }
        }
        let tx = self.sender.as_mut().expect("opened above");
        for (to, seq, outcome) in self.pending.drain(..) {
            if let Err(e) = tx.publish(sim_us, Body::Ack { to, seq, outcome }) {
                tracing::warn!(error = %e, ?to, seq, "ack not sent");
            }
        }
        if let Err(e) = tx.notify() {
            tracing::warn!(error = %e, "ack wake-up not sent");
        }
    }
}

/// One acknowledgement as a waiter saw it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Ack {
    /// The process that took the sample.
    pub from: Origin,
    /// The sample's sender and sequence number.
    pub to: Origin,
    pub seq: u32,
    pub outcome: AckOutcome,
}

/// The waiting end of the acknowledgement channel (the launcher's, a tool's). Open it *before*
/// sending the samples to wait for: an ack published while nobody subscribes is not kept.
pub struct AckReceiver {
    rx: Receiver,
    seen: Vec<Ack>,
}

impl AckReceiver {
    pub fn open(node: &IpcNode) -> Result<Self, TransportError> {
        Ok(AckReceiver {
            rx: Receiver::open(node, &acks(), Shape::RunToOne)?,
            seen: Vec::new(),
        })
    }

    /// Waits until `from` acknowledges the sample `to` sent as `seq`, or until `deadline`
    /// (`None`). Blocks on the channel's event between arrivals; acks for other samples that
    /// arrive meanwhile are kept for later calls.
    pub fn wait_for(
        &mut self,
        from: Origin,
        to: Origin,
        seq: u32,
        deadline: Instant,
    ) -> Option<AckOutcome> {
        loop {
            self.rx.drain(|env| {
                if let Body::Ack { to, seq, outcome } = env.body {
                    self.seen.push(Ack {
                        from: env.origin,
                        to,
                        seq,
                        outcome,
                    });
                }
            });
            if let Some(a) = self
                .seen
                .iter()
                .find(|a| a.from == from && a.to == to && a.seq == seq)
            {
                return Some(a.outcome);
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return None;
            }
            // Woken by the acker's notification; the drain above resets the event first, so an
            // ack that lands between the drain and this wait still wakes it.
            if let Err(e) = self.rx.listener().timed_wait(|_| {}, left) {
                tracing::warn!(error = ?e, "waiting for acks failed");
                std::thread::sleep(left.min(Duration::from_millis(20)));
            }
        }
    }
}

/// Decodes outside the transport (for tools reading raw samples).
pub fn decode(bytes: &[u8]) -> Result<Envelope, DecodeError> {
    Envelope::decode(bytes)
}

/// An absolute-time wake-up the WaitSet can wait on: a `timerfd` on CLOCK_MONOTONIC.
///
/// The WaitSet's own timeout goes through `epoll_wait`, which counts whole milliseconds and
/// rounds up, so above ~16x speed every 60 Hz servo tick (under 1 ms of wall time) would wake
/// late. A timerfd armed at the deadline's absolute monotonic time fires to the microsecond.
#[derive(Debug)]
pub struct DeadlineTimer {
    fd: FileDescriptor,
}

impl FileDescriptorBased for DeadlineTimer {
    fn file_descriptor(&self) -> &FileDescriptor {
        &self.fd
    }
}

impl SynchronousMultiplexing for DeadlineTimer {}

impl DeadlineTimer {
    pub fn new() -> Result<Self, TransportError> {
        // SAFETY: timerfd_create returns a new descriptor we own (or -1).
        let raw = unsafe {
            libc::timerfd_create(
                libc::CLOCK_MONOTONIC,
                libc::TFD_NONBLOCK | libc::TFD_CLOEXEC,
            )
        };
        let fd = FileDescriptor::new(raw).ok_or_else(|| {
            ipc_err(
                "timerfd_create",
                "deadline timer",
                std::io::Error::last_os_error(),
            )
        })?;
        Ok(DeadlineTimer { fd })
    }

    /// Fires once at CLOCK_MONOTONIC `mono_ns` (at once if that is past).
    pub fn arm_at(&self, mono_ns: u64) {
        let spec = libc::itimerspec {
            it_interval: libc::timespec {
                tv_sec: 0,
                tv_nsec: 0,
            },
            // A zero it_value would disarm: the earliest representable instant fires at once.
            it_value: libc::timespec {
                tv_sec: (mono_ns / 1_000_000_000) as libc::time_t,
                tv_nsec: (mono_ns % 1_000_000_000).max(1) as libc::c_long,
            },
        };
        // SAFETY: a valid timerfd and a fully initialised itimerspec.
        unsafe {
            libc::timerfd_settime(
                self.raw(),
                libc::TFD_TIMER_ABSTIME,
                &spec,
                std::ptr::null_mut(),
            );
        }
    }

    /// Disarms the timer: nothing is due (an unplugged module, a wire with nothing in flight).
    pub fn disarm(&self) {
        let zero = libc::timespec {
            tv_sec: 0,
            tv_nsec: 0,
        };
        let spec = libc::itimerspec {
            it_interval: zero,
            it_value: zero,
        };
        // SAFETY: a valid timerfd and a fully initialised itimerspec (all zero disarms it).
        unsafe {
            libc::timerfd_settime(self.raw(), 0, &spec, std::ptr::null_mut());
        }
    }

    /// Consumes an expiry so the descriptor stops being readable.
    pub fn clear(&self) {
        let mut buf = [0u8; 8];
        // SAFETY: reading 8 bytes into our buffer from a non-blocking timerfd.
        unsafe {
            libc::read(self.raw(), buf.as_mut_ptr().cast(), buf.len());
        }
    }

    fn raw(&self) -> i32 {
        // SAFETY: the descriptor stays owned by self.fd; we only borrow its number.
        unsafe { self.fd.native_handle() }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use bus::{AckOutcome, Refusal};

    /// A prefix of this test's own (nothing of another run or test is visible), whose files
    /// in `/dev/shm` are removed when the guard drops, also when the test fails. Declared
    /// first in a test, so it drops after the nodes.
    struct Prefix(String);

    impl Drop for Prefix {
        fn drop(&mut self) {
            for e in std::fs::read_dir("/dev/shm")
                .into_iter()
                .flatten()
                .flatten()
            {
                if e.file_name().to_string_lossy().starts_with(&self.0) {
                    let _ = std::fs::remove_file(e.path());
                }
            }
        }
    }

    fn prefix(test: &str) -> Prefix {
        Prefix(format!("ckbot_t_{test}_{}_", std::process::id()))
    }

    /// The event loop never reads a fired timer: it relies on setting it again (arming or
    /// disarming) to reset the expiry count, so the descriptor stops being readable.
    #[test]
    fn setting_a_fired_timer_again_makes_it_unreadable_without_a_read() {
        // Whether the descriptor becomes readable within `wait_ms` (blocking in poll, no sleep).
        let readable_within = |t: &DeadlineTimer, wait_ms: i32| {
            let mut p = libc::pollfd {
                fd: t.raw(),
                events: libc::POLLIN,
                revents: 0,
            };
            // SAFETY: one valid pollfd.
            unsafe { libc::poll(&mut p, 1, wait_ms) == 1 }
        };
        let readable = |t: &DeadlineTimer| readable_within(t, 0);
        let timer = DeadlineTimer::new().unwrap();
        let fire = |t: &DeadlineTimer| {
            t.arm_at(crate::clock::monotonic_ns() + 1_000_000);
            assert!(readable_within(t, 5_000), "the timer fired within 5 s");
        };
        fire(&timer);
        timer.arm_at(crate::clock::monotonic_ns() + 60_000_000_000);
        assert!(!readable(&timer), "re-armed: not readable");
        fire(&timer);
        timer.disarm();
        assert!(!readable(&timer), "disarmed: not readable");
        fire(&timer);
        timer.clear();
        assert!(!readable(&timer), "read: not readable");
    }

    /// iceoryx2 0.10's listener can be left "notified" with an empty socket (a notifier that
    /// notified while the listener emptied its socket); every later notifier then skips its
    /// datagram and the listener never fires again. This puts a listener in that state (the
    /// race's outcome, made by reading the datagram off the socket before the listener does)
    /// and holds the kernel and iceoryx2 to it, then shows that the receiver's next drain at
    /// a wake-up of its process for anything else finds the samples, counts them and ends the
    /// deafness.
    #[test]
    fn a_wake_up_lost_by_iceoryx2_is_found_at_the_next_wake_up_and_ends_the_deafness() {
        let guard = prefix("lost");
        let node = create_node(&guard.0, "wire").unwrap();
        let inbox = Receiver::open(&node, &can_tx(0), Shape::ManyToOne).unwrap();
        let mut tx = Sender::open(&node, &can_tx(0), Shape::ManyToOne, Origin::node(0x12)).unwrap();
        let fd = unsafe { inbox.listener().file_descriptor().native_handle() };
        let readable = || {
            let mut p = libc::pollfd {
                fd,
                events: libc::POLLIN,
                revents: 0,
            };
            // SAFETY: one valid pollfd, no wait.
            unsafe { libc::poll(&mut p, 1, 0) == 1 }
        };
        let frame = |n: u8| Body::Can(bus::CanFrame::new(0x700 + n as u16, &[n]).unwrap());
        let mut taken = Vec::new();

        tx.publish(1, frame(1)).unwrap();
        tx.notify().unwrap();
        assert!(readable(), "a notification makes the listener readable");
        inbox.set_woken(true);
        inbox.drain(|env| taken.push(env));
        assert_eq!(taken.len(), 1);
        assert!(!readable(), "drained: quiet");

        // The race's outcome: notified, and the datagram gone from the socket.
        tx.publish(2, frame(2)).unwrap();
        tx.notify().unwrap();
        let mut byte = [0u8; 16];
        // SAFETY: reads into a local buffer of its length.
        let got =
            unsafe { libc::recv(fd, byte.as_mut_ptr().cast(), byte.len(), libc::MSG_DONTWAIT) };
        assert!(got > 0, "the notification's datagram was on the socket");
        tx.publish(3, frame(3)).unwrap();
        tx.notify().unwrap();
        assert!(
            !readable(),
            "iceoryx2 skips the datagram of a listener it thinks notified: deaf"
        );

        // The process wakes for something else (its timer): this channel did not fire.
        inbox.set_woken(false);
        inbox.drain(|env| taken.push(env));
        assert_eq!(taken.len(), 3, "the two waiting samples were read");
        assert_eq!(inbox.counters().unnotified, 1);
        assert_eq!(inbox.counters().dropped, 0);

        // And the listener fires again.
        tx.publish(4, frame(4)).unwrap();
        tx.notify().unwrap();
        assert!(readable(), "the drain's try_wait reset the listener");
        inbox.set_woken(false);
        assert_eq!(inbox.drain(|_| {}), 1, "a quiet drain reads what waits");
        inbox.set_woken(false);
        assert_eq!(inbox.drain(|_| {}), 0, "and nothing when nothing waits");
        assert_eq!(inbox.counters().unnotified, 2);
    }

    #[test]
    fn a_control_sample_is_acknowledged_to_its_sender_by_origin_and_sequence() {
        let guard = prefix("ack");
        let prefix = guard.0.as_str();
        let tool = Origin::Tool(7);
        let tool_node = create_node(prefix, "tool").unwrap();
        // Subscribed before anything is sent, as the tools do.
        let mut acks = AckReceiver::open(&tool_node).unwrap();
        let mut ctl = Sender::open(&tool_node, &world_ctl(), Shape::ManyToOne, tool).unwrap();

        let world_node = create_node(prefix, "world").unwrap();
        let inbox = Receiver::open(&world_node, &world_ctl(), Shape::ManyToOne).unwrap();
        let mut acker = Acker::new(world_node, Origin::World);

        let first = ctl.publish(1, Body::BoardCommand { byte: 0x11 }).unwrap();
        let second = ctl.publish(2, Body::Jammer { byte: None }).unwrap();
        ctl.notify().unwrap();
        assert_eq!(second, first + 1);
        let mut taken = Vec::new();
        inbox.drain(|env| taken.push(env));
        assert_eq!(taken.len(), 2);
        assert_eq!(acker.sent(), 0, "no ack port before the first ack");
        acker.ack(&taken[1], AckOutcome::Refused(Refusal::NotForMe));
        acker.ack(&taken[0], AckOutcome::Done);
        acker.flush(3);
        assert_eq!(acker.sent(), 2);

        let soon = Instant::now() + Duration::from_secs(5);
        assert_eq!(
            acks.wait_for(Origin::World, tool, first, soon),
            Some(AckOutcome::Done)
        );
        // The other ack arrived in the same batch and was kept for this call.
        assert_eq!(
            acks.wait_for(Origin::World, tool, second, soon),
            Some(AckOutcome::Refused(Refusal::NotForMe))
        );
        // Another process's ack of the same number, or an ack to another sender, is not it.
        let started = Instant::now();
        let brief = started + Duration::from_millis(100);
        assert_eq!(acks.wait_for(Origin::node(1), tool, first, brief), None);
        assert_eq!(
            acks.wait_for(Origin::World, Origin::Launcher, first, brief),
            None
        );
        assert!(
            started.elapsed() >= Duration::from_millis(100),
            "waited to the deadline"
        );
    }

    #[test]
    fn a_waiter_blocks_until_an_ack_sent_later_arrives() {
        let guard = prefix("late");
        let node = create_node(&guard.0, "tool").unwrap();
        let mut acks = AckReceiver::open(&node).unwrap();
        // The waiter says when it has read the ack, so the acker's node lives exactly that long.
        let (read_tx, read_rx) = std::sync::mpsc::channel::<()>();
        let sender = std::thread::spawn({
            let prefix = guard.0.clone();
            move || {
                let node = create_node(&prefix, "module").unwrap();
                let mut acker = Acker::new(node, Origin::node(0x12));
                // "Later": the waiter is blocked by then (it is the point of the test).
                std::thread::sleep(Duration::from_millis(150));
                let env = Envelope {
                    origin: Origin::Launcher,
                    seq: 9,
                    sim_us: 0,
                    body: Body::Fault(bus::FaultCmd::Heal),
                };
                acker.ack(&env, AckOutcome::Done);
                acker.flush(0);
                // Kept alive until the waiter has read it (or gave up: the sender is gone).
                let _ = read_rx.recv_timeout(Duration::from_secs(10));
            }
        });
        let started = Instant::now();
        let got = acks.wait_for(
            Origin::node(0x12),
            Origin::Launcher,
            9,
            started + Duration::from_secs(5),
        );
        let _ = read_tx.send(());
        assert_eq!(got, Some(AckOutcome::Done));
        assert!(
            started.elapsed() < Duration::from_secs(2),
            "woken, not timed out"
        );
        sender.join().unwrap();
    }
}
