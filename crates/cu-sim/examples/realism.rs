//! Realism table: the real KITTI frames of a KITTI-layout root side by side with synthetic
//! frames.
//!
//!     cargo run --release -p cu-sim --example realism -- ROOT [FRAMES] [SEED] [LAYOUTS] [ROOF_GAP]
//!
//! Reads `ROOT/ImageSets/val.txt` (else `train.txt`, else every `training/label_2/*.txt`)
//! and the matching velodyne, label and calib files; generates FRAMES (default 100)
//! synthetic frames with the default configuration and SEED (default 0), with the layouts
//! of the KITTI root LAYOUTS when given (`cu synth --layouts`; pass ROOT itself to
//! simulate the real frames' own objects) and a car roof gap of ROOF_GAP metres (`cu synth
//! --car-roof-gap`, default 0); prints two Markdown tables: the dataset
//! statistics, and the sensor statistics in the camera-FOV crop (points per car, the share
//! of a car's rays that return, windows and roof, dark returns, ground, clutter).

use cu_core::calib::{Calib, KITTI_IMAGE_SIZE};
use cu_core::kitti;
use cu_sim::realism::{FrameStats, Summary, frame_stats, summarize};
use cu_sim::{SynthConfig, default_calib, generate_frame};
use rayon::prelude::*;
use std::path::{Path, PathBuf};

fn real_ids(root: &Path) -> Result<Vec<String>, Box<dyn std::error::Error>> {
    for name in ["ImageSets/val.txt", "ImageSets/train.txt"] {
        let split = root.join(name);
        if split.exists() {
            return Ok(kitti::read_split(&split)?);
        }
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

fn print_sensor_table(real: &Summary, syn: &Summary) {
    println!();
    println!(
        "| camera-FOV crop | real KITTI ({} frames) | cu-sim ({} frames) | sim / real |",
        real.frames, syn.frames
    );
    println!("|---|---|---|---|");
    let ratio = |a: f64, b: f64| {
        if a > 0.0 {
            format!("{:.2}", b / a)
        } else {
            "-".into()
        }
    };
    let line = |name: String, a: f64, b: f64, digits: usize| {
        println!(
            "| {name} | {a:.digits$} | {b:.digits$} | {} |",
            ratio(a, b),
            digits = digits
        );
    };
    for (r, s) in real.car_bins.iter().zip(&syn.car_bins) {
        let bin = if r.to.is_finite() {
            format!("{:.0}-{:.0} m", r.from, r.to)
        } else {
            format!(">= {:.0} m", r.from)
        };
        println!("| Car {bin}: cars | {} | {} | |", r.cars, s.cars);
        if r.cars == 0 || s.cars == 0 {
            continue;
        }
        line(
            format!("Car {bin}: median points"),
            r.median_points,
            s.median_points,
            0,
        );
        line(
            format!("Car {bin}: median share of rays returned"),
            r.median_return_share,
            s.median_return_share,
            3,
        );
        line(
            format!("Car {bin}: share of points on windows/roof (upper 45 %)"),
            r.upper_share,
            s.upper_share,
            3,
        );
        line(
            format!("Car {bin}: lowest return above the box bottom, median m"),
            r.median_bottom_gap,
            s.median_bottom_gap,
            3,
        );
        line(
            format!("Car {bin}: highest return below the box top, median m"),
            r.median_top_gap,
            s.median_top_gap,
            3,
        );
        line(
            format!("Car {bin}: share of dark returns (r <= 0.05)"),
            r.dark_share,
            s.dark_share,
            3,
        );
        line(
            format!("Car {bin}: mean reflectance"),
            r.mean_reflectance,
            s.mean_reflectance,
            3,
        );
    }
    line(
        "points per frame in the crop".into(),
        real.crop_points_per_frame,
        syn.crop_points_per_frame,
        0,
    );
    line(
        "share of crop points on the ground".into(),
        real.ground_share,
        syn.ground_share,
        3,
    );
    line(
        "ground mean reflectance".into(),
        real.ground_reflectance,
        syn.ground_reflectance,
        3,
    );
    line(
        "crop mean reflectance".into(),
        real.crop_reflectance,
        syn.crop_reflectance,
        3,
    );
    for (k, name) in ["0-20 m", "20-40 m", "40-70 m"].iter().enumerate() {
        line(
            format!("clutter points per frame (0.3-3 m above ground, outside labels), {name}"),
            real.clutter_per_frame[k],
            syn.clutter_per_frame[k],
            0,
        );
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let root = PathBuf::from(
        args.first()
            .ok_or("usage: realism KITTI_ROOT [FRAMES] [SEED] [LAYOUTS] [ROOF_GAP]")?,
    );
    let frames: usize = args.get(1).map_or(Ok(100), |s| s.parse())?;
    let seed: u64 = args.get(2).map_or(Ok(0), |s| s.parse())?;
    let real = summarize(&real_stats(&root)?);
    let mut cfg = SynthConfig::new("unused");
    cfg.seed = seed;
    cfg.labels.car_roof_gap = args.get(4).map_or(Ok(0.0), |s| s.parse())?;
    cfg.validate()?;
    let calib = default_calib()?;
    if let Some(dir) = args.get(3) {
        cfg.layouts = cu_sim::layout::load_layouts(Path::new(dir), &calib)?;
    }
    let syn: Vec<FrameStats> = (0..frames)
        .into_par_iter()
        .map(|i| {
            generate_frame(&cfg, i)
                .map(|f| frame_stats(&f.scan.points, &f.objects, &calib, KITTI_IMAGE_SIZE))
        })
        .collect::<Result<_, _>>()?;
    let syn = summarize(&syn);
    print_table(&real, &syn);
    print_sensor_table(&real, &syn);
    Ok(())
}
