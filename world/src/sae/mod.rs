//! Self-reassembly's floor (dissertation chapter 5): three (or five) clusters as rigid bodies.
//!
//! CONTRACT (filled in by the world's SAE implementation; the types and signatures here are
//! what the simulation, the world process, the camera and the launcher build on):
//!
//! * a cluster is four modules in a chain (module 1 at the back, module 4, the end module, at
//!   the front), a camera box (camera, LED, accelerometer) at its centre looking along its
//!   heading, and four magnet faces: ports 3 and 5 of module 4 (front, normals
//!   +-`face_normal_deg`) and of module 1 (back, normals 180 -+ `face_normal_deg`);
//! * it moves by the gaits its modules actually play: each module's `Actuation` of an SAE gait
//!   code is a quarter of the cluster's motion for that step (a docked group moves as one body,
//!   each module a share of the group); slip is seeded;
//! * two free faces of different clusters within the snap window dock: the bodies snap face to
//!   face, IR flows between exactly those two ports, and the docks are links of the truth;
//! * `kick` breaks every inter-cluster dock and throws the clusters (seeded);
//! * each camera gets a [`CameraFrame`] every `frame_period_us`: LED blobs of the other
//!   clusters in its field of view (occlusion, per-camera gain and bias, noise, false blobs),
//!   and the accelerometer's pitch and roll.
//!
//! Choices the implementation makes (where the seed and the contract leave room):
//!
//! * geometry is nalgebra's: each cluster is one `Isometry2` ([`body`]), a face a local
//!   isometry (centre + outward normal), a dock one rigid transform ([`dock`]);
//! * the magnets act after every actuation (any code, HOLD included) and at setup: faces placed
//!   inside the snap window start docked; the nearest pair docks first; the group that just
//!   moved is the one pulled home. A dock record names the lower cluster index's face as `a`;
//! * the assembled robot has the left leg's module-4 **port 5** on T4 port 3 and the right
//!   leg's module-4 **port 3** on T4 port 5 (the legs splay symmetrically; table 5.1's leg hears
//!   T4 on its port 5); a five-cluster robot's hind legs mirror them on T1 (hind-left port 3
//!   on T1 port 3, hind-right port 5 on T1 port 5). A head-on approach with the centres on one line docks a same-numbered
//!   pair instead (3 on 3 or 5 on 5): 3-on-5 normals are `2 * face_normal_deg` from opposite;
//! * CRAWL / REVERSE / DOCK push along the acting module's own cluster axis, WALK along the
//!   torso's, turns rotate the group about its clusters' mean position; a stand-up share is
//!   `90 / stand_cycles` per cycle spread over every module of the group;
//! * "standing" (what `stood_s` marks and `walked_m` counts in) is the torso's pitch in the
//!   upright band (45, 135) with every leg docked directly to it (two on its front faces; a
//!   five-cluster robot's hind legs on its back faces);
//! * a kick throws each cluster away from its group's centre (+-45 degrees of jitter; a free
//!   cluster in a random direction), the torso half as far; it lands pitch 0 and camera-up
//!   45%, on either side 25% each, on its back 5%;
//! * `Undock(c)` sets `c` down twice the snap distance clear of its partners (else the next
//!   step would re-dock it), and a robot that was standing falls flat (pitch 0);
//! * a camera on its side (|roll| > 45) or covered sees no blob, false ones included; clusters
//!   of one docked group do not see each other; frame `k` is due at `k * frame_period_us`,
//!   carries `seq = k` and LED bit `k % 8`; an idle world renders at most 50 overdue frames;
//! * each concern (motion, views, kicks, scatter, camera calibration) has its own seeded
//!   stream, so rendering more frames does not change where a kick throws the clusters.

pub mod body;
pub mod dock;
pub mod view;

use std::collections::BTreeMap;

use nalgebra::{Isometry2, Point2, Translation2, Vector2};
use serde::{Deserialize, Serialize};

use bus::rng::Rng;
use bus::sae::{CameraFrame, Role, SaeParams, attitude, gait, led};
pub use bus::sae::{ClusterTruth, DockRecord, FloorFaults, PathSample, SaeFault, SaeTruth};
use bus::{ModuleAddr, SimTime};

use crate::ground::Link;
use body::{Body, FaceSlot, gauss, rot_deg, thrown_roll};

/// One cluster as the run starts.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ClusterSetup {
    /// 0 = torso, 1 = left leg, 2 = right leg (3, 4: the extra legs of a five-cluster robot).
    pub index: u8,
    pub role: Role,
    /// Node ids of modules 1..=4 of the chain (module 4 is the end module with the front faces).
    pub modules: [ModuleAddr; 4],
    pub x: f64,
    pub y: f64,
    pub heading_deg: f64,
    /// Resting roll (0 = camera up; +-90 on a side; 180 on its back) and pitch.
    pub roll_deg: f64,
    pub pitch_deg: f64,
}

/// The SAE part of a world's setup.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SaeSetup {
    pub params: SaeParams,
    pub clusters: Vec<ClusterSetup>,
    /// The run starts assembled: the legs docked to the torso's front faces (left leg on port
    /// 3 of T4, right leg on port 5), the robot standing (the cluster poses of the legs are
    /// then derived from the torso's).
    pub assembled: bool,
}

/// Sim seconds between two periodic path samples (before any thinning).
const PATH_INTERVAL_S: f64 = 0.5;
/// At most this many path samples are kept: beyond it every other periodic row is dropped
/// and the interval doubles, so a long run keeps its whole path at a coarser grain.
const PATH_MAX_SAMPLES: usize = 20_000;
/// A world that was not run for a long time renders at most this many overdue frames (the
/// cameras would drop older ones anyway; a backlog must not stall the world).
const MAX_FRAME_BACKLOG: u64 = 50;

/// Salts of the floor's independent random streams: each concern draws from its own stream,
/// so adding a camera frame does not change where a kick throws the clusters.
const SALT_MOTION: u64 = 0x5AE0_0001;
const SALT_VIEW: u64 = 0x5AE0_0002;
const SALT_KICK: u64 = 0x5AE0_0003;
const SALT_SCATTER: u64 = 0x5AE0_0004;
const SALT_CAMERA: u64 = 0x5AE0_0005;

/// One face of one cluster: (position in the cluster list, which face).
type Face = (usize, FaceSlot);

/// A dock that holds now: which faces (body position in the cluster list, face) and its
/// record in the history.
#[derive(Clone, Copy, Debug)]
struct Joint {
    record: usize,
    a: Face,
    b: Face,
    /// Reverse module-steps of `a`'s cluster minus those of `b`'s since the dock formed: one
    /// side crawling backwards while the other holds pulls the magnets apart.
    strain: i32,
}

impl Joint {
    fn involves(&self, c: usize) -> bool {
        self.a.0 == c || self.b.0 == c
    }
}

/// One row of the path: every cluster's position at one instant.
#[derive(Clone, Debug)]
struct PathRow {
    sim_s: f64,
    /// The periodic slot (multiples of [`PATH_INTERVAL_S`]); None for a sample taken at a dock.
    slot: Option<u64>,
    xy: Vec<(u8, f64, f64)>,
}

/// The SAE floor's state machine (see the module doc).
pub struct Clusters {
    /// Clusters pulled off by an `undock` fault, in order.
    undocked: Vec<u8>,
    setup: SaeSetup,
    seed: u64,
    bodies: Vec<Body>,
    node_cluster: BTreeMap<ModuleAddr, usize>,
    docks: Vec<DockRecord>,
    joints: Vec<Joint>,
    kicks: Vec<(f64, f64)>,
    stood_s: Option<f64>,
    walked_m: f64,
    /// The torso is upright with both legs docked (the state `stood_s` marks the start of).
    standing: bool,
    path: Vec<PathRow>,
    /// Periodic path samples are taken at slots that are multiples of `2^path_thin`.
    path_thin: u32,
    next_path_slot: u64,
    /// Index of the next camera frame (frame k is due at `k * frame_period_us`).
    next_frame: u64,
    motion_rng: Rng,
    view_rng: Rng,
    kick_rng: Rng,
    scatter_rng: Rng,
}

/// Each camera's own gain and bias as the lab's calibration measured them (seed 5.4: "each
/// camera calibrated on its own"), in cluster order: the values the world draws for its
/// cameras, so a camera built with them corrects exactly what the world renders.
pub fn camera_calibrations(setup: &SaeSetup, seed: u64) -> Vec<(f64, f64)> {
    let p = &setup.params;
    let mut camera_rng = Rng::new(seed ^ SALT_CAMERA);
    setup
        .clusters
        .iter()
        .map(|_| {
            let gain = 1.0 + p.camera_gain_sd * gauss(&mut camera_rng);
            let bias = p.camera_bias_sd_px * gauss(&mut camera_rng);
            (gain, bias)
        })
        .collect()
}

impl Clusters {
    pub fn new(setup: &SaeSetup, seed: u64) -> Self {
        let calibrations = camera_calibrations(setup, seed);
        let bodies: Vec<Body> = setup
            .clusters
            .iter()
            .zip(&calibrations)
            .map(|(c, (gain, bias_px))| Body {
                index: c.index,
                role: c.role,
                modules: c.modules,
                pose: Isometry2::new(Vector2::new(c.x, c.y), c.heading_deg.to_radians()),
                roll_deg: c.roll_deg,
                pitch_deg: c.pitch_deg,
                led: led::of_cluster(c.index),
                led_dead: false,
                blind: false,
                // Drawn once per camera, in cluster order: the same seed, the same cameras.
                gain: *gain,
                bias_px: *bias_px,
                self_right_shares: 0,
            })
            .collect();
        let node_cluster = bodies
            .iter()
            .enumerate()
            .flat_map(|(i, b)| b.modules.map(|m| (m, i)))
            .collect();
        let mut c = Clusters {
            undocked: Vec::new(),
            setup: setup.clone(),
            seed,
            bodies,
            node_cluster,
            docks: Vec::new(),
            joints: Vec::new(),
            kicks: Vec::new(),
            stood_s: None,
            walked_m: 0.0,
            standing: false,
            path: Vec::new(),
            path_thin: 0,
            next_path_slot: 0,
            next_frame: 0,
            motion_rng: Rng::new(seed ^ SALT_MOTION),
            view_rng: Rng::new(seed ^ SALT_VIEW),
            kick_rng: Rng::new(seed ^ SALT_KICK),
            scatter_rng: Rng::new(seed ^ SALT_SCATTER),
        };
        if setup.assembled {
            c.assemble();
        }
        // Faces placed within the snap window by the scenario are docked from the start (the
        // magnets do not wait for a gait).
        c.check_docks(SimTime::ZERO, &[]);
        c.update_standing(SimTime::ZERO);
        c
    }

    /// The assembled robot (fig 5.4): the left leg's module-4 port 5 face on T4 port 3, the
    /// right leg's module-4 port 3 face on T4 port 5. With the faces' normals at
    /// +-`face_normal_deg` this splays the legs symmetrically (a V behind the torso's front),
    /// and it is the pairing the seed's table 5.1 shows (the leg hears T4 on its port 5).
    /// A five-cluster robot adds the hind legs on T1 as the front legs' mirror image across
    /// the torso's waist: the hind-left leg's module-4 port 3 on T1 port 3, the hind-right's
    /// port 5 on T1 port 5 (a mirror turns a port-5 face into a port-3 one).
    fn assemble(&mut self) {
        let p = self.setup.params.clone();
        let Some(t) = self.torso() else { return };
        let [front3, front5, back3, back5] = FaceSlot::ALL;
        let legs = [
            (Role::Left, front3, front5),
            (Role::Right, front5, front3),
            (Role::HindLeft, back3, front3),
            (Role::HindRight, back5, front5),
        ];
        self.bodies[t].pitch_deg = 90.0;
        self.bodies[t].roll_deg = 0.0;
        for (role, torso_face, leg_face) in legs {
            let Some(l) = self.bodies.iter().position(|b| b.role == role) else {
                continue;
            };
            let pose = dock::docked_pose(&self.bodies[t].pose, torso_face, leg_face, &p);
            let leg = &mut self.bodies[l];
            leg.pose = pose;
            leg.pitch_deg = 90.0;
            leg.roll_deg = 0.0;
            self.join(SimTime::ZERO, (t, torso_face), (l, leg_face));
        }
        self.standing = self.is_standing();
        if self.standing {
            self.stood_s = Some(0.0);
        }
    }

    pub fn params(&self) -> &SaeParams {
        &self.setup.params
    }

    /// The seed the floor's randomness is drawn from.
    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// Which cluster module `node` belongs to.
    pub fn cluster_of(&self, node: ModuleAddr) -> Option<u8> {
        self.node_cluster.get(&node).map(|i| self.bodies[*i].index)
    }

    /// The in-cluster chain links (port 7 of module i touches port 1 of module i + 1).
    pub fn chain_links(&self) -> Vec<Link> {
        self.setup
            .clusters
            .iter()
            .flat_map(|c| {
                c.modules.windows(2).map(|w| Link {
                    a: (w[0], 7),
                    b: (w[1], 1),
                })
            })
            .collect()
    }

    /// The inter-cluster links that hold now (one per current dock).
    pub fn dock_links(&self) -> Vec<Link> {
        self.joints
            .iter()
            .map(|j| {
                let r = &self.docks[j.record];
                Link { a: r.a, b: r.b }
            })
            .collect()
    }

    /// The torso upright with every leg docked to it.
    pub fn standing(&self) -> bool {
        self.standing
    }

    /// Module `from` played `step` of SAE gait `code`. Returns true when the docks changed
    /// (the world then rebuilds which port touches which).
    pub fn actuate(&mut self, now: SimTime, from: ModuleAddr, code: u8, step: u16) -> bool {
        self.sample_path(now, false);
        let Some(&c) = self.node_cluster.get(&from) else {
            return false;
        };
        let mut unsnapped = false;
        if code == gait::REVERSE && !self.bodies[c].on_side() {
            let limit =
                (self.setup.params.unsnap_reverse_cycles * 4.0 * gait::ROWS as f64).ceil() as i32;
            for j in self.joints.iter_mut().filter(|j| j.involves(c)) {
                j.strain += if j.a.0 == c { 1 } else { -1 };
            }
            let before = self.joints.len();
            self.break_joints(now, |j| j.strain.abs() >= limit.max(1));
            unsnapped = self.joints.len() != before;
            if unsnapped {
                // Pulled off: the reversing cluster backs out of the magnets' reach, or the
                // next step would snap it right back.
                let (reach, _) = self.setup.params.snap_window();
                let group = self.group_of(c);
                let dir = self.bodies[c].pose.rotation * Vector2::x();
                self.translate(&group, -dir * (2.0 * reach));
            }
        }
        let group = self.group_of(c);
        let p = &self.setup.params;
        // One module's share of one step of the gait: a group of n clusters has 4n modules
        // pushing, so a full cycle by all of them moves it by one cycle's distance.
        let share = 1.0 / (4.0 * group.len() as f64) / gait::ROWS as f64;
        let torso = self.torso();
        let torso_in_group = torso.is_some_and(|t| group.contains(&t));
        match code {
            gait::CRAWL | gait::REVERSE | gait::DOCK if !self.bodies[c].on_side() => {
                let cycle = match code {
                    gait::CRAWL => p.crawl_cycle_m,
                    gait::REVERSE => -p.crawl_cycle_m,
                    _ => p.dock_cycle_m,
                };
                let dist = cycle * share * self.slip();
                // The module pushes along its own cluster's axis; a docked group's members
                // push along theirs, and the group moves by the sum.
                let dir = self.bodies[c].pose.rotation * Vector2::x();
                self.translate(&group, dir * dist);
            }
            gait::TURN_LEFT_10 | gait::TURN_RIGHT_10 if !self.bodies[c].on_side() => {
                let sign = if code == gait::TURN_LEFT_10 {
                    1.0
                } else {
                    -1.0
                };
                let angle = sign * p.turn_cycle_deg * share * self.slip();
                self.rotate(&group, angle);
            }
            gait::SELF_RIGHT if step % gait::ROWS == gait::ROWS - 1 => {
                // The roll is one motion of the whole cluster: it happens (or not) once the
                // last row of the cycle has been played by all four of its modules.
                let success = p.self_right_success;
                let b = &mut self.bodies[c];
                b.self_right_shares += 1;
                if b.self_right_shares >= 4 {
                    b.self_right_shares = 0;
                    if b.on_side() && self.motion_rng.chance(success) {
                        self.bodies[c].roll_deg = 0.0;
                    }
                }
            }
            gait::STAND_UP if torso_in_group && self.legs_docked() => {
                let rise = 90.0 / p.stand_cycles as f64 * share;
                for &m in &group {
                    let b = &mut self.bodies[m];
                    b.pitch_deg = (b.pitch_deg + rise).min(90.0);
                }
            }
            gait::WALK
                if torso.is_some_and(|t| {
                    torso_in_group && attitude::upright(self.bodies[t].pitch_deg)
                }) =>
            {
                let t = torso.unwrap_or(c);
                let dist = p.walk_cycle_m * share * self.slip();
                let dir = self.bodies[t].pose.rotation * Vector2::x();
                self.translate(&group, dir * dist);
            }
            // HOLD, unknown codes (chapter 4's 0xA5..), a gait the attitude forbids: no motion.
            _ => {}
        }
        let changed = self.check_docks(now, &group);
        self.update_standing(now);
        changed || unsnapped
    }

    /// Camera box `cluster` shows LED pattern `pattern` from now on (0 = dark).
    pub fn set_led(&mut self, _now: SimTime, cluster: u8, pattern: u8) {
        if let Some(b) = self.bodies.iter_mut().find(|b| b.index == cluster) {
            b.led = pattern;
        }
    }

    /// The kick: every inter-cluster dock breaks and the clusters fly. Returns true when docks
    /// changed.
    pub fn kick(&mut self, now: SimTime, strength: f64) -> bool {
        self.sample_path(now, false);
        let strength = strength.max(0.0);
        let labels = self.group_labels();
        // Each group's centre before the blow: the clusters fly away from it.
        let centres: Vec<Point2<f64>> = labels
            .iter()
            .map(|l| {
                let members: Vec<usize> = (0..self.bodies.len())
                    .filter(|i| labels[*i] == *l)
                    .collect();
                self.centroid(&members)
            })
            .collect();
        let changed = !self.joints.is_empty();
        self.break_joints(now, |_| true);
        let torso = self.torso();
        let kick_m = self.setup.params.kick_distance_m;
        for (i, centre) in centres.into_iter().enumerate() {
            let rng = &mut self.kick_rng;
            let here = self.bodies[i].centre();
            let away = here - centre;
            let jitter = (rng.unit() - 0.5) * std::f64::consts::FRAC_PI_2;
            let dir = if away.norm() > 1e-9 {
                away.y.atan2(away.x) + jitter
            } else {
                rng.unit() * std::f64::consts::TAU
            };
            // The torso takes the blow in its middle and is heavier to throw: half as far.
            let scale = if Some(i) == torso { 0.5 } else { 1.0 };
            let dist = (0.5 + rng.unit()) * kick_m * strength * scale;
            let heading = rng.unit() * std::f64::consts::TAU;
            let roll = thrown_roll(rng);
            let to = here + Vector2::new(dir.cos(), dir.sin()) * dist;
            let b = &mut self.bodies[i];
            b.pose = Isometry2::new(to.coords, heading);
            b.pitch_deg = 0.0;
            b.roll_deg = roll;
            b.self_right_shares = 0;
        }
        self.kicks.push((now.as_secs_f64(), strength));
        self.update_standing(now);
        changed
    }

    /// A fault of the floor; returns true when docks changed.
    pub fn fault(&mut self, now: SimTime, fault: SaeFault) -> bool {
        let pos = |c: u8| self.bodies.iter().position(|b| b.index == c);
        match fault {
            SaeFault::CameraBlind(c) => {
                if let Some(i) = pos(c) {
                    self.bodies[i].blind = true;
                }
                false
            }
            SaeFault::LedDead(c) => {
                if let Some(i) = pos(c) {
                    self.bodies[i].led_dead = true;
                }
                false
            }
            SaeFault::Undock(c) => {
                let Some(i) = pos(c) else { return false };
                if !self.undocked.contains(&c) {
                    self.undocked.push(c);
                }
                self.sample_path(now, false);
                self.undock(now, i)
            }
        }
    }

    /// Pulls cluster `i` off everything it is docked to. The person sets it down clear of the
    /// magnets (twice the snap distance away), or the next step would dock it right back;
    /// a robot that was standing falls flat.
    fn undock(&mut self, now: SimTime, i: usize) -> bool {
        let partners: Vec<usize> = self
            .joints
            .iter()
            .filter(|j| j.involves(i))
            .map(|j| if j.a.0 == i { j.b.0 } else { j.a.0 })
            .collect();
        if partners.is_empty() {
            return false;
        }
        let group = self.group_of(i);
        let fell = self.standing;
        let from = self.centroid(&partners);
        self.break_joints(now, |j| j.involves(i));
        let here = self.bodies[i].centre();
        let away = here - from;
        let dir = if away.norm() > 1e-9 {
            away.normalize()
        } else {
            -(self.bodies[i].pose.rotation * Vector2::x())
        };
        let clear = 2.0 * self.setup.params.snap_window().0;
        self.bodies[i].pose.translation.vector += dir * clear;
        if fell {
            for m in group {
                self.bodies[m].pitch_deg = 0.0;
            }
        }
        self.update_standing(now);
        true
    }

    /// The floor faults in force (blind cameras, dead LEDs) and the clusters ever pulled off
    /// by `undock`, for the judge's causes.
    pub fn faults(&self) -> FloorFaults {
        FloorFaults {
            blind: self
                .bodies
                .iter()
                .filter(|b| b.blind)
                .map(|b| b.index)
                .collect(),
            led_dead: self
                .bodies
                .iter()
                .filter(|b| b.led_dead)
                .map(|b| b.index)
                .collect(),
            undocked: self.undocked.clone(),
        }
    }

    /// Undoes camera-blind and led-dead faults.
    pub fn heal(&mut self) {
        for b in &mut self.bodies {
            b.blind = false;
            b.led_dead = false;
        }
    }

    /// The faces near (within `ir_scatter_range_m`) the undocked face `(node, port)` that an IR
    /// byte from it reaches by scatter this time (seeded coin per face).
    pub fn scatter(&mut self, node: ModuleAddr, port: u8) -> Vec<(ModuleAddr, u8)> {
        let Some(&c) = self.node_cluster.get(&node) else {
            return Vec::new();
        };
        let Some(slot) = self.bodies[c].slot_of(node, port) else {
            return Vec::new();
        };
        if self.docked(c, slot) {
            return Vec::new();
        }
        let p = &self.setup.params;
        let src = self.bodies[c].face_world(slot, p).translation.vector;
        let mut out = Vec::new();
        for (j, b) in self.bodies.iter().enumerate() {
            if j == c {
                continue;
            }
            for s in FaceSlot::ALL {
                if self.docked(j, s) {
                    continue;
                }
                let d = (b.face_world(s, p).translation.vector - src).norm();
                if d < p.ir_scatter_range_m && self.scatter_rng.chance(p.ir_scatter) {
                    out.push((b.face_node(s), s.port));
                }
            }
        }
        out
    }

    /// The next camera frame due.
    pub fn next_deadline(&self) -> Option<SimTime> {
        if self.bodies.is_empty() {
            return None;
        }
        Some(SimTime(
            self.next_frame
                .saturating_mul(self.setup.params.frame_period_us),
        ))
    }

    /// Renders every camera frame due by `now`: (cluster index, frame).
    pub fn run(&mut self, now: SimTime, out: &mut Vec<(u8, CameraFrame)>) {
        self.sample_path(now, false);
        if self.bodies.is_empty() {
            return;
        }
        let period = self.setup.params.frame_period_us.max(1);
        let due = now.micros() / period;
        if self.next_frame > due {
            return;
        }
        self.next_frame = self.next_frame.max(due.saturating_sub(MAX_FRAME_BACKLOG));
        let labels = self.group_labels();
        while self.next_frame <= due {
            let k = self.next_frame;
            for cam in 0..self.bodies.len() {
                let same: Vec<bool> = labels.iter().map(|l| *l == labels[cam]).collect();
                let frame = view::render(
                    &self.bodies,
                    cam,
                    &same,
                    k,
                    &self.setup.params,
                    &mut self.view_rng,
                );
                out.push((self.bodies[cam].index, frame));
            }
            self.next_frame += 1;
        }
    }

    /// The truth for the judge and the views.
    pub fn truth(&self) -> SaeTruth {
        SaeTruth {
            clusters: self
                .bodies
                .iter()
                .map(|b| ClusterTruth {
                    index: b.index,
                    role: b.role,
                    x: b.pose.translation.x,
                    y: b.pose.translation.y,
                    heading_deg: b.heading_deg(),
                    pitch_deg: b.pitch_deg,
                    roll_deg: b.roll_deg,
                })
                .collect(),
            docks: self.docks.clone(),
            kicks: self.kicks.clone(),
            stood_s: self.stood_s,
            walked_m: self.walked_m,
            torso: self.torso_index(),
            path: self
                .path
                .iter()
                .flat_map(|r| {
                    r.xy.iter().map(|(cluster, x, y)| PathSample {
                        sim_s: r.sim_s,
                        cluster: *cluster,
                        x: *x,
                        y: *y,
                    })
                })
                .collect(),
        }
    }

    // ---- internals ----

    /// The torso is a body, not a name: the cluster with two other clusters docked to both of
    /// its front faces (whatever role its software claims); before any such assembly, the
    /// scenario's torso.
    fn torso(&self) -> Option<usize> {
        (0..self.bodies.len())
            .find(|c| self.partners(*c, true).len() >= 2)
            .or_else(|| self.bodies.iter().position(|b| b.role == Role::Torso))
    }

    /// The clusters docked to cluster `c`'s two front faces, or to any of its four faces when
    /// `front_only` is false (distinct).
    fn partners(&self, c: usize, front_only: bool) -> Vec<usize> {
        let mut partners: Vec<usize> = self
            .joints
            .iter()
            .filter_map(|j| {
                if j.a.0 == c && (j.a.1.front || !front_only) {
                    Some(j.b.0)
                } else if j.b.0 == c && (j.b.1.front || !front_only) {
                    Some(j.a.0)
                } else {
                    None
                }
            })
            .collect();
        partners.sort_unstable();
        partners.dedup();
        partners
    }

    /// Every leg is docked to the torso: two on its front faces (three clusters), and with
    /// five clusters the other two on its faces as well (the back ones, the front being
    /// taken).
    fn legs_docked(&self) -> bool {
        let legs = self.bodies.len().saturating_sub(1);
        self.torso().is_some_and(|t| {
            self.partners(t, true).len() >= 2 && self.partners(t, false).len() >= legs
        })
    }

    /// The torso's cluster index now (the judge's reference).
    pub fn torso_index(&self) -> Option<u8> {
        self.torso().map(|t| self.bodies[t].index)
    }

    fn is_standing(&self) -> bool {
        self.torso()
            .is_some_and(|t| attitude::upright(self.bodies[t].pitch_deg))
            && self.legs_docked()
    }

    /// Marks the moment the robot (re)stands: `stood_s` is then, `walked_m` counts from 0.
    fn update_standing(&mut self, now: SimTime) {
        let standing = self.is_standing();
        if standing && !self.standing {
            self.stood_s = Some(now.as_secs_f64());
            self.walked_m = 0.0;
        }
        self.standing = standing;
    }

    /// The relative slip of one step: `1 + slip * N(0, 1)`, never negative (a slipping foot
    /// does not push backwards).
    fn slip(&mut self) -> f64 {
        (1.0 + self.setup.params.slip * gauss(&mut self.motion_rng)).max(0.0)
    }

    fn docked(&self, c: usize, slot: FaceSlot) -> bool {
        self.joints
            .iter()
            .any(|j| j.a == (c, slot) || j.b == (c, slot))
    }

    /// A group label per cluster (the smallest member's position): clusters joined by docks,
    /// directly or through others, share one.
    fn group_labels(&self) -> Vec<usize> {
        let mut label: Vec<usize> = (0..self.bodies.len()).collect();
        // A handful of clusters: relax until nothing changes.
        loop {
            let mut moved = false;
            for j in &self.joints {
                let l = label[j.a.0].min(label[j.b.0]);
                for e in [j.a.0, j.b.0] {
                    if label[e] != l {
                        label[e] = l;
                        moved = true;
                    }
                }
            }
            if !moved {
                return label;
            }
        }
    }

    fn group_of(&self, c: usize) -> Vec<usize> {
        let labels = self.group_labels();
        (0..self.bodies.len())
            .filter(|i| labels[*i] == labels[c])
            .collect()
    }

    fn centroid(&self, members: &[usize]) -> Point2<f64> {
        let sum: Vector2<f64> = members
            .iter()
            .map(|m| self.bodies[*m].pose.translation.vector)
            .sum();
        Point2::from(sum / members.len().max(1) as f64)
    }

    /// Applies one rigid motion to every member of a group (members keep their relative
    /// poses) and counts the torso's travel while the robot stands.
    fn move_group(&mut self, group: &[usize], t: Isometry2<f64>) {
        let torso = self.torso();
        let before = torso.map(|t| self.bodies[t].centre());
        for &m in group {
            let b = &mut self.bodies[m];
            b.pose = t * b.pose;
        }
        if let (Some(ti), Some(before)) = (torso, before)
            && self.standing
            && group.contains(&ti)
        {
            self.walked_m += (self.bodies[ti].centre() - before).norm();
        }
    }

    fn translate(&mut self, group: &[usize], by: Vector2<f64>) {
        self.move_group(
            group,
            Isometry2::from_parts(Translation2::from(by), Default::default()),
        );
    }

    /// Rotates a group in place about its centre (the clusters' mean position).
    fn rotate(&mut self, group: &[usize], deg: f64) {
        let c = self.centroid(group).coords;
        let t = Isometry2::from_parts(Translation2::from(c), rot_deg(deg))
            * Isometry2::from_parts(Translation2::from(-c), Default::default());
        self.move_group(group, t);
    }

    /// Records a new dock between two faces (already coincident).
    fn join(&mut self, now: SimTime, x: Face, y: Face) {
        // The record names the lower cluster index first (the torso's face, when it is one).
        let (a, b) = if self.bodies[x.0].index <= self.bodies[y.0].index {
            (x, y)
        } else {
            (y, x)
        };
        let face = |f: Face| (self.bodies[f.0].face_node(f.1), f.1.port);
        self.docks.push(DockRecord {
            sim_s: now.as_secs_f64(),
            a: face(a),
            b: face(b),
            clusters: (self.bodies[a.0].index, self.bodies[b.0].index),
            ended_s: None,
        });
        self.joints.push(Joint {
            record: self.docks.len() - 1,
            a,
            b,
            strain: 0,
        });
    }

    fn break_joints(&mut self, now: SimTime, which: impl Fn(&Joint) -> bool) {
        let s = now.as_secs_f64();
        let docks = &mut self.docks;
        self.joints.retain(|j| {
            if which(j) {
                docks[j.record].ended_s = Some(s);
                false
            } else {
                true
            }
        });
    }

    /// The magnets: while some pair of free faces of different groups is inside the snap
    /// window, the nearest such pair docks. The group that just moved (`moving`) is the one
    /// pulled home; for a pair it is not part of, the group of the pair's second face is.
    /// Returns true when a dock formed.
    fn check_docks(&mut self, now: SimTime, moving: &[usize]) -> bool {
        let mut changed = false;
        // Every iteration joins two groups, so this ends after fewer rounds than clusters.
        loop {
            let labels = self.group_labels();
            let p = &self.setup.params;
            let mut best: Option<(f64, Face, Face)> = None;
            for i in 0..self.bodies.len() {
                for j in i + 1..self.bodies.len() {
                    if labels[i] == labels[j] {
                        continue;
                    }
                    for sa in FaceSlot::ALL {
                        if self.docked(i, sa) {
                            continue;
                        }
                        let fa = self.bodies[i].face_world(sa, p);
                        for sb in FaceSlot::ALL {
                            if self.docked(j, sb) {
                                continue;
                            }
                            let fb = self.bodies[j].face_world(sb, p);
                            if dock::within(&fa, &fb, p) {
                                let d = dock::gap(&fa, &fb).0;
                                if best.is_none_or(|(bd, _, _)| d < bd) {
                                    best = Some((d, (i, sa), (j, sb)));
                                }
                            }
                        }
                    }
                }
            }
            let Some((_, x, y)) = best else { break };
            let (mover, anchor) = if moving.contains(&x.0) {
                (x, y)
            } else {
                (y, x)
            };
            let mf = self.bodies[mover.0].face_world(mover.1, p);
            let af = self.bodies[anchor.0].face_world(anchor.1, p);
            let t = dock::snap(&mf, &af);
            let group = self.group_of(mover.0);
            self.move_group(&group, t);
            self.join(now, x, y);
            self.sample_path(now, true);
            changed = true;
        }
        changed
    }

    /// Samples every cluster's position: at each periodic slot (`dock` false) and at every
    /// dock (`dock` true). Keeps the path under [`PATH_MAX_SAMPLES`] by thinning.
    fn sample_path(&mut self, now: SimTime, dock: bool) {
        let t = now.as_secs_f64();
        let step = 1u64 << self.path_thin;
        let slot = if dock {
            None
        } else {
            if t + 1e-9 < self.next_path_slot as f64 * PATH_INTERVAL_S {
                return;
            }
            let here = (t / PATH_INTERVAL_S + 1e-9).floor() as u64;
            let slot = here - here % step;
            self.next_path_slot = slot + step;
            Some(slot)
        };
        self.path.push(PathRow {
            sim_s: t,
            slot,
            xy: self
                .bodies
                .iter()
                .map(|b| (b.index, b.pose.translation.x, b.pose.translation.y))
                .collect(),
        });
        let n = self.bodies.len().max(1);
        while self.path.len() * n > PATH_MAX_SAMPLES {
            self.path_thin += 1;
            let keep = 1u64 << self.path_thin;
            let before = self.path.len();
            self.path.retain(|r| r.slot.is_none_or(|s| s % keep == 0));
            if self.path.len() == before {
                // Only dock samples left to thin (a pathological run): drop every other one.
                let mut odd = false;
                self.path.retain(|_| {
                    odd = !odd;
                    odd
                });
            }
            self.next_path_slot = self.next_path_slot.div_ceil(keep) * keep;
        }
    }
}

#[cfg(test)]
mod tests;
