//! `ckbot dump [--bus NAME] [-f] [--decode]`: bus traffic in candump `-l` format,
//! `(1436509052.249713) can0 3A1#08`. Without `-f` it prints what the wires recorded
//! (`<run>/bus/<bus>.log`); with `-f` it attaches to the live bus as one more listener of the
//! wire's fan-out and prints every frame as the wire delivers it, until the wire goes away.
//! `--decode` appends what the catalog reads in each frame after two spaces and `;`
//! (`... can1 3A1#08  ; relay 0xa1 <- blink virtual id`); the candump parser stops after the
//! frame, so a decoded dump still replays.
//!
//! `ckbot replay <file> [--speed F]`: plays a candump log onto a live run's bus (through its
//! wire, like any node), keeping the recorded gaps divided by `F`.
//!
//! Timestamps are `unix time of sim zero + sim time`, the same the wire records, so a live dump
//! and the recording of the same run agree line for line.

use std::io::{IsTerminal, Write};
use std::path::PathBuf;
use std::time::{Duration, Instant};

use clap::Args;
use iceoryx2::prelude::CallbackProgression;
use iceoryx2::waitset::WaitSetRunResult;

use bus::{Body, Origin, ProcessName, SimTime};
use shell::transport::{self, Receiver, Sender, Shape};

use crate::rundir::RunDir;

#[derive(Args, Debug, Clone)]
pub struct DumpArgs {
    /// Run folder (default: the newest under runs/).
    #[arg(long)]
    pub run_dir: Option<PathBuf>,
    /// Bus to show (can0, can1, ...); default every bus of the run.
    #[arg(long, value_name = "NAME")]
    pub bus: Option<String>,
    /// Follow the live bus (attach to the wire's fan-out) until the run ends or Ctrl-C.
    #[arg(short = 'f', long)]
    pub follow: bool,
    /// Append each frame's catalog message in words (`; relay 0xa1 <- blink virtual id`).
    #[arg(short = 'd', long)]
    pub decode: bool,
}

#[derive(Args, Debug, Clone)]
pub struct ReplayArgs {
    /// A candump -l log (e.g. a run's bus/can0.log).
    pub file: PathBuf,
    /// Run folder of the live run to play onto (default: the newest under runs/).
    #[arg(long)]
    pub run_dir: Option<PathBuf>,
    /// Playback speed: recorded gaps are divided by this (0 = as fast as possible).
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
    /// Put every frame on this bus instead of the interface named in each line.
    #[arg(long, value_name = "NAME")]
    pub bus: Option<String>,
}

fn buses(dir: &RunDir, only: &Option<String>) -> Result<Vec<(String, u8)>, String> {
    let mut all: Vec<(String, u8)> = dir
        .bus_logs()
        .into_iter()
        .filter_map(|(name, _)| super::segment_of_bus(&name).map(|s| (name, s)))
        .collect();
    if let Some(b) = only {
        let Some(seg) = super::segment_of_bus(b) else {
            return Err(format!(
                "ckbot dump: --bus {b}: bus names are can0, can1, ..."
            ));
        };
        if !all.is_empty() && !all.iter().any(|(_, s)| *s == seg) {
            let known: Vec<&str> = all.iter().map(|(n, _)| n.as_str()).collect();
            return Err(format!(
                "ckbot dump: --bus {b}: this run has {}",
                known.join(", ")
            ));
        }
        all = vec![(b.clone(), seg)];
    }
    if all.is_empty() {
        return Err(format!(
            "ckbot dump: {} has no recorded bus (bus/*.log)",
            dir.path().display()
        ));
    }
    Ok(all)
}

pub fn dump(args: &DumpArgs) -> anyhow::Result<i32> {
    let dir = match super::run_dir(&args.run_dir, "dump") {
        Ok(d) => d,
        Err(e) => return super::bad_input(e),
    };
    let chosen = match buses(&dir, &args.bus) {
        Ok(b) => b,
        Err(e) => return super::bad_input(e),
    };
    if args.follow {
        return follow(&dir, &chosen, args.decode);
    }
    // The recordings, merged by timestamp (a stable sort keeps each bus's own order).
    let mut lines: Vec<(u64, String)> = Vec::new();
    for (name, _) in &chosen {
        let path = dir.bus_log_path(name);
        let text = std::fs::read_to_string(&path).unwrap_or_default();
        for l in text.lines() {
            if let Ok((ts, _, frame)) = bus::candump::parse_line(l) {
                let line = if args.decode {
                    decorate(l, &frame)
                } else {
                    l.to_string()
                };
                lines.push((ts, line));
            }
        }
    }
    if chosen.len() > 1 {
        lines.sort_by_key(|(ts, _)| *ts);
    }
    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::new(stdout.lock());
    for (_, l) in lines {
        if writeln!(out, "{l}").is_err() {
            return Ok(0);
        }
    }
    out.flush().ok();
    Ok(0)
}

/// The pid of the wire of a segment, from `processes.json`.
fn wire_pid(dir: &RunDir, seg: u8) -> Option<u32> {
    dir.processes().ok()?.row(ProcessName::Wire(seg))?.pid
}

fn follow(dir: &RunDir, chosen: &[(String, u8)], decode: bool) -> anyhow::Result<i32> {
    let prefix = match dir.processes() {
        Ok(p) => p.prefix,
        Err(e) => return super::bad_input(format!("ckbot dump -f: {e}")),
    };
    if !dir.is_live() {
        return super::bad_input(format!(
            "ckbot dump -f: the run in {} is not live (use `ckbot dump` for its recording)",
            dir.path().display()
        ));
    }
    let clock = dir.clock().ok();
    let node = transport::create_node(&prefix, &format!("dump-{}", std::process::id()))?;
    let mut rx = Vec::new();
    for (name, seg) in chosen {
        // The shared fan-out and the monitors' lane: together, every frame once.
        for lane in [transport::can_rx(*seg), transport::can_monitor(*seg)] {
            let r = Receiver::open(&node, &lane, Shape::OneToMany)?;
            rx.push((name.clone(), *seg, r));
        }
    }
    let waitset = transport::create_waitset()?;
    let mut guards = Vec::new();
    for (_, _, r) in &rx {
        guards.push(
            waitset
                .attach_notification(r.listener())
                .map_err(|e| anyhow::anyhow!("waitset: {e:?}"))?,
        );
    }
    let check = waitset
        .attach_interval(Duration::from_millis(100))
        .map_err(|e| anyhow::anyhow!("waitset: {e:?}"))?;
    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::with_capacity(1 << 16, stdout.lock());
    let mut clock = clock;
    let mut printed = 0u64;
    let mut broken_pipe = false;
    loop {
        let mut do_check = false;
        let result = waitset
            .wait_and_process_once(|id| {
                do_check |= id.has_event_from(&check);
                CallbackProgression::Continue
            })
            .map_err(|e| anyhow::anyhow!("waitset: {e:?}"))?;
        if matches!(
            result,
            WaitSetRunResult::TerminationRequest | WaitSetRunResult::StopRequest
        ) {
            break;
        }
        if clock.is_none() {
            clock = dir.clock().ok();
        }
        for (name, _, r) in &rx {
            r.drain(|env| {
                if let Some((_, frame)) = env.body.delivered_once() {
                    let ts = clock
                        .map(|c| c.unix_us_at(SimTime(env.sim_us)))
                        .unwrap_or(env.sim_us);
                    if !broken_pipe {
                        let mut line = bus::candump::format_line(ts, name, &frame);
                        if decode {
                            line = decorate(&line, &frame);
                        }
                        broken_pipe = writeln!(out, "{line}").is_err();
                        printed += 1;
                    }
                }
            });
        }
        if broken_pipe || out.flush().is_err() {
            break;
        }
        if do_check
            && (!dir.is_live()
                || rx
                    .iter()
                    .all(|(_, seg, _)| !wire_pid(dir, *seg).is_some_and(super::pid_alive)))
        {
            break;
        }
    }
    out.flush().ok();
    let dropped: u64 = rx.iter().map(|(_, _, r)| r.counters().dropped).sum();
    let decode: u64 = rx.iter().map(|(_, _, r)| r.counters().decode_errors).sum();
    if std::io::stdout().is_terminal() || dropped > 0 || decode > 0 {
        eprintln!("ckbot dump: {printed} frames, {dropped} lost before read, {decode} undecodable");
    }
    Ok(0)
}

pub fn replay(args: &ReplayArgs) -> anyhow::Result<i32> {
    // A tiny speed stretches a recorded gap past what a Duration holds (and past any wait
    // that could mean something): 0 plays as fast as the wire takes, else at least 0.001.
    if !(args.speed.is_finite() && (args.speed == 0.0 || args.speed >= 0.001)) {
        return super::bad_input(format!(
            "ckbot replay: --speed {:?}: must be 0 (as fast as possible) or a number >= 0.001",
            args.speed
        ));
    }
    let text = match std::fs::read_to_string(&args.file) {
        Ok(t) => t,
        Err(e) => return super::bad_input(format!("ckbot replay: {}: {e}", args.file.display())),
    };
    let forced = match &args.bus {
        Some(b) => match super::segment_of_bus(b) {
            Some(s) => Some(s),
            None => {
                return super::bad_input(format!(
                    "ckbot replay: --bus {b}: bus names are can0, can1, ..."
                ));
            }
        },
        None => None,
    };
    let mut frames = Vec::new();
    let mut line_of_frame = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        match bus::candump::parse_line(line) {
            Ok((ts, iface, frame)) => {
                let seg = match forced.or_else(|| super::segment_of_bus(&iface)) {
                    Some(s) => s,
                    None => {
                        return super::bad_input(format!(
                            "ckbot replay: {}:{}: interface '{iface}' is not canN (use --bus)",
                            args.file.display(),
                            i + 1
                        ));
                    }
                };
                frames.push((ts, seg, frame));
                line_of_frame.push(i + 1);
            }
            Err(e) => {
                return super::bad_input(format!(
                    "ckbot replay: {}:{}: {e}",
                    args.file.display(),
                    i + 1
                ));
            }
        }
    }
    let dir = match super::run_dir(&args.run_dir, "replay") {
        Ok(d) => d,
        Err(e) => return super::bad_input(e),
    };
    let prefix = match dir.processes() {
        Ok(p) if dir.is_live() => p.prefix,
        Ok(_) => {
            return super::bad_input(format!(
                "ckbot replay: the run in {} is not live",
                dir.path().display()
            ));
        }
        Err(e) => return super::bad_input(format!("ckbot replay: {e}")),
    };
    let clock = dir.clock().ok();
    // Only a bus the run has a wire for can carry the frames (else nothing ever records them).
    let wires: std::collections::BTreeSet<u8> = dir
        .processes()
        .map(|p| p.names().into_iter().filter_map(|n| n.segment()).collect())
        .unwrap_or_default();
    let has = || {
        wires
            .iter()
            .map(|s| format!("can{s}"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    if let Some(i) = frames.iter().position(|f| !wires.contains(&f.1)) {
        return super::bad_input(match &args.bus {
            Some(b) => format!(
                "ckbot replay: --bus {b}: the run in {} has no such bus (it has {})",
                dir.path().display(),
                has()
            ),
            None => format!(
                "ckbot replay: {}:{}: bus can{} is not in the run in {} (it has {}; use --bus)",
                args.file.display(),
                line_of_frame[i],
                frames[i].1,
                dir.path().display(),
                has()
            ),
        });
    }
    let pid = std::process::id();
    let node = transport::create_node(&prefix, &format!("replay-{pid}"))?;
    let mut senders: std::collections::BTreeMap<u8, Sender> = Default::default();
    let mut delivered = Delivered::new(&dir, &frames);
    let start = Instant::now();
    let t0 = frames.first().map(|f| f.0).unwrap_or(0);
    let progress = std::io::stdout().is_terminal() && std::io::stderr().is_terminal();
    let total = frames.len();
    let mut i = 0;
    while i < frames.len() {
        let due_us = frames[i].0.saturating_sub(t0);
        if args.speed > 0.0 {
            let due = Duration::try_from_secs_f64(due_us as f64 / 1e6 / args.speed)
                .unwrap_or(Duration::MAX);
            let elapsed = start.elapsed();
            if due > elapsed {
                std::thread::sleep(due - elapsed);
            }
        }
        // Never more than WINDOW frames ahead of what the wire recorded: its inbox holds
        // SUBSCRIBER_BUFFER samples per publisher and would lose the oldest beyond that.
        let stalled = Instant::now() + Duration::from_secs(2);
        while i - delivered.count >= WINDOW && Instant::now() < stalled {
            if !delivered.poll() {
                std::thread::sleep(Duration::from_millis(1));
            }
        }
        let room = WINDOW.saturating_sub(i - delivered.count).max(1);
        let mut touched = Vec::new();
        let mut n = 0;
        while i < frames.len() && n < room {
            let (ts, seg, frame) = frames[i];
            if args.speed > 0.0
                && Duration::try_from_secs_f64(ts.saturating_sub(t0) as f64 / 1e6 / args.speed)
                    .unwrap_or(Duration::MAX)
                    > start.elapsed()
            {
                break;
            }
            if let std::collections::btree_map::Entry::Vacant(e) = senders.entry(seg) {
                e.insert(Sender::open(
                    &node,
                    &transport::can_tx(seg),
                    Shape::ManyToOne,
                    Origin::Tool(pid),
                )?);
            }
            let now = clock.map(|c| c.now().micros()).unwrap_or(0);
            senders
                .get_mut(&seg)
                .expect("inserted above")
                .publish(now, Body::Can(frame))?;
            if !touched.contains(&seg) {
                touched.push(seg);
            }
            i += 1;
            n += 1;
        }
        for seg in touched {
            senders[&seg].notify().ok();
        }
        delivered.poll();
        if progress {
            eprint!("\rreplay: {i}/{total} frames");
        }
    }
    if progress {
        eprintln!();
    }
    // A publisher's samples go with it: stay until the wires have delivered (recorded) what
    // we sent, so the last frames are not lost when this process exits.
    let deadline = Instant::now() + Duration::from_secs(5);
    while delivered.count < total && Instant::now() < deadline {
        if !delivered.poll() {
            std::thread::sleep(Duration::from_millis(5));
        }
    }
    let lost = total - delivered.count;
    if lost > 0 {
        eprintln!(
            "ckbot replay: {lost} of {total} frames were not recorded by the wire within 5 s"
        );
        return Ok(crate::EXIT_RUN_FAILED as i32);
    }
    Ok(0)
}

/// Frames a replay may have on the bus that the wire has not recorded yet.
const WINDOW: usize = 192;

/// Follows the recordings to count which of the replayed frames the wires delivered.
struct Delivered {
    paths: Vec<(PathBuf, u64)>,
    missing: std::collections::HashMap<(String, String), usize>,
    count: usize,
}

impl Delivered {
    fn new(dir: &RunDir, frames: &[(u64, u8, bus::CanFrame)]) -> Self {
        let mut paths: Vec<(PathBuf, u64)> = Vec::new();
        let mut missing = std::collections::HashMap::new();
        for (_, seg, frame) in frames {
            let path = dir.bus_log_path(&shell::iface(*seg));
            if !paths.iter().any(|(p, _)| *p == path) {
                // Where the recording ends now: our frames show up after this.
                let len = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
                paths.push((path, len));
            }
            *missing
                .entry((shell::iface(*seg), frame_text(frame)))
                .or_insert(0) += 1;
        }
        Delivered {
            paths,
            missing,
            count: 0,
        }
    }

    /// Reads what the wires recorded since the last call; whether anything of ours was new.
    fn poll(&mut self) -> bool {
        let before = self.count;
        for (path, off) in self.paths.iter_mut() {
            for line in super::read_new_lines(path, off) {
                if let Ok((_, iface, f)) = bus::candump::parse_line(&line)
                    && let Some(n) = self.missing.get_mut(&(iface, frame_text(&f)))
                    && *n > 0
                {
                    *n -= 1;
                    self.count += 1;
                }
            }
        }
        self.count > before
    }
}

/// `ID#DATA` of a frame, as in a candump line.
fn frame_text(f: &bus::CanFrame) -> String {
    let line = bus::candump::format_line(0, "x", f);
    line.rsplit(' ').next().unwrap_or_default().to_string()
}

/// A candump line with the frame's message in words after it.
fn decorate(line: &str, frame: &bus::CanFrame) -> String {
    format!("{}  ; {}", line.trim_end(), describe_frame(frame))
}

/// What the catalog reads in a frame, in words (`? ...` for a frame it does not know).
pub fn describe_frame(frame: &bus::CanFrame) -> String {
    match bus::catalog::Message::from_frame(frame) {
        Ok(m) => describe(&m),
        Err(e) => format!("? {e}"),
    }
}

/// An IR relay code in words: the three relay commands of table 5.1, else an SAE gait.
fn relay_code_name(code: u8) -> String {
    use bus::catalog::relay_code;
    match code {
        relay_code::BLINK_VIRTUAL_ID => "blink virtual id".into(),
        relay_code::SET_VIRTUAL_ID_1 => "set virtual id 1".into(),
        relay_code::SET_VIRTUAL_ID_4 => "set virtual id 4".into(),
        c => format!("gait {}", bus::sae::gait::describe(c)),
    }
}

fn centi(v: i16) -> f64 {
    v as f64 / 100.0
}

/// One catalog message in words, ids in hex as the rest of the views show them.
pub fn describe(m: &bus::catalog::Message) -> String {
    use bus::catalog::{Message as M, ir_command, sensor_op};
    match *m {
        M::Heartbeat { node, state, vote } => match vote {
            Some(v) => format!(
                "heartbeat {node:#04x} state {state:#04x} vote {}",
                ir_command::describe(v)
            ),
            None => format!("heartbeat {node:#04x} state {state:#04x}"),
        },
        M::ServoCommand { target, centideg } => {
            format!("servo {target:#04x} -> {:.2} deg", centi(centideg))
        }
        M::PositionReport { node, centideg } => {
            format!("position {node:#04x} at {:.2} deg", centi(centideg))
        }
        M::Observation { node, byte } => {
            format!("observation {node:#04x} saw {}", ir_command::describe(byte))
        }
        M::VoteVector {
            node,
            command,
            chunk,
            bits,
        } => format!(
            "vote vector {node:#04x} {} chunk {chunk} bits {bits:#x}",
            ir_command::describe(command)
        ),
        M::State {
            node,
            command,
            step,
        } => match step {
            Some(s) => format!(
                "state {node:#04x} acts on {} step {s}",
                ir_command::describe(command)
            ),
            None => format!(
                "state {node:#04x} acts on {}",
                ir_command::describe(command)
            ),
        },
        M::Go {
            coordinator,
            command,
            step,
        } => format!(
            "go from {coordinator:#04x}: {} step {step}",
            ir_command::describe(command)
        ),
        M::Talk {
            target,
            epoch,
            dwells,
        } => format!("talk {target:#04x} epoch {epoch} for {dwells} dwells"),
        M::Listen {
            target,
            epoch,
            talker,
            dwells,
        } => {
            let who = if talker == 0 {
                "anyone".to_string()
            } else {
                format!("{talker:#04x}")
            };
            format!("listen {target:#04x} epoch {epoch} for {who}, {dwells} dwells")
        }
        M::ReportRequest { target, epoch } => {
            format!("report request {target:#04x} epoch {epoch}")
        }
        M::NeighbourReport {
            node,
            epoch,
            sighted,
        } => {
            let seen: Vec<String> = sighted
                .iter()
                .enumerate()
                .filter(|(_, id)| **id != 0)
                .map(|(p, id)| format!("p{} {id:#04x}", p + 1))
                .collect();
            format!(
                "neighbours of {node:#04x} epoch {epoch}: {}",
                if seen.is_empty() {
                    "none".to_string()
                } else {
                    seen.join(", ")
                }
            )
        }
        M::GaitPeriodic {
            target,
            gait,
            amplitude,
            frequency_centirad,
            phase,
        } => format!(
            "gait {gait} column {target:#04x}: periodic amplitude {amplitude} frequency {:.2} phase {phase}",
            centi(frequency_centirad)
        ),
        M::GaitKeyframe {
            target,
            gait,
            row,
            rows,
            centideg,
            period_cs,
        } => format!(
            "gait {gait} column {target:#04x}: row {row}/{rows} {:.2} deg, period {period_cs} cs",
            centi(centideg)
        ),
        M::GaitStart { controller, gait } => format!("gait start {gait} from {controller:#04x}"),
        M::GaitStop { controller } => format!("gait stop from {controller:#04x}"),
        M::DiscoveryBegin { controller, epoch } => {
            format!("discovery begin epoch {epoch} from {controller:#04x}")
        }
        M::SaeStep {
            controller,
            code,
            step,
        } => format!(
            "sae step {step} of {} from {controller:#04x}",
            bus::sae::gait::describe(code)
        ),
        M::RelayCommand { end_module, code } => {
            format!("relay {end_module:#04x} <- {}", relay_code_name(code))
        }
        M::RelayReport {
            end_module,
            byte,
            port,
        } => format!("relay {end_module:#04x} heard {byte:#04x} on port {port}"),
        M::SetLed { camera, pattern } => {
            format!(
                "camera {camera:#04x} shows {}: {pattern:#010b}",
                super::pattern_name(pattern)
            )
        }
        M::Sighting {
            camera: _,
            pattern,
            distance_mm,
            bearing_cdeg,
            pixels,
        } => {
            let distance = if distance_mm == sensor_op::DISTANCE_FAR {
                "far".to_string()
            } else {
                format!("{:.2} m", distance_mm as f64 / 1000.0)
            };
            format!(
                "camera sighting {} {distance} {:.1} deg ({pixels} px)",
                super::pattern_name(pattern),
                centi(bearing_cdeg)
            )
        }
        M::Attitude {
            camera: _,
            pitch_cdeg,
            roll_cdeg,
        } => format!(
            "camera attitude pitch {:.1} deg roll {:.1} deg",
            centi(pitch_cdeg),
            centi(roll_cdeg)
        ),
        M::CloseEnough { camera: _, pattern } => {
            format!(
                "camera close enough for docking: {}",
                super::pattern_name(pattern)
            )
        }
        M::Lost { camera: _, pattern } => format!("camera lost {}", super::pattern_name(pattern)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use bus::catalog::{CAMERA_NODE, Message, relay_code};

    fn round_trip(m: Message) -> String {
        describe_frame(&m.to_frame())
    }

    #[test]
    fn sae_frames_read_in_words() {
        assert_eq!(
            round_trip(Message::RelayCommand {
                end_module: 0xa1,
                code: relay_code::BLINK_VIRTUAL_ID
            }),
            "relay 0xa1 <- blink virtual id"
        );
        assert_eq!(
            round_trip(Message::RelayCommand {
                end_module: 0xa1,
                code: bus::sae::gait::STAND_UP
            }),
            "relay 0xa1 <- gait stand-up"
        );
        assert_eq!(
            round_trip(Message::RelayReport {
                end_module: 0xb2,
                byte: 0x04,
                port: 3
            }),
            "relay 0xb2 heard 0x04 on port 3"
        );
        assert_eq!(
            round_trip(Message::Sighting {
                camera: CAMERA_NODE,
                pattern: bus::sae::led::LEFT,
                distance_mm: 430,
                bearing_cdeg: -2150,
                pixels: 512
            }),
            "camera sighting left leg 0.43 m -21.5 deg (512 px)"
        );
        let far = round_trip(Message::Sighting {
            camera: CAMERA_NODE,
            pattern: bus::sae::led::TORSO,
            distance_mm: bus::catalog::sensor_op::DISTANCE_FAR,
            bearing_cdeg: 100,
            pixels: 90,
        });
        assert!(
            far.starts_with("camera sighting torso far 1.0 deg"),
            "{far}"
        );
        for (m, want) in [
            (
                Message::SaeStep {
                    controller: 0x01,
                    code: bus::sae::gait::CRAWL,
                    step: 2,
                },
                "sae step 2 of crawl",
            ),
            (
                Message::SetLed {
                    camera: CAMERA_NODE,
                    pattern: bus::sae::led::TORSO_HALF,
                },
                "torso (one leg on)",
            ),
            (
                Message::Attitude {
                    camera: CAMERA_NODE,
                    pitch_cdeg: 9000,
                    roll_cdeg: -150,
                },
                "camera attitude pitch 90.0 deg roll -1.5 deg",
            ),
            (
                Message::CloseEnough {
                    camera: CAMERA_NODE,
                    pattern: bus::sae::led::RIGHT,
                },
                "close enough for docking: right leg",
            ),
            (
                Message::Lost {
                    camera: CAMERA_NODE,
                    pattern: bus::sae::led::LEFT,
                },
                "camera lost left leg",
            ),
        ] {
            let text = round_trip(m);
            assert!(text.contains(want), "{m:?}: {text}");
        }
    }

    #[test]
    fn a_decoded_line_still_parses_as_candump() {
        let f = Message::RelayReport {
            end_module: 0xb2,
            byte: 0x04,
            port: 3,
        }
        .to_frame();
        let line = decorate(&bus::candump::format_line(1_000_000, "can1", &f), &f);
        assert!(
            line.ends_with("; relay 0xb2 heard 0x04 on port 3"),
            "{line}"
        );
        let (ts, iface, back) = bus::candump::parse_line(&line).unwrap();
        assert_eq!((ts, iface.as_str(), back), (1_000_000, "can1", f));
    }
}
