//! The malformed-input matrix: each parser `cu` has (label, result, calib, split, velodyne,
//! model.json) against each defect class, through the real binary. Every case asserts: no
//! panic; either a clear error naming the file (and the line, for line-based files) with
//! exit code 2, or the documented acceptance with exit code 0; and that the other frames'
//! results are neither lost nor corrupted (the broken frame alone fails).
//!
//! `cargo test -p cu-tests --test cli robust -- --nocapture` prints the matrix.

use cu_tests::{TempDir, copy_tree, cu, run, workspace};
use std::path::{Path, PathBuf};
use std::process::Output;

/// The defect classes.
const DEFECTS: [&str; 9] = [
    "field missing / extra",
    "NaN / inf",
    "huge values",
    "garbage / binary bytes",
    "BOM, CRLF, empty lines",
    "truncation",
    "very long line",
    "unicode class name",
    "path-traversal id",
];

/// What a case must give.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Expect {
    /// Exit 2, the file named (with `:line` when given).
    Reject(Option<usize>),
    /// Exit 0 (documented acceptance).
    Accept,
}
use Expect::{Accept, Reject};

struct Case {
    defect: usize,
    what: &'static str,
    content: Vec<u8>,
    expect: Expect,
}

fn case(defect: usize, what: &'static str, content: impl Into<Vec<u8>>, expect: Expect) -> Case {
    Case {
        defect,
        what,
        content: content.into(),
        expect,
    }
}

/// The same case with another expectation, without its content (for a second command).
fn expecting(c: &Case, expect: Expect) -> Case {
    Case {
        defect: c.defect,
        what: c.what,
        content: Vec::new(),
        expect,
    }
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// A 3-frame synthetic root (ids 000000-000002, all in val) and a result directory holding
/// its labels with a score: built once, copied per case.
struct Fixture {
    _tmp: TempDir,
    root: PathBuf,
}

fn fixture(name: &str) -> Fixture {
    let tmp = TempDir::new(name);
    let root = tmp.path().join("base");
    let o = run(cu()
        .args([
            "synth",
            "-q",
            "--frames",
            "3",
            "--seed",
            "11",
            "--val-fraction",
            "1",
            "--out",
        ])
        .arg(&root));
    assert!(o.status.success(), "{}", stderr(&o));
    let pred = root.join("pred");
    std::fs::create_dir_all(&pred).unwrap();
    for id in ["000000", "000001", "000002"] {
        let text =
            std::fs::read_to_string(root.join(format!("training/label_2/{id}.txt"))).unwrap();
        let res: String = text.lines().map(|l| format!("{l} 0.9\n")).collect();
        std::fs::write(pred.join(format!("{id}.txt")), res).unwrap();
    }
    Fixture { _tmp: tmp, root }
}

/// A fresh copy of the fixture for one case.
fn copy(f: &Fixture, n: usize) -> PathBuf {
    let to = f.root.parent().unwrap().join(format!("case{n}"));
    let _ = std::fs::remove_dir_all(&to);
    copy_tree(&f.root, &to);
    to
}

/// The defects of a line-based KITTI text file (label or result), from its good text.
fn text_cases(good: &str, score: bool) -> Vec<Case> {
    let first = good.lines().next().unwrap().to_string();
    let fields: Vec<&str> = first.split_whitespace().collect();
    let with = |i: usize, v: &str| {
        let mut f = fields.clone();
        f[i] = v;
        let mut lines: Vec<String> = good.lines().map(str::to_string).collect();
        lines[0] = f.join(" ");
        lines.join("\n") + "\n"
    };
    let rest: String = good.lines().skip(1).map(|l| format!("{l}\n")).collect();
    let n = fields.len();
    let mut v = vec![
        case(
            0,
            "a field missing",
            format!("{}\n{rest}", fields[..n - 1].join(" ")),
            Reject(Some(1)),
        ),
        case(
            0,
            "two fields extra",
            format!("{first} 1 2\n{rest}"),
            Reject(Some(1)),
        ),
        case(1, "NaN", with(12, "NaN"), Reject(Some(1))),
        case(1, "inf", with(13, "inf"), Reject(Some(1))),
        case(1, "-inf", with(3, "-inf"), Reject(Some(1))),
        case(
            3,
            "binary bytes",
            b"\xff\xfe\x00\x01garbage\x80\n".to_vec(),
            Reject(Some(1)),
        ),
        case(
            3,
            "ASCII garbage",
            "#!%$ not a label at all\n",
            Reject(Some(1)),
        ),
        case(
            4,
            "BOM, CRLF, empty lines",
            format!(
                "\u{feff}{}\r\n\r\n\n",
                good.lines().collect::<Vec<_>>().join("\r\n\r\n")
            ),
            Accept,
        ),
        case(
            5,
            "cut in its first line",
            first[..first.len() / 2].to_string(),
            Reject(Some(1)),
        ),
        case(5, "empty file", "", Accept),
        case(
            6,
            "a 1 MB line",
            format!("{rest}Car {}\n", "1.5 ".repeat(250_000)),
            Reject(Some(good.lines().count())),
        ),
        case(7, "unicode class name", with(0, "Cär🚗"), Accept),
    ];
    if score {
        // Results: sizes are a detector's business, a huge one is evaluated as it is.
        v.push(case(2, "1e308 location", with(11, "1e308"), Accept));
        v.push(case(1, "NaN score", with(15, "NaN"), Reject(Some(1))));
    } else {
        // Labels: `cu check` refuses an implausible size (cu eval warns, tested in eval.rs).
        v.push(case(2, "1e308 length", with(10, "1e308"), Reject(Some(1))));
        v.push(case(2, "1e308 location", with(11, "1e308"), Accept));
    }
    v
}

struct Tally {
    rows: Vec<(String, usize, &'static str, Expect)>,
}

impl Tally {
    fn record(&mut self, parser: &str, c: &Case) {
        self.rows
            .push((parser.to_string(), c.defect, c.what, c.expect));
    }
}

/// Asserts a case's outcome: no panic, the exit code, the file (and line) named.
fn check_outcome(o: &Output, c: &Case, file: &Path, label: &str) {
    let err = stderr(o);
    assert!(!err.contains("panicked"), "{label}: {}: {err}", c.what);
    match c.expect {
        Accept => assert_eq!(o.status.code(), Some(0), "{label}: {}: {err}", c.what),
        Reject(line) => {
            assert_eq!(o.status.code(), Some(2), "{label}: {}: {err}", c.what);
            let want = match line {
                Some(l) => format!("{}:{l}", file.display()),
                None => file.display().to_string(),
            };
            assert!(
                err.contains(&want),
                "{label}: {}: {want} not named in: {err}",
                c.what
            );
            assert!(
                err.lines().all(|l| l.len() < 2000),
                "{label}: {}: an error line of {} bytes",
                c.what,
                err.lines().map(str::len).max().unwrap_or(0)
            );
        }
    }
}

/// `cu check` on the case's root: the broken frame alone fails.
fn check_run(root: &Path, c: &Case, file: &Path, label: &str) {
    let o = run(cu().args(["check", "-q", "--data"]).arg(root));
    check_outcome(&o, c, file, label);
    let want = if c.expect == Accept {
        "3 of 3"
    } else {
        "2 of 3"
    };
    assert!(
        stdout(&o).starts_with(want),
        "{label}: {}: {}",
        c.what,
        stdout(&o)
    );
}

/// `cu eval` on the case's root, with a JSON report already there: a failed run leaves it
/// as it was.
fn eval_run(root: &Path, c: &Case, file: &Path, label: &str) {
    let json = root.join("report.json");
    std::fs::write(&json, "previous").unwrap();
    let o = run(cu()
        .args(["eval", "-q", "--classes", "Car", "--data"])
        .arg(root)
        .arg("--pred")
        .arg(root.join("pred"))
        .arg("--json")
        .arg(&json));
    check_outcome(&o, c, file, label);
    let report = std::fs::read_to_string(&json).unwrap();
    if c.expect == Accept {
        let v: serde_json::Value = serde_json::from_str(&report).unwrap();
        assert_eq!(v["frames"], 3, "{label}: {}", c.what);
    } else {
        assert_eq!(
            report, "previous",
            "{label}: {}: the old report was replaced",
            c.what
        );
    }
}

#[test]
fn labels_and_results_malformed_matrix() {
    let f = fixture("robust-text");
    let mut tally = Tally { rows: Vec::new() };
    let mut n = 0;
    let label_of = |root: &Path| root.join("training/label_2/000001.txt");
    let good = std::fs::read_to_string(label_of(&f.root)).unwrap();
    for c in text_cases(&good, false) {
        n += 1;
        let root = copy(&f, n);
        let file = label_of(&root);
        std::fs::write(&file, &c.content).unwrap();
        check_run(&root, &c, &file, "label (cu check)");
        // cu eval accepts an implausible size (with a warning, as the devkit).
        let in_eval = if c.defect == 2 { Accept } else { c.expect };
        eval_run(&root, &expecting(&c, in_eval), &file, "label (cu eval)");
        tally.record("label", &c);
    }
    let good = std::fs::read_to_string(f.root.join("pred/000001.txt")).unwrap();
    for c in text_cases(&good, true) {
        n += 1;
        let root = copy(&f, n);
        let file = root.join("pred/000001.txt");
        std::fs::write(&file, &c.content).unwrap();
        eval_run(&root, &c, &file, "result (cu eval)");
        tally.record("result", &c);
    }
    print_matrix(&tally);
}

#[test]
fn calibs_splits_and_scans_malformed_matrix() {
    let f = fixture("robust-files");
    let mut tally = Tally { rows: Vec::new() };
    let mut n = 0;
    // Calib: cu check (the other frames still read).
    let good = std::fs::read_to_string(f.root.join("training/calib/000001.txt")).unwrap();
    let p2 = good.lines().position(|l| l.starts_with("P2:")).unwrap() + 1;
    let tr = good
        .lines()
        .position(|l| l.starts_with("Tr_velo_to_cam:"))
        .unwrap()
        + 1;
    // The calib with token `i` of the line of `key` replaced (None: removed; i past the end:
    // appended).
    let edit = |key: &str, i: usize, v: Option<&str>| -> String {
        good.lines()
            .map(|l| {
                if !l.starts_with(key) {
                    return l.to_string();
                }
                let mut t: Vec<&str> = l.split_whitespace().collect();
                match v {
                    Some(v) if i < t.len() => t[i] = v,
                    Some(v) => t.push(v),
                    None => {
                        t.remove(i);
                    }
                }
                t.join(" ")
            })
            .collect::<Vec<_>>()
            .join("\n")
            + "\n"
    };
    let calib_cases = vec![
        case(
            0,
            "P2 with 11 numbers",
            edit("P2:", 12, None),
            Reject(Some(p2)),
        ),
        case(
            0,
            "P2 with 13 numbers",
            edit("P2:", 13, Some("1")),
            Reject(Some(p2)),
        ),
        case(0, "no P2", good.replace("P2:", "PX:"), Reject(None)),
        case(
            1,
            "NaN in P2",
            edit("P2:", 2, Some("NaN")),
            Reject(Some(p2)),
        ),
        case(
            1,
            "inf in Tr_velo_to_cam",
            edit("Tr_velo_to_cam:", 4, Some("inf")),
            Reject(Some(tr)),
        ),
        case(2, "1e308 in P2", edit("P2:", 4, Some("1e308")), Accept),
        case(
            3,
            "binary bytes",
            b"P2: \xff\xfe\x00garbage\n".to_vec(),
            Reject(Some(1)),
        ),
        case(
            3,
            "ASCII garbage",
            "this is not a calibration\n",
            Reject(Some(1)),
        ),
        case(
            4,
            "BOM, CRLF, empty lines",
            format!("\u{feff}{}\r\n\r\n", good.replace('\n', "\r\n\r\n")),
            Accept,
        ),
        case(
            5,
            "cut in half",
            good[..good.len() / 2].to_string(),
            Reject(None),
        ),
        case(5, "empty file", "", Reject(None)),
        case(
            6,
            "a 1 MB line",
            format!("{good}P2: {}\n", "1 ".repeat(500_000)),
            Reject(Some(good.lines().count() + 1)),
        ),
        case(7, "unicode key", good.replace("P2:", "P2ü:"), Reject(None)),
    ];
    for c in calib_cases {
        n += 1;
        let root = copy(&f, n);
        let file = root.join("training/calib/000001.txt");
        std::fs::write(&file, &c.content).unwrap();
        check_run(&root, &c, &file, "calib (cu check)");
        tally.record("calib", &c);
    }
    // Split: cu check and cu eval with --split FILE.
    let split_cases = vec![
        case(
            0,
            "two ids on a line",
            "000000 000001\n000002\n",
            Reject(Some(1)),
        ),
        case(1, "NaN as an id", "000000\nNaN\n", Reject(None)),
        case(
            2,
            "a 300-digit id",
            format!("000000\n{}\n", "9".repeat(300)),
            Reject(Some(2)),
        ),
        case(
            3,
            "binary bytes",
            b"000000\n\xff\xfe\x00\n".to_vec(),
            Reject(Some(2)),
        ),
        case(
            3,
            "a control character",
            "000000\n000\u{7}001\n",
            Reject(Some(2)),
        ),
        case(
            4,
            "BOM, CRLF, empty lines",
            "\u{feff}000000\r\n\r\n000001\r\n\n000002\r\n",
            Accept,
        ),
        case(5, "a truncated id", "000000\n00000\n", Reject(None)),
        case(5, "empty file", "", Reject(None)),
        case(
            6,
            "a 1 MB line",
            format!("000000\n{}\n", "0".repeat(1_000_000)),
            Reject(Some(2)),
        ),
        case(7, "unicode id", "000000\n00000ü\n", Reject(None)),
        case(
            8,
            "../../etc/passwd",
            "000000\n../../etc/passwd\n",
            Reject(Some(2)),
        ),
        case(8, "..", "000000\n..\n", Reject(Some(2))),
        case(
            8,
            "an absolute path",
            "000000\n/etc/passwd\n",
            Reject(Some(2)),
        ),
        case(8, "a Windows path", "000000\n..\\..\\x\n", Reject(Some(2))),
    ];
    for c in split_cases {
        n += 1;
        let root = copy(&f, n);
        let file = root.join("ImageSets/odd.txt");
        std::fs::write(&file, &c.content).unwrap();
        for cmd in ["check", "eval"] {
            let mut a = cu();
            a.args([cmd, "-q", "--data"])
                .arg(&root)
                .arg("--split")
                .arg(&file);
            if cmd == "eval" {
                a.arg("--pred")
                    .arg(root.join("pred"))
                    .args(["--classes", "Car"]);
            }
            let o = run(&mut a);
            // An id that is well-formed but names no frame is an error naming the file it
            // looked for (under the root); an empty split names the split file.
            let target = if c.expect == Reject(None) {
                root.as_path()
            } else {
                file.as_path()
            };
            check_outcome(&o, &c, target, &format!("split (cu {cmd})"));
        }
        tally.record("split", &c);
    }
    // Velodyne: cu check (the other frames still read).
    let good = std::fs::read(f.root.join("training/velodyne/000001.bin")).unwrap();
    let with_point = |p: [f32; 4]| {
        let mut b = good.clone();
        for (k, v) in p.iter().enumerate() {
            b[16 + 4 * k..20 + 4 * k].copy_from_slice(&v.to_le_bytes());
        }
        b
    };
    let velo_cases = vec![
        case(
            0,
            "4 bytes missing",
            good[..good.len() - 4].to_vec(),
            Reject(None),
        ),
        case(
            0,
            "4 bytes extra",
            [good.as_slice(), &[0u8; 4]].concat(),
            Reject(None),
        ),
        case(
            1,
            "NaN x",
            with_point([f32::NAN, 0.0, 0.0, 0.0]),
            Reject(None),
        ),
        case(
            1,
            "inf reflectance",
            with_point([1.0, 0.0, 0.0, f32::INFINITY]),
            Reject(None),
        ),
        case(
            2,
            "f32::MAX coordinates",
            with_point([f32::MAX, f32::MIN, f32::MAX, 1.0]),
            Accept,
        ),
        case(
            3,
            "16 bytes of ASCII text",
            b"not a scan!!!!!!".to_vec(),
            Accept,
        ),
        case(
            5,
            "cut at 7 bytes past a point",
            good[..16 * 100 + 7].to_vec(),
            Reject(None),
        ),
        case(5, "empty file", Vec::new(), Accept),
    ];
    for c in velo_cases {
        n += 1;
        let root = copy(&f, n);
        let file = root.join("training/velodyne/000001.bin");
        std::fs::write(&file, &c.content).unwrap();
        check_run(&root, &c, &file, "velodyne (cu check)");
        tally.record("velodyne", &c);
    }
    print_matrix(&tally);
}

/// `cu detect` on three scans, one of them (or its calib) broken: that frame fails, the two
/// others are written whole; and `cu detect --model` with a broken model.json writes nothing.
#[test]
fn detect_keeps_the_other_frames_and_refuses_broken_model_json() {
    let f = fixture("robust-detect");
    let mut tally = Tally { rows: Vec::new() };
    let mut n = 100;
    let scans = |root: &Path| -> Vec<PathBuf> {
        ["000000", "000001", "000002"]
            .iter()
            .map(|id| root.join(format!("training/velodyne/{id}.bin")))
            .collect()
    };
    let good_bin = std::fs::read(f.root.join("training/velodyne/000001.bin")).unwrap();
    let good_calib = std::fs::read_to_string(f.root.join("training/calib/000001.txt")).unwrap();
    let frame_cases: Vec<(&str, Case)> = vec![
        (
            "velodyne",
            case(
                0,
                "4 bytes missing",
                good_bin[..good_bin.len() - 4].to_vec(),
                Reject(None),
            ),
        ),
        (
            "velodyne",
            case(
                1,
                "NaN",
                [&good_bin[..16], &f32::NAN.to_le_bytes(), &good_bin[20..]].concat(),
                Reject(None),
            ),
        ),
        (
            "velodyne",
            case(
                2,
                "f32::MAX coordinates",
                [
                    &f32::MAX.to_le_bytes()[..],
                    &f32::MAX.to_le_bytes(),
                    &good_bin[8..],
                ]
                .concat(),
                Accept,
            ),
        ),
        // cu check reads an empty scan; cu detect refuses it (nothing to detect in).
        ("velodyne", case(5, "empty file", Vec::new(), Reject(None))),
        (
            "calib",
            case(0, "no P2", good_calib.replace("P2:", "PX:"), Reject(None)),
        ),
        (
            "calib",
            case(3, "binary bytes", b"\xff\xfe\x00".to_vec(), Reject(Some(1))),
        ),
    ];
    for (parser, c) in frame_cases {
        n += 1;
        let root = copy(&f, n);
        let file = match parser {
            "velodyne" => root.join("training/velodyne/000001.bin"),
            _ => root.join("training/calib/000001.txt"),
        };
        std::fs::write(&file, &c.content).unwrap();
        let out = root.join("det");
        let o = run(cu()
            .args(["detect", "-q", "--out"])
            .arg(&out)
            .args(scans(&root)));
        check_outcome(&o, &c, &file, &format!("{parser} (cu detect)"));
        for id in ["000000", "000002"] {
            let j: serde_json::Value = serde_json::from_str(
                &std::fs::read_to_string(out.join(format!("{id}.json"))).unwrap(),
            )
            .unwrap();
            assert!(j["detections"].is_array());
            let txt = std::fs::read_to_string(out.join(format!("{id}.txt"))).unwrap();
            assert!(
                txt.lines().all(|l| l.split_whitespace().count() == 16),
                "{txt}"
            );
        }
        assert_eq!(
            out.join("000001.json").exists(),
            c.expect == Accept,
            "{parser}: {}",
            c.what
        );
        tally.record(parser, &c);
    }
    // model.json of a copied bundle (deeper bundle checks: cu-infer's own tests).
    let bundle = workspace().join("models/lite8k-roof5");
    let good: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(bundle.join("model.json")).unwrap()).unwrap();
    let good_text = serde_json::to_string_pretty(&good).unwrap();
    let without = |key: &str| {
        let mut v = good.clone();
        v.as_object_mut().unwrap().remove(key);
        serde_json::to_string_pretty(&v).unwrap()
    };
    let model_cases = vec![
        case(0, "sha256 missing", without("sha256"), Reject(None)),
        case(
            0,
            "format_version missing",
            without("format_version"),
            Reject(None),
        ),
        case(
            2,
            "1e12 points per scan",
            {
                let mut v = good.clone();
                v["config"]["points"]["num_points"] = serde_json::json!(1e12);
                serde_json::to_string_pretty(&v).unwrap()
            },
            Reject(None),
        ),
        case(
            7,
            "a unicode description",
            {
                let mut v = good.clone();
                v["config"]["description"] = serde_json::json!("Wägen 🚗, leicht");
                serde_json::to_string_pretty(&v).unwrap()
            },
            Accept,
        ),
        case(
            0,
            "an extra field",
            {
                let mut v = good.clone();
                v.as_object_mut()
                    .unwrap()
                    .insert("surprise".into(), serde_json::json!(1));
                serde_json::to_string_pretty(&v).unwrap()
            },
            Reject(None),
        ),
        case(
            1,
            "NaN (not JSON)",
            good_text.replacen(": ", ": NaN, \"x\": ", 1),
            Reject(None),
        ),
        case(3, "binary bytes", b"\xff\xfe\x00{".to_vec(), Reject(None)),
        case(3, "not JSON", "model = lite\n", Reject(None)),
        case(
            5,
            "cut in half",
            good_text[..good_text.len() / 2].to_string(),
            Reject(None),
        ),
        case(5, "empty file", "", Reject(None)),
        case(4, "CRLF line ends", good_text.replace('\n', "\r\n"), Accept),
    ];
    for c in model_cases {
        n += 1;
        let root = copy(&f, n);
        let model = root.join("model");
        copy_tree(&bundle, &model);
        let _ = std::fs::remove_dir_all(model.join("torch"));
        let file = model.join("model.json");
        std::fs::write(&file, &c.content).unwrap();
        let out = root.join("det");
        let o = run(cu()
            .args(["detect", "-q", "--model"])
            .arg(&model)
            .arg("--out")
            .arg(&out)
            .args(scans(&root)));
        check_outcome(&o, &c, &file, "model.json (cu detect --model)");
        if c.expect != Accept {
            assert!(!out.exists(), "model.json: {}: output written", c.what);
        }
        tally.record("model.json", &c);
    }
    print_matrix(&tally);
}

fn print_matrix(t: &Tally) {
    let mut parsers: Vec<&str> = t.rows.iter().map(|r| r.0.as_str()).collect();
    parsers.dedup();
    println!(
        "malformed-input matrix (cases per defect class; R rejected with exit 2, A accepted):"
    );
    for p in &parsers {
        let rows: Vec<_> = t.rows.iter().filter(|r| r.0 == *p).collect();
        let classes: std::collections::BTreeSet<usize> = rows.iter().map(|r| r.1).collect();
        println!(
            "  {p:<11} {} cases over {} defect classes: {}",
            rows.len(),
            classes.len(),
            classes
                .iter()
                .map(|&d| {
                    let (r, a) =
                        rows.iter()
                            .filter(|x| x.1 == d)
                            .fold((0, 0), |(r, a), x| match x.3 {
                                Accept => (r, a + 1),
                                Reject(_) => (r + 1, a),
                            });
                    format!("{} {r}R/{a}A", DEFECTS[d])
                })
                .collect::<Vec<_>>()
                .join("; ")
        );
    }
    println!(
        "  panics 0, other frames' results lost 0 ({} cases)",
        t.rows.len()
    );
}
