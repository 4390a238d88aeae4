//! `cu synth`: flags -> `cu_sim::SynthConfig` -> `cu_sim::synthesize`.

use crate::args::SynthArgs;
use crate::output::outln;
use crate::progress::bar;
use anyhow::Result;
use cu_sim::layout::load_layouts;
use cu_sim::{FrameSelection, SynthConfig, default_calib, synthesize_until};
use std::process::ExitCode;
use std::time::Instant;

/// Runs `cu synth`.
pub fn run(a: SynthArgs) -> Result<ExitCode> {
    let mut cfg = SynthConfig::new(&a.out);
    cfg.frames = a.frames;
    cfg.seed = a.seed;
    cfg.val_fraction = a.val_fraction;
    cfg.overwrite = a.overwrite;
    cfg.labels.noise = a.label_noise;
    cfg.only = a.only.as_deref().map(FrameSelection::parse).transpose()?;
    if let Some(dir) = &a.layouts {
        cfg.layouts = load_layouts(dir, &default_calib()?)?;
    }
    cfg.validate()?;
    let total = cfg.selected_frames()?.len();
    let start = Instant::now();
    let pb = bar(total, "synth", a.quiet);
    let report = synthesize_until(&cfg, crate::interrupt::flag(), &|done, _| {
        pb.set_position(done as u64)
    })?;
    pb.finish_and_clear();
    let secs = start.elapsed().as_secs_f64();
    if let Some(dir) = &a.layouts {
        outln!(
            "layouts: {} label files of {} (frame i takes file i mod {})",
            cfg.layouts.len(),
            dir.display(),
            cfg.layouts.len()
        );
    }
    outln!(
        "wrote {} frames ({} train, {} val) to {} in {:.1} s ({:.1} frames/s)",
        report.frames,
        report.train,
        report.val,
        report.out.display(),
        secs,
        report.frames as f64 / secs.max(1e-9)
    );
    outln!(
        "{:.0} points per scan on average",
        report.points as f64 / report.frames.max(1) as f64
    );
    if let Some(spec) = &a.only {
        outln!(
            "--only {spec}: {} of the {} frames of the dataset; lists ImageSets/{{{}}}.txt",
            report.frames,
            cfg.frames,
            report.lists.join(",")
        );
    }
    for (k, n) in &report.objects {
        outln!("  {k:<15} {n:>7}");
    }
    Ok(ExitCode::SUCCESS)
}
