//! The self-reassembly judge: what `summary.json`'s `sae` section says of a run, from the
//! world's truth (never from what the controllers believe) and the controllers' phase
//! timelines. The launcher and the simulation call the same [`judge`].
//!
//! A three-cluster run has **reassembled** when, after the last kick, both legs are docked, the
//! torso is upright and it has walked at least [`WALKED_M`] since it stood up; a two-cluster run
//! (`sae-dock`) when its one dock holds and both controllers confirmed it by IR. Anything else is
//! **failed** (a cause that makes success impossible: a dead cluster, a blind camera, a dead LED,
//! a pulled dock) or **timeout** (the run ended on the way), with the cause from a fixed list.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use bus::ModuleAddr;
use bus::sae::Role;
use submodule_actor::SaeEvent;
use submodule_actor::sae::Phase;
use world::Link;
use world::sae::{SaeSetup, SaeTruth};

/// How far the reassembled robot must walk (issue: "walked at least 10 cm").
pub const WALKED_M: f64 = 0.10;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Outcome {
    Reassembled,
    Timeout,
    Failed,
}

impl Outcome {
    /// The word `summary.json` uses.
    pub fn name(self) -> &'static str {
        match self {
            Outcome::Reassembled => "reassembled",
            Outcome::Timeout => "timeout",
            Outcome::Failed => "failed",
        }
    }
}

impl Cause {
    /// The word `summary.json` uses.
    pub fn name(self) -> &'static str {
        match self {
            Cause::ClusterDead => "cluster-dead",
            Cause::CameraBlind => "camera-blind",
            Cause::LedDead => "led-dead",
            Cause::Undocked => "undocked",
            Cause::NoSighting => "no-sighting",
            Cause::DockFailed => "dock-failed",
            Cause::NotDocked => "not-docked",
            Cause::NotUpright => "not-upright",
            Cause::NoWalk => "no-walk",
            Cause::Unconfirmed => "unconfirmed",
        }
    }
}

/// Why a run did not reassemble (a fixed list, first match wins in this order).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Cause {
    /// Every process of a cluster, or its controller, was dead at the end.
    ClusterDead,
    /// A camera was blind at the end.
    CameraBlind,
    /// An LED was dead at the end.
    LedDead,
    /// A dock was pulled apart (`undock`) and not made again.
    Undocked,
    /// A cluster never saw a target after the last kick.
    NoSighting,
    /// Docking attempts were made but the docks are not all there.
    DockFailed,
    /// A cluster is still searching or approaching (no docking attempt yet).
    NotDocked,
    /// Both legs docked, but the torso never stood up.
    NotUpright,
    /// Stood up but did not walk far enough.
    NoWalk,
    /// The docks the world holds are not the ones the controllers confirmed.
    Unconfirmed,
}

/// One phase change of a controller.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PhaseChange {
    pub sim_s: f64,
    pub phase: Phase,
    pub decision: String,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ClusterReport {
    pub index: u8,
    pub role: Role,
    pub phases: Vec<PhaseChange>,
    pub attempts: u32,
    pub confirmed_ports: Vec<u8>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DockReport {
    pub sim_s: f64,
    /// `node:port` of both faces, hex ids (`0xa1:3`).
    pub faces: [String; 2],
    pub clusters: [u8; 2],
    pub ended_s: Option<f64>,
    /// Attempts the docking cluster (the one that is not the torso) needed for it.
    pub attempts: Option<u32>,
}

/// The `sae` section of `summary.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SaeReport {
    pub clusters_n: usize,
    pub kicks: Vec<f64>,
    pub outcome: Outcome,
    pub cause: Option<Cause>,
    /// From the last kick (or the start) to the moment the judge's goal held.
    pub kick_to_walking_s: Option<f64>,
    pub reassembled_at_s: Option<f64>,
    pub docks: Vec<DockReport>,
    pub clusters: Vec<ClusterReport>,
    /// The final shape (chains plus docks) is the SAE configuration, up to relabelling.
    pub shape_recognised: bool,
    pub walked_m: f64,
}

/// What the judge is shown.
pub struct JudgeInputs<'a> {
    pub setup: &'a SaeSetup,
    pub truth: &'a SaeTruth,
    /// Every port link of the world at the end (chains and docks).
    pub links: &'a [Link],
    pub end_s: f64,
    /// Each cluster's controller events (of every life, in order).
    pub events: BTreeMap<u8, Vec<SaeEvent>>,
    /// Clusters with a process that was dead at the end (killed and not restarted).
    pub dead: Vec<u8>,
    /// Clusters whose camera is blind / LED dead at the end; clusters pulled apart by `undock`.
    pub blind: Vec<u8>,
    pub led_dead: Vec<u8>,
    pub undocked: Vec<u8>,
}

/// The assembled robot of fig 5.4: three chains, the left leg's module-4 port 5 face on T4's
/// port 3 face, the right leg's module-4 port 3 face on T4's port 5 face (what an assembled
/// start and a clean reassembly make; another face pairing is another configuration). Five
/// clusters add the hind legs as their mirror image on T1: hind-left port 3 on T1 port 3,
/// hind-right port 5 on T1 port 5.
pub fn expected_links(setup: &SaeSetup) -> Vec<Link> {
    let mut links: Vec<Link> = setup
        .clusters
        .iter()
        .flat_map(|c| {
            c.modules.windows(2).map(|w| Link {
                a: (w[0], 7),
                b: (w[1], 1),
            })
        })
        .collect();
    let cluster = |role: Role| setup.clusters.iter().find(|c| c.role == role);
    if let Some(t) = cluster(Role::Torso) {
        let (t4, t1) = (t.modules[3], t.modules[0]);
        for (role, torso_face, leg_port) in [
            (Role::Left, (t4, 3), 5),
            (Role::Right, (t4, 5), 3),
            (Role::HindLeft, (t1, 3), 3),
            (Role::HindRight, (t1, 5), 5),
        ] {
            if let Some(l) = cluster(role) {
                links.push(Link {
                    a: torso_face,
                    b: (l.modules[3], leg_port),
                });
            }
        }
    }
    links
}

/// The shape of `links` over `nodes` as a port adjacency matrix (None: not one robot).
fn matrix(nodes: &[ModuleAddr], links: &[Link]) -> Option<recognition::PortAdjacencyMatrix> {
    let index = |n: ModuleAddr| nodes.iter().position(|m| *m == n);
    let l: Option<Vec<(usize, usize, u8, u8)>> = links
        .iter()
        .map(|l| Some((index(l.a.0)?, index(l.b.0)?, l.a.1, l.b.1)))
        .collect();
    recognition::PortAdjacencyMatrix::from_links(nodes.len(), &l?).ok()
}

/// Whether `links` make the SAE configuration of `setup` (same canonical form).
pub fn is_sae_shape(setup: &SaeSetup, links: &[Link]) -> bool {
    let nodes: Vec<ModuleAddr> = setup.clusters.iter().flat_map(|c| c.modules).collect();
    match (
        matrix(&nodes, links),
        matrix(&nodes, &expected_links(setup)),
    ) {
        (Some(a), Some(b)) => {
            recognition::canonical_form(&a).code == recognition::canonical_form(&b).code
        }
        _ => false,
    }
}

/// A face as `0x21:3`: chapter 5's clusters have node ids of their own, so the id names it.
fn hex_face((n, p): (ModuleAddr, u8)) -> String {
    format!("{:#04x}:{p}", n.node)
}

pub fn judge(i: &JudgeInputs) -> SaeReport {
    let n = i.setup.clusters.len();
    let last_kick = i.truth.kicks.last().map(|k| k.0);
    let since = last_kick.unwrap_or(0.0);
    let current: Vec<_> = i.truth.current_docks().collect();
    // Docks of a leg on the torso (a leg on the other leg is no step toward the robot). The
    // torso is whichever cluster the world finds with two on its front faces.
    let torso_index = i.truth.torso.unwrap_or(0);
    let on_torso = current
        .iter()
        .filter(|d| d.clusters.0 == torso_index || d.clusters.1 == torso_index)
        .count();
    let torso = i
        .truth
        .clusters
        .iter()
        .find(|c| Some(c.index) == i.truth.torso)
        .or_else(|| i.truth.clusters.iter().find(|c| c.role == Role::Torso));
    // When the goal first held after the last kick.
    let reassembled_at = if n >= 3 {
        reassembled_at(i.truth, since)
    } else {
        // One dock made after the kick, confirmed by both controllers.
        let confirmed = i.events.values().all(|ev| {
            ev.iter()
                .any(|e| matches!(e, SaeEvent::Docked { sim_s, .. } if *sim_s >= since))
        });
        current
            .iter()
            .filter(|d| d.sim_s >= since)
            .map(|d| d.sim_s)
            .next()
            .filter(|_| confirmed && i.events.len() == n)
            .map(|docked| {
                i.events
                    .values()
                    .filter_map(|ev| {
                        ev.iter().find_map(|e| match e {
                            SaeEvent::Docked { sim_s, .. } if *sim_s >= since => Some(*sim_s),
                            _ => None,
                        })
                    })
                    .fold(docked, f64::max)
            })
    };
    let attempts_of = |c: u8| -> u32 {
        i.events
            .get(&c)
            .map(|ev| {
                ev.iter()
                    .filter(|e| matches!(e, SaeEvent::Phase { to: Phase::Docking, sim_s, .. } if *sim_s >= since))
                    .count() as u32
            })
            .unwrap_or(0)
    };
    let clusters: Vec<ClusterReport> = i
        .setup
        .clusters
        .iter()
        .map(|c| {
            let ev = i.events.get(&c.index).map(Vec::as_slice).unwrap_or(&[]);
            ClusterReport {
                index: c.index,
                role: c.role,
                phases: ev
                    .iter()
                    .filter_map(|e| match e {
                        SaeEvent::Phase {
                            sim_s,
                            to,
                            decision,
                            ..
                        } => Some(PhaseChange {
                            sim_s: *sim_s,
                            phase: *to,
                            decision: decision.clone(),
                        }),
                        _ => None,
                    })
                    .collect(),
                attempts: attempts_of(c.index),
                confirmed_ports: ev
                    .iter()
                    .filter_map(|e| match e {
                        SaeEvent::Docked { port, sim_s, .. } if *sim_s >= since => Some(*port),
                        _ => None,
                    })
                    .collect(),
            }
        })
        .collect();
    let docks = i
        .truth
        .docks
        .iter()
        .map(|d| {
            let leg = if d.clusters.0 == torso_index {
                d.clusters.1
            } else {
                d.clusters.0
            };
            DockReport {
                sim_s: d.sim_s,
                faces: [hex_face(d.a), hex_face(d.b)],
                clusters: [d.clusters.0, d.clusters.1],
                ended_s: d.ended_s,
                attempts: i.events.get(&leg).map(|ev| {
                    ev.iter()
                        .filter(|e| matches!(e, SaeEvent::Phase { to: Phase::Docking, sim_s, .. } if *sim_s <= d.sim_s + 1e-9))
                        .count() as u32
                }),
            }
        })
        .collect();
    let walked_m = i.truth.walked_m;
    let (outcome, cause) = match reassembled_at {
        // A robot standing with a dead cluster on it is no success: the cluster is gone.
        Some(_) if !i.dead.is_empty() => (Outcome::Failed, Some(Cause::ClusterDead)),
        Some(_) => (Outcome::Reassembled, None),
        None => {
            let had_docking = i.events.values().any(|ev| {
                ev.iter().any(|e| matches!(e, SaeEvent::Phase { to: Phase::Docking, sim_s, .. } if *sim_s >= since))
            });
            let saw = !i.events.is_empty() && i.events.values().all(|ev| {
                ev.iter().any(|e| matches!(e, SaeEvent::Phase { to: Phase::Approaching | Phase::Docking, sim_s, .. } if *sim_s >= since))
            });
            let want_docks = n.saturating_sub(1);
            if !i.dead.is_empty() {
                (Outcome::Failed, Some(Cause::ClusterDead))
            } else if !i.blind.is_empty() {
                (Outcome::Failed, Some(Cause::CameraBlind))
            } else if !i.led_dead.is_empty() {
                (Outcome::Failed, Some(Cause::LedDead))
            } else if !i.undocked.is_empty() && on_torso < want_docks {
                (Outcome::Failed, Some(Cause::Undocked))
            } else if on_torso >= want_docks && n >= 3 {
                let upright = torso.is_some_and(|t| bus::sae::attitude::upright(t.pitch_deg));
                if upright {
                    (Outcome::Timeout, Some(Cause::NoWalk))
                } else {
                    (Outcome::Timeout, Some(Cause::NotUpright))
                }
            } else if on_torso >= want_docks {
                (Outcome::Timeout, Some(Cause::Unconfirmed))
            } else if !saw {
                (Outcome::Timeout, Some(Cause::NoSighting))
            } else if had_docking {
                (Outcome::Timeout, Some(Cause::DockFailed))
            } else {
                (Outcome::Timeout, Some(Cause::NotDocked))
            }
        }
    };
    SaeReport {
        clusters_n: n,
        kicks: i.truth.kicks.iter().map(|k| k.0).collect(),
        outcome,
        cause,
        kick_to_walking_s: reassembled_at
            .filter(|_| outcome == Outcome::Reassembled)
            .map(|t| t - since),
        reassembled_at_s: reassembled_at.filter(|_| outcome == Outcome::Reassembled),
        docks,
        clusters,
        shape_recognised: n >= 3 && is_sae_shape(i.setup, i.links),
        walked_m,
    }
}

/// When the torso, upright with both legs docked, first stood `WALKED_M` from where it stood up
/// (after `since`), from the world's path samples.
fn reassembled_at(truth: &SaeTruth, since: f64) -> Option<f64> {
    let stood = truth.stood_s.filter(|s| *s >= since)?;
    if truth.current_docks().count() < truth.clusters.len().saturating_sub(1).max(2) {
        return None;
    }
    let t = truth.torso.unwrap_or(0);
    let torso: Vec<_> = truth.path.iter().filter(|p| p.cluster == t).collect();
    let start = torso
        .iter()
        .rev()
        .find(|p| p.sim_s <= stood + 1e-9)
        .or(torso.first())?;
    torso
        .iter()
        .filter(|p| p.sim_s >= stood)
        .find(|p| ((p.x - start.x).powi(2) + (p.y - start.y).powi(2)).sqrt() >= WALKED_M)
        .map(|p| p.sim_s)
}

/// The judge's inputs from a simulation now (dead clusters: a controller or camera not
/// running; the floor faults from the actions applied).
pub fn judge_sim(sim: &crate::Sim) -> Option<SaeReport> {
    let setup = sim.scenario_sae.as_ref()?;
    let clusters = sim.world.sae()?;
    let truth = clusters.truth();
    let events = sim
        .clusters
        .iter()
        .map(|(c, cl)| {
            let mut ev = cl.earlier_events.clone();
            ev.extend(cl.controller.events.iter().cloned());
            (*c, ev)
        })
        .collect();
    let dead = sim
        .clusters
        .iter()
        .filter(|(c, cl)| {
            !cl.alive
                || !cl.camera_alive
                || setup
                    .clusters
                    .iter()
                    .find(|s| s.index == **c)
                    .is_some_and(|s| s.modules.iter().all(|m| !sim.modules[&m.node].alive))
        })
        .map(|(c, _)| *c)
        .collect();
    let faults = clusters.faults();
    Some(judge(&JudgeInputs {
        setup,
        truth: &truth,
        links: &sim.world.shape().links,
        end_s: sim.now.as_secs_f64(),
        events,
        dead,
        blind: faults.blind,
        led_dead: faults.led_dead,
        undocked: faults.undocked,
    }))
}

/// Runs an SAE scenario's timeline on virtual time until `until` sim seconds or until the
/// judge says reassembled (checked once a sim second), and judges it.
pub fn run_trial(scenario: &scenarios::Scenario, seed: u64, until: f64) -> Option<SaeReport> {
    run_trial_with_truth(scenario, seed, until).map(|(r, _)| r)
}

/// [`run_trial`], also returning the world's truth at the end (the floor paths for a plot).
pub fn run_trial_with_truth(
    scenario: &scenarios::Scenario,
    seed: u64,
    until: f64,
) -> Option<(SaeReport, SaeTruth)> {
    let mut sim = crate::Sim::new(&crate::SimConfig::new(scenario.clone(), seed));
    sim.schedule_timeline(&scenario.timeline);
    let mut next_check = 1.0;
    sim.run_while(bus::SimTime::from_secs_f64(until), |s| {
        let t = s.now.as_secs_f64();
        if t < next_check {
            return true;
        }
        next_check = t + 1.0;
        judge_sim(s).is_none_or(|r| r.outcome != Outcome::Reassembled)
    });
    let report = judge_sim(&sim)?;
    Some((report, sim.world.sae()?.truth()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use world::sae::{ClusterSetup, ClusterTruth, DockRecord, PathSample};

    fn setup() -> SaeSetup {
        // A cluster's modules are on its own CAN segment, the cluster's index.
        let cluster = |index: u8, role, base: u8| ClusterSetup {
            index,
            role,
            modules: [base + 3, base + 2, base + 1, base].map(|n| ModuleAddr::new(index, n)),
            x: 0.0,
            y: 0.0,
            heading_deg: 0.0,
            roll_deg: 0.0,
            pitch_deg: 0.0,
        };
        SaeSetup {
            params: bus::sae::SaeParams::default(),
            clusters: vec![
                cluster(0, Role::Torso, 0xA1),
                cluster(1, Role::Left, 0xB2),
                cluster(2, Role::Right, 0xC2),
            ],
            assembled: false,
        }
    }

    /// Face `port` of module `node` of cluster (and segment) `segment`.
    fn face(segment: u8, node: u8, port: u8) -> (ModuleAddr, u8) {
        (ModuleAddr::new(segment, node), port)
    }

    /// A dock of face `a` of cluster `clusters.0` and face `b` of cluster `clusters.1`.
    fn dock(at: f64, a: (u8, u8), b: (u8, u8), clusters: (u8, u8)) -> DockRecord {
        DockRecord {
            sim_s: at,
            a: face(clusters.0, a.0, a.1),
            b: face(clusters.1, b.0, b.1),
            clusters,
            ended_s: None,
        }
    }

    fn truth_reassembled() -> SaeTruth {
        let torso = |x: f64, pitch: f64| ClusterTruth {
            index: 0,
            role: Role::Torso,
            x,
            y: 0.0,
            heading_deg: 0.0,
            pitch_deg: pitch,
            roll_deg: 0.0,
        };
        SaeTruth {
            clusters: vec![torso(0.2, 90.0)],
            docks: vec![
                dock(40.0, (0xA1, 3), (0xB2, 5), (0, 1)),
                dock(80.0, (0xA1, 5), (0xC2, 3), (0, 2)),
            ],
            kicks: vec![(10.0, 1.0)],
            stood_s: Some(90.0),
            walked_m: 0.2,
            torso: None,
            path: (0..40)
                .map(|k| PathSample {
                    sim_s: 80.0 + k as f64 * 0.5,
                    cluster: 0,
                    x: if 80.0 + k as f64 * 0.5 < 90.0 {
                        0.0
                    } else {
                        (80.0 + k as f64 * 0.5 - 90.0) * 0.02
                    },
                    y: 0.0,
                })
                .collect(),
        }
    }

    fn inputs<'a>(s: &'a SaeSetup, t: &'a SaeTruth, links: &'a [Link]) -> JudgeInputs<'a> {
        JudgeInputs {
            setup: s,
            truth: t,
            links,
            end_s: 120.0,
            events: BTreeMap::new(),
            dead: vec![],
            blind: vec![],
            led_dead: vec![],
            undocked: vec![],
        }
    }

    #[test]
    fn the_assembled_links_are_the_sae_shape_and_a_wrong_face_is_not() {
        let s = setup();
        assert!(is_sae_shape(&s, &expected_links(&s)));
        let mut wrong = expected_links(&s);
        // The left leg on its back end module instead of its front one.
        let last = wrong.len() - 2;
        wrong[last] = Link {
            a: face(0, 0xA1, 3),
            b: face(1, 0xB5, 5),
        };
        assert!(!is_sae_shape(&s, &wrong));
        // Only two of three clusters joined: not the shape.
        let two = &expected_links(&s)[..expected_links(&s).len() - 1];
        assert!(!is_sae_shape(&s, two));
    }

    #[test]
    fn five_clusters_expect_the_hind_legs_on_t1_and_need_four_docks() {
        let s = scenarios::Scenario::resolve("sae5").unwrap().sae.unwrap();
        let links = expected_links(&s);
        // Three chain links in each of five clusters, four legs on the torso.
        assert_eq!(links.len(), 5 * 3 + 4);
        for (a, b) in [
            (face(0, 0xA1, 3), face(1, 0xB2, 5)),
            (face(0, 0xA1, 5), face(2, 0xC2, 3)),
        ] {
            assert!(links.contains(&Link { a, b }), "{a:?}-{b:?}");
        }
        for (a, b) in [
            (face(0, 0xA4, 3), face(3, 0xD2, 3)),
            (face(0, 0xA4, 5), face(4, 0xE2, 5)),
        ] {
            assert!(links.contains(&Link { a, b }), "{a:?}-{b:?}");
        }
        assert!(is_sae_shape(&s, &links));
        // Standing with three legs docked is not the quadruped reassembled.
        let mut t = truth_reassembled();
        t.clusters = (0..5).map(|_| t.clusters[0].clone()).collect();
        t.docks.push(dock(85.0, (0xA4, 3), (0xD2, 3), (0, 3)));
        assert_eq!(reassembled_at(&t, 10.0), None);
        t.docks.push(dock(88.0, (0xA4, 5), (0xE2, 5), (0, 4)));
        assert!(reassembled_at(&t, 10.0).is_some());
    }

    #[test]
    fn a_standing_torso_that_walked_ten_centimetres_has_reassembled() {
        let s = setup();
        let t = truth_reassembled();
        let links = expected_links(&s);
        let r = judge(&inputs(&s, &t, &links));
        assert_eq!(r.outcome, Outcome::Reassembled);
        assert_eq!(r.cause, None);
        // 10 cm at 2 cm/s after standing at 90 s: at 95 s, 85 s after the kick.
        assert_eq!(r.reassembled_at_s, Some(95.0));
        assert_eq!(r.kick_to_walking_s, Some(85.0));
        assert!(r.shape_recognised);
        assert_eq!(
            r.docks[0].faces,
            ["0xa1:3".to_string(), "0xb2:5".to_string()]
        );
    }

    #[test]
    fn a_dead_cluster_fails_and_a_missing_dock_is_never_a_success() {
        let s = setup();
        let mut t = truth_reassembled();
        t.docks[1].ended_s = Some(100.0);
        let links = expected_links(&s);
        let mut i = inputs(&s, &t, &links);
        i.dead = vec![2];
        let r = judge(&i);
        assert_eq!(r.outcome, Outcome::Failed);
        assert_eq!(r.cause, Some(Cause::ClusterDead));
        assert_eq!(r.kick_to_walking_s, None);
        i.dead.clear();
        let r = judge(&i);
        assert_eq!(r.outcome, Outcome::Timeout);
        assert_eq!(r.cause, Some(Cause::NoSighting));
    }

    #[test]
    fn standing_before_the_last_kick_does_not_count() {
        let s = setup();
        let mut t = truth_reassembled();
        t.kicks.push((100.0, 1.0));
        let links = expected_links(&s);
        let r = judge(&inputs(&s, &t, &links));
        assert_ne!(r.outcome, Outcome::Reassembled);
    }
}
