//! The end module's IR <-> CAN relay of self-reassembly (seed 5.3, tables 5.1-5.3).
//!
//! Clusters that are docked talk only through the IR ports of their end modules (T4 with L4
//! or R4). The controller makes a module a relay end module with a relay command on
//! `0x3yy` (yy = its node id): `0x09` / `0x0A` set its relay virtual id to 1 / 4; `0x08`
//! blinks that id ("I'm an End Module", 0x04 by default) on all seven ports; a gait code
//! (0x0B..=0xFF) is blinked the same way ("IR TX on all Ports: Select Stand Gait 0x15").
//!
//! A blink is a burst: every [`discovery::TALK_BLINK_PERIOD_US`] (50 ms) for seven IR port
//! dwells and one period more, so a receiver that scans its ports one dwell at a time
//! ([`timing::IR_PORT_DWELL_US`]) spends a whole dwell on the touching port within it, as a
//! discovery talker's blinks do.
//!
//! A relay end module reports every byte it hears as `0x3yy : <byte> <port>`
//! (`3B2#0403`: "0x04 through my port 3"). The sender blinks four times a dwell, so the same
//! byte on the same port is reported once per burst: repeats of a (byte, port) pair within
//! [`REPORT_SUPPRESS_US`] of its last report are counted, not sent.

use bus::SimTime;
use bus::catalog::{discovery, relay_code, timing};

/// Length of one relay burst: seven dwells (a whole port scan of the receiver) and one blink
/// period more, so the scan's last dwell still holds whole bytes.
pub const BURST_US: u64 =
    discovery::DWELLS_PER_ROUND as u64 * timing::IR_PORT_DWELL_US + discovery::TALK_BLINK_PERIOD_US;
/// A (byte, port) pair heard again within this long of its report is the same burst.
pub const REPORT_SUPPRESS_US: u64 = 1_500_000;

/// Counters of the relay.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct RelayCounters {
    /// Relay commands addressed to this module.
    pub commands: u64,
    /// IR blinks of a burst sent.
    pub blinks: u64,
    /// Reports sent to the controller.
    pub reports: u64,
    /// Bytes heard again within a burst (not reported again).
    pub repeats: u64,
}

/// What the controller's relay command did.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Command {
    /// The relay virtual id is now `vid`.
    SetVirtualId(u8),
    /// A burst of `byte` on all ports starts now.
    Blink(u8),
}

/// One burst in progress.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Burst {
    byte: u8,
    next: SimTime,
    until: SimTime,
}

/// The relay state of one module.
#[derive(Clone, Debug, Default)]
pub struct Relay {
    /// `Some`: a relay end module with this relay virtual id.
    vid: Option<u8>,
    burst: Option<Burst>,
    /// The last report of each (byte, port) pair.
    reported: Vec<((u8, u8), SimTime)>,
    pub counters: RelayCounters,
}

impl Relay {
    /// The relay virtual id, when this module is a relay end module.
    pub fn virtual_id(&self) -> Option<u8> {
        self.vid
    }

    pub fn is_end_module(&self) -> bool {
        self.vid.is_some()
    }

    /// The controller's relay command `code` (>= 0x08) at `now`. Being asked to blink makes
    /// the module an end module too (with virtual id 4 unless told otherwise): the controller
    /// only asks its end module, and table 5.1 shows no set-id before the first blink.
    pub fn command(&mut self, now: SimTime, code: u8) -> Option<Command> {
        self.counters.commands += 1;
        let blink = |byte| Burst {
            byte,
            next: now,
            until: now.plus_us(BURST_US),
        };
        match code {
            relay_code::SET_VIRTUAL_ID_1 => {
                self.vid = Some(1);
                Some(Command::SetVirtualId(1))
            }
            relay_code::SET_VIRTUAL_ID_4 => {
                self.vid = Some(4);
                Some(Command::SetVirtualId(4))
            }
            relay_code::BLINK_VIRTUAL_ID => {
                let vid = *self.vid.get_or_insert(relay_code::END_MODULE_VID);
                self.burst = Some(blink(vid));
                Some(Command::Blink(vid))
            }
            c if c >= relay_code::FIRST_GAIT => {
                self.vid.get_or_insert(relay_code::END_MODULE_VID);
                self.burst = Some(blink(c));
                Some(Command::Blink(c))
            }
            _ => None,
        }
    }

    /// The byte to blink on all ports at `now`, if a blink of the burst is due.
    pub fn due_blink(&mut self, now: SimTime) -> Option<u8> {
        let b = self.burst.as_mut()?;
        if now > b.until {
            self.burst = None;
            return None;
        }
        if now < b.next {
            return None;
        }
        // After a stall keep the rhythm instead of bursting the missed blinks.
        let periods = now.since(b.next) / discovery::TALK_BLINK_PERIOD_US + 1;
        b.next = b.next.plus_us(periods * discovery::TALK_BLINK_PERIOD_US);
        let byte = b.byte;
        if b.next > b.until {
            self.burst = None;
        }
        self.counters.blinks += 1;
        Some(byte)
    }

    /// A byte heard through `port` at `at`: the report to send, once per burst, if this is a
    /// relay end module.
    pub fn heard(&mut self, at: SimTime, byte: u8, port: u8) -> Option<(u8, u8)> {
        self.vid?;
        let key = (byte, port);
        // Pairs older than a burst go: the list holds at most the pairs of one burst.
        self.reported
            .retain(|(_, t)| at.since(*t) < REPORT_SUPPRESS_US);
        if self.reported.iter().any(|(k, _)| *k == key) {
            self.counters.repeats += 1;
            return None;
        }
        self.reported.push((key, at));
        self.counters.reports += 1;
        Some(key)
    }

    /// The next blink due, if a burst is on.
    pub fn next_deadline(&self) -> Option<SimTime> {
        self.burst.map(|b| b.next)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_blink_is_a_burst_of_a_whole_port_scan() {
        let mut r = Relay::default();
        assert_eq!(
            r.command(SimTime(0), relay_code::BLINK_VIRTUAL_ID),
            Some(Command::Blink(0x04))
        );
        assert!(r.is_end_module());
        let blinks = (0..3000u64)
            .filter(|ms| r.due_blink(SimTime::from_millis(*ms)).is_some())
            .count();
        // 1.45 s at one blink per 50 ms, the first at once.
        assert_eq!(blinks, 30);
        assert_eq!(r.next_deadline(), None);
    }

    #[test]
    fn set_virtual_id_changes_what_is_blinked() {
        let mut r = Relay::default();
        r.command(SimTime(0), relay_code::SET_VIRTUAL_ID_1);
        assert_eq!(
            r.command(SimTime(0), relay_code::BLINK_VIRTUAL_ID),
            Some(Command::Blink(1))
        );
        assert_eq!(r.command(SimTime(0), 0x07), None);
    }

    #[test]
    fn a_pair_is_reported_once_per_burst_and_again_after() {
        let mut r = Relay::default();
        assert_eq!(r.heard(SimTime(0), 0x04, 3), None, "not an end module yet");
        r.command(SimTime(0), relay_code::SET_VIRTUAL_ID_4);
        assert_eq!(r.heard(SimTime(0), 0x04, 3), Some((0x04, 3)));
        assert_eq!(r.heard(SimTime::from_millis(50), 0x04, 3), None);
        assert_eq!(r.heard(SimTime::from_millis(60), 0x15, 3), Some((0x15, 3)));
        assert_eq!(r.heard(SimTime::from_millis(70), 0x04, 5), Some((0x04, 5)));
        assert_eq!(
            r.heard(SimTime::from_millis(1600), 0x04, 3),
            Some((0x04, 3))
        );
        assert_eq!(r.counters.repeats, 1);
    }
}
