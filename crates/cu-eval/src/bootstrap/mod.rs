//! Bootstrap confidence intervals of the KITTI AP, and the paired comparison of two
//! prediction sets on the same frames (`cu eval --bootstrap N [--groups FILE] [--compare B]`).
//!
//! # Resampling
//!
//! A *unit* is a frame, or with a groups file (lines `<frame id> <group>`, such as the
//! drive) a group of frames. A resample draws as many units as there are, uniformly with
//! replacement; it is a count vector `w` over the units, and its AP is, by definition, the
//! AP that [`crate::evaluate`] gives on the frame list in which every frame of unit `u` is
//! repeated `w[u]` times. Resample `b` of seed `s` comes from its own SplitMix64 stream
//! ([`resample_counts`]), so the result depends on the seed only, never on the thread count.
//! The interval is the 2.5 and 97.5 % percentile of the resampled APs (linear interpolation
//! between order statistics, numpy's default).
//!
//! # Why a resample costs no matching
//!
//! For one class, difficulty and metric the devkit's evaluation ([`crate::kitti_ap`]) is:
//!
//! 1. a threshold-free first pass per frame whose true-positive scores, pooled over the
//!    frames and sorted, are thinned to at most 41 thresholds (this depends on the frames
//!    only through the pooled multiset of scores and the total of non-ignored GT boxes);
//! 2. per threshold `t`, per-frame counts of TP, FP (and the AOS similarity), summed.
//!
//! The per-frame counts at `t` depend on `t` only through the set of the frame's
//! detections that do not score below `t` (the matching skips the others, every other input
//! is the frame's own). Every threshold of every resample is one of the first-pass TP
//! scores of the full frame list, the *candidates* `c_0 > c_1 > ...`, so a detection of
//! score `s` takes part at candidate `c_j` exactly when `j >= key(s)`, `key(s)` being the
//! number of candidates above `s`. The counts of a frame at `c_j` are therefore a step
//! function of `j` that changes only at the keys of its detections: [`Prepared`] computes,
//! once, each frame's counts at those keys (as increments) and its first-pass scores (as
//! candidate indices). A resample then sums these with multiplicities `w`, in candidate
//! order: no IoU, no cleaning and no matching. TP and FP are integers, so precision, R40 and
//! R11 equal those of `evaluate` on the duplicated frame list bit for bit; AOS sums floats
//! in another order and agrees to about 1e-13.
//!
//! # Comparison
//!
//! [`compare`] applies the same resamples to both prediction sets (a paired bootstrap) and
//! reports per class, metric, difficulty and R11 / R40 the point difference `B - A`, its
//! interval and the share of resamples where B's AP is strictly above A's. It also lists the
//! GT boxes *found* by one set and not by the other: a non-ignored GT box of the class and
//! difficulty is found when the devkit's first (threshold-free) matching pass pairs it with
//! a valid detection of the class, that is one whose overlap in the metric exceeds the
//! class's minimum overlap (0.7 Car, 0.5 Pedestrian and Cyclist), whatever its score: the
//! boxes whose matches feed the thresholds.

use crate::kitti_ap::{
    Class, Cleaned, Curve, DIFFICULTIES, FrameData, FrameOverlaps, Metric, N_SAMPLE_PTS, ap_r11,
    ap_r40, clean, finish_curve, is_invalid_alpha, statistics,
};
use crate::report::{ApValues, EvalReport, evaluate};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap};
use std::fmt;
use std::path::{Path, PathBuf};

mod compare;
mod prepared;

pub use compare::*;
pub use prepared::*;

/// Errors of the bootstrap and the comparison.
#[derive(Debug, thiserror::Error)]
pub enum BootstrapError {
    /// The groups file cannot be read.
    #[error("reading the groups file {}: {source}", path.display())]
    Io {
        /// The groups file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A line of the groups file is not `<frame id> <group>`.
    #[error("{msg}: {}:{line}", path.display())]
    GroupsLine {
        /// The groups file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        msg: String,
    },
    /// A frame of the split has no group.
    #[error(
        "frame {id:?} of the split is not in the groups file {} ({missing} frames of the split are missing)",
        path.display()
    )]
    GroupsMissing {
        /// The groups file.
        path: PathBuf,
        /// The first missing frame id, in split order.
        id: String,
        /// How many frames of the split are missing.
        missing: usize,
    },
    /// The frames and the units (or the two prediction sets) do not describe the same frames.
    #[error("{what}: {found} frames where {expected} were expected")]
    FrameCount {
        /// What was counted.
        what: &'static str,
        /// The count expected.
        expected: usize,
        /// The count found.
        found: usize,
    },
    /// The two prediction sets have different ground truth for a frame.
    #[error("the two prediction sets have different ground truth for frame {frame}")]
    GroundTruthDiffers {
        /// 0-based frame index.
        frame: usize,
    },
    /// Zero resamples were asked for.
    #[error("the bootstrap needs at least one resample")]
    NoResamples,
}

/// The units a resample draws: single frames, or groups of frames.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Units {
    /// Unit of each frame (0-based, numbered in order of first appearance in the split).
    of_frame: Vec<u32>,
    /// Number of units.
    n: usize,
    /// Whether the units are groups from a file.
    grouped: bool,
}

impl Units {
    /// Every frame its own unit.
    pub fn frames(n_frames: usize) -> Self {
        Self {
            of_frame: (0..n_frames as u32).collect(),
            n: n_frames,
            grouped: false,
        }
    }

    /// Groups from a file of lines `<frame id> <group>` for the frames `ids` (in split
    /// order). Blank lines and lines starting with `#` are skipped; ids of the file that are
    /// not in the split are ignored.
    ///
    /// # Errors
    /// [`BootstrapError::Io`] if the file cannot be read, otherwise as [`Units::parse_groups`].
    pub fn read_groups(path: &Path, ids: &[String]) -> Result<Self, BootstrapError> {
        let text = std::fs::read_to_string(path).map_err(|source| BootstrapError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::parse_groups(&text, path, ids)
    }

    /// Groups from the text of a groups file (`path` names it in errors); see
    /// [`Units::read_groups`].
    ///
    /// # Errors
    /// [`BootstrapError::GroupsLine`] for a line that is not two fields or that repeats a
    /// frame id, [`BootstrapError::GroupsMissing`] if a frame of `ids` has no group.
    pub fn parse_groups(text: &str, path: &Path, ids: &[String]) -> Result<Self, BootstrapError> {
        let mut group_of: HashMap<&str, (&str, usize)> = HashMap::new();
        for (i, raw) in text.lines().enumerate() {
            let line = raw.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let bad = |msg: String| BootstrapError::GroupsLine {
                path: path.to_path_buf(),
                line: i + 1,
                msg,
            };
            let fields: Vec<&str> = line.split_whitespace().collect();
            let [id, group] = fields[..] else {
                return Err(bad(format!(
                    "expected two fields `<frame id> <group>`, found {}",
                    fields.len()
                )));
            };
            if let Some((_, first)) = group_of.insert(id, (group, i + 1)) {
                return Err(bad(format!(
                    "frame id {id:?} is listed twice (first at line {first})"
                )));
            }
        }
        let mut number: HashMap<&str, u32> = HashMap::new();
        let mut of_frame = Vec::with_capacity(ids.len());
        let mut missing = ids.iter().filter(|id| !group_of.contains_key(id.as_str()));
        if let Some(id) = missing.next() {
            return Err(BootstrapError::GroupsMissing {
                path: path.to_path_buf(),
                id: id.clone(),
                missing: 1 + missing.count(),
            });
        }
        for id in ids {
            if let Some(&(g, _)) = group_of.get(id.as_str()) {
                let next = number.len() as u32;
                of_frame.push(*number.entry(g).or_insert(next));
            }
        }
        Ok(Self {
            of_frame,
            n: number.len(),
            grouped: true,
        })
    }

    /// Number of units.
    pub fn len(&self) -> usize {
        self.n
    }

    /// Whether there is no unit.
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// Number of frames.
    pub fn n_frames(&self) -> usize {
        self.of_frame.len()
    }

    /// The unit of frame `frame` (0-based, split order).
    pub fn unit_of(&self, frame: usize) -> usize {
        self.of_frame[frame] as usize
    }

    /// Whether the units are groups (from a groups file) rather than frames.
    pub fn is_grouped(&self) -> bool {
        self.grouped
    }

    /// The multiplicity of each frame under unit counts `counts`.
    pub fn frame_counts(&self, counts: &[u32]) -> Vec<u32> {
        self.of_frame.iter().map(|&u| counts[u as usize]).collect()
    }
}

/// SplitMix64 (Steele, Lea and Flood 2014): a small, fully specified generator, so that a
/// seed gives the same resamples with any build and any thread count.
struct SplitMix64(u64);

impl SplitMix64 {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        mix64(self.0)
    }

    /// Uniform in `0..n` (`n > 0`), unbiased (Lemire's multiply-and-reject).
    fn below(&mut self, n: u64) -> u64 {
        let reject = n.wrapping_neg() % n;
        loop {
            let m = u128::from(self.next()) * u128::from(n);
            if (m as u64) >= reject {
                return (m >> 64) as u64;
            }
        }
    }
}

fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The unit counts of resample `index` of `seed`: `n_units` draws, uniform with
/// replacement, from a SplitMix64 stream of its own (so resamples can be made in any order,
/// on any thread).
pub fn resample_counts(n_units: usize, seed: u64, index: usize) -> Vec<u32> {
    let mut rng = SplitMix64(mix64(seed) ^ mix64((index as u64).wrapping_add(0x5EED)));
    let mut counts = vec![0u32; n_units];
    for _ in 0..n_units {
        counts[rng.below(n_units as u64) as usize] += 1;
    }
    counts
}

/// The resampling of a bootstrap.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BootstrapConfig {
    /// Number of resamples (at least 1).
    pub resamples: usize,
    /// Seed of the resamples.
    pub seed: u64,
}

/// How the intervals were made (the `bootstrap` object of the JSON report).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BootstrapInfo {
    /// Number of resamples.
    pub resamples: usize,
    /// Seed.
    pub seed: u64,
    /// What a resample draws: `frame` or `group`.
    pub unit: String,
    /// Number of units drawn per resample.
    pub units: usize,
    /// Coverage of the intervals (0.95).
    pub level: f64,
    /// How the interval is read off the resamples.
    pub method: String,
}

impl BootstrapInfo {
    pub(crate) fn new(cfg: &BootstrapConfig, units: &Units) -> Self {
        Self {
            resamples: cfg.resamples,
            seed: cfg.seed,
            unit: if units.is_grouped() { "group" } else { "frame" }.to_string(),
            units: units.len(),
            level: LEVEL,
            method: "percentile".to_string(),
        }
    }
}

/// Coverage of the intervals.
pub const LEVEL: f64 = 0.95;

/// Percentile intervals of one class and metric, `[lo, hi]` for easy, moderate and hard.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ApIntervals {
    /// Intervals of the R11 AP.
    #[serde(rename = "R11")]
    pub r11: [[f64; 2]; 3],
    /// Intervals of the R40 AP.
    #[serde(rename = "R40")]
    pub r40: [[f64; 2]; 3],
}

/// Intervals by class name and metric name (`bbox`, `bev`, `3d`, `aos`), as [`EvalReport::ap`].
pub type IntervalMap = BTreeMap<String, BTreeMap<String, ApIntervals>>;

/// The `q`-quantile of sorted values, linear between order statistics (numpy's default).
fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let pos = q * (sorted.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = (lo + 1).min(sorted.len() - 1);
    let frac = pos - lo as f64;
    sorted[lo] + (sorted[hi] - sorted[lo]) * frac
}

/// The central [`LEVEL`] interval of `values` (NaN values dropped).
pub(crate) fn interval(values: impl Iterator<Item = f64>) -> [f64; 2] {
    let mut v: Vec<f64> = values.filter(|x| !x.is_nan()).collect();
    v.sort_by(f64::total_cmp);
    let tail = (1.0 - LEVEL) / 2.0;
    [quantile(&v, tail), quantile(&v, 1.0 - tail)]
}

fn interval_map(classes: &[Class], aos: bool, samples: &[Vec<f64>]) -> IntervalMap {
    let mut out = BTreeMap::new();
    for (ci, class) in classes.iter().enumerate() {
        let mut per = BTreeMap::new();
        for (mi, name) in METRIC_NAMES.iter().enumerate() {
            if mi == 3 && !aos {
                continue;
            }
            let iv = |r: usize| {
                [0, 1, 2].map(|d| interval(samples.iter().map(|s| s[flat_index(ci, mi, r, d)])))
            };
            per.insert(
                (*name).to_string(),
                ApIntervals {
                    r11: iv(0),
                    r40: iv(1),
                },
            );
        }
        out.insert(class.name().to_string(), per);
    }
    out
}

/// An evaluation report with (optionally) the bootstrap intervals of its APs. Serialises as
/// the [`EvalReport`] JSON (same keys, `ap` unchanged) plus `"interval": {"<class>":
/// {"<metric>": {"R11": [[lo, hi], x3], "R40": [...]}}}` and `"bootstrap": {...}`
/// ([`BootstrapInfo`]) when there are intervals.
#[derive(Debug, Clone, Serialize)]
pub struct IntervalReport {
    /// The point estimates: the evaluation of the frames as they are.
    #[serde(flatten)]
    pub report: EvalReport,
    /// 95 % percentile intervals, keyed as `report.ap`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub interval: Option<IntervalMap>,
    /// How the intervals were made.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub bootstrap: Option<BootstrapInfo>,
}

impl fmt::Display for IntervalReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        crate::report::write_table(f, &self.report, self.interval.as_ref())
    }
}

fn check_resamples(cfg: &BootstrapConfig) -> Result<(), BootstrapError> {
    if cfg.resamples == 0 {
        return Err(BootstrapError::NoResamples);
    }
    Ok(())
}

/// Evaluates `frames` (as [`crate::evaluate`]) and adds the bootstrap intervals of every AP.
///
/// # Errors
/// [`BootstrapError::NoResamples`] for zero resamples, [`BootstrapError::FrameCount`] if
/// `units` is not over `frames`.
pub fn bootstrap(
    frames: &[FrameData],
    classes: &[Class],
    units: &Units,
    cfg: &BootstrapConfig,
) -> Result<IntervalReport, BootstrapError> {
    check_resamples(cfg)?;
    let prep = Prepared::new(frames, classes, units)?;
    let samples = prep.resampled(cfg);
    Ok(IntervalReport {
        report: evaluate(frames, classes),
        interval: Some(interval_map(&prep.classes, prep.aos, &samples)),
        bootstrap: Some(BootstrapInfo::new(cfg, units)),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_interpolate_like_numpy() {
        let v = [1.0, 2.0, 3.0, 4.0, 5.0];
        assert_eq!(quantile(&v, 0.0), 1.0);
        assert_eq!(quantile(&v, 1.0), 5.0);
        assert_eq!(quantile(&v, 0.5), 3.0);
        // numpy.percentile([1, 2, 3, 4, 5], 2.5) = 1.1
        assert!((quantile(&v, 0.025) - 1.1).abs() < 1e-12);
        assert!(quantile(&[], 0.5).is_nan());
        assert_eq!(interval([2.0, f64::NAN, 2.0].into_iter()), [2.0, 2.0]);
    }

    #[test]
    fn resamples_draw_every_unit_count_and_are_seeded() {
        let a = resample_counts(100, 3, 7);
        assert_eq!(a.iter().sum::<u32>(), 100);
        assert_eq!(a, resample_counts(100, 3, 7));
        assert_ne!(a, resample_counts(100, 3, 8));
        assert_ne!(a, resample_counts(100, 4, 7));
        // Roughly Poisson(1): about 37 % of the units are not drawn.
        let zeros = (0..50)
            .map(|b| {
                resample_counts(100, 0, b)
                    .iter()
                    .filter(|&&c| c == 0)
                    .count()
            })
            .sum::<usize>() as f64
            / 5000.0;
        assert!((zeros - 0.366).abs() < 0.03, "{zeros}");
        assert!(resample_counts(0, 0, 0).is_empty());
    }

    #[test]
    fn groups_parse_and_errors_name_file_and_line() {
        let ids: Vec<String> = ["000", "001", "002"].map(String::from).to_vec();
        let p = Path::new("g.txt");
        let u =
            Units::parse_groups("# drives\n001 d2\n000 d1\n\n002 d2\n999 d9\n", p, &ids).unwrap();
        assert_eq!((u.len(), u.n_frames(), u.is_grouped()), (2, 3, true));
        assert_eq!((u.unit_of(0), u.unit_of(1), u.unit_of(2)), (0, 1, 1));
        assert_eq!(u.frame_counts(&[2, 0]), [2, 0, 0]);
        let e = Units::parse_groups("000 d1\n001\n", p, &ids).unwrap_err();
        assert!(e.to_string().ends_with("g.txt:2"), "{e}");
        let e = Units::parse_groups("000 d1\n000 d2\n", p, &ids).unwrap_err();
        assert!(
            e.to_string().contains("listed twice (first at line 1)"),
            "{e}"
        );
        let e = Units::parse_groups("000 d1\n", p, &ids).unwrap_err();
        assert!(
            e.to_string().contains("\"001\"") && e.to_string().contains("g.txt (2 frames"),
            "{e}"
        );
        let e = Units::read_groups(Path::new("/nonexistent/g.txt"), &ids).unwrap_err();
        assert!(e.to_string().contains("/nonexistent/g.txt"), "{e}");
    }
}
