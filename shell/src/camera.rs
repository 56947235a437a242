//! The camera's process shell: its cluster's CAN segment in and out, the world's rendered
//! frames in, its LED pattern out to the world, [`Camera`] in between.
//!
//! It sits on the segment like the submodule controller (publishes to the wire, hears the
//! wire's fan-out, takes each delivery once), sleeps on the segment and its own frame channel
//! (`ckbot/camera/<c>/frames`, which the world notifies once per frame), and sends every
//! [`Output::Led`] as `Body::Led` on `ckbot/camera/led`, the channel the world shell listens
//! on. The camera has no deadline of its own once its LED is on: frames drive it.

use serde::{Deserialize, Serialize};

use bus::sae::led;
use bus::stats::{CameraStats, ProcessStats, RoleStats};
use bus::{Body, Origin, SimTime};
/// The camera's configuration, re-exported so the launcher needs no dependency of its own.
pub use camera_actor::CameraConfig;
use camera_actor::{Camera, Event, Input, Output};

use crate::clock::SimClock;
use crate::context::Context;
use crate::event_loop::{self, Shell};
use crate::transport::{self, BusTap, Receiver, Sender, Shape};

/// What the launcher tells a camera process.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct CameraSpec {
    pub ctx: Context,
    /// The cluster whose camera box this is (its `Origin::Camera` tag, its frame channel).
    pub cluster: u8,
    /// The CAN segment of the cluster.
    pub segment: u8,
    /// The state machine's configuration (parameters, the camera's own gain and bias).
    pub config: CameraConfig,
}

/// What the camera sleeps on: its cluster's segment and its frames.
pub struct CameraInputs {
    can: BusTap,
    frames: Receiver,
}

struct CameraShell {
    me: Origin,
    cluster: u8,
    segment: u8,
    camera: Camera,
    can_out: Sender,
    led_out: Sender,
    out: Vec<Output>,
    frames_rx: u64,
    /// Change detection for the stats file: the views show what the camera sees.
    seen_before: Vec<u8>,
    led_before: u8,
}

impl Shell for CameraShell {
    type Inputs = CameraInputs;

    fn receivers(inputs: &CameraInputs) -> Vec<&Receiver> {
        let [shared, rest] = inputs.can.receivers();
        vec![shared, rest, &inputs.frames]
    }

    fn next_deadline(&self) -> Option<SimTime> {
        Some(self.camera.next_deadline()).filter(|t| *t != SimTime::MAX)
    }

    fn step(&mut self, now: SimTime, _: &SimClock, inputs: &CameraInputs) -> anyhow::Result<bool> {
        let (me, camera, out) = (self.me, &mut self.camera, &mut self.out);
        let frames_rx = &mut self.frames_rx;
        // Frames first, in the order the world sent them; then the bus.
        inputs.frames.drain(|env| {
            if let (Origin::World, Body::CameraFrame(f)) = (env.origin, env.body) {
                camera.handle(now, Input::Frame(f.unpack()), out);
            }
        });
        inputs.can.drain(|env| {
            // A cut wire addresses its deliveries to each side; like the controller, the camera
            // takes each frame once.
            if let Some((from, frame)) = env.body.delivered_once()
                && from != me
            {
                *frames_rx += 1;
                camera.handle(now, Input::Can(frame), out);
            }
        });
        camera.handle(now, Input::Timer, out);
        let (mut sent_can, mut sent_led) = (false, false);
        for o in self.out.drain(..) {
            match o {
                Output::Can(frame) => {
                    self.can_out.publish(now.micros(), Body::Can(frame))?;
                    sent_can = true;
                }
                Output::Led(pattern) => {
                    self.led_out.publish(now.micros(), Body::Led { pattern })?;
                    sent_led = true;
                }
                Output::Event(e) => log_event(&e),
            }
        }
        if sent_can {
            self.can_out.notify()?;
        }
        if sent_led {
            self.led_out.notify()?;
        }
        let seen = self.camera.seen();
        let changed = seen != self.seen_before || self.camera.led() != self.led_before;
        self.seen_before = seen;
        self.led_before = self.camera.led();
        Ok(changed)
    }

    fn fill_stats(&self, stats: &mut ProcessStats, now: SimTime, inputs: &CameraInputs) {
        let (can, frames) = (inputs.can.counters(), inputs.frames.counters());
        let c = &self.camera.counters;
        stats.sim_s = now.as_secs_f64();
        stats.node_id = Some(bus::catalog::CAMERA_NODE);
        stats.frames_tx = self.can_out.sent + self.led_out.sent;
        stats.frames_rx = self.frames_rx;
        stats.rx_dropped = can.dropped + frames.dropped;
        stats.rx_unnotified = can.unnotified + frames.unnotified;
        stats.decode_errors = can.decode_errors + frames.decode_errors;
        stats.unknown_messages = c.decode_errors;
        stats.role = Some(RoleStats::Camera(CameraStats {
            cluster: self.cluster,
            led: self.camera.led(),
            seen: self.camera.seen(),
            tracks: self.camera.tracks().len(),
            frames: c.frames,
            frames_skipped: c.frames_skipped,
            blobs: c.blobs,
            sightings: c.sightings,
            close_enough: c.close_enough,
            lost: c.lost,
            attitudes: c.attitudes,
            false_tracks_dropped: c.false_tracks_dropped,
            can_decode_errors: c.decode_errors,
            led_changes: c.led_changes,
        }));
    }

    fn started(&self) {
        tracing::info!(
            cluster = self.cluster,
            segment = self.segment,
            led = self.camera.led(),
            "camera up"
        );
    }

    fn finish(&mut self) -> anyhow::Result<()> {
        tracing::info!(cluster = self.cluster, "camera down");
        Ok(())
    }
}

/// Runs the camera of one cluster until SIGTERM/SIGINT.
pub fn run(mut spec: CameraSpec) -> anyhow::Result<()> {
    let camera = Camera::new(spec.config.clone())?;
    let ctx = spec.ctx.clone();
    let me = Origin::Camera(spec.cluster);
    let node = ctx.create_node()?;
    let inputs = CameraInputs {
        can: BusTap::open(&node, spec.segment)?,
        frames: Receiver::open(
            &node,
            &transport::camera_frames(spec.cluster),
            Shape::OneToOne,
        )?,
    };
    let can_out = Sender::open(
        &node,
        &transport::can_tx(spec.segment),
        Shape::ManyToOne,
        me,
    )?;
    let led_out = Sender::open(&node, &transport::camera_led(), Shape::ManyToOne, me)?;
    let led_before = camera.led();
    let shell = CameraShell {
        me,
        cluster: spec.cluster,
        segment: spec.segment,
        camera,
        can_out,
        led_out,
        out: Vec::new(),
        frames_rx: 0,
        seen_before: Vec::new(),
        led_before,
    };
    event_loop::run(&mut spec.ctx, inputs, shell)
}

/// What `ckbot logs` shows of a camera: clusters coming into view and going, the close-enough
/// moments and LED changes at info (a few a run); every published sighting at debug (one per
/// pattern period).
fn log_event(e: &Event) {
    let name = |p: &u8| {
        led::cluster_of(*p)
            .map(|c| format!("cluster {c} ({p:#010b})"))
            .unwrap_or_else(|| format!("{p:#010b}"))
    };
    match e {
        Event::Acquired { pattern } => tracing::info!(pattern = %name(pattern), "in view"),
        Event::Lost { pattern } => tracing::info!(pattern = %name(pattern), "lost"),
        Event::CloseEnough { pattern } => {
            tracing::info!(pattern = %name(pattern), "close enough for docking")
        }
        Event::LedChanged { from, to } => {
            tracing::info!(from = %format!("{from:#010b}"), to = %format!("{to:#010b}"), "led changed")
        }
        Event::Attitude {
            pitch_cdeg,
            roll_cdeg,
        } => tracing::info!(pitch_cdeg, roll_cdeg, "attitude band changed"),
        Event::Sighted {
            pattern,
            distance_mm,
            bearing_cdeg,
            pixels,
        } => tracing::debug!(
            pattern = %name(pattern),
            distance_mm,
            bearing_cdeg,
            pixels,
            "sighting"
        ),
        Event::BadFrame(f) => tracing::debug!(frame = ?f, "bad frame"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use bus::catalog::{CAMERA_NODE, Message};
    use bus::sae::{Blob, CameraFrame, SaeParams};
    use bus::{CanFrame, FrameBody};
    use std::time::{Duration, Instant};

    /// Removes this test's `/dev/shm` files when it ends, also when it fails.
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

    /// Drains `rx` until `pick` finds something, or 10 s pass.
    fn wait_for<T>(rx: &Receiver, mut pick: impl FnMut(&bus::Envelope) -> Option<T>) -> Option<T> {
        let deadline = Instant::now() + Duration::from_secs(10);
        while Instant::now() < deadline {
            let mut found = None;
            rx.drain(|env| {
                if found.is_none() {
                    found = pick(&env);
                }
            });
            if found.is_some() {
                return found;
            }
            let _ = rx.listener().timed_wait(|_| {}, Duration::from_millis(50));
        }
        None
    }

    #[test]
    fn a_camera_process_shows_its_led_decodes_frames_onto_its_segment_and_obeys_set_led() {
        let guard = Prefix(format!("ckbot_t_cam_{}_", std::process::id()));
        let dir = tempfile::tempdir().unwrap();
        let segment = 5;
        let node = transport::create_node(&guard.0, "test").unwrap();
        // Subscribed before the camera starts: a sample sent to nobody is not kept.
        let led_rx = Receiver::open(&node, &transport::camera_led(), Shape::ManyToOne).unwrap();
        let wire_rx = Receiver::open(&node, &transport::can_tx(segment), Shape::ManyToOne).unwrap();
        let mut frames_tx = Sender::open(
            &node,
            &transport::camera_frames(1),
            Shape::OneToOne,
            Origin::World,
        )
        .unwrap();
        let mut fanout = Sender::open(
            &node,
            &transport::can_rx(segment),
            Shape::OneToMany,
            Origin::Wire(segment),
        )
        .unwrap();
        let clock = SimClock::starting_in(Duration::ZERO, 10.0);
        std::fs::write(
            crate::context::clock_path(dir.path()),
            serde_json::to_string(&clock).unwrap(),
        )
        .unwrap();
        let spec = CameraSpec {
            ctx: Context {
                prefix: guard.0.clone(),
                run_dir: dir.path().to_path_buf(),
                clock,
                name: "camera-1".into(),
                host: 0,
                sizing: Default::default(),
            },
            cluster: 1,
            segment,
            config: CameraConfig::new(1, SaeParams::default()),
        };
        // The process's loop runs until SIGTERM; here it ends with the test binary.
        std::thread::spawn(move || run(spec));
        let led_of = |env: &bus::Envelope| match (env.origin, env.body) {
            (Origin::Camera(1), Body::Led { pattern }) => Some(pattern),
            _ => None,
        };
        assert_eq!(wait_for(&led_rx, led_of), Some(led::LEFT));

        // The torso's LED seen from phase 3 for three periods.
        for k in 0..24u32 {
            let lit = led::TORSO >> ((k + 3) % 8) & 1 == 1;
            let frame = CameraFrame {
                seq: k,
                blobs: if lit {
                    vec![Blob {
                        pixels: 400,
                        column: -64,
                    }]
                } else {
                    vec![]
                },
                pitch_cdeg: 0,
                roll_cdeg: 0,
            };
            let (body, _) = FrameBody::pack(&frame);
            frames_tx.publish(0, Body::CameraFrame(body)).unwrap();
            frames_tx.notify().unwrap();
        }
        let sighting = wait_for(&wire_rx, |env| match (env.origin, env.body) {
            (Origin::Camera(1), Body::Can(f)) => match Message::from_frame(&f) {
                Ok(m @ Message::Sighting { .. }) => Some(m),
                _ => None,
            },
            _ => None,
        });
        let Some(Message::Sighting {
            camera,
            pattern,
            bearing_cdeg,
            ..
        }) = sighting
        else {
            panic!("no sighting on the segment: {sighting:?}");
        };
        assert_eq!(
            (camera, pattern, bearing_cdeg),
            (CAMERA_NODE, led::TORSO, -1200)
        );

        // The controller (through the wire's fan-out) changes the LED.
        let set = Message::SetLed {
            camera: CAMERA_NODE,
            pattern: led::EXTRA[1],
        }
        .to_frame();
        let junk = CanFrame::new(0x512, &[1]).unwrap();
        for frame in [junk, set] {
            fanout
                .publish(
                    0,
                    Body::CanDelivered {
                        from: Origin::Submodule(1),
                        frame,
                    },
                )
                .unwrap();
        }
        fanout.notify().unwrap();
        assert_eq!(wait_for(&led_rx, led_of), Some(led::EXTRA[1]));
    }
}
