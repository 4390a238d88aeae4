//! `cu explain` as a user runs it: on a few `cu synth` frames with fake `cu detect` sidecars
//! made from the labels with cu-core's typed `Sidecar` (jittered boxes, scales growing with
//! distance and with each corner's distance from the sensor).

use cu_core::sidecar::{
    Conventions, GraphHashes, LogScaleLayout, SIDECAR_VERSION, Sidecar, SidecarDetection,
    SidecarModel,
};
use cu_core::{Box3, CornerScales};
use cu_tests::{TempDir, cu, run};
use serde_json::Value;
use std::path::Path;

/// A tiny deterministic generator (64-bit LCG), uniform in [-1, 1).
struct Lcg(u64);

impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        ((self.0 >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
    }
}

/// Writes `<det>/<id>.json` for every label file of `root`: one detection per Car, its box
/// jittered by an amount growing with distance, plausible scales, plus one false positive.
fn fake_sidecars(root: &Path, det: &Path) {
    std::fs::create_dir_all(det).unwrap();
    let mut rng = Lcg(42);
    let labels = root.join("training/label_2");
    for e in std::fs::read_dir(&labels).unwrap() {
        let p = e.unwrap().path();
        let id = p.file_stem().unwrap().to_string_lossy().to_string();
        let mut dets = Vec::new();
        let text = std::fs::read_to_string(&p).unwrap();
        for line in text.lines() {
            let f: Vec<&str> = line.split_whitespace().collect();
            if f.first() != Some(&"Car") {
                continue;
            }
            let v: Vec<f64> = f[8..15].iter().map(|s| s.parse().unwrap()).collect();
            let (h, w, l, x, y, z, ry) = (v[0], v[1], v[2], v[3], v[4], v[5], v[6]);
            let d = x.hypot(z);
            let sig = 0.05 + 0.01 * d;
            let b = [
                x + sig * rng.next(),
                y + 0.3 * sig * rng.next(),
                z + sig * rng.next(),
                h,
                w + 0.05 * rng.next(),
                l + 0.1 * rng.next(),
                ry + 0.05 * rng.next(),
            ];
            dets.push(sidecar_det(b, d, (0.6 + 0.4 * rng.next().abs()) as f32));
        }
        // A false positive far from everything.
        dets.push(sidecar_det(
            [-30.0, 1.7, 45.0, 1.5, 1.6, 4.0, 0.3],
            54.0,
            0.3,
        ));
        let side = Sidecar {
            version: SIDECAR_VERSION,
            frame: id.clone(),
            velodyne: root.join(format!("training/velodyne/{id}.bin")),
            calib: root.join(format!("training/calib/{id}.txt")),
            image_size: [1242.0, 375.0],
            model: SidecarModel {
                source: "fake (tests/tests/cli/explain.rs)".into(),
                config: "lite".into(),
                loss: Some("corner-laplace".into()),
                sha256: GraphHashes {
                    rpn: String::new(),
                    rcnn: String::new(),
                },
                digest: None,
                code: None,
            },
            score_threshold: 0.3,
            log_scales: LogScaleLayout::Corners24,
            conventions: Conventions::default(),
            calibration: None,
            detections: dets,
        };
        let path = det.join(format!("{id}.json"));
        std::fs::write(&path, side.to_json(&path).unwrap()).unwrap();
    }
}

fn sidecar_det(b: [f64; 7], d: f64, score: f32) -> SidecarDetection {
    let b = Box3 {
        x: b[0],
        y: b[1],
        z: b[2],
        h: b[3],
        w: b[4],
        l: b[5],
        ry: b[6],
    };
    let ranges: Vec<f64> = b.corners().iter().map(|c| c.x.hypot(c.z)).collect();
    let lo = ranges.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = ranges.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let scales: CornerScales = std::array::from_fn(|k| {
        let base = (0.04 + 0.008 * d) * (0.7 + 0.8 * (ranges[k] - lo) / (hi - lo + 1e-9));
        [base, 0.4 * base, 1.3 * base]
    });
    let ls: Vec<f32> = scales.iter().flatten().map(|s| s.ln() as f32).collect();
    SidecarDetection::new("Car", score, b, None).with_corner_scales(&ls, scales, None, None)
}

fn synth(root: &Path) {
    let out = run(cu()
        .args([
            "synth",
            "-q",
            "--frames",
            "5",
            "--seed",
            "3",
            "--val-fraction",
            "1.0",
            "--out",
        ])
        .arg(root));
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// `cu explain -q --split val --data ROOT --det DET --out OUT`.
fn explain_val(root: &Path, det: &Path, out: &Path) -> std::process::Command {
    let mut c = cu();
    c.args(["explain", "-q", "--split", "val", "--data"])
        .arg(root)
        .arg("--det")
        .arg(det)
        .arg("--out")
        .arg(out);
    c
}

#[test]
fn explain_writes_figures_and_a_summary_that_parses() {
    let tmp = TempDir::new("explain");
    let (root, det, out) = (
        tmp.path().join("data"),
        tmp.path().join("det"),
        tmp.path().join("out"),
    );
    synth(&root);
    fake_sidecars(&root, &det);
    let o = run(&mut explain_val(&root, &det, &out));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("analysed"), "{stdout}");
    for f in [
        "summary.json",
        "summary.md",
        "detections.json",
        "variance_vs_distance.png",
        "variance_vs_iou.png",
        "kld_ud_vs_distance.png",
        "kld_r_vs_kld_ud.png",
        "reliability.png",
    ] {
        let p = out.join(f);
        assert!(p.is_file(), "missing {}", p.display());
        if f.ends_with(".png") {
            let bytes = std::fs::read(&p).unwrap();
            assert!(bytes.starts_with(b"\x89PNG\r\n\x1a\n"), "{f} is not a PNG");
        }
    }
    let s: Value =
        serde_json::from_slice(&std::fs::read(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(s["version"], 2);
    assert_eq!(s["frames"], 5);
    let pb = s["point_bins"].as_array().unwrap();
    assert_eq!(
        pb.iter().map(|b| b["n"].as_u64().unwrap()).sum::<u64>(),
        s["detections"].as_u64().unwrap()
    );
    let n = s["detections"].as_u64().unwrap();
    let matched = s["matched"].as_u64().unwrap();
    assert!(
        n >= 6 && matched >= 1 && matched < n,
        "{n} detections, {matched} matched"
    );
    assert!(!s["distance_bins"].as_array().unwrap().is_empty());
    // The fake scales grow with distance: claim 1 must hold; the false positives (IoU 0, the
    // largest variance) make the IoU correlation negative.
    assert_eq!(s["claims"]["variance_grows_with_distance"]["holds"], true);
    assert_eq!(s["claims"]["variance_falls_with_iou"]["holds"], true);
    assert_eq!(s["calibration"]["corners"].as_array().unwrap().len(), 3);
    assert_eq!(s["calibration"]["pairs"].as_array().unwrap().len(), 7);
    assert!(s["corner_loss"]["mean_nll"].as_array().unwrap().len() == 3);
    let samples = s["samples"].as_array().unwrap();
    assert!(!samples.is_empty());
    for sm in samples {
        assert!(out.join(sm["file"].as_str().unwrap()).is_file());
    }
    let md = std::fs::read_to_string(out.join("summary.md")).unwrap();
    assert!(
        md.contains("## The paper's three claims") && md.contains("(variance_vs_distance.png)")
    );

    // --frames: views of that frame only; --bin-width 10: 10 m bins.
    let first = s["samples"][0]["frame"].as_str().unwrap().to_string();
    let out2 = tmp.path().join("out2");
    let o = run(cu()
        .args(["explain", "-q", "--data"])
        .arg(&root)
        .arg("--det")
        .arg(&det)
        .arg("--out")
        .arg(&out2)
        .args(["--frames", &first, "--bin-width", "10"])
        .args(["--bootstrap", "50", "--seed", "3"]));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let s2: Value =
        serde_json::from_slice(&std::fs::read(out2.join("summary.json")).unwrap()).unwrap();
    // --bootstrap: each claim with its intervals and a verdict, in summary.json, summary.md
    // and on stdout; without it, none.
    assert!(s.get("claims_interval").is_none());
    let ci = &s2["claims_interval"];
    assert_eq!(ci["bootstrap"]["resamples"], 50);
    assert_eq!(ci["bootstrap"]["unit"], "frame");
    for c in [
        "variance_grows_with_distance",
        "variance_falls_with_iou",
        "confident_corners_on_dense_side",
    ] {
        let v = ci[c]["verdict"].as_str().unwrap();
        assert!(
            ["holds", "does-not-hold", "undecided"].contains(&v),
            "{c}: {v}"
        );
    }
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("frame resamples"), "{stdout}");
    let md = std::fs::read_to_string(out2.join("summary.md")).unwrap();
    assert!(md.contains("bootstrap resamples of 5 frames"), "{md}");
    // ... and the calibration scores at the run's threshold with intervals, from the same
    // resamples: each quantity's value inside or at the edge of a finite interval or, without
    // calibrated values, undefined.
    assert!(s.get("recalibrated_interval").is_none());
    let ri = &s2["recalibrated_interval"];
    assert_eq!(ri["bootstrap"]["resamples"], 50);
    let qs = ri["quantities"].as_array().unwrap();
    assert_eq!(qs.len(), 10, "{ri}");
    assert_eq!(qs[0]["name"], "x");
    let raw = &qs[0]["raw_ece"];
    let (v, lo, hi) = (
        raw["value"].as_f64().unwrap(),
        raw["interval"][0].as_f64().unwrap(),
        raw["interval"][1].as_f64().unwrap(),
    );
    assert!(lo <= hi && (0.0..=1.0).contains(&v), "{raw}");
    // the paired change is calibrated minus raw on the same resamples: defined only with both
    let ch = &qs[0]["ece_change"];
    assert!(
        ch.get("value").is_some() && ch["interval"].as_array().unwrap().len() == 2,
        "{ch}"
    );
    assert!(md.contains("### With intervals: 3D IoU >="), "{md}");
    // A groups file that leaves out a frame of the split is an error naming it.
    let groups = tmp.path().join("groups.tsv");
    std::fs::write(&groups, "000000 a\n").unwrap();
    let o = run(explain_val(&root, &det, &tmp.path().join("out3"))
        .args(["--bootstrap", "10", "--groups"])
        .arg(&groups));
    assert_eq!(o.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("groups.tsv"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(
        s2["samples"]
            .as_array()
            .unwrap()
            .iter()
            .all(|x| x["frame"] == first.as_str())
    );
    assert_eq!(s2["bin_width"], 10.0);
    assert_eq!(s2["distance_bins"][1]["lo"], 10.0);
    for bad in ["0", "-5", "nan"] {
        let o = run(cu()
            .args(["explain", "-q", "--data"])
            .arg(&root)
            .arg("--det")
            .arg(&det)
            .args(["--bin-width", bad]));
        assert_eq!(o.status.code(), Some(2), "--bin-width {bad}");
        assert!(String::from_utf8_lossy(&o.stderr).contains("--bin-width"));
    }
}

#[test]
fn explain_without_det_detects_first_and_bad_input_is_a_clear_error() {
    let tmp = TempDir::new("explain-bad");
    let root = tmp.path().join("data");
    synth(&root);
    // No --det: detection (the embedded bundle) runs first into --det-cache.
    let cache = tmp.path().join("cache");
    let out0 = tmp.path().join("out0");
    let o = run(cu()
        .args(["explain", "-q", "--data"])
        .arg(&root)
        .arg("--det-cache")
        .arg(&cache)
        .arg("--out")
        .arg(&out0));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stderr).contains("0 of 5 frames up to date, 5 detected"));
    assert!(out0.join("summary.json").is_file());
    // An empty detection directory: no sidecar at all.
    let det = tmp.path().join("det");
    std::fs::create_dir_all(&det).unwrap();
    let o = run(cu()
        .args(["explain", "-q", "--data"])
        .arg(&root)
        .arg("--det")
        .arg(&det));
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("no detection sidecar"));
    // A malformed sidecar is named.
    std::fs::write(det.join("000000.json"), "{not json").unwrap();
    let o = run(cu()
        .args(["explain", "-q", "--data"])
        .arg(&root)
        .arg("--det")
        .arg(&det)
        .arg("--out")
        .arg(tmp.path().join("out")));
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("000000.json"), "{err}");
    // A frame outside the split.
    let o = run(cu()
        .args(["explain", "-q", "--data"])
        .arg(&root)
        .arg("--det")
        .arg(&det)
        .args(["--frames", "999999"]));
    assert_eq!(o.status.code(), Some(2));
}

#[test]
fn explain_rrd_writes_a_rerun_recording() {
    let tmp = TempDir::new("explain-rrd");
    let (root, det, out) = (
        tmp.path().join("data"),
        tmp.path().join("det"),
        tmp.path().join("out"),
    );
    synth(&root);
    fake_sidecars(&root, &det);
    // In a directory that does not exist yet.
    let rrd = tmp.path().join("rec").join("explain.rrd");
    let o = run(cu()
        .args(["explain", "-q", "--data"])
        .arg(&root)
        .arg("--det")
        .arg(&det)
        .arg("--out")
        .arg(&out)
        .arg("--rrd")
        .arg(&rrd));
    // The tests' cu is built with the default features, which include rerun: --rrd must
    // work (the refusal without rerun is tested in cu-explain, `check_rrd`).
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stderr}");
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        stdout.contains(&format!("rerun recording: {} (5 frames", rrd.display())),
        "{stdout}"
    );
    assert!(!tmp.path().join("rec").join("explain.rrd.part").exists());
    // What the viewer will load: one timeline step per frame of the split (5 frames, all in
    // val), the layout, the scene's entities and the per-box details.
    let c = cu_explain::rerun::read_contents(&rrd).unwrap();
    assert_eq!(c.steps, (0..5).collect(), "{c:?}");
    assert!(c.blueprint, "no blueprint in the recording");
    for e in [
        "/camera_rect",
        "/camera_rect/points",
        "/camera_rect/gt",
        "/camera_rect/pred/boxes",
        "/camera_rect/pred/corners",
        "/legend",
        "/stats/detections",
    ] {
        assert!(
            c.entities.contains_key(e),
            "{e} not in {:?}",
            c.entities.keys()
        );
    }
    let boxes = &c.entities["/camera_rect/pred/boxes"];
    for comp in ["score", "iou", "kld_ud", "kld_r"] {
        assert!(boxes.contains(comp), "{comp} not in {boxes:?}");
    }
}

/// The source directory (under the workspace) of the bundle a sidecar names as
/// `<embedded models/NAME>`.
fn embedded_dir(sidecar: &Path) -> std::path::PathBuf {
    let v: Value = serde_json::from_str(&std::fs::read_to_string(sidecar).unwrap()).unwrap();
    let src = v["model"]["source"].as_str().unwrap().to_string();
    let name = src
        .strip_prefix("<embedded ")
        .and_then(|s| s.strip_suffix('>'))
        .unwrap_or_else(|| panic!("not the embedded bundle: {src}"));
    cu_tests::workspace().join(name)
}

fn digests(sidecar: &Path) -> (Value, Value) {
    let v: Value = serde_json::from_str(&std::fs::read_to_string(sidecar).unwrap()).unwrap();
    (v["model"]["sha256"].clone(), v["model"]["digest"].clone())
}

#[test]
fn explain_tells_apart_bundles_that_share_their_graphs() {
    let tmp = TempDir::new("explain-identity");
    let root = tmp.path().join("data");
    synth(&root);
    let detect = |model: Option<&Path>, cache: &Path| {
        let mut c = cu();
        c.args(["eval", "-q", "--classes", "Car", "--data"])
            .arg(&root)
            .arg("--det-cache")
            .arg(cache);
        if let Some(m) = model {
            c.arg("--model").arg(m);
        }
        let o = run(&mut c);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    };
    let det_e = tmp.path().join("det-embedded");
    detect(None, &det_e);
    let embedded = embedded_dir(&det_e.join("000000.json"));
    // A second bundle with the embedded one's graphs, byte for byte, and no calibration:
    // the RPN's sha256 (and the RCNN's) cannot tell the two apart.
    let other = tmp.path().join("uncalibrated");
    std::fs::create_dir_all(&other).unwrap();
    for f in ["rpn.onnx", "rcnn.onnx"] {
        std::fs::copy(embedded.join(f), other.join(f)).unwrap();
    }
    let mut json: Value =
        serde_json::from_str(&std::fs::read_to_string(embedded.join("model.json")).unwrap())
            .unwrap();
    assert!(
        json.as_object_mut()
            .unwrap()
            .remove("calibration")
            .is_some(),
        "the embedded bundle is calibrated"
    );
    std::fs::write(other.join("model.json"), json.to_string()).unwrap();
    let det_o = tmp.path().join("det-other");
    detect(Some(&other), &det_o);
    let (graphs_e, digest_e) = digests(&det_e.join("000000.json"));
    let (graphs_o, digest_o) = digests(&det_o.join("000000.json"));
    assert_eq!(graphs_e, graphs_o);
    assert_ne!(digest_e["bundle"], digest_o["bundle"]);
    assert_eq!(digest_e["raw"], digest_o["raw"], "the same raw outputs");

    let explain = |det: &Path, model: Option<&Path>, out: &str| {
        let mut c = cu();
        c.args(["explain", "-q", "--data"])
            .arg(&root)
            .arg("--det")
            .arg(det)
            .arg("--out")
            .arg(tmp.path().join(out));
        if let Some(m) = model {
            c.arg("--model").arg(m);
        }
        run(&mut c)
    };
    // --det alone: the embedded bundle's maps only for its own sidecars.
    let o = explain(&det_o, None, "o1");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(err.contains("calibration maps are not applied"), "{err}");
    let o = explain(&det_e, None, "o2");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(!err.contains("not applied"), "{err}");
    // A named bundle that did not write them: an error naming both.
    let o = explain(&det_o, Some(&embedded), "o3");
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("uncalibrated") && err.contains("not by") && err.contains("000000.json"),
        "{err}"
    );
    assert!(explain(&det_o, Some(&other), "o4").status.success());
    // One sidecar of the other bundle among the embedded one's: named, not scored.
    std::fs::copy(det_o.join("000003.json"), det_e.join("000003.json")).unwrap();
    let o = explain(&det_e, None, "o5");
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("000003.json"), "{err}");
}
