//! `ckbot broadcast <command>`: make a live run's broadcaster boards send a command, as the
//! seed's user did with the joystick. Recorded in `<run>/broadcasts.jsonl` for the summary.

use std::io::Write;
use std::path::PathBuf;

use clap::Args;

use bus::catalog::ir_command;
use bus::{Body, Origin};
use shell::SimClock;
use shell::transport::{self, Sender, Shape};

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
    let Some(dir) = args.run_dir.clone().or_else(crate::ps::newest_run) else {
        eprintln!("ckbot broadcast: no run folder given and none under runs/");
        return Ok(crate::EXIT_BAD_INPUT as i32);
    };
    let procs: serde_json::Value = match std::fs::read_to_string(dir.join("processes.json"))
        .map(|t| serde_json::from_str(&t))
    {
        Ok(Ok(v)) => v,
        _ => {
            eprintln!(
                "ckbot broadcast: {} has no readable processes.json",
                dir.display()
            );
            return Ok(crate::EXIT_BAD_INPUT as i32);
        }
    };
    let Some(prefix) = procs["prefix"].as_str() else {
        eprintln!(
            "ckbot broadcast: {}/processes.json names no prefix",
            dir.display()
        );
        return Ok(crate::EXIT_BAD_INPUT as i32);
    };
    let clock: SimClock = serde_json::from_str(&std::fs::read_to_string(shell::clock_path(&dir))?)?;
    let node = transport::create_node(prefix, &format!("broadcast-{}", std::process::id()))?;
    let mut tx = Sender::open(
        &node,
        &transport::world_ctl(),
        Shape::ManyToOne,
        Origin::Tool(std::process::id()),
    )?;
    // A sample whose publisher goes away before the subscriber read it is lost with it, so
    // keep publishing (boards repeat anyway) until the world acknowledges it in its stats.
    let world_stats = dir.join("stats").join("world.json");
    let acked = || {
        bus::stats::ProcessStats::read_from(&world_stats)
            .ok()
            .and_then(|s| s.extra["control_received"].as_u64())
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
            dir.display()
        );
        return Ok(crate::EXIT_RUN_FAILED as i32);
    }
    let mut log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(dir.join("broadcasts.jsonl"))?;
    writeln!(
        log,
        "{}",
        serde_json::json!({ "sim_s": now.as_secs_f64(), "command": args.command, "byte": byte })
    )?;
    println!(
        "boards of {} send {} ({byte:#04x}) from {:.2} s sim",
        dir.display(),
        args.command,
        now.as_secs_f64()
    );
    Ok(0)
}
