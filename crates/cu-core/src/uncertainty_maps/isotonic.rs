//! The isotonic CDF map of Kuleshov et al. (2018): pool-adjacent-violators on the empirical
//! CDF of the PIT values, knots thinned to [`MAX_KNOTS`], the calibrated CDF, intervals,
//! variance (closed-form second moment) and density.

use super::family::{Family, Sample, check_level, check_samples};
use crate::error::{CoreError, Result};
use serde::{Deserialize, Serialize};

/// The largest number of interior knots an [`IsotonicCdf`] keeps (thinned evenly by rank),
/// so that a map stays small in `model.json`.
pub const MAX_KNOTS: usize = 200;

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

    /// NLL of the truth under the calibrated density `R'(F(z)) f(z) / s`, nats, in log form
    /// (`ln s - ln R'(F(z)) - ln f(z)`), so a residual far in the tail gives a large finite
    /// NLL rather than the logarithm of an underflowed density.
    pub fn nll(&self, family: Family, sample: &Sample) -> f64 {
        let z = sample.z(family);
        family.scale(sample.pred).ln() - self.slope(family.cdf(z)).ln() - family.ln_pdf(z)
    }
}

/// Index `k` of the segment `[x[k], x[k + 1]]` holding `v` (`x` strictly increasing, `len >= 2`).
fn segment(x: &[f64], v: f64) -> usize {
    let k = x.partition_point(|a| *a <= v);
    k.saturating_sub(1).min(x.len() - 2)
}

/// The piecewise-linear interpolation through `(x[k], y[k])` at `v` (`x` strictly increasing).
fn interpolate(x: &[f64], y: &[f64], v: f64) -> f64 {
    let k = segment(x, v);
    let t = (v - x[k]) / (x[k + 1] - x[k]);
    y[k] + t * (y[k + 1] - y[k])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::uncertainty_maps::test_data::gaussian_split;
    use approx::assert_relative_eq;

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
}
