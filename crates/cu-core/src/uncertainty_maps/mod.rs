//! Uncertainty calibration: post-hoc maps of predicted distributions, fitted on matched
//! detections of a calibration split, stored in a bundle's `model.json`, applied to new
//! predictions, and the scores (ECE, coverage, NLL, sharpness) that measure them. Not to be
//! confused with [`crate::calib`], the KITTI sensor calibration.
//!
//! # Parts
//!
//! - [`family`]: the distribution families ([`Family`]: CDF, density, quantile, moments) and
//!   the [`Sample`] of one prediction (spread and residual), with the checks every fit and
//!   score applies to its samples.
//! - [`scaling`]: variance scaling ([`VarianceScaling`], [`ScalingObjective`]).
//! - [`isotonic`]: the isotonic CDF map ([`IsotonicCdf`]) and pool-adjacent-violators
//!   ([`pav`]).
//! - [`scores`]: the one definition of the calibration scores ([`score()`],
//!   [`Scores`], [`LEVELS`]); `cu explain` and `cu calibrate` both score with it.
//! - [`maps`]: one quantity's pair of maps ([`Calibrator`]), the set of a model
//!   ([`BoxCalibration`]: 7 box parameters, 3 corner axes, the recovery's shares) and which
//!   map a detector applies ([`CalibrationMethod`]).
//! - [`section`]: the `calibration` section of `model.json` ([`CalibrationSection`]): its
//!   validation with field paths and its application to one detection ([`CalibratedBox`]).
//!
//! Every public item is re-exported here, so `cu_core::uncertainty_maps::Scores` names the
//! same type as `cu_core::uncertainty_maps::scores::Scores`.
//!
//! # Conventions
//!
//! A prediction is a [`Family`] and a *spread* `pred`: the variance `sigma^2` for
//! [`Family::Gaussian`] (the recovered box parameters), the scale `b` for [`Family::Laplace`]
//! (the corner components, variance `2 b^2`). A [`Sample`] pairs a spread with the residual
//! `e = truth - predicted mean`. The standardised residual is `z = e / sigma` or `e / b`, and
//! the raw predicted CDF of the truth (the probability integral transform, PIT) is
//! `p = F(z)` with `F` the standard normal or standard Laplace CDF.
//!
//! # Maps
//!
//! - [`VarianceScaling`]: one factor `k` per quantity, calibrated variance `k sigma^2`
//!   (Laplace: `b' = sqrt(k) b`). Fitted so that the mean `z^2 = e^2 / Var` is 1
//!   ([`ScalingObjective::MeanZ2`], `k = mean(e^2 / Var)`) or by maximum likelihood
//!   ([`ScalingObjective::Likelihood`]: the same `k` for the Gaussian,
//!   `k = mean(|e| / b)^2` for the Laplace).
//! - [`IsotonicCdf`]: Kuleshov, Fenner and Ermon (2018), "Accurate Uncertainties for Deep
//!   Learning Using Calibrated Regression": a monotone map `R` of raw CDF levels to calibrated
//!   ones, the isotonic regression (pool-adjacent-violators, [`pav`]) of the empirical CDF of
//!   the PIT values on the PIT values. The calibrated CDF of the truth is `R(F(z))`; the
//!   calibrated central interval of level `a` is
//!   `[s F^-1(R^-1((1 - a) / 2)), s F^-1(R^-1((1 + a) / 2))]` around the mean (`s = sigma` or
//!   `b`), and the calibrated variance (second moment about the predicted mean) is
//!   `c sigma^2` with `c` computed in closed form from the knots
//!   ([`IsotonicCdf::second_moment_factor`]).
//!
//! Both are fitted deterministically (sorting with `total_cmp`, no randomness) and serialise
//! with serde ([`BoxCalibration`] is the whole set written into `model.json`).
//!
//! # Scores
//!
//! [`score()`] measures raw or calibrated predictions: the central level of the truth
//! `u = P(|X - mu| <= |e|)` (`erf(|z| / sqrt 2)` for the Gaussian, `1 - exp(-|z|)` for the
//! Laplace, `|2 R(F(z)) - 1|` under an isotonic map), observed coverage at level `a` = share
//! of `u <= a`, ECE = mean over [`LEVELS`] of `|observed - a|`, mean `z^2` against the
//! calibrated variance, mean NLL and sharpness (mean calibrated standard deviation).

pub mod family;
pub mod isotonic;
pub mod maps;
pub mod scaling;
pub mod scores;
pub mod section;

pub use family::{Family, Sample};
pub use isotonic::{IsotonicCdf, MAX_KNOTS, pav};
pub use maps::{
    AxisCalibrators, BoxCalibration, CalibrationMethod, Calibrator, ParamCalibrators, Quantity,
};
pub use scaling::{ScalingObjective, VarianceScaling};
pub use scores::{Applied, LEVELS, Scores, score};
pub use section::{CalibratedBox, CalibrationSection, MatchingRule};

#[cfg(test)]
mod test_data;
