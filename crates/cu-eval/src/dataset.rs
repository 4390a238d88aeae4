//! Loading ground truth and result files of a split from a KITTI object root.

use crate::kitti_ap::FrameData;
use cu_core::kitti::{parse_objects, read_objects, read_split};
use cu_core::{CoreError, KittiRoot};
use rayon::prelude::*;
use std::path::{Path, PathBuf};

/// Errors of loading an evaluation's inputs.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// A file is missing, unreadable or malformed.
    #[error(transparent)]
    Core(#[from] CoreError),
    /// A result line has no score (result files need 16 fields).
    #[error("result line has 15 fields, a 16th (the score) is required: {}:{line}", path.display())]
    MissingScore {
        /// The result file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
    },
    /// The split names no frame.
    #[error("the split lists no frame: {}", path.display())]
    EmptySplit {
        /// The split list.
        path: PathBuf,
    },
}

/// Loads the frames of a split: ground truth from `ROOT/training/label_2/<id>.txt`
/// (required) and detections from `<pred_dir>/<id>.txt` (a missing file means no
/// detections; files of ids outside the split are never read). Frames are read in
/// parallel; `progress` is called once per loaded frame.
pub fn load_frames(
    root: &Path,
    split_file: &Path,
    pred_dir: &Path,
    progress: &(dyn Fn() + Sync),
) -> Result<(Vec<String>, Vec<FrameData>), EvalError> {
    let ids = read_split(split_file)?;
    if ids.is_empty() {
        return Err(EvalError::EmptySplit {
            path: split_file.to_path_buf(),
        });
    }
    let root = KittiRoot::new(root);
    let frames = ids
        .par_iter()
        .map(|id| {
            let gt = read_objects(&root.label(id))?;
            let det = read_results(&pred_dir.join(format!("{id}.txt")))?;
            progress();
            Ok(FrameData { gt, det })
        })
        .collect::<Result<Vec<_>, EvalError>>()?;
    Ok((ids, frames))
}

/// Reads a result file (every line with a score); a missing file is an empty one.
pub(crate) fn read_results(path: &Path) -> Result<Vec<cu_core::kitti::Object>, EvalError> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(CoreError::io("read", path, e).into()),
    };
    let objs = parse_objects(&text, path)?;
    if let Some(pos) = objs.iter().position(|o| o.score.is_none()) {
        // Report the line of the first object without a score (blank lines are skipped).
        let line = text
            .lines()
            .enumerate()
            .filter(|(_, l)| !l.trim().is_empty())
            .nth(pos)
            .map_or(pos + 1, |(i, _)| i + 1);
        return Err(EvalError::MissingScore {
            path: path.to_path_buf(),
            line,
        });
    }
    Ok(objs)
}
