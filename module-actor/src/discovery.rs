//! A module's part in configuration discovery (dissertation 3.4, Algorithm 1) and in playing the gait
//! the submodule controller downloads after recognising the shape.
//!
//! * **Talk**: blink the module's own id on all 7 IR ports, every
//!   [`discovery::TALK_BLINK_PERIOD_US`], for the dwells the controller asked.
//! * **Listen**: select each port not sighted yet for one 200 ms dwell, in turn, and record
//!   the id that arrives there (the talker's, or anyone's in a parallel round). A byte on a
//!   two-face link (port 8 = faces 1+2, ...) is seen through whichever face is selected, so
//!   such a neighbour ends up sighted on both faces, which is how the dissertation defines ports 8-10.
//! * **Report**: answer "give me all of your neighbor data" with the 1 x 7 sighting array.
//! * **Gait**: store this module's column of a periodic (A sin(w t + phi)) or fixed (keyframes
//!   over a loop period) gait, start it on the controller's broadcast, stop on its stop.
//!
//! Plain values in, plain values out; [`crate::Module`] calls it from its own `handle`.

use bus::catalog::{discovery, timing};
use bus::stats::DiscoveryCounts;
use bus::{IrFrame, NodeId, SimTime};

/// Sightings and the talk/listen state of the current discovery epoch.
#[derive(Clone, Debug, Default)]
pub struct Discovery {
    epoch: Option<u8>,
    /// `sighted[p - 1]`: the id seen through face port p (0 = nothing yet).
    sighted: [NodeId; 7],
    talk_until: Option<SimTime>,
    next_blink: SimTime,
    listen: Option<Listening>,
    /// From the first talk or listen of an epoch until its report: the IR bytes about are
    /// ids (a talker's blinks outlast the listeners' dwells), never board commands to vote on.
    active: bool,
    /// The last talk or listen command (a controller that died mid-discovery must not mute
    /// the board commands for good: discovery lapses two rounds after it).
    last_command: SimTime,
    /// What it did for discovery: the stats file's type itself (bus lies below this crate),
    /// so the shell writes the counters out as they are counted.
    pub counters: DiscoveryCounts,
}

#[derive(Clone, Debug)]
struct Listening {
    started: SimTime,
    /// 0 = anyone (a parallel round).
    talker: NodeId,
    /// The ports to select, one dwell each, in order.
    ports: Vec<u8>,
}

impl Discovery {
    /// The epoch of the sightings (None before any discovery).
    pub fn epoch(&self) -> Option<u8> {
        self.epoch
    }

    pub fn sighted(&self) -> [NodeId; 7] {
        self.sighted
    }

    /// The controller's "discovery begins": forget every sighting, whatever the epoch.
    pub fn begin(&mut self, now: SimTime, epoch: u8) {
        self.epoch = Some(epoch);
        self.sighted = [0; 7];
        self.talk_until = None;
        self.listen = None;
        self.active = true;
        self.last_command = now;
    }

    /// A new epoch forgets the old sightings: the robot may have been re-plugged.
    fn enter(&mut self, epoch: u8) {
        self.active = true;
        if self.epoch != Some(epoch) {
            self.epoch = Some(epoch);
            self.sighted = [0; 7];
        }
    }

    /// "Talk on all ports" for `dwells` dwells, from `now`.
    pub fn talk(&mut self, now: SimTime, epoch: u8, dwells: u8) {
        self.enter(epoch);
        self.last_command = now;
        self.counters.talks += 1;
        // Half a round margin past the last listener dwell, so it is lit from start to end.
        let span = dwells as u64 * timing::IR_PORT_DWELL_US + discovery::ROUND_MARGIN_US / 2;
        self.talk_until = Some(now.plus_us(span));
        self.next_blink = now;
    }

    /// "Listen on all ports" for `talker`: the unsighted ports, one dwell each.
    pub fn listen(&mut self, now: SimTime, epoch: u8, talker: NodeId, dwells: u8) {
        self.enter(epoch);
        self.last_command = now;
        self.counters.listens += 1;
        // A port touches one port of one module: a port sighted already cannot see anyone
        // else, so listening there again would only waste a dwell.
        let ports: Vec<u8> = (1..=7u8)
            .filter(|p| self.sighted[*p as usize - 1] == 0)
            .take(dwells as usize)
            .collect();
        self.listen = (!ports.is_empty()).then_some(Listening {
            started: now,
            talker,
            ports,
        });
    }

    /// The port the receiver multiplexer is switched to for discovery at `now`, if listening.
    pub fn listening_port(&self, now: SimTime) -> Option<u8> {
        let l = self.listen.as_ref()?;
        let i = (now.since(l.started) / timing::IR_PORT_DWELL_US) as usize;
        l.ports.get(i).copied()
    }

    /// Whether IR bytes at `now` are discovery's (ids), not the boards' commands.
    pub fn is_listening(&self, now: SimTime) -> bool {
        let lapse = 2
            * (discovery::DWELLS_PER_ROUND as u64 * timing::IR_PORT_DWELL_US
                + discovery::ROUND_MARGIN_US);
        (self.active && now.since(self.last_command) < lapse) || self.listening_port(now).is_some()
    }

    /// An IR byte while listening; `me` is this module's own id.
    pub fn on_ir(&mut self, now: SimTime, me: NodeId, ir: IrFrame) {
        let Some(selected) = self.listening_port(now) else {
            return;
        };
        let talker = self.listen.as_ref().map(|l| l.talker).unwrap_or(0);
        let port = ir.port();
        let through = match (port, selected) {
            (p, s) if p == s => s,
            (8, 1 | 2) | (9, 3 | 4) | (10, 5 | 6) => selected,
            _ => return, // the multiplexer is switched to another port
        };
        let id = ir.byte();
        let expected = if talker == 0 {
            id != 0 && id != me
        } else {
            id == talker
        };
        if !expected {
            self.counters.foreign += 1;
            return;
        }
        let slot = &mut self.sighted[through as usize - 1];
        if *slot == 0 {
            *slot = id;
            self.counters.sightings += 1;
        } else if *slot != id {
            self.counters.conflicts += 1;
        }
    }

    /// Whether a blink of the module's id is due at `now` (the caller blinks it).
    pub fn due_blink(&mut self, now: SimTime) -> bool {
        let Some(until) = self.talk_until else {
            return false;
        };
        if now >= until {
            self.talk_until = None;
            return false;
        }
        if now < self.next_blink {
            return false;
        }
        self.counters.blinks += 1;
        // After a stall (SIGSTOP) keep the rhythm instead of bursting the missed blinks.
        let periods = now.since(self.next_blink) / discovery::TALK_BLINK_PERIOD_US + 1;
        self.next_blink = self
            .next_blink
            .plus_us(periods * discovery::TALK_BLINK_PERIOD_US);
        true
    }

    /// When discovery needs a wake-up: the next blink, or the end of listening.
    pub fn next_deadline(&self) -> Option<SimTime> {
        let blink = self.talk_until.map(|u| self.next_blink.min(u));
        let listen_end = self.listen.as_ref().map(|l| {
            l.started
                .plus_us(l.ports.len() as u64 * timing::IR_PORT_DWELL_US)
        });
        match (blink, listen_end) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        }
    }

    /// Ends a listen whose dwells are over (so the board scan takes the receiver back).
    pub fn expire(&mut self, now: SimTime) {
        if self.listen.is_some() && self.listening_port(now).is_none() {
            self.listen = None;
        }
    }

    /// The report for "give me all of your neighbor data".
    pub fn report(&mut self) -> (u8, [NodeId; 7]) {
        self.counters.reports += 1;
        self.active = false;
        (self.epoch.unwrap_or(0), self.sighted)
    }
}

/// One module's column of a downloaded gait: the stats file's type itself (bus lies below
/// this crate), so the shell writes the column out as the module plays it.
pub use bus::stats::ColumnStats as Column;

/// The downloaded gait and whether it plays.
#[derive(Clone, Debug, Default)]
pub struct GaitPlayer {
    column: Option<(u8, Column)>,
    started: Option<SimTime>,
    /// Starts for a gait this module has no column of (a lost download frame).
    pub starts_without_column: u64,
}

impl GaitPlayer {
    pub fn column(&self) -> Option<&(u8, Column)> {
        self.column.as_ref()
    }

    pub fn started(&self) -> Option<SimTime> {
        self.started
    }

    pub fn is_playing(&self) -> bool {
        self.started.is_some()
    }

    pub fn store_periodic(
        &mut self,
        gait: u8,
        amplitude: i16,
        frequency_centirad: i16,
        phase: i16,
    ) {
        self.started = None;
        self.column = Some((
            gait,
            Column::Periodic {
                amplitude,
                frequency_centirad,
                phase,
            },
        ));
    }

    pub fn store_keyframe(&mut self, gait: u8, row: u8, rows: u8, centideg: i16, period_cs: u16) {
        let fresh = !matches!(&self.column, Some((g, Column::Fixed { rows: r, period_cs: p }))
            if *g == gait && r.len() == rows as usize && *p == period_cs);
        if fresh {
            self.started = None;
            self.column = Some((
                gait,
                Column::Fixed {
                    rows: vec![None; rows as usize],
                    period_cs,
                },
            ));
        }
        if let Some((_, Column::Fixed { rows: r, .. })) = &mut self.column
            && let Some(slot) = r.get_mut(row as usize)
        {
            *slot = Some(centideg);
        }
    }

    /// The controller's start: plays if this module holds a column of `gait`.
    pub fn start(&mut self, now: SimTime, gait: u8) -> bool {
        match &self.column {
            Some((g, _)) if *g == gait => {
                self.started = Some(now);
                true
            }
            _ => {
                self.starts_without_column += 1;
                false
            }
        }
    }

    pub fn stop(&mut self) {
        self.started = None;
    }

    /// Forgets the column (a new discovery: the shape may have changed).
    pub fn clear(&mut self) {
        self.started = None;
        self.column = None;
    }

    /// The joint angle the gait asks for at `now`, while playing.
    pub fn goal_at(&self, now: SimTime) -> Option<i16> {
        let start = self.started?;
        let (_, column) = self.column.as_ref()?;
        let t = now.since(start) as f64 / 1e6;
        let angle = match column {
            Column::Periodic {
                amplitude,
                frequency_centirad,
                phase,
            } => {
                let w = *frequency_centirad as f64 / 100.0;
                let phi = (*phase as f64 / 100.0).to_radians();
                *amplitude as f64 * (w * t + phi).sin()
            }
            Column::Fixed { rows, period_cs } => {
                if rows.is_empty() || *period_cs == 0 {
                    return None;
                }
                let period = *period_cs as f64 / 100.0;
                let i = ((t / period) * rows.len() as f64) as usize % rows.len();
                // A lost keyframe holds the latest one before it.
                (0..rows.len())
                    .map(|k| rows[(i + rows.len() - k) % rows.len()])
                    .find_map(|r| r)? as f64
            }
        };
        let limit = timing::SERVO_LIMIT_CENTIDEG as f64;
        Some(angle.round().clamp(-limit, limit) as i16)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(ms: u64) -> SimTime {
        SimTime::from_millis(ms)
    }

    #[test]
    fn listening_selects_each_unsighted_port_for_one_dwell() {
        let mut d = Discovery::default();
        d.listen(t(0), 1, 0x21, 7);
        assert_eq!(d.listening_port(t(0)), Some(1));
        assert_eq!(d.listening_port(t(450)), Some(3));
        assert_eq!(d.listening_port(t(1399)), Some(7));
        assert_eq!(d.listening_port(t(1400)), None);
        // A byte through the selected port is a sighting; through another port it is unseen.
        d.on_ir(t(450), 0x30, IrFrame::new(3, 0x21).unwrap());
        d.on_ir(t(450), 0x30, IrFrame::new(4, 0x21).unwrap());
        assert_eq!(d.sighted(), [0, 0, 0x21, 0, 0, 0, 0]);
        // The next round skips port 3.
        d.listen(t(2000), 1, 0x22, 7);
        assert_eq!(d.listening_port(t(2000 + 400)), Some(4));
        // A new epoch forgets.
        d.listen(t(5000), 2, 0x22, 7);
        assert_eq!(d.sighted(), [0; 7]);
    }

    #[test]
    fn a_two_face_link_is_sighted_on_both_faces() {
        let mut d = Discovery::default();
        d.listen(t(0), 1, 0x21, 7);
        d.on_ir(t(10), 0x30, IrFrame::new(8, 0x21).unwrap());
        d.on_ir(t(210), 0x30, IrFrame::new(8, 0x21).unwrap());
        assert_eq!(d.sighted(), [0x21, 0x21, 0, 0, 0, 0, 0]);
    }

    #[test]
    fn foreign_bytes_are_not_sightings() {
        let mut d = Discovery::default();
        d.listen(t(0), 1, 0x21, 7);
        d.on_ir(t(10), 0x30, IrFrame::new(1, 0xA5).unwrap());
        assert_eq!(d.sighted(), [0; 7]);
        assert_eq!(d.counters.foreign, 1);
    }

    #[test]
    fn talking_blinks_at_its_period_until_the_round_ends() {
        let mut d = Discovery::default();
        d.talk(t(0), 1, 7);
        let blinks = (0..3000).filter(|ms| d.due_blink(t(*ms))).count();
        // 1.4 s + 50 ms at one blink per 50 ms.
        assert_eq!(blinks, 29);
    }

    #[test]
    fn periodic_and_fixed_columns_play_from_the_start() {
        let mut g = GaitPlayer::default();
        g.store_periodic(1, 6000, 600, -9000);
        assert_eq!(g.goal_at(t(0)), None, "not started");
        assert!(g.start(t(1000), 1));
        assert_eq!(g.goal_at(t(1000)), Some(-6000)); // sin(-90 deg)
        let mut f = GaitPlayer::default();
        for (row, a) in [1000i16, 2000, 3000, 4000].into_iter().enumerate() {
            f.store_keyframe(2, row as u8, 4, a, 400);
        }
        assert!(!f.start(t(0), 1), "no column of gait 1");
        assert!(f.start(t(0), 2));
        assert_eq!(f.goal_at(t(0)), Some(1000));
        assert_eq!(f.goal_at(t(2500)), Some(3000));
        assert_eq!(f.goal_at(t(4100)), Some(1000), "loops");
    }
}
