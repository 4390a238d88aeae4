//! Reading one frame's inputs: KITTI labels, the velodyne scan in the camera rect frame, and
//! the detection sidecar that `cu detect` writes ([`cu_core::sidecar`]).
//!
//! Only this module and [`super::run`] touch files; the statistics are pure.

use super::error::{ExplainError, Result};
use cu_core::kitti::{self, Object, ObjectType};
use cu_core::sidecar::{LogScaleLayout, Sidecar, SidecarModel};
use cu_core::{Box3, Calib, CoreError, CornerScales, Vec3};
use std::path::{Path, PathBuf};

/// One detection of a sidecar.
#[derive(Debug, Clone, PartialEq)]
pub struct DetInput {
    /// Position in the sidecar's `detections` array (0-based).
    pub index: usize,
    /// Class name as written (`Car`, ...).
    pub kind: ObjectType,
    /// Detection score.
    pub score: f64,
    /// The predicted box (camera rect, KITTI convention).
    pub box3: Box3,
    /// The 24 Laplace scales `b`, metres, finite and `> 0` (checked on reading).
    pub scales: CornerScales,
    /// The `pairs` variances of the 7 parameters (order x y z h w l ry), if the sidecar has
    /// them.
    pub pairs: Option<[f64; 7]>,
    /// The `wls` 7x7 covariance (same order), if the sidecar has it.
    pub wls: Option<[[f64; 7]; 7]>,
    /// The calibrated values, if the sidecar has them (a calibrated bundle).
    pub calibrated: Option<super::stats::Calibrated>,
}

/// Everything `cu explain` needs of one frame.
#[derive(Debug, Clone, Default)]
pub struct FrameInput {
    /// Frame id.
    pub id: String,
    /// Ground truth in file order (DontCare included).
    pub gt: Vec<Object>,
    /// Detections; empty when the frame has no sidecar.
    pub dets: Vec<DetInput>,
    /// Whether the sidecar existed.
    pub has_sidecar: bool,
    /// The bundle that wrote the sidecar (`None`: no sidecar).
    pub model: Option<SidecarModel>,
    /// The scan's points in the camera rect frame, metres.
    pub points: Vec<Vec3>,
}

/// A parsed sidecar: who wrote it and its detections.
#[derive(Debug, Clone, PartialEq)]
pub struct ParsedSidecar {
    /// The bundle that wrote it (its digests say which: [`SidecarModel::written_by`]).
    pub model: SidecarModel,
    /// Its detections, in file order.
    pub dets: Vec<DetInput>,
}

/// Parses a sidecar's text ([`Sidecar::parse`], the one definition). `path` names it in
/// errors.
///
/// # Errors
/// [`ExplainError::Sidecar`] for anything [`Sidecar::parse`] refuses (invalid JSON, another
/// version, a missing field, a non-finite number, an invalid box, a scale that is not
/// `> 0`), and for a sidecar without corner scales (a model whose scale head was not trained
/// for corners: `cu explain` analyses corner uncertainty).
pub fn parse_sidecar(text: &str, path: &Path) -> Result<ParsedSidecar> {
    let err = |msg: String| ExplainError::Sidecar {
        path: path.to_path_buf(),
        msg,
    };
    let side = Sidecar::parse(text, path).map_err(|e| match e {
        CoreError::Format { msg, .. } => err(msg),
        other => ExplainError::Core(other),
    })?;
    if side.log_scales != LogScaleLayout::Corners24 {
        return Err(err(format!(
            "no corner uncertainty to explain: the model ({}, loss {}) has log_scales {}; cu explain needs a corners24 model (loss corner-laplace)",
            side.model.config,
            side.model.loss.as_deref().unwrap_or("none"),
            side.log_scales.name()
        )));
    }
    let dets = side
        .detections
        .into_iter()
        .enumerate()
        .map(|(index, d)| {
            let scales = d
                .scales
                .ok_or_else(|| err(format!("detection {index}: no corner scales")))?;
            Ok(DetInput {
                index,
                kind: ObjectType::parse(&d.class),
                score: f64::from(d.score),
                box3: d.box3,
                scales,
                pairs: d.pairs_variances.map(|p| p.variances.to_array()),
                wls: d.wls_covariance,
                calibrated: d.calibrated.map(|c| super::stats::Calibrated {
                    method: c.method,
                    recovered: c.recovered_variances.to_array(),
                    variances: c.variances.to_array(),
                    scales: c.scales,
                }),
            })
        })
        .collect::<Result<Vec<_>>>()?;
    Ok(ParsedSidecar {
        model: side.model,
        dets,
    })
}

/// Reads a sidecar; `Ok(None)` when the file does not exist.
///
/// # Errors
/// An unreadable or malformed sidecar ([`parse_sidecar`]).
pub fn read_sidecar(path: &Path) -> Result<Option<ParsedSidecar>> {
    match std::fs::read_to_string(path) {
        Ok(text) => parse_sidecar(&text, path).map(Some),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(ExplainError::Io {
            op: "read",
            path: path.to_path_buf(),
            source: e,
        }),
    }
}

/// The files of one frame of a KITTI object root.
#[derive(Debug, Clone, PartialEq)]
pub struct FramePaths {
    /// `ROOT/training/label_2/<id>.txt`.
    pub label: PathBuf,
    /// `ROOT/training/calib/<id>.txt`.
    pub calib: PathBuf,
    /// `ROOT/training/velodyne/<id>.bin`.
    pub velodyne: PathBuf,
    /// `DET/<id>.json`.
    pub sidecar: PathBuf,
}

impl FramePaths {
    /// The paths of frame `id` under `root`, with its sidecar in `det_dir`.
    pub fn new(root: &Path, det_dir: &Path, id: &str) -> Self {
        let f = cu_core::KittiRoot::new(root).frame(id);
        Self {
            label: f.label,
            calib: f.calib,
            velodyne: f.velodyne,
            sidecar: det_dir.join(format!("{id}.json")),
        }
    }
}

/// Reads frame `id`: labels, calib, the scan (moved into the camera rect frame) and the
/// sidecar (absent: no detections). The scan is only read when the frame has detections or
/// `always_points` is set.
///
/// # Errors
/// A missing or malformed label, calib, scan or sidecar, naming the file.
pub fn load_frame(
    root: &Path,
    det_dir: &Path,
    id: &str,
    always_points: bool,
) -> Result<FrameInput> {
    let p = FramePaths::new(root, det_dir, id);
    let gt = kitti::read_objects(&p.label)?;
    let side = read_sidecar(&p.sidecar)?;
    let has_sidecar = side.is_some();
    let (model, dets) = match side {
        Some(s) => (Some(s.model), s.dets),
        None => (None, Vec::new()),
    };
    let points = if dets.is_empty() && !always_points {
        Vec::new()
    } else {
        let calib = Calib::from_file(&p.calib)?;
        kitti::read_velodyne(&p.velodyne)?
            .iter()
            .map(|q| {
                calib.velo_to_rect(&Vec3::new(
                    f64::from(q[0]),
                    f64::from(q[1]),
                    f64::from(q[2]),
                ))
            })
            .collect()
    };
    Ok(FrameInput {
        id: id.to_string(),
        gt,
        dets,
        has_sidecar,
        model,
        points,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use cu_core::sidecar::{Conventions, GraphHashes, SidecarDetection, SidecarModel};

    fn one() -> Sidecar {
        let b = Box3::from_kitti(1.5, 1.6, 3.9, 1.0, 1.6, 20.0, 0.2);
        let mut scales: CornerScales = [[0.1; 3]; 8];
        scales[7] = [0.2; 3];
        let ls: Vec<f32> = scales.iter().flatten().map(|s| s.ln() as f32).collect();
        let pairs = cu_core::recovery::pairs(&b, &scales, cu_core::recovery::MidpointRule::Correct)
            .unwrap();
        Sidecar {
            version: cu_core::sidecar::SIDECAR_VERSION,
            frame: "000001".into(),
            velodyne: "v/000001.bin".into(),
            calib: "c/000001.txt".into(),
            image_size: [1242.0, 375.0],
            model: SidecarModel {
                source: "m".into(),
                config: "lite".into(),
                loss: Some("corner-laplace".into()),
                sha256: GraphHashes {
                    rpn: "a".into(),
                    rcnn: "b".into(),
                },
                digest: None,
                code: None,
            },
            score_threshold: 0.3,
            log_scales: LogScaleLayout::Corners24,
            conventions: Conventions::default(),
            calibration: None,
            detections: vec![
                SidecarDetection::new("Car", 0.9, b, None).with_corner_scales(
                    &ls,
                    scales,
                    Some(&pairs),
                    None,
                ),
            ],
        }
    }

    #[test]
    fn parses_the_cu_detect_sidecar() {
        let s = one();
        let p = Path::new("a.json");
        let parsed = parse_sidecar(&s.to_json(p).unwrap(), p).unwrap();
        assert_eq!(parsed.model, s.model);
        let d = parsed.dets;
        assert_eq!(d.len(), 1);
        assert_eq!(d[0].kind, ObjectType::Car);
        assert_eq!(d[0].scales[7], [0.2; 3]);
        let want = s.detections[0]
            .pairs_variances
            .unwrap()
            .variances
            .to_array();
        // serde_json's float parsing may be 1 ulp off.
        for (a, b) in d[0].pairs.unwrap().iter().zip(want) {
            assert!((a - b).abs() <= 1e-15, "{a} vs {b}");
        }
        assert_eq!(d[0].wls, None);
        assert_eq!(d[0].box3.z, 20.0);
        assert!((d[0].score - 0.9).abs() < 1e-7);
    }

    #[test]
    fn bad_sidecars_name_the_file() {
        let e = parse_sidecar("{", Path::new("dir/b.json")).unwrap_err();
        assert!(e.to_string().ends_with("dir/b.json"), "{e}");
        let mut bad = one();
        bad.detections[0].scales.as_mut().unwrap()[7][1] = 0.0;
        let p = Path::new("c.json");
        let e = parse_sidecar(&bad.to_json(p).unwrap(), p).unwrap_err();
        assert!(e.to_string().contains("scale"), "{e}");
        let mut bad = one();
        bad.detections[0].box3.h = -1.5;
        assert!(parse_sidecar(&bad.to_json(p).unwrap(), p).is_err());
        assert!(matches!(
            read_sidecar(Path::new("/nonexistent/x.json")),
            Ok(None)
        ));
    }

    #[test]
    fn a_sidecar_without_corner_scales_is_refused_with_the_reason() {
        let mut s = one();
        s.log_scales = LogScaleLayout::Untrained;
        s.model.loss = Some("l1".into());
        s.detections = vec![SidecarDetection::new(
            "Car",
            0.9,
            s.detections[0].box3,
            None,
        )];
        let p = Path::new("d.json");
        let e = parse_sidecar(&s.to_json(p).unwrap(), p)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("untrained") && e.contains("l1") && e.ends_with("d.json"),
            "{e}"
        );
    }
}
