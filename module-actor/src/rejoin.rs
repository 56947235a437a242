//! State transfer on rejoin: what a (re)booted module learns from its decided peers.
//!
//! A module that restarts (or is re-plugged) comes back with no vote and no decision. The
//! boards may have gone quiet long ago, and when the coordinator restarted too nobody sends Go
//! any more, so neither the IR nor the Go sync can tell it what the swarm does; and when it
//! restarted together with a majority, the survivors' votes are too few to win a count. So
//! its boot-up heartbeat (`BOOTING`, sent at once) is also a question: every decided peer
//! answers with a [`bus::catalog::Message::State`] (its decision and the last Go step it
//! knows). The rejoiner collects the answers for [`timing::REJOIN_WINDOW_US`], long enough to
//! have heard every live peer's heartbeat, then adopts what they agree on
//! ([`crate::vote::rejoin_of`]); a restarted coordinator then sends the next Go at once.
//!
//! At a cold start nobody holds a decision, so nobody answers. A peer answers one boot-up at
//! most once a heartbeat period, so a module that keeps sending boot-up heartbeats costs one
//! frame per peer and period, not a flood.

use std::collections::BTreeMap;

use bus::catalog::timing;
use bus::{NodeId, SimTime};

use crate::vote::PeerState;

/// The rejoin window of one module life, and the answers it owes its peers.
#[derive(Clone, Debug, Default)]
pub struct Rejoin {
    /// The answers collected while the window is open (None before boot and once it closed).
    states: Option<BTreeMap<NodeId, PeerState>>,
    closes_at: SimTime,
    /// When this module last answered each peer's boot-up heartbeat.
    answered: BTreeMap<NodeId, SimTime>,
}

impl Rejoin {
    /// This module boots at `now`: its window opens.
    pub fn boot(&mut self, now: SimTime) {
        self.states = Some(BTreeMap::new());
        self.closes_at = now.plus_us(timing::REJOIN_WINDOW_US);
    }

    /// A peer's answer; kept only while the window is open (later ones change nothing: the
    /// module decided, or follows the votes and the Go from then on).
    pub fn on_state(&mut self, now: SimTime, node: NodeId, state: PeerState) {
        if now < self.closes_at
            && let Some(states) = self.states.as_mut()
        {
            states.insert(node, state);
        }
    }

    /// When the window closes, while it is open.
    pub fn next_deadline(&self) -> Option<SimTime> {
        self.states.as_ref().map(|_| self.closes_at)
    }

    /// The answers, once, when the window has closed by `now`.
    pub fn close(&mut self, now: SimTime) -> Option<BTreeMap<NodeId, PeerState>> {
        if now >= self.closes_at {
            self.states.take()
        } else {
            None
        }
    }

    /// Whether to answer `peer`'s boot-up heartbeat now (at most once a heartbeat period).
    pub fn should_answer(&mut self, now: SimTime, peer: NodeId) -> bool {
        let due = self
            .answered
            .get(&peer)
            .is_none_or(|t| now.since(*t) >= timing::HEARTBEAT_PERIOD_US);
        if due {
            self.answered.insert(peer, now);
        }
        due
    }
}
