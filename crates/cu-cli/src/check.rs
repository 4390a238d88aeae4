//! `cu check`: every file of a split parses; a summary of what it holds.

use crate::args::CheckArgs;
use crate::output::{errln, outln};
use crate::progress::bar;
use anyhow::Result;
use cu_core::Calib;
use cu_core::kitti::{ObjectType, read_objects_with_lines, read_split, read_velodyne, size_errors};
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
    if ids.is_empty() {
        anyhow::bail!("the split lists no frame: {}", split_file.display());
    }
    let pb = bar(ids.len(), "checking", args.quiet);
    // Per frame its summary, or every error found in it.
    let results: Vec<Result<FrameSummary, Vec<cu_core::CoreError>>> = ids
        .par_iter()
        .map(|id| {
            let f = root.frame(id);
            let objects = read_objects_with_lines(&f.label).map_err(|e| vec![e])?;
            // A box of zero, negative or absurd size parses (the devkit accepts it) but is
            // no object: an error here, a warning in `cu eval`.
            let sizes = size_errors(&f.label, &objects);
            if !sizes.is_empty() {
                return Err(sizes);
            }
            Calib::from_file(&f.calib).map_err(|e| vec![e])?;
            let points = read_velodyne(&f.velodyne).map_err(|e| vec![e])?.len();
            pb.inc(1);
            Ok(FrameSummary {
                points,
                objects: objects.into_iter().map(|(_, o)| o.kind).collect(),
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
            Err(errors) => {
                bad += 1;
                for e in errors {
                    errln!("cu: error: {e}");
                }
            }
        }
    }
    let good = ids.len() - bad;
    outln!(
        "{good} of {} frames read: {}",
        ids.len(),
        split_file.display()
    );
    if good > 0 {
        outln!(
            "points per scan: {:.0} on average",
            points as f64 / good as f64
        );
    }
    for (k, n) in &classes {
        outln!("  {k:<15} {n:>7}");
    }
    Ok(if bad == 0 {
        ExitCode::SUCCESS
    } else {
        errln!("cu: {bad} frame(s) failed");
        ExitCode::from(2)
    })
}
