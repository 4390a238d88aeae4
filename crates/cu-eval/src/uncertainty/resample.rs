//! The bootstrap resamples of detection records shared by [`super::claims_ci`] and
//! [`super::recalibrated::intervals`]: records grouped by the split's frames, and a resample's
//! records (each drawn frame's, as often as its unit was drawn; the draws of `cu eval
//! --bootstrap`, [`resample_counts`]).

use super::stats::DetectionRecord;
use crate::bootstrap::{BootstrapConfig, Units, resample_counts};
use std::collections::HashMap;

/// The records of the split's frames `ids`, one list per frame in split order; records of
/// frames not in `ids` are left out.
pub(crate) fn by_frame<'r>(
    records: impl IntoIterator<Item = &'r DetectionRecord>,
    ids: &[String],
) -> Vec<Vec<&'r DetectionRecord>> {
    let pos: HashMap<&str, usize> = ids
        .iter()
        .enumerate()
        .map(|(i, id)| (id.as_str(), i))
        .collect();
    let mut out: Vec<Vec<&DetectionRecord>> = vec![Vec::new(); ids.len()];
    for r in records {
        if let Some(&i) = pos.get(r.frame.as_str()) {
            out[i].push(r);
        }
    }
    out
}

/// The records of resample `b` of `units` under `cfg`: each frame's records of `by_frame`, as
/// often as the frame was drawn.
pub(crate) fn drawn<'r>(
    by_frame: &[Vec<&'r DetectionRecord>],
    units: &Units,
    cfg: &BootstrapConfig,
    b: usize,
) -> Vec<&'r DetectionRecord> {
    let counts = units.frame_counts(&resample_counts(units.len(), cfg.seed, b));
    let mut out = Vec::new();
    for (f, &n) in counts.iter().enumerate() {
        for _ in 0..n {
            out.extend(by_frame[f].iter().copied());
        }
    }
    out
}
