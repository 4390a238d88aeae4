//! `cu calibrate` as a user runs it: on a few `cu synth` frames with the shipped default
//! bundle (models/lite8k-roof5, its calibration removed first), then `cu detect` with the
//! calibrated and the uncalibrated bundle; val (by name or by a shared frame) is refused.

use cu_core::sidecar::Sidecar;
use cu_tests::{TempDir, copy_tree, cu, run, workspace};
use serde_json::Value;
use std::path::Path;
use std::process::Output;

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// The default bundle, models/lite8k-roof5, without its `calibration` section.
fn plain_default(dir: &Path) {
    copy_tree(&workspace().join("models/lite8k-roof5"), dir);
    let p = dir.join("model.json");
    let mut j: Value = serde_json::from_slice(&std::fs::read(&p).unwrap()).unwrap();
    j.as_object_mut().unwrap().remove("calibration");
    std::fs::write(&p, serde_json::to_vec_pretty(&j).unwrap()).unwrap();
}

fn calibrate(root: &Path, split: &str, model: &Path, out: &Path, det: &[&str]) -> Output {
    run(cu()
        .args(["calibrate", "-q", "--data"])
        .arg(root)
        .args(["--split", split, "--model"])
        .arg(model)
        .arg("--out")
        .arg(out)
        .args(det))
}

fn detect(model: &Path, root: &Path, out: &Path) -> Output {
    run(cu()
        .args(["detect", "-q", "--model"])
        .arg(model)
        .arg("--out")
        .arg(out)
        .arg(root.join("training/velodyne/000000.bin"))
        .arg(root.join("training/velodyne/000001.bin")))
}

#[test]
fn calibrate_fits_deterministically_detect_applies_it_and_val_is_refused() {
    let tmp = TempDir::new("calibrate");
    let root = tmp.path().join("data");
    let o = run(cu()
        .args([
            "synth",
            "-q",
            "--frames",
            "8",
            "--seed",
            "5",
            "--val-fraction",
            "0.25",
        ])
        .arg("--out")
        .arg(&root));
    assert!(o.status.success(), "{}", stderr(&o));
    let plain = tmp.path().join("plain");
    plain_default(&plain);

    // Val is refused by name, and a split sharing a frame with val.txt too.
    let cal = tmp.path().join("cal");
    let o = calibrate(&root, "val", &plain, &cal, &[]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("split named \"val\""), "{}", stderr(&o));
    let val = std::fs::read_to_string(root.join("ImageSets/val.txt")).unwrap();
    let first_val = val.lines().next().unwrap().to_string();
    std::fs::write(
        root.join("ImageSets/mixed.txt"),
        format!("000000\n{first_val}\n"),
    )
    .unwrap();
    let o = calibrate(&root, "mixed", &plain, &cal, &[]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("are in the val split") && stderr(&o).contains(&first_val),
        "{}",
        stderr(&o)
    );
    assert!(!cal.exists(), "nothing is written when refused");

    // Fit on train (detecting it first), then again from the same sidecars: same bytes.
    let det = tmp.path().join("det");
    let det_s = det.to_str().unwrap();
    let o = calibrate(&root, "train", &plain, &cal, &["--det-cache", det_s]);
    assert!(o.status.success(), "{}", stderr(&o));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("fitted isotonic on"), "{stdout}");
    let cal2 = tmp.path().join("cal2");
    let o = calibrate(&root, "train", &plain, &cal2, &["--det", det_s]);
    assert!(o.status.success(), "{}", stderr(&o));
    let json = std::fs::read(cal.join("model.json")).unwrap();
    assert_eq!(json, std::fs::read(cal2.join("model.json")).unwrap());
    let j: Value = serde_json::from_slice(&json).unwrap();
    assert_eq!(j["calibration"]["split"], "train");
    assert_eq!(j["calibration"]["method"], "isotonic");
    assert!(j["calibration"]["n_boxes"].as_u64().unwrap() > 0);
    assert!(
        j["calibration"]["matching"]["rule"]
            .as_str()
            .unwrap()
            .contains("turned by pi")
    );

    // cu detect with the calibrated bundle: raw and calibrated values; without: raw, and
    // said once on stderr and in every sidecar.
    let (out_cal, out_plain) = (tmp.path().join("out-cal"), tmp.path().join("out-plain"));
    let o = detect(&cal, &root, &out_cal);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        !stderr(&o).contains("no calibration section"),
        "{}",
        stderr(&o)
    );
    let o = detect(&plain, &root, &out_plain);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(
        stderr(&o).matches("no calibration section").count(),
        1,
        "{}",
        stderr(&o)
    );
    let mut n = 0;
    for id in ["000000", "000001"] {
        let c = Sidecar::read(&out_cal.join(format!("{id}.json"))).unwrap();
        let p = Sidecar::read(&out_plain.join(format!("{id}.json"))).unwrap();
        assert!(c.calibration.as_ref().unwrap().applied);
        assert!(!p.calibration.as_ref().unwrap().applied);
        assert_eq!(c.detections.len(), p.detections.len());
        for (dc, dp) in c.detections.iter().zip(&p.detections) {
            assert!(dp.calibrated.is_none());
            assert_eq!(dc.scales, dp.scales);
            assert_eq!(dc.wls_covariance, dp.wls_covariance);
            let k = dc.calibrated.as_ref().expect("calibrated values");
            assert!(k.variances.x > 0.0 && k.scales[0][0] > 0.0);
            n += 1;
        }
    }
    assert!(n > 0, "no detection to compare");

    // --unmapped: ry and the corner y axis keep their raw values, the rest is the same fit;
    // an unknown name is refused before anything runs.
    let un = tmp.path().join("cal-unmapped");
    let args = ["--det", det_s, "--unmapped", "ry,corner-y"];
    let o = calibrate(&root, "train", &plain, &un, &args);
    assert!(o.status.success(), "{}", stderr(&o));
    let said = String::from_utf8_lossy(&o.stdout);
    assert!(
        said.contains("left unmapped (raw values): ry, corner-y"),
        "{said}"
    );
    let u: Value = serde_json::from_slice(&std::fs::read(un.join("model.json")).unwrap()).unwrap();
    let (mu, mj) = (&u["calibration"]["maps"], &j["calibration"]["maps"]);
    assert_eq!(mu["params"]["ry"]["n"], 0);
    assert_eq!(mu["corner_axes"]["y"]["n"], 0);
    assert_eq!(mu["params"]["ry"]["isotonic"]["second_moment_factor"], 1.0);
    assert!(mj["params"]["ry"]["n"].as_u64().unwrap() > 0);
    for p in ["x", "y", "z", "h", "w", "l"] {
        assert_eq!(mu["params"][p], mj["params"][p], "{p}");
    }
    assert_eq!(mu["corner_axes"]["x"], mj["corner_axes"]["x"]);
    let out_un = tmp.path().join("out-unmapped");
    let o = detect(&un, &root, &out_un);
    assert!(o.status.success(), "{}", stderr(&o));
    let mut n = 0;
    for id in ["000000", "000001"] {
        let c = Sidecar::read(&out_un.join(format!("{id}.json"))).unwrap();
        for d in &c.detections {
            let k = d.calibrated.as_ref().expect("calibrated values");
            assert_eq!(k.variances.ry, k.recovered_variances.ry);
            assert_ne!(k.variances.x, k.recovered_variances.x);
            n += 1;
        }
    }
    assert!(n > 0, "no detection to compare");
    let bad = tmp.path().join("cal-bad");
    let o = calibrate(
        &root,
        "train",
        &plain,
        &bad,
        &["--det", det_s, "--unmapped", "yaw"],
    );
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("unknown calibrated quantity `yaw`"),
        "{}",
        stderr(&o)
    );
    assert!(!bad.exists());
}

/// Cross-fitting: the sidecars of one bundle (a fold's) fit the maps of another (the recipe
/// retrained on every frame) only when that bundle is named with --det-bundles, and only a
/// bundle of the same config may be named.
#[test]
fn cross_fitting_takes_the_sidecars_of_the_named_bundles_only() {
    let tmp = TempDir::new("calibrate-cross");
    let root = tmp.path().join("data");
    let o = run(cu()
        .args(["synth", "-q", "--frames", "8", "--seed", "5"])
        .args(["--val-fraction", "0.25", "--out"])
        .arg(&root));
    assert!(o.status.success(), "{}", stderr(&o));
    // Two bundles of one recipe: the same graphs, another model.json (so another digest).
    let (fold, all) = (tmp.path().join("fold0"), tmp.path().join("all"));
    plain_default(&fold);
    plain_default(&all);
    let p = all.join("model.json");
    let mut j: Value = serde_json::from_slice(&std::fs::read(&p).unwrap()).unwrap();
    j["training"]["seed"] = Value::from(999);
    std::fs::write(&p, serde_json::to_vec_pretty(&j).unwrap()).unwrap();

    // The fold's sidecars of the train split.
    let det = tmp.path().join("det");
    let det_s = det.to_str().unwrap();
    let o = calibrate(
        &root,
        "train",
        &fold,
        &tmp.path().join("fold-cal"),
        &["--det-cache", det_s],
    );
    assert!(o.status.success(), "{}", stderr(&o));

    // Without naming the fold bundle they are another bundle's: refused, naming a file.
    let out = tmp.path().join("all-cal");
    let o = calibrate(&root, "train", &all, &out, &["--det", det_s]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("maps fitted on them would not describe it")
            && stderr(&o).contains(".json"),
        "{}",
        stderr(&o)
    );
    assert!(!out.exists());
    // Named: fitted, and the section says on what.
    let fold_s = fold.to_str().unwrap();
    let o = calibrate(
        &root,
        "train",
        &all,
        &out,
        &["--det", det_s, "--det-bundles", fold_s],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let j: Value = serde_json::from_slice(&std::fs::read(out.join("model.json")).unwrap()).unwrap();
    let dataset = j["calibration"]["dataset"].as_str().unwrap();
    assert!(
        dataset.contains("cross-fitted") && dataset.contains("1 other bundle of"),
        "{dataset}"
    );
    // A bundle of another config cannot be named.
    let other = workspace().join("models/lite-realft");
    let o = calibrate(
        &root,
        "train",
        &all,
        &tmp.path().join("x"),
        &["--det", det_s, "--det-bundles", other.to_str().unwrap()],
    );
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("same recipe only"), "{}", stderr(&o));
}
