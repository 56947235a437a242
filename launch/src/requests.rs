//! Requests to a live launcher: `<run>/requests/<id>.json`, one file per request.
//!
//! Only the launcher owns its children (it spawned them, it reaps them, it counts their
//! restarts), so a tool that wants a process restarted (`ckbot chaos restart`, the `r` key of
//! `ckbot top`) asks it rather than doing it. The supervisor already wakes every 20 ms to reap
//! and run the timeline; it reads this folder on the same loop, carries out each request,
//! records it in `faults` and removes the file: the removal is the acknowledgement the tool
//! waits for. A file (not an iceoryx2 service) because the launcher has no WaitSet loop, the
//! request must survive the tool exiting at once, and a leftover file says plainly what was
//! asked of a launcher that is gone.

use std::path::{Path, PathBuf};
use std::time::Duration;

use serde::{Deserialize, Serialize};

/// One request.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Request {
    /// What to do: `restart`, or `kill` (an operator's kill: the supervisor holds the process
    /// dead under `on-failure`, as after a timeline kill).
    pub action: String,
    /// Process names of the run (`module-0x15`, `wire-can0`, `world`).
    pub targets: Vec<String>,
    /// The fault as the user wrote it (`restart:0x15`), for the record.
    pub text: String,
    /// Who asked: `chaos` or `top`.
    pub source: String,
}

pub fn dir(run_dir: &Path) -> PathBuf {
    run_dir.join("requests")
}

/// Writes a request atomically (write then rename) and returns its path.
pub fn submit(run_dir: &Path, req: &Request) -> std::io::Result<PathBuf> {
    let d = dir(run_dir);
    std::fs::create_dir_all(&d)?;
    let id = format!(
        "{}-{}-{}",
        bus::logfmt::wall_us(),
        std::process::id(),
        req.action
    );
    let tmp = d.join(format!(".{id}.tmp"));
    let path = d.join(format!("{id}.json"));
    std::fs::write(
        &tmp,
        serde_json::to_vec(req).map_err(std::io::Error::other)?,
    )?;
    std::fs::rename(&tmp, &path)?;
    Ok(path)
}

/// Waits until the launcher took the request (removed its file); on a timeout the request
/// is withdrawn so a launcher that comes late does not act on it, and false is returned.
pub fn wait_taken(path: &Path, timeout: Duration) -> bool {
    let deadline = std::time::Instant::now() + timeout;
    while std::time::Instant::now() < deadline {
        if !path.exists() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    std::fs::remove_file(path).is_err()
}

/// The launcher's side: every pending request in submission order, with its file. The
/// launcher calls [`done`] once it has carried one out and recorded it, so a tool that sees
/// the file gone knows the restart has happened.
pub fn pending(run_dir: &Path) -> Vec<(PathBuf, Result<Request, String>)> {
    let Ok(entries) = std::fs::read_dir(dir(run_dir)) else {
        return Vec::new();
    };
    let mut paths: Vec<PathBuf> = entries
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "json"))
        .collect();
    paths.sort();
    paths
        .into_iter()
        .map(|p| {
            let r = std::fs::read(&p)
                .map_err(|e| e.to_string())
                .and_then(|b| serde_json::from_slice::<Request>(&b).map_err(|e| e.to_string()))
                .map_err(|e| format!("{}: {e}", p.display()));
            (p, r)
        })
        .collect()
}

/// Acknowledges a request (carried out, or unreadable and dropped): removes its file.
pub fn done(path: &Path) {
    let _ = std::fs::remove_file(path);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn submit_take_and_acknowledge() {
        let d = std::env::temp_dir().join(format!("ckbot-requests-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        let req = Request {
            action: "restart".into(),
            targets: vec!["module-0x15".into()],
            text: "restart:0x15".into(),
            source: "chaos".into(),
        };
        let path = submit(&d, &req).unwrap();
        std::fs::write(dir(&d).join("zz-bad.json"), b"{").unwrap();
        let taken = pending(&d);
        assert_eq!(taken.len(), 2);
        assert_eq!(taken[0].1.as_ref().unwrap(), &req);
        assert!(taken[1].1.is_err());
        assert!(!wait_taken(&path, Duration::from_millis(1)), "not done yet");
        let path = submit(&d, &req).unwrap();
        for (p, _) in pending(&d) {
            done(&p);
        }
        assert!(wait_taken(&path, Duration::from_millis(50)));
        assert!(pending(&d).is_empty());
        // Nobody takes it: withdrawn after the timeout.
        let path = submit(&d, &req).unwrap();
        assert!(!wait_taken(&path, Duration::from_millis(30)));
        assert!(!path.exists());
        let _ = std::fs::remove_dir_all(&d);
    }
}
