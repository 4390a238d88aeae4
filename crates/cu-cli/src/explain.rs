//! `cu explain`: flags -> `ExplainOptions` (validated once) -> detection when needed ->
//! `cu_explain::explain` -> what it found and wrote (`cu_explain::text::Outcome`).

use crate::detect::{bundle_ref, detect_split};
use crate::output::{errln, out};
use crate::progress::bar;
use anyhow::{Context, Result, bail};
use cu_args::ExplainArgs;
use cu_eval::uncertainty::{ClaimsBootstrap, ExplainConfig, ExplainOptions};
use cu_explain::text::Outcome;
use cu_explain::{RenderConfig, explain};
use cu_infer::run::{SplitDetection, load_bundle};
use std::process::ExitCode;
use std::time::Instant;

/// Runs `cu explain`: the options are validated once, before any detection runs.
pub fn run(args: ExplainArgs, quiet: bool) -> Result<ExitCode> {
    let split_file = cu_core::KittiRoot::open(&args.data)?.split_file(&args.split)?;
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
        None => detect_split(
            &SplitDetection {
                root: &args.data,
                split_file: &split_file,
                ids: &ids,
                model: args.model.as_deref(),
                cache: args.det_cache.as_deref(),
            },
            quiet,
        )?,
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
    cfg.analysis.claims_bootstrap = match args.boot.bootstrap {
        None => None,
        Some(0) => bail!("--bootstrap 0: at least one resample"),
        Some(n) => Some(ClaimsBootstrap {
            resamples: n,
            seed: args.boot.seed,
            groups: args.boot.groups.clone(),
        }),
    };
    // The bundle's calibration maps score isotonic-calibrated values (the sidecars carry
    // only their second moments): the bundle detected with, or --model with --det; with
    // --det alone, the embedded bundle's, if it wrote them. Every sidecar is checked.
    let named = args.det.is_none() || args.model.is_some();
    let bundle = load_bundle(args.model.as_deref())?;
    if let Some(note) = cfg
        .analysis
        .use_bundle_maps(&ids, bundle_ref(&bundle), named)?
    {
        errln!("cu explain: {note}");
    }
    let start = Instant::now();
    let pb = bar(ids.len(), "explaining", quiet);
    let done = explain(&cfg, &|| pb.inc(1))
        .with_context(|| format!("cu explain over {}", cfg.analysis.split_file.display()))?;
    pb.finish_and_clear();
    out!(
        "{}",
        Outcome {
            cfg: &cfg,
            out: &done
        }
    );
    errln!("explained in {:.2} s", start.elapsed().as_secs_f64());
    Ok(ExitCode::SUCCESS)
}
