//! `cu eval`: validate flags, load the split, evaluate, render.

use crate::args::EvalArgs;
use crate::detect::{SplitDetection, detect_split};
use crate::output::{errln, out};
use crate::progress::bar;
use crate::render::diagnosis_table;
use anyhow::{Context, Result, bail};
use cu_eval::bootstrap::{BootstrapConfig, PredSet, Units, bootstrap, compare};
use cu_eval::diagnose::{Diagnosis, diagnose};
use cu_eval::{Class, evaluate, load_split};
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
    for pred in args.pred.iter().chain(&args.compare) {
        if !pred.is_dir() {
            bail!("prediction directory not found: {}", pred.display());
        }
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
    let units = match &cfg.args.groups {
        Some(g) => Units::read_groups(g, ids)?,
        None => Units::frames(ids.len()),
    };
    let boot = cfg.args.bootstrap.map(|resamples| BootstrapConfig {
        resamples,
        seed: cfg.args.seed,
    });
    let b_dir = match (&cfg.args.compare, &cfg.args.compare_model) {
        (None, None) => None,
        (Some(dir), _) => Some(dir.clone()),
        (None, Some(model)) => Some(detect_split(&SplitDetection {
            root: &cfg.args.data,
            split_file: &cfg.split_file,
            ids,
            model: Some(model),
            cache: None,
            quiet: cfg.args.quiet,
        })?),
    };
    let json = if let Some(b_dir) = &b_dir {
        let b = load_split(&cfg.args.data, &cfg.split_file, b_dir, &|| {})?;
        let (a_name, b_name) = (pred.display().to_string(), b_dir.display().to_string());
        let (a, b) = (
            PredSet::new(&a_name, frames),
            PredSet::new(&b_name, &b.frames),
        );
        let c = compare(ids, a, b, &cfg.classes, &units, boot.as_ref())?;
        out!("{c}");
        serde_json::to_vec_pretty(&c)?
    } else if let Some(boot) = &boot {
        let r = bootstrap(frames, &cfg.classes, &units, boot)?;
        out!("{r}");
        serde_json::to_vec_pretty(&r)?
    } else {
        let report = evaluate(frames, &cfg.classes);
        out!("{report}");
        serde_json::to_vec_pretty(&report)?
    };
    if let Some(path) = &cfg.args.json {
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
        frames.len(),
        start.elapsed().as_secs_f64()
    );
    Ok(ExitCode::SUCCESS)
}
