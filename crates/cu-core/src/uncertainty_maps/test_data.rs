//! Seeded samples of known mis-calibration, shared by the tests of the parts.

use super::family::Sample;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use std::f64::consts::SQRT_2;

fn laplace_draw(rng: &mut ChaCha8Rng, b: f64) -> f64 {
    let u: f64 = rng.random_range(-0.5..0.5);
    -b * u.signum() * (1.0 - 2.0 * u.abs()).ln()
}

/// Gaussian predictions with varied variances; the actual errors have `k` times the
/// predicted variance (`k > 1`: over-confident). `laplace_errors`: the errors are
/// Laplace (heavier tails) with that variance.
pub(super) fn gaussian_split(n: usize, seed: u64, k: f64, laplace_errors: bool) -> Vec<Sample> {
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
pub(super) fn laplace_split(n: usize, seed: u64, k: f64) -> Vec<Sample> {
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
