//! Raw against calibrated: the one report of calibrated uncertainty measured on matched
//! detections, for `cu explain` (the calibration a bundle applied, as its sidecars have it:
//! [`report`]) and `cu calibrate` (the maps just fitted, on the fit split: [`in_sample`]).
//!
//! Per box parameter (Gaussian, [`cu_core::uncertainty_maps::score`]): the raw `pairs` and
//! `wls` variances, the correlation-aware recovery before the map (`recovered`) and the
//! calibrated variances. Per corner axis (Laplace, 8 corners per box): the raw and the
//! calibrated scales. Scores: ECE over [`cu_core::uncertainty_maps::LEVELS`], coverage of the
//! 50 / 90 / 95 % central intervals, mean `z^2`, mean NLL and sharpness.
//!
//! # Where the calibrated values come from
//!
//! - [`report`], from the sidecars: `recovered` is the sidecar's. For the `scaling` method the
//!   calibrated distribution is the raw family with the calibrated variance, scored from the
//!   sidecar alone. For `isotonic` the calibrated distribution is the map's CDF `R(F(z))` of
//!   the correlated recovery (parameters) or of the raw scales (corners): scored with the
//!   bundle's maps when they are given ([`report`]'s `section`), otherwise as the raw family
//!   with the sidecar's calibrated variance (the map's second moment), and the report says
//!   which ([`RecalibratedReport::scored_with`]).
//! - [`in_sample`], from a section's maps: `recovered` is the correlated recovery with the
//!   section's shares, recomputed from the raw corner scales, and the calibrated values are
//!   the section's map ([`CalibrationSection::method`]) applied to it and to the raw scales.
//!
//! At matching thresholds ([`THRESHOLDS`] and the explain run's own for [`report`], the fit's
//! for [`in_sample`]), overall and in distance bins of [`BIN_WIDTH`] metres. See
//! [`MATCHING_RULE`] and [`HEADING_FLIP`].

use super::claims_ci::StatInterval;
use super::resample;
use super::stats::DetectionRecord;
use crate::bootstrap::{BootstrapConfig, BootstrapInfo, Units, interval};
use cu_core::recovery::{self, PARAM_NAMES, SharedShare};
use cu_core::uncertainty_maps::{
    Applied, CalibrationMethod, CalibrationSection, Calibrator, Family, Sample, Scores, score,
};
use serde::{Deserialize, Serialize};

/// The matching thresholds reported (3D IoU), besides the run's own.
pub const THRESHOLDS: [f64; 2] = [0.5, 0.3];

/// Width of the distance bins, metres.
pub const BIN_WIDTH: f64 = 10.0;

/// The matching rule, in words.
pub const MATCHING_RULE: &str = "detections of a class sorted by score; each takes the \
    unmatched ground-truth box of its class with the highest 3D IoU, if that IoU is at least \
    the threshold (greedy); unmatched detections (false positives) and missed ground truth \
    are left out";

/// The heading-flip choice, in words.
pub const HEADING_FLIP: &str = "a detection's errors are taken against its ground-truth box or \
    that box turned by pi, whichever has the closer corners (the corner loss's choice); so a \
    heading off by about pi counts as a small error";

/// The corner axes, as [`QuantityScores::name`] has them.
pub const CORNER_AXES: [&str; 3] = ["corner x", "corner y", "corner z"];

/// The scores of one quantity; `None` where there is nothing to score.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct QuantityScores {
    /// `x` ... `ry`, or `corner x` ... `corner z` ([`CORNER_AXES`]).
    pub name: String,
    /// Raw `pairs` variances (box parameters only).
    pub pairs: Option<Scores>,
    /// Raw `wls` variances (box parameters), or the raw corner scales.
    pub raw: Option<Scores>,
    /// The correlation-aware recovery with the calibration's shares, before the map (box
    /// parameters only).
    pub recovered: Option<Scores>,
    /// Calibrated.
    pub calibrated: Option<Scores>,
}

/// The scores of a set of matched records.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScoreSet {
    /// Matched records scored.
    pub n_boxes: usize,
    /// Of them, with calibrated values.
    pub n_calibrated: usize,
    /// Per box parameter, x y z h w l ry.
    pub params: Vec<QuantityScores>,
    /// Per corner axis, x y z.
    pub corner_axes: Vec<QuantityScores>,
}

/// One distance bin.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BinScores {
    /// Lower edge (ground range of the predicted box), metres.
    pub lo: f64,
    /// Upper edge, metres.
    pub hi: f64,
    /// Its scores.
    pub scores: ScoreSet,
}

/// The scores at one matching threshold.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ThresholdScores {
    /// 3D IoU threshold of the matching.
    pub min_iou: f64,
    /// All matched records.
    pub all: ScoreSet,
    /// Per distance bin (`[lo, hi)`), empty bins left out.
    pub by_distance: Vec<BinScores>,
}

/// Raw against calibrated over a split ([`report`]).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RecalibratedReport {
    /// The map the sidecars' bundle applied; `None` when no record has calibrated values
    /// (a bundle without calibration).
    pub method: Option<CalibrationMethod>,
    /// [`MATCHING_RULE`].
    pub matching_rule: String,
    /// [`HEADING_FLIP`].
    pub heading_flip: String,
    /// How the calibrated values were scored, in words.
    #[serde(default)]
    pub scored_with: String,
    /// One per threshold, highest first.
    pub thresholds: Vec<ThresholdScores>,
}

/// Where a record's recovered and calibrated values come from (see the
/// [module docs](self)).
#[derive(Debug, Clone, Copy)]
enum Values<'a> {
    /// The sidecars' ([`DetectionRecord::calibrated`]); with a section (of method isotonic),
    /// its maps score the calibrated values from `recovered` and the raw scales.
    Sidecars(Option<&'a CalibrationSection>),
    /// The section's maps on the raw values.
    Maps(&'a CalibrationSection),
}

impl<'a> Values<'a> {
    /// The maps that score the calibrated values, if any.
    fn maps(self) -> Option<&'a CalibrationSection> {
        match self {
            Self::Sidecars(s) => s,
            Self::Maps(s) => Some(s),
        }
    }

    /// Whether `r` has calibrated values.
    fn has_calibrated(self, r: &DetectionRecord) -> bool {
        match self {
            Self::Sidecars(_) => r.calibrated.is_some(),
            Self::Maps(_) => true,
        }
    }

    /// The correlated recovery's variances of `r` before the map.
    fn recovered(self, r: &DetectionRecord) -> Option<[f64; 7]> {
        match self {
            Self::Sidecars(_) => r.calibrated.map(|c| c.recovered),
            Self::Maps(s) => {
                let share = s.maps.share.unwrap_or(SharedShare::INDEPENDENT);
                recovery::share_basis(&r.box3, &r.scales)
                    .ok()
                    .map(|b| b.variances(&share))
            }
        }
    }
}

/// The map of `method` in `c`, for [`score`].
fn applied(c: &Calibrator, method: CalibrationMethod) -> Applied<'_> {
    match method {
        CalibrationMethod::Scaling => Applied::Scaling(&c.scaling),
        CalibrationMethod::Isotonic => Applied::Isotonic(&c.isotonic),
    }
}

/// The scores of the valid samples ([`Sample::is_valid`]); `None` when there is none.
fn opt(family: Family, samples: &[Sample], map: Applied<'_>) -> Option<Scores> {
    let s: Vec<Sample> = samples.iter().copied().filter(Sample::is_valid).collect();
    if s.is_empty() {
        None
    } else {
        score(family, &s, map).ok()
    }
}

fn score_set(m: &[&DetectionRecord], values: Values<'_>) -> ScoreSet {
    let g = Family::Gaussian;
    let maps = values.maps();
    let recovered: Vec<Option<[f64; 7]>> = m.iter().map(|r| values.recovered(r)).collect();
    let params = (0..7)
        .map(|p| {
            let pick = |v: &dyn Fn(usize, &DetectionRecord) -> Option<f64>| -> Vec<Sample> {
                m.iter()
                    .enumerate()
                    .filter_map(|(i, r)| {
                        let e = r.gt.as_ref()?.param_errors[p];
                        v(i, r).map(|pred| Sample { pred, residual: e })
                    })
                    .collect()
            };
            let rec = pick(&|i, _| recovered[i].map(|v| v[p]));
            QuantityScores {
                name: PARAM_NAMES[p].to_string(),
                pairs: opt(
                    g,
                    &pick(&|_, r| r.pairs_variances.map(|v| v[p])),
                    Applied::Raw,
                ),
                raw: opt(
                    g,
                    &pick(&|_, r| r.wls_variances.map(|v| v[p])),
                    Applied::Raw,
                ),
                recovered: opt(g, &rec, Applied::Raw),
                calibrated: match maps {
                    Some(sec) => opt(g, &rec, applied(sec.maps.params.as_array()[p], sec.method)),
                    None => opt(
                        g,
                        &pick(&|_, r| r.calibrated.map(|c| c.variances[p])),
                        Applied::Raw,
                    ),
                },
            }
        })
        .collect();
    let l = Family::Laplace;
    let corner_axes = (0..3)
        .map(|j| {
            let pick = |cal: bool| -> Vec<Sample> {
                m.iter()
                    .filter_map(|r| Some((r, r.gt.as_ref()?)))
                    .flat_map(|(r, g)| {
                        // The maps apply to the raw scales (only boxes with calibrated values,
                        // as in the other case).
                        let scales = match (cal, maps) {
                            (false, _) => Some(r.scales),
                            (true, None) => r.calibrated.map(|c| c.scales),
                            (true, Some(_)) => values.has_calibrated(r).then_some(r.scales),
                        };
                        scales.into_iter().flat_map(move |s| {
                            (0..8).map(move |k| Sample {
                                pred: s[k][j],
                                residual: g.corner_errors[k][j],
                            })
                        })
                    })
                    .collect()
            };
            QuantityScores {
                name: CORNER_AXES[j].to_string(),
                pairs: None,
                raw: opt(l, &pick(false), Applied::Raw),
                recovered: None,
                calibrated: match maps {
                    Some(sec) => opt(
                        l,
                        &pick(true),
                        applied(sec.maps.corner_axes.as_array()[j], sec.method),
                    ),
                    None => opt(l, &pick(true), Applied::Raw),
                },
            }
        })
        .collect();
    ScoreSet {
        n_boxes: m.len(),
        n_calibrated: m.iter().filter(|r| values.has_calibrated(r)).count(),
        params,
        corner_axes,
    }
}

fn threshold_scores(
    records: &[DetectionRecord],
    min_iou: f64,
    values: Values<'_>,
) -> ThresholdScores {
    let m: Vec<&DetectionRecord> = records
        .iter()
        .filter(|r| r.matched_gt.is_some() && r.gt.is_some() && r.iou >= min_iou)
        .collect();
    let max_d = m
        .iter()
        .map(|r| r.distance)
        .filter(|d| d.is_finite())
        .fold(0.0, f64::max);
    let n_bins = (max_d / BIN_WIDTH).floor() as usize + 1;
    let by_distance = (0..n_bins)
        .filter_map(|b| {
            let (lo, hi) = (b as f64 * BIN_WIDTH, (b + 1) as f64 * BIN_WIDTH);
            let sub: Vec<&DetectionRecord> = m
                .iter()
                .copied()
                .filter(|r| r.distance >= lo && r.distance < hi)
                .collect();
            (!sub.is_empty()).then(|| BinScores {
                lo,
                hi,
                scores: score_set(&sub, values),
            })
        })
        .collect();
    ThresholdScores {
        min_iou,
        all: score_set(&m, values),
        by_distance,
    }
}

/// The report of `cu explain`: for each threshold `t` of `thresholds` (highest first), the
/// records of `strict` (matched at the explain run's IoU `strict_iou`) when
/// `t >= strict_iou`, else of `loose` (the same detections matched at `t`), counted when
/// matched with a best 3D IoU `>= t`. `section`: the sidecars' bundle's calibration, if
/// known; its isotonic maps score the calibrated values when the sidecars' method is
/// `isotonic` (see the [module docs](self)).
pub fn report(
    strict: &[DetectionRecord],
    strict_iou: f64,
    loose: &[DetectionRecord],
    thresholds: &[f64],
    section: Option<&CalibrationSection>,
) -> RecalibratedReport {
    let (method, iso) = sidecar_values(strict.iter().chain(loose), section);
    let scored_with = match (method, iso) {
        (None, _) => "no calibrated values".to_string(),
        (Some(CalibrationMethod::Scaling), _) => {
            "the sidecars' calibrated variances and scales (the scaled Gaussian / Laplace)".into()
        }
        (Some(CalibrationMethod::Isotonic), Some(s)) => format!(
            "the bundle's isotonic CDF maps ({}) on the correlated recovery and the raw corner \
             scales",
            s.describe()
        ),
        (Some(CalibrationMethod::Isotonic), None) => "the sidecars' calibrated variances (the \
            isotonic maps' second moments) as Gaussian / Laplace: the maps themselves were not \
            given (pass --model)"
            .into(),
    };
    let thresholds = thresholds
        .iter()
        .map(|t| {
            let records = if *t >= strict_iou { strict } else { loose };
            threshold_scores(records, *t, Values::Sidecars(iso))
        })
        .collect();
    RecalibratedReport {
        method,
        matching_rule: MATCHING_RULE.to_string(),
        heading_flip: HEADING_FLIP.to_string(),
        scored_with,
        thresholds,
    }
}

/// The sidecars' calibration method (of the first record with calibrated values) and the
/// section whose isotonic maps score them, if they are isotonic and the section is given.
fn sidecar_values<'r, 's>(
    records: impl IntoIterator<Item = &'r DetectionRecord>,
    section: Option<&'s CalibrationSection>,
) -> (Option<CalibrationMethod>, Option<&'s CalibrationSection>) {
    let method = records
        .into_iter()
        .find_map(|r| r.calibrated.map(|c| c.method));
    let iso = section.filter(|s| {
        s.method == CalibrationMethod::Isotonic && method == Some(CalibrationMethod::Isotonic)
    });
    (method, iso)
}

/// A score of [`report`]'s first threshold on the whole sample and its interval over the
/// resamples ([`intervals`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct QuantityIntervals {
    /// `x` ... `ry`, `corner x` ... `corner z`.
    pub name: String,
    /// ECE of the values before the map: for a box parameter the correlation-aware recovery
    /// (`wls` where there is none), for a corner axis the raw scales.
    pub raw_ece: StatInterval,
    /// ECE of the calibrated values.
    pub calibrated_ece: StatInterval,
    /// Mean `z^2` of the calibrated values.
    pub calibrated_mean_z2: StatInterval,
    /// Coverage of the calibrated central 90 % interval.
    pub calibrated_coverage_90: StatInterval,
    /// Calibrated ECE minus the ECE before the map, paired: both on each resample's boxes.
    /// An interval below 0 shows the map helps there, above 0 that it hurts.
    #[serde(default = "undefined")]
    pub ece_change: StatInterval,
}

/// An undefined [`StatInterval`] (for summaries written before a statistic existed).
fn undefined() -> StatInterval {
    StatInterval {
        value: None,
        interval: [f64::NAN; 2],
    }
}

/// The calibration scores of the matched boxes with bootstrap intervals (`summary.json`'s
/// `recalibrated_interval`): what a sample of this size can tell of them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibrationIntervals {
    /// How the resamples were drawn.
    pub bootstrap: BootstrapInfo,
    /// The matching threshold (3D IoU) of the scored boxes.
    pub min_iou: f64,
    /// Per box parameter then per corner axis.
    pub quantities: Vec<QuantityIntervals>,
}

/// [`report`]'s scores of the boxes matched at `strict_iou` (`strict`, of the split's frames
/// `ids`) with percentile intervals over `cfg.resamples` resamples of `units` (frames, or
/// groups of frames such as drives): each resample draws units with replacement (the draws of
/// `cu eval --bootstrap`) and scores the matched boxes of the drawn frames, repeated as often
/// as drawn. Records of frames not in `ids` are ignored.
pub fn intervals(
    strict: &[DetectionRecord],
    strict_iou: f64,
    section: Option<&CalibrationSection>,
    ids: &[String],
    units: &Units,
    cfg: &BootstrapConfig,
) -> CalibrationIntervals {
    let (_, iso) = sidecar_values(strict, section);
    let values = Values::Sidecars(iso);
    let matched = strict
        .iter()
        .filter(|r| r.matched_gt.is_some() && r.gt.is_some() && r.iou >= strict_iou);
    let by_frame = resample::by_frame(matched, ids);
    // per quantity: raw ECE, calibrated ECE, mean z^2, 90 % coverage, calibrated - raw ECE
    let numbers = |m: &[&DetectionRecord]| -> Vec<[Option<f64>; 5]> {
        let set = score_set(m, values);
        set.params
            .iter()
            .chain(&set.corner_axes)
            .map(|q| {
                let c = q.calibrated.as_ref();
                let raw = q.recovered.as_ref().or(q.raw.as_ref()).map(|s| s.ece);
                let cal = c.map(|s| s.ece);
                [
                    raw,
                    cal,
                    c.map(|s| s.mean_z2),
                    c.map(|s| s.coverage_50_90_95[1]),
                    cal.zip(raw).map(|(a, b)| a - b),
                ]
            })
            .collect()
    };
    let all: Vec<&DetectionRecord> = by_frame.iter().flatten().copied().collect();
    let point = numbers(&all);
    let samples: Vec<Vec<[Option<f64>; 5]>> = (0..cfg.resamples)
        .map(|b| numbers(&resample::drawn(&by_frame, units, cfg, b)))
        .collect();
    let names = PARAM_NAMES.iter().chain(CORNER_AXES.iter());
    let quantities = names
        .enumerate()
        .map(|(q, name)| {
            let si = |k: usize| StatInterval {
                value: point[q][k],
                interval: interval(samples.iter().map(|s| s[q][k].unwrap_or(f64::NAN))),
            };
            QuantityIntervals {
                name: (*name).to_string(),
                raw_ece: si(0),
                calibrated_ece: si(1),
                calibrated_mean_z2: si(2),
                calibrated_coverage_90: si(3),
                ece_change: si(4),
            }
        })
        .collect();
    CalibrationIntervals {
        bootstrap: BootstrapInfo::new(cfg, units),
        min_iou: strict_iou,
        quantities,
    }
}

/// The in-sample check of `cu calibrate`: `section`'s maps on the records they were fitted
/// on (or any others), matched at the section's `matching.min_iou`; the calibrated values
/// are `section.method`'s map of the correlated recovery with the section's shares and of
/// the raw corner scales (see the [module docs](self)). A check of the fit, not a
/// measurement: measure on val with [`report`].
pub fn in_sample(records: &[DetectionRecord], section: &CalibrationSection) -> ThresholdScores {
    threshold_scores(records, section.matching.min_iou, Values::Maps(section))
}

/// The thresholds of a run matched at `min_iou`: [`THRESHOLDS`] and `min_iou`, highest
/// first, without repeats.
pub fn thresholds_for(min_iou: f64) -> Vec<f64> {
    let mut t: Vec<f64> = THRESHOLDS.to_vec();
    if !t.iter().any(|v| (v - min_iou).abs() < 1e-12) {
        t.push(min_iou);
    }
    t.sort_by(|a, b| b.total_cmp(a));
    t
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::uncertainty::stats::Calibrated;
    use crate::uncertainty::stats::tests::matched_record;
    use cu_core::Box3;

    fn rec(iou: f64, cal: bool, shift: f64, d: f64) -> DetectionRecord {
        let truth = Box3::from_kitti(1.5, 1.6, 3.9, 1.0, 1.6, d, 0.3);
        let pred = Box3 {
            x: truth.x + shift,
            ..truth
        };
        let scales = [[0.1; 3]; 8];
        DetectionRecord {
            pairs_variances: Some([0.01; 7]),
            wls_variances: Some([0.01; 7]),
            calibrated: cal.then_some(Calibrated {
                method: CalibrationMethod::Scaling,
                recovered: [0.02; 7],
                variances: [0.04; 7],
                scales: [[0.2; 3]; 8],
            }),
            ..matched_record(pred, scales, &truth, iou)
        }
    }

    fn identity_section() -> CalibrationSection {
        use cu_core::uncertainty_maps::{
            AxisCalibrators, BoxCalibration, Calibrator, MatchingRule, ParamCalibrators,
        };
        let l = || Calibrator::identity(Family::Laplace);
        CalibrationSection {
            method: CalibrationMethod::Isotonic,
            dataset: "d".into(),
            split: "calib".into(),
            n_boxes: 1,
            matching: MatchingRule {
                min_iou: 0.5,
                rule: "r".into(),
            },
            maps: BoxCalibration {
                fitted_on: "calib".into(),
                n_boxes: 1,
                recovery: "correlated".into(),
                share: Some(cu_core::recovery::SharedShare::INDEPENDENT),
                params: ParamCalibrators::from_array(std::array::from_fn(|_| {
                    Calibrator::identity(Family::Gaussian)
                })),
                corner_axes: AxisCalibrators {
                    x: l(),
                    y: l(),
                    z: l(),
                },
            },
        }
    }

    #[test]
    fn thresholds_bins_and_raw_against_calibrated() {
        assert_eq!(thresholds_for(0.5), vec![0.5, 0.3]);
        assert_eq!(thresholds_for(0.7), vec![0.7, 0.5, 0.3]);
        let strict: Vec<DetectionRecord> = (0..40)
            .map(|i| rec(0.6, true, 0.1 * ((i % 5) as f64 - 2.0), 5.0 + i as f64))
            .collect();
        let mut loose = strict.clone();
        loose.push(rec(0.35, true, 0.3, 12.0));
        let r = report(&strict, 0.5, &loose, &thresholds_for(0.5), None);
        assert_eq!(r.method, Some(CalibrationMethod::Scaling));
        assert_eq!(r.thresholds[0].all.n_boxes, 40);
        assert_eq!(r.thresholds[1].all.n_boxes, 41);
        assert_eq!(
            r.thresholds[0]
                .by_distance
                .iter()
                .map(|b| b.scores.n_boxes)
                .sum::<usize>(),
            40
        );
        let x = &r.thresholds[0].all.params[0];
        let (Some(raw), Some(cal)) = (&x.raw, &x.calibrated) else {
            panic!("missing scores");
        };
        // Errors of x: 0, +-0.1, +-0.2 m; raw variance 0.01, calibrated 0.04.
        assert!((raw.mean_z2 - 2.0).abs() < 1e-9, "{raw:?}");
        assert!((cal.mean_z2 - 0.5).abs() < 1e-9, "{cal:?}");
        assert!(cal.sharpness > raw.sharpness);
        // Isotonic sidecars with the bundle's maps: the maps score the correlated recovery
        // (identity maps here: the calibrated scores are those of `recovered`).
        let iso: Vec<DetectionRecord> = strict
            .iter()
            .cloned()
            .map(|mut r| {
                if let Some(c) = r.calibrated.as_mut() {
                    c.method = CalibrationMethod::Isotonic;
                }
                r
            })
            .collect();
        let section = identity_section();
        let r = report(&iso, 0.5, &iso, &[0.5], Some(&section));
        assert!(
            r.scored_with.contains("isotonic CDF maps"),
            "{}",
            r.scored_with
        );
        let x = &r.thresholds[0].all.params[0];
        let (Some(before), Some(cal)) = (&x.recovered, &x.calibrated) else {
            panic!("missing scores");
        };
        assert!((before.mean_z2 - cal.mean_z2).abs() < 1e-9 && (before.ece - cal.ece).abs() < 1e-9);
        let r = report(&iso, 0.5, &iso, &[0.5], None);
        assert!(r.scored_with.contains("not given"), "{}", r.scored_with);
        // No calibrated values: no method, no calibrated scores.
        let plain: Vec<DetectionRecord> = (0..5).map(|_| rec(0.6, false, 0.1, 20.0)).collect();
        let r = report(&plain, 0.5, &plain, &[0.5], None);
        assert_eq!(r.method, None);
        assert!(r.thresholds[0].all.params[0].calibrated.is_none());
        assert!(r.thresholds[0].all.corner_axes[0].raw.is_some());
    }

    #[test]
    fn intervals_contain_the_point_value_and_narrow_with_the_sample() {
        // 40 frames of one box each; errors of x 0, +-0.1, +-0.2 m.
        let strict: Vec<DetectionRecord> = (0..40)
            .map(|i| {
                let mut r = rec(0.6, true, 0.1 * ((i % 5) as f64 - 2.0), 5.0 + i as f64);
                r.frame = format!("{i:06}");
                r
            })
            .collect();
        let ids: Vec<String> = strict.iter().map(|r| r.frame.clone()).collect();
        let cfg = BootstrapConfig {
            resamples: 300,
            seed: 3,
        };
        let frames = Units::frames(ids.len());
        let ci = intervals(&strict, 0.5, None, &ids, &frames, &cfg);
        assert_eq!(ci.quantities.len(), 10);
        assert_eq!(ci.quantities[0].name, "x");
        assert_eq!(ci.quantities[9].name, "corner z");
        assert_eq!(ci.bootstrap.resamples, 300);
        // The point values are report's.
        let r = report(&strict, 0.5, &strict, &[0.5], None);
        let x = &ci.quantities[0];
        let cal = r.thresholds[0].all.params[0].calibrated.as_ref().unwrap();
        assert_eq!(x.calibrated_ece.value, Some(cal.ece));
        assert_eq!(x.calibrated_mean_z2.value, Some(cal.mean_z2));
        assert_eq!(
            x.calibrated_coverage_90.value,
            Some(cal.coverage_50_90_95[1])
        );
        let z2 = x.calibrated_mean_z2;
        assert!(z2.interval[0] < 0.5 && 0.5 < z2.interval[1], "{z2:?}");
        assert!(z2.interval[1] - z2.interval[0] > 0.05, "{z2:?}");
        // Deterministic in the seed.
        assert_eq!(ci, intervals(&strict, 0.5, None, &ids, &frames, &cfg));
        // One group: every resample is the whole sample.
        let text: String = ids.iter().map(|id| format!("{id} drive0\n")).collect();
        let one = Units::parse_groups(&text, std::path::Path::new("g.tsv"), &ids).unwrap();
        let ci1 = intervals(&strict, 0.5, None, &ids, &one, &cfg);
        let v = ci1.quantities[0].calibrated_mean_z2;
        assert!(
            (v.interval[0] - 0.5).abs() < 1e-9 && (v.interval[1] - 0.5).abs() < 1e-9,
            "{v:?}"
        );
        // Boxes matched below the threshold, or of frames outside the split, are not scored.
        let mut extra = strict.clone();
        extra.push(rec(0.4, true, 5.0, 10.0));
        let mut stray = rec(0.6, true, 5.0, 10.0);
        stray.frame = "999999".into();
        extra.push(stray);
        assert_eq!(intervals(&extra, 0.5, None, &ids, &frames, &cfg), ci);
        // No calibrated values: the calibrated scores are undefined, the raw ones are not.
        let plain: Vec<DetectionRecord> = strict
            .iter()
            .cloned()
            .map(|mut r| {
                r.calibrated = None;
                r
            })
            .collect();
        let p = intervals(&plain, 0.5, None, &ids, &frames, &cfg);
        assert!(p.quantities[0].calibrated_ece.value.is_none());
        assert!(p.quantities[0].calibrated_ece.interval[0].is_nan());
        assert!(p.quantities[0].raw_ece.value.is_some());
        assert!(p.quantities[0].ece_change.value.is_none());
    }
}
