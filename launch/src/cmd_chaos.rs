//! `ckbot chaos <fault> <target> [ARGS] [--run-dir DIR]`: inject one fault into a live run.
//!
//! The fault is the very value a timeline names (`ckbot chaos corrupt 0x15 0.2` is
//! `--at T:corrupt:0x15:0.2`, parsed by the same [`scenarios::parse_action`]). This command
//! decides nothing itself: it hands the action to the run's launcher through the request
//! folder ([`crate::requests`]), which resolves it against its view of the swarm with the
//! resolver the timeline and the simulation use ([`scenarios::action`]: the coordinator is the
//! lowest heart-beating id, `v3` the third of them, `all`/`minority`/`majority`/`random` choose
//! among plugged-in modules), carries out the effects, records them in `<run>/faults.jsonl`
//! (source `chaos`, so they show in `ckbot logs`, the views and `summary.json` `faults`) and
//! answers with what it did, which is printed here one effect a line.
//!
//! A kill asked this way is a failure to the supervisor (its restart policy answers it, as it
//! would a crash); a timeline kill is deliberate.
//!
//! A fault the launcher sends over a control channel (drop, corrupt, lie, heal, ir-*, jam, cut,
//! reconfigure, kick, camera-blind, led-dead, undock) is acknowledged on the bus by the process that takes it (`ckbot/ack`): this
//! command subscribes before it asks, the launcher's answer names the samples it sent, and the
//! command waits for each one's ack (with a deadline), printing what came of it. So a
//! `reconfigure` of a name the library does not have is refused by the world (which alone reads
//! the run's library) and said here; a paused process takes its fault when it is resumed.
//!
//! Exit codes: 0 done (a refusal by the process is printed, not an error of this command); 2 bad
//! input (an unknown fault, a target that matches no process the fault can reach, a cut naming
//! a module not on its segment, no run folder, a finished run: said at once, nothing waits and
//! nothing opens the run's shared memory); 1 the live run's launcher does not take the request
//! within 5 s, or a running target does not acknowledge within 5 s.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use clap::Args;

use bus::{AckOutcome, Origin};
use scenarios::Action;
use shell::transport::{self, AckReceiver};

use crate::requests::SentControl;
use crate::rundir::{ProcessState, RunDir};

#[derive(Args, Debug)]
pub struct ChaosArgs {
    /// kill, pause, resume, restart, drop, corrupt, lie, ir-break, ir-noise, jam, cut, heal,
    /// reconfigure; on a self-reassembly run also kick [strength, default 1], camera-blind,
    /// led-dead, undock <cluster: 0|torso, 1|left, 2|right>.
    pub fault: String,
    /// Node id (0x15 or 21), v3, coordinator, random, minority, majority, all, wire:<seg>,
    /// world, submodule:<cluster>, camera:<cluster>, cluster:<cluster> (its modules,
    /// controller and camera); then the fault's arguments (a rate, a command, ports like
    /// 1,2). For cut: <segment> <ids> <ids|rest>.
    pub rest: Vec<String>,
    /// Run folder (default: the newest under runs/).
    #[arg(long)]
    pub run_dir: Option<PathBuf>,
}

fn bad(msg: impl std::fmt::Display) -> anyhow::Result<i32> {
    eprintln!("ckbot chaos: {msg}");
    Ok(crate::EXIT_BAD_INPUT as i32)
}

fn not_live(msg: impl std::fmt::Display) -> anyhow::Result<i32> {
    eprintln!("ckbot chaos: {msg}");
    Ok(crate::EXIT_RUN_FAILED as i32)
}

/// How long the launcher has to answer, and then the targets to acknowledge.
const ANSWER_WITHIN: Duration = Duration::from_secs(5);

pub fn run(args: &ChaosArgs) -> anyhow::Result<i32> {
    let mut tokens = vec![args.fault.clone()];
    tokens.extend(args.rest.iter().cloned());
    let text = tokens.join(":");
    let action = match scenarios::parse_action(&text) {
        Ok(a) => a,
        Err(e) => return bad(format!("<fault> '{}': {e}", args.fault)),
    };
    if matches!(action, Action::Servo { .. } | Action::Broadcast(_)) {
        return bad(format!(
            "<fault> '{}' is not a fault (servo: use --at on ckbot launch; broadcast: ckbot broadcast)",
            action.name()
        ));
    }
    let run = match RunDir::given_or_newest(args.run_dir.as_deref()) {
        Ok(r) => r,
        Err(e) => return bad(format!("--run-dir: {e}")),
    };
    let procs = match run.processes() {
        Ok(p) => p,
        Err(e) => return bad(format!("--run-dir: {e}")),
    };
    let dir = run.path().to_path_buf();
    if !run.is_live() {
        return bad(format!(
            "--run-dir: run {} is not live (its launcher has ended); faults go to a live run",
            dir.display()
        ));
    }
    // Subscribed before asking: the acks come as soon as the launcher has sent the faults.
    let node = transport::create_node(&procs.prefix, &format!("chaos-{}", std::process::id()))?;
    let mut acks = AckReceiver::open(&node)?;
    let req = crate::requests::Request {
        action: text.clone(),
        targets: Vec::new(),
        text: text.clone(),
        source: "chaos".into(),
        answer: true,
        hold: false,
    };
    let path = crate::requests::submit(&dir, &req)?;
    let Some(answer) = crate::requests::wait_answer(&path, ANSWER_WITHIN) else {
        return not_live(format!(
            "the launcher of {} did not take the request within {} s (is the run alive?)",
            dir.display(),
            ANSWER_WITHIN.as_secs()
        ));
    };
    if let Some(why) = &answer.refused {
        return bad(format!("<target> of '{text}': {why}"));
    }
    println!("{:.3}:{text}", answer.sim_s);
    for e in &answer.effects {
        println!("  {e}");
    }
    if let Some(why) = &answer.failed {
        return not_live(format!("the launcher could not carry it out: {why}"));
    }
    let silent = await_acks(&run, &mut acks, &answer.sent, &text);
    if !silent.is_empty() {
        return not_live(format!(
            "{} did not acknowledge '{text}' within {} s",
            silent.join(", "),
            ANSWER_WITHIN.as_secs()
        ));
    }
    Ok(0)
}

/// Waits for the ack of every control sample the launcher sent, and says what came of each that
/// was not simply done. Returns the running processes that did not acknowledge in time (a
/// paused one is not among them: its sample waits for it in its channel).
fn await_acks(
    run: &RunDir,
    acks: &mut AckReceiver,
    sent: &[SentControl],
    text: &str,
) -> Vec<String> {
    let deadline = Instant::now() + ANSWER_WITHIN;
    let mut silent = Vec::new();
    for s in sent {
        let Some(from) = Origin::of_process(s.to) else {
            continue;
        };
        match acks.wait_for(from, Origin::Launcher, s.seq, deadline) {
            Some(AckOutcome::Done | AckOutcome::Staged) => {}
            Some(AckOutcome::Refused(why)) => {
                eprintln!("ckbot chaos: {} refused '{text}': {why}", s.to)
            }
            None => {
                let paused = run
                    .processes()
                    .ok()
                    .and_then(|p| p.row(s.to).map(|r| r.observed_state()))
                    == Some(ProcessState::Paused);
                if paused {
                    eprintln!(
                        "ckbot chaos: {} is paused: it takes '{text}' when resumed",
                        s.to
                    );
                } else if !silent.contains(&s.to.to_string()) {
                    silent.push(s.to.to_string());
                }
            }
        }
    }
    silent
}
