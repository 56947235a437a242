//! The launcher's end of the host agents (`ckbot host`, [`crate::hosts::agent`]) of a run
//! across hosts: each agent is started here with two pipes (an emulated host), or connects
//! over TCP from its own machine (`--agents-at`, [`accept`]), and the processes of its host
//! are started, signalled and reaped through it. A reader thread turns the agent's lines into
//! events and wakes the run loop ([`super::wakeup::poke`]), and writes the files a connected
//! agent mirrors into the run folder ([`crate::hosts::mirror`]); an agent whose output ends
//! is gone, and so are its host's processes (they die with it).

use std::cell::RefCell;
use std::collections::BTreeMap;
use std::io::{BufRead, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::rc::Rc;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::Context as _;

use crate::hosts::agent::{FromAgent, ToAgent};
use crate::hosts::mirror::{self, Change};

/// What a child's end looked like, as the agent's wait4 saw it.
#[derive(Clone, Copy, Debug)]
pub(super) struct RemoteExit {
    pub(super) status: i32,
    pub(super) cpu_seconds: f64,
    pub(super) max_rss_kb: u64,
}

/// How the launcher reaches an agent.
enum Reach {
    /// Its child, over two pipes (an emulated host).
    Child(Child),
    /// A connection from its own machine.
    Connected { stream: TcpStream, pid: u32 },
}

pub(super) struct AgentLink {
    pub(super) host: u8,
    pub(super) prefix: String,
    reach: Reach,
    /// Its input (the child's stdin, or the connection); `None` once closed.
    input: Option<Box<dyn Write>>,
    /// The machine of a connected agent (its processes' pids are of that machine).
    pub(super) peer: Option<SocketAddr>,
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
        let stdin = process.stdin.take().expect("piped");
        let events = read_events(host, std::io::BufReader::new(stdout), None)?;
        let mut link = AgentLink {
            host,
            prefix: prefix.to_string(),
            reach: Reach::Child(process),
            input: Some(Box::new(stdin)),
            peer: None,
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
        let input = self.input.as_mut().context("agent closed")?;
        writeln!(input, "{}", serde_json::to_string(cmd)?)?;
        input.flush()?;
        Ok(())
    }

    /// Hands a connected agent the run's clock file (its processes wait for it at power-on,
    /// and a restarted one knows by it that the run is on). An emulated host shares the file.
    pub(super) fn put_clock(&mut self, data: &str) {
        if self.peer.is_some() && self.alive {
            let _ = self.send(&ToAgent::Put {
                path: "clock.json".into(),
                data: data.to_string(),
            });
        }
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

    /// The end of `pid` as reported by `deadline` (blocking on the agent's events until then);
    /// `None` when it has not come or the agent is gone.
    pub(super) fn wait_exit(&mut self, pid: u32, deadline: Instant) -> Option<RemoteExit> {
        loop {
            if let Some(e) = self.exits.remove(&pid) {
                return Some(e);
            }
            if !self.alive {
                return None;
            }
            let _ = self.next_event(deadline);
            if let Some(e) = self.exits.remove(&pid) {
                return Some(e);
            }
            if Instant::now() >= deadline {
                return None;
            }
        }
    }

    /// Closes its input (it stops its children, sends what is left of its files and exits)
    /// and waits for it.
    pub(super) fn close(&mut self) {
        self.input = None;
        if let Reach::Connected { stream, .. } = &self.reach {
            // Dropping our handle would not end a connection its reader thread still holds.
            let _ = stream.shutdown(std::net::Shutdown::Write);
        }
        // Its output ends when it exits; a connected agent's last files come before that.
        let deadline = Instant::now() + Duration::from_secs(6);
        while self.alive && Instant::now() < deadline {
            let _ = self.next_event(deadline);
        }
        match &mut self.reach {
            Reach::Child(process) => {
                if self.alive {
                    let _ = process.kill();
                }
                let _ = process.wait();
            }
            Reach::Connected { stream, .. } => {
                let _ = stream.shutdown(std::net::Shutdown::Both);
            }
        }
    }

    /// The agent's pid (the tests SIGKILL it).
    pub(super) fn pid(&self) -> u32 {
        match &self.reach {
            Reach::Child(p) => p.id(),
            Reach::Connected { pid, .. } => *pid,
        }
    }
}

/// Starts the thread that reads an agent's lines: events to the returned channel (each wakes
/// the run loop), files of a connected agent written into `mirror_root`. The channel closes
/// when the agent's output ends.
fn read_events(
    host: u8,
    lines: impl BufRead + Send + 'static,
    mirror_root: Option<PathBuf>,
) -> anyhow::Result<mpsc::Receiver<FromAgent>> {
    let (tx, events) = mpsc::channel();
    std::thread::Builder::new()
        .name(format!("agent-{host}"))
        .spawn(move || {
            for line in lines.lines() {
                let Ok(line) = line else { break };
                let event = match serde_json::from_str::<FromAgent>(&line) {
                    Ok(e) => e,
                    Err(e) => {
                        tracing::warn!(host, error = %e, line, "agent said something else");
                        continue;
                    }
                };
                let change = match event {
                    FromAgent::Put { path, data } => Change::Put { path, data },
                    FromAgent::Append { path, data } => Change::Append { path, data },
                    e => {
                        if tx.send(e).is_err() {
                            break;
                        }
                        super::wakeup::poke();
                        continue;
                    }
                };
                match &mirror_root {
                    Some(root) => {
                        if let Err(e) = mirror::apply(root, &change) {
                            tracing::warn!(
                                host,
                                error = format!("{e:#}"),
                                "a file of the host not written"
                            );
                        }
                    }
                    None => tracing::warn!(host, "an emulated host sent a file: ignored"),
                }
            }
            // EOF: the agent is gone; the closed channel says so.
            super::wakeup::poke();
        })?;
    Ok(events)
}

/// A connected agent taken for a host, and where its bridge listens.
pub(crate) struct Accepted {
    pub(super) link: AgentLink,
    pub(crate) host: u8,
    pub(crate) bridge_at: String,
    /// The launcher's own address on the way to that agent (its bridge listens there).
    pub(crate) local_ip: std::net::IpAddr,
}

/// Why a hello is refused.
pub(crate) fn check_hello(host: u8, build: &str, hosts: u8, taken: &[u8]) -> Result<(), String> {
    if build != crate::hosts::agent::build_id() {
        return Err(format!(
            "this launcher is {}, the agent {build}: run the same build on every machine",
            crate::hosts::agent::build_id()
        ));
    }
    if host == 0 || host >= hosts {
        return Err(format!(
            "--host {host}: this run has hosts 1 to {} for agents (0 is the launcher's)",
            hosts - 1
        ));
    }
    if taken.contains(&host) {
        return Err(format!("host {host} has an agent already"));
    }
    Ok(())
}

/// Waits on `listener` for the agents of hosts 1 to `hosts - 1`, each connecting from its own
/// machine (`ckbot host --connect`), up to `wait`: says hello back with its host's prefix and
/// the run, and takes its ready. An agent of another build, host number or a host already
/// taken is refused (it is told why) and the wait goes on. Progress on stderr unless `quiet`.
pub(crate) fn accept(
    listener: &TcpListener,
    hosts: u8,
    prefix: &str,
    run_dir: &Path,
    wait: Duration,
    quiet: bool,
) -> anyhow::Result<Vec<Accepted>> {
    use std::os::fd::AsRawFd;
    listener.set_nonblocking(true)?;
    let deadline = Instant::now() + wait;
    let run = run_dir
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let mut taken: Vec<Accepted> = Vec::new();
    let at = listener.local_addr()?;
    let shown = if at.ip().is_unspecified() {
        format!("<this machine's address>:{}", at.port())
    } else {
        at.to_string()
    };
    eprintln!(
        "waiting up to {} s for the agents of hosts 1 to {}; on each of those machines run:",
        wait.as_secs(),
        hosts - 1
    );
    for h in 1..hosts {
        eprintln!("  ckbot host --connect {shown} --host {h}");
    }
    while taken.len() + 1 < hosts as usize {
        if super::stop_signal() != 0 {
            anyhow::bail!(
                "stopped while waiting for the agents of hosts 1 to {}",
                hosts - 1
            );
        }
        let (stream, peer) = match listener.accept() {
            Ok(c) => c,
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                let left = deadline.saturating_duration_since(Instant::now());
                if left.is_zero() {
                    let missing: Vec<String> = (1..hosts)
                        .filter(|h| !taken.iter().any(|a| a.host == *h))
                        .map(|h| h.to_string())
                        .collect();
                    anyhow::bail!(
                        "no agent for host {} after {} s",
                        missing.join(", "),
                        wait.as_secs()
                    );
                }
                let mut pfd = libc::pollfd {
                    fd: listener.as_raw_fd(),
                    events: libc::POLLIN,
                    revents: 0,
                };
                // SAFETY: one valid pollfd; blocks until a connection or a second passes.
                unsafe { libc::poll(&mut pfd, 1, left.as_millis().min(1000) as i32) };
                continue;
            }
            Err(e) => return Err(e).context("waiting for host agents"),
        };
        match take_agent(stream, peer, hosts, prefix, &run, run_dir, &taken) {
            Ok(a) => {
                if !quiet {
                    eprintln!(
                        "host {}: agent connected from {peer} (pid {}), bridge at {}",
                        a.host,
                        a.link.pid(),
                        a.bridge_at
                    );
                }
                taken.push(a);
            }
            Err(e) => {
                tracing::warn!(%peer, error = format!("{e:#}"), "agent not taken");
                if !quiet {
                    eprintln!("an agent from {peer} was not taken: {e:#}");
                }
            }
        }
    }
    taken.sort_by_key(|a| a.host);
    Ok(taken)
}

/// One connection's hello, answer and ready.
fn take_agent(
    stream: TcpStream,
    peer: SocketAddr,
    hosts: u8,
    prefix: &str,
    run: &str,
    run_dir: &Path,
    taken: &[Accepted],
) -> anyhow::Result<Accepted> {
    stream.set_nonblocking(false)?;
    stream.set_nodelay(true)?;
    stream.set_read_timeout(Some(Duration::from_secs(10)))?;
    let mut lines = std::io::BufReader::new(stream.try_clone()?);
    let mut line = String::new();
    lines.read_line(&mut line).context("reading its hello")?;
    let mut answer = stream.try_clone()?;
    let (host, build, bridge_at) = match serde_json::from_str::<FromAgent>(&line) {
        Ok(FromAgent::Hello {
            host,
            build,
            bridge_at,
        }) => (host, build, bridge_at),
        _ => anyhow::bail!("not a hello: {:?}", line.trim()),
    };
    let hosts_taken: Vec<u8> = taken.iter().map(|a| a.host).collect();
    if let Err(why) = check_hello(host, &build, hosts, &hosts_taken) {
        let _ = writeln!(
            answer,
            "{}",
            serde_json::to_string(&ToAgent::Refused { why: why.clone() })?
        );
        anyhow::bail!("{why}");
    }
    let host_prefix = crate::hosts::host_prefix(prefix, host);
    writeln!(
        answer,
        "{}",
        serde_json::to_string(&ToAgent::Welcome {
            prefix: host_prefix.clone(),
            run: run.to_string(),
            run_dir: run_dir.display().to_string(),
        })?
    )?;
    stream.set_read_timeout(None)?;
    let local_ip = stream.local_addr()?.ip();
    let events = read_events(host, lines, Some(run_dir.to_path_buf()))?;
    let mut link = AgentLink {
        host,
        prefix: host_prefix,
        reach: Reach::Connected {
            stream: stream.try_clone()?,
            pid: 0,
        },
        input: Some(Box::new(answer)),
        peer: Some(peer),
        events,
        exits: BTreeMap::new(),
        alive: true,
        mourned: false,
    };
    match link.next_event(Instant::now() + Duration::from_secs(20)) {
        Some(FromAgent::Ready { pid, .. }) => {
            link.reach = Reach::Connected { stream, pid };
            Ok(Accepted {
                link,
                host,
                bridge_at,
                local_ip,
            })
        }
        other => anyhow::bail!("host {host}: no ready after the welcome: {other:?}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_hello_of_another_build_host_or_a_taken_host_is_refused_with_why() {
        let me = crate::hosts::agent::build_id();
        assert_eq!(check_hello(1, &me, 2, &[]), Ok(()));
        assert!(
            check_hello(1, "ckbot 0.0.1 protocol 0", 2, &[])
                .unwrap_err()
                .contains("same build")
        );
        assert!(
            check_hello(0, &me, 2, &[])
                .unwrap_err()
                .contains("0 is the launcher's")
        );
        assert!(
            check_hello(2, &me, 2, &[])
                .unwrap_err()
                .contains("hosts 1 to 1")
        );
        assert!(
            check_hello(1, &me, 3, &[1])
                .unwrap_err()
                .contains("already")
        );
    }
}
