//! Detection runs as the `cu` commands start them: the bundle of `--model` or the one
//! embedded in the binary ([`load_bundle`]), a detector sized to the frames
//! ([`start_detector`]), the scans of `cu detect` into an output directory ([`detect_scans`],
//! refusing scans that would write the same files), and a split's frames into its detection
//! cache before `cu eval`, `cu explain` or `cu calibrate` ([`detect_split`], the cache
//! directory named by [`SplitDetection::cache_dir`]); and the fold bundles whose sidecars
//! `cu calibrate --det-bundles` accepts ([`fold_bundles`], [`cross_fit_note`]).
//!
//! Nothing here prints: the caller hears of the run as it goes through an [`Observer`] (the
//! model started, the frames to detect, each frame done) and gets the reports back, whose
//! `Display` impls are the summary lines `cu` prints.

use crate::Bundle;
use crate::cache;
use crate::detector::{Detector, DetectorOptions};
use crate::error::InferError;
use crate::files::{self, CalibSource, FrameJob, FrameReport, RunSummary};
use std::collections::HashMap;
use std::fmt;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

/// The source of the bundle shipped inside the binary: models/lite8k-roof5, the trained
/// `lite` network (corner-laplace on synthetic KITTI-layout data, its stage 2 fine-tuned 6 more
/// epochs on the simulator mixed with the 100 real KITTI train frames, the last 2 on frames whose
/// cars' roofs lie 0.05 m below the label's top) with an 8192-point budget, its uncertainty
/// calibrated on real frames (models/README.md, models/REAL-SCANS.md).
pub const EMBEDDED_NAME: &str = "<embedded models/lite8k-roof5>";
const EMBEDDED_JSON: &[u8] = include_bytes!("../../../models/lite8k-roof5/model.json");
const EMBEDDED_RPN: &[u8] = include_bytes!("../../../models/lite8k-roof5/rpn.onnx");
const EMBEDDED_RCNN: &[u8] = include_bytes!("../../../models/lite8k-roof5/rcnn.onnx");

/// Errors of a detection run.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// Loading the bundle, an option, creating the output directory, writing the cache
    /// manifest: cu-infer's own error.
    #[error(transparent)]
    Infer(#[from] InferError),
    /// The detector (its ONNX Runtime sessions) could not start.
    #[error("cannot start the detector")]
    Start(#[source] InferError),
    /// No detection cache was named and there is no default one.
    #[error(
        "neither XDG_CACHE_HOME nor HOME is set: name the detection cache with --det-cache DIR"
    )]
    NoCacheDir,
    /// Scans that would write the same output files (the id being the file stem).
    #[error(
        "{} scan(s) map to the output of another (results are named by the scan's file name); \
         detect them into separate --out directories: {}",
        clashes.len(),
        clashes.join("; ")
    )]
    SharedOutputs {
        /// Per clash, the two scans and the file they both write.
        clashes: Vec<String>,
    },
    /// A split's detection stopped on a signal.
    #[error(
        "detection interrupted; not going on (the frames detected are kept in {})",
        dir.display()
    )]
    Interrupted {
        /// The detection cache.
        dir: PathBuf,
    },
    /// Frames of a split failed (an analysis over missing detections would be wrong).
    #[error(
        "detection failed on {failed} of {frames} frames (see above); not going on: {}",
        dir.display()
    )]
    FramesFailed {
        /// Frames that failed.
        failed: usize,
        /// Frames of the split.
        frames: usize,
        /// The detection cache.
        dir: PathBuf,
    },
    /// A bundle of `--det-bundles` is not of `--model`'s config and classes.
    #[error(transparent)]
    OtherRecipe(Box<OtherRecipe>),
}

/// A fold bundle of another recipe than the bundle calibrated ([`fold_bundles`]).
#[derive(Debug, thiserror::Error)]
#[error(
    "--det-bundles {}: config {config:?} with classes {classes:?}, but --model {} has config \
     {model_config:?} with classes {model_classes:?}: out-of-fold detections fit the maps of the \
     same recipe only",
    dir.display(),
    model.display()
)]
pub struct OtherRecipe {
    /// The fold bundle.
    pub dir: PathBuf,
    /// Its config name.
    pub config: String,
    /// Its classes.
    pub classes: Vec<String>,
    /// The bundle calibrated.
    pub model: PathBuf,
    /// Its config name.
    pub model_config: String,
    /// Its classes.
    pub model_classes: Vec<String>,
}

/// What a run tells its caller as it goes (`cu` prints the model and draws a progress bar).
/// Every method does nothing by default; `()` is the observer that hears nothing.
pub trait Observer: Sync {
    /// The detector started: the bundle's [`Bundle::describe`] and its
    /// [`Bundle::uncertainty_note`].
    fn started(&self, _model: &str, _note: Option<&str>) {}
    /// Detection over `frames` frames begins (frames found up to date in a cache count too).
    fn detecting(&self, _frames: usize) {}
    /// A frame was detected (or failed).
    fn frame_done(&self, _report: &FrameReport) {}
}

impl Observer for () {}

/// The bundle of `dir` (`--model`), or the one embedded in the binary ([`EMBEDDED_NAME`]).
///
/// # Errors
/// The bundle's [`Bundle::load`] / [`Bundle::from_parts`] errors.
pub fn load_bundle(dir: Option<&Path>) -> Result<Bundle, InferError> {
    match dir {
        Some(d) => Bundle::load(d),
        None => Bundle::from_parts(
            PathBuf::from(EMBEDDED_NAME),
            EMBEDDED_JSON,
            EMBEDDED_RPN.to_vec(),
            EMBEDDED_RCNN.to_vec(),
        ),
    }
}

/// Starts the detector of `model` (or the embedded bundle) with the user's score threshold
/// and parallel frames ([`DetectorOptions::new`]), running at most `frames` frames at a time,
/// each with [`intra_threads`] threads; tells `obs` which model it is. Returns it with the
/// number of frames it runs at a time.
///
/// # Errors
/// An invalid option, a bundle that does not load, or sessions that do not start
/// ([`RunError::Start`]).
pub fn start_detector(
    model: Option<&Path>,
    score_threshold: Option<f64>,
    sessions: Option<usize>,
    frames: usize,
    obs: &dyn Observer,
) -> Result<(Detector, usize), RunError> {
    let mut opts = DetectorOptions::new(score_threshold, sessions)?;
    let bundle = load_bundle(model)?;
    let threads = opts.sessions.min(frames.max(1));
    opts.sessions = threads;
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    opts.intra_threads = intra_threads(cores, threads);
    let describe = bundle.describe();
    let note = bundle.uncertainty_note();
    let det = Detector::new(bundle, opts).map_err(RunError::Start)?;
    obs.started(&describe, note.as_deref());
    Ok((det, threads))
}

/// ONNX Runtime intra-op threads per session when `sessions` frames run at a time on `cores`
/// cores: the cores the frames leave free go to each frame's graphs (and its RPN index inputs),
/// so one scan, or `--jobs 1`, runs with every core (the bench's one-at-a-time mode) and a
/// directory of scans with one frame per core and one thread each.
///
/// ```
/// use cu_infer::run::intra_threads;
///
/// assert_eq!(intra_threads(2, 1), 2);
/// assert_eq!(intra_threads(2, 2), 1);
/// assert_eq!(intra_threads(16, 3), 5);
/// assert_eq!(intra_threads(1, 4), 1);
/// ```
pub fn intra_threads(cores: usize, sessions: usize) -> usize {
    (cores / sessions.max(1)).max(1)
}

/// What a run over frames gave. Its `Display` is the summary line (frames, boxes, time per
/// frame, where the results are).
#[derive(Debug)]
pub struct FramesRun {
    /// The output directory.
    pub out: PathBuf,
    /// One report per frame that ran, in job order.
    pub reports: Vec<FrameReport>,
    /// Their totals.
    pub summary: RunSummary,
    /// Frames run at a time.
    pub threads: usize,
    /// Wall time of the detection (not of starting the detector).
    pub wall: Duration,
}

fn ms(d: Duration, n: usize) -> f64 {
    d.as_secs_f64() * 1e3 / n.max(1) as f64
}

impl FramesRun {
    fn new(out: &Path, reports: Vec<FrameReport>, threads: usize, start: Instant) -> Self {
        Self {
            out: out.to_path_buf(),
            summary: RunSummary::of(&reports),
            reports,
            threads,
            wall: start.elapsed(),
        }
    }

    /// The frames that failed, with their errors, in job order.
    pub fn failures(&self) -> impl Iterator<Item = (&str, &InferError)> {
        self.reports
            .iter()
            .filter_map(|r| r.result.as_ref().err().map(|e| (r.id.as_str(), e)))
    }

    /// The time of each stage per frame written and its share of the work, and the share
    /// outside the ONNX graphs (`cu detect --timing`), one line each; empty when no frame was
    /// written.
    pub fn stage_table(&self) -> String {
        let s = &self.summary;
        if s.ok == 0 {
            return String::new();
        }
        let total = s.times.total().as_secs_f64().max(1e-12);
        let mut t = String::from("stage            ms/frame   share\n");
        for (name, d) in s.times.stages() {
            let share = 100.0 * d.as_secs_f64() / total;
            t.push_str(&format!("{name:<15} {:>9.2} {share:>6.1}%\n", ms(d, s.ok)));
        }
        let outside = 100.0 * (1.0 - s.times.graphs().as_secs_f64() / total);
        t.push_str(&format!(
            "outside the ONNX graphs: {outside:.1}% of the work\n"
        ));
        t
    }
}

impl fmt::Display for FramesRun {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let s = &self.summary;
        write!(
            f,
            "detected {} of {} frames ({} failed): {} boxes, {:.1} ms/frame ({:.1} ms/frame of \
             work, {} in parallel), results in {}",
            s.ok,
            self.reports.len(),
            s.failed,
            s.boxes,
            ms(self.wall, s.ok + s.failed),
            ms(s.times.total(), s.ok),
            self.threads,
            self.out.display()
        )
    }
}

/// The scans of `cu detect` and how to detect them.
#[derive(Debug, Clone, Copy)]
pub struct ScanDetection<'a> {
    /// The velodyne scans.
    pub scans: &'a [PathBuf],
    /// `--calib`: one file for every scan, a directory of `<id>.txt`, or `None` (the calib
    /// beside each scan, [`CalibSource::from_flag`]).
    pub calib: Option<&'a Path>,
    /// The bundle directory, or `None` for the embedded one.
    pub model: Option<&'a Path>,
    /// Keep detections with at least this score (default: the bundle's).
    pub score_threshold: Option<f64>,
    /// Frames in parallel (default: the number of cores).
    pub sessions: Option<usize>,
    /// The output directory: `<id>.txt` and `<id>.json` per scan.
    pub out: &'a Path,
}

impl ScanDetection<'_> {
    /// The frame jobs, after checking every option before any work: the score threshold and
    /// parallel frames, `--calib`, and that no two scans write the same files.
    ///
    /// # Errors
    /// [`InferError::InvalidOption`] or [`RunError::SharedOutputs`].
    pub fn jobs(&self) -> Result<Vec<FrameJob>, RunError> {
        DetectorOptions::new(self.score_threshold, self.sessions)?;
        let calib = CalibSource::from_flag(self.calib)?;
        refuse_shared_outputs(self.scans, self.out)?;
        Ok(self
            .scans
            .iter()
            .map(|v| FrameJob {
                velodyne: v.clone(),
                calib: calib.calib_for(v),
            })
            .collect())
    }
}

/// Refuses scans that would write the same output files (`<out>/<id>.txt`, `<id>.json`, the
/// id being the file stem): `a/000001.bin` and `b/000001.bin`, or one scan given twice. One
/// result would silently replace the other.
///
/// # Errors
/// [`RunError::SharedOutputs`], naming every clash.
pub fn refuse_shared_outputs(scans: &[PathBuf], out: &Path) -> Result<(), RunError> {
    let mut first: HashMap<String, &PathBuf> = HashMap::new();
    let mut clashes = Vec::new();
    for s in scans {
        let id = cu_core::layout::frame_id(s);
        match first.get(&id) {
            Some(prev) => clashes.push(format!(
                "{} and {} both write {}",
                prev.display(),
                s.display(),
                out.join(format!("{id}.txt")).display()
            )),
            None => {
                first.insert(id, s);
            }
        }
    }
    if clashes.is_empty() {
        Ok(())
    } else {
        Err(RunError::SharedOutputs { clashes })
    }
}

/// Runs `cu detect`: checks the options ([`ScanDetection::jobs`]), starts the detector and
/// detects every scan into `s.out`, stopping early once `stop` is set; a frame that fails
/// does not stop the others (it is in the reports).
///
/// # Errors
/// An invalid option, a bundle that does not load or start, an output directory that
/// cannot be created.
pub fn detect_scans(
    s: &ScanDetection<'_>,
    stop: &AtomicBool,
    obs: &dyn Observer,
) -> Result<FramesRun, RunError> {
    let jobs = s.jobs()?;
    let (det, threads) = start_detector(s.model, s.score_threshold, s.sessions, jobs.len(), obs)?;
    let start = Instant::now();
    obs.detecting(jobs.len());
    let reports = files::run_frames_until(&det, &jobs, s.out, threads, stop, &|r| {
        obs.frame_done(r);
    })?;
    Ok(FramesRun::new(s.out, reports, threads, start))
}

/// A split to detect on before `cu eval`, `cu explain` or `cu calibrate` (when they are given
/// no detections).
#[derive(Debug, Clone, Copy)]
pub struct SplitDetection<'a> {
    /// KITTI object root: scans in `training/velodyne`, calibs in `training/calib`.
    pub root: &'a Path,
    /// The split's id list (names the default cache directory).
    pub split_file: &'a Path,
    /// The split's frame ids.
    pub ids: &'a [String],
    /// The bundle directory, or `None` for the embedded one.
    pub model: Option<&'a Path>,
    /// The detection cache, or `None` for the default ([`SplitDetection::cache_dir`]).
    pub cache: Option<&'a Path>,
}

impl SplitDetection<'_> {
    /// The detection cache: [`SplitDetection::cache`], or [`cache::default_dir`] of the
    /// split (named by its id list's file stem, `split` if it has none) for `det`.
    ///
    /// # Errors
    /// [`RunError::NoCacheDir`] when none is named and neither `XDG_CACHE_HOME` nor `HOME` is
    /// set.
    pub fn cache_dir(&self, det: &Detector) -> Result<PathBuf, RunError> {
        if let Some(d) = self.cache {
            return Ok(d.to_path_buf());
        }
        let split = self
            .split_file
            .file_stem()
            .map_or_else(|| "split".to_string(), |n| n.to_string_lossy().into_owned());
        cache::default_dir(self.root, &split, det).ok_or(RunError::NoCacheDir)
    }
}

/// What [`detect_split`] did. Its `Display` is the cache line (frames up to date, frames
/// detected, and why the cached ones were not used).
#[derive(Debug)]
pub struct SplitRun {
    /// Frames of the split.
    pub frames: usize,
    /// Frames whose cached outputs were valid and kept.
    pub reused: usize,
    /// Why the cached outputs were not used ([`cache::CachedRun::stale_reason`]).
    pub stale_reason: Option<String>,
    /// The frames detected now (no report when every frame was up to date); its `out` is
    /// the cache directory.
    pub run: FramesRun,
}

impl SplitRun {
    /// The detection cache, if the analysis may go on: not when the run was `interrupted`
    /// or any frame failed.
    ///
    /// # Errors
    /// [`RunError::Interrupted`], [`RunError::FramesFailed`].
    pub fn into_dir(self, interrupted: bool) -> Result<PathBuf, RunError> {
        let dir = self.run.out;
        if interrupted {
            return Err(RunError::Interrupted { dir });
        }
        match self.run.summary.failed {
            0 => Ok(dir),
            failed => Err(RunError::FramesFailed {
                failed,
                frames: self.frames,
                dir,
            }),
        }
    }
}

impl fmt::Display for SplitRun {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let why = self
            .stale_reason
            .as_deref()
            .map_or_else(String::new, |r| format!(" ({r})"));
        write!(
            f,
            "detection cache {}: {} of {} frames up to date, {} detected{why}",
            self.run.out.display(),
            self.reused,
            self.frames,
            self.run.reports.len()
        )
    }
}

/// Brings the split's detection cache up to date: detects only the frames whose model or
/// inputs changed ([`cache::detect_cached`]), stopping early once `stop` is set. Whether the
/// analysis may go on is [`SplitRun::into_dir`].
///
/// # Errors
/// A bundle that does not load or start, no cache directory, or one that cannot be written.
pub fn detect_split(
    s: &SplitDetection<'_>,
    stop: &AtomicBool,
    obs: &dyn Observer,
) -> Result<SplitRun, RunError> {
    let root = cu_core::KittiRoot::new(s.root);
    let jobs: Vec<FrameJob> = s
        .ids
        .iter()
        .map(|id| FrameJob {
            velodyne: root.velodyne(id),
            calib: root.calib(id),
        })
        .collect();
    let (det, threads) = start_detector(s.model, None, None, jobs.len(), obs)?;
    let out = s.cache_dir(&det)?;
    let start = Instant::now();
    obs.detecting(jobs.len());
    let run = cache::detect_cached(&det, &jobs, &out, threads, stop, &|r| obs.frame_done(r))?;
    Ok(SplitRun {
        frames: jobs.len(),
        reused: run.reused,
        stale_reason: run.stale_reason,
        run: FramesRun::new(&out, run.reports, threads, start),
    })
}

/// The bundles of `cu calibrate --det-bundles` (cross-fitting: the out-of-fold sidecars of
/// the fold bundles of a cross-validation fit the maps of `model`, retrained on every frame),
/// loaded in order; each must have `model`'s config and classes.
///
/// # Errors
/// A bundle that does not load, or [`RunError::OtherRecipe`] for the first of another config
/// or other classes.
pub fn fold_bundles(
    model: &Bundle,
    model_dir: &Path,
    dirs: &[PathBuf],
) -> Result<Vec<Bundle>, RunError> {
    let mut folds = Vec::with_capacity(dirs.len());
    for dir in dirs {
        let b = Bundle::load(dir)?;
        let (m, o) = (&model.model, &b.model);
        if o.config_name != m.config_name || o.class_names != m.class_names {
            return Err(RunError::OtherRecipe(Box::new(OtherRecipe {
                dir: dir.clone(),
                config: o.config_name.clone(),
                classes: o.class_names.clone(),
                model: model_dir.to_path_buf(),
                model_config: m.config_name.clone(),
                model_classes: m.class_names.clone(),
            })));
        }
        folds.push(b);
    }
    Ok(folds)
}

/// What `cu calibrate` appends to the dataset's name when the maps of `model` are fitted on
/// the sidecars of fold bundles ([`fold_bundles`]): how many, their config and the first 12
/// digits of each one's raw digest. `None` without folds.
pub fn cross_fit_note(model: &Bundle, folds: &[Bundle]) -> Option<String> {
    if folds.is_empty() {
        return None;
    }
    let digests: Vec<&str> = folds
        .iter()
        .map(|f| f.digest.raw.get(..12).unwrap_or(&f.digest.raw))
        .collect();
    Some(format!(
        " (cross-fitted: the out-of-fold detections of {} other bundle{} of config {}, raw \
         digests {})",
        folds.len(),
        if folds.len() == 1 { "" } else { "s" },
        model.model.config_name,
        digests.join(", ")
    ))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn scans_of_one_id_are_refused_naming_each_clash() {
        let scans = [
            PathBuf::from("a/000001.bin"),
            PathBuf::from("b/000001.bin"),
            PathBuf::from("a/000002.bin"),
            PathBuf::from("a/000001.bin"),
        ];
        let e = refuse_shared_outputs(&scans, Path::new("out")).unwrap_err();
        assert_eq!(
            e.to_string(),
            "2 scan(s) map to the output of another (results are named by the scan's file \
             name); detect them into separate --out directories: a/000001.bin and \
             b/000001.bin both write out/000001.txt; a/000001.bin and a/000001.bin both write \
             out/000001.txt"
        );
        assert!(refuse_shared_outputs(&scans[1..3], Path::new("out")).is_ok());
    }

    #[test]
    fn the_embedded_bundle_loads() {
        let b = load_bundle(None).unwrap();
        assert_eq!(b.source, PathBuf::from(EMBEDDED_NAME));
    }

    fn run(out: &str, reports: Vec<FrameReport>) -> FramesRun {
        FramesRun::new(Path::new(out), reports, 1, Instant::now())
    }

    #[test]
    fn a_split_goes_on_only_when_every_frame_was_detected() {
        let up_to_date = SplitRun {
            frames: 3,
            reused: 3,
            stale_reason: None,
            run: run("/tmp/c", Vec::new()),
        };
        assert_eq!(
            up_to_date.to_string(),
            "detection cache /tmp/c: 3 of 3 frames up to date, 0 detected"
        );
        assert_eq!(up_to_date.run.stage_table(), "");
        assert_eq!(up_to_date.into_dir(false).unwrap(), PathBuf::from("/tmp/c"));
        let failed = FrameReport {
            id: "000002".into(),
            job: FrameJob {
                velodyne: "v/000002.bin".into(),
                calib: "c/000002.txt".into(),
            },
            result: Err(InferError::Input {
                msg: "no point".into(),
                path: "v/000002.bin".into(),
            }),
        };
        let split = SplitRun {
            frames: 3,
            reused: 2,
            stale_reason: Some("the model or its calibration changed".into()),
            run: run("/tmp/c", vec![failed]),
        };
        assert_eq!(
            split.to_string(),
            "detection cache /tmp/c: 2 of 3 frames up to date, 1 detected (the model or its \
             calibration changed)"
        );
        let f: Vec<String> = split
            .run
            .failures()
            .map(|(id, e)| format!("{id}: {e}"))
            .collect();
        assert_eq!(f, ["000002: no point: v/000002.bin"]);
        assert!(
            split
                .run
                .to_string()
                .starts_with("detected 0 of 1 frames (1 failed): 0 boxes")
        );
        assert_eq!(
            split.into_dir(false).unwrap_err().to_string(),
            "detection failed on 1 of 3 frames (see above); not going on: /tmp/c"
        );
        let stopped = SplitRun {
            frames: 3,
            reused: 0,
            stale_reason: None,
            run: run("/tmp/c", Vec::new()),
        };
        assert_eq!(
            stopped.into_dir(true).unwrap_err().to_string(),
            "detection interrupted; not going on (the frames detected are kept in /tmp/c)"
        );
    }
}
