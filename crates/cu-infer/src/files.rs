//! Frames on disk: where a scan's calibration and image are, reading a scan, writing its
//! KITTI result file and JSON sidecar (atomically), and running many frames in parallel.

use crate::detector::{Detector, Scan, StageTimes};
use crate::error::{InferError, Result};
use crate::post::Detection;
use crate::pre;
use cu_core::Calib;
use cu_core::calib::Rect;
use cu_core::kitti::{self, Object, ObjectType};
use rayon::prelude::*;
use serde_json::{Value, json};
use std::io::Read;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// One frame to detect.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameJob {
    /// The velodyne scan (`.bin`).
    pub velodyne: PathBuf,
    /// Its calibration file.
    pub calib: PathBuf,
}

/// Where a calib comes from.
#[derive(Debug, Clone, PartialEq)]
pub enum CalibSource {
    /// `.../velodyne/<id>.bin` -> `.../calib/<id>.txt`.
    Beside,
    /// One file for every scan.
    File(PathBuf),
    /// `<dir>/<id>.txt`.
    Dir(PathBuf),
}

fn stem(p: &Path) -> String {
    p.file_stem()
        .map_or_else(String::new, |s| s.to_string_lossy().into_owned())
}

/// The frame id of a scan: its file stem.
pub fn frame_id(velodyne: &Path) -> String {
    stem(velodyne)
}

impl CalibSource {
    /// The calib file of a scan.
    pub fn calib_for(&self, velodyne: &Path) -> PathBuf {
        let file = format!("{}.txt", stem(velodyne));
        match self {
            Self::File(f) => f.clone(),
            Self::Dir(d) => d.join(file),
            Self::Beside => {
                let dir = velodyne.parent().unwrap_or(Path::new("."));
                let up = dir.parent().unwrap_or(Path::new("."));
                up.join("calib").join(file)
            }
        }
    }
}

/// `.../velodyne/<id>.bin` -> `.../image_2/<id>.png`.
pub fn image_for(velodyne: &Path) -> PathBuf {
    let dir = velodyne.parent().unwrap_or(Path::new("."));
    let up = dir.parent().unwrap_or(Path::new("."));
    up.join("image_2").join(format!("{}.png", stem(velodyne)))
}

/// Reads a scan, its calib, and the size of its image when there is one (else `default_size`).
///
/// # Errors
/// A missing or malformed scan (size not a multiple of 16, non-finite value) or calib.
pub fn read_scan(job: &FrameJob, default_size: (f64, f64)) -> Result<Scan> {
    let points = kitti::read_velodyne(&job.velodyne)?;
    if !job.calib.is_file() {
        return Err(InferError::input(
            format!("no calib file for scan {}", job.velodyne.display()),
            &job.calib,
        ));
    }
    let calib = Calib::from_file(&job.calib)?;
    let img = image_for(&job.velodyne);
    let mut image_size = default_size;
    if let Ok(mut f) = std::fs::File::open(&img) {
        let mut head = [0u8; 24];
        if f.read_exact(&mut head).is_ok() {
            image_size = pre::png_size(&head).ok_or_else(|| {
                InferError::input("not a PNG (its size bounds the FOV crop)", &img)
            })?;
        }
    }
    Ok(Scan {
        points,
        calib,
        image_size,
        path: job.velodyne.clone(),
    })
}

/// The KITTI result objects (16 fields) of a frame's detections that have a 2D box.
pub fn kitti_objects(dets: &[Detection]) -> Vec<Object> {
    dets.iter()
        .filter_map(|d| {
            d.bbox.map(|bbox| Object {
                kind: ObjectType::parse(&d.class),
                truncated: -1.0,
                occluded: -1,
                alpha: d.box3.alpha(),
                bbox,
                box3: d.box3,
                score: Some(f64::from(d.score)),
            })
        })
        .collect()
}

fn rect_json(r: &Option<Rect>) -> Value {
    r.map_or(Value::Null, |r| json!([r.x1, r.y1, r.x2, r.y2]))
}

/// The JSON sidecar of a frame: per detection the box, score, 2D box, corners (cu-core's
/// order), log scales, scales `b`, corner variances `2 b^2`, `pairs` variances and the `wls`
/// covariance.
pub fn sidecar(
    id: &str,
    job: &FrameJob,
    det: &Detector,
    dets: &[Detection],
    image_size: (f64, f64),
) -> Value {
    let b = det.bundle();
    let items: Vec<Value> = dets
        .iter()
        .map(|d| {
            let x = &d.box3;
            let var: Vec<Vec<f64>> = d.scales.iter().map(|r| r.iter().map(|b| 2.0 * b * b).collect()).collect();
            let pairs = d.pairs.as_ref().map_or(Value::Null, |p| {
                let v = p.variances;
                json!({"x": v.x, "y": v.y, "z": v.z, "h": v.h, "w": v.w, "l": v.l, "ry": v.ry, "y_center": p.y_center})
            });
            let wls = d.wls.as_ref().map_or(Value::Null, |c| {
                let rows: Vec<Vec<f64>> = (0..7).map(|i| (0..7).map(|j| c[(i, j)]).collect()).collect();
                json!(rows)
            });
            json!({
                "class": d.class,
                "score": d.score,
                "box": {"x": x.x, "y": x.y, "z": x.z, "h": x.h, "w": x.w, "l": x.l, "ry": x.ry},
                "alpha": x.alpha(),
                "bbox": rect_json(&d.bbox),
                "corners": d.corners.iter().map(|c| [c.x, c.y, c.z]).collect::<Vec<_>>(),
                "log_scales": d.log_scales.to_vec(),
                "scales": d.scales,
                "corner_variances": var,
                "pairs_variances": pairs,
                "wls_covariance": wls,
            })
        })
        .collect();
    json!({
        "frame": id,
        "velodyne": job.velodyne,
        "calib": job.calib,
        "image_size": [image_size.0, image_size.1],
        "model": {"source": b.source, "config": b.model.config_name, "loss": b.model.loss,
                  "sha256": {"rpn.onnx": b.model.sha256.rpn, "rcnn.onnx": b.model.sha256.rcnn}},
        "score_threshold": det.score_threshold(),
        "conventions": {
            "frame": "camera rect (x right, y down, z forward), metres; box (x, y, z) is the bottom-face centre",
            "corner_order": "cu-core box3.rs: bottom 0-3, top 4-7 (k+4 above k); 0,1 at +l/2; 0,3 at +w/2",
            "log_scales": "s = ln b, index 3k+j: corner k, axis j = x, y, z; scales b = exp(clamp(s)), variance 2 b^2",
            "pairs_variances": "cu_core::recovery::pairs, midpoint rule (s_i^2 + s_j^2) / 4",
            "wls_covariance": "cu_core::recovery::wls: (J^T W J)^-1, W = diag(1 / (2 b^2)), order x y z h w l ry",
            "bbox": "x1 y1 x2 y2 px, corners projected with P2, clipped; null (and not in the KITTI file) if a corner is behind the camera"
        },
        "detections": items,
    })
}

/// What one frame gave.
#[derive(Debug)]
pub struct FrameReport {
    /// Frame id.
    pub id: String,
    /// The job.
    pub job: FrameJob,
    /// Boxes written (or the error).
    pub result: Result<FrameDone>,
}

/// A frame that was written.
#[derive(Debug, Clone)]
pub struct FrameDone {
    /// Detections in the sidecar.
    pub detections: usize,
    /// Lines of the KITTI file (detections with a 2D box).
    pub kitti_lines: usize,
    /// The KITTI result file.
    pub kitti: PathBuf,
    /// The JSON sidecar.
    pub json: PathBuf,
    /// Stage times.
    pub times: StageTimes,
}

/// Detects one frame and writes `<out>/<id>.txt` and `<out>/<id>.json`.
///
/// # Errors
/// Reading, detection or writing errors, naming the file.
pub fn run_frame(det: &Detector, job: &FrameJob, out: &Path) -> Result<FrameDone> {
    let t0 = Instant::now();
    let p = &det.config().points;
    let scan = read_scan(job, (p.image_size[0], p.image_size[1]))?;
    let read = t0.elapsed();
    let fo = det.detect(&scan)?;
    let t1 = Instant::now();
    let id = frame_id(&job.velodyne);
    let objs = kitti_objects(&fo.detections);
    let kitti_path = out.join(format!("{id}.txt"));
    let json_path = out.join(format!("{id}.json"));
    let side = sidecar(&id, job, det, &fo.detections, scan.image_size);
    let text = serde_json::to_string_pretty(&side).map_err(|e| InferError::Io {
        op: "encode",
        path: json_path.clone(),
        source: std::io::Error::other(e),
    })?;
    kitti::write_atomic(&json_path, text.as_bytes())?;
    kitti::write_atomic(&kitti_path, kitti::format_objects(&objs).as_bytes())?;
    let mut times = fo.times;
    times.read = read;
    times.write = t1.elapsed();
    Ok(FrameDone {
        detections: fo.detections.len(),
        kitti_lines: objs.len(),
        kitti: kitti_path,
        json: json_path,
        times,
    })
}

/// Runs every job, `threads` frames at a time (rayon), calling `on_done` after each; a
/// failing frame does not stop the others. Reports are in job order.
///
/// # Errors
/// Only if the output directory cannot be created or the thread pool cannot start.
pub fn run_frames(
    det: &Detector,
    jobs: &[FrameJob],
    out: &Path,
    threads: usize,
    on_done: &(dyn Fn(&FrameReport) + Sync),
) -> Result<Vec<FrameReport>> {
    std::fs::create_dir_all(out).map_err(|e| InferError::Io {
        op: "create directory",
        path: out.into(),
        source: e,
    })?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads.max(1))
        .build()
        .map_err(|e| InferError::Runtime {
            msg: format!("thread pool: {e}"),
            path: out.into(),
        })?;
    Ok(pool.install(|| {
        jobs.par_iter()
            .map(|job| {
                let r = FrameReport {
                    id: frame_id(&job.velodyne),
                    job: job.clone(),
                    result: run_frame(det, job, out),
                };
                on_done(&r);
                r
            })
            .collect()
    }))
}
