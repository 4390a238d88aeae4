//! `cu eval`: validate flags, load the split (detecting it first without `--pred`),
//! evaluate (or bootstrap, or compare), print cu-eval's reports.

use crate::detect::detect_split;
use crate::output::{errln, out};
use crate::progress::bar;
use anyhow::{Context, Result, bail};
use cu_args::EvalArgs;
use cu_eval::bootstrap::{BootstrapConfig, PredSet, Units, bootstrap, compare};
use cu_eval::diagnose::{Diagnosis, diagnose};
use cu_eval::{Class, evaluate, load_split};
use cu_infer::run::SplitDetection;
use std::process::ExitCode;
use std::time::Instant;

/// Runs `cu eval`: every flag is checked before any detection runs.
pub fn run(a: EvalArgs, quiet: bool) -> Result<ExitCode> {
    let classes = Class::parse_list(&a.classes)?;
    let split_file = cu_core::KittiRoot::open(&a.data)?.split_file(&a.split)?;
    for pred in a.pred.iter().chain(&a.compare) {
        if !pred.is_dir() {
            bail!("prediction directory not found: {}", pred.display());
        }
    }
    let ids = cu_core::kitti::read_split(&split_file)?;
    let detection = SplitDetection {
        root: &a.data,
        split_file: &split_file,
        ids: &ids,
        model: a.model.as_deref(),
        cache: a.det_cache.as_deref(),
    };
    let pred = match &a.pred {
        Some(p) => p.clone(),
        None => detect_split(&detection, quiet)?,
    };
    let start = Instant::now();
    let pb = bar(ids.len(), "loading", quiet);
    let split = load_split(&a.data, &split_file, &pred, &|| pb.inc(1))?;
    let (ids, frames) = (&split.ids, &split.frames);
    pb.finish_and_clear();
    for w in &split.warnings {
        errln!("cu: warning: {w}");
    }
    let units = match &a.boot.groups {
        Some(g) => Units::read_groups(g, ids)?,
        None => Units::frames(ids.len()),
    };
    let boot = a.boot.bootstrap.map(|resamples| BootstrapConfig {
        resamples,
        seed: a.boot.seed,
    });
    let b_dir = match (&a.compare, &a.compare_model) {
        (None, None) => None,
        (Some(dir), _) => Some(dir.clone()),
        (None, Some(model)) => {
            let b = SplitDetection {
                model: Some(model),
                cache: None,
                ..detection
            };
            Some(detect_split(&b, quiet)?)
        }
    };
    let json = if let Some(b_dir) = &b_dir {
        let b = load_split(&a.data, &split_file, b_dir, &|| {})?;
        let (a_name, b_name) = (pred.display().to_string(), b_dir.display().to_string());
        let (set_a, set_b) = (
            PredSet::new(&a_name, frames),
            PredSet::new(&b_name, &b.frames),
        );
        let c = compare(ids, set_a, set_b, &classes, &units, boot.as_ref())?;
        out!("{c}");
        serde_json::to_vec_pretty(&c)?
    } else if let Some(boot) = &boot {
        let r = bootstrap(frames, &classes, &units, boot)?;
        out!("{r}");
        serde_json::to_vec_pretty(&r)?
    } else {
        let mut report = evaluate(frames, &classes);
        if a.loose {
            report.add_loose(frames);
        }
        out!("{report}");
        serde_json::to_vec_pretty(&report)?
    };
    if let Some(path) = &a.json {
        cu_core::kitti::write_atomic(path, &json)
            .with_context(|| format!("writing the JSON report {}", path.display()))?;
    }
    if let Some(path) = &a.diagnose {
        let all: Vec<Diagnosis> = classes.iter().map(|&c| diagnose(ids, frames, c)).collect();
        for d in &all {
            out!("{d}");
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
