//! Test helpers: an independent brute-force isomorphism search used as the oracle.

#![allow(dead_code)]

use recognition::PortAdjacencyMatrix;

/// Every permutation `p` with `a[i][k] == b[p[i]][p[k]]`, by plain backtracking (small n only).
pub fn brute_isomorphisms(a: &PortAdjacencyMatrix, b: &PortAdjacencyMatrix) -> Vec<Vec<usize>> {
    let n = a.len();
    if b.len() != n {
        return Vec::new();
    }
    let ra = a.to_rows();
    let rb = b.to_rows();
    let mut out = Vec::new();
    let mut p = vec![usize::MAX; n];
    let mut used = vec![false; n];
    fn go(
        i: usize,
        ra: &[Vec<u8>],
        rb: &[Vec<u8>],
        p: &mut Vec<usize>,
        used: &mut Vec<bool>,
        out: &mut Vec<Vec<usize>>,
    ) {
        let n = ra.len();
        if i == n {
            out.push(p.clone());
            return;
        }
        for k in 0..n {
            if used[k] {
                continue;
            }
            let ok = (0..i).all(|j| ra[i][j] == rb[k][p[j]] && ra[j][i] == rb[p[j]][k]);
            if ok {
                p[i] = k;
                used[k] = true;
                go(i + 1, ra, rb, p, used, out);
                used[k] = false;
                p[i] = usize::MAX;
            }
        }
    }
    go(0, &ra, &rb, &mut p, &mut used, &mut out);
    out
}

/// Builds a matrix from undirected edges, every link seen through port `port` on both sides.
pub fn uniform(n: usize, edges: &[(usize, usize)], port: i64) -> PortAdjacencyMatrix {
    let mut rows = vec![vec![0i64; n]; n];
    for &(a, b) in edges {
        rows[a][b] = port;
        rows[b][a] = port;
    }
    PortAdjacencyMatrix::from_rows_unconnected(&rows).unwrap()
}
