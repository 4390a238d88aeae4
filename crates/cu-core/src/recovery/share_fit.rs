//! Fitting the [`SharedShare`] of the correlation-aware recovery to matched detections
//! ([`fit_share`](crate::recovery::fit_share)).

use super::PARAM_NAMES;
use super::shared::{PARAM_GROUPS, ShareBasis, SharedShare, share_basis};
use crate::box3::Box3;
use crate::error::{CoreError, Result};
use crate::laplace::CornerScales;
use serde::{Deserialize, Serialize};

/// One matched detection for [`fit_share`](crate::recovery::fit_share): its [`ShareBasis`] and the actual errors of its
/// 7 parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ShareSample {
    /// The basis of the predicted box and scales.
    pub basis: ShareBasis,
    /// `truth - predicted` per parameter (order of [`PARAM_NAMES`](crate::recovery::PARAM_NAMES)), `ry` wrapped into
    /// (-pi, pi] after the caller's heading-flip choice.
    pub errors: [f64; 7],
}

impl ShareSample {
    /// The sample of a predicted box, its corner scales and its parameter errors.
    ///
    /// # Errors
    /// As [`share_basis`], or [`CoreError::NonFinite`] for a non-finite error (naming the
    /// parameter).
    pub fn new(b: &Box3, scales: &CornerScales, errors: [f64; 7]) -> Result<Self> {
        if let Some(p) = errors.iter().position(|e| !e.is_finite()) {
            return Err(CoreError::NonFinite {
                what: format!("share fit: the error of parameter {}", PARAM_NAMES[p]),
                value: errors[p],
            });
        }
        Ok(Self {
            basis: share_basis(b, scales)?,
            errors,
        })
    }
}

/// What [`fit_share`](crate::recovery::fit_share) optimises.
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

/// Result of [`fit_share`](crate::recovery::fit_share).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ShareFit {
    /// The fitted shares.
    pub share: SharedShare,
    /// The objective used.
    pub objective: ShareObjective,
    /// Samples used.
    pub n: usize,
    /// Mean `z^2` per group ([`GROUP_NAMES`](crate::recovery::GROUP_NAMES)) at the fitted shares.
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
/// pair around the best point. Deterministic. The point returned is in `[0, hi]`: the grid's
/// last point `hi * 20 / 20` can round one ulp above `hi` (then `hi - x` is a negative share).
fn minimise_1d(hi: f64, f: impl Fn(f64) -> f64) -> (f64, f64) {
    const GRID: usize = 20;
    let mut best = (0.0, f(0.0));
    for k in 1..=GRID {
        let x = (hi * k as f64 / GRID as f64).min(hi);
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
            best = (x.clamp(0.0, hi), v);
        }
    }
    best
}

/// Fits the [`SharedShare`] of [`correlated`](crate::recovery::correlated) to matched detections (deterministic).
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
/// ([`crate::uncertainty_maps`]) takes the rest.
///
/// ```
/// use cu_core::recovery::{ShareObjective, ShareSample, fit_share};
/// use cu_core::{Box3, CoreError};
///
/// // Errors exactly as large as wls predicts them (z = 1 for every parameter) need no
/// // shared error: the fit puts (almost) everything in the independent share.
/// let b = Box3::from_kitti(1.52, 1.63, 3.88, 3.2, 1.65, 18.0, 0.4);
/// let scales = [[0.1; 3]; 8];
/// let basis = cu_core::recovery::share_basis(&b, &scales)?;
/// let errors = std::array::from_fn(|p| basis.wls[(p, p)].sqrt());
/// let samples = vec![ShareSample::new(&b, &scales, errors)?; 20];
/// let fit = fit_share(&samples, ShareObjective::MeanZ2)?;
/// assert!(fit.share.independent() > 0.9, "{:?}", fit.share);
/// assert!(fit.mean_z2.iter().all(|m| (m - 1.0).abs() < 0.05), "{:?}", fit.mean_z2);
/// assert!(matches!(fit_share(&[], ShareObjective::MeanZ2), Err(CoreError::NoSamples { .. })));
/// # Ok::<(), CoreError>(())
/// ```
///
/// # Errors
/// [`CoreError::NoSamples`] for no samples.
pub fn fit_share(samples: &[ShareSample], objective: ShareObjective) -> Result<ShareFit> {
    if samples.is_empty() {
        return Err(CoreError::NoSamples { what: "share fit" });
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

/// Pairwise coordinate descent of [`fit_share`](crate::recovery::fit_share) from `c`; returns the sweeps done.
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::recovery::GROUP_NAMES;
    use crate::recovery::tests::normal_sample;
    use crate::recovery::tests::{car, car_scales};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// A minimum at the interval's upper end: the point returned never passes `hi`, so the
    /// pair split `(x, hi - x)` of the coordinate descent never makes a negative share (a fit
    /// on real detections returned a size share of -1.1e-16 and `cu calibrate` refused it).
    #[test]
    fn a_minimum_at_the_upper_end_stays_inside_the_interval() {
        // 0.8625923152527611 * 20 / 20 rounds one ulp above itself.
        let his = [0.8625923152527611, 0.1, 0.3, 0.7, 1.0 / 3.0];
        assert!(
            his.iter().any(|&h| h * 20.0 / 20.0 > h),
            "no rounding case is tested"
        );
        for hi in his {
            let (x, _) = minimise_1d(hi, |x| -x);
            assert!((0.0..=hi).contains(&x), "hi {hi}: x {x}");
            assert!(hi - x >= 0.0, "hi {hi}: hi - x = {}", hi - x);
        }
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
    fn samples_are_validated() {
        assert!(matches!(
            fit_share(&[], ShareObjective::MeanZ2),
            Err(CoreError::NoSamples { .. })
        ));
        let b = car();
        let mut errors = [0.1; 7];
        errors[6] = f64::NAN;
        let e = ShareSample::new(&b, &car_scales(&b), errors);
        assert!(
            matches!(&e, Err(CoreError::NonFinite { what, value }) if what.ends_with("parameter ry") && value.is_nan()),
            "{e:?}"
        );
        let flat = Box3 { h: -1.0, ..b };
        assert!(matches!(
            ShareSample::new(&flat, &car_scales(&b), [0.1; 7]),
            Err(CoreError::InvalidBox { .. })
        ));
    }
}
