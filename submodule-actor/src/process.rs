//! The controller's process shell (placeholder until the state machine lands).

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use bus::process::Context;

/// What the launcher tells a submodule controller process.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SubmoduleSpec {
    pub ctx: Context,
    /// The cluster this controller drives (its `Origin::Submodule` tag).
    pub cluster: u8,
    /// The CAN segment of the cluster.
    pub segment: u8,
    /// Folder of `.ckbot` files to recognise against.
    pub library: PathBuf,
    /// `exact` (default) or `spectral`.
    #[serde(default = "default_method")]
    pub method: String,
    /// The library gait number started after a match (1 = the files' "move forward").
    #[serde(default = "default_gait")]
    pub gait: u32,
    /// `sequential` (Algorithm 1 as the seed ran it, default) or `parallel`.
    #[serde(default = "default_discovery")]
    pub discovery: String,
    #[serde(default)]
    pub seed: u64,
}

fn default_method() -> String {
    "exact".into()
}
fn default_gait() -> u32 {
    1
}
fn default_discovery() -> String {
    "sequential".into()
}

/// Runs the controller until SIGTERM/SIGINT.
pub fn run(spec: SubmoduleSpec) -> anyhow::Result<()> {
    anyhow::bail!("submodule controller for cluster {} not built yet", spec.cluster)
}
