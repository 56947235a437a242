//! The world's process shell: IR blinks in from every module, deliveries out to the touching
//! modules' own IR channels. Blocks in a WaitSet on the IR notification.
//!
//! `Body::Reconfigure` on the control channel re-plugs a robot: the shell looks the
//! configuration up in the library folder (file I/O stays out of the state machine), the
//! [`World`] picks the new placement, and the shell sends `Body::Power` to the modules that
//! leave or join the shape. An unknown name is logged and counted; the world goes on.

use std::collections::BTreeMap;
use std::time::Duration;

use serde::{Deserialize, Serialize};

use bus::process::Context;
use bus::stats::ProcessStats;
use bus::transport::{self, Receiver, Sender, Shape};
use bus::{Body, NodeId, Origin};

use crate::{IrDelivery, World, WorldInput};

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct WorldSpec {
    pub ctx: Context,
    /// The scenario file (or `chain:N`) whose topology is the ground truth.
    pub scenario: String,
    #[serde(default)]
    pub seed: u64,
    /// The robot settings the launcher settled on (pool size, library), so the world places
    /// the robot exactly as the launcher did.
    #[serde(default)]
    pub robot: scenarios::RobotOptions,
}

/// One reconfiguration the world was asked for, for its stats.
#[derive(Clone, Debug, Serialize)]
struct ReconfigureRecord {
    sim_s: f64,
    name: String,
    /// The epoch reached, or None if refused.
    epoch: Option<u32>,
    node_ids: Vec<NodeId>,
    powered_on: Vec<NodeId>,
    powered_off: Vec<NodeId>,
    error: Option<String>,
}

/// The matrix of a library configuration by its ConfigName.
fn library_rows(library: &std::path::Path, name: &str) -> Result<Vec<Vec<u8>>, String> {
    let (lib, _) = recognition::Library::load_dir(library).map_err(|e| e.to_string())?;
    let i = lib.find(name).ok_or_else(|| {
        format!(
            "no configuration named '{name}' in library {}",
            library.display()
        )
    })?;
    Ok(lib.entries()[i].config.matrix.to_rows())
}

fn ws<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow::anyhow!("waitset: {e:?}")
}

pub fn run(mut spec: WorldSpec) -> anyhow::Result<()> {
    let ctx = spec.ctx.clone();
    let mut scenario = scenarios::Scenario::resolve(&spec.scenario)?;
    scenario
        .configure_robot(&spec.robot, spec.seed)
        .map_err(|e| anyhow::anyhow!("{}: {e}", spec.scenario))?;
    let library = scenario
        .robot
        .as_ref()
        .map(|r| r.library.clone())
        .unwrap_or_else(recognition::Library::default_dir);
    let mut world = World::from_scenario(&scenario, spec.seed);
    let mut reconfigurations: Vec<ReconfigureRecord> = Vec::new();
    let node = transport::create_node(&ctx.prefix, &ctx.name)?;
    let ir_in = Receiver::open(&node, &transport::ir_tx(), Shape::ManyToOne)?;
    let ctl_in = Receiver::open(&node, &transport::world_ctl(), Shape::ManyToOne)?;
    let mut ir_out: BTreeMap<NodeId, Sender> = BTreeMap::new();
    for m in &scenario.modules {
        ir_out.insert(
            m.id,
            Sender::open(
                &node,
                &transport::ir_rx(m.id),
                Shape::OneToOne,
                Origin::World,
            )?,
        );
    }
    let waitset = transport::create_waitset()?;
    let _ir_guard = waitset.attach_notification(ir_in.listener()).map_err(ws)?;
    let _ctl_guard = waitset.attach_notification(ctl_in.listener()).map_err(ws)?;
    let stats_tick = waitset
        .attach_interval(Duration::from_secs(1))
        .map_err(ws)?;
    spec.ctx.ready_and_await_clock()?;
    let ctx = &spec.ctx;
    let mut stats = ProcessStats {
        role: "world".into(),
        name: ctx.name.clone(),
        pid: std::process::id(),
        ..Default::default()
    };
    let mut deliveries: Vec<IrDelivery> = Vec::new();
    let (mut control_received, mut control_acked) = (0u64, 0u64);
    tracing::info!(
        modules = scenario.modules.len(),
        links = scenario.links.len(),
        "world up"
    );
    loop {
        // Board bursts are timed: sleep until the next one, or until something arrives.
        let timeout = world
            .next_deadline()
            .map(|t| ctx.clock.wall_until(t))
            .unwrap_or(Duration::MAX);
        let flush_stats = match transport::wait_once(&waitset, &stats_tick, timeout)? {
            transport::Woken::Stop => break,
            transport::Woken::Run { stats_due } => stats_due,
        };
        let now = ctx.clock.now();
        let _step = tracing::debug_span!("step").entered();
        let mut reshape: Vec<Option<String>> = Vec::new();
        ctl_in.drain(|env| {
            let input = match env.body {
                Body::BoardCommand { byte } => WorldInput::BoardCommand(byte),
                Body::Jammer { byte } => WorldInput::Jammer(byte),
                Body::Fault(f) => WorldInput::Fault(f),
                Body::Reconfigure { name } => {
                    reshape.push(name.as_str().map(str::to_string));
                    control_received += 1;
                    return;
                }
                _ => return,
            };
            tracing::info!(sim_s = now.as_secs_f64(), input = ?input, "control");
            world.handle(now, input, &mut deliveries);
            control_received += 1;
        });
        for name in reshape {
            let sim_s = now.as_secs_f64();
            let name = name.unwrap_or_else(|| "<not UTF-8>".into());
            let result = library_rows(&library, &name)
                .and_then(|rows| world.reconfigure(&name, &rows).map_err(|e| e.to_string()));
            let mut rec = ReconfigureRecord {
                sim_s,
                name: name.clone(),
                epoch: None,
                node_ids: Vec::new(),
                powered_on: Vec::new(),
                powered_off: Vec::new(),
                error: None,
            };
            match result {
                Ok(power) => {
                    for (n, on) in &power {
                        if let Some(tx) = ir_out.get_mut(n) {
                            tx.publish(now.micros(), Body::Power { on: *on })?;
                            tx.notify()?;
                        }
                        if *on {
                            rec.powered_on.push(*n);
                        } else {
                            rec.powered_off.push(*n);
                        }
                    }
                    let shape = world.shape();
                    rec.epoch = Some(shape.epoch);
                    rec.node_ids = shape.node_ids.clone();
                    tracing::info!(
                        sim_s,
                        config = %name,
                        epoch = shape.epoch,
                        node_ids = ?shape.node_ids,
                        powered_on = ?rec.powered_on,
                        powered_off = ?rec.powered_off,
                        "reconfigured"
                    );
                }
                Err(e) => {
                    tracing::warn!(sim_s, config = %name, error = %e, "reconfiguration refused");
                    rec.error = Some(e);
                }
            }
            reconfigurations.push(rec);
        }
        ir_in.drain(|env| {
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
            world.handle(now, input, &mut deliveries);
        });
        world.handle(now, WorldInput::Timer, &mut deliveries);
        let mut woken: Vec<NodeId> = Vec::new();
        for d in deliveries.drain(..) {
            if let Some(tx) = ir_out.get_mut(&d.to) {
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
        // One wake-up per module per burst, however many of its ports were lit.
        for n in woken {
            if let Some(tx) = ir_out.get(&n) {
                tx.notify()?;
            }
        }
        // A control command is acknowledged at once through the stats file: the tool that
        // sent it waits for that before it lets its publisher (and the sample) go.
        if flush_stats || control_received != control_acked {
            control_acked = control_received;
            fill(
                &mut stats,
                &world,
                &ir_in,
                now.as_secs_f64(),
                control_received,
                &reconfigurations,
            );
            let _ = stats.write_to(&ctx.stats_path());
        }
    }
    fill(
        &mut stats,
        &world,
        &ir_in,
        ctx.clock.now().as_secs_f64(),
        control_received,
        &reconfigurations,
    );
    let _ = stats.write_to(&ctx.stats_path());
    Ok(())
}

fn fill(
    stats: &mut ProcessStats,
    world: &World,
    ir_in: &Receiver,
    sim_s: f64,
    control_received: u64,
    reconfigurations: &[ReconfigureRecord],
) {
    let rx = ir_in.counters();
    stats.sim_s = sim_s;
    stats.frames_rx = rx.received;
    stats.decode_errors = rx.decode_errors;
    stats.rx_dropped = rx.dropped;
    stats.ir_tx = world.counters.ir_delivered;
    let floor = world.floor.as_ref().map(|f| {
        serde_json::json!({
            "pose": { "x": f.pose.x, "y": f.pose.y, "heading_deg": f.pose.heading_deg },
            "board_command": f.board_byte().map(bus::catalog::ir_command::describe),
            "jammer": f.jammer_byte().map(bus::catalog::ir_command::describe),
            "bursts": f.bursts,
            "reception": f.reception,
        })
    });
    stats.extra = serde_json::json!({
        "ir": world.counters,
        "floor": floor,
        "control_received": control_received,
        // The truth a discovered matrix is compared with.
        "shape": world.shape().to_json(),
        "reconfigurations": reconfigurations,
        "reconfigure_errors": reconfigurations.iter().filter(|r| r.error.is_some()).count(),
    });
}
