//! Heartbeat membership: who is alive, their virtual ids, and the coordinator.
//!
//! A node is alive while its last heartbeat is younger than `dead_after` (2.5 heartbeat periods
//! by default). Virtual ids are the ordered mapping of live node ids, 1-based as in the seed
//! (section 4.4: the lowest live id is virtual id 1 and is the coordinator). The owner is always
//! a member of its own list.

use std::collections::{BTreeMap, BTreeSet};

use crate::catalog::timing;
use crate::frame::NodeId;
use crate::time::SimTime;

/// What changed in the membership after an update.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Change {
    Joined(NodeId),
    Left(NodeId),
}

/// Every heartbeat of every peer passes through here, so the common operations are cheap:
/// `observe` and `expire` are O(log n) (peers are also indexed by the time they were last
/// seen), `coordinator` is O(1); only `live` and `virtual_id` walk the list.
#[derive(Debug, Clone)]
pub struct Membership {
    me: NodeId,
    dead_after_us: u64,
    last_seen: BTreeMap<NodeId, SimTime>,
    /// (last seen, node) of every peer, oldest first.
    by_age: BTreeSet<(SimTime, NodeId)>,
    version: u64,
}

impl Membership {
    pub fn new(me: NodeId, dead_after_periods: f64) -> Self {
        let dead_after_us = (timing::HEARTBEAT_PERIOD_US as f64 * dead_after_periods) as u64;
        Membership {
            me,
            dead_after_us,
            last_seen: BTreeMap::new(),
            by_age: BTreeSet::new(),
            version: 0,
        }
    }

    /// Records a heartbeat of `node` at `now`; returns a join if it was not alive.
    pub fn observe(&mut self, node: NodeId, now: SimTime) -> Option<Change> {
        if node == self.me {
            return None;
        }
        match self.last_seen.insert(node, now) {
            Some(before) => {
                self.by_age.remove(&(before, node));
                self.by_age.insert((now, node));
                None
            }
            None => {
                self.by_age.insert((now, node));
                self.version += 1;
                Some(Change::Joined(node))
            }
        }
    }

    /// Removes every node whose heartbeat is too old.
    pub fn expire(&mut self, now: SimTime) -> Vec<Change> {
        let mut left = Vec::new();
        while let Some(&(seen, node)) = self.by_age.first() {
            if now.since(seen) <= self.dead_after_us {
                break;
            }
            self.by_age.pop_first();
            self.last_seen.remove(&node);
            left.push(Change::Left(node));
        }
        if !left.is_empty() {
            self.version += 1;
            left.sort_by_key(|c| match c {
                Change::Left(n) | Change::Joined(n) => *n,
            });
        }
        left
    }

    /// When the next node would expire if no heartbeat arrives.
    pub fn next_expiry(&self) -> Option<SimTime> {
        self.by_age
            .first()
            .map(|(seen, _)| seen.plus_us(self.dead_after_us + 1))
    }

    /// Changes whenever a node joins or leaves (cheap change detection for shells).
    pub fn version(&self) -> u64 {
        self.version
    }

    /// Live nodes in id order, the owner included.
    pub fn live(&self) -> Vec<NodeId> {
        let mut v: Vec<NodeId> = Vec::with_capacity(self.last_seen.len() + 1);
        let mut me_placed = false;
        for n in self.last_seen.keys() {
            if !me_placed && self.me < *n {
                v.push(self.me);
                me_placed = true;
            }
            v.push(*n);
        }
        if !me_placed {
            v.push(self.me);
        }
        v
    }

    pub fn is_alive(&self, node: NodeId) -> bool {
        node == self.me || self.last_seen.contains_key(&node)
    }

    /// 1-based position of `node` among the live ids. Virtual ids are one byte, as the gait
    /// tables index them: of a full segment's 256 live modules the last has none (`None`, as
    /// a module no row names), where it had wrapped to 0 (a debug build panicked on it).
    pub fn virtual_id(&self, node: NodeId) -> Option<u8> {
        if !self.is_alive(node) {
            return None;
        }
        let below = self.last_seen.range(..node).count() + usize::from(self.me < node);
        u8::try_from(below + 1).ok()
    }

    /// The lowest live id.
    pub fn coordinator(&self) -> NodeId {
        self.last_seen
            .keys()
            .next()
            .map_or(self.me, |first| (*first).min(self.me))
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

    #[test]
    fn matches_a_naive_model_under_random_traffic() {
        let mut rng = crate::rng::Rng::new(99);
        let mut m = Membership::new(50, 2.5);
        let mut naive: BTreeMap<NodeId, SimTime> = BTreeMap::new();
        let mut now = SimTime::ZERO;
        for _ in 0..5000 {
            now = now.plus_us(rng.below(400_000));
            let node = rng.below(100) as NodeId;
            m.observe(node, now);
            if node != 50 {
                naive.insert(node, now);
            }
            m.expire(now);
            naive.retain(|_, seen| now.since(*seen) <= 2_500_000);
            let mut live: Vec<NodeId> = naive.keys().copied().chain([50]).collect();
            live.sort_unstable();
            assert_eq!(m.live(), live);
            assert_eq!(m.coordinator(), live[0]);
            let probe = rng.below(100) as NodeId;
            assert_eq!(
                m.virtual_id(probe),
                live.iter().position(|n| *n == probe).map(|p| p as u8 + 1)
            );
            let next = naive.values().map(|s| s.plus_us(2_500_001)).min();
            assert_eq!(m.next_expiry(), next);
        }
    }

    #[test]
    fn the_256th_live_module_of_a_full_segment_has_no_one_byte_virtual_id() {
        let mut m = Membership::new(0xff, 2.5);
        for n in 0..=0xfe {
            m.observe(n, SimTime::ZERO);
        }
        assert_eq!(m.live().len(), 256);
        assert_eq!(m.virtual_id(0xfe), Some(255));
        assert_eq!(m.virtual_id(0xff), None);
        assert_eq!(m.virtual_id(0x00), Some(1));
    }
}
