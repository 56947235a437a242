//! Recognition in the running swarm (issue 7), with real processes: robots placed by `.ckbot`
//! files with node ids drawn from the seed, a submodule controller that discovers the shape by
//! IR talk/listen (Algorithm 1), recognises it and downloads each module its gait column.
//!
//! What is checked against what: the controller's entries (`submodule-0` stats, then
//! `summary.json` `recognition`) against the world's truth (`world` stats `shape`, then
//! `summary.json` `shape`), and every module's downloaded column (`gait`) against the
//! column the library gait gives it through the reported mapping, computed here independently
//! with `recognition::Library::remapped_gait`.
//!
//! The launches of this file run one at a time (a file-wide lock): each is a whole swarm at
//! 10x speed, and CI has two cores.

use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::Duration;

use bus::ModuleAddr;
use recognition::{GaitMotion, Library, PortAdjacencyMatrix};
use serde_json::Value;
use tests::*;

const EXE: &str = env!("CARGO_BIN_EXE_ckbot-e2e");
const SPEED: &str = "10";

/// One swarm at a time in this file (see the module doc).
static SWARM: Mutex<()> = Mutex::new(());

fn one_swarm() -> std::sync::MutexGuard<'static, ()> {
    SWARM.lock().unwrap_or_else(|e| e.into_inner())
}

fn library() -> Library {
    Library::load_dir(&Library::default_dir()).unwrap().0
}

/// A JSON array of module addresses, as the world's stats write them (`node_ids`, `plugged`:
/// `"0x12"`, `"can1-0x12"`); every element must be one.
fn addrs_of(v: &Value) -> Vec<ModuleAddr> {
    v.as_array()
        .map(|a| {
            a.iter()
                .map(|x| {
                    x.as_str()
                        .and_then(|t| t.parse().ok())
                        .unwrap_or_else(|| panic!("not a module address: {x}"))
                })
                .collect()
        })
        .unwrap_or_default()
}

/// The downloaded gait of the module at `id` (null before a download).
fn gait_at(dir: &Path, id: ModuleAddr) -> Value {
    stats(dir, ProcessName::Module(id))
        .map(|s| s["gait"].clone())
        .unwrap_or_default()
}

/// The modules of a controller's entry (node ids of its segment, 0) as addresses in the run.
fn entry_addrs(entry: &Value) -> Vec<ModuleAddr> {
    bytes_of(&entry["node_ids"])
        .into_iter()
        .map(ModuleAddr::from)
        .collect()
}

/// Why a module's downloaded gait is not the one the mapping gives it (None: it is).
fn column_mismatch(
    lib: &Library,
    entry: &Value,
    node: u8,
    module: usize,
    got: &Value,
) -> Option<String> {
    let name = entry["matched"].as_str()?;
    let li = lib.find(name).expect("matched names a library entry");
    let mapping: Vec<usize> = entry["mapping"]
        .as_array()
        .expect("a match has a mapping")
        .iter()
        .map(|v| v.as_u64().unwrap() as usize)
        .collect();
    let Some(number) = entry["gait"].as_u64() else {
        // The configuration has no gait: nothing downloaded.
        return (!got.is_null())
            .then(|| format!("{node:#04x}: a gait {got} without a library gait"));
    };
    let gait = lib
        .remapped_gait(li, number as u32, &mapping)
        .expect("the reported gait is in the library");
    if got["number"].as_u64() != Some(number) {
        return Some(format!(
            "{node:#04x}: gait {} instead of {number}",
            got["number"]
        ));
    }
    let col = &got["column"];
    let near = |v: &Value, want: f64| v.as_f64().is_some_and(|g| (g - want.round()).abs() <= 1.0);
    let bad = match &gait.motion {
        GaitMotion::Periodic {
            amplitude,
            frequency,
            phase,
        } => {
            // The phase travels wrapped into (-180, 180] degrees: compare modulo a turn.
            let dphase = col["phase"]
                .as_f64()
                .map(|p| (p - phase[module].round()).rem_euclid(36000.0))
                .map(|d| d.min(36000.0 - d));
            col["type"] != "periodic"
                || !near(&col["amplitude"], amplitude[module])
                || !near(&col["frequency_centirad"], frequency[module] * 100.0)
                || dphase.is_none_or(|d| d > 1.0)
        }
        GaitMotion::Fixed { rows, period } => {
            let got_rows = col["rows"].as_array().cloned().unwrap_or_default();
            col["type"] != "fixed"
                || !near(&col["period_cs"], period * 100.0)
                || got_rows.len() != rows.len()
                || rows.iter().zip(&got_rows).any(|(r, g)| !near(g, r[module]))
        }
    };
    bad.then(|| {
        format!(
            "{node:#04x} (detected module {module}, library module {}): got {col}, want {:?}",
            mapping[module], gait.motion
        )
    })
}

/// Every module of `entry` holds (and plays) the column the mapping gives it.
fn columns_ok(dir: &Path, lib: &Library, entry: &Value) -> Result<(), String> {
    let ids = bytes_of(&entry["node_ids"]);
    for (i, node) in ids.iter().enumerate() {
        let got = module_gait(dir, *node);
        if let Some(why) = column_mismatch(lib, entry, *node, i, &got) {
            return Err(why);
        }
        if !got.is_null() && got["playing"] != true {
            return Err(format!("{node:#04x} holds its column but does not play it"));
        }
    }
    Ok(())
}

/// The entry's matrix is the truth (both are in ascending node-id order, so relabelling is
/// the identity) and its match and mapping are right for `config`.
fn check_entry(lib: &Library, entry: &Value, shape: &Value, config: &str) {
    assert_eq!(
        entry_addrs(entry),
        addrs_of(&shape["plugged"]),
        "discovered modules are the plugged ones"
    );
    let found = rows_of(&entry["matrix"]);
    assert_eq!(
        found,
        rows_of(&shape["matrix_by_node_id"]),
        "{config}: discovered matrix = truth"
    );
    assert_eq!(
        entry["missing_sightings"].as_array().map(Vec::len),
        Some(0),
        "{config}: {entry}"
    );
    let same: Vec<&str> = entry["same_shape"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|v| v.as_str())
        .collect();
    assert!(
        entry["matched"] == config || same.contains(&config),
        "{config}: matched {} (same shape {same:?})",
        entry["matched"]
    );
    // The mapping really maps the discovered matrix onto the matched library matrix.
    let matched = entry["matched"].as_str().unwrap();
    let lm = &lib.entries()[lib.find(matched).unwrap()].config.matrix;
    let mapping: Vec<usize> = entry["mapping"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap() as usize)
        .collect();
    let detected = PortAdjacencyMatrix::from_rows(
        &found
            .iter()
            .map(|r| r.iter().map(|p| *p as i64).collect())
            .collect::<Vec<Vec<i64>>>(),
    )
    .unwrap();
    assert!(
        detected.maps_onto(lm, &mapping),
        "{config}: mapping {mapping:?}"
    );
}

/// Starts a run and waits (deadline) until the controller's latest entry satisfies `done`.
fn run_until(
    scenario: &str,
    dir: &Path,
    extra: &[&str],
    timeout: Duration,
    mut done: impl FnMut(&[Value]) -> bool,
) -> (Value, Vec<Value>) {
    let flags = format!("--speed {SPEED} --duration 600 {}", extra.join(" "));
    let swarm = Swarm::launch(EXE, dir, scenario, &flags);
    let reached = wait_for(timeout, || done(&recognition_entries(dir)));
    let entries = recognition_entries(dir);
    let summary = swarm.stop_and_summary();
    assert!(
        reached,
        "{scenario} {extra:?}: condition not reached in {timeout:?}; entries {entries:?}"
    );
    assert!(summary["leftover_processes"].as_array().unwrap().is_empty());
    assert!(summary["leftover_shm_files"].as_array().unwrap().is_empty());
    (summary, entries)
}

#[test]
fn every_library_configuration_is_discovered_recognised_and_plays_its_mapped_columns() {
    let _one = one_swarm();
    let lib = library();
    let mut files: Vec<PathBuf> = std::fs::read_dir(ckbot_library())
        .expect("recognition/library")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "ckbot"))
        .filter(|p| recognition::ckbot::load(p).is_ok())
        .collect();
    files.sort();
    assert!(files.len() >= 12, "{files:?}");
    for (k, file) in files.iter().enumerate() {
        let config = recognition::ckbot::load(file).unwrap().config.name;
        let dir = run_dir(&format!("rec-{config}"));
        let seed = (100 + k).to_string();
        let f = file.display().to_string();
        let (summary, _) = run_until(
            "recognize",
            &dir,
            &["--config", &f, "--seed", &seed],
            Duration::from_secs(90),
            |entries| {
                entries
                    .last()
                    .is_some_and(|e| e["matched"].is_null() || columns_ok(&dir, &lib, e).is_ok())
            },
        );
        let entries = summary["recognition"].as_array().unwrap();
        let entry = entries.last().expect("a recognition entry");
        let shape = &summary["shape"];
        assert_eq!(shape["name"], config.as_str());
        // Random ids: never the library's 0, 1, 2 ... order.
        assert!(
            addrs_of(&shape["node_ids"])
                .iter()
                .all(|id| (0x01..=0x7E).contains(&id.node))
        );
        check_entry(&lib, entry, shape, &config);
        if let Err(why) = columns_ok(&dir, &lib, entry) {
            panic!("{config}: {why}");
        }
        for key in [
            "discovery_sim_s",
            "can_frames",
            "automorphisms",
            "same_shape",
        ] {
            assert!(entry.get(key).is_some(), "{config}: entry lacks {key}");
        }
        assert!(entry["can_frames"].as_u64().unwrap() > 0);
        eprintln!(
            "{config}: {} modules discovered in {:.2} s sim, {} CAN frames, matched {}",
            bytes_of(&entry["node_ids"]).len(),
            entry["discovery_sim_s"].as_f64().unwrap_or(f64::NAN),
            entry["can_frames"],
            entry["matched"]
        );
    }
}

#[test]
fn a_malformed_ckbot_file_is_rejected_with_its_file_and_line() {
    let loop6 = ckbot_testdata().join("Loop6.ckbot");
    let loop6 = loop6.to_str().unwrap();
    let (code, _, stderr) = ckbot(EXE, &["launch", "recognize", "--config", loop6]);
    assert_eq!(code, Some(2), "{stderr}");
    assert!(stderr.contains("Loop6.ckbot:8:"), "{stderr}");
    // Without --config, or --config with another scenario: exit 2 naming the flag.
    let (code, _, stderr) = ckbot(EXE, &["launch", "recognize"]);
    assert_eq!(code, Some(2));
    assert!(stderr.contains("--config"));
    let (code, _, _) = ckbot(EXE, &["launch", "caterpillar7", "--config", loop6]);
    assert_eq!(code, Some(2));
    // A timeline reconfiguration to a shape the library does not hold.
    let (code, _, stderr) = ckbot(
        EXE,
        &["launch", "recognize-snake", "--at", "5:reconfigure:Hexapod"],
    );
    assert_eq!(code, Some(2), "{stderr}");
    assert!(stderr.contains("Hexapod"), "{stderr}");
}

#[test]
fn reconfiguration_snake_tee_snake_rediscovers_each_shape_and_changes_the_gait() {
    let _one = one_swarm();
    let lib = library();
    let dir = run_dir("reconfigure");
    let flags = format!("--speed {SPEED} --seed 5");
    let swarm = Swarm::launch(EXE, &dir, "reconfigure", &flags);
    // While the Tee stands: its entry matches the world's truth of that epoch, and every
    // module plays its Tee column.
    let mut tee_gaits: Vec<(u8, Value)> = Vec::new();
    let mut missed = false;
    let tee = wait_for(Duration::from_secs(90), || {
        let Some(shape) = world_shape(&dir) else {
            return false;
        };
        // Back to the Snake before the Tee was seen playing: stop waiting, fail below.
        missed = shape["epoch"].as_u64() > Some(1);
        if missed {
            return true;
        }
        let entries = recognition_entries(&dir);
        let Some(e) = entries.get(1) else {
            return false;
        };
        if shape["epoch"] != 1 || columns_ok(&dir, &lib, e).is_err() {
            return false;
        }
        check_entry(&lib, e, &shape, "Tee");
        tee_gaits = bytes_of(&e["node_ids"])
            .into_iter()
            .map(|n| (n, module_gait(&dir, n)))
            .collect();
        true
    });
    let summary = swarm.summary(Duration::from_secs(120));
    assert!(
        tee && !missed,
        "the Tee was rediscovered and played before the next reconfiguration; entries {:?}",
        recognition_entries(&dir)
    );
    let entries = summary["recognition"].as_array().unwrap();
    let names: Vec<&str> = entries
        .iter()
        .map(|e| e["matched"].as_str().unwrap_or("-"))
        .collect();
    assert_eq!(names, ["Snake", "Tee", "Snake"], "{entries:?}");
    let sizes: Vec<usize> = entries
        .iter()
        .map(|e| bytes_of(&e["node_ids"]).len())
        .collect();
    assert_eq!(sizes, [4, 6, 4]);
    // Each rediscovery came after its reconfiguration.
    let starts: Vec<f64> = entries
        .iter()
        .map(|e| e["started_sim_s"].as_f64().unwrap())
        .collect();
    assert!(starts[1] > 25.0 && starts[2] > 65.0, "{starts:?}");
    let shape = &summary["shape"];
    assert_eq!(
        (shape["name"].as_str(), shape["epoch"].as_u64()),
        (Some("Snake"), Some(2))
    );
    check_entry(&lib, &entries[2], shape, "Snake");
    columns_ok(&dir, &lib, &entries[2]).unwrap();
    // The gait changed: the Tee's columns are not what the modules play now.
    let changed = tee_gaits
        .iter()
        .any(|(n, g)| module_gait(&dir, *n)["column"] != g["column"]);
    assert!(changed, "the gait changed with the shape");
    let recs = strings(&summary["reconfigurations"], "config");
    assert_eq!(recs, ["Tee", "Snake"]);
    assert!(fault_actions(&summary).contains(&"25:reconfigure:Tee".to_string()));
    // Spares were unplugged and are not counted in membership at the end.
    assert!(summary["membership_agreed_sim_s"].as_f64().is_some());
}

#[test]
fn a_broken_ir_port_is_reported_as_a_missing_sighting_not_a_wrong_shape() {
    let _one = one_swarm();
    // Where the seed puts the Snake's modules: the same pure placement the launcher uses.
    let seed = 5;
    let mut s = scenarios::Scenario::resolve("recognize-snake").unwrap();
    s.configure_robot(&Default::default(), seed).unwrap();
    let link = s.links[0];
    // The receiver of link.b's port that faces link.a: link.b never sees link.a.
    let (broken, port) = link.b;
    let neighbour = link.a.0;
    let at = format!("0:ir-break:{broken}:{port}");
    let dir = run_dir("broken-port");
    let seed_text = seed.to_string();
    let (summary, _) = run_until(
        "recognize-snake",
        &dir,
        &["--seed", &seed_text, "--at", &at],
        Duration::from_secs(90),
        |entries| {
            entries
                .last()
                .is_some_and(|e| !e["missing_sightings"].as_array().unwrap().is_empty())
        },
    );
    let entry = summary["recognition"]
        .as_array()
        .unwrap()
        .last()
        .unwrap()
        .clone();
    let missing: Vec<&str> = entry["missing_sightings"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|v| v.as_str())
        .collect();
    // The controller names the node ids of its segment.
    let (b, n) = (
        format!("{:#04x}", broken.node),
        format!("{:#04x}", neighbour.node),
    );
    assert!(
        missing.iter().any(|m| m.contains(&b) && m.contains(&n)),
        "the missing sighting names {b} and its neighbour {n}: {missing:?}"
    );
    assert!(
        entry["matched"].is_null(),
        "no shape claimed from a matrix with a hole: {entry}"
    );
    for id in s.plugged() {
        let g = gait_at(&dir, id);
        assert!(
            g.is_null() || g["playing"] != true,
            "{id} plays a gait: {g}"
        );
    }
    assert!(fault_actions(&summary).contains(&at));
}

#[test]
fn a_shape_not_in_the_library_is_reported_unknown_and_the_modules_stay_still() {
    let _one = one_swarm();
    let dir = run_dir("unknown-shape");
    let flags = format!("--speed {SPEED} --duration 600 --seed 9");
    let swarm = Swarm::launch(EXE, &dir, "recognize-unknown", &flags);
    let found = wait_for(Duration::from_secs(90), || {
        !recognition_entries(&dir).is_empty()
    });
    let entry = recognition_entries(&dir).first().cloned();
    // Watch the joints for 5 s sim after the verdict: no module moves.
    let ids = addrs_of(&world_shape(&dir).unwrap_or_default()["plugged"]);
    let position = |id: ModuleAddr| {
        stats(&dir, ProcessName::Module(id)).map(|s| s["position_centideg"].clone())
    };
    let before: Vec<_> = ids.iter().map(|id| position(*id)).collect();
    let sim_now = || {
        stats(&dir, ProcessName::World)
            .and_then(|s| s["sim_s"].as_f64())
            .unwrap_or(0.0)
    };
    let until = sim_now() + 5.0;
    let mut moved = Vec::new();
    let watched = wait_for(Duration::from_secs(30), || {
        for (id, b) in ids.iter().zip(&before) {
            let p = position(*id);
            if p != *b && !moved.contains(id) {
                moved.push(*id);
            }
        }
        sim_now() >= until
    });
    let summary = swarm.stop_and_summary();
    assert!(found, "the controller reported the shape");
    let entry = entry.unwrap();
    assert!(watched);
    assert!(moved.is_empty(), "modules moved: {moved:x?}");
    assert!(entry["matched"].is_null(), "{entry}");
    assert!(entry["mapping"].is_null());
    assert_eq!(entry["same_shape"].as_array().map(Vec::len), Some(0));
    // The unknown matrix is reported as found, and it is the truth.
    let shape = &summary["shape"];
    assert_eq!(shape["name"], "Plus");
    assert_eq!(
        rows_of(&entry["matrix"]),
        rows_of(&shape["matrix_by_node_id"])
    );
    assert_eq!(entry["missing_sightings"].as_array().map(Vec::len), Some(0));
    for id in &ids {
        assert!(gait_at(&dir, *id).is_null(), "{id} got a gait");
    }
}

#[test]
fn chaos_reconfigure_reshapes_a_live_robot_and_ps_shows_the_controller() {
    let _one = one_swarm();
    let dir = run_dir("chaos-reconfigure");
    let flags = format!("--speed {SPEED} --duration 600 --seed 3 --modules 6");
    let swarm = Swarm::launch(EXE, &dir, "recognize-snake", &flags);
    let snake = wait_for(Duration::from_secs(60), || {
        recognition_entries(&dir)
            .first()
            .is_some_and(|e| e["matched"] == "Snake")
    });
    let (_, ps, _) = swarm.ckbot(&["ps", "--json"]);
    let rows: Value = serde_json::from_str(&ps).unwrap_or_default();
    let tee = swarm.ckbot(&["chaos", "reconfigure", "Tee"]);
    let unknown = swarm.ckbot(&["chaos", "reconfigure", "Hexapod"]);
    let rediscovered = wait_for(Duration::from_secs(60), || {
        recognition_entries(&dir)
            .last()
            .is_some_and(|e| e["matched"] == "Tee")
    });
    let summary = swarm.stop_and_summary();
    assert!(snake, "the snake was recognised first");
    let controller = rows
        .as_array()
        .and_then(|r| r.iter().find(|p| p["name"] == "submodule-0").cloned())
        .unwrap_or_default();
    assert_eq!(controller["role"], "submodule", "ps: {rows}");
    assert_eq!(controller["state"], "running");
    assert_eq!(tee.0, Some(0), "{}", tee.2);
    // An unknown name is the world's to refuse: acknowledged, counted, no crash.
    assert_eq!(unknown.0, Some(0));
    assert!(unknown.2.contains("refused"));
    assert!(
        rediscovered,
        "the Tee was rediscovered: {:?}",
        summary["recognition"]
    );
    let world = summary["processes"]
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["name"] == "world")
        .unwrap();
    assert_eq!(world["extra"]["reconfigure_errors"], 1);
    assert_eq!(world["exit"], "exit 0");
    assert_eq!(summary["shape"]["name"], "Tee");
    let recs = summary["reconfigurations"].as_array().unwrap();
    assert_eq!(recs.len(), 2, "{recs:?}");
    assert!(recs.iter().all(|r| r["source"] == "chaos"));
}

#[test]
fn a_controller_restarted_twice_and_a_rebooted_module_end_in_a_fresh_correct_recognition() {
    let _one = one_swarm();
    let lib = library();
    let dir = run_dir("recognize-chaos");
    let flags = format!("--speed {SPEED} --duration 600");
    let swarm = Swarm::launch(EXE, &dir, "recognize-tee", &flags);
    let chaos = |args: &[&str]| swarm.chaos_ok(args);
    let phase = || stats(&dir, ProcessName::Submodule(0)).map(|s| s["phase"].clone());
    let count = || recognition_entries(&dir).len();
    // 1. The first discovery finishes; the controller is restarted after it ...
    let first = wait_for(Duration::from_secs(60), || count() == 1);
    chaos(&["restart", "submodule:0"]);
    // 2. ... and again in the middle of the discovery its successor starts.
    let midway = wait_for(Duration::from_secs(60), || {
        phase().is_some_and(|p| p == "talk rounds")
    });
    chaos(&["restart", "submodule:0"]);
    let second = wait_for(Duration::from_secs(60), || count() == 2);
    // 3. A module reboots: its boot-up heartbeat starts a rediscovery.
    chaos(&["restart", "v3"]);
    let third = wait_for(Duration::from_secs(60), || {
        let e = recognition_entries(&dir);
        e.len() >= 3 && columns_ok(&dir, &lib, e.last().unwrap()).is_ok()
    });
    let entries = recognition_entries(&dir);
    let summary = swarm.stop_and_summary();
    assert!(
        first && midway && second && third,
        "{first} {midway} {second} {third}: {entries:?}"
    );
    let shape = &summary["shape"];
    for e in &entries {
        check_entry(&lib, e, shape, "Tee");
    }
    // The first discovery survived both controller restarts in the record, and the summary
    // keeps every one.
    assert!(entries[0]["started_sim_s"].as_f64().unwrap() < 4.0);
    assert_eq!(
        summary["recognition"].as_array().map(Vec::len),
        Some(entries.len())
    );
    let restarts: u64 = summary["processes"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|p| p["name"] == "submodule-0")
        .map(|p| p["restarts"].as_u64().unwrap())
        .sum();
    assert_eq!(restarts, 2);
    assert!(summary["leftover_processes"].as_array().unwrap().is_empty());
    assert!(summary["leftover_shm_files"].as_array().unwrap().is_empty());
}
