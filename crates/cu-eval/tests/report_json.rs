//! The JSON form of [`EvalReport`] (`cu eval --json`) reads back equal: serialise ->
//! deserialise gives the same AP values bit for bit, the same counts, and the same JSON
//! text again; on arbitrary reports (proptest) and on the report of the devkit fixture.
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use cu_eval::kitti_ap::Class;
use cu_eval::{ApValues, EvalReport, LooseAp, evaluate, load_frames};
use proptest::prelude::*;
use std::collections::BTreeMap;
use std::path::Path;

/// Any finite `f64` (every sign and exponent, subnormals and zeros), or an AP-like percentage.
fn value() -> impl Strategy<Value = f64> {
    prop_oneof![
        prop::num::f64::NORMAL | prop::num::f64::SUBNORMAL | prop::num::f64::ZERO,
        0.0..=100.0f64,
    ]
}

fn ap_values() -> impl Strategy<Value = ApValues> {
    (
        prop::array::uniform3(value()),
        prop::array::uniform3(value()),
    )
        .prop_map(|(r11, r40)| ApValues { r11, r40 })
}

fn ap_map() -> impl Strategy<Value = BTreeMap<String, BTreeMap<String, ApValues>>> {
    let class = prop::sample::select(vec!["Car", "Pedestrian", "Cyclist"]);
    let metric = prop::sample::select(vec!["bbox", "bev", "3d", "aos"]);
    prop::collection::btree_map(
        class.prop_map(str::to_string),
        prop::collection::btree_map(metric.prop_map(str::to_string), ap_values(), 0..4),
        0..3,
    )
}

/// `--loose`'s block: every class of `ap` at its looser overlaps.
fn loose() -> impl Strategy<Value = Option<LooseAp>> {
    prop::option::of(ap_map().prop_map(|ap| {
        LooseAp {
            min_overlap: ap
                .keys()
                .map(|c| {
                    let class = Class::parse_list(std::slice::from_ref(c)).unwrap()[0];
                    (c.clone(), class.loose_overlaps())
                })
                .collect(),
            ap,
        }
    }))
}

fn report() -> impl Strategy<Value = EvalReport> {
    let class = prop::sample::select(vec!["Car", "Pedestrian", "Cyclist"]);
    let metric = prop::sample::select(vec!["bbox", "bev", "3d", "aos"]);
    (
        prop::collection::btree_map(
            class.clone().prop_map(str::to_string),
            prop::collection::btree_map(metric.prop_map(str::to_string), ap_values(), 0..4),
            0..3,
        ),
        any::<usize>(),
        prop::collection::btree_map(
            class.clone().prop_map(str::to_string),
            prop::array::uniform3(any::<usize>()),
            0..3,
        ),
        prop::collection::btree_map(class.prop_map(str::to_string), any::<usize>(), 0..3),
        loose(),
    )
        .prop_map(|(ap, frames, gt, detections, loose)| EvalReport {
            ap,
            frames,
            gt,
            detections,
            loose,
            classes: Vec::new(),
            curves: Vec::new(),
        })
}

fn bits(v: &BTreeMap<String, BTreeMap<String, ApValues>>) -> Vec<(String, String, [u64; 6])> {
    v.iter()
        .flat_map(|(c, m)| {
            m.iter().map(move |(name, a)| {
                let b = |x: f64| x.to_bits();
                (
                    c.clone(),
                    name.clone(),
                    [
                        b(a.r11[0]),
                        b(a.r11[1]),
                        b(a.r11[2]),
                        b(a.r40[0]),
                        b(a.r40[1]),
                        b(a.r40[2]),
                    ],
                )
            })
        })
        .collect()
}

/// Serialises `r` as `cu eval --json` does, reads it back and checks every field.
fn round_trip(r: &EvalReport) -> Result<(), TestCaseError> {
    let json = serde_json::to_string_pretty(r).unwrap();
    let back: EvalReport = serde_json::from_str(&json).unwrap();
    prop_assert_eq!(bits(&back.ap), bits(&r.ap), "{}", json);
    prop_assert_eq!(back.frames, r.frames);
    prop_assert_eq!(&back.gt, &r.gt);
    prop_assert_eq!(&back.detections, &r.detections);
    prop_assert_eq!(back.loose.is_some(), r.loose.is_some());
    if let (Some(b), Some(a)) = (&back.loose, &r.loose) {
        prop_assert_eq!(bits(&b.ap), bits(&a.ap), "{}", json);
        prop_assert_eq!(&b.min_overlap, &a.min_overlap);
    }
    prop_assert_eq!(serde_json::to_string_pretty(&back).unwrap(), json);
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 2_000, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn any_report_reads_back_equal(r in report()) {
        round_trip(&r)?;
    }
}

#[test]
fn the_fixture_report_reads_back_equal() {
    let root =
        Path::new(&std::env::var_os("CARGO_MANIFEST_DIR").unwrap()).join("tests/data/eval_fixture");
    let (_, frames) = load_frames(
        &root,
        &cu_core::KittiRoot::new(&root).split_list("val"),
        &root.join("pred"),
        &|| {},
    )
    .unwrap();
    let mut r = evaluate(&frames, &Class::ALL);
    assert_eq!(r.ap.len(), 3);
    round_trip(&r).unwrap();
    r.add_loose(&frames);
    assert_eq!(r.loose.as_ref().unwrap().ap.len(), 3);
    round_trip(&r).unwrap();
}
