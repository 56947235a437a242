//! Views of a run, live or finished: `ckbot logs`, `dump`, `replay`, `trace`, `top`, `plot`.
//!
//! Every view reads the run folder (`--run-dir DIR`, default the newest under `runs/`):
//! `logs/*.jsonl` (the [`bus::logfmt`] lines of every process), `bus/<bus>.log` (candump `-l`
//! recordings of the wires), `stats/<name>.json`, `processes.json`, `clock.json`,
//! `faults.jsonl` / `summary.json`. Only `dump -f` and `replay` attach to the live bus.

pub mod dump;
pub mod faults;
pub mod logs;
pub mod plot;
pub mod shape;
pub mod top;
pub mod trace;

use std::path::{Path, PathBuf};

use shell::SimClock;

/// The run folder a view works on: the one given, else the newest under `runs/`.
pub fn run_dir(arg: &Option<PathBuf>, verb: &str) -> Result<PathBuf, String> {
    match arg.clone().or_else(crate::ps::newest_run) {
        Some(d) if d.is_dir() => Ok(d),
        Some(d) => Err(format!(
            "ckbot {verb}: run folder {} does not exist",
            d.display()
        )),
        None => Err(format!(
            "ckbot {verb}: no --run-dir given and no run under runs/"
        )),
    }
}

/// Prints a bad-input message and returns the contract's exit code 2.
pub fn bad_input(msg: impl std::fmt::Display) -> anyhow::Result<i32> {
    eprintln!("{msg}");
    Ok(crate::EXIT_BAD_INPUT as i32)
}

/// The run's clock (`clock.json`), once the launcher has powered the swarm on.
pub fn clock(dir: &Path) -> Option<SimClock> {
    let text = std::fs::read_to_string(shell::clock_path(dir)).ok()?;
    serde_json::from_str(&text).ok()
}

/// Sim seconds of an absolute candump timestamp (candump stamps are `epoch_unix_us + sim_us`).
pub fn sim_of_candump(clock: &SimClock, unix_us: u64) -> f64 {
    unix_us.saturating_sub(clock.epoch_unix_us) as f64 / 1e6
}

/// Wall-clock Unix microseconds of a sim time.
pub fn wall_of_sim(clock: &SimClock, sim_s: f64) -> f64 {
    clock.epoch_unix_us as f64 + sim_s * 1e6 / clock.speed
}

/// `processes.json` of a run.
pub fn processes(dir: &Path) -> Option<serde_json::Value> {
    let text = std::fs::read_to_string(dir.join("processes.json")).ok()?;
    serde_json::from_str(&text).ok()
}

/// Whether the run's launcher is still alive.
pub fn launcher_alive(dir: &Path) -> bool {
    processes(dir)
        .and_then(|p| p["launcher_pid"].as_u64())
        .is_some_and(|pid| pid_alive(pid as u32))
}

/// Whether a pid is a live (non-zombie) process.
pub fn pid_alive(pid: u32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Ok(stat) => !matches!(proc_state(&stat), Some('Z') | Some('X')),
        Err(_) => false,
    }
}

/// The state letter of a `/proc/<pid>/stat` line (R, S, T, Z ...).
pub fn proc_state(stat: &str) -> Option<char> {
    stat.rsplit(')')
        .next()?
        .split_whitespace()
        .next()?
        .chars()
        .next()
}

/// The short prefix of a process in merged views: `m12` (module 0x12), `w0` (wire can0),
/// `world`, or the name itself.
pub fn short_name(name: &str) -> String {
    if let Some(n) = bus::logfmt::node_of_name(name) {
        return format!("m{n:02x}");
    }
    if let Some(seg) = name.strip_prefix("wire-can") {
        return format!("w{seg}");
    }
    name.to_string()
}

/// Whether process `name` matches a `-n` selector: a node id (`0x12`, `18`, `m12`), a
/// process name (`wire-can0`, `world`), or a short name (`w0`).
pub fn matches_node(selector: &str, name: &str) -> bool {
    let sel = selector.trim();
    if sel.eq_ignore_ascii_case(name) || sel.eq_ignore_ascii_case(&short_name(name)) {
        return true;
    }
    let Some(node) = bus::logfmt::node_of_name(name) else {
        return false;
    };
    parse_node(sel) == Some(node)
}

/// A node id written as `0x12`, `18` or `m12`.
pub fn parse_node(s: &str) -> Option<u8> {
    if let Some(h) = s.strip_prefix("0x").or_else(|| s.strip_prefix("0X")) {
        return u8::from_str_radix(h, 16).ok();
    }
    if let Some(h) = s.strip_prefix('m') {
        return u8::from_str_radix(h, 16).ok();
    }
    s.parse().ok()
}

/// The recorded buses of a run (`bus/<name>.log`), sorted.
pub fn bus_logs(dir: &Path) -> Vec<(String, PathBuf)> {
    let mut out: Vec<(String, PathBuf)> = std::fs::read_dir(dir.join("bus"))
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "log"))
        .filter_map(|p| Some((p.file_stem()?.to_string_lossy().into_owned(), p)))
        .collect();
    out.sort();
    out
}

/// Segment number of a bus name `can<N>`.
pub fn segment_of_bus(bus: &str) -> Option<u8> {
    bus.strip_prefix("can")?.parse().ok()
}

/// One parsed line of a process log.
#[derive(Clone, Debug)]
pub struct LogLine {
    pub wall_us: u64,
    pub name: String,
    pub value: serde_json::Value,
}

impl LogLine {
    pub fn parse(text: &str, file_name: &str) -> Option<LogLine> {
        let value: serde_json::Value = serde_json::from_str(text).ok()?;
        let wall_us = value["wall_us"].as_u64()?;
        let name = value["name"].as_str().unwrap_or(file_name).to_string();
        Some(LogLine {
            wall_us,
            name,
            value,
        })
    }
    pub fn level(&self) -> &str {
        self.value["level"].as_str().unwrap_or("INFO")
    }
    pub fn kind(&self) -> &str {
        self.value["kind"].as_str().unwrap_or("event")
    }
    pub fn message(&self) -> &str {
        self.value["message"].as_str().unwrap_or("")
    }
    pub fn sim_s(&self) -> Option<f64> {
        self.value["sim_s"].as_f64()
    }
}

/// Every `logs/*.jsonl` of a run with its process name (the file stem).
pub fn log_files(dir: &Path) -> Vec<(String, PathBuf)> {
    let mut out: Vec<(String, PathBuf)> = std::fs::read_dir(dir.join("logs"))
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "jsonl"))
        .filter_map(|p| Some((p.file_stem()?.to_string_lossy().into_owned(), p)))
        .collect();
    out.sort();
    out
}

/// Reads every log line of a run (complete lines only), sorted by wall time.
pub fn read_all_logs(dir: &Path) -> Vec<LogLine> {
    let mut all = Vec::new();
    for (name, path) in log_files(dir) {
        let Ok(text) = std::fs::read_to_string(&path) else {
            continue;
        };
        for line in text.lines() {
            if let Some(l) = LogLine::parse(line, &name) {
                all.push(l);
            }
        }
    }
    all.sort_by_key(|l| l.wall_us);
    all
}

/// Reads what was appended to a file since `offset`, returning complete lines only and
/// advancing `offset` past them (a half-written last line waits for the next call).
pub fn read_new_lines(path: &Path, offset: &mut u64) -> Vec<String> {
    use std::io::{Read, Seek, SeekFrom};
    let Ok(mut f) = std::fs::File::open(path) else {
        return Vec::new();
    };
    let Ok(len) = f.metadata().map(|m| m.len()) else {
        return Vec::new();
    };
    if len < *offset {
        *offset = 0; // truncated or replaced: start over
    }
    if len == *offset || f.seek(SeekFrom::Start(*offset)).is_err() {
        return Vec::new();
    }
    let mut buf = Vec::with_capacity((len - *offset) as usize);
    if f.take(len - *offset).read_to_end(&mut buf).is_err() {
        return Vec::new();
    }
    let Some(last_nl) = buf.iter().rposition(|b| *b == b'\n') else {
        return Vec::new();
    };
    *offset += last_nl as u64 + 1;
    String::from_utf8_lossy(&buf[..last_nl])
        .lines()
        .map(str::to_string)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn short_names_and_selectors() {
        assert_eq!(short_name("module-0x12"), "m12");
        assert_eq!(short_name("wire-can0"), "w0");
        assert_eq!(short_name("world"), "world");
        assert!(matches_node("0x12", "module-0x12"));
        assert!(matches_node("18", "module-0x12"));
        assert!(matches_node("m12", "module-0x12"));
        assert!(matches_node("wire-can0", "wire-can0"));
        assert!(matches_node("w0", "wire-can0"));
        assert!(!matches_node("0x13", "module-0x12"));
        assert!(!matches_node("0x12", "world"));
    }

    #[test]
    fn new_lines_wait_for_the_newline() {
        let dir = std::env::temp_dir().join(format!("ckbot-views-lines-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("f.log");
        std::fs::write(&p, "a\nb\npart").unwrap();
        let mut off = 0;
        assert_eq!(read_new_lines(&p, &mut off), vec!["a", "b"]);
        assert!(read_new_lines(&p, &mut off).is_empty());
        std::fs::write(&p, "a\nb\npartial\n").unwrap();
        assert_eq!(read_new_lines(&p, &mut off), vec!["partial"]);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
