//! The whole `cu explain` pipeline over a split: load, match, compute, draw, write.

use super::calibration::calibration;
use super::error::{ExplainError, Result};
use super::input::{FrameInput, load_frame};
use super::matching::{DetBox, MatchConfig, match_frame};
use super::plots::{self, SampleView};
use super::stats::{self, DetectionRecord, DifficultyLevel, KLD_UD_HIGH};
use super::summary::{self, ExplainSummary, Figures, SampleInfo};
use cu_core::kitti::{ObjectType, read_split, write_atomic};
use cu_core::kld::KldTolerances;
use cu_core::points::BoxTest;
use rayon::prelude::*;
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

/// The error of `--rrd` in a build without the `rerun` feature.
pub const NO_RERUN: &str = "--rrd: this cu was built without the rerun feature \
     (rebuild with `cargo build -p cu-cli --features rerun`, the default)";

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
    /// Write a rerun recording (one step of the `frame` timeline per frame) here; needs the
    /// `rerun` feature.
    pub rrd: Option<PathBuf>,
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
            rrd: None,
        }
    }
}

/// What a run produced.
#[derive(Debug, Clone)]
pub struct ExplainOutput {
    /// The summary (also written as `summary.json`).
    pub summary: ExplainSummary,
    /// Every analysed detection (also written as `detections.json`).
    pub records: Vec<DetectionRecord>,
    /// Every file written.
    pub files: Vec<PathBuf>,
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

/// Runs `cu explain`: loads every frame of the split (in parallel; `progress` once per
/// frame), computes the records, aggregates and calibration, and writes into `out_dir`
/// `summary.json`, `summary.md`, `detections.json`, the five figures and `samples/*.png`;
/// with `rrd`, also the rerun recording there.
///
/// # Errors
/// `rrd` set in a build without the `rerun` feature ([`NO_RERUN`]), an empty split, a
/// missing or malformed input file (naming it), no sidecar at all in `det_dir`, a `--frames`
/// id outside the split, or a failure to write an output.
pub fn explain(cfg: &ExplainConfig, progress: &(dyn Fn() + Sync)) -> Result<ExplainOutput> {
    if !(cfg.bin_width > 0.0 && cfg.bin_width.is_finite()) {
        return Err(ExplainError::Config(format!(
            "bin width {} is not > 0",
            cfg.bin_width
        )));
    }
    if !(cfg.matching.min_iou > 0.0 && cfg.matching.min_iou <= 1.0) {
        return Err(ExplainError::Config(format!(
            "matching IoU {} is not in (0, 1]",
            cfg.matching.min_iou
        )));
    }
    #[cfg(not(feature = "rerun"))]
    if cfg.rrd.is_some() {
        return Err(ExplainError::Config(NO_RERUN.to_string()));
    }
    let ids = read_split(&cfg.split_file)?;
    if ids.is_empty() {
        return Err(ExplainError::EmptySplit {
            path: cfg.split_file.clone(),
        });
    }
    if let Some(fr) = &cfg.frames {
        let known: BTreeSet<&String> = ids.iter().collect();
        if let Some(bad) = fr.iter().find(|f| !known.contains(f)) {
            return Err(ExplainError::Config(format!(
                "--frames names {bad:?}, which is not in the split {}",
                cfg.split_file.display()
            )));
        }
    }
    #[cfg(feature = "rerun")]
    let recording = cfg
        .rrd
        .as_deref()
        .map(|p| super::rerun::Recording::create(p, &cfg.classes))
        .transpose()?;
    let per_frame: Vec<(bool, Vec<DetectionRecord>)> = ids
        .par_iter()
        .enumerate()
        .map(|(_step, id)| {
            // The recording shows every frame's scan, not only those with detections.
            let frame = load_frame(&cfg.root, &cfg.det_dir, id, cfg.rrd.is_some())?;
            let recs = frame_records(&frame, &cfg.classes, &cfg.matching)?;
            #[cfg(feature = "rerun")]
            if let Some(r) = &recording {
                r.frame(_step, &frame, &recs)?;
            }
            progress();
            Ok((frame.has_sidecar, recs))
        })
        .collect::<Result<Vec<_>>>()?;
    let frames_with_sidecar = per_frame.iter().filter(|p| p.0).count();
    if frames_with_sidecar == 0 {
        return Err(ExplainError::NoSidecars {
            path: cfg.det_dir.clone(),
            frames: ids.len(),
        });
    }
    let records: Vec<DetectionRecord> = per_frame.into_iter().flat_map(|p| p.1).collect();

    std::fs::create_dir_all(cfg.out_dir.join("samples")).map_err(|e| ExplainError::Io {
        op: "create directory",
        path: cfg.out_dir.join("samples"),
        source: e,
    })?;
    let bins = stats::distance_bins(&records, cfg.bin_width);
    let claims = stats::claims(&records);
    let cal = calibration(&records);
    let figures = Figures {
        variance_vs_distance: "variance_vs_distance.png".into(),
        variance_vs_iou: "variance_vs_iou.png".into(),
        kld_ud_vs_distance: "kld_ud_vs_distance.png".into(),
        kld_r_vs_kld_ud: "kld_r_vs_kld_ud.png".into(),
        reliability: "reliability.png".into(),
    };
    let out = |name: &str| cfg.out_dir.join(name);
    let mut files = Vec::new();
    plots::variance_vs_distance(&bins, &out(&figures.variance_vs_distance))?;
    plots::variance_vs_iou(
        &records,
        &claims.variance_falls_with_iou.all,
        &out(&figures.variance_vs_iou),
    )?;
    plots::kld_ud_vs_distance(&records, &out(&figures.kld_ud_vs_distance))?;
    plots::kld_r_vs_kld_ud(&records, &out(&figures.kld_r_vs_kld_ud))?;
    plots::reliability(&cal, &out(&figures.reliability))?;
    for f in [
        &figures.variance_vs_distance,
        &figures.variance_vs_iou,
        &figures.kld_ud_vs_distance,
        &figures.kld_r_vs_kld_ud,
        &figures.reliability,
    ] {
        files.push(out(f));
    }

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
            let file = format!("samples/{}_{}.png", r.frame, r.index);
            let view = SampleView {
                record: r.clone(),
                gt,
                points,
                context,
            };
            plots::sample_view(&view, &out(&file))?;
            files.push(out(&file));
            samples.push(SampleInfo {
                frame: r.frame.clone(),
                index: r.index,
                reason: why.clone(),
                kld_ud: r.kld_ud.value(),
                kld_r: r.kld_r.value(),
                difficulty: r.difficulty,
                iou: r.iou,
                file,
            });
        }
    }

    // In the order they were chosen (low KLD-UD by difficulty first), not by frame.
    samples.sort_by_key(|s| {
        chosen
            .iter()
            .position(|(i, _)| records[*i].frame == s.frame && records[*i].index == s.index)
    });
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
        calibration: cal,
        figures,
        samples,
    };
    write_json(&out("summary.json"), &summary)?;
    write_json(&out("detections.json"), &records)?;
    write_atomic(
        &out("summary.md"),
        summary::to_markdown(&summary).as_bytes(),
    )?;
    files.extend([
        out("summary.json"),
        out("detections.json"),
        out("summary.md"),
    ]);
    #[cfg(feature = "rerun")]
    if let Some(r) = recording {
        files.push(r.finish()?);
    }
    Ok(ExplainOutput {
        summary,
        records,
        files,
    })
}
