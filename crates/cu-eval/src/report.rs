//! The typed evaluation report.

use crate::bootstrap::IntervalMap;
use crate::kitti_ap::{
    Class, ClassCurves, Curve, FrameData, Metric, ap_r11, ap_r40, devkit_computes_aos,
    evaluate_frames, evaluate_specs,
};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt;

/// AP of one class and metric for easy, moderate and hard, in percent.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ApValues {
    /// 11-recall-point AP (the original KITTI metric).
    #[serde(rename = "R11")]
    pub r11: [f64; 3],
    /// 40-recall-point AP (the official metric since 2019).
    #[serde(rename = "R40")]
    pub r40: [f64; 3],
}

/// The result of an evaluation. Serialises as
/// `{"ap": {"<class>": {"<metric>": {"R11": [e, m, h], "R40": [e, m, h]}}}, "frames": N, ...}`
/// with metric in `bbox`, `bev`, `3d`, `aos` and values in percent. Reads back from that
/// JSON ([`Deserialize`]) with every serialised field equal, bit for bit (the JSON holds
/// the shortest decimal of each `f64`, serde_json's `float_roundtrip` parses it exactly);
/// `classes` and `curves` are not in the JSON and read back empty.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct EvalReport {
    /// AP by class name and metric name.
    pub ap: BTreeMap<String, BTreeMap<String, ApValues>>,
    /// Number of frames evaluated.
    pub frames: usize,
    /// Non-ignored GT boxes per class, `[easy, moderate, hard]`.
    pub gt: BTreeMap<String, [usize; 3]>,
    /// Detections of each evaluated class over all frames.
    pub detections: BTreeMap<String, usize>,
    /// AP at OpenPCDet's looser overlaps ([`Class::loose_overlaps`]), when asked for
    /// ([`EvalReport::add_loose`]); absent from the JSON otherwise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub loose: Option<LooseAp>,
    /// The classes in evaluation order (the devkit's: Car, Pedestrian, Cyclist).
    #[serde(skip)]
    pub classes: Vec<Class>,
    /// The 41-point precision curves, `[class][metric][difficulty]`.
    #[serde(skip)]
    pub curves: Vec<ClassCurves>,
}

/// AP at the looser minimum overlaps OpenPCDet reports beside the official ones. Serialises as
/// `{"min_overlap": {"Car": [0.7, 0.5, 0.5]}, "ap": {"Car": {"bev": {"R11": [e, m, h], ...}}}}`
/// (overlaps in bbox, bev, 3d order; the metrics as in [`EvalReport::ap`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LooseAp {
    /// The minimum overlaps `[bbox, bev, 3d]` of each class.
    pub min_overlap: BTreeMap<String, [f64; 3]>,
    /// AP by class name and metric name at those overlaps.
    pub ap: BTreeMap<String, BTreeMap<String, ApValues>>,
}

/// AP of every metric of one class's curves (`[metric][difficulty]`), `aos` beside `bbox`
/// when the bbox curves carry it.
fn ap_of_curves(cs: &[[Curve; 3]; 3]) -> BTreeMap<String, ApValues> {
    let mut per_metric = BTreeMap::new();
    for m in Metric::ALL {
        let c = &cs[m as usize];
        per_metric.insert(
            m.name().to_string(),
            ApValues {
                r11: [0, 1, 2].map(|d| ap_r11(&c[d].precision)),
                r40: [0, 1, 2].map(|d| ap_r40(&c[d].precision)),
            },
        );
        if m == Metric::Bbox
            && let [Some(e), Some(mo), Some(h)] = [0, 1, 2].map(|d| c[d].aos.as_ref())
        {
            per_metric.insert(
                "aos".to_string(),
                ApValues {
                    r11: [ap_r11(e), ap_r11(mo), ap_r11(h)],
                    r40: [ap_r40(e), ap_r40(mo), ap_r40(h)],
                },
            );
        }
    }
    per_metric
}

impl EvalReport {
    /// Adds AP at OpenPCDet's looser overlaps ([`Class::loose_overlaps`]) for the report's
    /// classes, evaluated on `frames` (the frames the report was made from) by the same devkit
    /// matching and AOS rule; the official values do not change. The table then prints a third
    /// block per class (`Car AP R40 @0.70, 0.50, 0.50`).
    ///
    /// ```
    /// use cu_core::Box3;
    /// use cu_core::calib::Rect;
    /// use cu_core::kitti::{Object, ObjectType};
    /// use cu_eval::{Class, FrameData, evaluate};
    ///
    /// let car = |z: f64, x: f64, score: Option<f64>| Object {
    ///     kind: ObjectType::Car,
    ///     truncated: 0.0,
    ///     occluded: 0,
    ///     alpha: 0.0,
    ///     bbox: Rect { x1: 500.0, y1: 150.0, x2: 600.0, y2: 200.0 },
    ///     box3: Box3::from_kitti(1.5, 1.6, 3.9, x, 1.7, z, 0.0),
    ///     score,
    /// };
    /// // Every 3D box 1 m off along its length: 3D IoU 2.9 / 4.9, under 0.7, over 0.5.
    /// let frames: Vec<FrameData> = (0..41)
    ///     .map(|i| {
    ///         let z = 10.0 + i as f64;
    ///         let mut det = car(z, 0.0, Some(0.5 + 0.01 * i as f64));
    ///         det.box3 = Box3 { x: 1.0, ..det.box3 };
    ///         FrameData { gt: vec![car(z, 0.0, None)], det: vec![det] }
    ///     })
    ///     .collect();
    /// let mut report = evaluate(&frames, &[Class::Car]);
    /// assert_eq!(report.ap["Car"]["3d"].r40, [0.0; 3]);
    /// report.add_loose(&frames);
    /// let Some(loose) = &report.loose else { unreachable!("add_loose sets it") };
    /// assert_eq!(loose.min_overlap["Car"], [0.7, 0.5, 0.5]);
    /// assert_eq!(loose.ap["Car"]["3d"].r40, [100.0; 3]);
    /// assert!(report.to_string().contains("Car AP R40 @0.70, 0.50, 0.50"));
    /// ```
    pub fn add_loose(&mut self, frames: &[FrameData]) {
        let specs: Vec<_> = self.classes.iter().map(|c| c.loose_spec()).collect();
        let curves = evaluate_specs(frames, &specs, devkit_computes_aos(frames));
        let mut loose = LooseAp {
            min_overlap: BTreeMap::new(),
            ap: BTreeMap::new(),
        };
        for (class, cs) in self.classes.iter().zip(&curves) {
            let name = class.name().to_string();
            loose
                .min_overlap
                .insert(name.clone(), class.loose_overlaps());
            loose.ap.insert(name, ap_of_curves(cs));
        }
        self.loose = Some(loose);
    }
}

/// Evaluates `frames` for `classes` (see [`crate::kitti_ap`]) into a report.
///
/// ```
/// use cu_core::Box3;
/// use cu_core::calib::Rect;
/// use cu_core::kitti::{Object, ObjectType};
/// use cu_eval::{Class, FrameData, evaluate};
///
/// // A fully visible car 50 px tall in the image, `x` metres right of the camera.
/// let car = |x: f64, z: f64, score: Option<f64>| Object {
///     kind: ObjectType::Car,
///     truncated: 0.0,
///     occluded: 0,
///     alpha: 0.0,
///     bbox: Rect { x1: 500.0, y1: 150.0, x2: 600.0, y2: 200.0 },
///     box3: Box3::from_kitti(1.5, 1.6, 3.9, x, 1.7, z, 0.0),
///     score,
/// };
/// // 41 frames, one car each, every one detected exactly.
/// let frames: Vec<FrameData> = (0..41)
///     .map(|i| {
///         let z = 10.0 + i as f64;
///         let score = Some(0.5 + 0.01 * i as f64);
///         FrameData { gt: vec![car(0.0, z, None)], det: vec![car(0.0, z, score)] }
///     })
///     .collect();
/// let report = evaluate(&frames, &[Class::Car]);
/// assert_eq!(report.frames, 41);
/// assert_eq!(report.gt["Car"], [41, 41, 41]);
/// for metric in ["bbox", "bev", "3d", "aos"] {
///     assert_eq!(report.ap["Car"][metric].r40, [100.0; 3], "{metric}");
/// }
/// assert!(report.to_string().contains("Car AP R40 @0.70"));
///
/// // The same image boxes, but every 3D box 1 m off along its length: a 3D IoU of
/// // 2.9 / 4.9 < 0.7, so 2D AP stays 100 and BEV and 3D AP fall to 0.
/// let shifted: Vec<FrameData> = frames
///     .iter()
///     .map(|f| FrameData {
///         gt: f.gt.clone(),
///         det: vec![Object { box3: Box3 { x: 1.0, ..f.det[0].box3 }, ..f.det[0].clone() }],
///     })
///     .collect();
/// let report = evaluate(&shifted, &[Class::Car]);
/// assert_eq!(report.ap["Car"]["bbox"].r40, [100.0; 3]);
/// assert_eq!(report.ap["Car"]["3d"].r40, [0.0; 3]);
/// assert_eq!(report.ap["Car"]["bev"].r11, [0.0; 3]);
/// ```
pub fn evaluate(frames: &[FrameData], classes: &[Class]) -> EvalReport {
    let mut classes = classes.to_vec();
    classes.sort();
    classes.dedup();
    let curves = evaluate_frames(frames, &classes);
    let mut ap = BTreeMap::new();
    let mut gt = BTreeMap::new();
    let mut detections = BTreeMap::new();
    for cc in &curves {
        let per_metric = ap_of_curves(&cc.curves);
        let name = cc.class.name().to_string();
        gt.insert(name.clone(), [0, 1, 2].map(|d| cc.curves[0][d].n_gt));
        let target = cu_core::kitti::ObjectType::parse(cc.class.name());
        let n_det = frames
            .iter()
            .map(|f| f.det.iter().filter(|d| d.kind == target).count())
            .sum();
        detections.insert(name.clone(), n_det);
        ap.insert(name, per_metric);
    }
    EvalReport {
        ap,
        frames: frames.len(),
        gt,
        detections,
        loose: None,
        classes,
        curves,
    }
}

impl fmt::Display for EvalReport {
    /// The familiar KITTI table (the rows `write_table` writes).
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write_table(f, self, None)
    }
}

/// The familiar KITTI table: per class, one block for R40 and one for R11, rows bbox, bev,
/// 3d, aos, columns easy / moderate / hard, in percent; with `intervals`, each value is
/// followed by its interval (`43.13 [35.6, 49.9]`).
pub(crate) fn write_table(
    s: &mut fmt::Formatter<'_>,
    r: &EvalReport,
    intervals: Option<&IntervalMap>,
) -> fmt::Result {
    writeln!(s, "{} frames", r.frames)?;
    for class in &r.classes {
        let name = class.name();
        let Some(per) = r.ap.get(name) else { continue };
        let gt = r.gt.get(name).copied().unwrap_or_default();
        let det = r.detections.get(name).copied().unwrap_or_default();
        writeln!(
            s,
            "\n{name}: {det} detections; ground truth easy {} / moderate {} / hard {}",
            gt[0], gt[1], gt[2]
        )?;
        let min_ov = class.min_overlap();
        let ivs = intervals.and_then(|m| m.get(name));
        for (label, r40) in [("R40", true), ("R11", false)] {
            match ivs {
                None => writeln!(
                    s,
                    "  {name} AP {label} @{min_ov:.2}   {:>8} {:>9} {:>8}",
                    "easy", "moderate", "hard"
                )?,
                Some(_) => writeln!(
                    s,
                    "  {name} AP {label} @{min_ov:.2} [95 %]   {:>20} {:>20} {:>20}",
                    "easy", "moderate", "hard"
                )?,
            }
            for metric in ["bbox", "bev", "3d", "aos"] {
                let Some(v) = per.get(metric) else { continue };
                let vals = if r40 { v.r40 } else { v.r11 };
                match ivs.and_then(|m| m.get(metric)) {
                    None => writeln!(
                        s,
                        "    {metric:<18} {:>8.4} {:>9.4} {:>8.4}",
                        vals[0], vals[1], vals[2]
                    )?,
                    Some(iv) => {
                        let iv = if r40 { iv.r40 } else { iv.r11 };
                        let cell =
                            |d: usize| format!("{:.2} [{:.1}, {:.1}]", vals[d], iv[d][0], iv[d][1]);
                        writeln!(
                            s,
                            "    {metric:<18} {:>20} {:>20} {:>20}",
                            cell(0),
                            cell(1),
                            cell(2)
                        )?;
                    }
                }
            }
        }
        if let Some(loose) = &r.loose
            && let (Some(per), Some(ov)) = (loose.ap.get(name), loose.min_overlap.get(name))
        {
            for (label, r40) in [("R40", true), ("R11", false)] {
                writeln!(
                    s,
                    "  {name} AP {label} @{:.2}, {:.2}, {:.2}   {:>8} {:>9} {:>8}",
                    ov[0], ov[1], ov[2], "easy", "moderate", "hard"
                )?;
                for metric in ["bbox", "bev", "3d", "aos"] {
                    let Some(v) = per.get(metric) else { continue };
                    let vals = if r40 { v.r40 } else { v.r11 };
                    writeln!(
                        s,
                        "    {metric:<18} {:>8.4} {:>9.4} {:>8.4}",
                        vals[0], vals[1], vals[2]
                    )?;
                }
            }
        }
    }
    Ok(())
}
