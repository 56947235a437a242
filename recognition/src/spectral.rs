//! The dissertation's spectral method (sec. 3.6-3.9, Algorithm 2), kept faithful so it
//! can be compared with the exact method, including where it fails.
//!
//! Steps, for a library matrix `A_lib` and a detected matrix `A`:
//!
//! 1. **Characteristic polynomials compared exactly.** `det(xI - A)` is computed over Z_p for
//!    several 61-bit primes by Hessenberg reduction (O(n^3) per prime); enough primes are used to
//!    exceed twice a Hadamard-style bound on the coefficients
//!    (`|c_k| <= prod_i (1 + |row_i|)`, bounded from the module and link counts), so equal residues
//!    mean equal integer polynomials. Integer coefficients are reconstructed by CRT when they fit
//!    in an `i128` (the worked examples).
//! 2. **Eigenvectors, the route chosen.** nalgebra has no eigenvectors for non-symmetric
//!    matrices, and port matrices are usually non-symmetric. The matrix is first balanced
//!    (`B = D^-1 A D`, diagonal `D`: a spanning-tree pass that makes tree links symmetric, then
//!    Parlett-Reinsch sweeps), because port matrices are extremely non-normal: a head-to-tail
//!    snake is similar to a symmetric matrix only through `D_i = 7^(i/2)`, and without balancing
//!    a relabelled 50-module snake comes back with order-one imaginary parts on real simple
//!    eigenvalues (the dissertation's "numerical stability" limit, sec. 3.11, whose remedy it names).
//!    Eigenvalues then come from nalgebra's real Schur decomposition (the QR algorithm, as the
//!    seed's Matlab `eig`), with an iteration cap and shifted retries because nalgebra's Francis
//!    iteration can cycle on circulant-like matrices (rings). Which eigenvalues are simple is
//!    decided with the exact polynomial: `deg gcd(p, p')` over Z_p is the total excess
//!    multiplicity, and exactly that many closest-pair merges of the numerical eigenvalues form
//!    the multiple clusters (a defective triple zero, as in sec. 3.8, scatters by ~1e-5 and
//!    would otherwise look simple). Eigenvalues closer than 1e-4 to another are not used either.
//!    For each simple real eigenvalue the eigenvector is computed by inverse iteration on
//!    `B - (lambda + delta) I` (LU) from two different starts, rejected if they disagree (a
//!    multiple eigenvalue in disguise), mapped back by `D` and normalised to unit length.
//!    Symmetric matrices use nalgebra's symmetric eigensolver directly. Only simple eigenvalues
//!    are used: their eigenvectors are unique up to sign, so `|Q|` entries are
//!    permutation-invariant (`Q_2 = P Q_1`, eq. 3.2); degenerate ones are not (sec. 3.9).
//! 3. **P and P\*.** Columns of the two robots are paired by eigenvalue (each value must have
//!    exactly one partner). Per column pair, candidate entries are those with equal absolute
//!    value (within 1e-6 relative, 1e-7 absolute). The column with the fewest redundant ones is
//!    `w` (as in Algorithm 2); `P*` is column `w`'s candidates intersected with every other
//!    simple column's (a valid `P` satisfies every column, so no valid permutation is lost and
//!    the search shrinks).
//! 4. **Search and exact check.** Permutations inside `P*` are searched depth-first (the seed
//!    tries the `m!` combinations of each block). Rows are taken from the one with fewest
//!    candidates outward along the robot's links, and a row with a placed neighbour only tries
//!    the library neighbours reached through the same ports; this prunes without ever excluding
//!    a valid `P`. Every link is checked exactly (`A_lib = P A P^T`) before anything is
//!    returned. The search has a node budget: for highly symmetric robots (a torus,
//!    `m = n` in sec. 3.10) it is the naive n! search and gives up rather than run for ever.
//!
//! Mappings follow the crate convention: `mapping[i]` is the library module that detected
//! module `i` plays, `A[i][k] == A_lib[mapping[i]][mapping[k]]`. In the dissertation's notation
//! (`A_2 = P A_1 P^T`, eq. 3.1, with `A_1 = A_lib` and `A_2 = A`) that is the permutation
//! matrix with `P[i][mapping[i]] = 1`, and the dissertation's `pi_{1->2}` is the inverse of `mapping`.

use nalgebra::DMatrix;

use crate::matrix::PortAdjacencyMatrix;

// ---------------------------------------------------------------------------------------------
// Modular arithmetic and primes.

fn mul_mod(a: u64, b: u64, p: u64) -> u64 {
    ((u128::from(a) * u128::from(b)) % u128::from(p)) as u64
}

fn pow_mod(mut a: u64, mut e: u64, p: u64) -> u64 {
    let mut r = 1u64;
    a %= p;
    while e > 0 {
        if e & 1 == 1 {
            r = mul_mod(r, a, p);
        }
        a = mul_mod(a, a, p);
        e >>= 1;
    }
    r
}

fn inv_mod(a: u64, p: u64) -> u64 {
    pow_mod(a, p - 2, p)
}

/// Deterministic Miller-Rabin for 64-bit integers (these bases are exact below 3.3e24).
fn is_prime(n: u64) -> bool {
    if n < 2 {
        return false;
    }
    for q in [2u64, 3, 5, 7, 11, 13, 17, 19, 23, 29, 31, 37] {
        if n.is_multiple_of(q) {
            return n == q;
        }
    }
    let mut d = n - 1;
    let mut s = 0;
    while d.is_multiple_of(2) {
        d /= 2;
        s += 1;
    }
    'outer: for a in [2u64, 3, 5, 7, 11, 13, 17, 19, 23, 29, 31, 37] {
        let mut x = pow_mod(a, d, n);
        if x == 1 || x == n - 1 {
            continue;
        }
        for _ in 1..s {
            x = mul_mod(x, x, n);
            if x == n - 1 {
                continue 'outer;
            }
        }
        return false;
    }
    true
}

/// The first `k` primes below 2^61, descending.
fn primes(k: usize) -> Vec<u64> {
    use std::sync::Mutex;
    static CACHE: Mutex<Vec<u64>> = Mutex::new(Vec::new());
    let mut c = CACHE.lock().unwrap_or_else(|e| e.into_inner());
    let mut cand = c.last().map_or(1u64 << 61, |&p| p - 2);
    if cand.is_multiple_of(2) {
        cand -= 1;
    }
    while c.len() < k {
        if is_prime(cand) {
            c.push(cand);
        }
        cand -= 2;
    }
    c[..k].to_vec()
}

// ---------------------------------------------------------------------------------------------
// Exact characteristic polynomial.

/// `det(xI - A)` of an integer matrix, as residues modulo enough primes to be exact.
///
/// The number of primes follows from the module and link counts, so equality is exact between
/// robots with the same counts (all that recognition compares: isomorphic robots share them);
/// robots with different link counts always compare unequal, even in the rare case that their
/// polynomials coincide.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CharPoly {
    n: usize,
    /// Per prime: (prime, coefficients c_0..c_n mod prime, c_n = 1).
    residues: Vec<(u64, Vec<u64>)>,
}

/// Number of 61-bit primes that make residues exact for an n-module robot with `links` links.
fn primes_needed(n: usize, links: usize) -> usize {
    // Row i has d_i entries <= 10, so |row_i| <= 10 sqrt(d_i); log2(1 + 10 sqrt(d)) is concave,
    // so the sum is at most n log2(1 + 10 sqrt(mean degree)). Two extra bits: the difference of
    // two polynomials' coefficients must be below the modulus, sign included.
    let mean = if n == 0 {
        0.0
    } else {
        2.0 * links as f64 / n as f64
    };
    let bits = n as f64 * (1.0 + 10.0 * mean.sqrt()).log2() + 3.0;
    (bits / 60.0).ceil().max(1.0) as usize
}

fn charpoly_mod(a: &[Vec<u8>], p: u64) -> Vec<u64> {
    let n = a.len();
    let mut h: Vec<Vec<u64>> = a
        .iter()
        .map(|r| r.iter().map(|&v| u64::from(v) % p).collect())
        .collect();
    // Reduce to upper Hessenberg form by similarity (row op + inverse column op).
    for j in 0..n.saturating_sub(2) {
        let Some(piv) = (j + 1..n).find(|&i| h[i][j] != 0) else {
            continue;
        };
        if piv != j + 1 {
            h.swap(piv, j + 1);
            for row in h.iter_mut() {
                row.swap(piv, j + 1);
            }
        }
        let inv = inv_mod(h[j + 1][j], p);
        for r in j + 2..n {
            if h[r][j] == 0 {
                continue;
            }
            let u = mul_mod(h[r][j], inv, p);
            // row_r -= u * row_{j+1}
            let (top, bottom) = h.split_at_mut(r);
            for (x, &y) in bottom[0].iter_mut().zip(&top[j + 1]) {
                let t = mul_mod(u, y, p);
                *x = (*x + p - t) % p;
            }
            // col_{j+1} += u * col_r
            for row in h.iter_mut() {
                let t = mul_mod(u, row[r], p);
                row[j + 1] = (row[j + 1] + t) % p;
            }
        }
    }
    // p_k(x) = (x - h_kk) p_{k-1} - sum_{i<k} h_ik (prod_{l=i+1..k} h_{l,l-1}) p_{i-1}.
    let mut polys: Vec<Vec<u64>> = vec![vec![1]];
    for k in 0..n {
        let prev = &polys[k];
        let mut next = vec![0u64; k + 2];
        for (d, &c) in prev.iter().enumerate() {
            next[d + 1] = (next[d + 1] + c) % p;
            next[d] = (next[d] + p - mul_mod(h[k][k], c, p)) % p;
        }
        let mut prod = 1u64;
        for i in (0..k).rev() {
            prod = mul_mod(prod, h[i + 1][i], p);
            if prod == 0 {
                break;
            }
            let f = mul_mod(h[i][k], prod, p);
            if f == 0 {
                continue;
            }
            for (d, &c) in polys[i].iter().enumerate() {
                next[d] = (next[d] + p - mul_mod(f, c, p)) % p;
            }
        }
        polys.push(next);
    }
    polys.pop().expect("n + 1 polynomials")
}

impl CharPoly {
    /// The exact characteristic polynomial `det(xI - A)`.
    pub fn of(m: &PortAdjacencyMatrix) -> Self {
        let rows = m.to_rows();
        let k = primes_needed(m.len(), m.link_count());
        let residues = primes(k)
            .into_iter()
            .map(|p| (p, charpoly_mod(&rows, p)))
            .collect();
        CharPoly {
            n: m.len(),
            residues,
        }
    }

    /// Degree (module count).
    pub fn degree(&self) -> usize {
        self.n
    }

    /// A fingerprint for indexing (residues modulo the first prime).
    pub fn fingerprint(&self) -> &[u64] {
        &self.residues[0].1
    }

    /// Integer coefficients `c_0..c_n` (`c_n = 1`), if they fit in `i128`.
    pub fn coefficients(&self) -> Option<Vec<i128>> {
        if self.residues.len() < 2 {
            // One prime: exact already (the bound fits in 60 bits); centre it.
            let (p, c) = &self.residues[0];
            return Some(
                c.iter()
                    .map(|&v| {
                        let v = i128::from(v);
                        let p = i128::from(*p);
                        if v > p / 2 { v - p } else { v }
                    })
                    .collect(),
            );
        }
        // CRT on two primes is exact only if the bound fits in their product.
        if self.residues.len() > 2 {
            return None;
        }
        let (p, a) = &self.residues[0];
        let (q, b) = &self.residues[1];
        let (p, q) = (u128::from(*p), u128::from(*q));
        let pq = p * q;
        let pinv_q = u128::from(inv_mod((p % q) as u64, q as u64));
        Some(
            a.iter()
                .zip(b)
                .map(|(&x, &y)| {
                    let (x, y) = (u128::from(x), u128::from(y));
                    // v = x + p * ((y - x) * p^-1 mod q)
                    let t = ((y + q - x % q) % q) * pinv_q % q;
                    let v = x + p * t;
                    if v > pq / 2 {
                        -((pq - v) as i128)
                    } else {
                        v as i128
                    }
                })
                .collect(),
        )
    }

    /// Degree of `gcd(p, p')` modulo the first prime: the total excess multiplicity of roots.
    fn repeated_root_excess(&self) -> usize {
        let (p, c) = &self.residues[0];
        let p = *p;
        let deriv: Vec<u64> = c
            .iter()
            .enumerate()
            .skip(1)
            .map(|(d, &v)| mul_mod(v, d as u64 % p, p))
            .collect();
        poly_gcd_degree(c.clone(), deriv, p)
    }
}

fn trim(v: &mut Vec<u64>) {
    while v.last() == Some(&0) {
        v.pop();
    }
}

fn poly_gcd_degree(mut a: Vec<u64>, mut b: Vec<u64>, p: u64) -> usize {
    trim(&mut a);
    trim(&mut b);
    while !b.is_empty() {
        // a mod b
        let lead_inv = inv_mod(*b.last().expect("non-empty"), p);
        while a.len() >= b.len() {
            let f = mul_mod(*a.last().expect("non-empty"), lead_inv, p);
            let shift = a.len() - b.len();
            for (i, &bv) in b.iter().enumerate() {
                let t = mul_mod(f, bv, p);
                a[shift + i] = (a[shift + i] + p - t) % p;
            }
            trim(&mut a);
            if a.is_empty() {
                break;
            }
        }
        std::mem::swap(&mut a, &mut b);
    }
    a.len().saturating_sub(1)
}

// ---------------------------------------------------------------------------------------------
// Eigen data.

/// The spectral data of one matrix: sorted eigenvalues and unit eigenvectors of the simple real
/// ones (absolute values, since eigenvectors are only defined up to sign).
#[derive(Debug, Clone)]
pub struct EigenData {
    /// Eigenvalues as (re, im), sorted increasing by real part then imaginary part.
    pub eigenvalues: Vec<(f64, f64)>,
    /// For each simple real eigenvalue, in increasing order: (eigenvalue, |eigenvector|).
    pub simple: Vec<(f64, Vec<f64>)>,
}

const ABS_TOL: f64 = 1e-6;

impl EigenData {
    /// Computes eigenvalues and the simple real eigenvectors (see the module docs for the route).
    pub fn of(m: &PortAdjacencyMatrix, poly: &CharPoly) -> Self {
        let n = m.len();
        let rows = m.to_rows();
        let a = DMatrix::from_fn(n, n, |i, j| f64::from(rows[i][j]));
        let symmetric = (0..n).all(|i| (0..n).all(|j| rows[i][j] == rows[j][i]));
        let scale = 1.0 + a.iter().map(|v| v.abs()).fold(0.0, f64::max) * n as f64;
        let (mut ev, sym_vectors): (Vec<(f64, f64)>, Option<DMatrix<f64>>) = if symmetric {
            let se = nalgebra::SymmetricEigen::new(a.clone());
            (
                se.eigenvalues.iter().map(|&v| (v, 0.0)).collect(),
                Some(se.eigenvectors),
            )
        } else {
            (Vec::new(), None)
        };
        let balanced = (!symmetric).then(|| balance(&a));
        if let Some((b, _)) = &balanced {
            ev = schur_eigenvalues(b, scale);
        }
        if ev.len() != n {
            // The Schur iteration stalled on every shift: no spectral information.
            return EigenData {
                eigenvalues: ev,
                simple: Vec::new(),
            };
        }
        // Sort indices by eigenvalue so the symmetric eigenvectors follow their values.
        let mut idx: Vec<usize> = (0..n).collect();
        idx.sort_by(|&x, &y| {
            ev[x]
                .0
                .total_cmp(&ev[y].0)
                .then(ev[x].1.total_cmp(&ev[y].1))
        });
        ev = idx.iter().map(|&i| ev[i]).collect();
        // Multiple eigenvalues: merge the closest pairs exactly `excess` times.
        let excess = poly.repeated_root_excess();
        let mut group: Vec<usize> = (0..n).collect();
        let dist = |x: (f64, f64), y: (f64, f64)| (x.0 - y.0).hypot(x.1 - y.1);
        let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
        for i in 0..n {
            for j in i + 1..n {
                pairs.push((dist(ev[i], ev[j]), i, j));
            }
        }
        pairs.sort_by(|x, y| x.0.total_cmp(&y.0));
        let mut merges = 0;
        for &(_, i, j) in &pairs {
            if merges == excess {
                break;
            }
            let (gi, gj) = (root(&mut group, i), root(&mut group, j));
            if gi != gj {
                group[gj] = gi;
                merges += 1;
            }
        }
        let mut size = vec![0usize; n];
        for i in 0..n {
            let r = root(&mut group, i);
            size[r] += 1;
        }
        let mut simple = Vec::new();
        for i in 0..n {
            let r = root(&mut group, i);
            let (re, im) = ev[i];
            if size[r] != 1 || im.abs() > 1e-9 * scale {
                continue;
            }
            // A simple eigenvalue that nearly touches another has an ill-determined eigenvector
            // (error ~ eps |A| / gap); such columns would only exclude valid permutations.
            let gap = (0..n)
                .filter(|&k| k != i)
                .map(|k| dist(ev[i], ev[k]))
                .fold(f64::INFINITY, f64::min);
            if gap < 1e-4 * (1.0 + re.abs()) {
                continue;
            }
            let v: Vec<f64> = match (&sym_vectors, &balanced) {
                (Some(vecs), _) => vecs.column(idx[i]).iter().map(|x| x.abs()).collect(),
                (None, Some((b, d))) => {
                    let Some(xb) = inverse_iteration(b, re, scale) else {
                        continue;
                    };
                    // A = D B D^-1, so A's eigenvector is D times B's.
                    let x: Vec<f64> = xb.iter().zip(d).map(|(v, s)| v * s).collect();
                    let norm = x.iter().map(|v| v * v).sum::<f64>().sqrt();
                    x.iter().map(|v| (v / norm).abs()).collect()
                }
                (None, None) => unreachable!("non-symmetric matrices are balanced"),
            };
            simple.push((re, v));
        }
        EigenData {
            eigenvalues: ev,
            simple,
        }
    }
}

/// Eigenvalues by the real Schur decomposition with an iteration cap. nalgebra's Francis
/// double-shift QR has no exceptional shifts, so it can cycle for ever on circulant-like
/// matrices (a ring robot's is one: all eigenvalues on one ellipse). On a stall we retry on
/// `A + cI` for a few irrational shifts `c` (same eigenvectors, eigenvalues moved by `c`, which
/// breaks the equal-modulus structure) and subtract `c` again. If every try stalls, no
/// eigenvalue is reported and the method falls back to the plain permutation search.
fn schur_eigenvalues(a: &DMatrix<f64>, scale: f64) -> Vec<(f64, f64)> {
    let n = a.nrows();
    for k in 0..6 {
        let c = if k == 0 {
            0.0
        } else {
            scale * 0.1 * (k as f64 * 0.618_033_988_75).fract() + 0.37 * k as f64
        };
        let m = a + DMatrix::identity(n, n) * c;
        if let Some(s) = nalgebra::Schur::try_new(m, f64::EPSILON, 200 * n.max(10)) {
            return s
                .complex_eigenvalues()
                .iter()
                .map(|z| (z.re - c, z.im))
                .collect();
        }
    }
    Vec::new()
}

fn root(g: &mut [usize], mut x: usize) -> usize {
    while g[x] != x {
        g[x] = g[g[x]];
        x = g[x];
    }
    x
}

/// Parlett-Reinsch balancing with powers of two: `B = D^-1 A D` with row and column norms
/// equalised. Port matrices are very non-normal (a head-to-tail snake is similar to a
/// symmetric matrix only through `D_i = 7^(i/2)`), which makes their eigenvalues so
/// ill-conditioned that an unbalanced Schur iteration on a relabelled copy returns complex
/// values of order one for real simple eigenvalues. Balancing is the remedy the dissertation names.
///
/// Plain Parlett-Reinsch needs very many sweeps to spread a 7^(n/2) range along a chain, so a
/// first pass sets `D` along a breadth-first spanning tree so that every tree link becomes
/// symmetric (`d_j = d_i sqrt(A_ji / A_ij)`, possible because links are always seen from both
/// sides); the sweeps then even out what cycles leave.
fn balance(a: &DMatrix<f64>) -> (DMatrix<f64>, Vec<f64>) {
    let n = a.nrows();
    let mut d = vec![0.0f64; n];
    for s in 0..n {
        if d[s] != 0.0 {
            continue;
        }
        d[s] = 1.0;
        let mut queue = vec![s];
        let mut head = 0;
        while head < queue.len() {
            let i = queue[head];
            head += 1;
            for j in 0..n {
                if d[j] == 0.0 && a[(i, j)] != 0.0 && a[(j, i)] != 0.0 {
                    d[j] = d[i] * (a[(j, i)] / a[(i, j)]).sqrt();
                    queue.push(j);
                }
            }
        }
    }
    // B = D^-1 A D
    let mut b = DMatrix::from_fn(n, n, |i, j| a[(i, j)] * d[j] / d[i]);
    for _sweep in 0..100 {
        let mut converged = true;
        for i in 0..n {
            let mut c = 0.0;
            let mut r = 0.0;
            for j in 0..n {
                if j != i {
                    c += b[(j, i)].abs();
                    r += b[(i, j)].abs();
                }
            }
            if c == 0.0 || r == 0.0 {
                continue;
            }
            let s = c + r;
            let mut f = 1.0;
            let (mut cc, g_lo, g_hi) = (c, r / 2.0, r * 2.0);
            while cc < g_lo {
                f *= 2.0;
                cc *= 4.0;
            }
            while cc > g_hi {
                f /= 2.0;
                cc /= 4.0;
            }
            if (c * f + r / f) < 0.95 * s {
                converged = false;
                d[i] *= f;
                for j in 0..n {
                    b[(i, j)] /= f;
                    b[(j, i)] *= f;
                }
            }
        }
        if converged {
            break;
        }
    }
    (b, d)
}

/// Inverse iteration for the eigenvector of a simple eigenvalue, from two different starts.
/// A truly simple eigenvalue gives the same vector (up to sign) from both; a multiple or
/// defective one that numerical noise made look simple does not, and is rejected (`None`).
fn inverse_iteration(a: &DMatrix<f64>, lambda: f64, scale: f64) -> Option<Vec<f64>> {
    let n = a.nrows();
    let shift = lambda + 1e-10 * scale;
    let m = a - DMatrix::identity(n, n) * shift;
    let lu = m.lu();
    let run = |mut x: nalgebra::DVector<f64>| -> nalgebra::DVector<f64> {
        for _ in 0..5 {
            match lu.solve(&x) {
                Some(y) => x = y,
                // Exactly singular at the shift: the current vector is already in the null space.
                None => break,
            }
            let norm = x.norm();
            if norm == 0.0 || !norm.is_finite() {
                break;
            }
            x /= norm;
        }
        x
    };
    // Deterministic starts with no symmetry of their own.
    let x1 = run(nalgebra::DVector::from_fn(n, |i, _| {
        1.0 + (i as f64 * 0.618_033_988_75).fract()
    }));
    let x2 = run(nalgebra::DVector::from_fn(n, |i, _| {
        1.0 + (i as f64 * 0.414_213_562_37 + 0.3).fract()
    }));
    let agree = x1
        .iter()
        .zip(x2.iter())
        .all(|(p, q)| (p.abs() - q.abs()).abs() < 1e-9);
    agree.then(|| x1.iter().copied().collect())
}

// ---------------------------------------------------------------------------------------------
// Algorithm 2.

/// The result of the spectral method on one library matrix.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SpectralOutcome {
    /// Verified mappings (`A[i][k] == A_lib[m[i]][m[k]]`), in search order.
    Match(Vec<Vec<usize>>),
    /// Characteristic polynomials differ.
    DifferentSpectrum,
    /// Same spectrum, but no permutation inside `P*` passes the exact check.
    NoPermutation,
    /// The search exceeded its node budget (too much symmetry for this method).
    GaveUp,
}

/// Options for the permutation search.
#[derive(Debug, Clone, Copy)]
pub struct SpectralOptions {
    /// Return every verified permutation (true) or stop at the first (false, Algorithm 2).
    pub all: bool,
    /// Search nodes before giving up.
    pub budget: u64,
}

impl Default for SpectralOptions {
    fn default() -> Self {
        SpectralOptions {
            all: false,
            budget: 2_000_000,
        }
    }
}

/// Precomputed spectral data of one matrix.
#[derive(Debug, Clone)]
pub struct Spectrum {
    /// The exact characteristic polynomial.
    pub poly: CharPoly,
    /// Eigenvalues and simple eigenvectors.
    pub eigen: EigenData,
}

impl Spectrum {
    /// Computes everything the method needs for `m`.
    pub fn of(m: &PortAdjacencyMatrix) -> Self {
        let poly = CharPoly::of(m);
        let eigen = EigenData::of(m, &poly);
        Spectrum { poly, eigen }
    }
}

/// Runs Algorithm 2 between a library matrix and a detected one.
pub fn spectral_match(
    lib: &PortAdjacencyMatrix,
    lib_spec: &Spectrum,
    det: &PortAdjacencyMatrix,
    det_spec: &Spectrum,
    opts: SpectralOptions,
) -> SpectralOutcome {
    let n = det.len();
    if lib.len() != n || lib.link_count() != det.link_count() || lib_spec.poly != det_spec.poly {
        return SpectralOutcome::DifferentSpectrum;
    }
    let pstar = p_star(&lib_spec.eigen, &det_spec.eigen, n);
    let Some(cands) = pstar else {
        return SpectralOutcome::NoPermutation;
    };
    let mut s = PermSearch {
        lib,
        det,
        cands: &cands,
        mapping: vec![usize::MAX; n],
        used: vec![false; n],
        found: Vec::new(),
        nodes: 0,
        opts,
        gave_up: false,
    };
    s.go(&search_order(det, &cands), 0);
    if !s.found.is_empty() {
        SpectralOutcome::Match(s.found)
    } else if s.gave_up {
        SpectralOutcome::GaveUp
    } else {
        SpectralOutcome::NoPermutation
    }
}

/// Convenience: Algorithm 2 on two matrices, computing their spectra.
pub fn spectral_match_matrices(
    lib: &PortAdjacencyMatrix,
    det: &PortAdjacencyMatrix,
    opts: SpectralOptions,
) -> SpectralOutcome {
    let ls = Spectrum::of(lib);
    let ds = Spectrum::of(det);
    spectral_match(lib, &ls, det, &ds, opts)
}

/// `P*` as candidate lists: `cands[i]` = library modules detected module `i` may play.
/// `None` if some row has no candidate (no permutation can exist).
pub fn p_star(lib: &EigenData, det: &EigenData, n: usize) -> Option<Vec<Vec<usize>>> {
    // Pair columns by eigenvalue (not by position): numerical noise may drop a simple
    // eigenvalue on one side only. A pair is used only if each value has exactly one partner.
    let near = |x: f64, y: f64| (x - y).abs() <= 1e-6 * (1.0 + x.abs().max(y.abs()));
    let pairs: Vec<(usize, usize)> = (0..lib.simple.len())
        .filter_map(|l| {
            let ds: Vec<usize> = (0..det.simple.len())
                .filter(|&d| near(lib.simple[l].0, det.simple[d].0))
                .collect();
            let [d] = ds[..] else { return None };
            let ls = (0..lib.simple.len())
                .filter(|&l2| near(lib.simple[l2].0, det.simple[d].0))
                .count();
            (ls == 1).then_some((l, d))
        })
        .collect();
    let cols = pairs.len();
    let col_cands = |j: usize| -> Vec<Vec<usize>> {
        let (_, ql) = &lib.simple[pairs[j].0];
        let (_, qd) = &det.simple[pairs[j].1];
        (0..n)
            .map(|i| {
                (0..n)
                    .filter(|&k| (qd[i] - ql[k]).abs() < ABS_TOL * qd[i].max(ql[k]) + 1e-7)
                    .collect()
            })
            .collect()
    };
    // Column w: fewest redundant ones (Algorithm 2).
    let mut best: Option<(usize, Vec<Vec<usize>>)> = None;
    let mut all_cols = Vec::with_capacity(cols);
    for j in 0..cols {
        let c = col_cands(j);
        let ones: usize = c.iter().map(Vec::len).sum();
        if best.as_ref().is_none_or(|(b, _)| ones < *b) {
            best = Some((ones, c.clone()));
        }
        all_cols.push(c);
    }
    let mut cands = match best {
        Some((_, c)) => c,
        None => vec![(0..n).collect(); n],
    };
    for c in &all_cols {
        for i in 0..n {
            cands[i].retain(|k| c[i].contains(k));
        }
    }
    cands.iter().all(|c| !c.is_empty()).then_some(cands)
}

/// Rows in search order: start from the row with fewest candidates, then grow breadth-first
/// through the robot's links so each next row has a placed neighbour (which pins it down).
fn search_order(det: &PortAdjacencyMatrix, cands: &[Vec<usize>]) -> Vec<usize> {
    let n = det.len();
    let mut seen = vec![false; n];
    let mut by_cands: Vec<usize> = (0..n).collect();
    by_cands.sort_by_key(|&i| (cands[i].len(), i));
    let mut order = Vec::with_capacity(n);
    for &s in &by_cands {
        if seen[s] {
            continue;
        }
        seen[s] = true;
        let mut head = order.len();
        order.push(s);
        while head < order.len() {
            let v = order[head];
            head += 1;
            for (u, _, _) in det.links_of(v) {
                if !seen[u] {
                    seen[u] = true;
                    order.push(u);
                }
            }
        }
    }
    order
}

struct PermSearch<'a> {
    lib: &'a PortAdjacencyMatrix,
    det: &'a PortAdjacencyMatrix,
    cands: &'a [Vec<usize>],
    mapping: Vec<usize>,
    used: Vec<bool>,
    found: Vec<Vec<usize>>,
    nodes: u64,
    opts: SpectralOptions,
    gave_up: bool,
}

impl PermSearch<'_> {
    fn go(&mut self, order: &[usize], depth: usize) -> bool {
        if depth == order.len() {
            // Every link was checked on assignment; the final full check is the dissertation's
            // A_lib = P A P^T, done once more on the complete permutation.
            if self.det.maps_onto(self.lib, &self.mapping) {
                self.found.push(self.mapping.clone());
                return !self.opts.all;
            }
            return false;
        }
        let i = order[depth];
        // With a neighbour j already placed, module i can only play a library neighbour of
        // mapping[j] through the same ports; otherwise every candidate of P* row i is tried.
        let placed = self
            .det
            .links_of(i)
            .find(|&(j, _, _)| self.mapping[j] != usize::MAX);
        let options: Vec<usize> = match placed {
            Some((j, p, q)) => self
                .lib
                .links_of(self.mapping[j])
                .filter(|&(k, back, port)| {
                    back == q && port == p && self.cands[i].binary_search(&k).is_ok()
                })
                .map(|(k, _, _)| k)
                .collect(),
            None => self.cands[i].clone(),
        };
        for k in options {
            if self.used[k] {
                continue;
            }
            self.nodes += 1;
            if self.nodes > self.opts.budget {
                self.gave_up = true;
                return true;
            }
            if self.det.degree(i) != self.lib.degree(k) {
                continue;
            }
            // Consistency with already assigned modules: A[i][i'] == A_lib[k][k'] both ways.
            let ok = self.det.links_of(i).all(|(j, p, q)| {
                let kj = self.mapping[j];
                kj == usize::MAX || (self.lib.get(k, kj) == p && self.lib.get(kj, k) == q)
            });
            if !ok {
                continue;
            }
            self.mapping[i] = k;
            self.used[k] = true;
            let stop = self.go(order, depth + 1);
            self.mapping[i] = usize::MAX;
            self.used[k] = false;
            if stop {
                return true;
            }
        }
        false
    }
}
