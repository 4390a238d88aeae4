//! Conventions of the sources that a reviewer would otherwise check by hand.

use cu_tests::{files_under, workspace};
use std::path::Path;

/// The test code's lines that read `CARGO_MANIFEST_DIR` at compile time (`env!`): a target
/// directory shared by two checkouts (`$HOME/.cache/cu/target`) can hold a test binary built
/// in the other one, which then reads the other checkout's files (ARCHITECTURE.md, "Tests find
/// the repository at run time"). Test code: files under a `tests/` directory, and what follows
/// `#[cfg(test)]` in a source file. Doc comments (doctests' `include_str!`) are compiled
/// where they run.
fn compile_time_manifest_dirs(root: &Path) -> Vec<String> {
    let mut bad = Vec::new();
    let files = [
        files_under(&root.join("crates")),
        files_under(&root.join("tests")),
    ]
    .concat();
    for f in files
        .iter()
        .filter(|f| f.extension().is_some_and(|x| x == "rs"))
    {
        let text = std::fs::read_to_string(f).unwrap();
        let rel = f.strip_prefix(root).unwrap_or(f);
        let in_tests_dir = rel.components().any(|c| c.as_os_str() == "tests");
        let mut in_test = in_tests_dir;
        for (n, line) in text.lines().enumerate() {
            in_test |= line.trim_start().starts_with("#[cfg(test)]");
            let t = line.trim_start();
            if in_test && !t.starts_with("//") && line.contains("env!(\"CARGO_MANIFEST_DIR\")") {
                bad.push(format!("{}:{}", rel.display(), n + 1));
            }
        }
    }
    bad
}

#[test]
fn tests_find_the_repository_at_run_time() {
    let bad = compile_time_manifest_dirs(&workspace());
    assert!(
        bad.is_empty(),
        "use std::env::var_os(\"CARGO_MANIFEST_DIR\") in tests, not env!: {bad:?}"
    );
}

#[test]
fn the_check_sees_a_compile_time_manifest_dir() {
    let dir = cu_tests::TempDir::new("conventions");
    let src = dir.path().join("crates/x/src");
    std::fs::create_dir_all(&src).unwrap();
    let lib = "/// include_str!(concat!(env!(\"CARGO_MANIFEST_DIR\"), \"/a\"));\n\
               pub fn f() -> &'static str { env!(\"CARGO_MANIFEST_DIR\") }\n\
               #[cfg(test)]\nmod tests {\n    const D: &str = env!(\"CARGO_MANIFEST_DIR\");\n}\n";
    std::fs::write(src.join("lib.rs"), lib).unwrap();
    std::fs::create_dir_all(dir.path().join("crates/x/tests")).unwrap();
    std::fs::write(
        dir.path().join("crates/x/tests/t.rs"),
        "fn r() -> std::path::PathBuf { env!(\"CARGO_MANIFEST_DIR\").into() }\n",
    )
    .unwrap();
    let mut bad = compile_time_manifest_dirs(dir.path());
    bad.sort();
    assert_eq!(bad, ["crates/x/src/lib.rs:5", "crates/x/tests/t.rs:1"]);
}
