//! Chaos on real processes: faults from the timeline and from `ckbot chaos` on a live run.

use std::path::Path;
use std::time::Duration;

use launch::signal::{self, Signal};
use tests::*;

const EXE: &str = env!("CARGO_BIN_EXE_ckbot-e2e");

/// How long a timeline-only run may take to end by itself.
const RUN_END: Duration = Duration::from_secs(180);
/// The deadline of most waits on a live run.
const MINUTE: Duration = Duration::from_secs(60);

/// Quadruped runs whose timing matters take turns: on a 2-core machine the cut test (speed 6)
/// misses its windows with two more 16-module swarms beside it.
fn one_quadruped_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    static QUADRUPED: std::sync::Mutex<()> = std::sync::Mutex::new(());
    QUADRUPED.lock().unwrap_or_else(|e| e.into_inner())
}

#[test]
fn a_module_corrupting_a_fifth_of_its_frames_is_rejected_by_crc_and_the_swarm_decides_walk() {
    let dir = run_dir("chaos-corrupt");
    let s = Swarm::launch(
        EXE,
        &dir,
        "caterpillar7",
        // Healed 2 s sim before the end: a frame corrupted as the run stops could still be on
        // its way when the others write their last stats, and the count below is exact.
        "--speed 4 --duration 10 --at 2.2:corrupt:0x12:0.2 --at 3:broadcast:walk --at 8:heal",
    )
    .summary(RUN_END);
    let crc: u64 = CATERPILLAR_IDS
        .iter()
        .filter(|id| **id != 0x12)
        .map(|id| module_stats(&dir, *id)["crc_errors"].as_u64().unwrap())
        .sum();
    let corrupted = module_stats(&dir, 0x12)["fault_corrupted"]
        .as_u64()
        .unwrap();
    assert!(corrupted > 0, "0x12 corrupted frames");
    // Every corrupted frame reaches the six others, each rejects it.
    assert_eq!(crc, 6 * corrupted, "the others counted CRC errors");
    for id in CATERPILLAR_IDS {
        assert_eq!(module_stats(&dir, id)["decision"], "walk", "{id:#04x}");
    }
    let actions = fault_actions(&s);
    assert!(
        actions.iter().any(|a| a == "2.2:corrupt:0x12:0.2"),
        "{actions:?}"
    );
    assert!(no_leftover_shm(&s), "no leftover shm");
}

#[test]
fn the_coordinator_killed_mid_walk_hands_over_and_rejoins_on_restart_with_the_decision() {
    let dir = run_dir("chaos-coordinator");
    let s = Swarm::launch(
        EXE,
        &dir,
        "caterpillar7",
        "--speed 4 --duration 14 --at 3:broadcast:walk --at 6:kill:coordinator --at 9:restart:0x12",
    )
    .summary(RUN_END);
    // 0x17 (next-lowest) took over the Go sync, then handed it back to the restarted 0x12.
    let m17 = module_stats(&dir, 0x17);
    assert!(m17["coordinator_changes"].as_u64().unwrap() >= 2, "{m17}");
    assert!(m17["go_sent"].as_u64().unwrap() > 0, "{m17}");
    for id in CATERPILLAR_IDS {
        let st = module_stats(&dir, id);
        assert_eq!(st["decision"], "walk", "{id:#04x} walks: {st}");
        assert!(st["gait_step"].as_u64().is_some(), "{id:#04x} steps");
        let live: Vec<u64> = st["live_nodes"]
            .as_array()
            .unwrap()
            .iter()
            .filter_map(|v| v.as_u64())
            .collect();
        assert_eq!(live.len(), 7, "{id:#04x} sees all 7 again");
    }
    // The restarted 0x12 took the decision from the bus (heartbeat votes / Go), then led again.
    let m12 = module_stats(&dir, 0x12);
    assert_eq!(m12["coordinator"], 0x12);
    let r = summary_module(&s, 0x12);
    assert_eq!(r["restarts"], 1, "{r}");
}

#[test]
fn ckbot_chaos_injects_lie_pause_resume_heal_on_a_live_run_and_records_them() {
    let dir = run_dir("chaos-live");
    let swarm = Swarm::formed(
        EXE,
        &dir,
        "caterpillar7",
        "--speed 4 --duration 16 --at 3:broadcast:walk",
        &CATERPILLAR_IDS,
    );
    let chaos = |args: &[&str]| swarm.ckbot(&[&["chaos"][..], args].concat());
    // Bad input names what is wrong and exits 2.
    let (code, _, err) = chaos(&["explode", "all"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("<fault>") && err.contains("unknown action"),
        "{err}"
    );
    let (code, _, err) = chaos(&["lie", "0x99", "walk"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("<target>"), "{err}");
    let (code, _, err) = chaos(&["cut", "9", "0x12"]);
    assert_eq!(code, Some(2), "no segment 9: {err}");
    let (code, _, err) = chaos(&["cut", "0", "0x12", "0x99"]);
    assert_eq!(code, Some(2), "no module 0x99: {err}");
    let (code, _, err) = chaos(&["restart", "0x99"]);
    assert_eq!(code, Some(2), "no module 0x99: {err}");
    // A lying minority of two: the honest majority still decides walk.
    for id in ["0x21", "0x3e"] {
        swarm.chaos_ok(&["lie", id, "turn-right"]);
    }
    assert!(wait_for(Duration::from_secs(30), || {
        module_stats(&dir, 0x21)["lie"] == "turn-right"
    }));
    swarm.chaos_ok(&["pause", "0x17"]);
    swarm.chaos_ok(&["resume", "0x17"]);
    assert!(wait_for(Duration::from_secs(60), || {
        [0x12u8, 0x17, 0x1C, 0x2B, 0x30]
            .iter()
            .all(|id| module_stats(&dir, *id)["decision"] == "walk")
    }));
    swarm.chaos_ok(&["heal"]);
    assert!(wait_for(Duration::from_secs(30), || {
        module_stats(&dir, 0x21)["lie"].is_null()
    }));
    let s = swarm.summary(RUN_END);
    let actions = fault_actions(&s);
    for kind in ["lie", "pause", "resume", "heal"] {
        assert!(
            actions.iter().any(|a| a.contains(&format!(":{kind}"))),
            "{kind} recorded: {actions:?}"
        );
    }
    let merged = std::fs::read_to_string(dir.join("faults.jsonl")).unwrap_or_default();
    assert!(merged.lines().any(|l| l.contains("\"source\":\"chaos\"")));
    assert!(no_leftover_shm(&s), "no leftover shm");
}

#[test]
fn sigkill_to_the_launcher_during_chaos_takes_every_child_within_2_s() {
    let dir = run_dir("chaos-sigkill");
    let swarm = Swarm::formed(
        EXE,
        &dir,
        "caterpillar7",
        "--speed 4 --duration 60 --at 3:broadcast:walk --at 3.5:pause:0x1c --at 4:corrupt:0x21:0.3",
        &CATERPILLAR_IDS,
    );
    assert!(wait_for(Duration::from_secs(30), || {
        std::fs::read_to_string(dir.join("faults.jsonl")).is_ok_and(|t| t.contains("corrupt"))
    }));
    let pids = child_pids(&dir);
    assert!(pids.len() >= 9, "{pids:?}");
    let prefix = run_prefix(&dir);
    swarm.sigkill();
    assert!(
        wait_for(Duration::from_secs(2), || pids.iter().all(|p| !alive(*p))),
        "children left: {:?}",
        pids.iter().filter(|p| alive(**p)).collect::<Vec<_>>()
    );
    clean_shm(&prefix);
}

#[test]
fn a_crashed_module_is_restarted_by_the_supervisor_and_rejoins_with_the_decision() {
    let dir = run_dir("chaos-crash");
    let swarm = Swarm::formed(
        EXE,
        &dir,
        "caterpillar7",
        "--speed 4 --duration 14 --at 3:broadcast:walk",
        &CATERPILLAR_IDS,
    );
    assert!(swarm.wait_decided(&[0x21], "walk", Duration::from_secs(60)));
    // SIGKILL from outside the launcher: a failure, so `on-failure` restarts it.
    swarm.chaos_ok(&["kill", "0x21"]);
    assert!(
        wait_for(
            Duration::from_secs(30),
            || swarm.ps_row("module-0x21")["restarts"] == 1
        ),
        "restarted: {}",
        swarm.ps_row("module-0x21")
    );
    assert_eq!(swarm.ps_row("module-0x21")["state"], "running");
    let s = swarm.summary(RUN_END);
    let st = module_stats(&dir, 0x21);
    assert_eq!(st["decision"], "walk", "it resumed the decision: {st}");
    assert_eq!(st["live_nodes"].as_array().unwrap().len(), 7);
    let actions = fault_actions(&s);
    assert!(
        actions.iter().any(|a| a.contains("supervisor")),
        "the supervisor's restart is recorded: {actions:?}"
    );
}

#[test]
fn the_wire_killed_holds_the_modules_still_and_the_supervisor_brings_membership_and_walk_back() {
    let dir = run_dir("chaos-wire");
    // Back off 4 s sim so the modules notice the silent bus (2.5 heartbeat periods).
    let scenario = with_supervisor(&dir, "caterpillar7", "backoff_s = 4.0\nbackoff_max_s = 4.0");
    let swarm = Swarm::formed(
        EXE,
        &dir,
        &scenario,
        "--speed 4 --duration 20 --at 3:broadcast:walk",
        &CATERPILLAR_IDS,
    );
    assert!(wait_modules(&dir, &CATERPILLAR_IDS, MINUTE, |s| {
        s["gait_step"].as_u64().is_some()
    }));
    swarm.chaos_ok(&["kill", "wire:0"]);
    assert!(
        wait_for(
            Duration::from_secs(30),
            || swarm.ps_row("wire-can0")["state"] == "backoff"
        ),
        "{}",
        swarm.ps_row("wire-can0")
    );
    // Alone, the coordinator withholds Go: nobody walks on a stale decision.
    assert!(
        wait_for(Duration::from_secs(30), || {
            module_stats(&dir, 0x12)["go_withheld"]
                .as_u64()
                .unwrap_or(0)
                > 0
        }),
        "{}",
        module_stats(&dir, 0x12)
    );
    let held: Vec<u64> = CATERPILLAR_IDS
        .iter()
        .map(|id| module_stats(&dir, *id)["gait_step"].as_u64().unwrap())
        .collect();
    // The supervisor restarts the wire; membership and the walk come back.
    swarm.expect_membership(&CATERPILLAR_IDS, MINUTE, "membership back");
    assert!(
        wait_for(Duration::from_secs(30), || {
            CATERPILLAR_IDS.iter().zip(&held).all(|(id, h)| {
                module_stats(&dir, *id)["gait_step"]
                    .as_u64()
                    .is_some_and(|s| s > *h)
            })
        }),
        "walking resumed"
    );
    let s = swarm.summary(RUN_END);
    let wire = summary_process(&s, "wire");
    assert_eq!(wire["restarts"], 1, "{wire}");
    for id in CATERPILLAR_IDS {
        assert_eq!(module_stats(&dir, id)["decision"], "walk");
    }
}

#[test]
fn restart_intensity_exceeded_fails_the_run_with_exit_1() {
    let dir = run_dir("chaos-intensity");
    let scenario = with_supervisor(&dir, "caterpillar7", "max_restarts = 1\nwindow_s = 60.0");
    let swarm = Swarm::formed(
        EXE,
        &dir,
        &scenario,
        "--speed 4 --duration 30",
        &CATERPILLAR_IDS,
    );
    swarm.chaos_ok(&["kill", "0x2b"]);
    assert!(wait_for(Duration::from_secs(30), || {
        swarm.ps_row("module-0x2b")["restarts"] == 1
            && swarm.ps_row("module-0x2b")["state"] == "running"
    }));
    swarm.chaos_ok(&["kill", "0x2b"]);
    let (code, _, stderr) = swarm.finish(Duration::from_secs(60));
    assert_eq!(code, Some(1), "{stderr}");
    assert!(stderr.contains("restart intensity"), "{stderr}");
    let procs = child_pids(&dir);
    assert!(procs.iter().all(|p| !alive(*p)), "no orphans");
}

#[test]
fn twenty_random_kill_pause_resume_events_on_the_quadruped_leave_no_hang_no_orphan_no_shm() {
    let dir = run_dir("chaos-twenty");
    // `always`: the supervisor restarts even the timeline's deliberate kills.
    let scenario = with_supervisor(&dir, "quadruped16", "modules = \"always\"");
    // A seeded schedule: 20 events in 5..55 s sim on virtual ids v1..v16.
    let mut rng = bus::rng::Rng::new(0x5EED);
    let mut next = || rng.next_u64();
    let mut at: Vec<String> = vec![
        "--no-timeline".into(),
        "--at".into(),
        "3:broadcast:walk".into(),
    ];
    let mut events = 0;
    while events < 20 {
        let t = 5.0 + (next() % 5000) as f64 / 100.0;
        let v = 2 + next() % 15; // v2..v16 (the coordinator has its own test)
        match next() % 2 {
            0 => at.extend(["--at".into(), format!("{t:.2}:kill:v{v}")]),
            _ => {
                let d = 0.5 + (next() % 200) as f64 / 100.0;
                at.extend(["--at".into(), format!("{t:.2}:pause:v{v}")]);
                at.extend(["--at".into(), format!("{:.2}:resume:all", t + d)]);
                events += 1;
            }
        }
        events += 1;
    }
    let mut args: Vec<&str> = vec!["--speed", "6", "--duration", "60"];
    args.extend(at.iter().map(String::as_str));
    // No hang: it ends by itself, exit 0.
    let s = summary_when_done(
        spawn_launch(EXE, &scenario, &dir, &args),
        Duration::from_secs(240),
    );
    assert!(
        s["faults"].as_array().unwrap().len() >= 20,
        "{}",
        s["faults"]
    );
    let modules = s["modules"].as_array().unwrap();
    assert_eq!(modules.len(), 16);
    let restarted = modules
        .iter()
        .filter(|m| m["restarts"].as_u64().unwrap() > 0)
        .count();
    assert!(restarted > 0, "kills were restarted");
    // Every module, restarted or not, is back in everyone's membership at the end.
    for m in modules {
        let name = ProcessName::Module(bus::ModuleAddr::new(
            m["segment"].as_u64().unwrap() as u8,
            m["node_id"].as_u64().unwrap() as u8,
        ));
        let st = stats(&dir, name).unwrap();
        assert_eq!(
            st["live_nodes"].as_array().unwrap().len(),
            16,
            "{name} rejoined and sees all: {st}"
        );
    }
    assert!(child_pids(&dir).iter().all(|p| !alive(*p)), "no orphans");
    assert!(
        s["leftover_processes"]
            .as_array()
            .is_none_or(|v| v.is_empty()),
        "{}",
        s["leftover_processes"]
    );
    assert!(no_leftover_shm(&s), "no leftover /dev/shm file of the run");
}

fn gait_steps(dir: &Path, ids: &[u8]) -> Vec<Option<u64>> {
    ids.iter()
        .map(|id| module_stats(dir, *id)["gait_step"].as_u64())
        .collect()
}

#[test]
fn a_cut_quadruped_walks_on_its_majority_side_the_minority_holds_still_and_heal_rejoins_all_16() {
    let _turn = one_quadruped_at_a_time();
    let dir = run_dir("chaos-cut");
    let (major, minor) = QUADRUPED_IDS.split_at(10);
    let group: Vec<String> = major.iter().map(|n| format!("{n:#04x}")).collect();
    let cut = format!("8:cut:0:{}:rest", group.join(","));
    let swarm = Swarm::formed(
        EXE,
        &dir,
        "quadruped16",
        &format!(
            "--speed 6 --duration 32 --no-timeline --at 3:broadcast:walk --at {cut} --at 22:heal"
        ),
        &QUADRUPED_IDS,
    );
    // The cut at 8 s; 2.5 heartbeat periods later each side has lost the other.
    assert!(wait_for(Duration::from_secs(60), || sim_now(&dir) >= 12.0));
    expect_membership(
        &dir,
        major,
        Duration::from_secs(20),
        "the majority side sees its 10",
    );
    let minority_sees_itself = minor.iter().all(|id| {
        module_stats(&dir, *id)["live_nodes"]
            .as_array()
            .is_some_and(|l| l.len() == minor.len())
    });
    assert!(minority_sees_itself, "the minority side sees its 6");
    let (major_before, minor_before) = (gait_steps(&dir, major), gait_steps(&dir, minor));
    // Stats are rewritten every wall second (6 s sim at this speed): wait a little more.
    let t = sim_now(&dir);
    assert!(wait_for(Duration::from_secs(30), || sim_now(&dir) >= t + 7.0));
    assert!(sim_now(&dir) < 22.0, "still cut when sampled");
    let (major_after, minor_after) = (gait_steps(&dir, major), gait_steps(&dir, minor));
    assert_eq!(
        minor_before, minor_after,
        "the minority side (no quorum) holds still"
    );
    for (i, (b, a)) in major_before.iter().zip(&major_after).enumerate() {
        assert!(
            a.unwrap_or(0) > b.unwrap_or(0),
            "{:#04x} of the majority walks on: {b:?} -> {a:?}",
            major[i]
        );
    }
    // Healed at 22 s: one swarm of 16 again, one decision, stepping together.
    swarm.expect_membership(&QUADRUPED_IDS, MINUTE, "all 16 back in every membership");
    let before = gait_steps(&dir, minor);
    assert!(wait_for(Duration::from_secs(30), || {
        QUADRUPED_IDS
            .iter()
            .all(|id| module_stats(&dir, *id)["decision"] == "walk")
            && gait_steps(&dir, minor)
                .iter()
                .zip(&before)
                .all(|(a, b)| a.unwrap_or(0) > b.unwrap_or(0))
    }));
    let wire = stats(&dir, ProcessName::Wire(0)).expect("wire stats");
    let s = swarm.summary(RUN_END);
    assert!(
        wire["wire"]["cut_deliveries"].as_u64().unwrap() > 0,
        "the wire kept frames from the other side: {wire}"
    );
    assert!(wire["cut"].is_null(), "healed: {wire}");
    let actions = fault_actions(&s);
    assert!(actions.contains(&cut), "{actions:?}");
    assert!(actions.iter().any(|a| a == "22:heal"), "{actions:?}");
    let logs = std::fs::read_to_string(dir.join("logs").join("wire-can0.jsonl")).unwrap();
    assert!(logs.contains("fault injected: cut") && logs.contains("heal: cut undone"));
    assert!(no_leftover_shm(&s), "no leftover shm");
}

#[test]
fn ckbot_chaos_cut_and_heal_on_a_live_run() {
    let dir = run_dir("chaos-cut-live");
    let swarm = Swarm::formed(
        EXE,
        &dir,
        "caterpillar7",
        "--speed 4 --duration 600",
        &CATERPILLAR_IDS,
    );
    swarm.chaos_ok(&["cut", "0", "0x12,0x17,0x1c,0x21", "rest"]);
    let half = Duration::from_secs(30);
    swarm.expect_membership(&CATERPILLAR_IDS[..4], half, "side A hears only itself");
    swarm.expect_membership(&CATERPILLAR_IDS[4..], half, "side B hears only itself");
    swarm.chaos_ok(&["heal"]);
    swarm.expect_membership(&CATERPILLAR_IDS, half, "one bus again");
    let s = swarm.stop_and_summary();
    let actions = fault_actions(&s);
    assert!(
        actions
            .iter()
            .any(|a| a.contains(":cut:0:0x12,0x17,0x1c,0x21:rest")),
        "{actions:?}"
    );
    assert!(no_leftover_shm(&s), "no leftover shm");
}

#[test]
fn ckbot_chaos_restart_brings_back_a_module_with_policy_never_with_its_ids_and_the_decision() {
    let dir = run_dir("chaos-restart");
    let scenario = with_supervisor(&dir, "caterpillar7", "modules = \"never\"");
    let swarm = Swarm::formed(
        EXE,
        &dir,
        &scenario,
        "--speed 4 --duration 600 --at 3:broadcast:walk",
        &CATERPILLAR_IDS,
    );
    assert!(swarm.wait_decided(&[0x1c], "walk", MINUTE));
    let old_pid = swarm.ps_row("module-0x1c")["pid"].as_u64().unwrap();
    assert_eq!(module_stats(&dir, 0x1c)["virtual_id"], 3);
    swarm.chaos_ok(&["restart", "0x1c"]);
    let row = swarm.ps_row("module-0x1c");
    assert_eq!(row["restarts"], 1, "{row}");
    assert_eq!(row["state"], "running", "{row}");
    assert_ne!(
        row["pid"].as_u64().unwrap(),
        old_pid,
        "a new process: {row}"
    );
    // The new process rejoins: same node id, virtual id 3, the swarm's decision, stepping.
    assert!(
        wait_for(Duration::from_secs(30), || {
            let st = module_stats(&dir, 0x1c);
            st["pid"].as_u64() == row["pid"].as_u64()
                && st["virtual_id"] == 3
                && st["decision"] == "walk"
                && st["gait_step"].as_u64().is_some()
                && st["live_nodes"].as_array().is_some_and(|l| l.len() == 7)
        }),
        "{}",
        module_stats(&dir, 0x1c)
    );
    swarm.expect_membership(&CATERPILLAR_IDS, Duration::from_secs(30), "rejoined");
    let s = swarm.stop_and_summary();
    let m = summary_module(&s, 0x1c);
    assert_eq!(m["restarts"], 1, "{m}");
    let actions = fault_actions(&s);
    assert!(
        actions.iter().any(|a| a.contains("restart:0x1c (chaos)")),
        "{actions:?}"
    );
    assert!(no_leftover_shm(&s), "no leftover shm");
}

/// SIGKILLs the modules `ids` from outside the launcher (a crash to the supervisor, which
/// restarts them), waits until every one runs again with the stats of its new life, and
/// returns the sim time by which the last of them was back.
fn sigkill_and_wait_for_restarts(dir: &Path, ids: &[u8]) -> f64 {
    let names: Vec<ProcessName> = ids.iter().map(|id| module_name(dir, *id)).collect();
    let pids: Vec<u32> = names
        .iter()
        .map(|n| {
            process_row(dir, *n)
                .and_then(|r| r.pid)
                .expect("a running module")
        })
        .collect();
    for pid in &pids {
        signal::send(*pid, Signal::Kill).expect("SIGKILL to a child of our launcher");
    }
    let back = wait_for(Duration::from_secs(60), || {
        names.iter().zip(&pids).all(|(n, old)| {
            let Some(row) = process_row(dir, *n) else {
                return false;
            };
            row.state == ProcessState::Running
                && row.pid.is_some_and(|p| p != *old)
                && stats(dir, *n).is_some_and(|s| s["pid"].as_u64() == row.pid.map(u64::from))
        })
    });
    assert!(
        back,
        "all restarted: {:?}",
        names
            .iter()
            .map(|n| process_row(dir, *n))
            .collect::<Vec<_>>()
    );
    sim_now(dir)
}

/// The rejoin tests' runs: long enough for a slow machine, short enough that a failed test's
/// launcher ends by itself.
const REJOIN_RUN: &str = "--speed 2 --duration 90 --no-timeline --at 3:broadcast:walk";

fn steps_of(dir: &Path, ids: &[u8]) -> Vec<u64> {
    ids.iter()
        .map(|id| module_stats(dir, *id)["steps"].as_u64().unwrap_or(0))
        .collect()
}

#[test]
fn the_coordinator_and_eight_more_sigkilled_after_the_boards_went_quiet_walk_on_after_restart() {
    let _turn = one_quadruped_at_a_time();
    let dir = run_dir("chaos-rejoin-majority");
    let swarm = Swarm::formed(EXE, &dir, "quadruped16", REJOIN_RUN, &QUADRUPED_IDS);
    // The boards repeat the command for 6 s: from 9 s on they are quiet.
    assert!(wait_for(MINUTE, || {
        sim_now(&dir) >= 10.0 && all_modules(&dir, &QUADRUPED_IDS, |s| s["decision"] == "walk")
    }));
    // The nine: the coordinator 0x12 and eight more (a majority of 16).
    let nine = [0x12, 0x15, 0x23, 0x2A, 0x31, 0x34, 0x38, 0x41, 0x45];
    let restarted_by = sigkill_and_wait_for_restarts(&dir, &nine);
    let resumed = wait_for(Duration::from_secs(60), || {
        QUADRUPED_IDS.iter().all(|id| {
            let s = module_stats(&dir, *id);
            s["decision"] == "walk" && s["last_step_sim_s"].as_f64() > Some(restarted_by)
        })
    });
    assert!(
        resumed,
        "every module walks and steps after the last restart (by {restarted_by:.1} s): {:?}",
        QUADRUPED_IDS
            .iter()
            .map(|id| {
                let s = module_stats(&dir, *id);
                (
                    *id,
                    s["decision"].clone(),
                    s["steps"].clone(),
                    s["last_step_sim_s"].clone(),
                )
            })
            .collect::<Vec<_>>()
    );
    let before = steps_of(&dir, &QUADRUPED_IDS);
    assert!(
        wait_for(Duration::from_secs(60), || {
            steps_of(&dir, &QUADRUPED_IDS)
                .iter()
                .zip(&before)
                .all(|(a, b)| a > b)
        }),
        "every module's steps keep increasing: {before:?} -> {:?}",
        steps_of(&dir, &QUADRUPED_IDS)
    );
    let s = swarm.stop_and_summary();
    for m in s["modules"].as_array().unwrap() {
        assert!(m["steps"].as_u64() > Some(0), "{m}");
        assert!(m["last_step_sim_s"].as_f64() > Some(restarted_by), "{m}");
    }
    assert!(no_leftover_shm(&s), "no leftover shm");
}

#[test]
fn a_minority_sigkilled_during_stop_after_the_boards_went_quiet_comes_back_stopped() {
    let _turn = one_quadruped_at_a_time();
    let dir = run_dir("chaos-rejoin-stop");
    let flags = format!("{REJOIN_RUN} --at 6:broadcast:stop");
    let swarm = Swarm::formed(EXE, &dir, "quadruped16", &flags, &QUADRUPED_IDS);
    assert!(wait_for(MINUTE, || {
        sim_now(&dir) >= 13.0 && all_modules(&dir, &QUADRUPED_IDS, |s| s["decision"] == "stop")
    }));
    // Six modules that saw the stop (a minority): the survivors' votes alone are then short of
    // a majority of the 16 (some modules never see the boards); only their decisions tell.
    let seen: Vec<u8> = QUADRUPED_IDS
        .iter()
        .copied()
        .filter(|id| module_stats(&dir, *id)["vote"] == "stop")
        .take(6)
        .collect();
    assert_eq!(seen.len(), 6, "six modules saw the stop");
    let restarted_by = sigkill_and_wait_for_restarts(&dir, &seen);
    let stopped = wait_decided(&dir, &QUADRUPED_IDS, "stop", Duration::from_secs(60));
    assert!(
        stopped,
        "all 16 stop again after the restarts (by {restarted_by:.1} s): {:?}",
        QUADRUPED_IDS
            .iter()
            .map(|id| (*id, module_stats(&dir, *id)["decision"].clone()))
            .collect::<Vec<_>>()
    );
    for id in &seen {
        let st = module_stats(&dir, *id);
        assert!(
            st["steps"].as_u64() >= Some(1),
            "it played the stop itself: {st}"
        );
    }
    let s = swarm.stop_and_summary();
    assert!(no_leftover_shm(&s), "no leftover shm");
}
