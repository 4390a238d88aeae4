//! Fitting the post-hoc recalibration on `cu explain`'s records: [`fit`] fits the
//! correlation-aware recovery's shares ([`cu_core::recovery::fit_share`]) and the
//! per-parameter and per-corner-axis maps ([`cu_core::uncertainty_maps`]) on the matched
//! detections of one split. Raw against calibrated is measured by [`super::recalibrated`]
//! ([`super::recalibrated::in_sample`] on the fit split, [`super::recalibrated::report`] on
//! another split's calibrated sidecars).
//!
//! # Matching
//!
//! A record counts when it is matched ([`super::matching`]: greedy by score, per class, 3D
//! IoU >= the explain run's threshold) and its best 3D IoU is at least `min_iou` (so one
//! explain run at 0.3 serves both 0.3 and 0.5). Its errors are those of
//! [`super::stats::gt_errors`]: against the GT box or the GT box turned by pi, whichever has
//! the closer corners (the heading-flip choice of the corner loss); both rules cut off the
//! largest errors, so the figures describe matched detections only.
//!
//! # What is fitted
//!
//! The shares on the 7 parameter errors of every matched record; per box parameter (Gaussian)
//! both maps of a [`Calibrator`] on the correlated recovery's variances with those shares; per
//! corner axis (Laplace, 8 corners per box) both maps on the raw scales.

use super::stats::DetectionRecord;
use cu_core::recovery::{self, PARAM_NAMES, ShareObjective, ShareSample};
use cu_core::uncertainty_maps::{
    AxisCalibrators, BoxCalibration, Calibrator, Family, ParamCalibrators, Sample, ScalingObjective,
};
use cu_core::{CoreError, Result};

/// The three corner axes.
pub const AXES: [&str; 3] = ["x", "y", "z"];

/// The recovery name written into [`BoxCalibration::recovery`].
pub const RECOVERY: &str = "correlated";

/// How [`fit`] fits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitConfig {
    /// Records with a best 3D IoU below this are left out.
    pub min_iou: f64,
    /// Objective of the shares.
    pub share: ShareObjective,
    /// Objective of the variance scaling.
    pub scaling: ScalingObjective,
}

impl Default for FitConfig {
    fn default() -> Self {
        Self {
            min_iou: 0.5,
            share: ShareObjective::MeanZ2,
            scaling: ScalingObjective::MeanZ2,
        }
    }
}

fn matched(
    records: &[DetectionRecord],
    min_iou: f64,
) -> impl Iterator<Item = (&DetectionRecord, &super::stats::GtErrors)> {
    records
        .iter()
        .filter(move |r| r.iou >= min_iou)
        .filter_map(|r| r.gt.as_ref().map(|g| (r, g)))
}

fn share_samples(records: &[DetectionRecord], min_iou: f64) -> Result<Vec<ShareSample>> {
    matched(records, min_iou)
        .map(|(r, g)| {
            ShareSample::new(&r.box3, &r.scales, g.param_errors).map_err(|e| {
                CoreError::Invalid(format!("frame {} detection {}: {e}", r.frame, r.index))
            })
        })
        .collect()
}

fn corner_samples(
    records: &[DetectionRecord],
    min_iou: f64,
    axis: usize,
) -> impl Iterator<Item = Sample> {
    matched(records, min_iou).flat_map(move |(r, g)| {
        (0..8).map(move |k| Sample {
            pred: r.scales[k][axis],
            residual: g.corner_errors[k][axis],
        })
    })
}

/// Fits the shares and the maps on the matched records (deterministic).
///
/// # Errors
/// [`CoreError::Invalid`] for no matched record, an invalid record (naming its frame and
/// index) or a failed fit.
pub fn fit(
    records: &[DetectionRecord],
    fitted_on: &str,
    cfg: &FitConfig,
) -> Result<BoxCalibration> {
    let samples = share_samples(records, cfg.min_iou)?;
    if samples.is_empty() {
        return Err(CoreError::Invalid(format!(
            "recalibration: no detection matched at 3D IoU >= {}",
            cfg.min_iou
        )));
    }
    let share = recovery::fit_share(&samples, cfg.share)?.share;
    let vars: Vec<[f64; 7]> = samples.iter().map(|s| s.basis.variances(&share)).collect();
    let params: Vec<Calibrator> = (0..7)
        .map(|p| {
            let s: Vec<Sample> = samples
                .iter()
                .zip(&vars)
                .map(|(s, v)| Sample {
                    pred: v[p],
                    residual: s.errors[p],
                })
                .collect();
            Calibrator::fit(Family::Gaussian, &s, cfg.scaling)
                .map_err(|e| CoreError::Invalid(format!("parameter {}: {e}", PARAM_NAMES[p])))
        })
        .collect::<Result<_>>()?;
    let axes: Vec<Calibrator> = (0..3)
        .map(|j| {
            let s: Vec<Sample> = corner_samples(records, cfg.min_iou, j).collect();
            Calibrator::fit(Family::Laplace, &s, cfg.scaling)
                .map_err(|e| CoreError::Invalid(format!("corner axis {}: {e}", AXES[j])))
        })
        .collect::<Result<_>>()?;
    let [x, y, z]: [Calibrator; 3] = axes
        .try_into()
        .map_err(|_| CoreError::Invalid("three corner axes".into()))?;
    let params: [Calibrator; 7] = params
        .try_into()
        .map_err(|_| CoreError::Invalid("seven parameters".into()))?;
    Ok(BoxCalibration {
        fitted_on: fitted_on.to_string(),
        n_boxes: samples.len(),
        recovery: RECOVERY.to_string(),
        share: Some(share),
        params: ParamCalibrators::from_array(params),
        corner_axes: AxisCalibrators { x, y, z },
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::uncertainty::recalibrated::{in_sample, report};
    use crate::uncertainty::stats::Calibrated;
    use crate::uncertainty::stats::tests::matched_record;
    use approx::assert_relative_eq;
    use cu_core::Box3;
    use cu_core::laplace::CornerScales;
    use cu_core::recovery::SharedShare;
    use cu_core::uncertainty_maps::{CalibrationMethod, CalibrationSection, MatchingRule};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, StandardNormal};

    fn record(pred: Box3, scales: CornerScales, truth: &Box3, iou: f64) -> DetectionRecord {
        let pairs = recovery::pairs(&pred, &scales, Default::default())
            .ok()
            .map(|p| p.variances.to_array());
        let wls = recovery::wls(&pred, &scales)
            .ok()
            .map(|c| std::array::from_fn(|i| c[(i, i)]));
        DetectionRecord {
            pairs_variances: pairs,
            wls_variances: wls,
            ..matched_record(pred, scales, truth, iou)
        }
    }

    /// Detections whose parameter errors follow the correlated model with known shares and a
    /// 1.5x mis-scaling (so both the shares and the maps have work to do).
    fn split(n: usize, seed: u64) -> Vec<DetectionRecord> {
        let share = SharedShare {
            translation: 0.6,
            size: 0.2,
            yaw: 0.1,
        };
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|i| {
                let truth = Box3::from_kitti(
                    rng.random_range(1.4..1.7),
                    rng.random_range(1.5..1.8),
                    rng.random_range(3.5..4.5),
                    rng.random_range(-10.0..10.0),
                    rng.random_range(1.4..1.9),
                    rng.random_range(6.0..45.0),
                    rng.random_range(-3.0..3.0),
                );
                let base = 0.02 + 0.004 * truth.z;
                let scales: CornerScales = std::array::from_fn(|_| {
                    std::array::from_fn(|_| base * rng.random_range(0.7..1.4))
                });
                let Ok(basis) = recovery::share_basis(&truth, &scales) else {
                    panic!("basis failed");
                };
                let v = basis.variances(&share);
                let d: [f64; 7] = std::array::from_fn(|p| {
                    let z: f64 = StandardNormal.sample(&mut rng);
                    (1.5 * v[p]).sqrt() * z
                });
                let pred = Box3 {
                    x: truth.x - d[0],
                    y: truth.y - d[1],
                    z: truth.z - d[2],
                    h: truth.h - d[3],
                    w: truth.w - d[4],
                    l: truth.l - d[5],
                    ry: truth.ry - d[6],
                };
                // Every tenth one below the 0.5 threshold: left out.
                let iou = if i % 10 == 0 { 0.4 } else { 0.7 };
                record(pred, scales, &truth, iou)
            })
            .collect()
    }

    #[test]
    fn fitted_on_one_split_calibrated_on_another() {
        let (train, val) = (split(3000, 1), split(3000, 2));
        let Ok(cal) = fit(&train, "train", &FitConfig::default()) else {
            panic!("fit failed");
        };
        assert_eq!(cal.n_boxes, 2700);
        assert!(cal.validate().is_ok());
        for method in [CalibrationMethod::Scaling, CalibrationMethod::Isotonic] {
            let section = CalibrationSection {
                method,
                dataset: "synth".into(),
                split: "train".into(),
                n_boxes: cal.n_boxes,
                matching: MatchingRule {
                    min_iou: 0.5,
                    rule: "r".into(),
                },
                maps: cal.clone(),
            };
            assert!(section.validate().is_ok());
            // Measured on another split than the one fitted on.
            let rep = in_sample(&val, &section);
            assert_eq!((rep.all.n_boxes, rep.all.n_calibrated), (2700, 2700));
            assert!(!rep.by_distance.is_empty());
            assert_eq!(
                rep.by_distance
                    .iter()
                    .map(|b| b.scores.n_boxes)
                    .sum::<usize>(),
                2700
            );
            for p in &rep.all.params {
                let (Some(w), Some(sc)) = (&p.raw, &p.calibrated) else {
                    panic!("{}: missing scores", p.name);
                };
                assert!(sc.ece <= 0.03, "{} {method:?}: {sc:?}", p.name);
                let c90 = sc.coverage_50_90_95[1];
                assert!(
                    (0.87..=0.93).contains(&c90),
                    "{} {method:?}: {sc:?}",
                    p.name
                );
                assert!(
                    (0.85..=1.2).contains(&sc.mean_z2),
                    "{} {method:?}: {sc:?}",
                    p.name
                );
                if ["x", "z"].contains(&p.name.as_str()) {
                    assert!(w.mean_z2 > 3.0, "{}: wls {w:?}", p.name);
                }
            }
            for a in &rep.all.corner_axes {
                let Some(sc) = &a.calibrated else {
                    panic!("{}: missing scores", a.name);
                };
                if method == CalibrationMethod::Isotonic {
                    assert!(sc.ece <= 0.03, "{}: {sc:?}", a.name);
                }
            }
            if method == CalibrationMethod::Scaling {
                // The sidecars of a bundle with these maps carry the same values: `cu explain`
                // reports what the in-sample check does.
                let detected: Vec<DetectionRecord> = val
                    .iter()
                    .cloned()
                    .map(|mut r| {
                        r.calibrated = section.apply(&r.box3, &r.scales).ok().map(|c| Calibrated {
                            method,
                            recovered: c.recovered,
                            variances: c.variances,
                            scales: c.scales,
                        });
                        r
                    })
                    .collect();
                let sidecars = report(&detected, 0.5, &detected, &[0.5], None);
                let a = &sidecars.thresholds[0].all;
                assert_eq!((a.n_boxes, a.n_calibrated), (2700, 2700));
                let pairs = a
                    .params
                    .iter()
                    .chain(&a.corner_axes)
                    .zip(rep.all.params.iter().chain(&rep.all.corner_axes));
                for (x, y) in pairs {
                    assert_eq!((&x.name, &x.raw, &x.pairs), (&y.name, &y.raw, &y.pairs));
                    for (u, v) in [(&x.recovered, &y.recovered), (&x.calibrated, &y.calibrated)] {
                        let (Some(u), Some(v)) = (u, v) else {
                            assert!(u.is_none() && v.is_none(), "{}", x.name);
                            continue;
                        };
                        assert_eq!(u.observed, v.observed, "{}", x.name);
                        assert_relative_eq!(u.mean_z2, v.mean_z2, max_relative = 1e-9);
                        assert_relative_eq!(u.mean_nll, v.mean_nll, max_relative = 1e-9);
                        assert_relative_eq!(u.sharpness, v.sharpness, max_relative = 1e-9);
                    }
                }
            }
        }
        // Deterministic.
        assert_eq!(fit(&train, "train", &FitConfig::default()).ok(), Some(cal));
        // Nothing matched: a clear error.
        let cfg = FitConfig {
            min_iou: 0.9,
            ..FitConfig::default()
        };
        assert!(fit(&train, "train", &cfg).is_err());
    }
}
