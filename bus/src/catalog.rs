//! The message catalog: every CAN id and every protocol constant, in one place.
//!
//! Ids follow the Robotics Bus layout the real CKBot Python library uses: an 11-bit id is a
//! message class in the top three bits ORed with the node id in the low byte, so the bus
//! itself says who a frame concerns and lower classes win arbitration (NMT before commands
//! before sensor data ... before heartbeats).

use crate::frame::{CanFrame, NodeId};

/// Message classes (bits 8..=10 of the CAN id).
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
    /// "I am alive", once per second.
    Heartbeat { node: NodeId, state: u8 },
    /// Move the servo of `target` to `centideg` (clamped to +-9000 by the receiver).
    ServoCommand { target: NodeId, centideg: i16 },
    /// The servo of `node` is at `centideg`.
    PositionReport { node: NodeId, centideg: i16 },
}

fn frame(id: u16, data: &[u8]) -> CanFrame {
    // Ids built here are class | u8, always <= 0x7FF, and payloads are <= 3 bytes.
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
            Message::Heartbeat { node, state } => frame(class::HEARTBEAT | node as u16, &[state]),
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
                }),
                _ => Err(CatalogError::BadPayload {
                    id,
                    why: "heartbeat carries one state byte",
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
            Message::Heartbeat { node: 0, state: 0 },
            Message::Heartbeat {
                node: 0xFF,
                state: node_state::OPERATIONAL,
            },
            Message::ServoCommand {
                target: 0x15,
                centideg: i16::MIN,
            },
            Message::PositionReport {
                node: 0x15,
                centideg: 9000,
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
