//! `summary.json`: what a run did, in the shape the command-line contract fixes.

use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct ModuleSummary {
    pub node_id: u8,
    pub label: Option<String>,
    pub virtual_id: Option<u8>,
    pub alive_at_end: bool,
    pub restarts: u32,
    pub frames_tx: u64,
    pub frames_rx: u64,
    pub rx_dropped: u64,
    pub decode_errors: u64,
    pub unknown_messages: u64,
    pub cpu_seconds: f64,
    pub max_rss_kb: u64,
    pub servo_ticks: u64,
    pub servo_ticks_missed: u64,
    pub position_centideg: Option<i16>,
    pub live_nodes: Vec<u8>,
    pub coordinator: Option<u8>,
    pub ir_rx: u64,
}

#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct ProcessSummary {
    pub name: String,
    pub role: String,
    pub pid: u32,
    pub restarts: u32,
    pub cpu_seconds: f64,
    pub max_rss_kb: u64,
    pub exit: String,
    pub frames_tx: u64,
    pub frames_rx: u64,
    pub decode_errors: u64,
    pub rx_dropped: u64,
    pub extra: serde_json::Value,
    /// Frames its bus recording is missing (a full disk; the wire delivered them all the same).
    #[serde(default)]
    pub unrecorded_frames: u64,
    /// Lines its log is missing.
    #[serde(default)]
    pub log_lines_lost: u64,
}

/// A file of the run that is missing something: which process wrote it, what it lacks, why.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct UnwrittenFile {
    pub process: String,
    #[serde(flatten)]
    pub file: bus::appender::Unwritten,
}

#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct FaultRecord {
    pub sim_s: f64,
    pub action: String,
    pub targets: Vec<String>,
}

#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct Decision {
    /// The command the boards broadcast.
    pub command: String,
    /// When it was broadcast.
    pub sim_s: f64,
    /// How many modules decided on it.
    pub agreeing_modules: usize,
    /// Per module: when it decided on this command.
    pub decided_sim_s: std::collections::BTreeMap<String, f64>,
    /// Per module: when it first played a (Go-synchronised) step of it.
    pub acted_sim_s: std::collections::BTreeMap<String, f64>,
    /// Spread of the moments the modules played their first common step.
    pub step_skew_ms: Option<f64>,
    /// CAN frames between the broadcast and the last module's first step: votes + Go.
    pub can_frames: u64,
    pub vote_frames: u64,
    pub go_frames: u64,
}

/// A field a summary of an older run lacks reads as its default, so the views still open it.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(default)]
pub struct Summary {
    pub scenario: String,
    pub source: String,
    pub seed: u64,
    pub speed: f64,
    pub can_timing: String,
    pub sim_seconds: f64,
    pub wall_seconds: f64,
    pub prefix: String,
    pub run_dir: String,
    pub modules: Vec<ModuleSummary>,
    /// Sim time at which every live module first had the same, complete module list.
    pub membership_agreed_sim_s: Option<f64>,
    pub coordinator: Option<u8>,
    /// Changes of the agreed coordinator after membership was first agreed.
    pub coordinator_changes: u32,
    pub decisions: Vec<Decision>,
    pub faults: Vec<FaultRecord>,
    pub processes: Vec<ProcessSummary>,
    pub total_cpu_seconds: f64,
    pub leftover_processes: Vec<u32>,
    pub leftover_shm_files: Vec<String>,
    /// Files the run could not write all of (a full disk costs recording, not the run): the
    /// bus recordings, logs and stats files, with what each lost and the last error.
    pub unwritten: Vec<UnwrittenFile>,
    pub stopped_by: String,
    /// One entry per (re)discovery of the robot's shape by its submodule controller (empty
    /// without a robot): the discovered matrix, the match and its mapping, the cost.
    #[serde(default)]
    pub recognition: Vec<serde_json::Value>,
    /// The world's truth at the end: configuration name, epoch, node ids per row, and the
    /// matrix in ascending node-id order of the plugged modules.
    #[serde(default)]
    pub shape: Option<serde_json::Value>,
    /// Reconfigurations asked for (timeline and `ckbot chaos reconfigure`).
    #[serde(default)]
    pub reconfigurations: Vec<Reconfiguration>,
}

#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct Reconfiguration {
    pub sim_s: f64,
    /// The ConfigName the modules were re-plugged into.
    pub config: String,
    /// `timeline` or `chaos`.
    pub source: String,
}
