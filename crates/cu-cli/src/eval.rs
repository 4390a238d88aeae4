//! `cu eval`: validate flags, load the split, evaluate, render.

use crate::args::EvalArgs;
use crate::detect::{SplitDetection, detect_split};
use crate::progress::bar;
use crate::render::eval_table;
use anyhow::{Context, Result, bail};
use cu_eval::{Class, evaluate, load_frames};
use std::process::ExitCode;
use std::time::Instant;

/// The validated form of `cu eval`'s flags.
struct EvalConfig {
    args: EvalArgs,
    classes: Vec<Class>,
    split_file: std::path::PathBuf,
}

fn validate(args: EvalArgs) -> Result<EvalConfig> {
    let mut classes = Vec::new();
    for name in &args.classes {
        let name = name.trim();
        if name.is_empty() {
            continue;
        }
        match Class::parse(name) {
            Some(c) => classes.push(c),
            None => bail!("unknown class {name:?} in --classes (known: Car, Pedestrian, Cyclist)"),
        }
    }
    if classes.is_empty() {
        bail!("--classes names no class");
    }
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
    let (_, frames) = load_frames(&cfg.args.data, &cfg.split_file, &pred, &|| pb.inc(1))?;
    pb.finish_and_clear();
    let report = evaluate(&frames, &cfg.classes);
    print!("{}", eval_table(&report));
    if let Some(path) = &cfg.args.json {
        let json = serde_json::to_vec_pretty(&report)?;
        cu_core::kitti::write_atomic(path, &json)
            .with_context(|| format!("writing the JSON report {}", path.display()))?;
    }
    eprintln!(
        "evaluated {} frames in {:.3} s",
        report.frames,
        start.elapsed().as_secs_f64()
    );
    Ok(ExitCode::SUCCESS)
}
