//! The run's summary (`summary.json`, and the report printed at the end): per module and per
//! process counters over every life of each process (the stats file of a life is overwritten by
//! the next, so the supervisor keeps each ended life's totals when it restarts a child) and the
//! supervisor's rusage, each segment's membership the watchers saw, the faults and commands
//! carried out, and per broadcast when each module decided on it and what the decision cost on
//! the bus.

use std::collections::BTreeMap;

use bus::ProcessName;
use bus::stats::ProcessStats;
use scenarios::Scenario;

use super::Supervisor;
use crate::summary::{
    FaultRecord, ModuleSummary, ProcessSummary, SegmentSummary, Summary, UnwrittenFile,
};

/// Sim seconds a membership disagreement may last at the end before the run counts the segment
/// as split: a module that died must first be noticed (`dead_after_periods` heartbeat periods
/// of 1 s), a restarted one booted (the 2 s boot window) and heard every peer (one more
/// period), and the lists written to the stats files and polled, once a wall second each (so
/// `speed` sim seconds each). Shorter, and a fault late in a run is a membership still
/// settling, not a split.
pub(super) fn settle_s(dead_after_periods: f64, speed: f64) -> f64 {
    dead_after_periods + 3.0 + 2.0 * speed
}

/// The lives of one child: the totals of those that ended and what identifies the one now.
#[derive(Clone, Debug, Default)]
pub(super) struct Lives {
    /// The pid of the current (or last) life: its stats file is the one with this pid.
    pid: Option<u32>,
    /// Lines of the wire's recording when the current life started (wires only).
    recorded_at_start: u64,
    /// Counters of the ended lives, summed, and their decisions in order.
    ended: ProcessStats,
    /// The pid of the last life folded into `ended`: its stats file must not count again when
    /// the next life failed to start (and so wrote none).
    folded_pid: Option<u32>,
}

/// A life's stats with the counters of the lives before it added (and their decisions put
/// first); every other field is the later life's.
fn after(earlier: &ProcessStats, mut later: ProcessStats) -> ProcessStats {
    later.frames_tx += earlier.frames_tx;
    later.frames_rx += earlier.frames_rx;
    later.rx_dropped += earlier.rx_dropped;
    later.decode_errors += earlier.decode_errors;
    later.unknown_messages += earlier.unknown_messages;
    later.ir_tx += earlier.ir_tx;
    later.ir_rx += earlier.ir_rx;
    later.servo_ticks += earlier.servo_ticks;
    later.servo_ticks_missed += earlier.servo_ticks_missed;
    // What a full disk kept out of a file, over every life that wrote it.
    for u in &earlier.unwritten {
        match later
            .unwritten
            .iter_mut()
            .find(|l| l.path == u.path && l.unit == u.unit)
        {
            Some(l) => l.lost += u.lost,
            None => later.unwritten.push(u.clone()),
        }
    }
    let mut decisions = earlier.decisions.clone();
    decisions.append(&mut later.decisions);
    later.decisions = decisions;
    later
}

/// Lines in a file (0 if it is not there).
fn lines_of(path: &std::path::Path) -> u64 {
    std::fs::read(path)
        .map(|b| b.iter().filter(|c| **c == b'\n').count() as u64)
        .unwrap_or(0)
}

/// What the run did, as the summary reports it.
#[derive(Default)]
pub(super) struct Record {
    /// The timeline's faults and what tools asked for live (`ckbot chaos`, `ckbot top`), and
    /// the supervisor's own restarts.
    pub(super) faults: Vec<FaultRecord>,
    /// Board commands of the timeline: (sim seconds, byte).
    pub(super) broadcasts: Vec<(f64, u8)>,
    /// Reconfigurations the timeline and tools asked for.
    pub(super) reconfigurations: Vec<crate::summary::Reconfiguration>,
    /// Per child: its lives.
    pub(super) lives: BTreeMap<ProcessName, Lives>,
}

/// The human report of a run, on stdout.
/// The self-reassembly part of the end report, in words: the outcome, the docks, each cluster's
/// path through fig 5.7.
fn print_sae(r: &sim::sae::SaeReport) {
    let kicks: Vec<String> = r.kicks.iter().map(|k| format!("{k:.1} s")).collect();
    let outcome = match (r.outcome, r.cause) {
        (sim::sae::Outcome::Reassembled, _) => format!(
            "reassembled {:.1} s sim after {}",
            r.kick_to_walking_s.unwrap_or(f64::NAN),
            if r.kicks.is_empty() {
                "the start"
            } else {
                "the last kick"
            }
        ),
        (o, Some(c)) => format!("{} ({})", o.name(), c.name()),
        (o, None) => o.name().to_string(),
    };
    println!(
        "self-reassembly: {outcome}; {}; shape {}the SAE configuration; walked {:.2} m",
        if kicks.is_empty() {
            "no kick".to_string()
        } else {
            format!("kicks at {}", kicks.join(", "))
        },
        if r.shape_recognised { "is " } else { "is not " },
        r.walked_m
    );
    for d in &r.docks {
        println!(
            "  dock at {:7.1} s: {} to {}{}{}",
            d.sim_s,
            d.faces[0],
            d.faces[1],
            d.attempts
                .map(|a| format!(", attempt {a}"))
                .unwrap_or_default(),
            d.ended_s
                .map(|e| format!(", came apart at {e:.1} s"))
                .unwrap_or_default()
        );
    }
    for c in &r.clusters {
        let path: Vec<String> = c
            .phases
            .iter()
            .map(|p| format!("{} {:.0}s", p.phase.name(), p.sim_s))
            .collect();
        println!(
            "  {:<5} {} docking attempts; {}",
            c.role.name(),
            c.attempts,
            path.join(" > ")
        );
    }
}

pub(crate) fn print_report(s: &Summary) {
    let agreed = s
        .membership_agreed_sim_s
        .map(|t| format!("{t:.2} s sim"))
        .unwrap_or("never".into());
    println!("run       {}", s.run_dir);
    println!(
        "scenario  {} ({} modules, speed {}x, {:.1} s sim in {:.1} s wall)",
        s.scenario,
        s.modules.len(),
        s.speed,
        s.sim_seconds,
        s.wall_seconds
    );
    println!(
        "membership agreed at {agreed}; coordinator {}",
        s.coordinator
            .map(|c| format!("{c:#04x}"))
            .unwrap_or("none".into())
    );
    // Per segment when there are several, or when one does not agree at the end.
    if s.segments.len() > 1 || s.segments.iter().any(|g| !g.agreed_at_end) {
        for g in &s.segments {
            let agreed = g
                .membership_agreed_sim_s
                .map(|t| format!("agreed at {t:.2} s sim"))
                .unwrap_or("never agreed".into());
            let end = if g.agreed_at_end {
                "agreed".to_string()
            } else {
                format!(
                    "{}{}: {}",
                    if g.split_at_end { "SPLIT" } else { "settling" },
                    g.disagreeing_since_sim_s
                        .map(|t| format!(" since {t:.2} s sim"))
                        .unwrap_or_default(),
                    crate::summary::describe_views(&g.views_at_end)
                )
            };
            println!(
                "segment {} ({}, {} modules, {} frames): {agreed}, coordinator {}; at the end {end}",
                g.segment,
                g.bus,
                g.modules.len(),
                g.frames,
                g.coordinator
                    .map(|c| format!("{c:#04x}"))
                    .unwrap_or("none".into())
            );
        }
    }
    print_modules(s);
    if let Some(shape) = s.shape.as_ref().filter(|_| !s.recognition.is_empty()) {
        let name = shape["name"].as_str().unwrap_or("unknown");
        println!("shape     {name} (epoch {})", shape["epoch"]);
    }
    // A self-reassembly cluster's discovery is its controller's own business (its four
    // modules); the reassembly below is what the run is about.
    for r in s.recognition.iter().filter(|_| s.sae.is_none()) {
        let matched = match r["matched"].as_str() {
            Some(m) => format!("matched {m}"),
            None => "no library shape matched".to_string(),
        };
        let missing = r["missing_sightings"].as_array().map_or(0, Vec::len);
        println!(
            "recognition: discovery of {} modules started at {:.2} s sim and took {:.2} s ({} CAN frames{}): {matched}",
            r["node_ids"].as_array().map_or(0, Vec::len),
            r["started_sim_s"].as_f64().unwrap_or(f64::NAN),
            r["discovery_sim_s"].as_f64().unwrap_or(f64::NAN),
            r["can_frames"].as_u64().unwrap_or(0),
            if missing > 0 {
                format!(", {missing} sightings missing")
            } else {
                String::new()
            }
        );
    }
    if let Some(r) = &s.sae {
        print_sae(r);
    }
    print_what_happened(s);
    for h in &s.hosts {
        let modules = h
            .processes
            .iter()
            .filter(|p| p.starts_with("module-"))
            .count();
        let others: Vec<&str> = h
            .processes
            .iter()
            .filter(|p| !p.starts_with("module-") && !p.starts_with("bridge-"))
            .map(String::as_str)
            .collect();
        let bridge = match &h.bridge {
            Some(b) => format!(
                "bridge carried {} frames out, {} in ({} send errors, {} held back while partitioned), {} peer session(s), {} connect(s)",
                b.frames_out,
                b.frames_in,
                b.send_errors,
                b.partitioned_out + b.partitioned_in,
                b.peers,
                b.peer_connects
            ),
            None => "bridge wrote no stats".to_string(),
        };
        println!(
            "host {} ({}): {modules} modules{}{}; {bridge}",
            h.host,
            h.prefix,
            if others.is_empty() { "" } else { ", " },
            others.join(", ")
        );
    }
    println!(
        "total cpu {:.3} s, memory {:.1} MiB PSS ({} processes); leftover processes {}, leftover shm files {}",
        s.total_cpu_seconds,
        s.total_pss_kb as f64 / 1024.0,
        s.processes.len(),
        s.leftover_processes.len(),
        s.leftover_shm_files.len()
    );
    for line in unwritten_lines(s) {
        println!("{line}");
    }
}

/// The per-module table, headers in words and a legend below it.
fn print_modules(s: &Summary) {
    let name =
        |m: &crate::summary::ModuleSummary| bus::ModuleAddr::new(m.segment, m.node_id).to_string();
    // `0x12` on one segment, `can1-0x12` beside it on more.
    let w = s
        .modules
        .iter()
        .map(|m| name(m).len())
        .max()
        .unwrap_or(0)
        .max(6);
    println!(
        "{:>w$} {:>7} {:>6} {:>8} {:>9} {:>8} {:>9} {:>8} {:>6}",
        "module",
        "virtual",
        "alive",
        "sent",
        "received",
        "dropped",
        "bad frame",
        "restarts",
        "cpu s"
    );
    for m in &s.modules {
        // A spare's virtual id is from its last plugged life: shown, it would repeat another's.
        let (alive, vid) = match (m.alive_at_end, m.plugged_at_end) {
            (true, true) => ("yes", m.virtual_id.map(|v| v.to_string())),
            (true, false) => ("spare", None),
            (false, _) => ("no", None),
        };
        println!(
            "{:>w$} {:>7} {:>6} {:>8} {:>9} {:>8} {:>9} {:>8} {:>6.2}",
            name(m),
            vid.unwrap_or_else(|| "-".into()),
            alive,
            m.frames_tx,
            m.frames_rx,
            m.rx_dropped,
            m.decode_errors,
            m.restarts,
            m.cpu_seconds
        );
    }
    println!(
        "  (CAN frames each module sent and received; dropped: frames lost because its queue was \
         full; bad frame: frames it could not decode; spare: running but unplugged)"
    );
}

/// The end of the summary: each broadcast and what the modules made of it, the robot's way,
/// the faults and restarts.
fn print_what_happened(s: &Summary) {
    if s.decisions.is_empty() && (s.robot.is_none() || s.sae.is_some()) && s.faults.is_empty() {
        return;
    }
    println!("what happened");
    for d in &s.decisions {
        let decided = d.decided_sim_s.values().copied().fold(f64::NAN, f64::max);
        let outcome = if d.decided_sim_s.is_empty() {
            "no module decided it".to_string()
        } else {
            format!(
                "{}/{} modules agreed within {:.2} s{}",
                d.decided_sim_s.len(),
                s.modules.iter().filter(|m| m.plugged_at_end).count(),
                decided - d.sim_s,
                d.step_skew_ms
                    .map(|k| format!(", stepping together within {k:.0} ms"))
                    .unwrap_or_default()
            )
        };
        println!("  {:>7.2} s  broadcast {}: {outcome}", d.sim_s, d.command);
    }
    // A self-reassembly run's walk is the judge's (above), not the quadruped floor's.
    if let Some(p) = s.robot.as_ref().filter(|_| s.sae.is_none()) {
        let turned = match p.turned_deg {
            t if t.abs() < 0.5 => "did not turn".to_string(),
            t if t > 0.0 => format!("turned {t:.0} deg left"),
            t => format!("turned {:.0} deg right", -t),
        };
        println!(
            "  robot      walked {:.2} m and {turned}; ends at ({:.2}, {:.2}) m, heading {:.0} deg",
            p.walked_m, p.x, p.y, p.heading_deg
        );
    }
    for f in &s.faults {
        println!(
            "  {:>7.2} s  fault {}{}",
            f.sim_s,
            f.action,
            if f.targets.is_empty() {
                String::new()
            } else {
                format!(" -> {}", f.targets.join(", "))
            }
        );
    }
    let restarted: Vec<String> = s
        .processes
        .iter()
        .filter(|p| p.restarts > 0)
        .map(|p| format!("{} x{}", p.name, p.restarts))
        .collect();
    if !restarted.is_empty() {
        println!("  restarted  {}", restarted.join(", "));
    }
}

/// What the run could not write, in words: which path, how much of what, why, and whether it
/// writes again. One line per bus recording; the logs and the stats files of many processes
/// failing together (one full disk) make one line per folder. Empty when nothing was lost.
pub(crate) fn unwritten_lines(s: &Summary) -> Vec<String> {
    use bus::appender::Unit;
    let state = |all_writing: bool| {
        if all_writing {
            "writing again by the end"
        } else {
            "still failing at the end"
        }
    };
    let mut out = Vec::new();
    let mut grouped: BTreeMap<(u8, String), Vec<&UnwrittenFile>> = BTreeMap::new();
    for u in &s.unwritten {
        let f = &u.file;
        if f.unit == Unit::Frames {
            out.push(format!(
                "not written: {} frames not recorded in {} (the wire delivered them): {}; {}",
                f.lost,
                f.path,
                f.error,
                state(f.writing)
            ));
            continue;
        }
        let dir = std::path::Path::new(&f.path)
            .parent()
            .map(|d| d.display().to_string())
            .unwrap_or_default();
        grouped.entry((f.unit as u8, dir)).or_default().push(u);
    }
    for ((_, dir), files) in grouped {
        let unit = files[0].file.unit;
        let lost: u64 = files.iter().map(|u| u.file.lost).sum();
        let error = files.last().map(|u| u.file.error.as_str()).unwrap_or("");
        let where_ = match files.as_slice() {
            [one] => one.file.path.clone(),
            _ => {
                let names: Vec<&str> = files.iter().take(4).map(|u| u.process.as_str()).collect();
                let mut list = names.join(", ");
                if files.len() > names.len() {
                    list.push_str(&format!(" and {} more", files.len() - names.len()));
                }
                format!("{} files in {dir} ({list})", files.len())
            }
        };
        let what = match unit {
            Unit::StatsWrites => {
                format!("{lost} stats writes of {where_} failed (the previous file stayed)")
            }
            _ => format!("{lost} {} of {where_}", unit.words()),
        };
        out.push(format!(
            "not written: {what}: {error}; {}",
            state(files.iter().all(|u| u.file.writing))
        ));
    }
    out
}

impl Supervisor {
    /// The boards' broadcasts so far, (sim s, byte), in time order: the timeline's plus those
    /// `ckbot broadcast` made on the live run.
    pub(super) fn broadcasts(&self) -> Vec<(f64, u8)> {
        let mut broadcasts = self.record.broadcasts.clone();
        broadcasts.extend(
            crate::cmd_broadcast::read(&self.setup.dir)
                .into_iter()
                .map(|b| (b.sim_s, b.byte)),
        );
        broadcasts.sort_by(|a, b| a.0.total_cmp(&b.0));
        broadcasts
    }

    /// Child `i` is about to start (again): the life that ended is folded into its totals
    /// before the new one overwrites its stats file. A wire's recording is flushed every batch
    /// while its stats are written every wall second, so a SIGKILLed wire's last stats miss up
    /// to a second of frames its recording has: its life delivered at least what it recorded.
    pub(super) fn life_starting(&mut self, i: usize) {
        let name = self.children[i].name;
        let recorded = match name {
            ProcessName::Wire(seg) => lines_of(&self.setup.dir.bus_log_path(&format!("can{seg}"))),
            _ => 0,
        };
        let last = self.read_stats(name);
        let lives = self.record.lives.entry(name).or_default();
        if let Some(pid) = lives.pid.take() {
            let mut life = last.filter(|s| s.pid == pid).unwrap_or_default();
            if matches!(name, ProcessName::Wire(_)) {
                life.frames_tx = life
                    .frames_tx
                    .max(recorded.saturating_sub(lives.recorded_at_start));
            }
            lives.ended = after(&lives.ended, life);
            lives.folded_pid = Some(pid);
        }
        lives.recorded_at_start = recorded;
    }

    /// Child `i` has started: its stats file is now the one its new pid writes.
    pub(super) fn life_started(&mut self, i: usize) {
        let c = &self.children[i];
        self.record.lives.entry(c.name).or_default().pid = c.pid;
    }

    /// The counters of `name` over all its lives (other fields: its last life's). A stats file
    /// an earlier life left (the last life wrote none) counts once, in the ended lives.
    pub(super) fn lifetime_stats(&self, name: ProcessName) -> ProcessStats {
        let lives = self.record.lives.get(&name).cloned().unwrap_or_default();
        let mut last = self
            .read_stats(name)
            .filter(|s| match lives.pid {
                Some(pid) => s.pid == pid,
                None => lives.folded_pid != Some(s.pid),
            })
            .unwrap_or_default();
        if let ProcessName::Wire(seg) = name {
            let recorded = lines_of(&self.setup.dir.bus_log_path(&format!("can{seg}")));
            last.frames_tx = last
                .frames_tx
                .max(recorded.saturating_sub(lives.recorded_at_start));
        }
        after(&lives.ended, last)
    }

    /// Per segment: its membership over the run and at the end, and its wire's frames.
    fn segments(&self, scenario: &Scenario, sim_at_stop: f64) -> Vec<SegmentSummary> {
        let settle = settle_s(scenario.dead_after_periods, self.clock.speed);
        scenario
            .segments()
            .into_iter()
            .map(|seg| {
                let w = self.watch.segments.get(&seg).cloned().unwrap_or_default();
                let since = w.disagreeing_since;
                SegmentSummary {
                    segment: seg,
                    bus: shell::wire::iface(seg),
                    modules: scenario.segment_members(seg),
                    membership_agreed_sim_s: w.agreed,
                    coordinator: w.coordinator,
                    coordinator_changes: w.coordinator_changes,
                    agreed_at_end: w.now.is_agreed(),
                    views_at_end: w.now.views(),
                    disagreeing_since_sim_s: since,
                    split_at_end: since.is_some_and(|t| sim_at_stop - t >= settle),
                    frames: self.lifetime_stats(ProcessName::Wire(seg)).frames_tx,
                }
            })
            .collect()
    }

    /// Per broadcast: when each module decided on it and when it first stepped on it.
    fn decisions(&self) -> Vec<crate::summary::Decision> {
        // Every life's decisions: a module restarted after it walked has still walked.
        let stats: Vec<(ProcessName, ProcessStats)> = self
            .children
            .iter()
            .filter(|c| c.name.module_addr().is_some())
            .map(|c| (c.name, self.lifetime_stats(c.name)))
            .collect();
        let bus_log =
            if self.record.broadcasts.is_empty() && !self.setup.dir.broadcasts_path().exists() {
                Vec::new()
            } else {
                self.bus_frames()
            };
        let broadcasts = self.broadcasts();
        let named: Vec<(ProcessName, &ProcessStats)> = stats.iter().map(|(n, s)| (*n, s)).collect();
        let mut out = Vec::new();
        for (i, (t, byte)) in broadcasts.iter().enumerate() {
            let until = broadcasts.get(i + 1).map(|b| b.0).unwrap_or(f64::INFINITY);
            let name = bus::catalog::ir_command::describe(*byte);
            let super::story::DecisionOf {
                decided,
                acted,
                skew_ms: step_skew_ms,
                ..
            } = super::story::decision_of(&name, *t, until, &named);
            // CAN frames the decision cost: votes and Go frames on the recorded bus between
            // the broadcast and the last module's first step.
            let done = acted
                .values()
                .chain(decided.values())
                .cloned()
                .fold(*t, f64::max);
            let (mut votes, mut gos) = (0u64, 0u64);
            for (at, frame) in &bus_log {
                if *at < *t - 1e-6 || *at > done + 1e-6 {
                    continue;
                }
                match bus::catalog::Message::from_frame(frame) {
                    Ok(bus::catalog::Message::Go { .. }) => gos += 1,
                    Ok(
                        bus::catalog::Message::Observation { .. }
                        | bus::catalog::Message::VoteVector { .. },
                    ) => votes += 1,
                    _ => {}
                }
            }
            out.push(crate::summary::Decision {
                command: name,
                sim_s: *t,
                agreeing_modules: decided.len(),
                decided_sim_s: decided,
                acted_sim_s: acted,
                step_skew_ms,
                can_frames: votes + gos,
                vote_frames: votes,
                go_frames: gos,
            });
        }
        out
    }

    /// (sim seconds, frame) of every frame the wires recorded.
    fn bus_frames(&self) -> Vec<(f64, bus::CanFrame)> {
        let mut frames = Vec::new();
        let Ok(dir) = std::fs::read_dir(self.run_dir().join("bus")) else {
            return frames;
        };
        for e in dir.flatten() {
            let Ok(text) = std::fs::read_to_string(e.path()) else {
                continue;
            };
            for line in text.lines() {
                if let Ok((unix_us, _, frame)) = bus::candump::parse_line(line) {
                    let sim_s = unix_us.saturating_sub(self.clock.epoch_unix_us) as f64 / 1e6;
                    frames.push((sim_s, frame));
                }
            }
        }
        frames
    }

    pub(crate) fn summarise(
        &mut self,
        scenario: &Scenario,
        sim_at_stop: f64,
        timing: &str,
        stopped_by: String,
    ) -> Summary {
        // Services of the run are gone once every process has closed its node; remove what a
        // SIGKILLed process could not.
        let _ = crate::shm::remove(&self.setup.prefix);
        let leftover_shm_files: Vec<String> = crate::shm::files_of(&self.setup.prefix)
            .iter()
            .map(|p| p.display().to_string())
            .collect();
        let leftover_processes = crate::shm::processes_of(&self.setup.prefix);
        let mut modules = Vec::new();
        let mut processes = Vec::new();
        let mut unwritten = Vec::new();
        for c in &self.children {
            let s = self.lifetime_stats(c.name);
            let lost = |unit| {
                s.unwritten
                    .iter()
                    .filter(|u| u.unit == unit)
                    .map(|u| u.lost)
                    .sum()
            };
            let (unrecorded_frames, log_lines_lost) = (
                lost(bus::appender::Unit::Frames),
                lost(bus::appender::Unit::LogLines),
            );
            unwritten.extend(s.unwritten.iter().map(|u| UnwrittenFile {
                process: c.name.to_string(),
                file: u.clone(),
            }));
            if let Some(addr) = c.name.module_addr() {
                modules.push(ModuleSummary {
                    node_id: addr.node,
                    segment: addr.segment,
                    label: self.setup.labels.get(&addr).cloned().flatten(),
                    virtual_id: s.virtual_id,
                    alive_at_end: c.last_exit.is_clean(),
                    restarts: c.restart.restarts(),
                    frames_tx: s.frames_tx,
                    frames_rx: s.frames_rx,
                    rx_dropped: s.rx_dropped,
                    decode_errors: s.decode_errors,
                    unknown_messages: s.unknown_messages,
                    cpu_seconds: c.cpu_seconds,
                    max_rss_kb: c.max_rss_kb,
                    servo_ticks: s.servo_ticks,
                    servo_ticks_missed: s.servo_ticks_missed,
                    position_centideg: s.position_centideg,
                    live_nodes: s.live_nodes.clone(),
                    coordinator: s.coordinator,
                    ir_rx: s.ir_rx,
                    steps: s.steps,
                    last_step_sim_s: s.last_step_sim_s,
                    plugged_at_end: self.watch.plugged.contains(&addr),
                    pss_kb: c.pss_kb,
                });
            }
            processes.push(ProcessSummary {
                name: c.name.to_string(),
                role: c.role().to_string(),
                pid: s.pid,
                restarts: c.restart.restarts(),
                cpu_seconds: c.cpu_seconds,
                max_rss_kb: c.max_rss_kb,
                exit: c.last_exit.to_string(),
                frames_tx: s.frames_tx,
                frames_rx: s.frames_rx,
                decode_errors: s.decode_errors,
                rx_dropped: s.rx_dropped,
                pss_kb: c.pss_kb,
                host: c.host,
                // The role's part of the stats, as the summary's `extra` has always held it.
                extra: serde_json::to_value(&s.role).unwrap_or_default(),
                unrecorded_frames,
                log_lines_lost,
            });
        }
        modules.sort_by_key(|m| (m.segment, m.node_id));
        let recognition = self
            .read_stats(ProcessName::Submodule(0))
            .and_then(|s| s.submodule().map(|s| s.recognition.clone()))
            .unwrap_or_default()
            .iter()
            .filter_map(|r| serde_json::to_value(r).ok())
            .collect();
        let shape = self
            .read_stats(ProcessName::World)
            .and_then(|s| s.world().and_then(|w| serde_json::to_value(&w.shape).ok()));
        // The timeline's and those `ckbot chaos reconfigure` asked for (both carried out here).
        let mut reconfigurations = self.record.reconfigurations.clone();
        reconfigurations.sort_by(|a, b| a.sim_s.total_cmp(&b.sim_s));
        let sae = self
            .setup
            .sae
            .as_ref()
            .and_then(|s| self.sae_report(s, sim_at_stop, |c| !c.last_exit.is_clean()));
        // The world logs its pose a few times a sim second while the robot moves: a few hundred
        // lines, read once at the end.
        let robot = std::fs::read_to_string(self.setup.dir.log_path(ProcessName::World))
            .ok()
            .and_then(|log| crate::summary::robot_path(&log));
        let host_count = self.children.iter().map(|c| c.host).max().unwrap_or(0) + 1;
        let hosts = if host_count > 1 {
            (0..host_count)
                .map(|h| crate::summary::HostSummary {
                    host: h,
                    prefix: crate::hosts::host_prefix(&self.setup.prefix, h),
                    processes: self
                        .children
                        .iter()
                        .filter(|c| c.host == h)
                        .map(|c| c.name.to_string())
                        .collect(),
                    bridge: self
                        .read_stats(ProcessName::Bridge(h))
                        .and_then(|s| match s.role {
                            Some(bus::stats::RoleStats::Bridge(b)) => Some(b),
                            _ => None,
                        }),
                })
                .collect()
        } else {
            Vec::new()
        };
        Summary {
            hosts,
            sae,
            robot,
            recognition,
            shape,
            reconfigurations,
            scenario: scenario.name.clone(),
            source: scenario.source.clone(),
            seed: self.setup.seed,
            speed: self.clock.speed,
            can_timing: timing.to_string(),
            sim_seconds: sim_at_stop,
            wall_seconds: self.started.elapsed().as_secs_f64(),
            prefix: self.setup.prefix.clone(),
            run_dir: self.run_dir().display().to_string(),
            total_cpu_seconds: processes.iter().map(|p| p.cpu_seconds).sum(),
            total_pss_kb: processes.iter().filter_map(|p| p.pss_kb).sum(),
            modules,
            membership_agreed_sim_s: self.watch.membership_agreed,
            coordinator: self.watch.agreed_coordinator,
            coordinator_changes: self.watch.coordinator_changes,
            decisions: self.decisions(),
            segments: self.segments(scenario, sim_at_stop),
            faults: {
                // The timeline's and what tools asked for live (`ckbot chaos`, `ckbot top`'s
                // restart): every one was carried out here.
                let mut f = self.record.faults.clone();
                f.sort_by(|a, b| a.sim_s.total_cmp(&b.sim_s));
                f
            },
            processes,
            leftover_processes,
            leftover_shm_files,
            unwritten,
            stopped_by,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use bus::appender::{Unit, Unwritten};

    fn lost(process: &str, path: &str, unit: Unit, lost: u64, writing: bool) -> UnwrittenFile {
        UnwrittenFile {
            process: process.into(),
            file: Unwritten {
                path: path.into(),
                unit,
                lost,
                error: "No space left on device (os error 28)".into(),
                writing,
            },
        }
    }

    #[test]
    fn the_report_names_each_recording_and_one_line_per_folder_of_logs_and_stats() {
        let mut s = Summary::default();
        assert!(unwritten_lines(&s).is_empty(), "nothing lost, nothing said");
        s.unwritten = vec![
            lost("wire-can0", "/r/bus/can0.log", Unit::Frames, 331, true),
            lost(
                "wire-can0",
                "/r/logs/wire-can0.jsonl",
                Unit::LogLines,
                2,
                true,
            ),
            lost("world", "/r/stats/world.json", Unit::StatsWrites, 9, true),
        ];
        for i in 0..6 {
            let name = format!("module-0x1{i}");
            s.unwritten.push(lost(
                &name,
                &format!("/r/logs/{name}.jsonl"),
                Unit::LogLines,
                10,
                i != 3,
            ));
        }
        let lines = unwritten_lines(&s);
        assert_eq!(
            lines,
            vec![
                "not written: 331 frames not recorded in /r/bus/can0.log (the wire delivered them): No space left on device (os error 28); writing again by the end",
                "not written: 62 log lines of 7 files in /r/logs (wire-can0, module-0x10, module-0x11, module-0x12 and 3 more): No space left on device (os error 28); still failing at the end",
                "not written: 9 stats writes of /r/stats/world.json failed (the previous file stayed): No space left on device (os error 28); writing again by the end",
            ]
        );
    }
}
