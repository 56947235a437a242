//! The nemesis on real processes (issue 12): the quadruped walking, 100 seeded faults over
//! 120 s sim (kills with restarts, pauses with resumes, restarts, dropped and corrupted
//! frames, lies on a minority, cuts healed, the world and the wire killed and restarted),
//! then a heal and a `stop` broadcast. The plan is the simulation's
//! ([`sim::chaos::nemesis`], also `ckbot chaos-plan --seed N`) and so is the judge
//! ([`sim::chaos::judge`]): the same seed passes on virtual time too
//! (`cargo test -p sim nemesis`).
//!
//! Afterwards: all 16 alive, every restart rejoined (decided again within 4 s sim), all decided
//! `stop`, no two modules ever stepped different gaits at one step (the modules' `gait step`
//! log lines), no orphan process, no file of the run left in `/dev/shm` or iceoryx2's folder,
//! and every fault of the plan in the summary with the processes it reached.
//!
//! `CKBOT_NEMESIS_SEED` picks another seed (default 1), `CKBOT_NEMESIS_SPEED` another speed
//! (default 2); a failure prints the seed and how to replay it.

use std::collections::BTreeMap;
use std::path::Path;
use std::time::{Duration, Instant};

use bus::catalog::ir_command;
use bus::{ProcessName, SimTime};
use launch::views::LogLine;
use sim::StepRecord;
use sim::chaos::{self, Nemesis, NemesisSize, Record};
use tests::*;

const EXE: &str = env!("CARGO_BIN_EXE_ckbot-e2e");

fn env_or<T: std::str::FromStr>(name: &str, default: T) -> T {
    std::env::var(name)
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(default)
}

/// Prints the seed and how to replay it when the test fails (also on a panic in a helper).
struct ReplayHint {
    seed: u64,
    speed: f64,
}

impl Drop for ReplayHint {
    fn drop(&mut self) {
        if std::thread::panicking() {
            let (seed, speed) = (self.seed, self.speed);
            eprintln!(
                "\nnemesis seed {seed} failed at speed {speed}. Replay it:\n  live:   CKBOT_NEMESIS_SEED={seed} CKBOT_NEMESIS_SPEED={speed} cargo test -p tests --test nemesis -- --nocapture\n  by hand: ckbot launch quadruped16 --speed {speed} --seed {seed} $(ckbot chaos-plan --seed {seed})\n  on virtual time: CKBOT_NEMESIS_SEED={seed} cargo test -p sim nemesis_replay -- --nocapture\n"
            );
        }
    }
}

fn command_byte(v: &serde_json::Value) -> Option<u8> {
    v.as_str().and_then(ir_command::from_name)
}

/// What the modules' logs, the stats and the summary say happened, in the judge's terms.
fn record_of(dir: &Path, summary: &serde_json::Value) -> Record {
    let mut record = Record {
        end: SimTime::from_secs_f64(summary["sim_seconds"].as_f64().expect("sim_seconds")),
        ..Record::default()
    };
    for id in QUADRUPED_IDS {
        let name = format!("module-{id:#04x}");
        let text = std::fs::read_to_string(dir.join("logs").join(format!("{name}.jsonl")))
            .unwrap_or_else(|e| panic!("{name}'s log: {e}"));
        for line in text.lines().filter_map(|l| LogLine::parse(l, &name)) {
            let Some(t) = line.sim_s().map(SimTime::from_secs_f64) else {
                continue;
            };
            match line.message() {
                "gait step" => record.steps.push(StepRecord {
                    at: t,
                    node: id,
                    command: command_byte(&line.fields["gait"])
                        .unwrap_or_else(|| panic!("{name}: a step of no known gait: {text}")),
                    step: line.fields["step"].as_u64().expect("a step number") as u16,
                }),
                "decided" => record.decided.push((
                    t,
                    id,
                    command_byte(&line.fields["decision"]).unwrap_or(0),
                )),
                _ => {}
            }
        }
    }
    // Restarts (the timeline's and the supervisor's) and kills, as the launcher carried them out.
    for f in summary["faults"].as_array().expect("faults") {
        let action = f["action"].as_str().unwrap_or("");
        let t = SimTime::from_secs_f64(f["sim_s"].as_f64().unwrap_or(0.0));
        let list = if action.contains(":restart:") {
            &mut record.restarts
        } else if action.contains(":kill:") {
            &mut record.kills
        } else {
            continue;
        };
        for target in f["targets"].as_array().into_iter().flatten() {
            if let Some(ProcessName::Module(n)) = target.as_str().and_then(|s| s.parse().ok()) {
                list.push((t, n));
            }
        }
    }
    for m in summary["modules"].as_array().expect("modules") {
        let id = m["node_id"].as_u64().expect("node_id") as u8;
        if m["alive_at_end"] == true {
            let st = stats(dir, &format!("module-{id:#04x}")).expect("module stats");
            record.at_end.insert(id, command_byte(&st["decision"]));
        }
    }
    record
}

/// Every fault of the plan is in the summary, with what it reached.
fn missing_faults(plan: &Nemesis, summary: &serde_json::Value) -> Vec<String> {
    let faults = summary["faults"].as_array().expect("faults");
    plan.timeline
        .iter()
        .filter(|a| !matches!(a.action, scenarios::Action::Broadcast(_)))
        .filter_map(
            |a| match faults.iter().find(|f| f["action"] == a.text.as_str()) {
                None => Some(format!("{} is not in the summary", a.text)),
                Some(f) if f["targets"].as_array().is_none_or(|t| t.is_empty()) => {
                    Some(format!("{} reached nothing: {f}", a.text))
                }
                Some(_) => None,
            },
        )
        .collect()
}

#[test]
fn a_hundred_seeded_faults_on_the_walking_quadruped_then_heal_and_stop_leave_all_16_stopped_and_nothing_behind()
 {
    let seed: u64 = env_or("CKBOT_NEMESIS_SEED", 1);
    let speed: f64 = env_or("CKBOT_NEMESIS_SPEED", 2.0);
    let _hint = ReplayHint { seed, speed };
    let plan = chaos::nemesis(seed, &QUADRUPED_IDS, NemesisSize::default());
    assert_eq!(plan.faults, 100, "{}", chaos::describe_nemesis(&plan));
    let dir = run_dir("nemesis");
    let mut args: Vec<String> = vec![
        "--speed".into(),
        speed.to_string(),
        "--seed".into(),
        seed.to_string(),
        "--duration".into(),
        plan.end_s.to_string(),
    ];
    args.extend(plan.at_args());
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let started = Instant::now();
    let child = spawn_launch(EXE, "quadruped16", &dir, &args);
    // The run's wall time plus start-up and shutdown on a loaded 2-core machine.
    let budget = Duration::from_secs_f64(plan.end_s / speed + 120.0);
    let (code, stdout, stderr) = finish(child, budget);
    let wall = started.elapsed();
    assert_eq!(code, Some(0), "the run failed: {stderr}");
    let summary: serde_json::Value = serde_json::from_str(stdout.trim())
        .unwrap_or_else(|e| panic!("stdout is not one JSON object ({e}): {stdout}"));

    // Nothing left behind.
    let prefix = summary["prefix"].as_str().expect("prefix").to_string();
    assert!(
        child_pids(&dir).iter().all(|p| !alive(*p)),
        "orphans: {:?}",
        child_pids(&dir)
    );
    assert!(
        launch::shm::processes_of(&prefix).is_empty(),
        "processes of the run still running: {:?}",
        launch::shm::processes_of(&prefix)
    );
    assert!(
        summary["leftover_processes"]
            .as_array()
            .is_none_or(|v| v.is_empty()),
        "{}",
        summary["leftover_processes"]
    );
    assert_eq!(
        shm_files(&prefix),
        Vec::<std::path::PathBuf>::new(),
        "files of the run left in /dev/shm or iceoryx2's folder"
    );

    // Every fault of the plan is in the summary.
    let missing = missing_faults(&plan, &summary);
    assert!(missing.is_empty(), "{missing:#?}");

    // All 16 alive, each restart counted.
    let record = record_of(&dir, &summary);
    let mut restarts: BTreeMap<u8, u64> = BTreeMap::new();
    for (_, n) in &record.restarts {
        *restarts.entry(*n).or_default() += 1;
    }
    let modules = summary["modules"].as_array().expect("modules");
    assert_eq!(modules.len(), 16);
    for m in modules {
        let id = m["node_id"].as_u64().unwrap() as u8;
        assert_eq!(m["alive_at_end"], true, "{m}");
        assert_eq!(
            m["restarts"].as_u64(),
            Some(restarts.get(&id).copied().unwrap_or(0)),
            "{id:#04x}'s restarts in the summary: {m}"
        );
    }
    assert!(!record.restarts.is_empty(), "the plan restarts modules");

    // The judge of the simulation: one gait per step, every restart rejoined, all stopped.
    let outcome = chaos::judge(&plan, &record);
    assert!(
        outcome.violations.is_empty(),
        "{:#?}\n{}",
        outcome.violations,
        chaos::describe_nemesis(&plan)
    );
    assert!(
        outcome.steps_checked > 16 * 100,
        "the swarm walked: {} steps",
        outcome.steps_checked
    );
    let mut resumed: Vec<f64> = outcome
        .rejoins
        .iter()
        .filter_map(|r| r.to_step_s())
        .collect();
    resumed.sort_by(f64::total_cmp);
    println!(
        "nemesis seed {seed} at speed {speed}: {} faults, {} steps checked, {} module restarts (restart -> stepping median {:.2} s sim), all 16 stopped {:.2} s after the stop broadcast; {:.0} s wall",
        outcome.faults,
        outcome.steps_checked,
        outcome.rejoins.len(),
        resumed.get(resumed.len() / 2).copied().unwrap_or(f64::NAN),
        outcome.stop_decided_s.unwrap_or(f64::NAN),
        wall.as_secs_f64()
    );
}
