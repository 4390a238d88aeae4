//! The weighted least-squares view of the 24 corner components: the analytic corner
//! Jacobian ([`corner_jacobian`](crate::recovery::corner_jacobian)), the covariance `(J^T W J)^-1` of the fit ([`wls`]) and the
//! Gauss-Newton fit of a box to noisy corners ([`fit_box_to_corners`]).

use super::{check_box, component_variances};
use crate::box3::{Box3, CORNER_SIGNS, Corners, Vec3, wrap_angle};
use crate::error::{CoreError, Result};
use crate::laplace::CornerScales;
use nalgebra::{SMatrix, SVector};

/// A 7x7 covariance of `(x, y, z, h, w, l, ry)` (order of [`PARAM_NAMES`](crate::recovery::PARAM_NAMES)).
pub type ParamCovariance = SMatrix<f64, 7, 7>;

/// The 24x7 Jacobian `d corners / d params`: row `3 k + j` is corner `k`, component `j`,
/// column `i` is parameter [`PARAM_NAMES`](crate::recovery::PARAM_NAMES)`[i]`.
pub type CornerJacobian = SMatrix<f64, 24, 7>;

/// The 3 Jacobian rows of corner `k` (x, y, z components), analytic.
///
/// With `c_k = (cos ry sx l/2 + sin ry sz w/2 + x, -top h + y, -sin ry sx l/2 + cos ry sz w/2
/// + z)`.
pub(super) fn corner_rows(b: &Box3, k: usize) -> [[f64; 7]; 3] {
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
/// [`CoreError::InvalidScale`] for a scale that is not finite and `> 0`.
pub fn weights_from_scales(scales: &CornerScales) -> Result<[[f64; 3]; 8]> {
    Ok(component_variances(scales)?.map(|v| v.map(|v| 1.0 / v)))
}

/// Covariance `(J^T W J)^-1` of the weighted least-squares fit of `(x, y, z, h, w, l, ry)` to
/// the 24 corner components, `W = diag(1 / (2 b^2))`, with `J` = [`corner_jacobian`](crate::recovery::corner_jacobian) at the
/// predicted box `b` (first-order; the estimator of [`fit_box_to_corners`]). Units: metres
/// squared, radians for `ry`.
///
/// ```
/// use cu_core::recovery::{MidpointRule, ParamVariances, pairs, wls};
/// use cu_core::{Box3, CoreError};
///
/// let b = Box3::from_kitti(1.52, 1.63, 3.88, 3.2, 1.65, 18.0, 0.4);
/// let scales: cu_core::CornerScales = std::array::from_fn(|k| [0.05 + 0.01 * k as f64; 3]);
/// let cov = wls(&b, &scales)?;
/// assert!((cov - cov.transpose()).abs().max() < 1e-15);
/// // Gauss-Markov: never above the pairwise recovery, parameter by parameter.
/// let w = ParamVariances::from_covariance(&cov).to_array();
/// let p = pairs(&b, &scales, MidpointRule::Correct)?.variances.to_array();
/// assert!(w.iter().zip(&p).all(|(w, p)| *w <= *p * (1.0 + 1e-9)));
/// // A zero scale is an error naming the corner and component.
/// let mut bad = scales;
/// bad[5][1] = 0.0;
/// assert!(matches!(
///     wls(&b, &bad),
///     Err(CoreError::InvalidScale { corner: 5, axis: 1, .. })
/// ));
/// # Ok::<(), CoreError>(())
/// ```
///
/// # Errors
/// [`CoreError::InvalidBox`] for an invalid box, [`CoreError::InvalidScale`] for a scale that
/// is not finite and `> 0`, [`CoreError::Singular`] for a normal matrix that is not
/// numerically positive definite (or whose inverse is not finite).
pub fn wls(b: &Box3, scales: &CornerScales) -> Result<ParamCovariance> {
    check_box(b)?;
    let w = weights_from_scales(scales)?;
    let (a, _) = normal_equations(b, &w, None);
    let cov = a
        .cholesky()
        .ok_or(CoreError::Singular {
            what: NORMAL_MATRIX,
        })?
        .inverse();
    if cov.iter().all(|v| v.is_finite()) {
        Ok(cov)
    } else {
        Err(CoreError::Singular {
            what: NORMAL_MATRIX,
        })
    }
}

/// The matrix that [`wls`] and [`fit_box_to_corners`] invert, as their errors name it.
const NORMAL_MATRIX: &str = "J^T W J of the box fit";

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
/// ```
/// use cu_core::Box3;
/// use cu_core::recovery::{fit_box_to_corners, weights_from_scales};
///
/// let truth = Box3::from_kitti(1.52, 1.63, 3.88, 3.2, 1.65, 18.0, 0.4);
/// let w = weights_from_scales(&[[0.1; 3]; 8])?;
/// // From a start 0.5 m and 0.3 rad off, the fit finds the box of exact corners.
/// let init = Box3 { x: truth.x + 0.5, l: 3.0, ry: truth.ry + 0.3, ..truth };
/// let fit = fit_box_to_corners(&truth.corners(), &w, &init)?;
/// assert!((fit.x - truth.x).abs() < 1e-9 && (fit.ry - truth.ry).abs() < 1e-9);
/// assert!((fit.l - truth.l).abs() < 1e-9);
/// # Ok::<(), cu_core::CoreError>(())
/// ```
///
/// # Errors
/// [`CoreError::InvalidBox`] for an invalid `init`, [`CoreError::NonFinite`] for a non-finite
/// corner component, [`CoreError::OutOfRange`] for a weight that is not finite and `>= 0`,
/// [`CoreError::Singular`] for a singular normal matrix (e.g. too many zero weights) and
/// [`CoreError::Diverged`] for an iterate that stops being finite (each naming the corner
/// and component where there is one).
pub fn fit_box_to_corners(corners: &Corners, weights: &[[f64; 3]; 8], init: &Box3) -> Result<Box3> {
    check_box(init)?;
    for (k, c) in corners.iter().enumerate() {
        for (j, v) in c.iter().enumerate() {
            if !v.is_finite() {
                return Err(CoreError::NonFinite {
                    what: format!("box fit: corner {k} component {j}"),
                    value: *v,
                });
            }
        }
    }
    for (k, w) in weights.iter().enumerate() {
        for (j, v) in w.iter().enumerate() {
            if !v.is_finite() || *v < 0.0 {
                return Err(CoreError::OutOfRange {
                    what: format!("box fit: weight of corner {k} component {j}"),
                    expected: "finite and >= 0",
                    value: *v,
                });
            }
        }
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
            .ok_or(CoreError::Singular {
                what: NORMAL_MATRIX,
            })?
            .solve(&g);
        if !step.iter().all(|v| v.is_finite()) {
            return Err(CoreError::Diverged { what: "box fit" });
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

pub(super) fn params_of(b: &Box3) -> SVector<f64, 7> {
    SVector::<f64, 7>::from([b.x, b.y, b.z, b.h, b.w, b.l, b.ry])
}

pub(super) fn box_of(p: &SVector<f64, 7>) -> Box3 {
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
    use crate::laplace;
    use crate::recovery::tests::{car, car_scales};
    use crate::recovery::{MidpointRule, PARAM_NAMES, pairs};
    use approx::assert_relative_eq;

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

    #[test]
    fn invalid_input_is_rejected() {
        let b = car();
        let mut s = car_scales(&b);
        s[3][1] = 0.0;
        let zero_scale = |e| matches!(e, Err(CoreError::InvalidScale { corner: 3, axis: 1, value, .. }) if value == 0.0);
        assert!(zero_scale(pairs(&b, &s, MidpointRule::Correct).map(|_| ())));
        assert!(zero_scale(wls(&b, &s).map(|_| ())));
        s[3][1] = f64::NAN;
        assert!(matches!(
            wls(&b, &s),
            Err(CoreError::InvalidScale { corner: 3, axis: 1, value, .. }) if value.is_nan()
        ));
        let good = car_scales(&b);
        let flat = Box3 { l: 0.0, ..b };
        assert!(matches!(
            wls(&flat, &good),
            Err(CoreError::InvalidBox { box3, .. }) if box3 == flat
        ));
        assert!(matches!(
            pairs(&flat, &good, MidpointRule::Paper),
            Err(CoreError::InvalidBox { .. })
        ));
        let Ok(w) = weights_from_scales(&good) else {
            panic!("weights failed");
        };
        let mut c = b.corners();
        c[2].x = f64::INFINITY;
        let e = fit_box_to_corners(&c, &w, &b);
        assert!(
            matches!(&e, Err(CoreError::NonFinite { what, .. }) if what.contains("corner 2 component 0")),
            "{e:?}"
        );
        // All weights zero: singular.
        assert!(matches!(
            fit_box_to_corners(&b.corners(), &[[0.0; 3]; 8], &b),
            Err(CoreError::Singular { .. })
        ));
        let mut wn = w;
        wn[0][0] = -1.0;
        assert!(matches!(
            fit_box_to_corners(&b.corners(), &wn, &b),
            Err(CoreError::OutOfRange { value, .. }) if value == -1.0
        ));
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
}
