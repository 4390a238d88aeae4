//! Where the RPN's index inputs spend their time on real scans, op by op, and a
//! check that the fast forms equal the plain ones on those scans:
//!
//!     cargo run --release -p cu-infer --example index_bench [-- KITTI_ROOT [SPLIT [REPS [BUNDLE]]]]
//!
//! Default root `../shared/kitti-sample` (split `val`), 5 repetitions, `models/lite8k-roof5`.
//! Prints ms per scan, one thread, for the field-of-view crop, the whole of `pre::rpn_input`, then each level's
//! FPS, ball query and three-NN (the grid forms `cu detect` runs); then checks, once per scan,
//! FPS against the sequential scan of every point, ball query and three-NN against their plain
//! forms, and exits non-zero on any difference.
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use cu_infer::files::{self, FrameJob};
use cu_infer::index_ops::{self, P3};
use cu_infer::{Bundle, pre};
use std::time::Instant;

mod common;

fn main() {
    let common::BenchArgs {
        root,
        split,
        reps,
        bundle_dir,
        ..
    } = common::bench_args(5);
    let bundle = Bundle::load(&bundle_dir).unwrap();
    let cfg = &bundle.model.config;
    let size = (cfg.points.image_size[0], cfg.points.image_size[1]);
    let ids = root.read_split(&split).unwrap();
    let levels = cfg.rpn.sa.len();
    let mut names = vec![
        "crop (fov_points)".to_string(),
        "all (rpn_input)".to_string(),
    ];
    for k in 0..levels {
        names.push(format!("level {k}: FPS"));
        names.push(format!("level {k}: ball query"));
    }
    for k in 0..cfg.rpn.fp.len() {
        names.push(format!("FP step {k}: three-NN"));
    }
    let mut t = vec![0f64; names.len()];
    let mut bad = 0;
    for id in &ids {
        let job = FrameJob {
            velodyne: root.velodyne(id),
            calib: root.calib(id),
        };
        let scan = files::read_scan(&job, size).unwrap();
        let (fov, inten) = pre::fov_points(&cfg.points, &scan.calib, &scan.points, scan.image_size);
        let inp = pre::rpn_input(cfg, &fov, &inten).unwrap();
        let mut lv: Vec<Vec<P3>> = vec![inp.points.clone()];
        for (k, l) in cfg.rpn.sa.iter().enumerate() {
            let cur = lv.last().unwrap().clone();
            let c = index_ops::fps(&cur, l.npoint);
            if c != index_ops::fps_reference(&cur, l.npoint) {
                eprintln!("{id}: level {k}: FPS differs from the sequential scan");
                bad += 1;
            }
            let new: Vec<P3> = c.iter().map(|&i| cur[i as usize]).collect();
            for (&r, &n) in l.radius.iter().zip(&l.nsample) {
                if index_ops::ball_query_grid(&cur, &new, r, n)
                    != index_ops::ball_query(&cur, &new, r, n)
                {
                    eprintln!("{id}: level {k}: ball query differs from the plain form");
                    bad += 1;
                }
            }
            lv.push(new);
        }
        for k in 0..cfg.rpn.fp.len() {
            if index_ops::three_nn_grid(&lv[k], &lv[k + 1])
                != index_ops::three_nn(&lv[k], &lv[k + 1])
            {
                eprintln!("{id}: FP step {k}: three-NN differs from the plain form");
                bad += 1;
            }
        }
        for _ in 0..reps {
            let s = Instant::now();
            std::hint::black_box(pre::fov_points(
                &cfg.points,
                &scan.calib,
                &scan.points,
                scan.image_size,
            ));
            t[0] += s.elapsed().as_secs_f64();
            let s = Instant::now();
            std::hint::black_box(pre::rpn_input(cfg, &fov, &inten));
            t[1] += s.elapsed().as_secs_f64();
            for (k, l) in cfg.rpn.sa.iter().enumerate() {
                let s = Instant::now();
                std::hint::black_box(index_ops::fps(&lv[k], l.npoint));
                t[2 + 2 * k] += s.elapsed().as_secs_f64();
                let s = Instant::now();
                std::hint::black_box(index_ops::ball_query_grid(
                    &lv[k],
                    &lv[k + 1],
                    l.radius[0],
                    l.nsample[0],
                ));
                t[3 + 2 * k] += s.elapsed().as_secs_f64();
            }
            for k in 0..cfg.rpn.fp.len() {
                let s = Instant::now();
                std::hint::black_box(index_ops::three_nn_grid(&lv[k], &lv[k + 1]));
                t[2 + 2 * levels + k] += s.elapsed().as_secs_f64();
            }
        }
    }
    let n = (ids.len() * reps) as f64;
    println!(
        "RPN index inputs, {} scans x {reps} of {} ({}), ms/scan:",
        ids.len(),
        root.path().display(),
        bundle_dir.display()
    );
    for (nm, v) in names.iter().zip(&t) {
        println!("  {nm:24} {:7.3}", v * 1e3 / n);
    }
    if bad > 0 {
        eprintln!("{bad} differences from the plain forms");
        std::process::exit(1);
    }
    println!("the fast forms equal the plain ones on every scan");
}
