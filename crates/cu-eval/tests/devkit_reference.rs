//! `cu-eval` against the official KITTI C++ devkit: AP (R11 and R40) and the 41-point
//! curves equal the devkit's on generated fixtures that exercise every rule of the
//! evaluation (see `tests/data/README.md` for how the reference numbers were made).
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::float_cmp,
    missing_docs
)]

use cu_eval::kitti_ap::{Class, Metric};
use cu_eval::{EvalReport, evaluate, load_frames};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

/// The devkit prints its precision fractions with 6 decimals (`%f`), so each printed point is
/// within 5e-7 of the exact fraction: 5e-5 percentage points, and so is any mean of them (an
/// AP). That is the tolerance asserted, on every AP and every curve point (the documented
/// worst differences, 2e-5 and 5e-5 points, are within it). The 1e-9 is float noise.
const DEVKIT_ROUNDING: f64 = 5e-5 + 1e-9;

fn data() -> PathBuf {
    Path::new(&std::env::var_os("CARGO_MANIFEST_DIR").unwrap()).join("tests/data")
}

/// Evaluates the fixture at `root` and compares with `reference`; returns the worst AP and
/// curve differences in percentage points.
fn compare(root: &Path, reference: &Value) -> (f64, f64) {
    let (_, frames) = load_frames(
        root,
        &cu_core::KittiRoot::new(root).split_list("val"),
        &root.join("pred"),
        &|| {},
    )
    .unwrap();
    assert_eq!(frames.len() as u64, reference["frames"].as_u64().unwrap());
    let report: EvalReport = evaluate(&frames, &Class::ALL);
    let mut worst_ap = 0.0f64;
    let mut worst_curve = 0.0f64;
    for class in Class::ALL {
        let name = class.name();
        for metric in ["bbox", "bev", "3d", "aos"] {
            for method in ["R11", "R40"] {
                let want = &reference["ap"][name][metric][method];
                let got = &report.ap[name][metric];
                let got = if method == "R11" { got.r11 } else { got.r40 };
                for d in 0..3 {
                    let w = want[d].as_f64().unwrap();
                    let diff = (got[d] - w).abs();
                    assert!(
                        diff <= DEVKIT_ROUNDING,
                        "{name} {metric} {method} difficulty {d}: cu {} vs devkit {w}",
                        got[d]
                    );
                    worst_ap = worst_ap.max(diff);
                }
            }
        }
        let cc = report.curves.iter().find(|c| c.class == class).unwrap();
        for m in Metric::ALL {
            for d in 0..3 {
                let want = reference["precision"][name][m.name()][d]
                    .as_array()
                    .unwrap();
                let got = &cc.curves[m as usize][d].precision;
                for (i, w) in want.iter().enumerate() {
                    let diff = (got[i] * 100.0 - w.as_f64().unwrap()).abs();
                    assert!(
                        diff <= DEVKIT_ROUNDING,
                        "{name} {} d{d} point {i}: {diff:.2e}",
                        m.name()
                    );
                    worst_curve = worst_curve.max(diff);
                }
            }
        }
    }
    (worst_ap, worst_curve)
}

fn reference(path: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

#[test]
fn committed_fixture_equals_the_devkit() {
    let root = data().join("eval_fixture");
    let (ap, curve) = compare(&root, &reference(&root.join("reference.json")));
    println!(
        "200-frame fixture: worst AP difference {ap:.2e} points, worst curve point {curve:.2e}"
    );
}

/// Regenerates the 1000-frame fixture with the committed generator (Python 3, stdlib only)
/// and checks the devkit's numbers on it.
#[test]
fn regenerated_1000_frame_fixture_equals_the_devkit() {
    let reference = reference(&data().join("eval_fixture_1000_reference.json"));
    let out = std::env::temp_dir().join(format!("cu-eval-fixture-1000-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let status = Command::new("python3")
        .arg(data().join("gen_eval_fixture.py"))
        .args(["--frames", "1000", "--seed", "1000", "--sha256", "--out"])
        .arg(&out)
        .output()
        .expect("python3 is needed to regenerate the fixture");
    assert!(
        status.status.success(),
        "{}",
        String::from_utf8_lossy(&status.stderr)
    );
    let digest = String::from_utf8_lossy(&status.stdout);
    let want = reference["generator_sha256"].as_str().unwrap();
    assert!(
        digest.contains(want),
        "generator output differs: {digest} vs {want}"
    );
    let (ap, curve) = compare(&out, &reference);
    println!(
        "1000-frame fixture: worst AP difference {ap:.2e} points, worst curve point {curve:.2e}"
    );
    std::fs::remove_dir_all(&out).unwrap();
}
