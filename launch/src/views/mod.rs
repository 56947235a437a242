//! Views of a run, live or finished: `ckbot logs`, `dump`, `replay`, `trace`, `top`, `plot`,
//! `view` (the web page).
//!
//! Every view reads the run folder through [`crate::rundir::RunDir`] (`--run-dir DIR`, default
//! the newest under `runs/`): `logs/*.jsonl` (the [`bus::logfmt`] lines of every process),
//! `bus/<bus>.log` (candump `-l` recordings of the wires), `stats/<name>.json`,
//! `processes.json`, `clock.json`, `faults.jsonl` / `summary.json`. Only `dump -f` and
//! `replay` attach to the live bus.

pub mod dump;
pub mod faults;
pub mod logs;
pub mod plot;
pub mod shape;
pub mod top;
pub mod trace;
pub mod web;

use std::path::{Path, PathBuf};

use bus::ProcessName;
use serde::Deserialize;
use serde_json::{Map, Value};
use shell::SimClock;

use crate::rundir::RunDir;

pub use crate::rundir::pid_alive;

/// The run folder a view works on: the one given, else the newest under `runs/`.
pub fn run_dir(arg: &Option<PathBuf>, verb: &str) -> Result<RunDir, String> {
    RunDir::given_or_newest(arg.as_deref()).map_err(|e| format!("ckbot {verb}: {e}"))
}

/// Prints a bad-input message and returns the contract's exit code 2.
pub fn bad_input(msg: impl std::fmt::Display) -> anyhow::Result<i32> {
    eprintln!("{msg}");
    Ok(crate::EXIT_BAD_INPUT as i32)
}

/// Sim seconds of an absolute candump timestamp (candump stamps are `epoch_unix_us + sim_us`).
pub fn sim_of_candump(clock: &SimClock, unix_us: u64) -> f64 {
    unix_us.saturating_sub(clock.epoch_unix_us) as f64 / 1e6
}

/// Wall-clock Unix microseconds of a sim time.
pub fn wall_of_sim(clock: &SimClock, sim_s: f64) -> f64 {
    clock.epoch_unix_us as f64 + sim_s * 1e6 / clock.speed
}

/// The short prefix of a process in merged views: `m12` (module 0x12; `1m12` on segment 1),
/// `w0` (wire can0),
/// `sub0` (submodule-0), `cam0` (camera-0), `world`, or the name itself.
pub fn short_name(name: &str) -> String {
    match name.parse::<ProcessName>() {
        Ok(ProcessName::Module(a)) if a.segment == 0 => format!("m{:02x}", a.node),
        Ok(ProcessName::Module(a)) => format!("{}m{:02x}", a.segment, a.node),
        Ok(ProcessName::Wire(seg)) => format!("w{seg}"),
        // Short enough for the logs' 8-column prefix, as `m12` and `w0` are.
        Ok(ProcessName::Submodule(c)) => format!("sub{c}"),
        Ok(ProcessName::Camera(c)) => format!("cam{c}"),
        _ => name.to_string(),
    }
}

/// Who shows LED pattern `p`, as the SAE views name it: `torso`, `left leg`, `right leg`,
/// `torso (one leg on)` for the torso's second pattern, `dark` for 0.
pub fn pattern_name(p: u8) -> String {
    use bus::sae::{Role, led};
    match p {
        0 => "dark".into(),
        led::TORSO_HALF => "torso (one leg on)".into(),
        _ => match led::cluster_of(p) {
            Some(c) => match Role::of_index(c) {
                Some(Role::Torso) => "torso".into(),
                Some(r) => format!("{} leg", r.name()),
                None => format!("cluster {c}"),
            },
            None => format!("pattern {p:#010b}"),
        },
    }
}

/// Whether process `name` matches a `-n` selector: a node id (`0x12`, `18`, `m12`), a
/// process name (`wire-can0`, `world`), or a short name (`w0`).
pub fn matches_node(selector: &str, name: &str) -> bool {
    let sel = selector.trim();
    if sel.eq_ignore_ascii_case(name) || sel.eq_ignore_ascii_case(&short_name(name)) {
        return true;
    }
    let Some(addr) = name
        .parse::<ProcessName>()
        .ok()
        .and_then(|p| p.module_addr())
    else {
        return false;
    };
    // A bare node id selects that id on every segment; `can1-0x12` only segment 1's.
    match bus::ModuleAddr::parse_with(sel, parse_node) {
        Some(a) if sel.starts_with("can") => a == addr,
        Some(a) => a.node == addr.node,
        None => false,
    }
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

/// Segment number of a bus name `can<N>`.
pub fn segment_of_bus(bus: &str) -> Option<u8> {
    bus.strip_prefix("can")?.parse().ok()
}

/// The fields of a [`bus::logfmt`] line a view reads; the rest stays in [`LogLine::value`]
/// for `--json` output.
#[derive(Deserialize)]
struct LogFields {
    wall_us: u64,
    #[serde(default)]
    name: Option<String>,
    #[serde(default)]
    kind: Option<String>,
    #[serde(default)]
    level: Option<String>,
    #[serde(default)]
    target: Option<String>,
    #[serde(default)]
    message: Option<String>,
    #[serde(default)]
    sim_s: Option<f64>,
    #[serde(default)]
    dur_us: Option<u64>,
    #[serde(default)]
    fields: Map<String, Value>,
}

/// One parsed line of a process log.
#[derive(Clone, Debug)]
pub struct LogLine {
    pub wall_us: u64,
    /// The process that wrote it (`module-0x12`, `launcher`).
    pub name: String,
    /// `event` or `span`.
    pub kind: String,
    pub level: String,
    /// The tracing target (the module that logged).
    pub target: String,
    pub message: String,
    /// Sim time (none before the launcher's power-on clock reached the process).
    pub sim_s: Option<f64>,
    /// A span's length.
    pub dur_us: u64,
    /// The event's own fields: free-form, as each call site logs them.
    pub fields: Map<String, Value>,
    /// The whole line, printed as is by `ckbot logs --json`.
    pub value: Value,
}

impl LogLine {
    pub fn parse(text: &str, file_name: &str) -> Option<LogLine> {
        LogLine::from_value(serde_json::from_str(text).ok()?, file_name)
    }
    /// A line already parsed as JSON; `None` if it is not a log line (no `wall_us`).
    pub fn from_value(value: Value, file_name: &str) -> Option<LogLine> {
        let f = LogFields::deserialize(&value).ok()?;
        Some(LogLine {
            wall_us: f.wall_us,
            name: f.name.unwrap_or_else(|| file_name.to_string()),
            kind: f.kind.unwrap_or_else(|| "event".into()),
            level: f.level.unwrap_or_else(|| "INFO".into()),
            target: f.target.unwrap_or_default(),
            message: f.message.unwrap_or_default(),
            sim_s: f.sim_s,
            dur_us: f.dur_us.unwrap_or(0),
            fields: f.fields,
            value,
        })
    }
    pub fn level(&self) -> &str {
        &self.level
    }
    pub fn kind(&self) -> &str {
        &self.kind
    }
    pub fn message(&self) -> &str {
        &self.message
    }
    pub fn sim_s(&self) -> Option<f64> {
        self.sim_s
    }
}

/// Reads every log line of a run (complete lines only), sorted by wall time.
pub fn read_all_logs(dir: &RunDir) -> Vec<LogLine> {
    let mut all = Vec::new();
    for (name, path) in dir.log_files() {
        all.extend(read_log_file(&path, &name, false).lines);
    }
    all.sort_by_key(|l| l.wall_us);
    all
}

/// What one recorded file of a run holds, and what of it could not be read.
#[derive(Debug, Default)]
pub(crate) struct Read<T> {
    /// Its lines that parsed, in file order.
    pub lines: Vec<T>,
    /// Line numbers (from 1) of the non-empty lines that are not what the file holds
    /// (corrupt, hand-edited), so whoever skips them can say which.
    pub corrupt: Vec<usize>,
    /// A last line without its newline that was left for later: a live run is writing it.
    pub partial: bool,
    /// The file is there but could not be read (a missing file is no error: it holds nothing).
    pub unreadable: Option<std::io::Error>,
}

/// Parses the lines of `path` with `parse`, noting the lines that do not parse (a missing or
/// unreadable file holds nothing; an unreadable one says why). With `live` a last line without a newline is left alone,
/// since its writer has not finished it; a finished run's file has no such line but a torn
/// one, which counts as corrupt if it does not parse.
pub(crate) fn read_lines<T>(path: &Path, live: bool, parse: impl Fn(&str) -> Option<T>) -> Read<T> {
    let mut read = Read {
        lines: Vec::new(),
        corrupt: Vec::new(),
        partial: false,
        unreadable: None,
    };
    let bytes = match std::fs::read(path) {
        Ok(b) => b,
        Err(e) => {
            if e.kind() != std::io::ErrorKind::NotFound {
                read.unreadable = Some(e);
            }
            return read;
        }
    };
    let text = String::from_utf8_lossy(&bytes);
    let mut body: &str = &text;
    if live && !body.is_empty() && !body.ends_with('\n') {
        let cut = body.rfind('\n').map_or(0, |i| i + 1);
        read.partial = true;
        body = &body[..cut];
    }
    for (i, line) in body.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        match parse(line) {
            Some(t) => read.lines.push(t),
            None => read.corrupt.push(i + 1),
        }
    }
    read
}

/// One process's log file (`name` is its file stem, the process name).
pub(crate) fn read_log_file(path: &Path, name: &str, live: bool) -> Read<LogLine> {
    read_lines(path, live, |l| LogLine::parse(l, name))
}

/// One candump recording: (unix microseconds as stamped, interface, frame, the line).
pub(crate) fn read_candump(path: &Path, live: bool) -> Read<(u64, String, bus::CanFrame, String)> {
    read_lines(path, live, |l| {
        let (ts, iface, frame) = bus::candump::parse_line(l).ok()?;
        Some((ts, iface, frame, l.trim_end().to_string()))
    })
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
        assert_eq!(short_name("submodule-2"), "sub2");
        assert_eq!(short_name("camera-1"), "cam1");
        assert!(matches_node("cam1", "camera-1") && matches_node("camera-1", "camera-1"));
        assert!(!matches_node("cam1", "camera-0"));
        assert!(matches_node("0x12", "module-0x12"));
        assert!(matches_node("18", "module-0x12"));
        assert!(matches_node("m12", "module-0x12"));
        // Segments: a bare id selects it on every segment, a `canN-` prefix one segment's.
        assert_eq!(short_name("module-can1-0x12"), "1m12");
        assert!(matches_node("0x12", "module-can1-0x12"));
        assert!(matches_node("can1-0x12", "module-can1-0x12"));
        assert!(
            matches_node("can1-18", "module-can1-0x12"),
            "ids as -n writes them"
        );
        assert!(!matches_node("can1-0x12", "module-0x12"));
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
