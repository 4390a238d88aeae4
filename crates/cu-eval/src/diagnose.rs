//! Diagnosis of a detector on a split, per ground-truth object and per detection: which
//! objects are found (by distance and difficulty), which detections are false positives and
//! what they sit on, and how far the matched boxes are off (size, height, yaw, centre),
//! including the spread of the predicted sizes against the ground truth's.
//!
//! Definitions (one class at a time, e.g. Car):
//! - **Best IoU** of a GT object: the largest BEV / 3D IoU with any detection of the class,
//!   whatever its score. Recall at IoU `t` is the share of GT objects whose best IoU is at
//!   least `t`.
//! - **Matching** (for errors and false positives): detections of the class in descending
//!   score order each take the unmatched GT object of the class with the largest BEV IoU,
//!   if that is at least [`MATCH_BEV_IOU`].
//! - **False positive**: an unmatched detection. Its cause: `neighbour` (BEV IoU >=
//!   [`MATCH_BEV_IOU`] with the neighbour class, Van for Car, which the devkit ignores),
//!   `duplicate` (BEV IoU >= [`MATCH_BEV_IOU`] with an already matched object of the
//!   class), `mislocated` (BEV IoU in (0, [`MATCH_BEV_IOU`]) with an object of the class),
//!   `other-object` (BEV IoU > 0 with a GT object of another class: Truck, Tram,
//!   Pedestrian, ...), `dont-care` (its 2D box lies for at least half in a DontCare
//!   region), else `background`, in this order.
//! - **Difficulty** of a GT object: the easiest of the devkit's levels (easy, moderate,
//!   hard) whose limits it meets; `none` if it meets none (the devkit ignores it). The
//!   recall table by difficulty is cumulative as the devkit's: moderate counts the easy
//!   objects too.

use crate::kitti_ap::{Class, DIFFICULTIES, FrameData};
use cu_core::box3::{Box3, wrap_angle};
use cu_core::iou::{Normalise, iou_3d, iou_bev, overlap_2d};
use cu_core::kitti::{Object, ObjectType};
use serde::Serialize;
use std::fmt;

/// BEV IoU at or above which a detection matches a GT object.
pub const MATCH_BEV_IOU: f64 = 0.5;

/// Upper edges of the distance bins (ground range from the camera, metres); the last bin is
/// open.
pub const DISTANCE_BINS: [f64; 6] = [10.0, 20.0, 30.0, 40.0, 50.0, 70.0];

/// Lower edges of the score bins of [`Diagnosis::fp_per_frame_by_score`].
pub const SCORE_BINS: [f64; 5] = [0.0, 0.3, 0.5, 0.7, 0.9];

/// The names of the difficulty levels, easiest first.
pub const DIFFICULTY_NAMES: [&str; 3] = ["easy", "moderate", "hard"];

/// One ground-truth object of the class.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GtRow {
    /// Frame id.
    pub frame: String,
    /// Index of the object's line in the label file (0-based, DontCare lines counted).
    pub index: usize,
    /// Ground range from the camera, metres.
    pub distance: f64,
    /// `easy`, `moderate`, `hard` or `none` (see the module docs).
    pub difficulty: String,
    /// Occlusion level as labelled.
    pub occluded: i32,
    /// Truncation as labelled.
    pub truncated: f64,
    /// Height of the 2D box, px.
    pub height_px: f64,
    /// Largest BEV IoU with a detection of the class (0 if none overlaps).
    pub best_bev_iou: f64,
    /// Largest 3D IoU with a detection of the class.
    pub best_3d_iou: f64,
    /// Matched one-to-one (see the module docs).
    pub matched: bool,
    /// Score of the matched detection.
    pub score: Option<f64>,
    /// Errors of the matched detection.
    pub error: Option<BoxError>,
}

/// How a matched detection differs from its GT box (prediction minus ground truth).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct BoxError {
    /// Height difference, metres.
    pub dh: f64,
    /// Width difference, metres.
    pub dw: f64,
    /// Length difference, metres.
    pub dl: f64,
    /// Difference of the vertical centres (up positive), metres.
    pub dz: f64,
    /// Distance of the BEV centres, metres.
    pub center: f64,
    /// Centre difference along the line of sight (farther positive), metres.
    pub radial: f64,
    /// Heading difference wrapped into (-pi, pi], radians.
    pub yaw: f64,
    /// Heading difference ignoring the direction (mod pi, in [0, pi/2]), radians.
    pub yaw_axis: f64,
    /// BEV IoU.
    pub bev_iou: f64,
    /// 3D IoU.
    pub iou_3d: f64,
}

/// One false positive.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FpRow {
    /// Frame id.
    pub frame: String,
    /// Index of the detection's line in the result file (0-based).
    pub index: usize,
    /// Score.
    pub score: f64,
    /// Ground range from the camera, metres.
    pub distance: f64,
    /// `neighbour`, `duplicate`, `mislocated`, `other-object`, `dont-care` or `background`.
    pub cause: String,
    /// With `other-object` or `neighbour`: the class of the object it sits on.
    pub on: Option<String>,
}

/// Recall of a group of GT objects.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RecallRow {
    /// The group: a distance bin (`20-30 m`), a difficulty, or `all`.
    pub group: String,
    /// GT objects in the group.
    pub gt: usize,
    /// Share with best BEV IoU >= 0.5.
    pub bev_05: f64,
    /// Share with best BEV IoU >= 0.7.
    pub bev_07: f64,
    /// Share with best 3D IoU >= 0.5.
    pub iou3d_05: f64,
    /// Share with best 3D IoU >= 0.7.
    pub iou3d_07: f64,
    /// Share matched one-to-one.
    pub matched: f64,
}

/// False positives per frame with scores in `[from, to)`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ScoreBin {
    /// Lower score edge.
    pub from: f64,
    /// Upper score edge (infinite for the last bin).
    pub to: f64,
    /// False positives per frame, every cause.
    pub all: f64,
    /// False positives per frame that the devkit counts (causes other than `neighbour` and
    /// `dont-care`).
    pub counted: f64,
}

/// Mean, standard deviation and median absolute value of an error.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ErrorStat {
    /// Mean.
    pub mean: f64,
    /// Standard deviation (population).
    pub std: f64,
    /// Median of the absolute values.
    pub median_abs: f64,
}

/// Error statistics over the matched detections.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ErrorSummary {
    /// Matched pairs.
    pub matched: usize,
    /// Height difference.
    pub dh: ErrorStat,
    /// Width difference.
    pub dw: ErrorStat,
    /// Length difference.
    pub dl: ErrorStat,
    /// Vertical centre difference.
    pub dz: ErrorStat,
    /// BEV centre distance.
    pub center: ErrorStat,
    /// Radial centre difference.
    pub radial: ErrorStat,
    /// Heading difference mod pi.
    pub yaw_axis: ErrorStat,
    /// Share of matched pairs whose heading is off by more than pi/2 (flipped).
    pub flipped: f64,
}

/// Spread of box sizes: standard deviation of h, w, l (metres).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SizeSpread {
    /// Boxes.
    pub n: usize,
    /// Mean of h, w, l.
    pub mean: [f64; 3],
    /// Standard deviation of h, w, l.
    pub std: [f64; 3],
    /// Smallest h, w, l.
    pub min: [f64; 3],
    /// Largest h, w, l.
    pub max: [f64; 3],
}

/// Predicted against GT sizes.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SizeComparison {
    /// The matched detections' sizes.
    pub predicted: SizeSpread,
    /// The matched GT objects' sizes.
    pub ground_truth: SizeSpread,
    /// Every GT object of the class (matched or not).
    pub all_ground_truth: SizeSpread,
    /// Pearson correlation of predicted and GT h, w, l over the matched pairs (0 when a
    /// side does not vary).
    pub correlation: [f64; 3],
}

/// The diagnosis of one class on a split.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Diagnosis {
    /// The class.
    pub class: String,
    /// Frames.
    pub frames: usize,
    /// Detections of the class.
    pub detections: usize,
    /// Every GT object of the class, frame by frame.
    pub gt: Vec<GtRow>,
    /// Every false positive.
    pub false_positives: Vec<FpRow>,
    /// Recall over all GT objects of the class.
    pub recall: RecallRow,
    /// Recall by distance ([`DISTANCE_BINS`]).
    pub recall_by_distance: Vec<RecallRow>,
    /// Recall by difficulty (cumulative: easy, moderate, hard), then `none`.
    pub recall_by_difficulty: Vec<RecallRow>,
    /// False positives per frame by score ([`SCORE_BINS`]).
    pub fp_per_frame_by_score: Vec<ScoreBin>,
    /// False positives by cause.
    pub fp_by_cause: Vec<(String, usize)>,
    /// Errors of the matched detections.
    pub errors: ErrorSummary,
    /// Size spread of predictions against the ground truth.
    pub sizes: SizeComparison,
}

/// The short text form that `cu eval --diagnose` prints (the JSON has every row): a blank
/// line, then the totals, recall by group (groups without GT left out), false positives per
/// frame by score and by cause, the matched boxes' errors and the size spread.
impl fmt::Display for Diagnosis {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let pct = |v: f64| format!("{:5.1}", 100.0 * v);
        writeln!(
            f,
            "\n{} diagnosis: {} frames, {} GT, {} detections, {} false positives",
            self.class,
            self.frames,
            self.recall.gt,
            self.detections,
            self.false_positives.len()
        )?;
        writeln!(
            f,
            "{:<12} {:>4}  {:>7} {:>7} {:>7} {:>7} {:>7}",
            "recall (%)", "GT", "BEV.5", "BEV.7", "3D.5", "3D.7", "matched"
        )?;
        for r in std::iter::once(&self.recall)
            .chain(&self.recall_by_difficulty)
            .chain(&self.recall_by_distance)
            .filter(|r| r.gt > 0)
        {
            writeln!(
                f,
                "{:<12} {:>4}  {:>7} {:>7} {:>7} {:>7} {:>7}",
                r.group,
                r.gt,
                pct(r.bev_05),
                pct(r.bev_07),
                pct(r.iou3d_05),
                pct(r.iou3d_07),
                pct(r.matched)
            )?;
        }
        write!(f, "false positives per frame by score:")?;
        for b in &self.fp_per_frame_by_score {
            let to = if b.to.is_finite() {
                format!("{:.1}", b.to)
            } else {
                "1".into()
            };
            write!(f, "  [{:.1},{to}) {:.2}", b.from, b.all)?;
        }
        let causes: Vec<String> = self
            .fp_by_cause
            .iter()
            .map(|(c, n)| format!("{c} {n}"))
            .collect();
        writeln!(f, "\nfalse positives by cause: {}", causes.join(", "))?;
        let e = &self.errors;
        let st = |s: &ErrorStat, sign: bool, p: usize| {
            if sign {
                format!("{:+.p$}/{:.p$}/{:.p$}", s.mean, s.std, s.median_abs)
            } else {
                format!("{:.p$}/{:.p$}/{:.p$}", s.mean, s.std, s.median_abs)
            }
        };
        writeln!(
            f,
            "matched boxes ({}), mean / std / median |err|: dh {}  dw {}  dl {} m",
            e.matched,
            st(&e.dh, true, 2),
            st(&e.dw, true, 2),
            st(&e.dl, true, 2)
        )?;
        writeln!(
            f,
            "  height (centre z) {} m  centre {} m  radial {} m  yaw mod pi {} rad  flipped {:.0} %",
            st(&e.dz, true, 2),
            st(&e.center, false, 2),
            st(&e.radial, true, 2),
            st(&e.yaw_axis, false, 3),
            100.0 * e.flipped
        )?;
        let z = &self.sizes;
        let hwl = |v: [f64; 3]| format!("{:.2} / {:.2} / {:.2}", v[0], v[1], v[2]);
        writeln!(
            f,
            "size h / w / l, std: predicted {}  GT (matched) {}  GT (all) {}  corr {}",
            hwl(z.predicted.std),
            hwl(z.ground_truth.std),
            hwl(z.all_ground_truth.std),
            hwl(z.correlation)
        )
    }
}

fn difficulty_of(o: &Object) -> usize {
    let h = o.bbox.height();
    DIFFICULTIES
        .iter()
        .position(|d| {
            h > d.min_height && o.occluded <= d.max_occlusion && o.truncated <= d.max_truncation
        })
        .unwrap_or(DIFFICULTIES.len())
}

fn class_type(class: Class) -> ObjectType {
    ObjectType::parse(class.name())
}

fn neighbour_type(class: Class) -> Option<ObjectType> {
    match class {
        Class::Car => Some(ObjectType::Van),
        Class::Pedestrian => Some(ObjectType::PersonSitting),
        Class::Cyclist => None,
    }
}

fn box_error(d: &Box3, g: &Box3) -> BoxError {
    let yaw = wrap_angle(d.ry - g.ry);
    let axis = yaw.abs().min(std::f64::consts::PI - yaw.abs());
    let (dx, dz) = (d.x - g.x, d.z - g.z);
    let r = g.x.hypot(g.z).max(1e-9);
    BoxError {
        dh: d.h - g.h,
        dw: d.w - g.w,
        dl: d.l - g.l,
        // Rect y points down: the centre is at y - h/2.
        dz: -((d.y - d.h / 2.0) - (g.y - g.h / 2.0)),
        center: dx.hypot(dz),
        radial: (dx * g.x + dz * g.z) / r,
        yaw,
        yaw_axis: axis,
        bev_iou: iou_bev(d, g),
        iou_3d: iou_3d(d, g),
    }
}

fn stat(v: &[f64]) -> ErrorStat {
    if v.is_empty() {
        return ErrorStat {
            mean: 0.0,
            std: 0.0,
            median_abs: 0.0,
        };
    }
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / n;
    let mut a: Vec<f64> = v.iter().map(|x| x.abs()).collect();
    a.sort_by(f64::total_cmp);
    let m = a.len();
    let median_abs = if m % 2 == 1 {
        a[m / 2]
    } else {
        (a[m / 2 - 1] + a[m / 2]) / 2.0
    };
    ErrorStat {
        mean,
        std: var.sqrt(),
        median_abs,
    }
}

fn spread(boxes: &[[f64; 3]]) -> SizeSpread {
    let mut out = SizeSpread {
        n: boxes.len(),
        mean: [0.0; 3],
        std: [0.0; 3],
        min: [0.0; 3],
        max: [0.0; 3],
    };
    for k in 0..3 {
        let v: Vec<f64> = boxes.iter().map(|b| b[k]).collect();
        let s = stat(&v);
        out.mean[k] = s.mean;
        out.std[k] = s.std;
        out.min[k] = v.iter().copied().fold(f64::INFINITY, f64::min);
        out.max[k] = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        if v.is_empty() {
            out.min[k] = 0.0;
            out.max[k] = 0.0;
        }
    }
    out
}

fn correlation(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    if n < 2 {
        return 0.0;
    }
    let (ma, mb) = (
        a.iter().sum::<f64>() / n as f64,
        b.iter().sum::<f64>() / n as f64,
    );
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (x, y) in a.iter().zip(b) {
        sab += (x - ma) * (y - mb);
        saa += (x - ma) * (x - ma);
        sbb += (y - mb) * (y - mb);
    }
    if saa > 0.0 && sbb > 0.0 {
        sab / (saa * sbb).sqrt()
    } else {
        0.0
    }
}

fn recall_row(group: String, rows: &[&GtRow]) -> RecallRow {
    let n = rows.len();
    let share = |f: &dyn Fn(&GtRow) -> bool| {
        if n == 0 {
            0.0
        } else {
            rows.iter().filter(|r| f(r)).count() as f64 / n as f64
        }
    };
    RecallRow {
        group,
        gt: n,
        bev_05: share(&|r| r.best_bev_iou >= 0.5),
        bev_07: share(&|r| r.best_bev_iou >= 0.7),
        iou3d_05: share(&|r| r.best_3d_iou >= 0.5),
        iou3d_07: share(&|r| r.best_3d_iou >= 0.7),
        matched: share(&|r| r.matched),
    }
}

fn bin_name(from: f64, to: f64) -> String {
    if to.is_finite() {
        format!("{from:.0}-{to:.0} m")
    } else {
        format!(">= {from:.0} m")
    }
}

/// Diagnoses `class` over the frames of a split (`ids[i]` names `frames[i]`).
pub fn diagnose(ids: &[String], frames: &[FrameData], class: Class) -> Diagnosis {
    let kind = class_type(class);
    let neighbour = neighbour_type(class);
    let mut gt_rows = Vec::new();
    let mut fps = Vec::new();
    let mut detections = 0;
    let mut pairs: Vec<(Box3, Box3)> = Vec::new();
    for (fi, f) in frames.iter().enumerate() {
        let frame = ids.get(fi).cloned().unwrap_or_else(|| fi.to_string());
        let gts: Vec<usize> = (0..f.gt.len()).filter(|&i| f.gt[i].kind == kind).collect();
        let mut dets: Vec<usize> = (0..f.det.len())
            .filter(|&j| f.det[j].kind == kind)
            .collect();
        detections += dets.len();
        dets.sort_by(|&a, &b| {
            let (sa, sb) = (f.det[a].score.unwrap_or(0.0), f.det[b].score.unwrap_or(0.0));
            sb.total_cmp(&sa).then(a.cmp(&b))
        });
        // BEV IoU of every (detection, GT) pair of the class.
        let bev: Vec<Vec<f64>> = dets
            .iter()
            .map(|&j| {
                gts.iter()
                    .map(|&i| iou_bev(&f.det[j].box3, &f.gt[i].box3))
                    .collect()
            })
            .collect();
        let mut matched: Vec<Option<usize>> = vec![None; gts.len()];
        for (dj, &j) in dets.iter().enumerate() {
            let best = (0..gts.len())
                .filter(|&gi| matched[gi].is_none())
                .max_by(|&a, &b| bev[dj][a].total_cmp(&bev[dj][b]).then(b.cmp(&a)));
            if let Some(gi) = best.filter(|&gi| bev[dj][gi] >= MATCH_BEV_IOU) {
                matched[gi] = Some(j);
                continue;
            }
            let d = &f.det[j];
            let dup =
                (0..gts.len()).any(|gi| matched[gi].is_some() && bev[dj][gi] >= MATCH_BEV_IOU);
            let near = bev[dj].iter().any(|&v| v > 0.0);
            let other =
                f.gt.iter()
                    .filter(|g| g.kind != kind && g.kind != ObjectType::DontCare)
                    .map(|g| (g, iou_bev(&d.box3, &g.box3)))
                    .max_by(|a, b| a.1.total_cmp(&b.1));
            let in_dc = f.gt.iter().any(|g| {
                g.kind == ObjectType::DontCare
                    && overlap_2d(&d.bbox, &g.bbox, Normalise::First) >= 0.5
            });
            let (cause, on) = match other {
                Some((g, v)) if Some(&g.kind) == neighbour.as_ref() && v >= MATCH_BEV_IOU => {
                    ("neighbour", Some(g.kind.as_str().to_string()))
                }
                _ if dup => ("duplicate", None),
                _ if near => ("mislocated", None),
                Some((g, v)) if v > 0.0 => ("other-object", Some(g.kind.as_str().to_string())),
                _ if in_dc => ("dont-care", None),
                _ => ("background", None),
            };
            fps.push(FpRow {
                frame: frame.clone(),
                index: j,
                score: d.score.unwrap_or(0.0),
                distance: d.box3.ground_range(),
                cause: cause.to_string(),
                on,
            });
        }
        for (gi, &i) in gts.iter().enumerate() {
            let g = &f.gt[i];
            let best_bev = bev.iter().map(|r| r[gi]).fold(0.0, f64::max);
            let best_3d = dets
                .iter()
                .map(|&j| iou_3d(&f.det[j].box3, &g.box3))
                .fold(0.0, f64::max);
            let m = matched[gi].map(|j| &f.det[j]);
            if let Some(d) = m {
                pairs.push((d.box3, g.box3));
            }
            gt_rows.push(GtRow {
                frame: frame.clone(),
                index: i,
                distance: g.box3.ground_range(),
                difficulty: DIFFICULTY_NAMES
                    .get(difficulty_of(g))
                    .map_or("none", |s| s)
                    .to_string(),
                occluded: g.occluded,
                truncated: g.truncated,
                height_px: g.bbox.height(),
                best_bev_iou: best_bev,
                best_3d_iou: best_3d,
                matched: m.is_some(),
                score: m.and_then(|d| d.score),
                error: m.map(|d| box_error(&d.box3, &g.box3)),
            });
        }
    }
    let all: Vec<&GtRow> = gt_rows.iter().collect();
    let mut by_distance = Vec::new();
    let mut lo = 0.0;
    for hi in DISTANCE_BINS.iter().copied().chain([f64::INFINITY]) {
        let rows: Vec<&GtRow> = all
            .iter()
            .copied()
            .filter(|r| r.distance >= lo && r.distance < hi)
            .collect();
        by_distance.push(recall_row(bin_name(lo, hi), &rows));
        lo = hi;
    }
    let level = |r: &GtRow| {
        DIFFICULTY_NAMES
            .iter()
            .position(|n| *n == r.difficulty)
            .unwrap_or(DIFFICULTY_NAMES.len())
    };
    let mut by_difficulty = Vec::new();
    for (k, name) in DIFFICULTY_NAMES.iter().enumerate() {
        let rows: Vec<&GtRow> = all.iter().copied().filter(|r| level(r) <= k).collect();
        by_difficulty.push(recall_row((*name).to_string(), &rows));
    }
    let none: Vec<&GtRow> = all.iter().copied().filter(|r| level(r) == 3).collect();
    by_difficulty.push(recall_row("none".into(), &none));
    let n_frames = frames.len().max(1) as f64;
    let fp_bins = SCORE_BINS
        .iter()
        .enumerate()
        .map(|(k, &from)| {
            let to = SCORE_BINS.get(k + 1).copied().unwrap_or(f64::INFINITY);
            let inside: Vec<&FpRow> = fps
                .iter()
                .filter(|f| f.score >= from && f.score < to)
                .collect();
            ScoreBin {
                from,
                to,
                all: inside.len() as f64 / n_frames,
                counted: inside
                    .iter()
                    .filter(|f| f.cause != "neighbour" && f.cause != "dont-care")
                    .count() as f64
                    / n_frames,
            }
        })
        .collect();
    let mut causes = std::collections::BTreeMap::new();
    for f in &fps {
        *causes.entry(f.cause.clone()).or_insert(0usize) += 1;
    }
    let errs: Vec<BoxError> = gt_rows.iter().filter_map(|r| r.error).collect();
    let col = |f: &dyn Fn(&BoxError) -> f64| errs.iter().map(f).collect::<Vec<f64>>();
    let errors = ErrorSummary {
        matched: errs.len(),
        dh: stat(&col(&|e| e.dh)),
        dw: stat(&col(&|e| e.dw)),
        dl: stat(&col(&|e| e.dl)),
        dz: stat(&col(&|e| e.dz)),
        center: stat(&col(&|e| e.center)),
        radial: stat(&col(&|e| e.radial)),
        yaw_axis: stat(&col(&|e| e.yaw_axis)),
        flipped: if errs.is_empty() {
            0.0
        } else {
            errs.iter()
                .filter(|e| e.yaw.abs() > std::f64::consts::FRAC_PI_2)
                .count() as f64
                / errs.len() as f64
        },
    };
    let hwl = |b: &Box3| [b.h, b.w, b.l];
    let pred: Vec<[f64; 3]> = pairs.iter().map(|(d, _)| hwl(d)).collect();
    let truth: Vec<[f64; 3]> = pairs.iter().map(|(_, g)| hwl(g)).collect();
    let all_truth: Vec<[f64; 3]> = frames
        .iter()
        .flat_map(|f| f.gt.iter().filter(|g| g.kind == kind).map(|g| hwl(&g.box3)))
        .collect();
    let mut corr = [0.0; 3];
    for (k, c) in corr.iter_mut().enumerate() {
        let a: Vec<f64> = pred.iter().map(|v| v[k]).collect();
        let b: Vec<f64> = truth.iter().map(|v| v[k]).collect();
        *c = correlation(&a, &b);
    }
    Diagnosis {
        class: class.name().to_string(),
        frames: frames.len(),
        detections,
        recall: recall_row("all".into(), &all),
        recall_by_distance: by_distance,
        recall_by_difficulty: by_difficulty,
        fp_per_frame_by_score: fp_bins,
        fp_by_cause: causes.into_iter().collect(),
        errors,
        sizes: SizeComparison {
            predicted: spread(&pred),
            ground_truth: spread(&truth),
            all_ground_truth: spread(&all_truth),
            correlation: corr,
        },
        gt: gt_rows,
        false_positives: fps,
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use std::path::Path;

    fn obj(line: &str) -> Object {
        Object::parse_line(line, Path::new("t"), 1).unwrap()
    }

    const CAR_NEAR: &str = "Car 0.00 0 0.0 100 150 300 250 1.50 1.60 3.90 2.00 1.70 15.00 0.00";
    const CAR_FAR: &str = "Car 0.00 1 0.0 600 170 630 190 1.50 1.60 3.90 -3.00 1.70 45.00 0.00";
    const VAN: &str = "Van 0.00 0 0.0 700 150 800 250 2.20 1.90 5.00 8.00 1.70 20.00 0.00";
    const TRUCK: &str = "Truck 0.00 0 0.0 900 150 1000 250 3.20 2.60 9.00 -8.00 1.70 25.00 1.57";

    #[test]
    fn recall_matching_false_positives_and_errors() {
        let frame = FrameData {
            gt: vec![obj(CAR_NEAR), obj(CAR_FAR), obj(VAN), obj(TRUCK)],
            det: vec![
                // The near car, 0.3 m too far and 0.2 m too short: matched.
                obj("Car 0.00 0 0.0 100 150 300 250 1.50 1.60 3.70 2.00 1.70 15.30 0.00 0.95"),
                // The same car again: a duplicate.
                obj("Car 0.00 0 0.0 100 150 300 250 1.50 1.60 3.90 2.00 1.70 15.10 0.00 0.40"),
                // On the van: neighbour; on the truck: other object.
                obj("Car 0.00 0 0.0 700 150 800 250 1.50 1.70 4.50 8.00 1.70 20.00 0.00 0.80"),
                obj("Car 0.00 0 0.0 900 150 1000 250 1.50 1.70 4.00 -8.00 1.70 25.00 1.57 0.75"),
                // Nothing there.
                obj("Car 0.00 0 0.0 10 150 50 250 1.50 1.70 4.00 -20.00 1.70 30.00 0.00 0.10"),
                // 1 m short of the far car: overlaps it, too little.
                obj("Car 0.00 0 0.0 600 170 630 190 1.50 1.60 3.90 -3.00 1.70 44.00 0.00 0.20"),
            ],
        };
        let d = diagnose(&["000001".into()], &[frame], Class::Car);
        assert_eq!(d.detections, 6);
        assert_eq!(d.gt.len(), 2);
        let near = &d.gt[0];
        assert!(near.matched && near.score == Some(0.95));
        assert_eq!(near.difficulty, "easy");
        let e = near.error.unwrap();
        assert!((e.dl + 0.2).abs() < 1e-9 && (e.center - 0.3).abs() < 1e-9);
        assert!((e.radial - 0.3 * 15.0 / 2.0f64.hypot(15.0)).abs() < 1e-9);
        assert!(e.dz.abs() < 1e-12 && e.yaw_axis.abs() < 1e-12);
        let far = &d.gt[1];
        assert!(!far.matched && far.best_bev_iou > 0.0 && far.best_bev_iou < 0.5);
        assert_eq!(far.difficulty, "none", "20 px high: below every level");
        let causes: Vec<&str> = d.false_positives.iter().map(|f| f.cause.as_str()).collect();
        assert_eq!(
            causes,
            [
                "neighbour",
                "other-object",
                "duplicate",
                "mislocated",
                "background"
            ]
        );
        assert_eq!(d.false_positives[1].on.as_deref(), Some("Truck"));
        assert_eq!(d.recall.gt, 2);
        assert!((d.recall.bev_07 - 0.5).abs() < 1e-12);
        assert_eq!(d.recall_by_distance[1].gt, 1);
        assert_eq!(d.recall_by_distance[4].gt, 1);
        assert_eq!(d.recall_by_difficulty[0].gt, 1);
        assert_eq!(d.recall_by_difficulty[3].gt, 1);
        // Score bins: 0.10 background, 0.20 mislocated, 0.40 duplicate, 0.75 other, 0.80
        // neighbour.
        let all: Vec<f64> = d.fp_per_frame_by_score.iter().map(|b| b.all).collect();
        assert_eq!(all, [2.0, 1.0, 0.0, 2.0, 0.0]);
        let counted: Vec<f64> = d.fp_per_frame_by_score.iter().map(|b| b.counted).collect();
        assert_eq!(counted, [2.0, 1.0, 0.0, 1.0, 0.0]);
        assert_eq!(d.errors.matched, 1);
        assert_eq!(d.sizes.predicted.n, 1);
        assert!((d.sizes.predicted.mean[2] - 3.7).abs() < 1e-12);
        assert_eq!(d.sizes.all_ground_truth.n, 2);
        // The printed table: groups without GT are left out.
        let table = d.to_string();
        let lines: Vec<&str> = table.lines().collect();
        assert_eq!(
            lines[..3],
            [
                "",
                "Car diagnosis: 1 frames, 2 GT, 6 detections, 5 false positives",
                "recall (%)     GT    BEV.5   BEV.7    3D.5    3D.7 matched"
            ]
        );
        assert_eq!(
            lines[3].split_whitespace().take(3).collect::<Vec<_>>(),
            ["all", "2", "50.0"]
        );
        let groups: Vec<&str> = lines[4..]
            .iter()
            .take_while(|l| !l.starts_with("false positives"))
            .map(|l| l.split_whitespace().next().unwrap_or(""))
            .collect();
        assert_eq!(
            groups,
            ["easy", "moderate", "hard", "none", "10-20", "40-50"]
        );
        assert_eq!(
            lines[11],
            "false positives by cause: background 1, duplicate 1, mislocated 1, neighbour 1, \
             other-object 1"
        );
        assert!(lines[12].starts_with("matched boxes (1), "), "{table}");
        assert!(table.ends_with('\n') && lines.len() == 15, "{table}");
    }

    #[test]
    fn size_spread_and_correlation() {
        let s = spread(&[[1.0, 2.0, 3.0], [3.0, 2.0, 5.0]]);
        assert_eq!(s.mean, [2.0, 2.0, 4.0]);
        assert_eq!(s.std, [1.0, 0.0, 1.0]);
        assert_eq!(s.min, [1.0, 2.0, 3.0]);
        assert!((correlation(&[1.0, 2.0, 3.0], &[2.0, 4.0, 6.0]) - 1.0).abs() < 1e-12);
        assert_eq!(correlation(&[1.0, 1.0], &[2.0, 3.0]), 0.0);
    }
}
