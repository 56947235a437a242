//! What every child process shares before its event loop runs: the run context the launcher
//! hands it, the power-on barrier, logging into the run folder, reading its spec, and dying with
//! the launcher.

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::Context as _;
use serde::{Deserialize, Serialize};

use crate::clock::SimClock;

/// What the launcher tells every child process.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Context {
    /// iceoryx2 prefix of this run; nothing of another run is visible.
    pub prefix: String,
    /// The run folder (`logs/`, `bus/`, `stats/` ...).
    pub run_dir: PathBuf,
    /// The shared clock. At spawn this is a placeholder: the real one is read from
    /// `<run>/clock.json` by [`Context::ready_and_await_clock`].
    pub clock: SimClock,
    /// Process name, e.g. `module-0x12`, `wire-can0`, `world`.
    pub name: String,
    /// The host it runs on in a run across hosts (`--hosts`); 0 is the launcher's. A process
    /// of another host reads sim zero off the wall clock ([`SimClock::localized`]).
    #[serde(default)]
    pub host: u8,
    /// What the run's channels hold: the services this process creates are sized for it.
    #[serde(default)]
    pub sizing: crate::transport::ChannelSizing,
}

/// Path of the run's clock file, written once by the launcher when every child is ready.
pub fn clock_path(run_dir: &Path) -> PathBuf {
    run_dir.join("clock.json")
}

/// Path of the marker a child writes when its ports are open.
pub fn ready_path(run_dir: &Path, name: &str) -> PathBuf {
    run_dir.join("ready").join(name)
}

impl Context {
    /// Whether this process starts again after the run's power-on (its clock exists): then a
    /// node of the run may be dead, and its node looks for dead ones when it is created.
    pub fn restarted(&self) -> bool {
        clock_path(&self.run_dir).exists()
    }

    /// This process's iceoryx2 node (see [`Context::restarted`]).
    pub fn create_node(
        &self,
    ) -> Result<crate::transport::IpcNode, crate::transport::TransportError> {
        crate::transport::size_channels(self.sizing);
        crate::transport::create_node_with(&self.prefix, &self.name, self.restarted())
    }

    /// Power-on barrier: says "my ports are open" and waits for the launcher's clock, so every
    /// module of a run boots at the same sim instant (the seed's 2 s boot window assumes the
    /// robot is switched on at once). A restarted process finds the clock already there.
    /// Polls a file for the few hundred milliseconds of start-up only; never afterwards.
    pub fn ready_and_await_clock(&mut self) -> anyhow::Result<()> {
        let ready = ready_path(&self.run_dir, &self.name);
        if let Some(dir) = ready.parent() {
            std::fs::create_dir_all(dir)?;
        }
        // The marker's existence is the signal; the pid in it is for people. On a full disk a
        // new file still gets its name (an inode) but maybe not a byte of content: that must
        // not keep a restarted process from starting.
        let marker = std::fs::File::create(&ready)
            .with_context(|| format!("creating {}", ready.display()))?;
        {
            use std::io::Write;
            let _ = (&marker).write_all(std::process::id().to_string().as_bytes());
        }
        let path = clock_path(&self.run_dir);
        let deadline = std::time::Instant::now() + Duration::from_secs(120);
        loop {
            if let Ok(text) = std::fs::read_to_string(&path)
                && let Ok(clock) = serde_json::from_str::<SimClock>(&text)
            {
                self.clock = if self.host == 0 {
                    clock
                } else {
                    clock.localized()
                };
                let clock = self.clock;
                bus::logfmt::set_clock(Box::new(move || clock.now().as_secs_f64()));
                tracing::info!(speed = clock.speed, "clock received");
                return Ok(());
            }
            if std::time::Instant::now() > deadline {
                anyhow::bail!(
                    "no clock at {} after 120 s: is the launcher alive?",
                    path.display()
                );
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    pub fn stats_path(&self) -> PathBuf {
        self.run_dir
            .join("stats")
            .join(format!("{}.json", self.name))
    }
}

/// The log file of this process, once [`init_logging`] has run.
static LOG_FILE: std::sync::OnceLock<bus::logfmt::LogFile> = std::sync::OnceLock::new();

/// What this process's log is missing (a full disk), for its stats file.
pub fn log_unwritten() -> Option<bus::appender::Unwritten> {
    LOG_FILE.get().and_then(|f| f.unwritten())
}

/// JSON-lines logging into `<run>/logs/<name>.jsonl` in the [`bus::logfmt`] format (sim
/// time, wall time, node id, role, level, target, message, fields; closed spans too). Level
/// from `RUST_LOG` (the launcher's `--log-level` arrives that way), default info.
///
/// A log that cannot be written (a full disk, even at start) costs log lines, counted in the
/// stats file, never the process: a process that died for want of a log line would die again
/// at every restart.
pub fn init_logging(ctx: &Context, role: &str) -> anyhow::Result<()> {
    use tracing_subscriber::layer::SubscriberExt;
    let path = ctx.run_dir.join("logs").join(format!("{}.jsonl", ctx.name));
    let layer = bus::logfmt::JsonLines::new(
        bus::appender::LineAppender::open(path, bus::appender::Unit::LogLines),
        role,
        &ctx.name,
    );
    let _ = LOG_FILE.set(layer.file());
    let subscriber = tracing_subscriber::registry()
        .with(bus::logfmt::filter_from_env())
        .with(layer);
    tracing::subscriber::set_global_default(subscriber)
        .map_err(|e| anyhow::anyhow!("logging init: {e}"))?;
    tracing::info!(role, name = %ctx.name, pid = std::process::id(), prefix = %ctx.prefix, "process start");
    Ok(())
}

/// Reads a JSON spec given as the argument itself or as `@path`.
pub fn read_spec<T: for<'de> Deserialize<'de>>(arg: &str) -> anyhow::Result<T> {
    let text = match arg.strip_prefix('@') {
        Some(path) => {
            std::fs::read_to_string(path).with_context(|| format!("reading spec {path}"))?
        }
        None => arg.to_string(),
    };
    serde_json::from_str(&text).context("parsing process spec JSON")
}

/// Makes this process die with its parent (the launcher), so no child outlives a SIGKILLed
/// launcher. Called first thing in every child.
pub fn die_with_parent() {
    // SAFETY: prctl with PR_SET_PDEATHSIG only sets a flag of this process.
    unsafe {
        libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
    }
    // If the parent already died before prctl, we were re-parented: leave now.
    if std::env::var("CKBOT_PARENT_PID")
        .ok()
        .and_then(|p| p.parse::<i32>().ok())
        .is_some_and(|ppid| ppid != unsafe { libc::getppid() })
    {
        std::process::exit(1);
    }
}
