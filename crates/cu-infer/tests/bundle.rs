//! Tampered bundles are refused with an error naming the file and the key or tensor, never a
//! panic: a `model.json` with a missing or unknown key, semantics that disagree with the config
//! or with cu-core (corner order, NMS limits, bin layout, log-scale layout), a sha256
//! mismatch, another format version (older: the migrate command; newer: update cu), a
//! truncated graph, and graphs whose output shapes disagree with `model.json`, at load time
//! and on the first run.
//!
//! The two wrong-shape graphs (about 1 kB each, `tests/data/tampered/`) are written by
//!
//!     .venv/bin/python crates/cu-infer/tests/data/tampered/make_graphs.py
//!
//! (`onnx` helper API: random-lite's RPN inputs, zeros of shape `[4096, 75]` for `rpn_reg`,
//! declared as such or as symbolic dimensions). The tests that build sessions need
//! libonnxruntime (`make venv`).
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use cu_core::sidecar::LogScaleLayout;
use cu_infer::bundle::sha256_hex;
use cu_infer::files::{self, FrameJob};
use cu_infer::{Bundle, Detector, DetectorOptions, InferError};
use serde_json::Value;
use std::path::{Path, PathBuf};

fn repo() -> PathBuf {
    Path::new(&std::env::var_os("CARGO_MANIFEST_DIR").unwrap()).join("../..")
}

fn tampered(name: &str) -> PathBuf {
    Path::new(&std::env::var_os("CARGO_MANIFEST_DIR").unwrap())
        .join("tests/data/tampered")
        .join(name)
}

struct Parts {
    json: Value,
    rpn: Vec<u8>,
    rcnn: Vec<u8>,
}

/// The embedded default of `cu detect` (crates/cu-infer/src/run.rs), committed under models/.
const DEFAULT: &str = "models/lite8k-roof5";

/// The untrained test bundle (`make random-lite`), not one of the committed models.
fn random_lite() -> Parts {
    let dir =
        Path::new(&std::env::var_os("CARGO_MANIFEST_DIR").unwrap()).join("tests/data/random-lite");
    Parts {
        json: serde_json::from_slice(&std::fs::read(dir.join("model.json")).unwrap()).unwrap(),
        rpn: std::fs::read(dir.join("rpn.onnx")).unwrap(),
        rcnn: std::fs::read(dir.join("rcnn.onnx")).unwrap(),
    }
}

fn load(p: Parts) -> Result<Bundle, InferError> {
    Bundle::from_parts(
        PathBuf::from("tampered"),
        &serde_json::to_vec(&p.json).unwrap(),
        p.rpn,
        p.rcnn,
    )
}

fn load_err(p: Parts) -> String {
    load(p).unwrap_err().to_string()
}

/// A modified copy of random-lite: `edit` changes its model.json.
fn edited(edit: impl FnOnce(&mut Value)) -> String {
    let mut p = random_lite();
    edit(&mut p.json);
    load_err(p)
}

/// Replaces the RPN graph and records its sha256, so that only the graph is wrong.
fn with_rpn(rpn: Vec<u8>) -> Bundle {
    let mut p = random_lite();
    p.json["sha256"]["rpn.onnx"] = sha256_hex(&rpn).into();
    p.rpn = rpn;
    load(p).unwrap()
}

fn detector(b: Bundle) -> Result<Detector, InferError> {
    Detector::new(
        b,
        DetectorOptions {
            sessions: 1,
            intra_threads: 1,
            ..Default::default()
        },
    )
}

#[test]
fn the_shipped_bundles_load_and_say_what_their_log_scales_are() {
    let lite = Bundle::load(&repo().join(DEFAULT)).unwrap();
    assert_eq!(lite.log_scales(), LogScaleLayout::Corners24);
    // The shipped default is calibrated (models/scripts/calibrate_bundle.sh), never on val.
    let cal = lite
        .calibration()
        .expect("the default bundle is calibrated");
    assert_ne!(cal.split, "val");
    assert_eq!(lite.uncertainty_note(), None);
    assert_eq!(lite.bins.channels, 76);
    assert_eq!(lite.model.config.rcnn.final_max_boxes, 100);
    // Committed: the default and at most two references, each a trained one (the
    // untrained test bundle is in tests/data/), none calibrated on val.
    let all = committed_bundles();
    assert!(all.contains(&repo().join(DEFAULT)), "{all:?}");
    assert!(
        all.len() <= 3,
        "more than the default and two references: {all:?}"
    );
    for p in all {
        let b = Bundle::load(&p).unwrap();
        assert_ne!(b.log_scales(), LogScaleLayout::Untrained, "{p:?}");
        if let Some(c) = b.calibration() {
            assert_ne!(c.split, "val", "{p:?}");
        }
    }
    let random = load(random_lite()).unwrap();
    assert_eq!(random.log_scales(), LogScaleLayout::Untrained);
    assert!(random.uncertainty_note().unwrap().contains("not trained"));
}

#[test]
fn a_missing_or_unknown_key_is_refused_naming_it_and_the_file() {
    let e = edited(|j| {
        j.as_object_mut().unwrap().remove("corner_order");
    });
    assert!(
        e.contains("corner_order") && e.ends_with("tampered/model.json"),
        "{e}"
    );
    let e = edited(|j| {
        j["calibrations"] = Value::Null;
    });
    assert!(e.contains("unknown field `calibrations`"), "{e}");
    let e = edited(|j| {
        j["config"]["rcnn"]
            .as_object_mut()
            .unwrap()
            .remove("final_max_boxes");
    });
    assert!(e.contains("final_max_boxes"), "{e}");
    let e = edited(|j| {
        j["nms"]["extra"] = 1.into();
    });
    assert!(e.contains("unknown field `extra`"), "{e}");
}

#[test]
fn semantics_that_disagree_with_the_config_or_cu_core_are_refused() {
    let e = edited(|j| {
        let c = j["corner_order"]["signs_x_top_z"].as_array_mut().unwrap();
        c.swap(0, 1);
    });
    assert!(e.contains("corner_order: corner 0"), "{e}");
    let e = edited(|j| j["nms"]["final_max_boxes"] = 50.into());
    assert!(e.contains("nms.final_max_boxes"), "{e}");
    let e = edited(|j| j["config"]["rcnn"]["final_max_boxes"] = 0.into());
    assert!(e.contains("nms.final_max_boxes"), "{e}");
    let e = edited(|j| {
        j["config"]["rcnn"]["final_max_boxes"] = 0.into();
        j["nms"]["final_max_boxes"] = 0.into();
    });
    assert!(e.contains("final_max_boxes must be > 0"), "{e}");
    let e = edited(|j| j["rpn"]["bins"]["layout"]["x_res"] = 25.into());
    assert!(e.contains("rpn.bins.layout"), "{e}");
    let e = edited(|j| j["rpn"]["bins"]["layout"]["nh"] = 11.into());
    assert!(e.contains("rpn.bins.layout"), "{e}");
    let e = edited(|j| j["rcnn"]["log_scales"] = "corners25".into());
    assert!(e.contains("corners25"), "{e}");
    let e = edited(|j| j["rcnn"]["nms_thresh"] = 0.5.into());
    assert!(e.contains("rcnn.score_thresh / rcnn.nms_thresh"), "{e}");
}

#[test]
fn a_sha256_mismatch_names_the_graph() {
    let mut p = random_lite();
    let n = p.rcnn.len() / 3;
    p.rcnn[n] ^= 1;
    let e = load_err(p);
    assert!(
        e.contains("sha256") && e.ends_with("tampered/rcnn.onnx"),
        "{e}"
    );
}

#[test]
fn other_format_versions_are_refused_with_the_way_out() {
    let e = edited(|j| j["format_version"] = 3.into());
    assert!(e.contains("format_version 3 is newer"), "{e}");
    let e = edited(|j| j["format_version"] = 1.into());
    assert!(
        e.contains("format_version 1 is older") && e.contains("cumodels.export --migrate"),
        "{e}"
    );
    let e = edited(|j| {
        j.as_object_mut().unwrap().remove("format_version");
    });
    assert!(e.contains("no format_version"), "{e}");
}

#[test]
fn a_truncated_graph_is_an_error_naming_it() {
    let rpn = random_lite().rpn;
    let b = with_rpn(rpn[..rpn.len() / 2].to_vec());
    let e = detector(b).err().unwrap().to_string();
    assert!(e.ends_with("tampered/rpn.onnx"), "{e}");
}

#[test]
fn a_graph_whose_declared_output_shape_disagrees_is_refused_at_load() {
    let b = with_rpn(std::fs::read(tampered("rpn_reg75.onnx")).unwrap());
    let e = detector(b).err().unwrap().to_string();
    assert!(
        e.contains("output rpn_reg is float32 [4096, 75]")
            && e.contains("model.json says float32 [4096, 76]")
            && e.ends_with("tampered/rpn.onnx"),
        "{e}"
    );
}

#[test]
fn a_graph_whose_output_shape_disagrees_on_a_frame_is_refused_on_the_first_run() {
    let b = with_rpn(std::fs::read(tampered("rpn_reg75_dynamic.onnx")).unwrap());
    let det = detector(b).unwrap();
    let t = Path::new(&std::env::var_os("CARGO_MANIFEST_DIR").unwrap())
        .join("tests/data/parity/training");
    let job = FrameJob {
        velodyne: t.join("velodyne/000001.bin"),
        calib: t.join("calib/000001.txt"),
    };
    let scan = files::read_scan(&job, (1242.0, 375.0)).unwrap();
    let e = det.detect(&scan).unwrap_err().to_string();
    assert!(
        e.contains("output rpn_reg has shape [4096, 75]")
            && e.contains("[4096, 76]")
            && e.ends_with("tampered/rpn.onnx"),
        "{e}"
    );
}

/// The shipped default bundle as parts, its model.json edited by `edit`.
fn lite_with(edit: impl FnOnce(&mut Value)) -> Result<Bundle, InferError> {
    let dir = repo().join(DEFAULT);
    let mut json: Value =
        serde_json::from_slice(&std::fs::read(dir.join("model.json")).unwrap()).unwrap();
    edit(&mut json);
    Bundle::from_parts(
        PathBuf::from("tampered"),
        &serde_json::to_vec(&json).unwrap(),
        std::fs::read(dir.join("rpn.onnx")).unwrap(),
        std::fs::read(dir.join("rcnn.onnx")).unwrap(),
    )
}

fn sidecar_of(b: Bundle) -> cu_core::sidecar::Sidecar {
    let det = detector(b).unwrap();
    let t = Path::new(&std::env::var_os("CARGO_MANIFEST_DIR").unwrap())
        .join("tests/data/parity/training");
    let job = FrameJob {
        velodyne: t.join("velodyne/000001.bin"),
        calib: t.join("calib/000001.txt"),
    };
    let scan = files::read_scan(&job, (1242.0, 375.0)).unwrap();
    let fo = det.detect(&scan).unwrap();
    let side = files::sidecar("000001", &job, &det, &fo.detections, scan.image_size);
    // What is written parses back (and passes the reader's checks).
    let text = side.to_json(Path::new("000001.json")).unwrap();
    cu_core::sidecar::Sidecar::parse(&text, Path::new("000001.json")).unwrap()
}

#[test]
fn a_calibrated_bundle_writes_raw_and_calibrated_values_and_an_uncalibrated_one_says_so() {
    let cal = sidecar_of(lite_with(|_| {}).unwrap());
    let raw = sidecar_of(
        lite_with(|j| {
            j.as_object_mut().unwrap().remove("calibration");
        })
        .unwrap(),
    );
    let (cs, rs) = (
        cal.calibration.clone().unwrap(),
        raw.calibration.clone().unwrap(),
    );
    assert!(
        cs.applied && cs.note.contains("calibrated: isotonic fitted on split"),
        "{cs:?}"
    );
    assert!(
        !rs.applied && rs.note.contains("no calibration section"),
        "{rs:?}"
    );
    assert!(!cal.detections.is_empty());
    assert_eq!(cal.detections.len(), raw.detections.len());
    let section = lite_with(|_| {}).unwrap().model.calibration.unwrap();
    for (c, r) in cal.detections.iter().zip(&raw.detections) {
        assert!(r.calibrated.is_none());
        let mut c_raw = c.clone();
        let k = c_raw.calibrated.take().expect("calibrated values");
        // The raw values are the same with and without a calibration.
        assert_eq!(&c_raw, r);
        let want = section.apply(&c.box3, &c.scales.unwrap()).unwrap();
        // (Through JSON text: equal to the last bits or so.)
        for (a, b) in k.variances.to_array().iter().zip(want.variances) {
            assert!((a - b).abs() <= 1e-12 * b.abs(), "{a} vs {b}");
        }
        let f: [f64; 7] = std::array::from_fn(|p| {
            section
                .method
                .variance_factor(section.maps.params.as_array()[p])
        });
        for (p, fp) in f.iter().enumerate() {
            let v = k.variances.to_array()[p];
            let rec = k.recovered_variances.to_array()[p];
            assert!((v - fp * rec).abs() <= 1e-12 * v.abs().max(1e-30));
            assert!((k.covariance[p][p] - v).abs() <= 1e-12 * v.abs().max(1e-30));
        }
    }
    // The stderr note of an uncalibrated bundle, once per run (cu detect prints it).
    let plain = lite_with(|j| {
        j.as_object_mut().unwrap().remove("calibration");
    })
    .unwrap();
    assert!(
        plain
            .uncertainty_note()
            .unwrap()
            .contains("no calibration section")
    );
    assert!(plain.describe().ends_with(DEFAULT) || !plain.describe().contains("calibrated"));
}

#[test]
fn a_tampered_calibration_is_refused_naming_the_field() {
    for (edit, field) in [
        (
            Box::new(|j: &mut Value| {
                j["calibration"]["maps"]["params"]["x"]["scaling"]["factor"] = (-1.0).into();
            }) as Box<dyn FnOnce(&mut Value)>,
            "calibration.maps.params.x.scaling.factor",
        ),
        (
            Box::new(|j: &mut Value| {
                j["calibration"]["maps"]["share"]["translation"] = 1.5.into();
            }),
            "calibration.maps.share",
        ),
        (
            Box::new(|j: &mut Value| {
                j["calibration"]["split"] = "other".into();
            }),
            "calibration.maps.fitted_on",
        ),
        (
            Box::new(|j: &mut Value| {
                j["calibration"]["maps"]["corner_axes"]["y"]["isotonic"]["raw"][1] = 2.0.into();
            }),
            "calibration.maps.corner_axes.y.isotonic",
        ),
        (
            Box::new(|j: &mut Value| {
                j["calibration"]["method"] = "magic".into();
            }),
            "unknown variant `magic`",
        ),
        (
            Box::new(|j: &mut Value| {
                j["calibration"]["extra"] = 1.into();
            }),
            "unknown field `extra`",
        ),
    ] {
        let e = lite_with(edit).unwrap_err().to_string();
        assert!(
            e.contains(field) && e.ends_with("tampered/model.json"),
            "{field}: {e}"
        );
    }
}

/// Every bundle committed under models/ (a directory with a model.json).
fn committed_bundles() -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(repo().join("models"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.join("model.json").is_file())
        .collect();
    v.sort();
    v
}

#[test]
fn bundles_that_share_both_graphs_are_told_apart_by_their_digest() {
    // The same graphs with and without a calibration section: the graph hashes agree, the
    // bundle digest does not; the raw digest (what uncalibrated outputs depend on) does.
    let lite = repo().join(DEFAULT);
    let json = std::fs::read(lite.join("model.json")).unwrap();
    let rpn = std::fs::read(lite.join("rpn.onnx")).unwrap();
    let rcnn = std::fs::read(lite.join("rcnn.onnx")).unwrap();
    let mut uncal: Value = serde_json::from_slice(&json).unwrap();
    assert!(
        uncal
            .as_object_mut()
            .unwrap()
            .remove("calibration")
            .is_some()
    );
    let a = Bundle::from_parts("a".into(), &json, rpn.clone(), rcnn.clone()).unwrap();
    let b =
        Bundle::from_parts("b".into(), &serde_json::to_vec(&uncal).unwrap(), rpn, rcnn).unwrap();
    assert_eq!(a.model.sha256, b.model.sha256);
    assert_ne!(a.digest.bundle, b.digest.bundle);
    assert_eq!(a.digest.raw, b.digest.raw);
    // Where it is read from does not change it.
    assert_eq!(Bundle::load(&lite).unwrap().digest, a.digest);
    // Every committed bundle has its own digest, including those that share an rpn.onnx.
    let all: Vec<(PathBuf, Bundle)> = committed_bundles()
        .into_iter()
        .map(|p| (p.clone(), Bundle::load(&p).unwrap()))
        .collect();
    assert!(all.len() >= 2, "{} committed bundles", all.len());
    for (i, (pa, a)) in all.iter().enumerate() {
        for (pb, b) in &all[i + 1..] {
            assert_ne!(a.digest.bundle, b.digest.bundle, "{pa:?} and {pb:?}");
        }
    }
}
