//! The self-reassembly controller of one cluster (seed chapter 5, fig 5.7), sans-IO.
//!
//! It first finds its own four modules with Algorithm 1 (the discovery [`Controller`] it wraps,
//! with no library to recognise against: a cluster is always a chain): the chain's ends are its
//! end modules, the one that sees its neighbour through port 1 is module 4 at the front (the
//! docking faces and the camera's side), and it gets virtual id 4 (`0x3yy : 0x0A`), the back
//! one virtual id 1 (`0x09`).
//!
//! Then the cycle of fig 5.7. The controller is its cluster's gait clock: every
//! [`timing::GAIT_STEP_US`] it sends one [`Message::SaeStep`] (one row of one SAE gait) and
//! decides the next from what it knows, so it can stop a turn mid-cycle when the target is
//! centred:
//!
//! * **self-right** while the accelerometer's roll says the camera is not up;
//! * **search**: no fresh sighting of a target, rotate in place a random number of steps in a
//!   random direction, then hold still a pattern period to look;
//! * **approach**: turn until the target sits at the bearing of the docking face's normal
//!   (the face then points at it), crawl while it is farther than the camera's "close enough";
//! * **dock**: the delicate docking gait; the torso asks its end module to blink its virtual id
//!   on all ports (`3A1#08`, table 5.1). A leg whose end module hears `0x04` (`3B2#0403`) knows
//!   it is joined and blinks back (`3B2#08`, table 5.2); the torso's end module hears that
//!   (`3A1#0403`) and the dock is confirmed. No confirmation within `dock_timeout_us`: back
//!   off (reverse) and try again, counting the attempt;
//! * the torso, after its first dock, shows its second LED pattern (seed 5.3) and looks for
//!   the other leg with the leg in tow (relaying its turn and crawl codes through the end
//!   module); with both legs confirmed it relays **stand up** (0x15, table 5.3) and plays it
//!   until the accelerometer says upright, then **walk**;
//! * a leg, once joined, plays whatever gait code its end module relays (table 5.3) until the
//!   next one.
//!
//! A kick shows as the attitude leaving the upright band while assembled: every dock is
//! forgotten and the cycle starts again. Every phase change is an [`SaeEvent::Phase`] with a
//! `decision` saying why.

use std::collections::BTreeMap;
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use bus::catalog::{CAMERA_NODE, CONTROLLER_NODE, Message, relay_code, sensor_op, timing};
use bus::rng::Rng;
use bus::sae::{ControllerKind, Role, SaeParams, attitude, gait, led};
use bus::{CanFrame, NodeId, SimTime};
use recognition::Library;

use crate::controller::{Controller, ControllerConfig, Event, Input, Output, Plan};

mod ours;

/// What an SAE controller is told at start.
#[derive(Clone, Debug)]
pub struct SaeConfig {
    pub cluster: u8,
    pub role: Role,
    pub params: SaeParams,
    /// The robot starts assembled and standing (the legs docked to the torso).
    pub assembled: bool,
    pub seed: u64,
    pub dead_after_periods: f64,
    /// Clusters of the robot (ours looks for that many identities).
    pub clusters: u8,
}

/// The phases of fig 5.7.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Phase {
    /// Algorithm 1 on its own four modules.
    Discovering,
    SelfRighting,
    Searching,
    Approaching,
    Docking,
    /// Reversing after a failed attempt or a lost target.
    BackingOff,
    /// A leg joined to the torso: it plays what the torso relays.
    Joined,
    /// The torso with both legs: the stand-up gait until upright.
    Standing,
    /// The torso asks its joined legs to answer its blink (a stand-up that did not lift the
    /// robot means a confirmed dock is not there).
    Verifying,
    Walking,
}

impl Phase {
    pub fn name(self) -> &'static str {
        match self {
            Phase::Discovering => "discovering",
            Phase::SelfRighting => "self-righting",
            Phase::Searching => "searching",
            Phase::Approaching => "approaching",
            Phase::Docking => "docking",
            Phase::BackingOff => "backing-off",
            Phase::Joined => "joined",
            Phase::Standing => "standing",
            Phase::Verifying => "verifying",
            Phase::Walking => "walking",
        }
    }
}

/// Things worth a log line (the shell logs them; the summary keeps the phase timeline).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "event", rename_all = "kebab-case")]
pub enum SaeEvent {
    Phase {
        sim_s: f64,
        from: Phase,
        to: Phase,
        decision: String,
    },
    /// A dock confirmed by IR: through `port` of end module `end_module`.
    Docked {
        sim_s: f64,
        end_module: NodeId,
        port: u8,
        attempt: u32,
    },
    /// A docking attempt gave up (no confirmation in time).
    AttemptFailed { sim_s: f64, attempt: u32 },
}

/// A sighting as the controller keeps it.
#[derive(Clone, Copy, Debug)]
pub(super) struct Seen {
    at: SimTime,
    /// Metres (None: farther than the calibration reaches).
    distance_m: Option<f64>,
    /// Degrees, left positive, corrected for the turns played since.
    bearing_deg: f64,
    close_at: Option<SimTime>,
}

/// Counters for the stats file.
#[derive(Clone, Debug, Default, Serialize)]
pub struct SaeCounters {
    pub steps: u64,
    pub relays_sent: u64,
    pub reports_heard: u64,
    pub sightings: u64,
    pub attempts: u32,
    pub failed_attempts: u32,
    pub docks_confirmed: u32,
}

/// How long a sighting counts as fresh: two pattern periods.
pub(super) fn fresh_us(p: &SaeParams) -> u64 {
    (1 + p.decode_periods.max(1) as u64) * led::BITS as u64 * p.frame_period_us
        + timing::GAIT_STEP_US
}

/// The end module re-blinks its virtual id this often while docking (its burst lasts about
/// seven IR dwells, so a scanning receiver meets it on any port).
pub(super) const BLINK_EVERY_US: u64 = 1_600_000;
/// A selected gait is relayed again this often (a relayed code can be lost to the IR).
const RELAY_REFRESH_US: u64 = 3_000_000;
/// A joined leg that hears no relay for this long pulls off (several refresh periods).
const JOIN_SILENCE_US: u64 = 15_000_000;
/// How long the torso collects its legs' answers to a verification blink (a burst and the
/// answer's burst, with a margin).
pub(super) const VERIFY_US: u64 = 4_000_000;

/// A torso's faces are named by the port of the end module they belong to: 3 and 5 of its
/// front end module (virtual id 4), and with this bit 3 and 5 of its back end module (virtual
/// id 1), where a five-cluster torso docks its hind legs.
pub(super) const BACK_FACE: u8 = 0x10;

/// The IR port of a torso face.
pub(super) fn face_port(face: u8) -> u8 {
    face & !BACK_FACE
}

/// The bearing of a torso face's outward normal (degrees, left positive): the front faces at
/// `+-face_normal_deg`, the back ones mirrored behind (port 3 on the left side both ends).
pub(super) fn torso_face_normal(p: &SaeParams, face: u8) -> f64 {
    let n = p.face_normal_deg;
    match (face & BACK_FACE != 0, face_port(face)) {
        (false, 3) => n,
        (false, _) => -n,
        (true, 3) => 180.0 - n,
        (true, _) => -(180.0 - n),
    }
}

/// Turn while `error_deg` (target bearing minus the wanted one, left positive) is past the
/// alignment tolerance, else play `aligned`.
pub(super) fn turn_toward(p: &SaeParams, error_deg: f64, aligned: u8) -> u8 {
    if error_deg > p.align_tolerance_deg {
        gait::TURN_LEFT_10
    } else if error_deg < -p.align_tolerance_deg {
        gait::TURN_RIGHT_10
    } else {
        aligned
    }
}

/// An angle brought into (-180, 180].
pub(super) fn wrap_deg(a: f64) -> f64 {
    let w = a.rem_euclid(360.0);
    if w > 180.0 { w - 360.0 } else { w }
}

pub struct SaeController {
    config: SaeConfig,
    discovery: Controller,
    discovery_out: Vec<Output>,
    rng: Rng,
    phase: Phase,
    phase_since: SimTime,
    /// Front (virtual id 4) and back (virtual id 1) end modules, once discovered.
    front: Option<NodeId>,
    back: Option<NodeId>,
    discovered_epoch: Option<usize>,
    pitch_deg: f64,
    roll_deg: f64,
    attitude_known: bool,
    seen: BTreeMap<u8, Seen>,
    /// Torso: ports of its front end module with a confirmed leg. Leg: the port it joined by.
    docked_ports: Vec<u8>,
    /// The gait played now and its step counter; the next step is due at `next_step`.
    code: u8,
    step: u16,
    next_step: SimTime,
    /// Search: steps of rotation left and their direction; then steps of looking.
    search_turns: u32,
    search_left: bool,
    search_look: u32,
    /// Back-off steps left.
    backoff: u32,
    /// The current docking attempt began at.
    attempt_started: Option<SimTime>,
    last_blink: Option<SimTime>,
    /// Torso: the code relayed to the legs and when. Leg: the code the torso selected.
    relayed: Option<(u8, SimTime)>,
    selected: Option<u8>,
    /// Torso: stand-up cycles played since both legs were confirmed.
    stand_steps: u32,
    /// Torso: when the verification's answers are in.
    verify_until: SimTime,
    /// Leg: when the torso last relayed something through the joined faces.
    relay_heard: Option<SimTime>,
    walk_steps: u32,
    /// A joined leg has seen the robot upright (so leaving the band is a kick).
    was_upright: bool,
    /// Ours: the role chosen at run time (None: free), the cluster the torso calls and to
    /// which face, since when it has seen a free cluster without a torso in sight, and the
    /// latest sighting a joined leg shared (torso frame bearing, when).
    role: Option<Role>,
    calling: Option<(u8, u8)>,
    alone_since: Option<SimTime>,
    shared: Option<(f64, SimTime)>,
    last_share: Option<SimTime>,
    called_at: Option<SimTime>,
    claim_cooldown: Option<SimTime>,
    /// When Algorithm 1 last finished.
    discovered_at: SimTime,
    /// Ours: since when it has had neither a target in sight nor a dock.
    fruitless_since: Option<SimTime>,
    /// Ours, torso: which cluster joined through which port (port, cluster), so a joined
    /// leg (dark, but still fresh in the camera's memory) is never called again.
    joined_ids: Vec<(u8, u8)>,
    /// Ours, torso: when the latest of them joined.
    joined_at: Option<SimTime>,
    /// Ours, torso: when the cluster it calls was last seen (or the call began).
    call_seen_at: Option<SimTime>,
    /// Ours, leg: the torso has relayed a gait code since it joined (the torso confirmed it),
    /// so docking blinks no longer need an answer.
    leg_confirmed: bool,
    /// Ours, leg: the blink it is joining by was the back end module's (virtual id 1): it
    /// becomes a hind leg.
    joining_back: bool,
    /// Ours, torso: the clusters it called unseen whose call lapsed, oldest first (the next
    /// unseen call goes to another).
    lapsed_calls: Vec<u8>,
    /// Ours, five clusters: every cluster's latest sighting, kept when the camera reports it
    /// lost and turned by dead reckoning (a torso presenting a back face has turned it out of
    /// view).
    remembered: BTreeMap<u8, Seen>,
    /// Ours: the Verifying phase is the start's probe (who am I docked to?), not the torso's
    /// check of its legs after a stand-up that did not lift it.
    probing: bool,
    led_shown: Option<u8>,
    pub counters: SaeCounters,
    /// Every event so far (the stats and the summary's phase timeline).
    pub events: Vec<SaeEvent>,
}

impl SaeController {
    pub fn new(config: SaeConfig) -> Self {
        let discovery = Controller::new(
            ControllerConfig {
                dead_after_periods: config.dead_after_periods,
                ..ControllerConfig::with(
                    config.cluster,
                    recognition::Method::Exact,
                    1,
                    Plan::Parallel,
                )
            },
            Arc::new(Library::from_configs(Vec::new())),
        );
        let rng = Rng::new(bus::rng::mix64(
            config.seed ^ (0x5AE0 + config.cluster as u64),
        ));
        SaeController {
            discovery,
            discovery_out: Vec::new(),
            rng,
            phase: Phase::Discovering,
            phase_since: SimTime::ZERO,
            front: None,
            back: None,
            discovered_epoch: None,
            pitch_deg: if config.assembled { 90.0 } else { 0.0 },
            roll_deg: 0.0,
            attitude_known: false,
            seen: BTreeMap::new(),
            docked_ports: Vec::new(),
            code: gait::HOLD,
            step: 0,
            next_step: SimTime::MAX,
            search_turns: 0,
            search_left: false,
            search_look: 0,
            backoff: 0,
            attempt_started: None,
            last_blink: None,
            relayed: None,
            selected: None,
            stand_steps: 0,
            verify_until: SimTime::ZERO,
            relay_heard: None,
            walk_steps: 0,
            was_upright: config.assembled,
            role: None,
            calling: None,
            alone_since: None,
            shared: None,
            last_share: None,
            called_at: None,
            claim_cooldown: None,
            discovered_at: SimTime::ZERO,
            fruitless_since: None,
            joined_ids: Vec::new(),
            joined_at: None,
            call_seen_at: None,
            probing: false,
            leg_confirmed: false,
            joining_back: false,
            lapsed_calls: Vec::new(),
            remembered: BTreeMap::new(),
            led_shown: None,
            counters: SaeCounters::default(),
            events: Vec::new(),
            config,
        }
    }

    /// The role now: the seed's is fixed by the scenario; ours is chosen at run time (`None`
    /// while free).
    pub fn role(&self) -> Option<Role> {
        match self.config.params.controller {
            ControllerKind::Seed => Some(self.config.role),
            ControllerKind::Ours => self.role,
        }
    }

    fn is_torso(&self) -> bool {
        self.role() == Some(Role::Torso)
    }

    fn ours(&self) -> bool {
        self.config.params.controller == ControllerKind::Ours
    }

    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// The discovery part (its reports go to the summary's `recognition` like any cluster's).
    pub fn discovery(&self) -> &Controller {
        &self.discovery
    }

    /// The torso's confirmed legs (by port) or the leg's joining port.
    pub fn docked_ports(&self) -> &[u8] {
        &self.docked_ports
    }

    pub fn next_deadline(&self) -> SimTime {
        self.discovery.next_deadline().min(self.next_step)
    }

    /// Advances to `now`, takes one input, pushes what must happen to `out`.
    pub fn handle(&mut self, now: SimTime, input: Input, out: &mut Vec<Output>) {
        let mut d = std::mem::take(&mut self.discovery_out);
        self.discovery.handle(now, input, &mut d);
        for o in d.drain(..) {
            if let Output::Event(Event::Finished { .. }) = &o {
                self.on_discovered(now, out);
            }
            out.push(o);
        }
        self.discovery_out = d;
        if let Input::Can(frame) = input {
            self.on_frame(now, frame, out);
        }
        if now >= self.next_step {
            self.play_step(now, out);
        }
    }

    fn send(&self, m: Message, out: &mut Vec<Output>) {
        out.push(Output::Can(m.to_frame()));
    }

    fn set_phase(&mut self, now: SimTime, to: Phase, decision: impl Into<String>) {
        if to == self.phase {
            return;
        }
        let e = SaeEvent::Phase {
            sim_s: now.as_secs_f64(),
            from: self.phase,
            to,
            decision: decision.into(),
        };
        self.events.push(e);
        self.phase = to;
        self.phase_since = now;
    }

    /// Algorithm 1 finished: name the end modules, take the first phase.
    fn on_discovered(&mut self, now: SimTime, out: &mut Vec<Output>) {
        let Some(report) = self.discovery.reports.last().cloned() else {
            return;
        };
        if self.discovered_epoch == Some(self.discovery.reports.len()) {
            return;
        }
        self.discovered_epoch = Some(self.discovery.reports.len());
        let (mut front, mut back) = (None, None);
        for (i, row) in report.matrix.iter().enumerate() {
            let links: Vec<u8> = row.iter().copied().filter(|p| *p != 0).collect();
            if links.len() == 1 {
                // Port 1 faces module i - 1: this end is module 4, at the front.
                if links[0] == 1 {
                    front = Some(report.node_ids[i]);
                } else {
                    back = Some(report.node_ids[i]);
                }
            }
        }
        self.front = front;
        self.back = back;
        self.discovered_at = now;
        let rediscovery = self.phase != Phase::Discovering;
        if let Some(f) = front {
            self.send(
                Message::RelayCommand {
                    end_module: f,
                    code: relay_code::SET_VIRTUAL_ID_4,
                },
                out,
            );
        }
        if let Some(b) = back {
            self.send(
                Message::RelayCommand {
                    end_module: b,
                    code: relay_code::SET_VIRTUAL_ID_1,
                },
                out,
            );
        }
        let decision = format!(
            "Algorithm 1 found {} modules; end modules {} (front, vid 4) and {} (back, vid 1)",
            report.node_ids.len(),
            front.map_or("none".into(), |n| format!("{n:#04x}")),
            back.map_or("none".into(), |n| format!("{n:#04x}")),
        );
        if rediscovery {
            // A module came back (a restart, a re-plug): it has its virtual id again; the
            // reassembly goes on where it was.
            return;
        }
        if self.ours() {
            // Identical software everywhere: who this cluster is docked to (if anyone) is
            // learnt by IR, which also brings a restarted controller back where it was.
            self.start_probe(now, out, format!("{decision}; probe the faces by IR"));
        } else if self.config.assembled && self.events.is_empty() {
            // The robot starts as the seed's experiment does: assembled, standing, walking.
            self.docked_ports = match self.config.role {
                Role::Torso => vec![3, 5],
                Role::Left | Role::HindRight => vec![5],
                Role::Right | Role::HindLeft => vec![3],
            };
            let to = if self.is_torso() {
                Phase::Walking
            } else {
                Phase::Joined
            };
            self.set_phase(now, to, format!("{decision}; the robot starts assembled"));
        } else {
            self.set_phase(now, Phase::Searching, decision);
        }
        self.next_step = now;
    }

    fn on_frame(&mut self, now: SimTime, frame: CanFrame, out: &mut Vec<Output>) {
        match Message::from_frame(&frame) {
            Ok(Message::Attitude {
                camera: CAMERA_NODE,
                pitch_cdeg,
                roll_cdeg,
            }) => {
                self.pitch_deg = pitch_cdeg as f64 / 100.0;
                self.roll_deg = roll_cdeg as f64 / 100.0;
                self.attitude_known = true;
            }
            Ok(Message::Sighting {
                camera: CAMERA_NODE,
                pattern,
                distance_mm,
                bearing_cdeg,
                ..
            }) => {
                self.counters.sightings += 1;
                let close_at = self.seen.get(&pattern).and_then(|s| s.close_at);
                let seen = Seen {
                    at: now,
                    distance_m: (distance_mm != sensor_op::DISTANCE_FAR)
                        .then(|| distance_mm as f64 / 1000.0),
                    bearing_deg: bearing_cdeg as f64 / 100.0,
                    close_at,
                };
                self.seen.insert(pattern, seen);
                if self.ours() && self.config.clusters > 3 {
                    self.remembered.insert(pattern, seen);
                }
            }
            Ok(Message::CloseEnough {
                camera: CAMERA_NODE,
                pattern,
            }) => {
                if let Some(s) = self.seen.get_mut(&pattern) {
                    s.close_at = Some(now);
                }
            }
            Ok(Message::Lost {
                camera: CAMERA_NODE,
                pattern,
            }) => {
                self.seen.remove(&pattern);
            }
            Ok(Message::RelayReport {
                end_module,
                byte,
                port,
            }) if Some(end_module) == self.front => {
                self.counters.reports_heard += 1;
                self.on_report(now, end_module, byte, port, out);
            }
            // A five-cluster torso hears its hind legs through its back end module (and a
            // probe asks there too); the face is named with the back bit.
            Ok(Message::RelayReport {
                end_module,
                byte,
                port,
            }) if Some(end_module) == self.back && self.hears_back() => {
                self.counters.reports_heard += 1;
                self.on_report(now, end_module, byte, port | BACK_FACE, out);
            }
            _ => {}
        }
    }

    /// What the front end module heard through its IR ports (tables 5.1-5.3).
    fn on_report(
        &mut self,
        now: SimTime,
        end_module: NodeId,
        byte: u8,
        port: u8,
        out: &mut Vec<Output>,
    ) {
        // A five-cluster torso's back end module blinks virtual id 1: a leg that hears it is
        // joining the torso's back, as a hind leg; otherwise it is table 5.1's end module.
        let byte = if self.ours()
            && self.config.clusters > 3
            && byte == relay_code::BACK_END_MODULE_VID
            && !self.is_torso()
        {
            self.joining_back = true;
            relay_code::END_MODULE_VID
        } else {
            if byte == relay_code::END_MODULE_VID && !self.is_torso() {
                self.joining_back = false;
            }
            byte
        };
        if self.ours() && self.on_report_ours(now, end_module, byte, port, out) {
            return;
        }
        match (self.role().unwrap_or(Role::Left), byte) {
            (Role::Torso, relay_code::END_MODULE_VID)
                if self.phase == Phase::Verifying && !self.docked_ports.contains(&port) =>
            {
                self.docked_ports.push(port);
            }
            (Role::Torso, relay_code::END_MODULE_VID) if self.phase == Phase::Verifying => {}
            (Role::Torso, relay_code::END_MODULE_VID) => {
                // Table 5.2: "Confirmation Received" through `port`.
                if self.docked_ports.contains(&port) {
                    return;
                }
                // Ours presenting one back face hears a leg on the other: it came in head-on
                // (its face on the wrong side of the torso's back), a place that blocks the
                // way to the face it was called to. Unconfirmed, it pulls off by itself (no
                // relay reaches it).
                if self.ours()
                    && port & BACK_FACE != 0
                    && self
                        .calling
                        .is_some_and(|(_, f)| f & BACK_FACE != 0 && f != port)
                {
                    return;
                }
                self.docked_ports.push(port);
                self.counters.docks_confirmed += 1;
                self.events.push(SaeEvent::Docked {
                    sim_s: now.as_secs_f64(),
                    end_module,
                    port: face_port(port),
                    attempt: self.counters.attempts,
                });
                self.attempt_started = None;
                // Five clusters count their legs; three keep fig 5.7's words.
                let (legs, needed) = (self.docked_ports.len(), self.legs_needed());
                let (nth, face) = if needed > 2 {
                    (format!("leg {legs} of {needed}"), ours::face_name(port))
                } else if legs >= 2 {
                    ("second leg".to_string(), format!("port {port}"))
                } else {
                    ("leg".to_string(), format!("port {port}"))
                };
                if legs >= needed {
                    self.stand_steps = 0;
                    self.set_phase(
                        now,
                        Phase::Standing,
                        format!(
                            "{nth} confirmed through {face}; pitch {:.0} deg: select the stand gait",
                            self.pitch_deg
                        ),
                    );
                } else {
                    self.show_led(led::TORSO_HALF, out);
                    self.set_phase(
                        now,
                        Phase::Searching,
                        format!(
                            "{nth} confirmed through {face}; LED to the second pattern, look for the {}",
                            if needed > 2 { "next" } else { "other leg" }
                        ),
                    );
                }
            }
            (Role::Torso, _) => {}
            // Ours: a joined leg answers only through the face it joined by (a cluster docked
            // to its other face is not the torso), and an answer is no relay from the torso.
            (_, relay_code::END_MODULE_VID)
                if self.ours()
                    && self.phase == Phase::Joined
                    && !self.docked_ports.contains(&port) => {}
            (_, relay_code::END_MODULE_VID) => {
                if !self.ours() || self.phase != Phase::Joined {
                    self.relay_heard = Some(now);
                }
                // Table 5.1: "Connected to an End Module through Port p": confirm (table 5.2).
                self.send(
                    Message::RelayCommand {
                        end_module,
                        code: relay_code::BLINK_VIRTUAL_ID,
                    },
                    out,
                );
                self.counters.relays_sent += 1;
                if self.phase != Phase::Joined {
                    if self.joining_back {
                        // Called by its own port-5 face it docks on the torso's back port 5:
                        // the hind-right leg (and port 3 the hind-left).
                        self.role = match self.role {
                            Some(Role::Left) => Some(Role::HindRight),
                            Some(Role::Right) => Some(Role::HindLeft),
                            r => r,
                        };
                    }
                    self.docked_ports = vec![port];
                    self.counters.docks_confirmed += 1;
                    self.events.push(SaeEvent::Docked {
                        sim_s: now.as_secs_f64(),
                        end_module,
                        port,
                        attempt: self.counters.attempts,
                    });
                    self.attempt_started = None;
                    self.selected = Some(gait::HOLD);
                    // Joined lying down: standing up comes later.
                    self.was_upright = false;
                    self.set_phase(
                        now,
                        Phase::Joined,
                        format!("end module heard an end module through port {port}: joined, confirming by IR"),
                    );
                }
            }
            // Ours: only what arrives through the joined face is the torso's (scatter reaches
            // any port).
            (_, code)
                if code >= relay_code::FIRST_GAIT
                    && self.phase == Phase::Joined
                    && self.ours()
                    && !self.docked_ports.contains(&port) => {}
            (_, code) if code >= relay_code::FIRST_GAIT && self.phase == Phase::Joined => {
                // Table 5.3: the torso selected a gait; play it until the next.
                self.selected = Some(code);
                self.relay_heard = Some(now);
            }
            _ => {}
        }
    }

    fn show_led(&mut self, pattern: u8, out: &mut Vec<Output>) {
        if self.led_shown != Some(pattern) {
            self.led_shown = Some(pattern);
            self.send(
                Message::SetLed {
                    camera: CAMERA_NODE,
                    pattern,
                },
                out,
            );
        }
    }

    /// The patterns this cluster looks for: a leg looks for the torso, the torso for legs.
    fn targets(&self) -> Vec<u8> {
        if self.ours() {
            return self.ours_targets();
        }
        match self.config.role {
            Role::Torso => vec![led::LEFT, led::RIGHT],
            _ => vec![led::TORSO, led::TORSO_HALF],
        }
    }

    /// The nearest fresh sighting of a target.
    fn target(&self, now: SimTime) -> Option<(u8, Seen)> {
        let fresh = fresh_us(&self.config.params);
        self.targets()
            .iter()
            .filter_map(|p| self.seen.get(p).map(|s| (*p, *s)))
            .filter(|(_, s)| now.since(s.at) <= fresh)
            .min_by(|a, b| {
                let d = |s: &Seen| s.distance_m.unwrap_or(f64::INFINITY);
                d(&a.1).total_cmp(&d(&b.1))
            })
    }

    /// The bearing the target must sit at so the docking face points at it: the face's
    /// normal. The torso uses a free front face (port 3, left, first); the left leg its port 5
    /// face, the right leg its port 3 face.
    fn face_bearing(&self) -> f64 {
        let p = &self.config.params;
        let n = p.face_normal_deg;
        if self.is_torso() && self.ours() {
            let face = match self.calling {
                Some((_, face)) => Some(face),
                None => self.free_face(),
            };
            return torso_face_normal(p, face.unwrap_or(3));
        }
        match self.role().unwrap_or(Role::Left) {
            Role::Torso if !self.docked_ports.contains(&3) => n,
            Role::Torso => -n,
            // A leg docks with its port-5 face (the left and hind-right legs) or its port-3
            // face (the right and hind-left legs).
            Role::Left | Role::HindRight => -n,
            Role::Right | Role::HindLeft => n,
        }
    }

    /// How many legs the torso stands up with: two on its front faces, and two more on its
    /// back faces in a five-cluster robot.
    pub(super) fn legs_needed(&self) -> usize {
        (self.config.clusters.saturating_sub(1)).max(2) as usize
    }

    /// Reports of the back end module count (a five-cluster torso, or anyone probing).
    fn hears_back(&self) -> bool {
        self.ours() && self.config.clusters > 3 && (self.is_torso() || self.probing)
    }

    /// The end modules a relay goes through: the front one, and the back one when a hind leg
    /// is docked there (or `with_back`: a five-cluster probe).
    fn relay_ends(&self, with_back: bool) -> Vec<NodeId> {
        let back = with_back || self.docked_ports.iter().any(|f| f & BACK_FACE != 0);
        self.front
            .into_iter()
            .chain(self.back.filter(|_| back))
            .collect()
    }

    /// One step of the gait clock: decide, then send the row.
    fn play_step(&mut self, now: SimTime, out: &mut Vec<Output>) {
        self.next_step = now.plus_us(timing::GAIT_STEP_US);
        // No gait while Algorithm 1 runs (first or again): the modules' IR is busy with it.
        if self.phase == Phase::Discovering
            || matches!(
                self.discovery.phase_name(),
                "settling" | "talk rounds" | "reports"
            )
        {
            return;
        }
        let code = self.decide(now, out);
        if code != self.code {
            self.code = code;
            self.step = 0;
        }
        self.send(
            Message::SaeStep {
                controller: CONTROLLER_NODE,
                code,
                step: self.step,
            },
            out,
        );
        self.counters.steps += 1;
        self.step = self.step.wrapping_add(1);
        // Dead reckoning: the turn just played moves the target's bearing the other way.
        let turn = self.config.params.turn_cycle_deg / gait::ROWS as f64;
        let delta = match code {
            gait::TURN_LEFT_10 => -turn,
            gait::TURN_RIGHT_10 => turn,
            _ => 0.0,
        };
        if delta != 0.0 {
            for s in self.seen.values_mut() {
                s.bearing_deg += delta;
            }
            // A five-cluster torso turns far to present a back face: what its legs shared
            // turns with it (the three-cluster figures were measured without this).
            if self.config.clusters > 3 {
                if let Some((b, at)) = self.shared {
                    self.shared = Some((b + delta, at));
                }
                for s in self.remembered.values_mut() {
                    s.bearing_deg += delta;
                }
            }
        }
        if self.is_torso() && !self.docked_ports.is_empty() {
            self.relay(now, code, out);
        }
        if self.ours() && self.phase == Phase::Joined {
            self.share_sighting(now, out);
        }
    }

    /// The torso tows its joined legs: the gait it plays is relayed to them (table 5.3), on a
    /// change and again every few seconds.
    fn relay(&mut self, now: SimTime, code: u8, out: &mut Vec<Output>) {
        let due = match self.relayed {
            Some((c, at)) => c != code || now.since(at) >= RELAY_REFRESH_US,
            None => true,
        };
        if due {
            for end_module in self.relay_ends(false) {
                self.relayed = Some((code, now));
                self.counters.relays_sent += 1;
                self.send(Message::RelayCommand { end_module, code }, out);
            }
        }
    }

    /// The fig 5.7 decision for the next step; returns the gait code to play.
    fn decide(&mut self, now: SimTime, out: &mut Vec<Output>) -> u8 {
        let p = self.config.params.clone();
        let assembled_phase = matches!(self.phase, Phase::Walking | Phase::Standing)
            || (self.phase == Phase::Joined && !self.is_torso());
        // A kick: the assembled robot is no longer upright (or lies on a side).
        let kicked = match self.phase {
            Phase::Walking => !attitude::upright(self.pitch_deg),
            // A joined leg lies flat until the robot stands; once it has stood, falling out of
            // the upright band is the kick (it may land camera up, roll 0).
            Phase::Joined => {
                attitude::needs_self_right(self.roll_deg)
                    || (self.was_upright && !attitude::upright(self.pitch_deg))
            }
            Phase::Standing => attitude::needs_self_right(self.roll_deg),
            _ => false,
        };
        if self.phase == Phase::Joined && attitude::upright(self.pitch_deg) {
            self.was_upright = true;
        }
        if assembled_phase && kicked && self.attitude_known {
            self.was_upright = false;
            self.docked_ports.clear();
            self.relayed = None;
            self.selected = None;
            self.seen.clear();
            if self.ours() {
                self.role = None;
                self.calling = None;
                self.shared = None;
                self.alone_since = None;
                self.joined_ids.clear();
                self.call_seen_at = None;
                self.lapsed_calls.clear();
                self.joining_back = false;
                self.remembered.clear();
            }
            self.set_phase(
                now,
                Phase::SelfRighting,
                format!(
                    "attitude pitch {:.0} roll {:.0} deg while assembled: exploded, every dock forgotten",
                    self.pitch_deg, self.roll_deg
                ),
            );
        }
        if self.ours() {
            self.ours_led(out);
            if let Some(code) = self.ours_decide(now, &p, out) {
                return code;
            }
        } else if self.is_torso() && self.docked_ports.is_empty() {
            self.show_led(led::TORSO, out);
        }
        match self.phase {
            Phase::Discovering => gait::HOLD,
            Phase::Walking => {
                self.walk_steps += 1;
                gait::WALK
            }
            Phase::Standing => {
                if attitude::upright(self.pitch_deg) {
                    self.walk_steps = 0;
                    self.set_phase(
                        now,
                        Phase::Walking,
                        format!("pitch {:.0} deg: upright, walk", self.pitch_deg),
                    );
                    return gait::WALK;
                }
                self.stand_steps += 1;
                if self.stand_steps > (p.stand_cycles + 3) * gait::ROWS as u32 {
                    // Stood up for longer than the gait takes and still flat: a confirmed dock
                    // is missing. Ask the legs to answer.
                    self.docked_ports.clear();
                    self.relayed = None;
                    self.verify_until = now.plus_us(VERIFY_US);
                    for end_module in self.relay_ends(self.config.clusters > 3 && self.ours()) {
                        self.send(
                            Message::RelayCommand {
                                end_module,
                                // Ours asks with its probe: a confirmed leg answers only that.
                                code: if self.ours() {
                                    bus::sae::hint::PROBE
                                } else {
                                    relay_code::BLINK_VIRTUAL_ID
                                },
                            },
                            out,
                        );
                    }
                    self.set_phase(
                        now,
                        Phase::Verifying,
                        format!(
                            "pitch {:.0} deg after the stand-up gait: a dock is missing, verify by IR",
                            self.pitch_deg
                        ),
                    );
                    return gait::HOLD;
                }
                gait::STAND_UP
            }
            Phase::Joined => {
                // The torso relays to its confirmed legs at least every few seconds; a leg
                // that hears nothing joined a face that never confirmed it (IR scatter, a
                // face of the other leg): pull off and look again.
                let heard = self
                    .relay_heard
                    .unwrap_or(self.phase_since)
                    .max(self.phase_since);
                if now.since(heard) >= JOIN_SILENCE_US {
                    self.docked_ports.clear();
                    self.selected = None;
                    self.backoff = p.reverse_cycles.max(2) * gait::ROWS as u32;
                    self.set_phase(
                        now,
                        Phase::BackingOff,
                        format!(
                            "no relay from the torso in {:.0} s: the dock was not confirmed, pull off",
                            JOIN_SILENCE_US as f64 / 1e6
                        ),
                    );
                    return gait::REVERSE;
                }
                self.selected.unwrap_or(gait::HOLD)
            }
            Phase::Verifying => {
                if now >= self.verify_until {
                    let ports = self.docked_ports.clone();
                    let next = if ports.len() >= self.legs_needed() {
                        self.stand_steps = 0;
                        Phase::Standing
                    } else {
                        Phase::Searching
                    };
                    self.show_led(
                        if ports.is_empty() {
                            led::TORSO
                        } else {
                            led::TORSO_HALF
                        },
                        out,
                    );
                    self.set_phase(
                        now,
                        next,
                        format!("verified: legs answer through ports {ports:?}"),
                    );
                }
                gait::HOLD
            }
            _ if attitude::needs_self_right(self.roll_deg) => {
                self.set_phase(
                    now,
                    Phase::SelfRighting,
                    format!("roll {:.0} deg: self-right to camera up", self.roll_deg),
                );
                gait::SELF_RIGHT
            }
            Phase::SelfRighting => {
                self.set_phase(
                    now,
                    Phase::Searching,
                    format!("roll {:.0} deg: camera up, search", self.roll_deg),
                );
                self.search(now)
            }
            Phase::BackingOff if self.backoff > 0 => {
                self.backoff -= 1;
                gait::REVERSE
            }
            Phase::BackingOff if self.ours() && self.target(now).is_some() => {
                self.set_phase(
                    now,
                    Phase::Approaching,
                    "backed off: try again, target in sight",
                );
                gait::HOLD
            }
            Phase::BackingOff => {
                self.set_phase(now, Phase::Searching, "backed off: look again");
                self.search(now)
            }
            Phase::Searching | Phase::Approaching | Phase::Docking => match self.target(now) {
                None if self.phase == Phase::Searching => self.search(now),
                None if self.phase == Phase::Docking => {
                    // Too close to see, or passed each other: keep docking until the timeout.
                    self.docking(now, &p, None, out)
                }
                None => {
                    // A torso with a leg in tow does not reverse: the leg follows the relayed
                    // code late, and reversing against it would pull the dock apart.
                    let towing = self.is_torso() && !self.docked_ports.is_empty();
                    if p.reverse_when_lost && !towing {
                        self.backoff = p.reverse_cycles * gait::ROWS as u32;
                        self.set_phase(
                            now,
                            Phase::BackingOff,
                            "target lost while approaching: reverse until seen again",
                        );
                        gait::REVERSE
                    } else {
                        self.set_phase(now, Phase::Searching, "target lost: search");
                        self.search(now)
                    }
                }
                Some((pattern, seen)) => {
                    let close = seen.close_at.is_some_and(|t| now.since(t) <= fresh_us(&p));
                    if close || self.phase == Phase::Docking {
                        if self.phase != Phase::Docking {
                            self.counters.attempts += 1;
                            self.attempt_started = Some(now);
                            self.last_blink = None;
                            self.set_phase(
                                now,
                                Phase::Docking,
                                format!(
                                    "camera: {} close enough ({}); docking gait, attempt {}",
                                    pattern_name(pattern),
                                    distance_text(seen.distance_m),
                                    self.counters.attempts
                                ),
                            );
                        }
                        self.docking(now, &p, Some(seen), out)
                    } else {
                        if self.phase != Phase::Approaching {
                            self.set_phase(
                                now,
                                Phase::Approaching,
                                format!(
                                    "saw {} at {} bearing {:.0} deg: approach",
                                    pattern_name(pattern),
                                    distance_text(seen.distance_m),
                                    seen.bearing_deg
                                ),
                            );
                        }
                        self.steer(&p, seen, gait::CRAWL)
                    }
                }
            },
        }
    }

    /// Turn toward the face bearing, else play `forward`.
    fn steer(&self, p: &SaeParams, seen: Seen, forward: u8) -> u8 {
        turn_toward(p, wrap_deg(seen.bearing_deg - self.face_bearing()), forward)
    }

    /// Sends `code` through `end_module` if the last such burst is `every_us` old: one timer
    /// for the torso's docking blinks (table 5.1) and its back face's blinks and probes.
    pub(super) fn burst_due(
        &mut self,
        now: SimTime,
        every_us: u64,
        end_module: Option<NodeId>,
        code: u8,
        out: &mut Vec<Output>,
    ) {
        if let Some(end_module) = end_module
            && self.last_blink.is_none_or(|t| now.since(t) >= every_us)
        {
            self.last_blink = Some(now);
            self.counters.relays_sent += 1;
            self.send(Message::RelayCommand { end_module, code }, out);
        }
    }

    fn docking(
        &mut self,
        now: SimTime,
        p: &SaeParams,
        seen: Option<Seen>,
        out: &mut Vec<Output>,
    ) -> u8 {
        let started = self.attempt_started.unwrap_or(now);
        if now.since(started) >= p.dock_timeout_us {
            self.counters.failed_attempts += 1;
            self.events.push(SaeEvent::AttemptFailed {
                sim_s: now.as_secs_f64(),
                attempt: self.counters.attempts,
            });
            self.attempt_started = None;
            let towing = self.is_torso() && !self.docked_ports.is_empty();
            // Ours backs off a little more after each failed try (and keeps its target)
            // instead of a fixed retreat and a new search.
            let cycles = if self.ours() {
                (1 + self.counters.failed_attempts).min(p.reverse_cycles.max(1))
            } else {
                p.reverse_cycles
            };
            self.backoff = if towing {
                0
            } else {
                cycles * gait::ROWS as u32
            };
            self.set_phase(
                now,
                Phase::BackingOff,
                format!(
                    "no IR confirmation in {:.0} s: back off and try again",
                    p.dock_timeout_us as f64 / 1e6
                ),
            );
            // Ours with a leg in tow holds: one reverse step the leg follows late strains the
            // dock, and the strain of a few failed attempts adds up to pulling it apart.
            return if self.ours() && towing {
                gait::HOLD
            } else {
                gait::REVERSE
            };
        }
        // Table 5.1: the torso searches for the connection, its end module blinking 0x04.
        if self.is_torso() {
            let front = self.front;
            self.burst_due(
                now,
                BLINK_EVERY_US,
                front,
                relay_code::BLINK_VIRTUAL_ID,
                out,
            );
        }
        match seen {
            Some(s) => self.steer(p, s, gait::DOCK),
            None => gait::DOCK,
        }
    }

    /// Rotate in place a random number of steps, then hold still a pattern period to look.
    fn search(&mut self, now: SimTime) -> u8 {
        if self.phase != Phase::Searching {
            self.set_phase(now, Phase::Searching, "no target in sight: search");
        }
        if self.search_turns > 0 {
            self.search_turns -= 1;
            return if self.search_left {
                gait::TURN_LEFT_10
            } else {
                gait::TURN_RIGHT_10
            };
        }
        if self.search_look > 0 {
            self.search_look -= 1;
            return gait::HOLD;
        }
        let period = led::BITS as u64 * self.config.params.frame_period_us;
        if self.ours() {
            // A sweep, not a random walk: always the same way round, one and a half fields
            // of view between looks, so every bearing passes the camera within one revolution
            // (the random search's back-and-forth revisits the same arc). The camera decodes
            // while turning slowly too, so the looks need not even meet (seeds 1 and 1001,
            // 200 trials each: three quarters of the field 194 and 200 of 200, medians 150 s
            // and 159 s; a whole one 198 and 200, 154 s and 154 s; one and a half 200 and
            // 199, 148 s and 154 s).
            let p = &self.config.params;
            let per_step = p.turn_cycle_deg / gait::ROWS as f64;
            self.search_turns = ((1.5 * p.camera_fov_deg / per_step).round() as u32).max(1);
            self.search_look = period.div_ceil(timing::GAIT_STEP_US) as u32 + 1;
            return gait::HOLD;
        }
        let max = self.config.params.search_turn_cycles.max(1) as u64 * gait::ROWS as u64;
        self.search_turns = 1 + self.rng.below(max) as u32;
        self.search_left = self.rng.chance(0.5);
        // One pattern period still: the camera decodes 8 frames.
        self.search_look = period.div_ceil(timing::GAIT_STEP_US) as u32 + 1;
        gait::HOLD
    }
}

fn pattern_name(pattern: u8) -> &'static str {
    match pattern {
        led::TORSO => "the torso",
        led::TORSO_HALF => "the half-assembled torso",
        led::LEFT => "the left leg",
        led::RIGHT => "the right leg",
        _ => "a cluster",
    }
}

pub(super) fn distance_text(d: Option<f64>) -> String {
    match d {
        Some(m) => format!("{m:.2} m"),
        None => "far".into(),
    }
}
