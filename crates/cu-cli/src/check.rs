//! `cu check`: flags -> `cu_eval::check::check_split` -> printed summary.

use crate::output::{errln, out};
use crate::progress::bar;
use anyhow::Result;
use cu_args::CheckArgs;
use cu_core::kitti::read_split;
use cu_eval::check::check_split;
use std::process::ExitCode;

/// Runs `cu check`: all frames are read (in parallel); every bad file is reported, and the
/// exit code is 2 if any was bad.
pub fn run(args: CheckArgs, quiet: bool) -> Result<ExitCode> {
    let split_file = cu_core::KittiRoot::open(&args.data)?.split_file(&args.split)?;
    let ids = read_split(&split_file)?;
    if ids.is_empty() {
        anyhow::bail!("the split lists no frame: {}", split_file.display());
    }
    let root = cu_core::KittiRoot::new(&args.data);
    let pb = bar(ids.len(), "checking", quiet);
    let r = check_split(&root, &ids, crate::interrupt::flag(), &|| pb.inc(1));
    pb.finish_and_clear();
    for b in &r.bad {
        for e in &b.errors {
            errln!("cu: error: {e}");
        }
    }
    out!("{}", r.summary(&split_file));
    if r.skipped > 0 {
        errln!("cu: interrupted: {} frame(s) not checked", r.skipped);
        return Ok(ExitCode::from(130));
    }
    Ok(if r.bad.is_empty() {
        ExitCode::SUCCESS
    } else {
        errln!("cu: {} frame(s) failed", r.bad.len());
        ExitCode::from(2)
    })
}
