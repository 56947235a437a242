//! The one action pipeline holds: the same timeline against the same swarm state resolves to
//! the same effects in the simulation (`Sim::apply`, building its view from its slots and the
//! world) and live (the supervisor's pure `swarm_view` from its children and the world's
//! plugged set, then the same resolver with the same seeded stream).
//!
//! Each step sets one random truth on both sides (per module: process alive, stopped; the
//! plugged set is the simulated world's, which a reconfiguration of the timeline changes),
//! checks the two views are equal, then resolves one random action on each. One of the
//! scenarios is the self-reassembly robot, whose clusters' controllers and cameras the targets
//! `submodule:C`, `camera:C`, `cluster:C` and the floor's actions name.

use std::collections::BTreeSet;

use proptest::prelude::*;

use bus::sae::SaeFault;
use bus::{ModuleAddr, ProcessName};
use launch::supervisor::{ChildState, swarm_view};
use scenarios::action::{self, Effect};
use scenarios::{Action, Rate, RobotOptions, Scenario, Target};
use sim::{Sim, SimConfig};

fn target(ids: Vec<ModuleAddr>) -> impl Strategy<Value = Target> {
    prop_oneof![
        proptest::sample::select(ids).prop_map(Target::Node),
        any::<u8>().prop_map(Target::node),
        (1u8..=9).prop_map(Target::Virtual),
        Just(Target::Coordinator),
        Just(Target::Random),
        Just(Target::Minority),
        Just(Target::Majority),
        Just(Target::All),
        (0u8..2).prop_map(Target::Wire),
        Just(Target::World),
        (0u8..2).prop_map(Target::Submodule),
        (0u8..4).prop_map(Target::Camera),
        (0u8..4).prop_map(Target::Cluster),
    ]
}

fn action(ids: Vec<ModuleAddr>) -> impl Strategy<Value = Action> {
    let t = move || target(ids.clone());
    let rate = || (0u32..=1_000_000).prop_map(Rate);
    let group = || proptest::collection::vec(0u8..12, 0..4);
    prop_oneof![
        t().prop_map(Action::Kill),
        t().prop_map(Action::Restart),
        t().prop_map(Action::Pause),
        t().prop_map(Action::Resume),
        (t(), rate()).prop_map(|(target, rate)| Action::Drop { target, rate }),
        (t(), rate()).prop_map(|(target, rate)| Action::Corrupt { target, rate }),
        (t(), any::<u8>()).prop_map(|(target, byte)| Action::Lie { target, byte }),
        (t(), proptest::collection::vec(1u8..=10, 0..3))
            .prop_map(|(target, ports)| Action::IrBreak { target, ports }),
        (t(), rate()).prop_map(|(target, rate)| Action::IrNoise { target, rate }),
        (t(), -9000i16..=9000).prop_map(|(target, centideg)| Action::Servo { target, centideg }),
        (0u8..2, group(), group()).prop_map(|(segment, a, b)| Action::Cut { segment, a, b }),
        Just(Action::Heal),
        any::<u8>().prop_map(Action::Broadcast),
        proptest::option::of(any::<u8>()).prop_map(Action::Jam),
        proptest::sample::select(vec!["Tee", "Snake", "Hexapod"])
            .prop_map(|n| Action::Reconfigure(n.into())),
        (1u32..=1000).prop_map(|strength_pct| Action::Kick { strength_pct }),
        (0u8..4).prop_map(|c| Action::Sae(SaeFault::CameraBlind(c))),
        (0u8..4).prop_map(|c| Action::Sae(SaeFault::LedDead(c))),
        (0u8..4).prop_map(|c| Action::Sae(SaeFault::Undock(c))),
    ]
}

/// A chain of 3..=8 modules, the robot that reconfigures (6 modules, 2 of them spares), or
/// the self-reassembly robot (three clusters of four, each with its controller and camera).
fn scenario(kind: u8, seed: u64) -> Scenario {
    match kind {
        7 => Scenario::resolve("sae3").expect("built-in scenario"),
        0 => {
            let mut s = Scenario::resolve("reconfigure").expect("built-in scenario");
            s.configure_robot(&RobotOptions::default(), seed)
                .expect("placed");
            s
        }
        n => Scenario::chain(2 + n as usize),
    }
}

/// One step: per module (alive, stopped), and the action.
type Step = (Vec<(bool, bool)>, Action);

fn steps() -> impl Strategy<Value = (u8, u64, Vec<Step>)> {
    (0u8..=7, any::<u64>()).prop_flat_map(|(kind, seed)| {
        let ids = scenario(kind, seed).module_ids();
        let n = ids.len();
        let step = (
            proptest::collection::vec((any::<bool>(), any::<bool>()), n),
            action(ids),
        );
        (
            Just(kind),
            Just(seed),
            proptest::collection::vec(step, 1..10),
        )
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(96))]

    #[test]
    fn the_same_timeline_against_the_same_swarm_resolves_alike_in_the_simulation_and_live(
        (kind, seed, steps) in steps()
    ) {
        let s = scenario(kind, seed);
        let mut sim = Sim::new(&SimConfig::new(s.clone(), seed));
        // The launcher's stream, started from the run's seed as `Supervisor::new` does.
        let mut live_rng = action::rng_for(seed);
        let robot = s.robot.is_some();
        let clusters: Vec<u8> = s
            .sae
            .iter()
            .flat_map(|sae| sae.clusters.iter().map(|c| c.index))
            .collect();
        // The wires and the world the timeline killed: the supervisor holds a deliberately
        // killed process down until a restart, as the simulation does.
        let mut down: BTreeSet<ProcessName> = BTreeSet::new();
        for (truth, a) in steps {
            // The world's truth of which modules are plugged in, polled by both sides.
            let plugged: BTreeSet<ModuleAddr> = s
                .module_ids()
                .into_iter()
                .filter(|a| sim.world.is_plugged(*a))
                .collect();
            let mut children: Vec<ChildState> = s
                .segments()
                .into_iter()
                .map(|seg| ChildState {
                    name: ProcessName::Wire(seg),
                    running: !down.contains(&ProcessName::Wire(seg)),
                    stopped: false,
                })
                .collect();
            children.push(ChildState {
                name: ProcessName::World,
                running: !down.contains(&ProcessName::World),
                stopped: false,
            });
            if robot {
                children.push(ChildState {
                    name: ProcessName::Submodule(0),
                    running: true,
                    stopped: false,
                });
            }
            // A self-reassembly run's controller and camera per cluster, as the supervisor
            // spawns them.
            for c in &clusters {
                for name in [ProcessName::Submodule(*c), ProcessName::Camera(*c)] {
                    children.push(ChildState {
                        name,
                        running: !down.contains(&name),
                        stopped: false,
                    });
                }
            }
            for (m, (alive, stopped)) in s.modules.iter().zip(&truth) {
                // A spare's process runs live, unplugged; the simulation keeps its slot down.
                let alive = *alive || !plugged.contains(&m.addr());
                children.push(ChildState {
                    name: ProcessName::Module(m.addr()),
                    running: alive,
                    stopped: *stopped,
                });
                let slot = sim.modules.get_mut(&m.id).expect("a slot per module");
                slot.alive = alive && plugged.contains(&m.addr());
                slot.paused = *stopped;
            }
            let live_view = swarm_view(&children, &plugged);
            prop_assert_eq!(&sim.view(), &live_view, "one swarm, one view");
            let live: Vec<Effect> =
                action::resolve(&a, &live_view, &mut live_rng).unwrap_or_default();
            for e in &live {
                match e {
                    Effect::Signal { process: p @ (ProcessName::Wire(_) | ProcessName::World), signal: action::Signal::Kill } => {
                        down.insert(*p);
                    }
                    // A self-reassembly cluster's controller and camera, killed, stay down too.
                    Effect::Signal {
                        process: p @ (ProcessName::Submodule(c) | ProcessName::Camera(c)),
                        signal: action::Signal::Kill,
                    } if clusters.contains(c) => {
                        down.insert(*p);
                    }
                    Effect::Restart(p) => {
                        down.remove(p);
                    }
                    _ => {}
                }
            }
            sim.apply(&a);
            let simulated = &sim.applied.last().expect("applied").2;
            prop_assert_eq!(simulated, &live, "{:?}", a);
        }
    }
}
