//! Seeded chaos schedules on virtual time (Jepsen's nemesis, FoundationDB's simulation).
//!
//! [`schedule`] turns a seed into a swarm (a chain of 4..=7 modules) and a timeline of fault
//! values, exactly the [`Action`]s a scenario or `ckbot launch --at` names: kills followed by a
//! supervisor's restart, pauses and resumes, dropped and corrupted frames, liars, broken and
//! noisy receivers, all on fewer than half of the modules, and sometimes a cut of the bus; then
//! a final `heal`. [`run`] plays it on the real state machines and checks:
//!
//! - **safety**: no two correct modules (never touched by a fault) play different gaits at the same step (same Go step number
//!   within [`SAME_STEP_US`]), and no module that never lied decides a command nobody
//!   broadcast (the liars' command in particular: a lying minority never wins a majority);
//! - **liveness**: within [`LIVENESS_US`] after `heal`, every running module (restarted ones
//!   included) holds the same decision and, for a gait, plays a step of it after the heal. (Which
//!   command depends on what the IR let through; that chapter-4 question has its own tests.)
//! - **rejoin**: then, sometimes after a final `stop` or `limp` broadcast, once the boards
//!   have gone quiet, a set of modules is killed and restarted one by one: the coordinator with
//!   a majority (from five modules on: a lone survivor's word is not enough, see
//!   [`module_actor::vote::REJOIN_MIN_AGREEING`]) or a minority. With no new broadcast, within
//!   [`RESUME_US`] of the last restart every running module must hold the decision the swarm
//!   held before and, for a gait, play a step of it after that restart (state transfer on
//!   rejoin; the schedules never checked this before).
//!
//! A failure names its seed; `cargo test -p sim chaos_replay -- --nocapture` with
//! `CKBOT_CHAOS_SEED=<seed>` replays it and prints its timeline.

use bus::SimTime;
use bus::catalog::ir_command::{LIMP, STOP, TURN_LEFT, TURN_RIGHT, WALK};
use bus::catalog::timing;
use bus::rng::Rng;
use scenarios::{Action, Rate, Scenario, Target, TimedAction};

use crate::{Sim, SimConfig};

/// After `heal`, every running module must have decided within this (sim microseconds).
pub const LIVENESS_US: u64 = 3_000_000;
/// Two plays of one step number this close are the same step (one Go frame, or two Go frames
/// sent at once by two coordinators); a coordinator handing over a step later is a new step.
pub const SAME_STEP_US: u64 = 20_000;
/// After the last restart of the rejoin phase, the walk must resume within this.
pub const RESUME_US: u64 = 2_000_000;
/// Sim time of the final heal.
const HEAL_S: f64 = 11.0;
/// Sim time of the optional final `stop` or `limp` broadcast (after the liveness check).
const FINALE_S: f64 = 14.5;
/// Sim time of the rejoin phase's kills: every board has been quiet for half a second.
const REJOIN_S: f64 = FINALE_S + timing::BOARD_REPEAT_US as f64 / 1e6 + 0.5;
/// The liars' command: never broadcast, so deciding it is always wrong.
const LIE: u8 = TURN_RIGHT;

/// One seed's swarm and timeline.
#[derive(Clone, Debug)]
pub struct Schedule {
    pub seed: u64,
    pub scenario: Scenario,
    pub timeline: Vec<TimedAction>,
    /// The modules faults may touch (fewer than half).
    pub faulty: Vec<u8>,
    pub liars: Vec<u8>,
    /// Commands broadcast, in order; the last one follows the heal.
    pub broadcasts: Vec<u8>,
    /// The rejoin phase: the modules killed at [`REJOIN_S`] and restarted later, and whether
    /// they are the coordinator with a majority.
    pub rejoiners: Vec<u8>,
    pub rejoin_majority: bool,
}

/// What one run found.
#[derive(Clone, Debug, Default)]
pub struct Outcome {
    pub seed: u64,
    pub faults: usize,
    pub decisions_checked: usize,
    pub steps_checked: usize,
    pub violations: Vec<String>,
    /// Sim seconds from the heal until every running module agrees and steps.
    pub heal_to_decided_s: Option<f64>,
    /// Sim seconds from each kill until a module of the swarm steps again.
    pub kill_to_step_s: Vec<f64>,
    /// Sim seconds from the rejoin phase's last restart until every module holds the
    /// swarm's decision again (and steps, for a gait).
    pub rejoin_to_resumed_s: Option<f64>,
    /// CAN frames per decision (observations + Go + heartbeats are counted apart).
    pub frames: u64,
    pub crc_errors: u64,
}

fn at(t: f64, action: Action) -> TimedAction {
    TimedAction {
        t,
        text: format!("{t:.3}:{}", action.name()),
        action,
    }
}

fn round_ms(t: f64) -> f64 {
    (t * 1000.0).round() / 1000.0
}

/// The seed's swarm and fault timeline.
pub fn schedule(seed: u64) -> Schedule {
    let mut rng = Rng::new(seed ^ 0x0C4A_0500);
    let n = 4 + rng.below(4) as usize;
    let scenario = Scenario::chain(n);
    let ids = scenario.module_ids();
    let k = 1 + rng.below(((n - 1) / 2) as u64) as usize;
    let faulty = rng.pick(&ids, k);
    let mut timeline = vec![
        at(3.0, Action::Broadcast(WALK)),
        at(6.5, Action::Broadcast(TURN_LEFT)),
    ];
    let mut liars = Vec::new();
    let window = |rng: &mut Rng| round_ms(3.5 + rng.unit() * 5.0);
    for &m in &faulty {
        let node = Target::Node(m);
        for _ in 0..1 + rng.below(2) {
            let t = window(&mut rng);
            let d = round_ms(0.3 + rng.unit() * 2.5);
            let rate = Rate((100_000 + rng.below(500_000)) as u32);
            match rng.below(7) {
                0 => {
                    timeline.push(at(t, Action::Kill(node.clone())));
                    timeline.push(at(t + d, Action::Restart(node.clone())));
                }
                1 => {
                    timeline.push(at(t, Action::Pause(node.clone())));
                    timeline.push(at(t + d, Action::Resume(node.clone())));
                }
                2 => timeline.push(at(
                    t,
                    Action::Drop {
                        target: node.clone(),
                        rate,
                    },
                )),
                3 => timeline.push(at(
                    t,
                    Action::Corrupt {
                        target: node.clone(),
                        rate,
                    },
                )),
                4 => {
                    liars.push(m);
                    timeline.push(at(
                        t,
                        Action::Lie {
                            target: node.clone(),
                            byte: LIE,
                        },
                    ));
                }
                5 => timeline.push(at(
                    t,
                    Action::IrBreak {
                        target: node.clone(),
                        ports: Vec::new(),
                    },
                )),
                _ => timeline.push(at(
                    t,
                    Action::IrNoise {
                        target: node.clone(),
                        rate,
                    },
                )),
            }
        }
    }
    if rng.chance(0.5) {
        let size = 1 + rng.below(n as u64 - 1) as usize;
        let a = rng.pick(&ids, size);
        timeline.push(at(
            window(&mut rng),
            Action::Cut {
                segment: 0,
                a,
                b: Vec::new(),
            },
        ));
    }
    timeline.push(at(HEAL_S, Action::Heal));
    let mut broadcasts = vec![WALK, TURN_LEFT];
    // The rejoin phase, drawn last so the schedules above stay what they were per seed.
    match rng.below(3) {
        0 => broadcasts.push(STOP),
        1 => broadcasts.push(LIMP),
        _ => {}
    }
    if let Some(&c) = broadcasts.get(2) {
        timeline.push(at(FINALE_S, Action::Broadcast(c)));
    }
    let rejoin_majority = n >= 5 && rng.chance(0.5);
    let rejoiners = if rejoin_majority {
        // The lowest id is the coordinator once everything healed.
        let mut set = vec![ids[0]];
        set.extend(rng.pick(&ids[1..], n / 2));
        set
    } else {
        let k = 1 + rng.below(((n - 1) / 2) as u64) as usize;
        rng.pick(&ids, k)
    };
    for &m in &rejoiners {
        let node = Target::Node(m);
        timeline.push(at(REJOIN_S, Action::Kill(node.clone())));
        let d = round_ms(0.1 + rng.unit() * 2.9);
        timeline.push(at(REJOIN_S + d, Action::Restart(node)));
    }
    timeline.sort_by(|a, b| a.t.total_cmp(&b.t));
    liars.sort_unstable();
    liars.dedup();
    Schedule {
        seed,
        scenario,
        timeline,
        faulty,
        liars,
        broadcasts,
        rejoiners,
        rejoin_majority,
    }
}

/// Plays one seed's schedule and checks safety and liveness.
pub fn run(seed: u64) -> Outcome {
    let sched = schedule(seed);
    let mut sim = Sim::new(&SimConfig::new(sched.scenario.clone(), seed));
    sim.record_steps = true;
    sim.schedule_timeline(&sched.timeline);
    let heal = SimTime::from_secs_f64(HEAL_S);
    let deadline = heal.plus_us(LIVENESS_US);
    let mut out = Outcome {
        seed,
        faults: sched
            .timeline
            .iter()
            .filter(|a| !matches!(a.action, Action::Broadcast(_)))
            .count(),
        ..Outcome::default()
    };
    sim.run_while(deadline, |s| !(s.now > heal && converged(s, heal)));
    if sim.now > heal && converged(&sim, heal) {
        out.heal_to_decided_s = Some(sim.now.since(heal) as f64 / 1e6);
    } else {
        out.violations.push(format!(
            "liveness: {:.1} s after heal the running modules do not agree and step: {:?}",
            LIVENESS_US as f64 / 1e6,
            sim.decisions()
        ));
    }
    rejoin_phase(&mut sim, &sched, &mut out);
    // Let the swarm step on a little so the last Go steps are checked too.
    let end = sim.now.plus_us(4 * timing::GAIT_STEP_US);
    sim.run_until(end);
    // Safety 1: one gait per step.
    // Modules playing one Go frame play it within the same few milliseconds; two Go frames
    // with one step number from two coordinators at once (a split brain) land together too.
    let half = SAME_STEP_US;
    // Among correct modules: a faulty one (dropping its own frames, say) may believe itself
    // coordinator and step alone; what matters is that it never splits the correct ones.
    let mut steps: Vec<_> = sim
        .steps
        .iter()
        .filter(|r| !sched.faulty.contains(&r.node))
        .copied()
        .collect();
    steps.sort_by_key(|r| (r.step, r.at));
    out.steps_checked = steps.len();
    for (i, a) in steps.iter().enumerate() {
        for b in steps[i + 1..].iter().take_while(|b| b.step == a.step) {
            if b.at.since(a.at) <= half && a.command != b.command && a.node != b.node {
                out.violations.push(format!(
                    "safety: step {} played as {:#04x} by {:#04x} at {:.3} s and as {:#04x} by {:#04x} at {:.3} s",
                    a.step,
                    a.command,
                    a.node,
                    a.at.0 as f64 / 1e6,
                    b.command,
                    b.node,
                    b.at.0 as f64 / 1e6
                ));
            }
        }
    }
    // Safety 2: an honest module only decides what was broadcast.
    for (t, node, command) in &sim.decided {
        if sched.liars.contains(node) {
            continue;
        }
        out.decisions_checked += 1;
        if !sched.broadcasts.contains(command) {
            out.violations.push(format!(
                "safety: honest {node:#04x} decided {command:#04x} at {:.3} s (never broadcast)",
                t.0 as f64 / 1e6
            ));
        }
    }
    for (t, a, _) in &sim.applied {
        // The fault phase's kills (the rejoin phase's are timed by `rejoin_to_resumed_s`).
        if matches!(a, Action::Kill(_))
            && *t < heal
            && let Some(s) = sim.steps.iter().find(|s| s.at > *t)
        {
            out.kill_to_step_s.push(s.at.since(*t) as f64 / 1e6);
        }
    }
    out.frames = sim.traffic.frames;
    out.crc_errors = sim
        .modules
        .values()
        .map(|s| s.module.counters.crc_errors)
        .sum();
    out
}

/// Plays the rejoin phase: the swarm's decision before the kills must be every module's again,
/// and a gait must be stepping, within [`RESUME_US`] of the last restart.
fn rejoin_phase(sim: &mut Sim, sched: &Schedule, out: &mut Outcome) {
    let kills = SimTime::from_secs_f64(REJOIN_S);
    sim.run_until(SimTime(kills.0 - 1));
    let before = sim.decisions();
    let expected = before.values().next().copied().flatten();
    if expected.is_none() || before.values().any(|d| *d != expected) {
        out.violations.push(format!(
            "rejoin: the swarm did not agree before the restarts (final {:?}): {before:?}",
            sched.broadcasts.last()
        ));
        return;
    }
    let last = sched
        .timeline
        .iter()
        .filter(|a| matches!(a.action, Action::Restart(_)) && a.t >= REJOIN_S)
        .map(|a| SimTime::from_secs_f64(a.t))
        .max()
        .unwrap_or(kills);
    sim.run_until(last);
    let resumed = |s: &Sim| s.all_decided(expected.unwrap_or(0)) && converged(s, last);
    sim.run_while(last.plus_us(RESUME_US), |s| !resumed(s));
    if resumed(sim) {
        out.rejoin_to_resumed_s = Some(sim.now.since(last) as f64 / 1e6);
    } else {
        out.violations.push(format!(
            "rejoin: {:.1} s after the last restart of {:02x?} ({}) the swarm is not back on {:02x?}: {:?}",
            RESUME_US as f64 / 1e6,
            sched.rejoiners,
            if sched.rejoin_majority {
                "the coordinator and a majority"
            } else {
                "a minority"
            },
            expected,
            sim.decisions()
        ));
    }
}

/// Every running module holds the same decision, and for a gait has stepped since `since`.
fn converged(sim: &Sim, since: SimTime) -> bool {
    let d = sim.decisions();
    let mut values = d.values();
    let Some(first) = values.next() else {
        return true;
    };
    if values.any(|v| v != first) {
        return false;
    }
    match first {
        Some(c) if *c != bus::catalog::ir_command::STOP && *c != bus::catalog::ir_command::LIMP => {
            d.keys().all(|n| {
                sim.steps
                    .iter()
                    .rev()
                    .take_while(|s| s.at > since)
                    .any(|s| s.node == *n && s.command == *c)
            })
        }
        _ => true,
    }
}

/// A schedule as text, for a failure message.
pub fn describe(s: &Schedule) -> String {
    let mut t = format!(
        "seed {} : {} modules {:?}, faulty {:?}, liars {:?}, rejoiners {:?}{}\n",
        s.seed,
        s.scenario.modules.len(),
        s.scenario.module_ids(),
        s.faulty,
        s.liars,
        s.rejoiners,
        if s.rejoin_majority {
            " (coordinator + majority)"
        } else {
            ""
        }
    );
    for a in &s.timeline {
        t.push_str(&format!("  {:>7.3} s  {:?}\n", a.t, a.action));
    }
    t
}

/// What one Byzantine agreement trial found.
#[derive(Clone, Debug, Default)]
pub struct Agreement {
    pub modules: usize,
    pub liars: usize,
    /// Decisions taken by correct modules.
    pub decisions: usize,
    /// Correct modules that decided something other than the broadcast command.
    pub wrong: usize,
    /// Distinct commands decided by correct modules (agreement: at most one).
    pub distinct: usize,
    /// Correct modules that decided the broadcast command by the end.
    pub decided_right: usize,
    /// CAN frames of votes, vectors and Go per decision (heartbeats apart).
    pub frames_per_decision: f64,
    /// Second-round vote-vector frames of the trial.
    pub vectors: u64,
    /// Decisions correct modules took from the second round (the others followed the Go).
    pub second_round_decisions: u64,
}

/// Seed 4.5's Byzantine case on the simulation: `liars` modules report a wrong command and
/// switch it every 1.5 s (the worst a liar on a broadcast bus can do: it cannot tell receivers
/// different things, so it changes its story over time), while a random half of the correct
/// modules lose 30% of the frames they receive (frames lost at some receivers but not others).
/// `liars = None` takes the mode's bound: floor((n-1)/3) for two-thirds, floor((n-1)/2) for
/// majority.
pub fn byzantine(seed: u64, mode: module_actor::VoteMode, liars: Option<usize>) -> Agreement {
    let mut rng = Rng::new(seed ^ 0xB1_2A47);
    let n = [4usize, 7, 10, 13][rng.below(4) as usize];
    let f = liars.unwrap_or(match mode {
        module_actor::VoteMode::TwoThirds => (n - 1) / 3,
        _ => (n - 1) / 2,
    });
    let scenario = Scenario::chain(n);
    let ids = scenario.module_ids();
    let liar_ids = rng.pick(&ids, f);
    let correct: Vec<u8> = ids
        .iter()
        .copied()
        .filter(|i| !liar_ids.contains(i))
        .collect();
    let mut config = SimConfig::new(scenario, seed);
    config.vote_mode = mode;
    let mut sim = Sim::new(&config);
    sim.record_steps = true;
    let lossy = rng.pick(&correct, correct.len() / 2);
    for m in &lossy {
        sim.rx_loss.insert(*m, 300_000);
    }
    let mut timeline = vec![at(3.0, Action::Broadcast(WALK))];
    for (k, t) in [2.5, 4.0, 5.5, 7.0, 8.5].iter().enumerate() {
        let byte = if k % 2 == 0 { TURN_RIGHT } else { TURN_LEFT };
        for l in &liar_ids {
            timeline.push(at(
                *t,
                Action::Lie {
                    target: Target::Node(*l),
                    byte,
                },
            ));
        }
    }
    sim.schedule_timeline(&timeline);
    sim.run_until(SimTime::from_secs_f64(12.0));
    let mut out = Agreement {
        modules: n,
        liars: f,
        ..Agreement::default()
    };
    let mut commands = std::collections::BTreeSet::new();
    for (_, node, command) in &sim.decided {
        if correct.contains(node) {
            out.decisions += 1;
            commands.insert(*command);
            if *command != WALK {
                out.wrong += 1;
            }
        }
    }
    out.distinct = commands.len();
    out.decided_right = correct
        .iter()
        .filter(|c| sim.module(**c).decision() == Some(WALK))
        .count();
    out.vectors = sim.traffic.vectors;
    out.second_round_decisions = correct
        .iter()
        .map(|c| sim.module(*c).counters.second_round_decisions)
        .sum();
    let per = (sim.traffic.observations + sim.traffic.go + sim.traffic.vectors) as f64;
    out.frames_per_decision = per / (out.decisions.max(1) as f64 / correct.len() as f64).max(1.0);
    out
}
