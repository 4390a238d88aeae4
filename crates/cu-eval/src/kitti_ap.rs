//! KITTI average precision, with the semantics of the official devkit (`evaluate_object.cpp`,
//! the 2019 version with 40 recall points).
//!
//! The rules, in the order the devkit applies them (see also the project's KITTI-EVAL notes):
//!
//! 1. *Clean data* per frame, class and difficulty: a ground-truth (GT) box of the class is
//!    *ignored* if its occlusion or truncation exceeds the difficulty's limit or its 2D
//!    height is **at or below** the minimum; a GT box of the neighbour class (Van for Car,
//!    Person_sitting for Pedestrian) is ignored too; any other GT box is not considered.
//!    A detection whose 2D height is below the minimum is *ignored* (whatever its class);
//!    otherwise a detection of the class is *valid*, and any other is not considered.
//! 2. *Thresholds*: a first pass matches each GT box, in file order, to the
//!    highest-scoring unassigned detection whose overlap is strictly greater than the
//!    minimum overlap; the scores of the matches of valid GT boxes with valid detections are
//!    sorted and thinned to at most 41 thresholds spaced by 1/40 in recall.
//! 3. *Curve*: at each threshold (a detection counts if its score is >= it), each GT box
//!    takes the valid detection of largest overlap (ties to the earlier line), or, if no
//!    valid one overlaps, an ignored one; matches involving ignored boxes count neither way;
//!    unmatched valid detections are false positives, except those whose overlap with a
//!    DontCare region, divided by the detection's own area, exceeds the minimum overlap.
//! 4. Precision `tp / (tp + fp)` (AOS: the summed `(1 + cos(alpha_gt - alpha_det)) / 2` of
//!    the true positives over `tp + fp`) is replaced by its running maximum from the right.
//!    R40 is the mean of points 1..=40 of the 41-point curve, R11 the mean of points
//!    0, 4, ..., 40.
//!
//! [`evaluate_frames`] evaluates the benchmark's classes ([`Class`]) at the official minimum
//! overlaps; [`evaluate_specs`] applies the same rules to any class and overlaps
//! ([`ClassSpec`]), e.g. Van or the looser overlaps kitti-object-eval-python also prints.

use cu_core::Box3;
use cu_core::calib::Rect;
use cu_core::iou::{Normalise, overlap_2d, overlap_3d, overlap_bev};
use cu_core::kitti::{Object, ObjectType};
use rayon::prelude::*;
use serde::Serialize;

/// Number of points of the precision curve.
pub const N_SAMPLE_PTS: usize = 41;

/// The classes the KITTI benchmark evaluates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
pub enum Class {
    /// Cars (neighbour class: Van).
    Car,
    /// Pedestrians (neighbour class: Person_sitting).
    Pedestrian,
    /// Cyclists.
    Cyclist,
}

impl Class {
    /// All three, in the devkit's order.
    pub const ALL: [Class; 3] = [Class::Car, Class::Pedestrian, Class::Cyclist];

    /// The KITTI name.
    pub fn name(self) -> &'static str {
        match self {
            Class::Car => "Car",
            Class::Pedestrian => "Pedestrian",
            Class::Cyclist => "Cyclist",
        }
    }

    /// Parses a name case-insensitively.
    ///
    /// ```
    /// use cu_eval::Class;
    ///
    /// assert_eq!(Class::parse(" pedestrian "), Some(Class::Pedestrian));
    /// assert_eq!(Class::parse("Van"), None); // evaluated through a `ClassSpec` instead
    /// assert_eq!(Class::Car.min_overlap(), 0.7);
    /// ```
    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL
            .into_iter()
            .find(|c| c.name().eq_ignore_ascii_case(s.trim()))
    }

    /// The classes of a comma-separated list as a user gives it (blank names skipped).
    ///
    /// # Errors
    /// [`crate::EvalError::UnknownClass`] for a name that is not a class,
    /// [`crate::EvalError::NoClass`] if the list names none.
    pub fn parse_list(names: &[String]) -> Result<Vec<Self>, crate::EvalError> {
        let mut out = Vec::new();
        for name in names.iter().map(|n| n.trim()).filter(|n| !n.is_empty()) {
            match Self::parse(name) {
                Some(c) => out.push(c),
                None => {
                    return Err(crate::EvalError::UnknownClass {
                        name: name.to_string(),
                    });
                }
            }
        }
        if out.is_empty() {
            return Err(crate::EvalError::NoClass);
        }
        Ok(out)
    }

    fn object_type(self) -> ObjectType {
        match self {
            Class::Car => ObjectType::Car,
            Class::Pedestrian => ObjectType::Pedestrian,
            Class::Cyclist => ObjectType::Cyclist,
        }
    }

    /// The official minimum overlap (the same for 2D, BEV and 3D).
    pub fn min_overlap(self) -> f64 {
        match self {
            Class::Car => 0.7,
            Class::Pedestrian | Class::Cyclist => 0.5,
        }
    }

    /// The class as a [`ClassSpec`] at its official minimum overlap.
    pub fn spec(self) -> ClassSpec {
        ClassSpec::devkit(self.object_type(), [self.min_overlap(); 3])
    }

    /// The looser minimum overlaps `[bbox, bev, 3d]` that OpenPCDet's KITTI evaluation reports
    /// beside the official ones: `[0.7, 0.5, 0.5]` for Car, `[0.5, 0.25, 0.25]` otherwise
    /// (its result-string block `Car AP@0.70, 0.50, 0.50`).
    pub fn loose_overlaps(self) -> [f64; 3] {
        match self {
            Class::Car => [0.7, 0.5, 0.5],
            Class::Pedestrian | Class::Cyclist => [0.5, 0.25, 0.25],
        }
    }

    /// The class as a [`ClassSpec`] at its [`Class::loose_overlaps`].
    pub fn loose_spec(self) -> ClassSpec {
        ClassSpec::devkit(self.object_type(), self.loose_overlaps())
    }
}

/// One evaluated class in general form: the objects it takes, the neighbour class whose GT
/// is ignored rather than missed, and the minimum overlap of each metric (indexed by
/// [`Metric`]: bbox, bev, 3d). [`Class::spec`] gives the benchmark's three at their official
/// overlaps; other classes (Van, Person_sitting, Truck, ...) or other overlaps (such as the
/// looser 0.5 / 0.25 set that kitti-object-eval-python prints too) go through
/// [`evaluate_specs`] with the same matching.
#[derive(Debug, Clone, PartialEq)]
pub struct ClassSpec {
    /// The objects of this class (GT and detections), compared as [`ObjectType::parse`] does.
    pub kind: ObjectType,
    /// GT of this type is ignored (neither hit nor miss) when evaluating `kind`.
    pub neighbour: Option<ObjectType>,
    /// Minimum overlap (strictly exceeded to match) for bbox, bev and 3d.
    pub min_overlap: [f64; 3],
}

impl ClassSpec {
    /// `kind` with the devkit's neighbour rule (Van for Car, Person_sitting for Pedestrian,
    /// none for any other class) at the given minimum overlaps (bbox, bev, 3d).
    pub fn devkit(kind: ObjectType, min_overlap: [f64; 3]) -> Self {
        let neighbour = match kind {
            ObjectType::Car => Some(ObjectType::Van),
            ObjectType::Pedestrian => Some(ObjectType::PersonSitting),
            _ => None,
        };
        Self {
            kind,
            neighbour,
            min_overlap,
        }
    }
}

/// The overlap a metric matches by.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
pub enum Metric {
    /// 2D image boxes.
    Bbox,
    /// Bird's-eye view.
    Bev,
    /// 3D boxes.
    ThreeD,
}

impl Metric {
    /// All three.
    pub const ALL: [Metric; 3] = [Metric::Bbox, Metric::Bev, Metric::ThreeD];

    /// The name used in reports: `bbox`, `bev`, `3d`.
    pub fn name(self) -> &'static str {
        match self {
            Metric::Bbox => "bbox",
            Metric::Bev => "bev",
            Metric::ThreeD => "3d",
        }
    }
}

/// The three difficulty levels, as limits on GT boxes (and on detection heights).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Difficulty {
    /// Minimum 2D height, px (a GT box at or below it is ignored; a detection below it).
    pub min_height: f64,
    /// Maximum occlusion level.
    pub max_occlusion: i32,
    /// Maximum truncation.
    pub max_truncation: f64,
}

/// Easy, moderate and hard, as the official devkit defines them.
pub const DIFFICULTIES: [Difficulty; 3] = [
    Difficulty {
        min_height: 40.0,
        max_occlusion: 0,
        max_truncation: 0.15,
    },
    Difficulty {
        min_height: 25.0,
        max_occlusion: 1,
        max_truncation: 0.30,
    },
    Difficulty {
        min_height: 25.0,
        max_occlusion: 2,
        max_truncation: 0.50,
    },
];

/// The ground truth and detections of one frame.
#[derive(Debug, Clone, Default)]
pub struct FrameData {
    /// Ground-truth objects in file order (DontCare included).
    pub gt: Vec<Object>,
    /// Detections in file order (each with a score).
    pub det: Vec<Object>,
}

/// Overlaps of one frame precomputed for every (detection, GT) pair and metric, so that the
/// many passes over classes, difficulties and thresholds never recompute a polygon.
pub(crate) struct FrameOverlaps {
    n_gt: usize,
    /// `[metric][det * n_gt + gt]`, normalised by the union.
    iou: [Vec<f64>; 3],
    /// `[metric][det * n_gt + gt]`, normalised by the detection (DontCare columns only).
    over_det: [Vec<f64>; 3],
}

fn overlap(m: Metric, d: &Object, g: &Object, norm: Normalise) -> f64 {
    match m {
        Metric::Bbox => overlap_2d(&d.bbox, &g.bbox, norm),
        Metric::Bev => overlap_bev(&d.box3, &g.box3, norm),
        Metric::ThreeD => overlap_3d(&d.box3, &g.box3, norm),
    }
}

/// A cheap test that two footprints cannot intersect (distance of centres beyond the sum of
/// the half-diagonals).
fn far_apart(a: &Box3, b: &Box3) -> bool {
    let r = (a.l.hypot(a.w) + b.l.hypot(b.w)) / 2.0;
    let (dx, dz) = (a.x - b.x, a.z - b.z);
    dx * dx + dz * dz > r * r * 1.000001 + 1e-9
}

fn rect_far(a: &Rect, b: &Rect) -> bool {
    a.x2 <= b.x1 || b.x2 <= a.x1 || a.y2 <= b.y1 || b.y2 <= a.y1
}

impl FrameOverlaps {
    pub(crate) fn new(f: &FrameData) -> Self {
        let (nd, ng) = (f.det.len(), f.gt.len());
        let mut iou = [vec![0.0; nd * ng], vec![0.0; nd * ng], vec![0.0; nd * ng]];
        let mut over_det = [vec![0.0; nd * ng], vec![0.0; nd * ng], vec![0.0; nd * ng]];
        for (j, d) in f.det.iter().enumerate() {
            for (i, g) in f.gt.iter().enumerate() {
                let k = j * ng + i;
                let dc = g.kind == ObjectType::DontCare;
                for (mi, m) in Metric::ALL.into_iter().enumerate() {
                    let skip = match m {
                        Metric::Bbox => rect_far(&d.bbox, &g.bbox),
                        _ => far_apart(&d.box3, &g.box3),
                    };
                    if skip {
                        continue;
                    }
                    if dc {
                        over_det[mi][k] = overlap(m, d, g, Normalise::First);
                    } else {
                        iou[mi][k] = overlap(m, d, g, Normalise::Union);
                    }
                }
            }
        }
        Self {
            n_gt: ng,
            iou,
            over_det,
        }
    }
}

/// Per-frame result of cleaning for one class and difficulty: the GT and detection indices
/// that take part, with their ignore flags (`true` = ignored), and the DontCare indices.
pub(crate) struct Cleaned {
    pub(crate) gt: Vec<(usize, bool)>,
    pub(crate) det: Vec<(usize, bool)>,
    pub(crate) dc: Vec<usize>,
    pub(crate) n_gt: usize,
}

pub(crate) fn clean(f: &FrameData, class: Class, diff: &Difficulty) -> Cleaned {
    clean_spec(f, &class.spec(), diff)
}

pub(crate) fn clean_spec(f: &FrameData, spec: &ClassSpec, diff: &Difficulty) -> Cleaned {
    let mut gt = Vec::new();
    let mut dc = Vec::new();
    let mut n_gt = 0;
    let target = &spec.kind;
    let neighbour = spec.neighbour.as_ref();
    for (i, g) in f.gt.iter().enumerate() {
        if g.kind == ObjectType::DontCare {
            dc.push(i);
        }
        let valid = if g.kind == *target {
            1
        } else if Some(&g.kind) == neighbour {
            0
        } else {
            -1
        };
        let ignore = g.occluded > diff.max_occlusion
            || g.truncated > diff.max_truncation
            || g.bbox.height() <= diff.min_height;
        if valid == 1 && !ignore {
            gt.push((i, false));
            n_gt += 1;
        } else if valid == 0 || valid == 1 {
            gt.push((i, true));
        }
    }
    let mut det = Vec::new();
    for (j, d) in f.det.iter().enumerate() {
        if d.bbox.height() < diff.min_height {
            det.push((j, true));
        } else if d.kind == *target {
            det.push((j, false));
        }
    }
    Cleaned { gt, det, dc, n_gt }
}

#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct Stat {
    pub(crate) tp: usize,
    pub(crate) fp: usize,
    fn_: usize,
    pub(crate) similarity: f64,
    /// False when the frame had neither a TP nor a FP (its similarity is not counted).
    has_similarity: bool,
}

/// The devkit's `computeStatistics` for one frame. With `thresh = None` it is the first
/// pass (pushes the score and GT index of each true positive into `scores`); with `Some(t)`
/// it counts TP, FP and FN among the detections that do not score below `t`.
///
/// With `Some(t)` the result depends on `t` only through the set of detections `j` of `c`
/// with `!(score_j < t)`: every other input is the frame's own.
#[allow(clippy::too_many_arguments)]
pub(crate) fn statistics(
    f: &FrameData,
    ov: &FrameOverlaps,
    c: &Cleaned,
    mi: usize,
    min_overlap: f64,
    thresh: Option<f64>,
    aos: bool,
    scores: &mut Vec<(f64, usize)>,
    assigned: &mut Vec<bool>,
) -> Stat {
    let mut st = Stat::default();
    assigned.clear();
    assigned.resize(c.det.len(), false);
    let score = |j: usize| f.det[j].score.unwrap_or(0.0);
    let below = |j: usize| thresh.is_some_and(|t| score(j) < t);
    let mut sim_sum = 0.0;
    for &(gi, g_ignored) in &c.gt {
        let mut best: Option<usize> = None; // position in c.det
        let mut best_score = f64::NEG_INFINITY;
        let mut max_overlap = 0.0;
        let mut assigned_ignored = false;
        for (k, &(dj, d_ignored)) in c.det.iter().enumerate() {
            if assigned[k] || below(dj) {
                continue;
            }
            let o = ov.iou[mi][dj * ov.n_gt + gi];
            if o <= min_overlap {
                continue;
            }
            if thresh.is_none() {
                if score(dj) > best_score {
                    best = Some(k);
                    best_score = score(dj);
                }
            } else if (o > max_overlap || assigned_ignored) && !d_ignored {
                max_overlap = o;
                best = Some(k);
                assigned_ignored = false;
            } else if best.is_none() && d_ignored {
                best = Some(k);
                assigned_ignored = true;
            }
        }
        match best {
            None => {
                if !g_ignored {
                    st.fn_ += 1;
                }
            }
            Some(k) if g_ignored || c.det[k].1 => assigned[k] = true,
            Some(k) => {
                let dj = c.det[k].0;
                st.tp += 1;
                if thresh.is_none() {
                    scores.push((score(dj), gi));
                }
                if aos {
                    sim_sum += (1.0 + (f.gt[gi].alpha - f.det[dj].alpha).cos()) / 2.0;
                }
                assigned[k] = true;
            }
        }
    }
    if thresh.is_some() {
        for (k, &(dj, d_ignored)) in c.det.iter().enumerate() {
            if !(assigned[k] || d_ignored || below(dj)) {
                st.fp += 1;
            }
        }
        let mut n_stuff = 0;
        for &di in &c.dc {
            for (k, &(dj, d_ignored)) in c.det.iter().enumerate() {
                if assigned[k] || d_ignored || below(dj) {
                    continue;
                }
                if ov.over_det[mi][dj * ov.n_gt + di] > min_overlap {
                    assigned[k] = true;
                    n_stuff += 1;
                }
            }
        }
        st.fp -= n_stuff;
        if aos {
            // False positives contribute similarity 0.
            st.has_similarity = st.tp > 0 || st.fp > 0;
            st.similarity = sim_sum;
        }
    }
    st
}

/// The devkit's `getThresholds`: scores (sorted in descending order) kept each time the
/// recall estimate reaches the next 1/40 step.
pub(crate) fn thresholds(mut scores: Vec<f64>, n_gt: usize) -> Vec<f64> {
    scores.sort_by(|a, b| b.total_cmp(a));
    let n = n_gt as f64;
    let mut out = Vec::new();
    let mut current = 0.0;
    for (i, &s) in scores.iter().enumerate() {
        let l = (i + 1) as f64 / n;
        let r = if i + 1 < scores.len() {
            (i + 2) as f64 / n
        } else {
            l
        };
        if (r - current) < (current - l) && i + 1 < scores.len() {
            continue;
        }
        out.push(s);
        current += 1.0 / (N_SAMPLE_PTS as f64 - 1.0);
    }
    out
}

/// One precision curve (and, for 2D boxes, its orientation-similarity curve).
#[derive(Debug, Clone, Serialize)]
pub struct Curve {
    /// Precision at the 41 sample points after the running maximum, in [0, 1].
    pub precision: Vec<f64>,
    /// Average orientation similarity at the 41 points, in [0, 1] (2D metric only, and only
    /// when AOS is computed: by [`evaluate_frames`] when every detection has a valid alpha).
    pub aos: Option<Vec<f64>>,
    /// Number of non-ignored GT boxes.
    pub n_gt: usize,
}

fn eval_curve(
    frames: &[FrameData],
    overlaps: &[FrameOverlaps],
    spec: &ClassSpec,
    metric: Metric,
    diff: &Difficulty,
    aos: bool,
) -> Curve {
    let mi = metric as usize;
    let min_ov = spec.min_overlap[mi];
    let cleaned: Vec<Cleaned> = frames.iter().map(|f| clean_spec(f, spec, diff)).collect();
    let n_gt: usize = cleaned.iter().map(|c| c.n_gt).sum();
    let mut scores = Vec::new();
    let mut assigned = Vec::new();
    for ((f, ov), c) in frames.iter().zip(overlaps).zip(&cleaned) {
        statistics(
            f,
            ov,
            c,
            mi,
            min_ov,
            None,
            false,
            &mut scores,
            &mut assigned,
        );
    }
    let ts = thresholds(scores.into_iter().map(|(s, _)| s).collect(), n_gt);
    let mut tp = vec![0usize; ts.len()];
    let mut fp = vec![0usize; ts.len()];
    let mut sim = vec![0.0f64; ts.len()];
    let mut scratch = Vec::new();
    for ((f, ov), c) in frames.iter().zip(overlaps).zip(&cleaned) {
        if c.gt.is_empty() && c.det.is_empty() {
            continue;
        }
        // The statistics of a frame depend on the threshold only through how many of its
        // detections score at least that much: reuse them while that count is unchanged.
        let mut last: Option<(usize, Stat)> = None;
        for (t, &th) in ts.iter().enumerate() {
            let active = c
                .det
                .iter()
                .filter(|&&(dj, _)| f.det[dj].score.unwrap_or(0.0) >= th)
                .count();
            let st = match last {
                Some((n, st)) if n == active => st,
                _ => {
                    let st = statistics(
                        f,
                        ov,
                        c,
                        mi,
                        min_ov,
                        Some(th),
                        aos,
                        &mut scratch,
                        &mut assigned,
                    );
                    last = Some((active, st));
                    st
                }
            };
            tp[t] += st.tp;
            fp[t] += st.fp;
            if st.has_similarity {
                sim[t] += st.similarity;
            }
        }
    }
    finish_curve(&tp, &fp, &sim, aos, n_gt)
}

/// The curve from the per-threshold counts (the first 41 thresholds are read): precision
/// and AOS at each point, then their running maximum from the right.
pub(crate) fn finish_curve(
    tp: &[usize],
    fp: &[usize],
    sim: &[f64],
    aos: bool,
    n_gt: usize,
) -> Curve {
    let mut precision = vec![0.0; N_SAMPLE_PTS];
    let mut aos_curve = vec![0.0; N_SAMPLE_PTS];
    for t in 0..tp.len().min(N_SAMPLE_PTS) {
        let den = (tp[t] + fp[t]) as f64;
        if den > 0.0 {
            precision[t] = tp[t] as f64 / den;
            aos_curve[t] = sim[t] / den;
        }
    }
    for t in (0..N_SAMPLE_PTS.saturating_sub(1)).rev() {
        precision[t] = precision[t].max(precision[t + 1]);
        aos_curve[t] = aos_curve[t].max(aos_curve[t + 1]);
    }
    Curve {
        precision,
        aos: aos.then_some(aos_curve),
        n_gt,
    }
}

/// R40 average precision of a 41-point curve: the mean of points 1..=40, in percent.
pub fn ap_r40(curve: &[f64]) -> f64 {
    curve.iter().skip(1).take(40).sum::<f64>() / 40.0 * 100.0
}

/// R11 average precision of a 41-point curve: the mean of points 0, 4, ..., 40, in percent.
pub fn ap_r11(curve: &[f64]) -> f64 {
    curve.iter().step_by(4).take(11).sum::<f64>() / 11.0 * 100.0
}

/// The curves of one class: `[metric][difficulty]`.
#[derive(Debug, Clone, Serialize)]
pub struct ClassCurves {
    /// The class.
    pub class: Class,
    /// Curves for bbox, bev and 3d (in that order), each for easy, moderate and hard.
    pub curves: [[Curve; 3]; 3],
}

/// Whether `alpha` is the devkit's mark of a missing orientation, -10 (compared exactly, as
/// the devkit and kitti-object-eval-python do; KITTI files carry it as the literal `-10`).
#[allow(clippy::float_cmp)]
pub fn is_invalid_alpha(alpha: f64) -> bool {
    alpha == -10.0
}

/// The devkit's rule for whether AOS is computed: only when no detection of any frame has
/// the "invalid" alpha of -10.
pub fn devkit_computes_aos(frames: &[FrameData]) -> bool {
    frames
        .iter()
        .all(|f| f.det.iter().all(|d| !is_invalid_alpha(d.alpha)))
}

/// Computes every curve for `classes` over `frames`, in parallel.
///
/// AOS is computed (from the 2D pass) only when no detection has the devkit's "invalid"
/// alpha of -10, as the devkit does ([`devkit_computes_aos`]).
///
/// ```
/// use cu_core::Box3;
/// use cu_core::calib::Rect;
/// use cu_core::kitti::{Object, ObjectType};
/// use cu_eval::kitti_ap::{Class, FrameData, Metric, ap_r11, ap_r40, evaluate_frames};
///
/// let ped = |score: Option<f64>| Object {
///     kind: ObjectType::Pedestrian,
///     truncated: 0.0,
///     occluded: 0,
///     alpha: -10.0, // no orientation: the devkit computes no AOS then
///     bbox: Rect { x1: 300.0, y1: 150.0, x2: 330.0, y2: 230.0 },
///     box3: Box3::from_kitti(1.75, 0.6, 0.8, -3.0, 1.7, 12.0, 0.0),
///     score,
/// };
/// // One pedestrian, found, and a false positive of a lower score in a second frame.
/// let frames = [
///     FrameData { gt: vec![ped(None)], det: vec![ped(Some(0.9))] },
///     FrameData { gt: vec![], det: vec![ped(Some(0.4))] },
/// ];
/// let curves = evaluate_frames(&frames, &[Class::Pedestrian]);
/// let moderate_3d = &curves[0].curves[Metric::ThreeD as usize][1];
/// assert_eq!(moderate_3d.n_gt, 1);
/// assert!(moderate_3d.aos.is_none());
/// // With one GT box there is one threshold (the match's score, 0.9, where the false
/// // positive does not count): precision 1 at the first of the 41 recall points only. R11
/// // counts that point, R40 does not.
/// assert_eq!(moderate_3d.precision[0], 1.0);
/// assert!(moderate_3d.precision[1..].iter().all(|p| *p == 0.0));
/// assert!((ap_r11(&moderate_3d.precision) - 100.0 / 11.0).abs() < 1e-12);
/// assert_eq!(ap_r40(&moderate_3d.precision), 0.0);
/// ```
pub fn evaluate_frames(frames: &[FrameData], classes: &[Class]) -> Vec<ClassCurves> {
    let specs: Vec<ClassSpec> = classes.iter().map(|c| c.spec()).collect();
    evaluate_specs(frames, &specs, devkit_computes_aos(frames))
        .into_iter()
        .zip(classes)
        .map(|(curves, &class)| ClassCurves { class, curves })
        .collect()
}

/// Computes the curves of every spec over `frames`, in parallel: `[spec][metric][difficulty]`
/// with the metrics in [`Metric::ALL`]'s order. The overlaps of each frame are computed once
/// for all specs. With `aos`, the bbox curves carry the AOS curve (whatever the alphas: an
/// alpha of -10 is then used as a number, as kitti-object-eval-python does once it has
/// decided to compute AOS).
///
/// [`evaluate_frames`] is this at the official overlaps of [`Class`]es, so the same spec
/// gives the same curves, bit for bit.
pub fn evaluate_specs(
    frames: &[FrameData],
    specs: &[ClassSpec],
    aos: bool,
) -> Vec<[[Curve; 3]; 3]> {
    let overlaps: Vec<FrameOverlaps> = frames.par_iter().map(FrameOverlaps::new).collect();
    let jobs: Vec<(usize, Metric, usize)> = (0..specs.len())
        .flat_map(|s| {
            Metric::ALL
                .into_iter()
                .flat_map(move |m| (0..3).map(move |d| (s, m, d)))
        })
        .collect();
    let curves: Vec<Curve> = jobs
        .par_iter()
        .map(|&(s, m, d)| {
            eval_curve(
                frames,
                &overlaps,
                &specs[s],
                m,
                &DIFFICULTIES[d],
                aos && m == Metric::Bbox,
            )
        })
        .collect();
    let mut it = curves.into_iter();
    specs
        .iter()
        .map(|_| {
            let mut grab = || -> [Curve; 3] {
                [(); 3].map(|_| {
                    it.next().unwrap_or(Curve {
                        precision: vec![0.0; N_SAMPLE_PTS],
                        aos: None,
                        n_gt: 0,
                    })
                })
            };
            [grab(), grab(), grab()]
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn class_lists_parse_and_bad_names_are_named() {
        let v = |x: &[&str]| x.iter().map(|s| (*s).to_string()).collect::<Vec<_>>();
        assert_eq!(
            Class::parse_list(&v(&["car", " Cyclist ", ""])).unwrap(),
            vec![Class::Car, Class::Cyclist]
        );
        let e = Class::parse_list(&v(&["Car", "Truck"]))
            .unwrap_err()
            .to_string();
        assert!(e.contains("\"Truck\""), "{e}");
        assert!(matches!(
            Class::parse_list(&v(&[" "])),
            Err(crate::EvalError::NoClass)
        ));
    }
    use std::path::Path;

    fn obj(line: &str) -> Object {
        Object::parse_line(line, Path::new("t"), 1).unwrap()
    }

    #[test]
    fn thresholds_follow_recall_steps() {
        // 4 GT, all matched: recall 0.25, 0.5, 0.75, 1 -> every score kept.
        assert_eq!(
            thresholds(vec![0.1, 0.9, 0.5, 0.7], 4),
            [0.9, 0.7, 0.5, 0.1]
        );
        // 100 GT, 100 matches: 41 thresholds at most.
        let s: Vec<f64> = (0..100).map(|i| i as f64 / 100.0).collect();
        assert_eq!(thresholds(s, 100).len(), 41);
        assert!(thresholds(Vec::new(), 0).is_empty());
    }

    #[test]
    fn r11_and_r40_of_a_perfect_curve() {
        let c = vec![1.0; 41];
        assert!((ap_r40(&c) - 100.0).abs() < 1e-12 && (ap_r11(&c) - 100.0).abs() < 1e-12);
        let mut half = vec![0.0; 41];
        half[0] = 1.0;
        assert!(ap_r40(&half).abs() < 1e-12);
        assert!((ap_r11(&half) - 100.0 / 11.0).abs() < 1e-12);
    }

    #[test]
    fn perfect_detections_give_100_with_enough_ground_truth() {
        let g =
            "Car 0.00 0 -1.58 587.01 173.33 614.12 200.12 1.65 1.67 3.64 -0.65 1.71 46.70 -1.59";
        let d = format!("{g} 0.9");
        let frame = FrameData {
            gt: vec![obj(g)],
            det: vec![obj(&d)],
        };
        // One GT box: the devkit's curve has a single point (recall 1/1 at threshold 0.9),
        // so R40 (points 1..=40) is 0 and R11 is 100/11: KITTI's known small-sample quirk.
        let r = evaluate_frames(std::slice::from_ref(&frame), &[Class::Car]);
        let p = &r[0].curves[0][1].precision;
        assert_eq!(ap_r40(p), 0.0);
        assert!((ap_r11(p) - 100.0 / 11.0).abs() < 1e-9);
        // 41 frames of it: 41 points, 100 everywhere.
        let frames = vec![frame; 41];
        let r = evaluate_frames(&frames, &[Class::Car]);
        for m in 0..3 {
            // Easy: the box is 26.8 px tall, so it is ignored there; moderate and hard see it.
            assert_eq!(r[0].curves[m][0].n_gt, 0);
            assert_eq!(r[0].curves[m][1].n_gt, 41);
            assert!((ap_r40(&r[0].curves[m][1].precision) - 100.0).abs() < 1e-9);
        }
        let aos = r[0].curves[0][1].aos.as_ref().unwrap();
        assert!((ap_r40(aos) - 100.0).abs() < 1e-9);
    }

    #[test]
    fn van_detection_as_car_is_not_a_false_positive_but_truck_is() {
        let van = "Van 0.00 0 0 100 100 200 200 2.0 1.9 5.0 0 1.7 20 0";
        let truck = "Truck 0.00 0 0 300 100 400 200 3.0 2.5 10.0 10 1.7 30 0";
        let car = "Car 0.00 0 0 500 100 600 200 1.5 1.6 3.9 -10 1.7 25 0";
        let frames = vec![FrameData {
            gt: vec![obj(van), obj(truck), obj(car)],
            det: vec![
                obj(&format!("Car{} 0.9", &van[3..])),
                obj(&format!("Car{} 0.8", &truck[5..])),
                obj(&format!("{car} 0.7")),
            ],
        }];
        let r = evaluate_frames(&frames, &[Class::Car]);
        // One threshold (the car at 0.7): tp 1, fp 1 (the truck) -> precision 0.5.
        let p = &r[0].curves[0][0].precision;
        assert!((p[0] - 0.5).abs() < 1e-12, "{p:?}");
    }

    const CAR_GT: &str =
        "Car 0.00 0 -1.58 587.01 173.33 614.12 200.12 1.65 1.67 3.64 -0.65 1.71 46.70 -1.59";

    /// `n` copies of a frame with `gt` and `det` (so the curve has all 41 points).
    fn frames_of(gt: &[String], det: &[String], n: usize) -> Vec<FrameData> {
        let frame = FrameData {
            gt: gt.iter().map(|l| obj(l)).collect(),
            det: det.iter().map(|l| obj(l)).collect(),
        };
        vec![frame; n]
    }

    #[test]
    fn a_looser_overlap_turns_a_false_positive_into_a_hit() {
        // The detection is the GT moved 0.8 m in z (about along its length, ry -1.59): the
        // same 2D box, 3D IoU 0.63 (2.84 / 4.44 = 0.64 were it exactly along the length),
        // between the looser 0.5 and the official 0.7.
        let det = format!("{} 0.9", CAR_GT.replace("46.70 -1.59", "47.50 -1.59"));
        let (g, d) = (obj(CAR_GT), obj(&det));
        let iou = overlap_3d(&d.box3, &g.box3, Normalise::Union);
        assert!(iou > 0.55 && iou < 0.65, "{iou}");
        let frames = frames_of(&[CAR_GT.to_string()], &[det], 41);
        let strict = Class::Car.spec();
        let loose = ClassSpec {
            min_overlap: [0.7, 0.5, 0.5],
            ..strict.clone()
        };
        let r = evaluate_specs(&frames, &[strict, loose], false);
        let ap = |s: usize, m: Metric| ap_r40(&r[s][m as usize][1].precision);
        // Official: a hit in 2D only; looser: a hit in every metric.
        assert!((ap(0, Metric::Bbox) - 100.0).abs() < 1e-9);
        assert_eq!(ap(0, Metric::Bev), 0.0);
        assert_eq!(ap(0, Metric::ThreeD), 0.0);
        for m in Metric::ALL {
            assert!((ap(1, m) - 100.0).abs() < 1e-9, "{m:?}");
        }
        assert!(r[0][0][1].aos.is_none());
    }

    #[test]
    fn other_classes_follow_the_devkit_neighbour_rule() {
        let van = "Van 0.00 0 0 100 100 200 200 2.0 1.9 5.0 0 1.7 20 0";
        let sit = "Person_sitting 0.00 0 0 300 100 340 200 1.2 0.6 0.8 5 1.7 20 0";
        let ped = "Pedestrian 0.00 0 0 500 100 540 200 1.7 0.6 0.8 10 1.7 20 0";
        let car = "Car 0.00 0 0 700 100 800 200 1.5 1.6 3.9 15 1.7 20 0";
        let gt: Vec<String> = [van, sit, ped, car].map(String::from).to_vec();
        // A Van detection on each GT box; the one on the van is the only hit for Van.
        let det: Vec<String> = [van, sit, ped, car]
            .iter()
            .map(|l| format!("Van{} 0.9", &l[l.find(' ').unwrap_or(0)..]))
            .collect();
        let frames = frames_of(&gt, &det, 41);
        let spec = |k: ObjectType, ov: f64| ClassSpec::devkit(k, [ov; 3]);
        assert_eq!(spec(ObjectType::Van, 0.7).neighbour, None);
        assert_eq!(spec(ObjectType::Truck, 0.7).neighbour, None);
        assert_eq!(
            spec(ObjectType::Car, 0.7),
            Class::Car.spec(),
            "Car's spec is the Class's"
        );
        let r = evaluate_specs(&frames, &[spec(ObjectType::Van, 0.7)], false);
        // Van: one GT per frame (the car, pedestrian and person are not considered), three
        // false positives per frame: precision 1/4 everywhere.
        let c = &r[0][Metric::Bbox as usize][0];
        assert_eq!(c.n_gt, 41);
        assert!(
            c.precision.iter().all(|&p| (p - 0.25).abs() < 1e-12),
            "{c:?}"
        );
        // Person_sitting has no neighbour: the pedestrian GT is not considered either way.
        let sit_det: Vec<String> = [sit, ped]
            .iter()
            .map(|l| format!("Person_sitting{} 0.9", &l[l.find(' ').unwrap_or(0)..]))
            .collect();
        let frames = frames_of(&gt, &sit_det, 41);
        let r = evaluate_specs(&frames, &[spec(ObjectType::PersonSitting, 0.5)], false);
        let c = &r[0][Metric::Bbox as usize][0];
        assert_eq!(c.n_gt, 41);
        assert!(
            c.precision.iter().all(|&p| (p - 0.5).abs() < 1e-12),
            "{c:?}"
        );
        // Pedestrian ignores the Person_sitting GT: its Pedestrian-named detection on it is
        // neither a hit nor a false positive.
        let ped_det: Vec<String> = [sit, ped]
            .iter()
            .map(|l| format!("Pedestrian{} 0.9", &l[l.find(' ').unwrap_or(0)..]))
            .collect();
        let frames = frames_of(&gt, &ped_det, 41);
        let r = evaluate_specs(&frames, &[Class::Pedestrian.spec()], false);
        let c = &r[0][Metric::Bbox as usize][0];
        assert!(
            c.precision.iter().all(|&p| (p - 1.0).abs() < 1e-12),
            "{c:?}"
        );
    }

    #[test]
    fn aos_on_request_uses_an_alpha_of_minus_ten_as_a_number() {
        let g = CAR_GT.to_string();
        let det = format!("{} 0.9", CAR_GT.replacen("-1.58", "-10", 1));
        let frames = frames_of(&[g], &[det], 41);
        assert!(!devkit_computes_aos(&frames));
        assert!(
            evaluate_frames(&frames, &[Class::Car])[0].curves[0][1]
                .aos
                .is_none()
        );
        let r = evaluate_specs(&frames, &[Class::Car.spec()], true);
        let aos = r[0][0][1].aos.as_ref().map(|a| ap_r40(a));
        let want = (1.0 + (-1.58f64 + 10.0).cos()) / 2.0 * 100.0;
        assert!(
            aos.is_some_and(|a| (a - want).abs() < 1e-9),
            "{aos:?} vs {want}"
        );
        assert!(r[0][1][1].aos.is_none(), "AOS comes from the 2D pass only");
    }
}
