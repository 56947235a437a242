//! A host's bridge (`ckbot bridge <spec>`, built with `--features hosts`): iceoryx2's own link
//! tunnel over Zenoh, carrying the run's channels between this host's iceoryx2 instance and
//! the other hosts'.
//!
//! What it does beside embedding the link:
//! * **Sizing.** A link creates a service it finds only on the other side with iceoryx2's
//!   defaults, and a run process would then fail to open it with the run's sizing (288
//!   publishers on a segment's tx). So the bridge first opens every channel of the run
//!   that crosses hosts ([`super::host_channels`]) with the run's sizing, on a node of its own that
//!   is not the link's: every service then exists on every host and the link exports it.
//! * **Wake-ups, never a spin.** The loop sleeps in the shared event loop's WaitSet on the
//!   event service of every held channel (a local process notified) and on a local event a
//!   helper thread fires when the link's own wake listener (Zenoh brought something; it is a
//!   thread-safe local service that cannot join an IPC WaitSet) returns. Discovery of new or
//!   gone services runs four times a second.
//! * **Counting and partition** at the carrier ([`Counted`]): every frame that crosses is
//!   counted each way; while partitioned (`ckbot chaos partition:<host>`) the robot's traffic
//!   (CAN, IR, cameras) is neither sent nor taken (taken frames are dropped, so nothing stale
//!   arrives after the heal), while control and acknowledgements still cross.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use anyhow::Context as _;
use iceoryx2::prelude::*;
use iceoryx2_bb_elementary::generation::Generation;
use iceoryx2_integrations_zenoh_link_carrier::ZenohCarrier;
use iceoryx2_link::Link;
use iceoryx2_link_backend::service_description::ServiceDescriptor;
use iceoryx2_link_backend::{Reactive, WakeHandle};
use iceoryx2_link_carrier::{Announcement, Carrier, Channel, Frame, Offer};
use iceoryx2_link_tunnel::Tunnel;
use zenoh::Wait as _;

use bus::SimTime;
use bus::envelope::{AckOutcome, Body, Origin, Refusal};
use bus::stats::{BridgeStats, ProcessStats, RoleStats};
use shell::clock::SimClock;
use shell::transport::{self, Acker, HeldChannel, Receiver, Shape};

use super::BridgeSpec;

/// How often the link looks for services that appeared or went on either side: often while
/// the run starts (every process opens its ports then), seldom after (every channel is held
/// from the start, so later only a restarted process's ports change who holds what). A look
/// parses every service's static config (TOML): at 250 ms all run long it was a third of the
/// bridge's CPU (perf, quadruped16 on 2 hosts).
const DISCOVER_EARLY: Duration = Duration::from_millis(250);
const DISCOVER_LATER: Duration = Duration::from_secs(2);
/// How long "while the run starts" is.
const EARLY_FOR: Duration = Duration::from_secs(10);

/// What the carrier's wrappers and the loop share (one thread, but the carrier's channels
/// live inside the link, so they reach it through an `Arc`).
#[derive(Default)]
struct Shared {
    partitioned: AtomicBool,
    frames_out: AtomicU64,
    frames_in: AtomicU64,
    events_out: AtomicU64,
    events_in: AtomicU64,
    send_errors: AtomicU64,
    partitioned_out: AtomicU64,
    partitioned_in: AtomicU64,
    channels_open: AtomicU64,
    /// Channels a sample from another host was taken on since the loop last looked (their
    /// names), so the loop can wake their receivers after the link published the samples.
    touched: std::sync::Mutex<std::collections::BTreeSet<String>>,
}

fn bump(c: &AtomicU64) {
    c.fetch_add(1, Ordering::Relaxed);
}

/// The Zenoh carrier, counted and partitionable.
struct Counted {
    inner: ZenohCarrier,
    shared: Arc<Shared>,
}

/// One crossing channel of [`Counted`].
struct CountedChannel<C> {
    inner: C,
    /// The robot's traffic (stops in a partition) or the control plane (never stops).
    robot: bool,
    /// An event service's channel (notifications), else samples.
    event: bool,
    /// The channel's name.
    name: String,
    shared: Arc<Shared>,
}

impl<C: Channel> Channel for CountedChannel<C> {
    type Error = C::Error;

    fn send(&mut self, frame: Frame<'_>) -> Result<(), Self::Error> {
        let s = &self.shared;
        if self.robot && s.partitioned.load(Ordering::Relaxed) {
            bump(&s.partitioned_out);
            return Ok(());
        }
        match self.inner.send(frame) {
            Ok(()) => {
                bump(&s.frames_out);
                if self.event {
                    bump(&s.events_out);
                }
                Ok(())
            }
            Err(e) => {
                bump(&s.send_errors);
                Err(e)
            }
        }
    }

    fn receive<R>(&mut self, on_frame: impl FnOnce(&[u8]) -> R) -> Result<Option<R>, Self::Error> {
        let s = &self.shared;
        if self.robot && s.partitioned.load(Ordering::Relaxed) {
            // Taken and dropped: a frame held back would arrive stale after the heal.
            while self.inner.receive(|_| ())?.is_some() {
                bump(&s.partitioned_in);
            }
            return Ok(None);
        }
        let got = self.inner.receive(on_frame)?;
        if got.is_some() {
            bump(&s.frames_in);
            if self.event {
                bump(&s.events_in);
            } else if let Ok(mut t) = s.touched.lock()
                && !t.contains(&self.name)
            {
                t.insert(self.name.clone());
            }
        }
        Ok(got)
    }
}

impl Carrier for Counted {
    type AnnouncementError = <ZenohCarrier as Carrier>::AnnouncementError;
    type ListError = <ZenohCarrier as Carrier>::ListError;
    type ChannelError = <ZenohCarrier as Carrier>::ChannelError;
    type Channel = CountedChannel<<ZenohCarrier as Carrier>::Channel>;

    fn announce(&mut self, announcement: Announcement) -> Result<(), Self::AnnouncementError> {
        self.inner.announce(announcement)
    }

    fn generation(&self) -> Generation {
        self.inner.generation()
    }

    fn offers(&self, callback: &mut dyn FnMut(Offer)) -> Result<(), Self::ListError> {
        self.inner.offers(callback)
    }

    fn open_channel(
        &mut self,
        descriptor: &ServiceDescriptor,
    ) -> Result<Self::Channel, Self::ChannelError> {
        let name = descriptor.name.as_str().to_string();
        let inner = self.inner.open_channel(descriptor)?;
        bump(&self.shared.channels_open);
        Ok(CountedChannel {
            inner,
            robot: transport::is_robot_traffic(&name),
            event: name.ends_with(".ev"),
            name,
            shared: self.shared.clone(),
        })
    }
}

impl Reactive for Counted {
    fn attach(&mut self, wake: WakeHandle) {
        self.inner.attach(wake)
    }
}

type BridgeLink = Link<ipc::Service, Tunnel<Counted>>;

/// The Zenoh session of one host's bridge: a peer in the run's namespace, listening on its
/// own endpoint and connecting to the earlier hosts', no scouting (nothing but the run's own
/// bridges is ever reached; on loopback nothing leaves the machine).
fn zenoh_config(spec: &BridgeSpec) -> anyhow::Result<zenoh::Config> {
    let mut c = zenoh::Config::default();
    let mut set = |key: &str, value: String| {
        c.insert_json5(key, &value)
            .map_err(|e| anyhow::anyhow!("zenoh config {key} = {value}: {e}"))
    };
    set("mode", serde_json::to_string("peer")?)?;
    set("namespace", serde_json::to_string(&spec.namespace)?)?;
    set("listen/endpoints", serde_json::to_string(&[&spec.listen])?)?;
    set("connect/endpoints", serde_json::to_string(&spec.connect)?)?;
    set("connect/timeout_ms", "10000".into())?;
    set("connect/exit_on_failure", "false".into())?;
    set(
        "connect/retry",
        r#"{ period_init_ms: 50, period_max_ms: 1000, period_increase_factor: 2 }"#.into(),
    )?;
    set("scouting/multicast/enabled", "false".into())?;
    set("scouting/gossip/enabled", "false".into())?;
    Ok(c)
}

/// The bridge's inputs: its control channel and every held channel of the host.
pub struct BridgeInputs {
    ctl: Receiver,
    held: Vec<HeldChannel>,
    /// Fired by the helper thread when the link has remote work.
    remote: HeldChannel,
}

struct BridgeShell {
    host: u8,
    link: BridgeLink,
    shared: Arc<Shared>,
    acker: Acker,
    next_discovery: Instant,
    up_since: Instant,
    /// Held channels whose listener fired in the last wait (consumed in the step).
    fired: Vec<bool>,
    stats: BridgeStats,
    /// Held channels by name.
    index: std::collections::BTreeMap<String, usize>,
    peers_seen: std::collections::BTreeSet<String>,
    session: zenoh::Session,
}

impl BridgeShell {
    fn discover(&mut self) {
        self.stats.discoveries += 1;
        if let Err(e) = self.link.discover() {
            self.stats.discovery_errors += 1;
            tracing::warn!(error = %e, "link discovery failed");
        }
        let peers: std::collections::BTreeSet<String> = self
            .session
            .info()
            .peers_zid()
            .wait()
            .map(|z| z.to_string())
            .collect();
        for p in peers.difference(&self.peers_seen) {
            self.stats.peer_connects += 1;
            tracing::info!(peer = %p, "bridge session with a peer up");
        }
        for p in self.peers_seen.difference(&peers) {
            tracing::warn!(peer = %p, "bridge session with a peer gone");
        }
        self.stats.peers = peers.len() as u64;
        self.peers_seen = peers;
    }
}

impl shell::Shell for BridgeShell {
    type Inputs = BridgeInputs;

    fn receivers(inputs: &BridgeInputs) -> Vec<&Receiver> {
        vec![&inputs.ctl]
    }

    fn listeners(inputs: &BridgeInputs) -> Vec<&iceoryx2::port::listener::Listener<ipc::Service>> {
        std::iter::once(&inputs.remote)
            .chain(&inputs.held)
            .map(|h| h.listener())
            .collect()
    }

    fn listeners_fired(&mut self, _inputs: &BridgeInputs, fired: &[bool]) {
        self.fired.clear();
        self.fired.extend_from_slice(fired);
    }

    fn next_deadline(&self) -> Option<SimTime> {
        None
    }

    fn wall_wake(&self) -> Option<Duration> {
        Some(
            self.next_discovery
                .saturating_duration_since(Instant::now()),
        )
    }

    fn step(
        &mut self,
        now: SimTime,
        _clock: &SimClock,
        inputs: &BridgeInputs,
    ) -> anyhow::Result<bool> {
        self.stats.wakeups += 1;
        // Consume the wake-ups that woke us (a listener left readable would wake every wait).
        // A wake-up with none fired (the loop's look at quiet channels, every quarter
        // heartbeat period) consumes all: iceoryx2 0.10 can leave a listener "notified" with
        // an empty socket, and only a consume resets it (see `shell::transport::Receiver::
        // drain`). Until then the link still carries that channel's samples at every other
        // wake-up; the consume ends the delay.
        let quiet_look = !self.fired.iter().any(|f| *f);
        for (h, f) in std::iter::once(&inputs.remote)
            .chain(&inputs.held)
            .zip(&self.fired)
        {
            if *f || quiet_look {
                h.consume();
            }
        }
        let mut changed = false;
        inputs.ctl.drain(|env| {
            let outcome = match env.body {
                Body::Partition { on } => {
                    let was = self.shared.partitioned.swap(on, Ordering::Relaxed);
                    if on && !was {
                        self.stats.partitions += 1;
                        tracing::warn!(sim_s = now.as_secs_f64(), host = self.host, from = ?env.origin, "fault injected: partition (robot traffic stops crossing)");
                    } else if !on && was {
                        tracing::warn!(sim_s = now.as_secs_f64(), host = self.host, from = ?env.origin, "heal: partition undone");
                    }
                    changed = true;
                    AckOutcome::Done
                }
                _ => AckOutcome::Refused(Refusal::NotForMe),
            };
            self.acker.ack(&env, outcome);
        });
        self.acker.flush(now.micros());
        if Instant::now() >= self.next_discovery {
            self.discover();
            let every = if self.up_since.elapsed() < EARLY_FOR {
                DISCOVER_EARLY
            } else {
                DISCOVER_LATER
            };
            self.next_discovery = Instant::now() + every;
        }
        if let Err(e) = self.link.propagate() {
            self.stats.propagate_errors += 1;
            tracing::debug!(error = %e, "link propagation failed on some bridges");
        }
        // The link carries a sample and its notification on two Zenoh channels and publishes
        // each when it is taken; a notification taken before its sample woke the receivers
        // too early, and they would sleep on the sample (measured: a p99 of 100 ms, the bench
        // echo's idle timeout). So every channel that got samples is woken after them.
        let touched = std::mem::take(&mut *self.shared.touched.lock().expect("not poisoned"));
        for name in touched {
            if let Some(i) = self.index.get(&name) {
                inputs.held[*i].notify();
                self.stats.wakes_after_samples += 1;
            }
        }
        Ok(changed)
    }

    fn fill_stats(&self, stats: &mut ProcessStats, now: SimTime, inputs: &BridgeInputs) {
        let s = &self.shared;
        let load = |c: &AtomicU64| c.load(Ordering::Relaxed);
        let mut b = self.stats.clone();
        b.host = self.host;
        b.frames_out = load(&s.frames_out);
        b.frames_in = load(&s.frames_in);
        b.events_out = load(&s.events_out);
        b.events_in = load(&s.events_in);
        b.send_errors = load(&s.send_errors);
        b.partitioned_out = load(&s.partitioned_out);
        b.partitioned_in = load(&s.partitioned_in);
        b.partitioned = s.partitioned.load(Ordering::Relaxed);
        b.channels_open = load(&s.channels_open);
        b.services_held = inputs.held.len() as u64;
        stats.sim_s = now.as_secs_f64();
        stats.frames_tx = b.frames_out;
        stats.frames_rx = b.frames_in;
        stats.role = Some(RoleStats::Bridge(b));
    }

    fn started(&self) {
        tracing::info!(host = self.host, "bridge up");
    }

    fn finish(&mut self) -> anyhow::Result<()> {
        tracing::info!(
            host = self.host,
            frames_out = self.shared.frames_out.load(Ordering::Relaxed),
            frames_in = self.shared.frames_in.load(Ordering::Relaxed),
            "bridge down"
        );
        Ok(())
    }
}

/// The local event the helper thread fires for the loop (not a run channel: the link's
/// filter leaves it out, so it never crosses).
fn remote_wake_name(host: u8) -> String {
    format!("ckbot-local/bridge/{host}/remote")
}

/// Runs a host's bridge until SIGTERM/SIGINT.
pub fn run(mut spec: BridgeSpec) -> anyhow::Result<()> {
    let ctx = spec.ctx.clone();
    let keeper = ctx.create_node()?;
    let channels = spec.channels();
    let carried: std::collections::BTreeSet<String> = channels
        .iter()
        .flat_map(|(n, _)| [n.clone(), format!("{n}.ev")])
        .collect();
    let mut held = Vec::with_capacity(channels.len());
    for (name, shape) in &channels {
        held.push(HeldChannel::open(&keeper, name, *shape)?);
    }
    let ctl = Receiver::open(&keeper, &transport::bridge_ctl(spec.host), Shape::ManyToOne)?;
    let remote_name = remote_wake_name(spec.host);
    let remote = HeldChannel::open(&keeper, &remote_name, Shape::OneToOne)?;

    // The link's own node: the keeper's ports are then "held by others" and exported.
    let link_node =
        transport::create_node_with(&ctx.prefix, &format!("{}-link", ctx.name), ctx.restarted())?;
    let session = zenoh::open(zenoh_config(&spec)?)
        .wait()
        .map_err(|e| anyhow::anyhow!("opening the Zenoh session on {}: {e}", spec.listen))?;
    let shared = Arc::new(Shared::default());
    let carrier = ZenohCarrier::open(session.clone())
        .map_err(|e| anyhow::anyhow!("Zenoh link carrier: {e:?}"))?;
    let config = link_node.config().clone();
    let tunnel = Tunnel::new(
        Counted {
            inner: carrier,
            shared: shared.clone(),
        },
        &config,
    );
    let mut link: BridgeLink =
        Link::new(link_node, tunnel).with_filter(move |name| carried.contains(name.as_str()));
    let wake = link
        .listener()
        .map_err(|e| anyhow::anyhow!("the link's wake listener: {e:?}"))?;
    // The helper: blocks on the link's wake and fires the loop's local event.
    let prefix = ctx.prefix.clone();
    let helper_name = format!("{}-wake", ctx.name);
    std::thread::Builder::new()
        .name("link-wake".into())
        .spawn(move || {
            let Ok(node) = transport::create_node_with(&prefix, &helper_name, false) else {
                tracing::error!("bridge wake helper: no node");
                return;
            };
            let Ok(tx) =
                transport::Sender::open(&node, &remote_name, Shape::OneToOne, Origin::Launcher)
            else {
                tracing::error!("bridge wake helper: no notifier");
                return;
            };
            loop {
                match wake.blocking_wait(|_| {}) {
                    Ok(_) => {
                        let _ = tx.notify();
                    }
                    Err(e) => {
                        tracing::error!(error = ?e, "bridge wake helper: wait failed");
                        return;
                    }
                }
            }
        })
        .context("starting the bridge's wake helper")?;
    let fired = vec![false; held.len() + 1];
    let shell = BridgeShell {
        host: spec.host,
        link,
        shared,
        acker: Acker::new(keeper, Origin::Bridge(spec.host)),
        next_discovery: Instant::now(),
        up_since: Instant::now(),
        fired,
        stats: BridgeStats::default(),
        index: channels
            .iter()
            .enumerate()
            .map(|(i, (n, _))| (n.clone(), i))
            .collect(),
        peers_seen: Default::default(),
        session,
    };
    tracing::info!(host = spec.host, hosts = spec.hosts, listen = %spec.listen, connect = ?spec.connect, channels = channels.len(), "bridge starting");
    shell::event_loop::run(&mut spec.ctx, BridgeInputs { ctl, held, remote }, shell)
}
