//! No silent data loss: two scans that would write one output are refused; an interrupted
//! `cu synth` / `cu detect` (SIGINT, SIGTERM) leaves only whole files and no temporary one,
//! and exits 130; a closed stdout (`cu eval ... | head -1`) ends `cu` quietly.

use cu_tests::{TempDir, cu, cu_bin, files_under as files, run, workspace};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn stderr(o: &std::process::Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn count_with_ext(dir: &Path, ext: &str) -> usize {
    std::fs::read_dir(dir).map_or(0, |rd| {
        rd.filter(|e| {
            e.as_ref()
                .is_ok_and(|e| e.path().extension().is_some_and(|x| x == ext))
        })
        .count()
    })
}

/// Waits until `ready()` holds (or panics after 120 s), then sends `signal` to the child and
/// returns its exit code and stderr.
fn interrupt_when(child: Child, signal: &str, ready: impl Fn() -> bool) -> (Option<i32>, String) {
    let start = Instant::now();
    while !ready() {
        assert!(
            start.elapsed() < Duration::from_secs(120),
            "cu wrote nothing in 120 s"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    let st = Command::new("kill")
        .args([format!("-{signal}"), child.id().to_string()])
        .status()
        .unwrap();
    assert!(st.success());
    let o = child.wait_with_output().unwrap();
    (o.status.code(), stderr(&o))
}

fn assert_no_temp_files(root: &Path) {
    let tmp: Vec<_> = files(root)
        .into_iter()
        .filter(|p| p.to_string_lossy().contains(".tmp"))
        .collect();
    assert!(tmp.is_empty(), "temporary files left: {tmp:?}");
}

/// A KITTI label or result file: every line has 15 fields (16 with `score`), all but the
/// first numbers.
fn assert_kitti_lines(p: &Path, fields: usize) {
    let text = std::fs::read_to_string(p).unwrap();
    for line in text.lines() {
        let f: Vec<&str> = line.split_whitespace().collect();
        assert_eq!(f.len(), fields, "{}: {line:?}", p.display());
        assert!(
            f[1..].iter().all(|s| s.parse::<f64>().is_ok()),
            "{}: {line:?}",
            p.display()
        );
    }
}

fn synth(out: &Path, frames: usize) {
    let o = run(cu()
        .args(["synth", "-q", "--seed", "3", "--frames"])
        .arg(frames.to_string())
        .arg("--out")
        .arg(out));
    assert!(o.status.success(), "{}", stderr(&o));
}

#[test]
fn two_scans_writing_one_output_are_refused_before_any_work() {
    let tmp = TempDir::new("dup-out");
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    for d in [&a, &b] {
        std::fs::create_dir_all(d).unwrap();
        std::fs::write(d.join("000001.bin"), [0u8; 32]).unwrap();
    }
    let out = tmp.path().join("D");
    let o = run(cu()
        .args(["detect", "-q", "--out"])
        .arg(&out)
        .arg(a.join("000001.bin"))
        .arg(b.join("000001.bin")));
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let err = stderr(&o);
    assert!(
        err.contains(&a.join("000001.bin").display().to_string())
            && err.contains(&b.join("000001.bin").display().to_string())
            && err.contains("000001.txt"),
        "{err}"
    );
    // Refused before any work: no model loaded, no output directory made.
    assert!(!err.contains("model:"), "{err}");
    assert!(!out.exists());
    // One scan given twice is the same clash.
    let o = run(cu()
        .args(["detect", "-q", "--out"])
        .arg(&out)
        .arg(a.join("000001.bin"))
        .arg(a.join("000001.bin")));
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
}

#[test]
fn interrupted_synth_leaves_only_whole_frames() {
    for signal in ["INT", "TERM"] {
        let tmp = TempDir::new(&format!("synth-int-{signal}"));
        let out = tmp.path().join("d");
        let child = Command::new(cu_bin())
            .args(["synth", "-q", "--frames", "3000", "--out"])
            .arg(&out)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let velo = out.join("training/velodyne");
        let (code, err) = interrupt_when(child, signal, || count_with_ext(&velo, "bin") >= 3);
        assert_eq!(code, Some(130), "SIG{signal}: {err}");
        assert!(err.contains("interrupted after"), "{err}");
        assert!(!err.contains("panicked"), "{err}");
        assert_no_temp_files(&out);
        let bins = count_with_ext(&velo, "bin");
        assert!((3..3000).contains(&bins), "{bins} scans");
        // Every frame written is whole: its scan, label and calib, each complete.
        for p in files(&velo) {
            let id = p.file_stem().unwrap().to_string_lossy().into_owned();
            let len = std::fs::metadata(&p).unwrap().len();
            assert!(len > 0 && len % 16 == 0, "{}: {len} bytes", p.display());
            assert_kitti_lines(&out.join(format!("training/label_2/{id}.txt")), 15);
            let calib =
                std::fs::read_to_string(out.join(format!("training/calib/{id}.txt"))).unwrap();
            assert!(calib.contains("P2:") && calib.contains("Tr_velo_to_cam:"));
        }
        assert_eq!(count_with_ext(&out.join("training/label_2"), "txt"), bins);
        assert_eq!(count_with_ext(&out.join("training/calib"), "txt"), bins);
        // No split list names frames that are not there.
        assert_eq!(count_with_ext(&out.join("ImageSets"), "txt"), 0);
    }
}

#[test]
fn interrupted_detect_leaves_only_whole_results() {
    let tmp = TempDir::new("detect-int");
    let root = tmp.path().join("k");
    synth(&root, 4);
    // 400 scans: hard links to the four (distinct names, no disk).
    let scans = tmp.path().join("scans");
    std::fs::create_dir_all(&scans).unwrap();
    let mut paths = Vec::new();
    for i in 0..400 {
        let p = scans.join(format!("{i:06}.bin"));
        std::fs::hard_link(root.join(format!("training/velodyne/{:06}.bin", i % 4)), &p).unwrap();
        paths.push(p);
    }
    for signal in ["TERM", "INT"] {
        let out = tmp.path().join(format!("det-{signal}"));
        let child = Command::new(cu_bin())
            .args(["detect", "-q", "--jobs", "2", "--calib"])
            .arg(root.join("training/calib/000000.txt"))
            .arg("--out")
            .arg(&out)
            .args(&paths)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let (code, err) = interrupt_when(child, signal, || count_with_ext(&out, "txt") >= 2);
        assert_eq!(code, Some(130), "SIG{signal}: {err}");
        assert!(err.contains("interrupted"), "{err}");
        assert!(!err.contains("panicked"), "{err}");
        assert_no_temp_files(&out);
        let (txt, json) = (count_with_ext(&out, "txt"), count_with_ext(&out, "json"));
        assert!((2..400).contains(&txt), "{txt} results");
        assert_eq!(txt, json, "every result has its sidecar");
        for p in files(&out) {
            if p.extension().is_some_and(|x| x == "json") {
                let j: serde_json::Value =
                    serde_json::from_str(&std::fs::read_to_string(&p).unwrap())
                        .unwrap_or_else(|e| panic!("{}: {e}", p.display()));
                assert!(j["detections"].is_array(), "{}", p.display());
            } else {
                assert_kitti_lines(&p, 16);
            }
        }
    }
}

/// Runs `cu args...` with its stdout closed before it writes: it must end quietly (no panic
/// message) with 141, as a tool that SIGPIPE ended.
fn assert_quiet_on_closed_stdout(args: &[&std::ffi::OsStr]) {
    let mut child = Command::new(cu_bin())
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let o = child.wait_with_output().unwrap();
    let err = stderr(&o);
    assert!(!err.contains("panicked"), "{args:?}: {err}");
    assert!(!err.contains("Broken pipe"), "{args:?}: {err}");
    assert_eq!(o.status.code(), Some(141), "{args:?}: {err}");
}

#[test]
fn a_closed_stdout_ends_cu_quietly() {
    let f = workspace().join("crates/cu-eval/tests/data/eval_fixture");
    let pred = f.join("pred");
    assert_quiet_on_closed_stdout(&[
        "eval".as_ref(),
        "--data".as_ref(),
        f.as_os_str(),
        "--pred".as_ref(),
        pred.as_os_str(),
    ]);
    let tmp = TempDir::new("pipe");
    let root = tmp.path().join("k");
    assert_quiet_on_closed_stdout(&[
        "synth".as_ref(),
        "-q".as_ref(),
        "--frames".as_ref(),
        "2".as_ref(),
        "--out".as_ref(),
        root.as_os_str(),
    ]);
    assert_quiet_on_closed_stdout(&["check".as_ref(), "--data".as_ref(), root.as_os_str()]);
}
