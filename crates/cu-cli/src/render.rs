//! Rendering of reports as text tables (the evaluation tables are cu-eval's `Display`
//! impls: `EvalReport`, `IntervalReport`, `Comparison`).

use cu_eval::diagnose::Diagnosis;
use std::fmt::Write as _;

/// The short text form of a diagnosis (the JSON file has every row).
pub fn diagnosis_table(d: &Diagnosis) -> String {
    let mut s = String::new();
    let pct = |v: f64| format!("{:5.1}", 100.0 * v);
    let _ = writeln!(
        s,
        "\n{} diagnosis: {} frames, {} GT, {} detections, {} false positives",
        d.class,
        d.frames,
        d.recall.gt,
        d.detections,
        d.false_positives.len()
    );
    let _ = writeln!(
        s,
        "{:<12} {:>4}  {:>7} {:>7} {:>7} {:>7} {:>7}",
        "recall (%)", "GT", "BEV.5", "BEV.7", "3D.5", "3D.7", "matched"
    );
    for r in std::iter::once(&d.recall)
        .chain(&d.recall_by_difficulty)
        .chain(&d.recall_by_distance)
    {
        if r.gt == 0 {
            continue;
        }
        let _ = writeln!(
            s,
            "{:<12} {:>4}  {:>7} {:>7} {:>7} {:>7} {:>7}",
            r.group,
            r.gt,
            pct(r.bev_05),
            pct(r.bev_07),
            pct(r.iou3d_05),
            pct(r.iou3d_07),
            pct(r.matched)
        );
    }
    let _ = write!(s, "false positives per frame by score:");
    for b in &d.fp_per_frame_by_score {
        let to = if b.to.is_finite() {
            format!("{:.1}", b.to)
        } else {
            "1".into()
        };
        let _ = write!(s, "  [{:.1},{to}) {:.2}", b.from, b.all);
    }
    let causes: Vec<String> = d
        .fp_by_cause
        .iter()
        .map(|(c, n)| format!("{c} {n}"))
        .collect();
    let _ = writeln!(s, "\nfalse positives by cause: {}", causes.join(", "));
    let e = &d.errors;
    let _ = writeln!(
        s,
        "matched boxes ({}), mean / std / median |err|: dh {:+.2}/{:.2}/{:.2}  dw {:+.2}/{:.2}/{:.2}  dl {:+.2}/{:.2}/{:.2} m",
        e.matched,
        e.dh.mean,
        e.dh.std,
        e.dh.median_abs,
        e.dw.mean,
        e.dw.std,
        e.dw.median_abs,
        e.dl.mean,
        e.dl.std,
        e.dl.median_abs
    );
    let _ = writeln!(
        s,
        "  height (centre z) {:+.2}/{:.2}/{:.2} m  centre {:.2}/{:.2}/{:.2} m  radial {:+.2}/{:.2}/{:.2} m  yaw mod pi {:.3}/{:.3}/{:.3} rad  flipped {:.0} %",
        e.dz.mean,
        e.dz.std,
        e.dz.median_abs,
        e.center.mean,
        e.center.std,
        e.center.median_abs,
        e.radial.mean,
        e.radial.std,
        e.radial.median_abs,
        e.yaw_axis.mean,
        e.yaw_axis.std,
        e.yaw_axis.median_abs,
        100.0 * e.flipped
    );
    let z = &d.sizes;
    let f = |v: [f64; 3]| format!("{:.2} / {:.2} / {:.2}", v[0], v[1], v[2]);
    let _ = writeln!(
        s,
        "size h / w / l, std: predicted {}  GT (matched) {}  GT (all) {}  corr {}",
        f(z.predicted.std),
        f(z.ground_truth.std),
        f(z.all_ground_truth.std),
        f(z.correlation)
    );
    s
}
