//! `cu synth --car-roof-gap`: every Car's mesh is built lower than its label, which keeps
//! the sampled (or the layout's) size; nothing else in the scene moves.

// Test helpers may panic: unwrap is allowed in tests (clippy.toml), helpers included.
#![allow(clippy::unwrap_used)]

use cu_core::kitti;
use cu_sim::layout::parse_layout;
use cu_sim::scene::{Scene, build_scene_with};
use cu_sim::{ActorKind, MAX_CAR_ROOF_GAP, SynthConfig, default_calib, generate_frame};
use rand::SeedableRng;
use std::path::Path;

const GAP: f64 = 0.05;

/// The highest vertex of actor `k`'s triangles, LiDAR z.
fn mesh_top(s: &Scene, k: usize) -> f64 {
    let a = &s.actors[k];
    s.mesh.tris[a.tri_start..a.tri_end]
        .iter()
        .flatten()
        .map(|&v| s.mesh.verts[v as usize][2])
        .fold(f64::NEG_INFINITY, f64::max)
}

fn scene(seed: u64, layout: Option<&[cu_sim::layout::LayoutObject]>, gap: f64) -> Scene {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    build_scene_with(&mut rng, 1.73, 100.0, layout, gap)
}

/// Same actors and boxes with and without the gap; a Car's roof lies `GAP` below its box top
/// (and on it without the gap); every other actor's mesh is unchanged.
fn assert_gap(a: &Scene, b: &Scene, what: &str) {
    assert_eq!(a.actors.len(), b.actors.len(), "{what}");
    let mut cars = 0;
    for (k, (x, y)) in a.actors.iter().zip(&b.actors).enumerate() {
        assert_eq!(x.kind, y.kind, "{what}: actor {k}");
        for i in 0..3 {
            assert!(
                (x.dims[i] - y.dims[i]).abs() < 1e-9,
                "{what}: actor {k} dims {:?} {:?}",
                x.dims,
                y.dims
            );
            assert!(
                (x.bottom_center[i] - y.bottom_center[i]).abs() < 1e-9,
                "{what}: actor {k}"
            );
        }
        let top = y.bottom_center[2] + y.dims[0];
        if x.kind == ActorKind::Car {
            cars += 1;
            assert!(
                (mesh_top(a, k) - top).abs() < 1e-9,
                "{what}: car {k} without the gap"
            );
            assert!(
                (mesh_top(b, k) - (top - GAP)).abs() < 1e-9,
                "{what}: car {k}: roof {} box top {top}",
                mesh_top(b, k)
            );
        } else {
            let (ta, tb) = (mesh_top(a, k), mesh_top(b, k));
            assert_eq!(
                ta.to_bits(),
                tb.to_bits(),
                "{what}: {:?} {k}: {ta} {tb}",
                x.kind
            );
        }
    }
    assert!(cars > 0, "{what}: no car to test");
}

#[test]
fn procedural_cars_keep_their_boxes_under_a_lower_roof() {
    for seed in 0..6 {
        assert_gap(
            &scene(seed, None, 0.0),
            &scene(seed, None, GAP),
            &format!("seed {seed}"),
        );
    }
}

#[test]
fn layout_cars_keep_the_layouts_boxes_under_a_lower_roof() {
    let labels = "\
Car 0.00 0 -1.58 587.01 173.33 614.12 200.12 1.65 1.67 3.64 -0.65 1.71 46.70 -1.59
Car 0.00 0 1.85 387.63 181.54 423.81 203.12 1.44 1.87 3.69 -6.53 1.80 18.49 1.57
Van 0.00 0 -1.62 300.00 170.00 340.00 210.00 2.20 1.90 5.10 -3.50 1.75 22.00 -1.62
";
    let layout = parse_layout(labels, Path::new("000000.txt"), &default_calib().unwrap()).unwrap();
    for seed in 0..3 {
        let a = scene(seed, Some(&layout.objects), 0.0);
        let b = scene(seed, Some(&layout.objects), GAP);
        assert_gap(&a, &b, &format!("layout, seed {seed}"));
    }
}

#[test]
fn frames_keep_their_labels_and_a_bad_gap_is_refused() {
    let mut cfg = SynthConfig::new("unused");
    cfg.sensor.columns = 900;
    let without = generate_frame(&cfg, 1).unwrap();
    cfg.labels.car_roof_gap = GAP;
    cfg.validate().unwrap();
    let with = generate_frame(&cfg, 1).unwrap();
    // The 3D boxes are the same; a DontCare region's 2D box may follow the lower roof.
    let boxes = |f: &cu_sim::Frame| -> Vec<String> {
        f.objects
            .iter()
            .filter(|o| o.kind != kitti::ObjectType::DontCare)
            .map(|o| format!("{:?} {:?}", o.kind, o.box3))
            .collect()
    };
    assert_eq!(boxes(&without), boxes(&with));
    assert!(!boxes(&with).is_empty());
    assert_ne!(without.scan.points, with.scan.points);
    for bad in [-0.01, MAX_CAR_ROOF_GAP + 0.01, f64::NAN] {
        cfg.labels.car_roof_gap = bad;
        let e = cfg.validate().unwrap_err().to_string();
        assert!(e.contains("car roof gap"), "{bad}: {e}");
    }
}
