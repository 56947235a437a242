//! The module's process shell: iceoryx2 in, [`Module`] state machine, iceoryx2 out.
//!
//! It blocks in a WaitSet on two notifications (the wire's fan-out of its CAN segment and the
//! world's IR deliveries to this module) and a 1 s interval for its stats file, with a timeout
//! set to the state machine's next deadline. It never spins.

use std::time::Duration;

use serde::{Deserialize, Serialize};

use bus::process::Context;
use bus::stats::ProcessStats;
use bus::transport::{self, Receiver, Sender, Shape};
use bus::{Body, FaultCmd, NodeId, Origin};

use crate::{Fault, GaitLibrary, Input, Module, ModuleConfig, Output, VoteMode};
use bus::catalog::ir_command;
use bus::stats::DecisionStat;

/// What the launcher tells a module process.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ModuleSpec {
    pub ctx: Context,
    pub node: NodeId,
    pub segment: u8,
    pub dead_after_periods: f64,
    #[serde(default)]
    pub vote_mode: VoteMode,
    #[serde(default)]
    pub designated: Option<NodeId>,
    /// Gait library name (`quadruped16`, or a chain of `modules`).
    #[serde(default)]
    pub gaits: String,
    #[serde(default)]
    pub modules: usize,
    #[serde(default)]
    pub seed: u64,
    /// Plugged into the robot at start. An unplugged module's process waits silently until
    /// the world plugs it in (`Body::Power`), as a spare module in a box would.
    #[serde(default = "plugged_in")]
    pub powered: bool,
}

fn plugged_in() -> bool {
    true
}

impl ModuleSpec {
    pub fn config(&self) -> ModuleConfig {
        ModuleConfig {
            node: self.node,
            dead_after_periods: self.dead_after_periods,
            vote_mode: self.vote_mode,
            designated: self.designated,
            gaits: GaitLibrary::named(&self.gaits, self.modules),
            scan_phase_us: crate::scan_phase(self.node, self.seed),
        }
    }
}

fn ws<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow::anyhow!("waitset: {e:?}")
}

/// Runs one module until SIGTERM/SIGINT.
pub fn run(mut spec: ModuleSpec) -> anyhow::Result<()> {
    let ctx = spec.ctx.clone();
    let me = Origin::Node(spec.node);
    let node = transport::create_node(&ctx.prefix, &ctx.name)?;
    let mut can_out = Sender::open(
        &node,
        &transport::can_tx(spec.segment),
        Shape::ManyToOne,
        me,
    )?;
    let can_in = Receiver::open(&node, &transport::can_rx(spec.segment), Shape::OneToMany)?;
    let mut ir_out = Sender::open(&node, &transport::ir_tx(), Shape::ManyToOne, me)?;
    let ir_in = Receiver::open(&node, &transport::ir_rx(spec.node), Shape::OneToOne)?;
    // Faults for this module (launcher timeline, `ckbot chaos`): same name after a restart.
    let ctl_in = Receiver::open(&node, &transport::module_ctl(spec.node), Shape::ManyToOne)?;

    let waitset = transport::create_waitset()?;
    let _can_guard = waitset.attach_notification(can_in.listener()).map_err(ws)?;
    let _ir_guard = waitset.attach_notification(ir_in.listener()).map_err(ws)?;
    let _ctl_guard = waitset.attach_notification(ctl_in.listener()).map_err(ws)?;
    // The state machine's deadlines (60 Hz servo ticks, heartbeats) wake us through a timerfd
    // at their exact monotonic time; the WaitSet timeout is only a backstop.
    let timer = transport::DeadlineTimer::new()?;
    let _timer_guard = waitset.attach_notification(&timer).map_err(ws)?;
    let stats_tick = waitset
        .attach_interval(Duration::from_secs(1))
        .map_err(ws)?;
    spec.ctx.ready_and_await_clock()?;
    let ctx = &spec.ctx;

    let mut module = Module::new(spec.config());
    // An unplugged module (a spare, or one a reconfiguration took off the robot) is silent:
    // no heartbeat, no servo, nothing heard. Plugged in, it boots afresh.
    let mut powered = spec.powered;
    let mut stats = ProcessStats {
        role: "module".into(),
        name: ctx.name.clone(),
        pid: std::process::id(),
        node_id: Some(spec.node),
        ..Default::default()
    };
    let mut out: Vec<Output> = Vec::new();
    let mut frames_rx = 0u64;
    let mut faults_applied = 0u64;
    let mut faults_before = 0u64;
    let mut membership_before = u64::MAX;
    let mut decisions_before = 0usize;
    let mut stepped_before = false;
    tracing::info!(node = spec.node, segment = spec.segment, "module up");
    if !powered {
        tracing::info!(
            node = spec.node,
            decision = "unplugged",
            "a spare: silent until plugged in"
        );
    }
    loop {
        let deadline = if powered {
            module.next_deadline()
        } else {
            bus::SimTime::MAX
        };
        timer.arm_at(ctx.clock.mono_ns_at(deadline));
        let timeout = ctx.clock.wall_until(deadline) + Duration::from_millis(2);
        let flush_stats = match transport::wait_once(&waitset, &stats_tick, timeout)? {
            transport::Woken::Stop => break,
            transport::Woken::Run { stats_due } => stats_due,
        };
        timer.clear();
        let now = ctx.clock.now();
        // One state machine step; a debug span, so it costs nothing at the default level.
        let step = tracing::debug_span!(
            "step",
            inputs = tracing::field::Empty,
            outputs = tracing::field::Empty
        )
        .entered();
        let inputs_before = frames_rx + module.counters.ir_rx;
        let mut power: Option<bool> = None;
        ir_in.drain(|env| match env.body {
            Body::Power { on } if env.origin == Origin::World => power = Some(on),
            // Judged at its arrival (the world's send time), not when this process got the CPU
            // to handle it.
            Body::IrRx(frame) if powered && power != Some(false) => {
                let at = bus::SimTime(env.sim_us);
                module.handle(now, Input::IrAt { frame, at }, &mut out)
            }
            _ => {}
        });
        match power {
            // Plugged in, or re-plugged into another place of the robot: a fresh boot either
            // way (its boot-up heartbeat tells the controller the shape may have changed).
            Some(true) => {
                tracing::info!(node = spec.node, decision = "still", "plugged in: booting");
                module = Module::new(spec.config());
                powered = true;
            }
            Some(false) if powered => {
                tracing::info!(
                    node = spec.node,
                    decision = "unplugged",
                    "unplugged: silent"
                );
                powered = false;
                out.clear();
            }
            _ => {}
        }
        can_in.drain(|env| {
            // A cut wire addresses its deliveries: `delivered_to` keeps those for our side.
            if let Some((from, frame)) = env.body.delivered_to(spec.node)
                && from != me
                && powered
            {
                frames_rx += 1;
                module.handle(now, Input::Can { from, frame }, &mut out);
            }
        });
        ctl_in.drain(|env| {
            let fault = match env.body {
                Body::Fault(FaultCmd::Drop { rate_ppm, seed }) => Fault::Drop { rate_ppm, seed },
                Body::Fault(FaultCmd::Corrupt { rate_ppm, seed }) => {
                    Fault::Corrupt { rate_ppm, seed }
                }
                Body::Fault(FaultCmd::Lie { byte }) => Fault::Lie(byte),
                Body::Fault(FaultCmd::Heal) => Fault::Heal,
                _ => return,
            };
            tracing::warn!(fault = ?fault, from = ?env.origin, "fault injected");
            faults_applied += 1;
            module.handle(now, Input::Fault(fault), &mut out);
        });
        if powered {
            module.handle(now, Input::Timer, &mut out);
        }
        // A re-plug rebuilds the module (its counters start again at zero) mid-step.
        step.record(
            "inputs",
            (frames_rx + module.counters.ir_rx).saturating_sub(inputs_before),
        );
        step.record("outputs", out.len());

        let mut sent_can = false;
        let mut sent_ir = false;
        for o in out.drain(..) {
            match o {
                Output::Can(frame) => {
                    can_out.publish(now.micros(), Body::Can(frame))?;
                    sent_can = true;
                }
                Output::Ir { ports, byte } => {
                    ir_out.publish(now.micros(), Body::IrTx { ports, byte })?;
                    sent_ir = true;
                }
                Output::Actuate { command, step } => {
                    ir_out.publish(now.micros(), Body::Actuation { command, step })?;
                    sent_ir = true;
                }
                Output::Servo(_) => {}
                Output::Event(e) => log_event(&e),
            }
        }
        if sent_can {
            can_out.notify()?;
        }
        if sent_ir {
            ir_out.notify()?;
        }
        let membership_changed = module.membership_version() != membership_before;
        let decision_changed = module.history.len() != decisions_before
            || module.history.last().and_then(|d| d.first_step).is_some() != stepped_before;
        let fault_applied = faults_applied != faults_before || power.is_some();
        faults_before = faults_applied;
        if flush_stats || membership_changed || decision_changed || fault_applied {
            decisions_before = module.history.len();
            stepped_before = module.history.last().and_then(|d| d.first_step).is_some();
            membership_before = module.membership_version();
            fill_stats(
                &mut stats,
                &module,
                &can_in,
                &ir_in,
                frames_rx,
                can_out.sent + ir_out.sent,
                now.as_secs_f64(),
            );
            // `ckbot chaos` reads this to know its fault arrived.
            stats.extra["faults_applied"] = serde_json::json!(faults_applied);
            stats.extra["powered"] = serde_json::json!(powered);
            let _ = stats.write_to(&ctx.stats_path());
        }
    }
    fill_stats(
        &mut stats,
        &module,
        &can_in,
        &ir_in,
        frames_rx,
        can_out.sent + ir_out.sent,
        ctx.clock.now().as_secs_f64(),
    );
    let _ = stats.write_to(&ctx.stats_path());
    stats.extra["powered"] = serde_json::json!(powered);
    let _ = stats.write_to(&ctx.stats_path());
    tracing::info!(node = spec.node, "module down");
    Ok(())
}

/// Membership changes, votes, decisions, servo goals and IR bytes at info (rare); gait steps
/// and unknown frames at debug.
fn log_event(e: &crate::Event) {
    use crate::Event;
    match e {
        Event::PeerJoined(n) => tracing::info!(peer = n, "peer joined"),
        Event::PeerLeft(n) => tracing::info!(peer = n, "peer left"),
        Event::CoordinatorChanged { from, to } => {
            tracing::info!(from, to, "coordinator changed")
        }
        Event::ServoGoal(goal) => tracing::info!(goal, "servo goal"),
        // A few a second while a board broadcasts; the Debug form is what tests look for.
        Event::IrReceived(ir) => {
            tracing::info!(port = ir.port(), byte = ir.byte(), event = ?e, "ir received")
        }
        Event::Observed(byte) => {
            tracing::info!(vote = %bus::catalog::ir_command::describe(*byte), "vote")
        }
        Event::Decided {
            command,
            agreeing,
            total,
        } => tracing::info!(
            decision = %bus::catalog::ir_command::describe(*command),
            agreeing,
            total,
            "decided"
        ),
        Event::Stepped { command, step } => tracing::debug!(
            command = %bus::catalog::ir_command::describe(*command),
            step,
            "gait step"
        ),
        // A `decision` field puts these on the module's row of `ckbot plot`'s timeline.
        Event::GaitStarted(gait) => {
            tracing::info!(decision = %format!("gait {gait}"), "downloaded gait started")
        }
        Event::GaitStopped => tracing::info!(decision = "still", "downloaded gait stopped"),
        other => tracing::debug!(event = ?other, "event"),
    }
}

fn fill_stats(
    stats: &mut ProcessStats,
    module: &Module,
    can_in: &Receiver,
    ir_in: &Receiver,
    frames_rx: u64,
    frames_tx: u64,
    sim_s: f64,
) {
    let can = can_in.counters();
    let ir = ir_in.counters();
    stats.sim_s = sim_s;
    stats.frames_tx = frames_tx;
    stats.frames_rx = frames_rx;
    stats.rx_dropped = can.dropped + ir.dropped;
    stats.decode_errors = can.decode_errors + ir.decode_errors;
    stats.unknown_messages = module.counters.unknown_frames;
    stats.ir_rx = module.counters.ir_rx;
    stats.servo_ticks = module.counters.servo_ticks;
    stats.servo_ticks_missed = module.counters.servo_ticks_missed;
    stats.live_nodes = module.live();
    stats.virtual_id = module.virtual_id();
    stats.coordinator = Some(module.coordinator());
    stats.membership_complete_sim_s = Some(module.membership_changed_at.as_secs_f64());
    stats.position_centideg = Some(module.position());
    stats.vote = module.vote().map(ir_command::describe);
    stats.decision = module.decision().map(ir_command::describe);
    stats.gait_step = module.gait_step();
    stats.steps = module.counters.steps_played;
    stats.last_step_sim_s = module.counters.last_step_at.map(|t| t.as_secs_f64());
    stats.scale = module.decision().map(|_| module.scale());
    stats.decisions = module
        .history
        .iter()
        .map(|d| DecisionStat {
            command: ir_command::describe(d.command),
            decided_sim_s: d.decided_at.as_secs_f64(),
            agreeing: d.agreeing,
            total: d.total,
            first_step: d.first_step.map(|(s, _)| s),
            first_step_sim_s: d.first_step.map(|(_, t)| t.as_secs_f64()),
        })
        .collect();
    stats.extra = serde_json::json!({
        "coordinator_changes": module.counters.coordinator_changes,
        "observations_shared": module.counters.observations_shared,
        "go_sent": module.counters.go_sent,
        "ir_ignored": module.counters.ir_ignored,
        "limp": module.is_limp(),
        "servo_goal": module.servo_goal(),
        "crc_errors": module.counters.crc_errors,
        "fault_dropped": module.counters.fault_dropped,
        "fault_corrupted": module.counters.fault_corrupted,
        "go_withheld": module.counters.go_withheld,
        "vectors_sent": module.counters.vectors_sent,
        "second_round_decisions": module.counters.second_round_decisions,
        "fault_drop_ppm": module.faults().0,
        "fault_corrupt_ppm": module.faults().1,
        "lie": module.faults().2.and_then(ir_command::name),
        "discovery": {
            "epoch": module.discovery.epoch(),
            "sighted": module.discovery.sighted(),
            "counters": module.discovery.counters,
        },
        "gait": gait_json(module),
    });
}

/// The downloaded gait column, as the end-to-end tests compare it with the library's.
fn gait_json(module: &Module) -> serde_json::Value {
    let Some((number, column)) = module.gait_player.column() else {
        return serde_json::Value::Null;
    };
    let column = match column {
        crate::Column::Periodic {
            amplitude,
            frequency_centirad,
            phase,
        } => serde_json::json!({
            "type": "periodic",
            "amplitude": amplitude,
            "frequency_centirad": frequency_centirad,
            "phase": phase,
        }),
        crate::Column::Fixed { rows, period_cs } => serde_json::json!({
            "type": "fixed",
            "rows": rows,
            "period_cs": period_cs,
        }),
    };
    serde_json::json!({
        "number": number,
        "column": column,
        "playing": module.gait_player.is_playing(),
        "started_sim_s": module.gait_player.started().map(|t| t.as_secs_f64()),
        "starts_without_column": module.gait_player.starts_without_column,
    })
}
