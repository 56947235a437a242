//! Benchmarks 1 and 2 of issue 2: frame latency through the wire process, with real OS processes
//! and real iceoryx2, each set against an anchor measured in the same run.
//!
//! `cargo bench -p shell --bench latency` (a `harness = false` bench). Without `--bench` on the
//! command line (e.g. `cargo test --benches`) it runs a short smoke version and writes nothing.
//!
//! # Processes
//! The harness re-executes itself (`std::env::current_exe()`); the environment variable
//! `CKBENCH_SPEC` (a JSON [`ChildSpec`]) chooses the role of a child. Every child calls
//! [`shell::die_with_parent`] first, so nothing outlives the harness; at the end the
//! harness sends SIGTERM, then SIGKILL, to every child it started and removes the run's
//! `/dev/shm/<prefix>*` and `/tmp/iceoryx2/**/*<prefix>*` files (prefix `ckbench<pid>_`).
//!
//! * `wire`: [`shell::wire::run`] for one segment, ideal timing, exactly as the launcher
//!   runs it (it records candump and stats into a temporary run folder).
//! * `driver`: the sending module. It publishes to `can_tx` and is subscribed to `can_rx` like
//!   any module (so the wire also notifies it with its own frame, which it drains and ignores);
//!   it sleeps in `nanosleep` between samples, so only the measured receivers wake.
//! * `ice-rx`: a receiving module blocked in an iceoryx2 WaitSet on its `can_rx` listener.
//! * `uds-rx` / `uds-relay`: blocking `recv` on a Unix datagram socket (anchors).
//! * `lean-wire` (diagnostic): the wire loop with its per-frame file work moved off the frame's
//!   path, on its own segment, to price that work (see [`lean_wire`]).
//!
//! # Method
//! Each sample is one frame sent after a pause of 1 ms plus up to 0.25 ms of pseudo-random jitter,
//! so every receiver is asleep when it arrives: a cold blocking wake-up, never a busy pipeline.
//! The driver stamps `CLOCK_MONOTONIC` ([`shell::monotonic_ns`], shared by all processes)
//! just before it publishes and writes the stamp into the frame's data; the receiver stamps the
//! same clock as it takes the decoded envelope and reports the difference. The first rounds are a
//! warm-up and are discarded. Percentiles are nearest-rank over the sorted samples.
//!
//! The paths of one benchmark are interleaved sample by sample (round robin), so CPU frequency,
//! other load on the machine and cache state hit all of them alike.
//!
//! **Benchmark 1** (one-way, module -> module): driver -> `can_tx` -> wire (wake-up 1) ->
//! `can_rx` -> receiver (wake-up 2). Interleaved with
//! * the **anchor**: one Unix datagram socket hop between two processes (blocking `recv`);
//! * two socket hops through a relay process (the floor of two blocking wake-ups);
//! * one direct iceoryx2 hop (publish + notify -> WaitSet), to split the cost of the wire path
//!   into "iceoryx2 hop" and "wire process" parts;
//! * one socket hop whose receiver blocks in `epoll_wait` and then reads until EAGAIN (the
//!   syscall pattern of an iceoryx2 listener in a WaitSet, without iceoryx2), to split the
//!   iceoryx2 hop into "epoll instead of recv" and "iceoryx2 itself";
//! * the same frame through the diagnostic `lean-wire` (segment 2).
//!
//! Goal: p50(wire) <= 2.6 x p50(one socket hop).
//!
//! **Benchmark 2** (fan-out): the driver's frame through the wire to 16 receiving modules; every
//! receiver stamps its own receive time and the harness takes, per frame, the latest of the 16
//! (the last receiver). Interleaved with a reference, the driver sending one datagram to each of
//! 16 socket receivers directly (the floor of 16 blocking wake-ups on this machine), and with the
//! same fan-out through the diagnostic `lean-wire`. Goal: p99(last receiver) <= 100 us.
//!
//! # Diagnostics
//! Besides the latencies the bench prints and stores, per process group, the CPU time and the
//! run-queue wait per frame (`/proc/<pid>/schedstat` before and after the sending), the time the
//! driver's send calls themselves take, and how busy all CPUs of the machine were meanwhile
//! (`/proc/stat`, every process counted: other work on a shared machine shows up here).
//!
//! # Knobs (environment)
//! `CKBENCH_ROUNDS`, `CKBENCH_FANOUT_ROUNDS`, `CKBENCH_WARMUP`, `CKBENCH_SPACING_US` change the
//! sample counts and spacing; `CKBENCH_FIFO=<prio>` runs every child under SCHED_FIFO (an
//! experiment that isolates the paths from other load on a shared machine: driver at `prio`,
//! wire and relay at `prio + 1`, receivers at `prio + 2`, so each woken process preempts its
//! waker on the same CPU; results then go to `latency-fifo.{json,md}`); `CKBENCH_WIRE_FIFO=<prio>` does so for the wire processes only (then a
//! receiver the wire wakes cannot preempt it before it has notified every listener);
//! `CKBENCH_LOG=1` shows the children's tracing on stderr.
//!
//! Percentiles are computed here (sort + nearest rank) rather than with a histogram crate: a few
//! thousand samples per path sort in microseconds and the exact values go into the JSON.

use std::collections::HashMap;
use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{Context as _, anyhow, bail};
use iceoryx2::prelude::CallbackProgression;
use iceoryx2::waitset::WaitSetRunResult;
use serde::{Deserialize, Serialize};

use bus::wire::{Delivery, Timing, Wire};
use bus::{Body, CanFrame, Envelope, Origin};
use shell::Context;
use shell::clock::{SimClock, monotonic_ns};
use shell::transport::{self, Receiver, Sender, Shape};
use shell::wire::WireSpec;

/// Environment variable carrying a child's [`ChildSpec`] as JSON.
const SPEC_ENV: &str = "CKBENCH_SPEC";
/// Direct iceoryx2 channel (driver -> one receiver, no wire) of the diagnostic path.
const DIRECT: &str = "ckbench/direct";
// All ids are of the COMMAND class (0x100 | node): the wire wakes the segment at once for them,
// while heartbeat and sensor frames ride on its next wake-up (up to 20 ms later).
/// CAN id of a measured sample; data = index (u16 LE) + send stamp (48-bit ns since epoch, LE).
const SAMPLE_ID: u16 = bus::catalog::class::COMMAND | 0x20;
/// CAN id of the driver's probe (waits until the wire echoes it back).
const PROBE_ID: u16 = bus::catalog::class::COMMAND | 0x21;
/// CAN id that tells receivers the run is over.
const END_ID: u16 = bus::catalog::class::COMMAND | 0x7F;
/// Socket datagram index that tells receivers the run is over.
const UDS_END: u32 = u32::MAX;
/// Receivers of the fan-out benchmark.
const FANOUT: usize = 16;
/// Node id the driver uses on the bus.
const DRIVER_NODE: u8 = 0x10;

const GOAL_RATIO_ONE_HOP: f64 = 2.6;
const GOAL_RATIO_TWO_HOPS: f64 = 1.3;
const GOAL_FANOUT_P99_US: f64 = 100.0;
/// Above this fraction of all CPUs busy while sending, the run is flagged as not quiet.
const QUIET_BUSY: f64 = 0.5;

// ---------------------------------------------------------------------------------------------
// Child processes

#[derive(Clone, Debug, Serialize, Deserialize)]
struct ChildSpec {
    name: String,
    prefix: String,
    run_dir: PathBuf,
    clock: SimClock,
    /// SCHED_FIFO priority for this child (0: the normal scheduler, as the launcher runs it).
    fifo: i32,
    role: Role,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
enum Role {
    Wire { segment: u8 },
    LeanWire { segment: u8 },
    IceRx { channel: String, fanout: bool },
    UdsRx { path: PathBuf, epoll: bool },
    UdsRelay { from: PathBuf, to: PathBuf },
    Driver(DriverSpec),
}

#[derive(Clone, Debug, Serialize, Deserialize)]
struct DriverSpec {
    /// Rounds (each round sends one sample on every path).
    rounds: u32,
    spacing_us: u64,
    paths: Vec<DriverPath>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
enum DriverPath {
    /// Publish to `can_tx` of this segment; its wire fans out on `can_rx`.
    Wire(u8),
    /// Publish to the direct iceoryx2 channel.
    Direct,
    /// One datagram to each of these sockets.
    Uds(Vec<PathBuf>),
}

/// What a receiver reports: (sample index, latency in ns).
#[derive(Debug, Default, Serialize, Deserialize)]
struct RxReport {
    samples: Vec<(u32, u64)>,
    /// iceoryx2 receivers only: (sample index, ns from the send stamp until the WaitSet
    /// returned), i.e. the latency without the receiver's own drain and decode.
    woken: Vec<(u32, u64)>,
    dropped: u64,
    decode_errors: u64,
}

fn say(line: &str) {
    let mut out = std::io::stdout().lock();
    let _ = writeln!(out, "{line}");
    let _ = out.flush();
}

/// The channels of a quadruped16 run, as its launcher sizes them: every process of the bench
/// creates its services so, whichever comes first (the fan-out's 16 receivers and the driver
/// fit in its spare ports).
const BENCH_SIZING: shell::transport::ChannelSizing =
    shell::transport::ChannelSizing { modules: 16 };

fn run_child(spec: ChildSpec) -> anyhow::Result<()> {
    shell::transport::size_channels(BENCH_SIZING);
    match spec.role.clone() {
        Role::Wire { segment } => shell::wire::run(WireSpec {
            ctx: Context {
                prefix: spec.prefix.clone(),
                run_dir: spec.run_dir.clone(),
                clock: spec.clock,
                name: spec.name.clone(),
                host: 0,
                sizing: BENCH_SIZING,
            },
            segment,
            members: Vec::new(),
            timing: Timing::Ideal,
        }),
        Role::LeanWire { segment } => lean_wire(&spec, segment),
        Role::IceRx { channel, fanout } => ice_rx(&spec, &channel, fanout),
        Role::UdsRx { path, epoll } => uds_rx(&spec, &path, epoll),
        Role::UdsRelay { from, to } => uds_relay(&from, &to),
        Role::Driver(d) => driver(&spec, &d),
    }
}

/// Moves this process to SCHED_FIFO at `priority` (an experiment knob, `CKBENCH_FIFO`).
fn set_fifo(priority: i32) -> anyhow::Result<()> {
    if priority <= 0 {
        return Ok(());
    }
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: sched_setscheduler reads the param we own and changes only this process.
    if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } != 0 {
        bail!("SCHED_FIFO {priority}: {}", std::io::Error::last_os_error());
    }
    Ok(())
}

fn since_epoch(clock: &SimClock) -> u64 {
    monotonic_ns().saturating_sub(clock.epoch_mono_ns)
}

fn sample_frame(index: u32, stamp_ns: u64) -> CanFrame {
    let mut data = [0u8; 8];
    data[..2].copy_from_slice(&(index as u16).to_le_bytes());
    data[2..].copy_from_slice(&stamp_ns.to_le_bytes()[..6]);
    CanFrame::new(SAMPLE_ID, &data).expect("valid sample frame")
}

fn parse_sample(frame: &CanFrame) -> Option<(u32, u64)> {
    let d = frame.data();
    if frame.id() != SAMPLE_ID || d.len() != 8 {
        return None;
    }
    let index = u16::from_le_bytes([d[0], d[1]]) as u32;
    let mut stamp = [0u8; 8];
    stamp[..6].copy_from_slice(&d[2..]);
    Some((index, u64::from_le_bytes(stamp)))
}

fn frame_of(env: &Envelope) -> Option<CanFrame> {
    match env.body {
        Body::CanDelivered { frame, .. } | Body::Can(frame) => Some(frame),
        _ => None,
    }
}

fn ws_err<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow!("waitset: {e:?}")
}

/// A module receiving frames: blocks in a WaitSet on the listener of `channel`.
fn ice_rx(spec: &ChildSpec, channel: &str, fanout: bool) -> anyhow::Result<()> {
    let node = transport::create_node(&spec.prefix, &spec.name)?;
    let shape = if fanout {
        Shape::OneToMany
    } else {
        Shape::OneToOne
    };
    let rx = Receiver::open(&node, channel, shape)?;
    let waitset = transport::create_waitset()?;
    let _guard = waitset.attach_notification(rx.listener()).map_err(ws_err)?;
    let mut report = RxReport {
        samples: Vec::with_capacity(20_000),
        ..Default::default()
    };
    say("READY");
    let mut done = false;
    while !done {
        let result = waitset
            .wait_and_process_once_with_timeout(
                |_| CallbackProgression::Continue,
                Duration::from_secs(1),
            )
            .map_err(ws_err)?;
        let woke = since_epoch(&spec.clock);
        // EINTR (a debugger or profiler attaching) is not a reason to stop; SIGTERM/SIGINT are,
        // and the WaitSet reports them as a termination request on the next call.
        if matches!(
            result,
            WaitSetRunResult::TerminationRequest | WaitSetRunResult::StopRequest
        ) {
            break;
        }
        rx.drain(|env| {
            let now = since_epoch(&spec.clock);
            let Some(frame) = frame_of(&env) else { return };
            if frame.id() == END_ID {
                done = true;
            } else if let Some((index, sent)) = parse_sample(&frame) {
                report.samples.push((index, now.saturating_sub(sent)));
                report.woken.push((index, woke.saturating_sub(sent)));
            }
        });
    }
    let c = rx.counters();
    report.dropped = c.dropped;
    report.decode_errors = c.decode_errors;
    say(&format!("RESULT {}", serde_json::to_string(&report)?));
    Ok(())
}

fn bind_fresh(path: &Path) -> anyhow::Result<UnixDatagram> {
    let _ = std::fs::remove_file(path);
    UnixDatagram::bind(path).with_context(|| format!("binding {}", path.display()))
}

/// The anchor's receiver: blocking `recv` on a Unix datagram socket.
/// With `epoll`, it blocks in `epoll_wait` (1 s timeout, as the WaitSet does) and then reads
/// non-blocking until EAGAIN, which is the syscall pattern of an iceoryx2 listener without
/// iceoryx2 (a diagnostic path).
fn uds_rx(spec: &ChildSpec, path: &Path, epoll: bool) -> anyhow::Result<()> {
    let sock = bind_fresh(path)?;
    let poller = if epoll {
        Some(Epoll::new(&sock)?)
    } else {
        None
    };
    sock.set_nonblocking(epoll)?;
    let mut report = RxReport {
        samples: Vec::with_capacity(20_000),
        ..Default::default()
    };
    say("READY");
    let mut buf = [0u8; 16];
    loop {
        let n = match &poller {
            None => sock.recv(&mut buf)?,
            Some(p) => match sock.recv(&mut buf) {
                Ok(n) => n,
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                    p.wait()?;
                    continue;
                }
                Err(e) => return Err(e.into()),
            },
        };
        let now = since_epoch(&spec.clock);
        if n != 12 {
            report.decode_errors += 1;
            continue;
        }
        let index = u32::from_le_bytes(buf[..4].try_into().expect("4 bytes"));
        let sent = u64::from_le_bytes(buf[4..12].try_into().expect("8 bytes"));
        if index == UDS_END {
            break;
        }
        report.samples.push((index, now.saturating_sub(sent)));
    }
    say(&format!("RESULT {}", serde_json::to_string(&report)?));
    Ok(())
}

/// A bare epoll instance watching one socket for input.
struct Epoll(i32);

impl Epoll {
    fn new(sock: &UnixDatagram) -> anyhow::Result<Self> {
        use std::os::fd::AsRawFd;
        // SAFETY: plain syscalls on descriptors we own; the event struct lives on our stack.
        unsafe {
            let fd = libc::epoll_create1(libc::EPOLL_CLOEXEC);
            if fd < 0 {
                bail!("epoll_create1: {}", std::io::Error::last_os_error());
            }
            let mut ev = libc::epoll_event {
                events: libc::EPOLLIN as u32,
                u64: 0,
            };
            if libc::epoll_ctl(fd, libc::EPOLL_CTL_ADD, sock.as_raw_fd(), &mut ev) != 0 {
                bail!("epoll_ctl: {}", std::io::Error::last_os_error());
            }
            Ok(Epoll(fd))
        }
    }

    fn wait(&self) -> anyhow::Result<()> {
        let mut ev = libc::epoll_event { events: 0, u64: 0 };
        // SAFETY: epoll_wait writes at most one event into `ev`, which we own.
        let n = unsafe { libc::epoll_wait(self.0, &mut ev, 1, 1000) };
        if n < 0 && std::io::Error::last_os_error().kind() != std::io::ErrorKind::Interrupted {
            bail!("epoll_wait: {}", std::io::Error::last_os_error());
        }
        Ok(())
    }
}

/// The middle of the two-hop socket path: forwards every datagram as it is.
fn uds_relay(from: &Path, to: &Path) -> anyhow::Result<()> {
    let sock = bind_fresh(from)?;
    let out = UnixDatagram::unbound()?;
    out.connect(to)
        .with_context(|| format!("connecting {}", to.display()))?;
    say("READY");
    let mut buf = [0u8; 16];
    loop {
        let n = sock.recv(&mut buf)?;
        out.send(&buf[..n])?;
        if n >= 4 && u32::from_le_bytes(buf[..4].try_into().expect("4 bytes")) == UDS_END {
            break;
        }
    }
    say("RESULT {}");
    Ok(())
}

/// A tiny xorshift for the spacing jitter (deterministic, no dependency).
/// Seeded send-time jitter, from the project's one generator.
struct Jitter(bus::rng::Rng);

impl Jitter {
    fn next_us(&mut self, max: u64) -> u64 {
        self.0.below(max)
    }
}

/// Where the driver sends one path's samples.
enum Out {
    /// An iceoryx2 channel (publish + notify).
    Ice(Box<Sender>),
    /// One datagram to each socket.
    Uds(Vec<UnixDatagram>),
}

impl Out {
    fn send_frame(&mut self, frame: CanFrame, uds_index: u32, stamp: u64) -> anyhow::Result<()> {
        match self {
            Out::Ice(tx) => {
                tx.publish(0, Body::Can(frame))?;
                tx.notify()?;
            }
            Out::Uds(socks) => {
                let mut buf = [0u8; 12];
                buf[..4].copy_from_slice(&uds_index.to_le_bytes());
                buf[4..].copy_from_slice(&stamp.to_le_bytes());
                for s in socks.iter() {
                    s.send(&buf)?;
                }
            }
        }
        Ok(())
    }
}

/// The sending module: probes each wire, then sends `rounds` samples on every path.
fn driver(spec: &ChildSpec, d: &DriverSpec) -> anyhow::Result<()> {
    let me = Origin::node(DRIVER_NODE);
    let node = transport::create_node(&spec.prefix, &spec.name)?;
    let mut outs = Vec::new();
    // Like any module, the driver hears each segment it sends on (its own frames come back).
    let mut echoes: Vec<(usize, Receiver)> = Vec::new();
    for (k, p) in d.paths.iter().enumerate() {
        outs.push(match p {
            DriverPath::Wire(seg) => {
                echoes.push((
                    k,
                    Receiver::open(&node, &transport::can_rx(*seg), Shape::OneToMany)?,
                ));
                Out::Ice(Box::new(Sender::open(
                    &node,
                    &transport::can_tx(*seg),
                    Shape::ManyToOne,
                    me,
                )?))
            }
            DriverPath::Direct => {
                Out::Ice(Box::new(Sender::open(&node, DIRECT, Shape::OneToOne, me)?))
            }
            DriverPath::Uds(targets) => {
                let mut socks = Vec::new();
                for t in targets {
                    let s = UnixDatagram::unbound()?;
                    s.connect(t)
                        .with_context(|| format!("connecting {}", t.display()))?;
                    socks.push(s);
                }
                Out::Uds(socks)
            }
        });
    }

    // Wait until every wire is up and echoes our frames back (the receivers are already up).
    let probe = CanFrame::new(PROBE_ID, &[]).expect("valid probe");
    for (k, echo) in &echoes {
        let deadline = Instant::now() + Duration::from_secs(20);
        loop {
            outs[*k].send_frame(probe, 0, 0)?;
            std::thread::sleep(Duration::from_millis(10));
            let mut seen = false;
            echo.drain(|env| seen |= frame_of(&env).is_some_and(|f| f.id() == PROBE_ID));
            if seen {
                break;
            }
            if Instant::now() > deadline {
                bail!("the wire of path {k} never echoed the probe");
            }
        }
    }

    let mut jitter = Jitter(bus::rng::Rng::new(0x5EED));
    let total = d.rounds as usize * d.paths.len();
    // Per path: how long the send itself took (stamp to return of the last send/notify), ns.
    let mut send_cost: Vec<Vec<u64>> = vec![Vec::with_capacity(d.rounds as usize); d.paths.len()];
    for i in 0..total {
        std::thread::sleep(Duration::from_micros(d.spacing_us + jitter.next_us(250)));
        for (_, echo) in &echoes {
            echo.drain(|_| {});
        }
        let k = i % d.paths.len();
        let index = i as u32;
        let t0 = monotonic_ns();
        let stamp = since_epoch(&spec.clock);
        outs[k].send_frame(sample_frame(index, stamp), index, stamp)?;
        send_cost[k].push(monotonic_ns() - t0);
    }

    std::thread::sleep(Duration::from_millis(20));
    let end = CanFrame::new(END_ID, &[]).expect("valid end frame");
    for out in &mut outs {
        out.send_frame(end, UDS_END, 0)?;
    }
    for (_, echo) in &echoes {
        echo.drain(|_| {});
    }
    say(&format!("DONE {}", serde_json::to_string(&send_cost)?));
    Ok(())
}

/// Diagnostic only (path `lean-wire`): the loop of [`shell::wire::run`] with its file
/// work taken off the path of a frame. The candump line is buffered after the wake-ups and
/// flushed on the 1 s tick, and no stats JSON is built per frame. Same [`Wire`] model, same
/// transport; the difference to the `wire` path is what that per-frame work costs.
fn lean_wire(spec: &ChildSpec, segment: u8) -> anyhow::Result<()> {
    let node = transport::create_node(&spec.prefix, &spec.name)?;
    let inbox = Receiver::open(&node, &transport::can_tx(segment), Shape::ManyToOne)?;
    let mut fanout = Sender::open(
        &node,
        &transport::can_rx(segment),
        Shape::OneToMany,
        Origin::Wire(segment),
    )?;
    let dir = spec.run_dir.join("bus");
    std::fs::create_dir_all(&dir)?;
    let mut record = std::io::BufWriter::new(std::fs::File::create(
        dir.join(format!("lean-can{segment}.log")),
    )?);
    let iface = shell::iface(segment);
    let mut wire = Wire::new(Timing::Ideal);
    let waitset = transport::create_waitset()?;
    let _inbox_guard = waitset
        .attach_notification(inbox.listener())
        .map_err(ws_err)?;
    let tick = waitset
        .attach_interval(Duration::from_secs(1))
        .map_err(ws_err)?;
    let mut deliveries: Vec<Delivery> = Vec::new();
    loop {
        let mut flush = false;
        let result = waitset
            .wait_and_process_once_with_timeout(
                |id| {
                    flush |= id.has_event_from(&tick);
                    CallbackProgression::Continue
                },
                Duration::from_secs(1),
            )
            .map_err(ws_err)?;
        if matches!(
            result,
            WaitSetRunResult::TerminationRequest | WaitSetRunResult::StopRequest
        ) {
            break;
        }
        let now = spec.clock.now();
        inbox.drain(|env| {
            if let Body::Can(frame) = env.body {
                wire.submit(now, env.origin, frame);
            }
        });
        wire.poll(now, &mut deliveries);
        for d in &deliveries {
            fanout.publish(
                d.at.micros(),
                Body::CanDelivered {
                    from: d.from,
                    frame: d.frame,
                },
            )?;
        }
        if !deliveries.is_empty() {
            fanout.notify()?;
        }
        for d in deliveries.drain(..) {
            writeln!(
                record,
                "{}",
                bus::candump::format_line(spec.clock.unix_us_at(d.at), &iface, &d.frame)
            )?;
        }
        if flush {
            record.flush()?;
        }
    }
    record.flush()?;
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// The harness (parent)

struct Harness {
    prefix: String,
    run_dir: PathBuf,
    clock: SimClock,
    fifo: i32,
    /// SCHED_FIFO priority for the wire processes only (0: same as every child).
    wire_fifo: i32,
    children: Vec<(String, Child)>,
    lines_tx: mpsc::Sender<(String, String)>,
    lines_rx: mpsc::Receiver<(String, String)>,
    /// Lines read but not asked for yet.
    inbox: Vec<(String, String)>,
}

impl Harness {
    fn new() -> anyhow::Result<Self> {
        let pid = std::process::id();
        let prefix = format!("ckbench{pid}_");
        let run_dir = std::env::temp_dir().join(format!("ckbench{pid}"));
        std::fs::create_dir_all(&run_dir)
            .with_context(|| format!("creating {}", run_dir.display()))?;
        let (lines_tx, lines_rx) = mpsc::channel();
        // The wire's power-on barrier waits for the launcher's clock file: write it up front.
        let clock = SimClock::starting_in(Duration::ZERO, 1.0);
        std::fs::write(shell::clock_path(&run_dir), serde_json::to_vec(&clock)?)?;
        Ok(Harness {
            prefix,
            run_dir,
            clock,
            fifo: 0,
            wire_fifo: 0,
            children: Vec::new(),
            lines_tx,
            lines_rx,
            inbox: Vec::new(),
        })
    }

    fn spawn(&mut self, name: &str, role: Role) -> anyhow::Result<()> {
        let spec = ChildSpec {
            name: name.to_string(),
            prefix: self.prefix.clone(),
            run_dir: self.run_dir.clone(),
            clock: self.clock,
            fifo: match role {
                Role::Wire { .. } | Role::LeanWire { .. } if self.wire_fifo > 0 => self.wire_fifo,
                _ if self.fifo == 0 => 0,
                // Each hop wakes a process of higher priority than the waker, so the woken one
                // runs at once on the waker's CPU, as an idle machine's wake-affine placement
                // does, instead of being pushed to the other CPU.
                Role::Driver(_) => self.fifo,
                Role::Wire { .. } | Role::LeanWire { .. } | Role::UdsRelay { .. } => self.fifo + 1,
                Role::IceRx { .. } | Role::UdsRx { .. } => self.fifo + 2,
            },
            role,
        };
        let exe = std::env::current_exe().context("finding the bench executable")?;
        let mut child = Command::new(exe)
            .env(SPEC_ENV, serde_json::to_string(&spec)?)
            .env("CKBOT_PARENT_PID", std::process::id().to_string())
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .with_context(|| format!("starting {name}"))?;
        let stdout = child.stdout.take().expect("piped stdout");
        let tx = self.lines_tx.clone();
        let who = name.to_string();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines() {
                let Ok(line) = line else { break };
                if tx.send((who.clone(), line)).is_err() {
                    return;
                }
            }
            let _ = tx.send((who, "EOF".to_string()));
        });
        self.children.push((name.to_string(), child));
        Ok(())
    }

    /// Waits until every child in `names` printed a line starting with `word`; returns the rest
    /// of each such line.
    fn expect(
        &mut self,
        names: &[String],
        word: &str,
        timeout: Duration,
    ) -> anyhow::Result<HashMap<String, String>> {
        let deadline = Instant::now() + timeout;
        let mut got = HashMap::new();
        let take =
            |who: &str, line: &str, got: &mut HashMap<String, String>| -> anyhow::Result<bool> {
                if !names.iter().any(|n| n == who) || got.contains_key(who) {
                    return Ok(false);
                }
                if let Some(rest) = line.strip_prefix(word) {
                    got.insert(who.to_string(), rest.trim().to_string());
                    return Ok(true);
                }
                if line == "EOF" {
                    bail!("{who} exited before it said {word}");
                }
                Ok(false)
            };
        let mut keep = Vec::new();
        for (who, line) in std::mem::take(&mut self.inbox) {
            if !take(&who, &line, &mut got)? {
                keep.push((who, line));
            }
        }
        self.inbox = keep;
        while got.len() < names.len() {
            let left = deadline.saturating_duration_since(Instant::now());
            let (who, line) = self.lines_rx.recv_timeout(left).map_err(|_| {
                let missing: Vec<_> = names.iter().filter(|n| !got.contains_key(*n)).collect();
                anyhow!("timed out waiting for {word} from {missing:?}")
            })?;
            if !take(&who, &line, &mut got)? {
                self.inbox.push((who, line));
            }
        }
        Ok(got)
    }

    fn schedstats(&self) -> HashMap<String, (u64, u64)> {
        self.children
            .iter()
            .filter_map(|(n, c)| Some((n.clone(), schedstat(c.id())?)))
            .collect()
    }

    /// SIGTERM to every child, SIGKILL to those still alive after a grace period, reap all.
    fn stop_children(&mut self) {
        for (_, c) in &self.children {
            // SAFETY: kill only sends a signal to a process we started and have not reaped.
            unsafe { libc::kill(c.id() as i32, libc::SIGTERM) };
        }
        let deadline = Instant::now() + Duration::from_secs(2);
        for (_, c) in &mut self.children {
            while c.try_wait().ok().flatten().is_none() && Instant::now() < deadline {
                std::thread::sleep(Duration::from_millis(10));
            }
            if c.try_wait().ok().flatten().is_none() {
                let _ = c.kill();
                let _ = c.wait();
            }
        }
        self.children.clear();
    }

    /// Removes the run's shared-memory and iceoryx2 files; returns how many were removed.
    fn clean_files(&self) -> usize {
        let mut removed = 0;
        if let Ok(dir) = std::fs::read_dir("/dev/shm") {
            for e in dir.flatten() {
                if e.file_name().to_string_lossy().starts_with(&self.prefix)
                    && std::fs::remove_file(e.path()).is_ok()
                {
                    removed += 1;
                }
            }
        }
        removed += remove_matching(Path::new("/tmp/iceoryx2"), &self.prefix);
        let _ = std::fs::remove_dir_all(&self.run_dir);
        removed
    }
}

impl Drop for Harness {
    fn drop(&mut self) {
        self.stop_children();
        self.clean_files();
    }
}

/// Removes, below `dir`, every file whose name contains `needle`.
fn remove_matching(dir: &Path, needle: &str) -> usize {
    let mut removed = 0;
    let Ok(entries) = std::fs::read_dir(dir) else {
        return 0;
    };
    for e in entries.flatten() {
        let path = e.path();
        let hit = e.file_name().to_string_lossy().contains(needle);
        match e.file_type() {
            Ok(t) if t.is_dir() => {
                if hit {
                    if std::fs::remove_dir_all(&path).is_ok() {
                        removed += 1;
                    }
                } else {
                    let here = remove_matching(&path, needle);
                    removed += here;
                    // A node folder emptied of our files is ours too (remove_dir keeps others').
                    if here > 0 {
                        let _ = std::fs::remove_dir(&path);
                    }
                }
            }
            Ok(_) if hit && std::fs::remove_file(&path).is_ok() => removed += 1,
            _ => {}
        }
    }
    removed
}

/// One path of a benchmark: how the driver sends and who receives.
struct PathDef {
    label: &'static str,
    send: DriverPath,
    receivers: Vec<String>,
}

/// Latencies of a path in ns, per receiver and sample index.
struct PathResult {
    label: &'static str,
    per_receiver: Vec<HashMap<u32, u64>>,
    /// Indices the driver sent on this path after the warm-up.
    expected: Vec<u32>,
    dropped: u64,
    /// First receiver, iceoryx2 only: latency until its WaitSet returned.
    woken: Dist,
    /// Time the driver spent in the send call(s) themselves.
    send_cost: Dist,
}

struct Phase {
    /// Names the driver (`driver-<name>`).
    name: &'static str,
    /// Wire processes (no READY line: the driver's probe waits for them).
    wires: Vec<(String, Role)>,
    rounds: u32,
    warmup: u32,
    spacing_us: u64,
    paths: Vec<PathDef>,
    /// Processes besides the receivers that must be ready first: (name, role).
    helpers: Vec<(String, Role)>,
    receiver_roles: Vec<(String, Role)>,
}

struct PhaseResult {
    paths: Vec<PathResult>,
    /// Fraction of all CPUs busy (anyone's processes) while the driver was sending.
    cpu_busy: f64,
    /// CPU time and run-queue wait per frame, by process group (from /proc/<pid>/schedstat).
    sched: Vec<(String, SchedCost)>,
}

#[derive(Clone, Debug, Serialize)]
struct SchedCost {
    cpu_us: f64,
    runqueue_wait_us: f64,
}

/// (on-CPU ns, run-queue wait ns) of a process, summed over its threads.
fn schedstat(pid: u32) -> Option<(u64, u64)> {
    let mut sum = (0, 0);
    for t in std::fs::read_dir(format!("/proc/{pid}/task"))
        .ok()?
        .flatten()
    {
        let text = std::fs::read_to_string(t.path().join("schedstat")).unwrap_or_default();
        let mut v = text
            .split_whitespace()
            .filter_map(|x| x.parse::<u64>().ok());
        sum.0 += v.next().unwrap_or(0);
        sum.1 += v.next().unwrap_or(0);
    }
    Some(sum)
}

/// (busy, total) jiffies of all CPUs from `/proc/stat`.
fn cpu_times() -> (u64, u64) {
    let text = std::fs::read_to_string("/proc/stat").unwrap_or_default();
    let Some(line) = text.lines().next() else {
        return (0, 0);
    };
    let v: Vec<u64> = line
        .split_whitespace()
        .skip(1)
        .filter_map(|x| x.parse().ok())
        .collect();
    let total: u64 = v.iter().take(8).sum();
    let idle = v.get(3).copied().unwrap_or(0) + v.get(4).copied().unwrap_or(0);
    (total - idle, total)
}

fn busy_fraction(a: (u64, u64), b: (u64, u64)) -> f64 {
    let total = b.1.saturating_sub(a.1);
    if total == 0 {
        0.0
    } else {
        b.0.saturating_sub(a.0) as f64 / total as f64
    }
}

fn run_phase(h: &mut Harness, phase: Phase) -> anyhow::Result<PhaseResult> {
    for (name, role) in &phase.wires {
        h.spawn(name, role.clone())?;
    }
    let mut ready = Vec::new();
    for (name, role) in &phase.receiver_roles {
        h.spawn(name, role.clone())?;
        ready.push(name.clone());
    }
    h.expect(&ready, "READY", Duration::from_secs(30))?;
    let mut helpers = Vec::new();
    for (name, role) in &phase.helpers {
        h.spawn(name, role.clone())?;
        helpers.push(name.clone());
    }
    h.expect(&helpers, "READY", Duration::from_secs(30))?;

    let driver_name = format!("driver-{}", phase.name);
    let spec = DriverSpec {
        rounds: phase.rounds,
        spacing_us: phase.spacing_us,
        paths: phase.paths.iter().map(|p| p.send.clone()).collect(),
    };
    h.spawn(&driver_name, Role::Driver(spec))?;
    let total = phase.rounds as u64 * phase.paths.len() as u64;
    let budget =
        Duration::from_micros(total * (phase.spacing_us + 600) * 2) + Duration::from_secs(30);
    let cpu_before = cpu_times();
    let sched_before = h.schedstats();
    let done = h.expect(std::slice::from_ref(&driver_name), "DONE", budget)?;
    let sched_after = h.schedstats();
    let busy = busy_fraction(cpu_before, cpu_times());
    let delta = |name: &str| -> (u64, u64) {
        let a = sched_before.get(name).copied().unwrap_or((0, 0));
        let b = sched_after.get(name).copied().unwrap_or((0, 0));
        (b.0.saturating_sub(a.0), b.1.saturating_sub(a.1))
    };
    // CPU and run-queue wait per frame of the processes on each path.
    let per = |names: &[String], frames: u64| -> SchedCost {
        let (cpu, wait) = names
            .iter()
            .map(|n| delta(n))
            .fold((0, 0), |x, y| (x.0 + y.0, x.1 + y.1));
        let div = (frames * names.len() as u64).max(1) as f64 * 1000.0;
        SchedCost {
            cpu_us: cpu as f64 / div,
            runqueue_wait_us: wait as f64 / div,
        }
    };
    let rounds = phase.rounds as u64;
    let mut sched: Vec<(String, SchedCost)> = phase
        .wires
        .iter()
        .map(|(n, _)| {
            (
                format!("{n} (per frame)"),
                per(std::slice::from_ref(n), rounds),
            )
        })
        .collect();
    for p in &phase.paths {
        sched.push((
            format!("{} receivers (per receiver per frame)", p.label),
            per(&p.receivers, rounds),
        ));
    }
    if !phase.helpers.is_empty() {
        let names: Vec<String> = phase.helpers.iter().map(|h| h.0.clone()).collect();
        sched.push((
            format!("{} (per frame)", names.join("+")),
            per(&names, rounds),
        ));
    }
    let send_cost: Vec<Vec<u64>> =
        serde_json::from_str(&done[&driver_name]).context("driver report")?;
    let all: Vec<String> = ready.iter().chain(&helpers).cloned().collect();
    let results = h.expect(&all, "RESULT", Duration::from_secs(20))?;
    h.stop_children();

    let n = phase.paths.len() as u32;
    let mut out = Vec::new();
    for (k, p) in phase.paths.iter().enumerate() {
        let expected: Vec<u32> = (phase.warmup..phase.rounds)
            .map(|r| r * n + k as u32)
            .collect();
        let mut per_receiver = Vec::new();
        let mut dropped = 0;
        let mut woken = Vec::new();
        for r in &p.receivers {
            let report: RxReport =
                serde_json::from_str(&results[r]).with_context(|| format!("report of {r}"))?;
            dropped += report.dropped;
            if woken.is_empty() {
                let w: HashMap<u32, u64> = report.woken.into_iter().collect();
                woken = expected.iter().filter_map(|i| w.get(i).copied()).collect();
            }
            per_receiver.push(
                report
                    .samples
                    .into_iter()
                    .filter(|(i, _)| i % n == k as u32)
                    .collect(),
            );
        }
        let cost = send_cost[k]
            .iter()
            .skip(phase.warmup as usize)
            .copied()
            .collect();
        out.push(PathResult {
            label: p.label,
            woken: dist(woken, 0),
            per_receiver,
            expected,
            dropped,
            send_cost: dist(cost, 0),
        });
    }
    Ok(PhaseResult {
        paths: out,
        cpu_busy: busy,
        sched,
    })
}

// ---------------------------------------------------------------------------------------------
// Statistics and reporting

#[derive(Clone, Debug, Serialize)]
struct Dist {
    samples: usize,
    lost: usize,
    p50_us: f64,
    p90_us: f64,
    p99_us: f64,
    max_us: f64,
    mean_us: f64,
}

fn dist(mut ns: Vec<u64>, lost: usize) -> Dist {
    ns.sort_unstable();
    let pick = |p: f64| -> f64 {
        if ns.is_empty() {
            return f64::NAN;
        }
        let rank = ((p * ns.len() as f64).ceil() as usize).clamp(1, ns.len());
        ns[rank - 1] as f64 / 1000.0
    };
    let mean = if ns.is_empty() {
        f64::NAN
    } else {
        ns.iter().sum::<u64>() as f64 / ns.len() as f64 / 1000.0
    };
    Dist {
        samples: ns.len(),
        lost,
        p50_us: pick(0.50),
        p90_us: pick(0.90),
        p99_us: pick(0.99),
        max_us: pick(1.0),
        mean_us: mean,
    }
}

/// p50(a) / p50(b) over consecutive blocks of `block` samples (the paths are interleaved, so
/// a block covers the same stretch of time for both): how stable the ratio is within one run.
fn block_ratios(a: &PathResult, b: &PathResult, block: usize) -> Vec<f64> {
    let (ra, rb) = (&a.per_receiver[0], &b.per_receiver[0]);
    a.expected
        .chunks(block)
        .zip(b.expected.chunks(block))
        .filter(|(x, _)| x.len() == block)
        .map(|(x, y)| {
            let da = dist(x.iter().filter_map(|i| ra.get(i).copied()).collect(), 0);
            let db = dist(y.iter().filter_map(|i| rb.get(i).copied()).collect(), 0);
            (da.p50_us / db.p50_us * 100.0).round() / 100.0
        })
        .collect()
}

fn by_label<'a>(r: &'a PhaseResult, label: &str) -> &'a PathResult {
    r.paths
        .iter()
        .find(|p| p.label == label)
        .expect("path of the phase")
}

/// Latency of the one receiver of a path.
fn single(p: &PathResult) -> Dist {
    let rx = &p.per_receiver[0];
    let ns: Vec<u64> = p
        .expected
        .iter()
        .filter_map(|i| rx.get(i).copied())
        .collect();
    let lost = p.expected.len() - ns.len();
    dist(ns, lost)
}

/// Latency of the last (and first) of all receivers of a path, per sample.
fn fan(p: &PathResult) -> (Dist, Dist, Dist) {
    let mut last = Vec::new();
    let mut first = Vec::new();
    let mut every = Vec::new();
    let mut lost = 0;
    for i in &p.expected {
        let got: Vec<u64> = p
            .per_receiver
            .iter()
            .filter_map(|rx| rx.get(i).copied())
            .collect();
        every.extend(&got);
        if got.len() < p.per_receiver.len() {
            lost += 1;
            continue;
        }
        last.push(*got.iter().max().expect("16 receivers"));
        first.push(*got.iter().min().expect("16 receivers"));
    }
    let missing_each = p.expected.len() * p.per_receiver.len() - every.len();
    (
        dist(last, lost),
        dist(first, lost),
        dist(every, missing_each),
    )
}

fn host_info() -> serde_json::Value {
    let read = |p: &str| {
        std::fs::read_to_string(p)
            .unwrap_or_default()
            .trim()
            .to_string()
    };
    let model = read("/proc/cpuinfo")
        .lines()
        .find(|l| l.starts_with("model name"))
        .and_then(|l| l.split(':').nth(1))
        .unwrap_or("?")
        .trim()
        .to_string();
    serde_json::json!({
        "cpus": std::thread::available_parallelism().map(|n| n.get()).unwrap_or(0),
        "cpu_model": model,
        "kernel": read("/proc/sys/kernel/osrelease"),
        "cpuidle_governor": read("/sys/devices/system/cpu/cpuidle/current_governor"),
        "loadavg_at_start": read("/proc/loadavg"),
    })
}

/// UTC date-time of a Unix time, ISO 8601 (civil-from-days, no dependency).
fn iso_utc(secs: u64) -> String {
    let days = (secs / 86_400) as i64;
    let rem = secs % 86_400;
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + (m <= 2) as i64;
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}Z",
        rem / 3600,
        rem / 60 % 60,
        rem % 60
    )
}

fn row(name: &str, d: &Dist) -> String {
    format!(
        "| {name} | {:.1} | {:.1} | {:.1} | {:.1} | {} | {} |",
        d.p50_us, d.p90_us, d.p99_us, d.max_us, d.samples, d.lost
    )
}

fn yes(b: bool) -> &'static str {
    if b { "met" } else { "MISSED" }
}

struct Settings {
    full: bool,
    rounds1: u32,
    rounds2: u32,
    warmup: u32,
    spacing_us: u64,
    fifo: i32,
    wire_fifo: i32,
}

fn settings() -> Settings {
    let full = std::env::args().any(|a| a == "--bench");
    let env = |k: &str| std::env::var(k).ok().and_then(|v| v.parse::<u64>().ok());
    let (r1, r2, w) = if full {
        (5000, 4000, 200)
    } else {
        (300, 200, 50)
    };
    let warmup = env("CKBENCH_WARMUP").unwrap_or(w) as u32;
    Settings {
        full,
        rounds1: env("CKBENCH_ROUNDS").map(|r| r as u32).unwrap_or(r1) + warmup,
        rounds2: env("CKBENCH_FANOUT_ROUNDS").map(|r| r as u32).unwrap_or(r2) + warmup,
        warmup,
        spacing_us: env("CKBENCH_SPACING_US").unwrap_or(1000),
        fifo: env("CKBENCH_FIFO").unwrap_or(0) as i32,
        wire_fifo: env("CKBENCH_WIRE_FIFO").unwrap_or(0) as i32,
    }
}

fn run_parent() -> anyhow::Result<()> {
    let s = settings();
    let host = host_info();
    let started = Instant::now();
    let mut h = Harness::new()?;
    h.fifo = s.fifo;
    h.wire_fifo = s.wire_fifo;
    eprintln!(
        "latency bench: prefix {}, {} + {} rounds (warm-up {}), spacing {} us{}",
        h.prefix,
        s.rounds1 - s.warmup,
        s.rounds2 - s.warmup,
        s.warmup,
        s.spacing_us,
        if s.full {
            ""
        } else {
            " (smoke run: pass --bench for the full one)"
        }
    );
    let run_dir = h.run_dir.clone();
    let sock = |name: &str| run_dir.join(format!("{name}.sock"));

    // Benchmark 1: one-way latency, six interleaved paths.
    let phase1 = Phase {
        name: "one-way",
        wires: vec![
            ("wire-can0".into(), Role::Wire { segment: 0 }),
            ("lean-wire-can2".into(), Role::LeanWire { segment: 2 }),
        ],
        rounds: s.rounds1,
        warmup: s.warmup,
        spacing_us: s.spacing_us,
        receiver_roles: vec![
            (
                "rx-wire".into(),
                Role::IceRx {
                    channel: transport::can_rx(0),
                    fanout: true,
                },
            ),
            (
                "rx-direct".into(),
                Role::IceRx {
                    channel: DIRECT.into(),
                    fanout: false,
                },
            ),
            (
                "rx-uds1".into(),
                Role::UdsRx {
                    path: sock("uds1"),
                    epoll: false,
                },
            ),
            (
                "rx-uds2".into(),
                Role::UdsRx {
                    path: sock("uds2"),
                    epoll: false,
                },
            ),
            (
                "rx-uds1e".into(),
                Role::UdsRx {
                    path: sock("uds1e"),
                    epoll: true,
                },
            ),
            (
                "rx-lean".into(),
                Role::IceRx {
                    channel: transport::can_rx(2),
                    fanout: true,
                },
            ),
        ],
        helpers: vec![(
            "relay".into(),
            Role::UdsRelay {
                from: sock("relay"),
                to: sock("uds2"),
            },
        )],
        paths: vec![
            PathDef {
                label: "wire",
                send: DriverPath::Wire(0),
                receivers: vec!["rx-wire".into()],
            },
            PathDef {
                label: "uds1",
                send: DriverPath::Uds(vec![sock("uds1")]),
                receivers: vec!["rx-uds1".into()],
            },
            PathDef {
                label: "direct",
                send: DriverPath::Direct,
                receivers: vec!["rx-direct".into()],
            },
            PathDef {
                label: "uds2",
                send: DriverPath::Uds(vec![sock("relay")]),
                receivers: vec!["rx-uds2".into()],
            },
            PathDef {
                label: "uds1e",
                send: DriverPath::Uds(vec![sock("uds1e")]),
                receivers: vec!["rx-uds1e".into()],
            },
            PathDef {
                label: "lean-wire",
                send: DriverPath::Wire(2),
                receivers: vec!["rx-lean".into()],
            },
        ],
    };
    let r1 = run_phase(&mut h, phase1)?;
    let by = |label: &str| {
        r1.paths
            .iter()
            .find(|p| p.label == label)
            .expect("path of phase 1")
    };
    let (wire, uds1, direct, uds2) = (
        single(by("wire")),
        single(by("uds1")),
        single(by("direct")),
        single(by("uds2")),
    );
    let uds1e = single(by("uds1e"));
    let lean = single(by("lean-wire"));
    let wire_dropped = by("wire").dropped;

    // Benchmark 2: fan-out to 16 receivers, interleaved with 16 direct datagrams.
    let fan_wire: Vec<String> = (0..FANOUT).map(|i| format!("fan-wire-{i:02}")).collect();
    let fan_uds: Vec<String> = (0..FANOUT).map(|i| format!("fan-uds-{i:02}")).collect();
    let fan_lean: Vec<String> = (0..FANOUT).map(|i| format!("fan-lean-{i:02}")).collect();
    let mut receiver_roles = Vec::new();
    for n in &fan_lean {
        receiver_roles.push((
            n.clone(),
            Role::IceRx {
                channel: transport::can_rx(3),
                fanout: true,
            },
        ));
    }
    for n in &fan_wire {
        receiver_roles.push((
            n.clone(),
            Role::IceRx {
                channel: transport::can_rx(1),
                fanout: true,
            },
        ));
    }
    for n in &fan_uds {
        receiver_roles.push((
            n.clone(),
            Role::UdsRx {
                path: sock(n),
                epoll: false,
            },
        ));
    }
    let phase2 = Phase {
        name: "fan-out",
        wires: vec![
            ("wire-can1".into(), Role::Wire { segment: 1 }),
            ("lean-wire-can3".into(), Role::LeanWire { segment: 3 }),
        ],
        rounds: s.rounds2,
        warmup: s.warmup,
        spacing_us: s.spacing_us,
        receiver_roles,
        helpers: vec![],
        paths: vec![
            PathDef {
                label: "fan-wire",
                send: DriverPath::Wire(1),
                receivers: fan_wire.clone(),
            },
            PathDef {
                label: "fan-lean",
                send: DriverPath::Wire(3),
                receivers: fan_lean.clone(),
            },
            PathDef {
                label: "fan-uds",
                send: DriverPath::Uds(fan_uds.iter().map(|n| sock(n)).collect()),
                receivers: fan_uds.clone(),
            },
        ],
    };
    let r2 = run_phase(&mut h, phase2)?;
    let (fan_last, fan_first, fan_each) = fan(&r2.paths[0]);
    let (lean_last, _, _) = fan(&r2.paths[1]);
    let (uds_last, _, _) = fan(&r2.paths[2]);
    let fan_dropped = r2.paths[0].dropped;
    let send_costs: serde_json::Map<String, serde_json::Value> = r1
        .paths
        .iter()
        .chain(&r2.paths)
        .map(|p| {
            (
                p.label.to_string(),
                serde_json::to_value(&p.send_cost).expect("plain numbers"),
            )
        })
        .collect();

    h.stop_children();
    let removed = h.clean_files();
    let elapsed = started.elapsed().as_secs_f64();

    let block = (by_label(&r1, "wire").expected.len() / 10).max(1);
    let blocks = block_ratios(by_label(&r1, "wire"), by_label(&r1, "uds1"), block);
    let bmin = blocks.iter().copied().fold(f64::NAN, f64::min);
    let bmax = blocks.iter().copied().fold(f64::NAN, f64::max);
    let ratio50 = wire.p50_us / uds1.p50_us;
    let ratio99 = wire.p99_us / uds1.p99_us;
    let ratio_two = wire.p50_us / uds2.p50_us;
    let ratio_met = ratio50 <= GOAL_RATIO_ONE_HOP;
    let fan_met = fan_last.p99_us <= GOAL_FANOUT_P99_US;

    let mut md = String::new();
    md.push_str("| path | p50 us | p90 us | p99 us | max us | samples | lost |\n|---|---|---|---|---|---|---|\n");
    for (name, d) in [
        ("1. module -> wire -> module (ours)", &wire),
        ("anchor: one Unix datagram hop", &uds1),
        ("two Unix datagram hops (relay process)", &uds2),
        ("one direct iceoryx2 hop (no wire)", &direct),
        ("one Unix datagram hop, receiver in epoll_wait", &uds1e),
        ("diagnostic: lean wire (no per-frame file work)", &lean),
        (
            "2. fan-out 1 -> 16 through the wire, last receiver",
            &fan_last,
        ),
        ("fan-out, first receiver", &fan_first),
        ("fan-out, every receiver", &fan_each),
        (
            "fan-out 1 -> 16 by direct datagrams, last receiver",
            &uds_last,
        ),
        (
            "diagnostic: fan-out through the lean wire, last receiver",
            &lean_last,
        ),
    ] {
        md.push_str(&row(name, d));
        md.push('\n');
    }
    md.push_str(&format!(
        "\n| goal | measured | goal | |\n|---|---|---|---|\n\
         | p50(ours) / p50(one socket hop) | {ratio50:.2}x | <= {GOAL_RATIO_ONE_HOP}x | {} |\n\
         | p50(ours) / p50(two socket hops) | {ratio_two:.2}x | <= {GOAL_RATIO_TWO_HOPS}x | {} |\n\
         | same, in 10 blocks of {block} samples | {bmin:.2}x .. {bmax:.2}x | | |\n\
         | p99(ours) / p99(one socket hop) | {ratio99:.2}x | (no goal) | |\n\
         | fan-out p99, last of 16 receivers | {:.1} us | <= {GOAL_FANOUT_P99_US} us | {} |\n",
        yes(ratio_met),
        yes(ratio_two <= GOAL_RATIO_TWO_HOPS),
        fan_last.p99_us,
        yes(fan_met),
    ));
    md.push_str(&format!(
        "\n`cargo bench -p shell --bench latency`, {} samples per path (fan-out {}), spaced {} us + jitter, \
         paths interleaved; {} CPUs, kernel {}, load at start {}; all CPUs busy {:.0}% (benchmark 1) and \
         {:.0}% (benchmark 2) while sending, counting every process on the machine.\n",
        s.rounds1 - s.warmup,
        s.rounds2 - s.warmup,
        s.spacing_us,
        host["cpus"],
        host["kernel"].as_str().unwrap_or("?"),
        host["loadavg_at_start"].as_str().unwrap_or("?"),
        r1.cpu_busy * 100.0,
        r2.cpu_busy * 100.0,
    ));
    // The bench's own processes use a few percent of one CPU; more than that is someone else's.
    let quiet = r1.cpu_busy.max(r2.cpu_busy) < QUIET_BUSY;
    if !quiet {
        md.push_str(
            "\n**Not a quiet machine**: other processes kept the CPUs busy during the run, so every \
             wake-up here also waited for a CPU; rerun on an idle machine before quoting these figures.\n",
        );
    }
    println!("\n{md}");
    println!("CPU time and run-queue wait per frame (us), from /proc/<pid>/schedstat:");
    for (g, c) in r1.sched.iter().chain(&r2.sched) {
        println!(
            "  {g:52} cpu {:6.1}  wait {:6.1}",
            c.cpu_us, c.runqueue_wait_us
        );
    }
    println!(
        "iceoryx2 receivers: latency until the WaitSet returned (before drain), p50 / p99 us:"
    );
    for p in r1.paths.iter().filter(|p| p.woken.samples > 0) {
        println!(
            "  {:10} {:6.1} / {:6.1}",
            p.label, p.woken.p50_us, p.woken.p99_us
        );
    }
    println!("driver send cost (stamp to return of publish+notify / send), p50 / p99 us:");
    for p in r1.paths.iter().chain(&r2.paths) {
        println!(
            "  {:8} {:6.1} / {:6.1}",
            p.label, p.send_cost.p50_us, p.send_cost.p99_us
        );
    }
    println!(
        "wire rx_dropped {wire_dropped}, fan-out rx_dropped {fan_dropped}; removed {removed} iceoryx2 files; {elapsed:.1} s"
    );

    if s.full {
        let unix = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0);
        let json = serde_json::json!({
            "command": "cargo bench -p shell --bench latency",
            "date_utc": iso_utc(unix),
            "host": host,
            "method": {
                "samples_per_path": s.rounds1 - s.warmup,
                "fanout_samples": s.rounds2 - s.warmup,
                "warmup_rounds": s.warmup,
                "spacing_us": s.spacing_us,
                "spacing_jitter_us": 250,
                "clock": "CLOCK_MONOTONIC, stamped by the sender before publish and by the receiver on the decoded envelope",
                "interleaved": true,
                "wire_timing": "ideal",
            },
            "cpu_busy_fraction": { "benchmark1": r1.cpu_busy, "benchmark2": r2.cpu_busy },
            "driver_send_cost": send_costs,
            "until_waitset_returned": r1
                .paths
                .iter()
                .filter(|p| p.woken.samples > 0)
                .map(|p| (p.label.to_string(), serde_json::to_value(&p.woken).expect("numbers")))
                .collect::<serde_json::Map<_, _>>(),
            "sched_per_frame": {
                "benchmark1": r1.sched.iter().map(|(g, c)| (g.clone(), serde_json::to_value(c).expect("numbers"))).collect::<serde_json::Map<_, _>>(),
                "benchmark2": r2.sched.iter().map(|(g, c)| (g.clone(), serde_json::to_value(c).expect("numbers"))).collect::<serde_json::Map<_, _>>(),
            },
            "fifo_priority": s.fifo,
            "wire_fifo_priority": s.wire_fifo,
            "one_way": {
                "wire": wire,
                "anchor_uds_one_hop": uds1,
                "uds_two_hops": uds2,
                "iceoryx2_direct_one_hop": direct,
                "uds_one_hop_epoll_receiver": uds1e,
                "lean_wire_diagnostic": lean,
                "wire_rx_dropped": wire_dropped,
            },
            "fanout": {
                "receivers": FANOUT,
                "last_receiver": fan_last,
                "first_receiver": fan_first,
                "every_receiver": fan_each,
                "uds_direct_last_receiver": uds_last,
                "lean_wire_last_receiver_diagnostic": lean_last,
                "rx_dropped": fan_dropped,
            },
            "ratios": {
                "p50_wire_over_one_socket_hop": ratio50,
                "p99_wire_over_one_socket_hop": ratio99,
                "p50_wire_over_two_socket_hops": ratio_two,
                "p50_wire_over_one_socket_hop_per_block": { "block_samples": block, "ratios": blocks },
            },
            "goals": {
                "p50_ratio_one_hop": { "goal": GOAL_RATIO_ONE_HOP, "measured": ratio50, "met": ratio_met },
                "p50_ratio_two_hops": { "goal": GOAL_RATIO_TWO_HOPS, "measured": ratio_two, "met": ratio_two <= GOAL_RATIO_TWO_HOPS },
                "fanout_p99_last_us": { "goal": GOAL_FANOUT_P99_US, "measured": fan_last.p99_us, "met": fan_met },
            },
            "quiet_machine": quiet,
            "elapsed_s": elapsed,
        });
        let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("benches")
            .join("results");
        std::fs::create_dir_all(&dir)?;
        // Experiment runs never overwrite the figures of the plain command.
        let stem = match (s.fifo, s.wire_fifo) {
            (0, 0) => "latency",
            (_, 0) => "latency-fifo",
            _ => "latency-wire-fifo",
        };
        std::fs::write(
            dir.join(format!("{stem}.json")),
            serde_json::to_string_pretty(&json)? + "\n",
        )?;
        std::fs::write(dir.join(format!("{stem}.md")), md)?;
        println!(
            "wrote {}",
            dir.join(format!("{stem}.{{json,md}}")).display()
        );
    }
    Ok(())
}

fn main() {
    if let Ok(spec) = std::env::var(SPEC_ENV) {
        shell::die_with_parent();
        let code = match serde_json::from_str::<ChildSpec>(&spec)
            .map_err(anyhow::Error::from)
            .and_then(|spec| {
                set_fifo(spec.fifo)?;
                if std::env::var_os("CKBENCH_LOG").is_some() {
                    // Debug knob: the children's tracing (wire, transport retries) on stderr.
                    let _ = tracing_subscriber::fmt()
                        .with_writer(std::io::stderr)
                        .with_env_filter("debug")
                        .try_init();
                }
                run_child(spec)
            }) {
            Ok(()) => 0,
            Err(e) => {
                eprintln!("ckbench child: {e:#}");
                1
            }
        };
        std::process::exit(code);
    }
    if let Err(e) = run_parent() {
        eprintln!("latency bench failed: {e:#}");
        std::process::exit(1);
    }
}
