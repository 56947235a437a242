//! Matrix validation (errors and warnings), parser errors with file and line, and a fuzz-style
//! property: random bytes and mangled real files never panic the reader.

use std::path::Path;

use proptest::prelude::*;
use recognition::ckbot::parse_str;
use recognition::{MatrixError, MatrixWarning, PortAdjacencyMatrix};

fn rows(r: &[&[i64]]) -> Vec<Vec<i64>> {
    r.iter().map(|x| x.to_vec()).collect()
}

#[test]
fn matrix_errors() {
    use MatrixError::*;
    let e = |r: &[&[i64]]| PortAdjacencyMatrix::from_rows(&rows(r)).unwrap_err();
    assert!(matches!(
        e(&[&[0, 11], &[1, 0]]),
        OutOfRange {
            row: 0,
            col: 1,
            value: 11
        }
    ));
    assert!(matches!(
        e(&[&[0, -1], &[1, 0]]),
        OutOfRange { value: -1, .. }
    ));
    assert!(matches!(
        e(&[&[3, 1], &[1, 0]]),
        NonZeroDiagonal { index: 0, value: 3 }
    ));
    assert!(matches!(
        e(&[&[0, 7], &[0, 0]]),
        OneSided {
            row: 0,
            col: 1,
            value: 7
        }
    ));
    assert!(matches!(
        e(&[&[0, 8], &[1, 0]]),
        TwoFaceNotReciprocated {
            row: 0,
            col: 1,
            value: 8,
            back: 1
        }
    ));
    assert!(matches!(
        e(&[&[0, 2], &[9, 0]]),
        TwoFaceNotReciprocated {
            row: 1,
            col: 0,
            value: 9,
            back: 2
        }
    ));
    assert!(matches!(
        e(&[&[0, 7, 0], &[1, 0, 0], &[0, 0, 0]]),
        Disconnected {
            components: 2,
            unreachable: 2
        }
    ));
    assert!(matches!(
        e(&[&[0, 7, 0], &[1, 0]]),
        NotSquare { row: 0, .. }
    ));
    assert!(matches!(PortAdjacencyMatrix::from_rows(&[]), Err(Empty)));
    let msg = e(&[&[0, 7], &[0, 0]]).to_string();
    assert!(msg.contains("module 1 does not see module 0"), "{msg}");
}

#[test]
fn matrix_warnings() {
    let ok = |r: &[&[i64]]| PortAdjacencyMatrix::from_rows(&rows(r)).unwrap();
    // Odd with odd, even with even, 7 with any single port, 8 with 8, 9 with 10: no warning.
    for (p, q) in [(1, 3), (2, 4), (7, 2), (7, 7), (8, 8), (9, 10), (5, 7)] {
        assert!(ok(&[&[0, p], &[q, 0]]).warnings().is_empty(), "{p} {q}");
    }
    // Odd with even, 9 with 9, 8 with 10: accepted with a warning.
    for (p, q) in [(1, 2), (9, 9), (8, 10), (4, 3)] {
        let w = ok(&[&[0, p], &[q, 0]]).warnings();
        assert!(
            matches!(
                w[..],
                [MatrixWarning::ImpossiblePortPair { a: 0, b: 1, .. }]
            ),
            "{p} {q}: {w:?}"
        );
    }
    // One receiver used for two neighbours (port 8 covers ports 1 and 2).
    let w = ok(&[&[0, 8, 1], &[8, 0, 0], &[1, 0, 0]]).warnings();
    assert!(
        matches!(w[..], [MatrixWarning::PortConflict { module: 0, .. }]),
        "{w:?}"
    );
}

#[test]
fn parser_errors_name_the_line() {
    let f = Path::new("robot.ckbot");
    let base = "ConfigName:\nX\n\nConnMatrix:\n0 7\n1 0\n\nGaits:\nGain 1\nGait 1\nType Periodic\n1 2\n3 4\n5 6\n";
    assert!(parse_str(base, f).is_ok());
    let cases = [
        (base.replace("1 0\n", "1 0 0\n"), 6, "not square"),
        (base.replace("0 7\n", "0 12\n"), 5, "ports are 1-10"),
        (base.replace("0 7\n", "0 x\n"), 5, "not an integer"),
        (base.replace("1 0\n", "0 0\n"), 5, "does not see"),
        (base.replace("5 6\n", ""), 10, "exactly 3"),
        (base.replace("Type Periodic\n", ""), 10, "no `Type`"),
        (base.replace("Gain 1\n", "Gain\n"), 9, "Gain"),
        (base.replace("3 4\n", "3 four\n"), 13, "neither"),
        (base.replace("ConfigName:\nX\n", ""), 1, "ConfigName"),
        (format!("{base}Gait 2\nType Fixed\n1 2\n"), 17, "period"),
    ];
    for (text, line, needle) in cases {
        let e = parse_str(&text, f).unwrap_err();
        assert_eq!(e.line, line, "{e}");
        assert!(e.to_string().contains(needle), "{e}");
        assert!(e.to_string().starts_with("robot.ckbot:"), "{e}");
    }
}

proptest! {
    #![proptest_config(ProptestConfig {
        cases: 512,
        failure_persistence: None,
        rng_seed: proptest::test_runner::RngSeed::Fixed(42),
        ..ProptestConfig::default()
    })]

    #[test]
    fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..400)) {
        let _ = recognition::ckbot::parse_bytes(&bytes, Path::new("fuzz"));
    }

    #[test]
    fn mangled_real_files_never_panic(idx in 0usize..13, cut in 0usize..4000, junk in "[0-9 :#\\-\\r\\nGaitTypeFxd.]{0,40}") {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("library");
        let mut files: Vec<_> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().path()).collect();
        files.sort();
        let text = std::fs::read_to_string(&files[idx % files.len()]).unwrap();
        let cut = cut.min(text.len());
        let cut = (0..=cut).rev().find(|&c| text.is_char_boundary(c)).unwrap_or(0);
        let mangled = format!("{}{}{}", &text[..cut], junk, &text[cut..]);
        if let Ok(l) = parse_str(&mangled, Path::new("m")) {
            // Whatever loads must round-trip.
            let back = parse_str(&l.config.to_ckbot_string(), Path::new("m2")).unwrap();
            prop_assert_eq!(back.config, l.config);
        }
    }
}

#[test]
fn commented_out_gait_rows_are_skipped() {
    let text = "ConfigName:\nX\nConnMatrix:\n0 7\n1 0\nGaits:\nGain 1\n\
                Gait 1\nType Fixed\n0 0\n9000 9000\n2\n\n\
                #Gait 2\nType Fixed\n1 1\n5\n\n\
                # Gait 3 -- a titled comment, not a switch\nGait 3\nType Periodic\n1 2\n3 4\n5 6\n";
    let l = parse_str(text, Path::new("c.ckbot")).unwrap();
    let g = &l.config.gaits.unwrap().gaits;
    assert_eq!(g.iter().map(|g| g.number).collect::<Vec<_>>(), [1, 3]);
    assert_eq!(
        g[0].motion,
        recognition::GaitMotion::Fixed {
            rows: vec![vec![0.0, 0.0], vec![9000.0, 9000.0]],
            period: 2.0
        }
    );
    assert_eq!(
        l.warnings
            .iter()
            .filter(|w| w.message.contains("line 14"))
            .count(),
        3
    );
}
