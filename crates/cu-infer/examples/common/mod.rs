//! The command line the benches share: `[KITTI_ROOT [SPLIT [REPS [BUNDLE [MORE...]]]]]`.
// Each bench compiles this module on its own and reads only some of the fields.
#![allow(dead_code)]

use std::path::PathBuf;

/// A bench's arguments, with the defaults filled in.
pub struct BenchArgs {
    /// The repository (for models/ and the venv).
    pub repo: PathBuf,
    /// KITTI root (default `../shared/kitti-sample`).
    pub root: cu_core::KittiRoot,
    /// Split (default `val`).
    pub split: String,
    /// Repetitions.
    pub reps: usize,
    /// The bundle (default `models/lite8k-roof5`).
    pub bundle_dir: PathBuf,
    /// The arguments after BUNDLE.
    pub more: Vec<String>,
}

/// The process's arguments, `default_reps` repetitions when REPS is not given.
pub fn bench_args(default_reps: usize) -> BenchArgs {
    // At run time (cargo sets it for `cargo run`), else the directory it was built from.
    let repo = std::env::var_os("CARGO_MANIFEST_DIR")
        .map_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")), PathBuf::from)
        .join("../..");
    let args: Vec<String> = std::env::args().skip(1).collect();
    let root = args
        .first()
        .map(PathBuf::from)
        .unwrap_or_else(|| repo.join("../shared/kitti-sample"));
    BenchArgs {
        root: cu_core::KittiRoot::new(root),
        split: args.get(1).cloned().unwrap_or_else(|| "val".into()),
        reps: args
            .get(2)
            .and_then(|s| s.parse().ok())
            .unwrap_or(default_reps),
        bundle_dir: args
            .get(3)
            .map(PathBuf::from)
            .unwrap_or_else(|| repo.join("models/lite8k-roof5")),
        more: args.iter().skip(4).cloned().collect(),
        repo,
    }
}
