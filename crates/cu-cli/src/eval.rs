//! `cu eval`: validate flags, load the split, evaluate, render.

use crate::args::EvalArgs;
use crate::detect::{SplitDetection, detect_split};
use crate::output::{errln, out};
use crate::progress::bar;
use crate::render::eval_table;
use anyhow::{Context, Result, bail};
use cu_eval::diagnose::{Diagnosis, diagnose};
use cu_eval::{Class, evaluate, load_split};
use std::fmt::Write as _;
use std::process::ExitCode;
use std::time::Instant;

/// The validated form of `cu eval`'s flags.
struct EvalConfig {
    args: EvalArgs,
    classes: Vec<Class>,
    split_file: std::path::PathBuf,
}

fn validate(args: EvalArgs) -> Result<EvalConfig> {
    let classes = Class::parse_list(&args.classes)?;
    let split_file = crate::split::split_file(&args.data, &args.split)?;
    if let Some(pred) = &args.pred
        && !pred.is_dir()
    {
        bail!("prediction directory not found: {}", pred.display());
    }
    Ok(EvalConfig {
        args,
        classes,
        split_file,
    })
}

/// Runs `cu eval`.
pub fn run(args: EvalArgs) -> Result<ExitCode> {
    let cfg = validate(args)?;
    let ids = cu_core::kitti::read_split(&cfg.split_file)?;
    let pred = match &cfg.args.pred {
        Some(p) => p.clone(),
        None => detect_split(&SplitDetection {
            root: &cfg.args.data,
            split_file: &cfg.split_file,
            ids: &ids,
            model: cfg.args.model.as_deref(),
            cache: cfg.args.det_cache.as_deref(),
            quiet: cfg.args.quiet,
        })?,
    };
    let start = Instant::now();
    let pb = bar(ids.len(), "loading", cfg.args.quiet);
    let split = load_split(&cfg.args.data, &cfg.split_file, &pred, &|| pb.inc(1))?;
    let (ids, frames) = (&split.ids, &split.frames);
    pb.finish_and_clear();
    for w in &split.warnings {
        let more = match w.count {
            1 => String::new(),
            n => format!(" (and {} more lines of this file)", n - 1),
        };
        errln!(
            "cu: warning: {}{more}; evaluated as it is, as the devkit does: {}:{}",
            w.msg,
            w.path.display(),
            w.line
        );
    }
    let report = evaluate(&split.frames, &cfg.classes);
    out!("{}", eval_table(&report));
    if let Some(path) = &cfg.args.json {
        let json = serde_json::to_vec_pretty(&report)?;
        cu_core::kitti::write_atomic(path, &json)
            .with_context(|| format!("writing the JSON report {}", path.display()))?;
    }
    if let Some(path) = &cfg.args.diagnose {
        let all: Vec<Diagnosis> = cfg
            .classes
            .iter()
            .map(|&c| diagnose(ids, frames, c))
            .collect();
        for d in &all {
            out!("{}", diagnosis_table(d));
        }
        let json = serde_json::to_vec_pretty(&all)?;
        cu_core::kitti::write_atomic(path, &json)
            .with_context(|| format!("writing the diagnosis {}", path.display()))?;
    }
    errln!(
        "evaluated {} frames in {:.3} s",
        report.frames,
        start.elapsed().as_secs_f64()
    );
    Ok(ExitCode::SUCCESS)
}

/// The short text form of a diagnosis (the JSON file has every row).
fn diagnosis_table(d: &Diagnosis) -> String {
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
