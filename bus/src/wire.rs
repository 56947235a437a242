//! One CAN segment as a sans-IO state machine: the physical bus between the nodes.
//!
//! Nodes submit frames; the wire delivers each frame to every node of the segment. Frames that
//! are pending at the same moment are delivered in CAN priority order (lowest id wins
//! arbitration, ties by arrival). With [`Timing::Real`] a frame occupies the bus for its bit
//! count at 250 kbit/s, so a busy bus delays and reorders traffic as real CAN does; with
//! [`Timing::Ideal`] (the default) delivery is immediate and only the ordering applies.
//!
//! A cut and its heal arrive as [`Control`] commands: a cut travels in four fixed-size windows of
//! its two groups, which the wire stages and applies when the last one arrives ([`Wire::control`]).
//! The process shell and the simulation hand the same commands in, so both run one cut path.

use std::cmp::Reverse;
use std::collections::BinaryHeap;

use serde::{Deserialize, Serialize};

use crate::catalog::timing::CAN_BITRATE;
use crate::envelope::{Body, FaultCmd, Origin};
use crate::frame::CanFrame;
use crate::time::SimTime;

/// How the wire models time on the bus.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Timing {
    /// Instant delivery; only priority ordering within one batch.
    #[default]
    Ideal,
    /// Each frame holds the bus for its bit time at 250 kbit/s.
    Real,
}

impl Timing {
    /// The word scenario files, flags and summaries use.
    pub fn name(self) -> &'static str {
        match self {
            Timing::Ideal => "ideal",
            Timing::Real => "real",
        }
    }
}

impl std::str::FromStr for Timing {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "ideal" => Ok(Timing::Ideal),
            "real" => Ok(Timing::Real),
            other => Err(format!(
                "unknown CAN timing '{other}' (expected real or ideal)"
            )),
        }
    }
}

/// A frame the wire hands to every node.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Delivery {
    pub at: SimTime,
    pub from: Origin,
    pub frame: CanFrame,
}

/// What the wire has carried.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct WireCounters {
    pub frames: u64,
    pub bytes: u64,
    /// Sim microseconds the bus was occupied (real timing only).
    pub busy_us: u64,
    /// Times a pending frame lost arbitration to a lower id.
    pub arbitration_losses: u64,
    pub decode_errors: u64,
    /// Frames whose CRC-15 did not match their bits (corrupted by the sender's fault): the
    /// receivers reject them.
    #[serde(default)]
    pub crc_errors: u64,
    /// Deliveries a cut kept from the nodes on the other side.
    #[serde(default)]
    pub cut_deliveries: u64,
}

/// A set of node ids (0..=255) as four 64-bit windows: window `w` holds ids `64w..64w+63`.
/// This is how a cut and its audiences travel in fixed-size envelopes (one window a sample).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub struct NodeMask(pub [u64; 4]);

impl NodeMask {
    pub const WINDOWS: usize = 4;

    pub fn insert(&mut self, n: crate::NodeId) {
        self.0[n as usize / 64] |= 1 << (n % 64);
    }

    pub fn contains(&self, n: crate::NodeId) -> bool {
        self.0[n as usize / 64] & (1 << (n % 64)) != 0
    }

    pub fn is_empty(&self) -> bool {
        self.0.iter().all(|w| *w == 0)
    }

    pub fn len(&self) -> usize {
        self.0.iter().map(|w| w.count_ones() as usize).sum()
    }

    pub fn iter(&self) -> impl Iterator<Item = crate::NodeId> + '_ {
        (0..=255u8).filter(|n| self.contains(*n))
    }

    /// The window (0..=3) a node id falls in.
    pub fn window_of(n: crate::NodeId) -> u8 {
        n / 64
    }

    /// Whether `n` is in `mask`, read as window `window` of a mask.
    pub fn window_contains(window: u8, mask: u64, n: crate::NodeId) -> bool {
        Self::window_of(n) == window && mask & (1 << (n % 64)) != 0
    }
}

impl FromIterator<crate::NodeId> for NodeMask {
    fn from_iter<I: IntoIterator<Item = crate::NodeId>>(iter: I) -> Self {
        let mut m = NodeMask::default();
        for n in iter {
            m.insert(n);
        }
        m
    }
}

/// A cut of the segment's fan-out: nodes in `a` and nodes on the other side no longer hear
/// each other (`b` empty: every node not in `a`). Nodes in neither group of an explicit cut,
/// and non-module origins (launcher, tools, a submodule controller), hear and are heard by
/// both: they stand at the cut, like a probe on the cable.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Cut {
    pub a: std::collections::BTreeSet<crate::NodeId>,
    pub b: std::collections::BTreeSet<crate::NodeId>,
}

impl Cut {
    /// A cut from two masks, as it arrives over the wire's control channel.
    pub fn from_masks(a: &NodeMask, b: &NodeMask) -> Cut {
        Cut {
            a: a.iter().collect(),
            b: b.iter().collect(),
        }
    }

    /// The two groups as masks, for the control channel.
    pub fn masks(&self) -> (NodeMask, NodeMask) {
        (
            self.a.iter().copied().collect(),
            self.b.iter().copied().collect(),
        )
    }

    fn side(&self, n: crate::NodeId) -> Option<bool> {
        if self.a.contains(&n) {
            Some(true)
        } else if self.b.is_empty() || self.b.contains(&n) {
            Some(false)
        } else {
            None
        }
    }

    /// Whether a frame from `from` reaches node `to` across this cut.
    pub fn passes(&self, from: Origin, to: crate::NodeId) -> bool {
        let Origin::Node(f) = from else { return true };
        let f = f.node;
        match (self.side(f), self.side(to)) {
            (Some(x), Some(y)) => x == y,
            _ => true,
        }
    }

    /// Which of `nodes` a frame from `from` reaches; `None` when the cut keeps it from no one
    /// (the wire then delivers to everyone as usual).
    pub fn audience(&self, from: Origin, nodes: &NodeMask) -> Option<NodeMask> {
        let reached: NodeMask = nodes.iter().filter(|n| self.passes(from, *n)).collect();
        (reached != *nodes).then_some(reached)
    }
}

/// A command on the wire's control channel (launcher, `ckbot chaos`, the simulation's timeline).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Control {
    /// Window `window` (0..=3) of a cut's groups A and B as node masks; the last window
    /// applies the cut, so sending the four again is harmless.
    CutWindow { window: u8, a: u64, b: u64 },
    /// Join the segment again.
    Heal,
}

impl Control {
    /// The command a control-channel body carries (`None`: not a wire command).
    pub fn from_body(body: &Body) -> Option<Control> {
        match *body {
            Body::CutWindow { window, a, b } => Some(Control::CutWindow { window, a, b }),
            Body::Fault(FaultCmd::Heal) => Some(Control::Heal),
            _ => None,
        }
    }

    /// The body that carries this command on the control channel.
    pub fn body(self) -> Body {
        match self {
            Control::CutWindow { window, a, b } => Body::CutWindow { window, a, b },
            Control::Heal => Body::Fault(FaultCmd::Heal),
        }
    }
}

/// What one control command did to the wire.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum ControlOutcome {
    /// A window of a cut was kept; the cut is not applied yet.
    Staged,
    /// The last window arrived: this cut is in force now.
    Cut(Cut),
    /// Heal: `was_cut` says whether a cut was undone.
    Healed { was_cut: bool },
    /// A window number outside 0..=3: ignored.
    Rejected,
}

impl Cut {
    /// The four commands that carry this cut over the control channel, in order.
    pub fn controls(&self) -> [Control; NodeMask::WINDOWS] {
        let (a, b) = self.masks();
        std::array::from_fn(|w| Control::CutWindow {
            window: w as u8,
            a: a.0[w],
            b: b.0[w],
        })
    }
}

/// A frame waiting for the bus. Ordered by (id, arrival sequence): the lowest id wins
/// arbitration and equal ids go in arrival order; the sequence is unique, so the remaining
/// fields never decide the order.
type Pending = (u16, u64, SimTime, Origin, CanFrame);

pub struct Wire {
    timing: Timing,
    pending: BinaryHeap<Reverse<Pending>>,
    arrivals: u64,
    busy_until: SimTime,
    in_flight: Option<Delivery>,
    cut: Option<Cut>,
    /// The windows of a cut received so far (groups A and B).
    staged: (NodeMask, NodeMask),
    /// Every node that has sent on this segment: the audience a cut divides.
    seen: NodeMask,
    pub counters: WireCounters,
}

impl Wire {
    pub fn new(timing: Timing) -> Self {
        Wire {
            timing,
            pending: BinaryHeap::new(),
            arrivals: 0,
            busy_until: SimTime::ZERO,
            in_flight: None,
            cut: None,
            staged: (NodeMask::default(), NodeMask::default()),
            seen: NodeMask::default(),
            counters: WireCounters::default(),
        }
    }

    /// A node puts `frame` on the bus at `now`.
    pub fn submit(&mut self, now: SimTime, from: Origin, frame: CanFrame) {
        if !frame.crc_ok() {
            self.counters.crc_errors += 1;
        }
        if let Origin::Node(n) = from {
            self.seen.insert(n.node);
        }
        self.arrivals += 1;
        self.pending
            .push(Reverse((frame.id(), self.arrivals, now, from, frame)));
    }

    /// Delivers, in bus order, every frame whose transmission has finished by `now`.
    pub fn poll(&mut self, now: SimTime, out: &mut Vec<Delivery>) {
        match self.timing {
            Timing::Ideal => {
                while let Some(Reverse((_, _, _, from, frame))) = self.pending.pop() {
                    self.counters.arbitration_losses += self.pending.len() as u64;
                    self.deliver(
                        Delivery {
                            at: now,
                            from,
                            frame,
                        },
                        out,
                    );
                }
            }
            Timing::Real => loop {
                if let Some(d) = self.in_flight {
                    if d.at > now {
                        return;
                    }
                    self.in_flight = None;
                    self.deliver(d, out);
                }
                // Arbitration happens when the bus is free: among the frames there by then,
                // the lowest id wins. If nothing is there yet, the earliest arrival goes first.
                let Some(free_at) = self.pending.iter().map(|Reverse(p)| p.2).min() else {
                    return;
                };
                let start = self.busy_until.max(free_at);
                let winner = self
                    .pending
                    .iter()
                    .filter(|Reverse(p)| p.2 <= start)
                    .map(|Reverse(p)| (p.0, p.1))
                    .min()
                    .expect("the earliest arrival is always a contender");
                let contenders = self
                    .pending
                    .iter()
                    .filter(|Reverse(p)| p.2 <= start)
                    .count()
                    - 1;
                let mut rest = std::mem::take(&mut self.pending).into_vec();
                let at = rest
                    .iter()
                    .position(|Reverse(p)| (p.0, p.1) == winner)
                    .expect("winner is pending");
                let Reverse((_, _, _, from, frame)) = rest.swap_remove(at);
                self.pending = rest.into();
                self.counters.arbitration_losses += contenders as u64;
                let bit_us = frame.wire_bits() as u64 * 1_000_000 / CAN_BITRATE as u64;
                let end = start.plus_us(bit_us);
                self.busy_until = end;
                self.counters.busy_us += bit_us;
                self.in_flight = Some(Delivery {
                    at: end,
                    from,
                    frame,
                });
            },
        }
    }

    fn deliver(&mut self, d: Delivery, out: &mut Vec<Delivery>) {
        self.counters.frames += 1;
        self.counters.bytes += d.frame.data().len() as u64;
        out.push(d);
    }

    /// When `poll` must run next if nothing new is submitted.
    pub fn next_deadline(&self) -> Option<SimTime> {
        self.in_flight.map(|d| d.at)
    }

    /// Takes one command of the control channel: a window of a cut (the last one applies the
    /// cut) or heal.
    pub fn control(&mut self, control: Control) -> ControlOutcome {
        match control {
            Control::CutWindow { window, a, b } => {
                let w = window as usize;
                if w >= NodeMask::WINDOWS {
                    return ControlOutcome::Rejected;
                }
                self.staged.0.0[w] = a;
                self.staged.1.0[w] = b;
                if w < NodeMask::WINDOWS - 1 {
                    return ControlOutcome::Staged;
                }
                let cut = Cut::from_masks(&self.staged.0, &self.staged.1);
                self.cut = Some(cut.clone());
                ControlOutcome::Cut(cut)
            }
            Control::Heal => ControlOutcome::Healed {
                was_cut: self.cut.take().is_some(),
            },
        }
    }

    /// Splits the fan-out (a `cut` fault); `None` heals it.
    pub fn set_cut(&mut self, cut: Option<Cut>) {
        self.cut = cut;
    }

    pub fn cut(&self) -> Option<&Cut> {
        self.cut.as_ref()
    }

    /// Whether the delivery of a frame from `from` reaches node `to` (the shell asks before
    /// handing a delivery to a node; a cut frame is counted).
    pub fn reaches(&mut self, from: Origin, to: crate::NodeId) -> bool {
        let ok = self.cut.as_ref().is_none_or(|c| c.passes(from, to));
        if !ok {
            self.counters.cut_deliveries += 1;
        }
        ok
    }

    /// Which nodes a delivery from `from` reaches while the segment is cut (`None`: every
    /// node, no cut in the way). The nodes are those the wire has heard plus the cut's groups;
    /// the ones kept from it are counted in `cut_deliveries`. The process shell publishes such
    /// a delivery with its audience, the simulation asks [`Wire::reaches`] per receiver: both
    /// apply the same [`Cut::passes`].
    pub fn audience(&mut self, from: Origin) -> Option<NodeMask> {
        let cut = self.cut.as_ref()?;
        let mut nodes = self.seen;
        for n in cut.a.iter().chain(&cut.b) {
            nodes.insert(*n);
        }
        let reached = cut.audience(from, &nodes)?;
        self.counters.cut_deliveries += (nodes.len() - reached.len()) as u64;
        Some(reached)
    }

    pub fn pending(&self) -> usize {
        self.pending.len() + self.in_flight.is_some() as usize
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn f(id: u16) -> CanFrame {
        CanFrame::new(id, &[0; 8]).unwrap()
    }

    #[test]
    fn ideal_orders_a_batch_by_priority() {
        let mut w = Wire::new(Timing::Ideal);
        for id in [0x723, 0x112, 0x200, 0x112] {
            w.submit(SimTime(5), Origin::node(id as u8), f(id));
        }
        let mut out = vec![];
        w.poll(SimTime(5), &mut out);
        let ids: Vec<u16> = out.iter().map(|d| d.frame.id()).collect();
        assert_eq!(ids, vec![0x112, 0x112, 0x200, 0x723]);
        // ties keep arrival order: the first 0x112 came from node 0x12 submitted second
        assert!(out.iter().all(|d| d.at == SimTime(5)));
        assert_eq!(w.counters.frames, 4);
    }

    #[test]
    fn real_timing_serialises_frames_at_250_kbit() {
        let mut w = Wire::new(Timing::Real);
        w.submit(SimTime(0), Origin::node(1), f(0x701));
        w.submit(SimTime(0), Origin::node(2), f(0x102));
        let mut out = vec![];
        w.poll(SimTime(0), &mut out);
        assert!(out.is_empty());
        let bits = f(0x102).wire_bits() as u64;
        let one = bits * 4; // 4 us per bit at 250 kbit/s
        assert_eq!(w.next_deadline(), Some(SimTime(one)));
        w.poll(SimTime(10 * one), &mut out);
        assert_eq!(out.len(), 2);
        assert_eq!(out[0].frame.id(), 0x102, "lower id wins arbitration");
        assert_eq!(out[0].at, SimTime(one));
        assert_eq!(
            out[1].at,
            SimTime(2 * one),
            "second frame waits for the bus"
        );
        assert_eq!(w.counters.busy_us, 2 * one);
    }

    #[test]
    fn cut_splits_fan_out_and_crc_errors_are_counted() {
        let mut w = Wire::new(Timing::Ideal);
        w.set_cut(Some(Cut {
            a: [1, 2].into(),
            b: Default::default(),
        }));
        assert!(w.reaches(Origin::node(1), 2));
        assert!(!w.reaches(Origin::node(1), 3));
        assert!(!w.reaches(Origin::node(4), 2));
        assert!(w.reaches(Origin::node(4), 3));
        assert!(w.reaches(Origin::Launcher, 1));
        assert_eq!(w.counters.cut_deliveries, 2);
        w.set_cut(None);
        assert!(w.reaches(Origin::node(1), 3));
        w.submit(SimTime(0), Origin::node(1), f(0x301).with_bit_flipped(3));
        w.submit(SimTime(0), Origin::node(1), f(0x301));
        assert_eq!(w.counters.crc_errors, 1);
    }

    #[test]
    fn a_cut_sent_as_four_windows_applies_on_the_last_and_heal_undoes_it() {
        let mut w = Wire::new(Timing::Ideal);
        let cut = Cut {
            a: [1, 70, 200].into(),
            b: [2].into(),
        };
        let controls = cut.controls();
        for c in &controls[..3] {
            assert_eq!(w.control(*c), ControlOutcome::Staged);
            assert_eq!(w.cut(), None, "not before the last window");
        }
        assert_eq!(w.control(controls[3]), ControlOutcome::Cut(cut.clone()));
        assert_eq!(w.cut(), Some(&cut));
        // Through the control channel's bodies and back: the same commands.
        for c in controls {
            assert_eq!(Control::from_body(&c.body()), Some(c));
        }
        assert_eq!(Control::from_body(&Body::Jammer { byte: None }), None);
        assert_eq!(
            w.control(Control::CutWindow {
                window: 4,
                a: 1,
                b: 0
            }),
            ControlOutcome::Rejected
        );
        assert_eq!(
            w.control(Control::Heal),
            ControlOutcome::Healed { was_cut: true }
        );
        assert_eq!(w.cut(), None);
        assert_eq!(
            w.control(Control::Heal),
            ControlOutcome::Healed { was_cut: false }
        );
    }

    #[test]
    fn audience_of_a_cut_is_the_senders_side() {
        let mut w = Wire::new(Timing::Ideal);
        for n in [1, 2, 3, 4, 200] {
            w.submit(SimTime(0), Origin::node(n), f(0x700 | n as u16));
        }
        assert_eq!(w.audience(Origin::node(1)), None, "no cut: everyone");
        w.set_cut(Some(Cut {
            a: [1, 2].into(),
            b: Default::default(),
        }));
        let side_a = w.audience(Origin::node(1)).unwrap();
        assert_eq!(side_a.iter().collect::<Vec<_>>(), vec![1, 2]);
        let rest = w.audience(Origin::node(200)).unwrap();
        assert_eq!(rest.iter().collect::<Vec<_>>(), vec![3, 4, 200]);
        assert_eq!(w.audience(Origin::Launcher), None, "tools reach both sides");
        assert_eq!(w.counters.cut_deliveries, 3 + 2);
        // Explicit groups: a node in neither hears both.
        w.set_cut(Some(Cut {
            a: [1].into(),
            b: [2].into(),
        }));
        let from_b = w.audience(Origin::node(2)).unwrap();
        assert_eq!(from_b.iter().collect::<Vec<_>>(), vec![2, 3, 4, 200]);
        let (a, b) = w.cut().unwrap().masks();
        assert_eq!(Cut::from_masks(&a, &b), *w.cut().unwrap());
        assert!(NodeMask::window_contains(3, 1 << (200 - 192), 200));
        assert!(!NodeMask::window_contains(2, 1 << (200 - 192), 200));
    }
}
