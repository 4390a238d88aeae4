//! Subsets of a dataset (`cu synth --only`): which frames of the full run to write.
//!
//! Every frame derives from `(seed, frame index)` alone, so the frames of a subset are
//! byte-identical to the same frames of the full run (same `frames`, `seed`,
//! `val_fraction`, sensor, labels, calibration and layouts). A selection is either the
//! first frames of the splits ([`FrameSelection::Splits`], `val:500`, `train:N,val:M`) or an
//! id list file ([`FrameSelection::List`], one 6-digit id a line, e.g. a full run's
//! `ImageSets/val.txt`).

use crate::error::SimError;
use std::path::{Path, PathBuf};

/// One id of an id list file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ListedFrame {
    /// The frame index (`000042` -> 42).
    pub index: usize,
    /// The 1-based line of the file it is on.
    pub line: usize,
}

/// The frames of an id list file, in file order.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct IdList {
    /// The file (named in errors).
    pub path: PathBuf,
    /// Its ids, at least one, no duplicates.
    pub frames: Vec<ListedFrame>,
}

/// Which frames of a dataset a run writes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum FrameSelection {
    /// The first `train` frames of the train split and the first `val` frames of the val
    /// split, in index order (`None`: no frame of that split). Besides `train.txt`,
    /// `val.txt` and `trainval.txt`, the run writes `ImageSets/train<N>.txt` and
    /// `ImageSets/val<M>.txt` for the splits asked for.
    Splits {
        /// Frames of the train split (`train:N`).
        train: Option<usize>,
        /// Frames of the val split (`val:M`).
        val: Option<usize>,
    },
    /// The frames of an id list file.
    List(IdList),
}

fn bad(path: &Path, line: usize, msg: impl Into<String>) -> SimError {
    SimError::Core(cu_core::CoreError::Parse {
        path: path.to_path_buf(),
        line,
        msg: msg.into(),
    })
}

impl FrameSelection {
    /// Parses a `--only` SPEC: `train:N`, `val:M` or both separated by a comma
    /// (`train:N,val:M`, N and M at least 1) when it starts with `train:` or `val:`;
    /// anything else is the path of an id list file, read now ([`FrameSelection::parse_list`];
    /// write `./val:3` for a file of that name).
    ///
    /// ```
    /// use cu_sim::FrameSelection;
    ///
    /// assert_eq!(
    ///     FrameSelection::parse("train:20,val:5")?,
    ///     FrameSelection::Splits { train: Some(20), val: Some(5) }
    /// );
    /// assert!(FrameSelection::parse("val:0").is_err());
    /// # Ok::<(), cu_sim::SimError>(())
    /// ```
    pub fn parse(spec: &str) -> Result<Self, SimError> {
        let s = spec.trim();
        if s.starts_with("train:") || s.starts_with("val:") {
            Self::parse_splits(s)
        } else {
            let path = Path::new(spec);
            let text = std::fs::read_to_string(path)
                .map_err(|e| SimError::io("read the id list", path, e))?;
            Self::parse_list(&text, path)
        }
    }

    fn parse_splits(s: &str) -> Result<Self, SimError> {
        let (mut train, mut val) = (None, None);
        for part in s.split(',') {
            let part = part.trim();
            let err = |why: &str| {
                SimError::Config(format!(
                    "--only {s:?}: {why} (expected train:N, val:M, train:N,val:M or an id list file)"
                ))
            };
            let Some((name, n)) = part.split_once(':') else {
                return Err(err(&format!("{part:?} is not split:N")));
            };
            let n: usize = n
                .trim()
                .parse()
                .map_err(|_| err(&format!("{:?} is not a frame count", n.trim())))?;
            if n == 0 {
                return Err(err("a frame count must be at least 1"));
            }
            let slot = match name.trim() {
                "train" => &mut train,
                "val" => &mut val,
                other => return Err(err(&format!("unknown split {other:?}"))),
            };
            if slot.replace(n).is_some() {
                return Err(err(&format!("split {:?} given twice", name.trim())));
            }
        }
        Ok(Self::Splits { train, val })
    }

    /// Parses the text of an id list file: one frame id a line, the 6-digit zero-padded
    /// frame index `cu synth` names its files by (`000042`; [`crate::frame_id`]); blank
    /// lines and surrounding whitespace are ignored. A malformed or duplicate id, or a file
    /// without ids, is an error naming `path` (and the line).
    pub fn parse_list(text: &str, path: &Path) -> Result<Self, SimError> {
        let text = text.strip_prefix('\u{feff}').unwrap_or(text);
        let mut frames: Vec<ListedFrame> = Vec::new();
        let mut first_line = std::collections::HashMap::new();
        for (i, raw) in text.lines().enumerate() {
            let line = i + 1;
            let id = raw.trim();
            if id.is_empty() {
                continue;
            }
            let index = id
                .parse::<usize>()
                .ok()
                .filter(|&n| id.bytes().all(|b| b.is_ascii_digit()) && crate::frame_id(n) == id);
            let Some(index) = index else {
                let shown: String = id.chars().take(40).collect();
                return Err(bad(
                    path,
                    line,
                    format!("not a frame id (6 digits, as 000042): {shown:?}"),
                ));
            };
            if let Some(first) = first_line.insert(index, line) {
                return Err(bad(
                    path,
                    line,
                    format!("duplicate frame id {id} (first on line {first})"),
                ));
            }
            frames.push(ListedFrame { index, line });
        }
        if frames.is_empty() {
            return Err(SimError::Core(cu_core::CoreError::Format {
                path: path.to_path_buf(),
                msg: "the id list has no frame id".into(),
            }));
        }
        Ok(Self::List(IdList {
            path: path.to_path_buf(),
            frames,
        }))
    }

    /// The frame indices this selection picks from a dataset of `frames` frames whose
    /// frame `i` is in val when `is_val(i)`, ascending. Errors: a listed id outside
    /// `0..frames` (naming the file and line), a split asked for more frames than it has.
    pub fn resolve(
        &self,
        frames: usize,
        is_val: impl Fn(usize) -> bool,
    ) -> Result<Vec<usize>, SimError> {
        match self {
            Self::List(list) => {
                let mut out = Vec::with_capacity(list.frames.len());
                for f in &list.frames {
                    if f.index >= frames {
                        return Err(bad(
                            &list.path,
                            f.line,
                            format!(
                                "frame id {} is outside the dataset's frames 0..{frames}",
                                crate::frame_id(f.index)
                            ),
                        ));
                    }
                    out.push(f.index);
                }
                out.sort_unstable();
                Ok(out)
            }
            Self::Splits { train, val } => {
                let (want_t, want_v) = (train.unwrap_or(0), val.unwrap_or(0));
                let (mut n_t, mut n_v) = (0, 0);
                let mut out = Vec::with_capacity(want_t + want_v);
                for i in 0..frames {
                    if n_t == want_t && n_v == want_v {
                        break;
                    }
                    if is_val(i) {
                        if n_v < want_v {
                            n_v += 1;
                            out.push(i);
                        }
                    } else if n_t < want_t {
                        n_t += 1;
                        out.push(i);
                    }
                }
                for (name, want, got) in [("train", want_t, n_t), ("val", want_v, n_v)] {
                    if got < want {
                        let total = (0..frames)
                            .filter(|&i| is_val(i) == (name == "val"))
                            .count();
                        return Err(SimError::Config(format!(
                            "--only {name}:{want} asks for more frames than the {name} split \
                             of {frames} frames has ({total})"
                        )));
                    }
                }
                Ok(out)
            }
        }
    }

    /// The extra split lists a run with this selection writes besides `train`, `val` and
    /// `trainval`: `(name, split)` with `split` true for val (`val500`, `train1000`).
    pub fn extra_lists(&self) -> Vec<(String, bool)> {
        match self {
            Self::List(_) => Vec::new(),
            Self::Splits { train, val } => {
                let mut out = Vec::new();
                if let Some(n) = train {
                    out.push((format!("train{n}"), false));
                }
                if let Some(n) = val {
                    out.push((format!("val{n}"), true));
                }
                out
            }
        }
    }
}
