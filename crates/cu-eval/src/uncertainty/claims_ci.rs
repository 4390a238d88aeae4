//! The paper's three claims with bootstrap intervals, and a verdict that the sample size can
//! support: "holds", "does not hold" or "undecided at this sample size".
//!
//! A resample draws the split's frames (or whole groups of frames, e.g. drives, with
//! [`Units::read_groups`]) with replacement, the same draws as `cu eval --bootstrap`
//! ([`crate::bootstrap::resample_counts`]); each claim's statistics are recomputed on the
//! records of the drawn frames, repeated as often as drawn ([`stats::claims_of`]). The
//! statistics and their rules:
//!
//! - claim 1, variance grows with distance beyond 10 m: the least-squares slope of each
//!   component's variance (x, y, z) against distance. Holds when the interval of every slope
//!   lies above 0, does not hold when the interval of one lies below 0.
//! - claim 2, total variance falls as IoU rises: Pearson's r over all detections. Holds when
//!   its interval lies below 0, does not hold when it lies above.
//! - claim 3, confident corners on the dense side: the share of boxes whose corner nearest the
//!   points is the least uncertain, minus chance (1/8), and the median KLD-UD minus that of
//!   uniform corner variances. Holds when the first interval lies above 0 and the second
//!   below; does not hold when the first lies below 0 or the second above.
//!
//! Otherwise the verdict is undecided: the interval contains 0.

use super::resample;
use super::stats::{self, DetectionRecord};
use crate::bootstrap::{BootstrapConfig, BootstrapInfo, Units, interval};
use serde::{Deserialize, Serialize};

/// What the intervals say about a claim.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Verdict {
    /// Every interval is on the claim's side of 0.
    Holds,
    /// An interval is on the other side of 0.
    DoesNotHold,
    /// An interval contains 0 (or a statistic is undefined).
    Undecided,
}

impl Verdict {
    /// The verdict in words.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Holds => "holds",
            Self::DoesNotHold => "does not hold",
            Self::Undecided => "undecided at this sample size",
        }
    }
}

/// A statistic on the whole sample and its percentile interval over the resamples.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StatInterval {
    /// On the whole sample (`None`: undefined there).
    pub value: Option<f64>,
    /// The central 95 % of the resamples where it is defined (NaN when it never is; JSON
    /// writes NaN as `null`, which reads back as NaN).
    #[serde(deserialize_with = "nan_from_null")]
    pub interval: [f64; 2],
}

/// `[f64; 2]` with `null` for NaN (as serde_json writes a NaN).
fn nan_from_null<'de, D: serde::Deserializer<'de>>(d: D) -> Result<[f64; 2], D::Error> {
    let v = <[Option<f64>; 2]>::deserialize(d)?;
    Ok(v.map(|x| x.unwrap_or(f64::NAN)))
}

impl StatInterval {
    fn above(&self) -> bool {
        self.interval[0] > 0.0
    }
    fn below(&self) -> bool {
        self.interval[1] < 0.0
    }
}

/// One claim's verdict and the intervals it rests on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClaimInterval {
    /// The verdict.
    pub verdict: Verdict,
    /// The statistics, by name.
    pub stats: Vec<(String, StatInterval)>,
}

impl ClaimInterval {
    /// The statistics as `name value [lo, hi]; ...` (4 decimals; `-` for an undefined value).
    pub fn stats_text(&self) -> String {
        self.stats
            .iter()
            .map(|(n, v)| {
                let value = v
                    .value
                    .map_or_else(|| "-".to_string(), |x| format!("{x:.4}"));
                format!("{n} {value} [{:.4}, {:.4}]", v.interval[0], v.interval[1])
            })
            .collect::<Vec<_>>()
            .join("; ")
    }
}

/// The three claims with intervals (`summary.json`'s `claims_interval`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClaimsWithIntervals {
    /// How the resamples were drawn.
    pub bootstrap: BootstrapInfo,
    /// Claim 1: slopes of the x, y, z variance against distance beyond 10 m, m^2 per m.
    pub variance_grows_with_distance: ClaimInterval,
    /// Claim 2: Pearson's r of total variance against IoU, all detections.
    pub variance_falls_with_iou: ClaimInterval,
    /// Claim 3: share nearest-is-least-uncertain minus 1/8; median KLD-UD minus uniform's.
    pub confident_corners_on_dense_side: ClaimInterval,
}

impl ClaimsWithIntervals {
    /// The claims in the paper's order, each with its name in words.
    pub fn named(&self) -> [(&'static str, &ClaimInterval); 3] {
        [
            (
                "variance grows with distance",
                &self.variance_grows_with_distance,
            ),
            (
                "total variance falls with IoU",
                &self.variance_falls_with_iou,
            ),
            (
                "confident corners on the dense side",
                &self.confident_corners_on_dense_side,
            ),
        ]
    }
}

/// The six statistics of one sample (see the [module docs](self)).
fn statistics(records: &[&DetectionRecord]) -> [Option<f64>; 6] {
    let c = stats::claims_of(records);
    let d = &c.variance_grows_with_distance.per_component;
    let k = &c.confident_corners_on_dense_side;
    [
        d[0].slope,
        d[1].slope,
        d[2].slope,
        c.variance_falls_with_iou.all.r,
        k.share_nearest_is_least_uncertain.map(|s| s - k.chance),
        k.median_kld_ud
            .zip(k.median_kld_ud_uniform)
            .map(|(m, u)| m - u),
    ]
}

/// The claims of `records` (of the split's frames `ids`, in split order) with intervals
/// over `cfg.resamples` resamples of `units`. Records of frames not in `ids` are ignored.
pub fn claims_with_intervals(
    records: &[DetectionRecord],
    ids: &[String],
    units: &Units,
    cfg: &BootstrapConfig,
) -> ClaimsWithIntervals {
    let by_frame = resample::by_frame(records, ids);
    let all: Vec<&DetectionRecord> = by_frame.iter().flatten().copied().collect();
    let point = statistics(&all);
    let samples: Vec<[Option<f64>; 6]> = (0..cfg.resamples)
        .map(|b| statistics(&resample::drawn(&by_frame, units, cfg, b)))
        .collect();
    let si: [StatInterval; 6] = std::array::from_fn(|k| StatInterval {
        value: point[k],
        interval: interval(samples.iter().map(|s| s[k].unwrap_or(f64::NAN))),
    });
    let named = |names: &[&str], from: usize| -> Vec<(String, StatInterval)> {
        names
            .iter()
            .enumerate()
            .map(|(j, n)| (n.to_string(), si[from + j]))
            .collect()
    };
    let distance = if si[..3].iter().all(StatInterval::above) {
        Verdict::Holds
    } else if si[..3].iter().any(StatInterval::below) {
        Verdict::DoesNotHold
    } else {
        Verdict::Undecided
    };
    let iou = if si[3].below() {
        Verdict::Holds
    } else if si[3].above() {
        Verdict::DoesNotHold
    } else {
        Verdict::Undecided
    };
    let dense = if si[4].above() && si[5].below() {
        Verdict::Holds
    } else if si[4].below() || si[5].above() {
        Verdict::DoesNotHold
    } else {
        Verdict::Undecided
    };
    ClaimsWithIntervals {
        bootstrap: BootstrapInfo::new(cfg, units),
        variance_grows_with_distance: ClaimInterval {
            verdict: distance,
            stats: named(&["slope_x", "slope_y", "slope_z"], 0),
        },
        variance_falls_with_iou: ClaimInterval {
            verdict: iou,
            stats: named(&["r_all"], 3),
        },
        confident_corners_on_dense_side: ClaimInterval {
            verdict: dense,
            stats: named(
                &[
                    "share_nearest_least_uncertain_minus_chance",
                    "median_kld_ud_minus_uniform",
                ],
                4,
            ),
        },
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::uncertainty::stats::tests::synthetic_records;

    /// The synthetic records, one frame each.
    fn records() -> (Vec<DetectionRecord>, Vec<String>) {
        let mut rs = synthetic_records();
        let ids: Vec<String> = (0..rs.len()).map(|i| format!("{i:06}")).collect();
        for (r, id) in rs.iter_mut().zip(&ids) {
            r.frame = id.clone();
        }
        (rs, ids)
    }

    const CFG: BootstrapConfig = BootstrapConfig {
        resamples: 300,
        seed: 7,
    };

    #[test]
    fn clear_trends_hold_and_reversed_ones_do_not() {
        let (rs, ids) = records();
        let units = Units::frames(ids.len());
        let c = claims_with_intervals(&rs, &ids, &units, &CFG);
        assert_eq!(c.variance_grows_with_distance.verdict, Verdict::Holds);
        assert_eq!(c.variance_falls_with_iou.verdict, Verdict::Holds);
        let (_, s) = &c.variance_falls_with_iou.stats[0];
        assert!(s.value.unwrap() < -0.9 && s.interval[1] < 0.0, "{s:?}");
        assert_eq!(c.bootstrap.resamples, 300);
        // Deterministic in the seed.
        assert_eq!(c, claims_with_intervals(&rs, &ids, &units, &CFG));
        let mut rev = rs.clone();
        for r in &mut rev {
            r.distance = 100.0 - r.distance;
        }
        let c = claims_with_intervals(&rev, &ids, &units, &CFG);
        assert_eq!(c.variance_grows_with_distance.verdict, Verdict::DoesNotHold);
    }

    #[test]
    fn no_trend_or_too_few_units_is_undecided() {
        let (mut rs, ids) = records();
        // Distances shuffled against the variances: no trend to find.
        let n = rs.len();
        let d: Vec<f64> = rs.iter().map(|r| r.distance).collect();
        for (i, r) in rs.iter_mut().enumerate() {
            r.distance = d[(i * 17 + 5) % n];
        }
        let units = Units::frames(ids.len());
        let c = claims_with_intervals(&rs, &ids, &units, &CFG);
        assert_eq!(
            c.variance_grows_with_distance.verdict,
            Verdict::Undecided,
            "{c:?}"
        );
        // A single group: every resample is the whole sample, so the interval is the point
        // value; two groups of the clear trend still hold within each.
        let (rs, ids) = records();
        let text: String = ids
            .iter()
            .enumerate()
            .map(|(i, id)| format!("{id} drive{}\n", i % 2))
            .collect();
        let units = Units::parse_groups(&text, std::path::Path::new("g.tsv"), &ids).unwrap();
        let c = claims_with_intervals(&rs, &ids, &units, &CFG);
        assert_eq!(c.bootstrap.unit, "group");
        assert_eq!(c.bootstrap.units, 2);
        assert_eq!(c.variance_grows_with_distance.verdict, Verdict::Holds);
        // Nothing to measure: undecided, not a verdict.
        let c = claims_with_intervals(&[], &ids, &Units::frames(ids.len()), &CFG);
        assert_eq!(c.variance_falls_with_iou.verdict, Verdict::Undecided);
        assert!(c.variance_falls_with_iou.stats[0].1.value.is_none());
    }

    #[test]
    fn an_undefined_interval_reads_back_from_json() {
        let v = StatInterval {
            value: None,
            interval: [f64::NAN, f64::NAN],
        };
        let json = serde_json::to_string(&v).unwrap();
        assert_eq!(json, r#"{"value":null,"interval":[null,null]}"#);
        let back: StatInterval = serde_json::from_str(&json).unwrap();
        assert!(back.value.is_none() && back.interval.iter().all(|x| x.is_nan()));
        let w: StatInterval =
            serde_json::from_str(r#"{"value":0.5,"interval":[0.25,1.0]}"#).unwrap();
        assert_eq!(w.interval, [0.25, 1.0]);
    }
}
