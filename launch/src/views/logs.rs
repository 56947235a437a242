//! `ckbot logs [-f] [-n NODE] [--level L] [--grep RE] [--since T]`: every process's JSON log
//! merged into one timeline (wall clock order), one line each:
//!
//! ```text
//! [m12]    2.004s INFO  peer joined peer=21
//! [w0]     0.000s INFO  wire up segment=0 timing="Ideal"
//! ```
//!
//! The prefix names the process (`m12` = module 0x12, `w0` = wire of can0, `world`), then sim
//! seconds (`-` before power-on), level, message and fields. Coloured on a terminal. With `-f`
//! it follows a live run until its launcher exits, holding lines back a fraction of a second so
//! lines of different processes still come out in time order.

use std::collections::HashMap;
use std::io::{IsTerminal, Write};
use std::path::PathBuf;
use std::time::Duration;

use clap::Args;
use regex::Regex;

use super::LogLine;
use crate::rundir::RunDir;

#[derive(Args, Debug, Clone)]
pub struct LogsArgs {
    /// Run folder (default: the newest under runs/).
    #[arg(long)]
    pub run_dir: Option<PathBuf>,
    /// Follow a live run: print new lines as they come, until the launcher exits.
    #[arg(short = 'f', long)]
    pub follow: bool,
    /// Only these processes: node id (0x12, 18, m12) or name (wire-can0, world). Repeatable.
    #[arg(short = 'n', long = "node", value_name = "NODE")]
    pub nodes: Vec<String>,
    /// Lowest level shown: error, warn, info, debug, trace.
    #[arg(long, value_name = "L")]
    pub level: Option<String>,
    /// Only lines whose text matches this regular expression.
    #[arg(long, value_name = "RE")]
    pub grep: Option<String>,
    /// Only lines at or after this sim time (seconds).
    #[arg(long, value_name = "T")]
    pub since: Option<f64>,
    /// Also show span lines (one per closed state machine step at --log-level debug).
    #[arg(long)]
    pub spans: bool,
    /// Print the selected lines as they are stored (JSON lines), merged.
    #[arg(long)]
    pub json: bool,
}

fn severity(level: &str) -> u8 {
    match level.to_ascii_uppercase().as_str() {
        "TRACE" => 0,
        "DEBUG" => 1,
        "INFO" => 2,
        "WARN" | "WARNING" => 3,
        "ERROR" => 4,
        _ => 2,
    }
}

struct Filter {
    nodes: Vec<String>,
    min_level: u8,
    grep: Option<Regex>,
    since: Option<f64>,
    spans: bool,
}

impl Filter {
    fn keep(&self, l: &LogLine, text: &str) -> bool {
        if !self.spans && l.kind() == "span" {
            return false;
        }
        if severity(l.level()) < self.min_level {
            return false;
        }
        if !self.nodes.is_empty() && !self.nodes.iter().any(|n| super::matches_node(n, &l.name)) {
            return false;
        }
        if let Some(t) = self.since
            && l.sim_s().is_none_or(|s| s < t)
        {
            return false;
        }
        if let Some(re) = &self.grep
            && !re.is_match(text)
        {
            return false;
        }
        true
    }
}

fn field_text(key: &str, v: &serde_json::Value) -> String {
    // Node ids read as the bus writes them.
    if matches!(
        key,
        "peer" | "from" | "to" | "node" | "target" | "coordinator"
    ) && let Some(n) = v.as_u64().filter(|n| *n <= 0xFF)
    {
        return format!("{n:#04x}");
    }
    match v {
        serde_json::Value::String(s) if !s.contains(' ') && !s.is_empty() => s.clone(),
        other => other.to_string(),
    }
}

/// The plain text of a line (what `--grep` matches and what is printed without colour).
pub fn format_plain(l: &LogLine) -> (String, String, String) {
    let prefix = format!("[{}]", super::short_name(&l.name));
    let sim = l
        .sim_s()
        .map(|s| format!("{s:9.3}s"))
        .unwrap_or_else(|| format!("{:>10}", "-"));
    let mut rest = String::new();
    if l.kind() == "span" {
        rest.push_str(&format!("span {} {}us", l.message(), l.dur_us));
    } else {
        rest.push_str(l.message());
    }
    for (k, v) in &l.fields {
        rest.push_str(&format!(" {k}={}", field_text(k, v)));
    }
    (prefix, sim, rest)
}

const COLOURS: [&str; 6] = ["36", "32", "33", "35", "34", "31"];

fn colour_of(name: &str) -> &'static str {
    let h = name
        .bytes()
        .fold(0u32, |h, b| h.wrapping_mul(31).wrapping_add(b as u32));
    COLOURS[(h as usize) % COLOURS.len()]
}

fn render(l: &LogLine, colour: bool) -> (String, String) {
    let (prefix, sim, rest) = format_plain(l);
    let level = l.level().to_ascii_uppercase();
    let plain = format!("{prefix:<8}{sim} {level:<5} {rest}");
    if !colour {
        return (plain.clone(), plain);
    }
    let lc = match level.as_str() {
        "ERROR" => "1;31",
        "WARN" => "33",
        "DEBUG" | "TRACE" => "2",
        _ => "0",
    };
    let coloured = format!(
        "\x1b[{}m{prefix:<8}\x1b[0m{sim} \x1b[{lc}m{level:<5}\x1b[0m {rest}",
        colour_of(&l.name)
    );
    (plain, coloured)
}

/// The launcher's timeline (and `ckbot top`'s actions) from `faults.jsonl`, as `[launcher]`
/// lines: faults at WARN, commands at INFO, so a merged log says what was done to the swarm.
fn fault_lines(dir: &RunDir, offset: &mut u64) -> Vec<LogLine> {
    let path = super::faults::path(dir.path());
    super::read_new_lines(&path, offset)
        .iter()
        .filter_map(|t| serde_json::from_str::<super::faults::FaultLine>(t).ok())
        .filter(|f| f.wall_us > 0)
        .filter_map(|f| {
            let command = super::faults::is_command(&f.kind);
            LogLine::from_value(
                serde_json::json!({
                    "kind": "event",
                    "wall_us": f.wall_us,
                    "sim_s": f.sim_s,
                    "node": null,
                    "role": "launcher",
                    "name": "launcher",
                    "level": if command { "INFO" } else { "WARN" },
                    "target": "ckbot::timeline",
                    "message": format!("{} {}", if command { "command" } else { "fault" }, f.kind),
                    "fields": {"action": f.action, "targets": f.targets.join(","), "source": f.source},
                }),
                "launcher",
            )
        })
        .collect()
}

pub fn run(args: &LogsArgs) -> anyhow::Result<i32> {
    let dir = match super::run_dir(&args.run_dir, "logs") {
        Ok(d) => d,
        Err(e) => return super::bad_input(e),
    };
    let grep = match args.grep.as_deref().map(Regex::new).transpose() {
        Ok(g) => g,
        Err(e) => return super::bad_input(format!("ckbot logs: --grep: {e}")),
    };
    if let Some(l) = &args.level
        && !matches!(
            l.to_ascii_lowercase().as_str(),
            "error" | "warn" | "info" | "debug" | "trace"
        )
    {
        return super::bad_input(format!(
            "ckbot logs: --level {l}: use error, warn, info, debug or trace"
        ));
    }
    // A selector that names no process of the run would silently show nothing.
    let mut names: Vec<String> = dir
        .processes()
        .map(|p| p.names().iter().map(|n| n.to_string()).collect())
        .unwrap_or_default();
    names.push("launcher".into());
    if let Some(sel) = args
        .nodes
        .iter()
        .find(|sel| !names.iter().any(|n| super::matches_node(sel, n)))
    {
        return super::bad_input(format!(
            "ckbot logs: -n {sel}: no process of the run in {} is {sel} (a node id like 0x12, 18 or m12, or a name: {})",
            dir.path().display(),
            names.join(", ")
        ));
    }
    let filter = Filter {
        nodes: args.nodes.clone(),
        min_level: args.level.as_deref().map(severity).unwrap_or(0),
        grep,
        since: args.since,
        spans: args.spans,
    };
    let colour =
        !args.json && std::io::stdout().is_terminal() && std::env::var_os("NO_COLOR").is_none();
    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::new(stdout.lock());
    let emit = |l: &LogLine, out: &mut dyn Write| -> std::io::Result<()> {
        let (plain, shown) = render(l, colour);
        if !filter.keep(l, &plain) {
            return Ok(());
        }
        if args.json {
            writeln!(out, "{}", l.value)
        } else {
            writeln!(out, "{shown}")
        }
    };
    if !args.follow {
        let mut all = super::read_all_logs(&dir);
        let mut off = 0;
        all.extend(fault_lines(&dir, &mut off));
        all.sort_by_key(|l| l.wall_us);
        for l in all {
            if emit(&l, &mut out).is_err() {
                return Ok(0); // reader went away (a pipe into head)
            }
        }
        out.flush().ok();
        return Ok(0);
    }
    // Follow: read what each file gained, hold lines back briefly, emit in time order.
    const HOLD_US: u64 = 300_000;
    let mut offsets: HashMap<PathBuf, u64> = HashMap::new();
    let mut pending: Vec<LogLine> = Vec::new();
    let mut faults_offset = 0;
    loop {
        let live = dir.is_live();
        pending.extend(fault_lines(&dir, &mut faults_offset));
        for (name, path) in dir.log_files() {
            let off = offsets.entry(path.clone()).or_insert(0);
            for text in super::read_new_lines(&path, off) {
                if let Some(l) = LogLine::parse(&text, &name) {
                    pending.push(l);
                }
            }
        }
        pending.sort_by_key(|l| l.wall_us);
        let cut = if live {
            bus::logfmt::wall_us().saturating_sub(HOLD_US)
        } else {
            u64::MAX
        };
        let split = pending.partition_point(|l| l.wall_us <= cut);
        for l in pending.drain(..split) {
            if emit(&l, &mut out).is_err() {
                return Ok(0);
            }
        }
        if out.flush().is_err() {
            return Ok(0);
        }
        if !live {
            return Ok(0);
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn formats_a_line() {
        let l = LogLine::parse(
            r#"{"kind":"event","wall_us":5,"sim_s":2.0041,"node":18,"role":"module","name":"module-0x12","level":"INFO","target":"t","message":"peer joined","fields":{"peer":21}}"#,
            "module-0x12",
        )
        .unwrap();
        let (plain, coloured) = render(&l, true);
        assert_eq!(plain, "[m12]       2.004s INFO  peer joined peer=0x15");
        assert!(coloured.contains("\x1b["));
        assert_eq!(severity("warn"), 3);
    }
}
