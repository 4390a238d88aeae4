//! The bootstrap's fast per-resample AP against the brute force: `evaluate` on the frame
//! list in which every frame is repeated as often as the resample drew it (its unit), on the
//! devkit fixture and on random small frame sets; seeding, thread-count independence, group
//! resampling and the comparison of two prediction sets.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::float_cmp,
    missing_docs
)]

use cu_core::kitti::Object;
use cu_eval::bootstrap::{
    BootstrapConfig, PredSet, Prepared, Units, bootstrap, compare, resample_counts,
};
use cu_eval::kitti_ap::Class;
use cu_eval::{ApValues, FrameData, evaluate, load_frames};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::BTreeMap;
use std::path::Path;

fn fixture() -> (Vec<String>, Vec<FrameData>) {
    let root =
        Path::new(&std::env::var_os("CARGO_MANIFEST_DIR").unwrap()).join("tests/data/eval_fixture");
    load_frames(
        &root,
        &root.join("ImageSets/val.txt"),
        &root.join("pred"),
        &|| {},
    )
    .unwrap()
}

/// The frame list of a resample: frame k repeated `units.frame_counts(counts)[k]` times.
fn duplicated(frames: &[FrameData], units: &Units, counts: &[u32]) -> Vec<FrameData> {
    frames
        .iter()
        .zip(units.frame_counts(counts))
        .flat_map(|(f, c)| std::iter::repeat_n(f.clone(), c as usize))
        .collect()
}

/// Every AP equal: bit for bit, AOS (floats summed in another order) to 1e-9.
fn assert_same(got: &BTreeMap<String, BTreeMap<String, ApValues>>, frames: &[FrameData]) {
    let want = evaluate(frames, &Class::ALL).ap;
    assert_eq!(
        got.keys().collect::<Vec<_>>(),
        want.keys().collect::<Vec<_>>()
    );
    for (class, per) in &want {
        assert_eq!(
            got[class].keys().collect::<Vec<_>>(),
            per.keys().collect::<Vec<_>>(),
            "{class}"
        );
        for (metric, w) in per {
            let g = &got[class][metric];
            for (gv, wv) in [(g.r11, w.r11), (g.r40, w.r40)] {
                for d in 0..3 {
                    if metric == "aos" {
                        assert!(
                            (gv[d] - wv[d]).abs() < 1e-9,
                            "{class} {metric} {d}: {} vs {}",
                            gv[d],
                            wv[d]
                        );
                    } else {
                        assert_eq!(gv[d].to_bits(), wv[d].to_bits(), "{class} {metric} {d}");
                    }
                }
            }
        }
    }
}

#[test]
fn resampled_ap_equals_evaluate_on_the_duplicated_fixture() {
    let (_, frames) = fixture();
    let units = Units::frames(frames.len());
    let prep = Prepared::new(&frames, &Class::ALL, &units).unwrap();
    assert!(prep.has_aos());
    // The frames as they are.
    let ones = vec![1; frames.len()];
    assert_same(&prep.ap_for_counts(&ones).unwrap(), &frames);
    // Bootstrap resamples, and large multiplicities with many frames left out.
    let mut cases: Vec<Vec<u32>> = (0..4).map(|b| resample_counts(200, 11, b)).collect();
    cases.push((0..200).map(|k| (k % 5) as u32).collect());
    cases.push((0..200).map(|k| u32::from(k % 7 == 0) * 9).collect());
    for counts in &cases {
        assert_same(
            &prep.ap_for_counts(counts).unwrap(),
            &duplicated(&frames, &units, counts),
        );
    }
    assert!(prep.ap_for_counts(&[1, 2]).is_err());
}

/// A KITTI line; `score` makes it a detection.
fn line(kind: &str, v: [f64; 14], score: Option<f64>) -> Object {
    let mut s = kind.to_string();
    for x in v {
        s.push_str(&format!(" {x:.2}"));
    }
    if let Some(p) = score {
        s.push_str(&format!(" {p:.2}"));
    }
    Object::parse_line(&s, Path::new("t"), 1).unwrap()
}

/// A random small frame: a few objects of every kind close together (so that detections
/// overlap several of them), detections that copy them with jitter, pure false positives,
/// tied scores, small boxes around the height limits and DontCare regions.
fn random_frame(rng: &mut ChaCha8Rng) -> FrameData {
    const KINDS: [&str; 7] = [
        "Car",
        "Van",
        "Pedestrian",
        "Person_sitting",
        "Cyclist",
        "Truck",
        "DontCare",
    ];
    let n_gt = rng.random_range(0..6);
    let mut gt = Vec::new();
    let mut boxes = Vec::new();
    for _ in 0..n_gt {
        let kind = KINDS[rng.random_range(0..KINDS.len())];
        let x1 = rng.random_range(0.0..400.0);
        let y1 = rng.random_range(100.0..200.0);
        let hpx = [24.0, 25.0, 30.0, 40.0, 41.0, 60.0][rng.random_range(0..6)];
        let wpx = rng.random_range(20.0..90.0);
        let (h, w, l) = (
            rng.random_range(1.4..1.8),
            rng.random_range(0.6..1.9),
            rng.random_range(0.8..4.5),
        );
        let (x, y, z) = (
            rng.random_range(-3.0..3.0),
            rng.random_range(1.5..1.8),
            rng.random_range(8.0..14.0),
        );
        let ry = rng.random_range(-3.1..3.1);
        let v = [
            [0.0, 0.1, 0.2, 0.4][rng.random_range(0..4)],
            f64::from(rng.random_range(0..4)),
            rng.random_range(-3.1..3.1),
            x1,
            y1,
            x1 + wpx,
            y1 + hpx,
            h,
            w,
            l,
            x,
            y,
            z,
            ry,
        ];
        gt.push(line(kind, v, None));
        boxes.push(v);
    }
    let mut det = Vec::new();
    let n_det = rng.random_range(0..8);
    for _ in 0..n_det {
        let kind = ["Car", "Pedestrian", "Cyclist"][rng.random_range(0..3)];
        let score = Some(f64::from(rng.random_range(1..6)) / 10.0);
        let mut v = if !boxes.is_empty() && rng.random_bool(0.7) {
            boxes[rng.random_range(0..boxes.len())]
        } else {
            let x1 = rng.random_range(0.0..400.0);
            [
                0.0,
                0.0,
                0.0,
                x1,
                150.0,
                x1 + 50.0,
                rng.random_range(170.0..200.0),
                1.5,
                1.6,
                3.9,
                rng.random_range(-3.0..3.0),
                1.6,
                rng.random_range(8.0..14.0),
                0.0,
            ]
        };
        v[0] = -1.0;
        v[1] = -1.0;
        if rng.random_bool(0.6) {
            let j = rng.random_range(0.0..0.15);
            for k in [3, 4, 5, 6] {
                v[k] += rng.random_range(-6.0..6.0);
            }
            v[10] += j;
            v[12] -= j;
            v[13] += rng.random_range(-0.2..0.2);
            v[2] = v[13] + rng.random_range(-0.5..0.5);
        }
        if v[6] <= v[4] {
            v[6] = v[4] + 1.0;
        }
        det.push(line(kind, v, score));
    }
    FrameData { gt, det }
}

#[test]
fn random_small_frame_sets_match_the_brute_force() {
    let mut rng = ChaCha8Rng::seed_from_u64(25);
    let mut nonzero = 0;
    for case in 0..60 {
        let n = rng.random_range(1..10);
        let frames: Vec<FrameData> = (0..n).map(|_| random_frame(&mut rng)).collect();
        let units = if case % 3 == 2 {
            // Groups of consecutive frames.
            let ids: Vec<String> = (0..n).map(|k| format!("{k:06}")).collect();
            let text: String = (0..n).map(|k| format!("{k:06} g{}\n", k / 3)).collect();
            Units::parse_groups(&text, Path::new("groups.txt"), &ids).unwrap()
        } else {
            Units::frames(n)
        };
        let prep = Prepared::new(&frames, &Class::ALL, &units).unwrap();
        if evaluate(&frames, &Class::ALL).ap["Car"]["3d"].r11[2] > 0.0 {
            nonzero += 1;
        }
        for b in 0..6 {
            let counts: Vec<u32> = if b < 4 {
                resample_counts(units.len(), case, b)
            } else {
                (0..units.len()).map(|_| rng.random_range(0..5)).collect()
            };
            assert_same(
                &prep.ap_for_counts(&counts).unwrap(),
                &duplicated(&frames, &units, &counts),
            );
        }
    }
    // The cases are not trivial: many find cars.
    assert!(nonzero >= 15, "{nonzero}");
}

#[test]
fn group_resamples_move_a_group_s_frames_together() {
    let (ids, frames) = fixture();
    // 20 "drives" of 10 consecutive frames, listed out of order with a comment.
    let mut text = String::from("# frame drive\n");
    for (k, id) in ids.iter().enumerate().rev() {
        text.push_str(&format!("{id} drive_{:02}\n", k / 10));
    }
    let units = Units::parse_groups(&text, Path::new("drives.txt"), &ids).unwrap();
    assert_eq!(units.len(), 20);
    let prep = Prepared::new(&frames, &Class::ALL, &units).unwrap();
    for b in 0..3 {
        let counts = resample_counts(20, 3, b);
        let per_frame = units.frame_counts(&counts);
        for k in 0..200 {
            assert_eq!(per_frame[k], per_frame[k - k % 10], "frame {k}");
        }
        assert_eq!(per_frame.iter().sum::<u32>(), 200);
        assert_same(
            &prep.ap_for_counts(&counts).unwrap(),
            &duplicated(&frames, &units, &counts),
        );
    }
}

#[test]
fn intervals_are_seeded_and_independent_of_the_thread_count() {
    let (_, frames) = fixture();
    let units = Units::frames(frames.len());
    let run = |threads: usize, seed: u64| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        let cfg = BootstrapConfig {
            resamples: 40,
            seed,
        };
        let r = pool.install(|| bootstrap(&frames, &Class::ALL, &units, &cfg).unwrap());
        serde_json::to_value(&r).unwrap()
    };
    let one = run(1, 0);
    assert_eq!(one, run(3, 0));
    assert_ne!(one["interval"], run(2, 1)["interval"]);
    // The "ap" keys are the plain report's, untouched; intervals beside them.
    let plain = serde_json::to_value(evaluate(&frames, &Class::ALL)).unwrap();
    for key in ["ap", "frames", "gt", "detections"] {
        assert_eq!(one[key], plain[key], "{key}");
    }
    assert_eq!(one["bootstrap"]["resamples"], 40);
    assert_eq!(one["bootstrap"]["unit"], "frame");
    for class in ["Car", "Pedestrian", "Cyclist"] {
        for metric in ["bbox", "bev", "3d", "aos"] {
            for method in ["R11", "R40"] {
                for d in 0..3 {
                    let iv = &one["interval"][class][metric][method][d];
                    let (lo, hi) = (iv[0].as_f64().unwrap(), iv[1].as_f64().unwrap());
                    assert!((0.0..=hi).contains(&lo) && hi <= 100.0, "{class} {metric}");
                }
            }
        }
    }
    let cfg = BootstrapConfig {
        resamples: 0,
        seed: 0,
    };
    assert!(bootstrap(&frames, &Class::ALL, &units, &cfg).is_err());
}

#[test]
fn a_set_compared_with_itself_differs_by_nothing() {
    let (ids, frames) = fixture();
    let units = Units::frames(frames.len());
    let cfg = BootstrapConfig {
        resamples: 20,
        seed: 4,
    };
    let set = PredSet::new("a", &frames);
    let c = compare(&ids, set, set, &Class::ALL, &units, Some(&cfg)).unwrap();
    for per in c.difference.values() {
        for d in per.values() {
            for x in d.r11.iter().chain(&d.r40) {
                assert_eq!(
                    (x.diff, x.interval, x.b_better),
                    (0.0, Some([0.0, 0.0]), Some(0.0))
                );
            }
        }
    }
    for per in c.found.values() {
        for fd in per.values() {
            for x in fd {
                assert_eq!((x.a_only, x.b_only), (0, 0));
            }
        }
    }
    // Without a bootstrap: point differences only.
    let c = compare(&ids, set, set, &Class::ALL, &units, None).unwrap();
    assert!(c.bootstrap.is_none() && c.difference["Car"]["3d"].r40[1].interval.is_none());
}

#[test]
fn dropping_detections_loses_exactly_their_frames_boxes() {
    let (ids, frames) = fixture();
    let mut fewer = frames.clone();
    for f in &mut fewer[..50] {
        f.det.clear();
    }
    let units = Units::frames(frames.len());
    let cfg = BootstrapConfig {
        resamples: 30,
        seed: 0,
    };
    let (a, b) = (PredSet::new("all", &frames), PredSet::new("fewer", &fewer));
    let c = compare(&ids, a, b, &Class::ALL, &units, Some(&cfg)).unwrap();
    let car = &c.found["Car"]["3d"][1];
    assert!(car.a_only > 0 && car.b_only == 0, "{car:?}");
    assert_eq!(car.a_only, car.a_only_gt.len());
    assert!(
        car.a_only_gt
            .iter()
            .all(|g| g.frame.as_str() < ids[50].as_str())
    );
    // The first pass of a frame depends on that frame only: the other frames' boxes are
    // found by both.
    let swapped = compare(&ids, b, a, &Class::ALL, &units, Some(&cfg)).unwrap();
    let back = &swapped.found["Car"]["3d"][1];
    assert_eq!(
        (back.b_only, back.a_only, back.both),
        (car.a_only, 0, car.both)
    );
    // B - A is the negative of A - B, resample by resample.
    let (d, e) = (
        c.difference["Car"]["3d"].r40[1],
        swapped.difference["Car"]["3d"].r40[1],
    );
    assert_eq!(d.diff, -e.diff);
    let ([lo, hi], [elo, ehi]) = (d.interval.unwrap(), e.interval.unwrap());
    assert!((lo + ehi).abs() < 1e-9 && (hi + elo).abs() < 1e-9);
    assert!(d.b_better.unwrap() + e.b_better.unwrap() <= 1.0);
    // The printed table names both sets and has the moderate R40 lines.
    let text = c.to_string();
    assert!(
        text.contains("A: all") && text.contains("B: fewer"),
        "{text}"
    );
    assert!(text.contains("Car R40 moderate"), "{text}");
    let json = serde_json::to_value(&c).unwrap();
    assert!(json["found"]["Car"]["bev"][1]["a_only_gt"][0]["frame"].is_string());
    assert_eq!(json["b"]["frames"], 200);
    let mut other = frames.clone();
    other[3].gt.pop();
    let o = PredSet::new("o", &other);
    assert!(compare(&ids, a, o, &Class::ALL, &units, None).is_err());
}
