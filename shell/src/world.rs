//! The world's process shell: IR blinks and actuations in from every module, the user's and the
//! tools' control commands in, deliveries and power out to each module's own IR channel.
//!
//! The world starts from the [`WorldSetup`] the launcher resolved (links, placement, floor): it
//! never reads the scenario. `Body::Reconfigure` becomes [`WorldInput::Reconfigure`]; the state
//! machine looks the shape up in the library this shell loaded at start, re-plugs the robot and
//! says which modules to power on or off ([`WorldOutput::Power`]), which this shell sends as
//! `Body::Power`. An unknown name is logged and counted; the world goes on.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;

use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::ipc;
use serde::{Deserialize, Serialize};

use bus::stats::ProcessStats;
use bus::{Body, NodeId, Origin, SimTime};
use world::{World, WorldInput, WorldOutput, WorldSetup};

use crate::clock::SimClock;
use crate::context::Context;
use crate::event_loop::{self, Shell};
use crate::transport::{self, Receiver, Sender, Shape};

/// What the launcher tells the world process.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct WorldSpec {
    pub ctx: Context,
    /// The ground truth as the launcher resolved it for this run's seed.
    pub setup: WorldSetup,
    /// A robot's configuration library (`reconfigure:<ConfigName>` finds its shapes there).
    #[serde(default)]
    pub library: Option<PathBuf>,
}

/// What the world sleeps on: every module's IR, the control channel.
pub struct WorldInputs {
    ir: Receiver,
    ctl: Receiver,
}

struct WorldShell {
    world: World,
    /// Each module's own IR channel (deliveries and power).
    ir_out: BTreeMap<NodeId, Sender>,
    out: Vec<WorldOutput>,
    control_received: u64,
}

impl Shell for WorldShell {
    type Inputs = WorldInputs;
    const ROLE: &'static str = "world";

    fn listeners(inputs: &WorldInputs) -> Vec<&Listener<ipc::Service>> {
        vec![inputs.ir.listener(), inputs.ctl.listener()]
    }

    fn next_deadline(&self) -> Option<SimTime> {
        // Board bursts are timed: sleep until the next one, or until something arrives.
        self.world.next_deadline()
    }

    fn step(&mut self, now: SimTime, _: &SimClock, inputs: &WorldInputs) -> anyhow::Result<bool> {
        let _step = tracing::debug_span!("step").entered();
        let (world, out) = (&mut self.world, &mut self.out);
        let controls_before = self.control_received;
        let control_received = &mut self.control_received;
        inputs.ctl.drain(|env| {
            let input = match env.body {
                Body::BoardCommand { byte } => WorldInput::BoardCommand(byte),
                Body::Jammer { byte } => WorldInput::Jammer(byte),
                Body::Fault(f) => WorldInput::Fault(f),
                Body::Reconfigure { name } => {
                    WorldInput::Reconfigure(name.as_str().unwrap_or("<not UTF-8>").to_string())
                }
                _ => return,
            };
            tracing::info!(sim_s = now.as_secs_f64(), input = ?input, "control");
            world.handle(now, input, out);
            *control_received += 1;
        });
        inputs.ir.drain(|env| {
            let input = match (env.origin, env.body) {
                (Origin::Node(from), Body::IrTx { ports, byte }) => {
                    WorldInput::IrTx { from, ports, byte }
                }
                (Origin::Node(from), Body::Actuation { command, step }) => WorldInput::Actuation {
                    from,
                    command,
                    step,
                },
                _ => return,
            };
            world.handle(now, input, out);
        });
        world.handle(now, WorldInput::Timer, out);
        let mut woken: Vec<NodeId> = Vec::new();
        for o in self.out.drain(..) {
            match o {
                WorldOutput::Ir(d) => {
                    if let Some(tx) = self.ir_out.get_mut(&d.to) {
                        tracing::debug!(
                            to = d.to,
                            port = d.frame.port(),
                            byte = d.frame.byte(),
                            "ir delivery"
                        );
                        tx.publish(now.micros(), Body::IrRx(d.frame))?;
                        if !woken.contains(&d.to) {
                            woken.push(d.to);
                        }
                    }
                }
                WorldOutput::Power { to, on } => {
                    if let Some(tx) = self.ir_out.get_mut(&to) {
                        tx.publish(now.micros(), Body::Power { on })?;
                        tx.notify()?;
                    }
                }
                WorldOutput::Reconfigured(rec) => match &rec.error {
                    None => tracing::info!(
                        sim_s = rec.sim_s,
                        config = %rec.name,
                        epoch = rec.epoch,
                        node_ids = ?rec.node_ids,
                        powered_on = ?rec.powered_on,
                        powered_off = ?rec.powered_off,
                        "reconfigured"
                    ),
                    Some(e) => tracing::warn!(
                        sim_s = rec.sim_s,
                        config = %rec.name,
                        error = %e,
                        "reconfiguration refused"
                    ),
                },
            }
        }
        // One wake-up per module per burst, however many of its ports were lit.
        for n in woken {
            if let Some(tx) = self.ir_out.get(&n) {
                tx.notify()?;
            }
        }
        // A control command is acknowledged at once through the stats file: the tool that sent
        // it waits for that before it lets its publisher (and the sample) go.
        Ok(self.control_received != controls_before)
    }

    fn started(&self) {
        let shape = self.world.shape();
        tracing::info!(
            modules = self.ir_out.len(),
            links = shape.links.len(),
            "world up"
        );
    }

    fn fill_stats(&self, stats: &mut ProcessStats, now: SimTime, inputs: &WorldInputs) {
        let rx = inputs.ir.counters();
        let world = &self.world;
        stats.sim_s = now.as_secs_f64();
        stats.frames_rx = rx.received;
        stats.decode_errors = rx.decode_errors;
        stats.rx_dropped = rx.dropped;
        stats.ir_tx = world.counters.ir_delivered;
        let floor = world.floor().map(|f| {
            serde_json::json!({
                "pose": { "x": f.pose.x, "y": f.pose.y, "heading_deg": f.pose.heading_deg },
                "board_command": f.board_byte().map(bus::catalog::ir_command::describe),
                "jammer": f.jammer_byte().map(bus::catalog::ir_command::describe),
                "bursts": f.bursts,
                "reception": f.reception,
            })
        });
        let reconfigurations = world.reconfigurations();
        stats.extra = serde_json::json!({
            "ir": world.counters,
            "floor": floor,
            "control_received": self.control_received,
            // The truth a discovered matrix is compared with.
            "shape": world.shape().to_json(),
            "reconfigurations": reconfigurations,
            "reconfigure_errors": reconfigurations.iter().filter(|r| r.error.is_some()).count(),
        });
    }
}

/// Runs the world until SIGTERM/SIGINT.
pub fn run(mut spec: WorldSpec) -> anyhow::Result<()> {
    let ctx = spec.ctx.clone();
    let mut world = World::from_setup(&spec.setup);
    // Reading the library folder is I/O: done here, once; a library that cannot be read leaves
    // the world without one, and every reconfiguration is then refused (and logged).
    if let Some(dir) = &spec.library {
        match recognition::Library::load_dir(dir) {
            Ok((library, _)) => world.set_library(Arc::new(library)),
            Err(e) => tracing::warn!(library = %dir.display(), error = %e, "library unreadable"),
        }
    }
    let node = transport::create_node(&ctx.prefix, &ctx.name)?;
    let inputs = WorldInputs {
        ir: Receiver::open(&node, &transport::ir_tx(), Shape::ManyToOne)?,
        ctl: Receiver::open(&node, &transport::world_ctl(), Shape::ManyToOne)?,
    };
    let mut ir_out = BTreeMap::new();
    for (id, _) in &spec.setup.modules {
        ir_out.insert(
            *id,
            Sender::open(
                &node,
                &transport::ir_rx(*id),
                Shape::OneToOne,
                Origin::World,
            )?,
        );
    }
    let shell = WorldShell {
        world,
        ir_out,
        out: Vec::new(),
        control_received: 0,
    };
    event_loop::run(&mut spec.ctx, inputs, shell)
}
