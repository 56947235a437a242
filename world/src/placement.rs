//! Which module process plays which row of a shape's ConnMatrix, and the links that makes.
//!
//! A robot has a pool of module processes with node ids drawn at random from the run's seed
//! (distinct, in `0x01..=0x7E`), so the robot's labels never follow the library's order and
//! recognition has to find the mapping. The first `n` rows of a shape of `n` modules are played
//! by pool modules chosen by [`assign`]; the rest of the pool is unplugged (a spare module in a
//! box). Row `i` of the matrix is node `ids[i]`, and each non-zero pair `(M[i][j], M[j][i])` is
//! one [`Link`] between those two modules' ports.
//!
//! Everything here is a pure function of (matrix, pool, seed, epoch), so the launcher (which
//! places the robot when it starts the processes) and the world (the ground truth, which
//! re-plugs the modules on a reconfiguration) compute the same placement without talking to
//! each other.

use std::collections::BTreeMap;

use bus::ModuleAddr;

use crate::ground::Link;

/// Lowest node id a robot module gets (0 is the CAN broadcast address, never a module).
pub const FIRST_ID: u8 = 0x01;
/// Highest node id a robot module gets (7-bit node field; 0x7F is left free).
pub const LAST_ID: u8 = 0x7E;
/// Largest pool of robot modules (every id in `FIRST_ID..=LAST_ID`).
pub const MAX_POOL: usize = (LAST_ID - FIRST_ID + 1) as usize;

/// Which module plays which row of a shape, and the links that makes.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Placement {
    /// `ids[i]`: the module playing row `i`.
    pub ids: Vec<ModuleAddr>,
    /// One link per non-zero pair of the matrix.
    pub links: Vec<Link>,
}

// One splitmix64 step, the project's one generator ([`bus::rng`]).
use bus::rng::mix64 as mix;

/// Fisher-Yates with a stream of chained splitmix64 steps. The placement must never change
/// between versions for a given seed, or recorded runs stop replaying, so this keeps its own
/// chaining (each step mixes the previous output) instead of `Rng`'s counter.
fn shuffle<T>(v: &mut [T], seed: u64) {
    let mut s = seed;
    for i in (1..v.len()).rev() {
        s = mix(s);
        let j = (s % (i as u64 + 1)) as usize;
        v.swap(i, j);
    }
}

/// `n` distinct node ids in `FIRST_ID..=LAST_ID`, in a seeded random order (`n` is capped at
/// [`MAX_POOL`]). The order matters: at epoch 0, row `i` is played by `pool[i]`.
pub fn pool_ids(n: usize, seed: u64) -> Vec<u8> {
    let mut all: Vec<u8> = (FIRST_ID..=LAST_ID).collect();
    shuffle(&mut all, seed ^ 0x0C4B_0715_0000_0001);
    all.truncate(n.min(MAX_POOL));
    all
}

/// The placement of a shape (`rows`, n x n) on the pool at reconfiguration `epoch`: epoch 0 is
/// the robot as the scenario starts it (row `i` = `pool[i]`); every later epoch is a fresh
/// seeded choice of `n` pool modules in a fresh order, as a person re-plugging modules would
/// pick them up. `rows.len()` must not exceed `pool.len()` (the caller checks; extra rows are
/// dropped rather than panicking).
pub fn assign(rows: &[Vec<u8>], pool: &[ModuleAddr], seed: u64, epoch: u32) -> Placement {
    let mut order = pool.to_vec();
    if epoch > 0 {
        shuffle(&mut order, mix(seed ^ mix(epoch as u64)));
    }
    let n = rows.len().min(order.len());
    order.truncate(n);
    let links = links_of(&rows[..n], &order);
    Placement { ids: order, links }
}

/// One link per non-zero pair `(M[i][j], M[j][i])`, `i < j`: port `M[i][j]` of `ids[i]` touches
/// port `M[j][i]` of `ids[j]`. A one-sided entry (the loader rejects those) is skipped.
pub fn links_of(rows: &[Vec<u8>], ids: &[ModuleAddr]) -> Vec<Link> {
    let n = rows.len().min(ids.len());
    let mut links = Vec::new();
    for i in 0..n {
        for j in (i + 1)..n {
            let (p, q) = (
                rows[i].get(j).copied().unwrap_or(0),
                rows[j].get(i).copied().unwrap_or(0),
            );
            if p != 0 && q != 0 {
                links.push(Link {
                    a: (ids[i], p),
                    b: (ids[j], q),
                });
            }
        }
    }
    links
}

/// The port adjacency matrix of `links` among `nodes`, rows and columns in ascending node-id
/// order (the order a controller that sorts the modules it hears discovers them in).
/// Returns (the sorted ids, the rows).
pub fn matrix_by_node_id(links: &[Link], nodes: &[ModuleAddr]) -> (Vec<ModuleAddr>, Vec<Vec<u8>>) {
    let mut ids = nodes.to_vec();
    ids.sort_unstable();
    ids.dedup();
    let index: BTreeMap<ModuleAddr, usize> = ids.iter().enumerate().map(|(i, n)| (*n, i)).collect();
    let mut rows = vec![vec![0u8; ids.len()]; ids.len()];
    for l in links {
        if let (Some(&i), Some(&j)) = (index.get(&l.a.0), index.get(&l.b.0)) {
            rows[i][j] = l.a.1;
            rows[j][i] = l.b.1;
        }
    }
    (ids, rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    const SNAKE: [[u8; 4]; 4] = [[0, 7, 0, 0], [1, 0, 7, 0], [0, 1, 0, 7], [0, 0, 4, 0]];

    fn snake() -> Vec<Vec<u8>> {
        SNAKE.iter().map(|r| r.to_vec()).collect()
    }

    /// A pool of `n` modules on segment 0, node ids from [`pool_ids`].
    fn pool(n: usize, seed: u64) -> Vec<ModuleAddr> {
        pool_ids(n, seed)
            .into_iter()
            .map(ModuleAddr::from)
            .collect()
    }

    #[test]
    fn pool_ids_are_distinct_nonzero_seeded_and_stable() {
        let a = pool_ids(126, 7);
        let mut s = a.clone();
        s.sort_unstable();
        s.dedup();
        assert_eq!(s.len(), 126);
        assert!(a.iter().all(|id| (FIRST_ID..=LAST_ID).contains(id)));
        assert_eq!(pool_ids(6, 7), pool_ids(6, 7));
        assert_ne!(pool_ids(6, 7), pool_ids(6, 8));
        assert_eq!(pool_ids(500, 1).len(), MAX_POOL);
        // The ids are not the library's order 1, 2, 3...
        assert_ne!(pool_ids(4, 1), vec![1, 2, 3, 4]);
    }

    #[test]
    fn rows_become_links_between_the_assigned_ids() {
        let pool = pool(6, 3);
        let p = assign(&snake(), &pool, 3, 0);
        assert_eq!(p.ids, pool[..4].to_vec(), "epoch 0: row i is pool[i]");
        assert_eq!(p.links.len(), 3);
        assert_eq!(
            p.links[2],
            Link {
                a: (pool[2], 7),
                b: (pool[3], 4)
            }
        );
        // Back to a matrix in row order: the same rows.
        let (ids, rows) = matrix_by_node_id(&p.links, &p.ids);
        let mut sorted = p.ids.clone();
        sorted.sort_unstable();
        assert_eq!(ids, sorted);
        for (i, a) in ids.iter().enumerate() {
            for (j, b) in ids.iter().enumerate() {
                let ri = p.ids.iter().position(|x| x == a).unwrap();
                let rj = p.ids.iter().position(|x| x == b).unwrap();
                assert_eq!(rows[i][j], SNAKE[ri][rj]);
            }
        }
    }

    #[test]
    fn later_epochs_pick_other_modules_deterministically() {
        let pool = pool(6, 3);
        let e1 = assign(&snake(), &pool, 3, 1);
        assert_eq!(e1, assign(&snake(), &pool, 3, 1));
        let differs = (1..6).any(|e| assign(&snake(), &pool, 3, e).ids != pool[..4].to_vec());
        assert!(differs);
        assert!(e1.ids.iter().all(|id| pool.contains(id)));
    }
}
