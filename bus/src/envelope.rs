//! The envelope around every sample on the shared-memory bus.
//!
//! A sample is postcard bytes of [`Envelope`]: who sent it, its sequence number (per origin, so a
//! receiver can count what it missed) and the sim time it was sent at. Anything that arrives from
//! another process is untrusted: [`Envelope::decode`] never panics, rejects trailing bytes, and
//! re-validates frames (an 11-bit id, at most 8 data bytes, IR ports 1..=10).

use serde::{Deserialize, Serialize};

use crate::frame::{CanFrame, IrFrame, NodeId, PortSet};

/// Largest encoded envelope; sizes the shared-memory slices.
pub const MAX_ENVELOPE_LEN: usize = 64;

/// Which process a sample comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum Origin {
    /// A CKBot module, by CAN node id.
    Node(NodeId),
    /// The wire process of a CAN segment.
    Wire(u8),
    /// The world process (floor, light, IR).
    World,
    /// The launcher, acting as the user's PC on the bus (the seed's ZigBee bridge).
    Launcher,
    /// Any other tool attached to a bus (dump, replay, benchmarks, tests), with a free tag.
    Tool(u32),
    /// The submodule controller of a cluster (by cluster number), seed section 3.4.
    Submodule(u8),
}

/// What a sample carries.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Body {
    /// A frame a node puts on its segment (node -> wire).
    Can(CanFrame),
    /// A frame the wire delivers to every node of the segment, with its original sender.
    CanDelivered { from: Origin, frame: CanFrame },
    /// A module blinking one byte on a set of its IR ports (module -> world).
    IrTx { ports: PortSet, byte: u8 },
    /// An IR byte arriving on one port of a module (world -> module).
    IrRx(IrFrame),
    /// A module's joints playing a gait step (module -> world): the physical push that moves
    /// the body on the floor.
    Actuation { command: u8, step: u16 },
    /// The user sets what the broadcaster boards send (launcher or `ckbot broadcast` -> world).
    BoardCommand { byte: u8 },
    /// The hand-held jammer board: `Some(byte)` switches it on sending `byte`, `None` off.
    Jammer { byte: Option<u8> },
    /// A fault for one process over its control channel (launcher or `ckbot chaos` -> a
    /// module's `ckbot/ctl/<id>` or the world's control channel).
    Fault(FaultCmd),
    /// World -> module: the module is plugged into the robot's power and bus chain (`true`) or
    /// unplugged (`false`). An unplugged module falls silent; plugged in again it boots afresh,
    /// as a real module does when a person re-plugs it.
    Power { on: bool },
    /// User -> world: re-plug the modules into the shape of the `.ckbot` configuration named
    /// `name` (looked up in the scenario's library folder).
    Reconfigure { name: ShortName },
    /// A frame the wire delivers while its segment is cut: only the nodes of window `window`
    /// (ids `64 * window ..`) whose bit is set in `mask` hear it (see [`Body::delivered_to`]).
    /// The wire publishes one such sample per window that has a listener.
    CanDeliveredTo {
        from: Origin,
        frame: CanFrame,
        window: u8,
        mask: u64,
    },
    /// Launcher or `ckbot chaos` -> a wire's control channel: window `window` (0..=3) of a
    /// cut's groups A and B as node masks (`b` all zero: every other node). The wire applies
    /// the cut when window 3 arrives, so a cut is four samples and sending them again is
    /// harmless. `Fault(FaultCmd::Heal)` on the same channel joins the segment again.
    CutWindow { window: u8, a: u64, b: u64 },
}

impl Body {
    /// The frame this sample delivers to node `me`, if it is a delivery `me` hears (the
    /// wire's fan-out while cut is addressed; otherwise every node hears every delivery).
    pub fn delivered_to(&self, me: NodeId) -> Option<(Origin, CanFrame)> {
        match *self {
            Body::CanDelivered { from, frame } => Some((from, frame)),
            Body::CanDeliveredTo {
                from,
                frame,
                window,
                mask,
            } if crate::wire::NodeMask::window_contains(window, mask, me) => Some((from, frame)),
            _ => None,
        }
    }

    /// The frame of a delivery, once per frame, for tools that watch the whole bus (dump):
    /// of the copies a cut wire publishes, the one addressed to the sender's own window.
    pub fn delivered_once(&self) -> Option<(Origin, CanFrame)> {
        match *self {
            Body::CanDelivered { from, frame } => Some((from, frame)),
            Body::CanDeliveredTo {
                from,
                frame,
                window,
                ..
            } => match from {
                Origin::Node(n) if crate::wire::NodeMask::window_of(n) != window => None,
                _ => Some((from, frame)),
            },
            _ => None,
        }
    }
}

/// A short name (a `.ckbot` configuration name) that travels inside a fixed-size envelope.
#[derive(Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ShortName {
    len: u8,
    bytes: [u8; ShortName::MAX],
}

impl ShortName {
    /// Longest name that fits.
    pub const MAX: usize = 24;

    /// `None` if `name` is longer than [`ShortName::MAX`] bytes.
    pub fn new(name: &str) -> Option<ShortName> {
        let b = name.as_bytes();
        if b.len() > Self::MAX {
            return None;
        }
        let mut bytes = [0u8; Self::MAX];
        bytes[..b.len()].copy_from_slice(b);
        Some(ShortName {
            len: b.len() as u8,
            bytes,
        })
    }

    /// The name; bytes from outside that are not UTF-8 (or a bad length) read as `None`.
    pub fn as_str(&self) -> Option<&str> {
        let len = self.len as usize;
        if len > Self::MAX {
            return None;
        }
        std::str::from_utf8(&self.bytes[..len]).ok()
    }
}

impl std::fmt::Debug for ShortName {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:?}", self.as_str().unwrap_or("<invalid>"))
    }
}

/// A fault as it travels to the process that carries it out (rates in parts per million).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum FaultCmd {
    /// Module: lose this share of its outgoing CAN frames.
    Drop { rate_ppm: u32, seed: u64 },
    /// Module: flip a bit in this share of its outgoing CAN frames (after the CRC).
    Corrupt { rate_ppm: u32, seed: u64 },
    /// Module: report `byte` as its observation.
    Lie { byte: u8 },
    /// World: `node`'s receivers on `ports` hear nothing (empty set: all of them).
    IrBreak { node: NodeId, ports: PortSet },
    /// World: `node`'s receivers misread with this extra probability.
    IrNoise { node: NodeId, rate_ppm: u32 },
    /// Undo every fault this process carries.
    Heal,
}

/// One sample on the bus.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Envelope {
    pub origin: Origin,
    pub seq: u32,
    /// Sim time in microseconds when the sample was sent.
    pub sim_us: u64,
    pub body: Body,
}

/// Why received bytes were not an envelope.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    #[error("malformed envelope: {0}")]
    Malformed(String),
    #[error("{0} trailing bytes after the envelope")]
    Trailing(usize),
    #[error("sample of {0} bytes is larger than any envelope ({MAX_ENVELOPE_LEN})")]
    TooLong(usize),
}

impl Envelope {
    /// Encodes into `buf` and returns the used part.
    pub fn encode<'b>(&self, buf: &'b mut [u8; MAX_ENVELOPE_LEN]) -> &'b [u8] {
        // An envelope is at most ~40 bytes; the buffer is sized for every variant, so this
        // cannot fail for a well-formed value.
        postcard::to_slice(self, buf).expect("envelope fits MAX_ENVELOPE_LEN")
    }

    pub fn to_vec(&self) -> Vec<u8> {
        let mut buf = [0u8; MAX_ENVELOPE_LEN];
        self.encode(&mut buf).to_vec()
    }

    /// Decodes untrusted bytes. Never panics.
    pub fn decode(bytes: &[u8]) -> Result<Envelope, DecodeError> {
        if bytes.len() > MAX_ENVELOPE_LEN {
            return Err(DecodeError::TooLong(bytes.len()));
        }
        let (env, rest): (Envelope, &[u8]) =
            postcard::take_from_bytes(bytes).map_err(|e| DecodeError::Malformed(e.to_string()))?;
        if !rest.is_empty() {
            return Err(DecodeError::Trailing(rest.len()));
        }
        if let Body::IrTx { ports, .. } = env.body
            && ports != ports.sanitized()
        {
            return Err(DecodeError::Malformed("IR port set outside 1..=10".into()));
        }
        if let Body::Reconfigure { name } = env.body
            && name.as_str().is_none()
        {
            return Err(DecodeError::Malformed(
                "configuration name is not UTF-8 or too long".into(),
            ));
        }
        Ok(env)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn samples() -> Vec<Envelope> {
        let f = CanFrame::new(0x7FF, &[0xFF; 8]).unwrap();
        vec![
            Envelope {
                origin: Origin::Node(0x12),
                seq: 1,
                sim_us: 5,
                body: Body::Can(f),
            },
            Envelope {
                origin: Origin::Wire(3),
                seq: u32::MAX,
                sim_us: u64::MAX,
                body: Body::CanDelivered {
                    from: Origin::Tool(u32::MAX),
                    frame: f,
                },
            },
            Envelope {
                origin: Origin::Node(0xFF),
                seq: 7,
                sim_us: 9,
                body: Body::IrTx {
                    ports: PortSet::ALL_FACES,
                    byte: 0xEE,
                },
            },
            Envelope {
                origin: Origin::World,
                seq: 0,
                sim_us: 0,
                body: Body::IrRx(IrFrame::new(10, 0xFF).unwrap()),
            },
            Envelope {
                origin: Origin::Submodule(u8::MAX),
                seq: u32::MAX,
                sim_us: u64::MAX,
                body: Body::Reconfigure {
                    name: ShortName::new("TeeStationaryLongerName1").unwrap(),
                },
            },
            Envelope {
                origin: Origin::World,
                seq: 3,
                sim_us: 4,
                body: Body::Power { on: false },
            },
            Envelope {
                origin: Origin::Wire(u8::MAX),
                seq: u32::MAX,
                sim_us: u64::MAX,
                body: Body::CanDeliveredTo {
                    from: Origin::Tool(u32::MAX),
                    frame: f,
                    window: 3,
                    mask: u64::MAX,
                },
            },
            Envelope {
                origin: Origin::Tool(u32::MAX),
                seq: u32::MAX,
                sim_us: u64::MAX,
                body: Body::CutWindow {
                    window: 3,
                    a: u64::MAX,
                    b: u64::MAX,
                },
            },
        ]
    }

    #[test]
    fn round_trips_and_fits() {
        for e in samples() {
            let bytes = e.to_vec();
            assert!(bytes.len() <= MAX_ENVELOPE_LEN);
            assert_eq!(Envelope::decode(&bytes), Ok(e));
        }
    }

    #[test]
    fn rejects_trailing_truncated_and_invalid() {
        let bytes = samples()[0].to_vec();
        let mut long = bytes.clone();
        long.push(0);
        assert_eq!(Envelope::decode(&long), Err(DecodeError::Trailing(1)));
        for cut in 0..bytes.len() {
            assert!(Envelope::decode(&bytes[..cut]).is_err());
        }
        // origin Node(1), seq 0, sim 0, Can{id 0x800}
        let bad_id = [0u8, 1, 0, 0, 0, 0x80, 0x10, 0, 0, 0, 0, 0, 0, 0, 0, 0];
        assert!(Envelope::decode(&bad_id).is_err());
    }

    #[test]
    fn an_addressed_delivery_reaches_its_window_only_and_tools_see_it_once() {
        let f = CanFrame::new(0x712, &[5]).unwrap();
        let to = |window, mask| Body::CanDeliveredTo {
            from: Origin::Node(0x12),
            frame: f,
            window,
            mask,
        };
        assert!(to(0, 1 << 0x15).delivered_to(0x15).is_some());
        assert!(to(0, 1 << 0x15).delivered_to(0x16).is_none());
        assert!(to(1, 1 << (0x55 - 64)).delivered_to(0x15).is_none());
        assert!(to(0, 0).delivered_once().is_some(), "the sender's window");
        assert!(to(1, 1).delivered_once().is_none(), "another copy");
    }

    proptest::proptest! {
        #[test]
        fn random_bytes_never_panic(bytes in proptest::collection::vec(proptest::num::u8::ANY, 0..80)) {
            let _ = Envelope::decode(&bytes);
        }
    }
}
