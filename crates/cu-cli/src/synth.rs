//! `cu synth`: flags -> `cu_sim::SynthConfig` -> `cu_sim::synthesize_until` -> `cu_sim::Summary`.

use crate::output::out;
use crate::progress::bar;
use anyhow::Result;
use cu_args::SynthArgs;
use cu_sim::layout::load_layouts;
use cu_sim::{FrameSelection, Summary, SynthConfig, default_calib, synthesize_until};
use std::process::ExitCode;
use std::time::Instant;

/// Runs `cu synth`.
pub fn run(a: SynthArgs, quiet: bool) -> Result<ExitCode> {
    let mut cfg = SynthConfig::new(&a.out);
    cfg.frames = a.frames;
    cfg.seed = a.seed;
    cfg.val_fraction = a.val_fraction;
    cfg.overwrite = a.overwrite;
    cfg.labels.noise = a.label_noise;
    cfg.labels.car_roof_gap = a.car_roof_gap;
    cfg.only = a.only.as_deref().map(FrameSelection::parse).transpose()?;
    if let Some(dir) = &a.layouts {
        cfg.layouts = load_layouts(dir, &default_calib()?)?;
    }
    cfg.validate()?;
    let start = Instant::now();
    let pb = bar(cfg.selected_frames()?.len(), "synth", quiet);
    let report = synthesize_until(&cfg, crate::interrupt::flag(), &|done, _| {
        pb.set_position(done as u64)
    })?;
    pb.finish_and_clear();
    let (layouts_dir, only) = (a.layouts.as_deref(), a.only.as_deref());
    let seconds = start.elapsed().as_secs_f64();
    out!(
        "{}",
        Summary {
            report: &report,
            cfg: &cfg,
            layouts_dir,
            only,
            seconds
        }
    );
    Ok(ExitCode::SUCCESS)
}
