//! Matching detections to ground truth by 3D IoU.
//!
//! Per class (a detection only ever overlaps GT boxes of its own class; `DontCare` and other
//! classes are never matched), detections are visited by decreasing score (ties by index,
//! `total_cmp`), and each takes the still-unmatched GT box of its class with the highest 3D
//! IoU ([`cu_core::iou::iou_3d`]) if that IoU is at least [`MatchConfig::min_iou`]. This is
//! the usual greedy assignment of detection benchmarks (KITTI's devkit assigns the same way
//! at its fixed thresholds).
//!
//! Whatever the assignment, every detection keeps its *best* IoU with any GT box of its
//! class ([`Match::best_iou`], 0 with none): Fig. 2b and the IoU colours use it, so false
//! positives appear at IoU 0 instead of vanishing.

use cu_core::Box3;
use cu_core::iou::iou_3d;
use cu_core::kitti::{Object, ObjectType};
use serde::{Deserialize, Serialize};

/// Default [`MatchConfig::min_iou`]: 0.5, the loosest of KITTI's official 3D thresholds
/// (Pedestrian/Cyclist; Car uses 0.7 for AP). The analysis wants every box that clearly
/// is the GT object, including the less accurate ones the paper discusses.
pub const DEFAULT_MIN_IOU: f64 = 0.5;

/// How detections are matched.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MatchConfig {
    /// A detection is *matched* to a GT box when their 3D IoU is `>=` this, in (0, 1].
    pub min_iou: f64,
}

impl Default for MatchConfig {
    fn default() -> Self {
        Self {
            min_iou: DEFAULT_MIN_IOU,
        }
    }
}

/// What one detection was matched to.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Match {
    /// The GT box (index into the frame's GT list) of the class with the highest IoU, matched
    /// or not; `None` if no GT box of the class overlaps.
    pub best_gt: Option<usize>,
    /// Its 3D IoU (0 when `best_gt` is `None`).
    pub best_iou: f64,
    /// The GT box assigned by the greedy matching, if any.
    pub matched_gt: Option<usize>,
    /// IoU with the matched GT box (0 when unmatched).
    pub matched_iou: f64,
}

/// A detection as the matcher sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DetBox<'a> {
    /// Class.
    pub kind: &'a ObjectType,
    /// Score (higher first).
    pub score: f64,
    /// Box.
    pub box3: &'a Box3,
}

/// Matches the detections of one frame to its GT boxes (see the [module docs](self)); one
/// [`Match`] per detection, in input order.
pub fn match_frame(dets: &[DetBox<'_>], gt: &[Object], cfg: &MatchConfig) -> Vec<Match> {
    let ng = gt.len();
    let iou: Vec<f64> = dets
        .iter()
        .flat_map(|d| {
            gt.iter().map(move |g| {
                if g.kind == *d.kind && g.kind != ObjectType::DontCare {
                    iou_3d(d.box3, &g.box3)
                } else {
                    -1.0
                }
            })
        })
        .collect();
    let mut out: Vec<Match> = (0..dets.len())
        .map(|j| {
            let row = &iou[j * ng..(j + 1) * ng];
            let best = (0..ng)
                .filter(|&i| row[i] > 0.0)
                .max_by(|&a, &b| row[a].total_cmp(&row[b]).then(b.cmp(&a)));
            Match {
                best_gt: best,
                best_iou: best.map_or(0.0, |i| row[i]),
                matched_gt: None,
                matched_iou: 0.0,
            }
        })
        .collect();
    let mut order: Vec<usize> = (0..dets.len()).collect();
    order.sort_by(|&a, &b| dets[b].score.total_cmp(&dets[a].score).then(a.cmp(&b)));
    let mut taken = vec![false; ng];
    for j in order {
        let row = &iou[j * ng..(j + 1) * ng];
        let cand = (0..ng)
            .filter(|&i| !taken[i] && row[i] >= cfg.min_iou)
            .max_by(|&a, &b| row[a].total_cmp(&row[b]).then(b.cmp(&a)));
        if let Some(i) = cand {
            taken[i] = true;
            out[j].matched_gt = Some(i);
            out[j].matched_iou = row[i];
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use cu_core::calib::Rect;

    fn obj(kind: ObjectType, b: Box3) -> Object {
        Object {
            kind,
            truncated: 0.0,
            occluded: 0,
            alpha: 0.0,
            bbox: Rect {
                x1: 0.0,
                y1: 0.0,
                x2: 100.0,
                y2: 100.0,
            },
            box3: b,
            score: None,
        }
    }

    fn car(x: f64, z: f64) -> Box3 {
        Box3::from_kitti(1.5, 1.6, 4.0, x, 1.7, z, 0.0)
    }

    #[test]
    fn greedy_by_score_and_best_iou_kept() {
        let gt = vec![
            obj(ObjectType::Car, car(0.0, 20.0)),
            obj(ObjectType::DontCare, car(0.0, 20.0)),
            obj(ObjectType::Pedestrian, car(0.0, 20.0)),
        ];
        let (a, b, c) = (car(0.1, 20.0), car(0.3, 20.0), car(10.0, 20.0));
        let dets = [
            DetBox {
                kind: &ObjectType::Car,
                score: 0.5,
                box3: &a,
            },
            DetBox {
                kind: &ObjectType::Car,
                score: 0.9,
                box3: &b,
            },
            DetBox {
                kind: &ObjectType::Car,
                score: 0.1,
                box3: &c,
            },
        ];
        let m = match_frame(&dets, &gt, &MatchConfig::default());
        // The higher score takes the GT box although the other overlaps more.
        assert_eq!(m[1].matched_gt, Some(0));
        assert_eq!(m[0].matched_gt, None);
        assert_eq!(m[0].best_gt, Some(0));
        assert!(m[0].best_iou > m[1].best_iou && m[0].best_iou > 0.9);
        assert_eq!(m[1].matched_iou, m[1].best_iou);
        // A far detection overlaps nothing.
        assert_eq!(m[2].best_gt, None);
        assert_eq!(m[2].best_iou, 0.0);
    }

    #[test]
    fn threshold_and_class() {
        let gt = vec![obj(ObjectType::Car, car(0.0, 20.0))];
        let shifted = car(1.5, 20.0);
        let d = [DetBox {
            kind: &ObjectType::Car,
            score: 1.0,
            box3: &shifted,
        }];
        let m = match_frame(&d, &gt, &MatchConfig { min_iou: 0.5 });
        assert!(m[0].best_iou > 0.0 && m[0].best_iou < 0.5);
        assert_eq!(m[0].matched_gt, None);
        let m = match_frame(&d, &gt, &MatchConfig { min_iou: 0.1 });
        assert_eq!(m[0].matched_gt, Some(0));
        let same = car(0.0, 20.0);
        let ped = [DetBox {
            kind: &ObjectType::Pedestrian,
            score: 1.0,
            box3: &same,
        }];
        assert_eq!(
            match_frame(&ped, &gt, &MatchConfig::default())[0].best_gt,
            None
        );
    }
}
