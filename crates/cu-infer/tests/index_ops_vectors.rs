//! The Rust index operations against the shared test vectors of `models/`
//! (`models/testdata/index_ops.json`, made by `python -m cumodels.testvectors`), which the
//! Python reference is tested against too.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::float_cmp,
    missing_docs
)]

use cu_infer::index_ops::{
    P3, ball_query, fps, roi_pool, subsample_points, subsample_points_range, three_nn,
};
use serde_json::Value;
use std::path::Path;

fn pts(v: &Value) -> Vec<P3> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|p| {
            let a = p.as_array().unwrap();
            [0, 1, 2].map(|k| a[k].as_f64().unwrap() as f32)
        })
        .collect()
}

fn ints(v: &Value) -> Vec<i64> {
    let mut out = Vec::new();
    fn walk(v: &Value, out: &mut Vec<i64>) {
        match v {
            Value::Array(a) => a.iter().for_each(|x| walk(x, out)),
            x => out.push(x.as_i64().unwrap()),
        }
    }
    walk(v, &mut out);
    out
}

#[test]
fn index_ops_match_the_shared_vectors() {
    let path = Path::new(&std::env::var_os("CARGO_MANIFEST_DIR").unwrap())
        .join("../../models/testdata/index_ops.json");
    let doc: Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    let mut n = 0;
    for case in doc["cases"].as_array().unwrap() {
        let name = format!("{} {}", case["op"], case["name"]);
        match case["op"].as_str().unwrap() {
            "fps" => {
                let got = fps(&pts(&case["xyz"]), case["m"].as_u64().unwrap() as usize);
                assert_eq!(got, ints(&case["expected"]), "{name}");
            }
            "ball_query" => {
                let got = ball_query(
                    &pts(&case["xyz"]),
                    &pts(&case["centers"]),
                    case["radius"].as_f64().unwrap(),
                    case["nsample"].as_u64().unwrap() as usize,
                );
                assert_eq!(got, ints(&case["expected"]), "{name}");
            }
            "three_nn" => {
                let (idx, w) = three_nn(&pts(&case["unknown"]), &pts(&case["known"])).unwrap();
                let flat: Vec<i64> = idx.iter().flatten().copied().collect();
                assert_eq!(flat, ints(&case["expected_idx"]), "{name}");
                let atol = case["weight_atol"].as_f64().unwrap();
                let want: Vec<f64> = case["expected_weight"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .flat_map(|r| r.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()))
                    .collect();
                for (g, w) in w.iter().flatten().zip(&want) {
                    assert!((*g as f64 - w).abs() <= atol, "{name}: {g} vs {w}");
                }
            }
            "roi_pool" => {
                let b: Vec<f64> = case["box"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|x| x.as_f64().unwrap())
                    .collect();
                let (idx, empty) = roi_pool(
                    &pts(&case["xyz"]),
                    &b.try_into().unwrap(),
                    case["extra_width"].as_f64().unwrap(),
                    case["num_points"].as_u64().unwrap() as usize,
                );
                assert_eq!(idx, ints(&case["expected"]), "{name}");
                assert_eq!(empty, case["expected_empty"].as_bool().unwrap(), "{name}");
            }
            "subsample_points" => {
                let got = subsample_points(
                    case["n_in"].as_u64().unwrap() as usize,
                    case["n"].as_u64().unwrap() as usize,
                );
                assert_eq!(got, ints(&case["expected"]), "{name}");
            }
            "subsample_points_range" => {
                let depth: Vec<f64> = case["depth"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|x| x.as_f64().unwrap())
                    .collect();
                let got = subsample_points_range(
                    &depth,
                    case["n"].as_u64().unwrap() as usize,
                    case["keep_beyond"].as_f64().unwrap(),
                );
                assert_eq!(got, ints(&case["expected"]), "{name}");
            }
            other => panic!("unknown op {other} in {}", path.display()),
        }
        n += 1;
    }
    assert!(n >= 10, "only {n} cases");
}
