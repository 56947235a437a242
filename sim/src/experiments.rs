//! The experiments of seed section 4.4.2, run on the simulation (the real state machines).
//!
//! * [`binomial`]: n modules whose receivers each read the command right with probability p
//!   (else miss it or misread it); the share of trials in which the swarm decides the command,
//!   against the binomial theory of eq. 4.2 and table 4.1.
//! * [`angle`]: the quadruped turned through 360 degrees: how many modules receive a byte
//!   correctly, miss it or misread it (figs 4.8-4.10).
//! * [`faulty`]: k broken receivers: the rate of correct decisions per vote mode.
//! * [`jammer`]: the quadruped with the hand-held jammer on: does the majority hold?
//! * [`latency`]: broadcast-to-action latency, step skew and CAN frames per decision.

use std::collections::BTreeMap;

use bus::catalog::ir_command::WALK;
use bus::rng::Rng;
use bus::{ModuleAddr, SimTime};
use module_actor::VoteMode;
use scenarios::Scenario;
use serde::Serialize;
use world::floor::Fate;

use crate::{Sim, SimConfig};

/// The broadcast goes out during the boot window; votes are counted when it closes (2 s).
const BROADCAST_AT_S: f64 = 0.5;
/// A trial that has not decided by now has failed (the boards repeat for 6 s).
const TRIAL_LIMIT_S: f64 = 7.0;

fn secs(s: f64) -> SimTime {
    SimTime::from_secs_f64(s)
}

/// C(n, k) p^k (1-p)^(n-k) summed over the k that `holds`.
fn binomial_sum(n: usize, p: f64, holds: impl Fn(usize) -> bool) -> f64 {
    let mut total = 0.0;
    let mut c = 1.0f64; // C(n, 0)
    for k in 0..=n {
        if holds(k) {
            total += c * p.powi(k as i32) * (1.0 - p).powi((n - k) as i32);
        }
        c = c * (n - k) as f64 / (k + 1) as f64;
    }
    total
}

/// Chance that the swarm decides the broadcast command (eq. 4.2 for majority, table 4.1 for
/// unanimous). Enthusiasm is approximated as "at least one module read it".
pub fn binomial_theory(n: usize, p: f64, mode: VoteMode) -> f64 {
    match mode {
        VoteMode::Majority => binomial_sum(n, p, |k| 2 * k > n),
        VoteMode::TwoThirds => binomial_sum(n, p, |k| 3 * k > 2 * n),
        VoteMode::Unanimous => p.powi(n as i32),
        VoteMode::Centralized => p,
        VoteMode::Enthusiasm => 1.0 - (1.0 - p).powi(n as i32),
    }
}

#[derive(Clone, Debug, Serialize)]
pub struct BinomialResult {
    pub n: usize,
    pub p: f64,
    pub mode: VoteMode,
    pub trials: usize,
    pub successes: usize,
    pub measured: f64,
    pub theory: f64,
    pub seed: u64,
}

/// Each trial: a fresh swarm of `n` modules (a chain under one board), each receiver's fate
/// drawn once (right with `p`, else a miss or a one-bit misread, half each); success when
/// every module decides the broadcast command.
pub fn binomial(
    n: usize,
    p: f64,
    mode: VoteMode,
    trials: usize,
    seed: u64,
    mut progress: impl FnMut(usize, usize),
) -> BinomialResult {
    let base = Scenario::chain(n);
    let mut rng = Rng::new(seed);
    let mut successes = 0;
    for trial in 0..trials {
        let trial_seed = rng.next_u64();
        let mut cfg = SimConfig::new(base.clone(), trial_seed);
        cfg.vote_mode = mode;
        let mut sim = Sim::new(&cfg);
        let mut fates = BTreeMap::new();
        for m in &base.modules {
            let fate = if rng.chance(p) {
                Fate::Correct
            } else if rng.chance(0.5) {
                Fate::Miss
            } else {
                Fate::Misread(WALK ^ (1 << rng.below(8)))
            };
            fates.insert(m.addr(), fate);
        }
        sim.world
            .floor_setup()
            .expect("scenario world")
            .set_fates(fates);
        sim.broadcast_at(secs(BROADCAST_AT_S), WALK);
        sim.run_while(secs(TRIAL_LIMIT_S), |s| !s.all_decided(WALK));
        if sim.all_decided(WALK) {
            successes += 1;
        }
        progress(trial + 1, trials);
    }
    BinomialResult {
        n,
        p,
        mode,
        trials,
        successes,
        measured: successes as f64 / trials.max(1) as f64,
        theory: binomial_theory(n, p, mode),
        seed,
    }
}

#[derive(Clone, Debug, Serialize)]
pub struct AngleRow {
    pub heading_deg: f64,
    /// Expected number of modules that read one broadcast message correctly: each module's
    /// share of correct receptions over the sweep window, summed over modules.
    pub correct: f64,
    /// Expected number of modules that misread one message.
    pub misread: f64,
    /// The rest: shadowed, out of view, or the message lost.
    pub missed: f64,
}

/// The quadruped at headings 0, step, 2 step, ... < 360 degrees; per heading one broadcast of
/// `byte` and a full port scan.
pub fn angle(byte: u8, step_deg: f64, seed: u64) -> Vec<AngleRow> {
    let base = Scenario::resolve("quadruped16").expect("built-in scenario");
    let mut rows = Vec::new();
    let mut heading = 0.0;
    let mut rng = Rng::new(seed);
    while heading < 360.0 - 1e-9 {
        let mut sim = Sim::new(&SimConfig::new(base.clone(), rng.next_u64()));
        sim.world
            .floor_setup()
            .expect("scenario world")
            .set_heading(heading);
        sim.broadcast_at(secs(2.2), byte);
        sim.run_until(secs(2.2 + 1.6));
        // Receptions as the world delivered them to each module's ports (figs 4.8-4.10
        // count messages on the receivers, before any vote).
        let floor = sim.world.floor().expect("scenario world");
        let bursts = floor.bursts.max(1) as f64 * 2.0; // two boards per burst
        let (mut correct, mut misread) = (0.0, 0.0);
        for id in sim.modules.keys() {
            if let Some(c) = floor.reception.get(&ModuleAddr::from(*id)) {
                correct += c.correct as f64 / bursts;
                misread += c.misread as f64 / bursts;
            }
        }
        let missed = sim.modules.len() as f64 - correct - misread;
        rows.push(AngleRow {
            heading_deg: heading,
            correct,
            misread,
            missed,
        });
        heading += step_deg;
    }
    rows
}

#[derive(Clone, Debug, Serialize)]
pub struct FaultyRow {
    pub n: usize,
    pub broken: usize,
    pub mode: VoteMode,
    pub trials: usize,
    /// Share of trials in which every module decided the broadcast command.
    pub correct_rate: f64,
    /// Share of trials in which some module decided something else.
    pub wrong_rate: f64,
    /// Trials in which every working receiver got the command.
    pub received_trials: usize,
    /// Share of those in which every module decided it.
    pub correct_when_received: Option<f64>,
}

/// k = 0..=n broken receivers (chosen at random per trial) in a chain of n under two boards.
pub fn faulty(
    n: usize,
    modes: &[VoteMode],
    trials: usize,
    seed: u64,
    mut progress: impl FnMut(usize, usize),
) -> Vec<FaultyRow> {
    let base = Scenario::chain(n);
    let ids: Vec<ModuleAddr> = base.module_ids();
    let mut rng = Rng::new(seed);
    let mut rows = Vec::new();
    let total = modes.len() * (n + 1);
    for (mi, mode) in modes.iter().enumerate() {
        for k in 0..=n {
            let (mut ok, mut wrong, mut received, mut ok_received) = (0, 0, 0, 0);
            for _ in 0..trials {
                let mut cfg = SimConfig::new(base.clone(), rng.next_u64());
                cfg.vote_mode = *mode;
                let mut sim = Sim::new(&cfg);
                let broken = rng.pick(&ids, k);
                for b in broken.iter().copied() {
                    sim.world
                        .floor_setup()
                        .expect("scenario world")
                        .set_broken(b, true);
                }
                sim.broadcast_at(secs(BROADCAST_AT_S), WALK);
                // The whole window, so "did every working receiver get it" is known at the end.
                sim.run_until(secs(TRIAL_LIMIT_S));
                // Did every working receiver get the command? (The condition of the claim
                // "with k < n/2, majority decides right whenever the others receive".)
                let others_received = sim
                    .modules
                    .values()
                    .filter(|s| !broken.contains(&ModuleAddr::from(s.module.node())))
                    .all(|s| s.module.vote() == Some(WALK));
                if others_received {
                    received += 1;
                    if sim.all_decided(WALK) {
                        ok_received += 1;
                    }
                }
                if sim.all_decided(WALK) {
                    ok += 1;
                } else if sim
                    .decisions()
                    .values()
                    .any(|d| d.is_some_and(|d| d != WALK))
                {
                    wrong += 1;
                }
            }
            rows.push(FaultyRow {
                n,
                broken: k,
                mode: *mode,
                trials,
                correct_rate: ok as f64 / trials.max(1) as f64,
                wrong_rate: wrong as f64 / trials.max(1) as f64,
                received_trials: received,
                correct_when_received: (received > 0).then(|| ok_received as f64 / received as f64),
            });
            progress(mi * (n + 1) + k + 1, total);
        }
    }
    rows
}

#[derive(Clone, Debug, Serialize)]
pub struct JammerResult {
    pub trials: usize,
    /// Trials in which every module decided the boards' command.
    pub majority_held: usize,
    /// Mean number of modules that shared the jammer's byte.
    pub mean_jammed_modules: f64,
    pub jammer_command: String,
}

/// The quadruped with the jammer sending `turn-left` while the boards send `walk`.
pub fn jammer(trials: usize, seed: u64) -> JammerResult {
    let base = Scenario::resolve("quadruped16").expect("built-in scenario");
    let jam = base
        .jammer
        .as_ref()
        .and_then(|j| bus::catalog::ir_command::from_name(&j.command))
        .unwrap_or(0x3C);
    let mut rng = Rng::new(seed);
    let (mut held, mut jammed) = (0, 0);
    for _ in 0..trials {
        let mut sim = Sim::new(&SimConfig::new(base.clone(), rng.next_u64()));
        sim.jam_at(secs(0.1), Some(jam));
        sim.broadcast_at(secs(0.5), WALK);
        sim.run_until(secs(TRIAL_LIMIT_S));
        if sim.all_decided(WALK) {
            held += 1;
        }
        jammed += sim.observed.values().filter(|v| v.contains(&jam)).count();
    }
    JammerResult {
        trials,
        majority_held: held,
        mean_jammed_modules: jammed as f64 / trials.max(1) as f64,
        jammer_command: bus::catalog::ir_command::describe(jam),
    }
}

#[derive(Clone, Debug, Serialize)]
pub struct LatencyResult {
    pub scenario: String,
    pub trials: usize,
    /// Broadcast to each module's first synchronised step, sim seconds.
    pub p50_s: f64,
    pub p95_s: f64,
    pub max_s: f64,
    /// Largest spread of one step's play times across modules, ms.
    pub max_step_skew_ms: f64,
    /// Observation frames + the first Go per decision, worst trial.
    pub max_frames_per_decision: u64,
    pub modules: usize,
}

/// Broadcasts after boot at a random moment and measures how soon every module acts.
pub fn latency(scenario: &str, trials: usize, seed: u64) -> LatencyResult {
    let base = Scenario::resolve(scenario).expect("scenario");
    let mut rng = Rng::new(seed);
    let mut lat = Vec::new();
    let (mut skew_max, mut frames_max) = (0.0f64, 0u64);
    for _ in 0..trials {
        let mut sim = Sim::new(&SimConfig::new(base.clone(), rng.next_u64()));
        let t0 = 2.5 + rng.unit() * 1.4;
        sim.run_until(secs(t0));
        let before = sim.traffic.clone();
        sim.broadcast_at(secs(t0), WALK);
        sim.run_while(secs(t0 + 6.0), |s| !s.all_acting(WALK));
        let firsts: Vec<(u16, SimTime)> = sim
            .modules
            .values()
            .filter_map(|s| s.module.history.last()?.first_step)
            .collect();
        for (_, at) in &firsts {
            lat.push(at.as_secs_f64() - t0);
        }
        let first_step = firsts.iter().map(|f| f.0).min().unwrap_or(0);
        let same: Vec<f64> = firsts
            .iter()
            .filter(|f| f.0 == first_step)
            .map(|f| f.1.as_secs_f64())
            .collect();
        if let (Some(lo), Some(hi)) = (
            same.iter().cloned().reduce(f64::min),
            same.iter().cloned().reduce(f64::max),
        ) {
            skew_max = skew_max.max((hi - lo) * 1000.0);
        }
        let frames =
            (sim.traffic.observations - before.observations) + (sim.traffic.go - before.go).min(1);
        frames_max = frames_max.max(frames);
    }
    lat.sort_by(f64::total_cmp);
    let q = |p: f64| crate::percentile(&lat, p).unwrap_or(f64::NAN);
    LatencyResult {
        scenario: scenario.into(),
        trials,
        p50_s: q(0.5),
        p95_s: q(0.95),
        max_s: lat.last().copied().unwrap_or(f64::NAN),
        max_step_skew_ms: skew_max,
        max_frames_per_decision: frames_max,
        modules: base.modules.len(),
    }
}

/// CAN frames one decision costs in a vote mode (broadcast to every module's first step).
#[derive(Clone, Debug, Serialize)]
pub struct FramesResult {
    pub scenario: String,
    pub mode: String,
    pub modules: usize,
    pub trials: usize,
    /// Per decision, mean over the trials: shared observations (round one) ...
    pub observations: f64,
    /// ... second-round vote vectors (two-thirds mode; repeats and answers included) ...
    pub vectors: f64,
    /// ... and the coordinator's first Go.
    pub go: f64,
    pub total: f64,
    pub max_total: u64,
    /// Trials in which every module acted within 6 s.
    pub decided: usize,
}

/// Broadcasts `walk` at a random moment after boot in `mode` and counts the frames of the
/// decision until every module plays its first step (observations, vote vectors, first Go).
pub fn decision_frames(scenario: &str, mode: VoteMode, trials: usize, seed: u64) -> FramesResult {
    let base = Scenario::resolve(scenario).expect("scenario");
    let mut rng = Rng::new(seed);
    let (mut obs, mut vec, mut go, mut max, mut decided) = (0u64, 0u64, 0u64, 0u64, 0usize);
    for _ in 0..trials {
        let mut config = SimConfig::new(base.clone(), rng.next_u64());
        config.vote_mode = mode;
        let mut sim = Sim::new(&config);
        let t0 = 2.5 + rng.unit() * 1.4;
        sim.run_until(secs(t0));
        let before = sim.traffic.clone();
        sim.broadcast_at(secs(t0), WALK);
        sim.run_while(secs(t0 + 6.0), |s| !s.all_acting(WALK));
        decided += sim.all_acting(WALK) as usize;
        let t = &sim.traffic;
        let (o, v, g) = (
            t.observations - before.observations,
            t.vectors - before.vectors,
            (t.go - before.go).min(1),
        );
        obs += o;
        vec += v;
        go += g;
        max = max.max(o + v + g);
    }
    let per = |x: u64| x as f64 / trials.max(1) as f64;
    FramesResult {
        scenario: scenario.into(),
        mode: format!("{mode:?}"),
        modules: base.modules.len(),
        trials,
        observations: per(obs),
        vectors: per(vec),
        go: per(go),
        total: per(obs + vec + go),
        max_total: max,
        decided,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use bus::catalog::ir_command::{LIMP, STOP};

    #[test]
    fn binomial_theory_matches_the_seed() {
        assert!((binomial_theory(3, 0.75, VoteMode::Majority) - 0.844).abs() < 0.001);
        assert!((binomial_theory(7, 0.75, VoteMode::Majority) - 0.929).abs() < 0.001);
        assert!((binomial_theory(16, 0.75, VoteMode::Majority) - 0.973).abs() < 0.001);
        assert!((binomial_theory(3, 0.75, VoteMode::Unanimous) - 0.422).abs() < 0.001);
    }

    #[test]
    fn simulated_swarms_follow_the_binomial_law() {
        // The full +-1% check over 10^4 trials is `ckbot experiment binomial` (README);
        // here a smaller seeded run within 3.5 standard errors.
        for (n, mode, trials) in [
            (3, VoteMode::Majority, 1500),
            (7, VoteMode::Majority, 600),
            (3, VoteMode::Unanimous, 1500),
        ] {
            let r = binomial(n, 0.75, mode, trials, 42, |_, _| {});
            let se = (r.theory * (1.0 - r.theory) / trials as f64).sqrt();
            assert!(
                (r.measured - r.theory).abs() < 3.5 * se + 1e-9,
                "n={n} {mode:?}: measured {} theory {}",
                r.measured,
                r.theory
            );
        }
    }

    #[test]
    fn the_angle_sweep_shows_the_seed_pattern() {
        let limp = angle(LIMP, 45.0, 1);
        assert_eq!(limp.len(), 8);
        assert!(
            limp.iter().all(|r| r.misread == 0.0),
            "0xFF is never misread"
        );
        assert!(
            limp[0].correct >= 11.0,
            "near parallel most receive: {:?}",
            limp[0]
        );
        assert!(
            limp[2].correct + limp[2].misread <= 3.0,
            "across, a couple: {:?}",
            limp[2]
        );
        let stop = angle(STOP, 45.0, 1);
        assert!(
            stop[0].misread > 1.0 && stop[1].misread > 1.0,
            "0xEE misread dead-on and glancing: {stop:?}"
        );
    }

    #[test]
    fn a_minority_of_broken_receivers_never_breaks_a_majority_decision() {
        let rows = faulty(
            7,
            &[VoteMode::Majority, VoteMode::Unanimous],
            4,
            3,
            |_, _| {},
        );
        for r in &rows {
            if r.mode == VoteMode::Majority && r.broken < 4 {
                assert_eq!(r.correct_when_received, Some(1.0), "{r:?}");
            }
            if r.mode == VoteMode::Unanimous && r.broken >= 1 {
                assert_eq!(
                    r.correct_rate, 0.0,
                    "one broken receiver paralyses unanimity: {r:?}"
                );
            }
            assert_eq!(r.wrong_rate, 0.0, "{r:?}");
        }
    }

    #[test]
    fn the_majority_holds_against_the_jammer() {
        let r = jammer(5, 7);
        assert_eq!(r.majority_held, 5, "{r:?}");
        assert!(
            r.mean_jammed_modules >= 1.0,
            "the jammer does reach some modules: {r:?}"
        );
    }

    #[test]
    fn two_thirds_costs_one_vote_vector_per_module_more_than_majority() {
        for scenario in ["caterpillar7", "quadruped16"] {
            let maj = decision_frames(scenario, VoteMode::Majority, 40, 7);
            let two = decision_frames(scenario, VoteMode::TwoThirds, 40, 7);
            println!(
                "frames per decision {scenario} (n = {}): majority {:.1} ({:.1} observations + {:.1} Go), two-thirds {:.1} ({:.1} observations + {:.1} vectors + {:.1} Go), max {} / {}",
                maj.modules,
                maj.total,
                maj.observations,
                maj.go,
                two.total,
                two.observations,
                two.vectors,
                two.go,
                maj.max_total,
                two.max_total
            );
            assert_eq!(maj.vectors, 0.0, "no second round in majority mode");
            assert!(two.decided == two.trials && maj.decided == maj.trials);
            // The second round: a vector from every module as it crosses the threshold, a
            // frame each (n <= 40); repeats only where one was lost.
            assert!(
                two.vectors >= two.modules as f64 - 1.0 && two.vectors <= 3.0 * two.modules as f64,
                "{two:?}"
            );
        }
    }

    #[test]
    fn latency_goals_hold_in_simulation() {
        let r = latency("quadruped16", 20, 5);
        assert!(r.p95_s <= 1.5, "{r:?}");
        assert!(r.max_step_skew_ms <= 16.7, "{r:?}");
        assert!(r.max_frames_per_decision <= r.modules as u64 + 2, "{r:?}");
    }
}
