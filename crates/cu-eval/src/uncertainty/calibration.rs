//! Calibration of the raw predicted distributions against the actual errors of matched
//! detections (`summary.json`'s `calibration`): reliability (observed vs expected coverage of
//! central intervals), expected calibration error, mean NLL, sharpness and the mean
//! normalised error, per corner component and per box parameter.
//!
//! # Method
//!
//! The scores are those of [`cu_core::uncertainty_maps::score`] on the raw predictions
//! ([`Applied::Raw`]), with its definitions: for one prediction with error
//! `e = truth - mean`, the *level* `u` of the narrowest central interval that contains the
//! truth is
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
//! observed < p). The NLL is the mean `ln(2 b) + |e| / b` (Laplace) or
//! `ln(s sqrt(2 pi)) + z^2 / 2` (Gaussian), nats.
//!
//! Two numbers are this report's own, in the units of the predicted distribution rather than
//! of its standard deviation: *sharpness* is the mean predicted scale ([`Family::scale`]: `b`
//! in metres for Laplace, `s` for Gaussian, metres or radians for `ry`; lower is sharper, and
//! only meaningful together with calibration), and the *mean normalised error* is the mean
//! `|e| / b` (Laplace) or `z^2` (Gaussian), 1 when calibrated.

use cu_core::uncertainty_maps::{Applied, Family, LEVELS, Sample, score};
use serde::{Deserialize, Serialize};

/// A reliability curve and its summary numbers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Reliability {
    /// Predictions used.
    pub n: usize,
    /// Predictions skipped (not [`Sample::is_valid`]: a non-finite error, or a scale /
    /// variance that is not finite and `> 0`).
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

/// The reliability of the raw predictions `samples` of `family` (spread and error, see the
/// [module docs](self)); invalid samples are counted as skipped.
pub fn reliability(samples: impl IntoIterator<Item = Sample>, family: Family) -> Reliability {
    let mut valid = Vec::new();
    let mut skipped = 0;
    for s in samples {
        if s.is_valid() {
            valid.push(s);
        } else {
            skipped += 1;
        }
    }
    let levels = LEVELS.to_vec();
    // Valid and not empty: `score` does not fail.
    let Some(sc) = (!valid.is_empty())
        .then(|| score(family, &valid, Applied::Raw).ok())
        .flatten()
    else {
        return Reliability {
            n: 0,
            skipped: skipped + valid.len(),
            levels,
            observed: Vec::new(),
            ece: None,
            mean_nll: None,
            sharpness: None,
            mean_normalised_error: None,
        };
    };
    let nf = valid.len() as f64;
    let (sharpness, normalised) = match family {
        // The mean standard deviation and mean z^2 of the scores are the Gaussian's scale and
        // normalised error.
        Family::Gaussian => (sc.sharpness, sc.mean_z2),
        Family::Laplace => (
            valid.iter().map(|s| family.scale(s.pred)).sum::<f64>() / nf,
            valid.iter().map(|s| s.z(family).abs()).sum::<f64>() / nf,
        ),
    };
    Reliability {
        n: sc.n,
        skipped,
        levels,
        observed: sc.observed,
        ece: Some(sc.ece),
        mean_nll: Some(sc.mean_nll),
        sharpness: Some(sharpness),
        mean_normalised_error: Some(normalised),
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
                    (0..8).map(move |k| Sample {
                        pred: r.scales[k][j],
                        residual: g.corner_errors[k][j],
                    })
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
                        m.iter().filter_map(|(r, g)| {
                            pick(r).map(|v| Sample {
                                pred: v[i],
                                residual: g.param_errors[i],
                            })
                        }),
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

    /// `(error, spread)` pairs as samples.
    fn samples(v: impl IntoIterator<Item = (f64, f64)>) -> Vec<Sample> {
        v.into_iter()
            .map(|(residual, pred)| Sample { pred, residual })
            .collect()
    }

    /// Laplace(0, b) by inverse CDF.
    fn laplace_sample(rng: &mut ChaCha8Rng, b: f64) -> f64 {
        let u: f64 = rng.random_range(-0.5..0.5);
        -b * u.signum() * (1.0 - 2.0 * u.abs()).ln()
    }

    #[test]
    fn calibrated_laplace_errors_cover_their_levels() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let samples_eb: Vec<(f64, f64)> = (0..40_000)
            .map(|i| {
                let b = 0.05 + 0.01 * (i % 30) as f64;
                (laplace_sample(&mut rng, b), b)
            })
            .collect();
        let r = reliability(samples(samples_eb.iter().copied()), Family::Laplace);
        assert_eq!(r.n, 40_000);
        for (o, p) in r.observed.iter().zip(&LEVELS) {
            assert!((o - p).abs() < 0.01, "level {p}: observed {o}");
        }
        assert!(r.ece.unwrap() < 0.005, "{:?}", r.ece);
        assert_relative_eq!(r.mean_normalised_error.unwrap(), 1.0, epsilon = 0.02);
        // Mean NLL of a calibrated Laplace: E[ln 2b] + 1.
        let expect = samples_eb
            .iter()
            .map(|(_, b)| (2.0 * b).ln() + 1.0)
            .sum::<f64>()
            / 40_000.0;
        assert_relative_eq!(r.mean_nll.unwrap(), expect, epsilon = 0.02);
        // Over-confident (scales halved): coverage below the levels, large ECE.
        let over = reliability(
            samples(samples_eb.iter().map(|(e, b)| (*e, b / 2.0))),
            Family::Laplace,
        );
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
        let samples_eb: Vec<(f64, f64)> = (0..40_000)
            .map(|i| {
                let var = 0.01 * (1 + i % 7) as f64;
                let e = Normal::new(0.0, var.sqrt()).unwrap().sample(&mut rng);
                (e, var)
            })
            .collect();
        let r = reliability(samples(samples_eb.iter().copied()), Family::Gaussian);
        for (o, p) in r.observed.iter().zip(&LEVELS) {
            assert!((o - p).abs() < 0.01, "level {p}: observed {o}");
        }
        assert!(r.ece.unwrap() < 0.005);
        assert_relative_eq!(r.mean_normalised_error.unwrap(), 1.0, epsilon = 0.03);
        // Under-confident (variances x4): coverage above the levels.
        let under = reliability(
            samples(samples_eb.iter().map(|(e, v)| (*e, v * 4.0))),
            Family::Gaussian,
        );
        assert!(under.observed.iter().zip(&LEVELS).all(|(o, p)| o > p));
    }

    #[test]
    fn hand_values_and_bad_samples() {
        // |e| just below b ln 2 (the median of |X - mu|): covered at level 0.5, not at 0.4.
        let r = reliability(samples([(0.1 * 2f64.ln() * 0.999, 0.1)]), Family::Laplace);
        assert_eq!(r.observed[3], 0.0);
        assert_eq!(r.observed[4], 1.0);
        let r = reliability(
            samples([(f64::NAN, 0.1), (0.1, 0.0), (0.1, -1.0)]),
            Family::Gaussian,
        );
        assert_eq!((r.n, r.skipped), (0, 3));
        assert_eq!(r.ece, None);
        assert!(r.observed.is_empty());
    }

    /// The direct formulas of the [module docs](super), sample by sample: the report is them
    /// to the last bit, and a residual far in the tail keeps the NLL finite.
    #[test]
    fn the_numbers_are_the_direct_formulas() {
        let pairs = [
            (0.03, 0.1),
            (-0.2, 0.05),
            (1e-9, 0.3),
            (4.0, 0.01),
            (0.0, 0.2),
        ];
        for family in [Family::Laplace, Family::Gaussian] {
            let r = reliability(samples(pairs), family);
            let (mut us, mut nll, mut sharp, mut norm) = (Vec::new(), 0.0, 0.0, 0.0);
            for (e, p) in pairs {
                let a: f64 = e.abs();
                match family {
                    Family::Laplace => {
                        us.push(cu_core::laplace::coverage(a, p));
                        nll += cu_core::laplace::nll(e, 0.0, p.ln());
                        sharp += p;
                        norm += a / p;
                    }
                    Family::Gaussian => {
                        let s: f64 = p.sqrt();
                        let z = a / s;
                        us.push(libm::erf(z / std::f64::consts::SQRT_2));
                        nll += (s * (2.0 * std::f64::consts::PI).sqrt()).ln() + 0.5 * z * z;
                        sharp += s;
                        norm += z * z;
                    }
                }
            }
            let n = pairs.len() as f64;
            let observed: Vec<f64> = LEVELS
                .iter()
                .map(|l| us.iter().filter(|u| **u <= *l).count() as f64 / n)
                .collect();
            let ece = observed
                .iter()
                .zip(&LEVELS)
                .map(|(o, l)| (o - l).abs())
                .sum::<f64>()
                / LEVELS.len() as f64;
            assert_eq!(r.observed, observed, "{family:?}");
            assert_eq!(r.ece, Some(ece), "{family:?}");
            assert_eq!(r.mean_nll, Some(nll / n), "{family:?}");
            assert_eq!(r.sharpness, Some(sharp / n), "{family:?}");
            assert_eq!(r.mean_normalised_error, Some(norm / n), "{family:?}");
        }
        // z = 400: the density underflows, the NLL does not.
        let r = reliability(samples([(4.0, 1e-4)]), Family::Gaussian);
        assert!(
            r.mean_nll.is_some_and(|v| v.is_finite() && v > 7e4),
            "{r:?}"
        );
    }
}
