//! The text `cu explain` prints when a run is done ([`Outcome`]): what was analysed and
//! written, the paper's three claims (with their bootstrap intervals when asked for), and
//! where `summary.md` and the rerun recording are.

use crate::{ExplainOutput, RenderConfig};
use std::fmt;

/// A finished run as `cu explain` prints it on stdout (its `Display`, one line each).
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
