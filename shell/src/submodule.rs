//! The controller's process shell: the cluster's CAN segment in and out, [`Controller`] in
//! between. It sleeps on the wire's fan-out and the state machine's next deadline (the end of a
//! talk round, a report timeout).

use std::path::PathBuf;
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use bus::stats::{ProcessStats, RecognitionEntry, RoleStats, SubmoduleStats};
use bus::{Body, Origin, SimTime};
use recognition::Library;
use submodule_actor::{
    Controller, ControllerConfig, DiscoveryReport, Event, Input, Output, SaeConfig, SaeController,
    SaeEvent,
};

use crate::clock::SimClock;
use crate::context::Context;
use crate::event_loop::{self, Shell};
use crate::transport::{self, BusTap, Receiver, Sender, Shape};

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
    /// A self-reassembly cluster's controller (chapter 5) instead of the recognition one.
    #[serde(default)]
    pub sae: Option<SaeSpec>,
}

/// The self-reassembly part of a controller's spec.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SaeSpec {
    pub role: bus::sae::Role,
    pub params: bus::sae::SaeParams,
    /// The robot starts assembled (the legs docked, standing).
    pub assembled: bool,
    pub dead_after_periods: f64,
    /// Clusters of the robot.
    #[serde(default = "three")]
    pub clusters: u8,
}

fn three() -> u8 {
    3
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

/// What the controller sleeps on: its cluster's segment.
pub struct SubmoduleInputs {
    can: BusTap,
}

/// What the process runs: the recognition controller (chapter 3) or a self-reassembly
/// cluster's (chapter 5), which wraps the same discovery.
enum Brain {
    Recognition(Controller),
    Sae(Box<SaeController>),
}

impl Brain {
    fn discovery(&self) -> &Controller {
        match self {
            Brain::Recognition(c) => c,
            Brain::Sae(c) => c.discovery(),
        }
    }

    fn handle(&mut self, now: SimTime, input: Input, out: &mut Vec<Output>) {
        match self {
            Brain::Recognition(c) => c.handle(now, input, out),
            Brain::Sae(c) => c.handle(now, input, out),
        }
    }

    fn next_deadline(&self) -> SimTime {
        match self {
            Brain::Recognition(c) => c.next_deadline(),
            Brain::Sae(c) => c.next_deadline(),
        }
    }
}

struct SubmoduleShell {
    me: Origin,
    cluster: u8,
    segment: u8,
    brain: Brain,
    /// SAE events of earlier lives (kept in the stats, so the summary's timeline is whole).
    earlier_sae: Vec<serde_json::Value>,
    /// SAE events logged so far.
    sae_logged: usize,
    /// What a predecessor recognised before it died (kept in the stats, and from there the
    /// summary): a crash loses no discovery.
    earlier: Vec<RecognitionEntry>,
    can_out: Sender,
    out: Vec<Output>,
    frames_rx: u64,
    reports_written: usize,
}

impl Shell for SubmoduleShell {
    type Inputs = SubmoduleInputs;

    fn receivers(inputs: &SubmoduleInputs) -> Vec<&Receiver> {
        inputs.can.receivers().to_vec()
    }

    fn next_deadline(&self) -> Option<SimTime> {
        Some(self.brain.next_deadline()).filter(|t| *t != SimTime::MAX)
    }

    fn step(
        &mut self,
        now: SimTime,
        _: &SimClock,
        inputs: &SubmoduleInputs,
    ) -> anyhow::Result<bool> {
        let (me, controller, out) = (self.me, &mut self.brain, &mut self.out);
        let frames_rx = &mut self.frames_rx;
        inputs.can.drain(|env| {
            // A cut wire addresses its deliveries to each side; the controller, like a probe
            // on the cable, takes each frame once.
            if let Some((from, frame)) = env.body.delivered_once()
                && from != me
            {
                *frames_rx += 1;
                controller.handle(now, Input::Can(frame), out);
            }
        });
        controller.handle(now, Input::Timer, out);
        let mut sent = false;
        for o in self.out.drain(..) {
            match o {
                Output::Can(frame) => {
                    self.can_out.publish(now.micros(), Body::Can(frame))?;
                    sent = true;
                }
                Output::Event(e) => log_event(&e, self.brain.discovery()),
            }
        }
        let mut sae_changed = false;
        if let Brain::Sae(c) = &self.brain {
            for e in &c.events[self.sae_logged..] {
                log_sae(e);
                sae_changed = true;
            }
            self.sae_logged = c.events.len();
        }
        if sent {
            self.can_out.notify()?;
        }
        // A finished discovery is in the stats at once (the tests and `ckbot ps` wait for it).
        let reports = self.brain.discovery().reports.len();
        let changed = reports != self.reports_written;
        self.reports_written = reports;
        Ok(changed || sae_changed)
    }

    fn fill_stats(&self, stats: &mut ProcessStats, now: SimTime, inputs: &SubmoduleInputs) {
        fill(
            stats,
            self.brain.discovery(),
            &self.earlier,
            &inputs.can,
            self.frames_rx,
            self.can_out.sent,
            now.as_secs_f64(),
        );
        if let (Brain::Sae(c), Some(RoleStats::Submodule(s))) = (&self.brain, &mut stats.role) {
            s.phase = c.phase().name().to_string();
            s.sae = Some(bus::stats::SaeControllerStats {
                role: c.role().map_or("free", |r| r.name()).to_string(),
                phase: c.phase().name().to_string(),
                docked_ports: c.docked_ports().to_vec(),
                events: self
                    .earlier_sae
                    .iter()
                    .cloned()
                    .chain(c.events.iter().filter_map(|e| serde_json::to_value(e).ok()))
                    .collect(),
                counters: serde_json::to_value(&c.counters).unwrap_or_default(),
            });
        }
    }

    fn started(&self) {
        tracing::info!(
            cluster = self.cluster,
            segment = self.segment,
            "submodule up"
        );
    }

    fn finish(&mut self) -> anyhow::Result<()> {
        tracing::info!(cluster = self.cluster, "submodule down");
        Ok(())
    }
}

/// Runs the controller until SIGTERM/SIGINT.
pub fn run(mut spec: SubmoduleSpec) -> anyhow::Result<()> {
    let brain = match &spec.sae {
        Some(sae) => Brain::Sae(Box::new(SaeController::new(SaeConfig {
            cluster: spec.cluster,
            role: sae.role,
            params: sae.params.clone(),
            assembled: sae.assembled,
            seed: spec.seed,
            dead_after_periods: sae.dead_after_periods,
            clusters: sae.clusters,
        }))),
        None => {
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
            Brain::Recognition(Controller::new(config, Arc::new(library)))
        }
    };
    let ctx = spec.ctx.clone();
    let me = Origin::Submodule(spec.cluster);
    let node = ctx.create_node()?;
    let inputs = SubmoduleInputs {
        can: BusTap::open(&node, spec.segment)?,
    };
    let can_out = Sender::open(
        &node,
        &transport::can_tx(spec.segment),
        Shape::ManyToOne,
        me,
    )?;
    let previous = ProcessStats::read_from(&ctx.stats_path()).ok();
    let earlier: Vec<RecognitionEntry> = previous
        .as_ref()
        .and_then(|s| s.submodule().map(|s| s.recognition.clone()))
        .unwrap_or_default();
    let earlier_sae: Vec<serde_json::Value> = previous
        .as_ref()
        .and_then(|s| s.submodule().and_then(|s| s.sae.as_ref()))
        .map(|s| s.events.clone())
        .unwrap_or_default();
    if !earlier.is_empty() {
        tracing::info!(
            discoveries = earlier.len(),
            "restarted: earlier discoveries kept"
        );
    }
    let shell = SubmoduleShell {
        me,
        cluster: spec.cluster,
        segment: spec.segment,
        brain,
        earlier,
        earlier_sae,
        sae_logged: 0,
        can_out,
        out: Vec::new(),
        frames_rx: 0,
        // Written at the first wake-up, so the stats file is there from the start.
        reports_written: usize::MAX,
    };
    event_loop::run(&mut spec.ctx, inputs, shell)
}

/// One SAE event as a log line; `decision` puts the phase change on the controller's row of
/// `ckbot plot`'s timeline.
fn log_sae(e: &SaeEvent) {
    match e {
        SaeEvent::Phase {
            sim_s,
            from,
            to,
            decision,
        } => tracing::info!(
            sim_s,
            from = from.name(),
            phase = to.name(),
            decision = %decision,
            "sae phase"
        ),
        SaeEvent::Docked {
            sim_s,
            end_module,
            port,
            attempt,
        } => tracing::info!(
            sim_s,
            end_module = %format!("{end_module:#04x}"),
            port,
            attempt,
            decision = %format!("dock confirmed through port {port}"),
            "sae dock confirmed"
        ),
        SaeEvent::AttemptFailed { sim_s, attempt } => {
            tracing::warn!(sim_s, attempt, "sae docking attempt failed")
        }
    }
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
    earlier: &[RecognitionEntry],
    can_in: &BusTap,
    frames_rx: u64,
    frames_tx: u64,
    sim_s: f64,
) {
    let can = can_in.counters();
    stats.sim_s = sim_s;
    stats.frames_tx = frames_tx;
    stats.frames_rx = frames_rx;
    stats.rx_dropped = can.dropped;
    stats.rx_unnotified = can.unnotified;
    stats.decode_errors = can.decode_errors;
    stats.live_nodes = controller.modules();
    stats.role = Some(RoleStats::Submodule(SubmoduleStats {
        sae: None,
        phase: controller.phase_name().to_string(),
        recognition: earlier
            .iter()
            .cloned()
            .chain(controller.reports.iter().map(entry))
            .collect(),
    }));
}

/// One discovery as the stats file (and from there `summary.json`) lists it.
fn entry(r: &DiscoveryReport) -> RecognitionEntry {
    RecognitionEntry {
        epoch: r.epoch,
        plan: r.plan.name().to_string(),
        method: r.method.to_string(),
        started_sim_s: r.started_sim_s,
        discovery_sim_s: r.discovery_sim_s,
        node_ids: r.node_ids.clone(),
        matrix: r.matrix.clone(),
        missing_sightings: r.missing_sightings.clone(),
        matched: r.matched.clone(),
        same_shape: r.same_shape.clone(),
        mapping: r.mapping.clone(),
        automorphisms: r.automorphisms.clone(),
        gait: r.gait,
        talk_rounds: r.talk_rounds,
        retries: r.retries,
        can_frames: r.can_frames,
        gait_frames: r.gait_frames,
    }
}
