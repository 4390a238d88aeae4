//! The detector: a validated bundle, a pool of ONNX Runtime sessions, and the per-frame
//! pipeline (pre-processing -> RPN -> proposals -> RCNN -> post-processing), timed by stage.

use crate::bundle::Bundle;
use crate::contract::{self as c, NetConfig};
use crate::error::{InferError, Result};
use crate::post::{self, Detection, Proposals};
use crate::pre::{self, RpnInput};
use crate::runtime::Graphs;
use cu_core::Calib;
use cu_core::kitti::VeloPoint;
use ort::session::{Session, SessionInputValue};
use ort::value::{DynValue, Tensor};
use std::borrow::Cow;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// Wall time of each stage of one frame.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StageTimes {
    /// Reading the scan, calib (and image size).
    pub read: Duration,
    /// Velodyne -> rect, FOV crop and point budget.
    pub preprocess: Duration,
    /// RPN index inputs (FPS, ball query, three-NN).
    pub rpn_indices: Duration,
    /// The RPN graph.
    pub rpn_graph: Duration,
    /// Proposal decoding and NMS.
    pub proposals: Duration,
    /// ROI pooling and RCNN index inputs.
    pub rcnn_indices: Duration,
    /// The RCNN graph.
    pub rcnn_graph: Duration,
    /// Score threshold, final NMS, 2D boxes, uncertainty recovery.
    pub postprocess: Duration,
    /// Writing the result file and sidecar.
    pub write: Duration,
}

impl StageTimes {
    /// Names and values in pipeline order.
    pub fn stages(&self) -> [(&'static str, Duration); 9] {
        [
            ("read", self.read),
            ("preprocess", self.preprocess),
            ("rpn indices", self.rpn_indices),
            ("rpn graph", self.rpn_graph),
            ("proposals", self.proposals),
            ("rcnn indices", self.rcnn_indices),
            ("rcnn graph", self.rcnn_graph),
            ("postprocess", self.postprocess),
            ("write", self.write),
        ]
    }
    /// Sum of all stages.
    pub fn total(&self) -> Duration {
        self.stages().iter().map(|s| s.1).sum()
    }
    /// Time inside the two ONNX graphs.
    pub fn graphs(&self) -> Duration {
        self.rpn_graph + self.rcnn_graph
    }
    /// Adds another frame's times.
    pub fn add(&mut self, o: &StageTimes) {
        self.read += o.read;
        self.preprocess += o.preprocess;
        self.rpn_indices += o.rpn_indices;
        self.rpn_graph += o.rpn_graph;
        self.proposals += o.proposals;
        self.rcnn_indices += o.rcnn_indices;
        self.rcnn_graph += o.rcnn_graph;
        self.postprocess += o.postprocess;
        self.write += o.write;
    }
}

/// A scan ready for detection.
#[derive(Debug, Clone)]
pub struct Scan {
    /// Velodyne points (x forward, y left, z up, reflectance).
    pub points: Vec<VeloPoint>,
    /// The frame's calibration.
    pub calib: Calib,
    /// Image 2 (width, height) px: of `image_2/<id>.png` when there is one, else the
    /// bundle's `points.image_size`.
    pub image_size: (f64, f64),
    /// The velodyne file (names the frame in errors).
    pub path: PathBuf,
}

/// What one frame gave, with the intermediate results the parity test checks.
#[derive(Debug, Clone)]
pub struct FrameOutput {
    /// Number of points in the field of view.
    pub n_fov: usize,
    /// The RPN's inputs.
    pub rpn_input: RpnInput,
    /// The RPN's foreground logits.
    pub rpn_cls: Vec<f32>,
    /// Proposals after NMS.
    pub proposals: Proposals,
    /// The RCNN's inputs.
    pub rcnn_input: post::RcnnInput,
    /// `sigmoid(rcnn_cls)` of each kept ROI.
    pub rcnn_scores: Vec<f32>,
    /// Decoded boxes of each kept ROI `[R * 7]`.
    pub rcnn_boxes: Vec<f32>,
    /// Final detections.
    pub detections: Vec<Detection>,
    /// Stage times (read and write are the caller's).
    pub times: StageTimes,
}

/// Options of a [`Detector`].
#[derive(Debug, Clone, Copy)]
pub struct DetectorOptions {
    /// Score threshold (the bundle's `rcnn.score_thresh` if `None`).
    pub score_threshold: Option<f64>,
    /// Session pairs (frames run in parallel), at least 1.
    pub sessions: usize,
    /// ONNX Runtime intra-op threads per session.
    pub intra_threads: usize,
}

impl Default for DetectorOptions {
    /// One session pair per available core, one intra-op thread each: frames in parallel
    /// use the cores better than splitting these small graphs' operators.
    fn default() -> Self {
        let n = std::thread::available_parallelism().map_or(1, |n| n.get());
        Self {
            score_threshold: None,
            sessions: n,
            intra_threads: 1,
        }
    }
}

impl DetectorOptions {
    /// The defaults with a user's score threshold and parallel frames, validated (the one
    /// place `cu detect`'s `--score-threshold` and `--jobs` are checked).
    ///
    /// # Errors
    /// [`InferError::InvalidOption`] for a threshold outside [0, 1] (or not finite) or 0 jobs.
    pub fn new(score_threshold: Option<f64>, sessions: Option<usize>) -> Result<Self> {
        if let Some(t) = score_threshold
            && !(t.is_finite() && (0.0..=1.0).contains(&t))
        {
            return Err(InferError::InvalidOption {
                option: "--score-threshold",
                msg: format!("must be in [0, 1], got {t}"),
            });
        }
        if sessions == Some(0) {
            return Err(InferError::InvalidOption {
                option: "--jobs",
                msg: "must be at least 1".into(),
            });
        }
        let mut o = Self {
            score_threshold,
            ..Self::default()
        };
        if let Some(n) = sessions {
            o.sessions = n;
        }
        Ok(o)
    }
}

/// A bundle with its ONNX Runtime sessions.
pub struct Detector {
    bundle: Bundle,
    graphs: Vec<Mutex<Graphs>>,
    score_threshold: f64,
}

fn rt_err(path: &Path, e: impl std::fmt::Display) -> InferError {
    InferError::Runtime {
        msg: e.to_string(),
        path: path.to_path_buf(),
    }
}

type Inputs = Vec<(Cow<'static, str>, SessionInputValue<'static>)>;

fn push_f32(v: &mut Inputs, name: String, shape: Vec<i64>, data: Vec<f32>, p: &Path) -> Result<()> {
    let t = Tensor::from_array((shape, data)).map_err(|e| rt_err(p, e))?;
    v.push((Cow::Owned(name), t.into()));
    Ok(())
}

fn push_i64(v: &mut Inputs, name: String, shape: Vec<i64>, data: Vec<i64>, p: &Path) -> Result<()> {
    let t = Tensor::from_array((shape, data)).map_err(|e| rt_err(p, e))?;
    v.push((Cow::Owned(name), t.into()));
    Ok(())
}

fn flat3(p: &[[f32; 3]]) -> Vec<f32> {
    p.iter().flatten().copied().collect()
}

/// Checks that output `n` of a graph has the shape the contract gives for this run (`want`):
/// a graph that disagrees with its model.json is an error naming the tensor, before any of
/// its values is indexed.
fn check_shape(v: &DynValue, n: &str, want: &[i64], p: &Path) -> Result<()> {
    let (got, _) = v.try_extract_tensor::<f32>().map_err(|e| rt_err(p, e))?;
    if got.to_vec() != want {
        return Err(InferError::bundle(
            format!(
                "the graph's output {n} has shape {:?} on this frame, model.json implies {want:?}",
                got.to_vec()
            ),
            p,
        ));
    }
    Ok(())
}

/// Runs a graph and returns the named outputs, each checked ([`check_shape`]); `keep` names
/// the outputs returned as ONNX Runtime's values (to feed another graph without a copy), the
/// others are copied out as `f32`.
fn run(
    s: &mut Session,
    inputs: Inputs,
    want: &[(&str, Vec<i64>)],
    keep: &[&str],
    p: &Path,
) -> Result<(Vec<Vec<f32>>, Vec<DynValue>)> {
    let mut out = s.run(inputs).map_err(|e| rt_err(p, e))?;
    let mut copied = Vec::new();
    for (n, shape) in want {
        let v = out
            .get(*n)
            .ok_or_else(|| rt_err(p, format!("no output {n}")))?;
        check_shape(v, n, shape, p)?;
        if !keep.contains(n) {
            let (_, d) = v.try_extract_tensor::<f32>().map_err(|e| rt_err(p, e))?;
            copied.push(d.to_vec());
        }
    }
    let kept = keep
        .iter()
        .map(|n| {
            out.remove(*n)
                .ok_or_else(|| rt_err(p, format!("no output {n}")))
        })
        .collect::<Result<Vec<_>>>()?;
    Ok((copied, kept))
}

fn n64(n: usize) -> i64 {
    n as i64
}

impl Detector {
    /// Loads ONNX Runtime (see [`crate::runtime::find_library`]) and builds the sessions.
    ///
    /// # Errors
    /// [`InferError::Library`], [`InferError::Runtime`] or [`InferError::Bundle`].
    pub fn new(bundle: Bundle, opts: DetectorOptions) -> Result<Self> {
        let graphs = (0..opts.sessions.max(1))
            .map(|_| Graphs::new(&bundle, opts.intra_threads).map(Mutex::new))
            .collect::<Result<Vec<_>>>()?;
        let score_threshold = opts
            .score_threshold
            .unwrap_or(bundle.model.config.rcnn.score_thresh);
        Ok(Self {
            bundle,
            graphs,
            score_threshold,
        })
    }

    /// The bundle.
    pub fn bundle(&self) -> &Bundle {
        &self.bundle
    }

    /// The score threshold in use.
    pub fn score_threshold(&self) -> f64 {
        self.score_threshold
    }

    /// The network configuration.
    pub fn config(&self) -> &NetConfig {
        &self.bundle.model.config
    }

    /// Runs the whole pipeline on one scan.
    ///
    /// # Errors
    /// [`InferError::Input`] when no point of the scan is in the field of view;
    /// [`InferError::Runtime`] if a graph fails.
    pub fn detect(&self, scan: &Scan) -> Result<FrameOutput> {
        let slot = rayon::current_thread_index().unwrap_or(0) % self.graphs.len();
        let mut g = self.graphs[slot]
            .lock()
            .map_err(|_| rt_err(&self.bundle.source, "a session panicked earlier"))?;
        self.detect_with(&mut g, scan)
    }

    fn detect_with(&self, g: &mut Graphs, scan: &Scan) -> Result<FrameOutput> {
        let cfg = self.config();
        let mut t = StageTimes::default();
        let t0 = Instant::now();
        if scan.points.is_empty() {
            return Err(InferError::input("empty scan (no point)", &scan.path));
        }
        let (fov, inten) = pre::fov_points(&cfg.points, &scan.calib, &scan.points, scan.image_size);
        let n_fov = fov.len();
        t.preprocess = t0.elapsed();
        let t1 = Instant::now();
        let input = pre::rpn_input(cfg, &fov, &inten).ok_or_else(|| {
            InferError::input(
                format!(
                    "no point in the camera's field of view (of {} points)",
                    scan.points.len()
                ),
                &scan.path,
            )
        })?;
        t.rpn_indices = t1.elapsed();

        let t2 = Instant::now();
        let rpn_path = self.bundle.source.join("rpn.onnx");
        let n = n64(input.points.len());
        let mut feeds: Inputs = Vec::new();
        push_f32(
            &mut feeds,
            c::POINTS.into(),
            vec![n, 3],
            flat3(&input.points),
            &rpn_path,
        )?;
        if cfg.points.use_intensity {
            push_f32(
                &mut feeds,
                c::INTENSITY.into(),
                vec![n, 1],
                input.intensity.clone(),
                &rpn_path,
            )?;
        }
        for (l, sa) in input.sa.iter().enumerate() {
            let m = n64(sa.centers.len());
            push_i64(
                &mut feeds,
                c::sa_centers(l),
                vec![m],
                sa.centers.clone(),
                &rpn_path,
            )?;
            for (s, grp) in sa.groups.iter().enumerate() {
                let k = n64(cfg.rpn.sa[l].nsample[s]);
                push_i64(
                    &mut feeds,
                    c::sa_group(l, s),
                    vec![m, k],
                    grp.clone(),
                    &rpn_path,
                )?;
            }
        }
        for (k, fp) in input.fp.iter().enumerate() {
            let nk = n64(fp.idx.len());
            let idx: Vec<i64> = fp.idx.iter().flatten().copied().collect();
            push_i64(&mut feeds, c::fp_idx(k), vec![nk, 3], idx, &rpn_path)?;
            push_f32(
                &mut feeds,
                c::fp_weight(k),
                vec![nk, 3],
                flat3(&fp.weight),
                &rpn_path,
            )?;
        }
        let cf = n64(self.bundle.c_feat);
        let reg_c = n64(self.bundle.bins.channels);
        // The point features (N x C, the largest output) go to the RCNN as ONNX Runtime's
        // value, not copied out and back.
        let (copied, kept) = run(
            &mut g.rpn,
            feeds,
            &[
                (c::POINT_FEATURES, vec![n, cf]),
                (c::RPN_CLS, vec![n]),
                (c::RPN_REG, vec![n, reg_c]),
            ],
            &[c::POINT_FEATURES],
            &rpn_path,
        )?;
        let (mut o, mut k) = (copied.into_iter(), kept.into_iter());
        let (feat, cls, reg) = match (k.next(), o.next(), o.next()) {
            (Some(a), Some(b), Some(cc)) => (a, b, cc),
            _ => return Err(rt_err(&rpn_path, "missing outputs")),
        };
        t.rpn_graph = t2.elapsed();

        let t3 = Instant::now();
        let props = post::proposals(cfg, &self.bundle.bins, &input.points, &cls, &reg);
        t.proposals = t3.elapsed();
        let t4 = Instant::now();
        let rin = post::rcnn_input(cfg, &input.points, &props);
        t.rcnn_indices = t4.elapsed();

        let (mut rcnn_cls, mut rcnn_boxes, mut rcnn_ls) = (Vec::new(), Vec::new(), Vec::new());
        if !rin.rois.is_empty() {
            let t5 = Instant::now();
            let p = self.bundle.source.join("rcnn.onnx");
            let r = n64(rin.rois.len());
            let mut feeds: Inputs = Vec::new();
            push_f32(
                &mut feeds,
                c::POINTS.into(),
                vec![n, 3],
                flat3(&input.points),
                &p,
            )?;
            feeds.push((Cow::Borrowed(c::POINT_FEATURES), feat.into()));
            let ps: Vec<f32> = cls.iter().map(|&x| post::sigmoid(x)).collect();
            push_f32(&mut feeds, c::POINT_SCORES.into(), vec![n], ps, &p)?;
            let rois: Vec<f32> = rin.rois.iter().flatten().map(|&v| v as f32).collect();
            push_f32(&mut feeds, c::ROIS.into(), vec![r, 7], rois, &p)?;
            let pp = n64(cfg.rcnn.num_points);
            push_i64(
                &mut feeds,
                c::POOLED_IDX.into(),
                vec![r, pp],
                rin.pooled_idx.clone(),
                &p,
            )?;
            for (l, ((m, _, k), (cs, gs))) in
                cfg.rcnn.local_sa().into_iter().zip(&rin.sa).enumerate()
            {
                push_i64(
                    &mut feeds,
                    c::rsa_centers(l),
                    vec![r, n64(m)],
                    cs.clone(),
                    &p,
                )?;
                push_i64(
                    &mut feeds,
                    c::rsa_group(l),
                    vec![r, n64(m), n64(k)],
                    gs.clone(),
                    &p,
                )?;
            }
            let mut o = run(
                &mut g.rcnn,
                feeds,
                &[
                    (c::RCNN_CLS, vec![r]),
                    (c::LOG_SCALES, vec![r, 24]),
                    (c::BOXES, vec![r, 7]),
                ],
                &[],
                &p,
            )?
            .0
            .into_iter();
            (rcnn_cls, rcnn_ls, rcnn_boxes) = match (o.next(), o.next(), o.next()) {
                (Some(a), Some(b), Some(cc)) => (a, b, cc),
                _ => return Err(rt_err(&p, "missing outputs")),
            };
            t.rcnn_graph = t5.elapsed();
        }
        let t6 = Instant::now();
        let detections = post::finalize(
            cfg,
            self.bundle.log_scales(),
            self.score_threshold,
            &rcnn_cls,
            &rcnn_boxes,
            &rcnn_ls,
            &scan.calib,
            scan.image_size,
        );
        t.postprocess = t6.elapsed();
        Ok(FrameOutput {
            n_fov,
            rpn_input: input,
            rpn_cls: cls,
            proposals: props,
            rcnn_input: rin,
            rcnn_scores: rcnn_cls.iter().map(|&x| post::sigmoid(x)).collect(),
            rcnn_boxes,
            detections,
            times: t,
        })
    }
}

#[cfg(test)]
mod option_tests {
    use super::*;

    #[test]
    fn options_refuse_bad_values_naming_the_flag() {
        let ok = DetectorOptions::new(Some(0.3), Some(3)).unwrap();
        assert_eq!((ok.score_threshold, ok.sessions), (Some(0.3), 3));
        assert_eq!(
            DetectorOptions::new(None, None).unwrap().sessions,
            DetectorOptions::default().sessions
        );
        for (t, j, flag) in [
            (Some(1.5), None, "--score-threshold"),
            (Some(f64::NAN), None, "--score-threshold"),
            (Some(-0.1), None, "--score-threshold"),
            (None, Some(0), "--jobs"),
        ] {
            let e = DetectorOptions::new(t, j).unwrap_err().to_string();
            assert!(e.starts_with(flag), "{e}");
        }
    }

    #[test]
    fn calib_flag_resolves_or_names_the_path() {
        let dir = std::env::temp_dir();
        assert_eq!(
            crate::files::CalibSource::from_flag(None).unwrap(),
            crate::files::CalibSource::Beside
        );
        assert_eq!(
            crate::files::CalibSource::from_flag(Some(&dir)).unwrap(),
            crate::files::CalibSource::Dir(dir.clone())
        );
        let missing = dir.join("cu-no-such-calib.txt");
        let e = crate::files::CalibSource::from_flag(Some(&missing))
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("--calib") && e.contains("cu-no-such-calib.txt"),
            "{e}"
        );
    }
}
