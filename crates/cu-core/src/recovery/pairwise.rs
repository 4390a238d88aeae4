//! The paper's pairwise recovery (Section V): disjoint corner pairs measure each parameter,
//! first-order error propagation gives the variance of each measurement, and the Bayesian
//! update fuses them ([`pairs`]).

use super::{ParamVariances, check_box, component_variances};
use crate::box3::{Box3, Corners};
#[cfg(doc)]
use crate::error::CoreError;
use crate::error::Result;
use crate::laplace::CornerScales;
use serde::{Deserialize, Serialize};

/// The 4 edges parallel to the heading, `(front, back)` corner indices: they measure the yaw
/// (paper's eq. 9, the direction of `c_front - c_back` in the x-z plane) and the length `l`
/// (their 3D length).
pub const LENGTH_PAIRS: [(usize, usize); 4] = [(0, 3), (1, 2), (4, 7), (5, 6)];
/// The 4 edges across the heading, `(+w/2 side, -w/2 side)`: they measure the width `w`.
pub const WIDTH_PAIRS: [(usize, usize); 4] = [(0, 1), (3, 2), (4, 5), (7, 6)];
/// The 4 vertical edges, `(top, bottom)`: they measure the height `h`.
pub const HEIGHT_PAIRS: [(usize, usize); 4] = [(4, 0), (5, 1), (6, 2), (7, 3)];
/// The 4 space diagonals: each midpoint is the geometric centre `(x, y - h/2, z)`; they
/// measure `x`, `z` and the centre's `y`.
pub const SPACE_DIAGONAL_PAIRS: [(usize, usize); 4] = [(0, 6), (1, 7), (2, 4), (3, 5)];
/// The 2 diagonals of the bottom face: each midpoint is the bottom centre `(x, y, z)`; they
/// measure KITTI's `y`.
pub const BOTTOM_DIAGONAL_PAIRS: [(usize, usize); 2] = [(0, 2), (1, 3)];

/// Variance propagation to the midpoint `(c_i + c_j) / 2` of two independent corners.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum MidpointRule {
    /// `(s_i^2 + s_j^2) / 4`, the correct first-order (here exact) propagation.
    #[default]
    Correct,
    /// `(s_i^2 + s_j^2) / 2`, as printed in the paper (Section V-A, eq. 12); overstates the location
    /// variance by a factor 2.
    Paper,
}

impl MidpointRule {
    /// The factor applied to `s_i^2 + s_j^2`: 1/4 or 1/2.
    pub fn factor(self) -> f64 {
        match self {
            Self::Correct => 0.25,
            Self::Paper => 0.5,
        }
    }
}

/// Variances of the individual pair measurements of [`pairs`], one per pair, in the order of
/// the pair constants (metres squared, radians squared for `ry`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PairMeasurements {
    /// Bottom-centre x from the midpoints of [`SPACE_DIAGONAL_PAIRS`].
    pub x: [f64; 4],
    /// Bottom-centre y from the midpoints of [`BOTTOM_DIAGONAL_PAIRS`].
    pub y: [f64; 2],
    /// Bottom-centre z from the midpoints of [`SPACE_DIAGONAL_PAIRS`].
    pub z: [f64; 4],
    /// Height from [`HEIGHT_PAIRS`].
    pub h: [f64; 4],
    /// Width from [`WIDTH_PAIRS`].
    pub w: [f64; 4],
    /// Length from [`LENGTH_PAIRS`].
    pub l: [f64; 4],
    /// Yaw from [`LENGTH_PAIRS`].
    pub ry: [f64; 4],
    /// Geometric-centre y (`y - h/2`) from the midpoints of [`SPACE_DIAGONAL_PAIRS`].
    pub y_center: [f64; 4],
}

/// Result of [`pairs`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PairsRecovery {
    /// The fused variances of the 7 KITTI parameters.
    pub variances: ParamVariances,
    /// The fused variance of the geometric centre's y (`y - h/2`, the paper's location
    /// component), from the space diagonals, metres squared.
    pub y_center: f64,
    /// The individual measurements that were fused.
    pub measurements: PairMeasurements,
}

/// The paper's Bayesian update of independent measurements of one quantity:
/// `prod_i s_i^2 / sum_j prod_{i != j} s_i^2 = 1 / sum_i (1 / s_i^2)`.
///
/// A zero variance gives 0 (an exact measurement), infinite variances are ignored, and an
/// empty slice (or all infinite) gives `+inf`.
///
/// ```
/// use cu_core::recovery::bayes_fuse;
///
/// // Two measurements of variance 1 and one of variance 2: 1 / (1 + 1 + 1/2).
/// assert!((bayes_fuse(&[1.0, 1.0, 2.0]) - 0.4).abs() < 1e-15);
/// assert_eq!(bayes_fuse(&[0.0, 3.0]), 0.0);
/// assert_eq!(bayes_fuse(&[]), f64::INFINITY);
/// ```
pub fn bayes_fuse(variances: &[f64]) -> f64 {
    if variances.contains(&0.0) {
        return 0.0;
    }
    let precision = variances.iter().fold(0.0, |acc, v| acc + 1.0 / v);
    1.0 / precision
}

/// Variance of the yaw measured by the edge `c_i - c_j` in the x-z plane (paper's eq. 10):
/// `(dz^2 (vx_i + vx_j) + dx^2 (vz_i + vz_j)) / (dx^2 + dz^2)^2`.
fn yaw_variance(c: &Corners, var: &[[f64; 3]; 8], (i, j): (usize, usize)) -> f64 {
    let (dx, dz) = (c[i].x - c[j].x, c[i].z - c[j].z);
    let d2 = dx * dx + dz * dz;
    (dz * dz * (var[i][0] + var[j][0]) + dx * dx * (var[i][2] + var[j][2])) / (d2 * d2)
}

/// Variance of the distance `|c_i - c_j|` (paper's eq. 11):
/// `sum_k d_k^2 (v_ik + v_jk) / sum_k d_k^2`.
fn distance_variance(c: &Corners, var: &[[f64; 3]; 8], (i, j): (usize, usize)) -> f64 {
    let d = c[i] - c[j];
    let num: f64 = (0..3).map(|k| d[k] * d[k] * (var[i][k] + var[j][k])).sum();
    num / d.norm_squared()
}

/// The variances of the individual pair measurements (see [`pairs`]).
///
/// # Errors
/// [`CoreError::InvalidBox`] for an invalid box, [`CoreError::InvalidScale`] for a scale that
/// is not finite and `> 0`.
pub fn pair_measurements(
    b: &Box3,
    scales: &CornerScales,
    rule: MidpointRule,
) -> Result<PairMeasurements> {
    check_box(b)?;
    let var = component_variances(scales)?;
    let c = b.corners();
    let f = rule.factor();
    let mid = |(i, j): (usize, usize), k: usize| f * (var[i][k] + var[j][k]);
    Ok(PairMeasurements {
        x: SPACE_DIAGONAL_PAIRS.map(|p| mid(p, 0)),
        y: BOTTOM_DIAGONAL_PAIRS.map(|p| mid(p, 1)),
        z: SPACE_DIAGONAL_PAIRS.map(|p| mid(p, 2)),
        h: HEIGHT_PAIRS.map(|p| distance_variance(&c, &var, p)),
        w: WIDTH_PAIRS.map(|p| distance_variance(&c, &var, p)),
        l: LENGTH_PAIRS.map(|p| distance_variance(&c, &var, p)),
        ry: LENGTH_PAIRS.map(|p| yaw_variance(&c, &var, p)),
        y_center: SPACE_DIAGONAL_PAIRS.map(|p| mid(p, 1)),
    })
}

/// The paper's pairwise recovery (Section V) of the variances of `(x, y, z, h, w, l, ry)`.
///
/// Individual measurements (corner indices of [`crate::box3`]; every parameter uses pairs
/// that share no corner, so that its measurements are independent, which the Bayesian update
/// assumes):
///
/// - `ry`: the 4 edges parallel to the heading, [`LENGTH_PAIRS`] `(0,3) (1,2) (4,7) (5,6)`;
///   yaw = direction of `c_i - c_j` in the x-z plane (eq. 9), variance by eq. 10 (x and z
///   components only).
/// - `l`: the same 4 edges; `w`: [`WIDTH_PAIRS`] `(0,1) (3,2) (4,5) (7,6)`; `h`: the vertical
///   edges [`HEIGHT_PAIRS`] `(4,0) (5,1) (6,2) (7,3)`. Each is the distance `|c_i - c_j|`,
///   variance by eq. 11 `sum_k d_k^2 (s_ik^2 + s_jk^2) / sum_k d_k^2` (for `h` this is
///   `s_iy^2 + s_jy^2`).
/// - `x`, `z`: midpoints of the 4 space diagonals [`SPACE_DIAGONAL_PAIRS`]
///   `(0,6) (1,7) (2,4) (3,5)` (each is the box centre, whose x and z are those of the bottom
///   centre), variance `rule.factor() * (s_i^2 + s_j^2)` of that component.
/// - `y` (KITTI's bottom-face y): midpoints of the 2 bottom-face diagonals
///   [`BOTTOM_DIAGONAL_PAIRS`] `(0,2) (1,3)`, which are the bottom centre itself. Measuring
///   it as "centre y + h/2" instead would add two measurements that share corners (so the
///   naive variance sum would be wrong), and the top corners carry no information on the
///   bottom y that is not also information on `h`: in the least-squares fit the y components
///   decouple exactly into `y` (bottom corners) and `y - h` (top corners). The geometric
///   centre's y (the paper's location) from the space diagonals is reported separately in
///   [`PairsRecovery::y_center`].
///
/// [`MidpointRule`] only changes the location rows (x, y, z, `y_center`); the dimension and
/// yaw formulas are the paper's and are correct first-order propagation.
///
/// ```
/// use cu_core::Box3;
/// use cu_core::recovery::{MidpointRule, pairs};
///
/// // Equal scales b on an axis-aligned box: every corner component has variance 2 b^2.
/// let b = Box3::from_kitti(1.5, 1.6, 4.0, 1.0, 1.7, 10.0, 0.0);
/// let s = 0.1;
/// let v = 2.0 * s * s;
/// let r = pairs(&b, &[[s; 3]; 8], MidpointRule::Correct)?;
/// // x: 4 space diagonals, each midpoint of variance v/2, fused: v/8.
/// assert!((r.variances.x - v / 8.0).abs() < 1e-15);
/// // l: 4 edges, each of variance 2v, fused: v/2.
/// assert!((r.variances.l - v / 2.0).abs() < 1e-15);
/// // The paper's printed midpoint rule doubles the location variances.
/// let paper = pairs(&b, &[[s; 3]; 8], MidpointRule::Paper)?;
/// assert!((paper.variances.x - 2.0 * r.variances.x).abs() < 1e-15);
/// # Ok::<(), cu_core::CoreError>(())
/// ```
///
/// # Errors
/// [`CoreError::InvalidBox`] for an invalid box, [`CoreError::InvalidScale`] for a scale that
/// is not finite and `> 0`.
pub fn pairs(b: &Box3, scales: &CornerScales, rule: MidpointRule) -> Result<PairsRecovery> {
    let m = pair_measurements(b, scales, rule)?;
    Ok(PairsRecovery {
        variances: ParamVariances {
            x: bayes_fuse(&m.x),
            y: bayes_fuse(&m.y),
            z: bayes_fuse(&m.z),
            h: bayes_fuse(&m.h),
            w: bayes_fuse(&m.w),
            l: bayes_fuse(&m.l),
            ry: bayes_fuse(&m.ry),
        },
        y_center: bayes_fuse(&m.y_center),
        measurements: m,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::box3::Vec3;
    use crate::recovery::{PARAM_NAMES, wls};
    use approx::assert_relative_eq;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn pairs_are_the_documented_edges_and_diagonals() {
        let b = Box3::from_kitti(1.5, 1.6, 4.0, 0.0, 0.0, 10.0, 0.0);
        let c = b.corners();
        for (i, j) in LENGTH_PAIRS {
            assert_relative_eq!(c[i] - c[j], Vec3::new(4.0, 0.0, 0.0), epsilon = 1e-12);
        }
        for (i, j) in WIDTH_PAIRS {
            assert_relative_eq!(c[i] - c[j], Vec3::new(0.0, 0.0, 1.6), epsilon = 1e-12);
        }
        for (i, j) in HEIGHT_PAIRS {
            assert_relative_eq!(c[i] - c[j], Vec3::new(0.0, -1.5, 0.0), epsilon = 1e-12);
        }
        for (i, j) in SPACE_DIAGONAL_PAIRS {
            assert_relative_eq!((c[i] + c[j]) / 2.0, b.center(), epsilon = 1e-12);
        }
        for (i, j) in BOTTOM_DIAGONAL_PAIRS {
            assert_relative_eq!((c[i] + c[j]) / 2.0, b.location(), epsilon = 1e-12);
        }
    }

    #[test]
    fn bayes_fuse_matches_the_papers_product_form() {
        let v = [0.3, 1.2, 0.7, 2.5];
        let prod: f64 = v.iter().product();
        let den: f64 = (0..4)
            .map(|j| (0..4).filter(|i| *i != j).map(|i| v[i]).product::<f64>())
            .sum();
        assert_relative_eq!(bayes_fuse(&v), prod / den, epsilon = 1e-15);
        assert_relative_eq!(bayes_fuse(&[0.0, 1.0]), 0.0);
        let empty = bayes_fuse(&[]);
        assert!(empty.is_infinite() && empty > 0.0);
        assert_relative_eq!(bayes_fuse(&[f64::INFINITY, 2.0]), 2.0);
    }

    /// Equal scales on an axis-aligned box: hand values for both recoveries.
    #[test]
    fn equal_scales_hand_values() {
        let b = Box3::from_kitti(1.5, 1.6, 4.0, 1.0, 1.7, 10.0, 0.0);
        let s = 0.1;
        let v = 2.0 * s * s;
        let scales = [[s; 3]; 8];
        let Ok(pc) = pairs(&b, &scales, MidpointRule::Correct) else {
            panic!("pairs failed");
        };
        let Ok(pp) = pairs(&b, &scales, MidpointRule::Paper) else {
            panic!("pairs failed");
        };
        let e = 1e-15;
        // Per pair: x midpoint 2v/4, fused over 4 -> v/8; paper's rule 2v/2 -> v/4.
        assert_relative_eq!(pc.variances.x, v / 8.0, epsilon = e);
        assert_relative_eq!(pp.variances.x, v / 4.0, epsilon = e);
        assert_relative_eq!(pc.variances.z, v / 8.0, epsilon = e);
        assert_relative_eq!(pc.y_center, v / 8.0, epsilon = e);
        // Bottom y from 2 bottom diagonals: v/2 each -> v/4.
        assert_relative_eq!(pc.variances.y, v / 4.0, epsilon = e);
        assert_relative_eq!(pp.variances.y, v / 2.0, epsilon = e);
        // Dimensions: 2v per edge -> v/2, independent of the midpoint rule.
        for r in [&pc, &pp] {
            assert_relative_eq!(r.variances.h, v / 2.0, epsilon = e);
            assert_relative_eq!(r.variances.w, v / 2.0, epsilon = e);
            assert_relative_eq!(r.variances.l, v / 2.0, epsilon = e);
            // Yaw per length edge 2v / l^2 -> v / (2 l^2).
            assert_relative_eq!(r.variances.ry, v / (2.0 * 16.0), epsilon = e);
        }

        let Ok(cov) = wls(&b, &scales) else {
            panic!("wls failed");
        };
        let d = ParamVariances::from_covariance(&cov);
        let e = 1e-12;
        assert_relative_eq!(d.x, v / 8.0, epsilon = e);
        assert_relative_eq!(d.z, v / 8.0, epsilon = e);
        assert_relative_eq!(d.y, v / 4.0, epsilon = e);
        assert_relative_eq!(d.h, v / 2.0, epsilon = e);
        assert_relative_eq!(d.w, v / 2.0, epsilon = e);
        assert_relative_eq!(d.l, v / 2.0, epsilon = e);
        // The fit also uses the width edges for the yaw: v / (2 (l^2 + w^2)).
        assert_relative_eq!(d.ry, v / (2.0 * (16.0 + 1.6 * 1.6)), epsilon = e);
        // y and h share the bottom corners: cov(y, h) = var(y).
        assert_relative_eq!(cov[(1, 3)], v / 4.0, epsilon = e);
    }

    /// Gauss-Markov: the fused pairs estimator is linear and unbiased (to first order), so
    /// its (correctly propagated) variance is never below the WLS one.
    #[test]
    fn pairs_correct_is_never_below_wls() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for _ in 0..200 {
            let b = Box3::from_kitti(
                rng.random_range(0.5..3.0),
                rng.random_range(0.5..2.5),
                rng.random_range(0.5..8.0),
                rng.random_range(-20.0..20.0),
                rng.random_range(-1.0..3.0),
                rng.random_range(2.0..60.0),
                rng.random_range(-3.1..3.1),
            );
            let scales: CornerScales =
                std::array::from_fn(|_| std::array::from_fn(|_| rng.random_range(0.01..0.5)));
            let (Ok(p), Ok(cov)) = (pairs(&b, &scales, MidpointRule::Correct), wls(&b, &scales))
            else {
                panic!("recovery failed");
            };
            let (p, w) = (
                p.variances.to_array(),
                ParamVariances::from_covariance(&cov).to_array(),
            );
            for i in 0..7 {
                assert!(
                    p[i] >= w[i] * (1.0 - 1e-9),
                    "{}: pairs {} < wls {}",
                    PARAM_NAMES[i],
                    p[i],
                    w[i]
                );
            }
        }
    }
}
