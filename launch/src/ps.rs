//! `ckbot ps`: the processes of a run, live or finished.

use std::path::PathBuf;

use clap::Args;

#[derive(Args, Debug)]
pub struct PsArgs {
    /// Run folder (default: the newest under runs/).
    #[arg(long)]
    pub run_dir: Option<PathBuf>,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// The newest run folder under `runs/` (names start with a UTC timestamp, so they sort by time).
pub fn newest_run() -> Option<PathBuf> {
    let mut runs: Vec<PathBuf> = std::fs::read_dir("runs")
        .ok()?
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.join("processes.json").exists())
        .collect();
    runs.sort();
    runs.pop()
}

pub fn ps(args: &PsArgs) -> anyhow::Result<i32> {
    let Some(dir) = args.run_dir.clone().or_else(newest_run) else {
        eprintln!("ckbot ps: no run folder given and none under runs/");
        return Ok(crate::EXIT_BAD_INPUT as i32);
    };
    let path = dir.join("processes.json");
    let text = match std::fs::read_to_string(&path) {
        Ok(t) => t,
        Err(e) => {
            eprintln!("ckbot ps: {}: {e}", path.display());
            return Ok(crate::EXIT_BAD_INPUT as i32);
        }
    };
    let v: serde_json::Value = match serde_json::from_str(&text) {
        Ok(v) => v,
        Err(e) => {
            eprintln!("ckbot ps: {}: not a processes file: {e}", path.display());
            return Ok(crate::EXIT_BAD_INPUT as i32);
        }
    };
    let mut rows = Vec::new();
    for p in v["processes"].as_array().cloned().unwrap_or_default() {
        let name = p["name"].as_str().unwrap_or("?").to_string();
        let pid = p["pid"].as_u64();
        // The file says what the launcher last saw; check the process table now.
        let running = pid.is_some_and(|pid| std::path::Path::new(&format!("/proc/{pid}")).exists());
        let stats =
            bus::stats::ProcessStats::read_from(&dir.join("stats").join(format!("{name}.json")))
                .ok();
        rows.push(serde_json::json!({
            "name": name,
            "role": p["role"],
            "pid": pid,
            "node_id": p["node_id"],
            "virtual_id": stats.as_ref().and_then(|s| s.virtual_id),
            // running / paused (SIGSTOP) / backoff (the supervisor restarts it soon) / exited.
            "state": match (running, p["state"].as_str()) {
                (true, Some("paused")) => "paused",
                (true, _) => "running",
                (false, Some("backoff")) => "backoff",
                (false, _) => "exited",
            },
            "restarts": p["restarts"],
            "last_exit": p["last_exit"],
            "sim_s": stats.as_ref().map(|s| s.sim_s),
            "frames_tx": stats.as_ref().map(|s| s.frames_tx),
            "frames_rx": stats.as_ref().map(|s| s.frames_rx),
        }));
    }
    if args.json {
        println!("{}", serde_json::to_string(&rows)?);
        return Ok(0);
    }
    println!("run {}", dir.display());
    println!(
        "{:<16} {:<9} {:>8} {:>6} {:>4} {:<8} {:>8} {:>9} {:>9}",
        "NAME", "ROLE", "PID", "NODE", "VID", "STATE", "RESTARTS", "TX", "RX"
    );
    for r in rows {
        let opt = |v: &serde_json::Value| {
            if v.is_null() {
                "-".to_string()
            } else {
                v.to_string()
            }
        };
        let node = r["node_id"]
            .as_u64()
            .map(|n| format!("{n:#04x}"))
            .unwrap_or("-".into());
        println!(
            "{:<16} {:<9} {:>8} {:>6} {:>4} {:<8} {:>8} {:>9} {:>9}",
            r["name"].as_str().unwrap_or("?"),
            r["role"].as_str().unwrap_or("?"),
            opt(&r["pid"]),
            node,
            opt(&r["virtual_id"]),
            r["state"].as_str().unwrap_or("?"),
            opt(&r["restarts"]),
            opt(&r["frames_tx"]),
            opt(&r["frames_rx"]),
        );
    }
    Ok(0)
}
