//! `SynthConfig::only` (`cu synth --only`): a subset of the frames, byte-identical to the
//! full run's, with split lists that list only the frames written. Small scans (600
//! columns) keep the tests fast in debug builds.

// Test helpers may panic: unwrap is allowed in tests (clippy.toml), helpers included.
#![allow(clippy::unwrap_used)]

use cu_sim::{FrameSelection, SimError, SynthConfig, frame_id};
use std::path::Path;

fn config(out: &Path) -> SynthConfig {
    let mut c = SynthConfig::new(out);
    c.frames = 12;
    c.seed = 7;
    c.val_fraction = 0.5;
    c.sensor.columns = 600;
    c
}

fn list(root: &Path, name: &str) -> Vec<String> {
    std::fs::read_to_string(root.join("ImageSets").join(format!("{name}.txt")))
        .unwrap()
        .lines()
        .map(str::to_string)
        .collect()
}

fn ids(indices: &[usize]) -> Vec<String> {
    indices.iter().map(|&i| frame_id(i)).collect()
}

fn frame_files(root: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(root.join("training/velodyne"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    names
}

fn same_files(a: &Path, b: &Path, indices: &[usize]) {
    for &i in indices {
        let id = frame_id(i);
        for rel in [
            format!("training/velodyne/{id}.bin"),
            format!("training/label_2/{id}.txt"),
            format!("training/calib/{id}.txt"),
        ] {
            let (x, y) = (
                std::fs::read(a.join(&rel)).unwrap(),
                std::fs::read(b.join(&rel)).unwrap(),
            );
            assert!(x == y, "{rel} differs between the full run and the subset");
        }
    }
}

#[test]
fn a_val_subset_is_byte_identical_to_the_full_run_and_lists_only_its_frames() {
    let tmp = tempfile::tempdir().unwrap();
    let (full, sub) = (tmp.path().join("full"), tmp.path().join("sub"));
    let cfg = config(&full);
    let report = cu_sim::synthesize(&cfg, &|_, _| {}).unwrap();
    assert_eq!((report.frames, report.train, report.val), (12, 6, 6));
    let full_val = list(&full, "val");
    assert_eq!(full_val.len(), 6);

    let mut cfg = config(&sub);
    cfg.only = Some(FrameSelection::parse("val:3").unwrap());
    let totals = std::sync::Mutex::new(Vec::new());
    let report = cu_sim::synthesize(&cfg, &|done, total| {
        totals.lock().unwrap().push((done, total));
    })
    .unwrap();
    // The progress and the report count the frames written.
    let mut totals = totals.into_inner().unwrap();
    totals.sort_unstable();
    assert_eq!(totals, vec![(1, 3), (2, 3), (3, 3)]);
    assert_eq!((report.frames, report.train, report.val), (3, 0, 3));
    assert_eq!(report.lists, ["train", "val", "trainval", "val3"]);

    let first3 = full_val[..3].to_vec();
    let indices: Vec<usize> = first3.iter().map(|s| s.parse().unwrap()).collect();
    assert_eq!(
        frame_files(&sub),
        first3
            .iter()
            .map(|s| format!("{s}.bin"))
            .collect::<Vec<_>>()
    );
    same_files(&full, &sub, &indices);
    assert_eq!(list(&sub, "val"), first3);
    assert_eq!(list(&sub, "val3"), first3);
    assert_eq!(list(&sub, "trainval"), first3);
    assert!(list(&sub, "train").is_empty());
    // The labels are not written for frames outside the selection either.
    assert_eq!(
        std::fs::read_dir(sub.join("training/label_2"))
            .unwrap()
            .count(),
        3
    );

    // Adding train frames incrementally (overwrite): the files are again those of the full
    // run; the lists describe this run's frames, an earlier run's extra list stays.
    let mut cfg = config(&sub);
    cfg.overwrite = true;
    cfg.only = Some(FrameSelection::parse("train:2,val:1").unwrap());
    let report = cu_sim::synthesize(&cfg, &|_, _| {}).unwrap();
    assert_eq!((report.frames, report.train, report.val), (3, 2, 1));
    assert_eq!(report.lists, ["train", "val", "trainval", "train2", "val1"]);
    let full_train = list(&full, "train");
    assert_eq!(list(&sub, "train"), full_train[..2].to_vec());
    assert_eq!(list(&sub, "train2"), full_train[..2].to_vec());
    assert_eq!(list(&sub, "val"), full_val[..1].to_vec());
    assert_eq!(list(&sub, "val1"), full_val[..1].to_vec());
    let mut both: Vec<String> = full_train[..2]
        .iter()
        .chain(&full_val[..1])
        .cloned()
        .collect();
    both.sort();
    assert_eq!(list(&sub, "trainval"), both);
    assert_eq!(list(&sub, "val3"), first3);
    assert_eq!(frame_files(&sub).len(), 5);
    let train2: Vec<usize> = full_train[..2].iter().map(|s| s.parse().unwrap()).collect();
    same_files(&full, &sub, &train2);
    same_files(&full, &sub, &indices);
}

#[test]
fn an_id_list_file_selects_its_frames_in_index_order() {
    let tmp = tempfile::tempdir().unwrap();
    let file = tmp.path().join("ids.txt");
    std::fs::write(&file, "000005\n\n000000\r\n 000010 \n").unwrap();
    let sel = FrameSelection::parse(file.to_str().unwrap()).unwrap();
    let out = tmp.path().join("out");
    let mut cfg = config(&out);
    cfg.only = Some(sel);
    assert_eq!(cfg.selected_frames().unwrap(), vec![0, 5, 10]);
    let report = cu_sim::synthesize(&cfg, &|_, _| {}).unwrap();
    assert_eq!(report.frames, 3);
    assert_eq!(report.lists, ["train", "val", "trainval"]);
    let (mut train, mut val) = (Vec::new(), Vec::new());
    for i in [0, 5, 10] {
        if cfg.is_val(i) {
            val.push(i);
        } else {
            train.push(i);
        }
    }
    assert_eq!(list(&out, "train"), ids(&train));
    assert_eq!(list(&out, "val"), ids(&val));
    assert_eq!(list(&out, "trainval"), ids(&[0, 5, 10]));
    assert_eq!(
        frame_files(&out),
        ["000000.bin", "000005.bin", "000010.bin"]
    );
}

fn parse_error(text: &str) -> (SimError, String) {
    let tmp = tempfile::tempdir().unwrap();
    let file = tmp.path().join("bad-ids.txt");
    std::fs::write(&file, text).unwrap();
    let err = FrameSelection::parse(file.to_str().unwrap()).unwrap_err();
    (err, file.display().to_string())
}

#[test]
fn a_bad_id_list_is_an_error_naming_file_and_line() {
    // Out of range: found when the selection meets the dataset (validate / synthesize).
    let tmp = tempfile::tempdir().unwrap();
    let file = tmp.path().join("ids.txt");
    std::fs::write(&file, "000001\n000002\n000012\n").unwrap();
    let mut cfg = config(&tmp.path().join("out"));
    cfg.only = Some(FrameSelection::parse(file.to_str().unwrap()).unwrap());
    let msg = cfg.validate().unwrap_err().to_string();
    assert!(msg.contains("000012") && msg.contains("0..12"), "{msg}");
    assert!(msg.ends_with(&format!("{}:3", file.display())), "{msg}");
    let msg = cu_sim::synthesize(&cfg, &|_, _| {})
        .unwrap_err()
        .to_string();
    assert!(msg.ends_with(&format!("{}:3", file.display())), "{msg}");
    assert!(!tmp.path().join("out").exists(), "nothing written");

    // Malformed ids: found when the file is read.
    for (text, line) in [
        ("000001\n42\n", 2),
        ("000001\nabc\n", 2),
        ("\n\n00000x\n", 3),
        ("+00001\n", 1),
        ("000003\n000004\n000003\n", 3),
    ] {
        let (err, path) = parse_error(text);
        let msg = err.to_string();
        let tail = format!("bad-ids.txt:{line}");
        assert!(msg.ends_with(&tail), "{text:?}: {msg} ({path})");
    }
    let (err, path) = parse_error("\n \n");
    assert!(err.to_string().ends_with(&path), "{err}");
    let err = FrameSelection::parse("/nonexistent/ids.txt").unwrap_err();
    assert!(err.to_string().contains("/nonexistent/ids.txt"), "{err}");
}

#[test]
fn split_specs_parse_and_are_checked_against_the_dataset() {
    assert_eq!(
        FrameSelection::parse("val:500").unwrap(),
        FrameSelection::Splits {
            train: None,
            val: Some(500)
        }
    );
    assert_eq!(
        FrameSelection::parse("train:3,val:2").unwrap(),
        FrameSelection::Splits {
            train: Some(3),
            val: Some(2)
        }
    );
    for bad in [
        "val:",
        "val:x",
        "val:0",
        "val:1,val:2",
        "train:1,test:2",
        "val:-1",
    ] {
        assert!(FrameSelection::parse(bad).is_err(), "{bad}");
    }
    let mut cfg = config(Path::new("unused"));
    cfg.only = Some(FrameSelection::parse("val:7").unwrap());
    let msg = cfg.validate().unwrap_err().to_string();
    assert!(msg.contains("val split") && msg.contains("(6)"), "{msg}");
    cfg.only = Some(FrameSelection::parse("train:2,val:2").unwrap());
    let sel = cfg.selected_frames().unwrap();
    // The first frames of each split.
    let mut want: Vec<usize> = (0..12).filter(|&i| !cfg.is_val(i)).take(2).collect();
    want.extend((0..12).filter(|&i| cfg.is_val(i)).take(2));
    want.sort_unstable();
    assert_eq!(sel, want);
}
