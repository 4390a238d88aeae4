//! Post-processing, as `cumodels.train` does it at inference (pure functions, no ONNX
//! Runtime): RPN bin decoding, rotated-BEV NMS (cu-core's IoU), ROI pooling and the RCNN's
//! index inputs, the score threshold and final NMS, and per box the 2D projection and the
//! uncertainty (24 Laplace scales, `pairs` variances, `wls` covariance).
//!
//! The RPN decode runs in `f32` with the operation order of `losses.decode_rpn` (the torch
//! pipeline's arithmetic), the boxes are then widened to `f64` as the Python pipeline does.

use crate::contract::{BinLayout, NetConfig};
use crate::index_ops::{self, P3};
use cu_core::angle::wrap_angle;
use cu_core::box3::Box3;
use cu_core::calib::Rect;
use cu_core::recovery::{self, MidpointRule, PairsRecovery, ParamCovariance};
use cu_core::sidecar::LogScaleLayout;
use cu_core::{Calib, CornerScales, Corners, iou};

/// `1 / (1 + exp(-x))` in `f32`.
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// Indices of the `k` largest scores, best first; equal scores by lower index (NaN last).
///
/// ```
/// use cu_infer::post::top_k;
///
/// assert_eq!(top_k(&[0.2, f32::NAN, 0.9, 0.2, 0.5], 4), [2, 4, 0, 3]);
/// assert_eq!(top_k(&[0.1], 3), [0]);
/// ```
pub fn top_k(scores: &[f32], k: usize) -> Vec<usize> {
    // A total order (ties and NaNs by index), so selecting the first k and then sorting them
    // gives what sorting everything would.
    let order = |&a: &usize, &b: &usize| {
        let (sa, sb) = (scores[a], scores[b]);
        match (sa.is_nan(), sb.is_nan()) {
            (true, false) => std::cmp::Ordering::Greater,
            (false, true) => std::cmp::Ordering::Less,
            _ => sb.total_cmp(&sa).then(a.cmp(&b)),
        }
    };
    let mut idx: Vec<usize> = (0..scores.len()).collect();
    if k == 0 {
        return Vec::new();
    }
    if k < idx.len() {
        idx.select_nth_unstable_by(k - 1, order);
        idx.truncate(k);
    }
    idx.sort_unstable_by(order);
    idx
}

fn argmax(v: &[f32]) -> usize {
    let mut best = 0;
    for (i, x) in v.iter().enumerate() {
        if *x > v[best] {
            best = i;
        }
    }
    best
}

/// Decodes one point's bin output `reg` (`lay.channels` values) at point `p` into a box
/// `(x, y, z, h, w, l, ry)` (`losses.decode_rpn`): `x, z = p + bin * size + size / 2 - scope +
/// res * size`, centre `y = p_y + y_res`, `ry = wrap(bin * 2 pi / nh + res * pi / nh)`,
/// `hwl = max(mean * (1 + res), 0.1)`, bottom `y = centre y + h / 2`.
pub fn decode_rpn(cfg: &NetConfig, lay: &BinLayout, p: &P3, reg: &[f32]) -> [f32; 7] {
    let r = &cfg.rpn;
    let (scope, bs) = (r.loc_scope as f32, r.loc_bin_size as f32);
    let half = (r.loc_bin_size / 2.0) as f32;
    let loc = |bin0: usize, res0: usize, ax: usize| {
        let b = argmax(&reg[bin0..bin0 + lay.nb]);
        let res = reg[res0 + b];
        p[ax] + b as f32 * bs + half - scope + res * bs
    };
    let x = loc(lay.x_bin, lay.x_res, 0);
    let z = loc(lay.z_bin, lay.z_res, 2);
    let cy = p[1] + reg[lay.y_res];
    let hb = argmax(&reg[lay.ry_bin..lay.ry_bin + lay.nh]);
    let hr = reg[lay.ry_res + hb];
    let apc = 2.0 * std::f64::consts::PI / lay.nh as f64;
    let ry = wrap_angle(hb as f32 * apc as f32 + hr * (apc / 2.0) as f32);
    let mean = cfg.mean_size_hwl[0];
    let size = |j: usize| (mean[j] as f32 * (1.0 + reg[lay.size_res + j])).max(0.1f32);
    let (h, w, l) = (size(0), size(1), size(2));
    [x, cy + h / 2.0, z, h, w, l, ry]
}

/// A box from `(x, y, z, h, w, l, ry)`.
pub fn to_box3(b: &[f64; 7]) -> Box3 {
    Box3 {
        x: b[0],
        y: b[1],
        z: b[2],
        h: b[3],
        w: b[4],
        l: b[5],
        ry: b[6],
    }
}

/// Greedy rotated-BEV NMS (`geometry.nms_bev`): boxes in order of decreasing score (equal
/// scores in input order), each kept unless its BEV IoU ([`cu_core::iou::iou_bev`]) with a
/// kept one is `> thresh`; at most `max_keep`. Returns the kept indices, best first.
///
/// ```
/// use cu_core::Box3;
/// use cu_infer::post::nms_bev;
///
/// let a = Box3::from_kitti(1.5, 1.6, 3.9, 0.0, 1.7, 20.0, 0.0);
/// let boxes = [
///     a,
///     Box3 { x: 0.3, ..a },  // the same car, 0.3 m off (BEV IoU 0.86 with box 0)
///     Box3 { z: 30.0, ..a }, // another car
///     Box3 { x: 2.5, ..a },  // beside it (BEV IoU 0.28 with box 1)
/// ];
/// let scores = [0.9, 0.95, 0.5, 0.7];
/// // Box 1 scores best and suppresses box 0; box 3 survives a threshold of 0.7, not 0.1.
/// assert_eq!(nms_bev(&boxes, &scores, 0.7, 10), [1, 3, 2]);
/// assert_eq!(nms_bev(&boxes, &scores, 0.1, 10), [1, 2]);
/// assert_eq!(nms_bev(&boxes, &scores, 0.7, 1), [1]);
/// ```
pub fn nms_bev(boxes: &[Box3], scores: &[f32], thresh: f64, max_keep: usize) -> Vec<usize> {
    let order = top_k(scores, scores.len());
    let mut keep: Vec<usize> = Vec::new();
    let radius: Vec<f64> = boxes.iter().map(|b| 0.5 * b.w.hypot(b.l)).collect();
    for i in order {
        if keep.len() >= max_keep {
            break;
        }
        let bi = &boxes[i];
        let suppressed = keep.iter().any(|&j| {
            let bj = &boxes[j];
            (bi.x - bj.x).hypot(bi.z - bj.z) < radius[i] + radius[j]
                && iou::iou_bev(bi, bj) > thresh
        });
        if !suppressed {
            keep.push(i);
        }
    }
    keep
}

/// RPN proposals of a frame after NMS.
#[derive(Debug, Clone, PartialEq)]
pub struct Proposals {
    /// Boxes `(x, y, z, h, w, l, ry)` (decoded in `f32`, widened).
    pub boxes: Vec<[f64; 7]>,
    /// `sigmoid(rpn_cls)` of each.
    pub scores: Vec<f32>,
}

/// Proposals (`cumodels.train.proposals`, inference): the `nms_test.pre` best points by
/// `sigmoid(rpn_cls)`, decoded, reduced by BEV NMS at `nms_test.thresh` to `nms_test.post`.
/// `reg` is `[N, lay.channels]` row-major.
pub fn proposals(
    cfg: &NetConfig,
    lay: &BinLayout,
    points: &[P3],
    cls: &[f32],
    reg: &[f32],
) -> Proposals {
    let scores: Vec<f32> = cls.iter().map(|&c| sigmoid(c)).collect();
    let nms = cfg.rpn.nms_test;
    let top = top_k(&scores, nms.pre.min(scores.len()));
    let boxes: Vec<[f64; 7]> = top
        .iter()
        .map(|&i| {
            decode_rpn(
                cfg,
                lay,
                &points[i],
                &reg[i * lay.channels..(i + 1) * lay.channels],
            )
            .map(f64::from)
        })
        .collect();
    let s: Vec<f32> = top.iter().map(|&i| scores[i]).collect();
    let b3: Vec<Box3> = boxes.iter().map(to_box3).collect();
    let keep = nms_bev(&b3, &s, nms.thresh, nms.post);
    Proposals {
        boxes: keep.iter().map(|&k| boxes[k]).collect(),
        scores: keep.iter().map(|&k| s[k]).collect(),
    }
}

/// The RCNN's inputs for a frame's non-empty ROIs.
#[derive(Debug, Clone, PartialEq)]
pub struct RcnnInput {
    /// Which proposals were kept (not empty after pooling), in order.
    pub kept: Vec<usize>,
    /// The kept ROIs `[R, 7]`.
    pub rois: Vec<[f64; 7]>,
    /// Pooled point indices `[R * P]` into the frame's sampled points.
    pub pooled_idx: Vec<i64>,
    /// Per non-global SA layer: centres `[R * M]` and groups `[R * M * K]`, local to the ROI.
    pub sa: Vec<(Vec<i64>, Vec<i64>)>,
}

/// ROI pooling and the RCNN SA indices (`pipeline.rcnn_inputs`): each proposal pools
/// `rcnn.num_points` points of the box enlarged by `rcnn.pool_extra_width`; empty ROIs are
/// dropped; FPS and ball query run per ROI on the pooled points' camera-frame coordinates.
pub fn rcnn_input(cfg: &NetConfig, points: &[P3], props: &Proposals) -> RcnnInput {
    let rc = &cfg.rcnn;
    let p = rc.num_points;
    let local = rc.local_sa();
    let mut out = RcnnInput {
        kept: Vec::new(),
        rois: Vec::new(),
        pooled_idx: Vec::new(),
        sa: vec![(Vec::new(), Vec::new()); local.len()],
    };
    let pool = index_ops::RoiPool::new(points);
    for (i, b) in props.boxes.iter().enumerate() {
        let (idx, empty) = pool.pool(b, rc.pool_extra_width, p);
        if empty {
            continue;
        }
        let mut cur: Vec<P3> = idx.iter().map(|&j| points[j as usize]).collect();
        for (l, &(m, r, k)) in local.iter().enumerate() {
            let c = index_ops::fps(&cur, m);
            let new: Vec<P3> = c.iter().map(|&j| cur[j as usize]).collect();
            let g = index_ops::ball_query(&cur, &new, r, k);
            out.sa[l].0.extend_from_slice(&c);
            out.sa[l].1.extend_from_slice(&g);
            cur = new;
        }
        out.kept.push(i);
        out.rois.push(*b);
        out.pooled_idx.extend_from_slice(&idx);
    }
    out
}

/// One detection with its uncertainty.
#[derive(Debug, Clone, PartialEq)]
pub struct Detection {
    /// Class name (the bundle's first class).
    pub class: String,
    /// `sigmoid(rcnn_cls)`.
    pub score: f32,
    /// The box, KITTI camera rect convention.
    pub box3: Box3,
    /// The 8 corners in cu-core's fixed order.
    pub corners: Corners,
    /// The 24 log-scale outputs as the graph gave them (what they mean: the bundle's
    /// [`LogScaleLayout`]; corners24: `s = ln b`, index `3 k + j`).
    pub log_scales: [f32; 24],
    /// Laplace scales `b = exp(clamp(s))` per corner and axis, metres (variance `2 b^2`);
    /// `None` unless the bundle's log scales are `corners24`.
    pub scales: Option<CornerScales>,
    /// Projection into image 2 clipped to the image (`None` if a corner is behind the
    /// camera; such a box is left out of the KITTI file).
    pub bbox: Option<Rect>,
    /// `pairs` recovery (paper Section V, correct midpoint rule); `None` if it failed or
    /// there are no corner scales.
    pub pairs: Option<PairsRecovery>,
    /// `wls` 7x7 covariance of `(x, y, z, h, w, l, ry)`; `None` if it failed or there are no
    /// corner scales.
    pub wls: Option<ParamCovariance>,
}

/// Laplace scales `b = exp(clamp(s, -c, c))` of the 24 log scales.
///
/// ```
/// use cu_infer::post::scales_from_log;
///
/// let mut s = [0.0f32; 24];
/// s[4] = (0.25f32).ln(); // corner 1, component y
/// s[23] = 100.0; // clamped
/// let b = scales_from_log(&s, 5.0);
/// assert_eq!(b[0], [1.0; 3]);
/// assert!((b[1][1] - 0.25).abs() < 1e-7);
/// assert!((b[7][2] - 5f64.exp()).abs() < 1e-9);
/// ```
pub fn scales_from_log(log_scales: &[f32; 24], clamp: f64) -> CornerScales {
    let mut s = [[0.0; 3]; 8];
    for (k, row) in s.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = f64::from(log_scales[3 * k + j]).clamp(-clamp, clamp).exp();
        }
    }
    s
}

/// Final selection (`cumodels.train.detect`): scores `sigmoid(rcnn_cls) >= score_thresh`,
/// BEV NMS at `rcnn.nms_thresh` (at most `rcnn.final_max_boxes`), then per box its 2D box
/// and, when `layout` is `corners24`, its corner scales and both recoveries. `boxes`
/// `[R, 7]`, `log_scales` `[R, 24]`.
#[allow(clippy::too_many_arguments)]
pub fn finalize(
    cfg: &NetConfig,
    layout: LogScaleLayout,
    score_thresh: f64,
    cls: &[f32],
    boxes: &[f32],
    log_scales: &[f32],
    calib: &Calib,
    image_size: (f64, f64),
) -> Vec<Detection> {
    let scores: Vec<f32> = cls.iter().map(|&c| sigmoid(c)).collect();
    let thresh = score_thresh as f32;
    let sel: Vec<usize> = (0..scores.len()).filter(|&i| scores[i] >= thresh).collect();
    let b: Vec<Box3> = sel
        .iter()
        .map(|&i| {
            let mut a = [0.0; 7];
            for (j, v) in a.iter_mut().enumerate() {
                *v = f64::from(boxes[7 * i + j]);
            }
            to_box3(&a)
        })
        .collect();
    let s: Vec<f32> = sel.iter().map(|&i| scores[i]).collect();
    let keep = nms_bev(&b, &s, cfg.rcnn.nms_thresh, cfg.rcnn.final_max_boxes);
    keep.iter()
        .map(|&k| {
            let i = sel[k];
            let mut ls = [0.0f32; 24];
            ls.copy_from_slice(&log_scales[24 * i..24 * i + 24]);
            let scales = (layout == LogScaleLayout::Corners24)
                .then(|| scales_from_log(&ls, cfg.rcnn.log_scale_clamp));
            let bx = b[k];
            Detection {
                class: cfg.classes[0].clone(),
                score: s[k],
                box3: bx,
                corners: bx.corners(),
                log_scales: ls,
                scales,
                bbox: calib.box_to_rect(&bx, image_size),
                pairs: scales.and_then(|s| recovery::pairs(&bx, &s, MidpointRule::Correct).ok()),
                wls: scales.and_then(|s| recovery::wls(&bx, &s).ok()),
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn top_k_orders_by_score_then_index_and_puts_nan_last() {
        let s = [0.5, f32::NAN, 0.9, 0.5, 0.9, 0.1];
        assert_eq!(top_k(&s, 6), vec![2, 4, 0, 3, 5, 1]);
        assert_eq!(top_k(&s, 2), vec![2, 4]);
        assert!(top_k(&s, 0).is_empty());
        // The selection then sort equals the sort of everything, for every k: many ties
        // (scores of 16 values), NaNs and infinities.
        let mut v = 7u32;
        let many: Vec<f32> = (0..600)
            .map(|i| {
                v = v.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                match i % 50 {
                    0 => f32::NAN,
                    1 => f32::INFINITY,
                    _ => (v >> 28) as f32 / 16.0,
                }
            })
            .collect();
        let mut all: Vec<usize> = (0..many.len()).collect();
        all.sort_by(|&a, &b| match (many[a].is_nan(), many[b].is_nan()) {
            (true, false) => std::cmp::Ordering::Greater,
            (false, true) => std::cmp::Ordering::Less,
            _ => many[b].total_cmp(&many[a]).then(a.cmp(&b)),
        });
        for k in [1, 2, 17, 100, 599, 600, 601, 1000] {
            assert_eq!(top_k(&many, k), all[..k.min(all.len())], "k {k}");
        }
    }

    #[test]
    fn nms_keeps_the_best_of_overlapping_boxes_and_the_separate_ones() {
        let b = |x: f64| Box3 {
            x,
            y: 1.5,
            z: 20.0,
            h: 1.5,
            w: 1.6,
            l: 3.9,
            ry: 0.3,
        };
        let boxes = [b(0.0), b(0.1), b(10.0), b(0.05)];
        let scores = [0.5, 0.9, 0.4, 0.9];
        assert_eq!(nms_bev(&boxes, &scores, 0.5, 10), vec![1, 2]);
        assert_eq!(nms_bev(&boxes, &scores, 0.5, 1), vec![1]);
        assert_eq!(nms_bev(&boxes, &scores, 1.0, 10), vec![1, 3, 0, 2]);
    }

    #[test]
    fn scales_are_exp_of_the_clamped_log_scales() {
        let mut ls = [0.0f32; 24];
        ls[0] = 1.0;
        ls[1] = 1e9;
        let s = scales_from_log(&ls, 50.0);
        assert!((s[0][0] - 1f64.exp()).abs() < 1e-12);
        assert!((s[0][1] - 50f64.exp()).abs() < 1e-3 * 50f64.exp());
        assert_eq!(s[7][2], 1.0);
    }
}
