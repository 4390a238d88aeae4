//! Computes cu-infer's code identity (`src/code_identity.rs`) and passes it to the crate as
//! `CU_CODE_IDENTITY`.

#[allow(dead_code)]
#[path = "src/code_identity.rs"]
mod code_identity;

fn main() {
    let manifest =
        std::path::PathBuf::from(std::env::var_os("CARGO_MANIFEST_DIR").unwrap_or_default());
    let inputs = code_identity::inputs(&manifest);
    for p in &inputs {
        println!("cargo::rerun-if-changed={}", p.display());
    }
    let id = match code_identity::digest(&inputs) {
        Ok(d) => d.chars().take(16).collect(),
        Err(_) => format!("version-{}", env!("CARGO_PKG_VERSION")),
    };
    println!("cargo::rustc-env=CU_CODE_IDENTITY={id}");
}
