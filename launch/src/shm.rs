//! Finding and removing what a run left in shared memory and in the process table.
//!
//! Every file of a run starts with its iceoryx2 prefix, `ckb<launcher pid, hex><4 hex>_`
//! ([`run_prefix`]), in `/dev/shm` and under iceoryx2's root folder `/tmp/iceoryx2`. A launcher
//! removes its run's files when it ends; one that was SIGKILLed cannot, so [`sweep_dead_runs`]
//! (at the start of every launch, and `ckbot clean`) removes the files of every run whose
//! launcher is gone and none of whose processes lives, and leaves live runs alone.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::time::{Duration, SystemTime};

/// iceoryx2's root folder on Linux (its default `config.global.root_path`).
const ICEORYX2_ROOT: &str = "/tmp/iceoryx2";

/// The iceoryx2 prefix of a run started by launcher `pid`; `salt` tells apart two runs of one
/// pid (a test binary that launches in-process). [`launcher_of`] reads the pid back.
pub fn run_prefix(pid: u32, salt: u16) -> String {
    format!("ckb{pid:x}{salt:04x}_")
}

/// The launcher pid named by a run's prefix (`ckb5f384e60_` -> 0x5f38), or `None` for a name
/// that is no run's prefix (`ckbench123_`, another program's files).
pub fn launcher_of(prefix: &str) -> Option<u32> {
    let hex = prefix.strip_prefix("ckb")?.strip_suffix('_')?;
    if hex.len() < 5
        || !hex
            .bytes()
            .all(|b| b.is_ascii_hexdigit() && !b.is_ascii_uppercase())
    {
        return None;
    }
    u32::from_str_radix(&hex[..hex.len() - 4], 16).ok()
}

/// The run prefix a file name starts with, if any.
fn prefix_of_file(name: &str) -> Option<&str> {
    let end = name.find('_')?;
    let prefix = &name[..=end];
    launcher_of(prefix).map(|_| prefix)
}

/// Files of the run's iceoryx2 prefix: `/dev/shm/<prefix>*` and, under iceoryx2's root folder
/// (`/tmp/iceoryx2`), any file whose name starts with the prefix.
pub fn files_of(prefix: &str) -> Vec<PathBuf> {
    let mut found = Vec::new();
    if let Ok(dir) = std::fs::read_dir("/dev/shm") {
        for e in dir.flatten() {
            if e.file_name().to_string_lossy().starts_with(prefix) {
                found.push(e.path());
            }
        }
    }
    walk(Path::new(ICEORYX2_ROOT), &mut |name, path| {
        if name.starts_with(prefix) {
            found.push(path.to_path_buf());
        }
    });
    found
}

/// Calls `visit(file name, path)` for every file under `dir`.
fn walk(dir: &Path, visit: &mut dyn FnMut(&str, &Path)) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let p = e.path();
        if p.is_dir() {
            walk(&p, visit);
        } else {
            visit(&e.file_name().to_string_lossy(), &p);
        }
    }
}

/// Every run prefix that has files in `/dev/shm` or under iceoryx2's folder, with the file
/// count and the oldest modification time among them.
fn prefixes_on_disk() -> BTreeMap<String, (usize, Option<SystemTime>)> {
    use std::os::unix::fs::MetadataExt;
    let mut found: BTreeMap<String, (usize, Option<SystemTime>)> = BTreeMap::new();
    // SAFETY: geteuid only reads this process's effective user id.
    let me = unsafe { libc::geteuid() };
    let mut note = |name: &str, path: &Path| {
        if let Some(prefix) = prefix_of_file(name) {
            let Ok(meta) = std::fs::metadata(path) else {
                return;
            };
            // Another user's run (or another container's, sharing the folder) is never ours to
            // judge: its launcher pid means nothing here.
            if meta.uid() != me {
                return;
            }
            let mtime = meta.modified().ok();
            let entry = found.entry(prefix.to_string()).or_default();
            entry.0 += 1;
            entry.1 = match (entry.1, mtime) {
                (Some(a), Some(b)) => Some(a.min(b)),
                (a, b) => a.or(b),
            };
        }
    };
    if let Ok(dir) = std::fs::read_dir("/dev/shm") {
        for e in dir.flatten() {
            note(&e.file_name().to_string_lossy(), &e.path());
        }
    }
    walk(Path::new(ICEORYX2_ROOT), &mut note);
    found
}

/// Removes the run's files; returns how many could not be removed.
pub fn remove(prefix: &str) -> usize {
    let files = files_of(prefix);
    let failed = files
        .iter()
        .filter(|p| std::fs::remove_file(p).is_err())
        .count();
    // A node that died without cleaning up leaves its folder `/tmp/iceoryx2/nodes/<id>/`
    // holding only files of the prefix: once they are gone the folder is ours and empty.
    // `remove_dir` fails on a folder that still holds anything, so no other run loses a file.
    let root = Path::new(ICEORYX2_ROOT);
    for p in &files {
        if let Some(parent) = p.parent()
            && parent.starts_with(root)
            && parent.parent() != Some(root)
            && parent != root
        {
            let _ = std::fs::remove_dir(parent);
        }
    }
    failed
}

/// Processes that carry `CKBOT_PREFIX=<prefix>` in their environment (children of the run).
pub fn processes_of(prefix: &str) -> Vec<u32> {
    let needle = format!("CKBOT_PREFIX={prefix}");
    let mut pids = Vec::new();
    let Ok(proc_dir) = std::fs::read_dir("/proc") else {
        return pids;
    };
    let me = std::process::id();
    for e in proc_dir.flatten() {
        let Some(pid) = e.file_name().to_str().and_then(|s| s.parse::<u32>().ok()) else {
            continue;
        };
        if pid == me {
            continue;
        }
        let Ok(env) = std::fs::read(e.path().join("environ")) else {
            continue;
        };
        // Zombies have an empty environment; a reaped child is gone entirely.
        if env.split(|b| *b == 0).any(|kv| kv == needle.as_bytes()) {
            pids.push(pid);
        }
    }
    pids
}

/// The `CKBOT_PREFIX` of every live process that carries one (one pass over `/proc`).
fn prefixes_of_processes() -> BTreeSet<String> {
    let mut found = BTreeSet::new();
    let Ok(proc_dir) = std::fs::read_dir("/proc") else {
        return found;
    };
    for e in proc_dir.flatten() {
        let Ok(env) = std::fs::read(e.path().join("environ")) else {
            continue;
        };
        if let Some(p) = env
            .split(|b| *b == 0)
            .find_map(|kv| kv.strip_prefix(b"CKBOT_PREFIX=".as_slice()))
        {
            found.insert(String::from_utf8_lossy(p).into_owned());
        }
    }
    found
}

/// When process `pid` started, if it lives (a zombie is as good as gone).
fn process_start(pid: u32) -> Option<SystemTime> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // Fields after the command name (which may hold spaces): state is field 3, starttime 22.
    let fields: Vec<&str> = stat.rsplit_once(')')?.1.split_whitespace().collect();
    if matches!(fields.first(), Some(&"Z") | Some(&"X")) {
        return None;
    }
    let ticks: u64 = fields.get(19)?.parse().ok()?;
    let btime: u64 = std::fs::read_to_string("/proc/stat")
        .ok()?
        .lines()
        .find_map(|l| l.strip_prefix("btime ")?.trim().parse().ok())?;
    // SAFETY: sysconf only reads a system constant.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
    let hz = u64::try_from(hz).ok().filter(|h| *h > 0)?;
    Some(
        SystemTime::UNIX_EPOCH
            + Duration::from_secs(btime)
            + Duration::from_millis(ticks * 1000 / hz),
    )
}

/// Why a run's files stay.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Keeper {
    /// Its launcher (this pid) runs.
    Launcher(u32),
    /// Its launcher is gone but some process of the run still runs.
    Process,
}

/// What [`sweep_dead_runs`] did, per run prefix.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Sweep {
    /// Runs whose launcher was gone: prefix, launcher pid, files removed.
    pub removed: Vec<(String, u32, usize)>,
    /// Live runs left alone: prefix, why, files they hold.
    pub kept: Vec<(String, Keeper, usize)>,
    /// Files that could not be removed (permissions: another user's run).
    pub failed: usize,
    /// Empty iceoryx2 node folders removed (left by nodes whose files were removed).
    pub empty_node_folders: usize,
}

/// Removes the files of every run whose launcher is gone and none of whose processes runs.
///
/// A launcher pid that runs again for another program does not keep a dead run: a process
/// that started after the run's oldest file was written cannot be the run's launcher.
pub fn sweep_dead_runs() -> Sweep {
    let mut sweep = Sweep::default();
    let on_disk = prefixes_on_disk();
    if on_disk.is_empty() {
        sweep.empty_node_folders = remove_empty_node_folders();
        return sweep;
    }
    let with_processes = prefixes_of_processes();
    for (prefix, (count, oldest)) in on_disk {
        let Some(pid) = launcher_of(&prefix) else {
            continue;
        };
        let launcher_alive = match (process_start(pid), oldest) {
            (None, _) => false,
            // Clock ticks and whole-second boot time: allow two seconds of rounding.
            (Some(start), Some(oldest)) => start <= oldest + Duration::from_secs(2),
            (Some(_), None) => true,
        };
        if launcher_alive && pid != std::process::id() {
            sweep.kept.push((prefix, Keeper::Launcher(pid), count));
        } else if with_processes.contains(&prefix) {
            sweep.kept.push((prefix, Keeper::Process, count));
        } else {
            // Gone, or our own pid: a run this process started earlier that has ended (a
            // test binary launches in-process), whose children are gone too.
            let failed = remove(&prefix);
            sweep.failed += failed;
            sweep.removed.push((prefix, pid, count - failed.min(count)));
        }
    }
    sweep.empty_node_folders = remove_empty_node_folders();
    sweep
}

/// Removes empty folders under `/tmp/iceoryx2/nodes/` that have not changed for a minute (a
/// node that is being created right now fills its fresh folder within milliseconds).
fn remove_empty_node_folders() -> usize {
    let Ok(entries) = std::fs::read_dir(Path::new(ICEORYX2_ROOT).join("nodes")) else {
        return 0;
    };
    let minute_ago = SystemTime::now() - Duration::from_secs(60);
    entries
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            std::fs::metadata(p)
                .and_then(|m| m.modified())
                .is_ok_and(|t| t < minute_ago)
        })
        // `remove_dir` fails on a folder that holds anything.
        .filter(|p| std::fs::remove_dir(p).is_ok())
        .count()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_run_prefix_names_its_launcher_and_other_names_name_none() {
        let p = run_prefix(0x5f38, 0x4e60);
        assert_eq!(p, "ckb5f384e60_");
        assert_eq!(launcher_of(&p), Some(0x5f38));
        assert_eq!(launcher_of(&run_prefix(4_194_303, 0)), Some(4_194_303));
        assert_eq!(launcher_of("ckbench123_"), None);
        assert_eq!(
            launcher_of("ckb1234_"),
            None,
            "too short for a pid and a salt"
        );
        assert_eq!(
            launcher_of("ckb5F384E60_"),
            None,
            "the launcher writes lowercase hex"
        );
        assert_eq!(
            prefix_of_file("ckb5f384e60_0354a2_118.data"),
            Some("ckb5f384e60_")
        );
        assert_eq!(prefix_of_file("iox2_x"), None);
    }

    #[test]
    fn files_of_a_dead_launcher_are_swept_and_a_live_ones_are_kept() {
        // A child that has exited is a launcher that is gone; this test process is alive.
        let mut child = std::process::Command::new("true").spawn().expect("true");
        let dead = child.id();
        child.wait().expect("wait");
        let dead_prefix = run_prefix(dead, 0xbeef);
        let live_prefix = run_prefix(std::os::unix::process::parent_id(), 0xbeef);
        let dead_file = PathBuf::from(format!("/dev/shm/{dead_prefix}test.data"));
        let live_file = PathBuf::from(format!("/dev/shm/{live_prefix}test.data"));
        std::fs::write(&dead_file, b"x").expect("write /dev/shm");
        std::fs::write(&live_file, b"x").expect("write /dev/shm");
        let sweep = sweep_dead_runs();
        let _ = std::fs::remove_file(&live_file);
        assert!(!dead_file.exists(), "the dead run's file was removed");
        assert!(
            sweep
                .removed
                .iter()
                .any(|(p, pid, n)| *p == dead_prefix && *pid == dead && *n == 1),
            "{sweep:?}"
        );
        assert!(
            sweep.kept.iter().any(|(p, k, _)| *p == live_prefix
                && *k == Keeper::Launcher(std::os::unix::process::parent_id())),
            "{sweep:?}"
        );
    }
}
