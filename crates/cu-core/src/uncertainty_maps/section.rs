//! The `calibration` section of a bundle's `model.json` ([`CalibrationSection`]): what the
//! maps were fitted on, their validation with field paths (`calibration.<path>`), and their
//! application to one detection ([`CalibrationSection::apply`], [`CalibratedBox`]).

use super::family::Family;
use super::maps::{BoxCalibration, CalibrationMethod};
use crate::error::{CoreError, Result};
use serde::{Deserialize, Serialize};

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
    /// [`CoreError::CalibrationField`] naming the field, for an empty `dataset` or `split`,
    /// `n_boxes` 0 or different from `maps.n_boxes`, `split` different from `maps.fitted_on`,
    /// a `matching.min_iou` outside `(0, 1]`, `maps.recovery` other than `correlated` or
    /// without shares, or an invalid map ([`BoxCalibration::validate`]).
    pub fn validate(&self) -> Result<()> {
        let bad = |field: &str, msg: String| {
            Err(CoreError::CalibrationField {
                field: field.to_string(),
                msg,
            })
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

    /// A short description: method, dataset, split and box count, and the quantities left
    /// unmapped ([`BoxCalibration::unmapped`]) if any.
    pub fn describe(&self) -> String {
        let unmapped: Vec<String> = self.maps.unmapped().iter().map(|q| q.name()).collect();
        let unmapped = if unmapped.is_empty() {
            String::new()
        } else {
            format!("; left unmapped (raw values): {}", unmapped.join(", "))
        };
        format!(
            "{} fitted on split {} of {} ({} boxes matched at 3D IoU >= {}){unmapped}",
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
    use crate::uncertainty_maps::{AxisCalibrators, Calibrator, ParamCalibrators, VarianceScaling};
    use approx::assert_relative_eq;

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
        let e = sec.validate();
        assert!(
            matches!(&e, Err(CoreError::CalibrationField { field, .. })
                if field == "maps.params.l.scaling.factor"),
            "{e:?}"
        );
        let e = e.err().map(|e| e.to_string()).unwrap_or_default();
        assert!(
            e.starts_with("invalid input: calibration.maps.params.l.scaling.factor: "),
            "{e}"
        );
        sec.maps.params.l.scaling.factor = 1.0;
        sec.n_boxes = 4;
        let e = sec.validate();
        assert!(
            matches!(&e, Err(CoreError::CalibrationField { field, .. }) if field == "n_boxes"),
            "{e:?}"
        );
    }
}
