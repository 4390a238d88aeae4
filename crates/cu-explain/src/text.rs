//! The text `cu explain` prints when a run is done ([`Outcome`]): what was analysed and
//! written, the paper's three claims (with their bootstrap intervals when asked for), and
//! where `summary.md` and the rerun recording are.

use crate::{ExplainOutput, RenderConfig};
use std::fmt;

/// A finished run as `cu explain` prints it on stdout (its `Display`, one line each).
///
/// ```
/// use cu_eval::uncertainty::{Analysis, ExplainConfig, ExplainSummary};
/// use cu_explain::text::Outcome;
/// use cu_explain::{ExplainOutput, RenderConfig};
///
/// // The summary of the shipped model on the 15 real val frames of the test data.
/// let json = include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/summary.json"));
/// let summary: ExplainSummary = serde_json::from_str(json)?;
/// let cfg = RenderConfig {
///     analysis: ExplainConfig::new("kitti".into(), "val.txt".into(), "dets".into(), "out".into()),
///     rrd: None,
/// };
/// let out = ExplainOutput {
///     analysis: Analysis { summary, records: vec![], sample_views: vec![] },
///     files: vec!["out/summary.md".into(), "out/summary.json".into()],
/// };
/// let text = Outcome { cfg: &cfg, out: &out }.to_string();
/// let lines: Vec<&str> = text.lines().collect();
/// assert_eq!(
///     lines[0],
///     "analysed 37 detections (18 matched, 37 with points) in 15 of 15 frames; wrote 2 files to out"
/// );
/// assert!(lines[1].starts_with("variance grows with distance beyond 10 m: holds"));
/// assert_eq!(lines.last(), Some(&"summary: out/summary.md"));
/// # Ok::<(), serde_json::Error>(())
/// ```
#[derive(Debug, Clone, Copy)]
pub struct Outcome<'a> {
    /// What was run.
    pub cfg: &'a RenderConfig,
    /// What it gave.
    pub out: &'a ExplainOutput,
}

fn claim(h: Option<bool>) -> &'static str {
    match h {
        Some(true) => "holds",
        Some(false) => "does not hold",
        None => "not testable",
    }
}

fn value(v: Option<f64>, digits: usize) -> String {
    v.map_or_else(|| "-".to_string(), |x| format!("{x:.digits$}"))
}

impl fmt::Display for Outcome<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let s = &self.out.analysis.summary;
        let out_dir = &self.cfg.analysis.out_dir;
        writeln!(
            f,
            "analysed {} detections ({} matched, {} with points) in {} of {} frames; wrote {} \
             files to {}",
            s.detections,
            s.matched,
            s.with_points,
            s.frames_with_sidecar,
            s.frames,
            self.out.files.len(),
            out_dir.display()
        )?;
        let c = &s.claims;
        writeln!(
            f,
            "variance grows with distance beyond 10 m: {}; total variance falls with IoU: {} \
             (r = {}); confident corners on the dense side: {}",
            claim(c.variance_grows_with_distance.holds),
            claim(c.variance_falls_with_iou.holds),
            value(c.variance_falls_with_iou.all.r, 3),
            claim(c.confident_corners_on_dense_side.holds)
        )?;
        if let Some(ci) = &s.claims_interval {
            for (name, c) in ci.named() {
                writeln!(
                    f,
                    "  {name}: {} ({} {} resamples: {})",
                    c.verdict.as_str(),
                    ci.bootstrap.resamples,
                    ci.bootstrap.unit,
                    c.stats_text()
                )?;
            }
        }
        if let Some(ci) = &s.recalibrated_interval {
            let ece: Vec<String> = ci
                .quantities
                .iter()
                .filter_map(|q| {
                    let v = &q.calibrated_ece;
                    v.value.map(|x| {
                        format!(
                            "{} {x:.3} [{:.3}, {:.3}]",
                            q.name, v.interval[0], v.interval[1]
                        )
                    })
                })
                .collect();
            if !ece.is_empty() {
                writeln!(
                    f,
                    "  calibrated ECE at 3D IoU >= {} ({} {} resamples): {}",
                    ci.min_iou,
                    ci.bootstrap.resamples,
                    ci.bootstrap.unit,
                    ece.join("; ")
                )?;
            }
        }
        writeln!(f, "summary: {}", out_dir.join("summary.md").display())?;
        if let Some(rrd) = &self.cfg.rrd {
            writeln!(
                f,
                "rerun recording: {} ({} frames; open with `rerun {}`)",
                rrd.display(),
                s.frames,
                rrd.display()
            )?;
        }
        Ok(())
    }
}
