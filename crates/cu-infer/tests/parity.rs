//! Parity of the Rust pipeline (ONNX Runtime) with the PyTorch pipeline of `cumodels` on the
//! committed fixtures: three small frames (`tests/data/parity/`), run with the untrained test
//! bundle `tests/data/random-lite` (`tests/data/parity/expected.json`) and with every trained
//! bundle committed under models/ with its PyTorch weights (`models/<name>/torch/`, found by
//! listing models/; fixture `tests/data/parity-<name>/expected.json`), written by
//!
//!     .venv/bin/python models/scripts/parity_fixture.py --out crates/cu-infer/tests/data/parity
//!     .venv/bin/python models/scripts/parity_fixture.py --bundle models/<name> \
//!         --out crates/cu-infer/tests/data/parity-<name> \
//!         --kitti crates/cu-infer/tests/data/parity --split parity
//!
//! Same sampling and index inputs (sha256 of every array); box parameters, scores, log
//! scales and RPN logits within [`RANDOM_LITE_TOL`] / [`TRAINED_TOL`], a little above the
//! largest differences measured (printed with `--nocapture`). `CU_PARITY_DIR=DIR` (an
//! `expected.json` written with `--kitti ROOT`) and `CU_PARITY_ROOT=ROOT` check other frames,
//! e.g. the 15 real ones of `../shared/kitti-sample`. Needs libonnxruntime (`make venv`).
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use cu_infer::files::{self, FrameJob};
use cu_infer::{Bundle, Detector, DetectorOptions};
use serde_json::Value;
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};

fn hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}
fn sha_i64(v: &[i64]) -> String {
    hex(&v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>())
}
fn sha_f32(v: &[f32]) -> String {
    hex(&v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>())
}
fn f64s(v: &Value) -> Vec<f64> {
    let mut out = Vec::new();
    fn walk(v: &Value, out: &mut Vec<f64>) {
        match v {
            Value::Array(a) => a.iter().for_each(|x| walk(x, out)),
            Value::Number(n) => out.push(n.as_f64().unwrap()),
            _ => {}
        }
    }
    walk(v, &mut out);
    out
}
fn max_diff(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len(), "lengths differ");
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}
/// Box differences with the heading compared modulo 2 pi.
fn box_diff(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len(), "box counts differ");
    let mut m: f64 = 0.0;
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        let d = if i % 7 == 6 {
            cu_core::box3::wrap_angle(x - y).abs()
        } else {
            (x - y).abs()
        };
        m = m.max(d);
    }
    m
}

fn repo() -> PathBuf {
    Path::new(&std::env::var_os("CARGO_MANIFEST_DIR").unwrap()).join("../..")
}

/// random-lite: measured 2.4e-7 (boxes), 6.0e-8 (scores), 1.7e-10 (log scales), 0 (RPN
/// logits); asserted at about twice that (README.md's Verification table says both).
const RANDOM_LITE_TOL: Diffs = Diffs {
    boxes: 5e-7,
    scores: 1.2e-7,
    log_scales: 4e-10,
    rpn_cls: 1e-7,
};

/// The committed trained bundles (graphs of `cumodels.fuse`: BatchNorm folded in, sums in
/// another order than PyTorch's), measured on the three frames (`--nocapture` prints them):
/// boxes 3.8e-6 (one float32 ulp of 40 m), scores 1.2e-6, log scales 1.4e-6, RPN logits 3.6e-6
/// at most; on the 15 real full scans of ../shared/kitti-sample (`CU_PARITY_DIR`, the
/// default) 3.8e-6, 2.5e-6, 1.4e-6 and 6.7e-6. Asserted at about twice the larger (boxes: two
/// ulps of 70 m, the far end of the area).
const TRAINED_TOL: Diffs = Diffs {
    boxes: 1.6e-5,
    scores: 5e-6,
    log_scales: 3e-6,
    rpn_cls: 1.4e-5,
};

fn data(rel: &str) -> PathBuf {
    Path::new(&std::env::var_os("CARGO_MANIFEST_DIR").unwrap())
        .join("tests/data")
        .join(rel)
}

/// The largest differences found, over all frames.
#[derive(Debug, Default)]
struct Diffs {
    boxes: f64,
    scores: f64,
    log_scales: f64,
    rpn_cls: f64,
}

/// Runs the bundle named by the fixture's `expected.json` on its frames under `root` and
/// checks every index input bit for bit and the numbers within `tol`; returns the largest
/// differences.
fn check(fixture: &Path, root: &Path, tol: &Diffs) -> Diffs {
    let exp: Value =
        serde_json::from_str(&std::fs::read_to_string(fixture.join("expected.json")).unwrap())
            .unwrap();
    let bundle = Bundle::load(&repo().join(exp["bundle"].as_str().unwrap())).unwrap();
    assert_eq!(
        exp["bundle_sha256"]["rpn.onnx"],
        bundle.model.sha256.rpn.as_str()
    );
    assert_eq!(
        exp["bundle_sha256"]["rcnn.onnx"],
        bundle.model.sha256.rcnn.as_str()
    );
    let det = Detector::new(
        bundle,
        DetectorOptions {
            sessions: 1,
            intra_threads: 2,
            ..Default::default()
        },
    )
    .unwrap();
    let (mut d_box, mut d_score, mut d_ls, mut d_cls, mut n_det) =
        (0.0f64, 0.0f64, 0.0f64, 0.0f64, 0);
    for f in exp["frames"].as_array().unwrap() {
        let id = f["id"].as_str().unwrap();
        let files = cu_core::KittiRoot::new(root).frame(id);
        let job = FrameJob {
            velodyne: files.velodyne,
            calib: files.calib,
        };
        let p = &det.config().points;
        let scan = files::read_scan(&job, (p.image_size[0], p.image_size[1])).unwrap();
        let o = det.detect(&scan).unwrap();
        assert_eq!(
            o.n_fov as u64,
            f["n_fov"].as_u64().unwrap(),
            "{id}: FOV points"
        );
        let pts: Vec<f32> = o.rpn_input.points.iter().flatten().copied().collect();
        assert_eq!(sha_f32(&pts), f["points_sha256"], "{id}: sampled points");
        let idx = &f["rpn_index_sha256"];
        for (l, sa) in o.rpn_input.sa.iter().enumerate() {
            assert_eq!(
                sha_i64(&sa.centers),
                idx[format!("sa{l}_centers")],
                "{id}: sa{l} centres"
            );
            for (s, g) in sa.groups.iter().enumerate() {
                assert_eq!(
                    sha_i64(g),
                    idx[format!("sa{l}_group{s}")],
                    "{id}: sa{l} group{s}"
                );
            }
        }
        for (k, fp) in o.rpn_input.fp.iter().enumerate() {
            let i: Vec<i64> = fp.idx.iter().flatten().copied().collect();
            let w: Vec<f32> = fp.weight.iter().flatten().copied().collect();
            assert_eq!(sha_i64(&i), idx[format!("fp{k}_idx")], "{id}: fp{k} idx");
            assert_eq!(
                sha_f32(&w),
                idx[format!("fp{k}_weight")],
                "{id}: fp{k} weight"
            );
        }
        let head: Vec<f64> = o.rpn_cls[..32].iter().map(|&x| f64::from(x)).collect();
        d_cls = d_cls.max(max_diff(&head, &f64s(&f["rpn_cls_head"])));
        // proposals
        let pb: Vec<f64> = o.proposals.boxes.iter().flatten().copied().collect();
        let ps: Vec<f64> = o.proposals.scores.iter().map(|&x| f64::from(x)).collect();
        let db = box_diff(&pb, &f64s(&f["proposals"]));
        let ds = max_diff(&ps, &f64s(&f["proposal_scores"]));
        assert!(
            db < tol.boxes && ds < tol.scores,
            "{id}: proposals differ: boxes {db}, scores {ds}"
        );
        let empty: Vec<bool> = f["rcnn_empty"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_bool().unwrap())
            .collect();
        let kept: Vec<usize> = (0..empty.len()).filter(|&i| !empty[i]).collect();
        assert_eq!(o.rcnn_input.kept, kept, "{id}: empty ROIs");
        let ri = &f["rcnn_index_sha256"];
        assert_eq!(
            sha_i64(&o.rcnn_input.pooled_idx),
            ri["pooled_idx"],
            "{id}: pooled_idx"
        );
        for (l, (c, g)) in o.rcnn_input.sa.iter().enumerate() {
            assert_eq!(
                sha_i64(c),
                ri[format!("rsa{l}_centers")],
                "{id}: rsa{l} centres"
            );
            assert_eq!(
                sha_i64(g),
                ri[format!("rsa{l}_group")],
                "{id}: rsa{l} group"
            );
        }
        let rs: Vec<f64> = o.rcnn_scores.iter().map(|&x| f64::from(x)).collect();
        let rb: Vec<f64> = o.rcnn_boxes.iter().map(|&x| f64::from(x)).collect();
        d_score = d_score.max(max_diff(&rs, &f64s(&f["rcnn_scores"])));
        d_box = d_box.max(box_diff(&rb, &f64s(&f["rcnn_boxes"])));
        // final detections
        let e = &f["detections"];
        let eb = f64s(&e["boxes"]);
        assert_eq!(o.detections.len() * 7, eb.len(), "{id}: detection count");
        let gb: Vec<f64> = o
            .detections
            .iter()
            .flat_map(|d| {
                let b = d.box3;
                [b.x, b.y, b.z, b.h, b.w, b.l, b.ry]
            })
            .collect();
        let gs: Vec<f64> = o.detections.iter().map(|d| f64::from(d.score)).collect();
        let gl: Vec<f64> = o
            .detections
            .iter()
            .flat_map(|d| d.log_scales.map(f64::from))
            .collect();
        d_box = d_box.max(box_diff(&gb, &eb));
        d_score = d_score.max(max_diff(&gs, &f64s(&e["scores"])));
        d_ls = d_ls.max(max_diff(&gl, &f64s(&e["log_scales"])));
        n_det += o.detections.len();
    }
    eprintln!(
        "parity of {} over {} frames, {n_det} detections: max |box| diff {d_box:.3e}, max |score| diff {d_score:.3e}, max |log scale| diff {d_ls:.3e}, max |rpn_cls| diff {d_cls:.3e}",
        exp["bundle"],
        exp["frames"].as_array().unwrap().len()
    );
    assert!(n_det > 0, "no detection to compare");
    let got = Diffs {
        boxes: d_box,
        scores: d_score,
        log_scales: d_ls,
        rpn_cls: d_cls,
    };
    assert!(got.boxes < tol.boxes, "box parameters differ by {d_box}");
    assert!(got.scores < tol.scores, "scores differ by {d_score}");
    assert!(
        got.log_scales < tol.log_scales,
        "log scales differ by {d_ls}"
    );
    assert!(got.rpn_cls < tol.rpn_cls, "rpn_cls differs by {d_cls}");
    got
}

/// The untrained `tests/data/random-lite` on the three fixture frames (README: boxes within
/// 2.4e-7, scores 6e-8, log scales 1.7e-10). `CU_PARITY_DIR` / `CU_PARITY_ROOT` point it at
/// another fixture; one of a trained bundle is held to the trained tolerance.
#[test]
fn rust_pipeline_matches_pytorch() {
    let fixture = std::env::var_os("CU_PARITY_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| data("parity"));
    let root = std::env::var_os("CU_PARITY_ROOT")
        .map(PathBuf::from)
        .unwrap_or_else(|| fixture.clone());
    let exp: Value =
        serde_json::from_str(&std::fs::read_to_string(fixture.join("expected.json")).unwrap())
            .unwrap();
    let tol = if exp["bundle"] == "crates/cu-infer/tests/data/random-lite" {
        &RANDOM_LITE_TOL
    } else {
        &TRAINED_TOL
    };
    check(&fixture, &root, tol);
}

/// Every bundle committed under models/ with PyTorch weights (`<bundle>/torch/`) on the same
/// three frames: each must have its fixture `tests/data/parity-<name>` (no hand-kept list:
/// a new bundle without one fails here).
#[test]
fn every_committed_bundle_matches_pytorch() {
    let mut bundles: Vec<PathBuf> = std::fs::read_dir(repo().join("models"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.join("model.json").is_file() && p.join("torch").is_dir())
        .collect();
    bundles.sort();
    assert!(
        !bundles.is_empty(),
        "no committed bundle with torch/ weights"
    );
    for b in bundles {
        let name = b.file_name().unwrap().to_string_lossy().to_string();
        let fixture = data(&format!("parity-{name}"));
        assert!(
            fixture.join("expected.json").is_file(),
            "models/{name} has no parity fixture; make it with `.venv/bin/python \
             models/scripts/parity_fixture.py --bundle models/{name} --out \
             crates/cu-infer/tests/data/parity-{name} --kitti crates/cu-infer/tests/data/parity \
             --split parity`"
        );
        let got = check(&fixture, &data("parity"), &TRAINED_TOL);
        println!("models/{name}: {got:?}");
    }
}
