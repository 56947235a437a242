//! The port adjacency matrix of a CKBot robot (dissertation sec. 3.5).
//!
//! Entry `A[i][j]` is the IR port (1-10) through which module `i` sees module `j`, 0 for none.
//! Ports 8, 9, 10 are the two-face links (both ports 1+2, 3+4, 5+6). The matrix is generally not
//! symmetric: the two modules of a link usually see each other through different ports.
//!
//! The matrix is stored sparse (compressed rows, neighbours sorted by index) because real robots
//! have at most a handful of links per module while the benchmark goes to 10^4 modules, where a
//! dense n x n byte matrix would already be 100 MB.
//!
//! Construction validates what would make the robot meaningless (errors) and separately reports
//! what CKBot faces cannot physically do but real files still contain (warnings), so users can load
//! those files and see what is odd about them.

use std::fmt;

use crate::error::MatrixError;

/// Largest port number (two-face link through ports 5+6).
pub const MAX_PORT: u8 = 10;

/// A validated port adjacency matrix: square, entries 0..=10, zero diagonal, every link seen from
/// both sides, two-face links reciprocated by two-face links, and (unless built with
/// [`PortAdjacencyMatrix::from_rows_unconnected`]) connected.
#[derive(Clone, PartialEq, Eq)]
pub struct PortAdjacencyMatrix {
    n: usize,
    /// Row `i`'s links are `offsets[i]..offsets[i + 1]` in `nbr` / `port` / `back`.
    offsets: Vec<u32>,
    nbr: Vec<u32>,
    /// `A[i][nbr]`.
    port: Vec<u8>,
    /// `A[nbr][i]`, the port through which the neighbour sees `i`.
    back: Vec<u8>,
}

/// Something a CKBot cannot physically build, accepted because real files contain it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum MatrixWarning {
    /// Faces that cannot mate: ports 1, 3, 5 pair with 1/3/5/7; 2, 4, 6 with 2/4/6/7; 7 with any
    /// single port; 8 with 8; 9 with 10.
    ImpossiblePortPair {
        /// First module (0-based).
        a: usize,
        /// Second module (0-based).
        b: usize,
        /// `A[a][b]`.
        port_ab: u8,
        /// `A[b][a]`.
        port_ba: u8,
    },
    /// One module sees two neighbours through the same IR receiver (a face touches one module).
    PortConflict {
        /// The module (0-based).
        module: usize,
        /// The two neighbours.
        neighbours: (usize, usize),
        /// The ports through which it sees them.
        ports: (u8, u8),
    },
}

impl fmt::Display for MatrixWarning {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            MatrixWarning::ImpossiblePortPair {
                a,
                b,
                port_ab,
                port_ba,
            } => write!(
                f,
                "modules {a} and {b} touch through ports {port_ab} and {port_ba}, \
                 which CKBot faces cannot physically mate"
            ),
            MatrixWarning::PortConflict {
                module,
                neighbours,
                ports,
            } => write!(
                f,
                "module {module} sees modules {} and {} through overlapping ports {} and {}",
                neighbours.0, neighbours.1, ports.0, ports.1
            ),
        }
    }
}

/// True if a CKBot face on port `a` can mate with a face on port `b` (both non-zero).
pub fn ports_can_mate(a: u8, b: u8) -> bool {
    match a {
        1 | 3 | 5 => matches!(b, 1 | 3 | 5 | 7),
        2 | 4 | 6 => matches!(b, 2 | 4 | 6 | 7),
        7 => (1..=7).contains(&b),
        8 => b == 8,
        9 => b == 10,
        10 => b == 9,
        _ => false,
    }
}

/// IR receivers a port reading uses, as a bit set (bit p-1 for port p); 8-10 use two faces.
fn receivers(port: u8) -> u8 {
    match port {
        1..=7 => 1 << (port - 1),
        8 => 0b11,
        9 => 0b1100,
        10 => 0b11_0000,
        _ => 0,
    }
}

fn is_two_face(p: u8) -> bool {
    (8..=10).contains(&p)
}

impl PortAdjacencyMatrix {
    /// Builds and validates a matrix from dense rows. Rows must all have `rows.len()` entries.
    pub fn from_rows(rows: &[Vec<i64>]) -> Result<Self, MatrixError> {
        Self::from_rows_inner(rows, true)
    }

    /// Like [`from_rows`](Self::from_rows) but accepts a disconnected robot. Real robots are
    /// connected; this exists for studying the algorithms on textbook graphs such as C4 + K1.
    pub fn from_rows_unconnected(rows: &[Vec<i64>]) -> Result<Self, MatrixError> {
        Self::from_rows_inner(rows, false)
    }

    fn from_rows_inner(rows: &[Vec<i64>], connected: bool) -> Result<Self, MatrixError> {
        let n = rows.len();
        let mut entries = Vec::new();
        for (i, row) in rows.iter().enumerate() {
            if row.len() != n {
                return Err(MatrixError::NotSquare {
                    row: i,
                    len: row.len(),
                    expected: n,
                });
            }
            for (j, &v) in row.iter().enumerate() {
                if v != 0 {
                    entries.push((i, j, v));
                }
            }
        }
        Self::build(n, entries, connected)
    }

    /// Builds from links `(a, b, A[a][b], A[b][a])`, each link listed once. This is the natural
    /// form for generated robots; it never materialises the dense matrix.
    pub fn from_links(n: usize, links: &[(usize, usize, u8, u8)]) -> Result<Self, MatrixError> {
        let mut entries = Vec::with_capacity(links.len() * 2);
        for &(a, b, pab, pba) in links {
            entries.push((a, b, i64::from(pab)));
            entries.push((b, a, i64::from(pba)));
        }
        Self::build(n, entries, true)
    }

    /// Validates sparse non-zero entries `(row, col, value)` and builds the matrix.
    fn build(
        n: usize,
        mut entries: Vec<(usize, usize, i64)>,
        connected: bool,
    ) -> Result<Self, MatrixError> {
        if n == 0 {
            return Err(MatrixError::Empty);
        }
        if n > u32::MAX as usize / 2 {
            return Err(MatrixError::TooLarge { n });
        }
        for &(i, j, v) in &entries {
            if i >= n || j >= n {
                return Err(MatrixError::IndexOutOfRange { row: i, col: j, n });
            }
            if !(0..=i64::from(MAX_PORT)).contains(&v) {
                return Err(MatrixError::OutOfRange {
                    row: i,
                    col: j,
                    value: v,
                });
            }
            if i == j {
                return Err(MatrixError::NonZeroDiagonal {
                    index: i,
                    value: v as u8,
                });
            }
        }
        entries.sort_unstable_by_key(|&(i, j, _)| (i, j));
        if let Some(w) = entries
            .windows(2)
            .find(|w| (w[0].0, w[0].1) == (w[1].0, w[1].1))
        {
            return Err(MatrixError::DuplicateEntry {
                row: w[0].0,
                col: w[0].1,
            });
        }
        let mut offsets = vec![0u32; n + 1];
        for &(i, _, _) in &entries {
            offsets[i + 1] += 1;
        }
        for i in 0..n {
            offsets[i + 1] += offsets[i];
        }
        let nbr: Vec<u32> = entries.iter().map(|e| e.1 as u32).collect();
        let port: Vec<u8> = entries.iter().map(|e| e.2 as u8).collect();
        let mut m = PortAdjacencyMatrix {
            n,
            offsets,
            nbr,
            port,
            back: Vec::new(),
        };
        // Reciprocity: look every link up from the other side.
        let mut back = Vec::with_capacity(m.nbr.len());
        for i in 0..n {
            for k in m.range(i) {
                let j = m.nbr[k] as usize;
                let p = m.port[k];
                let q = m.get(j, i);
                if q == 0 {
                    return Err(MatrixError::OneSided {
                        row: i,
                        col: j,
                        value: p,
                    });
                }
                if is_two_face(p) != is_two_face(q) {
                    let (row, col, value, back) = if is_two_face(p) {
                        (i, j, p, q)
                    } else {
                        (j, i, q, p)
                    };
                    return Err(MatrixError::TwoFaceNotReciprocated {
                        row,
                        col,
                        value,
                        back,
                    });
                }
                back.push(q);
            }
        }
        m.back = back;
        if connected {
            let comp = m.components();
            if comp.len() > 1 {
                return Err(MatrixError::Disconnected {
                    components: comp.len(),
                    unreachable: comp[1][0],
                });
            }
        }
        Ok(m)
    }

    fn range(&self, i: usize) -> std::ops::Range<usize> {
        self.offsets[i] as usize..self.offsets[i + 1] as usize
    }

    /// Number of modules.
    pub fn len(&self) -> usize {
        self.n
    }

    /// Always false: a robot has at least one module.
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// Number of links (unordered module pairs that touch).
    pub fn link_count(&self) -> usize {
        self.nbr.len() / 2
    }

    /// `A[i][j]`: the port through which module `i` sees module `j`, 0 for none.
    pub fn get(&self, i: usize, j: usize) -> u8 {
        let r = self.range(i);
        match self.nbr[r.clone()].binary_search(&(j as u32)) {
            Ok(k) => self.port[r.start + k],
            Err(_) => 0,
        }
    }

    /// Module `i`'s links as `(neighbour, A[i][neighbour], A[neighbour][i])`, by neighbour index.
    pub fn links_of(&self, i: usize) -> impl Iterator<Item = (usize, u8, u8)> + '_ {
        self.range(i)
            .map(move |k| (self.nbr[k] as usize, self.port[k], self.back[k]))
    }

    /// Number of modules module `i` touches.
    pub fn degree(&self, i: usize) -> usize {
        self.range(i).len()
    }

    /// Every link once, as `(a, b, A[a][b], A[b][a])` with `a < b`.
    pub fn links(&self) -> Vec<(usize, usize, u8, u8)> {
        let mut out = Vec::with_capacity(self.link_count());
        for i in 0..self.n {
            for (j, p, q) in self.links_of(i) {
                if i < j {
                    out.push((i, j, p, q));
                }
            }
        }
        out
    }

    /// The dense rows (n x n); only sensible for small robots.
    pub fn to_rows(&self) -> Vec<Vec<u8>> {
        let mut rows = vec![vec![0u8; self.n]; self.n];
        for (i, row) in rows.iter_mut().enumerate() {
            for (j, p, _) in self.links_of(i) {
                row[j] = p;
            }
        }
        rows
    }

    /// The transpose `A^T` (module `i` sees `j` through the port `j` used to see `i`). It is
    /// always cospectral with `A`, and usually a different robot.
    pub fn transpose(&self) -> PortAdjacencyMatrix {
        let mut m = self.clone();
        std::mem::swap(&mut m.port, &mut m.back);
        m
    }

    /// The matrix relabelled by `perm`: module `i` of `self` becomes module `perm[i]`, so
    /// `B[perm[i]][perm[j]] == A[i][j]` (`B = P A P^T`).
    pub fn permuted(&self, perm: &[usize]) -> PortAdjacencyMatrix {
        assert_eq!(perm.len(), self.n, "permutation length");
        let links: Vec<_> = self
            .links()
            .into_iter()
            .map(|(a, b, p, q)| (perm[a], perm[b], p, q))
            .collect();
        let mut entries = Vec::with_capacity(links.len() * 2);
        for &(a, b, p, q) in &links {
            entries.push((a, b, i64::from(p)));
            entries.push((b, a, i64::from(q)));
        }
        Self::build(self.n, entries, false).expect("relabelling keeps a valid matrix valid")
    }

    /// True if `A[i][k] == other[perm[i]][perm[k]]` for all `i, k` (`other = P A P^T`).
    pub fn maps_onto(&self, other: &PortAdjacencyMatrix, perm: &[usize]) -> bool {
        if perm.len() != self.n || other.n != self.n || other.nbr.len() != self.nbr.len() {
            return false;
        }
        // Same link count, so checking every link of self lands on an identical link suffices.
        (0..self.n).all(|i| {
            self.links_of(i)
                .all(|(j, p, _)| perm[i] < other.n && other.get(perm[i], perm[j]) == p)
        })
    }

    /// Connected components (each sorted), the one holding module 0 first.
    pub fn components(&self) -> Vec<Vec<usize>> {
        let mut seen = vec![false; self.n];
        let mut out = Vec::new();
        for s in 0..self.n {
            if seen[s] {
                continue;
            }
            seen[s] = true;
            let mut comp = vec![s];
            let mut head = 0;
            while head < comp.len() {
                let v = comp[head];
                head += 1;
                for k in self.range(v) {
                    let u = self.nbr[k] as usize;
                    if !seen[u] {
                        seen[u] = true;
                        comp.push(u);
                    }
                }
            }
            comp.sort_unstable();
            out.push(comp);
        }
        out
    }

    /// What CKBot hardware cannot do in this matrix (accepted, reported).
    pub fn warnings(&self) -> Vec<MatrixWarning> {
        let mut out = Vec::new();
        for i in 0..self.n {
            let links: Vec<_> = self.links_of(i).collect();
            for &(j, p, q) in &links {
                if i < j && !ports_can_mate(p, q) {
                    out.push(MatrixWarning::ImpossiblePortPair {
                        a: i,
                        b: j,
                        port_ab: p,
                        port_ba: q,
                    });
                }
            }
            for x in 0..links.len() {
                for y in x + 1..links.len() {
                    if receivers(links[x].1) & receivers(links[y].1) != 0 {
                        out.push(MatrixWarning::PortConflict {
                            module: i,
                            neighbours: (links[x].0, links[y].0),
                            ports: (links[x].1, links[y].1),
                        });
                    }
                }
            }
        }
        out
    }
}

impl fmt::Debug for PortAdjacencyMatrix {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.n <= 32 {
            writeln!(f, "PortAdjacencyMatrix({})", self.n)?;
            for row in self.to_rows() {
                let cells: Vec<String> = row.iter().map(|v| v.to_string()).collect();
                writeln!(f, "  {}", cells.join(" "))?;
            }
            Ok(())
        } else {
            write!(
                f,
                "PortAdjacencyMatrix(n = {}, links = {})",
                self.n,
                self.link_count()
            )
        }
    }
}
