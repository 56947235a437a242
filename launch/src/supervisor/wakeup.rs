//! What the launcher sleeps on between the things it has to do.
//!
//! The run loop used to sleep 20 ms and look at everything again: 50 wake-ups a second, most
//! of the idle quadruped's CPU (0.70 % of a core of its 0.91 %). Now it blocks in `poll(2)`
//! until one of these can have changed, or until the next thing due (a timeline entry, a
//! supervisor restart, the next stats poll, the run's end; [`Wakeup::wait`]'s timeout):
//!
//! - a signal: SIGCHLD (a child ended: reap it), SIGINT, SIGTERM, SIGHUP (stop). Their
//!   handlers write one byte into a non-blocking self-pipe (the classic self-pipe trick; a
//!   handler may only call async-signal-safe functions, and `write(2)` is one);
//! - a request: `ckbot chaos` and `ckbot top` rename a file into `<run>/requests/`, which an
//!   inotify watch reports (IN_MOVED_TO; IN_CLOSE_WRITE for a tool that writes in place).
//!
//! A wake-up that was lost anyway (the pipe full, inotify unavailable) costs at most
//! [`MAX_SLEEP`]: the loop never sleeps longer than that.

use std::os::fd::{AsRawFd, FromRawFd, OwnedFd, RawFd};
use std::path::Path;
use std::sync::OnceLock;
use std::time::Duration;

/// The longest the loop sleeps, whatever it waits for: a lost wake-up is late by this much.
pub(super) const MAX_SLEEP: Duration = Duration::from_secs(1);

/// The self-pipe: (read end, write end). One per process, as signal handlers are.
static SELF_PIPE: OnceLock<(OwnedFd, OwnedFd)> = OnceLock::new();

/// Wakes the run loop (from a signal handler or anywhere else).
pub(super) fn poke() {
    if let Some((_, w)) = SELF_PIPE.get() {
        let byte = 1u8;
        // SAFETY: write(2) on our own non-blocking pipe is async-signal-safe; a full pipe
        // (EAGAIN) means a wake-up is pending anyway.
        unsafe {
            libc::write(w.as_raw_fd(), (&byte as *const u8).cast(), 1);
        }
    }
}

extern "C" fn on_child_ended(_sig: libc::c_int) {
    poke();
}

fn self_pipe() -> std::io::Result<&'static (OwnedFd, OwnedFd)> {
    if let Some(p) = SELF_PIPE.get() {
        return Ok(p);
    }
    let mut fds = [0 as RawFd; 2];
    // SAFETY: pipe2 writes two new descriptors into `fds`; CLOEXEC keeps them out of children.
    if unsafe { libc::pipe2(fds.as_mut_ptr(), libc::O_NONBLOCK | libc::O_CLOEXEC) } != 0 {
        return Err(std::io::Error::last_os_error());
    }
    // SAFETY: both descriptors were just created and are owned by nobody else.
    let pair = unsafe { (OwnedFd::from_raw_fd(fds[0]), OwnedFd::from_raw_fd(fds[1])) };
    // Another thread may have won the race: its pipe stays, ours closes.
    let _ = SELF_PIPE.set(pair);
    Ok(SELF_PIPE.get().expect("set above"))
}

/// The launcher's sleep: the self-pipe and, when it could be set up, the requests watch.
pub(super) struct Wakeup {
    inotify: Option<OwnedFd>,
}

impl Wakeup {
    /// Sets up the self-pipe, the SIGCHLD handler and a watch on `requests_dir` (created if
    /// missing). Failing to watch is not fatal: requests are then seen within [`MAX_SLEEP`].
    pub(super) fn new(requests_dir: &Path) -> std::io::Result<Self> {
        self_pipe()?;
        // SAFETY: the handler only writes to the self-pipe. SA_NOCLDSTOP: a child paused by
        // chaos (SIGSTOP) is not news; SA_RESTART: other blocking calls are not interrupted.
        unsafe {
            let mut sa: libc::sigaction = std::mem::zeroed();
            sa.sa_sigaction = on_child_ended as *const () as libc::sighandler_t;
            sa.sa_flags = libc::SA_RESTART | libc::SA_NOCLDSTOP;
            libc::sigemptyset(&mut sa.sa_mask);
            if libc::sigaction(libc::SIGCHLD, &sa, std::ptr::null_mut()) != 0 {
                return Err(std::io::Error::last_os_error());
            }
        }
        let inotify = match watch(requests_dir) {
            Ok(fd) => Some(fd),
            Err(e) => {
                tracing::warn!(dir = %requests_dir.display(), error = %e, "requests are not watched; they are looked for every second");
                None
            }
        };
        Ok(Wakeup { inotify })
    }

    /// Sleeps until a signal, a request or `timeout` (at most [`MAX_SLEEP`]), then empties
    /// what woke it and says what that was.
    pub(super) fn wait(&self, timeout: Duration) -> Woke {
        let mut woke = Woke::default();
        let Some((pipe, _)) = SELF_PIPE.get() else {
            std::thread::sleep(timeout.min(MAX_SLEEP));
            return woke;
        };
        let mut fds = vec![libc::pollfd {
            fd: pipe.as_raw_fd(),
            events: libc::POLLIN,
            revents: 0,
        }];
        if let Some(i) = &self.inotify {
            fds.push(libc::pollfd {
                fd: i.as_raw_fd(),
                events: libc::POLLIN,
                revents: 0,
            });
        }
        // Rounded up, so a deadline 0.4 ms away is not a busy 0 ms poll.
        let ms = timeout.min(MAX_SLEEP).as_micros().div_ceil(1000) as libc::c_int;
        // SAFETY: `fds` is a valid array of `fds.len()` pollfd structs.
        let n = unsafe { libc::poll(fds.as_mut_ptr(), fds.len() as libc::nfds_t, ms) };
        if n <= 0 {
            // 0: the timeout; -1: EINTR (a signal whose byte is in the pipe: read next time).
            woke.signal = n < 0;
            return woke;
        }
        for (i, f) in fds.iter().enumerate() {
            if f.revents != 0 {
                drain(f.fd);
                if i == 0 {
                    woke.signal = true;
                } else {
                    woke.request = true;
                }
            }
        }
        woke
    }
}

/// What ended a [`Wakeup::wait`] (neither: the timeout).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub(super) struct Woke {
    /// A signal (a child ended, a stop was asked).
    pub(super) signal: bool,
    /// A file arrived in the requests folder.
    pub(super) request: bool,
}

/// An inotify descriptor watching `dir` for files moved or written into it.
fn watch(dir: &Path) -> std::io::Result<OwnedFd> {
    use std::os::unix::ffi::OsStrExt;
    std::fs::create_dir_all(dir)?;
    // SAFETY: inotify_init1 returns a new descriptor or -1.
    let fd = unsafe { libc::inotify_init1(libc::IN_NONBLOCK | libc::IN_CLOEXEC) };
    if fd < 0 {
        return Err(std::io::Error::last_os_error());
    }
    // SAFETY: fd was just created.
    let owned = unsafe { OwnedFd::from_raw_fd(fd) };
    let path = std::ffi::CString::new(dir.as_os_str().as_bytes())
        .map_err(|e| std::io::Error::new(std::io::ErrorKind::InvalidInput, e))?;
    // SAFETY: a valid descriptor and a NUL-terminated path.
    let wd = unsafe {
        libc::inotify_add_watch(
            owned.as_raw_fd(),
            path.as_ptr(),
            libc::IN_MOVED_TO | libc::IN_CLOSE_WRITE,
        )
    };
    if wd < 0 {
        return Err(std::io::Error::last_os_error());
    }
    Ok(owned)
}

/// Reads a non-blocking descriptor empty (pipe bytes, inotify events: only the wake counts).
fn drain(fd: RawFd) {
    let mut buf = [0u8; 4096];
    // SAFETY: reads into a local buffer of its length; stops at EAGAIN or EOF.
    while unsafe { libc::read(fd, buf.as_mut_ptr().cast(), buf.len()) } > 0 {}
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Instant;

    #[test]
    fn a_request_renamed_into_the_folder_wakes_the_sleep_and_a_quiet_folder_does_not() {
        let dir = std::env::temp_dir().join(format!("ckbot-wakeup-{}", std::process::id()));
        let requests = dir.join("requests");
        let w = Wakeup::new(&requests).expect("wakeup");
        assert!(w.inotify.is_some(), "inotify works on this machine");
        // (Other tests' children may end meanwhile: a signal wake-up, never a request.)
        assert!(
            !w.wait(Duration::from_millis(50)).request,
            "nothing arrived"
        );
        let tmp = dir.join("r.tmp");
        std::fs::write(&tmp, b"{}").unwrap();
        std::fs::rename(&tmp, requests.join("r.json")).unwrap();
        let deadline = Instant::now() + Duration::from_secs(5);
        let mut seen = false;
        while !seen && Instant::now() < deadline {
            seen = w.wait(Duration::from_secs(1)).request;
        }
        assert!(seen, "the rename woke it");
        // Emptied: the next wait is not woken by it again.
        assert!(!w.wait(Duration::from_millis(10)).request);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_child_ending_wakes_the_sleep() {
        let dir = std::env::temp_dir().join(format!("ckbot-wakeup-child-{}", std::process::id()));
        let w = Wakeup::new(&dir.join("requests")).expect("wakeup");
        let mut child = std::process::Command::new("true").spawn().expect("true");
        let woke = (0..50).any(|_| w.wait(Duration::from_millis(100)).signal);
        child.wait().unwrap();
        assert!(woke, "SIGCHLD woke the sleep within 5 s");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
