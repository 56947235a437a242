//! `ckbot chaos <fault> <target> [ARGS] [--run-dir DIR]`: inject one fault into a live run.
//!
//! The fault is the very value a timeline names (`ckbot chaos corrupt 0x15 0.2` is
//! `--at T:corrupt:0x15:0.2`, parsed by the same [`scenarios::parse_action`]). Targets resolve
//! against the run's `processes.json` and stats (the coordinator is the lowest live id, `v3`
//! the third live id). `kill`, `pause`, `resume` are signals to the process; `drop`, `corrupt`,
//! `lie` go to the module's control channel `ckbot/ctl/<id>`, `ir-break` and `ir-noise` to the
//! world's, `cut` to the wire's `ckbot/can<N>/ctl`; `heal` resumes paused processes, clears
//! every send and receiver fault and joins every cut segment again. `restart` is asked of the
//! launcher, which owns the children (a request file it takes on its supervision loop, see
//! [`crate::requests`]): the target comes back with its node id, whatever its restart policy.
//! `reconfigure <ConfigName>` asks the world to re-plug a robot into another library shape
//! (the world acknowledges it through its stats; an unknown name is counted there, not a
//! crash). Every fault is appended to `<run>/faults.jsonl` (source `chaos`; a restart is
//! recorded by the launcher as it carries it out), so it shows in `ckbot logs`, the views and
//! `summary.json` `faults`. Each control sample is published until its receiver acknowledges
//! it in its stats: a sample whose publisher exits first is lost with it.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use clap::Args;

use bus::{Body, FaultCmd, Origin};
use scenarios::{Action, Target};
use shell::SimClock;
use shell::transport::{self, Sender, Shape};

use crate::views::faults::{self, FaultLine};

#[derive(Args, Debug)]
pub struct ChaosArgs {
    /// kill, pause, resume, restart, drop, corrupt, lie, ir-break, ir-noise, jam, cut, heal,
    /// reconfigure.
    pub fault: String,
    /// Node id (0x15 or 21), v3, coordinator, random, minority, majority, all, wire:<seg>,
    /// world; then the fault's arguments (a rate, a command, ports like 1,2). For cut:
    /// <segment> <ids> <ids|rest>.
    pub rest: Vec<String>,
    /// Run folder (default: the newest under runs/).
    #[arg(long)]
    pub run_dir: Option<PathBuf>,
}

fn bad(msg: impl std::fmt::Display) -> anyhow::Result<i32> {
    eprintln!("ckbot chaos: {msg}");
    Ok(crate::EXIT_BAD_INPUT as i32)
}

struct Proc {
    name: String,
    pid: Option<u32>,
    node: Option<u8>,
}

fn processes(dir: &Path) -> Option<(String, Vec<Proc>)> {
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("processes.json")).ok()?).ok()?;
    let prefix = v["prefix"].as_str()?.to_string();
    let procs = v["processes"]
        .as_array()?
        .iter()
        .map(|p| Proc {
            name: p["name"].as_str().unwrap_or("?").to_string(),
            pid: p["pid"]
                .as_u64()
                .map(|p| p as u32)
                .filter(|p| Path::new(&format!("/proc/{p}")).exists()),
            node: p["node_id"].as_u64().map(|n| n as u8),
        })
        .collect();
    Some((prefix, procs))
}

/// A small seeded choice for `random`, `minority`, `majority` (seeded by the clock, logged).
fn pick(from: &[usize], k: usize, seed: u64) -> Vec<usize> {
    let mut rng = bus::rng::Rng::new(seed);
    rng.pick(from, k)
}

pub fn run(args: &ChaosArgs) -> anyhow::Result<i32> {
    let mut tokens = vec![args.fault.clone()];
    tokens.extend(args.rest.iter().cloned());
    let text = tokens.join(":");
    let action = match scenarios::parse_action(&text) {
        Ok(a) => a,
        Err(e) => return bad(format!("<fault> '{}': {e}", args.fault)),
    };
    if matches!(action, Action::Servo { .. } | Action::Broadcast(_)) {
        return bad(format!(
            "<fault> '{}' is not a fault (servo: use --at on ckbot launch; broadcast: ckbot broadcast)",
            action.name()
        ));
    }
    let Some(dir) = args.run_dir.clone().or_else(crate::ps::newest_run) else {
        return bad("--run-dir: none given and no run under runs/");
    };
    let Some((prefix, procs)) = processes(&dir) else {
        return bad(format!(
            "--run-dir {}: no readable processes.json",
            dir.display()
        ));
    };
    let clock: SimClock = match std::fs::read_to_string(shell::clock_path(&dir))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
    {
        Some(c) => c,
        None => {
            return bad(format!(
                "--run-dir {}: no clock (not started?)",
                dir.display()
            ));
        }
    };
    let now = clock.now();
    // Live modules, by id.
    let mut modules: Vec<usize> = (0..procs.len())
        .filter(|i| procs[*i].node.is_some() && procs[*i].pid.is_some())
        .collect();
    modules.sort_by_key(|i| procs[*i].node);
    let seed = now.micros();
    let targets: Vec<usize> = match action.target() {
        None => Vec::new(),
        Some(t) => {
            let n = modules.len();
            let chosen = match t {
                // A restart also brings back a module that is down.
                Target::Node(id) if matches!(action, Action::Restart(_)) => (0..procs.len())
                    .filter(|i| procs[*i].node == Some(*id))
                    .collect(),
                Target::Node(id) => modules
                    .iter()
                    .copied()
                    .filter(|i| procs[*i].node == Some(*id))
                    .collect(),
                Target::Virtual(v) => modules.get(*v as usize - 1).copied().into_iter().collect(),
                Target::Coordinator => modules.first().copied().into_iter().collect(),
                Target::Random => pick(&modules, 1, seed),
                Target::Minority => pick(&modules, n.saturating_sub(1) / 2, seed),
                Target::Majority => pick(&modules, n / 2 + 1, seed),
                Target::All => modules.clone(),
                Target::Wire(s) => (0..procs.len())
                    .filter(|i| procs[*i].name == format!("wire-can{s}"))
                    .collect(),
                Target::World => (0..procs.len())
                    .filter(|i| procs[*i].name == "world")
                    .collect(),
                Target::Submodule(c) => (0..procs.len())
                    .filter(|i| procs[*i].name == format!("submodule-{c}"))
                    .collect(),
            };
            if chosen.is_empty() {
                return bad(format!(
                    "<target> {t:?}: no live process of {} matches",
                    dir.display()
                ));
            }
            if action.module_only() && chosen.iter().any(|i| procs[*i].node.is_none()) {
                return bad(format!("<target> {t:?}: {} goes to modules", action.name()));
            }
            chosen
        }
    };
    let node = transport::create_node(&prefix, &format!("chaos-{}", std::process::id()))?;
    let me = Origin::Tool(std::process::id());
    let signal = |i: usize, sig: i32| {
        if let Some(pid) = procs[i].pid {
            // SAFETY: a plain kill(2) on a pid of this run.
            unsafe { libc::kill(pid as i32, sig) };
        }
    };
    if let Action::Restart(_) = &action {
        return restart(&dir, &text, targets.iter().map(|i| procs[*i].name.clone()));
    }
    if let Action::Cut { segment, a, b } = &action {
        let wire = format!("wire-{}", shell::iface(*segment));
        if !procs.iter().any(|p| p.name == wire && p.pid.is_some()) {
            return bad(format!(
                "cut segment {segment}: {} has no live {wire}",
                dir.display()
            ));
        }
        if let Some(n) = a
            .iter()
            .chain(b)
            .find(|n| !procs.iter().any(|p| p.node == Some(**n)))
        {
            return bad(format!(
                "cut: node {n:#04x} is not a module of {}",
                dir.display()
            ));
        }
        let cut = bus::wire::Cut {
            a: a.iter().copied().collect(),
            b: b.iter().copied().collect(),
        };
        let mut tx = Sender::open(&node, &transport::wire_ctl(*segment), Shape::ManyToOne, me)?;
        let bodies = crate::run::cut_bodies(&cut);
        if !publish_all_until_acked(&dir, &wire, &mut tx, &bodies, &clock)? {
            eprintln!("ckbot chaos: {wire} did not acknowledge the cut within 5 s");
            return Ok(crate::EXIT_RUN_FAILED as i32);
        }
        return record(&dir, now, &text, &action, vec![wire]);
    }
    let mut pending: Vec<(usize, u64)> = Vec::new();
    match &action {
        Action::Kill(_) => targets.iter().for_each(|i| signal(*i, libc::SIGKILL)),
        Action::Pause(_) => targets.iter().for_each(|i| signal(*i, libc::SIGSTOP)),
        Action::Resume(_) => targets.iter().for_each(|i| signal(*i, libc::SIGCONT)),
        Action::Jam(byte) => {
            let mut tx = Sender::open(&node, &transport::world_ctl(), Shape::ManyToOne, me)?;
            publish_until_acked(&dir, "world", &mut tx, Body::Jammer { byte: *byte }, &clock)?;
        }
        Action::Reconfigure(name) => {
            let Some(short) = bus::ShortName::new(name) else {
                return bad(format!(
                    "<config> '{name}': longer than {} bytes",
                    bus::ShortName::MAX
                ));
            };
            let mut tx = Sender::open(&node, &transport::world_ctl(), Shape::ManyToOne, me)?;
            if !publish_until_acked(
                &dir,
                "world",
                &mut tx,
                Body::Reconfigure { name: short },
                &clock,
            )? {
                eprintln!(
                    "ckbot chaos: the world of {} did not acknowledge the reconfiguration within 5 s (is the run alive?)",
                    dir.display()
                );
                return Ok(crate::EXIT_RUN_FAILED as i32);
            }
            // Say whether the world took it: an unknown name is refused there, not here (the
            // library is the run's, which only the world reads).
            let world =
                bus::stats::ProcessStats::read_from(&dir.join("stats").join("world.json")).ok();
            if let Some(last) = world.as_ref().and_then(|w| {
                w.extra["reconfigurations"]
                    .as_array()
                    .and_then(|a| a.last().cloned())
            }) && let Some(err) = last["error"].as_str()
            {
                eprintln!("ckbot chaos: the world refused reconfigure {name}: {err}");
            }
        }
        Action::Heal => {
            for (i, p) in procs.iter().enumerate() {
                if p.pid.is_some() {
                    signal(i, libc::SIGCONT);
                }
            }
            let mut tx = Sender::open(&node, &transport::world_ctl(), Shape::ManyToOne, me)?;
            publish_until_acked(&dir, "world", &mut tx, Body::Fault(FaultCmd::Heal), &clock)?;
            // Cuts live in the wires.
            for p in procs.iter().filter(|p| p.pid.is_some()) {
                if let Some(seg) = p
                    .name
                    .strip_prefix("wire-can")
                    .and_then(|s| s.parse::<u8>().ok())
                {
                    let mut tx =
                        Sender::open(&node, &transport::wire_ctl(seg), Shape::ManyToOne, me)?;
                    publish_until_acked(
                        &dir,
                        &p.name,
                        &mut tx,
                        Body::Fault(FaultCmd::Heal),
                        &clock,
                    )?;
                }
            }
            for i in &modules {
                pending.push((*i, 0));
            }
        }
        _ => {
            for i in &targets {
                pending.push((*i, 0));
            }
        }
    }
    for (i, _) in &pending {
        let n = procs[*i].node.expect("modules only");
        let Some(cmd) = crate::run::fault_cmd(&action, n, seed) else {
            continue;
        };
        match cmd {
            FaultCmd::IrBreak { .. } | FaultCmd::IrNoise { .. } => {
                let mut tx = Sender::open(&node, &transport::world_ctl(), Shape::ManyToOne, me)?;
                publish_until_acked(&dir, "world", &mut tx, Body::Fault(cmd), &clock)?;
            }
            _ => {
                let mut tx = Sender::open(&node, &transport::module_ctl(n), Shape::ManyToOne, me)?;
                if !publish_until_acked(&dir, &procs[*i].name, &mut tx, Body::Fault(cmd), &clock)? {
                    eprintln!(
                        "ckbot chaos: {} did not acknowledge the fault within 5 s (paused or gone?)",
                        procs[*i].name
                    );
                }
            }
        }
    }
    let names: Vec<String> = if matches!(action, Action::Heal) {
        vec!["all".into()]
    } else if matches!(action, Action::Reconfigure(_)) {
        vec!["world".into()]
    } else {
        targets.iter().map(|i| procs[*i].name.clone()).collect()
    };
    record(&dir, now, &text, &action, names)
}

/// Appends the fault to `faults.jsonl` (source `chaos`) and prints what was done.
fn record(
    dir: &Path,
    now: bus::SimTime,
    text: &str,
    action: &Action,
    names: Vec<String>,
) -> anyhow::Result<i32> {
    let at = format!("{:.3}:{text}", now.as_secs_f64());
    faults::append_line(
        dir,
        &FaultLine {
            wall_us: bus::logfmt::wall_us(),
            sim_s: now.as_secs_f64(),
            kind: action.name().to_string(),
            action: at.clone(),
            targets: names.clone(),
            source: "chaos".into(),
        },
    );
    println!("{at} -> {}", names.join(", "));
    Ok(0)
}

/// Asks the launcher to restart `names` and waits until it took the request.
fn restart(dir: &Path, text: &str, names: impl Iterator<Item = String>) -> anyhow::Result<i32> {
    let names: Vec<String> = names.collect();
    let req = crate::requests::Request {
        action: "restart".into(),
        targets: names.clone(),
        text: text.to_string(),
        source: "chaos".into(),
    };
    let path = crate::requests::submit(dir, &req)?;
    if !crate::requests::wait_taken(&path, Duration::from_secs(5)) {
        eprintln!(
            "ckbot chaos: the launcher of {} did not take the restart within 5 s (is the run alive?)",
            dir.display()
        );
        return Ok(crate::EXIT_RUN_FAILED as i32);
    }
    println!("{text} -> {} (restarted by the launcher)", names.join(", "));
    Ok(0)
}

/// Publishes a batch of samples until the process's stats count all of them (a cut is four
/// samples); false after 5 s.
fn publish_all_until_acked(
    dir: &Path,
    name: &str,
    tx: &mut Sender,
    bodies: &[Body],
    clock: &SimClock,
) -> anyhow::Result<bool> {
    let stats = dir.join("stats").join(format!("{name}.json"));
    let count = || {
        bus::stats::ProcessStats::read_from(&stats)
            .ok()
            .and_then(|s| s.extra["control_received"].as_u64())
            .unwrap_or(0)
    };
    let before = count();
    for _ in 0..20 {
        for body in bodies {
            tx.publish(clock.now().micros(), *body)?;
        }
        tx.notify()?;
        let deadline = Instant::now() + Duration::from_millis(250);
        while Instant::now() < deadline {
            if count() >= before + bodies.len() as u64 {
                return Ok(true);
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }
    Ok(false)
}

/// Publishes until the process's stats count one more control input (a sample whose
/// publisher exits before it is read is lost with it); false after 5 s.
fn publish_until_acked(
    dir: &Path,
    name: &str,
    tx: &mut Sender,
    body: Body,
    clock: &SimClock,
) -> anyhow::Result<bool> {
    let stats = dir.join("stats").join(format!("{name}.json"));
    let count = || {
        bus::stats::ProcessStats::read_from(&stats)
            .ok()
            .map(|s| {
                s.extra["faults_applied"].as_u64().unwrap_or(0)
                    + s.extra["control_received"].as_u64().unwrap_or(0)
            })
            .unwrap_or(0)
    };
    let before = count();
    for _ in 0..20 {
        tx.publish(clock.now().micros(), body)?;
        tx.notify()?;
        let deadline = Instant::now() + Duration::from_millis(250);
        while Instant::now() < deadline {
            if count() > before {
                return Ok(true);
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }
    Ok(false)
}
