//! Benchmarks 3, 4 and 5 of issue 2: idle CPU, highest speed and largest swarm, measured on the
//! real release binary (`ckbot launch ... --json --run-dir <tmp>`) as real OS processes.
//!
//! `cargo bench -p launch --bench swarm` runs them and benchmark 6 of issue 15 (about 5 minutes on
//! 2 cores) and writes `launch/benches/results/swarm.json` and `swarm.md`. Choose a subset with
//! `CKBOT_BENCH=cpu,wake,speed,scale` (or positional arguments after `--`, e.g.
//! `cargo bench -p launch --bench swarm -- speed`); the results files keep the sections of earlier
//! runs that were not re-run. Without `--bench` on the command line (`cargo test --benches`) and
//! without `CKBOT_BENCH` it does nothing. Progress goes to stderr.
//!
//! Knobs (environment): `CKBOT_BENCH_CPU_WINDOW` (sim seconds of the idle window, default 30),
//! `CKBOT_BENCH_SPEEDS` (default `1,2,5,10,20,30,50`), `CKBOT_BENCH_CHAINS` (default
//! `16,32,64,128,192,256`), `CKBOT_BENCH_KEEP=1` (keep the run folders for inspection).
//!
//! Every launch gets its own run folder under one temporary directory
//! (`$TMPDIR/ckbot-swarm-<pid>/`), which is removed at the end. After each launch the summary's
//! `leftover_processes` and `leftover_shm_files` must be empty; anything left is reported in the
//! results (and any `/dev/shm/<prefix>*` file still there is removed by the harness).
//!
//! # 3. Idle CPU (`cpu`)
//! `quadruped16` at speed 1, no timeline, so every servo rests after boot. The harness waits
//! until every module's stats file lists all 16 modules (and at least 3 s wall after the start),
//! then samples the CPU time of every pid in `<run>/processes.json` and again after the window
//! (30 s), so start-up is excluded. CPU time per process is the sum of `sum_exec_runtime` over
//! its threads (`/proc/<pid>/task/*/schedstat`, nanoseconds); `utime + stime` of
//! `/proc/<pid>/stat` (clock ticks, 10 ms resolution) is reported beside it. The figure is the
//! sum over all processes in % of one core over the window's wall time. Also reported: the
//! summary's `total_cpu_seconds / wall_seconds` (whole run, start-up included), the launcher's
//! own CPU (it is not in `processes.json`; it polls every 20 ms and reads every stats file at
//! 10 Hz), and wake-ups per second (`voluntary_ctxt_switches` of `/proc/<pid>/status`) per role.
//!
//! **Anchor**: 16 plain processes (this harness re-executed) sleeping in a 1 Hz
//! `std::thread::sleep` loop, sampled over the same window in the same run: the floor of "16
//! processes that only heart-beat". Ratio = swarm / anchor. Goal: swarm <= 2% of one core.
//!
//! # 4. Highest speed (`speed`)
//! `quadruped16` at `--speed S` for `max(10 s, 4 s wall x S)` sim, with a timeline that commands
//! `servo:all:9000` and `servo:all:-9000` alternately every 0.4 s sim from 0.4 s on, so servos
//! never rest (a full swing takes 0.6 s at 300 deg/s). Missed ratio =
//! `sum servo_ticks_missed / sum (servo_ticks + servo_ticks_missed)` over the summary's modules
//! (the whole run). A speed passes with missed < 1%, membership agreed, all modules alive at
//! the end and each hearing its whole segment, at least 54 ticks run or missed per module per
//! sim second after the first command (servos that rest hide their misses: a module that went
//! deaf stops moving) and no leftovers. Every speed of the list is run (default 1 to 100x, so
//! the table shows the misses all the way up); the highest speed is the last pass below the
//! first failure, refined once half-way between the two. The steady-state ratio (deltas of
//! the stats files between 40% and 90% of the run) is reported beside it.
//! Rest is not counted as ticks or misses, which is why the coverage is a pass condition.
//!
//! **Anchor**: the CPU-bound ceiling predicted from the 1x run of the same search: cores used at
//! 1x (`total_cpu_seconds / wall_seconds`) scale linearly with speed, so the machine's cores
//! (`available_parallelism`) are full at `cores / cores_used_at_1x`. Ratio = measured / ceiling.
//! Goal: >= 20x.
//!
//! # 5. Largest chain (`scale`)
//! `chain:N` (and `chain:NxS`, S segments of N) at speed 1 with the same servo timeline, for
//! `10 s + N / 16 s` sim (start-up of N processes eats into the run). Pass rule as in 4, plus
//! `membership_agreed_sim_s` not null. Every size of `CKBOT_BENCH_CHAINS` is run (default
//! `16,64,128,192,256,128x2,256x2`); a plot of cores, missed ticks and PSS per module per size goes
//! to `results/swarm-scale.svg`. Memory per N: sum of `max_rss_kb` in the
//! summary (RSS counts the shared mappings in every process, so this over-counts), the sum of
//! `Pss` from `/proc/<pid>/smaps_rollup` sampled at ~70% of the run (shared pages split between
//! their users), and the run's `/dev/shm/<prefix>*` footprint (allocated blocks and apparent
//! size, maximum of samples every 0.5 s).
//!
//! **Anchor**: `chain:16` in the same search: ratio = memory per module at the largest passing N
//! / memory per module at 16. Goal: N >= 256 modules.
//!
//! # 6. One wake-up (`wake`)
//! `quadruped16` at speed 1 with the servo timeline (every module ticks at 60 Hz), sampled over
//! an 8 s window after 5 s: the modules' CPU (schedstat) over their voluntary context switches,
//! the CPU of one wake-up with its step. **Anchor**: 16 processes of this harness re-executed as
//! bare 60 Hz tickers (a timerfd armed at the next absolute tick, `epoll_wait` on it), sampled over
//! the same window: the floor of a wake-up on this machine. Ratio = module / anchor (no goal; the
//! floor analysis of issue 15).

use std::collections::BTreeMap;
use std::os::unix::fs::MetadataExt;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use bus::stats::ProcessStats;
use launch::summary::Summary;
use serde::{Deserialize, Serialize};

const CKBOT: &str = env!("CARGO_BIN_EXE_ckbot");
const SLEEPER_ENV: &str = "CKBOT_SWARM_SLEEPER";
/// Re-executed as a bare 60 Hz ticker (the wake-up anchor of [`bench_wake`]).
const TICKER_ENV: &str = "CKBOT_SWARM_TICKER";
const GOAL_IDLE_PCT: f64 = 2.0;
const GOAL_SPEED: f64 = 20.0;
const GOAL_MODULES: usize = 256;
const MISS_LIMIT: f64 = 0.01;
/// Ticks run or missed per module per sim second a run must cover (of 60): servos that went
/// still because their module went deaf hide their misses from the ratio.
const MIN_TICK_COVERAGE_HZ: f64 = 54.0;
const SWING_PERIOD_S: f64 = 0.4;

fn log(msg: impl std::fmt::Display) {
    eprintln!("[swarm] {msg}");
}

fn env_list<T: std::str::FromStr + Clone>(name: &str, default: &[T]) -> Vec<T> {
    match std::env::var(name) {
        Ok(v) if !v.trim().is_empty() => {
            v.split(',').filter_map(|s| s.trim().parse().ok()).collect()
        }
        _ => default.to_vec(),
    }
}

// ---------------------------------------------------------------------------------------------
// /proc sampling

/// CPU and wake-up counters of one process at one instant.
#[derive(Clone, Copy, Debug, Default)]
struct ProcSample {
    /// Sum of `sum_exec_runtime` over the process's threads.
    exec_ns: u64,
    /// utime + stime in clock ticks.
    ticks: u64,
    voluntary: u64,
    involuntary: u64,
}

fn read_proc(pid: u32) -> Option<ProcSample> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // Fields after the command name (which may contain spaces) start at field 3 (state).
    let rest = &stat[stat.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks = f.get(11)?.parse::<u64>().ok()? + f.get(12)?.parse::<u64>().ok()?;
    let mut exec_ns = 0;
    for task in std::fs::read_dir(format!("/proc/{pid}/task"))
        .ok()?
        .flatten()
    {
        if let Ok(s) = std::fs::read_to_string(task.path().join("schedstat")) {
            exec_ns += s
                .split_whitespace()
                .next()
                .and_then(|v| v.parse::<u64>().ok())
                .unwrap_or(0);
        }
    }
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let field = |name: &str| {
        status
            .lines()
            .find_map(|l| l.strip_prefix(name))
            .and_then(|v| v.trim().parse::<u64>().ok())
            .unwrap_or(0)
    };
    Some(ProcSample {
        exec_ns,
        ticks,
        voluntary: field("voluntary_ctxt_switches:"),
        involuntary: field("nonvoluntary_ctxt_switches:"),
    })
}

/// Machine-wide busy and total jiffies from the `cpu` line of `/proc/stat`.
fn machine_jiffies() -> (u64, u64) {
    let stat = std::fs::read_to_string("/proc/stat").unwrap_or_default();
    let v: Vec<u64> = stat
        .lines()
        .next()
        .unwrap_or_default()
        .split_whitespace()
        .skip(1)
        .filter_map(|x| x.parse().ok())
        .collect();
    let total: u64 = v.iter().take(8).sum();
    let idle = v.get(3).copied().unwrap_or(0) + v.get(4).copied().unwrap_or(0);
    (total.saturating_sub(idle), total)
}

/// Cores busy machine-wide between two [`machine_jiffies`] samples.
fn busy_cores(a: (u64, u64), b: (u64, u64)) -> f64 {
    let cores = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(2) as f64;
    let total = b.1.saturating_sub(a.1) as f64;
    if total <= 0.0 {
        0.0
    } else {
        b.0.saturating_sub(a.0) as f64 / total * cores
    }
}

fn pss_kb(pid: u32) -> u64 {
    std::fs::read_to_string(format!("/proc/{pid}/smaps_rollup"))
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("Pss:"))
                .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        })
        .unwrap_or(0)
}

fn clk_tck() -> f64 {
    // SAFETY: sysconf has no preconditions.
    let t = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
    if t > 0 { t as f64 } else { 100.0 }
}

/// `/dev/shm/<prefix>*`: (files, allocated bytes, apparent bytes).
fn shm_footprint(prefix: &str) -> (usize, u64, u64) {
    let mut files = 0;
    let (mut alloc, mut apparent) = (0, 0);
    if let Ok(dir) = std::fs::read_dir("/dev/shm") {
        for e in dir.flatten() {
            if e.file_name().to_string_lossy().starts_with(prefix)
                && let Ok(m) = e.metadata()
            {
                files += 1;
                alloc += m.blocks() * 512;
                apparent += m.len();
            }
        }
    }
    (files, alloc, apparent)
}

fn remove_shm(prefix: &str) -> Vec<String> {
    let mut removed = Vec::new();
    if prefix.is_empty() {
        return removed;
    }
    if let Ok(dir) = std::fs::read_dir("/dev/shm") {
        for e in dir.flatten() {
            if e.file_name().to_string_lossy().starts_with(prefix) {
                removed.push(e.path().display().to_string());
                let _ = std::fs::remove_file(e.path());
            }
        }
    }
    removed
}

// ---------------------------------------------------------------------------------------------
// Launch runs

#[derive(Clone, Debug, Default, Deserialize)]
struct ProcessesFile {
    #[serde(default)]
    launcher_pid: u32,
    #[serde(default)]
    prefix: String,
    #[serde(default)]
    processes: Vec<ProcessRow>,
}

#[derive(Clone, Debug, Default, Deserialize)]
struct ProcessRow {
    role: String,
    pid: Option<u32>,
}

/// One `ckbot launch` in flight.
struct Run {
    child: Child,
    dir: PathBuf,
    started: Instant,
    label: String,
}

fn servo_timeline(sim_s: f64) -> Vec<String> {
    let mut at = Vec::new();
    let mut k = 1u32;
    loop {
        let t = SWING_PERIOD_S * k as f64;
        if t >= sim_s {
            break;
        }
        let angle = if k % 2 == 1 { 9000 } else { -9000 };
        at.push(format!("{t:.1}:servo:all:{angle}"));
        k += 1;
    }
    at
}

impl Run {
    fn start(
        root: &Path,
        label: &str,
        scenario: &str,
        speed: f64,
        sim_s: f64,
        at: &[String],
    ) -> Run {
        let dir = root.join(label);
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("creating the run folder");
        let stdout =
            std::fs::File::create(root.join(format!("{label}.stdout"))).expect("stdout file");
        let stderr =
            std::fs::File::create(root.join(format!("{label}.stderr"))).expect("stderr file");
        let mut cmd = Command::new(CKBOT);
        cmd.arg("launch")
            .arg(scenario)
            .arg("--speed")
            .arg(speed.to_string())
            .arg("--duration")
            .arg(format!("{sim_s:.3}"))
            .arg("--json")
            // The benches bring their own broadcasts (`at`), the scenario's are left out.
            .arg("--no-timeline")
            .arg("--run-dir")
            .arg(&dir);
        for a in at {
            cmd.arg("--at").arg(a);
        }
        cmd.stdin(Stdio::null()).stdout(stdout).stderr(stderr);
        // SAFETY: prctl only sets a flag of the child; SIGTERM lets the launcher clean up.
        unsafe {
            cmd.pre_exec(|| {
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
                Ok(())
            });
        }
        let child = cmd.spawn().expect("starting ckbot launch");
        Run {
            child,
            dir,
            started: Instant::now(),
            label: label.to_string(),
        }
    }

    fn processes(&self) -> Option<ProcessesFile> {
        let bytes = std::fs::read(self.dir.join("processes.json")).ok()?;
        serde_json::from_slice(&bytes).ok()
    }

    fn module_stats(&self) -> Vec<ProcessStats> {
        let Ok(dir) = std::fs::read_dir(self.dir.join("stats")) else {
            return Vec::new();
        };
        dir.flatten()
            .filter(|e| {
                let n = e.file_name().to_string_lossy().to_string();
                n.starts_with("module-") && n.ends_with(".json")
            })
            .filter_map(|e| ProcessStats::read_from(&e.path()).ok())
            .collect()
    }

    fn finished(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(Some(_)))
    }

    /// Waits for the launcher to end (killing it if it overruns `limit`) and reads its summary.
    fn finish(mut self, root: &Path, limit: Duration) -> Result<(Summary, Vec<String>), String> {
        let deadline = self.started + limit;
        let status = loop {
            if let Ok(Some(s)) = self.child.try_wait() {
                break s;
            }
            if Instant::now() > deadline {
                log(format!(
                    "{}: launcher overran {limit:?}; SIGTERM",
                    self.label
                ));
                // Our own child: a gone pid has nothing left to stop.
                let _ = launch::signal::send(self.child.id(), launch::signal::Signal::Term);
                std::thread::sleep(Duration::from_secs(8));
                let _ = self.child.kill();
                break self.child.wait().expect("waiting for the launcher");
            }
            std::thread::sleep(Duration::from_millis(50));
        };
        let prefix = self.processes().map(|p| p.prefix).unwrap_or_default();
        let swept = remove_shm(&prefix);
        let out = std::fs::read_to_string(root.join(format!("{}.stdout", self.label)))
            .unwrap_or_default();
        match serde_json::from_str::<Summary>(out.trim()) {
            Ok(s) => Ok((s, swept)),
            Err(e) => {
                let err = std::fs::read_to_string(root.join(format!("{}.stderr", self.label)))
                    .unwrap_or_default();
                Err(format!(
                    "{}: exit {status}, no summary ({e}); stderr: {}",
                    self.label,
                    err.trim()
                ))
            }
        }
    }
}

fn miss_ratio(ticks: u64, missed: u64) -> f64 {
    if ticks + missed == 0 {
        0.0
    } else {
        missed as f64 / (ticks + missed) as f64
    }
}

fn summary_ticks(s: &Summary) -> (u64, u64) {
    (
        s.modules.iter().map(|m| m.servo_ticks).sum(),
        s.modules.iter().map(|m| m.servo_ticks_missed).sum(),
    )
}

fn stats_ticks(stats: &[ProcessStats]) -> BTreeMap<String, (u64, u64)> {
    stats
        .iter()
        .map(|s| (s.name.clone(), (s.servo_ticks, s.servo_ticks_missed)))
        .collect()
}

fn steady_ratio(a: &BTreeMap<String, (u64, u64)>, b: &BTreeMap<String, (u64, u64)>) -> Option<f64> {
    let (mut t, mut m) = (0, 0);
    for (name, (tb, mb)) in b {
        let (ta, ma) = a.get(name).copied().unwrap_or((0, 0));
        t += tb.saturating_sub(ta);
        m += mb.saturating_sub(ma);
    }
    if t + m == 0 {
        None
    } else {
        Some(miss_ratio(t, m))
    }
}

/// Leftovers the launcher reported plus shm files the harness had to sweep.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
struct Leftovers {
    processes: Vec<u32>,
    shm_files: Vec<String>,
    swept_by_harness: Vec<String>,
}

impl Leftovers {
    fn of(s: &Summary, swept: Vec<String>) -> Leftovers {
        Leftovers {
            processes: s.leftover_processes.clone(),
            shm_files: s.leftover_shm_files.clone(),
            swept_by_harness: swept,
        }
    }
    fn clean(&self) -> bool {
        self.processes.is_empty() && self.shm_files.is_empty() && self.swept_by_harness.is_empty()
    }
}

// ---------------------------------------------------------------------------------------------
// 3. Idle CPU

#[derive(Clone, Debug, Default, Serialize, Deserialize)]
struct RoleCpu {
    role: String,
    processes: usize,
    cpu_pct: f64,
    wakeups_per_s_per_process: f64,
    involuntary_per_s_per_process: f64,
}

#[derive(Clone, Debug, Default, Serialize, Deserialize)]
struct CpuResult {
    window_wall_s: f64,
    settle_wall_s: f64,
    /// Sum over processes.json, % of one core (schedstat, ns).
    swarm_pct: f64,
    /// Same from utime+stime (clock ticks).
    swarm_pct_ticks: f64,
    launcher_pct: f64,
    swarm_with_launcher_pct: f64,
    per_role: Vec<RoleCpu>,
    /// Whole run from the summary: total_cpu_seconds / wall_seconds, in %.
    summary_total_cpu_seconds: f64,
    summary_wall_seconds: f64,
    summary_pct_with_startup: f64,
    anchor_processes: usize,
    anchor_pct: f64,
    anchor_wakeups_per_s_per_process: f64,
    ratio: f64,
    goal_pct: f64,
    met: bool,
    membership_agreed_sim_s: Option<f64>,
    /// Cores busy machine-wide during the window that were not the swarm, launcher or anchor
    /// (other work on the machine; it perturbs every figure).
    other_load_cores: f64,
    leftovers: Leftovers,
}

/// `n` copies of this harness re-executed as anchors: 1 Hz sleepers ([`SLEEPER_ENV`]) or bare
/// 60 Hz tickers ([`TICKER_ENV`]).
fn spawn_anchors(n: usize, role: &str) -> Vec<Child> {
    let exe = std::env::current_exe().expect("locating the bench binary");
    (0..n)
        .map(|_| {
            let mut cmd = Command::new(&exe);
            cmd.env(role, "1")
                .stdin(Stdio::null())
                .stdout(Stdio::null())
                .stderr(Stdio::null());
            // SAFETY: prctl only sets a flag of the child.
            unsafe {
                cmd.pre_exec(|| {
                    libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
                    Ok(())
                });
            }
            cmd.spawn().expect("starting an anchor process")
        })
        .collect()
}

fn sleeper() -> ! {
    loop {
        std::thread::sleep(Duration::from_secs(1));
    }
}

/// The floor of a 60 Hz wake-up on this machine: a timerfd armed at the next absolute tick and
/// `epoll_wait` on it, nothing else (a module's wake-up has the same two syscalls, beside
/// iceoryx2's WaitSet, the state machine step and its channels).
fn ticker() -> ! {
    const PERIOD_NS: u64 = 1_000_000_000 / 60;
    // SAFETY: plain syscalls on descriptors this process creates and owns; every struct
    // passed is initialised and lives across the call.
    unsafe {
        let tfd = libc::timerfd_create(libc::CLOCK_MONOTONIC, 0);
        let ep = libc::epoll_create1(0);
        let mut ev = libc::epoll_event {
            events: libc::EPOLLIN as u32,
            u64: 0,
        };
        libc::epoll_ctl(ep, libc::EPOLL_CTL_ADD, tfd, &mut ev);
        let mut next = shell::monotonic_ns();
        loop {
            next += PERIOD_NS;
            let its = libc::itimerspec {
                it_interval: libc::timespec {
                    tv_sec: 0,
                    tv_nsec: 0,
                },
                it_value: libc::timespec {
                    tv_sec: (next / 1_000_000_000) as i64,
                    tv_nsec: (next % 1_000_000_000) as i64,
                },
            };
            libc::timerfd_settime(tfd, libc::TFD_TIMER_ABSTIME, &its, std::ptr::null_mut());
            let mut out = libc::epoll_event { events: 0, u64: 0 };
            libc::epoll_wait(ep, &mut out, 1, -1);
        }
    }
}

/// Benchmark 6 (`wake`): the CPU of one wake-up of a moving module against the machine's floor.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
struct WakeResult {
    window_wall_s: f64,
    module_us_per_wakeup: f64,
    module_wakeups_per_s: f64,
    anchor_us_per_wakeup: f64,
    anchor_wakeups_per_s: f64,
    ratio: f64,
}

/// quadruped16 at 1x with every servo swinging, beside 16 [`ticker`]s, sampled over the same
/// window: CPU (schedstat) over voluntary context switches, per group.
fn bench_wake(root: &Path, window_s: f64) -> Result<WakeResult, String> {
    let sim = window_s + 8.0;
    log(format!(
        "wake: quadruped16 moving at speed 1 for {sim:.0} s sim, window {window_s:.0} s; anchor 16 bare 60 Hz tickers"
    ));
    let run = Run::start(
        root,
        "wake-quadruped16",
        "quadruped16",
        1.0,
        sim,
        &servo_timeline(sim),
    );
    let mut tickers = spawn_anchors(16, TICKER_ENV);
    // Settle: past the power-on and the first servo command.
    let settle_deadline = Instant::now() + Duration::from_secs(20);
    while run.started.elapsed() < Duration::from_secs(5) && Instant::now() < settle_deadline {
        std::thread::sleep(Duration::from_millis(100));
    }
    let procs = run.processes().ok_or("wake: no processes.json")?;
    let modules: Vec<u32> = procs
        .processes
        .iter()
        .filter(|p| p.role == "module")
        .filter_map(|p| p.pid)
        .collect();
    let anchor: Vec<u32> = tickers.iter().map(|c| c.id()).collect();
    let (ma, ta) = (sample_all(&modules), sample_all(&anchor));
    let t0 = Instant::now();
    std::thread::sleep(Duration::from_secs_f64(window_s));
    let (mb, tb) = (sample_all(&modules), sample_all(&anchor));
    let wall = t0.elapsed().as_secs_f64();
    for t in &mut tickers {
        let _ = t.kill();
        let _ = t.wait();
    }
    let per_wake = |a: &BTreeMap<u32, ProcSample>, b: &BTreeMap<u32, ProcSample>| {
        let (mut ns, mut wakes, mut n) = (0u64, 0u64, 0usize);
        for (pid, x) in a {
            if let Some(y) = b.get(pid) {
                ns += y.exec_ns.saturating_sub(x.exec_ns);
                wakes += y.voluntary.saturating_sub(x.voluntary);
                n += 1;
            }
        }
        (
            ns as f64 / 1e3 / wakes.max(1) as f64,
            wakes as f64 / wall / n.max(1) as f64,
        )
    };
    let (module_us, module_rate) = per_wake(&ma, &mb);
    let (anchor_us, anchor_rate) = per_wake(&ta, &tb);
    let _ = run.finish(root, Duration::from_secs_f64(sim + 60.0));
    let r = WakeResult {
        window_wall_s: wall,
        module_us_per_wakeup: module_us,
        module_wakeups_per_s: module_rate,
        anchor_us_per_wakeup: anchor_us,
        anchor_wakeups_per_s: anchor_rate,
        ratio: module_us / anchor_us.max(1e-9),
    };
    log(format!(
        "wake: module {:.1} us per wake-up ({:.1}/s each), bare ticker {:.1} us ({:.1}/s each): {:.2}x",
        r.module_us_per_wakeup,
        r.module_wakeups_per_s,
        r.anchor_us_per_wakeup,
        r.anchor_wakeups_per_s,
        r.ratio
    ));
    Ok(r)
}

fn sample_all(pids: &[u32]) -> BTreeMap<u32, ProcSample> {
    pids.iter()
        .filter_map(|p| read_proc(*p).map(|s| (*p, s)))
        .collect()
}

fn bench_cpu(root: &Path, window_s: f64) -> Result<CpuResult, String> {
    let sim = window_s + 8.0;
    log(format!(
        "cpu: quadruped16 idle at speed 1 for {sim:.0} s sim, window {window_s:.0} s; anchor 16 sleepers at 1 Hz"
    ));
    let run = Run::start(root, "cpu-quadruped16", "quadruped16", 1.0, sim, &[]);
    let mut sleepers = spawn_anchors(16, SLEEPER_ENV);
    // Settle: every module lists all 16, and at least 3 s wall.
    let settle_deadline = Instant::now() + Duration::from_secs(15);
    loop {
        let stats = run.module_stats();
        let settled = stats.len() == 16 && stats.iter().all(|s| s.live_nodes.len() == 16);
        if (settled && run.started.elapsed() >= Duration::from_secs(3))
            || Instant::now() > settle_deadline
        {
            break;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let settle = run.started.elapsed().as_secs_f64();
    let procs = run.processes().ok_or("cpu: no processes.json")?;
    let roles: BTreeMap<u32, String> = procs
        .processes
        .iter()
        .filter_map(|p| p.pid.map(|pid| (pid, p.role.clone())))
        .collect();
    let pids: Vec<u32> = roles.keys().copied().collect();
    let sleeper_pids: Vec<u32> = sleepers.iter().map(|c| c.id()).collect();
    let launcher = procs.launcher_pid;
    log(format!(
        "cpu: settled after {settle:.1} s wall; sampling {} processes for {window_s:.0} s",
        pids.len()
    ));
    let t0 = Instant::now();
    let ja = machine_jiffies();
    let a = sample_all(&pids);
    let la = read_proc(launcher).unwrap_or_default();
    let sa = sample_all(&sleeper_pids);
    std::thread::sleep(Duration::from_secs_f64(window_s));
    let b = sample_all(&pids);
    let lb = read_proc(launcher).unwrap_or_default();
    let sb = sample_all(&sleeper_pids);
    let jb = machine_jiffies();
    let wall = t0.elapsed().as_secs_f64();
    for s in &mut sleepers {
        let _ = s.kill();
        let _ = s.wait();
    }
    let pct = |ns: u64| ns as f64 / 1e9 / wall * 100.0;
    let delta = |a: &BTreeMap<u32, ProcSample>,
                 b: &BTreeMap<u32, ProcSample>,
                 pid: u32|
     -> Option<(u64, u64, u64, u64)> {
        let (x, y) = (a.get(&pid)?, b.get(&pid)?);
        Some((
            y.exec_ns.saturating_sub(x.exec_ns),
            y.ticks.saturating_sub(x.ticks),
            y.voluntary.saturating_sub(x.voluntary),
            y.involuntary.saturating_sub(x.involuntary),
        ))
    };
    if b.len() != pids.len() {
        log(format!(
            "cpu: {} of {} processes ended during the window",
            pids.len() - b.len(),
            pids.len()
        ));
    }
    let mut per_role: BTreeMap<String, (usize, u64, u64, u64)> = BTreeMap::new();
    let (mut ns_sum, mut tick_sum) = (0u64, 0u64);
    for pid in &pids {
        if let Some((ns, ticks, vol, invol)) = delta(&a, &b, *pid) {
            ns_sum += ns;
            tick_sum += ticks;
            let e = per_role.entry(roles[pid].clone()).or_default();
            e.0 += 1;
            e.1 += ns;
            e.2 += vol;
            e.3 += invol;
        }
    }
    let per_role: Vec<RoleCpu> = per_role
        .into_iter()
        .map(|(role, (n, ns, vol, invol))| RoleCpu {
            role,
            processes: n,
            cpu_pct: pct(ns),
            wakeups_per_s_per_process: vol as f64 / wall / n as f64,
            involuntary_per_s_per_process: invol as f64 / wall / n as f64,
        })
        .collect();
    let launcher_ns = lb.exec_ns.saturating_sub(la.exec_ns);
    let (mut anchor_ns, mut anchor_vol) = (0u64, 0u64);
    for pid in &sleeper_pids {
        if let Some((ns, _, vol, _)) = delta(&sa, &sb, *pid) {
            anchor_ns += ns;
            anchor_vol += vol;
        }
    }
    let (summary, swept) = run.finish(root, Duration::from_secs_f64(sim + 60.0))?;
    let swarm_pct = pct(ns_sum);
    let anchor_pct = pct(anchor_ns);
    let r = CpuResult {
        window_wall_s: wall,
        settle_wall_s: settle,
        swarm_pct,
        swarm_pct_ticks: tick_sum as f64 / clk_tck() / wall * 100.0,
        launcher_pct: pct(launcher_ns),
        swarm_with_launcher_pct: pct(ns_sum + launcher_ns),
        per_role,
        summary_total_cpu_seconds: summary.total_cpu_seconds,
        summary_wall_seconds: summary.wall_seconds,
        summary_pct_with_startup: summary.total_cpu_seconds / summary.wall_seconds.max(1e-9)
            * 100.0,
        anchor_processes: sleeper_pids.len(),
        anchor_pct,
        anchor_wakeups_per_s_per_process: anchor_vol as f64
            / wall
            / sleeper_pids.len().max(1) as f64,
        ratio: swarm_pct / anchor_pct.max(1e-9),
        goal_pct: GOAL_IDLE_PCT,
        met: swarm_pct <= GOAL_IDLE_PCT,
        membership_agreed_sim_s: summary.membership_agreed_sim_s,
        other_load_cores: (busy_cores(ja, jb)
            - (ns_sum + launcher_ns + anchor_ns) as f64 / 1e9 / wall)
            .max(0.0),
        leftovers: Leftovers::of(&summary, swept),
    };
    log(format!(
        "cpu: other load on the machine during the window: {:.2} cores{}",
        r.other_load_cores,
        if r.other_load_cores > 0.1 {
            " (figures are perturbed)"
        } else {
            ""
        }
    ));
    log(format!(
        "cpu: swarm {:.3}% of one core (ticks {:.3}%), launcher {:.3}%, whole run {:.3}%; anchor {:.4}%; ratio {:.0}x",
        r.swarm_pct,
        r.swarm_pct_ticks,
        r.launcher_pct,
        r.summary_pct_with_startup,
        r.anchor_pct,
        r.ratio
    ));
    for role in &r.per_role {
        log(format!(
            "cpu:   {:<7} x{:<3} {:.3}%  {:.1} wake-ups/s each ({:.1} involuntary)",
            role.role,
            role.processes,
            role.cpu_pct,
            role.wakeups_per_s_per_process,
            role.involuntary_per_s_per_process
        ));
    }
    Ok(r)
}

// ---------------------------------------------------------------------------------------------
// 4 and 5: runs with moving servos

#[derive(Clone, Debug, Default, Serialize, Deserialize)]
struct MovingRun {
    scenario: String,
    modules: usize,
    speed: f64,
    sim_s: f64,
    wall_s: f64,
    servo_ticks: u64,
    servo_ticks_missed: u64,
    missed_ratio: f64,
    steady_missed_ratio: Option<f64>,
    alive_at_end: usize,
    membership_agreed_sim_s: Option<f64>,
    /// Modules that at the end heard every module of their segment (a module that went deaf
    /// loses its peers; its servo then rests and its ticks are neither run nor missed).
    #[serde(default)]
    hearing_all_at_end: usize,
    /// Ticks run or missed per module per sim second after the first servo command: 60 when
    /// every servo moved all the time, as the timeline asks. A lower figure means servos
    /// rested, which the missed ratio cannot see.
    #[serde(default)]
    tick_coverage_hz: f64,
    total_cpu_seconds: f64,
    cores_used: f64,
    rx_dropped: u64,
    sum_max_rss_kb: u64,
    sum_pss_kb: u64,
    shm_files_max: usize,
    shm_alloc_bytes_max: u64,
    shm_apparent_bytes_max: u64,
    /// Cores busy machine-wide during the run minus the run's own CPU (other work).
    other_load_cores: f64,
    leftovers: Leftovers,
    pass: bool,
    why: String,
}

fn moving_run(
    root: &Path,
    label: &str,
    scenario: &str,
    modules: usize,
    speed: f64,
    sim_s: f64,
) -> MovingRun {
    let at = servo_timeline(sim_s);
    let ja = machine_jiffies();
    let mut run = Run::start(root, label, scenario, speed, sim_s, &at);
    let wall_expect = sim_s / speed;
    let (mut shm_files, mut shm_alloc, mut shm_apparent) = (0, 0, 0);
    let (mut early, mut late): (Option<BTreeMap<_, _>>, Option<BTreeMap<_, _>>) = (None, None);
    let mut pss = 0;
    let mut prefix = String::new();
    while !run.finished() {
        let t = run.started.elapsed().as_secs_f64();
        if prefix.is_empty() {
            prefix = run.processes().map(|p| p.prefix).unwrap_or_default();
        }
        if !prefix.is_empty() {
            let (f, a, p) = shm_footprint(&prefix);
            shm_files = shm_files.max(f);
            shm_alloc = shm_alloc.max(a);
            shm_apparent = shm_apparent.max(p);
        }
        if early.is_none() && t >= 0.4 * wall_expect {
            early = Some(stats_ticks(&run.module_stats()));
        }
        if pss == 0
            && t >= 0.7 * wall_expect
            && let Some(p) = run.processes()
        {
            pss = p.processes.iter().filter_map(|r| r.pid).map(pss_kb).sum();
        }
        if late.is_none() && t >= 0.9 * wall_expect {
            late = Some(stats_ticks(&run.module_stats()));
        }
        std::thread::sleep(Duration::from_millis(if wall_expect < 3.0 {
            50
        } else {
            500
        }));
    }
    let jb = machine_jiffies();
    let mut r = MovingRun {
        scenario: scenario.into(),
        modules,
        speed,
        sim_s,
        steady_missed_ratio: match (&early, &late) {
            (Some(a), Some(b)) => steady_ratio(a, b),
            _ => None,
        },
        sum_pss_kb: pss,
        shm_files_max: shm_files,
        shm_alloc_bytes_max: shm_alloc,
        shm_apparent_bytes_max: shm_apparent,
        ..Default::default()
    };
    match run.finish(root, Duration::from_secs_f64(wall_expect + 120.0)) {
        Err(e) => {
            r.why = e;
        }
        Ok((s, swept)) => {
            let (ticks, missed) = summary_ticks(&s);
            r.wall_s = s.wall_seconds;
            r.sim_s = s.sim_seconds;
            r.servo_ticks = ticks;
            r.servo_ticks_missed = missed;
            r.missed_ratio = miss_ratio(ticks, missed);
            r.alive_at_end = s.modules.iter().filter(|m| m.alive_at_end).count();
            r.membership_agreed_sim_s = s.membership_agreed_sim_s;
            r.hearing_all_at_end = s
                .modules
                .iter()
                .filter(|m| {
                    let on_segment = s.modules.iter().filter(|o| o.segment == m.segment).count();
                    m.live_nodes.len() == on_segment
                })
                .count();
            r.tick_coverage_hz = (ticks + missed) as f64
                / modules.max(1) as f64
                / (s.sim_seconds - SWING_PERIOD_S).max(1e-9);
            r.total_cpu_seconds = s.total_cpu_seconds;
            r.cores_used = s.total_cpu_seconds / s.wall_seconds.max(1e-9);
            r.other_load_cores = (busy_cores(ja, jb) - r.cores_used).max(0.0);
            r.rx_dropped = s.modules.iter().map(|m| m.rx_dropped).sum();
            r.sum_max_rss_kb = s.processes.iter().map(|p| p.max_rss_kb).sum();
            r.leftovers = Leftovers::of(&s, swept);
            let mut why = Vec::new();
            if r.missed_ratio >= MISS_LIMIT {
                why.push(format!("missed {:.2}% >= 1%", r.missed_ratio * 100.0));
            }
            if ticks == 0 {
                why.push("no servo ticks".to_string());
            }
            if r.membership_agreed_sim_s.is_none() {
                why.push("membership never agreed".to_string());
            }
            if r.hearing_all_at_end != modules {
                why.push(format!(
                    "{} of {modules} modules heard their whole segment at the end",
                    r.hearing_all_at_end
                ));
            }
            if r.tick_coverage_hz < MIN_TICK_COVERAGE_HZ {
                why.push(format!(
                    "servos rested: {:.1} ticks/s per module < {MIN_TICK_COVERAGE_HZ}",
                    r.tick_coverage_hz
                ));
            }
            if r.alive_at_end != modules {
                why.push(format!(
                    "{} of {modules} modules alive at the end",
                    r.alive_at_end
                ));
            }
            if !r.leftovers.clean() {
                why.push("leftover processes or shm files".to_string());
            }
            r.pass = why.is_empty();
            r.why = why.join("; ");
        }
    }
    log(format!(
        "{label}: {} {} modules at {}x, {:.1} s sim in {:.1} s wall: missed {:.3}% (steady {}), cores {:.2} (other load {:.2}), rss {:.0} MiB, pss {:.0} MiB, shm {:.0} MiB in {} files: {}",
        r.scenario,
        r.modules,
        r.speed,
        r.sim_s,
        r.wall_s,
        r.missed_ratio * 100.0,
        r.steady_missed_ratio
            .map(|x| format!("{:.3}%", x * 100.0))
            .unwrap_or("-".into()),
        r.cores_used,
        r.other_load_cores,
        r.sum_max_rss_kb as f64 / 1024.0,
        r.sum_pss_kb as f64 / 1024.0,
        r.shm_alloc_bytes_max as f64 / 1048576.0,
        r.shm_files_max,
        if r.pass {
            "pass".to_string()
        } else {
            format!("FAIL ({})", r.why)
        }
    ));
    r
}

#[derive(Clone, Debug, Default, Serialize, Deserialize)]
struct SpeedResult {
    runs: Vec<MovingRun>,
    max_speed: Option<f64>,
    first_failure: Option<f64>,
    anchor_cores_at_1x: f64,
    anchor_cpu_ceiling_speed: f64,
    ratio: f64,
    goal: f64,
    met: bool,
}

fn bench_speed(root: &Path, speeds: &[f64]) -> SpeedResult {
    let mut res = SpeedResult {
        goal: GOAL_SPEED,
        ..Default::default()
    };
    let sim_for = |speed: f64| (4.0 * speed).max(10.0);
    let mut last_pass: Option<f64> = None;
    for &speed in speeds {
        let r = moving_run(
            root,
            &format!("speed-{speed}"),
            "quadruped16",
            16,
            speed,
            sim_for(speed),
        );
        let pass = r.pass;
        if speed == 1.0 {
            res.anchor_cores_at_1x = r.cores_used;
        }
        res.runs.push(r);
        // Every speed of the list is run (the table shows the misses up to 100x); the
        // highest speed is the last one below the first failure.
        if res.first_failure.is_some() {
            continue;
        }
        if pass {
            last_pass = Some(speed);
        } else {
            res.first_failure = Some(speed);
        }
    }
    if let (Some(lo), Some(hi)) = (last_pass, res.first_failure) {
        let mid = if hi - lo > 4.0 {
            ((lo + hi) / 2.0).round()
        } else {
            ((lo + hi) / 2.0 * 10.0).round() / 10.0
        };
        if mid > lo && mid < hi {
            let r = moving_run(
                root,
                &format!("speed-{mid}"),
                "quadruped16",
                16,
                mid,
                sim_for(mid),
            );
            if r.pass {
                last_pass = Some(mid);
            } else {
                res.first_failure = Some(mid);
            }
            res.runs.push(r);
        }
    }
    res.max_speed = last_pass;
    let cores = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(2) as f64;
    if res.anchor_cores_at_1x > 0.0 {
        res.anchor_cpu_ceiling_speed = cores / res.anchor_cores_at_1x;
        res.ratio = last_pass.unwrap_or(0.0) / res.anchor_cpu_ceiling_speed;
    }
    res.met = last_pass.is_some_and(|s| s >= GOAL_SPEED);
    log(format!(
        "speed: highest passing {:?}x (first failure {:?}x); CPU ceiling from 1x {:.0}x; goal {GOAL_SPEED}x",
        res.max_speed, res.first_failure, res.anchor_cpu_ceiling_speed
    ));
    res
}

#[derive(Clone, Debug, Default, Serialize, Deserialize)]
struct ScaleResult {
    runs: Vec<MovingRun>,
    largest: Option<usize>,
    first_failure: Option<usize>,
    largest_sum_max_rss_kb: u64,
    largest_sum_pss_kb: u64,
    largest_shm_alloc_bytes: u64,
    largest_shm_apparent_bytes: u64,
    largest_membership_agreed_sim_s: Option<f64>,
    anchor_rss_kb_per_module_at_16: f64,
    rss_kb_per_module_at_largest: f64,
    memory_ratio: f64,
    goal: usize,
    met: bool,
}

fn bench_scale(root: &Path, chains: &[String]) -> ScaleResult {
    let mut res = ScaleResult {
        goal: GOAL_MODULES,
        ..Default::default()
    };
    let sim_for = |n: usize| 10.0 + n as f64 / 16.0;
    let mut last_pass: Option<usize> = None;
    let per_module = |r: &MovingRun| {
        (r.sum_max_rss_kb as f64 + r.shm_alloc_bytes_max as f64 / 1024.0) / r.modules as f64
    };
    // Every size is run (a table per N, not only the largest that passes): `N` or `NxS`.
    for spec in chains {
        let (n, segments) = match spec.split_once('x') {
            Some((n, s)) => (n.parse().unwrap_or(0), s.parse().unwrap_or(1)),
            None => (spec.parse().unwrap_or(0), 1usize),
        };
        let modules: usize = n * segments;
        if modules == 0 {
            log(format!("scale: '{spec}' is not N or NxS; skipped"));
            continue;
        }
        let r = moving_run(
            root,
            &format!("chain-{spec}"),
            &format!("chain:{spec}"),
            modules,
            1.0,
            sim_for(n),
        );
        let pass = r.pass;
        if modules == 16 {
            res.anchor_rss_kb_per_module_at_16 = per_module(&r);
        }
        res.runs.push(r);
        if pass && segments == 1 {
            last_pass = last_pass.max(Some(modules));
        } else if !pass && res.first_failure.is_none() {
            res.first_failure = Some(modules);
        }
    }
    res.largest = last_pass;
    if let Some(best) = last_pass.and_then(|n| res.runs.iter().find(|r| r.modules == n && r.pass)) {
        res.largest_sum_max_rss_kb = best.sum_max_rss_kb;
        res.largest_sum_pss_kb = best.sum_pss_kb;
        res.largest_shm_alloc_bytes = best.shm_alloc_bytes_max;
        res.largest_shm_apparent_bytes = best.shm_apparent_bytes_max;
        res.largest_membership_agreed_sim_s = best.membership_agreed_sim_s;
        res.rss_kb_per_module_at_largest = per_module(best);
        if res.anchor_rss_kb_per_module_at_16 > 0.0 {
            res.memory_ratio =
                res.rss_kb_per_module_at_largest / res.anchor_rss_kb_per_module_at_16;
        }
    }
    res.met = last_pass.is_some_and(|n| n >= GOAL_MODULES);
    log(format!(
        "scale: largest passing chain {:?} (first failure {:?}); goal {GOAL_MODULES}",
        res.largest, res.first_failure
    ));
    res
}

// ---------------------------------------------------------------------------------------------
// Results

#[derive(Clone, Debug, Default, Serialize, Deserialize)]
struct Results {
    #[serde(default)]
    machine: BTreeMap<String, String>,
    #[serde(default)]
    command: String,
    #[serde(default)]
    cpu: Option<CpuResult>,
    #[serde(default)]
    speed: Option<SpeedResult>,
    #[serde(default)]
    scale: Option<ScaleResult>,
    #[serde(default)]
    wake: Option<WakeResult>,
    #[serde(default)]
    errors: Vec<String>,
}

fn machine() -> BTreeMap<String, String> {
    let mut m = BTreeMap::new();
    let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    if let Some(model) = cpuinfo.lines().find_map(|l| l.strip_prefix("model name")) {
        m.insert(
            "cpu".into(),
            model.trim_start_matches([' ', '\t', ':']).to_string(),
        );
    }
    m.insert(
        "cores".into(),
        std::thread::available_parallelism()
            .map(|n| n.get().to_string())
            .unwrap_or_default(),
    );
    if let Ok(k) = std::fs::read_to_string("/proc/sys/kernel/osrelease") {
        m.insert("kernel".into(), k.trim().to_string());
    }
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    m.insert("unix_time".into(), secs.to_string());
    m
}

fn yes(b: bool) -> &'static str {
    if b { "yes" } else { "**no**" }
}

fn markdown(r: &Results) -> String {
    let mut s = String::new();
    s.push_str("# Swarm benchmarks 3-5 of issue 2\n\n");
    s.push_str(&format!(
        "Command: `{}`. Machine: {}.\n\n",
        r.command,
        r.machine
            .iter()
            .map(|(k, v)| format!("{k} {v}"))
            .collect::<Vec<_>>()
            .join(", ")
    ));
    s.push_str("| figure | measured | anchor | ratio | goal | met? |\n|---|---|---|---|---|---|\n");
    if let Some(w) = &r.wake {
        s.push_str(&format!(
            "| 6. CPU of one wake-up of a moving module, quadruped16 at 1x, {:.0} s window | {:.1} us ({:.1} wake-ups/s each) | 16 bare 60 Hz timerfd + epoll_wait tickers: {:.1} us ({:.1}/s each) | {:.2}x | - | - |\n",
            w.window_wall_s, w.module_us_per_wakeup, w.module_wakeups_per_s, w.anchor_us_per_wakeup, w.anchor_wakeups_per_s, w.ratio
        ));
    }
    if let Some(c) = &r.cpu {
        s.push_str(&format!(
            "| 3. idle CPU, quadruped16 at 1x, steady {:.0} s window, processes.json summed | {:.3}% of one core | 16 processes in a 1 Hz sleep loop: {:.4}% | {:.0}x | <= {}% | {} |\n",
            c.window_wall_s, c.swarm_pct, c.anchor_pct, c.ratio, c.goal_pct, yes(c.met)
        ));
        s.push_str(&format!(
            "| 3a. same with the launcher process | {:.3}% | (launcher alone {:.3}%) | {:.0}x | - | - |\n",
            c.swarm_with_launcher_pct,
            c.launcher_pct,
            c.swarm_with_launcher_pct / c.anchor_pct.max(1e-9)
        ));
        s.push_str(&format!(
            "| 3b. whole run incl. start-up (summary total_cpu_seconds {:.3} s / {:.1} s wall) | {:.3}% | same anchor | {:.0}x | - | - |\n",
            c.summary_total_cpu_seconds,
            c.summary_wall_seconds,
            c.summary_pct_with_startup,
            c.summary_pct_with_startup / c.anchor_pct.max(1e-9)
        ));
    }
    if let Some(sp) = &r.speed {
        s.push_str(&format!(
            "| 4. highest --speed, quadruped16 servos moving, < 1% ticks missed | {} (first failure {}) | CPU-bound ceiling from 1x ({:.3} cores): {:.0}x | {:.2} | >= {}x | {} |\n",
            sp.max_speed.map(|v| format!("{v}x")).unwrap_or("none".into()),
            sp.first_failure.map(|v| format!("{v}x")).unwrap_or("none up to the last tried".into()),
            sp.anchor_cores_at_1x,
            sp.anchor_cpu_ceiling_speed,
            sp.ratio,
            sp.goal,
            yes(sp.met)
        ));
    }
    if let Some(sc) = &r.scale {
        s.push_str(&format!(
            "| 5. largest chain:N at 1x, servos moving, < 1% ticks missed, membership agreed | {} (first failure {}) | - | {} | >= {} | {} |\n",
            sc.largest.map(|v| v.to_string()).unwrap_or("none".into()),
            sc.first_failure.map(|v| v.to_string()).unwrap_or("none up to the last tried".into()),
            sc.largest.map(|n| format!("{:.2} of goal", n as f64 / sc.goal as f64)).unwrap_or("-".into()),
            sc.goal,
            yes(sc.met)
        ));
        s.push_str(&format!(
            "| 5a. memory of that chain: sum max_rss_kb + /dev/shm | {:.0} MiB RSS + {:.0} MiB shm ({:.0} MiB apparent); PSS {:.0} MiB | chain:16 per module: {:.0} KiB | {:.2} per module | - | - |\n",
            sc.largest_sum_max_rss_kb as f64 / 1024.0,
            sc.largest_shm_alloc_bytes as f64 / 1048576.0,
            sc.largest_shm_apparent_bytes as f64 / 1048576.0,
            sc.largest_sum_pss_kb as f64 / 1024.0,
            sc.anchor_rss_kb_per_module_at_16,
            sc.memory_ratio
        ));
    }
    if let Some(c) = &r.cpu {
        s.push_str("\n## Idle CPU by role (steady window)\n\n| role | processes | CPU % of one core | wake-ups/s each | involuntary/s each |\n|---|---|---|---|---|\n");
        for role in &c.per_role {
            s.push_str(&format!(
                "| {} | {} | {:.3} | {:.1} | {:.1} |\n",
                role.role,
                role.processes,
                role.cpu_pct,
                role.wakeups_per_s_per_process,
                role.involuntary_per_s_per_process
            ));
        }
        s.push_str(&format!(
            "| anchor (1 Hz sleepers) | {} | {:.4} | {:.1} | - |\n\nutime+stime figure: {:.3}% (10 ms tick resolution). Other load on the machine during the window: {:.2} cores. Leftovers clean: {}.\n",
            c.anchor_processes,
            c.anchor_pct,
            c.anchor_wakeups_per_s_per_process,
            c.swarm_pct_ticks,
            c.other_load_cores,
            c.leftovers.clean()
        ));
    }
    let runs: Vec<&MovingRun> = r
        .speed
        .iter()
        .flat_map(|x| &x.runs)
        .chain(r.scale.iter().flat_map(|x| &x.runs))
        .collect();
    if !runs.is_empty() {
        s.push_str("\n## Runs with moving servos\n\n| scenario | speed | sim s | wall s | ticks | missed | missed % | steady missed % | ticks/s per module | hearing all at end | cores used | other load cores | rx dropped | sum RSS MiB | sum PSS MiB | shm MiB (files) | membership agreed s | result |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n");
        for m in runs {
            s.push_str(&format!(
                "| {} | {} | {:.1} | {:.1} | {} | {} | {:.3} | {} | {:.1} | {}/{} | {:.2} | {:.2} | {} | {:.0} | {:.0} | {:.0} ({}) | {} | {} |\n",
                m.scenario,
                m.speed,
                m.sim_s,
                m.wall_s,
                m.servo_ticks,
                m.servo_ticks_missed,
                m.missed_ratio * 100.0,
                m.steady_missed_ratio.map(|x| format!("{:.3}", x * 100.0)).unwrap_or("-".into()),
                m.tick_coverage_hz,
                m.hearing_all_at_end,
                m.modules,
                m.cores_used,
                m.other_load_cores,
                m.rx_dropped,
                m.sum_max_rss_kb as f64 / 1024.0,
                m.sum_pss_kb as f64 / 1024.0,
                m.shm_alloc_bytes_max as f64 / 1048576.0,
                m.shm_files_max,
                m.membership_agreed_sim_s.map(|t| format!("{t:.2}")).unwrap_or("never".into()),
                if m.pass { "pass".to_string() } else { format!("fail: {}", m.why) }
            ));
        }
    }
    if !r.errors.is_empty() {
        s.push_str("\n## Errors\n\n");
        for e in &r.errors {
            s.push_str(&format!("- {e}\n"));
        }
    }
    s
}

fn main() {
    if std::env::var_os(SLEEPER_ENV).is_some() {
        shell::die_with_parent();
        sleeper();
    }
    if std::env::var_os(TICKER_ENV).is_some() {
        shell::die_with_parent();
        ticker();
    }
    let args: Vec<String> = std::env::args().skip(1).collect();
    let positional: Vec<&str> = args
        .iter()
        .map(String::as_str)
        .filter(|a| ["cpu", "speed", "scale", "wake"].contains(a))
        .collect();
    let selected: Vec<String> = if !positional.is_empty() {
        positional.iter().map(|s| s.to_string()).collect()
    } else if let Ok(v) = std::env::var("CKBOT_BENCH") {
        v.split(',')
            .map(|s| s.trim().to_string())
            .filter(|s| !s.is_empty())
            .collect()
    } else if args.iter().any(|a| a == "--bench") {
        vec!["cpu".into(), "wake".into(), "speed".into(), "scale".into()]
    } else {
        eprintln!(
            "swarm bench: not run as a benchmark (use `cargo bench -p launch --bench swarm`)"
        );
        return;
    };
    let root = std::env::temp_dir().join(format!("ckbot-swarm-{}", std::process::id()));
    std::fs::create_dir_all(&root).expect("creating the temporary folder");
    log(format!(
        "benchmarks {selected:?}; run folders under {}",
        root.display()
    ));
    let results_dir = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("benches")
        .join("results");
    let json_path = results_dir.join("swarm.json");
    let mut results: Results = std::fs::read(&json_path)
        .ok()
        .and_then(|b| serde_json::from_slice(&b).ok())
        .unwrap_or_default();
    results.machine = machine();
    results.command = "cargo bench -p launch --bench swarm".into();
    results.errors.clear();
    let started = Instant::now();
    for which in &selected {
        match which.as_str() {
            "cpu" => {
                let window = std::env::var("CKBOT_BENCH_CPU_WINDOW")
                    .ok()
                    .and_then(|v| v.parse().ok())
                    .unwrap_or(30.0);
                match bench_cpu(&root, window) {
                    Ok(c) => results.cpu = Some(c),
                    Err(e) => {
                        log(format!("cpu: {e}"));
                        results.errors.push(e);
                    }
                }
            }
            "speed" => {
                let speeds = env_list(
                    "CKBOT_BENCH_SPEEDS",
                    &[1.0, 10.0, 20.0, 30.0, 50.0, 75.0, 100.0],
                );
                results.speed = Some(bench_speed(&root, &speeds));
            }
            "scale" => {
                let chains = env_list(
                    "CKBOT_BENCH_CHAINS",
                    &["16", "64", "128", "192", "256", "128x2", "256x2"].map(String::from),
                );
                results.scale = Some(bench_scale(&root, &chains));
            }
            "wake" => match bench_wake(&root, 8.0) {
                Ok(w) => results.wake = Some(w),
                Err(e) => {
                    log(format!("wake: {e}"));
                    results.errors.push(e);
                }
            },
            other => log(format!(
                "unknown benchmark '{other}' (known: cpu, wake, speed, scale)"
            )),
        }
    }
    std::fs::create_dir_all(&results_dir).expect("creating benches/results");
    if let Some(scale) = &results.scale {
        std::fs::write(results_dir.join("swarm-scale.svg"), scale_svg(scale))
            .expect("writing swarm-scale.svg");
    }
    std::fs::write(
        &json_path,
        serde_json::to_vec_pretty(&results).expect("serialising results"),
    )
    .expect("writing swarm.json");
    std::fs::write(results_dir.join("swarm.md"), markdown(&results)).expect("writing swarm.md");
    if std::env::var_os("CKBOT_BENCH_KEEP").is_some() {
        log(format!("kept run folders in {}", root.display()));
    } else {
        let _ = std::fs::remove_dir_all(&root);
    }
    log(format!(
        "done in {:.0} s; wrote {} and swarm.md",
        started.elapsed().as_secs_f64(),
        json_path.display()
    ));
    eprintln!("{}", markdown(&results));
}

/// The scale runs as one picture: per size, bars of cores used (of 2), missed servo ticks in
/// per mille and PSS per module in MiB, each on the same 0..max axis of its own panel.
fn scale_svg(scale: &ScaleResult) -> String {
    use std::fmt::Write as _;
    let runs = &scale.runs;
    type Panel<'a> = (&'a str, Box<dyn Fn(&MovingRun) -> f64>, &'a str);
    let panels: [Panel; 3] = [
        (
            "cores used (machine has 2)",
            Box::new(|r| r.cores_used),
            "#3b6ea8",
        ),
        (
            "missed servo ticks, per mille (limit 10)",
            Box::new(|r| r.missed_ratio * 1000.0),
            "#c0504d",
        ),
        (
            "PSS per module, MiB",
            Box::new(|r| r.sum_pss_kb as f64 / 1024.0 / r.modules.max(1) as f64),
            "#4f8f4f",
        ),
    ];
    let (w, ph, left) = (760.0, 150.0, 150.0);
    let h = 40.0 + ph * panels.len() as f64 + 30.0;
    let mut svg = String::new();
    let _ = write!(
        svg,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" font-family="sans-serif" font-size="12">"#
    );
    let _ = write!(
        svg,
        r#"<rect width="100%" height="100%" fill="white"/><text x="10" y="22" font-size="15">ckbot swarm scale: chain:N at 1x, servos swinging (cargo bench -p launch --bench swarm -- scale)</text>"#
    );
    let slot = (w - left - 20.0) / runs.len().max(1) as f64;
    for (k, (title, value, colour)) in panels.iter().enumerate() {
        let top = 40.0 + ph * k as f64;
        let max = runs.iter().map(value).fold(0.0f64, f64::max).max(1e-9) * 1.15;
        let _ = write!(svg, r#"<text x="10" y="{}">{title}</text>"#, top + 20.0);
        let base = top + ph - 25.0;
        let _ = write!(
            svg,
            r##"<line x1="{left}" y1="{base}" x2="{}" y2="{base}" stroke="#888"/>"##,
            w - 20.0
        );
        for (i, r) in runs.iter().enumerate() {
            let v = value(r);
            let bh = (ph - 45.0) * v / max;
            let x = left + slot * i as f64 + slot * 0.2;
            let _ = write!(
                svg,
                r#"<rect x="{x:.1}" y="{:.1}" width="{:.1}" height="{bh:.1}" fill="{colour}"/>"#,
                base - bh,
                slot * 0.6
            );
            let _ = write!(
                svg,
                r#"<text x="{:.1}" y="{:.1}" text-anchor="middle">{v:.2}</text>"#,
                x + slot * 0.3,
                base - bh - 3.0
            );
            let _ = write!(
                svg,
                r#"<text x="{:.1}" y="{:.1}" text-anchor="middle">{}{}</text>"#,
                x + slot * 0.3,
                base + 14.0,
                r.scenario,
                if r.pass { "" } else { " (fail)" }
            );
        }
    }
    svg.push_str("</svg>\n");
    svg
}
