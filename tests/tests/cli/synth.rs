//! `cu synth` as a user runs it.

use cu_tests::{TempDir, cu, run};
use std::path::Path;

fn synth(out: &Path, extra: &[&str]) -> std::process::Output {
    run(cu()
        .args(["synth", "-q", "--frames", "4", "--seed", "5", "--out"])
        .arg(out)
        .args(extra))
}

fn tree_bytes(root: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let rel = p.strip_prefix(root).unwrap().display().to_string();
                out.push((rel, std::fs::read(&p).unwrap()));
            }
        }
    }
    out.sort();
    out
}

#[test]
fn synth_writes_a_kitti_layout_that_cu_reads_and_is_deterministic() {
    let tmp = TempDir::new("synth");
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    let out = synth(&a, &[]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout).starts_with("wrote 4 frames (2 train, 2 val)"));
    // Same arguments on one thread: byte-identical files.
    let out = run(cu()
        .env("RAYON_NUM_THREADS", "1")
        .args(["synth", "-q", "--frames", "4", "--seed", "5", "--out"])
        .arg(&b));
    assert!(out.status.success());
    let (ta, tb) = (tree_bytes(&a), tree_bytes(&b));
    assert_eq!(ta.len(), 4 * 3 + 3);
    assert!(
        ta == tb,
        "cu synth is not deterministic across thread counts"
    );
    let check = run(cu()
        .args(["check", "-q", "--split", "trainval", "--data"])
        .arg(&a));
    assert!(
        check.status.success(),
        "{}",
        String::from_utf8_lossy(&check.stderr)
    );
    assert!(String::from_utf8_lossy(&check.stdout).starts_with("4 of 4 frames read"));
}

#[test]
fn synth_refuses_a_non_empty_directory_and_bad_flags() {
    let tmp = TempDir::new("synth-bad");
    std::fs::write(tmp.path().join("keep.txt"), "mine").unwrap();
    let out = synth(tmp.path(), &[]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains(&tmp.path().display().to_string()), "{err}");
    assert_eq!(
        std::fs::read_to_string(tmp.path().join("keep.txt")).unwrap(),
        "mine"
    );
    let out = synth(&tmp.path().join("new"), &["--val-fraction", "1.5"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("val fraction"));
    let out = synth(&tmp.path().join("new"), &["--car-roof-gap", "0.5"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("car roof gap"));
    assert!(!tmp.path().join("new").exists());
}

#[test]
fn synth_with_a_car_roof_gap_writes_the_same_labels_over_other_points() {
    let tmp = TempDir::new("synth-roof");
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    assert!(synth(&a, &[]).status.success());
    let out = synth(&b, &["--car-roof-gap", "0.05"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let (ta, tb) = (tree_bytes(&a), tree_bytes(&b));
    assert_eq!(ta.len(), tb.len());
    let mut cars = 0;
    for ((name, x), (_, y)) in ta.iter().zip(&tb) {
        if name.contains("label_2") {
            let (x, y) = (String::from_utf8_lossy(x), String::from_utf8_lossy(y));
            // Every box is the same; a DontCare region's 2D box may follow a lower roof.
            let boxes = |t: &str| -> Vec<String> {
                t.lines()
                    .filter(|l| !l.starts_with("DontCare"))
                    .map(String::from)
                    .collect()
            };
            assert_eq!(boxes(&x), boxes(&y), "{name}");
            cars += boxes(&x).iter().filter(|l| l.starts_with("Car ")).count();
        }
    }
    assert!(cars > 0, "no car in the 4 frames");
    let scans = |t: &[(String, Vec<u8>)]| -> Vec<Vec<u8>> {
        t.iter()
            .filter(|(n, _)| n.contains("velodyne"))
            .map(|(_, v)| v.clone())
            .collect()
    };
    assert_ne!(scans(&ta), scans(&tb));
}

#[test]
fn synthetic_labels_against_themselves_give_100_ap_where_the_curve_fills() {
    let tmp = TempDir::new("synth-self");
    let root = tmp.path().join("k");
    let out = run(cu()
        .args(["synth", "-q", "--frames", "60", "--seed", "11", "--out"])
        .arg(&root));
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let pred = tmp.path().join("pred");
    std::fs::create_dir_all(&pred).unwrap();
    for e in std::fs::read_dir(root.join("training/label_2")).unwrap() {
        let e = e.unwrap();
        let text = std::fs::read_to_string(e.path()).unwrap();
        let lines: String = text
            .lines()
            .filter(|l| !l.starts_with("DontCare"))
            .map(|l| format!("{l} 1.0\n"))
            .collect();
        std::fs::write(pred.join(e.file_name()), lines).unwrap();
    }
    let json = tmp.path().join("r.json");
    let out = run(cu()
        .args(["eval", "-q", "--split", "trainval", "--data"])
        .arg(&root)
        .arg("--pred")
        .arg(&pred)
        .arg("--json")
        .arg(&json));
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let r: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    let n_car = r["gt"]["Car"][1].as_u64().unwrap();
    assert!(n_car >= 41, "only {n_car} moderate cars in 60 frames");
    for class in ["Car", "Pedestrian", "Cyclist"] {
        for d in 0..3 {
            let n = r["gt"][class][d].as_u64().unwrap();
            // The devkit's 41-point curve reaches min(n, 41) points: 100 once n >= 41.
            let want = if n == 0 {
                0.0
            } else {
                (n.min(41) as f64 - 1.0) / 40.0 * 100.0
            };
            for metric in ["bbox", "bev", "3d", "aos"] {
                let got = r["ap"][class][metric]["R40"][d].as_f64().unwrap();
                assert!(
                    (got - want).abs() < 1e-6,
                    "{class} {metric} d{d} (n={n}): {got}"
                );
            }
        }
    }
}

#[test]
fn synth_with_layouts_takes_the_objects_of_real_label_files() {
    let tmp = TempDir::new("synth-layouts");
    let lay = tmp.path().join("lay");
    std::fs::create_dir_all(lay.join("training/label_2")).unwrap();
    let car = "Car 0.00 0 -1.58 587.01 173.33 614.12 200.12 1.65 1.67 3.64 -0.65 1.71 16.70 -1.59";
    std::fs::write(
        lay.join("training/label_2/000007.txt"),
        format!("{car}\nDontCare -1 -1 -10 1 2 3 4 -1 -1 -1 -1000 -1000 -1000 -10\n"),
    )
    .unwrap();
    let out_dir = tmp.path().join("k");
    let out = synth(&out_dir, &["--layouts", lay.to_str().unwrap()]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for i in 0..4 {
        let text =
            std::fs::read_to_string(out_dir.join(format!("training/label_2/{i:06}.txt"))).unwrap();
        let cars: Vec<&str> = text.lines().filter(|l| l.starts_with("Car ")).collect();
        assert_eq!(cars.len(), 1, "{text}");
        // Same 3D box (fields 9-15) as the layout line.
        let f: Vec<&str> = cars[0].split_whitespace().collect();
        let g: Vec<&str> = car.split_whitespace().collect();
        assert_eq!(f[8..15], g[8..15], "{text}");
    }
    // A malformed layout line: exit 2, naming file and line.
    std::fs::write(
        lay.join("training/label_2/000009.txt"),
        format!("{car}\nCar 0 0 0 1 2 3\n"),
    )
    .unwrap();
    let out = synth(
        &tmp.path().join("k2"),
        &["--layouts", lay.to_str().unwrap()],
    );
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("000009.txt:2"), "{err}");
}
