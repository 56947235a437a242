//! Runs across hosts (issue 16), emulated on this machine: `--hosts N` gives each host its own
//! iceoryx2 prefix (nothing shared through memory between them) and a bridge that carries the
//! run's channels over Zenoh on 127.0.0.1. Real processes, real Zenoh sessions, real SIGKILL.
//!
//! Built only with `--features hosts` (`cargo test -p tests --features hosts --test hosts`).
#![cfg(feature = "hosts")]

use std::time::Duration;

use tests::*;

const EXE: &str = env!("CARGO_BIN_EXE_ckbot-e2e");

/// No file of any host's prefix is left in shared memory, and the summary found none either.
fn nothing_left_of_any_host(s: &serde_json::Value) -> bool {
    no_leftover_shm(s)
        && s["leftover_shm_files"]
            .as_array()
            .is_some_and(|f| f.is_empty())
}

/// quadruped16 split 8 + 8 over two hosts, the wire on `wire_host`: the modules agree on
/// membership across the bridge, the broadcast walk is decided by all 16 and they walk; the
/// summary lists each host's processes and its bridge's counters; nothing is left behind.
fn quadruped_across_two_hosts(test: &str, wire_host: u8) {
    let dir = run_dir(test);
    let flags = format!("--hosts 2 --wire-host {wire_host} --speed 2 --duration 600");
    let swarm = Swarm::launch(EXE, &dir, "quadruped16", &flags);
    swarm.expect_membership(
        &QUADRUPED_IDS,
        Duration::from_secs(90),
        "membership across hosts",
    );
    // The modules of both hosts are where the plan put them.
    assert_eq!(swarm.ps_row("module-0x12")["host"], 0);
    assert_eq!(swarm.ps_row("module-0x6c")["host"], 1);
    assert_eq!(swarm.ps_row("bridge-1")["host"], 1);
    if wire_host == 1 {
        assert_eq!(swarm.ps_row("wire-can0")["host"], 1);
    }
    // quadruped16's own timeline broadcasts walk at 3 s sim.
    assert!(
        swarm.wait_decided(&QUADRUPED_IDS, "walk", Duration::from_secs(90)),
        "all 16 decided walk"
    );
    assert!(
        wait_modules(&dir, &QUADRUPED_IDS, Duration::from_secs(60), |s| {
            s["steps"].as_u64().is_some_and(|n| n >= 3)
        }),
        "every module steps"
    );
    let s = swarm.stop_and_summary();
    // The broadcast walk, decided by all 16, with the spread of their first steps reported
    // (how far the hosts' sim clocks and the bridge's delay set them apart).
    let walk = s["decisions"]
        .as_array()
        .and_then(|d| d.iter().find(|d| d["command"] == "walk"))
        .expect("the walk decision in the summary");
    assert_eq!(walk["agreeing_modules"], 16, "{walk}");
    assert!(
        walk["step_skew_ms"].as_f64().is_some(),
        "step skew reported: {walk}"
    );
    let hosts = s["hosts"].as_array().expect("hosts in the summary");
    assert_eq!(hosts.len(), 2, "{hosts:?}");
    let on = |h: usize| hosts[h]["processes"].as_array().unwrap().clone();
    let modules_on = |h: usize| {
        on(h)
            .iter()
            .filter(|p| p.as_str().unwrap().starts_with("module-"))
            .count()
    };
    assert_eq!((modules_on(0), modules_on(1)), (8, 8));
    assert!(on(wire_host as usize).iter().any(|p| p == "wire-can0"));
    assert!(hosts[1]["prefix"].as_str().unwrap().ends_with("h1_"));
    // The bridges' counters as they wrote them last, at their stop.
    for (h, host) in hosts.iter().enumerate() {
        let b = &host["bridge"];
        assert!(
            b["frames_out"].as_u64().unwrap() > 0,
            "bridge-{h} sent: {b}"
        );
        assert!(b["frames_in"].as_u64().unwrap() > 0, "bridge-{h} took: {b}");
        assert_eq!(
            b["peers"], 1,
            "bridge-{h} had a session with the other: {b}"
        );
        assert_eq!(b["send_errors"], 0, "{b}");
    }
    assert!(nothing_left_of_any_host(&s), "no leftover shm of any host");
}

#[test]
fn quadruped16_on_two_hosts_agrees_and_walks_with_the_wire_on_host_0() {
    quadruped_across_two_hosts("hosts-wire0", 0);
}

#[test]
fn quadruped16_on_two_hosts_agrees_and_walks_with_the_wire_on_host_1() {
    quadruped_across_two_hosts("hosts-wire1", 1);
}

/// quadruped16 on two hosts, idle (no timeline), once every module sees all 16.
fn quadruped_formed_on_two_hosts(dir: &RunDir) -> Swarm<'_> {
    Swarm::formed(
        EXE,
        dir,
        "quadruped16",
        "--hosts 2 --speed 2 --duration 600 --no-timeline",
        &QUADRUPED_IDS,
    )
}

#[test]
fn a_sigkilled_bridge_is_restarted_and_the_hosts_agree_again() {
    let dir = run_dir("hosts-bridge-kill");
    let swarm = quadruped_formed_on_two_hosts(&dir);
    let row = swarm.ps_row("bridge-1");
    let pid = row["pid"].as_u64().unwrap() as u32;
    launch::signal::send(pid, launch::signal::Signal::Kill).expect("SIGKILL to the bridge");
    assert!(
        wait_for(Duration::from_secs(60), || {
            let r = swarm.ps_row("bridge-1");
            r["restarts"] == 1 && r["state"] == "running" && r["pid"].as_u64() != Some(pid as u64)
        }),
        "the supervisor restarted the bridge: {}",
        swarm.ps_row("bridge-1")
    );
    swarm.expect_membership(
        &QUADRUPED_IDS,
        Duration::from_secs(90),
        "one swarm again after the bridge's restart",
    );
    let s = swarm.stop_and_summary();
    assert!(nothing_left_of_any_host(&s), "no leftover shm");
}

#[test]
fn hosts_are_refused_with_their_reason() {
    let dir = run_dir("hosts-refused");
    for (flags, why) in [
        ("--hosts 9", "1 to 8 hosts"),
        ("--hosts 2 --wire-host 2", "--wire-host 2"),
        ("--hosts 0", "1 to 8 hosts"),
        ("--agents-at 127.0.0.1:9", "give --hosts N"),
    ] {
        let mut args = vec!["launch", "caterpillar7", "--run-dir"];
        let d = dir.scratch("never");
        args.push(d.to_str().unwrap());
        args.extend(flags.split(' '));
        let (code, _out, err) = ckbot(EXE, &args);
        assert_eq!(code, Some(2), "{flags}: {err}");
        assert!(err.contains(why), "{flags}: {err}");
    }
}

/// The steps of every module of `ids` now.
fn steps_of(dir: &std::path::Path, ids: &[u8]) -> Vec<u64> {
    ids.iter()
        .map(|id| module_stats(dir, *id)["steps"].as_u64().unwrap_or(0))
        .collect()
}

/// Waits until every module of `ids` has stepped at least `more` times past `before`.
fn all_step_on(dir: &std::path::Path, ids: &[u8], before: &[u64], more: u64) -> bool {
    wait_for(Duration::from_secs(60), || {
        steps_of(dir, ids)
            .iter()
            .zip(before)
            .all(|(now, then)| *now >= then + more)
    })
}

#[test]
fn a_partitioned_host_holds_still_while_the_majority_walks_and_all_walk_again_after_heal() {
    let dir = run_dir("hosts-partition");
    // quadruped16 on 3 hosts: 6 + 5 + 5 modules, the wire on host 0; host 2 is the minority.
    let swarm = Swarm::formed(
        EXE,
        &dir,
        "quadruped16",
        "--hosts 3 --speed 2 --duration 600 --no-timeline",
        &QUADRUPED_IDS,
    );
    // Broadcast once the swarm has formed across the hosts (a broadcast the bridges had not
    // yet linked would reach only some of the modules).
    let (code, out, err) = swarm.ckbot(&["broadcast", "walk"]);
    assert_eq!(code, Some(0), "broadcast: {out} {err}");
    assert!(swarm.wait_decided(&QUADRUPED_IDS, "walk", Duration::from_secs(60)));
    let (majority, minority) = QUADRUPED_IDS.split_at(11);
    assert_eq!(swarm.ps_row("module-0x56")["host"], 2);
    assert_eq!(swarm.ps_row("module-0x52")["host"], 1);
    swarm.chaos_ok(&["partition", "2"]);
    // The minority hears only itself (each module alone: the wire is on host 0).
    assert!(
        wait_modules(&dir, minority, Duration::from_secs(30), |s| s["live_nodes"]
            .as_array()
            .is_some_and(|l| l.len() == 1)),
        "host 2's modules are cut off"
    );
    swarm.expect_membership(
        majority,
        Duration::from_secs(30),
        "the majority hears itself",
    );
    // 5 s sim of partition: the majority steps on, the minority holds still.
    let held = steps_of(&dir, minority);
    let walking = steps_of(&dir, majority);
    assert!(
        all_step_on(&dir, majority, &walking, 5),
        "the majority walks on"
    );
    let clock = launch::rundir::RunDir::open(dir.path())
        .unwrap()
        .clock()
        .unwrap();
    let t0 = clock.now().as_secs_f64();
    assert!(wait_for(Duration::from_secs(30), || clock
        .now()
        .as_secs_f64()
        >= t0 + 5.0));
    assert_eq!(
        steps_of(&dir, minority),
        held,
        "the partitioned minority held still"
    );
    let b = stats(&dir, ProcessName::Bridge(2)).expect("bridge-2 stats");
    assert_eq!(b["partitioned"], true, "{b}");
    swarm.chaos_ok(&["heal"]);
    swarm.expect_membership(
        &QUADRUPED_IDS,
        Duration::from_secs(60),
        "one swarm again after heal",
    );
    let before = steps_of(&dir, &QUADRUPED_IDS);
    assert!(
        all_step_on(&dir, &QUADRUPED_IDS, &before, 3),
        "all 16 walk again: {:?} -> {:?}",
        before,
        steps_of(&dir, &QUADRUPED_IDS)
    );
    let s = swarm.stop_and_summary();
    let bridge2 = &s["hosts"][2]["bridge"];
    assert_eq!(bridge2["partitions"], 1, "{bridge2}");
    assert_eq!(bridge2["partitioned"], false, "{bridge2}");
    assert!(
        bridge2["partitioned_out"].as_u64().unwrap() + bridge2["partitioned_in"].as_u64().unwrap()
            > 0,
        "{bridge2}"
    );
    let actions = fault_actions(&s);
    assert!(
        actions.iter().any(|a| a.contains("partition:2")),
        "{actions:?}"
    );
    assert!(nothing_left_of_any_host(&s), "no leftover shm");
}

#[test]
fn a_sigkilled_host_agent_takes_its_hosts_processes_and_leaves_nothing_in_shared_memory() {
    let dir = run_dir("hosts-agent-kill");
    let swarm = quadruped_formed_on_two_hosts(&dir);
    let run = launch::rundir::RunDir::open(dir.path()).unwrap();
    let file = run.processes().unwrap();
    let agent = file
        .agents
        .iter()
        .find(|a| a.host == 1)
        .expect("host 1's agent")
        .pid;
    let host1: Vec<(ProcessName, u32)> = file
        .processes
        .iter()
        .filter(|p| p.host == 1)
        .map(|p| (p.name, p.pid.expect("running")))
        .collect();
    assert_eq!(host1.len(), 9, "8 modules and the bridge: {host1:?}");
    let prefix1 = format!("{}h1_", file.prefix);
    assert!(
        !shm_files(&prefix1).is_empty(),
        "host 1 has its files while it runs"
    );
    launch::signal::send(agent, launch::signal::Signal::Kill).expect("SIGKILL to the agent");
    assert!(
        wait_for(Duration::from_secs(30), || host1
            .iter()
            .all(|(_, pid)| !launch::rundir::pid_alive(*pid))),
        "host 1's processes died with their agent"
    );
    assert!(
        wait_for(Duration::from_secs(30), || shm_files(&prefix1).is_empty()),
        "nothing left of host 1's prefix: {:?}",
        shm_files(&prefix1)
    );
    // Host 0 goes on: its 8 modules agree among themselves (the wire is there).
    swarm.expect_membership(
        &QUADRUPED_IDS[..8],
        Duration::from_secs(60),
        "host 0 goes on alone",
    );
    assert!(
        wait_for(
            Duration::from_secs(30),
            || swarm.ps_row("module-0x6c")["state"] == "exited"
        ),
        "{}",
        swarm.ps_row("module-0x6c")
    );
    let s = swarm.stop_and_summary();
    assert!(nothing_left_of_any_host(&s), "no leftover shm");
}

/// A `ckbot host --connect` this test started in a folder of its own (another machine's
/// stand-in): killed at the end of the test if it is still there.
struct ConnectedAgent(Option<std::process::Child>);

impl ConnectedAgent {
    /// Started in `cwd`, its stderr appended to `stderr` (beside the launcher's own agents'
    /// in the run folder, where a failed test's post-mortem finds it).
    fn start(cwd: &std::path::Path, addr: &str, host: u8, stderr: &std::path::Path) -> Self {
        let err = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(stderr)
            .expect("the agent's stderr file");
        let child = std::process::Command::new(EXE)
            .args(["host", "--connect", addr, "--host", &host.to_string()])
            .current_dir(cwd)
            .env_remove("CKBOT_PREFIX")
            .stdin(std::process::Stdio::null())
            .stdout(std::process::Stdio::piped())
            .stderr(err)
            .spawn()
            .expect("start ckbot host --connect");
        ConnectedAgent(Some(child))
    }

    /// Its exit code once it ends.
    fn finish(mut self, timeout: Duration) -> Option<i32> {
        finish(self.0.take().unwrap(), timeout).0
    }
}

impl Drop for ConnectedAgent {
    fn drop(&mut self) {
        if let Some(mut c) = self.0.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// A free port on 127.0.0.1 (asked of the kernel, then released for the launcher to take).
fn free_port() -> u16 {
    std::net::TcpListener::bind(("127.0.0.1", 0))
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// The real multi-machine form on loopback: the launcher waits at `--agents-at`, host 1's
/// agent connects from a folder of its own (another build or host number is refused first),
/// its processes write there and the agent mirrors it into the run folder; the walk crosses.
#[test]
fn a_host_agent_that_connects_from_its_own_folder_serves_its_host_and_mirrors_its_files() {
    let dir = run_dir("hosts-connect");
    let elsewhere = dir.scratch("machine-1");
    std::fs::create_dir_all(&elsewhere).unwrap();
    let addr = format!("127.0.0.1:{}", free_port());
    let flags = format!(
        "--hosts 2 --agents-at {addr} --agents-wait 120 --speed 2 --duration 600 --no-timeline"
    );
    let swarm = Swarm::launch(EXE, &dir, "quadruped16", &flags);
    let logs = dir.join("logs");
    assert!(
        wait_for(Duration::from_secs(30), || logs.is_dir()),
        "the launcher made its run folder"
    );
    // A host number the run does not have is refused, with why, and the launcher waits on.
    let refused = dir.scratch("host-5.stderr");
    let code =
        ConnectedAgent::start(&elsewhere, &addr, 5, &refused).finish(Duration::from_secs(60));
    let err = std::fs::read_to_string(&refused).unwrap_or_default();
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("hosts 1 to 1"), "{err}");
    let agent = ConnectedAgent::start(&elsewhere, &addr, 1, &logs.join("host-1.stderr"));
    swarm.expect_membership(
        &QUADRUPED_IDS,
        Duration::from_secs(120),
        "membership across a connected host",
    );
    let file = processes(&dir).expect("processes.json");
    let row = file
        .agents
        .iter()
        .find(|a| a.host == 1)
        .expect("host 1's agent");
    assert!(
        row.peer
            .as_deref()
            .is_some_and(|p| p.starts_with("127.0.0.1:")),
        "{row:?}"
    );
    let remote: Vec<&ProcessRow> = file.processes.iter().filter(|p| p.host == 1).collect();
    assert_eq!(remote.len(), 9, "8 modules and the bridge");
    assert!(remote.iter().all(|p| p.remote), "{remote:?}");
    // Host 1's processes write in its own folder, and the launcher's has the same files.
    let part = elsewhere.join("runs").join(format!(
        "{}-host1",
        dir.file_name().unwrap().to_string_lossy()
    ));
    assert!(
        part.join("clock.json").is_file(),
        "the clock reached host 1: {part:?}"
    );
    for p in &remote {
        let stats = format!("stats/{}.json", p.name);
        assert!(part.join(&stats).is_file(), "{stats} on host 1");
        assert!(dir.join(&stats).is_file(), "{stats} mirrored");
    }
    // Host 1's stats reach the launcher's folder as they are rewritten, not only at the end.
    let mirrored = |name| {
        stats(&dir, name)
            .and_then(|s| s["sim_s"].as_f64())
            .unwrap_or(0.0)
    };
    let module = ProcessName::Module(bus::ModuleAddr::new(0, 0x6c));
    let (was, bridge_was) = (mirrored(module), mirrored(ProcessName::Bridge(1)));
    assert!(
        wait_for(Duration::from_secs(30), || mirrored(module) >= was + 3.0
            && mirrored(ProcessName::Bridge(1)) >= bridge_was + 3.0),
        "host 1's stats are mirrored live: {was} -> {}",
        mirrored(module)
    );
    let (code, out, err) = swarm.ckbot(&["broadcast", "walk"]);
    assert_eq!(code, Some(0), "broadcast: {out} {err}");
    assert!(
        swarm.wait_decided(&QUADRUPED_IDS, "walk", Duration::from_secs(90)),
        "all 16 decided walk"
    );
    let s = swarm.stop_and_summary();
    let walk = summary_decision(&s, "walk");
    assert_eq!(walk["agreeing_modules"], 16, "{walk}");
    // Host 1's modules' last stats and their logs came back before the agent left.
    let m = summary_module(&s, 0x6c);
    assert!(m["steps"].as_u64().is_some_and(|n| n > 0), "{m}");
    let log = std::fs::read_to_string(dir.join("logs/module-0x6c.jsonl")).expect("mirrored log");
    assert!(log.contains("clock received"), "the log of host 1's module");
    assert_eq!(
        agent.finish(Duration::from_secs(30)),
        Some(0),
        "the agent ends with the run"
    );
    assert!(nothing_left_of_any_host(&s), "no leftover shm");
}
