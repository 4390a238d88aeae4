//! The univariate Laplace distribution of the paper's uncertainty model (Section III, eq. 2-3).
//!
//! Every one of the 24 corner components (corner `k` in the order of [`crate::box3`],
//! component `j` = camera-rect x, y, z) is modelled as an independent Laplace variable with
//! location `mu` (the predicted component, metres) and scale ("diversity") `b > 0` (metres):
//!
//! ```text
//!   p(x | mu, b) = exp(-|x - mu| / b) / (2 b),      Var = 2 b^2,   Std = sqrt(2) b
//! ```
//!
//! The network predicts the *log-scale* `s = ln b`; the loss is the negative log likelihood
//! `NLL = ln(2 b) + |x - mu| / b = s + ln 2 + |x - mu| exp(-s)` (see [`nll`]).
//!
//! Scalar functions take `b` (or `s`) directly and do not validate it: `b` must be finite and
//! `> 0` (a non-positive `b` gives NaN or infinities). [`Laplace`] validates on construction.
//! Functions taking a probability `p` return [`CoreError::OutOfRange`] for `p` outside their
//! domain.

use crate::error::{CoreError, Result};
use std::f64::consts::LN_2;

/// The 24 Laplace scales `b` (metres) of a box: `scales[k][j]` is corner `k` (order of
/// [`crate::box3`]), component `j` (0 = x, 1 = y, 2 = z of the camera rect frame). The
/// variance of that component is `2 b^2`.
pub type CornerScales = [[f64; 3]; 8];

/// Negative log likelihood of `x` under `Laplace(mu, b = exp(s))`, in nats:
/// `s + ln 2 + |x - mu| exp(-s)`.
///
/// ```
/// use cu_core::laplace::{nll, pdf};
///
/// // b = 1 (s = 0), residual 1: ln 2 + 1.
/// assert!((nll(1.5, 0.5, 0.0) - (2f64.ln() + 1.0)).abs() < 1e-15);
/// // It is -ln of the density.
/// let (x, mu, b) = (0.3, -0.2, 0.7f64);
/// assert!((nll(x, mu, b.ln()) + pdf(x, mu, b).ln()).abs() < 1e-14);
/// // Finite for large log scales; a zero residual adds exactly 0 whatever s is.
/// assert!(nll(1.0, 0.0, -700.0).is_finite());
/// assert_eq!(nll(0.0, 0.0, -800.0), -800.0 + 2f64.ln());
/// ```
///
/// Numerics: working in `s` avoids `ln(2 b)` of a tiny `b`. The residual term is computed as
/// `|x - mu| * exp(-s)` when `exp(-s)` is a normal finite number (always the case for
/// `s` in [-700, 700], which includes the network's usual clamp [-50, 50]) and otherwise as
/// `exp(ln|x - mu| - s)`, so neither an overflowing `exp(-s)` nor `0 * inf` can occur; a zero
/// residual contributes exactly 0. The result is finite whenever the exact value is below
/// `f64::MAX` (e.g. every `s` in [-50, 50] with `|x - mu| < 3e286`), `+inf` only when the
/// exact value itself overflows, and NaN only for NaN input.
pub fn nll(x: f64, mu: f64, s: f64) -> f64 {
    s + LN_2 + scaled_residual(x - mu, s)
}

/// `|r| exp(-s)` without intermediate overflow (see [`nll`]).
fn scaled_residual(r: f64, s: f64) -> f64 {
    let r = r.abs();
    if r == 0.0 {
        return 0.0;
    }
    let e = (-s).exp();
    if e.is_normal() {
        r * e
    } else {
        (r.ln() - s).exp()
    }
}

/// Gradient of [`nll`] with respect to `(mu, s)`:
/// `(-sign(x - mu) exp(-s), 1 - |x - mu| exp(-s))` (with `sign(0) = 0`).
pub fn nll_grad(x: f64, mu: f64, s: f64) -> (f64, f64) {
    let r = x - mu;
    let sign = if r > 0.0 {
        1.0
    } else if r < 0.0 {
        -1.0
    } else {
        0.0
    };
    let e = if r == 0.0 { 0.0 } else { (-s).exp() };
    (-sign * e, 1.0 - scaled_residual(r, s))
}

/// Variance `2 b^2` of `Laplace(mu, b)`, square metres.
pub fn variance(b: f64) -> f64 {
    2.0 * b * b
}

/// Variance `2 exp(2 s)` from the log-scale `s = ln b`.
pub fn variance_from_log_scale(s: f64) -> f64 {
    2.0 * (2.0 * s).exp()
}

/// Standard deviation `sqrt(2) b`.
pub fn std_dev(b: f64) -> f64 {
    std::f64::consts::SQRT_2 * b
}

/// The scale `b = sqrt(var / 2)` of a Laplace variable with variance `var`.
pub fn scale_from_variance(var: f64) -> f64 {
    (var / 2.0).sqrt()
}

/// Probability density `exp(-|x - mu| / b) / (2 b)`, per metre.
pub fn pdf(x: f64, mu: f64, b: f64) -> f64 {
    (-(x - mu).abs() / b).exp() / (2.0 * b)
}

/// Cumulative distribution `P(X <= x)`: `exp((x - mu) / b) / 2` below `mu`,
/// `1 - exp(-(x - mu) / b) / 2` from `mu` on.
pub fn cdf(x: f64, mu: f64, b: f64) -> f64 {
    let t = (x - mu) / b;
    if t < 0.0 {
        0.5 * t.exp()
    } else {
        1.0 - 0.5 * (-t).exp()
    }
}

/// Two-sided coverage `P(|X - mu| <= t) = 1 - exp(-t / b)` of the interval `mu ± t`
/// (0 for `t <= 0`). Computed with `expm1` so that small `t / b` keeps full precision.
pub fn coverage(t: f64, b: f64) -> f64 {
    if t <= 0.0 { 0.0 } else { -(-t / b).exp_m1() }
}

/// Quantile (inverse CDF): the `x` with `P(X <= x) = p`:
///
/// ```
/// use cu_core::CoreError;
/// use cu_core::laplace::{cdf, quantile};
///
/// assert_eq!(quantile(0.5, 3.0, 2.0)?, 3.0);
/// let x = quantile(0.9, 1.0, 0.5)?;
/// assert!((cdf(x, 1.0, 0.5) - 0.9).abs() < 1e-12);
/// // A probability outside [0, 1] is an error a caller can branch on.
/// assert!(matches!(quantile(1.5, 0.0, 1.0), Err(CoreError::OutOfRange { .. })));
/// # Ok::<(), CoreError>(())
/// ```
///
/// `mu + b ln(2 p)` for `p < 1/2`, `mu - b ln(2 (1 - p))` otherwise.
/// `p = 0` gives `-inf` and `p = 1` gives `+inf`.
///
/// # Errors
/// [`CoreError::OutOfRange`] if `p` is not in `[0, 1]` (or is NaN).
pub fn quantile(p: f64, mu: f64, b: f64) -> Result<f64> {
    check_probability(p, "quantile", true)?;
    Ok(if p < 0.5 {
        mu + b * (2.0 * p).ln()
    } else {
        mu - b * (2.0 * (1.0 - p)).ln()
    })
}

/// Half-width `t = -b ln(1 - p)` of the central interval `mu ± t` that holds probability `p`
/// (the inverse of [`coverage`]); metres. `p = 0` gives 0.
///
/// # Errors
/// [`CoreError::OutOfRange`] if `p` is not in `[0, 1)` (or is NaN).
pub fn interval_half_width(p: f64, b: f64) -> Result<f64> {
    check_probability(p, "interval level", false)?;
    Ok(-b * (-p).ln_1p())
}

fn check_probability(p: f64, what: &str, one_allowed: bool) -> Result<()> {
    let ok = if one_allowed {
        (0.0..=1.0).contains(&p)
    } else {
        (0.0..1.0).contains(&p)
    };
    if ok {
        Ok(())
    } else {
        Err(CoreError::OutOfRange {
            what: format!("Laplace {what}: probability"),
            expected: if one_allowed {
                "in [0, 1]"
            } else {
                "in [0, 1)"
            },
            value: p,
        })
    }
}

/// A Laplace distribution with location `mu` (metres) and scale `b > 0` (metres).
///
/// ```
/// use cu_core::{CoreError, Laplace};
///
/// let d = Laplace::new(0.0, 0.5)?;
/// assert_eq!(d.variance(), 0.5); // 2 b^2
/// // The central interval holding 90 %: mu +- b ln 10.
/// let t = d.interval_half_width(0.9)?;
/// assert!((t - 0.5 * 10f64.ln()).abs() < 1e-12);
/// assert!((d.coverage(t) - 0.9).abs() < 1e-12);
/// // The network predicts log scales.
/// let e = Laplace::from_log_scale(0.0, 0.5f64.ln())?;
/// assert!((e.b - 0.5).abs() < 1e-15);
/// // A scale that is not > 0 is refused.
/// assert!(matches!(
///     Laplace::new(0.0, -1.0),
///     Err(CoreError::OutOfRange { expected: "finite and > 0", .. })
/// ));
/// # Ok::<(), CoreError>(())
/// ```
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Laplace {
    /// Location (mean, median and mode), metres.
    pub mu: f64,
    /// Scale ("diversity"), metres, finite and `> 0`.
    pub b: f64,
}

impl Laplace {
    /// A Laplace distribution.
    ///
    /// # Errors
    /// [`CoreError::NonFinite`] unless `mu` is finite, [`CoreError::OutOfRange`] unless `b`
    /// is finite and `> 0`.
    pub fn new(mu: f64, b: f64) -> Result<Self> {
        if !mu.is_finite() {
            return Err(CoreError::NonFinite {
                what: "Laplace location mu".into(),
                value: mu,
            });
        }
        if !b.is_finite() || b <= 0.0 {
            return Err(CoreError::OutOfRange {
                what: "Laplace scale b".into(),
                expected: "finite and > 0",
                value: b,
            });
        }
        Ok(Self { mu, b })
    }

    /// From the log-scale `s = ln b` the network predicts.
    ///
    /// # Errors
    /// As [`Laplace::new`] (e.g. `s` so large that `exp(s)` overflows, or so small that it
    /// underflows to 0).
    pub fn from_log_scale(mu: f64, s: f64) -> Result<Self> {
        Self::new(mu, s.exp())
    }

    /// The log-scale `s = ln b`.
    pub fn log_scale(&self) -> f64 {
        self.b.ln()
    }

    /// Variance `2 b^2`.
    pub fn variance(&self) -> f64 {
        variance(self.b)
    }

    /// Standard deviation `sqrt(2) b`.
    pub fn std_dev(&self) -> f64 {
        std_dev(self.b)
    }

    /// Density at `x`, see [`pdf`].
    pub fn pdf(&self, x: f64) -> f64 {
        pdf(x, self.mu, self.b)
    }

    /// `P(X <= x)`, see [`cdf`].
    pub fn cdf(&self, x: f64) -> f64 {
        cdf(x, self.mu, self.b)
    }

    /// Negative log likelihood of `x`, see [`nll`].
    pub fn nll(&self, x: f64) -> f64 {
        nll(x, self.mu, self.log_scale())
    }

    /// `P(|X - mu| <= t)`, see [`coverage`].
    pub fn coverage(&self, t: f64) -> f64 {
        coverage(t, self.b)
    }

    /// Inverse CDF, see [`quantile`]. With `p` uniform in (0, 1) this samples the
    /// distribution.
    ///
    /// # Errors
    /// [`CoreError::OutOfRange`] if `p` is not in `[0, 1]`.
    pub fn quantile(&self, p: f64) -> Result<f64> {
        quantile(p, self.mu, self.b)
    }

    /// Half-width of the central interval of level `p`, see [`interval_half_width`].
    ///
    /// # Errors
    /// [`CoreError::OutOfRange`] if `p` is not in `[0, 1)`.
    pub fn interval_half_width(&self, p: f64) -> Result<f64> {
        interval_half_width(p, self.b)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn nll_hand_values() {
        // b = 1: ln 2 + |x - mu|.
        assert_relative_eq!(nll(1.5, 0.5, 0.0), LN_2 + 1.0, epsilon = 1e-15);
        // b = 2 (s = ln 2), residual 3: ln 4 + 1.5.
        assert_relative_eq!(nll(-1.0, 2.0, LN_2), 4f64.ln() + 1.5, epsilon = 1e-14);
        // b = 0.5, residual 0: ln 1 = 0.
        assert_relative_eq!(nll(7.0, 7.0, -LN_2), 0.0, epsilon = 1e-15);
        // Equals -ln pdf.
        let (x, mu, b) = (0.3, -0.2, 0.7f64);
        assert_relative_eq!(nll(x, mu, b.ln()), -pdf(x, mu, b).ln(), epsilon = 1e-14);
    }

    #[test]
    fn nll_is_finite_for_extreme_log_scales_and_residuals() {
        for s in [-50.0, -10.0, 0.0, 10.0, 50.0] {
            for r in [0.0, 1e-300, 1e-3, 1.0, 1e6, 1e30, 1e250] {
                let v = nll(r, 0.0, s);
                assert!(v.is_finite(), "nll({r}, 0, {s}) = {v}");
            }
        }
        // s = -50: 1e6 * e^50 = 5.18470552858707e27.
        assert_relative_eq!(
            nll(1e6, 0.0, -50.0),
            1e6 * 50f64.exp(),
            max_relative = 1e-14
        );
        // Beyond the range of exp(-s): no 0 * inf, no spurious overflow.
        assert_relative_eq!(nll(0.0, 0.0, -800.0), -800.0 + LN_2);
        let v = nll(1e-300, 0.0, -800.0); // 1e-300 * e^800 = e^(800 - 690.78)
        assert!(v.is_finite() && v > 1e47);
        assert_relative_eq!(nll(5.0, 0.0, 800.0), 800.0 + LN_2);
        // Only an exact overflow is infinite.
        let v = nll(1e300, 0.0, -50.0);
        assert!(v.is_infinite() && v > 0.0);
    }

    #[test]
    fn nll_grad_matches_finite_differences() {
        let (x, mu, s) = (0.8, 0.1, -0.3);
        let (gm, gs) = nll_grad(x, mu, s);
        let h = 1e-6;
        let fm = (nll(x, mu + h, s) - nll(x, mu - h, s)) / (2.0 * h);
        let fs = (nll(x, mu, s + h) - nll(x, mu, s - h)) / (2.0 * h);
        assert_relative_eq!(gm, fm, epsilon = 1e-7);
        assert_relative_eq!(gs, fs, epsilon = 1e-7);
        assert_eq!(nll_grad(1.0, 1.0, 0.0), (0.0, 1.0));
    }

    #[test]
    fn moments() {
        assert_relative_eq!(variance(0.5), 0.5);
        assert_relative_eq!(variance_from_log_scale(0.5f64.ln()), 0.5, epsilon = 1e-15);
        assert_relative_eq!(std_dev(1.0), 2f64.sqrt());
        assert_relative_eq!(scale_from_variance(variance(0.37)), 0.37, epsilon = 1e-15);
    }

    #[test]
    fn pdf_cdf_hand_values() {
        assert_relative_eq!(pdf(0.0, 0.0, 1.0), 0.5);
        assert_relative_eq!(pdf(2.0, 1.0, 0.5), (-2f64).exp(), epsilon = 1e-15);
        assert_relative_eq!(cdf(0.0, 0.0, 1.0), 0.5);
        assert_relative_eq!(
            cdf(1.0, 0.0, 1.0),
            1.0 - 0.5 * (-1f64).exp(),
            epsilon = 1e-15
        );
        assert_relative_eq!(cdf(-2.0, 0.0, 2.0), 0.5 * (-1f64).exp(), epsilon = 1e-15);
        // Symmetry.
        assert_relative_eq!(
            cdf(1.3, 0.4, 0.7) + cdf(-0.5, 0.4, 0.7),
            1.0,
            epsilon = 1e-15
        );
    }

    #[test]
    fn coverage_and_half_width() {
        // P(|X - mu| <= b) = 1 - 1/e.
        assert_relative_eq!(coverage(0.3, 0.3), 1.0 - (-1f64).exp(), epsilon = 1e-15);
        assert_relative_eq!(coverage(-1.0, 1.0), 0.0);
        // Agrees with the CDF.
        let (mu, b, t) = (2.0, 0.4, 0.9);
        assert_relative_eq!(
            coverage(t, b),
            cdf(mu + t, mu, b) - cdf(mu - t, mu, b),
            epsilon = 1e-15
        );
        // 95 %: b ln 20.
        assert_relative_eq!(
            interval_half_width(0.95, 0.2).unwrap_or(f64::NAN),
            0.2 * 20f64.ln(),
            epsilon = 1e-14
        );
        assert_eq!(interval_half_width(0.0, 1.0).ok(), Some(0.0));
        for p in [1e-12, 0.1, 0.5, 0.9, 0.999_999] {
            let t = interval_half_width(p, 0.7).unwrap_or(f64::NAN);
            assert_relative_eq!(coverage(t, 0.7), p, max_relative = 1e-12);
        }
        for p in [1.0, -0.1, f64::NAN] {
            let e = interval_half_width(p, 1.0);
            assert!(
                matches!(&e, Err(CoreError::OutOfRange { expected: "in [0, 1)", value, .. }) if value.to_bits() == p.to_bits()),
                "{e:?}"
            );
        }
    }

    #[test]
    fn quantile_inverts_cdf() {
        assert_eq!(quantile(0.5, 3.0, 2.0).ok(), Some(3.0));
        // p = 0.25: mu + b ln 0.5.
        assert_relative_eq!(
            quantile(0.25, 1.0, 2.0).unwrap_or(f64::NAN),
            1.0 - 2.0 * LN_2,
            epsilon = 1e-15
        );
        assert_relative_eq!(
            quantile(0.75, 1.0, 2.0).unwrap_or(f64::NAN),
            1.0 + 2.0 * LN_2,
            epsilon = 1e-15
        );
        for p in [1e-9, 0.01, 0.3, 0.5, 0.7, 0.99, 1.0 - 1e-9] {
            let x = quantile(p, -0.4, 0.3).unwrap_or(f64::NAN);
            assert_relative_eq!(cdf(x, -0.4, 0.3), p, max_relative = 1e-9);
        }
        assert_eq!(quantile(0.0, 0.0, 1.0).ok(), Some(f64::NEG_INFINITY));
        assert_eq!(quantile(1.0, 0.0, 1.0).ok(), Some(f64::INFINITY));
        for p in [1.5, f64::NAN] {
            let e = quantile(p, 0.0, 1.0);
            assert!(
                matches!(
                    &e,
                    Err(CoreError::OutOfRange {
                        expected: "in [0, 1]",
                        ..
                    })
                ),
                "{e:?}"
            );
        }
    }

    #[test]
    fn struct_validates_and_delegates() {
        let bad_scale = |r: Result<Laplace>| matches!(r, Err(CoreError::OutOfRange { .. }));
        assert!(bad_scale(Laplace::new(0.0, 0.0)));
        assert!(bad_scale(Laplace::new(0.0, -1.0)));
        assert!(bad_scale(Laplace::new(0.0, f64::INFINITY)));
        assert!(bad_scale(Laplace::from_log_scale(0.0, -800.0)));
        assert!(matches!(
            Laplace::new(f64::NAN, 1.0),
            Err(CoreError::NonFinite { .. })
        ));
        let Ok(d) = Laplace::from_log_scale(1.0, 0.5f64.ln()) else {
            panic!("valid Laplace rejected");
        };
        assert_relative_eq!(d.b, 0.5, epsilon = 1e-15);
        assert_relative_eq!(d.log_scale(), 0.5f64.ln(), epsilon = 1e-15);
        assert_relative_eq!(d.variance(), 0.5, epsilon = 1e-15);
        assert_relative_eq!(d.std_dev(), 0.5f64.sqrt(), epsilon = 1e-15);
        assert_relative_eq!(d.pdf(1.0), 1.0, epsilon = 1e-15);
        assert_relative_eq!(d.cdf(1.0), 0.5);
        assert_relative_eq!(d.nll(1.5), -(d.pdf(1.5).ln()), epsilon = 1e-14);
        assert_relative_eq!(d.coverage(0.5), 1.0 - (-1f64).exp(), epsilon = 1e-15);
        assert_relative_eq!(
            d.quantile(0.9).unwrap_or(f64::NAN),
            1.0 - 0.5 * 0.2f64.ln(),
            epsilon = 1e-15
        );
        assert_relative_eq!(
            d.interval_half_width(0.5).unwrap_or(f64::NAN),
            0.5 * LN_2,
            epsilon = 1e-15
        );
    }
}
