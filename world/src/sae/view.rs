//! What one smart camera sees in one frame: the LED blobs of the other clusters and the
//! accelerometer's reading.
//!
//! The seed's cameras measure distance by the size of a blinking blob (fig 5.6) and bearing by
//! its column; everything that made that hard in the lab is here on purpose, because the
//! controllers must cope with it: each camera's own gain and bias (why every camera needed
//! its own calibration), per-frame pixel noise, a fisheye field of view of about 120 degrees,
//! bodies hiding one another, ambient-IR false blobs, and a camera on its side seeing nothing
//! along the floor. The truth is the floor's; this file only projects it.

use nalgebra::{Point2, Vector2};

use bus::rng::Rng;
use bus::sae::{Blob, CameraFrame, SaeParams, calibration};

use super::body::{Body, gauss, norm180};

/// True pixels of a blob at `d_m` metres: the fitted curve on its falling branch; beyond the
/// branch's end the curve rises again, which no camera does, so the blob keeps shrinking with
/// the inverse square of distance (an LED's apparent area).
pub fn true_pixels(d_m: f64) -> f64 {
    let x = (d_m / calibration::METRES_PER_UNIT).max(1e-3);
    if x <= calibration::BRANCH_END_FT {
        calibration::pixels_at(x)
    } else {
        calibration::branch_end_pixels() * (calibration::BRANCH_END_FT / x).powi(2)
    }
}

/// Whether the LED pattern is lit in frame `k` (bit `k % 8`, low bit first).
pub fn lit(pattern: u8, k: u64) -> bool {
    pattern & (1 << (k % bus::sae::led::BITS as u64)) != 0
}

/// Bearing of `target` from `cam`, degrees, relative to the camera's heading (left positive).
pub fn bearing_deg(cam: &Body, target: Point2<f64>) -> f64 {
    let local = cam.pose.inverse_transform_point(&target);
    norm180(local.y.atan2(local.x).to_degrees())
}

/// Whether a third body at `o` hides `target` from `eye`: nearer along the line of sight and
/// within `halfwidth` of it (its body covers the LED).
fn occludes(eye: Point2<f64>, target: Point2<f64>, o: Point2<f64>, halfwidth: f64) -> bool {
    let los: Vector2<f64> = target - eye;
    let d = los.norm();
    if d <= 0.0 {
        return false;
    }
    let dir = los / d;
    let rel = o - eye;
    let along = rel.dot(&dir);
    if along <= 0.0 || along >= d {
        return false;
    }
    let across = (rel - dir * along).norm();
    across < halfwidth
}

/// Renders camera `cam`'s frame `k`. `same_group[j]` says cluster `j` is docked (directly or
/// through others) to the camera's cluster: joined clusters do not see each other's LED.
pub fn render(
    bodies: &[Body],
    cam: usize,
    same_group: &[bool],
    k: u64,
    p: &SaeParams,
    rng: &mut Rng,
) -> CameraFrame {
    let me = &bodies[cam];
    let mut blobs = Vec::new();
    // A camera on its side or back looks at the sky or the floor, not along it.
    let looking = !me.blind && !me.on_side();
    if looking {
        let eye = me.centre();
        for (j, other) in bodies.iter().enumerate() {
            if j == cam || same_group[j] || other.led_dead || !lit(other.led, k) {
                continue;
            }
            let target = other.centre();
            let bearing = bearing_deg(me, target);
            if bearing.abs() >= p.camera_fov_deg / 2.0 {
                continue;
            }
            let hidden = bodies.iter().enumerate().any(|(o, b)| {
                o != cam && o != j && occludes(eye, target, b.centre(), p.occlusion_halfwidth_m)
            });
            if hidden {
                continue;
            }
            let d = (target - eye).norm();
            let seen = (true_pixels(d) * me.gain + me.bias_px) * (1.0 + p.pixel_noise * gauss(rng));
            if seen < p.blob_min_pixels {
                continue;
            }
            blobs.push(Blob {
                pixels: seen.round().min(u16::MAX as f64) as u16,
                column: column(p, bearing),
            });
        }
        // Ambient IR (sunlight, a lamp): one blob anywhere, of any size the threshold keeps.
        if rng.chance(p.false_blob_rate) {
            let half = p.camera_width_px as f64 / 2.0;
            let col = (rng.unit() * 2.0 - 1.0) * half;
            let lo = p.blob_min_pixels;
            let hi = (2.0 * calibration::branch_end_pixels()).max(lo + 1.0);
            blobs.push(Blob {
                pixels: (lo + rng.unit() * (hi - lo)).round() as u16,
                column: col.round() as i16,
            });
        }
    }
    let pitch = me.pitch_deg + p.accel_noise_deg * gauss(rng);
    let roll = norm180(me.roll_deg + p.accel_noise_deg * gauss(rng));
    CameraFrame {
        seq: k as u32,
        blobs,
        pitch_cdeg: cdeg(pitch),
        roll_cdeg: cdeg(roll),
    }
}

/// The image column of a bearing, clamped to the image.
fn column(p: &SaeParams, bearing: f64) -> i16 {
    let half = p.camera_width_px as f64 / 2.0;
    p.column_of_bearing(bearing).clamp(-half, half).round() as i16
}

fn cdeg(deg: f64) -> i16 {
    (deg * 100.0)
        .round()
        .clamp(i16::MIN as f64, i16::MAX as f64) as i16
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pixels_fall_with_distance_on_and_past_the_branch() {
        let mut last = f64::INFINITY;
        for d in [0.3, 0.6, 1.0, 1.5, 2.0, 2.3, 2.5, 3.0, 4.0] {
            let px = true_pixels(d);
            assert!(px < last, "{d} m: {px} >= {last}");
            last = px;
        }
        let end = calibration::BRANCH_END_FT * calibration::METRES_PER_UNIT;
        assert!((true_pixels(end) - true_pixels(end + 1e-9)).abs() < 1e-3);
    }

    #[test]
    fn occlusion_needs_a_body_between_and_near_the_line() {
        let eye = Point2::new(0.0, 0.0);
        let t = Point2::new(1.0, 0.0);
        assert!(occludes(eye, t, Point2::new(0.5, 0.05), 0.1));
        assert!(!occludes(eye, t, Point2::new(0.5, 0.2), 0.1));
        assert!(!occludes(eye, t, Point2::new(1.5, 0.0), 0.1));
        assert!(!occludes(eye, t, Point2::new(-0.5, 0.0), 0.1));
    }
}
