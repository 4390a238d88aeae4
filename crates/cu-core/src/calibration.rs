//! Post-hoc recalibration of predicted distributions: maps fitted on matched detections of a
//! calibration split, stored in a bundle's `model.json`, applied to new predictions.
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
//! [`score`] measures a map on held-out samples with the definitions of `cu explain`: the
//! central level of the truth `u = |2 P - 1|` (`P` the raw or calibrated CDF of the truth;
//! for a symmetric distribution `u = P(|X - mu| <= |e|)`), observed coverage at level `a` =
//! share of `u <= a`, ECE = mean over [`LEVELS`] of `|observed - a|`, mean `z^2` against the
//! calibrated variance, mean NLL and sharpness (mean calibrated standard deviation).

use crate::error::{CoreError, Result};
use serde::{Deserialize, Serialize};
use std::f64::consts::{PI, SQRT_2};

/// The interval levels of the ECE (as in `cu explain`).
pub const LEVELS: [f64; 11] = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 0.99];

/// The largest number of interior knots an [`IsotonicCdf`] keeps (thinned evenly by rank),
/// so that a map stays small in `model.json`.
pub const MAX_KNOTS: usize = 200;

/// The shape of a predicted distribution.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Family {
    /// Normal; the spread is the variance `sigma^2`.
    Gaussian,
    /// Laplace; the spread is the scale `b` (variance `2 b^2`).
    Laplace,
}

impl Family {
    /// The scale `s` that standardises a residual: `sigma = sqrt(pred)` or `b = pred`.
    pub fn scale(self, pred: f64) -> f64 {
        match self {
            Self::Gaussian => pred.sqrt(),
            Self::Laplace => pred,
        }
    }

    /// The variance of the prediction: `pred` or `2 pred^2`.
    pub fn variance(self, pred: f64) -> f64 {
        match self {
            Self::Gaussian => pred,
            Self::Laplace => 2.0 * pred * pred,
        }
    }

    /// The spread with variance `var`: `var` or `sqrt(var / 2)`.
    pub fn pred_from_variance(self, var: f64) -> f64 {
        match self {
            Self::Gaussian => var,
            Self::Laplace => (var / 2.0).sqrt(),
        }
    }

    /// Variance of the standard distribution: 1 or 2.
    fn standard_variance(self) -> f64 {
        match self {
            Self::Gaussian => 1.0,
            Self::Laplace => 2.0,
        }
    }

    /// Standard CDF `F(z)`.
    pub fn cdf(self, z: f64) -> f64 {
        match self {
            Self::Gaussian => 0.5 * libm::erfc(-z / SQRT_2),
            Self::Laplace => {
                if z < 0.0 {
                    0.5 * z.exp()
                } else {
                    1.0 - 0.5 * (-z).exp()
                }
            }
        }
    }

    /// Standard density `f(z)`.
    pub fn pdf(self, z: f64) -> f64 {
        match self {
            Self::Gaussian => (-0.5 * z * z).exp() / (2.0 * PI).sqrt(),
            Self::Laplace => 0.5 * (-z.abs()).exp(),
        }
    }

    /// Standard quantile `F^-1(p)` for `p` in `[0, 1]` (`-inf` at 0, `+inf` at 1).
    pub fn quantile(self, p: f64) -> f64 {
        match self {
            Self::Gaussian => normal_quantile(p),
            Self::Laplace => {
                if p <= 0.0 {
                    f64::NEG_INFINITY
                } else if p >= 1.0 {
                    f64::INFINITY
                } else if p < 0.5 {
                    (2.0 * p).ln()
                } else {
                    -(2.0 * (1.0 - p)).ln()
                }
            }
        }
    }

    /// The partial second moment `M2(z) = int_{-inf}^z t^2 f(t) dt` (0 at `-inf`, the
    /// standard variance at `+inf`): `Phi(z) - z phi(z)` for the Gaussian,
    /// `e^z (z^2 - 2z + 2) / 2` below 0 and `2 - e^-z (z^2 + 2z + 2) / 2` above for the
    /// Laplace.
    fn partial_second_moment(self, z: f64) -> f64 {
        if z == f64::NEG_INFINITY {
            return 0.0;
        }
        if z == f64::INFINITY {
            return self.standard_variance();
        }
        match self {
            Self::Gaussian => self.cdf(z) - z * self.pdf(z),
            Self::Laplace => {
                if z < 0.0 {
                    0.5 * z.exp() * (z * z - 2.0 * z + 2.0)
                } else {
                    2.0 - 0.5 * (-z).exp() * (z * z + 2.0 * z + 2.0)
                }
            }
        }
    }
}

/// The standard normal quantile: Acklam's rational approximation (relative error about
/// `1e-9`) refined by one Halley step on `0.5 erfc(-z / sqrt 2) - p`.
fn normal_quantile(p: f64) -> f64 {
    if p <= 0.0 {
        return f64::NEG_INFINITY;
    }
    if p >= 1.0 {
        return f64::INFINITY;
    }
    const A: [f64; 6] = [
        -3.969_683_028_665_376e1,
        2.209_460_984_245_205e2,
        -2.759_285_104_469_687e2,
        1.383_577_518_672_69e2,
        -3.066_479_806_614_716e1,
        2.506_628_277_459_239,
    ];
    const B: [f64; 5] = [
        -5.447_609_879_822_406e1,
        1.615_858_368_580_409e2,
        -1.556_989_798_598_866e2,
        6.680_131_188_771_972e1,
        -1.328_068_155_288_572e1,
    ];
    const C: [f64; 6] = [
        -7.784_894_002_430_293e-3,
        -3.223_964_580_411_365e-1,
        -2.400_758_277_161_838,
        -2.549_732_539_343_734,
        4.374_664_141_464_968,
        2.938_163_982_698_783,
    ];
    const D: [f64; 4] = [
        7.784_695_709_041_462e-3,
        3.224_671_290_700_398e-1,
        2.445_134_137_142_996,
        3.754_408_661_907_416,
    ];
    const P_LOW: f64 = 0.02425;
    let tail = |q: f64| {
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    };
    let x = if p < P_LOW {
        tail((-2.0 * p.ln()).sqrt())
    } else if p <= 1.0 - P_LOW {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    } else {
        -tail((-2.0 * (1.0 - p).ln()).sqrt())
    };
    // Halley step; the error is taken on the smaller tail for precision.
    let e = if x < 0.0 {
        0.5 * libm::erfc(-x / SQRT_2) - p
    } else {
        (1.0 - p) - 0.5 * libm::erfc(x / SQRT_2)
    };
    let u = e * (2.0 * PI).sqrt() * (0.5 * x * x).exp();
    let refined = x - u / (1.0 + 0.5 * x * u);
    if refined.is_finite() { refined } else { x }
}

/// One calibration sample: a predicted spread and the actual residual.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Sample {
    /// The spread: variance (Gaussian) or scale `b` (Laplace), finite and `> 0`.
    pub pred: f64,
    /// `truth - predicted mean`, finite.
    pub residual: f64,
}

impl Sample {
    /// The standardised residual `z = e / s`.
    pub fn z(&self, family: Family) -> f64 {
        self.residual / family.scale(self.pred)
    }
}

fn check_samples(samples: &[Sample], what: &str) -> Result<()> {
    if samples.is_empty() {
        return Err(CoreError::Invalid(format!("{what}: no samples")));
    }
    for (i, s) in samples.iter().enumerate() {
        if !s.pred.is_finite() || s.pred <= 0.0 || !s.residual.is_finite() {
            return Err(CoreError::Invalid(format!(
                "{what}: sample {i} needs a finite spread > 0 and a finite residual, got \
                 spread {}, residual {}",
                s.pred, s.residual
            )));
        }
    }
    Ok(())
}

/// How [`VarianceScaling::fit`] chooses its factor.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ScalingObjective {
    /// Mean `z^2 = e^2 / Var` equal to 1: `k = mean(e^2 / Var)`.
    #[default]
    MeanZ2,
    /// Maximum likelihood under the family: `k = mean(z^2)` for the Gaussian,
    /// `k = mean(|e| / b)^2` for the Laplace.
    Likelihood,
}

/// Variance scaling: calibrated variance = `factor * predicted variance`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct VarianceScaling {
    /// The factor `k > 0` on the variance (`sqrt(k)` on a scale).
    pub factor: f64,
}

impl VarianceScaling {
    /// The identity map.
    pub const IDENTITY: Self = Self { factor: 1.0 };

    /// Fits the factor (see [`ScalingObjective`]).
    ///
    /// # Errors
    /// [`CoreError::Invalid`] for no samples, an invalid sample (named by index) or a factor
    /// that is not finite and `> 0` (all residuals zero).
    pub fn fit(family: Family, samples: &[Sample], objective: ScalingObjective) -> Result<Self> {
        check_samples(samples, "variance scaling")?;
        let n = samples.len() as f64;
        let factor = match (objective, family) {
            (ScalingObjective::Likelihood, Family::Laplace) => {
                let k = samples
                    .iter()
                    .map(|s| s.residual.abs() / s.pred)
                    .sum::<f64>()
                    / n;
                k * k
            }
            _ => {
                samples
                    .iter()
                    .map(|s| s.residual * s.residual / family.variance(s.pred))
                    .sum::<f64>()
                    / n
            }
        };
        let m = Self { factor };
        m.validate()?;
        Ok(m)
    }

    /// Checks `factor` is finite and `> 0` (use after deserialising).
    ///
    /// # Errors
    /// [`CoreError::Invalid`] otherwise.
    pub fn validate(&self) -> Result<()> {
        if self.factor.is_finite() && self.factor > 0.0 {
            Ok(())
        } else {
            Err(CoreError::Invalid(format!(
                "variance scaling factor must be finite and > 0, got {}",
                self.factor
            )))
        }
    }

    /// The calibrated variance `k var`.
    pub fn variance(&self, var: f64) -> f64 {
        self.factor * var
    }

    /// The calibrated spread: `k sigma^2` (Gaussian) or `sqrt(k) b` (Laplace).
    pub fn pred(&self, family: Family, pred: f64) -> f64 {
        match family {
            Family::Gaussian => self.factor * pred,
            Family::Laplace => self.factor.sqrt() * pred,
        }
    }

    /// The calibrated central interval of `level` around the mean, `(lo, hi)` offsets:
    /// `-+ s' F^-1((1 + level) / 2)`.
    ///
    /// # Errors
    /// [`CoreError::Invalid`] for a level outside `(0, 1)`.
    pub fn interval(&self, family: Family, pred: f64, level: f64) -> Result<(f64, f64)> {
        check_level(level)?;
        let t = family.scale(self.pred(family, pred)) * family.quantile(0.5 * (1.0 + level));
        Ok((-t, t))
    }
}

fn check_level(level: f64) -> Result<()> {
    if level > 0.0 && level < 1.0 {
        Ok(())
    } else {
        Err(CoreError::Invalid(format!(
            "interval level must be in (0, 1), got {level}"
        )))
    }
}

/// Pool-adjacent-violators: the weighted least-squares non-decreasing fit to `y` (weights
/// `w > 0`), one value per input, `O(n)`.
///
/// # Errors
/// [`CoreError::Invalid`] for different lengths or a weight that is not finite and `> 0`,
/// or a non-finite value.
pub fn pav(y: &[f64], w: &[f64]) -> Result<Vec<f64>> {
    if y.len() != w.len() {
        return Err(CoreError::Invalid(format!(
            "pav: {} values but {} weights",
            y.len(),
            w.len()
        )));
    }
    if w.iter().any(|v| !v.is_finite() || *v <= 0.0) || y.iter().any(|v| !v.is_finite()) {
        return Err(CoreError::Invalid(
            "pav: values must be finite and weights finite and > 0".into(),
        ));
    }
    // Blocks of (weighted mean, weight, count).
    let mut blocks: Vec<(f64, f64, usize)> = Vec::with_capacity(y.len());
    for (v, wt) in y.iter().zip(w) {
        blocks.push((*v, *wt, 1));
        while blocks.len() >= 2 {
            let (m2, w2, c2) = blocks[blocks.len() - 1];
            let (m1, w1, c1) = blocks[blocks.len() - 2];
            if m1 <= m2 {
                break;
            }
            blocks.truncate(blocks.len() - 2);
            let wsum = w1 + w2;
            blocks.push(((m1 * w1 + m2 * w2) / wsum, wsum, c1 + c2));
        }
    }
    Ok(blocks
        .iter()
        .flat_map(|(m, _, c)| std::iter::repeat_n(*m, *c))
        .collect())
}

/// Isotonic recalibration of the predicted CDF (Kuleshov et al. 2018): the piecewise-linear
/// map `R` through the knots `(raw[k], calibrated[k])`, both strictly increasing from
/// `(0, 0)` to `(1, 1)`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct IsotonicCdf {
    /// Raw CDF levels `p_k` of the knots, from 0 to 1.
    pub raw: Vec<f64>,
    /// Calibrated levels `R(p_k)`, from 0 to 1.
    pub calibrated: Vec<f64>,
    /// `c`: the calibrated variance (second moment about the predicted mean) is
    /// `c * predicted variance`.
    pub second_moment_factor: f64,
}

impl IsotonicCdf {
    /// Fits the map to samples of `family` (deterministic).
    ///
    /// The PIT values `p_n = F(z_n)` are sorted; the `i`-th of `N` gets the empirical CDF
    /// level `i / (N + 1)` (a plotting position that keeps the end segments' slopes `> 0`, so
    /// the calibrated density and NLL stay finite); equal PIT values are pooled into one knot
    /// at their mean level, [`pav`] makes the levels non-decreasing (on the sample's own
    /// empirical CDF it only pools ties), the knots are thinned evenly by rank to at most
    /// [`MAX_KNOTS`], and `(0, 0)`, `(1, 1)` close the map. PIT values of exactly 0 or 1 (beyond
    /// the double range of the tail) join the end knots.
    ///
    /// # Errors
    /// [`CoreError::Invalid`] for no samples or an invalid sample.
    pub fn fit(family: Family, samples: &[Sample]) -> Result<Self> {
        check_samples(samples, "isotonic calibration")?;
        let mut p: Vec<f64> = samples.iter().map(|s| family.cdf(s.z(family))).collect();
        p.sort_by(f64::total_cmp);
        let n = p.len();
        // Pool ties: (p, mean level, count).
        let mut xs: Vec<f64> = Vec::new();
        let mut ys: Vec<f64> = Vec::new();
        let mut ws: Vec<f64> = Vec::new();
        let mut i = 0;
        while i < n {
            let mut j = i;
            while j + 1 < n && p[j + 1].total_cmp(&p[i]).is_eq() {
                j += 1;
            }
            // Mean of the levels (i+1 ..= j+1) / (n + 1).
            let level = ((i + j) as f64 / 2.0 + 1.0) / (n as f64 + 1.0);
            if p[i] > 0.0 && p[i] < 1.0 {
                xs.push(p[i]);
                ys.push(level);
                ws.push((j - i + 1) as f64);
            }
            i = j + 1;
        }
        let fitted = pav(&ys, &ws)?;
        // Distinct, strictly increasing knots (PAV may produce equal levels).
        let mut knots: Vec<(f64, f64)> = Vec::with_capacity(xs.len());
        for (x, y) in xs.iter().zip(&fitted) {
            if knots.last().is_none_or(|(_, ly)| y > ly) && *y > 0.0 && *y < 1.0 {
                knots.push((*x, *y));
            }
        }
        let m = knots.len();
        let kept: Vec<(f64, f64)> = if m <= MAX_KNOTS {
            knots
        } else {
            (0..MAX_KNOTS)
                .map(|k| knots[(k * (m - 1) + (MAX_KNOTS - 1) / 2) / (MAX_KNOTS - 1)])
                .collect()
        };
        let mut raw = vec![0.0];
        let mut calibrated = vec![0.0];
        for (x, y) in kept {
            raw.push(x);
            calibrated.push(y);
        }
        raw.push(1.0);
        calibrated.push(1.0);
        let mut map = Self {
            raw,
            calibrated,
            second_moment_factor: 1.0,
        };
        map.second_moment_factor = map.compute_second_moment_factor(family);
        map.validate()?;
        Ok(map)
    }

    /// The identity map (`R(p) = p`, factor 1).
    pub fn identity() -> Self {
        Self {
            raw: vec![0.0, 1.0],
            calibrated: vec![0.0, 1.0],
            second_moment_factor: 1.0,
        }
    }

    /// Checks the knots: equal lengths `>= 2`, both strictly increasing from 0 to 1, finite
    /// factor `> 0` (use after deserialising).
    ///
    /// # Errors
    /// [`CoreError::Invalid`] otherwise.
    pub fn validate(&self) -> Result<()> {
        let ok_seq = |v: &[f64]| {
            v.len() >= 2
                && v.first() == Some(&0.0)
                && v.last() == Some(&1.0)
                && v.windows(2).all(|w| w[0] < w[1])
        };
        if self.raw.len() != self.calibrated.len()
            || !ok_seq(&self.raw)
            || !ok_seq(&self.calibrated)
            || !self.second_moment_factor.is_finite()
            || self.second_moment_factor <= 0.0
        {
            return Err(CoreError::Invalid(
                "isotonic map: knots must be strictly increasing from (0, 0) to (1, 1) and the \
                 second-moment factor finite and > 0"
                    .into(),
            ));
        }
        Ok(())
    }

    /// `E[Z'^2] / E[Z^2]` of the calibrated standard distribution (CDF `R(F(z))`):
    /// `sum_k slope_k (M2(F^-1(p_{k+1})) - M2(F^-1(p_k)))` over the segments, divided by the
    /// standard variance.
    fn compute_second_moment_factor(&self, family: Family) -> f64 {
        let mut m = 0.0;
        for k in 0..self.raw.len() - 1 {
            let (p0, p1) = (self.raw[k], self.raw[k + 1]);
            let slope = (self.calibrated[k + 1] - self.calibrated[k]) / (p1 - p0);
            m += slope
                * (family.partial_second_moment(family.quantile(p1))
                    - family.partial_second_moment(family.quantile(p0)));
        }
        m / family.standard_variance()
    }

    /// `R(p)`, piecewise linear; `p` is clamped to `[0, 1]`.
    pub fn map(&self, p: f64) -> f64 {
        interpolate(&self.raw, &self.calibrated, p.clamp(0.0, 1.0))
    }

    /// `R^-1(u)`, piecewise linear; `u` is clamped to `[0, 1]`.
    pub fn inverse(&self, u: f64) -> f64 {
        interpolate(&self.calibrated, &self.raw, u.clamp(0.0, 1.0))
    }

    /// The slope `R'(p)` (of the segment holding `p`).
    fn slope(&self, p: f64) -> f64 {
        let k = segment(&self.raw, p.clamp(0.0, 1.0));
        (self.calibrated[k + 1] - self.calibrated[k]) / (self.raw[k + 1] - self.raw[k])
    }

    /// The calibrated CDF of the truth: `R(F(e / s))`.
    pub fn cdf(&self, family: Family, sample: &Sample) -> f64 {
        self.map(family.cdf(sample.z(family)))
    }

    /// The calibrated central interval of `level` around the mean, `(lo, hi)` offsets:
    /// `s F^-1(R^-1((1 -+ level) / 2))`.
    ///
    /// # Errors
    /// [`CoreError::Invalid`] for a level outside `(0, 1)`.
    pub fn interval(&self, family: Family, pred: f64, level: f64) -> Result<(f64, f64)> {
        check_level(level)?;
        let s = family.scale(pred);
        Ok((
            s * family.quantile(self.inverse(0.5 * (1.0 - level))),
            s * family.quantile(self.inverse(0.5 * (1.0 + level))),
        ))
    }

    /// The calibrated variance `c Var` of a prediction with variance `var`.
    pub fn variance(&self, var: f64) -> f64 {
        self.second_moment_factor * var
    }

    /// NLL of the truth under the calibrated density `R'(F(z)) f(z) / s`, nats.
    fn nll(&self, family: Family, sample: &Sample) -> f64 {
        let z = sample.z(family);
        let d = self.slope(family.cdf(z)) * family.pdf(z) / family.scale(sample.pred);
        -d.ln()
    }
}

/// Index `k` of the segment `[x[k], x[k + 1]]` holding `v` (`x` strictly increasing, `len >= 2`).
fn segment(x: &[f64], v: f64) -> usize {
    let k = x.partition_point(|a| *a <= v);
    k.saturating_sub(1).min(x.len() - 2)
}

fn interpolate(x: &[f64], y: &[f64], v: f64) -> f64 {
    let k = segment(x, v);
    let t = (v - x[k]) / (x[k + 1] - x[k]);
    y[k] + t * (y[k + 1] - y[k])
}

/// Both maps of one quantity, fitted on the same samples.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Calibrator {
    /// The family of the predictions.
    pub family: Family,
    /// Samples fitted on.
    pub n: usize,
    /// Variance scaling (the calibrated variance a tracker uses).
    pub scaling: VarianceScaling,
    /// Isotonic CDF map (calibrated intervals and CDF).
    pub isotonic: IsotonicCdf,
}

impl Calibrator {
    /// Fits both maps.
    ///
    /// # Errors
    /// As [`VarianceScaling::fit`] and [`IsotonicCdf::fit`].
    pub fn fit(family: Family, samples: &[Sample], objective: ScalingObjective) -> Result<Self> {
        Ok(Self {
            family,
            n: samples.len(),
            scaling: VarianceScaling::fit(family, samples, objective)?,
            isotonic: IsotonicCdf::fit(family, samples)?,
        })
    }

    /// Maps that change nothing.
    pub fn identity(family: Family) -> Self {
        Self {
            family,
            n: 0,
            scaling: VarianceScaling::IDENTITY,
            isotonic: IsotonicCdf::identity(),
        }
    }

    /// Checks both maps (use after deserialising).
    ///
    /// # Errors
    /// As [`VarianceScaling::validate`] and [`IsotonicCdf::validate`].
    pub fn validate(&self) -> Result<()> {
        self.scaling.validate()?;
        self.isotonic.validate()
    }
}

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

/// Calibration scores of samples under a map (definitions: [module docs](self)).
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
    /// Mean `e^2 / Var'` with `Var'` the calibrated variance (1 when calibrated).
    pub mean_z2: f64,
    /// Mean NLL, nats.
    pub mean_nll: f64,
    /// Mean calibrated standard deviation (metres, radians for `ry`).
    pub sharpness: f64,
}

/// Scores `samples` of `family` under `applied`.
///
/// # Errors
/// [`CoreError::Invalid`] for no samples or an invalid sample.
pub fn score(family: Family, samples: &[Sample], applied: Applied<'_>) -> Result<Scores> {
    check_samples(samples, "calibration score")?;
    let n = samples.len();
    let mut us = Vec::with_capacity(n);
    let (mut z2, mut nll, mut sharp) = (0.0, 0.0, 0.0);
    for s in samples {
        let var = family.variance(s.pred);
        let (cdf, var_cal, nl) = match applied {
            Applied::Raw => (family.cdf(s.z(family)), var, raw_nll(family, s)),
            Applied::Scaling(m) => {
                let t = Sample {
                    pred: m.pred(family, s.pred),
                    residual: s.residual,
                };
                (
                    family.cdf(t.z(family)),
                    m.variance(var),
                    raw_nll(family, &t),
                )
            }
            Applied::Isotonic(m) => (m.cdf(family, s), m.variance(var), m.nll(family, s)),
        };
        us.push((2.0 * cdf - 1.0).abs());
        z2 += s.residual * s.residual / var_cal;
        nll += nl;
        sharp += var_cal.sqrt();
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

fn raw_nll(family: Family, s: &Sample) -> f64 {
    let sc = family.scale(s.pred);
    -(family.pdf(s.residual / sc) / sc).ln()
}

/// The calibrators of the 7 box parameters (Gaussian, spread = recovered variance).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ParamCalibrators {
    /// `x`.
    pub x: Calibrator,
    /// `y`.
    pub y: Calibrator,
    /// `z`.
    pub z: Calibrator,
    /// `h`.
    pub h: Calibrator,
    /// `w`.
    pub w: Calibrator,
    /// `l`.
    pub l: Calibrator,
    /// `ry`.
    pub ry: Calibrator,
}

impl ParamCalibrators {
    /// From an array in the order of [`crate::recovery::PARAM_NAMES`].
    pub fn from_array(a: [Calibrator; 7]) -> Self {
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

    /// In the order of [`crate::recovery::PARAM_NAMES`].
    pub fn as_array(&self) -> [&Calibrator; 7] {
        [
            &self.x, &self.y, &self.z, &self.h, &self.w, &self.l, &self.ry,
        ]
    }
}

/// The calibrators of the 3 corner axes (Laplace, spread = scale `b`), camera rect.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AxisCalibrators {
    /// x components of the 8 corners.
    pub x: Calibrator,
    /// y components.
    pub y: Calibrator,
    /// z components.
    pub z: Calibrator,
}

impl AxisCalibrators {
    /// `[x, y, z]`.
    pub fn as_array(&self) -> [&Calibrator; 3] {
        [&self.x, &self.y, &self.z]
    }
}

/// The whole calibration of a model, as written into its bundle's `model.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BoxCalibration {
    /// The split the maps were fitted on (never the split they are measured on).
    pub fitted_on: String,
    /// Matched detections fitted on.
    pub n_boxes: usize,
    /// The recovery whose variances the parameter maps calibrate (e.g. `correlated`).
    pub recovery: String,
    /// The shares of [`crate::recovery::correlated`], when that is the recovery.
    pub share: Option<crate::recovery::SharedShare>,
    /// Per box parameter.
    pub params: ParamCalibrators,
    /// Per corner axis.
    pub corner_axes: AxisCalibrators,
}

impl BoxCalibration {
    /// Checks every map and the families (Gaussian parameters, Laplace corners; use after
    /// deserialising).
    ///
    /// # Errors
    /// [`CoreError::Invalid`] naming the first bad map.
    pub fn validate(&self) -> Result<()> {
        if let Some(s) = &self.share {
            s.validate()?;
        }
        for (name, c) in crate::recovery::PARAM_NAMES
            .iter()
            .zip(self.params.as_array())
        {
            if c.family != Family::Gaussian {
                return Err(CoreError::Invalid(format!(
                    "calibration of parameter {name} must be gaussian"
                )));
            }
            c.validate()
                .map_err(|e| CoreError::Invalid(format!("calibration of parameter {name}: {e}")))?;
        }
        for (name, c) in ["x", "y", "z"].iter().zip(self.corner_axes.as_array()) {
            if c.family != Family::Laplace {
                return Err(CoreError::Invalid(format!(
                    "calibration of corner axis {name} must be laplace"
                )));
            }
            c.validate().map_err(|e| {
                CoreError::Invalid(format!("calibration of corner axis {name}: {e}"))
            })?;
        }
        Ok(())
    }
}

/// Which map of a [`BoxCalibration`] a detector applies ([`CalibrationSection::method`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CalibrationMethod {
    /// [`VarianceScaling`]: the calibrated distribution is the raw family with the variance
    /// times `k` (a Gaussian covariance a tracker can use as it is).
    Scaling,
    /// [`IsotonicCdf`]: the calibrated variance is the second moment of the calibrated CDF
    /// (`c sigma^2`); the calibrated distribution itself is not of the raw family.
    Isotonic,
}

impl CalibrationMethod {
    /// Its name in `model.json` and the sidecar.
    pub fn name(self) -> &'static str {
        match self {
            Self::Scaling => "scaling",
            Self::Isotonic => "isotonic",
        }
    }

    /// The variance factor this method gives a quantity: `k` or the second-moment factor `c`.
    pub fn variance_factor(self, c: &Calibrator) -> f64 {
        match self {
            Self::Scaling => c.scaling.factor,
            Self::Isotonic => c.isotonic.second_moment_factor,
        }
    }
}

/// Which matched detections a calibration was fitted on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MatchingRule {
    /// Detections whose best 3D IoU with a GT box of their class is below this were left out.
    pub min_iou: f64,
    /// The rule in words: the matching, and the heading-flip choice of the errors.
    pub rule: String,
}

/// The `calibration` section of a bundle's `model.json`: the maps, which one a detector
/// applies, and what they were fitted on. Written by `cu calibrate`
/// (`cu_eval::calibrate`), read and validated by cu-infer's bundle loader, applied per
/// detection by [`CalibrationSection::apply`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationSection {
    /// The map applied.
    pub method: CalibrationMethod,
    /// The dataset fitted on (as given to `cu calibrate --data`, for provenance).
    pub dataset: String,
    /// The split of that dataset fitted on (never val).
    pub split: String,
    /// Matched boxes fitted on.
    pub n_boxes: usize,
    /// Which detections counted.
    pub matching: MatchingRule,
    /// The shares of the correlation-aware recovery and the per-parameter and
    /// per-corner-axis maps.
    pub maps: BoxCalibration,
}

/// What [`CalibrationSection::apply`] gives one detection.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CalibratedBox {
    /// The correlation-aware recovery's variances with the fitted shares, before the map
    /// (order x y z h w l ry).
    pub recovered: [f64; 7],
    /// The calibrated variances (`f_p` times `recovered`).
    pub variances: [f64; 7],
    /// The calibrated 7x7 covariance: `sqrt(f_i f_j) C_ij` of the recovered covariance `C`.
    pub covariance: [[f64; 7]; 7],
    /// The calibrated corner Laplace scales: `sqrt(f_axis) b` (variance `2 b^2` times `f`).
    pub scales: crate::CornerScales,
}

impl CalibrationSection {
    /// Checks every field (use after deserialising); a message names the field, as
    /// `calibration.<path>`.
    ///
    /// # Errors
    /// [`CoreError::Invalid`] for an empty `dataset` or `split`, `n_boxes` 0 or different
    /// from `maps.n_boxes`, `split` different from `maps.fitted_on`, a `matching.min_iou`
    /// outside `(0, 1]`, `maps.recovery` other than `correlated` or without shares, or an
    /// invalid map ([`BoxCalibration::validate`]).
    pub fn validate(&self) -> Result<()> {
        let bad = |field: &str, msg: String| {
            Err(CoreError::Invalid(format!("calibration.{field}: {msg}")))
        };
        if self.dataset.trim().is_empty() {
            return bad("dataset", "empty".into());
        }
        if self.split.trim().is_empty() {
            return bad("split", "empty".into());
        }
        if self.split != self.maps.fitted_on {
            return bad(
                "maps.fitted_on",
                format!(
                    "{:?} differs from calibration.split {:?}",
                    self.maps.fitted_on, self.split
                ),
            );
        }
        if self.n_boxes == 0 || self.n_boxes != self.maps.n_boxes {
            return bad(
                "n_boxes",
                format!(
                    "{} (maps.n_boxes {}; must be equal and > 0)",
                    self.n_boxes, self.maps.n_boxes
                ),
            );
        }
        let m = self.matching.min_iou;
        if !(m.is_finite() && m > 0.0 && m <= 1.0) {
            return bad("matching.min_iou", format!("{m} is not in (0, 1]"));
        }
        if self.maps.recovery != "correlated" {
            return bad(
                "maps.recovery",
                format!("{:?} (this cu applies \"correlated\")", self.maps.recovery),
            );
        }
        let Some(share) = &self.maps.share else {
            return bad("maps.share", "missing (correlated needs its shares)".into());
        };
        if let Err(e) = share.validate() {
            return bad("maps.share", e.to_string());
        }
        for (name, c) in crate::recovery::PARAM_NAMES
            .iter()
            .zip(self.maps.params.as_array())
        {
            if c.family != Family::Gaussian {
                return bad(
                    &format!("maps.params.{name}.family"),
                    "must be gaussian".into(),
                );
            }
            if let Err(e) = c.scaling.validate() {
                return bad(&format!("maps.params.{name}.scaling.factor"), e.to_string());
            }
            if let Err(e) = c.isotonic.validate() {
                return bad(&format!("maps.params.{name}.isotonic"), e.to_string());
            }
        }
        for (name, c) in ["x", "y", "z"].iter().zip(self.maps.corner_axes.as_array()) {
            if c.family != Family::Laplace {
                return bad(
                    &format!("maps.corner_axes.{name}.family"),
                    "must be laplace".into(),
                );
            }
            if let Err(e) = c.scaling.validate() {
                return bad(
                    &format!("maps.corner_axes.{name}.scaling.factor"),
                    e.to_string(),
                );
            }
            if let Err(e) = c.isotonic.validate() {
                return bad(&format!("maps.corner_axes.{name}.isotonic"), e.to_string());
            }
        }
        Ok(())
    }

    /// A short description: method, dataset, split and box count.
    pub fn describe(&self) -> String {
        format!(
            "{} fitted on split {} of {} ({} boxes matched at 3D IoU >= {})",
            self.method.name(),
            self.split,
            self.dataset,
            self.n_boxes,
            self.matching.min_iou
        )
    }

    /// Calibrates one detection: the correlation-aware recovery with the fitted shares
    /// ([`crate::recovery::correlated`]), then each parameter's and corner axis's variance
    /// factor of [`CalibrationSection::method`].
    ///
    /// # Errors
    /// As [`crate::recovery::correlated`] (an invalid box or scale, a singular fit).
    pub fn apply(&self, b: &crate::Box3, scales: &crate::CornerScales) -> Result<CalibratedBox> {
        let share = self
            .maps
            .share
            .unwrap_or(crate::recovery::SharedShare::INDEPENDENT);
        let rec = crate::recovery::correlated(b, scales, &share)?;
        let f: [f64; 7] = {
            let a = self.maps.params.as_array();
            std::array::from_fn(|p| self.method.variance_factor(a[p]))
        };
        let fa: [f64; 3] = {
            let a = self.maps.corner_axes.as_array();
            std::array::from_fn(|j| self.method.variance_factor(a[j]))
        };
        let c = rec.covariance;
        Ok(CalibratedBox {
            recovered: std::array::from_fn(|p| c[(p, p)]),
            variances: std::array::from_fn(|p| f[p] * c[(p, p)]),
            covariance: std::array::from_fn(|i| {
                std::array::from_fn(|j| (f[i] * f[j]).sqrt() * c[(i, j)])
            }),
            scales: scales.map(|row| std::array::from_fn(|j| fa[j].sqrt() * row[j])),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal};

    fn laplace_draw(rng: &mut ChaCha8Rng, b: f64) -> f64 {
        let u: f64 = rng.random_range(-0.5..0.5);
        -b * u.signum() * (1.0 - 2.0 * u.abs()).ln()
    }

    /// Gaussian predictions with varied variances; the actual errors have `k` times the
    /// predicted variance (`k > 1`: over-confident). `laplace_errors`: the errors are
    /// Laplace (heavier tails) with that variance.
    fn gaussian_split(n: usize, seed: u64, k: f64, laplace_errors: bool) -> Vec<Sample> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|_| {
                let var: f64 = 0.01 * rng.random_range(0.2f64..5.0).powi(2);
                let sd = (k * var).sqrt();
                let residual = if laplace_errors {
                    laplace_draw(&mut rng, sd / SQRT_2)
                } else {
                    Normal::new(0.0, sd)
                        .unwrap_or_else(|_| panic!("sd {sd}"))
                        .sample(&mut rng)
                };
                Sample {
                    pred: var,
                    residual,
                }
            })
            .collect()
    }

    /// Laplace corner predictions whose actual scale is `k` times the predicted one.
    fn laplace_split(n: usize, seed: u64, k: f64) -> Vec<Sample> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|_| {
                let b = rng.random_range(0.02..0.4);
                Sample {
                    pred: b,
                    residual: laplace_draw(&mut rng, k * b),
                }
            })
            .collect()
    }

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
    fn fits_are_deterministic_and_round_trip_through_json() {
        let train = gaussian_split(5000, 9, 2.0, false);
        let (Ok(a), Ok(b)) = (
            Calibrator::fit(Family::Gaussian, &train, ScalingObjective::MeanZ2),
            Calibrator::fit(Family::Gaussian, &train, ScalingObjective::MeanZ2),
        ) else {
            panic!("fit failed");
        };
        assert_eq!(a, b);
        assert!(a.isotonic.raw.len() <= MAX_KNOTS + 2);
        let corners = laplace_split(5000, 10, 1.1);
        let Ok(axis) = Calibrator::fit(Family::Laplace, &corners, ScalingObjective::MeanZ2) else {
            panic!("fit failed");
        };
        let cal = BoxCalibration {
            fitted_on: "train".into(),
            n_boxes: 5000,
            recovery: "correlated".into(),
            share: Some(crate::recovery::SharedShare {
                translation: 0.5,
                size: 0.3,
                yaw: 0.1,
            }),
            params: ParamCalibrators::from_array(std::array::from_fn(|_| a.clone())),
            corner_axes: AxisCalibrators {
                x: axis.clone(),
                y: axis.clone(),
                z: axis,
            },
        };
        assert!(cal.validate().is_ok());
        let Ok(json) = serde_json::to_string(&cal) else {
            panic!("serialise failed");
        };
        let Ok(back) = serde_json::from_str::<BoxCalibration>(&json) else {
            panic!("deserialise failed");
        };
        // serde_json's float parsing is exact to within an ulp: compare the values so.
        let (x, y) = (&back.params.l, &cal.params.l);
        assert_eq!((back.fitted_on.as_str(), back.share), ("train", cal.share));
        assert_relative_eq!(x.scaling.factor, y.scaling.factor, max_relative = 1e-15);
        assert_relative_eq!(
            x.isotonic.second_moment_factor,
            y.isotonic.second_moment_factor,
            max_relative = 1e-15
        );
        assert_eq!(x.isotonic.raw.len(), y.isotonic.raw.len());
        for (u, v) in x.isotonic.raw.iter().zip(&y.isotonic.raw) {
            assert_relative_eq!(u, v, max_relative = 1e-15);
        }
        assert!(back.validate().is_ok());
        // A wrong family or broken knots are rejected.
        let mut bad = cal.clone();
        bad.params.h.family = Family::Laplace;
        assert!(bad.validate().is_err());
        let mut bad = cal;
        bad.corner_axes.y.isotonic.raw.swap(1, 2);
        assert!(bad.validate().is_err());
    }

    #[test]
    fn pav_hand_values() {
        let Ok(f) = pav(&[1.0, 3.0, 2.0, 4.0, 0.0], &[1.0; 5]) else {
            panic!("pav failed");
        };
        // (3, 2) pool to 2.5; then (4, 0) to 2, which violates 2.5 and pools to 7/3 ... all
        // four last: (3 + 2 + 4 + 0) / 4 = 2.25.
        assert_eq!(f, vec![1.0, 2.25, 2.25, 2.25, 2.25]);
        let Ok(g) = pav(&[2.0, 1.0], &[3.0, 1.0]) else {
            panic!("pav failed");
        };
        assert_eq!(g, vec![1.75, 1.75]);
        assert!(pav(&[1.0], &[0.0]).is_err());
        assert!(pav(&[1.0, 2.0], &[1.0]).is_err());
    }

    #[test]
    fn isotonic_map_inverts_and_gives_consistent_intervals() {
        let train = gaussian_split(8000, 21, 1.8, true);
        let Ok(m) = IsotonicCdf::fit(Family::Gaussian, &train) else {
            panic!("fit failed");
        };
        for u in [0.01, 0.05, 0.3, 0.5, 0.77, 0.99] {
            assert_relative_eq!(m.map(m.inverse(u)), u, epsilon = 1e-12);
        }
        assert_eq!((m.map(0.0), m.map(1.0)), (0.0, 1.0));
        // The calibrated CDF at the interval ends is (1 -+ level) / 2.
        let pred = 0.09;
        for level in [0.5, 0.9, 0.95] {
            let Ok((lo, hi)) = m.interval(Family::Gaussian, pred, level) else {
                panic!("interval failed");
            };
            assert!(lo < 0.0 && hi > 0.0);
            let at = |r: f64| m.cdf(Family::Gaussian, &Sample { pred, residual: r });
            assert_relative_eq!(at(lo), 0.5 * (1.0 - level), epsilon = 1e-9);
            assert_relative_eq!(at(hi), 0.5 * (1.0 + level), epsilon = 1e-9);
        }
        assert!(m.interval(Family::Gaussian, pred, 1.0).is_err());
        // The second moment matches the training sample's mean z^2 (the map is its empirical
        // CDF, up to thinning and the plotting position).
        let mz2 = train
            .iter()
            .map(|s| s.z(Family::Gaussian).powi(2))
            .sum::<f64>()
            / 8000.0;
        assert_relative_eq!(m.second_moment_factor, mz2, max_relative = 0.05);
        // The identity map's factor is 1 for both families.
        let id = IsotonicCdf::identity();
        for f in [Family::Gaussian, Family::Laplace] {
            assert_relative_eq!(id.compute_second_moment_factor(f), 1.0, epsilon = 1e-12);
        }
    }

    #[test]
    fn special_functions() {
        for p in [1e-12, 1e-6, 0.001, 0.02425, 0.1, 0.5, 0.8, 0.975, 0.999_999] {
            let z = normal_quantile(p);
            assert_relative_eq!(Family::Gaussian.cdf(z), p, max_relative = 1e-12);
        }
        assert_relative_eq!(
            normal_quantile(0.975),
            1.959_963_984_540_054,
            epsilon = 1e-12
        );
        for p in [0.01, 0.3, 0.5, 0.9] {
            assert_relative_eq!(
                Family::Laplace.cdf(Family::Laplace.quantile(p)),
                p,
                epsilon = 1e-14
            );
        }
        // Partial second moments: 0, half and all of the variance.
        for f in [Family::Gaussian, Family::Laplace] {
            assert_eq!(f.partial_second_moment(f64::NEG_INFINITY), 0.0);
            assert_relative_eq!(
                f.partial_second_moment(0.0),
                f.standard_variance() / 2.0,
                epsilon = 1e-15
            );
            assert_relative_eq!(
                f.partial_second_moment(40.0),
                f.standard_variance(),
                epsilon = 1e-12
            );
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
    fn a_section_applies_its_factors_to_the_correlated_recovery_and_names_bad_fields() {
        let b = crate::Box3::from_kitti(1.5, 1.6, 3.9, 1.0, 1.6, 20.0, 0.2);
        let scales: crate::CornerScales = [[0.1, 0.05, 0.2]; 8];
        let share =
            crate::recovery::SharedShare::new(0.3, 0.2, 0.1).unwrap_or_else(|e| panic!("{e}"));
        let cal = |k: f64, fam: Family| Calibrator {
            scaling: VarianceScaling { factor: k },
            ..Calibrator::identity(fam)
        };
        let mut sec = CalibrationSection {
            method: CalibrationMethod::Scaling,
            dataset: "d".into(),
            split: "calib".into(),
            n_boxes: 5,
            matching: MatchingRule {
                min_iou: 0.5,
                rule: "r".into(),
            },
            maps: BoxCalibration {
                fitted_on: "calib".into(),
                n_boxes: 5,
                recovery: "correlated".into(),
                share: Some(share),
                params: ParamCalibrators::from_array(std::array::from_fn(|p| {
                    cal(1.0 + p as f64, Family::Gaussian)
                })),
                corner_axes: AxisCalibrators {
                    x: cal(4.0, Family::Laplace),
                    y: cal(1.0, Family::Laplace),
                    z: cal(0.25, Family::Laplace),
                },
            },
        };
        assert!(sec.validate().is_ok());
        let Ok(c) = sec.apply(&b, &scales) else {
            panic!("apply failed");
        };
        let Ok(rec) = crate::recovery::correlated(&b, &scales, &share) else {
            panic!("recovery failed");
        };
        for p in 0..7 {
            assert_relative_eq!(c.recovered[p], rec.covariance[(p, p)]);
            assert_relative_eq!(c.variances[p], (1.0 + p as f64) * rec.covariance[(p, p)]);
            assert_relative_eq!(c.covariance[p][p], c.variances[p]);
        }
        assert_relative_eq!(
            c.covariance[0][2],
            (3.0f64).sqrt() * rec.covariance[(0, 2)],
            max_relative = 1e-12
        );
        assert_relative_eq!(c.scales[3][0], 0.2);
        assert_relative_eq!(c.scales[3][1], 0.05);
        assert_relative_eq!(c.scales[3][2], 0.1);
        sec.maps.params.l.scaling.factor = f64::NAN;
        let e = sec
            .validate()
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(
            e.contains("calibration.maps.params.l.scaling.factor"),
            "{e}"
        );
        sec.maps.params.l.scaling.factor = 1.0;
        sec.n_boxes = 4;
        let e = sec
            .validate()
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(e.contains("calibration.n_boxes"), "{e}");
    }
}
