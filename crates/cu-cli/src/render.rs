//! Rendering of reports as text tables.

use cu_eval::EvalReport;
use std::fmt::Write;

/// The familiar KITTI table: per class, one block for R40 and one for R11, rows bbox, bev,
/// 3d, aos, columns easy / moderate / hard, in percent.
pub fn eval_table(r: &EvalReport) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "{} frames", r.frames);
    for class in &r.classes {
        let name = class.name();
        let Some(per) = r.ap.get(name) else { continue };
        let gt = r.gt.get(name).copied().unwrap_or_default();
        let det = r.detections.get(name).copied().unwrap_or_default();
        let _ = writeln!(
            s,
            "\n{name}: {det} detections; ground truth easy {} / moderate {} / hard {}",
            gt[0], gt[1], gt[2]
        );
        let min_ov = class.min_overlap();
        for (label, r40) in [("R40", true), ("R11", false)] {
            let _ = writeln!(
                s,
                "  {name} AP {label} @{min_ov:.2}   {:>8} {:>9} {:>8}",
                "easy", "moderate", "hard"
            );
            for metric in ["bbox", "bev", "3d", "aos"] {
                if let Some(v) = per.get(metric) {
                    let vals = if r40 { v.r40 } else { v.r11 };
                    let _ = writeln!(
                        s,
                        "    {metric:<18} {:>8.4} {:>9.4} {:>8.4}",
                        vals[0], vals[1], vals[2]
                    );
                }
            }
        }
    }
    s
}
