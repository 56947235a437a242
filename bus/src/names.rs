//! Names of the processes of a run: `wire-can0`, `world`, `module-0x12`, `module-can1-0x12`,
//! `submodule-0`, `camera-0`, and the address of a module in a run ([`ModuleAddr`]).
//!
//! A name is how the launcher, the run folder (`logs/<name>.jsonl`, `stats/<name>.json`), the views
//! and the fault pipeline refer to one process. It is a type so that a name is built in one place
//! and read back in one place: `Display` writes it, `FromStr` parses it, and the two round-trip.
//!
//! A CAN node id is one byte and unique on its segment only (a segment holds at most 256
//! modules), so what names a module in a run is its segment and its node id together. A module
//! of segment 0 is written as before (`0x12`, `module-0x12`): a single robot's names do not
//! change; one of segment N is `canN-0x12` (`module-canN-0x12`).

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Deserializer, Serialize, Serializer};

use crate::frame::NodeId;

/// Most modules one run holds: two full segments. The run-wide channels (IR to the world,
/// acknowledgements to the launcher) take one sender per module, and are sized for this.
pub const MAX_RUN_MODULES: usize = 512;

/// A module's address in a run: its CAN segment and its node id there.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct ModuleAddr {
    pub segment: u8,
    pub node: NodeId,
}

impl ModuleAddr {
    pub const fn new(segment: u8, node: NodeId) -> ModuleAddr {
        ModuleAddr { segment, node }
    }

    /// An address with the node part read by `node` (`canN-<node>`, or `<node>` on segment 0):
    /// one grammar for the segment, while each context keeps its own way of writing an id
    /// (a target takes `21` as decimal, a process name `ff` as hex).
    pub fn parse_with(s: &str, node: impl Fn(&str) -> Option<NodeId>) -> Option<ModuleAddr> {
        match s.strip_prefix("can") {
            Some(rest) => {
                let (seg, id) = rest.split_once('-')?;
                if seg.is_empty() || !seg.bytes().all(|b| b.is_ascii_digit()) {
                    return None;
                }
                Some(ModuleAddr::new(seg.parse().ok()?, node(id)?))
            }
            None => node(s).map(ModuleAddr::from),
        }
    }
}

/// A bare node id is a module of segment 0 (a single robot's one bus).
impl From<NodeId> for ModuleAddr {
    fn from(node: NodeId) -> ModuleAddr {
        ModuleAddr { segment: 0, node }
    }
}

/// `0x12` on segment 0, `can1-0x12` on segment 1.
impl fmt::Display for ModuleAddr {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.segment != 0 {
            write!(f, "can{}-", self.segment)?;
        }
        write!(f, "{:#04x}", self.node)
    }
}

/// A string that is not a module address.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("'{0}' is not a module address (expected 0x<id> or can<N>-0x<id>)")]
pub struct BadModuleAddr(pub String);

impl FromStr for ModuleAddr {
    type Err = BadModuleAddr;

    /// `0x12`, `12` (hex, segment 0), `can1-0x12`, `can0-12`.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let hex = |id: &str| {
            let hex = id.strip_prefix("0x").unwrap_or(id);
            if hex.is_empty() || hex.len() > 2 || !hex.bytes().all(|b| b.is_ascii_hexdigit()) {
                return None;
            }
            u8::from_str_radix(hex, 16).ok()
        };
        ModuleAddr::parse_with(s, hex).ok_or_else(|| BadModuleAddr(s.to_string()))
    }
}

// In JSON (stats, summaries) an address is its text (`"0x12"`, `"can1-0x12"`), readable and a
// map key; in postcard (envelopes on shared memory) it is its two bytes.
impl Serialize for ModuleAddr {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        if s.is_human_readable() {
            s.collect_str(self)
        } else {
            (self.segment, self.node).serialize(s)
        }
    }
}

impl<'de> Deserialize<'de> for ModuleAddr {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        if d.is_human_readable() {
            let text = String::deserialize(d)?;
            text.parse().map_err(serde::de::Error::custom)
        } else {
            let (segment, node) = <(u8, NodeId)>::deserialize(d)?;
            Ok(ModuleAddr { segment, node })
        }
    }
}

/// One process of a run, by role and identity.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum ProcessName {
    /// The wire of CAN segment N (`wire-canN`).
    Wire(u8),
    /// The world: floor, light, IR (`world`).
    World,
    /// One CKBot module, by its segment and CAN node id (`module-0x12`, `module-can1-0x12`).
    Module(ModuleAddr),
    /// The submodule controller of cluster N (`submodule-N`).
    Submodule(u8),
    /// The smart camera of cluster N (`camera-N`).
    Camera(u8),
    /// The bridge of emulated or real host N (`bridge-N`): carries the run's services
    /// between that host's iceoryx2 instance and the others' (`--hosts`, issue 16).
    Bridge(u8),
}

impl ProcessName {
    /// The role word logs and stats carry (`wire`, `world`, `module`, `submodule`, `camera`).
    pub fn role(self) -> &'static str {
        match self {
            ProcessName::Wire(_) => "wire",
            ProcessName::World => "world",
            ProcessName::Module(_) => "module",
            ProcessName::Submodule(_) => "submodule",
            ProcessName::Camera(_) => "camera",
            ProcessName::Bridge(_) => "bridge",
        }
    }

    /// The module process of `node` on segment 0 (a single robot's modules).
    pub fn module(node: NodeId) -> ProcessName {
        ProcessName::Module(ModuleAddr::from(node))
    }

    /// The module's address, for module processes.
    pub fn module_addr(self) -> Option<ModuleAddr> {
        match self {
            ProcessName::Module(a) => Some(a),
            _ => None,
        }
    }

    /// The CAN segment of a wire process.
    pub fn segment(self) -> Option<u8> {
        match self {
            ProcessName::Wire(seg) => Some(seg),
            _ => None,
        }
    }
}

impl fmt::Display for ProcessName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ProcessName::Wire(seg) => write!(f, "wire-can{seg}"),
            ProcessName::World => f.write_str("world"),
            ProcessName::Module(a) => write!(f, "module-{a}"),
            ProcessName::Submodule(c) => write!(f, "submodule-{c}"),
            ProcessName::Camera(c) => write!(f, "camera-{c}"),
            ProcessName::Bridge(h) => write!(f, "bridge-{h}"),
        }
    }
}

/// A string that is not the name of a process of a run.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "'{0}' is not a process name (expected wire-can<N>, world, module-0x<id>, module-can<N>-0x<id>, submodule-<N>, camera-<N> or bridge-<N>)"
)]
pub struct BadProcessName(pub String);

impl FromStr for ProcessName {
    type Err = BadProcessName;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let bad = || BadProcessName(s.to_string());
        let number = |digits: &str| digits.parse::<u8>().map_err(|_| bad());
        if s == "world" {
            return Ok(ProcessName::World);
        }
        if let Some(seg) = s.strip_prefix("wire-can") {
            return number(seg).map(ProcessName::Wire);
        }
        if let Some(addr) = s.strip_prefix("module-") {
            return addr.parse().map(ProcessName::Module).map_err(|_| bad());
        }
        if let Some(c) = s.strip_prefix("submodule-") {
            return number(c).map(ProcessName::Submodule);
        }
        if let Some(c) = s.strip_prefix("camera-") {
            return number(c).map(ProcessName::Camera);
        }
        if let Some(h) = s.strip_prefix("bridge-") {
            return number(h).map(ProcessName::Bridge);
        }
        Err(bad())
    }
}

// Serialized as its text form, so `processes.json` and stats files stay readable.
impl Serialize for ProcessName {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

impl<'de> Deserialize<'de> for ProcessName {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let text = String::deserialize(d)?;
        text.parse().map_err(serde::de::Error::custom)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_name_round_trips_through_its_text() {
        let names = [
            ProcessName::Wire(0),
            ProcessName::Wire(12),
            ProcessName::World,
            ProcessName::module(0x12),
            ProcessName::module(0),
            ProcessName::module(0xff),
            ProcessName::Module(ModuleAddr::new(1, 0x12)),
            ProcessName::Module(ModuleAddr::new(255, 0)),
            ProcessName::Submodule(2),
            ProcessName::Camera(1),
        ];
        for n in names {
            assert_eq!(n.to_string().parse::<ProcessName>(), Ok(n), "{n}");
        }
        assert_eq!(ProcessName::module(0x12).to_string(), "module-0x12");
        assert_eq!(
            ProcessName::Module(ModuleAddr::new(1, 0x12)).to_string(),
            "module-can1-0x12"
        );
        assert_eq!(ProcessName::Wire(0).to_string(), "wire-can0");
    }

    #[test]
    fn a_module_name_without_0x_still_parses_and_junk_is_refused() {
        assert_eq!("module-ff".parse(), Ok(ProcessName::module(0xff)));
        assert_eq!("module-can0-0x12".parse(), Ok(ProcessName::module(0x12)));
        for junk in [
            "",
            "module-",
            "module-0x123",
            "module-can-0x12",
            "module-can1",
            "module-can256-0x12",
            "module-can+1-0x12",
            "module-0x+1",
            "wire-",
            "wire-can",
            "cam-1",
            "worlds",
        ] {
            assert!(junk.parse::<ProcessName>().is_err(), "{junk}");
        }
    }

    #[test]
    fn a_module_address_reads_back_and_segment_zero_keeps_the_bare_id() {
        assert_eq!(ModuleAddr::new(0, 0x12).to_string(), "0x12");
        assert_eq!(ModuleAddr::new(1, 0x05).to_string(), "can1-0x05");
        assert_eq!("can0-0x12".parse(), Ok(ModuleAddr::from(0x12)));
        assert_eq!("12".parse(), Ok(ModuleAddr::from(0x12)));
        // The segment's grammar is shared; the id is read the way the caller writes ids.
        let decimal = |id: &str| id.parse::<u8>().ok();
        assert_eq!(
            ModuleAddr::parse_with("can1-21", decimal),
            Some(ModuleAddr::new(1, 21))
        );
        assert_eq!(
            ModuleAddr::parse_with("21", decimal),
            Some(ModuleAddr::from(21))
        );
        assert_eq!(ModuleAddr::parse_with("can-21", decimal), None);
        for junk in [
            "",
            "can1-",
            "can-0x1",
            "canx-0x1",
            "can1-0x100",
            "0x",
            "can1_0x12",
        ] {
            assert!(junk.parse::<ModuleAddr>().is_err(), "{junk}");
        }
    }

    #[test]
    fn an_address_is_text_in_json_and_two_bytes_in_postcard() {
        let a = ModuleAddr::new(1, 0x12);
        assert_eq!(serde_json::to_string(&a).unwrap(), "\"can1-0x12\"");
        assert_eq!(
            serde_json::from_str::<ModuleAddr>("\"0x05\"").unwrap(),
            ModuleAddr::from(5)
        );
        assert!(serde_json::from_str::<ModuleAddr>("\"can1\"").is_err());
        let bytes = postcard::to_allocvec(&a).unwrap();
        assert_eq!(bytes, [1, 0x12]);
        assert_eq!(postcard::from_bytes::<ModuleAddr>(&bytes).unwrap(), a);
    }

    proptest::proptest! {
        #[test]
        fn every_module_address_round_trips(segment: u8, node: u8) {
            let a = ModuleAddr::new(segment, node);
            proptest::prop_assert_eq!(a.to_string().parse::<ModuleAddr>(), Ok(a));
            let p = ProcessName::Module(a);
            proptest::prop_assert_eq!(p.to_string().parse::<ProcessName>(), Ok(p));
        }
    }
}
