//! `ckbot export --mcap FILE [--run-dir DIR] [--json]`: a run, live or finished, as one MCAP
//! file that Foxglove and Lichtblick open as they are.
//!
//! Every channel has `json` messages and a `jsonschema` schema, the encoding both viewers
//! read without a plugin. The run folder is read only through [`RunDir`] and the parsers the
//! other views use ([`crate::views`]); what the channels hold:
//!
//! | topic | schema | one message per |
//! |---|---|---|
//! | `/can/<bus>` | `ckbot.CanFrame` | line of `bus/<bus>.log`: id, dlc, data (bytes and hex), message class, the catalog's reading, `error` if the catalog cannot read it |
//! | `/modules/<0xNN>/state` | `ckbot.ModuleState` | state event of the module's log (membership, coordinator, vote, decision, gait step, servo goal), with the state so far |
//! | `/decisions` | `ckbot.Decision` | log event of any process that carries a `decision` (what `ckbot plot` draws) |
//! | `/faults` | `ckbot.Fault` | line of `faults.jsonl` (and `ckbot broadcast` commands) |
//! | `/log` | `foxglove.Log` | line of every `logs/<process>.jsonl`, spans too (Foxglove's Log panel) |
//! | `/robot/pose` | `foxglove.PoseInFrame` | `pose` event of the world (3D panel, frame `world`) |
//! | `/tf` | `foxglove.FrameTransform` | the same pose as the transform `world` -> `robot`; SAE clusters as `world` -> `<role>` |
//! | `/robot/pose2d` | `ckbot.Pose2D` | the same pose as `{sim_s, x, y, heading_deg}` (Plot panel) |
//! | `/sae/<role>/pose` | `ckbot.SaeClusterPose` | sample of a self-reassembly cluster's floor path (the world's `sae.truth`) |
//! | `/sae/docks`, `/sae/kicks` | `ckbot.SaeDock`, `ckbot.SaeKick` | dock and kick of the world's truth |
//!
//! A message's log time is the wall-clock time of its event in Unix nanoseconds, so the
//! viewers' timeline is the run's: logs and faults carry their wall time, and a candump stamp
//! or a truth sample (sim time) goes through the run's clock (`clock.json`: wall = sim zero +
//! sim / speed). Every message also keeps its sim time (`sim_s`).
//!
//! A line of a run file that does not parse (torn by a crash, hand-edited) is skipped with a
//! warning on stderr that names the file and the line, and counted (`skipped` in the summary,
//! the first [`MAX_NAMED`] by file and line in `skipped_lines`): one bad line should not cost
//! the rest of a run, and the counts say exactly what is missing. Never a panic. A run file
//! that is there but cannot be read fails the export naming it (exit 2), since a file left out
//! silently would make every count wrong. On a live run the last line a process is still
//! writing is left for later, and the summary says the run was live. The whole run is gathered in memory before it is
//! written, so the file's messages are in log-time order, the order a reader that streams the
//! file expects (the zstd chunks stay small in time, so seeking in a viewer is cheap too).

use std::collections::{BTreeMap, BTreeSet};
use std::io::{BufWriter, IsTerminal};
use std::path::{Path, PathBuf};

use bus::ProcessName;
use clap::Args;
use serde::Serialize;
use serde_json::{Map, Value, json};
use shell::SimClock;

use crate::rundir::{RunDir, RunDirError};
use crate::views::{self, LogLine};

#[derive(Args, Debug, Clone)]
pub struct ExportArgs {
    /// Write the run as an MCAP file (opens in Foxglove and Lichtblick).
    #[arg(long, value_name = "FILE")]
    pub mcap: PathBuf,
    /// Run folder (default: the newest under runs/).
    #[arg(long)]
    pub run_dir: Option<PathBuf>,
    /// Print the summary (channels with their message counts, time span, skipped lines) as
    /// one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// Why an export did not happen. Every variant names its path.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    #[error(transparent)]
    Run(#[from] RunDirError),
    #[error("cannot read {}: {source}", .path.display())]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot write {}: {source}", .path.display())]
    Create {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("writing {}: {source}", .path.display())]
    Write {
        path: PathBuf,
        source: mcap::McapError,
    },
}

impl ExportError {
    /// The command line's fault (no such run, a run file that cannot be read, an output that
    /// cannot be written), exit 2.
    pub fn is_bad_input(&self) -> bool {
        matches!(
            self,
            ExportError::Run(_) | ExportError::Read { .. } | ExportError::Create { .. }
        )
    }
}

/// What an export wrote: what `--json` prints and the test compares with the run's own files.
#[derive(Clone, Debug, Default, Serialize)]
pub struct ExportSummary {
    pub out: String,
    pub run_dir: String,
    /// The run's launcher was alive: the file holds what the run had written so far.
    pub live: bool,
    /// Every channel by topic.
    pub channels: BTreeMap<String, ChannelCount>,
    /// All messages of all channels.
    pub messages: u64,
    /// Log times of the first and last message (Unix nanoseconds).
    pub start_unix_ns: Option<u64>,
    pub end_unix_ns: Option<u64>,
    /// Sim times of the first and last message that has one.
    pub start_sim_s: Option<f64>,
    pub end_sim_s: Option<f64>,
    /// Lines of the run's files that could not be read, by file kind.
    pub skipped: Skipped,
    /// The first [`MAX_NAMED`] of those lines, by file and line number.
    pub skipped_lines: Vec<SkippedLine>,
    /// Last lines of a live run's files left for later (still being written).
    pub partial_lines: u64,
    /// Size of the file written.
    pub bytes: u64,
}

#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize)]
pub struct ChannelCount {
    pub schema: String,
    pub messages: u64,
}

/// Corrupt lines skipped, per kind of run file.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize)]
pub struct Skipped {
    /// `bus/<bus>.log` lines that are not candump `-l` lines.
    pub bus: u64,
    /// `logs/<process>.jsonl` lines that are not log lines.
    pub logs: u64,
    /// `faults.jsonl` lines that are not faults.
    pub faults: u64,
}

impl Skipped {
    pub fn total(&self) -> u64 {
        self.bus + self.logs + self.faults
    }
}

/// How many skipped lines the summary and the warnings name one by one: enough to find the
/// damage, while a file of garbage does not bury the output (the counts have them all).
pub const MAX_NAMED: usize = 20;

/// One line of a run file that was skipped.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct SkippedLine {
    pub file: String,
    /// From 1, as editors count.
    pub line: usize,
    /// What the line should have been and is not.
    pub why: &'static str,
}

/// The warnings for the skipped lines, one per named line and one for the rest: what `ckbot
/// export` prints on stderr.
pub fn warnings(s: &ExportSummary) -> Vec<String> {
    let mut w: Vec<String> = s
        .skipped_lines
        .iter()
        .map(|l| format!("warning: {}:{}: {}; skipped", l.file, l.line, l.why))
        .collect();
    let more = s
        .skipped
        .total()
        .saturating_sub(s.skipped_lines.len() as u64);
    if more > 0 {
        w.push(format!("warning: and {more} more corrupt lines skipped"));
    }
    w
}

pub fn run(args: &ExportArgs) -> anyhow::Result<i32> {
    let dir = match views::run_dir(&args.run_dir, "export") {
        Ok(d) => d,
        Err(e) => return views::bad_input(e),
    };
    let progress = !args.json && std::io::stderr().is_terminal();
    if progress {
        eprint!("export: reading {}...", dir.path().display());
    }
    let result = export(&dir, &args.mcap);
    if progress {
        eprint!("\r\x1b[K");
    }
    let summary = match result {
        Ok(s) => s,
        Err(e) if e.is_bad_input() => return views::bad_input(format!("ckbot export: {e}")),
        Err(e) => return Err(e.into()),
    };
    for w in warnings(&summary) {
        eprintln!("ckbot export: {w}");
    }
    if args.json {
        println!("{}", serde_json::to_string(&summary)?);
    } else {
        print!("{}", text_summary(&summary));
    }
    Ok(0)
}

/// The summary in words: the file, a line per channel, the time span, what was skipped.
pub fn text_summary(s: &ExportSummary) -> String {
    let mut t = format!(
        "wrote {} ({} messages on {} channels, {} bytes) from {}\n",
        s.out,
        s.messages,
        s.channels.len(),
        s.bytes,
        s.run_dir
    );
    if s.live {
        t.push_str("the run is live: this is what it had written so far\n");
    }
    let width = s.channels.keys().map(String::len).max().unwrap_or(0);
    for (topic, c) in &s.channels {
        t.push_str(&format!(
            "  {topic:<width$}  {:<24} {:>8}\n",
            c.schema, c.messages
        ));
    }
    if let (Some(a), Some(b)) = (s.start_unix_ns, s.end_unix_ns) {
        t.push_str(&format!(
            "time: {:.6} .. {:.6} Unix s ({:.3} s wall)",
            a as f64 / 1e9,
            b as f64 / 1e9,
            (b - a) as f64 / 1e9
        ));
        if let (Some(a), Some(b)) = (s.start_sim_s, s.end_sim_s) {
            t.push_str(&format!(", sim {a:.3} .. {b:.3} s"));
        }
        t.push('\n');
    }
    if s.skipped.total() > 0 {
        t.push_str(&format!(
            "skipped {} corrupt lines (bus {}, logs {}, faults {})\n",
            s.skipped.total(),
            s.skipped.bus,
            s.skipped.logs,
            s.skipped.faults
        ));
    }
    if s.partial_lines > 0 {
        t.push_str(&format!(
            "left {} last lines that were still being written\n",
            s.partial_lines
        ));
    }
    t.push_str("open it in Foxglove or Lichtblick (Open local file)\n");
    t
}

/// Writes the run in `dir` to `out` as MCAP.
pub fn export(dir: &RunDir, out: &Path) -> Result<ExportSummary, ExportError> {
    // Whether the launcher lives decides how the files are read (a live run's last lines may
    // be half-written), so it is asked before anything is read.
    let live = dir.is_live();
    let mut b = gather(dir, live)?;
    let file = std::fs::File::create(out).map_err(|source| ExportError::Create {
        path: out.to_path_buf(),
        source,
    })?;
    let written = write(&mut b, dir, live, BufWriter::new(file)).map_err(|source| {
        // Half an MCAP file is no use to anyone: it goes.
        let _ = std::fs::remove_file(out);
        ExportError::Write {
            path: out.to_path_buf(),
            source,
        }
    })?;
    let mut s = b.summary;
    s.out = out.display().to_string();
    s.run_dir = dir.path().display().to_string();
    s.live = live;
    s.bytes = written;
    Ok(s)
}

/// Schema names: the `foxglove.*` ones are Foxglove's well-known schemas (its panels pick the
/// channels by these names), the `ckbot.*` ones ours.
const CAN_FRAME: &str = "ckbot.CanFrame";
const MODULE_STATE: &str = "ckbot.ModuleState";
const DECISION: &str = "ckbot.Decision";
const FAULT: &str = "ckbot.Fault";
const LOG: &str = "foxglove.Log";
const POSE_IN_FRAME: &str = "foxglove.PoseInFrame";
const FRAME_TRANSFORM: &str = "foxglove.FrameTransform";
const POSE_2D: &str = "ckbot.Pose2D";
const SAE_POSE: &str = "ckbot.SaeClusterPose";
const SAE_DOCK: &str = "ckbot.SaeDock";
const SAE_KICK: &str = "ckbot.SaeKick";

/// Events of a module's log that change what `/modules/<0xNN>/state` shows (any event with a
/// `decision` field does too).
pub const STATE_EVENTS: &[&str] = &[
    "module up",
    "module down",
    "peer joined",
    "peer left",
    "coordinator changed",
    "vote",
    "decided",
    "gait step",
    "servo goal",
];

/// One channel being built.
struct Chan {
    topic: String,
    schema: &'static str,
    sequence: u32,
}

/// One message waiting to be written.
struct Pending {
    log_ns: u64,
    chan: usize,
    sequence: u32,
    data: Vec<u8>,
}

/// The export gathered in memory: channels in the order they were made, messages.
#[derive(Default)]
struct Builder {
    chans: Vec<Chan>,
    by_topic: BTreeMap<String, usize>,
    msgs: Vec<Pending>,
    summary: ExportSummary,
}

impl Builder {
    /// Takes in what reading one run file found besides its lines: its corrupt lines (named,
    /// the first [`MAX_NAMED`]; returns how many), a last line left for later. A file that is
    /// there but cannot be read is an error.
    fn note<T>(
        &mut self,
        path: &Path,
        why: &'static str,
        read: &mut views::Read<T>,
    ) -> Result<u64, ExportError> {
        if let Some(source) = read.unreadable.take() {
            return Err(ExportError::Read {
                path: path.to_path_buf(),
                source,
            });
        }
        self.summary.partial_lines += read.partial as u64;
        let room = MAX_NAMED.saturating_sub(self.summary.skipped_lines.len());
        self.summary
            .skipped_lines
            .extend(read.corrupt.iter().take(room).map(|&line| SkippedLine {
                file: path.display().to_string(),
                line,
                why,
            }));
        Ok(read.corrupt.len() as u64)
    }

    fn channel(&mut self, topic: &str, schema: &'static str) -> usize {
        if let Some(&i) = self.by_topic.get(topic) {
            return i;
        }
        self.chans.push(Chan {
            topic: topic.to_string(),
            schema,
            sequence: 0,
        });
        self.by_topic
            .insert(topic.to_string(), self.chans.len() - 1);
        self.chans.len() - 1
    }

    /// Queues `msg` on `chan`; `sim_s` widens the summary's sim span. A top-level field that
    /// is null (no sim time yet, no coordinator yet) is left out: the schemas give every field
    /// one type, which is all Foxglove's schema reader takes (a `["number", "null"]` union
    /// makes it refuse the whole channel), and a field that may be missing is not `required`.
    fn push(&mut self, chan: usize, log_ns: u64, sim_s: Option<f64>, msg: &Value) {
        let c = &mut self.chans[chan];
        c.sequence += 1;
        let data = match msg {
            Value::Object(m) => {
                let present: Map<String, Value> = m
                    .iter()
                    .filter(|(_, v)| !v.is_null())
                    .map(|(k, v)| (k.clone(), v.clone()))
                    .collect();
                Value::Object(present).to_string()
            }
            other => other.to_string(),
        };
        self.msgs.push(Pending {
            log_ns,
            chan,
            sequence: c.sequence,
            data: data.into_bytes(),
        });
        if let Some(t) = sim_s.filter(|t| t.is_finite()) {
            let s = &mut self.summary;
            s.start_sim_s = Some(s.start_sim_s.map_or(t, |a| a.min(t)));
            s.end_sim_s = Some(s.end_sim_s.map_or(t, |b| b.max(t)));
        }
    }
}

/// `{sec, nsec}` of a Unix-nanosecond time: Foxglove's `time`.
fn stamp(ns: u64) -> Value {
    json!({"sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000})
}

/// The wall time of a sim time (Unix ns), through the run's clock ([`views::wall_of_sim`] in
/// whole nanoseconds: Unix nanoseconds are past what an f64 holds exactly, so only the offset
/// from sim zero is a float).
fn wall_ns(clock: &SimClock, sim_s: f64) -> u64 {
    // A float cast saturates (NaN is 0) and the sum saturates too: a stamp from a corrupt
    // line lands at an end of the timeline instead of panicking.
    let offset_ns = (sim_s * 1e9 / clock.speed).round() as i128;
    let ns = (clock.epoch_unix_us as i128 * 1000).saturating_add(offset_ns);
    ns.clamp(0, u64::MAX as i128) as u64
}

/// Foxglove's log level of a tracing level.
fn level_of(level: &str) -> u8 {
    match level.to_ascii_uppercase().as_str() {
        "TRACE" | "DEBUG" => 1,
        "INFO" => 2,
        "WARN" | "WARNING" => 3,
        "ERROR" => 4,
        _ => 0,
    }
}

/// A yaw of `heading_deg` (counterclockwise from +x, as the world's floor turns) as a
/// quaternion.
fn yaw(heading_deg: f64) -> Value {
    let h = heading_deg.to_radians() / 2.0;
    json!({"x": 0.0, "y": 0.0, "z": h.sin(), "w": h.cos()})
}

fn hex(data: &[u8]) -> String {
    data.iter().map(|b| format!("{b:02X}")).collect()
}

/// Reads everything the run has into channels and messages.
fn gather(dir: &RunDir, live: bool) -> Result<Builder, ExportError> {
    let mut b = Builder::default();
    let clock = dir.clock().ok();
    let processes = dir.processes().map(|p| p.names()).unwrap_or_default();

    // Channels that exist even before their first message, so a silent bus or a module that
    // never logged shows as an empty channel rather than a missing one.
    let buses = dir.bus_logs();
    for (bus_name, _) in &buses {
        b.channel(&format!("/can/{bus_name}"), CAN_FRAME);
    }
    for name in &processes {
        if let ProcessName::Module(n) = name {
            b.channel(&format!("/modules/{n}/state"), MODULE_STATE);
        }
    }
    b.channel("/log", LOG);
    b.channel("/decisions", DECISION);
    b.channel("/faults", FAULT);

    for (bus_name, path) in &buses {
        let chan = b.channel(&format!("/can/{bus_name}"), CAN_FRAME);
        let mut read = views::read_candump(path, live);
        b.summary.skipped.bus += b.note(path, "not a candump -l line", &mut read)?;
        for (ts, _iface, frame, line) in read.lines {
            let sim_s = clock.map(|c| views::sim_of_candump(&c, ts));
            // A stamp is sim zero's Unix time plus sim time: through the clock it becomes
            // the wall time the frame was on the bus (without a clock, the stamp as is).
            let log_ns = match (&clock, sim_s) {
                (Some(c), Some(t)) => wall_ns(c, t),
                _ => ts.saturating_mul(1000),
            };
            let (decoded, error) = match bus::catalog::Message::from_frame(&frame) {
                Ok(m) => (views::dump::describe(&m), false),
                Err(e) => (format!("? {e}"), true),
            };
            let msg = json!({
                "sim_s": sim_s,
                "bus": bus_name,
                "id": frame.id(),
                "id_hex": format!("{:03X}", frame.id()),
                "class": views::trace::class_name(frame.id()),
                "dlc": frame.data().len(),
                "data": frame.data(),
                "data_hex": hex(frame.data()),
                "decoded": decoded,
                "error": error,
                "candump": line,
            });
            b.push(chan, log_ns, sim_s, &msg);
        }
    }

    let mut states: BTreeMap<bus::ModuleAddr, ModuleState> = BTreeMap::new();
    for (name, path) in dir.log_files() {
        let mut read = views::read_log_file(&path, &name, live);
        b.summary.skipped.logs += b.note(&path, "not a log line", &mut read)?;
        for l in &read.lines {
            log_line(&mut b, &mut states, l);
        }
    }

    let mut faults = views::faults::read_counted(dir.path(), live);
    let faults_path = views::faults::path(dir.path());
    b.summary.skipped.faults += b.note(&faults_path, "not a fault line", &mut faults)?;
    let chan = b.channel("/faults", FAULT);
    for f in &faults.lines {
        let log_ns = match (f.wall_us, &clock) {
            (0, Some(c)) => wall_ns(c, f.sim_s),
            (us, _) => us.saturating_mul(1000),
        };
        let msg = json!({
            "sim_s": f.sim_s,
            "action": f.action,
            "kind": f.kind,
            "command": views::faults::is_command(&f.kind),
            "targets": f.targets,
            "source": f.source,
        });
        b.push(chan, log_ns, Some(f.sim_s), &msg);
    }

    if let Some(clock) = &clock {
        sae(&mut b, dir, clock);
    }
    Ok(b)
}

/// What a module's state channel shows: the state so far, from its log.
#[derive(Default)]
struct ModuleState {
    peers: BTreeSet<u64>,
    coordinator: Option<u64>,
    vote: Option<String>,
    decision: Option<String>,
    agreeing: Option<u64>,
    total: Option<u64>,
    gait: Option<String>,
    step: Option<u64>,
    servo_goal: Option<i64>,
}

impl ModuleState {
    /// Takes in one event of the module's log.
    fn apply(&mut self, message: &str, f: &Map<String, Value>) {
        let u = |k: &str| f.get(k).and_then(Value::as_u64);
        let s = |k: &str| {
            f.get(k).filter(|v| !v.is_null()).map(|v| match v {
                Value::String(s) => s.clone(),
                other => other.to_string(),
            })
        };
        match message {
            // A new life starts from nothing (a restarted module rejoins).
            "module up" => *self = ModuleState::default(),
            "peer joined" => self.peers.extend(u("peer")),
            "peer left" => {
                if let Some(p) = u("peer") {
                    self.peers.remove(&p);
                }
            }
            "coordinator changed" => self.coordinator = u("to"),
            "vote" => self.vote = s("vote"),
            "gait step" => {
                self.gait = s("gait");
                self.step = u("step");
            }
            "servo goal" => self.servo_goal = f.get("goal").and_then(Value::as_i64),
            _ => {}
        }
        if let Some(d) = s("decision") {
            self.decision = Some(d);
            self.agreeing = u("agreeing");
            self.total = u("total");
        }
    }
}

/// One log line onto `/log`, and what it says onto the state, decision and pose channels.
fn log_line(b: &mut Builder, states: &mut BTreeMap<bus::ModuleAddr, ModuleState>, l: &LogLine) {
    let log_ns = l.wall_us.saturating_mul(1000);
    let (_, _, text) = views::logs::format_plain(l);
    let chan = b.channel("/log", LOG);
    let msg = json!({
        "timestamp": stamp(log_ns),
        "level": level_of(&l.level),
        "message": text,
        "name": l.name,
        "file": l.target,
        "line": 0,
        "sim_s": l.sim_s,
        "kind": l.kind,
        "fields": l.fields,
    });
    b.push(chan, log_ns, l.sim_s, &msg);
    if l.kind != "event" {
        return;
    }
    let decision = l.fields.get("decision").filter(|v| !v.is_null());
    let process = l.name.parse::<ProcessName>().ok();
    if let Some(ProcessName::Module(node)) = process
        && (STATE_EVENTS.contains(&l.message.as_str()) || decision.is_some())
    {
        let st = states.entry(node).or_default();
        st.apply(&l.message, &l.fields);
        let chan = b.channel(&format!("/modules/{node}/state"), MODULE_STATE);
        let msg = json!({
            "sim_s": l.sim_s,
            "node": node.node,
            "segment": node.segment,
            "event": l.message,
            "fields": l.fields,
            "peers": st.peers,
            "live_nodes": st.peers.len() + 1,
            "coordinator": st.coordinator,
            "vote": st.vote,
            "decision": st.decision,
            "agreeing": st.agreeing,
            "total": st.total,
            "gait": st.gait,
            "step": st.step,
            "servo_goal": st.servo_goal,
        });
        b.push(chan, log_ns, l.sim_s, &msg);
    }
    if let Some(d) = decision {
        let chan = b.channel("/decisions", DECISION);
        let msg = json!({
            "sim_s": l.sim_s,
            "process": l.name,
            "node": process.and_then(|p| p.module_addr()).map(|a| a.node),
            "segment": process.and_then(|p| p.module_addr()).map(|a| a.segment),
            "decision": d.as_str().map(str::to_string).unwrap_or_else(|| d.to_string()),
            "message": l.message,
            "agreeing": l.fields.get("agreeing"),
            "total": l.fields.get("total"),
        });
        b.push(chan, log_ns, l.sim_s, &msg);
    }
    if process == Some(ProcessName::World) && l.message == "pose" {
        let n = |k: &str| l.fields.get(k).and_then(Value::as_f64);
        let (Some(x), Some(y), Some(h)) = (n("x"), n("y"), n("heading_deg")) else {
            return;
        };
        let sim_s = n("sim_s").or(l.sim_s);
        let ts = stamp(log_ns);
        let chan = b.channel("/robot/pose", POSE_IN_FRAME);
        let msg = json!({
            "timestamp": ts,
            "frame_id": "world",
            "pose": {"position": {"x": x, "y": y, "z": 0.0}, "orientation": yaw(h)},
        });
        b.push(chan, log_ns, sim_s, &msg);
        let chan = b.channel("/tf", FRAME_TRANSFORM);
        let msg = json!({
            "timestamp": ts,
            "parent_frame_id": "world",
            "child_frame_id": "robot",
            "translation": {"x": x, "y": y, "z": 0.0},
            "rotation": yaw(h),
        });
        b.push(chan, log_ns, sim_s, &msg);
        let chan = b.channel("/robot/pose2d", POSE_2D);
        let msg = json!({"sim_s": sim_s, "x": x, "y": y, "heading_deg": h});
        b.push(chan, log_ns, sim_s, &msg);
    }
}

/// A self-reassembly run's truth (the world's stats): each cluster's floor path, the docks
/// and the kicks. The path has no heading (the truth keeps x and y per sample).
fn sae(b: &mut Builder, dir: &RunDir, clock: &SimClock) {
    let Some(world) = dir.stats(ProcessName::World).ok() else {
        return;
    };
    let Some(sae) = world.world().and_then(|w| w.sae.as_ref()) else {
        return;
    };
    let truth = &sae.truth;
    let role = |c: u8| {
        bus::sae::Role::of_index(c)
            .map(|r| r.name().to_string())
            .unwrap_or_else(|| format!("cluster{c}"))
    };
    for p in &truth.path {
        let log_ns = wall_ns(clock, p.sim_s);
        let r = role(p.cluster);
        let chan = b.channel(&format!("/sae/{r}/pose"), SAE_POSE);
        let msg = json!({"sim_s": p.sim_s, "cluster": p.cluster, "role": r, "x": p.x, "y": p.y});
        b.push(chan, log_ns, Some(p.sim_s), &msg);
        let chan = b.channel("/tf", FRAME_TRANSFORM);
        let msg = json!({
            "timestamp": stamp(log_ns),
            "parent_frame_id": "world",
            "child_frame_id": r,
            "translation": {"x": p.x, "y": p.y, "z": 0.0},
            "rotation": yaw(0.0),
        });
        b.push(chan, log_ns, Some(p.sim_s), &msg);
    }
    for d in &truth.docks {
        let chan = b.channel("/sae/docks", SAE_DOCK);
        let msg = json!({
            "sim_s": d.sim_s,
            "faces": views::top::dock_faces(d),
            "a_node": d.a.0.node, "a_port": d.a.1, "b_node": d.b.0.node, "b_port": d.b.1,
            "clusters": [d.clusters.0, d.clusters.1],
            "ended_s": d.ended_s,
        });
        b.push(chan, wall_ns(clock, d.sim_s), Some(d.sim_s), &msg);
    }
    for (t, strength) in &truth.kicks {
        let chan = b.channel("/sae/kicks", SAE_KICK);
        let msg = json!({"sim_s": t, "strength": strength});
        b.push(chan, wall_ns(clock, *t), Some(*t), &msg);
    }
}

/// Writes the gathered export; returns the file's size.
fn write(
    b: &mut Builder,
    dir: &RunDir,
    live: bool,
    out: BufWriter<std::fs::File>,
) -> Result<u64, mcap::McapError> {
    let mut w = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .library(format!("ckbot {}", env!("CARGO_PKG_VERSION")))
        .create(out)?;
    let mut schema_ids: BTreeMap<&'static str, u16> = BTreeMap::new();
    let mut chan_ids = Vec::with_capacity(b.chans.len());
    for c in &b.chans {
        let sid = match schema_ids.get(c.schema) {
            Some(&id) => id,
            None => {
                let text = schema_of(c.schema).to_string();
                let id = w.add_schema(c.schema, "jsonschema", text.as_bytes())?;
                schema_ids.insert(c.schema, id);
                id
            }
        };
        chan_ids.push(w.add_channel(sid, &c.topic, "json", &BTreeMap::new())?);
    }
    // One timeline: a stable sort keeps each channel's own order on equal times.
    b.msgs.sort_by_key(|m| m.log_ns);
    let s = &mut b.summary;
    s.start_unix_ns = b.msgs.first().map(|m| m.log_ns);
    s.end_unix_ns = b.msgs.last().map(|m| m.log_ns);
    for c in &b.chans {
        s.channels.insert(
            c.topic.clone(),
            ChannelCount {
                schema: c.schema.to_string(),
                messages: 0,
            },
        );
    }
    for m in &b.msgs {
        w.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: chan_ids[m.chan],
                sequence: m.sequence,
                log_time: m.log_ns,
                publish_time: m.log_ns,
            },
            &m.data,
        )?;
        if let Some(c) = s.channels.get_mut(&b.chans[m.chan].topic) {
            c.messages += 1;
        }
        s.messages += 1;
    }
    w.write_metadata(&mcap::records::Metadata {
        name: "ckbot.run".into(),
        metadata: run_metadata(dir, live),
    })?;
    w.finish()?;
    let file = w.into_inner().into_inner().map_err(|e| e.into_error())?;
    Ok(file.metadata()?.len())
}

/// The run as the file's `ckbot.run` metadata record: folder, scenario, seed, speed, clock.
fn run_metadata(dir: &RunDir, live: bool) -> BTreeMap<String, String> {
    let mut m = BTreeMap::new();
    m.insert("run_dir".into(), dir.path().display().to_string());
    m.insert("live".into(), live.to_string());
    if let Ok(c) = dir.clock() {
        m.insert("epoch_unix_us".into(), c.epoch_unix_us.to_string());
        m.insert("speed".into(), c.speed.to_string());
    }
    if let Ok(s) = dir.summary() {
        m.insert("scenario".into(), s.scenario);
        m.insert("seed".into(), s.seed.to_string());
        m.insert("sim_seconds".into(), s.sim_seconds.to_string());
    }
    m
}

// JSON Schemas of the messages. Foxglove's well-known ones have the shape of its published
// schemas (its panels read the fields by these names); ours describe every field we write.
// Foxglove reads a schema into its message paths and refuses a channel whose schema it cannot
// read, so every schema keeps to what its reader takes (`foxglove_reads` in the tests holds
// them to it): each property one `type` (no unions, no `null`) or a `oneOf` of number
// constants, every object with `properties` (a free-form one has none listed and says
// `additionalProperties`), every array's `items` one type.

fn time_schema(what: &str) -> Value {
    json!({
        "type": "object",
        "title": "time",
        "description": what,
        "properties": {
            "sec": {"type": "integer", "minimum": 0},
            "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}
        },
        "required": ["sec", "nsec"]
    })
}

fn vector3_schema(what: &str) -> Value {
    json!({
        "title": "foxglove.Vector3",
        "description": what,
        "type": "object",
        "properties": {
            "x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}
        },
        "required": ["x", "y", "z"]
    })
}

fn quaternion_schema(what: &str) -> Value {
    json!({
        "title": "foxglove.Quaternion",
        "description": what,
        "type": "object",
        "properties": {
            "x": {"type": "number"}, "y": {"type": "number"},
            "z": {"type": "number"}, "w": {"type": "number"}
        },
        "required": ["x", "y", "z", "w"]
    })
}

fn object(title: &str, description: &str, properties: Value, required: &[&str]) -> Value {
    json!({
        "title": title,
        "description": description,
        "type": "object",
        "properties": properties,
        "required": required
    })
}

const SIM_S: &str = "sim time of the event (seconds since the run's sim zero)";

/// A free-form object (a log event's own fields).
fn free_object(what: &str) -> Value {
    json!({"type": "object", "description": what, "properties": {}, "additionalProperties": true})
}

/// The JSON Schema of a schema name.
pub(crate) fn schema_of(name: &str) -> Value {
    let sim = || json!({"type": "number", "description": SIM_S});
    let node = || json!({"type": "integer", "minimum": 0, "maximum": 255});
    let opt_str = |what: &str| json!({"type": "string", "description": what});
    let opt_int = |what: &str| json!({"type": "integer", "description": what});
    match name {
        CAN_FRAME => object(
            name,
            "one CAN frame the wire of a segment delivered (a line of bus/<bus>.log)",
            json!({
                "sim_s": sim(),
                "bus": {"type": "string", "description": "the segment's bus, can0, can1, ..."},
                "id": {"type": "integer", "minimum": 0, "maximum": 2047, "description": "11-bit CAN id"},
                "id_hex": {"type": "string"},
                "class": {"type": "string", "description": "message class of the id: nmt, command, sensor, ir_relay, neighbour, heartbeat, dictionary"},
                "dlc": {"type": "integer", "minimum": 0, "maximum": 8},
                "data": {"type": "array", "items": {"type": "integer", "minimum": 0, "maximum": 255}},
                "data_hex": {"type": "string"},
                "decoded": {"type": "string", "description": "the catalog's reading in words, as `ckbot dump --decode` prints it"},
                "error": {"type": "boolean", "description": "the catalog cannot read this frame"},
                "candump": {"type": "string", "description": "the recorded candump -l line"}
            }),
            // `sim_s` only with the run's clock.json.
            &[
                "bus", "id", "id_hex", "class", "dlc", "data", "data_hex", "decoded", "error",
                "candump",
            ],
        ),
        MODULE_STATE => object(
            name,
            "a module's state after one event of its log",
            json!({
                "sim_s": sim(),
                "node": node(),
                "segment": {"type": "integer", "minimum": 0, "maximum": 255, "description": "its CAN segment"},
                "event": {"type": "string", "description": "the log event that changed the state"},
                "fields": free_object("that event's own fields"),
                "peers": {"type": "array", "items": {"type": "integer", "minimum": 0, "maximum": 255}, "description": "the peers it sees (joined, not left)"},
                "live_nodes": {"type": "integer", "minimum": 1, "description": "peers and itself"},
                "coordinator": node(),
                "vote": opt_str("the last command it observed (until the first: absent)"),
                "decision": opt_str("the last decision"),
                "agreeing": opt_int("modules that agreed to it"),
                "total": opt_int("modules that voted"),
                "gait": opt_str("the gait of the last step"),
                "step": opt_int("the last gait step played"),
                "servo_goal": opt_int("centidegrees")
            }),
            // What the module has not seen yet (a coordinator, a vote, ...) is absent.
            &["node", "event", "fields", "peers", "live_nodes"],
        ),
        DECISION => object(
            name,
            "a log event carrying a decision (what `ckbot plot` draws as a bar)",
            json!({
                "sim_s": sim(),
                "process": {"type": "string"},
                "node": node(),
                "segment": {"type": "integer", "minimum": 0, "maximum": 255, "description": "a module's CAN segment"},
                "decision": {"type": "string"},
                "message": {"type": "string"},
                "agreeing": opt_int("modules that agreed to it"),
                "total": opt_int("modules that voted")
            }),
            // `node` only for a module; `agreeing` and `total` only for a vote's decision.
            &["process", "decision", "message"],
        ),
        FAULT => object(
            name,
            "an action carried out on the run: timeline, chaos, operator (a line of faults.jsonl)",
            json!({
                "sim_s": {"type": "number", "description": SIM_S},
                "action": {"type": "string", "description": "T:ACTION[:ARG...]"},
                "kind": {"type": "string"},
                "command": {"type": "boolean", "description": "a command (servo, broadcast), not a fault"},
                "targets": {"type": "array", "items": {"type": "string"}},
                "source": {"type": "string"}
            }),
            &["sim_s", "action", "kind", "command", "targets", "source"],
        ),
        LOG => object(
            name,
            "A log message",
            json!({
                "timestamp": time_schema("Timestamp of log message"),
                "level": {
                    "title": "foxglove.LogLevel",
                    "description": "Log level",
                    "oneOf": [
                        {"title": "UNKNOWN", "const": 0},
                        {"title": "DEBUG", "const": 1},
                        {"title": "INFO", "const": 2},
                        {"title": "WARNING", "const": 3},
                        {"title": "ERROR", "const": 4},
                        {"title": "FATAL", "const": 5}
                    ]
                },
                "message": {"type": "string", "description": "Log message"},
                "name": {"type": "string", "description": "Process or node name"},
                "file": {"type": "string", "description": "Filename (here: the tracing target)"},
                "line": {"type": "integer", "minimum": 0, "description": "Line number in the file"},
                "sim_s": sim(),
                "kind": {"type": "string", "description": "event or span"},
                "fields": free_object("the event's own fields")
            }),
            &["timestamp", "level", "message", "name", "file", "line"],
        ),
        POSE_IN_FRAME => object(
            name,
            "A timestamped pose for an object or reference frame in 3D space",
            json!({
                "timestamp": time_schema("Timestamp of pose"),
                "frame_id": {"type": "string", "description": "Frame of reference for pose position and orientation"},
                "pose": {
                    "title": "foxglove.Pose",
                    "description": "Pose in 3D space",
                    "type": "object",
                    "properties": {
                        "position": vector3_schema("Point denoting position in 3D space"),
                        "orientation": quaternion_schema("Quaternion denoting orientation in 3D space")
                    },
                    "required": ["position", "orientation"]
                }
            }),
            &["timestamp", "frame_id", "pose"],
        ),
        FRAME_TRANSFORM => object(
            name,
            "A transform between two reference frames in 3D space",
            json!({
                "timestamp": time_schema("Timestamp of transform"),
                "parent_frame_id": {"type": "string", "description": "Name of the parent frame"},
                "child_frame_id": {"type": "string", "description": "Name of the child frame"},
                "translation": vector3_schema("Translation component of the transform"),
                "rotation": quaternion_schema("Rotation component of the transform")
            }),
            &[
                "timestamp",
                "parent_frame_id",
                "child_frame_id",
                "translation",
                "rotation",
            ],
        ),
        POSE_2D => object(
            name,
            "the robot's pose on the floor (the world's pose events), metres and degrees",
            json!({
                "sim_s": sim(),
                "x": {"type": "number"},
                "y": {"type": "number"},
                "heading_deg": {"type": "number", "description": "counterclockwise from +x"}
            }),
            &["x", "y", "heading_deg"],
        ),
        SAE_POSE => object(
            name,
            "a self-reassembly cluster on the floor (a sample of the world's truth), metres",
            json!({
                "sim_s": {"type": "number", "description": SIM_S},
                "cluster": {"type": "integer"},
                "role": {"type": "string"},
                "x": {"type": "number"},
                "y": {"type": "number"}
            }),
            &["sim_s", "cluster", "role", "x", "y"],
        ),
        SAE_DOCK => object(
            name,
            "two magnet faces docked (the world's truth)",
            json!({
                "sim_s": {"type": "number", "description": SIM_S},
                "faces": {"type": "string", "description": "0xa1:3-0xb2:5"},
                "a_node": {"type": "integer"}, "a_port": {"type": "integer"},
                "b_node": {"type": "integer"}, "b_port": {"type": "integer"},
                "clusters": {"type": "array", "items": {"type": "integer"}},
                "ended_s": {"type": "number", "description": "when it came apart (absent: it holds)"}
            }),
            &[
                "sim_s", "faces", "a_node", "a_port", "b_node", "b_port", "clusters",
            ],
        ),
        SAE_KICK => object(
            name,
            "a kick that broke the clusters apart",
            json!({
                "sim_s": {"type": "number", "description": SIM_S},
                "strength": {"type": "number", "description": "a factor of the default kick"}
            }),
            &["sim_s", "strength"],
        ),
        other => json!({"title": other, "type": "object", "properties": {}}),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rundir::{ExitStatus, ProcessRow, ProcessState, ProcessesFile, Role};

    const EPOCH_US: u64 = 1_700_000_000_000_000;

    fn row(name: ProcessName) -> ProcessRow {
        ProcessRow {
            name,
            role: Role::of(name),
            pid: None,
            node_id: name.module_addr().map(|a| a.node),
            restarts: 0,
            host: 0,
            remote: false,
            state: ProcessState::Exited,
            last_exit: ExitStatus::Exited(0),
        }
    }

    /// A log line as `bus::logfmt` writes it.
    fn log(
        name: &str,
        wall_us: u64,
        sim_s: f64,
        level: &str,
        message: &str,
        fields: Value,
    ) -> String {
        let node = bus::logfmt::node_of_name(name);
        format!(
            "{}\n",
            json!({"kind": "event", "wall_us": wall_us, "sim_s": sim_s, "node": node,
                   "role": "module", "name": name, "level": level, "target": "t",
                   "message": message, "fields": fields})
        )
    }

    /// A small finished run at speed 2 (sim zero at `EPOCH_US`): a wire, the world, two
    /// modules; one corrupt line in each of the bus, a log and the faults.
    fn fixture(launcher_pid: u32) -> (tempfile::TempDir, RunDir) {
        let tmp = tempfile::tempdir().unwrap();
        let run = RunDir::open(tmp.path()).unwrap();
        let p = run.path();
        ProcessesFile {
            launcher_pid,
            prefix: "ckbot_test_".into(),
            agents: Vec::new(),
            processes: [
                ProcessName::Wire(0),
                ProcessName::World,
                ProcessName::module(0x12),
                ProcessName::module(0x15),
            ]
            .into_iter()
            .map(row)
            .collect(),
        }
        .write_to(p)
        .unwrap();
        let clock = SimClock {
            epoch_mono_ns: 0,
            epoch_unix_us: EPOCH_US,
            speed: 2.0,
        };
        std::fs::write(shell::clock_path(p), serde_json::to_vec(&clock).unwrap()).unwrap();
        std::fs::create_dir_all(p.join("bus")).unwrap();
        // Stamps are sim zero + sim time: 1.0, 2.0 and 3.5 s sim.
        std::fs::write(
            run.bus_log_path("can0"),
            "(1700000001.000000) can0 712#05\n\
             (1700000002.000000) can0 212#019411\n\
             not a candump line\n\
             (1700000003.500000) can0 7FF#\n",
        )
        .unwrap();
        std::fs::create_dir_all(p.join("logs")).unwrap();
        // Wall time runs at half the sim's pace: sim t is at EPOCH + t/2 s.
        let w = |sim: f64| EPOCH_US + (sim * 500_000.0) as u64;
        let m12 = [
            log(
                "module-0x12",
                w(0.0),
                0.0,
                "INFO",
                "module up",
                json!({"node": 18, "segment": 0}),
            ),
            log(
                "module-0x12",
                w(1.0),
                1.0,
                "INFO",
                "peer joined",
                json!({"peer": 21}),
            ),
            log(
                "module-0x12",
                w(1.5),
                1.5,
                "INFO",
                "ir received",
                json!({"port": 1, "byte": 165}),
            ),
            log(
                "module-0x12",
                w(2.0),
                2.0,
                "INFO",
                "vote",
                json!({"vote": "walk"}),
            ),
            log(
                "module-0x12",
                w(3.0),
                3.0,
                "INFO",
                "decided",
                json!({"decision": "walk", "agreeing": 2, "total": 2}),
            ),
            log(
                "module-0x12",
                w(4.0),
                4.0,
                "INFO",
                "gait step",
                json!({"gait": "walk", "step": 1}),
            ),
        ]
        .concat();
        std::fs::write(run.log_path(ProcessName::module(0x12)), m12 + "{\"torn").unwrap();
        std::fs::write(
            run.log_path(ProcessName::module(0x15)),
            log(
                "module-0x15",
                w(0.5),
                0.5,
                "WARN",
                "peer left",
                json!({"peer": 18}),
            ),
        )
        .unwrap();
        std::fs::write(
            run.log_path(ProcessName::World),
            [
                log(
                    "world",
                    w(2.0),
                    2.0,
                    "INFO",
                    "pose",
                    json!({"sim_s": 2.0, "x": 0.1, "y": 0.0, "heading_deg": 0.0}),
                ),
                log(
                    "world",
                    w(2.25),
                    2.25,
                    "INFO",
                    "pose",
                    json!({"sim_s": 2.25, "x": 0.2, "y": 0.1, "heading_deg": 90.0}),
                ),
            ]
            .concat(),
        )
        .unwrap();
        std::fs::write(
            crate::views::faults::path(p),
            format!(
                "{}\n{{broken\n",
                json!({"wall_us": w(2.5), "sim_s": 2.5, "action": "2.5:kill:0x15", "kind": "kill",
                       "targets": ["module-0x15"], "source": "launcher"})
            ),
        )
        .unwrap();
        (tmp, run)
    }

    /// A tiny JSON Schema check: types, consts of `oneOf`, required keys, and that every key
    /// an object has is described when its schema lists properties.
    fn conforms(schema: &Value, v: &Value, at: &str) {
        if let Some(t) = schema.get("type") {
            let types: Vec<&str> = match t {
                Value::String(s) => vec![s.as_str()],
                Value::Array(a) => a.iter().filter_map(Value::as_str).collect(),
                _ => panic!("{at}: bad type {t}"),
            };
            let ok = types.iter().any(|t| match *t {
                "object" => v.is_object(),
                "array" => v.is_array(),
                "string" => v.is_string(),
                "number" => v.is_number(),
                "integer" => v.is_u64() || v.is_i64(),
                "boolean" => v.is_boolean(),
                "null" => v.is_null(),
                _ => false,
            });
            assert!(ok, "{at}: {v} is not {t}");
        }
        if let Some(one) = schema.get("oneOf").and_then(Value::as_array) {
            assert!(one.iter().any(|o| o.get("const") == Some(v)), "{at}: {v}");
        }
        for k in schema["required"].as_array().into_iter().flatten() {
            assert!(v.get(k.as_str().unwrap()).is_some(), "{at}: no {k} in {v}");
        }
        let free = schema.get("additionalProperties") == Some(&Value::Bool(true));
        if let (Some(props), Some(obj), false) = (schema.get("properties"), v.as_object(), free) {
            for (k, x) in obj {
                let sub = props
                    .get(k)
                    .unwrap_or_else(|| panic!("{at}: {k} is not in the schema"));
                conforms(sub, x, &format!("{at}.{k}"));
            }
        }
        if let (Some(items), Some(arr)) = (schema.get("items"), v.as_array()) {
            for x in arr {
                conforms(items, x, &format!("{at}[]"));
            }
        }
    }

    /// Whether Foxglove's JSON Schema reader (`parseJsonSchema` of its `mcap-support`, which
    /// Lichtblick shares) takes `schema` as the message definition of a channel: an object with
    /// `properties`, each of them a `oneOf` of number constants or of one type (a string, not
    /// a union; never `null`), objects recursively so, array items of one type. A schema it
    /// does not take makes the viewer refuse the channel.
    fn foxglove_reads(schema: &Value, at: &str) {
        assert_eq!(schema["type"], "object", "{at}: not an object schema");
        let props = schema["properties"]
            .as_object()
            .unwrap_or_else(|| panic!("{at}: an object schema without properties"));
        for (name, field) in props {
            let at = format!("{at}.{name}");
            if let Some(one) = field.get("oneOf") {
                let alts = one.as_array().unwrap();
                assert!(alts.iter().all(|a| a["const"].is_number()), "{at}: oneOf");
                continue;
            }
            match field["type"].as_str() {
                Some("boolean" | "number" | "integer") => {}
                Some("string") => assert!(field.get("contentEncoding").is_none(), "{at}"),
                Some("object") => foxglove_reads(field, &at),
                Some("array") => match field["items"]["type"].as_str() {
                    Some("boolean" | "string" | "number" | "integer") => {}
                    Some("object") => foxglove_reads(&field["items"], &format!("{at}[]")),
                    t => panic!("{at}: array items of type {t:?}"),
                },
                t => panic!("{at}: type {t:?} ({})", field["type"]),
            }
        }
    }

    #[test]
    fn every_schema_is_one_foxglove_reads() {
        for name in [
            CAN_FRAME,
            MODULE_STATE,
            DECISION,
            FAULT,
            LOG,
            POSE_IN_FRAME,
            FRAME_TRANSFORM,
            POSE_2D,
            SAE_POSE,
            SAE_DOCK,
            SAE_KICK,
            "ckbot.Unknown",
        ] {
            let schema = schema_of(name);
            assert_eq!(schema["title"], name);
            foxglove_reads(&schema, name);
            // What a message must have, it can have.
            for k in schema["required"].as_array().into_iter().flatten() {
                let k = k.as_str().unwrap();
                assert!(schema["properties"].get(k).is_some(), "{name}: {k}");
            }
        }
    }

    /// Every message of an MCAP file: (topic, schema name, log time, JSON), checked against
    /// its channel's schema (which Foxglove's reader takes).
    fn read_back(path: &Path) -> Vec<(String, String, u64, Value)> {
        let bytes = std::fs::read(path).unwrap();
        let mut out = Vec::new();
        for m in mcap::MessageStream::new(&bytes).unwrap() {
            let m = m.unwrap();
            let schema = m
                .channel
                .schema
                .as_ref()
                .expect("every channel has a schema");
            assert_eq!(schema.encoding, "jsonschema");
            assert_eq!(m.channel.message_encoding, "json");
            let doc: Value = serde_json::from_slice(&schema.data).unwrap();
            assert_eq!(doc["title"], schema.name.as_str());
            foxglove_reads(&doc, &schema.name);
            let v: Value = serde_json::from_slice(&m.data).unwrap();
            conforms(&doc, &v, &m.channel.topic);
            out.push((m.channel.topic.clone(), schema.name.clone(), m.log_time, v));
        }
        out
    }

    fn on<'a>(
        all: &'a [(String, String, u64, Value)],
        topic: &str,
    ) -> Vec<&'a (String, String, u64, Value)> {
        all.iter().filter(|m| m.0 == topic).collect()
    }

    #[test]
    fn a_run_folder_exports_channel_for_channel_and_reads_back() {
        // A pid above the kernel's maximum is never a process: a finished run.
        let (tmp, run) = fixture(u32::MAX - 1);
        let out = tmp.path().join("run.mcap");
        let s = export(&run, &out).unwrap();
        assert!(!s.live);
        assert_eq!(
            s.skipped,
            Skipped {
                bus: 1,
                logs: 1,
                faults: 1
            }
        );
        assert_eq!(s.partial_lines, 0);
        let all = read_back(&out);
        assert_eq!(s.messages as usize, all.len());
        assert_eq!(s.bytes, std::fs::metadata(&out).unwrap().len());
        let count = |t: &str| s.channels.get(t).map(|c| c.messages);
        for (topic, n) in [
            ("/can/can0", 3),
            ("/log", 9),
            ("/modules/0x12/state", 5),
            ("/modules/0x15/state", 1),
            ("/decisions", 1),
            ("/faults", 1),
            ("/robot/pose", 2),
            ("/tf", 2),
            ("/robot/pose2d", 2),
        ] {
            assert_eq!(count(topic), Some(n), "{topic} in the summary");
            assert_eq!(on(&all, topic).len() as u64, n, "{topic} in the file");
        }
        assert_eq!(s.channels.len(), 9, "{:?}", s.channels.keys());
        assert_eq!(s.channels["/log"].schema, "foxglove.Log");

        // Log times are wall-clock: sim t at EPOCH + t / speed, in order.
        let times: Vec<u64> = all.iter().map(|m| m.2).collect();
        assert!(times.windows(2).all(|w| w[0] <= w[1]), "in log-time order");
        let can = on(&all, "/can/can0");
        assert_eq!(
            can[0].2,
            EPOCH_US * 1000 + 500_000_000,
            "1 s sim is 0.5 s wall"
        );
        assert_eq!(can[1].3["sim_s"], 2.0);
        assert_eq!(can[1].3["data"], json!([1, 0x94, 0x11]));
        assert_eq!(can[1].3["data_hex"], "019411");
        assert_eq!(can[1].3["dlc"], 3);
        assert_eq!(can[1].3["id"], 0x212);
        assert_eq!(can[1].3["candump"], "(1700000002.000000) can0 212#019411");
        assert_eq!(can[0].3["error"], false);
        assert_eq!(can[2].3["error"], true, "the catalog cannot read 0x7FF#");
        assert_eq!(s.start_unix_ns, Some(EPOCH_US * 1000));
        assert_eq!(s.end_sim_s, Some(4.0));

        // The state accumulates: the last one has the peer, the vote, the decision, the step.
        let st = on(&all, "/modules/0x12/state");
        let last = &st.last().unwrap().3;
        assert_eq!(last["event"], "gait step");
        assert_eq!(last["peers"], json!([21]));
        assert_eq!(last["vote"], "walk");
        assert_eq!(last["decision"], "walk");
        assert_eq!(last["agreeing"], 2);
        assert_eq!(last["step"], 1);
        assert_eq!(on(&all, "/decisions")[0].3["node"], 0x12);
        // What it had not seen yet is absent, not null (Foxglove's schemas have no null).
        assert_eq!(st[0].3["event"], "module up");
        assert!(st[0].3.get("vote").is_none(), "{}", st[0].3);
        assert!(st[0].3.get("coordinator").is_none(), "{}", st[0].3);

        let logs = on(&all, "/log");
        let warn = logs.iter().find(|m| m.3["name"] == "module-0x15").unwrap();
        assert_eq!(warn.3["level"], 3, "WARN is Foxglove's WARNING");
        assert_eq!(warn.3["message"], "peer left peer=0x12");
        assert_eq!(
            warn.3["timestamp"],
            json!({"sec": 1_700_000_000, "nsec": 250_000_000})
        );

        let pose = &on(&all, "/robot/pose")[1].3;
        assert_eq!(pose["frame_id"], "world");
        let q = &pose["pose"]["orientation"];
        assert!((q["z"].as_f64().unwrap() - std::f64::consts::FRAC_1_SQRT_2).abs() < 1e-9);
        assert_eq!(on(&all, "/robot/pose2d")[1].3["heading_deg"], 90.0);
        assert_eq!(on(&all, "/tf")[0].3["child_frame_id"], "robot");
        assert_eq!(on(&all, "/faults")[0].3["action"], "2.5:kill:0x15");

        let text = text_summary(&s);
        assert!(text.contains("/can/can0"), "{text}");
        assert!(text.contains("skipped 3 corrupt lines"), "{text}");

        // Each skipped line is named by file and line number, and warned about.
        let named: Vec<(String, usize)> = s
            .skipped_lines
            .iter()
            .map(|l| (l.file.clone(), l.line))
            .collect();
        let file = |p: PathBuf| p.display().to_string();
        assert_eq!(
            named,
            [
                (file(run.bus_log_path("can0")), 3),
                (file(run.log_path(ProcessName::module(0x12))), 7),
                (file(crate::views::faults::path(run.path())), 2),
            ]
        );
        let w = warnings(&s);
        assert_eq!(w.len(), 3, "{w:?}");
        assert!(
            w[0].ends_with("bus/can0.log:3: not a candump -l line; skipped"),
            "{w:?}"
        );
        assert!(w[2].contains("faults.jsonl:2: not a fault line"), "{w:?}");
    }

    #[test]
    fn a_file_of_garbage_is_counted_whole_and_named_in_part() {
        let (tmp, run) = fixture(u32::MAX - 1);
        let garbage: String = (0..100).map(|i| format!("garbage {i}\n")).collect();
        std::fs::write(run.bus_log_path("can1"), garbage).unwrap();
        // Also past what a float or a u64 of nanoseconds holds: no overflow, no panic.
        let mut world = std::fs::OpenOptions::new()
            .append(true)
            .open(run.log_path(ProcessName::World))
            .unwrap();
        std::io::Write::write_all(
            &mut world,
            log(
                "world",
                u64::MAX,
                1e300,
                "INFO",
                "pose",
                json!({"x": 1.0, "y": 2.0, "heading_deg": 3.0}),
            )
            .as_bytes(),
        )
        .unwrap();
        std::fs::write(
            run.bus_log_path("can2"),
            "(18446744073709.551615) can2 712#05\n(99999999999999.999999) can2 712#05\n",
        )
        .unwrap();
        let out = tmp.path().join("garbage.mcap");
        let s = export(&run, &out).unwrap();
        assert_eq!(
            s.skipped.bus, 102,
            "the garbage, the bus's own, a stamp past u64"
        );
        assert_eq!(s.skipped_lines.len(), MAX_NAMED);
        let w = warnings(&s);
        assert_eq!(w.len(), MAX_NAMED + 1);
        assert_eq!(
            w.last().unwrap(),
            &format!(
                "warning: and {} more corrupt lines skipped",
                104 - MAX_NAMED
            )
        );
        assert_eq!(
            s.channels["/can/can1"].messages, 0,
            "an empty channel stays"
        );
        assert_eq!(s.channels["/can/can2"].messages, 1);
        assert_eq!(s.channels["/robot/pose"].messages, 3);
        assert_eq!(read_back(&out).len() as u64, s.messages);
    }

    #[test]
    fn a_run_file_that_cannot_be_read_fails_naming_it() {
        let (tmp, run) = fixture(u32::MAX - 1);
        // A folder where a log file would be: listed as a log, unreadable as one.
        let odd = run.path().join("logs").join("odd.jsonl");
        std::fs::create_dir(&odd).unwrap();
        let out = tmp.path().join("odd.mcap");
        let e = export(&run, &out).unwrap_err();
        assert!(e.is_bad_input(), "{e}");
        assert!(e.to_string().contains("logs/odd.jsonl"), "{e}");
        assert!(!out.exists(), "nothing written");
    }

    #[test]
    fn a_self_reassembly_run_exports_the_worlds_truth() {
        let (tmp, run) = fixture(u32::MAX - 1);
        let sample = |sim_s: f64, cluster: u8, x: f64| bus::sae::PathSample {
            sim_s,
            cluster,
            x,
            y: 0.5,
        };
        let truth = bus::sae::SaeTruth {
            path: vec![
                sample(1.0, 0, 0.0),
                sample(1.0, 1, 1.0),
                sample(1.5, 0, 0.1),
            ],
            docks: vec![bus::sae::DockRecord {
                sim_s: 2.0,
                a: (0xa1.into(), 3),
                b: (0xb2.into(), 5),
                clusters: (0, 1),
                ended_s: None,
            }],
            kicks: vec![(3.0, 0.5)],
            ..Default::default()
        };
        let stats = bus::stats::ProcessStats {
            role: Some(bus::stats::RoleStats::World(bus::stats::WorldStats {
                sae: Some(Box::new(bus::stats::SaeFloorStats {
                    truth,
                    ..Default::default()
                })),
                ..Default::default()
            })),
            name: "world".into(),
            ..Default::default()
        };
        std::fs::create_dir_all(run.path().join("stats")).unwrap();
        stats.write_to(&run.stats_path(ProcessName::World)).unwrap();
        let out = tmp.path().join("sae.mcap");
        let s = export(&run, &out).unwrap();
        let all = read_back(&out);
        let torso = on(&all, "/sae/torso/pose");
        assert_eq!(torso.len(), 2);
        assert_eq!(torso[1].3["x"], 0.1);
        assert_eq!(
            torso[1].2,
            EPOCH_US * 1000 + 750_000_000,
            "1.5 s sim at speed 2"
        );
        assert_eq!(on(&all, "/sae/left/pose").len(), 1);
        assert_eq!(on(&all, "/sae/docks")[0].3["faces"], "0xa1:3-0xb2:5");
        assert_eq!(on(&all, "/sae/kicks")[0].3["strength"], 0.5);
        // The world's two poses and the three samples, each cluster its own frame.
        let tf = on(&all, "/tf");
        assert_eq!(tf.len(), 5);
        assert!(tf.iter().any(|m| m.3["child_frame_id"] == "left"));
        assert_eq!(s.channels["/tf"].messages, 5);
    }

    #[test]
    fn a_live_run_leaves_the_line_being_written() {
        // This test process plays the launcher: the run is live.
        let (tmp, run) = fixture(std::process::id());
        let mut bus = std::fs::OpenOptions::new()
            .append(true)
            .open(run.bus_log_path("can0"))
            .unwrap();
        std::io::Write::write_all(&mut bus, b"(1700000004.000000) can0 71").unwrap();
        let out = tmp.path().join("live.mcap");
        let s = export(&run, &out).unwrap();
        assert!(s.live);
        assert_eq!(s.channels["/can/can0"].messages, 3);
        // The bus's half line and the log's torn last line are left for later, not corrupt.
        assert_eq!(s.partial_lines, 2);
        assert_eq!(s.skipped.bus, 1);
        assert_eq!(s.skipped.logs, 0);
        assert!(text_summary(&s).contains("the run is live"));
    }

    #[test]
    fn an_output_that_cannot_be_written_is_bad_input_naming_it() {
        let (tmp, run) = fixture(u32::MAX - 1);
        let out = tmp.path().join("no-such-folder").join("run.mcap");
        let e = export(&run, &out).unwrap_err();
        assert!(e.is_bad_input());
        assert!(e.to_string().contains("no-such-folder/run.mcap"), "{e}");
        let e = export(&run, tmp.path()).unwrap_err();
        assert!(e.is_bad_input(), "a folder is not a file: {e}");
    }

    #[test]
    fn an_empty_run_folder_exports_an_empty_file() {
        let tmp = tempfile::tempdir().unwrap();
        let run = RunDir::open(tmp.path()).unwrap();
        let out = tmp.path().join("empty.mcap");
        let s = export(&run, &out).unwrap();
        assert_eq!(s.messages, 0);
        assert_eq!(s.start_unix_ns, None);
        assert!(read_back(&out).is_empty());
        assert!(text_summary(&s).contains("0 messages"));
    }
}
