//! The closing figures of issue 12, measured on the real release binary as real OS processes:
//! the nemesis over several seeds, and what a SIGKILLed launcher leaves behind.
//!
//! `cargo bench -p launch --bench nemesis` runs both (about 8 minutes on 2 cores: five
//! nemeses of 140 s sim at speed 2, then the SIGKILL check) and writes
//! `launch/benches/results/nemesis.json` and `nemesis.md`. Without `--bench` on the command
//! line (`cargo test --benches`) it does nothing. Progress goes to stderr.
//!
//! Knobs (environment): `CKBOT_NEMESIS_SEEDS` (default `1,2,3,4,5`), `CKBOT_NEMESIS_SPEED`
//! (default 2), `CKBOT_BENCH_KEEP=1` (keep the run folders, under `$TMPDIR/ckbot-nemesis-<pid>/`).
//!
//! # 1. The nemesis (`sim::chaos::nemesis`, also `ckbot chaos-plan --seed N`)
//! `ckbot launch quadruped16 --speed S --seed N` with the seed's plan: the walk broadcast, 100
//! faults over 120 s sim in rounds on a minority (kill and restart, pause and resume, restart,
//! drop, corrupt, lie, cut, world and wire kills, a heal per round), the final heal and `stop`.
//! The run is read back by `launch::nemesis::record` and judged by `sim::chaos::judge`, the
//! simulation's judge. Figures, over all seeds:
//! - faults injected (timeline entries that reached a process, from the summary) and
//!   recovered (the faults of the rounds after whose heal every module walked again within
//!   3 s sim; the last round's when the run ended with all 16 stopped);
//! - restart -> walking: per module restart, sim seconds until the new process played its first
//!   gait step; per round, from its last module restart until every module the round did not
//!   pause or cut off had played a walk step after it (p50 / p95);
//! - violations of the judge (one gait per step, every restart rejoined, all stopped): 0.
//!
//! # 2. Files left after a launcher SIGKILL, and after the next launch
//! `quadruped16` walking; once all 16 are in every membership the launcher is SIGKILLed. Its
//! children die with it (`PR_SET_PDEATHSIG`) and cannot remove the run's iceoryx2 files:
//! counted (`/dev/shm` and iceoryx2's folder, `launch::shm::files_of`). Then a short
//! `caterpillar7` launch, which sweeps dead runs' files at its start: the first run's files
//! left after it (goal 0), and the second run's own after its clean end (goal 0).

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use launch::rundir::RunDir;
use serde::Serialize;
use sim::chaos::{NemesisSize, Rejoin};
use sim::percentile;

const CKBOT: &str = env!("CARGO_BIN_EXE_ckbot");

fn log(msg: impl std::fmt::Display) {
    eprintln!("[nemesis] {msg}");
}

fn wait_for(timeout: Duration, mut cond: impl FnMut() -> bool) -> bool {
    let deadline = Instant::now() + timeout;
    while Instant::now() < deadline {
        if cond() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    cond()
}

#[derive(Serialize, Default)]
struct SeedResult {
    seed: u64,
    exit: Option<i32>,
    wall_s: f64,
    faults_planned: usize,
    faults_injected: usize,
    faults_recovered: usize,
    module_restarts: usize,
    violations: Vec<String>,
    restart_to_step_s: Vec<f64>,
    round_last_restart_to_walking_s: Vec<f64>,
    stop_decided_s: Option<f64>,
    leftover_files: usize,
    error: Option<String>,
}

#[derive(Serialize, Default)]
struct Leftovers {
    /// The killed run's files right after its children died.
    after_sigkill: usize,
    /// The killed run's files after the next launch ended.
    after_next_launch: usize,
    /// The next run's own files after its clean end.
    next_run_own: usize,
    next_exit: Option<i32>,
}

#[derive(Serialize, Default)]
struct Results {
    speed: f64,
    seeds: Vec<SeedResult>,
    faults_injected: usize,
    faults_recovered: usize,
    violations: usize,
    restart_to_step_p50_s: Option<f64>,
    restart_to_step_p95_s: Option<f64>,
    round_last_restart_to_walking_p50_s: Option<f64>,
    round_last_restart_to_walking_p95_s: Option<f64>,
    restarts: usize,
    rounds_with_restarts: usize,
    /// The anchor: the same seeds' plans on the deterministic simulation, in the same run (the
    /// same state machines with no process start, no scheduler and no shared memory).
    sim_restart_to_step_p50_s: Option<f64>,
    sim_restart_to_step_p95_s: Option<f64>,
    sim_round_last_restart_to_walking_p50_s: Option<f64>,
    sim_round_last_restart_to_walking_p95_s: Option<f64>,
    leftovers: Leftovers,
}

fn nemesis(root: &Path, seed: u64, speed: f64) -> SeedResult {
    // The quadruped is one segment: its modules' node ids are what the plan names.
    let ids: Vec<u8> = sim::chaos::nemesis_scenario()
        .module_ids()
        .iter()
        .map(|a| a.node)
        .collect();
    let plan = sim::chaos::nemesis(seed, &ids, NemesisSize::default());
    let dir = root.join(format!("nemesis-{seed}"));
    let started = Instant::now();
    let out = Command::new(CKBOT)
        .args([
            "launch",
            "quadruped16",
            "--no-timeline",
            "--json",
            "--run-dir",
        ])
        .arg(&dir)
        .args(["--speed", &speed.to_string(), "--seed", &seed.to_string()])
        .args(["--duration", &plan.end_s.to_string()])
        .args(plan.at_args())
        .stderr(Stdio::null())
        .output()
        .expect("starting ckbot launch");
    let mut r = SeedResult {
        seed,
        exit: out.status.code(),
        wall_s: started.elapsed().as_secs_f64(),
        faults_planned: plan.faults,
        ..SeedResult::default()
    };
    let judged = RunDir::open(&dir)
        .and_then(|run| {
            let summary = run.summary()?;
            let record = launch::nemesis::record(&run, &summary)?;
            Ok((summary, record))
        })
        .map_err(|e| e.to_string());
    let (summary, record) = match judged {
        Ok(x) => x,
        Err(e) => {
            r.error = Some(e);
            return r;
        }
    };
    let outcome = sim::chaos::judge(&plan, &record);
    let unrecorded = launch::nemesis::unrecorded(&plan, &summary);
    r.faults_injected = plan.faults.saturating_sub(unrecorded.len());
    r.faults_recovered = outcome.faults_recovered;
    r.module_restarts = outcome.rejoins.len();
    r.violations = outcome.violations.clone();
    r.violations.extend(unrecorded);
    r.restart_to_step_s = outcome
        .rejoins
        .iter()
        .filter_map(Rejoin::to_step_s)
        .collect();
    r.round_last_restart_to_walking_s = outcome
        .rounds
        .iter()
        .filter_map(|x| x.last_restart_to_walking_s)
        .collect();
    r.stop_decided_s = outcome.stop_decided_s;
    r.leftover_files = launch::shm::files_of(&summary.prefix).len();
    launch::shm::remove(&summary.prefix);
    r
}

/// All 16 modules list all 16 as live.
fn quadruped_formed(dir: &Path) -> bool {
    let Ok(run) = RunDir::open(dir) else {
        return false;
    };
    let Ok(procs) = run.processes() else {
        return false;
    };
    let modules: Vec<_> = procs
        .names()
        .into_iter()
        .filter(|n| n.module_addr().is_some())
        .collect();
    modules.len() == 16
        && modules
            .iter()
            .all(|n| run.stats(*n).is_ok_and(|s| s.live_nodes.len() == 16))
}

fn leftovers(root: &Path) -> Leftovers {
    let mut l = Leftovers::default();
    let dir = root.join("sigkill");
    let mut child = Command::new(CKBOT)
        .args([
            "launch",
            "quadruped16",
            "--no-timeline",
            "--json",
            "--run-dir",
        ])
        .arg(&dir)
        .args([
            "--speed",
            "2",
            "--duration",
            "120",
            "--at",
            "3:broadcast:walk",
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("starting ckbot launch");
    if !wait_for(Duration::from_secs(120), || quadruped_formed(&dir)) {
        log("the quadruped did not form; SIGKILL anyway");
    }
    let run = RunDir::open(&dir).expect("the run folder");
    let procs = run.processes().expect("processes.json");
    let prefix = procs.prefix.clone();
    let pids: Vec<u32> = procs.processes.iter().filter_map(|p| p.pid).collect();
    // SIGKILL to the launcher this harness started.
    let _ = child.kill();
    let _ = child.wait();
    wait_for(Duration::from_secs(10), || {
        pids.iter().all(|p| !launch::rundir::pid_alive(*p))
    });
    l.after_sigkill = launch::shm::files_of(&prefix).len();
    let next = root.join("next");
    let out = Command::new(CKBOT)
        .args(["launch", "caterpillar7", "--json", "--run-dir"])
        .arg(&next)
        .args(["--speed", "4", "--duration", "3"])
        .stderr(Stdio::null())
        .output()
        .expect("starting ckbot launch");
    l.next_exit = out.status.code();
    l.after_next_launch = launch::shm::files_of(&prefix).len();
    if let Ok(s) = RunDir::open(&next).and_then(|r| r.summary()) {
        l.next_run_own = launch::shm::files_of(&s.prefix).len();
        launch::shm::remove(&s.prefix);
    }
    launch::shm::remove(&prefix);
    l
}

fn fmt(v: Option<f64>) -> String {
    v.map_or("-".into(), |v| format!("{v:.2}"))
}

/// Live over the simulation's anchor, as `1.14x`.
fn ratio(live: Option<f64>, anchor: Option<f64>) -> String {
    match (live, anchor) {
        (Some(l), Some(a)) if a > 0.0 => format!("{:.2}x", l / a),
        _ => "-".into(),
    }
}

fn main() {
    if !std::env::args().any(|a| a == "--bench") {
        eprintln!(
            "nemesis bench: not run as a benchmark (use `cargo bench -p launch --bench nemesis`)"
        );
        return;
    }
    let seeds: Vec<u64> = std::env::var("CKBOT_NEMESIS_SEEDS")
        .ok()
        .map(|v| v.split(',').filter_map(|s| s.trim().parse().ok()).collect())
        .unwrap_or_else(|| vec![1, 2, 3, 4, 5]);
    let speed: f64 = std::env::var("CKBOT_NEMESIS_SPEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(2.0);
    let root = std::env::temp_dir().join(format!("ckbot-nemesis-{}", std::process::id()));
    std::fs::create_dir_all(&root).expect("creating the temporary folder");
    log(format!(
        "seeds {seeds:?} at speed {speed}; run folders under {}",
        root.display()
    ));
    let mut results = Results {
        speed,
        ..Results::default()
    };
    for seed in seeds {
        let r = nemesis(&root, seed, speed);
        log(format!(
            "seed {seed}: exit {:?}, {} of {} faults injected, {} recovered, {} restarts, {} violations, {} files left, {:.0} s wall{}",
            r.exit,
            r.faults_injected,
            r.faults_planned,
            r.faults_recovered,
            r.module_restarts,
            r.violations.len(),
            r.leftover_files,
            r.wall_s,
            r.error
                .as_ref()
                .map_or(String::new(), |e| format!(" ({e})"))
        ));
        for v in &r.violations {
            log(format!("  {v}"));
        }
        results.seeds.push(r);
    }
    let all = |f: fn(&SeedResult) -> &Vec<f64>| -> Vec<f64> {
        results
            .seeds
            .iter()
            .flat_map(|s| f(s).iter().copied())
            .collect()
    };
    let steps = all(|s| &s.restart_to_step_s);
    let rounds = all(|s| &s.round_last_restart_to_walking_s);
    results.restarts = steps.len();
    results.rounds_with_restarts = rounds.len();
    results.restart_to_step_p50_s = percentile(&steps, 0.5);
    results.restart_to_step_p95_s = percentile(&steps, 0.95);
    results.round_last_restart_to_walking_p50_s = percentile(&rounds, 0.5);
    results.round_last_restart_to_walking_p95_s = percentile(&rounds, 0.95);
    // The anchor, measured now: the same plans on virtual time.
    let (mut sim_steps, mut sim_rounds) = (Vec::new(), Vec::new());
    for s in &results.seeds {
        let (_, o) = sim::chaos::run_nemesis(s.seed, NemesisSize::default());
        sim_steps.extend(o.rejoins.iter().filter_map(Rejoin::to_step_s));
        sim_rounds.extend(o.rounds.iter().filter_map(|r| r.last_restart_to_walking_s));
    }
    results.sim_restart_to_step_p50_s = percentile(&sim_steps, 0.5);
    results.sim_restart_to_step_p95_s = percentile(&sim_steps, 0.95);
    results.sim_round_last_restart_to_walking_p50_s = percentile(&sim_rounds, 0.5);
    results.sim_round_last_restart_to_walking_p95_s = percentile(&sim_rounds, 0.95);
    results.faults_injected = results.seeds.iter().map(|s| s.faults_injected).sum();
    results.faults_recovered = results.seeds.iter().map(|s| s.faults_recovered).sum();
    results.violations = results.seeds.iter().map(|s| s.violations.len()).sum();
    log("launcher SIGKILL and the next launch");
    results.leftovers = leftovers(&root);
    let l = &results.leftovers;
    let md = format!(
        "# Nemesis figures (`cargo bench -p launch --bench nemesis`)\n\n\
         quadruped16 at speed {speed}, seeds {:?}, release build, real processes.\n\n\
         | figure | measured |\n|---|---|\n\
         | faults injected / recovered | {} / {} |\n\
         | violations of the judge (one gait per step, every restart rejoined, all stopped) | {} |\n\
         | module restart -> that module stepping, p50 / p95 ({} restarts) | {} / {} s sim; the same plans on the simulation {} / {} s: {} / {} |\n\
         | a round's last restart -> every module walking, p50 / p95 ({} rounds) | {} / {} s sim; simulation {} / {} s: {} / {} |\n\
         | files left after a launcher SIGKILL / after the next launch / the next run's own | {} / {} / {} |\n",
        results.seeds.iter().map(|s| s.seed).collect::<Vec<_>>(),
        results.faults_injected,
        results.faults_recovered,
        results.violations,
        results.restarts,
        fmt(results.restart_to_step_p50_s),
        fmt(results.restart_to_step_p95_s),
        fmt(results.sim_restart_to_step_p50_s),
        fmt(results.sim_restart_to_step_p95_s),
        ratio(
            results.restart_to_step_p50_s,
            results.sim_restart_to_step_p50_s
        ),
        ratio(
            results.restart_to_step_p95_s,
            results.sim_restart_to_step_p95_s
        ),
        results.rounds_with_restarts,
        fmt(results.round_last_restart_to_walking_p50_s),
        fmt(results.round_last_restart_to_walking_p95_s),
        fmt(results.sim_round_last_restart_to_walking_p50_s),
        fmt(results.sim_round_last_restart_to_walking_p95_s),
        ratio(
            results.round_last_restart_to_walking_p50_s,
            results.sim_round_last_restart_to_walking_p50_s,
        ),
        ratio(
            results.round_last_restart_to_walking_p95_s,
            results.sim_round_last_restart_to_walking_p95_s,
        ),
        l.after_sigkill,
        l.after_next_launch,
        l.next_run_own,
    );
    print!("{md}");
    let results_dir = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("benches")
        .join("results");
    let _ = std::fs::create_dir_all(&results_dir);
    std::fs::write(
        results_dir.join("nemesis.json"),
        serde_json::to_string_pretty(&results).expect("results as JSON"),
    )
    .expect("writing nemesis.json");
    std::fs::write(results_dir.join("nemesis.md"), md).expect("writing nemesis.md");
    if std::env::var_os("CKBOT_BENCH_KEEP").is_none() {
        let _ = std::fs::remove_dir_all(&root);
    }
}
