//! `ckbot top`: a live view of a run (ratatui).
//!
//! A row per process: role, node id, virtual id, state (running, paused, exited), heartbeat age
//! (sim seconds since its last heartbeat on the bus), CPU %, restarts, and for modules the
//! `vote`, `decision` and `gait_step` of its stats file when it has them (`-` otherwise), its
//! frames, losses and decode errors, and the faults active on it. Below: per bus frames/s,
//! frames, drops, decode and CRC errors; then the active faults of the run.
//!
//! Sources: `processes.json` (pids, restarts), `stats/<name>.json` (rewritten every second by
//! each process), `/proc/<pid>/stat` (state, CPU), the tail of `bus/<bus>.log` (heartbeats,
//! traffic), `faults.jsonl` (the launcher's timeline and this view's own actions).
//!
//! Keys: Up/Down (or j) select, `k` kill (SIGKILL), `p` pause (SIGSTOP), `c` resume (SIGCONT),
//! `r` restart, `q` quit. `r` asks the launcher (a request in `<run>/requests/`, as
//! `ckbot chaos restart` does): it kills the process if it runs and starts it again with the
//! same identity, whatever its restart policy, and records it in `faults`. Without a terminal
//! (or with `--json`) it prints one snapshot and exits.

use std::collections::{BTreeMap, HashMap, VecDeque};
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use clap::Args;
use serde_json::Value;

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
    dir: PathBuf,
    tails: BTreeMap<String, BusTail>,
    last_heartbeat: HashMap<u8, u64>,
    cpu_prev: HashMap<u32, (u64, Instant)>,
    clk_tck: f64,
}

fn stat_value(stats: &Value, key: &str) -> Option<String> {
    let v = stats
        .get(key)
        .filter(|v| !v.is_null())
        .or_else(|| stats["extra"].get(key).filter(|v| !v.is_null()))?;
    Some(match v {
        Value::String(s) => s.clone(),
        other => other.to_string(),
    })
}

/// What a robot process is doing when it has no IR decision: the controller's phase and
/// last recognised shape, a module's downloaded gait or that it is unplugged.
fn robot_state(stats: &Value) -> Option<String> {
    let extra = &stats["extra"];
    if let Some(phase) = extra["phase"].as_str() {
        let shape = extra["recognition"]
            .as_array()
            .and_then(|r| r.last())
            .map(|r| match r["matched"].as_str() {
                Some(name) => name.to_string(),
                None if r["missing_sightings"]
                    .as_array()
                    .is_some_and(|m| !m.is_empty()) =>
                {
                    "sightings missing".to_string()
                }
                None => "unknown shape".to_string(),
            });
        return Some(match shape {
            Some(s) => format!("{s} ({phase})"),
            None => phase.to_string(),
        });
    }
    if extra["powered"] == Value::Bool(false) {
        return Some("unplugged".into());
    }
    extra["gait"]["playing"]
        .as_bool()
        .filter(|p| *p)
        .map(|_| format!("gait {}", extra["gait"]["number"]))
}

fn cpu_ticks(pid: u32) -> Option<(char, u64)> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let state = super::proc_state(&stat)?;
    let rest: Vec<&str> = stat.rsplit(')').next()?.split_whitespace().collect();
    let utime: u64 = rest.get(11)?.parse().ok()?;
    let stime: u64 = rest.get(12)?.parse().ok()?;
    Some((state, utime + stime))
}

impl Model {
    pub fn new(dir: &Path) -> Self {
        // SAFETY: sysconf only reads a constant of the system.
        let tck = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
        Model {
            dir: dir.to_path_buf(),
            tails: BTreeMap::new(),
            last_heartbeat: HashMap::new(),
            cpu_prev: HashMap::new(),
            clk_tck: if tck > 0 { tck as f64 } else { 100.0 },
        }
    }

    fn read_buses(&mut self) {
        for (name, path) in super::bus_logs(&self.dir) {
            let tail = self.tails.entry(name).or_default();
            for line in super::read_new_lines(&path, &mut tail.offset) {
                if let Ok((ts, _, frame)) = bus::candump::parse_line(&line) {
                    tail.frames += 1;
                    tail.recent.push_back(ts);
                    tail.last_ts = tail.last_ts.max(ts);
                    if bus::catalog::class_of(frame.id()) == bus::catalog::class::HEARTBEAT {
                        self.last_heartbeat.insert((frame.id() & 0xFF) as u8, ts);
                    }
                }
            }
        }
    }

    /// Reads every source once and builds the view.
    pub fn snapshot(&mut self) -> Snapshot {
        self.read_buses();
        let clock = super::clock(&self.dir);
        let live = super::launcher_alive(&self.dir);
        let bus_now = self.tails.values().map(|t| t.last_ts).max().unwrap_or(0);
        // "Now" on the candump clock: the sim clock while live, the last frame afterwards.
        let now_us = match (clock, live) {
            (Some(c), true) => c.unix_us_at(c.now()),
            _ => bus_now,
        };
        let sim_s = clock.map(|c| super::sim_of_candump(&c, now_us));
        let faults = super::faults::read(&self.dir);
        let active: Vec<super::faults::Window> = super::faults::windows(&faults)
            .into_iter()
            .filter(|w| w.to_s.is_none())
            .collect();
        let procs = super::processes(&self.dir).unwrap_or(Value::Null);
        let mut rows = Vec::new();
        let mut module_drops = 0;
        for p in procs["processes"].as_array().into_iter().flatten() {
            let name = p["name"].as_str().unwrap_or("?").to_string();
            let pid = p["pid"].as_u64().map(|p| p as u32);
            let stats: Value =
                std::fs::read_to_string(self.dir.join("stats").join(format!("{name}.json")))
                    .ok()
                    .and_then(|t| serde_json::from_str(&t).ok())
                    .unwrap_or(Value::Null);
            let node_id = p["node_id"].as_u64().map(|n| n as u8);
            let (state, cpu) = match pid.and_then(|pid| cpu_ticks(pid).map(|c| (pid, c))) {
                Some((_, ('Z', _))) | None => ("exited".to_string(), None),
                Some((pid, (st, ticks))) => {
                    let now = Instant::now();
                    let cpu = self.cpu_prev.get(&pid).map(|(t0, i0)| {
                        let dt = now.duration_since(*i0).as_secs_f64().max(1e-3);
                        (ticks.saturating_sub(*t0) as f64 / self.clk_tck) / dt * 100.0
                    });
                    self.cpu_prev.insert(pid, (ticks, now));
                    let state = if st == 'T' || st == 't' {
                        "paused"
                    } else {
                        "running"
                    };
                    (state.to_string(), cpu)
                }
            };
            let heartbeat_age_s = node_id
                .and_then(|n| self.last_heartbeat.get(&n))
                .map(|ts| now_us.saturating_sub(*ts) as f64 / 1e6);
            let rx_dropped = stats["rx_dropped"].as_u64().unwrap_or(0);
            if node_id.is_some() {
                module_drops += rx_dropped;
            }
            rows.push(Row {
                role: p["role"].as_str().unwrap_or("?").to_string(),
                pid,
                node_id,
                virtual_id: stats["virtual_id"].as_u64().map(|v| v as u8),
                state,
                heartbeat_age_s,
                cpu_percent: cpu,
                restarts: p["restarts"].as_u64().unwrap_or(0),
                vote: stat_value(&stats, "vote"),
                decision: stat_value(&stats, "decision").or_else(|| robot_state(&stats)),
                gait_step: stat_value(&stats, "gait_step"),
                frames_tx: stats["frames_tx"].as_u64().unwrap_or(0),
                frames_rx: stats["frames_rx"].as_u64().unwrap_or(0),
                rx_dropped,
                decode_errors: stats["decode_errors"].as_u64().unwrap_or(0),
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
            let wire: Value =
                std::fs::read_to_string(self.dir.join("stats").join(format!("wire-{name}.json")))
                    .ok()
                    .and_then(|t| serde_json::from_str(&t).ok())
                    .unwrap_or(Value::Null);
            let w = &wire["extra"]["wire"];
            let crc = ["crc_errors", "error_frames", "corrupted"]
                .iter()
                .find_map(|k| w[*k].as_u64());
            // Frames per sim second, over the last sim second.
            let rate = if live { tail.recent.len() as f64 } else { 0.0 };
            buses.push(BusRow {
                bus: name.clone(),
                frames_per_s: rate,
                frames: tail.frames,
                drops: wire["rx_dropped"].as_u64().unwrap_or(0) + module_drops,
                decode_errors: wire["decode_errors"].as_u64().unwrap_or(0)
                    + w["decode_errors"].as_u64().unwrap_or(0),
                crc_errors: crc,
            });
        }
        Snapshot {
            run_dir: self.dir.display().to_string(),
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
    if !dir.join("processes.json").exists() {
        return super::bad_input(format!(
            "ckbot top: {} has no processes.json: not a run folder",
            dir.display()
        ));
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
    format!(
        "run {}  {}  sim {}  speed {}",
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

/// Sends a signal to a process of the run and records it in `faults.jsonl`.
fn act(dir: &Path, row: &Row, key: char, sim_s: Option<f64>) -> String {
    if key == 'r' {
        return restart(dir, row);
    }
    let Some(pid) = row.pid.filter(|p| super::pid_alive(*p)) else {
        return format!("{} is not running", row.name);
    };
    let (sig, kind) = match key {
        'k' => (libc::SIGKILL, "kill"),
        'p' => (libc::SIGSTOP, "pause"),
        'c' => (libc::SIGCONT, "resume"),
        _ => return String::new(),
    };
    // SAFETY: sending a signal to a pid of this run, chosen by the user.
    let r = unsafe { libc::kill(pid as i32, sig) };
    if r != 0 {
        return format!("{kind} {}: {}", row.name, std::io::Error::last_os_error());
    }
    let sim = sim_s.unwrap_or(0.0);
    let recorded = kind;
    super::faults::append_line(
        dir,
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

/// `r`: asks the run's launcher to restart the process (it records the restart itself).
fn restart(dir: &Path, row: &Row) -> String {
    let launcher = std::fs::read_to_string(dir.join("processes.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<Value>(&t).ok())
        .and_then(|v| v["launcher_pid"].as_u64());
    if !launcher.is_some_and(|p| super::pid_alive(p as u32)) {
        return format!("restart {}: the run's launcher is not running", row.name);
    }
    let req = crate::requests::Request {
        action: "restart".into(),
        targets: vec![row.name.clone()],
        text: format!("restart:{}", row.name),
        source: "top".into(),
        answer: false,
    };
    match crate::requests::submit(dir, &req) {
        Ok(path) if crate::requests::wait_taken(&path, Duration::from_secs(2)) => {
            format!("restart {}: the launcher restarted it", row.name)
        }
        Ok(_) => format!(
            "restart {}: the launcher did not take the request within 2 s",
            row.name
        ),
        Err(e) => format!("restart {}: {e}", row.name),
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
