//! `cu check` on the real KITTI sample, and on broken copies of it.

use cu_tests::{TempDir, copy_tree, cu, run, workspace};
use std::path::PathBuf;

/// The full real sample (with velodyne scans): `CU_KITTI_SAMPLE`, else `../shared/kitti-sample`
/// beside the clone. Its tests are `#[ignore]`d (a clone has no `../shared`); `make test` runs
/// them (`-- --ignored shared_sample_`) when the sample is there, and a test run this way
/// fails if it is not.
fn full_sample() -> PathBuf {
    let p = std::env::var_os("CU_KITTI_SAMPLE")
        .map(PathBuf::from)
        .unwrap_or_else(|| workspace().join("../shared/kitti-sample"));
    assert!(
        p.join("training/velodyne").is_dir(),
        "the KITTI sample with velodyne scans is missing: {}",
        p.display()
    );
    p
}

#[test]
#[ignore = "needs ../shared/kitti-sample"]
fn shared_sample_all_15_real_frames_parse() {
    let s = full_sample();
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
#[ignore = "needs ../shared/kitti-sample"]
fn shared_sample_broken_scans_and_calibs_are_reported_and_the_rest_still_read() {
    let s = full_sample();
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

/// A box of zero, negative, or absurd size parses (the devkit accepts it) but is no object:
/// `cu check` reports each such line as an error naming file and line, and exits 2.
#[test]
fn implausible_box_sizes_are_errors_naming_file_and_line() {
    let tmp = TempDir::new("check-sizes");
    let root = tmp.path().join("k");
    let o = run(cu()
        .args([
            "synth",
            "-q",
            "--frames",
            "4",
            "--seed",
            "9",
            "--val-fraction",
            "1",
            "--out",
        ])
        .arg(&root));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let ok = run(cu().args(["check", "-q", "--data"]).arg(&root));
    assert!(
        ok.status.success(),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );
    // In 000001: the first non-DontCare line gets h = 0, then a second line l = 1e308;
    // in 000002: a negative width.
    let mut edited = Vec::new();
    for (id, edits) in [
        ("000001", vec![(8, "0"), (10, "1e308")]),
        ("000002", vec![(9, "-2")]),
    ] {
        let p = root.join(format!("training/label_2/{id}.txt"));
        let text = std::fs::read_to_string(&p).unwrap();
        let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
        let targets: Vec<usize> = (0..lines.len())
            .filter(|&i| !lines[i].starts_with("DontCare"))
            .take(edits.len())
            .collect();
        assert_eq!(targets.len(), edits.len(), "{id} has too few boxes");
        for (&i, &(field, value)) in targets.iter().zip(&edits) {
            let mut f: Vec<&str> = lines[i].split_whitespace().collect();
            f[field] = value;
            lines[i] = f.join(" ");
            edited.push(format!("{}:{}", p.display(), i + 1));
        }
        std::fs::write(&p, lines.join("\n") + "\n").unwrap();
    }
    let out = run(cu().args(["check", "-q", "--data"]).arg(&root));
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!err.contains("panicked"), "{err}");
    for (loc, what) in edited.iter().zip(["h = 0", "l = 1e308", "w = -2"]) {
        assert!(
            err.lines()
                .any(|l| l.contains(what) && l.ends_with(loc.as_str())),
            "{what} at {loc} not reported: {err}"
        );
    }
    assert!(
        String::from_utf8_lossy(&out.stdout).starts_with("2 of 4 frames read"),
        "{}",
        String::from_utf8_lossy(&out.stdout)
    );
}
