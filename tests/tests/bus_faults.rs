//! End-to-end tests of the bus under bad input and faults, with real processes: random bytes
//! on a segment, the IR path through the world, a wire killed and restarted.

use std::time::Duration;

use bus::{Body, Envelope, Origin, PortSet};
use shell::transport::{self, Sender, Shape};
use tests::*;

const EXE: &str = env!("CARGO_BIN_EXE_ckbot-e2e");

/// Deterministic pseudo-random bytes (xorshift), some of which might even decode.
fn garbage(seed: u64, n: usize) -> Vec<Vec<u8>> {
    let mut x = seed;
    (0..n)
        .map(|i| {
            let len = 1 + i % 40;
            (0..len)
                .map(|_| {
                    x ^= x << 13;
                    x ^= x >> 7;
                    x ^= x << 17;
                    x as u8
                })
                .collect()
        })
        .collect()
}

#[test]
fn random_bytes_on_the_bus_are_counted_as_decode_errors_and_crash_nothing() {
    let dir = run_dir("garbage");
    let swarm = Swarm::live_caterpillar(EXE, &dir);
    let prefix = run_prefix(&dir);
    let node = transport::create_node(&prefix, "test-garbage").unwrap();
    let samples = garbage(0xC0FFEE, 200);
    let invalid = samples
        .iter()
        .filter(|s| Envelope::decode(s).is_err())
        .count() as u64;
    assert!(invalid > 150, "most random bytes are not envelopes");
    let open = |service: String, shape, tool| {
        Sender::open(&node, &service, shape, Origin::Tool(tool)).unwrap()
    };
    // Straight onto the fan-out side, so every module receives them...
    let mut fanout = open(transport::can_rx(0), Shape::OneToMany, 1);
    // ...and onto the wire's input.
    let mut to_wire = open(transport::can_tx(0), Shape::ManyToOne, 2);
    for s in &samples {
        if Envelope::decode(s).is_err() {
            fanout.publish_raw(s).unwrap();
            to_wire.publish_raw(s).unwrap();
        }
    }
    fanout.notify().unwrap();
    to_wire.notify().unwrap();
    // Keep the publishers alive until the samples are read: a vanished publisher's unread
    // samples go with it (as frames on a CAN bus whose sender lost power mid-frame would).
    let counted = wait_modules(&dir, &CATERPILLAR_IDS, Duration::from_secs(20), |s| {
        s["decode_errors"].as_u64() == Some(invalid)
    });
    assert!(counted, "every module counts exactly the malformed samples");
    drop((fanout, to_wire, node));
    // The swarm still works: membership holds and heartbeats flow.
    swarm.expect_membership(
        &CATERPILLAR_IDS,
        Duration::from_secs(10),
        "membership holds",
    );
    let s = swarm.stop_and_summary();
    for m in s["modules"].as_array().unwrap() {
        assert_eq!(m["decode_errors"].as_u64(), Some(invalid));
        assert_eq!(m["alive_at_end"], true, "no module crashed");
    }
    let wire = summary_process(&s, "wire");
    assert_eq!(
        wire["decode_errors"].as_u64(),
        Some(invalid),
        "the wire rejects them too"
    );
    assert!(wire["exit"].as_str().unwrap().starts_with("exit 0"));
}

#[test]
fn an_ir_byte_reaches_only_the_touching_port_of_the_topology_neighbour() {
    let dir = run_dir("ir");
    let flags = "--duration 600 --log-level debug --no-timeline";
    let swarm = Swarm::formed(EXE, &dir, "quadruped16", flags, &QUADRUPED_IDS);
    let prefix = run_prefix(&dir);
    let node = transport::create_node(&prefix, "test-ir").unwrap();
    // This test stands in for the front shoulder's (0x12) IR transmitter: the bytes go
    // module -> world -> neighbour exactly as the module's own blinks would.
    let mut ir = Sender::open(
        &node,
        &transport::ir_tx(),
        Shape::RunToOne,
        Origin::node(0x12),
    )
    .unwrap();
    // Port 3 of 0x12 touches port 1 of 0x31 (quadruped16.toml).
    ir.publish(
        0,
        Body::IrTx {
            ports: PortSet::single(3).unwrap(),
            byte: 0xA5,
        },
    )
    .unwrap();
    ir.notify().unwrap();
    let arrived = wait_for(Duration::from_secs(20), || {
        stats(&dir, ProcessName::module(0x31)).is_some_and(|s| s["ir_rx"] == 1)
    });
    assert!(arrived, "leg-fl-1 received the byte");
    // The world delivered it to port 1 of 0x31 (its debug log names every delivery); the
    // module's receiver may not have been listening to that port just then (seed 4.4: one
    // port at a time), but the byte reached its process (ir_rx above).
    let world_log = std::fs::read_to_string(dir.join("logs/world.jsonl")).unwrap();
    let deliveries: Vec<serde_json::Value> = world_log
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|v| v["message"] == "ir delivery")
        .collect();
    assert_eq!(deliveries.len(), 1, "exactly one delivery: {deliveries:?}");
    let f = &deliveries[0]["fields"];
    // `to` is the module's address in the run, as text (`0x31`: segment 0).
    let to = f["to"]
        .as_str()
        .and_then(|t| t.parse::<bus::ModuleAddr>().ok());
    assert_eq!(
        (to, f["port"].as_u64(), f["byte"].as_u64()),
        (Some(bus::ModuleAddr::from(0x31)), Some(1), Some(0xA5)),
        "{f}"
    );
    // Give any stray delivery a chance to show, then check nobody else heard it.
    assert!(wait_for(Duration::from_secs(3), || stats(
        &dir,
        ProcessName::World
    )
    .is_some_and(|s| s["ir"]["ir_tx"] == 1)));
    let s = swarm.stop_and_summary();
    for m in s["modules"].as_array().unwrap() {
        let want = if m["node_id"] == 0x31 { 1 } else { 0 };
        assert_eq!(
            m["ir_rx"], want,
            "module {} heard {} IR bytes",
            m["node_id"], m["ir_rx"]
        );
    }
    assert_eq!(
        summary_process(&s, "world")["extra"]["ir"]["ir_delivered"],
        1
    );
}

#[test]
fn a_wire_killed_and_restarted_resumes_the_segment() {
    let dir = run_dir("wire-restart");
    // Formed before the cut.
    let swarm = Swarm::formed(
        EXE,
        &dir,
        "caterpillar7",
        "--speed 2 --duration 600 --at 3:kill:wire:0 --at 8:restart:wire:0",
        &CATERPILLAR_IDS,
    );
    // During the silence every module marks its peers dead...
    let alone = wait_modules(&dir, &CATERPILLAR_IDS, Duration::from_secs(30), |s| {
        s["live_nodes"].as_array().map(|l| l.len()) == Some(1)
    });
    assert!(alone, "modules noticed the silent bus");
    // ...and rebuilds the membership once the restarted wire carries heartbeats again.
    let minute = Duration::from_secs(60);
    swarm.expect_membership(&CATERPILLAR_IDS, minute, "membership rebuilt");
    let s = swarm.stop_and_summary();
    assert!(all_alive_at_end(&s), "modules survived the silence");
    assert_eq!(summary_process(&s, "wire")["restarts"], 1);
    assert_eq!(fault_actions(&s), ["3:kill:wire:0", "8:restart:wire:0"]);
}

/// Acceptance filters on real processes: every module tells the wire its filter, servo
/// commands reach only their module (its personal lane), position reports reach no module
/// (the monitors' lane), heartbeats reach all; a restarted wire is told again, and the
/// servos still follow their commands after it.
#[test]
fn modules_register_acceptance_filters_and_a_restarted_wire_is_told_again() {
    let dir = run_dir("acceptance");
    let s = Swarm::launch(
        EXE,
        &dir,
        "caterpillar7",
        "--speed 2 --duration 14 --no-timeline --at 1:servo:all:4000 --at 5:kill:wire:0 \
         --at 6:restart:wire:0 --at 9:servo:all:-4000",
    )
    .summary(Duration::from_secs(120));
    let wire = stats(&dir, ProcessName::Wire(0)).expect("wire stats");
    let lanes = &wire["lanes"];
    // The second life of the wire: every module registered again after the restart.
    assert_eq!(lanes["registered"], 7, "{lanes}");
    assert!(lanes["registrations"].as_u64().unwrap() >= 7, "{lanes}");
    assert_eq!(lanes["refused"], 0);
    let class = |c: u64| {
        lanes["by_class"]
            .as_array()
            .unwrap()
            .iter()
            .find(|l| l["class"] == c)
            .cloned()
            .unwrap()
    };
    let (commands, sensors, heartbeats) = (class(0x100), class(0x200), class(0x700));
    // The second life saw the -4000 command to each of the seven, one lane each.
    assert!(commands["personal"].as_u64().unwrap() >= 7, "{commands}");
    assert_eq!(
        commands["shared"], 0,
        "no command woke every module: {commands}"
    );
    assert!(
        sensors["monitors_only"].as_u64().unwrap() > 0,
        "position reports: {sensors}"
    );
    assert!(heartbeats["shared"].as_u64().unwrap() > 0, "{heartbeats}");
    assert!(commands["saved"].as_u64().unwrap() >= 6 * 7, "{commands}");
    for id in CATERPILLAR_IDS {
        let m = module_stats(&dir, id);
        assert_eq!(
            m["position_centideg"], -4000,
            "{id:#04x} followed the command after the restart"
        );
        // The wire kept (nearly) everything the filter rejects away; what reached the
        // module before its registration or after the wire's restart is dropped by it.
        let filtered = m["frames_filtered"].as_u64().unwrap();
        assert!(filtered < 50, "{id:#04x} filtered {filtered}");
    }
    assert_eq!(s["leftover_shm_files"].as_array().unwrap().len(), 0);
}
