//! `summary.md`: the Markdown rendering of cu-eval's typed [`ExplainSummary`] (which
//! cu-eval writes as `summary.json`).

use cu_core::uncertainty_maps::Scores;
use cu_eval::uncertainty::calibration::ParamCalibration;
use cu_eval::uncertainty::claims_ci::StatInterval;
use cu_eval::uncertainty::recalibrated::{
    CalibrationIntervals, RecalibratedReport, ScoreSet, ThresholdScores,
};
use cu_eval::uncertainty::stats::{COMPONENTS, KLD_UD_HIGH, MeanStd};
use cu_eval::uncertainty::summary::ExplainSummary;
use std::fmt::Write as _;

fn f(v: Option<f64>, prec: usize) -> String {
    v.filter(|x| x.is_finite())
        .map_or_else(|| "–".to_string(), |x| format!("{x:.prec$}"))
}

/// `mean ± std` with 4 decimals, or a dash.
fn ms(m: &Option<MeanStd>) -> String {
    m.map_or_else(|| "–".into(), |m| format!("{:.4} ± {:.4}", m.mean, m.std))
}

fn yes_no(v: Option<bool>) -> &'static str {
    match v {
        Some(true) => "**holds**",
        Some(false) => "**does not hold**",
        None => "**not testable** (too few boxes)",
    }
}

fn calib_table(out: &mut String, title: &str, items: &[ParamCalibration], unit: &str) {
    let _ = writeln!(out, "\n{title}\n");
    let _ = writeln!(
        out,
        "| | n | ECE | NLL (nats) | sharpness ({unit}) | mean normalised error | coverage at 0.5 / 0.9 / 0.99 |"
    );
    let _ = writeln!(out, "|---|---|---|---|---|---|---|");
    for it in items {
        let r = &it.reliability;
        let at = |p: f64| {
            r.levels
                .iter()
                .position(|l| (l - p).abs() < 1e-9)
                .and_then(|i| r.observed.get(i).copied())
        };
        let _ = writeln!(
            out,
            "| {} | {} | {} | {} | {} | {} | {} / {} / {} |",
            it.name,
            r.n,
            f(r.ece, 3),
            f(r.mean_nll, 3),
            f(r.sharpness, 3),
            f(r.mean_normalised_error, 2),
            f(at(0.5), 2),
            f(at(0.9), 2),
            f(at(0.99), 2)
        );
    }
}

fn score_cells(s: Option<&Scores>) -> String {
    match s {
        Some(s) => format!(
            "{} | {} / {} / {} | {} | {} | {}",
            f(Some(s.ece), 3),
            f(Some(s.coverage_50_90_95[0]), 3),
            f(Some(s.coverage_50_90_95[1]), 3),
            f(Some(s.coverage_50_90_95[2]), 3),
            f(Some(s.mean_z2), 3),
            f(Some(s.mean_nll), 3),
            f(Some(s.sharpness), 4)
        ),
        None => "– | – | – | – | –".into(),
    }
}

fn check_table(o: &mut String, set: &ScoreSet) {
    let _ = writeln!(
        o,
        "| quantity | uncertainty | ECE | coverage 50 / 90 / 95 % | mean z² | mean NLL | sharpness |"
    );
    let _ = writeln!(o, "|---|---|---|---|---|---|---|");
    for q in set.params.iter().chain(&set.corner_axes) {
        let corner = q.name.starts_with("corner");
        let rows: [(&str, Option<&Scores>); 4] = [
            ("raw pairs", q.pairs.as_ref()),
            (if corner { "raw" } else { "raw wls" }, q.raw.as_ref()),
            ("correlated, before the map", q.recovered.as_ref()),
            ("**calibrated**", q.calibrated.as_ref()),
        ];
        for (what, sc) in rows {
            let skip = corner && what != "raw" && what != "**calibrated**";
            if skip || (sc.is_none() && what != "**calibrated**") {
                continue;
            }
            let _ = writeln!(o, "| {} | {what} | {} |", q.name, score_cells(sc));
        }
    }
}

fn bin_table(o: &mut String, t: &ThresholdScores) {
    let _ = writeln!(
        o,
        "| distance (m) | n | quantity | ECE raw → calibrated | 90 % coverage raw → calibrated | mean z² raw → calibrated |"
    );
    let _ = writeln!(o, "|---|---|---|---|---|---|");
    let pair = |a: Option<&Scores>, b: Option<&Scores>, g: fn(&Scores) -> f64, p: usize| {
        format!("{} → {}", f(a.map(g), p), f(b.map(g), p))
    };
    for b in &t.by_distance {
        for q in b.scores.params.iter().chain(&b.scores.corner_axes) {
            let (r, c) = (q.raw.as_ref(), q.calibrated.as_ref());
            let _ = writeln!(
                o,
                "| {:.0}–{:.0} | {} | {} | {} | {} | {} |",
                b.lo,
                b.hi,
                b.scores.n_boxes,
                q.name,
                pair(r, c, |s| s.ece, 3),
                pair(r, c, |s| s.coverage_50_90_95[1], 3),
                pair(r, c, |s| s.mean_z2, 2)
            );
        }
    }
}

/// The section on raw against calibrated ([`RecalibratedReport`]).
fn recalibrated(o: &mut String, r: &RecalibratedReport) {
    let _ = writeln!(o, "\n## Recalibration: raw against calibrated\n");
    match r.method {
        Some(m) => {
            let _ = writeln!(
                o,
                "The sidecars' bundle applies the `{}` calibration of its model.json (`cu calibrate`, fitted on a split that is not val); each detection carries the raw values and the calibrated ones. Calibrated values scored with {}.",
                m.name(),
                if r.scored_with.is_empty() {
                    "the sidecars' calibrated variances"
                } else {
                    r.scored_with.as_str()
                }
            );
        }
        None => {
            let _ = writeln!(
                o,
                "The sidecars carry **no calibrated values** (their bundle has no calibration section; fit one with `cu calibrate`): raw only."
            );
        }
    }
    if r.thresholds.is_empty() {
        return;
    }
    let _ = writeln!(
        o,
        "\n*Matching rule*: {}. *Heading flip*: {}. Both cut off the largest errors, so the figures describe matched detections only. ECE: mean |observed − level| over the levels 0.1 … 0.9, 0.95, 0.99; mean z² against the (raw or calibrated) variance, 1 when calibrated; sharpness: mean predicted standard deviation (m, rad for ry).",
        r.matching_rule, r.heading_flip
    );
    for t in &r.thresholds {
        let _ = writeln!(
            o,
            "\n### 3D IoU >= {} ({} matched boxes, {} with calibrated values)\n",
            t.min_iou, t.all.n_boxes, t.all.n_calibrated
        );
        check_table(o, &t.all);
        if !t.by_distance.is_empty() {
            let _ = writeln!(o, "\nPer distance bin (raw: `wls` for the parameters):\n");
            bin_table(o, t);
        }
    }
}

/// A score and its interval as `0.052 [0.031, 0.089]` (`-` when undefined).
fn with_interval(v: &StatInterval) -> String {
    match v.value {
        Some(x) => format!("{x:.3} [{:.3}, {:.3}]", v.interval[0], v.interval[1]),
        None => "-".into(),
    }
}

fn recalibrated_intervals(o: &mut String, ci: &CalibrationIntervals) {
    let _ = writeln!(
        o,
        "
### With intervals: 3D IoU >= {}, {} bootstrap resamples of {} {}s (95 % percentile intervals)
",
        ci.min_iou, ci.bootstrap.resamples, ci.bootstrap.units, ci.bootstrap.unit
    );
    let _ = writeln!(
        o,
        "| quantity | raw ECE | calibrated ECE | calibrated − raw ECE (paired) | calibrated mean z² | calibrated 90 % coverage |"
    );
    let _ = writeln!(o, "|---|---|---|---|---|---|");
    for q in &ci.quantities {
        let _ = writeln!(
            o,
            "| {} | {} | {} | {} | {} | {} |",
            q.name,
            with_interval(&q.raw_ece),
            with_interval(&q.calibrated_ece),
            with_interval(&q.ece_change),
            with_interval(&q.calibrated_mean_z2),
            with_interval(&q.calibrated_coverage_90)
        );
    }
}

/// `summary.md`: the numbers and the figures, readable on its own (figure links are relative
/// to the output directory).
///
/// ```
/// use cu_eval::uncertainty::ExplainSummary;
///
/// let json = include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/summary.json"));
/// let summary: ExplainSummary = serde_json::from_str(json)?;
/// let md = cu_explain::markdown::to_markdown(&summary);
/// assert!(md.starts_with("# cu explain: uncertainty analysis\n"));
/// assert!(md.contains("## The paper's three claims"));
/// assert!(md.contains("37 detections, 18 matched"));
/// # Ok::<(), serde_json::Error>(())
/// ```
pub fn to_markdown(s: &ExplainSummary) -> String {
    let mut o = String::new();
    let _ = writeln!(o, "# cu explain: uncertainty analysis\n");
    let _ = writeln!(
        o,
        "Split `{}` ({} frames, {} with a detection sidecar from `{}`), classes {}. {} detections, {} matched to a ground-truth box (3D IoU >= {}), {} with points inside the predicted box.\n",
        s.split,
        s.frames,
        s.frames_with_sidecar,
        s.detections_dir,
        s.classes.join(", "),
        s.detections,
        s.matched,
        s.matching.min_iou,
        s.with_points
    );
    let c = &s.claims;
    let _ = writeln!(o, "## The paper's three claims\n");
    let d = &c.variance_grows_with_distance;
    let slopes: Vec<String> = COMPONENTS
        .iter()
        .zip(&d.per_component)
        .map(|(n, k)| format!("{n} {} (r {})", f(k.slope, 5), f(k.r, 3)))
        .collect();
    let _ = writeln!(
        o,
        "1. *Variance grows with distance beyond {} m*: {}. Least-squares slope of each component's overall variance on distance, m² per m, over {} boxes: {}.",
        d.min_distance,
        yes_no(d.holds),
        d.per_component[0].n,
        slopes.join(", ")
    );
    let i = &c.variance_falls_with_iou;
    let _ = writeln!(
        o,
        "2. *Total variance falls as IoU rises*: {}. Pearson r = {} over {} boxes (best IoU, 0 for false positives); {} over the {} matched ones.",
        yes_no(i.holds),
        f(i.all.r, 3),
        i.all.n,
        f(i.matched.r, 3),
        i.matched.n
    );
    let k = &c.confident_corners_on_dense_side;
    let _ = writeln!(
        o,
        "3. *Lower-uncertainty corners are on the denser side*: {}. Over {} boxes with points: median KLD-UD {} nats (uniform corner variances would give {}), {} of the boxes below {}, the corner nearest the points is the least uncertain in {} of the boxes (chance {}). Median KLD-R {} nats.\n",
        yes_no(k.holds),
        k.n,
        f(k.median_kld_ud, 4),
        f(k.median_kld_ud_uniform, 4),
        f(k.share_kld_ud_low, 3),
        KLD_UD_HIGH,
        f(k.share_nearest_is_least_uncertain, 3),
        k.chance,
        f(k.median_kld_r, 4)
    );
    if let Some(ci) = &s.claims_interval {
        let _ = writeln!(
            o,
            "With {} bootstrap resamples of {} {}s (95 % percentile intervals):\n",
            ci.bootstrap.resamples, ci.bootstrap.units, ci.bootstrap.unit
        );
        let _ = writeln!(o, "| claim | verdict | statistics [95 % interval] |");
        let _ = writeln!(o, "|---|---|---|");
        for (k, (name, c)) in ci.named().into_iter().enumerate() {
            let _ = writeln!(
                o,
                "| {}. {name} | {} | {} |",
                k + 1,
                c.verdict.as_str(),
                c.stats_text()
            );
        }
        let _ = writeln!(o);
    }
    let _ = writeln!(o, "## Average corner loss per component\n");
    let _ = writeln!(
        o,
        "Mean over the matched boxes and their 8 corners of the corner-Laplace NLL `ln(2b) + |x_gt - mu| / b` (nats); the paper reports x 0.187, y 0.056, z 0.304.\n"
    );
    let _ = writeln!(o, "| | x | y | z |\n|---|---|---|---|");
    match &s.corner_loss {
        Some(cl) => {
            let row = |name: &str, v: [f64; 3], p: usize| {
                format!(
                    "| {name} | {} | {} | {} |",
                    f(Some(v[0]), p),
                    f(Some(v[1]), p),
                    f(Some(v[2]), p)
                )
            };
            let _ = writeln!(o, "{}", row("mean NLL (nats)", cl.mean_nll, 3));
            let _ = writeln!(o, "{}", row("paper", s.paper_corner_loss, 3));
            let _ = writeln!(o, "{}", row("mean abs error (m)", cl.mean_abs_error, 3));
            let _ = writeln!(o, "{}", row("mean scale b (m)", cl.mean_scale, 3));
            let _ = writeln!(o, "\n({} matched boxes.)", cl.n_boxes);
        }
        None => {
            let _ = writeln!(o, "| (no matched box) | – | – | – |");
        }
    }
    let _ = writeln!(o, "\n## Per distance bin\n");
    let _ = writeln!(
        o,
        "Overall variance per component (sum over the 8 corners of `2 b²`, m²): mean ± standard deviation; share of boxes with KLD-UD > {KLD_UD_HIGH}.\n"
    );
    let _ = writeln!(
        o,
        "| distance (m) | n | x | y | z | total | mean IoU | KLD-UD > {KLD_UD_HIGH} | median KLD-UD |"
    );
    let _ = writeln!(o, "|---|---|---|---|---|---|---|---|---|");
    for b in s.distance_bins.iter().filter(|b| b.n > 0) {
        let share = b.share_kld_ud_high.map_or_else(
            || "–".into(),
            |v| format!("{:.3} ({}/{})", v, b.n_kld_ud_high, b.n_kld_ud),
        );
        let _ = writeln!(
            o,
            "| {:.0}–{:.0} | {} | {} | {} | {} | {} | {} | {} | {} |",
            b.lo,
            b.hi,
            b.n,
            ms(&b.component_variance[0]),
            ms(&b.component_variance[1]),
            ms(&b.component_variance[2]),
            ms(&b.total_variance),
            f(b.mean_iou, 3),
            share,
            f(b.median_kld_ud, 4)
        );
    }
    let _ = writeln!(o, "\n## Per point count\n");
    let _ = writeln!(
        o,
        "Total variance (m²) by the number of points inside the predicted box. Density and range are confounded (far boxes have fewer points), so the mean distance of each bin is shown.\n"
    );
    let _ = writeln!(
        o,
        "| points in box | n | total variance | mean distance (m) | mean IoU |"
    );
    let _ = writeln!(o, "|---|---|---|---|---|");
    for b in s.point_bins.iter().filter(|b| b.n > 0) {
        let range =
            b.hi.map_or_else(|| format!("≥ {}", b.lo), |h| format!("{}–{}", b.lo, h - 1));
        let tv = ms(&b.total_variance);
        let _ = writeln!(
            o,
            "| {range} | {} | {tv} | {} | {} |",
            b.n,
            f(b.mean_distance, 1),
            f(b.mean_iou, 3)
        );
    }
    let _ = writeln!(o, "\n## Calibration\n");
    let _ = writeln!(
        o,
        "Observed vs expected coverage of central intervals at levels 0.1 … 0.9, 0.95, 0.99 over the {} matched boxes. ECE: mean |observed − level| (0 is perfect). Mean normalised error: mean |e|/b (Laplace) or z² (Gaussian), 1 when calibrated; below 1 the model is under-confident, above 1 over-confident.",
        s.calibration.n_boxes
    );
    calib_table(
        &mut o,
        "Corner components (Laplace):",
        &s.calibration.corners,
        "mean b, m",
    );
    calib_table(
        &mut o,
        "Box parameters under the `pairs` variances (Gaussian z-scores):",
        &s.calibration.pairs,
        "mean σ, m / rad",
    );
    calib_table(
        &mut o,
        "Box parameters under the `wls` variances (Gaussian z-scores):",
        &s.calibration.wls,
        "mean σ, m / rad",
    );
    recalibrated(&mut o, &s.recalibrated);
    if let Some(ci) = &s.recalibrated_interval {
        recalibrated_intervals(&mut o, ci);
    }
    let fg = &s.figures;
    let _ = writeln!(o, "\n## Figures\n");
    for (t, p) in [
        (
            "Overall variance per component vs distance (Fig. 2a)",
            &fg.variance_vs_distance,
        ),
        ("Total variance vs IoU (Fig. 2b)", &fg.variance_vs_iou),
        (
            "KLD-UD vs distance, coloured by IoU",
            &fg.kld_ud_vs_distance,
        ),
        ("KLD-R vs KLD-UD, coloured by IoU", &fg.kld_r_vs_kld_ud),
        (
            "Reliability diagram: raw against calibrated",
            &fg.reliability,
        ),
    ] {
        let _ = writeln!(o, "### {t}\n\n![{t}]({p})\n");
    }
    let _ = writeln!(o, "## Sample views\n");
    if s.samples.is_empty() {
        let _ = writeln!(o, "No box with points was available for a sample view.");
    }
    for sm in &s.samples {
        let _ = writeln!(
            o,
            "- frame {} detection {} ({}): KLD-UD {}, KLD-R {}, {}, IoU {:.3}\n\n  ![frame {} detection {}]({})\n",
            sm.frame,
            sm.index,
            sm.reason,
            f(sm.kld_ud, 4),
            f(sm.kld_r, 4),
            sm.difficulty.map_or("unmatched", |d| d.name()),
            sm.iou,
            sm.frame,
            sm.index,
            sm.file
        );
    }
    o
}
