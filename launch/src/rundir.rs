//! The run folder, typed: one API for everything a launch leaves in `runs/<stamp>-<scenario>/`.
//!
//! The launcher writes the folder and every other verb (`ps`, `top`, `logs`, `dump`, `trace`,
//! `plot`, `broadcast`, `chaos`) reads it, live or finished. Before this module each of them
//! opened `processes.json` on its own and picked keys out of untyped JSON, so a renamed field
//! or a corrupt file showed up as a silent `?` in one view and a panic in another. Here the
//! files have types, the launcher writes [`ProcessesFile`] with the same type the readers
//! parse, and every failure is a [`RunDirError`] that names the file and says what is wrong.
//!
//! Layout (see DESIGN.md "Run folder"):
//!
//! | path | type | written by |
//! |---|---|---|
//! | `processes.json` | [`ProcessesFile`] | the launcher, on every change of a child |
//! | `clock.json` | [`shell::SimClock`] | the launcher, at power-on |
//! | `stats/<name>.json` | [`bus::stats::ProcessStats`] | each process, every sim second |
//! | `logs/<name>.jsonl`, `logs/<name>.stderr` | [`bus::logfmt`] lines | each process |
//! | `bus/<canN>.log` | candump `-l` | each wire |
//! | `faults.jsonl` | [`FaultLine`] | the launcher, `ckbot chaos` |
//! | `broadcasts.jsonl` | [`crate::cmd_broadcast::BroadcastLine`] | `ckbot broadcast` |
//! | `requests/<id>.json` | [`crate::requests::Request`] | `ckbot top`, `ckbot chaos` |
//! | `summary.json` | [`Summary`] | the launcher, at the end |

use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use serde::{Deserialize, Deserializer, Serialize, Serializer};

use bus::frame::NodeId;
use bus::names::ProcessName;
use bus::stats::ProcessStats;
use shell::SimClock;

use crate::summary::Summary;
use crate::views::faults::FaultLine;

/// Where `ckbot launch` puts its runs by default, relative to the working directory.
pub const RUNS: &str = "runs";
const PROCESSES: &str = "processes.json";
const SUMMARY: &str = "summary.json";
const BROADCASTS: &str = "broadcasts.jsonl";

/// Why a run folder or one of its files could not be used. Every variant names the path.
#[derive(Debug, thiserror::Error)]
pub enum RunDirError {
    #[error("run folder {} does not exist", .0.display())]
    Missing(PathBuf),
    #[error("no --run-dir given and no run folder (one with a {PROCESSES}) under {}", .0.display())]
    NoRuns(PathBuf),
    #[error("{} does not exist (yet){}", .path.display(), .hint)]
    Absent { path: PathBuf, hint: &'static str },
    #[error("{}: {source}", .path.display())]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: not {what}: {why}", .path.display())]
    Corrupt {
        path: PathBuf,
        what: &'static str,
        why: String,
    },
}

impl RunDirError {
    /// The file is not there (as opposed to there and unreadable or corrupt).
    pub fn is_absent(&self) -> bool {
        matches!(self, RunDirError::Absent { .. } | RunDirError::Missing(_))
    }
}

/// How a child's last life ended, or that it has not ended.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum ExitStatus {
    /// Started and not reaped yet (it has no earlier life that ended).
    #[default]
    Running,
    /// It returned from `main` (or called `exit`) with this code.
    Exited(i32),
    /// A signal ended it (9 for SIGKILL).
    Signalled(i32),
}

impl ExitStatus {
    /// From the status word of `wait4`/`waitpid`.
    pub fn from_wait(status: libc::c_int) -> Self {
        if libc::WIFSIGNALED(status) {
            ExitStatus::Signalled(libc::WTERMSIG(status))
        } else {
            ExitStatus::Exited(libc::WEXITSTATUS(status))
        }
    }

    /// Ended by itself with code 0: the way every child ends when the launcher stops a run.
    pub fn is_clean(self) -> bool {
        self == ExitStatus::Exited(0)
    }
}

impl fmt::Display for ExitStatus {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ExitStatus::Running => f.write_str("running"),
            ExitStatus::Exited(code) => write!(f, "exit {code}"),
            ExitStatus::Signalled(sig) => write!(f, "signal {sig}"),
        }
    }
}

impl FromStr for ExitStatus {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let number = |n: &str| {
            n.trim()
                .parse::<i32>()
                .map_err(|_| format!("'{s}' is not an exit status (exit N, signal N, running)"))
        };
        match s.split_once(' ') {
            // Folders of runs before the status had a type wrote "" for "not ended yet".
            None if s == "running" || s.is_empty() => Ok(ExitStatus::Running),
            Some(("exit", n)) => number(n).map(ExitStatus::Exited),
            Some(("signal", n)) => number(n).map(ExitStatus::Signalled),
            _ => Err(format!(
                "'{s}' is not an exit status (exit N, signal N, running)"
            )),
        }
    }
}

impl Serialize for ExitStatus {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

impl<'de> Deserialize<'de> for ExitStatus {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let text = String::deserialize(d)?;
        text.parse().map_err(serde::de::Error::custom)
    }
}

/// What a child is doing, as the launcher last saw it (or as `/proc` says now).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ProcessState {
    Running,
    /// SIGSTOPped (by the timeline, `ckbot chaos pause` or `ckbot top`).
    Paused,
    /// Dead, and the supervisor starts it again when its backoff has passed.
    Backoff,
    Exited,
}

impl fmt::Display for ProcessState {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            ProcessState::Running => "running",
            ProcessState::Paused => "paused",
            ProcessState::Backoff => "backoff",
            ProcessState::Exited => "exited",
        })
    }
}

/// The role of a process, the word `ckbot <role> <spec>` starts it with.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    Wire,
    World,
    Module,
    Submodule,
    Camera,
    /// A host's bridge (`--hosts`, built with `--features hosts`).
    Bridge,
}

impl Role {
    /// The role a process of this name has.
    pub fn of(name: ProcessName) -> Role {
        match name {
            ProcessName::Wire(_) => Role::Wire,
            ProcessName::World => Role::World,
            ProcessName::Module(_) => Role::Module,
            ProcessName::Submodule(_) => Role::Submodule,
            ProcessName::Camera(_) => Role::Camera,
            ProcessName::Bridge(_) => Role::Bridge,
        }
    }
}

impl fmt::Display for Role {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        // The same words as `ProcessName::role`, which logs and stats carry.
        f.write_str(match self {
            Role::Wire => "wire",
            Role::World => "world",
            Role::Module => "module",
            Role::Submodule => "submodule",
            Role::Camera => "camera",
            Role::Bridge => "bridge",
        })
    }
}

fn is_zero(h: &u8) -> bool {
    *h == 0
}

/// One child of the launcher in `processes.json`.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ProcessRow {
    pub name: ProcessName,
    pub role: Role,
    /// Its pid while the launcher thinks it runs.
    pub pid: Option<u32>,
    pub node_id: Option<NodeId>,
    /// Times it was started again (by the supervisor or on request).
    pub restarts: u32,
    /// The host it runs on in a run across hosts (`--hosts`); 0 on one machine.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub host: u8,
    /// Its host is a machine of its own (`ckbot host --connect`): `pid` is of that machine,
    /// and its state is the launcher's word (this machine's `/proc` does not know it).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub remote: bool,
    pub state: ProcessState,
    /// How its last life ended.
    pub last_exit: ExitStatus,
}

impl ProcessRow {
    /// The state now: the launcher's word checked against the process table, since a
    /// finished run's file says "running" for children that died with the launcher, and a
    /// process paused behind the launcher's back (`ckbot top`'s `p`) is only seen in `/proc`.
    pub fn observed_state(&self) -> ProcessState {
        if self.remote {
            return self.state;
        }
        match (self.pid.and_then(proc_state), self.state) {
            (Some('Z' | 'X') | None, ProcessState::Backoff) => ProcessState::Backoff,
            (Some('Z' | 'X') | None, _) => ProcessState::Exited,
            (Some('T' | 't'), _) | (Some(_), ProcessState::Paused) => ProcessState::Paused,
            (Some(_), _) => ProcessState::Running,
        }
    }
}

/// `processes.json`: the launcher's table of its children, rewritten on every change.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ProcessesFile {
    /// The launcher itself: while it lives, the run is live.
    pub launcher_pid: u32,
    /// The iceoryx2 prefix of the run's services (tools attach with it).
    pub prefix: String,
    pub processes: Vec<ProcessRow>,
    /// The host agents of a run across hosts (`ckbot host`, hosts 1 and up).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub agents: Vec<AgentRow>,
}

/// One host agent in `processes.json`.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct AgentRow {
    pub host: u8,
    /// Its pid on its machine.
    pub pid: u32,
    pub alive: bool,
    /// Where a connected agent (`ckbot host --connect`) connected from; `None` for an emulated
    /// host's agent, a child of the launcher: then every pid of its host is of this machine.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub peer: Option<String>,
}

impl ProcessesFile {
    /// Writes `<dir>/processes.json` atomically (temp file + rename): a reader never sees half.
    pub fn write_to(&self, dir: &Path) -> std::io::Result<()> {
        let tmp = dir.join(format!("{PROCESSES}.tmp"));
        std::fs::write(
            &tmp,
            serde_json::to_vec_pretty(self).map_err(std::io::Error::other)?,
        )?;
        std::fs::rename(tmp, dir.join(PROCESSES))
    }

    pub fn row(&self, name: ProcessName) -> Option<&ProcessRow> {
        self.processes.iter().find(|r| r.name == name)
    }

    /// The names, in the launcher's order (wires, world, modules, controllers).
    pub fn names(&self) -> Vec<ProcessName> {
        self.processes.iter().map(|r| r.name).collect()
    }

    /// What serde cannot check: a row's role and node id agree with its name.
    fn check(&self) -> Result<(), String> {
        for r in &self.processes {
            if r.role != Role::of(r.name) {
                return Err(format!("{} has role {}", r.name, r.role));
            }
            if r.node_id != r.name.module_addr().map(|a| a.node) {
                return Err(format!(
                    "{} has node_id {}",
                    r.name,
                    r.node_id.map_or("null".into(), |n| format!("{n:#04x}"))
                ));
            }
        }
        Ok(())
    }
}

/// One run folder that exists. Cheap to clone; every read goes to the disk, so a live run's
/// files are always seen as they are now.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RunDir {
    path: PathBuf,
}

impl RunDir {
    /// A folder that exists (its files are checked when read: a run that is starting has
    /// no `processes.json` for a moment).
    pub fn open(path: impl Into<PathBuf>) -> Result<RunDir, RunDirError> {
        let path = path.into();
        if path.is_dir() {
            Ok(RunDir { path })
        } else {
            Err(RunDirError::Missing(path))
        }
    }

    /// The newest run under `root` that has a `processes.json` (names start with a UTC
    /// timestamp, so they sort by time).
    pub fn newest_under(root: &Path) -> Result<RunDir, RunDirError> {
        let mut runs: Vec<PathBuf> = std::fs::read_dir(root)
            .map_err(|_| RunDirError::NoRuns(root.to_path_buf()))?
            .flatten()
            .map(|e| e.path())
            .filter(|p| p.join(PROCESSES).exists())
            .collect();
        runs.sort();
        runs.pop()
            .map(|path| RunDir { path })
            .ok_or_else(|| RunDirError::NoRuns(root.to_path_buf()))
    }

    /// `--run-dir DIR` if given, else the newest run under `runs/`.
    pub fn given_or_newest(arg: Option<&Path>) -> Result<RunDir, RunDirError> {
        match arg {
            Some(p) => RunDir::open(p),
            None => RunDir::newest_under(Path::new(RUNS)),
        }
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn processes_path(&self) -> PathBuf {
        self.path.join(PROCESSES)
    }

    /// `processes.json`, parsed and checked.
    pub fn processes(&self) -> Result<ProcessesFile, RunDirError> {
        let path = self.processes_path();
        let file: ProcessesFile = read_json(
            &path,
            "the launcher's process table",
            " (not a run folder, or the launcher has not started its children)",
        )?;
        file.check().map_err(|why| RunDirError::Corrupt {
            path,
            what: "the launcher's process table",
            why,
        })?;
        Ok(file)
    }

    /// Whether the run's launcher still lives (a live run: its children run too, since they
    /// die with it).
    pub fn is_live(&self) -> bool {
        self.processes()
            .is_ok_and(|p| proc_state(p.launcher_pid).is_some_and(|s| !matches!(s, 'Z' | 'X')))
    }

    pub fn stats_path(&self, name: ProcessName) -> PathBuf {
        self.path.join("stats").join(format!("{name}.json"))
    }

    /// The counters process `name` last wrote.
    pub fn stats(&self, name: ProcessName) -> Result<ProcessStats, RunDirError> {
        read_json(
            &self.stats_path(name),
            "a process's stats",
            " (the process has not written its stats)",
        )
    }

    /// The run's shared clock, written when the launcher powered the swarm on.
    pub fn clock(&self) -> Result<SimClock, RunDirError> {
        read_json(
            &shell::clock_path(&self.path),
            "the run's clock",
            ": the run never powered on",
        )
    }

    /// `summary.json`, written when the run ended.
    pub fn summary(&self) -> Result<Summary, RunDirError> {
        read_json(
            &self.path.join(SUMMARY),
            "a run summary",
            ": the run has not ended",
        )
    }

    /// Every fault and command of the run in sim-time order (see [`crate::views::faults`]).
    pub fn faults(&self) -> Vec<FaultLine> {
        crate::views::faults::read(&self.path)
    }

    /// Where tools leave requests for the live launcher ([`crate::requests`]).
    pub fn requests_dir(&self) -> PathBuf {
        crate::requests::dir(&self.path)
    }

    pub fn broadcasts_path(&self) -> PathBuf {
        self.path.join(BROADCASTS)
    }

    /// `logs/<name>.jsonl`.
    pub fn log_path(&self, name: ProcessName) -> PathBuf {
        self.path.join("logs").join(format!("{name}.jsonl"))
    }

    /// `logs/<name>.stderr`: what a child printed before its log was set up (a panic, a bad
    /// spec).
    pub fn stderr_path(&self, name: ProcessName) -> PathBuf {
        self.path.join("logs").join(format!("{name}.stderr"))
    }

    /// Every `logs/*.jsonl` with the file stem (the process name, or `launcher`), sorted.
    pub fn log_files(&self) -> Vec<(String, PathBuf)> {
        files_with(&self.path.join("logs"), "jsonl")
    }

    /// The candump recording of a bus (`bus/can0.log`).
    pub fn bus_log_path(&self, bus: &str) -> PathBuf {
        self.path.join("bus").join(format!("{bus}.log"))
    }

    /// The recorded buses (`bus/<canN>.log`), sorted by name.
    pub fn bus_logs(&self) -> Vec<(String, PathBuf)> {
        files_with(&self.path.join("bus"), "log")
    }
}

/// Reads and parses one JSON file of the run, naming it in every error.
fn read_json<T: for<'de> Deserialize<'de>>(
    path: &Path,
    what: &'static str,
    hint: &'static str,
) -> Result<T, RunDirError> {
    let bytes = std::fs::read(path).map_err(|source| {
        if source.kind() == std::io::ErrorKind::NotFound {
            RunDirError::Absent {
                path: path.to_path_buf(),
                hint,
            }
        } else {
            RunDirError::Read {
                path: path.to_path_buf(),
                source,
            }
        }
    })?;
    serde_json::from_slice(&bytes).map_err(|e| RunDirError::Corrupt {
        path: path.to_path_buf(),
        what,
        why: e.to_string(),
    })
}

fn files_with(dir: &Path, ext: &str) -> Vec<(String, PathBuf)> {
    let mut out: Vec<(String, PathBuf)> = std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == ext))
        .filter_map(|p| Some((p.file_stem()?.to_string_lossy().into_owned(), p)))
        .collect();
    out.sort();
    out
}

/// The state letter of a process in `/proc/<pid>/stat` (R, S, D, T, Z ...), `None` if there is
/// no such process.
pub fn proc_state(pid: u32) -> Option<char> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    state_of_stat(&stat)
}

/// The state letter of a `/proc/<pid>/stat` line: the first field after the command name,
/// which is in parentheses and may itself hold spaces and parentheses.
pub fn state_of_stat(stat: &str) -> Option<char> {
    stat.rsplit(')')
        .next()?
        .split_whitespace()
        .next()?
        .chars()
        .next()
}

/// Whether a pid is a live (non-zombie) process.
pub fn pid_alive(pid: u32) -> bool {
    proc_state(pid).is_some_and(|s| !matches!(s, 'Z' | 'X'))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn table(launcher_pid: u32) -> ProcessesFile {
        ProcessesFile {
            launcher_pid,
            prefix: "ckbot_test_".into(),
            agents: Vec::new(),
            processes: vec![
                ProcessRow {
                    name: ProcessName::Wire(0),
                    role: Role::Wire,
                    pid: Some(std::process::id()),
                    node_id: None,
                    restarts: 0,
                    host: 0,
                    remote: false,
                    state: ProcessState::Running,
                    last_exit: ExitStatus::Running,
                },
                ProcessRow {
                    name: ProcessName::module(0x12),
                    role: Role::Module,
                    pid: None,
                    node_id: Some(0x12),
                    restarts: 2,
                    host: 0,
                    remote: false,
                    state: ProcessState::Backoff,
                    last_exit: ExitStatus::Signalled(9),
                },
            ],
        }
    }

    #[test]
    fn a_written_run_folder_reads_back_typed() {
        let tmp = tempfile::tempdir().unwrap();
        let run = RunDir::open(tmp.path()).unwrap();
        // This test process plays the launcher: the run is live while it runs.
        let file = table(std::process::id());
        file.write_to(run.path()).unwrap();
        assert_eq!(run.processes().unwrap(), file);
        assert!(run.is_live());
        let m12 = run.processes().unwrap();
        let m12 = m12.row(ProcessName::module(0x12)).unwrap();
        assert_eq!(m12.observed_state(), ProcessState::Backoff);
        assert_eq!(m12.last_exit.to_string(), "signal 9");
        // The wire row's pid is this process: running.
        assert_eq!(
            run.processes().unwrap().processes[0].observed_state(),
            ProcessState::Running
        );

        let text = std::fs::read_to_string(run.processes_path()).unwrap();
        let v: serde_json::Value = serde_json::from_str(&text).unwrap();
        assert_eq!(v["processes"][1]["name"], "module-0x12", "names as text");
        assert_eq!(v["processes"][1]["state"], "backoff");
        assert_eq!(v["processes"][1]["last_exit"], "signal 9");

        std::fs::create_dir_all(run.path().join("stats")).unwrap();
        let stats = ProcessStats {
            role: Some(bus::stats::RoleStats::Module(Default::default())),
            name: "module-0x12".into(),
            node_id: Some(0x12),
            frames_tx: 7,
            ..Default::default()
        };
        stats
            .write_to(&run.stats_path(ProcessName::module(0x12)))
            .unwrap();
        assert_eq!(run.stats(ProcessName::module(0x12)).unwrap(), stats);
        assert!(run.stats(ProcessName::World).unwrap_err().is_absent());

        assert!(
            run.clock()
                .unwrap_err()
                .to_string()
                .contains("never powered on")
        );
        let clock = SimClock::starting_in(std::time::Duration::ZERO, 2.0);
        std::fs::write(
            shell::clock_path(run.path()),
            serde_json::to_vec(&clock).unwrap(),
        )
        .unwrap();
        assert_eq!(run.clock().unwrap(), clock);
    }

    #[test]
    fn a_finished_run_is_not_live_and_its_children_read_as_exited() {
        let tmp = tempfile::tempdir().unwrap();
        let run = RunDir::open(tmp.path()).unwrap();
        // A pid above the kernel's maximum (4194304) is never a process.
        let mut file = table(u32::MAX - 1);
        file.processes[0].pid = Some(u32::MAX - 1);
        file.write_to(run.path()).unwrap();
        assert!(!run.is_live());
        assert_eq!(
            run.processes().unwrap().processes[0].observed_state(),
            ProcessState::Exited
        );
    }

    #[test]
    fn a_corrupt_processes_json_is_named_with_what_is_wrong() {
        let tmp = tempfile::tempdir().unwrap();
        let run = RunDir::open(tmp.path()).unwrap();
        let path = run.processes_path();
        // A processes.json of one exited process.
        let one = |name: &str, role: &str, node_id: u8, last_exit: &str| {
            format!(
                r#"{{"launcher_pid":1,"prefix":"p","processes":[{{"name":"{name}","role":"{role}",
                "pid":null,"node_id":{node_id},"restarts":0,"state":"exited","last_exit":"{last_exit}"}}]}}"#
            )
        };
        let cases = [
            ("{\"launcher_pid\": 1, \"processes\": [".to_string(), "EOF"),
            (
                "{\"launcher_pid\": 1, \"processes\": []}".to_string(),
                "missing field `prefix`",
            ),
            (one("modul-0x12", "module", 18, "exit 0"), "modul-0x12"),
            (
                one("module-0x12", "module", 18, "died"),
                "'died' is not an exit status",
            ),
            (
                one("module-0x12", "wire", 18, "exit 0"),
                "module-0x12 has role wire",
            ),
            (
                one("module-0x12", "module", 19, "exit 0"),
                "module-0x12 has node_id 0x13",
            ),
        ];
        for (text, says) in cases {
            std::fs::write(&path, text).unwrap();
            let e = run.processes().unwrap_err();
            let msg = e.to_string();
            assert!(matches!(e, RunDirError::Corrupt { .. }), "{msg}");
            assert!(msg.contains(&path.display().to_string()), "{msg}");
            assert!(msg.contains(says), "{msg} should say {says}");
            assert!(!run.is_live(), "a corrupt table is not a live run");
        }
    }

    #[test]
    fn a_missing_folder_or_file_says_so() {
        let tmp = tempfile::tempdir().unwrap();
        let gone = tmp.path().join("no-such-run");
        let e = RunDir::open(&gone).unwrap_err();
        assert!(e.is_absent());
        assert!(e.to_string().contains("no-such-run"), "{e}");
        assert!(e.to_string().contains("does not exist"), "{e}");
        let run = RunDir::open(tmp.path()).unwrap();
        let e = run.processes().unwrap_err();
        assert!(e.is_absent(), "{e}");
        assert!(e.to_string().contains("processes.json"), "{e}");
        assert!(!run.is_live());
        assert!(matches!(
            RunDir::newest_under(&gone),
            Err(RunDirError::NoRuns(_))
        ));
    }

    #[test]
    fn the_newest_run_is_the_last_by_name_that_has_a_process_table() {
        let tmp = tempfile::tempdir().unwrap();
        for name in [
            "20250101T000000Z-a",
            "20250102T000000Z-b",
            "20250103T000000Z-c",
        ] {
            std::fs::create_dir(tmp.path().join(name)).unwrap();
        }
        assert!(matches!(
            RunDir::newest_under(tmp.path()),
            Err(RunDirError::NoRuns(_))
        ));
        for name in ["20250101T000000Z-a", "20250102T000000Z-b"] {
            table(1).write_to(&tmp.path().join(name)).unwrap();
        }
        // The newest folder has no table yet (its launcher is still starting): the one before.
        let newest = RunDir::newest_under(tmp.path()).unwrap();
        assert_eq!(newest.path(), tmp.path().join("20250102T000000Z-b"));
    }

    #[test]
    fn exit_statuses_round_trip_and_come_from_wait() {
        for s in [
            ExitStatus::Running,
            ExitStatus::Exited(0),
            ExitStatus::Exited(1),
            ExitStatus::Signalled(9),
        ] {
            assert_eq!(s.to_string().parse::<ExitStatus>(), Ok(s));
        }
        assert_eq!("".parse::<ExitStatus>(), Ok(ExitStatus::Running));
        assert!("exit".parse::<ExitStatus>().is_err());
        assert!("signal x".parse::<ExitStatus>().is_err());
        assert!(ExitStatus::Exited(0).is_clean());
        assert!(!ExitStatus::Exited(1).is_clean());
        assert!(!ExitStatus::Signalled(9).is_clean());
        assert!(!ExitStatus::Running.is_clean());
        // Real children: one exits 3, one is killed.
        let code = std::process::Command::new("sh")
            .args(["-c", "exit 3"])
            .status()
            .unwrap();
        use std::os::unix::process::ExitStatusExt;
        assert_eq!(
            ExitStatus::from_wait(code.into_raw()),
            ExitStatus::Exited(3)
        );
        let mut child = std::process::Command::new("sleep")
            .arg("30")
            .spawn()
            .unwrap();
        child.kill().unwrap();
        let killed = child.wait().unwrap();
        assert_eq!(
            ExitStatus::from_wait(killed.into_raw()),
            ExitStatus::Signalled(libc::SIGKILL)
        );
    }

    #[test]
    fn a_paused_process_is_seen_paused_in_proc() {
        let mut child = std::process::Command::new("sleep")
            .arg("30")
            .spawn()
            .unwrap();
        let pid = child.id();
        let row = ProcessRow {
            name: ProcessName::module(0x15),
            role: Role::Module,
            pid: Some(pid),
            node_id: Some(0x15),
            restarts: 0,
            host: 0,
            remote: false,
            state: ProcessState::Running,
            last_exit: ExitStatus::Running,
        };
        crate::signal::send(pid, crate::signal::Signal::Stop).unwrap();
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(5);
        while proc_state(pid) != Some('T') && std::time::Instant::now() < deadline {
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        assert_eq!(row.observed_state(), ProcessState::Paused);
        crate::signal::send(pid, crate::signal::Signal::Continue).unwrap();
        while proc_state(pid) == Some('T') && std::time::Instant::now() < deadline {
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        assert_eq!(row.observed_state(), ProcessState::Running);
        child.kill().unwrap();
        child.wait().unwrap();
        assert_eq!(row.observed_state(), ProcessState::Exited);
    }

    #[test]
    fn the_state_letter_survives_a_command_name_with_parentheses() {
        assert_eq!(state_of_stat("42 (ckbot (x) y) T 1 2 3"), Some('T'));
        assert_eq!(state_of_stat("42 (sleep) S 1"), Some('S'));
        assert_eq!(state_of_stat(""), None);
    }
}
