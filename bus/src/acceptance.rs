//! Acceptance filters: which frames of its segment a receiver wants, as a real CAN controller
//! is told (the SJA1000's filter covers the 11-bit id and the first data byte of a standard
//! frame; a frame the filter rejects never interrupts the CPU).
//!
//! A receiver's [`AcceptanceFilter`] says, per id class (`id & 0x700`), whether it wants the
//! class at all, only the frames of one node id (the id's low byte: a command *to* that
//! module) and only a range of first data bytes (a message kind within the class). A module
//! tells its segment's wire its filter ([`crate::Body::Accept`] on the wire's control
//! channel); the wire then routes each frame ([`Lanes::route`]): on the shared fan-out when
//! every registered receiver accepts it, on the personal lanes of the receivers that accept it
//! when only some do, and only to the monitors (dump, views, the cluster's controller) when
//! none does. The receiving shell applies the same filter again, so what a module handles
//! never depends on how the wire routed (during a cut, or before it registered).
//!
//! [`AcceptanceFilter::module`] is the one filter every module uses: what
//! `module_actor::Module` acts on (heartbeats and NMT of everyone, commands and relay
//! commands to itself, the vote frames among sensor data). Position reports, camera
//! sightings, neighbour reports, dictionary traffic and other modules' commands are not.

use crate::NodeId;
use crate::catalog::{class, sensor_op};
use crate::frame::CanFrame;

/// Bytes of a filter on the control channel: 8 classes of 4 bytes.
pub const FILTER_BYTES: usize = 32;
const CLASSES: usize = 8;

/// What one receiver wants of one id class.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ClassRule {
    /// The class is wanted at all.
    pub accept: bool,
    /// Only frames whose id's low byte is this node (a frame addressed to it).
    pub node: Option<NodeId>,
    /// Only frames whose first data byte is in `lo..=hi` (frames with no data do not match).
    pub data0: Option<(u8, u8)>,
}

impl ClassRule {
    const ALL: ClassRule = ClassRule {
        accept: true,
        node: None,
        data0: None,
    };

    fn accepts(&self, frame: &CanFrame) -> bool {
        if !self.accept {
            return false;
        }
        if let Some(n) = self.node
            && (frame.id() & 0xFF) as u8 != n
        {
            return false;
        }
        match self.data0 {
            None => true,
            Some((lo, hi)) => frame.data().first().is_some_and(|b| (lo..=hi).contains(b)),
        }
    }
}

/// A receiver's acceptance filter: one rule per id class.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct AcceptanceFilter {
    classes: [ClassRule; CLASSES],
}

/// A filter from the control channel that does not parse.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum FilterError {
    #[error("acceptance filter, class {class:#05x}: flags {flags:#04x} has unknown bits")]
    Flags { class: u16, flags: u8 },
    #[error("acceptance filter, class {class:#05x}: data range {lo:#04x}..={hi:#04x} is empty")]
    EmptyRange { class: u16, lo: u8, hi: u8 },
}

const F_ACCEPT: u8 = 0x01;
const F_NODE: u8 = 0x02;
const F_DATA0: u8 = 0x04;

impl AcceptanceFilter {
    /// Accepts every frame (a monitor: dump, views, a cluster controller).
    pub fn all() -> Self {
        AcceptanceFilter {
            classes: [ClassRule::ALL; CLASSES],
        }
    }

    /// Accepts nothing; rules are added with [`AcceptanceFilter::with`].
    pub fn none() -> Self {
        AcceptanceFilter {
            classes: [ClassRule::default(); CLASSES],
        }
    }

    /// The same filter with `rule` for id class `class_id` (one of [`class`]'s constants).
    pub fn with(mut self, class_id: u16, rule: ClassRule) -> Self {
        self.classes[usize::from((class_id & class::MASK) >> 8)] = rule;
        self
    }

    /// What a module with node id `me` acts on (see the module doc).
    pub fn module(me: NodeId) -> Self {
        let to_me = ClassRule {
            accept: true,
            node: Some(me),
            data0: None,
        };
        AcceptanceFilter::none()
            .with(class::HEARTBEAT, ClassRule::ALL)
            .with(class::NMT, ClassRule::ALL)
            .with(class::COMMAND, to_me)
            .with(class::IR_RELAY, to_me)
            .with(
                class::SENSOR,
                ClassRule {
                    accept: true,
                    node: None,
                    data0: Some((sensor_op::OBSERVATION, sensor_op::STATE)),
                },
            )
    }

    /// Whether a receiver with this filter wants `frame`.
    pub fn accepts(&self, frame: &CanFrame) -> bool {
        self.classes[usize::from((frame.id() & class::MASK) >> 8)].accepts(frame)
    }

    /// Whether a controller with this filter hands `frame` to its CPU: what the filter
    /// accepts, and any frame whose CRC fails (every controller on the bus checks the CRC
    /// and signals the error before filtering, so each one counts it).
    pub fn takes(&self, frame: &CanFrame) -> bool {
        !frame.crc_ok() || self.accepts(frame)
    }

    /// Whether this filter accepts every frame.
    pub fn is_all(&self) -> bool {
        self.classes.iter().all(|r| *r == ClassRule::ALL)
    }

    /// The fixed-size form on the control channel: per class `[flags, node, lo, hi]`.
    pub fn to_bytes(&self) -> [u8; FILTER_BYTES] {
        let mut b = [0u8; FILTER_BYTES];
        for (i, r) in self.classes.iter().enumerate() {
            let flags = if r.accept { F_ACCEPT } else { 0 }
                | if r.node.is_some() { F_NODE } else { 0 }
                | if r.data0.is_some() { F_DATA0 } else { 0 };
            let (lo, hi) = r.data0.unwrap_or((0, 0));
            b[i * 4..i * 4 + 4].copy_from_slice(&[flags, r.node.unwrap_or(0), lo, hi]);
        }
        b
    }

    /// Parses the control channel's form; unknown flag bits or an empty range are refused.
    pub fn from_bytes(b: &[u8; FILTER_BYTES]) -> Result<Self, FilterError> {
        let mut f = AcceptanceFilter::none();
        for (i, rule) in f.classes.iter_mut().enumerate() {
            let [flags, node, lo, hi] = [b[i * 4], b[i * 4 + 1], b[i * 4 + 2], b[i * 4 + 3]];
            let class = (i as u16) << 8;
            if flags & !(F_ACCEPT | F_NODE | F_DATA0) != 0 {
                return Err(FilterError::Flags { class, flags });
            }
            if flags & F_DATA0 != 0 && lo > hi {
                return Err(FilterError::EmptyRange { class, lo, hi });
            }
            *rule = ClassRule {
                accept: flags & F_ACCEPT != 0,
                node: (flags & F_NODE != 0).then_some(node),
                data0: (flags & F_DATA0 != 0).then_some((lo, hi)),
            };
        }
        Ok(f)
    }
}

/// Where one frame goes (see [`Lanes::route`]).
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Route {
    /// Every registered receiver accepts it (or none is registered): the shared fan-out.
    Shared,
    /// Only these registered receivers accept it: their personal lanes (and the monitors).
    Some(Vec<NodeId>),
    /// No registered receiver accepts it: the monitors only.
    Monitors,
}

/// The wire's table of its segment's receivers and their filters, and the routing decision
/// per frame.
///
/// A member that has not registered yet (a module that just started, every module after the
/// wire itself restarted) takes everything, and a receiver that is no member (a monitor)
/// listens on the shared fan-out and the monitors' lane: routing only ever narrows what a
/// registered filter rejects, so nothing is kept from anyone by a registration not made yet.
#[derive(Clone, Debug, Default)]
pub struct Lanes {
    /// Every member; `None` until it registers.
    filters: std::collections::BTreeMap<NodeId, Option<AcceptanceFilter>>,
}

impl Lanes {
    /// The table of a segment with these modules, none registered yet.
    pub fn with_members(members: impl IntoIterator<Item = NodeId>) -> Self {
        Lanes {
            filters: members.into_iter().map(|n| (n, None)).collect(),
        }
    }

    /// Registers (or replaces) node `node`'s filter, making it a member if it was not.
    /// Returns true when it is new or changed.
    pub fn register(&mut self, node: NodeId, filter: AcceptanceFilter) -> bool {
        self.filters.insert(node, Some(filter)) != Some(Some(filter))
    }

    /// Members whose filter the table holds.
    pub fn registered(&self) -> usize {
        self.filters.values().filter(|f| f.is_some()).count()
    }

    /// Where `frame` goes. A frame whose CRC fails goes to everyone: each controller on the
    /// bus detects it and counts the error (see [`AcceptanceFilter::takes`]).
    pub fn route(&self, frame: &CanFrame) -> Route {
        if !frame.crc_ok() {
            return Route::Shared;
        }
        let mut accepting = Vec::new();
        let mut rejected = false;
        for (node, f) in &self.filters {
            if f.is_none_or(|f| f.accepts(frame)) {
                accepting.push(*node);
            } else {
                rejected = true;
            }
        }
        match (rejected, accepting.is_empty()) {
            (false, _) => Route::Shared,
            (true, true) => Route::Monitors,
            (true, false) => Route::Some(accepting),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::catalog::Message;

    fn f(id: u16, data: &[u8]) -> CanFrame {
        CanFrame::new(id, data).unwrap()
    }

    #[test]
    fn a_module_takes_what_it_acts_on_and_nothing_else() {
        let m = AcceptanceFilter::module(0x12);
        let heartbeat = Message::Heartbeat {
            node: 0x30,
            state: 0,
            vote: None,
        }
        .to_frame();
        assert!(m.accepts(&heartbeat));
        let to_me = Message::ServoCommand {
            target: 0x12,
            centideg: 100,
        };
        let to_other = Message::ServoCommand {
            target: 0x13,
            centideg: 100,
        };
        assert!(m.accepts(&to_me.to_frame()));
        assert!(!m.accepts(&to_other.to_frame()), "another module's command");
        let report = Message::PositionReport {
            node: 0x30,
            centideg: 5,
        };
        assert!(
            !m.accepts(&report.to_frame()),
            "position reports: nobody reads them"
        );
        let observation = Message::Observation {
            node: 0x30,
            byte: 0x50,
        };
        assert!(m.accepts(&observation.to_frame()), "votes are shared");
        assert!(m.accepts(&f(0x312, &[0x08])), "relay command to me");
        assert!(!m.accepts(&f(0x313, &[0x08])));
        assert!(!m.accepts(&f(0x555, &[0xDE, 0xAD])), "dictionary");
        assert!(
            !m.accepts(&f(0x230, &[])),
            "a sensor frame with no data byte"
        );
    }

    #[test]
    fn the_control_channel_form_round_trips_and_refuses_garbage() {
        for filter in [
            AcceptanceFilter::all(),
            AcceptanceFilter::none(),
            AcceptanceFilter::module(0),
            AcceptanceFilter::module(0xFF),
        ] {
            assert_eq!(AcceptanceFilter::from_bytes(&filter.to_bytes()), Ok(filter));
        }
        assert!(AcceptanceFilter::all().is_all());
        assert!(!AcceptanceFilter::module(1).is_all());
        let mut b = AcceptanceFilter::module(1).to_bytes();
        b[4] = 0x80;
        assert!(matches!(
            AcceptanceFilter::from_bytes(&b),
            Err(FilterError::Flags { class: 0x100, .. })
        ));
        let mut b = [0u8; FILTER_BYTES];
        b[8..12].copy_from_slice(&[F_ACCEPT | F_DATA0, 0, 5, 4]);
        assert!(matches!(
            AcceptanceFilter::from_bytes(&b),
            Err(FilterError::EmptyRange { class: 0x200, .. })
        ));
    }

    proptest::proptest! {
        /// A filter from the control channel is outside input: any 32 bytes parse or are
        /// refused, never panic, and what parses comes back byte for byte.
        #[test]
        fn any_bytes_parse_or_are_refused(bytes in proptest::array::uniform32(proptest::num::u8::ANY)) {
            if let Ok(f) = AcceptanceFilter::from_bytes(&bytes) {
                let again = AcceptanceFilter::from_bytes(&f.to_bytes());
                proptest::prop_assert_eq!(again, Ok(f));
            }
        }
    }

    #[test]
    fn routing_narrows_only_what_a_registered_filter_rejects() {
        let mut lanes = Lanes::with_members([0x12, 0x13]);
        let report = f(0x230, &[sensor_op::POSITION, 0, 0]);
        let command = f(0x112, &[0x01, 0, 0]);
        assert_eq!(lanes.route(&report), Route::Shared, "nobody registered yet");
        assert!(lanes.register(0x12, AcceptanceFilter::module(0x12)));
        assert!(
            !lanes.register(0x12, AcceptanceFilter::module(0x12)),
            "same again"
        );
        assert_eq!(lanes.registered(), 1);
        // 0x13 has not registered: it still gets what 0x12 turns down.
        assert_eq!(lanes.route(&report), Route::Some(vec![0x13]));
        assert!(lanes.register(0x13, AcceptanceFilter::module(0x13)));
        assert_eq!(lanes.route(&f(0x730, &[0])), Route::Shared);
        assert_eq!(lanes.route(&command), Route::Some(vec![0x12]));
        assert_eq!(lanes.route(&report), Route::Monitors);
        // A corrupted frame reaches every controller, whatever its id says.
        let bad = command.with_bit_flipped(20);
        assert!(!bad.crc_ok());
        assert_eq!(lanes.route(&bad), Route::Shared);
        assert!(AcceptanceFilter::module(0x13).takes(&bad));
        lanes.register(0x14, AcceptanceFilter::all());
        assert_eq!(lanes.route(&report), Route::Some(vec![0x14]));
    }
}
