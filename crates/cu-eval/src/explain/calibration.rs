//! Calibration of the predicted distributions against the actual errors of matched
//! detections: reliability (observed vs expected coverage of central intervals), expected
//! calibration error, mean NLL and sharpness.
//!
//! # Method
//!
//! For one prediction with error `e = truth - mean`, the *level* `u` of the narrowest central
//! interval that contains the truth is
//!
//! - Laplace with scale `b` (the corner components): `u = P(|X - mu| <= |e|) = 1 - exp(-|e| / b)`
//!   ([`cu_core::laplace::coverage`]);
//! - Gaussian with variance `s^2` (the recovered box parameters, whose `pairs` / `wls`
//!   variances are second moments): `u = erf(|e| / (s sqrt 2))`, i.e. the z-score
//!   `z = e / s` lies in the central interval of level `u`.
//!
//! The *observed coverage* at level `p` is the share of predictions with `u <= p`; a
//! calibrated model has observed = `p` at every level (`u` is then uniform). The levels are
//! [`LEVELS`]: 0.1, 0.2, ..., 0.9, 0.95, 0.99. The *expected calibration error* (ECE) is the
//! mean over those levels of `|observed - p|` (0 is perfect; over-confident models have
//! observed < p). *Sharpness* is the mean predicted scale: `b` (metres) for Laplace, `s`
//! for Gaussian (metres, radians for `ry`); lower is sharper, and only meaningful together with
//! calibration. The NLL is the mean `ln(2 b) + |e| / b` (Laplace) or
//! `ln(s sqrt(2 pi)) + z^2 / 2` (Gaussian), nats.

use cu_core::laplace;
use serde::{Deserialize, Serialize};

/// The interval levels of the reliability curves.
pub const LEVELS: [f64; 11] = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 0.99];

/// A reliability curve and its summary numbers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Reliability {
    /// Predictions used.
    pub n: usize,
    /// Predictions skipped (non-finite error, or a scale / variance that is not `> 0`).
    pub skipped: usize,
    /// The levels ([`LEVELS`]).
    pub levels: Vec<f64>,
    /// Observed coverage at each level; empty when `n = 0`.
    pub observed: Vec<f64>,
    /// Expected calibration error (mean `|observed - level|`); `None` when `n = 0`.
    pub ece: Option<f64>,
    /// Mean NLL, nats.
    pub mean_nll: Option<f64>,
    /// Mean predicted scale (`b` or `s`).
    pub sharpness: Option<f64>,
    /// Mean of `|e| / b` (Laplace, 1 when calibrated) or `z^2` (Gaussian, 1 when calibrated).
    pub mean_normalised_error: Option<f64>,
}

/// The distribution family of a reliability curve.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Family {
    /// Samples are `(error, b)`.
    Laplace,
    /// Samples are `(error, variance)`.
    Gaussian,
}

/// The reliability of `(error, parameter)` samples under `family` (see the
/// [module docs](self)).
pub fn reliability(samples: impl IntoIterator<Item = (f64, f64)>, family: Family) -> Reliability {
    let mut us = Vec::new();
    let (mut nll, mut sharp, mut norm) = (0.0, 0.0, 0.0);
    let mut skipped = 0;
    for (e, p) in samples {
        if !e.is_finite() || !p.is_finite() || p <= 0.0 {
            skipped += 1;
            continue;
        }
        let a = e.abs();
        match family {
            Family::Laplace => {
                us.push(laplace::coverage(a, p));
                nll += laplace::nll(e, 0.0, p.ln());
                sharp += p;
                norm += a / p;
            }
            Family::Gaussian => {
                let s = p.sqrt();
                let z = a / s;
                us.push(libm::erf(z / std::f64::consts::SQRT_2));
                nll += (s * (2.0 * std::f64::consts::PI).sqrt()).ln() + 0.5 * z * z;
                sharp += s;
                norm += z * z;
            }
        }
    }
    let n = us.len();
    let levels = LEVELS.to_vec();
    if n == 0 {
        return Reliability {
            n,
            skipped,
            levels,
            observed: Vec::new(),
            ece: None,
            mean_nll: None,
            sharpness: None,
            mean_normalised_error: None,
        };
    }
    let nf = n as f64;
    let observed: Vec<f64> = LEVELS
        .iter()
        .map(|p| us.iter().filter(|u| **u <= *p).count() as f64 / nf)
        .collect();
    let ece = observed
        .iter()
        .zip(&LEVELS)
        .map(|(o, p)| (o - p).abs())
        .sum::<f64>()
        / LEVELS.len() as f64;
    Reliability {
        n,
        skipped,
        levels,
        observed,
        ece: Some(ece),
        mean_nll: Some(nll / nf),
        sharpness: Some(sharp / nf),
        mean_normalised_error: Some(norm / nf),
    }
}

/// The calibration of one box parameter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ParamCalibration {
    /// Parameter name (`x y z h w l ry`).
    pub name: String,
    /// Its reliability under the recovered variances.
    pub reliability: Reliability,
}

/// The whole calibration report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibrationReport {
    /// Matched detections used.
    pub n_boxes: usize,
    /// Corner components x, y, z (camera rect), Laplace, 8 corners per box.
    pub corners: Vec<ParamCalibration>,
    /// The 7 parameters under the `pairs` variances (Gaussian intervals).
    pub pairs: Vec<ParamCalibration>,
    /// The 7 parameters under the `wls` variances (Gaussian intervals).
    pub wls: Vec<ParamCalibration>,
}

/// The calibration of the matched records.
pub fn calibration(records: &[super::stats::DetectionRecord]) -> CalibrationReport {
    let m: Vec<_> = records
        .iter()
        .filter_map(|r| r.gt.as_ref().map(|g| (r, g)))
        .collect();
    let corners = super::stats::COMPONENTS
        .iter()
        .enumerate()
        .map(|(j, name)| ParamCalibration {
            name: (*name).to_string(),
            reliability: reliability(
                m.iter().flat_map(|(r, g)| {
                    (0..8).map(move |k| (g.corner_errors[k][j], r.scales[k][j]))
                }),
                Family::Laplace,
            ),
        })
        .collect();
    let params =
        |pick: fn(&super::stats::DetectionRecord) -> Option<[f64; 7]>| -> Vec<ParamCalibration> {
            cu_core::recovery::PARAM_NAMES
                .iter()
                .enumerate()
                .map(|(i, name)| ParamCalibration {
                    name: (*name).to_string(),
                    reliability: reliability(
                        m.iter()
                            .filter_map(|(r, g)| pick(r).map(|v| (g.param_errors[i], v[i]))),
                        Family::Gaussian,
                    ),
                })
                .collect()
        };
    CalibrationReport {
        n_boxes: m.len(),
        corners,
        pairs: params(|r| r.pairs_variances),
        wls: params(|r| r.wls_variances),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal};

    /// Laplace(0, b) by inverse CDF.
    fn laplace_sample(rng: &mut ChaCha8Rng, b: f64) -> f64 {
        let u: f64 = rng.random_range(-0.5..0.5);
        -b * u.signum() * (1.0 - 2.0 * u.abs()).ln()
    }

    #[test]
    fn calibrated_laplace_errors_cover_their_levels() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let samples: Vec<(f64, f64)> = (0..40_000)
            .map(|i| {
                let b = 0.05 + 0.01 * (i % 30) as f64;
                (laplace_sample(&mut rng, b), b)
            })
            .collect();
        let r = reliability(samples.iter().copied(), Family::Laplace);
        assert_eq!(r.n, 40_000);
        for (o, p) in r.observed.iter().zip(&LEVELS) {
            assert!((o - p).abs() < 0.01, "level {p}: observed {o}");
        }
        assert!(r.ece.unwrap() < 0.005, "{:?}", r.ece);
        assert_relative_eq!(r.mean_normalised_error.unwrap(), 1.0, epsilon = 0.02);
        // Mean NLL of a calibrated Laplace: E[ln 2b] + 1.
        let expect = samples
            .iter()
            .map(|(_, b)| (2.0 * b).ln() + 1.0)
            .sum::<f64>()
            / 40_000.0;
        assert_relative_eq!(r.mean_nll.unwrap(), expect, epsilon = 0.02);
        // Over-confident (scales halved): coverage below the levels, large ECE.
        let over = reliability(samples.iter().map(|(e, b)| (*e, b / 2.0)), Family::Laplace);
        assert!(over.observed.iter().zip(&LEVELS).all(|(o, p)| o < p));
        assert!(over.ece.unwrap() > 0.1);
        assert_relative_eq!(
            over.sharpness.unwrap(),
            r.sharpness.unwrap() / 2.0,
            epsilon = 1e-12
        );
    }

    #[test]
    fn calibrated_gaussian_z_scores_cover_their_levels() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let samples: Vec<(f64, f64)> = (0..40_000)
            .map(|i| {
                let var = 0.01 * (1 + i % 7) as f64;
                let e = Normal::new(0.0, var.sqrt()).unwrap().sample(&mut rng);
                (e, var)
            })
            .collect();
        let r = reliability(samples.iter().copied(), Family::Gaussian);
        for (o, p) in r.observed.iter().zip(&LEVELS) {
            assert!((o - p).abs() < 0.01, "level {p}: observed {o}");
        }
        assert!(r.ece.unwrap() < 0.005);
        assert_relative_eq!(r.mean_normalised_error.unwrap(), 1.0, epsilon = 0.03);
        // Under-confident (variances x4): coverage above the levels.
        let under = reliability(samples.iter().map(|(e, v)| (*e, v * 4.0)), Family::Gaussian);
        assert!(under.observed.iter().zip(&LEVELS).all(|(o, p)| o > p));
    }

    #[test]
    fn hand_values_and_bad_samples() {
        // |e| just below b ln 2 (the median of |X - mu|): covered at level 0.5, not at 0.4.
        let r = reliability([(0.1 * 2f64.ln() * 0.999, 0.1)], Family::Laplace);
        assert_eq!(r.observed[3], 0.0);
        assert_eq!(r.observed[4], 1.0);
        let r = reliability([(f64::NAN, 0.1), (0.1, 0.0), (0.1, -1.0)], Family::Gaussian);
        assert_eq!((r.n, r.skipped), (0, 3));
        assert_eq!(r.ece, None);
        assert!(r.observed.is_empty());
    }
}
