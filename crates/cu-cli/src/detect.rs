//! `cu detect`: flags -> `cu_infer::run::detect_scans` -> summary; and the printing of the
//! detection that `cu eval`, `cu explain` and `cu calibrate` run first
//! (`cu_infer::run::detect_split`).

use crate::output::{errln, out, outln};
use crate::progress::bar;
use anyhow::Result;
use cu_args::DetectArgs;
use cu_infer::run::{self, FramesRun, ScanDetection, SplitDetection};
use cu_infer::{Bundle, FrameReport};
use indicatif::ProgressBar;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::OnceLock;

/// Prints the model a run starts (stderr) and draws its progress bar.
struct Shown {
    quiet: bool,
    bar: OnceLock<ProgressBar>,
}

impl Shown {
    fn new(quiet: bool) -> Self {
        Self {
            quiet,
            bar: OnceLock::new(),
        }
    }
    fn finish(&self) {
        if let Some(b) = self.bar.get() {
            b.finish_and_clear();
        }
    }
}

impl run::Observer for Shown {
    fn started(&self, model: &str, note: Option<&str>) {
        errln!("model: {model}");
        if let Some(note) = note {
            errln!("cu: note: {note}");
        }
    }
    fn detecting(&self, frames: usize) {
        let _ = self.bar.set(bar(frames, "detect", self.quiet));
    }
    fn frame_done(&self, _: &FrameReport) {
        if let Some(b) = self.bar.get() {
            b.inc(1);
        }
    }
}

/// Reports each failed frame once on stderr and prints the run's summary line (and the stage
/// times with `timing`).
fn print_run(r: &FramesRun, timing: bool) {
    for (id, e) in r.failures() {
        errln!("cu: error: frame {id}: {e}");
    }
    outln!("{r}");
    if timing {
        out!("{}", r.stage_table());
    }
}

/// The bundle as the analysis of `cu explain` and `cu calibrate` knows it.
pub fn bundle_ref(b: &Bundle) -> cu_eval::uncertainty::origin::BundleRef {
    cu_eval::uncertainty::origin::BundleRef {
        source: b.source.display().to_string(),
        digest: b.digest.clone(),
        calibration: b.model.calibration.clone(),
    }
}

/// Brings the split's detection cache up to date (`cu_infer::run::detect_split`), prints
/// what it did and returns its directory. Fails if any frame failed: an analysis over
/// missing detections would be wrong without saying so.
pub fn detect_split(s: &SplitDetection<'_>, quiet: bool) -> Result<PathBuf> {
    let shown = Shown::new(quiet);
    let d = run::detect_split(s, crate::interrupt::flag(), &shown)?;
    shown.finish();
    errln!("{d}");
    if !d.run.reports.is_empty() {
        print_run(&d.run, false);
    }
    Ok(d.into_dir(crate::interrupt::requested())?)
}

/// Runs `cu detect`.
pub fn run(a: DetectArgs, quiet: bool) -> Result<ExitCode> {
    let shown = Shown::new(quiet);
    let scans = ScanDetection {
        scans: &a.scans,
        calib: a.calib.as_deref(),
        model: a.model.as_deref(),
        score_threshold: a.score_threshold,
        sessions: a.jobs,
        out: &a.out,
    };
    let r = run::detect_scans(&scans, crate::interrupt::flag(), &shown)?;
    shown.finish();
    print_run(&r, a.timing);
    Ok(if r.summary.failed > 0 {
        ExitCode::from(2)
    } else {
        ExitCode::SUCCESS
    })
}
