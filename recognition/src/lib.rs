//! CKBot configuration recognition (dissertation chapter 3).
//!
//! A modular robot learns its own shape as a [`PortAdjacencyMatrix`] and must find it in a
//! library of known configurations, with the module mapping that lets it run the library's
//! gaits. This crate is pure (no I/O besides loading files):
//!
//! * [`matrix`]: the port adjacency matrix, its validation errors and physical warnings;
//! * [`ckbot`]: `.ckbot` file import and export;
//! * [`canon`]: the exact method, a canonical form with automorphism group ([`group`]);
//! * [`spectral`]: the seed's spectral method (Algorithm 2), kept for comparison;
//! * [`library`]: a folder of configurations indexed for lookup, and recognition;
//! * [`gait`]: remapping a library gait onto the detected modules;
//! * [`families`]: seeded generators of robot shapes for tests and benchmarks.

pub mod bigcount;
pub mod canon;
pub mod ckbot;
pub mod error;
pub mod families;
pub mod gait;
pub mod group;
pub mod library;
pub mod matrix;
pub mod spectral;

pub use bigcount::BigCount;
pub use canon::{CanonicalForm, canonical_form};
pub use ckbot::{CkbotConfig, Gait, GaitMotion, GaitSet, GaitType, Loaded};
pub use error::{LibraryError, MatrixError, ParseError};
pub use group::{AutomorphismGroup, Perm};
pub use library::{Library, Method, Recognition};
pub use matrix::{MatrixWarning, PortAdjacencyMatrix};
