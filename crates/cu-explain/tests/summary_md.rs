//! `summary.md` as a reviewer sees it: the Markdown of a fixed summary (the shipped model on
//! the 15 real val frames, `tests/data/summary.json`, paths made relative) is a committed
//! insta snapshot, so any change of the rendering shows in the diff of
//! `tests/snapshots/summary_md.snap`. Review a change with `cargo insta review`
//! (or rerun with `INSTA_UPDATE=always` and read the diff).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use cu_eval::uncertainty::ExplainSummary;

#[test]
fn summary_md() {
    // The crate directory at run time (as cargo sets it to run a test), not at build time: a
    // target directory shared by two checkouts may hold a build made in the other one.
    let dir = std::path::PathBuf::from(std::env::var_os("CARGO_MANIFEST_DIR").unwrap());
    let path = dir.join("tests/data/summary.json");
    let s: ExplainSummary = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
    let mut settings = insta::Settings::clone_current();
    settings.set_snapshot_path(dir.join("tests/snapshots"));
    settings.set_prepend_module_to_snapshot(false);
    settings.bind(|| insta::assert_snapshot!("summary_md", cu_explain::markdown::to_markdown(&s)));
}
