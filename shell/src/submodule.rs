//! The controller's process shell: the cluster's CAN segment in and out, [`Controller`] in
//! between. It sleeps on the wire's fan-out and the state machine's next deadline (the end of a
//! talk round, a report timeout).

use std::path::PathBuf;
use std::sync::Arc;

use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::ipc;
use serde::{Deserialize, Serialize};

use bus::stats::{ProcessStats, RecognitionEntry, RoleStats, SubmoduleStats};
use bus::{Body, Origin, SimTime};
use recognition::Library;
use submodule_actor::{Controller, ControllerConfig, DiscoveryReport, Event, Input, Output};

use crate::clock::SimClock;
use crate::context::Context;
use crate::event_loop::{self, Shell};
use crate::transport::{self, Receiver, Sender, Shape};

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

/// What the controller sleeps on: its cluster's segment.
pub struct SubmoduleInputs {
    can: Receiver,
}

struct SubmoduleShell {
    me: Origin,
    cluster: u8,
    segment: u8,
    controller: Controller,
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

    fn listeners(inputs: &SubmoduleInputs) -> Vec<&Listener<ipc::Service>> {
        vec![inputs.can.listener()]
    }

    fn next_deadline(&self) -> Option<SimTime> {
        Some(self.controller.next_deadline()).filter(|t| *t != SimTime::MAX)
    }

    fn step(
        &mut self,
        now: SimTime,
        _: &SimClock,
        inputs: &SubmoduleInputs,
    ) -> anyhow::Result<bool> {
        let (me, controller, out) = (self.me, &mut self.controller, &mut self.out);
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
                Output::Event(e) => log_event(&e, &self.controller),
            }
        }
        if sent {
            self.can_out.notify()?;
        }
        // A finished discovery is in the stats at once (the tests and `ckbot ps` wait for it).
        let reports = self.controller.reports.len();
        let changed = reports != self.reports_written;
        self.reports_written = reports;
        Ok(changed)
    }

    fn fill_stats(&self, stats: &mut ProcessStats, now: SimTime, inputs: &SubmoduleInputs) {
        fill(
            stats,
            &self.controller,
            &self.earlier,
            &inputs.can,
            self.frames_rx,
            self.can_out.sent,
            now.as_secs_f64(),
        );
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
    let inputs = SubmoduleInputs {
        can: Receiver::open(&node, &transport::can_rx(spec.segment), Shape::OneToMany)?,
    };
    let can_out = Sender::open(
        &node,
        &transport::can_tx(spec.segment),
        Shape::ManyToOne,
        me,
    )?;
    let earlier: Vec<RecognitionEntry> = ProcessStats::read_from(&ctx.stats_path())
        .ok()
        .and_then(|s| s.submodule().map(|s| s.recognition.clone()))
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
        controller: Controller::new(config, Arc::new(library)),
        earlier,
        can_out,
        out: Vec::new(),
        frames_rx: 0,
        // Written at the first wake-up, so the stats file is there from the start.
        reports_written: usize::MAX,
    };
    event_loop::run(&mut spec.ctx, inputs, shell)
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
    stats.role = Some(RoleStats::Submodule(SubmoduleStats {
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
