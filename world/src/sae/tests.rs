//! The SAE floor on hand-made setups: the snap window, IR through docks only, the kick, the
//! camera's field of view and occlusion, faults, attitude and self-righting, docking by gait,
//! standing and walking, and determinism. Most tests silence the noise (`quiet`) so an edge
//! is an edge; the ones about randomness keep the defaults.

use nalgebra::{Isometry2, Vector2};

use super::body::{FaceSlot, rot_deg};
use super::*;
use crate::{World, WorldInput, WorldOutput, WorldSetup};
use bus::sae::calibration;
use bus::{ModuleAddr, PortSet};

const T3: FaceSlot = FaceSlot::ALL[0];
const T5: FaceSlot = FaceSlot::ALL[1];
const L3: FaceSlot = FaceSlot::ALL[0];
const L5: FaceSlot = FaceSlot::ALL[1];

/// The module of node id `n` on segment 0.
fn m(n: u8) -> ModuleAddr {
    ModuleAddr::from(n)
}

/// The defaults with every source of noise off.
fn quiet() -> SaeParams {
    SaeParams {
        slip: 0.0,
        pixel_noise: 0.0,
        camera_gain_sd: 0.0,
        camera_bias_sd_px: 0.0,
        false_blob_rate: 0.0,
        ir_scatter: 0.0,
        accel_noise_deg: 0.0,
        ..SaeParams::default()
    }
}

/// Cluster `index` (modules 10*index+1 ..= 10*index+4) at a pose.
fn cluster(index: u8, pose: Isometry2<f64>) -> ClusterSetup {
    let base = index * 10;
    ClusterSetup {
        index,
        role: Role::of_index(index).unwrap_or(Role::Left),
        modules: [base + 1, base + 2, base + 3, base + 4].map(m),
        x: pose.translation.x,
        y: pose.translation.y,
        heading_deg: pose.rotation.angle().to_degrees(),
        roll_deg: 0.0,
        pitch_deg: 0.0,
    }
}

fn at(x: f64, y: f64, heading_deg: f64) -> Isometry2<f64> {
    Isometry2::new(Vector2::new(x, y), heading_deg.to_radians())
}

fn sae(params: SaeParams, clusters: Vec<ClusterSetup>, assembled: bool) -> SaeSetup {
    SaeSetup {
        params,
        clusters,
        assembled,
    }
}

/// Three clusters far apart (the assembled setup re-poses the legs from the torso).
fn three(params: SaeParams, assembled: bool) -> SaeSetup {
    sae(
        params,
        vec![
            cluster(0, at(0.0, 0.0, 0.0)),
            cluster(1, at(3.0, 3.0, 0.0)),
            cluster(2, at(-3.0, 3.0, 0.0)),
        ],
        assembled,
    )
}

fn world(setup: SaeSetup, seed: u64) -> World {
    let chains = Clusters::new(&setup, seed).chain_links();
    let mut ws = WorldSetup::of_links("sae", &chains);
    ws.seed = seed;
    ws.sae = Some(setup);
    World::from_setup(&ws)
}

/// Every module of clusters `which` plays `cycles` cycles of `code`, step by step (one step
/// per 100 ms from `*now`).
fn play(c: &mut Clusters, now: &mut SimTime, which: &[u8], code: u8, cycles: u32) -> bool {
    let mut changed = false;
    for _ in 0..cycles {
        for step in 0..gait::ROWS {
            for &k in which {
                for j in 1..=4 {
                    changed |= c.actuate(*now, m(k * 10 + j), code, step);
                }
            }
            *now = now.plus_us(100_000);
        }
    }
    changed
}

fn frames_at(c: &mut Clusters, now: SimTime) -> Vec<(u8, CameraFrame)> {
    let mut out = Vec::new();
    c.run(now, &mut out);
    out
}

fn frame_of(frames: &[(u8, CameraFrame)], cam: u8) -> &CameraFrame {
    &frames.iter().rev().find(|(c, _)| *c == cam).unwrap().1
}

fn dist(t: &SaeTruth, a: usize, b: usize) -> f64 {
    let (p, q) = (&t.clusters[a], &t.clusters[b]);
    ((p.x - q.x).powi(2) + (p.y - q.y).powi(2)).sqrt()
}

/// The leg's pose with its face `leg` on the torso's face `torso`, then moved `off` metres
/// along the torso face's normal and turned `turn_deg` about its own face.
fn leg_near(
    p: &SaeParams,
    torso: FaceSlot,
    leg: FaceSlot,
    off: f64,
    turn_deg: f64,
) -> Isometry2<f64> {
    let origin = at(0.0, 0.0, 0.0);
    let docked = dock::docked_pose(&origin, torso, leg, p);
    let face = docked * leg.local(p);
    let pivot = face.translation.vector;
    let normal = (origin * torso.local(p)).rotation * Vector2::x();
    let turn = Isometry2::new(pivot, turn_deg.to_radians()) * Isometry2::new(-pivot, 0.0);
    Isometry2::new(normal * off, 0.0) * turn * docked
}

#[test]
fn a_face_docks_just_inside_the_snap_window_and_not_just_outside() {
    let p = quiet();
    let (d, a) = p.snap_window();
    let docks_with = |leg: Isometry2<f64>| {
        let c = Clusters::new(
            &sae(
                p.clone(),
                vec![cluster(0, at(0.0, 0.0, 0.0)), cluster(1, leg)],
                false,
            ),
            1,
        );
        c.dock_links()
    };
    let inside = docks_with(leg_near(&p, T3, L5, d - 0.001, 0.0));
    assert_eq!(
        inside,
        vec![Link {
            a: (m(4), 3),
            b: (m(14), 5)
        }]
    );
    assert!(docks_with(leg_near(&p, T3, L5, d + 0.001, 0.0)).is_empty());
    // The angle: turned about its own face, just inside and just outside the window.
    assert_eq!(docks_with(leg_near(&p, T3, L5, 0.01, a - 1.0)).len(), 1);
    assert!(docks_with(leg_near(&p, T3, L5, 0.01, a + 1.0)).is_empty());

    // Just outside stays apart while holding, then one docking step pulls it home exactly.
    let leg = leg_near(&p, T3, L5, d + 0.001, 0.0);
    let mut c = Clusters::new(
        &sae(
            p.clone(),
            vec![cluster(0, at(0.0, 0.0, 0.0)), cluster(1, leg)],
            false,
        ),
        1,
    );
    let mut now = SimTime::ZERO;
    assert!(!play(&mut c, &mut now, &[1], gait::HOLD, 1));
    assert!(play(&mut c, &mut now, &[1], gait::DOCK, 1));
    let t = c.truth();
    assert_eq!(t.docks.len(), 1);
    assert_eq!(t.docks[0].clusters, (0, 1));
    // The docked pair went on as one body for the rest of the cycle: compare from the truth.
    let a0 = &t.clusters[0];
    let torso = at(a0.x, a0.y, a0.heading_deg) * T3.local(&p);
    let b = &t.clusters[1];
    let leg_face = at(b.x, b.y, b.heading_deg) * L5.local(&p);
    let (gap, off) = dock::gap(&torso, &leg_face);
    assert!(gap < 1e-9 && off < 1e-6, "{gap} {off}");
}

#[test]
fn after_a_dock_ir_flows_only_between_the_two_docked_ports() {
    let mut w = world(three(quiet(), true), 5);
    let mut out = Vec::new();
    let single = |p| PortSet::single(p).unwrap();
    w.transmit(m(4), single(3), 0x04, &mut out);
    assert_eq!(
        out,
        vec![WorldOutput::Ir(crate::IrDelivery {
            to: m(14),
            frame: bus::IrFrame::new(5, 0x04).unwrap()
        })]
    );
    out.clear();
    w.transmit(m(4), single(5), 0x04, &mut out);
    let to: Vec<(ModuleAddr, u8)> = out
        .iter()
        .map(|o| match o {
            WorldOutput::Ir(d) => (d.to, d.frame.port()),
            other => panic!("{other:?}"),
        })
        .collect();
    assert_eq!(to, vec![(m(24), 3)]);
    // From another port of the same end module: its own chain neighbour only.
    out.clear();
    w.transmit(m(4), single(1), 0x04, &mut out);
    assert_eq!(out.len(), 1);
    assert!(matches!(out[0], WorldOutput::Ir(d) if d.to == m(3) && d.frame.port() == 7));
    // From a free face of a leg: nothing (scatter off).
    out.clear();
    w.transmit(m(14), single(3), 0x04, &mut out);
    assert!(out.is_empty());
    // All faces of T4: across clusters only the two docked peers.
    out.clear();
    w.transmit(m(4), PortSet::ALL_FACES, 0x04, &mut out);
    let mut to: Vec<(ModuleAddr, u8)> = out
        .iter()
        .filter_map(|o| match o {
            WorldOutput::Ir(d) => Some((d.to, d.frame.port())),
            _ => None,
        })
        .collect();
    to.sort_unstable();
    assert_eq!(to, vec![(m(3), 7), (m(14), 5), (m(24), 3)]);
}

#[test]
fn a_scattering_face_reaches_near_free_faces_and_is_counted() {
    let p = SaeParams {
        ir_scatter: 1.0,
        ..quiet()
    };
    // Leg face a little outside the snap window but inside the scatter range.
    let leg = leg_near(&p, T3, L5, p.snap_window().0 + 0.02, 0.0);
    let mut w = world(
        sae(
            p,
            vec![cluster(0, at(0.0, 0.0, 0.0)), cluster(1, leg)],
            false,
        ),
        2,
    );
    let mut out = Vec::new();
    w.transmit(m(4), PortSet::single(3).unwrap(), 0x04, &mut out);
    assert!(
        out.iter()
            .any(|o| matches!(o, WorldOutput::Ir(d) if d.to == m(14) && d.frame.port() == 5))
    );
    assert!(w.counters.ir_scattered >= 1);
}

#[test]
fn a_kick_removes_every_inter_cluster_link_and_the_clusters_move_apart() {
    let mut w = world(three(SaeParams::default(), true), 9);
    assert_eq!(w.shape().links.len(), 9 + 2);
    let before = w.sae().unwrap().truth();
    let mut out = Vec::new();
    w.handle(
        SimTime::from_secs_f64(1.0),
        WorldInput::Kick { strength_pct: 100 },
        &mut out,
    );
    let c = w.sae().unwrap();
    assert!(c.dock_links().is_empty());
    assert_eq!(w.shape().links.len(), 9, "only the chains are left");
    assert_eq!(w.neighbour(m(4), 3), None);
    assert_eq!(w.neighbour(m(4), 5), None);
    let t = c.truth();
    assert!(t.docks.iter().all(|d| d.ended_s == Some(1.0)));
    assert_eq!(t.kicks, vec![(1.0, 1.0)]);
    for (a, b) in [(0, 1), (0, 2), (1, 2)] {
        assert!(dist(&t, a, b) > dist(&before, a, b) + 0.1, "{a}-{b}");
    }
    assert!(t.clusters.iter().all(|c| c.pitch_deg == 0.0));
    assert!(!c.standing());
}

#[test]
fn the_field_of_view_edge_is_sharp() {
    let p = quiet();
    let half = p.camera_fov_deg / 2.0;
    let sees = |bearing: f64| {
        let b = bearing.to_radians();
        let mut c = Clusters::new(
            &sae(
                p.clone(),
                vec![
                    cluster(0, at(0.0, 0.0, 0.0)),
                    cluster(1, at(b.cos(), b.sin(), 90.0)),
                ],
                false,
            ),
            1,
        );
        c.set_led(SimTime::ZERO, 1, 0xFF);
        frame_of(&frames_at(&mut c, SimTime::ZERO), 0).blobs.clone()
    };
    let edge = sees(half - 1.0);
    assert_eq!(edge.len(), 1);
    assert_eq!(
        edge[0].column,
        p.column_of_bearing(half - 1.0).round() as i16
    );
    // One metre: the calibration curve's pixels (quiet camera: gain 1, bias 0).
    let expect = calibration::pixels_at(1.0 / calibration::METRES_PER_UNIT).round() as u16;
    assert_eq!(edge[0].pixels, expect);
    assert!(sees(half + 1.0).is_empty());
    assert_eq!(sees(-(half - 1.0)).len(), 1);
    assert!(sees(-(half + 1.0)).is_empty());
}

#[test]
fn a_nearer_cluster_on_the_line_of_sight_hides_a_farther_one() {
    let p = quiet();
    let blobs = |middle_y: f64| {
        let mut c = Clusters::new(
            &sae(
                p.clone(),
                vec![
                    cluster(0, at(0.0, 0.0, 0.0)),
                    cluster(1, at(0.6, middle_y, 90.0)),
                    cluster(2, at(1.2, 0.0, 90.0)),
                ],
                false,
            ),
            1,
        );
        c.set_led(SimTime::ZERO, 1, 0xFF);
        c.set_led(SimTime::ZERO, 2, 0xFF);
        frame_of(&frames_at(&mut c, SimTime::ZERO), 0).blobs.clone()
    };
    let hidden = blobs(p.occlusion_halfwidth_m / 2.0);
    assert_eq!(hidden.len(), 1, "{hidden:?}");
    assert!(hidden[0].column > 0, "the near one, a little to the left");
    assert_eq!(blobs(0.4).len(), 2);
}

#[test]
fn a_dead_led_or_a_blind_camera_shows_no_blob() {
    let p = quiet();
    let mut c = Clusters::new(
        &sae(
            p,
            vec![
                cluster(0, at(0.0, 0.0, 0.0)),
                cluster(1, at(1.0, 0.0, 180.0)),
            ],
            false,
        ),
        1,
    );
    c.set_led(SimTime::ZERO, 0, 0xFF);
    c.set_led(SimTime::ZERO, 1, 0xFF);
    let mut now = SimTime::ZERO;
    let mut next = |c: &mut Clusters| {
        let f = frames_at(c, now);
        now = now.plus_us(c.params().frame_period_us);
        (frame_of(&f, 0).clone(), frame_of(&f, 1).clone())
    };
    let (t, l) = next(&mut c);
    assert_eq!((t.blobs.len(), l.blobs.len()), (1, 1));
    assert!(!c.fault(SimTime::ZERO, SaeFault::LedDead(1)));
    let (t, l) = next(&mut c);
    assert_eq!((t.blobs.len(), l.blobs.len()), (0, 1));
    c.heal();
    assert!(!c.fault(SimTime::ZERO, SaeFault::CameraBlind(0)));
    let (t, l) = next(&mut c);
    assert_eq!((t.blobs.len(), l.blobs.len()), (0, 1));
    // The accelerometer still reads through a covered lens.
    assert_eq!((t.pitch_cdeg, t.roll_cdeg), (0, 0));
    c.heal();
    let (t, _) = next(&mut c);
    assert_eq!(t.blobs.len(), 1);
}

#[test]
fn the_led_blinks_its_pattern_one_bit_per_frame() {
    let p = quiet();
    let mut c = Clusters::new(
        &sae(
            p.clone(),
            vec![
                cluster(0, at(0.0, 0.0, 0.0)),
                cluster(1, at(1.0, 0.0, 180.0)),
            ],
            false,
        ),
        1,
    );
    let mut bits = 0u8;
    for k in 0..8u64 {
        let f = frames_at(&mut c, SimTime(k * p.frame_period_us));
        assert_eq!(frame_of(&f, 0).seq, k as u32);
        if !frame_of(&f, 0).blobs.is_empty() {
            bits |= 1 << k;
        }
    }
    assert_eq!(bits, led::of_cluster(1));
    assert_eq!(c.next_deadline(), Some(SimTime(8 * p.frame_period_us)));
}

#[test]
fn after_a_kick_some_seeds_land_on_a_side_and_self_right_rights_them() {
    let p = SaeParams::default();
    let mut on_side = 0;
    for seed in 0..20u64 {
        let mut c = Clusters::new(&three(p.clone(), true), seed);
        let mut now = SimTime::from_secs_f64(1.0);
        c.kick(now, 1.0);
        let f = frames_at(&mut c, now);
        let t = c.truth();
        for ct in &t.clusters {
            let frame = frame_of(&f, ct.index);
            let read = frame.roll_cdeg as f64 / 100.0;
            // The reading is the truth plus the sensor's noise (mod 360 for a back landing).
            let err = body::norm180(read - ct.roll_deg).abs();
            assert!(
                err < 5.0 * p.accel_noise_deg + 0.01,
                "{read} vs {}",
                ct.roll_deg
            );
            assert!(attitude::lying_flat(frame.pitch_cdeg as f64 / 100.0));
            if !attitude::needs_self_right(ct.roll_deg) {
                continue;
            }
            on_side += 1;
            // A cluster on its side cannot crawl and its camera sees nothing along the floor.
            assert!(frame.blobs.is_empty());
            let (x, y) = (ct.x, ct.y);
            play(&mut c, &mut now, &[ct.index], gait::CRAWL, 2);
            let moved = &c.truth().clusters[ct.index as usize];
            assert_eq!((moved.x, moved.y), (x, y));
            let mut cycles = 0;
            while attitude::needs_self_right(c.truth().clusters[ct.index as usize].roll_deg) {
                play(&mut c, &mut now, &[ct.index], gait::SELF_RIGHT, 1);
                cycles += 1;
                assert!(
                    cycles < 50,
                    "seed {seed} cluster {} never righted",
                    ct.index
                );
            }
            assert_eq!(c.truth().clusters[ct.index as usize].roll_deg, 0.0);
        }
    }
    assert!(
        on_side >= 5,
        "only {on_side} landings on a side in 20 kicks"
    );
}

#[test]
fn two_free_clusters_facing_each_other_both_docking_end_up_docked_on_the_right_ports() {
    let p = SaeParams::default();
    // The leg 30 cm out along T4 port 3's normal, its port 5 face looking back at it.
    let leg = leg_near(&p, T3, L5, 0.30, 0.0);
    let mut c = Clusters::new(
        &sae(
            p.clone(),
            vec![
                cluster(0, at(0.0, 0.0, 0.0)),
                cluster(1, leg),
                cluster(2, at(-2.0, -2.0, 0.0)),
            ],
            false,
        ),
        11,
    );
    let mut now = SimTime::ZERO;
    let mut cycles = 0;
    while c.dock_links().is_empty() {
        play(&mut c, &mut now, &[0, 1], gait::DOCK, 1);
        cycles += 1;
        assert!(
            cycles < 40,
            "no dock after {cycles} cycles: {:?}",
            c.truth().clusters
        );
    }
    assert_eq!(
        c.dock_links(),
        vec![Link {
            a: (m(4), 3),
            b: (m(14), 5)
        }]
    );
    // Docked, they move as one body: the faces stay together, no new dock forms.
    let before = c.truth();
    play(&mut c, &mut now, &[0, 1], gait::CRAWL, 3);
    let after = c.truth();
    assert!((dist(&before, 0, 1) - dist(&after, 0, 1)).abs() < 1e-9);
    assert_eq!(after.docks.len(), 1);
    assert!(
        after.path.len() >= 3 * 2,
        "path sampled: {}",
        after.path.len()
    );
}

#[test]
fn the_assembled_setup_starts_docked_and_upright_and_walk_moves_it() {
    let p = SaeParams::default();
    let mut w = world(three(p.clone(), true), 3);
    {
        let c = w.sae().unwrap();
        let t = c.truth();
        assert_eq!(
            c.dock_links(),
            vec![
                Link {
                    a: (m(4), 3),
                    b: (m(14), 5)
                },
                Link {
                    a: (m(4), 5),
                    b: (m(24), 3)
                }
            ]
        );
        assert_eq!(t.current_docks().count(), 2);
        assert!(t.clusters.iter().all(|c| c.pitch_deg == 90.0));
        assert_eq!(t.stood_s, Some(0.0));
        assert!(c.standing());
    }
    let legs = {
        let t = w.sae().unwrap().truth();
        (dist(&t, 0, 1), dist(&t, 0, 2))
    };
    let mut out = Vec::new();
    let mut now = SimTime::ZERO;
    let cycles = 5;
    for _ in 0..cycles {
        for step in 0..gait::ROWS {
            for node in [1, 2, 3, 4, 11, 12, 13, 14, 21, 22, 23, 24] {
                w.handle(
                    now,
                    WorldInput::Actuation {
                        from: m(node),
                        command: gait::WALK,
                        step,
                    },
                    &mut out,
                );
            }
            now = now.plus_us(100_000);
        }
    }
    let t = w.sae().unwrap().truth();
    let expect = cycles as f64 * p.walk_cycle_m;
    assert!(
        (t.walked_m - expect).abs() < 0.3 * expect,
        "{} vs {expect}",
        t.walked_m
    );
    // Forward: along the torso's heading (0 degrees: +x).
    assert!(t.clusters[0].x > 0.5 * expect && t.clusters[0].y.abs() < 1e-9);
    assert!((dist(&t, 0, 1) - legs.0).abs() < 1e-9 && (dist(&t, 0, 2) - legs.1).abs() < 1e-9);
    // The world rendered the camera frames due on the way, and wants to run at the next one.
    let frames = out
        .iter()
        .filter(|o| matches!(o, WorldOutput::Frame { .. }))
        .count();
    assert!(frames >= 3 * 19, "{frames}");
    assert_eq!(w.next_deadline(), w.sae().unwrap().next_deadline());
    assert!(w.next_deadline().unwrap() > SimTime(now.0 - 100_000));
}

#[test]
fn stand_up_from_lying_with_both_legs_docked_is_upright_after_stand_cycles_cycles() {
    let p = quiet();
    let torso = at(0.0, 0.0, 0.0);
    let left = dock::docked_pose(&torso, T3, L5, &p);
    let right = dock::docked_pose(&torso, T5, L3, &p);
    let mut c = Clusters::new(
        &sae(
            p.clone(),
            vec![cluster(0, torso), cluster(1, left), cluster(2, right)],
            false,
        ),
        4,
    );
    assert_eq!(
        c.dock_links().len(),
        2,
        "placed on the faces: docked from the start"
    );
    assert!(!c.standing());
    let mut now = SimTime::from_secs_f64(1.0);
    // A leg alone cannot stand.
    let mut lone = Clusters::new(
        &sae(
            p.clone(),
            vec![
                cluster(0, torso),
                cluster(1, left),
                cluster(2, at(2.0, 2.0, 0.0)),
            ],
            false,
        ),
        4,
    );
    play(&mut lone, &mut now, &[0, 1], gait::STAND_UP, p.stand_cycles);
    assert!(lone.truth().clusters.iter().all(|c| c.pitch_deg == 0.0));

    play(
        &mut c,
        &mut now,
        &[0, 1, 2],
        gait::STAND_UP,
        p.stand_cycles - 1,
    );
    assert!(c.truth().clusters[0].pitch_deg < 90.0);
    play(&mut c, &mut now, &[0, 1, 2], gait::STAND_UP, 1);
    let t = c.truth();
    assert!(t.clusters.iter().all(|c| (c.pitch_deg - 90.0).abs() < 1e-9));
    assert!(c.standing() && t.stood_s.is_some());
    // Walk only now: it moves the standing robot.
    play(&mut c, &mut now, &[0, 1, 2], gait::WALK, 2);
    assert!((c.truth().walked_m - 2.0 * p.walk_cycle_m).abs() < 1e-9);
}

#[test]
fn turning_rotates_a_free_cluster_by_the_cycle_angle() {
    let p = quiet();
    let mut c = Clusters::new(&three(p.clone(), false), 1);
    let mut now = SimTime::ZERO;
    play(&mut c, &mut now, &[0], gait::TURN_RIGHT_10, 3);
    let h = c.truth().clusters[0].heading_deg;
    assert!((h + 3.0 * p.turn_cycle_deg).abs() < 1e-9, "{h}");
    play(&mut c, &mut now, &[0], gait::CRAWL, 2);
    let t = c.truth();
    let r = rot_deg(h) * Vector2::x() * (2.0 * p.crawl_cycle_m);
    assert!((t.clusters[0].x - r.x).abs() < 1e-9 && (t.clusters[0].y - r.y).abs() < 1e-9);
    // Unknown codes (chapter 4's) do nothing.
    assert!(!c.actuate(now, m(1), 0xA5, 0));
    assert_eq!(c.truth().clusters, t.clusters);
}

#[test]
fn undocking_a_leg_ends_its_dock_and_the_robot_falls() {
    let mut w = world(three(quiet(), true), 1);
    let mut out = Vec::new();
    w.handle(
        SimTime::from_secs_f64(2.0),
        WorldInput::Sae(SaeFault::Undock(1)),
        &mut out,
    );
    let c = w.sae().unwrap();
    assert_eq!(
        c.dock_links(),
        vec![Link {
            a: (m(4), 5),
            b: (m(24), 3)
        }]
    );
    assert_eq!(w.neighbour(m(4), 3), None);
    assert_eq!(w.neighbour(m(4), 5), Some((m(24), 3)));
    assert!(!c.standing());
    assert_eq!(c.truth().clusters[0].pitch_deg, 0.0);
}

/// What a scripted run leaves: the truth, every frame, one scatter's faces.
type Run = (SaeTruth, Vec<(u8, CameraFrame)>, Vec<(ModuleAddr, u8)>);

/// One scripted run: kick, frames, motion, scatter.
fn scripted(seed: u64) -> Run {
    let mut c = Clusters::new(&three(SaeParams::default(), true), seed);
    let mut frames = Vec::new();
    let mut now = SimTime::from_secs_f64(0.5);
    c.run(now, &mut frames);
    c.kick(now, 1.0);
    for code in [
        gait::SELF_RIGHT,
        gait::CRAWL,
        gait::TURN_LEFT_10,
        gait::DOCK,
    ] {
        play(&mut c, &mut now, &[0, 1, 2], code, 3);
        c.run(now, &mut frames);
    }
    let scattered = c.scatter(m(4), 3);
    (c.truth(), frames, scattered)
}

#[test]
fn the_same_seed_gives_the_same_truth_and_frames() {
    let a = scripted(42);
    let b = scripted(42);
    assert_eq!(a, b);
    assert!(!a.1.is_empty() && !a.0.path.is_empty());
    let other = scripted(43);
    assert_ne!(a.0.clusters, other.0.clusters);
}

#[test]
fn the_path_stays_bounded_on_a_long_run() {
    let mut c = Clusters::new(&three(quiet(), false), 1);
    let mut frames = Vec::new();
    // Far more half-second slots than the bound allows, one call per slot.
    for k in 0..20_000u64 {
        c.run(SimTime(k * 500_000), &mut frames);
        frames.clear();
    }
    let path = c.truth().path;
    assert!(path.len() <= super::PATH_MAX_SAMPLES, "{}", path.len());
    assert!(path.len() > super::PATH_MAX_SAMPLES / 4);
    let last = path.last().unwrap().sim_s;
    assert!(last > 9_000.0, "{last}");
}

#[test]
fn a_head_on_approach_on_the_axis_docks_a_same_numbered_pair() {
    // Centres on one line, facing each other: with normals at +-face_normal_deg the faces
    // that meet are port 3 on port 3 (or 5 on 5), never 3 on 5 (those normals are
    // 2 * face_normal_deg from opposite). The controllers' aim decides which.
    let p = SaeParams::default();
    let mut c = Clusters::new(
        &sae(
            p.clone(),
            vec![
                cluster(0, at(0.0, 0.0, 0.0)),
                cluster(1, at(0.6, 0.0, 180.0)),
                cluster(2, at(-2.0, -2.0, 0.0)),
            ],
            false,
        ),
        7,
    );
    let mut now = SimTime::ZERO;
    let mut cycles = 0;
    while c.dock_links().is_empty() {
        play(&mut c, &mut now, &[0, 1], gait::DOCK, 1);
        cycles += 1;
        assert!(cycles < 60, "no dock");
    }
    let l = c.dock_links()[0];
    assert_eq!((l.a.0, l.b.0), (m(4), m(14)));
    assert_eq!(l.a.1, l.b.1, "{l:?}");
}

#[test]
fn five_clusters_assemble_with_the_hind_legs_on_the_torsos_back_faces_and_stand() {
    let clusters = (0..5)
        .map(|i| cluster(i, at(3.0 * i as f64, 3.0, 0.0)))
        .collect();
    let w = world(sae(SaeParams::default(), clusters, true), 5);
    let c = w.sae().unwrap();
    let mut links = c.dock_links();
    links.sort_by_key(|l| (l.a, l.b));
    let link = |a, b| Link { a, b };
    let mut expect = vec![
        // Fig 5.4's legs on T4 (module 4), the hind legs on T1 (module 1) as their mirror.
        link((m(4), 3), (m(14), 5)),
        link((m(4), 5), (m(24), 3)),
        link((m(1), 3), (m(34), 3)),
        link((m(1), 5), (m(44), 5)),
    ];
    expect.sort_by_key(|l| (l.a, l.b));
    assert_eq!(links, expect);
    assert_eq!(c.truth().current_docks().count(), 4);
    assert_eq!(c.truth().stood_s, Some(0.0));
    assert!(c.standing());
    // The hind legs splay away from the front legs: no two legs in one place.
    let t = c.truth();
    for a in 1..5 {
        for b in a + 1..5 {
            assert!(dist(&t, a, b) > 0.1, "legs {a} and {b} overlap");
        }
    }
}
