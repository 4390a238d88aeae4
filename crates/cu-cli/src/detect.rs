//! `cu detect`: flags -> bundle + frame jobs -> `cu_infer::files::run_frames_until` -> summary;
//! and the detection that `cu eval` / `cu explain` run first, through `cu_infer::cache`.

use crate::args::DetectArgs;
use crate::output::{errln, outln};
use crate::progress::bar;
use anyhow::{Context, Result, bail};
use cu_infer::files::{self, CalibSource, FrameJob, FrameReport};
use cu_infer::{Bundle, Detector, DetectorOptions, RunSummary, cache};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant};

/// The bundle shipped inside the binary: models/lite8k-longreal2, the trained `lite` network
/// (corner-laplace on synthetic KITTI-layout data, its stage 2 fine-tuned 6 more epochs on
/// today's simulator mixed with the 100 real KITTI train frames) with an 8192-point budget
/// (models/README.md).
const EMBEDDED_NAME: &str = "<embedded models/lite8k-longreal2>";
const EMBEDDED_JSON: &[u8] = include_bytes!("../../../models/lite8k-longreal2/model.json");
const EMBEDDED_RPN: &[u8] = include_bytes!("../../../models/lite8k-longreal2/rpn.onnx");
const EMBEDDED_RCNN: &[u8] = include_bytes!("../../../models/lite8k-longreal2/rcnn.onnx");

/// The bundle of `--model`, or the embedded one.
pub fn load_bundle(dir: Option<&Path>) -> Result<Bundle> {
    Ok(match dir {
        Some(d) => Bundle::load(d)?,
        None => Bundle::from_parts(
            PathBuf::from(EMBEDDED_NAME),
            EMBEDDED_JSON,
            EMBEDDED_RPN.to_vec(),
            EMBEDDED_RCNN.to_vec(),
        )?,
    })
}

/// The bundle as the analysis of `cu explain` and `cu calibrate` knows it.
pub fn bundle_ref(b: &Bundle) -> cu_eval::explain::origin::BundleRef {
    cu_eval::explain::origin::BundleRef {
        source: b.source.display().to_string(),
        digest: b.digest.clone(),
        calibration: b.model.calibration.clone(),
    }
}

fn ms(d: Duration, n: usize) -> f64 {
    d.as_secs_f64() * 1e3 / n.max(1) as f64
}

/// What a detection run gave.
pub struct DetectSummary {
    /// Frames that failed (each already reported on stderr).
    pub failed: usize,
}

/// How to run detection, validated.
pub struct DetectRun<'a> {
    /// The scans and their calibrations.
    pub jobs: &'a [FrameJob],
    /// `--model`, or the embedded bundle.
    pub model: Option<&'a Path>,
    /// `--score-threshold`.
    pub score_threshold: Option<f64>,
    /// `--jobs`.
    pub sessions: Option<usize>,
    /// `--out`.
    pub out: &'a Path,
    /// `--quiet`.
    pub quiet: bool,
    /// `--timing`.
    pub timing: bool,
}

/// Starts the detector of `model` (or the embedded bundle) and prints which model it is;
/// returns it with the number of frames it runs at a time.
fn start_detector(
    model: Option<&Path>,
    score_threshold: Option<f64>,
    sessions: Option<usize>,
    frames: usize,
) -> Result<(Detector, usize)> {
    let mut opts = DetectorOptions::new(score_threshold, sessions)?;
    let bundle = load_bundle(model)?;
    let threads = opts.sessions.min(frames.max(1));
    opts.sessions = threads;
    let describe = bundle.describe();
    let note = bundle.uncertainty_note();
    let det = Detector::new(bundle, opts).context("cannot start the detector")?;
    errln!("model: {describe}");
    if let Some(note) = note {
        errln!("cu: note: {note}");
    }
    Ok((det, threads))
}

/// Reports each failed frame once on stderr and prints the run's summary line (and the stage
/// times with `timing`).
fn print_reports(
    reports: &[FrameReport],
    wall: Duration,
    threads: usize,
    out: &Path,
    timing: bool,
) -> RunSummary {
    for r in reports {
        if let Err(e) = &r.result {
            errln!("cu: error: frame {}: {e}", r.id);
        }
    }
    let s = RunSummary::of(reports);
    outln!(
        "detected {} of {} frames ({} failed): {} boxes, {:.1} ms/frame ({:.1} ms/frame of work, {threads} in parallel), results in {}",
        s.ok,
        reports.len(),
        s.failed,
        s.boxes,
        ms(wall, s.ok + s.failed),
        ms(s.times.total(), s.ok),
        out.display()
    );
    if timing && s.ok > 0 {
        outln!("stage            ms/frame   share");
        let total = s.times.total().as_secs_f64().max(1e-12);
        for (name, d) in s.times.stages() {
            outln!(
                "{name:<15} {:>9.2} {:>6.1}%",
                ms(d, s.ok),
                100.0 * d.as_secs_f64() / total
            );
        }
        outln!(
            "outside the ONNX graphs: {:.1}% of the work",
            100.0 * (1.0 - s.times.graphs().as_secs_f64() / total)
        );
    }
    s
}

/// Runs detection over `run.jobs`, prints the summary (and the stage times with `timing`),
/// reports each failed frame once, and returns the counts.
pub fn detect_frames(run: &DetectRun<'_>) -> Result<DetectSummary> {
    let (det, threads) =
        start_detector(run.model, run.score_threshold, run.sessions, run.jobs.len())?;
    let start = Instant::now();
    let pb = bar(run.jobs.len(), "detect", run.quiet);
    let reports = files::run_frames_until(
        &det,
        run.jobs,
        run.out,
        threads,
        crate::interrupt::flag(),
        &|_| pb.inc(1),
    )?;
    pb.finish_and_clear();
    let s = print_reports(&reports, start.elapsed(), threads, run.out, run.timing);
    Ok(DetectSummary { failed: s.failed })
}

/// A split to detect on before `cu eval` or `cu explain` (when they get no detections).
pub struct SplitDetection<'a> {
    /// KITTI object root: scans in `training/velodyne`, calibs in `training/calib`.
    pub root: &'a Path,
    /// The split's id list (names the default cache directory).
    pub split_file: &'a Path,
    /// The split's frame ids.
    pub ids: &'a [String],
    /// `--model`.
    pub model: Option<&'a Path>,
    /// `--det-cache`, or `None` for the default ([`cache::default_dir`]).
    pub cache: Option<&'a Path>,
    /// `--quiet`.
    pub quiet: bool,
}

/// Brings the split's detection cache up to date (detecting only the frames whose model or
/// inputs changed, [`cache`]) and returns its directory. Fails if any frame failed: an
/// analysis over missing detections would be wrong without saying so.
pub fn detect_split(s: &SplitDetection<'_>) -> Result<PathBuf> {
    let root = cu_core::KittiRoot::new(s.root);
    let jobs: Vec<FrameJob> = s
        .ids
        .iter()
        .map(|id| FrameJob {
            velodyne: root.velodyne(id),
            calib: root.calib(id),
        })
        .collect();
    let (det, threads) = start_detector(s.model, None, None, jobs.len())?;
    let out = match s.cache {
        Some(d) => d.to_path_buf(),
        None => {
            let split = s
                .split_file
                .file_stem()
                .map_or_else(|| "split".to_string(), |n| n.to_string_lossy().into_owned());
            cache::default_dir(s.root, &split, &det).context(
                "neither XDG_CACHE_HOME nor HOME is set: name the detection cache with --det-cache DIR",
            )?
        }
    };
    let start = Instant::now();
    let pb = bar(jobs.len(), "detect", s.quiet);
    let run = cache::detect_cached(
        &det,
        &jobs,
        &out,
        threads,
        crate::interrupt::flag(),
        &|_| pb.inc(1),
    )?;
    pb.finish_and_clear();
    let why = run
        .stale_reason
        .as_deref()
        .map_or_else(String::new, |r| format!(" ({r})"));
    errln!(
        "detection cache {}: {} of {} frames up to date, {} detected{why}",
        out.display(),
        run.reused,
        jobs.len(),
        run.reports.len()
    );
    let summary = if run.reports.is_empty() {
        RunSummary::default()
    } else {
        print_reports(&run.reports, start.elapsed(), threads, &out, false)
    };
    if crate::interrupt::requested() {
        bail!(
            "detection interrupted; not going on (the frames detected are kept in {})",
            out.display()
        );
    }
    if summary.failed > 0 {
        bail!(
            "detection failed on {} of {} frames (see above); not going on: {}",
            summary.failed,
            jobs.len(),
            out.display()
        );
    }
    Ok(out)
}

/// Refuses scans that would write the same output files (`<out>/<id>.txt`, `<id>.json`, the
/// id being the file stem): `a/000001.bin` and `b/000001.bin`, or one scan given twice. One
/// result would silently replace the other.
fn refuse_shared_outputs(scans: &[PathBuf], out: &Path) -> Result<()> {
    let mut first: std::collections::HashMap<String, &PathBuf> = std::collections::HashMap::new();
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
    if !clashes.is_empty() {
        bail!(
            "{} scan(s) map to the output of another (results are named by the scan's file name); \
             detect them into separate --out directories: {}",
            clashes.len(),
            clashes.join("; ")
        );
    }
    Ok(())
}

/// Runs `cu detect`.
pub fn run(a: DetectArgs) -> Result<ExitCode> {
    // Flags first (the detector's and --calib's own validation), before any work.
    DetectorOptions::new(a.score_threshold, a.jobs)?;
    let calib = CalibSource::from_flag(a.calib.as_deref())?;
    refuse_shared_outputs(&a.scans, &a.out)?;
    let jobs: Vec<FrameJob> = a
        .scans
        .iter()
        .map(|v| FrameJob {
            velodyne: v.clone(),
            calib: calib.calib_for(v),
        })
        .collect();
    let summary = detect_frames(&DetectRun {
        jobs: &jobs,
        model: a.model.as_deref(),
        score_threshold: a.score_threshold,
        sessions: a.jobs,
        out: &a.out,
        quiet: a.quiet,
        timing: a.timing,
    })?;
    Ok(if summary.failed > 0 {
        ExitCode::from(2)
    } else {
        ExitCode::SUCCESS
    })
}
