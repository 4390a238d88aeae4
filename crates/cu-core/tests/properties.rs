//! Properties of the uncertainty maths on arbitrary input (proptest):
//!
//! - the Laplace NLL ([`laplace::nll`]) is finite wherever its exact value is representable,
//!   `+inf` only where that value overflows, and never NaN for finite input;
//! - the [`wls`] covariance is symmetric positive definite;
//! - the [`pairs`] variance is at least the [`wls`] variance of every parameter
//!   (Gauss-Markov), and the paper's midpoint rule only raises it.
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use cu_core::Box3;
use cu_core::laplace::{self, CornerScales};
use cu_core::recovery::{MidpointRule, PARAM_NAMES, ParamVariances, pairs, wls};
use proptest::prelude::*;
use std::f64::consts::{LN_2, PI};

const CASES: u32 = 2_000;

fn config() -> ProptestConfig {
    ProptestConfig {
        cases: CASES,
        failure_persistence: None,
        ..ProptestConfig::default()
    }
}

/// Any finite `f64`: every sign, exponent and subnormals, zeros included.
fn finite() -> impl Strategy<Value = f64> {
    prop::num::f64::NORMAL | prop::num::f64::SUBNORMAL | prop::num::f64::ZERO
}

/// `ln` of the largest finite `f64` (709.78...).
fn ln_max() -> f64 {
    f64::MAX.ln()
}

/// `(x, mu)`, both finite: `x` any finite value and `mu` equal to it, near it or anywhere,
/// so that zero, small and overflowing residuals all occur.
fn residual_pair() -> impl Strategy<Value = (f64, f64)> {
    (
        finite(),
        prop_oneof![Just(0.0), -10.0..10.0f64, finite()],
        finite(),
        any::<bool>(),
    )
        .prop_map(|(x, d, other, independent)| {
            let mu = if independent { other } else { x - d };
            (x, if mu.is_finite() { mu } else { x })
        })
}

/// A log-scale `s`: any finite value, or one around the range where `e^-s` overflows.
fn log_scale() -> impl Strategy<Value = f64> {
    prop_oneof![finite(), -800.0..800.0f64]
}

/// A box of any plausible size, place and heading (sizes from 0.2 m to 20 m).
fn any_box() -> impl Strategy<Value = Box3> {
    (
        (0.2..20.0f64, 0.2..20.0f64, 0.2..20.0f64),
        (-60.0..60.0f64, -5.0..5.0f64, -80.0..80.0f64),
        -PI..PI,
    )
        .prop_map(|((h, w, l), (x, y, z), ry)| Box3::from_kitti(h, w, l, x, y, z, ry))
}

/// 24 Laplace scales, each log-uniform over four decades (1 mm to 10 m), independently: the
/// corners of one box may differ by a factor 10^4.
fn any_scales() -> impl Strategy<Value = CornerScales> {
    prop::array::uniform8(prop::array::uniform3(
        (1e-3f64.ln()..10f64.ln()).prop_map(f64::exp),
    ))
}

proptest! {
    #![proptest_config(config())]

    /// For any finite `x`, `mu`, `s`: never NaN; at least `s + ln 2` (the residual term is
    /// never negative); finite whenever the exact value is clearly representable (the
    /// residual `|x - mu|` itself finite and `ln|x - mu| - s` below `ln(f64::MAX)` by a
    /// margin), and `+inf` only when the exact value overflows. "Finite for any finite
    /// input" is not true as stated: `s = -710, x - mu = 1` has the exact value
    /// `e^710 + ... > f64::MAX` (see [`nll_overflows_only_where_its_value_does`]).
    #[test]
    fn nll_is_finite_wherever_its_value_is_representable(
        (x, mu) in residual_pair(), s in log_scale(),
    ) {
        let v = laplace::nll(x, mu, s);
        prop_assert!(!v.is_nan(), "nll({x}, {mu}, {s}) is NaN");
        prop_assert!(v >= s + LN_2 || (s + LN_2).is_infinite(), "nll({x}, {mu}, {s}) = {v}");
        let r = (x - mu).abs();
        if r.is_finite() && (r == 0.0 || r.ln() - s < ln_max() - 1.0) && (s + LN_2).is_finite() {
            prop_assert!(v.is_finite(), "nll({x}, {mu}, {s}) = {v}");
        }
        if v.is_infinite() {
            prop_assert!(v > 0.0);
            prop_assert!(!r.is_finite() || r.ln() - s > ln_max() - 1.0, "nll({x}, {mu}, {s}) = {v}");
        }
    }

    /// Over the network's log-scale clamp `s` in [-50, 50] and any residual up to 1e286 m,
    /// the NLL is finite, equal to `s + ln 2 + |x - mu| e^-s` to rounding.
    #[test]
    fn nll_is_finite_over_the_trained_range(
        x in -1e286..1e286f64, mu in -1e286..1e286f64, s in -50.0..50.0f64,
    ) {
        let v = laplace::nll(x, mu, s);
        prop_assert!(v.is_finite(), "nll({x}, {mu}, {s}) = {v}");
        let want = s + LN_2 + (x - mu).abs() * (-s).exp();
        prop_assert!((v - want).abs() <= 1e-12 * want.abs().max(1.0), "{v} vs {want}");
    }

    /// The WLS covariance `(J^T W J)^-1` is symmetric (to rounding, relative to the
    /// diagonal) and positive definite: its Cholesky factorisation exists and every
    /// eigenvalue is positive.
    #[test]
    fn wls_covariance_is_symmetric_positive_definite(b in any_box(), scales in any_scales()) {
        let cov = wls(&b, &scales).unwrap();
        for i in 0..7 {
            prop_assert!(cov[(i, i)] > 0.0 && cov[(i, i)].is_finite(), "{cov}");
            for j in 0..i {
                let scale = (cov[(i, i)] * cov[(j, j)]).sqrt();
                prop_assert!(
                    (cov[(i, j)] - cov[(j, i)]).abs() <= 1e-9 * scale,
                    "({i}, {j}): {} vs {}", cov[(i, j)], cov[(j, i)]
                );
            }
        }
        let sym = (cov + cov.transpose()) / 2.0;
        prop_assert!(sym.cholesky().is_some(), "not positive definite: {sym}");
        let eig = sym.symmetric_eigenvalues();
        prop_assert!(eig.iter().all(|&e| e > 0.0), "eigenvalues {eig}");
    }

    /// Gauss-Markov: every pair measurement of [`pairs`] is a linear function of the corner
    /// components that equals its parameter for every box (to first order: unbiased), and
    /// the fused value is their inverse-variance weighted mean, so its variance is at least
    /// the WLS (best linear unbiased) variance of that parameter. True for every valid
    /// input; the test allows 1e-9 relative for rounding. The paper's midpoint rule (1/2
    /// instead of 1/4) only raises the location variances.
    #[test]
    fn pairs_variance_is_at_least_wls_per_parameter(b in any_box(), scales in any_scales()) {
        let w = ParamVariances::from_covariance(&wls(&b, &scales).unwrap()).to_array();
        let p = pairs(&b, &scales, MidpointRule::Correct).unwrap().variances.to_array();
        let paper = pairs(&b, &scales, MidpointRule::Paper).unwrap().variances.to_array();
        for i in 0..7 {
            prop_assert!(
                p[i] >= w[i] * (1.0 - 1e-9),
                "{}: pairs {} < wls {} (ratio {})", PARAM_NAMES[i], p[i], w[i], p[i] / w[i]
            );
            prop_assert!(paper[i] >= p[i], "{}: paper {} < correct {}", PARAM_NAMES[i], paper[i], p[i]);
        }
    }
}

/// The boundary itself: `e^709` is below `f64::MAX`, `e^710` above it, and a residual that
/// overflows `x - mu` overflows the NLL; a zero residual never does.
#[test]
fn nll_overflows_only_where_its_value_does() {
    assert!(laplace::nll(1.0, 0.0, -709.0).is_finite());
    let pos_inf = |v: f64| v.is_infinite() && v > 0.0;
    assert!(pos_inf(laplace::nll(1.0, 0.0, -710.0)));
    assert!(pos_inf(laplace::nll(f64::MAX, -f64::MAX, 0.0)));
    assert!(laplace::nll(3.0, 3.0, -1e300).is_finite());
    assert!(laplace::nll(1e300, 0.0, 1e300).is_finite());
    // e^-s underflows to a subnormal: the log-space branch.
    assert!(laplace::nll(1e-300, 0.0, 720.0).is_finite());
}
