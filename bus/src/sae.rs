//! Self-reassembly after explosion (dissertation chapter 5): the values every SAE actor shares.
//!
//! * [`SaeParams`]: the one parameter set of the chapter's physical system and controller.
//!   Every constant the seed leaves open (camera resolution and frame rate, blink codes,
//!   thresholds, gait step sizes, face geometry, snap tolerances, noise) is a field here with
//!   its chosen default; a scenario's `[sae]` table overrides any of them by name. The world,
//!   the camera and the controllers all read their constants from this one value.
//! * [`calibration`]: the seed's fig 5.6 pixels-vs-distance curve and its inverse on the branch
//!   where the pixel count falls with distance.
//! * [`CameraFrame`] / [`Blob`]: what the world renders for a camera each frame period.
//! * [`led`]: each cluster's blink pattern (8 bits, one per frame), and the torso's second one.
//! * [`gait`]: the SAE gait codes 0x0B..=0xFF of section 5.3 ("Stand Up" = 0x15, "Turn Right
//!   10 degrees" = 0x22 are the seed's; the others are ours).

use serde::{Deserialize, Serialize};

/// Which role a cluster plays in the assembled robot: fig 5.4's torso and two legs on the
/// torso's front faces, and the two hind legs on its back faces of the five-cluster quadruped
/// the seed planned (5.5) and never built.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Role {
    Torso,
    Left,
    Right,
    HindLeft,
    HindRight,
}

impl Role {
    pub fn name(self) -> &'static str {
        match self {
            Role::Torso => "torso",
            Role::Left => "left",
            Role::Right => "right",
            Role::HindLeft => "hind-left",
            Role::HindRight => "hind-right",
        }
    }

    /// The prefix of the seed's module labels (T1-T4, L1-L4, R1-R4; cameras TC, LC, RC), and
    /// ours for the hind legs (HL1-HL4, HR1-HR4).
    pub fn prefix(self) -> &'static str {
        match self {
            Role::Torso => "T",
            Role::Left => "L",
            Role::Right => "R",
            Role::HindLeft => "HL",
            Role::HindRight => "HR",
        }
    }

    /// The role of cluster `index` (0 torso, 1 left, 2 right; 3 hind-left and 4 hind-right
    /// in a five-cluster robot).
    pub fn of_index(index: u8) -> Option<Role> {
        match index {
            0 => Some(Role::Torso),
            1 => Some(Role::Left),
            2 => Some(Role::Right),
            3 => Some(Role::HindLeft),
            4 => Some(Role::HindRight),
            _ => None,
        }
    }

    /// A leg docked on the torso's back faces.
    pub fn is_hind(self) -> bool {
        matches!(self, Role::HindLeft | Role::HindRight)
    }
}

impl std::str::FromStr for Role {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "torso" => Ok(Role::Torso),
            "left" => Ok(Role::Left),
            "right" => Ok(Role::Right),
            "hind-left" => Ok(Role::HindLeft),
            "hind-right" => Ok(Role::HindRight),
            other => Err(format!(
                "unknown role '{other}' (torso, left, right, hind-left or hind-right)"
            )),
        }
    }
}

/// The seed's fig 5.6 camera calibration: `P(x) = 212 ln x + 6.46 x + 1990 / x - 568`, pixels
/// seen blinking against distance `x`. The seed gives no unit for `x`; we read it as **feet**
/// (the range the curve covers, 1 to 7.6, is then 0.3 to 2.3 m, a lab floor). `P` falls with
/// `x` only below its minimum at `x = 7.618`; beyond it the fitted curve rises again, which no
/// camera does, so the camera inverts the falling branch only and reports any smaller blob as
/// "at least [`BRANCH_END_FT`]" away.
pub mod calibration {
    pub const A: f64 = 212.0;
    pub const B: f64 = 6.46;
    pub const C: f64 = 1990.0;
    pub const D: f64 = -568.0;
    /// Where `P'(x) = A/x + B - C/x^2` is zero: `x = (-A + sqrt(A^2 + 4 B C)) / (2 B)`.
    pub const BRANCH_END_FT: f64 = 7.618_226;
    /// Metres per unit of `x` (one foot).
    pub const METRES_PER_UNIT: f64 = 0.3048;

    /// Pixels of a blob at `x` feet (the fitted curve itself, any `x > 0`).
    pub fn pixels_at(x_ft: f64) -> f64 {
        A * x_ft.ln() + B * x_ft + C / x_ft + D
    }

    /// The pixel count at the end of the falling branch (about 172.9).
    pub fn branch_end_pixels() -> f64 {
        pixels_at(BRANCH_END_FT)
    }

    /// Distance in feet for a pixel count, on the falling branch: `None` when `pixels` is below
    /// the branch's end (farther than [`BRANCH_END_FT`]) or not finite. Bisection: the branch
    /// is monotone, 60 halvings reach f64 precision.
    pub fn distance_ft(pixels: f64) -> Option<f64> {
        if !pixels.is_finite() || pixels < branch_end_pixels() {
            return None;
        }
        let (mut lo, mut hi) = (1e-3_f64, BRANCH_END_FT);
        if pixels >= pixels_at(lo) {
            return Some(lo);
        }
        for _ in 0..60 {
            let mid = 0.5 * (lo + hi);
            if pixels_at(mid) > pixels {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        Some(0.5 * (lo + hi))
    }
}

/// LED blink patterns: 8 bits, bit `k` (low bit first) is the LED during frame `k` of the
/// pattern's period; the world lights the LED from the pattern and the shared clock. The codes
/// are pairwise distinct under every rotation (a camera starts watching at any phase), none is
/// a rotation of itself (no shorter period), and each has at least three lit and three dark
/// frames, so a one-frame ambient blob never completes one.
pub mod led {
    /// The torso before its first dock: "looking for a leg".
    pub const TORSO: u8 = 0b0001_0111;
    /// The torso after its first confirmed dock: "one leg on, ready for the next" (seed 5.3).
    pub const TORSO_HALF: u8 = 0b0011_0101;
    pub const LEFT: u8 = 0b0000_1011;
    pub const RIGHT: u8 = 0b0001_1011;
    /// Extra clusters of a five-cluster robot (index 3, 4).
    pub const EXTRA: [u8; 2] = [0b0010_0111, 0b0000_1101];

    /// Every pattern a camera knows, in cluster order (torso, left, right, extras), and the
    /// torso's second one.
    pub const ALL: [u8; 6] = [TORSO, LEFT, RIGHT, EXTRA[0], EXTRA[1], TORSO_HALF];

    /// Bits of a pattern period.
    pub const BITS: u32 = 8;

    /// `bits` is `pattern` read from some phase: true when they are rotations of each other.
    pub fn same_under_rotation(pattern: u8, bits: u8) -> bool {
        (0..BITS).any(|r| pattern.rotate_right(r) == bits)
    }

    /// Which known pattern an 8-frame history is, if any (the clusters' own patterns, the
    /// torso's second, and our controller's claim and calls).
    pub fn decode(bits: u8) -> Option<u8> {
        ALL.into_iter()
            .chain(CLAIMS)
            .chain(CALLS.into_iter().flatten())
            .find(|p| same_under_rotation(*p, bits))
    }

    /// Our controller (identical software on every cluster): cluster `i` says "I am the
    /// torso" (before it calls anyone) with `CLAIMS[i]`, so a torso knows whom it sees.
    pub const CLAIMS: [u8; 5] = [
        0b0000_0111,
        0b0011_0111,
        0b0011_1011,
        0b0011_1101,
        0b0101_1011,
    ];
    /// Our controller's torso calling cluster `i` to its face on port 3 (`CALLS[i][0]`) or
    /// port 5 (`CALLS[i][1]`): the LED tells that cluster where to dock (and the others to
    /// wait). Lyndon words of 8 bits with 3 to 5 lit, distinct from every other pattern.
    pub const CALLS: [[u8; 2]; 5] = [
        [0b0000_1111, 0b0001_0011],
        [0b0001_0101, 0b0001_1001],
        [0b0001_1101, 0b0001_1111],
        [0b0010_0101, 0b0010_1011],
        [0b0010_1101, 0b0010_1111],
    ];

    /// The call pattern for cluster `i` to the torso's face on `port` (3 or 5).
    pub fn call(i: u8, port: u8) -> Option<u8> {
        CALLS
            .get(i as usize)
            .map(|c| if port == 3 { c[0] } else { c[1] })
    }

    /// (cluster called, torso face port) of a call pattern.
    pub fn parse_call(pattern: u8) -> Option<(u8, u8)> {
        CALLS.iter().enumerate().find_map(|(i, c)| {
            if c[0] == pattern {
                Some((i as u8, 3))
            } else if c[1] == pattern {
                Some((i as u8, 5))
            } else {
                None
            }
        })
    }

    /// A torso's pattern of our controller (a claim or a call; the clusters' own patterns,
    /// the seed's torso pattern among them, are identities there).
    pub fn is_ours_torso(pattern: u8) -> bool {
        CLAIMS.contains(&pattern) || parse_call(pattern).is_some()
    }

    /// A torso's pattern of either controller (the seed's two, our claim and calls).
    pub fn is_torso(pattern: u8) -> bool {
        pattern == TORSO
            || pattern == TORSO_HALF
            || CLAIMS.contains(&pattern)
            || parse_call(pattern).is_some()
    }

    /// The pattern cluster `index` shows at start.
    pub fn of_cluster(index: u8) -> u8 {
        match index {
            0 => TORSO,
            1 => LEFT,
            2 => RIGHT,
            3 => EXTRA[0],
            _ => EXTRA[1],
        }
    }

    /// Which cluster shows `pattern` (the torso's two patterns are both cluster 0).
    pub fn cluster_of(pattern: u8) -> Option<u8> {
        match pattern {
            TORSO | TORSO_HALF => Some(0),
            LEFT => Some(1),
            RIGHT => Some(2),
            p if p == EXTRA[0] => Some(3),
            p if p == EXTRA[1] => Some(4),
            _ => None,
        }
    }
}

/// Our controller's shared sightings: a joined leg relays "I see a free cluster in sector
/// `s`" (bearing `s * 22.5 - 180` degrees in its own frame, 16 sectors) through the docked
/// faces as one relay code, `SIGHT_BASE + s` (seed 5.3's relay carries one byte).
///
/// `PROBE` is our controller's "who is docked to me?": a restarted controller, and the torso
/// checking its legs, blink it; a joined leg (or a probing neighbour) answers with the
/// virtual id. It is distinct from the docking blink (0x04) so a leg the torso already
/// confirmed can stop answering docking blinks: its answers scattered onto the torso's free
/// face were taken for the second leg.
pub mod hint {
    pub const PROBE: u8 = 0xF0;
    pub const SIGHT_BASE: u8 = 0xE0;
    pub const SECTORS: u8 = 16;
    pub const SECTOR_DEG: f64 = 360.0 / SECTORS as f64;

    pub fn sight(bearing_deg: f64) -> u8 {
        let s = ((bearing_deg + 180.0) / SECTOR_DEG).round() as i64;
        SIGHT_BASE + s.rem_euclid(SECTORS as i64) as u8
    }

    /// The bearing of a sight code, if it is one.
    pub fn bearing(code: u8) -> Option<f64> {
        (SIGHT_BASE..SIGHT_BASE + SECTORS)
            .contains(&code)
            .then(|| (code - SIGHT_BASE) as f64 * SECTOR_DEG - 180.0)
    }
}

/// SAE gait codes (seed 5.3: `0xzz`, 0x0B..=0xFF, select a gait; an end module relays them over
/// IR unchanged). "Stand Up" 0x15 and "Turn Right 10 degrees" 0x22 are the seed's; the rest are
/// chosen here. 0x08, 0x09, 0x0A are the relay commands of [`crate::catalog::relay_code`].
pub mod gait {
    /// Hold still (no motion).
    pub const HOLD: u8 = 0x0B;
    /// Stand the assembled robot up (seed).
    pub const STAND_UP: u8 = 0x15;
    /// Turn left in place, 10 degrees per gait cycle.
    pub const TURN_LEFT_10: u8 = 0x21;
    /// Turn right in place, 10 degrees per gait cycle (seed).
    pub const TURN_RIGHT_10: u8 = 0x22;
    /// Crawl forward (the cluster's inchworm on the floor).
    pub const CRAWL: u8 = 0x30;
    /// Crawl backward (the seed's "reverse motions until clusters are detected again").
    pub const REVERSE: u8 = 0x31;
    /// The delicate docking gait: a short, slow crawl forward (seed 5.4).
    pub const DOCK: u8 = 0x32;
    /// Roll back onto the camera-up side (the L7 module's self-righting gait).
    pub const SELF_RIGHT: u8 = 0x40;
    /// Bipedal walk of the assembled, standing robot.
    pub const WALK: u8 = 0x50;

    pub const ALL: [(u8, &str); 9] = [
        (HOLD, "hold"),
        (STAND_UP, "stand-up"),
        (TURN_LEFT_10, "turn-left-10"),
        (TURN_RIGHT_10, "turn-right-10"),
        (CRAWL, "crawl"),
        (REVERSE, "reverse"),
        (DOCK, "dock"),
        (SELF_RIGHT, "self-right"),
        (WALK, "walk"),
    ];

    /// Steps (rows) of one cycle of every SAE gait.
    pub const ROWS: u16 = 4;

    pub fn name(code: u8) -> Option<&'static str> {
        ALL.iter().find(|(c, _)| *c == code).map(|(_, n)| *n)
    }

    pub fn describe(code: u8) -> String {
        name(code)
            .map(str::to_string)
            .unwrap_or_else(|| format!("{code:#04x}"))
    }
}

/// A fault of the SAE floor, carried out by the world (healed by `heal`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum SaeFault {
    /// Camera `c`'s lens is covered: its frames show no blob.
    CameraBlind(u8),
    /// Cluster `c`'s LED is dead: it never lights.
    LedDead(u8),
    /// Every dock of cluster `c` comes apart (a person pulls it off).
    Undock(u8),
}

/// One dock (two magnet faces together).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DockRecord {
    pub sim_s: f64,
    /// (node, port) of each face.
    pub a: (crate::ModuleAddr, u8),
    pub b: (crate::ModuleAddr, u8),
    /// Cluster indices of `a` and `b`.
    pub clusters: (u8, u8),
    /// When it came apart (a kick, an undock), if it did.
    pub ended_s: Option<f64>,
}

/// A cluster's truth now.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ClusterTruth {
    pub index: u8,
    pub role: Role,
    pub x: f64,
    pub y: f64,
    pub heading_deg: f64,
    pub pitch_deg: f64,
    pub roll_deg: f64,
}

/// One sample of the floor paths (for `ckbot plot`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PathSample {
    pub sim_s: f64,
    pub cluster: u8,
    pub x: f64,
    pub y: f64,
}

/// Everything the judge and the views need from the SAE floor's truth.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SaeTruth {
    pub clusters: Vec<ClusterTruth>,
    /// Every dock so far, in order.
    pub docks: Vec<DockRecord>,
    /// Sim seconds and strength of every kick.
    pub kicks: Vec<(f64, f64)>,
    /// When the torso last became upright with both legs docked (the stand-up done).
    pub stood_s: Option<f64>,
    /// How far the torso moved while upright with both legs docked since it last stood up.
    pub walked_m: f64,
    /// The torso's cluster: the one with two clusters on its front faces (else the
    /// scenario's torso).
    #[serde(default)]
    pub torso: Option<u8>,
    /// The floor paths, one sample per cluster every half sim second (and at every dock).
    pub path: Vec<PathSample>,
}

impl SaeTruth {
    /// Docks that hold now.
    pub fn current_docks(&self) -> impl Iterator<Item = &DockRecord> {
        self.docks.iter().filter(|d| d.ended_s.is_none())
    }
}

/// Faults of the floor as the judge reads them.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct FloorFaults {
    pub blind: Vec<u8>,
    pub led_dead: Vec<u8>,
    pub undocked: Vec<u8>,
}

/// One lit blob a camera frame shows.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Blob {
    /// Pixels seen lit (the blob's size).
    pub pixels: u16,
    /// Column of the blob's centre, pixels from the image centre (left positive).
    pub column: i16,
}

/// One frame the world renders for a camera: lit blobs and the accelerometer's reading.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CameraFrame {
    /// Frame number since the camera's process started watching (the world's count).
    pub seq: u32,
    pub blobs: Vec<Blob>,
    /// Accelerometer pitch and roll, centidegrees, with the sensor's noise.
    pub pitch_cdeg: i16,
    pub roll_cdeg: i16,
}

/// Attitude bands of seed 5.4, degrees.
pub mod attitude {
    /// Upright (the assembled robot standing): pitch in (45, 135).
    pub fn upright(pitch_deg: f64) -> bool {
        pitch_deg > 45.0 && pitch_deg < 135.0
    }
    /// Lying flat ("pitch is about 0" selects the stand gait): pitch in (-45, 45).
    pub fn lying_flat(pitch_deg: f64) -> bool {
        pitch_deg > -45.0 && pitch_deg < 45.0
    }
    /// On its side or back: self-right while roll < -45 or > 45.
    pub fn needs_self_right(roll_deg: f64) -> bool {
        !(-45.0..=45.0).contains(&roll_deg)
    }
}

/// Which controller the clusters run.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ControllerKind {
    /// The seed's fig 5.7: fixed roles (torso, left, right) per cluster, the torso leads.
    #[default]
    Seed,
    /// Ours (the seed's "next step", 5.5): identical software on every cluster, roles chosen
    /// at run time, shared sightings, backed-off retries, recovery from a restart.
    Ours,
}

/// Every constant of the SAE system the seed leaves open, with the values chosen here. Lengths
/// in metres, angles in degrees, times in sim microseconds, probabilities in 0..=1.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SaeParams {
    // --- camera (seed: fisheye, "almost 120 degrees") ---
    /// Horizontal field of view.
    pub camera_fov_deg: f64,
    /// Image width in pixels (columns run from -width/2 to +width/2).
    pub camera_width_px: u16,
    /// Frame period (10 frames a second; the LED changes one pattern bit per frame).
    pub frame_period_us: u64,
    /// The smallest blob the camera's threshold keeps.
    pub blob_min_pixels: f64,
    /// Sd of the per-frame pixel count, relative.
    pub pixel_noise: f64,
    /// Per-camera gain (sd, relative) and bias (sd, pixels) the world draws for each camera from
    /// the seed: why "each camera calibrated on its own" mattered.
    pub camera_gain_sd: f64,
    pub camera_bias_sd_px: f64,
    /// Whether each camera knows its own gain and bias (seed 5.4's re-calibration fix).
    pub per_camera_calibration: bool,
    /// Chance per frame of an ambient-IR false blob (seed 5.4: before the IR filters).
    pub false_blob_rate: f64,
    /// Columns a blob may move between frames and still be the same track.
    pub track_tolerance_px: f64,
    /// Pattern periods that must agree before the camera decodes a blink pattern (1: the
    /// seed's camera; 2: the upgraded one of seed 5.5, which a lost frame never fools).
    pub decode_periods: u32,
    /// Frames a track may miss its blob before the camera reports the target lost.
    pub lost_after_frames: u32,
    /// `r_Threshold` of fig 5.7: closer than this the camera says "close enough for docking".
    pub close_enough_m: f64,
    /// Half the angular width a cluster's body covers for occlusion, degrees at 1 m.
    pub occlusion_halfwidth_m: f64,
    // --- accelerometer ---
    pub accel_noise_deg: f64,
    // --- bodies and faces ---
    /// Length of a cluster (four modules in a chain) along its heading.
    pub cluster_length_m: f64,
    /// Lateral offset of an end module's two magnet faces from the chain axis.
    pub face_offset_m: f64,
    /// Each face's normal, degrees from the cluster's heading (front faces +-this, back faces
    /// 180 -+ this).
    pub face_normal_deg: f64,
    /// Faces closer than this (and within the angle) snap together (the magnets pull).
    pub snap_distance_m: f64,
    pub snap_angle_deg: f64,
    /// Notch-and-groove faces (seed 5.4 fix): the snap window doubles.
    pub notch_and_groove: bool,
    /// A cluster crawling backwards this many cycles while its docked partner does not pulls
    /// the magnets apart (the bonds are "weak enough to disconnect upon impact", seed 5.2).
    pub unsnap_reverse_cycles: f64,
    /// Chance per byte that IR from a face reaches a near, undocked face (scatter).
    pub ir_scatter: f64,
    /// How near "near" is for scatter.
    pub ir_scatter_range_m: f64,
    // --- gaits (one cycle = [`gait::ROWS`] steps, one step per [`crate::catalog::timing::GAIT_STEP_US`]) ---
    /// Distance one crawl cycle moves a free cluster.
    pub crawl_cycle_m: f64,
    /// Distance one docking-gait cycle moves a free cluster.
    pub dock_cycle_m: f64,
    /// Rotation of one turn cycle (the seed's "Turn Right 10 degrees").
    pub turn_cycle_deg: f64,
    /// Sd of the motion of one cycle, relative (slip on the floor).
    pub slip: f64,
    /// Chance one self-right cycle rolls the cluster camera-up.
    pub self_right_success: f64,
    /// Stand-up cycles from lying flat to upright.
    pub stand_cycles: u32,
    /// Distance one walk cycle moves the assembled, standing robot.
    pub walk_cycle_m: f64,
    // --- kick ---
    /// Distance each leg cluster flies at strength 1 (uniform in [0.5, 1.5] times this).
    pub kick_distance_m: f64,
    // --- controller (fig 5.7) ---
    /// Bearing error (degrees) below which the controller crawls instead of turning.
    pub align_tolerance_deg: f64,
    /// How long a docking attempt waits for the IR confirmation before it backs off.
    pub dock_timeout_us: u64,
    /// Cycles of reverse after a failed attempt or a lost target.
    pub reverse_cycles: u32,
    /// Whether the controller reverses when the target is lost while approaching (seed 5.4 fix).
    pub reverse_when_lost: bool,
    /// Longest random in-place rotation of the search before looking again, in turn cycles.
    pub search_turn_cycles: u32,
    /// Walk cycles the assembled robot plays before the cycle counts as complete.
    pub walk_cycles: u32,
    /// The controller software on the clusters.
    pub controller: ControllerKind,
}

impl Default for SaeParams {
    fn default() -> Self {
        SaeParams {
            camera_fov_deg: 120.0,
            camera_width_px: 640,
            frame_period_us: 100_000,
            blob_min_pixels: 40.0,
            pixel_noise: 0.05,
            camera_gain_sd: 0.10,
            camera_bias_sd_px: 15.0,
            per_camera_calibration: true,
            false_blob_rate: 0.05,
            track_tolerance_px: 24.0,
            decode_periods: 1,
            lost_after_frames: 12,
            close_enough_m: 0.45,
            occlusion_halfwidth_m: 0.10,
            accel_noise_deg: 2.0,
            cluster_length_m: 0.26,
            face_offset_m: 0.03,
            face_normal_deg: 30.0,
            snap_distance_m: 0.05,
            snap_angle_deg: 20.0,
            notch_and_groove: true,
            unsnap_reverse_cycles: 1.0,
            ir_scatter: 0.005,
            ir_scatter_range_m: 0.20,
            crawl_cycle_m: 0.04,
            dock_cycle_m: 0.03,
            turn_cycle_deg: 10.0,
            slip: 0.10,
            self_right_success: 0.7,
            stand_cycles: 3,
            walk_cycle_m: 0.04,
            kick_distance_m: 1.0,
            align_tolerance_deg: 6.0,
            dock_timeout_us: 10_000_000,
            reverse_cycles: 3,
            reverse_when_lost: true,
            search_turn_cycles: 6,
            walk_cycles: 4,
            controller: ControllerKind::Seed,
        }
    }
}

impl SaeParams {
    /// The snap window actually in force (notch-and-groove faces guide a near miss home).
    pub fn snap_window(&self) -> (f64, f64) {
        if self.notch_and_groove {
            (self.snap_distance_m * 2.0, self.snap_angle_deg * 2.0)
        } else {
            (self.snap_distance_m, self.snap_angle_deg)
        }
    }

    /// Bearing of an image column (fisheye, equidistant: angle proportional to the column).
    pub fn bearing_of_column(&self, column: f64) -> f64 {
        column / (self.camera_width_px as f64 / 2.0) * (self.camera_fov_deg / 2.0)
    }

    /// The column a bearing maps to (the inverse of [`Self::bearing_of_column`]).
    pub fn column_of_bearing(&self, bearing_deg: f64) -> f64 {
        bearing_deg / (self.camera_fov_deg / 2.0) * (self.camera_width_px as f64 / 2.0)
    }

    /// Checks the values a scenario gave (finite, in range), naming the first bad field.
    pub fn validate(&self) -> Result<(), String> {
        let positive = [
            ("camera_fov_deg", self.camera_fov_deg),
            ("blob_min_pixels", self.blob_min_pixels),
            ("track_tolerance_px", self.track_tolerance_px),
            ("close_enough_m", self.close_enough_m),
            ("cluster_length_m", self.cluster_length_m),
            ("snap_distance_m", self.snap_distance_m),
            ("snap_angle_deg", self.snap_angle_deg),
            ("crawl_cycle_m", self.crawl_cycle_m),
            ("dock_cycle_m", self.dock_cycle_m),
            ("turn_cycle_deg", self.turn_cycle_deg),
            ("walk_cycle_m", self.walk_cycle_m),
            ("kick_distance_m", self.kick_distance_m),
            ("unsnap_reverse_cycles", self.unsnap_reverse_cycles),
            ("align_tolerance_deg", self.align_tolerance_deg),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("sae.{name} = {v} must be a positive number"));
            }
        }
        let unit = [
            ("pixel_noise", self.pixel_noise),
            ("camera_gain_sd", self.camera_gain_sd),
            ("false_blob_rate", self.false_blob_rate),
            ("ir_scatter", self.ir_scatter),
            ("slip", self.slip),
            ("self_right_success", self.self_right_success),
        ];
        for (name, v) in unit {
            if !(v.is_finite() && (0.0..=1.0).contains(&v)) {
                return Err(format!("sae.{name} = {v} must be in 0..=1"));
            }
        }
        let finite = [
            ("camera_bias_sd_px", self.camera_bias_sd_px),
            ("occlusion_halfwidth_m", self.occlusion_halfwidth_m),
            ("accel_noise_deg", self.accel_noise_deg),
            ("face_offset_m", self.face_offset_m),
            ("face_normal_deg", self.face_normal_deg),
            ("ir_scatter_range_m", self.ir_scatter_range_m),
        ];
        for (name, v) in finite {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("sae.{name} = {v} must be a number >= 0"));
            }
        }
        if self.camera_fov_deg >= 360.0 {
            return Err("sae.camera_fov_deg must be below 360".into());
        }
        if self.camera_width_px < 2 || self.frame_period_us == 0 {
            return Err("sae.camera_width_px must be >= 2 and sae.frame_period_us > 0".into());
        }
        if self.stand_cycles == 0 || self.lost_after_frames == 0 {
            return Err("sae.stand_cycles and sae.lost_after_frames must be >= 1".into());
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_calibration_branch_ends_at_the_curves_minimum() {
        let x = calibration::BRANCH_END_FT;
        let slope = calibration::A / x + calibration::B - calibration::C / (x * x);
        assert!(slope.abs() < 1e-3, "P'({x}) = {slope}");
        assert!((calibration::branch_end_pixels() - 172.9).abs() < 0.05);
    }

    #[test]
    fn distance_inverts_the_curve_on_the_falling_branch() {
        for x in [0.5, 1.0, 2.0, 3.5, 5.0, 7.0, 7.6] {
            let p = calibration::pixels_at(x);
            let back = calibration::distance_ft(p).unwrap();
            assert!((back - x).abs() < 1e-6, "{x} -> {p} -> {back}");
        }
        // Smaller than the branch's end: farther than the curve can say.
        assert_eq!(calibration::distance_ft(150.0), None);
        assert_eq!(calibration::distance_ft(f64::NAN), None);
        // The falling branch: more pixels is nearer.
        assert!(calibration::distance_ft(600.0) < calibration::distance_ft(300.0));
    }

    #[test]
    fn led_patterns_are_distinct_under_rotation_and_aperiodic() {
        let every: Vec<u8> = led::ALL
            .into_iter()
            .chain(led::CLAIMS)
            .chain(led::CALLS.into_iter().flatten())
            .collect();
        for (i, a) in every.iter().enumerate() {
            assert!(a.count_ones() >= 3 && a.count_ones() <= 5, "{a:#010b}");
            for r in 1..led::BITS {
                assert_ne!(a.rotate_right(r), *a, "{a:#010b} has a shorter period");
            }
            for b in &every[i + 1..] {
                assert!(!led::same_under_rotation(*a, *b), "{a:#010b} ~ {b:#010b}");
            }
            for r in 0..led::BITS {
                assert_eq!(led::decode(a.rotate_left(r)), Some(*a));
            }
        }
        assert_eq!(led::decode(0), None);
        assert_eq!(led::decode(0xFF), None);
    }

    #[test]
    fn attitude_bands_have_open_edges() {
        assert!(!attitude::upright(45.0) && attitude::upright(45.1));
        assert!(attitude::upright(134.9) && !attitude::upright(135.0));
        assert!(attitude::lying_flat(0.0) && !attitude::lying_flat(45.0));
        assert!(!attitude::lying_flat(-45.0) && attitude::lying_flat(-44.9));
        assert!(!attitude::needs_self_right(45.0) && attitude::needs_self_right(45.1));
        assert!(attitude::needs_self_right(-45.1) && !attitude::needs_self_right(-45.0));
    }

    #[test]
    fn gait_codes_are_in_the_seeds_range_and_named_once() {
        for (c, n) in gait::ALL {
            assert!(c >= 0x0B, "{n} = {c:#04x}");
            assert_eq!(gait::name(c), Some(n));
        }
        assert_eq!(gait::STAND_UP, 0x15);
        assert_eq!(gait::TURN_RIGHT_10, 0x22);
    }

    #[test]
    fn params_validate_and_name_the_bad_field() {
        assert_eq!(SaeParams::default().validate(), Ok(()));
        let bad = SaeParams {
            slip: 1.5,
            ..SaeParams::default()
        };
        assert!(bad.validate().unwrap_err().contains("sae.slip"));
        let p = SaeParams::default();
        assert!((p.bearing_of_column(p.column_of_bearing(33.0)) - 33.0).abs() < 1e-9);
        assert_eq!(p.bearing_of_column(320.0), 60.0);
    }
}
