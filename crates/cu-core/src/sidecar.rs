//! The detection sidecar: the JSON file `cu detect` writes beside each KITTI result file
//! (`<out>/<id>.json`) and `cu explain` reads. This module is its one definition: the writer
//! (cu-infer), the reader (cu-eval) and the tests all use [`Sidecar`].
//!
//! The schema is written down in `crates/cu-core/README.md` ("The detection sidecar").
//!
//! # Versions
//!
//! - **2** ([`SIDECAR_VERSION`]): this type. A top-level `version` and `log_scales` (what the
//!   model's scale head predicts, [`LogScaleLayout`]); a detection's uncertainty fields are
//!   absent when the model has none.
//! - **1**: the version-less files `cu detect` wrote before: the same keys without `version`
//!   and `log_scales`, every detection with 24 corner scales. They are still read
//!   ([`Sidecar::parse`] upgrades them, as `corners24`).
//!
//! A reader refuses any other version with a message naming the file. Adding an optional
//! field (for example calibrated variances, see [`SidecarDetection::calibrated`]) does not
//! change the version: readers ignore unknown keys and absent optional ones are `None`.

use crate::box3::Box3;
use crate::error::{CoreError, Result};
use crate::laplace::CornerScales;
use crate::recovery::{PairsRecovery, ParamCovariance, ParamVariances};
use crate::uncertainty_maps::CalibrationMethod;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The sidecar version this crate writes.
pub const SIDECAR_VERSION: u32 = 2;

/// What the log scales of a model's stage 2 are (`model.json`'s `rcnn.log_scales`, and the
/// sidecar's top-level `log_scales`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LogScaleLayout {
    /// 24 log Laplace scales `s = ln b` of the 8 corners' camera-frame components, index
    /// `3 k + j` (corner `k` in [`crate::box3`]'s order, axis `j` = x, y, z): trained by the
    /// `corner-laplace` loss.
    Corners24,
    /// The first 7 of the 24 outputs are log Laplace scales of the 7 box *residuals* (the
    /// `laplace` loss: diagonal NLL in the residual space of `network.decode_residual`), not of
    /// the box parameters themselves.
    Box7,
    /// The scale head was not trained (`l1`, `corner-l1`, or an untrained bundle): its
    /// outputs mean nothing and no uncertainty is written.
    Untrained,
}

impl LogScaleLayout {
    /// How many of the 24 `log_scales` outputs are meaningful (24, 7 or 0).
    pub fn len(self) -> usize {
        match self {
            Self::Corners24 => 24,
            Self::Box7 => 7,
            Self::Untrained => 0,
        }
    }

    /// Whether no scale is meaningful ([`LogScaleLayout::Untrained`]).
    pub fn is_empty(self) -> bool {
        self.len() == 0
    }

    /// Its name in `model.json` and in the sidecar.
    pub fn name(self) -> &'static str {
        match self {
            Self::Corners24 => "corners24",
            Self::Box7 => "box7",
            Self::Untrained => "untrained",
        }
    }
}

/// The sha256 (hex) of the bundle's two graphs.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct GraphHashes {
    /// Of `rpn.onnx`.
    #[serde(rename = "rpn.onnx")]
    pub rpn: String,
    /// Of `rcnn.onnx`.
    #[serde(rename = "rcnn.onnx")]
    pub rcnn: String,
}

/// The model bundle that produced a sidecar.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct SidecarModel {
    /// Where the bundle came from (a directory, or `<embedded models/lite8k-roof5>`).
    pub source: PathBuf,
    /// Its configuration name (`lite`, `full`).
    pub config: String,
    /// The stage-2 loss it was trained with (`None`: untrained).
    pub loss: Option<String>,
    /// The graphs' digests.
    pub sha256: GraphHashes,
    /// The bundle's identity (absent in sidecars written before it was recorded: read as
    /// `None`, and then no calibration map is applied to them).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub digest: Option<BundleDigest>,
    /// The code identity of the cu that wrote the sidecar (its pre- and post-processing:
    /// `cu_infer::code_identity`), absent in older sidecars.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub code: Option<String>,
}

/// A bundle's identity: digests over every file that changes its outputs.
///
/// Two bundles can share a graph (a stage-2 retrain keeps `rpn.onnx`), so neither graph hash
/// names a bundle; these digests do.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct BundleDigest {
    /// sha256 (hex) over `model.json` and both graphs: changes with anything that changes a
    /// sidecar, the calibration maps included. Calibration maps may be applied to a sidecar
    /// only by the bundle of this digest.
    pub bundle: String,
    /// sha256 (hex) over both graphs and `model.json` without its `calibration` section:
    /// what the raw (uncalibrated) outputs depend on. A bundle and its recalibrated copy
    /// share it, so `cu calibrate` checks sidecars against it.
    pub raw: String,
}

impl SidecarModel {
    /// Whether this sidecar was written by the bundle `want` (`level` says which digest must
    /// agree). `None`: the sidecar predates digests, so it cannot be told.
    pub fn written_by(&self, want: &BundleDigest, level: DigestLevel) -> Option<bool> {
        self.digest.as_ref().map(|d| match level {
            DigestLevel::Bundle => d.bundle.eq_ignore_ascii_case(&want.bundle),
            DigestLevel::Raw => d.raw.eq_ignore_ascii_case(&want.raw),
        })
    }
}

/// Which of a [`BundleDigest`]'s digests two bundles must share.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum DigestLevel {
    /// The whole bundle (graphs, `model.json`, calibration maps): applying maps.
    Bundle,
    /// The raw outputs (graphs and `model.json` without calibration): fitting maps.
    Raw,
}

/// Plain-text statements of the conventions the numbers follow, repeated in every file so a
/// sidecar can be read without this code. Readers do not interpret them.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Conventions {
    /// The coordinate frame and box convention.
    pub frame: String,
    /// The corner order.
    pub corner_order: String,
    /// What `log_scales`, `scales` and `corner_variances` are.
    pub log_scales: String,
    /// How `pairs_variances` were recovered.
    pub pairs_variances: String,
    /// How `wls_covariance` was computed.
    pub wls_covariance: String,
    /// What `bbox` is.
    pub bbox: String,
}

impl Default for Conventions {
    fn default() -> Self {
        Self {
            frame: "camera rect (x right, y down, z forward), metres; box (x, y, z) is the bottom-face centre".into(),
            corner_order: "cu-core box3.rs: bottom 0-3, top 4-7 (k+4 above k); 0,1 at +l/2; 0,3 at +w/2".into(),
            log_scales: "corners24: s = ln b, index 3k+j: corner k, axis j = x, y, z; scales b = exp(clamp(s)), variance 2 b^2; box7: 7 log scales of the box residuals x y z h w l ry (no corner scales); untrained: no uncertainty field".into(),
            pairs_variances: "cu_core::recovery::pairs, midpoint rule (s_i^2 + s_j^2) / 4".into(),
            wls_covariance: "cu_core::recovery::wls: (J^T W J)^-1, W = diag(1 / (2 b^2)), order x y z h w l ry".into(),
            bbox: "x1 y1 x2 y2 px, corners projected with P2, clipped; null (and not in the KITTI file) if a corner is behind the camera".into(),
        }
    }
}

/// The `pairs` recovery of one detection: the 7 variances and that of the geometric centre's
/// y.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PairsVariances {
    /// Variances of x y z h w l ry (metres squared, radians squared for ry).
    #[serde(flatten)]
    pub variances: ParamVariances,
    /// Variance of the geometric centre's y (metres squared).
    pub y_center: f64,
}

impl From<&PairsRecovery> for PairsVariances {
    fn from(p: &PairsRecovery) -> Self {
        Self {
            variances: p.variances,
            y_center: p.y_center,
        }
    }
}

/// The calibrated uncertainty of one detection, written when the bundle has a `calibration`
/// section ([`crate::uncertainty_maps::CalibrationSection::apply`]). The raw values
/// ([`SidecarDetection::scales`], [`SidecarDetection::pairs_variances`],
/// [`SidecarDetection::wls_covariance`]) stay where they are.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibratedVariances {
    /// The map applied (`scaling` or `isotonic`; the top-level
    /// [`Sidecar::calibration`] says what it was fitted on).
    pub method: CalibrationMethod,
    /// The correlation-aware recovery's variances with the bundle's fitted shares, before
    /// the map (x y z h w l ry).
    pub recovered_variances: ParamVariances,
    /// The calibrated variances of x y z h w l ry (metres squared, radians squared for ry).
    pub variances: ParamVariances,
    /// The calibrated 7x7 covariance, order x y z h w l ry.
    pub covariance: [[f64; 7]; 7],
    /// The calibrated corner Laplace scales `b`, metres (variance `2 b^2`).
    pub scales: CornerScales,
}

impl CalibratedVariances {
    /// The sidecar form of a [`crate::uncertainty_maps::CalibratedBox`].
    pub fn new(method: CalibrationMethod, c: &crate::uncertainty_maps::CalibratedBox) -> Self {
        Self {
            method,
            recovered_variances: ParamVariances::from_array(c.recovered),
            variances: ParamVariances::from_array(c.variances),
            covariance: c.covariance,
            scales: c.scales,
        }
    }
}

/// Whether a sidecar's detections carry calibrated values (its top-level `calibration`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SidecarCalibration {
    /// Whether each detection with corner scales has [`SidecarDetection::calibrated`].
    pub applied: bool,
    /// What was applied (method, dataset, split, boxes), or why nothing was.
    pub note: String,
}

impl SidecarCalibration {
    /// The status written for a bundle without a `calibration` section.
    pub fn none() -> Self {
        Self {
            applied: false,
            note: "the bundle has no calibration section: only the raw uncertainty is written \
                   (fit one with `cu calibrate`)"
                .into(),
        }
    }
}

/// One detection of a sidecar.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SidecarDetection {
    /// Class name (`Car`, ...).
    pub class: String,
    /// Detection score in [0, 1].
    pub score: f32,
    /// The box (camera rect, KITTI convention).
    #[serde(rename = "box")]
    pub box3: Box3,
    /// Observation angle `ry - atan2(x, z)`.
    pub alpha: f64,
    /// 2D box in image 2 `[x1, y1, x2, y2]` px; `None` if a corner is behind the camera.
    pub bbox: Option<[f64; 4]>,
    /// The 8 corners in cu-core's order, camera rect, metres.
    pub corners: [[f64; 3]; 8],
    /// The raw log scales the network gave: 24 for `corners24`, 7 for `box7`, absent for
    /// `untrained`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub log_scales: Option<Vec<f32>>,
    /// Laplace scales `b` per corner and axis, metres (`corners24` only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scales: Option<CornerScales>,
    /// `2 b^2` per corner and axis, metres squared (`corners24` only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub corner_variances: Option<[[f64; 3]; 8]>,
    /// The `pairs` recovery (`corners24` only; `None` also when it failed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pairs_variances: Option<PairsVariances>,
    /// The `wls` 7x7 covariance, order x y z h w l ry (`corners24` only; `None` also when it
    /// failed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub wls_covariance: Option<[[f64; 7]; 7]>,
    /// The calibrated uncertainty (when the bundle has a calibration; the default a
    /// consumer should use); the raw fields above stay.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibrated: Option<CalibratedVariances>,
}

impl SidecarDetection {
    /// A detection without uncertainty: box, score, alpha, 2D box and corners.
    pub fn new(class: impl Into<String>, score: f32, box3: Box3, bbox: Option<[f64; 4]>) -> Self {
        Self {
            class: class.into(),
            score,
            box3,
            alpha: box3.alpha(),
            bbox,
            corners: box3.corners().map(|c| [c.x, c.y, c.z]),
            log_scales: None,
            scales: None,
            corner_variances: None,
            pairs_variances: None,
            wls_covariance: None,
            calibrated: None,
        }
    }

    /// Adds corner uncertainty (`corners24`): the raw log scales, the scales, their
    /// variances `2 b^2` and both recoveries.
    pub fn with_corner_scales(
        mut self,
        log_scales: &[f32],
        scales: CornerScales,
        pairs: Option<&PairsRecovery>,
        wls: Option<&ParamCovariance>,
    ) -> Self {
        self.log_scales = Some(log_scales.to_vec());
        self.scales = Some(scales);
        self.corner_variances = Some(scales.map(|r| r.map(|b| 2.0 * b * b)));
        self.pairs_variances = pairs.map(PairsVariances::from);
        self.wls_covariance =
            wls.map(|c| std::array::from_fn(|i| std::array::from_fn(|j| c[(i, j)])));
        self
    }
}

/// A frame's sidecar.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Sidecar {
    /// [`SIDECAR_VERSION`] (files without one are version 1).
    pub version: u32,
    /// Frame id (the scan's file stem).
    pub frame: String,
    /// The velodyne scan.
    pub velodyne: PathBuf,
    /// Its calibration file.
    pub calib: PathBuf,
    /// Image 2 (width, height) px used for the FOV crop and the 2D boxes.
    pub image_size: [f64; 2],
    /// The bundle.
    pub model: SidecarModel,
    /// Detections below it were dropped.
    pub score_threshold: f64,
    /// What the model's log scales are, hence which uncertainty fields the detections have.
    pub log_scales: LogScaleLayout,
    /// Plain-text conventions.
    pub conventions: Conventions,
    /// Whether the detections carry calibrated values (absent in files written before it:
    /// read as `None`, nothing calibrated).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibration: Option<SidecarCalibration>,
    /// The detections, best score first.
    pub detections: Vec<SidecarDetection>,
}

/// Version 1 (no `version`, no `log_scales`; every detection with corner scales).
#[derive(Deserialize)]
struct SidecarV1 {
    frame: String,
    velodyne: PathBuf,
    calib: PathBuf,
    image_size: [f64; 2],
    model: SidecarModel,
    score_threshold: f64,
    detections: Vec<SidecarDetection>,
}

fn format_err(path: &Path, msg: impl Into<String>) -> CoreError {
    CoreError::Format {
        path: path.to_path_buf(),
        msg: msg.into(),
    }
}

impl Sidecar {
    /// Parses a sidecar's text (version 2, or the version-less version 1, upgraded) and
    /// checks it ([`Sidecar::validate`]). `path` names it in errors.
    ///
    /// # Errors
    /// [`CoreError::Format`] for invalid JSON, a version this crate does not read, a missing
    /// or mistyped field, or a check of [`Sidecar::validate`].
    pub fn parse(text: &str, path: &Path) -> Result<Self> {
        let value: serde_json::Value = serde_json::from_str(text)
            .map_err(|e| format_err(path, format!("not a cu detect sidecar ({e})")))?;
        let side = match value.get("version") {
            None => {
                let v1: SidecarV1 = serde_json::from_value(value).map_err(|e| {
                    format_err(
                        path,
                        format!("not a cu detect sidecar (version-less, read as version 1: {e})"),
                    )
                })?;
                Self {
                    version: SIDECAR_VERSION,
                    frame: v1.frame,
                    velodyne: v1.velodyne,
                    calib: v1.calib,
                    image_size: v1.image_size,
                    model: v1.model,
                    score_threshold: v1.score_threshold,
                    log_scales: LogScaleLayout::Corners24,
                    conventions: Conventions::default(),
                    calibration: None,
                    detections: v1.detections,
                }
            }
            Some(v) if v.as_u64() == Some(u64::from(SIDECAR_VERSION)) => {
                serde_json::from_value(value).map_err(|e| {
                    format_err(
                        path,
                        format!("not a version {SIDECAR_VERSION} sidecar ({e})"),
                    )
                })?
            }
            Some(v) => {
                return Err(format_err(
                    path,
                    format!(
                        "sidecar version {v} is not one this cu reads (version-less 1, or {SIDECAR_VERSION}); re-run `cu detect` with this cu"
                    ),
                ));
            }
        };
        side.validate(path)?;
        Ok(side)
    }

    /// Reads and parses a sidecar file ([`Sidecar::parse`]).
    ///
    /// # Errors
    /// [`CoreError::Io`] if it cannot be read, else as [`Sidecar::parse`].
    pub fn read(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| CoreError::io("read", path, e))?;
        Self::parse(&text, path)
    }

    /// The JSON text (pretty-printed) of a sidecar.
    ///
    /// # Errors
    /// [`CoreError::Format`] if a path is not valid UTF-8 (JSON strings must be).
    pub fn to_json(&self, path: &Path) -> Result<String> {
        serde_json::to_string_pretty(self)
            .map_err(|e| format_err(path, format!("cannot encode the sidecar ({e})")))
    }

    /// Checks what serde's types cannot: every box valid (finite, dimensions `> 0`), every
    /// score finite, and each detection's uncertainty fields as [`Sidecar::log_scales`]
    /// says: `corners24`: 24 finite log scales and 24 scales finite and `> 0`; `box7`: 7
    /// finite log scales and no corner field; `untrained`: no uncertainty field.
    ///
    /// # Errors
    /// [`CoreError::Format`] naming the detection (0-based) and `path`.
    pub fn validate(&self, path: &Path) -> Result<()> {
        let layout = self.log_scales;
        for (i, d) in self.detections.iter().enumerate() {
            let err = |msg: String| format_err(path, format!("detection {i}: {msg}"));
            if !d.box3.is_valid() {
                return Err(err(format!("invalid box {:?}", d.box3)));
            }
            if !d.score.is_finite() {
                return Err(err("non-finite score".into()));
            }
            let n = d.log_scales.as_ref().map_or(0, Vec::len);
            if n != layout.len() {
                return Err(err(format!(
                    "{n} log scales, but the sidecar's log_scales is {} ({} expected)",
                    layout.name(),
                    layout.len()
                )));
            }
            if d.log_scales.iter().flatten().any(|s| !s.is_finite()) {
                return Err(err("a log scale is not finite".into()));
            }
            if let Some(c) = &d.calibrated {
                if d.scales.is_none() {
                    return Err(err("calibrated values without corner scales".into()));
                }
                let vars = c
                    .variances
                    .to_array()
                    .into_iter()
                    .chain(c.recovered_variances.to_array())
                    .chain(c.scales.iter().flatten().copied());
                if vars.into_iter().any(|v| !v.is_finite() || v <= 0.0) {
                    return Err(err(
                        "a calibrated variance or scale is not finite and > 0".into()
                    ));
                }
                if c.covariance.iter().flatten().any(|v| !v.is_finite()) {
                    return Err(err("a calibrated covariance entry is not finite".into()));
                }
            }
            let applied = self.calibration.as_ref().is_some_and(|c| c.applied);
            if d.calibrated.is_some() && !applied {
                return Err(err(
                    "calibrated values, but the sidecar's calibration.applied is not true".into(),
                ));
            }
            let corner_fields = d.scales.is_some()
                || d.corner_variances.is_some()
                || d.pairs_variances.is_some()
                || d.wls_covariance.is_some();
            match (layout, &d.scales) {
                (LogScaleLayout::Corners24, None) => {
                    return Err(err(
                        "no corner scales (the sidecar's log_scales is corners24)".into(),
                    ));
                }
                (LogScaleLayout::Corners24, Some(s))
                    if s.iter().flatten().any(|b| !b.is_finite() || *b <= 0.0) =>
                {
                    return Err(err("a Laplace scale is not finite and > 0".into()));
                }
                (LogScaleLayout::Corners24, Some(_)) => {}
                (_, _) if corner_fields => {
                    return Err(err(format!(
                        "corner uncertainty fields, but the sidecar's log_scales is {}",
                        layout.name()
                    )));
                }
                _ => {}
            }
        }
        Ok(())
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::recovery::{self, MidpointRule};

    fn header(layout: LogScaleLayout, detections: Vec<SidecarDetection>) -> Sidecar {
        Sidecar {
            version: SIDECAR_VERSION,
            frame: "000001".into(),
            velodyne: "training/velodyne/000001.bin".into(),
            calib: "training/calib/000001.txt".into(),
            image_size: [1242.0, 375.0],
            model: SidecarModel {
                source: "<embedded models/lite8k-roof5>".into(),
                config: "lite8k-roisize".into(),
                loss: Some("corner-laplace".into()),
                sha256: GraphHashes {
                    rpn: "ab".into(),
                    rcnn: "cd".into(),
                },
                digest: None,
                code: None,
            },
            score_threshold: 0.3,
            log_scales: layout,
            conventions: Conventions::default(),
            calibration: None,
            detections,
        }
    }

    /// serde_json's default float parser may be 1 ulp off (no `float_roundtrip`): compare
    /// two sidecars as JSON trees, numbers within 1e-12 relative.
    fn assert_same(a: &Sidecar, b: &Sidecar) {
        fn walk(a: &serde_json::Value, b: &serde_json::Value, at: &str) {
            use serde_json::Value as V;
            match (a, b) {
                (V::Number(x), V::Number(y)) => {
                    let (x, y) = (x.as_f64().unwrap(), y.as_f64().unwrap());
                    assert!(
                        (x - y).abs() <= 1e-12 * x.abs().max(1.0),
                        "{at}: {x} vs {y}"
                    );
                }
                (V::Array(x), V::Array(y)) => {
                    assert_eq!(x.len(), y.len(), "{at}");
                    for (i, (p, q)) in x.iter().zip(y).enumerate() {
                        walk(p, q, &format!("{at}[{i}]"));
                    }
                }
                (V::Object(x), V::Object(y)) => {
                    assert_eq!(
                        x.keys().collect::<Vec<_>>(),
                        y.keys().collect::<Vec<_>>(),
                        "{at}"
                    );
                    for (k, p) in x {
                        walk(p, &y[k], &format!("{at}.{k}"));
                    }
                }
                _ => assert_eq!(a, b, "{at}"),
            }
        }
        walk(
            &serde_json::to_value(a).unwrap(),
            &serde_json::to_value(b).unwrap(),
            "",
        );
    }

    fn car() -> Box3 {
        Box3::from_kitti(1.5, 1.6, 3.9, 1.0, 1.6, 20.0, 0.2)
    }

    fn with_scales() -> SidecarDetection {
        let b = car();
        let mut scales: CornerScales = [[0.1f64; 3]; 8];
        scales[7] = [0.2; 3];
        let ls: Vec<f32> = scales.iter().flatten().map(|s| s.ln() as f32).collect();
        let p = recovery::pairs(&b, &scales, MidpointRule::Correct).unwrap();
        let w = recovery::wls(&b, &scales).unwrap();
        SidecarDetection::new("Car", 0.9, b, Some([1.0, 2.0, 3.0, 4.0])).with_corner_scales(
            &ls,
            scales,
            Some(&p),
            Some(&w),
        )
    }

    #[test]
    fn round_trips_through_json() {
        let p = Path::new("a.json");
        for s in [
            header(LogScaleLayout::Corners24, vec![with_scales()]),
            header(
                LogScaleLayout::Untrained,
                vec![SidecarDetection::new("Car", 0.5, car(), None)],
            ),
        ] {
            let text = s.to_json(p).unwrap();
            assert_same(&Sidecar::parse(&text, p).unwrap(), &s);
        }
        let s = header(
            LogScaleLayout::Untrained,
            vec![SidecarDetection::new("Car", 0.5, car(), None)],
        );
        let text = s.to_json(p).unwrap();
        assert!(text.contains("\"log_scales\": \"untrained\""), "{text}");
        assert!(!text.contains("scales\": ["), "{text}");
    }

    #[test]
    fn reads_version_less_files_as_version_1() {
        let mut v: serde_json::Value =
            serde_json::to_value(header(LogScaleLayout::Corners24, vec![with_scales()])).unwrap();
        let o = v.as_object_mut().unwrap();
        o.remove("version");
        o.remove("log_scales");
        // Version 1 wrote null for a failed recovery.
        o["detections"][0]["wls_covariance"] = serde_json::Value::Null;
        let s = Sidecar::parse(&v.to_string(), Path::new("old.json")).unwrap();
        assert_eq!(s.version, SIDECAR_VERSION);
        assert_eq!(s.log_scales, LogScaleLayout::Corners24);
        assert_eq!(s.detections[0].scales.unwrap()[7], [0.2; 3]);
        assert_eq!(s.detections[0].wls_covariance, None);
    }

    #[test]
    fn the_bundle_digest_round_trips_and_older_files_have_none() {
        let mut s = header(LogScaleLayout::Corners24, vec![with_scales()]);
        let d = BundleDigest {
            bundle: "ab".repeat(32),
            raw: "cd".repeat(32),
        };
        s.model.digest = Some(d.clone());
        s.model.code = Some("0123456789abcdef".into());
        let p = Path::new("a.json");
        let back = Sidecar::parse(&s.to_json(p).unwrap(), p).unwrap();
        assert_eq!(back.model, s.model);
        assert_eq!(back.model.written_by(&d, DigestLevel::Bundle), Some(true));
        let other = BundleDigest {
            bundle: "ef".repeat(32),
            raw: d.raw.clone(),
        };
        assert_eq!(
            back.model.written_by(&other, DigestLevel::Bundle),
            Some(false)
        );
        assert_eq!(back.model.written_by(&other, DigestLevel::Raw), Some(true));
        // A file written before digests: read, but no writer can be told.
        let old = header(LogScaleLayout::Corners24, vec![with_scales()]);
        let text = old.to_json(p).unwrap();
        assert!(!text.contains("digest"));
        let back = Sidecar::parse(&text, p).unwrap();
        assert_eq!(back.model.written_by(&d, DigestLevel::Bundle), None);
    }

    #[test]
    fn refuses_other_versions_and_bad_content_naming_the_file() {
        let p = Path::new("dir/b.json");
        let good = header(LogScaleLayout::Corners24, vec![with_scales()]);
        let mut v = serde_json::to_value(&good).unwrap();
        v["version"] = 3.into();
        let e = Sidecar::parse(&v.to_string(), p).unwrap_err().to_string();
        assert!(e.contains("version 3") && e.ends_with("dir/b.json"), "{e}");
        let e = Sidecar::parse("{", p).unwrap_err().to_string();
        assert!(e.ends_with("dir/b.json"), "{e}");
        let mut bad = good.clone();
        bad.detections[0].scales.as_mut().unwrap()[2][1] = 0.0;
        let e = Sidecar::parse(&bad.to_json(p).unwrap(), p)
            .unwrap_err()
            .to_string();
        assert!(e.contains("detection 0") && e.contains("scale"), "{e}");
        let mut bad = good.clone();
        bad.detections[0].box3.h = -1.5;
        assert!(Sidecar::parse(&bad.to_json(p).unwrap(), p).is_err());
        let mut bad = good.clone();
        bad.log_scales = LogScaleLayout::Untrained;
        let e = Sidecar::parse(&bad.to_json(p).unwrap(), p)
            .unwrap_err()
            .to_string();
        assert!(e.contains("untrained"), "{e}");
        let mut bad = good;
        bad.detections[0].log_scales.as_mut().unwrap().pop();
        let e = Sidecar::parse(&bad.to_json(p).unwrap(), p)
            .unwrap_err()
            .to_string();
        assert!(e.contains("23 log scales"), "{e}");
        let mut v =
            serde_json::to_value(header(LogScaleLayout::Corners24, vec![with_scales()])).unwrap();
        v.as_object_mut().unwrap().remove("frame");
        let e = Sidecar::parse(&v.to_string(), p).unwrap_err().to_string();
        assert!(e.contains("frame"), "{e}");
    }

    #[test]
    fn box7_keeps_seven_log_scales_and_no_corner_field() {
        let mut d = SidecarDetection::new("Car", 0.7, car(), None);
        d.log_scales = Some(vec![0.1; 7]);
        let s = header(LogScaleLayout::Box7, vec![d]);
        let p = Path::new("c.json");
        assert_same(&Sidecar::parse(&s.to_json(p).unwrap(), p).unwrap(), &s);
    }
}
