//! The run's summary (`summary.json`, and the report printed at the end): per module and per
//! process counters from their last stats and the supervisor's rusage, the membership the
//! watchers saw, the faults and commands carried out, and per broadcast when each module
//! decided on it and what the decision cost on the bus.

use std::collections::BTreeMap;

use bus::ProcessName;
use bus::stats::ProcessStats;
use scenarios::Scenario;

use super::Supervisor;
use crate::summary::{FaultRecord, ModuleSummary, ProcessSummary, Summary, UnwrittenFile};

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
}

/// The human report of a run, on stdout.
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
    println!(
        "{:>6} {:>4} {:>6} {:>8} {:>8} {:>7} {:>7} {:>8}",
        "node", "vid", "alive", "tx", "rx", "dropped", "decerr", "cpu s"
    );
    for m in &s.modules {
        println!(
            "{:>6} {:>4} {:>6} {:>8} {:>8} {:>7} {:>7} {:>8.3}",
            format!("{:#04x}", m.node_id),
            m.virtual_id.map(|v| v.to_string()).unwrap_or("-".into()),
            m.alive_at_end,
            m.frames_tx,
            m.frames_rx,
            m.rx_dropped,
            m.decode_errors,
            m.cpu_seconds
        );
    }
    if let Some(shape) = s.shape.as_ref().filter(|_| !s.recognition.is_empty()) {
        println!("shape     {} (epoch {})", shape["name"], shape["epoch"]);
    }
    for r in &s.recognition {
        println!(
            "recognition at {:.2} s sim: matched {} ({} modules, {} CAN frames, missing sightings {})",
            r["discovery_sim_s"].as_f64().unwrap_or(f64::NAN),
            r["matched"],
            r["node_ids"].as_array().map(|a| a.len()).unwrap_or(0),
            r["can_frames"],
            r["missing_sightings"]
                .as_array()
                .map(|a| a.len())
                .unwrap_or(0)
        );
    }
    println!(
        "total cpu {:.3} s; leftover processes {}, leftover shm files {}",
        s.total_cpu_seconds,
        s.leftover_processes.len(),
        s.leftover_shm_files.len()
    );
    for line in unwritten_lines(s) {
        println!("{line}");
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
    /// Per broadcast: when each module decided on it and when it first stepped on it.
    fn decisions(&self) -> Vec<crate::summary::Decision> {
        let stats: Vec<(String, ProcessStats)> = self
            .children
            .iter()
            .filter(|c| c.name.node().is_some())
            .filter_map(|c| self.read_stats(c.name).map(|s| (c.name.to_string(), s)))
            .collect();
        let bus_log =
            if self.record.broadcasts.is_empty() && !self.setup.dir.broadcasts_path().exists() {
                Vec::new()
            } else {
                self.bus_frames()
            };
        // Timeline broadcasts plus those `ckbot broadcast` made on the live run.
        let mut broadcasts = self.record.broadcasts.clone();
        if let Ok(text) = std::fs::read_to_string(self.setup.dir.broadcasts_path()) {
            for line in text.lines() {
                if let Ok(v) = serde_json::from_str::<serde_json::Value>(line)
                    && let (Some(t), Some(b)) = (v["sim_s"].as_f64(), v["byte"].as_u64())
                {
                    broadcasts.push((t, b as u8));
                }
            }
        }
        broadcasts.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut out = Vec::new();
        for (i, (t, byte)) in broadcasts.iter().enumerate() {
            let until = broadcasts.get(i + 1).map(|b| b.0).unwrap_or(f64::INFINITY);
            let name = bus::catalog::ir_command::describe(*byte);
            let mut decided = BTreeMap::new();
            let mut acted = BTreeMap::new();
            let mut first_steps: Vec<(u16, f64)> = Vec::new();
            for (module, s) in &stats {
                let Some(d) = s.decisions.iter().find(|d| {
                    d.command == name && d.decided_sim_s >= *t - 1e-6 && d.decided_sim_s < until
                }) else {
                    continue;
                };
                decided.insert(module.clone(), d.decided_sim_s);
                if let (Some(step), Some(at)) = (d.first_step, d.first_step_sim_s) {
                    acted.insert(module.clone(), at);
                    first_steps.push((step, at));
                }
            }
            // Skew: spread of the moments the modules played the same (most common) first step.
            let mut by_step: BTreeMap<u16, Vec<f64>> = BTreeMap::new();
            for (step, at) in &first_steps {
                by_step.entry(*step).or_default().push(*at);
            }
            let step_skew_ms = by_step.values().max_by_key(|v| v.len()).map(|v| {
                let lo = v.iter().cloned().fold(f64::INFINITY, f64::min);
                let hi = v.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
                (hi - lo) * 1000.0
            });
            // CAN frames the decision cost: votes and Go frames on the recorded bus between
            // the broadcast and the last module's first step.
            let done = acted
                .values()
                .chain(decided.values())
                .cloned()
                .fold(*t, f64::max);
            let can_frames = bus_log.iter().filter(|(at, id)| {
                *at >= *t - 1e-6
                    && *at <= done + 1e-6
                    && matches!(
                        bus::catalog::class_of(*id),
                        bus::catalog::class::IR_RELAY | bus::catalog::class::NMT
                    )
            });
            let (mut votes, mut gos) = (0u64, 0u64);
            for (_, id) in can_frames {
                if bus::catalog::class_of(*id) == bus::catalog::class::NMT {
                    gos += 1;
                } else {
                    votes += 1;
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

    /// (sim seconds, CAN id) of every frame the wires recorded.
    fn bus_frames(&self) -> Vec<(f64, u16)> {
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
                    frames.push((sim_s, frame.id()));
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
            let s = self.read_stats(c.name).unwrap_or_default();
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
            if let Some(node) = c.name.node() {
                modules.push(ModuleSummary {
                    node_id: node,
                    label: self.setup.labels.get(&node).cloned().flatten(),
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
                extra: s.extra.clone(),
                unrecorded_frames,
                log_lines_lost,
            });
        }
        modules.sort_by_key(|m| m.node_id);
        let recognition = self
            .read_stats(ProcessName::Submodule(0))
            .and_then(|s| s.extra["recognition"].as_array().cloned())
            .unwrap_or_default();
        let shape = self
            .read_stats(ProcessName::World)
            .map(|s| s.extra["shape"].clone())
            .filter(|v| !v.is_null());
        // The timeline's and those `ckbot chaos reconfigure` asked for (both carried out here).
        let mut reconfigurations = self.record.reconfigurations.clone();
        reconfigurations.sort_by(|a, b| a.sim_s.total_cmp(&b.sim_s));
        Summary {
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
            modules,
            membership_agreed_sim_s: self.watch.membership_agreed,
            coordinator: self.watch.agreed_coordinator,
            coordinator_changes: self.watch.coordinator_changes,
            decisions: self.decisions(),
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
