//! `cu explain`: flags -> `ExplainOptions` (validated once) -> detection when needed ->
//! `cu_explain::explain` -> where it wrote.

use crate::args::ExplainArgs;
use crate::detect::{SplitDetection, detect_split};
use crate::output::{errln, outln};
use crate::progress::bar;
use anyhow::{Context, Result};
use cu_eval::explain::{ExplainConfig, ExplainOptions};
use cu_explain::{RenderConfig, explain};
use std::process::ExitCode;
use std::time::Instant;

/// Runs `cu explain`: the options are validated once, before any detection runs.
pub fn run(args: ExplainArgs) -> Result<ExitCode> {
    let split_file = crate::split::split_file(&args.data, &args.split)?;
    let opts = ExplainOptions::new(
        &args.classes,
        args.min_iou,
        args.bin_width,
        args.frames.as_deref(),
    )?;
    // Before any detection runs.
    cu_explain::check_rrd(args.rrd.as_deref(), cu_explain::HAS_RERUN)?;
    let ids = cu_core::kitti::read_split(&split_file)?;
    let det = match &args.det {
        Some(d) => d.clone(),
        None => detect_split(&SplitDetection {
            root: &args.data,
            split_file: &split_file,
            ids: &ids,
            model: args.model.as_deref(),
            cache: args.det_cache.as_deref(),
            quiet: args.quiet,
        })?,
    };
    let mut cfg = RenderConfig {
        analysis: ExplainConfig::with_options(
            args.data.clone(),
            split_file,
            det,
            args.out.clone(),
            &opts,
        )?,
        rrd: args.rrd.clone(),
    };
    // The bundle's calibration maps score isotonic-calibrated values (the sidecars carry
    // only their second moments): the bundle detected with, or --model with --det; with
    // --det alone, the embedded bundle's, if it wrote them. Every sidecar is checked.
    let named = args.det.is_none() || args.model.is_some();
    let bundle = crate::detect::load_bundle(args.model.as_deref())?;
    if let Some(note) =
        cfg.analysis
            .use_bundle_maps(&ids, crate::detect::bundle_ref(&bundle), named)?
    {
        errln!("cu explain: {note}");
    }
    let start = Instant::now();
    let pb = bar(ids.len(), "explaining", args.quiet);
    let out = explain(&cfg, &|| pb.inc(1))
        .with_context(|| format!("cu explain over {}", cfg.analysis.split_file.display()))?;
    pb.finish_and_clear();
    let s = &out.analysis.summary;
    outln!(
        "analysed {} detections ({} matched, {} with points) in {} of {} frames; wrote {} files to {}",
        s.detections,
        s.matched,
        s.with_points,
        s.frames_with_sidecar,
        s.frames,
        out.files.len(),
        cfg.analysis.out_dir.display()
    );
    let claim = |h: Option<bool>| match h {
        Some(true) => "holds",
        Some(false) => "does not hold",
        None => "not testable",
    };
    let c = &s.claims;
    outln!(
        "variance grows with distance beyond 10 m: {}; total variance falls with IoU: {} (r = {}); confident corners on the dense side: {}",
        claim(c.variance_grows_with_distance.holds),
        claim(c.variance_falls_with_iou.holds),
        c.variance_falls_with_iou
            .all
            .r
            .map_or_else(|| "-".to_string(), |r| format!("{r:.3}")),
        claim(c.confident_corners_on_dense_side.holds)
    );
    outln!(
        "summary: {}",
        cfg.analysis.out_dir.join("summary.md").display()
    );
    if let Some(rrd) = &cfg.rrd {
        outln!(
            "rerun recording: {} ({} frames; open with `rerun {}`)",
            rrd.display(),
            s.frames,
            rrd.display()
        );
    }
    errln!("explained in {:.2} s", start.elapsed().as_secs_f64());
    Ok(ExitCode::SUCCESS)
}
