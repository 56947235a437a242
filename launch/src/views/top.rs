//! `ckbot top`: a live view of a run (ratatui).
//!
//! A row per process: role, node id, virtual id, state (running, paused, exited), heartbeat age
//! (sim seconds since its last heartbeat on the bus), CPU %, restarts, and for modules the
//! `vote`, `decision` and `gait_step` of its stats file when it has them (`-` otherwise), its
//! frames, losses and decode errors, and the faults active on it. Below: per bus frames/s,
//! frames, drops, decode and CRC errors; then the active faults of the run.
//!
//! Sources, all through [`crate::rundir::RunDir`]: `processes.json` (pids, restarts),
//! `stats/<name>.json` (rewritten every second by each process), `/proc/<pid>/stat` (state,
//! CPU), the tail of `bus/<bus>.log` (heartbeats, traffic), `faults.jsonl` (the launcher's
//! timeline and this view's own actions).
//!
//! The status line at the top says, per CAN segment, whether its live modules agree on
//! membership, or which modules hold which list (a split swarm shows here, not only at the
//! end); a finished run shows the summary's verdict at the end. A module's segment is the bus
//! its heartbeats are recorded on.
//!
//! A self-reassembly run (chapter 5) adds a panel below the table: a row per cluster with its
//! role, the controller's fig 5.7 phase and since when, its docked ports, docking attempts
//! (failed ones too), the camera's LED pattern and what it sees now (from the camera's
//! stats, with distance and bearing from the last `Sighting` frame on the cluster's bus: the
//! camera's stats carry only the patterns), and the cluster's pose in the world's truth;
//! under it the docks that hold (faces `0xa1:3-0xb2:5`) and the kicks. The module table
//! stays as it is.
//!
//! Keys: Up/Down (or j) select, `k` kill, `p` pause (SIGSTOP), `c` resume (SIGCONT),
//! `r` restart, `q` quit. `k` and `r` ask the launcher (a request in `<run>/requests/`, as
//! `ckbot chaos restart` does), since only it owns its children: `k` kills the process and the
//! supervisor holds it dead (an operator's kill is deliberate, not a failure to restart from);
//! `r` kills it if it runs and starts it again with the same identity, whatever its restart
//! policy. The launcher records both in `faults`. Without a terminal (or with `--json`) it
//! prints one snapshot and exits.

use std::collections::{BTreeMap, HashMap, VecDeque};
use std::io::IsTerminal;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use bus::ProcessName;
use bus::stats::ProcessStats;
use clap::Args;

use crate::rundir::{ProcessState, RunDir};
use crate::signal::Signal;

#[derive(Args, Debug, Clone)]
pub struct TopArgs {
    /// Run folder (default: the newest under runs/).
    #[arg(long)]
    pub run_dir: Option<PathBuf>,
    /// Print one snapshot as JSON and exit.
    #[arg(long)]
    pub json: bool,
    /// Refresh period in milliseconds.
    #[arg(long, default_value_t = 500)]
    pub refresh_ms: u64,
}

/// One row of the process table.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct Row {
    pub name: String,
    pub role: String,
    pub pid: Option<u32>,
    /// Its pid is of another machine (`ckbot host --connect`): signals go through the launcher.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub remote: bool,
    pub node_id: Option<u8>,
    pub virtual_id: Option<u8>,
    pub state: String,
    pub heartbeat_age_s: Option<f64>,
    pub cpu_percent: Option<f64>,
    pub restarts: u64,
    pub vote: Option<String>,
    pub decision: Option<String>,
    pub gait_step: Option<String>,
    pub frames_tx: u64,
    pub frames_rx: u64,
    pub rx_dropped: u64,
    pub decode_errors: u64,
    pub faults: Vec<String>,
}

#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct BusRow {
    pub bus: String,
    pub frames_per_s: f64,
    pub frames: u64,
    pub drops: u64,
    pub decode_errors: u64,
    pub crc_errors: Option<u64>,
}

#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct Snapshot {
    pub run_dir: String,
    pub live: bool,
    pub sim_s: Option<f64>,
    pub speed: Option<f64>,
    pub processes: Vec<Row>,
    pub buses: Vec<BusRow>,
    pub active_faults: Vec<String>,
    /// Per bus: its modules' membership now (a finished run: at its end).
    pub membership: Vec<BusMembership>,
    /// The self-reassembly clusters, docks and kicks (`null` for a run without SAE).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sae: Option<SaeView>,
}

/// One SAE cluster: its controller, its camera and its truth.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct SaeCluster {
    pub cluster: u8,
    pub role: String,
    /// The controller's phase now and the sim time it entered it.
    pub phase: Option<String>,
    pub since_s: Option<f64>,
    pub docked_ports: Vec<u8>,
    pub attempts: Option<u64>,
    pub failed_attempts: Option<u64>,
    pub docks_confirmed: Option<u64>,
    /// The LED pattern its camera box shows.
    pub led: Option<u8>,
    /// What the camera sees: `left leg 0.43 m -21.5 deg` (distance and bearing when a
    /// sighting of it was on the bus), else the pattern's name.
    pub sees: Vec<String>,
    pub tracks: Option<usize>,
    /// `x, y` in metres and heading in degrees, from the world's truth.
    pub pose: Option<(f64, f64, f64)>,
}

/// What the SAE panel shows.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct SaeView {
    pub clusters: Vec<SaeCluster>,
    /// The docks that hold: `0xa1:3-0xb2:5 torso-left since 12.3s`.
    pub docks: Vec<String>,
    /// `12.0s x1.00` per kick.
    pub kicks: Vec<String>,
    pub stood_s: Option<f64>,
    pub walked_m: f64,
}

/// The last sighting of one pattern on a cluster's bus: candump time, distance, bearing.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BusSighting {
    pub ts: u64,
    pub distance_mm: u16,
    pub bearing_cdeg: i16,
}

/// What the SAE panel is built from, gathered per refresh (or by hand in a test).
#[derive(Default)]
pub struct SaeSources<'a> {
    pub truth: Option<&'a bus::sae::SaeTruth>,
    pub controllers: BTreeMap<u8, &'a bus::stats::SaeControllerStats>,
    pub cameras: BTreeMap<u8, &'a bus::stats::CameraStats>,
    /// Per cluster, per pattern: the last sighting on its bus not followed by a `Lost`.
    pub sightings: BTreeMap<u8, BTreeMap<u8, BusSighting>>,
}

/// The faces of a dock as the views write them: `0xa1:3-0xb2:5` (chapter 5's clusters have
/// node ids of their own, so the id names the module).
pub fn dock_faces(d: &bus::sae::DockRecord) -> String {
    format!(
        "{:#04x}:{}-{:#04x}:{}",
        d.a.0.node, d.a.1, d.b.0.node, d.b.1
    )
}

fn role_of_cluster(c: u8) -> String {
    bus::sae::Role::of_index(c)
        .map(|r| r.name().to_string())
        .unwrap_or_else(|| format!("cluster {c}"))
}

fn counter(v: &serde_json::Value, key: &str) -> Option<u64> {
    v.get(key).and_then(serde_json::Value::as_u64)
}

/// The SAE panel from its sources: `None` when the run has no SAE cluster at all.
pub fn sae_view(src: &SaeSources) -> Option<SaeView> {
    let mut ids: std::collections::BTreeSet<u8> = src.controllers.keys().copied().collect();
    ids.extend(src.cameras.keys().copied());
    if let Some(t) = src.truth {
        ids.extend(t.clusters.iter().map(|c| c.index));
    }
    if ids.is_empty() && src.truth.is_none() {
        return None;
    }
    let clusters = ids
        .into_iter()
        .map(|c| {
            let ctl = src.controllers.get(&c);
            let cam = src.cameras.get(&c);
            let truth = src
                .truth
                .and_then(|t| t.clusters.iter().find(|k| k.index == c));
            // The phase entered last: the newest phase event of any life of the controller.
            let since_s = ctl.and_then(|s| {
                s.events
                    .iter()
                    .rev()
                    .find(|e| e.get("event").and_then(|v| v.as_str()) == Some("phase"))
                    .and_then(|e| e.get("sim_s")?.as_f64())
            });
            let seen = src.sightings.get(&c);
            let sees = match cam {
                Some(cam) => cam
                    .seen
                    .iter()
                    .map(|p| describe_seen(*p, seen.and_then(|s| s.get(p))))
                    .collect(),
                // No camera stats (yet): what its bus says it sees.
                None => seen
                    .map(|s| s.iter().map(|(p, b)| describe_seen(*p, Some(b))).collect())
                    .unwrap_or_default(),
            };
            SaeCluster {
                cluster: c,
                role: ctl
                    .map(|s| s.role.clone())
                    .filter(|r| !r.is_empty())
                    .or_else(|| truth.map(|t| t.role.name().to_string()))
                    .unwrap_or_else(|| role_of_cluster(c)),
                phase: ctl.map(|s| s.phase.clone()),
                since_s,
                docked_ports: ctl.map(|s| s.docked_ports.clone()).unwrap_or_default(),
                attempts: ctl.and_then(|s| counter(&s.counters, "attempts")),
                failed_attempts: ctl.and_then(|s| counter(&s.counters, "failed_attempts")),
                docks_confirmed: ctl.and_then(|s| counter(&s.counters, "docks_confirmed")),
                led: cam.map(|c| c.led),
                sees,
                tracks: cam.map(|c| c.tracks),
                pose: truth.map(|t| (t.x, t.y, t.heading_deg)),
            }
        })
        .collect();
    let (docks, kicks, stood_s, walked_m) = match src.truth {
        Some(t) => (
            t.current_docks()
                .map(|d| {
                    format!(
                        "{} {}-{} since {:.1}s",
                        dock_faces(d),
                        role_of_cluster(d.clusters.0),
                        role_of_cluster(d.clusters.1),
                        d.sim_s
                    )
                })
                .collect(),
            t.kicks
                .iter()
                .map(|(s, k)| format!("{s:.1}s x{k:.2}"))
                .collect(),
            t.stood_s,
            t.walked_m,
        ),
        None => Default::default(),
    };
    Some(SaeView {
        clusters,
        docks,
        kicks,
        stood_s,
        walked_m,
    })
}

fn describe_seen(pattern: u8, at: Option<&BusSighting>) -> String {
    let name = super::pattern_name(pattern);
    match at {
        Some(s) if s.distance_mm == bus::catalog::sensor_op::DISTANCE_FAR => {
            format!("{name} far {:.1} deg", s.bearing_cdeg as f64 / 100.0)
        }
        Some(s) => format!(
            "{name} {:.2} m {:.1} deg",
            s.distance_mm as f64 / 1000.0,
            s.bearing_cdeg as f64 / 100.0
        ),
        None => name,
    }
}

const SAE_HEADERS: [&str; 9] = [
    "CLUSTER", "ROLE", "PHASE", "SINCE", "DOCKED", "ATTEMPTS", "LED", "SEES", "POSE",
];

fn sae_cells(c: &SaeCluster) -> Vec<String> {
    let ports = if c.docked_ports.is_empty() {
        "-".to_string()
    } else {
        c.docked_ports
            .iter()
            .map(|p| format!("p{p}"))
            .collect::<Vec<_>>()
            .join(",")
    };
    let attempts = match (c.attempts, c.failed_attempts) {
        (Some(a), Some(f)) => format!("{a} ({f} failed)"),
        (Some(a), None) => a.to_string(),
        _ => "-".into(),
    };
    let sees = match (c.sees.is_empty(), c.tracks) {
        (true, Some(t)) if t > 0 => format!("{t} undecoded tracks"),
        (true, _) => "nothing".into(),
        (false, _) => c.sees.join("; "),
    };
    vec![
        c.cluster.to_string(),
        c.role.clone(),
        opt(&c.phase),
        c.since_s
            .map(|t| format!("{t:.1}s"))
            .unwrap_or_else(|| "-".into()),
        ports,
        attempts,
        c.led
            .map(|p| format!("{p:#010b} {}", super::pattern_name(p)))
            .unwrap_or_else(|| "-".into()),
        sees,
        c.pose
            .map(|(x, y, h)| format!("({x:.2}, {y:.2}) m {h:.0} deg"))
            .unwrap_or_else(|| "-".into()),
    ]
}

/// The SAE panel as aligned text lines: the cluster table, then docks and kicks. The plain
/// snapshot prints them and the TUI draws them, so a test of these is a test of both.
pub fn sae_lines(v: &SaeView) -> Vec<String> {
    let rows: Vec<Vec<String>> = v.clusters.iter().map(sae_cells).collect();
    let mut out = aligned(&SAE_HEADERS, &rows);
    let list = |l: &[String]| {
        if l.is_empty() {
            "none".to_string()
        } else {
            l.join("; ")
        }
    };
    out.push(format!("docks holding: {}", list(&v.docks)));
    let mut kicks = format!("kicks: {}", list(&v.kicks));
    if let Some(s) = v.stood_s {
        kicks.push_str(&format!(
            "  stood up at {s:.1}s, walked {:.2} m",
            v.walked_m
        ));
    }
    out.push(kicks);
    out
}

/// Left-aligned columns, a space apart, the header first.
fn aligned(headers: &[&str], rows: &[Vec<String>]) -> Vec<String> {
    let mut widths: Vec<usize> = headers.iter().map(|h| h.len()).collect();
    for r in rows {
        for (i, c) in r.iter().enumerate() {
            widths[i] = widths[i].max(c.chars().count());
        }
    }
    let line = |cells: &[String]| {
        cells
            .iter()
            .enumerate()
            .map(|(i, c)| format!("{c:<w$}", w = widths[i]))
            .collect::<Vec<_>>()
            .join(" ")
            .trim_end()
            .to_string()
    };
    let mut out = vec![line(
        &headers.iter().map(|h| h.to_string()).collect::<Vec<_>>(),
    )];
    out.extend(rows.iter().map(|r| line(r)));
    out
}

/// A bus's live modules and the membership list each holds (`None`: none written yet).
type BusLists = (Vec<u8>, Vec<(u8, Option<Vec<u8>>)>);

/// One bus's membership as the status line shows it.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct BusMembership {
    pub bus: String,
    pub agreed: bool,
    /// In words and hex ids: `agreed (4)`, or who holds which list.
    pub text: String,
}

#[derive(Default)]
struct BusTail {
    offset: u64,
    frames: u64,
    /// Candump timestamps of the last second of frames.
    recent: VecDeque<u64>,
    last_ts: u64,
}

/// What the view keeps between refreshes.
pub struct Model {
    dir: RunDir,
    tails: BTreeMap<String, BusTail>,
    last_heartbeat: HashMap<bus::ModuleAddr, u64>,
    /// The bus each module's heartbeats are recorded on: its segment.
    bus_of_node: BTreeMap<bus::ModuleAddr, String>,
    cpu_prev: HashMap<u32, (u64, Instant)>,
    clk_tck: f64,
    /// SAE runs: per bus, the last camera sighting of each pattern (`Lost` removes it).
    sightings: BTreeMap<String, BTreeMap<u8, BusSighting>>,
}

/// What a robot process is doing when it has no IR decision: the controller's phase and
/// last recognised shape, a module's downloaded gait or that it is unplugged (the role parts
/// of the stats).
fn robot_state(stats: &ProcessStats) -> Option<String> {
    if let Some(sub) = stats.submodule() {
        let entries = serde_json::to_value(&sub.recognition).ok();
        let shape = super::shape::Recognition::list(entries.as_ref())
            .last()
            .map(|r| r.outcome());
        return Some(match shape {
            Some(s) => format!("{s} ({})", sub.phase),
            None => sub.phase.clone(),
        });
    }
    let module = stats.module()?;
    if !module.powered {
        return Some("unplugged".into());
    }
    let gait = module.gait.as_ref()?;
    gait.playing.then(|| format!("gait {}", gait.number))
}

fn cpu_ticks(pid: u32) -> Option<(char, u64)> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let state = crate::rundir::state_of_stat(&stat)?;
    let rest: Vec<&str> = stat.rsplit(')').next()?.split_whitespace().collect();
    let utime: u64 = rest.get(11)?.parse().ok()?;
    let stime: u64 = rest.get(12)?.parse().ok()?;
    Some((state, utime + stime))
}

impl Model {
    pub fn new(dir: &RunDir) -> Self {
        // SAFETY: sysconf only reads a constant of the system.
        let tck = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
        Model {
            dir: dir.clone(),
            tails: BTreeMap::new(),
            last_heartbeat: HashMap::new(),
            bus_of_node: BTreeMap::new(),
            cpu_prev: HashMap::new(),
            clk_tck: if tck > 0 { tck as f64 } else { 100.0 },
            sightings: BTreeMap::new(),
        }
    }

    fn read_buses(&mut self) {
        for (name, path) in self.dir.bus_logs() {
            let tail = self.tails.entry(name.clone()).or_default();
            for line in super::read_new_lines(&path, &mut tail.offset) {
                if let Ok((ts, _, frame)) = bus::candump::parse_line(&line) {
                    tail.frames += 1;
                    tail.recent.push_back(ts);
                    tail.last_ts = tail.last_ts.max(ts);
                    let class = bus::catalog::class_of(frame.id());
                    if class == bus::catalog::class::HEARTBEAT {
                        // Node ids are a segment's: the bus says which.
                        let segment = super::segment_of_bus(&name).unwrap_or(0);
                        let node = bus::ModuleAddr::new(segment, (frame.id() & 0xFF) as u8);
                        self.last_heartbeat.insert(node, ts);
                        self.bus_of_node.insert(node, name.clone());
                    } else if class == bus::catalog::class::SENSOR {
                        // The camera's stats say which patterns it sees, not where: the
                        // distance and bearing are in its sighting frames.
                        use bus::catalog::Message;
                        match Message::from_frame(&frame) {
                            Ok(Message::Sighting {
                                pattern,
                                distance_mm,
                                bearing_cdeg,
                                ..
                            }) => {
                                self.sightings.entry(name.clone()).or_default().insert(
                                    pattern,
                                    BusSighting {
                                        ts,
                                        distance_mm,
                                        bearing_cdeg,
                                    },
                                );
                            }
                            Ok(Message::Lost { pattern, .. }) => {
                                if let Some(m) = self.sightings.get_mut(&name) {
                                    m.remove(&pattern);
                                }
                            }
                            _ => {}
                        }
                    }
                }
            }
        }
    }

    /// Reads every source once and builds the view.
    pub fn snapshot(&mut self) -> Snapshot {
        self.read_buses();
        let clock = self.dir.clock().ok();
        let live = self.dir.is_live();
        let bus_now = self.tails.values().map(|t| t.last_ts).max().unwrap_or(0);
        // "Now" on the candump clock: the sim clock while live, the last frame afterwards.
        let now_us = match (clock, live) {
            (Some(c), true) => c.unix_us_at(c.now()),
            _ => bus_now,
        };
        let sim_s = clock.map(|c| super::sim_of_candump(&c, now_us));
        let faults = self.dir.faults();
        let active: Vec<super::faults::Window> = super::faults::windows(&faults)
            .into_iter()
            .filter(|w| w.to_s.is_none())
            .collect();
        // A table being rewritten or not there yet shows no rows for one refresh.
        let procs = self
            .dir
            .processes()
            .map(|p| p.processes)
            .unwrap_or_default();
        let mut rows = Vec::new();
        let mut module_drops = 0;
        // Stats of the SAE panel's processes, kept past the row loop.
        let mut sae_stats: Vec<(ProcessName, ProcessStats)> = Vec::new();
        // Per bus: its live modules and the list each holds.
        let mut lists: BTreeMap<String, BusLists> = self
            .tails
            .keys()
            .map(|b| (b.clone(), Default::default()))
            .collect();
        for p in procs {
            let name = p.name.to_string();
            let stats = self.dir.stats(p.name).unwrap_or_default();
            let state = p.observed_state();
            let sae_part = match p.name {
                ProcessName::World => stats.world().is_some_and(|w| w.sae.is_some()),
                ProcessName::Submodule(_) => stats.submodule().is_some_and(|s| s.sae.is_some()),
                ProcessName::Camera(_) => stats.camera().is_some(),
                _ => false,
            };
            if sae_part {
                sae_stats.push((p.name, stats.clone()));
            }
            if let Some(addr) = p.name.module_addr()
                && state == ProcessState::Running
                && robot_state(&stats).as_deref() != Some("unplugged")
                && let Some(bus) = self.bus_of_node.get(&addr)
            {
                let (alive, held) = lists.entry(bus.clone()).or_default();
                alive.push(addr.node);
                // A stats file of an earlier life is no list of this one.
                let list = (Some(stats.pid) == p.pid).then(|| stats.live_nodes.clone());
                held.push((addr.node, list));
            }
            // A process of another machine (`ckbot host --connect`) is not in this /proc.
            let local_pid = p.pid.filter(|_| !p.remote);
            let cpu = match local_pid.and_then(|pid| cpu_ticks(pid).map(|c| (pid, c))) {
                Some((pid, (st, ticks))) if st != 'Z' => {
                    let now = Instant::now();
                    let cpu = self.cpu_prev.get(&pid).map(|(t0, i0)| {
                        let dt = now.duration_since(*i0).as_secs_f64().max(1e-3);
                        (ticks.saturating_sub(*t0) as f64 / self.clk_tck) / dt * 100.0
                    });
                    self.cpu_prev.insert(pid, (ticks, now));
                    cpu
                }
                _ => None,
            };
            let heartbeat_age_s = p
                .name
                .module_addr()
                .and_then(|n| self.last_heartbeat.get(&n))
                .map(|ts| now_us.saturating_sub(*ts) as f64 / 1e6);
            if p.node_id.is_some() {
                module_drops += stats.rx_dropped;
            }
            rows.push(Row {
                role: p.role.to_string(),
                pid: p.pid,
                remote: p.remote,
                node_id: p.node_id,
                virtual_id: stats.virtual_id,
                // Paused by a signal is "paused" here whoever sent it (`/proc` state T).
                state: match state {
                    ProcessState::Backoff => ProcessState::Exited,
                    s => s,
                }
                .to_string(),
                heartbeat_age_s,
                cpu_percent: cpu,
                restarts: p.restarts.into(),
                vote: stats.vote.clone(),
                decision: stats.decision.clone().or_else(|| robot_state(&stats)),
                gait_step: stats.gait_step.map(|g| g.to_string()),
                frames_tx: stats.frames_tx,
                frames_rx: stats.frames_rx,
                rx_dropped: stats.rx_dropped,
                decode_errors: stats.decode_errors,
                faults: active
                    .iter()
                    .filter(|w| w.target == name)
                    .map(|w| w.kind.clone())
                    .collect(),
                name,
            });
        }
        let mut buses = Vec::new();
        for (name, tail) in self.tails.iter_mut() {
            while tail
                .recent
                .front()
                .is_some_and(|ts| *ts + 1_000_000 < now_us)
            {
                tail.recent.pop_front();
            }
            let wire = super::segment_of_bus(name)
                .and_then(|seg| self.dir.stats(ProcessName::Wire(seg)).ok())
                .unwrap_or_default();
            // The wire's own counters are in the wire's part of its stats.
            let w = wire.wire().map(|w| &w.wire);
            // Frames per sim second, over the last sim second.
            let rate = if live { tail.recent.len() as f64 } else { 0.0 };
            buses.push(BusRow {
                bus: name.clone(),
                frames_per_s: rate,
                frames: tail.frames,
                drops: wire.rx_dropped + module_drops,
                decode_errors: wire.decode_errors + w.map_or(0, |w| w.decode_errors),
                crc_errors: w.map(|w| w.crc_errors),
            });
        }
        let membership = if live {
            lists
                .into_iter()
                .map(|(bus, (alive, held))| {
                    let judged = crate::summary::judge(&alive, &held);
                    let text = match &judged {
                        crate::summary::Membership::Agreed(ids) => {
                            format!("agreed ({})", ids.len())
                        }
                        m => crate::summary::describe_views(&m.views()),
                    };
                    BusMembership {
                        bus,
                        agreed: judged.is_agreed(),
                        text,
                    }
                })
                .collect()
        } else {
            // Finished: the supervisor's verdict at the end.
            self.dir
                .summary()
                .map(|s| {
                    s.segments
                        .iter()
                        .map(|g| BusMembership {
                            bus: g.bus.clone(),
                            agreed: g.agreed_at_end,
                            text: if g.agreed_at_end {
                                format!("agreed at the end ({})", g.modules.len())
                            } else {
                                format!(
                                    "{} at the end: {}",
                                    if g.split_at_end { "split" } else { "settling" },
                                    crate::summary::describe_views(&g.views_at_end)
                                )
                            },
                        })
                        .collect()
                })
                .unwrap_or_default()
        };
        let mut src = SaeSources::default();
        for (name, stats) in &sae_stats {
            match name {
                ProcessName::World => {
                    src.truth = stats.world().and_then(|w| w.sae.as_ref()).map(|f| &f.truth)
                }
                ProcessName::Submodule(c) => {
                    if let Some(sae) = stats.submodule().and_then(|s| s.sae.as_ref()) {
                        src.controllers.insert(*c, sae);
                    }
                }
                ProcessName::Camera(c) => {
                    if let Some(cam) = stats.camera() {
                        src.cameras.insert(*c, cam);
                    }
                }
                _ => {}
            }
        }
        // A cluster's camera is on its own segment: cluster c on can<c>.
        for (bus, seen) in &self.sightings {
            if let Some(seg) = super::segment_of_bus(bus) {
                src.sightings.insert(seg, seen.clone());
            }
        }
        let sae = sae_view(&src);
        Snapshot {
            sae,
            membership,
            run_dir: self.dir.path().display().to_string(),
            live,
            sim_s,
            speed: clock.map(|c| c.speed),
            processes: rows,
            buses,
            active_faults: active
                .iter()
                .map(|w| format!("{} {} since {:.1}s", w.kind, w.target, w.from_s))
                .collect(),
        }
    }
}

pub fn run(args: &TopArgs) -> anyhow::Result<i32> {
    let dir = match super::run_dir(&args.run_dir, "top") {
        Ok(d) => d,
        Err(e) => return super::bad_input(e),
    };
    if let Err(e) = dir.processes() {
        return super::bad_input(format!("ckbot top: {e}"));
    }
    let mut model = Model::new(&dir);
    if args.json || !std::io::stdout().is_terminal() {
        // A second look a moment later gives CPU figures.
        let _ = model.snapshot();
        std::thread::sleep(Duration::from_millis(200));
        let snap = model.snapshot();
        if args.json {
            println!("{}", serde_json::to_string(&snap)?);
        } else {
            print_plain(&snap);
        }
        return Ok(0);
    }
    tui::run(model, Duration::from_millis(args.refresh_ms.max(50)))
}

fn opt<T: std::fmt::Display>(v: &Option<T>) -> String {
    v.as_ref()
        .map(|v| v.to_string())
        .unwrap_or_else(|| "-".into())
}

fn cells(r: &Row) -> Vec<String> {
    vec![
        r.name.clone(),
        r.role.clone(),
        opt(&r.pid),
        r.node_id
            .map(|n| format!("{n:#04x}"))
            .unwrap_or_else(|| "-".into()),
        opt(&r.virtual_id),
        r.state.clone(),
        r.heartbeat_age_s
            .map(|a| format!("{a:.1}s"))
            .unwrap_or_else(|| "-".into()),
        r.cpu_percent
            .map(|c| format!("{c:.1}"))
            .unwrap_or_else(|| "-".into()),
        r.restarts.to_string(),
        opt(&r.vote),
        opt(&r.decision),
        opt(&r.gait_step),
        r.frames_tx.to_string(),
        r.frames_rx.to_string(),
        r.rx_dropped.to_string(),
        r.decode_errors.to_string(),
        if r.faults.is_empty() {
            "-".into()
        } else {
            r.faults.join(",")
        },
    ]
}

const HEADERS: [&str; 17] = [
    "NAME", "ROLE", "PID", "NODE", "VID", "STATE", "HB AGE", "CPU%", "RST", "VOTE", "DECISION",
    "GAIT", "TX", "RX", "DROP", "DECERR", "FAULTS",
];

fn bus_cells(b: &BusRow) -> String {
    format!(
        "{}: {:.0} frames/s, {} frames, {} drops, {} decode errors, {} CRC errors",
        b.bus,
        b.frames_per_s,
        b.frames,
        b.drops,
        b.decode_errors,
        opt(&b.crc_errors)
    )
}

fn header_line(s: &Snapshot) -> String {
    let membership = if s.membership.is_empty() {
        "-".to_string()
    } else {
        s.membership
            .iter()
            .map(|m| format!("{} {}", m.bus, m.text))
            .collect::<Vec<_>>()
            .join(" | ")
    };
    format!(
        "run {}  {}  sim {}  speed {}  membership {membership}",
        s.run_dir,
        if s.live { "LIVE" } else { "finished" },
        s.sim_s
            .map(|t| format!("{t:.1}s"))
            .unwrap_or_else(|| "-".into()),
        opt(&s.speed)
    )
}

fn print_plain(s: &Snapshot) {
    for l in plain_lines(s) {
        println!("{l}");
    }
}

/// The plain snapshot, line by line: header, process table, SAE panel, buses, faults.
pub fn plain_lines(s: &Snapshot) -> Vec<String> {
    let mut out = vec![header_line(s)];
    let rows: Vec<Vec<String>> = s.processes.iter().map(cells).collect();
    out.extend(aligned(&HEADERS, &rows));
    if let Some(v) = &s.sae {
        out.push("self-reassembly:".into());
        out.extend(sae_lines(v).into_iter().map(|l| format!("  {l}")));
    }
    for b in &s.buses {
        out.push(bus_cells(b));
    }
    out.push(format!(
        "active faults: {}",
        if s.active_faults.is_empty() {
            "none".to_string()
        } else {
            s.active_faults.join("; ")
        }
    ));
    out
}

/// Pauses or resumes a process of the run and records it in `faults.jsonl`; kills and
/// restarts go through the launcher.
fn act(dir: &RunDir, row: &Row, key: char, sim_s: Option<f64>) -> String {
    match key {
        'r' => return ask_launcher(dir, row, "restart"),
        'k' => return ask_launcher(dir, row, "kill"),
        // Its agent signals a process of another machine.
        'p' if row.remote => return ask_launcher(dir, row, "pause"),
        'c' if row.remote => return ask_launcher(dir, row, "resume"),
        _ => {}
    }
    let Some(pid) = row.pid.filter(|p| super::pid_alive(*p)) else {
        return format!("{} is not running", row.name);
    };
    let (sig, kind) = match key {
        'p' => (Signal::Stop, "pause"),
        'c' => (Signal::Continue, "resume"),
        _ => return String::new(),
    };
    if let Err(e) = crate::signal::send(pid, sig) {
        return format!("{kind} {}: {e}", row.name);
    }
    let sim = sim_s.unwrap_or(0.0);
    let recorded = kind;
    super::faults::append_line(
        dir.path(),
        &super::faults::FaultLine {
            wall_us: bus::logfmt::wall_us(),
            sim_s: sim,
            action: format!("{sim:.3}:{recorded}:{}", row.name),
            kind: recorded.into(),
            targets: vec![row.name.clone()],
            source: "top".into(),
        },
    );
    format!("{kind} {} (pid {pid})", row.name)
}

/// `r` and `k`: asks the run's launcher to restart or kill the process (it records it).
fn ask_launcher(dir: &RunDir, row: &Row, action: &str) -> String {
    if !dir.is_live() {
        return format!("{action} {}: the run's launcher is not running", row.name);
    }
    let req = crate::requests::Request {
        action: action.into(),
        targets: vec![row.name.clone()],
        text: format!("{action}:{}", row.name),
        source: "top".into(),
        answer: false,
        hold: action == "kill",
    };
    let done = match action {
        "kill" => "killed",
        "pause" => "paused",
        "resume" => "resumed",
        _ => "restarted",
    };
    match crate::requests::submit(dir.path(), &req) {
        Ok(path) if crate::requests::wait_taken(&path, Duration::from_secs(2)) => {
            format!("{action} {}: the launcher {done} it", row.name)
        }
        Ok(_) => format!(
            "{action} {}: the launcher did not take the request within 2 s",
            row.name
        ),
        Err(e) => format!("{action} {}: {e}", row.name),
    }
}

mod tui {
    use super::*;
    use crossterm::event::{self, Event, KeyCode, KeyEventKind};
    use crossterm::terminal::{
        EnterAlternateScreen, LeaveAlternateScreen, disable_raw_mode, enable_raw_mode,
    };
    use ratatui::Terminal;
    use ratatui::backend::CrosstermBackend;
    use ratatui::layout::{Constraint, Layout};
    use ratatui::style::{Color, Modifier, Style};
    use ratatui::text::Line;
    use ratatui::widgets::{Block, Borders, Paragraph, Row as TRow, Table, TableState};

    fn restore() {
        let _ = disable_raw_mode();
        let _ = crossterm::execute!(std::io::stdout(), LeaveAlternateScreen);
    }

    pub fn run(mut model: Model, refresh: Duration) -> anyhow::Result<i32> {
        enable_raw_mode()?;
        crossterm::execute!(std::io::stdout(), EnterAlternateScreen)?;
        let hook = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            restore();
            hook(info);
        }));
        let result = event_loop(&mut model, refresh);
        restore();
        result
    }

    fn event_loop(model: &mut Model, refresh: Duration) -> anyhow::Result<i32> {
        let mut terminal = Terminal::new(CrosstermBackend::new(std::io::stdout()))?;
        let mut state = TableState::default();
        state.select(Some(0));
        let mut snap = model.snapshot();
        let mut last = Instant::now();
        let mut status = String::from("ready");
        loop {
            terminal.draw(|f| draw(f, &snap, &mut state, &status))?;
            let wait = refresh.saturating_sub(last.elapsed());
            if event::poll(wait)?
                && let Event::Key(k) = event::read()?
            {
                if k.kind == KeyEventKind::Release {
                    continue;
                }
                let n = snap.processes.len();
                let sel = state.selected().unwrap_or(0);
                match k.code {
                    KeyCode::Char('q') | KeyCode::Esc => return Ok(0),
                    KeyCode::Down | KeyCode::Char('j') if n > 0 => {
                        state.select(Some((sel + 1).min(n - 1)))
                    }
                    KeyCode::Up if n > 0 => state.select(Some(sel.saturating_sub(1))),
                    KeyCode::Home => state.select(Some(0)),
                    KeyCode::End if n > 0 => state.select(Some(n - 1)),
                    KeyCode::Char(c @ ('k' | 'p' | 'c' | 'r')) => {
                        if let Some(row) = snap.processes.get(sel) {
                            status = act(&model.dir, row, c, snap.sim_s);
                        }
                        snap = model.snapshot();
                        last = Instant::now();
                    }
                    _ => {}
                }
            }
            if last.elapsed() >= refresh {
                snap = model.snapshot();
                last = Instant::now();
            }
        }
    }

    fn draw(f: &mut ratatui::Frame, s: &Snapshot, state: &mut TableState, status: &str) {
        let buses = s.buses.len().max(1) as u16;
        let sae = s.sae.as_ref().map(sae_lines).unwrap_or_default();
        // No SAE clusters: a zero-height panel, the layout of every other run unchanged.
        let sae_h = if sae.is_empty() {
            0
        } else {
            sae.len() as u16 + 2
        };
        let areas = Layout::vertical([
            Constraint::Length(1),
            Constraint::Min(5),
            Constraint::Length(sae_h),
            Constraint::Length(buses + 2),
            Constraint::Length(3),
            Constraint::Length(1),
        ])
        .split(f.area());
        if !sae.is_empty() {
            f.render_widget(
                Paragraph::new(sae.into_iter().map(Line::from).collect::<Vec<_>>()).block(
                    Block::default()
                        .borders(Borders::ALL)
                        .title(" self-reassembly clusters "),
                ),
                areas[2],
            );
        }
        f.render_widget(
            Paragraph::new(header_line(s)).style(Style::default().add_modifier(Modifier::BOLD)),
            areas[0],
        );
        let rows: Vec<TRow> = s
            .processes
            .iter()
            .map(|r| {
                let style = match r.state.as_str() {
                    "exited" => Style::default().fg(Color::Red),
                    "paused" => Style::default().fg(Color::Yellow),
                    _ if !r.faults.is_empty() => Style::default().fg(Color::Magenta),
                    _ => Style::default(),
                };
                TRow::new(cells(r)).style(style)
            })
            .collect();
        let widths = [
            Constraint::Length(13),
            Constraint::Length(6),
            Constraint::Length(8),
            Constraint::Length(5),
            Constraint::Length(4),
            Constraint::Length(8),
            Constraint::Length(7),
            Constraint::Length(5),
            Constraint::Length(4),
            Constraint::Length(6),
            Constraint::Length(9),
            Constraint::Length(5),
            Constraint::Length(7),
            Constraint::Length(7),
            Constraint::Length(5),
            Constraint::Length(6),
            Constraint::Min(6),
        ];
        let table = Table::new(rows, widths)
            .header(
                TRow::new(HEADERS.iter().map(|h| h.to_string()))
                    .style(Style::default().add_modifier(Modifier::BOLD | Modifier::UNDERLINED)),
            )
            .row_highlight_style(Style::default().add_modifier(Modifier::REVERSED))
            .highlight_symbol("> ")
            .block(Block::default().borders(Borders::ALL).title(" processes "));
        f.render_stateful_widget(table, areas[1], state);
        let bus_lines: Vec<Line> = if s.buses.is_empty() {
            vec![Line::from("no bus recording yet")]
        } else {
            s.buses.iter().map(|b| Line::from(bus_cells(b))).collect()
        };
        f.render_widget(
            Paragraph::new(bus_lines)
                .block(Block::default().borders(Borders::ALL).title(" buses ")),
            areas[3],
        );
        let faults = if s.active_faults.is_empty() {
            "none".to_string()
        } else {
            s.active_faults.join("; ")
        };
        f.render_widget(
            Paragraph::new(faults).block(
                Block::default()
                    .borders(Borders::ALL)
                    .title(" active faults "),
            ),
            areas[4],
        );
        f.render_widget(
            Paragraph::new(format!(
                "[Up/Down] select  [k] kill  [p] pause  [c] resume  [r] restart  [q] quit   | {status}"
            ))
            .style(Style::default().fg(Color::Cyan)),
            areas[5],
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use bus::sae::{ClusterTruth, DockRecord, Role, SaeTruth, led};
    use bus::stats::{CameraStats, SaeControllerStats};
    use serde_json::json;

    fn truth() -> SaeTruth {
        let cluster = |index, role, x| ClusterTruth {
            index,
            role,
            x,
            y: 0.5,
            heading_deg: 90.0,
            pitch_deg: 0.0,
            roll_deg: 0.0,
        };
        SaeTruth {
            clusters: vec![
                cluster(0, Role::Torso, 0.0),
                cluster(1, Role::Left, -0.3),
                cluster(2, Role::Right, 0.4),
            ],
            docks: vec![
                DockRecord {
                    sim_s: 20.0,
                    a: (0xa1.into(), 3),
                    b: (0xb2.into(), 5),
                    clusters: (0, 1),
                    ended_s: None,
                },
                // Pulled apart: no dock that holds.
                DockRecord {
                    sim_s: 9.0,
                    a: (0xa1.into(), 4),
                    b: (0xc2.into(), 5),
                    clusters: (0, 2),
                    ended_s: Some(10.0),
                },
            ],
            kicks: vec![(5.0, 1.0)],
            stood_s: None,
            walked_m: 0.0,
            torso: None,
            path: vec![],
        }
    }

    #[test]
    fn the_sae_panel_shows_each_cluster_its_docks_and_kicks() {
        let t = truth();
        let torso = SaeControllerStats {
            role: "torso".into(),
            phase: "searching".into(),
            docked_ports: vec![3],
            events: vec![
                json!({"event": "phase", "sim_s": 6.0, "from": "discovering", "to": "searching", "decision": "kicked"}),
                json!({"event": "docked", "sim_s": 20.0, "end_module": 0xa1, "port": 3, "attempt": 1}),
                json!({"event": "phase", "sim_s": 21.5, "from": "docking", "to": "searching", "decision": "one leg on"}),
            ],
            counters: json!({"attempts": 2, "failed_attempts": 1, "docks_confirmed": 1}),
        };
        let left = SaeControllerStats {
            role: "left".into(),
            phase: "joined".into(),
            docked_ports: vec![5],
            events: vec![],
            counters: json!({"attempts": 1, "failed_attempts": 0}),
        };
        let cam0 = CameraStats {
            cluster: 0,
            led: led::TORSO_HALF,
            seen: vec![led::RIGHT],
            tracks: 1,
            ..Default::default()
        };
        let cam2 = CameraStats {
            cluster: 2,
            led: led::RIGHT,
            seen: vec![],
            tracks: 0,
            ..Default::default()
        };
        let mut src = SaeSources {
            truth: Some(&t),
            ..Default::default()
        };
        src.controllers.insert(0, &torso);
        src.controllers.insert(1, &left);
        src.cameras.insert(0, &cam0);
        src.cameras.insert(2, &cam2);
        src.sightings.entry(0).or_default().insert(
            led::RIGHT,
            BusSighting {
                ts: 1,
                distance_mm: 430,
                bearing_cdeg: -2150,
            },
        );
        let view = sae_view(&src).expect("an SAE run has a panel");
        assert_eq!(view.clusters.len(), 3);
        let lines = sae_lines(&view);
        let text = lines.join("\n");
        assert!(lines[0].starts_with("CLUSTER ROLE"), "{text}");
        let row = |role: &str| {
            lines
                .iter()
                .find(|l| l.split_whitespace().nth(1) == Some(role))
                .unwrap_or_else(|| panic!("no {role} row in\n{text}"))
                .clone()
        };
        let torso_row = row("torso");
        for want in [
            "searching",
            "21.5s",
            "p3",
            "2 (1 failed)",
            "0b00110101 torso (one leg on)",
            "right leg 0.43 m -21.5 deg",
            "(0.00, 0.50) m 90 deg",
        ] {
            assert!(torso_row.contains(want), "{want} not in {torso_row}");
        }
        let left_row = row("left");
        assert!(
            left_row.contains("joined") && left_row.contains("p5"),
            "{left_row}"
        );
        // No camera stats for the left cluster: no LED shown, nothing seen.
        assert!(left_row.contains("nothing"), "{left_row}");
        // The right cluster has no controller stats: its role from the truth.
        assert!(row("right").contains("0b00011011 right leg"), "{text}");
        assert!(
            text.contains("docks holding: 0xa1:3-0xb2:5 torso-left since 20.0s\n"),
            "{text}"
        );
        assert!(!text.contains("0xc2"), "an ended dock is not held: {text}");
        assert!(text.contains("kicks: 5.0s x1.00"), "{text}");

        // The plain snapshot carries the panel under the module table.
        let snap = Snapshot {
            sae: Some(view),
            processes: vec![Row {
                name: "module-0xa1".into(),
                role: "module".into(),
                ..Default::default()
            }],
            ..Default::default()
        };
        let plain = plain_lines(&snap);
        let table = plain.iter().position(|l| l.starts_with("NAME")).unwrap();
        let panel = plain.iter().position(|l| l == "self-reassembly:").unwrap();
        assert!(table < panel, "{plain:?}");
        assert!(
            plain
                .iter()
                .any(|l| l.contains("docks holding: 0xa1:3-0xb2:5"))
        );
    }

    #[test]
    fn a_run_without_sae_has_no_panel() {
        assert!(sae_view(&SaeSources::default()).is_none());
        let plain = plain_lines(&Snapshot::default());
        assert!(!plain.iter().any(|l| l.contains("self-reassembly")));
        let json = serde_json::to_value(Snapshot::default()).unwrap();
        assert!(json.get("sae").is_none());
    }
}
