//! The CKBot bus: what travels between processes and how.
//!
//! * [`frame`]: CAN frames (11-bit id, 0..=8 bytes) and IR frames (one byte on one port).
//! * [`envelope`]: the postcard envelope every sample on shared memory carries (origin, sequence,
//!   sim timestamp). Decoding never panics; malformed bytes become a [`envelope::DecodeError`].
//! * [`catalog`]: the one place that assigns CAN ids (Robotics Bus layout) and turns typed
//!   messages into frames and back.
//! * [`clock`]: the shared simulated clock every process reads.
//! * [`membership`]: heartbeat-driven list of live nodes, virtual ids and the coordinator.
//! * [`names`]: the typed name of each process of a run (`module-0x12`, `wire-can0` ...).
//! * [`wire`]: the sans-IO model of one CAN segment (arbitration, bit timing, counters).
//! * [`candump`]: the `candump -l` line format the wire records.
//! * [`logfmt`]: the JSON-lines log format of every process (`<run>/logs/<name>.jsonl`).
//! * [`transport`]: iceoryx2 publish-subscribe + event plumbing, service names and sizing.
//! * [`process`]: the thin shell that runs a wire as its own OS process.

pub mod candump;
pub mod catalog;
pub mod clock;
pub mod envelope;
pub mod frame;
pub mod logfmt;
pub mod membership;
pub mod names;
pub mod process;
pub mod rng;
pub mod stats;
pub mod transport;
pub mod wire;

pub use clock::{SimClock, SimTime};
pub use envelope::{Body, DecodeError, Envelope, FaultCmd, Origin, ShortName};
pub use frame::{CanFrame, FrameError, IrFrame, NodeId, PortSet};
pub use names::ProcessName;
