//! `ckbot ps`: the processes of a run, live or finished.
//!
//! A row per child of the launcher from `processes.json`, its state checked against the
//! process table now (a paused process shows `paused` whoever paused it: `/proc` says `T`),
//! and its counters from its stats file.

use std::path::PathBuf;

use clap::Args;
use serde::Serialize;

use bus::ProcessName;

use crate::rundir::{ExitStatus, ProcessState, Role, RunDir};

#[derive(Args, Debug)]
pub struct PsArgs {
    /// Run folder (default: the newest under runs/).
    #[arg(long)]
    pub run_dir: Option<PathBuf>,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// One row of `ckbot ps` (the `--json` output is a list of these).
#[derive(Clone, Debug, Serialize)]
pub struct PsRow {
    pub name: ProcessName,
    pub role: Role,
    pub pid: Option<u32>,
    pub node_id: Option<u8>,
    pub virtual_id: Option<u8>,
    /// running / paused (SIGSTOP) / backoff (the supervisor restarts it soon) / exited.
    pub state: ProcessState,
    pub restarts: u32,
    /// The host it runs on (`--hosts`; 0 on one machine).
    pub host: u8,
    pub last_exit: ExitStatus,
    pub sim_s: Option<f64>,
    pub frames_tx: Option<u64>,
    pub frames_rx: Option<u64>,
}

/// The newest run folder under `runs/` (names start with a UTC timestamp, so they sort by time).
pub fn newest_run() -> Option<PathBuf> {
    RunDir::newest_under(std::path::Path::new(crate::rundir::RUNS))
        .ok()
        .map(|r| r.path().to_path_buf())
}

/// The rows of a run now.
pub fn rows(dir: &RunDir) -> Result<Vec<PsRow>, crate::rundir::RunDirError> {
    Ok(dir
        .processes()?
        .processes
        .into_iter()
        .map(|p| {
            let stats = dir.stats(p.name).ok();
            PsRow {
                name: p.name,
                role: p.role,
                pid: p.pid,
                node_id: p.node_id,
                virtual_id: stats.as_ref().and_then(|s| s.virtual_id),
                state: p.observed_state(),
                restarts: p.restarts,
                host: p.host,
                last_exit: p.last_exit,
                sim_s: stats.as_ref().map(|s| s.sim_s),
                frames_tx: stats.as_ref().map(|s| s.frames_tx),
                frames_rx: stats.as_ref().map(|s| s.frames_rx),
            }
        })
        .collect())
}

pub fn ps(args: &PsArgs) -> anyhow::Result<i32> {
    let rows = match RunDir::given_or_newest(args.run_dir.as_deref())
        .and_then(|dir| rows(&dir).map(|r| (dir, r)))
    {
        Ok(r) => r,
        Err(e) => {
            eprintln!("ckbot ps: {e}");
            return Ok(crate::EXIT_BAD_INPUT as i32);
        }
    };
    let (dir, rows) = rows;
    if args.json {
        println!("{}", serde_json::to_string(&rows)?);
        return Ok(0);
    }
    let opt = |v: Option<String>| v.unwrap_or_else(|| "-".into());
    println!("run {}", dir.path().display());
    println!(
        "{:<16} {:<9} {:>8} {:>6} {:>4} {:<8} {:>8} {:>9} {:>9}",
        "NAME", "ROLE", "PID", "NODE", "VID", "STATE", "RESTARTS", "TX", "RX"
    );
    for r in rows {
        println!(
            "{:<16} {:<9} {:>8} {:>6} {:>4} {:<8} {:>8} {:>9} {:>9}",
            r.name.to_string(),
            r.role.to_string(),
            opt(r.pid.map(|p| p.to_string())),
            opt(r.node_id.map(|n| format!("{n:#04x}"))),
            opt(r.virtual_id.map(|v| v.to_string())),
            r.state.to_string(),
            r.restarts,
            opt(r.frames_tx.map(|v| v.to_string())),
            opt(r.frames_rx.map(|v| v.to_string())),
        );
    }
    Ok(0)
}
