//! Gait remapping: a library gait runs on a relabelled robot module by module, and symmetric
//! robots expose every valid mapping.

use std::path::Path;

use recognition::ckbot::{self, CkbotConfig, GaitMotion};
use recognition::families::{SeedRng, relabel};
use recognition::gait::{column_for, remap_gait};
use recognition::{Library, Method};

fn lib() -> Library {
    Library::load_dir(&Path::new(env!("CARGO_MANIFEST_DIR")).join("library"))
        .unwrap()
        .0
}

#[test]
fn relabelled_snake_runs_the_library_columns() {
    let lib = lib();
    let snake = lib.find("Snake").unwrap();
    let m = &lib.entries()[snake].config.matrix;
    let mut rng = SeedRng::new(21);
    for _ in 0..20 {
        let (det, p) = relabel(m, &mut rng);
        let r = lib.recognize(&det, Method::Exact);
        assert_eq!(r.matched, Some(snake));
        let mapping = r.mapping.clone().unwrap();
        // Snake is asymmetric, so the mapping is exactly the inverse relabelling.
        for (j, &pj) in p.iter().enumerate() {
            assert_eq!(mapping[pj], j);
        }
        let g = lib.remapped_gait(snake, 1, &mapping).unwrap();
        let GaitMotion::Periodic {
            amplitude, phase, ..
        } = &g.motion
        else {
            panic!("Snake gait 1 is periodic")
        };
        let GaitMotion::Periodic {
            amplitude: la,
            phase: lp,
            ..
        } = &lib.entries()[snake].config.gaits.as_ref().unwrap().gaits[0].motion
        else {
            panic!()
        };
        for (j, &pj) in p.iter().enumerate() {
            assert_eq!(amplitude[pj], la[j]);
            assert_eq!(phase[pj], lp[j]);
        }
        let lib_gait = &lib.entries()[snake].config.gaits.as_ref().unwrap().gaits[0];
        assert_eq!(column_for(lib_gait, &mapping, p[0])[0], la[0]);
    }
}

#[test]
fn short_rows_pad_with_zero_and_fixed_period_is_kept() {
    let text = "ConfigName:\nT\nConnMatrix:\n0 7 0\n1 0 7\n0 1 0\nGaits:\nGain 1\nGait 1\nType Fixed\n10 20\n30 40 50 60\n4\n";
    let c: CkbotConfig = ckbot::parse_str(text, Path::new("t")).unwrap().config;
    let g = &c.gaits.unwrap().gaits[0];
    let r = remap_gait(g, &[2, 1, 0]);
    assert_eq!(
        r.motion,
        GaitMotion::Fixed {
            rows: vec![vec![0.0, 20.0, 10.0], vec![50.0, 40.0, 30.0]],
            period: 4.0
        }
    );
}

#[test]
fn symmetric_robot_exposes_every_mapping() {
    // The dissertation's head-to-head snake (sec. 3.9) stored as a library entry.
    let text = "ConfigName:\nHeadToHead\nConnMatrix:\n0 7 0 0\n7 0 1 0\n0 1 0 7\n0 0 7 0\nGaits:\nGain 1\nGait 1\nType Periodic\n1 2 3 4\n5 5 5 5\n0 0 0 0\n";
    let c = ckbot::parse_str(text, Path::new("h")).unwrap().config;
    let lib = Library::from_configs(vec![(c, None)]);
    let det = lib.entries()[0].config.matrix.permuted(&[1, 2, 3, 0]);
    let r = lib.recognize(&det, Method::Exact);
    assert_eq!(r.automorphisms().to_u64(), Some(2));
    let all: Vec<Vec<usize>> = r.all_mappings().collect();
    assert_eq!(all.len(), 2);
    assert_eq!(
        all[0],
        r.mapping.clone().unwrap(),
        "the chosen mapping comes first"
    );
    assert_ne!(all[0], all[1]);
    for m in &all {
        assert!(det.maps_onto(&lib.entries()[0].config.matrix, m));
    }
    // Deterministic: the same input gives the same chosen mapping.
    let again = lib.recognize(&det, Method::Exact);
    assert_eq!(again.mapping, r.mapping);
}

#[test]
fn spectral_method_declines_huge_robots_instead_of_hanging() {
    use recognition::families::Family;
    let big = Family::RandomTree.build(recognition::library::SPECTRAL_MAX_MODULES + 1, 1);
    let lib = Library::from_configs(vec![(CkbotConfig::bare("Big".into(), big.clone()), None)]);
    let r = lib.recognize(&big, Method::Spectral);
    assert_eq!(r.matched, None);
    assert!(r.spectral.unwrap().gave_up);
    // The exact method still matches it, and `both` reports the exact result.
    assert_eq!(lib.recognize(&big, Method::Both).matched, Some(0));
}
