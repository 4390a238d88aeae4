//! End-to-end speed of `cu-infer` on full KITTI scans against the PyTorch eager pipeline of
//! the same weights (default models/lite8k-roof5, the embedded default; its PyTorch weights
//! are in models/lite8k-roof5/torch/; give models/lite-realft as BUNDLE for a 4096-point
//! bundle), measured in one run:
//!
//!     cargo run --release -p cu-infer --example bench [-- KITTI_ROOT [SPLIT [REPS [BUNDLE]]]]
//!
//! Default root `../shared/kitti-sample` (split `val`, 15 frames). Prints ms per scan (read to
//! detections, no writing) for (a) one frame at a time with 2 ONNX Runtime threads (latency)
//! and (b) 2 frames in parallel with 1 thread each (throughput on 2 cores), the share of time
//! outside the ONNX graphs, and the ratio to `models/scripts/bench_torch.py` (2 torch threads),
//! in each of `CU_BENCH_ROUNDS` rounds (default 3; a and b then PyTorch, the ratios of the same
//! round), with the medians.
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

mod common;

fn main() {
    let common::BenchArgs {
        repo,
        root,
        split,
        reps,
        bundle_dir,
        more,
    } = common::bench_args(3);
    let ids = root.read_split(&split).unwrap();
    let jobs: Vec<FrameJob> = ids
        .iter()
        .map(|id| FrameJob {
            velodyne: root.velodyne(id),
            calib: root.calib(id),
        })
        .collect();
    let bundle = Bundle::load(&bundle_dir).unwrap();
    let other = more
        .first()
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
            let (ma, mb) = (median(&ta), median(&tb));
            println!(
                "  {what}: A {ma:7.1} ms/scan (rounds {ta:.1?}), B {mb:7.1} ({tb:.1?}), B / A {:.3}",
                mb / ma
            );
        }
        return;
    }
    // One frame at a time with 2 intra-op threads (latency) and 2 frames in parallel with 1
    // thread each (throughput), then the PyTorch eager pipeline, in each of the rounds: the
    // ratios are of the same round, and the medians over rounds damp a noisy machine.
    let rounds: usize = std::env::var("CU_BENCH_ROUNDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(3)
        .max(1);
    let lat = detector(&bundle, 1, 2);
    let thr = detector(&bundle, 2, 1);
    run(&lat, 1);
    run(&thr, 2);
    let outside =
        |s: &StageTimes| 100.0 * (1.0 - s.graphs().as_secs_f64() / s.total().as_secs_f64());
    let py = repo.join(".venv/bin/python");
    let torch = || -> Result<serde_json::Value, String> {
        let o = std::process::Command::new(&py)
            .arg(repo.join("models/scripts/bench_torch.py"))
            .arg("--kitti")
            .arg(root.path())
            .args(["--split", &split, "--threads", "2", "--model"])
            .arg(&bundle_dir)
            .output()
            .map_err(|e| format!("not run ({e}): {}", py.display()))?;
        if !o.status.success() {
            return Err(format!("failed: {}", String::from_utf8_lossy(&o.stderr)));
        }
        serde_json::from_slice(&o.stdout).map_err(|e| format!("unreadable output: {e}"))
    };
    println!(
        "cu-infer, {} full scans x {reps} of {} ({}), 2 cores, {rounds} rounds (CU_BENCH_ROUNDS):",
        jobs.len(),
        root.path().display(),
        bundle_dir.display()
    );
    let (mut lat_ms, mut thr_ms, mut torch_ms) = (Vec::new(), Vec::new(), Vec::new());
    let (mut sum_lat, mut sum_thr, mut n) = (StageTimes::default(), StageTimes::default(), 0);
    for r in 1..=rounds {
        let (ms_lat, s_lat, k) = run(&lat, 1);
        let (ms_thr, s_thr, _) = run(&thr, 2);
        sum_lat.add(&s_lat);
        sum_thr.add(&s_thr);
        n += k;
        lat_ms.push(ms_lat);
        thr_ms.push(ms_thr);
        let t = match torch() {
            Ok(v) => {
                let t = v["ms_per_frame"].as_f64().unwrap();
                if r == 1 {
                    println!(
                        "  PyTorch eager: {} torch threads, torch {}, numpy RPN index ops {:.1} ms/scan",
                        v["threads"],
                        v["torch"],
                        v["rpn_index_ms_per_frame"].as_f64().unwrap()
                    );
                }
                torch_ms.push(t);
                format!(
                    ", PyTorch eager {t:6.1}: {:.1}x / {:.1}x",
                    t / ms_lat,
                    t / ms_thr
                )
            }
            Err(e) => format!(", PyTorch bench {e}"),
        };
        println!(
            "  round {r}: one frame at a time (2 ORT threads) {ms_lat:6.1} ms/scan, 2 frames in parallel (1 ORT thread each) {ms_thr:6.1}{t}"
        );
    }
    let ratios = |a: &[f64]| -> Vec<f64> { torch_ms.iter().zip(a).map(|(t, x)| t / x).collect() };
    println!(
        "  median: one at a time {:.1} ms/scan (outside the ONNX graphs {:.1}%), 2 in parallel {:.1} ({:.1}%)",
        median(&lat_ms),
        outside(&sum_lat),
        median(&thr_ms),
        outside(&sum_thr)
    );
    if torch_ms.len() == lat_ms.len() {
        println!(
            "  speed-up over PyTorch eager, median of the rounds' ratios: {:.2}x one at a time, {:.2}x in parallel (PyTorch median {:.1} ms/scan)",
            median(&ratios(&lat_ms)),
            median(&ratios(&thr_ms)),
            median(&torch_ms)
        );
    }
    println!("  stage breakdown (one at a time, all rounds), ms/scan:");
    for (name, d) in sum_lat.stages() {
        println!("    {name:<14} {:7.2}", d.as_secs_f64() * 1e3 / n as f64);
    }
}

/// The middle value of `v` (the upper one of an even count).
fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    s[s.len() / 2]
}
