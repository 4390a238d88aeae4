//! `cu synth --layouts`: real label files as the objects of simulated frames.

// Test helpers may panic: unwrap is allowed in tests (clippy.toml), helpers included.
#![allow(clippy::unwrap_used)]

use cu_core::kitti::{self, ObjectType};
use cu_sim::layout::{layout_files, load_layouts, parse_layout};
use cu_sim::scene::{STATIC, build_scene_with};
use cu_sim::sensor::RayCaster;
use cu_sim::{ActorKind, LabelStatus, SynthConfig, default_calib, generate_frame};
use rand::SeedableRng;
use std::path::Path;

/// Two frames of KITTI-style labels: every class the simulator meshes, a DontCare line,
/// cars parked close beside the street and far ahead.
const FRAME_A: &str = "\
Car 0.00 0 -1.58 587.01 173.33 614.12 200.12 1.65 1.67 3.64 -0.65 1.71 46.70 -1.59
Car 0.00 0 1.85 387.63 181.54 423.81 203.12 1.67 1.87 3.69 -16.53 2.39 58.49 1.57
Truck 0.00 0 -1.55 600.00 150.00 650.00 210.00 3.20 2.60 9.50 4.00 1.70 30.00 -1.55
Tram 0.00 1 -1.60 500.00 140.00 560.00 210.00 3.50 2.40 16.00 -6.00 1.80 40.00 -1.58
Misc 0.00 0 0.00 700.00 180.00 720.00 200.00 1.20 1.00 2.00 6.50 1.70 18.00 0.00
Person_sitting 0.00 0 0.00 800.00 170.00 820.00 200.00 1.25 0.55 1.00 5.50 1.70 12.00 1.00
Pedestrian 0.00 0 0.30 900.00 160.00 920.00 210.00 1.80 0.60 0.80 4.80 1.65 9.00 0.80
Cyclist 0.00 0 -1.50 620.00 170.00 660.00 210.00 1.75 0.60 1.80 -3.20 1.65 15.00 -1.50
Van 0.00 0 -1.62 300.00 170.00 340.00 210.00 2.20 1.90 5.10 -3.50 1.75 22.00 -1.62
DontCare -1 -1 -10 503.89 169.71 590.74 190.13 -1 -1 -1 -1000 -1000 -1000 -10
";
const FRAME_B: &str = "\
Car 0.00 0 -1.58 587.01 173.33 614.12 200.12 1.50 1.60 4.00 3.00 1.70 12.00 -1.58
";

fn layout_root(dir: &Path) {
    let labels = dir.join("training/label_2");
    std::fs::create_dir_all(&labels).unwrap();
    std::fs::create_dir_all(dir.join("ImageSets")).unwrap();
    std::fs::write(labels.join("000010.txt"), FRAME_A).unwrap();
    std::fs::write(labels.join("000003.txt"), FRAME_B).unwrap();
    // The split's order, not the file names', sets the frame order.
    std::fs::write(dir.join("ImageSets/train.txt"), "000010\n000003\n").unwrap();
}

fn config(root: &Path) -> SynthConfig {
    let mut c = SynthConfig::new("unused");
    c.frames = 3;
    c.seed = 4;
    c.sensor.columns = 900;
    c.layouts = load_layouts(root, &default_calib().unwrap()).unwrap();
    c
}

#[test]
fn layout_files_follow_the_split_and_frames_cycle() {
    let tmp = tempfile::tempdir().unwrap();
    layout_root(tmp.path());
    let files = layout_files(tmp.path()).unwrap();
    assert!(files[0].ends_with("training/label_2/000010.txt"));
    assert!(files[1].ends_with("training/label_2/000003.txt"));
    let cfg = config(tmp.path());
    assert_eq!(cfg.layouts.len(), 2);
    assert_eq!(cfg.layouts[0].objects.len(), 9, "DontCare is ignored");
    let f0 = generate_frame(&cfg, 0).unwrap();
    let f2 = generate_frame(&cfg, 2).unwrap();
    assert_eq!(f0.scene.actors.len(), 9);
    assert_eq!(f2.scene.actors.len(), 9, "frame 2 takes layout 2 mod 2 = 0");
    let f1 = generate_frame(&cfg, 1).unwrap();
    assert_eq!(f1.scene.actors.len(), 1);
}

/// The objects of a layout frame are the layout's: every label line that the simulator
/// writes for them equals the layout's 3D box, and no other labelled object is added.
#[test]
fn labelled_boxes_are_the_layout_boxes() {
    let tmp = tempfile::tempdir().unwrap();
    layout_root(tmp.path());
    let cfg = config(tmp.path());
    let f = generate_frame(&cfg, 0).unwrap();
    let want = kitti::parse_objects(FRAME_A, Path::new("a")).unwrap();
    let kinds: Vec<ActorKind> = f.scene.actors.iter().map(|a| a.kind).collect();
    assert_eq!(
        kinds,
        [
            ActorKind::Car,
            ActorKind::Car,
            ActorKind::Truck,
            ActorKind::Tram,
            ActorKind::Misc,
            ActorKind::PersonSitting,
            ActorKind::Pedestrian,
            ActorKind::Cyclist,
            ActorKind::Van
        ]
    );
    let mut labelled = 0;
    for (k, t) in f.truth.iter().enumerate() {
        let exact = cu_sim::label::round_box(&t.box3);
        assert_eq!(exact, want[k].box3, "actor {k}");
        if let LabelStatus::Labelled(i) = t.status {
            let o = &f.objects[i];
            assert_eq!(o.kind, want[k].kind);
            assert_eq!(o.box3, want[k].box3, "label line of actor {k}");
            labelled += 1;
        }
    }
    assert!(labelled >= 6, "{labelled} of 9 labelled");
    assert!(
        f.objects
            .iter()
            .all(|o| o.kind == ObjectType::DontCare || want.iter().any(|w| w.box3 == o.box3))
    );
    // Deterministic.
    let g = generate_frame(&cfg, 0).unwrap();
    assert_eq!(f.scan.points, g.scan.points);
    assert_eq!(
        kitti::format_objects(&f.objects),
        kitti::format_objects(&g.objects)
    );
}

/// No building, wall, hedge, bush, pole or tree stands in a layout object's footprint:
/// vertical rays cast down over every footprint meet the object or the ground only.
#[test]
fn static_structures_keep_out_of_layout_footprints() {
    let tmp = tempfile::tempdir().unwrap();
    layout_root(tmp.path());
    let cfg = config(tmp.path());
    for seed in 0..12u64 {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let objects = &cfg.layouts[0].objects;
        let scene = build_scene_with(&mut rng, 1.73, 100.0, Some(objects), 0.0);
        let caster = RayCaster::new(&scene.mesh).unwrap();
        for (k, a) in scene.actors.iter().enumerate() {
            let [h, w, l] = a.dims;
            let (s, c) = (a.yaw.sin(), a.yaw.cos());
            for i in 0..=8 {
                for j in 0..=4 {
                    let (u, v) = (l * (i as f64 / 8.0 - 0.5), w * (j as f64 / 4.0 - 0.5));
                    let x = a.bottom_center[0] + c * u - s * v;
                    let y = a.bottom_center[1] + s * u + c * v;
                    let top = a.bottom_center[2] + h + 25.0;
                    let Some(hit) = caster.cast_from([x, y, top], [0.0, 0.0, -1.0], 60.0) else {
                        continue;
                    };
                    let t = hit.tri as usize;
                    let owner = scene.owner[t];
                    assert!(
                        owner == k as u32 || t < scene.ground_tris,
                        "seed {seed}: a static triangle (owner {}) over actor {k} at ({x:.1}, {y:.1})",
                        if owner == STATIC {
                            "static".to_string()
                        } else {
                            owner.to_string()
                        }
                    );
                }
            }
        }
    }
}

#[test]
fn malformed_layout_labels_name_file_and_line() {
    let calib = default_calib().unwrap();
    let good = FRAME_B.trim_end();
    for bad in [
        "Car 0.00 0 -1.58 587.01 173.33 614.12",
        "Bus 0.00 0 -1.58 1 2 3 4 1.5 1.6 4.0 3.0 1.7 12.0 -1.58",
        "Car 0.00 0 -1.58 1 2 3 4 1.5 -1.6 4.0 3.0 1.7 12.0 -1.58",
        "Car 0.00 0 -1.58 1 2 3 4 1.5 1.6 4.0 3.0 1.7 nan -1.58",
    ] {
        let text = format!("{good}\n{bad}\n");
        let e = parse_layout(&text, Path::new("root/training/label_2/000042.txt"), &calib)
            .unwrap_err()
            .to_string();
        assert!(e.ends_with("root/training/label_2/000042.txt:2"), "{e}");
    }
    let tmp = tempfile::tempdir().unwrap();
    layout_root(tmp.path());
    std::fs::write(
        tmp.path().join("training/label_2/000003.txt"),
        format!("{good}\n\n{good} 0.5\n"),
    )
    .unwrap();
    let e = load_layouts(tmp.path(), &calib).unwrap_err().to_string();
    assert!(e.ends_with("000003.txt:3"), "{e}");
}
