//! The submodule controller of one CKBot cluster (seed chapter 3, sections 3.1, 3.3, 3.4).
//!
//! The modules do not know their shape. The controller finds it out: it waits for the module
//! list from heartbeats, runs Algorithm 1 (each module in turn talks, blinking its id on all 7
//! IR ports, while the others listen; then every module reports its 1 x 7 sighting array),
//! builds the port adjacency matrix ([`sightings`]), recognises it against the configuration
//! library and sends every module its column of the matched gait through the mapping
//! ([`controller`]). [`sae`] is chapter 5's self-reassembly controller (fig 5.7) built on the
//! same discovery. The `shell` crate runs it as an OS process; the simulation drives the same
//! state machine on virtual time.

pub mod controller;
pub mod sae;
pub mod sightings;

pub use controller::{Controller, ControllerConfig, DiscoveryReport, Event, Input, Output, Plan};
pub use sae::{SaeConfig, SaeController, SaeEvent};
pub use sightings::{Assembled, Problem};
