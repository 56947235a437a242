//! The one event loop every process shell runs.
//!
//! A shell is the thin I/O layer around a sans-IO state machine. What differs between the wire,
//! the world, a module and a submodule controller is only which channels it drains into its
//! state machine and how it carries out the outputs ([`Shell::step`]); everything else is here,
//! once: the WaitSet with one notification per input channel, a `timerfd` armed at the state
//! machine's next deadline, the power-on barrier, the stats file (rewritten in place about every
//! second, on wake-ups that happen anyway), and a clean stop on SIGTERM/SIGINT.
//!
//! A stats file that cannot be written (a full disk) costs that rewrite, never the process:
//! the previous file stays whole, the next interval tries again, and the first file that gets
//! written says how many rewrites were lost, next to what the log and the shell's own recording
//! lost ([`ProcessStats::unwritten`]).
//!
//! Blocking, never spinning: the loop sleeps until a notification, the deadline or (when
//! nothing woke it for 1.5 s) the stats file's turn, then runs one step at the sim time it woke
//! at.

use std::time::{Duration, Instant};

use bus::SimTime;
use bus::appender::{Unit, Unwritten};
use bus::stats::ProcessStats;

use crate::clock::SimClock;
use crate::context::Context;
use crate::transport::{self, DeadlineTimer, Receiver, Woken};

/// The stats file is rewritten at the first wake-up at least this long after the last write
/// (a heartbeat, a frame: at speed 1 an idle module wakes for its own heartbeat every second),
/// so a rewrite costs no wake-up of its own ...
const STATS_EVERY: Duration = Duration::from_millis(750);
/// ... and the loop wakes for one only when none came for this long.
const STATS_LATEST: Duration = Duration::from_millis(1500);
/// The WaitSet timeout is only a backstop behind the `timerfd`: a little past the deadline,
/// and at most a second when nothing is due.
const BACKSTOP_SLACK: Duration = Duration::from_millis(2);
const IDLE_BACKSTOP: Duration = Duration::from_secs(1);
/// How long (sim time) a shell sleeps at most without a wake-up in which its quiet channels
/// are looked at: a wake-up iceoryx2 lost is found at the next wake-up of the process
/// ([`crate::transport::Receiver::drain`]), and this bounds how late that is for a process
/// that may sleep long (the wire between frames, the world). A quarter heartbeat period, as
/// the wire's deferral of lazy frames: well inside the 2.5 periods after which peers count
/// a silent node dead.
pub const QUIET_LOOK_EVERY_US: u64 = bus::catalog::timing::HEARTBEAT_PERIOD_US / 4;

/// One actor's shell: its channels in, its state machine, its channels out.
pub trait Shell {
    /// The receiving ends the loop sleeps on. They live outside the shell because the WaitSet
    /// borrows their listeners for the whole loop while a step needs the shell mutably.
    type Inputs;

    /// The receivers of `inputs` whose notifications wake the loop.
    fn receivers(inputs: &Self::Inputs) -> Vec<&Receiver>;

    /// Listeners that wake the loop beside the receivers' (event services the shell has no
    /// subscriber on: a host's bridge sleeps on every channel of its host). Most have none.
    fn listeners(
        _inputs: &Self::Inputs,
    ) -> Vec<&iceoryx2::port::listener::Listener<iceoryx2::prelude::ipc::Service>> {
        Vec::new()
    }

    /// Which of [`Shell::listeners`] woke the last wait (in their order), before the step.
    fn listeners_fired(&mut self, _inputs: &Self::Inputs, _fired: &[bool]) {}

    /// When the state machine must run next if nothing arrives (`None`: only an input wakes it).
    fn next_deadline(&self) -> Option<SimTime>;

    /// The longest sleep (sim microseconds) after which the loop wakes to look at its quiet
    /// channels even with nothing due ([`QUIET_LOOK_EVERY_US`]); `None` for a shell whose own
    /// deadlines come that often anyway.
    fn quiet_look_every(&self) -> Option<u64> {
        Some(QUIET_LOOK_EVERY_US)
    }

    /// A wall-time bound on the sleep besides the deadline (the wire's deferred wake-up of its
    /// nodes). Most shells have none.
    fn wall_wake(&self) -> Option<Duration> {
        None
    }

    /// One step at `now`: decode what `inputs` hold into the state machine's inputs, `handle`
    /// them, encode and send the outputs (acknowledgements of control samples among them).
    /// Returns true when the stats file must be written at once (a change the views show).
    fn step(
        &mut self,
        now: SimTime,
        clock: &SimClock,
        inputs: &Self::Inputs,
    ) -> anyhow::Result<bool>;

    /// Fills the stats file: the common counters and the role's own part (the loop sets name
    /// and pid).
    fn fill_stats(&self, stats: &mut ProcessStats, now: SimTime, inputs: &Self::Inputs);

    /// Called once when the run's clock has arrived, before the first step (the "up" log line,
    /// stamped with the sim time the process starts at).
    fn started(&self) {}

    /// Called once after the loop, after the last stats write (flush a recording, log "down").
    fn finish(&mut self) -> anyhow::Result<()> {
        Ok(())
    }

    /// Files of the shell's own this process could not write all of (the wire's recording).
    fn unwritten(&self) -> Vec<Unwritten> {
        Vec::new()
    }
}

/// The stats file's own failed rewrites.
struct StatsWrites {
    path: String,
    failed: u64,
    error: String,
    failing: bool,
}

impl StatsWrites {
    fn record(&mut self, written: std::io::Result<()>) {
        match written {
            Ok(()) => self.failing = false,
            Err(e) => {
                if !self.failing {
                    tracing::warn!(path = %self.path, error = %e, "stats file not written; the previous one stays, retried every second");
                }
                self.failing = true;
                self.failed += 1;
                self.error = e.to_string();
            }
        }
    }

    fn unwritten(&self) -> Option<Unwritten> {
        (self.failed > 0).then(|| Unwritten {
            path: self.path.clone(),
            unit: Unit::StatsWrites,
            lost: self.failed,
            error: self.error.clone(),
            writing: !self.failing,
        })
    }
}

/// Fills the whole stats file: the role's part, then what could not be written.
fn fill<S: Shell>(
    shell: &S,
    stats: &mut ProcessStats,
    now: SimTime,
    inputs: &S::Inputs,
    writes: &StatsWrites,
) {
    shell.fill_stats(stats, now, inputs);
    stats.unwritten = shell.unwritten();
    stats.unwritten.extend(crate::context::log_unwritten());
    stats.unwritten.extend(writes.unwritten());
}

/// Runs `shell` until SIGTERM/SIGINT: attaches the listeners of `inputs`, passes the power-on
/// barrier (the launcher's clock arrives in `ctx`), then wakes, steps and writes stats until
/// told to stop.
pub fn run<S: Shell>(ctx: &mut Context, inputs: S::Inputs, mut shell: S) -> anyhow::Result<()> {
    let ws = |e: &dyn std::fmt::Debug| anyhow::anyhow!("waitset: {e:?}");
    let waitset = transport::create_waitset()?;
    // The state machine's deadlines (60 Hz servo ticks, heartbeats, the end of a frame on the
    // bus) wake the loop through a timerfd at their exact monotonic time: the WaitSet's own
    // timeout counts whole milliseconds.
    let timer = DeadlineTimer::new()?;
    let receivers = S::receivers(&inputs);
    let mut guards = Vec::new();
    for r in &receivers {
        guards.push(
            waitset
                .attach_notification(r.listener())
                .map_err(|e| ws(&e))?,
        );
    }
    let listeners = S::listeners(&inputs);
    for l in &listeners {
        guards.push(waitset.attach_notification(*l).map_err(|e| ws(&e))?);
    }
    // Last: the timer, so `fired[i]` of a receiver is `fired[i]` of its guard.
    guards.push(waitset.attach_notification(&timer).map_err(|e| ws(&e))?);
    let timer_slot = receivers.len() + listeners.len();
    let mut fired = vec![false; guards.len()];
    // The deadline the timer is armed at: re-armed only when it changes (one syscall less a
    // wake-up), and always after it fired.
    let mut armed: Option<u64> = None;
    // The timer fired and was not set again since.
    let mut expired = false;
    ctx.ready_and_await_clock()?;
    // After the start-up (which is CPU work, not deadlines): from here on every wake-up is a
    // short step due at a deadline, so ask for the short slice that lets it preempt sooner.
    if let Err(e) = crate::sched::request_short_slice() {
        tracing::debug!(error = %e, "no short scheduler slice; the default one stays");
    }
    shell.started();
    let clock = ctx.clock;
    let stats_path = ctx.stats_path();
    let mut stats_file = bus::stats::StatsWriter::new(&stats_path);
    let mut stats = ProcessStats {
        name: ctx.name.clone(),
        pid: std::process::id(),
        ..Default::default()
    };
    let mut last_stats = Instant::now();
    let mut writes = StatsWrites {
        path: stats_path.display().to_string(),
        failed: 0,
        error: String::new(),
        failing: false,
    };
    // The sim time of the last step, from which the next look at quiet channels is due.
    let mut last_step = clock.now();
    loop {
        let deadline = match shell.quiet_look_every() {
            Some(every) => {
                let look = last_step.plus_us(every);
                Some(shell.next_deadline().map_or(look, |d| d.min(look)))
            }
            None => shell.next_deadline(),
        };
        let mut timeout = match deadline {
            Some(t) => {
                let at = clock.mono_ns_at(t);
                if armed != Some(at) {
                    timer.arm_at(at);
                    armed = Some(at);
                }
                clock.wall_until(t) + BACKSTOP_SLACK
            }
            None => {
                if armed.take().is_some() || expired {
                    timer.disarm();
                }
                IDLE_BACKSTOP
            }
        };
        expired = false;
        if let Some(wake) = shell.wall_wake() {
            timeout = timeout.min(wake);
        }
        timeout = timeout.min(STATS_LATEST.saturating_sub(last_stats.elapsed()));
        if let Woken::Stop = transport::wait_once(&waitset, &guards, &mut fired, timeout)? {
            break;
        }
        for (r, f) in receivers.iter().zip(&fired) {
            r.set_woken(*f);
        }
        if !listeners.is_empty() {
            shell.listeners_fired(&inputs, &fired[receivers.len()..timer_slot]);
        }
        if fired[timer_slot] {
            // A one-shot timer that fired stays readable until read or set again. It is always
            // set again before the next wait (armed at the next deadline, or disarmed), and
            // setting a timerfd resets its count of expiries: no read needed, one syscall less
            // a wake-up (`DeadlineTimer`'s test holds the kernel to that).
            armed = None;
            expired = true;
        }
        let now = clock.now();
        last_step = now;
        let changed = shell.step(now, &clock, &inputs)?;
        if changed || last_stats.elapsed() >= STATS_EVERY {
            last_stats = Instant::now();
            fill(&shell, &mut stats, now, &inputs, &writes);
            // A lost write is retried at the next interval; the run goes on.
            writes.record(stats_file.write(&stats));
        }
    }
    fill(&shell, &mut stats, clock.now(), &inputs, &writes);
    writes.record(stats_file.write(&stats));
    drop(guards);
    shell.finish()
}
