//! Unit tests of the camera state machine: frames rendered here as the world would.

use super::*;
use bus::catalog::CONTROLLER_NODE;
use proptest::prelude::*;

const PERIOD: u64 = 100_000;

/// A camera of the torso with the default parameters.
fn camera(calibrated: bool, gain: f64, bias: f64) -> Camera {
    let params = SaeParams {
        per_camera_calibration: calibrated,
        ..SaeParams::default()
    };
    Camera::new(CameraConfig::new(0, params).with_calibration(gain, bias)).unwrap()
}

/// Whether `pattern`'s LED is lit in frame `k` when the camera starts watching at `phase`.
fn lit(pattern: u8, phase: u32, k: u64) -> bool {
    pattern >> ((k as u32 + phase) % 8) & 1 == 1
}

fn frame(seq: u32, blobs: Vec<Blob>) -> CameraFrame {
    CameraFrame {
        seq,
        blobs,
        pitch_cdeg: 0,
        roll_cdeg: 0,
    }
}

/// Feeds `frames` to `cam`, returning every output.
fn feed(cam: &mut Camera, frames: impl IntoIterator<Item = CameraFrame>) -> Vec<Output> {
    let mut out = Vec::new();
    for f in frames {
        let now = SimTime(f.seq as u64 * PERIOD);
        cam.handle(now, Input::Frame(f), &mut out);
    }
    out
}

/// Frames of one LED at `column` showing `pattern` from `phase`, `pixels(k)` large.
fn led_frames(
    pattern: u8,
    phase: u32,
    column: i16,
    count: u64,
    pixels: impl Fn(u64) -> f64,
) -> Vec<CameraFrame> {
    (0..count)
        .map(|k| {
            let blobs = if lit(pattern, phase, k) {
                vec![Blob {
                    pixels: pixels(k).round() as u16,
                    column,
                }]
            } else {
                vec![]
            };
            frame(k as u32, blobs)
        })
        .collect()
}

fn messages(out: &[Output]) -> Vec<Message> {
    out.iter()
        .filter_map(|o| match o {
            Output::Can(f) => Some(Message::from_frame(f).unwrap()),
            _ => None,
        })
        .collect()
}

fn sightings(out: &[Output]) -> Vec<(u8, u16, i16)> {
    messages(out)
        .into_iter()
        .filter_map(|m| match m {
            Message::Sighting {
                pattern,
                distance_mm,
                bearing_cdeg,
                ..
            } => Some((pattern, distance_mm, bearing_cdeg)),
            _ => None,
        })
        .collect()
}

/// What a camera of `gain` and `bias` renders for a blob `metres` away.
fn rendered(metres: f64, gain: f64, bias: f64) -> f64 {
    gain * calibration::pixels_at(metres / calibration::METRES_PER_UNIT) + bias
}

#[test]
fn every_pattern_decodes_from_every_phase_within_two_periods() {
    for pattern in led::ALL {
        for phase in 0..8 {
            let mut cam = camera(true, 1.0, 0.0);
            let out = feed(&mut cam, led_frames(pattern, phase, 40, 16, |_| 400.0));
            let s = sightings(&out);
            assert!(!s.is_empty(), "{pattern:#010b} from phase {phase}");
            assert!(s.iter().all(|(p, _, _)| *p == pattern));
            // A column of 40 of 320 px is 7.5 degrees left.
            assert_eq!(s[0].2, 750);
        }
    }
}

#[test]
fn a_sighting_is_published_at_most_once_per_period() {
    let mut cam = camera(true, 1.0, 0.0);
    let out = feed(&mut cam, led_frames(led::LEFT, 3, -100, 80, |_| 300.0));
    let n = sightings(&out).len();
    // First one after 8 frames, then one every 8 frames: frames 8, 16, ..., 80 at most.
    assert!((9..=10).contains(&n), "{n} sightings in 80 frames");
    assert_eq!(cam.counters.sightings, n as u64);
}

#[test]
fn a_single_false_blob_never_makes_a_sighting_and_its_track_is_dropped() {
    let mut cam = camera(true, 1.0, 0.0);
    let mut frames: Vec<CameraFrame> = (0..20).map(|k| frame(k, vec![])).collect();
    frames[3].blobs.push(Blob {
        pixels: 900,
        column: 10,
    });
    let out = feed(&mut cam, frames);
    assert!(sightings(&out).is_empty());
    assert_eq!(cam.counters.false_tracks_dropped, 1);
    assert!(cam.tracks().is_empty());
}

#[test]
fn a_real_led_still_decodes_beside_false_blobs_elsewhere() {
    let mut cam = camera(true, 1.0, 0.0);
    let mut frames = led_frames(led::RIGHT, 5, 200, 24, |_| 350.0);
    for (k, f) in frames.iter_mut().enumerate() {
        if k % 5 == 2 {
            f.blobs.push(Blob {
                pixels: 500,
                column: -250 + 60 * (k as i16 % 4),
            });
        }
    }
    let out = feed(&mut cam, frames);
    let s = sightings(&out);
    assert!(!s.is_empty());
    assert!(s.iter().all(|(p, _, _)| *p == led::RIGHT), "{s:?}");
}

#[test]
fn a_track_follows_a_drifting_led() {
    let mut cam = camera(true, 1.0, 0.0);
    // 3 px a frame, well within the tolerance, 60 px over the run.
    let frames: Vec<CameraFrame> = (0..20u64)
        .map(|k| {
            let blobs = if lit(led::TORSO, 0, k) {
                vec![Blob {
                    pixels: 300,
                    column: -30 + 3 * k as i16,
                }]
            } else {
                vec![]
            };
            frame(k as u32, blobs)
        })
        .collect();
    let out = feed(&mut cam, frames);
    assert!(!sightings(&out).is_empty());
    assert_eq!(cam.tracks().len(), 1);
}

#[test]
fn distance_is_within_a_few_percent_with_the_cameras_own_calibration() {
    let (gain, bias) = (1.12, 14.0);
    for metres in [0.5, 1.0, 2.0] {
        let mut cam = camera(true, gain, bias);
        let px = rendered(metres, gain, bias);
        // +-1% noise frame to frame (alternating, as a mean over a period sees it).
        let out = feed(
            &mut cam,
            led_frames(led::LEFT, 0, 0, 16, |k| {
                px * if k % 2 == 0 { 1.01 } else { 0.99 }
            }),
        );
        let (_, mm, _) = sightings(&out)[0];
        let err = (mm as f64 / 1000.0 - metres).abs() / metres;
        assert!(err < 0.04, "{metres} m read as {mm} mm");
    }
}

#[test]
fn without_calibration_the_bias_shifts_the_distance() {
    let (gain, bias) = (1.0, 30.0);
    let metres = 1.0;
    let px = rendered(metres, gain, bias);
    let mut raw = camera(false, gain, bias);
    let (_, mm_raw, _) = sightings(&feed(&mut raw, led_frames(led::LEFT, 0, 0, 16, |_| px)))[0];
    let mut fixed = camera(true, gain, bias);
    let (_, mm_fixed, _) = sightings(&feed(&mut fixed, led_frames(led::LEFT, 0, 0, 16, |_| px)))[0];
    assert!((mm_fixed as f64 - 1000.0).abs() < 10.0, "{mm_fixed}");
    // More pixels than the curve expects: the uncalibrated camera thinks it nearer.
    assert!(mm_raw < 950, "{mm_raw}");
}

#[test]
fn a_blob_smaller_than_the_branch_reaches_is_far_and_a_near_one_close_enough() {
    let mut cam = camera(true, 1.0, 0.0);
    assert_eq!(cam.distance_mm(150.0), sensor_op::DISTANCE_FAR);
    let near = rendered(0.3, 1.0, 0.0);
    let out = feed(&mut cam, led_frames(led::RIGHT, 2, 0, 24, |_| near));
    let close = messages(&out)
        .into_iter()
        .filter(|m| matches!(m, Message::CloseEnough { pattern, .. } if *pattern == led::RIGHT))
        .count();
    // Beside every sighting, so the controller keeps hearing it.
    assert_eq!(close, sightings(&out).len());
    assert!(close >= 2);
    let far = rendered(1.5, 1.0, 0.0);
    let mut cam = camera(true, 1.0, 0.0);
    let out = feed(&mut cam, led_frames(led::RIGHT, 2, 0, 24, |_| far));
    assert!(
        !messages(&out)
            .iter()
            .any(|m| matches!(m, Message::CloseEnough { .. }))
    );
}

#[test]
fn a_sighted_track_is_lost_once_after_the_configured_frames() {
    let mut cam = camera(true, 1.0, 0.0);
    let lost_after = cam.config().params.lost_after_frames as usize;
    let mut frames = led_frames(led::LEFT, 0, 50, 16, |_| 300.0);
    // Then the cluster leaves the view (frame 16 on: nothing).
    frames.extend((16..16 + 3 * lost_after as u32).map(|k| frame(k, vec![])));
    let out = feed(&mut cam, frames);
    let lost: Vec<usize> = out
        .iter()
        .filter(|o| matches!(o, Output::Can(_)))
        .enumerate()
        .filter(|(_, o)| {
            matches!(o, Output::Can(f) if matches!(Message::from_frame(f), Ok(Message::Lost { pattern: led::LEFT, .. })))
        })
        .map(|(i, _)| i)
        .collect();
    assert_eq!(lost.len(), 1, "lost once");
    assert_eq!(cam.counters.lost, 1);
    assert!(cam.tracks().is_empty());
    // Not before: the last lit frame of LEFT from phase 0 in frames 8..16 is frame 11 (bit 3).
    let mut cam = camera(true, 1.0, 0.0);
    let mut frames = led_frames(led::LEFT, 0, 50, 16, |_| 300.0);
    frames.extend((16..11 + lost_after as u32).map(|k| frame(k, vec![])));
    let out = feed(&mut cam, frames);
    assert!(
        !messages(&out)
            .iter()
            .any(|m| matches!(m, Message::Lost { .. }))
    );
}

#[test]
fn set_led_changes_the_led_and_the_led_shows_at_start() {
    let mut cam = Camera::new(CameraConfig::new(1, SaeParams::default())).unwrap();
    let mut out = Vec::new();
    cam.handle(SimTime::ZERO, Input::Timer, &mut out);
    assert_eq!(out, vec![Output::Led(led::LEFT)]);
    assert_eq!(cam.next_deadline(), SimTime::MAX);
    out.clear();
    let set = |pattern| {
        Input::Can(
            Message::SetLed {
                camera: CAMERA_NODE,
                pattern,
            }
            .to_frame(),
        )
    };
    cam.handle(SimTime(1), set(led::EXTRA[0]), &mut out);
    assert!(out.contains(&Output::Led(led::EXTRA[0])));
    assert_eq!(cam.led(), led::EXTRA[0]);
    out.clear();
    // The same pattern again: nothing changes.
    cam.handle(SimTime(2), set(led::EXTRA[0]), &mut out);
    assert!(out.is_empty());
    // Another node's SetLed (not the camera's id) is not ours.
    let other = Message::SetLed {
        camera: 0x21,
        pattern: 0,
    }
    .to_frame();
    cam.handle(SimTime(3), Input::Can(other), &mut out);
    assert!(out.is_empty());
    assert_eq!(cam.counters.led_changes, 1);
}

#[test]
fn the_torso_changes_to_its_second_pattern() {
    let mut cam = Camera::new(CameraConfig::new(0, SaeParams::default())).unwrap();
    let mut out = Vec::new();
    cam.handle(SimTime::ZERO, Input::Timer, &mut out);
    assert_eq!(out, vec![Output::Led(led::TORSO)]);
    out.clear();
    let frame = Message::SetLed {
        camera: CAMERA_NODE,
        pattern: led::TORSO_HALF,
    }
    .to_frame();
    cam.handle(SimTime(1), Input::Can(frame), &mut out);
    assert!(out.contains(&Output::Led(led::TORSO_HALF)));
}

#[test]
fn bad_can_frames_are_counted_never_a_panic() {
    let mut cam = camera(true, 1.0, 0.0);
    let mut out = Vec::new();
    let junk = CanFrame::new(0x512, &[1, 2]).unwrap();
    cam.handle(SimTime(0), Input::Can(junk), &mut out);
    let flipped = Message::SetLed {
        camera: CAMERA_NODE,
        pattern: 3,
    }
    .to_frame()
    .with_bit_flipped(20);
    cam.handle(SimTime(1), Input::Can(flipped), &mut out);
    // A module's heartbeat is a good frame the camera has no use for.
    let hb = Message::Heartbeat {
        node: 0x21,
        state: 5,
        vote: None,
    }
    .to_frame();
    cam.handle(SimTime(2), Input::Can(hb), &mut out);
    assert_eq!(cam.counters.decode_errors, 2);
    assert_eq!(cam.led(), led::TORSO);
    let _ = CONTROLLER_NODE;
}

#[test]
fn attitude_is_steady_and_at_once_on_a_change_of_band() {
    let mut cam = camera(true, 1.0, 0.0);
    let mut frames: Vec<CameraFrame> = (0..13).map(|k| frame(k, vec![])).collect();
    // Rolled on its side from frame 7.
    for f in &mut frames[7..] {
        f.roll_cdeg = 9000;
    }
    let out = feed(&mut cam, frames);
    let at: Vec<i16> = messages(&out)
        .into_iter()
        .filter_map(|m| match m {
            Message::Attitude { roll_cdeg, .. } => Some(roll_cdeg),
            _ => None,
        })
        .collect();
    // Frames 1 and 6 (every 5), 8 (the band changed), 13 (5 after it).
    assert_eq!(at, vec![0, 0, 9000, 9000]);
}

#[test]
fn a_bad_calibration_is_refused_with_the_camera_named() {
    let bad = CameraConfig::new(2, SaeParams::default()).with_calibration(0.0, 1.0);
    let e = Camera::new(bad).err().unwrap();
    assert!(e.to_string().contains("camera 2"), "{e}");
    let cfg: CameraConfig = serde_json::from_str(r#"{"cluster": 1}"#).unwrap();
    assert_eq!(cfg.gain, 1.0);
    assert_eq!(cfg.initial_led(), led::LEFT);
}

/// Noise frames: each false blob is alone, nothing else within three tolerances of its
/// column for a whole period before and after (what "a single-frame false blob" means when
/// many of them come and go).
fn isolated(raw: Vec<Vec<(u16, i16)>>, tolerance: f64) -> Vec<CameraFrame> {
    let mut kept: Vec<Vec<Blob>> = Vec::new();
    for (k, blobs) in raw.into_iter().enumerate() {
        let mut here: Vec<Blob> = Vec::new();
        for (pixels, column) in blobs {
            let near = |b: &Blob| ((b.column - column) as f64).abs() <= 3.0 * tolerance;
            let recent = kept[k.saturating_sub(9)..].iter().flatten().any(near);
            if !recent && !here.iter().any(near) {
                here.push(Blob { pixels, column });
            }
        }
        kept.push(here);
    }
    kept.into_iter()
        .enumerate()
        .map(|(k, b)| frame(k as u32, b))
        .collect()
}

proptest! {
    #[test]
    fn random_false_blobs_never_make_a_sighting(
        raw in proptest::collection::vec(
            proptest::collection::vec((0u16..2000, -320i16..=320), 0..4), 1..120),
    ) {
        let mut cam = camera(true, 1.0, 0.0);
        let tol = cam.config().params.track_tolerance_px;
        let out = feed(&mut cam, isolated(raw, tol));
        prop_assert!(sightings(&out).is_empty());
        let acquired = out.iter().any(|o| matches!(o, Output::Event(Event::Acquired { .. })));
        prop_assert!(!acquired);
    }

    #[test]
    fn a_pattern_from_any_phase_decodes_among_false_blobs(
        which in 0usize..led::ALL.len(), phase in 0u32..8, column in -300i16..=300,
        raw in proptest::collection::vec(
            proptest::collection::vec((40u16..2000, -320i16..=320), 0..3), 24),
    ) {
        let pattern = led::ALL[which];
        let mut cam = camera(true, 1.0, 0.0);
        let tol = cam.config().params.track_tolerance_px;
        // The noise keeps clear of the LED's own column.
        let raw: Vec<Vec<(u16, i16)>> = raw.into_iter().map(|f| f.into_iter()
            .filter(|(_, c)| ((*c - column) as f64).abs() > 3.0 * tol).collect()).collect();
        let mut frames = isolated(raw, tol);
        for (k, f) in frames.iter_mut().enumerate() {
            if lit(pattern, phase, k as u64) {
                f.blobs.push(Blob { pixels: 400, column });
            }
        }
        let out = feed(&mut cam, frames);
        let s = sightings(&out);
        prop_assert!(!s.is_empty());
        prop_assert!(s.iter().all(|(p, _, _)| *p == pattern), "{:?}", s);
    }

    #[test]
    fn any_can_frame_is_handled_without_panic(
        id in 0u16..0x800, data in proptest::collection::vec(proptest::num::u8::ANY, 0..=8),
    ) {
        let mut cam = camera(true, 1.0, 0.0);
        let mut out = Vec::new();
        cam.handle(SimTime(0), Input::Can(CanFrame::new(id, &data).unwrap()), &mut out);
    }
}
