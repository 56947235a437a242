//! `ckbot host`: the agent of one host of a run across hosts. It starts that host's processes
//! for the launcher, carries out the signals chaos needs there (kill, pause, resume cannot
//! cross a network as signals) and reports every end back with its CPU time and peak memory.
//!
//! It speaks JSON lines on its stdin and stdout: commands in ([`ToAgent`]), events out
//! ([`FromAgent`]). Over the two pipes of a local child in the emulation (`--hosts N`), and
//! over any byte stream between machines (`ssh <host> ckbot host --host 1 --prefix ...`).
//! Its children die with it (`PR_SET_PDEATHSIG`): a SIGKILLed agent takes its host's
//! processes down, and a new agent first removes what they left in that host's shared memory.
//! When its stdin closes (the launcher is gone) it stops its children (SIGTERM, then SIGKILL)
//! and exits.

use std::collections::BTreeSet;
use std::io::{BufRead, Write};
use std::process::{Command, Stdio};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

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
}

/// `ckbot host` arguments.
#[derive(Clone, Debug, clap::Args)]
pub struct HostArgs {
    /// This host's number in the run (1 and up; 0 is the launcher's).
    #[arg(long)]
    pub host: u8,
    /// This host's iceoryx2 prefix (the launcher's `<run prefix>h<k>_`).
    #[arg(long)]
    pub prefix: String,
}

/// The children this agent started and has not reaped.
#[derive(Default)]
struct Children {
    pids: BTreeSet<u32>,
}

fn say(out: &Mutex<std::io::Stdout>, event: &FromAgent) {
    if let Ok(mut out) = out.lock() {
        let _ = writeln!(
            out,
            "{}",
            serde_json::to_string(event).expect("plain events")
        );
        let _ = out.flush();
    }
}

/// Runs the agent until its stdin closes.
pub fn run(args: &HostArgs) -> anyhow::Result<i32> {
    shell::die_with_parent();
    // What a previous agent's children left (they died with it, unable to clean up).
    let removed = crate::shm::remove(&args.prefix);
    let out = Arc::new(Mutex::new(std::io::stdout()));
    let children = Arc::new((Mutex::new(Children::default()), Condvar::new()));
    say(
        &out,
        &FromAgent::Ready {
            host: args.host,
            pid: std::process::id(),
        },
    );
    eprintln!(
        "ckbot host {}: agent up (pid {}), removed {removed} files of {}",
        args.host,
        std::process::id(),
        args.prefix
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
    for line in std::io::stdin().lock().lines() {
        let Ok(line) = line else { break };
        if line.trim().is_empty() {
            continue;
        }
        let cmd: ToAgent = match serde_json::from_str(&line) {
            Ok(c) => c,
            Err(e) => {
                eprintln!("ckbot host {}: not a command: {e}: {line}", args.host);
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
                let started = spawn_child(&exe, &role, &spec, &prefix, stderr.as_deref());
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
                if ours {
                    // SAFETY: kill(2) on a child of this agent.
                    unsafe { libc::kill(pid as i32, signal) };
                }
            }
        }
    }
    // The launcher is gone: stop what it started here.
    let pids: Vec<u32> = children
        .0
        .lock()
        .map(|c| c.pids.iter().copied().collect())
        .unwrap_or_default();
    for pid in &pids {
        // SAFETY: kill(2) on our own children.
        unsafe { libc::kill(*pid as i32, libc::SIGTERM) };
    }
    let deadline = Instant::now() + Duration::from_secs(3);
    while Instant::now() < deadline && children.0.lock().is_ok_and(|c| !c.pids.is_empty()) {
        std::thread::sleep(Duration::from_millis(20));
    }
    for pid in children
        .0
        .lock()
        .map(|c| c.pids.clone())
        .unwrap_or_default()
    {
        // SAFETY: as above.
        unsafe { libc::kill(pid as i32, libc::SIGKILL) };
    }
    Ok(0)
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

fn reap_forever(out: &Mutex<std::io::Stdout>, children: &(Mutex<Children>, Condvar)) {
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
}
