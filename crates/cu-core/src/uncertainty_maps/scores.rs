//! The one definition of the calibration scores of `cu explain` and `cu calibrate`: central
//! level of the truth, observed coverage at [`LEVELS`], ECE, mean `z^2`, NLL and sharpness,
//! of raw predictions or under a map ([`Applied`]).

use super::family::{Family, Sample, check_samples};
use super::isotonic::IsotonicCdf;
use super::scaling::VarianceScaling;
use crate::error::Result;
use crate::laplace;
use serde::{Deserialize, Serialize};
use std::f64::consts::{PI, SQRT_2};

/// The interval levels of the reliability curves and the ECE.
pub const LEVELS: [f64; 11] = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 0.99];

/// Which map [`score`] applies.
#[derive(Debug, Clone, Copy)]
pub enum Applied<'a> {
    /// The raw predictions.
    Raw,
    /// Variance scaling.
    Scaling(&'a VarianceScaling),
    /// The isotonic CDF map (its second-moment factor for mean `z^2` and sharpness).
    Isotonic(&'a IsotonicCdf),
}

/// Calibration scores of samples under a map (definitions: [`score`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Scores {
    /// Samples scored.
    pub n: usize,
    /// Observed coverage at each of [`LEVELS`].
    pub observed: Vec<f64>,
    /// Expected calibration error over [`LEVELS`].
    pub ece: f64,
    /// Coverage of the central 50 %, 90 % and 95 % intervals.
    pub coverage_50_90_95: [f64; 3],
    /// Mean `z^2 = e^2 / Var'` with `Var'` the raw or calibrated variance (1 when
    /// calibrated).
    pub mean_z2: f64,
    /// Mean NLL, nats.
    pub mean_nll: f64,
    /// Mean calibrated standard deviation (metres, radians for `ry`).
    pub sharpness: f64,
}

/// Scores `samples` of `family` under `applied`.
///
/// Per sample (`e` the residual, `s'` the raw or scaled spread, `Var'` the raw or calibrated
/// variance): the central level of the truth `u` (raw and scaled: `erf(|e| / (sqrt(s') sqrt 2))`
/// for the Gaussian, [`laplace::coverage`] `(|e|, s')` for the Laplace; isotonic:
/// `|2 R(F(z)) - 1|`), `z^2 = (|e| / sqrt(Var'))^2`, the NLL (raw and scaled:
/// `ln(sigma' sqrt(2 pi)) + z^2 / 2` or [`laplace::nll`]; isotonic: [`IsotonicCdf::nll`]) and
/// the standard deviation `sqrt(Var')`. The log forms keep the NLL finite far in the tails.
///
/// # Errors
/// [`crate::CoreError::Invalid`] for no samples or an invalid sample ([`Sample::is_valid`]).
pub fn score(family: Family, samples: &[Sample], applied: Applied<'_>) -> Result<Scores> {
    check_samples(samples, "calibration score")?;
    let n = samples.len();
    let mut us = Vec::with_capacity(n);
    let (mut z2, mut nll, mut sharp) = (0.0, 0.0, 0.0);
    for s in samples {
        let var = family.variance(s.pred);
        let (level, var_cal, nl) = match applied {
            Applied::Raw => {
                let (u, nl) = level_and_nll(family, s.pred, s.residual);
                (u, var, nl)
            }
            Applied::Scaling(m) => {
                let (u, nl) = level_and_nll(family, m.pred(family, s.pred), s.residual);
                (u, m.variance(var), nl)
            }
            Applied::Isotonic(m) => (
                (2.0 * m.cdf(family, s) - 1.0).abs(),
                m.variance(var),
                m.nll(family, s),
            ),
        };
        let sd = var_cal.sqrt();
        let t = s.residual.abs() / sd;
        us.push(level);
        z2 += t * t;
        nll += nl;
        sharp += sd;
    }
    let nf = n as f64;
    let coverage = |a: f64| us.iter().filter(|u| **u <= a).count() as f64 / nf;
    let observed: Vec<f64> = LEVELS.iter().map(|a| coverage(*a)).collect();
    let ece = observed
        .iter()
        .zip(&LEVELS)
        .map(|(o, a)| (o - a).abs())
        .sum::<f64>()
        / LEVELS.len() as f64;
    Ok(Scores {
        n,
        observed,
        ece,
        coverage_50_90_95: [coverage(0.5), coverage(0.9), coverage(0.95)],
        mean_z2: z2 / nf,
        mean_nll: nll / nf,
        sharpness: sharp / nf,
    })
}

/// The central level of the truth `P(|X - mu| <= |e|)` and the NLL of the residual `e` under
/// `family` with spread `pred` (variance or Laplace scale).
fn level_and_nll(family: Family, pred: f64, e: f64) -> (f64, f64) {
    let a = e.abs();
    match family {
        Family::Gaussian => {
            let sd = pred.sqrt();
            let z = a / sd;
            (
                libm::erf(z / SQRT_2),
                (sd * (2.0 * PI).sqrt()).ln() + 0.5 * z * z,
            )
        }
        Family::Laplace => (laplace::coverage(a, pred), laplace::nll(e, 0.0, pred.ln())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::uncertainty_maps::test_data::{gaussian_split, laplace_split};
    use crate::uncertainty_maps::{Calibrator, IsotonicCdf, ScalingObjective, VarianceScaling};
    use approx::assert_relative_eq;

    fn assert_targets(s: &Scores, what: &str) {
        println!(
            "{what}: ECE {:.4}, coverage 50/90/95 {:.3}/{:.3}/{:.3}, mean z^2 {:.3}, NLL {:.3}, \
             sharpness {:.4}",
            s.ece,
            s.coverage_50_90_95[0],
            s.coverage_50_90_95[1],
            s.coverage_50_90_95[2],
            s.mean_z2,
            s.mean_nll,
            s.sharpness
        );
        assert!(s.ece <= 0.03, "{what}: ECE {}", s.ece);
        let c90 = s.coverage_50_90_95[1];
        assert!((0.87..=0.93).contains(&c90), "{what}: 90 % coverage {c90}");
        assert!(
            (0.85..=1.2).contains(&s.mean_z2),
            "{what}: mean z^2 {}",
            s.mean_z2
        );
    }

    fn fit_and_measure(family: Family, train: &[Sample], test: &[Sample], shape_ok: bool) {
        let Ok(c) = Calibrator::fit(family, train, ScalingObjective::MeanZ2) else {
            panic!("fit failed");
        };
        let Ok(raw) = score(family, test, Applied::Raw) else {
            panic!("score failed");
        };
        println!(
            "raw: ECE {:.4}, 90 % coverage {:.3}, mean z^2 {:.3}; factor {:.4}, isotonic c {:.4}",
            raw.ece,
            raw.coverage_50_90_95[1],
            raw.mean_z2,
            c.scaling.factor,
            c.isotonic.second_moment_factor
        );
        let (Ok(sc), Ok(iso)) = (
            score(family, test, Applied::Scaling(&c.scaling)),
            score(family, test, Applied::Isotonic(&c.isotonic)),
        ) else {
            panic!("score failed");
        };
        assert_targets(&iso, "isotonic");
        if shape_ok {
            assert_targets(&sc, "scaling");
        }
        // Calibration sharpens the NLL.
        assert!(iso.mean_nll < raw.mean_nll && sc.mean_nll < raw.mean_nll);
    }

    /// The brief's test: a known mis-scaling, fitted on one split and measured on another.
    #[test]
    fn recalibration_fitted_on_one_split_holds_on_another() {
        // Over-confident Gaussian parameters (errors with 3.7x the predicted variance).
        let (train, test) = (
            gaussian_split(20_000, 1, 3.7, false),
            gaussian_split(20_000, 2, 3.7, false),
        );
        let Ok(raw) = score(Family::Gaussian, &test, Applied::Raw) else {
            panic!("score failed");
        };
        assert!(raw.ece > 0.15 && raw.coverage_50_90_95[1] < 0.8, "{raw:?}");
        fit_and_measure(Family::Gaussian, &train, &test, true);
        let Ok(s) = VarianceScaling::fit(Family::Gaussian, &train, ScalingObjective::Likelihood)
        else {
            panic!("fit failed");
        };
        assert_relative_eq!(s.factor, 3.7, max_relative = 0.03);
        // Heavier tails than predicted: the isotonic map fixes the shape too.
        fit_and_measure(
            Family::Gaussian,
            &gaussian_split(20_000, 3, 2.5, true),
            &gaussian_split(20_000, 4, 2.5, true),
            false,
        );
        // Under-confident Laplace corners (actual scale 0.8 b).
        let (train, test) = (laplace_split(20_000, 5, 0.8), laplace_split(20_000, 6, 0.8));
        fit_and_measure(Family::Laplace, &train, &test, true);
        for objective in [ScalingObjective::MeanZ2, ScalingObjective::Likelihood] {
            let Ok(s) = VarianceScaling::fit(Family::Laplace, &train, objective) else {
                panic!("fit failed");
            };
            assert_relative_eq!(s.factor, 0.64, max_relative = 0.04);
        }
    }

    #[test]
    fn invalid_samples_are_rejected() {
        let bad = [Sample {
            pred: 0.0,
            residual: 1.0,
        }];
        assert!(VarianceScaling::fit(Family::Gaussian, &bad, ScalingObjective::MeanZ2).is_err());
        assert!(IsotonicCdf::fit(Family::Laplace, &bad).is_err());
        assert!(IsotonicCdf::fit(Family::Laplace, &[]).is_err());
        assert!(score(Family::Gaussian, &[], Applied::Raw).is_err());
        let zero = [Sample {
            pred: 1.0,
            residual: 0.0,
        }];
        assert!(VarianceScaling::fit(Family::Gaussian, &zero, ScalingObjective::MeanZ2).is_err());
        let nan = [Sample {
            pred: 1.0,
            residual: f64::NAN,
        }];
        assert!(Calibrator::fit(Family::Gaussian, &nan, ScalingObjective::MeanZ2).is_err());
    }

    #[test]
    fn the_identity_maps_score_as_raw_and_the_tails_stay_finite() {
        let moderate = gaussian_split(2000, 31, 1.3, true);
        let id_iso = IsotonicCdf::identity();
        for family in [Family::Gaussian, Family::Laplace] {
            let Ok(raw) = score(family, &moderate, Applied::Raw) else {
                panic!("score failed");
            };
            for applied in [
                Applied::Scaling(&VarianceScaling::IDENTITY),
                Applied::Isotonic(&id_iso),
            ] {
                let Ok(s) = score(family, &moderate, applied) else {
                    panic!("score failed");
                };
                assert_eq!(s.observed, raw.observed, "{family:?} {applied:?}");
                assert_relative_eq!(s.mean_nll, raw.mean_nll, max_relative = 1e-9);
                assert_relative_eq!(s.mean_z2, raw.mean_z2, max_relative = 1e-12);
                assert_relative_eq!(s.sharpness, raw.sharpness, max_relative = 1e-12);
            }
        }
        // 400 standard deviations out: the density underflows, the scores do not.
        let far = [
            Sample {
                pred: 1e-4,
                residual: 4.0,
            },
            Sample {
                pred: 0.01,
                residual: 0.0,
            },
        ];
        let k = VarianceScaling { factor: 2.0 };
        for family in [Family::Gaussian, Family::Laplace] {
            for applied in [
                Applied::Raw,
                Applied::Scaling(&k),
                Applied::Isotonic(&id_iso),
            ] {
                let Ok(s) = score(family, &far, applied) else {
                    panic!("score failed");
                };
                assert!(
                    s.mean_nll.is_finite() && s.mean_nll > 100.0 && s.mean_z2.is_finite(),
                    "{family:?} {applied:?}: {s:?}"
                );
                assert_eq!(s.coverage_50_90_95, [0.5; 3], "{family:?} {applied:?}");
            }
        }
    }
}
