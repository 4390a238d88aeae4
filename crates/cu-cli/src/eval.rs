//! `cu eval`: validate flags, load the split, evaluate, render.

use crate::args::EvalArgs;
use crate::detect::{DetectRun, detect_frames};
use crate::progress::bar;
use crate::render::eval_table;
use anyhow::{Context, Result, bail};
use cu_eval::{Class, evaluate, load_frames, resolve_split};
use cu_infer::files::FrameJob;
use std::path::PathBuf;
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
    if !args.data.is_dir() {
        bail!("dataset root is not a directory: {}", args.data.display());
    }
    let split_file = resolve_split(&args.data, &args.split);
    if !split_file.is_file() {
        bail!(
            "split {:?} not found: neither a file nor {}",
            args.split,
            split_file.display()
        );
    }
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

/// Runs `cu detect` on every scan of the split into the cache directory (named on stderr)
/// and returns it. Fails if any frame failed: an evaluation over missing detections would
/// be wrong without saying so.
fn detect_split(cfg: &EvalConfig, ids: &[String]) -> Result<PathBuf> {
    let training = cfg.args.data.join("training");
    let jobs: Vec<FrameJob> = ids
        .iter()
        .map(|id| FrameJob {
            velodyne: training.join("velodyne").join(format!("{id}.bin")),
            calib: training.join("calib").join(format!("{id}.txt")),
        })
        .collect();
    let out = match &cfg.args.det_cache {
        Some(d) => d.clone(),
        None => {
            let bundle = crate::detect::load_bundle(cfg.args.model.as_deref())?;
            let sha: String = bundle.model.sha256.rpn.chars().take(12).collect();
            let split = cfg
                .split_file
                .file_stem()
                .map_or_else(|| "split".to_string(), |s| s.to_string_lossy().into_owned());
            PathBuf::from("cu-cache").join(format!("{split}-{sha}"))
        }
    };
    eprintln!(
        "no --pred: detecting {} frames into {}",
        jobs.len(),
        out.display()
    );
    let summary = detect_frames(&DetectRun {
        jobs: &jobs,
        model: cfg.args.model.as_deref(),
        score_threshold: None,
        sessions: None,
        out: &out,
        quiet: cfg.args.quiet,
        timing: false,
    })?;
    if summary.failed > 0 {
        bail!(
            "detection failed on {} of {} frames (see above); not evaluating: {}",
            summary.failed,
            jobs.len(),
            out.display()
        );
    }
    Ok(out)
}

/// Runs `cu eval`.
pub fn run(args: EvalArgs) -> Result<ExitCode> {
    let cfg = validate(args)?;
    let ids = cu_core::kitti::read_split(&cfg.split_file)?;
    let pred = match &cfg.args.pred {
        Some(p) => p.clone(),
        None => detect_split(&cfg, &ids)?,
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
