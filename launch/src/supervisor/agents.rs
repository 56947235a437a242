//! The launcher's end of the host agents (`ckbot host`, [`crate::hosts::agent`]) of a run
//! across hosts: each agent is started here with two pipes, and the processes of its host are
//! started, signalled and reaped through it. A reader thread turns the agent's lines into
//! events and wakes the run loop ([`super::wakeup::poke`]); an agent whose stdout closes is
//! gone, and so are its host's processes (they die with it).

use std::cell::RefCell;
use std::collections::BTreeMap;
use std::io::{BufRead, Write};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::rc::Rc;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::Context as _;

use crate::hosts::agent::{FromAgent, ToAgent};

/// What a child's end looked like, as the agent's wait4 saw it.
#[derive(Clone, Copy, Debug)]
pub(super) struct RemoteExit {
    pub(super) status: i32,
    pub(super) cpu_seconds: f64,
    pub(super) max_rss_kb: u64,
}

pub(super) struct AgentLink {
    pub(super) host: u8,
    pub(super) prefix: String,
    process: Child,
    stdin: Option<ChildStdin>,
    events: mpsc::Receiver<FromAgent>,
    /// Ends reported and not yet taken by their child.
    exits: BTreeMap<u32, RemoteExit>,
    /// False once the agent's stdout closed (it died or exited).
    pub(super) alive: bool,
    /// Its death was handled (the host's processes counted dead, its files removed).
    pub(super) mourned: bool,
}

pub(super) type SharedAgent = Rc<RefCell<AgentLink>>;

impl AgentLink {
    /// Starts `ckbot host` for host `host` and waits for it to say it is ready.
    pub(super) fn start(host: u8, prefix: &str, stderr: &std::path::Path) -> anyhow::Result<Self> {
        let exe = std::env::current_exe().context("locating the ckbot binary")?;
        let err = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(stderr)?;
        let mut cmd = Command::new(exe);
        cmd.arg("host")
            .arg("--host")
            .arg(host.to_string())
            .arg("--prefix")
            .arg(prefix)
            // The agent's children carry the run's prefix family, so sweeps find them.
            .env("CKBOT_PREFIX", prefix)
            .env("CKBOT_PARENT_PID", std::process::id().to_string())
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(err);
        crate::signal::dies_with_this_process(&mut cmd);
        let mut process = cmd
            .spawn()
            .with_context(|| format!("starting the agent of host {host}"))?;
        let stdout = process.stdout.take().expect("piped");
        let stdin = process.stdin.take();
        let (tx, events) = mpsc::channel();
        std::thread::Builder::new()
            .name(format!("agent-{host}"))
            .spawn(move || {
                for line in std::io::BufReader::new(stdout).lines() {
                    let Ok(line) = line else { break };
                    match serde_json::from_str::<FromAgent>(&line) {
                        Ok(e) => {
                            if tx.send(e).is_err() {
                                break;
                            }
                            super::wakeup::poke();
                        }
                        Err(e) => {
                            tracing::warn!(host, error = %e, line, "agent said something else")
                        }
                    }
                }
                // EOF: the agent is gone; the closed channel says so.
                super::wakeup::poke();
            })?;
        let mut link = AgentLink {
            host,
            prefix: prefix.to_string(),
            process,
            stdin,
            events,
            exits: BTreeMap::new(),
            alive: true,
            mourned: false,
        };
        match link.next_event(Instant::now() + Duration::from_secs(20)) {
            Some(FromAgent::Ready { .. }) => Ok(link),
            other => anyhow::bail!("the agent of host {host} did not start: {other:?}"),
        }
    }

    /// The next event before `deadline` (ends are kept for their children); `None` when the
    /// agent is gone or the deadline passed.
    fn next_event(&mut self, deadline: Instant) -> Option<FromAgent> {
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.events.recv_timeout(left) {
                Ok(FromAgent::Exited {
                    pid,
                    status,
                    cpu_seconds,
                    max_rss_kb,
                }) => {
                    self.exits.insert(
                        pid,
                        RemoteExit {
                            status,
                            cpu_seconds,
                            max_rss_kb,
                        },
                    );
                }
                Ok(e) => return Some(e),
                Err(mpsc::RecvTimeoutError::Timeout) => return None,
                Err(mpsc::RecvTimeoutError::Disconnected) => {
                    self.alive = false;
                    return None;
                }
            }
        }
    }

    /// Takes what arrived without waiting.
    pub(super) fn poll(&mut self) {
        let _ = self.next_event(Instant::now());
    }

    fn send(&mut self, cmd: &ToAgent) -> anyhow::Result<()> {
        let stdin = self.stdin.as_mut().context("agent closed")?;
        writeln!(stdin, "{}", serde_json::to_string(cmd)?)?;
        stdin.flush()?;
        Ok(())
    }

    /// Starts a process on the agent's host; its pid.
    pub(super) fn spawn(
        &mut self,
        name: &str,
        role: &str,
        spec: &str,
        stderr: &std::path::Path,
    ) -> anyhow::Result<u32> {
        if !self.alive {
            anyhow::bail!("host {} is down (its agent is gone)", self.host);
        }
        self.send(&ToAgent::Spawn {
            name: name.to_string(),
            role: role.to_string(),
            spec: spec.to_string(),
            prefix: self.prefix.clone(),
            stderr: Some(stderr.display().to_string()),
        })?;
        let deadline = Instant::now() + Duration::from_secs(20);
        match self.next_event(deadline) {
            Some(FromAgent::Spawned { pid: Some(pid), .. }) => Ok(pid),
            Some(FromAgent::Spawned { error, .. }) => {
                anyhow::bail!("host {}: {}", self.host, error.unwrap_or_default())
            }
            other => anyhow::bail!(
                "host {}: no answer to starting {name}: {other:?}",
                self.host
            ),
        }
    }

    /// Signals one of its processes (a failed write means the agent is gone: so is the child).
    pub(super) fn signal(&mut self, pid: u32, signal: i32) {
        if self.alive {
            let _ = self.send(&ToAgent::Signal { pid, signal });
        }
    }

    /// The end of `pid`, once reported.
    pub(super) fn take_exit(&mut self, pid: u32) -> Option<RemoteExit> {
        self.exits.remove(&pid)
    }

    /// Closes its stdin (it stops its children and exits) and waits for it.
    pub(super) fn close(&mut self) {
        self.stdin = None;
        let deadline = Instant::now() + Duration::from_secs(6);
        while Instant::now() < deadline {
            if let Ok(Some(_)) = self.process.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = self.process.kill();
        let _ = self.process.wait();
    }

    /// The agent's pid (the tests SIGKILL it).
    pub(super) fn pid(&self) -> u32 {
        self.process.id()
    }
}
