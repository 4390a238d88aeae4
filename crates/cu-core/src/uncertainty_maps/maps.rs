//! The maps of a model: one quantity's pair of maps ([`Calibrator`]), the 7 box parameters'
//! and 3 corner axes' ([`ParamCalibrators`], [`AxisCalibrators`]), the whole set with the
//! recovery's shares ([`BoxCalibration`]), and which map a detector applies
//! ([`CalibrationMethod`]).

use super::family::{Family, Sample};
use super::isotonic::IsotonicCdf;
use super::scaling::{ScalingObjective, VarianceScaling};
use crate::error::{CoreError, Result};
use serde::{Deserialize, Serialize};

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

/// One quantity a [`BoxCalibration`] maps: a box parameter (index into
/// [`crate::recovery::PARAM_NAMES`]) or a corner axis (0, 1, 2 for x, y, z).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Quantity {
    /// A box parameter: `x y z h w l ry`.
    Param(usize),
    /// A corner axis: the x, y or z components of the 8 corners.
    CornerAxis(usize),
}

impl Quantity {
    /// The 10 quantities: the 7 box parameters, then the 3 corner axes.
    pub const ALL: [Self; 10] = [
        Self::Param(0),
        Self::Param(1),
        Self::Param(2),
        Self::Param(3),
        Self::Param(4),
        Self::Param(5),
        Self::Param(6),
        Self::CornerAxis(0),
        Self::CornerAxis(1),
        Self::CornerAxis(2),
    ];

    /// Its name: `x` ... `ry`, `corner-x`, `corner-y`, `corner-z`.
    pub fn name(self) -> String {
        match self {
            Self::Param(p) => crate::recovery::PARAM_NAMES[p % 7].to_string(),
            Self::CornerAxis(a) => format!("corner-{}", ["x", "y", "z"][a % 3]),
        }
    }

    /// Parses [`Quantity::name`] (also `corner_x` and `corner x`).
    ///
    /// # Errors
    /// [`CoreError::Invalid`] for any other text, listing the names.
    pub fn parse(text: &str) -> Result<Self> {
        let t = text.trim().replace(['_', ' '], "-");
        Self::ALL
            .into_iter()
            .find(|q| q.name() == t)
            .ok_or_else(|| {
                let names: Vec<String> = Self::ALL.iter().map(|q| q.name()).collect();
                CoreError::Invalid(format!(
                    "unknown calibrated quantity `{text}` (one of {})",
                    names.join(", ")
                ))
            })
    }
}

impl BoxCalibration {
    /// The calibrator of `q`.
    pub fn calibrator(&self, q: Quantity) -> &Calibrator {
        match q {
            Quantity::Param(p) => self.params.as_array()[p % 7],
            Quantity::CornerAxis(a) => self.corner_axes.as_array()[a % 3],
        }
    }

    /// The quantities left unmapped ([`BoxCalibration::unmap`]): those whose maps are
    /// [`Calibrator::identity`], in the order of [`Quantity::ALL`].
    pub fn unmapped(&self) -> Vec<Quantity> {
        Quantity::ALL
            .into_iter()
            .filter(|&q| {
                let c = self.calibrator(q);
                *c == Calibrator::identity(c.family)
            })
            .collect()
    }

    /// The calibrator of `q`, to change.
    fn calibrator_mut(&mut self, q: Quantity) -> &mut Calibrator {
        let (p, a) = (&mut self.params, &mut self.corner_axes);
        match q {
            Quantity::Param(i) => match i % 7 {
                0 => &mut p.x,
                1 => &mut p.y,
                2 => &mut p.z,
                3 => &mut p.h,
                4 => &mut p.w,
                5 => &mut p.l,
                _ => &mut p.ry,
            },
            Quantity::CornerAxis(i) => match i % 3 {
                0 => &mut a.x,
                1 => &mut a.y,
                _ => &mut a.z,
            },
        }
    }

    /// Leaves `q` unmapped: its maps become [`Calibrator::identity`] (`n` 0), so its
    /// calibrated values are its raw ones (for a box parameter, the recovery's). For a
    /// quantity whose maps, fitted on other drives, score worse on held-out ones than no map.
    pub fn unmap(&mut self, q: Quantity) {
        let c = self.calibrator_mut(q);
        *c = Calibrator::identity(c.family);
    }
}

/// Which map of a [`BoxCalibration`] a detector applies
/// ([`super::CalibrationSection::method`]).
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::uncertainty_maps::MAX_KNOTS;
    use crate::uncertainty_maps::test_data::{gaussian_split, laplace_split};
    use approx::assert_relative_eq;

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
        let mut bad = cal.clone();
        bad.corner_axes.y.isotonic.raw.swap(1, 2);
        assert!(bad.validate().is_err());
        // Unmapping a quantity gives it the identity maps and leaves the others as they were.
        let mut un = cal.clone();
        for name in ["ry", "corner_y"] {
            let Ok(q) = Quantity::parse(name) else {
                panic!("{name} does not parse");
            };
            un.unmap(q);
        }
        assert!(un.validate().is_ok());
        assert_eq!(un.params.ry, Calibrator::identity(Family::Gaussian));
        assert_eq!(un.corner_axes.y, Calibrator::identity(Family::Laplace));
        assert_eq!(
            (&un.params.x, &un.corner_axes.x),
            (&cal.params.x, &cal.corner_axes.x)
        );
        let names: Vec<String> = un.unmapped().iter().map(|q| q.name()).collect();
        assert_eq!(names, ["ry", "corner-y"]);
        assert!(cal.unmapped().is_empty());
        for q in Quantity::ALL {
            let changed = un.calibrator(q) != cal.calibrator(q);
            assert_eq!(
                changed,
                ["ry", "corner-y"].contains(&q.name().as_str()),
                "{}",
                q.name()
            );
            assert_eq!(Quantity::parse(&q.name()).ok(), Some(q));
        }
        let Err(e) = Quantity::parse("yaw") else {
            panic!("yaw parsed");
        };
        assert!(e.to_string().contains("corner-z"), "{e}");
    }
}
