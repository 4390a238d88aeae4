//! The paired comparison of two prediction sets on the same frames ([`compare`]).

use super::*;

/// The difference `B - A` of one AP.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ApDiff {
    /// `B - A` on the frames as they are, in AP points.
    pub diff: f64,
    /// Its paired-bootstrap 95 % percentile interval.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub interval: Option<[f64; 2]>,
    /// Share of the resamples where B's AP is strictly above A's.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub b_better: Option<f64>,
}

/// The differences of one class and metric for easy, moderate and hard.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DiffValues {
    /// Differences of the R11 AP.
    #[serde(rename = "R11")]
    pub r11: [ApDiff; 3],
    /// Differences of the R40 AP.
    #[serde(rename = "R40")]
    pub r40: [ApDiff; 3],
}

/// A GT box: its frame and its 0-based index among the objects of the frame's label file
/// (in file order, DontCare included).
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
pub struct GtRef {
    /// Frame id.
    pub frame: String,
    /// Index in the label file.
    pub gt: usize,
}

/// GT boxes found by one prediction set and not the other (one class, metric, difficulty).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FoundDiff {
    /// Found by both.
    pub both: usize,
    /// Found by B only (B's wins).
    pub b_only: usize,
    /// Found by A only (B's losses).
    pub a_only: usize,
    /// The boxes found by B only, in split order.
    pub b_only_gt: Vec<GtRef>,
    /// The boxes found by A only, in split order.
    pub a_only_gt: Vec<GtRef>,
}

/// The comparison of prediction set B against A on the same frames. Serialises as
/// `{"a_name", "b_name", "a": report, "b": report, "difference": {"<class>": {"<metric>":
/// {"R11": [{"diff", "interval", "b_better"}, x3], "R40": [...]}}}, "found": {"<class>":
/// {"<metric>": [FoundDiff; 3]}}, "bootstrap": {...}}` (`found` for bbox, bev and 3d).
#[derive(Debug, Clone, Serialize)]
pub struct Comparison {
    /// How A is named in the table (its directory).
    pub a_name: String,
    /// How B is named.
    pub b_name: String,
    /// A's report (with intervals when bootstrapped).
    pub a: IntervalReport,
    /// B's report.
    pub b: IntervalReport,
    /// `B - A` by class and metric (`aos` only when both have it).
    pub difference: BTreeMap<String, BTreeMap<String, DiffValues>>,
    /// Found GT boxes by class and metric (`bbox`, `bev`, `3d`), per difficulty.
    pub found: BTreeMap<String, BTreeMap<String, [FoundDiff; 3]>>,
    /// How the intervals were made (absent without resamples).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub bootstrap: Option<BootstrapInfo>,
}

/// One prediction set of a comparison.
#[derive(Debug, Clone, Copy)]
pub struct PredSet<'a> {
    /// How to name it.
    pub name: &'a str,
    /// Its frames (the same ground truth as the other set's).
    pub frames: &'a [FrameData],
}

impl<'a> PredSet<'a> {
    /// The set `frames`, named `name`.
    pub fn new(name: &'a str, frames: &'a [FrameData]) -> Self {
        Self { name, frames }
    }
}

pub(super) fn found_diff(ids: &[String], a: &[(u32, u32)], b: &[(u32, u32)]) -> FoundDiff {
    use std::collections::BTreeSet;
    let sa: BTreeSet<(u32, u32)> = a.iter().copied().collect();
    let sb: BTreeSet<(u32, u32)> = b.iter().copied().collect();
    let refs = |s: &BTreeSet<(u32, u32)>, other: &BTreeSet<(u32, u32)>| -> Vec<GtRef> {
        s.difference(other)
            .map(|&(k, gi)| GtRef {
                frame: ids
                    .get(k as usize)
                    .cloned()
                    .unwrap_or_else(|| k.to_string()),
                gt: gi as usize,
            })
            .collect()
    };
    let (b_only_gt, a_only_gt) = (refs(&sb, &sa), refs(&sa, &sb));
    FoundDiff {
        both: sa.intersection(&sb).count(),
        b_only: b_only_gt.len(),
        a_only: a_only_gt.len(),
        b_only_gt,
        a_only_gt,
    }
}

/// Compares prediction set `b` against `a` on the same frames `ids` (split order): the
/// point differences `B - A`, with `cfg` their paired-bootstrap intervals and the share of
/// resamples where B is better (the same resamples for both), and the GT boxes found by
/// one and not the other (see the module's notes for "found").
///
/// # Errors
/// [`BootstrapError::FrameCount`] if the two sets, `ids` or `units` differ in frame count,
/// [`BootstrapError::GroundTruthDiffers`] if a frame's ground truth differs,
/// [`BootstrapError::NoResamples`] for `Some` zero resamples.
pub fn compare(
    ids: &[String],
    a: PredSet<'_>,
    b: PredSet<'_>,
    classes: &[Class],
    units: &Units,
    cfg: Option<&BootstrapConfig>,
) -> Result<Comparison, BootstrapError> {
    for (what, n) in [
        ("the frame ids", ids.len()),
        ("prediction set B", b.frames.len()),
    ] {
        if n != a.frames.len() {
            return Err(BootstrapError::FrameCount {
                what,
                expected: a.frames.len(),
                found: n,
            });
        }
    }
    if let Some(k) = (0..a.frames.len()).find(|&k| a.frames[k].gt != b.frames[k].gt) {
        return Err(BootstrapError::GroundTruthDiffers { frame: k });
    }
    if let Some(cfg) = cfg {
        check_resamples(cfg)?;
    }
    let pa = Prepared::new(a.frames, classes, units)?;
    let pb = Prepared::new(b.frames, classes, units)?;
    let (sa, sb): (Vec<Vec<f64>>, Vec<Vec<f64>>) = match cfg {
        Some(cfg) => (0..cfg.resamples)
            .into_par_iter()
            .map(|r| {
                let w = resample_counts(units.len(), cfg.seed, r);
                (pa.flat(&w), pb.flat(&w))
            })
            .collect(),
        None => (Vec::new(), Vec::new()),
    };
    let aos = pa.aos && pb.aos;
    let ra = evaluate(a.frames, classes);
    let rb = evaluate(b.frames, classes);
    let mut difference = BTreeMap::new();
    let mut found = BTreeMap::new();
    for (ci, class) in pa.classes.iter().enumerate() {
        let name = class.name();
        let mut per = BTreeMap::new();
        for (mi, metric) in METRIC_NAMES.iter().enumerate() {
            let (Some(va), Some(vb)) = (ra.ap[name].get(*metric), rb.ap[name].get(*metric)) else {
                continue;
            };
            if mi == 3 && !aos {
                continue;
            }
            let cell = |r: usize, d: usize| {
                let point = |v: &ApValues| if r == 0 { v.r11[d] } else { v.r40[d] };
                let i = flat_index(ci, mi, r, d);
                let has = cfg.is_some();
                ApDiff {
                    diff: point(vb) - point(va),
                    interval: has.then(|| interval(sa.iter().zip(&sb).map(|(a, b)| b[i] - a[i]))),
                    b_better: has.then(|| {
                        let better = sa.iter().zip(&sb).filter(|(a, b)| b[i] > a[i]).count();
                        better as f64 / sa.len() as f64
                    }),
                }
            };
            per.insert(
                (*metric).to_string(),
                DiffValues {
                    r11: [0, 1, 2].map(|d| cell(0, d)),
                    r40: [0, 1, 2].map(|d| cell(1, d)),
                },
            );
        }
        difference.insert(name.to_string(), per);
        let mut per = BTreeMap::new();
        for m in Metric::ALL {
            let fd = [0, 1, 2].map(|d| {
                let i = (ci * 3 + m as usize) * 3 + d;
                found_diff(ids, &pa.curves[i].found, &pb.curves[i].found)
            });
            per.insert(m.name().to_string(), fd);
        }
        found.insert(name.to_string(), per);
    }
    let info = cfg.map(|c| BootstrapInfo::new(c, units));
    let with_iv = |p: &Prepared, r: EvalReport, s: &[Vec<f64>]| {
        let interval = cfg.map(|_| interval_map(&p.classes, p.aos, s));
        IntervalReport {
            report: r,
            interval,
            bootstrap: info.clone(),
        }
    };
    Ok(Comparison {
        a_name: a.name.to_string(),
        b_name: b.name.to_string(),
        a: with_iv(&pa, ra, &sa),
        b: with_iv(&pb, rb, &sb),
        difference,
        found,
        bootstrap: info.clone(),
    })
}

impl fmt::Display for Comparison {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "A: {}\n{}", self.a_name, self.a)?;
        writeln!(f, "B: {}\n{}", self.b_name, self.b)?;
        match &self.bootstrap {
            Some(b) => writeln!(
                f,
                "B - A, paired bootstrap ({} resamples of {} {}s, seed {}; 95 % percentile intervals)",
                b.resamples, b.units, b.unit, b.seed
            )?,
            None => writeln!(f, "B - A (no --bootstrap: no intervals)")?,
        }
        writeln!(
            f,
            "GT found: matched by a valid detection in the devkit's first, threshold-free pass"
        )?;
        let ap = |r: &IntervalReport, class: &str, metric: &str| {
            r.report
                .ap
                .get(class)
                .and_then(|m| m.get(metric))
                .map_or(f64::NAN, |v| v.r40[1])
        };
        for class in self.a.report.classes.iter().map(|c| c.name()) {
            let Some(per) = self.difference.get(class) else {
                continue;
            };
            writeln!(
                f,
                "  {:<24} {:>7}  {:>7}  {:>7}  {:>16}  {:>7}   GT found by B only / A only",
                format!("{class} R40 moderate"),
                "A",
                "B",
                "B - A",
                "[95 % interval]",
                "B > A"
            )?;
            for metric in METRIC_NAMES {
                let Some(d) = per.get(metric) else { continue };
                let c = d.r40[1];
                let iv = c
                    .interval
                    .map_or(String::new(), |[lo, hi]| format!("[{lo:+.2}, {hi:+.2}]"));
                let better = c
                    .b_better
                    .map_or(String::new(), |s| format!("{:.1} %", 100.0 * s));
                let found = self
                    .found
                    .get(class)
                    .and_then(|m| m.get(metric))
                    .map_or("-".to_string(), |fd| {
                        format!("{} / {}", fd[1].b_only, fd[1].a_only)
                    });
                writeln!(
                    f,
                    "    {metric:<22} {:>7.2}  {:>7.2}  {:>+7.2}  {iv:>16}  {better:>7}   {found}",
                    ap(&self.a, class, metric),
                    ap(&self.b, class, metric),
                    c.diff
                )?;
            }
        }
        Ok(())
    }
}
