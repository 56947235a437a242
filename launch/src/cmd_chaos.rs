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
//! would a crash); a timeline kill is deliberate. `reconfigure <ConfigName>` also waits for the
//! world to report the re-plugging in its stats and says if it refused an unknown name.
//!
//! Exit codes: 0 done; 2 bad input (an unknown fault, a target that matches no process the
//! fault can reach, a cut naming a module not on its segment, no run folder, a finished run:
//! said at once, nothing waits and nothing opens the run's shared memory); 1 the live run's
//! launcher does not take the request within 5 s.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use clap::Args;

use scenarios::Action;

#[derive(Args, Debug)]
pub struct ChaosArgs {
    /// kill, pause, resume, restart, drop, corrupt, lie, ir-break, ir-noise, jam, cut, heal,
    /// reconfigure.
    pub fault: String,
    /// Node id (0x15 or 21), v3, coordinator, random, minority, majority, all, wire:<seg>,
    /// world, submodule:<cluster>; then the fault's arguments (a rate, a command, ports like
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

/// How long the launcher (and the world, for a reconfiguration) has to answer.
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
    let run = match crate::rundir::RunDir::given_or_newest(args.run_dir.as_deref()) {
        Ok(r) => r,
        Err(e) => return bad(format!("--run-dir: {e}")),
    };
    if let Err(e) = run.processes() {
        return bad(format!("--run-dir: {e}"));
    }
    let dir = run.path().to_path_buf();
    if !run.is_live() {
        return bad(format!(
            "--run-dir: run {} is not live (its launcher has ended); faults go to a live run",
            dir.display()
        ));
    }
    let reconfigured_before = reconfigurations(&dir).len();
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
    if let Action::Reconfigure(name) = &action {
        return world_took(&dir, name, reconfigured_before);
    }
    Ok(0)
}

/// The world's record of reconfigurations (its stats), oldest first.
fn reconfigurations(dir: &Path) -> Vec<serde_json::Value> {
    bus::stats::ProcessStats::read_from(&dir.join("stats").join("world.json"))
        .ok()
        .and_then(|w| w.extra["reconfigurations"].as_array().cloned())
        .unwrap_or_default()
}

/// Waits for the world to report one more reconfiguration and says whether it refused it: an
/// unknown name is refused there, not here (the library is the run's, which only the world
/// reads).
fn world_took(dir: &Path, name: &str, before: usize) -> anyhow::Result<i32> {
    let deadline = Instant::now() + ANSWER_WITHIN;
    while Instant::now() < deadline {
        let all = reconfigurations(dir);
        if all.len() > before {
            if let Some(err) = all.last().and_then(|l| l["error"].as_str()) {
                eprintln!("ckbot chaos: the world refused reconfigure {name}: {err}");
            }
            return Ok(0);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    not_live(format!(
        "the world of {} did not report the reconfiguration within {} s",
        dir.display(),
        ANSWER_WITHIN.as_secs()
    ))
}
