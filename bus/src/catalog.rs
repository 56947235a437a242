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
}

/// First data byte of a SENSOR frame.
pub mod sensor_op {
    /// Servo position report: `[op, angle lo, angle hi]`, centidegrees, little endian.
    pub const POSITION: u8 = 0x01;
}

/// First data byte of an IR_RELAY frame.
pub mod relay_op {
    /// "I saw this byte on my IR receivers": `[op, byte]` (seed 4.4, the shared observation).
    pub const OBSERVATION: u8 = 0x01;
    /// Two-thirds mode, second round: "these modules vote `command` as I hold the votes":
    /// `[op, command, chunk, 5 bytes bitmap]`, bit `i` of chunk `k` = virtual id
    /// `40 k + i + 1` (in the sender's live view). A module sends one when its count first
    /// shows more than two thirds for a command (or stops showing it), ceil(n / 40) frames.
    pub const VOTE_VECTOR: u8 = 0x02;
    /// Virtual ids one VOTE_VECTOR frame carries (8 bytes - op, command, chunk).
    pub const VECTOR_IDS_PER_FRAME: usize = 40;
}

/// First data byte of an NMT-class frame.
pub mod nmt_op {
    /// The coordinator's synchronised gait step: `[op, command, step lo, step hi]` (seed 4.4).
    /// NMT ids win arbitration over everything else, so steps are never queued behind votes.
    pub const GO: u8 = 0x01;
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
    /// The coordinator `coordinator` says: play step `step` of the gait for `command`.
    Go {
        coordinator: NodeId,
        command: u8,
        step: u16,
    },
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
            Message::Observation { node, byte } => frame(
                class::IR_RELAY | node as u16,
                &[relay_op::OBSERVATION, byte],
            ),
            Message::VoteVector {
                node,
                command,
                chunk,
                bits,
            } => {
                let b = bits.to_le_bytes();
                frame(
                    class::IR_RELAY | node as u16,
                    &[
                        relay_op::VOTE_VECTOR,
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
            (class::IR_RELAY, Some(&relay_op::OBSERVATION)) => match data {
                [_, byte] => Ok(Message::Observation { node, byte: *byte }),
                _ => Err(CatalogError::BadPayload {
                    id,
                    why: "observation is [op, byte]",
                }),
            },
            (class::IR_RELAY, Some(&relay_op::VOTE_VECTOR)) => match data {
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
            _ => Err(CatalogError::UnknownId(id)),
        }
    }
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
            Message::VoteVector {
                node: 0x12,
                command: ir_command::WALK,
                chunk: 6,
                bits: (1 << 40) - 1,
            },
        ] {
            assert_eq!(Message::from_frame(&m.to_frame()), Ok(m));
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
