//! Seeded generators of CKBot-valid robot shapes, for tests and benchmarks.
//!
//! Every generated robot is connected, uses only single ports 1-7, never uses one port twice on a
//! module, and only mates faces that can mate ([`crate::matrix::ports_can_mate`]), so it loads
//! without warnings. Randomness comes from the project's one seeded generator ([`bus::rng::Rng`],
//! splitmix64) so results are the same on every machine for a given seed.

use crate::matrix::{PortAdjacencyMatrix, ports_can_mate};

/// The shape generators' stream: [`bus::rng::Rng`] on a seed salted for shapes (so a shape seed
/// and a run seed of the same number do not draw the same numbers).
#[derive(Debug, Clone)]
pub struct SeedRng(bus::rng::Rng);

impl SeedRng {
    /// A generator for `seed`.
    pub fn new(seed: u64) -> Self {
        SeedRng(bus::rng::Rng::new(seed ^ 0x5DEE_CE66_D1CE_4E5B))
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0.next_u64()
    }

    /// Uniform in `0..n` (n > 0).
    pub fn below(&mut self, n: usize) -> usize {
        self.0.below_wide(n)
    }

    /// Fisher-Yates shuffle.
    pub fn shuffle<T>(&mut self, v: &mut [T]) {
        for i in (1..v.len()).rev() {
            let j = self.below(i + 1);
            v.swap(i, j);
        }
    }

    /// A uniformly random permutation of `0..n`.
    pub fn permutation(&mut self, n: usize) -> Vec<usize> {
        let mut p: Vec<usize> = (0..n).collect();
        self.shuffle(&mut p);
        p
    }
}

/// The benchmark and test families.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Family {
    /// A head-to-tail chain.
    Snake,
    /// A closed chain.
    Ring,
    /// A chain with a leg on each side of every spine module.
    Centipede,
    /// A square grid.
    Plane,
    /// A grid closed in both directions.
    Torus,
    /// A random tree with at most 4 links per module.
    RandomTree,
    /// A complete binary tree.
    BinaryTree,
    /// A random connected graph with at most 4 links per module.
    RandomSparse,
}

impl Family {
    /// All families.
    pub const ALL: [Family; 8] = [
        Family::Snake,
        Family::Ring,
        Family::Centipede,
        Family::Plane,
        Family::Torus,
        Family::RandomTree,
        Family::BinaryTree,
        Family::RandomSparse,
    ];

    /// A short name.
    pub fn name(self) -> &'static str {
        match self {
            Family::Snake => "snake",
            Family::Ring => "ring",
            Family::Centipede => "centipede",
            Family::Plane => "plane",
            Family::Torus => "torus",
            Family::RandomTree => "random-tree",
            Family::BinaryTree => "binary-tree",
            Family::RandomSparse => "random-sparse",
        }
    }

    /// A robot of this family with about `n` modules (grids round to a rectangle).
    pub fn build(self, n: usize, seed: u64) -> PortAdjacencyMatrix {
        let mut rng = SeedRng::new(seed);
        let links = match self {
            Family::Snake => chain(n, false),
            Family::Ring => chain(n.max(3), true),
            Family::Centipede => centipede(n),
            Family::Plane => grid(n, false),
            Family::Torus => grid(n.max(9), true),
            Family::RandomTree => Builder::random_tree(n, 4, &mut rng).links,
            Family::BinaryTree => binary_tree(n),
            Family::RandomSparse => {
                let mut b = Builder::random_tree(n, 4, &mut rng);
                b.add_random_links(n / 2, 4, &mut rng);
                b.links
            }
        };
        let n = links
            .iter()
            .map(|l| l.0.max(l.1) + 1)
            .max()
            .unwrap_or(1)
            .max(1);
        PortAdjacencyMatrix::from_links(n, &links).expect("generated robots are valid")
    }
}

type Links = Vec<(usize, usize, u8, u8)>;

fn chain(n: usize, closed: bool) -> Links {
    let mut l: Links = (0..n.saturating_sub(1)).map(|i| (i, i + 1, 7, 1)).collect();
    if closed && n >= 3 {
        l.push((n - 1, 0, 7, 1));
    }
    l
}

fn centipede(n: usize) -> Links {
    let spine = n.div_ceil(3).max(1);
    let mut l = chain(spine, false);
    let mut next = spine;
    for s in 0..spine {
        for port in [3u8, 5] {
            if next < n {
                l.push((s, next, port, 7));
                next += 1;
            }
        }
    }
    l
}

fn grid(n: usize, torus: bool) -> Links {
    let w = ((n as f64).sqrt().floor() as usize).max(if torus { 3 } else { 1 });
    let h = if torus { (n / w).max(3) } else { n.div_ceil(w) };
    let count = if torus { w * h } else { n };
    let id = |r: usize, c: usize| r * w + c;
    let mut l = Links::new();
    for r in 0..h {
        for c in 0..w {
            let v = id(r, c);
            if v >= count {
                continue;
            }
            // east: port 1 meets the neighbour's port 3; south: port 2 meets port 4.
            if c + 1 < w && id(r, c + 1) < count {
                l.push((v, id(r, c + 1), 1, 3));
            } else if torus {
                l.push((v, id(r, 0), 1, 3));
            }
            if r + 1 < h && id(r + 1, c) < count {
                l.push((v, id(r + 1, c), 2, 4));
            } else if torus {
                l.push((v, id(0, c), 2, 4));
            }
        }
    }
    l
}

fn binary_tree(n: usize) -> Links {
    let mut l = Links::new();
    for v in 1..n {
        let parent = (v - 1) / 2;
        let port = if v % 2 == 1 { 1 } else { 3 };
        l.push((parent, v, port, 7));
    }
    l
}

/// Grows random robots port by port.
struct Builder {
    free: Vec<Vec<u8>>,
    links: Links,
    adj: Vec<Vec<usize>>,
}

impl Builder {
    fn new() -> Self {
        Builder {
            free: Vec::new(),
            links: Vec::new(),
            adj: Vec::new(),
        }
    }

    fn add_module(&mut self) -> usize {
        self.free.push((1..=7).collect());
        self.adj.push(Vec::new());
        self.free.len() - 1
    }

    /// Links `a` and `b` through random free ports that can mate; false if impossible.
    fn link(&mut self, a: usize, b: usize, rng: &mut SeedRng) -> bool {
        let mut pairs = Vec::new();
        for &p in &self.free[a] {
            for &q in &self.free[b] {
                if ports_can_mate(p, q) {
                    pairs.push((p, q));
                }
            }
        }
        if pairs.is_empty() {
            return false;
        }
        let (p, q) = pairs[rng.below(pairs.len())];
        self.free[a].retain(|&x| x != p);
        self.free[b].retain(|&x| x != q);
        self.links.push((a, b, p, q));
        self.adj[a].push(b);
        self.adj[b].push(a);
        true
    }

    fn random_tree(n: usize, max_degree: usize, rng: &mut SeedRng) -> Builder {
        let mut b = Builder::new();
        b.add_module();
        let mut open: Vec<usize> = vec![0];
        for _ in 1..n.max(1) {
            let v = b.add_module();
            loop {
                let k = rng.below(open.len());
                let u = open[k];
                if b.link(u, v, rng) {
                    if b.adj[u].len() >= max_degree {
                        open.swap_remove(k);
                    }
                    break;
                }
                open.swap_remove(k);
            }
            open.push(v);
        }
        b
    }

    fn add_random_links(&mut self, count: usize, max_degree: usize, rng: &mut SeedRng) {
        let n = self.free.len();
        let mut tries = 0;
        let mut added = 0;
        while added < count && tries < count * 20 && n > 2 {
            tries += 1;
            let a = rng.below(n);
            let b = rng.below(n);
            if a == b
                || self.adj[a].len() >= max_degree
                || self.adj[b].len() >= max_degree
                || self.adj[a].contains(&b)
            {
                continue;
            }
            if self.link(a, b, rng) {
                added += 1;
            }
        }
    }
}

/// A random robot of any family-like kind with `n` modules (trees and sparse graphs mixed),
/// as used for the dissertation's "library of random configurations" (fig. 3.8).
pub fn random_robot(n: usize, rng: &mut SeedRng) -> PortAdjacencyMatrix {
    let mut b = Builder::random_tree(n, 4, rng);
    let extra = rng.below(n / 3 + 1);
    b.add_random_links(extra, 4, rng);
    PortAdjacencyMatrix::from_links(n, &b.links).expect("generated robots are valid")
}

/// `m` relabelled by a random permutation; returns the new matrix and the permutation `p`
/// (module `i` of `m` is module `p[i]` of the result).
/// A benchmark library: `count` random robots named `<prefix><index>` (the index padded to
/// `width` digits), each of `sizes(rng)` modules, as [`crate::Library::from_configs`] takes them.
pub fn random_library(
    count: usize,
    prefix: &str,
    width: usize,
    rng: &mut SeedRng,
    mut sizes: impl FnMut(&mut SeedRng) -> usize,
) -> Vec<(crate::ckbot::CkbotConfig, Option<std::path::PathBuf>)> {
    (0..count)
        .map(|i| {
            let n = sizes(rng);
            let name = format!("{prefix}{i:0width$}");
            (
                crate::ckbot::CkbotConfig::bare(name, random_robot(n, rng)),
                None,
            )
        })
        .collect()
}

pub fn relabel(m: &PortAdjacencyMatrix, rng: &mut SeedRng) -> (PortAdjacencyMatrix, Vec<usize>) {
    let p = rng.permutation(m.len());
    (m.permuted(&p), p)
}
