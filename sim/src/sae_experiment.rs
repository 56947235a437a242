//! Self-reassembly measured (issue 14): whole kick-to-walking cycles of `sae3` on virtual time,
//! many seeded trials per row, summarised as the seed's chapter 5 reports its own: a success
//! rate (with its Wilson 95 % interval), the time from kick to walking, attempts per dock, and
//! why the others failed.
//!
//! * [`profile`]: the named [`SaeParams`] sets (`seed-early`, `seed-late`, `ours`), the one
//!   place they are defined. `seed-late` is `seed-early` with the five fixes of seed 5.4 on
//!   ([`FIXES`]), so the ablation's "all fixes" row is `seed-late` itself.
//! * [`profile_row`], [`ablation_rows`], [`chaos_rows`]: what a row runs (parameters, extra
//!   timeline actions, how long, what it must never do).
//! * [`run_rows`]: every trial of every row on a few threads, results ordered by (row, trial),
//!   so the output is a pure function of the rows and the seed.
//!
//! Seeds: trial `k` of **every** row runs with seed `S + k`. Rows thus share their random
//! draws where their parameters agree (common random numbers), which makes an ablation row's
//! difference to `seed-early` the fix's, not the dice's.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicUsize, Ordering};

use serde::Serialize;

use bus::sae::{ControllerKind, SaeParams};
use scenarios::Scenario;
use submodule_actor::sae::Phase;

use crate::sae::{Cause, Outcome, SaeReport};

/// The scenario every row starts from: assembled, walking, kicked at [`KICK_S`].
pub const SCENARIO: &str = "sae3";
/// The five-cluster quadruped's (`--clusters 5`): the same kick, our controller only.
pub const SCENARIO_5: &str = "sae5";
/// When `sae3` kicks.
pub const KICK_S: f64 = 10.0;
/// A trial ends (timeout) this long after the kick if it has not reassembled: twice the
/// seed's 6-7 minute cycle and a half, long enough that a slow success is not cut off.
pub const TRIAL_AFTER_KICK_S: f64 = 890.0;

/// The five-cluster quadruped's trial ends this long after the kick: twice the three-cluster
/// one (two more legs to find, one at a time).
pub const TRIAL_AFTER_KICK_5_S: f64 = 1790.0;

/// The seed's figures (5.4, 5.5), printed beside ours.
pub const SEED_EARLY_SUCCESSES: (usize, usize) = (7, 40);
pub const SEED_LATE_RATE: f64 = 0.70;
pub const SEED_CYCLE_MIN_S: f64 = 360.0;
pub const SEED_CYCLE_MAX_S: f64 = 420.0;

/// The profiles, in report order.
pub const PROFILES: [&str; 3] = ["seed-early", "seed-late", "ours"];

/// One sentence per profile (for the text report and the README).
pub fn describe(name: &str) -> Option<&'static str> {
    Some(match name {
        "seed-early" => {
            "the robot of the ~40 trials of seed 5.4, before its fixes: one calibration for \
             every camera, no reversing when a target is lost, ambient IR, flat unpainted faces, \
             the seed's controller"
        }
        "seed-late" => "the same robot and controller with the five fixes of seed 5.4 on",
        "ours" => "seed-late's hardware and noise, our controller (identical on every cluster)",
        _ => return None,
    })
}

/// The constants the seed leaves open that both seed profiles share, tuned once (see the
/// README's "Self-reassembly measured": fitted to the seed's figures, not predicted by them).
/// Tuned: `crawl_cycle_m` 0.04 -> 0.03 and `reverse_cycles` 3 -> 7 (the back-off after a
/// failed attempt or a lost target), which brought `seed-late` from about 65 % in a median of
/// about 4 minutes to about 70-78 % in 5-6; every other shared field is [`SaeParams::default`].
fn tuned() -> SaeParams {
    SaeParams {
        crawl_cycle_m: 0.03,
        reverse_cycles: 7,
        controller: ControllerKind::Seed,
        ..SaeParams::default()
    }
}

/// A fix of seed 5.4 and how it shows in the parameters: `on` turns it on in a parameter set
/// that lacks it, taking the fixed value from `late` (the `seed-late` set).
pub struct Fix {
    pub name: &'static str,
    pub on: fn(&mut SaeParams, &SaeParams),
}

/// The five fixes of seed 5.4 the parameters can express. (The sixth, rubber inserts against
/// shock, has no parameter: the world's kick breaks every bond whatever the faces absorb.)
pub const FIXES: [Fix; 5] = [
    Fix {
        name: "per-camera calibration",
        on: |p, l| p.per_camera_calibration = l.per_camera_calibration,
    },
    Fix {
        name: "reversing when lost",
        on: |p, l| p.reverse_when_lost = l.reverse_when_lost,
    },
    Fix {
        name: "IR filters",
        on: |p, l| p.false_blob_rate = l.false_blob_rate,
    },
    Fix {
        name: "notch-and-groove faces",
        on: |p, l| p.notch_and_groove = l.notch_and_groove,
    },
    Fix {
        name: "painted faces",
        on: |p, l| p.ir_scatter = l.ir_scatter,
    },
];

fn seed_late() -> SaeParams {
    SaeParams {
        per_camera_calibration: true,
        reverse_when_lost: true,
        notch_and_groove: true,
        ..tuned()
    }
}

fn seed_early() -> SaeParams {
    SaeParams {
        per_camera_calibration: false,
        reverse_when_lost: false,
        // Ambient IR through an unfiltered lens: a false blob in this share of frames.
        false_blob_rate: 0.30,
        notch_and_groove: false,
        // Unpainted faces: IR reaches a near undocked face this often per byte. Tuned (0.10:
        // ~33 %, 0.15: ~23 %, 0.20: ~12 % over 120 trials) to land on the seed's 7 of 40.
        ir_scatter: 0.18,
        ..tuned()
    }
}

/// The named parameter set, `None` for an unknown name.
pub fn profile(name: &str) -> Option<SaeParams> {
    match name {
        "seed-early" => Some(seed_early()),
        "seed-late" => Some(seed_late()),
        // The same hardware and noise; our software: the controller, and the camera's decoder
        // that wants two agreeing pattern periods (ours' LED calls are one bit apart).
        "ours" => Some(SaeParams {
            controller: ControllerKind::Ours,
            decode_periods: 2,
            ..seed_late()
        }),
        _ => None,
    }
}

/// What a row must never do (beyond never crashing).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
#[serde(rename_all = "kebab-case", tag = "kind")]
pub enum Check {
    /// Nothing beyond the judge's verdict.
    None,
    /// A cluster was killed at `at_s`: every trial must end `failed` with `cluster-dead`, and no
    /// controller may enter its stand-up after `at_s`.
    ClusterDead { at_s: f64 },
    /// A floor fault: no trial may end otherwise than reassembled (a true success, judged from
    /// the world) or with exactly this cause.
    FaultRecorded { cause: Cause },
}

/// One row: a parameter set, extra timeline actions, a trial length and a check.
#[derive(Clone, Debug, Serialize)]
pub struct RowSpec {
    pub name: String,
    /// The scenario it starts from ([`SCENARIO`] or [`SCENARIO_5`]).
    pub scenario: &'static str,
    /// `profile`, `ablation` or `chaos`.
    pub group: String,
    /// The profile the parameters start from.
    pub profile: String,
    pub params: SaeParams,
    /// `T:ACTION` texts added to the scenario's timeline (its kick at 10 s stays).
    pub actions: Vec<String>,
    /// The trial's end, sim seconds (unless it reassembled earlier).
    pub until_s: f64,
    pub trials: usize,
    pub check: Check,
}

/// A profile's plain row.
pub fn profile_row(name: &str, trials: usize) -> Option<RowSpec> {
    Some(RowSpec {
        name: name.into(),
        scenario: SCENARIO,
        group: "profile".into(),
        profile: name.into(),
        params: profile(name)?,
        actions: vec![],
        until_s: KICK_S + TRIAL_AFTER_KICK_S,
        trials,
        check: Check::None,
    })
}

/// From `seed-early`, one fix at a time, then all of them (which is `seed-late`).
pub fn ablation_rows(trials: usize) -> Vec<RowSpec> {
    let late = seed_late();
    let row = |name: String, params: SaeParams| RowSpec {
        name,
        scenario: SCENARIO,
        group: "ablation".into(),
        profile: "seed-early".into(),
        params,
        actions: vec![],
        until_s: KICK_S + TRIAL_AFTER_KICK_S,
        trials,
        check: Check::None,
    };
    let mut rows = vec![row("seed-early, no fix".into(), seed_early())];
    for f in &FIXES {
        let mut p = seed_early();
        (f.on)(&mut p, &late);
        rows.push(row(format!("+ {}", f.name), p));
    }
    let mut all = seed_early();
    for f in &FIXES {
        (f.on)(&mut all, &late);
    }
    debug_assert_eq!(all, late, "seed-late is seed-early with every fix");
    rows.push(row("+ all five (= seed-late)".into(), all));
    rows
}

/// When the chaos rows strike: 40 s after the kick the clusters are searching or approaching
/// (the fastest reassembly takes over a minute), 60 s after it the first dock is under way.
pub const CHAOS_KILL_S: f64 = KICK_S + 40.0;
pub const CHAOS_RESTART_S: f64 = KICK_S + 60.0;
/// The floor faults strike just after the kick, while the clusters still fly apart.
pub const CHAOS_FAULT_S: f64 = KICK_S + 1.0;
/// The second kick, and how long the trial then runs (issue: success within 1200 s).
pub const SECOND_KICK_S: f64 = KICK_S + 200.0;
pub const SECOND_KICK_UNTIL_S: f64 = KICK_S + 1200.0;

/// The chaos rows on profile `name`'s parameters.
pub fn chaos_rows(name: &str, trials: usize) -> Option<Vec<RowSpec>> {
    let params = profile(name)?;
    let until = KICK_S + TRIAL_AFTER_KICK_S;
    let row = |what: &str, action: String, until_s: f64, check: Check| RowSpec {
        name: format!("{name}: {what}"),
        scenario: SCENARIO,
        group: "chaos".into(),
        profile: name.into(),
        params: params.clone(),
        actions: vec![action],
        until_s,
        trials,
        check,
    };
    let t = |s: f64| format!("{s}");
    Some(vec![
        row(
            "cluster 2 killed",
            format!("{}:kill:cluster:2", t(CHAOS_KILL_S)),
            until,
            Check::ClusterDead { at_s: CHAOS_KILL_S },
        ),
        row(
            "torso controller restarted",
            format!("{}:restart:submodule:0", t(CHAOS_RESTART_S)),
            until,
            Check::None,
        ),
        row(
            "LED 1 dead",
            format!("{}:led-dead:1", t(CHAOS_FAULT_S)),
            until,
            Check::FaultRecorded {
                cause: Cause::LedDead,
            },
        ),
        row(
            "camera 2 blind",
            format!("{}:camera-blind:2", t(CHAOS_FAULT_S)),
            until,
            Check::FaultRecorded {
                cause: Cause::CameraBlind,
            },
        ),
        row(
            "second kick at +200 s",
            format!("{}:kick", t(SECOND_KICK_S)),
            SECOND_KICK_UNTIL_S,
            Check::None,
        ),
    ])
}

/// What one trial contributes to its row.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TrialSummary {
    /// `None`: the trial panicked (a crash).
    pub outcome: Option<Outcome>,
    pub cause: Option<Cause>,
    pub kick_to_walking_s: Option<f64>,
    /// Docking attempts (entries into the docking phase, every cluster) after the last kick.
    pub attempts: u32,
    /// Docks the world made after the last kick.
    pub docks: u32,
    /// The first stand-up a controller began after the last kick.
    pub first_stand_s: Option<f64>,
}

impl TrialSummary {
    fn of(r: &SaeReport) -> Self {
        let since = r.kicks.last().copied().unwrap_or(0.0);
        TrialSummary {
            outcome: Some(r.outcome),
            cause: r.cause,
            kick_to_walking_s: r.kick_to_walking_s,
            attempts: r.clusters.iter().map(|c| c.attempts).sum(),
            docks: r.docks.iter().filter(|d| d.sim_s >= since).count() as u32,
            first_stand_s: r
                .clusters
                .iter()
                .flat_map(|c| &c.phases)
                .filter(|p| p.phase == Phase::Standing && p.sim_s >= since)
                .map(|p| p.sim_s)
                .reduce(f64::min),
        }
    }

    fn crashed() -> Self {
        TrialSummary {
            outcome: None,
            cause: None,
            kick_to_walking_s: None,
            attempts: 0,
            docks: 0,
            first_stand_s: None,
        }
    }

    /// Whether this trial breaks the row's check.
    fn violates(&self, check: Check) -> bool {
        match (check, self.outcome) {
            (_, None) => true,
            (Check::None, _) => false,
            (Check::ClusterDead { at_s }, Some(o)) => {
                o != Outcome::Failed
                    || self.cause != Some(Cause::ClusterDead)
                    || self.first_stand_s.is_some_and(|s| s >= at_s)
            }
            (Check::FaultRecorded { cause }, Some(o)) => {
                o != Outcome::Reassembled && self.cause != Some(cause)
            }
        }
    }
}

/// A row's figures.
#[derive(Clone, Debug, Serialize)]
pub struct SaeRow {
    pub name: String,
    pub group: String,
    pub profile: String,
    pub actions: Vec<String>,
    pub until_s: f64,
    pub trials: usize,
    pub successes: usize,
    pub success_rate: f64,
    /// Wilson 95 % interval of the success rate.
    pub wilson_lo: f64,
    pub wilson_hi: f64,
    /// Kick to walking of the successes (nearest-rank quantiles), sim seconds.
    pub p10_s: Option<f64>,
    pub p50_s: Option<f64>,
    pub p90_s: Option<f64>,
    /// Docking attempts per dock made, pooled over every trial after the last kick.
    pub attempts_per_dock: Option<f64>,
    /// Trials by outcome (`reassembled`, `timeout`, `failed`, `crashed`).
    pub outcomes: BTreeMap<String, usize>,
    /// Trials by failure cause.
    pub causes: BTreeMap<String, usize>,
    pub check: Check,
    /// Trials that broke the check (a crash always does).
    pub violations: usize,
    /// The successes' times, sorted (for the cycle-time plot).
    pub times_s: Vec<f64>,
}

/// The Wilson score interval of `k` successes in `n` trials at 95 % (z = 1.96): unlike the
/// normal approximation it stays inside 0..=1 and is honest for a 7 out of 40.
pub fn wilson(k: usize, n: usize) -> (f64, f64) {
    if n == 0 {
        return (0.0, 1.0);
    }
    let z = 1.959_963_984_540_054_f64;
    let (k, n) = (k as f64, n as f64);
    let p = k / n;
    let z2 = z * z;
    let centre = p + z2 / (2.0 * n);
    let half = z * (p * (1.0 - p) / n + z2 / (4.0 * n * n)).sqrt();
    let d = 1.0 + z2 / n;
    (
        ((centre - half) / d).max(0.0),
        ((centre + half) / d).min(1.0),
    )
}

fn kebab<T: Serialize>(v: &T) -> String {
    serde_json::to_value(v)
        .ok()
        .and_then(|v| v.as_str().map(str::to_string))
        .unwrap_or_else(|| "?".into())
}

/// A row's figures from its trials (in trial order).
pub fn summarise(spec: &RowSpec, trials: &[TrialSummary]) -> SaeRow {
    let n = trials.len();
    let mut times: Vec<f64> = trials
        .iter()
        .filter(|t| t.outcome == Some(Outcome::Reassembled))
        .filter_map(|t| t.kick_to_walking_s)
        .collect();
    times.sort_by(f64::total_cmp);
    let k = times.len();
    let (lo, hi) = wilson(k, n);
    let mut outcomes = BTreeMap::new();
    let mut causes = BTreeMap::new();
    for t in trials {
        let o = t.outcome.map(|o| kebab(&o)).unwrap_or("crashed".into());
        *outcomes.entry(o).or_insert(0) += 1;
        if let Some(c) = t.cause {
            *causes.entry(kebab(&c)).or_insert(0) += 1;
        }
    }
    let (attempts, docks) = trials.iter().fold((0u64, 0u64), |(a, d), t| {
        (a + t.attempts as u64, d + t.docks as u64)
    });
    SaeRow {
        name: spec.name.clone(),
        group: spec.group.clone(),
        profile: spec.profile.clone(),
        actions: spec.actions.clone(),
        until_s: spec.until_s,
        trials: n,
        successes: k,
        success_rate: k as f64 / n.max(1) as f64,
        wilson_lo: lo,
        wilson_hi: hi,
        p10_s: crate::percentile(&times, 0.1),
        p50_s: crate::percentile(&times, 0.5),
        p90_s: crate::percentile(&times, 0.9),
        attempts_per_dock: (docks > 0).then(|| attempts as f64 / docks as f64),
        outcomes,
        causes,
        check: spec.check,
        violations: trials.iter().filter(|t| t.violates(spec.check)).count(),
        times_s: times,
    }
}

/// The same row on the five-cluster quadruped ([`SCENARIO_5`]); only our controller knows
/// hind legs, so a seed profile's row is refused.
pub fn five_clusters(mut row: RowSpec) -> Result<RowSpec, String> {
    if row.params.controller != ControllerKind::Ours {
        return Err(format!(
            "--clusters 5 with profile '{}': the seed's controller (fig 5.7) knows a torso and two legs; five clusters run with 'ours'",
            row.profile
        ));
    }
    row.scenario = SCENARIO_5;
    row.until_s = row.until_s.max(KICK_S + TRIAL_AFTER_KICK_5_S);
    row.name = format!("{} (5 clusters)", row.name);
    Ok(row)
}

/// The row's scenario with the row's parameters and extra actions.
pub fn scenario_of(spec: &RowSpec) -> Result<Scenario, String> {
    let mut s = Scenario::resolve(spec.scenario).map_err(|e| e.to_string())?;
    spec.params
        .validate()
        .map_err(|e| format!("{}: {e}", spec.name))?;
    s.sae
        .as_mut()
        .ok_or(format!("{} has no clusters", spec.scenario))?
        .params = spec.params.clone();
    for a in &spec.actions {
        s.timeline
            .push(scenarios::parse_at(a).map_err(|e| format!("{}: {e}", spec.name))?);
    }
    s.timeline.sort_by(|a, b| a.t.total_cmp(&b.t));
    s.duration_s = s.duration_s.max(spec.until_s);
    Ok(s)
}

/// The seed trial `k` of a run with seed `seed` uses (every row alike).
pub fn trial_seed(seed: u64, k: usize) -> u64 {
    seed.wrapping_add(k as u64)
}

/// One trial; a panic is caught and counted as a crash rather than ending the run.
pub fn run_one(scenario: &Scenario, spec: &RowSpec, seed: u64) -> TrialSummary {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        crate::sae::run_trial(scenario, seed, spec.until_s)
    }))
    .ok()
    .flatten()
    .map(|r| TrialSummary::of(&r))
    .unwrap_or_else(TrialSummary::crashed)
}

/// Runs every trial of every row on `threads` threads (work taken trial by trial, so a slow
/// row does not idle a core) and summarises them; `progress(done, total)` is called on the
/// calling thread after each trial. Trial `k` of each row uses [`trial_seed`]`(seed, k)`.
pub fn run_rows(
    specs: &[RowSpec],
    seed: u64,
    threads: usize,
    mut progress: impl FnMut(usize, usize),
) -> Result<Vec<SaeRow>, String> {
    let scenarios: Vec<Scenario> = specs.iter().map(scenario_of).collect::<Result<_, _>>()?;
    let jobs: Vec<(usize, usize)> = specs
        .iter()
        .enumerate()
        .flat_map(|(r, s)| (0..s.trials).map(move |k| (r, k)))
        .collect();
    let total = jobs.len();
    let next = AtomicUsize::new(0);
    let mut results: Vec<Option<TrialSummary>> = vec![None; total];
    std::thread::scope(|scope| {
        let (tx, rx) = std::sync::mpsc::channel();
        for _ in 0..threads.max(1) {
            let tx = tx.clone();
            let (jobs, next, specs, scenarios) = (&jobs, &next, specs, &scenarios);
            scope.spawn(move || {
                loop {
                    let j = next.fetch_add(1, Ordering::Relaxed);
                    let Some(&(r, k)) = jobs.get(j) else { break };
                    let t = run_one(&scenarios[r], &specs[r], trial_seed(seed, k));
                    if tx.send((j, t)).is_err() {
                        break;
                    }
                }
            });
        }
        drop(tx);
        for (done, (j, t)) in rx.into_iter().enumerate() {
            results[j] = Some(t);
            progress(done + 1, total);
        }
    });
    let mut it = results.into_iter().map(|t| t.expect("every trial ran"));
    Ok(specs
        .iter()
        .map(|s| {
            let trials: Vec<TrialSummary> = it.by_ref().take(s.trials).collect();
            summarise(s, &trials)
        })
        .collect())
}

/// Threads to run trials on: the machine's cores.
pub fn default_threads() -> usize {
    std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(2)
}

/// The first successful trial of `spec` among its seeds (else trial 0), with the world's truth
/// (the floor paths): the trial the plot draws.
pub fn example_trial(
    spec: &RowSpec,
    seed: u64,
) -> Result<Option<(u64, SaeReport, world::sae::SaeTruth)>, String> {
    let s = scenario_of(spec)?;
    let mut first = None;
    for k in 0..spec.trials.min(20) {
        let ts = trial_seed(seed, k);
        if let Some((r, t)) = crate::sae::run_trial_with_truth(&s, ts, spec.until_s) {
            if r.outcome == Outcome::Reassembled {
                return Ok(Some((ts, r, t)));
            }
            first.get_or_insert((ts, r, t));
        }
    }
    Ok(first)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_sae3_ours_scenario_runs_the_ours_profile_live() {
        let s = scenarios::Scenario::resolve("sae3-ours").expect("built-in scenario");
        let live = s.sae.expect("an SAE scenario").params;
        assert_eq!(
            live,
            profile("ours").unwrap(),
            "ckbot launch sae3-ours = --profile ours"
        );
    }

    #[test]
    fn five_clusters_reassemble_a_torso_and_four_legs_and_refuse_the_seed_controller() {
        let live = scenarios::Scenario::resolve(SCENARIO_5).expect("built-in scenario");
        let sae = live.sae.expect("an SAE scenario");
        assert_eq!(sae.clusters.len(), 5);
        assert_eq!(
            sae.params,
            profile("ours").unwrap(),
            "ckbot launch sae5 = --clusters 5"
        );
        let row = five_clusters(profile_row("ours", 1).unwrap()).unwrap();
        assert_eq!(row.scenario, SCENARIO_5);
        assert!(row.until_s >= KICK_S + TRIAL_AFTER_KICK_5_S);
        // Trial seed 6 reassembles (the whole cycle on virtual time: kick, five free clusters,
        // a torso chosen at run time, two front legs, two hind legs, stand, walk).
        let r = crate::sae::run_trial(&scenario_of(&row).unwrap(), 6, row.until_s).unwrap();
        assert_eq!(r.outcome, Outcome::Reassembled, "{:?}", r.cause);
        assert_eq!(r.clusters_n, 5);
        assert!(r.kick_to_walking_s.is_some_and(|t| t > 0.0));
        let e = five_clusters(profile_row("seed-late", 1).unwrap())
            .err()
            .unwrap();
        assert!(e.contains("seed's controller"), "{e}");
    }

    #[test]
    fn wilson_matches_known_intervals() {
        // 7 of 40 (the seed's first trials): 0.0874 .. 0.3195.
        let (lo, hi) = wilson(7, 40);
        assert!(
            (lo - 0.0874).abs() < 5e-4 && (hi - 0.3195).abs() < 5e-4,
            "{lo} {hi}"
        );
        // 28 of 40: 0.5457 .. 0.8193.
        let (lo, hi) = wilson(28, 40);
        assert!(
            (lo - 0.5457).abs() < 5e-4 && (hi - 0.8193).abs() < 5e-4,
            "{lo} {hi}"
        );
        // 50 of 100: 0.4038 .. 0.5962.
        let (lo, hi) = wilson(50, 100);
        assert!(
            (lo - 0.4038).abs() < 5e-4 && (hi - 0.5962).abs() < 5e-4,
            "{lo} {hi}"
        );
        // The edges stay in 0..=1: 0 of 10 is 0 .. 0.2775, 10 of 10 is 0.7225 .. 1.
        let (lo, hi) = wilson(0, 10);
        assert!(lo == 0.0 && (hi - 0.2775).abs() < 5e-4, "{lo} {hi}");
        let (lo, hi) = wilson(10, 10);
        assert!(
            (lo - 0.7225).abs() < 5e-4 && (hi - 1.0).abs() < 1e-12,
            "{lo} {hi}"
        );
        assert_eq!(wilson(0, 0), (0.0, 1.0));
    }

    #[test]
    fn every_profile_validates_and_seed_late_is_seed_early_with_the_fixes() {
        for p in PROFILES {
            let params = profile(p).unwrap();
            assert_eq!(params.validate(), Ok(()), "{p}");
            assert!(describe(p).is_some());
        }
        assert_eq!(profile("nosuch"), None);
        assert_eq!(
            profile("seed-early").unwrap().controller,
            ControllerKind::Seed
        );
        assert_eq!(
            profile("seed-late").unwrap().controller,
            ControllerKind::Seed
        );
        assert_eq!(profile("ours").unwrap().controller, ControllerKind::Ours);
        let rows = ablation_rows(1);
        assert_eq!(rows.len(), FIXES.len() + 2);
        assert_eq!(rows.last().unwrap().params, profile("seed-late").unwrap());
        // Each fix changes exactly its own parameter of seed-early.
        for r in &rows[1..=FIXES.len()] {
            assert_ne!(r.params, profile("seed-early").unwrap(), "{}", r.name);
        }
        for p in PROFILES {
            for r in chaos_rows(p, 1).unwrap() {
                scenario_of(&r).unwrap();
            }
        }
    }

    /// The fitted bands on a fixed seed (120 trials each; about a minute in debug, so ignored
    /// by default: `cargo test -p sim --lib -- --ignored seed_profiles`).
    #[test]
    #[ignore]
    fn seed_profiles_land_in_their_bands() {
        let specs = [
            profile_row("seed-early", 120).unwrap(),
            profile_row("seed-late", 120).unwrap(),
        ];
        let rows = run_rows(&specs, 1, default_threads(), |_, _| {}).unwrap();
        let (lo, hi) = wilson(SEED_EARLY_SUCCESSES.0, SEED_EARLY_SUCCESSES.1);
        assert!(
            (lo..=hi).contains(&rows[0].success_rate),
            "seed-early {}",
            rows[0].success_rate
        );
        assert!(
            (0.55..=0.85).contains(&rows[1].success_rate),
            "seed-late {}",
            rows[1].success_rate
        );
        let p50 = rows[1].p50_s.unwrap();
        assert!((300.0..=480.0).contains(&p50), "seed-late median {p50}");
    }

    /// A short deterministic check of the same ordering: the fixes help.
    #[test]
    fn the_fixes_help_on_a_few_fixed_trials() {
        let specs = [
            profile_row("seed-early", 6).unwrap(),
            profile_row("seed-late", 6).unwrap(),
        ];
        let rows = run_rows(&specs, 1, default_threads(), |_, _| {}).unwrap();
        assert!(rows[1].successes >= rows[0].successes, "{rows:?}");
        assert!(rows[1].successes >= 3, "{rows:?}");
        assert_eq!(rows.iter().map(|r| r.violations).sum::<usize>(), 0);
    }

    #[test]
    fn the_same_seed_gives_the_same_rows_on_any_number_of_threads() {
        let spec = profile_row("seed-late", 3).unwrap();
        let a = run_rows(std::slice::from_ref(&spec), 11, 1, |_, _| {}).unwrap();
        let b = run_rows(std::slice::from_ref(&spec), 11, 2, |_, _| {}).unwrap();
        assert_eq!(
            serde_json::to_string(&a).unwrap(),
            serde_json::to_string(&b).unwrap()
        );
        assert_eq!(a[0].trials, 3);
    }
}
