//! Property tests: generated CKBot robots, randomly relabelled, are always recognised with a
//! mapping satisfying `A[i][k] == A_lib[mapping[i]][mapping[k]]`; distinct robots never match;
//! the automorphism group agrees with brute force on small robots. Seeds are explicit so every
//! failure replays.

mod common;

use proptest::prelude::*;
use recognition::PortAdjacencyMatrix;
use recognition::canon::canonical_form;
use recognition::families::{Family, SeedRng, random_robot, relabel};
use recognition::spectral::{SpectralOptions, SpectralOutcome, spectral_match_matrices};

fn config() -> ProptestConfig {
    ProptestConfig {
        cases: 64,
        failure_persistence: None,
        rng_seed: proptest::test_runner::RngSeed::Fixed(0xC0FFEE),
        ..ProptestConfig::default()
    }
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn relabelled_family_robots_are_recognised(fam in 0usize..8, n in 2usize..80, seed: u64) {
        let a = Family::ALL[fam].build(n, seed);
        let mut rng = SeedRng::new(seed ^ 1);
        let (b, _) = relabel(&a, &mut rng);
        let ca = canonical_form(&a);
        let cb = canonical_form(&b);
        prop_assert_eq!(&ca.code, &cb.code);
        let map = cb.mapping_to(&ca).unwrap();
        prop_assert!(b.maps_onto(&a, &map));
        // Another robot of the same family and size: an equal code must be a real isomorphism.
        let other = Family::ALL[fam].build(n, seed.wrapping_add(1));
        if let Some(m) = canonical_form(&other).mapping_to(&ca) {
            prop_assert!(other.maps_onto(&a, &m));
        }
        prop_assert_eq!(ca.group.order(), cb.group.order());
        // Every generator is an automorphism.
        for g in cb.group.generators() {
            let g: Vec<usize> = g.iter().map(|&x| x as usize).collect();
            prop_assert!(b.maps_onto(&b, &g));
        }
    }

    #[test]
    fn spectral_agrees_on_small_relabelled_robots(n in 2usize..16, seed: u64) {
        let mut rng = SeedRng::new(seed);
        let a = random_robot(n, &mut rng);
        let (b, _) = relabel(&a, &mut rng);
        match spectral_match_matrices(&a, &b, SpectralOptions::default()) {
            SpectralOutcome::Match(ms) => prop_assert!(b.maps_onto(&a, &ms[0])),
            other => prop_assert!(false, "spectral failed: {:?}", other),
        }
    }

    #[test]
    fn codes_equal_iff_isomorphic_small(n in 2usize..8, s1: u64, s2: u64) {
        let a = random_robot(n, &mut SeedRng::new(s1));
        let b = random_robot(n, &mut SeedRng::new(s2));
        let iso = !common::brute_isomorphisms(&b, &a).is_empty();
        let ca = canonical_form(&a);
        let cb = canonical_form(&b);
        prop_assert_eq!(ca.code == cb.code, iso);
        if let Some(m) = cb.mapping_to(&ca) {
            prop_assert!(b.maps_onto(&a, &m));
        }
        // Distinct robots are never accepted by the spectral method either.
        if !iso {
            let out = spectral_match_matrices(&a, &b, SpectralOptions::default());
            prop_assert!(!matches!(out, SpectralOutcome::Match(_)));
        }
    }

    #[test]
    #[allow(clippy::needless_range_loop)] // (i, j) index a pair of cells, not one row
    fn mixed_labels_match_brute_force(n in 1usize..8, bits: u64, seed: u64) {
        // Links with ports drawn from {1, 7} on each side: some modules port-distinct, some not,
        // directed labels; exercises the general path against the oracle.
        let mut rows = vec![vec![0i64; n]; n];
        let mut k = 0;
        for i in 0..n {
            for j in i + 1..n {
                if bits >> (k % 64) & 1 == 1 {
                    rows[i][j] = if bits >> ((k + 17) % 64) & 1 == 1 { 7 } else { 1 };
                    rows[j][i] = if bits >> ((k + 33) % 64) & 1 == 1 { 7 } else { 1 };
                }
                k += 1;
            }
        }
        let a = PortAdjacencyMatrix::from_rows_unconnected(&rows).unwrap();
        let (b, _) = relabel(&a, &mut SeedRng::new(seed));
        let (ca, cb) = (canonical_form(&a), canonical_form(&b));
        prop_assert_eq!(&ca.code, &cb.code);
        prop_assert!(b.maps_onto(&a, &cb.mapping_to(&ca).unwrap()));
        let autos = common::brute_isomorphisms(&a, &a);
        prop_assert_eq!(ca.group.order().to_u64(), Some(autos.len() as u64));
        prop_assert_eq!(ca.group.iter().count(), autos.len());
        // A different robot: equal codes only if brute force finds an isomorphism.
        let c = PortAdjacencyMatrix::from_rows_unconnected(&{
            let mut r = rows.clone();
            if n >= 2 {
                r[0][1] = if r[0][1] == 0 { 7 } else { 0 };
                r[1][0] = if r[0][1] == 0 { 0 } else { 1 };
            }
            r
        })
        .unwrap();
        let iso = !common::brute_isomorphisms(&c, &a).is_empty();
        prop_assert_eq!(canonical_form(&c).code == ca.code, iso);
    }

    #[test]
    fn general_path_groups_match_brute_force(n in 1usize..8, bits: u32, seed: u64) {
        // Repeated labels (every link 7/7) force the individualisation-refinement path;
        // disconnected graphs too.
        let mut edges = Vec::new();
        let mut k = 0;
        for i in 0..n {
            for j in i + 1..n {
                if bits >> (k % 32) & 1 == 1 {
                    edges.push((i, j));
                }
                k += 1;
            }
        }
        let a = common::uniform(n, &edges, 7);
        let (b, _) = relabel(&a, &mut SeedRng::new(seed));
        let ca = canonical_form(&a);
        let cb = canonical_form(&b);
        prop_assert_eq!(&ca.code, &cb.code);
        let autos = common::brute_isomorphisms(&a, &a);
        prop_assert_eq!(ca.group.order().to_u64(), Some(autos.len() as u64));
        let mut listed: Vec<Vec<usize>> = ca
            .group
            .iter()
            .map(|g| g.iter().map(|&x| x as usize).collect())
            .collect();
        listed.sort();
        let mut want = autos;
        want.sort();
        prop_assert_eq!(listed, want);
        prop_assert!(b.maps_onto(&a, &cb.mapping_to(&ca).unwrap()));
    }
}

#[test]
fn fast_path_group_orders_of_symmetric_families() {
    // Port labels fix orientation: a ring of n turns n ways, a torus w x h translates w*h ways.
    assert_eq!(
        canonical_form(&Family::Ring.build(50, 0))
            .group
            .order()
            .to_u64(),
        Some(50)
    );
    let t = Family::Torus.build(100, 0);
    assert_eq!(
        canonical_form(&t).group.order().to_u64(),
        Some(t.len() as u64)
    );
    assert!(
        canonical_form(&Family::Snake.build(50, 0))
            .group
            .is_trivial()
    );
    // Lazy enumeration lists exactly the order, all distinct automorphisms.
    let r = Family::Ring.build(12, 0);
    let c = canonical_form(&r);
    let mut all: Vec<_> = c.group.iter().collect();
    assert_eq!(all.len(), 12);
    all.sort();
    all.dedup();
    assert_eq!(all.len(), 12);
    for g in &all {
        let g: Vec<usize> = g.iter().map(|&x| x as usize).collect();
        assert!(r.maps_onto(&r, &g));
    }
}

#[test]
fn huge_groups_are_counted_not_listed() {
    // A star of 30 arms all linked 7/7: 30! automorphisms; the count is exact and enumeration
    // is lazy (we take three).
    let edges: Vec<(usize, usize)> = (1..=30).map(|i| (0, i)).collect();
    let star = common::uniform(31, &edges, 7);
    let c = canonical_form(&star);
    assert_eq!(
        c.group.order().to_string(),
        "265252859812191058636308480000000"
    );
    let first: Vec<_> = c.group.iter().take(3).collect();
    assert_eq!(first.len(), 3);
    for g in first {
        let g: Vec<usize> = g.iter().map(|&x| x as usize).collect();
        assert!(star.maps_onto(&star, &g));
    }
}

#[test]
fn large_robots_canonise_consistently() {
    for fam in Family::ALL {
        let a = fam.build(3000, 9);
        let (b, _) = relabel(&a, &mut SeedRng::new(10));
        let ca = canonical_form(&a);
        let cb = canonical_form(&b);
        assert_eq!(ca.code, cb.code, "{}", fam.name());
        assert!(b.maps_onto(&a, &cb.mapping_to(&ca).unwrap()));
    }
    let _: Option<PortAdjacencyMatrix> = None;
}

#[test]
fn tree_path_counts_identical_subtrees() {
    // Two spiders of 5 identical 3-module legs, centres joined: a symmetric bicentre.
    // |Aut| = 2 * 5! * 5! = 28800; labels all 7/7 so the port-distinct fast path cannot apply.
    let mut edges = Vec::new();
    let spider = |c: usize, first: usize, edges: &mut Vec<(usize, usize)>| {
        for leg in 0..5 {
            let a = first + 3 * leg;
            edges.push((c, a));
            edges.push((a, a + 1));
            edges.push((a + 1, a + 2));
        }
    };
    spider(0, 2, &mut edges);
    spider(1, 17, &mut edges);
    edges.push((0, 1));
    let t = common::uniform(32, &edges, 7);
    let c = canonical_form(&t);
    assert_eq!(c.group.order().to_u64(), Some(28_800));
    let mut rng = SeedRng::new(77);
    for _ in 0..20 {
        let (r, _) = relabel(&t, &mut rng);
        let cr = canonical_form(&r);
        assert_eq!(cr.code, c.code);
        assert!(r.maps_onto(&t, &cr.mapping_to(&c).unwrap()));
        assert_eq!(cr.group.order().to_u64(), Some(28_800));
        for g in cr.group.generators() {
            let g: Vec<usize> = g.iter().map(|&x| x as usize).collect();
            assert!(r.maps_onto(&r, &g));
        }
    }
    // Lazily enumerated elements are automorphisms and distinct (first 500).
    let els: Vec<_> = c.group.iter().take(500).collect();
    let mut d = els.clone();
    d.sort();
    d.dedup();
    assert_eq!(d.len(), 500);
    for g in &els {
        let g: Vec<usize> = g.iter().map(|&x| x as usize).collect();
        assert!(t.maps_onto(&t, &g));
    }
    // One leg of the second spider one module shorter: the halves differ, 4! * 5! remain.
    let e2: Vec<_> = edges.iter().copied().filter(|&e| e != (30, 31)).collect();
    let t2 = common::uniform(31, &e2, 7);
    assert_eq!(canonical_form(&t2).group.order().to_u64(), Some(2880));
    assert_ne!(canonical_form(&t2).code, c.code);
}
