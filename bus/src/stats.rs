//! Per-process counters, written to `<run>/stats/<name>.json` so the launcher can summarise a
//! run even for processes that were killed (the file is rewritten in place about every second,
//! see [`StatsWriter`]).
//!
//! The file is one [`ProcessStats`]: the counters every process has, then the part only its
//! role has ([`RoleStats`]: a wire's cut, the world's truth, a module's faults and gait, a
//! controller's discoveries), flattened into the same JSON object and tagged by `role`:
//!
//! ```json
//! { "name": "world", "pid": 4242, "frames_rx": 310, ..., "role": "world",
//!   "ir": { "ir_tx": 300, ... }, "shape": { "name": "Tee", "plugged": [18, 21], ... }, ... }
//! ```
//!
//! An enum rather than one `Option` per role: a process has exactly one role, and the type says
//! so (no stats file can claim to be a wire and a module). The types here are the file's schema,
//! written by the process shells from their state machines' state and read by the launcher,
//! the views and the tests; they name no actor crate's types, so a reader needs only `bus`.

use serde::{Deserialize, Serialize};
use std::collections::BTreeSet;
use std::path::Path;

use crate::NodeId;
use crate::wire::WireCounters;

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ProcessStats {
    /// The torn-read guard of a file rewritten in place ([`StatsWriter`]): the number of the
    /// write, first and last in the file (`write_seq_end`); a reader that finds them unequal
    /// read while a write was under way. 0 in a file written whole ([`ProcessStats::write_to`]).
    #[serde(default)]
    pub write_seq: u64,
    pub name: String,
    pub pid: u32,
    pub node_id: Option<u8>,
    pub virtual_id: Option<u8>,
    pub sim_s: f64,
    pub frames_tx: u64,
    pub frames_rx: u64,
    /// Samples the subscriber lost to overflow, found from gaps in the wire's sequence numbers.
    pub rx_dropped: u64,
    /// Wake-ups that found samples waiting on a channel whose listener had not fired (a
    /// notification deferred by its sender, or one iceoryx2 lost): read all the same, so a
    /// lost wake-up costs a delay, never the samples or the channel.
    #[serde(default)]
    pub rx_unnotified: u64,
    pub decode_errors: u64,
    /// Frames that decoded but are not catalog messages.
    pub unknown_messages: u64,
    pub ir_tx: u64,
    pub ir_rx: u64,
    pub servo_ticks: u64,
    /// Servo periods that passed without a tick (the process woke too late).
    pub servo_ticks_missed: u64,
    pub live_nodes: Vec<u8>,
    pub coordinator: Option<u8>,
    /// Sim time at which this process first saw the full expected membership.
    pub membership_complete_sim_s: Option<f64>,
    pub position_centideg: Option<i16>,
    /// This module's current vote (its last shared IR observation), by command name.
    #[serde(default)]
    pub vote: Option<String>,
    /// The decision it acts on.
    #[serde(default)]
    pub decision: Option<String>,
    /// The last gait step it played.
    #[serde(default)]
    pub gait_step: Option<u16>,
    /// Gait steps (Go steps, stop and limp too) this life played, and the sim time of the last:
    /// a walk that resumed after a restart shows as a count that grows again.
    #[serde(default)]
    pub steps: u64,
    #[serde(default)]
    pub last_step_sim_s: Option<f64>,
    /// Enthusiasm scale of the decision (1 outside that mode).
    #[serde(default)]
    pub scale: Option<f64>,
    /// Every decision it took, in order.
    #[serde(default)]
    pub decisions: Vec<DecisionStat>,
    /// Files this process could not write all of (a full disk): its bus recording, its log,
    /// this stats file. Empty while everything was written.
    #[serde(default)]
    pub unwritten: Vec<crate::appender::Unwritten>,
    /// The role's own part (and the `role` tag); `None` only before a process first wrote
    /// its stats (a reader's default for a missing file).
    #[serde(flatten, deserialize_with = "role_part")]
    pub role: Option<RoleStats>,
    /// See [`ProcessStats::write_seq`].
    #[serde(default)]
    pub write_seq_end: u64,
}

/// Reads the flattened role part strictly: serde reads a flattened `Option` that fails to
/// parse as `None`, which would make a malformed part look like a missing one.
fn role_part<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Option<RoleStats>, D::Error> {
    let rest = serde_json::Value::deserialize(d)?;
    if rest.get("role").is_none() {
        return Ok(None);
    }
    RoleStats::deserialize(&rest)
        .map(Some)
        .map_err(|e| serde::de::Error::custom(format!("role part: {e}")))
}

/// The part of the stats only one role has, tagged `"role": "wire" | "world" | "module" |
/// "submodule" | "camera"` in the file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "role", rename_all = "lowercase")]
pub enum RoleStats {
    Wire(WireStats),
    World(WorldStats),
    Module(ModuleStats),
    Submodule(SubmoduleStats),
    Camera(CameraStats),
    Bridge(BridgeStats),
}

impl RoleStats {
    /// The role word (`wire`, `world`, `module`, `submodule`), as the file's `role` tag.
    pub fn word(&self) -> &'static str {
        match self {
            RoleStats::Wire(_) => "wire",
            RoleStats::World(_) => "world",
            RoleStats::Module(_) => "module",
            RoleStats::Submodule(_) => "submodule",
            RoleStats::Camera(_) => "camera",
            RoleStats::Bridge(_) => "bridge",
        }
    }
}

/// A host's bridge of a run across hosts (`--hosts`): what it carried over Zenoh, counted at
/// the carrier (every crossing sample or notification is one frame there).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct BridgeStats {
    /// This host (0 is the launcher's).
    pub host: u8,
    /// Frames sent to the other hosts and taken from them (samples and notifications).
    pub frames_out: u64,
    pub frames_in: u64,
    /// Of those, notifications (event services).
    pub events_out: u64,
    pub events_in: u64,
    /// Frames the carrier failed to send (a Zenoh put that failed).
    pub send_errors: u64,
    /// Robot traffic not carried while partitioned, each way.
    pub partitioned_out: u64,
    pub partitioned_in: u64,
    /// Whether the bridge is partitioned now, and how many partitions it has had.
    pub partitioned: bool,
    pub partitions: u64,
    /// Channels bridged (crossing services, both patterns) and channels held.
    pub channels_open: u64,
    pub services_held: u64,
    /// Other hosts' bridges this one has a Zenoh session with now, and how many times a
    /// session to one came up (the first time and every reconnect).
    pub peers: u64,
    pub peer_connects: u64,
    /// Discovery cycles run and those that failed; propagation cycles that failed.
    pub discoveries: u64,
    pub discovery_errors: u64,
    pub propagate_errors: u64,
    /// Wake-ups of the bridge's loop.
    pub wakeups: u64,
    /// Times it woke a channel's receivers after the link published samples from another
    /// host on it.
    #[serde(default)]
    pub wakes_after_samples: u64,
}

/// A CAN segment's wire.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct WireStats {
    /// What the segment carried (frames, arbitration, CRC errors, cut deliveries...).
    pub wire: WireCounters,
    /// Samples on its channels that were not what the channel carries.
    pub unexpected_bodies: u64,
    /// Control samples (cut windows, heal) it took.
    pub control_received: u64,
    /// The cut in force (`null` while the segment is whole).
    pub cut: Option<CutStats>,
    /// How acceptance filters routed the segment's frames.
    #[serde(default)]
    pub lanes: LaneStats,
}

/// What the wire's acceptance routing did ([`crate::acceptance::Lanes`]).
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct LaneStats {
    /// Receivers whose filter the wire holds.
    pub registered: u64,
    /// Filter registrations taken (a restarted module registers again).
    pub registrations: u64,
    /// Registrations refused (a filter that did not parse, a sender that is no module).
    pub refused: u64,
    /// Per id class (`0x000` .. `0x700`): what the class costs the segment.
    pub by_class: Vec<ClassLoad>,
}

/// One id class's share of a segment's traffic.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct ClassLoad {
    /// `0x000`, `0x100`, ... `0x700`.
    pub class: u16,
    /// Frames of the class the segment carried.
    pub frames: u64,
    /// Of them, on the shared fan-out (every receiver woken and reading it).
    pub shared: u64,
    /// Samples on personal lanes (one per receiver that took a frame only some take).
    pub personal: u64,
    /// Frames no registered receiver takes: the monitors' lane only.
    pub monitors_only: u64,
    /// Module deliveries the filters saved: receivers that did not get a frame the shared
    /// fan-out would have handed them.
    pub saved: u64,
}

/// The two sides of a cut, by node id (`b` empty: every node not in `a`).
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct CutStats {
    pub a: BTreeSet<NodeId>,
    pub b: BTreeSet<NodeId>,
}

/// The world: IR routing, the floor, the physical shape and its reconfigurations.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct WorldStats {
    pub ir: IrRouting,
    /// Boards, reception and the robot's pose (`null` for a topology-only world).
    pub floor: Option<FloorStats>,
    /// Control samples (board commands, jammer, faults, reconfigurations) it took.
    pub control_received: u64,
    /// The truth a discovered matrix is compared with.
    pub shape: ShapeStats,
    /// Every reconfiguration asked of it, carried out or refused, oldest first.
    pub reconfigurations: Vec<Reconfiguration>,
    /// How many of those it refused.
    pub reconfigure_errors: usize,
    /// The self-reassembly floor's truth and faults (chapter 5 runs only): what the
    /// launcher's judge reads.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sae: Option<Box<SaeFloorStats>>,
}

/// The SAE floor in the world's stats file.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SaeFloorStats {
    pub truth: crate::sae::SaeTruth,
    pub faults: crate::sae::FloorFaults,
    /// IR bytes that reached a near, undocked face by scatter.
    pub ir_scattered: u64,
}

/// Counters of the world's IR routing.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct IrRouting {
    pub ir_tx: u64,
    pub ir_delivered: u64,
    /// Blinks on ports that touch nothing.
    pub ir_into_air: u64,
    /// Blinks that reached a neighbour's broken receiver.
    pub ir_lost_broken: u64,
}

/// The floor: where the robot is, what the boards and the jammer send, how IR arrives.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct FloorStats {
    pub pose: PoseStats,
    /// The command the boards send now, by name.
    pub board_command: Option<String>,
    pub jammer: Option<String>,
    pub bursts: u64,
    /// Per module (ascending id), how the boards' bursts arrived. A list, not a map keyed by
    /// id: serde cannot read integer map keys back from a flattened part.
    pub reception: Vec<ReceptionStats>,
    /// Where the modules sit in the body and where the boards and the jammer stand: what
    /// `ckbot view` draws the floor from (a stats file of an older run has none).
    #[serde(default)]
    pub layout: FloorLayout,
}

/// The floor's fixed geometry as the scenario placed it (units of one module length).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct FloorLayout {
    /// Per module (ascending id), its place in the body frame.
    pub modules: Vec<BodyPlace>,
    pub boards: Vec<BoardPlace>,
    pub jammer: Option<JammerPlace>,
}

/// A module's place in the body frame (x along the torso, y to the left) and which way its
/// face ports look (as the scenario's `facing_deg` and `hanging` say).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct BodyPlace {
    pub node: crate::ModuleAddr,
    pub x: f64,
    pub y: f64,
    pub facing_deg: f64,
    pub hanging: bool,
}

/// A broadcaster board on the floor (world frame).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct BoardPlace {
    pub name: String,
    pub x: f64,
    pub y: f64,
}

/// The hand-held jammer: where it is held and how far it reaches (world frame).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct JammerPlace {
    pub x: f64,
    pub y: f64,
    pub range: f64,
}

/// The robot's pose on the floor.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PoseStats {
    pub x: f64,
    pub y: f64,
    pub heading_deg: f64,
}

/// Reception of the boards' bursts at one module.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct ReceptionStats {
    pub node: crate::ModuleAddr,
    /// Bursts in which at least one port got the byte right.
    pub correct: u64,
    /// Bursts in which a port got a wrong byte (and none the right one).
    pub misread: u64,
    /// Bursts that faced a port but were lost.
    pub missed: u64,
}

/// The physical shape right now.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct ShapeStats {
    /// The `.ckbot` ConfigName (or the scenario's name for hand-written topologies).
    pub name: String,
    /// 0 as the scenario starts; +1 per reconfiguration.
    pub epoch: u32,
    /// Node id playing each row of the configuration's matrix.
    pub node_ids: Vec<crate::ModuleAddr>,
    /// The plugged modules, ascending.
    pub plugged: Vec<crate::ModuleAddr>,
    /// `matrix_by_node_id[i][j]`: the port of the i-th plugged module touching the j-th.
    pub matrix_by_node_id: Vec<Vec<u8>>,
    /// Touching ports, `(node, port)` pairs.
    pub links: Vec<LinkStats>,
}

/// Two touching ports, each `[node, port]`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct LinkStats {
    pub a: (crate::ModuleAddr, u8),
    pub b: (crate::ModuleAddr, u8),
}

/// One reconfiguration the world was asked for.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Reconfiguration {
    pub sim_s: f64,
    pub name: String,
    /// The epoch reached (`null`: refused).
    pub epoch: Option<u32>,
    pub node_ids: Vec<crate::ModuleAddr>,
    pub powered_on: Vec<crate::ModuleAddr>,
    pub powered_off: Vec<crate::ModuleAddr>,
    /// Why it was refused.
    pub error: Option<String>,
}

/// One CKBot module: what the common counters do not say.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ModuleStats {
    /// CAN frames its acceptance filter kept from the state machine (most never reach it:
    /// the wire routes them away).
    #[serde(default)]
    pub frames_filtered: u64,
    pub coordinator_changes: u64,
    pub observations_shared: u64,
    pub go_sent: u64,
    /// IR bytes on a port the multiplexer was not listening to.
    pub ir_ignored: u64,
    pub limp: bool,
    pub servo_goal: i16,
    /// Received frames whose CRC-15 did not match (rejected).
    pub crc_errors: u64,
    /// Own frames lost to a `drop` fault.
    pub fault_dropped: u64,
    /// Own frames sent with a flipped bit by a `corrupt` fault.
    pub fault_corrupted: u64,
    /// Go steps withheld because this module hears too few of the swarm it knew.
    pub go_withheld: u64,
    /// Second-round vote-vector frames sent (two-thirds mode).
    pub vectors_sent: u64,
    pub second_round_decisions: u64,
    /// The faults it carries now.
    pub fault_drop_ppm: u32,
    pub fault_corrupt_ppm: u32,
    /// The command it reports instead of what it sees (`null`: honest).
    pub lie: Option<String>,
    /// Fault samples it took from its control channel.
    pub faults_applied: u64,
    /// Plugged into the robot's power and bus (a spare or a module a reconfiguration took out
    /// is not).
    pub powered: bool,
    pub discovery: DiscoveryStats,
    /// The downloaded gait column (`null` before a download).
    pub gait: Option<GaitStats>,
}

/// A module's part in discovery.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct DiscoveryStats {
    /// The epoch of its sightings (`null` before any discovery).
    pub epoch: Option<u8>,
    /// Who it saw through each port (0: nobody).
    pub sighted: Vec<NodeId>,
    pub counters: DiscoveryCounts,
}

/// What a module did for discovery.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct DiscoveryCounts {
    pub talks: u64,
    pub blinks: u64,
    pub listens: u64,
    pub sightings: u64,
    /// A second, different id through a port already sighted (kept: the first one).
    pub conflicts: u64,
    /// Bytes heard while listening that were not the expected talker's id.
    pub foreign: u64,
    pub reports: u64,
}

/// A downloaded gait, as the end-to-end tests compare it with the library's.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GaitStats {
    /// The library's gait number.
    pub number: u8,
    pub column: ColumnStats,
    pub playing: bool,
    pub started_sim_s: Option<f64>,
    /// Starts asked for before any column arrived.
    pub starts_without_column: u64,
}

/// One module's column of a gait table.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "lowercase")]
pub enum ColumnStats {
    /// `A sin(w t + phi)`: centidegrees, centiradians per second, centidegrees.
    Periodic {
        amplitude: i16,
        frequency_centirad: i16,
        phase: i16,
    },
    /// Keyframes spread evenly over the loop period (`null`: hold the last one).
    Fixed {
        rows: Vec<Option<i16>>,
        period_cs: u16,
    },
}

/// A cluster's submodule controller.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SubmoduleStats {
    /// What it is doing (`settling`, `rounds`, `reporting`, `idle`...).
    pub phase: String,
    /// Every (re)discovery, oldest first, also those of a predecessor that died.
    pub recognition: Vec<RecognitionEntry>,
    /// A self-reassembly controller's state (chapter 5 runs only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sae: Option<SaeControllerStats>,
}

/// A self-reassembly controller in the stats file.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SaeControllerStats {
    /// `torso`, `left` or `right`.
    pub role: String,
    /// The fig 5.7 phase now (`searching`, `docking`, `walking`...).
    pub phase: String,
    /// Torso: ports of its end module with a confirmed leg; leg: the port it joined by.
    pub docked_ports: Vec<u8>,
    /// Every phase change, dock and failed attempt, of every life, oldest first (the
    /// controller's `SaeEvent` as JSON objects with an `event` tag).
    pub events: Vec<serde_json::Value>,
    /// Steps played, relays sent, reports heard, attempts, docks confirmed.
    pub counters: serde_json::Value,
}

/// A cluster's smart camera box (seed 5.3).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct CameraStats {
    pub cluster: u8,
    /// The LED pattern it shows now.
    pub led: u8,
    /// Patterns a track decodes as now.
    pub seen: Vec<u8>,
    /// Tracks it follows now (decoded or not).
    pub tracks: usize,
    pub frames: u64,
    /// Frames the world numbered past the one expected (lost on the way).
    pub frames_skipped: u64,
    pub blobs: u64,
    pub sightings: u64,
    pub close_enough: u64,
    pub lost: u64,
    pub attitudes: u64,
    /// Tracks dropped without ever decoding (false blobs, ambient IR).
    pub false_tracks_dropped: u64,
    /// CAN frames that failed their CRC or are no catalog message.
    pub can_decode_errors: u64,
    pub led_changes: u64,
}

/// One (re)discovery, as `summary.json` lists it under `recognition`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct RecognitionEntry {
    pub epoch: u8,
    /// `sequential` (Algorithm 1 as the dissertation ran it) or `parallel`.
    pub plan: String,
    pub method: String,
    /// When the talk rounds started (after the module list settled).
    pub started_sim_s: f64,
    /// From the first talk round to the finished matrix.
    pub discovery_sim_s: f64,
    /// The modules, ascending: row i of `matrix` is `node_ids[i]`.
    pub node_ids: Vec<NodeId>,
    /// Entry (i, j): the port through which node_ids[i] sees node_ids[j].
    pub matrix: Vec<Vec<u8>>,
    /// Every sighting still missing or contradictory after the retries (empty = complete).
    pub missing_sightings: Vec<String>,
    pub matched: Option<String>,
    pub same_shape: Vec<String>,
    /// `mapping[i]`: the library module that node_ids[i] plays.
    pub mapping: Option<Vec<usize>>,
    /// Order of the robot's automorphism group (a decimal string: it can be huge).
    pub automorphisms: Option<String>,
    /// The gait number started (`null`: no match, or the entry has no gaits).
    pub gait: Option<u32>,
    pub talk_rounds: u32,
    pub retries: u32,
    /// CAN frames of the discovery itself.
    pub can_frames: u64,
    /// CAN frames of the gait download and its start.
    pub gait_frames: u64,
}

/// One decision of one module.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DecisionStat {
    pub command: String,
    pub decided_sim_s: f64,
    pub agreeing: usize,
    pub total: usize,
    /// The first Go step it played for this decision, and when.
    pub first_step: Option<u16>,
    pub first_step_sim_s: Option<f64>,
}

/// Spaces after the text of a stats file written whole, for the counters to grow into.
pub const STATS_SLACK: usize = 256;

/// How often [`ProcessStats::read_from`] reads a file again that a write was tearing.
pub const TORN_READ_RETRIES: u32 = 20;

/// A process's own stats file, rewritten in place every second.
///
/// Writing a new file and renaming it over the old one (what [`ProcessStats::write_to`] does)
/// cost an idle module most of its CPU: an `openat` that creates an inode and a `rename` that
/// makes ext4 flush the new file's blocks (its replace-by-rename heuristic), 16 times a second
/// for the quadruped. This writer keeps the file open and overwrites it from offset 0
/// (`pwrite`), with the text padded by spaces to the file's length (JSON allows trailing
/// white space): the file keeps one length, no tail to cut. A reader may meet a write under
/// way: the text then does not parse or its write numbers differ (the first and the last field
/// of the file, see [`ProcessStats::write_seq`]; both copies are written in file order, so a
/// read that overtakes the write sees a new head and an old tail), and
/// [`ProcessStats::read_from`] reads it again.
///
/// A text longer than the file is written whole, by temp file and rename, with
/// [`STATS_SLACK`] bytes of padding to grow into: growing a file is what a full disk can
/// refuse, and then the previous file stays as it was, as before. An overwrite within the
/// file's length needs no new blocks.
pub struct StatsWriter {
    path: std::path::PathBuf,
    /// The file as this writer last left it, and its length.
    file: Option<(std::fs::File, u64)>,
    seq: u64,
}

impl StatsWriter {
    pub fn new(path: &Path) -> Self {
        StatsWriter {
            path: path.to_path_buf(),
            file: None,
            seq: 0,
        }
    }

    pub fn write(&mut self, stats: &ProcessStats) -> std::io::Result<()> {
        use std::os::unix::fs::FileExt;
        self.seq += 1;
        let mut numbered = stats.clone();
        numbered.write_seq = self.seq;
        numbered.write_seq_end = self.seq;
        let mut bytes = serde_json::to_vec_pretty(&numbered).map_err(std::io::Error::other)?;
        if let Some((file, file_len)) = &mut self.file
            && bytes.len() as u64 <= *file_len
        {
            bytes.resize(*file_len as usize, b' ');
            match file.write_all_at(&bytes, 0) {
                Ok(()) => return Ok(()),
                // Opened again (and written whole) next time.
                Err(e) => {
                    self.file = None;
                    return Err(e);
                }
            }
        }
        bytes.resize(bytes.len() + STATS_SLACK, b' ');
        write_whole(&self.path, &bytes)?;
        let len = bytes.len() as u64;
        self.file = std::fs::OpenOptions::new()
            .write(true)
            .open(&self.path)
            .ok()
            .map(|f| (f, len));
        Ok(())
    }
}

/// Writes `bytes` as the file at `path` by temp file and rename (a reader never sees half of
/// it); a failure leaves the previous file as it was and no temp file behind. Stats files at
/// their first write, the run's clock file, the files a host's agent mirrors.
pub fn write_whole(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let tmp = path.with_extension("json.tmp");
    let written = std::fs::write(&tmp, bytes).and_then(|()| std::fs::rename(&tmp, path));
    if written.is_err() {
        // Half a temp file would hold space on the full disk and lie around afterwards.
        let _ = std::fs::remove_file(&tmp);
    }
    written
}

impl ProcessStats {
    /// Writes atomically (temp file + rename), so a reader never sees half a file. A failed
    /// write (a full disk) leaves the previous file as it was and no temp file behind.
    pub fn write_to(&self, path: &Path) -> std::io::Result<()> {
        let bytes = serde_json::to_vec_pretty(self).map_err(std::io::Error::other)?;
        write_whole(path, &bytes)
    }

    /// Reads a stats file. A read that met a write under way (it does not parse, or its two
    /// write numbers differ: see [`StatsWriter`]) is read again, up to [`TORN_READ_RETRIES`]
    /// times 1 ms apart; what still does not parse then is the error.
    pub fn read_from(path: &Path) -> std::io::Result<Self> {
        let mut attempt = 0;
        loop {
            let bytes = std::fs::read(path)?;
            let error = match serde_json::from_slice::<ProcessStats>(&bytes) {
                Ok(s) if s.write_seq == s.write_seq_end => return Ok(s),
                Ok(s) => std::io::Error::other(format!(
                    "{}: a write under way (write {} begun, {} ended)",
                    path.display(),
                    s.write_seq,
                    s.write_seq_end
                )),
                Err(e) => std::io::Error::other(e),
            };
            attempt += 1;
            if attempt > TORN_READ_RETRIES {
                return Err(error);
            }
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
    }

    /// The wire's part, if this is a wire's stats.
    pub fn wire(&self) -> Option<&WireStats> {
        match &self.role {
            Some(RoleStats::Wire(w)) => Some(w),
            _ => None,
        }
    }

    /// The world's part, if this is the world's stats.
    pub fn world(&self) -> Option<&WorldStats> {
        match &self.role {
            Some(RoleStats::World(w)) => Some(w),
            _ => None,
        }
    }

    /// The module's part, if this is a module's stats.
    pub fn module(&self) -> Option<&ModuleStats> {
        match &self.role {
            Some(RoleStats::Module(m)) => Some(m),
            _ => None,
        }
    }

    /// The camera's part, if this is a camera's stats.
    pub fn camera(&self) -> Option<&CameraStats> {
        match &self.role {
            Some(RoleStats::Camera(c)) => Some(c),
            _ => None,
        }
    }

    /// The controller's part, if this is a submodule controller's stats.
    pub fn submodule(&self) -> Option<&SubmoduleStats> {
        match &self.role {
            Some(RoleStats::Submodule(s)) => Some(s),
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn world_stats() -> ProcessStats {
        ProcessStats {
            name: "world".into(),
            pid: 7,
            frames_rx: 3,
            role: Some(RoleStats::World(WorldStats {
                shape: ShapeStats {
                    name: "Tee".into(),
                    plugged: vec![0x12.into(), 0x15.into()],
                    links: vec![LinkStats {
                        a: (0x12.into(), 1),
                        b: (0x15.into(), 3),
                    }],
                    ..Default::default()
                },
                reconfigurations: vec![Reconfiguration {
                    name: "Nope".into(),
                    error: Some("no configuration named 'Nope'".into()),
                    ..Default::default()
                }],
                reconfigure_errors: 1,
                floor: Some(FloorStats {
                    pose: PoseStats {
                        x: 0.25,
                        ..Default::default()
                    },
                    reception: vec![ReceptionStats {
                        node: 0x12.into(),
                        correct: 4,
                        ..Default::default()
                    }],
                    ..Default::default()
                }),
                ..Default::default()
            })),
            ..Default::default()
        }
    }

    #[test]
    fn the_role_part_sits_beside_the_common_counters_under_readable_names() {
        let v = serde_json::to_value(world_stats()).unwrap();
        assert_eq!(v["role"], "world");
        assert_eq!(v["frames_rx"], 3);
        assert_eq!(v["shape"]["plugged"], serde_json::json!(["0x12", "0x15"]));
        assert_eq!(v["shape"]["links"][0]["a"], serde_json::json!(["0x12", 1]));
        assert_eq!(v["reconfigure_errors"], 1);
        assert!(v.get("extra").is_none());
    }

    #[test]
    fn a_stats_file_round_trips_through_its_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("world.json");
        let s = world_stats();
        s.write_to(&path).unwrap();
        let back = ProcessStats::read_from(&path).unwrap();
        assert_eq!(back, s);
        assert_eq!(back.world().unwrap().shape.name, "Tee");
        assert!(back.module().is_none());
        let module = ProcessStats {
            role: Some(RoleStats::Module(ModuleStats {
                lie: Some("turn-right".into()),
                gait: Some(GaitStats {
                    number: 1,
                    column: ColumnStats::Fixed {
                        rows: vec![Some(5), None],
                        period_cs: 100,
                    },
                    playing: true,
                    started_sim_s: Some(2.5),
                    starts_without_column: 0,
                }),
                ..Default::default()
            })),
            ..Default::default()
        };
        module.write_to(&path).unwrap();
        let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
        assert_eq!(v["gait"]["column"]["type"], "fixed");
        assert_eq!(ProcessStats::read_from(&path).unwrap(), module);
    }

    #[test]
    fn a_role_part_that_does_not_parse_is_an_error_not_a_missing_part() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("wire-can0.json");
        let mut v = serde_json::to_value(ProcessStats {
            role: Some(RoleStats::Wire(WireStats::default())),
            ..Default::default()
        })
        .unwrap();
        v["control_received"] = serde_json::json!("many");
        std::fs::write(&path, v.to_string()).unwrap();
        let e = ProcessStats::read_from(&path).unwrap_err().to_string();
        assert!(e.contains("role part"), "{e}");
        // A file of a process that wrote no role part yet reads with none.
        let bare = serde_json::to_value(ProcessStats::default()).unwrap();
        assert!(bare.get("role").is_none());
        std::fs::write(&path, bare.to_string()).unwrap();
        assert_eq!(ProcessStats::read_from(&path).unwrap().role, None);
    }

    #[test]
    fn a_stats_writer_overwrites_in_place_pads_a_shorter_text_and_grows_by_rename() {
        use std::os::unix::fs::MetadataExt;
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("module-0x12.json");
        let mut w = StatsWriter::new(&path);
        let mut s = ProcessStats {
            name: "module-0x12".into(),
            frames_rx: 123_456,
            ..Default::default()
        };
        w.write(&s).unwrap();
        let inode = std::fs::metadata(&path).unwrap().ino();
        let back = ProcessStats::read_from(&path).unwrap();
        assert_eq!((back.write_seq, back.write_seq_end), (1, 1));
        assert_eq!(back.frames_rx, 123_456);
        let len = std::fs::metadata(&path).unwrap().len();
        // Shorter: the same file of the same length, the text padded (no old bytes after it).
        s.frames_rx = 7;
        w.write(&s).unwrap();
        assert_eq!(std::fs::metadata(&path).unwrap().ino(), inode, "in place");
        assert_eq!(std::fs::metadata(&path).unwrap().len(), len);
        let back = ProcessStats::read_from(&path).unwrap();
        assert_eq!((back.write_seq, back.frames_rx), (2, 7));
        // Longer than the file: written whole (a new file renamed over it).
        s.name = "a much longer name than before ".repeat(10);
        w.write(&s).unwrap();
        let back = ProcessStats::read_from(&path).unwrap();
        assert_eq!((back.write_seq, back.write_seq_end), (3, 3));
        assert_eq!(back.name, s.name);
        // And in place again after that.
        let inode = std::fs::metadata(&path).unwrap().ino();
        s.frames_rx = 8;
        w.write(&s).unwrap();
        assert_eq!(std::fs::metadata(&path).unwrap().ino(), inode);
        assert_eq!(ProcessStats::read_from(&path).unwrap().frames_rx, 8);
    }

    #[test]
    fn a_read_that_met_a_write_under_way_is_an_error_naming_both_write_numbers() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("wire-can0.json");
        // A new head and an old tail: what a read overtaking a write sees.
        let torn = ProcessStats {
            write_seq: 5,
            write_seq_end: 4,
            ..Default::default()
        };
        std::fs::write(&path, serde_json::to_vec_pretty(&torn).unwrap()).unwrap();
        let e = ProcessStats::read_from(&path).unwrap_err().to_string();
        assert!(e.contains("write 5 begun, 4 ended"), "{e}");
        // A new short text with the old one's tail after it does not parse either.
        let mut bytes = serde_json::to_vec_pretty(&ProcessStats::default()).unwrap();
        bytes.extend_from_slice(b"\n  \"frames_rx\": 9\n}");
        std::fs::write(&path, bytes).unwrap();
        assert!(ProcessStats::read_from(&path).is_err());
    }

    #[test]
    fn a_reader_racing_the_writer_never_gets_a_torn_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("module-0x15.json");
        let mut w = StatsWriter::new(&path);
        w.write(&ProcessStats {
            frames_rx: 1,
            ..Default::default()
        })
        .unwrap();
        let reader_path = path.clone();
        let reader = std::thread::spawn(move || {
            let mut last = 0;
            for _ in 0..2000 {
                let s = ProcessStats::read_from(&reader_path).expect("a whole file");
                // A counter that always equals the write number: a mix of two writes shows.
                assert_eq!(s.frames_rx, s.write_seq, "one write's text");
                assert!(s.write_seq >= last, "never an older file");
                last = s.write_seq;
            }
        });
        // Lengths that change both ways (digits and a list), so cuts and growth both happen.
        for i in 1..=3000u64 {
            let s = ProcessStats {
                frames_rx: i + 1,
                decisions: Vec::new(),
                name: "x".repeat((i % 7) as usize),
                ..Default::default()
            };
            w.write(&s).unwrap();
        }
        reader.join().unwrap();
    }

    #[test]
    fn a_failed_write_keeps_the_previous_file_and_leaves_no_temp_file() {
        let dir = std::env::temp_dir().join(format!("ckbot-stats-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("wire-can0.json");
        let first = ProcessStats {
            name: "wire-can0".into(),
            frames_tx: 7,
            ..Default::default()
        };
        first.write_to(&path).unwrap();
        // A folder where the file should go: the rename fails after the temp file was written.
        let blocked = dir.join("blocked.json");
        std::fs::create_dir_all(blocked.join("inside")).unwrap();
        assert!(first.write_to(&blocked).is_err());
        assert!(!dir.join("blocked.json.tmp").exists(), "temp file removed");
        // A disk that is full: the temp file cannot be written.
        let full = Path::new("/dev/full");
        if full.exists() {
            let tmp_is_full = dir.join("full.json.tmp");
            std::os::unix::fs::symlink(full, &tmp_is_full).unwrap();
            assert!(first.write_to(&dir.join("full.json")).is_err());
            assert!(!dir.join("full.json").exists());
            assert!(!tmp_is_full.exists(), "temp file removed");
        }
        assert_eq!(ProcessStats::read_from(&path).unwrap(), first);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
