//! Deciding from the shared votes (seed table 4.2).
//!
//! Every module holds the latest observation of every module, its own included. A decision
//! counts only the votes of live modules and compares them with the number of live modules.

use std::collections::BTreeMap;

use bus::NodeId;
use serde::{Deserialize, Serialize};

/// How many agreeing votes a decision needs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum VoteMode {
    /// One designated module decides alone (the coordinator unless one is named).
    Centralized,
    /// More than half of the live modules.
    #[default]
    Majority,
    /// More than two thirds of the live modules (Lamport's n >= 3f + 1 threshold).
    TwoThirds,
    /// Every live module.
    Unanimous,
    /// The most common vote, acted on with amplitude and speed scaled by agreeing / total
    /// (seed 4.4.2).
    Enthusiasm,
}

impl std::str::FromStr for VoteMode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Ok(match s {
            "centralized" => VoteMode::Centralized,
            "majority" => VoteMode::Majority,
            "two-thirds" => VoteMode::TwoThirds,
            "unanimous" => VoteMode::Unanimous,
            "enthusiasm" => VoteMode::Enthusiasm,
            other => {
                return Err(format!(
                    "unknown vote mode '{other}' (centralized, majority, two-thirds, unanimous, enthusiasm)"
                ));
            }
        })
    }
}

/// The outcome of counting.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Tally {
    pub winner: u8,
    pub agreeing: usize,
    pub total: usize,
}

impl Tally {
    /// Share of live modules that agree (the enthusiasm scale).
    pub fn share(&self) -> f64 {
        self.agreeing as f64 / self.total.max(1) as f64
    }
}

/// Counts `votes` of the `live` modules under `mode`; `designated` is the centralized voter.
pub fn decide(
    mode: VoteMode,
    votes: &BTreeMap<NodeId, u8>,
    live: &[NodeId],
    designated: NodeId,
) -> Option<Tally> {
    decide_of(mode, votes, live, designated, 0)
}

/// As [`decide`], but the majority and two-thirds thresholds count against at least `known`
/// modules (the largest swarm this module has seen), not only the live ones. While the swarm
/// reassembles (a heal, a cut, a rejoin) the live set grows peer by peer; against the live set
/// alone a lying minority that happens to be heard first could win. Against the known swarm a
/// lying minority never can, and a cut-off minority side cannot decide at all.
pub fn decide_of(
    mode: VoteMode,
    votes: &BTreeMap<NodeId, u8>,
    live: &[NodeId],
    designated: NodeId,
    known: usize,
) -> Option<Tally> {
    let total = match mode {
        VoteMode::Majority | VoteMode::TwoThirds => live.len().max(known),
        _ => live.len(),
    };
    if total == 0 {
        return None;
    }
    let mut counts: BTreeMap<u8, usize> = BTreeMap::new();
    for n in live {
        if let Some(v) = votes.get(n) {
            *counts.entry(*v).or_default() += 1;
        }
    }
    // The most common vote; ties go to the lower byte so every module picks the same one.
    let (winner, agreeing) = counts
        .iter()
        .max_by(|a, b| a.1.cmp(b.1).then(b.0.cmp(a.0)))
        .map(|(b, c)| (*b, *c))?;
    let tally = Tally {
        winner,
        agreeing,
        total,
    };
    let holds = match mode {
        VoteMode::Centralized => {
            let v = votes
                .get(&designated)
                .filter(|_| live.contains(&designated))?;
            return Some(Tally {
                winner: *v,
                agreeing: counts[v],
                total,
            });
        }
        VoteMode::Majority => agreeing * 2 > total,
        VoteMode::TwoThirds => agreeing * 3 > total * 2,
        VoteMode::Unanimous => agreeing == total,
        VoteMode::Enthusiasm => agreeing >= 1,
    };
    holds.then_some(tally)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn votes(v: &[(NodeId, u8)]) -> BTreeMap<NodeId, u8> {
        v.iter().copied().collect()
    }

    #[test]
    fn table_4_2_semantics() {
        let live = [1, 2, 3, 4, 5, 6, 7];
        let four_walk = votes(&[(1, 0xA5), (2, 0xA5), (3, 0xA5), (4, 0xA5), (5, 0x3C)]);
        assert_eq!(
            decide(VoteMode::Majority, &four_walk, &live, 1).map(|t| t.winner),
            Some(0xA5)
        );
        assert_eq!(
            decide(VoteMode::TwoThirds, &four_walk, &live, 1),
            None,
            "4 of 7 is not > 2/3"
        );
        assert_eq!(decide(VoteMode::Unanimous, &four_walk, &live, 1), None);
        let five = votes(&[(1, 0xA5), (2, 0xA5), (3, 0xA5), (4, 0xA5), (5, 0xA5)]);
        assert_eq!(
            decide(VoteMode::TwoThirds, &five, &live, 1).map(|t| t.winner),
            Some(0xA5)
        );
        let three = votes(&[(1, 0xA5), (2, 0xA5), (3, 0xA5)]);
        assert_eq!(
            decide(VoteMode::Majority, &three, &live, 1),
            None,
            "3 of 7 is no majority"
        );
        let t = decide(VoteMode::Enthusiasm, &three, &live, 1).unwrap();
        assert_eq!((t.winner, t.agreeing, t.total), (0xA5, 3, 7));
        assert!((t.share() - 3.0 / 7.0).abs() < 1e-9);
        // Centralized: the designated module alone, right or wrong.
        let lone = votes(&[(4, 0x3C), (1, 0xA5), (2, 0xA5)]);
        assert_eq!(
            decide(VoteMode::Centralized, &lone, &live, 4).map(|t| t.winner),
            Some(0x3C)
        );
        assert_eq!(decide(VoteMode::Centralized, &lone, &live, 6), None);
        let all = votes(&live.iter().map(|n| (*n, 0xEE)).collect::<Vec<_>>());
        assert_eq!(
            decide(VoteMode::Unanimous, &all, &live, 1).map(|t| t.winner),
            Some(0xEE)
        );
    }

    #[test]
    fn dead_modules_do_not_vote() {
        let v = votes(&[(1, 0xA5), (2, 0xA5), (9, 0x3C), (8, 0x3C), (7, 0x3C)]);
        assert_eq!(
            decide(VoteMode::Majority, &v, &[1, 2, 3], 1).map(|t| t.winner),
            Some(0xA5)
        );
    }

    #[test]
    fn a_lying_minority_heard_first_does_not_win_against_the_known_swarm() {
        // 5 known, 2 liars (0xC3) rejoin first: 2 of 3 live, but not 2 of 5.
        let v = votes(&[(1, 0xC3), (3, 0xC3), (0, 0xA5)]);
        assert_eq!(
            decide(VoteMode::Majority, &v, &[0, 1, 3], 0).map(|t| t.winner),
            Some(0xC3)
        );
        assert_eq!(decide_of(VoteMode::Majority, &v, &[0, 1, 3], 0, 5), None);
        let all = votes(&[(1, 0xC3), (3, 0xC3), (0, 0xA5), (2, 0xA5), (4, 0xA5)]);
        assert_eq!(
            decide_of(VoteMode::Majority, &all, &[0, 1, 2, 3, 4], 0, 5).map(|t| t.winner),
            Some(0xA5)
        );
    }
}
