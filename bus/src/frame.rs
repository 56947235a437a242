//! Frames as the CKBot hardware sees them: CAN data frames and single IR bytes.

use serde::{Deserialize, Serialize};

/// A CKBot CAN node id: one byte, as on the real Robotics Bus.
pub type NodeId = u8;

/// Largest standard (11-bit) CAN identifier.
pub const MAX_CAN_ID: u16 = 0x7FF;
/// Largest CAN data length.
pub const MAX_CAN_DATA: usize = 8;
/// IR ports are numbered 1..=7 on the faces, 8..=10 are the two-face links (1+2, 3+4, 5+6).
pub const MAX_IR_PORT: u8 = 10;

/// Why a frame could not be built or was rejected on decode.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    #[error("CAN id {0:#x} does not fit in 11 bits (max 0x7FF)")]
    IdTooLarge(u16),
    #[error("CAN data of {0} bytes is longer than 8")]
    DataTooLong(usize),
    #[error("IR port {0} is not in 1..=10")]
    BadPort(u8),
}

/// A CAN 2.0A data frame. Fields are private so an invalid frame cannot exist.
/// On the wire a frame is `(id, len, data[8], crc)`; decoding re-validates id and length, so
/// malformed bytes can never produce an id above 0x7FF or a length above 8. The CRC-15 travels
/// as sent: a frame whose bits were flipped after the sender computed it still decodes, and
/// [`CanFrame::crc_ok`] tells the receiver to reject it, as a CAN controller does.
type RawCanFrame = (u16, u8, [u8; MAX_CAN_DATA], u16);

#[derive(Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(try_from = "RawCanFrame", into = "RawCanFrame")]
pub struct CanFrame {
    id: u16,
    len: u8,
    data: [u8; MAX_CAN_DATA],
    crc: u16,
}

impl TryFrom<RawCanFrame> for CanFrame {
    type Error = FrameError;
    fn try_from((id, len, data, crc): RawCanFrame) -> Result<Self, FrameError> {
        let len = len as usize;
        if len > MAX_CAN_DATA {
            return Err(FrameError::DataTooLong(len));
        }
        let mut f = CanFrame::new(id, &data[..len])?;
        f.crc = crc & 0x7FFF;
        Ok(f)
    }
}

impl From<CanFrame> for RawCanFrame {
    fn from(f: CanFrame) -> Self {
        (f.id, f.len, f.data, f.crc)
    }
}

/// CAN's CRC-15 over the frame's id (11 bits), DLC (4 bits) and data bytes, MSB first.
pub fn crc15(id: u16, data: &[u8]) -> u16 {
    let poly = crate::catalog::CAN_CRC15_POLY;
    let mut crc: u16 = 0;
    let mut feed = |bit: bool| {
        let top = (crc >> 14) & 1 == 1;
        crc = (crc << 1) & 0x7FFF;
        if top ^ bit {
            crc ^= poly;
        }
    };
    for i in (0..11).rev() {
        feed((id >> i) & 1 == 1);
    }
    for i in (0..4).rev() {
        feed((data.len() >> i) & 1 == 1);
    }
    for b in data {
        for i in (0..8).rev() {
            feed((b >> i) & 1 == 1);
        }
    }
    crc
}

impl CanFrame {
    /// Builds a frame, rejecting ids above 0x7FF and more than 8 data bytes.
    pub fn new(id: u16, data: &[u8]) -> Result<Self, FrameError> {
        if id > MAX_CAN_ID {
            return Err(FrameError::IdTooLarge(id));
        }
        if data.len() > MAX_CAN_DATA {
            return Err(FrameError::DataTooLong(data.len()));
        }
        let mut buf = [0u8; MAX_CAN_DATA];
        buf[..data.len()].copy_from_slice(data);
        Ok(CanFrame {
            id,
            len: data.len() as u8,
            data: buf,
            crc: crc15(id, data),
        })
    }

    /// The CRC-15 the sender computed.
    pub fn crc(&self) -> u16 {
        self.crc
    }

    /// Whether the frame's bits still match its CRC (a receiver drops it otherwise).
    pub fn crc_ok(&self) -> bool {
        self.crc == crc15(self.id, self.data())
    }

    /// The frame with one bit of its id or data flipped on the way, CRC unchanged. `bit`
    /// counts over the 11 id bits then the data bits (modulo their number), so any value picks
    /// a bit. The DLC is left alone: a frame of a different length is another frame.
    pub fn with_bit_flipped(&self, bit: u32) -> CanFrame {
        let mut f = *self;
        let n = 11 + 8 * self.len as u32;
        let b = bit % n;
        if b < 11 {
            f.id ^= 1 << b;
        } else {
            let k = (b - 11) as usize;
            f.data[k / 8] ^= 1 << (k % 8);
        }
        f
    }

    pub fn id(&self) -> u16 {
        self.id
    }

    pub fn data(&self) -> &[u8] {
        &self.data[..self.len as usize]
    }

    /// Number of bits this frame occupies on the wire: CAN 2.0A base frame without stuffing
    /// (SOF 1 + id 11 + RTR/IDE/r0 3 + DLC 4 + data + CRC 15 + delimiters/ACK/EOF 10 + IFS 3)
    /// plus the worst-case stuff bits, which is what a bit-timed bus must budget for.
    pub fn wire_bits(&self) -> u32 {
        let payload_bits = 8 * self.len as u32;
        let stuffable = 1 + 11 + 3 + 4 + payload_bits + 15;
        let stuff = (stuffable - 1) / 4;
        stuffable + stuff + 10 + 3
    }
}

impl std::fmt::Debug for CanFrame {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:03X}#", self.id)?;
        for b in self.data() {
            write!(f, "{b:02X}")?;
        }
        Ok(())
    }
}

/// One IR byte seen on (or sent from) one port.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(try_from = "(u8, u8)", into = "(u8, u8)")]
pub struct IrFrame {
    port: u8,
    byte: u8,
}

impl TryFrom<(u8, u8)> for IrFrame {
    type Error = FrameError;
    fn try_from((port, byte): (u8, u8)) -> Result<Self, FrameError> {
        IrFrame::new(port, byte)
    }
}

impl From<IrFrame> for (u8, u8) {
    fn from(f: IrFrame) -> Self {
        (f.port, f.byte)
    }
}

impl IrFrame {
    pub fn new(port: u8, byte: u8) -> Result<Self, FrameError> {
        if port == 0 || port > MAX_IR_PORT {
            return Err(FrameError::BadPort(port));
        }
        Ok(IrFrame { port, byte })
    }
    pub fn port(&self) -> u8 {
        self.port
    }
    pub fn byte(&self) -> u8 {
        self.byte
    }
}

/// A set of IR ports (bit `p` set = port `p`), for "blink on all ports" transmissions.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct PortSet(u16);

impl PortSet {
    /// The seven face ports 1..=7 a module can blink on at once.
    pub const ALL_FACES: PortSet = PortSet(0b1111_1110);

    pub fn empty() -> Self {
        PortSet(0)
    }
    pub fn single(port: u8) -> Result<Self, FrameError> {
        let mut s = PortSet(0);
        s.insert(port)?;
        Ok(s)
    }
    pub fn insert(&mut self, port: u8) -> Result<(), FrameError> {
        if port == 0 || port > MAX_IR_PORT {
            return Err(FrameError::BadPort(port));
        }
        self.0 |= 1 << port;
        Ok(())
    }
    pub fn contains(&self, port: u8) -> bool {
        port <= MAX_IR_PORT && self.0 & (1 << port) != 0
    }
    pub fn iter(&self) -> impl Iterator<Item = u8> + '_ {
        (1..=MAX_IR_PORT).filter(|p| self.contains(*p))
    }
    /// Drops bits outside 1..=10 (a decoded set may carry garbage).
    pub fn sanitized(self) -> Self {
        PortSet(self.0 & 0b111_1111_1110)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rejects_ids_over_11_bits_and_long_data() {
        assert_eq!(
            CanFrame::new(0x800, &[]),
            Err(FrameError::IdTooLarge(0x800))
        );
        assert_eq!(
            CanFrame::new(0x7FF, &[0; 9]),
            Err(FrameError::DataTooLong(9))
        );
        let f = CanFrame::new(0x7FF, &[1, 2, 3]).unwrap();
        assert_eq!(f.data(), &[1, 2, 3]);
        assert_eq!(format!("{f:?}"), "7FF#010203");
    }

    #[test]
    fn ir_ports_are_one_to_ten() {
        assert!(IrFrame::new(0, 1).is_err());
        assert!(IrFrame::new(11, 1).is_err());
        assert_eq!(IrFrame::new(10, 7).unwrap().port(), 10);
        let s = PortSet::ALL_FACES;
        assert_eq!(s.iter().collect::<Vec<_>>(), vec![1, 2, 3, 4, 5, 6, 7]);
    }

    #[test]
    fn frame_bits_grow_with_payload() {
        let empty = CanFrame::new(1, &[]).unwrap().wire_bits();
        let full = CanFrame::new(1, &[0; 8]).unwrap().wire_bits();
        assert!(empty >= 47 && full > empty + 64 && full <= 135);
    }

    #[test]
    fn crc15_catches_every_single_bit_flip() {
        let f = CanFrame::new(0x3A1, &[0x01, 0xA5, 0x00, 0xFF]).unwrap();
        assert!(f.crc_ok());
        assert!(f.crc() <= 0x7FFF);
        for bit in 0..(11 + 32) {
            let g = f.with_bit_flipped(bit);
            assert_ne!(g, f);
            assert!(!g.crc_ok(), "bit {bit}");
        }
        // The CRC survives the envelope: a corrupted frame decodes and is caught after.
        let bad = f.with_bit_flipped(12);
        let e = crate::Envelope {
            origin: crate::Origin::node(1),
            seq: 0,
            sim_us: 0,
            body: crate::Body::Can(bad),
        };
        let back = crate::Envelope::decode(&e.to_vec()).unwrap();
        assert_eq!(back.body, crate::Body::Can(bad));
        let crate::Body::Can(g) = back.body else {
            unreachable!()
        };
        assert!(!g.crc_ok());
        // Empty frames still carry id and DLC in the CRC.
        assert_ne!(crc15(0x700, &[]), crc15(0x701, &[]));
    }
}
