//! End-to-end test of `ckbot export --mcap`: a real quadruped16 walks, its run is exported
//! while it runs and after it ended, and the file is read back with Foxglove's Python `mcap`
//! reader (`tests/python/read_mcap.py`). Every channel's message count must be what the run's
//! own files hold: a CAN channel per segment has a message per line of `bus/<bus>.log`, `/log`
//! one per log line, `/faults` one per line of `faults.jsonl`, a module's state channel one per
//! state event of its log, and the export's own `--json` summary says the same.
//!
//! CI installs `mcap` from PyPI (`.ci/run`). Without it the reading back is skipped with a
//! message, except under CI (`CI` set), where it fails.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use serde_json::Value;
use tests::*;

const EXE: &str = env!("CARGO_BIN_EXE_ckbot-e2e");

/// `ckbot export --mcap <out> --json` on a run: its summary.
fn export(dir: &Path, out: &Path) -> Value {
    let (code, stdout, stderr) = ckbot_on(
        EXE,
        dir,
        &["export", "--mcap", out.to_str().unwrap(), "--json"],
    );
    assert_eq!(code, Some(0), "export failed: {stderr}");
    serde_json::from_str(stdout.trim())
        .unwrap_or_else(|e| panic!("export --json is not one JSON object ({e}): {stdout}"))
}

/// The lines of a run file that are JSON objects (every line of a finished run's log is).
fn json_lines(path: &Path) -> Vec<Value> {
    std::fs::read_to_string(path)
        .unwrap_or_default()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{}: {e}: {l}", path.display())))
        .collect()
}

fn python_mcap_available() -> bool {
    Command::new("python3")
        .args(["-c", "import mcap"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

/// What Foxglove's Python reader reads in the file (see `tests/python/read_mcap.py`).
fn read_with_python(file: &Path) -> Value {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("python/read_mcap.py");
    let out = Command::new("python3")
        .arg(&script)
        .arg(file)
        .output()
        .expect("python3");
    assert!(
        out.status.success(),
        "read_mcap.py: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("read_mcap.py prints JSON")
}

/// Message counts by topic of an export's summary.
fn counts(summary: &Value) -> BTreeMap<String, u64> {
    summary["channels"]
        .as_object()
        .expect("channels")
        .iter()
        .map(|(t, c)| (t.clone(), c["messages"].as_u64().unwrap()))
        .collect()
}

#[test]
fn a_walking_quadruped_exports_to_mcap_channel_for_channel() {
    let dir = run_dir("mcap");
    let swarm = Swarm::formed(
        EXE,
        &dir,
        "quadruped16",
        "--speed 4 --duration 12 --at 1:broadcast:walk",
        &QUADRUPED_IDS,
    );

    // While it runs: what is there so far, and the summary says the run is live.
    let live = export(&dir, &dir.scratch("live.mcap"));
    assert_eq!(live["live"], true, "{live}");
    assert!(live["messages"].as_u64().unwrap() > 0, "{live}");
    assert_eq!(live["skipped"]["bus"], 0, "{live}");
    assert_eq!(live["skipped"]["logs"], 0, "{live}");

    swarm.summary(Duration::from_secs(120));
    let file = dir.scratch("run.mcap");
    let s = export(&dir, &file);
    assert_eq!(s["live"], false);
    assert_eq!(s["partial_lines"], 0, "a finished run has no half lines");
    for kind in ["bus", "logs", "faults"] {
        assert_eq!(
            s["skipped"][kind], 0,
            "no {kind} line of a real run is corrupt"
        );
    }
    let n = counts(&s);
    assert_eq!(
        s["messages"].as_u64().unwrap(),
        n.values().sum::<u64>(),
        "the total is the channels' sum"
    );
    assert_eq!(s["bytes"], std::fs::metadata(&file).unwrap().len());

    // The run's own counts, from its files.
    let run = launch::rundir::RunDir::open(dir.path()).unwrap();
    let buses = run.bus_logs();
    assert!(!buses.is_empty(), "the run recorded its bus");
    for (bus, path) in &buses {
        let lines = std::fs::read_to_string(path).unwrap().lines().count() as u64;
        assert!(lines > 0, "{bus} carried frames");
        assert_eq!(
            n[&format!("/can/{bus}")],
            lines,
            "a CAN message per line of {bus}"
        );
    }
    let logs: Vec<(String, Vec<Value>)> = run
        .log_files()
        .into_iter()
        .map(|(name, path)| (name, json_lines(&path)))
        .collect();
    let log_lines: usize = logs.iter().map(|(_, l)| l.len()).sum();
    assert_eq!(n["/log"], log_lines as u64, "a /log message per log line");
    let faults = std::fs::read_to_string(dir.join("faults.jsonl")).unwrap();
    assert_eq!(
        n["/faults"],
        faults.lines().count() as u64,
        "one per faults.jsonl line"
    );
    assert_eq!(n["/faults"], 1, "the timeline's broadcast");
    let events = || {
        logs.iter()
            .flat_map(|(name, lines)| lines.iter().map(move |l| (name, l)))
            .filter(|(_, l)| l["kind"] == "event")
    };
    let has_decision = |l: &Value| !l["fields"]["decision"].is_null();
    assert_eq!(
        n["/decisions"],
        events().filter(|(_, l)| has_decision(l)).count() as u64,
        "a /decisions message per log event with a decision"
    );
    for id in QUADRUPED_IDS {
        let name = ProcessName::Module(id).to_string();
        let states = events()
            .filter(|(n, _)| **n == name)
            .filter(|(_, l)| {
                has_decision(l)
                    || launch::export::STATE_EVENTS.contains(&l["message"].as_str().unwrap())
            })
            .count() as u64;
        let topic = format!("/modules/{id:#04x}/state");
        assert_eq!(
            n[&topic], states,
            "{topic}: a message per state event of {name}"
        );
        assert!(states > 0, "{name} logged its state");
    }
    let poses = events()
        .filter(|(n, l)| n.as_str() == "world" && l["message"] == "pose")
        .count() as u64;
    assert!(poses > 1, "the walking robot's pose was logged");
    for topic in ["/robot/pose", "/robot/pose2d", "/tf"] {
        assert_eq!(n[topic], poses, "{topic}: one per pose event of the world");
    }
    assert!(
        s["start_unix_ns"].as_u64().unwrap() < s["end_unix_ns"].as_u64().unwrap(),
        "{s}"
    );
    assert!(s["end_sim_s"].as_f64().unwrap() >= 12.0, "{s}");

    // The text summary names the file and every channel.
    let (code, text, err) = ckbot_on(EXE, &dir, &["export", "--mcap", file.to_str().unwrap()]);
    assert_eq!(code, Some(0), "{err}");
    assert!(text.contains(file.to_str().unwrap()), "{text}");
    for topic in n.keys() {
        assert!(text.contains(topic.as_str()), "{topic} missing: {text}");
    }

    if !python_mcap_available() {
        assert!(
            std::env::var_os("CI").is_none(),
            "the Python mcap package is missing under CI (.ci/run installs it)"
        );
        println!("skipped reading the file back: python3 -m pip install mcap to run it");
        return;
    }
    let py = read_with_python(&file);
    assert_eq!(py["not_json"], 0, "every message is JSON");
    assert_eq!(py["unordered"], 0, "messages are in log-time order");
    assert_eq!(py["messages"], s["messages"]);
    let channels = py["channels"].as_object().unwrap();
    assert_eq!(
        channels.keys().collect::<Vec<_>>(),
        n.keys().collect::<Vec<_>>(),
        "the same channels"
    );
    for (topic, c) in channels {
        assert_eq!(c["messages"], n[topic], "{topic}: messages read back");
        assert_eq!(c["schema"], s["channels"][topic]["schema"], "{topic}");
        assert_eq!(c["schema_encoding"], "jsonschema", "{topic}");
        assert_eq!(c["schema_is_json"], true, "{topic}");
        assert_eq!(c["message_encoding"], "json", "{topic}");
        if n[topic] > 0 {
            assert_eq!(
                py["statistics"][topic], n[topic],
                "{topic}: the file's statistics"
            );
        }
    }
    assert_eq!(channels["/log"]["schema"], "foxglove.Log");
    assert_eq!(channels["/robot/pose"]["schema"], "foxglove.PoseInFrame");
    assert_eq!(channels["/tf"]["schema"], "foxglove.FrameTransform");
    let log = &py["first"]["/log"];
    for key in [
        "timestamp",
        "level",
        "message",
        "name",
        "file",
        "line",
        "sim_s",
    ] {
        assert!(log.get(key).is_some(), "/log lacks {key}: {log}");
    }
    assert_eq!(py["first"]["/faults"]["action"], "1:broadcast:walk");
    assert_eq!(py["metadata"]["ckbot.run"]["scenario"], "quadruped16");
}

#[test]
fn export_of_a_missing_run_or_to_an_unwritable_file_is_bad_input() {
    let dir = run_dir("mcap-bad");
    let gone = dir.scratch("no-such-run");
    let out = dir.scratch("x.mcap");
    let (code, _, err) = ckbot(
        EXE,
        &[
            "export",
            "--mcap",
            out.to_str().unwrap(),
            "--run-dir",
            gone.to_str().unwrap(),
        ],
    );
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("no-such-run"), "{err}");
    assert!(!out.exists(), "nothing written");

    // A run folder that exists (empty), an output in a folder that does not.
    let run = dir.scratch("empty-run");
    std::fs::create_dir(&run).unwrap();
    let bad = dir.scratch("no-such-folder").join("x.mcap");
    let (code, _, err) = ckbot(
        EXE,
        &[
            "export",
            "--mcap",
            bad.to_str().unwrap(),
            "--run-dir",
            run.to_str().unwrap(),
        ],
    );
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("no-such-folder/x.mcap"), "{err}");
    let (code, _, err) = ckbot(EXE, &["export", "--run-dir", run.to_str().unwrap()]);
    assert_eq!(code, Some(2), "--mcap is required: {err}");
}
