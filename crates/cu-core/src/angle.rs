//! Angle wrapping, the one convention of the project: every angle (KITTI's `ry` and
//! `alpha`, decoded headings, differences of headings) is wrapped into **[-pi, pi)**.
//!
//! ```text
//! wrap_angle(a) = (a + pi) mod 2 pi - pi      (floor modulo: the result has the sign of 2 pi)
//! ```
//!
//! This is PyTorch's and numpy's `(a + pi) % (2 * pi) - pi` (`cumodels.geometry.wrap_angle`)
//! operation for operation, in the precision of its argument ([`Real`]: `f64` everywhere,
//! `f32` where the decode must match the network's float32 arithmetic). The shared vectors
//! `models/testdata/angles.json` pin the two sides bit for bit in both precisions.
//!
//! KITTI's files allow `ry` in [-pi, pi]; a label at exactly +pi reads back as -pi, the same
//! rotation. Rounding can give +pi itself when `a + pi` lies a few ulps below a multiple of
//! 2 pi (both sides alike): callers may rely on `-pi <= wrap_angle(a) <= pi`.

use std::ops::{Add, Rem, Sub};

/// A floating-point precision the conventions are defined in: `f32` or `f64`.
pub trait Real:
    Copy + PartialOrd + Add<Output = Self> + Sub<Output = Self> + Rem<Output = Self>
{
    /// pi, rounded to this precision.
    const PI: Self;
    /// 2 pi, rounded to this precision (exactly `2 * PI`).
    const TAU: Self;
    /// Zero.
    const ZERO: Self;
}

impl Real for f32 {
    const PI: Self = std::f32::consts::PI;
    const TAU: Self = std::f32::consts::TAU;
    const ZERO: Self = 0.0;
}

impl Real for f64 {
    const PI: Self = std::f64::consts::PI;
    const TAU: Self = std::f64::consts::TAU;
    const ZERO: Self = 0.0;
}

/// The floor modulo `a mod b` for `b > 0` (PyTorch's `remainder`, numpy's `%`): `a % b`
/// moved into `[0, b)` when it is negative (which can round to `b` itself).
#[inline]
fn floor_mod<F: Real>(a: F, b: F) -> F {
    let m = a % b;
    if m < F::ZERO { m + b } else { m }
}

/// Wraps an angle (radians) into [-pi, pi) (see the [module docs](self)): `f64` or `f32`.
/// A NaN stays NaN, an infinity gives NaN.
///
/// ```
/// use cu_core::angle::wrap_angle;
/// use std::f64::consts::PI;
///
/// assert!((wrap_angle(3.0 * PI / 2.0) + PI / 2.0).abs() < 1e-12);
/// assert_eq!(wrap_angle(PI), -PI);
/// assert_eq!(wrap_angle(0.25f32), 0.25f32);
/// assert!(wrap_angle(f64::INFINITY).is_nan());
/// ```
#[inline]
pub fn wrap_angle<F: Real>(a: F) -> F {
    floor_mod(a + F::PI, F::TAU) - F::PI
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    #[test]
    fn range_is_minus_pi_inclusive_pi_exclusive() {
        assert_eq!(wrap_angle(PI), -PI);
        assert_eq!(wrap_angle(-PI), -PI);
        assert_eq!(wrap_angle(3.0 * PI), -PI);
        assert_eq!(wrap_angle(0.5), 0.5);
        assert!((wrap_angle(-0.5 - 2.0 * PI) + 0.5).abs() < 1e-12);
        assert_eq!(wrap_angle(std::f32::consts::PI), -std::f32::consts::PI);
        assert!(wrap_angle(f64::NAN).is_nan() && wrap_angle(f64::INFINITY).is_nan());
    }

    proptest::proptest! {
        #[test]
        fn wraps_into_range_and_keeps_the_rotation(a in -1e3f64..1e3) {
            let w = wrap_angle(a);
            proptest::prop_assert!((-PI..=PI).contains(&w));
            proptest::prop_assert!((w.sin() - a.sin()).abs() < 1e-9);
            proptest::prop_assert!((w.cos() - a.cos()).abs() < 1e-9);
            let w32 = wrap_angle(a as f32);
            proptest::prop_assert!((-std::f32::consts::PI..=std::f32::consts::PI).contains(&w32));
        }
    }
}
