//! `cu calibrate`: validate flags, detect the split when no sidecars are given, call
//! `cu_eval::calibrate`, write and reload the calibrated bundle, print the report's summary.

use crate::detect::{bundle_ref, detect_split};
use crate::output::{errln, out, outln};
use crate::progress::bar;
use anyhow::{Context, Result, bail};
use cu_args::CalibrateArgs;
use cu_core::kitti::ObjectType;
use cu_core::uncertainty_maps::CalibrationMethod;
use cu_eval::calibrate::{CalibrateConfig, calibrate, refuse_val, write_bundle};
use cu_eval::uncertainty::origin::RequiredBundle;
use cu_infer::Bundle;
use cu_infer::run::{SplitDetection, cross_fit_note, fold_bundles};
use std::process::ExitCode;

/// Runs `cu calibrate`.
pub fn run(a: CalibrateArgs, quiet: bool) -> Result<ExitCode> {
    let split_file = cu_core::KittiRoot::open(&a.data)?.split_file(&a.split)?;
    let split = split_file
        .file_stem()
        .map_or_else(|| a.split.clone(), |s| s.to_string_lossy().into_owned());
    if !(a.min_iou > 0.0 && a.min_iou <= 1.0) {
        bail!("--min-iou {} is not in (0, 1]", a.min_iou);
    }
    let method = CalibrationMethod::from(a.method);
    let bundle = Bundle::load(&a.model)?;
    let ids = cu_core::kitti::read_split(&split_file)?;
    // Before any detection runs.
    refuse_val(&a.data, &split, &ids)?;
    let det = match &a.det {
        Some(d) if d.is_dir() => d.clone(),
        Some(d) => bail!("detection directory not found: {}", d.display()),
        None => detect_split(
            &SplitDetection {
                root: &a.data,
                split_file: &split_file,
                ids: &ids,
                model: Some(&a.model),
                cache: a.det_cache.as_deref(),
            },
            quiet,
        )?,
    };
    let folds = fold_bundles(&bundle, &a.model, &a.det_bundles)?;
    let mut dataset = a
        .dataset
        .clone()
        .unwrap_or_else(|| a.data.display().to_string());
    dataset.extend(cross_fit_note(&bundle, &folds));
    let folds: Vec<_> = folds.iter().map(bundle_ref).collect();
    let cfg = CalibrateConfig {
        root: a.data.clone(),
        split: split.clone(),
        split_file: split_file.clone(),
        det_dir: det.clone(),
        dataset,
        method,
        min_iou: a.min_iou,
        classes: bundle
            .model
            .class_names
            .iter()
            .map(|c| ObjectType::parse(c))
            .collect(),
        bundle: RequiredBundle::of(&bundle_ref(&bundle), cu_core::sidecar::DigestLevel::Raw)
            .or_any_of(&folds),
        unmapped: a.unmapped.clone(),
    };
    let pb = bar(ids.len(), "calibrate", quiet);
    let report = calibrate(&cfg, &|| pb.inc(1))
        .with_context(|| format!("cu calibrate on {}", split_file.display()))?;
    pb.finish_and_clear();
    let files = write_bundle(&a.model, &a.out, &report.section)?;
    // The bundle written must load (and so validate) like any other.
    let back = Bundle::load(&a.out).context("the calibrated bundle does not load")?;
    out!("{}", report.summary(&det));
    for f in &files {
        errln!("wrote {}", f.display());
    }
    outln!("calibrated bundle: {}", back.describe());
    Ok(ExitCode::SUCCESS)
}
