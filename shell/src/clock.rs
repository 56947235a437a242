//! The shared simulated clock: how a process reads sim time off the machine's monotonic clock.
//!
//! The launcher picks one instant (CLOCK_MONOTONIC, which every process on the machine shares)
//! as sim time zero and one speed factor, and hands both to every process. Sim time is then
//! `(monotonic_now - epoch) * speed`, identical in every process without any messages. The
//! dissertation's constants (1 Hz heartbeat, 60 Hz servo, ...) are all in sim time. The Unix wall time
//! of sim zero is carried too, so recordings can be stamped with absolute times.

use serde::{Deserialize, Serialize};
use std::time::Duration;

use bus::SimTime;

/// The parameters every process needs to agree on sim time.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SimClock {
    /// CLOCK_MONOTONIC nanoseconds at sim time zero.
    pub epoch_mono_ns: u64,
    /// Unix time in microseconds at sim time zero (for absolute timestamps in recordings).
    pub epoch_unix_us: u64,
    /// Sim seconds per wall second.
    pub speed: f64,
}

/// Nanoseconds on CLOCK_MONOTONIC, the clock every process on this machine shares.
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes into the timespec we own; CLOCK_MONOTONIC always exists.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

fn unix_us() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_micros() as u64)
        .unwrap_or(0)
}

impl SimClock {
    /// A clock whose sim zero is `lead` of wall time from now, at `speed`.
    pub fn starting_in(lead: Duration, speed: f64) -> Self {
        let lead_ns = lead.as_nanos() as u64;
        SimClock {
            epoch_mono_ns: monotonic_ns() + lead_ns,
            epoch_unix_us: unix_us() + lead_ns / 1000,
            speed,
        }
    }

    /// This clock as another machine reads it: the same sim zero, found from its Unix time
    /// (`epoch_unix_us`, CLOCK_REALTIME) on this machine's monotonic clock. A process of a
    /// run across hosts does this once when it gets the clock; from then on sim time runs on
    /// its own CLOCK_MONOTONIC (no jumps when NTP steps the wall clock), and the hosts agree
    /// on sim time as far as their wall clocks agree (NTP, or PTP for tighter).
    pub fn localized(self) -> SimClock {
        let unix_now_ns = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos() as i128)
            .unwrap_or(0);
        let mono_now_ns = monotonic_ns() as i128;
        let epoch_mono = mono_now_ns + (self.epoch_unix_us as i128 * 1000 - unix_now_ns);
        SimClock {
            epoch_mono_ns: epoch_mono.clamp(0, u64::MAX as i128) as u64,
            ..self
        }
    }

    /// Current sim time (zero before the epoch).
    pub fn now(&self) -> SimTime {
        let wall = monotonic_ns().saturating_sub(self.epoch_mono_ns);
        SimTime((wall as f64 * self.speed / 1000.0) as u64)
    }

    /// Wall time to wait from now until sim time `t` (zero if already past).
    pub fn wall_until(&self, t: SimTime) -> Duration {
        let target_ns = self.epoch_mono_ns as f64 + t.0 as f64 * 1000.0 / self.speed;
        let now = monotonic_ns() as f64;
        if target_ns <= now {
            Duration::ZERO
        } else {
            Duration::from_nanos((target_ns - now).min(u64::MAX as f64 / 2.0) as u64)
        }
    }

    /// CLOCK_MONOTONIC nanoseconds at which sim time reaches `t` (for absolute timers).
    pub fn mono_ns_at(&self, t: SimTime) -> u64 {
        self.epoch_mono_ns
            .saturating_add((t.0 as f64 * 1000.0 / self.speed).min(u64::MAX as f64 / 2.0) as u64)
    }

    /// A sim-time span as wall time.
    pub fn wall_span(&self, sim_us: u64) -> Duration {
        Duration::from_nanos((sim_us as f64 * 1000.0 / self.speed) as u64)
    }

    /// Absolute Unix microseconds of sim time `t` (for candump and trace timestamps).
    pub fn unix_us_at(&self, t: SimTime) -> u64 {
        self.epoch_unix_us + t.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sim_time_runs_at_speed() {
        let clock = SimClock::starting_in(Duration::ZERO, 1000.0);
        let a = clock.now();
        let t = clock.now().plus_us(50_000);
        let wait = clock.wall_until(t);
        // 50 ms of sim at 1000x is 50 us of wall.
        assert!(wait <= Duration::from_micros(50));
        assert!(a <= clock.now());
        assert_eq!(clock.wall_span(1_000_000), Duration::from_millis(1));
    }

    #[test]
    fn a_localized_clock_keeps_sim_zero_within_the_wall_clocks_agreement() {
        let clock = SimClock::starting_in(Duration::from_millis(50), 1.0);
        let here = clock.localized();
        // Both were read off this machine's clocks: they agree to the microsecond rounding of
        // the Unix epoch and the few microseconds between the two clock reads.
        let skew = here.epoch_mono_ns.abs_diff(clock.epoch_mono_ns);
        assert!(skew < 1_000_000, "skew {skew} ns");
        assert_eq!(here.epoch_unix_us, clock.epoch_unix_us);
        assert_eq!(here.speed, clock.speed);
    }

    #[test]
    fn before_epoch_is_zero() {
        let clock = SimClock::starting_in(Duration::from_secs(3600), 1.0);
        assert_eq!(clock.now(), SimTime::ZERO);
        assert!(clock.wall_until(SimTime::ZERO) > Duration::from_secs(3500));
    }
}
