//! Deciding from the shared votes (seed table 4.2).
//!
//! Every module holds the latest observation of every module, its own included. A decision
//! counts only the votes of live modules and compares them with the number of live modules.
//! Two-thirds mode adds a second round ([`Vector`], [`second_round`]): modules share which
//! supporters they hold, and decide on more than 2n/3 vectors each showing more than 2n/3.
//! A module that rejoins with an empty state counts its decided peers' answers instead
//! ([`rejoin_of`]).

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

impl VoteMode {
    /// The mode as a scenario file and the command line name it.
    pub fn name(self) -> &'static str {
        match self {
            VoteMode::Centralized => "centralized",
            VoteMode::Majority => "majority",
            VoteMode::TwoThirds => "two-thirds",
            VoteMode::Unanimous => "unanimous",
            VoteMode::Enthusiasm => "enthusiasm",
        }
    }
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

/// Agreeing answers a rejoining module needs before it adopts a decision: more than one, so
/// no single module (a liar) can hand its decision to a module that knows nothing.
pub const REJOIN_MIN_AGREEING: usize = 2;

/// A decided peer's answer to this module's boot-up heartbeat (state transfer on rejoin).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PeerState {
    pub command: u8,
    /// The last Go step the peer knows (None: it never heard one).
    pub step: Option<u16>,
}

/// The decision a module that (re)booted adopts from the answers of its decided `live` peers,
/// and the Go step to continue from; `known` is the largest swarm it has seen.
///
/// Only decided peers answer, so the rejoiners' empty state never counts against the
/// survivors: seven survivors that walk win over nine restarted modules that know nothing.
/// Against lying peers (a liar answers with its lie):
/// - the winner needs at least [`REJOIN_MIN_AGREEING`] answers, so one module alone never
///   gives a decision to a module that knows nothing (a rejoiner cut off with a liar, say);
/// - and more than half of the answers, so liars can never override what more honest
///   answering modules agree on, and a tie adopts nothing;
/// - in two-thirds mode also more than a third of the known swarm, so with at most (n-1)/3
///   liars at least one correct module vouches for it (that mode's promise);
/// - unanimous mode needs every answer to agree.
///
/// What it cannot do: when the liars outnumber the decided honest modules a rejoiner hears
/// (all honest ones restarted, say), it adopts the lie; counting cannot tell seven honest
/// survivors from seven liars. The next broadcast replaces such a decision, as it does any.
pub fn rejoin_of(
    mode: VoteMode,
    states: &BTreeMap<NodeId, PeerState>,
    live: &[NodeId],
    known: usize,
) -> Option<(Tally, Option<u16>)> {
    let answers: Vec<PeerState> = live.iter().filter_map(|n| states.get(n)).copied().collect();
    let mut counts: BTreeMap<u8, usize> = BTreeMap::new();
    for a in &answers {
        *counts.entry(a.command).or_default() += 1;
    }
    let best = counts.values().copied().max()?;
    let mut leaders = counts.iter().filter(|(_, c)| **c == best);
    let (&winner, &agreeing) = leaders.next()?;
    if leaders.next().is_some() {
        return None; // a split the rejoiner cannot settle: the count or the Go will
    }
    let total = live.len().max(known);
    let holds = agreeing >= REJOIN_MIN_AGREEING
        && agreeing * 2 > answers.len()
        && match mode {
            VoteMode::TwoThirds => agreeing * 3 > total,
            VoteMode::Unanimous => agreeing == answers.len(),
            _ => true,
        };
    if !holds {
        return None;
    }
    // The step most of the agreeing answers name (ties to the later step).
    let mut steps: BTreeMap<u16, usize> = BTreeMap::new();
    for a in answers.iter().filter(|a| a.command == winner) {
        if let Some(s) = a.step {
            *steps.entry(s).or_default() += 1;
        }
    }
    let step = steps
        .iter()
        .max_by(|a, b| a.1.cmp(b.1).then(a.0.cmp(b.0)))
        .map(|(s, _)| *s);
    Some((
        Tally {
            winner,
            agreeing,
            total,
        },
        step,
    ))
}

/// How many times a module repeats its vote vector for peers that ask (a peer asks by
/// repeating its own unchanged vector while it is short of the second-round count), per
/// change of its vector.
pub const ANSWERS_PER_VECTOR: u8 = 3;

/// One module's second-round vote vector: the command and the bitmap of the modules it holds
/// as voting it, by virtual id in its own view, in chunks of
/// [`bus::catalog::sensor_op::VECTOR_IDS_PER_FRAME`] ids (one CAN frame each).
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Vector {
    pub command: u8,
    chunks: BTreeMap<u8, u64>,
}

impl Vector {
    const PER: usize = bus::catalog::sensor_op::VECTOR_IDS_PER_FRAME;

    /// The vector of `command` with `supporters[i]` for virtual id `i + 1`.
    pub fn of(command: u8, supporters: &[bool]) -> Vector {
        let mut chunks = BTreeMap::new();
        for (k, part) in supporters.chunks(Self::PER).enumerate() {
            let bits = part
                .iter()
                .enumerate()
                .filter(|(_, s)| **s)
                .fold(0u64, |b, (i, _)| b | 1 << i);
            chunks.insert(k as u8, bits);
        }
        if chunks.is_empty() {
            chunks.insert(0, 0);
        }
        Vector { command, chunks }
    }

    /// Takes one received chunk; a chunk of another command starts a new vector.
    pub fn set_chunk(&mut self, command: u8, chunk: u8, bits: u64) {
        if command != self.command {
            self.command = command;
            self.chunks.clear();
        }
        self.chunks.insert(chunk, bits & ((1 << Self::PER) - 1));
    }

    /// The bits of one chunk, if it arrived.
    pub fn chunk(&self, chunk: u8) -> Option<u64> {
        self.chunks.get(&chunk).copied()
    }

    /// (chunk, bits) of every frame this vector takes.
    pub fn chunks(&self) -> impl Iterator<Item = (u8, u64)> + '_ {
        self.chunks.iter().map(|(k, b)| (*k, *b))
    }

    /// How many supporters it shows. (Only the count decides: virtual ids are each sender's
    /// own view, and a liar can set any bits it likes, so the bitmap proves nothing more; it
    /// is there for the trace and the views.)
    pub fn support(&self) -> usize {
        self.chunks.values().map(|b| b.count_ones() as usize).sum()
    }
}

/// The second-round decision: the command for which more than two thirds of `total` live
/// modules have vectors each showing more than two thirds of `total` support, and how many
/// such vectors there are. At most one command can qualify (two such sets of senders overlap).
pub fn second_round(
    vectors: &BTreeMap<NodeId, Vector>,
    live: &[NodeId],
    total: usize,
) -> Option<(u8, usize)> {
    let mut counts: BTreeMap<u8, usize> = BTreeMap::new();
    for n in live {
        if let Some(v) = vectors.get(n)
            && v.support() * 3 > total * 2
        {
            *counts.entry(v.command).or_default() += 1;
        }
    }
    counts.into_iter().find(|(_, k)| k * 3 > total * 2)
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

    #[test]
    fn second_round_needs_two_thirds_of_vectors_each_showing_two_thirds() {
        let yes = |n: usize| Vector::of(0xA5, &(0..7).map(|i| i < n).collect::<Vec<_>>());
        let live = [1, 2, 3, 4, 5, 6, 7];
        // 5 of 7 vectors show 5 of 7: decided.
        let mut v: BTreeMap<NodeId, Vector> = (1..=5).map(|n| (n, yes(5))).collect();
        assert_eq!(second_round(&v, &live, 7), Some((0xA5, 5)));
        // Only 4 vectors: 4 of 7 is not more than two thirds.
        v.remove(&5);
        assert_eq!(second_round(&v, &live, 7), None);
        // 5 vectors but one shows only 4 supporters: not enough.
        v.insert(5, yes(4));
        assert_eq!(second_round(&v, &live, 7), None);
        // Against the known swarm of 9, 5 vectors are not enough either.
        v.insert(5, yes(7));
        assert_eq!(second_round(&v, &live, 7), Some((0xA5, 5)));
        assert_eq!(second_round(&v, &live, 9), None);
        // Vectors of departed modules do not count.
        assert_eq!(second_round(&v, &live[..4], 7), None);
    }

    fn states(v: &[(NodeId, u8, u16)]) -> BTreeMap<NodeId, PeerState> {
        v.iter()
            .map(|(n, c, s)| {
                (
                    *n,
                    PeerState {
                        command: *c,
                        step: Some(*s),
                    },
                )
            })
            .collect()
    }

    #[test]
    fn the_survivors_decision_wins_over_the_rejoiners_empty_state() {
        // 16 known, 9 restarted with nothing, 7 survivors walking at step 43.
        let live: Vec<NodeId> = (1..=16).collect();
        let s = states(&(10..=16).map(|n| (n, 0xA5, 43)).collect::<Vec<_>>());
        let (t, step) = rejoin_of(VoteMode::Majority, &s, &live, 16).unwrap();
        assert_eq!(
            (t.winner, t.agreeing, t.total, step),
            (0xA5, 7, 16, Some(43))
        );
        // Answers of modules that are not live (yet) do not count.
        assert_eq!(rejoin_of(VoteMode::Majority, &s, &live[..9], 16), None);
    }

    #[test]
    fn a_lying_answer_never_overrides_what_the_other_answers_agree_on() {
        let live: Vec<NodeId> = (1..=7).collect();
        let mut s = states(&[(5, 0xA5, 43), (6, 0xA5, 43), (7, 0xC3, 900)]);
        let (t, step) = rejoin_of(VoteMode::Majority, &s, &live, 7).unwrap();
        assert_eq!(
            (t.winner, step),
            (0xA5, Some(43)),
            "the liar's step is not taken"
        );
        // One honest answer against one lie: a tie adopts nothing.
        s.remove(&6);
        assert_eq!(rejoin_of(VoteMode::Majority, &s, &live, 7), None);
        // One answer alone (a lone liar cut off with the rejoiner) is not enough either.
        s.remove(&5);
        assert_eq!(rejoin_of(VoteMode::Majority, &s, &live, 7), None);
        // Two-thirds mode needs more than a third of the known swarm behind the winner.
        let two = states(&[(5, 0xA5, 43), (6, 0xA5, 43)]);
        assert_eq!(rejoin_of(VoteMode::TwoThirds, &two, &live, 7), None);
        let three = states(&[(4, 0xA5, 43), (5, 0xA5, 43), (6, 0xA5, 43)]);
        assert!(rejoin_of(VoteMode::TwoThirds, &three, &live, 7).is_some());
        // Unanimous mode: one dissenting answer blocks it.
        let mixed = states(&[(4, 0xA5, 43), (5, 0xA5, 43), (6, 0xEE, 2)]);
        assert_eq!(rejoin_of(VoteMode::Unanimous, &mixed, &live, 7), None);
        assert!(rejoin_of(VoteMode::Unanimous, &three, &live, 7).is_some());
        assert_eq!(
            rejoin_of(VoteMode::Majority, &BTreeMap::new(), &live, 7),
            None
        );
    }

    #[test]
    fn vectors_split_into_40_id_frames_and_a_new_command_starts_afresh() {
        let all: Vec<bool> = vec![true; 100];
        let v = Vector::of(0xA5, &all);
        assert_eq!(v.chunks().count(), 3, "ceil(100 / 40)");
        assert_eq!(v.support(), 100);
        let mut r = Vector::default();
        for (k, b) in v.chunks() {
            r.set_chunk(0xA5, k, b);
        }
        assert_eq!(r.support(), 100);
        r.set_chunk(0x3C, 0, u64::MAX);
        assert_eq!(
            (r.command, r.support()),
            (0x3C, 40),
            "bits above 40 are ignored"
        );
        assert_eq!(Vector::of(0xA5, &[]).chunks().count(), 1);
    }
}
