//! Append-only files of whole lines that a full disk cannot tear: the bus recordings
//! (`bus/<bus>.log`) and the JSON-lines logs (`logs/<name>.jsonl`).
//!
//! A full disk must cost the recording, never the run. So an append here never fails its
//! caller: each call hands over whole lines in one buffer, written with one `write_all`. If that
//! fails (ENOSPC, EIO, a folder that cannot be created ...), whatever part of the buffer reached
//! the file is cut off again (a short write leaves no half line for can-utils or python-can to
//! choke on), the lines are counted as lost, and the file is closed. It is opened again at most
//! once per retry interval, since space may come back; every (re)opening first cuts a torn tail
//! a dead writer may have left back to the last whole line.
//!
//! The recordings also keep clear of the last part of their disk ([`reserve_bytes`]): while less
//! than that is free they count instead of writing. The stats files and `summary.json` are
//! small, rewritten whole and are how a run reports at all, so when the recordings are what fills
//! the disk, that room is left for them.
//!
//! Unlike the rest of this crate this is I/O (files, `fstatvfs`, the monotonic clock for the
//! retry interval); it lives here because the log format of [`crate::logfmt`] writes through it.

use std::fs::File;
use std::io::Write;
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

/// How often a failing file is tried again.
pub const RETRY: Duration = Duration::from_secs(1);

/// What a file holds, so a loss can be counted in its own unit.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Unit {
    /// CAN frames of a bus recording.
    #[default]
    Frames,
    /// Lines of a JSON-lines log.
    LogLines,
    /// Rewrites of a stats file (each failed one leaves the previous file in place).
    StatsWrites,
}

impl Unit {
    /// The unit in words, plural.
    pub fn words(self) -> &'static str {
        match self {
            Unit::Frames => "frames",
            Unit::LogLines => "log lines",
            Unit::StatsWrites => "stats writes",
        }
    }
}

/// A file a process could not write all of: which, what is missing, why.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Unwritten {
    /// The file, as the process opened it.
    pub path: String,
    pub unit: Unit,
    /// How many lines (or writes) never reached it.
    pub lost: u64,
    /// The last error, in words.
    pub error: String,
    /// True when writes go through again (space came back), false while they still fail.
    pub writing: bool,
}

/// What became of one [`LineAppender::append`].
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Outcome {
    /// The lines are in the file.
    Written,
    /// The lines are in the file, the first since `lost` lines were lost to `error`.
    Resumed { lost: u64, error: String },
    /// The lines were counted as lost; `started` on the first loss after writing worked (or
    /// since the file was opened), so a caller warns once per outage, not once per line.
    Lost { started: bool },
}

/// Whole-line appends to one file that count what they could not write. See the module docs.
#[derive(Debug)]
pub struct LineAppender {
    path: PathBuf,
    unit: Unit,
    retry: Duration,
    /// Open while writing works; `None` after a failure until the next try.
    file: Option<File>,
    /// Whether the open file is a regular file (a `/dev/full` or a pipe has no length to cut
    /// back to and no disk to keep a reserve on).
    regular: bool,
    /// Bytes of whole lines in the file: what a failed write is cut back to.
    len: u64,
    next_try: Option<Instant>,
    lost: u64,
    lost_in_outage: u64,
    error: Option<String>,
    failing: bool,
}

impl LineAppender {
    /// Opens `path` for appending (creating it and its folder) or, if that fails, remembers why
    /// and tries again at the first append after the retry interval. Never fails.
    pub fn open(path: impl Into<PathBuf>, unit: Unit) -> Self {
        let mut a = LineAppender {
            path: path.into(),
            unit,
            retry: RETRY,
            file: None,
            regular: false,
            len: 0,
            next_try: None,
            lost: 0,
            lost_in_outage: 0,
            error: None,
            failing: false,
        };
        if let Err(e) = a.reopen() {
            a.fail(e.to_string());
        }
        a
    }

    /// The same with another retry interval (tests use zero).
    pub fn with_retry(mut self, retry: Duration) -> Self {
        if self.failing {
            self.next_try = Some(Instant::now() + retry);
        }
        self.retry = retry;
        self
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Lines lost so far.
    pub fn lost(&self) -> u64 {
        self.lost
    }

    /// Why writes fail now, while they do.
    pub fn failing(&self) -> Option<&str> {
        self.error.as_deref().filter(|_| self.failing)
    }

    /// What this file is missing, if anything (`None` while nothing was ever lost).
    pub fn unwritten(&self) -> Option<Unwritten> {
        (self.lost > 0).then(|| Unwritten {
            path: self.path.display().to_string(),
            unit: self.unit,
            lost: self.lost,
            error: self.error.clone().unwrap_or_default(),
            writing: !self.failing,
        })
    }

    /// Appends `lines` (whole lines, each ending in `\n`; `count` of them) with one write, or
    /// counts them as lost. See the module docs for what happens on a failure.
    pub fn append(&mut self, lines: &[u8], count: u64) -> Outcome {
        if lines.is_empty() {
            return Outcome::Written;
        }
        debug_assert!(lines.ends_with(b"\n"), "whole lines only");
        if self.file.is_none() {
            if self.next_try.is_some_and(|t| Instant::now() < t) {
                return self.lose(count);
            }
            if let Err(e) = self.reopen() {
                self.fail(e.to_string());
                return self.lose(count);
            }
        }
        if let Some(short) = self.short_of_room(lines.len() as u64) {
            self.fail(short);
            return self.lose(count);
        }
        let Some(file) = self.file.as_mut() else {
            return self.lose(count);
        };
        match file.write_all(lines) {
            Ok(()) => {
                self.len += lines.len() as u64;
                let was_failing = std::mem::replace(&mut self.failing, false);
                let lost = std::mem::take(&mut self.lost_in_outage);
                if was_failing && lost > 0 {
                    Outcome::Resumed {
                        lost,
                        error: self.error.clone().unwrap_or_default(),
                    }
                } else {
                    Outcome::Written
                }
            }
            Err(e) => {
                // A short write put part of the buffer in the file: cut it off again, so the
                // file ends on a whole line. (Should that fail too, the next opening does it.)
                if self.regular {
                    let _ = file.set_len(self.len);
                }
                self.fail(e.to_string());
                self.lose(count)
            }
        }
    }

    fn lose(&mut self, count: u64) -> Outcome {
        self.lost += count;
        self.lost_in_outage += count;
        let started = self.lost_in_outage == count;
        Outcome::Lost { started }
    }

    /// Closes the file and schedules the next try.
    fn fail(&mut self, error: String) {
        self.file = None;
        self.failing = true;
        self.error = Some(error);
        self.next_try = Some(Instant::now() + self.retry);
    }

    /// Opens the file for appending and cuts a torn tail back to the last whole line.
    fn reopen(&mut self) -> std::io::Result<()> {
        if let Some(dir) = self.path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir)?;
        }
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .read(true)
            .open(&self.path)?;
        let meta = file.metadata()?;
        self.regular = meta.file_type().is_file();
        self.len = if self.regular {
            let whole = whole_lines_len(&file, meta.len())?;
            if whole < meta.len() {
                file.set_len(whole)?;
            }
            whole
        } else {
            0
        };
        self.file = Some(file);
        Ok(())
    }

    /// Why `more` bytes must not be written now: the disk has less than the reserve free.
    fn short_of_room(&self, more: u64) -> Option<String> {
        let file = self.file.as_ref().filter(|_| self.regular)?;
        let (free, total) = disk_space(file)?;
        let reserve = reserve_bytes(total);
        (free < reserve.saturating_add(more)).then(|| {
            format!(
                "the disk is full: {} KiB free, the last {} KiB are kept for the stats files and summary.json",
                free / 1024,
                reserve / 1024
            )
        })
    }
}

/// The part of a disk of `total` bytes the recordings leave free: 1/32 of it, at least 256 KiB
/// (a few stats files and a summary) and at most 64 MiB.
pub fn reserve_bytes(total: u64) -> u64 {
    (total / 32).clamp(256 << 10, 64 << 20)
}

/// (bytes free to an unprivileged writer, bytes in all) of the disk holding `file`; `None`
/// where the file system does not say (a pseudo file system reports zero blocks).
fn disk_space(file: &File) -> Option<(u64, u64)> {
    use std::os::fd::AsRawFd;
    // SAFETY: statvfs is plain old data; zero is a valid value.
    let mut st: libc::statvfs = unsafe { std::mem::zeroed() };
    // SAFETY: fstatvfs on a descriptor we own writes only into `st`.
    if unsafe { libc::fstatvfs(file.as_raw_fd(), &mut st) } != 0 || st.f_blocks == 0 {
        return None;
    }
    let frsize = st.f_frsize as u64;
    Some((st.f_bavail as u64 * frsize, st.f_blocks as u64 * frsize))
}

/// The length of `file` up to and with its last newline (0 if it has none).
fn whole_lines_len(file: &File, len: u64) -> std::io::Result<u64> {
    let mut end = len;
    let mut buf = [0u8; 4096];
    while end > 0 {
        let start = end.saturating_sub(buf.len() as u64);
        let chunk = &mut buf[..(end - start) as usize];
        file.read_exact_at(chunk, start)?;
        if let Some(i) = chunk.iter().rposition(|b| *b == b'\n') {
            return Ok(start + i as u64 + 1);
        }
        end = start;
    }
    Ok(0)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn temp_dir(name: &str) -> PathBuf {
        let dir =
            std::env::temp_dir().join(format!("ckbot-appender-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn whole_lines_are_appended_and_nothing_is_counted_lost() {
        let dir = temp_dir("ok");
        let path = dir.join("can0.log");
        std::fs::write(&path, b"old line\n").unwrap();
        let mut a = LineAppender::open(&path, Unit::Frames);
        assert_eq!(a.append(b"a\nb\n", 2), Outcome::Written);
        assert_eq!(a.append(b"", 0), Outcome::Written);
        assert_eq!(std::fs::read(&path).unwrap(), b"old line\na\nb\n");
        assert_eq!(a.unwritten(), None);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_torn_tail_left_by_a_dead_writer_is_cut_back_to_the_last_whole_line() {
        let dir = temp_dir("torn");
        let path = dir.join("can0.log");
        std::fs::write(&path, b"(1.000000) can0 712#05\n(2.0000").unwrap();
        let mut a = LineAppender::open(&path, Unit::Frames);
        a.append(b"(3.000000) can0 712#05\n", 1);
        assert_eq!(
            std::fs::read_to_string(&path).unwrap(),
            "(1.000000) can0 712#05\n(3.000000) can0 712#05\n"
        );
        // A file of one torn line only is emptied.
        std::fs::write(&path, vec![b'x'; 10_000]).unwrap();
        drop(LineAppender::open(&path, Unit::Frames));
        assert_eq!(std::fs::metadata(&path).unwrap().len(), 0);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_device_that_is_always_full_costs_the_lines_and_says_why() {
        let mut a = LineAppender::open("/dev/full", Unit::LogLines).with_retry(Duration::ZERO);
        assert_eq!(a.append(b"one\n", 1), Outcome::Lost { started: true });
        assert_eq!(
            a.append(b"two\nthree\n", 2),
            Outcome::Lost { started: false }
        );
        let u = a.unwritten().unwrap();
        assert_eq!((u.lost, u.unit, u.writing), (3, Unit::LogLines, false));
        assert_eq!(u.path, "/dev/full");
        assert!(u.error.contains("No space left on device"), "{}", u.error);
    }

    #[test]
    fn a_file_that_cannot_be_opened_is_counted_then_written_once_it_can_be() {
        let dir = temp_dir("later");
        // A plain file where the folder should be: nothing can be created under it.
        let blocker = dir.join("bus");
        std::fs::write(&blocker, b"").unwrap();
        let path = blocker.join("can0.log");
        let mut a = LineAppender::open(&path, Unit::Frames).with_retry(Duration::ZERO);
        assert_eq!(a.append(b"a\n", 1), Outcome::Lost { started: true });
        assert_eq!(a.append(b"b\n", 1), Outcome::Lost { started: false });
        std::fs::remove_file(&blocker).unwrap();
        match a.append(b"c\n", 1) {
            Outcome::Resumed { lost: 2, error } => assert!(!error.is_empty()),
            other => panic!("expected a resumption after 2 lost, got {other:?}"),
        }
        assert_eq!(a.append(b"d\n", 1), Outcome::Written);
        assert_eq!(std::fs::read(&path).unwrap(), b"c\nd\n");
        let u = a.unwritten().unwrap();
        assert_eq!(
            (u.lost, u.writing),
            (2, true),
            "the count stays, writing again"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_failing_file_is_not_tried_again_before_the_retry_interval() {
        let dir = temp_dir("interval");
        let blocker = dir.join("bus");
        std::fs::write(&blocker, b"").unwrap();
        let path = blocker.join("can0.log");
        let mut a = LineAppender::open(&path, Unit::Frames).with_retry(Duration::from_secs(3600));
        assert_eq!(a.append(b"a\n", 1), Outcome::Lost { started: true });
        std::fs::remove_file(&blocker).unwrap();
        // It could be written now, but the next try is an hour away.
        assert_eq!(a.append(b"b\n", 1), Outcome::Lost { started: false });
        assert_eq!(a.lost(), 2);
        assert!(!path.exists());
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_file_that_opened_late_but_lost_nothing_is_simply_written() {
        let dir = temp_dir("late");
        let blocker = dir.join("bus");
        std::fs::write(&blocker, b"").unwrap();
        let path = blocker.join("can0.log");
        let mut a = LineAppender::open(&path, Unit::Frames).with_retry(Duration::ZERO);
        std::fs::remove_file(&blocker).unwrap();
        assert_eq!(a.append(b"a\n", 1), Outcome::Written);
        assert_eq!(a.unwritten(), None);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn the_reserve_is_a_thirty_second_of_the_disk_within_bounds() {
        assert_eq!(reserve_bytes(0), 256 << 10);
        assert_eq!(reserve_bytes(16 << 20), 512 << 10);
        assert_eq!(reserve_bytes(1 << 30), 32 << 20);
        assert_eq!(reserve_bytes(1 << 40), 64 << 20);
    }
}
