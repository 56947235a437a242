//! One CKBot module: heartbeat, membership and the servo, as a sans-IO state machine.
//!
//! [`Module`] takes inputs (a CAN frame from the wire, an IR byte from the world, or a timer
//! wake-up) at a sim time and pushes what must happen into an output list. It owns no sockets,
//! clocks or threads: [`process`] is the thin iceoryx2 shell that runs it as an OS process, and a
//! simulation can drive the very same code on virtual time.

pub mod process;
pub mod servo;

use bus::catalog::{Message, node_state, timing};
use bus::membership::{Change, Membership};
use bus::{CanFrame, IrFrame, NodeId, Origin, PortSet, SimTime};

pub use servo::Servo;

/// What a module is told at boot.
#[derive(Clone, Debug)]
pub struct ModuleConfig {
    pub node: NodeId,
    /// Missed heartbeat periods after which a peer counts as dead (2.5 by default).
    pub dead_after_periods: f64,
}

impl ModuleConfig {
    pub fn new(node: NodeId) -> Self {
        ModuleConfig {
            node,
            dead_after_periods: timing::DEAD_AFTER_PERIODS,
        }
    }
}

/// Inputs of the state machine.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Input {
    /// A frame the wire delivered (never our own: the shell filters the echo).
    Can { from: Origin, frame: CanFrame },
    /// An IR byte arrived on one of our ports.
    Ir(IrFrame),
    /// Nothing arrived; a deadline may have passed.
    Timer,
}

/// Things that happen in the module's own world.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Event {
    PeerJoined(NodeId),
    PeerLeft(NodeId),
    CoordinatorChanged {
        from: NodeId,
        to: NodeId,
    },
    ServoGoal(i16),
    IrReceived(IrFrame),
    /// A frame that is not in the catalog (counted, otherwise ignored).
    UnknownFrame(CanFrame),
}

/// Outputs the shell must carry out.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Output {
    Can(CanFrame),
    Ir {
        ports: PortSet,
        byte: u8,
    },
    /// New servo position (centidegrees) after a 60 Hz update.
    Servo(i16),
    Event(Event),
}

/// Counters a module keeps about itself.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct ModuleCounters {
    pub servo_ticks: u64,
    pub servo_ticks_missed: u64,
    pub heartbeats_sent: u64,
    pub unknown_frames: u64,
    pub ir_rx: u64,
    pub coordinator_changes: u64,
}

const SERVO_PERIOD_US: u64 = 1_000_000 / timing::SERVO_HZ;
/// While moving, report the position every this many servo ticks (10 Hz).
const REPORT_EVERY_TICKS: u64 = 6;

pub struct Module {
    config: ModuleConfig,
    membership: Membership,
    servo: Servo,
    booted: bool,
    next_heartbeat: SimTime,
    next_servo: SimTime,
    last_reported: Option<i16>,
    ticks_since_report: u64,
    /// The servo sat at its goal on the last tick: nothing changes until a new goal arrives, so
    /// the 60 Hz tick needs no wake-up (the PWM holds the same pulse). Saves idle CPU.
    servo_resting: bool,
    coordinator: NodeId,
    /// Sim time of the last change of the live set (for "membership agreed" figures).
    pub membership_changed_at: SimTime,
    pub counters: ModuleCounters,
}

impl Module {
    pub fn new(config: ModuleConfig) -> Self {
        let membership = Membership::new(config.node, config.dead_after_periods);
        Module {
            coordinator: config.node,
            membership,
            servo: Servo::default(),
            booted: false,
            next_heartbeat: SimTime::ZERO,
            next_servo: SimTime::ZERO,
            last_reported: None,
            ticks_since_report: 0,
            servo_resting: false,
            membership_changed_at: SimTime::ZERO,
            config,
            counters: ModuleCounters::default(),
        }
    }

    pub fn node(&self) -> NodeId {
        self.config.node
    }
    pub fn live(&self) -> Vec<NodeId> {
        self.membership.live()
    }
    pub fn virtual_id(&self) -> Option<u8> {
        self.membership.virtual_id(self.config.node)
    }
    pub fn coordinator(&self) -> NodeId {
        self.coordinator
    }
    pub fn position(&self) -> i16 {
        self.servo.position()
    }

    /// Advances to `now`, takes one input, pushes what must happen to `out`.
    pub fn handle(&mut self, now: SimTime, input: Input, out: &mut Vec<Output>) {
        if !self.booted {
            // First call: heartbeat at once so peers learn of us, servo ticks from now on.
            self.booted = true;
            self.next_heartbeat = now;
            self.next_servo = now;
            self.membership_changed_at = now;
        }
        match input {
            Input::Can { frame, .. } => self.on_frame(now, frame, out),
            Input::Ir(ir) => {
                self.counters.ir_rx += 1;
                out.push(Output::Event(Event::IrReceived(ir)));
            }
            Input::Timer => {}
        }
        self.run_timers(now, out);
    }

    /// When the shell must call [`Module::handle`] next if nothing arrives.
    pub fn next_deadline(&self) -> SimTime {
        let mut t = self.next_heartbeat;
        if !self.servo_resting {
            t = t.min(self.next_servo);
        }
        if let Some(e) = self.membership.next_expiry() {
            t = t.min(e);
        }
        t
    }

    fn on_frame(&mut self, now: SimTime, frame: CanFrame, out: &mut Vec<Output>) {
        match Message::from_frame(&frame) {
            Ok(Message::Heartbeat { node, .. }) if node != self.config.node => {
                if let Some(Change::Joined(n)) = self.membership.observe(node, now) {
                    self.membership_changed_at = now;
                    out.push(Output::Event(Event::PeerJoined(n)));
                    self.check_coordinator(out);
                }
            }
            Ok(Message::ServoCommand { target, centideg }) if target == self.config.node => {
                let goal = self.servo.set_goal(centideg);
                if self.servo_resting && goal != self.servo.position() {
                    // Wake from rest: re-align the tick grid to now, nothing was missed.
                    self.servo_resting = false;
                    self.next_servo = now;
                }
                out.push(Output::Event(Event::ServoGoal(goal)));
            }
            Ok(_) => {}
            Err(_) => {
                self.counters.unknown_frames += 1;
                out.push(Output::Event(Event::UnknownFrame(frame)));
            }
        }
    }

    fn run_timers(&mut self, now: SimTime, out: &mut Vec<Output>) {
        for change in self.membership.expire(now) {
            if let Change::Left(n) = change {
                self.membership_changed_at = now;
                out.push(Output::Event(Event::PeerLeft(n)));
            }
        }
        self.check_coordinator(out);
        if now >= self.next_heartbeat {
            out.push(Output::Can(
                Message::Heartbeat {
                    node: self.config.node,
                    state: node_state::OPERATIONAL,
                }
                .to_frame(),
            ));
            self.counters.heartbeats_sent += 1;
            // After a pause (SIGSTOP) do not burst the missed beats: resume the 1 Hz rhythm.
            let periods = now.since(self.next_heartbeat) / timing::HEARTBEAT_PERIOD_US + 1;
            self.next_heartbeat = self
                .next_heartbeat
                .plus_us(periods * timing::HEARTBEAT_PERIOD_US);
        }
        if now >= self.next_servo && !self.servo_resting {
            let due = now.since(self.next_servo) / SERVO_PERIOD_US + 1;
            // A tick that runs more than a period late means the periods in between were lost.
            self.counters.servo_ticks += 1;
            self.counters.servo_ticks_missed += due - 1;
            self.next_servo = self.next_servo.plus_us(due * SERVO_PERIOD_US);
            let moved = self.servo.step(due * SERVO_PERIOD_US);
            self.servo_resting = !moved && self.servo.position() == self.servo.goal();
            if moved {
                out.push(Output::Servo(self.servo.position()));
            }
            self.ticks_since_report += 1;
            let pos = self.servo.position();
            let arrived = !moved && self.last_reported != Some(pos);
            if arrived || (moved && self.ticks_since_report >= REPORT_EVERY_TICKS) {
                self.ticks_since_report = 0;
                self.last_reported = Some(pos);
                out.push(Output::Can(
                    Message::PositionReport {
                        node: self.config.node,
                        centideg: pos,
                    }
                    .to_frame(),
                ));
            }
        }
    }

    fn check_coordinator(&mut self, out: &mut Vec<Output>) {
        let c = self.membership.coordinator();
        if c != self.coordinator {
            out.push(Output::Event(Event::CoordinatorChanged {
                from: self.coordinator,
                to: c,
            }));
            self.coordinator = c;
            self.counters.coordinator_changes += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hb(node: NodeId) -> Input {
        Input::Can {
            from: Origin::Node(node),
            frame: Message::Heartbeat { node, state: 5 }.to_frame(),
        }
    }

    fn frames(out: &[Output]) -> Vec<CanFrame> {
        out.iter()
            .filter_map(|o| {
                if let Output::Can(f) = o {
                    Some(*f)
                } else {
                    None
                }
            })
            .collect()
    }

    #[test]
    fn heartbeats_at_one_hertz_in_sim_time() {
        let mut m = Module::new(ModuleConfig::new(0x23));
        let mut out = vec![];
        let mut t = SimTime::ZERO;
        while t <= SimTime::from_secs_f64(10.0) {
            m.handle(t, Input::Timer, &mut out);
            t = m.next_deadline();
        }
        let beats = frames(&out).iter().filter(|f| f.id() == 0x723).count();
        assert_eq!(beats, 11, "t = 0, 1, ..., 10 s");
        assert_eq!(m.counters.servo_ticks_missed, 0);
        assert!(
            m.counters.servo_ticks < 5,
            "a servo at rest needs no 60 Hz wake-ups"
        );
    }

    #[test]
    fn membership_virtual_ids_and_coordinator() {
        let mut m = Module::new(ModuleConfig::new(0x23));
        let mut out = vec![];
        m.handle(SimTime(0), hb(0x40), &mut out);
        m.handle(SimTime(10), hb(0x15), &mut out);
        assert_eq!(m.live(), vec![0x15, 0x23, 0x40]);
        assert_eq!(m.virtual_id(), Some(2));
        assert_eq!(m.coordinator(), 0x15);
        // 0x15 stops heart-beating: dead after 2.5 s, coordinator moves to us.
        m.handle(SimTime::from_secs_f64(2.0), hb(0x40), &mut out);
        m.handle(SimTime::from_secs_f64(2.6), Input::Timer, &mut out);
        assert_eq!(m.live(), vec![0x23, 0x40]);
        assert_eq!(m.coordinator(), 0x23);
        assert!(out.contains(&Output::Event(Event::CoordinatorChanged {
            from: 0x15,
            to: 0x23
        })));
    }

    #[test]
    fn servo_moves_at_a_limited_rate_and_reports() {
        let mut m = Module::new(ModuleConfig::new(0x12));
        let mut out = vec![];
        let cmd = Message::ServoCommand {
            target: 0x12,
            centideg: 12_000,
        }
        .to_frame();
        m.handle(
            SimTime(0),
            Input::Can {
                from: Origin::Launcher,
                frame: cmd,
            },
            &mut out,
        );
        assert!(
            out.contains(&Output::Event(Event::ServoGoal(9000))),
            "clamped to +-90 deg"
        );
        let mut t = SimTime(0);
        while t < SimTime::from_secs_f64(0.1) {
            t = m.next_deadline();
            m.handle(t, Input::Timer, &mut out);
        }
        assert!(
            m.position() > 0 && m.position() < 9000,
            "rate limited, not a jump"
        );
        while t < SimTime::from_secs_f64(2.0) {
            t = m.next_deadline();
            m.handle(t, Input::Timer, &mut out);
        }
        assert_eq!(m.position(), 9000);
        let reports: Vec<i16> = frames(&out)
            .iter()
            .filter_map(|f| match Message::from_frame(f) {
                Ok(Message::PositionReport { centideg, .. }) => Some(centideg),
                _ => None,
            })
            .collect();
        assert_eq!(reports.last(), Some(&9000), "final position is reported");
        assert!(reports.windows(2).all(|w| w[0] <= w[1]));
    }

    #[test]
    fn a_late_wakeup_counts_missed_ticks() {
        let mut m = Module::new(ModuleConfig::new(1));
        let mut out = vec![];
        let cmd = Message::ServoCommand {
            target: 1,
            centideg: 9000,
        }
        .to_frame();
        m.handle(
            SimTime(0),
            Input::Can {
                from: Origin::Launcher,
                frame: cmd,
            },
            &mut out,
        );
        m.handle(SimTime(SERVO_PERIOD_US * 5), Input::Timer, &mut out);
        assert_eq!(m.counters.servo_ticks_missed, 4);
    }

    #[test]
    fn moving_servo_ticks_at_60_hz_and_rests_after() {
        let mut m = Module::new(ModuleConfig::new(1));
        let mut out = vec![];
        m.handle(SimTime(0), Input::Timer, &mut out);
        let t0 = SimTime::from_secs_f64(5.0);
        let cmd = Message::ServoCommand {
            target: 1,
            centideg: -9000,
        }
        .to_frame();
        m.handle(
            t0,
            Input::Can {
                from: Origin::Launcher,
                frame: cmd,
            },
            &mut out,
        );
        let before = m.counters.servo_ticks;
        let mut t = t0;
        while t < SimTime::from_secs_f64(6.0) {
            t = m.next_deadline();
            m.handle(t, Input::Timer, &mut out);
        }
        // -90 deg at 300 deg/s is 0.3 s: about 18 ticks of motion, then rest.
        let moving = m.counters.servo_ticks - before;
        assert!((17..=21).contains(&moving), "{moving}");
        assert_eq!(
            m.counters.servo_ticks_missed, 0,
            "waking from rest is not a miss"
        );
        assert_eq!(m.position(), -9000);
    }

    #[test]
    fn unknown_frames_are_counted_not_fatal() {
        let mut m = Module::new(ModuleConfig::new(1));
        let mut out = vec![];
        let f = CanFrame::new(0x555, &[1, 2]).unwrap();
        m.handle(
            SimTime(0),
            Input::Can {
                from: Origin::Node(9),
                frame: f,
            },
            &mut out,
        );
        assert_eq!(m.counters.unknown_frames, 1);
    }
}
