//! The servo model: a goal in centidegrees (clamped to +-9000) approached at a limited rate,
//! updated at 60 Hz like the CKBot's PWM.

use bus::catalog::timing::SERVO_LIMIT_CENTIDEG;

/// Hobby servos of the CKBot class turn about 60 degrees in 0.2 s: 300 deg/s.
pub const MAX_RATE_CENTIDEG_PER_S: i64 = 30_000;

#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Servo {
    position: i16,
    goal: i16,
}

impl Servo {
    pub fn position(&self) -> i16 {
        self.position
    }
    pub fn goal(&self) -> i16 {
        self.goal
    }

    /// Sets the goal, clamped to the servo's range; returns the goal actually used.
    pub fn set_goal(&mut self, centideg: i16) -> i16 {
        self.goal = centideg.clamp(-SERVO_LIMIT_CENTIDEG, SERVO_LIMIT_CENTIDEG);
        self.goal
    }

    /// Moves toward the goal for `elapsed_us`; returns whether the position changed.
    pub fn step(&mut self, elapsed_us: u64) -> bool {
        let max_step = (MAX_RATE_CENTIDEG_PER_S * elapsed_us as i64 / 1_000_000).max(1);
        let delta = (self.goal as i64 - self.position as i64).clamp(-max_step, max_step);
        self.position = (self.position as i64 + delta) as i16;
        delta != 0
    }
}
