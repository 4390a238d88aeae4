//! Every parser of cu-core on arbitrary input never panics: it parses or returns an error
//! that names the file. 10 000 cases per parser of arbitrary bytes, and 10 000 of
//! near-valid text built from KITTI-like tokens (numbers, NaN, inf, huge values, unicode,
//! BOM, CR, separators), so that the cases reach past the first check.
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use cu_core::Calib;
use cu_core::kitti::{implausible_size, parse_objects, parse_split, parse_velodyne};
use proptest::prelude::*;
use std::path::Path;

const CASES: u32 = 10_000;

fn config() -> ProptestConfig {
    ProptestConfig {
        cases: CASES,
        failure_persistence: None,
        ..ProptestConfig::default()
    }
}

/// A token of a KITTI-like line: often a valid number, sometimes a defect.
fn token() -> impl Strategy<Value = String> {
    prop_oneof![
        4 => (-100.0f64..100.0).prop_map(|v| format!("{v:.2}")),
        1 => Just("Car".to_string()),
        1 => Just("DontCare".to_string()),
        1 => prop::sample::select(vec![
            "NaN", "inf", "-inf", "1e308", "-1e308", "1e400", "0", "-0", "0x10", "", "P2:",
            "R0_rect:", "Tr_velo_to_cam:", "Cär", "🚗", "\u{feff}", "\r", "/", "..", "\\",
            "\u{0}", "-1", "3", "1.5e-320",
        ])
        .prop_map(str::to_string),
        1 => prop::sample::select(vec!["Pedestrian", "Cyclist", "ÄÖÜ", "車", "x:y", "#", "1e", "+-1"])
            .prop_map(str::to_string),
    ]
}

/// Near-valid text: lines of 0-20 tokens (a label line has 15 or 16 fields, a calib line 13).
fn near_valid() -> impl Strategy<Value = String> {
    prop::collection::vec(
        (
            prop::collection::vec(token(), 0..20),
            prop::sample::select(vec!["\n", "\r\n", " \n", "\n\n"]),
        ),
        0..12,
    )
    .prop_map(|lines| {
        lines
            .into_iter()
            .map(|(t, end)| t.join(" ") + end)
            .collect()
    })
}

fn bytes() -> impl Strategy<Value = Vec<u8>> {
    prop::collection::vec(any::<u8>(), 0..600)
}

/// An error of a parser must name the file it was given.
fn names_file<T, E: std::fmt::Display>(r: Result<T, E>, file: &str) -> Result<(), TestCaseError> {
    if let Err(e) = r {
        let msg = e.to_string();
        prop_assert!(msg.contains(file), "error without the file: {msg}");
    }
    Ok(())
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn labels_and_results_never_panic(b in bytes(), t in near_valid()) {
        for text in [String::from_utf8_lossy(&b).into_owned(), t] {
            let r = parse_objects(&text, Path::new("label_2/000001.txt"));
            if let Ok(objs) = &r {
                for o in objs {
                    let _ = implausible_size(o);
                    let _ = o.to_line();
                }
            }
            names_file(r, "label_2/000001.txt")?;
        }
    }

    #[test]
    fn calibs_never_panic(b in bytes(), t in near_valid()) {
        for text in [String::from_utf8_lossy(&b).into_owned(), t] {
            names_file(Calib::parse(&text, Path::new("calib/000001.txt")), "calib/000001.txt")?;
        }
    }

    #[test]
    fn splits_never_panic(b in bytes(), t in near_valid()) {
        for text in [String::from_utf8_lossy(&b).into_owned(), t] {
            let r = parse_split(&text, Path::new("ImageSets/val.txt"));
            if let Ok(ids) = &r {
                for id in ids {
                    prop_assert!(!id.contains('/') && !id.contains('\\') && id != ".." && !id.is_empty());
                }
            }
            names_file(r, "ImageSets/val.txt")?;
        }
    }

    #[test]
    fn velodyne_scans_never_panic(b in prop::collection::vec(any::<u8>(), 0..2000)) {
        let r = parse_velodyne(&b, Path::new("velodyne/000001.bin"));
        if let Ok(pts) = &r {
            prop_assert_eq!(pts.len() * 16, b.len());
            prop_assert!(pts.iter().flatten().all(|v| v.is_finite()));
        }
        names_file(r, "velodyne/000001.bin")?;
    }
}
