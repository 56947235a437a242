//! The one place that sends a POSIX signal to a process of a run.
//!
//! The supervisor kills, pauses and resumes its children; `ckbot top` and the tests signal pids
//! they read from the run folder. Each of those was its own `unsafe { libc::kill(..) }` block;
//! this is the one, with a named signal and the OS error when it fails.

use std::fmt;

/// The signals the runtime sends.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Signal {
    /// SIGKILL: the process ends at once, nothing of it runs (chaos `kill`, `restart`).
    Kill,
    /// SIGTERM: please stop (the launcher ending a run; the shells leave their loop).
    Term,
    /// SIGINT: Ctrl-C (tests stop a launcher the way a user does).
    Interrupt,
    /// SIGHUP: the terminal went away.
    Hangup,
    /// SIGSTOP: the process freezes (chaos `pause`).
    Stop,
    /// SIGCONT: a stopped process runs on (chaos `resume`, `heal`).
    Continue,
}

impl Signal {
    pub fn number(self) -> libc::c_int {
        match self {
            Signal::Kill => libc::SIGKILL,
            Signal::Term => libc::SIGTERM,
            Signal::Interrupt => libc::SIGINT,
            Signal::Hangup => libc::SIGHUP,
            Signal::Stop => libc::SIGSTOP,
            Signal::Continue => libc::SIGCONT,
        }
    }
}

impl Signal {
    /// The signal of number `n`, if it is one the runtime sends (a host's agent takes only
    /// these from its launcher).
    pub fn from_number(n: libc::c_int) -> Option<Signal> {
        [
            Signal::Kill,
            Signal::Term,
            Signal::Interrupt,
            Signal::Hangup,
            Signal::Stop,
            Signal::Continue,
        ]
        .into_iter()
        .find(|s| s.number() == n)
    }
}

/// The signals an action's effect asks for ([`scenarios::action::Signal`]).
impl From<scenarios::action::Signal> for Signal {
    fn from(s: scenarios::action::Signal) -> Self {
        match s {
            scenarios::action::Signal::Kill => Signal::Kill,
            scenarios::action::Signal::Stop => Signal::Stop,
            scenarios::action::Signal::Cont => Signal::Continue,
        }
    }
}

impl fmt::Display for Signal {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Signal::Kill => "SIGKILL",
            Signal::Term => "SIGTERM",
            Signal::Interrupt => "SIGINT",
            Signal::Hangup => "SIGHUP",
            Signal::Stop => "SIGSTOP",
            Signal::Continue => "SIGCONT",
        })
    }
}

/// Sends `signal` to `pid`. An error carries the OS reason (no such process, not permitted).
pub fn send(pid: u32, signal: Signal) -> std::io::Result<()> {
    let pid = libc::pid_t::try_from(pid).map_err(|_| {
        std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            format!("pid {pid} is out of range"),
        )
    })?;
    if pid <= 0 {
        // kill(0, ..) and kill(-1, ..) would signal a whole process group or every process.
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            "refusing to signal pid 0",
        ));
    }
    // SAFETY: kill(2) with a positive pid only delivers a signal; it touches no memory of ours.
    if unsafe { libc::kill(pid, signal.number()) } == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

/// Makes the process `cmd` starts die (SIGKILL) when this one does (`PR_SET_PDEATHSIG`): no
/// child outlives a SIGKILLed launcher or host agent.
pub fn dies_with_this_process(cmd: &mut std::process::Command) {
    use std::os::unix::process::CommandExt;
    // SAFETY: the hook runs in the child between fork and exec and only calls prctl, which is
    // async-signal-safe.
    unsafe {
        cmd.pre_exec(|| {
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
            Ok(())
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_child_is_stopped_continued_and_killed_and_a_gone_pid_is_an_error() {
        let mut child = std::process::Command::new("sleep")
            .arg("30")
            .spawn()
            .expect("sleep");
        let pid = child.id();
        send(pid, Signal::Stop).expect("stop");
        send(pid, Signal::Continue).expect("cont");
        send(pid, Signal::Kill).expect("kill");
        let status = child.wait().expect("wait");
        use std::os::unix::process::ExitStatusExt;
        assert_eq!(status.signal(), Some(libc::SIGKILL));
        // Reaped: the pid no longer names a process of ours.
        assert!(send(pid, Signal::Term).is_err());
        assert!(send(0, Signal::Kill).is_err());
    }

    #[test]
    fn a_signal_number_names_a_signal_only_if_the_runtime_sends_it() {
        assert_eq!(Signal::from_number(libc::SIGSTOP), Some(Signal::Stop));
        assert_eq!(Signal::from_number(libc::SIGKILL), Some(Signal::Kill));
        assert_eq!(Signal::from_number(libc::SIGSEGV), None);
        assert_eq!(Signal::from_number(0), None);
    }
}
