//! The correlation-aware recovery ([`correlated`](crate::recovery::correlated)): a shared translation, size and yaw error
//! plus independent corner noise, with the shares of [`SharedShare`].

use super::ParamVariances;
use super::component_variances;
use super::fit::{ParamCovariance, corner_rows, wls};
use crate::box3::Box3;
use crate::error::{CoreError, Result};
use crate::laplace::CornerScales;
use serde::{Deserialize, Serialize};

/// The parameter groups of the shared error of [`correlated`](crate::recovery::correlated): 0 = translation (`x y z`),
/// 1 = size (`h w l`), 2 = yaw (`ry`), indexed like [`PARAM_NAMES`](crate::recovery::PARAM_NAMES).
pub const PARAM_GROUPS: [usize; 7] = [0, 0, 0, 1, 1, 1, 2];

/// Names of the groups of [`PARAM_GROUPS`].
pub const GROUP_NAMES: [&str; 3] = ["translation", "size", "yaw"];

/// Relative ridge `lambda` of the non-negative least squares of [`share_basis`]: the penalty
/// is `lambda |a_p|^2 s_p^2` per column `a_p`. It makes the solution unique where two columns
/// are collinear (the `w` and `l` columns at `ry = +-45 deg`, where the split between them
/// moves continuously over about `sqrt(lambda / 8)` rad = 2 deg) and shrinks a
/// well-conditioned solution by about `lambda`.
pub const NNLS_RIDGE: f64 = 1e-2;

/// How far the shares' sum may pass 1 ([`SharedShare::validate`]), and how small an
/// independent share counts as none ([`SharedShare::independent`]): rounding, not a fit.
pub const SHARE_SUM_TOLERANCE: f64 = 1e-12;

/// The shares of every corner component's predicted variance `sigma_i^2 = 2 b_i^2` that
/// [`correlated`](crate::recovery::correlated) attributes to a shared translation, size and yaw error; the rest,
/// `1 - translation - size - yaw`, is independent per-component noise.
///
/// Each share is in `[0, 1]` and their sum is at most 1. All zero: the components are
/// independent and [`correlated`](crate::recovery::correlated) equals [`wls`]. The shares are fitted on training data
/// ([`fit_share`](crate::recovery::fit_share)).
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
    /// No shared error: [`correlated`](crate::recovery::correlated) equals [`wls`].
    pub const INDEPENDENT: Self = Self {
        translation: 0.0,
        size: 0.0,
        yaw: 0.0,
    };

    /// Validated shares.
    ///
    /// # Errors
    /// [`CoreError::InvalidShares`] unless every share is finite and in `[0, 1]` and their sum
    /// is at most `1 +` [`SHARE_SUM_TOLERANCE`].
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
            || g.iter().sum::<f64>() > 1.0 + SHARE_SUM_TOLERANCE
        {
            return Err(CoreError::InvalidShares {
                translation: self.translation,
                size: self.size,
                yaw: self.yaw,
            });
        }
        Ok(())
    }

    /// `[translation, size, yaw]`, indexed like [`GROUP_NAMES`](crate::recovery::GROUP_NAMES).
    pub fn to_array(&self) -> [f64; 3] {
        [self.translation, self.size, self.yaw]
    }

    /// The independent share `beta = 1 - translation - size - yaw`; 0 when that is at most
    /// [`SHARE_SUM_TOLERANCE`] (shares fitted to sum to 1 leave a rounding residue such as
    /// `2.2e-16`, which would otherwise scale a parameter's variance down to nothing).
    pub fn independent(&self) -> f64 {
        let beta = 1.0 - self.to_array().iter().sum::<f64>();
        if beta > SHARE_SUM_TOLERANCE {
            beta
        } else {
            0.0
        }
    }
}

/// What [`correlated`](crate::recovery::correlated) needs of one box besides the shares: the full-share variances `S` and
/// the `wls` covariance `W`. The recovered covariance is linear in the shares (see
/// [`ShareBasis::covariance`]), so a fit evaluates it cheaply for many shares.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ShareBasis {
    /// `S_p`: the variance of parameter `p` when its group's shared error alone explains
    /// every corner component's predicted variance (share 1), order of [`PARAM_NAMES`](crate::recovery::PARAM_NAMES).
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
/// the fitted shares ([`fit_share`](crate::recovery::fit_share)) decide it from training data.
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

/// Result of [`correlated`](crate::recovery::correlated).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CorrelatedRecovery {
    /// The recovered 7x7 covariance `Sigma_theta + (J^T D^-1 J)^-1` (order of
    /// [`PARAM_NAMES`](crate::recovery::PARAM_NAMES); metres squared, radians for `ry`).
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
/// `e = J d_theta + eps`, with `J` the [`corner_jacobian`](crate::recovery::corner_jacobian), `d_theta` a shared error of the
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
/// ```
/// use cu_core::recovery::{SharedShare, correlated, wls};
/// use cu_core::{Box3, CoreError};
///
/// let b = Box3::from_kitti(1.52, 1.63, 3.88, 3.2, 1.65, 18.0, 0.4);
/// let scales = [[0.1; 3]; 8];
/// // No shared error: the recovery is wls.
/// let c = correlated(&b, &scales, &SharedShare::INDEPENDENT)?;
/// assert!((c.covariance - wls(&b, &scales)?).abs().max() < 1e-15);
/// // Half of every corner variance from a shared translation: x is far less certain.
/// let share = SharedShare::new(0.5, 0.0, 0.0)?;
/// let t = correlated(&b, &scales, &share)?;
/// assert!(t.variances().x > 2.0 * c.variances().x);
/// // Shares summing to more than 1 are refused.
/// assert!(matches!(
///     SharedShare::new(0.6, 0.6, 0.0),
///     Err(CoreError::InvalidShares { .. })
/// ));
/// # Ok::<(), CoreError>(())
/// ```
///
/// # Errors
/// [`CoreError::InvalidShares`] for shares outside their ranges, else as [`share_basis`]
/// (an invalid box, a scale that is not finite and `> 0`, a singular `J^T Sigma^-1 J`).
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::laplace;
    use crate::recovery::PARAM_NAMES;
    use crate::recovery::tests::{MC_SHARE, car, car_scales};
    use approx::assert_relative_eq;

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
        let invalid = |r: Result<SharedShare>| matches!(r, Err(CoreError::InvalidShares { .. }));
        assert!(invalid(SharedShare::new(0.5, 0.5, 0.1)));
        assert!(invalid(SharedShare::new(-0.1, 0.5, 0.1)));
        assert!(invalid(SharedShare::new(f64::NAN, 0.0, 0.0)));
        assert!(SharedShare::new(0.6, 0.3, 0.1).is_ok());
        let b = car();
        let bad = SharedShare {
            translation: 2.0,
            size: 0.0,
            yaw: 0.0,
        };
        assert!(matches!(
            correlated(&b, &car_scales(&b), &bad),
            Err(CoreError::InvalidShares { translation, .. }) if translation == 2.0
        ));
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

    /// Shares fitted to sum to 1 (those of a fold fitted on real frames) leave `beta =
    /// 2.2e-16`. On this detected car the size group's shared error explains none of `l`'s
    /// corner variance (`S_l = 0`), so `l` must keep its wls variance, not `2.2e-16 W_ll`
    /// (which gave a mean z^2 of 3.7e13 over the 223 matched cars of its drives).
    #[test]
    fn a_rounding_residue_of_the_independent_share_counts_as_none() {
        let b = Box3::from_kitti(
            1.5365471839904785,
            1.5963280200958252,
            3.786428928375244,
            9.53428840637207,
            2.0483033657073975,
            21.534412384033203,
            -0.6893975734710693,
        );
        let s: CornerScales = [
            [
                0.19569978729420442,
                0.06239925954366377,
                0.26997431518711046,
            ],
            [0.20170324391632927, 0.06242708600334651, 0.2756884491960283],
            [
                0.11960562320229948,
                0.06241945109259012,
                0.14680116055668482,
            ],
            [
                0.12179054700231824,
                0.06251026726714083,
                0.15122584981288484,
            ],
            [0.19564870294333522, 0.06792328623666012, 0.2698551661854488],
            [0.2017660108704233, 0.06800689959306179, 0.27561057103857567],
            [
                0.11957269152260225,
                0.06804489986173966,
                0.14666124427984728,
            ],
            [
                0.12184134353141686,
                0.06801390444861041,
                0.15116336129393246,
            ],
        ];
        let share = SharedShare::new(0.34509091901521, 0.4458658980000714, 0.2090431829847184)
            .unwrap_or_else(|e| panic!("{e}"));
        assert!(1.0 - share.to_array().iter().sum::<f64>() > 0.0); // the residue is there
        assert_eq!(share.independent(), 0.0);
        let Ok(basis) = share_basis(&b, &s) else {
            panic!("basis failed");
        };
        assert_eq!(basis.full_share[5], 0.0);
        let (v, c) = (basis.variances(&share), basis.covariance(&share));
        assert_eq!(v[5], basis.wls[(5, 5)]);
        assert_eq!(c[(5, 5)], basis.wls[(5, 5)]);
        // a real independent share still scales it
        let some = SharedShare::new(0.3, 0.4, 0.2).unwrap_or_else(|e| panic!("{e}"));
        assert_relative_eq!(
            basis.variances(&some)[5],
            0.1 * basis.wls[(5, 5)],
            max_relative = 1e-9
        );
    }
}
