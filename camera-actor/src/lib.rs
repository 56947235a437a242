//! The smart camera box of one self-reassembly cluster (seed 5.3): camera, LED and
//! accelerometer, as a sans-IO state machine.
//!
//! [`Camera`] takes a rendered [`CameraFrame`] (the world renders one every
//! `frame_period_us`), a CAN frame from its cluster's segment, or a timer wake-up, at a sim
//! time, and pushes what must happen into an output list: CAN frames it sends as
//! [`CAMERA_NODE`], the LED pattern to show, and events for the log. It owns no sockets,
//! clocks or threads; the `shell` crate runs it as an OS process, a simulation can drive the
//! same code on virtual time.
//!
//! * **Blink decoding** ([`tracks`]): over time, never from one frame. A track whose last
//!   eight frames read as a known pattern ([`led::decode`]) is a sighting of that pattern; a
//!   sighted track that misses `lost_after_frames` frames in a row is reported [`Message::Lost`]
//!   once.
//! * **Distance and bearing**: the mean pixel count of the track's lit frames, corrected by
//!   this camera's own gain and bias when `per_camera_calibration` is on (the seed's fix:
//!   "each camera calibrated on its own"), through the fig 5.6 curve
//!   ([`calibration::distance_ft`]) to millimetres; the bearing from the mean column.
//! * **Publishing**: a [`Message::Sighting`] per pattern at most once per pattern period
//!   (eight frames), with [`Message::CloseEnough`] beside it while the distance is below
//!   `close_enough_m` (table 5.1's "Leg is close enough for docking": the controller keeps
//!   hearing it while it holds); [`Message::Attitude`] every [`ATTITUDE_EVERY_FRAMES`] frames
//!   and at once when the attitude band changes (upright, lying flat, needs self-righting).
//! * **LED**: starts with the pattern of its config, changes on [`Message::SetLed`] from the
//!   controller; [`Output::Led`] at start, on change, and every [`LED_REFRESH_FRAMES`] frames
//!   (so a restarted world learns it again without asking).
//!
//! Every CAN frame either decodes or is counted as an error; nothing here panics on input.

pub mod tracks;

use serde::{Deserialize, Serialize};

use bus::catalog::{CAMERA_NODE, Message, sensor_op};
use bus::sae::{Blob, CameraFrame, SaeParams, attitude, calibration, led};
use bus::{CanFrame, SimTime};

pub use tracks::{Track, Tracker};

/// Attitude is published every this many frames (2 Hz at 10 frames a second) besides at
/// once on a change of band: the controller reacts to bands, and a steady report every half
/// second is what the seed's "CAN msg from Accelerometer" needs without loading the bus.
pub const ATTITUDE_EVERY_FRAMES: u64 = 5;
/// The LED pattern is repeated to the world this often (5 s at 10 frames a second).
pub const LED_REFRESH_FRAMES: u64 = 50;

/// What a camera is told at start.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CameraConfig {
    /// The cluster this camera box sits on (0 torso, 1 left, 2 right, 3.. extras).
    pub cluster: u8,
    /// The run's one SAE parameter set.
    #[serde(default)]
    pub params: SaeParams,
    /// This camera's own gain: the world renders `gain * P(d) + bias_px` pixels for a blob
    /// at distance `d` (plus noise). Used only when `params.per_camera_calibration` is on;
    /// without it the camera assumes gain 1, bias 0 (the seed before re-calibration).
    #[serde(default = "unit_gain")]
    pub gain: f64,
    /// This camera's own bias, pixels (see `gain`).
    #[serde(default)]
    pub bias_px: f64,
    /// The LED pattern at start (`None`: [`led::of_cluster`] of `cluster`).
    #[serde(default)]
    pub led: Option<u8>,
}

fn unit_gain() -> f64 {
    1.0
}

impl CameraConfig {
    /// A camera of `cluster` that knows no calibration of its own (gain 1, bias 0) and starts
    /// with its cluster's pattern.
    pub fn new(cluster: u8, params: SaeParams) -> Self {
        CameraConfig {
            cluster,
            params,
            gain: 1.0,
            bias_px: 0.0,
            led: None,
        }
    }

    /// The same camera with its calibration (what the world drew for it).
    pub fn with_calibration(self, gain: f64, bias_px: f64) -> Self {
        CameraConfig {
            gain,
            bias_px,
            ..self
        }
    }

    /// The pattern the LED shows at start.
    pub fn initial_led(&self) -> u8 {
        self.led.unwrap_or_else(|| led::of_cluster(self.cluster))
    }

    /// The gain and bias the camera corrects by.
    pub fn correction(&self) -> (f64, f64) {
        if self.params.per_camera_calibration {
            (self.gain, self.bias_px)
        } else {
            (1.0, 0.0)
        }
    }
}

/// A configuration the camera cannot run with.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    #[error("camera {cluster}: {why}")]
    Params { cluster: u8, why: String },
    #[error("camera {cluster}: gain {gain} must be a positive number")]
    Gain { cluster: u8, gain: f64 },
    #[error("camera {cluster}: bias {bias_px} px must be a finite number")]
    Bias { cluster: u8, bias_px: f64 },
}

/// Inputs of the state machine.
#[derive(Clone, Debug, PartialEq)]
pub enum Input {
    /// One rendered frame (blobs and the accelerometer's reading).
    Frame(CameraFrame),
    /// A frame of the cluster's segment, as the wire delivered it (never our own).
    Can(CanFrame),
    /// Nothing arrived; a deadline may have passed.
    Timer,
}

/// Outputs the shell must carry out.
#[derive(Clone, Debug, PartialEq)]
pub enum Output {
    /// A frame to put on the cluster's segment (sender [`CAMERA_NODE`]).
    Can(CanFrame),
    /// The LED shows this pattern from now on (0 = dark): the shell tells the world.
    Led(u8),
    Event(Event),
}

/// Things worth a log line.
#[derive(Clone, Debug, PartialEq)]
pub enum Event {
    /// A track decoded as `pattern` for the first time (a cluster came into view).
    Acquired { pattern: u8 },
    /// A sighting was published.
    Sighted {
        pattern: u8,
        distance_mm: u16,
        bearing_cdeg: i16,
        pixels: u16,
    },
    /// The pattern's cluster is close enough for docking.
    CloseEnough { pattern: u8 },
    /// The pattern's track was lost.
    Lost { pattern: u8 },
    /// The attitude band changed.
    Attitude { pitch_cdeg: i16, roll_cdeg: i16 },
    /// The controller changed the LED pattern.
    LedChanged { from: u8, to: u8 },
    /// A CAN frame that is no catalog message (or failed its CRC).
    BadFrame(CanFrame),
}

/// Counters a camera keeps about itself.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct CameraCounters {
    pub frames: u64,
    /// Blobs kept (at least `blob_min_pixels`).
    pub blobs: u64,
    /// Blobs below the threshold, ignored.
    pub blobs_ignored: u64,
    pub sightings: u64,
    pub close_enough: u64,
    pub lost: u64,
    pub attitudes: u64,
    /// Tracks that never decoded and were dropped (false blobs, ambient IR).
    pub false_tracks_dropped: u64,
    /// CAN frames that failed their CRC or are no catalog message.
    pub decode_errors: u64,
    /// Frames the world numbered past the one expected (lost between world and camera).
    pub frames_skipped: u64,
    pub led_changes: u64,
}

/// The camera box of one cluster.
pub struct Camera {
    config: CameraConfig,
    started: bool,
    led: u8,
    tracker: Tracker,
    /// Frame count at which each pattern was last published (at most once per period).
    published: Vec<(u8, u64)>,
    /// Patterns some track has decoded as (for [`Event::Acquired`]).
    acquired: Vec<u8>,
    /// The attitude band last published, and when (frame count).
    band: Option<(bool, bool, bool)>,
    last_attitude: Option<u64>,
    last_led_out: u64,
    last_seq: Option<u32>,
    pub counters: CameraCounters,
}

impl Camera {
    /// A camera from its configuration; a bad parameter set, gain or bias is refused.
    pub fn new(config: CameraConfig) -> Result<Self, ConfigError> {
        let strict = config.params.decode_periods >= 2;
        let cluster = config.cluster;
        config
            .params
            .validate()
            .map_err(|why| ConfigError::Params { cluster, why })?;
        if !(config.gain.is_finite() && config.gain > 0.0) {
            return Err(ConfigError::Gain {
                cluster,
                gain: config.gain,
            });
        }
        if !config.bias_px.is_finite() {
            return Err(ConfigError::Bias {
                cluster,
                bias_px: config.bias_px,
            });
        }
        Ok(Camera {
            led: config.initial_led(),
            config,
            started: false,
            tracker: Tracker {
                tracks: Vec::new(),
                strict,
            },
            published: Vec::new(),
            acquired: Vec::new(),
            band: None,
            last_attitude: None,
            last_led_out: 0,
            last_seq: None,
            counters: CameraCounters::default(),
        })
    }

    pub fn config(&self) -> &CameraConfig {
        &self.config
    }

    /// The pattern the LED shows.
    pub fn led(&self) -> u8 {
        self.led
    }

    /// The tracks as they stand (for stats and tests).
    pub fn tracks(&self) -> &[Track] {
        &self.tracker.tracks
    }

    /// Patterns some track decodes as now.
    pub fn seen(&self) -> Vec<u8> {
        let mut v: Vec<u8> = self
            .tracker
            .tracks
            .iter()
            .filter_map(Track::decoded)
            .collect();
        v.sort_unstable();
        v.dedup();
        v
    }

    /// When the shell must call [`Camera::handle`] next if nothing arrives: at once before
    /// the first call (the LED goes on), then only frames and CAN frames drive it.
    pub fn next_deadline(&self) -> SimTime {
        if self.started {
            SimTime::MAX
        } else {
            SimTime::ZERO
        }
    }

    /// Advances to `now`, takes one input, pushes what must happen to `out`.
    pub fn handle(&mut self, _now: SimTime, input: Input, out: &mut Vec<Output>) {
        if !self.started {
            self.started = true;
            out.push(Output::Led(self.led));
        }
        match input {
            Input::Frame(frame) => self.on_frame(&frame, out),
            Input::Can(frame) => self.on_can(frame, out),
            Input::Timer => {}
        }
    }

    fn on_can(&mut self, frame: CanFrame, out: &mut Vec<Output>) {
        if !frame.crc_ok() {
            self.counters.decode_errors += 1;
            out.push(Output::Event(Event::BadFrame(frame)));
            return;
        }
        match Message::from_frame(&frame) {
            Ok(Message::SetLed { camera, pattern }) if camera == CAMERA_NODE => {
                if pattern != self.led {
                    out.push(Output::Event(Event::LedChanged {
                        from: self.led,
                        to: pattern,
                    }));
                    self.led = pattern;
                    self.counters.led_changes += 1;
                    self.last_led_out = self.counters.frames;
                    out.push(Output::Led(pattern));
                }
            }
            Ok(_) => {}
            Err(_) => {
                self.counters.decode_errors += 1;
                out.push(Output::Event(Event::BadFrame(frame)));
            }
        }
    }

    fn on_frame(&mut self, frame: &CameraFrame, out: &mut Vec<Output>) {
        self.counters.frames += 1;
        if let Some(prev) = self.last_seq {
            let gap = frame.seq.wrapping_sub(prev).wrapping_sub(1);
            // A restarted world numbers from 0 again: a new count, not a loss.
            if frame.seq > prev && gap < u32::MAX / 2 {
                self.counters.frames_skipped += gap as u64;
            }
        }
        self.last_seq = Some(frame.seq);
        let n = self.counters.frames;
        let p = &self.config.params;
        let blobs: Vec<Blob> = frame
            .blobs
            .iter()
            .copied()
            .filter(|b| b.pixels as f64 >= p.blob_min_pixels)
            .collect();
        self.counters.blobs += blobs.len() as u64;
        self.counters.blobs_ignored += (frame.blobs.len() - blobs.len()) as u64;
        let update = self
            .tracker
            .frame(&blobs, p.track_tolerance_px, p.lost_after_frames);
        self.counters.false_tracks_dropped += update.false_dropped;
        for pattern in update.lost {
            // Another track still showing it (a track that split): not lost.
            if self
                .tracker
                .tracks
                .iter()
                .any(|t| t.pattern == Some(pattern))
            {
                continue;
            }
            self.counters.lost += 1;
            self.acquired.retain(|a| *a != pattern);
            self.published.retain(|(q, _)| *q != pattern);
            out.push(Output::Can(
                Message::Lost {
                    camera: CAMERA_NODE,
                    pattern,
                }
                .to_frame(),
            ));
            out.push(Output::Event(Event::Lost { pattern }));
        }
        self.publish_sightings(n, out);
        self.publish_attitude(n, frame, out);
        if n.saturating_sub(self.last_led_out) >= LED_REFRESH_FRAMES {
            self.last_led_out = n;
            out.push(Output::Led(self.led));
        }
    }

    /// One sighting per decoded pattern per period, the biggest blob's track if two decode
    /// the same pattern (the nearer one: a reflection is smaller).
    fn publish_sightings(&mut self, n: u64, out: &mut Vec<Output>) {
        let mut best: Vec<(u8, f64, f64)> = Vec::new();
        for t in &self.tracker.tracks {
            let (Some(pattern), Some((pixels, column))) = (t.decoded(), t.mean()) else {
                continue;
            };
            match best.iter_mut().find(|(p, _, _)| *p == pattern) {
                Some(b) if b.1 >= pixels => {}
                Some(b) => *b = (pattern, pixels, column),
                None => best.push((pattern, pixels, column)),
            }
        }
        for (pattern, pixels, column) in best {
            if !self.acquired.contains(&pattern) {
                self.acquired.push(pattern);
                out.push(Output::Event(Event::Acquired { pattern }));
            }
            let due = match self.published.iter().find(|(p, _)| *p == pattern) {
                Some((_, at)) => n - at >= tracks::WINDOW as u64,
                None => true,
            };
            if !due {
                continue;
            }
            self.published.retain(|(p, _)| *p != pattern);
            self.published.push((pattern, n));
            let distance_mm = self.distance_mm(pixels);
            let bearing_cdeg = (self.config.params.bearing_of_column(column) * 100.0)
                .round()
                .clamp(i16::MIN as f64, i16::MAX as f64) as i16;
            let pixels_out = pixels.round().clamp(0.0, u16::MAX as f64) as u16;
            self.counters.sightings += 1;
            out.push(Output::Can(
                Message::Sighting {
                    camera: CAMERA_NODE,
                    pattern,
                    distance_mm,
                    bearing_cdeg,
                    pixels: pixels_out,
                }
                .to_frame(),
            ));
            out.push(Output::Event(Event::Sighted {
                pattern,
                distance_mm,
                bearing_cdeg,
                pixels: pixels_out,
            }));
            if distance_mm != sensor_op::DISTANCE_FAR
                && (distance_mm as f64) < self.config.params.close_enough_m * 1000.0
            {
                self.counters.close_enough += 1;
                out.push(Output::Can(
                    Message::CloseEnough {
                        camera: CAMERA_NODE,
                        pattern,
                    }
                    .to_frame(),
                ));
                out.push(Output::Event(Event::CloseEnough { pattern }));
            }
        }
    }

    /// Millimetres for a mean pixel count: corrected by this camera's calibration, then the
    /// fig 5.6 curve; [`sensor_op::DISTANCE_FAR`] beyond the curve's falling branch.
    pub fn distance_mm(&self, pixels: f64) -> u16 {
        let (gain, bias) = self.config.correction();
        let corrected = (pixels - bias) / gain;
        match calibration::distance_ft(corrected) {
            Some(ft) => {
                let mm = ft * calibration::METRES_PER_UNIT * 1000.0;
                // DISTANCE_FAR itself is reserved for "farther than the curve says".
                mm.round().clamp(0.0, (sensor_op::DISTANCE_FAR - 1) as f64) as u16
            }
            None => sensor_op::DISTANCE_FAR,
        }
    }

    fn publish_attitude(&mut self, n: u64, frame: &CameraFrame, out: &mut Vec<Output>) {
        let (pitch, roll) = (frame.pitch_cdeg, frame.roll_cdeg);
        let (pd, rd) = (pitch as f64 / 100.0, roll as f64 / 100.0);
        let band = (
            attitude::upright(pd),
            attitude::lying_flat(pd),
            attitude::needs_self_right(rd),
        );
        let changed = self.band != Some(band);
        let due = self
            .last_attitude
            .is_none_or(|at| n - at >= ATTITUDE_EVERY_FRAMES);
        if !(changed || due) {
            return;
        }
        if changed {
            out.push(Output::Event(Event::Attitude {
                pitch_cdeg: pitch,
                roll_cdeg: roll,
            }));
        }
        self.band = Some(band);
        self.last_attitude = Some(n);
        self.counters.attitudes += 1;
        out.push(Output::Can(
            Message::Attitude {
                camera: CAMERA_NODE,
                pitch_cdeg: pitch,
                roll_cdeg: roll,
            }
            .to_frame(),
        ));
    }
}

#[cfg(test)]
mod tests;
