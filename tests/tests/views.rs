//! End-to-end tests of the tracing views with real swarms: JSON logs and `ckbot logs`, the
//! candump recording read by python-can, `dump -f` and `replay` on a live bus, the merged
//! Chrome trace, `ckbot plot`, and `ckbot top` in a real terminal under tmux.
//!
//! CI installs python-can (PyPI) and tmux (see `.ci/run`); these tests fail with a message
//! saying so when either is missing.

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::Duration;

use launch::rundir::proc_state;
use launch::signal::{self, Signal};
use tests::*;

const EXE: &str = env!("CARGO_BIN_EXE_ckbot-e2e");

/// `ckbot <args> --run-dir <dir>` (the folder of the shared finished run, or another).
fn view(dir: &Path, args: &[&str]) -> (Option<i32>, String, String) {
    ckbot_on(EXE, dir, args)
}

fn json_lines(text: &str) -> Vec<serde_json::Value> {
    text.lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("not JSON ({e}): {l}")))
        .collect()
}

/// One finished caterpillar7 run shared by the offline-view tests: servo commands, a kill and
/// a restart, logged at debug so every state machine step is a span.
fn finished_run() -> &'static Path {
    static RUN: OnceLock<PathBuf> = OnceLock::new();
    RUN.get_or_init(|| {
        let dir = run_dir_until_exit("views-finished");
        let timeline = [
            "1:servo:all:4500",
            // Dead after 2.5 heartbeat periods: the last beat before the kill is at 2 s,
            // so the others see 0x17 leave at 4.5 s, well before it restarts at 6 s.
            "2.5:kill:0x17",
            "6:restart:0x17",
            "5:servo:0x12:-3000",
        ];
        let flags = format!(
            "--speed 4 --duration 8 --log-level debug --at {}",
            timeline.join(" --at ")
        );
        Swarm::launch(EXE, &dir, "caterpillar7", &flags).summary(Duration::from_secs(120));
        dir
    })
}

fn process_names(dir: &Path) -> Vec<ProcessName> {
    processes(dir).unwrap().names()
}

#[test]
fn every_process_logs_json_lines_and_logs_merges_them_in_time_order() {
    let dir = finished_run();
    let names = process_names(dir);
    assert_eq!(names.len(), 9);
    let mut events = 0;
    for &name in &names {
        let path = dir.join("logs").join(format!("{name}.jsonl"));
        let text = std::fs::read_to_string(&path).unwrap();
        let lines = json_lines(&text);
        assert!(!lines.is_empty(), "{name} logged nothing");
        for l in &lines {
            for key in [
                "kind", "wall_us", "sim_s", "node", "role", "name", "level", "target", "message",
                "fields",
            ] {
                assert!(l.get(key).is_some(), "{name}: line lacks {key}: {l}");
            }
            assert_eq!(l["name"], name.to_string());
            assert!(l["wall_us"].as_u64().unwrap() > 1_600_000_000_000_000);
            if let ProcessName::Module(addr) = name {
                assert_eq!(l["role"], "module");
                // A log line's `node` is the CAN node id; the name carries the segment.
                assert_eq!(l["node"], addr.node);
            } else {
                assert!(l["node"].is_null());
            }
            if l["kind"] == "event" {
                events += 1;
            }
        }
        if matches!(name, ProcessName::Module(_) | ProcessName::Wire(_)) {
            assert!(
                lines
                    .iter()
                    .any(|l| l["kind"] == "span" && l["message"] == "step"),
                "{name}: at --log-level debug every step is a span"
            );
        }
    }
    // Merged: every event once, in wall-clock order.
    let (code, out, err) = view(dir, &["logs", "--json"]);
    assert_eq!(code, Some(0), "{err}");
    let merged = json_lines(&out);
    let timeline = std::fs::read_to_string(dir.join("faults.jsonl"))
        .unwrap()
        .lines()
        .count();
    assert_eq!(timeline, 4, "four timeline actions");
    assert_eq!(
        merged.len(),
        events + timeline,
        "every event and timeline action once; spans are left out unless --spans"
    );
    assert!(
        merged
            .iter()
            .any(|l| l["name"] == "launcher" && l["message"] == "fault kill"),
        "the kill is in the merged log"
    );
    let ts: Vec<u64> = merged
        .iter()
        .map(|l| l["wall_us"].as_u64().unwrap())
        .collect();
    assert!(ts.windows(2).all(|w| w[0] <= w[1]), "merged in time order");
    // Text form: a [prefix] per process.
    let (_, text, _) = view(dir, &["logs"]);
    for prefix in ["[m12]", "[m17]", "[m3e]", "[w0]", "[world]", "[launcher]"] {
        assert!(
            text.lines().any(|l| l.starts_with(prefix)),
            "no {prefix} line"
        );
    }
    // -n picks one process, --since cuts by sim time, --grep and --level filter.
    let (_, one, _) = view(dir, &["logs", "-n", "0x17"]);
    assert!(!one.is_empty());
    assert!(one.lines().all(|l| l.starts_with("[m17]")), "{one}");
    let (_, left, _) = view(dir, &["logs", "--grep", "peer left peer=0x17"]);
    let leavers: Vec<&str> = left.lines().collect();
    assert_eq!(
        leavers.len(),
        6,
        "the six others saw 0x17 leave after the kill: {left}"
    );
    let (_, since, _) = view(dir, &["logs", "--since", "3", "--json"]);
    assert!(
        json_lines(&since)
            .iter()
            .all(|l| l["sim_s"].as_f64().unwrap() >= 3.0)
    );
    let (_, warn, _) = view(dir, &["logs", "--level", "warn", "--json"]);
    assert!(
        json_lines(&warn)
            .iter()
            .all(|l| matches!(l["level"].as_str(), Some("WARN") | Some("ERROR")))
    );
    let (code, _, err) = view(dir, &["logs", "--grep", "("]);
    assert_eq!(code, Some(2), "a bad regex is bad input: {err}");
}

fn python_can_available() -> bool {
    Command::new("python3")
        .args(["-c", "import can"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

#[test]
fn python_can_reads_the_recorded_bus_frame_for_frame() {
    assert!(
        python_can_available(),
        "python-can is missing: python3 -m pip install python-can (CI does this in .ci/run)"
    );
    let dir = finished_run();
    let log = dir.join("bus/can0.log");
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("python/read_candump.py");
    let out = Command::new("python3")
        .arg(&script)
        .arg(&log)
        .output()
        .expect("python3");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let py = v["frames"].as_array().unwrap();
    // Frame for frame what our own parser reads.
    let text = std::fs::read_to_string(&log).unwrap();
    let ours: Vec<(u64, String, bus::CanFrame)> = text
        .lines()
        .map(|l| bus::candump::parse_line(l).unwrap())
        .collect();
    assert_eq!(py.len(), ours.len(), "frame count");
    for (p, (ts, iface, frame)) in py.iter().zip(&ours) {
        assert_eq!(p["id"], frame.id());
        assert_eq!(p["channel"], iface.as_str());
        assert_eq!(p["extended"], false);
        let hex: String = frame.data().iter().map(|b| format!("{b:02X}")).collect();
        assert_eq!(p["data"], hex.as_str());
        let pts = p["ts"].as_f64().unwrap();
        assert!(
            (pts - *ts as f64 / 1e6).abs() < 1e-5,
            "timestamp {pts} vs {ts}"
        );
    }
    // And what the swarm sent: the wire delivered exactly these frames...
    let wire = stats(dir, ProcessName::Wire(0)).unwrap();
    assert_eq!(wire["frames_tx"].as_u64().unwrap() as usize, py.len());
    let seen = |id: u16, data: &str| py.iter().any(|p| p["id"] == id && p["data"] == data);
    for id in CATERPILLAR_IDS {
        // ...each module's heartbeat (0x700 | id, state operational)...
        assert!(seen(0x700 | id as u16, "05"), "heartbeat of {id:#04x}");
        // ...the launcher's command to 45.00 degrees (0x100 | id, op 1, 4500 little endian)...
        assert!(seen(0x100 | id as u16, "019411"), "command to {id:#04x}");
    }
    // ...the position reports of servos that reached it (0x200 | id)...
    for id in [0x1C, 0x21, 0x2B, 0x30, 0x3E] {
        assert!(
            seen(0x200 | id, "019411"),
            "{id:#04x} reports 45.00 degrees"
        );
    }
    // ...and 0x12 going to -30.00 degrees (-3000 = 0xF448).
    assert!(seen(0x112, "0148F4"));
    assert!(seen(0x212, "0148F4"));
}

#[test]
fn trace_has_a_track_per_process_monotonic_timestamps_and_the_faults() {
    let dir = finished_run();
    let out = dir.join("test-trace.json");
    let (code, stdout, err) = view(dir, &["trace", "--out", out.to_str().unwrap(), "--json"]);
    assert_eq!(code, Some(0), "{err}");
    let summary: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    assert_eq!(summary["out"], out.to_str().unwrap());
    let trace: serde_json::Value = serde_json::from_slice(&std::fs::read(&out).unwrap()).unwrap();
    let events = trace["traceEvents"].as_array().unwrap();
    // A named track per process.
    let mut pid_of: BTreeMap<String, u64> = BTreeMap::new();
    for e in events
        .iter()
        .filter(|e| e["ph"] == "M" && e["name"] == "process_name")
    {
        let name = e["args"]["name"].as_str().unwrap();
        pid_of.insert(
            name.split(' ').next().unwrap().to_string(),
            e["pid"].as_u64().unwrap(),
        );
    }
    for name in process_names(dir) {
        let pid = *pid_of
            .get(&name.to_string())
            .unwrap_or_else(|| panic!("no track for {name}"));
        if matches!(name, ProcessName::Module(_)) {
            assert!(
                events
                    .iter()
                    .any(|e| e["pid"] == pid && e["ph"] == "X" && e["name"] == "step"),
                "{name} has step spans"
            );
            assert!(
                events.iter().any(|e| e["pid"] == pid && e["ph"] == "i"),
                "{name} has log events"
            );
        }
    }
    // Timestamps never go back on a track (pid, tid).
    let mut last: BTreeMap<(u64, u64), f64> = BTreeMap::new();
    for e in events.iter().filter(|e| e["ph"] != "M") {
        let key = (e["pid"].as_u64().unwrap(), e["tid"].as_u64().unwrap());
        let ts = e["ts"].as_f64().expect("every event has ts");
        assert!(ts > 1.6e15, "absolute microseconds");
        if let Some(prev) = last.insert(key, ts) {
            assert!(ts >= prev, "track {key:?} goes back: {prev} -> {ts}");
        }
        if e["ph"] == "X" {
            assert!(e["dur"].as_f64().unwrap() >= 0.0);
        }
    }
    // The injected faults: global instants, and the kill window on 0x17's track.
    let faults: Vec<&serde_json::Value> = events
        .iter()
        .filter(|e| e["cat"] == "fault" && e["ph"] == "i" && e["s"] == "g")
        .collect();
    let actions: Vec<&str> = faults
        .iter()
        .map(|e| e["args"]["action"].as_str().unwrap())
        .collect();
    assert!(actions.contains(&"2.5:kill:0x17"), "{actions:?}");
    assert!(actions.contains(&"6:restart:0x17"), "{actions:?}");
    let m17 = pid_of["module-0x17"];
    assert!(
        events
            .iter()
            .any(|e| e["pid"] == m17 && e["ph"] == "X" && e["name"] == "kill"),
        "kill window on module-0x17"
    );
    // Bus frame counters.
    let wire = pid_of["wire-can0"];
    let counters: Vec<&serde_json::Value> = events
        .iter()
        .filter(|e| e["ph"] == "C" && e["pid"] == wire)
        .collect();
    assert!(counters.len() > 10);
    assert!(
        counters
            .iter()
            .any(|e| e["args"]["heartbeat"].as_f64().unwrap_or(0.0) > 0.0)
    );
}

#[test]
fn plot_writes_an_svg_with_angles_decisions_faults_and_traffic() {
    let dir = finished_run();
    let out = dir.join("test-plot.svg");
    let (code, stdout, err) = view(dir, &["plot", "--out", out.to_str().unwrap(), "--json"]);
    assert_eq!(code, Some(0), "{err}");
    let v: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    assert_eq!(v["modules"], 7, "every module reported a position");
    assert!(v["position_reports"].as_u64().unwrap() >= 7);
    assert!(v["faults"].as_u64().unwrap() >= 2, "kill window + restart");
    let svg = std::fs::read_to_string(&out).unwrap();
    assert!(svg.starts_with("<svg") || svg.starts_with("<?xml"));
    for text in [
        "Joint angles",
        "Decisions per process",
        "Bus traffic",
        "m17",
        "kill",
    ] {
        assert!(svg.contains(text), "svg lacks '{text}'");
    }
    // Bad input: a folder that is not a run.
    let empty = run_dir("views-plot-empty");
    let (code, _, err) = view(&empty, &["plot"]);
    assert_eq!(code, Some(2), "{err}");
}

#[test]
fn top_snapshot_without_a_terminal_lists_every_process() {
    let dir = finished_run();
    let (code, out, err) = view(dir, &["top", "--json"]);
    assert_eq!(code, Some(0), "{err}");
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(v["live"], false);
    let rows = v["processes"].as_array().unwrap();
    assert_eq!(rows.len(), 9);
    let m17 = rows.iter().find(|r| r["name"] == "module-0x17").unwrap();
    assert_eq!(m17["restarts"], 1);
    assert_eq!(m17["state"], "exited");
    assert_eq!(v["buses"][0]["bus"], "can0");
    assert!(v["buses"][0]["frames"].as_u64().unwrap() > 0);
}

/// Collects a child's stdout lines in the background.
fn collect_lines(child: &mut std::process::Child) -> Arc<Mutex<Vec<String>>> {
    let lines = Arc::new(Mutex::new(Vec::new()));
    let out = child.stdout.take().unwrap();
    let sink = lines.clone();
    std::thread::spawn(move || {
        for l in BufReader::new(out).lines().map_while(Result::ok) {
            sink.lock().unwrap().push(l);
        }
    });
    lines
}

#[test]
fn live_run_logs_follow_dump_follow_and_replay() {
    let dir = run_dir("views-live");
    let launcher = Swarm::formed(EXE, &dir, "caterpillar7", "--duration 14", &CATERPILLAR_IDS);
    let d = dir.to_str().unwrap();
    let mut follow = Command::new(EXE)
        .args(["logs", "-f", "--run-dir", d])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut dump = Command::new(EXE)
        .args(["dump", "-f", "--run-dir", d, "--bus", "can0"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let logged = collect_lines(&mut follow);
    let dumped = collect_lines(&mut dump);
    assert!(
        wait_for(Duration::from_secs(30), || {
            logged
                .lock()
                .unwrap()
                .iter()
                .any(|l| l.contains("peer joined"))
        }),
        "logs -f shows the run"
    );
    assert!(
        wait_for(Duration::from_secs(30), || {
            dumped.lock().unwrap().iter().any(|l| l.contains("#05"))
        }),
        "dump -f shows heartbeats"
    );
    // Replay five unknown frames onto the live bus.
    let file = dir.join("replay.log");
    let lines: Vec<String> = (0..5)
        // Heartbeat class (every module's acceptance filter takes it) with a payload no
        // heartbeat has: unknown to the catalog.
        .map(|i| format!("(1000.{:06}) can0 755#DEADBE{i:02X}", i * 10_000))
        .collect();
    std::fs::write(&file, lines.join("\n") + "\n").unwrap();
    let (code, _, err) = view(&dir, &["replay", file.to_str().unwrap(), "--speed", "4"]);
    assert_eq!(code, Some(0), "replay: {err}");
    assert!(
        wait_for(Duration::from_secs(30), || {
            dumped
                .lock()
                .unwrap()
                .iter()
                .filter(|l| l.contains(" can0 755#DEADBE"))
                .count()
                == 5
        }),
        "dump -f saw the five replayed frames"
    );
    // The modules received them too (unknown to the catalog, counted).
    assert!(wait_for(Duration::from_secs(10), || {
        stats(&dir, ProcessName::module(0x12))
            .and_then(|s| s["unknown_messages"].as_u64())
            .is_some_and(|n| n >= 5)
    }));
    // Bad replay input names the file and line.
    let bad = dir.join("bad.log");
    std::fs::write(&bad, "(1.000000) can0 123#00\nnot a line\n").unwrap();
    let (code, _, err) = view(&dir, &["replay", bad.to_str().unwrap()]);
    assert_eq!(code, Some(2));
    assert!(err.contains("bad.log:2"), "{err}");

    launcher.summary(Duration::from_secs(60));
    // Both followers end on their own when the run ends.
    assert!(
        wait_for(Duration::from_secs(20), || follow
            .try_wait()
            .unwrap()
            .is_some()),
        "logs -f exits after the run"
    );
    assert!(
        wait_for(Duration::from_secs(20), || dump
            .try_wait()
            .unwrap()
            .is_some()),
        "dump -f exits after the run"
    );
    // What dump -f printed is the recording, line for line, from where it attached.
    let recording: Vec<String> = std::fs::read_to_string(dir.join("bus/can0.log"))
        .unwrap()
        .lines()
        .map(str::to_string)
        .collect();
    let dumped = dumped.lock().unwrap().clone();
    let first = recording
        .iter()
        .position(|l| *l == dumped[0])
        .expect("first dumped line is in the recording");
    assert_eq!(
        &recording[first..first + dumped.len()],
        &dumped[..],
        "live dump and recording agree"
    );
    assert!(
        recording.len() - first - dumped.len() <= 8,
        "dump -f kept up to the end"
    );
    assert!(
        logged
            .lock()
            .unwrap()
            .iter()
            .any(|l| l.contains("module down")),
        "logs -f printed the end of the run"
    );
}

/// A tmux server of this test's own, on a socket inside the run folder; dropping it (also
/// while a failing test unwinds) kills the server, so no server or socket outlives the test.
struct Tmux(PathBuf);

impl Tmux {
    fn new(dir: &Path) -> Self {
        Tmux(dir.join("tmux.sock"))
    }
}

impl std::ops::Deref for Tmux {
    type Target = Path;
    fn deref(&self) -> &Path {
        &self.0
    }
}

impl Drop for Tmux {
    fn drop(&mut self) {
        let _ = tmux(&self.0, &["kill-server"]);
        let _ = std::fs::remove_file(&self.0);
    }
}

fn tmux(socket: &Path, args: &[&str]) -> std::process::Output {
    Command::new("tmux")
        .arg("-S")
        .arg(socket)
        .args(args)
        .output()
        .expect("tmux")
}

fn pane(socket: &Path) -> String {
    String::from_utf8_lossy(&tmux(socket, &["capture-pane", "-p", "-t", "top"]).stdout).into_owned()
}

#[test]
fn top_in_a_real_terminal_pauses_resumes_kills_and_restarts_the_selected_process() {
    assert!(
        Command::new("tmux").arg("-V").output().is_ok(),
        "tmux is missing: apt-get install -y tmux (CI does this in .ci/run)"
    );
    let dir = run_dir("views-top");
    let launcher = Swarm::live_caterpillar(EXE, &dir);
    let socket = Tmux::new(&dir);
    let cmd = format!("{EXE} top --run-dir {} --refresh-ms 200", dir.display());
    let started = tmux(
        &socket,
        &[
            "new-session",
            "-d",
            "-s",
            "top",
            "-x",
            "220",
            "-y",
            "50",
            &cmd,
        ],
    );
    assert!(
        started.status.success(),
        "{}",
        String::from_utf8_lossy(&started.stderr)
    );
    let cleanup = |launcher: Swarm| {
        let _ = tmux(&socket, &["kill-server"]);
        // The launcher this test started (it may have ended already after a failure).
        let _ = signal::send(launcher.pid(), Signal::Interrupt);
        launcher.finish(Duration::from_secs(30))
    };
    let shown = wait_for(Duration::from_secs(30), || {
        let p = pane(&socket);
        p.contains("HB AGE")
            && p.contains("module-0x3e")
            && p.contains("can0:")
            && p.contains("LIVE")
    });
    if !shown {
        let p = pane(&socket);
        cleanup(launcher);
        panic!("top did not draw its table:\n{p}");
    }
    // Rows follow processes.json: wire-can0, world, module-0x12, module-0x17 ...
    let names = process_names(&dir);
    let idx = names
        .iter()
        .position(|n| *n == ProcessName::module(0x17))
        .unwrap();
    let pid = child_pids(&dir)[idx];
    for _ in 0..idx {
        tmux(&socket, &["send-keys", "-t", "top", "Down"]);
    }
    tmux(&socket, &["send-keys", "-t", "top", "p"]);
    let paused = wait_for(Duration::from_secs(10), || proc_state(pid) == Some('T'));
    let paused_shown = wait_for(Duration::from_secs(10), || {
        pane(&socket)
            .lines()
            .any(|l| l.contains("module-0x17") && l.contains("paused"))
    });
    tmux(&socket, &["send-keys", "-t", "top", "c"]);
    let resumed = wait_for(Duration::from_secs(10), || {
        proc_state(pid).is_some_and(|s| s != 'T')
    });
    tmux(&socket, &["send-keys", "-t", "top", "k"]);
    let killed = wait_for(Duration::from_secs(10), || !alive(pid));
    let killed_shown = wait_for(Duration::from_secs(10), || {
        pane(&socket)
            .lines()
            .any(|l| l.contains("module-0x17") && l.contains("exited"))
    });
    // `r` on the killed row: the launcher starts it again with the same identity.
    tmux(&socket, &["send-keys", "-t", "top", "r"]);
    let restarted = wait_for(Duration::from_secs(15), || {
        process_row(&dir, ProcessName::module(0x17)).is_some_and(|p| {
            p.restarts == 1
                && p.state == ProcessState::Running
                && p.pid.is_some_and(|n| n != pid && alive(n))
        })
    });
    // Back means the new life says so: until it writes its first stats, the file is the
    // killed life's (with the old full list), which the launcher rightly ignores.
    let new_pid = process_row(&dir, ProcessName::module(0x17)).and_then(|p| p.pid);
    let rejoined = wait_for(Duration::from_secs(30), || {
        stats(&dir, ProcessName::module(0x17))
            .is_some_and(|s| s["pid"].as_u64() == new_pid.map(u64::from))
    }) && wait_membership(&dir, &CATERPILLAR_IDS, Duration::from_secs(30));
    // top appends its own lines and the launcher its restart line, each in its own process:
    // wait (deadline) until all four are there rather than reading the file once.
    let expected = [
        "restart:module-0x17 (top)".to_string(),
        "\"kind\":\"pause\"".to_string(),
        "\"kind\":\"resume\"".to_string(),
        "\"kind\":\"kill\"".to_string(),
    ];
    let mut faults = String::new();
    wait_for(Duration::from_secs(10), || {
        faults = std::fs::read_to_string(dir.join("faults.jsonl")).unwrap_or_default();
        expected.iter().all(|e| faults.contains(e.as_str()))
    });
    tmux(&socket, &["send-keys", "-t", "top", "q"]);
    let quit = wait_for(Duration::from_secs(10), || {
        !tmux(&socket, &["has-session", "-t", "top"])
            .status
            .success()
    });
    let last_pane = pane(&socket);
    let (code, _, stderr) = cleanup(launcher);
    assert!(paused, "p sent SIGSTOP to module-0x17");
    assert!(paused_shown, "the row says paused");
    assert!(resumed, "c sent SIGCONT");
    assert!(killed, "k sent SIGKILL");
    assert!(killed_shown, "the row says exited");
    assert!(restarted, "r restarted module-0x17 through the launcher");
    assert!(
        rejoined,
        "the restarted 0x17 is back in every module's membership"
    );
    assert!(
        faults.contains("restart:module-0x17 (top)"),
        "the launcher recorded the restart: {faults}"
    );
    for kind in ["pause", "resume", "kill"] {
        assert!(
            faults.contains(&format!("\"kind\":\"{kind}\"")),
            "top recorded {kind} in faults.jsonl: {faults}"
        );
    }
    assert!(quit, "q quits top:\n{last_pane}");
    assert_eq!(code, Some(0), "{stderr}");
}
