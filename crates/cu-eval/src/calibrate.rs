//! `cu calibrate`'s library side: fit a bundle's post-hoc calibration on one split that is
//! not val, and write the bundle's `model.json` with it.
//!
//! [`calibrate`] reads the split's detection sidecars (of the bundle being calibrated) with
//! `cu explain`'s analysis ([`crate::uncertainty::analyse`]: greedy matching by score, per
//! class, at [`CalibrateConfig::min_iou`]; errors against the GT box or the GT box turned by
//! pi, whichever has the closer corners), fits the correlation-aware recovery's shares and
//! the per-parameter and per-corner-axis maps ([`crate::uncertainty::recalibration::fit`], from
//! the *raw* corner scales, so an already calibrated bundle refits the same way), and
//! returns the [`CalibrationSection`] with the in-sample scores
//! ([`crate::uncertainty::recalibrated::in_sample`]). [`refuse_val`] refuses a
//! split named `val` or one sharing a frame id with the dataset's `ImageSets/val.txt`.
//! [`model_json_with`] and [`write_bundle`] put the section into a copy of the bundle.
//!
//! Everything is deterministic: the frames are read in split order, the fits sort with
//! `total_cmp` and draw no random numbers.

use crate::uncertainty::recalibrated::{self, ThresholdScores};
use crate::uncertainty::recalibration::{self, FitConfig};
use crate::uncertainty::{ExplainConfig, ExplainError, Progress, Result, analyse};
use cu_core::kitti::{ObjectType, read_split, write_atomic};
use cu_core::uncertainty_maps::{CalibrationMethod, CalibrationSection, MatchingRule, Quantity};
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

/// The matching rule, in words, written into the section.
pub const MATCHING_RULE: &str = "cu explain's matching: detections of the class sorted by \
    score, each takes the unmatched GT box of its class with the highest 3D IoU >= min_iou \
    (greedy); its errors are against that GT box or the GT box turned by pi, whichever has \
    the closer corners (the heading-flip choice of the corner loss). Both cut off the \
    largest errors: the maps describe matched detections only";

/// What [`calibrate`] needs.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrateConfig {
    /// KITTI object root (`training/{label_2,calib,velodyne}`, `ImageSets`).
    pub root: PathBuf,
    /// The split's name (its list is `ImageSets/<split>.txt`).
    pub split: String,
    /// The split list.
    pub split_file: PathBuf,
    /// Directory of the split's `cu detect` sidecars.
    pub det_dir: PathBuf,
    /// How the dataset is named in the section (provenance: a path or a description).
    pub dataset: String,
    /// The map `cu detect` applies.
    pub method: CalibrationMethod,
    /// A detection counts when its best 3D IoU with a GT box of its class is at least this.
    pub min_iou: f64,
    /// The classes fitted on (the bundle's classes).
    pub classes: Vec<ObjectType>,
    /// The bundle being calibrated: every sidecar must carry its raw digest
    /// ([`cu_core::sidecar::DigestLevel::Raw`], so an already calibrated bundle refits on its
    /// own detections), or maps fitted on another bundle's outputs would be written into it.
    pub bundle: crate::uncertainty::origin::RequiredBundle,
    /// Quantities left unmapped
    /// ([`cu_core::uncertainty_maps::BoxCalibration::unmap`]): their calibrated values are
    /// their raw ones.
    pub unmapped: Vec<Quantity>,
}

/// What [`calibrate`] fitted.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrateReport {
    /// The section for `model.json`.
    pub section: CalibrationSection,
    /// Frames in the split.
    pub frames: usize,
    /// Frames with a sidecar.
    pub frames_with_sidecar: usize,
    /// Detections of the classes read.
    pub detections: usize,
    /// Raw against calibrated on the fit split itself at the fit's matching, with the
    /// section's method (in-sample: a check of the fit, not a measurement; measure on val
    /// with `cu explain`).
    pub in_sample: ThresholdScores,
}

impl CalibrateReport {
    /// What `cu calibrate` prints: the fit (method, boxes, frames, the sidecars' directory
    /// `det_dir`), the correlated recovery's shares, and per box parameter and corner axis
    /// the map's factor `k` with the in-sample raw and calibrated scores (ECE, 90 % coverage,
    /// mean z²).
    pub fn summary<'a>(&'a self, det_dir: &'a Path) -> impl std::fmt::Display + 'a {
        Summary {
            report: self,
            det_dir,
        }
    }
}

struct Summary<'a> {
    report: &'a CalibrateReport,
    det_dir: &'a Path,
}

/// One in-sample score cell: `ECE 0.012  cov90 0.903  z2 1.01`, or `-`.
fn cell(s: Option<&cu_core::uncertainty_maps::Scores>) -> String {
    s.map_or_else(
        || "-".to_string(),
        |s| {
            format!(
                "ECE {:.3}  cov90 {:.3}  z2 {:.2}",
                s.ece, s.coverage_50_90_95[1], s.mean_z2
            )
        },
    )
}

impl std::fmt::Display for Summary<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let (r, s) = (self.report, &self.report.section);
        writeln!(
            f,
            "fitted {} on {} matched boxes (3D IoU >= {}) of {} detections in {} of {} frames \
             of split {} ({})",
            s.method.name(),
            s.n_boxes,
            s.matching.min_iou,
            r.detections,
            r.frames_with_sidecar,
            r.frames,
            s.split,
            self.det_dir.display()
        )?;
        if let Some(sh) = &s.maps.share {
            writeln!(
                f,
                "shares of the correlated recovery: translation {:.4}, size {:.4}, yaw {:.4}",
                sh.translation, sh.size, sh.yaw
            )?;
        }
        writeln!(
            f,
            "in-sample (a check of the fit; measure on val with `cu explain`):"
        )?;
        let all = &r.in_sample.all;
        for (p, c) in all.params.iter().zip(s.maps.params.as_array()) {
            let (raw, cal) = (cell(p.raw.as_ref()), cell(p.calibrated.as_ref()));
            let k = c.scaling.factor;
            writeln!(
                f,
                "  {:<9} k {k:>8.4}  raw wls: {raw}  calibrated: {cal}",
                p.name
            )?;
        }
        for (ax, c) in all.corner_axes.iter().zip(s.maps.corner_axes.as_array()) {
            let (raw, cal) = (cell(ax.raw.as_ref()), cell(ax.calibrated.as_ref()));
            let k = c.scaling.factor;
            writeln!(
                f,
                "  {:<9} k {k:>8.4}  raw: {raw}  calibrated: {cal}",
                ax.name
            )?;
        }
        Ok(())
    }
}

/// Refuses to calibrate on `split` of `root`: a split named `val`, or one that shares a
/// frame id with `ROOT/ImageSets/val.txt` (when that file exists).
///
/// # Errors
/// [`ExplainError::Config`] naming the split (and a shared id), or a malformed `val.txt`.
pub fn refuse_val(root: &Path, split: &str, ids: &[String]) -> Result<()> {
    if split.eq_ignore_ascii_case("val") {
        return Err(ExplainError::Config(format!(
            "refusing to calibrate on the split named {split:?}: val measures the calibration, \
             so it is never fitted on (use a calibration split, e.g. one written by \
             `cu synth --val-fraction 0` with another seed)"
        )));
    }
    let val = cu_core::KittiRoot::new(root).split_list("val");
    if val.is_file() {
        let val_ids: BTreeSet<String> = read_split(&val)?.into_iter().collect();
        let shared: Vec<&String> = ids.iter().filter(|i| val_ids.contains(*i)).collect();
        if let Some(first) = shared.first() {
            return Err(ExplainError::Config(format!(
                "refusing to calibrate on split {split:?}: {} of its {} frames are in the val \
                 split (first: {first}), which measures the calibration: {}",
                shared.len(),
                ids.len(),
                val.display()
            )));
        }
    }
    Ok(())
}

/// Fits the calibration on the split's matched detections (see the [module docs](self)).
///
/// # Errors
/// A split named val or overlapping val ([`refuse_val`]), an empty split, a missing or
/// malformed label or sidecar (naming the file), no sidecar at all, a `min_iou` outside
/// `(0, 1]`, no matched detection, or a failed fit.
pub fn calibrate(cfg: &CalibrateConfig, on_frame: &(dyn Fn() + Sync)) -> Result<CalibrateReport> {
    if !(cfg.min_iou > 0.0 && cfg.min_iou <= 1.0) {
        return Err(ExplainError::Config(format!(
            "matching IoU {} is not in (0, 1]",
            cfg.min_iou
        )));
    }
    let ids = read_split(&cfg.split_file)?;
    refuse_val(&cfg.root, &cfg.split, &ids)?;
    let mut ecfg = ExplainConfig::new(
        cfg.root.clone(),
        cfg.split_file.clone(),
        cfg.det_dir.clone(),
        PathBuf::new(),
    );
    ecfg.classes = cfg.classes.clone();
    ecfg.matching.min_iou = cfg.min_iou;
    ecfg.max_samples = 0;
    ecfg.bundle = Some(cfg.bundle.clone());
    let analysis = analyse(&ecfg, &Progress(on_frame))?;
    let fit_cfg = FitConfig {
        min_iou: cfg.min_iou,
        ..FitConfig::default()
    };
    let mut maps = recalibration::fit(&analysis.records, &cfg.split, &fit_cfg)
        .map_err(|e| ExplainError::Config(format!("{e} (split {})", cfg.split_file.display())))?;
    for &q in &cfg.unmapped {
        maps.unmap(q);
    }
    let section = CalibrationSection {
        method: cfg.method,
        dataset: cfg.dataset.clone(),
        split: cfg.split.clone(),
        n_boxes: maps.n_boxes,
        matching: MatchingRule {
            min_iou: cfg.min_iou,
            rule: MATCHING_RULE.to_string(),
        },
        maps,
    };
    section.validate()?;
    let in_sample = recalibrated::in_sample(&analysis.records, &section);
    Ok(CalibrateReport {
        section,
        frames: analysis.summary.frames,
        frames_with_sidecar: analysis.summary.frames_with_sidecar,
        detections: analysis.summary.detections,
        in_sample,
    })
}

/// The text of `model.json` with `section` as its `calibration` (replacing any there). The
/// other keys keep their order and formatting: the section is appended as the last key
/// (2-space indentation, as `cumodels.export` writes); an existing `calibration` written so
/// (the last key) is replaced in place, any other is replaced by rewriting the whole text
/// (keys sorted). `path` names the file in errors.
///
/// # Errors
/// [`ExplainError::Sidecar`]-free: [`ExplainError::Config`] for text that is not a JSON
/// object, naming `path`.
pub fn model_json_with(text: &str, section: &CalibrationSection, path: &Path) -> Result<String> {
    let bad = |msg: String| ExplainError::Config(format!("{msg}: {}", path.display()));
    let mut value: serde_json::Value =
        serde_json::from_str(text).map_err(|e| bad(format!("model.json is not JSON ({e})")))?;
    let Some(obj) = value.as_object() else {
        return Err(bad("model.json is not a JSON object".into()));
    };
    let (is_empty, has_cal) = (obj.is_empty(), obj.contains_key("calibration"));
    let sec = serde_json::to_value(section)
        .map_err(|e| bad(format!("cannot encode the calibration ({e})")))?;
    let pretty = |v: &serde_json::Value| {
        serde_json::to_string_pretty(v).map_err(|e| bad(format!("cannot encode ({e})")))
    };
    let mut body = text.trim_end();
    if has_cal {
        // Written by this function before: the last key, 2-space indented. Cut it off when
        // what remains is the same object without it; otherwise rewrite the whole text.
        let mut without = value.clone();
        if let Some(o) = without.as_object_mut() {
            o.remove("calibration");
        }
        let cut = body.rfind(",\n  \"calibration\": ").map(|i| &body[..i]);
        let rest_ok = cut.is_some_and(|head| {
            serde_json::from_str::<serde_json::Value>(&format!("{head}\n}}"))
                .is_ok_and(|v| v == without)
        });
        match (cut, rest_ok) {
            (Some(head), true) => body = head,
            _ => {
                if let Some(o) = value.as_object_mut() {
                    o.insert("calibration".into(), sec);
                }
                return Ok(pretty(&value)? + "\n");
            }
        }
        let head = body.trim_end();
        let sec_text = pretty(&sec)?.replace('\n', "\n  ");
        return Ok(format!("{head},\n  \"calibration\": {sec_text}\n}}\n"));
    }
    let Some(head) = body.strip_suffix('}') else {
        return Err(bad("model.json does not end with }".into()));
    };
    let head = head.trim_end();
    let sec_text = pretty(&sec)?.replace('\n', "\n  ");
    let sep = if is_empty { "" } else { "," };
    Ok(format!("{head}{sep}\n  \"calibration\": {sec_text}\n}}\n"))
}

/// Writes the bundle of `model_dir` with `section` into `out_dir` (created): `rpn.onnx` and
/// `rcnn.onnx` copied (unless `out_dir` is `model_dir`), `model.json` with the section
/// ([`model_json_with`]), each written atomically. Returns the files written.
///
/// # Errors
/// [`ExplainError::Io`] for a file that cannot be read or written, as
/// [`model_json_with`].
pub fn write_bundle(
    model_dir: &Path,
    out_dir: &Path,
    section: &CalibrationSection,
) -> Result<Vec<PathBuf>> {
    let io = |op: &'static str, path: &Path| {
        let path = path.to_path_buf();
        move |source| ExplainError::Io { op, path, source }
    };
    std::fs::create_dir_all(out_dir).map_err(io("create directory", out_dir))?;
    let same = match (model_dir.canonicalize(), out_dir.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    };
    let mut written = Vec::new();
    if !same {
        for name in ["rpn.onnx", "rcnn.onnx"] {
            let (src, dst) = (model_dir.join(name), out_dir.join(name));
            let bytes = std::fs::read(&src).map_err(io("read", &src))?;
            write_atomic(&dst, &bytes)?;
            written.push(dst);
        }
    }
    let src = model_dir.join("model.json");
    let text = std::fs::read_to_string(&src).map_err(io("read", &src))?;
    let json = model_json_with(&text, section, &src)?;
    let dst = out_dir.join("model.json");
    write_atomic(&dst, json.as_bytes())?;
    written.push(dst);
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;
    use cu_core::recovery::SharedShare;
    use cu_core::uncertainty_maps::ParamCalibrators;
    use cu_core::uncertainty_maps::{AxisCalibrators, BoxCalibration, Calibrator, Family};

    fn section() -> CalibrationSection {
        let g = || Calibrator::identity(Family::Gaussian);
        let l = || Calibrator::identity(Family::Laplace);
        CalibrationSection {
            method: CalibrationMethod::Scaling,
            dataset: "synth".into(),
            split: "calib".into(),
            n_boxes: 3,
            matching: MatchingRule {
                min_iou: 0.5,
                rule: MATCHING_RULE.into(),
            },
            maps: BoxCalibration {
                fitted_on: "calib".into(),
                n_boxes: 3,
                recovery: "correlated".into(),
                share: Some(SharedShare::INDEPENDENT),
                params: ParamCalibrators::from_array(std::array::from_fn(|_| g())),
                corner_axes: AxisCalibrators {
                    x: l(),
                    y: l(),
                    z: l(),
                },
            },
        }
    }

    #[test]
    fn the_section_is_appended_keeping_the_other_keys_and_replaced_on_refit() {
        let p = Path::new("model.json");
        let text = "{\n  \"z\": 1,\n  \"a\": [\n    2\n  ]\n}\n";
        let Ok(out) = model_json_with(text, &section(), p) else {
            panic!("not written");
        };
        assert!(out.starts_with("{\n  \"z\": 1,\n  \"a\": [\n    2\n  ],\n  \"calibration\": {"));
        let v: serde_json::Value = serde_json::from_str(&out).unwrap_or_default();
        let back: Option<CalibrationSection> =
            serde_json::from_value(v["calibration"].clone()).ok();
        assert_eq!(back, Some(section()));
        // Refit: replaced, not duplicated.
        let mut s2 = section();
        s2.split = "calib2".into();
        s2.maps.fitted_on = "calib2".into();
        let Ok(again) = model_json_with(&out, &s2, p) else {
            panic!("not rewritten");
        };
        let v: serde_json::Value = serde_json::from_str(&again).unwrap_or_default();
        assert_eq!(v["calibration"]["split"], "calib2");
        assert_eq!(v["z"], 1);
        // In place: the other keys keep their text and order.
        assert!(again.starts_with("{\n  \"z\": 1,\n  \"a\": [\n    2\n  ],\n  \"calibration\": {"));
        assert_eq!(again.matches("\"calibration\"").count(), 1);
        // A calibration elsewhere: the whole object rewritten.
        let Ok(other) = model_json_with("{\"calibration\": 1, \"z\": 2}", &s2, p) else {
            panic!("not rewritten");
        };
        let v: serde_json::Value = serde_json::from_str(&other).unwrap_or_default();
        assert_eq!(v["calibration"]["split"], "calib2");
        assert_eq!(v["z"], 2);
        assert!(model_json_with("[1]", &section(), p).is_err());
        assert!(model_json_with("{", &section(), p).is_err());
    }

    #[test]
    fn val_is_refused_by_name_and_by_overlap() {
        let dir = std::env::temp_dir().join(format!("cu-refuse-val-{}", std::process::id()));
        let sets = dir.join("ImageSets");
        std::fs::create_dir_all(&sets).unwrap_or_else(|e| panic!("{e}"));
        std::fs::write(sets.join("val.txt"), "000001\n000002\n").unwrap_or_else(|e| panic!("{e}"));
        let ids = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        let e = refuse_val(&dir, "val", &ids(&["000009"]))
            .err()
            .map(|e| e.to_string());
        assert!(e.is_some_and(|e| e.contains("named \"val\"")));
        let e = refuse_val(&dir, "calib", &ids(&["000003", "000002"]))
            .err()
            .map(|e| e.to_string());
        assert!(
            e.as_deref()
                .is_some_and(|e| e.contains("1 of its 2 frames") && e.contains("000002")),
            "{e:?}"
        );
        assert!(refuse_val(&dir, "calib", &ids(&["000003"])).is_ok());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
