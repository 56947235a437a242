//! Helpers for end-to-end tests that start real swarms: run folders, waiting for conditions
//! with a deadline (never fixed sleeps), reading a run's files, and cleaning `/dev/shm`.
//! Robot runs (issue 7): the shared `.ckbot` files, the controller's recognition entries, the
//! modules' downloaded gait columns and the world's truth, read from the stats files.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// A fresh run folder for one test.
pub fn run_dir(test: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("ckbot-e2e-{test}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp run dir");
    dir
}

/// Waits until `cond` holds or `timeout` passes; returns whether it held.
pub fn wait_for(timeout: Duration, mut cond: impl FnMut() -> bool) -> bool {
    let deadline = Instant::now() + timeout;
    loop {
        if cond() {
            return true;
        }
        if Instant::now() >= deadline {
            return false;
        }
        std::thread::sleep(Duration::from_millis(25));
    }
}

/// Starts `ckbot launch` in the background with the given extra arguments.
pub fn spawn_launch(exe: &str, scenario: &str, dir: &Path, extra: &[&str]) -> Child {
    Command::new(exe)
        .arg("launch")
        .arg(scenario)
        .arg("--run-dir")
        .arg(dir)
        .arg("--json")
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start ckbot launch")
}

/// `processes.json` of a run, once it exists.
pub fn processes(dir: &Path) -> Option<serde_json::Value> {
    let text = std::fs::read_to_string(dir.join("processes.json")).ok()?;
    serde_json::from_str(&text).ok()
}

/// Pids of the run's children as the launcher last wrote them.
pub fn child_pids(dir: &Path) -> Vec<u32> {
    processes(dir)
        .and_then(|v| v["processes"].as_array().cloned())
        .unwrap_or_default()
        .iter()
        .filter_map(|p| p["pid"].as_u64().map(|p| p as u32))
        .collect()
}

/// Whether a pid is a live (non-zombie) process.
pub fn alive(pid: u32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Ok(stat) => {
            let state = stat
                .rsplit(')')
                .next()
                .and_then(|s| s.split_whitespace().next());
            !matches!(state, Some("Z") | Some("X"))
        }
        Err(_) => false,
    }
}

/// Stats file of one process of a run.
pub fn stats(dir: &Path, name: &str) -> Option<serde_json::Value> {
    let text = std::fs::read_to_string(dir.join("stats").join(format!("{name}.json"))).ok()?;
    serde_json::from_str(&text).ok()
}

/// Waits until every module named in processes.json reports `expected` as its live list.
pub fn wait_membership(dir: &Path, expected: &[u8], timeout: Duration) -> bool {
    wait_for(timeout, || {
        expected.iter().all(|id| {
            stats(dir, &format!("module-{id:#04x}"))
                .and_then(|s| s["live_nodes"].as_array().cloned())
                .map(|l| {
                    l.iter()
                        .filter_map(|v| v.as_u64())
                        .map(|v| v as u8)
                        .collect::<Vec<_>>()
                        == expected
                })
                .unwrap_or(false)
        })
    })
}

/// Files of an iceoryx2 prefix in `/dev/shm` and under `/tmp/iceoryx2`.
pub fn shm_files(prefix: &str) -> Vec<PathBuf> {
    launch::shm::files_of(prefix)
}

/// Removes what a test's run left (used after tests that SIGKILL the launcher).
pub fn clean_shm(prefix: &str) {
    launch::shm::remove(prefix);
}

/// Waits for a child and returns (exit code, stdout, stderr).
pub fn finish(child: Child, timeout: Duration) -> (Option<i32>, String, String) {
    let pid = child.id();
    let waiter = std::thread::spawn(move || child.wait_with_output());
    let done = wait_for(timeout, || waiter.is_finished());
    if !done {
        // SAFETY: killing the launcher we started.
        unsafe { libc::kill(pid as i32, libc::SIGKILL) };
    }
    let out = waiter.join().expect("join").expect("wait");
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Quadruped16 node ids in order.
pub const QUADRUPED_IDS: [u8; 16] = [
    0x12, 0x15, 0x23, 0x2A, 0x31, 0x34, 0x38, 0x41, 0x45, 0x47, 0x52, 0x56, 0x5B, 0x63, 0x66, 0x6C,
];
/// Caterpillar7 node ids in order.
pub const CATERPILLAR_IDS: [u8; 7] = [0x12, 0x17, 0x1C, 0x21, 0x2B, 0x30, 0x3E];

/// Waits for a launcher started with `--json` to end, checks it exited 0, returns its summary.
pub fn summary_when_done(child: Child, timeout: Duration) -> serde_json::Value {
    let (code, stdout, stderr) = finish(child, timeout);
    assert_eq!(code, Some(0), "launcher failed; stderr: {stderr}");
    serde_json::from_str(stdout.trim())
        .unwrap_or_else(|e| panic!("stdout is not one JSON object ({e}): {stdout}"))
}

/// Stops a running launcher with SIGINT (as Ctrl-C would) and returns its summary.
pub fn stop_launcher(child: Child) -> serde_json::Value {
    // SAFETY: signalling the launcher this test started.
    unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
    summary_when_done(child, Duration::from_secs(30))
}

/// The iceoryx2 prefix of a run, from its processes.json.
pub fn run_prefix(dir: &Path) -> String {
    processes(dir).expect("processes.json")["prefix"]
        .as_str()
        .expect("prefix")
        .to_string()
}

/// The shared `.ckbot` configurations (`../shared/ckbot-configs` from the repo root).
pub fn shared_configs() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/ckbot-configs")
}

/// The recognition entries (one per discovery) the submodule controller of a run reports.
pub fn recognition_entries(dir: &Path) -> Vec<serde_json::Value> {
    stats(dir, "submodule-0")
        .and_then(|s| s["extra"]["recognition"].as_array().cloned())
        .unwrap_or_default()
}

/// The world's truth (`extra.shape`: name, epoch, node_ids, plugged, matrix_by_node_id, links).
pub fn world_shape(dir: &Path) -> Option<serde_json::Value> {
    stats(dir, "world").map(|s| s["extra"]["shape"].clone())
}

/// Each module's downloaded gait (`extra.gait` of its stats; null before a download).
pub fn module_gait(dir: &Path, node: u8) -> serde_json::Value {
    stats(dir, &format!("module-{node:#04x}"))
        .map(|s| s["extra"]["gait"].clone())
        .unwrap_or(serde_json::Value::Null)
}

/// A JSON array of small numbers as bytes (node ids, matrix rows).
pub fn bytes_of(v: &serde_json::Value) -> Vec<u8> {
    v.as_array()
        .map(|a| {
            a.iter()
                .filter_map(|x| x.as_u64())
                .map(|x| x as u8)
                .collect()
        })
        .unwrap_or_default()
}

/// A JSON matrix as rows of bytes.
pub fn rows_of(v: &serde_json::Value) -> Vec<Vec<u8>> {
    v.as_array()
        .map(|a| a.iter().map(bytes_of).collect())
        .unwrap_or_default()
}
