//! The `--data ROOT --split S` pair shared by every command that reads a dataset split.

use anyhow::Result;
use cu_core::KittiRoot;
use std::path::{Path, PathBuf};

/// Checks that `root` is a directory and resolves `split` (a name under `ROOT/ImageSets/`
/// or a path to an id list) to an existing file.
pub fn split_file(root: &Path, split: &str) -> Result<PathBuf> {
    Ok(KittiRoot::open(root)?.split_file(split)?)
}
