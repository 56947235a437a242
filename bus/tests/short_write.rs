//! A write the kernel cuts short leaves no half line: the appender cuts the file back to its
//! last whole line and counts the lines as lost.
//!
//! A file size limit (`RLIMIT_FSIZE`) makes the kernel do for real what a disk does as it fills
//! up: a write that crosses the limit writes the bytes below it and returns short, the next one
//! fails (EFBIG). The limit holds for this whole test process, so this file has one test of
//! its own and writes nothing else.

use bus::appender::{LineAppender, Outcome, Unit};

#[test]
fn a_write_cut_short_by_the_kernel_leaves_only_whole_lines_and_counts_the_rest() {
    // Removed when dropped, also while a failing assertion unwinds.
    let dir = tempfile::Builder::new()
        .prefix("ckbot-short-write-")
        .tempdir()
        .unwrap();
    let path = dir.path().join("can0.log");
    let line = "(1700000000.000000) can0 712#05\n";
    let mut a = LineAppender::open(&path, Unit::Frames).with_retry(std::time::Duration::ZERO);
    assert_eq!(a.append(line.as_bytes(), 1), Outcome::Written);
    // Room for one and a half lines more.
    let limit = (line.len() * 5 / 2) as u64;
    // SAFETY: ignoring SIGXFSZ (else the crossing write kills the process) and lowering this
    // process's own soft limit; both are plain calls on this process.
    unsafe {
        libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
        let mut rl: libc::rlimit = std::mem::zeroed();
        assert_eq!(libc::getrlimit(libc::RLIMIT_FSIZE, &mut rl), 0);
        rl.rlim_cur = limit;
        assert_eq!(libc::setrlimit(libc::RLIMIT_FSIZE, &rl), 0);
    }
    let two = line.repeat(2);
    assert_eq!(a.append(two.as_bytes(), 2), Outcome::Lost { started: true });
    let text = std::fs::read_to_string(&path).unwrap();
    assert_eq!(text, line, "the half line the short write left is cut off");
    // One whole line still fits below the limit: written again, the loss is reported.
    match a.append(line.as_bytes(), 1) {
        Outcome::Resumed { lost: 2, error } => assert!(error.contains("too large"), "{error}"),
        other => panic!("expected a resumption after 2 lost, got {other:?}"),
    }
    assert_eq!(std::fs::read_to_string(&path).unwrap(), line.repeat(2));
    let u = a.unwritten().unwrap();
    assert_eq!((u.lost, u.writing), (2, true));
    // The limit would stop the temp folder's removal from writing nothing it needs; lift it.
    // SAFETY: raising this process's own soft limit back to its hard limit.
    unsafe {
        let mut rl: libc::rlimit = std::mem::zeroed();
        libc::getrlimit(libc::RLIMIT_FSIZE, &mut rl);
        rl.rlim_cur = rl.rlim_max;
        libc::setrlimit(libc::RLIMIT_FSIZE, &rl);
    }
}
