//! `cu eval` as a user runs it.

use cu_tests::{TempDir, copy_tree, cu, run, workspace};
use serde_json::Value;
use std::path::{Path, PathBuf};

fn fixture() -> PathBuf {
    workspace().join("crates/cu-eval/tests/data/eval_fixture")
}

fn sample() -> PathBuf {
    workspace().join("tests/data/kitti-sample")
}

/// Runs `cu eval --data ROOT --pred PRED [extra] --json <tmp>`, asserts success and returns
/// the JSON report and the printed table.
fn eval_json(
    tmp: &TempDir,
    root: &Path,
    pred: &Path,
    extra: &[&std::ffi::OsStr],
) -> (Value, String) {
    let json = tmp.path().join("report.json");
    let out = run(cu()
        .args(["eval", "--data"])
        .arg(root)
        .arg("--pred")
        .arg(pred)
        .args(extra)
        .arg("--json")
        .arg(&json));
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    (report, String::from_utf8(out.stdout).unwrap())
}

#[test]
fn eval_prints_the_table_and_writes_json_equal_to_the_devkit() {
    let tmp = TempDir::new("eval-json");
    let f = fixture();
    let (got, table) = eval_json(
        &tmp,
        &f,
        &f.join("pred"),
        &["--split".as_ref(), "val".as_ref()],
    );
    assert!(table.contains("Car AP R40 @0.70"), "{table}");
    assert!(table.contains("Cyclist AP R11 @0.50"), "{table}");
    let want: Value =
        serde_json::from_slice(&std::fs::read(f.join("reference.json")).unwrap()).unwrap();
    assert_eq!(got["frames"], 200);
    for class in ["Car", "Pedestrian", "Cyclist"] {
        for metric in ["bbox", "bev", "3d", "aos"] {
            for method in ["R11", "R40"] {
                for d in 0..3 {
                    let (g, w) = (
                        got["ap"][class][metric][method][d].as_f64().unwrap(),
                        want["ap"][class][metric][method][d].as_f64().unwrap(),
                    );
                    assert!(
                        (g - w).abs() < 0.01,
                        "{class} {metric} {method} {d}: {g} vs {w}"
                    );
                }
            }
        }
    }
}

/// The table `cu eval` prints, as a reviewer sees it: the devkit fixture's 200 frames (3
/// classes) give a committed insta snapshot (`tests/tests/cli/snapshots/eval_table.snap`),
/// so a change of the rendering, or of any AP, shows in the diff. Review a change with
/// `cargo insta review` (or rerun with `INSTA_UPDATE=always` and read the diff).
#[test]
fn eval_table_snapshot() {
    let f = fixture();
    let out = run(cu()
        .args(["eval", "-q", "--split", "val", "--data"])
        .arg(&f)
        .arg("--pred")
        .arg(f.join("pred")));
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let table = String::from_utf8(out.stdout).unwrap();
    let mut settings = insta::Settings::clone_current();
    settings.set_snapshot_path(workspace().join("tests/tests/cli/snapshots"));
    settings.set_prepend_module_to_snapshot(false);
    settings.bind(|| insta::assert_snapshot!("eval_table", table));
}

#[test]
fn loose_adds_the_looser_overlaps_and_keeps_the_official_values() {
    let tmp = TempDir::new("eval-loose");
    let f = fixture();
    let split: [&std::ffi::OsStr; 2] = ["--split".as_ref(), "val".as_ref()];
    let (official, _) = eval_json(&tmp, &f, &f.join("pred"), &split);
    let (loose, table) = eval_json(
        &tmp,
        &f,
        &f.join("pred"),
        &[split[0], split[1], "--loose".as_ref()],
    );
    assert!(official.get("loose").is_none());
    assert_eq!(loose["ap"], official["ap"]);
    assert!(table.contains("Car AP R40 @0.70, 0.50, 0.50"), "{table}");
    assert!(
        table.contains("Cyclist AP R11 @0.50, 0.25, 0.25"),
        "{table}"
    );
    assert_eq!(loose["loose"]["min_overlap"]["Pedestrian"][2], 0.25);
    for class in ["Car", "Pedestrian", "Cyclist"] {
        for d in 0..3 {
            let (lo, of) = (
                loose["loose"]["ap"][class]["3d"]["R40"][d]
                    .as_f64()
                    .unwrap(),
                official["ap"][class]["3d"]["R40"][d].as_f64().unwrap(),
            );
            assert!(lo >= of, "{class} {d}: loose {lo} < official {of}");
        }
    }
    // Intervals and comparisons are of the official overlaps only.
    let out = run(cu()
        .args(["eval", "--loose", "--bootstrap", "10", "--data"])
        .arg(&f)
        .arg("--pred")
        .arg(f.join("pred")));
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("cannot be used with"));
}

#[test]
fn real_labels_against_themselves() {
    // The 15 real frames' labels as results (score 1): every hit is a true positive; AP is
    // 100 at every recall point the devkit's curve reaches.
    let tmp = TempDir::new("eval-self");
    let pred = tmp.path().join("pred");
    std::fs::create_dir_all(&pred).unwrap();
    for e in std::fs::read_dir(sample().join("training/label_2")).unwrap() {
        let e = e.unwrap();
        let text = std::fs::read_to_string(e.path()).unwrap();
        let with_score: String = text
            .lines()
            .filter(|l| !l.trim().is_empty() && !l.starts_with("DontCare"))
            .map(|l| format!("{} 1.0\n", l.trim_end()))
            .collect();
        std::fs::write(pred.join(e.file_name()), with_score).unwrap();
    }
    let (r, _) = eval_json(&tmp, &sample(), &pred, &[]);
    assert_eq!(r["frames"], 15);
    for class in ["Car", "Pedestrian", "Cyclist"] {
        for d in 0..3 {
            let n = r["gt"][class][d].as_u64().unwrap();
            for metric in ["bbox", "bev", "3d", "aos"] {
                let r40 = r["ap"][class][metric]["R40"][d].as_f64().unwrap();
                // With n GT boxes matched at one score, the devkit's curve has min(n, 41)
                // points of precision 1: R40 = (min(n, 41) - 1) / 40.
                let want = if n == 0 {
                    0.0
                } else {
                    (n.min(41) as f64 - 1.0) / 40.0 * 100.0
                };
                assert!(
                    (r40 - want).abs() < 1e-6,
                    "{class} {metric} d{d} n={n}: {r40} vs {want}"
                );
            }
        }
    }
}

fn expect_error(args: &[&str], root: &std::path::Path, pred: &std::path::Path, needle: &str) {
    let out = run(cu()
        .arg("eval")
        .arg("--data")
        .arg(root)
        .arg("--pred")
        .arg(pred)
        .args(args));
    assert_eq!(
        out.status.code(),
        Some(2),
        "stdout: {}",
        String::from_utf8_lossy(&out.stdout)
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains(needle), "stderr {err:?} lacks {needle:?}");
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn bad_input_is_a_clear_error_with_exit_code_2() {
    let tmp = TempDir::new("eval-bad");
    let root = tmp.path().join("root");
    copy_tree(&fixture(), &root);
    let pred = root.join("pred");
    // Unknown class.
    expect_error(
        &["--classes", "Car,Bus"],
        &root,
        &pred,
        "unknown class \"Bus\"",
    );
    // Missing split.
    expect_error(
        &["--split", "nope"],
        &root,
        &pred,
        "split \"nope\" not found",
    );
    // Wrong field count in a result file: names file and line.
    let bad = pred.join("000003.txt");
    let mut text = std::fs::read_to_string(&bad).unwrap();
    text.push_str("Car 1 2 3\n");
    std::fs::write(&bad, &text).unwrap();
    let line = text.lines().count();
    expect_error(
        &[],
        &root,
        &pred,
        &format!(
            "expected 15 or 16 fields, found 4: {}:{line}",
            bad.display()
        ),
    );
    // NaN in a label.
    std::fs::write(&bad, "").unwrap();
    let label = root.join("training/label_2/000005.txt");
    let lt = std::fs::read_to_string(&label).unwrap();
    let first = lt.lines().next().unwrap().to_string();
    let mut fields: Vec<&str> = first.split_whitespace().collect();
    fields[13] = "nan";
    std::fs::write(&label, format!("{}\n", fields.join(" "))).unwrap();
    expect_error(
        &[],
        &root,
        &pred,
        &format!("not finite: \"nan\": {}:1", label.display()),
    );
    // Missing label file.
    std::fs::remove_file(&label).unwrap();
    expect_error(&[], &root, &pred, "000005.txt");
    // Result line without a score.
    std::fs::write(&label, format!("{first}\n")).unwrap();
    std::fs::write(&bad, format!("{first}\n")).unwrap();
    expect_error(&[], &root, &pred, "16th (the score) is required");
}

#[test]
fn split_may_be_a_path_and_missing_result_files_mean_no_detections() {
    let tmp = TempDir::new("eval-split");
    let ids = tmp.path().join("ids.txt");
    std::fs::write(&ids, "000000\n000001\n").unwrap();
    let empty = tmp.path().join("pred");
    std::fs::create_dir_all(&empty).unwrap();
    let (r, _) = eval_json(
        &tmp,
        &fixture(),
        &empty,
        &["--split".as_ref(), ids.as_os_str()],
    );
    assert_eq!(r["frames"], 2);
    assert_eq!(r["ap"]["Car"]["3d"]["R40"][1], 0.0);
}

/// A ground-truth box of zero, negative or absurd size: `cu eval` warns once per file,
/// naming the file and the first such line, and evaluates it as it is, as the devkit does.
#[test]
fn implausible_label_sizes_warn_once_per_file_and_change_nothing() {
    let tmp = TempDir::new("eval-sizes");
    let root = tmp.path().join("k");
    copy_tree(&fixture(), &root);
    let (before, _) = eval_json(
        &tmp,
        &root,
        &root.join("pred"),
        &["--split".as_ref(), "val".as_ref()],
    );
    // Frame 000000: the 3D height of its first box to 0 and of a second to 1e308; frame
    // 000001: a negative length. The 2D boxes, truncation and occlusion stay.
    let set = |id: &str, edits: &[(usize, usize, &str)]| {
        let p = root.join(format!("training/label_2/{id}.txt"));
        let text = std::fs::read_to_string(&p).unwrap();
        let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
        for &(line, field, value) in edits {
            let mut f: Vec<&str> = lines[line].split_whitespace().collect();
            assert_ne!(f[0], "DontCare");
            f[field] = value;
            lines[line] = f.join(" ");
        }
        std::fs::write(&p, lines.join("\n") + "\n").unwrap();
    };
    set("000000", &[(0, 8, "0"), (1, 8, "1e308")]);
    set("000001", &[(0, 10, "-3.5")]);
    let json = tmp.path().join("after.json");
    let out = run(cu()
        .args(["eval", "--data"])
        .arg(&root)
        .arg("--pred")
        .arg(root.join("pred"))
        .arg("--json")
        .arg(&json));
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let err = String::from_utf8_lossy(&out.stderr);
    let warnings: Vec<&str> = err.lines().filter(|l| l.contains("warning")).collect();
    assert_eq!(warnings.len(), 2, "{err}");
    assert!(
        warnings[0].contains("h = 0")
            && warnings[0].contains("and 1 more line")
            && warnings[0].ends_with("label_2/000000.txt:1"),
        "{}",
        warnings[0]
    );
    assert!(
        warnings[1].contains("l = -3.5") && warnings[1].ends_with("label_2/000001.txt:1"),
        "{}",
        warnings[1]
    );
    // The boxes stay in the ground truth (as in the devkit): the same GT counts, and the
    // same 2D AP (which the 3D size does not enter).
    let after: Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    assert_eq!(after["gt"], before["gt"]);
    assert_eq!(after["frames"], before["frames"]);
    assert_eq!(after["detections"], before["detections"]);
    for class in ["Car", "Pedestrian", "Cyclist"] {
        assert_eq!(
            after["ap"][class]["bbox"], before["ap"][class]["bbox"],
            "{class}"
        );
    }
}
