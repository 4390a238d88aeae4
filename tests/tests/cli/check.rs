//! `cu check` on the real KITTI sample, and on broken copies of it.

use cu_tests::{TempDir, copy_tree, cu, run, workspace};
use std::path::PathBuf;

/// The full real sample (with velodyne scans), beside the clone as in CI.
fn full_sample() -> Option<PathBuf> {
    let p = std::env::var_os("CU_KITTI_SAMPLE")
        .map(PathBuf::from)
        .unwrap_or_else(|| workspace().join("../shared/kitti-sample"));
    if p.join("training/velodyne").is_dir() {
        return Some(p);
    }
    assert!(
        std::env::var_os("CI").is_none(),
        "../shared/kitti-sample is missing"
    );
    eprintln!("skipped: no ../shared/kitti-sample beside the clone");
    None
}

#[test]
fn all_15_real_frames_parse() {
    let Some(s) = full_sample() else { return };
    let out = run(cu().args(["check", "--data"]).arg(&s));
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.starts_with("15 of 15 frames read"), "{text}");
    assert!(text.contains("Car"), "{text}");
}

#[test]
fn broken_scans_and_calibs_are_reported_and_the_rest_still_read() {
    let Some(s) = full_sample() else { return };
    let tmp = TempDir::new("check-bad");
    let root = tmp.path().join("k");
    std::fs::create_dir_all(root.join("training")).unwrap();
    copy_tree(&s.join("ImageSets"), &root.join("ImageSets"));
    for d in ["label_2", "calib", "velodyne"] {
        copy_tree(&s.join("training").join(d), &root.join("training").join(d));
    }
    // A truncated scan (size not a multiple of 16) and a NaN point.
    let bin = root.join("training/velodyne/000002.bin");
    let bytes = std::fs::read(&bin).unwrap();
    std::fs::write(&bin, &bytes[..bytes.len() - 7]).unwrap();
    let bin2 = root.join("training/velodyne/000004.bin");
    let mut b2 = std::fs::read(&bin2).unwrap();
    b2[16..20].copy_from_slice(&f32::NAN.to_le_bytes());
    std::fs::write(&bin2, &b2).unwrap();
    // A calib without P2.
    let calib = root.join("training/calib/000005.txt");
    let c = std::fs::read_to_string(&calib)
        .unwrap()
        .replace("P2:", "PX:");
    std::fs::write(&calib, c).unwrap();
    let out = run(cu().args(["check", "-q", "--data"]).arg(&root));
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("not a multiple of 16 bytes") && err.contains("000002.bin"),
        "{err}"
    );
    assert!(
        err.contains("non-finite") && err.contains("000004.bin"),
        "{err}"
    );
    assert!(
        err.contains("calib has no P2") && err.contains("000005.txt"),
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");
    assert!(String::from_utf8_lossy(&out.stdout).starts_with("12 of 15 frames read"));
}
