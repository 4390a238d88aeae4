//! The distribution families of the predictions and the sample of one prediction: CDF,
//! density, quantile and partial moments of the standard normal and Laplace, and the checks
//! every fit and score applies to its samples.

use crate::error::{CoreError, Result};
use serde::{Deserialize, Serialize};
use std::f64::consts::{PI, SQRT_2};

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
    pub(super) fn standard_variance(self) -> f64 {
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

    /// The logarithm of the standard density, `ln f(z)`: `-z^2 / 2 - ln sqrt(2 pi)` or
    /// `-|z| - ln 2`, finite for every finite `z` (where `f(z)` itself underflows to 0 beyond
    /// `|z|` of about 38 for the Gaussian).
    pub fn ln_pdf(self, z: f64) -> f64 {
        match self {
            Self::Gaussian => -0.5 * z * z - 0.5 * (2.0 * PI).ln(),
            Self::Laplace => -z.abs() - std::f64::consts::LN_2,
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
    pub(super) fn partial_second_moment(self, z: f64) -> f64 {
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

    /// Whether the sample can be fitted on and scored: a finite spread `> 0` and a finite
    /// residual (what every fit and [`super::score()`] require of each sample).
    pub fn is_valid(&self) -> bool {
        self.pred.is_finite() && self.pred > 0.0 && self.residual.is_finite()
    }
}

/// Checks that `samples` is not empty and that every spread is finite and `> 0` and every
/// residual finite; `what` names the caller in the message.
pub(super) fn check_samples(samples: &[Sample], what: &str) -> Result<()> {
    if samples.is_empty() {
        return Err(CoreError::Invalid(format!("{what}: no samples")));
    }
    for (i, s) in samples.iter().enumerate() {
        if !s.is_valid() {
            return Err(CoreError::Invalid(format!(
                "{what}: sample {i} needs a finite spread > 0 and a finite residual, got \
                 spread {}, residual {}",
                s.pred, s.residual
            )));
        }
    }
    Ok(())
}

/// Checks that an interval level is in `(0, 1)`.
pub(super) fn check_level(level: f64) -> Result<()> {
    if level > 0.0 && level < 1.0 {
        Ok(())
    } else {
        Err(CoreError::Invalid(format!(
            "interval level must be in (0, 1), got {level}"
        )))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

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
}
