//! `cu-explain`: the rendering of `cu explain`, from the typed reports of
//! [`cu_eval::uncertainty`].
//!
//! - [`plots`]: the PNG figures (plotters, with an embedded font);
//! - [`markdown`]: the Markdown summary, `summary.md`;
//! - `rerun` (with the `rerun` feature): the `.rrd` recording, one step per frame;
//! - [`explain`]: the whole `cu explain` run: cu-eval's analysis, then every output;
//! - [`text`]: what `cu explain` prints of a finished run ([`text::Outcome`]).
//!
//! cu-eval computes and writes the data (`summary.json`, `detections.json`); this crate only
//! draws, so that evaluation builds without plotters or rerun.
#![cfg_attr(test, allow(clippy::float_cmp))]

pub mod colour;
pub mod error;
pub mod markdown;
pub mod plots;
#[cfg(feature = "rerun")]
pub mod rerun;
pub mod text;

pub use error::{RenderError, Result};

use cu_eval::uncertainty::input::FrameInput;
use cu_eval::uncertainty::stats::DetectionRecord;
use cu_eval::uncertainty::{Analysis, ExplainConfig, ExplainError, FrameVisitor, analyse};
use std::path::PathBuf;

/// The error of `--rrd` in a build without the `rerun` feature.
pub const NO_RERUN: &str = "--rrd: this cu was built without the rerun feature \
     (rebuild with `cargo build -p cu-cli --features rerun`, the default)";

/// Whether this build can write rerun recordings (the `rerun` feature).
pub const HAS_RERUN: bool = cfg!(feature = "rerun");

/// Refuses a recording request (`rrd` set) in a build without rerun (`has_rerun` false;
/// [`explain`] and the CLI pass [`HAS_RERUN`]) with [`NO_RERUN`], before anything runs.
///
/// ```
/// use cu_explain::{NO_RERUN, RenderError, check_rrd};
/// use std::path::Path;
///
/// assert!(check_rrd(None, false).is_ok());
/// assert!(check_rrd(Some(Path::new("run.rrd")), true).is_ok());
/// let e = check_rrd(Some(Path::new("run.rrd")), false);
/// assert!(matches!(e, Err(RenderError::Config(msg)) if msg == NO_RERUN));
/// ```
///
/// # Errors
/// [`RenderError::Config`] with [`NO_RERUN`].
pub fn check_rrd(rrd: Option<&std::path::Path>, has_rerun: bool) -> Result<()> {
    if rrd.is_some() && !has_rerun {
        return Err(RenderError::Config(NO_RERUN.to_string()));
    }
    Ok(())
}

/// The configuration of one `cu explain` run: the analysis and what is rendered beyond the
/// figures and `summary.md`.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderConfig {
    /// The analysis (its `out_dir` receives every output).
    pub analysis: ExplainConfig,
    /// Write a rerun recording (one step of the `frame` timeline per frame) here; needs the
    /// `rerun` feature ([`NO_RERUN`] otherwise).
    pub rrd: Option<PathBuf>,
}

/// What a run produced.
#[derive(Debug, Clone)]
pub struct ExplainOutput {
    /// The analysis (its summary is `summary.json`).
    pub analysis: Analysis,
    /// Every file written.
    pub files: Vec<PathBuf>,
}

/// The per-frame hook of the analysis: the progress callback and, with `--rrd`, the
/// recording.
struct Visitor<'a> {
    progress: &'a (dyn Fn() + Sync),
    #[cfg(feature = "rerun")]
    recording: Option<rerun::Recording>,
}

impl FrameVisitor for Visitor<'_> {
    type Error = RenderError;
    fn wants_points(&self) -> bool {
        #[cfg(feature = "rerun")]
        if self.recording.is_some() {
            // The recording shows every frame's scan, not only those with detections.
            return true;
        }
        false
    }
    fn frame(&self, _step: usize, _frame: &FrameInput, _records: &[DetectionRecord]) -> Result<()> {
        #[cfg(feature = "rerun")]
        if let Some(r) = &self.recording {
            r.frame(_step, _frame, _records)?;
        }
        (self.progress)();
        Ok(())
    }
}

/// Runs `cu explain`: the analysis of cu-eval over the split (`progress` once per frame),
/// then writes into `out_dir` `summary.json`, `detections.json`, `summary.md`, the five
/// figures and `samples/*.png`; with `rrd`, also the rerun recording there.
///
/// # Errors
/// `rrd` set in a build without the `rerun` feature ([`NO_RERUN`]), any error of
/// [`cu_eval::uncertainty::analyse`], or a failure to draw or write an output.
pub fn explain(cfg: &RenderConfig, progress: &(dyn Fn() + Sync)) -> Result<ExplainOutput> {
    check_rrd(cfg.rrd.as_deref(), HAS_RERUN)?;
    let a = &cfg.analysis;
    let visitor = Visitor {
        progress,
        #[cfg(feature = "rerun")]
        recording: cfg
            .rrd
            .as_deref()
            .map(|p| rerun::Recording::create(p, &a.classes, &a.root))
            .transpose()?,
    };
    let analysis = analyse(a, &visitor)?;
    let samples_dir = a.out_dir.join("samples");
    std::fs::create_dir_all(&samples_dir).map_err(|e| ExplainError::Io {
        op: "create directory",
        path: samples_dir.clone(),
        source: e,
    })?;
    let out = |name: &str| a.out_dir.join(name);
    let s = &analysis.summary;
    let fg = &s.figures;
    let mut files = Vec::new();
    plots::variance_vs_distance(&s.distance_bins, &out(&fg.variance_vs_distance))?;
    plots::variance_vs_iou(
        &analysis.records,
        &s.claims.variance_falls_with_iou.all,
        &out(&fg.variance_vs_iou),
    )?;
    plots::kld_ud_vs_distance(&analysis.records, &out(&fg.kld_ud_vs_distance))?;
    plots::kld_r_vs_kld_ud(&analysis.records, &out(&fg.kld_r_vs_kld_ud))?;
    plots::reliability(&s.recalibrated, &out(&fg.reliability))?;
    for f in [
        &fg.variance_vs_distance,
        &fg.variance_vs_iou,
        &fg.kld_ud_vs_distance,
        &fg.kld_r_vs_kld_ud,
        &fg.reliability,
    ] {
        files.push(out(f));
    }
    for (info, view) in s.samples.iter().zip(&analysis.sample_views) {
        plots::sample_view(view, &out(&info.file))?;
        files.push(out(&info.file));
    }
    files.extend(analysis.write_json(&a.out_dir)?);
    cu_core::kitti::write_atomic(&out("summary.md"), markdown::to_markdown(s).as_bytes())?;
    files.push(out("summary.md"));
    #[cfg(feature = "rerun")]
    if let Some(r) = visitor.recording {
        files.push(r.finish()?);
    }
    Ok(ExplainOutput { analysis, files })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    #[test]
    fn a_recording_is_refused_without_rerun_and_accepted_with_it() {
        let rrd = Path::new("x.rrd");
        let e = check_rrd(Some(rrd), false).unwrap_err();
        assert!(
            e.to_string().contains("built without the rerun feature"),
            "{e}"
        );
        assert!(check_rrd(Some(rrd), true).is_ok());
        assert!(check_rrd(None, false).is_ok());
    }

    #[test]
    fn explain_refuses_rrd_exactly_when_built_without_rerun() {
        // Without the feature, explain stops before reading anything; with it, the missing
        // split is the error, and the unfinished recording leaves no file.
        let dir = std::env::temp_dir().join(format!("cu-explain-norrd-{}", std::process::id()));
        let cfg = RenderConfig {
            analysis: ExplainConfig::new(
                dir.clone(),
                dir.join("val.txt"),
                dir.clone(),
                dir.join("out"),
            ),
            rrd: Some(dir.join("x.rrd")),
        };
        let e = explain(&cfg, &|| {}).unwrap_err().to_string();
        assert_eq!(
            e.contains("built without the rerun feature"),
            !HAS_RERUN,
            "{e}"
        );
        assert!(!dir.join("x.rrd").exists() && !dir.join("x.rrd.part").exists());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
