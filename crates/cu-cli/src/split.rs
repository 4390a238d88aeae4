//! The `--data ROOT --split S` pair shared by every command that reads a dataset split.

use anyhow::{Result, bail};
use std::path::{Path, PathBuf};

/// Checks that `root` is a directory and resolves `split` (a name under `ROOT/ImageSets/`
/// or a path to an id list) to an existing file.
pub fn split_file(root: &Path, split: &str) -> Result<PathBuf> {
    if !root.is_dir() {
        bail!("dataset root is not a directory: {}", root.display());
    }
    let file = cu_eval::resolve_split(root, split);
    if !file.is_file() {
        bail!(
            "split {split:?} not found: neither a file nor {}",
            file.display()
        );
    }
    Ok(file)
}
