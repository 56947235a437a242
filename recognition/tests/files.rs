//! The vendored `.ckbot` files (`library/`, and `tests/data/` for the malformed one): they are
//! the upstream bytes, all load (Loop6 rejected naming file and line), round-trip through export,
//! and recognise themselves under 100 random relabellings.

use std::path::{Path, PathBuf};

use recognition::ckbot::{self, parse_str};
use recognition::families::{SeedRng, relabel};
use recognition::{Library, Method};

fn library_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("library")
}

/// A folder in the temp dir that is removed when the test ends, also when it panics.
struct TempFolder(PathBuf);

impl TempFolder {
    fn new(name: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        TempFolder(dir)
    }
}

impl Drop for TempFolder {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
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
fn every_vendored_file_loads_and_round_trips() {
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
    let dir = TempFolder::new("ckbot-rec-test");
    std::fs::copy(&p, dir.0.join("Loop6.ckbot")).unwrap();
    std::fs::copy(library_dir().join("Snake.ckbot"), dir.0.join("Snake.ckbot")).unwrap();
    let (lib, skipped) = Library::load_dir(&dir.0).unwrap();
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

/// FNV-1a, 64 bits: enough to notice an edited copy, and no dependency for one test.
fn fnv1a64(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ u64::from(*b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

#[test]
fn the_copies_are_the_upstream_files_byte_for_byte() {
    // `tests/data/vendored.txt` lists each upstream file as copied; a copy that an editor or a
    // line-ending conversion touched no longer has its real quirks and fails here.
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data");
    let manifest = std::fs::read_to_string(data.join("vendored.txt")).unwrap();
    let mut listed = Vec::new();
    for line in manifest.lines().filter(|l| !l.starts_with('#')) {
        let [name, len, hash] = line.split(' ').collect::<Vec<_>>()[..] else {
            panic!("vendored.txt: bad line {line:?}");
        };
        let path = if name == "Loop6.ckbot" {
            data.join(name)
        } else {
            library_dir().join(name)
        };
        let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        assert_eq!(bytes.len().to_string(), len, "{name}: length");
        assert_eq!(format!("{:016x}", fnv1a64(&bytes)), hash, "{name}: content");
        listed.push(name.to_string());
    }
    // Every library file is listed, and the known quirks are really in the copies.
    let mut in_library: Vec<String> = files()
        .iter()
        .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    in_library.push("Loop6.ckbot".into());
    in_library.sort();
    assert_eq!(listed, in_library);
    let tap = std::fs::read(library_dir().join("Tap.ckbot")).unwrap();
    assert_ne!(tap.last(), Some(&b'\n'), "Tap.ckbot has no final newline");
    let snake = std::fs::read_to_string(library_dir().join("Snake.ckbot")).unwrap();
    assert!(
        snake.lines().any(|l| l.ends_with(' ')),
        "Snake.ckbot has trailing spaces"
    );
}
