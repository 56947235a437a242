//! Where the spectral method's first step fails: robots with equal characteristic polynomials
//! that differ. The exact method must separate them; the spectral method must not accept them
//! (its permutation search and exact check reject what the eigenvalues cannot). Links carry
//! CKBot port 7 on both sides (a port that mates with any face) so the textbook graphs become
//! port matrices.

mod common;

use common::uniform;
use recognition::canon::canonical_form;
use recognition::families::{Family, SeedRng, random_robot};
use recognition::spectral::{CharPoly, SpectralOptions, SpectralOutcome, spectral_match_matrices};
use recognition::{MatrixError, PortAdjacencyMatrix};

fn assert_cospectral_but_different(a: &PortAdjacencyMatrix, b: &PortAdjacencyMatrix) {
    assert_eq!(CharPoly::of(a), CharPoly::of(b), "must be cospectral");
    assert!(common::brute_isomorphisms(a, b).is_empty() || a.len() > 10);
    assert_ne!(canonical_form(a).code, canonical_form(b).code);
    for (x, y) in [(a, b), (b, a)] {
        let out = spectral_match_matrices(x, y, SpectralOptions::default());
        assert!(
            matches!(
                out,
                SpectralOutcome::NoPermutation | SpectralOutcome::GaveUp
            ),
            "{out:?}"
        );
    }
}

#[test]
fn star_k14_vs_c4_plus_k1() {
    let star = uniform(5, &[(0, 1), (0, 2), (0, 3), (0, 4)], 7);
    let c4k1 = uniform(5, &[(0, 1), (1, 2), (2, 3), (3, 0)], 7);
    assert_cospectral_but_different(&star, &c4k1);
    // As a robot, C4 + K1 is rejected outright: it is two pieces.
    let rows: Vec<Vec<i64>> = c4k1
        .to_rows()
        .iter()
        .map(|r| r.iter().map(|&v| i64::from(v)).collect())
        .collect();
    assert!(matches!(
        PortAdjacencyMatrix::from_rows(&rows),
        Err(MatrixError::Disconnected {
            components: 2,
            unreachable: 4
        })
    ));
}

#[test]
fn seed_fig_3_4_pair() {
    let a = uniform(
        6,
        &[(0, 1), (0, 2), (0, 3), (0, 4), (0, 5), (1, 2), (3, 4)],
        7,
    );
    let b = uniform(
        6,
        &[(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 4), (3, 5)],
        7,
    );
    assert_cospectral_but_different(&a, &b);
}

#[test]
fn cospectral_trees_on_8() {
    let a = uniform(
        8,
        &[(0, 3), (0, 4), (0, 5), (0, 6), (0, 1), (1, 2), (2, 7)],
        7,
    );
    let b = uniform(
        8,
        &[(0, 2), (0, 3), (0, 4), (0, 1), (1, 5), (1, 6), (1, 7)],
        7,
    );
    assert_cospectral_but_different(&a, &b);
}

fn rook_4x4() -> PortAdjacencyMatrix {
    let mut e = Vec::new();
    for u in 0..16 {
        for v in u + 1..16 {
            if u / 4 == v / 4 || u % 4 == v % 4 {
                e.push((u, v));
            }
        }
    }
    uniform(16, &e, 7)
}

fn shrikhande() -> PortAdjacencyMatrix {
    let mut e = Vec::new();
    let d = [(0, 1), (0, 3), (1, 0), (3, 0), (1, 1), (3, 3)];
    for u in 0..16usize {
        for v in u + 1..16usize {
            let (du, dv) = ((v / 4 + 4 - u / 4) % 4, (v % 4 + 4 - u % 4) % 4);
            if d.contains(&(du, dv)) {
                e.push((u, v));
            }
        }
    }
    uniform(16, &e, 7)
}

#[test]
fn rook_graph_vs_shrikhande() {
    let r = rook_4x4();
    let s = shrikhande();
    assert_eq!(r.link_count(), 48);
    assert_eq!(s.link_count(), 48);
    assert_cospectral_but_different(&r, &s);
    // Group orders: K4 x K4 has 2 * 4! * 4! = 1152, Shrikhande 192.
    assert_eq!(canonical_form(&r).group.order().to_u64(), Some(1152));
    assert_eq!(canonical_form(&s).group.order().to_u64(), Some(192));
    // Still recognised under relabelling.
    let mut rng = SeedRng::new(5);
    for m in [&r, &s] {
        let p = rng.permutation(16);
        let q = m.permuted(&p);
        let (cm, cq) = (canonical_form(m), canonical_form(&q));
        assert!(q.maps_onto(m, &cq.mapping_to(&cm).unwrap()));
    }
}

#[test]
fn matrix_vs_its_transpose() {
    // A and A^T always share a characteristic polynomial; as robots they usually differ.
    let mut rng = SeedRng::new(11);
    let mut tested = 0;
    for n in [4usize, 6, 7, 9] {
        for _ in 0..5 {
            let a = random_robot(n, &mut rng);
            let t = a.transpose();
            assert_eq!(CharPoly::of(&a), CharPoly::of(&t));
            let iso = !common::brute_isomorphisms(&a, &t).is_empty();
            let same = canonical_form(&a).code == canonical_form(&t).code;
            assert_eq!(iso, same);
            let out = spectral_match_matrices(&a, &t, SpectralOptions::default());
            assert_eq!(matches!(out, SpectralOutcome::Match(_)), iso, "{out:?}");
            tested += usize::from(!iso);
        }
    }
    assert!(tested > 10, "most transposes differ");
    // A head-to-tail snake's transpose is the same snake read backwards, but a centipede's
    // is not: its legs would see the body through ports 3 and 5 instead of 7.
    let snake = Family::Snake.build(6, 0);
    assert_eq!(
        canonical_form(&snake).code,
        canonical_form(&snake.transpose()).code
    );
    let c = Family::Centipede.build(9, 0);
    assert_ne!(canonical_form(&c).code, canonical_form(&c.transpose()).code);
}
