//! `ckbot clean`: remove the shared memory that dead runs left behind.
//!
//! A launcher that is SIGKILLed (or whose machine loses power) cannot remove its run's
//! `/dev/shm` files and iceoryx2's files under `/tmp/iceoryx2`; every launch sweeps them at its
//! start, and this verb does the same on demand and says what it removed and what it left
//! because the run is live. The logic is [`crate::shm::sweep_dead_runs`]; this is its report.

use clap::Args;

use crate::shm::{Keeper, Sweep};

#[derive(Args, Debug)]
pub struct CleanArgs {
    /// Print one JSON object instead of lines.
    #[arg(long)]
    pub json: bool,
}

/// Runs `ckbot clean`; exit 1 if some file could not be removed.
pub fn run(args: &CleanArgs) -> anyhow::Result<i32> {
    let sweep = crate::shm::sweep_dead_runs();
    if args.json {
        println!("{}", serde_json::to_string(&as_json(&sweep))?);
    } else {
        for line in report(&sweep) {
            println!("{line}");
        }
    }
    if sweep.failed > 0 {
        eprintln!(
            "ckbot clean: {} files could not be removed (another user's run?)",
            sweep.failed
        );
        return Ok(crate::EXIT_RUN_FAILED as i32);
    }
    Ok(0)
}

/// The sweep in words, one line per run.
pub fn report(sweep: &Sweep) -> Vec<String> {
    let mut lines = Vec::new();
    for (prefix, pid, files) in &sweep.removed {
        lines.push(format!(
            "removed {files} files of run {prefix} (its launcher, pid {pid}, is gone)"
        ));
    }
    for (prefix, why, files) in &sweep.kept {
        lines.push(match why {
            Keeper::Launcher(pid) => {
                format!("left {files} files of run {prefix}: its launcher, pid {pid}, is alive")
            }
            Keeper::Process => format!(
                "left {files} files of run {prefix}: its launcher is gone but a process of the run still runs (ckbot ps)"
            ),
        });
    }
    if sweep.empty_node_folders > 0 {
        lines.push(format!(
            "removed {} empty iceoryx2 node folders",
            sweep.empty_node_folders
        ));
    }
    if lines.is_empty() {
        lines.push("nothing to clean: no run has files in /dev/shm or /tmp/iceoryx2".into());
    }
    lines
}

fn as_json(sweep: &Sweep) -> serde_json::Value {
    serde_json::json!({
        "removed": sweep.removed.iter().map(|(p, pid, n)| serde_json::json!({
            "prefix": p, "launcher_pid": pid, "files": n,
        })).collect::<Vec<_>>(),
        "kept": sweep.kept.iter().map(|(p, why, n)| serde_json::json!({
            "prefix": p,
            "launcher_pid": match why { Keeper::Launcher(pid) => Some(*pid), Keeper::Process => None },
            "why": match why { Keeper::Launcher(_) => "launcher alive", Keeper::Process => "process alive" },
            "files": n,
        })).collect::<Vec<_>>(),
        "failed": sweep.failed,
        "empty_node_folders": sweep.empty_node_folders,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_report_names_each_run_its_launcher_and_why_it_stays() {
        let sweep = Sweep {
            removed: vec![("ckb5f384e60_".into(), 0x5f38, 376)],
            kept: vec![
                ("ckb18a4a6a9_".into(), Keeper::Launcher(0x18a4), 116),
                ("ckb99990000_".into(), Keeper::Process, 3),
            ],
            failed: 0,
            empty_node_folders: 2,
        };
        let lines = report(&sweep);
        assert_eq!(
            lines[0],
            "removed 376 files of run ckb5f384e60_ (its launcher, pid 24376, is gone)"
        );
        assert!(lines[1].contains("pid 6308, is alive"), "{lines:?}");
        assert!(lines[2].contains("still runs"), "{lines:?}");
        assert_eq!(lines[3], "removed 2 empty iceoryx2 node folders");
        assert!(report(&Sweep::default())[0].starts_with("nothing to clean"));
        let j = as_json(&sweep);
        assert_eq!(j["removed"][0]["files"], 376);
        assert_eq!(j["kept"][1]["launcher_pid"], serde_json::Value::Null);
    }
}
