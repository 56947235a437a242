//! From the modules' 1 x 7 sighting arrays to the port adjacency matrix (dissertation 3.4-3.5), with
//! every missing or contradictory sighting named instead of guessed.
//!
//! Row i of the matrix is the receiving module: entry (i, j) is the port through which module
//! i sees module j. The same id on faces 1 and 2 is port 8, 3 and 4 port 9, 5 and 6 port 10.
//! A sighting must be mutual (a port touches a port) and a two-face link must meet a
//! two-face link; a module nobody sees and who sees nobody is cut off. Each problem names the talkers whose round should run again.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt;

use bus::NodeId;

/// A sighting that is missing or contradicts another.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Problem {
    /// The module never answered "give me all of your neighbor data".
    Silent { node: NodeId },
    /// `node` saw an id through `port` that is not a module of this robot.
    UnknownId { node: NodeId, port: u8, seen: u8 },
    /// `node` saw `seen` through ports that cannot be one link (a port touches one port).
    ManyPorts {
        node: NodeId,
        seen: NodeId,
        ports: Vec<u8>,
    },
    /// `seer` sees `seen` through `port`, but `seen` never saw `seer`.
    OneSided {
        seer: NodeId,
        port: u8,
        seen: NodeId,
    },
    /// The two ends of a link are ports that cannot touch (a two-face link against one face).
    Unmatable {
        a: NodeId,
        port_a: u8,
        b: NodeId,
        port_b: u8,
    },
    /// These modules see no one and no one sees them, or they form an island.
    CutOff { nodes: Vec<NodeId> },
}

impl Problem {
    /// The talkers whose round, run again, could fill the gap.
    pub fn talkers(&self) -> Vec<NodeId> {
        match self {
            Problem::Silent { .. } => Vec::new(),
            Problem::UnknownId { node, .. } => vec![*node],
            Problem::ManyPorts { seen, .. } => vec![*seen],
            Problem::OneSided { seer, .. } => vec![*seer],
            Problem::Unmatable { a, b, .. } => vec![*a, *b],
            Problem::CutOff { nodes } => nodes.clone(),
        }
    }
}

impl fmt::Display for Problem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Problem::Silent { node } => {
                write!(f, "{node:#04x} did not report its neighbour data")
            }
            Problem::UnknownId { node, port, seen } => write!(
                f,
                "{node:#04x} saw {seen:#04x} through port {port}, which is no module of this robot"
            ),
            Problem::ManyPorts { node, seen, ports } => write!(
                f,
                "{node:#04x} saw {seen:#04x} through ports {ports:?}, which are not one link"
            ),
            Problem::OneSided { seer, port, seen } => write!(
                f,
                "{seer:#04x} sees {seen:#04x} through port {port}, but {seen:#04x} never saw \
                 {seer:#04x} (a broken IR receiver on {seen:#04x}, or lost blinks)"
            ),
            Problem::Unmatable {
                a,
                port_a,
                b,
                port_b,
            } => write!(
                f,
                "{a:#04x} port {port_a} and {b:#04x} port {port_b} cannot be the two ends of one link \
                 (a two-face link sighted through one face only)"
            ),
            Problem::CutOff { nodes } => {
                let ids: Vec<String> = nodes.iter().map(|n| format!("{n:#04x}")).collect();
                write!(
                    f,
                    "no sighting links {} to the rest of the robot",
                    ids.join(", ")
                )
            }
        }
    }
}

/// The matrix as assembled, in the order of `nodes`, and what is wrong with it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Assembled {
    pub nodes: Vec<NodeId>,
    pub rows: Vec<Vec<u8>>,
    pub problems: Vec<Problem>,
}

impl Assembled {
    pub fn is_complete(&self) -> bool {
        self.problems.is_empty()
    }

    /// Every talker a problem implicates, once each.
    pub fn talkers_to_retry(&self) -> Vec<NodeId> {
        let set: BTreeSet<NodeId> = self.problems.iter().flat_map(|p| p.talkers()).collect();
        set.into_iter().collect()
    }
}

/// The port a set of faces sighting one neighbour amounts to.
fn link_port(faces: &[u8]) -> Option<u8> {
    match faces {
        [p] => Some(*p),
        [1, 2] => Some(8),
        [3, 4] => Some(9),
        [5, 6] => Some(10),
        _ => None,
    }
}

/// Builds the matrix of `nodes` (ascending) from their reports (`None` = never reported).
pub fn assemble(nodes: &[NodeId], reports: &BTreeMap<NodeId, Option<[NodeId; 7]>>) -> Assembled {
    let index: BTreeMap<NodeId, usize> = nodes.iter().enumerate().map(|(i, n)| (*n, i)).collect();
    let n = nodes.len();
    let mut rows = vec![vec![0u8; n]; n];
    let mut problems = Vec::new();
    for (i, node) in nodes.iter().enumerate() {
        let Some(Some(sighted)) = reports.get(node) else {
            problems.push(Problem::Silent { node: *node });
            continue;
        };
        let mut faces_of: BTreeMap<NodeId, Vec<u8>> = BTreeMap::new();
        for (k, seen) in sighted.iter().enumerate() {
            if *seen != 0 {
                faces_of.entry(*seen).or_default().push(k as u8 + 1);
            }
        }
        for (seen, faces) in faces_of {
            let Some(&j) = index.get(&seen).filter(|_| seen != *node) else {
                problems.push(Problem::UnknownId {
                    node: *node,
                    port: faces[0],
                    seen,
                });
                continue;
            };
            match link_port(&faces) {
                Some(p) => rows[i][j] = p,
                None => problems.push(Problem::ManyPorts {
                    node: *node,
                    seen,
                    ports: faces,
                }),
            }
        }
    }
    let reported = |k: usize| matches!(reports.get(&nodes[k]), Some(Some(_)));
    for i in 0..n {
        for j in 0..n {
            let (a, b) = (rows[i][j], rows[j][i]);
            if a != 0 && b == 0 && reported(j) {
                problems.push(Problem::OneSided {
                    seer: nodes[i],
                    port: a,
                    seen: nodes[j],
                });
            }
            // Only the mismatch discovery itself can cause is flagged: a two-face link seen
            // through one face. (Other odd pairs are the robot's, as its file says.)
            if i < j && a != 0 && b != 0 && (a >= 8) != (b >= 8) {
                problems.push(Problem::Unmatable {
                    a: nodes[i],
                    port_a: a,
                    b: nodes[j],
                    port_b: b,
                });
            }
        }
    }
    // Islands: everything not reachable from the first reporting module over any sighting.
    if n > 1 {
        let mut seen = vec![false; n];
        let mut stack = vec![0usize];
        seen[0] = true;
        while let Some(i) = stack.pop() {
            for j in 0..n {
                if !seen[j] && (rows[i][j] != 0 || rows[j][i] != 0) {
                    seen[j] = true;
                    stack.push(j);
                }
            }
        }
        let cut: Vec<NodeId> = (0..n).filter(|k| !seen[*k]).map(|k| nodes[k]).collect();
        if !cut.is_empty() {
            problems.push(Problem::CutOff { nodes: cut });
        }
    }
    Assembled {
        nodes: nodes.to_vec(),
        rows,
        problems,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn reports(list: &[(NodeId, [NodeId; 7])]) -> BTreeMap<NodeId, Option<[NodeId; 7]>> {
        list.iter().map(|(n, s)| (*n, Some(*s))).collect()
    }

    #[test]
    fn the_seed_fig_3_3_example() {
        // Module 1 sees 2 through port 9 (faces 3+4); 2 sees 1 through 8 (faces 1+2) and 3
        // through 5; 3 sees 2 through 7.
        let r = reports(&[
            (1, [0, 0, 2, 2, 0, 0, 0]),
            (2, [1, 1, 0, 0, 3, 0, 0]),
            (3, [0, 0, 0, 0, 0, 0, 2]),
        ]);
        let a = assemble(&[1, 2, 3], &r);
        assert!(a.is_complete(), "{:?}", a.problems);
        assert_eq!(a.rows, vec![vec![0, 9, 0], vec![8, 0, 5], vec![0, 7, 0]]);
    }

    #[test]
    fn a_broken_receiver_is_named_not_guessed() {
        // 3's receiver facing 2 is broken: 2 sees 3, 3 sees nothing.
        let r = reports(&[
            (1, [0, 0, 0, 0, 0, 0, 2]),
            (2, [1, 0, 0, 0, 0, 0, 3]),
            (3, [0; 7]),
        ]);
        let a = assemble(&[1, 2, 3], &r);
        assert_eq!(
            a.problems,
            vec![Problem::OneSided {
                seer: 2,
                port: 7,
                seen: 3
            }]
        );
        assert_eq!(a.talkers_to_retry(), vec![2]);
        assert!(a.problems[0].to_string().contains("0x03 never saw 0x02"));
    }

    #[test]
    fn silent_unknown_split_and_half_seen_two_face_links() {
        let r: BTreeMap<NodeId, Option<[NodeId; 7]>> = [
            (1, Some([0x55, 0, 2, 0, 0, 0, 0])),
            (2, Some([1, 0, 0, 0, 0, 0, 0])),
            (3, None),
        ]
        .into_iter()
        .collect();
        let a = assemble(&[1, 2, 3], &r);
        assert!(a.problems.contains(&Problem::Silent { node: 3 }));
        assert!(a.problems.contains(&Problem::UnknownId {
            node: 1,
            port: 1,
            seen: 0x55
        }));
        assert!(a.problems.contains(&Problem::CutOff { nodes: vec![3] }));
        // 1 sees 2 through faces 3+4 (port 9) but 2 saw 1 through face 1 only.
        let r = reports(&[(1, [0, 0, 2, 2, 0, 0, 0]), (2, [1, 0, 0, 0, 0, 0, 0])]);
        let a = assemble(&[1, 2], &r);
        assert!(matches!(a.problems[..], [Problem::Unmatable { .. }]));
        let r = reports(&[(1, [2, 0, 2, 0, 0, 0, 0]), (2, [1, 0, 0, 0, 0, 0, 0])]);
        let a = assemble(&[1, 2], &r);
        assert!(matches!(a.problems[0], Problem::ManyPorts { .. }), "{a:?}");
        // ... and with that entry left empty, 2's sighting of 1 is one-sided too.
        assert!(matches!(a.problems[1], Problem::OneSided { seer: 2, .. }));
    }
}
