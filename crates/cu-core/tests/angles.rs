//! The angle convention is the Python side's bit for bit: `models/testdata/angles.json`
//! (made by `python -m cumodels.testvectors --angles`, checked by models/tests too) holds
//! inputs and `wrap_angle` results as IEEE bit patterns in float64 and float32.

use cu_core::angle::wrap_angle;
use std::path::Path;

#[test]
fn wrap_angle_matches_the_python_vectors_bit_for_bit() {
    let path = Path::new(&std::env::var_os("CARGO_MANIFEST_DIR").unwrap())
        .join("../../models/testdata/angles.json");
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    let f64s = v["f64"].as_array().unwrap();
    let f32s = v["f32"].as_array().unwrap();
    assert!(f64s.len() >= 50 && f32s.len() == f64s.len());
    let mut bad = Vec::new();
    for pair in f64s {
        let (x, y) = (pair[0].as_u64().unwrap(), pair[1].as_u64().unwrap());
        let got = wrap_angle(f64::from_bits(x));
        if got.to_bits() != y {
            bad.push(format!(
                "f64 {} -> {got}, Python {}",
                f64::from_bits(x),
                f64::from_bits(y)
            ));
        }
    }
    for pair in f32s {
        let x = u32::try_from(pair[0].as_u64().unwrap()).unwrap();
        let y = u32::try_from(pair[1].as_u64().unwrap()).unwrap();
        let got = wrap_angle(f32::from_bits(x));
        if got.to_bits() != y {
            bad.push(format!(
                "f32 {} -> {got}, Python {}",
                f32::from_bits(x),
                f32::from_bits(y)
            ));
        }
    }
    assert!(bad.is_empty(), "{bad:#?}");
}
