//! Sim time: the one timeline every actor runs on.
//!
//! A [`SimTime`] is a plain number (microseconds since sim zero). Where it comes from is not this
//! crate's business: the process shells read it off the shared monotonic clock (`shell::SimClock`),
//! the simulation advances it from event to event. The state machines only ever receive it.

use serde::{Deserialize, Serialize};

/// A point in sim time, microseconds since sim zero.
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize,
)]
pub struct SimTime(pub u64);

impl SimTime {
    pub const ZERO: SimTime = SimTime(0);
    pub const MAX: SimTime = SimTime(u64::MAX);

    pub fn from_secs_f64(s: f64) -> Self {
        SimTime((s.max(0.0) * 1e6).round() as u64)
    }
    pub fn from_millis(ms: u64) -> Self {
        SimTime(ms * 1000)
    }
    pub fn as_secs_f64(self) -> f64 {
        self.0 as f64 / 1e6
    }
    pub fn micros(self) -> u64 {
        self.0
    }
    pub fn plus_us(self, us: u64) -> Self {
        SimTime(self.0.saturating_add(us))
    }
    pub fn since(self, earlier: SimTime) -> u64 {
        self.0.saturating_sub(earlier.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn conversions_round_and_saturate() {
        assert_eq!(SimTime::from_secs_f64(1.5), SimTime(1_500_000));
        assert_eq!(SimTime::from_secs_f64(-2.0), SimTime::ZERO);
        assert_eq!(SimTime::from_millis(3).micros(), 3000);
        assert_eq!(SimTime::MAX.plus_us(1), SimTime::MAX);
        assert_eq!(SimTime(5).since(SimTime(9)), 0);
        assert_eq!(SimTime(2_250_000).as_secs_f64(), 2.25);
    }
}
