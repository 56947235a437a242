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
    last_heartbeat: HashMap<u8, u64>,
    /// The bus each module's heartbeats are recorded on: its segment.
    bus_of_node: BTreeMap<u8, String>,
    cpu_prev: HashMap<u32, (u64, Instant)>,
    clk_tck: f64,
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
                    if bus::catalog::class_of(frame.id()) == bus::catalog::class::HEARTBEAT {
                        let node = (frame.id() & 0xFF) as u8;
                        self.last_heartbeat.insert(node, ts);
                        self.bus_of_node.insert(node, name.clone());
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
            if let Some(node) = p.node_id
                && state == ProcessState::Running
                && robot_state(&stats).as_deref() != Some("unplugged")
                && let Some(bus) = self.bus_of_node.get(&node)
            {
                let (alive, held) = lists.entry(bus.clone()).or_default();
                alive.push(node);
                // A stats file of an earlier life is no list of this one.
                let list = (Some(stats.pid) == p.pid).then(|| stats.live_nodes.clone());
                held.push((node, list));
            }
            let cpu = match p.pid.and_then(|pid| cpu_ticks(pid).map(|c| (pid, c))) {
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
                .node_id
                .and_then(|n| self.last_heartbeat.get(&n))
                .map(|ts| now_us.saturating_sub(*ts) as f64 / 1e6);
            if p.node_id.is_some() {
                module_drops += stats.rx_dropped;
            }
            rows.push(Row {
                role: p.role.to_string(),
                pid: p.pid,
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
        Snapshot {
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
    println!("{}", header_line(s));
    let rows: Vec<Vec<String>> = s.processes.iter().map(cells).collect();
    let mut widths: Vec<usize> = HEADERS.iter().map(|h| h.len()).collect();
    for r in &rows {
        for (i, c) in r.iter().enumerate() {
            widths[i] = widths[i].max(c.len());
        }
    }
    let line = |cells: Vec<String>| {
        cells
            .iter()
            .enumerate()
            .map(|(i, c)| format!("{c:<w$}", w = widths[i]))
            .collect::<Vec<_>>()
            .join(" ")
    };
    println!("{}", line(HEADERS.iter().map(|h| h.to_string()).collect()));
    for r in rows {
        println!("{}", line(r));
    }
    for b in &s.buses {
        println!("{}", bus_cells(b));
    }
    println!(
        "active faults: {}",
        if s.active_faults.is_empty() {
            "none".to_string()
        } else {
            s.active_faults.join("; ")
        }
    );
}

/// Pauses or resumes a process of the run and records it in `faults.jsonl`; kills and
/// restarts go through the launcher.
fn act(dir: &RunDir, row: &Row, key: char, sim_s: Option<f64>) -> String {
    match key {
        'r' => return ask_launcher(dir, row, "restart"),
        'k' => return ask_launcher(dir, row, "kill"),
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
    let done = if action == "kill" {
        "killed"
    } else {
        "restarted"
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
        let areas = Layout::vertical([
            Constraint::Length(1),
            Constraint::Min(5),
            Constraint::Length(buses + 2),
            Constraint::Length(3),
            Constraint::Length(1),
        ])
        .split(f.area());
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
            areas[2],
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
            areas[3],
        );
        f.render_widget(
            Paragraph::new(format!(
                "[Up/Down] select  [k] kill  [p] pause  [c] resume  [r] restart  [q] quit   | {status}"
            ))
            .style(Style::default().fg(Color::Cyan)),
            areas[4],
        );
    }
}
