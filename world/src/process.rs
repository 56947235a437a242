//! The world's process shell: IR blinks in from every module, deliveries out to the touching
//! modules' own IR channels. Blocks in a WaitSet on the IR notification.

use std::collections::BTreeMap;
use std::time::Duration;

use iceoryx2::prelude::CallbackProgression;
use iceoryx2::waitset::WaitSetRunResult;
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
}

fn ws<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow::anyhow!("waitset: {e:?}")
}

pub fn run(mut spec: WorldSpec) -> anyhow::Result<()> {
    let ctx = spec.ctx.clone();
    let scenario = scenarios::Scenario::resolve(&spec.scenario)?;
    let mut world = World::from_scenario(&scenario, spec.seed);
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
        let mut flush_stats = false;
        // Board bursts are timed: sleep until the next one, or until something arrives.
        let timeout = world
            .next_deadline()
            .map(|t| ctx.clock.wall_until(t))
            .unwrap_or(Duration::MAX);
        let result = waitset
            .wait_and_process_once_with_timeout(
                |id| {
                    flush_stats |= id.has_event_from(&stats_tick);
                    CallbackProgression::Continue
                },
                timeout,
            )
            .map_err(ws)?;
        if matches!(
            result,
            WaitSetRunResult::TerminationRequest | WaitSetRunResult::StopRequest
        ) {
            break;
        }
        let now = ctx.clock.now();
        let _step = tracing::debug_span!("step").entered();
        ctl_in.drain(|env| {
            let input = match env.body {
                Body::BoardCommand { byte } => WorldInput::BoardCommand(byte),
                Body::Jammer { byte } => WorldInput::Jammer(byte),
                Body::Fault(f) => WorldInput::Fault(f),
                _ => return,
            };
            tracing::info!(sim_s = now.as_secs_f64(), input = ?input, "control");
            world.handle(now, input, &mut deliveries);
            control_received += 1;
        });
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
    stats.extra = serde_json::json!({ "ir": world.counters, "floor": floor, "control_received": control_received });
}
