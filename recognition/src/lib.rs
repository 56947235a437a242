//! CKBot configuration recognition (dissertation chapter 3).
//!
//! A modular robot learns its own shape as a [`PortAdjacencyMatrix`] and must find it in a
//! library of known configurations, with the module mapping that lets it run the library's
//! gaits. This crate is pure (no I/O besides loading files):
//!
//! * [`matrix`]: the port adjacency matrix, its validation errors and physical warnings;
//! * [`ckbot`]: `.ckbot` file import and export;
//! * [`canon`]: the exact method, a canonical form with automorphism group ([`group`]);
//! * [`spectral`]: the dissertation's spectral method (Algorithm 2), kept for comparison;
//! * [`library`]: a folder of configurations indexed for lookup, and recognition;
//! * [`gait`]: remapping a library gait onto the detected modules;
//! * [`families`]: seeded generators of robot shapes for tests and benchmarks.
//!
//! ```
//! use recognition::{Library, Method, PortAdjacencyMatrix};
//!
//! let (library, _skipped) = Library::load_dir(&Library::default_dir()).unwrap();
//! // The 4-module Snake as a robot discovered it, modules numbered in another order.
//! let detected = PortAdjacencyMatrix::from_rows(&[
//!     vec![0, 0, 0, 4],
//!     vec![0, 0, 7, 0],
//!     vec![0, 1, 0, 7],
//!     vec![7, 0, 1, 0],
//! ])
//! .unwrap();
//! let r = library.recognize(&detected, Method::Exact);
//! let snake = r.matched.unwrap();
//! assert_eq!(library.entries()[snake].config.name, "Snake");
//! let mapping = r.mapping.clone().unwrap(); // detected module i plays library module mapping[i]
//! assert_eq!(mapping, [3, 0, 1, 2]);
//! let lib = &library.entries()[snake].config.matrix;
//! assert!(detected.maps_onto(lib, &mapping)); // A[i][k] == A_lib[mapping[i]][mapping[k]]
//! // Run the library's gait 1 on the detected modules.
//! let gait = library.remapped_gait(snake, 1, &mapping).unwrap();
//! assert_eq!(gait.number, 1);
//! ```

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
