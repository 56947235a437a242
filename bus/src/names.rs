//! Names of the processes of a run: `wire-can0`, `world`, `module-0x12`, `submodule-0`, `camera-0`.
//!
//! A name is how the launcher, the run folder (`logs/<name>.jsonl`, `stats/<name>.json`), the views
//! and the fault pipeline refer to one process. It is a type so that a name is built in one place
//! and read back in one place: `Display` writes it, `FromStr` parses it, and the two round-trip.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Deserializer, Serialize, Serializer};

use crate::frame::NodeId;

/// One process of a run, by role and identity.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum ProcessName {
    /// The wire of CAN segment N (`wire-canN`).
    Wire(u8),
    /// The world: floor, light, IR (`world`).
    World,
    /// One CKBot module, by its CAN node id (`module-0x12`).
    Module(NodeId),
    /// The submodule controller of cluster N (`submodule-N`).
    Submodule(u8),
    /// The smart camera of cluster N (`camera-N`).
    Camera(u8),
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
        }
    }

    /// The module's node id, for module processes.
    pub fn node(self) -> Option<NodeId> {
        match self {
            ProcessName::Module(id) => Some(id),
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
            ProcessName::Module(id) => write!(f, "module-{id:#04x}"),
            ProcessName::Submodule(c) => write!(f, "submodule-{c}"),
            ProcessName::Camera(c) => write!(f, "camera-{c}"),
        }
    }
}

/// A string that is not the name of a process of a run.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "'{0}' is not a process name (expected wire-can<N>, world, module-0x<id>, submodule-<N> or camera-<N>)"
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
        if let Some(hex) = s.strip_prefix("module-") {
            let hex = hex.strip_prefix("0x").unwrap_or(hex);
            if hex.is_empty() || hex.len() > 2 {
                return Err(bad());
            }
            return u8::from_str_radix(hex, 16)
                .map(ProcessName::Module)
                .map_err(|_| bad());
        }
        if let Some(c) = s.strip_prefix("submodule-") {
            return number(c).map(ProcessName::Submodule);
        }
        if let Some(c) = s.strip_prefix("camera-") {
            return number(c).map(ProcessName::Camera);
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
            ProcessName::Module(0x12),
            ProcessName::Module(0),
            ProcessName::Module(0xff),
            ProcessName::Submodule(2),
            ProcessName::Camera(1),
        ];
        for n in names {
            assert_eq!(n.to_string().parse::<ProcessName>(), Ok(n), "{n}");
        }
        assert_eq!(ProcessName::Module(0x12).to_string(), "module-0x12");
        assert_eq!(ProcessName::Wire(0).to_string(), "wire-can0");
    }

    #[test]
    fn a_module_name_without_0x_still_parses_and_junk_is_refused() {
        assert_eq!("module-ff".parse(), Ok(ProcessName::Module(0xff)));
        for junk in [
            "",
            "module-",
            "module-0x123",
            "wire-",
            "wire-can",
            "cam-1",
            "worlds",
        ] {
            assert!(junk.parse::<ProcessName>().is_err(), "{junk}");
        }
    }
}
