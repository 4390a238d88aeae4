//! The one 3D box type of `cu`, in KITTI's camera-rect convention, and its 8 corners.
//!
//! # Convention
//!
//! Camera rect frame: x right, y down, z forward, metres. A [`Box3`] is what a KITTI label
//! line holds: `location` (x, y, z) is the centre of the box's **bottom** face, the
//! dimensions are height `h` (along -y), width `w` and length `l`, and `ry` is the rotation
//! about the camera y axis in radians. With `ry = 0` the object's heading (its length axis)
//! points along camera +x.
//!
//! # Corner order (used everywhere: Rust, Python, sidecars, plots)
//!
//! In the box's own frame (origin at the bottom centre, heading along local +x, local y down,
//! local z completing the right-handed frame, so that it equals camera z when `ry = 0`), the
//! corners are
//!
//! ```text
//!   index:      0      1      2      3      4      5      6      7
//!   local x:  +l/2   +l/2   -l/2   -l/2   +l/2   +l/2   -l/2   -l/2
//!   local y:    0      0      0      0     -h     -h     -h     -h     (0 = bottom face)
//!   local z:  +w/2   -w/2   -w/2   +w/2   +w/2   -w/2   -w/2   +w/2
//!
//!   Seen from above (ry = 0), top corners k+4 directly above bottom corners k:
//!
//!              z (forward)
//!              ^
//!              |    3 (7) ------------------ 0 (4)
//!              |      |                        |   heading ->  (local +x)
//!              |    2 (6) ------------------ 1 (5)
//!              +-------------------------------------> x (right)
//!
//!   Side view (camera y points down, so the top face has the smaller y):
//!
//!        7 ---------- 4        y = y_bottom - h
//!        |            |
//!        3 ---------- 0        y = y_bottom
//! ```
//!
//! The camera-frame corner is `R(ry) * local + location` with
//! `R(ry) = [[cos ry, 0, sin ry], [0, 1, 0], [-sin ry, 0, cos ry]]`, the same as the KITTI
//! devkit and OpenPCDet's `boxes3d_to_corners3d_kitti_camera`.
//!
//! # The paper's parametrisation (eq. 1)
//!
//! The paper writes a corner as `M(psi) * (±l/2, ±h/2, ±w/2) + c` with the *geometric*
//! centre `c = location - (0, h/2, 0)` and
//! `M(psi) = [[sin psi, 0, cos psi], [0, 1, 0], [-cos psi, 0, sin psi]]`. With
//! `psi = pi/2 - ry`, `sin psi = cos ry` and `cos psi = sin ry`, so `M(psi) = R(ry)`: the two
//! give the same corners ([`CenteredBox`], proven in the tests).

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// A point or vector in the camera rect frame, metres.
pub type Vec3 = Vector3<f64>;

/// A yaw-only 3D box in KITTI's camera-rect convention (see the [module docs](self)).
///
/// ```
/// use cu_core::{Box3, Vec3};
///
/// // A KITTI label's fields in file order: h w l x y z ry.
/// let b = Box3::from_kitti(1.5, 1.6, 4.0, 2.0, 1.7, 20.0, 0.0);
/// assert!(b.is_valid());
/// assert!((b.volume() - 9.6).abs() < 1e-12);
/// // The location is the bottom-face centre; the geometric centre is h/2 above it (-y).
/// assert_eq!(b.center(), Vec3::new(2.0, 1.7 - 0.75, 20.0));
/// // With ry = 0 the length runs along camera x: corner 0 is front (+l/2), bottom, +w/2,
/// // and corner 4 is the top corner above it.
/// let c = b.corners();
/// assert!((c[0] - Vec3::new(4.0, 1.7, 20.8)).norm() < 1e-12);
/// assert!((c[4] - Vec3::new(4.0, 0.2, 20.8)).norm() < 1e-12);
/// // A zero length is no box.
/// assert!(!Box3 { l: 0.0, ..b }.is_valid());
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Box3 {
    /// Bottom-face centre, x (right), metres.
    pub x: f64,
    /// Bottom-face centre, y (down), metres.
    pub y: f64,
    /// Bottom-face centre, z (forward), metres.
    pub z: f64,
    /// Height along -y, metres (> 0 for a valid box).
    pub h: f64,
    /// Width, metres (> 0 for a valid box).
    pub w: f64,
    /// Length (along the heading), metres (> 0 for a valid box).
    pub l: f64,
    /// Rotation about the camera y axis, radians, nominally in [-pi, pi].
    pub ry: f64,
}

/// The corners of a box in the fixed order of the [module docs](self).
pub type Corners = [Vec3; 8];

/// Local-frame coefficients of the 8 corners, `(sx, top, sz)`: corner `k` is
/// `R(ry) (sx l/2, -top h, sz w/2) + location` (`top` is 0 for the bottom face, 1 for the
/// top face), in the order of the [module docs](self).
pub const CORNER_SIGNS: [(f64, f64, f64); 8] = [
    (1.0, 0.0, 1.0),
    (1.0, 0.0, -1.0),
    (-1.0, 0.0, -1.0),
    (-1.0, 0.0, 1.0),
    (1.0, 1.0, 1.0),
    (1.0, 1.0, -1.0),
    (-1.0, 1.0, -1.0),
    (-1.0, 1.0, 1.0),
];

/// The 12 edges of a box as pairs of corner indices: the bottom face, the top face, then the
/// 4 vertical edges.
pub const BOX_EDGES: [(usize, usize); 12] = [
    (0, 1),
    (1, 2),
    (2, 3),
    (3, 0),
    (4, 5),
    (5, 6),
    (6, 7),
    (7, 4),
    (0, 4),
    (1, 5),
    (2, 6),
    (3, 7),
];

/// Rotation about the camera y axis by `ry`: `[[c, 0, s], [0, 1, 0], [-s, 0, c]]`.
pub fn rot_y(ry: f64) -> Matrix3<f64> {
    let (s, c) = ry.sin_cos();
    Matrix3::new(c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c)
}

/// Wraps an angle into [-pi, pi): the project's one convention, [`crate::angle`].
pub use crate::angle::wrap_angle;

impl Box3 {
    /// Builds a box from KITTI's label fields in their file order: `h w l x y z ry`.
    pub fn from_kitti(h: f64, w: f64, l: f64, x: f64, y: f64, z: f64, ry: f64) -> Self {
        Self {
            x,
            y,
            z,
            h,
            w,
            l,
            ry,
        }
    }

    /// Bottom-face centre `(x, y, z)`.
    pub fn location(&self) -> Vec3 {
        Vec3::new(self.x, self.y, self.z)
    }

    /// The box grown by `extra` metres on every side: `h, w, l` plus `2 * extra`, the bottom
    /// moved down (`y + extra`), as `cumodels.geometry.enlarge`.
    pub fn enlarged(&self, extra: f64) -> Self {
        Self {
            y: self.y + extra,
            h: self.h + 2.0 * extra,
            w: self.w + 2.0 * extra,
            l: self.l + 2.0 * extra,
            ..*self
        }
    }

    /// Geometric centre: the bottom centre moved up (towards -y) by `h / 2`.
    pub fn center(&self) -> Vec3 {
        Vec3::new(self.x, self.y - self.h / 2.0, self.z)
    }

    /// Volume `h * w * l`, cubic metres.
    pub fn volume(&self) -> f64 {
        self.h * self.w * self.l
    }

    /// True if every field is finite and every dimension is strictly positive.
    pub fn is_valid(&self) -> bool {
        [self.x, self.y, self.z, self.h, self.w, self.l, self.ry]
            .iter()
            .all(|v| v.is_finite())
            && self.h > 0.0
            && self.w > 0.0
            && self.l > 0.0
    }

    /// The 8 corners in camera rect coordinates, in the order of the [module docs](self).
    pub fn corners(&self) -> Corners {
        let r = rot_y(self.ry);
        let loc = self.location();
        CORNER_SIGNS.map(|(sx, top, sz)| {
            let local = Vec3::new(sx * self.l / 2.0, -top * self.h, sz * self.w / 2.0);
            r * local + loc
        })
    }

    /// The bird's-eye-view footprint in the camera x-z plane as `(x, z)` pairs, in the order
    /// of bottom corners 0, 1, 2, 3 (clockwise when x is drawn right and z up).
    pub fn bev_corners(&self) -> [[f64; 2]; 4] {
        let (s, c) = self.ry.sin_cos();
        let (hl, hw) = (self.l / 2.0, self.w / 2.0);
        [(hl, hw), (hl, -hw), (-hl, -hw), (-hl, hw)]
            .map(|(lx, lz)| [c * lx + s * lz + self.x, -s * lx + c * lz + self.z])
    }

    /// The box turned by pi about its vertical axis (same corners, opposite heading).
    ///
    /// ```
    /// use cu_core::Box3;
    ///
    /// let b = Box3::from_kitti(1.5, 1.6, 4.0, 2.0, 1.7, 20.0, 0.5);
    /// let f = b.flipped();
    /// assert!((f.ry - (0.5 - std::f64::consts::PI)).abs() < 1e-12);
    /// // The same 8 corners, relabelled: corner 0 of one is corner 2 of the other.
    /// assert!((f.corners()[0] - b.corners()[2]).norm() < 1e-12);
    /// ```
    pub fn flipped(&self) -> Self {
        Self {
            ry: wrap_angle(self.ry + PI),
            ..*self
        }
    }

    /// Observation angle `alpha = ry - atan2(x, z)` of the box seen from the camera origin,
    /// wrapped into (-pi, pi] (KITTI's definition, uses the bottom centre).
    pub fn alpha(&self) -> f64 {
        wrap_angle(self.ry - self.x.atan2(self.z))
    }

    /// Euclidean distance of the bottom centre from the camera origin in the ground (x-z)
    /// plane, metres: the "detection distance" used by range-binned statistics.
    pub fn ground_range(&self) -> f64 {
        self.x.hypot(self.z)
    }

    /// Converts a point from the camera rect frame into the box's local frame: origin at the
    /// bottom centre, local x along the heading, local y down, local z = local x turned
    /// by -90 degrees about y.
    ///
    /// ```
    /// use cu_core::{Box3, Vec3};
    ///
    /// // Heading along camera -z (ry = pi/2): a point 1 m ahead of the bottom centre.
    /// let b = Box3::from_kitti(1.5, 1.6, 4.0, 0.0, 1.7, 20.0, std::f64::consts::FRAC_PI_2);
    /// let p = b.to_local(&Vec3::new(0.0, 1.7, 19.0));
    /// assert!((p - Vec3::new(1.0, 0.0, 0.0)).norm() < 1e-12);
    /// ```
    pub fn to_local(&self, p: &Vec3) -> Vec3 {
        let d = p - self.location();
        let (s, c) = self.ry.sin_cos();
        // R(ry)^T * d
        Vec3::new(c * d.x - s * d.z, d.y, s * d.x + c * d.z)
    }
}

/// The paper's box parametrisation (eq. 1): geometric centre and yaw `psi = pi/2 - ry`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CenteredBox {
    /// Geometric centre in camera rect coordinates, metres.
    pub center: Vec3,
    /// Length, metres.
    pub l: f64,
    /// Height, metres.
    pub h: f64,
    /// Width, metres.
    pub w: f64,
    /// Yaw of the paper, `psi = pi/2 - ry`, radians.
    pub psi: f64,
}

impl CenteredBox {
    /// The paper's parametrisation of a KITTI box.
    pub fn from_box3(b: &Box3) -> Self {
        Self {
            center: b.center(),
            l: b.l,
            h: b.h,
            w: b.w,
            psi: PI / 2.0 - b.ry,
        }
    }

    /// Back to KITTI's convention (bottom centre, `ry = pi/2 - psi` wrapped into (-pi, pi]).
    pub fn to_box3(&self) -> Box3 {
        Box3 {
            x: self.center.x,
            y: self.center.y + self.h / 2.0,
            z: self.center.z,
            h: self.h,
            w: self.w,
            l: self.l,
            ry: wrap_angle(PI / 2.0 - self.psi),
        }
    }

    /// Corners by the paper's eq. 1, `M(psi) (±l/2, ±h/2, ±w/2) + c`, in the order of the
    /// [module docs](self) (the top corners have local y = -h/2).
    pub fn corners(&self) -> Corners {
        let (s, c) = self.psi.sin_cos();
        let m = Matrix3::new(s, 0.0, c, 0.0, 1.0, 0.0, -c, 0.0, s);
        CORNER_SIGNS.map(|(sx, top, sz)| {
            let local = Vec3::new(sx * self.l / 2.0, (0.5 - top) * self.h, sz * self.w / 2.0);
            m * local + self.center
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use proptest::prelude::*;

    fn sample() -> Box3 {
        Box3::from_kitti(1.5, 1.6, 3.9, 2.0, 1.7, 15.0, 0.3)
    }

    #[test]
    fn corners_of_axis_aligned_box() {
        let b = Box3::from_kitti(2.0, 1.0, 4.0, 0.0, 0.0, 10.0, 0.0);
        let c = b.corners();
        assert_relative_eq!(c[0], Vec3::new(2.0, 0.0, 10.5));
        assert_relative_eq!(c[1], Vec3::new(2.0, 0.0, 9.5));
        assert_relative_eq!(c[2], Vec3::new(-2.0, 0.0, 9.5));
        assert_relative_eq!(c[3], Vec3::new(-2.0, 0.0, 10.5));
        for k in 0..4 {
            assert_relative_eq!(c[k + 4], c[k] - Vec3::new(0.0, 2.0, 0.0));
        }
    }

    #[test]
    fn heading_points_along_plus_x_rotated() {
        // ry = pi/2: heading along camera -z (R maps local +x to (cos, 0, -sin) = (0,0,-1)).
        let b = Box3::from_kitti(1.0, 1.0, 4.0, 0.0, 0.0, 10.0, PI / 2.0);
        let front = (b.corners()[0] + b.corners()[1]) / 2.0;
        assert_relative_eq!(front, Vec3::new(0.0, 0.0, 8.0), epsilon = 1e-12);
    }

    #[test]
    fn bev_corners_match_3d_corners() {
        let b = sample();
        let c = b.corners();
        for (k, p) in b.bev_corners().iter().enumerate() {
            assert_relative_eq!(p[0], c[k].x, epsilon = 1e-12);
            assert_relative_eq!(p[1], c[k].z, epsilon = 1e-12);
        }
    }

    #[test]
    fn flipped_box_has_the_same_corner_set() {
        let b = sample();
        let (a, f) = (b.corners(), b.flipped().corners());
        // Turning by pi maps corner k to corner (k + 2) % 4 on each face.
        for (k, ak) in a.iter().enumerate() {
            let j = (k / 4) * 4 + (k % 4 + 2) % 4;
            assert_relative_eq!(*ak, f[j], epsilon = 1e-12);
        }
    }

    #[test]
    fn turning_by_pi_twice_is_the_same_box() {
        let b = sample();
        let back = b.flipped().flipped();
        assert_relative_eq!(back.ry, b.ry, epsilon = 1e-12);
        assert!((-PI..PI).contains(&b.flipped().ry));
    }

    #[test]
    fn to_local_inverts_corners() {
        let b = sample();
        let c = b.corners();
        let l0 = b.to_local(&c[0]);
        assert_relative_eq!(l0, Vec3::new(b.l / 2.0, 0.0, b.w / 2.0), epsilon = 1e-12);
        let l6 = b.to_local(&c[6]);
        assert_relative_eq!(l6, Vec3::new(-b.l / 2.0, -b.h, -b.w / 2.0), epsilon = 1e-12);
    }

    proptest! {
        /// The paper's eq. 1 with psi = pi/2 - ry and the geometric centre gives exactly the
        /// corners of the KITTI convention, and the conversion round-trips.
        #[test]
        fn paper_parametrisation_is_equivalent(
            x in -40.0..40.0f64, y in -3.0..3.0f64, z in 0.0..80.0f64,
            h in 0.3..4.0f64, w in 0.3..3.0f64, l in 0.3..12.0f64, ry in -PI..PI,
        ) {
            let b = Box3::from_kitti(h, w, l, x, y, z, ry);
            let p = CenteredBox::from_box3(&b);
            let (kc, pc) = (b.corners(), p.corners());
            for k in 0..8 {
                prop_assert!((kc[k] - pc[k]).norm() < 1e-9);
            }
            let back = p.to_box3();
            prop_assert!((back.x - b.x).abs() < 1e-12 && (back.y - b.y).abs() < 1e-12);
            prop_assert!(wrap_angle(back.ry - b.ry).abs() < 1e-12);
        }
    }
}
