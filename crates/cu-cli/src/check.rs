//! `cu check`: every file of a split parses; a summary of what it holds.

use crate::args::CheckArgs;
use crate::progress::bar;
use anyhow::Result;
use cu_core::Calib;
use cu_core::kitti::{ObjectType, read_objects, read_split, read_velodyne};
use rayon::prelude::*;
use std::collections::BTreeMap;
use std::process::ExitCode;

struct FrameSummary {
    points: usize,
    objects: Vec<ObjectType>,
}

/// Runs `cu check`: all frames are read (in parallel); every bad file is reported, and the
/// exit code is 2 if any was bad.
pub fn run(args: CheckArgs) -> Result<ExitCode> {
    let split_file = crate::split::split_file(&args.data, &args.split)?;
    let ids = read_split(&split_file)?;
    let root = cu_core::KittiRoot::new(&args.data);
    let pb = bar(ids.len(), "checking", args.quiet);
    let results: Vec<Result<FrameSummary, cu_core::CoreError>> = ids
        .par_iter()
        .map(|id| {
            let f = root.frame(id);
            let objects = read_objects(&f.label)?;
            Calib::from_file(&f.calib)?;
            let points = read_velodyne(&f.velodyne)?.len();
            pb.inc(1);
            Ok(FrameSummary {
                points,
                objects: objects.into_iter().map(|o| o.kind).collect(),
            })
        })
        .collect();
    pb.finish_and_clear();
    let mut bad = 0;
    let mut points = 0usize;
    let mut classes: BTreeMap<String, usize> = BTreeMap::new();
    for r in &results {
        match r {
            Ok(f) => {
                points += f.points;
                for k in &f.objects {
                    *classes.entry(k.to_string()).or_default() += 1;
                }
            }
            Err(e) => {
                bad += 1;
                eprintln!("cu: error: {e}");
            }
        }
    }
    let good = ids.len() - bad;
    println!(
        "{good} of {} frames read: {}",
        ids.len(),
        split_file.display()
    );
    if good > 0 {
        println!(
            "points per scan: {:.0} on average",
            points as f64 / good as f64
        );
    }
    for (k, n) in &classes {
        println!("  {k:<15} {n:>7}");
    }
    Ok(if bad == 0 {
        ExitCode::SUCCESS
    } else {
        eprintln!("cu: {bad} frame(s) failed");
        ExitCode::from(2)
    })
}
