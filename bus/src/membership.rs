//! Heartbeat membership: who is alive, their virtual ids, and the coordinator.
//!
//! A node is alive while its last heartbeat is younger than `dead_after` (2.5 heartbeat periods
//! by default). Virtual ids are the ordered mapping of live node ids, 1-based as in the seed
//! (section 4.4: the lowest live id is virtual id 1 and is the coordinator). The owner is always
//! a member of its own list.

use std::collections::BTreeMap;

use crate::catalog::timing;
use crate::clock::SimTime;
use crate::frame::NodeId;

/// What changed in the membership after an update.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Change {
    Joined(NodeId),
    Left(NodeId),
}

#[derive(Debug, Clone)]
pub struct Membership {
    me: NodeId,
    dead_after_us: u64,
    last_seen: BTreeMap<NodeId, SimTime>,
}

impl Membership {
    pub fn new(me: NodeId, dead_after_periods: f64) -> Self {
        let dead_after_us = (timing::HEARTBEAT_PERIOD_US as f64 * dead_after_periods) as u64;
        Membership {
            me,
            dead_after_us,
            last_seen: BTreeMap::new(),
        }
    }

    /// Records a heartbeat of `node` at `now`; returns a join if it was not alive.
    pub fn observe(&mut self, node: NodeId, now: SimTime) -> Option<Change> {
        let joined = node != self.me && !self.last_seen.contains_key(&node);
        self.last_seen.insert(node, now);
        joined.then_some(Change::Joined(node))
    }

    /// Removes every node whose heartbeat is too old.
    pub fn expire(&mut self, now: SimTime) -> Vec<Change> {
        let dead: Vec<NodeId> = self
            .last_seen
            .iter()
            .filter(|(n, seen)| **n != self.me && now.since(**seen) > self.dead_after_us)
            .map(|(n, _)| *n)
            .collect();
        for n in &dead {
            self.last_seen.remove(n);
        }
        dead.into_iter().map(Change::Left).collect()
    }

    /// When the next node would expire if no heartbeat arrives.
    pub fn next_expiry(&self) -> Option<SimTime> {
        self.last_seen
            .iter()
            .filter(|(n, _)| **n != self.me)
            .map(|(_, seen)| seen.plus_us(self.dead_after_us + 1))
            .min()
    }

    /// Live nodes in id order, the owner included.
    pub fn live(&self) -> Vec<NodeId> {
        let mut v: Vec<NodeId> = self.last_seen.keys().copied().collect();
        if !self.last_seen.contains_key(&self.me) {
            v.push(self.me);
            v.sort_unstable();
        }
        v
    }

    pub fn is_alive(&self, node: NodeId) -> bool {
        node == self.me || self.last_seen.contains_key(&node)
    }

    /// 1-based position of `node` among the live ids.
    pub fn virtual_id(&self, node: NodeId) -> Option<u8> {
        let live = self.live();
        live.iter().position(|n| *n == node).map(|p| p as u8 + 1)
    }

    /// The lowest live id.
    pub fn coordinator(&self) -> NodeId {
        self.live()[0]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn virtual_ids_and_coordinator_follow_live_order() {
        let mut m = Membership::new(0x23, 2.5);
        assert_eq!(m.coordinator(), 0x23);
        assert_eq!(m.observe(0x15, SimTime(0)), Some(Change::Joined(0x15)));
        assert_eq!(m.observe(0x15, SimTime(10)), None);
        m.observe(0x40, SimTime(0));
        assert_eq!(m.live(), vec![0x15, 0x23, 0x40]);
        assert_eq!(m.virtual_id(0x23), Some(2));
        assert_eq!(m.coordinator(), 0x15);
    }

    #[test]
    fn dead_after_two_and_a_half_periods() {
        let mut m = Membership::new(1, 2.5);
        m.observe(2, SimTime(0));
        assert!(m.expire(SimTime(2_500_000)).is_empty());
        assert_eq!(m.next_expiry(), Some(SimTime(2_500_001)));
        assert_eq!(m.expire(SimTime(2_500_001)), vec![Change::Left(2)]);
        assert_eq!(m.live(), vec![1]);
        assert_eq!(m.coordinator(), 1);
    }
}
