//! The fixtures shared by the recovery tests, and the Monte Carlo checks that hold every
//! recovery against simulated corner noise (they exercise `pairs`, `wls`, `correlated` and
//! the refit together).

use super::fit::{box_of, params_of};
use super::*;
use crate::box3::{Corners, wrap_angle};
use crate::laplace;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

pub(super) fn car() -> Box3 {
    Box3::from_kitti(1.52, 1.63, 3.88, 3.2, 1.65, 18.0, 0.4)
}

/// Scales that grow with the corner's distance from the camera (far side ~3x the near
/// side), y components smaller and z components larger, like a LiDAR detector's.
pub(super) fn car_scales(b: &Box3) -> CornerScales {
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
pub(super) fn normal_sample(rng: &mut ChaCha8Rng) -> f64 {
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
pub(super) fn laplace_sample(rng: &mut ChaCha8Rng, b: f64) -> f64 {
    let u: f64 = loop {
        let u: f64 = rng.random();
        if u > 0.0 {
            break u;
        }
    };
    laplace::quantile(u, 0.0, b).unwrap_or(f64::NAN)
}

/// The shares of the Monte Carlo with a shared component.
pub(super) const MC_SHARE: SharedShare = SharedShare {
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
    // The shortfall is large on the translation: both are over-confident there by more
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
