//! Per-process counters, written to `<run>/stats/<name>.json` so the launcher can summarise a
//! run even for processes that were killed (the file is rewritten every sim second, atomically).

use serde::{Deserialize, Serialize};
use std::path::Path;

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ProcessStats {
    pub role: String,
    pub name: String,
    pub pid: u32,
    pub node_id: Option<u8>,
    pub virtual_id: Option<u8>,
    pub sim_s: f64,
    pub frames_tx: u64,
    pub frames_rx: u64,
    /// Samples the subscriber lost to overflow, found from gaps in the wire's sequence numbers.
    pub rx_dropped: u64,
    pub decode_errors: u64,
    /// Frames that decoded but are not catalog messages.
    pub unknown_messages: u64,
    pub ir_tx: u64,
    pub ir_rx: u64,
    pub servo_ticks: u64,
    /// Servo periods that passed without a tick (the process woke too late).
    pub servo_ticks_missed: u64,
    pub live_nodes: Vec<u8>,
    pub coordinator: Option<u8>,
    /// Sim time at which this process first saw the full expected membership.
    pub membership_complete_sim_s: Option<f64>,
    pub position_centideg: Option<i16>,
    /// This module's current vote (its last shared IR observation), by command name.
    #[serde(default)]
    pub vote: Option<String>,
    /// The decision it acts on.
    #[serde(default)]
    pub decision: Option<String>,
    /// The last gait step it played.
    #[serde(default)]
    pub gait_step: Option<u16>,
    /// Enthusiasm scale of the decision (1 outside that mode).
    #[serde(default)]
    pub scale: Option<f64>,
    /// Every decision it took, in order.
    #[serde(default)]
    pub decisions: Vec<DecisionStat>,
    /// Free-form extra counters of a role (wire counters, IR routing counts...).
    #[serde(default)]
    pub extra: serde_json::Value,
    /// Files this process could not write all of (a full disk): its bus recording, its log,
    /// this stats file. Empty while everything was written.
    #[serde(default)]
    pub unwritten: Vec<crate::appender::Unwritten>,
}

/// One decision of one module.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DecisionStat {
    pub command: String,
    pub decided_sim_s: f64,
    pub agreeing: usize,
    pub total: usize,
    /// The first Go step it played for this decision, and when.
    pub first_step: Option<u16>,
    pub first_step_sim_s: Option<f64>,
}

impl ProcessStats {
    /// Writes atomically (temp file + rename), so a reader never sees half a file. A failed
    /// write (a full disk) leaves the previous file as it was and no temp file behind.
    pub fn write_to(&self, path: &Path) -> std::io::Result<()> {
        let tmp = path.with_extension("json.tmp");
        let bytes = serde_json::to_vec_pretty(self).map_err(std::io::Error::other)?;
        let written = std::fs::write(&tmp, bytes).and_then(|()| std::fs::rename(&tmp, path));
        if written.is_err() {
            // Half a temp file would hold space on the full disk and lie around afterwards.
            let _ = std::fs::remove_file(&tmp);
        }
        written
    }

    pub fn read_from(path: &Path) -> std::io::Result<Self> {
        let bytes = std::fs::read(path)?;
        serde_json::from_slice(&bytes).map_err(std::io::Error::other)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_failed_write_keeps_the_previous_file_and_leaves_no_temp_file() {
        let dir = std::env::temp_dir().join(format!("ckbot-stats-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("wire-can0.json");
        let first = ProcessStats {
            name: "wire-can0".into(),
            frames_tx: 7,
            ..Default::default()
        };
        first.write_to(&path).unwrap();
        // A folder where the file should go: the rename fails after the temp file was written.
        let blocked = dir.join("blocked.json");
        std::fs::create_dir_all(blocked.join("inside")).unwrap();
        assert!(first.write_to(&blocked).is_err());
        assert!(!dir.join("blocked.json.tmp").exists(), "temp file removed");
        // A disk that is full: the temp file cannot be written.
        let full = Path::new("/dev/full");
        if full.exists() {
            let tmp_is_full = dir.join("full.json.tmp");
            std::os::unix::fs::symlink(full, &tmp_is_full).unwrap();
            assert!(first.write_to(&dir.join("full.json")).is_err());
            assert!(!dir.join("full.json").exists());
            assert!(!tmp_is_full.exists(), "temp file removed");
        }
        assert_eq!(ProcessStats::read_from(&path).unwrap(), first);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
