//! The analysis of `cu explain` over a split: load, match, compute, write the JSON reports.
//! Drawing (figures, `summary.md`, the rerun recording) is the `cu-explain` crate's, which
//! calls [`analyse`] with a [`FrameVisitor`] that sees every frame as it is loaded.

use super::calibration::calibration;
use super::error::{ExplainError, Result};
use super::input::{FrameInput, load_frame};
use super::matching::{DetBox, MatchConfig, match_frame};
use super::recalibrated;
use super::stats::{self, DetectionRecord, DifficultyLevel, KLD_UD_HIGH};
use super::summary::{self, ExplainSummary, Figures, SampleInfo};
use cu_core::kitti::{ObjectType, read_split, write_atomic};
use cu_core::kld::KldTolerances;
use cu_core::points::BoxTest;
use rayon::prelude::*;
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

/// The validated configuration of one run.
#[derive(Debug, Clone, PartialEq)]
pub struct ExplainConfig {
    /// KITTI object root (`training/{label_2,calib,velodyne}`).
    pub root: PathBuf,
    /// The split list.
    pub split_file: PathBuf,
    /// Directory of `cu detect` sidecars `<id>.json`.
    pub det_dir: PathBuf,
    /// Output directory (created).
    pub out_dir: PathBuf,
    /// Frames whose detections get sample views; `None`: chosen automatically.
    pub frames: Option<Vec<String>>,
    /// Classes analysed (the paper: Car).
    pub classes: Vec<ObjectType>,
    /// Matching.
    pub matching: MatchConfig,
    /// Distance bin width, metres (the paper: 5).
    pub bin_width: f64,
    /// At most this many sample views.
    pub max_samples: usize,
    /// The calibration of the sidecars' bundle, when known: with the `isotonic` method its
    /// CDF maps score the calibrated values ([`recalibrated::report`]). Set it with
    /// [`ExplainConfig::use_bundle_maps`]: maps need [`ExplainConfig::bundle`].
    pub calibration: Option<cu_core::uncertainty_maps::CalibrationSection>,
    /// The bundle every sidecar must come from, checked on each one read (required when
    /// [`ExplainConfig::calibration`] is set).
    pub bundle: Option<super::origin::RequiredBundle>,
    /// The three claims with bootstrap intervals ([`super::claims_ci`]); `None`: point values
    /// only.
    pub claims_bootstrap: Option<ClaimsBootstrap>,
}

/// How [`ExplainConfig::claims_bootstrap`] resamples.
#[derive(Debug, Clone, PartialEq)]
pub struct ClaimsBootstrap {
    /// Resamples (at least 1).
    pub resamples: usize,
    /// Seed.
    pub seed: u64,
    /// A groups file (`<frame id> <group>` lines, e.g. the drive): whole groups are drawn;
    /// `None`: frames.
    pub groups: Option<PathBuf>,
}

impl ExplainConfig {
    /// The paper's settings (Car, 5 m bins, IoU 0.5 to match, 8 sample views) for the given
    /// paths.
    pub fn new(root: PathBuf, split_file: PathBuf, det_dir: PathBuf, out_dir: PathBuf) -> Self {
        Self {
            root,
            split_file,
            det_dir,
            out_dir,
            frames: None,
            classes: vec![ObjectType::Car],
            matching: MatchConfig::default(),
            bin_width: 5.0,
            max_samples: 8,
            calibration: None,
            bundle: None,
            claims_bootstrap: None,
        }
    }
}

/// One sample view's data: a detection, its GT box and its points.
#[derive(Debug, Clone, PartialEq)]
pub struct SampleView {
    /// The detection's record.
    pub record: DetectionRecord,
    /// The matched GT box (in the orientation closest to the prediction), if any.
    pub gt: Option<cu_core::Box3>,
    /// Points inside the predicted box (camera rect), the ones KLD-UD uses.
    pub points: Vec<cu_core::Vec3>,
    /// Points within 1 m of the box but outside it (context).
    pub context: Vec<cu_core::Vec3>,
}

/// What an analysis produced.
#[derive(Debug, Clone)]
pub struct Analysis {
    /// The summary (written as `summary.json` by [`Analysis::write_json`]).
    pub summary: ExplainSummary,
    /// Every analysed detection (written as `detections.json`).
    pub records: Vec<DetectionRecord>,
    /// The data of each sample view, in the order of `summary.samples` (same length).
    pub sample_views: Vec<SampleView>,
}

/// Sees every frame of the split as [`analyse`] loads it (from several threads, in any
/// order): the hook the rerun recording of `cu-explain` uses, and the progress bar.
pub trait FrameVisitor: Sync {
    /// The error of [`FrameVisitor::frame`]; an [`ExplainError`] of the analysis converts
    /// into it.
    type Error: From<ExplainError> + Send;
    /// Whether [`FrameVisitor::frame`] needs every frame's points (they are loaded then even
    /// for frames without detections).
    fn wants_points(&self) -> bool {
        false
    }
    /// Frame `frame` at position `step` of the split, with its records.
    ///
    /// # Errors
    /// Whatever the visitor fails with; the analysis stops with it.
    fn frame(
        &self,
        step: usize,
        frame: &FrameInput,
        records: &[DetectionRecord],
    ) -> Result<(), Self::Error>;
}

/// A [`FrameVisitor`] that only calls a closure once per frame (a progress bar).
#[derive(Debug, Clone, Copy)]
pub struct Progress<F>(pub F);

impl<F: Fn() + Sync> FrameVisitor for Progress<F> {
    type Error = ExplainError;
    fn frame(&self, _: usize, _: &FrameInput, _: &[DetectionRecord]) -> Result<()> {
        (self.0)();
        Ok(())
    }
}

/// Points within `margin` of `b` but outside it, and points inside it.
fn split_points(
    frame: &FrameInput,
    b: &cu_core::Box3,
    margin: f64,
) -> (Vec<cu_core::Vec3>, Vec<cu_core::Vec3>) {
    let (tin, tnear) = (BoxTest::new(b, 0.0), BoxTest::new(b, margin));
    let (mut inside, mut near) = (Vec::new(), Vec::new());
    for p in &frame.points {
        if tin.contains(p) {
            inside.push(*p);
        } else if tnear.contains(p) {
            near.push(*p);
        }
    }
    (inside, near)
}

/// The records of one frame's detections of `classes`.
///
/// # Errors
/// Non-finite inputs (see [`stats::detection_record`]).
pub fn frame_records(
    frame: &FrameInput,
    classes: &[ObjectType],
    matching: &MatchConfig,
) -> cu_core::Result<Vec<DetectionRecord>> {
    let dets: Vec<_> = frame
        .dets
        .iter()
        .filter(|d| classes.contains(&d.kind))
        .collect();
    let boxes: Vec<DetBox<'_>> = dets
        .iter()
        .map(|d| DetBox {
            kind: &d.kind,
            score: d.score,
            box3: &d.box3,
        })
        .collect();
    let matches = match_frame(&boxes, &frame.gt, matching);
    let tol = KldTolerances::default();
    dets.iter()
        .zip(&matches)
        .map(|(d, m)| {
            let t = BoxTest::new(&d.box3, 0.0);
            let pts: Vec<cu_core::Vec3> = frame
                .points
                .iter()
                .filter(|p| t.contains(p))
                .copied()
                .collect();
            stats::detection_record(&frame.id, d, m, &frame.gt, &pts, &tol)
        })
        .collect()
}

/// Chooses the sample views: with `frames`, every detection with points in those frames;
/// otherwise the lowest KLD-UD at each difficulty, the two highest KLD-UD, the highest KLD-R
/// among boxes with a low KLD-UD and the lowest KLD-R among boxes with a high one (matched
/// boxes with both KLDs defined), without repeats. At most `max` views; indices into
/// `records`, with the reason.
pub fn choose_samples(
    records: &[DetectionRecord],
    frames: Option<&[String]>,
    max: usize,
) -> Vec<(usize, String)> {
    if let Some(fr) = frames {
        return records
            .iter()
            .enumerate()
            .filter(|(_, r)| fr.contains(&r.frame) && r.n_points > 0)
            .take(max)
            .map(|(i, _)| (i, "requested frame".to_string()))
            .collect();
    }
    let cand: Vec<(usize, f64, f64)> = records
        .iter()
        .enumerate()
        .filter(|(_, r)| r.matched_gt.is_some())
        .filter_map(|(i, r)| Some((i, r.kld_ud.value()?, r.kld_r.value()?)))
        .collect();
    let mut out: Vec<(usize, String)> = Vec::new();
    let push = |i: Option<usize>, why: String, out: &mut Vec<(usize, String)>| {
        if let Some(i) = i
            && !out.iter().any(|(j, _)| *j == i)
        {
            out.push((i, why));
        }
    };
    for lvl in [
        DifficultyLevel::Easy,
        DifficultyLevel::Moderate,
        DifficultyLevel::Hard,
    ] {
        let best = cand
            .iter()
            .filter(|c| records[c.0].difficulty == Some(lvl))
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map(|c| c.0);
        push(best, format!("lowest KLD-UD, {}", lvl.name()), &mut out);
    }
    let mut by_ud: Vec<&(usize, f64, f64)> = cand.iter().collect();
    by_ud.sort_by(|a, b| b.1.total_cmp(&a.1));
    for c in by_ud.iter().take(2) {
        push(Some(c.0), "high KLD-UD".into(), &mut out);
    }
    let hi_r = cand
        .iter()
        .filter(|c| c.1 <= KLD_UD_HIGH)
        .max_by(|a, b| a.2.total_cmp(&b.2))
        .map(|c| c.0);
    push(hi_r, "high KLD-R, low KLD-UD".into(), &mut out);
    let lo_r = cand
        .iter()
        .filter(|c| c.1 > KLD_UD_HIGH)
        .min_by(|a, b| a.2.total_cmp(&b.2))
        .map(|c| c.0);
    push(lo_r, "low KLD-R, high KLD-UD".into(), &mut out);
    out.truncate(max);
    out
}

fn write_json<T: serde::Serialize>(path: &Path, v: &T) -> Result<()> {
    let bytes = serde_json::to_vec_pretty(v).map_err(|e| ExplainError::Io {
        op: "encode JSON",
        path: path.to_path_buf(),
        source: std::io::Error::other(e),
    })?;
    Ok(write_atomic(path, &bytes)?)
}

/// Runs the analysis of `cu explain`: loads every frame of the split (in parallel, showing
/// each to `visitor`), computes the records, aggregates and calibration, and chooses the
/// sample views. Writes nothing (see [`Analysis::write_json`]).
///
/// # Errors
/// An invalid configuration, an empty split, a missing or malformed input file (naming it),
/// no sidecar at all in `det_dir`, a `--frames` id outside the split, or the visitor's error.
pub fn analyse<V: FrameVisitor>(cfg: &ExplainConfig, visitor: &V) -> Result<Analysis, V::Error> {
    if !(cfg.bin_width > 0.0 && cfg.bin_width.is_finite()) {
        return Err(ExplainError::Config(format!("bin width {} is not > 0", cfg.bin_width)).into());
    }
    if !(cfg.matching.min_iou > 0.0 && cfg.matching.min_iou <= 1.0) {
        return Err(ExplainError::Config(format!(
            "matching IoU {} is not in (0, 1]",
            cfg.matching.min_iou
        ))
        .into());
    }
    if cfg.calibration.is_some() && cfg.bundle.is_none() {
        return Err(ExplainError::Config(
            "calibration maps without the bundle they belong to: the sidecars cannot be \
             checked against it (set them with ExplainConfig::use_bundle_maps)"
                .to_string(),
        )
        .into());
    }
    let ids = read_split(&cfg.split_file).map_err(ExplainError::from)?;
    if ids.is_empty() {
        return Err(ExplainError::EmptySplit {
            path: cfg.split_file.clone(),
        }
        .into());
    }
    if let Some(fr) = &cfg.frames {
        let known: BTreeSet<&String> = ids.iter().collect();
        if let Some(bad) = fr.iter().find(|f| !known.contains(f)) {
            return Err(ExplainError::Config(format!(
                "--frames names {bad:?}, which is not in the split {}",
                cfg.split_file.display()
            ))
            .into());
        }
    }
    let with_points = visitor.wants_points();
    // The calibration report also looks at a looser matching than the run's own.
    let thresholds = recalibrated::thresholds_for(cfg.matching.min_iou);
    let loosest = thresholds
        .iter()
        .copied()
        .fold(cfg.matching.min_iou, f64::min);
    let loose_matching = MatchConfig { min_iou: loosest };
    type FrameOut = (bool, Vec<DetectionRecord>, Vec<DetectionRecord>);
    let per_frame: Vec<FrameOut> = ids
        .par_iter()
        .enumerate()
        .map(|(step, id)| {
            let frame = load_frame(&cfg.root, &cfg.det_dir, id, with_points)?;
            if let (Some(req), Some(model)) = (&cfg.bundle, &frame.model) {
                req.check(model, &cfg.det_dir.join(format!("{id}.json")))?;
            }
            let recs =
                frame_records(&frame, &cfg.classes, &cfg.matching).map_err(ExplainError::from)?;
            let loose = if loosest < cfg.matching.min_iou {
                frame_records(&frame, &cfg.classes, &loose_matching).map_err(ExplainError::from)?
            } else {
                Vec::new()
            };
            visitor.frame(step, &frame, &recs)?;
            Ok((frame.has_sidecar, recs, loose))
        })
        .collect::<Result<Vec<_>, V::Error>>()?;
    let frames_with_sidecar = per_frame.iter().filter(|p| p.0).count();
    if frames_with_sidecar == 0 {
        return Err(ExplainError::NoSidecars {
            path: cfg.det_dir.clone(),
            frames: ids.len(),
        }
        .into());
    }
    let (mut records, mut loose) = (Vec::new(), Vec::new());
    for (_, r, l) in per_frame {
        records.extend(r);
        loose.extend(l);
    }
    let loose = if loose.is_empty() { &records } else { &loose };
    let recal = recalibrated::report(
        &records,
        cfg.matching.min_iou,
        loose,
        &thresholds,
        cfg.calibration.as_ref(),
    );

    let bins = stats::distance_bins(&records, cfg.bin_width);
    let claims = stats::claims(&records);
    let (claims_interval, recalibrated_interval) = match &cfg.claims_bootstrap {
        None => (None, None),
        Some(b) => {
            let units = match &b.groups {
                Some(g) => {
                    crate::bootstrap::Units::read_groups(g, &ids).map_err(ExplainError::from)?
                }
                None => crate::bootstrap::Units::frames(ids.len()),
            };
            let bc = crate::bootstrap::BootstrapConfig {
                resamples: b.resamples,
                seed: b.seed,
            };
            (
                Some(super::claims_ci::claims_with_intervals(
                    &records, &ids, &units, &bc,
                )),
                Some(recalibrated::intervals(
                    &records,
                    cfg.matching.min_iou,
                    cfg.calibration.as_ref(),
                    &ids,
                    &units,
                    &bc,
                )),
            )
        }
    };
    let cal = calibration(&records);
    let chosen = choose_samples(&records, cfg.frames.as_deref(), cfg.max_samples);
    let mut samples = Vec::new();
    let sample_frames: BTreeSet<&str> = chosen
        .iter()
        .map(|(i, _)| records[*i].frame.as_str())
        .collect();
    for fid in sample_frames {
        let frame = load_frame(&cfg.root, &cfg.det_dir, fid, true)?;
        for (i, why) in chosen.iter().filter(|(i, _)| records[*i].frame == fid) {
            let r = &records[*i];
            let (points, context) = split_points(&frame, &r.box3, 1.0);
            let gt = r
                .matched_gt
                .and_then(|g| frame.gt.get(g))
                .map(|g| stats::corresponding_gt(&r.box3, &g.box3).0);
            let info = SampleInfo {
                frame: r.frame.clone(),
                index: r.index,
                reason: why.clone(),
                kld_ud: r.kld_ud.value(),
                kld_r: r.kld_r.value(),
                difficulty: r.difficulty,
                iou: r.iou,
                file: format!("samples/{}_{}.png", r.frame, r.index),
            };
            let view = SampleView {
                record: r.clone(),
                gt,
                points,
                context,
            };
            samples.push((info, view));
        }
    }
    // In the order they were chosen (low KLD-UD by difficulty first), not by frame.
    samples.sort_by_key(|(s, _)| {
        chosen
            .iter()
            .position(|(i, _)| records[*i].frame == s.frame && records[*i].index == s.index)
    });
    let (samples, sample_views): (Vec<SampleInfo>, Vec<SampleView>) = samples.into_iter().unzip();
    let summary = ExplainSummary {
        version: summary::SUMMARY_VERSION,
        split: cfg.split_file.display().to_string(),
        detections_dir: cfg.det_dir.display().to_string(),
        frames: ids.len(),
        frames_with_sidecar,
        classes: cfg.classes.iter().map(|c| c.as_str().to_string()).collect(),
        matching: cfg.matching,
        bin_width: cfg.bin_width,
        detections: records.len(),
        matched: records.iter().filter(|r| r.matched_gt.is_some()).count(),
        with_points: records.iter().filter(|r| r.n_points > 0).count(),
        kld_ud_high_threshold: KLD_UD_HIGH,
        distance_bins: bins,
        point_bins: stats::point_bins(&records),
        corner_loss: stats::corner_loss(&records),
        paper_corner_loss: summary::PAPER_CORNER_LOSS,
        claims,
        claims_interval,
        calibration: cal,
        recalibrated: recal,
        recalibrated_interval,
        figures: Figures::default(),
        samples,
    };
    Ok(Analysis {
        summary,
        records,
        sample_views,
    })
}

impl Analysis {
    /// Writes `summary.json` and `detections.json` into `out_dir` (created), atomically;
    /// returns their paths.
    ///
    /// # Errors
    /// The directory or a file cannot be written.
    pub fn write_json(&self, out_dir: &Path) -> Result<Vec<PathBuf>> {
        std::fs::create_dir_all(out_dir).map_err(|e| ExplainError::Io {
            op: "create directory",
            path: out_dir.to_path_buf(),
            source: e,
        })?;
        let (s, d) = (
            out_dir.join("summary.json"),
            out_dir.join("detections.json"),
        );
        write_json(&s, &self.summary)?;
        write_json(&d, &self.records)?;
        Ok(vec![s, d])
    }
}
