//! `cu detect` as a user runs it, on the committed parity frames of cu-infer (needs
//! libonnxruntime from .venv: `make venv`).

use cu_core::sidecar::{LogScaleLayout, SIDECAR_VERSION, Sidecar};
use cu_tests::{TempDir, copy_tree, cu, run, workspace};
use std::path::{Path, PathBuf};

fn fixture() -> PathBuf {
    workspace().join("crates/cu-infer/tests/data/parity/training")
}

fn scans(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir.join("velodyne"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    v.sort();
    v
}

fn stderr(o: &std::process::Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn detect_writes_kitti_results_and_sidecars() {
    let tmp = TempDir::new("detect-ok");
    let out = tmp.path().join("det");
    let o = run(cu()
        .args(["detect", "-q", "--timing", "--out"])
        .arg(&out)
        .args(scans(&fixture())));
    assert!(o.status.success(), "{}", stderr(&o));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        stdout.contains("detected 3 of 3 frames (0 failed)"),
        "{stdout}"
    );
    assert!(
        stdout.contains("rpn graph") && stdout.contains("outside the ONNX graphs"),
        "{stdout}"
    );
    assert!(
        stderr(&o).contains("<embedded models/lite8k-roof5>"),
        "{}",
        stderr(&o)
    );
    for id in ["000001", "100000", "100001"] {
        let txt = std::fs::read_to_string(out.join(format!("{id}.txt"))).unwrap();
        for line in txt.lines() {
            assert_eq!(line.split_whitespace().count(), 16, "{line}");
            assert!(line.starts_with("Car "), "{line}");
        }
        let side = Sidecar::read(&out.join(format!("{id}.json"))).unwrap();
        assert_eq!(side.version, SIDECAR_VERSION);
        assert_eq!(side.frame, id);
        assert_eq!(side.log_scales, LogScaleLayout::Corners24);
        assert_eq!(side.model.loss.as_deref(), Some("corner-laplace"));
        let dets = &side.detections;
        assert!(!dets.is_empty(), "{id}: no detection");
        assert!(dets.len() >= txt.lines().count());
        for d in dets {
            assert_eq!(d.log_scales.as_ref().unwrap().len(), 24);
            let cov = d.wls_covariance.unwrap();
            for (i, row) in cov.iter().enumerate() {
                assert!(row[i] > 0.0);
            }
            assert!(d.pairs_variances.unwrap().variances.ry > 0.0);
            assert!((0.3..=1.0).contains(&d.score), "{}", d.score);
        }
    }
    // The same frames give the same files again, byte for byte, on one thread instead of
    // several and without --timing.
    let again = tmp.path().join("det-again");
    let o = run(cu()
        .args(["detect", "-q", "--jobs", "1", "--out"])
        .arg(&again)
        .args(scans(&fixture())));
    assert!(o.status.success(), "{}", stderr(&o));
    let (first, second) = (files(&out), files(&again));
    assert_eq!(first.len(), 6, "{:?}", first.keys());
    assert_eq!(
        first.keys().collect::<Vec<_>>(),
        second.keys().collect::<Vec<_>>()
    );
    for (name, bytes) in &first {
        assert!(
            *bytes == second[name],
            "{name} differs between two runs on the same frames"
        );
    }
    // A higher threshold keeps fewer boxes: here none, in the result files and the sidecars.
    let out2 = tmp.path().join("det2");
    let o = run(cu()
        .args([
            "detect",
            "-q",
            "--score-threshold",
            "0.99",
            "--jobs",
            "1",
            "--out",
        ])
        .arg(&out2)
        .args(scans(&fixture())));
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(String::from_utf8_lossy(&o.stdout).contains(" 0 boxes"));
    for id in ["000001", "100000", "100001"] {
        let txt = std::fs::read_to_string(out2.join(format!("{id}.txt"))).unwrap();
        assert_eq!(txt.lines().count(), 0, "{id}: {txt}");
        let side = Sidecar::read(&out2.join(format!("{id}.json"))).unwrap();
        assert!(side.detections.is_empty(), "{id}");
        assert!((side.score_threshold - 0.99).abs() < 1e-9);
    }
}

/// Every file of an output directory by name, with its bytes.
fn files(dir: &Path) -> std::collections::BTreeMap<String, Vec<u8>> {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| {
            let p = e.unwrap().path();
            let name = p.file_name().unwrap().to_string_lossy().into_owned();
            (name, std::fs::read(&p).unwrap())
        })
        .collect()
}

#[test]
fn detect_reports_each_bad_frame_and_processes_the_others() {
    let tmp = TempDir::new("detect-bad");
    let root = tmp.path().join("training");
    copy_tree(&fixture(), &root);
    let v = root.join("velodyne");
    let c = root.join("calib");
    let calib = c.join("000001.txt");
    std::fs::write(v.join("200000.bin"), b"").unwrap();
    std::fs::write(v.join("200001.bin"), [0u8; 17]).unwrap();
    let mut nan = Vec::new();
    for x in [1.0f32, f32::NAN, 0.5, 0.1] {
        nan.extend_from_slice(&x.to_le_bytes());
    }
    std::fs::write(v.join("200002.bin"), &nan).unwrap();
    std::fs::copy(v.join("000001.bin"), v.join("200003.bin")).unwrap(); // no calib
    let mut behind = Vec::new();
    for x in [-10.0f32, 0.0, 0.0, 0.1] {
        behind.extend_from_slice(&x.to_le_bytes());
    }
    std::fs::write(v.join("200004.bin"), &behind).unwrap(); // no point in the FOV
    for id in ["200000", "200001", "200002", "200004"] {
        std::fs::copy(&calib, c.join(format!("{id}.txt"))).unwrap();
    }
    let out = tmp.path().join("det");
    let o = run(cu()
        .args(["detect", "-q", "--out"])
        .arg(&out)
        .args(scans(&root)));
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let err = stderr(&o);
    assert!(
        err.contains("frame 200000") && err.contains("empty scan"),
        "{err}"
    );
    assert!(
        err.contains("frame 200001") && err.contains("not a multiple of 16"),
        "{err}"
    );
    assert!(
        err.contains("frame 200002") && err.contains("non-finite"),
        "{err}"
    );
    assert!(
        err.contains("frame 200003") && err.contains("no calib file"),
        "{err}"
    );
    assert!(
        err.contains("frame 200004") && err.contains("field of view"),
        "{err}"
    );
    assert!(String::from_utf8_lossy(&o.stdout).contains("detected 3 of 8 frames (5 failed)"));
    for id in ["000001", "100000", "100001"] {
        assert!(out.join(format!("{id}.txt")).is_file());
        assert!(out.join(format!("{id}.json")).is_file());
    }
    assert!(!out.join("200003.txt").exists());
}

#[test]
fn detect_refuses_a_corrupt_or_mismatched_bundle_and_a_missing_library() {
    let tmp = TempDir::new("detect-bundle");
    let model = tmp.path().join("model");
    copy_tree(
        &workspace().join("crates/cu-infer/tests/data/random-lite"),
        &model,
    );
    let scan = scans(&fixture()).remove(0);
    let detect = |model: &Path| {
        run(cu()
            .args(["detect", "-q", "--out"])
            .arg(tmp.path().join("det"))
            .arg("--model")
            .arg(model)
            .arg(&scan))
    };
    // an untrained bundle from a directory works, says once that it has no uncertainty, and
    // its sidecars carry none
    let o = detect(&model);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(
        stderr(&o).matches("scale head was not trained").count(),
        1,
        "{}",
        stderr(&o)
    );
    let id = scan.file_stem().unwrap().to_string_lossy().into_owned();
    let side = Sidecar::read(&tmp.path().join("det").join(format!("{id}.json"))).unwrap();
    assert_eq!(side.log_scales, LogScaleLayout::Untrained);
    assert!(!side.detections.is_empty());
    assert!(side.detections.iter().all(|d| d.log_scales.is_none()
        && d.scales.is_none()
        && d.pairs_variances.is_none()
        && d.wls_covariance.is_none()));
    // a flipped byte in a graph
    let mut rpn = std::fs::read(model.join("rpn.onnx")).unwrap();
    let n = rpn.len() / 2;
    rpn[n] ^= 0xff;
    std::fs::write(model.join("rpn.onnx"), &rpn).unwrap();
    let o = detect(&model);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("sha256") && stderr(&o).contains("rpn.onnx"),
        "{}",
        stderr(&o)
    );
    // another format version
    copy_tree(
        &workspace().join("crates/cu-infer/tests/data/random-lite"),
        &model,
    );
    let json = std::fs::read_to_string(model.join("model.json")).unwrap();
    std::fs::write(
        model.join("model.json"),
        json.replacen("\"format_version\": 2", "\"format_version\": 7", 1),
    )
    .unwrap();
    let o = detect(&model);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("format_version 7"), "{}", stderr(&o));
    // tensor shapes that do not follow from the config
    std::fs::write(
        model.join("model.json"),
        json.replacen("\"num_points\": 128", "\"num_points\": 64", 1),
    )
    .unwrap();
    let o = detect(&model);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("pooled_idx"), "{}", stderr(&o));
    // no library
    let o = run(cu()
        .env("ORT_DYLIB_PATH", tmp.path().join("nope/libonnxruntime.so"))
        .args(["detect", "-q", "--out"])
        .arg(tmp.path().join("det"))
        .arg(&scan));
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("ORT_DYLIB_PATH") && stderr(&o).contains("make venv"),
        "{}",
        stderr(&o)
    );
}

/// A KITTI root of the parity frames under `tmp`. They have no labels: empty ones (no GT,
/// AP 0) are all the detect -> evaluate chain needs.
fn parity_root(tmp: &TempDir) -> PathBuf {
    let root = tmp.path().join("k");
    copy_tree(&fixture().join(".."), &root);
    let labels = root.join("training/label_2");
    std::fs::create_dir_all(&labels).unwrap();
    for s in scans(&root.join("training")) {
        let id = s.file_stem().unwrap().to_string_lossy().into_owned();
        std::fs::write(labels.join(format!("{id}.txt")), "").unwrap();
    }
    root
}

/// `cu eval` on the root with `--det-cache cache` (extra arguments after).
fn eval_cached(root: &Path, cache: &Path, extra: &[&std::ffi::OsStr]) -> std::process::Output {
    run(cu()
        .args(["eval", "-q", "--split", "parity", "--data"])
        .arg(root)
        .arg("--det-cache")
        .arg(cache)
        .args(extra))
}

fn bytes_and_mtimes(dir: &Path) -> Vec<(String, Vec<u8>, std::time::SystemTime)> {
    let mut v: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| {
            let p = e.unwrap().path();
            let m = std::fs::metadata(&p).unwrap().modified().unwrap();
            (
                p.file_name().unwrap().to_string_lossy().into_owned(),
                std::fs::read(&p).unwrap(),
                m,
            )
        })
        .collect();
    v.sort();
    v
}

#[test]
fn eval_without_pred_detects_the_split_first_into_a_real_cache() {
    let tmp = TempDir::new("eval-detect");
    let root = parity_root(&tmp);
    let cache = tmp.path().join("cache");
    let o = eval_cached(&root, &cache, &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("0 of 3 frames up to date, 3 detected"),
        "{}",
        stderr(&o)
    );
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        stdout.contains("detected 3 of 3 frames (0 failed)"),
        "{stdout}"
    );
    assert!(stdout.contains("Car AP R40"), "{stdout}");
    assert!(cache.join("000001.txt").is_file() && cache.join("000001.json").is_file());
    let first = bytes_and_mtimes(&cache);

    // Again: nothing changed, nothing is detected, no file is rewritten but the manifest.
    let o = eval_cached(&root, &cache, &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("3 of 3 frames up to date, 0 detected"),
        "{}",
        stderr(&o)
    );
    assert!(!String::from_utf8_lossy(&o.stdout).contains("detected 3 of"));
    let again = bytes_and_mtimes(&cache);
    let outputs = |v: &[(String, Vec<u8>, std::time::SystemTime)]| -> Vec<_> {
        v.iter()
            .filter(|f| f.0 != "cu-cache.json")
            .cloned()
            .collect()
    };
    assert_eq!(outputs(&first), outputs(&again));

    // A scan touched (same bytes, a later time) and a sidecar edited: those two frames only.
    let scan = root.join("training/velodyne/000001.bin");
    let f = std::fs::File::options().write(true).open(&scan).unwrap();
    f.set_modified(std::time::SystemTime::now() + std::time::Duration::from_secs(5))
        .unwrap();
    drop(f);
    let side = cache.join("100000.json");
    let good_side = std::fs::read(&side).unwrap();
    std::fs::write(&side, b"{}").unwrap();
    let o = eval_cached(&root, &cache, &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("1 of 3 frames up to date, 2 detected"),
        "{}",
        stderr(&o)
    );
    assert_eq!(std::fs::read(&side).unwrap(), good_side);

    // Another model.json (the same graphs, other bytes): every frame, and the reason.
    let model = tmp.path().join("model");
    copy_tree(&workspace().join("models/lite8k-roof5"), &model);
    let _ = std::fs::remove_dir_all(model.join("torch"));
    let json = std::fs::read_to_string(model.join("model.json")).unwrap();
    std::fs::write(model.join("model.json"), json.replace('\n', "\r\n")).unwrap();
    let o = eval_cached(&root, &cache, &["--model".as_ref(), model.as_os_str()]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("0 of 3 frames up to date, 3 detected (the model"),
        "{}",
        stderr(&o)
    );

    // A frame whose scan is broken: detection fails, eval refuses to go on, exit 2; the
    // other two stay valid in the cache.
    std::fs::write(root.join("training/velodyne/100000.bin"), [0u8; 7]).unwrap();
    let o = eval_cached(&root, &cache, &[]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("detection failed on 1 of 3 frames"),
        "{}",
        stderr(&o)
    );
    // The manifest is the other model's: every frame is detected again.
    assert!(
        stderr(&o).contains("0 of 3 frames up to date, 3 detected"),
        "{}",
        stderr(&o)
    );
    let o = eval_cached(&root, &cache, &[]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("2 of 3 frames up to date, 1 detected"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn the_default_detection_cache_is_in_the_user_cache_not_the_current_directory() {
    let tmp = TempDir::new("eval-default-cache");
    let root = parity_root(&tmp);
    let cwd = tmp.path().join("cwd");
    std::fs::create_dir_all(&cwd).unwrap();
    let xdg = tmp.path().join("xdg");
    let o = run(cu()
        .current_dir(&cwd)
        .env("XDG_CACHE_HOME", &xdg)
        .args(["eval", "-q", "--split", "parity", "--data"])
        .arg(&root));
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(
        std::fs::read_dir(&cwd).unwrap().count(),
        0,
        "wrote into the cwd"
    );
    let dirs: Vec<_> = std::fs::read_dir(xdg.join("cu/detections"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(dirs.len(), 1, "{dirs:?}");
    assert!(dirs[0].starts_with("parity-"), "{dirs:?}");
    assert!(stderr(&o).contains(&dirs[0]), "{}", stderr(&o));
}
