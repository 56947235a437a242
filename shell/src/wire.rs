//! The wire's process shell: one CAN segment as its own OS process around [`Wire`].
//!
//! Frames come in from `can_tx`, go out in bus order on `can_rx` (addressed to the sender's side
//! while the segment is cut), cut and heal come from `wire_ctl` as [`Control`] commands the state
//! machine reassembles. Every delivery is recorded in candump format; each control sample is
//! acknowledged to its sender on the ack channel (staged, done, or refused).
//!
//! The recording never stops the segment: each batch of deliveries is written as whole lines
//! in one write through a [`LineAppender`], and what a full disk (or any write error) keeps out
//! of the file is counted as unrecorded frames in the stats file, while the frames go on being
//! delivered. The recording starts again by itself when there is room.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use bus::appender::{LineAppender, Outcome, Unit, Unwritten};
use serde::{Deserialize, Serialize};

use bus::acceptance::{AcceptanceFilter, Lanes, Route};
use bus::catalog::{self, class};
use bus::stats::{ClassLoad, LaneStats};
use bus::stats::{CutStats, ProcessStats, RoleStats, WireStats};
use bus::wire::{Control, ControlOutcome, Delivery, Timing, Wire};
use bus::{AckOutcome, Body, NodeId, Origin, Refusal, SimTime, candump};

use crate::clock::SimClock;
use crate::context::Context;
use crate::event_loop::{self, Shell};
use crate::transport::{self, Acker, Receiver, Sender, Shape};

/// Spec of a wire process: one CAN segment.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct WireSpec {
    pub ctx: Context,
    pub segment: u8,
    pub timing: Timing,
    /// The modules of the segment: each gets a personal lane, and until it registers its
    /// acceptance filter the wire hands it everything (so nothing is kept from a module that
    /// just started, or from every module after this wire restarted).
    #[serde(default)]
    pub members: Vec<NodeId>,
}

/// Interface name of a segment in recordings (`can0`, `can1`, ...).
pub fn iface(segment: u8) -> String {
    format!("can{segment}")
}

/// Path of the candump recording of a segment.
pub fn bus_log_path(run_dir: &Path, segment: u8) -> PathBuf {
    run_dir.join("bus").join(format!("{}.log", iface(segment)))
}

/// Frames nobody has to act on at once (heartbeats, position reports) do not wake the segment
/// by themselves: they ride along with the next wake-up, at most a quarter of a heartbeat
/// period of sim time later (membership waits 2.5 periods), but never less than 20 ms or
/// more than 250 ms of wall time. Every wake-up costs every node a context switch; in a big
/// swarm those frames are most of the traffic, and an idle swarm has nothing else.
const LAZY_WAKE_SIM_S: f64 = 0.25;
const LAZY_WAKE_MIN: Duration = Duration::from_millis(20);
const LAZY_WAKE_MAX: Duration = Duration::from_millis(250);

/// The wall-time deferral of lazy frames at `speed`.
fn lazy_wake(speed: f64) -> Duration {
    Duration::from_secs_f64(LAZY_WAKE_SIM_S / speed.max(1e-3)).clamp(LAZY_WAKE_MIN, LAZY_WAKE_MAX)
}

/// What the wire sleeps on: frames from the nodes, commands from the launcher and tools.
pub struct WireInputs {
    inbox: Receiver,
    ctl: Receiver,
}

struct WireShell {
    segment: u8,
    timing: Timing,
    wire: Wire,
    fanout: Sender,
    /// The monitors' lane: every frame that is not on the shared fan-out.
    monitors: Sender,
    /// Each member's personal lane.
    personal: std::collections::BTreeMap<NodeId, Sender>,
    /// The members whose lane got samples this step, to notify once each (not a walk over
    /// every member's lane at every wake-up).
    personal_pending: Vec<NodeId>,
    lanes: Lanes,
    lane_stats: LaneStats,
    monitors_pending: bool,
    acker: Acker,
    record: LineAppender,
    /// The batch's candump lines, built whole before the one write (kept for its capacity).
    lines: String,
    iface: String,
    deliveries: Vec<Delivery>,
    /// Frames the segment carried. Not the fan-out's sample count: during a cut one frame goes
    /// out as one sample per window of node ids on the sender's side.
    frames_delivered: u64,
    unexpected: u64,
    control_received: u64,
    last_notify: Instant,
    lazy_pending: bool,
    lazy_wake: Duration,
}

impl WireShell {
    /// Takes a receiver's acceptance filter: only a member of the segment registers (it has
    /// a personal lane); anything else is refused and counted.
    fn register(
        &mut self,
        from: &Origin,
        filter: &[u8; bus::acceptance::FILTER_BYTES],
    ) -> AckOutcome {
        let Origin::Node(addr) = *from else {
            self.lane_stats.refused += 1;
            return AckOutcome::Refused(Refusal::NotForMe);
        };
        if addr.segment != self.segment {
            self.lane_stats.refused += 1;
            return AckOutcome::Refused(Refusal::NotForMe);
        }
        let n = addr.node;
        if !self.personal.contains_key(&n) {
            self.lane_stats.refused += 1;
            return AckOutcome::Refused(Refusal::OutOfRange);
        }
        match AcceptanceFilter::from_bytes(filter) {
            Ok(f) => {
                if self.lanes.register(n, f) {
                    tracing::debug!(node = n, "acceptance filter registered");
                }
                self.lane_stats.registrations += 1;
                self.lane_stats.registered = self.lanes.registered() as u64;
                AckOutcome::Done
            }
            Err(e) => {
                tracing::warn!(node = n, error = %e, "acceptance filter refused");
                self.lane_stats.refused += 1;
                AckOutcome::Refused(Refusal::OutOfRange)
            }
        }
    }
}

impl Shell for WireShell {
    type Inputs = WireInputs;

    fn receivers(inputs: &WireInputs) -> Vec<&Receiver> {
        vec![&inputs.inbox, &inputs.ctl]
    }

    fn next_deadline(&self) -> Option<SimTime> {
        self.wire.next_deadline()
    }

    fn wall_wake(&self) -> Option<Duration> {
        self.lazy_pending
            .then(|| self.lazy_wake.saturating_sub(self.last_notify.elapsed()))
    }

    fn step(
        &mut self,
        now: SimTime,
        clock: &SimClock,
        inputs: &WireInputs,
    ) -> anyhow::Result<bool> {
        let _step = tracing::debug_span!("step").entered();
        // The run's clock arrives at the power-on barrier, after the shell was made.
        self.lazy_wake = lazy_wake(clock.speed);
        let controls_before = self.control_received;
        inputs.ctl.drain(|env| {
            if let Body::Accept { filter } = env.body {
                let outcome = self.register(&env.origin, &filter);
                self.acker.ack(&env, outcome);
                return;
            }
            let Some(control) = Control::from_body(&env.body) else {
                self.unexpected += 1;
                self.acker
                    .ack(&env, AckOutcome::Refused(Refusal::NotForMe));
                return;
            };
            let outcome = match self.wire.control(control) {
                ControlOutcome::Rejected => {
                    self.unexpected += 1;
                    self.acker
                        .ack(&env, AckOutcome::Refused(Refusal::OutOfRange));
                    return;
                }
                ControlOutcome::Cut(cut) => {
                    tracing::warn!(sim_s = now.as_secs_f64(), a = ?cut.a, b = ?cut.b, from = ?env.origin, "fault injected: cut");
                    AckOutcome::Done
                }
                ControlOutcome::Healed { was_cut } => {
                    if was_cut {
                        tracing::warn!(sim_s = now.as_secs_f64(), from = ?env.origin, "heal: cut undone");
                    }
                    AckOutcome::Done
                }
                ControlOutcome::Staged => AckOutcome::Staged,
            };
            self.acker.ack(&env, outcome);
            self.control_received += 1;
        });
        self.acker.flush(now.micros());
        inputs.inbox.drain(|env| match env.body {
            Body::Can(frame) => self.wire.submit(now, env.origin, frame),
            _ => self.unexpected += 1,
        });
        self.wire.poll(clock.now(), &mut self.deliveries);
        let mut urgent = false;
        let sent_before = self.fanout.sent;
        for d in &self.deliveries {
            let class = catalog::class_of(d.frame.id());
            let lazy = class == class::HEARTBEAT || class == class::SENSOR;
            let load = &mut self.lane_stats.by_class[usize::from(class >> 8)];
            load.frames += 1;
            match self.wire.audience(d.from) {
                // The segment is whole: acceptance filters choose the lanes.
                None => match self.lanes.route(&d.frame) {
                    Route::Shared => {
                        load.shared += 1;
                        urgent |= !lazy;
                        self.fanout.publish(
                            d.at.micros(),
                            Body::CanDelivered {
                                from: d.from,
                                frame: d.frame,
                            },
                        )?;
                    }
                    route => {
                        let takers = match route {
                            Route::Some(takers) => takers,
                            _ => Vec::new(),
                        };
                        let body = Body::CanDelivered {
                            from: d.from,
                            frame: d.frame,
                        };
                        load.personal += takers.len() as u64;
                        load.saved += (self.personal.len() - takers.len()) as u64;
                        if takers.is_empty() {
                            load.monitors_only += 1;
                        }
                        for n in takers {
                            if let Some(lane) = self.personal.get_mut(&n) {
                                lane.publish(d.at.micros(), body)?;
                                if !self.personal_pending.contains(&n) {
                                    self.personal_pending.push(n);
                                }
                            }
                        }
                        self.monitors.publish(d.at.micros(), body)?;
                        self.monitors_pending = true;
                        urgent |= !lazy;
                    }
                },
                // Cut: the one fan-out carries it addressed to the sender's side only, one
                // sample per window of node ids that has a listener there (each module's own
                // filter still applies when it reads them).
                Some(to) => {
                    load.shared += 1;
                    urgent |= !lazy;
                    for (window, mask) in to.0.iter().enumerate().filter(|(_, m)| **m != 0) {
                        self.fanout.publish(
                            d.at.micros(),
                            Body::CanDeliveredTo {
                                from: d.from,
                                frame: d.frame,
                                window: window as u8,
                                mask: *mask,
                            },
                        )?;
                    }
                }
            }
        }
        if self.fanout.sent > sent_before {
            self.lazy_pending = true;
        }
        // Personal lanes wake one module each: at once, they carry what only it takes.
        for n in self.personal_pending.drain(..) {
            if let Some(lane) = self.personal.get(&n) {
                lane.notify().ok();
            }
        }
        if std::mem::take(&mut self.monitors_pending) {
            self.monitors.notify().ok();
        }
        // Wake the nodes first; the recording is written after, off the latency path.
        if self.lazy_pending && (urgent || self.last_notify.elapsed() >= self.lazy_wake) {
            self.fanout.notify().ok();
            self.last_notify = Instant::now();
            self.lazy_pending = false;
        }
        if !self.deliveries.is_empty() {
            self.lines.clear();
            let count = self.deliveries.len() as u64;
            self.frames_delivered += count;
            for d in self.deliveries.drain(..) {
                candump::write_line(
                    &mut self.lines,
                    clock.unix_us_at(d.at),
                    &self.iface,
                    &d.frame,
                );
            }
            // Written every batch: a SIGKILLed wire loses no recorded frame.
            match self.record.append(self.lines.as_bytes(), count) {
                Outcome::Written | Outcome::Lost { started: false } => {}
                Outcome::Lost { started: true } => {
                    tracing::warn!(sim_s = now.as_secs_f64(), path = %self.record.path().display(),
                        error = self.record.failing().unwrap_or_default(),
                        "bus recording stopped: frames are delivered and counted, not recorded, until there is room again");
                }
                Outcome::Resumed { lost, error } => {
                    tracing::warn!(sim_s = now.as_secs_f64(), path = %self.record.path().display(), lost, error = %error,
                        "bus recording resumed; frames in between were not recorded");
                }
            }
        }
        // A cut in force (or undone) is in the stats at once for the views.
        Ok(self.control_received != controls_before)
    }

    fn fill_stats(&self, stats: &mut ProcessStats, now: SimTime, inputs: &WireInputs) {
        let rx = inputs.inbox.counters();
        stats.frames_tx = self.frames_delivered;
        stats.frames_rx = rx.received;
        stats.decode_errors = rx.decode_errors;
        stats.rx_dropped = rx.dropped;
        stats.rx_unnotified = rx.unnotified + inputs.ctl.counters().unnotified;
        stats.sim_s = now.as_secs_f64();
        stats.role = Some(RoleStats::Wire(WireStats {
            wire: self.wire.counters.clone(),
            unexpected_bodies: self.unexpected,
            control_received: self.control_received,
            cut: self.wire.cut().map(|c| CutStats {
                a: c.a.clone(),
                b: c.b.clone(),
            }),
            lanes: self.lane_stats.clone(),
        }));
    }

    fn started(&self) {
        tracing::info!(segment = self.segment, timing = ?self.timing, "wire up");
    }

    fn finish(&mut self) -> anyhow::Result<()> {
        tracing::info!(
            frames = self.wire.counters.frames,
            unrecorded = self.record.lost(),
            "wire down"
        );
        Ok(())
    }

    fn unwritten(&self) -> Vec<Unwritten> {
        self.record.unwritten().into_iter().collect()
    }
}

/// Runs a wire until SIGTERM/SIGINT.
pub fn run(mut spec: WireSpec) -> anyhow::Result<()> {
    let ctx = &spec.ctx;
    let node = ctx.create_node()?;
    let inputs = WireInputs {
        inbox: Receiver::open(&node, &transport::can_tx(spec.segment), Shape::ManyToOne)?,
        ctl: Receiver::open(&node, &transport::wire_ctl(spec.segment), Shape::ManyToOne)?,
    };
    // Every lane the wire delivers on: the shared fan-out, the monitors', one per member.
    let lane = |name: String, shape| Sender::open(&node, &name, shape, Origin::Wire(spec.segment));
    let fanout = lane(transport::can_rx(spec.segment), Shape::OneToMany)?;
    // Never fails: a recording that cannot be opened (a full disk) is counted, not fatal, or
    // the wire would die again at every restart and take the segment with it.
    let record = LineAppender::open(bus_log_path(&ctx.run_dir, spec.segment), Unit::Frames);
    if let Some(e) = record.failing() {
        tracing::warn!(path = %record.path().display(), error = %e, "bus recording cannot be opened yet; retried every second");
    }
    let monitors = lane(transport::can_monitor(spec.segment), Shape::OneToMany)?;
    let mut personal = std::collections::BTreeMap::new();
    for &n in &spec.members {
        let own = lane(transport::can_rx_node(spec.segment, n), Shape::OneToOne)?;
        personal.insert(n, own);
    }
    let shell = WireShell {
        segment: spec.segment,
        timing: spec.timing,
        wire: Wire::new(spec.timing),
        fanout,
        monitors,
        lanes: Lanes::with_members(spec.members.iter().copied()),
        personal,
        personal_pending: Vec::new(),
        lane_stats: LaneStats {
            by_class: (0..8u16)
                .map(|c| ClassLoad {
                    class: c << 8,
                    ..ClassLoad::default()
                })
                .collect(),
            ..LaneStats::default()
        },
        monitors_pending: false,
        acker: Acker::new(node, Origin::Wire(spec.segment)),
        record,
        lines: String::new(),
        iface: iface(spec.segment),
        deliveries: Vec::new(),
        frames_delivered: 0,
        unexpected: 0,
        control_received: 0,
        last_notify: Instant::now(),
        lazy_pending: false,
        lazy_wake: LAZY_WAKE_MIN,
    };
    event_loop::run(&mut spec.ctx, inputs, shell)
}
