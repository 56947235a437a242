//! The ground truth as a scenario sets it up: the floor's reception model on the quadruped,
//! routing along its links, receiver faults, and re-plugging a robot into another library shape.
//!
//! Integration tests, because the shapes come from the `scenarios` crate (a dev-dependency: the
//! world itself only knows the [`WorldSetup`] a scenario resolves to).

use bus::catalog::ir_command::{self, LIMP, STOP};
use bus::catalog::timing;
use bus::{IrFrame, ModuleAddr, PortSet, SimTime};
use scenarios::Scenario;
use world::floor::Floor;
use world::{IrDelivery, World, WorldInput, WorldOutput, WorldSetup};

/// The module of node id `n` on segment 0 (the scenarios here are single robots).
fn m(n: u8) -> ModuleAddr {
    ModuleAddr::from(n)
}

/// The world a named scenario resolves to (a robot placed for the loader's default seed).
fn setup(name: &str, seed: u64) -> WorldSetup {
    Scenario::resolve(name).unwrap().world_setup(seed)
}

fn ir(out: &[WorldOutput]) -> Vec<IrDelivery> {
    out.iter()
        .filter_map(|o| match o {
            WorldOutput::Ir(d) => Some(*d),
            _ => None,
        })
        .collect()
}

fn quadruped() -> Floor {
    Floor::new(&setup("quadruped16", 1))
}

fn receiving(f: &Floor, byte: u8) -> Vec<ModuleAddr> {
    f.survey(byte, 50, 3)
        .into_iter()
        .filter(|(_, c)| c.correct + c.misread > 0)
        .map(|(n, _)| n)
        .collect()
}

#[test]
fn parallel_to_the_boards_13_of_16_receive_and_3_torso_modules_are_shadowed() {
    let mut f = quadruped();
    for heading in [-30.0, -15.0, 0.0, 15.0, 30.0, 180.0] {
        f.set_heading(heading);
        let r = receiving(&f, LIMP);
        assert_eq!(r.len(), 13, "heading {heading}: {r:x?}");
        let torso: Vec<ModuleAddr> = [0x12, 0x15, 0x23, 0x2A]
            .into_iter()
            .map(m)
            .filter(|t| r.contains(t))
            .collect();
        assert_eq!(torso.len(), 1, "3 of the 4 torso modules are shadowed");
    }
}

#[test]
fn across_the_boards_only_the_end_torso_modules_receive() {
    let mut f = quadruped();
    for heading in [90.0, 270.0] {
        f.set_heading(heading);
        let r = receiving(&f, LIMP);
        assert_eq!(r, vec![m(0x12), m(0x2A)], "heading {heading}");
    }
}

#[test]
fn limp_is_never_misread_and_stop_is_at_glancing_and_dead_on_angles() {
    let mut f = quadruped();
    let misreads = |f: &Floor, byte| {
        f.survey(byte, 400, 5)
            .values()
            .map(|c| c.misread)
            .sum::<u64>()
    };
    for heading in [0.0, 20.0, 45.0, 90.0] {
        f.set_heading(heading);
        assert_eq!(misreads(&f, LIMP), 0, "0xFF at {heading}");
    }
    f.set_heading(0.0);
    let dead_on = misreads(&f, STOP);
    f.set_heading(45.0);
    let glancing = misreads(&f, STOP);
    f.set_heading(20.0);
    let between = misreads(&f, STOP);
    assert!(
        dead_on > 3 * between.max(1) && glancing > 3 * between.max(1),
        "dead-on {dead_on}, glancing {glancing}, 20 deg {between}"
    );
}

#[test]
fn broken_receivers_hear_nothing_and_the_jammer_reaches_only_its_range() {
    let mut f = quadruped();
    f.set_broken(m(0x31), true);
    assert!(!receiving(&f, LIMP).contains(&m(0x31)));
    let mut out = Vec::new();
    f.jam(SimTime::ZERO, Some(ir_command::TURN_LEFT));
    f.run(SimTime::ZERO, &mut out);
    let reached: std::collections::BTreeSet<ModuleAddr> = out.iter().map(|(n, _, _)| *n).collect();
    assert!(!reached.is_empty());
    assert!(
        reached
            .iter()
            .all(|n| [0x2A, 0x52, 0x56, 0x5B, 0x63, 0x66, 0x6C, 0x23]
                .map(m)
                .contains(n)),
        "{reached:x?}"
    );
    assert!(out.iter().all(|(_, _, b)| *b != LIMP));
}

#[test]
fn walking_moves_and_turning_rotates_the_body() {
    let mut f = quadruped();
    for _ in 0..16 {
        f.actuate(ir_command::WALK, 16);
    }
    assert!((f.pose.x - 0.05).abs() < 1e-9);
    for _ in 0..(16 * 18) {
        f.actuate(ir_command::TURN_LEFT, 16);
    }
    assert!((f.pose.heading_deg - 90.0).abs() < 1e-6);
}

#[test]
fn boards_burst_every_100_ms_while_they_repeat() {
    let mut f = quadruped();
    let mut out = Vec::new();
    f.broadcast(SimTime::ZERO, LIMP);
    f.run(SimTime::from_secs_f64(10.0), &mut out);
    assert_eq!(
        f.bursts,
        timing::BOARD_REPEAT_US / timing::BOARD_BURST_PERIOD_US,
        "6 s of bursts"
    );
    assert_eq!(f.next_deadline(), None);
}

#[test]
fn a_blink_reaches_only_the_touching_port() {
    let q = Scenario::resolve("quadruped16").unwrap();
    let mut w = World::new(&q.links);
    let mut out = vec![];
    // front shoulder's port 3 touches leg-fl-1's port 1
    w.transmit(m(0x12), PortSet::single(3).unwrap(), 0xAB, &mut out);
    assert_eq!(
        out,
        vec![WorldOutput::Ir(IrDelivery {
            to: m(0x31),
            frame: IrFrame::new(1, 0xAB).unwrap()
        })]
    );
    out.clear();
    // all faces of the front shoulder: torso-2 (port 1), two legs (port 1 each)
    w.transmit(m(0x12), PortSet::ALL_FACES, 0x01, &mut out);
    let mut to: Vec<ModuleAddr> = ir(&out).iter().map(|d| d.to).collect();
    to.sort();
    assert_eq!(to, vec![m(0x15), m(0x31), m(0x41)]);
    out.clear();
    w.transmit(m(0x15), PortSet::single(2).unwrap(), 1, &mut out);
    assert!(out.is_empty(), "port 2 of torso-2 touches nothing");
    assert_eq!(w.counters.ir_into_air, 5);
}

#[test]
fn a_broken_receiver_hears_no_blink_on_that_port_only() {
    let mut w = World::from_setup(&setup("quadruped16", 1));
    let mut out = vec![];
    // 0x12's port 3 lights leg-fl-1's port 1; break that receiver.
    w.handle(
        SimTime::ZERO,
        WorldInput::Fault(bus::FaultCmd::IrBreak {
            node: m(0x31),
            ports: PortSet::single(1).unwrap(),
        }),
        &mut out,
    );
    w.transmit(m(0x12), PortSet::single(3).unwrap(), 0xAB, &mut out);
    assert!(out.is_empty(), "{out:?}");
    assert_eq!(w.counters.ir_lost_broken, 1);
    // The other direction still works: 0x31 blinking reaches 0x12.
    w.transmit(m(0x31), PortSet::single(1).unwrap(), 0xCD, &mut out);
    assert_eq!(out.len(), 1);
    w.handle(
        SimTime::ZERO,
        WorldInput::Fault(bus::FaultCmd::Heal),
        &mut out,
    );
    out.clear();
    w.transmit(m(0x12), PortSet::single(3).unwrap(), 0xAB, &mut out);
    assert_eq!(out.len(), 1, "healed");
}

/// The power changes of one reconfiguration, and its record.
fn reconfigure(w: &mut World, name: &str) -> (Vec<(ModuleAddr, bool)>, world::ReconfigureRecord) {
    let mut out = vec![];
    w.handle(
        SimTime::from_secs_f64(10.0),
        WorldInput::Reconfigure(name.into()),
        &mut out,
    );
    let power = out
        .iter()
        .filter_map(|o| match o {
            WorldOutput::Power { to, on } => Some((*to, *on)),
            _ => None,
        })
        .collect();
    let Some(WorldOutput::Reconfigured(rec)) = out.last() else {
        panic!("a reconfiguration always ends with its record: {out:?}")
    };
    (power, rec.clone())
}

#[test]
fn reconfiguration_replaces_the_truth_and_plugs_spares() {
    let s = Scenario::resolve("reconfigure").unwrap();
    let mut w = World::from_setup(&s.world_setup(1));
    let robot = s.robot.as_ref().unwrap();
    let (library, _) = recognition::Library::load_dir(&robot.library).unwrap();
    w.set_library(std::sync::Arc::new(library));
    assert_eq!(w.shape().name, "Snake");
    assert_eq!(w.shape().node_ids, s.placement.as_ref().unwrap().ids);
    let spares: Vec<ModuleAddr> = s
        .module_ids()
        .into_iter()
        .filter(|id| !w.is_plugged(*id))
        .collect();
    assert_eq!(spares.len(), 2);
    let (ids, rows) = w.shape().matrix_by_node_id();
    assert_eq!(ids.len(), 4);
    assert_eq!(rows.iter().flatten().filter(|p| **p != 0).count(), 6);
    let (power, rec) = reconfigure(&mut w, "Tee");
    assert_eq!(w.shape().epoch, 1);
    assert_eq!(rec.epoch, Some(1));
    assert_eq!(rec.node_ids, w.shape().node_ids);
    assert_eq!(w.shape().links.len(), 5);
    let on: Vec<ModuleAddr> = power.iter().filter(|p| p.1).map(|p| p.0).collect();
    assert_eq!(on, rec.powered_on);
    assert!(
        spares.iter().all(|s| on.contains(s)),
        "the two spares are plugged in, and whoever was moved is re-plugged"
    );
    assert!(
        power.iter().all(|p| p.1),
        "nothing is unplugged going 4 -> 6"
    );
    // Every link of the new truth routes.
    for l in w.shape().links.clone() {
        let mut out = vec![];
        w.transmit(l.a.0, PortSet::ALL_FACES, 1, &mut out);
        assert!(
            ir(&out)
                .iter()
                .any(|d| d.to == l.b.0 && d.frame.port() == l.b.1)
        );
    }
    let (power, rec) = reconfigure(&mut w, "Snake");
    assert_eq!(power.iter().filter(|p| !p.1).count(), 2, "two unplugged");
    assert_eq!(rec.powered_off.len(), 2);
    assert_eq!(w.shape().epoch, 2);
    let (power, rec) = reconfigure(&mut w, "NoSuchShape");
    assert!(power.is_empty());
    assert_eq!(rec.epoch, None);
    assert!(rec.error.unwrap().to_string().contains("NoSuchShape"));
    assert_eq!(
        w.shape().epoch,
        2,
        "a refused reconfiguration changes nothing"
    );
    assert_eq!(w.reconfigurations().len(), 3);
    let j = w.shape().to_json();
    assert_eq!(j["plugged"].as_array().unwrap().len(), 4);
    assert_eq!(j["matrix_by_node_id"].as_array().unwrap().len(), 4);
}
