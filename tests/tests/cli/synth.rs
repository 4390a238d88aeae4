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
}
