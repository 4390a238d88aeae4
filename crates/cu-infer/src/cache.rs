//! A detection cache: a directory of `cu detect` outputs (`<id>.txt`, `<id>.json`) with a
//! manifest, `cu-cache.json`, that says what each frame's outputs were computed from. A frame
//! is detected again only when something it depends on changed:
//!
//! - the model: the bundle's digest ([`crate::bundle::bundle_digest`]: `model.json`, its
//!   calibration included, `rpn.onnx` and `rcnn.onnx`) and the score threshold;
//! - the code: this build's [`crate::CODE_IDENTITY`], a digest of the sources of its pre-
//!   and post-processing and of `Cargo.lock`, so a code change detects every frame again;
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
pub const MANIFEST_VERSION: u32 = 2;

/// What every frame's outputs depend on beyond its own files.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CacheKey {
    /// The code identity of the cu that detected ([`crate::CODE_IDENTITY`]).
    pub code: String,
    /// The bundle's digest ([`cu_core::sidecar::BundleDigest::bundle`]).
    pub bundle: String,
    /// The score threshold detections were kept at.
    pub score_threshold: f64,
}

impl CacheKey {
    /// The key of a detector's runs with this build's code.
    pub fn of(det: &Detector) -> Self {
        Self::new(det.bundle(), det.score_threshold(), crate::CODE_IDENTITY)
    }

    /// The key of `bundle` at `score_threshold` with the code identity `code`.
    pub fn new(bundle: &crate::Bundle, score_threshold: f64, code: &str) -> Self {
        Self {
            code: code.to_string(),
            bundle: bundle.digest.bundle.clone(),
            score_threshold,
        }
    }

    /// What differs between the key `self` (the manifest's) and `now`, in words.
    pub fn changes(&self, now: &Self) -> Vec<&'static str> {
        let mut v = Vec::new();
        if self.bundle != now.bundle {
            v.push("the model or its calibration");
        }
        if self.score_threshold.to_bits() != now.score_threshold.to_bits() {
            v.push("the score threshold");
        }
        if self.code != now.code {
            v.push("cu's code (its pre- or post-processing)");
        }
        v
    }

    /// A short hex digest of the key (names default cache directories).
    pub fn digest(&self) -> String {
        let text = format!("{}|{}|{}", self.code, self.bundle, self.score_threshold);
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
        Ok(m) => (
            None,
            Some(format!("{} changed", m.key.changes(key).join(", "))),
        ),
        Err(e) => (
            None,
            Some(format!("unreadable manifest {} ({e})", path.display())),
        ),
    }
}

/// Which frames of a cache directory are valid for a key, and which must be detected.
struct Plan {
    /// Valid frames, kept.
    frames: BTreeMap<String, FrameEntry>,
    /// The jobs to detect, in job order.
    todo: Vec<FrameJob>,
    /// The manifest's frames when it belongs to the key (others' jobs stay valid).
    old_frames: BTreeMap<String, FrameEntry>,
    /// Why a manifest there was not used.
    stale_reason: Option<String>,
}

fn plan(jobs: &[FrameJob], dir: &Path, key: &CacheKey) -> Plan {
    let (old, stale_reason) = read_manifest(dir, key);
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
    Plan {
        frames,
        todo,
        old_frames,
        stale_reason,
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
    let Plan {
        mut frames,
        todo,
        old_frames,
        stale_reason,
    } = plan(jobs, dir, &key);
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

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    /// A cache directory with a frame's inputs and outputs and a manifest that holds them
    /// under `key`.
    fn cached_dir(tmp: &Path, key: &CacheKey) -> Vec<FrameJob> {
        let jobs: Vec<FrameJob> = ["000001", "000002"]
            .iter()
            .map(|id| {
                let velodyne = tmp.join(format!("{id}.bin"));
                let calib = tmp.join(format!("{id}.calib.txt"));
                std::fs::write(&velodyne, [0u8; 16]).unwrap();
                std::fs::write(&calib, "P2: 1").unwrap();
                std::fs::write(tmp.join(format!("out/{id}.txt")), "").unwrap();
                std::fs::write(tmp.join(format!("out/{id}.json")), "{}").unwrap();
                FrameJob { velodyne, calib }
            })
            .collect();
        let out = tmp.join("out");
        let frames = jobs
            .iter()
            .map(|j| (frame_id(&j.velodyne), FrameEntry::now(j, &out).unwrap()))
            .collect();
        let m = Manifest {
            version: MANIFEST_VERSION,
            key: key.clone(),
            frames,
        };
        std::fs::write(out.join(MANIFEST), serde_json::to_vec(&m).unwrap()).unwrap();
        jobs
    }

    fn key(code: &str) -> CacheKey {
        CacheKey {
            code: code.into(),
            bundle: "b".repeat(64),
            score_threshold: 0.3,
        }
    }

    #[test]
    fn a_changed_post_processing_invalidates_every_cached_frame() {
        let tmp = tempfile::tempdir().unwrap();
        std::fs::create_dir_all(tmp.path().join("out")).unwrap();
        let jobs = cached_dir(tmp.path(), &key("code-before"));
        let out = tmp.path().join("out");
        // The same code: both frames are reused.
        let same = plan(&jobs, &out, &key("code-before"));
        assert_eq!((same.frames.len(), same.todo.len()), (2, 0));
        assert_eq!(same.stale_reason, None);
        // Another code identity (an edited post-processing): both are detected again.
        let changed = plan(&jobs, &out, &key("code-after"));
        assert_eq!((changed.frames.len(), changed.todo.len()), (0, 2));
        assert!(changed.old_frames.is_empty());
        let why = changed.stale_reason.unwrap();
        assert!(why.contains("cu's code"), "{why}");
        assert!(!why.contains("model"), "{why}");
        // Another bundle digest: the reason names the model.
        let mut other = key("code-before");
        other.bundle = "c".repeat(64);
        let why = plan(&jobs, &out, &other).stale_reason.unwrap();
        assert_eq!(why, "the model or its calibration changed");
    }

    #[test]
    fn the_build_identity_is_part_of_the_key() {
        assert_ne!(crate::CODE_IDENTITY, env!("CARGO_PKG_VERSION"));
        let a = key(crate::CODE_IDENTITY);
        let b = key("0123456789abcdef");
        assert_ne!(a.digest(), b.digest());
    }
}
