//! IR fault tolerance with real processes: boards broadcast, modules share observations over
//! the CAN wire, vote, and step on the coordinator's Go.

use std::time::Duration;

use module_actor::GaitLibrary;
use tests::*;

const EXE: &str = env!("CARGO_BIN_EXE_ckbot-e2e");

/// Runs `scenario` with `flags` to its end and returns its summary.
fn summary(dir: &std::path::Path, scenario: &str, flags: &str) -> serde_json::Value {
    Swarm::launch(EXE, dir, scenario, flags).summary(Duration::from_secs(120))
}

#[test]
fn the_caterpillar_with_three_broken_receivers_decides_walk_and_plays_its_columns() {
    let dir = run_dir("ft-caterpillar");
    // Sim seconds to spare after the decision (about 1 s): on a loaded machine the processes
    // lag the clock at speed 4.
    let flags = "--speed 4 --duration 14 --at 3:broadcast:walk";
    let s = summary(&dir, "caterpillar7-faulty", flags);
    let d = &s["decisions"].as_array().unwrap()[0];
    assert_eq!(d["command"], "walk");
    assert_eq!(d["agreeing_modules"], 7, "{d}");
    assert_eq!(
        d["acted_sim_s"].as_object().unwrap().len(),
        7,
        "every module stepped: {d}"
    );
    let walk = GaitLibrary::chain(7).gaits[&bus::catalog::ir_command::WALK].clone();
    let mut goals = Vec::new();
    for (i, id) in CATERPILLAR_IDS.iter().enumerate() {
        let st = stats(&dir, ProcessName::module(*id)).unwrap();
        assert_eq!(st["decision"], "walk");
        assert_eq!(st["virtual_id"], i as u64 + 1);
        let step = st["gait_step"].as_u64().expect("a gait step") as u16;
        let goal = st["servo_goal"].as_i64().unwrap() as i16;
        assert_eq!(
            Some(goal),
            walk.angle(step, i as u8 + 1),
            "module {id:#04x} plays column {}",
            i + 1
        );
        goals.push(goal);
        let broken = [0x12, 0x1C, 0x30].contains(id);
        assert_eq!(
            st["vote"].is_null(),
            broken,
            "broken receivers have no vote of their own"
        );
    }
    assert!(
        goals.windows(2).any(|w| w[0] != w[1]),
        "a travelling wave, not one column for all"
    );
    let world = summary_process(&s, "world");
    assert!(
        world["extra"]["floor"]["pose"]["x"].as_f64().unwrap() > 0.0,
        "the caterpillar moved forward"
    );
}

#[test]
fn the_quadruped_decides_walk_then_stop_all_16_agreeing() {
    let dir = run_dir("ft-quadruped");
    let flags = "--speed 4 --duration 14 --no-timeline --at 3:broadcast:walk --at 8:broadcast:stop";
    let s = summary(&dir, "quadruped16", flags);
    let decisions = s["decisions"].as_array().unwrap();
    assert_eq!(strings(&s["decisions"], "command"), ["walk", "stop"]);
    for d in decisions {
        assert_eq!(d["agreeing_modules"], 16, "{d}");
        assert_eq!(d["acted_sim_s"].as_object().unwrap().len(), 16, "{d}");
        assert!(d["step_skew_ms"].as_f64().is_some());
    }
    for m in s["modules"].as_array().unwrap() {
        assert_eq!(m["alive_at_end"], true);
    }
    for id in QUADRUPED_IDS {
        let st = stats(&dir, ProcessName::module(id)).unwrap();
        let cmds = strings(&st["decisions"], "command");
        assert_eq!(cmds, ["walk", "stop"], "module {id:#04x}");
    }
}

#[test]
fn ckbot_broadcast_commands_a_live_run() {
    let dir = run_dir("ft-broadcast");
    let flags = "--speed 2 --duration 600";
    let swarm = Swarm::formed(EXE, &dir, "caterpillar7", flags, &CATERPILLAR_IDS);
    let (code, _, err) = swarm.ckbot(&["broadcast", "turn-left"]);
    assert_eq!(code, Some(0), "{err}");
    let decided = swarm.wait_decided(&CATERPILLAR_IDS, "turn-left", Duration::from_secs(60));
    assert!(decided, "every module decided turn-left");
    let (code, _, _) = swarm.ckbot(&["broadcast", "dance"]);
    assert_eq!(code, Some(2));
    let s = swarm.stop_and_summary();
    let d = &s["decisions"].as_array().unwrap()[0];
    assert_eq!(d["command"], "turn-left");
    assert_eq!(d["agreeing_modules"], 7);
}

#[test]
fn a_lying_third_in_two_thirds_mode_never_moves_a_correct_module_off_walk() {
    let dir = run_dir("ft-two-thirds-liars");
    let base = std::fs::read_to_string(builtin_scenario("caterpillar7")).unwrap();
    assert!(base.contains("mode = \"majority\""));
    let scenario = dir.scratch("caterpillar7-two-thirds.toml");
    std::fs::write(
        &scenario,
        base.replace("mode = \"majority\"", "mode = \"two-thirds\""),
    )
    .unwrap();
    // floor((7 - 1) / 3) = 2 liars, lying before the broadcast and changing their story.
    let liars = [0x21u8, 0x3E];
    let timeline = [
        "2.2:lie:0x21:turn-right",
        "2.2:lie:0x3e:turn-right",
        "3:broadcast:walk",
        "9:lie:0x21:turn-left",
        "9:lie:0x3e:stop",
    ];
    let flags = format!("--speed 8 --duration 16 --at {}", timeline.join(" --at "));
    let s = summary(&dir, scenario.to_str().unwrap(), &flags);
    let mut vectors = 0;
    for id in CATERPILLAR_IDS {
        let st = stats(&dir, ProcessName::module(id)).expect("stats");
        vectors += st["vectors_sent"].as_u64().unwrap();
        if liars.contains(&id) {
            continue;
        }
        let decided: Vec<&str> = st["decisions"]
            .as_array()
            .unwrap()
            .iter()
            .filter_map(|d| d["command"].as_str())
            .collect();
        assert_eq!(
            decided,
            vec!["walk"],
            "{id:#04x} only ever decided walk: {st}"
        );
        assert_eq!(st["decision"], "walk", "{id:#04x}");
        assert!(
            st["gait_step"].as_u64().is_some_and(|s| s > 3),
            "{id:#04x} walks: {st}"
        );
    }
    assert!(vectors >= 7, "the second round ran: {vectors} vote vectors");
    let d = &s["decisions"].as_array().unwrap()[0];
    assert_eq!(d["command"], "walk");
    assert!(
        d["vote_frames"].as_u64().unwrap() >= 7,
        "observations and vectors: {d}"
    );
}
