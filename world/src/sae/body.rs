//! The rigid-body geometry of one SAE cluster: its pose on the floor, its attitude, and where
//! its four magnet faces are.
//!
//! A cluster is modelled as one rigid body (the four modules of the chain are screwed together
//! and the camera box sits at its centre), so a single `Isometry2` carries everything the floor
//! needs: the camera looks along the body's x axis, module 4's two faces are the front corners
//! and module 1's the back corners. Keeping the faces as local poses (position + outward normal)
//! makes docking a pure isometry computation: "snap face b onto face a" is one composition.

use nalgebra::{Isometry2, Point2, UnitComplex, Vector2};

use bus::ModuleAddr;
use bus::rng::Rng;
use bus::sae::SaeParams;

/// Which of a cluster's four magnet faces: the end (front = module 4, back = module 1) and the
/// port of that module (3 on the left, 5 on the right).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct FaceSlot {
    pub front: bool,
    pub port: u8,
}

impl FaceSlot {
    /// The four faces in a fixed order (so every scan of faces is deterministic).
    pub const ALL: [FaceSlot; 4] = [
        FaceSlot {
            front: true,
            port: 3,
        },
        FaceSlot {
            front: true,
            port: 5,
        },
        FaceSlot {
            front: false,
            port: 3,
        },
        FaceSlot {
            front: false,
            port: 5,
        },
    ];

    /// The face's pose in the body frame: translation = the face's centre, rotation = its
    /// outward normal. Port 3 is the left side (+y); the back faces mirror the front ones so
    /// that port 3 of module 1 looks back-left (`180 - face_normal_deg`).
    pub fn local(self, p: &SaeParams) -> Isometry2<f64> {
        let half = p.cluster_length_m / 2.0;
        let side = if self.port == 3 { 1.0 } else { -1.0 };
        let n = p.face_normal_deg.to_radians();
        let (x, angle) = if self.front {
            (half, side * n)
        } else {
            (-half, std::f64::consts::PI - side * n)
        };
        Isometry2::new(Vector2::new(x, side * p.face_offset_m), angle)
    }
}

/// One cluster's physical state.
#[derive(Clone, Debug)]
pub struct Body {
    pub index: u8,
    pub role: bus::sae::Role,
    pub modules: [ModuleAddr; 4],
    /// Floor pose: translation = the camera box (the body's centre), rotation = heading.
    pub pose: Isometry2<f64>,
    /// Attitude, degrees (roll 0 = camera up; pitch 90 = standing).
    pub roll_deg: f64,
    pub pitch_deg: f64,
    /// The LED pattern the camera box drives (0 = dark) and whether the LED works.
    pub led: u8,
    pub led_dead: bool,
    /// The camera's lens is covered.
    pub blind: bool,
    /// This camera's own gain (relative) and bias (pixels), drawn once at setup.
    pub gain: f64,
    pub bias_px: f64,
    /// Last-row shares of a self-right cycle received so far (a cycle completes at four).
    pub self_right_shares: u32,
}

impl Body {
    pub fn heading_deg(&self) -> f64 {
        norm180(self.pose.rotation.angle().to_degrees())
    }

    pub fn centre(&self) -> Point2<f64> {
        Point2::from(self.pose.translation.vector)
    }

    /// The node of a face's module (module 4 in front, module 1 at the back).
    pub fn face_node(&self, slot: FaceSlot) -> ModuleAddr {
        if slot.front {
            self.modules[3]
        } else {
            self.modules[0]
        }
    }

    /// Which face `(node, port)` is, if it is one of this cluster's four.
    pub fn slot_of(&self, node: ModuleAddr, port: u8) -> Option<FaceSlot> {
        FaceSlot::ALL
            .into_iter()
            .find(|s| self.face_node(*s) == node && s.port == port)
    }

    /// A face's pose on the floor.
    pub fn face_world(&self, slot: FaceSlot, p: &SaeParams) -> Isometry2<f64> {
        self.pose * slot.local(p)
    }

    /// Lying on a side or the back: the camera does not look along the floor and the legs
    /// of the chain cannot push (only the self-right gait works).
    pub fn on_side(&self) -> bool {
        bus::sae::attitude::needs_self_right(self.roll_deg)
    }
}

/// An angle in degrees folded into (-180, 180].
pub fn norm180(a: f64) -> f64 {
    let r = a.rem_euclid(360.0);
    if r > 180.0 { r - 360.0 } else { r }
}

/// The rotation by `deg` degrees.
pub fn rot_deg(deg: f64) -> UnitComplex<f64> {
    UnitComplex::new(deg.to_radians())
}

/// A standard normal draw (Box-Muller on the project's one generator: no other randomness).
pub fn gauss(rng: &mut Rng) -> f64 {
    // 1 - unit() is in (0, 1], so the logarithm is finite.
    let u1 = 1.0 - rng.unit();
    let u2 = rng.unit();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// A resting roll after a throw: camera up most often, on a side often, on the back rarely
/// (a four-module chain with a box on top lands on its long sides far more than on its top).
pub fn thrown_roll(rng: &mut Rng) -> f64 {
    let u = rng.unit();
    if u < 0.45 {
        0.0
    } else if u < 0.70 {
        90.0
    } else if u < 0.95 {
        -90.0
    } else {
        180.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn faces_sit_at_the_corners_with_their_normals() {
        let p = SaeParams::default();
        let f3 = FaceSlot::ALL[0].local(&p);
        assert!((f3.translation.x - p.cluster_length_m / 2.0).abs() < 1e-12);
        assert!((f3.translation.y - p.face_offset_m).abs() < 1e-12);
        assert!((f3.rotation.angle().to_degrees() - p.face_normal_deg).abs() < 1e-9);
        let b5 = FaceSlot::ALL[3].local(&p);
        assert!((b5.translation.x + p.cluster_length_m / 2.0).abs() < 1e-12);
        assert!((b5.translation.y + p.face_offset_m).abs() < 1e-12);
        assert!(
            (norm180(b5.rotation.angle().to_degrees()) - (p.face_normal_deg - 180.0)).abs() < 1e-9
        );
    }

    #[test]
    fn normal_draws_have_unit_spread() {
        let mut r = Rng::new(3);
        let xs: Vec<f64> = (0..20_000).map(|_| gauss(&mut r)).collect();
        let mean = xs.iter().sum::<f64>() / xs.len() as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / xs.len() as f64;
        assert!(
            mean.abs() < 0.03 && (var - 1.0).abs() < 0.05,
            "{mean} {var}"
        );
    }
}
