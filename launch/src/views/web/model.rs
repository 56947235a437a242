//! What `ckbot view` shows, built from the run folder: the pure part of the web view, with no
//! HTTP in it (the unit tests build it from a fixture folder).
//!
//! A [`Model`] reads the folder through [`RunDir`] and keeps two kinds of state:
//!
//! * **histories**, append-only lists in arrival order: [`Event`]s for the event list
//!   (membership, coordinator, decisions, process starts and restarts, warnings), the robot's
//!   [`PoseSample`]s (the world's `pose` log lines, at most 4 a sim second while it moves), the
//!   modules' [`Change`]s (vote, decision, gait step, IR byte heard, start and stop: what a
//!   time slider replays), and the buses' [`BusBin`]s (frames per message class in each
//!   whole sim second). The logs and the candump recordings are read from where the last
//!   poll stopped ([`super::super::read_new_lines`]), so a poll of a live run costs what was
//!   appended since;
//! * **now** ([`Now`]), rebuilt on every poll: the run's header, the floor's layout, each
//!   process's state from `processes.json` and its stats, the faults and their windows, the
//!   bus counters.
//!
//! The histories being append-only is what makes the live stream cheap: a [`Cursor`] names
//! how much of each list a page already has, and [`Model::update`] sends it only the rest (and
//! `now`, which is small). A corrupt line (a torn or garbled log line, a candump line that does
//! not parse) is skipped and counted in [`Skipped`], never a failure: the page says how many.

use std::collections::BTreeMap;

use bus::stats::{BoardPlace, BodyPlace, JammerPlace, LinkStats, ProcessStats};
use bus::{ModuleAddr, ProcessName};
use serde::Serialize;
use serde_json::Value;
use shell::SimClock;

use crate::rundir::{ProcessState, RunDir};
use crate::views::{LogLine, faults, read_new_lines, short_name};

/// One happening for the event list. The same happening seen by several modules (a peer
/// joining, a decision) is one event per module here; `key` is what the page groups them by.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Event {
    /// Sim seconds.
    pub t: f64,
    /// The short name of the process that logged it (`m12`, `w0`, `world`).
    pub src: String,
    /// `membership`, `coordinator`, `decision`, `process`, `restart`, `gait`, `warn`.
    pub kind: &'static str,
    pub text: String,
    /// Equal keys a moment apart are one happening (`joined 0x12`, `decided walk`).
    pub key: String,
}

/// Where the robot was (world frame, module lengths), from the world's `pose` lines.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct PoseSample {
    pub t: f64,
    pub x: f64,
    pub y: f64,
    pub heading_deg: f64,
}

/// One change of a module, from its log: `vote`, `decision` (a command name), `step` (the
/// gait step it played), `ir` (`{port, byte, name}`: a byte its receiver heard), `start`
/// (a life began: its pid) and `down` (it stopped).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Change {
    pub t: f64,
    /// The module, by address (`"0x12"`, `"can1-0x12"` in the page's JSON).
    pub node: ModuleAddr,
    pub key: &'static str,
    pub value: Value,
}

/// The frames one bus carried in one whole sim second `[sec, sec + 1)`, by message class
/// ([`crate::views::trace::class_name`]: `heartbeat`, `sensor`, `command`, ...).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct BusBin {
    pub bus: String,
    pub sec: u64,
    pub counts: BTreeMap<&'static str, u64>,
}

/// Lines and files that could not be read: counted, shown, never a crash.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Skipped {
    /// Log and candump lines that did not parse.
    pub lines: u64,
    /// Stats files (or the process table) that were there but did not parse at the last look.
    pub files: Vec<String>,
    /// The last thing skipped and why, for the page's tooltip.
    pub last: Option<String>,
}

/// The run's header.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct RunInfo {
    /// The folder's name (`20261220T115600Z-quadruped16`).
    pub name: String,
    pub path: String,
    /// The scenario (the summary's, else the world's shape name).
    pub scenario: Option<String>,
    /// The launcher still runs.
    pub live: bool,
    /// Sim seconds now (live), or at the end (finished).
    pub sim_s: Option<f64>,
    pub speed: Option<f64>,
}

/// Where everything is drawn: the modules' places in the body frame, the boards and the
/// jammer on the floor, the IR links between modules.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Layout {
    pub modules: Vec<BodyPlace>,
    pub boards: Vec<BoardPlace>,
    pub jammer: Option<JammerPlace>,
    pub links: Vec<LinkStats>,
    /// Where the page draws each module (body frame, ascending id): see [`spread_hanging`].
    pub drawn: Vec<Drawn>,
    /// The places are the world's (else the modules stand in a row: a run without a floor,
    /// or one from before the world wrote its layout).
    pub from_world: bool,
}

/// Where the page draws one module, in the body frame.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Drawn {
    pub node: ModuleAddr,
    pub x: f64,
    pub y: f64,
}

/// How far apart the page draws a hanging module from the one it hangs from (module lengths).
pub const DRAWN_STEP: f64 = 0.8;

/// The places to draw the modules at. A leg hangs down from the torso: seen from above its
/// modules stand a tenth of a length apart and would be drawn one on top of the other. So a
/// hanging module is drawn [`DRAWN_STEP`] beyond the module it is linked to (first the ones
/// nearest the standing ones), in the direction the world places it from that module: each
/// leg is laid out flat, pointing the way it hangs. Standing modules are drawn where they
/// are; a hanging module linked to nothing drawn stays where the world has it.
pub fn spread_hanging(modules: &[BodyPlace], links: &[LinkStats]) -> Vec<Drawn> {
    let at: BTreeMap<ModuleAddr, &BodyPlace> = modules.iter().map(|m| (m.node, m)).collect();
    let mut drawn: BTreeMap<ModuleAddr, Drawn> = modules
        .iter()
        .filter(|m| !m.hanging)
        .map(|m| {
            let d = Drawn {
                node: m.node,
                x: m.x,
                y: m.y,
            };
            (m.node, d)
        })
        .collect();
    // The way each drawn module points (a leg keeps its direction where two of its
    // modules stand at one spot).
    let mut way: BTreeMap<ModuleAddr, (f64, f64)> = BTreeMap::new();
    // Breadth first from the standing modules: every round draws the hanging modules linked
    // to one drawn in the round before.
    loop {
        let mut next: Vec<(ModuleAddr, ModuleAddr)> = Vec::new();
        for l in links {
            for (from, to) in [(l.a.0, l.b.0), (l.b.0, l.a.0)] {
                let hangs = at.get(&to).is_some_and(|m| m.hanging);
                if hangs && drawn.contains_key(&from) && !drawn.contains_key(&to) {
                    next.push((from, to));
                }
            }
        }
        if next.is_empty() {
            break;
        }
        for (from, to) in next {
            if drawn.contains_key(&to) {
                continue;
            }
            let (Some(f), Some(t)) = (at.get(&from), at.get(&to)) else {
                continue;
            };
            let (dx, dy) = (t.x - f.x, t.y - f.y);
            let len = dx.hypot(dy);
            let dir = if len > 1e-9 {
                (dx / len, dy / len)
            } else {
                way.get(&from).copied().unwrap_or((0.0, 1.0))
            };
            let base = drawn[&from];
            drawn.insert(
                to,
                Drawn {
                    node: to,
                    x: base.x + DRAWN_STEP * dir.0,
                    y: base.y + DRAWN_STEP * dir.1,
                },
            );
            way.insert(to, dir);
        }
    }
    modules
        .iter()
        .map(|m| {
            drawn.get(&m.node).copied().unwrap_or(Drawn {
                node: m.node,
                x: m.x,
                y: m.y,
            })
        })
        .collect()
}

/// A module as its stats and the launcher's table say it is now.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct ModuleNow {
    /// By address: the page's key for a module (`"0x12"`; `"can1-0x12"` on segment 1).
    pub node: ModuleAddr,
    /// `alive`, `restarted` (alive, in a later life), `paused`, `dead` (killed, crashed, or
    /// waiting for the supervisor) or `stopped` (ended cleanly: the way every process ends
    /// when the run does, which is no failure to paint red).
    pub state: &'static str,
    pub restarts: u32,
    pub vote: Option<String>,
    pub decision: Option<String>,
    pub gait_step: Option<u16>,
    pub virtual_id: Option<u8>,
    pub coordinator: Option<u8>,
    pub live_nodes: usize,
    pub frames_tx: u64,
    pub frames_rx: u64,
}

/// A process that is not a module (wire, world, controller, camera).
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct ProcessNow {
    pub name: String,
    pub short: String,
    pub state: &'static str,
    pub restarts: u32,
}

/// The floor now, from the world's stats.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct FloorNow {
    pub pose: Option<PoseSample>,
    /// The command the boards last sent.
    pub board_command: Option<String>,
    /// The jammer's command while it is on.
    pub jammer: Option<String>,
}

/// A timeline action or an operator's fault (`faults.jsonl`, `broadcasts.jsonl`).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct FaultItem {
    pub t: f64,
    pub action: String,
    pub kind: String,
    pub targets: Vec<String>,
    pub source: String,
    /// A command (broadcast, servo), not a fault.
    pub command: bool,
}

/// A fault window: kill until restart, pause until resume (see [`faults::windows`]).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct WindowItem {
    pub target: String,
    pub kind: String,
    pub from_s: f64,
    pub to_s: Option<f64>,
}

/// One bus's counters now.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct BusNow {
    pub bus: String,
    /// Frames in its recording so far.
    pub frames: u64,
    /// Frames the wire could not decode.
    pub decode_errors: u64,
    /// Error frames: frames whose CRC did not match (a corrupting sender), rejected.
    pub crc_errors: u64,
    /// Samples lost to full buffers (the wire's and the modules').
    pub drops: u64,
}

/// A self-reassembly cluster as the world's truth places it.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ClusterNow {
    pub index: u8,
    /// `torso`, `left`, `right`.
    pub role: &'static str,
    pub x: f64,
    pub y: f64,
    pub heading_deg: f64,
    /// The LED patterns its camera sees now (from the camera's stats), by who shows them.
    pub sees: Vec<String>,
    /// Its controller's phase now (`searching`, `docking`, `joined`, ...).
    pub phase: Option<String>,
    /// Its four modules from the back (module 1) to the front end module (module 4), as its
    /// controller's discovery found the chain ([`chain_back_to_front`]).
    pub modules: Vec<ModuleAddr>,
    /// Where it went on the floor, (x, y) metres, the last samples up to now.
    pub path: Vec<(f64, f64)>,
}

/// A discovered chain from its back end to its front end (the end that sees its only
/// neighbour through port 1, as the SAE controller names module 4), from a discovery's
/// `node_ids` and port `matrix` (entry (i, j): the port through which i sees j, 0 none). Not a
/// chain (a branch, a gap): the ids as they are.
pub fn chain_back_to_front(node_ids: &[u8], matrix: &[Vec<u8>]) -> Vec<u8> {
    let n = node_ids.len();
    let neighbours = |i: usize| -> Vec<usize> {
        (0..n)
            .filter(|&j| {
                matrix
                    .get(i)
                    .and_then(|r| r.get(j))
                    .is_some_and(|&p| p != 0)
            })
            .collect()
    };
    let front = (0..n).find(|&i| {
        let nb = neighbours(i);
        nb.len() == 1 && matrix[i][nb[0]] == 1
    });
    let Some(front) = front.filter(|_| n > 1) else {
        return node_ids.to_vec();
    };
    let mut order = vec![front];
    while order.len() < n {
        let last = order[order.len() - 1];
        let next: Vec<usize> = neighbours(last)
            .into_iter()
            .filter(|j| !order.contains(j))
            .collect();
        match next.as_slice() {
            [one] => order.push(*one),
            _ => return node_ids.to_vec(),
        }
    }
    order.iter().rev().map(|&i| node_ids[i]).collect()
}

/// Path samples a cluster carries to the page (the newest ones): a long run's path is drawn
/// well enough from these and the snapshot stays small.
const CLUSTER_PATH_POINTS: usize = 400;

/// A dock that holds now: `(node, port)` of each face and the two clusters.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct DockNow {
    pub a: (ModuleAddr, u8),
    pub b: (ModuleAddr, u8),
    pub clusters: (u8, u8),
    pub since_s: f64,
}

/// The self-reassembly floor (chapter 5), where the run has one.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct SaeNow {
    pub clusters: Vec<ClusterNow>,
    pub docks: Vec<DockNow>,
    pub kicks: usize,
}

/// Everything of the run that is not a history: rebuilt on every poll.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Now {
    pub run: RunInfo,
    pub layout: Layout,
    pub modules: Vec<ModuleNow>,
    pub processes: Vec<ProcessNow>,
    pub floor: FloorNow,
    pub faults: Vec<FaultItem>,
    pub windows: Vec<WindowItem>,
    pub buses: Vec<BusNow>,
    pub sae: Option<SaeNow>,
    pub skipped: Skipped,
}

/// How much of each history a page has, and of which model: `token:version:e:p:c:b`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Cursor {
    pub version: u64,
    pub events: usize,
    pub path: usize,
    pub changes: usize,
    pub bins: usize,
}

/// Part of a history: the items from index `from` on (the page keeps what it had before).
#[derive(Debug, Serialize)]
pub struct Slice<'a, T> {
    pub from: usize,
    pub items: &'a [T],
}

/// What one update sends: `now` whole, the histories from the page's cursor on.
#[derive(Debug, Serialize)]
pub struct Update<'a> {
    /// The cursor after this update (the SSE event id: a reconnecting page sends it back).
    pub cursor: String,
    /// The histories start from nothing (a new page, or a cursor of another server).
    pub full: bool,
    pub now: &'a Now,
    pub events: Slice<'a, Event>,
    pub path: Slice<'a, PoseSample>,
    pub changes: Slice<'a, Change>,
    pub bins: Slice<'a, BusBin>,
}

/// A log file read so far.
#[derive(Default)]
struct LogTail {
    offset: u64,
    /// Lives seen (`process start` lines): the second is a restart.
    lives: u32,
}

/// A candump recording read so far.
#[derive(Default)]
struct BusTail {
    offset: u64,
    frames: u64,
    /// The sim second being counted and its counts.
    sec: Option<u64>,
    counts: BTreeMap<&'static str, u64>,
}

/// Empty seconds filled in at most (a clock jump of a corrupt stamp must not fill memory).
const MAX_GAP_BINS: u64 = 3600;

/// The web view's state of one run folder.
pub struct Model {
    dir: RunDir,
    /// Names this model in cursors: a cursor of another server (restarted view) is not ours.
    token: String,
    clock: Option<SimClock>,
    logs: BTreeMap<String, LogTail>,
    buses: BTreeMap<String, BusTail>,
    version: u64,
    /// The finished run's last partial second is counted (no frame comes after it).
    flushed: bool,
    pub events: Vec<Event>,
    pub path: Vec<PoseSample>,
    pub changes: Vec<Change>,
    pub bins: Vec<BusBin>,
    pub now: Now,
    skipped_lines: u64,
    last_skip: Option<String>,
}

impl Model {
    pub fn new(dir: &RunDir, token: &str) -> Model {
        Model {
            dir: dir.clone(),
            token: token.to_string(),
            clock: None,
            logs: BTreeMap::new(),
            buses: BTreeMap::new(),
            version: 0,
            flushed: false,
            events: Vec::new(),
            path: Vec::new(),
            changes: Vec::new(),
            bins: Vec::new(),
            now: Now::default(),
            skipped_lines: 0,
            last_skip: None,
        }
    }

    pub fn version(&self) -> u64 {
        self.version
    }

    pub fn is_live(&self) -> bool {
        self.now.run.live
    }

    /// Reads what changed in the folder since the last poll; returns whether anything did
    /// (then the version moves on).
    pub fn poll(&mut self) -> bool {
        let lens = (
            self.events.len(),
            self.path.len(),
            self.changes.len(),
            self.bins.len(),
        );
        // Liveness first: a run seen finished has written everything, so this poll's reads
        // are its last and the partial second can be closed.
        let live = self.dir.is_live();
        if self.clock.is_none() {
            self.clock = self.dir.clock().ok();
        }
        self.read_logs();
        self.read_buses();
        if !live && !self.flushed && self.clock.is_some() {
            self.flush_bins();
            self.flushed = true;
        }
        let now = self.read_now(live);
        let changed = now != self.now
            || lens
                != (
                    self.events.len(),
                    self.path.len(),
                    self.changes.len(),
                    self.bins.len(),
                );
        self.now = now;
        if changed {
            self.version += 1;
        }
        changed
    }

    fn skip(&mut self, what: String) {
        self.skipped_lines += 1;
        self.last_skip = Some(what);
    }

    fn read_logs(&mut self) {
        let mut fresh: Vec<LogLine> = Vec::new();
        for (name, path) in self.dir.log_files() {
            let mut tail = self.logs.remove(&name).unwrap_or_default();
            for (i, text) in read_new_lines(&path, &mut tail.offset).iter().enumerate() {
                match LogLine::parse(text, &name) {
                    Some(l) => {
                        if l.message == "process start" {
                            tail.lives += 1;
                            let mut l = l;
                            // The life it starts, for the event list (1: the first).
                            l.fields.insert("life".into(), tail.lives.into());
                            fresh.push(l);
                        } else {
                            fresh.push(l);
                        }
                    }
                    None if text.trim().is_empty() => {}
                    None => self.skip(format!(
                        "{}: a line that is not a log line (new line {})",
                        path.display(),
                        i + 1
                    )),
                }
            }
            self.logs.insert(name, tail);
        }
        // One batch in time order: files are read one after the other.
        fresh.sort_by(|a, b| {
            self.time_of(a)
                .total_cmp(&self.time_of(b))
                .then(a.wall_us.cmp(&b.wall_us))
        });
        for l in &fresh {
            self.take_line(l);
        }
    }

    /// A line's sim time. A process logs its start before the launcher's clock reaches it
    /// (no `sim_s`): its wall time on the run's clock places it (0 before power-on), so a
    /// restart is seen when it happened.
    fn time_of(&self, l: &LogLine) -> f64 {
        l.sim_s()
            .or_else(|| {
                let c = self.clock?;
                let us = l.wall_us.saturating_sub(c.epoch_unix_us) as f64;
                Some(us * c.speed / 1e6)
            })
            .unwrap_or(0.0)
    }

    /// Sorts one log line into the histories it belongs to.
    fn take_line(&mut self, l: &LogLine) {
        if l.kind() != "event" {
            return;
        }
        let t = self.time_of(l);
        let f = &l.fields;
        let node = l
            .name
            .parse::<ProcessName>()
            .ok()
            .and_then(|p| p.module_addr());
        let src = short_name(&l.name);
        let text_of = |k: &str| {
            f.get(k).and_then(|v| match v {
                Value::String(s) => Some(s.clone()),
                Value::Null => None,
                v => Some(v.to_string()),
            })
        };
        let hex = |k: &str| {
            f.get(k)
                .and_then(Value::as_u64)
                .map(|n| format!("{n:#04x}"))
                .unwrap_or_else(|| "?".into())
        };
        if l.message == "pose" && l.name == ProcessName::World.to_string() {
            let num = |k: &str| f.get(k).and_then(Value::as_f64);
            match (num("x"), num("y"), num("heading_deg")) {
                (Some(x), Some(y), Some(heading_deg)) => self.path.push(PoseSample {
                    // The world stamps the pose with the step it comes from.
                    t: num("sim_s").unwrap_or(t),
                    x,
                    y,
                    heading_deg,
                }),
                _ => self.skip(format!(
                    "world: a pose line without x, y, heading_deg at {t}s"
                )),
            }
            return;
        }
        if let Some(node) = node {
            let mut change = |key: &'static str, value: Value| {
                self.changes.push(Change {
                    t,
                    node,
                    key,
                    value,
                })
            };
            if let Some(d) = text_of("decision") {
                change("decision", d.into());
            }
            match l.message() {
                "vote" => change("vote", f.get("vote").cloned().unwrap_or(Value::Null)),
                "gait step" => {
                    if let Some(s) = f.get("step").and_then(Value::as_u64) {
                        change("step", s.into());
                    }
                }
                "ir received" => {
                    let byte = f.get("byte").and_then(Value::as_u64).unwrap_or(0) as u8;
                    change(
                        "ir",
                        serde_json::json!({
                            "port": f.get("port").and_then(Value::as_u64),
                            "byte": byte,
                            "name": bus::catalog::ir_command::describe(byte),
                        }),
                    );
                }
                "process start" => change("start", f.get("pid").cloned().unwrap_or(Value::Null)),
                "module down" => change("down", Value::Null),
                _ => {}
            }
        }
        let event = match l.message() {
            "peer joined" => Some(("membership", format!("{} joined", hex("peer")))),
            "peer left" => Some(("membership", format!("{} left", hex("peer")))),
            "coordinator changed" => Some((
                "coordinator",
                format!("coordinator {} -> {}", hex("from"), hex("to")),
            )),
            "decided" => Some((
                "decision",
                format!(
                    "decided {} ({} of {} agreeing)",
                    text_of("decision").unwrap_or_else(|| "?".into()),
                    text_of("agreeing").unwrap_or_else(|| "?".into()),
                    text_of("total").unwrap_or_else(|| "?".into()),
                ),
            )),
            "process start" => {
                let life = f.get("life").and_then(Value::as_u64).unwrap_or(1);
                if life > 1 {
                    Some(("restart", format!("restarted (life {life})")))
                } else {
                    Some(("process", "started".to_string()))
                }
            }
            "module down" | "wire down" | "submodule down" | "camera down" => {
                Some(("process", "stopped".to_string()))
            }
            "downloaded gait started" | "downloaded gait stopped" => {
                Some(("gait", l.message().to_string()))
            }
            "fault injected" => Some(("warn", format!("fault injected {}", fields_text(f)))),
            _ if matches!(l.level(), "WARN" | "ERROR") => {
                Some(("warn", format!("{} {}", l.message(), fields_text(f))))
            }
            _ => None,
        };
        if let Some((kind, text)) = event {
            // A happening several modules see has the same text from each: its key.
            let key = format!("{kind} {text}");
            self.events.push(Event {
                t,
                src,
                kind,
                text: text.trim_end().to_string(),
                key,
            });
        }
    }

    fn read_buses(&mut self) {
        // Candump stamps are sim time on the run's clock: nothing to place them by before it.
        let Some(clock) = self.clock else { return };
        for (bus, path) in self.dir.bus_logs() {
            let mut tail = self.buses.remove(&bus).unwrap_or_default();
            for text in read_new_lines(&path, &mut tail.offset) {
                let Ok((ts, _, frame)) = bus::candump::parse_line(&text) else {
                    if !text.trim().is_empty() {
                        self.skip(format!(
                            "{}: not a candump line: {text:.60}",
                            path.display()
                        ));
                    }
                    continue;
                };
                tail.frames += 1;
                let sec = crate::views::sim_of_candump(&clock, ts) as u64;
                match tail.sec {
                    None => tail.sec = Some(sec),
                    Some(cur) if sec > cur => {
                        self.bins.push(BusBin {
                            bus: bus.clone(),
                            sec: cur,
                            counts: std::mem::take(&mut tail.counts),
                        });
                        // Seconds without a frame (a cut bus, a dead wire) are zero, not gaps.
                        for s in (cur + 1)..sec.min(cur + 1 + MAX_GAP_BINS) {
                            self.bins.push(BusBin {
                                bus: bus.clone(),
                                sec: s,
                                counts: BTreeMap::new(),
                            });
                        }
                        tail.sec = Some(sec);
                    }
                    // A frame stamped before the second being counted (out of order by a
                    // little): it counts in the current one.
                    Some(_) => {}
                }
                *tail
                    .counts
                    .entry(crate::views::trace::class_name(frame.id()))
                    .or_insert(0) += 1;
            }
            self.buses.insert(bus, tail);
        }
    }

    /// Closes every bus's partial second (the run has ended: no frame comes after it).
    fn flush_bins(&mut self) {
        for (bus, tail) in self.buses.iter_mut() {
            if let Some(sec) = tail.sec
                && !tail.counts.is_empty()
            {
                self.bins.push(BusBin {
                    bus: bus.clone(),
                    sec,
                    counts: std::mem::take(&mut tail.counts),
                });
                tail.sec = Some(sec + 1);
            }
        }
    }

    fn read_now(&mut self, live: bool) -> Now {
        let mut skipped_files = Vec::new();
        let procs = match self.dir.processes() {
            Ok(p) => p.processes,
            Err(e) => {
                // A table being rewritten is atomic (renamed into place); a missing one is a
                // run that has not started its children yet.
                if !e.is_absent() {
                    skipped_files.push(e.to_string());
                }
                Vec::new()
            }
        };
        let summary = self.dir.summary().ok();
        let mut stats_of = |name: ProcessName| match self.dir.stats(name) {
            Ok(s) => Some(s),
            Err(e) if e.is_absent() => None,
            Err(e) => {
                skipped_files.push(e.to_string());
                None
            }
        };
        let world = stats_of(ProcessName::World);
        let mut modules = Vec::new();
        let mut processes = Vec::new();
        let mut module_drops = 0;
        let mut wire_stats: BTreeMap<u8, ProcessStats> = BTreeMap::new();
        let mut camera_sees: BTreeMap<u8, Vec<String>> = BTreeMap::new();
        // Per cluster: its controller's phase and the modules its discovery found.
        let mut controllers: BTreeMap<u8, (Option<String>, Vec<ModuleAddr>)> = BTreeMap::new();
        for p in &procs {
            let stats = stats_of(p.name);
            let observed = p.observed_state();
            let state = match observed {
                ProcessState::Running if p.restarts > 0 => "restarted",
                ProcessState::Running => "alive",
                ProcessState::Paused => "paused",
                ProcessState::Exited if p.last_exit.is_clean() => "stopped",
                ProcessState::Backoff | ProcessState::Exited => "dead",
            };
            // A stats file of an earlier life says nothing of this one's vote or decision.
            let current = stats
                .as_ref()
                .filter(|s| p.pid.is_none() || Some(s.pid) == p.pid);
            match p.name {
                ProcessName::Module(addr) => {
                    if let Some(s) = &stats {
                        module_drops += s.rx_dropped;
                    }
                    modules.push(ModuleNow {
                        node: addr,
                        state,
                        restarts: p.restarts,
                        vote: current.and_then(|s| s.vote.clone()),
                        decision: current.and_then(|s| s.decision.clone()),
                        gait_step: current.and_then(|s| s.gait_step),
                        virtual_id: current.and_then(|s| s.virtual_id),
                        coordinator: current.and_then(|s| s.coordinator),
                        live_nodes: current.map_or(0, |s| s.live_nodes.len()),
                        frames_tx: stats.as_ref().map_or(0, |s| s.frames_tx),
                        frames_rx: stats.as_ref().map_or(0, |s| s.frames_rx),
                    });
                }
                other => {
                    if let (ProcessName::Submodule(c), Some(sub)) =
                        (other, current.and_then(|s| s.submodule()))
                    {
                        let nodes = sub
                            .recognition
                            .last()
                            .map(|r| chain_back_to_front(&r.node_ids, &r.matrix))
                            .unwrap_or_default()
                            .into_iter()
                            // A cluster's controller sees its own segment, the cluster's index.
                            .map(|n| ModuleAddr::new(c, n))
                            .collect();
                        let phase = sub.sae.as_ref().map(|s| s.phase.clone());
                        controllers.insert(c, (phase, nodes));
                    }
                    if let Some(c) = stats.as_ref().and_then(|s| s.camera()) {
                        camera_sees.insert(
                            c.cluster,
                            c.seen
                                .iter()
                                .map(|&p| crate::views::pattern_name(p))
                                .collect(),
                        );
                    }
                    if let (ProcessName::Wire(seg), Some(s)) = (other, stats) {
                        wire_stats.insert(seg, s);
                    }
                    processes.push(ProcessNow {
                        name: other.to_string(),
                        short: short_name(&other.to_string()),
                        state,
                        restarts: p.restarts,
                    });
                }
            }
        }
        modules.sort_by_key(|m| m.node);
        let floor_stats = world.as_ref().and_then(|w| w.world()?.floor.clone());
        let shape = world.as_ref().and_then(|w| w.world()).map(|w| &w.shape);
        let mut layout = match &floor_stats {
            Some(f) if !f.layout.modules.is_empty() => Layout {
                modules: f.layout.modules.clone(),
                boards: f.layout.boards.clone(),
                jammer: f.layout.jammer.clone(),
                links: shape.map(|s| s.links.clone()).unwrap_or_default(),
                drawn: Vec::new(),
                from_world: true,
            },
            _ => Layout {
                // No floor to place them by: a row, in id order.
                modules: modules
                    .iter()
                    .enumerate()
                    .map(|(i, m)| BodyPlace {
                        node: m.node,
                        x: i as f64,
                        y: 0.0,
                        facing_deg: 90.0,
                        hanging: false,
                    })
                    .collect(),
                links: shape.map(|s| s.links.clone()).unwrap_or_default(),
                ..Default::default()
            },
        };
        layout.drawn = spread_hanging(&layout.modules, &layout.links);
        let stats_pose = floor_stats.as_ref().map(|f| PoseSample {
            t: world.as_ref().map_or(0.0, |w| w.sim_s),
            x: f.pose.x,
            y: f.pose.y,
            heading_deg: f.pose.heading_deg,
        });
        // The freshest pose: the last logged one or the stats file's, whichever is later.
        let pose = match (self.path.last().copied(), stats_pose) {
            (Some(a), Some(b)) => Some(if b.t > a.t { b } else { a }),
            (a, b) => a.or(b),
        };
        let fault_lines = self.dir.faults();
        let windows = faults::windows(&fault_lines)
            .into_iter()
            .map(|w| WindowItem {
                target: w.target,
                kind: w.kind,
                from_s: w.from_s,
                to_s: w.to_s,
            })
            .collect();
        let fault_items = fault_lines
            .into_iter()
            .map(|f| FaultItem {
                t: f.sim_s,
                command: faults::is_command(&f.kind),
                action: f.action,
                kind: f.kind,
                targets: f.targets,
                source: f.source,
            })
            .collect();
        let buses = self
            .buses
            .iter()
            .map(|(bus, tail)| {
                let wire = crate::views::segment_of_bus(bus).and_then(|s| wire_stats.get(&s));
                let counters = wire.and_then(|w| w.wire()).map(|w| &w.wire);
                BusNow {
                    bus: bus.clone(),
                    frames: tail.frames,
                    decode_errors: wire.map_or(0, |w| w.decode_errors)
                        + counters.map_or(0, |c| c.decode_errors),
                    crc_errors: counters.map_or(0, |c| c.crc_errors),
                    drops: wire.map_or(0, |w| w.rx_dropped) + module_drops,
                }
            })
            .collect();
        let sim_s = match (self.clock, live, &summary) {
            (Some(c), true, _) => Some(c.now().as_secs_f64()),
            (_, false, Some(s)) => Some(s.sim_seconds),
            // Finished without a summary (its launcher was killed): the last thing seen.
            _ => self
                .path
                .last()
                .map(|p| p.t)
                .into_iter()
                .chain(self.changes.last().map(|c| c.t))
                .chain(self.events.last().map(|e| e.t))
                .reduce(f64::max),
        };
        let sae = world
            .as_ref()
            .and_then(|w| w.world()?.sae.as_ref())
            .map(|sae| SaeNow {
                clusters: sae
                    .truth
                    .clusters
                    .iter()
                    .map(|c| ClusterNow {
                        index: c.index,
                        role: c.role.name(),
                        x: c.x,
                        y: c.y,
                        heading_deg: c.heading_deg,
                        sees: camera_sees.get(&c.index).cloned().unwrap_or_default(),
                        phase: controllers.get(&c.index).and_then(|(p, _)| p.clone()),
                        modules: controllers
                            .get(&c.index)
                            .map(|(_, n)| n.clone())
                            .unwrap_or_default(),
                        path: {
                            let mine: Vec<(f64, f64)> = sae
                                .truth
                                .path
                                .iter()
                                .filter(|p| p.cluster == c.index)
                                .map(|p| (p.x, p.y))
                                .collect();
                            mine[mine.len().saturating_sub(CLUSTER_PATH_POINTS)..].to_vec()
                        },
                    })
                    .collect(),
                docks: sae
                    .truth
                    .current_docks()
                    .map(|d| DockNow {
                        a: d.a,
                        b: d.b,
                        clusters: d.clusters,
                        since_s: d.sim_s,
                    })
                    .collect(),
                kicks: sae.truth.kicks.len(),
            });
        let path = self.dir.path();
        Now {
            run: RunInfo {
                name: path
                    .file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_else(|| path.display().to_string()),
                path: path.display().to_string(),
                scenario: summary
                    .as_ref()
                    .map(|s| s.scenario.clone())
                    .filter(|s| !s.is_empty())
                    .or_else(|| shape.map(|s| s.name.clone()).filter(|s| !s.is_empty())),
                live,
                sim_s,
                speed: self.clock.map(|c| c.speed),
            },
            layout,
            modules,
            processes,
            floor: FloorNow {
                pose,
                board_command: floor_stats.as_ref().and_then(|f| f.board_command.clone()),
                jammer: floor_stats.as_ref().and_then(|f| f.jammer.clone()),
            },
            faults: fault_items,
            windows,
            buses,
            sae,
            skipped: Skipped {
                lines: self.skipped_lines,
                files: skipped_files,
                last: self.last_skip.clone(),
            },
        }
    }

    /// The cursor of everything this model has now.
    pub fn cursor(&self) -> Cursor {
        Cursor {
            version: self.version,
            events: self.events.len(),
            path: self.path.len(),
            changes: self.changes.len(),
            bins: self.bins.len(),
        }
    }

    /// The cursor as the page gets it (`token:version:e:p:c:b`).
    pub fn cursor_text(&self) -> String {
        let c = self.cursor();
        format!(
            "{}:{}:{}:{}:{}:{}",
            self.token, c.version, c.events, c.path, c.changes, c.bins
        )
    }

    /// A cursor a page sent back, if it is one of this model's (else the page starts over).
    pub fn parse_cursor(&self, text: &str) -> Option<Cursor> {
        let mut parts = text.trim().split(':');
        if parts.next()? != self.token {
            return None;
        }
        let mut n = || parts.next()?.parse::<u64>().ok();
        let c = Cursor {
            version: n()?,
            events: n()? as usize,
            path: n()? as usize,
            changes: n()? as usize,
            bins: n()? as usize,
        };
        let have = self.cursor();
        // More than we have: not a cursor of this model's histories.
        (c.events <= have.events
            && c.path <= have.path
            && c.changes <= have.changes
            && c.bins <= have.bins
            && c.version <= have.version)
            .then_some(c)
    }

    /// The update that brings a page from `from` (none: nothing) to now.
    pub fn update(&self, from: Option<Cursor>) -> Update<'_> {
        let c = from.unwrap_or_default();
        Update {
            cursor: self.cursor_text(),
            full: from.is_none(),
            now: &self.now,
            events: Slice {
                from: c.events,
                items: &self.events[c.events..],
            },
            path: Slice {
                from: c.path,
                items: &self.path[c.path..],
            },
            changes: Slice {
                from: c.changes,
                items: &self.changes[c.changes..],
            },
            bins: Slice {
                from: c.bins,
                items: &self.bins[c.bins..],
            },
        }
    }
}

/// An event's fields as `key=value` words (node ids as they were logged).
fn fields_text(f: &serde_json::Map<String, Value>) -> String {
    f.iter()
        .filter(|(k, _)| k.as_str() != "sim_s")
        .map(|(k, v)| match v {
            Value::String(s) => format!("{k}={s}"),
            v => format!("{k}={v}"),
        })
        .collect::<Vec<_>>()
        .join(" ")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_discovered_chain_reads_from_its_back_to_the_end_whose_port_1_sees_its_neighbour() {
        // a1 -port 1-> a2 -> a3 -> a4: a1 is the front end (module 4), a4 the back.
        let ids = [0xa1, 0xa2, 0xa3, 0xa4];
        let m = vec![
            vec![0, 1, 0, 0],
            vec![7, 0, 1, 0],
            vec![0, 7, 0, 1],
            vec![0, 0, 7, 0],
        ];
        assert_eq!(chain_back_to_front(&ids, &m), vec![0xa4, 0xa3, 0xa2, 0xa1]);
        // A branch is no chain: the ids as they came.
        let star = vec![
            vec![0, 1, 3, 5],
            vec![7, 0, 0, 0],
            vec![7, 0, 0, 0],
            vec![7, 0, 0, 0],
        ];
        assert_eq!(chain_back_to_front(&ids, &star), ids.to_vec());
    }
    use crate::rundir::{ExitStatus, ProcessRow, ProcessesFile, Role};
    use bus::stats::{FloorLayout, FloorStats, PoseStats, RoleStats, WorldStats};
    use std::io::Write;
    use std::path::Path;

    const EPOCH_US: u64 = 1_700_000_000_000_000;

    fn row(name: ProcessName, pid: Option<u32>, restarts: u32, exit: ExitStatus) -> ProcessRow {
        ProcessRow {
            name,
            role: Role::of(name),
            pid,
            node_id: name.module_addr().map(|a| a.node),
            restarts,
            host: 0,
            remote: false,
            state: crate::rundir::ProcessState::Running,
            last_exit: exit,
        }
    }

    /// A run folder of a finished run (no launcher: a pid that is never a process): a wire,
    /// the world, modules 0x12 and 0x15, a clock, logs and one candump recording.
    fn fixture(dir: &Path) {
        let gone = Some(u32::MAX - 1);
        ProcessesFile {
            launcher_pid: u32::MAX - 1,
            prefix: "ckbot_test_".into(),
            agents: Vec::new(),
            processes: vec![
                row(ProcessName::Wire(0), gone, 0, ExitStatus::Exited(0)),
                row(ProcessName::World, gone, 0, ExitStatus::Exited(0)),
                // Stopped with the run; killed at the end (a signal is no clean end).
                row(ProcessName::module(0x12), gone, 0, ExitStatus::Exited(0)),
                row(ProcessName::module(0x15), gone, 1, ExitStatus::Signalled(9)),
            ],
        }
        .write_to(dir)
        .unwrap();
        let clock = SimClock {
            epoch_mono_ns: 0,
            epoch_unix_us: EPOCH_US,
            speed: 4.0,
        };
        std::fs::write(shell::clock_path(dir), serde_json::to_vec(&clock).unwrap()).unwrap();
        for d in ["logs", "bus", "stats"] {
            std::fs::create_dir_all(dir.join(d)).unwrap();
        }
        let world = ProcessStats {
            name: "world".into(),
            sim_s: 3.0,
            role: Some(RoleStats::World(WorldStats {
                floor: Some(FloorStats {
                    pose: PoseStats {
                        x: 0.5,
                        y: 0.0,
                        heading_deg: 0.0,
                    },
                    board_command: Some("walk".into()),
                    layout: FloorLayout {
                        modules: vec![
                            BodyPlace {
                                node: 0x12.into(),
                                x: 0.0,
                                y: 0.0,
                                facing_deg: 90.0,
                                hanging: false,
                            },
                            BodyPlace {
                                node: 0x15.into(),
                                x: 1.0,
                                y: 0.0,
                                facing_deg: 90.0,
                                hanging: false,
                            },
                        ],
                        boards: vec![BoardPlace {
                            name: "north".into(),
                            x: 0.0,
                            y: 5.0,
                        }],
                        jammer: None,
                    },
                    ..Default::default()
                }),
                ..Default::default()
            })),
            ..Default::default()
        };
        world
            .write_to(&dir.join("stats").join("world.json"))
            .unwrap();
        let line = |name: &str, sim_s: f64, level: &str, message: &str, fields: Value| {
            serde_json::json!({
                "wall_us": EPOCH_US + (sim_s * 250_000.0) as u64,
                "name": name, "kind": "event", "level": level, "target": "t",
                "message": message, "sim_s": sim_s, "fields": fields,
            })
            .to_string()
        };
        let w = [
            line(
                "world",
                0.0,
                "INFO",
                "process start",
                serde_json::json!({"pid": 1}),
            ),
            line(
                "world",
                1.0,
                "INFO",
                "pose",
                serde_json::json!({"sim_s": 1.0, "x": 0.0, "y": 0.0, "heading_deg": 0.0}),
            ),
            line(
                "world",
                2.0,
                "INFO",
                "pose",
                serde_json::json!({"sim_s": 2.0, "x": 0.25, "y": 0.0, "heading_deg": 0.0}),
            ),
            line(
                "world",
                3.0,
                "INFO",
                "pose",
                serde_json::json!({"sim_s": 3.0, "x": 0.5, "y": 0.0, "heading_deg": 0.0}),
            ),
        ];
        std::fs::write(dir.join("logs/world.jsonl"), w.join("\n") + "\n").unwrap();
        for (node, lives) in [(0x12u8, 1), (0x15, 2)] {
            let name = ProcessName::module(node).to_string();
            let mut l = Vec::new();
            for life in 0..lives {
                l.push(line(
                    &name,
                    life as f64 * 1.5,
                    "INFO",
                    "process start",
                    serde_json::json!({"pid": 100 + life}),
                ));
            }
            l.push(line(
                &name,
                1.0,
                "INFO",
                "peer joined",
                serde_json::json!({"peer": 0x12}),
            ));
            l.push(line(
                &name,
                2.0,
                "INFO",
                "vote",
                serde_json::json!({"vote": "walk"}),
            ));
            l.push(line(
                &name,
                2.1,
                "INFO",
                "decided",
                serde_json::json!({"decision": "walk", "agreeing": 2, "total": 2}),
            ));
            l.push(line(
                &name,
                2.5,
                "INFO",
                "gait step",
                serde_json::json!({"step": 3}),
            ));
            std::fs::write(dir.join(format!("logs/{name}.jsonl")), l.join("\n") + "\n").unwrap();
        }
        // Heartbeats (0x7xx) in seconds 0 and 1, a sensor frame in second 1.
        let frames = [
            (0.1, "712#05"),
            (0.2, "715#05"),
            (1.1, "712#05"),
            (1.5, "215#0102"),
        ];
        let text: String = frames
            .iter()
            .map(|(t, f)| {
                let us = EPOCH_US + (t * 1e6) as u64;
                format!("({}.{:06}) can0 {f}\n", us / 1_000_000, us % 1_000_000)
            })
            .collect();
        std::fs::write(dir.join("bus/can0.log"), text).unwrap();
    }

    fn model_of(dir: &Path) -> Model {
        let mut m = Model::new(&RunDir::open(dir).unwrap(), "tok");
        m.poll();
        m
    }

    #[test]
    fn a_finished_run_becomes_page_state() {
        let tmp = tempfile::tempdir().unwrap();
        fixture(tmp.path());
        let m = model_of(tmp.path());
        let now = &m.now;
        assert!(!now.run.live);
        assert!(now.layout.from_world);
        assert_eq!(now.layout.modules.len(), 2);
        assert_eq!(now.layout.drawn.len(), 2);
        assert_eq!(now.layout.boards[0].name, "north");
        assert_eq!(now.floor.board_command.as_deref(), Some("walk"));
        assert_eq!(
            now.modules.iter().map(|m| m.node).collect::<Vec<_>>(),
            [ModuleAddr::from(0x12), ModuleAddr::from(0x15)]
        );
        assert_eq!(
            (now.modules[0].state, now.modules[1].state),
            ("stopped", "dead"),
            "a finished run's modules are gone: cleanly, or by a signal"
        );
        assert_eq!(now.processes.len(), 2);
        // The path, in order, and the pose is its last point.
        assert_eq!(
            m.path.iter().map(|p| p.x).collect::<Vec<_>>(),
            [0.0, 0.25, 0.5]
        );
        assert_eq!(now.floor.pose.unwrap().x, 0.5);
        // Changes: a vote, a decision and a step per module, two lives of 0x15.
        let of = |node: u8, key: &str| {
            m.changes
                .iter()
                .filter(|c| c.node == ModuleAddr::from(node) && c.key == key)
                .count()
        };
        assert_eq!(
            (of(0x12, "vote"), of(0x12, "decision"), of(0x12, "step")),
            (1, 1, 1)
        );
        assert_eq!((of(0x12, "start"), of(0x15, "start")), (1, 2));
        // Events: joins, decisions and the restart of 0x15 (its second life).
        let kinds: Vec<&str> = m.events.iter().map(|e| e.kind).collect();
        assert!(
            kinds.contains(&"membership") && kinds.contains(&"decision"),
            "{kinds:?}"
        );
        assert_eq!(m.events.iter().filter(|e| e.kind == "restart").count(), 1);
        let d = m.events.iter().find(|e| e.kind == "decision").unwrap();
        assert_eq!(d.text, "decided walk (2 of 2 agreeing)");
        assert!(m.events.windows(2).all(|w| w[0].t <= w[1].t), "time order");
        // Bus bins: second 0 had two heartbeats, second 1 one heartbeat and one sensor frame
        // (closed because the run is over).
        assert_eq!(m.bins.len(), 2);
        assert_eq!(m.bins[0].counts.get("heartbeat"), Some(&2));
        assert_eq!(m.bins[1].counts.get("sensor"), Some(&1));
        assert_eq!(now.buses[0].frames, 4);
        assert_eq!(now.run.sim_s, Some(3.0), "no summary: the last thing seen");
        assert_eq!(now.skipped, Skipped::default());
    }

    #[test]
    fn updates_send_only_what_a_cursor_lacks() {
        let tmp = tempfile::tempdir().unwrap();
        fixture(tmp.path());
        let mut m = model_of(tmp.path());
        let full = m.update(None);
        assert!(full.full);
        assert_eq!(full.path.items.len(), 3);
        let cursor = m.parse_cursor(&full.cursor).expect("our own cursor");
        assert_eq!(cursor, m.cursor());
        // Nothing new: empty slices from where the page stands.
        let none = m.update(Some(cursor));
        assert!(!none.full && none.path.items.is_empty() && none.events.items.is_empty());
        assert_eq!(none.path.from, 3);
        // The world logs one more pose: the next poll sees it, the update carries it alone.
        let mut f = std::fs::OpenOptions::new()
            .append(true)
            .open(tmp.path().join("logs/world.jsonl"))
            .unwrap();
        let l = serde_json::json!({"wall_us": EPOCH_US + 1, "name": "world", "kind": "event",
            "level": "INFO", "message": "pose", "sim_s": 4.0,
            "fields": {"sim_s": 4.0, "x": 0.75, "y": 0.1, "heading_deg": 5.0}});
        writeln!(f, "{l}").unwrap();
        let v = m.version();
        assert!(m.poll());
        assert_eq!(m.version(), v + 1);
        let u = m.update(Some(cursor));
        assert_eq!((u.path.from, u.path.items.len()), (3, 1));
        assert_eq!(u.path.items[0].x, 0.75);
        assert!(!m.poll(), "nothing changed since");
        // A cursor of another server, or one past what we have, starts the page over.
        assert_eq!(m.parse_cursor("other:1:0:0:0:0"), None);
        assert_eq!(m.parse_cursor("tok:1:999:0:0:0"), None);
        assert_eq!(m.parse_cursor("garbage"), None);
        // The update is JSON the page reads.
        let json = serde_json::to_value(m.update(None)).unwrap();
        assert_eq!(json["path"]["items"].as_array().unwrap().len(), 4);
        assert_eq!(
            json["now"]["modules"][1]["node"], "0x15",
            "a module by its address"
        );
    }

    #[test]
    fn corrupt_files_and_lines_are_counted_not_fatal() {
        let tmp = tempfile::tempdir().unwrap();
        fixture(tmp.path());
        let dir = tmp.path();
        let mut f = std::fs::OpenOptions::new()
            .append(true)
            .open(dir.join("logs/world.jsonl"))
            .unwrap();
        writeln!(f, "{{\"wall_us\": 12, \"trunc").unwrap();
        writeln!(f, "\u{0}\u{1}garbage").unwrap();
        let l = serde_json::json!({"wall_us": EPOCH_US, "name": "world", "kind": "event",
            "level": "INFO", "message": "pose", "sim_s": 5.0, "fields": {"x": "far"}});
        writeln!(f, "{l}").unwrap();
        let mut b = std::fs::OpenOptions::new()
            .append(true)
            .open(dir.join("bus/can0.log"))
            .unwrap();
        writeln!(b, "(not a) candump line").unwrap();
        std::fs::write(dir.join("stats/module-0x12.json"), "{\"name\": 3").unwrap();
        let m = model_of(dir);
        assert_eq!(m.now.skipped.lines, 4, "{:?}", m.now.skipped);
        assert_eq!(m.now.skipped.files.len(), 1);
        assert!(
            m.now.skipped.files[0].contains("module-0x12.json"),
            "{:?}",
            m.now.skipped
        );
        assert!(m.now.skipped.last.as_deref().unwrap().contains("candump"));
        // What did parse is all there.
        assert_eq!(m.path.len(), 3);
        assert_eq!(m.now.buses[0].frames, 4);
        // A corrupt process table is named; the page still gets a (nearly empty) state.
        std::fs::write(dir.join("processes.json"), "[").unwrap();
        let m = model_of(dir);
        assert!(m.now.modules.is_empty());
        assert!(
            m.now
                .skipped
                .files
                .iter()
                .any(|f| f.contains("processes.json"))
        );
        assert!(serde_json::to_string(&m.update(None)).is_ok());
    }

    #[test]
    fn hanging_legs_are_drawn_spread_out() {
        let place = |node: u8, x, y, hanging| BodyPlace {
            node: node.into(),
            x,
            y,
            facing_deg: 90.0,
            hanging,
        };
        let link = |a: u8, b: u8| LinkStats {
            a: (a.into(), 3),
            b: (b.into(), 1),
        };
        // A torso module, a leg of two hanging to its left (a tenth apart as seen from
        // above, the second right under the first), a lone hanging module linked to nothing.
        let modules = [
            place(1, 0.0, 0.0, false),
            place(2, 0.0, 0.6, true),
            place(3, 0.0, 0.6, true),
            place(4, 5.0, 5.0, true),
        ];
        let d = spread_hanging(&modules, &[link(3, 2), link(1, 2)]);
        let at = |n: u8| {
            let p = d.iter().find(|p| p.node == ModuleAddr::from(n)).unwrap();
            ((p.x * 10.0).round() / 10.0, (p.y * 10.0).round() / 10.0)
        };
        assert_eq!(d.len(), 4);
        assert_eq!(at(1), (0.0, 0.0), "standing modules stay");
        assert_eq!(at(2), (0.0, DRAWN_STEP));
        assert_eq!(at(3), (0.0, 2.0 * DRAWN_STEP), "the leg keeps its way");
        assert_eq!(
            at(4),
            (5.0, 5.0),
            "linked to nothing: where the world has it"
        );
    }

    #[test]
    fn an_empty_folder_is_an_empty_page() {
        let tmp = tempfile::tempdir().unwrap();
        let m = model_of(tmp.path());
        assert!(!m.now.run.live);
        assert!(m.now.modules.is_empty() && m.path.is_empty() && m.bins.is_empty());
        assert_eq!(
            m.now.skipped,
            Skipped::default(),
            "absent files are not corrupt ones"
        );
    }

    #[test]
    fn a_clock_jump_fills_a_bounded_number_of_empty_seconds() {
        let tmp = tempfile::tempdir().unwrap();
        fixture(tmp.path());
        let mut b = std::fs::OpenOptions::new()
            .append(true)
            .open(tmp.path().join("bus/can0.log"))
            .unwrap();
        // A frame stamped a year later.
        let us = EPOCH_US + 365 * 86_400 * 1_000_000;
        writeln!(b, "({}.{:06}) can0 712#05", us / 1_000_000, us % 1_000_000).unwrap();
        let m = model_of(tmp.path());
        assert!(m.bins.len() as u64 <= 3 + MAX_GAP_BINS, "{}", m.bins.len());
    }
}
