//! The one action pipeline: an [`Action`] and its [`Target`], resolved against one view of the
//! swarm ([`SwarmView`]) into [`Effect`]s, plain values that a carrier carries out.
//!
//! Three carriers exist and none of them decides anything: the deterministic simulation
//! (`sim::Sim::apply`), the launcher's timeline and its request folder (`ckbot chaos`, `ckbot
//! top`'s restart). Each builds a [`SwarmView`] from what it knows, calls [`resolve`] with the
//! run's one random stream ([`rng_for`]), and does what the effects say: signal a process,
//! restart it, send a fault to a module, a control to a wire, a command to the world, a servo
//! command on CAN. So a timeline replayed on virtual time picks the same modules and the same
//! fault coins as it did live (a property test in `launch/tests/one_pipeline.rs` holds the two
//! view builders to that).
//!
//! Pure: no IPC, no clock, no randomness of its own.
//!
//! # What the targets mean
//!
//! - `coordinator` is the module the live swarm treats as coordinator: the lowest id still
//!   heart-beating (alive, not paused, plugged in; dissertation 4.4). `vN` is the N-th of the
//!   ordered heart-beating ids.
//! - `all`, `minority` (floor((n-1)/2)), `majority` (floor(n/2)+1) and `random` (one) choose
//!   among the plugged-in modules the action can reach (a robot's spares in their box are never
//!   chosen): a signal (`kill`, `pause`, `resume`) reaches every live process, paused ones
//!   included; `restart` reaches dead ones too; a module fault (`drop`, `corrupt`, `lie`,
//!   `servo`) only running ones (a frozen process reads no control channel); a receiver fault
//!   (`ir-break`, `ir-noise`) every module, because the world carries it out on hardware.
//! - A node id names that module whatever its plugging, if the action can reach it.
//! - `wire:N`, `world`, `submodule:C`, `camera:C` name those processes; module faults refuse
//!   them.
//! - `cluster:C` names every process of cluster C of the self-reassembly robot: the modules of
//!   its CAN segment C (whatever their plugging, as a node id), then its controller
//!   `submodule:C` and its camera `camera:C`, each if the action can reach it. A module fault
//!   reaches its modules only. The segment's wire is the cable, not a part of the cluster.
//!
//! # The self-reassembly floor
//!
//! `kick[:strength]` and the cluster faults (`camera-blind:C`, `led-dead:C`, `undock:C`) are
//! world commands. A run has the floor when it has camera processes (one per cluster, which
//! only a scenario of `[[cluster]]` tables starts), so a kick on a run with none, or a fault
//! on a cluster with no camera, is refused rather than ignored by a world without clusters.

use std::fmt;

use bus::rng::Rng;
use bus::sae::SaeFault;
use bus::wire::Cut;
use bus::{FaultCmd, ModuleAddr, NodeId, PortSet, ProcessName};

use crate::{Action, Target};

/// One module as a carrier sees it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ModuleView {
    pub node: NodeId,
    /// Its CAN segment.
    pub segment: u8,
    /// Its process exists (not killed, or restarted since).
    pub alive: bool,
    /// SIGSTOPped: it neither runs nor hears.
    pub paused: bool,
    /// Plugged into the robot's power and bus chain (a spare in its box is not).
    pub plugged: bool,
}

impl ModuleView {
    /// Its address in the run.
    pub fn addr(&self) -> ModuleAddr {
        ModuleAddr::new(self.segment, self.node)
    }

    /// Heard on the bus: the swarm's membership counts it (alive, running, plugged in).
    pub fn heartbeating(&self) -> bool {
        self.alive && !self.paused && self.plugged
    }

    /// Alive and not paused: it reads its control channel.
    pub fn running(&self) -> bool {
        self.alive && !self.paused
    }
}

/// A process that is not a module (a wire, the world, a submodule controller, a camera).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ProcessView {
    pub name: ProcessName,
    pub alive: bool,
    pub paused: bool,
}

/// One view of the swarm: every module and every other process of the run.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct SwarmView {
    /// In ascending address order, segment then node id (virtual ids and the coordinator
    /// follow it).
    pub modules: Vec<ModuleView>,
    /// Wires, the world, controllers, cameras, in ascending name order.
    pub others: Vec<ProcessView>,
}

impl SwarmView {
    /// A view from modules and other processes in any order (sorted here, so that two
    /// carriers listing the same swarm differently build the same view).
    pub fn new(mut modules: Vec<ModuleView>, mut others: Vec<ProcessView>) -> Self {
        modules.sort_by_key(|m| m.addr());
        others.sort_by_key(|p| p.name);
        SwarmView { modules, others }
    }

    pub fn module(&self, addr: ModuleAddr) -> Option<&ModuleView> {
        self.modules.iter().find(|m| m.addr() == addr)
    }

    /// The module a target's address names: that very module, or, for a bare node id (an
    /// address on segment 0) that no module of segment 0 has, the one module of the run with
    /// that node id (a run whose clusters have ids of their own, as the seed's chapter 5
    /// robots do, is written with bare ids). `None` if it names none or more than one.
    pub fn named(&self, addr: ModuleAddr) -> Option<&ModuleView> {
        let found = named_among(self.modules.iter().map(|m| m.addr()), addr)?;
        self.module(found)
    }

    pub fn process(&self, name: ProcessName) -> Option<&ProcessView> {
        self.others.iter().find(|p| p.name == name)
    }

    /// The heart-beating modules, ascending (the live ids of dissertation 4.4; segment by
    /// segment when the run has more than one).
    pub fn live_ids(&self) -> Vec<ModuleAddr> {
        self.modules
            .iter()
            .filter(|m| m.heartbeating())
            .map(|m| m.addr())
            .collect()
    }

    /// The module the live swarm treats as coordinator: the lowest heart-beating id (of the
    /// lowest segment with one).
    pub fn coordinator(&self) -> Option<ModuleAddr> {
        self.live_ids().first().copied()
    }

    /// The CAN segments that have a wire process.
    pub fn segments(&self) -> Vec<u8> {
        self.others
            .iter()
            .filter_map(|p| p.name.segment())
            .collect()
    }
}

/// The module of `modules` that the address `addr` names: that very one, or for a bare id
/// (segment 0) that no module of segment 0 has, the only module with that node id.
pub fn named_among(
    modules: impl Iterator<Item = ModuleAddr> + Clone,
    addr: ModuleAddr,
) -> Option<ModuleAddr> {
    if modules.clone().any(|m| m == addr) {
        return Some(addr);
    }
    if addr.segment != 0 {
        return None;
    }
    let mut same = modules.filter(|m| m.node == addr.node);
    match (same.next(), same.next()) {
        (Some(m), None) => Some(m),
        _ => None,
    }
}

/// A signal to a process.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Signal {
    /// SIGKILL.
    Kill,
    /// SIGSTOP.
    Stop,
    /// SIGCONT.
    Cont,
}

/// A command for the world process (the user's hand on the floor, the light and the IR).
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum WorldCommand {
    /// The broadcaster boards send this IR command byte.
    Broadcast(u8),
    /// The hand-held jammer sends this byte (`None`: off).
    Jam(Option<u8>),
    /// Re-plug the robot into this library shape.
    Reconfigure(String),
    /// A receiver fault (`IrBreak`, `IrNoise`) or `Heal` (which also clears the floor's
    /// blind cameras and dead LEDs).
    Fault(FaultCmd),
    /// The kick of chapter 5, in percent of the default kick.
    Kick { strength_pct: u32 },
    /// A fault of the self-reassembly floor.
    Sae(SaeFault),
}

/// A control for a segment's wire.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum WireControl {
    Cut(Cut),
    /// Join the segment again.
    Heal,
}

/// What a carrier does.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Effect {
    Signal {
        process: ProcessName,
        signal: Signal,
    },
    /// Kill if it runs, then start again with the same identity.
    Restart(ProcessName),
    /// A send fault (`Drop`, `Corrupt`, `Lie`) or `Heal` on the module's control channel.
    Module {
        module: ModuleAddr,
        fault: FaultCmd,
    },
    Wire {
        segment: u8,
        control: WireControl,
    },
    World(WorldCommand),
    /// A servo command on the module's CAN segment (the user's PC on the bus).
    Servo {
        node: NodeId,
        segment: u8,
        centideg: i16,
    },
    /// A run across hosts: host `host`'s bridge stops carrying the robot's traffic, or
    /// carries it again.
    Bridge {
        host: u8,
        partitioned: bool,
    },
}

impl Effect {
    /// The process this effect is about, for the record (a receiver fault travels to the
    /// world but is about the module whose receivers it breaks).
    pub fn subject(&self) -> ProcessName {
        match self {
            Effect::Signal { process, .. } | Effect::Restart(process) => *process,
            Effect::Module { module, .. } => ProcessName::Module(*module),
            Effect::Servo { node, segment, .. } => {
                ProcessName::Module(ModuleAddr::new(*segment, *node))
            }
            Effect::World(WorldCommand::Fault(
                FaultCmd::IrBreak { node, .. } | FaultCmd::IrNoise { node, .. },
            )) => ProcessName::Module(*node),
            // A blind camera is about that camera; a dead LED or an undock about the floor.
            Effect::World(WorldCommand::Sae(SaeFault::CameraBlind(c))) => ProcessName::Camera(*c),
            Effect::World(_) => ProcessName::World,
            Effect::Wire { segment, .. } => ProcessName::Wire(*segment),
            Effect::Bridge { host, .. } => ProcessName::Bridge(*host),
        }
    }
}

fn ppm(rate_ppm: u32) -> String {
    format!("{}%", rate_ppm as f64 / 1e4)
}

/// A cluster by index and role (`1 (left)`).
fn cluster(c: u8) -> String {
    match bus::sae::Role::of_index(c) {
        Some(r) => format!("{c} ({})", r.name()),
        None => c.to_string(),
    }
}

fn ids(set: &std::collections::BTreeSet<NodeId>) -> String {
    set.iter()
        .map(|n| format!("{n:#04x}"))
        .collect::<Vec<_>>()
        .join(",")
}

/// In words, with hex node ids (`ckbot chaos` prints these).
impl fmt::Display for Effect {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let command = bus::catalog::ir_command::describe;
        match self {
            Effect::Signal { process, signal } => {
                let (word, sig) = match signal {
                    Signal::Kill => ("kill", "SIGKILL"),
                    Signal::Stop => ("pause", "SIGSTOP"),
                    Signal::Cont => ("resume", "SIGCONT"),
                };
                write!(f, "{word} {process} ({sig})")
            }
            Effect::Restart(p) => write!(f, "restart {p}"),
            Effect::Module { module, fault } => {
                let m = ProcessName::Module(*module);
                match fault {
                    FaultCmd::Drop { rate_ppm, seed } => {
                        write!(
                            f,
                            "{m} drops {} of its frames (coin {seed:#x})",
                            ppm(*rate_ppm)
                        )
                    }
                    FaultCmd::Corrupt { rate_ppm, seed } => write!(
                        f,
                        "{m} corrupts {} of its frames (coin {seed:#x})",
                        ppm(*rate_ppm)
                    ),
                    FaultCmd::Lie { byte } => write!(f, "{m} lies {}", command(*byte)),
                    FaultCmd::Heal => write!(f, "{m} heals its send faults"),
                    other => write!(f, "{m} gets {other:?}"),
                }
            }
            Effect::Wire { segment, control } => {
                let w = ProcessName::Wire(*segment);
                match control {
                    WireControl::Cut(c) if c.b.is_empty() => {
                        write!(f, "{w} cuts {} from the rest", ids(&c.a))
                    }
                    WireControl::Cut(c) => write!(f, "{w} cuts {} from {}", ids(&c.a), ids(&c.b)),
                    WireControl::Heal => write!(f, "{w} joins its segment again"),
                }
            }
            Effect::World(cmd) => match cmd {
                WorldCommand::Broadcast(b) => write!(f, "world: the boards send {}", command(*b)),
                WorldCommand::Jam(Some(b)) => write!(f, "world: the jammer sends {}", command(*b)),
                WorldCommand::Jam(None) => write!(f, "world: the jammer is off"),
                WorldCommand::Reconfigure(name) => write!(f, "world: re-plug into {name}"),
                WorldCommand::Fault(FaultCmd::IrBreak { node, ports }) => {
                    let ports: Vec<String> = ports.iter().map(|p| p.to_string()).collect();
                    if ports.is_empty() {
                        write!(f, "world: every IR receiver of {node} breaks")
                    } else {
                        write!(f, "world: IR receivers {} of {node} break", ports.join(","))
                    }
                }
                WorldCommand::Fault(FaultCmd::IrNoise { node, rate_ppm }) => write!(
                    f,
                    "world: the IR receivers of {node} misread {} more",
                    ppm(*rate_ppm)
                ),
                WorldCommand::Fault(FaultCmd::Heal) => write!(f, "world: every receiver heals"),
                WorldCommand::Fault(other) => write!(f, "world gets {other:?}"),
                WorldCommand::Kick { strength_pct } => {
                    write!(
                        f,
                        "world: a kick of {strength_pct}% breaks the clusters apart"
                    )
                }
                WorldCommand::Sae(SaeFault::CameraBlind(c)) => {
                    write!(f, "world: camera {} sees nothing", cluster(*c))
                }
                WorldCommand::Sae(SaeFault::LedDead(c)) => {
                    write!(f, "world: the LED of cluster {} is dead", cluster(*c))
                }
                WorldCommand::Sae(SaeFault::Undock(c)) => {
                    write!(f, "world: cluster {} comes off every dock", cluster(*c))
                }
            },
            Effect::Servo {
                node,
                segment,
                centideg,
            } => write!(
                f,
                "servo {node:#04x} to {centideg} centidegrees (on can{segment})"
            ),
            Effect::Bridge {
                host,
                partitioned: true,
            } => write!(
                f,
                "bridge-{host}: host {host} is cut off from the others (robot traffic stops crossing)"
            ),
            Effect::Bridge {
                host,
                partitioned: false,
            } => write!(f, "bridge-{host}: host {host} joins the others again"),
        }
    }
}

/// Why an action resolved to nothing a carrier could do (`ckbot chaos` exits 2 on it).
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum Refusal {
    #[error("{action} goes to modules, not to {target}")]
    NotAModule {
        action: &'static str,
        target: Target,
    },
    #[error("{action}: no process of the run that {action} can reach matches {target}")]
    NoMatch {
        action: &'static str,
        target: Target,
    },
    #[error("cut: segment {0} has no live wire")]
    NoWire(u8),
    #[error("cut: node {node:#04x} is not a module of segment {segment}")]
    NotOnSegment { node: NodeId, segment: u8 },
    #[error("{0}: the run has no self-reassembly floor (no camera process)")]
    NoFloor(&'static str),
    #[error("{action}: the run has no cluster {cluster} (no camera-{cluster})")]
    NoCluster { action: &'static str, cluster: u8 },
    #[error(
        "partition: the run has no host {0} with a live bridge (runs across hosts: ckbot launch --hosts N)"
    )]
    NoHost(u8),
}

/// The run's one random stream for target choices and fault coins: the simulation and the
/// launcher both start it from the run's seed, so one seed picks alike in both.
pub fn rng_for(seed: u64) -> Rng {
    Rng::new(seed ^ 0xC4A0_5EED)
}

/// The coin one module's send fault flips, from the action's coin: distinct per module, the
/// same for the same seed live and on virtual time (segment 0's as before segments had ids).
pub fn fault_seed(coin: u64, module: ModuleAddr) -> u64 {
    let key = (module.segment as u64) << 8 | module.node as u64;
    coin ^ key.wrapping_mul(bus::rng::GOLDEN)
}

/// Which processes an action can reach.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Reach {
    /// A live process (kill, pause, resume).
    Live,
    /// Any process, dead ones too (restart).
    Any,
    /// A running module (send faults and servo commands).
    Running,
    /// Any module (receiver faults live in the world).
    Hardware,
}

impl Reach {
    fn of(action: &Action) -> Reach {
        match action {
            Action::Kill(_) | Action::Pause(_) | Action::Resume(_) => Reach::Live,
            Action::Restart(_) => Reach::Any,
            Action::IrBreak { .. } | Action::IrNoise { .. } => Reach::Hardware,
            _ => Reach::Running,
        }
    }

    fn module(self, m: &ModuleView) -> bool {
        match self {
            Reach::Live => m.alive,
            Reach::Any | Reach::Hardware => true,
            Reach::Running => m.running(),
        }
    }

    fn process(self, p: &ProcessView) -> bool {
        match self {
            Reach::Live => p.alive,
            Reach::Any => true,
            Reach::Running | Reach::Hardware => p.alive && !p.paused,
        }
    }
}

/// The modules (or the one other process) `target` names for `action`.
fn choose(
    action: &Action,
    target: &Target,
    view: &SwarmView,
    rng: &mut Rng,
) -> Result<Vec<ProcessName>, Refusal> {
    let reach = Reach::of(action);
    let other = |name: ProcessName| -> Result<Vec<ProcessName>, Refusal> {
        if action.module_only() {
            return Err(Refusal::NotAModule {
                action: action.name(),
                target: target.clone(),
            });
        }
        Ok(view
            .process(name)
            .filter(|p| reach.process(p))
            .map(|p| p.name)
            .into_iter()
            .collect())
    };
    let pool: Vec<ModuleAddr> = view
        .modules
        .iter()
        .filter(|m| m.plugged && reach.module(m))
        .map(|m| m.addr())
        .collect();
    let reachable = |n: ModuleAddr| view.module(n).is_some_and(|m| reach.module(m));
    let nodes: Vec<ModuleAddr> = match target {
        Target::Node(n) => view
            .named(*n)
            .map(|m| m.addr())
            .filter(|n| reachable(*n))
            .into_iter()
            .collect(),
        Target::Virtual(v) => view
            .live_ids()
            .get((*v as usize).wrapping_sub(1))
            .copied()
            .filter(|n| reachable(*n))
            .into_iter()
            .collect(),
        Target::Coordinator => view
            .coordinator()
            .filter(|n| reachable(*n))
            .into_iter()
            .collect(),
        Target::Random => rng.pick(&pool, 1),
        Target::Minority => rng.pick(&pool, pool.len().saturating_sub(1) / 2),
        Target::Majority => rng.pick(&pool, pool.len() / 2 + 1),
        Target::All => pool,
        Target::Wire(s) => return other(ProcessName::Wire(*s)),
        Target::World => return other(ProcessName::World),
        Target::Submodule(c) => return other(ProcessName::Submodule(*c)),
        Target::Camera(c) => return other(ProcessName::Camera(*c)),
        Target::Cluster(c) => {
            let modules = view
                .modules
                .iter()
                .filter(|m| m.segment == *c && reach.module(m))
                .map(|m| ProcessName::Module(m.addr()));
            // Its controller and camera, unless the action only goes to modules.
            let others = view
                .others
                .iter()
                .filter(|_| !action.module_only())
                .filter(|p| {
                    p.name == ProcessName::Submodule(*c) || p.name == ProcessName::Camera(*c)
                })
                .filter(|p| reach.process(p))
                .map(|p| p.name);
            return Ok(modules.chain(others).collect());
        }
    };
    Ok(nodes.into_iter().map(ProcessName::Module).collect())
}

/// A module's send fault or a receiver fault for the world, per target module.
fn fault_for(action: &Action, node: ModuleAddr, coin: u64) -> Option<Effect> {
    let module = |fault| {
        Some(Effect::Module {
            module: node,
            fault,
        })
    };
    let seed = fault_seed(coin, node);
    match action {
        Action::Drop { rate, .. } => module(FaultCmd::Drop {
            rate_ppm: rate.0,
            seed,
        }),
        Action::Corrupt { rate, .. } => module(FaultCmd::Corrupt {
            rate_ppm: rate.0,
            seed,
        }),
        Action::Lie { byte, .. } => module(FaultCmd::Lie { byte: *byte }),
        Action::IrBreak { ports, .. } => {
            let mut set = PortSet::empty();
            for p in ports {
                // The parser holds ports to 1..=10, which a PortSet takes.
                set.insert(*p).ok()?;
            }
            Some(Effect::World(WorldCommand::Fault(FaultCmd::IrBreak {
                node,
                ports: set,
            })))
        }
        Action::IrNoise { rate, .. } => {
            Some(Effect::World(WorldCommand::Fault(FaultCmd::IrNoise {
                node,
                rate_ppm: rate.0,
            })))
        }
        _ => None,
    }
}

/// Turns an action into what must happen, against `view`; random choices (and the coin of a
/// send fault) come from `rng`. An action that reaches nothing is a [`Refusal`]; `heal`,
/// `broadcast`, `jam` and `reconfigure` always resolve, `kick` and the cluster faults on a run
/// with the self-reassembly floor (see the module doc).
pub fn resolve(action: &Action, view: &SwarmView, rng: &mut Rng) -> Result<Vec<Effect>, Refusal> {
    let mut out = Vec::new();
    match action {
        Action::Broadcast(b) => out.push(Effect::World(WorldCommand::Broadcast(*b))),
        Action::Jam(b) => out.push(Effect::World(WorldCommand::Jam(*b))),
        Action::Reconfigure(name) => {
            out.push(Effect::World(WorldCommand::Reconfigure(name.clone())))
        }
        Action::Kick { strength_pct } => {
            if !view
                .others
                .iter()
                .any(|p| matches!(p.name, ProcessName::Camera(_)))
            {
                return Err(Refusal::NoFloor(action.name()));
            }
            out.push(Effect::World(WorldCommand::Kick {
                strength_pct: *strength_pct,
            }));
        }
        Action::Sae(fault) => {
            let (SaeFault::CameraBlind(c) | SaeFault::LedDead(c) | SaeFault::Undock(c)) = *fault;
            // A dead camera still has its lens and its cluster its LED and docks: any camera
            // process of the run, dead or alive, says the cluster is there.
            if view.process(ProcessName::Camera(c)).is_none() {
                return Err(Refusal::NoCluster {
                    action: action.name(),
                    cluster: c,
                });
            }
            out.push(Effect::World(WorldCommand::Sae(*fault)));
        }
        Action::Cut { segment, a, b } => {
            if !view
                .process(ProcessName::Wire(*segment))
                .is_some_and(|w| w.alive)
            {
                return Err(Refusal::NoWire(*segment));
            }
            if let Some(n) = a
                .iter()
                .chain(b)
                .find(|n| view.module(ModuleAddr::new(*segment, **n)).is_none())
            {
                return Err(Refusal::NotOnSegment {
                    node: *n,
                    segment: *segment,
                });
            }
            out.push(Effect::Wire {
                segment: *segment,
                control: WireControl::Cut(Cut {
                    a: a.iter().copied().collect(),
                    b: b.iter().copied().collect(),
                }),
            });
        }
        Action::Partition(host) => {
            if !view
                .process(ProcessName::Bridge(*host))
                .is_some_and(|b| b.alive)
            {
                return Err(Refusal::NoHost(*host));
            }
            out.push(Effect::Bridge {
                host: *host,
                partitioned: true,
            });
        }
        Action::Heal => {
            // A partitioned host joins the others again first: all that follows crosses.
            out.extend(
                view.others
                    .iter()
                    .filter(|p| p.alive)
                    .filter_map(|p| match p.name {
                        ProcessName::Bridge(host) => Some(Effect::Bridge {
                            host,
                            partitioned: false,
                        }),
                        _ => None,
                    }),
            );
            // Paused processes run on first, so each hears the heal that follows.
            let paused = view
                .modules
                .iter()
                .filter(|m| m.alive && m.paused)
                .map(|m| ProcessName::Module(m.addr()))
                .chain(
                    view.others
                        .iter()
                        .filter(|p| p.alive && p.paused)
                        .map(|p| p.name),
                );
            out.extend(paused.map(|process| Effect::Signal {
                process,
                signal: Signal::Cont,
            }));
            out.push(Effect::World(WorldCommand::Fault(FaultCmd::Heal)));
            out.extend(
                view.modules
                    .iter()
                    .filter(|m| m.alive)
                    .map(|m| Effect::Module {
                        module: m.addr(),
                        fault: FaultCmd::Heal,
                    }),
            );
            out.extend(
                view.others
                    .iter()
                    .filter(|p| p.alive)
                    .filter_map(|p| p.name.segment())
                    .map(|segment| Effect::Wire {
                        segment,
                        control: WireControl::Heal,
                    }),
            );
        }
        _ => {
            let target = action.target().expect("every other action has a target");
            let chosen = choose(action, target, view, rng)?;
            if chosen.is_empty() {
                return Err(Refusal::NoMatch {
                    action: action.name(),
                    target: target.clone(),
                });
            }
            let coin = match action {
                Action::Drop { .. } | Action::Corrupt { .. } => rng.next_u64(),
                _ => 0,
            };
            for process in chosen {
                let signal = |signal| Effect::Signal { process, signal };
                match action {
                    Action::Kill(_) => out.push(signal(Signal::Kill)),
                    Action::Pause(_) => out.push(signal(Signal::Stop)),
                    Action::Resume(_) => out.push(signal(Signal::Cont)),
                    Action::Restart(_) => out.push(Effect::Restart(process)),
                    Action::Servo { centideg, .. } => {
                        if let Some(m) = process.module_addr().and_then(|n| view.module(n)) {
                            out.push(Effect::Servo {
                                node: m.node,
                                segment: m.segment,
                                centideg: *centideg,
                            });
                        }
                    }
                    _ => out.extend(
                        process
                            .module_addr()
                            .and_then(|n| fault_for(action, n, coin)),
                    ),
                }
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Rate, parse_action};

    fn module(node: NodeId, alive: bool, paused: bool, plugged: bool) -> ModuleView {
        ModuleView {
            node,
            segment: 0,
            alive,
            paused,
            plugged,
        }
    }

    fn process(name: ProcessName) -> ProcessView {
        ProcessView {
            name,
            alive: true,
            paused: false,
        }
    }

    /// 0x10 paused, 0x11 an unplugged spare, 0x12 dead, 0x13..=0x16 running.
    fn swarm() -> SwarmView {
        SwarmView::new(
            vec![
                module(0x16, true, false, true),
                module(0x10, true, true, true),
                module(0x11, true, false, false),
                module(0x12, false, false, true),
                module(0x13, true, false, true),
                module(0x14, true, false, true),
                module(0x15, true, false, true),
            ],
            vec![
                process(ProcessName::World),
                process(ProcessName::Wire(0)),
                process(ProcessName::Submodule(0)),
            ],
        )
    }

    fn run(text: &str) -> Result<Vec<Effect>, Refusal> {
        resolve(&parse_action(text).unwrap(), &swarm(), &mut rng_for(7))
    }

    fn subjects(text: &str) -> Vec<String> {
        run(text)
            .unwrap()
            .iter()
            .map(|e| e.subject().to_string())
            .collect()
    }

    #[test]
    fn the_coordinator_is_the_lowest_heart_beating_id_never_a_paused_spare_or_dead_module() {
        assert_eq!(swarm().coordinator(), Some(0x13.into()));
        assert_eq!(subjects("kill:coordinator"), ["module-0x13"]);
        assert_eq!(
            run("kill:coordinator").unwrap(),
            [Effect::Signal {
                process: ProcessName::module(0x13),
                signal: Signal::Kill
            }]
        );
        // v3 is the third heart-beating id.
        let live: Vec<NodeId> = swarm().live_ids().iter().map(|a| a.node).collect();
        assert_eq!(live, [0x13, 0x14, 0x15, 0x16]);
        assert_eq!(subjects("pause:v3"), ["module-0x15"]);
        assert!(matches!(
            run("kill:v5"),
            Err(Refusal::NoMatch { action: "kill", .. })
        ));
    }

    #[test]
    fn all_chooses_among_plugged_modules_and_paused_ones_count_for_signals_not_for_faults() {
        assert_eq!(
            subjects("kill:all"),
            [
                "module-0x10",
                "module-0x13",
                "module-0x14",
                "module-0x15",
                "module-0x16"
            ]
        );
        assert_eq!(
            subjects("restart:all"),
            [
                "module-0x10",
                "module-0x12",
                "module-0x13",
                "module-0x14",
                "module-0x15",
                "module-0x16"
            ],
            "a restart brings the dead back"
        );
        assert_eq!(
            subjects("lie:all:walk"),
            ["module-0x13", "module-0x14", "module-0x15", "module-0x16"],
            "a frozen process reads no control channel"
        );
        assert_eq!(
            subjects("ir-break:all").len(),
            6,
            "receivers are hardware: the dead and the paused keep theirs broken"
        );
        // Minority and majority are sized on the same pool.
        assert_eq!(subjects("pause:minority").len(), 2);
        assert_eq!(subjects("pause:majority").len(), 3);
        assert_eq!(subjects("drop:random:0.5").len(), 1);
        // A node id reaches a spare, not a dead process for a signal.
        assert_eq!(subjects("lie:0x11:walk"), ["module-0x11"]);
        assert!(run("pause:0x12").is_err());
        assert_eq!(subjects("restart:0x12"), ["module-0x12"]);
        assert!(run("drop:0x10:0.5").is_err(), "paused");
        assert!(run("kill:0x99").is_err());
    }

    #[test]
    fn one_seed_gives_the_same_choices_and_coins_and_the_coin_differs_per_module() {
        let a = run("corrupt:majority:0.2").unwrap();
        assert_eq!(a, run("corrupt:majority:0.2").unwrap());
        let seeds: Vec<u64> = a
            .iter()
            .map(|e| match e {
                Effect::Module {
                    fault: FaultCmd::Corrupt { seed, rate_ppm },
                    ..
                } => {
                    assert_eq!(*rate_ppm, 200_000);
                    *seed
                }
                other => panic!("{other:?}"),
            })
            .collect();
        assert!(seeds.windows(2).all(|w| w[0] != w[1]), "{seeds:x?}");
        let other = resolve(
            &parse_action("corrupt:majority:0.2").unwrap(),
            &swarm(),
            &mut rng_for(8),
        )
        .unwrap();
        assert_ne!(a, other, "another seed flips other coins");
    }

    #[test]
    fn processes_that_are_not_modules_take_signals_and_refuse_module_faults() {
        assert_eq!(
            run("kill:wire:0").unwrap(),
            [Effect::Signal {
                process: ProcessName::Wire(0),
                signal: Signal::Kill
            }]
        );
        assert_eq!(
            run("restart:submodule:0").unwrap(),
            [Effect::Restart(ProcessName::Submodule(0))]
        );
        assert!(matches!(
            run("drop:world:0.1"),
            Err(Refusal::NotAModule { .. })
        ));
        assert!(matches!(run("kill:wire:3"), Err(Refusal::NoMatch { .. })));
    }

    #[test]
    fn a_partition_reaches_a_hosts_bridge_and_heal_joins_every_host_again_first() {
        // One machine: no bridge, so no host to cut off.
        assert_eq!(run("partition:1"), Err(Refusal::NoHost(1)));
        let mut view = swarm();
        view.others.extend([
            process(ProcessName::Bridge(0)),
            process(ProcessName::Bridge(1)),
        ]);
        let on = |text: &str| resolve(&parse_action(text).unwrap(), &view, &mut rng_for(7));
        assert_eq!(
            on("partition:1").unwrap(),
            [Effect::Bridge {
                host: 1,
                partitioned: true
            }]
        );
        assert_eq!(on("partition:2"), Err(Refusal::NoHost(2)));
        let heal = on("heal").unwrap();
        assert_eq!(
            heal[..2],
            [
                Effect::Bridge {
                    host: 0,
                    partitioned: false
                },
                Effect::Bridge {
                    host: 1,
                    partitioned: false
                }
            ],
            "the hosts join first, so every other heal crosses"
        );
        assert_eq!(
            parse_action("partition:1").unwrap().to_string(),
            "partition:1"
        );
        assert!(parse_action("partition").is_err());
        assert!(parse_action("partition:x").is_err());
    }

    #[test]
    fn heal_resumes_the_paused_then_clears_every_module_the_world_and_each_wire() {
        let e = run("heal").unwrap();
        assert_eq!(
            e[0],
            Effect::Signal {
                process: ProcessName::module(0x10),
                signal: Signal::Cont
            }
        );
        assert_eq!(e[1], Effect::World(WorldCommand::Fault(FaultCmd::Heal)));
        let healed: Vec<NodeId> = e
            .iter()
            .filter_map(|e| match e {
                Effect::Module {
                    module,
                    fault: FaultCmd::Heal,
                } => Some(module.node),
                _ => None,
            })
            .collect();
        assert_eq!(healed, [0x10, 0x11, 0x13, 0x14, 0x15, 0x16]);
        assert_eq!(
            e.last(),
            Some(&Effect::Wire {
                segment: 0,
                control: WireControl::Heal
            })
        );
    }

    #[test]
    fn a_cut_names_modules_of_its_segment_on_a_live_wire() {
        assert_eq!(
            run("cut:0:0x13,0x14:rest").unwrap(),
            [Effect::Wire {
                segment: 0,
                control: WireControl::Cut(Cut {
                    a: [0x13, 0x14].into(),
                    b: Default::default()
                })
            }]
        );
        assert_eq!(run("cut:1:0x13"), Err(Refusal::NoWire(1)));
        assert_eq!(
            run("cut:0:0x13:0x99"),
            Err(Refusal::NotOnSegment {
                node: 0x99,
                segment: 0
            })
        );
    }

    /// Three clusters of two modules (0x10.. on segment 0, 0x20.. on 1, 0x30.. on 2), each with
    /// its wire, controller and camera; 0x21 is dead, 0x30 paused, camera 2 paused, camera 1
    /// dead.
    fn sae_swarm() -> SwarmView {
        let mut modules = Vec::new();
        let mut others = vec![process(ProcessName::World)];
        for c in 0..3u8 {
            for i in 0..2u8 {
                let node = 0x10 * (c + 1) + i;
                let mut m = module(node, node != 0x21, node == 0x30, true);
                m.segment = c;
                modules.push(m);
            }
            others.push(process(ProcessName::Wire(c)));
            others.push(process(ProcessName::Submodule(c)));
            others.push(ProcessView {
                name: ProcessName::Camera(c),
                alive: c != 1,
                paused: c == 2,
            });
        }
        SwarmView::new(modules, others)
    }

    fn sae_run(text: &str) -> Result<Vec<Effect>, Refusal> {
        resolve(&parse_action(text).unwrap(), &sae_swarm(), &mut rng_for(7))
    }

    fn sae_subjects(text: &str) -> Vec<String> {
        sae_run(text)
            .unwrap()
            .iter()
            .map(|e| e.subject().to_string())
            .collect()
    }

    #[test]
    fn a_camera_is_a_process_target_and_refuses_module_faults() {
        assert_eq!(
            sae_run("kill:camera:0").unwrap(),
            [Effect::Signal {
                process: ProcessName::Camera(0),
                signal: Signal::Kill
            }]
        );
        assert_eq!(
            sae_run("restart:camera:left").unwrap(),
            [Effect::Restart(ProcessName::Camera(1))],
            "a restart brings a dead camera back"
        );
        assert!(matches!(
            sae_run("pause:camera:1"),
            Err(Refusal::NoMatch {
                action: "pause",
                ..
            })
        ));
        assert_eq!(
            sae_run("resume:camera:2").unwrap(),
            [Effect::Signal {
                process: ProcessName::Camera(2),
                signal: Signal::Cont
            }]
        );
        assert!(matches!(
            sae_run("drop:camera:0:0.5"),
            Err(Refusal::NotAModule { action: "drop", .. })
        ));
        assert!(matches!(run("kill:camera:0"), Err(Refusal::NoMatch { .. })));
    }

    #[test]
    fn a_cluster_is_its_modules_controller_and_camera_and_module_faults_reach_its_modules() {
        assert_eq!(
            sae_subjects("kill:cluster:0"),
            ["module-0x10", "module-0x11", "submodule-0", "camera-0"]
        );
        assert_eq!(
            sae_run("kill:cluster:0").unwrap()[2],
            Effect::Signal {
                process: ProcessName::Submodule(0),
                signal: Signal::Kill
            }
        );
        // The dead module and the dead camera of cluster 1 take no signal but a restart.
        assert_eq!(
            sae_subjects("pause:cluster:1"),
            ["module-can1-0x20", "submodule-1"]
        );
        assert_eq!(
            sae_run("restart:cluster:left").unwrap(),
            [
                Effect::Restart(ProcessName::Module(ModuleAddr::new(1, 0x20))),
                Effect::Restart(ProcessName::Module(ModuleAddr::new(1, 0x21))),
                Effect::Restart(ProcessName::Submodule(1)),
                Effect::Restart(ProcessName::Camera(1)),
            ]
        );
        assert_eq!(
            sae_subjects("resume:cluster:2"),
            [
                "module-can2-0x30",
                "module-can2-0x31",
                "submodule-2",
                "camera-2"
            ]
        );
        // A send fault reaches the running modules only, never the controller or the camera.
        assert_eq!(sae_subjects("drop:cluster:2:0.5"), ["module-can2-0x31"]);
        assert_eq!(
            sae_subjects("ir-break:cluster:1"),
            ["module-can1-0x20", "module-can1-0x21"],
            "receivers are hardware"
        );
        assert_eq!(
            sae_run("servo:cluster:0:4500").unwrap(),
            [
                Effect::Servo {
                    node: 0x10,
                    segment: 0,
                    centideg: 4500
                },
                Effect::Servo {
                    node: 0x11,
                    segment: 0,
                    centideg: 4500
                }
            ]
        );
        // On a run of one segment, cluster 0 is that segment's modules (the spare in its box
        // too, as a node id names it) and its controller.
        assert_eq!(
            subjects("lie:cluster:0:walk"),
            [
                "module-0x11",
                "module-0x13",
                "module-0x14",
                "module-0x15",
                "module-0x16"
            ]
        );
        assert_eq!(subjects("kill:cluster:0").last().unwrap(), "submodule-0");
        assert!(matches!(
            run("kill:cluster:2"),
            Err(Refusal::NoMatch { action: "kill", .. })
        ));
    }

    #[test]
    fn the_kick_and_the_cluster_faults_are_world_commands_on_a_run_with_cameras() {
        assert_eq!(
            sae_run("kick:0.5").unwrap(),
            [Effect::World(WorldCommand::Kick { strength_pct: 50 })]
        );
        assert_eq!(
            sae_run("kick").unwrap(),
            [Effect::World(WorldCommand::Kick { strength_pct: 100 })]
        );
        let blind = sae_run("camera-blind:right").unwrap();
        assert_eq!(
            blind,
            [Effect::World(WorldCommand::Sae(SaeFault::CameraBlind(2)))]
        );
        assert_eq!(blind[0].subject(), ProcessName::Camera(2));
        assert_eq!(blind[0].to_string(), "world: camera 2 (right) sees nothing");
        // The camera of cluster 1 is dead: its LED and its docks are still there.
        let led = sae_run("led-dead:1").unwrap();
        assert_eq!(
            led,
            [Effect::World(WorldCommand::Sae(SaeFault::LedDead(1)))]
        );
        assert_eq!(led[0].subject(), ProcessName::World);
        assert_eq!(
            sae_run("undock:0").unwrap(),
            [Effect::World(WorldCommand::Sae(SaeFault::Undock(0)))]
        );
        // A run without cameras has no floor to kick.
        assert_eq!(run("kick"), Err(Refusal::NoFloor("kick")));
        assert_eq!(
            run("undock:2"),
            Err(Refusal::NoCluster {
                action: "undock",
                cluster: 2
            })
        );
        assert!(
            run("camera-blind:0")
                .unwrap_err()
                .to_string()
                .contains("no cluster 0")
        );
        // Heal resumes the paused camera too, and the world's heal clears the floor's faults.
        let e = sae_run("heal").unwrap();
        assert!(e.contains(&Effect::Signal {
            process: ProcessName::Camera(2),
            signal: Signal::Cont
        }));
        assert!(e.contains(&Effect::World(WorldCommand::Fault(FaultCmd::Heal))));
    }

    #[test]
    fn servo_receiver_faults_and_world_commands_carry_their_values() {
        assert_eq!(
            run("servo:0x14:4500").unwrap(),
            [Effect::Servo {
                node: 0x14,
                segment: 0,
                centideg: 4500
            }]
        );
        let e = run("ir-noise:0x12:0.05").unwrap();
        assert_eq!(
            e,
            [Effect::World(WorldCommand::Fault(FaultCmd::IrNoise {
                node: 0x12.into(),
                rate_ppm: 50_000
            }))]
        );
        assert_eq!(e[0].subject(), ProcessName::module(0x12));
        assert_eq!(
            resolve(&Action::Jam(None), &SwarmView::default(), &mut rng_for(1)).unwrap(),
            [Effect::World(WorldCommand::Jam(None))]
        );
        let d = Action::Drop {
            target: Target::node(0x13),
            rate: Rate(1),
        };
        let e = resolve(&d, &swarm(), &mut rng_for(1)).unwrap();
        assert!(e[0].to_string().contains("module-0x13 drops"), "{}", e[0]);
    }

    /// Two chains that both have node 0x05: a bare id is segment 0's, `can1-` the other's.
    #[test]
    fn a_bare_id_is_segment_zeros_and_a_segment_prefix_names_the_other() {
        let m = |segment, node| ModuleView {
            node,
            segment,
            alive: true,
            paused: false,
            plugged: true,
        };
        let wire = |s| ProcessView {
            name: ProcessName::Wire(s),
            alive: true,
            paused: false,
        };
        let view = SwarmView::new(
            vec![m(1, 0x05), m(0, 0x05), m(1, 0x06)],
            vec![wire(0), wire(1)],
        );
        let outcome = |text: &str| resolve(&parse_action(text).unwrap(), &view, &mut rng_for(3));
        let subjects = |text: &str| -> Vec<String> {
            outcome(text)
                .unwrap()
                .iter()
                .map(|e| e.subject().to_string())
                .collect()
        };
        assert_eq!(subjects("kill:0x05"), ["module-0x05"]);
        assert_eq!(subjects("kill:can1-0x05"), ["module-can1-0x05"]);
        assert_eq!(
            subjects("kill:0x06"),
            ["module-can1-0x06"],
            "the run's only 0x06"
        );
        assert!(outcome("kill:can2-0x05").is_err(), "no segment 2");
        // A cut names node ids of its own segment.
        assert!(outcome("cut:1:0x06:rest").is_ok());
        assert_eq!(
            outcome("cut:0:0x06:rest"),
            Err(Refusal::NotOnSegment {
                node: 0x06,
                segment: 0
            })
        );
        // Send-fault coins differ between the two modules 0x05.
        assert_ne!(
            fault_seed(9, ModuleAddr::new(0, 5)),
            fault_seed(9, ModuleAddr::new(1, 5))
        );
        assert_eq!(view.coordinator(), Some(ModuleAddr::new(0, 5)));
    }
}
