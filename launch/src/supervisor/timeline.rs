//! Actions, live: the scenario's timeline and the tools' requests (`ckbot chaos`, `ckbot top`)
//! are resolved by the one resolver ([`scenarios::action::resolve`]) against the supervisor's
//! view of the swarm, and the effects it answers are carried out here and recorded in
//! `faults.jsonl`. Nothing here decides what an action means.

use bus::catalog::Message;
use bus::{Body, FaultCmd};
use scenarios::action::{self, Effect, Signal, WireControl, WorldCommand};
use scenarios::{Action, TimedAction};

use super::Supervisor;
use super::bus::cut_bodies;
use crate::summary::FaultRecord;

/// The scenario's timeline, in time order, and the run's one stream for target choices and
/// fault coins (seeded as the simulation's, so the same seed makes the same choices).
pub(super) struct Timeline {
    entries: Vec<TimedAction>,
    next: usize,
    pub(super) rng: bus::rng::Rng,
}

impl Timeline {
    pub(super) fn new(entries: Vec<TimedAction>, seed: u64) -> Self {
        Timeline {
            entries,
            next: 0,
            rng: action::rng_for(seed),
        }
    }

    /// The next entry whose time has come by sim time `now`, once each.
    pub(super) fn next_due(&mut self, now: f64) -> Option<TimedAction> {
        let a = self.entries.get(self.next).filter(|a| a.t <= now)?.clone();
        self.next += 1;
        Some(a)
    }

    /// When the next entry is due (sim seconds), if any is left.
    pub(super) fn next_at(&self) -> Option<f64> {
        self.entries.get(self.next).map(|a| a.t)
    }

    /// Every entry has been carried out.
    pub(super) fn is_done(&self) -> bool {
        self.next >= self.entries.len()
    }
}

/// Who asked for an action, which decides what a kill means (see [`Supervisor::carry_out`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Source {
    /// The scenario's timeline: a kill is the operator's deliberate fault.
    Timeline,
    /// `ckbot chaos` through the request folder: a kill stands for a crash, which the restart
    /// policy answers.
    Chaos,
    /// An operator's request that says it means it (`ckbot top`'s `k`: `hold` in the request):
    /// a kill holds the process down, as a timeline kill does.
    Operator,
}

impl Source {
    fn word(self) -> &'static str {
        match self {
            Source::Timeline => "timeline",
            Source::Chaos => "chaos",
            Source::Operator => "operator",
        }
    }

    /// Whether a kill from here is deliberate (held under `on-failure`).
    fn holds_kills(self) -> bool {
        matches!(self, Source::Timeline | Source::Operator)
    }
}

/// The processes effects are about, once each in order, for the record.
fn subjects(effects: &[Effect]) -> Vec<String> {
    let mut out: Vec<String> = Vec::new();
    for e in effects {
        let name = e.subject().to_string();
        if !out.contains(&name) {
            out.push(name);
        }
    }
    out
}

/// A timeline action or a tool's request as the story tells it: `boards broadcast walk`,
/// `timeline: kill:coordinator -> module-0x12`.
fn tell_action(action: &Action, text: &str, effects: &[Effect], source: &str) -> String {
    // The timeline's text starts with its time (`8:kill:coordinator`); the line has it already.
    let what =
        text.split_once(':').map_or(
            text,
            |(t, rest)| {
                if t.parse::<f64>().is_ok() { rest } else { text }
            },
        );
    if let Action::Broadcast(byte) = action {
        return format!(
            "{source}: the boards broadcast {}",
            bus::catalog::ir_command::describe(*byte)
        );
    }
    let targets = subjects(effects);
    if targets.is_empty() {
        format!("{source}: {what} (nothing to do)")
    } else {
        format!("{source}: {what} -> {}", targets.join(", "))
    }
}

impl Supervisor {
    /// Runs one timeline entry: resolved against the supervisor's view, carried out, recorded.
    pub(super) fn execute(&mut self, a: &TimedAction, now: f64) -> anyhow::Result<()> {
        let view = self.view();
        let effects = match action::resolve(&a.action, &view, &mut self.timeline.rng) {
            Ok(e) => e,
            Err(why) => {
                tracing::warn!(sim_s = now, action = %a.text, "timeline: {why}");
                Vec::new()
            }
        };
        tracing::info!(sim_s = now, action = %a.text, effects = ?effects, "timeline");
        self.story
            .say(now, tell_action(&a.action, &a.text, &effects, "timeline"));
        self.carry_out(&effects, Source::Timeline, now)?;
        let record = FaultRecord {
            sim_s: now,
            action: a.text.clone(),
            targets: subjects(&effects),
        };
        crate::views::faults::append(self.run_dir(), &record);
        // Board commands are the user's commands, not faults: the summary lists them apart.
        if !matches!(a.action, Action::Broadcast(_)) {
            self.record.faults.push(record);
        }
        self.write_processes();
        Ok(())
    }

    /// Does what the effects say, and nothing else. A timeline `kill` is deliberate (the
    /// process stays dead under `on-failure`); a tool's (`ckbot chaos kill`) is a failure the
    /// restart policy answers, as a crash would be.
    fn carry_out(&mut self, effects: &[Effect], source: Source, now: f64) -> anyhow::Result<()> {
        // What this call sends is all a request's answer lists.
        self.bus.sent.clear();
        let mut can = false;
        for e in effects {
            match e {
                Effect::Signal { process, signal } => {
                    let Some(i) = self.index_of(*process) else {
                        continue;
                    };
                    self.children[i].signal((*signal).into());
                    self.children[i].paused = *signal == Signal::Stop;
                    if *signal == Signal::Kill && source.holds_kills() {
                        self.reap_these(&[i]);
                        // Under `always` the verdict is a restart after the base backoff,
                        // which `restart_due` carries out; otherwise it stays down.
                        let _ = self.children[i]
                            .restart
                            .killed_on_purpose(now, &self.setup.supervision);
                    }
                }
                Effect::Restart(process) => {
                    if let Some(i) = self.index_of(*process) {
                        self.restart_now(&[i])?;
                    }
                }
                Effect::Module { module, fault } => {
                    self.bus
                        .module_ctl(*module, self.now_us(), Body::Fault(*fault))?
                }
                Effect::Wire { segment, control } => match control {
                    WireControl::Cut(cut) => {
                        for body in cut_bodies(cut) {
                            self.bus.wire_ctl(*segment, self.now_us(), body)?;
                        }
                    }
                    WireControl::Heal => {
                        self.bus
                            .wire_ctl(*segment, self.now_us(), Body::Fault(FaultCmd::Heal))?
                    }
                },
                Effect::Bridge { host, partitioned } => self.bus.bridge_ctl(
                    *host,
                    self.now_us(),
                    Body::Partition { on: *partitioned },
                )?,
                Effect::World(cmd) => match cmd {
                    WorldCommand::Broadcast(byte) => {
                        self.bus
                            .world_ctl(self.now_us(), Body::BoardCommand { byte: *byte })?;
                        self.record.broadcasts.push((now, *byte));
                    }
                    WorldCommand::Jam(byte) => self
                        .bus
                        .world_ctl(self.now_us(), Body::Jammer { byte: *byte })?,
                    WorldCommand::Reconfigure(name) => {
                        // The parser bounds the length, so the name fits.
                        let short = bus::ShortName::new(name).ok_or_else(|| {
                            anyhow::anyhow!("configuration name '{name}' too long")
                        })?;
                        self.bus
                            .world_ctl(self.now_us(), Body::Reconfigure { name: short })?;
                        self.record
                            .reconfigurations
                            .push(crate::summary::Reconfiguration {
                                sim_s: now,
                                config: name.clone(),
                                source: source.word().into(),
                            });
                    }
                    WorldCommand::Fault(f) => self.bus.world_ctl(self.now_us(), Body::Fault(*f))?,
                    WorldCommand::Kick { strength_pct } => self.bus.world_ctl(
                        self.now_us(),
                        Body::Kick {
                            strength_pct: *strength_pct,
                        },
                    )?,
                    WorldCommand::Sae(f) => {
                        self.bus.world_ctl(self.now_us(), Body::SaeFault(*f))?
                    }
                },
                Effect::Servo {
                    node,
                    segment,
                    centideg,
                } => {
                    self.bus.can(
                        *segment,
                        self.now_us(),
                        Message::ServoCommand {
                            target: *node,
                            centideg: *centideg,
                        },
                    )?;
                    can = true;
                }
            }
        }
        if can {
            self.bus.notify_can()?;
        }
        Ok(())
    }

    /// Carries out what tools asked through `<run>/requests/` (see [`crate::requests`]): the
    /// same resolver as the timeline, against the view of this moment; the effects (or why
    /// there were none) go back to the tool in the request's answer.
    pub(super) fn take_requests(&mut self, now: f64) -> anyhow::Result<()> {
        for (path, req) in crate::requests::pending(self.run_dir()) {
            let req = match req {
                Ok(r) => r,
                Err(e) => {
                    tracing::warn!(error = %e, "unreadable request ignored");
                    crate::requests::done(&path);
                    continue;
                }
            };
            let mut answer = crate::requests::Answer {
                sim_s: now,
                ..Default::default()
            };
            match req.actions() {
                Err(e) => answer.refused = Some(e),
                Ok(actions) => {
                    let mut effects = Vec::new();
                    for a in &actions {
                        let view = self.view();
                        match action::resolve(a, &view, &mut self.timeline.rng) {
                            Ok(e) => effects.extend(e),
                            Err(why) => answer.refused = Some(why.to_string()),
                        }
                    }
                    tracing::warn!(sim_s = now, request = %req.text, source = %req.source, effects = ?effects, refused = ?answer.refused, "request");
                    // A request either happens whole or not at all.
                    if answer.refused.is_some() {
                        effects.clear();
                    }
                    let source = if req.hold {
                        Source::Operator
                    } else {
                        Source::Chaos
                    };
                    match &answer.refused {
                        Some(why) => self
                            .story
                            .say(now, format!("{}: {} refused: {why}", req.source, req.text)),
                        None => self.story.say(
                            now,
                            tell_action(
                                actions.first().unwrap_or(&Action::Heal),
                                &req.text,
                                &effects,
                                &req.source,
                            ),
                        ),
                    }
                    if let Err(e) = self.carry_out(&effects, source, now) {
                        answer.failed = Some(format!("{e:#}"));
                    }
                    answer.sent = std::mem::take(&mut self.bus.sent);
                    if !effects.is_empty() {
                        let record = FaultRecord {
                            sim_s: now,
                            action: format!("{now:.3}:{} ({})", req.text, req.source),
                            targets: subjects(&effects),
                        };
                        crate::views::faults::append_line(
                            self.run_dir(),
                            &crate::views::faults::FaultLine {
                                wall_us: bus::logfmt::wall_us(),
                                sim_s: now,
                                action: record.action.clone(),
                                kind: actions.first().map(|a| a.name()).unwrap_or("").into(),
                                targets: record.targets.clone(),
                                source: req.source.clone(),
                            },
                        );
                        self.record.faults.push(record);
                    }
                    answer.effects = effects.iter().map(|e| e.to_string()).collect();
                }
            }
            // Recorded before processes.json shows the change, so a view that sees the new
            // state finds the fault line too.
            self.write_processes();
            if req.answer {
                crate::requests::answer(&path, &answer);
            }
            // Only now: the tool that waits for this sees the request done and recorded.
            crate::requests::done(&path);
        }
        Ok(())
    }
}
