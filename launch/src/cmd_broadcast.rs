//! `ckbot broadcast <command>`: make a live run's broadcaster boards send a command, as the
//! dissertation's user did with the joystick. Recorded in `<run>/broadcasts.jsonl` (one
//! [`BroadcastLine`] each) for the summary and the views, once the world has acknowledged the
//! command on the bus (`ckbot/ack`).

use std::io::Write;
use std::path::PathBuf;

use clap::Args;
use serde::{Deserialize, Serialize};

use bus::catalog::ir_command;
use bus::{AckOutcome, Body, Origin};
use shell::transport::{self, AckReceiver, Sender, Shape};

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

/// How long the world has to acknowledge the command.
const ACK_WITHIN: std::time::Duration = std::time::Duration::from_secs(5);
/// An unanswered command is sent again after this long.
const RESEND_AFTER: std::time::Duration = std::time::Duration::from_secs(1);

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
    let me = Origin::Tool(std::process::id());
    // Subscribed before sending: the world acknowledges within a step of taking the command.
    let mut acks = AckReceiver::open(&node)?;
    let mut tx = Sender::open(&node, &transport::world_ctl(), Shape::ManyToOne, me)?;
    let now = clock.now();
    // The publisher (and with it the sample) lives until the ack. A world restarted in between
    // loses what its dead subscriber held, so an unanswered command is sent again each second;
    // boards repeat their command anyway, so a second copy changes nothing.
    let deadline = std::time::Instant::now() + ACK_WITHIN;
    let mut seqs = Vec::new();
    let outcome = loop {
        seqs.push(tx.publish(clock.now().micros(), Body::BoardCommand { byte })?);
        tx.notify()?;
        let again = (std::time::Instant::now() + RESEND_AFTER).min(deadline);
        if let Some(o) = seqs
            .iter()
            .find_map(|seq| acks.wait_for(Origin::World, me, *seq, again))
        {
            break Some(o);
        }
        if std::time::Instant::now() >= deadline {
            break None;
        }
    };
    match outcome {
        Some(AckOutcome::Done | AckOutcome::Staged) => {}
        Some(AckOutcome::Refused(why)) => {
            eprintln!("ckbot broadcast: the world refused the command: {why}");
            return Ok(crate::EXIT_RUN_FAILED as i32);
        }
        None => {
            eprintln!(
                "ckbot broadcast: the world of {} did not acknowledge the command within {} s (is the run alive?)",
                dir.path().display(),
                ACK_WITHIN.as_secs()
            );
            return Ok(crate::EXIT_RUN_FAILED as i32);
        }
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
