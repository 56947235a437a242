//! `ckbot launch`: the command line of a run. It resolves and checks the scenario (with `--at`
//! and the robot options), makes the run folder and hands the run to the
//! [`crate::supervisor`], which starts, drives and stops the processes; at the end it writes
//! `summary.json` and prints the report (or the summary as JSON).

use std::io::{IsTerminal, Write as _};
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::Context as _;
use clap::Args;

use bus::wire::Timing;
use scenarios::{Action, Scenario, Target};

use crate::supervisor::{Supervisor, install_stop_handlers, print_report, unwritten_lines};
use crate::{EXIT_BAD_INPUT, EXIT_RUN_FAILED};

#[derive(Args, Debug, Clone)]
pub struct LaunchArgs {
    /// Scenario name (scenarios/<name>.toml), a path to a .toml file, or chain:N.
    pub scenario: String,
    /// Sim seconds per wall second.
    #[arg(long)]
    pub speed: Option<f64>,
    /// Sim seconds to run (default: the scenario's duration).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Seed for every random choice of the run (targets like `random`).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Run folder (default runs/<utc-timestamp>-<scenario>/). It must be new or empty, unless
    /// --replace; a folder another launch is running in is always refused (it is locked).
    #[arg(long)]
    pub run_dir: Option<PathBuf>,
    /// Empty the --run-dir folder first if it holds a finished run (its logs, bus recordings,
    /// stats and summary are deleted). Without it a launch refuses a non-empty folder.
    #[arg(long)]
    pub replace: bool,
    /// Timeline entry T:ACTION[:ARG...] (T in sim seconds), repeatable; e.g. 8:kill:coordinator,
    /// 9:ir-break:0x15, 20:heal, and on a self-reassembly run 5:kick:0.5, 6:undock:left,
    /// 7:restart:cluster:1.
    #[arg(long = "at", value_name = "T:ACTION[:ARG...]")]
    pub at: Vec<String>,
    /// Leave out the scenario's own timeline (quadruped16's walk, turn and stop broadcasts,
    /// sae3's kick); the --at entries still play.
    #[arg(long)]
    pub no_timeline: bool,
    /// CAN bit timing of the wires: ideal (instant) or real (250 kbit/s).
    #[arg(long, value_enum)]
    pub can_timing: Option<crate::args::TimingArg>,
    /// Print the summary as one JSON object on stdout and nothing else.
    #[arg(long)]
    pub json: bool,
    /// Log level of every process (error, warn, info, debug, trace, or a RUST_LOG filter);
    /// default: RUST_LOG, else info. `debug` records a span per state machine step.
    #[arg(long)]
    pub log_level: Option<String>,
    /// With the scenario name `recognize`: the .ckbot file whose shape the modules are
    /// placed in (node ids at random from --seed).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Robot scenarios: the folder of .ckbot files to recognise against (default: the
    /// scenario's, else the recognition crate's library).
    #[arg(long)]
    pub library: Option<PathBuf>,
    /// Robot scenarios: recognition method.
    #[arg(long, value_enum)]
    pub method: Option<crate::args::MethodArg>,
    /// Robot scenarios: library gait number started after a match.
    #[arg(long)]
    pub gait: Option<u32>,
    /// Robot scenarios: discovery order.
    #[arg(long, value_enum)]
    pub discovery: Option<crate::args::PlanArg>,
    /// Robot scenarios: module processes in the pool (at least the largest shape).
    #[arg(long)]
    pub modules: Option<usize>,
    /// Emulate a run across N hosts on this machine: each host its own iceoryx2 instance and
    /// bridge, Zenoh over 127.0.0.1 between them; the modules split across the hosts in
    /// scenario order (needs a ckbot built with `--features hosts`).
    #[arg(long, default_value_t = 1)]
    pub hosts: u8,
    /// With --hosts: the host the wires run on (default 0, beside the world and the launcher).
    #[arg(long, default_value_t = 0)]
    pub wire_host: u8,
    /// With --hosts: hosts 1 and up are machines of their own: wait for their agents to
    /// connect at ADDR (`ip:port`; each runs `ckbot host --connect <this machine>:<port>
    /// --host K`) instead of emulating them here.
    #[arg(long, value_name = "ADDR")]
    pub agents_at: Option<String>,
    /// With --agents-at: how long to wait for every agent, seconds.
    #[arg(long, default_value_t = 300.0)]
    pub agents_wait: f64,
}

/// Points stdout and stderr at `/dev/null` where they are a terminal (files and pipes still
/// get the report).
fn silence_stdio() {
    if let Ok(null) = std::fs::OpenOptions::new().write(true).open("/dev/null") {
        use std::os::fd::AsRawFd;
        for (fd, tty) in [
            (libc::STDOUT_FILENO, std::io::stdout().is_terminal()),
            (libc::STDERR_FILENO, std::io::stderr().is_terminal()),
        ] {
            if tty {
                // SAFETY: dup2 onto a standard descriptor; `null` stays valid during the call.
                unsafe { libc::dup2(null.as_raw_fd(), fd) };
            }
        }
    }
}

/// The lock file in a run folder: a launch holds an exclusive `flock` on it for its whole life
/// (the kernel drops it when the launcher dies, however it dies), and writes its pid in it.
pub const LOCK_FILE: &str = "launch.lock";

/// Entries that show a folder holds a run, beside the launcher's own lock file (what `--replace`
/// may delete).
const RUN_MARKERS: [&str; 3] = ["processes.json", "summary.json", "clock.json"];

/// Whether `dir` holds a run a launcher made: its lock file and one of the run's files. A file
/// named `summary.json` alone (a project folder of the user's) is not enough for `--replace` to
/// delete the folder's contents.
fn holds_run(dir: &Path) -> bool {
    dir.join(LOCK_FILE).is_file() && RUN_MARKERS.iter().any(|m| dir.join(m).exists())
}

/// What a run folder holds, as the `--replace` refusal says it.
fn run_markers() -> String {
    format!("{LOCK_FILE} and one of {}", RUN_MARKERS.join(", "))
}

/// Makes the run folder ready for a new run and locks it, or says why not (a message naming
/// the flag and the folder, for exit 2). The default folder is `runs/<stamp>-<scenario>`, with
/// `-2`, `-3` ... when two launches start in one second.
fn claim_run_dir(
    explicit: Option<&Path>,
    scenario: &str,
    replace: bool,
) -> Result<(PathBuf, std::fs::File), String> {
    let dir = match explicit {
        Some(d) => d.to_path_buf(),
        None => {
            let base = PathBuf::from("runs").join(format!("{}-{scenario}", utc_stamp()));
            (1..1000)
                .map(|i| match i {
                    1 => base.clone(),
                    i => PathBuf::from(format!("{}-{i}", base.display())),
                })
                .find(|d| !d.exists())
                .unwrap_or(base)
        }
    };
    let flag = match explicit {
        Some(_) => format!("--run-dir {}", dir.display()),
        None => format!("run folder {}", dir.display()),
    };
    // A folder that is neither new, empty nor a run's is refused before anything is written
    // into it (not even the lock file): it is somebody's own folder.
    let foreign = |entries: &[String]| !entries.is_empty() && !holds_run(&dir);
    let listed = |dir: &Path| -> Result<Vec<String>, String> {
        let mut entries: Vec<String> = std::fs::read_dir(dir)
            .map_err(|e| format!("{flag}: cannot read it: {e}"))?
            .flatten()
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| n != LOCK_FILE)
            .collect();
        entries.sort();
        Ok(entries)
    };
    if dir.is_dir() {
        let entries = listed(&dir)?;
        if foreign(&entries) {
            return Err(if replace {
                format!(
                    "{flag}: --replace empties only a folder that holds a run ({}); this one holds {}",
                    run_markers(),
                    shorten(&entries)
                )
            } else {
                format!(
                    "{flag}: the folder is not empty (it holds {}); a run folder must be new or empty, so the runs' clocks, logs and recordings never mix: give a new --run-dir",
                    shorten(&entries)
                )
            });
        }
    }
    std::fs::create_dir_all(&dir).map_err(|e| format!("{flag}: cannot create it: {e}"))?;
    let lock_path = dir.join(LOCK_FILE);
    let mut lock = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(&lock_path)
        .map_err(|e| format!("{flag}: cannot open {}: {e}", lock_path.display()))?;
    use std::os::fd::AsRawFd;
    // SAFETY: flock on a descriptor we own; the lock lives as long as the returned File.
    if unsafe { libc::flock(lock.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } != 0 {
        let holder = std::fs::read_to_string(&lock_path).unwrap_or_default();
        let holder = holder.trim();
        return Err(format!(
            "{flag}: another launch is running in this folder{}; give another --run-dir",
            if holder.is_empty() {
                String::new()
            } else {
                format!(" (launcher pid {holder})")
            }
        ));
    }
    let entries = listed(&dir)?;
    if !entries.is_empty() {
        if !replace {
            return Err(format!(
                "{flag}: the folder is not empty (it holds {}); a run folder must be new or empty, so the runs' clocks, logs and recordings never mix: give a new --run-dir, or --replace to delete what it holds",
                shorten(&entries)
            ));
        }
        if !holds_run(&dir) {
            return Err(format!(
                "{flag}: --replace empties only a folder that holds a run ({}); this one holds {}",
                run_markers(),
                shorten(&entries)
            ));
        }
        for name in &entries {
            let p = dir.join(name);
            let removed = if p.is_dir() && !p.is_symlink() {
                std::fs::remove_dir_all(&p)
            } else {
                std::fs::remove_file(&p)
            };
            removed.map_err(|e| format!("{flag}: --replace cannot delete {}: {e}", p.display()))?;
        }
    }
    use std::io::Seek;
    let _ = lock.set_len(0);
    let _ = lock.seek(std::io::SeekFrom::Start(0));
    let _ = write!(lock, "{}", std::process::id());
    Ok((dir, lock))
}

/// Up to four names of a folder's entries, for an error message.
fn shorten(entries: &[String]) -> String {
    let mut s = entries
        .iter()
        .take(4)
        .cloned()
        .collect::<Vec<_>>()
        .join(", ");
    if entries.len() > 4 {
        s.push_str(&format!(" and {} more", entries.len() - 4));
    }
    s
}

/// Checks a `--log-level`: a level word, or a filter of `target=level` directives. (A filter
/// the logging crate cannot read would silently turn every process's logging off.)
fn check_log_level(spec: &str) -> Result<(), String> {
    const LEVELS: [&str; 6] = ["off", "error", "warn", "info", "debug", "trace"];
    let level = |w: &str| LEVELS.contains(&w.to_ascii_lowercase().as_str());
    let target = |t: &str| {
        !t.is_empty()
            && t.split("::").all(|part| {
                !part.is_empty()
                    && part
                        .chars()
                        .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
            })
    };
    let bad = spec
        .split(',')
        .map(str::trim)
        .find(|d| match d.split_once('=') {
            None => !level(d),
            Some((t, l)) => !(target(t) && level(l)),
        });
    match bad {
        Some(d) => Err(format!(
            "--log-level '{spec}': '{d}' is neither a level ({}) nor target=level (e.g. module_actor=debug,info)",
            LEVELS.join(", ")
        )),
        None => Ok(()),
    }
}

fn utc_stamp() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    let mut tm: libc::tm = unsafe { std::mem::zeroed() };
    let t = secs as libc::time_t;
    // SAFETY: gmtime_r writes into our tm.
    unsafe { libc::gmtime_r(&t, &mut tm) };
    format!(
        "{:04}{:02}{:02}T{:02}{:02}{:02}Z",
        tm.tm_year + 1900,
        tm.tm_mon + 1,
        tm.tm_mday,
        tm.tm_hour,
        tm.tm_min,
        tm.tm_sec
    )
}

fn bad_input(msg: impl std::fmt::Display) -> anyhow::Result<i32> {
    eprintln!("ckbot launch: {msg}");
    Ok(EXIT_BAD_INPUT as i32)
}

/// Runs `ckbot launch`; returns the exit code.
pub fn launch(args: &LaunchArgs) -> anyhow::Result<i32> {
    // `recognize --config F.ckbot`: a robot straight from any .ckbot file.
    let resolved = match (args.scenario.as_str(), &args.config) {
        ("recognize", Some(f)) => match f.canonicalize() {
            Ok(abs) if abs.extension().is_some_and(|x| x == "ckbot") => {
                Scenario::resolve(&abs.display().to_string())
            }
            Ok(_) => {
                return bad_input(format!("--config {}: not a .ckbot file", f.display()));
            }
            Err(e) => return bad_input(format!("--config {}: {e}", f.display())),
        },
        ("recognize", None) => {
            return bad_input(
                "recognize needs --config <file.ckbot> (e.g. ckbot launch recognize --config recognition/library/Tee.ckbot)",
            );
        }
        (_, Some(_)) => {
            return bad_input(format!(
                "--config goes with the scenario name recognize, not '{}'",
                args.scenario
            ));
        }
        (arg, None) => Scenario::resolve(arg),
    };
    let mut scenario = match resolved {
        Ok(s) => s,
        Err(e) => return bad_input(e),
    };
    if args.no_timeline {
        scenario.timeline.clear();
    }
    if args.agents_at.is_some() && args.hosts < 2 {
        return bad_input("--agents-at: give --hosts N (2 or more) for the agents to serve");
    }
    let plan = if args.hosts == 1 && args.wire_host == 0 {
        crate::hosts::HostPlan::single()
    } else if !crate::hosts::BUILT_WITH_HOSTS {
        return bad_input(format!(
            "--hosts {}: {}",
            args.hosts,
            crate::hosts::NOT_BUILT
        ));
    } else {
        let modules: Vec<bus::ModuleAddr> = scenario.modules.iter().map(|m| m.addr()).collect();
        // Machines of their own say where their bridges listen when their agents connect.
        let endpoints = if args.agents_at.is_some() {
            Vec::new()
        } else {
            crate::hosts::loopback_endpoints(args.hosts.min(crate::hosts::MAX_HOSTS))
                .context("picking loopback ports for the bridges")?
        };
        match crate::hosts::HostPlan::split(&modules, args.hosts, args.wire_host, endpoints) {
            Ok(p) => p,
            Err(e) => return bad_input(e),
        }
    };
    // Taken now, so a port in use fails the launch before anything starts.
    let agents_listener = match &args.agents_at {
        None => None,
        Some(addr) => match std::net::TcpListener::bind(addr.as_str()) {
            Ok(l) => Some(l),
            Err(e) => return bad_input(format!("--agents-at {addr}: {e}")),
        },
    };
    for at in &args.at {
        match scenarios::parse_at(at) {
            Ok(a) => scenario.timeline.push(a),
            Err(e) => return bad_input(format!("--at {at}: {e}")),
        }
    }
    scenario.timeline.sort_by(|a, b| a.t.total_cmp(&b.t));
    let library = match &args.library {
        Some(l) => match l.canonicalize() {
            Ok(p) => Some(p),
            Err(e) => return bad_input(format!("--library {}: {e}", l.display())),
        },
        None => None,
    };
    let opts = scenarios::RobotOptions {
        library,
        modules: args.modules,
        method: args.method.map(Into::into),
        gait: args.gait,
        discovery: args.discovery.map(Into::into),
    };
    // Place the robot for this run's seed (and check reconfigurations of --at too).
    if let Err(e) = scenario.configure_robot(&opts, args.seed) {
        return bad_input(e);
    }
    let ids: Vec<bus::ModuleAddr> = scenario.module_ids();
    let segments = scenario.segments();
    for a in &scenario.timeline {
        if let Action::Cut {
            segment,
            a: ga,
            b: gb,
        } = &a.action
        {
            if !segments.contains(segment) {
                return bad_input(format!(
                    "timeline '{}': segment {segment} is not in scenario {} (segments {segments:?})",
                    a.text, scenario.name
                ));
            }
            let on_segment = |n: &u8| {
                scenario
                    .modules
                    .iter()
                    .any(|m| m.id == *n && m.segment == *segment)
            };
            if let Some(n) = ga.iter().chain(gb).find(|n| !on_segment(n)) {
                return bad_input(format!(
                    "timeline '{}': node {n:#04x} is not a module of segment {segment} in scenario {}",
                    a.text, scenario.name
                ));
            }
        }
        // The self-reassembly clusters (each with its controller and camera), if any.
        let clusters: Vec<u8> = scenario
            .sae
            .iter()
            .flat_map(|s| s.clusters.iter().map(|c| c.index))
            .collect();
        let floor_fault = match &a.action {
            Action::Kick { .. } if clusters.is_empty() => Some("has no [[cluster]] tables"),
            Action::Sae(
                bus::sae::SaeFault::CameraBlind(c)
                | bus::sae::SaeFault::LedDead(c)
                | bus::sae::SaeFault::Undock(c),
            ) if !clusters.contains(c) => Some("has no such cluster"),
            _ => None,
        };
        if let Some(why) = floor_fault {
            return bad_input(format!(
                "timeline '{}': scenario {} {why} (a self-reassembly action)",
                a.text, scenario.name
            ));
        }
        let Some(target) = a.action.target() else {
            continue;
        };
        let ok = match target {
            Target::Node(n) => scenarios::action::named_among(ids.iter().copied(), *n).is_some(),
            Target::Virtual(v) => (*v as usize) <= ids.len(),
            Target::Wire(s) => segments.contains(s),
            // One controller per robot scenario, cluster 0; one per self-reassembly cluster.
            Target::Submodule(c) => (scenario.robot.is_some() && *c == 0) || clusters.contains(c),
            Target::Camera(c) => clusters.contains(c),
            Target::Cluster(c) => segments.contains(c),
            _ => true,
        };
        if !ok {
            return bad_input(format!(
                "timeline '{}': target {target} is not in scenario {}",
                a.text, scenario.name
            ));
        }
        if matches!(
            (&a.action, target),
            (
                Action::Servo { .. },
                Target::Wire(_) | Target::World | Target::Submodule(_) | Target::Camera(_)
            )
        ) || (a.action.module_only()
            && matches!(
                target,
                Target::Wire(_) | Target::World | Target::Submodule(_) | Target::Camera(_)
            ))
        {
            return bad_input(format!(
                "timeline '{}': {} goes to modules",
                a.text,
                a.action.name()
            ));
        }
    }
    let speed = args.speed.unwrap_or(scenario.speed);
    if !(speed.is_finite() && speed > 0.0) {
        return bad_input(format!("--speed {speed}: must be a positive number"));
    }
    if speed > scenarios::MAX_SPEED {
        return bad_input(format!(
            "--speed {speed}: {}",
            scenarios::speed_limit_message()
        ));
    }
    if let Some(level) = &args.log_level
        && let Err(e) = check_log_level(level)
    {
        return bad_input(e);
    }
    let duration = args.duration.unwrap_or(scenario.duration_s);
    if !(duration.is_finite() && duration > 0.0) {
        return bad_input(format!(
            "--duration {duration}: must be a positive number of sim seconds"
        ));
    }
    let timing: Timing = args
        .can_timing
        .map(Into::into)
        .unwrap_or(scenario.can_timing);
    // Held until the launcher exits: a second launch into this folder is refused meanwhile.
    let (run_dir, _lock) =
        match claim_run_dir(args.run_dir.as_deref(), &scenario.name, args.replace) {
            Ok(claimed) => claimed,
            Err(e) => return bad_input(e),
        };
    for sub in ["logs", "bus", "stats", "trace"] {
        std::fs::create_dir_all(run_dir.join(sub))
            .with_context(|| format!("creating {}", run_dir.join(sub).display()))?;
    }
    let run_dir = run_dir.canonicalize()?;
    // What SIGKILLed launchers left in shared memory goes before this run adds its own.
    let sweep = crate::shm::sweep_dead_runs();
    if !sweep.removed.is_empty() {
        for line in crate::cmd_clean::report(&sweep)
            .iter()
            .filter(|l| l.starts_with("removed"))
        {
            eprintln!("ckbot launch: {line}");
        }
    }
    let prefix =
        crate::shm::run_prefix(std::process::id(), (shell::monotonic_ns() & 0xffff) as u16);
    let quiet = args.json || !std::io::stderr().is_terminal();
    if let Some(level) = &args.log_level {
        // SAFETY: still single-threaded here (no child, no iceoryx2 node yet); the children
        // inherit the variable and read it in `bus::logfmt::filter_from_env`.
        unsafe { std::env::set_var("RUST_LOG", level) };
    }
    install_stop_handlers();
    let mut plan = plan;
    let connected = match &agents_listener {
        None => Vec::new(),
        Some(listener) => {
            let wait = Duration::from_secs_f64(args.agents_wait.max(0.0));
            let connected = crate::supervisor::accept_agents(
                listener, plan.hosts, &prefix, &run_dir, wait, args.json,
            )?;
            // Host 0's bridge listens on the launcher's address toward the agents.
            let ip = connected[0].local_ip;
            let port = std::net::TcpListener::bind((ip, 0))?.local_addr()?.port();
            plan.endpoints =
                std::iter::once(format!("tcp/{}", std::net::SocketAddr::new(ip, port)))
                    .chain(connected.iter().map(|a| a.bridge_at.clone()))
                    .collect();
            connected
        }
    };
    let hosts = crate::supervisor::Hosts {
        plan: &plan,
        connected,
    };
    let mut sup = Supervisor::new(
        &scenario, &run_dir, &prefix, speed, timing, args.seed, hosts,
    )?;
    let narration = crate::supervisor::Narration {
        story_on_stderr: args.json,
        status_line: !quiet,
    };
    let result = sup.run(duration, narration);
    let stopped_by = match &result {
        Ok(s) => s.clone(),
        Err(e) => format!("error: {e:#}"),
    };
    let sim_at_stop = sup.clock.now().as_secs_f64();
    sup.stop_all();
    let summary = sup.summarise(&scenario, sim_at_stop, timing.name(), stopped_by.clone());
    // A full disk costs the file, not the report: the summary still goes to stdout below.
    let summary_path = run_dir.join("summary.json");
    if let Err(e) = std::fs::write(&summary_path, serde_json::to_vec_pretty(&summary)?) {
        let _ = std::fs::remove_file(&summary_path);
        eprintln!(
            "ckbot launch: not written: {}: {e}; the summary is on stdout only",
            summary_path.display()
        );
    }
    if crate::supervisor::stop_signal() == libc::SIGHUP {
        // The terminal is gone (writing to it fails with EIO): what would go to it goes to
        // /dev/null instead of panicking; summary.json holds the report.
        silence_stdio();
    }
    if args.json {
        println!("{}", serde_json::to_string(&summary)?);
        // stdout holds the JSON alone; what the run could not record is said on stderr.
        for line in unwritten_lines(&summary) {
            eprintln!("ckbot launch: {line}");
        }
    } else {
        print_report(&summary);
    }
    result?;
    if let Some(why) = summary.membership_failure() {
        eprintln!("ckbot launch: {why} (see {}/logs)", run_dir.display());
        return Ok(EXIT_RUN_FAILED as i32);
    }
    if let Some(r) = summary
        .sae
        .as_ref()
        .filter(|r| r.outcome != sim::sae::Outcome::Reassembled)
    {
        eprintln!(
            "ckbot launch: the robot did not reassemble: {} (see summary.json sae, {}/logs)",
            serde_json::to_value(r.cause)
                .ok()
                .and_then(|v| v.as_str().map(String::from))
                .unwrap_or_else(|| "no cause".into()),
            run_dir.display()
        );
        return Ok(EXIT_RUN_FAILED as i32);
    }
    Ok(0)
}
