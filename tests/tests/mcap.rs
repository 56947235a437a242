//! End-to-end test of `ckbot export --mcap`: a real quadruped16 walks, its run is exported
//! while it runs and after it ended, and the file is read back with Foxglove's Python `mcap`
//! reader (`tests/python/read_mcap.py`). Every channel's message count must be what the run's
//! own files hold: a CAN channel per segment has a message per line of `bus/<bus>.log`, `/log`
//! one per log line, `/faults` one per line of `faults.jsonl`, a module's state channel one per
//! state event of its log, and the export's own `--json` summary says the same.
//!
//! The test does not count on the timeline holding only its own broadcast (a scenario's
//! default timeline may add walk, turn and stop): it compares with whatever `faults.jsonl` has.
//! A corrupt line added to the finished run's files is skipped with a warning naming it.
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

/// `ckbot export --mcap <out> --json` on a run: its summary and its stderr.
fn export_with_stderr(dir: &Path, out: &Path) -> (Value, String) {
    let (code, stdout, stderr) = ckbot_on(
        EXE,
        dir,
        &["export", "--mcap", out.to_str().unwrap(), "--json"],
    );
    assert_eq!(code, Some(0), "export failed: {stderr}");
    let summary = serde_json::from_str(stdout.trim())
        .unwrap_or_else(|e| panic!("export --json is not one JSON object ({e}): {stdout}"));
    (summary, stderr)
}

/// [`export_with_stderr`] of a run whose files are all sound: no warning.
fn export(dir: &Path, out: &Path) -> Value {
    let (summary, stderr) = export_with_stderr(dir, out);
    assert!(!stderr.contains("warning"), "{stderr}");
    summary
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

/// What Foxglove's Python reader reads in the file, every message of `/faults` kept (see
/// `tests/python/read_mcap.py`).
fn read_with_python(file: &Path) -> Value {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("python/read_mcap.py");
    let out = Command::new("python3")
        .arg(&script)
        .arg(file)
        .arg("/faults")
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

/// The actions of a run's `faults.jsonl`, in file order (a line the launcher is still writing
/// is not one yet).
fn fault_actions_of(dir: &Path) -> Vec<String> {
    std::fs::read_to_string(dir.join("faults.jsonl"))
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str::<Value>(l).ok())
        .filter_map(|l| Some(l["action"].as_str()?.to_string()))
        .collect()
}

const WALK: &str = "1:broadcast:walk";

#[test]
fn a_walking_quadruped_exports_to_mcap_channel_for_channel() {
    // Asked first: under CI a missing reader fails before a swarm is started for nothing.
    let python = python_mcap_available();
    assert!(
        python || std::env::var_os("CI").is_none(),
        "the Python mcap package is missing under CI (.ci/run installs it)"
    );
    let dir = run_dir("mcap");
    // A run that goes on until it is stopped, so the live export is one however slow the
    // machine is.
    let swarm = Swarm::formed(
        EXE,
        &dir,
        "quadruped16",
        &format!("--speed 4 --duration 600 --at {WALK}"),
        &QUADRUPED_IDS,
    );

    // While it runs, once the launcher has broadcast: what is there so far, and the summary
    // says the run is live.
    assert!(
        wait_for(Duration::from_secs(60), || fault_actions_of(&dir)
            .iter()
            .any(|a| a == WALK)),
        "the launcher broadcast walk"
    );
    let live_file = dir.scratch("live.mcap");
    let live = export(&dir, &live_file);
    assert_eq!(live["live"], true, "{live}");
    assert!(live["messages"].as_u64().unwrap() > 0, "{live}");
    for kind in ["bus", "logs", "faults"] {
        assert_eq!(
            live["skipped"][kind], 0,
            "a live {kind} file is sound: {live}"
        );
    }
    assert!(
        live["channels"]["/faults"]["messages"].as_u64().unwrap() >= 1,
        "{live}"
    );

    // A few seconds of walking (poses on the floor), then the run ends as Ctrl-C ends it.
    assert!(
        wait_for(Duration::from_secs(60), || sim_now(&dir) >= 6.0),
        "the run reached 6 s sim"
    );
    let run_summary = swarm.stop_and_summary();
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
    let actions = fault_actions_of(&dir);
    assert!(actions.iter().any(|a| a == WALK), "{actions:?}");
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
        let name = ProcessName::module(id).to_string();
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
    let sim_seconds = run_summary["sim_seconds"].as_f64().unwrap();
    assert!(
        s["end_sim_s"].as_f64().unwrap() >= sim_seconds - 0.5,
        "the export reaches the run's end ({sim_seconds} s): {s}"
    );

    // The live export was a part of the whole: no channel the finished run lacks, none with
    // more messages than it has now.
    for (topic, count) in counts(&live) {
        let now = n.get(&topic).copied();
        assert!(
            now.is_some_and(|now| count <= now),
            "{topic}: {count} live, {now:?} at the end"
        );
    }
    assert!(
        live["messages"].as_u64() < s["messages"].as_u64(),
        "the run went on"
    );

    // Without --run-dir: the newest run under ./runs, as the other views take.
    let cwd = dir.scratch("cwd");
    std::fs::create_dir_all(cwd.join("runs").join("0-older")).unwrap();
    std::os::unix::fs::symlink(dir.path(), cwd.join("runs").join("9-newest")).unwrap();
    let out = Command::new(EXE)
        .args(["export", "--mcap", "default.mcap", "--json"])
        .current_dir(&cwd)
        .stdin(Stdio::null())
        .output()
        .expect("run ckbot");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let by_default: Value = serde_json::from_slice(&out.stdout).expect("--json");
    assert_eq!(by_default["run_dir"], "runs/9-newest", "{by_default}");
    assert_eq!(counts(&by_default), n, "the same run, the same channels");
    assert!(cwd.join("default.mcap").is_file());

    // The text summary names the file and every channel.
    let (code, text, err) = ckbot_on(EXE, &dir, &["export", "--mcap", file.to_str().unwrap()]);
    assert_eq!(code, Some(0), "{err}");
    assert!(text.contains(file.to_str().unwrap()), "{text}");
    for topic in n.keys() {
        assert!(text.contains(topic.as_str()), "{topic} missing: {text}");
    }

    corrupt_lines_are_skipped_naming_them(&dir, &run, &n);

    if !python {
        println!("skipped reading the files back: python3 -m pip install mcap to run it");
        return;
    }
    // The live file is a whole MCAP file too.
    let py_live = read_with_python(&live_file);
    assert_eq!(py_live["messages"], live["messages"], "{py_live}");
    assert_eq!(py_live["not_json"], 0);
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
    for key in ["timestamp", "level", "message", "name", "file", "line"] {
        assert!(log.get(key).is_some(), "/log lacks {key}: {log}");
    }
    // Every action read back, in time order, is one of faults.jsonl's (which is in the order
    // they were done).
    let read_back: Vec<&str> = py["all"]["/faults"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f["action"].as_str().unwrap())
        .collect();
    assert_eq!(read_back, actions, "the actions of faults.jsonl, in order");
    assert_eq!(py["metadata"]["ckbot.run"]["scenario"], "quadruped16");
}

/// A torn line at the end of a module's log and a garbage line in the middle of a bus log (a
/// crash, a hand edit): the export goes on without them, warns naming each file and line, and
/// counts them; every other message is still there.
fn corrupt_lines_are_skipped_naming_them(
    dir: &RunDir,
    run: &launch::rundir::RunDir,
    before: &BTreeMap<String, u64>,
) {
    let log = run.log_path(ProcessName::module(QUADRUPED_IDS[0]));
    let log_lines = std::fs::read_to_string(&log).unwrap().lines().count();
    let mut text = std::fs::read_to_string(&log).unwrap();
    text.push_str("{\"kind\":\"event\",\"wall_us\":17");
    std::fs::write(&log, text).unwrap();
    let (bus, bus_path) = &run.bus_logs()[0];
    let mut lines: Vec<String> = std::fs::read_to_string(bus_path)
        .unwrap()
        .lines()
        .map(str::to_string)
        .collect();
    lines.insert(2, "(17000.0) can0 garbage".into());
    std::fs::write(bus_path, lines.join("\n") + "\n").unwrap();

    let (s, stderr) = export_with_stderr(dir, &dir.scratch("corrupt.mcap"));
    assert_eq!(s["skipped"]["logs"], 1, "{s}");
    assert_eq!(s["skipped"]["bus"], 1, "{s}");
    assert!(
        stderr.contains(&format!(
            "{}:{}: not a log line; skipped",
            log.display(),
            log_lines + 1
        )),
        "the warning names the log and its line: {stderr}"
    );
    assert!(
        stderr.contains(&format!(
            "{}:3: not a candump -l line; skipped",
            bus_path.display()
        )),
        "the warning names the bus log and its line: {stderr}"
    );
    let after = counts(&s);
    assert_eq!(
        after[&format!("/can/{bus}")],
        before[&format!("/can/{bus}")]
    );
    assert_eq!(after, *before, "nothing else is lost");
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
