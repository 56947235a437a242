//! Configuration discovery on virtual time: a robot of any port adjacency matrix, random node
//! ids, the real module and controller state machines, and the world's IR routing.
//!
//! This is where discovery time and CAN frames are measured against module count
//! (`ckbot experiment discovery`), and where the controller's retry and report paths are
//! tested deterministically.

use std::sync::Arc;

use bus::{ModuleAddr, NodeId, SimTime};

use recognition::{Library, Method, PortAdjacencyMatrix};
use scenarios::Scenario;
use submodule_actor::{Controller, ControllerConfig, DiscoveryReport, Plan};

use crate::{Sim, SimConfig};

/// A scenario with one module per row of `matrix` and its links as the world's truth.
pub fn robot_scenario(matrix: &PortAdjacencyMatrix, ids: &[NodeId]) -> Scenario {
    let mut s = Scenario::chain(ids.len());
    for (m, id) in s.modules.iter_mut().zip(ids) {
        m.id = *id;
        m.label = None;
    }
    let addrs: Vec<ModuleAddr> = ids.iter().map(|&n| n.into()).collect();
    s.links = scenarios::robot::links_of(&matrix.to_rows(), &addrs);
    s.name = "discovery".into();
    s
}

/// What one simulated discovery found, with the truth to compare it with.
pub struct Outcome {
    pub report: Option<DiscoveryReport>,
    pub truth_ids: Vec<NodeId>,
    pub truth_rows: Vec<Vec<u8>>,
    pub sim: Sim,
}

/// Runs one discovery of `matrix` (random ids from `seed`) until its report or `limit_s`.
/// `broken` breaks IR receivers: (row of the matrix, port).
pub fn discover(
    matrix: &PortAdjacencyMatrix,
    library: Arc<Library>,
    plan: Plan,
    seed: u64,
    broken: &[(usize, u8)],
    limit_s: f64,
) -> Outcome {
    let ids = scenarios::robot::pool_ids(matrix.len(), seed);
    let scenario = robot_scenario(matrix, &ids);
    let scenario_links = scenario.links.clone();
    let mut sim = Sim::new(&SimConfig::new(scenario, seed));
    if let Some(floor) = sim.world.floor_setup() {
        for (row, port) in broken {
            floor.break_ports(ids[*row].into(), &[*port]);
        }
    }
    let config = ControllerConfig {
        plan,
        method: Method::Exact,
        ..ControllerConfig::new(0)
    };
    sim.attach_controller(Controller::new(config, library));
    sim.run_while(SimTime::from_secs_f64(limit_s), |s| {
        s.controller.as_ref().is_some_and(|c| c.reports.is_empty())
    });
    let report = sim
        .controller
        .as_ref()
        .and_then(|c| c.reports.first().cloned());
    let addrs: Vec<ModuleAddr> = ids.iter().map(|&n| n.into()).collect();
    let (truth, truth_rows) = scenarios::robot::matrix_by_node_id(&scenario_links, &addrs);
    let truth_ids = truth.iter().map(|a| a.node).collect();
    Outcome {
        report,
        truth_ids,
        truth_rows,
        sim,
    }
}

/// One row of the discovery scaling experiment.
#[derive(Clone, Debug, serde::Serialize)]
pub struct ScalingRow {
    /// A library configuration name, or `chain` / `tree`.
    pub robot: String,
    pub modules: usize,
    pub plan: Plan,
    pub discovery_sim_s: f64,
    pub can_frames: u64,
    pub talk_rounds: u32,
    /// The discovered matrix equals the truth in node-id order.
    pub exact: bool,
    pub matched: Option<String>,
}

fn row(
    robot: &str,
    m: &PortAdjacencyMatrix,
    lib: &Arc<Library>,
    plan: Plan,
    seed: u64,
) -> ScalingRow {
    let limit = 10.0 + 2.0 * m.len() as f64 * 1.6;
    let o = discover(m, lib.clone(), plan, seed, &[], limit);
    let r = o.report.as_ref();
    ScalingRow {
        robot: robot.to_string(),
        modules: m.len(),
        plan,
        discovery_sim_s: r.map_or(f64::NAN, |r| r.discovery_sim_s),
        can_frames: r.map_or(0, |r| r.can_frames),
        talk_rounds: r.map_or(0, |r| r.talk_rounds),
        exact: r.is_some_and(|r| r.node_ids == o.truth_ids && r.matrix == o.truth_rows),
        matched: r.and_then(|r| r.matched.clone()),
    }
}

/// Discovery time and CAN frames against module count, both plans: every configuration of
/// `library`, then chains and random trees of `sizes` modules.
pub fn scaling(library: Arc<Library>, sizes: &[usize], seed: u64) -> Vec<ScalingRow> {
    let mut rows = Vec::new();
    for plan in [Plan::Sequential, Plan::Parallel] {
        for e in library.entries() {
            rows.push(row(&e.config.name, &e.config.matrix, &library, plan, seed));
        }
        for &n in sizes {
            let chain = recognition::families::Family::Snake.build(n, seed);
            rows.push(row("chain", &chain, &library, plan, seed));
            let tree = recognition::families::Family::RandomTree.build(n, seed);
            rows.push(row("tree", &tree, &library, plan, seed));
        }
    }
    rows
}

#[cfg(test)]
mod tests {
    use super::*;
    use bus::catalog::discovery;
    use recognition::families::Family;

    fn shared_library() -> Arc<Library> {
        let (lib, _) = Library::load_dir(&Library::default_dir()).expect("the crate's library");
        Arc::new(lib)
    }

    /// The addresses of node ids of segment 0, the one segment a discovery runs on.
    fn addrs(ids: &[NodeId]) -> Vec<ModuleAddr> {
        ids.iter().map(|&n| ModuleAddr::from(n)).collect()
    }

    #[test]
    fn every_library_shape_is_discovered_exactly_and_matched() {
        let lib = shared_library();
        for (k, entry) in lib.entries().iter().enumerate() {
            let m = &entry.config.matrix;
            let o = discover(m, lib.clone(), Plan::Sequential, 11 + k as u64, &[], 120.0);
            let r = o
                .report
                .unwrap_or_else(|| panic!("{}: no report", entry.config.name));
            assert_eq!(r.node_ids, o.truth_ids, "{}", entry.config.name);
            assert_eq!(r.matrix, o.truth_rows, "{}", entry.config.name);
            assert!(r.missing_sightings.is_empty(), "{:?}", r.missing_sightings);
            assert!(
                r.same_shape.contains(&entry.config.name),
                "{} recognised as {:?}",
                entry.config.name,
                r.same_shape
            );
            // n talk rounds of 7 dwells: Algorithm 1's cost in time.
            assert_eq!(r.talk_rounds as usize, m.len());
        }
    }

    #[test]
    fn scaling_is_linear_in_time_and_quadratic_in_frames_for_algorithm_1() {
        let (lib, _) = Library::load_dir(&Library::default_dir()).unwrap();
        let lib = Arc::new(Library::from_configs(
            lib.entries()[..1]
                .iter()
                .map(|e| (e.config.clone(), None))
                .collect(),
        ));
        let rows = scaling(lib, &[8, 16], 1);
        assert!(rows.iter().all(|r| r.exact), "{rows:?}");
        let seq: Vec<&ScalingRow> = rows
            .iter()
            .filter(|r| r.plan == Plan::Sequential && r.robot == "chain")
            .collect();
        // Twice the modules: about twice the time (n rounds of 1.5 s), four times the
        // listen frames (n (n - 1)).
        let t = seq[1].discovery_sim_s / seq[0].discovery_sim_s;
        assert!((1.8..2.2).contains(&t), "time ratio {t}");
        assert!(seq[1].can_frames > 3 * seq[0].can_frames);
    }

    #[test]
    fn the_reconfigure_scenario_rediscovers_snake_tee_snake_on_virtual_time() {
        let scenario = Scenario::resolve("reconfigure").expect("the built-in scenario");
        let timeline = scenario.timeline.clone();
        let mut sim = Sim::new(&SimConfig::new(scenario, 5));
        sim.schedule_timeline(&timeline);
        let mut truths = Vec::new();
        let mut seen = 0;
        while sim.now < SimTime::from_secs_f64(90.0) {
            let until = sim.now.plus_us(100_000);
            sim.run_until(until);
            let reports = &sim.controller.as_ref().unwrap().reports;
            if reports.len() > seen {
                seen = reports.len();
                truths.push(sim.world.shape().matrix_by_node_id());
            }
        }
        let reports = &sim.controller.as_ref().unwrap().reports;
        let names: Vec<Option<&str>> = reports.iter().map(|r| r.matched.as_deref()).collect();
        assert_eq!(names, [Some("Snake"), Some("Tee"), Some("Snake")]);
        for (r, (ids, rows)) in reports.iter().zip(&truths) {
            assert_eq!(&addrs(&r.node_ids), ids);
            assert_eq!(&r.matrix, rows);
        }
        // The modules the last Snake left out are unplugged and silent (their processes run on);
        // the others play its columns.
        let snake: Vec<NodeId> = reports[2].node_ids.clone();
        for (id, slot) in &sim.modules {
            assert!(slot.alive, "{id:#04x}: nothing was killed");
            assert_eq!(slot.module.is_plugged(), snake.contains(id), "{id:#04x}");
            assert_eq!(slot.running(), snake.contains(id), "{id:#04x}");
            if slot.running() {
                assert!(slot.module.gait_player.is_playing(), "{id:#04x}");
            }
        }
    }

    #[test]
    fn lost_frames_are_retried_or_reported_never_guessed() {
        let lib = shared_library();
        let mut exact = 0;
        for (k, name) in ["Tee", "Plus2", "Loop"].iter().enumerate() {
            let m = lib.entries()[lib.find(name).unwrap()].config.matrix.clone();
            for seed in 0..10u64 {
                let ids = scenarios::robot::pool_ids(m.len(), seed);
                let scenario = robot_scenario(&m, &ids);
                let (truth_ids, truth_rows) =
                    scenarios::robot::matrix_by_node_id(&scenario.links, &addrs(&ids));
                let mut sim = Sim::new(&SimConfig::new(scenario, seed));
                // Two modules lose a quarter of what the wire delivers to them: listen and
                // report commands among it.
                sim.rx_loss.insert(ids[0], 250_000);
                sim.rx_loss.insert(ids[1 + k], 250_000);
                sim.attach_controller(Controller::new(ControllerConfig::new(0), lib.clone()));
                sim.run_while(SimTime::from_secs_f64(200.0), |s| {
                    s.controller.as_ref().is_some_and(|c| c.reports.is_empty())
                });
                let r = sim.controller.as_ref().unwrap().reports[0].clone();
                if r.missing_sightings.is_empty() {
                    assert_eq!((&addrs(&r.node_ids), &r.matrix), (&truth_ids, &truth_rows));
                    assert_eq!(r.matched.as_deref(), Some(*name));
                    exact += 1;
                } else {
                    assert_eq!(r.matched, None, "{name} seed {seed}: a shape from gaps");
                    assert_eq!(r.retries, discovery::RETRIES as u32);
                }
            }
        }
        // The retries recover most discoveries.
        eprintln!("{exact} of 30 discoveries complete despite 25% loss at two modules");
        assert!(exact >= 20, "only {exact} of 30 complete");
    }

    #[test]
    fn a_restarted_controller_starts_from_no_sightings() {
        let lib = shared_library();
        let tee = lib.entries()[lib.find("Tee").unwrap()]
            .config
            .matrix
            .clone();
        let mut o = discover(&tee, lib.clone(), Plan::Sequential, 9, &[], 120.0);
        assert_eq!(o.report.unwrap().matched.as_deref(), Some("Tee"));
        // The modules are moved into a Twist without anyone rebooting (a controller that was
        // down while it happened), then a fresh controller comes up: it must not inherit the
        // modules' Tee sightings, even under an epoch number they still hold.
        let twist = lib.entries()[lib.find("Twist").unwrap()]
            .config
            .matrix
            .clone();
        let ids: Vec<NodeId> = scenarios::robot::pool_ids(twist.len(), 9);
        let links = scenarios::robot::links_of(&twist.to_rows(), &addrs(&ids));
        o.sim.world.set_links(&links);
        let config = ControllerConfig::new(0);
        o.sim.attach_controller(Controller::new(config, lib));
        let limit = o.sim.now.plus_us(60_000_000);
        o.sim.run_while(limit, |s| {
            s.controller.as_ref().is_some_and(|c| c.reports.is_empty())
        });
        let r = o.sim.controller.as_ref().unwrap().reports[0].clone();
        let (truth_ids, truth_rows) = scenarios::robot::matrix_by_node_id(&links, &addrs(&ids));
        assert_eq!((addrs(&r.node_ids), r.matrix), (truth_ids, truth_rows));
        assert_eq!(r.matched.as_deref(), Some("Twist"));
    }

    #[test]
    fn parallel_rounds_find_the_same_matrix_in_one_round() {
        let lib = shared_library();
        let m = Family::RandomTree.build(24, 5);
        let seq = discover(&m, lib.clone(), Plan::Sequential, 3, &[], 200.0);
        let par = discover(&m, lib, Plan::Parallel, 3, &[], 200.0);
        let (s, p) = (seq.report.unwrap(), par.report.unwrap());
        assert_eq!(s.matrix, seq.truth_rows);
        assert_eq!(p.matrix, par.truth_rows);
        assert_eq!(p.talk_rounds, 1);
        assert!(p.discovery_sim_s * 5.0 < s.discovery_sim_s);
        assert!(p.can_frames < s.can_frames);
    }

    #[test]
    fn a_broken_receiver_is_reported_after_the_retries_not_guessed() {
        let lib = shared_library();
        let tee = &lib.entries()[lib.find("Tee").unwrap()].config.matrix;
        // Row 1 sees row 0 through port 1 (Tee's ConnMatrix); break that receiver.
        assert_eq!(tee.get(1, 0), 1);
        let o = discover(tee, lib.clone(), Plan::Sequential, 7, &[(1, 1)], 120.0);
        let r = o.report.expect("a report");
        assert_eq!(r.matched, None, "no shape is claimed from a partial matrix");
        assert_eq!(r.retries, 2);
        let ids = scenarios::robot::pool_ids(tee.len(), 7);
        let expected = format!("{:#04x} never saw {:#04x}", ids[1], ids[0]);
        assert!(
            r.missing_sightings.iter().any(|m| m.contains(&expected)),
            "{:?} lacks {expected}",
            r.missing_sightings
        );
        // The modules keep still: no gait column was downloaded.
        assert!(
            o.sim
                .modules
                .values()
                .all(|s| !s.module.gait_player.is_playing())
        );
    }

    #[test]
    fn the_matched_gait_column_reaches_every_module_through_the_mapping() {
        let lib = shared_library();
        let entry = lib.find("Tee").unwrap();
        let tee = lib.entries()[entry].config.matrix.clone();
        let mut o = discover(&tee, lib.clone(), Plan::Sequential, 21, &[], 120.0);
        let r = o.report.clone().unwrap();
        let mapping = r.mapping.clone().unwrap();
        let gait = lib.entries()[entry].config.gaits.as_ref().unwrap().gaits[0].clone();
        let until = o.sim.now.plus_us(500_000);
        o.sim.run_until(until);
        for (i, node) in r.node_ids.iter().enumerate() {
            let col = recognition::gait::column_for(&gait, &mapping, i);
            let m = &o.sim.modules[node].module;
            assert!(m.gait_player.is_playing(), "{node:#04x} plays");
            let Some((_, module_actor::Column::Periodic { amplitude, .. })) =
                m.gait_player.column()
            else {
                panic!("periodic column expected")
            };
            assert_eq!(*amplitude as f64, col[0].round(), "{node:#04x}");
        }
        // Some joint with a non-zero amplitude moved.
        assert!(o.sim.modules.values().any(|s| s.module.position() != 0));
    }
}
