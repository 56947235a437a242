//! Helpers for end-to-end tests that start real swarms: run folders, waiting for conditions
//! with a deadline (never fixed sleeps), reading a run's files, and cleaning `/dev/shm`.
//! Robot runs (issue 7): the vendored `.ckbot` files, the controller's recognition entries, the
//! modules' downloaded gait columns and the world's truth, read from the stats files.
//!
//! A run's files are read through the launcher's typed API ([`launch::rundir::RunDir`]) and
//! processes are named by [`ProcessName`]: a test never spells `module-0x12` or parses
//! `processes.json` itself. Stats come back as JSON (`s["decision"]`, `s["shape"]["plugged"]`)
//! because that file is what users and scripts read; the names are [`bus::stats`]'s.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

pub use bus::ProcessName;
pub use launch::rundir::{ProcessRow, ProcessState, ProcessesFile};
use launch::signal::{self, Signal};

/// A fresh run folder for one test (`ckbot-e2e-<test>-<random>/run` in the temp dir), with room
/// beside it ([`RunDir::scratch`]) for the scenario files a test writes: a launch refuses a run
/// folder that is not empty.
///
/// Dropping it, which happens on success and while a failing test unwinds, leaves nothing
/// behind: a launcher still running with this folder is killed (its children follow by
/// `PR_SET_PDEATHSIG`; stragglers are killed by their `CKBOT_PREFIX`), the run's iceoryx2 files
/// in `/dev/shm` and `/tmp/iceoryx2` go, and so does the folder.
pub struct RunDir {
    dir: tempfile::TempDir,
    run: PathBuf,
}

pub fn run_dir(test: &str) -> RunDir {
    let dir = tempfile::Builder::new()
        .prefix(&format!("ckbot-e2e-{test}-"))
        .tempdir()
        .expect("temp run dir");
    let run = dir.path().join("run");
    RunDir { dir, run }
}

impl RunDir {
    /// The run folder (the launcher creates it).
    pub fn path(&self) -> &Path {
        &self.run
    }

    /// A file beside the run folder, removed with it (scenario files a test writes).
    pub fn scratch(&self, name: &str) -> PathBuf {
        self.dir.path().join(name)
    }
}

impl std::ops::Deref for RunDir {
    type Target = Path;
    fn deref(&self) -> &Path {
        &self.run
    }
}

impl AsRef<Path> for RunDir {
    fn as_ref(&self) -> &Path {
        &self.run
    }
}

impl AsRef<std::ffi::OsStr> for RunDir {
    fn as_ref(&self) -> &std::ffi::OsStr {
        self.run.as_os_str()
    }
}

impl Drop for RunDir {
    fn drop(&mut self) {
        if std::thread::panicking() {
            // The folder goes with this value, and a CI machine with its run: what a failing
            // test saw is printed now, and kept whole where `CKBOT_KEEP_FAILED` says.
            post_mortem(self.path());
        }
        let mut prefixes: Vec<String> = processes(self.path())
            .map(|p| p.prefix)
            .into_iter()
            .collect();
        for pid in processes_with_arg(self.path()) {
            // A launcher that had not written processes.json yet may have children already:
            // they name its pid and carry the prefix in their environment.
            prefixes.extend(children_prefixes(pid));
            // A process this test started (its command line names this run folder); one that
            // ended meanwhile needs nothing.
            let _ = signal::send(pid, Signal::Kill);
        }
        prefixes.sort();
        prefixes.dedup();
        for prefix in &prefixes {
            let gone = wait_for(Duration::from_secs(5), || {
                launch::shm::processes_of(prefix).is_empty()
            });
            if !gone {
                for pid in launch::shm::processes_of(prefix) {
                    // A child of this test's launcher (it carries the run's prefix).
                    let _ = signal::send(pid, Signal::Kill);
                }
                wait_for(Duration::from_secs(5), || {
                    launch::shm::processes_of(prefix).is_empty()
                });
            }
            launch::shm::remove(prefix);
        }
        // The TempDir field removes the folder after this.
    }
}

/// Prints what a failing test's run looked like (to stderr, which libtest shows with the
/// failure): every process's row, every module's membership and decision, and the last
/// warnings of each log. With `CKBOT_KEEP_FAILED=<dir>` the run folder is copied there too.
fn post_mortem(dir: &Path) {
    let Some(run) = typed(dir) else {
        eprintln!("post-mortem: no run folder at {}", dir.display());
        return;
    };
    eprintln!("---- post-mortem of {} ----", dir.display());
    if let Ok(rows) = run.processes() {
        for name in rows.names() {
            let row = rows.row(name);
            let stats = run.stats(name).ok();
            eprintln!(
                "{name}: state {:?} pid {:?} restarts {:?} | stats pid {:?} sim {:?} live {:02x?} coordinator {:?} decision {:?} missed {:?} dropped {:?} frames tx {:?} rx {:?}",
                row.map(|r| r.observed_state()),
                row.and_then(|r| r.pid),
                row.map(|r| r.restarts),
                stats.as_ref().map(|s| s.pid),
                stats.as_ref().map(|s| s.sim_s),
                stats.as_ref().map(|s| s.live_nodes.clone()),
                stats.as_ref().and_then(|s| s.coordinator),
                stats.as_ref().and_then(|s| s.decision.clone()),
                stats.as_ref().map(|s| s.servo_ticks_missed),
                stats.as_ref().map(|s| s.rx_dropped),
                // A wire that relays nothing shows as frames in and none out (or none in).
                stats.as_ref().map(|s| s.frames_tx),
                stats.as_ref().map(|s| s.frames_rx),
            );
        }
    }
    for (stem, path) in run.log_files() {
        let Ok(text) = std::fs::read_to_string(&path) else {
            continue;
        };
        let warnings: Vec<&str> = text
            .lines()
            .filter(|l| l.contains("\"WARN\"") || l.contains("\"ERROR\""))
            .collect();
        for line in &warnings[warnings.len().saturating_sub(6)..] {
            eprintln!("{stem}: {line}");
        }
    }
    if let Some(keep) = std::env::var_os("CKBOT_KEEP_FAILED") {
        let to = Path::new(&keep).join(
            dir.parent()
                .and_then(|p| p.file_name())
                .unwrap_or(std::ffi::OsStr::new("run")),
        );
        let copied = std::fs::create_dir_all(&to).and_then(|_| {
            Command::new("cp")
                .arg("-a")
                .arg(dir)
                .arg(&to)
                .status()
                .map(|_| ())
        });
        eprintln!(
            "post-mortem: run folder copied to {} ({copied:?})",
            to.display()
        );
    }
    eprintln!("---- end of post-mortem ----");
}

/// Run folders kept in statics (shared by several tests of one binary): statics are never
/// dropped, so these are cleaned when the test binary exits.
static AT_EXIT: std::sync::Mutex<Vec<RunDir>> = std::sync::Mutex::new(Vec::new());

extern "C" fn clean_at_exit() {
    if let Ok(mut dirs) = AT_EXIT.lock() {
        dirs.clear();
    }
}

/// A run folder that lives until the test binary exits (passed or failed), then is cleaned as
/// a dropped [`RunDir`] is. For a finished run shared by the tests of one file.
pub fn run_dir_until_exit(test: &str) -> PathBuf {
    static REGISTERED: std::sync::Once = std::sync::Once::new();
    // SAFETY: registers a plain function; libtest's exit (on success and on failure) runs it.
    REGISTERED.call_once(|| unsafe {
        libc::atexit(clean_at_exit);
    });
    let dir = run_dir(test);
    let path = dir.path().to_path_buf();
    AT_EXIT.lock().unwrap_or_else(|e| e.into_inner()).push(dir);
    path
}

/// Live processes one of whose arguments is `dir` (the launchers and views of a run).
fn processes_with_arg(dir: &Path) -> Vec<u32> {
    let want = [
        dir.as_os_str().as_encoded_bytes().to_vec(),
        dir.canonicalize()
            .map(|d| d.as_os_str().as_encoded_bytes().to_vec())
            .unwrap_or_default(),
    ];
    let me = std::process::id();
    let Ok(proc_dir) = std::fs::read_dir("/proc") else {
        return Vec::new();
    };
    proc_dir
        .flatten()
        .filter_map(|e| e.file_name().to_str()?.parse::<u32>().ok())
        .filter(|&pid| pid != me && alive(pid))
        .filter(|pid| {
            std::fs::read(format!("/proc/{pid}/cmdline")).is_ok_and(|cmd| {
                cmd.split(|b| *b == 0)
                    .any(|arg| !arg.is_empty() && want.iter().any(|w| w == arg))
            })
        })
        .collect()
}

/// The `CKBOT_PREFIX` of the processes whose `CKBOT_PARENT_PID` is `parent`.
fn children_prefixes(parent: u32) -> Vec<String> {
    let parent_kv = format!("CKBOT_PARENT_PID={parent}");
    let Ok(proc_dir) = std::fs::read_dir("/proc") else {
        return Vec::new();
    };
    let mut found = Vec::new();
    for e in proc_dir.flatten() {
        let Ok(env) = std::fs::read(e.path().join("environ")) else {
            continue;
        };
        let vars: Vec<&[u8]> = env.split(|b| *b == 0).collect();
        if !vars.contains(&parent_kv.as_bytes()) {
            continue;
        }
        if let Some(p) = vars.iter().find_map(|kv| {
            kv.strip_prefix(b"CKBOT_PREFIX".as_slice())?
                .strip_prefix(b"=")
        }) {
            found.push(String::from_utf8_lossy(p).into_owned());
        }
    }
    found
}

/// Waits until `cond` holds or `timeout` passes; returns whether it held.
pub fn wait_for(timeout: Duration, mut cond: impl FnMut() -> bool) -> bool {
    let deadline = Instant::now() + timeout;
    loop {
        if cond() {
            return true;
        }
        if Instant::now() >= deadline {
            return false;
        }
        std::thread::sleep(Duration::from_millis(25));
    }
}

/// `ckbot <args>` run to its end with stdin closed: (exit code, stdout, stderr).
pub fn ckbot<S: AsRef<std::ffi::OsStr>>(exe: &str, args: &[S]) -> (Option<i32>, String, String) {
    let out = Command::new(exe)
        .args(args)
        .stdin(Stdio::null())
        .output()
        .expect("run ckbot");
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// `ckbot <args> --run-dir <dir>`: a verb on one run (`chaos`, `ps`, `broadcast`, `top`).
pub fn ckbot_on(exe: &str, dir: &Path, args: &[&str]) -> (Option<i32>, String, String) {
    let mut all: Vec<&std::ffi::OsStr> = args.iter().map(std::ffi::OsStr::new).collect();
    all.extend([std::ffi::OsStr::new("--run-dir"), dir.as_os_str()]);
    ckbot(exe, &all)
}

/// Starts `ckbot launch` in the background with the given extra arguments.
pub fn spawn_launch(exe: &str, scenario: &str, dir: &Path, extra: &[&str]) -> Child {
    Command::new(exe)
        .arg("launch")
        .arg(scenario)
        .arg("--run-dir")
        .arg(dir)
        .arg("--json")
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start ckbot launch")
}

/// A run folder through the launcher's typed API.
fn typed(dir: &Path) -> Option<launch::rundir::RunDir> {
    launch::rundir::RunDir::open(dir).ok()
}

/// `processes.json` of a run, once it exists (and parses).
pub fn processes(dir: &Path) -> Option<ProcessesFile> {
    typed(dir)?.processes().ok()
}

/// The launcher's row of one process, once `processes.json` exists.
pub fn process_row(dir: &Path, name: ProcessName) -> Option<ProcessRow> {
    processes(dir)?.row(name).cloned()
}

/// Pids of the run's children as the launcher last wrote them.
pub fn child_pids(dir: &Path) -> Vec<u32> {
    processes(dir)
        .map(|p| p.processes.iter().filter_map(|r| r.pid).collect())
        .unwrap_or_default()
}

/// Whether a pid is a live (non-zombie) process.
pub fn alive(pid: u32) -> bool {
    launch::rundir::pid_alive(pid)
}

/// Stats file of one process of a run, as the JSON users read (the common counters and the
/// role's own part side by side: `s["live_nodes"]`, `s["lie"]`, `s["shape"]`).
///
/// `None` also for a read that met a write under way (see `bus::stats::StatsWriter`): the
/// callers wait for a condition and read again.
pub fn stats(dir: &Path, name: ProcessName) -> Option<serde_json::Value> {
    let text = std::fs::read_to_string(typed(dir)?.stats_path(name)).ok()?;
    let v: serde_json::Value = serde_json::from_str(&text).ok()?;
    (v.get("write_seq") == v.get("write_seq_end")).then_some(v)
}

/// The process of module `id`: the run's only module with that node id (the runs these tests
/// make give each module an id of its own, on whatever segment), else segment 0's.
pub fn module_name(dir: &Path, id: u8) -> ProcessName {
    let names = typed(dir)
        .and_then(|run| run.processes().ok())
        .map(|rows| rows.names())
        .unwrap_or_default();
    module_among(&names, id)
}

/// [`module_name`] among the run's process names, already read.
fn module_among(names: &[ProcessName], id: u8) -> ProcessName {
    let addrs = names.iter().filter_map(|n| n.module_addr());
    let addr = scenarios::action::named_among(addrs, bus::ModuleAddr::from(id))
        .unwrap_or(bus::ModuleAddr::from(id));
    ProcessName::Module(addr)
}

/// Waits until every module of `expected` reports `expected` as its live list, each from its
/// current life: a restarted module's stats file is its killed life's until the new process
/// writes its own, and that old list proves nothing.
pub fn wait_membership(dir: &Path, expected: &[u8], timeout: Duration) -> bool {
    wait_for(timeout, || {
        let Some(run) = typed(dir) else {
            return false;
        };
        let Ok(rows) = run.processes() else {
            return false;
        };
        let names = rows.names();
        expected.iter().all(|id| {
            let name = module_among(&names, *id);
            let pid = rows.row(name).and_then(|r| r.pid);
            run.stats(name)
                .ok()
                .is_some_and(|s| Some(s.pid) == pid && s.live_nodes == expected)
        })
    })
}

/// Asserts that every module of `expected` reports `expected` as its live list within
/// `timeout`; `what` says what that membership means to the test.
pub fn expect_membership(dir: &Path, expected: &[u8], timeout: Duration, what: &str) {
    assert!(
        wait_membership(dir, expected, timeout),
        "{what}: not every one of {expected:02x?} saw exactly those within {timeout:?}"
    );
}

/// The stats of module `id`, which must exist by now.
pub fn module_stats(dir: &Path, id: u8) -> serde_json::Value {
    stats(dir, module_name(dir, id)).unwrap_or_else(|| panic!("no stats of module {id:#04x}"))
}

/// Whether the stats of every module of `ids` exist now and satisfy `cond`.
pub fn all_modules(dir: &Path, ids: &[u8], cond: impl Fn(&serde_json::Value) -> bool) -> bool {
    ids.iter()
        .all(|id| stats(dir, module_name(dir, *id)).is_some_and(|s| cond(&s)))
}

/// Waits until the stats of every module of `ids` satisfy `cond`; returns whether they did.
pub fn wait_modules(
    dir: &Path,
    ids: &[u8],
    timeout: Duration,
    cond: impl Fn(&serde_json::Value) -> bool,
) -> bool {
    wait_for(timeout, || all_modules(dir, ids, &cond))
}

/// Waits until every module of `ids` has `command` as its decision.
pub fn wait_decided(dir: &Path, ids: &[u8], command: &str, timeout: Duration) -> bool {
    wait_modules(dir, ids, timeout, |s| s["decision"] == command)
}

/// The path of a built-in scenario file (`scenarios/<name>.toml`).
pub fn builtin_scenario(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../scenarios/{name}.toml"))
}

/// A built-in scenario with a `[supervisor]` table appended, written beside the run folder;
/// returns its path for `ckbot launch`.
pub fn with_supervisor(dir: &RunDir, scenario: &str, table: &str) -> String {
    let base = std::fs::read_to_string(builtin_scenario(scenario)).expect("built-in scenario");
    let path = dir.scratch(&format!("{scenario}-supervised.toml"));
    std::fs::write(&path, format!("{base}\n[supervisor]\n{table}\n")).expect("write scenario");
    path.to_str().expect("a UTF-8 temp path").to_string()
}

/// A `ckbot launch --json` this test started on its own run folder, and the verbs a test asks
/// of the live run. It borrows the [`RunDir`], whose drop kills whatever it leaves running.
pub struct Swarm<'a> {
    exe: &'a str,
    dir: &'a Path,
    child: Child,
}

impl<'a> Swarm<'a> {
    /// Starts `ckbot launch <scenario>` with `flags` written as on a command line
    /// (`"--speed 4 --duration 14 --at 3:broadcast:walk"`; no flag holds a space).
    pub fn launch(exe: &'a str, dir: &'a Path, scenario: &str, flags: &str) -> Self {
        let flags: Vec<&str> = flags.split_whitespace().collect();
        let child = spawn_launch(exe, scenario, dir, &flags);
        Swarm { exe, dir, child }
    }

    /// [`Swarm::launch`], then waits until every module of `ids` sees exactly `ids` (a minute
    /// at the most: a swarm that does not form fails the test).
    pub fn formed(exe: &'a str, dir: &'a Path, scenario: &str, flags: &str, ids: &[u8]) -> Self {
        let swarm = Self::launch(exe, dir, scenario, flags);
        swarm.expect_membership(ids, Duration::from_secs(60), "the swarm formed");
        swarm
    }

    /// A caterpillar7 that runs until it is stopped (600 s sim), formed.
    pub fn live_caterpillar(exe: &'a str, dir: &'a Path) -> Self {
        Self::formed(exe, dir, "caterpillar7", "--duration 600", &CATERPILLAR_IDS)
    }

    /// The launcher's pid.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Sends `signal` to the launcher this test started.
    pub fn signal(&self, signal: Signal) {
        signal::send(self.pid(), signal).expect("a signal to the launcher we started");
    }

    /// Asserts the membership of `ids` as [`expect_membership`] does.
    pub fn expect_membership(&self, ids: &[u8], timeout: Duration, what: &str) {
        expect_membership(self.dir, ids, timeout, what);
    }

    /// Waits until every module of `ids` decided `command`.
    pub fn wait_decided(&self, ids: &[u8], command: &str, timeout: Duration) -> bool {
        wait_decided(self.dir, ids, command, timeout)
    }

    /// The stats of module `id`, which must exist by now.
    pub fn module(&self, id: u8) -> serde_json::Value {
        module_stats(self.dir, id)
    }

    /// `ckbot <args> --run-dir <this run>`.
    pub fn ckbot(&self, args: &[&str]) -> (Option<i32>, String, String) {
        ckbot_on(self.exe, self.dir, args)
    }

    /// `ckbot chaos <args>` on this run, which must accept it (exit 0).
    pub fn chaos_ok(&self, args: &[&str]) {
        let mut all = vec!["chaos"];
        all.extend_from_slice(args);
        let (code, out, err) = self.ckbot(&all);
        assert_eq!(code, Some(0), "chaos {args:?}: {out} {err}");
    }

    /// The row of process `name` in `ckbot ps --json`.
    pub fn ps_row(&self, name: &str) -> serde_json::Value {
        let (code, out, err) = self.ckbot(&["ps", "--json"]);
        assert_eq!(code, Some(0), "ps: {err}");
        let rows: serde_json::Value = serde_json::from_str(&out).expect("ps --json is JSON");
        rows.as_array()
            .and_then(|r| r.iter().find(|r| r["name"] == name).cloned())
            .unwrap_or_else(|| panic!("ps has no {name}: {rows}"))
    }

    /// Waits for the launcher to end by itself: (exit code, stdout, stderr).
    pub fn finish(self, timeout: Duration) -> (Option<i32>, String, String) {
        finish(self.child, timeout)
    }

    /// Waits for the run to end by itself, checks it exited 0, returns its summary.
    pub fn summary(self, timeout: Duration) -> serde_json::Value {
        summary_when_done(self.child, timeout)
    }

    /// Stops the run with SIGINT (as Ctrl-C would) and returns its summary.
    pub fn stop_and_summary(self) -> serde_json::Value {
        stop_launcher(self.child)
    }

    /// SIGKILLs the launcher and reaps it (its children follow by `PR_SET_PDEATHSIG`).
    pub fn sigkill(self) {
        self.signal(Signal::Kill);
        let _ = finish(self.child, Duration::from_secs(5));
    }
}

/// A summary's row of the first process of `role` (`wire`, `world`, `submodule`).
pub fn summary_process(s: &serde_json::Value, role: &str) -> serde_json::Value {
    s["processes"]
        .as_array()
        .and_then(|p| p.iter().find(|p| p["role"] == role).cloned())
        .unwrap_or_else(|| panic!("no {role} in the summary: {}", s["processes"]))
}

/// A summary's row of module `node`.
pub fn summary_module(s: &serde_json::Value, node: u8) -> serde_json::Value {
    s["modules"]
        .as_array()
        .and_then(|m| m.iter().find(|m| m["node_id"] == node).cloned())
        .unwrap_or_else(|| panic!("no module {node:#04x} in the summary: {}", s["modules"]))
}

/// A summary's first decision of `command`.
pub fn summary_decision(s: &serde_json::Value, command: &str) -> serde_json::Value {
    s["decisions"]
        .as_array()
        .and_then(|d| d.iter().find(|d| d["command"] == command).cloned())
        .unwrap_or_else(|| panic!("{command} not decided: {}", s["decisions"]))
}

/// A run's shared clock (its clock file).
pub fn sim_clock(dir: &Path) -> shell::SimClock {
    let text = std::fs::read_to_string(shell::clock_path(dir)).expect("clock.json");
    serde_json::from_str(&text).expect("clock")
}

/// Sim seconds of a live run now.
pub fn sim_now(dir: &Path) -> f64 {
    sim_clock(dir).now().as_secs_f64()
}

/// The string `key` of every object of a JSON list (`strings(&s["decisions"], "command")`);
/// every one must have it.
pub fn strings<'a>(list: &'a serde_json::Value, key: &str) -> Vec<&'a str> {
    list.as_array()
        .unwrap_or_else(|| panic!("not a list: {list}"))
        .iter()
        .map(|o| o[key].as_str().unwrap_or_else(|| panic!("no {key} in {o}")))
        .collect()
}

/// Whether every module of a summary was alive at the end.
pub fn all_alive_at_end(s: &serde_json::Value) -> bool {
    s["modules"]
        .as_array()
        .expect("modules in the summary")
        .iter()
        .all(|m| m["alive_at_end"] == true)
}

/// The actions of a summary's faults, in order (`3:kill:wire:0`, `restart:0x1c (chaos)`).
pub fn fault_actions(s: &serde_json::Value) -> Vec<String> {
    s["faults"]
        .as_array()
        .expect("faults in the summary")
        .iter()
        .map(|f| f["action"].as_str().expect("an action").to_string())
        .collect()
}

/// Whether the run of summary `s` left no shared memory behind (files of its prefix, which
/// every host's prefix of a run across hosts extends).
pub fn no_leftover_shm(s: &serde_json::Value) -> bool {
    shm_files(s["prefix"].as_str().unwrap()).is_empty()
}

/// Files of an iceoryx2 prefix in `/dev/shm` and under `/tmp/iceoryx2`.
pub fn shm_files(prefix: &str) -> Vec<PathBuf> {
    launch::shm::files_of(prefix)
}

/// Removes what a test's run left (used after tests that SIGKILL the launcher).
pub fn clean_shm(prefix: &str) {
    launch::shm::remove(prefix);
}

/// Waits for a child and returns (exit code, stdout, stderr).
pub fn finish(child: Child, timeout: Duration) -> (Option<i32>, String, String) {
    let pid = child.id();
    let waiter = std::thread::spawn(move || child.wait_with_output());
    let done = wait_for(timeout, || waiter.is_finished());
    if !done {
        // The launcher we started overran: it ends now.
        let _ = signal::send(pid, Signal::Kill);
    }
    let out = waiter.join().expect("join").expect("wait");
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Quadruped16 node ids in order.
pub const QUADRUPED_IDS: [u8; 16] = [
    0x12, 0x15, 0x23, 0x2A, 0x31, 0x34, 0x38, 0x41, 0x45, 0x47, 0x52, 0x56, 0x5B, 0x63, 0x66, 0x6C,
];
/// Caterpillar7 node ids in order.
pub const CATERPILLAR_IDS: [u8; 7] = [0x12, 0x17, 0x1C, 0x21, 0x2B, 0x30, 0x3E];

/// Waits for a launcher started with `--json` to end, checks it exited 0, returns its summary.
pub fn summary_when_done(child: Child, timeout: Duration) -> serde_json::Value {
    let (code, stdout, stderr) = finish(child, timeout);
    assert_eq!(code, Some(0), "launcher failed; stderr: {stderr}");
    serde_json::from_str(stdout.trim())
        .unwrap_or_else(|e| panic!("stdout is not one JSON object ({e}): {stdout}"))
}

/// Stops a running launcher with SIGINT (as Ctrl-C would) and returns its summary.
pub fn stop_launcher(child: Child) -> serde_json::Value {
    // The launcher this test started, stopped as Ctrl-C would.
    signal::send(child.id(), Signal::Interrupt).expect("SIGINT to the launcher");
    summary_when_done(child, Duration::from_secs(30))
}

/// A run's `summary.json`, as written.
pub fn summary_file(dir: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(dir.join("summary.json")).expect("summary.json");
    serde_json::from_str(&text).expect("summary.json is JSON")
}

/// The iceoryx2 prefix of a run, from its processes.json.
pub fn run_prefix(dir: &Path) -> String {
    processes(dir).expect("processes.json").prefix
}

/// The vendored `.ckbot` configurations (the recognition library, inside the repository).
pub fn ckbot_library() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../recognition/library")
}

/// `.ckbot` files that are test data, not library entries (the malformed `Loop6.ckbot`).
pub fn ckbot_testdata() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../recognition/tests/data")
}

/// The recognition entries (one per discovery) the submodule controller of a run reports.
pub fn recognition_entries(dir: &Path) -> Vec<serde_json::Value> {
    stats(dir, ProcessName::Submodule(0))
        .and_then(|s| s["recognition"].as_array().cloned())
        .unwrap_or_default()
}

/// The world's truth (`shape`: name, epoch, node_ids, plugged, matrix_by_node_id, links).
pub fn world_shape(dir: &Path) -> Option<serde_json::Value> {
    stats(dir, ProcessName::World).map(|s| s["shape"].clone())
}

/// Each module's downloaded gait (`gait` of its stats; null before a download).
pub fn module_gait(dir: &Path, node: u8) -> serde_json::Value {
    stats(dir, module_name(dir, node))
        .map(|s| s["gait"].clone())
        .unwrap_or(serde_json::Value::Null)
}

/// A JSON array of small numbers as bytes (node ids, matrix rows).
pub fn bytes_of(v: &serde_json::Value) -> Vec<u8> {
    // Strict: an element that is not a byte (a module address is text, "0x12") is a test
    // reading the wrong field, not something to skip.
    v.as_array()
        .map(|a| {
            a.iter()
                .map(|x| {
                    x.as_u64()
                        .and_then(|n| u8::try_from(n).ok())
                        .unwrap_or_else(|| panic!("{x} in {v} is not a byte"))
                })
                .collect()
        })
        .unwrap_or_default()
}

/// A JSON matrix as rows of bytes.
pub fn rows_of(v: &serde_json::Value) -> Vec<Vec<u8>> {
    v.as_array()
        .map(|a| a.iter().map(bytes_of).collect())
        .unwrap_or_default()
}
