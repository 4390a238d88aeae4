//! Loading ground truth and result files of a split from a KITTI object root.

use crate::kitti_ap::FrameData;
use cu_core::kitti::{
    Object, implausible_size, parse_objects, read_objects_with_lines, read_split,
};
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
    /// A class name that is not one of the evaluated classes.
    #[error("unknown class {name:?} in --classes (known: Car, Pedestrian, Cyclist)")]
    UnknownClass {
        /// The name as given.
        name: String,
    },
    /// No class to evaluate.
    #[error("--classes names no class")]
    NoClass,
    /// The split names no frame.
    #[error("the split lists no frame: {}", path.display())]
    EmptySplit {
        /// The split list.
        path: PathBuf,
    },
}

/// A label file with boxes of a size that makes no sense (zero, negative or absurd h, w or
/// l: [`cu_core::kitti::implausible_size`]). They are evaluated as they are, as the official
/// devkit does; the CLI warns once per file.
#[derive(Debug, Clone, PartialEq)]
pub struct LabelWarning {
    /// The label file.
    pub path: PathBuf,
    /// The first such line, 1-based.
    pub line: usize,
    /// What is wrong with that line's box.
    pub msg: String,
    /// How many lines of the file have such a box.
    pub count: usize,
}

/// The warning as `cu eval` prints it: the first line's problem, how many more lines of the
/// file have one, and the file and line.
impl std::fmt::Display for LabelWarning {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let more = match self.count {
            1 => String::new(),
            n => format!(" (and {} more lines of this file)", n - 1),
        };
        write!(
            f,
            "{}{more}; evaluated as it is, as the devkit does: {}:{}",
            self.msg,
            self.path.display(),
            self.line
        )
    }
}

/// The frames of a split, as [`load_split`] loaded them.
#[derive(Debug, Clone)]
pub struct LoadedSplit {
    /// Frame ids, in split order.
    pub ids: Vec<String>,
    /// Ground truth and detections per frame, in split order.
    pub frames: Vec<FrameData>,
    /// Label files with implausible box sizes, in split order (at most one per file).
    pub warnings: Vec<LabelWarning>,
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
    let s = load_split(root, split_file, pred_dir, progress)?;
    Ok((s.ids, s.frames))
}

/// [`load_frames`], with the label files whose boxes have implausible sizes.
pub fn load_split(
    root: &Path,
    split_file: &Path,
    pred_dir: &Path,
    progress: &(dyn Fn() + Sync),
) -> Result<LoadedSplit, EvalError> {
    let ids = read_split(split_file)?;
    if ids.is_empty() {
        return Err(EvalError::EmptySplit {
            path: split_file.to_path_buf(),
        });
    }
    let root = KittiRoot::new(root);
    let loaded = ids
        .par_iter()
        .map(|id| {
            let label = root.label(id);
            let gt = read_objects_with_lines(&label)?;
            let warning = first_implausible(&label, &gt);
            let det = read_results(&pred_dir.join(format!("{id}.txt")))?;
            progress();
            let gt = gt.into_iter().map(|(_, o)| o).collect();
            Ok((FrameData { gt, det }, warning))
        })
        .collect::<Result<Vec<_>, EvalError>>()?;
    let mut frames = Vec::with_capacity(loaded.len());
    let mut warnings = Vec::new();
    for (f, w) in loaded {
        frames.push(f);
        warnings.extend(w);
    }
    Ok(LoadedSplit {
        ids,
        frames,
        warnings,
    })
}

fn first_implausible(path: &Path, objects: &[(usize, Object)]) -> Option<LabelWarning> {
    let mut bad = objects
        .iter()
        .filter_map(|(line, o)| implausible_size(o).map(|m| (*line, m)));
    let (line, msg) = bad.next()?;
    Some(LabelWarning {
        path: path.to_path_buf(),
        line,
        msg,
        count: 1 + bad.count(),
    })
}

/// Reads a result file (every line with a score); a missing file is an empty one.
pub(crate) fn read_results(path: &Path) -> Result<Vec<cu_core::kitti::Object>, EvalError> {
    let text = match std::fs::read(path) {
        Ok(b) => cu_core::kitti::decode_text(path, b)?,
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
