//! `ckbot trace [--out FILE]`: the whole run as one Chrome trace JSON (opens in
//! ui.perfetto.dev and chrome://tracing).
//!
//! * a track (trace process) per OS process of the run, named `module-0x12 (m12)`, plus a
//!   `faults` track for the launcher's timeline;
//! * a complete event (`ph: X`) per closed span of the logs: one per state machine step when
//!   the run was launched with `--log-level debug`;
//! * an instant event (`ph: i`) per log event (membership changes, coordinator changes, servo
//!   goals, start and stop...);
//! * every injected fault as a global instant on the `faults` track and on its target's track,
//!   and the fault's window (kill until restart, pause until resume) as a slice on the target's
//!   `faults` thread;
//! * bus frame counters (`ph: C`) per wire, frames per second by message class in 100 ms bins
//!   of the candump recording.
//!
//! All timestamps are wall-clock Unix microseconds, the one clock every process shares; each
//! event carries its sim time in `args.sim_s`.

use std::collections::BTreeMap;
use std::io::{IsTerminal, Write};
use std::path::PathBuf;

use bus::ProcessName;
use clap::Args;
use serde_json::{Value, json};

#[derive(Args, Debug, Clone)]
pub struct TraceArgs {
    /// Run folder (default: the newest under runs/).
    #[arg(long)]
    pub run_dir: Option<PathBuf>,
    /// Where to write the trace (default <run>/trace/trace.json).
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
    /// Print a JSON object {"out", "events", "processes"} on stdout instead of a sentence.
    #[arg(long)]
    pub json: bool,
}

const BIN_S: f64 = 0.1;
const FAULTS_PID: u64 = 1;
const STEP_TID: u64 = 1;
const FAULT_TID: u64 = 2;
const COUNTER_TID: u64 = 3;

pub(crate) fn class_name(id: u16) -> &'static str {
    match bus::catalog::class_of(id) {
        bus::catalog::class::NMT => "nmt",
        bus::catalog::class::COMMAND => "command",
        bus::catalog::class::SENSOR => "sensor",
        bus::catalog::class::IR_RELAY => "ir_relay",
        bus::catalog::class::NEIGHBOUR => "neighbour",
        bus::catalog::class::HEARTBEAT => "heartbeat",
        _ => "dictionary",
    }
}

pub fn run(args: &TraceArgs) -> anyhow::Result<i32> {
    let dir = match super::run_dir(&args.run_dir, "trace") {
        Ok(d) => d,
        Err(e) => return super::bad_input(e),
    };
    let clock = match dir.clock() {
        Ok(c) => c,
        Err(e) => return super::bad_input(format!("ckbot trace: {e}")),
    };
    let progress = !args.json && std::io::stdout().is_terminal() && std::io::stderr().is_terminal();
    // Tracks: wires, world, modules (processes.json order), then anything else that logged.
    let mut names: Vec<String> = dir
        .processes()
        .map(|p| p.names().iter().map(ToString::to_string).collect())
        .unwrap_or_default();
    for (name, _) in dir.log_files() {
        if !names.contains(&name) {
            names.push(name);
        }
    }
    let pid_of: BTreeMap<String, u64> = names
        .iter()
        .enumerate()
        .map(|(i, n)| (n.clone(), i as u64 + 2))
        .collect();
    let mut events: Vec<Value> = Vec::new();
    // Metadata: names and order of the tracks.
    let mut meta = vec![
        json!({"name":"process_name","ph":"M","pid":FAULTS_PID,"tid":0,"args":{"name":"faults (launcher timeline)"}}),
        json!({"name":"process_sort_index","ph":"M","pid":FAULTS_PID,"tid":0,"args":{"sort_index":0}}),
    ];
    for (name, pid) in &pid_of {
        let idx = names.iter().position(|n| n == name).unwrap_or(0) + 1;
        meta.push(json!({"name":"process_name","ph":"M","pid":pid,"tid":0,"args":{"name":format!("{name} ({})", super::short_name(name))}}));
        meta.push(json!({"name":"process_sort_index","ph":"M","pid":pid,"tid":0,"args":{"sort_index":idx}}));
        meta.push(json!({"name":"thread_name","ph":"M","pid":pid,"tid":STEP_TID,"args":{"name":"steps and events"}}));
        meta.push(json!({"name":"thread_name","ph":"M","pid":pid,"tid":FAULT_TID,"args":{"name":"faults"}}));
    }

    // Logs: spans and events.
    if progress {
        eprint!("trace: reading logs...");
    }
    for l in super::read_all_logs(&dir) {
        let Some(pid) = pid_of.get(&l.name) else {
            continue;
        };
        let mut a = serde_json::Map::new();
        a.insert("sim_s".into(), json!(l.sim_s));
        a.insert("level".into(), json!(l.level));
        a.insert("target".into(), json!(l.target));
        for (k, v) in &l.fields {
            a.insert(k.clone(), v.clone());
        }
        if l.kind() == "span" {
            events.push(
                json!({"name":l.message(),"cat":"step","ph":"X","ts":l.wall_us,
                "dur":l.dur_us,"pid":pid,"tid":STEP_TID,"args":a}),
            );
        } else {
            events.push(
                json!({"name":l.message(),"cat":"log","ph":"i","s":"t","ts":l.wall_us,
                "pid":pid,"tid":STEP_TID,"args":a}),
            );
        }
    }

    // Faults.
    let faults = dir.faults();
    let wall = |sim_s: f64| super::wall_of_sim(&clock, sim_s);
    for f in &faults {
        let ts = if f.wall_us > 0 {
            f.wall_us as f64
        } else {
            wall(f.sim_s)
        };
        let a = json!({"sim_s":f.sim_s,"action":f.action,"targets":f.targets,"source":f.source});
        let (word, cat) = if super::faults::is_command(&f.kind) {
            ("command", "command")
        } else {
            ("fault", "fault")
        };
        events.push(
            json!({"name":format!("{word}: {}", f.action),"cat":cat,"ph":"i","s":"g",
            "ts":ts,"pid":FAULTS_PID,"tid":FAULT_TID,"args":a}),
        );
        for t in &f.targets {
            if let Some(pid) = pid_of.get(t) {
                events.push(
                    json!({"name":format!("{word}: {}", f.kind),"cat":cat,"ph":"i",
                    "s":"p","ts":ts,"pid":pid,"tid":FAULT_TID,"args":a}),
                );
            }
        }
    }
    let end_sim = dir
        .summary()
        .map(|s| s.sim_seconds)
        .unwrap_or_else(|_| clock.now().as_secs_f64());
    for w in super::faults::windows(&faults) {
        if let Some(pid) = pid_of.get(&w.target) {
            let to = w.to_s.unwrap_or(end_sim).max(w.from_s);
            events.push(
                json!({"name":w.kind,"cat":"fault","ph":"X","ts":wall(w.from_s),
                "dur":(wall(to) - wall(w.from_s)).max(1.0),"pid":pid,"tid":FAULT_TID,
                "args":{"from_sim_s":w.from_s,"to_sim_s":w.to_s}}),
            );
        }
    }

    // Bus counters from the recordings.
    if progress {
        eprint!("\rtrace: reading bus recordings...");
    }
    for (bus_name, path) in dir.bus_logs() {
        let Some(wire_name) = super::segment_of_bus(&bus_name).map(ProcessName::Wire) else {
            continue;
        };
        let Some(pid) = pid_of.get(&wire_name.to_string()).copied() else {
            continue;
        };
        meta.push(json!({"name":"thread_name","ph":"M","pid":pid,"tid":COUNTER_TID,"args":{"name":"bus"}}));
        let text = std::fs::read_to_string(&path).unwrap_or_default();
        let mut bins: BTreeMap<u64, BTreeMap<&'static str, u64>> = BTreeMap::new();
        for line in text.lines() {
            if let Ok((ts, _, frame)) = bus::candump::parse_line(line) {
                let sim = super::sim_of_candump(&clock, ts);
                let bin = (sim / BIN_S) as u64;
                *bins
                    .entry(bin)
                    .or_default()
                    .entry(class_name(frame.id()))
                    .or_insert(0) += 1;
            }
        }
        let Some(last) = bins.keys().next_back().copied() else {
            continue;
        };
        let classes: Vec<&'static str> = {
            let mut c: Vec<&'static str> = bins.values().flat_map(|m| m.keys().copied()).collect();
            c.sort_unstable();
            c.dedup();
            c
        };
        // Every bin, empty ones too, so a silent bus reads as zero rather than a held value.
        for bin in 0..=last + 1 {
            let counts = bins.get(&bin);
            let mut a = serde_json::Map::new();
            for c in &classes {
                let n = counts.and_then(|m| m.get(c)).copied().unwrap_or(0);
                a.insert((*c).into(), json!(n as f64 / BIN_S));
            }
            events.push(
                json!({"name":format!("{bus_name} frames/s"),"cat":"bus","ph":"C",
                "ts":wall(bin as f64 * BIN_S),"pid":pid,"tid":COUNTER_TID,"args":a}),
            );
        }
    }

    // One timeline: sorted by time (stable, so a track's own order is kept on ties).
    events.sort_by(|a, b| {
        a["ts"]
            .as_f64()
            .unwrap_or(0.0)
            .total_cmp(&b["ts"].as_f64().unwrap_or(0.0))
    });
    let out_path = args
        .out
        .clone()
        .unwrap_or_else(|| dir.path().join("trace").join("trace.json"));
    // The default folder is the run's own; a folder given with --out must exist (a typo
    // would otherwise grow a tree of folders).
    if let Some(parent) = out_path.parent()
        && !parent.as_os_str().is_empty()
    {
        if args.out.is_some() && !parent.is_dir() {
            return super::bad_input(format!(
                "ckbot trace: --out {}: folder {} does not exist",
                out_path.display(),
                parent.display()
            ));
        }
        std::fs::create_dir_all(parent)?;
    }
    let file = std::fs::File::create(&out_path)
        .map_err(|e| anyhow::anyhow!("writing {}: {e}", out_path.display()))?;
    let mut w = std::io::BufWriter::new(file);
    w.write_all(b"{\"displayTimeUnit\":\"ms\",\"otherData\":")?;
    serde_json::to_writer(
        &mut w,
        &json!({"run_dir": dir.path().display().to_string(), "clock": "wall-clock unix microseconds",
                "epoch_unix_us": clock.epoch_unix_us, "speed": clock.speed}),
    )?;
    w.write_all(b",\"traceEvents\":[\n")?;
    let total = meta.len() + events.len();
    for (i, e) in meta.iter().chain(events.iter()).enumerate() {
        serde_json::to_writer(&mut w, e)?;
        w.write_all(if i + 1 < total { b",\n" } else { b"\n" })?;
    }
    w.write_all(b"]}\n")?;
    w.flush()?;
    if progress {
        eprintln!("\r{:40}", "");
    }
    if args.json {
        println!(
            "{}",
            json!({"out": out_path.display().to_string(), "events": total, "processes": names.len()})
        );
    } else {
        println!(
            "wrote {} ({total} events, {} processes); open it in https://ui.perfetto.dev or chrome://tracing",
            out_path.display(),
            names.len()
        );
    }
    Ok(0)
}
