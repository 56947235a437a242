//! The shared `.ckbot` files: all load (Loop6 rejected naming file and line), round-trip through
//! export, and recognise themselves under 100 random relabellings.

use std::path::{Path, PathBuf};

use recognition::ckbot::{self, parse_str};
use recognition::families::{SeedRng, relabel};
use recognition::{Library, Method};

fn library_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("library")
}

fn files() -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(library_dir())
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "ckbot"))
        .collect();
    v.sort();
    v
}

#[test]
fn every_shared_file_loads_and_round_trips() {
    let names: Vec<String> = files()
        .iter()
        .map(|p| p.file_stem().unwrap().to_string_lossy().into_owned())
        .collect();
    assert_eq!(
        names,
        [
            "FoldOver",
            "Loop",
            "Plus",
            "Plus2",
            "Slinky",
            "Slither",
            "Snake",
            "Splits",
            "Tap",
            "Tee",
            "TeeStationary",
            "Test",
            "Twist"
        ]
    );
    for p in files() {
        let loaded = ckbot::load(&p).unwrap_or_else(|e| panic!("{e}"));
        let c = &loaded.config;
        assert_eq!(c.name, p.file_stem().unwrap().to_string_lossy());
        assert!(c.gaits.as_ref().is_some_and(|g| !g.gaits.is_empty()));
        let text = c.to_ckbot_string();
        let back = parse_str(&text, Path::new("export")).unwrap();
        assert_eq!(&back.config, c, "round trip of {}", p.display());
        // CRLF and no final newline must not change anything.
        let raw = std::fs::read_to_string(&p).unwrap();
        let crlf = raw.replace('\n', "\r\n");
        assert_eq!(&parse_str(crlf.trim_end(), &p).unwrap().config, c);
    }
}

#[test]
fn quirks_are_read_as_the_files_mean() {
    let dir = library_dir();
    // Older layout: one Type before the first gait.
    let lp = ckbot::load(&dir.join("Loop.ckbot")).unwrap().config;
    let set = lp.gaits.unwrap();
    assert_eq!(set.shared_type, Some(recognition::GaitType::Fixed));
    assert_eq!(set.gaits.len(), 3);
    match &set.gaits[1].motion {
        recognition::GaitMotion::Fixed { rows, period } => {
            assert_eq!(rows.len(), 5);
            assert_eq!(*period, 7.0);
        }
        other => panic!("{other:?}"),
    }
    // Gait rows longer than the module count: accepted with a warning naming the line.
    let fo = ckbot::load(&dir.join("FoldOver.ckbot")).unwrap();
    assert!(
        fo.warnings
            .iter()
            .any(|w| w.line == 68 && w.message.contains("extra")),
        "{:?}",
        fo.warnings
    );
    // `Gait 1:` with a colon, no final newline, periodic rows.
    let tap = ckbot::load(&dir.join("Tap.ckbot")).unwrap().config;
    let g = &tap.gaits.unwrap().gaits;
    assert_eq!(g.iter().map(|g| g.number).collect::<Vec<_>>(), [1, 2]);
    // ForwardVector in the middle of the gaits (Twist).
    let tw = ckbot::load(&dir.join("Twist.ckbot")).unwrap().config;
    assert!(tw.forward_vector.is_some());
    assert_eq!(tw.gaits.unwrap().gaits.len(), 4);
    // Two-face links 9/10.
    assert_eq!(tw.matrix.get(0, 1), 9);
    assert_eq!(tw.matrix.get(1, 0), 10);
    // Commented-out gait text is not data: FoldOver has exactly two gaits.
    assert_eq!(fo.config.gaits.unwrap().gaits.len(), 2);
}

#[test]
fn loop6_is_rejected_naming_file_and_line() {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/Loop6.ckbot");
    let e = ckbot::load(&p).unwrap_err();
    assert_eq!(e.line, 8);
    assert!(e.file.ends_with("Loop6.ckbot"));
    let msg = e.to_string();
    assert!(msg.contains("Loop6.ckbot:8:"), "{msg}");
    assert!(msg.contains("not square"), "{msg}");
    // A library folder holding it skips it and says why; the other files still load.
    let dir = std::env::temp_dir().join(format!("ckbot-rec-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::copy(&p, dir.join("Loop6.ckbot")).unwrap();
    std::fs::copy(library_dir().join("Snake.ckbot"), dir.join("Snake.ckbot")).unwrap();
    let (lib, skipped) = Library::load_dir(&dir).unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
    assert_eq!(lib.len(), 1);
    assert_eq!(skipped.len(), 1);
    assert_eq!(skipped[0].line, 8);
    // Only Loop6 in a folder: nothing loadable is an error.
    assert!(Library::load_dir(p.parent().unwrap()).is_err());
}

#[test]
fn every_file_recognises_itself_under_100_relabellings() {
    let (lib, skipped) = Library::load_dir(&library_dir()).unwrap();
    assert!(skipped.is_empty());
    let mut rng = SeedRng::new(3);
    for (idx, e) in lib.entries().iter().enumerate() {
        let same = lib.lookup(&e.canon);
        for _ in 0..100 {
            let (m, _) = relabel(&e.config.matrix, &mut rng);
            let r = lib.recognize(&m, Method::Exact);
            assert_eq!(r.same_shape, same);
            assert!(same.contains(&idx));
            let map = r.mapping.clone().unwrap();
            let target = &lib.entries()[r.matched.unwrap()].config.matrix;
            assert!(m.maps_onto(target, &map), "{}", e.config.name);
        }
        // The spectral method on a few relabellings (it is slower and symmetric robots search).
        for _ in 0..5 {
            let (m, _) = relabel(&e.config.matrix, &mut rng);
            let s = lib.recognize_spectral(&m);
            let i = s
                .matched
                .unwrap_or_else(|| panic!("spectral {}", e.config.name));
            assert!(same.contains(&i));
            assert!(m.maps_onto(&lib.entries()[i].config.matrix, &s.mapping.unwrap()));
        }
    }
}

#[test]
fn tee_and_teestationary_are_twins() {
    let (lib, _) = Library::load_dir(&library_dir()).unwrap();
    let tee = lib.find("Tee").unwrap();
    let r = lib.recognize(&lib.entries()[tee].config.matrix, Method::Exact);
    let names: Vec<&str> = r
        .same_shape
        .iter()
        .map(|&i| lib.entries()[i].config.name.as_str())
        .collect();
    assert_eq!(names, ["Tee", "TeeStationary"]);
    assert_eq!(r.matched, Some(tee));
    let rs = lib.recognize(&lib.entries()[tee].config.matrix, Method::Spectral);
    assert_eq!(rs.same_shape, r.same_shape);
}

#[test]
fn library_copies_match_the_shared_folder_when_present() {
    // The shared folder sits beside the repository on the development machine; elsewhere this
    // test has nothing to compare and passes trivially.
    let shared = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/ckbot-configs");
    let Ok(rd) = std::fs::read_dir(&shared) else {
        return;
    };
    let mut seen = 0;
    for e in rd {
        let p = e.unwrap().path();
        if p.extension().is_none_or(|x| x != "ckbot") {
            continue;
        }
        seen += 1;
        let name = p.file_name().unwrap();
        if name == "Loop6.ckbot" {
            assert_eq!(ckbot::load(&p).unwrap_err().line, 8);
            continue;
        }
        ckbot::load(&p).unwrap_or_else(|e| panic!("{e}"));
        let copy = library_dir().join(name);
        assert_eq!(std::fs::read(&p).unwrap(), std::fs::read(copy).unwrap());
    }
    assert_eq!(seen, 14);
}
