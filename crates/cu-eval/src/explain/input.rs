//! Reading one frame's inputs: KITTI labels, the velodyne scan in the camera rect frame, and
//! the detection sidecar that `cu detect` writes (`crates/cu-infer/src/files.rs`, `sidecar`).
//!
//! Only this module and [`super::run`] touch files; the statistics are pure.

use super::error::{ExplainError, Result};
use cu_core::kitti::{self, Object, ObjectType};
use cu_core::recovery::ParamVariances;
use cu_core::{Box3, Calib, CornerScales, Vec3};
use serde::Deserialize;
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
    /// The scan's points in the camera rect frame, metres.
    pub points: Vec<Vec3>,
}

#[derive(Deserialize)]
struct RawSidecar {
    detections: Vec<RawDet>,
}

/// The seven box parameters by name, as the sidecar writes both the box and its `pairs`
/// variances.
#[derive(Deserialize)]
struct RawSeven {
    x: f64,
    y: f64,
    z: f64,
    h: f64,
    w: f64,
    l: f64,
    ry: f64,
}

#[derive(Deserialize)]
struct RawDet {
    class: String,
    score: f64,
    #[serde(rename = "box")]
    box3: RawSeven,
    scales: [[f64; 3]; 8],
    #[serde(default)]
    pairs_variances: Option<RawSeven>,
    #[serde(default)]
    wls_covariance: Option<[[f64; 7]; 7]>,
}

/// Parses a sidecar's text. `path` names it in errors.
///
/// # Errors
/// [`ExplainError::Sidecar`] for invalid JSON, a missing field, a non-finite number, an
/// invalid box (a dimension `<= 0`) or a scale that is not `> 0`.
pub fn parse_sidecar(text: &str, path: &Path) -> Result<Vec<DetInput>> {
    let err = |msg: String| ExplainError::Sidecar {
        path: path.to_path_buf(),
        msg,
    };
    let raw: RawSidecar =
        serde_json::from_str(text).map_err(|e| err(format!("not a cu detect sidecar ({e})")))?;
    raw.detections
        .into_iter()
        .enumerate()
        .map(|(index, d)| {
            let b = d.box3;
            let box3 = Box3::from_kitti(b.h, b.w, b.l, b.x, b.y, b.z, b.ry);
            if !box3.is_valid() {
                return Err(err(format!("detection {index}: invalid box {box3:?}")));
            }
            if !d.score.is_finite() {
                return Err(err(format!("detection {index}: non-finite score")));
            }
            if d.scales
                .iter()
                .flatten()
                .any(|s| !s.is_finite() || *s <= 0.0)
            {
                return Err(err(format!(
                    "detection {index}: a Laplace scale is not finite and > 0"
                )));
            }
            let pairs = d.pairs_variances.map(|p| {
                ParamVariances {
                    x: p.x,
                    y: p.y,
                    z: p.z,
                    h: p.h,
                    w: p.w,
                    l: p.l,
                    ry: p.ry,
                }
                .to_array()
            });
            Ok(DetInput {
                index,
                kind: ObjectType::parse(&d.class),
                score: d.score,
                box3,
                scales: d.scales,
                pairs,
                wls: d.wls_covariance,
            })
        })
        .collect()
}

/// Reads a sidecar; `Ok(None)` when the file does not exist.
///
/// # Errors
/// An unreadable or malformed sidecar ([`parse_sidecar`]).
pub fn read_sidecar(path: &Path) -> Result<Option<Vec<DetInput>>> {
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
        let t = root.join("training");
        Self {
            label: t.join("label_2").join(format!("{id}.txt")),
            calib: t.join("calib").join(format!("{id}.txt")),
            velodyne: t.join("velodyne").join(format!("{id}.bin")),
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
    let dets = side.unwrap_or_default();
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
        points,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const ONE: &str = r#"{"frame": "000001", "detections": [{"class": "Car", "score": 0.9,
        "box": {"x": 1.0, "y": 1.6, "z": 20.0, "h": 1.5, "w": 1.6, "l": 3.9, "ry": 0.2},
        "corners": [], "log_scales": [],
        "scales": [[0.1,0.1,0.1],[0.1,0.1,0.1],[0.1,0.1,0.1],[0.1,0.1,0.1],
                   [0.1,0.1,0.1],[0.1,0.1,0.1],[0.1,0.1,0.1],[0.2,0.2,0.2]],
        "pairs_variances": {"x": 1, "y": 2, "z": 3, "h": 4, "w": 5, "l": 6, "ry": 7, "y_center": 8},
        "wls_covariance": null}]}"#;

    #[test]
    fn parses_the_cu_detect_sidecar() {
        let d = parse_sidecar(ONE, Path::new("a.json")).unwrap();
        assert_eq!(d.len(), 1);
        assert_eq!(d[0].kind, ObjectType::Car);
        assert_eq!(d[0].scales[7], [0.2; 3]);
        assert_eq!(d[0].pairs, Some([1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0]));
        assert_eq!(d[0].wls, None);
        assert_eq!(d[0].box3.z, 20.0);
    }

    #[test]
    fn bad_sidecars_name_the_file() {
        let e = parse_sidecar("{", Path::new("dir/b.json")).unwrap_err();
        assert!(e.to_string().ends_with("dir/b.json"), "{e}");
        let bad = ONE.replace("[0.2,0.2,0.2]", "[0.2,0.0,0.2]");
        let e = parse_sidecar(&bad, Path::new("c.json")).unwrap_err();
        assert!(e.to_string().contains("scale"), "{e}");
        let bad = ONE.replace("\"h\": 1.5", "\"h\": -1.5");
        assert!(parse_sidecar(&bad, Path::new("c.json")).is_err());
        assert!(matches!(
            read_sidecar(Path::new("/nonexistent/x.json")),
            Ok(None)
        ));
    }
}
