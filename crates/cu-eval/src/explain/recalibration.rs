//! Post-hoc recalibration on `cu explain`'s records: [`fit`] fits the correlation-aware
//! recovery's shares ([`cu_core::recovery::fit_share`]) and the per-parameter and
//! per-corner-axis maps ([`cu_core::uncertainty_maps`]) on the matched detections of one split;
//! [`report`] measures raw against calibrated on another split's records, overall and per
//! distance bin.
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
//! # What is measured
//!
//! Per box parameter (Gaussian, [`cu_core::uncertainty_maps::score`]): `pairs`, `wls` and
//! `correlated` raw, and `correlated` after variance scaling and after the isotonic CDF map.
//! Per corner axis (Laplace, 8 corners per box): raw, scaled and isotonic.

use super::stats::DetectionRecord;
use cu_core::recovery::{self, PARAM_NAMES, ShareObjective, ShareSample, SharedShare};
use cu_core::uncertainty_maps::{
    Applied, AxisCalibrators, BoxCalibration, Calibrator, Family, ParamCalibrators, Sample,
    ScalingObjective, Scores, score,
};
use cu_core::{CoreError, Result};
use serde::{Deserialize, Serialize};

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

/// The scores of one box parameter; `None` where there is nothing to score.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ParamScores {
    /// Parameter name.
    pub name: String,
    /// `pairs`, raw.
    pub pairs: Option<Scores>,
    /// `wls`, raw.
    pub wls: Option<Scores>,
    /// `correlated` with the fitted shares, raw.
    pub correlated: Option<Scores>,
    /// `correlated` after variance scaling.
    pub scaled: Option<Scores>,
    /// `correlated` after the isotonic CDF map.
    pub isotonic: Option<Scores>,
}

/// The scores of one corner axis.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AxisScores {
    /// Axis name.
    pub name: String,
    /// Raw Laplace scales.
    pub raw: Option<Scores>,
    /// After variance scaling.
    pub scaled: Option<Scores>,
    /// After the isotonic CDF map.
    pub isotonic: Option<Scores>,
}

/// Scores of a set of records.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScoreSet {
    /// Matched records scored.
    pub n_boxes: usize,
    /// Per parameter.
    pub params: Vec<ParamScores>,
    /// Per corner axis.
    pub corner_axes: Vec<AxisScores>,
}

/// One distance bin of the [`RecalibrationReport`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DistanceScores {
    /// Lower edge, metres (ground range of the predicted box).
    pub lo: f64,
    /// Upper edge, metres.
    pub hi: f64,
    /// The scores of the bin.
    pub scores: ScoreSet,
}

/// Raw against calibrated, overall and per distance bin.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecalibrationReport {
    /// The split the maps were fitted on.
    pub fitted_on: String,
    /// The shares used.
    pub share: Option<SharedShare>,
    /// Records with a best 3D IoU below this were left out.
    pub min_iou: f64,
    /// All matched records.
    pub all: ScoreSet,
    /// Per distance bin (`[lo, hi)`), empty bins left out.
    pub by_distance: Vec<DistanceScores>,
}

fn opt_score(family: Family, samples: &[Sample], applied: Applied<'_>) -> Option<Scores> {
    if samples.is_empty() {
        None
    } else {
        score(family, samples, applied).ok()
    }
}

fn score_set(records: &[DetectionRecord], cal: &BoxCalibration, min_iou: f64) -> ScoreSet {
    let share = cal.share.unwrap_or(SharedShare::INDEPENDENT);
    let m: Vec<_> = matched(records, min_iou).collect();
    let bases: Vec<_> = m
        .iter()
        .map(|(r, g)| {
            recovery::share_basis(&r.box3, &r.scales)
                .ok()
                .map(|b| (b.variances(&share), g.param_errors))
        })
        .collect();
    let params = cal
        .params
        .as_array()
        .iter()
        .enumerate()
        .map(|(p, c)| {
            let pick = |v: fn(&DetectionRecord) -> Option<[f64; 7]>| -> Vec<Sample> {
                m.iter()
                    .filter_map(|(r, g)| {
                        v(r).map(|a| Sample {
                            pred: a[p],
                            residual: g.param_errors[p],
                        })
                    })
                    .filter(|s| s.pred.is_finite() && s.pred > 0.0)
                    .collect()
            };
            let corr: Vec<Sample> = bases
                .iter()
                .flatten()
                .map(|(v, e)| Sample {
                    pred: v[p],
                    residual: e[p],
                })
                .filter(|s| s.pred.is_finite() && s.pred > 0.0)
                .collect();
            let g = Family::Gaussian;
            ParamScores {
                name: PARAM_NAMES[p].to_string(),
                pairs: opt_score(g, &pick(|r| r.pairs_variances), Applied::Raw),
                wls: opt_score(g, &pick(|r| r.wls_variances), Applied::Raw),
                correlated: opt_score(g, &corr, Applied::Raw),
                scaled: opt_score(g, &corr, Applied::Scaling(&c.scaling)),
                isotonic: opt_score(g, &corr, Applied::Isotonic(&c.isotonic)),
            }
        })
        .collect();
    let corner_axes = cal
        .corner_axes
        .as_array()
        .iter()
        .enumerate()
        .map(|(j, c)| {
            let s: Vec<Sample> = m
                .iter()
                .flat_map(|(r, g)| {
                    (0..8).map(move |k| Sample {
                        pred: r.scales[k][j],
                        residual: g.corner_errors[k][j],
                    })
                })
                .collect();
            let l = Family::Laplace;
            AxisScores {
                name: AXES[j].to_string(),
                raw: opt_score(l, &s, Applied::Raw),
                scaled: opt_score(l, &s, Applied::Scaling(&c.scaling)),
                isotonic: opt_score(l, &s, Applied::Isotonic(&c.isotonic)),
            }
        })
        .collect();
    ScoreSet {
        n_boxes: m.len(),
        params,
        corner_axes,
    }
}

/// Measures `cal` on `records` (another split than the one it was fitted on): matched
/// records with a best 3D IoU `>= min_iou`, overall and in distance bins of `bin_width`
/// metres.
///
/// # Errors
/// [`CoreError::Invalid`] for a `bin_width` that is not finite and `> 0`, or an invalid
/// calibration.
pub fn report(
    records: &[DetectionRecord],
    cal: &BoxCalibration,
    min_iou: f64,
    bin_width: f64,
) -> Result<RecalibrationReport> {
    if !(bin_width.is_finite() && bin_width > 0.0) {
        return Err(CoreError::Invalid(format!(
            "recalibration report: bin width {bin_width} is not > 0"
        )));
    }
    cal.validate()?;
    let max_d = records
        .iter()
        .map(|r| r.distance)
        .filter(|d| d.is_finite())
        .fold(0.0, f64::max);
    let n_bins = (max_d / bin_width).floor() as usize + 1;
    let by_distance = (0..n_bins)
        .filter_map(|b| {
            let (lo, hi) = (b as f64 * bin_width, (b + 1) as f64 * bin_width);
            let sub: Vec<DetectionRecord> = records
                .iter()
                .filter(|r| r.distance >= lo && r.distance < hi)
                .cloned()
                .collect();
            let scores = score_set(&sub, cal, min_iou);
            (scores.n_boxes > 0).then_some(DistanceScores { lo, hi, scores })
        })
        .collect();
    Ok(RecalibrationReport {
        fitted_on: cal.fitted_on.clone(),
        share: cal.share,
        min_iou,
        all: score_set(records, cal, min_iou),
        by_distance,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::explain::stats::gt_errors;
    use cu_core::Box3;
    use cu_core::kld::KldValue;
    use cu_core::laplace::CornerScales;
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
            frame: "000000".into(),
            index: 0,
            class: "Car".into(),
            score: 0.9,
            box3: pred,
            distance: pred.ground_range(),
            iou,
            matched_gt: Some(0),
            difficulty: None,
            scales,
            corner_variances: [0.0; 8],
            component_variance: [0.0; 3],
            total_variance: 0.0,
            n_points: 0,
            kld_ud: KldValue::Value(0.0),
            kld_ud_uniform: KldValue::Value(0.0),
            kld_r: KldValue::Value(0.0),
            nearest_corner: None,
            least_uncertain_corner: 0,
            gt: Some(gt_errors(&pred, &scales, truth)),
            pairs_variances: pairs,
            wls_variances: wls,
            calibrated: None,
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
        let Ok(rep) = report(&val, &cal, 0.5, 10.0) else {
            panic!("report failed");
        };
        assert_eq!(rep.all.n_boxes, 2700);
        assert!(!rep.by_distance.is_empty());
        assert_eq!(
            rep.by_distance
                .iter()
                .map(|b| b.scores.n_boxes)
                .sum::<usize>(),
            2700
        );
        for p in &rep.all.params {
            let (Some(w), Some(s), Some(iso)) = (&p.wls, &p.scaled, &p.isotonic) else {
                panic!("{}: missing scores", p.name);
            };
            for (what, sc) in [("scaled", s), ("isotonic", iso)] {
                assert!(sc.ece <= 0.03, "{} {what}: {sc:?}", p.name);
                let c90 = sc.coverage_50_90_95[1];
                assert!((0.87..=0.93).contains(&c90), "{} {what}: {sc:?}", p.name);
                assert!(
                    (0.85..=1.2).contains(&sc.mean_z2),
                    "{} {what}: {sc:?}",
                    p.name
                );
            }
            if ["x", "z"].contains(&p.name.as_str()) {
                assert!(w.mean_z2 > 3.0, "{}: wls {w:?}", p.name);
            }
        }
        for a in &rep.all.corner_axes {
            let Some(iso) = &a.isotonic else {
                panic!("{}: missing scores", a.name);
            };
            assert!(iso.ece <= 0.03, "corner {}: {iso:?}", a.name);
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
