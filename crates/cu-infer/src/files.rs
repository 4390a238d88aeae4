//! Frames on disk: where a scan's calibration and image are, reading a scan, writing its
//! KITTI result file and JSON sidecar (atomically), and running many frames in parallel.

use crate::detector::{Detector, FrameOutput, Scan, StageTimes};
use crate::error::{InferError, Result};
use crate::post::Detection;
use crate::pre;
use cu_core::Calib;
use cu_core::calib::Rect;
use cu_core::kitti::{self, Object, ObjectType};
use cu_core::layout::{self, frame_id};
use cu_core::sidecar::{
    self, CalibratedVariances, Conventions, GraphHashes, LogScaleLayout, Sidecar,
    SidecarCalibration, SidecarDetection, SidecarModel,
};
use rayon::prelude::*;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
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
    /// `.../velodyne/<id>.bin` -> `.../calib/<id>.txt` ([`layout::calib_beside`]).
    Beside,
    /// One file for every scan.
    File(PathBuf),
    /// `<dir>/<id>.txt`.
    Dir(PathBuf),
}

impl CalibSource {
    /// The source a user's `--calib` names: none, calibs beside the scans; a directory of
    /// `<id>.txt`; or one file for all scans.
    ///
    /// # Errors
    /// [`InferError::InvalidOption`] if the path is neither a file nor a directory.
    pub fn from_flag(path: Option<&Path>) -> Result<Self> {
        match path {
            None => Ok(Self::Beside),
            Some(p) if p.is_dir() => Ok(Self::Dir(p.to_path_buf())),
            Some(p) if p.is_file() => Ok(Self::File(p.to_path_buf())),
            Some(p) => Err(InferError::InvalidOption {
                option: "--calib",
                msg: format!("names neither a file nor a directory: {}", p.display()),
            }),
        }
    }

    /// The calib file of a scan.
    pub fn calib_for(&self, velodyne: &Path) -> PathBuf {
        match self {
            Self::File(f) => f.clone(),
            Self::Dir(d) => d.join(format!("{}.txt", frame_id(velodyne))),
            Self::Beside => layout::calib_beside(velodyne),
        }
    }
}

/// Reads a scan, its calib, and the size of its image when there is one (else `default_size`).
///
/// # Errors
/// A missing or malformed scan (size not a multiple of 16, non-finite value) or calib.
pub fn read_scan(job: &FrameJob, default_size: (f64, f64)) -> Result<Scan> {
    let points = kitti::read_velodyne(&job.velodyne)?;
    scan_with_points(job, points, default_size)
}

/// [`read_scan`] of a scan whose bytes were read elsewhere (a `.bin` file's contents, by a
/// distributed reader, say): the points are decoded from `bytes`, the calib and the image
/// size read as for `job.velodyne`, which names the frame in errors.
///
/// # Errors
/// Malformed bytes (size not a multiple of 16, non-finite value), a missing or malformed
/// calib.
pub fn scan_from_bytes(job: &FrameJob, bytes: &[u8], default_size: (f64, f64)) -> Result<Scan> {
    let points = kitti::parse_velodyne(bytes, &job.velodyne)?;
    scan_with_points(job, points, default_size)
}

/// The scan of `job` with its points given: its calib, and the size of its image when there
/// is one beside the scan (else `default_size`).
///
/// # Errors
/// A missing or malformed calib, an image that is not a PNG.
pub fn scan_with_points(
    job: &FrameJob,
    points: Vec<kitti::VeloPoint>,
    default_size: (f64, f64),
) -> Result<Scan> {
    if !job.calib.is_file() {
        return Err(InferError::input(
            format!("no calib file for scan {}", job.velodyne.display()),
            &job.calib,
        ));
    }
    let calib = Calib::from_file(&job.calib)?;
    let img = layout::image_beside(&job.velodyne);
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

/// The sidecar of a frame ([`cu_core::sidecar`], the one definition): per detection the box,
/// score, 2D box, corners (cu-core's order) and what the bundle's log scales give: for
/// `corners24` the log scales, scales `b`, corner variances `2 b^2`, `pairs` variances and
/// the `wls` covariance, and with a calibrated bundle the calibrated values (`calibrated`,
/// [`cu_core::uncertainty_maps::CalibrationSection::apply`]) and a top-level `calibration` saying
/// what was applied (or that nothing was); for `box7` the 7 raw log scales; for `untrained`
/// nothing.
pub fn sidecar(
    id: &str,
    job: &FrameJob,
    det: &Detector,
    dets: &[Detection],
    image_size: (f64, f64),
) -> Sidecar {
    let b = det.bundle();
    let layout = b.log_scales();
    let cal = b.calibration();
    let detections = dets
        .iter()
        .map(|d| {
            let bbox = d.bbox.map(|r: Rect| [r.x1, r.y1, r.x2, r.y2]);
            let out = SidecarDetection::new(d.class.clone(), d.score, d.box3, bbox);
            match (layout, d.scales) {
                (LogScaleLayout::Corners24, Some(scales)) => {
                    let mut o = out.with_corner_scales(
                        &d.log_scales,
                        scales,
                        d.pairs.as_ref(),
                        d.wls.as_ref(),
                    );
                    // A box whose recovery fails (a singular fit) keeps its raw values only,
                    // as its `pairs` / `wls` fields do.
                    o.calibrated = cal.and_then(|c| {
                        c.apply(&d.box3, &scales)
                            .ok()
                            .map(|cb| CalibratedVariances::new(c.method, &cb))
                    });
                    o
                }
                (LogScaleLayout::Box7, _) => SidecarDetection {
                    log_scales: Some(d.log_scales[..7].to_vec()),
                    ..out
                },
                _ => out,
            }
        })
        .collect();
    Sidecar {
        version: sidecar::SIDECAR_VERSION,
        frame: id.to_string(),
        velodyne: job.velodyne.clone(),
        calib: job.calib.clone(),
        image_size: [image_size.0, image_size.1],
        model: SidecarModel {
            source: b.source.clone(),
            config: b.model.config_name.clone(),
            loss: b.model.loss.clone(),
            sha256: GraphHashes {
                rpn: b.model.sha256.rpn.clone(),
                rcnn: b.model.sha256.rcnn.clone(),
            },
            digest: Some(b.digest.clone()),
            code: Some(crate::CODE_IDENTITY.to_string()),
        },
        score_threshold: det.score_threshold(),
        log_scales: layout,
        conventions: Conventions::default(),
        calibration: match (layout, cal) {
            (LogScaleLayout::Corners24, Some(c)) => Some(SidecarCalibration {
                applied: true,
                note: format!(
                    "calibrated: {}; each detection's `calibrated` holds the calibrated values, \
                     its other uncertainty fields the raw ones",
                    c.describe()
                ),
            }),
            (LogScaleLayout::Corners24, None) => Some(SidecarCalibration::none()),
            _ => None,
        },
        detections,
    }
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

/// The totals of a run's [`FrameReport`]s.
#[derive(Debug, Clone, Default)]
pub struct RunSummary {
    /// Frames written.
    pub ok: usize,
    /// Frames that failed.
    pub failed: usize,
    /// Detections written, over all frames.
    pub boxes: usize,
    /// Stage times summed over the frames written.
    pub times: StageTimes,
}

impl RunSummary {
    /// Sums `reports`.
    pub fn of(reports: &[FrameReport]) -> Self {
        let mut s = Self::default();
        for r in reports {
            match &r.result {
                Ok(d) => {
                    s.ok += 1;
                    s.boxes += d.detections;
                    s.times.add(&d.times);
                }
                Err(_) => s.failed += 1,
            }
        }
        s
    }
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
    let mut done = write_frame(det, job, &scan, out)?;
    done.times.read = read;
    Ok(done)
}

/// One frame's outputs as `cu detect` writes them, before they are written.
#[derive(Debug, Clone)]
pub struct FrameFiles {
    /// Frame id (the scan's file stem).
    pub id: String,
    /// The sidecar ([`sidecar()`]).
    pub sidecar: Sidecar,
    /// The KITTI result objects ([`kitti_objects`]).
    pub objects: Vec<Object>,
    /// Stage times of the detection (read and write are the caller's).
    pub times: StageTimes,
}

impl FrameFiles {
    /// The KITTI result file's text ([`kitti::format_objects`]).
    pub fn kitti_text(&self) -> String {
        kitti::format_objects(&self.objects)
    }
}

/// Detects a scan of `job` and builds what `cu detect` writes for it: the sidecar (naming
/// `job`'s files) and the KITTI result objects.
///
/// # Errors
/// Detection errors, naming the scan.
pub fn detect_frame(det: &Detector, job: &FrameJob, scan: &Scan) -> Result<FrameFiles> {
    let fo = det.detect(scan)?;
    Ok(frame_files(det, job, scan, fo))
}

fn frame_files(det: &Detector, job: &FrameJob, scan: &Scan, fo: FrameOutput) -> FrameFiles {
    let id = frame_id(&job.velodyne);
    let objects = kitti_objects(&fo.detections);
    let sidecar = sidecar(&id, job, det, &fo.detections, scan.image_size);
    FrameFiles {
        id,
        sidecar,
        objects,
        times: fo.times,
    }
}

/// Detects a scan of `job` that is already read ([`read_scan`], [`scan_from_bytes`]) and
/// writes `<out>/<id>.txt` and `<out>/<id>.json`, each atomically (the sidecar first), as
/// [`run_frame`] does; the read time is the caller's.
///
/// # Errors
/// Detection or writing errors, naming the file.
pub fn write_frame(det: &Detector, job: &FrameJob, scan: &Scan, out: &Path) -> Result<FrameDone> {
    let fo = det.detect(scan)?;
    let t1 = Instant::now();
    let f = frame_files(det, job, scan, fo);
    let kitti_path = out.join(format!("{}.txt", f.id));
    let json_path = out.join(format!("{}.json", f.id));
    let text = f.sidecar.to_json(&json_path)?;
    kitti::write_atomic(&json_path, text.as_bytes())?;
    kitti::write_atomic(&kitti_path, f.kitti_text().as_bytes())?;
    let mut times = f.times;
    times.write = t1.elapsed();
    Ok(FrameDone {
        detections: f.sidecar.detections.len(),
        kitti_lines: f.objects.len(),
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
    run_frames_until(det, jobs, out, threads, &AtomicBool::new(false), on_done)
}

/// [`run_frames`], stopping early once `stop` is set (by a signal handler, say): no frame is
/// started after that, the frames under way finish and are written whole (each file is
/// written atomically, so none is partial and no temporary file is left). Reports are in
/// job order and cover only the frames that ran.
///
/// # Errors
/// Only if the output directory cannot be created or the thread pool cannot start.
pub fn run_frames_until(
    det: &Detector,
    jobs: &[FrameJob],
    out: &Path,
    threads: usize,
    stop: &AtomicBool,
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
            .filter_map(|job| {
                if stop.load(Ordering::SeqCst) {
                    return None;
                }
                let r = FrameReport {
                    id: frame_id(&job.velodyne),
                    job: job.clone(),
                    result: run_frame(det, job, out),
                };
                on_done(&r);
                Some(r)
            })
            .collect()
    }))
}
