//! What every process shell shares (run context, logging, stats files), and the wire shell.
//!
//! A shell is the thin I/O layer around a sans-IO state machine: it owns the iceoryx2 ports and
//! the WaitSet, feeds inputs to the state machine, carries out its outputs and sleeps until the
//! next deadline or notification. It never spins.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::Context as _;
use serde::{Deserialize, Serialize};

use crate::candump;
use crate::clock::SimClock;
use crate::envelope::{Body, FaultCmd, Origin};
use crate::stats::ProcessStats;
use crate::transport::{self, Receiver, Sender, Shape};
use crate::wire::{Cut, Delivery, NodeMask, Timing, Wire};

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
    /// Power-on barrier: says "my ports are open" and waits for the launcher's clock, so every
    /// module of a run boots at the same sim instant (the seed's 2 s boot window assumes the
    /// robot is switched on at once). A restarted process finds the clock already there.
    /// Polls a file for the few hundred milliseconds of start-up only; never afterwards.
    pub fn ready_and_await_clock(&mut self) -> anyhow::Result<()> {
        let ready = ready_path(&self.run_dir, &self.name);
        if let Some(dir) = ready.parent() {
            std::fs::create_dir_all(dir)?;
        }
        std::fs::write(&ready, std::process::id().to_string())?;
        let path = clock_path(&self.run_dir);
        let deadline = std::time::Instant::now() + Duration::from_secs(120);
        loop {
            if let Ok(text) = std::fs::read_to_string(&path)
                && let Ok(clock) = serde_json::from_str::<SimClock>(&text)
            {
                self.clock = clock;
                crate::logfmt::set_clock(clock);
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

/// JSON-lines logging into `<run>/logs/<name>.jsonl` in the [`crate::logfmt`] format (sim
/// time, wall time, node id, role, level, target, message, fields; closed spans too). Level
/// from `RUST_LOG` (the launcher's `--log-level` arrives that way), default info.
pub fn init_logging(ctx: &Context, role: &str) -> anyhow::Result<()> {
    use tracing_subscriber::layer::SubscriberExt;
    let dir = ctx.run_dir.join("logs");
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let path = dir.join(format!("{}.jsonl", ctx.name));
    let file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&path)
        .with_context(|| format!("opening {}", path.display()))?;
    let subscriber = tracing_subscriber::registry()
        .with(crate::logfmt::filter_from_env())
        .with(crate::logfmt::JsonLines::new(file, role, &ctx.name));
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

/// Spec of a wire process: one CAN segment.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct WireSpec {
    pub ctx: Context,
    pub segment: u8,
    pub timing: Timing,
}

/// Interface name of a segment in recordings (`can0`, `can1`, ...).
pub fn iface(segment: u8) -> String {
    format!("can{segment}")
}

/// Path of the candump recording of a segment.
pub fn bus_log_path(run_dir: &Path, segment: u8) -> PathBuf {
    run_dir.join("bus").join(format!("{}.log", iface(segment)))
}

/// Runs a wire until SIGTERM/SIGINT: frames in from `can_tx`, out in bus order on `can_rx`
/// (addressed to the sender's side while cut), cut and heal from `wire_ctl`, each control
/// command acknowledged at once in the stats file.
pub fn run_wire(mut spec: WireSpec) -> anyhow::Result<()> {
    let ctx = &spec.ctx;
    let node = transport::create_node(&ctx.prefix, &ctx.name)?;
    let inbox = Receiver::open(&node, &transport::can_tx(spec.segment), Shape::ManyToOne)?;
    let ctl_in = Receiver::open(&node, &transport::wire_ctl(spec.segment), Shape::ManyToOne)?;
    let mut fanout = Sender::open(
        &node,
        &transport::can_rx(spec.segment),
        Shape::OneToMany,
        Origin::Wire(spec.segment),
    )?;
    let bus_dir = ctx.run_dir.join("bus");
    std::fs::create_dir_all(&bus_dir)?;
    let log_path = bus_log_path(&ctx.run_dir, spec.segment);
    let mut record = std::io::BufWriter::new(
        std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&log_path)
            .with_context(|| format!("opening {}", log_path.display()))?,
    );
    let iface = iface(spec.segment);
    let mut wire = Wire::new(spec.timing);
    spec.ctx.ready_and_await_clock()?;
    let ctx = &spec.ctx;
    let waitset = transport::create_waitset()?;
    let _inbox_guard = waitset
        .attach_notification(inbox.listener())
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let _ctl_guard = waitset
        .attach_notification(ctl_in.listener())
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let stats_tick = waitset
        .attach_interval(Duration::from_secs(1))
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let mut stats = ProcessStats {
        role: "wire".into(),
        name: ctx.name.clone(),
        pid: std::process::id(),
        ..Default::default()
    };
    let mut deliveries: Vec<Delivery> = Vec::new();
    let mut unexpected = 0u64;
    // A cut arrives as four windows of its two groups; window 3 applies it.
    let mut staged = (NodeMask::default(), NodeMask::default());
    let (mut control_received, mut control_acked) = (0u64, 0u64);
    // Frames nobody has to act on at once (heartbeats, position reports) do not wake the
    // segment by themselves: they ride along with the next wake-up, at most LAZY_WAKE later.
    // Every wake-up costs every node a context switch; in a big swarm those frames are most
    // of the traffic.
    const LAZY_WAKE: Duration = Duration::from_millis(20);
    let mut last_notify = std::time::Instant::now();
    let mut lazy_pending = false;
    tracing::info!(segment = spec.segment, timing = ?spec.timing, "wire up");
    loop {
        let mut timeout = wire
            .next_deadline()
            .map(|t| ctx.clock.wall_until(t))
            .unwrap_or(Duration::from_secs(1));
        if lazy_pending {
            timeout = timeout.min(LAZY_WAKE.saturating_sub(last_notify.elapsed()));
        }
        let flush_stats = match transport::wait_once(&waitset, &stats_tick, timeout)? {
            transport::Woken::Stop => break,
            transport::Woken::Run { stats_due } => stats_due,
        };
        let now = ctx.clock.now();
        let _step = tracing::debug_span!("step").entered();
        ctl_in.drain(|env| match env.body {
            Body::CutWindow { window, a, b } if (window as usize) < NodeMask::WINDOWS => {
                control_received += 1;
                staged.0.0[window as usize] = a;
                staged.1.0[window as usize] = b;
                if window as usize == NodeMask::WINDOWS - 1 {
                    let cut = Cut::from_masks(&staged.0, &staged.1);
                    tracing::warn!(sim_s = now.as_secs_f64(), a = ?cut.a, b = ?cut.b, from = ?env.origin, "fault injected: cut");
                    wire.set_cut(Some(cut));
                }
            }
            Body::Fault(FaultCmd::Heal) => {
                control_received += 1;
                if wire.cut().is_some() {
                    tracing::warn!(sim_s = now.as_secs_f64(), from = ?env.origin, "heal: cut undone");
                }
                wire.set_cut(None);
            }
            _ => unexpected += 1,
        });
        inbox.drain(|env| match env.body {
            Body::Can(frame) => wire.submit(now, env.origin, frame),
            _ => unexpected += 1,
        });
        wire.poll(ctx.clock.now(), &mut deliveries);
        let mut urgent = false;
        for d in &deliveries {
            let class = crate::catalog::class_of(d.frame.id());
            urgent |=
                class != crate::catalog::class::HEARTBEAT && class != crate::catalog::class::SENSOR;
            match wire.audience(d.from) {
                None => fanout.publish(
                    d.at.micros(),
                    Body::CanDelivered {
                        from: d.from,
                        frame: d.frame,
                    },
                )?,
                // Cut: the one fan-out carries it addressed to the sender's side only, one
                // sample per window of node ids that has a listener there.
                Some(to) => {
                    for (window, mask) in to.0.iter().enumerate().filter(|(_, m)| **m != 0) {
                        fanout.publish(
                            d.at.micros(),
                            Body::CanDeliveredTo {
                                from: d.from,
                                frame: d.frame,
                                window: window as u8,
                                mask: *mask,
                            },
                        )?;
                    }
                }
            }
        }
        let delivered_now = fanout.sent - stats.frames_tx;
        stats.frames_tx = fanout.sent;
        if delivered_now > 0 {
            lazy_pending = true;
        }
        // Wake the nodes first; the recording is written after, off the latency path.
        if lazy_pending && (urgent || last_notify.elapsed() >= LAZY_WAKE) {
            fanout.notify().ok();
            last_notify = std::time::Instant::now();
            lazy_pending = false;
        }
        if !deliveries.is_empty() {
            for d in deliveries.drain(..) {
                writeln!(
                    record,
                    "{}",
                    candump::format_line(ctx.clock.unix_us_at(d.at), &iface, &d.frame)
                )?;
            }
            // Flushed every batch: a SIGKILLed wire loses no recorded frame.
            record.flush()?;
        }
        // A control command is acknowledged at once through the stats file: the tool that
        // sent it waits for that before it lets its publisher (and the sample) go.
        if flush_stats || control_received != control_acked {
            control_acked = control_received;
            let rx = inbox.counters();
            stats.frames_rx = rx.received;
            stats.decode_errors = rx.decode_errors;
            stats.rx_dropped = rx.dropped;
            stats.sim_s = now.as_secs_f64();
            stats.extra = wire_extra(&wire, unexpected, control_received);
            let _ = stats.write_to(&ctx.stats_path());
        }
    }
    let rx = inbox.counters();
    stats.frames_rx = rx.received;
    stats.decode_errors = rx.decode_errors;
    stats.rx_dropped = rx.dropped;
    stats.sim_s = ctx.clock.now().as_secs_f64();
    stats.extra = wire_extra(&wire, unexpected, control_received);
    let _ = stats.write_to(&ctx.stats_path());
    record.flush()?;
    tracing::info!(frames = wire.counters.frames, "wire down");
    Ok(())
}

/// The wire's own part of its stats: counters, control commands taken (the tools' ack) and
/// the cut in force (`null` when whole).
fn wire_extra(wire: &Wire, unexpected: u64, control_received: u64) -> serde_json::Value {
    serde_json::json!({
        "wire": wire.counters,
        "unexpected_bodies": unexpected,
        "control_received": control_received,
        "cut": wire.cut().map(|c| serde_json::json!({ "a": c.a, "b": c.b })),
    })
}
