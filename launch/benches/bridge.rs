//! The bridge of runs across hosts (issue 16), measured on real processes: two `ckbot bridge`
//! processes (the release binary, `--features hosts`), each on its own iceoryx2 prefix (two
//! emulated hosts), Zenoh between them on 127.0.0.1.
//!
//! `cargo bench -p launch --features hosts --bench bridge` (about 1 minute) prints a table and
//! writes `launch/benches/results/bridge.json`.
//!
//! **Latency.** An echo (a thread of this harness on host 0, in its own iceoryx2 node) takes
//! every sample of `ckbot/can0/tx` and publishes it back on `ckbot/can0/rx`, as a wire does.
//! A sender publishes a CAN envelope on `can0/tx` and waits in a WaitSet for its echo on
//! `can0/rx`: from host 0 (the local path: one iceoryx2 hop each way) and from host 1 (across:
//! host 1 -> bridge-1 -> Zenoh -> bridge-0 -> echo -> bridge-0 -> Zenoh -> bridge-1 -> host 1),
//! alternating in the same run, 2,000 round trips each, after the bridges' start-up phase of
//! frequent discovery (11 s). Ratio = across / local (p50).
//!
//! **Throughput.** Host 1 publishes IR envelopes on `ckbot/ir/tx` at a paced rate for 2 s; a
//! sink on host 0 counts what arrives and what it lost (gaps in the sender's sequence numbers,
//! as every receiver counts `rx_dropped`). Rates rise until the bridge drops or falls behind;
//! the figure is the highest rate carried whole.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use bus::envelope::{Body, Origin};
use bus::{CanFrame, ModuleAddr, PortSet, ProcessName};
use launch::hosts::{BridgeSpec, host_prefix, loopback_endpoints};
use shell::transport::{self, Receiver, RunLayout, Sender, Shape};
use shell::{Context, SimClock};

const CKBOT: &str = env!("CARGO_BIN_EXE_ckbot");
const ROUND_TRIPS: usize = 2000;

struct Bridges {
    children: Vec<Child>,
    dir: PathBuf,
    base: String,
}

impl Drop for Bridges {
    fn drop(&mut self) {
        for c in &mut self.children {
            let _ = launch::signal::send(c.id(), launch::signal::Signal::Term);
        }
        for c in &mut self.children {
            let _ = c.wait();
        }
        launch::shm::remove(&self.base);
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

fn start_bridges(dir: &Path, base: &str, layout: &RunLayout) -> Bridges {
    for sub in ["logs", "stats", "ready"] {
        std::fs::create_dir_all(dir.join(sub)).unwrap();
    }
    let endpoints = loopback_endpoints(2).unwrap();
    let mut children = Vec::new();
    for h in 0..2u8 {
        let name = ProcessName::Bridge(h);
        let spec = BridgeSpec {
            ctx: Context {
                prefix: host_prefix(base, h),
                run_dir: dir.to_path_buf(),
                clock: SimClock::starting_in(Duration::from_secs(3600), 1.0),
                name: name.to_string(),
                host: h,
                sizing: Default::default(),
            },
            host: h,
            hosts: 2,
            namespace: format!("ckbot/{}", base.trim_end_matches('_')),
            listen: endpoints[h as usize].clone(),
            connect: endpoints[..h as usize].to_vec(),
            layout: layout.clone(),
            module_hosts: vec![(ModuleAddr::new(0, 1), 1)],
            wire_host: 0,
        };
        let child = Command::new(CKBOT)
            .arg("bridge")
            .arg(serde_json::to_string(&spec).unwrap())
            .env("CKBOT_PREFIX", host_prefix(base, h))
            .env("CKBOT_PARENT_PID", std::process::id().to_string())
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(dir.join(format!("logs/{name}.stderr"))).unwrap())
            .spawn()
            .expect("ckbot bridge (build with --features hosts)");
        children.push(child);
    }
    let bridges = Bridges {
        children,
        dir: dir.to_path_buf(),
        base: base.to_string(),
    };
    let deadline = Instant::now() + Duration::from_secs(60);
    while !(0..2).all(|h| shell::ready_path(dir, &ProcessName::Bridge(h).to_string()).exists()) {
        assert!(
            Instant::now() < deadline,
            "bridges not ready; see {}/logs",
            dir.display()
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    let clock = SimClock::starting_in(Duration::ZERO, 1.0);
    std::fs::write(shell::clock_path(dir), serde_json::to_vec(&clock).unwrap()).unwrap();
    bridges
}

/// Blocks until `rx` has an envelope whose first data bytes are `tag`, or the deadline.
fn await_tag(
    ws: &transport::IpcWaitSet,
    guard: &[iceoryx2::waitset::WaitSetGuard<iceoryx2::prelude::ipc::Service>],
    rx: &Receiver,
    tag: u32,
    deadline: Instant,
) -> bool {
    let mut fired = [false];
    loop {
        let mut found = false;
        rx.drain(|env| {
            if let Body::Can(f) = env.body
                && f.data().get(..4) == Some(&tag.to_le_bytes())
            {
                found = true;
            }
        });
        if found {
            return true;
        }
        let now = Instant::now();
        if now >= deadline {
            return false;
        }
        let _ = transport::wait_once(ws, guard, &mut fired, deadline - now);
    }
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

fn main() {
    if !std::env::args().any(|a| a == "--bench") {
        return;
    }
    let base = format!("ckbench{:x}_", std::process::id());
    let dir = std::env::temp_dir().join(format!("ckbot-bridge-bench-{}", std::process::id()));
    let layout = RunLayout {
        segments: vec![(0, vec![1])],
        modules: vec![ModuleAddr::new(0, 1)],
        cameras: vec![],
        hosts: 2,
    };
    let _bridges = start_bridges(&dir, &base, &layout);
    let p0 = host_prefix(&base, 0);
    let p1 = host_prefix(&base, 1);

    // The echo on host 0, as a wire: can0/tx in, can0/rx out.
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let echo = {
        let p0 = p0.clone();
        let stop = stop.clone();
        std::thread::spawn(move || {
            let node = transport::create_node(&p0, "echo").unwrap();
            let rx = Receiver::open(&node, &transport::can_tx(0), Shape::ManyToOne).unwrap();
            let mut tx = Sender::open(
                &node,
                &transport::can_rx(0),
                Shape::OneToMany,
                Origin::Wire(0),
            )
            .unwrap();
            let ws = transport::create_waitset().unwrap();
            let guard = [ws.attach_notification(rx.listener()).unwrap()];
            let mut fired = [false];
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                let _ = transport::wait_once(&ws, &guard, &mut fired, Duration::from_millis(100));
                let mut any = false;
                rx.drain(|env| {
                    let _ = tx.publish(env.sim_us, env.body);
                    any = true;
                });
                if any {
                    let _ = tx.notify();
                }
            }
        })
    };
    // The sink on host 0 for the throughput part.
    let sink_node = transport::create_node(&p0, "sink").unwrap();
    let sink = Receiver::open(&sink_node, &transport::ir_tx(), Shape::RunToOne).unwrap();

    let sides: Vec<(&str, String)> = vec![
        ("local (host 0)", p0.clone()),
        ("across (host 1)", p1.clone()),
    ];
    let mut nodes = Vec::new();
    let mut rxs = Vec::new();
    let mut txs = Vec::new();
    for (i, (_, prefix)) in sides.iter().enumerate() {
        let node = transport::create_node(prefix, &format!("pinger{i}")).unwrap();
        rxs.push(Receiver::open(&node, &transport::can_rx(0), Shape::OneToMany).unwrap());
        txs.push(
            Sender::open(
                &node,
                &transport::can_tx(0),
                Shape::ManyToOne,
                Origin::node(1),
            )
            .unwrap(),
        );
        nodes.push(node);
    }
    let ws = transport::create_waitset().unwrap();
    let guards: Vec<_> = rxs
        .iter()
        .map(|rx| [ws.attach_notification(rx.listener()).unwrap()])
        .collect();
    // Until the bridges link the services both ways (discovery), nothing crosses.
    eprintln!("bridge bench: waiting for the link to carry a round trip");
    let linked = Instant::now() + Duration::from_secs(30);
    let mut tag = 0u32;
    loop {
        tag += 1;
        let (rx, tx) = (&rxs[1], &mut txs[1]);
        let f = CanFrame::new(0x100, &tag.to_le_bytes()).unwrap();
        tx.publish(0, Body::Can(f)).unwrap();
        tx.notify().unwrap();
        if await_tag(
            &ws,
            &guards[1],
            rx,
            tag,
            Instant::now() + Duration::from_millis(200),
        ) {
            break;
        }
        assert!(
            Instant::now() < linked,
            "no round trip across the bridges in 30 s"
        );
    }
    // The bridges look for new services four times a second while a run starts (10 s), then
    // every 2 s: the figures are of the steady state, after that.
    let warm = Instant::now() + Duration::from_secs(11);
    while Instant::now() < warm {
        std::thread::sleep(Duration::from_millis(100));
    }
    let mut rtt: Vec<Vec<f64>> = vec![Vec::new(), Vec::new()];
    let mut lost = [0usize; 2];
    for n in 0..ROUND_TRIPS * 2 {
        let side = n % 2;
        tag += 1;
        let (rx, tx) = (&rxs[side], &mut txs[side]);
        // Replies to the other side's pings (the fan-out reaches both hosts) are skipped.
        rx.drain(|_| {});
        let f = CanFrame::new(0x100, &tag.to_le_bytes()).unwrap();
        let t0 = Instant::now();
        tx.publish(0, Body::Can(f)).unwrap();
        tx.notify().unwrap();
        if await_tag(&ws, &guards[side], rx, tag, t0 + Duration::from_secs(1)) {
            rtt[side].push(t0.elapsed().as_secs_f64() * 1e6);
        } else {
            lost[side] += 1;
        }
    }
    for r in &mut rtt {
        r.sort_by(f64::total_cmp);
    }
    println!("round trip module -> wire (echo) -> module, {ROUND_TRIPS} each, same run:");
    println!("| path | p50 us | p99 us | lost |");
    println!("|---|---|---|---|");
    for (i, (name, _)) in sides.iter().enumerate() {
        println!(
            "| {name} | {:.0} | {:.0} | {} |",
            percentile(&rtt[i], 0.5),
            percentile(&rtt[i], 0.99),
            lost[i]
        );
    }
    let ratio = percentile(&rtt[1], 0.5) / percentile(&rtt[0], 0.5);
    println!("ratio across / local (p50): {ratio:.1}x");

    // Throughput host 1 -> host 0.
    let node1 = transport::create_node(&p1, "flood").unwrap();
    let mut flood = Sender::open(
        &node1,
        &transport::ir_tx(),
        Shape::RunToOne,
        Origin::node(1),
    )
    .unwrap();
    // One sample first, so the sink knows the sender's sequence and counts any gap after it.
    flood
        .publish(
            0,
            Body::IrTx {
                ports: PortSet::ALL_FACES,
                byte: 0,
            },
        )
        .unwrap();
    flood.notify().unwrap();
    let primed = Instant::now() + Duration::from_secs(5);
    while sink.counters().received == 0 && Instant::now() < primed {
        sink.drain(|_| {});
        std::thread::sleep(Duration::from_millis(5));
    }
    let mut rates = Vec::new();
    let mut best = 0u64;
    for rate in [1_000u64, 2_000, 5_000, 10_000, 20_000, 50_000, 100_000] {
        sink.drain(|_| {});
        let before = sink.counters();
        let span = Duration::from_secs(2);
        let t0 = Instant::now();
        let mut sent = 0u64;
        while t0.elapsed() < span {
            let due = (t0.elapsed().as_secs_f64() * rate as f64) as u64;
            while sent < due {
                flood
                    .publish(
                        sent,
                        Body::IrTx {
                            ports: PortSet::ALL_FACES,
                            byte: (sent & 0xff) as u8,
                        },
                    )
                    .unwrap();
                sent += 1;
            }
            flood.notify().unwrap();
            // The sink reads as a receiver would, every millisecond.
            sink.drain(|_| {});
            std::thread::sleep(Duration::from_millis(1));
        }
        // What arrives within a second after the last send counts.
        let settle = Instant::now() + Duration::from_secs(1);
        while Instant::now() < settle {
            sink.drain(|_| {});
            std::thread::sleep(Duration::from_millis(5));
        }
        let after = sink.counters();
        let received = after.received - before.received;
        let dropped = after.dropped - before.dropped;
        let whole = received == sent;
        eprintln!("bridge bench: {rate}/s: sent {sent}, received {received}, lost {dropped}");
        rates.push(serde_json::json!({"rate_per_s": rate, "sent": sent, "received": received, "lost": dropped}));
        if whole {
            best = rate;
        } else {
            break;
        }
    }
    println!(
        "throughput host 1 -> host 0 (IR envelopes, 2 s per rate): carried whole up to {best}/s"
    );
    for r in &rates {
        println!("  {r}");
    }
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let _ = echo.join();
    let result = serde_json::json!({
        "round_trips": ROUND_TRIPS,
        "local_p50_us": percentile(&rtt[0], 0.5),
        "local_p99_us": percentile(&rtt[0], 0.99),
        "across_p50_us": percentile(&rtt[1], 0.5),
        "across_p99_us": percentile(&rtt[1], 0.99),
        "lost": lost,
        "ratio_p50": ratio,
        "throughput": rates,
        "carried_whole_per_s": best,
    });
    let out = Path::new(env!("CARGO_MANIFEST_DIR")).join("benches/results/bridge.json");
    let _ = std::fs::write(&out, serde_json::to_vec_pretty(&result).unwrap());
    eprintln!("bridge bench: wrote {}", out.display());
}
