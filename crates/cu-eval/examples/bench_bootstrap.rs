//! Times the bootstrap of `cu eval --bootstrap N` (and of `--compare`) on a KITTI-layout
//! split: the plain evaluation, the per-frame preparation and N resamples, all classes,
//! metrics, R11 and R40.
//!
//! ```text
//! python3 crates/cu-eval/tests/data/gen_eval_fixture.py --out /tmp/bench --frames 3769 --seed 3769
//! cargo run --release -p cu-eval --example bench_bootstrap -- /tmp/bench [N] [--compare]
//! ```
//!
//! `ROOT` needs `ImageSets/val.txt`, `training/label_2` and `pred/` (the generator's layout,
//! the split of `make bench-eval`: 3769 frames, 27k GT, 27k detections). N defaults to 1000.
//! With `--compare` it also times the paired comparison of `pred/` against itself with the
//! lowest-scoring half of each frame's detections dropped. Prints one line per stage, in
//! seconds of wall time, with the number of rayon threads (set RAYON_NUM_THREADS).

use cu_eval::bootstrap::{BootstrapConfig, PredSet, Prepared, Units, bootstrap, compare};
use cu_eval::kitti_ap::Class;
use cu_eval::{evaluate, load_frames};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("bench_bootstrap: {e}");
            ExitCode::from(2)
        }
    }
}

fn run() -> Result<(), String> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let with_compare = args.iter().any(|a| a == "--compare");
    let pos: Vec<&String> = args.iter().filter(|a| !a.starts_with("--")).collect();
    let root = PathBuf::from(
        pos.first()
            .ok_or("usage: bench_bootstrap ROOT [N] [--compare]")?,
    );
    let n: usize = match pos.get(1) {
        Some(s) => s.parse().map_err(|e| format!("N {s:?}: {e}"))?,
        None => 1000,
    };
    let (ids, frames) = load_frames(
        &root,
        &root.join("ImageSets/val.txt"),
        &root.join("pred"),
        &|| {},
    )
    .map_err(|e| e.to_string())?;
    let n_gt: usize = frames.iter().map(|f| f.gt.len()).sum();
    let n_det: usize = frames.iter().map(|f| f.det.len()).sum();
    println!(
        "{} frames, {n_gt} GT lines, {n_det} detections, {} rayon threads",
        frames.len(),
        rayon::current_num_threads()
    );
    let t = Instant::now();
    let plain = evaluate(&frames, &Class::ALL);
    println!("plain evaluation: {:.3} s", t.elapsed().as_secs_f64());
    let units = Units::frames(frames.len());
    let t = Instant::now();
    let prep = Prepared::new(&frames, &Class::ALL, &units).map_err(|e| e.to_string())?;
    println!("preparation alone: {:.3} s", t.elapsed().as_secs_f64());
    // The devkit's AP is not quite invariant to duplicating every frame (ties at each
    // threshold, the thinning of the thresholds): the AP of the frames twice, and the mean
    // of the resamples, show how far the resamples sit from the point estimate.
    let twice = prep
        .ap_for_counts(&vec![2; frames.len()])
        .map_err(|e| e.to_string())?;
    let mean = (0..200)
        .map(|b| {
            let w = cu_eval::bootstrap::resample_counts(frames.len(), 0, b);
            prep.ap_for_counts(&w).map(|m| m["Car"]["3d"].r40[1])
        })
        .sum::<Result<f64, _>>()
        .map_err(|e| e.to_string())?
        / 200.0;
    println!(
        "Car 3d R40 moderate: {:.2}, every frame twice {:.2}, mean of 200 resamples {mean:.2}",
        plain.ap["Car"]["3d"].r40[1], twice["Car"]["3d"].r40[1]
    );
    let cfg = BootstrapConfig {
        resamples: n,
        seed: 0,
    };
    let t = Instant::now();
    let r = bootstrap(&frames, &Class::ALL, &units, &cfg).map_err(|e| e.to_string())?;
    println!(
        "bootstrap, {n} resamples (evaluation + preparation + resamples): {:.3} s",
        t.elapsed().as_secs_f64()
    );
    let iv = r
        .interval
        .as_ref()
        .and_then(|m| m.get("Car"))
        .and_then(|m| m.get("3d"));
    if let Some(iv) = iv {
        println!(
            "Car 3d R40 moderate {:.2} [{:.2}, {:.2}]",
            plain.ap["Car"]["3d"].r40[1], iv.r40[1][0], iv.r40[1][1]
        );
    }
    if with_compare {
        let mut fewer = frames.clone();
        for f in &mut fewer {
            f.det
                .sort_by(|a, b| b.score.unwrap_or(0.0).total_cmp(&a.score.unwrap_or(0.0)));
            f.det.truncate(f.det.len().div_ceil(2));
        }
        let t = Instant::now();
        let c = compare(
            &ids,
            PredSet::new("all", &frames),
            PredSet::new("fewer", &fewer),
            &Class::ALL,
            &units,
            Some(&cfg),
        )
        .map_err(|e| e.to_string())?;
        println!(
            "compare, {n} paired resamples: {:.3} s; Car 3d R40 moderate B - A {:+.2}",
            t.elapsed().as_secs_f64(),
            c.difference["Car"]["3d"].r40[1].diff
        );
    }
    Ok(())
}
