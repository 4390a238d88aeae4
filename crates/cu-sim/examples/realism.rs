//! Realism table: the real KITTI frames of a KITTI-layout root side by side with synthetic
//! frames.
//!
//!     cargo run --release -p cu-sim --example realism -- ../shared/kitti-sample [FRAMES] [SEED]
//!
//! Reads `ROOT/ImageSets/val.txt` (or every `training/label_2/*.txt`) and the matching
//! velodyne, label and calib files; generates FRAMES (default 100) synthetic frames with
//! the default configuration and SEED (default 0); prints a Markdown table.

use cu_core::calib::{Calib, KITTI_IMAGE_SIZE};
use cu_core::kitti;
use cu_sim::realism::{FrameStats, Summary, frame_stats, summarize};
use cu_sim::{SynthConfig, default_calib, generate_frame};
use rayon::prelude::*;
use std::path::{Path, PathBuf};

fn real_ids(root: &Path) -> Result<Vec<String>, Box<dyn std::error::Error>> {
    let split = root.join("ImageSets/val.txt");
    if split.exists() {
        return Ok(kitti::read_split(&split)?);
    }
    let mut ids: Vec<String> = std::fs::read_dir(root.join("training/label_2"))?
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            e.path()
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
        })
        .collect();
    ids.sort();
    Ok(ids)
}

fn real_stats(root: &Path) -> Result<Vec<FrameStats>, Box<dyn std::error::Error>> {
    let t = root.join("training");
    let mut out = Vec::new();
    for id in real_ids(root)? {
        let p = |d: &str, ext: &str| -> PathBuf { t.join(d).join(format!("{id}.{ext}")) };
        let points = kitti::read_velodyne(&p("velodyne", "bin"))?;
        let objects = kitti::read_objects(&p("label_2", "txt"))?;
        let calib = Calib::from_file(&p("calib", "txt"))?;
        out.push(frame_stats(&points, &objects, &calib, KITTI_IMAGE_SIZE));
    }
    Ok(out)
}

fn row(name: &str, a: String, b: String) {
    println!("| {name} | {a} | {b} |");
}

fn print_table(real: &Summary, syn: &Summary) {
    println!(
        "| statistic | real KITTI ({} frames) | cu-sim ({} frames) |",
        real.frames, syn.frames
    );
    println!("|---|---|---|");
    row(
        "points per scan",
        format!("{:.0}", real.points_per_scan),
        format!("{:.0}", syn.points_per_scan),
    );
    row(
        "share of points in camera FOV",
        format!("{:.1} %", 100.0 * real.fov_share),
        format!("{:.1} %", 100.0 * syn.fov_share),
    );
    row(
        "share of points behind the sensor (x < 0)",
        format!("{:.1} %", 100.0 * real.rear_share),
        format!("{:.1} %", 100.0 * syn.rear_share),
    );
    row(
        "mean reflectance",
        format!("{:.3}", real.mean_reflectance),
        format!("{:.3}", syn.mean_reflectance),
    );
    for (r, s) in real.car_points.iter().zip(&syn.car_points) {
        let name = if r.to.is_finite() {
            format!(
                "points on a Car, {:.0}-{:.0} m (cars; mean / median)",
                r.from, r.to
            )
        } else {
            format!("points on a Car, >= {:.0} m (cars; mean / median)", r.from)
        };
        let f = |b: &cu_sim::realism::RangeBin| {
            if b.cars == 0 {
                "-".to_string()
            } else {
                format!("{}; {:.0} / {:.0}", b.cars, b.mean, b.median)
            }
        };
        row(&name, f(r), f(s));
    }
    let mut kinds: Vec<&String> = real
        .objects_per_frame
        .iter()
        .chain(&syn.objects_per_frame)
        .map(|(k, _)| k)
        .collect();
    kinds.sort();
    kinds.dedup();
    let get = |s: &Summary, k: &str| {
        s.objects_per_frame
            .iter()
            .find(|(n, _)| n == k)
            .map_or(0.0, |(_, v)| *v)
    };
    for k in kinds {
        row(
            &format!("{k} per frame"),
            format!("{:.2}", get(real, k)),
            format!("{:.2}", get(syn, k)),
        );
    }
    row(
        "DontCare per frame",
        format!("{:.2}", real.dont_care_per_frame),
        format!("{:.2}", syn.dont_care_per_frame),
    );
    let pct = |v: &[f64]| {
        v.iter()
            .map(|x| format!("{:.0}", 100.0 * x))
            .collect::<Vec<_>>()
            .join(" / ")
    };
    row(
        "occlusion 0 / 1 / 2 / 3 (%)",
        pct(&real.occlusion),
        pct(&syn.occlusion),
    );
    row(
        "truncation 0 / <=0.15 / <=0.5 / >0.5 (%)",
        pct(&real.truncation),
        pct(&syn.truncation),
    );
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let root = PathBuf::from(
        args.first()
            .ok_or("usage: realism KITTI_ROOT [FRAMES] [SEED]")?,
    );
    let frames: usize = args.get(1).map_or(Ok(100), |s| s.parse())?;
    let seed: u64 = args.get(2).map_or(Ok(0), |s| s.parse())?;
    let real = summarize(&real_stats(&root)?);
    let mut cfg = SynthConfig::new("unused");
    cfg.seed = seed;
    let calib = default_calib()?;
    let syn: Vec<FrameStats> = (0..frames)
        .into_par_iter()
        .map(|i| {
            generate_frame(&cfg, i)
                .map(|f| frame_stats(&f.scan.points, &f.objects, &calib, KITTI_IMAGE_SIZE))
        })
        .collect::<Result<_, _>>()?;
    print_table(&real, &summarize(&syn));
    Ok(())
}
