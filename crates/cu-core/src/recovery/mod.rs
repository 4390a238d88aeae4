//! Uncertainty recovery: from the 24 corner Laplace scales to the uncertainty of the 7 box
//! parameters `(x, y, z, h, w, l, ry)` (KITTI convention of [`Box3`]: `(x, y, z)` is the
//! bottom-face centre, metres; `ry` radians).
//!
//! Inputs everywhere: the predicted box (its corners are the Laplace means) and the
//! [`CornerScales`] `b[k][j]` (corner `k` in the order of [`crate::box3`], component `j` = x,
//! y, z of the camera rect frame). Each corner component is an independent Laplace variable
//! with variance `2 b^2` (paper, Section III).
//!
//! Two recoveries:
//!
//! - [`pairs`]: the paper's Section V. Disjoint corner pairs give individual measurements of
//!   each parameter, first-order error propagation gives their variances, and the Bayesian
//!   update `sigma^2 = 1 / sum_i(1 / sigma_i^2)` (the paper's eq. 13 written differently) fuses
//!   them. Because the pairs of one parameter share no corner, the measurements are
//!   independent and the fused value is exactly (to first order) the variance of the
//!   inverse-variance-weighted mean of the pair measurements. See [`pairs`] for the pairs.
//! - [`wls`]: the full 7x7 covariance `(J^T W J)^-1`, `W = diag(1 / (2 b^2))`, of the weighted
//!   least-squares fit of the box to the 24 corner components ([`fit_box_to_corners`]). By
//!   Gauss-Markov it is never larger than the `pairs` variance (also an unbiased linear
//!   estimator to first order), and it carries the correlations a tracker needs.
//!
//! A third recovery, [`correlated`], drops the independence of the 24 components: a box's
//! corner errors are strongly correlated (a translation error moves all 8 corners), which
//! makes `pairs` and `wls` over-confident. It models a shared translation / size / yaw error
//! plus independent corner noise (see [`correlated`] for the model and what it assumes), with
//! shares fitted on training data by [`fit_share`].
//!
//! Parameter order of every vector and matrix here: [`PARAM_NAMES`] = `x, y, z, h, w, l, ry`.

use crate::box3::{Box3, CORNER_SIGNS, Corners, Vec3, wrap_angle};
use crate::error::{CoreError, Result};
use crate::laplace::{self, CornerScales};
use nalgebra::{SMatrix, SVector};
use serde::{Deserialize, Serialize};

/// Names of the 7 box parameters in the order used by every vector and matrix of this module.
pub const PARAM_NAMES: [&str; 7] = ["x", "y", "z", "h", "w", "l", "ry"];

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

/// Variances of the 7 box parameters: metres squared, `ry` in radians squared.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ParamVariances {
    /// Var of the bottom-centre x.
    pub x: f64,
    /// Var of the bottom-centre y (KITTI's y, bottom face).
    pub y: f64,
    /// Var of the bottom-centre z.
    pub z: f64,
    /// Var of the height.
    pub h: f64,
    /// Var of the width.
    pub w: f64,
    /// Var of the length.
    pub l: f64,
    /// Var of the yaw `ry` (equal to that of the paper's `psi = pi/2 - ry`).
    pub ry: f64,
}

impl ParamVariances {
    /// In the order of [`PARAM_NAMES`].
    pub fn to_array(&self) -> [f64; 7] {
        [self.x, self.y, self.z, self.h, self.w, self.l, self.ry]
    }

    /// From an array in the order of [`PARAM_NAMES`].
    pub fn from_array(a: [f64; 7]) -> Self {
        let [x, y, z, h, w, l, ry] = a;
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

    /// The diagonal of a covariance matrix.
    pub fn from_covariance(cov: &ParamCovariance) -> Self {
        Self::from_array(std::array::from_fn(|i| cov[(i, i)]))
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

/// The 24 component variances `2 b^2` after validating the scales (finite, `> 0`).
fn component_variances(scales: &CornerScales) -> Result<[[f64; 3]; 8]> {
    check_scales(scales)?;
    Ok(scales.map(|s| s.map(laplace::variance)))
}

fn check_scales(scales: &CornerScales) -> Result<()> {
    for (k, s) in scales.iter().enumerate() {
        for (j, b) in s.iter().enumerate() {
            if !b.is_finite() || *b <= 0.0 {
                return Err(CoreError::Invalid(format!(
                    "Laplace scale of corner {k} component {j} must be finite and > 0, got {b}"
                )));
            }
        }
    }
    Ok(())
}

fn check_box(b: &Box3) -> Result<()> {
    if b.is_valid() {
        Ok(())
    } else {
        Err(CoreError::Invalid(format!(
            "uncertainty recovery needs a finite box with positive dimensions, got {b:?}"
        )))
    }
}

/// The variances of the individual pair measurements (see [`pairs`]).
///
/// # Errors
/// [`CoreError::Invalid`] for an invalid box or a scale that is not finite and `> 0`.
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
/// # Errors
/// [`CoreError::Invalid`] for an invalid box or a scale that is not finite and `> 0`.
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

/// A 7x7 covariance of `(x, y, z, h, w, l, ry)` (order of [`PARAM_NAMES`]).
pub type ParamCovariance = SMatrix<f64, 7, 7>;

/// The 24x7 Jacobian `d corners / d params`: row `3 k + j` is corner `k`, component `j`,
/// column `i` is parameter [`PARAM_NAMES`]`[i]`.
pub type CornerJacobian = SMatrix<f64, 24, 7>;

/// The 3 Jacobian rows of corner `k` (x, y, z components), analytic.
///
/// With `c_k = (cos ry sx l/2 + sin ry sz w/2 + x, -top h + y, -sin ry sx l/2 + cos ry sz w/2
/// + z)`.
fn corner_rows(b: &Box3, k: usize) -> [[f64; 7]; 3] {
    let (s, c) = b.ry.sin_cos();
    let (sx, top, sz) = CORNER_SIGNS[k];
    let (hl, hw) = (b.l / 2.0, b.w / 2.0);
    [
        [
            1.0,
            0.0,
            0.0,
            0.0,
            s * sz / 2.0,
            c * sx / 2.0,
            -s * sx * hl + c * sz * hw,
        ],
        [0.0, 1.0, 0.0, -top, 0.0, 0.0, 0.0],
        [
            0.0,
            0.0,
            1.0,
            0.0,
            c * sz / 2.0,
            -s * sx / 2.0,
            -c * sx * hl - s * sz * hw,
        ],
    ]
}

/// The analytic Jacobian of [`Box3::corners`] with respect to `(x, y, z, h, w, l, ry)`.
pub fn corner_jacobian(b: &Box3) -> CornerJacobian {
    let mut j = CornerJacobian::zeros();
    for k in 0..8 {
        for (r, row) in corner_rows(b, k).iter().enumerate() {
            for (i, v) in row.iter().enumerate() {
                j[(3 * k + r, i)] = *v;
            }
        }
    }
    j
}

/// `J^T W J` and `J^T W r` accumulated row by row (cheap also in debug builds).
fn normal_equations(
    b: &Box3,
    weights: &[[f64; 3]; 8],
    residuals: Option<&[[f64; 3]; 8]>,
) -> (ParamCovariance, SVector<f64, 7>) {
    let mut a = [[0.0f64; 7]; 7];
    let mut g = [0.0f64; 7];
    for k in 0..8 {
        for (j, row) in corner_rows(b, k).iter().enumerate() {
            let w = weights[k][j];
            let r = residuals.map_or(0.0, |res| res[k][j]);
            for p in 0..7 {
                let wp = w * row[p];
                g[p] += wp * r;
                for q in p..7 {
                    a[p][q] += wp * row[q];
                }
            }
        }
    }
    let m = ParamCovariance::from_fn(|p, q| if p <= q { a[p][q] } else { a[q][p] });
    (m, SVector::<f64, 7>::from_column_slice(&g))
}

/// The weights `1 / (2 b^2)` (inverse variances, per square metre) of the 24 corner
/// components.
///
/// # Errors
/// [`CoreError::Invalid`] for a scale that is not finite and `> 0`.
pub fn weights_from_scales(scales: &CornerScales) -> Result<[[f64; 3]; 8]> {
    Ok(component_variances(scales)?.map(|v| v.map(|v| 1.0 / v)))
}

/// Covariance `(J^T W J)^-1` of the weighted least-squares fit of `(x, y, z, h, w, l, ry)` to
/// the 24 corner components, `W = diag(1 / (2 b^2))`, with `J` = [`corner_jacobian`] at the
/// predicted box `b` (first-order; the estimator of [`fit_box_to_corners`]). Units: metres
/// squared, radians for `ry`.
///
/// # Errors
/// [`CoreError::Invalid`] for an invalid box, a scale that is not finite and `> 0`, or a
/// normal matrix that is not numerically positive definite (or whose inverse is not finite).
pub fn wls(b: &Box3, scales: &CornerScales) -> Result<ParamCovariance> {
    check_box(b)?;
    let w = weights_from_scales(scales)?;
    let (a, _) = normal_equations(b, &w, None);
    let cov = a
        .cholesky()
        .ok_or_else(|| {
            CoreError::Invalid("J^T W J of the box fit is singular (not positive definite)".into())
        })?
        .inverse();
    if cov.iter().all(|v| v.is_finite()) {
        Ok(cov)
    } else {
        Err(CoreError::Invalid(
            "the covariance of the box fit is not finite (ill-conditioned J^T W J)".into(),
        ))
    }
}

/// The parameter groups of the shared error of [`correlated`]: 0 = translation (`x y z`),
/// 1 = size (`h w l`), 2 = yaw (`ry`), indexed like [`PARAM_NAMES`].
pub const PARAM_GROUPS: [usize; 7] = [0, 0, 0, 1, 1, 1, 2];

/// Names of the groups of [`PARAM_GROUPS`].
pub const GROUP_NAMES: [&str; 3] = ["translation", "size", "yaw"];

/// Relative ridge `lambda` of the non-negative least squares of [`share_basis`]: the penalty
/// is `lambda |a_p|^2 s_p^2` per column `a_p`. It makes the solution unique where two columns
/// are collinear (the `w` and `l` columns at `ry = +-45 deg`, where the split between them
/// moves continuously over about `sqrt(lambda / 8)` rad = 2 deg) and shrinks a
/// well-conditioned solution by about `lambda`.
pub const NNLS_RIDGE: f64 = 1e-2;

/// The shares of every corner component's predicted variance `sigma_i^2 = 2 b_i^2` that
/// [`correlated`] attributes to a shared translation, size and yaw error; the rest,
/// `1 - translation - size - yaw`, is independent per-component noise.
///
/// Each share is in `[0, 1]` and their sum is at most 1. All zero: the components are
/// independent and [`correlated`] equals [`wls`]. The shares are fitted on training data
/// ([`fit_share`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SharedShare {
    /// Share of a shared translation error `(dx, dy, dz)`.
    pub translation: f64,
    /// Share of a shared size error `(dh, dw, dl)`.
    pub size: f64,
    /// Share of a shared yaw error `d ry`.
    pub yaw: f64,
}

impl SharedShare {
    /// No shared error: [`correlated`] equals [`wls`].
    pub const INDEPENDENT: Self = Self {
        translation: 0.0,
        size: 0.0,
        yaw: 0.0,
    };

    /// Validated shares.
    ///
    /// # Errors
    /// [`CoreError::Invalid`] unless every share is finite and in `[0, 1]` and their sum is at
    /// most `1 + 1e-12`.
    pub fn new(translation: f64, size: f64, yaw: f64) -> Result<Self> {
        let s = Self {
            translation,
            size,
            yaw,
        };
        s.validate()?;
        Ok(s)
    }

    /// Checks the documented ranges (use after deserialising).
    ///
    /// # Errors
    /// As [`SharedShare::new`].
    pub fn validate(&self) -> Result<()> {
        let g = self.to_array();
        if g.iter().any(|v| !v.is_finite() || !(0.0..=1.0).contains(v))
            || g.iter().sum::<f64>() > 1.0 + 1e-12
        {
            return Err(CoreError::Invalid(format!(
                "shared shares must be in [0, 1] with a sum <= 1, got translation {}, size {}, \
                 yaw {}",
                self.translation, self.size, self.yaw
            )));
        }
        Ok(())
    }

    /// `[translation, size, yaw]`, indexed like [`GROUP_NAMES`].
    pub fn to_array(&self) -> [f64; 3] {
        [self.translation, self.size, self.yaw]
    }

    /// The independent share `beta = 1 - translation - size - yaw` (clamped at 0).
    pub fn independent(&self) -> f64 {
        (1.0 - self.to_array().iter().sum::<f64>()).max(0.0)
    }
}

/// What [`correlated`] needs of one box besides the shares: the full-share variances `S` and
/// the `wls` covariance `W`. The recovered covariance is linear in the shares (see
/// [`ShareBasis::covariance`]), so a fit evaluates it cheaply for many shares.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ShareBasis {
    /// `S_p`: the variance of parameter `p` when its group's shared error alone explains
    /// every corner component's predicted variance (share 1), order of [`PARAM_NAMES`].
    pub full_share: [f64; 7],
    /// `W = (J^T Sigma^-1 J)^-1`, [`wls`].
    pub wls: ParamCovariance,
}

impl ShareBasis {
    /// The recovered covariance for `share`:
    /// `diag(rho_g(p) S_p) + beta W`, `beta = 1 - sum_g rho_g`. A parameter that this leaves
    /// without variance (its group's share explains none of it, `S_p = 0`, and no independent
    /// share is left, `beta = 0`) gets its `wls` variance `W_pp` instead: a zero variance
    /// would claim an exact parameter (its row and column are then zero, so the matrix stays
    /// positive semi-definite).
    pub fn covariance(&self, share: &SharedShare) -> ParamCovariance {
        let g = share.to_array();
        let mut c = self.wls * share.independent();
        for p in 0..7 {
            c[(p, p)] += g[PARAM_GROUPS[p]] * self.full_share[p];
            if c[(p, p)] <= 0.0 {
                c[(p, p)] = self.wls[(p, p)];
            }
        }
        c
    }

    /// The diagonal of [`ShareBasis::covariance`]: `rho_g(p) S_p + beta W_pp` (or `W_pp`
    /// where that is 0).
    pub fn variances(&self, share: &SharedShare) -> [f64; 7] {
        let g = share.to_array();
        let beta = share.independent();
        std::array::from_fn(|p| {
            let v = g[PARAM_GROUPS[p]] * self.full_share[p] + beta * self.wls[(p, p)];
            if v > 0.0 { v } else { self.wls[(p, p)] }
        })
    }
}

/// Non-negative ridge least squares `min_s |A s - y|^2 + lambda sum_p |a_p|^2 s_p^2`,
/// `s >= 0`, for at most 3 columns, solved exactly by enumerating the passive sets (the
/// problem is strictly convex, so the feasible stationary point of the best support is the
/// unique minimum). Zero columns get `s_p = 0`.
fn ridge_nnls(cols: &[[f64; 24]], y: &[f64; 24], lambda: f64) -> [f64; 3] {
    let n = cols.len().min(3);
    let dot = |a: &[f64; 24], b: &[f64; 24]| a.iter().zip(b).map(|(u, v)| u * v).sum::<f64>();
    let norms: Vec<f64> = cols.iter().take(n).map(|a| dot(a, a)).collect();
    let objective = |s: &[f64; 3]| -> f64 {
        let mut r = 0.0;
        for i in 0..24 {
            let fit: f64 = (0..n).map(|p| cols[p][i] * s[p]).sum();
            r += (fit - y[i]).powi(2);
        }
        r + (0..n).map(|p| lambda * norms[p] * s[p] * s[p]).sum::<f64>()
    };
    let mut best = [0.0; 3];
    let mut best_obj = objective(&best);
    for mask in 1u32..(1 << n) {
        let idx: Vec<usize> = (0..n)
            .filter(|p| mask & (1 << p) != 0 && norms[*p] > 0.0)
            .collect();
        if idx.len() != mask.count_ones() as usize {
            continue;
        }
        let m = idx.len();
        let a = nalgebra::DMatrix::from_fn(m, m, |r, c| {
            dot(&cols[idx[r]], &cols[idx[c]]) + if r == c { lambda * norms[idx[r]] } else { 0.0 }
        });
        let g = nalgebra::DVector::from_fn(m, |r, _| dot(&cols[idx[r]], y));
        let Some(sol) = a.cholesky().map(|ch| ch.solve(&g)) else {
            continue;
        };
        if sol.iter().any(|v| !v.is_finite() || *v < 0.0) {
            continue;
        }
        let mut s = [0.0; 3];
        for (r, p) in idx.iter().enumerate() {
            s[*p] = sol[r];
        }
        let obj = objective(&s);
        if obj < best_obj {
            best_obj = obj;
            best = s;
        }
    }
    best
}

/// The [`ShareBasis`] of a box: the `wls` covariance and the full-share variances.
///
/// For each group `g` ([`PARAM_GROUPS`]) separately, `S_g >= 0` solves the ridge non-negative
/// least squares ([`NNLS_RIDGE`]) of the 24 equations
/// `sum_{p in g} J_ip^2 S_p = sigma_i^2`, i.e. the diagonal covariance of a shared error of
/// that group alone whose corner marginals match the predicted `sigma_i^2 = 2 b_i^2` best.
/// For the translation this is the mean `sigma^2` of the 8 corners per axis; for `h` the mean
/// y variance of the top corners; `w` and `l` split the x and z variances by the heading.
///
/// The groups are solved separately because the joint system is rank-deficient: the `l`
/// column is `cos^2(ry)/4` times the `x` column plus `sin^2(ry)/4` times the `z` column (and
/// likewise `w`), so the corner marginals alone cannot tell a translation from a size error;
/// the fitted shares ([`fit_share`]) decide it from training data.
///
/// # Errors
/// As [`wls`].
pub fn share_basis(b: &Box3, scales: &CornerScales) -> Result<ShareBasis> {
    let w = wls(b, scales)?;
    let var = component_variances(scales)?;
    let y: [f64; 24] = std::array::from_fn(|i| var[i / 3][i % 3]);
    let rows: [[[f64; 7]; 3]; 8] = std::array::from_fn(|k| corner_rows(b, k));
    let column = |p: usize| -> [f64; 24] { std::array::from_fn(|i| rows[i / 3][i % 3][p].powi(2)) };
    let mut full_share = [0.0; 7];
    for g in 0..3 {
        let members: Vec<usize> = (0..7).filter(|p| PARAM_GROUPS[*p] == g).collect();
        let cols: Vec<[f64; 24]> = members.iter().map(|p| column(*p)).collect();
        let s = ridge_nnls(&cols, &y, NNLS_RIDGE);
        for (r, p) in members.iter().enumerate() {
            full_share[*p] = s[r];
        }
    }
    Ok(ShareBasis { full_share, wls: w })
}

/// Result of [`correlated`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CorrelatedRecovery {
    /// The recovered 7x7 covariance `Sigma_theta + (J^T D^-1 J)^-1` (order of
    /// [`PARAM_NAMES`]; metres squared, radians for `ry`).
    pub covariance: ParamCovariance,
    /// The diagonal of the shared part `Sigma_theta`.
    pub shared: [f64; 7],
    /// The shares used.
    pub share: SharedShare,
}

impl CorrelatedRecovery {
    /// The diagonal of [`CorrelatedRecovery::covariance`].
    pub fn variances(&self) -> ParamVariances {
        ParamVariances::from_covariance(&self.covariance)
    }
}

/// The correlation-aware recovery: the covariance of `(x, y, z, h, w, l, ry)` when the corner
/// errors share a box-parameter error.
///
/// Model (first order, at the predicted box): the 24 corner errors are
/// `e = J d_theta + eps`, with `J` the [`corner_jacobian`], `d_theta` a shared error of the
/// box parameters with diagonal covariance `Sigma_theta` (zero mean, independent of `eps`),
/// and `eps` independent per-component noise with variances `D = diag(beta sigma^2)`. The
/// predicted marginal variance `sigma_i^2 = 2 b_i^2` of each component is split into shares:
/// `rho_t` for a translation, `rho_s` for a size and `rho_y` for a yaw error
/// ([`SharedShare`]) and `beta = 1 - rho_t - rho_s - rho_y` for the independent noise;
/// `Sigma_theta = diag(rho_g(p) S_p)` with the full-share variances `S` of [`share_basis`]
/// (each group's NNLS fit of `diag(J Sigma J^T) = sigma^2`). The fitted box (the WLS fit to
/// the corners, whose independent part is `(J^T D^-1 J)^-1 = beta W`) then has the covariance
///
/// ```text
///   C = Sigma_theta + (J^T D^-1 J)^-1 = diag(rho_g(p) S_p) + beta (J^T Sigma^-1 J)^-1
/// ```
///
/// The shared error passes through any unbiased linear fit of the corners unchanged, so `C`
/// is also the covariance of the `pairs` estimator's shared part; `W` alone ([`wls`]) misses
/// `Sigma_theta`, which is why it is over-confident when the shares are large.
///
/// What it assumes: the shared errors of different parameters are uncorrelated (the
/// off-diagonal terms of `C` come from the independent part only); the shares are the same
/// for every box (they do not depend on distance or point count); the implied corner
/// marginals `diag(J Sigma_theta J^T) + beta sigma^2` equal `sigma^2` only as well as each
/// group's NNLS fits them (exactly for the translation, whose columns are disjoint).
/// `beta = 1` (all shares 0) gives `wls`; `beta = 0` leaves only the shared part.
///
/// # Errors
/// [`CoreError::Invalid`] for an invalid box, a scale that is not finite and `> 0`, shares
/// outside their ranges, or a singular `J^T Sigma^-1 J`.
pub fn correlated(
    b: &Box3,
    scales: &CornerScales,
    share: &SharedShare,
) -> Result<CorrelatedRecovery> {
    share.validate()?;
    let basis = share_basis(b, scales)?;
    let g = share.to_array();
    Ok(CorrelatedRecovery {
        covariance: basis.covariance(share),
        shared: std::array::from_fn(|p| g[PARAM_GROUPS[p]] * basis.full_share[p]),
        share: *share,
    })
}

/// One matched detection for [`fit_share`]: its [`ShareBasis`] and the actual errors of its
/// 7 parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ShareSample {
    /// The basis of the predicted box and scales.
    pub basis: ShareBasis,
    /// `truth - predicted` per parameter (order of [`PARAM_NAMES`]), `ry` wrapped into
    /// (-pi, pi] after the caller's heading-flip choice.
    pub errors: [f64; 7],
}

impl ShareSample {
    /// The sample of a predicted box, its corner scales and its parameter errors.
    ///
    /// # Errors
    /// As [`share_basis`], or a non-finite error.
    pub fn new(b: &Box3, scales: &CornerScales, errors: [f64; 7]) -> Result<Self> {
        if errors.iter().any(|e| !e.is_finite()) {
            return Err(CoreError::Invalid(format!(
                "share fit: parameter errors must be finite, got {errors:?}"
            )));
        }
        Ok(Self {
            basis: share_basis(b, scales)?,
            errors,
        })
    }
}

/// What [`fit_share`] optimises.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ShareObjective {
    /// Mean `z^2 = e_p^2 / C_pp` equal to 1 in each group: minimises
    /// `sum_g (ln mean_{n, p in g} z^2)^2`.
    #[default]
    MeanZ2,
    /// Maximum Gaussian likelihood of the errors under the diagonal of `C`: minimises
    /// `mean_{n, p} (ln(2 pi C_pp) + z^2) / 2`.
    Likelihood,
}

/// Result of [`fit_share`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ShareFit {
    /// The fitted shares.
    pub share: SharedShare,
    /// The objective used.
    pub objective: ShareObjective,
    /// Samples used.
    pub n: usize,
    /// Mean `z^2` per group ([`GROUP_NAMES`]) at the fitted shares.
    pub mean_z2: [f64; 3],
    /// Mean Gaussian NLL per parameter at the fitted shares, nats.
    pub mean_nll: f64,
    /// Sweeps of the coordinate descent.
    pub sweeps: usize,
}

fn share_scores(samples: &[ShareSample], share: &SharedShare) -> ([f64; 3], f64) {
    let (mut z2, mut cnt, mut nll) = ([0.0; 3], [0usize; 3], 0.0);
    for s in samples {
        let v = s.basis.variances(share);
        for p in 0..7 {
            let z = s.errors[p] * s.errors[p] / v[p];
            z2[PARAM_GROUPS[p]] += z;
            cnt[PARAM_GROUPS[p]] += 1;
            nll += 0.5 * ((2.0 * std::f64::consts::PI * v[p]).ln() + z);
        }
    }
    let n = (samples.len() * 7).max(1) as f64;
    (
        std::array::from_fn(|g| z2[g] / cnt[g].max(1) as f64),
        nll / n,
    )
}

fn share_objective(samples: &[ShareSample], c: &[f64; 4], objective: ShareObjective) -> f64 {
    let share = SharedShare {
        translation: c[0],
        size: c[1],
        yaw: c[2],
    };
    let (z2, nll) = share_scores(samples, &share);
    let v = match objective {
        ShareObjective::MeanZ2 => z2.iter().map(|m| m.ln().powi(2)).sum(),
        ShareObjective::Likelihood => nll,
    };
    if v.is_nan() { f64::INFINITY } else { v }
}

/// Minimises `f` on `[0, hi]`: a 21-point grid, then 45 golden-section steps in the grid cell
/// pair around the best point. Deterministic.
fn minimise_1d(hi: f64, f: impl Fn(f64) -> f64) -> (f64, f64) {
    const GRID: usize = 20;
    let mut best = (0.0, f(0.0));
    for k in 1..=GRID {
        let x = hi * k as f64 / GRID as f64;
        let v = f(x);
        if v < best.1 {
            best = (x, v);
        }
    }
    let step = hi / GRID as f64;
    let (mut a, mut b) = ((best.0 - step).max(0.0), (best.0 + step).min(hi));
    let r = (5f64.sqrt() - 1.0) / 2.0;
    let (mut x1, mut x2) = (b - r * (b - a), a + r * (b - a));
    let (mut f1, mut f2) = (f(x1), f(x2));
    for _ in 0..45 {
        if f1 <= f2 {
            b = x2;
            (x2, f2) = (x1, f1);
            x1 = b - r * (b - a);
            f1 = f(x1);
        } else {
            a = x1;
            (x1, f1) = (x2, f2);
            x2 = a + r * (b - a);
            f2 = f(x2);
        }
    }
    for (x, v) in [(x1, f1), (x2, f2)] {
        if v < best.1 {
            best = (x, v);
        }
    }
    best
}

/// Fits the [`SharedShare`] of [`correlated`] to matched detections (deterministic).
///
/// The recovered variances are linear in the shares (`C_pp = rho_g(p) S_p + beta W_pp`), so
/// each evaluation costs 7 divisions per sample. The four coordinates
/// `(rho_t, rho_s, rho_y, beta)` live on the simplex (non-negative, sum 1); the fit starts at
/// `1/4` each and does pairwise coordinate descent (for each of the 6 pairs, the best split
/// of their sum, by a 21-point grid and golden-section search) until no coordinate moves by
/// more than `1e-9` or after 200 sweeps, on the likelihood. For [`ShareObjective::MeanZ2`],
/// Newton's method on `ln mean z^2 = 0` (3 equations, 3 unknowns, step halving to stay on
/// the simplex) continues from there, and where it does not converge inside the simplex the
/// coordinate descent on `sum_g (ln mean z^2)^2` does. When no shares reach mean `z^2 = 1`
/// (errors larger than even the full share explains), the fit stops at the boundary; the
/// reported `mean_z2` says so and a post-hoc recalibration
/// ([`crate::calibration`]) takes the rest.
///
/// # Errors
/// [`CoreError::Invalid`] for no samples.
pub fn fit_share(samples: &[ShareSample], objective: ShareObjective) -> Result<ShareFit> {
    if samples.is_empty() {
        return Err(CoreError::Invalid(
            "share fit: no matched detections".into(),
        ));
    }
    let mut c = [0.25; 4];
    let mut sweeps = 0;
    sweeps += descend(samples, &mut c, ShareObjective::Likelihood);
    if objective == ShareObjective::MeanZ2 && !newton_mean_z2(samples, &mut c) {
        sweeps += descend(samples, &mut c, objective);
    }
    let share = SharedShare {
        translation: c[0],
        size: c[1],
        yaw: c[2],
    };
    let (mean_z2, mean_nll) = share_scores(samples, &share);
    Ok(ShareFit {
        share,
        objective,
        n: samples.len(),
        mean_z2,
        mean_nll,
        sweeps,
    })
}

/// `ln mean z^2` per group and its Jacobian with respect to `(rho_t, rho_s, rho_y)` (with
/// `beta = 1 - sum rho`): `d V_p / d rho_h = [h = g(p)] S_p - W_pp`.
fn log_mean_z2_jacobian(samples: &[ShareSample], c: &[f64; 4]) -> ([f64; 3], [[f64; 3]; 3]) {
    let share = SharedShare {
        translation: c[0],
        size: c[1],
        yaw: c[2],
    };
    let (mut m, mut d, mut cnt) = ([0.0; 3], [[0.0; 3]; 3], [0usize; 3]);
    for s in samples {
        let v = s.basis.variances(&share);
        for p in 0..7 {
            let g = PARAM_GROUPS[p];
            let e2 = s.errors[p] * s.errors[p];
            m[g] += e2 / v[p];
            cnt[g] += 1;
            for (h, dh) in d[g].iter_mut().enumerate() {
                let own = if h == g { s.basis.full_share[p] } else { 0.0 };
                *dh -= e2 / (v[p] * v[p]) * (own - s.basis.wls[(p, p)]);
            }
        }
    }
    let f = std::array::from_fn(|g| (m[g] / cnt[g].max(1) as f64).ln());
    let jac = std::array::from_fn(|g| std::array::from_fn(|h| d[g][h] / m[g]));
    (f, jac)
}

/// Newton's method on `ln mean z^2 = 0` per group from `c`, with step halving to stay on the
/// simplex and to decrease `|F|`; true when it converged (`|F| < 1e-10`) inside the simplex.
fn newton_mean_z2(samples: &[ShareSample], c: &mut [f64; 4]) -> bool {
    let norm = |f: &[f64; 3]| f.iter().map(|v| v * v).sum::<f64>().sqrt();
    let (mut f, mut jac) = log_mean_z2_jacobian(samples, c);
    for _ in 0..50 {
        if norm(&f) < 1e-10 {
            return true;
        }
        let j = nalgebra::Matrix3::from_fn(|r, k| jac[r][k]);
        let Some(step) = j.lu().solve(&nalgebra::Vector3::new(-f[0], -f[1], -f[2])) else {
            return false;
        };
        let mut t = 1.0;
        let mut accepted = false;
        for _ in 0..40 {
            let r: [f64; 3] = std::array::from_fn(|g| c[g] + t * step[g]);
            let sum: f64 = r.iter().sum();
            if r.iter().all(|v| v.is_finite() && *v >= 0.0) && sum <= 1.0 {
                let trial = [r[0], r[1], r[2], 1.0 - sum];
                let (tf, tj) = log_mean_z2_jacobian(samples, &trial);
                if norm(&tf) < norm(&f) {
                    *c = trial;
                    (f, jac) = (tf, tj);
                    accepted = true;
                    break;
                }
            }
            t /= 2.0;
        }
        if !accepted {
            return false;
        }
    }
    norm(&f) < 1e-10
}

/// Pairwise coordinate descent of [`fit_share`] from `c`; returns the sweeps done.
fn descend(samples: &[ShareSample], c: &mut [f64; 4], objective: ShareObjective) -> usize {
    let mut value = share_objective(samples, c, objective);
    let mut sweeps = 0;
    while sweeps < 200 {
        sweeps += 1;
        let mut moved: f64 = 0.0;
        for i in 0..4 {
            for j in (i + 1)..4 {
                let total = c[i] + c[j];
                if total <= 0.0 {
                    continue;
                }
                let eval = |x: f64| {
                    let mut t = *c;
                    t[i] = x;
                    t[j] = total - x;
                    share_objective(samples, &t, objective)
                };
                let (x, v) = minimise_1d(total, eval);
                if v < value {
                    moved = moved.max((x - c[i]).abs());
                    c[i] = x;
                    c[j] = total - x;
                    value = v;
                }
            }
        }
        if moved <= 1e-9 {
            break;
        }
    }
    sweeps
}

/// Maximum Gauss-Newton iterations of [`fit_box_to_corners`].
const FIT_MAX_ITER: usize = 50;

/// Weighted least-squares fit of a box to 8 (noisy) corners, by Gauss-Newton from `init`:
/// minimises `sum_kj weights[k][j] (corners[k][j] - box.corners()[k][j])^2` over
/// `(x, y, z, h, w, l, ry)`. `weights` are per-component inverse variances (see
/// [`weights_from_scales`]); `corners` are in the order of [`crate::box3`], camera rect,
/// metres.
///
/// Stops when every step component is below `1e-12 (1 + |param|)` or after 50 iterations
/// (the problem is linear in everything but `ry`, so a few iterations suffice from a nearby
/// `init`). The returned `ry` is wrapped into (-pi, pi]. The corner labelling fixes the
/// heading: `init` must be on the right side (a `ry` off by pi would fit with negative
/// dimensions).
///
/// # Errors
/// [`CoreError::Invalid`] for non-finite corners, weights that are not finite and `>= 0`,
/// an invalid `init`, a singular normal matrix (e.g. too many zero weights) or an iterate that
/// stops being finite.
pub fn fit_box_to_corners(corners: &Corners, weights: &[[f64; 3]; 8], init: &Box3) -> Result<Box3> {
    check_box(init)?;
    if corners.iter().any(|c| !c.iter().all(|v| v.is_finite())) {
        return Err(CoreError::Invalid("box fit: corners must be finite".into()));
    }
    if weights.iter().flatten().any(|w| !w.is_finite() || *w < 0.0) {
        return Err(CoreError::Invalid(
            "box fit: weights must be finite and >= 0".into(),
        ));
    }
    let mut p = params_of(init);
    for _ in 0..FIT_MAX_ITER {
        let b = box_of(&p);
        let model = b.corners();
        let res: [[f64; 3]; 8] =
            std::array::from_fn(|k| std::array::from_fn(|j| corners[k][j] - model[k][j]));
        let (a, g) = normal_equations(&b, weights, Some(&res));
        let step = a
            .cholesky()
            .ok_or_else(|| CoreError::Invalid("box fit: J^T W J is singular".into()))?
            .solve(&g);
        if !step.iter().all(|v| v.is_finite()) {
            return Err(CoreError::Invalid("box fit: the iteration diverged".into()));
        }
        p += step;
        if step
            .iter()
            .zip(p.iter())
            .all(|(d, v)| d.abs() <= 1e-12 * (1.0 + v.abs()))
        {
            break;
        }
    }
    let mut out = box_of(&p);
    out.ry = wrap_angle(out.ry);
    Ok(out)
}

fn params_of(b: &Box3) -> SVector<f64, 7> {
    SVector::<f64, 7>::from([b.x, b.y, b.z, b.h, b.w, b.l, b.ry])
}

fn box_of(p: &SVector<f64, 7>) -> Box3 {
    Box3 {
        x: p[0],
        y: p[1],
        z: p[2],
        h: p[3],
        w: p[4],
        l: p[5],
        ry: p[6],
    }
}

/// Adds `noise[k][j]` to component `j` of corner `k` (a small helper for simulations).
pub fn perturb_corners(corners: &Corners, noise: &[[f64; 3]; 8]) -> Corners {
    std::array::from_fn(|k| corners[k] + Vec3::new(noise[k][0], noise[k][1], noise[k][2]))
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn car() -> Box3 {
        Box3::from_kitti(1.52, 1.63, 3.88, 3.2, 1.65, 18.0, 0.4)
    }

    /// Scales that grow with the corner's distance from the camera (far side ~3x the near
    /// side), y components smaller and z components larger, like a LiDAR detector's.
    fn car_scales(b: &Box3) -> CornerScales {
        let c = b.corners();
        let d = c.map(|p| p.norm());
        let (lo, hi) = d
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
                (lo.min(*v), hi.max(*v))
            });
        std::array::from_fn(|k| {
            let f = 0.06 * (1.0 + 2.0 * (d[k] - lo) / (hi - lo));
            [f, 0.5 * f, 1.4 * f]
        })
    }

    #[test]
    fn signs_match_box3_corners() {
        let b = car();
        for (k, p) in b.corners().iter().enumerate() {
            let (sx, top, sz) = CORNER_SIGNS[k];
            let local = b.to_local(p);
            assert_relative_eq!(
                local,
                Vec3::new(sx * b.l / 2.0, -top * b.h, sz * b.w / 2.0),
                epsilon = 1e-12
            );
        }
    }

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

    #[test]
    fn jacobian_matches_finite_differences() {
        let b = car();
        let j = corner_jacobian(&b);
        let p0 = params_of(&b);
        let h = 1e-6;
        for i in 0..7 {
            let mut pp = p0;
            let mut pm = p0;
            pp[i] += h;
            pm[i] -= h;
            let (cp, cm) = (box_of(&pp).corners(), box_of(&pm).corners());
            for k in 0..8 {
                for c in 0..3 {
                    let fd = (cp[k][c] - cm[k][c]) / (2.0 * h);
                    assert!(
                        (fd - j[(3 * k + c, i)]).abs() < 1e-8,
                        "d corner {k}.{c} / d {}: analytic {} vs fd {fd}",
                        PARAM_NAMES[i],
                        j[(3 * k + c, i)]
                    );
                }
            }
        }
    }

    #[test]
    fn wls_equals_dense_formula_and_is_symmetric() {
        let b = car();
        let scales = car_scales(&b);
        let Ok(cov) = wls(&b, &scales) else {
            panic!("wls failed");
        };
        let j = corner_jacobian(&b);
        let w = SMatrix::<f64, 24, 24>::from_diagonal(&SVector::<f64, 24>::from_fn(|r, _| {
            1.0 / laplace::variance(scales[r / 3][r % 3])
        }));
        let Some(dense) = (j.transpose() * w * j).try_inverse() else {
            panic!("singular");
        };
        assert_relative_eq!(cov, dense, max_relative = 1e-9);
        assert_relative_eq!(cov, cov.transpose(), epsilon = 1e-15);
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

    #[test]
    fn invalid_input_is_rejected() {
        let b = car();
        let mut s = car_scales(&b);
        s[3][1] = 0.0;
        assert!(pairs(&b, &s, MidpointRule::Correct).is_err());
        assert!(wls(&b, &s).is_err());
        s[3][1] = f64::NAN;
        assert!(wls(&b, &s).is_err());
        let good = car_scales(&b);
        let flat = Box3 { l: 0.0, ..b };
        assert!(wls(&flat, &good).is_err());
        assert!(pairs(&flat, &good, MidpointRule::Paper).is_err());
        let Ok(w) = weights_from_scales(&good) else {
            panic!("weights failed");
        };
        let mut c = b.corners();
        c[2].x = f64::INFINITY;
        assert!(fit_box_to_corners(&c, &w, &b).is_err());
        // All weights zero: singular.
        assert!(fit_box_to_corners(&b.corners(), &[[0.0; 3]; 8], &b).is_err());
        let mut wn = w;
        wn[0][0] = -1.0;
        assert!(fit_box_to_corners(&b.corners(), &wn, &b).is_err());
    }

    #[test]
    fn fit_recovers_an_exact_box_from_a_perturbed_start() {
        let b = car();
        let Ok(w) = weights_from_scales(&car_scales(&b)) else {
            panic!("weights failed");
        };
        let init = Box3 {
            x: b.x + 0.4,
            y: b.y - 0.2,
            z: b.z + 0.7,
            h: 1.2,
            w: 1.9,
            l: 3.2,
            ry: b.ry + 0.5,
        };
        let Ok(f) = fit_box_to_corners(&b.corners(), &w, &init) else {
            panic!("fit failed");
        };
        let (a, e) = (params_of(&b), params_of(&f));
        assert_relative_eq!(a, e, epsilon = 1e-10);
    }

    /// One Monte Carlo draw of the pairs estimator: each parameter's pair measurements fused
    /// with inverse-variance weights (the estimator whose variance `pairs` predicts).
    ///
    /// Dimensions are measured either as the projection of `c_i - c_j` on the predicted
    /// edge direction (`literal = false`: the linearisation of the distance at the predicted
    /// box, exactly what eq. 11 propagates) or as the literal distance `|c_i - c_j|`
    /// (`literal = true`), which the noise of the other components inflates at second order.
    fn pairs_estimate(c: &Corners, m: &PairMeasurements, truth: &Box3, literal: bool) -> [f64; 7] {
        fn fuse(vals: &[f64], vars: &[f64]) -> f64 {
            let wsum: f64 = vars.iter().map(|v| 1.0 / v).sum();
            vals.iter().zip(vars).map(|(x, v)| x / v).sum::<f64>() / wsum
        }
        let c0 = truth.corners();
        let mid = |pairs: &[(usize, usize)], k: usize| -> Vec<f64> {
            pairs
                .iter()
                .map(|(i, j)| (c[*i][k] + c[*j][k]) / 2.0)
                .collect()
        };
        let dist = |pairs: &[(usize, usize)]| -> Vec<f64> {
            pairs
                .iter()
                .map(|(i, j)| {
                    let d = c[*i] - c[*j];
                    if literal {
                        d.norm()
                    } else {
                        d.dot(&(c0[*i] - c0[*j]).normalize())
                    }
                })
                .collect()
        };
        // Yaw of edge front - back: direction (cos ry, -sin ry) in (x, z); deviation from the
        // truth, wrapped.
        let yaw: Vec<f64> = LENGTH_PAIRS
            .iter()
            .map(|(i, j)| {
                let d = c[*i] - c[*j];
                wrap_angle((-d.z).atan2(d.x) - truth.ry)
            })
            .collect();
        [
            fuse(&mid(&SPACE_DIAGONAL_PAIRS, 0), &m.x),
            fuse(&mid(&BOTTOM_DIAGONAL_PAIRS, 1), &m.y),
            fuse(&mid(&SPACE_DIAGONAL_PAIRS, 2), &m.z),
            fuse(&dist(&HEIGHT_PAIRS), &m.h),
            fuse(&dist(&WIDTH_PAIRS), &m.w),
            fuse(&dist(&LENGTH_PAIRS), &m.l),
            truth.ry + fuse(&yaw, &m.ry),
        ]
    }

    fn sample_variance(v: &[f64]) -> f64 {
        let n = v.len() as f64;
        let mean = v.iter().sum::<f64>() / n;
        v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)
    }

    /// Empirical / predicted variance ratios: rows of
    /// `[fit/wls, fit/pairsC, fit/pairsP, est/pairsC, est/pairsP, estL/pairsC]` (`est` with
    /// linearised dimension measurements, `estL` with literal distances).
    fn monte_carlo(draws: usize, seed: u64) -> [[f64; 6]; 7] {
        let b = car();
        let scales = car_scales(&b);
        let (Ok(cov), Ok(pc), Ok(pp), Ok(w)) = (
            wls(&b, &scales),
            pairs(&b, &scales, MidpointRule::Correct),
            pairs(&b, &scales, MidpointRule::Paper),
            weights_from_scales(&scales),
        ) else {
            panic!("recovery failed");
        };
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let truth = b.corners();
        let columns = || -> Vec<Vec<f64>> { (0..7).map(|_| Vec::with_capacity(draws)).collect() };
        let (mut fit, mut est, mut lit) = (columns(), columns(), columns());
        for _ in 0..draws {
            let noise: [[f64; 3]; 8] = std::array::from_fn(|k| {
                std::array::from_fn(|j| {
                    // Laplace(0, b) by inverse CDF of u in (0, 1).
                    let u: f64 = loop {
                        let u: f64 = rng.random();
                        if u > 0.0 {
                            break u;
                        }
                    };
                    laplace::quantile(u, 0.0, scales[k][j]).unwrap_or(f64::NAN)
                })
            });
            let c = perturb_corners(&truth, &noise);
            let Ok(f) = fit_box_to_corners(&c, &w, &b) else {
                panic!("fit failed");
            };
            let mut fp = params_of(&f);
            fp[6] = b.ry + wrap_angle(f.ry - b.ry);
            let ep = pairs_estimate(&c, &pc.measurements, &b, false);
            let lp = pairs_estimate(&c, &pc.measurements, &b, true);
            for i in 0..7 {
                fit[i].push(fp[i]);
                est[i].push(ep[i]);
                lit[i].push(lp[i]);
            }
        }
        let (wv, cv, paper) = (
            ParamVariances::from_covariance(&cov).to_array(),
            pc.variances.to_array(),
            pp.variances.to_array(),
        );
        println!(
            "Monte Carlo, {draws} draws (seed {seed}), box {b:?}\n\
             empirical / predicted variance; fit = WLS refit (fit_box_to_corners), \
             est = fused pairs estimator (linearised distances), \
             estL = same with literal distances |c_i - c_j|\n\
             param  var_wls      var_pairsC   var_pairsP   fit/wls  fit/pC  fit/pP  \
             est/pC  est/pP  estL/pC"
        );
        std::array::from_fn(|i| {
            let (vf, ve, vl) = (
                sample_variance(&fit[i]),
                sample_variance(&est[i]),
                sample_variance(&lit[i]),
            );
            let r = [
                vf / wv[i],
                vf / cv[i],
                vf / paper[i],
                ve / cv[i],
                ve / paper[i],
                vl / cv[i],
            ];
            println!(
                "{:<5}  {:<11.4e}  {:<11.4e}  {:<11.4e}  {:>7.3}  {:>6.3}  {:>6.3}  {:>6.3}  \
                 {:>6.3}  {:>7.3}",
                PARAM_NAMES[i], wv[i], cv[i], paper[i], r[0], r[1], r[2], r[3], r[4], r[5]
            );
            r
        })
    }

    /// `wls_tol` bounds |fit/wls - 1|, `pairs_tol` |est/pairsC - 1| (and the paper rule's
    /// factor 1/2 within `pairs_tol`).
    fn check_monte_carlo(r: &[[f64; 6]; 7], wls_tol: f64, pairs_tol: f64) {
        let tol = pairs_tol;
        for (i, row) in r.iter().enumerate() {
            let name = PARAM_NAMES[i];
            // The WLS covariance predicts the refit's variance.
            assert!(
                (row[0] - 1.0).abs() <= wls_tol,
                "{name}: fit/wls = {}",
                row[0]
            );
            // The correctly propagated pairs variance predicts the pairs estimator's variance.
            assert!(
                (row[3] - 1.0).abs() <= pairs_tol,
                "{name}: est/pairsC = {}",
                row[3]
            );
        }
        // Location (x, y, z): the paper's 1/2 rule overstates the variance by 2, for the
        // pairs estimator and (all the more) for the refit.
        for (i, row) in r.iter().enumerate().take(3) {
            let name = PARAM_NAMES[i];
            assert!(row[3].ln().abs() < row[4].ln().abs(), "{name}: {row:?}");
            assert!(row[1].ln().abs() < row[2].ln().abs(), "{name}: {row:?}");
            assert!(
                row[4] < 0.5 * (1.0 + tol),
                "{name}: est/pairsP = {}",
                row[4]
            );
        }
    }

    /// 4000 draws (seeded, so the figures are exact): the crate README's table, `wls` within
    /// 4 % of the refit's variance and `pairs` within 5 % of its estimator's.
    #[test]
    fn monte_carlo_matches_predictions() {
        let r = monte_carlo(4000, 2024);
        check_monte_carlo(&r, 0.04, 0.05);
    }

    /// 100 000 draws: both within 3 % (the sampling error of a variance ratio falls as
    /// 1/sqrt(draws)).
    #[test]
    fn monte_carlo_matches_predictions_many_draws() {
        let r = monte_carlo(100_000, 99);
        check_monte_carlo(&r, 0.03, 0.03);
    }

    /// Standard normal draw (Box-Muller), for the shared errors.
    fn normal_sample(rng: &mut ChaCha8Rng) -> f64 {
        let u1: f64 = loop {
            let u: f64 = rng.random();
            if u > 0.0 {
                break u;
            }
        };
        let u2: f64 = rng.random();
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }

    /// Laplace(0, b) by inverse CDF.
    fn laplace_sample(rng: &mut ChaCha8Rng, b: f64) -> f64 {
        let u: f64 = loop {
            let u: f64 = rng.random();
            if u > 0.0 {
                break u;
            }
        };
        laplace::quantile(u, 0.0, b).unwrap_or(f64::NAN)
    }

    /// The shares of the Monte Carlo with a shared component.
    const MC_SHARE: SharedShare = SharedShare {
        translation: 0.5,
        size: 0.2,
        yaw: 0.1,
    };

    /// Monte Carlo with a shared component: corners of the box perturbed by
    /// `d_theta ~ N(0, Sigma_theta)` (the [`correlated`] model's shared part, applied to the
    /// box exactly, not linearised), plus independent Laplace noise of variance
    /// `beta 2 b^2`. Rows per parameter:
    /// `[fit/correlated, fit/wls, est/pairsC, expected fit/wls, expected est/pairsC]`, with
    /// `fit` the WLS refit, `est` the fused pairs estimator, and the expected factors
    /// `C_pp / W_pp` and `(Sigma_theta,pp + beta P_pp) / P_pp` (the shared error passes
    /// through both estimators unchanged; their independent parts scale by `beta`).
    fn monte_carlo_shared(draws: usize, seed: u64) -> [[f64; 5]; 7] {
        let b = car();
        let scales = car_scales(&b);
        let (Ok(corr), Ok(cov), Ok(pc), Ok(w)) = (
            correlated(&b, &scales, &MC_SHARE),
            wls(&b, &scales),
            pairs(&b, &scales, MidpointRule::Correct),
            weights_from_scales(&scales),
        ) else {
            panic!("recovery failed");
        };
        let beta = MC_SHARE.independent();
        let p0 = params_of(&b);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let columns = || -> Vec<Vec<f64>> { (0..7).map(|_| Vec::with_capacity(draws)).collect() };
        let (mut fit, mut est) = (columns(), columns());
        for _ in 0..draws {
            let mut p = p0;
            for i in 0..7 {
                p[i] += corr.shared[i].sqrt() * normal_sample(&mut rng);
            }
            let truth = box_of(&p).corners();
            let noise: [[f64; 3]; 8] = std::array::from_fn(|k| {
                std::array::from_fn(|j| laplace_sample(&mut rng, scales[k][j] * beta.sqrt()))
            });
            let c = perturb_corners(&truth, &noise);
            let Ok(f) = fit_box_to_corners(&c, &w, &b) else {
                panic!("fit failed");
            };
            let mut fp = params_of(&f);
            fp[6] = b.ry + wrap_angle(f.ry - b.ry);
            let ep = pairs_estimate(&c, &pc.measurements, &b, false);
            for i in 0..7 {
                fit[i].push(fp[i]);
                est[i].push(ep[i]);
            }
        }
        let (cv, wv, pv) = (
            corr.variances().to_array(),
            ParamVariances::from_covariance(&cov).to_array(),
            pc.variances.to_array(),
        );
        println!(
            "Monte Carlo with a shared component, {draws} draws (seed {seed}), shares \
             {MC_SHARE:?}, box {b:?}\nempirical / predicted variance; fit = WLS refit, est = \
             fused pairs estimator; expected = the factor by which wls / pairs fall short\n\
             param  var_corr     var_wls      var_pairsC   fit/corr  fit/wls  expect  \
             est/pC  expect"
        );
        std::array::from_fn(|i| {
            let (vf, ve) = (sample_variance(&fit[i]), sample_variance(&est[i]));
            let r = [
                vf / cv[i],
                vf / wv[i],
                ve / pv[i],
                cv[i] / wv[i],
                (corr.shared[i] + beta * pv[i]) / pv[i],
            ];
            println!(
                "{:<5}  {:<11.4e}  {:<11.4e}  {:<11.4e}  {:>8.3}  {:>7.3}  {:>6.3}  {:>6.3}  \
                 {:>6.3}",
                PARAM_NAMES[i], cv[i], wv[i], pv[i], r[0], r[1], r[3], r[2], r[4]
            );
            r
        })
    }

    fn check_monte_carlo_shared(r: &[[f64; 5]; 7], tol: f64) {
        for (i, row) in r.iter().enumerate() {
            let name = PARAM_NAMES[i];
            // The correlation-aware recovery predicts the refit's variance.
            assert!(
                (row[0] - 1.0).abs() < tol,
                "{name}: fit/correlated = {}",
                row[0]
            );
            // wls and pairs fall short by the expected factors.
            assert!(
                (row[1] / row[3] - 1.0).abs() < tol,
                "{name}: fit/wls = {}, expected {}",
                row[1],
                row[3]
            );
            assert!(
                (row[2] / row[4] - 1.0).abs() < tol,
                "{name}: est/pairs = {}, expected {}",
                row[2],
                row[4]
            );
        }
        // The shortfall is large where the issue measured it: both are over-confident by more
        // than 2x on the translation (the expected factors, analytic, seed-independent).
        for i in 0..3 {
            let row = &r[i];
            assert!(row[3] > 2.0 && row[4] > 2.0, "{}: {row:?}", PARAM_NAMES[i]);
        }
    }

    #[test]
    fn monte_carlo_shared_errors_10k_draws() {
        let r = monte_carlo_shared(10_000, 4242);
        check_monte_carlo_shared(&r, 0.05);
    }

    /// The same with 100 000 draws (run with `--ignored --nocapture` for the table).
    #[test]
    #[ignore = "slow (100k refits); the 10k-draw version runs by default: \
                cargo test -p cu-core --lib monte_carlo_shared -- --ignored --nocapture"]
    fn monte_carlo_shared_errors_100k_draws_ignored() {
        let r = monte_carlo_shared(100_000, 77);
        check_monte_carlo_shared(&r, 0.05);
    }

    #[test]
    fn correlated_with_no_share_is_wls_and_full_share_is_the_nnls() {
        let b = car();
        let scales = car_scales(&b);
        let (Ok(c0), Ok(w)) = (
            correlated(&b, &scales, &SharedShare::INDEPENDENT),
            wls(&b, &scales),
        ) else {
            panic!("recovery failed");
        };
        assert_relative_eq!(c0.covariance, w, max_relative = 1e-12);
        // Translation alone: the mean corner variance per axis (up to the ridge shrink).
        let Ok(ct) = correlated(
            &b,
            &scales,
            &SharedShare::new(1.0, 0.0, 0.0).unwrap_or(MC_SHARE),
        ) else {
            panic!("recovery failed");
        };
        for j in 0..3 {
            let mean = scales.iter().map(|s| laplace::variance(s[j])).sum::<f64>() / 8.0;
            assert_relative_eq!(
                ct.covariance[(j, j)],
                mean / (1.0 + NNLS_RIDGE),
                max_relative = 1e-9
            );
            assert_relative_eq!(ct.shared[j], ct.covariance[(j, j)]);
        }
        // beta = 0: nothing but the (diagonal) shared part; a parameter it gives no
        // variance (h: the size group's share is 0) keeps its wls variance.
        assert_relative_eq!(ct.covariance[(0, 2)], 0.0);
        assert_eq!(ct.covariance[(3, 3)], w[(3, 3)]);
        assert_eq!(ct.covariance[(3, 4)], 0.0);
        // Linear in the shares.
        let Ok(basis) = share_basis(&b, &scales) else {
            panic!("basis failed");
        };
        let Ok(cm) = correlated(&b, &scales, &MC_SHARE) else {
            panic!("recovery failed");
        };
        assert_relative_eq!(
            basis.covariance(&MC_SHARE),
            cm.covariance,
            max_relative = 1e-12
        );
        let d = basis.variances(&MC_SHARE);
        for p in 0..7 {
            assert_relative_eq!(d[p], cm.covariance[(p, p)], max_relative = 1e-12);
            assert!(basis.full_share[p] > 0.0, "{}", PARAM_NAMES[p]);
        }
        // Above wls on the translation for these shares (S_p / W_pp is about 8 there; for h
        // it is about 2, so shares that shrink the independent part can go below wls).
        for p in 0..3 {
            assert!(cm.covariance[(p, p)] > w[(p, p)], "{}", PARAM_NAMES[p]);
        }
    }

    /// The NNLS at the collinear heading (45 deg, w and l columns equal) splits evenly and is
    /// continuous around it.
    #[test]
    fn share_basis_is_continuous_at_45_degrees() {
        let at = |ry: f64| {
            let b = Box3 { ry, ..car() };
            let Ok(basis) = share_basis(&b, &car_scales(&car())) else {
                panic!("basis failed");
            };
            basis.full_share
        };
        let q = std::f64::consts::FRAC_PI_4;
        let (lo, mid, hi) = (at(q - 1e-6), at(q), at(q + 1e-6));
        for p in 0..7 {
            for v in [&lo, &hi] {
                assert!(
                    (v[p] - mid[p]).abs() <= 1e-3 * mid[p],
                    "{}: {v:?} {mid:?}",
                    PARAM_NAMES[p]
                );
            }
        }
        // At 45 deg exactly, w and l get the same full-share variance.
        assert_relative_eq!(mid[4], mid[5], max_relative = 1e-9);
    }

    #[test]
    fn shares_are_validated() {
        assert!(SharedShare::new(0.5, 0.5, 0.1).is_err());
        assert!(SharedShare::new(-0.1, 0.5, 0.1).is_err());
        assert!(SharedShare::new(f64::NAN, 0.0, 0.0).is_err());
        assert!(SharedShare::new(0.6, 0.3, 0.1).is_ok());
        let b = car();
        let bad = SharedShare {
            translation: 2.0,
            size: 0.0,
            yaw: 0.0,
        };
        assert!(correlated(&b, &car_scales(&b), &bad).is_err());
        assert!(fit_share(&[], ShareObjective::MeanZ2).is_err());
        assert!(ShareSample::new(&b, &car_scales(&b), [f64::NAN; 7]).is_err());
    }

    /// Errors drawn with the variances of known shares: the fit recovers the shares and
    /// mean z^2 = 1 per group; deterministic.
    #[test]
    fn fit_share_recovers_known_shares() {
        let truth = SharedShare {
            translation: 0.55,
            size: 0.25,
            yaw: 0.1,
        };
        let mut rng = ChaCha8Rng::seed_from_u64(31);
        let samples: Vec<ShareSample> = (0..2000)
            .map(|_| {
                let b = Box3::from_kitti(
                    rng.random_range(1.3..1.8),
                    rng.random_range(1.5..1.9),
                    rng.random_range(3.4..4.6),
                    rng.random_range(-15.0..15.0),
                    rng.random_range(1.0..2.0),
                    rng.random_range(5.0..50.0),
                    rng.random_range(-3.1..3.1),
                );
                let base = rng.random_range(0.03..0.3);
                let scales: CornerScales = std::array::from_fn(|_| {
                    std::array::from_fn(|_| base * rng.random_range(0.6..1.6))
                });
                let Ok(basis) = share_basis(&b, &scales) else {
                    panic!("basis failed");
                };
                let v = basis.variances(&truth);
                let errors = std::array::from_fn(|p| v[p].sqrt() * normal_sample(&mut rng));
                ShareSample { basis, errors }
            })
            .collect();
        for objective in [ShareObjective::MeanZ2, ShareObjective::Likelihood] {
            let Ok(f) = fit_share(&samples, objective) else {
                panic!("fit failed");
            };
            println!("{objective:?}: {f:?}");
            let (got, want) = (f.share.to_array(), truth.to_array());
            for g in 0..3 {
                assert!(
                    (got[g] - want[g]).abs() < 0.05,
                    "{objective:?} {}: {} vs {}",
                    GROUP_NAMES[g],
                    got[g],
                    want[g]
                );
                assert!(
                    (f.mean_z2[g] - 1.0).abs() < 0.1,
                    "{objective:?}: {:?}",
                    f.mean_z2
                );
            }
            let Ok(again) = fit_share(&samples, objective) else {
                panic!("fit failed");
            };
            assert_eq!(f, again);
        }
    }

    #[test]
    fn a_parameter_without_shared_or_independent_variance_keeps_its_wls_variance() {
        let b = Box3::from_kitti(1.5, 1.6, 3.9, 2.0, 1.6, 20.0, 0.3);
        let scales: CornerScales = std::array::from_fn(|k| [0.1 + 0.01 * k as f64, 0.05, 0.2]);
        let mut basis = share_basis(&b, &scales).unwrap();
        basis.full_share[5] = 0.0; // l: the size group explains none of it
        let share = SharedShare {
            translation: 0.4,
            size: 0.4,
            yaw: 0.2,
        }; // beta = 0
        let c = basis.covariance(&share);
        let v = basis.variances(&share);
        assert!(basis.wls[(5, 5)] > 0.0);
        assert_eq!(c[(5, 5)], basis.wls[(5, 5)]);
        assert_eq!(v[5], basis.wls[(5, 5)]);
        for p in 0..7 {
            assert!(c[(p, p)] > 0.0 && v[p] > 0.0, "{p}");
            assert_eq!(c[(p, p)], v[p]);
        }
    }
}
