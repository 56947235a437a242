//! One supervised child process: how it is started (the launcher re-executes its own binary
//! with the child's spec), reaped (with its CPU time and peak memory), signalled and started
//! again. Whether and when it restarts is its [`RestartState`]'s answer; this file only carries
//! the answer out.

use std::collections::BTreeSet;
use std::process::{Command, Stdio};

use anyhow::Context as _;

use bus::ProcessName;
use scenarios::RestartPolicy;

use super::Supervisor;
use super::restart::{Ending, RestartState, Verdict};
use crate::rundir::{ExitStatus, Role, RunDir};
use crate::signal::Signal;
use crate::summary::FaultRecord;

/// One supervised child.
pub(super) struct Child {
    pub(super) name: ProcessName,
    /// The spec it is started with (JSON, the child's command-line argument).
    spec_json: String,
    /// Its pid while it runs (spawned and not reaped).
    pub(super) pid: Option<u32>,
    /// Over all its lives, from wait4's rusage.
    pub(super) cpu_seconds: f64,
    pub(super) max_rss_kb: u64,
    /// Its proportional set size (shared pages split among their users: the shared-memory
    /// services count once over the swarm), read from `/proc/<pid>/smaps_rollup` just before
    /// the run stops it; `None` if it was not running then.
    pub(super) pss_kb: Option<u64>,
    pub(super) last_exit: ExitStatus,
    /// SIGSTOPped by the supervisor.
    pub(super) paused: bool,
    /// Its restart policy, the restarts so far and any pending one.
    pub(super) restart: RestartState,
    /// The host it runs on (`--hosts`; 0 on one machine) and that host's iceoryx2 prefix.
    pub(super) host: u8,
    pub(super) prefix: String,
    /// The agent of its host, which starts, signals and reaps it (a run across hosts, host
    /// 1 and up); `None`: the launcher's own child.
    pub(super) agent: Option<super::agents::SharedAgent>,
    /// Its agent connected from a machine of its own: its pid is not of this machine.
    pub(super) remote: bool,
}

/// The `Pss:` line of a `/proc/<pid>/smaps_rollup` text, kB.
pub(super) fn pss_of_smaps_rollup(text: &str) -> Option<u64> {
    text.lines()
        .find_map(|l| l.strip_prefix("Pss:"))
        .and_then(|rest| rest.trim().strip_suffix("kB"))
        .and_then(|kb| kb.trim().parse().ok())
}

impl Child {
    /// Reads its PSS now (see [`Child::pss_kb`]).
    pub(super) fn sample_pss(&mut self) {
        // The PSS of a process of another machine is not in this one's /proc.
        if let Some(pid) = self.pid.filter(|_| !self.remote) {
            self.pss_kb = std::fs::read_to_string(format!("/proc/{pid}/smaps_rollup"))
                .ok()
                .and_then(|t| pss_of_smaps_rollup(&t));
        }
    }

    pub(super) fn new(name: ProcessName, spec_json: String, policy: RestartPolicy) -> Self {
        Child {
            name,
            spec_json,
            pid: None,
            cpu_seconds: 0.0,
            max_rss_kb: 0,
            pss_kb: None,
            last_exit: ExitStatus::Running,
            paused: false,
            restart: RestartState::new(policy),
            host: 0,
            prefix: String::new(),
            agent: None,
            remote: false,
        }
    }

    pub(super) fn role(&self) -> Role {
        Role::of(self.name)
    }

    pub(super) fn running(&self) -> bool {
        self.pid.is_some()
    }

    /// Signals it if it runs. Our own unreaped child always takes a signal (a zombie too), so
    /// a failure is only logged.
    pub(super) fn signal(&self, signal: Signal) {
        if let (Some(pid), Some(agent)) = (self.pid, &self.agent) {
            agent.borrow_mut().signal(pid, signal.number());
            return;
        }
        if let Some(pid) = self.pid
            && let Err(e) = crate::signal::send(pid, signal)
        {
            tracing::warn!(process = %self.name, pid, %signal, error = %e, "signal not delivered");
        }
    }

    /// Starts it (again: same name, node id and services). `plugged`: the modules plugged into
    /// the robot now.
    fn spawn(&mut self, dir: &RunDir, plugged: &BTreeSet<bus::ModuleAddr>) -> anyhow::Result<()> {
        let exe = std::env::current_exe().context("locating the ckbot binary")?;
        // A module started again boots plugged in or not as the robot is now, which a
        // reconfiguration may have changed since its spec was written.
        if let Some(node) = self.name.module_addr()
            && let Ok(mut v) = serde_json::from_str::<serde_json::Value>(&self.spec_json)
        {
            v["powered"] = serde_json::Value::Bool(plugged.contains(&node));
            self.spec_json = v.to_string();
        }
        if let Some(agent) = &self.agent {
            // Started by its host's agent; a host whose agent is gone stays down.
            let started = agent.borrow_mut().spawn(
                &self.name.to_string(),
                &self.role().to_string(),
                &self.spec_json,
                &dir.stderr_path(self.name),
            );
            match started {
                Ok(pid) => {
                    self.pid = Some(pid);
                    self.paused = false;
                }
                Err(e) => {
                    tracing::warn!(process = %self.name, error = format!("{e:#}"), "not started")
                }
            }
            return Ok(());
        }
        let stderr = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(dir.stderr_path(self.name))?;
        let mut cmd = Command::new(exe);
        cmd.arg(self.role().to_string())
            .arg(&self.spec_json)
            .env("CKBOT_PREFIX", &self.prefix)
            .env("CKBOT_PARENT_PID", std::process::id().to_string())
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(stderr);
        crate::signal::dies_with_this_process(&mut cmd);
        let child = cmd
            .spawn()
            .with_context(|| format!("starting {}", self.name))?;
        self.pid = Some(child.id());
        // A new process runs, whatever signal its predecessor last had.
        self.paused = false;
        // The std handle is dropped without waiting; we reap with wait4 to get rusage.
        std::mem::forget(child);
        Ok(())
    }

    /// Reaps it if it has ended (waits for it with `block`): adds its CPU time and peak memory
    /// from wait4's rusage, records how it ended, clears the pid. True if reaped.
    fn wait(&mut self, block: bool) -> bool {
        let Some(pid) = self.pid else { return false };
        if let Some(agent) = self.agent.clone() {
            return self.wait_remote(pid, &agent, block);
        }
        let mut status = 0;
        // SAFETY: rusage is plain old data; zero is a valid value.
        let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
        let flags = if block { 0 } else { libc::WNOHANG };
        // SAFETY: wait4 on our own child writes into status and usage.
        if unsafe { libc::wait4(pid as i32, &mut status, flags, &mut usage) } != pid as i32 {
            return false;
        }
        let tv = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 / 1e6;
        self.cpu_seconds += tv(usage.ru_utime) + tv(usage.ru_stime);
        self.max_rss_kb = self.max_rss_kb.max(usage.ru_maxrss as u64);
        self.last_exit = ExitStatus::from_wait(status);
        self.pid = None;
        true
    }
}

impl Child {
    /// [`Child::wait`] for a child of a host agent: its end as the agent reported it, or
    /// SIGKILL when the agent is gone (its children died with it).
    fn wait_remote(&mut self, pid: u32, agent: &super::agents::SharedAgent, block: bool) -> bool {
        let deadline =
            std::time::Instant::now() + std::time::Duration::from_secs(if block { 5 } else { 0 });
        let mut a = agent.borrow_mut();
        if let Some(e) = a.wait_exit(pid, deadline) {
            self.cpu_seconds += e.cpu_seconds;
            self.max_rss_kb = self.max_rss_kb.max(e.max_rss_kb);
            self.last_exit = ExitStatus::from_wait(e.status);
        } else if !a.alive {
            self.last_exit = ExitStatus::Signalled(libc::SIGKILL);
        } else {
            return false;
        }
        self.pid = None;
        true
    }
}

impl Supervisor {
    pub(super) fn spawn(&mut self, i: usize) -> anyhow::Result<()> {
        // The summary counts every life: the one that ended is kept before this one starts
        // and overwrites its stats file.
        self.life_starting(i);
        let Supervisor {
            setup,
            children,
            watch,
            ..
        } = self;
        children[i].spawn(&setup.dir, &watch.plugged)?;
        self.life_started(i);
        Ok(())
    }

    /// Reaps exited children; with `block`, waits for each one that has a pid. Without it (the
    /// run goes on) each end is answered by the child's restart state: stay down, restart after
    /// a backoff, or fail the run when the restart intensity is exceeded.
    pub(super) fn reap(&mut self, block: bool) {
        let now = self.clock.now().as_secs_f64();
        self.mourn_agents(now);
        let sv = &self.setup.supervision;
        for c in &mut self.children {
            let Some(pid) = c.pid else { continue };
            if !c.wait(block) {
                continue;
            }
            if !block && !self.stopping {
                self.story.say(
                    now,
                    format!("{} (pid {pid}) ended: {}", c.name, c.last_exit),
                );
            }
            let how = if c.last_exit.is_clean() {
                Ending::Clean
            } else {
                Ending::Failure
            };
            // A blocking reap is the run's end: nothing restarts then either.
            match c.restart.ended(now, how, block || self.stopping, sv) {
                Verdict::StayDown => {}
                Verdict::RestartAt { backoff_s, .. } => tracing::warn!(
                    sim_s = now,
                    process = %c.name,
                    exit = %c.last_exit,
                    backoff_s,
                    "supervisor restarts it after backoff"
                ),
                Verdict::GiveUp {
                    ends_in_window,
                    window_s,
                    max_restarts,
                } => {
                    let why = format!(
                        "{} ended {ends_in_window} times in {window_s} s sim (last: {}): restart intensity {max_restarts} in {window_s} s exceeded, the run fails",
                        c.name, c.last_exit,
                    );
                    tracing::error!(sim_s = now, process = %c.name, "{why}");
                    self.failed = Some(why);
                }
            }
        }
        if !block {
            self.write_processes();
        }
    }

    /// A host whose agent is gone: its processes died with it (PR_SET_PDEATHSIG), unable to
    /// clean up; their shared-memory files go now (on one machine the launcher can; a new agent
    /// on a real host does it at its start), and the host stays down.
    fn mourn_agents(&mut self, now: f64) {
        for a in &self.agents {
            let mut a = a.borrow_mut();
            a.poll();
            if a.alive || a.mourned {
                continue;
            }
            a.mourned = true;
            let host = a.host;
            let prefix = a.prefix.clone();
            drop(a);
            // Its processes are SIGKILLed by the kernel as it dies; their files go once the
            // last of them is gone.
            let gone = std::time::Instant::now() + std::time::Duration::from_secs(5);
            while !crate::shm::processes_of(&prefix).is_empty() && std::time::Instant::now() < gone
            {
                std::thread::sleep(std::time::Duration::from_millis(10));
            }
            let removed = crate::shm::remove(&prefix);
            tracing::warn!(
                sim_s = now,
                host,
                removed,
                "host agent gone: its processes died with it; the host stays down"
            );
            self.story.say(
                now,
                format!("host {host}: its agent is gone, and its processes with it ({removed} shared-memory files removed); the host stays down"),
            );
        }
    }

    /// Reaps whatever ended, without restart decisions (the run is stopping).
    pub(super) fn reap_quiet(&mut self) {
        for c in &mut self.children {
            c.wait(false);
        }
    }

    /// Waits for children just SIGKILLed.
    pub(super) fn reap_these(&mut self, idx: &[usize]) {
        for i in idx {
            let c = &mut self.children[*i];
            c.wait(true);
            c.pid = None;
        }
    }

    /// Starts again the children whose backoff has passed (same name, node id and services).
    /// A pending restart implies the child is down: both ways to one (an end the reaper saw, a
    /// deliberate kill under `always`) reap it first.
    pub(super) fn restart_due(&mut self, now: f64) -> anyhow::Result<()> {
        for i in 0..self.children.len() {
            let c = &mut self.children[i];
            if !c.restart.due(now) {
                continue;
            }
            c.restart.restarted_by_supervisor(now);
            let record = FaultRecord {
                sim_s: now,
                action: format!(
                    "{now:.3}:restart:{} (supervisor, after {})",
                    c.name, c.last_exit
                ),
                targets: vec![c.name.to_string()],
            };
            self.story.say(
                now,
                format!(
                    "supervisor: restarted {} (it had ended: {})",
                    self.children[i].name, self.children[i].last_exit
                ),
            );
            self.spawn(i)?;
            crate::views::faults::append(self.run_dir(), &record);
            self.record.faults.push(record);
        }
        self.write_processes();
        Ok(())
    }

    /// An explicit restart (timeline, `ckbot chaos restart`, `ckbot top`'s `r`): SIGKILL if it
    /// runs, then start it again at once with the same identity, whatever its policy (even
    /// `never`: the operator asked). Counted in `restarts`, not in the restart intensity.
    pub(super) fn restart_now(&mut self, idx: &[usize]) -> anyhow::Result<()> {
        for i in idx {
            self.children[*i].signal(Signal::Kill);
        }
        self.reap_these(idx);
        for i in idx {
            self.children[*i].restart.restarted_on_request();
            self.spawn(*i)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pss_is_read_from_its_line_of_smaps_rollup() {
        let text = "55d0c0a00000-7ffd1b3f1000 ---p 00000000 00:00 0 [rollup]\nRss:    6320 kB\nPss:    2114 kB\nPss_Anon: 900 kB\n";
        assert_eq!(pss_of_smaps_rollup(text), Some(2114));
        assert_eq!(pss_of_smaps_rollup("Rss: 1 kB\n"), None);
    }
}
