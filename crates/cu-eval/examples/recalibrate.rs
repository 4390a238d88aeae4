//! Fits the correlation-aware recovery's shares and the recalibration maps on one split's
//! `cu explain` records and measures raw against calibrated on another's.
//!
//! ```text
//! cargo run --release -p cu-eval --example recalibrate -- \
//!     --fit FIT/detections.json --fit-split NAME --eval EVAL/detections.json --out DIR \
//!     [--min-iou 0.5] [--bin-width 10]
//! ```
//!
//! `FIT` and `EVAL` are `cu explain --out` directories of two different splits (run them with
//! `--match-iou 0.3` so that the report covers both 0.3 and 0.5). Writes `DIR/calibration.json`
//! (the `BoxCalibration` for a bundle's `model.json`), `DIR/recalibration.json` (reports at
//! 3D IoU >= 0.5 and >= 0.3) and `DIR/recalibration.md`. Bad input: a message naming the file,
//! exit status 2.

use cu_eval::explain::recalibration::{self, FitConfig, RecalibrationReport, ScoreSet};
use cu_eval::explain::stats::DetectionRecord;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

struct Args {
    fit: PathBuf,
    fit_split: String,
    eval: PathBuf,
    out: PathBuf,
    min_iou: f64,
    bin_width: f64,
}

fn parse() -> Result<Args, String> {
    let mut a = std::env::args().skip(1);
    let (mut fit, mut fit_split, mut eval, mut out) = (None, None, None, None);
    let (mut min_iou, mut bin_width) = (0.5, 10.0);
    while let Some(k) = a.next() {
        let mut v = || a.next().ok_or_else(|| format!("{k} needs a value"));
        match k.as_str() {
            "--fit" => fit = Some(PathBuf::from(v()?)),
            "--fit-split" => fit_split = Some(v()?),
            "--eval" => eval = Some(PathBuf::from(v()?)),
            "--out" => out = Some(PathBuf::from(v()?)),
            "--min-iou" => min_iou = v()?.parse().map_err(|e| format!("--min-iou: {e}"))?,
            "--bin-width" => {
                bin_width = v()?.parse().map_err(|e| format!("--bin-width: {e}"))?;
            }
            _ => return Err(format!("unknown argument {k}")),
        }
    }
    let need = |o: Option<PathBuf>, n: &str| o.ok_or_else(|| format!("{n} is required"));
    Ok(Args {
        fit: need(fit, "--fit")?,
        fit_split: fit_split.ok_or("--fit-split is required")?,
        eval: need(eval, "--eval")?,
        out: need(out, "--out")?,
        min_iou,
        bin_width,
    })
}

fn read(path: &Path) -> Result<Vec<DetectionRecord>, String> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| format!("read failed: {e}: {}", path.display()))?;
    serde_json::from_str(&text)
        .map_err(|e| format!("not explain's detections.json: {e}: {}", path.display()))
}

fn write(path: &Path, bytes: &[u8]) -> Result<(), String> {
    std::fs::write(path, bytes).map_err(|e| format!("write failed: {e}: {}", path.display()))
}

fn row(md: &mut String, name: &str, method: &str, s: Option<&cu_core::calibration::Scores>) {
    match s {
        Some(s) => {
            let _ = writeln!(
                md,
                "| {name} | {method} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.4} |",
                s.ece,
                s.coverage_50_90_95[0],
                s.coverage_50_90_95[1],
                s.coverage_50_90_95[2],
                s.mean_z2,
                s.mean_nll,
                s.sharpness
            );
        }
        None => {
            let _ = writeln!(md, "| {name} | {method} | - | - | - | - | - | - | - |");
        }
    }
}

fn table(md: &mut String, s: &ScoreSet) {
    md.push_str("| quantity | method | ECE | cov 50 % | cov 90 % | cov 95 % | mean z² | NLL | sharpness |\n|---|---|---|---|---|---|---|---|---|\n");
    for p in &s.params {
        row(md, &p.name, "pairs", p.pairs.as_ref());
        row(md, &p.name, "wls", p.wls.as_ref());
        row(md, &p.name, "correlated", p.correlated.as_ref());
        row(md, &p.name, "correlated + scaling", p.scaled.as_ref());
        row(md, &p.name, "correlated + isotonic", p.isotonic.as_ref());
    }
    for a in &s.corner_axes {
        let n = format!("corner {}", a.name);
        row(md, &n, "raw", a.raw.as_ref());
        row(md, &n, "scaling", a.scaled.as_ref());
        row(md, &n, "isotonic", a.isotonic.as_ref());
    }
}

fn markdown(reports: &[RecalibrationReport]) -> String {
    let mut md = String::from("# Recalibration\n\n");
    if let Some(r) = reports.first() {
        let _ = writeln!(
            md,
            "Fitted on `{}`; shares {:?}. Matching: greedy by score per class at the explain run's \
             3D IoU, then best 3D IoU >= the threshold below; errors against the GT box or the GT \
             box turned by pi, whichever has the closer corners. Both cut off the largest errors.\n",
            r.fitted_on, r.share
        );
    }
    for r in reports {
        let _ = writeln!(md, "## 3D IoU >= {} ({} boxes)\n", r.min_iou, r.all.n_boxes);
        table(&mut md, &r.all);
        for b in &r.by_distance {
            let _ = writeln!(
                md,
                "\n### {}-{} m ({} boxes)\n",
                b.lo, b.hi, b.scores.n_boxes
            );
            table(&mut md, &b.scores);
        }
        md.push('\n');
    }
    md
}

fn run() -> Result<(), String> {
    let a = parse()?;
    let (fit_recs, eval_recs) = (read(&a.fit)?, read(&a.eval)?);
    let cfg = FitConfig {
        min_iou: a.min_iou,
        ..FitConfig::default()
    };
    let cal = recalibration::fit(&fit_recs, &a.fit_split, &cfg)
        .map_err(|e| format!("{e}: {}", a.fit.display()))?;
    let reports = [a.min_iou, 0.3]
        .iter()
        .map(|t| recalibration::report(&eval_recs, &cal, *t, a.bin_width))
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| format!("{e}: {}", a.eval.display()))?;
    std::fs::create_dir_all(&a.out)
        .map_err(|e| format!("create failed: {e}: {}", a.out.display()))?;
    write(
        &a.out.join("calibration.json"),
        &serde_json::to_vec_pretty(&cal).map_err(|e| e.to_string())?,
    )?;
    write(
        &a.out.join("recalibration.json"),
        &serde_json::to_vec_pretty(&reports).map_err(|e| e.to_string())?,
    )?;
    let md = markdown(&reports);
    write(&a.out.join("recalibration.md"), md.as_bytes())?;
    print!("{md}");
    Ok(())
}

fn main() {
    if let Err(e) = run() {
        eprintln!("recalibrate: {e}");
        std::process::exit(2);
    }
}
