//! The code identity of this build: a digest of every source file that changes what
//! `cu detect` writes for a given bundle and scan (its pre- and post-processing), computed
//! at build time by `build.rs` from the same function as here.
//!
//! The inputs are the sources of cu-infer and cu-core (index ops, pre- and post-processing,
//! recovery, calibration maps, the sidecar writer) and the workspace's `Cargo.lock` (the
//! versions of ONNX Runtime's binding and every other dependency). A change to any of them
//! gives another identity, so a detection cache keyed on it ([`crate::cache`]) detects
//! again after a code change instead of reusing stale outputs.
//!
//! This file is also compiled into `build.rs` (`#[path]`), so it uses only `std` and `sha2`.

use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};

/// The inputs of the identity of the crate whose manifest directory is `manifest_dir`
/// (cu-infer's): its `src`, cu-core's `src` beside it, and the workspace `Cargo.lock`.
pub fn inputs(manifest_dir: &Path) -> Vec<PathBuf> {
    vec![
        manifest_dir.join("src"),
        manifest_dir.join("../cu-core/src"),
        manifest_dir.join("../../Cargo.lock"),
    ]
}

fn files_under(path: &Path, out: &mut Vec<PathBuf>) -> std::io::Result<()> {
    if path.is_dir() {
        let mut entries = std::fs::read_dir(path)?
            .map(|e| e.map(|e| e.path()))
            .collect::<std::io::Result<Vec<_>>>()?;
        entries.sort();
        for e in entries {
            files_under(&e, out)?;
        }
    } else {
        out.push(path.to_path_buf());
    }
    Ok(())
}

/// The hex sha256 over the files under `inputs` (directories recursively, in sorted order):
/// each file's path relative to its input root and its bytes, length-prefixed.
///
/// # Errors
/// An input that does not exist or cannot be read.
pub fn digest(inputs: &[PathBuf]) -> std::io::Result<String> {
    let mut h = Sha256::new();
    for (k, root) in inputs.iter().enumerate() {
        let mut files = Vec::new();
        files_under(root, &mut files)?;
        for f in files {
            let rel = f.strip_prefix(root).unwrap_or(&f);
            let name = format!("{k}/{}", rel.to_string_lossy());
            let bytes = std::fs::read(&f)?;
            h.update((name.len() as u64).to_le_bytes());
            h.update(name.as_bytes());
            h.update((bytes.len() as u64).to_le_bytes());
            h.update(&bytes);
        }
    }
    Ok(h.finalize().iter().map(|b| format!("{b:02x}")).collect())
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn identity_changes_with_any_input_file_and_not_otherwise() {
        let tmp = tempfile::tempdir().unwrap();
        let src = tmp.path().join("src");
        std::fs::create_dir_all(src.join("sub")).unwrap();
        std::fs::write(src.join("post.rs"), "fn nms() {}").unwrap();
        std::fs::write(src.join("sub/pre.rs"), "fn crop() {}").unwrap();
        let lock = tmp.path().join("Cargo.lock");
        std::fs::write(&lock, "ort 2.0").unwrap();
        let inputs = vec![src.clone(), lock.clone()];
        let a = digest(&inputs).unwrap();
        assert_eq!(a, digest(&inputs).unwrap(), "deterministic");
        std::fs::write(src.join("sub/pre.rs"), "fn crop() { /* changed */ }").unwrap();
        let b = digest(&inputs).unwrap();
        assert_ne!(a, b, "a changed source file");
        std::fs::write(&lock, "ort 2.1").unwrap();
        let c = digest(&inputs).unwrap();
        assert_ne!(b, c, "a changed dependency version");
        std::fs::rename(src.join("post.rs"), src.join("post2.rs")).unwrap();
        assert_ne!(c, digest(&inputs).unwrap(), "a renamed file");
        assert!(digest(&[tmp.path().join("missing")]).is_err());
    }

    #[test]
    fn this_build_has_a_hashed_identity() {
        let id = crate::CODE_IDENTITY;
        assert_eq!(id.len(), 16, "{id}");
        assert!(id.chars().all(|c| c.is_ascii_hexdigit()));
    }
}
