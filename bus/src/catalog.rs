//! The message catalog: every CAN id and every protocol constant, in one place.
//!
//! Ids follow the Robotics Bus layout the real CKBot Python library uses: an 11-bit id is a
//! message class in the top three bits ORed with the node id in the low byte, so the bus
//! itself says who a frame concerns and lower classes win arbitration (NMT before commands
//! before sensor data ... before heartbeats).

use crate::frame::{CanFrame, NodeId};

/// Message classes (bits 8..=10 of the CAN id).
/// The CAN CRC-15 generator x^15 + x^14 + x^10 + x^8 + x^7 + x^4 + x^3 + 1 (ISO 11898-1),
/// computed over id, DLC and data bits as a CAN controller does; a receiver rejects a frame
/// whose CRC does not match and counts a `crc_error`.
pub const CAN_CRC15_POLY: u16 = 0x4599;

pub mod class {
    /// Network management, addressed to a node (0x000 | node).
    pub const NMT: u16 = 0x000;
    /// Commands to a node (0x100 | target).
    pub const COMMAND: u16 = 0x100;
    /// Sensor data from a node (0x200 | sender).
    pub const SENSOR: u16 = 0x200;
    /// IR observations and IR <-> CAN relay (0x300 | sender), seed section 5.3.
    pub const IR_RELAY: u16 = 0x300;
    /// Neighbour (IR sighting) data (0x400 | sender).
    pub const NEIGHBOUR: u16 = 0x400;
    /// Object dictionary request / response.
    pub const DICT_REQUEST: u16 = 0x500;
    pub const DICT_RESPONSE: u16 = 0x600;
    /// Heartbeat (0x700 | sender), once per second.
    pub const HEARTBEAT: u16 = 0x700;
    /// Mask that selects the class bits of an id.
    pub const MASK: u16 = 0x700;
}

/// First data byte of a COMMAND frame.
pub mod command_op {
    /// Set the servo goal: `[op, angle lo, angle hi]`, centidegrees, little endian.
    pub const SET_POSITION: u8 = 0x01;
    /// Discovery (seed Algorithm 1), controller -> the talker: "Talk on all ports", blink your
    /// own id on all 7 ports: `[op, epoch, dwells]` (for `dwells` IR port dwells).
    pub const TALK: u8 = 0x10;
    /// Discovery, controller -> each listener: "Listen on all ports", one port at a time for
    /// one dwell each: `[op, epoch, talker, dwells]` (talker 0 = whoever talks).
    pub const LISTEN: u8 = 0x11;
    /// Discovery, controller -> a module: "Give me all of your neighbor data": `[op, epoch]`.
    pub const REPORT: u8 = 0x12;
    /// Gait download, controller -> a module: its column of a periodic gait
    /// (ref = A sin(w t + phi)): `[op, gait, A lo, A hi, w lo, w hi, phi lo, phi hi]`,
    /// A and phi in centidegrees, w in centiradians per second.
    pub const GAIT_PERIODIC: u8 = 0x13;
    /// Gait download, controller -> a module: one keyframe of its column of a fixed gait:
    /// `[op, gait, row, rows, angle lo, angle hi, period lo, period hi]`, the angle in
    /// centidegrees, the loop period in centiseconds (rows spread evenly over it).
    pub const GAIT_KEYFRAME: u8 = 0x14;
    /// Controller -> its camera: show this LED blink pattern (`0` = dark): `[op, pattern]`.
    pub const SET_LED: u8 = 0x20;
}

/// First data byte of a SENSOR frame.
///
/// The chapter-4 vote frames (observation, vote vector, state) were IR_RELAY frames until the
/// self-reassembly relay of seed 5.3 took that class: its report `0x3yy : <byte> <port>` would
/// have read as an observation whenever the relayed byte was 0x01 (virtual id 1). They are
/// sensor data (what a module's IR receivers read), so they moved here, ops after POSITION.
pub mod sensor_op {
    /// Servo position report: `[op, angle lo, angle hi]`, centidegrees, little endian.
    pub const POSITION: u8 = 0x01;
    /// "I saw this byte on my IR receivers": `[op, byte]` (seed 4.4, the shared observation).
    pub const OBSERVATION: u8 = 0x02;
    /// Two-thirds mode, second round: "these modules vote `command` as I hold the votes":
    /// `[op, command, chunk, 5 bytes bitmap]`, bit `i` of chunk `k` = virtual id
    /// `40 k + i + 1` (in the sender's live view). A module sends one when its count first
    /// shows more than two thirds for a command (or stops showing it), ceil(n / 40) frames.
    pub const VOTE_VECTOR: u8 = 0x03;
    /// Virtual ids one VOTE_VECTOR frame carries (8 bytes - op, command, chunk).
    pub const VECTOR_IDS_PER_FRAME: usize = 40;
    /// State transfer on rejoin: "my decision is `command`, the last Go step I know is
    /// `step`": `[op, command]` or `[op, command, step lo, step hi]`. A decided module sends
    /// one in answer to a peer's boot-up heartbeat, so a restarted or re-plugged module
    /// learns what the swarm does even when the boards went quiet long ago.
    pub const STATE: u8 = 0x04;
    /// Smart camera (seed 5.3, "from camera: distances and angles to other clusters"): a
    /// decoded LED pattern seen: `[op, pattern, dist lo, dist hi, bearing lo, bearing hi,
    /// pixels lo, pixels hi]`: distance in millimetres from the calibration curve
    /// ([`DISTANCE_FAR`] when the blob is smaller than the curve's branch reaches), bearing in
    /// centidegrees (left positive), the blob's mean pixel count.
    pub const SIGHTING: u8 = 0x10;
    /// Accelerometer (in the camera box): `[op, pitch lo, pitch hi, roll lo, roll hi]`,
    /// centidegrees.
    pub const ATTITUDE: u8 = 0x11;
    /// The camera's "Leg is close enough for docking" (table 5.1): `[op, pattern]`.
    pub const CLOSE_ENOUGH: u8 = 0x12;
    /// A tracked pattern was not seen for `lost_after_frames` frames: `[op, pattern]`.
    pub const LOST: u8 = 0x13;
    /// A sighting's distance when the blob is too small for the calibration branch.
    pub const DISTANCE_FAR: u16 = 0xFFFF;
}

/// The self-reassembly IR <-> CAN relay of seed 5.3 (tables 5.1-5.3), class IR_RELAY
/// (`0x3yy`, yy = the end module's node id). A one-byte frame is the controller's command to
/// end module yy: [`relay_code::BLINK_VIRTUAL_ID`], a set-virtual-id code, or a gait code
/// (0x0B..=0xFF) that the end module blinks on all seven ports. A two-byte frame
/// `[byte, port]` is end module yy's report "I received `byte` through my port `port`"
/// (`3B2#0403`: 0x04, an end module, through port 3). Length alone tells them apart.
pub mod relay_code {
    /// "Blink your virtual id on all ports" (`0x3yy : 0x08`).
    pub const BLINK_VIRTUAL_ID: u8 = 0x08;
    /// "Set your virtual id to 1" (`0x09`).
    pub const SET_VIRTUAL_ID_1: u8 = 0x09;
    /// "Set your virtual id to 4" (`0x0A`).
    pub const SET_VIRTUAL_ID_4: u8 = 0x0A;
    /// The first gait code (seed: `0x0B` to `0xFF`).
    pub const FIRST_GAIT: u8 = 0x0B;
    /// The virtual id every end module blinks: "I'm an End Module" (table 5.1).
    pub const END_MODULE_VID: u8 = 0x04;
    /// What a back end module (virtual id 1, set by `0x09`) blinks instead: a five-cluster
    /// torso docks its hind legs on its back faces, and they hear this one.
    pub const BACK_END_MODULE_VID: u8 = 0x01;
}

/// The smart camera's node id on its cluster's segment (the seed names cameras TC, LC, RC;
/// 0x0C is no module's id in any scenario).
pub const CAMERA_NODE: NodeId = 0x0C;

/// First data byte of an NMT-class frame.
pub mod nmt_op {
    /// The coordinator's synchronised gait step: `[op, command, step lo, step hi]` (seed 4.4).
    /// NMT ids win arbitration over everything else, so steps are never queued behind votes.
    pub const GO: u8 = 0x01;
    /// The submodule controller: every module starts the downloaded gait now: `[op, gait]`.
    /// One broadcast frame, so the modules start within the bus skew of each other.
    pub const GAIT_START: u8 = 0x02;
    /// The submodule controller: stop any downloaded gait and hold still: `[op]`.
    pub const GAIT_STOP: u8 = 0x03;
    /// The submodule controller: a discovery begins, forget every sighting and the gait
    /// column: `[op, epoch]`. (A restarted controller may reuse an epoch number, so the epoch
    /// alone cannot say a discovery is new.)
    pub const DISCOVERY_BEGIN: u8 = 0x04;
    /// The SAE controller's gait clock: every module of the cluster plays row `step` of its
    /// column of SAE gait `code` now: `[op, code, step lo, step hi]` (seed 5.3: "to all
    /// modules: position commands for local cluster gait control").
    pub const SAE_STEP: u8 = 0x05;
}

/// The submodule controller's node id on its cluster's segment. 0 is no module's id (the
/// scenarios never give it out), so its NMT frames win every arbitration and a sighting
/// array can use 0 for "nothing seen".
pub const CONTROLLER_NODE: NodeId = 0x00;

/// Configuration discovery (seed 3.4, Algorithm 1), all in sim time.
pub mod discovery {
    /// A listener selects each of its 7 ports for one IR dwell: a talk round lasts 7 dwells.
    pub const DWELLS_PER_ROUND: u8 = 7;
    /// A talker blinks its id this often: four blinks per 200 ms dwell, so a listener's
    /// dwell on the touching port always holds whole bytes (one byte at 2400 bps is 4.2 ms).
    pub const TALK_BLINK_PERIOD_US: u64 = 50_000;
    /// Slack between rounds: the CAN commands of the next round reach every module first.
    pub const ROUND_MARGIN_US: u64 = 100_000;
    /// How long the controller waits for a module's neighbour report before asking again.
    pub const REPORT_TIMEOUT_US: u64 = 200_000;
    /// Report requests per module before it is reported as silent.
    pub const REPORT_ATTEMPTS: u8 = 3;
    /// Extra talk rounds for the modules a missing or contradictory sighting implicates,
    /// before the controller reports the sighting missing instead of guessing.
    pub const RETRIES: u8 = 2;
    /// After the module list changes (a join, a leave, a module's boot-up heartbeat), wait
    /// this long for it to settle: longer than the 2.5 s after which a silent module counts
    /// as gone and than a newcomer's 2 s boot window.
    pub const SETTLE_US: u64 = 3_000_000;
    /// The first discovery waits for the module list from heartbeats this long (seed 4.4).
    pub const BOOT_WAIT_US: u64 = 2_000_000;
    /// The gait start follows the column download after this long (plus 1 ms per frame of
    /// the download): the start frame would otherwise win arbitration over the columns.
    pub const START_DELAY_US: u64 = 20_000;
}

/// IR command bytes the broadcaster boards send (seed 4.4: limp = 0xFF, stop = 0xEE). The
/// others are chosen far apart in Hamming distance so a one-bit misread of one command is
/// never another command.
pub mod ir_command {
    pub const WALK: u8 = 0xA5;
    pub const BACKWARD: u8 = 0x5A;
    pub const TURN_LEFT: u8 = 0x3C;
    pub const TURN_RIGHT: u8 = 0xC3;
    pub const STOP: u8 = 0xEE;
    pub const LIMP: u8 = 0xFF;

    /// Every command with its command-line name.
    pub const ALL: [(u8, &str); 6] = [
        (WALK, "walk"),
        (BACKWARD, "backward"),
        (TURN_LEFT, "turn-left"),
        (TURN_RIGHT, "turn-right"),
        (STOP, "stop"),
        (LIMP, "limp"),
    ];

    pub fn name(byte: u8) -> Option<&'static str> {
        ALL.iter().find(|(b, _)| *b == byte).map(|(_, n)| *n)
    }

    pub fn from_name(name: &str) -> Option<u8> {
        ALL.iter().find(|(_, n)| *n == name).map(|(b, _)| *b)
    }

    /// Names for display, with unknown (misread) bytes in hex.
    pub fn describe(byte: u8) -> String {
        name(byte)
            .map(str::to_string)
            .unwrap_or_else(|| format!("{byte:#04x}"))
    }
}

/// Node state byte carried by heartbeats (CANopen NMT states).
pub mod node_state {
    pub const BOOTING: u8 = 0x00;
    pub const OPERATIONAL: u8 = 0x05;
}

/// Protocol and timing constants of the seed, all in sim time.
pub mod timing {
    /// Heartbeat period: 1 Hz (seed section 2.2).
    pub const HEARTBEAT_PERIOD_US: u64 = 1_000_000;
    /// A node is dead after this many missed heartbeat periods, by default.
    pub const DEAD_AFTER_PERIODS: f64 = 2.5;
    /// Servo PWM update rate: 60 Hz, "the fastest that the servo can handle" (seed 2.2).
    pub const SERVO_HZ: u64 = 60;
    /// Boot window in which a module collects the module list from heartbeats (seed 4.4).
    pub const BOOT_WINDOW_US: u64 = 2_000_000;
    /// One IR RX port is listened to for this long before the next (seed 4.4).
    pub const IR_PORT_DWELL_US: u64 = 200_000;
    /// CAN bit rate (seed 2.2).
    pub const CAN_BITRATE: u32 = 250_000;
    /// IR serial rate (seed 2.2).
    pub const IR_BAUD: u32 = 2_400;
    /// Servo range in centidegrees: +-90 degrees.
    pub const SERVO_LIMIT_CENTIDEG: i16 = 9_000;
    /// A broadcaster board sends its command as 14 identical messages in series ...
    pub const BOARD_MESSAGES_PER_BURST: u32 = 14;
    /// ... every 100 ms (seed 4.4).
    pub const BOARD_BURST_PERIOD_US: u64 = 100_000;
    /// How long boards keep repeating a command after it is given: four full 7-port scans
    /// (4 x 1.4 s), so even a receiver facing a board dead-on (where saturation misreads a
    /// third of the bytes) confirms the command. Not in the seed (its boards repeated while a
    /// joystick was held).
    pub const BOARD_REPEAT_US: u64 = 6_000_000;
    /// Identical consecutive readings an IR byte needs before a module shares it as its vote.
    /// A misread is a one-off glitch of one reading (seed fig 4.4) while the boards repeat the
    /// command 14 times a burst, so two agreeing readings filter most misreads before they
    /// cost CAN frames. (The seed shared every new reading; this keeps a decision within
    /// n + 2 frames.)
    pub const IR_CONFIRMATIONS: u8 = 2;
    /// One gait step (one row of a gait table) lasts this long. The seed gives no step time;
    /// 300 ms makes the 6-row walk a 1.8 s cycle, within what the servo rate allows.
    pub const GAIT_STEP_US: u64 = 300_000;
    /// A module that boots collects the decided peers' [`super::sensor_op::STATE`] answers to
    /// its boot-up heartbeat for this long, then adopts the state they agree on (if its own
    /// count names no winner by then). One heartbeat period and a margin: by then it has
    /// heard every live peer's heartbeat, so it knows the coordinator and the swarm's size
    /// before it acts (the answers themselves arrive within milliseconds). Shorter than the
    /// boot window, so a restarted coordinator sends Go again well within 2 s.
    pub const REJOIN_WINDOW_US: u64 = HEARTBEAT_PERIOD_US + 200_000;
}

/// A frame that is not a catalog message.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CatalogError {
    #[error("CAN id {0:#05x} is not a known message")]
    UnknownId(u16),
    #[error("CAN id {id:#05x}: {why}")]
    BadPayload { id: u16, why: &'static str },
}

/// Typed messages of the catalog.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Message {
    /// "I am alive", once per second, with the sender's current vote (its last shared
    /// observation), so a module that missed a vote frame (restarted, paused, a lost frame)
    /// learns every vote within a heartbeat period at no extra frame: `[state]` or
    /// `[state, vote]`.
    Heartbeat {
        node: NodeId,
        state: u8,
        vote: Option<u8>,
    },
    /// Move the servo of `target` to `centideg` (clamped to +-9000 by the receiver).
    ServoCommand { target: NodeId, centideg: i16 },
    /// The servo of `node` is at `centideg`.
    PositionReport { node: NodeId, centideg: i16 },
    /// `node` saw `byte` on its IR receivers (a new observation, its vote).
    Observation { node: NodeId, byte: u8 },
    /// `node`'s second-round vote vector (two-thirds mode): chunk `chunk` of the bitmap of
    /// the modules it holds as voting `command` (40 virtual ids a chunk, low bits first).
    VoteVector {
        node: NodeId,
        command: u8,
        chunk: u8,
        bits: u64,
    },
    /// State transfer on rejoin: `node` acts on decision `command` and the last Go step it
    /// knows is `step` (the answer of a decided module to a peer's boot-up heartbeat).
    State {
        node: NodeId,
        command: u8,
        step: Option<u16>,
    },
    /// The coordinator `coordinator` says: play step `step` of the gait for `command`.
    Go {
        coordinator: NodeId,
        command: u8,
        step: u16,
    },
    /// Discovery: `target` blinks its id on all 7 ports for `dwells` dwells.
    Talk {
        target: NodeId,
        epoch: u8,
        dwells: u8,
    },
    /// Discovery: `target` listens for `talker` (0 = anyone) on every port it has not
    /// sighted yet, one dwell each, for at most `dwells` dwells.
    Listen {
        target: NodeId,
        epoch: u8,
        talker: NodeId,
        dwells: u8,
    },
    /// Discovery: `target` reports its sightings of `epoch`.
    ReportRequest { target: NodeId, epoch: u8 },
    /// Discovery: `node` saw `sighted[p - 1]` through port p (0 = nothing), in `epoch`: the
    /// seed's 1 x 7 sighting array. The same id on ports 1 and 2 is a port-8 link, 3 and 4
    /// port 9, 5 and 6 port 10.
    NeighbourReport {
        node: NodeId,
        epoch: u8,
        sighted: [NodeId; 7],
    },
    /// Gait download: `target`'s column of periodic gait `gait`.
    GaitPeriodic {
        target: NodeId,
        gait: u8,
        amplitude: i16,
        frequency_centirad: i16,
        phase: i16,
    },
    /// Gait download: keyframe `row` of `rows` of `target`'s column of fixed gait `gait`.
    GaitKeyframe {
        target: NodeId,
        gait: u8,
        row: u8,
        rows: u8,
        centideg: i16,
        period_cs: u16,
    },
    /// Every module starts downloaded gait `gait` now.
    GaitStart { controller: NodeId, gait: u8 },
    /// Every module stops its downloaded gait and holds still.
    GaitStop { controller: NodeId },
    /// A discovery begins: every module forgets its sightings and gait column.
    DiscoveryBegin { controller: NodeId, epoch: u8 },
    /// SAE gait clock: every module of the cluster plays row `step` of SAE gait `code`.
    SaeStep {
        controller: NodeId,
        code: u8,
        step: u16,
    },
    /// Controller -> end module `end_module`: blink the virtual id, set it, or relay the gait
    /// `code` on all IR ports (`0x3yy : code`, code >= 0x08).
    RelayCommand { end_module: NodeId, code: u8 },
    /// End module `end_module` -> its controller: "I received `byte` through my port `port`"
    /// (`0x3yy : byte port`, port 1..=7).
    RelayReport {
        end_module: NodeId,
        byte: u8,
        port: u8,
    },
    /// Controller -> camera `camera`: show LED pattern `pattern` (0 = dark).
    SetLed { camera: NodeId, pattern: u8 },
    /// Camera `camera` sees LED pattern `pattern` at `distance_mm` (or
    /// [`sensor_op::DISTANCE_FAR`]), bearing `bearing_cdeg` (left positive), `pixels` large.
    Sighting {
        camera: NodeId,
        pattern: u8,
        distance_mm: u16,
        bearing_cdeg: i16,
        pixels: u16,
    },
    /// The accelerometer in camera box `camera` reads this pitch and roll.
    Attitude {
        camera: NodeId,
        pitch_cdeg: i16,
        roll_cdeg: i16,
    },
    /// Camera `camera`: the cluster showing `pattern` is close enough for docking.
    CloseEnough { camera: NodeId, pattern: u8 },
    /// Camera `camera` lost the cluster showing `pattern`.
    Lost { camera: NodeId, pattern: u8 },
}

fn frame(id: u16, data: &[u8]) -> CanFrame {
    // Ids built here are class | u8, always <= 0x7FF, and payloads are <= 8 bytes.
    CanFrame::new(id, data).expect("catalog frames are valid by construction")
}

fn angle(id: u16, data: &[u8]) -> Result<i16, CatalogError> {
    match data {
        [_, lo, hi] => Ok(i16::from_le_bytes([*lo, *hi])),
        _ => Err(CatalogError::BadPayload {
            id,
            why: "expected [op, lo, hi]",
        }),
    }
}

impl Message {
    pub fn to_frame(&self) -> CanFrame {
        match *self {
            Message::Heartbeat { node, state, vote } => match vote {
                None => frame(class::HEARTBEAT | node as u16, &[state]),
                Some(v) => frame(class::HEARTBEAT | node as u16, &[state, v]),
            },
            Message::ServoCommand { target, centideg } => {
                let [lo, hi] = centideg.to_le_bytes();
                frame(
                    class::COMMAND | target as u16,
                    &[command_op::SET_POSITION, lo, hi],
                )
            }
            Message::PositionReport { node, centideg } => {
                let [lo, hi] = centideg.to_le_bytes();
                frame(class::SENSOR | node as u16, &[sensor_op::POSITION, lo, hi])
            }
            Message::Observation { node, byte } => {
                frame(class::SENSOR | node as u16, &[sensor_op::OBSERVATION, byte])
            }
            Message::VoteVector {
                node,
                command,
                chunk,
                bits,
            } => {
                let b = bits.to_le_bytes();
                frame(
                    class::SENSOR | node as u16,
                    &[
                        sensor_op::VOTE_VECTOR,
                        command,
                        chunk,
                        b[0],
                        b[1],
                        b[2],
                        b[3],
                        b[4],
                    ],
                )
            }
            Message::State {
                node,
                command,
                step,
            } => match step {
                None => frame(class::SENSOR | node as u16, &[sensor_op::STATE, command]),
                Some(step) => {
                    let [lo, hi] = step.to_le_bytes();
                    frame(
                        class::SENSOR | node as u16,
                        &[sensor_op::STATE, command, lo, hi],
                    )
                }
            },
            Message::Go {
                coordinator,
                command,
                step,
            } => {
                let [lo, hi] = step.to_le_bytes();
                frame(
                    class::NMT | coordinator as u16,
                    &[nmt_op::GO, command, lo, hi],
                )
            }
            Message::Talk {
                target,
                epoch,
                dwells,
            } => frame(
                class::COMMAND | target as u16,
                &[command_op::TALK, epoch, dwells],
            ),
            Message::Listen {
                target,
                epoch,
                talker,
                dwells,
            } => frame(
                class::COMMAND | target as u16,
                &[command_op::LISTEN, epoch, talker, dwells],
            ),
            Message::ReportRequest { target, epoch } => {
                frame(class::COMMAND | target as u16, &[command_op::REPORT, epoch])
            }
            Message::NeighbourReport {
                node,
                epoch,
                sighted,
            } => {
                let mut d = [0u8; 8];
                d[0] = epoch;
                d[1..].copy_from_slice(&sighted);
                frame(class::NEIGHBOUR | node as u16, &d)
            }
            Message::GaitPeriodic {
                target,
                gait,
                amplitude,
                frequency_centirad,
                phase,
            } => {
                let [a0, a1] = amplitude.to_le_bytes();
                let [w0, w1] = frequency_centirad.to_le_bytes();
                let [p0, p1] = phase.to_le_bytes();
                frame(
                    class::COMMAND | target as u16,
                    &[command_op::GAIT_PERIODIC, gait, a0, a1, w0, w1, p0, p1],
                )
            }
            Message::GaitKeyframe {
                target,
                gait,
                row,
                rows,
                centideg,
                period_cs,
            } => {
                let [a0, a1] = centideg.to_le_bytes();
                let [t0, t1] = period_cs.to_le_bytes();
                frame(
                    class::COMMAND | target as u16,
                    &[command_op::GAIT_KEYFRAME, gait, row, rows, a0, a1, t0, t1],
                )
            }
            Message::GaitStart { controller, gait } => {
                frame(class::NMT | controller as u16, &[nmt_op::GAIT_START, gait])
            }
            Message::GaitStop { controller } => {
                frame(class::NMT | controller as u16, &[nmt_op::GAIT_STOP])
            }
            Message::DiscoveryBegin { controller, epoch } => frame(
                class::NMT | controller as u16,
                &[nmt_op::DISCOVERY_BEGIN, epoch],
            ),
            Message::SaeStep {
                controller,
                code,
                step,
            } => {
                let [lo, hi] = step.to_le_bytes();
                frame(
                    class::NMT | controller as u16,
                    &[nmt_op::SAE_STEP, code, lo, hi],
                )
            }
            Message::RelayCommand { end_module, code } => {
                frame(class::IR_RELAY | end_module as u16, &[code])
            }
            Message::RelayReport {
                end_module,
                byte,
                port,
            } => frame(class::IR_RELAY | end_module as u16, &[byte, port]),
            Message::SetLed { camera, pattern } => frame(
                class::COMMAND | camera as u16,
                &[command_op::SET_LED, pattern],
            ),
            Message::Sighting {
                camera,
                pattern,
                distance_mm,
                bearing_cdeg,
                pixels,
            } => {
                let [d0, d1] = distance_mm.to_le_bytes();
                let [b0, b1] = bearing_cdeg.to_le_bytes();
                let [p0, p1] = pixels.to_le_bytes();
                frame(
                    class::SENSOR | camera as u16,
                    &[sensor_op::SIGHTING, pattern, d0, d1, b0, b1, p0, p1],
                )
            }
            Message::Attitude {
                camera,
                pitch_cdeg,
                roll_cdeg,
            } => {
                let [p0, p1] = pitch_cdeg.to_le_bytes();
                let [r0, r1] = roll_cdeg.to_le_bytes();
                frame(
                    class::SENSOR | camera as u16,
                    &[sensor_op::ATTITUDE, p0, p1, r0, r1],
                )
            }
            Message::CloseEnough { camera, pattern } => frame(
                class::SENSOR | camera as u16,
                &[sensor_op::CLOSE_ENOUGH, pattern],
            ),
            Message::Lost { camera, pattern } => {
                frame(class::SENSOR | camera as u16, &[sensor_op::LOST, pattern])
            }
        }
    }

    pub fn from_frame(f: &CanFrame) -> Result<Message, CatalogError> {
        let id = f.id();
        let node = (id & 0xFF) as NodeId;
        let data = f.data();
        match (id & class::MASK, data.first()) {
            (class::HEARTBEAT, _) => match data {
                [state] => Ok(Message::Heartbeat {
                    node,
                    state: *state,
                    vote: None,
                }),
                [state, vote] => Ok(Message::Heartbeat {
                    node,
                    state: *state,
                    vote: Some(*vote),
                }),
                _ => Err(CatalogError::BadPayload {
                    id,
                    why: "heartbeat carries [state] or [state, vote]",
                }),
            },
            (class::COMMAND, Some(&command_op::SET_POSITION)) => Ok(Message::ServoCommand {
                target: node,
                centideg: angle(id, data)?,
            }),
            (class::SENSOR, Some(&sensor_op::POSITION)) => Ok(Message::PositionReport {
                node,
                centideg: angle(id, data)?,
            }),
            (class::SENSOR, Some(&sensor_op::OBSERVATION)) => match data {
                [_, byte] => Ok(Message::Observation { node, byte: *byte }),
                _ => Err(CatalogError::BadPayload {
                    id,
                    why: "observation is [op, byte]",
                }),
            },
            (class::SENSOR, Some(&sensor_op::VOTE_VECTOR)) => match data {
                [_, command, chunk, b0, b1, b2, b3, b4] => Ok(Message::VoteVector {
                    node,
                    command: *command,
                    chunk: *chunk,
                    bits: u64::from_le_bytes([*b0, *b1, *b2, *b3, *b4, 0, 0, 0]),
                }),
                _ => Err(CatalogError::BadPayload {
                    id,
                    why: "vote vector is [op, command, chunk, 5 bitmap bytes]",
                }),
            },
            (class::SENSOR, Some(&sensor_op::STATE)) => match data {
                [_, command] => Ok(Message::State {
                    node,
                    command: *command,
                    step: None,
                }),
                [_, command, lo, hi] => Ok(Message::State {
                    node,
                    command: *command,
                    step: Some(u16::from_le_bytes([*lo, *hi])),
                }),
                _ => Err(bad(
                    id,
                    "state is [op, command] or [op, command, step lo, step hi]",
                )),
            },
            (class::NMT, Some(&nmt_op::GO)) => match data {
                [_, command, lo, hi] => Ok(Message::Go {
                    coordinator: node,
                    command: *command,
                    step: u16::from_le_bytes([*lo, *hi]),
                }),
                _ => Err(CatalogError::BadPayload {
                    id,
                    why: "go is [op, command, step lo, step hi]",
                }),
            },
            (class::NMT, Some(&nmt_op::GAIT_START)) => match data {
                [_, gait] => Ok(Message::GaitStart {
                    controller: node,
                    gait: *gait,
                }),
                _ => Err(bad(id, "gait start is [op, gait]")),
            },
            (class::NMT, Some(&nmt_op::DISCOVERY_BEGIN)) => match data {
                [_, epoch] => Ok(Message::DiscoveryBegin {
                    controller: node,
                    epoch: *epoch,
                }),
                _ => Err(bad(id, "discovery begin is [op, epoch]")),
            },
            (class::NMT, Some(&nmt_op::GAIT_STOP)) => match data {
                [_] => Ok(Message::GaitStop { controller: node }),
                _ => Err(bad(id, "gait stop is [op]")),
            },
            (class::COMMAND, Some(&command_op::TALK)) => match data {
                [_, epoch, dwells] => Ok(Message::Talk {
                    target: node,
                    epoch: *epoch,
                    dwells: *dwells,
                }),
                _ => Err(bad(id, "talk is [op, epoch, dwells]")),
            },
            (class::COMMAND, Some(&command_op::LISTEN)) => match data {
                [_, epoch, talker, dwells] => Ok(Message::Listen {
                    target: node,
                    epoch: *epoch,
                    talker: *talker,
                    dwells: *dwells,
                }),
                _ => Err(bad(id, "listen is [op, epoch, talker, dwells]")),
            },
            (class::COMMAND, Some(&command_op::REPORT)) => match data {
                [_, epoch] => Ok(Message::ReportRequest {
                    target: node,
                    epoch: *epoch,
                }),
                _ => Err(bad(id, "report request is [op, epoch]")),
            },
            (class::COMMAND, Some(&command_op::GAIT_PERIODIC)) => match data {
                [_, gait, a0, a1, w0, w1, p0, p1] => Ok(Message::GaitPeriodic {
                    target: node,
                    gait: *gait,
                    amplitude: i16::from_le_bytes([*a0, *a1]),
                    frequency_centirad: i16::from_le_bytes([*w0, *w1]),
                    phase: i16::from_le_bytes([*p0, *p1]),
                }),
                _ => Err(bad(
                    id,
                    "periodic gait is [op, gait, A, w, phi] (i16 LE each)",
                )),
            },
            (class::COMMAND, Some(&command_op::GAIT_KEYFRAME)) => match data {
                [_, gait, row, rows, a0, a1, t0, t1] if row < rows => Ok(Message::GaitKeyframe {
                    target: node,
                    gait: *gait,
                    row: *row,
                    rows: *rows,
                    centideg: i16::from_le_bytes([*a0, *a1]),
                    period_cs: u16::from_le_bytes([*t0, *t1]),
                }),
                _ => Err(bad(
                    id,
                    "keyframe is [op, gait, row < rows, rows, angle, period] (i16/u16 LE)",
                )),
            },
            (class::NMT, Some(&nmt_op::SAE_STEP)) => match data {
                [_, code, lo, hi] => Ok(Message::SaeStep {
                    controller: node,
                    code: *code,
                    step: u16::from_le_bytes([*lo, *hi]),
                }),
                _ => Err(bad(id, "sae step is [op, code, step lo, step hi]")),
            },
            (class::IR_RELAY, _) => match data {
                [code] if *code >= relay_code::BLINK_VIRTUAL_ID => Ok(Message::RelayCommand {
                    end_module: node,
                    code: *code,
                }),
                [byte, port] if (1..=7).contains(port) => Ok(Message::RelayReport {
                    end_module: node,
                    byte: *byte,
                    port: *port,
                }),
                _ => Err(bad(
                    id,
                    "relay is [code >= 0x08] (a command) or [byte, port 1..=7] (a report)",
                )),
            },
            (class::COMMAND, Some(&command_op::SET_LED)) => match data {
                [_, pattern] => Ok(Message::SetLed {
                    camera: node,
                    pattern: *pattern,
                }),
                _ => Err(bad(id, "set led is [op, pattern]")),
            },
            (class::SENSOR, Some(&sensor_op::SIGHTING)) => match data {
                [_, pattern, d0, d1, b0, b1, p0, p1] => Ok(Message::Sighting {
                    camera: node,
                    pattern: *pattern,
                    distance_mm: u16::from_le_bytes([*d0, *d1]),
                    bearing_cdeg: i16::from_le_bytes([*b0, *b1]),
                    pixels: u16::from_le_bytes([*p0, *p1]),
                }),
                _ => Err(bad(
                    id,
                    "sighting is [op, pattern, distance mm, bearing cdeg, pixels] (LE)",
                )),
            },
            (class::SENSOR, Some(&sensor_op::ATTITUDE)) => match data {
                [_, p0, p1, r0, r1] => Ok(Message::Attitude {
                    camera: node,
                    pitch_cdeg: i16::from_le_bytes([*p0, *p1]),
                    roll_cdeg: i16::from_le_bytes([*r0, *r1]),
                }),
                _ => Err(bad(id, "attitude is [op, pitch cdeg, roll cdeg] (i16 LE)")),
            },
            (class::SENSOR, Some(&sensor_op::CLOSE_ENOUGH)) => match data {
                [_, pattern] => Ok(Message::CloseEnough {
                    camera: node,
                    pattern: *pattern,
                }),
                _ => Err(bad(id, "close enough is [op, pattern]")),
            },
            (class::SENSOR, Some(&sensor_op::LOST)) => match data {
                [_, pattern] => Ok(Message::Lost {
                    camera: node,
                    pattern: *pattern,
                }),
                _ => Err(bad(id, "lost is [op, pattern]")),
            },
            (class::NEIGHBOUR, _) => match data {
                [epoch, s @ ..] if s.len() == 7 => {
                    let mut sighted = [0u8; 7];
                    sighted.copy_from_slice(s);
                    Ok(Message::NeighbourReport {
                        node,
                        epoch: *epoch,
                        sighted,
                    })
                }
                _ => Err(bad(id, "neighbour report is [epoch, 7 sighted ids]")),
            },
            _ => Err(CatalogError::UnknownId(id)),
        }
    }
}

fn bad(id: u16, why: &'static str) -> CatalogError {
    CatalogError::BadPayload { id, why }
}

/// The class of a CAN id (e.g. [`class::HEARTBEAT`]).
pub fn class_of(id: u16) -> u16 {
    id & class::MASK
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_follow_robotics_bus_layout() {
        let hb = Message::Heartbeat {
            node: 0x23,
            state: node_state::OPERATIONAL,
            vote: None,
        }
        .to_frame();
        assert_eq!(hb.id(), 0x723);
        let cmd = Message::ServoCommand {
            target: 0x12,
            centideg: -9000,
        }
        .to_frame();
        assert_eq!(cmd.id(), 0x112);
        let rep = Message::PositionReport {
            node: 0xFF,
            centideg: 4500,
        }
        .to_frame();
        assert_eq!(rep.id(), 0x2FF);
        assert_eq!(class_of(rep.id()), class::SENSOR);
    }

    #[test]
    fn round_trip_every_message() {
        for m in [
            Message::Heartbeat {
                node: 0,
                state: 0,
                vote: None,
            },
            Message::Heartbeat {
                node: 0xFF,
                state: node_state::OPERATIONAL,
                vote: Some(ir_command::WALK),
            },
            Message::ServoCommand {
                target: 0x15,
                centideg: i16::MIN,
            },
            Message::PositionReport {
                node: 0x15,
                centideg: 9000,
            },
            Message::Observation {
                node: 0x2A,
                byte: 0xEE,
            },
            Message::Go {
                coordinator: 0x12,
                command: ir_command::WALK,
                step: 513,
            },
            Message::Talk {
                target: 0x21,
                epoch: 3,
                dwells: 7,
            },
            Message::Listen {
                target: 0x22,
                epoch: 255,
                talker: 0x21,
                dwells: 7,
            },
            Message::ReportRequest {
                target: 0x7E,
                epoch: 0,
            },
            Message::NeighbourReport {
                node: 0x33,
                epoch: 9,
                sighted: [0x21, 0x21, 0, 0, 0x40, 0, 0x7E],
            },
            Message::GaitPeriodic {
                target: 0x33,
                gait: 1,
                amplitude: -6000,
                frequency_centirad: 600,
                phase: -18000,
            },
            Message::GaitKeyframe {
                target: 0x33,
                gait: 2,
                row: 3,
                rows: 8,
                centideg: 4500,
                period_cs: 400,
            },
            Message::GaitStart {
                controller: CONTROLLER_NODE,
                gait: 1,
            },
            Message::GaitStop {
                controller: CONTROLLER_NODE,
            },
            Message::DiscoveryBegin {
                controller: CONTROLLER_NODE,
                epoch: 200,
            },
            Message::VoteVector {
                node: 0x12,
                command: ir_command::WALK,
                chunk: 6,
                bits: (1 << 40) - 1,
            },
            Message::State {
                node: 0x47,
                command: ir_command::WALK,
                step: Some(43),
            },
            Message::State {
                node: 0x47,
                command: ir_command::STOP,
                step: None,
            },
            Message::SaeStep {
                controller: CONTROLLER_NODE,
                code: crate::sae::gait::STAND_UP,
                step: 7,
            },
            Message::RelayCommand {
                end_module: 0xA1,
                code: relay_code::BLINK_VIRTUAL_ID,
            },
            Message::RelayReport {
                end_module: 0xB2,
                byte: relay_code::END_MODULE_VID,
                port: 3,
            },
            Message::SetLed {
                camera: CAMERA_NODE,
                pattern: crate::sae::led::TORSO,
            },
            Message::Sighting {
                camera: CAMERA_NODE,
                pattern: crate::sae::led::LEFT,
                distance_mm: 612,
                bearing_cdeg: -2150,
                pixels: 480,
            },
            Message::Attitude {
                camera: CAMERA_NODE,
                pitch_cdeg: 9000,
                roll_cdeg: -4510,
            },
            Message::CloseEnough {
                camera: CAMERA_NODE,
                pattern: crate::sae::led::RIGHT,
            },
            Message::Lost {
                camera: CAMERA_NODE,
                pattern: crate::sae::led::TORSO_HALF,
            },
        ] {
            assert_eq!(Message::from_frame(&m.to_frame()), Ok(m));
        }
    }

    #[test]
    fn discovery_commands_are_addressed_and_the_controller_wins_arbitration() {
        let talk = Message::Talk {
            target: 0x21,
            epoch: 1,
            dwells: 7,
        }
        .to_frame();
        assert_eq!(talk.id(), 0x121);
        let start = Message::GaitStart {
            controller: CONTROLLER_NODE,
            gait: 1,
        }
        .to_frame();
        assert_eq!(start.id(), 0x000, "the lowest id on the bus");
        let rep = Message::NeighbourReport {
            node: 0x21,
            epoch: 1,
            sighted: [0; 7],
        }
        .to_frame();
        assert_eq!(class_of(rep.id()), class::NEIGHBOUR);
        // A keyframe whose row is past its row count is refused, not stored out of range.
        let f = CanFrame::new(0x121, &[command_op::GAIT_KEYFRAME, 1, 8, 8, 0, 0, 0, 0]).unwrap();
        assert!(Message::from_frame(&f).is_err());
    }

    proptest::proptest! {
        #[test]
        fn any_frame_decodes_or_errs_and_round_trips(id in 0u16..0x800, data in proptest::collection::vec(proptest::num::u8::ANY, 0..=8)) {
            let f = CanFrame::new(id, &data).unwrap();
            if let Ok(m) = Message::from_frame(&f) {
                proptest::prop_assert_eq!(Message::from_frame(&m.to_frame()), Ok(m));
            }
        }
    }

    #[test]
    fn relay_frames_read_like_the_seeds_tables() {
        // Table 5.1: "0x3A1 : 0x08", blink your virtual id on all ports.
        let blink = Message::RelayCommand {
            end_module: 0xA1,
            code: relay_code::BLINK_VIRTUAL_ID,
        }
        .to_frame();
        assert_eq!(crate::candump::format_frame(&blink), "3A1#08");
        // "I received 0x04 through my port 3", the seed's two-byte report.
        let report = Message::RelayReport {
            end_module: 0xB2,
            byte: relay_code::END_MODULE_VID,
            port: 3,
        }
        .to_frame();
        assert_eq!(crate::candump::format_frame(&report), "3B2#0403");
        // A report of virtual id 1 no longer reads as a chapter-4 observation.
        let vid1 = CanFrame::new(0x3B2, &[0x01, 0x03]).unwrap();
        assert!(matches!(
            Message::from_frame(&vid1),
            Ok(Message::RelayReport { byte: 0x01, .. })
        ));
        let obs = Message::Observation {
            node: 0xB2,
            byte: 0x03,
        }
        .to_frame();
        assert_eq!(class_of(obs.id()), class::SENSOR);
        // Codes below 0x08 are no command; port 0 or 8 is no report.
        for bad in [&[0x07u8][..], &[0x04, 0], &[0x04, 8], &[], &[1, 2, 3]] {
            let f = CanFrame::new(0x3A1, bad).unwrap();
            assert!(Message::from_frame(&f).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn unknown_and_short_frames_are_errors() {
        let f = CanFrame::new(0x512, &[1]).unwrap();
        assert_eq!(Message::from_frame(&f), Err(CatalogError::UnknownId(0x512)));
        let short = CanFrame::new(0x112, &[command_op::SET_POSITION, 1]).unwrap();
        assert!(matches!(
            Message::from_frame(&short),
            Err(CatalogError::BadPayload { .. })
        ));
    }
}
