//! The exact method: a canonical form of the port-labelled robot.
//!
//! Two robots are the same configuration iff their canonical codes are equal; the canonical
//! labellings then give the module mapping, and the search yields the automorphism group.
//! The code is a complete encoding of the relabelled matrix, so equal codes can never come from
//! different robots (no hashing shortcut decides a match).
//!
//! Each link `v -> u` carries the label `A[v][u] * 11 + A[u][v]`. Two paths:
//!
//! * **Port-distinct fast path.** Physically, a face touches at most one module, so in a
//!   connected robot whose links at every module have distinct labels, fixing one module fixes
//!   everything: a breadth-first walk from it, taking each module's links in label order, numbers
//!   every module canonically. The canonical form is the least walk code over the roots in one
//!   isomorphism-invariant class of modules. That class is found by colour refinement (iterated,
//!   hashed neighbourhood colours, stopped as soon as a class of size <= 2 appears or the
//!   partition is stable), so random trees usually need one walk. Walks that fall behind the best
//!   code so far stop early. A walk whose code equals the best is an automorphism; roots in the
//!   orbit of an already-walked root are skipped (automorphism pruning), so a ring or torus of
//!   10^4 modules needs two or three walks. Automorphisms here act freely (only the identity
//!   fixes a module), so the group order is the size of the best root's orbit. Cost:
//!   O((rounds + walks) * (n + m)), which for trees is the O(n log n)-or-better bound.
//! * **General path** (repeated labels at a module, e.g. port-7-to-everything textbook graphs,
//!   or a disconnected matrix): individualisation-refinement in the manner of nauty/Traces
//!   (McKay & Piperno, "Practical graph isomorphism II", 2014), written from the paper's
//!   description: equitable colour refinement with edge labels, target cell = first non-singleton
//!   cell, depth-first search over individualised vertices, leaf certificates compared to the
//!   first and best leaves, automorphisms from equal certificates, pruning by orbits of the
//!   pointwise stabiliser of the current prefix, and jumps back to the divergence point. The
//!   first path gives a base; the generators are a strong generating set for it.
//! * **Tree path** (a tree with repeated labels, e.g. a star of identical arms): AHU-style
//!   canonical naming of rooted subtrees from the centre (Aho, Hopcroft & Ullman), O(n log n).
//!   Identical sibling subtrees give the automorphisms: adjacent swaps per class of identical
//!   children (plus the swap of the two halves of a symmetric bicentre) form a strong generating
//!   set for the top-down base of class representatives, so a star of k identical arms has k!
//!   automorphisms counted in O(n) generators.

// One splitmix64 step (the project's one generator): a strong, fast 64-bit mixer.
use bus::rng::mix64 as mix;
use std::cmp::Ordering;

use crate::group::{AutomorphismGroup, Perm};
use crate::matrix::PortAdjacencyMatrix;

/// A canonical form with its labelling and the robot's automorphism group.
#[derive(Debug, Clone)]
pub struct CanonicalForm {
    /// `labelling[v]` is module `v`'s canonical index.
    pub labelling: Vec<u32>,
    /// Complete code of the canonically relabelled robot; equal iff the robots are isomorphic.
    pub code: Vec<u32>,
    /// A hash of `code`, for indexing.
    pub hash: u64,
    /// The automorphism group of the input robot (in the input's module numbering).
    pub group: AutomorphismGroup,
}

impl CanonicalForm {
    /// The mapping from this robot onto `other` (same shape): `mapping[i]` is the module of
    /// `other` that module `i` plays, so `A[i][k] == B[mapping[i]][mapping[k]]`. `None` if the
    /// robots differ.
    pub fn mapping_to(&self, other: &CanonicalForm) -> Option<Vec<usize>> {
        if self.code != other.code {
            return None;
        }
        let mut inv = vec![0usize; other.labelling.len()];
        for (v, &c) in other.labelling.iter().enumerate() {
            inv[c as usize] = v;
        }
        Some(self.labelling.iter().map(|&c| inv[c as usize]).collect())
    }
}

/// Computes the canonical form of a robot.
pub fn canonical_form(m: &PortAdjacencyMatrix) -> CanonicalForm {
    let g = Graph::new(m);
    let connected = m.components().len() == 1;
    if g.port_distinct() && connected {
        fast_path(&g)
    } else if connected && m.link_count() + 1 == m.len() {
        tree_path(&g)
    } else {
        general_path(&g)
    }
}

/// Compressed adjacency with link labels, each module's links sorted by label.
struct Graph {
    n: usize,
    off: Vec<u32>,
    nbr: Vec<u32>,
    lab: Vec<u8>,
}

impl Graph {
    fn new(m: &PortAdjacencyMatrix) -> Self {
        let n = m.len();
        let mut off = Vec::with_capacity(n + 1);
        let mut nbr = Vec::new();
        let mut lab = Vec::new();
        off.push(0u32);
        let mut tmp: Vec<(u8, u32)> = Vec::new();
        for v in 0..n {
            tmp.clear();
            tmp.extend(m.links_of(v).map(|(u, p, q)| (p * 11 + q, u as u32)));
            tmp.sort_unstable();
            for &(l, u) in &tmp {
                lab.push(l);
                nbr.push(u);
            }
            off.push(nbr.len() as u32);
        }
        Graph { n, off, nbr, lab }
    }

    #[inline]
    fn adj(&self, v: usize) -> std::ops::Range<usize> {
        self.off[v] as usize..self.off[v + 1] as usize
    }

    fn port_distinct(&self) -> bool {
        (0..self.n).all(|v| {
            let r = self.adj(v);
            self.lab[r].windows(2).all(|w| w[0] != w[1])
        })
    }
}

/// Hash of a code, for indexing only (equality is always decided on the code itself).
pub fn hash_code(code: &[u32]) -> u64 {
    let mut h = 0x243F_6A88_85A3_08D3u64 ^ code.len() as u64;
    for &c in code {
        h = mix(h ^ u64::from(c));
    }
    h
}

const TAG_FAST: u32 = 0xFA57;
const TAG_GENERAL: u32 = 0x6E4E;

/// Colour classes of `col`: returns (smallest class size, its colour, number of classes).
fn class_stats(col: &[u64], scratch: &mut Vec<u64>) -> (usize, u64, usize) {
    scratch.clear();
    scratch.extend_from_slice(col);
    scratch.sort_unstable();
    let mut best = (usize::MAX, 0u64);
    let mut classes = 0;
    let mut i = 0;
    while i < scratch.len() {
        let mut j = i + 1;
        while j < scratch.len() && scratch[j] == scratch[i] {
            j += 1;
        }
        classes += 1;
        if (j - i, scratch[i]) < best {
            best = (j - i, scratch[i]);
        }
        i = j;
    }
    (best.0, best.1, classes)
}

fn fast_path(g: &Graph) -> CanonicalForm {
    let n = g.n;
    // Colour refinement by hashing: colour = hash of own colour and the multiset of
    // (label, neighbour colour). A sum of mixed values is a multiset hash, so no sorting.
    let mut col: Vec<u64> = (0..n)
        .map(|v| {
            let mut h = mix(g.adj(v).len() as u64);
            for k in g.adj(v) {
                h = h.wrapping_add(mix(u64::from(g.lab[k]) + 1));
            }
            mix(h)
        })
        .collect();
    let mut scratch = Vec::with_capacity(n);
    let (mut min_size, mut min_col, mut classes) = class_stats(&col, &mut scratch);
    let mut next = vec![0u64; n];
    let mut rounds = 0;
    while min_size > 2 && rounds < 64 {
        for v in 0..n {
            let mut h = 0u64;
            for k in g.adj(v) {
                h = h.wrapping_add(mix(col[g.nbr[k] as usize] ^ (u64::from(g.lab[k]) << 56)));
            }
            next[v] = mix(col[v].rotate_left(17) ^ h);
        }
        std::mem::swap(&mut col, &mut next);
        rounds += 1;
        let (s, c, k) = class_stats(&col, &mut scratch);
        // Hash colours of a stable partition are renamed each round but the classes stay;
        // stop when the number of classes no longer grows.
        let stable = k == classes;
        min_size = s;
        min_col = c;
        classes = k;
        if stable {
            break;
        }
    }
    let targets: Vec<u32> = (0..n as u32)
        .filter(|&v| col[v as usize] == min_col)
        .collect();

    let mut walker = Walker::new(n);
    let mut best_code: Vec<u32> = Vec::new();
    let mut best_order: Vec<u32> = Vec::new();
    let mut best_root = u32::MAX;
    let mut gens: Vec<Perm> = Vec::new();
    // Union-find over modules for orbit pruning, and whether a component holds a walked root.
    let mut uf: Vec<u32> = (0..n as u32).collect();
    let mut walked = vec![false; n];
    for &r in &targets {
        let rr = uf_find(&mut uf, r);
        if walked[rr as usize] {
            continue;
        }
        let ord = walker.walk(
            g,
            r,
            if best_root == u32::MAX {
                None
            } else {
                Some(&best_code)
            },
        );
        match ord {
            Ordering::Greater => {}
            Ordering::Less => {
                best_code = walker.code.clone();
                best_order = walker.order.clone();
                best_root = r;
            }
            Ordering::Equal => {
                // sigma maps the best labelling onto this one: sigma(best_order[i]) = order[i].
                let mut sigma = vec![0u32; n];
                for i in 0..n {
                    sigma[best_order[i] as usize] = walker.order[i];
                }
                for (i, &j) in sigma.iter().enumerate() {
                    let a = uf_find(&mut uf, i as u32);
                    let b = uf_find(&mut uf, j);
                    if a != b {
                        uf[b as usize] = a;
                        walked[a as usize] |= walked[b as usize];
                    }
                }
                gens.push(sigma);
            }
        }
        let rr = uf_find(&mut uf, r);
        walked[rr as usize] = true;
    }
    let mut labelling = vec![0u32; n];
    for (i, &v) in best_order.iter().enumerate() {
        labelling[v as usize] = i as u32;
    }
    let group = AutomorphismGroup::from_base(n, vec![best_root], gens);
    let hash = hash_code(&best_code);
    CanonicalForm {
        labelling,
        code: best_code,
        hash,
        group,
    }
}

fn uf_find(uf: &mut [u32], mut x: u32) -> u32 {
    while uf[x as usize] != x {
        let p = uf[uf[x as usize] as usize];
        uf[x as usize] = p;
        x = p;
    }
    x
}

/// Breadth-first canonical walk from a root, comparing its code with a reference on the fly.
struct Walker {
    pos: Vec<u32>,
    order: Vec<u32>,
    code: Vec<u32>,
}

impl Walker {
    fn new(n: usize) -> Self {
        Walker {
            pos: vec![u32::MAX; n],
            order: Vec::with_capacity(n),
            code: Vec::new(),
        }
    }

    /// Walks from `root`; returns how its code compares with `reference` (Less if none).
    /// On Greater the walk stops early and `code`/`order` are incomplete.
    fn walk(&mut self, g: &Graph, root: u32, reference: Option<&Vec<u32>>) -> Ordering {
        for &v in &self.order {
            self.pos[v as usize] = u32::MAX;
        }
        self.order.clear();
        self.code.clear();
        self.code.push(TAG_FAST);
        self.code.push(g.n as u32);
        self.pos[root as usize] = 0;
        self.order.push(root);
        // While equal to the reference we compare each pushed word; once smaller, we only build.
        let mut state = if reference.is_some() {
            Ordering::Equal
        } else {
            Ordering::Less
        };
        let empty = Vec::new();
        let refc = reference.unwrap_or(&empty);
        let mut head = 0;
        while head < self.order.len() {
            let v = self.order[head] as usize;
            head += 1;
            let r = g.adj(v);
            let start = self.code.len();
            self.code.push(r.len() as u32);
            for k in r {
                let u = g.nbr[k] as usize;
                if self.pos[u] == u32::MAX {
                    self.pos[u] = self.order.len() as u32;
                    self.order.push(u as u32);
                }
                self.code.push(u32::from(g.lab[k]));
                self.code.push(self.pos[u]);
            }
            if state == Ordering::Equal {
                let end = self.code.len();
                let a = &self.code[start..end];
                let b = refc.get(start..end.min(refc.len())).unwrap_or(&[]);
                match a.cmp(b) {
                    Ordering::Equal => {}
                    Ordering::Less => state = Ordering::Less,
                    Ordering::Greater => return Ordering::Greater,
                }
            }
        }
        // Prefixes compared equal; the header pins n and m, so equal lengths follow.
        if state == Ordering::Equal && self.code[..2] != refc[..2] {
            return self.code[..2].cmp(&refc[..2]);
        }
        state
    }
}

// ---------------------------------------------------------------------------------------------
// General path: individualisation-refinement.

/// Refines a colouring (colours 0..k, order-preserving) until no cell splits.
///
/// A vertex's signature is its colour and a commutative hash of its (label, neighbour colour)
/// multiset; cells split by signature and the new cells are ordered by it. The hash is a
/// function of isomorphism-invariant data only, so the refined colouring stays invariant (a
/// collision merely leaves a cell coarser, never breaks canonicity; leaf certificates are exact).
fn refine(g: &Graph, col: &mut [u32]) {
    let n = g.n;
    let mut sig: Vec<(u32, u64, u32)> = Vec::with_capacity(n);
    let mut classes = count_classes(col);
    loop {
        sig.clear();
        for v in 0..n {
            let mut h = 0u64;
            for k in g.adj(v) {
                h = h.wrapping_add(mix(
                    (u64::from(g.lab[k]) << 32) | u64::from(col[g.nbr[k] as usize])
                ));
            }
            sig.push((col[v], h, v as u32));
        }
        sig.sort_unstable();
        let mut c = 0u32;
        for i in 0..n {
            if i > 0 && (sig[i].0, sig[i].1) != (sig[i - 1].0, sig[i - 1].1) {
                c += 1;
            }
            col[sig[i].2 as usize] = c;
        }
        let k = c as usize + 1;
        if k == classes {
            return;
        }
        classes = k;
    }
}

fn count_classes(col: &[u32]) -> usize {
    col.iter().copied().max().map_or(0, |m| m as usize + 1)
}

/// Makes colours dense 0..k while keeping their order.
fn normalise(col: &mut [u32]) {
    let mut vals: Vec<u32> = col.to_vec();
    vals.sort_unstable();
    vals.dedup();
    for c in col.iter_mut() {
        *c = vals.binary_search(c).expect("present") as u32;
    }
}

fn leaf_code(g: &Graph, col: &[u32]) -> Vec<u32> {
    let n = g.n;
    let mut inv = vec![0u32; n];
    for (v, &c) in col.iter().enumerate() {
        inv[c as usize] = v as u32;
    }
    let mut code = vec![TAG_GENERAL, n as u32];
    let mut row: Vec<(u32, u32)> = Vec::new();
    for &v in &inv {
        let r = g.adj(v as usize);
        code.push(r.len() as u32);
        row.clear();
        row.extend(r.map(|k| (col[g.nbr[k] as usize], u32::from(g.lab[k]))));
        row.sort_unstable();
        for &(u, l) in &row {
            code.push(u);
            code.push(l);
        }
    }
    code
}

struct Search<'g> {
    g: &'g Graph,
    first: Option<(Vec<u32>, Vec<u32>, Vec<u32>)>, // (code, colouring, path)
    best: Option<(Vec<u32>, Vec<u32>, Vec<u32>)>,
    gens: Vec<Perm>,
    base: Vec<u32>,
}

impl Search<'_> {
    /// Explores the node with colouring `col` reached by individualising `path`.
    /// Returns `Some(level)` to abandon everything below `level` (a jump after an automorphism).
    fn node(&mut self, col: Vec<u32>, path: &mut Vec<u32>, on_first_path: bool) -> Option<usize> {
        let n = self.g.n;
        let level = path.len();
        let k = count_classes(&col);
        if k == n {
            return self.leaf(col, path);
        }
        // Target cell: the first (lowest colour) non-singleton cell.
        let mut size = vec![0u32; k];
        for &c in &col {
            size[c as usize] += 1;
        }
        let target = size.iter().position(|&s| s > 1).expect("not discrete") as u32;
        let cell: Vec<u32> = (0..n as u32)
            .filter(|&v| col[v as usize] == target)
            .collect();
        if on_first_path {
            self.base.push(cell[0]);
        }
        let mut explored: Vec<u32> = Vec::new();
        // Orbits of the generators fixing `path`, kept incrementally: built at the second
        // child, then extended by each generator found since.
        let mut uf: Vec<u32> = Vec::new();
        let mut applied = 0;
        for (idx, &v) in cell.iter().enumerate() {
            if idx > 0 {
                if uf.is_empty() {
                    uf = (0..n as u32).collect();
                }
                for g in &self.gens[applied..] {
                    if path.iter().all(|&x| g[x as usize] == x) {
                        for (i, &j) in g.iter().enumerate() {
                            let a = uf_find(&mut uf, i as u32);
                            let b = uf_find(&mut uf, j);
                            if a != b {
                                uf[b as usize] = a;
                            }
                        }
                    }
                }
                applied = self.gens.len();
                // Prune v if an explored child lies in its orbit under the stabiliser of `path`.
                let rv = uf_find(&mut uf, v);
                if explored.iter().any(|&w| uf_find(&mut uf, w) == rv) {
                    continue;
                }
            }
            explored.push(v);
            let mut child: Vec<u32> = col.iter().map(|&c| 2 * c + 1).collect();
            child[v as usize] = 2 * target;
            normalise(&mut child);
            refine(self.g, &mut child);
            path.push(v);
            let jump = self.node(child, path, on_first_path && idx == 0);
            path.pop();
            if let Some(l) = jump
                && l < level
            {
                return Some(l);
            }
        }
        None
    }

    fn leaf(&mut self, col: Vec<u32>, path: &[u32]) -> Option<usize> {
        let code = leaf_code(self.g, &col);
        let Some((fcode, fcol, fpath)) = &self.first else {
            self.first = Some((code.clone(), col.clone(), path.to_vec()));
            self.best = Some((code, col, path.to_vec()));
            return None;
        };
        let n = self.g.n;
        let automorphism = |other: &[u32]| -> Perm {
            // sigma maps the other leaf's labelling onto this one.
            let mut inv = vec![0u32; n];
            for (v, &c) in col.iter().enumerate() {
                inv[c as usize] = v as u32;
            }
            other.iter().map(|&c| inv[c as usize]).collect()
        };
        let common = |a: &[u32]| a.iter().zip(path).take_while(|(x, y)| x == y).count();
        if &code == fcode {
            let sigma = automorphism(fcol);
            let jump = common(fpath);
            self.gens.push(sigma);
            return Some(jump);
        }
        let (bcode, bcol, bpath) = self.best.as_ref().expect("set with first");
        match code.cmp(bcode) {
            Ordering::Equal => {
                let sigma = automorphism(bcol);
                let jump = common(bpath);
                self.gens.push(sigma);
                Some(jump)
            }
            Ordering::Less => {
                self.best = Some((code, col, path.to_vec()));
                None
            }
            Ordering::Greater => None,
        }
    }
}

fn general_path(g: &Graph) -> CanonicalForm {
    let n = g.n;
    // Initial colours: the sorted label multiset of each module (an invariant), ranked.
    let mut keys: Vec<(Vec<u8>, u32)> = (0..n)
        .map(|v| (g.adj(v).map(|k| g.lab[k]).collect::<Vec<u8>>(), v as u32))
        .collect();
    keys.sort_unstable();
    let mut col = vec![0u32; n];
    let mut c = 0u32;
    for i in 0..n {
        if i > 0 && keys[i].0 != keys[i - 1].0 {
            c += 1;
        }
        col[keys[i].1 as usize] = c;
    }
    refine(g, &mut col);
    let mut s = Search {
        g,
        first: None,
        best: None,
        gens: Vec::new(),
        base: Vec::new(),
    };
    let mut path = Vec::new();
    s.node(col, &mut path, true);
    let (code, bcol, _) = s.best.take().expect("a leaf exists");
    let group = AutomorphismGroup::from_base(n, s.base, s.gens);
    let hash = hash_code(&code);
    CanonicalForm {
        labelling: bcol,
        code,
        hash,
        group,
    }
}

// ---------------------------------------------------------------------------------------------
// Tree path: canonical naming of rooted subtrees.

const TAG_TREE: u32 = 0x7EE5;

fn tree_path(g: &Graph) -> CanonicalForm {
    let n = g.n;
    // Centres by peeling leaves.
    let mut deg: Vec<usize> = (0..n).map(|v| g.adj(v).len()).collect();
    let mut layer: Vec<usize> = (0..n).filter(|&v| deg[v] <= 1).collect();
    let mut left = n;
    while left > 2 {
        left -= layer.len();
        let mut next = Vec::new();
        for &v in &layer {
            for k in g.adj(v) {
                let u = g.nbr[k] as usize;
                deg[u] -= 1;
                if deg[u] == 1 {
                    next.push(u);
                }
            }
        }
        layer = next;
    }
    let centres = layer; // one or two
    // Parent pointers and BFS order from the centre(s); a bicentre's two halves exclude each other.
    let mut parent = vec![u32::MAX; n];
    let mut order: Vec<usize> = centres.clone();
    for &c in &centres {
        parent[c] = c as u32;
    }
    let mut head = 0;
    while head < order.len() {
        let v = order[head];
        head += 1;
        for k in g.adj(v) {
            let u = g.nbr[k] as usize;
            if parent[u] == u32::MAX {
                parent[u] = v as u32;
                order.push(u);
            }
        }
    }
    let is_child = |v: usize, u: usize| parent[u] as usize == v && u != v;
    // Heights bottom-up, then canonical names height by height (names ordered by (height, key)).
    let mut height = vec![0u32; n];
    for &v in order.iter().rev() {
        let p = parent[v] as usize;
        if p != v {
            height[p] = height[p].max(height[v] + 1);
        }
    }
    let mut by_height: Vec<usize> = (0..n).collect();
    by_height.sort_by_key(|&v| height[v]);
    let mut name = vec![0u32; n];
    let mut next_name = 0u32;
    let mut i = 0;
    while i < n {
        let h = height[by_height[i]];
        let mut j = i;
        let mut keyed: Vec<(Vec<u32>, usize)> = Vec::new();
        while j < n && height[by_height[j]] == h {
            let v = by_height[j];
            let mut key: Vec<(u32, u32)> = g
                .adj(v)
                .filter(|&k| is_child(v, g.nbr[k] as usize))
                .map(|k| (u32::from(g.lab[k]), name[g.nbr[k] as usize]))
                .collect();
            key.sort_unstable();
            keyed.push((key.into_iter().flat_map(|(a, b)| [a, b]).collect(), v));
            j += 1;
        }
        keyed.sort();
        for t in 0..keyed.len() {
            if t > 0 && keyed[t].0 != keyed[t - 1].0 {
                next_name += 1;
            }
            name[keyed[t].1] = next_name;
        }
        next_name += 1;
        i = j;
    }
    // Children of each vertex in canonical order: (link label, name, vertex id as tie-break).
    let children = |v: usize| -> Vec<(u32, u32, usize)> {
        let mut c: Vec<(u32, u32, usize)> = g
            .adj(v)
            .filter(|&k| is_child(v, g.nbr[k] as usize))
            .map(|k| {
                (
                    u32::from(g.lab[k]),
                    name[g.nbr[k] as usize],
                    g.nbr[k] as usize,
                )
            })
            .collect();
        c.sort_unstable();
        c
    };
    // Root order: a bicentre's halves by (label towards the other centre, name).
    let link_label = |a: usize, b: usize| -> u32 {
        g.adj(a)
            .find(|&k| g.nbr[k] as usize == b)
            .map_or(0, |k| u32::from(g.lab[k]))
    };
    let mut roots = centres.clone();
    let mut symmetric_halves = false;
    if roots.len() == 2 {
        let (a, b) = (roots[0], roots[1]);
        let ka = (link_label(a, b), name[a]);
        let kb = (link_label(b, a), name[b]);
        if kb < ka {
            roots.swap(0, 1);
        }
        symmetric_halves = ka == kb;
    }
    // Canonical labelling: breadth-first from the roots, children in canonical order.
    let mut pos = vec![u32::MAX; n];
    let mut bfs: Vec<usize> = roots.clone();
    for (i, &r) in roots.iter().enumerate() {
        pos[r] = i as u32;
    }
    let mut head = 0;
    while head < bfs.len() {
        let v = bfs[head];
        head += 1;
        for (_, _, u) in children(v) {
            pos[u] = bfs.len() as u32;
            bfs.push(u);
        }
    }
    let mut code = leaf_code(g, &pos);
    code[0] = TAG_TREE;
    // Generators: swaps of identical sibling subtrees (and of symmetric halves), with the
    // top-down base of class representatives.
    let preorder = |r: usize| -> Vec<u32> {
        let mut out = Vec::new();
        let mut stack = vec![r];
        while let Some(v) = stack.pop() {
            out.push(v as u32);
            for (_, _, u) in children(v).into_iter().rev() {
                stack.push(u);
            }
        }
        out
    };
    let swap = |a: usize, b: usize| -> Perm {
        let mut p: Perm = (0..n as u32).collect();
        for (&x, &y) in preorder(a).iter().zip(&preorder(b)) {
            p[x as usize] = y;
            p[y as usize] = x;
        }
        p
    };
    let mut base = Vec::new();
    let mut gens = Vec::new();
    if symmetric_halves {
        base.push(roots[0] as u32);
        gens.push(swap(roots[0], roots[1]));
    }
    for &v in &bfs {
        let ch = children(v);
        let mut s = 0;
        while s < ch.len() {
            let mut e = s + 1;
            while e < ch.len() && (ch[e].0, ch[e].1) == (ch[s].0, ch[s].1) {
                e += 1;
            }
            for t in s..e.saturating_sub(1) {
                base.push(ch[t].2 as u32);
                gens.push(swap(ch[t].2, ch[t + 1].2));
            }
            s = e;
        }
    }
    let group = AutomorphismGroup::from_base(n, base, gens);
    let hash = hash_code(&code);
    CanonicalForm {
        labelling: pos,
        code,
        hash,
        group,
    }
}
