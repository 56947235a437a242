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
//!
//! [`nemesis`] is the long form on the quadruped (issue 12): 100 faults over 120 s in rounds
//! on a minority, drawn from the same fault kinds ([`Kind`]), plus cuts and world and wire
//! kills, a heal per round, then a final heal and `stop`. Every entry names its node and
//! carries the text `--at` takes, so the same plan runs here ([`run_nemesis`]) and live
//! (`ckbot chaos-plan --seed N`, `tests/tests/nemesis.rs`), and one [`judge`] rules on both
//! from a [`Record`]: one gait per step, only broadcast commands decided, every restart
//! rejoined, every round recovered, all stopped at the end.
//! `CKBOT_NEMESIS_SEED=<seed> cargo test -p sim nemesis_replay -- --nocapture` replays one.

use std::collections::BTreeMap;

use bus::catalog::ir_command::{self, LIMP, STOP, TURN_LEFT, TURN_RIGHT, WALK};
use bus::catalog::timing;
use bus::rng::Rng;
use bus::{NodeId, ProcessName, SimTime};
use scenarios::action::{Effect, Signal};
use scenarios::{Action, Rate, Scenario, Target, TimedAction};

use crate::{Sim, SimConfig, StepRecord};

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

/// A timeline entry, with the text `--at` takes (it reads back to the same entry).
fn at(t: f64, action: Action) -> TimedAction {
    TimedAction {
        t,
        text: format!("{t}:{action}"),
        action,
    }
}

/// One kind of fault on one module, and the timeline entries that make it (and undo it, for
/// those that end by themselves). Both generators draw from these.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    /// SIGKILL, then the supervisor's restart `d` later.
    KillRestart,
    /// SIGSTOP, then SIGCONT `d` later.
    PauseResume,
    Drop,
    Corrupt,
    /// Report the liars' command ([`LIE`]), never broadcast.
    Lie,
    IrBreak,
    IrNoise,
    /// Kill and start again at once (`restart:`).
    Restart,
}

impl Kind {
    /// The first seven, in the order [`schedule`] draws them (its schedules stay what they
    /// were per seed).
    pub const ALL: [Kind; 8] = [
        Kind::KillRestart,
        Kind::PauseResume,
        Kind::Drop,
        Kind::Corrupt,
        Kind::Lie,
        Kind::IrBreak,
        Kind::IrNoise,
        Kind::Restart,
    ];

    /// The timeline entries of this fault on `m` from `t`; `d` is how long a kill or a
    /// pause lasts, `rate` the share of frames a drop or corruption takes.
    pub fn episode(self, m: u8, t: f64, d: f64, rate: Rate) -> Vec<TimedAction> {
        let node = Target::node(m);
        let target = node.clone();
        match self {
            Kind::KillRestart => vec![
                at(t, Action::Kill(target)),
                at(round_ms(t + d), Action::Restart(node)),
            ],
            Kind::PauseResume => vec![
                at(t, Action::Pause(target)),
                at(round_ms(t + d), Action::Resume(node)),
            ],
            Kind::Drop => vec![at(t, Action::Drop { target, rate })],
            Kind::Corrupt => vec![at(t, Action::Corrupt { target, rate })],
            Kind::Lie => vec![at(t, Action::Lie { target, byte: LIE })],
            Kind::IrBreak => vec![at(
                t,
                Action::IrBreak {
                    target,
                    ports: Vec::new(),
                },
            )],
            Kind::IrNoise => vec![at(t, Action::IrNoise { target, rate })],
            Kind::Restart => vec![at(t, Action::Restart(target))],
        }
    }

    /// How many timeline entries it makes.
    fn entries(self) -> usize {
        match self {
            Kind::KillRestart | Kind::PauseResume => 2,
            _ => 1,
        }
    }
}

/// The node ids of a one-segment scenario (the generated chains the schedules run on).
fn node_ids(scenario: &Scenario) -> Vec<NodeId> {
    scenario.module_ids().iter().map(|a| a.node).collect()
}

fn round_ms(t: f64) -> f64 {
    (t * 1000.0).round() / 1000.0
}

/// The seed's swarm and fault timeline.
pub fn schedule(seed: u64) -> Schedule {
    let mut rng = Rng::new(seed ^ 0x0C4A_0500);
    let n = 4 + rng.below(4) as usize;
    let scenario = Scenario::chain(n);
    let ids = node_ids(&scenario);
    let k = 1 + rng.below(((n - 1) / 2) as u64) as usize;
    let faulty = rng.pick(&ids, k);
    let mut timeline = vec![
        at(3.0, Action::Broadcast(WALK)),
        at(6.5, Action::Broadcast(TURN_LEFT)),
    ];
    let mut liars = Vec::new();
    let window = |rng: &mut Rng| round_ms(3.5 + rng.unit() * 5.0);
    for &m in &faulty {
        for _ in 0..1 + rng.below(2) {
            let t = window(&mut rng);
            let d = round_ms(0.3 + rng.unit() * 2.5);
            let rate = Rate((100_000 + rng.below(500_000)) as u32);
            let kind = Kind::ALL[rng.below(7) as usize];
            if kind == Kind::Lie {
                liars.push(m);
            }
            timeline.extend(kind.episode(m, t, d, rate));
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
        let node = Target::node(m);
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
    let ids = node_ids(&scenario);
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
                    target: Target::node(*l),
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

/// How long one nemesis round lasts (sim seconds): module faults, then maybe the wire, then a
/// heal.
pub const NEMESIS_ROUND_S: f64 = 12.0;
/// When the nemesis starts: the walk was broadcast at 3 s and the boards went quiet at 9 s.
pub const NEMESIS_START_S: f64 = 10.0;
/// Two plays of one step number within one step period are plays of one step.
pub const NEMESIS_SAME_STEP_US: u64 = timing::GAIT_STEP_US;
/// A restarted module must have decided again within this of its restart (a boot window,
/// the rejoin window, and a margin), if it lives that long and is not cut off.
pub const REJOIN_US: u64 = 4_000_000;

/// How big a nemesis is: `faults` timeline entries (every one but the broadcasts and the
/// final heal) within `span_s` sim seconds from [`NEMESIS_START_S`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NemesisSize {
    pub faults: usize,
    pub span_s: f64,
}

impl Default for NemesisSize {
    /// The issue's size: 100 faults over 120 s.
    fn default() -> Self {
        NemesisSize {
            faults: 100,
            span_s: 120.0,
        }
    }
}

/// A seed's nemesis against a swarm: the walk broadcast, the faults in rounds, the final heal
/// and a `stop` broadcast.
#[derive(Clone, Debug)]
pub struct Nemesis {
    pub seed: u64,
    pub ids: Vec<u8>,
    /// In time order, broadcasts included; every entry's `text` is what `--at` takes.
    pub timeline: Vec<TimedAction>,
    /// Timeline entries that are faults (every one but the broadcasts and the final heal).
    pub faults: usize,
    pub liars: Vec<u8>,
    /// The final heal, the `stop` broadcast, and the end of the run: by then every module
    /// runs and has decided `stop`.
    pub heal_s: f64,
    pub stop_s: f64,
    pub end_s: f64,
}

impl Nemesis {
    /// `--at` arguments that replay the timeline (`--at T:ACTION`, two words each).
    pub fn at_args(&self) -> Vec<String> {
        self.timeline
            .iter()
            .flat_map(|a| ["--at".to_string(), a.text.clone()])
            .collect()
    }

    /// The timeline as a scenario's `[[at]]` tables.
    pub fn toml(&self) -> String {
        self.timeline
            .iter()
            .map(|a| format!("[[at]]\nt = {}\naction = \"{}\"\n", a.t, a.action))
            .collect::<Vec<_>>()
            .join("\n")
    }
}

/// Which of `rounds` rounds get a fault, `k` of them (at least one).
fn rounds_with(rng: &mut Rng, rounds: usize, k: usize) -> Vec<usize> {
    let all: Vec<usize> = (0..rounds).collect();
    rng.pick(&all, k.clamp(1, rounds))
}

/// The seed's nemesis (Jepsen's: named faults on a minority, then a final heal) against the
/// modules `ids` of one CAN segment. Rounds of [`NEMESIS_ROUND_S`]: each picks a minority and
/// throws kills with restarts, pauses with resumes, restarts, drops, corruptions and lies at
/// it (one fault at a time per module, a restarted module left alone while it rejoins);
/// some rounds also cut part of the minority off the bus, kill the world for a while, or kill
/// the wire once the modules are whole again; every round ends with a `heal`. So at any time
/// at most a minority is faulty and a majority walks on, except while the wire is down, when
/// the whole swarm must hold still. Every module fault names its node, so the simulation and
/// a live run touch the same modules.
pub fn nemesis(seed: u64, ids: &[u8], size: NemesisSize) -> Nemesis {
    let mut rng = Rng::new(seed ^ 0x4E3E_5155);
    let mut ids = ids.to_vec();
    ids.sort_unstable();
    let n = ids.len();
    let minority = n.saturating_sub(1) / 2;
    let rounds = ((size.span_s / NEMESIS_ROUND_S).floor() as usize).max(1);
    let len = (size.span_s / rounds as f64).max(NEMESIS_ROUND_S);
    let mut timeline = vec![at(3.0, Action::Broadcast(WALK))];
    let mut liars = Vec::new();
    let wire_rounds = rounds_with(&mut rng, rounds, rounds / 4);
    let world_rounds = rounds_with(&mut rng, rounds, rounds / 4);
    let cut_rounds = rounds_with(&mut rng, rounds, rounds * 2 / 5);
    let mut faults = 0;
    for r in 0..rounds {
        let r0 = NEMESIS_START_S + r as f64 * len;
        // Spread the faults evenly over the rounds.
        let quota = size.faults * (r + 1) / rounds - size.faults * r / rounds;
        let mut left = quota;
        let heal_at = round_ms(r0 + len - 0.5);
        let mut round = Vec::new();
        // The heal that ends the round, then the optional parts, while the quota lasts.
        if left > 0 {
            round.push(at(heal_at, Action::Heal));
            left -= 1;
        }
        let members = if minority == 0 {
            Vec::new()
        } else {
            let k = minority.min(3) + rng.below((minority.saturating_sub(3) + 1) as u64) as usize;
            rng.pick(&ids, k.min(minority))
        };
        if wire_rounds.contains(&r) && left >= 2 {
            // Once the round's restarted modules have rejoined, and back before the heal.
            let t = round_ms(r0 + len - 4.0);
            let d = round_ms(0.3 + rng.unit() * 2.2);
            round.push(at(t, Action::Kill(Target::Wire(0))));
            round.push(at(round_ms(t + d), Action::Restart(Target::Wire(0))));
            left -= 2;
        }
        if world_rounds.contains(&r) && left >= 2 {
            let t = round_ms(r0 + 0.3 + rng.unit() * (len - 4.0));
            let d = round_ms(0.3 + rng.unit() * 2.2);
            round.push(at(t, Action::Kill(Target::World)));
            round.push(at(round_ms(t + d), Action::Restart(Target::World)));
            left -= 2;
        }
        // The side of the round's cut: its modules are faulty already, so they only get
        // send faults and pauses on top (a module restarted while cut off could not rejoin
        // until the heal).
        let mut side = Vec::new();
        if cut_rounds.contains(&r) && left >= 1 && !members.is_empty() {
            let k = 1 + rng.below(members.len() as u64) as usize;
            side = rng.pick(&members, k);
            let t = round_ms(r0 + 0.3 + rng.unit() * 3.0);
            round.push(at(
                t,
                Action::Cut {
                    segment: 0,
                    a: side.clone(),
                    b: Vec::new(),
                },
            ));
            left -= 1;
        }
        // Module faults: each member is free again at `free[i]`; a fault that ends by itself
        // ends by `window_end`, so the restarted have rejoined before the wire may die.
        let window_end = r0 + len - 7.5;
        let mut free: Vec<f64> = members
            .iter()
            .map(|_| r0 + 0.3 + rng.unit() * 0.5)
            .collect();
        const KINDS: [Kind; 6] = [
            Kind::KillRestart,
            Kind::PauseResume,
            Kind::Restart,
            Kind::Drop,
            Kind::Corrupt,
            Kind::Lie,
        ];
        while left > 0 && !members.is_empty() {
            let mut kind = KINDS[rng.below(KINDS.len() as u64) as usize];
            if kind.entries() > left {
                kind = KINDS[3 + rng.below(3) as usize];
            }
            // The member free soonest (ties: the lowest id, for a stable draw).
            let i = (0..members.len())
                .min_by(|a, b| free[*a].total_cmp(&free[*b]))
                .unwrap_or(0);
            let t = round_ms(free[i] + rng.unit() * 0.8);
            let d = round_ms(0.3 + rng.unit() * 2.2);
            let ends = match kind {
                Kind::KillRestart | Kind::PauseResume => t + d,
                _ => t,
            };
            let takes_time = matches!(kind, Kind::KillRestart | Kind::PauseResume | Kind::Restart);
            let m = members[i];
            let restarts = matches!(kind, Kind::KillRestart | Kind::Restart);
            if takes_time && ends > window_end || restarts && side.contains(&m) {
                // No room left for a process fault, or a module cut off: a send fault.
                kind = KINDS[3 + rng.below(3) as usize];
            }
            if kind == Kind::Lie {
                liars.push(m);
            }
            let rate = Rate((100_000 + rng.below(500_000)) as u32);
            round.extend(kind.episode(m, t, d, rate));
            left -= kind.entries();
            // A restarted module gets its boot window and the rejoin window in peace; a
            // resumed one a heartbeat period to be heard again; a send fault takes no time.
            free[i] = match kind {
                Kind::KillRestart => t + d + 3.5,
                Kind::Restart => t + 3.5,
                Kind::PauseResume => t + d + 1.0,
                _ => t + 0.2,
            };
        }
        faults += quota - left;
        timeline.extend(round);
    }
    let heal_s = round_ms(NEMESIS_START_S + rounds as f64 * len);
    let stop_s = heal_s + 1.0;
    timeline.push(at(heal_s, Action::Heal));
    timeline.push(at(stop_s, Action::Broadcast(STOP)));
    // A stable sort: entries of one instant keep the order they were drawn in.
    timeline.sort_by(|a, b| a.t.total_cmp(&b.t));
    liars.sort_unstable();
    liars.dedup();
    Nemesis {
        seed,
        ids,
        timeline,
        faults,
        liars,
        heal_s,
        stop_s,
        // The boards repeat the stop for 6 s; a margin after.
        end_s: stop_s + timing::BOARD_REPEAT_US as f64 / 1e6 + 3.0,
    }
}

/// What a nemesis run left to judge, from the simulation or from a live run's logs.
#[derive(Clone, Debug, Default)]
pub struct Record {
    /// Every gait step every module played (stop and limp are steps too).
    pub steps: Vec<StepRecord>,
    /// Every decision taken: (when, node, command).
    pub decided: Vec<(SimTime, NodeId, u8)>,
    /// Restarts and kills of modules: (when, node).
    pub restarts: Vec<(SimTime, NodeId)>,
    pub kills: Vec<(SimTime, NodeId)>,
    /// At the end, each running module's decision (a module missing here was not running).
    pub at_end: BTreeMap<NodeId, Option<u8>>,
    pub end: SimTime,
}

/// One restart of a module, and when its new process decided and stepped again.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Rejoin {
    pub node: NodeId,
    pub restarted: SimTime,
    pub decided: Option<SimTime>,
    pub stepped: Option<SimTime>,
    /// When this life ended: the module's next kill or restart, or the end of the run.
    pub until: SimTime,
}

impl Rejoin {
    /// Sim seconds from the restart to the new process's first step (the walk resumed).
    pub fn to_step_s(&self) -> Option<f64> {
        self.stepped.map(|s| s.since(self.restarted) as f64 / 1e6)
    }
}

/// One round of a nemesis (its faults up to and including the heal that ends it) and how the
/// swarm came out of it.
#[derive(Clone, Debug, PartialEq)]
pub struct Round {
    pub heal: SimTime,
    /// Timeline entries of the round, its heal included.
    pub faults: usize,
    /// Sim seconds from the heal until every module had played a walk step again.
    pub walking_again_s: Option<f64>,
    /// Sim seconds from the round's last module restart until every module the round did not
    /// pause or cut off had played a walk step after it (`None`: no restart in the round, or
    /// the walk did not resume by the heal's check).
    pub last_restart_to_walking_s: Option<f64>,
    /// The swarm walked again within [`LIVENESS_US`] of the heal (the last round: it stopped
    /// at the end, see [`judge`]).
    pub recovered: bool,
}

/// What one nemesis found.
#[derive(Clone, Debug, Default)]
pub struct NemesisOutcome {
    pub seed: u64,
    pub faults: usize,
    /// Faults of the rounds the swarm recovered from.
    pub faults_recovered: usize,
    pub steps_checked: usize,
    pub rejoins: Vec<Rejoin>,
    pub rounds: Vec<Round>,
    pub violations: Vec<String>,
    /// Sim seconds from the `stop` broadcast until the last module decided it.
    pub stop_decided_s: Option<f64>,
}

/// When every module of `nodes` has played a walk step after `since` (by `until`).
fn all_walking(
    record: &Record,
    nodes: &[NodeId],
    since: SimTime,
    until: SimTime,
) -> Option<SimTime> {
    nodes
        .iter()
        .map(|n| {
            record
                .steps
                .iter()
                .filter(|r| r.node == *n && r.command == WALK && r.at > since && r.at <= until)
                .map(|r| r.at)
                .min()
        })
        .collect::<Option<Vec<_>>>()
        .map(|v| v.into_iter().max().unwrap_or(since))
}

/// When, after `heal` and before `window` ends, the next round's plan stops `node` from
/// stepping: a kill, pause or restart of it, a cut with it on the cut-off side, or the wire
/// killed (the whole swarm holds still). `None`: nothing does.
fn next_round_stops(
    nemesis: &Nemesis,
    node: NodeId,
    heal: SimTime,
    window: SimTime,
) -> Option<SimTime> {
    nemesis
        .timeline
        .iter()
        .filter(|e| {
            let t = SimTime::from_secs_f64(e.t);
            t > heal && t <= window
        })
        .find(|e| match &e.action {
            Action::Kill(Target::Node(n))
            | Action::Pause(Target::Node(n))
            | Action::Restart(Target::Node(n)) => n.node == node,
            Action::Cut { a, .. } => a.contains(&node),
            Action::Kill(Target::Wire(_)) => true,
            _ => false,
        })
        .map(|e| SimTime::from_secs_f64(e.t))
}

/// When every module has played a walk step after `heal` (by `window`), a module the next
/// round's plan stops first ([`next_round_stops`]) excused: the next round starts 0.8 s after
/// a heal, so a module that was still rejoining (a wire restarted just before the heal boots
/// for a while on real processes) may be killed before it could step; the next heal judges it.
fn walking_again(
    nemesis: &Nemesis,
    record: &Record,
    heal: SimTime,
    window: SimTime,
) -> Option<SimTime> {
    let mut last = heal;
    for &n in &nemesis.ids {
        let cutoff = next_round_stops(nemesis, n, heal, window);
        let first = record
            .steps
            .iter()
            .filter(|r| {
                r.node == n && r.command == WALK && r.at > heal && r.at <= cutoff.unwrap_or(window)
            })
            .map(|r| r.at)
            .min();
        match (first, cutoff) {
            (Some(t), _) => last = last.max(t),
            (None, Some(_)) => {}
            (None, None) => return None,
        }
    }
    Some(last)
}

/// The plan's rounds, judged on the record: after each heal the swarm walks again within
/// [`LIVENESS_US`] (the last round's heal is followed by the stop within that: the end check
/// rules on it).
fn rounds(nemesis: &Nemesis, record: &Record) -> Vec<Round> {
    let mut out = Vec::new();
    let mut from = SimTime::ZERO;
    let mut entries: Vec<&TimedAction> = Vec::new();
    let stop = SimTime::from_secs_f64(nemesis.stop_s);
    for a in nemesis
        .timeline
        .iter()
        .filter(|a| a.t >= NEMESIS_START_S && a.t < nemesis.heal_s)
    {
        entries.push(a);
        if a.action != Action::Heal {
            continue;
        }
        let heal = SimTime::from_secs_f64(a.t);
        let window = heal.plus_us(LIVENESS_US).min(stop);
        let again = walking_again(nemesis, record, heal, window);
        let last_restart = record
            .restarts
            .iter()
            .filter(|(t, _)| *t > from && *t <= heal)
            .map(|(t, _)| *t)
            .max();
        let mut held: Vec<NodeId> = Vec::new();
        for e in &entries {
            match &e.action {
                Action::Pause(Target::Node(n)) => held.push(n.node),
                Action::Cut { a, .. } => held.extend(a),
                _ => {}
            }
        }
        let walking: Vec<NodeId> = nemesis
            .ids
            .iter()
            .copied()
            .filter(|n| !held.contains(n))
            .collect();
        out.push(Round {
            heal,
            faults: entries.len(),
            walking_again_s: again.map(|t| t.since(heal) as f64 / 1e6),
            last_restart_to_walking_s: last_restart.and_then(|r| {
                all_walking(record, &walking, r, window).map(|t| t.since(r) as f64 / 1e6)
            }),
            recovered: again.is_some(),
        });
        from = heal;
        entries.clear();
    }
    out
}

/// Two modules stepping different gaits at one step: plays of one step number with different
/// commands within `window_us` of each other (a step number used again later, by a
/// coordinator that counted on alone, is another step).
pub fn gait_conflicts(steps: &[StepRecord], window_us: u64) -> Vec<String> {
    let mut s = steps.to_vec();
    s.sort_by_key(|r| (r.step, r.at));
    let mut out = Vec::new();
    for (i, a) in s.iter().enumerate() {
        let same = s[i + 1..]
            .iter()
            .take_while(|b| b.step == a.step && b.at.since(a.at) <= window_us);
        if let Some(b) = same.into_iter().find(|b| b.command != a.command) {
            out.push(format!(
                "safety: step {} played as {} by {:#04x} at {:.3} s and as {} by {:#04x} at {:.3} s",
                a.step,
                ir_command::describe(a.command),
                a.node,
                a.at.as_secs_f64(),
                ir_command::describe(b.command),
                b.node,
                b.at.as_secs_f64()
            ));
        }
    }
    out
}

/// Pairs every restart with its new life: when that life ended (the module's next kill or
/// restart) and its first decision and step.
pub fn rejoins(record: &Record) -> Vec<Rejoin> {
    let mut out = Vec::new();
    for &(t, n) in &record.restarts {
        let until = record
            .restarts
            .iter()
            .chain(&record.kills)
            .filter(|(u, m)| *m == n && *u > t)
            .map(|(u, _)| *u)
            .min()
            .unwrap_or(record.end);
        let within = |at: SimTime| at >= t && at < until;
        out.push(Rejoin {
            node: n,
            restarted: t,
            decided: record
                .decided
                .iter()
                .filter(|(at, m, _)| *m == n && within(*at))
                .map(|(at, _, _)| *at)
                .min(),
            stepped: record
                .steps
                .iter()
                .filter(|r| r.node == n && within(r.at))
                .map(|r| r.at)
                .min(),
            until,
        });
    }
    out.sort_by_key(|r| (r.restarted, r.node));
    out
}

/// Judges a nemesis run: one gait per step, only commands that were broadcast decided, every
/// restart rejoined (decided again within [`REJOIN_US`], when its new life lasted that long),
/// and at the end every module running and decided `stop`.
pub fn judge(nemesis: &Nemesis, record: &Record) -> NemesisOutcome {
    let mut out = NemesisOutcome {
        seed: nemesis.seed,
        faults: nemesis.faults,
        steps_checked: record.steps.len(),
        ..NemesisOutcome::default()
    };
    out.violations
        .extend(gait_conflicts(&record.steps, NEMESIS_SAME_STEP_US));
    // The liars' command never wins: nobody decides anything but the walk and the stop.
    for (t, node, command) in &record.decided {
        if *command != WALK && *command != STOP {
            out.violations.push(format!(
                "safety: {node:#04x} decided {} at {:.3} s (never broadcast)",
                ir_command::describe(*command),
                t.as_secs_f64()
            ));
        }
    }
    out.rounds = rounds(nemesis, record);
    let last = out.rounds.len().saturating_sub(1);
    for (i, r) in out.rounds.iter().enumerate() {
        if !r.recovered && i != last {
            out.violations.push(format!(
                "liveness: {:.1} s after the heal at {:.3} s not every module walks again",
                LIVENESS_US as f64 / 1e6,
                r.heal.as_secs_f64()
            ));
        }
    }
    out.rejoins = rejoins(record);
    for r in &out.rejoins {
        let lived = r.until.since(r.restarted);
        let late = r.decided.is_none_or(|d| d.since(r.restarted) > REJOIN_US);
        if lived >= REJOIN_US && late {
            out.violations.push(format!(
                "rejoin: {:#04x} restarted at {:.3} s lived {:.1} s and {}",
                r.node,
                r.restarted.as_secs_f64(),
                lived as f64 / 1e6,
                match r.decided {
                    Some(d) => format!(
                        "decided only {:.1} s later",
                        d.since(r.restarted) as f64 / 1e6
                    ),
                    None => "never decided".into(),
                }
            ));
        }
    }
    for &id in &nemesis.ids {
        match record.at_end.get(&id) {
            None => out
                .violations
                .push(format!("end: {id:#04x} is not running")),
            Some(d) if *d != Some(STOP) => out.violations.push(format!(
                "end: {id:#04x} holds {} instead of stop",
                d.map_or("no decision".into(), ir_command::describe)
            )),
            Some(_) => {}
        }
    }
    let stop = SimTime::from_secs_f64(nemesis.stop_s);
    let last_stop = nemesis
        .ids
        .iter()
        .map(|id| {
            record
                .decided
                .iter()
                .filter(|(t, n, c)| n == id && *c == STOP && *t >= stop)
                .map(|(t, _, _)| *t)
                .min()
        })
        .collect::<Option<Vec<_>>>()
        .and_then(|v| v.into_iter().max());
    out.stop_decided_s = last_stop.map(|t| t.since(stop) as f64 / 1e6);
    // The last round is recovered when the run ends whole: every module stopped.
    let ended_whole = !out.violations.iter().any(|v| v.starts_with("end:"));
    if let Some(r) = out.rounds.last_mut() {
        r.recovered |= ended_whole;
    }
    out.faults_recovered = out
        .rounds
        .iter()
        .filter(|r| r.recovered)
        .map(|r| r.faults)
        .sum();
    out
}

/// The quadruped the nemesis runs on (the issue's: 16 modules walking).
pub fn nemesis_scenario() -> Scenario {
    Scenario::resolve("quadruped16").expect("the built-in quadruped16 scenario")
}

/// Plays the seed's nemesis on the quadruped on virtual time and judges it.
pub fn run_nemesis(seed: u64, size: NemesisSize) -> (Nemesis, NemesisOutcome) {
    let scenario = nemesis_scenario();
    let plan = nemesis(seed, &node_ids(&scenario), size);
    let mut sim = Sim::new(&SimConfig::new(scenario, seed));
    sim.record_steps = true;
    sim.schedule_timeline(&plan.timeline);
    let end = SimTime::from_secs_f64(plan.end_s);
    sim.run_until(end);
    let mut record = Record {
        steps: sim.steps.clone(),
        decided: sim.decided.clone(),
        at_end: sim.decisions(),
        end,
        ..Record::default()
    };
    for (t, _, effects) in &sim.applied {
        for e in effects {
            match e {
                Effect::Restart(ProcessName::Module(n)) => record.restarts.push((*t, n.node)),
                Effect::Signal {
                    process: ProcessName::Module(n),
                    signal: Signal::Kill,
                } => record.kills.push((*t, n.node)),
                _ => {}
            }
        }
    }
    let outcome = judge(&plan, &record);
    (plan, outcome)
}

/// A nemesis as text, for a failure message.
pub fn describe_nemesis(n: &Nemesis) -> String {
    let mut t = format!(
        "nemesis seed {}: {} faults on {:02x?}, liars {:02x?}; heal {:.1} s, stop {:.1} s, end {:.1} s\n",
        n.seed, n.faults, n.ids, n.liars, n.heal_s, n.stop_s, n.end_s
    );
    for a in &n.timeline {
        t.push_str(&format!("  --at {}\n", a.text));
    }
    t
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The seed the end-to-end nemesis (`tests/tests/nemesis.rs`) plays by default.
    const LIVE_SEED: u64 = 1;

    fn replay_hint(seed: u64) -> String {
        format!("replay: CKBOT_NEMESIS_SEED={seed} cargo test -p sim nemesis_replay -- --nocapture")
    }

    #[test]
    fn a_nemesis_has_the_issue_s_size_on_a_minority_and_its_text_reads_back() {
        for seed in 0..50 {
            let ids: Vec<u8> = node_ids(&nemesis_scenario());
            let n = nemesis(seed, &ids, NemesisSize::default());
            assert_eq!(n.faults, 100, "seed {seed}");
            let in_window: Vec<&TimedAction> = n
                .timeline
                .iter()
                .filter(|a| a.t >= NEMESIS_START_S && a.t < n.heal_s)
                .collect();
            assert_eq!(
                in_window.len(),
                100,
                "seed {seed}: {}",
                describe_nemesis(&n)
            );
            assert!(
                n.timeline.windows(2).all(|w| w[0].t <= w[1].t),
                "in time order"
            );
            for a in &n.timeline {
                let back =
                    scenarios::parse_at(&a.text).unwrap_or_else(|e| panic!("{}: {e}", a.text));
                assert_eq!(back.action, a.action, "{}", a.text);
                assert!((back.t - a.t).abs() < 1e-9, "{}", a.text);
            }
            // Every kind of fault the issue names, in every seed.
            for kind in [
                "kill", "restart", "pause", "resume", "drop", "corrupt", "lie", "cut", "heal",
            ] {
                assert!(
                    in_window.iter().any(|a| a.action.name() == kind),
                    "seed {seed} has no {kind}"
                );
            }
            for t in [Target::Wire(0), Target::World] {
                assert!(
                    in_window
                        .iter()
                        .any(|a| a.action == Action::Kill(t.clone()))
                );
                assert!(
                    in_window
                        .iter()
                        .any(|a| a.action == Action::Restart(t.clone()))
                );
            }
            // Between two heals, the modules touched are a minority (7 of 16).
            let mut touched = std::collections::BTreeSet::new();
            for a in &in_window {
                match &a.action {
                    Action::Heal => touched.clear(),
                    Action::Cut { segment, a, .. } => {
                        touched.extend(a.iter().map(|n| bus::ModuleAddr::new(*segment, *n)))
                    }
                    other => {
                        if let Some(Target::Node(m)) = other.target() {
                            touched.insert(*m);
                        }
                    }
                }
                assert!(touched.len() <= 7, "seed {seed} at {}: {touched:02x?}", a.t);
            }
            // Every kill of a module or a process has its restart before the final heal.
            let kills = in_window
                .iter()
                .filter(|a| matches!(a.action, Action::Kill(_)))
                .count();
            let paired = in_window
                .iter()
                .filter(|a| matches!(a.action, Action::Kill(_)))
                .filter(|k| {
                    in_window.iter().any(|r| {
                        r.t > k.t
                            && Some(r.action.target()) == Some(k.action.target())
                            && matches!(r.action, Action::Restart(_))
                    })
                })
                .count();
            assert_eq!(kills, paired, "seed {seed}");
        }
        // Another seed, another nemesis; the same seed, the same one.
        let ids = node_ids(&nemesis_scenario());
        let a = nemesis(1, &ids, NemesisSize::default()).timeline;
        assert_eq!(a, nemesis(1, &ids, NemesisSize::default()).timeline);
        assert_ne!(a, nemesis(2, &ids, NemesisSize::default()).timeline);
    }

    /// A round's liveness excuses a module only when the next round's plan stops it before
    /// it stepped (seed 1's heal at 69.5 s: 0x23 is killed at 70.582 s, 1.1 s later; a live CI
    /// run failed there while the restarted wire was still booting). Any other module that
    /// does not step within the window still fails the round.
    #[test]
    fn a_module_the_next_round_kills_before_it_steps_is_excused_and_no_other() {
        let plan = nemesis(
            LIVE_SEED,
            &node_ids(&nemesis_scenario()),
            NemesisSize::default(),
        );
        let heal = SimTime::from_secs_f64(69.5);
        let window = heal.plus_us(LIVENESS_US);
        assert!(
            plan.timeline
                .iter()
                .any(|a| a.t == 69.5 && a.action == Action::Heal)
        );
        let killed = SimTime::from_secs_f64(70.582);
        assert_eq!(next_round_stops(&plan, 0x23, heal, window), Some(killed));
        let free = plan
            .ids
            .iter()
            .copied()
            .find(|n| next_round_stops(&plan, *n, heal, window).is_none())
            .expect("a module the next round leaves alone");
        let step = |node, at: SimTime| StepRecord {
            at,
            node,
            command: WALK,
            step: 0,
        };
        // Everyone steps 0.1 s after the heal, except 0x23 (killed first) ...
        let mut record = Record::default();
        for &n in plan.ids.iter().filter(|n| **n != 0x23) {
            record.steps.push(step(n, heal.plus_us(100_000)));
        }
        // ... whose only step after the heal came after its kill: not counted, but excused.
        record.steps.push(step(0x23, killed.plus_us(100_000)));
        assert_eq!(
            walking_again(&plan, &record, heal, window),
            Some(heal.plus_us(100_000))
        );
        // A module nothing stopped that does not step: the round is not recovered.
        record.steps.retain(|r| r.node != free);
        assert_eq!(walking_again(&plan, &record, heal, window), None);
        // Nor is a step after the window enough.
        record.steps.push(step(free, window.plus_us(1)));
        assert_eq!(walking_again(&plan, &record, heal, window), None);
    }

    #[test]
    fn the_live_nemesis_passes_on_the_simulation() {
        let (plan, o) = run_nemesis(LIVE_SEED, NemesisSize::default());
        assert!(
            o.violations.is_empty(),
            "{:#?}\n{}\n{}",
            o.violations,
            describe_nemesis(&plan),
            replay_hint(LIVE_SEED)
        );
        assert!(o.rejoins.len() >= 5, "{:?}", o.rejoins);
        assert!(o.steps_checked > 1000, "{}", o.steps_checked);
    }

    /// How many seeded nemeses the normal suite plays (`CKBOT_NEMESIS_RUNS` overrides).
    const NEMESIS_RUNS: u64 = 40;

    #[test]
    fn seeded_nemeses_keep_one_gait_per_step_rejoin_every_restart_and_all_stop() {
        let runs = std::env::var("CKBOT_NEMESIS_RUNS")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(NEMESIS_RUNS);
        let mut failed = Vec::new();
        let (mut faults, mut recovered, mut steps) = (0, 0, 0);
        let (mut resumed, mut swarm, mut stop) = (Vec::new(), Vec::new(), Vec::new());
        for seed in 0..runs {
            let (plan, o) = run_nemesis(seed, NemesisSize::default());
            if !o.violations.is_empty() {
                failed.push(format!(
                    "seed {seed}: {:#?}\n{}",
                    o.violations,
                    replay_hint(seed)
                ));
                if failed.len() == 1 {
                    failed.push(describe_nemesis(&plan));
                }
            }
            faults += o.faults;
            recovered += o.faults_recovered;
            steps += o.steps_checked;
            resumed.extend(o.rejoins.iter().filter_map(Rejoin::to_step_s));
            swarm.extend(o.rounds.iter().filter_map(|r| r.last_restart_to_walking_s));
            stop.extend(o.stop_decided_s);
        }
        assert!(failed.is_empty(), "{}", failed.join("\n"));
        let pct = |v: &mut Vec<f64>, p: f64| crate::percentile(v, p).unwrap_or(f64::NAN);
        println!(
            "nemesis: {runs} seeds, {faults} faults ({recovered} recovered), {steps} steps checked, 0 violations; restart -> that module stepping p50 {:.2} s p95 {:.2} s ({} restarts); a round's last restart -> every module walking p50 {:.2} s p95 {:.2} s ({} rounds); stop broadcast -> all stopped p50 {:.2} s p95 {:.2} s",
            pct(&mut resumed, 0.5),
            pct(&mut resumed, 0.95),
            resumed.len(),
            pct(&mut swarm, 0.5),
            pct(&mut swarm, 0.95),
            swarm.len(),
            pct(&mut stop, 0.5),
            pct(&mut stop, 0.95),
        );
    }

    #[test]
    fn nemesis_replay() {
        let Some(seed) = std::env::var("CKBOT_NEMESIS_SEED")
            .ok()
            .and_then(|s| s.parse().ok())
        else {
            return;
        };
        let (plan, o) = run_nemesis(seed, NemesisSize::default());
        println!("{}", describe_nemesis(&plan));
        println!("{o:#?}");
        assert!(
            o.violations.is_empty(),
            "{:#?}\n{}",
            o.violations,
            replay_hint(seed)
        );
    }
}
