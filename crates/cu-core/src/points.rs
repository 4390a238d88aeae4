//! Which points lie in a box (camera rect frame).

use crate::box3::{Box3, Vec3};

/// Tests many points against one box, optionally enlarged, with the box's transform
/// computed once: the one points-in-box rule of the project.
///
/// The box is first enlarged by the margin `m` ([`Box3::enlarged`]: `h, w, l` grow by `2m`,
/// the bottom moves down by `m`; 0 for the tight box, PointRCNN's ROI pooling uses an
/// extra width of 1 m). A point is inside when, in the enlarged box's local frame (origin at
/// the bottom centre, see [`Box3::to_local`]), `|x| <= l/2`, `|z| <= w/2` and
/// `-h <= y <= 0`, boundaries included. The arithmetic is `f64` and operation for operation
/// `cumodels.geometry.points_in_box(points, enlarge(box, m))`, so that ROI pooling in
/// cu-infer picks the points PyTorch picks (`f32` coordinates are widened exactly).
#[derive(Debug, Clone, Copy)]
pub struct BoxTest {
    loc: Vec3,
    sin: f64,
    cos: f64,
    half_l: f64,
    half_w: f64,
    h: f64,
}

impl BoxTest {
    /// The test for `b` enlarged by `margin` metres on every side.
    pub fn new(b: &Box3, margin: f64) -> Self {
        let b = b.enlarged(margin);
        let (sin, cos) = b.ry.sin_cos();
        Self {
            loc: b.location(),
            sin,
            cos,
            half_l: b.l / 2.0,
            half_w: b.w / 2.0,
            h: b.h,
        }
    }

    /// True if `p` (camera rect, metres) is in the (enlarged) box.
    #[inline]
    pub fn contains(&self, p: &Vec3) -> bool {
        self.contains_xyz(p.x, p.y, p.z)
    }

    /// [`BoxTest::contains`] of the point `(x, y, z)`.
    #[inline]
    pub fn contains_xyz(&self, x: f64, y: f64, z: f64) -> bool {
        let (dx, dy, dz) = (x - self.loc.x, y - self.loc.y, z - self.loc.z);
        if dy > 0.0 || dy < -self.h {
            return false;
        }
        let lx = self.cos * dx - self.sin * dz;
        let lz = self.sin * dx + self.cos * dz;
        lx.abs() <= self.half_l && lz.abs() <= self.half_w
    }
}

/// Appends to `out` the indices of the points inside `b` enlarged by `margin` metres, in
/// index order. `out` is caller-owned so that a hot loop reuses one buffer.
pub fn points_in_box(b: &Box3, margin: f64, points: &[Vec3], out: &mut Vec<usize>) {
    let t = BoxTest::new(b, margin);
    out.extend(
        points
            .iter()
            .enumerate()
            .filter(|(_, p)| t.contains(p))
            .map(|(i, _)| i),
    );
}

/// Number of points inside `b` enlarged by `margin` metres.
///
/// ```
/// use cu_core::points::count_points_in_box;
/// use cu_core::{Box3, Vec3};
///
/// let b = Box3::from_kitti(1.5, 1.6, 4.0, 0.0, 1.7, 20.0, 0.0);
/// let points = [
///     Vec3::new(0.0, 1.0, 20.0), // inside
///     Vec3::new(1.9, 1.7, 20.7), // inside, near corner 0 of the bottom face
///     Vec3::new(0.0, 0.1, 20.0), // 0.1 m above the roof
///     Vec3::new(2.5, 1.0, 20.0), // 0.5 m ahead of the front face
/// ];
/// assert_eq!(count_points_in_box(&b, 0.0, &points), 2);
/// // Enlarged by 0.5 m on every side, the box holds all four.
/// assert_eq!(count_points_in_box(&b, 0.5, &points), 4);
/// ```
pub fn count_points_in_box(b: &Box3, margin: f64, points: &[Vec3]) -> usize {
    let t = BoxTest::new(b, margin);
    points.iter().filter(|p| t.contains(p)).count()
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    #[test]
    fn corners_and_centre_are_inside_and_outside_points_are_not() {
        let b = Box3::from_kitti(1.5, 1.6, 3.9, 2.0, 1.7, 15.0, 0.7);
        let mut pts: Vec<Vec3> = b
            .corners()
            .iter()
            .map(|c| b.center() + (c - b.center()) * 0.999)
            .collect();
        pts.push(b.center());
        let n_in = pts.len();
        pts.extend(
            b.corners()
                .iter()
                .map(|c| b.center() + (c - b.center()) * 1.01),
        );
        let mut idx = Vec::new();
        points_in_box(&b, 0.0, &pts, &mut idx);
        assert_eq!(idx, (0..n_in).collect::<Vec<_>>());
        assert_eq!(count_points_in_box(&b, 0.2, &pts), pts.len());
    }

    #[test]
    fn agrees_with_local_frame_transform() {
        let b = Box3::from_kitti(2.0, 1.0, 4.0, -3.0, 1.0, 20.0, -2.5);
        let t = BoxTest::new(&b, 0.0);
        for i in 0..2000 {
            let a = i as f64 * 0.37;
            let p = b.center()
                + Vec3::new(
                    2.5 * a.sin(),
                    1.2 * (1.3 * a).cos(),
                    2.5 * (0.7 * a + PI).cos(),
                );
            let l = b.to_local(&p);
            let expect = l.x.abs() <= 2.0 && l.z.abs() <= 0.5 && l.y <= 0.0 && l.y >= -2.0;
            assert_eq!(t.contains(&p), expect, "{p:?}");
        }
    }
}
