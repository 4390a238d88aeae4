//! A detection cache: a directory of `cu detect` outputs (`<id>.txt`, `<id>.json`) with a
//! manifest, `cu-cache.json`, that says what each frame's outputs were computed from. A frame
//! is detected again only when something it depends on changed:
//!
//! - the model: the sha256 of `model.json` (its calibration included), `rpn.onnx` and
//!   `rcnn.onnx`, the score threshold and this crate's version (its pre- and
//!   post-processing);
//! - the frame's inputs: the size and modification time of its scan, its calib and its
//!   image when there is one;
//! - its outputs: both files are there, with the size and modification time the manifest
//!   recorded when they were written (a file edited or removed since is detected again).
//!
//! The manifest is rewritten (atomically) after every run, with the frames that are valid at
//! its end: a run that was interrupted or failed on some frames keeps the others.

use crate::detector::Detector;
use crate::error::{InferError, Result};
use crate::files::{self, FrameJob, FrameReport};
use cu_core::kitti;
use cu_core::layout::frame_id;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

/// The manifest's file name inside a cache directory.
pub const MANIFEST: &str = "cu-cache.json";
/// The manifest's format version.
pub const MANIFEST_VERSION: u32 = 1;

/// What every frame's outputs depend on beyond its own files.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CacheKey {
    /// The version of cu-infer that detected (its pre- and post-processing).
    pub cu_infer: String,
    /// sha256 of the bundle's `model.json` bytes.
    pub model_json: String,
    /// sha256 of `rpn.onnx`.
    pub rpn: String,
    /// sha256 of `rcnn.onnx`.
    pub rcnn: String,
    /// The score threshold detections were kept at.
    pub score_threshold: f64,
}

impl CacheKey {
    /// The key of a detector's runs.
    pub fn of(det: &Detector) -> Self {
        let b = det.bundle();
        Self {
            cu_infer: env!("CARGO_PKG_VERSION").to_string(),
            model_json: b.json_sha256.clone(),
            rpn: b.model.sha256.rpn.to_ascii_lowercase(),
            rcnn: b.model.sha256.rcnn.to_ascii_lowercase(),
            score_threshold: det.score_threshold(),
        }
    }

    /// A short hex digest of the key (names default cache directories).
    pub fn digest(&self) -> String {
        let text = format!(
            "{}|{}|{}|{}|{}",
            self.cu_infer, self.model_json, self.rpn, self.rcnn, self.score_threshold
        );
        crate::bundle::sha256_hex(text.as_bytes())
            .chars()
            .take(12)
            .collect()
    }
}

/// The size and modification time of a file (`None`: absent).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Stamp {
    /// Bytes.
    pub size: u64,
    /// Nanoseconds since the Unix epoch.
    pub mtime_ns: u64,
}

impl Stamp {
    /// The stamp of `path`, or `None` if it cannot be read.
    pub fn of(path: &Path) -> Option<Self> {
        let m = std::fs::metadata(path).ok()?;
        let mtime = m.modified().ok()?;
        let ns = mtime.duration_since(std::time::UNIX_EPOCH).ok()?.as_nanos();
        Some(Self {
            size: m.len(),
            mtime_ns: u64::try_from(ns).ok()?,
        })
    }
}

/// What one cached frame was computed from and wrote.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameEntry {
    /// The scan.
    pub velodyne: Stamp,
    /// Its calib.
    pub calib: Stamp,
    /// Its image (`None`: there was none).
    pub image: Option<Stamp>,
    /// `<id>.txt` as written.
    pub kitti: Stamp,
    /// `<id>.json` as written.
    pub json: Stamp,
}

impl FrameEntry {
    /// The entry of a frame as it is on disk now (`None` if a file is missing).
    fn now(job: &FrameJob, dir: &Path) -> Option<Self> {
        let id = frame_id(&job.velodyne);
        Some(Self {
            velodyne: Stamp::of(&job.velodyne)?,
            calib: Stamp::of(&job.calib)?,
            image: Stamp::of(&cu_core::layout::image_beside(&job.velodyne)),
            kitti: Stamp::of(&dir.join(format!("{id}.txt")))?,
            json: Stamp::of(&dir.join(format!("{id}.json")))?,
        })
    }
}

/// The manifest of a cache directory.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// [`MANIFEST_VERSION`].
    pub version: u32,
    /// What the frames depend on.
    pub key: CacheKey,
    /// Per frame id, what its outputs were computed from.
    pub frames: BTreeMap<String, FrameEntry>,
}

/// What [`detect_cached`] did.
#[derive(Debug)]
pub struct CachedRun {
    /// The cache directory.
    pub dir: PathBuf,
    /// Frames whose outputs were valid and kept.
    pub reused: usize,
    /// Why the others were detected again (`None`: nothing was cached), for the user.
    pub stale_reason: Option<String>,
    /// The frames detected in this run, in job order.
    pub reports: Vec<FrameReport>,
}

/// Reads the manifest of `dir` if it is there and belongs to `key`; otherwise `None`, with
/// the reason when there was a manifest.
fn read_manifest(dir: &Path, key: &CacheKey) -> (Option<Manifest>, Option<String>) {
    let path = dir.join(MANIFEST);
    let Ok(bytes) = std::fs::read(&path) else {
        return (None, None);
    };
    match serde_json::from_slice::<Manifest>(&bytes) {
        Ok(m) if m.version == MANIFEST_VERSION && &m.key == key => (Some(m), None),
        Ok(m) if m.version != MANIFEST_VERSION => (
            None,
            Some(format!(
                "manifest version {} (this cu writes {MANIFEST_VERSION})",
                m.version
            )),
        ),
        Ok(_) => (
            None,
            Some("the model, its calibration, the score threshold or cu changed".to_string()),
        ),
        Err(e) => (
            None,
            Some(format!("unreadable manifest {} ({e})", path.display())),
        ),
    }
}

/// Detects the jobs whose outputs in `dir` are not valid (see the module's documentation),
/// `threads` frames at a time, stopping early once `stop` is set; keeps the others; then
/// rewrites the manifest. `on_done` is called after each frame detected.
///
/// # Errors
/// Only if the directory cannot be created or the manifest cannot be written; a frame that
/// fails is in [`CachedRun::reports`].
pub fn detect_cached(
    det: &Detector,
    jobs: &[FrameJob],
    dir: &Path,
    threads: usize,
    stop: &AtomicBool,
    on_done: &(dyn Fn(&FrameReport) + Sync),
) -> Result<CachedRun> {
    let key = CacheKey::of(det);
    let (old, stale_reason) = read_manifest(dir, &key);
    let old_frames = old.map(|m| m.frames).unwrap_or_default();
    let mut frames: BTreeMap<String, FrameEntry> = BTreeMap::new();
    let mut todo = Vec::new();
    for job in jobs {
        let id = frame_id(&job.velodyne);
        match (old_frames.get(&id), FrameEntry::now(job, dir)) {
            (Some(was), Some(now)) if *was == now => {
                frames.insert(id, now);
            }
            _ => todo.push(job.clone()),
        }
    }
    let reused = frames.len();
    let reports = files::run_frames_until(det, &todo, dir, threads, stop, on_done)?;
    for r in &reports {
        if r.result.is_ok()
            && let Some(now) = FrameEntry::now(&r.job, dir)
        {
            frames.insert(r.id.clone(), now);
        }
    }
    // Frames of other jobs (another split into the same directory) stay valid as they were.
    for (id, e) in old_frames {
        frames.entry(id).or_insert(e);
    }
    let manifest = Manifest {
        version: MANIFEST_VERSION,
        key,
        frames,
    };
    let path = dir.join(MANIFEST);
    let text = serde_json::to_vec_pretty(&manifest).map_err(|e| InferError::Input {
        msg: format!("cannot serialise the cache manifest ({e})"),
        path: path.clone(),
    })?;
    kitti::write_atomic(&path, &text)?;
    Ok(CachedRun {
        dir: dir.to_path_buf(),
        reused,
        stale_reason: if reused == 0 { stale_reason } else { None },
        reports,
    })
}

/// The default cache directory of a split of a KITTI root for a detector:
/// `$XDG_CACHE_HOME/cu/detections/<split>-<digest>` (or `$HOME/.cache/...`), the digest
/// covering the root's absolute path and the [`CacheKey`]. `None` if neither variable is set.
pub fn default_dir(root: &Path, split_name: &str, det: &Detector) -> Option<PathBuf> {
    let base = std::env::var_os("XDG_CACHE_HOME")
        .filter(|v| !v.is_empty())
        .map(PathBuf::from)
        .or_else(|| {
            std::env::var_os("HOME")
                .filter(|v| !v.is_empty())
                .map(|h| PathBuf::from(h).join(".cache"))
        })?;
    let abs = std::fs::canonicalize(root).unwrap_or_else(|_| root.to_path_buf());
    let text = format!("{}|{}", abs.display(), CacheKey::of(det).digest());
    let digest: String = crate::bundle::sha256_hex(text.as_bytes())
        .chars()
        .take(12)
        .collect();
    Some(
        base.join("cu")
            .join("detections")
            .join(format!("{split_name}-{digest}")),
    )
}
