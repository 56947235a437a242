//! `ckbot launch`: the command line of a run. It resolves and checks the scenario (with `--at`
//! and the robot options), makes the run folder and hands the run to the
//! [`crate::supervisor`], which starts, drives and stops the processes; at the end it writes
//! `summary.json` and prints the report (or the summary as JSON).

use std::collections::BTreeSet;
use std::io::IsTerminal;
use std::path::PathBuf;

use anyhow::Context as _;
use clap::Args;

use bus::wire::Timing;
use scenarios::{Action, Scenario, Target};

use crate::supervisor::{Supervisor, install_stop_handlers, print_report};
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
    if let Some(why) = summary.membership_failure() {
        eprintln!("ckbot launch: {why} (see {}/logs)", run_dir.display());
        return Ok(EXIT_RUN_FAILED as i32);
    }
    Ok(0)
}
