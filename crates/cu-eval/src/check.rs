//! `cu check`'s work as a library function: read every file of a split (label, calib,
//! velodyne scan) in parallel and report what it holds and every file that is bad.

use cu_core::kitti::{read_objects_with_lines, read_velodyne, size_errors};
use cu_core::{Calib, CoreError, KittiRoot};
use rayon::prelude::*;
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};

/// A frame with at least one bad file.
#[derive(Debug)]
pub struct BadFrame {
    /// Frame id.
    pub id: String,
    /// Every error found in it (each names its file, and the line where there is one).
    pub errors: Vec<CoreError>,
}

/// What [`check_split`] found.
#[derive(Debug, Default)]
pub struct CheckReport {
    /// Frames in the split.
    pub frames: usize,
    /// Frames read without error.
    pub good: usize,
    /// Frames that were not read because `stop` was set.
    pub skipped: usize,
    /// The bad frames, in split order.
    pub bad: Vec<BadFrame>,
    /// Velodyne points over the good frames.
    pub points: usize,
    /// Label objects per class name, over the good frames.
    pub classes: BTreeMap<String, usize>,
}

impl CheckReport {
    /// Mean points per good scan (`None` without a good frame).
    pub fn mean_points(&self) -> Option<f64> {
        (self.good > 0).then(|| self.points as f64 / self.good as f64)
    }

    /// What the split holds, as `cu check` prints it: frames read (of `split`, a name or a
    /// path), mean points per scan, label objects per class.
    pub fn summary<'a>(&'a self, split: &'a Path) -> impl std::fmt::Display + 'a {
        Summary {
            report: self,
            split,
        }
    }
}

struct Summary<'a> {
    report: &'a CheckReport,
    split: &'a Path,
}

impl std::fmt::Display for Summary<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let r = self.report;
        writeln!(
            f,
            "{} of {} frames read: {}",
            r.good,
            r.frames,
            self.split.display()
        )?;
        if let Some(mean) = r.mean_points() {
            writeln!(f, "points per scan: {mean:.0} on average")?;
        }
        for (k, n) in &r.classes {
            writeln!(f, "  {k:<15} {n:>7}")?;
        }
        Ok(())
    }
}

enum Frame {
    Good { points: usize, classes: Vec<String> },
    Bad(Vec<CoreError>),
    Skipped,
}

fn check_frame(root: &KittiRoot, id: &str) -> Frame {
    let f = root.frame(id);
    let objects = match read_objects_with_lines(&f.label) {
        Ok(o) => o,
        Err(e) => return Frame::Bad(vec![e]),
    };
    // A box of zero, negative or absurd size parses (the devkit accepts it) but is no
    // object: an error here, a warning in `cu eval`.
    let sizes = size_errors(&f.label, &objects);
    if !sizes.is_empty() {
        return Frame::Bad(sizes);
    }
    if let Err(e) = Calib::from_file(&f.calib) {
        return Frame::Bad(vec![e]);
    }
    match read_velodyne(&f.velodyne) {
        Ok(p) => Frame::Good {
            points: p.len(),
            classes: objects
                .into_iter()
                .map(|(_, o)| o.kind.to_string())
                .collect(),
        },
        Err(e) => Frame::Bad(vec![e]),
    }
}

/// Reads every frame of `ids` under `root` (in parallel), calling `on_frame` after each; no
/// frame is started once `stop` is set (those are counted in [`CheckReport::skipped`]).
pub fn check_split(
    root: &KittiRoot,
    ids: &[String],
    stop: &AtomicBool,
    on_frame: &(dyn Fn() + Sync),
) -> CheckReport {
    let frames: Vec<Frame> = ids
        .par_iter()
        .map(|id| {
            if stop.load(Ordering::SeqCst) {
                return Frame::Skipped;
            }
            let f = check_frame(root, id);
            on_frame();
            f
        })
        .collect();
    let mut r = CheckReport {
        frames: ids.len(),
        ..CheckReport::default()
    };
    for (id, f) in ids.iter().zip(frames) {
        match f {
            Frame::Good { points, classes } => {
                r.good += 1;
                r.points += points;
                for k in classes {
                    *r.classes.entry(k).or_default() += 1;
                }
            }
            Frame::Bad(errors) => r.bad.push(BadFrame {
                id: id.clone(),
                errors,
            }),
            Frame::Skipped => r.skipped += 1,
        }
    }
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_frame_is_bad_and_the_others_are_counted() {
        let dir = std::env::temp_dir().join(format!("cu-eval-check-{}", std::process::id()));
        let root = KittiRoot::new(&dir);
        for d in [root.label_dir(), root.calib_dir(), root.velodyne_dir()] {
            std::fs::create_dir_all(d).unwrap();
        }
        let calib = "P0: 1 0 0 0 0 1 0 0 0 0 1 0\nP1: 1 0 0 0 0 1 0 0 0 0 1 0\n\
                     P2: 700 0 600 0 0 700 180 0 0 0 1 0\nP3: 1 0 0 0 0 1 0 0 0 0 1 0\n\
                     R0_rect: 1 0 0 0 1 0 0 0 1\n\
                     Tr_velo_to_cam: 0 -1 0 0 0 0 -1 0 1 0 0 0\n\
                     Tr_imu_to_velo: 1 0 0 0 0 1 0 0 0 0 1 0\n";
        std::fs::write(root.calib("000000"), calib).unwrap();
        std::fs::write(
            root.label("000000"),
            "Car 0 0 0 0 0 10 10 1.5 1.6 3.9 1 1.6 10 0\nPedestrian 0 0 0 0 0 5 5 1.7 0.6 0.8 2 1.7 8 0\n",
        )
        .unwrap();
        let pts: Vec<u8> = [1.0f32, 2.0, 3.0, 0.5, 4.0, 5.0, 6.0, 0.1]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        std::fs::write(root.velodyne("000000"), pts).unwrap();
        let ids = vec!["000000".to_string(), "000001".to_string()];
        let r = check_split(&root, &ids, &AtomicBool::new(false), &|| {});
        assert_eq!((r.frames, r.good, r.skipped), (2, 1, 0));
        assert_eq!(r.points, 2);
        assert_eq!(r.classes.get("Car"), Some(&1));
        assert_eq!(r.classes.get("Pedestrian"), Some(&1));
        assert_eq!(r.bad.len(), 1);
        assert_eq!(r.bad[0].id, "000001");
        assert!(r.bad[0].errors[0].to_string().contains("000001.txt"));
        let stopped = check_split(&root, &ids, &AtomicBool::new(true), &|| {});
        assert_eq!((stopped.good, stopped.skipped), (0, 2));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
