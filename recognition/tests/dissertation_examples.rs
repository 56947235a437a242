//! The dissertation's worked examples (sec. 3.8 and 3.9), reproduced exactly.

use recognition::PortAdjacencyMatrix;
use recognition::canon::canonical_form;
use recognition::spectral::{
    CharPoly, SpectralOptions, SpectralOutcome, Spectrum, spectral_match_matrices,
};

fn m(rows: &[&[i64]]) -> PortAdjacencyMatrix {
    PortAdjacencyMatrix::from_rows(&rows.iter().map(|r| r.to_vec()).collect::<Vec<_>>()).unwrap()
}

fn a_flc() -> PortAdjacencyMatrix {
    m(&[
        &[0, 0, 0, 0, 0, 7, 0],
        &[0, 0, 0, 0, 0, 0, 7],
        &[0, 0, 0, 0, 0, 0, 1],
        &[0, 0, 0, 0, 0, 1, 0],
        &[0, 0, 0, 0, 0, 4, 6],
        &[1, 0, 0, 7, 6, 0, 0],
        &[0, 1, 7, 0, 4, 0, 0],
    ])
}

fn a2() -> PortAdjacencyMatrix {
    m(&[
        &[0, 0, 0, 0, 0, 1, 0],
        &[0, 0, 0, 0, 0, 7, 0],
        &[0, 0, 0, 1, 7, 0, 4],
        &[0, 0, 7, 0, 0, 0, 0],
        &[0, 0, 1, 0, 0, 0, 0],
        &[7, 1, 0, 0, 0, 0, 6],
        &[0, 0, 6, 0, 0, 4, 0],
    ])
}

/// Converts a mapping (detected -> library) to the dissertation's permutation matrix P, with
/// A_detected = P A_lib P^T and P[i][mapping[i]] = 1.
fn perm_matrix(mapping: &[usize]) -> Vec<Vec<u8>> {
    let n = mapping.len();
    let mut p = vec![vec![0u8; n]; n];
    for (i, &k) in mapping.iter().enumerate() {
        p[i][k] = 1;
    }
    p
}

#[test]
fn sec_3_8_characteristic_polynomial() {
    // l^7 - 76 l^5 + 868 l^3, coefficients c_0..c_7.
    let expect = vec![0, 0, 0, 868, 0, -76, 0, 1];
    assert_eq!(CharPoly::of(&a_flc()).coefficients().unwrap(), expect);
    assert_eq!(CharPoly::of(&a2()).coefficients().unwrap(), expect);
}

#[test]
fn sec_3_8_eigenvalues() {
    let s = Spectrum::of(&a_flc());
    let mut re: Vec<f64> = s.eigen.eigenvalues.iter().map(|e| e.0).collect();
    re.sort_by(f64::total_cmp);
    let expect = [-7.87, -3.74, 0.0, 0.0, 0.0, 3.74, 7.87];
    for (a, b) in re.iter().zip(expect) {
        assert!((a - b).abs() < 0.01, "{re:?}");
    }
    // The triple zero is not simple; the four others are.
    assert_eq!(s.eigen.simple.len(), 4);
}

#[test]
fn sec_3_8_single_mapping_pi() {
    let out = spectral_match_matrices(
        &a_flc(),
        &a2(),
        SpectralOptions {
            all: true,
            budget: 1_000_000,
        },
    );
    let SpectralOutcome::Match(ms) = out else {
        panic!("{out:?}")
    };
    assert_eq!(ms.len(), 1, "exactly one mapping");
    // pi_{1->2} = (1 2 3 4 5 6 7 -> 2 4 5 1 7 6 3): library module j is detected module pi(j).
    let pi = [2usize, 4, 5, 1, 7, 6, 3];
    for (j, &pj) in pi.iter().enumerate() {
        assert_eq!(ms[0][pj - 1], j);
    }
    let p = perm_matrix(&ms[0]);
    let seed_p: Vec<Vec<u8>> = vec![
        vec![0, 0, 0, 1, 0, 0, 0],
        vec![1, 0, 0, 0, 0, 0, 0],
        vec![0, 0, 0, 0, 0, 0, 1],
        vec![0, 1, 0, 0, 0, 0, 0],
        vec![0, 0, 1, 0, 0, 0, 0],
        vec![0, 0, 0, 0, 0, 1, 0],
        vec![0, 0, 0, 0, 1, 0, 0],
    ];
    assert_eq!(p, seed_p);
    // The exact method finds the same single mapping.
    let ca = canonical_form(&a2());
    let cl = canonical_form(&a_flc());
    assert_eq!(ca.mapping_to(&cl).unwrap(), ms[0]);
    assert!(ca.group.is_trivial());
}

#[test]
fn sec_3_9_snake_exactly_p1_and_p2() {
    let a1 = m(&[&[0, 7, 0, 0], &[7, 0, 1, 0], &[0, 1, 0, 7], &[0, 0, 7, 0]]);
    let a2 = m(&[&[0, 1, 0, 7], &[1, 0, 7, 0], &[0, 7, 0, 0], &[7, 0, 0, 0]]);
    let s1 = Spectrum::of(&a1);
    let ev: Vec<f64> = s1.eigen.eigenvalues.iter().map(|e| e.0).collect();
    for (a, b) in ev.iter().zip([-7.52, -6.52, 6.52, 7.52]) {
        assert!((a - b).abs() < 0.01, "{ev:?}");
    }
    // P* has two blocks of two.
    let s2 = Spectrum::of(&a2);
    let pstar = recognition::spectral::p_star(&s1.eigen, &s2.eigen, 4).unwrap();
    assert_eq!(pstar, vec![vec![1, 2], vec![1, 2], vec![0, 3], vec![0, 3]]);
    let out = spectral_match_matrices(
        &a1,
        &a2,
        SpectralOptions {
            all: true,
            budget: 1_000,
        },
    );
    let SpectralOutcome::Match(mut ms) = out else {
        panic!("{out:?}")
    };
    ms.sort();
    let p1 = vec![
        vec![0, 0, 1, 0],
        vec![0, 1, 0, 0],
        vec![1, 0, 0, 0],
        vec![0, 0, 0, 1],
    ];
    let p2 = vec![
        vec![0, 1, 0, 0],
        vec![0, 0, 1, 0],
        vec![0, 0, 0, 1],
        vec![1, 0, 0, 0],
    ];
    let mut got: Vec<_> = ms.iter().map(|x| perm_matrix(x)).collect();
    got.sort();
    let mut want = vec![p1, p2];
    want.sort();
    assert_eq!(got, want);
    // The exact method: two automorphisms (the 180 degree turn), two mappings.
    let c2 = canonical_form(&a2);
    assert_eq!(c2.group.order().to_u64(), Some(2));
    let c1 = canonical_form(&a1);
    let base = c2.mapping_to(&c1).unwrap();
    let mut all: Vec<Vec<usize>> = c2
        .group
        .iter()
        .map(|al| al.iter().map(|&a| base[a as usize]).collect())
        .collect();
    all.sort();
    assert_eq!(all, ms);
}

#[test]
fn ring_spectrum_terminates_and_matches() {
    // Circulant-like matrices stall an unshifted Schur iteration; the method must still finish.
    use recognition::families::{Family, SeedRng, relabel};
    for n in [10usize, 12, 31] {
        let a = Family::Ring.build(n, 0);
        let (b, _) = relabel(&a, &mut SeedRng::new(n as u64));
        let s = Spectrum::of(&a);
        assert_eq!(s.eigen.eigenvalues.len(), n);
        let out = spectral_match_matrices(&a, &b, SpectralOptions::default());
        let SpectralOutcome::Match(ms) = out else {
            panic!("{out:?}")
        };
        assert!(b.maps_onto(&a, &ms[0]));
    }
}

#[test]
fn non_normal_robots_stay_recognisable_by_the_spectral_method() {
    // A relabelled head-to-tail snake is similar to a symmetric matrix only through
    // diag(7^(i/2)); without balancing its real eigenvalues come back complex and the spectral
    // method wrongly finds no permutation (the dissertation's numerical-stability limit).
    use recognition::families::{Family, SeedRng, relabel};
    for (fam, n) in [
        (Family::Snake, 40),
        (Family::Centipede, 40),
        (Family::Plane, 36),
    ] {
        let a = fam.build(n, 7);
        let (b, _) = relabel(&a, &mut SeedRng::new(8));
        let out = spectral_match_matrices(&a, &b, SpectralOptions::default());
        let SpectralOutcome::Match(ms) = out else {
            panic!("{}: {out:?}", fam.name())
        };
        assert!(b.maps_onto(&a, &ms[0]));
        assert!(Spectrum::of(&b).eigen.simple.len() > n / 3);
    }
}
