//! End-to-end: a full disk costs recording, never the swarm (issue 12, item 7).
//!
//! The run folder lies on a small tmpfs of its own, mounted in a mount namespace of the test's
//! thread (so nothing of it is seen outside, and it goes away with the test however the test
//! ends). Once the swarm has agreed, the test fills that disk to the last byte; the wire is
//! restarted and the walk broadcast while it is full; then the test frees the space again. Before
//! the fix the wire died on its first failed write, again at every restart, and the run failed
//! on restart intensity with a torn last candump line.
//!
//! Mounting needs CAP_SYS_ADMIN; where the test cannot mount it says so and passes.

use std::ffi::CString;
use std::io::Write;
use std::os::unix::ffi::OsStrExt;
use std::path::{Path, PathBuf};
use std::time::Duration;

use launch::signal::Signal;
use tests::*;

const EXE: &str = env!("CARGO_BIN_EXE_ckbot-e2e");

/// A tmpfs of `size` mounted on a fresh temp folder, in a mount namespace of this thread only.
struct SmallDisk {
    dir: tempfile::TempDir,
}

impl SmallDisk {
    fn mount(size: &str) -> Result<SmallDisk, String> {
        let dir = tempfile::Builder::new()
            .prefix("ckbot-e2e-full-disk-")
            .tempdir()
            .map_err(|e| format!("temp folder: {e}"))?;
        let err = |what: &str| format!("{what}: {}", std::io::Error::last_os_error());
        // SAFETY: unshare of the mount namespace affects this thread (and the processes it
        // starts) only; the other tests' threads keep the machine's namespace.
        if unsafe { libc::unshare(libc::CLONE_NEWNS) } != 0 {
            return Err(err("unshare(CLONE_NEWNS)"));
        }
        let root = CString::new("/").unwrap();
        // SAFETY: plain mount(2) calls with NUL-terminated strings that outlive them. The first
        // keeps our mounts from propagating back into the machine's namespace.
        if unsafe {
            libc::mount(
                std::ptr::null(),
                root.as_ptr(),
                std::ptr::null(),
                libc::MS_REC | libc::MS_PRIVATE,
                std::ptr::null(),
            )
        } != 0
        {
            return Err(err("making / private in the new namespace"));
        }
        let target = CString::new(dir.path().as_os_str().as_bytes()).unwrap();
        let fstype = CString::new("tmpfs").unwrap();
        let opts = CString::new(format!("size={size}")).unwrap();
        // SAFETY: as above.
        if unsafe {
            libc::mount(
                fstype.as_ptr(),
                target.as_ptr(),
                fstype.as_ptr(),
                0,
                opts.as_ptr().cast(),
            )
        } != 0
        {
            return Err(err("mount -t tmpfs"));
        }
        Ok(SmallDisk { dir })
    }

    fn path(&self) -> &Path {
        self.dir.path()
    }

    /// Writes `filler` until the disk takes no more byte.
    fn fill(&self) -> PathBuf {
        let path = self.path().join("filler");
        let mut f = std::fs::File::create(&path).expect("create filler");
        let chunk = vec![0xa5u8; 64 << 10];
        loop {
            match f.write(&chunk) {
                Ok(0) => break,
                Ok(_) => {}
                Err(e) if e.raw_os_error() == Some(libc::ENOSPC) => break,
                Err(e) => panic!("filling the disk: {e}"),
            }
        }
        // The last partial chunk in single bytes: not one byte left.
        while f.write(&[0xa5]).is_ok_and(|n| n == 1) {}
        path
    }
}

impl Drop for SmallDisk {
    fn drop(&mut self) {
        let target = CString::new(self.path().as_os_str().as_bytes()).unwrap();
        // SAFETY: unmounts our own tmpfs (lazily, should a file still be open) before the temp
        // folder under it is removed.
        unsafe { libc::umount2(target.as_ptr(), libc::MNT_DETACH) };
    }
}

fn wait_sim(run: &Path, t: f64) {
    assert!(
        wait_for(Duration::from_secs(60), || sim_now(run) >= t),
        "sim time never reached {t}"
    );
}

#[test]
fn a_full_disk_costs_the_recording_but_the_swarm_agrees_walks_and_the_summary_names_the_path() {
    let disk = match SmallDisk::mount("16m") {
        Ok(d) => d,
        Err(why) => {
            eprintln!(
                "skipped: cannot mount a small disk here ({why}; uid {})",
                unsafe { libc::getuid() }
            );
            return;
        }
    };
    let run = disk.path().join("run");
    let swarm = Swarm::formed(
        EXE,
        &run,
        "quadruped16",
        "--speed 2 --duration 600 --no-timeline --at 9:restart:wire:0 --at 11:broadcast:walk",
        &QUADRUPED_IDS,
    );
    let filler = disk.fill();
    let full_at = sim_now(&run);
    assert!(
        full_at < 8.0,
        "the disk must be full before the wire restarts at 9 s sim (full at {full_at:.2})"
    );
    let bus_log = run.join("bus").join("can0.log");
    // The restart and the whole walk decision happen while not one byte can be written.
    wait_sim(&run, 16.0);
    let free_at = sim_now(&run);
    std::fs::remove_file(&filler).expect("free the disk");
    // The wire records again by itself and says so in its stats.
    let resumed = wait_for(Duration::from_secs(20), || {
        stats(&run, ProcessName::Wire(0)).is_some_and(|s| {
            s["unwritten"].as_array().is_some_and(|u| {
                u.iter()
                    .any(|u| u["unit"] == "frames" && u["writing"] == true)
            })
        })
    });
    assert!(resumed, "the bus recording resumed once there was room");
    wait_sim(&run, free_at + 4.0);
    swarm.signal(Signal::Interrupt);
    let (code, stdout, stderr) = swarm.finish(Duration::from_secs(60));
    assert_eq!(
        code,
        Some(0),
        "a full disk is no failed run; stderr: {stderr}"
    );
    let s: serde_json::Value = serde_json::from_str(stdout.trim())
        .unwrap_or_else(|e| panic!("stdout is not one JSON object ({e}): {stdout}"));

    // The swarm did not notice: all alive, agreed, and all 16 walked, decided while full.
    assert!(s["membership_agreed_sim_s"].is_f64());
    for m in s["modules"].as_array().unwrap() {
        assert_eq!(m["alive_at_end"], true, "{m}");
    }
    let walk = summary_decision(&s, "walk");
    assert_eq!(walk["agreeing_modules"], 16, "{walk}");
    for (module, t) in walk["decided_sim_s"].as_object().unwrap() {
        let t = t.as_f64().unwrap();
        assert!(
            (full_at..free_at).contains(&t),
            "{module} decided at {t:.2}, not while the disk was full ({full_at:.2}..{free_at:.2})"
        );
    }
    assert_eq!(
        walk["acted_sim_s"].as_object().unwrap().len(),
        16,
        "all walked"
    );
    let wire = s["processes"]
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["name"] == "wire-can0")
        .unwrap()
        .clone();
    assert_eq!(wire["restarts"], 1, "only the timeline's restart: {wire}");
    assert!(
        wire["exit"].as_str().unwrap().starts_with("exit 0"),
        "{wire}"
    );

    // No torn line anywhere: every line of every recording and log parses, every file ends on
    // a whole line.
    let clock = sim_clock(&run);
    let text = std::fs::read_to_string(&bus_log).unwrap();
    assert!(text.ends_with('\n'));
    let recorded: Vec<f64> = text
        .lines()
        .map(|l| {
            let (unix_us, _, _) = bus::candump::parse_line(l)
                .unwrap_or_else(|e| panic!("torn candump line {l:?}: {e}"));
            unix_us.saturating_sub(clock.epoch_unix_us) as f64 / 1e6
        })
        .collect();
    let mut jsonl: Vec<PathBuf> = std::fs::read_dir(run.join("logs"))
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "jsonl"))
        .collect();
    jsonl.push(run.join("faults.jsonl"));
    let mut gap_notices = 0;
    for path in &jsonl {
        let text = std::fs::read_to_string(path).unwrap();
        assert!(
            text.is_empty() || text.ends_with('\n'),
            "{}",
            path.display()
        );
        for l in text.lines() {
            let v: serde_json::Value = serde_json::from_str(l)
                .unwrap_or_else(|e| panic!("torn line in {}: {l:?}: {e}", path.display()));
            gap_notices += (v["message"] == "log lines lost") as usize;
        }
    }
    assert!(gap_notices > 0, "the logs say where they lost lines");

    // Nothing was recorded while the disk was full, and recording resumed after. (A frame
    // ends on the bus a little before the wire writes it: 50 ms of slack at the edges.)
    let freed = free_at - 0.05;
    let during = recorded
        .iter()
        .filter(|t| (full_at + 0.001..freed).contains(*t))
        .count();
    assert_eq!(during, 0, "frames recorded while the disk was full");
    let after = recorded.iter().filter(|t| **t >= freed).count() as u64;
    assert!(after > 0, "recording resumed");

    // Every frame the wire delivered, in both of its lives (the summary counts every life), is
    // either in the file or counted as lost.
    let unrecorded = wire["unrecorded_frames"].as_u64().unwrap();
    assert!(unrecorded > 50, "{wire}");
    assert_eq!(
        wire["frames_tx"].as_u64().unwrap(),
        recorded.len() as u64 + unrecorded,
        "delivered = recorded + unrecorded over both lives (no cut: one sample per frame)"
    );

    // The summary names the path and says what was lost, and so does the launcher at the end.
    let entry = s["unwritten"]
        .as_array()
        .unwrap()
        .iter()
        .find(|u| u["process"] == "wire-can0" && u["unit"] == "frames")
        .expect("the bus recording's loss in the summary")
        .clone();
    let canon = bus_log.canonicalize().unwrap();
    assert_eq!(entry["path"], canon.display().to_string());
    assert_eq!(entry["lost"].as_u64(), Some(unrecorded));
    assert_eq!(entry["writing"], true);
    let error = entry["error"].as_str().unwrap();
    assert!(
        error.contains("No space left") || error.contains("disk is full"),
        "{error}"
    );
    assert!(
        s["processes"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|p| p["role"] == "module")
            .all(|p| p["log_lines_lost"].as_u64() > Some(0)),
        "every module lost log lines"
    );
    let said = format!(
        "ckbot launch: not written: {unrecorded} frames not recorded in {}",
        canon.display()
    );
    assert!(
        stderr.contains(&said),
        "expected {said:?} in stderr: {stderr}"
    );
    assert!(
        stderr.contains("log lines of"),
        "the logs' loss is said: {stderr}"
    );
}
