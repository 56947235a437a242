//! `ckbot host`: the agent of one host of a run across hosts. It starts that host's processes
//! for the launcher, carries out the signals chaos needs there (kill, pause, resume cannot
//! cross a network as signals) and reports every end back with its CPU time and peak memory.
//!
//! It speaks JSON lines: commands in ([`ToAgent`]), events out ([`FromAgent`]). Two ways:
//! - **emulated host** (`--hosts N` on one machine): the launcher starts it with `--prefix`
//!   and speaks over its stdin and stdout; every host shares the run folder.
//! - **a machine of its own** (`ckbot host --connect <launcher>:<port> --host K`, the launcher
//!   run with `--agents-at`): it connects over TCP, says hello (its host number, its build,
//!   where its bridge listens), is told the run's prefix, keeps its part of the run folder in
//!   `runs/<run>-host<K>/` and mirrors what its processes write there to the launcher
//!   ([`super::mirror`]); the launcher sends it the run's clock file the same way.
//!
//! Its children die with it (`PR_SET_PDEATHSIG`): a SIGKILLed agent takes its host's
//! processes down, and a new agent first removes what they left in that host's shared memory.
//! When its input closes (the launcher is gone, or done) it stops its children (SIGTERM, then
//! SIGKILL), sends what is left of its folder, and exits.

use std::collections::BTreeSet;
use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

use anyhow::Context as _;
use serde::{Deserialize, Serialize};

use super::mirror::{self, Change, Outbox};
use crate::signal::Signal;

/// The version of this protocol: an agent and a launcher of different ones do not talk (the
/// launcher refuses the hello), nor do different builds of ckbot (their specs may differ).
pub const PROTOCOL: u32 = 1;

/// The roles an agent starts (`ckbot <role> <spec>`): the run's processes, nothing else of
/// ckbot, whatever a launcher asks.
pub const ROLES: [&str; 6] = ["module", "wire", "world", "submodule", "camera", "bridge"];

/// This build, as an agent says it in its hello.
pub fn build_id() -> String {
    format!("ckbot {} protocol {PROTOCOL}", env!("CARGO_PKG_VERSION"))
}

/// A command for an agent.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "op", rename_all = "lowercase")]
pub enum ToAgent {
    /// Start `ckbot <role> <spec>` under `prefix` (the process `name`).
    Spawn {
        name: String,
        role: String,
        spec: String,
        prefix: String,
        /// A file its stderr is appended to (the run folder's `logs/<name>.stderr` when the
        /// host shares it); else the agent's own stderr.
        #[serde(default)]
        stderr: Option<String>,
    },
    /// Send `signal` (a signal number) to one of the agent's own children.
    Signal { pid: u32, signal: i32 },
    /// The answer to a hello: the run this agent serves (a connected agent only).
    Welcome {
        /// This host's iceoryx2 prefix.
        prefix: String,
        /// The run folder's name (the agent keeps its part in `<runs>/<run>-host<k>/`).
        run: String,
        /// The launcher's run folder, as paths in specs name it.
        run_dir: String,
    },
    /// The launcher does not take this agent, and why.
    Refused { why: String },
    /// Write `data` to `path` (relative) in the agent's part of the run folder: the run's
    /// clock file, which its processes wait for at power-on.
    Put { path: String, data: String },
}

/// What an agent reports.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "event", rename_all = "lowercase")]
pub enum FromAgent {
    /// The agent runs and has cleaned its host's shared memory.
    Ready { host: u8, pid: u32 },
    /// The answer to a spawn: the pid, or why not.
    Spawned {
        name: String,
        pid: Option<u32>,
        error: Option<String>,
    },
    /// A child ended: its wait status, CPU time and peak RSS from `wait4`.
    Exited {
        pid: u32,
        status: i32,
        cpu_seconds: f64,
        max_rss_kb: u64,
    },
    /// The first line of a connected agent.
    Hello {
        host: u8,
        /// [`build_id`].
        build: String,
        /// The Zenoh endpoint its host's bridge will listen on.
        bridge_at: String,
    },
    /// A file of its part of the run folder is now `data` ([`mirror`]).
    Put { path: String, data: String },
    /// Whole lines were appended to a file of its part of the run folder.
    Append { path: String, data: String },
}

impl From<Change> for FromAgent {
    fn from(c: Change) -> Self {
        match c {
            Change::Put { path, data } => FromAgent::Put { path, data },
            Change::Append { path, data } => FromAgent::Append { path, data },
        }
    }
}

/// `ckbot host` arguments: `--connect` on a machine of its own, `--prefix` when the launcher
/// starts it for an emulated host.
#[derive(Clone, Debug, clap::Args)]
pub struct HostArgs {
    /// This host's number in the run (1 and up; 0 is the launcher's).
    #[arg(long)]
    pub host: u8,
    /// Connect to the launcher at ADDR (`host:port`; the first machine runs `ckbot launch
    /// <scenario> --hosts N --agents-at <addr>:<port>`), retrying for --wait seconds.
    #[arg(long, value_name = "ADDR", conflicts_with = "prefix")]
    pub connect: Option<String>,
    /// With --connect: the Zenoh endpoint this host's bridge listens on (default
    /// `tcp/<this machine's address toward the launcher>:<a free port>`).
    #[arg(long, value_name = "ENDPOINT", requires = "connect")]
    pub bridge_at: Option<String>,
    /// With --connect: where this host keeps its part of the run folder.
    #[arg(long, default_value = crate::rundir::RUNS, requires = "connect")]
    pub runs: PathBuf,
    /// With --connect: how long to try to reach the launcher, seconds.
    #[arg(long, default_value_t = 120.0, requires = "connect")]
    pub wait: f64,
    /// (set by the launcher of an emulated host) This host's iceoryx2 prefix.
    #[arg(long)]
    pub prefix: Option<String>,
}

/// The children this agent started and has not reaped.
#[derive(Default)]
struct Children {
    pids: BTreeSet<u32>,
}

/// Where the agent's events go (its stdout, or its connection to the launcher).
type Out = Arc<Mutex<Box<dyn Write + Send>>>;

/// Sends one event; false once the other end is gone.
fn say(out: &Mutex<Box<dyn Write + Send>>, event: &FromAgent) -> bool {
    let Ok(mut out) = out.lock() else {
        return false;
    };
    let line = serde_json::to_string(event).expect("plain events");
    writeln!(out, "{line}").and_then(|()| out.flush()).is_ok()
}

/// A connected agent's part of the run folder: where it is, and what of it is sent.
struct Part {
    root: PathBuf,
    outbox: Arc<Mutex<Outbox>>,
}

impl Part {
    /// The stderr file of process `name` in this part (`logs/<name>.stderr`; a name from the
    /// launcher is one file name here, whatever it holds).
    fn stderr_of(&self, name: &str) -> PathBuf {
        let safe = one_file_name(name);
        self.root.join("logs").join(format!("{safe}.stderr"))
    }
}

/// Runs the agent until its input closes.
pub fn run(args: &HostArgs) -> anyhow::Result<i32> {
    match (&args.connect, &args.prefix) {
        (Some(addr), _) => run_connected(args, addr),
        (None, Some(prefix)) => {
            shell::die_with_parent();
            let out: Out = Arc::new(Mutex::new(Box::new(std::io::stdout())));
            serve(args.host, prefix, std::io::stdin().lock(), out, None)
        }
        (None, None) => {
            eprintln!(
                "ckbot host: give --connect <launcher>:<port> (the launcher runs `ckbot launch <scenario> --hosts N --agents-at <addr>:<port>`)"
            );
            Ok(crate::EXIT_BAD_INPUT.into())
        }
    }
}

/// `ckbot host --connect`: reaches the launcher, says hello, serves the run it is welcomed to.
fn run_connected(args: &HostArgs, addr: &str) -> anyhow::Result<i32> {
    let deadline = Instant::now() + Duration::from_secs_f64(args.wait.max(0.0));
    let stream = loop {
        match std::net::TcpStream::connect(addr) {
            Ok(s) => break s,
            Err(e) if Instant::now() < deadline => {
                eprintln!(
                    "ckbot host {}: waiting for the launcher at {addr} ({e})",
                    args.host
                );
                std::thread::sleep(Duration::from_secs(1));
            }
            Err(e) => {
                eprintln!("ckbot host {}: no launcher at {addr}: {e}", args.host);
                return Ok(crate::EXIT_BAD_INPUT.into());
            }
        }
    };
    stream.set_nodelay(true)?;
    let bridge_at = match &args.bridge_at {
        Some(b) => b.clone(),
        None => {
            // This machine's address on the way to the launcher, and a port free on it now.
            let ip = stream.local_addr()?.ip();
            let port = std::net::TcpListener::bind((ip, 0))?.local_addr()?.port();
            format!("tcp/{}", std::net::SocketAddr::new(ip, port))
        }
    };
    let out: Out = Arc::new(Mutex::new(Box::new(stream.try_clone()?)));
    say(
        &out,
        &FromAgent::Hello {
            host: args.host,
            build: build_id(),
            bridge_at: bridge_at.clone(),
        },
    );
    let mut input = std::io::BufReader::new(stream);
    let mut line = String::new();
    input
        .read_line(&mut line)
        .with_context(|| format!("reading the launcher's answer from {addr}"))?;
    let (prefix, run, run_dir) = match serde_json::from_str::<ToAgent>(&line) {
        Ok(ToAgent::Welcome {
            prefix,
            run,
            run_dir,
        }) => (prefix, run, run_dir),
        Ok(ToAgent::Refused { why }) => {
            eprintln!(
                "ckbot host {}: the launcher at {addr} refused: {why}",
                args.host
            );
            return Ok(crate::EXIT_BAD_INPUT.into());
        }
        other => anyhow::bail!(
            "the launcher at {addr} did not welcome host {}: {other:?}",
            args.host
        ),
    };
    // A run name from another machine becomes one folder name here, nothing more.
    let safe = one_file_name(&run);
    let root = args.runs.join(format!("{safe}-host{}", args.host));
    std::fs::create_dir_all(&root).with_context(|| format!("creating {}", root.display()))?;
    // Absolute: its processes' specs name it, and they must not depend on the agent's cwd.
    let root = root.canonicalize()?;
    let outbox = Outbox::new(&root).with_context(|| format!("creating {}", root.display()))?;
    eprintln!(
        "ckbot host {}: serving run {run} of {addr} (its folder there: {run_dir}), bridge at {bridge_at}, this host's part of the folder: {}",
        args.host,
        root.display()
    );
    let part = Part {
        root,
        outbox: Arc::new(Mutex::new(outbox)),
    };
    serve(args.host, &prefix, input, out, Some(part))
}

/// Serves the launcher: starts, signals and reaps this host's processes until `input` ends.
fn serve(
    host: u8,
    prefix: &str,
    input: impl BufRead,
    out: Out,
    part: Option<Part>,
) -> anyhow::Result<i32> {
    // What a previous agent's children left (they died with it, unable to clean up).
    let removed = crate::shm::remove(prefix);
    let children = Arc::new((Mutex::new(Children::default()), Condvar::new()));
    if let Some(part) = &part {
        let outbox = part.outbox.clone();
        let out = out.clone();
        std::thread::Builder::new()
            .name("mirror".into())
            .spawn(move || {
                if let Err(e) = mirror::watch(&outbox, |c| say(&out, &c.into())) {
                    eprintln!("ckbot host {host}: mirror stopped: {e}");
                }
            })?;
    }
    say(
        &out,
        &FromAgent::Ready {
            host,
            pid: std::process::id(),
        },
    );
    eprintln!(
        "ckbot host {host}: agent up (pid {}), removed {removed} files of {prefix}",
        std::process::id(),
    );
    // The reaper: blocks in wait4 while there are children, on the condvar while there are
    // none (wait4 would return ECHILD at once): never a spin.
    {
        let out = out.clone();
        let children = children.clone();
        std::thread::Builder::new()
            .name("reaper".into())
            .spawn(move || reap_forever(&out, &children))?;
    }
    let exe = std::env::current_exe()?;
    for line in input.lines() {
        let Ok(line) = line else { break };
        if line.trim().is_empty() {
            continue;
        }
        let cmd: ToAgent = match serde_json::from_str(&line) {
            Ok(c) => c,
            Err(e) => {
                eprintln!("ckbot host {host}: not a command: {e}: {line}");
                continue;
            }
        };
        match cmd {
            ToAgent::Spawn {
                name,
                role,
                spec,
                prefix,
                stderr,
            } => {
                // A connected agent's processes write to its own part of the run folder.
                let (spec, stderr) = match &part {
                    Some(part) => (
                        local_spec(&spec, &part.root),
                        Some(part.stderr_of(&name).display().to_string()),
                    ),
                    None => (spec, stderr),
                };
                let started = if ROLES.contains(&role.as_str()) {
                    spawn_child(&exe, &role, &spec, &prefix, stderr.as_deref())
                } else {
                    Err(anyhow::anyhow!("{role}: not a role of a run's process"))
                };
                let (pid, error) = match started {
                    Ok(pid) => {
                        let (lock, wake) = &*children;
                        if let Ok(mut c) = lock.lock() {
                            c.pids.insert(pid);
                        }
                        wake.notify_all();
                        (Some(pid), None)
                    }
                    Err(e) => (None, Some(format!("{e:#}"))),
                };
                say(&out, &FromAgent::Spawned { name, pid, error });
            }
            ToAgent::Signal { pid, signal } => {
                let ours = children.0.lock().is_ok_and(|c| c.pids.contains(&pid));
                match Signal::from_number(signal) {
                    Some(s) if ours => {
                        if let Err(e) = crate::signal::send(pid, s) {
                            eprintln!("ckbot host {host}: {s} to {pid}: {e}");
                        }
                    }
                    _ => eprintln!(
                        "ckbot host {host}: signal {signal} to {pid}: not sent (not a child of this agent, or not a signal the runtime sends)"
                    ),
                }
            }
            ToAgent::Put { path, data } => {
                let Some(part) = &part else { continue };
                // Only the clock file: the one thing the launcher writes that processes read.
                if path != "clock.json" {
                    eprintln!("ckbot host {host}: not written (only clock.json is): {path}");
                    continue;
                }
                let to = shell::clock_path(&part.root);
                if let Err(e) = bus::stats::write_whole(&to, data.as_bytes()) {
                    eprintln!("ckbot host {host}: writing {}: {e}", to.display());
                }
            }
            ToAgent::Welcome { .. } | ToAgent::Refused { .. } => {
                eprintln!("ckbot host {host}: unexpected: {line}");
            }
        }
    }
    // The launcher is gone: stop what it started here (SIGTERM, then SIGKILL after 3 s).
    let signal_all = |signal| {
        let pids = children
            .0
            .lock()
            .map(|c| c.pids.clone())
            .unwrap_or_default();
        for pid in pids {
            let _ = crate::signal::send(pid, signal);
        }
    };
    signal_all(Signal::Term);
    {
        // The reaper wakes this when it takes one.
        let (lock, reaped) = &*children;
        if let Ok(c) = lock.lock() {
            let _ = reaped.wait_timeout_while(c, Duration::from_secs(3), |c| !c.pids.is_empty());
        }
    }
    signal_all(Signal::Kill);
    if let Some(part) = &part {
        // What its processes wrote last (final stats, the ends of logs) reaches the launcher
        // before the connection closes.
        let left = part
            .outbox
            .lock()
            .map(|mut o| o.sweep())
            .unwrap_or_default();
        for c in left {
            if !say(&out, &c.into()) {
                break;
            }
        }
    }
    Ok(0)
}

/// `text` (from the launcher) as one plain file name: anything but letters, digits, `-`, `_`
/// and `.` becomes `_`, so no `/` makes it a path.
fn one_file_name(text: &str) -> String {
    text.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || "-_.".contains(c) {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// A process spec with its context's run folder (`ctx.run_dir`) moved to `root`.
fn local_spec(spec: &str, root: &Path) -> String {
    match serde_json::from_str::<serde_json::Value>(spec) {
        Ok(mut v) if v["ctx"]["run_dir"].is_string() => {
            v["ctx"]["run_dir"] = serde_json::Value::String(root.display().to_string());
            v.to_string()
        }
        _ => spec.to_string(),
    }
}

fn spawn_child(
    exe: &std::path::Path,
    role: &str,
    spec: &str,
    prefix: &str,
    stderr: Option<&str>,
) -> anyhow::Result<u32> {
    let err = match stderr {
        Some(path) => Stdio::from(
            std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(path)?,
        ),
        None => Stdio::inherit(),
    };
    let mut cmd = Command::new(exe);
    cmd.arg(role)
        .arg(spec)
        .env("CKBOT_PREFIX", prefix)
        .env("CKBOT_PARENT_PID", std::process::id().to_string())
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(err);
    crate::signal::dies_with_this_process(&mut cmd);
    let child = cmd.spawn()?;
    let pid = child.id();
    // Reaped by the reaper thread with wait4 (for the rusage).
    std::mem::forget(child);
    Ok(pid)
}

fn reap_forever(out: &Mutex<Box<dyn Write + Send>>, children: &(Mutex<Children>, Condvar)) {
    let (lock, wake) = children;
    loop {
        {
            let Ok(mut c) = lock.lock() else { return };
            while c.pids.is_empty() {
                c = match wake.wait(c) {
                    Ok(c) => c,
                    Err(_) => return,
                };
            }
        }
        let mut status = 0;
        // SAFETY: rusage is plain old data.
        let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
        // SAFETY: wait4 for any child of this agent writes into status and usage.
        let pid = unsafe { libc::wait4(-1, &mut status, 0, &mut usage) };
        if pid <= 0 {
            std::thread::sleep(Duration::from_millis(50));
            continue;
        }
        if let Ok(mut c) = lock.lock() {
            c.pids.remove(&(pid as u32));
        }
        // The agent's stop waits for its children to be gone.
        wake.notify_all();
        let tv = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 / 1e6;
        say(
            out,
            &FromAgent::Exited {
                pid: pid as u32,
                status,
                cpu_seconds: tv(usage.ru_utime) + tv(usage.ru_stime),
                max_rss_kb: usage.ru_maxrss as u64,
            },
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn commands_and_events_are_one_json_line_each_and_read_back() {
        let cmd = ToAgent::Spawn {
            name: "module-0x6c".into(),
            role: "module".into(),
            spec: "{\"a\":\"b\\nc\"}".into(),
            prefix: "ckb1_h1_".into(),
            stderr: None,
        };
        let line = serde_json::to_string(&cmd).unwrap();
        assert!(!line.contains('\n'));
        assert_eq!(serde_json::from_str::<ToAgent>(&line).unwrap(), cmd);
        let ev = FromAgent::Exited {
            pid: 7,
            status: 9,
            cpu_seconds: 0.5,
            max_rss_kb: 3000,
        };
        let line = serde_json::to_string(&ev).unwrap();
        assert_eq!(serde_json::from_str::<FromAgent>(&line).unwrap(), ev);
        assert!(serde_json::from_str::<ToAgent>("{\"op\":\"format\"}").is_err());
    }

    #[test]
    fn a_connected_agents_processes_write_to_its_part_of_the_run_folder() {
        let spec = r#"{"ctx":{"prefix":"p_","run_dir":"/launcher/runs/r","name":"module-0x6c"},"segment":0}"#;
        let local: serde_json::Value =
            serde_json::from_str(&local_spec(spec, Path::new("/here/runs/r-host1"))).unwrap();
        assert_eq!(local["ctx"]["run_dir"], "/here/runs/r-host1");
        assert_eq!(local["ctx"]["prefix"], "p_");
        assert_eq!(local["segment"], 0);
        // Not a spec with a context: left as it came.
        assert_eq!(local_spec("{\"a\":1}", Path::new("/x")), "{\"a\":1}");
        let dir = tempfile::tempdir().unwrap();
        let part = Part {
            root: dir.path().to_path_buf(),
            outbox: Arc::new(Mutex::new(Outbox::new(dir.path()).unwrap())),
        };
        assert_eq!(
            part.stderr_of("../../etc/passwd"),
            dir.path().join("logs").join(".._.._etc_passwd.stderr")
        );
        assert!(!ROLES.contains(&"launch") && !ROLES.contains(&"clean"));
    }
}
