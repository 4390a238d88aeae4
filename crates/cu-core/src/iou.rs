//! Overlaps of boxes, in f64: image rectangles, bird's-eye view and 3D, for yaw-only boxes.
//!
//! These follow the official KITTI devkit (`evaluate_object.cpp`):
//!
//! - 2D: plain rectangle IoU with no "+1 pixel".
//! - BEV: the footprints are the rotated rectangles `(x, z, l, w, ry)` in the camera x-z
//!   plane; IoU is the area of their intersection polygon over the union of their areas.
//! - 3D: the BEV intersection area times the vertical overlap of `[y - h, y]` (y is the
//!   bottom face and camera y points down), over the union of the volumes.
//!
//! The ground-plane intersection has two implementations that are tested against each other:
//! [`bev_intersection_parry`], built on parry3d's convex polygon intersection (the reference),
//! and [`bev_intersection`], a Sutherland-Hodgman clipper specialised to two rectangles
//! (the hot path of evaluation and NMS; see `benches/iou.rs` for the speed of each).

use crate::box3::Box3;
use crate::calib::Rect;
use parry3d_f64::math::Vector2;
use parry3d_f64::transformation::convex_polygons_intersection_points;

/// What an overlap is divided by.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Normalise {
    /// Intersection over union (the usual IoU).
    Union,
    /// Intersection over the area (or volume) of the first argument: KITTI's DontCare test
    /// divides by the detection's area.
    First,
}

/// Intersection area of two image rectangles, px^2.
pub fn intersection_2d(a: &Rect, b: &Rect) -> f64 {
    let w = a.x2.min(b.x2) - a.x1.max(b.x1);
    let h = a.y2.min(b.y2) - a.y1.max(b.y1);
    if w <= 0.0 || h <= 0.0 { 0.0 } else { w * h }
}

/// Overlap of two image rectangles, normalised as asked; 0 when the denominator is not
/// positive.
pub fn overlap_2d(a: &Rect, b: &Rect, norm: Normalise) -> f64 {
    let inter = intersection_2d(a, b);
    let den = match norm {
        Normalise::Union => a.area() + b.area() - inter,
        Normalise::First => a.area(),
    };
    if den > 0.0 { inter / den } else { 0.0 }
}

/// IoU of two image rectangles, in [0, 1].
///
/// ```
/// use cu_core::calib::Rect;
/// use cu_core::iou::iou_2d;
///
/// let a = Rect { x1: 0.0, y1: 0.0, x2: 10.0, y2: 10.0 };
/// let b = Rect { x1: 5.0, y1: 0.0, x2: 15.0, y2: 10.0 };
/// // Intersection 50 px^2, union 150 px^2.
/// assert!((iou_2d(&a, &b) - 1.0 / 3.0).abs() < 1e-12);
/// ```
pub fn iou_2d(a: &Rect, b: &Rect) -> f64 {
    overlap_2d(a, b, Normalise::Union)
}

/// Area of a simple polygon by the shoelace formula (positive for counter-clockwise).
fn signed_area(poly: &[[f64; 2]]) -> f64 {
    let n = poly.len();
    let mut s = 0.0;
    for i in 0..n {
        let (p, q) = (poly[i], poly[(i + 1) % n]);
        s += p[0] * q[1] - q[0] * p[1];
    }
    s / 2.0
}

/// Counter-clockwise footprint (x, z) of a box.
fn ccw_footprint(b: &Box3) -> [[f64; 2]; 4] {
    let c = b.bev_corners();
    // `bev_corners` is clockwise in (x, z); reverse it.
    [c[3], c[2], c[1], c[0]]
}

/// Ground-plane (x-z) intersection area of two boxes' footprints, m^2, by clipping one
/// rectangle against the other's four edges (Sutherland-Hodgman).
///
/// Exact up to f64 rounding for any pair of rectangles, including shared edges and equal
/// centres; degenerate (zero-area) footprints give 0.
pub fn bev_intersection(a: &Box3, b: &Box3) -> f64 {
    let subject = ccw_footprint(a);
    let clip = ccw_footprint(b);
    // A convex quadrilateral clipped by 4 half-planes has at most 8 vertices.
    let mut buf_a = [[0.0f64; 2]; 12];
    let mut buf_b = [[0.0f64; 2]; 12];
    buf_a[..4].copy_from_slice(&subject);
    let mut n = 4usize;
    for e in 0..4 {
        let (p, q) = (clip[e], clip[(e + 1) % 4]);
        let (ex, ey) = (q[0] - p[0], q[1] - p[1]);
        // > 0 inside (left of the directed edge p -> q).
        let side = |v: [f64; 2]| ex * (v[1] - p[1]) - ey * (v[0] - p[0]);
        let mut m = 0usize;
        for i in 0..n {
            let cur = buf_a[i];
            let prev = buf_a[(i + n - 1) % n];
            let (sc, sp) = (side(cur), side(prev));
            if sc >= 0.0 {
                if sp < 0.0 {
                    let t = sp / (sp - sc);
                    buf_b[m] = [
                        prev[0] + t * (cur[0] - prev[0]),
                        prev[1] + t * (cur[1] - prev[1]),
                    ];
                    m += 1;
                }
                buf_b[m] = cur;
                m += 1;
            } else if sp >= 0.0 {
                let t = sp / (sp - sc);
                buf_b[m] = [
                    prev[0] + t * (cur[0] - prev[0]),
                    prev[1] + t * (cur[1] - prev[1]),
                ];
                m += 1;
            }
            if m >= buf_b.len() - 1 {
                break;
            }
        }
        if m < 3 {
            return 0.0;
        }
        std::mem::swap(&mut buf_a, &mut buf_b);
        n = m;
    }
    signed_area(&buf_a[..n]).abs()
}

/// Ground-plane intersection area computed with parry3d's convex polygon intersection: the
/// reference [`bev_intersection`] is tested against.
pub fn bev_intersection_parry(a: &Box3, b: &Box3) -> f64 {
    let pa = ccw_footprint(a).map(|p| Vector2::new(p[0], p[1]));
    let pb = ccw_footprint(b).map(|p| Vector2::new(p[0], p[1]));
    let mut out = Vec::with_capacity(8);
    convex_polygons_intersection_points(&pa, &pb, &mut out);
    // parry3d-f64 0.31 returns the intersection of two identical polygons traversed twice;
    // the intersection of convex polygons has distinct vertices, so keep each point once
    // (in the order of its first appearance, which is the polygon's order).
    let mut pts: Vec<[f64; 2]> = Vec::with_capacity(out.len());
    for v in &out {
        if !pts
            .iter()
            .any(|p| (p[0] - v.x).abs() <= 1e-12 && (p[1] - v.y).abs() <= 1e-12)
        {
            pts.push([v.x, v.y]);
        }
    }
    if pts.len() < 3 {
        return 0.0;
    }
    signed_area(&pts).abs()
}

/// Vertical overlap of two boxes' extents `[y - h, y]`, m.
pub fn vertical_overlap(a: &Box3, b: &Box3) -> f64 {
    (a.y.min(b.y) - (a.y - a.h).max(b.y - b.h)).max(0.0)
}

/// Bird's-eye-view overlap of two boxes, normalised as asked; 0 when the denominator is not
/// positive.
pub fn overlap_bev(a: &Box3, b: &Box3, norm: Normalise) -> f64 {
    let inter = bev_intersection(a, b);
    let (aa, ab) = (a.l * a.w, b.l * b.w);
    let den = match norm {
        Normalise::Union => aa + ab - inter,
        Normalise::First => aa,
    };
    if den > 0.0 { inter / den } else { 0.0 }
}

/// 3D overlap of two boxes, normalised as asked; 0 when the denominator is not positive.
pub fn overlap_3d(a: &Box3, b: &Box3, norm: Normalise) -> f64 {
    let vo = vertical_overlap(a, b);
    if vo <= 0.0 {
        return 0.0;
    }
    let inter = bev_intersection(a, b) * vo;
    let den = match norm {
        Normalise::Union => a.volume() + b.volume() - inter,
        Normalise::First => a.volume(),
    };
    if den > 0.0 { inter / den } else { 0.0 }
}

/// Bird's-eye-view IoU, in [0, 1].
///
/// ```
/// use cu_core::Box3;
/// use cu_core::iou::iou_bev;
///
/// let a = Box3::from_kitti(1.5, 1.6, 4.0, 0.0, 1.7, 20.0, 0.0);
/// // Turned by 90 degrees about its centre: the footprints overlap in a 1.6 m square.
/// let b = Box3 { ry: std::f64::consts::FRAC_PI_2, ..a };
/// let inter = 1.6 * 1.6;
/// assert!((iou_bev(&a, &b) - inter / (2.0 * 6.4 - inter)).abs() < 1e-9);
/// ```
pub fn iou_bev(a: &Box3, b: &Box3) -> f64 {
    overlap_bev(a, b, Normalise::Union)
}

/// 3D IoU, in [0, 1].
///
/// ```
/// use cu_core::Box3;
/// use cu_core::iou::iou_3d;
///
/// let a = Box3::from_kitti(1.5, 1.6, 4.0, 2.0, 1.7, 20.0, 0.0);
/// assert!((iou_3d(&a, &a) - 1.0).abs() < 1e-12);
/// // Moved by half its length along its heading: a third of the union is shared.
/// let b = Box3 { x: a.x + 2.0, ..a };
/// assert!((iou_3d(&a, &b) - 1.0 / 3.0).abs() < 1e-12);
/// // Stacked on top of it: no common volume.
/// let c = Box3 { y: a.y - a.h, ..a };
/// assert_eq!(iou_3d(&a, &c), 0.0);
/// ```
pub fn iou_3d(a: &Box3, b: &Box3) -> f64 {
    overlap_3d(a, b, Normalise::Union)
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use proptest::prelude::*;
    use rand::{Rng, SeedableRng};
    use std::f64::consts::{FRAC_PI_4, PI};

    fn bx(x: f64, z: f64, l: f64, w: f64, ry: f64) -> Box3 {
        Box3::from_kitti(1.0, w, l, x, 0.0, z, ry)
    }

    #[test]
    fn unit_squares_at_45_degrees() {
        // Square of side 1 and the same square turned by 45 degrees about its centre: the
        // intersection is a regular octagon of area 2 (sqrt 2 - 1) = 0.828427...
        let a = bx(0.0, 0.0, 1.0, 1.0, 0.0);
        let b = bx(0.0, 0.0, 1.0, 1.0, FRAC_PI_4);
        let oct = 2.0 * (2f64.sqrt() - 1.0);
        assert_relative_eq!(bev_intersection(&a, &b), oct, epsilon = 1e-12);
        assert_relative_eq!(bev_intersection_parry(&a, &b), oct, epsilon = 1e-12);
        assert_relative_eq!(iou_bev(&a, &b), oct / (2.0 - oct), epsilon = 1e-12);
        // Same height and base, so 3D IoU equals BEV IoU.
        assert_relative_eq!(iou_3d(&a, &b), oct / (2.0 - oct), epsilon = 1e-12);
    }

    #[test]
    fn hand_computed_cases() {
        // Shifted by half a length: intersection 2 x 2, union 12.
        let a = bx(0.0, 0.0, 4.0, 2.0, 0.0);
        let b = bx(2.0, 0.0, 4.0, 2.0, 0.0);
        assert_relative_eq!(iou_bev(&a, &b), 4.0 / 12.0, epsilon = 1e-12);
        // Crossing at 90 degrees: a 2 x 2 square in common, union 16 - 4 = 12.
        let c = bx(0.0, 0.0, 4.0, 2.0, PI / 2.0);
        assert_relative_eq!(iou_bev(&a, &c), 4.0 / 12.0, epsilon = 1e-12);
        // Vertical: same footprint, heights [-1, 0] and [-1.5, -0.5] overlap by 0.5.
        let d = Box3 { y: -0.5, ..a };
        assert_relative_eq!(iou_3d(&a, &d), 0.5 * 8.0 / (16.0 - 4.0), epsilon = 1e-12);
        // Shared edge only.
        let e = bx(4.0, 0.0, 4.0, 2.0, 0.0);
        assert_eq!(iou_bev(&a, &e), 0.0);
        // Inside: area ratio.
        let f = bx(0.0, 0.0, 2.0, 1.0, 0.3);
        assert_relative_eq!(iou_bev(&a, &f), 2.0 / 8.0, epsilon = 1e-12);
        assert_relative_eq!(overlap_bev(&f, &a, Normalise::First), 1.0, epsilon = 1e-12);
    }

    #[test]
    fn rect_iou() {
        let a = Rect {
            x1: 0.0,
            y1: 0.0,
            x2: 10.0,
            y2: 10.0,
        };
        let b = Rect {
            x1: 5.0,
            y1: 0.0,
            x2: 15.0,
            y2: 10.0,
        };
        assert_relative_eq!(iou_2d(&a, &b), 50.0 / 150.0);
        assert_relative_eq!(overlap_2d(&a, &b, Normalise::First), 0.5);
        let zero = Rect { x2: 0.0, ..a };
        assert_eq!(iou_2d(&zero, &zero), 0.0);
    }

    #[test]
    fn degenerate_boxes_give_zero() {
        let a = bx(0.0, 0.0, 0.0, 2.0, 0.0);
        assert_eq!(iou_bev(&a, &a), 0.0);
        assert_eq!(iou_3d(&a, &a), 0.0);
    }

    /// The specialised clipper agrees with parry3d on seeded random pairs, including
    /// near-coincident ones.
    #[test]
    fn clipper_matches_parry_on_random_pairs() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut worst = 0.0f64;
        for i in 0..20_000 {
            let a = bx(
                rng.random_range(-3.0..3.0),
                rng.random_range(-3.0..3.0),
                rng.random_range(0.2..6.0),
                rng.random_range(0.2..3.0),
                rng.random_range(-PI..PI),
            );
            let b = if i % 4 == 0 {
                // Same centre, nearly the same box: the degenerate pairs the Python port
                // gets wrong.
                Box3 {
                    ry: a.ry + [0.0, 1e-9, PI / 2.0, PI][i % 16 / 4],
                    ..a
                }
            } else {
                bx(
                    rng.random_range(-3.0..3.0),
                    rng.random_range(-3.0..3.0),
                    rng.random_range(0.2..6.0),
                    rng.random_range(0.2..3.0),
                    rng.random_range(-PI..PI),
                )
            };
            let (fast, reference) = (bev_intersection(&a, &b), bev_intersection_parry(&a, &b));
            worst = worst.max((fast - reference).abs());
            assert!(
                (fast - reference).abs() < 1e-9 * (1.0 + reference),
                "pair {i}: {fast} vs {reference} for {a:?} {b:?}"
            );
        }
        assert!(worst < 1e-9);
    }

    fn arb_box() -> impl Strategy<Value = Box3> {
        (
            -20.0..20.0f64,
            -2.0..2.0f64,
            0.0..60.0f64,
            0.3..3.0f64,
            0.3..3.0f64,
            0.3..8.0f64,
            -PI..PI,
        )
            .prop_map(|(x, y, z, h, w, l, ry)| Box3::from_kitti(h, w, l, x, y, z, ry))
    }

    fn near(a: Box3) -> impl Strategy<Value = (Box3, Box3)> {
        (
            -2.0..2.0f64,
            -0.5..0.5f64,
            -2.0..2.0f64,
            0.5..1.5f64,
            -1.0..1.0f64,
        )
            .prop_map(move |(dx, dy, dz, s, dr)| {
                let b = Box3 {
                    x: a.x + dx,
                    y: a.y + dy,
                    z: a.z + dz,
                    l: a.l * s,
                    w: a.w / s.sqrt(),
                    ry: a.ry + dr,
                    ..a
                };
                (a, b)
            })
    }

    fn rigid(b: &Box3, theta: f64, t: [f64; 3]) -> Box3 {
        let (s, c) = theta.sin_cos();
        // Rotation about camera y by theta maps (x, z) like R(theta) and adds theta to ry.
        Box3 {
            x: c * b.x + s * b.z + t[0],
            y: b.y + t[1],
            z: -s * b.x + c * b.z + t[2],
            ry: b.ry + theta,
            ..*b
        }
    }

    proptest! {
        #[test]
        fn iou_invariants((a, b) in arb_box().prop_flat_map(near),
                          theta in -PI..PI, tx in -10.0..10.0f64, tz in -10.0..10.0f64) {
            for f in [iou_bev, iou_3d] {
                let ab = f(&a, &b);
                prop_assert!((0.0..=1.0 + 1e-12).contains(&ab));
                prop_assert!((ab - f(&b, &a)).abs() < 1e-10);
                prop_assert!((f(&a, &a) - 1.0).abs() < 1e-10);
                let (ra, rb) = (rigid(&a, theta, [tx, 0.3, tz]), rigid(&b, theta, [tx, 0.3, tz]));
                prop_assert!((f(&ra, &rb) - ab).abs() < 1e-9);
            }
            prop_assert!(iou_3d(&a, &b) <= iou_bev(&a, &b) + 1e-12 || a.h != b.h);
        }

        #[test]
        fn disjoint_boxes_have_zero_iou(a in arb_box(), gap in 0.01..5.0f64) {
            // Move b beyond the circumscribed circles.
            let r = (a.l.hypot(a.w)) / 2.0;
            let b = Box3 { x: a.x + 2.0 * r + gap + 3.0 * 8.0f64.hypot(3.0), ..a };
            prop_assert_eq!(iou_bev(&a, &b), 0.0);
            prop_assert_eq!(iou_3d(&a, &b), 0.0);
            let c = Box3 { y: a.y - a.h - gap, ..a };
            prop_assert_eq!(iou_3d(&a, &c), 0.0);
        }
    }
}
