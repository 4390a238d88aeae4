//! The per-detection statistics and their aggregates (paper Section IV-B), pure functions on
//! typed inputs.
//!
//! # Definitions
//!
//! - **Distance** of a detection: [`Box3::ground_range`] of the *predicted* box, the x-z
//!   (ground-plane) range of its bottom centre from the camera, metres.
//! - **Component variance** (Fig. 2a): for component `j` (camera rect x, y, z) the "overall
//!   variance" `sum_k 2 b_kj^2` over the 8 corners, square metres. **Total variance**
//!   (Fig. 2b): the sum of the three.
//! - **Points of a detection**: the scan's points inside the *predicted* box (no margin,
//!   [`cu_core::points::BoxTest`]), camera rect; KLD-UD ([`kld::kld_ud`]) uses them.
//! - **Corner correspondence with the GT box**: the GT box or the GT box turned by pi,
//!   whichever has the smaller sum of corner distances to the prediction (the better of the
//!   two heading correspondences, as the training's corner loss takes). Corner errors are
//!   `gt_k - pred_k` per component; parameter errors are `gt - pred` for `x y z h w l` and
//!   the wrapped `ry` difference of that orientation.
//! - **Average corner loss per component** (the paper's "average corner loss of the y
//!   component ... 0.056, x (0.187), z (0.304)"): the mean, over matched detections and their
//!   8 corners, of the corner-Laplace NLL `ln(2 b) + |x_gt - mu| / b` of that component
//!   (the training loss's term, eq. 4, nats). The paper does not say whether it averages or
//!   sums over corners; the per-box sum is 8 times the reported mean.
//! - **Difficulty** of a detection: KITTI's level of its matched GT box (easy, moderate,
//!   hard by 2D height, occlusion and truncation as the devkit's limits), `unrated` beyond
//!   hard, `None` when unmatched.

use super::input::DetInput;
use super::matching::Match;
use cu_core::box3::wrap_angle;
use cu_core::kitti::Object;
use cu_core::kld::{self, KldTolerances, KldValue};
use cu_core::laplace::{self, CornerScales};
use cu_core::{Box3, Corners, Vec3};
use serde::{Deserialize, Serialize};

/// The three camera-rect components, in the order of [`CornerScales`]'s inner arrays.
pub const COMPONENTS: [&str; 3] = ["x", "y", "z"];

/// KLD-UD above this counts as "high" (the paper's Fig. KLDUDvsD discussion).
pub const KLD_UD_HIGH: f64 = 0.05;

/// KITTI difficulty of a GT box.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DifficultyLevel {
    /// Height > 40 px, fully visible, truncation <= 0.15.
    Easy,
    /// Height > 25 px, at most partly occluded, truncation <= 0.30.
    Moderate,
    /// Height > 25 px, at most largely occluded, truncation <= 0.50.
    Hard,
    /// Beyond hard (ignored by KITTI's AP).
    Unrated,
}

impl DifficultyLevel {
    /// The name (`easy`, `moderate`, `hard`, `unrated`).
    pub fn name(self) -> &'static str {
        match self {
            Self::Easy => "easy",
            Self::Moderate => "moderate",
            Self::Hard => "hard",
            Self::Unrated => "unrated",
        }
    }
}

/// The easiest KITTI difficulty whose limits `gt` meets (the devkit's limits of
/// [`crate::kitti_ap::DIFFICULTIES`]: a box counts at a level when its occlusion and
/// truncation are within the limits and its 2D height is above the minimum).
pub fn difficulty(gt: &Object) -> DifficultyLevel {
    let levels = [
        DifficultyLevel::Easy,
        DifficultyLevel::Moderate,
        DifficultyLevel::Hard,
    ];
    crate::kitti_ap::DIFFICULTIES
        .iter()
        .zip(levels)
        .find(|(d, _)| {
            gt.occluded <= d.max_occlusion
                && gt.truncated <= d.max_truncation
                && gt.bbox.height() > d.min_height
        })
        .map_or(DifficultyLevel::Unrated, |(_, l)| l)
}

/// `sum_k 2 b_kj^2` per component `j` (x, y, z), square metres.
pub fn component_variances(scales: &CornerScales) -> [f64; 3] {
    std::array::from_fn(|j| scales.iter().map(|s| laplace::variance(s[j])).sum())
}

/// The GT box in the orientation (as labelled, or turned by pi) whose corners are closest to
/// `pred`'s (smaller sum of corner distances; ties keep the label's), and its corners.
pub fn corresponding_gt(pred: &Box3, gt: &Box3) -> (Box3, Corners) {
    let pc = pred.corners();
    let cost = |c: &Corners| -> f64 { c.iter().zip(&pc).map(|(a, b)| (a - b).norm()).sum() };
    let a = gt.corners();
    let flipped = gt.flipped();
    let b = flipped.corners();
    if cost(&b) < cost(&a) {
        (flipped, b)
    } else {
        (*gt, a)
    }
}

/// What a matched detection's GT box says about its errors.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GtErrors {
    /// `gt_k - pred_k` per corner and component (see the [module docs](self)), metres.
    pub corner_errors: [[f64; 3]; 8],
    /// Corner-Laplace NLL per component, mean over the 8 corners, nats.
    pub corner_nll: [f64; 3],
    /// `gt - pred` of the 7 parameters (x y z h w l ry; ry wrapped), metres / radians.
    pub param_errors: [f64; 7],
}

/// The errors of `pred` (with its scales) against `gt` (see [`corresponding_gt`]).
pub fn gt_errors(pred: &Box3, scales: &CornerScales, gt: &Box3) -> GtErrors {
    let (g, gc) = corresponding_gt(pred, gt);
    let pc = pred.corners();
    let corner_errors: [[f64; 3]; 8] =
        std::array::from_fn(|k| std::array::from_fn(|j| gc[k][j] - pc[k][j]));
    let corner_nll = std::array::from_fn(|j| {
        (0..8)
            .map(|k| laplace::nll(gc[k][j], pc[k][j], scales[k][j].ln()))
            .sum::<f64>()
            / 8.0
    });
    let param_errors = [
        g.x - pred.x,
        g.y - pred.y,
        g.z - pred.z,
        g.h - pred.h,
        g.w - pred.w,
        g.l - pred.l,
        wrap_angle(g.ry - pred.ry),
    ];
    GtErrors {
        corner_errors,
        corner_nll,
        param_errors,
    }
}

/// Everything `cu explain` knows about one detection.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DetectionRecord {
    /// Frame id.
    pub frame: String,
    /// Index in the frame's sidecar.
    pub index: usize,
    /// Class name.
    pub class: String,
    /// Score.
    pub score: f64,
    /// Predicted box.
    pub box3: Box3,
    /// Ground range of the predicted box, metres.
    pub distance: f64,
    /// Best 3D IoU with a GT box of the class (0 if none), see [`Match`].
    pub iou: f64,
    /// Index of the matched GT box, if matched.
    pub matched_gt: Option<usize>,
    /// Difficulty of the matched GT box.
    pub difficulty: Option<DifficultyLevel>,
    /// Laplace scales `b`, metres.
    pub scales: CornerScales,
    /// Per-corner variance `sum_j 2 b_kj^2`, square metres.
    pub corner_variances: [f64; 8],
    /// Overall variance per component, square metres.
    pub component_variance: [f64; 3],
    /// Sum of `component_variance`, square metres.
    pub total_variance: f64,
    /// Points inside the predicted box.
    pub n_points: usize,
    /// KLD-UD (nats) or why it is undefined.
    pub kld_ud: KldValue,
    /// KLD-UD of uniform corner variances with the same points: the baseline a model
    /// that knew nothing of the point distribution would score.
    pub kld_ud_uniform: KldValue,
    /// KLD-R (nats) or why it is undefined.
    pub kld_r: KldValue,
    /// Corner with the smallest mean distance to the points (densest side).
    pub nearest_corner: Option<usize>,
    /// Corner with the smallest variance.
    pub least_uncertain_corner: usize,
    /// Errors against the matched GT box.
    pub gt: Option<GtErrors>,
    /// `pairs` variances of the 7 parameters (sidecar's, else recomputed).
    pub pairs_variances: Option<[f64; 7]>,
    /// Diagonal of the `wls` covariance (sidecar's, else recomputed).
    pub wls_variances: Option<[f64; 7]>,
    /// The calibrated values of the sidecar (a calibrated bundle); absent otherwise, and in
    /// records written before calibration existed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibrated: Option<Calibrated>,
}

/// A detection's calibrated uncertainty, as its sidecar has it
/// ([`cu_core::sidecar::CalibratedVariances`], without the covariance).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Calibrated {
    /// The map the bundle applied.
    pub method: cu_core::uncertainty_maps::CalibrationMethod,
    /// The correlation-aware recovery's variances before the map (x y z h w l ry).
    pub recovered: [f64; 7],
    /// Calibrated variances of x y z h w l ry.
    pub variances: [f64; 7],
    /// Calibrated corner Laplace scales.
    pub scales: CornerScales,
}

/// Computes the record of one detection. `points` are the points inside its predicted box
/// (camera rect); `gt` the frame's GT list that `m` indexes.
///
/// # Errors
/// [`cu_core::CoreError::NonFinite`] or [`cu_core::CoreError::InvalidScale`] for non-finite
/// inputs (the KLD functions' checks).
pub fn detection_record(
    frame: &str,
    det: &DetInput,
    m: &Match,
    gt: &[Object],
    points: &[Vec3],
    tol: &KldTolerances,
) -> cu_core::Result<DetectionRecord> {
    let corners = det.box3.corners();
    let component_variance = component_variances(&det.scales);
    let matched = m.matched_gt.and_then(|i| gt.get(i));
    let pairs = det.pairs.or_else(|| {
        cu_core::recovery::pairs(&det.box3, &det.scales, Default::default())
            .ok()
            .map(|p| p.variances.to_array())
    });
    let wls = det
        .wls
        .map(|c| std::array::from_fn(|i| c[i][i]))
        .or_else(|| {
            cu_core::recovery::wls(&det.box3, &det.scales)
                .ok()
                .map(|c| std::array::from_fn(|i| c[(i, i)]))
        });
    Ok(DetectionRecord {
        frame: frame.to_string(),
        index: det.index,
        class: det.kind.as_str().to_string(),
        score: det.score,
        box3: det.box3,
        distance: det.box3.ground_range(),
        iou: m.best_iou,
        matched_gt: m.matched_gt,
        difficulty: matched.map(difficulty),
        scales: det.scales,
        corner_variances: kld::corner_variances(&det.scales),
        component_variance,
        total_variance: component_variance.iter().sum(),
        n_points: points.len(),
        kld_ud: kld::kld_ud(&corners, points, &det.scales, tol)?,
        kld_ud_uniform: kld::kld_ud(&corners, points, &[[1.0; 3]; 8], tol)?,
        kld_r: kld::kld_r(&corners, &det.scales, tol)?,
        nearest_corner: kld::nearest_corner_to_points(&corners, points),
        least_uncertain_corner: kld::least_uncertain_corner(&det.scales),
        gt: matched.map(|g| gt_errors(&det.box3, &det.scales, &g.box3)),
        pairs_variances: pairs,
        wls_variances: wls,
        calibrated: det.calibrated,
    })
}

/// Mean, standard deviation (`n - 1`) and standard error of a sample.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MeanStd {
    /// Sample size.
    pub n: usize,
    /// Mean.
    pub mean: f64,
    /// Standard deviation with `n - 1` (0 for `n = 1`).
    pub std: f64,
    /// Standard error of the mean `std / sqrt(n)`.
    pub sem: f64,
}

/// [`MeanStd`] of `v`; `None` if empty.
pub fn mean_std(v: &[f64]) -> Option<MeanStd> {
    if v.is_empty() {
        return None;
    }
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    let var = if v.len() > 1 {
        v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)
    } else {
        0.0
    };
    let std = var.sqrt();
    Some(MeanStd {
        n: v.len(),
        mean,
        std,
        sem: std / n.sqrt(),
    })
}

/// The median (mean of the two middle values for an even count), `None` if empty. Sorts
/// with `total_cmp`.
pub fn median(v: &[f64]) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let n = s.len();
    Some(if n % 2 == 1 {
        s[n / 2]
    } else {
        (s[n / 2 - 1] + s[n / 2]) / 2.0
    })
}

/// Pearson's correlation coefficient and the least-squares slope of `y` on `x`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Correlation {
    /// Pairs used.
    pub n: usize,
    /// Pearson's r in [-1, 1]; `None` for fewer than 3 pairs or a constant variable.
    pub r: Option<f64>,
    /// Slope of the least-squares line `y = a + slope x`; `None` when `x` is constant or
    /// fewer than 2 pairs.
    pub slope: Option<f64>,
}

/// [`Correlation`] of paired samples (lengths must match; extra elements are ignored).
pub fn correlation(x: &[f64], y: &[f64]) -> Correlation {
    let n = x.len().min(y.len());
    let (x, y) = (&x[..n], &y[..n]);
    if n < 2 {
        return Correlation {
            n,
            r: None,
            slope: None,
        };
    }
    let nf = n as f64;
    let mx = x.iter().sum::<f64>() / nf;
    let my = y.iter().sum::<f64>() / nf;
    let (mut sxx, mut syy, mut sxy) = (0.0, 0.0, 0.0);
    for (a, b) in x.iter().zip(y) {
        let (dx, dy) = (a - mx, b - my);
        sxx += dx * dx;
        syy += dy * dy;
        sxy += dx * dy;
    }
    let slope = (sxx > 0.0).then(|| sxy / sxx);
    let r = (n >= 3 && sxx > 0.0 && syy > 0.0).then(|| (sxy / (sxx * syy).sqrt()).clamp(-1.0, 1.0));
    Correlation { n, r, slope }
}

/// The statistics of the detections in one distance bin `[lo, hi)`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DistanceBin {
    /// Lower edge, metres.
    pub lo: f64,
    /// Upper edge, metres.
    pub hi: f64,
    /// Detections in the bin.
    pub n: usize,
    /// Component variance (x, y, z) statistics, square metres (Fig. 2a).
    pub component_variance: [Option<MeanStd>; 3],
    /// Total variance statistics, square metres.
    pub total_variance: Option<MeanStd>,
    /// Detections with a defined KLD-UD.
    pub n_kld_ud: usize,
    /// Of those, how many have KLD-UD > [`KLD_UD_HIGH`].
    pub n_kld_ud_high: usize,
    /// `n_kld_ud_high / n_kld_ud`.
    pub share_kld_ud_high: Option<f64>,
    /// Median KLD-UD in the bin, nats.
    pub median_kld_ud: Option<f64>,
    /// Mean IoU in the bin.
    pub mean_iou: Option<f64>,
}

/// Bins the records by distance, `width` metres per bin from 0, up to the last non-empty bin
/// (empty bins in between are kept, with `n = 0`).
pub fn distance_bins(records: &[DetectionRecord], width: f64) -> Vec<DistanceBin> {
    if records.is_empty() || width.is_nan() || width <= 0.0 {
        return Vec::new();
    }
    let idx = |d: f64| (d.max(0.0) / width).floor() as usize;
    let nbins = records
        .iter()
        .map(|r| idx(r.distance))
        .max()
        .map_or(0, |m| m + 1);
    (0..nbins)
        .map(|b| {
            let rs: Vec<&DetectionRecord> =
                records.iter().filter(|r| idx(r.distance) == b).collect();
            let klds: Vec<f64> = rs.iter().filter_map(|r| r.kld_ud.value()).collect();
            let high = klds.iter().filter(|v| **v > KLD_UD_HIGH).count();
            let ious: Vec<f64> = rs.iter().map(|r| r.iou).collect();
            DistanceBin {
                lo: b as f64 * width,
                hi: (b + 1) as f64 * width,
                n: rs.len(),
                component_variance: std::array::from_fn(|j| {
                    mean_std(
                        &rs.iter()
                            .map(|r| r.component_variance[j])
                            .collect::<Vec<_>>(),
                    )
                }),
                total_variance: mean_std(&rs.iter().map(|r| r.total_variance).collect::<Vec<_>>()),
                n_kld_ud: klds.len(),
                n_kld_ud_high: high,
                share_kld_ud_high: (!klds.is_empty()).then(|| high as f64 / klds.len() as f64),
                median_kld_ud: median(&klds),
                mean_iou: mean_std(&ious).map(|m| m.mean),
            }
        })
        .collect()
}

/// Lower edges of the [`point_bins`]: points inside the predicted box.
pub const POINT_BIN_EDGES: [usize; 6] = [0, 1, 10, 30, 100, 300];

/// Detections grouped by the number of points inside the predicted box (point density).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PointBin {
    /// Fewest points in the bin (inclusive).
    pub lo: usize,
    /// Most points in the bin plus one (exclusive); `None` for the last, open bin.
    pub hi: Option<usize>,
    /// Detections in the bin.
    pub n: usize,
    /// Total variance statistics, square metres.
    pub total_variance: Option<MeanStd>,
    /// Mean ground range of the bin's boxes, metres (density and range are confounded: far
    /// boxes have fewer points).
    pub mean_distance: Option<f64>,
    /// Mean IoU in the bin.
    pub mean_iou: Option<f64>,
}

/// Bins the records by the points inside the predicted box ([`POINT_BIN_EDGES`]); every bin is
/// returned, empty ones with `n = 0`.
pub fn point_bins(records: &[DetectionRecord]) -> Vec<PointBin> {
    POINT_BIN_EDGES
        .iter()
        .enumerate()
        .map(|(k, &lo)| {
            let hi = POINT_BIN_EDGES.get(k + 1).copied();
            let rs: Vec<&DetectionRecord> = records
                .iter()
                .filter(|r| r.n_points >= lo && hi.is_none_or(|h| r.n_points < h))
                .collect();
            let col = |f: fn(&DetectionRecord) -> f64| rs.iter().map(|r| f(r)).collect::<Vec<_>>();
            PointBin {
                lo,
                hi,
                n: rs.len(),
                total_variance: mean_std(&col(|r| r.total_variance)),
                mean_distance: mean_std(&col(|r| r.distance)).map(|m| m.mean),
                mean_iou: mean_std(&col(|r| r.iou)).map(|m| m.mean),
            }
        })
        .collect()
}

/// The average corner loss per component over the matched detections (see the
/// [module docs](self)).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CornerLoss {
    /// Matched detections averaged.
    pub n_boxes: usize,
    /// Mean corner-Laplace NLL per corner, x y z, nats (the paper's 0.187, 0.056, 0.304).
    pub mean_nll: [f64; 3],
    /// Mean absolute corner error per component, metres.
    pub mean_abs_error: [f64; 3],
    /// Mean Laplace scale `b` per component, metres.
    pub mean_scale: [f64; 3],
}

/// [`CornerLoss`] of the matched records; `None` if none is matched.
pub fn corner_loss(records: &[DetectionRecord]) -> Option<CornerLoss> {
    let m: Vec<(&DetectionRecord, &GtErrors)> = records
        .iter()
        .filter_map(|r| r.gt.as_ref().map(|g| (r, g)))
        .collect();
    if m.is_empty() {
        return None;
    }
    let n = m.len() as f64;
    Some(CornerLoss {
        n_boxes: m.len(),
        mean_nll: std::array::from_fn(|j| m.iter().map(|(_, g)| g.corner_nll[j]).sum::<f64>() / n),
        mean_abs_error: std::array::from_fn(|j| {
            m.iter()
                .map(|(_, g)| g.corner_errors.iter().map(|e| e[j].abs()).sum::<f64>() / 8.0)
                .sum::<f64>()
                / n
        }),
        mean_scale: std::array::from_fn(|j| {
            m.iter()
                .map(|(r, _)| r.scales.iter().map(|s| s[j]).sum::<f64>() / 8.0)
                .sum::<f64>()
                / n
        }),
    })
}

/// Claim 1: beyond 10 m, the variance of every component grows with distance.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DistanceClaim {
    /// Whether it holds (the least-squares slope of each component's overall variance on
    /// distance, over the detections beyond `min_distance`, is positive for x, y and z);
    /// `None` with fewer than 3 such detections.
    pub holds: Option<bool>,
    /// The distance from which it is tested, metres (10).
    pub min_distance: f64,
    /// Variance vs distance per component (x, y, z) beyond `min_distance`.
    pub per_component: [Correlation; 3],
}

/// Claim 2: total variance falls as IoU rises.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct IouClaim {
    /// Whether Pearson's r of total variance vs IoU is negative (`None` when undefined).
    pub holds: Option<bool>,
    /// Over all detections (best IoU, 0 for false positives).
    pub all: Correlation,
    /// Over the matched detections only.
    pub matched: Correlation,
}

/// Claim 3: the lower-uncertainty corners are on the denser side of the points.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DensityClaim {
    /// Whether the share of boxes whose least-uncertain corner is the corner nearest the
    /// points beats chance (1/8) *and* the median KLD-UD is below that of uniform corner
    /// variances; `None` without a box that has points.
    pub holds: Option<bool>,
    /// Boxes with points (defined KLD-UD).
    pub n: usize,
    /// Median KLD-UD, nats.
    pub median_kld_ud: Option<f64>,
    /// Median KLD-UD of uniform corner variances for the same boxes, nats (the baseline).
    pub median_kld_ud_uniform: Option<f64>,
    /// Share of boxes with KLD-UD below [`KLD_UD_HIGH`].
    pub share_kld_ud_low: Option<f64>,
    /// Share of boxes whose corner nearest the points is the least uncertain.
    pub share_nearest_is_least_uncertain: Option<f64>,
    /// The chance level of that share, 1/8.
    pub chance: f64,
    /// Median KLD-R of the boxes with a defined KLD-R, nats.
    pub median_kld_r: Option<f64>,
}

/// The paper's three claims, tested in numbers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Claims {
    /// Variance grows with distance beyond 10 m.
    pub variance_grows_with_distance: DistanceClaim,
    /// Total variance falls as IoU rises.
    pub variance_falls_with_iou: IouClaim,
    /// Lower-uncertainty corners on the denser side.
    pub confident_corners_on_dense_side: DensityClaim,
}

/// Tests the three claims on the records.
pub fn claims(records: &[DetectionRecord]) -> Claims {
    claims_of(&records.iter().collect::<Vec<_>>())
}

/// [`claims`] of records given by reference (a bootstrap resample repeats some).
pub fn claims_of(records: &[&DetectionRecord]) -> Claims {
    let min_distance = 10.0;
    let far: Vec<&DetectionRecord> = records
        .iter()
        .copied()
        .filter(|r| r.distance >= min_distance)
        .collect();
    let d: Vec<f64> = far.iter().map(|r| r.distance).collect();
    let per_component: [Correlation; 3] = std::array::from_fn(|j| {
        correlation(
            &d,
            &far.iter()
                .map(|r| r.component_variance[j])
                .collect::<Vec<_>>(),
        )
    });
    let grows = (far.len() >= 3).then(|| {
        per_component
            .iter()
            .all(|c| c.slope.is_some_and(|s| s > 0.0))
    });

    let iou: Vec<f64> = records.iter().copied().map(|r| r.iou).collect();
    let tv: Vec<f64> = records.iter().copied().map(|r| r.total_variance).collect();
    let all = correlation(&iou, &tv);
    let (mi, mt): (Vec<f64>, Vec<f64>) = records
        .iter()
        .copied()
        .filter(|r| r.matched_gt.is_some())
        .map(|r| (r.iou, r.total_variance))
        .unzip();
    let matched = correlation(&mi, &mt);

    let with_points: Vec<&DetectionRecord> = records
        .iter()
        .copied()
        .filter(|r| r.kld_ud.value().is_some())
        .collect();
    let kud: Vec<f64> = with_points
        .iter()
        .filter_map(|r| r.kld_ud.value())
        .collect();
    let kuni: Vec<f64> = with_points
        .iter()
        .filter_map(|r| r.kld_ud_uniform.value())
        .collect();
    let n = with_points.len();
    let share = (n > 0).then(|| {
        with_points
            .iter()
            .filter(|r| r.nearest_corner == Some(r.least_uncertain_corner))
            .count() as f64
            / n as f64
    });
    let share_low =
        (n > 0).then(|| kud.iter().filter(|v| **v < KLD_UD_HIGH).count() as f64 / n as f64);
    let (med, med_uni) = (median(&kud), median(&kuni));
    let chance = 1.0 / 8.0;
    let dense = match (share, med, med_uni) {
        (Some(s), Some(m), Some(u)) => Some(s > chance && m < u),
        _ => None,
    };
    let kr: Vec<f64> = records
        .iter()
        .copied()
        .filter_map(|r| r.kld_r.value())
        .collect();
    Claims {
        variance_grows_with_distance: DistanceClaim {
            holds: grows,
            min_distance,
            per_component,
        },
        variance_falls_with_iou: IouClaim {
            holds: all.r.map(|r| r < 0.0),
            all,
            matched,
        },
        confident_corners_on_dense_side: DensityClaim {
            holds: dense,
            n,
            median_kld_ud: med,
            median_kld_ud_uniform: med_uni,
            share_kld_ud_low: share_low,
            share_nearest_is_least_uncertain: share,
            chance,
            median_kld_r: median(&kr),
        },
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::uncertainty::matching::Match;
    use approx::assert_relative_eq;
    use cu_core::calib::Rect;
    use cu_core::kitti::ObjectType;
    use cu_core::points::points_in_box;

    fn car(z: f64) -> Box3 {
        Box3::from_kitti(1.5, 1.6, 4.0, 1.0, 1.7, z, 0.4)
    }

    /// A matched detection of `pred` (scales `scales`) against `truth` at `iou`, without
    /// variances, KLD or recoveries: the other modules' tests set what they need.
    pub(crate) fn matched_record(
        pred: Box3,
        scales: CornerScales,
        truth: &Box3,
        iou: f64,
    ) -> DetectionRecord {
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
            pairs_variances: None,
            wls_variances: None,
            calibrated: None,
        }
    }

    fn gt_obj(b: Box3, height: f64, occ: i32, trunc: f64) -> Object {
        Object {
            kind: ObjectType::Car,
            truncated: trunc,
            occluded: occ,
            alpha: b.alpha(),
            bbox: Rect {
                x1: 100.0,
                y1: 100.0,
                x2: 200.0,
                y2: 100.0 + height,
            },
            box3: b,
            score: None,
        }
    }

    fn det(b: Box3, scales: CornerScales) -> DetInput {
        DetInput {
            index: 0,
            kind: ObjectType::Car,
            score: 0.9,
            box3: b,
            scales,
            pairs: None,
            wls: None,
            calibrated: None,
        }
    }

    fn matched(iou: f64) -> Match {
        Match {
            best_gt: Some(0),
            best_iou: iou,
            matched_gt: Some(0),
            matched_iou: iou,
        }
    }

    /// Points on the face of corners 0, 1, 4, 5 (front face, local x = +l/2), inside the box.
    fn front_face_points(b: &Box3) -> Vec<Vec3> {
        let r = cu_core::box3::rot_y(b.ry);
        let mut pts = Vec::new();
        for i in 0..6 {
            for j in 0..6 {
                let local = Vec3::new(
                    b.l / 2.0 - 0.05,
                    -b.h * (0.1 + 0.15 * i as f64),
                    b.w * (-0.45 + 0.18 * j as f64),
                );
                pts.push(r * local + b.location());
            }
        }
        pts
    }

    /// Scales small on the front face: the far corners are about 4.5 times as far from the
    /// points, so a variance ratio of 4 (scales 0.1 vs 0.2) is nearly proportional.
    fn front_small_scales() -> CornerScales {
        std::array::from_fn(|k| [if matches!(k, 0 | 1 | 4 | 5) { 0.1 } else { 0.2 }; 3])
    }

    #[test]
    fn difficulty_levels_follow_the_devkit_limits() {
        let b = car(20.0);
        assert_eq!(difficulty(&gt_obj(b, 50.0, 0, 0.0)), DifficultyLevel::Easy);
        assert_eq!(
            difficulty(&gt_obj(b, 40.0, 0, 0.0)),
            DifficultyLevel::Moderate
        );
        assert_eq!(
            difficulty(&gt_obj(b, 50.0, 1, 0.2)),
            DifficultyLevel::Moderate
        );
        assert_eq!(difficulty(&gt_obj(b, 30.0, 2, 0.4)), DifficultyLevel::Hard);
        assert_eq!(
            difficulty(&gt_obj(b, 20.0, 0, 0.0)),
            DifficultyLevel::Unrated
        );
        assert_eq!(
            difficulty(&gt_obj(b, 50.0, 3, 0.0)),
            DifficultyLevel::Unrated
        );
    }

    #[test]
    fn points_on_one_face_make_its_corners_the_confident_and_nearest_ones() {
        let b = car(15.0);
        let mut pts = front_face_points(&b);
        // A few more points close to corner 0 (bottom, front, +w/2): the densest corner.
        let c0 = b.corners()[0];
        for t in 1..=5 {
            pts.push(c0 + (b.center() - c0) * (0.04 * t as f64));
        }
        let mut idx = Vec::new();
        points_in_box(&b, 0.0, &pts, &mut idx);
        assert_eq!(
            idx.len(),
            pts.len(),
            "the face points must be inside the box"
        );
        let gt = vec![gt_obj(b, 60.0, 0, 0.0)];
        let tol = KldTolerances::default();
        let mut scales = front_small_scales();
        scales[0] = [0.09; 3];
        let r = detection_record("f", &det(b, scales), &matched(1.0), &gt, &pts, &tol).unwrap();
        assert_eq!(r.n_points, 41);
        assert_eq!(r.nearest_corner, Some(0));
        assert_eq!(r.least_uncertain_corner, 0);
        let (ud, uni) = (r.kld_ud.value().unwrap(), r.kld_ud_uniform.value().unwrap());
        assert!(ud < uni, "kld-ud {ud} vs uniform {uni}");
        // Reversed scales (confident where there are no points): worse than uniform.
        let rev: CornerScales =
            std::array::from_fn(|k| [if matches!(k, 0 | 1 | 4 | 5) { 0.2 } else { 0.1 }; 3]);
        let r2 = detection_record("f", &det(b, rev), &matched(1.0), &gt, &pts, &tol).unwrap();
        assert!(r2.kld_ud.value().unwrap() > uni);
        assert!(!matches!(r2.least_uncertain_corner, 0 | 1 | 4 | 5));
        // The density claim on the first box holds, on the reversed one it does not.
        let c = claims(std::slice::from_ref(&r));
        assert_eq!(c.confident_corners_on_dense_side.holds, Some(true));
        let c2 = claims(std::slice::from_ref(&r2));
        assert_eq!(c2.confident_corners_on_dense_side.holds, Some(false));
        assert_eq!(
            c2.confident_corners_on_dense_side
                .share_nearest_is_least_uncertain,
            Some(0.0)
        );
    }

    #[test]
    fn component_variances_and_corner_loss_by_hand() {
        let mut s = [[0.1, 0.2, 0.3]; 8];
        s[3] = [0.2, 0.2, 0.2];
        let v = component_variances(&s);
        assert_relative_eq!(v[0], 7.0 * 0.02 + 0.08, epsilon = 1e-12);
        assert_relative_eq!(v[1], 8.0 * 0.08, epsilon = 1e-12);
        // Perfect prediction: NLL = ln(2 b) per component, errors 0.
        let b = car(30.0);
        let e = gt_errors(&b, &[[0.1, 0.2, 0.4]; 8], &b);
        for (j, bj) in [0.1f64, 0.2, 0.4].into_iter().enumerate() {
            assert_relative_eq!(e.corner_nll[j], (2.0 * bj).ln(), epsilon = 1e-12);
        }
        assert!(e.corner_errors.iter().flatten().all(|x| x.abs() < 1e-12));
        // Shifted GT by 0.3 m in x: |e| / b added to the x loss; flipped GT is the same box.
        let g = Box3 {
            x: b.x + 0.3,
            ..b.flipped()
        };
        let e = gt_errors(&b, &[[0.1; 3]; 8], &g);
        assert_relative_eq!(e.corner_nll[0], (0.2f64).ln() + 3.0, epsilon = 1e-9);
        assert_relative_eq!(e.param_errors[0], 0.3, epsilon = 1e-12);
        assert!(
            e.param_errors[6].abs() < 1e-12,
            "flipped orientation chosen"
        );
        let r = DetectionRecord {
            gt: Some(e),
            ..detection_record(
                "f",
                &det(b, [[0.1; 3]; 8]),
                &matched(0.8),
                &[gt_obj(g, 60.0, 0, 0.0)],
                &[],
                &KldTolerances::default(),
            )
            .unwrap()
        };
        let cl = corner_loss(&[r]).unwrap();
        assert_eq!(cl.n_boxes, 1);
        assert_relative_eq!(cl.mean_abs_error[0], 0.3, epsilon = 1e-9);
        assert_relative_eq!(cl.mean_scale[2], 0.1, epsilon = 1e-12);
    }

    #[test]
    fn helpers_by_hand() {
        let m = mean_std(&[1.0, 2.0, 3.0, 4.0]).unwrap();
        assert_relative_eq!(m.mean, 2.5);
        assert_relative_eq!(m.std, (5.0f64 / 3.0).sqrt(), epsilon = 1e-12);
        assert_relative_eq!(m.sem, m.std / 2.0);
        assert_eq!(mean_std(&[]), None);
        assert_eq!(median(&[3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(median(&[4.0, 1.0, 2.0, 3.0]), Some(2.5));
        let c = correlation(&[1.0, 2.0, 3.0, 4.0], &[8.0, 6.0, 4.0, 2.0]);
        assert_relative_eq!(c.r.unwrap(), -1.0);
        assert_relative_eq!(c.slope.unwrap(), -2.0);
        assert_eq!(correlation(&[1.0, 1.0, 1.0], &[1.0, 2.0, 3.0]).r, None);
        // Hand value: x = 1..5, y = 2 4 5 4 5: sxy = 6, sxx = 10, syy = 6.
        let c = correlation(&[1.0, 2.0, 3.0, 4.0, 5.0], &[2.0, 4.0, 5.0, 4.0, 5.0]);
        assert_relative_eq!(c.r.unwrap(), 6.0 / 60f64.sqrt(), epsilon = 1e-12);
        assert_relative_eq!(c.slope.unwrap(), 0.6, epsilon = 1e-12);
    }

    /// Synthetic records: variance growing with distance beyond 10 m and falling with IoU.
    /// 40 matched cars from 6 m to 64.5 m whose variance grows with distance and falls
    /// with IoU (one frame, "f").
    pub(crate) fn synthetic_records() -> Vec<DetectionRecord> {
        let tol = KldTolerances::default();
        (0..40)
            .map(|i| {
                let z = 6.0 + i as f64 * 1.5;
                let b = car(z);
                let iou = 0.95 - 0.01 * i as f64;
                let s = 0.02 + 0.004 * z;
                let mut s3 = [[s, 0.5 * s, 1.5 * s]; 8];
                s3[0] = [0.8 * s, 0.4 * s, 1.2 * s];
                let pts = front_face_points(&b);
                detection_record(
                    "f",
                    &det(b, s3),
                    &matched(iou),
                    &[gt_obj(b, 60.0, 0, 0.0)],
                    &pts,
                    &tol,
                )
                .unwrap()
            })
            .collect()
    }

    #[test]
    fn bins_and_claims_on_synthetic_records() {
        let rs = synthetic_records();
        let bins = distance_bins(&rs, 5.0);
        assert_eq!(
            bins.len(),
            ((6.0 + 39.0 * 1.5) / 5.0f64).floor() as usize + 1
        );
        assert_eq!(bins.iter().map(|b| b.n).sum::<usize>(), rs.len());
        assert_eq!(bins[0].n, 0);
        let b1 = &bins[1];
        assert_eq!((b1.lo, b1.hi), (5.0, 10.0));
        let means: Vec<f64> = bins
            .iter()
            .filter_map(|b| b.component_variance[2].map(|m| m.mean))
            .collect();
        assert!(means.windows(2).all(|w| w[1] > w[0]), "{means:?}");
        let c = claims(&rs);
        assert_eq!(c.variance_grows_with_distance.holds, Some(true));
        assert_eq!(c.variance_falls_with_iou.holds, Some(true));
        assert!(c.variance_falls_with_iou.all.r.unwrap() < -0.9);
        // Variance falling with distance: claim 1 fails.
        let mut rev = rs.clone();
        for r in &mut rev {
            r.distance = 100.0 - r.distance;
        }
        assert_eq!(claims(&rev).variance_grows_with_distance.holds, Some(false));
        assert_eq!(claims(&[]).variance_grows_with_distance.holds, None);
        assert_eq!(claims(&[]).variance_falls_with_iou.holds, None);
    }

    #[test]
    fn point_bins_by_hand() {
        let mut rs = synthetic_records();
        rs.truncate(4);
        for (r, (n, tv)) in rs
            .iter_mut()
            .zip([(0, 4.0), (9, 2.0), (10, 1.0), (1000, 0.5)])
        {
            r.n_points = n;
            r.total_variance = tv;
        }
        let bins = point_bins(&rs);
        assert_eq!(bins.len(), POINT_BIN_EDGES.len());
        assert_eq!(
            bins.iter().map(|b| b.n).collect::<Vec<_>>(),
            [1, 1, 1, 0, 0, 1]
        );
        assert_eq!((bins[1].lo, bins[1].hi), (1, Some(10)));
        assert_eq!((bins[5].lo, bins[5].hi), (300, None));
        assert_relative_eq!(bins[2].total_variance.unwrap().mean, 1.0);
        assert_relative_eq!(bins[5].mean_distance.unwrap(), rs[3].distance);
        assert_eq!(bins[3].total_variance, None);
        assert!(point_bins(&[]).iter().all(|b| b.n == 0));
    }
}
