//! `ckbot broadcast <command>`: make a live run's broadcaster boards send a command, as the
//! dissertation's user did with the joystick. Recorded in `<run>/broadcasts.jsonl` (one
//! [`BroadcastLine`] each) for the summary and the views.

use std::io::Write;
use std::path::PathBuf;

use clap::Args;
use serde::{Deserialize, Serialize};

use bus::catalog::ir_command;
use bus::{Body, Origin, ProcessName};
use shell::transport::{self, Sender, Shape};

use crate::rundir::RunDir;

/// One line of `broadcasts.jsonl`: the boards sent `command` from `sim_s` on.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BroadcastLine {
    pub sim_s: f64,
    /// The command's name (`walk`).
    pub command: String,
    /// Its IR byte.
    pub byte: u8,
}

/// Every broadcast given to a run, in the order given (a line that does not parse, such as
/// one being written, is skipped).
pub fn read(run: &RunDir) -> Vec<BroadcastLine> {
    std::fs::read_to_string(run.broadcasts_path())
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect()
}

#[derive(Args, Debug)]
pub struct BroadcastArgs {
    /// walk, backward, turn-left, turn-right, stop, limp.
    pub command: String,
    /// Run folder (default: the newest under runs/).
    #[arg(long)]
    pub run_dir: Option<PathBuf>,
}

pub fn run(args: &BroadcastArgs) -> anyhow::Result<i32> {
    let Some(byte) = ir_command::from_name(&args.command) else {
        let names: Vec<&str> = ir_command::ALL.iter().map(|(_, n)| *n).collect();
        eprintln!(
            "ckbot broadcast: unknown command '{}' ({})",
            args.command,
            names.join(", ")
        );
        return Ok(crate::EXIT_BAD_INPUT as i32);
    };
    let dir = match RunDir::given_or_newest(args.run_dir.as_deref()) {
        Ok(d) => d,
        Err(e) => {
            eprintln!("ckbot broadcast: {e}");
            return Ok(crate::EXIT_BAD_INPUT as i32);
        }
    };
    let (procs, clock) = match (dir.processes(), dir.clock()) {
        (Ok(p), Ok(c)) => (p, c),
        (Err(e), _) | (_, Err(e)) => {
            eprintln!("ckbot broadcast: {e}");
            return Ok(crate::EXIT_BAD_INPUT as i32);
        }
    };
    // A finished run is said at once: no 5 s wait for an acknowledgement that cannot come,
    // and no iceoryx2 node opened on a prefix whose launcher is gone (nobody would remove
    // the files the node leaves).
    if !dir.is_live() {
        eprintln!(
            "ckbot broadcast: --run-dir: run {} is not live (its launcher has ended); commands go to a live run",
            dir.path().display()
        );
        return Ok(crate::EXIT_BAD_INPUT as i32);
    }
    let prefix = procs.prefix.as_str();
    let node = transport::create_node(prefix, &format!("broadcast-{}", std::process::id()))?;
    let mut tx = Sender::open(
        &node,
        &transport::world_ctl(),
        Shape::ManyToOne,
        Origin::Tool(std::process::id()),
    )?;
    // A sample whose publisher goes away before the subscriber read it is lost with it, so
    // keep publishing (boards repeat anyway) until the world acknowledges it in its stats.
    let acked = || {
        dir.stats(ProcessName::World)
            .ok()
            .and_then(|s| s.extra.get("control_received").and_then(|v| v.as_u64()))
            .unwrap_or(0)
    };
    let before = acked();
    let now = clock.now();
    let mut delivered = false;
    for _ in 0..20 {
        tx.publish(clock.now().micros(), Body::BoardCommand { byte })?;
        tx.notify()?;
        let deadline = std::time::Instant::now() + std::time::Duration::from_millis(250);
        while std::time::Instant::now() < deadline {
            if acked() > before {
                delivered = true;
                break;
            }
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
        if delivered {
            break;
        }
    }
    if !delivered {
        eprintln!(
            "ckbot broadcast: the world of {} did not acknowledge the command within 5 s (is the run alive?)",
            dir.path().display()
        );
        return Ok(crate::EXIT_RUN_FAILED as i32);
    }
    let mut log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(dir.broadcasts_path())?;
    let line = BroadcastLine {
        sim_s: now.as_secs_f64(),
        command: args.command.clone(),
        byte,
    };
    writeln!(log, "{}", serde_json::to_string(&line)?)?;
    println!(
        "boards of {} send {} ({byte:#04x}) from {:.2} s sim",
        dir.path().display(),
        args.command,
        now.as_secs_f64()
    );
    Ok(0)
}
