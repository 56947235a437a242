//! `<run>/faults.jsonl`: one line per executed timeline action (written by the launcher as it
//! acts) or per fault a view injected (`ckbot top` keys), so live views see faults at once.
//! A finished run without that file falls back to `summary.json`'s `faults`; live board
//! commands of `ckbot broadcast` (its own `broadcasts.jsonl`) are read as commands too.
//!
//! A line: `{"wall_us":..,"sim_s":8.0,"action":"8:kill:0x12","kind":"kill",
//! "targets":["module-0x12"],"source":"launcher"}`.

use std::path::{Path, PathBuf};

use bus::ProcessName;
use serde::{Deserialize, Serialize};

use crate::rundir::RunDir;
use crate::summary::FaultRecord;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FaultLine {
    #[serde(default)]
    pub wall_us: u64,
    pub sim_s: f64,
    pub action: String,
    #[serde(default)]
    pub kind: String,
    #[serde(default)]
    pub targets: Vec<String>,
    #[serde(default)]
    pub source: String,
}

pub fn path(run_dir: &Path) -> PathBuf {
    run_dir.join("faults.jsonl")
}

/// The verb of a timeline text `T:ACTION[:ARG...]` (`8:kill:0x12` -> `kill`).
pub fn kind_of(action: &str) -> String {
    action.split(':').nth(1).unwrap_or(action).to_string()
}

/// Appends what the launcher just did (best effort: a view must never fail a run).
pub fn append(run_dir: &Path, r: &FaultRecord) {
    append_line(
        run_dir,
        &FaultLine {
            wall_us: bus::logfmt::wall_us(),
            sim_s: r.sim_s,
            action: r.action.clone(),
            kind: kind_of(&r.action),
            targets: r.targets.clone(),
            source: "launcher".into(),
        },
    );
}

pub fn append_line(run_dir: &Path, line: &FaultLine) {
    let Ok(mut text) = serde_json::to_string(line) else {
        return;
    };
    text.push('\n');
    // Several processes append here (the launcher, every `ckbot top`): an exclusive flock on
    // the file around the append, so one writer's cut-back after a short write (or its trim of
    // a torn tail) never touches another writer's line.
    let held = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path(run_dir))
        .ok()
        .filter(|f| {
            use std::os::fd::AsRawFd;
            // SAFETY: flock on a descriptor we own; released when `held` is dropped.
            unsafe { libc::flock(f.as_raw_fd(), libc::LOCK_EX) == 0 }
        });
    // Whole lines only: on a full disk the line is lost (the summary still has the fault),
    // never torn.
    bus::appender::LineAppender::open(path(run_dir), bus::appender::Unit::LogLines)
        .append(text.as_bytes(), 1);
    drop(held);
}

/// Every fault of a run, in time order.
pub fn read(run_dir: &Path) -> Vec<FaultLine> {
    read_counted(run_dir, false).lines
}

/// Every fault of a run in time order, with the lines of `faults.jsonl` that did not parse
/// (`ckbot export` reports them; `live`: see [`super::read_lines`]).
pub(crate) fn read_counted(run_dir: &Path, live: bool) -> super::Read<FaultLine> {
    let mut read = super::read_lines(&path(run_dir), live, |l| serde_json::from_str(l).ok());
    let out = &mut read.lines;
    let Ok(run) = RunDir::open(run_dir) else {
        return read;
    };
    if out.is_empty()
        && let Ok(summary) = run.summary()
    {
        for r in summary.faults {
            out.push(FaultLine {
                wall_us: 0,
                sim_s: r.sim_s,
                kind: kind_of(&r.action),
                action: r.action,
                targets: r.targets,
                source: "summary".into(),
            });
        }
    }
    // Live board commands given with `ckbot broadcast` (it keeps its own file).
    let clock = run.clock().ok();
    for b in crate::cmd_broadcast::read(&run) {
        out.push(FaultLine {
            wall_us: clock
                .map(|c| super::wall_of_sim(&c, b.sim_s) as u64)
                .unwrap_or(0),
            sim_s: b.sim_s,
            action: format!("{:.3}:broadcast:{}", b.sim_s, b.command),
            kind: "broadcast".into(),
            targets: vec![ProcessName::World.to_string()],
            source: "ckbot broadcast".into(),
        });
    }
    out.sort_by(|a, b| a.sim_s.total_cmp(&b.sim_s));
    read
}

/// Whether a kind is a command rather than a fault (no window).
pub fn is_command(kind: &str) -> bool {
    matches!(kind, "servo" | "broadcast" | "walk" | "gait")
}

/// A time window in which a process was under a fault.
#[derive(Clone, Debug, PartialEq)]
pub struct Window {
    pub target: String,
    pub kind: String,
    pub from_s: f64,
    /// `None`: still active.
    pub to_s: Option<f64>,
}

/// Fault windows: kill until restart, pause until resume, other faults until `heal` (which
/// ends every window); `restart` itself is a zero-length window.
pub fn windows(faults: &[FaultLine]) -> Vec<Window> {
    let mut out: Vec<Window> = Vec::new();
    for f in faults {
        if is_command(&f.kind) {
            continue;
        }
        let close = |out: &mut Vec<Window>, target: &str, kinds: &[&str]| {
            for w in out.iter_mut() {
                if w.to_s.is_none() && w.target == target && kinds.contains(&w.kind.as_str()) {
                    w.to_s = Some(f.sim_s);
                }
            }
        };
        match f.kind.as_str() {
            "heal" => {
                for w in out.iter_mut().filter(|w| w.to_s.is_none()) {
                    w.to_s = Some(f.sim_s);
                }
            }
            "resume" | "cont" => {
                for t in &f.targets {
                    close(&mut out, t, &["pause", "stop"]);
                }
            }
            "restart" => {
                for t in &f.targets {
                    close(&mut out, t, &["kill", "pause", "stop"]);
                    out.push(Window {
                        target: t.clone(),
                        kind: "restart".into(),
                        from_s: f.sim_s,
                        to_s: Some(f.sim_s),
                    });
                }
            }
            kind => {
                for t in &f.targets {
                    out.push(Window {
                        target: t.clone(),
                        kind: kind.to_string(),
                        from_s: f.sim_s,
                        to_s: None,
                    });
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn f(sim_s: f64, action: &str, targets: &[&str]) -> FaultLine {
        FaultLine {
            wall_us: 0,
            sim_s,
            action: action.into(),
            kind: kind_of(action),
            targets: targets.iter().map(|s| s.to_string()).collect(),
            source: String::new(),
        }
    }

    #[test]
    fn windows_open_and_close() {
        let faults = [
            f(1.0, "1:servo:all:100", &["module-0x12"]),
            f(2.0, "2:kill:0x12", &["module-0x12"]),
            f(3.0, "3:pause:0x15", &["module-0x15"]),
            f(4.0, "4:restart:0x12", &["module-0x12"]),
            f(5.0, "5:resume:0x15", &["module-0x15"]),
            f(6.0, "6:kill:0x17", &["module-0x17"]),
        ];
        let w = windows(&faults);
        assert_eq!(w.len(), 4);
        assert_eq!(
            (w[0].kind.as_str(), w[0].from_s, w[0].to_s),
            ("kill", 2.0, Some(4.0))
        );
        assert_eq!((w[1].kind.as_str(), w[1].to_s), ("pause", Some(5.0)));
        assert_eq!((w[2].kind.as_str(), w[2].to_s), ("restart", Some(4.0)));
        assert_eq!((w[3].target.as_str(), w[3].to_s), ("module-0x17", None));
    }
}
