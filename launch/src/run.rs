//! `ckbot launch`: start a scenario as real processes, drive its timeline, stop it cleanly.
//!
//! Order of life: wires (one per CAN segment), then the world, then the modules, then (for a
//! robot placed by a `.ckbot` file) the submodule controller; stop in reverse order with
//! SIGTERM and, after a grace period, SIGKILL. Every child gets
//! `PR_SET_PDEATHSIG = SIGKILL`, so a SIGKILLed launcher takes its children with it. At the end
//! the run's `/dev/shm` files are removed and `summary.json` is written.

use std::collections::{BTreeMap, BTreeSet};
use std::io::{IsTerminal, Write};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicI32, Ordering};
use std::time::{Duration, Instant};

use anyhow::Context as _;
use clap::Args;

use bus::catalog::Message;
use bus::stats::ProcessStats;
use bus::wire::Timing;
use bus::{Body, FaultCmd, Origin, ProcessName};
use scenarios::action::{self, Effect, Signal, SwarmView, WireControl, WorldCommand};
use scenarios::{Action, RestartPolicy, Scenario, Supervision, Target, TimedAction};
use shell::transport::{self, Sender, Shape};
use shell::wire::WireSpec;
use shell::{Context, SimClock};

use crate::rundir::{ExitStatus, ProcessRow, ProcessState, ProcessesFile};
use crate::summary::{FaultRecord, ModuleSummary, ProcessSummary, Summary};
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
    /// Run folder (default runs/<utc-timestamp>-<scenario>/).
    #[arg(long)]
    pub run_dir: Option<PathBuf>,
    /// Timeline entry T:ACTION[:ARG...] (T in sim seconds), repeatable.
    #[arg(long = "at", value_name = "T:ACTION[:ARG...]")]
    pub at: Vec<String>,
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
}

static STOP_SIGNAL: AtomicI32 = AtomicI32::new(0);

extern "C" fn on_stop_signal(sig: libc::c_int) {
    STOP_SIGNAL.store(sig, Ordering::SeqCst);
}

fn install_stop_handlers() {
    // SAFETY: the handler only stores into an atomic, which is async-signal-safe.
    unsafe {
        libc::signal(
            libc::SIGINT,
            on_stop_signal as *const () as libc::sighandler_t,
        );
        libc::signal(
            libc::SIGTERM,
            on_stop_signal as *const () as libc::sighandler_t,
        );
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
enum Role {
    Wire,
    World,
    Module,
    Submodule,
}

impl Role {
    fn as_str(self) -> &'static str {
        match self {
            Role::Wire => "wire",
            Role::World => "world",
            Role::Module => "module",
            Role::Submodule => "submodule",
        }
    }
}

/// One supervised child.
struct Child {
    name: String,
    role: Role,
    node_id: Option<u8>,
    spec_json: String,
    pid: Option<u32>,
    restarts: u32,
    cpu_seconds: f64,
    max_rss_kb: u64,
    last_exit: ExitStatus,
    policy: RestartPolicy,
    /// Killed on purpose by the timeline or an operator's `kill` request (`ckbot top`'s `k`):
    /// not a failure, `on-failure` leaves it dead.
    held: bool,
    /// SIGSTOPped by the timeline.
    paused: bool,
    /// Sim time at which the supervisor starts it again (backoff).
    restart_at: Option<f64>,
    /// Sim times of the supervisor's restarts of it (restart intensity).
    restart_log: Vec<f64>,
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
    let ids: BTreeSet<u8> = scenario.module_ids().into_iter().collect();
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
        let Some(target) = a.action.target() else {
            continue;
        };
        let ok = match target {
            Target::Node(n) => ids.contains(n),
            Target::Virtual(v) => (*v as usize) <= ids.len(),
            Target::Wire(s) => segments.contains(s),
            // One controller per robot scenario, cluster 0.
            Target::Submodule(c) => scenario.robot.is_some() && *c == 0,
            _ => true,
        };
        if !ok {
            return bad_input(format!(
                "timeline '{}': target {target:?} is not in scenario {}",
                a.text, scenario.name
            ));
        }
        if matches!(
            (&a.action, target),
            (
                Action::Servo { .. },
                Target::Wire(_) | Target::World | Target::Submodule(_)
            )
        ) || (a.action.module_only()
            && matches!(
                target,
                Target::Wire(_) | Target::World | Target::Submodule(_)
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
    let run_dir = args.run_dir.clone().unwrap_or_else(|| {
        PathBuf::from("runs").join(format!("{}-{}", utc_stamp(), scenario.name))
    });
    for sub in ["logs", "bus", "stats", "trace"] {
        std::fs::create_dir_all(run_dir.join(sub))
            .with_context(|| format!("creating {}", run_dir.join(sub).display()))?;
    }
    let run_dir = run_dir.canonicalize()?;
    let prefix = format!(
        "ckb{:x}{:04x}_",
        std::process::id(),
        shell::monotonic_ns() & 0xffff
    );
    let quiet = args.json || !std::io::stderr().is_terminal();
    if let Some(level) = &args.log_level {
        // SAFETY: still single-threaded here (no child, no iceoryx2 node yet); the children
        // inherit the variable and read it in `bus::logfmt::filter_from_env`.
        unsafe { std::env::set_var("RUST_LOG", level) };
    }
    install_stop_handlers();
    let mut sup = Supervisor::new(&scenario, &run_dir, &prefix, speed, timing, args.seed)?;
    let result = sup.run(duration, quiet);
    let stopped_by = match &result {
        Ok(s) => s.clone(),
        Err(e) => format!("error: {e:#}"),
    };
    let sim_at_stop = sup.clock.now().as_secs_f64();
    sup.stop_all();
    let summary = sup.summarise(&scenario, sim_at_stop, timing.name(), stopped_by.clone());
    std::fs::write(
        run_dir.join("summary.json"),
        serde_json::to_vec_pretty(&summary)?,
    )?;
    if args.json {
        println!("{}", serde_json::to_string(&summary)?);
    } else {
        print_report(&summary);
    }
    result?;
    if summary.membership_agreed_sim_s.is_none() {
        eprintln!(
            "ckbot launch: the modules never agreed on membership (see {}/logs)",
            run_dir.display()
        );
        return Ok(EXIT_RUN_FAILED as i32);
    }
    Ok(0)
}

fn print_report(s: &Summary) {
    let agreed = s
        .membership_agreed_sim_s
        .map(|t| format!("{t:.2} s sim"))
        .unwrap_or("never".into());
    println!("run       {}", s.run_dir);
    println!(
        "scenario  {} ({} modules, speed {}x, {:.1} s sim in {:.1} s wall)",
        s.scenario,
        s.modules.len(),
        s.speed,
        s.sim_seconds,
        s.wall_seconds
    );
    println!(
        "membership agreed at {agreed}; coordinator {:?}",
        s.coordinator.map(|c| format!("{c:#04x}"))
    );
    println!(
        "{:>6} {:>4} {:>6} {:>8} {:>8} {:>7} {:>7} {:>8}",
        "node", "vid", "alive", "tx", "rx", "dropped", "decerr", "cpu s"
    );
    for m in &s.modules {
        println!(
            "{:>6} {:>4} {:>6} {:>8} {:>8} {:>7} {:>7} {:>8.3}",
            format!("{:#04x}", m.node_id),
            m.virtual_id.map(|v| v.to_string()).unwrap_or("-".into()),
            m.alive_at_end,
            m.frames_tx,
            m.frames_rx,
            m.rx_dropped,
            m.decode_errors,
            m.cpu_seconds
        );
    }
    if let Some(shape) = s.shape.as_ref().filter(|_| !s.recognition.is_empty()) {
        println!("shape     {} (epoch {})", shape["name"], shape["epoch"]);
    }
    for r in &s.recognition {
        println!(
            "recognition at {:.2} s sim: matched {} ({} modules, {} CAN frames, missing sightings {})",
            r["discovery_sim_s"].as_f64().unwrap_or(f64::NAN),
            r["matched"],
            r["node_ids"].as_array().map(|a| a.len()).unwrap_or(0),
            r["can_frames"],
            r["missing_sightings"]
                .as_array()
                .map(|a| a.len())
                .unwrap_or(0)
        );
    }
    println!(
        "total cpu {:.3} s; leftover processes {}, leftover shm files {}",
        s.total_cpu_seconds,
        s.leftover_processes.len(),
        s.leftover_shm_files.len()
    );
}

struct Supervisor {
    run_dir: PathBuf,
    prefix: String,
    clock: SimClock,
    children: Vec<Child>,
    labels: BTreeMap<u8, Option<String>>,
    segment_of: BTreeMap<u8, u8>,
    timeline: Vec<TimedAction>,
    next_action: usize,
    faults: Vec<FaultRecord>,
    /// The run's one stream for target choices and fault coins, as the simulation's.
    rng: bus::rng::Rng,
    seed: u64,
    /// The launcher's own ports on the bus (CAN segments, the world's, modules' and wires'
    /// control channels), opened on first use.
    bus: LauncherBus,
    broadcasts: Vec<(f64, u8)>,
    membership_agreed: Option<f64>,
    agreed_coordinator: Option<u8>,
    coordinator_changes: u32,
    started: Instant,
    supervision: Supervision,
    /// Set when a process exceeded its restart intensity: the run fails (exit 1).
    failed: Option<String>,
    stopping: bool,
    /// Modules plugged into the robot now (a robot's spares are running but silent and take no
    /// part in membership), from the world's truth once it reports it.
    plugged: BTreeSet<u8>,
    /// Reconfigurations the timeline asked for.
    reconfigurations: Vec<crate::summary::Reconfiguration>,
}

/// The launcher's publishers, one per service it has spoken on, and the iceoryx2 node they
/// live on; all opened on first use.
#[derive(Default)]
struct LauncherBus {
    node: Option<transport::IpcNode>,
    senders: BTreeMap<String, Sender>,
    /// The CAN segments' services among them (woken per batch, not per frame).
    can: BTreeSet<String>,
    /// Control samples sent since a request began, for its answer (the tool waits for acks).
    sent: Vec<crate::requests::SentControl>,
}

impl LauncherBus {
    fn sender(&mut self, prefix: &str, service: &str) -> anyhow::Result<&mut Sender> {
        if self.node.is_none() {
            self.node = Some(transport::create_node(prefix, "launcher")?);
        }
        if !self.senders.contains_key(service) {
            let node = self.node.as_ref().expect("created above");
            let tx = Sender::open(node, service, Shape::ManyToOne, Origin::Launcher)?;
            self.senders.insert(service.to_string(), tx);
        }
        Ok(self.senders.get_mut(service).expect("opened above"))
    }

    /// Publishes control `body` for process `to` on `service` and wakes its receiver.
    fn send(
        &mut self,
        prefix: &str,
        to: ProcessName,
        service: &str,
        now: u64,
        body: Body,
    ) -> anyhow::Result<()> {
        let tx = self.sender(prefix, service)?;
        let seq = tx.publish(now, body)?;
        tx.notify()?;
        self.sent.push(crate::requests::SentControl { to, seq });
        Ok(())
    }

    /// The publisher on a CAN segment (frames are published without a wake-up).
    fn can_sender(&mut self, prefix: &str, segment: u8) -> anyhow::Result<&mut Sender> {
        let service = transport::can_tx(segment);
        self.can.insert(service.clone());
        self.sender(prefix, &service)
    }

    /// Wakes the wires of every segment the launcher has published CAN frames on.
    fn notify_can(&self) -> anyhow::Result<()> {
        for tx in self.can.iter().filter_map(|s| self.senders.get(s)) {
            tx.notify()?;
        }
        Ok(())
    }
}

impl Supervisor {
    fn new(
        scenario: &Scenario,
        run_dir: &Path,
        prefix: &str,
        speed: f64,
        timing: Timing,
        seed: u64,
    ) -> anyhow::Result<Self> {
        // A placeholder with the right speed: sim zero is set by `power_on` once every child is
        // ready, and children read it from the run's clock file.
        let clock = SimClock::starting_in(Duration::from_secs(3600), speed);
        let ctx = |name: &str| Context {
            prefix: prefix.to_string(),
            run_dir: run_dir.to_path_buf(),
            clock,
            name: name.to_string(),
        };
        let mut children: Vec<Child> = Vec::new();
        for seg in scenario.segments() {
            let name = format!("wire-{}", shell::iface(seg));
            let spec = WireSpec {
                ctx: ctx(&name),
                segment: seg,
                timing,
            };
            children.push(Child::new(
                name,
                Role::Wire,
                None,
                serde_json::to_string(&spec)?,
            ));
        }
        // The ground truth as placed here (with --at and command-line options): the world
        // starts from exactly the links and placement the module specs below are made from.
        let world = shell::world::WorldSpec {
            ctx: ctx("world"),
            setup: scenario.world_setup(seed),
            library: scenario.robot.as_ref().map(|r| r.library.clone()),
        };
        children.push(Child::new(
            "world".into(),
            Role::World,
            None,
            serde_json::to_string(&world)?,
        ));
        let plugged: BTreeSet<u8> = scenario.plugged().into_iter().collect();
        for m in &scenario.modules {
            let name = format!("module-{:#04x}", m.id);
            let spec = shell::module::ModuleSpec {
                ctx: ctx(&name),
                node: m.id,
                segment: m.segment,
                dead_after_periods: scenario.dead_after_periods,
                vote_mode: scenario.vote_mode,
                designated: scenario.designated,
                gaits: scenario.gaits.name().to_string(),
                modules: scenario.modules.len(),
                seed,
                // A robot's spares wait unplugged until the world plugs them in.
                powered: plugged.contains(&m.id),
            };
            children.push(Child::new(
                name,
                Role::Module,
                Some(m.id),
                serde_json::to_string(&spec)?,
            ));
        }
        // The robot's controller comes last: it listens for the modules' heartbeats.
        if let Some(r) = &scenario.robot {
            let cluster = 0u8;
            let name = format!("submodule-{cluster}");
            let spec = shell::submodule::SubmoduleSpec {
                ctx: ctx(&name),
                cluster,
                segment: 0,
                library: r.library.clone(),
                method: r.method.name().to_string(),
                gait: r.gait,
                discovery: r.discovery.name().to_string(),
                seed,
            };
            children.push(Child::new(
                name,
                Role::Submodule,
                None,
                serde_json::to_string(&spec)?,
            ));
        }
        for c in &mut children {
            c.policy = match c.role {
                Role::Wire => scenario.supervisor.wire,
                Role::World => scenario.supervisor.world,
                Role::Module => scenario.supervisor.modules,
                Role::Submodule => scenario.supervisor.submodule,
            };
        }
        Ok(Supervisor {
            run_dir: run_dir.to_path_buf(),
            prefix: prefix.to_string(),
            clock,
            children,
            labels: scenario
                .modules
                .iter()
                .map(|m| (m.id, m.label.clone()))
                .collect(),
            segment_of: scenario.modules.iter().map(|m| (m.id, m.segment)).collect(),
            timeline: scenario.timeline.clone(),
            next_action: 0,
            faults: Vec::new(),
            rng: action::rng_for(seed),
            seed,
            bus: LauncherBus::default(),
            broadcasts: Vec::new(),
            membership_agreed: None,
            agreed_coordinator: None,
            coordinator_changes: 0,
            started: Instant::now(),
            supervision: scenario.supervisor.clone(),
            failed: None,
            stopping: false,
            plugged,
            reconfigurations: Vec::new(),
        })
    }

    fn run(&mut self, duration: f64, quiet: bool) -> anyhow::Result<String> {
        for i in 0..self.children.len() {
            self.spawn(i)?;
        }
        self.write_processes();
        self.power_on(quiet)?;
        let mut last_progress = String::new();
        let mut last_poll = Instant::now() - Duration::from_secs(1);
        loop {
            let sig = STOP_SIGNAL.load(Ordering::SeqCst);
            if sig != 0 {
                self.poll_membership();
                return Ok(if sig == libc::SIGINT {
                    "SIGINT".into()
                } else {
                    "SIGTERM".into()
                });
            }
            self.reap(false);
            let now = self.clock.now().as_secs_f64();
            if let Some(why) = self.failed.take() {
                self.poll_membership();
                anyhow::bail!("{why}");
            }
            self.restart_due(now)?;
            self.take_requests(now)?;
            if now >= duration {
                self.poll_membership();
                if !quiet {
                    eprintln!();
                }
                return Ok("duration".into());
            }
            while let Some(a) = self.timeline.get(self.next_action).cloned() {
                if a.t > now {
                    break;
                }
                self.next_action += 1;
                self.execute(&a, now)?;
            }
            // Poll the stats files often until the swarm has formed, then once a second (a big
            // swarm's files are many; the launcher must stay cheap).
            let poll_every = if self.membership_agreed.is_some() {
                1000
            } else {
                100
            };
            if last_poll.elapsed() >= Duration::from_millis(poll_every) {
                last_poll = Instant::now();
                let (agreeing, alive) = self.poll_membership();
                if !quiet {
                    let state = match self.membership_agreed {
                        Some(t) => format!("membership agreed at {t:.2} s sim"),
                        None => format!("membership {agreeing}/{alive} modules agree"),
                    };
                    let line = format!("\r[{now:7.1}/{duration:.0} s sim] {state}   ");
                    if line != last_progress {
                        eprint!("{line}");
                        let _ = std::io::stderr().flush();
                        last_progress = line;
                    }
                }
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Waits until every child has its ports open, then starts sim time for all of them at
    /// once by writing the clock file (the robot is switched on).
    fn power_on(&mut self, quiet: bool) -> anyhow::Result<()> {
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            let ready = self
                .children
                .iter()
                .filter(|c| shell::ready_path(&self.run_dir, &c.name).exists())
                .count();
            if ready == self.children.len() {
                break;
            }
            if STOP_SIGNAL.load(Ordering::SeqCst) != 0 {
                break;
            }
            self.reap(false);
            if let Some(dead) = self.children.iter().find(|c| c.pid.is_none()) {
                anyhow::bail!(
                    "{} died while starting ({}); see {}/logs/{}.stderr",
                    dead.name,
                    dead.last_exit,
                    self.run_dir.display(),
                    dead.name
                );
            }
            if Instant::now() > deadline {
                anyhow::bail!(
                    "only {ready} of {} processes were ready after 60 s",
                    self.children.len()
                );
            }
            if !quiet {
                eprint!(
                    "\rstarting: {ready}/{} processes ready   ",
                    self.children.len()
                );
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        self.clock = SimClock::starting_in(Duration::from_millis(20), self.clock.speed);
        let tmp = self.run_dir.join("clock.json.tmp");
        std::fs::write(&tmp, serde_json::to_vec(&self.clock)?)?;
        std::fs::rename(&tmp, shell::clock_path(&self.run_dir))?;
        self.started = Instant::now();
        Ok(())
    }

    fn spawn(&mut self, i: usize) -> anyhow::Result<()> {
        let exe = std::env::current_exe().context("locating the ckbot binary")?;
        // A module started again boots plugged in or not as the robot is now, which a
        // reconfiguration may have changed since its spec was written.
        if self.children[i].role == Role::Module
            && let Some(node) = self.children[i].node_id
            && let Ok(mut v) =
                serde_json::from_str::<serde_json::Value>(&self.children[i].spec_json)
        {
            v["powered"] = serde_json::Value::Bool(self.plugged.contains(&node));
            self.children[i].spec_json = v.to_string();
        }
        let c = &mut self.children[i];
        let stderr_path = self.run_dir.join("logs").join(format!("{}.stderr", c.name));
        let stderr = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&stderr_path)?;
        let mut cmd = Command::new(exe);
        cmd.arg(c.role.as_str())
            .arg(&c.spec_json)
            .env("CKBOT_PREFIX", &self.prefix)
            .env("CKBOT_PARENT_PID", std::process::id().to_string())
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(stderr);
        // SAFETY: prctl is async-signal-safe; it makes the child die when the launcher dies.
        unsafe {
            cmd.pre_exec(|| {
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
                Ok(())
            });
        }
        let child = cmd
            .spawn()
            .with_context(|| format!("starting {}", c.name))?;
        c.pid = Some(child.id());
        // A new process runs, whatever signal its predecessor last had.
        c.paused = false;
        // The std handle is dropped without waiting; we reap with wait4 to get rusage.
        std::mem::forget(child);
        Ok(())
    }

    /// Reaps exited children; with `block`, waits for each one that has a pid.
    fn reap(&mut self, block: bool) {
        for c in &mut self.children {
            let Some(pid) = c.pid else { continue };
            if c.wait(block) {
                if !block {
                    eprintln!(
                        "\nckbot launch: {} ({}) ended: {}",
                        c.name, pid, c.last_exit
                    );
                }
                let failure = !c.last_exit.is_clean();
                let restart = !block
                    && !self.stopping
                    && match c.policy {
                        RestartPolicy::Never => false,
                        RestartPolicy::OnFailure => failure && !c.held,
                        RestartPolicy::Always => true,
                    };
                if restart {
                    let now = self.clock.now().as_secs_f64();
                    let sv = &self.supervision;
                    c.restart_log.retain(|t| now - t < sv.window_s);
                    if c.restart_log.len() as u32 >= sv.max_restarts {
                        let why = format!(
                            "{} ended {} times in {} s sim (last: {}): restart intensity {} in {} s exceeded, the run fails",
                            c.name,
                            c.restart_log.len() + 1,
                            sv.window_s,
                            c.last_exit,
                            sv.max_restarts,
                            sv.window_s
                        );
                        tracing::error!(sim_s = now, process = %c.name, "{why}");
                        self.failed = Some(why);
                    } else {
                        // Exponential backoff: base, 2x, 4x ... capped.
                        let backoff = (sv.backoff_s * 2f64.powi(c.restart_log.len() as i32))
                            .min(sv.backoff_max_s);
                        c.restart_at = Some(now + backoff);
                        tracing::warn!(
                            sim_s = now,
                            process = %c.name,
                            exit = %c.last_exit,
                            backoff_s = backoff,
                            "supervisor restarts it after backoff"
                        );
                    }
                }
            }
        }
        if !block {
            self.write_processes();
        }
    }

    /// Starts again the children whose backoff has passed (same name, node id and services).
    fn restart_due(&mut self, now: f64) -> anyhow::Result<()> {
        let due: Vec<usize> = (0..self.children.len())
            .filter(|i| self.children[*i].restart_at.is_some_and(|t| t <= now))
            .collect();
        for i in due {
            let c = &mut self.children[i];
            c.restart_at = None;
            if c.pid.is_some() {
                continue;
            }
            c.restarts += 1;
            c.restart_log.push(now);
            let record = FaultRecord {
                sim_s: now,
                action: format!(
                    "{now:.3}:restart:{} (supervisor, after {})",
                    c.name, c.last_exit
                ),
                targets: vec![c.name.clone()],
            };
            self.spawn(i)?;
            crate::views::faults::append(&self.run_dir, &record);
            self.faults.push(record);
        }
        self.write_processes();
        Ok(())
    }

    /// Rewrites `processes.json` (the type every reader parses, [`crate::rundir`]).
    fn write_processes(&self) {
        let processes = self
            .children
            .iter()
            .filter_map(|c| {
                // Names are built by this launcher; one that does not parse is a bug here,
                // said in the log rather than a run folder no tool can read.
                let Ok(name) = c.name.parse::<bus::ProcessName>() else {
                    tracing::error!(name = %c.name, "child with a malformed process name left out of processes.json");
                    return None;
                };
                Some(ProcessRow {
                    name,
                    role: crate::rundir::Role::of(name),
                    pid: c.pid,
                    node_id: c.node_id,
                    restarts: c.restarts,
                    state: match (c.pid.is_some(), c.paused, c.restart_at.is_some()) {
                        (true, true, _) => ProcessState::Paused,
                        (true, false, _) => ProcessState::Running,
                        (false, _, true) => ProcessState::Backoff,
                        (false, _, false) => ProcessState::Exited,
                    },
                    last_exit: c.last_exit,
                })
            })
            .collect();
        let file = ProcessesFile {
            launcher_pid: std::process::id(),
            prefix: self.prefix.clone(),
            processes,
        };
        // Best effort: a view's file must never fail a run.
        let _ = file.write_to(&self.run_dir);
    }

    fn read_stats(&self, name: &str) -> Option<ProcessStats> {
        ProcessStats::read_from(&self.run_dir.join("stats").join(format!("{name}.json"))).ok()
    }

    /// Modules whose process runs and that are plugged into the robot (spares are silent), in
    /// ascending id order (a robot's pool is in random order; virtual ids and the coordinator
    /// follow the ids).
    fn alive_modules(&self) -> Vec<u8> {
        let mut ids: Vec<u8> = self
            .children
            .iter()
            .filter(|c| c.role == Role::Module && c.pid.is_some())
            .filter_map(|c| c.node_id)
            .filter(|n| self.plugged.contains(n))
            .collect();
        ids.sort_unstable();
        ids
    }

    /// Follows the world's truth: which modules a reconfiguration plugged in.
    fn poll_plugged(&mut self) {
        if let Some(s) = self.read_stats("world")
            && let Some(w) = s.world()
        {
            let now: BTreeSet<u8> = w.shape.plugged.iter().copied().collect();
            if !now.is_empty() {
                self.plugged = now;
            }
        }
    }

    /// Reads the modules' stats; records the first moment all live modules agree on the full
    /// list and any later change of the agreed coordinator. Returns (agreeing, alive).
    fn poll_membership(&mut self) -> (usize, usize) {
        self.poll_plugged();
        let alive = self.alive_modules();
        let stats: Vec<ProcessStats> = self
            .children
            .iter()
            .filter(|c| c.role == Role::Module && c.pid.is_some())
            .filter(|c| c.node_id.is_some_and(|n| self.plugged.contains(&n)))
            .filter_map(|c| self.read_stats(&c.name))
            .collect();
        let agreeing: Vec<&ProcessStats> = stats.iter().filter(|s| s.live_nodes == alive).collect();
        if agreeing.len() == alive.len() && !alive.is_empty() {
            let t = agreeing
                .iter()
                .filter_map(|s| s.membership_complete_sim_s)
                .fold(0.0, f64::max);
            if self.membership_agreed.is_none() {
                self.membership_agreed = Some(t);
            }
            let coord = alive[0];
            if let Some(prev) = self.agreed_coordinator
                && prev != coord
            {
                self.coordinator_changes += 1;
            }
            self.agreed_coordinator = Some(coord);
        }
        (agreeing.len(), alive.len())
    }

    /// The supervisor's view of the swarm now: its children, whether each is stopped, and the
    /// world's truth of which modules are plugged in (see [`swarm_view`]).
    fn view(&mut self) -> SwarmView {
        self.poll_plugged();
        let states: Vec<ChildState> = self
            .children
            .iter()
            .filter_map(|c| {
                Some(ChildState {
                    name: c.name.parse().ok()?,
                    segment: c
                        .node_id
                        .and_then(|n| self.segment_of.get(&n).copied())
                        .unwrap_or(0),
                    running: c.pid.is_some(),
                    // `ckbot top` signals processes itself: ask the kernel too.
                    stopped: c.paused || c.pid.is_some_and(stopped),
                })
            })
            .collect();
        swarm_view(&states, &self.plugged)
    }

    fn index_of(&self, name: ProcessName) -> Option<usize> {
        let text = name.to_string();
        self.children.iter().position(|c| c.name == text)
    }

    /// Runs one timeline entry: resolved against the supervisor's view, carried out, recorded.
    fn execute(&mut self, a: &TimedAction, now: f64) -> anyhow::Result<()> {
        let view = self.view();
        let effects = match action::resolve(&a.action, &view, &mut self.rng) {
            Ok(e) => e,
            Err(why) => {
                tracing::warn!(sim_s = now, action = %a.text, "timeline: {why}");
                Vec::new()
            }
        };
        tracing::info!(sim_s = now, action = %a.text, effects = ?effects, "timeline");
        self.carry_out(&effects, Source::Timeline, now)?;
        let record = FaultRecord {
            sim_s: now,
            action: a.text.clone(),
            targets: subjects(&effects),
        };
        crate::views::faults::append(&self.run_dir, &record);
        // Board commands are the user's commands, not faults: the summary lists them apart.
        if !matches!(a.action, Action::Broadcast(_)) {
            self.faults.push(record);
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
                    let sig = match signal {
                        Signal::Kill => libc::SIGKILL,
                        Signal::Stop => libc::SIGSTOP,
                        Signal::Cont => libc::SIGCONT,
                    };
                    if let Some(pid) = self.children[i].pid {
                        // SAFETY: signalling our own child.
                        unsafe { libc::kill(pid as i32, sig) };
                    }
                    self.children[i].paused = *signal == Signal::Stop;
                    if *signal == Signal::Kill && source.holds_kills() {
                        self.reap_these(&[i]);
                        let backoff = self.supervision.backoff_s;
                        let c = &mut self.children[i];
                        c.held = true;
                        if c.policy == RestartPolicy::Always {
                            c.restart_at = Some(now + backoff);
                        }
                    }
                }
                Effect::Restart(process) => {
                    if let Some(i) = self.index_of(*process) {
                        self.restart_now(&[i])?;
                    }
                }
                Effect::Module { node, fault } => self.send_module_ctl(*node, *fault)?,
                Effect::Wire { segment, control } => match control {
                    WireControl::Cut(cut) => {
                        for body in cut_bodies(cut) {
                            self.send_wire_ctl(*segment, body)?;
                        }
                    }
                    WireControl::Heal => {
                        self.send_wire_ctl(*segment, Body::Fault(FaultCmd::Heal))?
                    }
                },
                Effect::World(cmd) => match cmd {
                    WorldCommand::Broadcast(byte) => {
                        self.send_world(Body::BoardCommand { byte: *byte })?;
                        self.broadcasts.push((now, *byte));
                    }
                    WorldCommand::Jam(byte) => self.send_world(Body::Jammer { byte: *byte })?,
                    WorldCommand::Reconfigure(name) => {
                        // The parser bounds the length, so the name fits.
                        let short = bus::ShortName::new(name).ok_or_else(|| {
                            anyhow::anyhow!("configuration name '{name}' too long")
                        })?;
                        self.send_world(Body::Reconfigure { name: short })?;
                        self.reconfigurations.push(crate::summary::Reconfiguration {
                            sim_s: now,
                            config: name.clone(),
                            source: source.word().into(),
                        });
                    }
                    WorldCommand::Fault(f) => self.send_world(Body::Fault(*f))?,
                },
                Effect::Servo {
                    node,
                    segment,
                    centideg,
                } => {
                    self.send_can(
                        *segment,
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

    /// An explicit restart (timeline, `ckbot chaos restart`, `ckbot top`'s `r`): SIGKILL if it
    /// runs, then start it again at once with the same identity, whatever its policy (even
    /// `never`: the operator asked). Counted in `restarts`, not in the restart intensity.
    fn restart_now(&mut self, idx: &[usize]) -> anyhow::Result<()> {
        for i in idx {
            if let Some(pid) = self.children[*i].pid {
                // SAFETY: signalling our own child.
                unsafe { libc::kill(pid as i32, libc::SIGKILL) };
            }
        }
        self.reap_these(idx);
        for i in idx {
            let c = &mut self.children[*i];
            c.restarts += 1;
            c.held = false;
            c.paused = false;
            c.restart_at = None;
            self.spawn(*i)?;
        }
        Ok(())
    }

    /// Carries out what tools asked through `<run>/requests/` (see [`crate::requests`]): the
    /// same resolver as the timeline, against the view of this moment; the effects (or why
    /// there were none) go back to the tool in the request's answer.
    fn take_requests(&mut self, now: f64) -> anyhow::Result<()> {
        for (path, req) in crate::requests::pending(&self.run_dir) {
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
                        match action::resolve(a, &view, &mut self.rng) {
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
                            &self.run_dir,
                            &crate::views::faults::FaultLine {
                                wall_us: bus::logfmt::wall_us(),
                                sim_s: now,
                                action: record.action.clone(),
                                kind: actions.first().map(|a| a.name()).unwrap_or("").into(),
                                targets: record.targets.clone(),
                                source: req.source.clone(),
                            },
                        );
                        self.faults.push(record);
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

    fn reap_these(&mut self, idx: &[usize]) {
        for i in idx {
            // A child we just SIGKILLed: wait for it.
            let c = &mut self.children[*i];
            c.wait(true);
            c.pid = None;
        }
    }

    /// A fault for one module over its control channel `ckbot/ctl/<id>`.
    fn send_module_ctl(&mut self, node: u8, cmd: FaultCmd) -> anyhow::Result<()> {
        let now = self.clock.now().micros();
        self.bus.send(
            &self.prefix,
            ProcessName::Module(node),
            &transport::module_ctl(node),
            now,
            Body::Fault(cmd),
        )
    }

    /// A command for a segment's wire over `ckbot/can<N>/ctl` (cut, heal).
    fn send_wire_ctl(&mut self, segment: u8, body: Body) -> anyhow::Result<()> {
        let now = self.clock.now().micros();
        self.bus.send(
            &self.prefix,
            ProcessName::Wire(segment),
            &transport::wire_ctl(segment),
            now,
            body,
        )
    }

    /// The user's hand on the world: board commands and the jammer.
    fn send_world(&mut self, body: Body) -> anyhow::Result<()> {
        let now = self.clock.now().micros();
        self.bus.send(
            &self.prefix,
            ProcessName::World,
            &transport::world_ctl(),
            now,
            body,
        )
    }

    /// The launcher speaks on the bus as the user's PC (the seed's ZigBee bridge). The wire is
    /// woken once per batch ([`LauncherBus::notify_can`]).
    fn send_can(&mut self, seg: u8, msg: Message) -> anyhow::Result<()> {
        let now = self.clock.now().micros();
        let tx = self.bus.can_sender(&self.prefix, seg)?;
        tx.publish(now, Body::Can(msg.to_frame()))?;
        Ok(())
    }

    /// SIGTERM in reverse start order, then SIGKILL whatever is left after a grace period.
    fn stop_all(&mut self) {
        self.stopping = true;
        self.bus = LauncherBus::default();
        for role in [Role::Submodule, Role::Module, Role::World, Role::Wire] {
            for c in self.children.iter().rev().filter(|c| c.role == role) {
                if let Some(pid) = c.pid {
                    // SAFETY: signalling our own child.
                    unsafe { libc::kill(pid as i32, libc::SIGTERM) };
                }
            }
            let deadline = Instant::now() + Duration::from_secs(3);
            while Instant::now() < deadline
                && self
                    .children
                    .iter()
                    .any(|c| c.role == role && c.pid.is_some())
            {
                self.reap_quiet();
                std::thread::sleep(Duration::from_millis(10));
            }
        }
        for c in &self.children {
            if let Some(pid) = c.pid {
                // SAFETY: signalling our own child that ignored SIGTERM.
                unsafe { libc::kill(pid as i32, libc::SIGKILL) };
            }
        }
        self.reap(true);
        self.write_processes();
    }

    fn reap_quiet(&mut self) {
        for c in &mut self.children {
            c.wait(false);
        }
    }

    /// Per broadcast: when each module decided on it and when it first stepped on it.
    fn decisions(&self) -> Vec<crate::summary::Decision> {
        let stats: Vec<(String, ProcessStats)> = self
            .children
            .iter()
            .filter(|c| c.role == Role::Module)
            .filter_map(|c| self.read_stats(&c.name).map(|s| (c.name.clone(), s)))
            .collect();
        let bus_log =
            if self.broadcasts.is_empty() && !self.run_dir.join("broadcasts.jsonl").exists() {
                Vec::new()
            } else {
                self.bus_frames()
            };
        // Timeline broadcasts plus those `ckbot broadcast` made on the live run.
        let mut broadcasts = self.broadcasts.clone();
        if let Ok(text) = std::fs::read_to_string(self.run_dir.join("broadcasts.jsonl")) {
            for line in text.lines() {
                if let Ok(v) = serde_json::from_str::<serde_json::Value>(line)
                    && let (Some(t), Some(b)) = (v["sim_s"].as_f64(), v["byte"].as_u64())
                {
                    broadcasts.push((t, b as u8));
                }
            }
        }
        broadcasts.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut out = Vec::new();
        for (i, (t, byte)) in broadcasts.iter().enumerate() {
            let until = broadcasts.get(i + 1).map(|b| b.0).unwrap_or(f64::INFINITY);
            let name = bus::catalog::ir_command::describe(*byte);
            let mut decided = BTreeMap::new();
            let mut acted = BTreeMap::new();
            let mut first_steps: Vec<(u16, f64)> = Vec::new();
            for (module, s) in &stats {
                let Some(d) = s.decisions.iter().find(|d| {
                    d.command == name && d.decided_sim_s >= *t - 1e-6 && d.decided_sim_s < until
                }) else {
                    continue;
                };
                decided.insert(module.clone(), d.decided_sim_s);
                if let (Some(step), Some(at)) = (d.first_step, d.first_step_sim_s) {
                    acted.insert(module.clone(), at);
                    first_steps.push((step, at));
                }
            }
            // Skew: spread of the moments the modules played the same (most common) first step.
            let mut by_step: BTreeMap<u16, Vec<f64>> = BTreeMap::new();
            for (step, at) in &first_steps {
                by_step.entry(*step).or_default().push(*at);
            }
            let step_skew_ms = by_step.values().max_by_key(|v| v.len()).map(|v| {
                let lo = v.iter().cloned().fold(f64::INFINITY, f64::min);
                let hi = v.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
                (hi - lo) * 1000.0
            });
            // CAN frames the decision cost: votes and Go frames on the recorded bus between
            // the broadcast and the last module's first step.
            let done = acted
                .values()
                .chain(decided.values())
                .cloned()
                .fold(*t, f64::max);
            let can_frames = bus_log.iter().filter(|(at, id)| {
                *at >= *t - 1e-6
                    && *at <= done + 1e-6
                    && matches!(
                        bus::catalog::class_of(*id),
                        bus::catalog::class::IR_RELAY | bus::catalog::class::NMT
                    )
            });
            let (mut votes, mut gos) = (0u64, 0u64);
            for (_, id) in can_frames {
                if bus::catalog::class_of(*id) == bus::catalog::class::NMT {
                    gos += 1;
                } else {
                    votes += 1;
                }
            }
            out.push(crate::summary::Decision {
                command: name,
                sim_s: *t,
                agreeing_modules: decided.len(),
                decided_sim_s: decided,
                acted_sim_s: acted,
                step_skew_ms,
                can_frames: votes + gos,
                vote_frames: votes,
                go_frames: gos,
            });
        }
        out
    }

    /// (sim seconds, CAN id) of every frame the wires recorded.
    fn bus_frames(&self) -> Vec<(f64, u16)> {
        let mut frames = Vec::new();
        let Ok(dir) = std::fs::read_dir(self.run_dir.join("bus")) else {
            return frames;
        };
        for e in dir.flatten() {
            let Ok(text) = std::fs::read_to_string(e.path()) else {
                continue;
            };
            for line in text.lines() {
                if let Ok((unix_us, _, frame)) = bus::candump::parse_line(line) {
                    let sim_s = unix_us.saturating_sub(self.clock.epoch_unix_us) as f64 / 1e6;
                    frames.push((sim_s, frame.id()));
                }
            }
        }
        frames
    }

    fn summarise(
        &mut self,
        scenario: &Scenario,
        sim_at_stop: f64,
        timing: &str,
        stopped_by: String,
    ) -> Summary {
        // Services of the run are gone once every process has closed its node; remove what a
        // SIGKILLed process could not.
        let _ = crate::shm::remove(&self.prefix);
        let leftover_shm_files: Vec<String> = crate::shm::files_of(&self.prefix)
            .iter()
            .map(|p| p.display().to_string())
            .collect();
        let leftover_processes = crate::shm::processes_of(&self.prefix);
        let mut modules = Vec::new();
        let mut processes = Vec::new();
        for c in &self.children {
            let s = self.read_stats(&c.name).unwrap_or_default();
            if let Some(node) = c.node_id {
                modules.push(ModuleSummary {
                    node_id: node,
                    label: self.labels.get(&node).cloned().flatten(),
                    virtual_id: s.virtual_id,
                    alive_at_end: c.last_exit.is_clean(),
                    restarts: c.restarts,
                    frames_tx: s.frames_tx,
                    frames_rx: s.frames_rx,
                    rx_dropped: s.rx_dropped,
                    decode_errors: s.decode_errors,
                    unknown_messages: s.unknown_messages,
                    cpu_seconds: c.cpu_seconds,
                    max_rss_kb: c.max_rss_kb,
                    servo_ticks: s.servo_ticks,
                    servo_ticks_missed: s.servo_ticks_missed,
                    position_centideg: s.position_centideg,
                    live_nodes: s.live_nodes.clone(),
                    coordinator: s.coordinator,
                    ir_rx: s.ir_rx,
                });
            }
            processes.push(ProcessSummary {
                name: c.name.clone(),
                role: c.role.as_str().into(),
                pid: s.pid,
                restarts: c.restarts,
                cpu_seconds: c.cpu_seconds,
                max_rss_kb: c.max_rss_kb,
                exit: c.last_exit.to_string(),
                frames_tx: s.frames_tx,
                frames_rx: s.frames_rx,
                decode_errors: s.decode_errors,
                rx_dropped: s.rx_dropped,
                // The role's part of the stats, as the summary's `extra` has always held it.
                extra: serde_json::to_value(&s.role).unwrap_or_default(),
            });
        }
        modules.sort_by_key(|m| m.node_id);
        let recognition = self
            .read_stats("submodule-0")
            .and_then(|s| s.submodule().map(|s| s.recognition.clone()))
            .unwrap_or_default()
            .iter()
            .filter_map(|r| serde_json::to_value(r).ok())
            .collect();
        let shape = self
            .read_stats("world")
            .and_then(|s| s.world().and_then(|w| serde_json::to_value(&w.shape).ok()));
        // The timeline's and those `ckbot chaos reconfigure` asked for (both carried out here).
        let mut reconfigurations = self.reconfigurations.clone();
        reconfigurations.sort_by(|a, b| a.sim_s.total_cmp(&b.sim_s));
        Summary {
            recognition,
            shape,
            reconfigurations,
            scenario: scenario.name.clone(),
            source: scenario.source.clone(),
            seed: self.seed,
            speed: self.clock.speed,
            can_timing: timing.to_string(),
            sim_seconds: sim_at_stop,
            wall_seconds: self.started.elapsed().as_secs_f64(),
            prefix: self.prefix.clone(),
            run_dir: self.run_dir.display().to_string(),
            total_cpu_seconds: processes.iter().map(|p| p.cpu_seconds).sum(),
            modules,
            membership_agreed_sim_s: self.membership_agreed,
            coordinator: self.agreed_coordinator,
            coordinator_changes: self.coordinator_changes,
            decisions: self.decisions(),
            faults: {
                // The timeline's and what tools asked for live (`ckbot chaos`, `ckbot top`'s
                // restart): every one was carried out here.
                let mut f = self.faults.clone();
                f.sort_by(|a, b| a.sim_s.total_cmp(&b.sim_s));
                f
            },
            processes,
            leftover_processes,
            leftover_shm_files,
            stopped_by,
        }
    }
}

impl Child {
    /// Reaps this child if it has ended (waits for it with `block`): adds its CPU time and peak
    /// memory from wait4's rusage, records how it ended, clears the pid. True if reaped.
    fn wait(&mut self, block: bool) -> bool {
        let Some(pid) = self.pid else { return false };
        let mut status = 0;
        // SAFETY: rusage is plain old data; zero is a valid value.
        let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
        let flags = if block { 0 } else { libc::WNOHANG };
        // SAFETY: wait4 on our own child writes into status and usage.
        if unsafe { libc::wait4(pid as i32, &mut status, flags, &mut usage) } != pid as i32 {
            return false;
        }
        let tv = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 / 1e6;
        self.cpu_seconds += tv(usage.ru_utime) + tv(usage.ru_stime);
        self.max_rss_kb = self.max_rss_kb.max(usage.ru_maxrss as u64);
        self.last_exit = ExitStatus::from_wait(status);
        self.pid = None;
        true
    }

    fn new(name: String, role: Role, node_id: Option<u8>, spec_json: String) -> Self {
        Child {
            name,
            role,
            node_id,
            spec_json,
            pid: None,
            restarts: 0,
            cpu_seconds: 0.0,
            max_rss_kb: 0,
            last_exit: ExitStatus::Running,
            policy: RestartPolicy::OnFailure,
            held: false,
            paused: false,
            restart_at: None,
            restart_log: Vec::new(),
        }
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

/// Whether the kernel has process `pid` stopped (SIGSTOP): state `T` in `/proc/<pid>/stat`.
fn stopped(pid: u32) -> bool {
    crate::rundir::proc_state(pid) == Some('T')
}

/// What the supervisor knows of one child when it builds its view of the swarm.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ChildState {
    pub name: ProcessName,
    /// A module's CAN segment (0 for the other processes).
    pub segment: u8,
    /// It has a pid (spawned and not reaped).
    pub running: bool,
    /// SIGSTOPped (by the supervisor, or seen stopped by the kernel).
    pub stopped: bool,
}

/// The supervisor's view of the swarm from its children and the world's truth of which modules
/// are plugged in: pure, so a test can hold it against the simulation's `Sim::view`.
pub fn swarm_view(children: &[ChildState], plugged: &BTreeSet<u8>) -> SwarmView {
    let mut modules = Vec::new();
    let mut others = Vec::new();
    for c in children {
        match c.name {
            ProcessName::Module(node) => modules.push(action::ModuleView {
                node,
                segment: c.segment,
                alive: c.running,
                // A reaped process is no longer stopped, whatever the last signal was.
                paused: c.running && c.stopped,
                plugged: plugged.contains(&node),
            }),
            name => others.push(action::ProcessView {
                name,
                alive: c.running,
                paused: c.running && c.stopped,
            }),
        }
    }
    SwarmView::new(modules, others)
}

/// A cut as the four samples of the wire's control channel (one window of node ids each; the
/// wire applies the cut on the last).
pub fn cut_bodies(cut: &bus::wire::Cut) -> Vec<Body> {
    let (a, b) = cut.masks();
    (0..bus::wire::NodeMask::WINDOWS)
        .map(|w| Body::CutWindow {
            window: w as u8,
            a: a.0[w],
            b: b.0[w],
        })
        .collect()
}
