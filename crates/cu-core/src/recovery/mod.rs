//! Uncertainty recovery: from the 24 corner Laplace scales to the uncertainty of the 7 box
//! parameters `(x, y, z, h, w, l, ry)` (KITTI convention of [`Box3`]: `(x, y, z)` is the
//! bottom-face centre, metres; `ry` radians).
//!
//! Inputs everywhere: the predicted box (its corners are the Laplace means) and the
//! [`CornerScales`] `b[k][j]` (corner `k` in the order of [`crate::box3`], component `j` = x,
//! y, z of the camera rect frame). Each corner component is an independent Laplace variable
//! with variance `2 b^2` (paper, Section III).
//!
//! Two recoveries:
//!
//! - [`pairs`]: the paper's Section V. Disjoint corner pairs give individual measurements of
//!   each parameter, first-order error propagation gives their variances, and the Bayesian
//!   update `sigma^2 = 1 / sum_i(1 / sigma_i^2)` (the paper's eq. 13 written differently) fuses
//!   them. Because the pairs of one parameter share no corner, the measurements are
//!   independent and the fused value is exactly (to first order) the variance of the
//!   inverse-variance-weighted mean of the pair measurements. See [`pairs`] for the pairs.
//! - [`wls`]: the full 7x7 covariance `(J^T W J)^-1`, `W = diag(1 / (2 b^2))`, of the weighted
//!   least-squares fit of the box to the 24 corner components ([`fit_box_to_corners`]). By
//!   Gauss-Markov it is never larger than the `pairs` variance (also an unbiased linear
//!   estimator to first order), and it carries the correlations a tracker needs.
//!
//! A third recovery, [`correlated`], drops the independence of the 24 components: a box's
//! corner errors are strongly correlated (a translation error moves all 8 corners), which
//! makes `pairs` and `wls` over-confident. It models a shared translation / size / yaw error
//! plus independent corner noise (see [`correlated`] for the model and what it assumes), with
//! shares fitted on training data by [`fit_share`].
//!
//! Parameter order of every vector and matrix here: [`PARAM_NAMES`] = `x, y, z, h, w, l, ry`.

mod fit;
mod pairwise;
mod share_fit;
mod shared;

pub use fit::{
    CornerJacobian, ParamCovariance, corner_jacobian, fit_box_to_corners, perturb_corners,
    weights_from_scales, wls,
};
pub use pairwise::{
    BOTTOM_DIAGONAL_PAIRS, HEIGHT_PAIRS, LENGTH_PAIRS, MidpointRule, PairMeasurements,
    PairsRecovery, SPACE_DIAGONAL_PAIRS, WIDTH_PAIRS, bayes_fuse, pair_measurements, pairs,
};
pub use share_fit::{ShareFit, ShareObjective, ShareSample, fit_share};
pub use shared::{
    CorrelatedRecovery, GROUP_NAMES, NNLS_RIDGE, PARAM_GROUPS, SHARE_SUM_TOLERANCE, ShareBasis,
    SharedShare, correlated, share_basis,
};

use crate::box3::Box3;
use crate::error::{CoreError, Result};
use crate::laplace::{self, CornerScales};
use serde::{Deserialize, Serialize};

/// Names of the 7 box parameters in the order used by every vector and matrix of this module.
pub const PARAM_NAMES: [&str; 7] = ["x", "y", "z", "h", "w", "l", "ry"];

/// Variances of the 7 box parameters: metres squared, `ry` in radians squared.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ParamVariances {
    /// Var of the bottom-centre x.
    pub x: f64,
    /// Var of the bottom-centre y (KITTI's y, bottom face).
    pub y: f64,
    /// Var of the bottom-centre z.
    pub z: f64,
    /// Var of the height.
    pub h: f64,
    /// Var of the width.
    pub w: f64,
    /// Var of the length.
    pub l: f64,
    /// Var of the yaw `ry` (equal to that of the paper's `psi = pi/2 - ry`).
    pub ry: f64,
}

impl ParamVariances {
    /// In the order of [`PARAM_NAMES`].
    pub fn to_array(&self) -> [f64; 7] {
        [self.x, self.y, self.z, self.h, self.w, self.l, self.ry]
    }

    /// From an array in the order of [`PARAM_NAMES`].
    pub fn from_array(a: [f64; 7]) -> Self {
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

    /// The diagonal of a covariance matrix.
    pub fn from_covariance(cov: &ParamCovariance) -> Self {
        Self::from_array(std::array::from_fn(|i| cov[(i, i)]))
    }
}

/// The 24 component variances `2 b^2` after validating the scales (finite, `> 0`).
fn component_variances(scales: &CornerScales) -> Result<[[f64; 3]; 8]> {
    check_scales(scales)?;
    Ok(scales.map(|s| s.map(laplace::variance)))
}

fn check_scales(scales: &CornerScales) -> Result<()> {
    for (k, s) in scales.iter().enumerate() {
        for (j, b) in s.iter().enumerate() {
            if !b.is_finite() || *b <= 0.0 {
                return Err(CoreError::InvalidScale {
                    corner: k,
                    axis: j,
                    expected: "finite and > 0",
                    value: *b,
                });
            }
        }
    }
    Ok(())
}

fn check_box(b: &Box3) -> Result<()> {
    if b.is_valid() {
        Ok(())
    } else {
        Err(CoreError::InvalidBox {
            what: "uncertainty recovery",
            box3: *b,
        })
    }
}

#[cfg(test)]
mod tests;
