//! What `cu synth` prints after a run: [`Summary`], the [`SynthReport`] with the run's
//! configuration and time, as text.

use crate::{SynthConfig, SynthReport};
use std::fmt;
use std::path::Path;

/// A finished [`crate::synthesize_until`] run, for printing: what was written, at what rate,
/// from which layouts, and the label lines per type.
#[derive(Debug, Clone, Copy)]
pub struct Summary<'a> {
    /// What the run wrote.
    pub report: &'a SynthReport,
    /// The configuration it ran.
    pub cfg: &'a SynthConfig,
    /// The KITTI root the layouts were read from (with [`SynthConfig::layouts`]).
    pub layouts_dir: Option<&'a Path>,
    /// The `--only` text the selection was parsed from (with [`SynthConfig::only`]).
    pub only: Option<&'a str>,
    /// The run's wall time, seconds.
    pub seconds: f64,
}

impl fmt::Display for Summary<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let (r, cfg) = (self.report, self.cfg);
        if let Some(dir) = self.layouts_dir {
            let n = cfg.layouts.len();
            writeln!(
                f,
                "layouts: {n} label files of {} (frame i takes file i mod {n})",
                dir.display()
            )?;
        }
        writeln!(
            f,
            "wrote {} frames ({} train, {} val) to {} in {:.1} s ({:.1} frames/s)",
            r.frames,
            r.train,
            r.val,
            r.out.display(),
            self.seconds,
            r.frames as f64 / self.seconds.max(1e-9)
        )?;
        writeln!(
            f,
            "{:.0} points per scan on average",
            r.points as f64 / r.frames.max(1) as f64
        )?;
        if let Some(spec) = self.only {
            writeln!(
                f,
                "--only {spec}: {} of the {} frames of the dataset; lists ImageSets/{{{}}}.txt",
                r.frames,
                cfg.frames,
                r.lists.join(",")
            )?;
        }
        for (k, n) in &r.objects {
            writeln!(f, "  {k:<15} {n:>7}")?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::BTreeMap;

    #[test]
    fn summary_names_the_rate_the_selection_and_each_type() {
        let report = SynthReport {
            out: "/tmp/s".into(),
            frames: 4,
            train: 2,
            val: 2,
            lists: vec!["train".into(), "val".into(), "val2".into()],
            points: 400,
            objects: BTreeMap::from([("Car".to_string(), 7)]),
        };
        let mut cfg = SynthConfig::new("/tmp/s");
        cfg.frames = 10;
        let text = Summary {
            report: &report,
            cfg: &cfg,
            layouts_dir: None,
            only: Some("val:2"),
            seconds: 2.0,
        }
        .to_string();
        assert_eq!(
            text,
            "wrote 4 frames (2 train, 2 val) to /tmp/s in 2.0 s (2.0 frames/s)\n\
             100 points per scan on average\n\
             --only val:2: 4 of the 10 frames of the dataset; lists ImageSets/{train,val,val2}.txt\n  \
             Car                   7\n"
        );
    }
}
