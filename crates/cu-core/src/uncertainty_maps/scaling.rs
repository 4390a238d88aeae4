//! Variance scaling: one factor `k` on a quantity's predicted variance (`sqrt(k)` on a
//! Laplace scale), fitted by mean `z^2` or maximum likelihood.

use super::family::{Family, Sample, check_level, check_samples};
use crate::error::{CoreError, Result};
use serde::{Deserialize, Serialize};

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
