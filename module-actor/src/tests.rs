//! Unit tests of the module state machine, on virtual time.

use super::*;
use bus::catalog::ir_command::{LIMP, STOP, TURN_LEFT, TURN_RIGHT, WALK};

fn hb(node: NodeId) -> Input {
    Input::Can {
        from: Origin::node(node),
        frame: Message::Heartbeat {
            node,
            state: 5,
            vote: None,
        }
        .to_frame(),
    }
}

fn hb_voting(node: NodeId, vote: Option<u8>) -> Input {
    Input::Can {
        from: Origin::node(node),
        frame: Message::Heartbeat {
            node,
            state: 5,
            vote,
        }
        .to_frame(),
    }
}

fn obs(node: NodeId, byte: u8) -> Input {
    Input::Can {
        from: Origin::node(node),
        frame: Message::Observation { node, byte }.to_frame(),
    }
}

fn go(coordinator: NodeId, command: u8, step: u16) -> Input {
    Input::Can {
        from: Origin::node(coordinator),
        frame: Message::Go {
            coordinator,
            command,
            step,
        }
        .to_frame(),
    }
}

/// A servo command from the launcher (`ckbot` or the timeline).
fn servo_command(target: NodeId, centideg: i16) -> Input {
    Input::Can {
        from: Origin::Launcher,
        frame: Message::ServoCommand { target, centideg }.to_frame(),
    }
}

/// Wakes `m` at each of its deadlines after `t` until one at or past `until` (handled too);
/// returns that last wake-up.
fn timers_until(m: &mut Module, mut t: SimTime, until: SimTime, out: &mut Vec<Output>) -> SimTime {
    while t < until {
        t = m.next_deadline();
        m.handle(t, Input::Timer, out);
    }
    t
}

fn frames(out: &[Output]) -> Vec<CanFrame> {
    out.iter()
        .filter_map(|o| {
            if let Output::Can(f) = o {
                Some(*f)
            } else {
                None
            }
        })
        .collect()
}

fn messages(out: &[Output]) -> Vec<Message> {
    frames(out)
        .iter()
        .filter_map(|f| Message::from_frame(f).ok())
        .collect()
}

fn secs(s: f64) -> SimTime {
    SimTime::from_secs_f64(s)
}

/// A module of a 7-module caterpillar whose peers have all heart-beaten at t = 0.
fn caterpillar_member(node: NodeId, mode: VoteMode) -> Module {
    let mut cfg = ModuleConfig::new(node);
    cfg.vote_mode = mode;
    cfg.gaits = GaitLibrary::chain(7);
    cfg.scan_phase_us = 0;
    let mut m = Module::new(cfg);
    let mut out = vec![];
    for t in [0.0, 2.0] {
        for peer in [1, 2, 3, 4, 5, 6, 7] {
            m.handle(secs(t), hb(peer), &mut out);
        }
    }
    m
}

/// Runs the module's timers from `from` until `until`, keeping its peers alive with
/// heartbeats every whole second.
fn run_until(m: &mut Module, from: SimTime, until: SimTime, out: &mut Vec<Output>) {
    let mut next_hb = SimTime((from.0 / 1_000_000 + 1) * 1_000_000);
    loop {
        let t = m.next_deadline().max(from).min(next_hb);
        if t > until {
            break;
        }
        if t == next_hb {
            // As real peers do, each heartbeat repeats its sender's vote (a heartbeat with
            // none withdraws it).
            for peer in m.live() {
                let vote = m.votes().get(&peer).copied();
                m.handle(t, hb_voting(peer, vote), out);
            }
            next_hb = next_hb.plus_us(1_000_000);
        } else {
            m.handle(t, Input::Timer, out);
        }
    }
}

#[test]
fn heartbeats_at_one_hertz_in_sim_time() {
    let mut m = Module::new(ModuleConfig::new(0x23));
    let mut out = vec![];
    let mut t = SimTime::ZERO;
    while t <= secs(10.0) {
        m.handle(t, Input::Timer, &mut out);
        t = m.next_deadline();
    }
    let beats = frames(&out).iter().filter(|f| f.id() == 0x723).count();
    assert_eq!(beats, 11, "t = 0, 1, ..., 10 s");
    assert_eq!(m.counters.servo_ticks_missed, 0);
    assert!(
        m.counters.servo_ticks < 5,
        "a servo at rest needs no 60 Hz wake-ups"
    );
}

#[test]
fn membership_virtual_ids_and_coordinator() {
    let mut m = Module::new(ModuleConfig::new(0x23));
    let mut out = vec![];
    m.handle(SimTime(0), hb(0x40), &mut out);
    m.handle(SimTime(10), hb(0x15), &mut out);
    assert_eq!(m.live(), vec![0x15, 0x23, 0x40]);
    assert_eq!(m.virtual_id(), Some(2));
    assert_eq!(m.coordinator(), 0x15);
    // 0x15 stops heart-beating: dead after 2.5 s, coordinator moves to us.
    m.handle(secs(2.0), hb(0x40), &mut out);
    m.handle(secs(2.6), Input::Timer, &mut out);
    assert_eq!(m.live(), vec![0x23, 0x40]);
    assert_eq!(m.coordinator(), 0x23);
    assert!(out.contains(&Output::Event(Event::CoordinatorChanged {
        from: 0x15,
        to: 0x23
    })));
}

#[test]
fn servo_moves_at_a_limited_rate_and_reports() {
    let mut m = Module::new(ModuleConfig::new(0x12));
    let mut out = vec![];
    m.handle(SimTime(0), servo_command(0x12, 12_000), &mut out);
    assert!(
        out.contains(&Output::Event(Event::ServoGoal(9000))),
        "clamped to +-90 deg"
    );
    let t = timers_until(&mut m, SimTime(0), secs(0.1), &mut out);
    assert!(
        m.position() > 0 && m.position() < 9000,
        "rate limited, not a jump"
    );
    timers_until(&mut m, t, secs(2.0), &mut out);
    assert_eq!(m.position(), 9000);
    let reports: Vec<i16> = messages(&out)
        .iter()
        .filter_map(|m| {
            if let Message::PositionReport { centideg, .. } = m {
                Some(*centideg)
            } else {
                None
            }
        })
        .collect();
    assert_eq!(reports.last(), Some(&9000), "final position is reported");
    assert!(reports.windows(2).all(|w| w[0] <= w[1]));
}

#[test]
fn a_late_wakeup_counts_missed_ticks() {
    let mut m = Module::new(ModuleConfig::new(1));
    let mut out = vec![];
    m.handle(SimTime(0), servo_command(1, 9000), &mut out);
    m.handle(SimTime(SERVO_PERIOD_US * 5), Input::Timer, &mut out);
    assert_eq!(m.counters.servo_ticks_missed, 4);
}

#[test]
fn moving_servo_ticks_at_60_hz_and_rests_after() {
    let mut m = Module::new(ModuleConfig::new(1));
    let mut out = vec![];
    m.handle(SimTime(0), Input::Timer, &mut out);
    let t0 = secs(5.0);
    m.handle(t0, servo_command(1, -9000), &mut out);
    let before = m.counters.servo_ticks;
    timers_until(&mut m, t0, secs(6.0), &mut out);
    // -90 deg at 300 deg/s is 0.3 s: about 18 ticks of motion, then rest.
    let moving = m.counters.servo_ticks - before;
    assert!((17..=21).contains(&moving), "{moving}");
    assert_eq!(
        m.counters.servo_ticks_missed, 0,
        "waking from rest is not a miss"
    );
    assert_eq!(m.position(), -9000);
}

#[test]
fn unknown_frames_are_counted_not_fatal() {
    let mut m = Module::new(ModuleConfig::new(1));
    let mut out = vec![];
    let f = CanFrame::new(0x555, &[1, 2]).unwrap();
    m.handle(
        SimTime(0),
        Input::Can {
            from: Origin::node(9),
            frame: f,
        },
        &mut out,
    );
    assert_eq!(m.counters.unknown_frames, 1);
}

#[test]
fn the_receiver_listens_to_one_port_for_200_ms_at_a_time() {
    let mut m = caterpillar_member(3, VoteMode::Majority);
    let mut out = vec![];
    assert_eq!(m.listening_port(secs(0.0)), 1);
    assert_eq!(m.listening_port(secs(0.199)), 1);
    assert_eq!(m.listening_port(secs(0.2)), 2);
    assert_eq!(m.listening_port(secs(1.4)), 1, "7 ports, then around again");
    // A byte on port 3 while listening to port 1 is not seen.
    m.handle(
        secs(3.0),
        Input::Ir(IrFrame::new(3, WALK).unwrap()),
        &mut out,
    );
    assert_eq!(m.vote(), None);
    assert_eq!(m.counters.ir_ignored, 1);
    // On the port being listened to it is: confirmed by a second identical reading (a lone
    // glitch is never shared), then shared once however often the boards repeat it.
    assert_eq!(m.listening_port(secs(3.3)), 3);
    m.handle(
        secs(3.3),
        Input::Ir(IrFrame::new(3, WALK).unwrap()),
        &mut out,
    );
    assert_eq!(m.vote(), None, "one reading is not yet an observation");
    m.handle(
        secs(3.32),
        Input::Ir(IrFrame::new(3, WALK).unwrap()),
        &mut out,
    );
    m.handle(
        secs(3.35),
        Input::Ir(IrFrame::new(3, WALK).unwrap()),
        &mut out,
    );
    assert_eq!(m.vote(), Some(WALK));
    let shared: Vec<_> = messages(&out)
        .into_iter()
        .filter(|m| matches!(m, Message::Observation { .. }))
        .collect();
    assert_eq!(
        shared,
        vec![Message::Observation {
            node: 3,
            byte: WALK
        }],
        "only a new observation is shared"
    );
    // Two-face port 9 (faces 3 + 4) is heard while listening to port 3 or 4.
    m.handle(
        secs(3.37),
        Input::Ir(IrFrame::new(9, STOP).unwrap()),
        &mut out,
    );
    m.handle(
        secs(3.38),
        Input::Ir(IrFrame::new(9, STOP).unwrap()),
        &mut out,
    );
    assert_eq!(m.vote(), Some(STOP));
}

#[test]
fn a_majority_decides_and_the_decision_holds_until_a_new_one_wins() {
    let mut m = caterpillar_member(5, VoteMode::Majority);
    let mut out = vec![];
    let t = secs(2.5);
    m.handle(t, obs(1, WALK), &mut out);
    m.handle(t, obs(2, WALK), &mut out);
    m.handle(t, obs(3, WALK), &mut out);
    assert_eq!(m.decision(), None, "3 of 7 is no majority");
    m.handle(t, obs(4, TURN_LEFT), &mut out);
    m.handle(t, obs(6, WALK), &mut out);
    assert_eq!(m.decision(), Some(WALK), "4 of 7");
    // Two modules switch to stop: not enough, walk holds.
    m.handle(t, obs(1, STOP), &mut out);
    m.handle(t, obs(2, STOP), &mut out);
    assert_eq!(m.decision(), Some(WALK));
    m.handle(t, obs(3, STOP), &mut out);
    m.handle(t, obs(4, STOP), &mut out);
    assert_eq!(m.decision(), Some(STOP));
    assert_eq!(m.history.len(), 2);
}

#[test]
fn votes_in_the_boot_window_are_counted_when_it_closes() {
    let mut m = Module::new(ModuleConfig::new(5));
    let mut out = vec![];
    for peer in [1, 2, 3, 4, 5, 6, 7] {
        m.handle(SimTime::ZERO, hb(peer), &mut out);
    }
    for n in [1, 2, 3, 4] {
        m.handle(secs(0.5), obs(n, WALK), &mut out);
    }
    assert_eq!(m.decision(), None, "still building the module list");
    run_until(&mut m, secs(0.5), secs(2.1), &mut out);
    assert_eq!(m.decision(), Some(WALK));
}

#[test]
fn the_coordinator_sends_go_and_everyone_plays_its_own_column() {
    let walk = GaitLibrary::chain(7).get(WALK).unwrap().clone();
    // The coordinator (lowest id 1).
    let mut c = caterpillar_member(1, VoteMode::Majority);
    let mut out = vec![];
    for n in [2, 3, 4, 5] {
        c.handle(secs(3.0), obs(n, WALK), &mut out);
    }
    assert_eq!(c.decision(), Some(WALK));
    run_until(&mut c, secs(3.0), secs(3.0 + 0.3 * 3.5), &mut out);
    let gos: Vec<u16> = messages(&out)
        .iter()
        .filter_map(|m| {
            if let Message::Go { step, .. } = m {
                Some(*step)
            } else {
                None
            }
        })
        .collect();
    assert_eq!(gos, vec![0, 1, 2, 3], "a Go every 300 ms step");
    assert!(out.contains(&Output::Actuate {
        command: WALK,
        step: 3
    }));
    // A follower with virtual id 4 plays column 4 on the coordinator's Go.
    let mut f = caterpillar_member(4, VoteMode::Majority);
    let mut fout = vec![];
    for n in [2, 3, 5, 6] {
        f.handle(secs(3.0), obs(n, WALK), &mut fout);
    }
    f.handle(secs(3.0), go(1, WALK, 2), &mut fout);
    assert_eq!(f.gait_step(), Some(2));
    assert_eq!(f.virtual_id(), Some(4));
    run_until(&mut f, secs(3.0), secs(4.0), &mut fout);
    assert_eq!(
        Some(f.position()),
        walk.angle(2, 4),
        "its own column, step 2"
    );
    // A Go for a command this module has not decided is not played.
    f.handle(secs(4.0), go(1, TURN_LEFT, 3), &mut fout);
    assert_eq!(f.gait_step(), Some(2));
    assert_eq!(f.history[0].first_step, Some((2, secs(3.0))));
}

#[test]
fn a_new_coordinator_takes_over_the_go_count() {
    let mut m = caterpillar_member(2, VoteMode::Majority);
    let mut out = vec![];
    for n in [3, 4, 5, 6] {
        m.handle(secs(3.0), obs(n, WALK), &mut out);
    }
    m.handle(secs(3.0), go(1, WALK, 7), &mut out);
    out.clear();
    // Node 1 goes silent (no heartbeat after t = 0 from node 1; the others keep beating).
    let mut t = secs(3.0);
    while t < secs(6.0) {
        t = m.next_deadline().min(t.plus_us(100_000));
        for peer in [3, 4, 5, 6, 7] {
            m.handle(t, hb(peer), &mut out);
        }
        m.handle(t, Input::Timer, &mut out);
    }
    assert_eq!(m.coordinator(), 2);
    let first_go = messages(&out).into_iter().find_map(|m| {
        if let Message::Go {
            step, coordinator, ..
        } = m
        {
            Some((coordinator, step))
        } else {
            None
        }
    });
    assert_eq!(first_go, Some((2, 8)), "continues after the last Go it saw");
}

#[test]
fn enthusiasm_scales_the_gait_by_agreement() {
    let mut m = caterpillar_member(1, VoteMode::Enthusiasm);
    let mut out = vec![];
    m.handle(secs(3.0), obs(2, WALK), &mut out);
    m.handle(secs(3.0), obs(3, WALK), &mut out);
    assert_eq!(m.decision(), Some(WALK));
    assert!((m.scale() - 2.0 / 7.0).abs() < 1e-9);
    m.handle(secs(3.0), obs(4, WALK), &mut out);
    m.handle(secs(3.0), obs(5, WALK), &mut out);
    assert!(
        (m.scale() - 4.0 / 7.0).abs() < 1e-9,
        "more agreement, more amplitude"
    );
    run_until(&mut m, secs(3.0), secs(4.0), &mut out);
    let full = GaitLibrary::chain(7)
        .get(WALK)
        .unwrap()
        .angle(m.gait_step().unwrap(), 1)
        .unwrap();
    assert_eq!(m.servo.goal(), (full as f64 * 4.0 / 7.0).round() as i16);
}

#[test]
fn stop_holds_and_limp_goes_slack() {
    let mut m = caterpillar_member(1, VoteMode::Majority);
    let mut out = vec![];
    for n in [2, 3, 4, 5] {
        m.handle(secs(3.0), obs(n, WALK), &mut out);
    }
    run_until(&mut m, secs(3.0), secs(3.5), &mut out);
    for n in [2, 3, 4, 5] {
        m.handle(secs(3.5), obs(n, STOP), &mut out);
    }
    assert_eq!(m.decision(), Some(STOP));
    run_until(&mut m, secs(3.5), secs(5.0), &mut out);
    let held = m.position();
    let gos_after: Vec<Message> = messages(&out)
        .into_iter()
        .filter(|m| matches!(m, Message::Go { command: STOP, .. }))
        .collect();
    assert_eq!(gos_after.len(), 1, "stop needs one synchronised Go");
    run_until(&mut m, secs(5.0), secs(6.0), &mut out);
    assert_eq!(m.position(), held);
    for n in [2, 3, 4, 5] {
        m.handle(secs(6.0), obs(n, LIMP), &mut out);
    }
    run_until(&mut m, secs(6.0), secs(6.5), &mut out);
    assert!(m.is_limp());
}

#[test]
fn a_go_that_overtakes_the_deciding_vote_is_still_played() {
    let mut m = caterpillar_member(4, VoteMode::Majority);
    let mut out = vec![];
    for n in [2, 3, 5] {
        m.handle(secs(3.0), obs(n, WALK), &mut out);
    }
    // The coordinator decided on the fourth vote and its Go won arbitration over that vote.
    // The module's own count names no winner yet, so it follows the coordinator's Go at once.
    m.handle(secs(3.0), go(1, WALK, 0), &mut out);
    assert_eq!(m.gait_step(), Some(0));
    m.handle(secs(3.0), obs(6, WALK), &mut out);
    assert_eq!(m.decision(), Some(WALK));
    assert_eq!(
        m.gait_step(),
        Some(0),
        "played in the same instant, not 300 ms later"
    );
}

#[test]
fn a_go_against_a_standing_majority_is_not_followed() {
    let mut m = caterpillar_member(4, VoteMode::Majority);
    let mut out = vec![];
    for n in [2, 3, 5, 6] {
        m.handle(secs(3.0), obs(n, WALK), &mut out);
    }
    assert_eq!(m.decision(), Some(WALK));
    m.handle(secs(3.1), go(1, STOP, 7), &mut out);
    assert_eq!(m.decision(), Some(WALK), "its own majority says walk");
}

#[test]
fn corrupted_frames_are_rejected_and_counted() {
    let mut m = caterpillar_member(4, VoteMode::Majority);
    let mut out = vec![];
    let bad = Message::Observation {
        node: 2,
        byte: WALK,
    }
    .to_frame()
    .with_bit_flipped(14);
    m.handle(
        secs(3.0),
        Input::Can {
            from: Origin::node(2),
            frame: bad,
        },
        &mut out,
    );
    assert_eq!(m.counters.crc_errors, 1);
    assert_eq!(m.votes().get(&2), None);
}

#[test]
fn send_faults_drop_corrupt_and_lie_then_heal() {
    let mut m = caterpillar_member(4, VoteMode::Majority);
    let mut out = vec![];
    m.handle(
        secs(3.0),
        Input::Fault(Fault::Corrupt {
            rate_ppm: 1_000_000,
            seed: 1,
        }),
        &mut out,
    );
    out.clear();
    run_until(&mut m, secs(3.0), secs(5.0), &mut out);
    let sent = frames(&out);
    assert!(!sent.is_empty() && sent.iter().all(|f| !f.crc_ok()));
    m.handle(
        secs(5.0),
        Input::Fault(Fault::Drop {
            rate_ppm: 1_000_000,
            seed: 2,
        }),
        &mut out,
    );
    out.clear();
    run_until(&mut m, secs(5.0), secs(7.0), &mut out);
    assert!(!out.iter().any(|o| matches!(o, Output::Can(_))));
    m.handle(secs(7.0), Input::Fault(Fault::Heal), &mut out);
    m.handle(secs(7.0), Input::Fault(Fault::Lie(TURN_RIGHT)), &mut out);
    assert_eq!(m.vote(), Some(TURN_RIGHT));
    let shared = messages(&out);
    assert!(shared.contains(&Message::Observation {
        node: 4,
        byte: TURN_RIGHT
    }));
    // A liar keeps its lie whatever it hears.
    for _ in 0..4 {
        m.handle(
            secs(7.1),
            Input::Ir(IrFrame::new(m.listening_port(secs(7.1)), WALK).unwrap()),
            &mut out,
        );
    }
    assert_eq!(m.vote(), Some(TURN_RIGHT));
    // Healed, it tells what it truly heard meanwhile.
    out.clear();
    m.handle(secs(7.2), Input::Fault(Fault::Heal), &mut out);
    assert_eq!(m.vote(), Some(WALK));
    assert!(messages(&out).contains(&Message::Observation {
        node: 4,
        byte: WALK
    }));
}

#[test]
fn a_healed_liar_takes_its_lie_back_and_a_heartbeat_without_a_vote_withdraws_one() {
    // A liar that never saw the boards has no vote once healed: its heartbeats carry none.
    let mut liar = caterpillar_member(3, VoteMode::Majority);
    let mut out = vec![];
    liar.handle(secs(3.0), Input::Fault(Fault::Lie(TURN_RIGHT)), &mut out);
    assert_eq!(liar.vote(), Some(TURN_RIGHT));
    liar.handle(secs(3.5), Input::Fault(Fault::Heal), &mut out);
    assert_eq!(liar.vote(), None);
    assert!(!liar.votes().contains_key(&3));
    out.clear();
    run_until(&mut liar, secs(3.5), secs(5.0), &mut out);
    let beats: Vec<Option<u8>> = messages(&out)
        .iter()
        .filter_map(|m| match m {
            Message::Heartbeat { node: 3, vote, .. } => Some(*vote),
            _ => None,
        })
        .collect();
    assert!(
        !beats.is_empty() && beats.iter().all(Option::is_none),
        "{beats:?}"
    );
    // Its peers forget the lie on that heartbeat (so do they a restarted module's old vote):
    // four lies healed one after the other never add up to a majority of seven.
    let mut m = caterpillar_member(1, VoteMode::Majority);
    for n in [2, 3, 4, 5] {
        m.handle(secs(3.0), obs(n, TURN_RIGHT), &mut out);
        m.handle(secs(3.1), hb(n), &mut out);
    }
    assert!(m.votes().is_empty(), "{:?}", m.votes());
    assert_eq!(m.decision(), None);
    // A heartbeat with a vote still teaches it.
    m.handle(secs(3.2), hb_voting(2, Some(WALK)), &mut out);
    assert_eq!(m.votes().get(&2), Some(&WALK));
}

fn from_controller(m: Message) -> Input {
    Input::Can {
        from: Origin::Submodule(0),
        frame: m.to_frame(),
    }
}

/// Module 0x30, booted at 0, told at 3 s by the controller to listen for 0x21 for 7 dwells
/// under `epoch` (its port 1 is selected first).
fn listening_for_0x21(epoch: u8, out: &mut Vec<Output>) -> Module {
    let mut m = Module::new(ModuleConfig::new(0x30));
    m.handle(SimTime(0), Input::Timer, out);
    let listen = Message::Listen {
        target: 0x30,
        epoch,
        talker: 0x21,
        dwells: 7,
    };
    m.handle(SimTime::from_millis(3000), from_controller(listen), out);
    m
}

#[test]
fn discovery_listens_reports_and_forgets_on_a_new_begin_even_with_the_same_epoch() {
    let mut out = vec![];
    let mut m = listening_for_0x21(7, &mut out);
    let t = SimTime::from_millis;
    // Port 1 is selected for the first dwell: the talker's id through it is a sighting.
    m.handle(t(3010), Input::Ir(IrFrame::new(1, 0x21).unwrap()), &mut out);
    out.clear();
    let ask = Message::ReportRequest {
        target: 0x30,
        epoch: 7,
    };
    m.handle(t(5000), from_controller(ask), &mut out);
    let expected = Message::NeighbourReport {
        node: 0x30,
        epoch: 7,
        sighted: [0x21, 0, 0, 0, 0, 0, 0],
    }
    .to_frame();
    assert!(frames(&out).contains(&expected), "{out:?}");
    assert_eq!(m.counters.observations_shared, 0, "ids are never votes");
    // A restarted controller begins again under the same epoch number: nothing is kept.
    let begin = Message::DiscoveryBegin {
        controller: 0,
        epoch: 7,
    };
    m.handle(t(6000), from_controller(begin), &mut out);
    assert_eq!(m.discovery.sighted(), [0; 7]);
}

#[test]
fn a_byte_handled_late_is_judged_by_the_port_selected_when_it_arrived() {
    let mut out = vec![];
    let mut m = listening_for_0x21(1, &mut out);
    let t = SimTime::from_millis;
    // Arrived during port 1's dwell, handled in port 2's (the process was starved).
    let frame = IrFrame::new(1, 0x21).unwrap();
    m.handle(t(3250), Input::IrAt { frame, at: t(3150) }, &mut out);
    assert_eq!(m.discovery.sighted()[0], 0x21);
    // The same byte judged at handling time would have been lost.
    let mut late = listening_for_0x21(1, &mut out);
    late.handle(t(3250), Input::Ir(frame), &mut out);
    assert_eq!(late.discovery.sighted()[0], 0);
}

#[test]
fn an_unplugged_module_is_silent_and_deaf_until_plugged_in_and_then_boots_afresh() {
    let mut cfg = ModuleConfig::new(0x23);
    cfg.plugged = false;
    let mut m = Module::new(cfg);
    let mut out = vec![];
    m.handle(secs(0.0), Input::Timer, &mut out);
    m.handle(secs(0.5), hb(0x24), &mut out);
    assert!(out.is_empty(), "a spare says nothing: {out:?}");
    assert!(!m.is_plugged());
    assert_eq!(m.next_deadline(), SimTime::MAX, "and needs no wake-up");
    assert_eq!(m.live(), vec![0x23], "it heard nobody");

    m.handle(secs(3.0), Input::Power(true), &mut out);
    assert!(m.is_plugged());
    assert_eq!(out[0], Output::Event(Event::PluggedIn));
    let boot = messages(&out);
    assert!(
        boot.iter().any(|msg| matches!(
            msg,
            Message::Heartbeat { node: 0x23, state, .. } if *state == node_state::BOOTING
        )),
        "plugged in, it heart-beats at once as a booting node: {boot:?}"
    );

    // Once plugged, it hears and is heard; a fault sticks.
    m.handle(secs(3.1), hb(0x24), &mut out);
    m.handle(secs(3.2), Input::Fault(Fault::Lie(WALK)), &mut out);
    assert_eq!(m.live(), vec![0x23, 0x24]);
    assert_eq!(m.faults().2, Some(WALK));

    // Re-plugged elsewhere: a fresh boot, nothing of the old life kept.
    out.clear();
    m.handle(secs(4.0), Input::Power(true), &mut out);
    assert_eq!(m.live(), vec![0x23]);
    assert_eq!(m.faults(), (0, 0, None));
    assert_eq!(m.counters.heartbeats_sent, 1);

    // Unplugged: one event, then silence, whatever arrives.
    out.clear();
    m.handle(secs(5.0), Input::Power(false), &mut out);
    assert_eq!(out, vec![Output::Event(Event::Unplugged)]);
    out.clear();
    m.handle(secs(5.5), Input::Power(false), &mut out);
    m.handle(secs(6.0), Input::Timer, &mut out);
    m.handle(secs(6.0), hb(0x24), &mut out);
    assert!(out.is_empty(), "{out:?}");
    assert_eq!(m.live(), vec![0x23]);
}

fn boot_hb(node: NodeId) -> Input {
    Input::Can {
        from: Origin::node(node),
        frame: Message::Heartbeat {
            node,
            state: node_state::BOOTING,
            vote: None,
        }
        .to_frame(),
    }
}

fn state(node: NodeId, command: u8, step: u16) -> Input {
    Input::Can {
        from: Origin::node(node),
        frame: Message::State {
            node,
            command,
            step: Some(step),
        }
        .to_frame(),
    }
}

fn states_sent(out: &[Output]) -> Vec<(NodeId, u8, Option<u16>)> {
    messages(out)
        .into_iter()
        .filter_map(|m| match m {
            Message::State {
                node,
                command,
                step,
            } => Some((node, command, step)),
            _ => None,
        })
        .collect()
}

/// A fresh module that boots at `t0` into a 7-module caterpillar whose peers are up.
fn rejoiner(node: NodeId, t0: f64) -> (Module, Vec<Output>) {
    let mut cfg = ModuleConfig::new(node);
    cfg.gaits = GaitLibrary::chain(7);
    let mut m = Module::new(cfg);
    let mut out = vec![];
    m.handle(secs(t0), Input::Timer, &mut out);
    assert!(
        messages(&out).contains(&Message::Heartbeat {
            node,
            state: node_state::BOOTING,
            vote: None
        }),
        "its first heartbeat is the boot-up message, which asks the peers"
    );
    (m, out)
}

#[test]
fn a_decided_module_answers_a_boot_up_heartbeat_once_a_period_and_an_undecided_one_never() {
    let mut m = caterpillar_member(4, VoteMode::Majority);
    let mut out = vec![];
    m.handle(secs(3.0), boot_hb(2), &mut out);
    assert!(
        states_sent(&out).is_empty(),
        "nothing decided, nothing to say"
    );
    for n in [2, 3, 5, 6] {
        m.handle(secs(3.0), obs(n, WALK), &mut out);
    }
    m.handle(secs(3.1), go(1, WALK, 43), &mut out);
    out.clear();
    m.handle(secs(4.0), boot_hb(2), &mut out);
    m.handle(secs(4.5), boot_hb(2), &mut out);
    assert_eq!(
        states_sent(&out),
        vec![(4, WALK, Some(43))],
        "one answer a period"
    );
    m.handle(secs(5.0), boot_hb(2), &mut out);
    m.handle(secs(5.0), hb(3), &mut out);
    assert_eq!(
        states_sent(&out).len(),
        2,
        "a new period; a plain heartbeat asks nothing"
    );
    // A liar answers with its lie.
    m.handle(secs(5.1), Input::Fault(Fault::Lie(TURN_RIGHT)), &mut out);
    out.clear();
    m.handle(secs(5.2), boot_hb(7), &mut out);
    assert_eq!(states_sent(&out), vec![(4, TURN_RIGHT, Some(43))]);
    assert_eq!(m.counters.states_sent, 3);
}

#[test]
fn a_restarted_coordinator_adopts_the_survivors_walk_and_sends_the_next_go_at_once() {
    // Node 1 (the lowest id) restarts at 20 s; 2..=4 restarted with it and know nothing,
    // 5..=7 survived walking at step 43. The boards went quiet long ago.
    let (mut m, mut out) = rejoiner(1, 20.0);
    for n in [5, 6, 7] {
        m.handle(secs(20.01), state(n, WALK, 43), &mut out);
    }
    for n in 2..=7 {
        m.handle(secs(20.3), hb(n), &mut out);
    }
    let before_window = secs(20.0).plus_us(timing::REJOIN_WINDOW_US - 1);
    m.handle(before_window, Input::Timer, &mut out);
    assert_eq!(m.decision(), None, "it waits until it has heard every peer");
    out.clear();
    let closes = secs(20.0).plus_us(timing::REJOIN_WINDOW_US);
    assert!(m.next_deadline() <= closes, "the window's end wakes it");
    m.handle(closes, Input::Timer, &mut out);
    assert_eq!(m.decision(), Some(WALK));
    assert_eq!(m.counters.states_adopted, 1);
    assert!(
        messages(&out).contains(&Message::Go {
            coordinator: 1,
            command: WALK,
            step: 44
        }),
        "the Go count continues where the survivors left it: {:?}",
        messages(&out)
    );
    assert_eq!(m.gait_step(), Some(44));
    assert_eq!(m.counters.steps_played, 1);
    assert_eq!(m.counters.last_step_at, Some(closes));
    // Answers after the window change nothing.
    m.handle(closes.plus_us(1), state(5, STOP, 50), &mut out);
    assert_eq!(m.decision(), Some(WALK));
}

#[test]
fn a_module_restarted_during_stop_holds_still_without_a_new_go() {
    let (mut m, mut out) = rejoiner(4, 30.0);
    for n in [1, 2, 3, 5, 6, 7] {
        m.handle(secs(30.01), state(n, STOP, 12), &mut out);
        m.handle(secs(30.5), hb(n), &mut out);
    }
    out.clear();
    run_until(&mut m, secs(30.5), secs(31.5), &mut out);
    assert_eq!(m.decision(), Some(STOP));
    assert_eq!(m.gait_step(), Some(12), "played stop itself");
    assert!(
        !messages(&out)
            .iter()
            .any(|m| matches!(m, Message::Go { .. })),
        "not the coordinator: it sends no Go"
    );
    // Limp the same way.
    let (mut l, mut lout) = rejoiner(4, 30.0);
    for n in [1, 2, 3, 5, 6, 7] {
        l.handle(secs(30.01), state(n, LIMP, 13), &mut lout);
        l.handle(secs(30.5), hb(n), &mut lout);
    }
    run_until(&mut l, secs(30.5), secs(31.5), &mut lout);
    assert_eq!(l.decision(), Some(LIMP));
    assert!(l.is_limp());
}

#[test]
fn one_lying_answer_cannot_override_what_the_other_answers_agree_on() {
    let (mut m, mut out) = rejoiner(1, 20.0);
    m.handle(secs(20.01), state(5, WALK, 43), &mut out);
    m.handle(secs(20.01), state(6, WALK, 43), &mut out);
    m.handle(secs(20.01), state(7, TURN_RIGHT, 9000), &mut out);
    for n in 2..=7 {
        m.handle(secs(20.3), hb(n), &mut out);
    }
    run_until(&mut m, secs(20.3), secs(21.5), &mut out);
    assert_eq!(m.decision(), Some(WALK));
    assert!(
        m.gait_step().is_some_and(|s| (44..50).contains(&s)),
        "the liar's step is not taken"
    );
    // One honest answer against one lie: nothing is adopted.
    let (mut t, mut tout) = rejoiner(1, 20.0);
    t.handle(secs(20.01), state(6, WALK, 43), &mut tout);
    t.handle(secs(20.01), state(7, TURN_RIGHT, 43), &mut tout);
    for n in 2..=7 {
        t.handle(secs(20.3), hb(n), &mut tout);
    }
    run_until(&mut t, secs(20.3), secs(21.5), &mut tout);
    assert_eq!(t.decision(), None);
    assert_eq!(t.counters.go_sent, 0);
}

// --- Self-reassembly: SAE gait steps and the end-module relay (seed 5.3, tables 5.1-5.3) ---

/// A module of a four-module cluster (0x41..=0x44) whose receiver scans from port 1 at boot
/// (no phase), booted at 0 with heartbeats of its three peers.
fn cluster_member(node: NodeId, out: &mut Vec<Output>) -> Module {
    let mut cfg = ModuleConfig::new(node);
    cfg.scan_phase_us = 0;
    let mut m = Module::new(cfg);
    m.handle(SimTime(0), Input::Timer, out);
    for peer in (0x41..=0x44).filter(|p| *p != node) {
        m.handle(SimTime(1), hb(peer), out);
    }
    m
}

fn ir(port: u8, byte: u8) -> Input {
    Input::Ir(IrFrame::new(port, byte).unwrap())
}

fn relay_reports(out: &[Output]) -> Vec<String> {
    frames(out)
        .iter()
        .filter(|f| matches!(Message::from_frame(f), Ok(Message::RelayReport { .. })))
        .map(bus::candump::format_frame)
        .collect()
}

fn ir_blinks(out: &[Output]) -> Vec<(PortSet, u8)> {
    out.iter()
        .filter_map(|o| match o {
            Output::Ir { ports, byte } => Some((*ports, *byte)),
            _ => None,
        })
        .collect()
}

#[test]
fn table_5_1_blink_your_virtual_id_lights_every_port_for_a_whole_scan() {
    let mut out = vec![];
    let mut m = cluster_member(0x44, &mut out);
    out.clear();
    // 0x3A1 : 0x08 in the seed; here the end module is 0x44: 0x344 : 0x08.
    let blink = Message::RelayCommand {
        end_module: 0x44,
        code: bus::catalog::relay_code::BLINK_VIRTUAL_ID,
    };
    assert_eq!(bus::candump::format_frame(&blink.to_frame()), "344#08");
    m.handle(secs(3.0), from_controller(blink), &mut out);
    timers_until(&mut m, secs(3.0), secs(6.0), &mut out);
    let blinks = ir_blinks(&out);
    assert!(
        blinks.iter().all(|b| *b == (PortSet::ALL_FACES, 0x04)),
        "{blinks:?}"
    );
    // Every 50 ms for seven 200 ms dwells and one period more.
    assert_eq!(blinks.len(), 30);
    assert_eq!(m.relay.virtual_id(), Some(4));
    // A relay command for another module is not ours.
    let mut other = cluster_member(0x43, &mut out);
    out.clear();
    other.handle(secs(3.0), from_controller(blink), &mut out);
    timers_until(&mut other, secs(3.0), secs(4.0), &mut out);
    assert!(ir_blinks(&out).is_empty());
}

#[test]
fn tables_5_1_to_5_3_an_end_module_reports_what_it_hears_once_per_burst() {
    let mut out = vec![];
    let mut m = cluster_member(0x44, &mut out);
    let set4 = Message::RelayCommand {
        end_module: 0x44,
        code: bus::catalog::relay_code::SET_VIRTUAL_ID_4,
    };
    m.handle(secs(2.5), from_controller(set4), &mut out);
    out.clear();
    // Port 3 is selected 400..600 ms into each 1.4 s scan: 2.8 s + 0.4 = 3.2 s. The other
    // end module blinks four times a dwell.
    for ms in [3210, 3260, 3310, 3360] {
        m.handle(SimTime::from_millis(ms), ir(3, 0x04), &mut out);
    }
    assert_eq!(relay_reports(&out), vec!["344#0403"]);
    // Table 5.3: the torso's end module relays "Select Stand Gait" 0x15.
    out.clear();
    for ms in [4610, 4660] {
        m.handle(
            SimTime::from_millis(ms),
            ir(3, bus::sae::gait::STAND_UP),
            &mut out,
        );
    }
    assert_eq!(relay_reports(&out), vec!["344#1503"]);
    // Relay bytes are never votes.
    assert!(
        !messages(&out)
            .iter()
            .any(|m| matches!(m, Message::Observation { .. }))
    );
    // The next burst of the same byte is reported again.
    out.clear();
    m.handle(SimTime::from_millis(3210 + 2800), ir(3, 0x04), &mut out);
    assert_eq!(relay_reports(&out), vec!["344#0403"]);
    assert_eq!(m.relay.counters.reports, 3);
}

#[test]
fn a_module_that_is_no_end_module_reports_nothing() {
    let mut out = vec![];
    let mut m = cluster_member(0x42, &mut out);
    out.clear();
    for ms in [3210, 3260] {
        m.handle(SimTime::from_millis(ms), ir(3, 0x04), &mut out);
    }
    assert!(relay_reports(&out).is_empty());
}

#[test]
fn a_gait_code_relayed_is_blinked_on_all_ports() {
    let mut out = vec![];
    let mut m = cluster_member(0x44, &mut out);
    out.clear();
    let stand = Message::RelayCommand {
        end_module: 0x44,
        code: bus::sae::gait::STAND_UP,
    };
    m.handle(secs(3.0), from_controller(stand), &mut out);
    let blinks = ir_blinks(&out);
    assert_eq!(blinks, vec![(PortSet::ALL_FACES, 0x15)]);
}

#[test]
fn an_sae_step_plays_the_modules_column_and_pushes_the_world() {
    let mut out = vec![];
    let mut m = cluster_member(0x42, &mut out);
    assert_eq!(m.virtual_id(), Some(2));
    out.clear();
    let crawl = bus::sae::gait::CRAWL;
    let step = Message::SaeStep {
        controller: bus::catalog::CONTROLLER_NODE,
        code: crawl,
        step: 5,
    };
    m.handle(secs(3.0), from_controller(step), &mut out);
    assert!(out.contains(&Output::Actuate {
        command: crawl,
        step: 5
    }));
    assert!(out.contains(&Output::Event(Event::Stepped {
        command: crawl,
        step: 5
    })));
    let want = gaits::sae_gait(crawl).unwrap().angle(5, 2).unwrap();
    assert_eq!(m.servo_goal(), want);
    assert_eq!(m.counters.sae_steps, 1);
    // An unknown code is ignored and counted.
    out.clear();
    let bad = Message::SaeStep {
        controller: bus::catalog::CONTROLLER_NODE,
        code: 0x0C,
        step: 0,
    };
    m.handle(secs(3.1), from_controller(bad), &mut out);
    assert!(!out.iter().any(|o| matches!(o, Output::Actuate { .. })));
    assert_eq!(m.counters.sae_unknown, 1);
}
