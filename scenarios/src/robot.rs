//! Robots placed by a `.ckbot` file: the scenario's `[robot]` table.
//!
//! Which module process plays which row of the ConnMatrix ([`assign`], [`pool_ids`] ...) is the
//! world's placement (`world::placement`), re-exported here: the launcher places the robot with
//! it when it starts the processes, the world when a reconfiguration re-plugs the modules, so
//! both compute the same placement from one implementation.

use std::path::PathBuf;

pub use world::placement::{
    FIRST_ID, LAST_ID, MAX_POOL, Placement, assign, links_of, matrix_by_node_id, pool_ids,
};

/// A scenario's `[robot]`: the shape, the library it is recognised against and the controller's
/// settings. Paths are resolved (relative to the scenario file) when the scenario is loaded.
#[derive(Clone, Debug, PartialEq)]
pub struct Robot {
    /// The `.ckbot` file of the starting shape.
    pub config: PathBuf,
    /// Its `ConfigName`.
    pub name: String,
    /// Its ConnMatrix (row `i`, column `j`: the port of module `i` that touches module `j`).
    pub rows: Vec<Vec<u8>>,
    /// Folder of `.ckbot` files: what the controller recognises against, and where
    /// `reconfigure:<ConfigName>` looks names up.
    pub library: PathBuf,
    /// Module processes of the run (at least the largest shape the robot takes).
    pub pool: usize,
    /// The pool as the scenario or command line gave it (`None`: sized to the largest shape).
    pub modules: Option<usize>,
    /// How the controller recognises the shape it discovers.
    pub method: recognition::Method,
    /// The library gait number started after a match.
    pub gait: u32,
    /// How the controller schedules Algorithm 1's talk rounds.
    pub discovery: submodule_actor::Plan,
}
