//! Requests to a live launcher: `<run>/requests/<id>.json`, one file per request, and its
//! answer `<id>.answer`.
//!
//! Only the launcher owns its children (it spawned them, it reaps them, it counts their
//! restarts) and only it holds the view of the swarm that actions resolve against, so a tool
//! that wants an action done (every `ckbot chaos` action, the `r` key of `ckbot top`) asks it
//! rather than doing it. The supervisor's loop wakes when a file is renamed into the
//! folder (an inotify watch, [`crate::supervisor`]'s wakeup) and reads it there, resolves each request as it resolves a
//! timeline entry, carries it out, records it in `faults`, writes the answer (the effects in
//! words, or why there were none) if one is wanted, and removes the request: the removal is
//! the acknowledgement the tool waits for. A file (not an iceoryx2 service) because the
//! launcher has no WaitSet loop, the request must survive the tool exiting at once, and a
//! leftover file says plainly what was asked of a launcher that is gone.

use std::path::{Path, PathBuf};
use std::time::Duration;

use serde::{Deserialize, Serialize};

use bus::ProcessName;
use scenarios::{Action, Target};

/// One request.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Request {
    /// `ACTION[:ARG...]` as a timeline writes it after `T:` (`kill:coordinator`); with
    /// `targets`, the verb alone (`restart`), done to each process named there.
    pub action: String,
    /// Process names of the run (`module-0x15`, `wire-can0`, `world`) the verb is done to;
    /// empty when `action` names its own target.
    #[serde(default)]
    pub targets: Vec<String>,
    /// The fault as the user wrote it (`restart:0x15`), for the record.
    pub text: String,
    /// Who asked: `chaos` or `top`.
    pub source: String,
    /// The tool waits for an [`Answer`] (`ckbot chaos`); without, only for the request to be
    /// taken (`ckbot top`).
    #[serde(default)]
    pub answer: bool,
    /// The operator means a `kill` (`ckbot top`'s `k`): the supervisor holds the process down
    /// under `on-failure`, as after a timeline kill. Without it a kill stands for a crash
    /// (`ckbot chaos kill`) and the restart policy answers it.
    #[serde(default)]
    pub hold: bool,
}

impl Request {
    /// The actions asked for, parsed by the timeline's parser.
    pub fn actions(&self) -> Result<Vec<Action>, String> {
        if self.targets.is_empty() {
            return scenarios::parse_action(&self.action).map(|a| vec![a]);
        }
        self.targets
            .iter()
            .map(|t| {
                let name: ProcessName = t.parse().map_err(|e| format!("{e}"))?;
                let target = Target::of_process(name)
                    .ok_or(format!("{name}: no action target names this process yet"))?;
                scenarios::parse_action(&format!("{}:{target}", self.action))
            })
            .collect()
    }
}

/// What the launcher did with a request.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Answer {
    /// Sim seconds when it was carried out.
    pub sim_s: f64,
    /// The effects carried out, in words with hex ids.
    pub effects: Vec<String>,
    /// Why nothing was done: a bad action or a target that matches no process it can reach.
    pub refused: Option<String>,
    /// Carrying it out failed (the bus could not be reached).
    pub failed: Option<String>,
    /// The control samples sent to carry it out, in order: the tool waits for each one's
    /// acknowledgement on the bus (`ckbot/ack`).
    #[serde(default)]
    pub sent: Vec<SentControl>,
}

/// One control sample the launcher sent: to which process, with which sequence number (its
/// ack names it by `Origin::Launcher` and that number).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct SentControl {
    pub to: ProcessName,
    pub seq: u32,
}

fn answer_path(request: &Path) -> PathBuf {
    request.with_extension("answer")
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

/// The launcher's side: writes the answer to a request (atomically, before [`done`]).
pub fn answer(request: &Path, a: &Answer) {
    let path = answer_path(request);
    let tmp = path.with_extension("answer.tmp");
    if let Ok(bytes) = serde_json::to_vec(a)
        && std::fs::write(&tmp, bytes).is_ok()
    {
        let _ = std::fs::rename(&tmp, &path);
    }
}

/// Waits until the launcher took the request, then reads and removes its answer; `None` if
/// it was not taken within `timeout` (withdrawn, see [`wait_taken`]) or left no answer.
pub fn wait_answer(request: &Path, timeout: Duration) -> Option<Answer> {
    if !wait_taken(request, timeout) {
        return None;
    }
    let path = answer_path(request);
    let a = std::fs::read(&path)
        .ok()
        .and_then(|b| serde_json::from_slice(&b).ok());
    let _ = std::fs::remove_file(&path);
    a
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
            answer: false,
            hold: false,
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

    #[test]
    fn a_request_names_its_actions_and_its_answer_comes_back_once() {
        let d = std::env::temp_dir().join(format!("ckbot-answers-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        let top = Request {
            action: "restart".into(),
            targets: vec!["wire-can0".into(), "module-0x15".into(), "camera-2".into()],
            text: "restart:wire-can0".into(),
            source: "top".into(),
            answer: false,
            hold: false,
        };
        assert_eq!(
            top.actions().unwrap(),
            [
                Action::Restart(Target::Wire(0)),
                Action::Restart(Target::node(0x15)),
                Action::Restart(Target::Camera(2))
            ]
        );
        let chaos = Request {
            action: "kill:coordinator".into(),
            targets: vec![],
            text: "kill:coordinator".into(),
            source: "chaos".into(),
            answer: true,
            hold: false,
        };
        assert_eq!(
            chaos.actions().unwrap(),
            [Action::Kill(Target::Coordinator)]
        );
        let bad = Request {
            action: "explode:all".into(),
            ..chaos.clone()
        };
        assert!(bad.actions().unwrap_err().contains("unknown action"));
        // An old request without `answer` still reads.
        let old: Request = serde_json::from_str(
            r#"{"action":"restart","targets":["world"],"text":"restart:world","source":"top"}"#,
        )
        .unwrap();
        assert!(!old.answer);
        // The launcher answers, then takes the request; the tool reads the answer once.
        let path = submit(&d, &chaos).unwrap();
        let (taken, _) = pending(&d).pop().unwrap();
        let a = Answer {
            sim_s: 1.5,
            effects: vec!["kill module-0x12 (SIGKILL)".into()],
            ..Default::default()
        };
        answer(&taken, &a);
        assert_eq!(pending(&d).len(), 1, "an answer is not a request");
        done(&taken);
        assert_eq!(wait_answer(&path, Duration::from_millis(50)), Some(a));
        assert!(!answer_path(&path).exists(), "read once, then removed");
        let _ = std::fs::remove_dir_all(&d);
    }
}
