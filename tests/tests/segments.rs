//! Membership per CAN segment, a split noticed at the end, every life of a process counted, and
//! the tools on a finished run (issue 12 items 2, 3, 4 and 8), on real processes.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use tests::*;

const EXE: &str = env!("CARGO_BIN_EXE_ckbot-e2e");

/// Two 4-module chains, 0x10..0x13 on segment 0 and 0x20..0x23 on segment 1.
fn two_chains() -> String {
    builtin_scenario("two-chains").display().to_string()
}

fn ids(v: &serde_json::Value) -> Vec<u8> {
    v.as_array()
        .unwrap_or_else(|| panic!("not a list of ids: {v}"))
        .iter()
        .map(|n| n.as_u64().unwrap() as u8)
        .collect()
}

fn segment(s: &serde_json::Value, seg: u64) -> serde_json::Value {
    s["segments"]
        .as_array()
        .unwrap_or_else(|| panic!("no segments in the summary: {s}"))
        .iter()
        .find(|g| g["segment"] == seg)
        .unwrap_or_else(|| panic!("no segment {seg}: {}", s["segments"]))
        .clone()
}

/// `ckbot <args> --run-dir <dir>` and how long it took.
fn timed_ckbot(args: &[&str], dir: &Path) -> (Option<i32>, String, String, Duration) {
    let t0 = Instant::now();
    let (code, out, err) = ckbot_on(EXE, dir, args);
    (code, out, err, t0.elapsed())
}

/// A finished two-segment run, launched once for the tests that only read it.
fn finished_two_chains() -> &'static (PathBuf, serde_json::Value) {
    static RUN: std::sync::OnceLock<(PathBuf, serde_json::Value)> = std::sync::OnceLock::new();
    RUN.get_or_init(|| {
        let dir = run_dir_until_exit("segments-two");
        let s = Swarm::launch(EXE, &dir, &two_chains(), "--speed 4 --duration 10")
            .summary(Duration::from_secs(120));
        (dir, s)
    })
}

#[test]
fn a_two_segment_run_exits_0_with_each_segment_agreed_on_its_own_modules() {
    let (_, s) = finished_two_chains();
    assert!(s["membership_agreed_sim_s"].is_number(), "{s}");
    for (seg, members, coordinator) in [
        (0, vec![0x10u8, 0x11, 0x12, 0x13], 0x10),
        (1, vec![0x20, 0x21, 0x22, 0x23], 0x20),
    ] {
        let g = segment(s, seg);
        assert_eq!(g["bus"], format!("can{seg}"), "{g}");
        assert_eq!(ids(&g["modules"]), members, "{g}");
        assert!(g["membership_agreed_sim_s"].is_number(), "{g}");
        assert_eq!(g["coordinator"], coordinator, "{g}");
        assert_eq!(g["agreed_at_end"], true, "{g}");
        assert_eq!(g["split_at_end"], false, "{g}");
        let views = g["views_at_end"].as_array().unwrap();
        assert_eq!(views.len(), 1, "{g}");
        assert_eq!(ids(&views[0]["live_nodes"]), members, "{g}");
        assert!(g["frames"].as_u64().unwrap() > 0, "{g}");
    }
    // Each module heard only its own segment.
    for m in s["modules"].as_array().unwrap() {
        let node = m["node_id"].as_u64().unwrap() as u8;
        let want: Vec<u8> = (0..4).map(|i| (node & 0xF0) + i).collect();
        assert_eq!(ids(&m["live_nodes"]), want, "{m}");
    }
}

#[test]
fn a_segment_cut_until_the_end_fails_the_run_naming_both_sides_in_hex() {
    let dir = run_dir("segments-cut");
    let flags = "--speed 2 --duration 22 --at 3:cut:0:0x10,0x11:0x12,0x13";
    let swarm = Swarm::launch(EXE, &dir, &two_chains(), flags);
    // While it lasts, `ckbot top` says so in its status line.
    let mut top_saw = String::new();
    let split_seen = wait_for(Duration::from_secs(60), || {
        let (_, out, _) = swarm.ckbot(&["top", "--json"]);
        let Ok(snap) = serde_json::from_str::<serde_json::Value>(&out) else {
            return false;
        };
        top_saw = snap["membership"].to_string();
        snap["membership"].as_array().is_some_and(|m| {
            m.iter().any(|b| {
                b["bus"] == "can0"
                    && b["agreed"] == false
                    && b["text"] == "0x10 0x11 see {0x10 0x11}; 0x12 0x13 see {0x12 0x13}"
            }) && m.iter().any(|b| b["bus"] == "can1" && b["agreed"] == true)
        })
    });
    assert!(split_seen, "top's status line: {top_saw}");
    let (code, stdout, stderr) = swarm.finish(Duration::from_secs(120));
    assert_eq!(code, Some(1), "a split swarm is a failed run: {stderr}");
    assert!(
        stderr.contains("segment 0 (can0) is split at the end")
            && stderr.contains("0x10 0x11 see {0x10 0x11}; 0x12 0x13 see {0x12 0x13}"),
        "{stderr}"
    );
    assert!(!stderr.contains("segment 1"), "segment 1 agreed: {stderr}");
    let s: serde_json::Value = serde_json::from_str(stdout.trim()).expect("summary on stdout");
    let cut = segment(&s, 0);
    assert!(
        cut["membership_agreed_sim_s"].is_number(),
        "agreed before the cut: {cut}"
    );
    assert_eq!(cut["split_at_end"], true, "{cut}");
    assert!(
        cut["disagreeing_since_sim_s"].as_f64().unwrap() >= 3.0,
        "{cut}"
    );
    assert_eq!(segment(&s, 1)["agreed_at_end"], true);
}

/// Lines of a run's candump recording of one bus.
fn recorded_lines(dir: &Path, bus: &str) -> u64 {
    std::fs::read_to_string(dir.join("bus").join(format!("{bus}.log")))
        .expect("bus recording")
        .lines()
        .count() as u64
}

#[test]
fn the_summary_counts_every_life_of_a_restarted_wire_and_module() {
    let dir = run_dir("segments-lives");
    let timeline = [
        "2:broadcast:walk",
        "4:restart:wire:0",
        "6.3:restart:wire:0",
        "8.1:restart:wire:0",
        "9:broadcast:stop",
        // After the stop: its new life has not walked, its first one has.
        "11.5:restart:0x1c",
    ];
    let flags = format!("--speed 2 --duration 14 --at {}", timeline.join(" --at "));
    let s = Swarm::launch(EXE, &dir, "caterpillar7", &flags).summary(Duration::from_secs(120));
    let wire = summary_process(&s, "wire");
    assert_eq!(wire["restarts"], 3, "{wire}");
    let lines = recorded_lines(&dir, "can0");
    let last_life = stats(&dir, ProcessName::Wire(0)).expect("wire stats")["frames_tx"]
        .as_u64()
        .unwrap();
    assert!(
        last_life < lines,
        "the last life alone did not record it all"
    );
    assert_eq!(wire["frames_tx"].as_u64().unwrap(), lines, "{wire}");
    assert_eq!(segment(&s, 0)["frames"].as_u64().unwrap(), lines);
    let walk = summary_decision(&s, "walk");
    assert_eq!(walk["agreeing_modules"], 7, "all seven walked: {walk}");
    assert!(walk["decided_sim_s"].get("module-0x1c").is_some(), "{walk}");
    let m = summary_module(&s, 0x1c);
    assert_eq!(m["restarts"], 1);
    let own = stats(&dir, ProcessName::module(0x1c)).unwrap();
    assert!(
        m["servo_ticks"].as_u64().unwrap() > own["servo_ticks"].as_u64().unwrap(),
        "both lives' servo ticks: {m} vs {own}"
    );
}

#[test]
fn chaos_and_broadcast_on_a_finished_run_exit_2_at_once_and_leave_no_shared_memory() {
    let (dir, s) = finished_two_chains();
    let prefix = s["prefix"].as_str().unwrap();
    assert!(shm_files(prefix).is_empty(), "clean after the run");
    for args in [&["chaos", "kill", "0x10"][..], &["broadcast", "walk"][..]] {
        let (code, _, err, took) = timed_ckbot(args, dir);
        assert_eq!(code, Some(2), "{args:?}: {err}");
        assert!(
            err.contains(&format!("run {} is not live", dir.display())),
            "{args:?}: {err}"
        );
        assert!(took < Duration::from_secs(2), "{args:?} took {took:?}");
        assert!(
            shm_files(prefix).is_empty(),
            "{args:?} left {:?}",
            shm_files(prefix)
        );
    }
}

/// `chain:NxS`: S generated chains, each on its own segment with its own membership and
/// coordinator, node ids 0..N on every segment; the summary names each module's segment, and
/// `can1-0x00` names segment 1's module 0 alone (segment 0's 0x00 lives on).
#[test]
fn chain_4x2_repeats_ids_per_segment_and_a_segment_address_names_one_module() {
    let dir = run_dir("chain4x2");
    let s = Swarm::launch(
        EXE,
        &dir,
        "chain:4x2",
        "--speed 4 --duration 8 --at 3:kill:can1-0x00",
    )
    .summary(Duration::from_secs(90));
    let modules = s["modules"].as_array().unwrap();
    assert_eq!(modules.len(), 8);
    let mut addrs = std::collections::BTreeSet::new();
    for m in modules {
        let (id, seg) = (
            m["node_id"].as_u64().unwrap(),
            m["segment"].as_u64().unwrap(),
        );
        assert!(id < 4 && seg < 2, "{m}");
        assert!(addrs.insert((seg, id)), "segment {seg} id {id:#04x} twice");
        let killed = (seg, id) == (1, 0);
        assert_eq!(m["alive_at_end"], !killed, "segment {seg} module {id:#04x}");
        if !killed {
            assert_eq!(
                m["coordinator"], seg,
                "segment {seg} module {id:#04x}: the lowest live id of its chain"
            );
        }
    }
    let segments = s["segments"].as_array().unwrap();
    assert_eq!(segments.len(), 2);
    for (k, g) in segments.iter().enumerate() {
        assert_eq!(g["segment"], k as u64);
        assert_eq!(g["agreed_at_end"], true, "{g}");
        // Segment 1 lost its 0x00 to the kill: 0x01 coordinates what is left.
        assert_eq!(g["coordinator"], k as u64, "{g}");
    }
    let faults = s["faults"].to_string();
    assert!(faults.contains("module-can1-0x00"), "{faults}");
    assert!(dir.join("logs/module-can1-0x00.jsonl").exists());
    assert!(dir.join("logs/module-0x00.jsonl").exists());
    assert_eq!(s["leftover_shm_files"].as_array().unwrap().len(), 0);
}
