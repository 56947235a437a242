//! The run folder of a host on another machine, mirrored into the launcher's.
//!
//! On one machine every host shares the run folder. A host on its own machine (`ckbot host
//! --connect`) keeps its part of the run in a folder of its own (`runs/<run>-host<k>/`) and
//! its agent sends what its processes write there to the launcher, which writes it at the same
//! place in the run folder, so `ps`, `top`, `logs` and the summary read every host alike:
//!
//! | where | how it changes | what is sent |
//! |---|---|---|
//! | `ready/<name>` | created once | the file as soon as it exists ([`Change::Put`]) |
//! | `stats/<name>.json` | rewritten in place every sim second | the whole file, when whole, at most every [`APPEND_EVERY`] |
//! | `logs/*`, `bus/*` | appended | the new whole lines, at most every [`APPEND_EVERY`] |
//!
//! The agent learns of changes from inotify (it blocks in `poll` on it: nothing is looked at
//! while nothing is written). The launcher takes a path from the other machine only if it is
//! relative, plain (no `..`) and in one of those four folders ([`checked_path`]).

use std::collections::{BTreeMap, BTreeSet};
use std::io::{Read, Seek, SeekFrom};
use std::path::{Component, Path, PathBuf};
use std::time::{Duration, Instant};

/// The folders of a run a host's processes write to, and so the ones mirrored.
pub const MIRRORED: [&str; 4] = ["ready", "stats", "logs", "bus"];

/// How long appended lines wait to be sent with the next ones (a wire's candump log grows by
/// a line per frame: a message each would cost more than the frame).
pub const APPEND_EVERY: Duration = Duration::from_millis(200);

/// Most bytes one message carries (a longer append goes in several).
pub const MAX_CHUNK: usize = 256 * 1024;

/// One change of a mirrored file.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Change {
    /// The file is now this.
    Put { path: String, data: String },
    /// These whole lines were added at its end.
    Append { path: String, data: String },
}

/// Why a path from another machine is not taken.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum PathError {
    #[error("{0:?}: not a relative path of plain names")]
    NotPlain(String),
    #[error("{0:?}: not in ready/, stats/, logs/ or bus/")]
    NotMirrored(String),
}

/// `path` (as another machine sent it) inside `root`, if it is a file of a mirrored folder.
pub fn checked_path(root: &Path, path: &str) -> Result<PathBuf, PathError> {
    let rel = Path::new(path);
    let mut parts = Vec::new();
    for c in rel.components() {
        match c {
            Component::Normal(p) => parts.push(p),
            _ => return Err(PathError::NotPlain(path.to_string())),
        }
    }
    if parts.len() != 2 || path.contains('\0') {
        return Err(PathError::NotPlain(path.to_string()));
    }
    if !MIRRORED.iter().any(|d| parts[0] == *d) {
        return Err(PathError::NotMirrored(path.to_string()));
    }
    Ok(root.join(parts[0]).join(parts[1]))
}

/// Carries out a change sent by a host's agent in the launcher's run folder `root`: a put is
/// written atomically (temp file + rename, so a reader never sees half of a stats file), an
/// append appended.
pub fn apply(root: &Path, change: &Change) -> anyhow::Result<()> {
    use std::io::Write;
    match change {
        Change::Put { path, data } => {
            let to = checked_path(root, path)?;
            std::fs::create_dir_all(to.parent().expect("two parts"))?;
            bus::stats::write_whole(&to, data.as_bytes())?;
        }
        Change::Append { path, data } => {
            let to = checked_path(root, path)?;
            std::fs::create_dir_all(to.parent().expect("two parts"))?;
            std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(&to)?
                .write_all(data.as_bytes())?;
        }
    }
    Ok(())
}

/// Whether `bytes` is a stats file written whole: it parses and its two write numbers agree
/// (the writer bumps the first before it rewrites and the last after, see
/// [`bus::stats::ProcessStats::read_from`]).
fn is_whole_stats(bytes: &[u8]) -> bool {
    serde_json::from_slice::<serde_json::Value>(bytes)
        .is_ok_and(|v| v.get("write_seq").is_some() && v["write_seq"] == v["write_seq_end"])
}

/// A temp file a process renames into place (not mirrored: its rename is).
fn is_temp(name: &str) -> bool {
    name.ends_with(".tmp")
}

/// The agent's side: what of its local run folder has been sent.
pub struct Outbox {
    root: PathBuf,
    /// Bytes of each appended file sent so far.
    sent: BTreeMap<String, u64>,
}

impl Outbox {
    /// The mirror of `root` (its four folders are made here).
    pub fn new(root: &Path) -> std::io::Result<Outbox> {
        for d in MIRRORED {
            std::fs::create_dir_all(root.join(d))?;
        }
        Ok(Outbox {
            root: root.to_path_buf(),
            sent: BTreeMap::new(),
        })
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    /// What changed in `rel` (`stats/world.json`) since it was last sent; `flush`: a partial
    /// last line too (its writer is done).
    pub fn changes_of(&mut self, rel: &str, flush: bool) -> Vec<Change> {
        let Some((dir, name)) = rel.split_once('/') else {
            return Vec::new();
        };
        if is_temp(name) {
            return Vec::new();
        }
        let path = self.root.join(rel);
        if dir == "ready" || dir == "stats" {
            let Ok(bytes) = std::fs::read(&path) else {
                return Vec::new();
            };
            // A stats file read while its writer rewrites it is not sent: its next rewrite
            // (a sim second later) or the last sweep is.
            if dir == "stats" && !is_whole_stats(&bytes) {
                return Vec::new();
            }
            return vec![Change::Put {
                path: rel.to_string(),
                data: String::from_utf8_lossy(&bytes).into_owned(),
            }];
        }
        let Ok(mut file) = std::fs::File::open(&path) else {
            return Vec::new();
        };
        let from = self.sent.get(rel).copied().unwrap_or(0);
        let len = file.metadata().map(|m| m.len()).unwrap_or(0);
        if len <= from || file.seek(SeekFrom::Start(from)).is_err() {
            return Vec::new();
        }
        let mut bytes = Vec::new();
        if file.take(len - from).read_to_end(&mut bytes).is_err() {
            return Vec::new();
        }
        // Whole lines only (a line is UTF-8 whole), unless the writer is done.
        let upto = if flush {
            bytes.len()
        } else {
            match bytes.iter().rposition(|b| *b == b'\n') {
                Some(i) => i + 1,
                None => return Vec::new(),
            }
        };
        bytes.truncate(upto);
        self.sent.insert(rel.to_string(), from + upto as u64);
        bytes
            .chunks(MAX_CHUNK)
            .map(|c| Change::Append {
                path: rel.to_string(),
                data: String::from_utf8_lossy(c).into_owned(),
            })
            .collect()
    }

    /// Everything not sent yet, partial last lines too (the agent is stopping).
    pub fn sweep(&mut self) -> Vec<Change> {
        self.every_file(true)
    }

    /// Every file as it is now, whole lines only (inotify lost events).
    pub fn rescan(&mut self) -> Vec<Change> {
        self.every_file(false)
    }

    fn every_file(&mut self, flush: bool) -> Vec<Change> {
        let mut out = Vec::new();
        for d in MIRRORED {
            let Ok(entries) = std::fs::read_dir(self.root.join(d)) else {
                continue;
            };
            let mut names: Vec<String> = entries
                .filter_map(|e| e.ok()?.file_name().into_string().ok())
                .collect();
            names.sort();
            for n in names {
                out.extend(self.changes_of(&format!("{d}/{n}"), flush));
            }
        }
        out
    }
}

/// Watches the four folders of an [`Outbox`] with inotify and hands every change to `send`
/// until `send` returns false. Puts go at once; appends wait up to [`APPEND_EVERY`] to go
/// with the lines after them.
pub fn watch(
    outbox: &std::sync::Mutex<Outbox>,
    mut send: impl FnMut(Change) -> bool,
) -> std::io::Result<()> {
    let root = outbox
        .lock()
        .map_err(|_| std::io::Error::other("outbox poisoned"))?
        .root()
        .to_path_buf();
    // SAFETY: inotify_init1 has no memory arguments.
    let fd = unsafe { libc::inotify_init1(libc::IN_CLOEXEC) };
    if fd < 0 {
        return Err(std::io::Error::last_os_error());
    }
    use std::os::fd::{AsRawFd, FromRawFd};
    // SAFETY: a descriptor just opened, owned by nobody else: closed once, when this returns.
    let fd = unsafe { std::os::fd::OwnedFd::from_raw_fd(fd) };
    let mut dirs = BTreeMap::new();
    for d in MIRRORED {
        let c = std::ffi::CString::new(root.join(d).into_os_string().into_encoded_bytes())
            .map_err(std::io::Error::other)?;
        // SAFETY: a valid C string, a valid inotify descriptor.
        let wd = unsafe {
            libc::inotify_add_watch(
                fd.as_raw_fd(),
                c.as_ptr(),
                libc::IN_CREATE | libc::IN_CLOSE_WRITE | libc::IN_MOVED_TO | libc::IN_MODIFY,
            )
        };
        if wd < 0 {
            return Err(std::io::Error::last_os_error());
        }
        dirs.insert(wd, d);
    }
    let mut pending: BTreeSet<String> = BTreeSet::new();
    let mut due: Option<Instant> = None;
    let mut buf = vec![0u8; 64 * 1024];
    loop {
        // With appends waiting, what else is written meanwhile waits in the kernel's queue
        // until they are due: a wire's log growing a line per frame costs one wake-up per
        // APPEND_EVERY, not one per line. Without, block until something is written.
        let timeout_ms = match due {
            None => -1,
            Some(t) => {
                std::thread::sleep(t.saturating_duration_since(Instant::now()));
                0
            }
        };
        let mut pfd = libc::pollfd {
            fd: fd.as_raw_fd(),
            events: libc::POLLIN,
            revents: 0,
        };
        // SAFETY: one valid pollfd.
        let ready = unsafe { libc::poll(&mut pfd, 1, timeout_ms) };
        if ready < 0 {
            let e = std::io::Error::last_os_error();
            if e.kind() == std::io::ErrorKind::Interrupted {
                continue;
            }
            return Err(e);
        }
        let mut puts: BTreeSet<String> = BTreeSet::new();
        let mut rescan = false;
        if ready > 0 {
            // SAFETY: reads into our buffer, at most its length.
            let n = unsafe { libc::read(fd.as_raw_fd(), buf.as_mut_ptr().cast(), buf.len()) };
            if n < 0 {
                return Err(std::io::Error::last_os_error());
            }
            let mut at = 0usize;
            let header = std::mem::size_of::<libc::inotify_event>();
            while at + header <= n as usize {
                // SAFETY: the kernel wrote a whole event header here (read_unaligned: the
                // buffer's alignment is a byte's).
                let ev: libc::inotify_event =
                    unsafe { std::ptr::read_unaligned(buf[at..].as_ptr().cast()) };
                let name_bytes = &buf[at + header..(at + header + ev.len as usize).min(n as usize)];
                at += header + ev.len as usize;
                let name_end = name_bytes
                    .iter()
                    .position(|b| *b == 0)
                    .unwrap_or(name_bytes.len());
                let Ok(name) = std::str::from_utf8(&name_bytes[..name_end]) else {
                    continue;
                };
                if ev.mask & libc::IN_Q_OVERFLOW != 0 {
                    // Events were lost: look at every file.
                    rescan = true;
                    continue;
                }
                let Some(dir) = dirs.get(&ev.wd) else {
                    continue;
                };
                if name.is_empty() || is_temp(name) {
                    continue;
                }
                let rel = format!("{dir}/{name}");
                if *dir == "ready" {
                    // A marker's existence is the signal (its writer keeps it open until the
                    // clock comes, so its close would come too late).
                    if ev.mask & (libc::IN_CREATE | libc::IN_CLOSE_WRITE) != 0 {
                        puts.insert(rel);
                    }
                } else {
                    // Logs grow; a stats file is rewritten in place by a writer that keeps it
                    // open (`bus::stats::StatsWriter`): both go with the next batch.
                    pending.insert(rel);
                    due.get_or_insert_with(|| Instant::now() + APPEND_EVERY);
                }
            }
        }
        let appends_due = due.is_some_and(|t| Instant::now() >= t);
        let Ok(mut out) = outbox.lock() else {
            return Ok(());
        };
        let mut changes: Vec<Change> = puts.iter().flat_map(|r| out.changes_of(r, false)).collect();
        if rescan {
            changes.extend(out.rescan());
        }
        if appends_due {
            for rel in std::mem::take(&mut pending) {
                changes.extend(out.changes_of(&rel, false));
            }
            due = None;
        }
        drop(out);
        for c in changes {
            if !send(c) {
                return Ok(());
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_plain_paths_of_the_mirrored_folders_are_taken() {
        let root = Path::new("/r");
        assert_eq!(
            checked_path(root, "stats/module-0x12.json").unwrap(),
            PathBuf::from("/r/stats/module-0x12.json")
        );
        for bad in [
            "../etc/passwd",
            "/etc/passwd",
            "stats/../../x",
            "stats",
            "stats/a/b",
            "./stats/a",
            "",
        ] {
            assert!(
                matches!(checked_path(root, bad), Err(PathError::NotPlain(_))),
                "{bad}"
            );
        }
        assert_eq!(
            checked_path(root, "clock.json/x"),
            Err(PathError::NotMirrored("clock.json/x".into()))
        );
        assert!(checked_path(root, "summary.json").is_err());
    }

    proptest::proptest! {
        /// Whatever another machine sends, a path taken is a file right inside one of the
        /// four folders of the run folder.
        #[test]
        fn a_path_taken_from_another_machine_stays_in_a_mirrored_folder(path in "\\PC{0,40}") {
            let root = Path::new("/r/run");
            if let Ok(p) = checked_path(root, &path) {
                let rest = p.strip_prefix(root).expect("inside the run folder");
                let parts: Vec<_> = rest.components().collect();
                proptest::prop_assert_eq!(parts.len(), 2);
                proptest::prop_assert!(parts.iter().all(|c| matches!(c, Component::Normal(_))));
                proptest::prop_assert!(MIRRORED.iter().any(|d| parts[0].as_os_str() == *d));
            }
        }

        #[test]
        fn dot_dot_paths_are_never_taken(a in "[a-z./]{0,12}", b in "[a-z./]{0,12}") {
            let path = format!("{a}/../{b}");
            proptest::prop_assert!(checked_path(Path::new("/r"), &path).is_err());
        }
    }

    #[test]
    fn appends_go_as_whole_lines_once_and_a_put_whole() {
        let dir = tempfile::tempdir().unwrap();
        let mut out = Outbox::new(dir.path()).unwrap();
        let log = dir.path().join("logs/module-0x12.jsonl");
        std::fs::write(&log, "one\ntw").unwrap();
        assert_eq!(
            out.changes_of("logs/module-0x12.jsonl", false),
            vec![Change::Append {
                path: "logs/module-0x12.jsonl".into(),
                data: "one\n".into()
            }]
        );
        assert!(out.changes_of("logs/module-0x12.jsonl", false).is_empty());
        std::fs::write(&log, "one\ntwo\nthr").unwrap();
        assert_eq!(
            out.changes_of("logs/module-0x12.jsonl", false),
            vec![Change::Append {
                path: "logs/module-0x12.jsonl".into(),
                data: "two\n".into()
            }]
        );
        let whole = r#"{"write_seq":3,"write_seq_end":3}"#;
        std::fs::write(dir.path().join("stats/world.json"), whole).unwrap();
        std::fs::write(dir.path().join("stats/world.json.tmp"), "{").unwrap();
        // Caught halfway through a rewrite: not sent.
        std::fs::write(
            dir.path().join("stats/wire-can0.json"),
            r#"{"write_seq":4,"write_seq_end":3}"#,
        )
        .unwrap();
        let swept = out.sweep();
        assert!(swept.contains(&Change::Append {
            path: "logs/module-0x12.jsonl".into(),
            data: "thr".into()
        }));
        assert!(swept.contains(&Change::Put {
            path: "stats/world.json".into(),
            data: whole.into()
        }));
        assert_eq!(swept.len(), 2, "{swept:?}");
        // The launcher's side writes them back where they were.
        let theirs = tempfile::tempdir().unwrap();
        for c in &swept {
            apply(theirs.path(), c).unwrap();
        }
        assert_eq!(
            std::fs::read_to_string(theirs.path().join("stats/world.json")).unwrap(),
            whole
        );
        assert!(
            apply(
                theirs.path(),
                &Change::Put {
                    path: "../x".into(),
                    data: String::new()
                }
            )
            .is_err()
        );
    }

    const STATS: &str = r#"{"write_seq":1,"n":1,"write_seq_end":1}"#;

    #[test]
    fn the_watcher_sends_what_processes_write() {
        let dir = tempfile::tempdir().unwrap();
        let outbox = std::sync::Arc::new(std::sync::Mutex::new(Outbox::new(dir.path()).unwrap()));
        let (tx, rx) = std::sync::mpsc::channel();
        {
            let outbox = outbox.clone();
            std::thread::spawn(move || watch(&outbox, |c| tx.send(c).is_ok()));
        }
        // Give the watcher its watches: a put repeated until it is seen.
        let deadline = Instant::now() + Duration::from_secs(20);
        let mut seen = Vec::new();
        let both = |seen: &[Change]| {
            seen.iter().any(|c| matches!(c, Change::Append { .. }))
                && seen.iter().any(|c| matches!(c, Change::Put { .. }))
        };
        while Instant::now() < deadline && !both(&seen) {
            // Rewritten in place, as a stats writer does.
            std::fs::write(dir.path().join("stats/a.json"), STATS).unwrap();
            std::fs::write(dir.path().join("logs/a.jsonl"), "line\n").unwrap();
            if let Ok(c) = rx.recv_timeout(Duration::from_millis(500)) {
                seen.push(c);
            }
        }
        assert!(
            seen.contains(&Change::Put {
                path: "stats/a.json".into(),
                data: STATS.into()
            }),
            "{seen:?}"
        );
        assert!(
            seen.contains(&Change::Append {
                path: "logs/a.jsonl".into(),
                data: "line\n".into()
            }),
            "{seen:?}"
        );
    }
}
