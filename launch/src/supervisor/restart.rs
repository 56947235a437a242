//! The supervisor's restart decision for one child, as a small pure state machine.
//!
//! Erlang/OTP's shape: a restart type per child (`never`, `on-failure`, `always`) and a restart
//! intensity (at most `max_restarts` supervisor restarts of one child within `window_s` sim
//! seconds; one more and the run fails), with exponential backoff between restarts. The
//! launcher feeds it what happened to the child (it ended, the operator killed it on purpose,
//! someone asked for an explicit restart) and the sim time; it answers what to do. No clock,
//! no process handling: the supervisor carries the answer out.

use scenarios::{RestartPolicy, Supervision};

/// How a child ended, as far as the restart decision cares.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Ending {
    /// Exit code 0: it stopped by itself (a clean end is not a failure).
    Clean,
    /// A non-zero exit or a signal nobody in the run asked for (crash, OOM kill).
    Failure,
}

/// What the supervisor must do after a child ended.
#[derive(Clone, Debug, PartialEq)]
pub enum Verdict {
    /// Leave it down (its policy says so, or it was killed on purpose, or the run is ending).
    StayDown,
    /// Start it again at sim time `at`, after `backoff_s` of backoff.
    RestartAt { at: f64, backoff_s: f64 },
    /// The restart intensity is exceeded: the run fails with this reason.
    GiveUp {
        /// Ends counted in the window, this one included.
        ends_in_window: usize,
        window_s: f64,
        max_restarts: u32,
    },
}

/// The restart state of one child.
#[derive(Clone, Debug)]
pub struct RestartState {
    policy: RestartPolicy,
    /// Killed on purpose (timeline `kill`, `ckbot chaos kill`, `top`'s `k`): `on-failure`
    /// leaves it down until an explicit restart.
    held: bool,
    /// Sim time of the pending supervisor restart (backoff running).
    restart_at: Option<f64>,
    /// Sim times of the supervisor's own restarts (the restart intensity counts these).
    restart_log: Vec<f64>,
    /// Every start after the first: supervisor restarts and explicit ones.
    restarts: u32,
}

impl RestartState {
    pub fn new(policy: RestartPolicy) -> Self {
        RestartState {
            policy,
            held: false,
            restart_at: None,
            restart_log: Vec::new(),
            restarts: 0,
        }
    }

    pub fn policy(&self) -> RestartPolicy {
        self.policy
    }

    /// Every restart of this child so far (supervisor and explicit).
    pub fn restarts(&self) -> u32 {
        self.restarts
    }

    /// Whether it waits for a supervisor restart (backoff running).
    pub fn restart_pending(&self) -> bool {
        self.restart_at.is_some()
    }

    /// Whether it was killed on purpose and is held down.
    pub fn held(&self) -> bool {
        self.held
    }

    /// The operator killed it on purpose, now: `always` still restarts it after the base
    /// backoff; `on-failure` and `never` hold it down.
    pub fn killed_on_purpose(&mut self, now: f64, sv: &Supervision) -> Verdict {
        self.held = true;
        self.restart_at = None;
        if self.policy == RestartPolicy::Always {
            let at = now + sv.backoff_s;
            self.restart_at = Some(at);
            Verdict::RestartAt {
                at,
                backoff_s: sv.backoff_s,
            }
        } else {
            Verdict::StayDown
        }
    }

    /// It ended by itself (the supervisor saw the exit), at sim time `now`. `stopping`: the
    /// run is ending, nothing restarts.
    pub fn ended(&mut self, now: f64, how: Ending, stopping: bool, sv: &Supervision) -> Verdict {
        let wanted = !stopping
            && match self.policy {
                RestartPolicy::Never => false,
                RestartPolicy::OnFailure => how == Ending::Failure && !self.held,
                RestartPolicy::Always => true,
            };
        if !wanted {
            return Verdict::StayDown;
        }
        self.restart_log.retain(|t| now - t < sv.window_s);
        if self.restart_log.len() as u32 >= sv.max_restarts {
            return Verdict::GiveUp {
                ends_in_window: self.restart_log.len() + 1,
                window_s: sv.window_s,
                max_restarts: sv.max_restarts,
            };
        }
        // Exponential backoff: base, 2x, 4x ... capped.
        let backoff_s =
            (sv.backoff_s * 2f64.powi(self.restart_log.len() as i32)).min(sv.backoff_max_s);
        let at = now + backoff_s;
        self.restart_at = Some(at);
        Verdict::RestartAt { at, backoff_s }
    }

    /// When the pending supervisor restart is due (sim seconds), if one is.
    pub fn restart_at(&self) -> Option<f64> {
        self.restart_at
    }

    /// Whether a supervisor restart is due at `now`.
    pub fn due(&self, now: f64) -> bool {
        self.restart_at.is_some_and(|t| t <= now)
    }

    /// The supervisor restarted it at `now` (counted in the intensity).
    pub fn restarted_by_supervisor(&mut self, now: f64) {
        self.restart_at = None;
        self.restarts += 1;
        self.restart_log.push(now);
    }

    /// Someone asked for an explicit restart (timeline, `ckbot chaos restart`, `top`'s `r`):
    /// it runs again whatever its policy, is no longer held, and the restart intensity does not
    /// count it (the operator asked; it is not the child failing).
    pub fn restarted_on_request(&mut self) {
        self.held = false;
        self.restart_at = None;
        self.restarts += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sv() -> Supervision {
        Supervision {
            max_restarts: 3,
            window_s: 10.0,
            backoff_s: 0.1,
            backoff_max_s: 0.3,
            ..Supervision::default()
        }
    }

    #[test]
    fn on_failure_restarts_a_crash_with_doubling_backoff_up_to_the_cap() {
        let mut s = RestartState::new(RestartPolicy::OnFailure);
        let mut backoffs = Vec::new();
        let mut now = 0.0;
        for _ in 0..3 {
            match s.ended(now, Ending::Failure, false, &sv()) {
                Verdict::RestartAt { at, backoff_s } => {
                    backoffs.push(backoff_s);
                    assert!(!s.due(at - 0.01) && s.due(at));
                    s.restarted_by_supervisor(at);
                    now = at + 1.0;
                }
                other => panic!("expected a restart, got {other:?}"),
            }
        }
        assert_eq!(backoffs, vec![0.1, 0.2, 0.3]);
        assert_eq!(s.restarts(), 3);
    }

    #[test]
    fn a_clean_exit_is_not_restarted_by_on_failure_but_is_by_always() {
        let mut s = RestartState::new(RestartPolicy::OnFailure);
        assert_eq!(s.ended(1.0, Ending::Clean, false, &sv()), Verdict::StayDown);
        let mut a = RestartState::new(RestartPolicy::Always);
        assert!(matches!(
            a.ended(1.0, Ending::Clean, false, &sv()),
            Verdict::RestartAt { .. }
        ));
        let mut n = RestartState::new(RestartPolicy::Never);
        assert_eq!(
            n.ended(1.0, Ending::Failure, false, &sv()),
            Verdict::StayDown
        );
    }

    #[test]
    fn the_fourth_end_within_the_window_exceeds_the_intensity_and_an_old_one_ages_out() {
        let mut s = RestartState::new(RestartPolicy::OnFailure);
        for t in [0.0, 1.0, 2.0] {
            assert!(matches!(
                s.ended(t, Ending::Failure, false, &sv()),
                Verdict::RestartAt { .. }
            ));
            s.restarted_by_supervisor(t + 0.5);
        }
        assert_eq!(
            s.ended(3.0, Ending::Failure, false, &sv()),
            Verdict::GiveUp {
                ends_in_window: 4,
                window_s: 10.0,
                max_restarts: 3
            }
        );
        // Ten seconds after the first restart it has left the window: one more is allowed.
        let mut s2 = s.clone();
        assert!(matches!(
            s2.ended(10.6, Ending::Failure, false, &sv()),
            Verdict::RestartAt { .. }
        ));
    }

    #[test]
    fn a_deliberate_kill_holds_on_failure_down_until_an_explicit_restart() {
        let mut s = RestartState::new(RestartPolicy::OnFailure);
        assert_eq!(s.killed_on_purpose(2.0, &sv()), Verdict::StayDown);
        assert!(s.held());
        // The exit the kill causes is then seen as a signal death: still held.
        assert_eq!(
            s.ended(2.0, Ending::Failure, false, &sv()),
            Verdict::StayDown
        );
        s.restarted_on_request();
        assert!(!s.held());
        assert_eq!(s.restarts(), 1);
        // Explicit restarts do not count in the intensity: three crashes still restart.
        for t in [3.0, 4.0, 5.0] {
            assert!(matches!(
                s.ended(t, Ending::Failure, false, &sv()),
                Verdict::RestartAt { .. }
            ));
            s.restarted_by_supervisor(t);
        }
    }

    #[test]
    fn always_restarts_even_a_deliberate_kill_after_the_base_backoff() {
        let mut s = RestartState::new(RestartPolicy::Always);
        assert_eq!(
            s.killed_on_purpose(2.0, &sv()),
            Verdict::RestartAt {
                at: 2.1,
                backoff_s: 0.1
            }
        );
        assert!(s.restart_pending());
    }

    #[test]
    fn nothing_restarts_while_the_run_is_stopping() {
        let mut s = RestartState::new(RestartPolicy::Always);
        assert_eq!(
            s.ended(5.0, Ending::Failure, true, &sv()),
            Verdict::StayDown
        );
        assert!(!s.restart_pending());
    }
}
