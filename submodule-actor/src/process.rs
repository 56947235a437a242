//! The controller's process shell: the cluster's CAN segment in and out, [`Controller`] in
//! between. It blocks in a WaitSet on the wire's fan-out and a timerfd armed at the state
//! machine's next deadline (the end of a talk round, a report timeout), and never spins.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use serde::{Deserialize, Serialize};

use bus::process::Context;
use bus::stats::ProcessStats;
use bus::transport::{self, Receiver, Sender, Shape};
use bus::{Body, Origin};
use recognition::Library;

use crate::{Controller, ControllerConfig, Event, Input, Output};

/// What the launcher tells a submodule controller process.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SubmoduleSpec {
    pub ctx: Context,
    /// The cluster this controller drives (its `Origin::Submodule` tag).
    pub cluster: u8,
    /// The CAN segment of the cluster.
    pub segment: u8,
    /// Folder of `.ckbot` files to recognise against.
    pub library: PathBuf,
    /// `exact` (default) or `spectral`.
    #[serde(default = "default_method")]
    pub method: String,
    /// The library gait number started after a match (1 = the files' "move forward").
    #[serde(default = "default_gait")]
    pub gait: u32,
    /// `sequential` (Algorithm 1 as the seed ran it, default) or `parallel`.
    #[serde(default = "default_discovery")]
    pub discovery: String,
    #[serde(default)]
    pub seed: u64,
}

fn default_method() -> String {
    "exact".into()
}
fn default_gait() -> u32 {
    1
}
fn default_discovery() -> String {
    "sequential".into()
}

impl SubmoduleSpec {
    /// The state machine's configuration; a bad method or plan name is an error naming it.
    pub fn config(&self) -> anyhow::Result<ControllerConfig> {
        ControllerConfig::named(self.cluster, &self.method, self.gait, &self.discovery)
            .map_err(anyhow::Error::msg)
    }
}

fn ws<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow::anyhow!("waitset: {e:?}")
}

/// Runs the controller until SIGTERM/SIGINT.
pub fn run(mut spec: SubmoduleSpec) -> anyhow::Result<()> {
    let config = spec.config()?;
    let (library, bad_files) = Library::load_dir(&spec.library)
        .map_err(|e| anyhow::anyhow!("library {}: {e}", spec.library.display()))?;
    for e in &bad_files {
        tracing::warn!(error = %e, "library file skipped");
    }
    tracing::info!(
        library = %spec.library.display(),
        configurations = library.len(),
        "library loaded"
    );
    let ctx = spec.ctx.clone();
    let me = Origin::Submodule(spec.cluster);
    let node = transport::create_node(&ctx.prefix, &ctx.name)?;
    let mut can_out = Sender::open(
        &node,
        &transport::can_tx(spec.segment),
        Shape::ManyToOne,
        me,
    )?;
    let can_in = Receiver::open(&node, &transport::can_rx(spec.segment), Shape::OneToMany)?;
    let waitset = transport::create_waitset()?;
    let _can_guard = waitset.attach_notification(can_in.listener()).map_err(ws)?;
    let timer = transport::DeadlineTimer::new()?;
    let _timer_guard = waitset.attach_notification(&timer).map_err(ws)?;
    let stats_tick = waitset
        .attach_interval(Duration::from_secs(1))
        .map_err(ws)?;
    spec.ctx.ready_and_await_clock()?;
    let ctx = &spec.ctx;
    let mut controller = Controller::new(config, Arc::new(library));
    // A restarted controller keeps its predecessor's discoveries in the stats (and from there
    // the summary): what was recognised before the crash is not lost with the process.
    let earlier: Vec<serde_json::Value> = bus::stats::ProcessStats::read_from(&ctx.stats_path())
        .ok()
        .and_then(|s| s.extra["recognition"].as_array().cloned())
        .unwrap_or_default();
    if !earlier.is_empty() {
        tracing::info!(
            discoveries = earlier.len(),
            "restarted: earlier discoveries kept"
        );
    }
    let mut stats = ProcessStats {
        role: "submodule".into(),
        name: ctx.name.clone(),
        pid: std::process::id(),
        ..Default::default()
    };
    let mut out: Vec<Output> = Vec::new();
    let mut frames_rx = 0u64;
    let mut reports_written = usize::MAX;
    tracing::info!(
        cluster = spec.cluster,
        segment = spec.segment,
        "submodule up"
    );
    loop {
        let deadline = controller.next_deadline();
        timer.arm_at(ctx.clock.mono_ns_at(deadline));
        let timeout = ctx.clock.wall_until(deadline) + Duration::from_millis(2);
        let flush_stats = match transport::wait_once(&waitset, &stats_tick, timeout)? {
            transport::Woken::Stop => break,
            transport::Woken::Run { stats_due } => stats_due,
        };
        timer.clear();
        let now = ctx.clock.now();
        can_in.drain(|env| {
            // A cut wire addresses its deliveries to each side; the controller, like a probe
            // on the cable, takes each frame once.
            if let Some((from, frame)) = env.body.delivered_once()
                && from != me
            {
                frames_rx += 1;
                controller.handle(now, Input::Can(frame), &mut out);
            }
        });
        controller.handle(now, Input::Timer, &mut out);
        let mut sent = false;
        for o in out.drain(..) {
            match o {
                Output::Can(frame) => {
                    can_out.publish(now.micros(), Body::Can(frame))?;
                    sent = true;
                }
                Output::Event(e) => log_event(&e, &controller),
            }
        }
        if sent {
            can_out.notify()?;
        }
        if flush_stats || controller.reports.len() != reports_written {
            reports_written = controller.reports.len();
            fill(
                &mut stats,
                &controller,
                &earlier,
                &can_in,
                frames_rx,
                can_out.sent,
                now.as_secs_f64(),
            );
            let _ = stats.write_to(&ctx.stats_path());
        }
    }
    fill(
        &mut stats,
        &controller,
        &earlier,
        &can_in,
        frames_rx,
        can_out.sent,
        ctx.clock.now().as_secs_f64(),
    );
    let _ = stats.write_to(&ctx.stats_path());
    tracing::info!(cluster = spec.cluster, "submodule down");
    Ok(())
}

fn log_event(e: &Event, controller: &Controller) {
    match e {
        Event::Settling { modules, reason } => {
            tracing::info!(modules, reason = %reason, "module list changed: settling")
        }
        Event::DiscoveryStarted { epoch, modules } => {
            tracing::info!(epoch, modules = ?modules, "discovery started")
        }
        Event::Round {
            round,
            rounds,
            talkers,
        } => {
            let talkers: Vec<String> = talkers.iter().map(|t| format!("{t:#04x}")).collect();
            tracing::info!(round, rounds, talkers = %talkers.join(","), "talk round")
        }
        Event::Retrying { talkers, problems } => {
            tracing::warn!(talkers = ?talkers, problems = ?problems, "sightings missing: retrying")
        }
        Event::Finished { matched, complete } => {
            let r = controller.reports.last();
            // `decision` puts the outcome on the controller's row of `ckbot plot`'s timeline.
            let decision = match (matched, complete) {
                (Some(name), _) => name.clone(),
                (None, true) => "unknown shape".to_string(),
                (None, false) => "sightings missing".to_string(),
            };
            tracing::info!(
                decision = %decision,
                matched = matched.as_deref().unwrap_or("unknown"),
                complete,
                discovery_sim_s = r.map(|r| r.discovery_sim_s),
                can_frames = r.map(|r| r.can_frames),
                missing = ?r.map(|r| &r.missing_sightings),
                "recognition"
            )
        }
    }
}

fn fill(
    stats: &mut ProcessStats,
    controller: &Controller,
    earlier: &[serde_json::Value],
    can_in: &Receiver,
    frames_rx: u64,
    frames_tx: u64,
    sim_s: f64,
) {
    let can = can_in.counters();
    stats.sim_s = sim_s;
    stats.frames_tx = frames_tx;
    stats.frames_rx = frames_rx;
    stats.rx_dropped = can.dropped;
    stats.decode_errors = can.decode_errors;
    stats.live_nodes = controller.modules();
    stats.extra = serde_json::json!({
        "phase": controller.phase_name(),
        "recognition": earlier
            .iter()
            .cloned()
            .chain(controller.reports.iter().map(|r| serde_json::json!(r)))
            .collect::<Vec<_>>(),
    });
}
