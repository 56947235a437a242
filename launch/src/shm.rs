//! Finding and removing what a run left in shared memory and in the process table.

use std::path::Path;

/// Files of the run's iceoryx2 prefix: `/dev/shm/<prefix>*` and, under iceoryx2's root folder
/// (`/tmp/iceoryx2`), any file whose name starts with the prefix.
pub fn files_of(prefix: &str) -> Vec<std::path::PathBuf> {
    let mut found = Vec::new();
    if let Ok(dir) = std::fs::read_dir("/dev/shm") {
        for e in dir.flatten() {
            if e.file_name().to_string_lossy().starts_with(prefix) {
                found.push(e.path());
            }
        }
    }
    walk(Path::new("/tmp/iceoryx2"), prefix, &mut found);
    found
}

fn walk(dir: &Path, prefix: &str, found: &mut Vec<std::path::PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let p = e.path();
        if p.is_dir() {
            walk(&p, prefix, found);
        } else if e.file_name().to_string_lossy().starts_with(prefix) {
            found.push(p);
        }
    }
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
    let root = Path::new("/tmp/iceoryx2");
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
