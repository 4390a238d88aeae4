//! End-to-end speed of `cu-infer` on full KITTI scans against the PyTorch eager pipeline of
//! the same weights (default models/lite8k-longreal2, the embedded default; its PyTorch weights
//! are in models/lite8k-longreal2/torch/; give models/lite-realft as BUNDLE for a 4096-point
//! bundle), measured in one run:
//!
//!     cargo run --release -p cu-infer --example bench [-- KITTI_ROOT [SPLIT [REPS [BUNDLE]]]]
//!
//! Default root `../shared/kitti-sample` (split `val`, 15 frames). Prints ms per scan (read to
//! detections, no writing) for (a) one frame at a time with 2 ONNX Runtime threads (latency)
//! and (b) 2 frames in parallel with 1 thread each (throughput on 2 cores), the share of time
//! outside the ONNX graphs, and the ratio to `models/scripts/bench_torch.py` (2 torch threads).
//!
//! With a second bundle OTHER (`... REPS BUNDLE OTHER`), both are timed alternately in this one
//! process (BUNDLE, OTHER, BUNDLE, ... over 5 rounds, both modes) and the ratio OTHER / BUNDLE
//! of the median ms/scan is printed, e.g. a variant of a bundle against it (PyTorch not run).
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use cu_infer::files::{self, FrameJob};
use cu_infer::{Bundle, Detector, DetectorOptions, StageTimes};
use rayon::prelude::*;
use std::path::{Path, PathBuf};
use std::time::Instant;

fn main() {
    // At run time (cargo sets it for `cargo run`), else the directory it was built from.
    let repo = std::env::var_os("CARGO_MANIFEST_DIR")
        .map_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")), PathBuf::from)
        .join("../..");
    let args: Vec<String> = std::env::args().skip(1).collect();
    let root = args
        .first()
        .map(PathBuf::from)
        .unwrap_or_else(|| repo.join("../shared/kitti-sample"));
    let split = args.get(1).cloned().unwrap_or_else(|| "val".into());
    let reps: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(3);
    let root = cu_core::KittiRoot::new(root);
    let ids = root.read_split(&split).unwrap();
    let jobs: Vec<FrameJob> = ids
        .iter()
        .map(|id| FrameJob {
            velodyne: root.velodyne(id),
            calib: root.calib(id),
        })
        .collect();
    let bundle_dir = args
        .get(3)
        .map(PathBuf::from)
        .unwrap_or_else(|| repo.join("models/lite8k-longreal2"));
    let bundle = Bundle::load(&bundle_dir).unwrap();
    let other = args
        .get(4)
        .map(|d| (PathBuf::from(d), Bundle::load(Path::new(d)).unwrap()));
    let size = {
        let p = &bundle.model.config.points;
        (p.image_size[0], p.image_size[1])
    };
    let run = |det: &Detector, threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        let t0 = Instant::now();
        let times: Vec<StageTimes> = pool.install(|| {
            (0..reps)
                .flat_map(|_| jobs.iter())
                .collect::<Vec<_>>()
                .par_iter()
                .map(|j| {
                    let t = Instant::now();
                    let scan = files::read_scan(j, size).unwrap();
                    let read = t.elapsed();
                    let mut o = det.detect(&scan).unwrap().times;
                    o.read = read;
                    o
                })
                .collect()
        });
        let wall = t0.elapsed().as_secs_f64() * 1e3 / times.len() as f64;
        let mut sum = StageTimes::default();
        times.iter().for_each(|t| sum.add(t));
        (wall, sum, times.len())
    };
    let detector = |b: &Bundle, sessions: usize, intra_threads: usize| {
        Detector::new(
            b.clone(),
            DetectorOptions {
                sessions,
                intra_threads,
                ..Default::default()
            },
        )
        .unwrap()
    };
    if let Some((other_dir, other)) = other {
        // (one at a time, 2 intra-op threads) and (2 in parallel, 1 thread), A and B each
        let modes = [
            (1, 2, "one frame at a time, 2 ORT threads"),
            (2, 1, "2 frames in parallel, 1 ORT thread"),
        ];
        println!(
            "cu-infer, {} full scans x {reps} of {}, 2 cores; A = {}, B = {}, alternately, 5 rounds:",
            jobs.len(),
            root.path().display(),
            bundle_dir.display(),
            other_dir.display()
        );
        for (sessions, intra, what) in modes {
            let (a, b) = (
                detector(&bundle, sessions, intra),
                detector(&other, sessions, intra),
            );
            run(&a, sessions);
            run(&b, sessions);
            let (mut ta, mut tb) = (Vec::new(), Vec::new());
            for _ in 0..5 {
                ta.push(run(&a, sessions).0);
                tb.push(run(&b, sessions).0);
            }
            let median = |v: &[f64]| {
                let mut s = v.to_vec();
                s.sort_by(f64::total_cmp);
                s[s.len() / 2]
            };
            let (ma, mb) = (median(&ta), median(&tb));
            println!(
                "  {what}: A {ma:7.1} ms/scan (rounds {ta:.1?}), B {mb:7.1} ({tb:.1?}), B / A {:.3}",
                mb / ma
            );
        }
        return;
    }
    // warm-up + latency: one frame at a time, 2 intra-op threads
    let lat = detector(&bundle, 1, 2);
    run(&lat, 1);
    let (ms_lat, sum_lat, n) = run(&lat, 1);
    drop(lat);
    let thr = detector(&bundle, 2, 1);
    run(&thr, 2);
    let (ms_thr, sum_thr, _) = run(&thr, 2);
    let outside =
        |s: &StageTimes| 100.0 * (1.0 - s.graphs().as_secs_f64() / s.total().as_secs_f64());
    println!(
        "cu-infer, {n} full scans of {} ({}), 2 cores:",
        root.path().display(),
        bundle_dir.display()
    );
    println!(
        "  one frame at a time, 2 ORT threads:   {ms_lat:7.1} ms/scan, outside the ONNX graphs {:.1}%",
        outside(&sum_lat)
    );
    println!(
        "  2 frames in parallel, 1 ORT thread:  {ms_thr:7.1} ms/scan, outside the ONNX graphs {:.1}%",
        outside(&sum_thr)
    );
    println!("  stage breakdown (one at a time), ms/scan:");
    for (name, d) in sum_lat.stages() {
        println!("    {name:<14} {:7.2}", d.as_secs_f64() * 1e3 / n as f64);
    }
    let py = repo.join(".venv/bin/python");
    let out = std::process::Command::new(&py)
        .arg(repo.join("models/scripts/bench_torch.py"))
        .arg("--kitti")
        .arg(root.path())
        .args(["--split", &split, "--threads", "2", "--model"])
        .arg(&bundle_dir)
        .output();
    match out {
        Ok(o) if o.status.success() => {
            let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
            let t = v["ms_per_frame"].as_f64().unwrap();
            println!(
                "PyTorch eager ({} torch threads, torch {}): {t:7.1} ms/scan (of which numpy RPN index ops {:.1} ms)",
                v["threads"],
                v["torch"],
                v["rpn_index_ms_per_frame"].as_f64().unwrap()
            );
            println!(
                "speed-up: {:.1}x (one at a time), {:.1}x (2 in parallel)",
                t / ms_lat,
                t / ms_thr
            );
        }
        Ok(o) => println!(
            "PyTorch bench failed: {}",
            String::from_utf8_lossy(&o.stderr)
        ),
        Err(e) => println!("PyTorch bench not run ({e}): {}", py.display()),
    }
}
