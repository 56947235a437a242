//! A seeded set of bad inputs against the real `ckbot` binary: scenario files, `.ckbot` files,
//! flags, timeline actions, run folders and frames on the bus. Each must be refused with its
//! exit code (2 for bad input) and a message that names the file and line or the flag, in
//! words and hex ids: never a panic, never Rust debug output (`Node(153)`, `Some("0x12")`).
//! Also what a run must not leave behind: a second launch into a live folder, a SIGHUP, a
//! SIGKILLed launcher's shared memory (removed by the next launch or `ckbot clean`), and a
//! closed stdout.
//!
//! Each test prints "bad inputs: N tried, N handled, 0 panics" for the closing note.

use std::os::fd::AsRawFd;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use launch::signal::Signal;
use tests::*;

const EXE: &str = env!("CARGO_BIN_EXE_ckbot-e2e");

/// Every launch sweeps the shared memory of dead runs at its start: the tests that kill a
/// launcher and look at what it left take this, and so does every test that launches.
static SWEEPS: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn one_sweeper() -> std::sync::MutexGuard<'static, ()> {
    SWEEPS.lock().unwrap_or_else(|e| e.into_inner())
}

/// One bad input: the arguments, the exit code and words the message must hold.
struct Case {
    what: String,
    args: Vec<String>,
    code: i32,
    says: Vec<String>,
}

fn case(what: &str, args: &[&str], code: i32, says: &[&str]) -> Case {
    Case {
        what: what.into(),
        args: args.iter().map(|s| s.to_string()).collect(),
        code,
        says: says.iter().map(|s| s.to_string()).collect(),
    }
}

/// Words that only Rust's debug formatting or a panic would print.
const NOT_WORDS: [&str; 9] = [
    "panicked",
    "RUST_BACKTRACE",
    "Some(",
    "None)",
    "Node(",
    "Virtual(",
    "Error(",
    "Err(",
    "Ok(",
];

/// Runs every case; returns (tried, handled, panics) and the failures in words.
fn run_cases(cases: &[Case]) -> (usize, usize, usize, Vec<String>) {
    let mut failures = Vec::new();
    let mut handled = 0;
    let mut panics = 0;
    for c in cases {
        let (code, _out, err) = ckbot(EXE, &c.args);
        // Killed by a signal: no code, and never the one a case wants.
        let code = code.unwrap_or(-1);
        let mut wrong = Vec::new();
        if code == 101 || err.contains("panicked") {
            panics += 1;
            wrong.push("panicked".to_string());
        }
        if code != c.code {
            wrong.push(format!("exit {code}, wanted {}", c.code));
        }
        for s in &c.says {
            if !err.contains(s.as_str()) {
                wrong.push(format!("does not say '{s}'"));
            }
        }
        for w in NOT_WORDS {
            if err.contains(w) {
                wrong.push(format!("says '{w}'"));
            }
        }
        if wrong.is_empty() {
            handled += 1;
        } else {
            failures.push(format!(
                "{} ({}): {}\n    stderr: {}",
                c.what,
                c.args.join(" "),
                wrong.join("; "),
                err.trim()
            ));
        }
    }
    (cases.len(), handled, panics, failures)
}

fn assert_all_handled(cases: &[Case]) {
    let (tried, handled, panics, failures) = run_cases(cases);
    println!("bad inputs: {tried} tried, {handled} handled, {panics} panics");
    assert!(
        failures.is_empty(),
        "{} of {tried} bad inputs not handled:\n{}",
        failures.len(),
        failures.join("\n")
    );
}

/// A scenario file with one module (0x12) and `extra` appended (or the whole text).
fn scenario_file(dir: &Path, name: &str, body: &str) -> String {
    let text = if body.starts_with("name") {
        body.to_string()
    } else {
        format!("name = \"bad\"\nmodules = [\n  {{ id = 0x12 }},\n]\n{body}")
    };
    let p = dir.join(format!("{name}.toml"));
    std::fs::write(&p, text).expect("write scenario");
    p.display().to_string()
}

#[test]
fn bad_files_flags_timelines_and_run_folders_are_refused_with_exit_2_and_their_reason() {
    let tmp = run_dir("bad-input-files");
    let files = tmp.join("files");
    std::fs::create_dir_all(&files).unwrap();
    let f = |name: &str, body: &str| scenario_file(&files, name, body);
    let launch = |target: &str, extra: &[&str]| -> Vec<String> {
        let mut v = vec!["launch".to_string(), target.to_string()];
        v.extend(extra.iter().map(|s| s.to_string()));
        v
    };
    let mut cases = Vec::new();
    let mut scenario = |what: &str, body: &str, says: &[&str]| {
        let path = f(what, body);
        cases.push(Case {
            what: format!("scenario file: {what}"),
            args: launch(&path, &[]),
            code: 2,
            says: says.iter().map(|s| s.to_string()).collect(),
        });
    };
    // Scenario files: numbers that are not numbers, angles that cannot be, broken TOML.
    scenario(
        "pos-nan",
        "name = \"bad\"\nmodules = [\n  { id = 0x12, pos = [nan, 0.0] },\n]\n",
        &["pos-nan.toml:3:", "module 0x12: pos = NaN"],
    );
    scenario(
        "facing-inf",
        "name = \"bad\"\nmodules = [\n  { id = 0x12, facing_deg = inf },\n]\n",
        &["facing-inf.toml:3:", "facing_deg = inf"],
    );
    scenario(
        "occluded-inf",
        "name = \"bad\"\nmodules = [\n  { id = 0x12, occluded = [[10.0, -inf]] },\n]\n",
        &["occluded-inf.toml:3:", "occluded = -inf"],
    );
    scenario(
        "board-nan",
        "[[board]]\nname = \"north\"\nx = nan\ny = 3.0\n",
        &["board-nan.toml:5:", "x = NaN"],
    );
    scenario(
        "jammer-inf",
        "[jammer]\nx = 0.0\ny = inf\nrange = 2.0\ncommand = \"limp\"\n",
        &["jammer-inf.toml:5:", "[jammer]: y = inf"],
    );
    scenario(
        "pose-nan",
        "[pose]\nx = nan\n",
        &["pose-nan.toml:5:", "[pose]: x = NaN"],
    );
    scenario(
        "half-angle-negative",
        "[ir]\nhalf_angle_deg = -10.0\n",
        &["half-angle-negative.toml:5:", "half_angle_deg = -10"],
    );
    scenario(
        "ir-width-inf",
        "[ir]\ndead_on_width_deg = inf\n",
        &["ir-width-inf.toml:5:", "dead_on_width_deg = inf"],
    );
    scenario(
        "ir-rate-nan",
        "[ir]\nedge_miss = nan\n",
        &["ir-rate-nan.toml:5:", "edge_miss = NaN"],
    );
    scenario(
        "backoff-inf",
        "[supervisor]\nbackoff_s = inf\nbackoff_max_s = inf\n",
        &["backoff-inf.toml:5:", "backoff_s = inf"],
    );
    scenario(
        "speed-huge",
        "speed = 1e9\n",
        &["speed-huge.toml:5:", "limit of 100x"],
    );
    scenario(
        "duration-nan",
        "duration = nan\n",
        &["duration-nan.toml:5:", "duration must be a positive number"],
    );
    scenario(
        "at-inf",
        "[[at]]\nt = inf\naction = \"heal\"\n",
        &["at-inf.toml:5:", "timeline time inf"],
    );
    scenario(
        "noise-nan",
        "name = \"bad\"\nmodules = [\n  { id = 0x12, noise = nan },\n]\n",
        &["noise-nan.toml:3:", "noise NaN"],
    );
    scenario(
        "id-twice",
        "name = \"bad\"\nmodules = [\n  { id = 0x12 },\n  { id = 18 },\n]\n",
        &["id-twice.toml:4:", "module id 0x12 appears twice"],
    );
    scenario(
        "id-300",
        "name = \"bad\"\nmodules = [\n  { id = 300 },\n]\n",
        &["id-300.toml:3:", "one-byte"],
    );
    scenario(
        "link-unknown",
        "links = [\n  { a = [0x12, 7], b = [0x99, 1] },\n]\n",
        &["link-unknown.toml:6:", "0x99"],
    );
    scenario(
        "toml-broken",
        "[ir\nhalf_angle_deg = 3\n",
        &["toml-broken.toml:5:"],
    );
    scenario("no-modules", "name = \"bad\"\n", &["needs `modules`"]);
    scenario(
        "unknown-key",
        "colour = \"red\"\n",
        &["unknown-key.toml:5:", "colour"],
    );
    scenario(
        "at-unknown-action",
        "[[at]]\nt = 1\naction = \"explode:all\"\n",
        &["at-unknown-action.toml:5:", "unknown action"],
    );
    scenario(
        "robot-missing",
        "name = \"bad\"\n[robot]\nconfig = \"nope/Missing.ckbot\"\n",
        &["robot-missing.toml:2:", "no such file"],
    );
    // .ckbot files.
    let loop6 = ckbot_testdata().join("Loop6.ckbot").display().to_string();
    cases.push(case(
        ".ckbot: malformed test file",
        &["launch", "recognize", "--config", &loop6],
        2,
        &["Loop6.ckbot:"],
    ));
    let garbage = files.join("Garbage.ckbot");
    std::fs::write(&garbage, "ConfigName Garbage\nConnMatrix\n1 2 x\n").unwrap();
    let garbage = garbage.display().to_string();
    cases.push(case(
        ".ckbot: garbage matrix",
        &["launch", &garbage],
        2,
        &["Garbage.ckbot"],
    ));
    cases.push(case(
        ".ckbot: missing file",
        &["launch", "recognize", "--config", "/nonexistent/Tee.ckbot"],
        2,
        &["--config /nonexistent/Tee.ckbot"],
    ));
    let toml = f("plain", "");
    cases.push(case(
        ".ckbot: --config is not a .ckbot file",
        &["launch", "recognize", "--config", &toml],
        2,
        &["not a .ckbot file"],
    ));
    cases.push(case(
        "recognize without a file",
        &["recognize", "/nonexistent.ckbot"],
        2,
        &["/nonexistent.ckbot"],
    ));
    // Flags.
    let good = f("good", "");
    for (what, extra, says) in [
        (
            "--speed 1e9",
            &["--speed", "1e9"][..],
            &["--speed", "limit of 100x"][..],
        ),
        ("--speed 0", &["--speed", "0"], &["--speed 0", "positive"]),
        (
            "--speed nan",
            &["--speed", "NaN"],
            &["--speed NaN", "positive"],
        ),
        ("--speed -inf", &["--speed=-inf"], &["--speed -inf"]),
        ("--speed word", &["--speed", "fast"], &["--speed"]),
        ("--duration -1", &["--duration=-1"], &["--duration -1"]),
        (
            "--duration inf",
            &["--duration", "inf"],
            &["--duration inf"],
        ),
        (
            "--log-level bogus{{",
            &["--log-level", "bogus{{"],
            &["--log-level 'bogus{{'", "neither a level"],
        ),
        (
            "--log-level a=b",
            &["--log-level", "module_actor=loud"],
            &["'module_actor=loud'"],
        ),
        ("--seed word", &["--seed", "x"], &["--seed"]),
        (
            "--gait on a plain scenario",
            &["--gait", "2"],
            &["--gait applies to robot"],
        ),
        ("--can-timing", &["--can-timing", "fast"], &["--can-timing"]),
    ] {
        let mut args = launch(&good, extra);
        args.retain(|a| !a.is_empty());
        cases.push(Case {
            what: format!("flag {what}"),
            args,
            code: 2,
            says: says.iter().map(|s| s.to_string()).collect(),
        });
    }
    cases.push(case(
        "unknown scenario",
        &["launch", "nosuchscenario"],
        2,
        &["unknown scenario 'nosuchscenario'"],
    ));
    cases.push(case(
        "chain:0",
        &["launch", "chain:0"],
        2,
        &["chain:N[xS] needs N in 1..=256"],
    ));
    cases.push(case("chain:999", &["launch", "chain:999"], 2, &["chain:N"]));
    cases.push(case(
        "chain:256x3",
        &["launch", "chain:256x3"],
        2,
        &["chain:256x3", "N x S must be at most 512"],
    ));
    cases.push(case(
        "chain:4x0",
        &["launch", "chain:4x0"],
        2,
        &["number of segments"],
    ));
    cases.push(case("unknown verb", &["explode"], 2, &["explode"]));
    cases.push(case(
        "experiment --trials 0",
        &["experiment", "binomial", "--trials", "0"],
        2,
        &["--trials 0"],
    ));
    cases.push(case(
        "experiment --p 2",
        &["experiment", "binomial", "--p", "2"],
        2,
        &["--p 2"],
    ));
    cases.push(case(
        "experiment --mode",
        &["experiment", "binomial", "--mode", "loudest"],
        2,
        &["--mode"],
    ));
    cases.push(case(
        "experiment --plot into a missing folder",
        &[
            "experiment",
            "jammer",
            "--trials",
            "1",
            "--plot",
            "/nonexistent/x.svg",
        ],
        2,
        &["--plot /nonexistent/x.svg", "does not exist"],
    ));
    // Timeline actions on the command line (quadruped16's modules are 0x12 ... 0x6c).
    for (what, at, says) in [
        (
            "unknown action",
            "1:explode:all",
            &["--at 1:explode:all", "unknown action"][..],
        ),
        ("time word", "x:heal", &["--at x:heal", "not a time"]),
        ("time inf", "inf:heal", &["--at inf:heal", "not a time"]),
        ("time negative", "=-3:heal", &["--at -3:heal"]),
        ("no action", "5", &["--at 5", "T:ACTION"]),
        (
            "target not in scenario",
            "1:kill:0x99",
            &["target 0x99 is not in scenario"],
        ),
        (
            "virtual id out of range",
            "1:kill:v17",
            &["target v17 is not in scenario"],
        ),
        (
            "unknown target",
            "1:kill:everyone",
            &["unknown target 'everyone'"],
        ),
        ("servo angle", "1:servo:all:99999", &["servo angle '99999'"]),
        ("rate above 1", "1:corrupt:0x12:2", &["rate '2'"]),
        ("rate nan", "1:drop:0x12:nan", &["rate 'nan'"]),
        (
            "cut on a missing segment",
            "1:cut:7:0x12",
            &["segment 7 is not in scenario"],
        ),
        (
            "drop on a wire",
            "1:drop:wire:0:0.5",
            &["drop goes to modules"],
        ),
        (
            "unknown command",
            "1:broadcast:dance-harder",
            &["unknown command 'dance-harder'"],
        ),
        (
            "unknown configuration",
            "1:reconfigure:Nope",
            &["no configuration named 'Nope'"],
        ),
        (
            "submodule on a plain scenario",
            "1:kill:submodule:0",
            &["target submodule:0 is not in scenario"],
        ),
    ] {
        cases.push(Case {
            what: format!("timeline {what}"),
            // `--at=-3:heal`: a value that starts with '-' must be glued to its flag.
            args: match at.strip_prefix('=') {
                Some(v) => launch("quadruped16", &[&format!("--at={v}")]),
                None => launch("quadruped16", &["--at", at]),
            },
            code: 2,
            says: says.iter().map(|s| s.to_string()).collect(),
        });
    }
    // Run folders.
    let (full, full_s) = folder(&tmp, "full", &[("notes.txt", "mine")]);
    cases.push(case(
        "a non-empty run folder",
        &["launch", &good, "--run-dir", &full_s],
        2,
        &[
            &format!("--run-dir {full_s}"),
            "not empty",
            "notes.txt",
            "give a new --run-dir",
        ],
    ));
    cases.push(case(
        "--replace on a folder that holds no run",
        &["launch", &good, "--run-dir", &full_s, "--replace"],
        2,
        &[
            &format!("--run-dir {full_s}"),
            "--replace empties only a folder that holds a run",
            "notes.txt",
        ],
    ));
    // A folder whose lock another launch holds (this test holds it, as a launcher would).
    let (locked, locked_s) = folder(&tmp, "locked", &[]);
    let _held = hold_lock(&locked);
    for extra in [&[][..], &["--replace"]] {
        let mut args = vec!["launch", good.as_str(), "--run-dir", &locked_s];
        args.extend(extra);
        cases.push(case(
            &format!("a locked run folder {extra:?}"),
            &args,
            2,
            &[
                &format!("--run-dir {locked_s}"),
                "another launch is running in this folder",
            ],
        ));
    }
    let file_as_dir = full.join("notes.txt").join("run");
    cases.push(case(
        "a run folder inside a file",
        &[
            "launch",
            &good,
            "--run-dir",
            &file_as_dir.display().to_string(),
        ],
        2,
        &["cannot create it"],
    ));
    let (_, corrupt_s) = folder(&tmp, "corrupt", &[("processes.json", "{ not json")]);
    cases.push(case(
        "a corrupt processes.json",
        &["ps", "--run-dir", &corrupt_s],
        2,
        &[&format!("{corrupt_s}/processes.json")],
    ));
    for verb in ["ps", "logs", "plot", "trace", "dump"] {
        cases.push(case(
            &format!("{verb} on a missing run folder"),
            &[verb, "--run-dir", "/nonexistent/run"],
            2,
            &["/nonexistent/run"],
        ));
    }
    for verb in ["chaos", "broadcast"] {
        let args: Vec<&str> = match verb {
            "chaos" => vec!["chaos", "kill", "0x12", "--run-dir", &corrupt_s],
            _ => vec!["broadcast", "walk", "--run-dir", &corrupt_s],
        };
        cases.push(case(
            &format!("{verb} on a folder that is no live run"),
            &args,
            2,
            &[],
        ));
    }
    // Frames on the bus: a candump log with a bad line is refused before any run is touched.
    let frames = tmp.join("frames.log");
    std::fs::write(
        &frames,
        "(1.000000) can0 712#05\n(1.100000) can0 7ZZ#05\n(1.2) can0 123#001122334455667788\n",
    )
    .unwrap();
    let frames_s = frames.display().to_string();
    cases.push(case(
        "replay: a frame with a bad id",
        &["replay", &frames_s, "--run-dir", &corrupt_s],
        2,
        &[&format!("{frames_s}:2:")],
    ));
    for (what, file, line, says) in [
        (
            "nine data bytes",
            "nine.log",
            "(1.000000) can0 123#001122334455667788",
            &["nine.log:1:"][..],
        ),
        (
            "an interface that is no CAN bus",
            "iface.log",
            "(1.000000) eth0 123#00",
            &["iface.log:1:", "'eth0' is not canN"],
        ),
    ] {
        let path = tmp.join(file);
        std::fs::write(&path, format!("{line}\n")).unwrap();
        let path = path.display().to_string();
        let args = ["replay", &path, "--run-dir", &corrupt_s];
        cases.push(case(&format!("replay: {what}"), &args, 2, says));
    }
    for (what, extra, says) in [
        (
            "--speed 1e-300",
            &["--speed", "1e-300"][..],
            "--speed 1e-300",
        ),
        ("--speed -1", &["--speed=-1"], "--speed -1"),
        ("--bus xyz", &["--bus", "xyz"], "--bus xyz"),
    ] {
        let mut args = vec!["replay".to_string(), frames_s.clone()];
        args.extend(extra.iter().map(|s| s.to_string()));
        cases.push(Case {
            what: format!("replay {what}"),
            args,
            code: 2,
            says: vec![says.to_string()],
        });
    }
    cases.push(case(
        "replay: a missing file",
        &["replay", "/nonexistent/can0.log"],
        2,
        &["/nonexistent/can0.log"],
    ));
    assert_all_handled(&cases);
    // Somebody's own folder is refused before anything is written into it.
    assert_eq!(
        std::fs::read_dir(&full)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect::<Vec<_>>(),
        vec![std::ffi::OsString::from("notes.txt")],
        "a refused launch left its lock file in the user's folder"
    );
}

/// A folder `name` in `tmp` holding `files` (name, text); returns it and its path as text.
fn folder(tmp: &Path, name: &str, files: &[(&str, &str)]) -> (std::path::PathBuf, String) {
    let dir = tmp.join(name);
    std::fs::create_dir_all(&dir).unwrap();
    for (file, text) in files {
        std::fs::write(dir.join(file), text).unwrap();
    }
    let text = dir.display().to_string();
    (dir, text)
}

/// Holds an exclusive flock on `dir/launch.lock`, as a live launcher does.
struct HeldLock(#[allow(dead_code)] std::fs::File);

fn hold_lock(dir: &Path) -> HeldLock {
    let f = std::fs::File::create(dir.join("launch.lock")).expect("lock file");
    // SAFETY: flock on a descriptor we own.
    let r = unsafe { libc::flock(f.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) };
    assert_eq!(r, 0, "flock");
    HeldLock(f)
}

#[test]
fn a_live_run_refuses_a_second_launch_and_a_bus_it_lacks_and_a_sighup_stops_it_cleanly() {
    let _one = one_sweeper();
    let dir = run_dir("bad-input-live");
    let d = dir.display().to_string();
    let swarm = Swarm::live_caterpillar(EXE, &dir);
    let prefix = run_prefix(&dir);
    let can5 = dir.join("..").join(format!(
        "{}-can5.log",
        dir.file_name().unwrap().to_string_lossy()
    ));
    std::fs::write(&can5, "(1.000000) can5 712#05\n").unwrap();
    let can5_s = can5.display().to_string();
    let frames0 = dir.join("..").join(format!(
        "{}-can0.log",
        dir.file_name().unwrap().to_string_lossy()
    ));
    std::fs::write(&frames0, "(1.000000) can0 712#05\n").unwrap();
    let frames0_s = frames0.display().to_string();
    let started = std::time::Instant::now();
    let cases = vec![
        case(
            "a second launch into a live run's folder",
            &["launch", "caterpillar7", "--run-dir", &d, "--duration", "3"],
            2,
            &["another launch is running in this folder", "launcher pid"],
        ),
        case(
            "--replace on a live run's folder",
            &["launch", "caterpillar7", "--run-dir", &d, "--replace"],
            2,
            &["another launch is running in this folder"],
        ),
        case(
            "replay onto a bus the run lacks (from the file)",
            &["replay", &can5_s, "--run-dir", &d],
            2,
            &["can5.log:1:", "bus can5 is not in the run", "it has can0"],
        ),
        case(
            "replay --bus can5 onto a one-bus run",
            &["replay", &frames0_s, "--run-dir", &d, "--bus", "can5"],
            2,
            &["--bus can5", "no such bus", "it has can0"],
        ),
        case(
            "chaos on a node the run lacks",
            &["chaos", "kill", "0x99", "--run-dir", &d],
            2,
            &["0x99"],
        ),
        case(
            "logs -n zzz",
            &["logs", "--run-dir", &d, "-n", "zzz"],
            2,
            &["-n zzz", "no process of the run", "module-0x12"],
        ),
    ];
    let (tried, handled, panics, failures) = run_cases(&cases);
    // Refusals are immediate: no 9 s wait for a bus that never records.
    let took = started.elapsed();
    let _ = std::fs::remove_file(&can5);
    let _ = std::fs::remove_file(&frames0);
    assert!(
        failures.is_empty(),
        "live run: {} of {tried} not handled:\n{}",
        failures.len(),
        failures.join("\n")
    );
    assert!(took < Duration::from_secs(8), "the refusals took {took:?}");
    // SIGHUP (the terminal went away) stops the run as SIGTERM does.
    swarm.signal(Signal::Hangup);
    let s = swarm.summary(Duration::from_secs(30));
    assert_eq!(s["stopped_by"], "SIGHUP");
    assert_eq!(s["leftover_processes"].as_array().unwrap().len(), 0);
    assert!(shm_files(&prefix).is_empty(), "{:?}", shm_files(&prefix));
    assert_eq!(summary_file(&dir)["stopped_by"], "SIGHUP");
    // The finished run's folder.
    let missing = dir.join("no-such-folder").join("x");
    let missing_s = missing.display().to_string();
    let more = vec![
        case(
            "launch into a finished run's folder",
            &["launch", "caterpillar7", "--run-dir", &d],
            2,
            &["not empty", "clock.json", "--replace"],
        ),
        case(
            "plot --out into a missing folder",
            &[
                "plot",
                "--run-dir",
                &d,
                "--out",
                &format!("{missing_s}.svg"),
            ],
            2,
            &["--out", "does not exist"],
        ),
        case(
            "trace --out into a missing folder",
            &[
                "trace",
                "--run-dir",
                &d,
                "--out",
                &format!("{missing_s}.json"),
            ],
            2,
            &["--out", "does not exist"],
        ),
        case(
            "replay onto a finished run",
            &["replay", &frames0_s, "--run-dir", &d],
            2,
            &["is not live"],
        ),
    ];
    std::fs::write(&frames0, "(1.000000) can0 712#05\n").unwrap();
    let (tried2, handled2, panics2, failures2) = run_cases(&more);
    let _ = std::fs::remove_file(&frames0);
    assert!(failures2.is_empty(), "{}", failures2.join("\n"));
    assert!(!missing.parent().unwrap().exists(), "no folder was made");
    println!(
        "bad inputs: {} tried, {} handled, {} panics",
        tried + tried2,
        handled + handled2,
        panics + panics2
    );
    // --replace empties a finished run and runs anew: the old clock and logs are gone.
    let old_clock = std::fs::read_to_string(dir.join("clock.json")).unwrap();
    let flags = "--replace --duration 3 --speed 4";
    let s = Swarm::launch(EXE, &dir, "caterpillar7", flags).summary(Duration::from_secs(60));
    assert_eq!(s["stopped_by"], "duration");
    assert_ne!(
        std::fs::read_to_string(dir.join("clock.json")).unwrap(),
        old_clock,
        "the new run has its own clock"
    );
    assert_eq!(
        summary_file(&dir)["stopped_by"],
        "duration",
        "the old run's summary is gone"
    );
}

/// Starts caterpillar7 in `dir`, waits until it has shared memory, SIGKILLs the launcher and
/// waits for its children to follow; returns the run's prefix and the launcher's pid.
fn sigkilled_run(dir: &Path) -> (String, u32) {
    let swarm = Swarm::live_caterpillar(EXE, dir);
    let prefix = run_prefix(dir);
    let pids = child_pids(dir);
    let launcher = swarm.pid();
    swarm.sigkill();
    assert!(
        wait_for(Duration::from_secs(5), || pids.iter().all(|p| !alive(*p))),
        "the children follow their launcher"
    );
    assert!(
        shm_files(&prefix).len() > 10,
        "a SIGKILLed launcher leaves its run's shared memory"
    );
    (prefix, launcher)
}

#[test]
fn a_sigkilled_launchers_shared_memory_is_removed_by_ckbot_clean_and_a_live_run_is_left() {
    let _one = one_sweeper();
    let dead = run_dir("bad-input-sigkill");
    let (prefix, launcher) = sigkilled_run(&dead);
    let files = shm_files(&prefix).len();
    let (code, out, err) = ckbot(EXE, &["clean"]);
    assert_eq!(code, Some(0), "clean: {err}");
    assert!(
        out.contains(&format!(
            "removed {files} files of run {prefix} (its launcher, pid {launcher}, is gone)"
        )),
        "clean says what it removed: {out}"
    );
    assert!(shm_files(&prefix).is_empty(), "{:?}", shm_files(&prefix));
    // A live run in another folder: its launcher lives, so clean leaves its files.
    let live = run_dir("bad-input-live-neighbour");
    let neighbour = Swarm::live_caterpillar(EXE, &live);
    let live_prefix = run_prefix(&live);
    let (code, out, err) = ckbot(EXE, &["clean"]);
    assert_eq!(code, Some(0), "clean: {err}");
    assert!(
        out.contains(&format!(
            "of run {live_prefix}: its launcher, pid {}, is alive",
            neighbour.pid()
        )),
        "clean names the live run it left: {out}"
    );
    assert!(
        !out.contains(&prefix),
        "the dead run is gone already: {out}"
    );
    assert!(
        !shm_files(&live_prefix).is_empty(),
        "the live run kept its files"
    );
    let s = neighbour.stop_and_summary();
    assert_eq!(s["leftover_shm_files"].as_array().unwrap().len(), 0);
}

#[test]
fn a_sigkilled_run_is_swept_by_the_next_launch_which_says_so() {
    let _one = one_sweeper();
    let dead = run_dir("bad-input-sweep");
    let (prefix, launcher) = sigkilled_run(&dead);
    let next = run_dir("bad-input-next");
    let n = Swarm::launch(EXE, &next, "caterpillar7", "--duration 2 --speed 4");
    let (code, _out, err) = n.finish(Duration::from_secs(60));
    assert_eq!(code, Some(0), "{err}");
    assert!(shm_files(&prefix).is_empty(), "{:?}", shm_files(&prefix));
    assert!(
        err.contains(&format!(
            "files of run {prefix} (its launcher, pid {launcher}, is gone)"
        )),
        "the launch says what it swept: {err}"
    );
}

#[test]
fn a_closed_stdout_ends_every_verb_quietly() {
    let _one = one_sweeper();
    let dir = run_dir("bad-input-epipe");
    let d = dir.display().to_string();
    let mut tried = 0;
    let mut panics = 0;
    let mut run_closed = |args: &[&str]| -> (Option<i32>, String) {
        tried += 1;
        let mut fds = [0; 2];
        // SAFETY: pipe(2) fills the two descriptors.
        assert_eq!(unsafe { libc::pipe(fds.as_mut_ptr()) }, 0);
        // SAFETY: closing the read end we own: every write to the pipe now fails with EPIPE.
        unsafe { libc::close(fds[0]) };
        // SAFETY: the write end is ours; Stdio takes it over.
        let stdout = unsafe { <Stdio as std::os::fd::FromRawFd>::from_raw_fd(fds[1]) };
        let out = Command::new(EXE)
            .args(args)
            .stdin(Stdio::null())
            .stdout(stdout)
            .stderr(Stdio::piped())
            .output()
            .expect("run ckbot");
        let err = String::from_utf8_lossy(&out.stderr).into_owned();
        if err.contains("panicked") || out.status.code() == Some(101) {
            panics += 1;
        }
        (out.status.code(), err)
    };
    let (code, err) = run_closed(&[
        "launch",
        "caterpillar7",
        "--run-dir",
        &d,
        "--json",
        "--duration",
        "2",
        "--speed",
        "4",
    ]);
    assert_eq!(code, Some(0), "launch --json | (closed): {err}");
    assert!(!err.contains("panicked"), "{err}");
    assert!(
        dir.join("summary.json").exists(),
        "the summary file is written"
    );
    for args in [
        vec!["ps", "--run-dir", &d],
        vec!["ps", "--run-dir", &d, "--json"],
        vec!["logs", "--run-dir", &d],
        vec!["dump", "--run-dir", &d],
        vec!["trace", "--run-dir", &d, "--json"],
        vec!["--help"],
        vec!["experiment", "binomial", "--trials", "10", "--n", "3"],
    ] {
        let (code, err) = run_closed(&args);
        assert_eq!(code, Some(0), "{args:?}: {err}");
        assert!(err.trim().is_empty(), "{args:?} said: {err}");
    }
    println!(
        "bad inputs: {tried} tried, {} handled, {panics} panics",
        tried - panics
    );
    assert_eq!(panics, 0);
}
