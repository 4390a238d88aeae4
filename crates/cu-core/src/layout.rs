//! The KITTI object layout, in one place: which file of a dataset root holds what.
//!
//! ```text
//! ROOT/training/velodyne/<id>.bin   scans (x y z reflectance, f32 little endian)
//! ROOT/training/calib/<id>.txt      calibrations (P0..P3, R0_rect, Tr_velo_to_cam)
//! ROOT/training/label_2/<id>.txt    labels (15 fields a line)
//! ROOT/training/image_2/<id>.png    images of the left colour camera (optional)
//! ROOT/ImageSets/<split>.txt        split lists, one id a line
//! ```
//!
//! A scan outside a root follows the "beside" rule: `DIR/velodyne/<id>.bin` has its
//! calibration in `DIR/calib/<id>.txt` and its image in `DIR/image_2/<id>.png`
//! ([`calib_beside`], [`image_beside`]). Frame ids are file stems ([`frame_id`]); generated
//! datasets name frame `i` with six digits ([`index_id`]).
//!
//! The Python side (`models/src/cumodels/layout.py`) mirrors these names; its tests compare
//! them with this file's constants.

use crate::error::{CoreError, Result};
use std::path::{Path, PathBuf};

/// The directory of the frames under a root.
pub const TRAINING_DIR: &str = "training";
/// The scans' directory (under [`TRAINING_DIR`]).
pub const VELODYNE_DIR: &str = "velodyne";
/// The calibrations' directory.
pub const CALIB_DIR: &str = "calib";
/// The labels' directory.
pub const LABEL_DIR: &str = "label_2";
/// The images' directory.
pub const IMAGE_DIR: &str = "image_2";
/// The split lists' directory (directly under the root).
pub const SPLITS_DIR: &str = "ImageSets";

/// The files of one frame of a [`KittiRoot`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FrameFiles {
    /// The frame id (`000042`).
    pub id: String,
    /// `ROOT/training/velodyne/<id>.bin`.
    pub velodyne: PathBuf,
    /// `ROOT/training/calib/<id>.txt`.
    pub calib: PathBuf,
    /// `ROOT/training/label_2/<id>.txt`.
    pub label: PathBuf,
    /// `ROOT/training/image_2/<id>.png` (may not exist).
    pub image: PathBuf,
}

/// A KITTI object dataset root (see the [module docs](self) for the layout).
///
/// ```
/// use cu_core::KittiRoot;
/// use std::path::Path;
///
/// let root = KittiRoot::new("/data/kitti");
/// let f = root.frame("000042");
/// assert_eq!(f.velodyne, Path::new("/data/kitti/training/velodyne/000042.bin"));
/// assert_eq!(f.label, Path::new("/data/kitti/training/label_2/000042.txt"));
/// assert_eq!(root.split_list("val"), Path::new("/data/kitti/ImageSets/val.txt"));
/// ```
///
/// Building one touches no file; [`KittiRoot::open`] also checks that the root is a
/// directory, and [`KittiRoot::split_file`] that a split exists.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct KittiRoot {
    root: PathBuf,
}

impl KittiRoot {
    /// The layout under `root` (nothing is checked).
    pub fn new(root: impl Into<PathBuf>) -> Self {
        Self { root: root.into() }
    }

    /// The layout under `root`, which must be a directory.
    ///
    /// # Errors
    /// [`CoreError::Format`] naming `root` when it is not a directory.
    pub fn open(root: impl Into<PathBuf>) -> Result<Self> {
        let root = root.into();
        if !root.is_dir() {
            return Err(CoreError::Format {
                path: root,
                msg: "dataset root is not a directory".into(),
            });
        }
        Ok(Self { root })
    }

    /// The root itself.
    pub fn path(&self) -> &Path {
        &self.root
    }

    /// `ROOT/training`.
    pub fn training_dir(&self) -> PathBuf {
        self.root.join(TRAINING_DIR)
    }

    /// `ROOT/training/velodyne`.
    pub fn velodyne_dir(&self) -> PathBuf {
        self.training_dir().join(VELODYNE_DIR)
    }

    /// `ROOT/training/calib`.
    pub fn calib_dir(&self) -> PathBuf {
        self.training_dir().join(CALIB_DIR)
    }

    /// `ROOT/training/label_2`.
    pub fn label_dir(&self) -> PathBuf {
        self.training_dir().join(LABEL_DIR)
    }

    /// `ROOT/training/image_2`.
    pub fn image_dir(&self) -> PathBuf {
        self.training_dir().join(IMAGE_DIR)
    }

    /// `ROOT/ImageSets`.
    pub fn splits_dir(&self) -> PathBuf {
        self.root.join(SPLITS_DIR)
    }

    /// `ROOT/training/velodyne/<id>.bin`.
    pub fn velodyne(&self, id: &str) -> PathBuf {
        self.velodyne_dir().join(format!("{id}.bin"))
    }

    /// `ROOT/training/calib/<id>.txt`.
    pub fn calib(&self, id: &str) -> PathBuf {
        self.calib_dir().join(format!("{id}.txt"))
    }

    /// `ROOT/training/label_2/<id>.txt`.
    pub fn label(&self, id: &str) -> PathBuf {
        self.label_dir().join(format!("{id}.txt"))
    }

    /// `ROOT/training/image_2/<id>.png`.
    pub fn image(&self, id: &str) -> PathBuf {
        self.image_dir().join(format!("{id}.png"))
    }

    /// Every file of frame `id`.
    pub fn frame(&self, id: &str) -> FrameFiles {
        FrameFiles {
            id: id.to_string(),
            velodyne: self.velodyne(id),
            calib: self.calib(id),
            label: self.label(id),
            image: self.image(id),
        }
    }

    /// `ROOT/ImageSets/<name>.txt`.
    pub fn split_list(&self, name: &str) -> PathBuf {
        self.splits_dir().join(format!("{name}.txt"))
    }

    /// The id list of `split`: `split` itself when it is an existing file, else
    /// `ROOT/ImageSets/<split>.txt` (which may not exist; see [`KittiRoot::split_file`]).
    pub fn resolve_split(&self, split: &str) -> PathBuf {
        let as_path = Path::new(split);
        if as_path.is_file() {
            as_path.to_path_buf()
        } else {
            self.split_list(split)
        }
    }

    /// [`KittiRoot::resolve_split`], checked to exist.
    ///
    /// # Errors
    /// [`CoreError::Format`] naming the list looked for when there is none.
    pub fn split_file(&self, split: &str) -> Result<PathBuf> {
        let file = self.resolve_split(split);
        if file.is_file() {
            Ok(file)
        } else {
            Err(CoreError::Format {
                msg: format!("split {split:?} not found: neither a file nor this list"),
                path: file,
            })
        }
    }

    /// The ids of `split` ([`KittiRoot::split_file`], then [`crate::kitti::read_split`]).
    ///
    /// # Errors
    /// A missing or malformed split list.
    pub fn read_split(&self, split: &str) -> Result<Vec<String>> {
        crate::kitti::read_split(&self.split_file(split)?)
    }
}

/// The frame id of a file: its stem (`.../000042.bin` -> `000042`).
pub fn frame_id(path: &Path) -> String {
    path.file_stem()
        .map_or_else(String::new, |s| s.to_string_lossy().into_owned())
}

/// The id of the `index`-th frame of a generated dataset: six digits (`000042`).
pub fn index_id(index: usize) -> String {
    format!("{index:06}")
}

/// `DIR/<name>` where `DIR` is the directory above the scan's own (`.` when there is none).
fn beside(velodyne: &Path, name: &str, file: String) -> PathBuf {
    let dir = velodyne.parent().unwrap_or(Path::new("."));
    let up = dir.parent().unwrap_or(Path::new("."));
    up.join(name).join(file)
}

/// The calibration beside a scan: `DIR/velodyne/<id>.bin` -> `DIR/calib/<id>.txt`.
pub fn calib_beside(velodyne: &Path) -> PathBuf {
    beside(velodyne, CALIB_DIR, format!("{}.txt", frame_id(velodyne)))
}

/// The image beside a scan: `DIR/velodyne/<id>.bin` -> `DIR/image_2/<id>.png`.
pub fn image_beside(velodyne: &Path) -> PathBuf {
    beside(velodyne, IMAGE_DIR, format!("{}.png", frame_id(velodyne)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_files_follow_the_layout() {
        let r = KittiRoot::new("/data/kitti");
        let f = r.frame("000042");
        assert_eq!(f.id, "000042");
        assert_eq!(
            f.velodyne,
            Path::new("/data/kitti/training/velodyne/000042.bin")
        );
        assert_eq!(f.calib, Path::new("/data/kitti/training/calib/000042.txt"));
        assert_eq!(
            f.label,
            Path::new("/data/kitti/training/label_2/000042.txt")
        );
        assert_eq!(
            f.image,
            Path::new("/data/kitti/training/image_2/000042.png")
        );
        assert_eq!(
            r.split_list("val"),
            Path::new("/data/kitti/ImageSets/val.txt")
        );
    }

    #[test]
    fn the_beside_rule_agrees_with_the_root() {
        let r = KittiRoot::new("root");
        let v = r.velodyne("000007");
        assert_eq!(calib_beside(&v), r.calib("000007"));
        assert_eq!(image_beside(&v), r.image("000007"));
        assert_eq!(frame_id(&v), "000007");
        // A bare file name: both directories are relative to `.`.
        assert_eq!(
            calib_beside(Path::new("x.bin")),
            Path::new("./calib/x.txt"),
            "a scan without a parent directory"
        );
        assert_eq!(index_id(42), "000042");
    }

    #[test]
    fn splits_resolve_to_a_file_or_the_list_and_missing_ones_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let r = KittiRoot::open(dir.path()).unwrap();
        std::fs::create_dir_all(r.splits_dir()).unwrap();
        std::fs::write(r.split_list("val"), "000001\n000002\n").unwrap();
        assert_eq!(r.split_file("val").unwrap(), r.split_list("val"));
        assert_eq!(r.read_split("val").unwrap(), ["000001", "000002"]);
        let own = dir.path().join("mine.txt");
        std::fs::write(&own, "000003\n").unwrap();
        assert_eq!(r.split_file(own.to_str().unwrap()).unwrap(), own);
        let e = r.split_file("test").unwrap_err().to_string();
        assert!(
            e.contains("\"test\" not found") && e.ends_with("ImageSets/test.txt"),
            "{e}"
        );
        let e = KittiRoot::open(dir.path().join("nope"))
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("dataset root is not a directory: "), "{e}");
    }
}
