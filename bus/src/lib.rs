//! The CKBot bus: what travels between processes and how.
//!
//! * [`frame`]: CAN frames (11-bit id, 0..=8 bytes) and IR frames (one byte on one port).
//! * [`envelope`]: the postcard envelope every sample on shared memory carries (origin, sequence,
//!   sim timestamp). Decoding never panics; malformed bytes become a [`envelope::DecodeError`].
//! * [`catalog`]: the one place that assigns CAN ids (Robotics Bus layout) and turns typed
//!   messages into frames and back.
//! * [`time`]: sim time, the timeline every actor runs on.
//! * [`membership`]: heartbeat-driven list of live nodes, virtual ids and the coordinator.
//! * [`names`]: the typed name of each process of a run (`module-0x12`, `wire-can0` ...).
//! * [`acceptance`]: acceptance filters (which frames a receiver wants) and the wire's
//!   routing of each frame to the shared fan-out, personal lanes or the monitors.
//! * [`wire`]: the sans-IO model of one CAN segment (arbitration, bit timing, counters).
//! * [`candump`]: the `candump -l` line format the wire records.
//! * [`logfmt`]: the JSON-lines log format of every process (`<run>/logs/<name>.jsonl`).
//! * [`appender`]: whole-line appends that a full disk cannot tear, counting what they lose
//!   (the bus recordings and the logs write through it).
//! * [`stats`]: the per-process counters file of the run folder.
//! * [`rng`]: the seeded generator of every random choice.
//! * [`sae`]: self-reassembly's shared values: the one parameter set, the calibration curve,
//!   camera frames, LED patterns and gait codes.
//!
//! Everything here is plain data and sans-IO state machines: no IPC, no clock (but for the file
//! writes of [`logfmt`] and [`appender`] and the stats file). The iceoryx2
//! transport, the shared clock and the process shells (the wire's among them) are the `shell`
//! crate's.

pub mod acceptance;
pub mod appender;
pub mod candump;
pub mod catalog;
pub mod envelope;
pub mod frame;
pub mod logfmt;
pub mod membership;
pub mod names;
pub mod rng;
pub mod sae;
pub mod stats;
pub mod time;
pub mod wire;

pub use envelope::{
    AckOutcome, Body, DecodeError, Envelope, FaultCmd, FrameBody, MAX_FRAME_BLOBS, Origin, Refusal,
    ShortName,
};
pub use frame::{CanFrame, FrameError, IrFrame, NodeId, PortSet};
pub use names::{MAX_RUN_MODULES, ModuleAddr, ProcessName};
pub use time::SimTime;
