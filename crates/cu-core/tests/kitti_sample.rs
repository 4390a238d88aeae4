//! cu-core on the 15 real KITTI frames: labels, calibrations and scans parse, and the
//! projection of each labelled 3D box agrees with its annotated alpha and 2D box.
//!
//! `cargo test -p cu-core --test kitti_sample -- --nocapture` prints the agreement figures.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::float_cmp,
    missing_docs
)]

use cu_core::calib::{KITTI_IMAGE_SIZE, Rect};
use cu_core::iou::iou_2d;
use cu_core::kitti::{ObjectType, read_objects, read_velodyne};
use cu_core::{Calib, KittiRoot, Vec3};
use std::path::{Path, PathBuf};

fn committed() -> PathBuf {
    Path::new(&std::env::var_os("CARGO_MANIFEST_DIR").unwrap())
        .join("../../tests/data/kitti-sample")
}

/// The full sample with velodyne scans: `CU_KITTI_SAMPLE`, else `../shared/kitti-sample`
/// beside the clone. Its tests are `#[ignore]`d (a clone has no `../shared`); `make test` runs
/// them (`-- --ignored shared_sample_`) when the sample is there, and a test run this way
/// fails if it is not.
fn full_sample() -> PathBuf {
    let p = std::env::var_os("CU_KITTI_SAMPLE")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            Path::new(&std::env::var_os("CARGO_MANIFEST_DIR").unwrap())
                .join("../../../shared/kitti-sample")
        });
    assert!(
        p.join("training/velodyne").is_dir(),
        "the KITTI sample with velodyne scans is missing: {}",
        p.display()
    );
    p
}

fn quantile(v: &mut [f64], q: f64) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[((v.len() - 1) as f64 * q).round() as usize]
}

#[test]
fn labels_and_calibs_agree_with_projection() {
    let root = committed();
    let root = KittiRoot::new(root);
    let ids = root.read_split("val").unwrap();
    assert_eq!(ids.len(), 15);
    let mut alpha_err = Vec::new();
    let mut ious = Vec::new();
    let mut edge_err = Vec::new();
    let mut n_objects = 0;
    for id in &ids {
        let calib = Calib::from_file(&root.calib(id)).unwrap();
        let objs = read_objects(&root.label(id)).unwrap();
        for o in objs.iter().filter(|o| o.kind != ObjectType::DontCare) {
            n_objects += 1;
            let d = cu_core::box3::wrap_angle(o.box3.alpha() - o.alpha).abs();
            alpha_err.push((d.min(2.0 * std::f64::consts::PI - d), o.truncated));
            let r = calib.box_to_rect(&o.box3, KITTI_IMAGE_SIZE).unwrap();
            // Labels are annotated on the image, whose width varies slightly by frame:
            // compare with the annotation clipped the same way.
            let a = Rect {
                x2: o.bbox.x2.min(KITTI_IMAGE_SIZE.0 - 1.0),
                ..o.bbox
            };
            ious.push(iou_2d(&r, &a));
            if o.truncated < 0.1 && o.occluded == 0 {
                for (p, q) in [(r.x1, a.x1), (r.y1, a.y1), (r.x2, a.x2), (r.y2, a.y2)] {
                    edge_err.push((p - q).abs());
                }
            }
        }
    }
    let max_alpha = alpha_err.iter().map(|a| a.0).fold(0.0, f64::max);
    let max_alpha_untrunc = alpha_err
        .iter()
        .filter(|a| a.1 < 0.5)
        .map(|a| a.0)
        .fold(0.0, f64::max);
    let med_iou = quantile(&mut ious.clone(), 0.5);
    let p10_iou = quantile(&mut ious, 0.1);
    let med_edge = quantile(&mut edge_err.clone(), 0.5);
    let p90_edge = quantile(&mut edge_err, 0.9);
    println!("15 real frames, {n_objects} labelled objects:");
    println!(
        "  |alpha(label) - (ry - atan2(x, z))|: max {max_alpha:.4} rad (truncation < 0.5: {max_alpha_untrunc:.4} rad)"
    );
    println!(
        "  IoU(projected 3D box, annotated 2D box): median {med_iou:.3}, 10th percentile {p10_iou:.3}"
    );
    println!(
        "  edge error (untruncated, unoccluded): median {med_edge:.2} px, 90th percentile {p90_edge:.2} px"
    );
    // alpha is stored with 2 decimals; the worst cases are heavily truncated objects 3 m
    // from the camera, whose annotation is rough.
    assert!(max_alpha < 0.06, "alpha disagrees by {max_alpha}");
    assert!(
        max_alpha_untrunc < 0.03,
        "alpha disagrees by {max_alpha_untrunc}"
    );
    assert!(
        med_iou > 0.85 && p10_iou > 0.6,
        "2D boxes disagree: median IoU {med_iou}"
    );
}

#[test]
#[ignore = "needs ../shared/kitti-sample"]
fn shared_sample_velodyne_scans_parse_and_land_in_front_of_the_camera() {
    let root = KittiRoot::new(full_sample());
    let ids = root.read_split("val").unwrap();
    for id in &ids {
        let pts = read_velodyne(&root.velodyne(id)).unwrap();
        let calib = Calib::from_file(&root.calib(id)).unwrap();
        assert!(pts.len() > 100_000, "{id}: {} points", pts.len());
        let in_view = pts
            .iter()
            .filter(|p| {
                let r = calib.velo_to_rect(&Vec3::new(p[0] as f64, p[1] as f64, p[2] as f64));
                calib.in_image(&r, KITTI_IMAGE_SIZE)
            })
            .count();
        let share = in_view as f64 / pts.len() as f64;
        // SOURCES.md: about 14-18 % of each full scan falls in image_2's field of view.
        assert!((0.10..0.25).contains(&share), "{id}: {share:.3} in view");
    }
}
