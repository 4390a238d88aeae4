//! Label correctness, determinism and dataset layout of cu-sim, on small scans (fewer
//! azimuth columns than the HDL-64E default) so that the tests stay fast in debug builds.

// Test helpers may panic: unwrap is allowed in tests (clippy.toml), helpers included.
#![allow(clippy::unwrap_used)]

use cu_core::Box3;
use cu_core::box3::Vec3;
use cu_core::calib::KITTI_IMAGE_SIZE;
use cu_core::kitti::{self, ObjectType};
use cu_core::points::BoxTest;
use cu_sim::label::{actor_mesh, image_box};
use cu_sim::sensor::{RayCaster, direction};
use cu_sim::{
    Frame, LabelNoise, LabelStatus, SimError, SynthConfig, default_calib, generate_frame,
};
use std::path::Path;

fn small_config(out: &Path) -> SynthConfig {
    let mut c = SynthConfig::new(out);
    c.frames = 3;
    c.seed = 11;
    c.sensor.columns = 600;
    c
}

/// The first three frames of [`small_config`], generated once for all tests.
fn frames() -> &'static [Frame] {
    static FRAMES: std::sync::OnceLock<Vec<Frame>> = std::sync::OnceLock::new();
    FRAMES.get_or_init(|| {
        let cfg = small_config(Path::new("unused"));
        (0..3).map(|i| generate_frame(&cfg, i).unwrap()).collect()
    })
}

/// The label file of a frame, written and parsed back as a reader of the dataset sees it.
fn parsed_labels(f: &Frame) -> Vec<kitti::Object> {
    kitti::parse_objects(&kitti::format_objects(&f.objects), Path::new("label.txt")).unwrap()
}

#[test]
fn every_labelled_objects_returns_lie_in_its_box() {
    let cfg = small_config(Path::new("unused"));
    let calib = default_calib().unwrap();
    let mut checked = 0;
    for f in frames() {
        let labels = parsed_labels(f);
        for (k, t) in f.truth.iter().enumerate() {
            let LabelStatus::Labelled(i) = t.status else {
                continue;
            };
            let b = &labels[i].box3;
            // Noise: 2 cm range noise (3 sigma), 5 mm rounding, the velodyne's tilt against
            // the rect frame over a car's height.
            let test = BoxTest::new(b, 0.1);
            let mut n = 0;
            for (p, &o) in f.scan.points.iter().zip(&f.scan.owners) {
                if o as usize != k {
                    continue;
                }
                let r = calib.velo_to_rect(&Vec3::new(p[0] as f64, p[1] as f64, p[2] as f64));
                assert!(
                    test.contains(&r),
                    "frame {} actor {k}: {r:?} outside {b:?}",
                    f.index
                );
                n += 1;
            }
            assert_eq!(n, t.returns);
            assert!(n >= cfg.labels.min_points);
            checked += 1;
        }
    }
    assert!(checked >= 5, "only {checked} labelled objects");
}

/// P2 of the calibration cu-sim writes (`data/kitti_calib_000001.txt`), read from the file
/// by hand: the 12 numbers after `P2:`, row-major.
fn p2_from_calib_file() -> [[f64; 4]; 3] {
    let path = Path::new(&std::env::var_os("CARGO_MANIFEST_DIR").unwrap())
        .join("data/kitti_calib_000001.txt");
    let text = std::fs::read_to_string(&path).unwrap();
    let line = text.lines().find(|l| l.starts_with("P2:")).unwrap();
    let v: Vec<f64> = line[3..]
        .split_whitespace()
        .map(|t| t.parse().unwrap())
        .collect();
    assert_eq!(v.len(), 12);
    std::array::from_fn(|r| std::array::from_fn(|c| v[4 * r + c]))
}

/// The 2D box of a KITTI label computed independently of cu-core and cu-sim, from the
/// devkit's definition: the 8 corners of `(h, w, l, x, y, z, ry)` (x = +-l/2, y = 0 or -h,
/// z = +-w/2 in the object frame, turned by `ry` about y and moved to the bottom centre),
/// the 12 edges (corner pairs that differ in one coordinate) cut at depth 0.1 m (cu-sim
/// labels the part of a box in front of the camera), each end projected with P2
/// (`u = (P2 X)_0 / (P2 X)_2`), then min / max clipped to `[0, 1241] x [0, 374]`.
fn expected_2d_box(p2: &[[f64; 4]; 3], b: &Box3) -> [f64; 4] {
    let (s, c) = b.ry.sin_cos();
    // Corner `k`: bit 0 the sign of x, bit 1 top or bottom, bit 2 the sign of z.
    let corners: Vec<(u8, [f64; 3])> = (0..8u8)
        .map(|k| {
            let sign = |bit: u8| if k & bit == 0 { -1.0 } else { 1.0 };
            let top = f64::from((k >> 1) & 1);
            let (lx, ly, lz) = (sign(1) * b.l / 2.0, -top * b.h, sign(4) * b.w / 2.0);
            (k, [c * lx + s * lz + b.x, ly + b.y, -s * lx + c * lz + b.z])
        })
        .collect();
    let h = |p: &[f64; 3], r: usize| p2[r][0] * p[0] + p2[r][1] * p[1] + p2[r][2] * p[2] + p2[r][3];
    let near = 0.1;
    let mut ends = Vec::new();
    for (i, (ki, a)) in corners.iter().enumerate() {
        for (kj, b) in &corners[i + 1..] {
            if (ki ^ kj).count_ones() != 1 {
                continue;
            }
            let (da, db) = (h(a, 2), h(b, 2));
            if da >= near {
                ends.push(*a);
            }
            if db >= near {
                ends.push(*b);
            }
            if (da >= near) != (db >= near) {
                let t = (near - da) / (db - da);
                ends.push(std::array::from_fn(|d| a[d] + (b[d] - a[d]) * t));
            }
        }
    }
    assert!(!ends.is_empty(), "{b:?} is behind the camera");
    let (mut u0, mut v0, mut u1, mut v1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    for p in &ends {
        let (u, v) = (h(p, 0) / h(p, 2), h(p, 1) / h(p, 2));
        (u0, v0, u1, v1) = (u0.min(u), v0.min(v), u1.max(u), v1.max(v));
    }
    let (w, ht) = KITTI_IMAGE_SIZE;
    [
        u0.clamp(0.0, w - 1.0),
        v0.clamp(0.0, ht - 1.0),
        u1.clamp(0.0, w - 1.0),
        v1.clamp(0.0, ht - 1.0),
    ]
}

#[test]
fn two_d_boxes_are_the_clipped_projections_of_the_3d_boxes() {
    let p2 = p2_from_calib_file();
    let (mut n, mut cut) = (0, 0);
    for f in frames() {
        for o in parsed_labels(f) {
            if o.kind == ObjectType::DontCare {
                continue;
            }
            let expect = expected_2d_box(&p2, &o.box3);
            let got = [o.bbox.x1, o.bbox.y1, o.bbox.x2, o.bbox.y2];
            for (a, b) in got.iter().zip(expect) {
                // The label file holds 2 decimals; the 2D box is that of the rounded 3D box.
                assert!((a - b).abs() <= 0.006, "{o:?}: {got:?} vs {expect:?}");
            }
            cut += usize::from(expect.contains(&0.0) || expect[2] >= 1241.0);
            assert!((o.alpha - o.box3.alpha()).abs() < 0.006);
            assert!((0.0..=1.0).contains(&o.truncated));
            n += 1;
        }
    }
    assert!(n >= 5, "only {n} labelled objects");
    assert!(
        cut >= 1,
        "no box is cut by the image border: the clipping is untested"
    );
    // The generated frames have no box across the plane at depth 0.1 m; boxes beside and
    // partly behind the camera take that path, through the labeller's own function.
    let calib = default_calib().unwrap();
    for (x, z, ry) in [
        (-3.0, 0.8, 0.0),
        (3.5, 1.2, 0.4),
        (-2.5, 0.3, -1.2),
        (2.0, 6.0, 1.5),
    ] {
        let b = Box3::from_kitti(1.5, 1.6, 3.9, x, 1.7, z, ry);
        let (r, _) = image_box(&calib, &b, KITTI_IMAGE_SIZE).unwrap();
        let expect = expected_2d_box(&p2, &b);
        let got = [r.x1, r.y1, r.x2, r.y2];
        for (a, e) in got.iter().zip(expect) {
            assert!((a - e).abs() <= 1e-6, "{b:?}: {got:?} vs {expect:?}");
        }
    }
}

#[test]
fn occlusion_levels_agree_with_visible_return_counts() {
    let cfg = small_config(Path::new("unused"));
    let mut checked = 0;
    for f in frames() {
        let labels = parsed_labels(f);
        let scene_caster = RayCaster::new(&f.scene.mesh).unwrap();
        let elev = cfg.sensor.elevations();
        for (k, t) in f.truth.iter().enumerate() {
            let LabelStatus::Labelled(i) = t.status else {
                continue;
            };
            // Over the sensor's own rays: those that would hit the object alone, and those
            // whose first hit in the scene is the object.
            let alone = RayCaster::new(&actor_mesh(&f.scene, &f.scene.actors[k])).unwrap();
            let (mut unoccluded, mut first) = (0usize, 0usize);
            for &el in &elev {
                for c in 0..cfg.sensor.columns {
                    let d = direction(cfg.sensor.azimuth(c), el);
                    if alone.cast(d, cfg.sensor.max_range).is_none() {
                        continue;
                    }
                    unoccluded += 1;
                    if let Some(h) = scene_caster.cast(d, cfg.sensor.max_range)
                        && f.scene.owner[h.tri as usize] == k as u32
                    {
                        first += 1;
                    }
                }
            }
            // Returns are the visible rays less dropout and range clipping.
            assert!(t.returns <= first, "{} > {first}", t.returns);
            assert!(
                t.returns as f64 >= 0.4 * first as f64,
                "{} << {first}",
                t.returns
            );
            if unoccluded < 40 {
                continue;
            }
            let share = first as f64 / unoccluded as f64;
            assert!(
                (share - t.visible_fraction).abs() < 0.2,
                "frame {} actor {k}: scan share {share:.2}, label share {:.2}",
                f.index,
                t.visible_fraction
            );
            let level = cfg.labels.occlusion_level(share);
            assert!((level - labels[i].occluded).abs() <= 1);
            if (share - cfg.labels.visible_fully).abs() > 0.1
                && (share - cfg.labels.visible_partly).abs() > 0.1
            {
                assert_eq!(level, labels[i].occluded, "share {share:.2}");
            }
            checked += 1;
        }
    }
    assert!(checked >= 3, "only {checked} objects checked");
}

fn read_tree(root: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let rel = p.strip_prefix(root).unwrap().to_string_lossy().into_owned();
                out.push((rel, std::fs::read(&p).unwrap()));
            }
        }
    }
    out.sort();
    out
}

#[test]
fn output_is_byte_identical_on_one_and_two_threads() {
    let tmp = tempfile::tempdir().unwrap();
    let mut trees = Vec::new();
    for threads in [1, 2] {
        let out = tmp.path().join(format!("t{threads}"));
        let mut cfg = small_config(&out);
        cfg.labels.noise = LabelNoise::KITTI.scaled(3.0);
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| cu_sim::synthesize(&cfg, &|_, _| {}))
            .unwrap();
        trees.push(read_tree(&out));
    }
    assert_eq!(trees[0].len(), 3 * 3 + 3);
    assert!(trees[0] == trees[1], "files differ between 1 and 2 threads");
}

#[test]
fn dataset_layout_parses_back_with_cu_core() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("ds");
    let mut cfg = small_config(&out);
    cfg.frames = 4;
    let calls = std::sync::atomic::AtomicUsize::new(0);
    let report = cu_sim::synthesize(&cfg, &|done, total| {
        assert!(done <= total && total == 4);
        calls.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    })
    .unwrap();
    assert_eq!(calls.into_inner(), 4);
    assert_eq!((report.frames, report.train, report.val), (4, 2, 2));
    let root = cu_core::KittiRoot::new(&out);
    let split = |n: &str| root.read_split(n).unwrap();
    assert_eq!(split("trainval"), ["000000", "000001", "000002", "000003"]);
    assert_eq!(split("val").len() + split("train").len(), 4);
    let mut points = 0;
    let mut lines = 0;
    for id in split("trainval") {
        let f = root.frame(&id);
        let pts = kitti::read_velodyne(&f.velodyne).unwrap();
        assert!(pts.len() > 10_000);
        assert!(pts.iter().all(|p| (0.0..=1.0).contains(&p[3])));
        // Full 360 degrees: points behind the sensor too.
        assert!(pts.iter().filter(|p| p[0] < 0.0).count() > pts.len() / 5);
        points += pts.len();
        lines += kitti::read_objects(&f.label).unwrap().len();
        let c = cu_core::Calib::from_file(&f.calib).unwrap();
        assert_eq!(c, default_calib().unwrap());
    }
    assert_eq!(points, report.points);
    assert_eq!(lines, report.objects.values().sum::<usize>());
}

#[test]
fn refuses_a_non_empty_directory_unless_told_to_overwrite() {
    let tmp = tempfile::tempdir().unwrap();
    std::fs::write(tmp.path().join("keep.txt"), b"mine").unwrap();
    let mut cfg = small_config(tmp.path());
    cfg.frames = 1;
    let err = cu_sim::synthesize(&cfg, &|_, _| {}).unwrap_err();
    assert!(matches!(err, SimError::NotEmpty { .. }));
    assert!(err.to_string().ends_with(&tmp.path().display().to_string()));
    cfg.overwrite = true;
    cu_sim::synthesize(&cfg, &|_, _| {}).unwrap();
    assert_eq!(std::fs::read(tmp.path().join("keep.txt")).unwrap(), b"mine");
    assert!(tmp.path().join("training/velodyne/000000.bin").exists());
}

#[test]
fn label_noise_moves_train_boxes_but_not_the_scan_nor_val() {
    let mut cfg = small_config(Path::new("unused"));
    cfg.val_fraction = 0.5;
    let (train, val) = (
        (0..4).find(|&i| !cfg.is_val(i)).unwrap(),
        (0..4).find(|&i| cfg.is_val(i)).unwrap(),
    );
    let exact = [
        generate_frame(&cfg, train).unwrap(),
        generate_frame(&cfg, val).unwrap(),
    ];
    cfg.labels.noise = LabelNoise::KITTI.scaled(2.0);
    let noisy = [
        generate_frame(&cfg, train).unwrap(),
        generate_frame(&cfg, val).unwrap(),
    ];
    for (e, n) in exact.iter().zip(&noisy) {
        assert_eq!(e.scan.points, n.scan.points);
    }
    let moved = |e: &Frame, n: &Frame| {
        let mut moved = 0;
        for (t, u) in e.truth.iter().zip(&n.truth) {
            if let (LabelStatus::Labelled(a), LabelStatus::Labelled(b)) = (t.status, u.status) {
                let (ea, nb) = (&e.objects[a].box3, &n.objects[b].box3);
                let d = (ea.location() - nb.location()).norm();
                assert!(d < 3.0, "{d}");
                moved += usize::from(d > 0.0);
            }
        }
        moved
    };
    assert!(moved(&exact[0], &noisy[0]) > 0, "train labels unchanged");
    assert_eq!(moved(&exact[1], &noisy[1]), 0, "val labels moved");
    assert_eq!(exact[1].objects, noisy[1].objects);
}

/// The noise model's statistics over many boxes, against its definition: the centre error
/// along the line of sight is larger than across it and grows with range as
/// `1 + growth * r`; size and heading errors have the documented spread (gross errors off);
/// alone, gross errors occur at the documented rate, a third of them heading flips, the
/// others shifts of 0.5-1.5 times `gross_shift`.
#[test]
fn label_noise_statistics_follow_the_documented_model() {
    use cu_core::box3::Box3;
    use rand::SeedableRng;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let draws = 20_000;
    let sd = |v: &[f64]| {
        let m = v.iter().sum::<f64>() / v.len() as f64;
        (v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / v.len() as f64).sqrt()
    };
    // A box at `range` in a direction 30 degrees right of the optical axis.
    let (ux, uz) = (0.5f64, 0.75f64.sqrt());
    let at = |range: f64| Box3::from_kitti(1.5, 1.6, 3.9, range * ux, 1.6, range * uz, 0.3);
    let gaussian = LabelNoise {
        gross_rate: 0.0,
        ..LabelNoise::KITTI
    };
    for range in [10.0f64, 50.0] {
        let b = at(range);
        let mut cols: [Vec<f64>; 5] = Default::default();
        for _ in 0..draws {
            let o = cu_sim::label::jitter(&b, &gaussian, &mut rng);
            let (dx, dz) = (o.x - b.x, o.z - b.z);
            cols[0].push(dx * ux + dz * uz);
            cols[1].push(-dx * uz + dz * ux);
            cols[2].push(o.l - b.l);
            cols[3].push(o.w - b.w);
            cols[4].push(cu_core::angle::wrap_angle(o.ry - b.ry));
        }
        let grow = 1.0 + gaussian.growth * range;
        let want = [
            ("along the line of sight", gaussian.radial * grow),
            ("across it", gaussian.lateral * grow),
            ("length", gaussian.length),
            ("width", gaussian.width),
            ("heading", gaussian.heading * grow),
        ];
        for (c, (what, w)) in cols.iter().zip(want) {
            let got = sd(c);
            assert!(
                (got / w - 1.0).abs() < 0.05,
                "{what} at {range} m: sd {got}, model {w}"
            );
        }
        assert!(sd(&cols[0]) > 1.4 * sd(&cols[1]));
    }
    let gross = LabelNoise {
        gross_rate: 0.2,
        ..LabelNoise::KITTI.scaled(0.0)
    };
    let gross = LabelNoise {
        gross_shift: 0.4,
        flip_share: 1.0 / 3.0,
        ..gross
    };
    let b = at(20.0);
    let (mut flips, mut shifts) = (0usize, 0usize);
    for _ in 0..draws {
        let o = cu_sim::label::jitter(&b, &gross, &mut rng);
        let d = (o.x - b.x).hypot(o.z - b.z);
        if cu_core::angle::wrap_angle(o.ry - b.ry).abs() > 3.0 {
            flips += 1;
            assert!(d < 1e-12);
        } else if d > 0.0 {
            shifts += 1;
            assert!((0.2 - 1e-9..=0.6 + 1e-9).contains(&d), "shift {d}");
        }
    }
    let rate = (flips + shifts) as f64 / draws as f64;
    assert!((rate - 0.2).abs() < 0.015, "gross rate {rate}");
    let share = flips as f64 / (flips + shifts) as f64;
    assert!((share - 1.0 / 3.0).abs() < 0.03, "flip share {share}");
}

#[test]
fn label_noise_parses_its_models_and_refuses_others() {
    assert_eq!(LabelNoise::parse("none").unwrap(), LabelNoise::default());
    assert!(LabelNoise::parse("none").unwrap().is_zero());
    assert_eq!(LabelNoise::parse("kitti").unwrap(), LabelNoise::KITTI);
    assert_eq!(
        LabelNoise::parse("KITTI:2").unwrap(),
        LabelNoise::KITTI.scaled(2.0)
    );
    assert!(LabelNoise::parse("kitti:0").unwrap().is_zero());
    for bad in ["gauss", "kitti:-1", "kitti:x", "kitti:inf", "0.2"] {
        let e = LabelNoise::parse(bad).unwrap_err();
        assert!(e.contains("label-noise"), "{bad}: {e}");
    }
}

#[test]
fn invalid_configurations_are_refused() {
    let mut cfg = small_config(Path::new("unused"));
    cfg.val_fraction = 1.5;
    assert!(matches!(cfg.validate(), Err(SimError::Config(_))));
    let mut cfg = small_config(Path::new("unused"));
    cfg.frames = 0;
    assert!(cfg.validate().is_err());
    let mut cfg = small_config(Path::new("unused"));
    cfg.labels.noise.radial = -1.0;
    assert!(cfg.validate().is_err());
    let mut cfg = small_config(Path::new("unused"));
    cfg.labels.noise.gross_rate = 1.5;
    assert!(cfg.validate().is_err());
    let mut cfg = small_config(Path::new("unused"));
    cfg.sensor.beams = 1;
    assert!(cfg.validate().is_err());
}

#[test]
fn dont_care_and_out_of_view_follow_the_rules() {
    let cfg = small_config(Path::new("unused"));
    let lc = &cfg.labels;
    let (mut labelled, mut dont_care, mut unseen) = (0, 0, 0);
    for f in frames() {
        for t in &f.truth {
            let far = t.box3.ground_range() > lc.max_range;
            let sparse = t.returns < lc.min_points || t.visible_rays == 0;
            match t.status {
                LabelStatus::Labelled(i) => {
                    assert!(
                        !far && !sparse && t.truncation <= lc.max_truncation,
                        "{t:?}"
                    );
                    assert_ne!(f.objects[i].kind, ObjectType::DontCare);
                    labelled += 1;
                }
                LabelStatus::DontCare(i) => {
                    assert_eq!(f.objects[i].kind, ObjectType::DontCare);
                    dont_care += 1;
                }
                LabelStatus::OutOfView => {
                    // Not in the image: either behind the camera or projecting outside it.
                    let calib = default_calib().unwrap();
                    assert!(cu_sim::label::image_box(&calib, &t.box3, KITTI_IMAGE_SIZE).is_none());
                    unseen += 1;
                }
            }
        }
        // Every line belongs to exactly one actor.
        let owned = f
            .truth
            .iter()
            .filter(|t| !matches!(t.status, LabelStatus::OutOfView))
            .count();
        assert_eq!(owned, f.objects.len());
    }
    assert!(
        labelled > 0 && unseen > 0,
        "{labelled} {dont_care} {unseen}"
    );
}

#[test]
fn frames_differ_by_index_and_seed() {
    let mut cfg = small_config(Path::new("unused"));
    let a = &frames()[0];
    assert_ne!(a.scan.points, frames()[1].scan.points);
    cfg.seed += 1;
    let b = generate_frame(&cfg, 0).unwrap();
    assert_ne!(a.scan.points, b.scan.points);
    cfg.seed -= 1;
    assert_eq!(a.scan.points, generate_frame(&cfg, 0).unwrap().scan.points);
}
