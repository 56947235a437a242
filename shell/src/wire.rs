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

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use bus::appender::{LineAppender, Outcome, Unit, Unwritten};
use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::ipc;
use serde::{Deserialize, Serialize};

use bus::catalog::{self, class};
use bus::stats::{CutStats, ProcessStats, RoleStats, WireStats};
use bus::wire::{Control, ControlOutcome, Delivery, Timing, Wire};
use bus::{AckOutcome, Body, Origin, Refusal, SimTime, candump};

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
/// by themselves: they ride along with the next wake-up, at most this much later. Every wake-up
/// costs every node a context switch; in a big swarm those frames are most of the traffic.
const LAZY_WAKE: Duration = Duration::from_millis(20);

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
}

impl Shell for WireShell {
    type Inputs = WireInputs;

    fn listeners(inputs: &WireInputs) -> Vec<&Listener<ipc::Service>> {
        vec![inputs.inbox.listener(), inputs.ctl.listener()]
    }

    fn next_deadline(&self) -> Option<SimTime> {
        self.wire.next_deadline()
    }

    fn wall_wake(&self) -> Option<Duration> {
        self.lazy_pending
            .then(|| LAZY_WAKE.saturating_sub(self.last_notify.elapsed()))
    }

    fn step(
        &mut self,
        now: SimTime,
        clock: &SimClock,
        inputs: &WireInputs,
    ) -> anyhow::Result<bool> {
        let _step = tracing::debug_span!("step").entered();
        let controls_before = self.control_received;
        inputs.ctl.drain(|env| {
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
            urgent |= class != class::HEARTBEAT && class != class::SENSOR;
            match self.wire.audience(d.from) {
                None => {
                    self.fanout.publish(
                        d.at.micros(),
                        Body::CanDelivered {
                            from: d.from,
                            frame: d.frame,
                        },
                    )?;
                }
                // Cut: the one fan-out carries it addressed to the sender's side only, one
                // sample per window of node ids that has a listener there.
                Some(to) => {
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
        // Wake the nodes first; the recording is written after, off the latency path.
        if self.lazy_pending && (urgent || self.last_notify.elapsed() >= LAZY_WAKE) {
            self.fanout.notify().ok();
            self.last_notify = Instant::now();
            self.lazy_pending = false;
        }
        if !self.deliveries.is_empty() {
            self.lines.clear();
            let count = self.deliveries.len() as u64;
            self.frames_delivered += count;
            for d in self.deliveries.drain(..) {
                let line = candump::format_line(clock.unix_us_at(d.at), &self.iface, &d.frame);
                let _ = writeln!(self.lines, "{line}");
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
        stats.sim_s = now.as_secs_f64();
        stats.role = Some(RoleStats::Wire(WireStats {
            wire: self.wire.counters.clone(),
            unexpected_bodies: self.unexpected,
            control_received: self.control_received,
            cut: self.wire.cut().map(|c| CutStats {
                a: c.a.clone(),
                b: c.b.clone(),
            }),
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
    let node = transport::create_node(&ctx.prefix, &ctx.name)?;
    let inputs = WireInputs {
        inbox: Receiver::open(&node, &transport::can_tx(spec.segment), Shape::ManyToOne)?,
        ctl: Receiver::open(&node, &transport::wire_ctl(spec.segment), Shape::ManyToOne)?,
    };
    let fanout = Sender::open(
        &node,
        &transport::can_rx(spec.segment),
        Shape::OneToMany,
        Origin::Wire(spec.segment),
    )?;
    // Never fails: a recording that cannot be opened (a full disk) is counted, not fatal, or
    // the wire would die again at every restart and take the segment with it.
    let record = LineAppender::open(bus_log_path(&ctx.run_dir, spec.segment), Unit::Frames);
    if let Some(e) = record.failing() {
        tracing::warn!(path = %record.path().display(), error = %e, "bus recording cannot be opened yet; retried every second");
    }
    let shell = WireShell {
        segment: spec.segment,
        timing: spec.timing,
        wire: Wire::new(spec.timing),
        fanout,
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
    };
    event_loop::run(&mut spec.ctx, inputs, shell)
}
