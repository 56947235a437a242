//! The magnet rule: when two free faces dock and where the bodies end up.
//!
//! Two faces dock when their centres are within the snap distance and their outward normals
//! are anti-parallel within the snap angle (both doubled by notch-and-groove faces,
//! [`SaeParams::snap_window`]). The magnets then pull the moving body home: it is moved by the
//! one rigid transform that puts its face exactly on the other, normals exactly opposite, so a
//! dock is always geometrically exact afterwards (and the next step's check sees distance 0).

use nalgebra::Isometry2;

use bus::sae::SaeParams;

use super::body::{FaceSlot, norm180};

/// Distance between two faces' centres and how far (degrees, 0..=180) their normals are from
/// exactly opposite.
pub fn gap(a: &Isometry2<f64>, b: &Isometry2<f64>) -> (f64, f64) {
    let d = (a.translation.vector - b.translation.vector).norm();
    let off = norm180(a.rotation.angle().to_degrees() - b.rotation.angle().to_degrees() - 180.0);
    (d, off.abs())
}

/// Whether two face poses are inside the snap window in force.
pub fn within(a: &Isometry2<f64>, b: &Isometry2<f64>, p: &SaeParams) -> bool {
    let (dist, angle) = p.snap_window();
    let (d, off) = gap(a, b);
    d < dist && off < angle
}

/// The rigid motion that brings face `moving` onto face `target`: afterwards
/// `T * moving` has `target`'s centre and the opposite normal.
pub fn snap(moving: &Isometry2<f64>, target: &Isometry2<f64>) -> Isometry2<f64> {
    let flipped = target * Isometry2::rotation(std::f64::consts::PI);
    flipped * moving.inverse()
}

/// Where a body must be for its face `mover` to sit docked on face `anchor` of a body at
/// `anchor_pose` (the assembled robot's legs, and tests that start docked).
pub fn docked_pose(
    anchor_pose: &Isometry2<f64>,
    anchor: FaceSlot,
    mover: FaceSlot,
    p: &SaeParams,
) -> Isometry2<f64> {
    let target = anchor_pose * anchor.local(p);
    snap(&mover.local(p), &target)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector2;

    #[test]
    fn a_snapped_face_coincides_with_opposite_normal() {
        let p = SaeParams::default();
        let torso = Isometry2::new(Vector2::new(0.3, -0.2), 0.4);
        let slot_a = FaceSlot::ALL[0];
        let slot_b = FaceSlot::ALL[1];
        let leg = docked_pose(&torso, slot_a, slot_b, &p);
        let (d, off) = gap(&(torso * slot_a.local(&p)), &(leg * slot_b.local(&p)));
        assert!(d < 1e-12 && off < 1e-9, "{d} {off}");
    }
}
