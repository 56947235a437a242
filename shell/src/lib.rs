//! The process shells: everything that makes an actor an OS process, and nothing else.
//!
//! The actor crates (`bus`'s wire, `world`, `module-actor`, `submodule-actor`,
//! `camera-actor`) and the simulation are sans-IO state machines and depend on no IPC crate;
//! this crate is where iceoryx2, the machine's monotonic clock and the run folder's files
//! meet them.
//!
//! * [`transport`]: iceoryx2 publish-subscribe + event plumbing, service names and sizing.
//! * [`clock`]: the shared simulated clock every process reads off CLOCK_MONOTONIC.
//! * [`context`]: the run context a child gets, the power-on barrier, logging, its spec.
//! * [`iox_log`]: iceoryx2's own log lines into tracing (so into each process's JSON log).
//! * [`sched`]: a short scheduler slice for the deadline-bound wake-ups of a running shell.
//! * [`event_loop`]: the one WaitSet loop every shell runs ([`Shell`]: drain the inputs into
//!   the state machine, carry out its outputs, sleep until the next deadline).
//! * [`wire`], [`world`], [`module`], [`submodule`], [`camera`]: the five shells, each only
//!   decode, `handle`, encode.
//!
//! The launcher starts every child by re-executing its own binary (`ckbot wire|world|module|
//! submodule|camera <spec>`), which calls the `run` of the matching shell here.

pub mod camera;
pub mod clock;
pub mod context;
pub mod event_loop;
pub mod iox_log;
pub mod module;
pub mod sched;
pub mod submodule;
pub mod transport;
pub mod wire;
pub mod world;

pub use clock::{SimClock, monotonic_ns};
pub use context::{Context, clock_path, die_with_parent, init_logging, read_spec, ready_path};
pub use event_loop::Shell;
pub use wire::{bus_log_path, iface};
