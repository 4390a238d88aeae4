//! The paper's per-box statistics of the corner uncertainties (Section IV-B, eq. 5-8):
//! KLD-UD (uncertainty vs. point-cloud distribution) and KLD-R (uncertainty vs. cuboid
//! geometry around the most confident corner).
//!
//! Inputs: the box's 8 corners (order of [`crate::box3`], camera rect, metres), the box's
//! points (camera rect, metres; the caller selects them, e.g. with [`crate::points`]) and the
//! [`CornerScales`] `b` (metres; variance of a component `2 b^2`).
//!
//! # Conventions and decisions
//!
//! - **Corner variance** `sigma_ens,k^2 = sum_j 2 b_kj^2` ([`corner_variances`]), the paper's
//!   "ensemble variance ... summing up the variance of their own three components".
//! - **KLD-UD uses the variance, not its square root.** Eq. 6 normalises "`sigma_ens,k`", but
//!   the text defines the ensemble *variance* and the figures quote corner variances (1.5 to
//!   1.7), so `U(k) = sigma_ens,k^2 / sum_i sigma_ens,i^2`.
//! - **KLD-R** follows eq. 8 literally: `sigma_k = sqrt(sigma_k^2 - sigma_m^2)` (a standard
//!   deviation of the variance *excess* over the least-uncertain corner `m`) against the
//!   distances `||c_k - c_m||`; both normalised to sum 1.
//! - **Direction**: "the KLD of `U` to/from `D`" is `KL(D || U) = sum_k D(k) ln(D(k) / U(k))`
//!   with the point/geometry distribution as the reference (Section IV-B: "the information loss
//!   when `U(k)` is used to approximate `D(k)`"). KLD-R is the same with `R_d` in place of `D`
//!   and `R_sigma` in place of `U`: `sum_k R_d(k) ln(R_d(k) / R_sigma(k))`. Natural log (nats).
//! - Terms with reference probability 0 contribute 0 (`0 ln 0 = 0`); this is always the case
//!   for `k = m` in KLD-R, where both `R_d(m)` and `R_sigma(m)` are 0.
//! - A zero in the approximating distribution where the reference is positive (a corner whose
//!   variance ties the minimum in KLD-R, or a zero scale) would make the KLD infinite; it is
//!   floored at [`KldTolerances::eps`] instead, giving a large finite value.
//! - When a statistic is not defined the result is [`KldValue::Undefined`] with the reason
//!   (no points, all variances equal, ...), never NaN. Invalid input is an error:
//!   [`CoreError::NonFinite`] for a non-finite corner or point, [`CoreError::InvalidScale`]
//!   for a non-finite or negative scale, [`CoreError::OutOfRange`] for an `eps` outside
//!   (0, 1).

use crate::box3::{Corners, Vec3};
use crate::error::{CoreError, Result};
use crate::laplace::{self, CornerScales};
use serde::{Deserialize, Serialize};

/// Numerical tolerances of the KLD statistics.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct KldTolerances {
    /// Floor for a probability of the approximating distribution (`U` or `R_sigma`) where the
    /// reference is positive; also the relative threshold below which the variance excesses of
    /// KLD-R count as all zero (`sum_k sigma_k^2 - sigma_m^2 <= eps * sum_k sigma_k^2`).
    /// Default `1e-12`.
    pub eps: f64,
}

impl Default for KldTolerances {
    fn default() -> Self {
        Self { eps: 1e-12 }
    }
}

/// Why a statistic is undefined for a box.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum KldUndefined {
    /// KLD-UD of a box without points (`N = 0` in eq. 5).
    NoPoints,
    /// All corner variances are 0 (so `U` cannot be normalised).
    ZeroVariances,
    /// KLD-R: all corner variances are equal (within `eps`), so every `sigma_k` is 0 and
    /// `R_sigma` cannot be normalised.
    EqualVariances,
    /// The distances sum to 0 (every point on every corner, or a degenerate box), so the
    /// reference distribution cannot be normalised.
    ZeroDistances,
}

/// The value of a KLD statistic: nats `>= 0`, or the reason it is undefined.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum KldValue {
    /// The KLD, nats, finite and `>= 0`.
    Value(f64),
    /// Not defined for this box.
    Undefined(KldUndefined),
}

impl KldValue {
    /// The value, if defined.
    pub fn value(&self) -> Option<f64> {
        match self {
            Self::Value(v) => Some(*v),
            Self::Undefined(_) => None,
        }
    }
}

/// The per-corner variances `sigma_ens,k^2 = sum_j 2 b_kj^2`, square metres.
pub fn corner_variances(scales: &CornerScales) -> [f64; 8] {
    scales.map(|s| s.iter().map(|b| laplace::variance(*b)).sum())
}

/// The index of the least-uncertain corner, `argmin_k sigma_ens,k^2` (the reference corner `m`
/// of KLD-R); ties go to the lowest index. Uses `total_cmp` (a NaN sorts last).
pub fn least_uncertain_corner(scales: &CornerScales) -> usize {
    argmin(&corner_variances(scales))
}

fn argmin(v: &[f64; 8]) -> usize {
    (0..8)
        .min_by(|a, b| v[*a].total_cmp(&v[*b]).then(a.cmp(b)))
        .unwrap_or(0)
}

/// The mean Euclidean distance `d_k = (1/N) sum_i ||c_k - p_i||` of each corner to the points
/// (eq. 5), metres; `None` when there are no points.
pub fn mean_corner_distances(corners: &Corners, points: &[Vec3]) -> Option<[f64; 8]> {
    if points.is_empty() {
        return None;
    }
    let n = points.len() as f64;
    Some(corners.map(|c| points.iter().map(|p| (c - p).norm()).sum::<f64>() / n))
}

/// The corner with the smallest mean distance `d_k` to the points (the corner on the densest
/// side of the point cloud); ties go to the lowest index; `None` when there are no points.
pub fn nearest_corner_to_points(corners: &Corners, points: &[Vec3]) -> Option<usize> {
    mean_corner_distances(corners, points).map(|d| argmin(&d))
}

/// `v / sum(v)`, or `None` if the sum is not positive and finite.
pub fn normalize(v: &[f64; 8]) -> Option<[f64; 8]> {
    let s: f64 = v.iter().sum();
    (s > 0.0 && s.is_finite()).then(|| v.map(|x| x / s))
}

/// `KL(p || q) = sum_k p_k ln(p_k / q_k)` of two distributions on the 8 corners, nats.
/// Terms with `p_k = 0` are 0; `q_k` is floored at `eps` (so the result is finite when
/// `eps > 0`). Inputs are expected normalised; the result is clamped at 0 against rounding.
pub fn kl_divergence(p: &[f64; 8], q: &[f64; 8], eps: f64) -> f64 {
    let s: f64 = p
        .iter()
        .zip(q)
        .filter(|(pk, _)| **pk > 0.0)
        .map(|(pk, qk)| pk * (pk / qk.max(eps)).ln())
        .sum();
    s.max(0.0)
}

fn check_inputs(corners: &Corners, scales: &CornerScales, points: &[Vec3]) -> Result<()> {
    let named = corners
        .iter()
        .enumerate()
        .map(|(k, c)| ("corner", k, c))
        .chain(points.iter().enumerate().map(|(i, p)| ("point", i, p)));
    for (kind, i, p) in named {
        if let Some(j) = p.iter().position(|v| !v.is_finite()) {
            return Err(CoreError::NonFinite {
                what: format!("KLD: {kind} {i} component {j}"),
                value: p[j],
            });
        }
    }
    for (k, s) in scales.iter().enumerate() {
        if let Some(j) = s.iter().position(|b| !b.is_finite() || *b < 0.0) {
            return Err(CoreError::InvalidScale {
                corner: k,
                axis: j,
                expected: "finite and >= 0",
                value: s[j],
            });
        }
    }
    Ok(())
}

fn check_eps(tol: &KldTolerances) -> Result<()> {
    if tol.eps > 0.0 && tol.eps < 1.0 {
        Ok(())
    } else {
        Err(CoreError::OutOfRange {
            what: "KLD: eps".into(),
            expected: "in (0, 1)",
            value: tol.eps,
        })
    }
}

/// KLD-UD (eq. 5-7): `sum_k D(k) ln(D(k) / U(k))` with `D` the normalised mean corner-point
/// distances `d_k` and `U` the normalised corner variances `sigma_ens,k^2` (see the
/// [module docs](self) for variance vs. std and the direction). Low values: the corners far
/// from the points are the uncertain ones.
///
/// `Undefined(NoPoints)` for an empty `points`, `Undefined(ZeroVariances)` when every scale
/// is 0, `Undefined(ZeroDistances)` when every `d_k` is 0.
///
/// ```
/// use cu_core::kld::{KldTolerances, KldUndefined, KldValue, kld_ud, mean_corner_distances};
/// use cu_core::{Box3, CoreError, CornerScales, Vec3};
///
/// let b = Box3::from_kitti(1.5, 1.6, 4.0, 2.0, 1.7, 15.0, 0.3);
/// let c = b.corners();
/// // Points on the front face, so that the rear corners are far from them.
/// let points: Vec<Vec3> = [0, 1, 4, 5].iter().map(|&k| c[k] * 0.9 + b.center() * 0.1).collect();
/// let tol = KldTolerances::default();
/// // Corner variances proportional to the mean distances (sum_j 2 b^2 = d_k): U = D, KLD 0.
/// let d = mean_corner_distances(&c, &points).ok_or("no points")?;
/// let matched: CornerScales = d.map(|dk| [(dk / 6.0).sqrt(); 3]);
/// let v = kld_ud(&c, &points, &matched, &tol)?.value().ok_or("undefined")?;
/// assert!(v.abs() < 1e-12);
/// // Equal scales do not follow the points: a positive KLD.
/// let equal = kld_ud(&c, &points, &[[0.1; 3]; 8], &tol)?.value().ok_or("undefined")?;
/// assert!(equal > 0.01);
/// // Without points the statistic is undefined (not NaN).
/// assert_eq!(
///     kld_ud(&c, &[], &matched, &tol)?,
///     KldValue::Undefined(KldUndefined::NoPoints)
/// );
/// // A negative scale is an error naming the corner and component.
/// let mut bad = matched;
/// bad[6][2] = -0.1;
/// assert!(matches!(
///     kld_ud(&c, &points, &bad, &tol),
///     Err(CoreError::InvalidScale { corner: 6, axis: 2, .. })
/// ));
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
///
/// # Errors
/// [`CoreError::NonFinite`] for a non-finite corner or point, [`CoreError::InvalidScale`] for
/// a non-finite or negative scale, [`CoreError::OutOfRange`] for an `eps` outside (0, 1).
pub fn kld_ud(
    corners: &Corners,
    points: &[Vec3],
    scales: &CornerScales,
    tol: &KldTolerances,
) -> Result<KldValue> {
    check_inputs(corners, scales, points)?;
    check_eps(tol)?;
    let Some(d) = mean_corner_distances(corners, points) else {
        return Ok(KldValue::Undefined(KldUndefined::NoPoints));
    };
    let Some(d) = normalize(&d) else {
        return Ok(KldValue::Undefined(KldUndefined::ZeroDistances));
    };
    let Some(u) = normalize(&corner_variances(scales)) else {
        return Ok(KldValue::Undefined(KldUndefined::ZeroVariances));
    };
    Ok(KldValue::Value(kl_divergence(&d, &u, tol.eps)))
}

/// KLD-R (eq. 8): with `m` the [least-uncertain corner](least_uncertain_corner),
/// `R_sigma(k) ∝ sqrt(sigma_k^2 - sigma_m^2)` and `R_d(k) ∝ ||c_k - c_m||`, the value is
/// `sum_k R_d(k) ln(R_d(k) / R_sigma(k))` (the term `k = m` is 0; a corner tying the minimum
/// variance gets `R_sigma` floored at `eps`). Low values: the uncertainty grows with the
/// distance from a confident corner, as a small pose error around it would.
///
/// `Undefined(EqualVariances)` when the variance excesses are all (relatively, `eps`) zero,
/// `Undefined(ZeroDistances)` for a degenerate box whose corners all coincide.
///
/// ```
/// use cu_core::kld::{KldTolerances, KldUndefined, KldValue, kld_r, least_uncertain_corner};
/// use cu_core::{Box3, CornerScales};
///
/// let b = Box3::from_kitti(1.5, 1.6, 4.0, 2.0, 1.7, 15.0, 0.3);
/// let c = b.corners();
/// let tol = KldTolerances::default();
/// // Scales whose variance excess over corner 0 grows as the square of the distance from
/// // it (sigma_k = sqrt(excess) ∝ distance): R_sigma = R_d, KLD-R 0.
/// let s: CornerScales = std::array::from_fn(|k| {
///     let d2 = (c[k] - c[0]).norm_squared();
///     [((0.01 + d2) / 6.0).sqrt(); 3]
/// });
/// assert_eq!(least_uncertain_corner(&s), 0);
/// let v = kld_r(&c, &s, &tol)?.value().ok_or("undefined")?;
/// assert!(v.abs() < 1e-12);
/// // All corners equally uncertain: no confident corner to measure from.
/// assert_eq!(
///     kld_r(&c, &[[0.2; 3]; 8], &tol)?,
///     KldValue::Undefined(KldUndefined::EqualVariances)
/// );
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
///
/// # Errors
/// [`CoreError::NonFinite`] for a non-finite corner, [`CoreError::InvalidScale`] for a
/// non-finite or negative scale, [`CoreError::OutOfRange`] for an `eps` outside (0, 1).
pub fn kld_r(corners: &Corners, scales: &CornerScales, tol: &KldTolerances) -> Result<KldValue> {
    check_inputs(corners, scales, &[])?;
    check_eps(tol)?;
    let var = corner_variances(scales);
    let m = argmin(&var);
    let excess = var.map(|v| (v - var[m]).max(0.0));
    let total: f64 = var.iter().sum();
    if excess.iter().sum::<f64>() <= tol.eps * total {
        return Ok(KldValue::Undefined(KldUndefined::EqualVariances));
    }
    let Some(r_sigma) = normalize(&excess.map(f64::sqrt)) else {
        return Ok(KldValue::Undefined(KldUndefined::EqualVariances));
    };
    let Some(r_d) = normalize(&corners.map(|c| (c - corners[m]).norm())) else {
        return Ok(KldValue::Undefined(KldUndefined::ZeroDistances));
    };
    Ok(KldValue::Value(kl_divergence(&r_d, &r_sigma, tol.eps)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::box3::Box3;
    use approx::assert_relative_eq;

    fn car() -> Box3 {
        Box3::from_kitti(1.5, 1.6, 4.0, 2.0, 1.7, 15.0, 0.3)
    }

    /// Points on the face of corners 0, 1, 4, 5 (the front face, local x = +l/2).
    fn front_face_points(b: &Box3) -> Vec<Vec3> {
        let r = crate::box3::rot_y(b.ry);
        let mut pts = Vec::new();
        for i in 0..5 {
            for j in 0..5 {
                let local = Vec3::new(
                    b.l / 2.0 - 0.05,
                    -b.h * (0.1 + 0.2 * i as f64),
                    b.w * (-0.4 + 0.2 * j as f64),
                );
                pts.push(r * local + b.location());
            }
        }
        pts
    }

    /// Scales small on the front face (corners 0, 1, 4, 5) and large elsewhere, or reversed.
    fn scales(front_small: bool) -> CornerScales {
        std::array::from_fn(|k| {
            let front = matches!(k, 0 | 1 | 4 | 5);
            [if front == front_small { 0.05 } else { 0.3 }; 3]
        })
    }

    fn value(v: Result<KldValue>) -> f64 {
        match v {
            Ok(KldValue::Value(x)) => x,
            other => panic!("expected a value, got {other:?}"),
        }
    }

    #[test]
    fn corner_variances_and_argmin() {
        let mut s = [[0.1, 0.2, 0.3]; 8];
        s[5] = [0.05, 0.05, 0.05];
        let v = corner_variances(&s);
        assert_relative_eq!(v[0], 2.0 * (0.01 + 0.04 + 0.09), epsilon = 1e-15);
        assert_relative_eq!(v[5], 6.0 * 0.0025, epsilon = 1e-15);
        assert_eq!(least_uncertain_corner(&s), 5);
        // Ties: lowest index.
        assert_eq!(least_uncertain_corner(&[[0.1; 3]; 8]), 0);
    }

    #[test]
    fn nearest_corner() {
        let b = car();
        let c = b.corners();
        let pts = vec![c[6] + Vec3::new(0.01, 0.0, 0.0), c[6]];
        assert_eq!(nearest_corner_to_points(&c, &pts), Some(6));
        assert_eq!(nearest_corner_to_points(&c, &[]), None);
        let Some(d) = mean_corner_distances(&c, &pts) else {
            panic!("no distances");
        };
        assert_relative_eq!(d[6], 0.005, epsilon = 1e-15);
    }

    #[test]
    fn kl_divergence_hand_values() {
        let u = [0.125; 8];
        assert_relative_eq!(kl_divergence(&u, &u, 1e-12), 0.0);
        // Point mass against uniform: ln 8.
        let mut p = [0.0; 8];
        p[3] = 1.0;
        assert_relative_eq!(kl_divergence(&p, &u, 1e-12), 8f64.ln(), epsilon = 1e-15);
        // q zero where p is positive: floored, finite.
        let v = kl_divergence(&u, &p, 1e-12);
        assert!(v.is_finite() && v > 10.0);
        // Two-point hand value: 0.5 ln(0.5/0.25) + 0.5 ln(0.5/0.75).
        let mut a = [0.0; 8];
        let mut q = [0.0; 8];
        a[0] = 0.5;
        a[1] = 0.5;
        q[0] = 0.25;
        q[1] = 0.75;
        assert_relative_eq!(
            kl_divergence(&a, &q, 1e-12),
            0.5 * 2f64.ln() + 0.5 * (2.0f64 / 3.0).ln(),
            epsilon = 1e-15
        );
    }

    #[test]
    fn kld_ud_low_when_points_are_on_the_confident_side() {
        let b = car();
        let (c, pts, tol) = (b.corners(), front_face_points(&b), KldTolerances::default());
        let good = value(kld_ud(&c, &pts, &scales(true), &tol));
        let bad = value(kld_ud(&c, &pts, &scales(false), &tol));
        assert!(good >= 0.0 && bad >= 0.0);
        assert!(good < bad, "good {good} vs reversed {bad}");
        assert!(bad > 0.1, "reversed {bad}");
    }

    #[test]
    fn kld_ud_is_zero_when_variances_are_proportional_to_distances() {
        let b = car();
        let (c, pts) = (b.corners(), front_face_points(&b));
        let Some(d) = mean_corner_distances(&c, &pts) else {
            panic!("no distances");
        };
        // Variance 3 * 2 b^2 = 0.7 d  <=>  b = sqrt(0.7 d / 6).
        let s: CornerScales = d.map(|dk| [(0.7 * dk / 6.0).sqrt(); 3]);
        let v = value(kld_ud(&c, &pts, &s, &KldTolerances::default()));
        assert!(v.abs() < 1e-14, "{v}");
    }

    #[test]
    fn kld_ud_undefined_and_invalid_cases() {
        let b = car();
        let c = b.corners();
        let tol = KldTolerances::default();
        assert_eq!(
            kld_ud(&c, &[], &scales(true), &tol).ok(),
            Some(KldValue::Undefined(KldUndefined::NoPoints))
        );
        let pts = front_face_points(&b);
        assert_eq!(
            kld_ud(&c, &pts, &[[0.0; 3]; 8], &tol).ok(),
            Some(KldValue::Undefined(KldUndefined::ZeroVariances))
        );
        // A zero scale on one corner: floored, finite.
        let mut s = scales(true);
        s[2] = [0.0; 3];
        assert!(value(kld_ud(&c, &pts, &s, &tol)).is_finite());
        let mut bad = pts.clone();
        bad[0].y = f64::NAN;
        let e = kld_ud(&c, &bad, &s, &tol);
        assert!(
            matches!(&e, Err(CoreError::NonFinite { what, .. }) if what == "KLD: point 0 component 1"),
            "{e:?}"
        );
        s[1][1] = -0.1;
        assert!(matches!(
            kld_ud(&c, &pts, &s, &tol),
            Err(CoreError::InvalidScale { corner: 1, axis: 1, value, .. }) if value == -0.1
        ));
        assert!(matches!(
            kld_ud(&c, &pts, &scales(true), &KldTolerances { eps: 0.0 }),
            Err(CoreError::OutOfRange { value, .. }) if value == 0.0
        ));
        assert_eq!(KldValue::Undefined(KldUndefined::NoPoints).value(), None);
        assert_eq!(KldValue::Value(0.5).value(), Some(0.5));
    }

    #[test]
    fn kld_r_zero_when_uncertainty_grows_with_distance_from_the_confident_corner() {
        let b = car();
        let c = b.corners();
        let m = 1;
        // var_k = var_m + (0.1 ||c_k - c_m||)^2  =>  sigma_k ∝ ||c_k - c_m||.
        let base = 0.02;
        let s: CornerScales = std::array::from_fn(|k| {
            let var = base + (0.1 * (c[k] - c[m]).norm()).powi(2);
            [(var / 6.0).sqrt(); 3]
        });
        assert_eq!(least_uncertain_corner(&s), m);
        let v = value(kld_r(&c, &s, &KldTolerances::default()));
        assert!(v.abs() < 1e-12, "{v}");
        // Uncertainty growing *towards* the confident corner's neighbours instead: higher.
        let s2: CornerScales = std::array::from_fn(|k| {
            let d = (c[k] - c[m]).norm();
            let var = if k == m {
                base
            } else {
                base + (0.1 * (6.0 - d)).powi(2)
            };
            [(var / 6.0).sqrt(); 3]
        });
        let v2 = value(kld_r(&c, &s2, &KldTolerances::default()));
        assert!(v2 > 0.05, "{v2}");
    }

    #[test]
    fn kld_r_edge_cases() {
        let b = car();
        let c = b.corners();
        let tol = KldTolerances::default();
        assert_eq!(
            kld_r(&c, &[[0.2; 3]; 8], &tol).ok(),
            Some(KldValue::Undefined(KldUndefined::EqualVariances))
        );
        assert_eq!(
            kld_r(&c, &[[0.0; 3]; 8], &tol).ok(),
            Some(KldValue::Undefined(KldUndefined::EqualVariances))
        );
        // A confident edge (corners 0 and 1 tie): corner 1's R_sigma is floored, finite, large.
        let mut s = [[0.3; 3]; 8];
        s[0] = [0.05; 3];
        s[1] = [0.05; 3];
        let v = value(kld_r(&c, &s, &tol));
        assert!(v.is_finite() && v > 1.0, "{v}");
        // Degenerate box: all corners equal.
        let p = Vec3::new(1.0, 2.0, 3.0);
        s[1] = [0.1; 3];
        assert_eq!(
            kld_r(&[p; 8], &s, &tol).ok(),
            Some(KldValue::Undefined(KldUndefined::ZeroDistances))
        );
        let mut cn = c;
        cn[4].z = f64::INFINITY;
        let e = kld_r(&cn, &s, &tol);
        assert!(
            matches!(&e, Err(CoreError::NonFinite { what, .. }) if what == "KLD: corner 4 component 2"),
            "{e:?}"
        );
        let mut sn = s;
        sn[7][2] = f64::NAN;
        assert!(matches!(
            kld_r(&c, &sn, &tol),
            Err(CoreError::InvalidScale {
                corner: 7,
                axis: 2,
                ..
            })
        ));
    }

    #[test]
    fn klds_are_non_negative_on_varied_inputs() {
        let b = car();
        let c = b.corners();
        let pts = front_face_points(&b);
        let tol = KldTolerances::default();
        for seed in 0..50u64 {
            // A cheap deterministic pseudo-random scale pattern.
            let s: CornerScales = std::array::from_fn(|k| {
                std::array::from_fn(|j| {
                    let x = ((seed * 31 + k as u64 * 7 + j as u64 * 3) % 17) as f64;
                    0.02 + 0.02 * x
                })
            });
            assert!(value(kld_ud(&c, &pts, &s, &tol)) >= 0.0);
            if let Ok(KldValue::Value(v)) = kld_r(&c, &s, &tol) {
                assert!(v >= 0.0 && v.is_finite());
            }
        }
    }
}
