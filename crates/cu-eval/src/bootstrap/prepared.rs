//! The per-frame work of a bootstrap, done once: each frame's counts as a step function of
//! the candidate thresholds ([`Prepared`]).

use super::*;

/// TP, FP and AOS similarity of a frame (or a sum of frames) at a threshold.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(super) struct Counts {
    pub(super) tp: i64,
    pub(super) fp: i64,
    pub(super) sim: f64,
}

impl Counts {
    pub(super) fn of(st: &crate::kitti_ap::Stat) -> Self {
        Self {
            tp: st.tp as i64,
            fp: st.fp as i64,
            sim: st.similarity,
        }
    }

    pub(super) fn minus(self, o: Self) -> Self {
        Self {
            tp: self.tp - o.tp,
            fp: self.fp - o.fp,
            sim: self.sim - o.sim,
        }
    }

    pub(super) fn add(&mut self, o: Self, w: u32) {
        self.tp += i64::from(w) * o.tp;
        self.fp += i64::from(w) * o.fp;
        self.sim += f64::from(w) * o.sim;
    }

    pub(super) fn is_zero(self) -> bool {
        self.tp == 0 && self.fp == 0 && self.sim == 0.0
    }
}

/// The resampling form of one curve (class, metric, difficulty).
#[derive(Debug, Clone, Default)]
pub(super) struct CurvePrep {
    /// Whether the AOS curve is computed.
    pub(super) aos: bool,
    /// Non-ignored GT boxes per unit (units with none left out).
    pub(super) n_gt: Vec<(u32, u32)>,
    /// First-pass true positives as (candidate index, unit, count), by candidate then unit.
    pub(super) tps: Vec<(u32, u32, u32)>,
    /// Counts above every candidate, per unit (zero ones left out).
    pub(super) base: Vec<(u32, Counts)>,
    /// Increments of the counts as (key, unit, increment), by key then unit: at candidate
    /// `j` a unit's counts are its base plus its increments of key `<= j`.
    pub(super) steps: Vec<(u32, u32, Counts)>,
    /// The GT boxes found by the first pass, as (frame, GT index), in frame order.
    pub(super) found: Vec<(u32, u32)>,
}

pub(super) fn prep_curve(
    frames: &[FrameData],
    overlaps: &[FrameOverlaps],
    cleaned: &[Cleaned],
    units: &Units,
    class: Class,
    metric: Metric,
    aos: bool,
) -> CurvePrep {
    let mi = metric as usize;
    let min_ov = class.min_overlap();
    let first: Vec<Vec<(f64, usize)>> = (0..frames.len())
        .into_par_iter()
        .map(|k| {
            let (mut scores, mut assigned) = (Vec::new(), Vec::new());
            statistics(
                &frames[k],
                &overlaps[k],
                &cleaned[k],
                mi,
                min_ov,
                None,
                false,
                &mut scores,
                &mut assigned,
            );
            scores
        })
        .collect();
    let mut cand: Vec<f64> = first.iter().flatten().map(|&(s, _)| s).collect();
    cand.sort_by(|a, b| b.total_cmp(a));
    cand.dedup_by(|a, b| a.total_cmp(b).is_eq());
    let key = |s: f64| cand.partition_point(|&c| c > s);
    let unit = |k: usize| units.of_frame[k];

    let mut tps = Vec::new();
    let mut found = Vec::new();
    for (k, scores) in first.iter().enumerate() {
        for &(s, gi) in scores {
            tps.push((key(s) as u32, unit(k), 1u32));
            found.push((k as u32, gi as u32));
        }
    }
    tps.sort_by_key(|&(j, u, _)| (j, u));
    tps.dedup_by(|next, kept| {
        let same = (next.0, next.1) == (kept.0, kept.1);
        if same {
            kept.2 += next.2;
        }
        same
    });

    let mut n_gt = vec![0u32; units.len()];
    for (k, c) in cleaned.iter().enumerate() {
        n_gt[unit(k) as usize] += c.n_gt as u32;
    }
    let n_gt: Vec<(u32, u32)> = (0u32..).zip(n_gt).filter(|&(_, n)| n > 0).collect();

    let per_frame: Vec<(Counts, Vec<(u32, Counts)>)> = (0..frames.len())
        .into_par_iter()
        .map(|k| {
            let (f, ov, c) = (&frames[k], &overlaps[k], &cleaned[k]);
            if c.det.is_empty() {
                return (Counts::default(), Vec::new());
            }
            let (mut scratch, mut assigned) = (Vec::new(), Vec::new());
            let mut at = |t: f64| {
                Counts::of(&statistics(
                    f,
                    ov,
                    c,
                    mi,
                    min_ov,
                    Some(t),
                    aos,
                    &mut scratch,
                    &mut assigned,
                ))
            };
            // Above every finite score only NaN (or +inf) scores take part.
            let base = at(f64::INFINITY);
            let mut keys: Vec<usize> = c
                .det
                .iter()
                .map(|&(dj, _)| f.det[dj].score.unwrap_or(0.0))
                .filter(|s| !s.is_nan())
                .map(key)
                .filter(|&j| j < cand.len())
                .collect();
            keys.sort_unstable();
            keys.dedup();
            let mut prev = base;
            let mut steps = Vec::new();
            for j in keys {
                let now = at(cand[j]);
                let d = now.minus(prev);
                if !d.is_zero() {
                    steps.push((j as u32, d));
                }
                prev = now;
            }
            (base, steps)
        })
        .collect();

    let mut base = vec![Counts::default(); units.len()];
    let mut steps = Vec::new();
    for (k, (b, s)) in per_frame.into_iter().enumerate() {
        let u = unit(k);
        base[u as usize].add(b, 1);
        steps.extend(s.into_iter().map(|(j, d)| (j, u, d)));
    }
    let base: Vec<(u32, Counts)> = (0u32..).zip(base).filter(|(_, b)| !b.is_zero()).collect();
    // Stable: frames of one unit and key stay in frame order.
    steps.sort_by_key(|&(j, u, _)| (j, u));
    steps.dedup_by(|next, kept| {
        let same = (next.0, next.1) == (kept.0, kept.1);
        if same {
            kept.2.add(next.2, 1);
        }
        same
    });
    CurvePrep {
        aos,
        n_gt,
        tps,
        base,
        steps,
        found,
    }
}

impl CurvePrep {
    /// The curve of the resample with unit counts `w`, as [`crate::kitti_ap`] computes it
    /// on the duplicated frames.
    pub(super) fn curve(&self, w: &[u32]) -> Curve {
        let n_gt: u64 = self
            .n_gt
            .iter()
            .map(|&(u, n)| u64::from(w[u as usize]) * u64::from(n))
            .sum();
        let len: u64 = self
            .tps
            .iter()
            .map(|&(_, u, c)| u64::from(w[u as usize]) * u64::from(c))
            .sum();
        // The devkit's getThresholds on the pooled scores (sorted in descending order, each
        // candidate repeated by its multiplicity), keeping candidate indices; only the first
        // N_SAMPLE_PTS are ever read.
        let n = n_gt as f64;
        let mut ts: Vec<u32> = Vec::with_capacity(N_SAMPLE_PTS);
        let mut current = 0.0;
        let mut i: u64 = 0;
        'pool: for &(j, u, c) in &self.tps {
            for _ in 0..u64::from(w[u as usize]) * u64::from(c) {
                let more = i + 1 < len;
                let l = (i + 1) as f64 / n;
                let r = if more { (i + 2) as f64 / n } else { l };
                i += 1;
                if (r - current) < (current - l) && more {
                    continue;
                }
                ts.push(j);
                if ts.len() == N_SAMPLE_PTS {
                    break 'pool;
                }
                current += 1.0 / (N_SAMPLE_PTS as f64 - 1.0);
            }
        }
        let mut acc = Counts::default();
        for &(u, b) in &self.base {
            acc.add(b, w[u as usize]);
        }
        let mut tp = Vec::with_capacity(ts.len());
        let mut fp = Vec::with_capacity(ts.len());
        let mut sim = Vec::with_capacity(ts.len());
        let mut p = 0;
        for &j in &ts {
            while let Some(&(key, u, d)) = self.steps.get(p)
                && key <= j
            {
                acc.add(d, w[u as usize]);
                p += 1;
            }
            tp.push(usize::try_from(acc.tp).unwrap_or(0));
            fp.push(usize::try_from(acc.fp).unwrap_or(0));
            sim.push(acc.sim);
        }
        finish_curve(&tp, &fp, &sim, self.aos, n_gt as usize)
    }
}

/// The metric names of the report, in the order of the flat vectors: `bbox`, `bev`, `3d`,
/// `aos`.
pub(super) const METRIC_NAMES: [&str; 4] = ["bbox", "bev", "3d", "aos"];

/// Index of an AP in a flat vector: class, metric (with aos as 3), R11 (0) or R40 (1),
/// difficulty.
pub(super) fn flat_index(ci: usize, mi: usize, r40: usize, d: usize) -> usize {
    ((ci * 4 + mi) * 2 + r40) * 3 + d
}

/// One prediction set over a split, prepared for resampling: the per-frame work of the
/// evaluation (overlaps, cleaning, first-pass matching, per-frame counts at every threshold
/// that a resample can choose) done once.
#[derive(Debug, Clone)]
pub struct Prepared {
    pub(super) classes: Vec<Class>,
    pub(super) n_units: usize,
    pub(super) aos: bool,
    /// `[class][metric][difficulty]`, flattened.
    pub(super) curves: Vec<CurvePrep>,
}

impl Prepared {
    /// Prepares `frames` for resampling by `units` (classes sorted and deduplicated as
    /// [`crate::evaluate`] does).
    ///
    /// # Errors
    /// [`BootstrapError::FrameCount`] if `units` is not over `frames.len()` frames.
    pub fn new(
        frames: &[FrameData],
        classes: &[Class],
        units: &Units,
    ) -> Result<Self, BootstrapError> {
        if units.n_frames() != frames.len() {
            return Err(BootstrapError::FrameCount {
                what: "the sampling units cover",
                expected: frames.len(),
                found: units.n_frames(),
            });
        }
        let mut classes = classes.to_vec();
        classes.sort();
        classes.dedup();
        let overlaps: Vec<FrameOverlaps> = frames.par_iter().map(FrameOverlaps::new).collect();
        let aos = frames
            .iter()
            .all(|f| f.det.iter().all(|d| !is_invalid_alpha(d.alpha)));
        let mut curves = vec![CurvePrep::default(); classes.len() * 9];
        for (ci, &class) in classes.iter().enumerate() {
            for (d, diff) in DIFFICULTIES.iter().enumerate() {
                let cleaned: Vec<Cleaned> =
                    frames.par_iter().map(|f| clean(f, class, diff)).collect();
                for m in Metric::ALL {
                    curves[(ci * 3 + m as usize) * 3 + d] = prep_curve(
                        frames,
                        &overlaps,
                        &cleaned,
                        units,
                        class,
                        m,
                        aos && m == Metric::Bbox,
                    );
                }
            }
        }
        Ok(Self {
            classes,
            n_units: units.len(),
            aos,
            curves,
        })
    }

    /// The classes, in evaluation order.
    pub fn classes(&self) -> &[Class] {
        &self.classes
    }

    /// Number of units.
    pub fn n_units(&self) -> usize {
        self.n_units
    }

    /// Whether AOS is computed (no detection has the devkit's invalid alpha of -10).
    pub fn has_aos(&self) -> bool {
        self.aos
    }

    /// Every AP of the resample with unit counts `w`, flat ([`flat_index`]); AOS entries
    /// are NaN without AOS.
    pub(super) fn flat(&self, w: &[u32]) -> Vec<f64> {
        let mut out = vec![f64::NAN; self.classes.len() * 24];
        for ci in 0..self.classes.len() {
            for mi in 0..3 {
                for d in 0..3 {
                    let c = self.curves[(ci * 3 + mi) * 3 + d].curve(w);
                    out[flat_index(ci, mi, 0, d)] = ap_r11(&c.precision);
                    out[flat_index(ci, mi, 1, d)] = ap_r40(&c.precision);
                    if let Some(a) = &c.aos {
                        out[flat_index(ci, 3, 0, d)] = ap_r11(a);
                        out[flat_index(ci, 3, 1, d)] = ap_r40(a);
                    }
                }
            }
        }
        out
    }

    /// The AP of the resample with unit counts `counts`, keyed as [`EvalReport::ap`]:
    /// equal to `evaluate(...).ap` on the frame list in which every frame of unit `u` is
    /// repeated `counts[u]` times (bit for bit but for AOS, see the module's notes).
    ///
    /// # Errors
    /// [`BootstrapError::FrameCount`] if `counts` does not have one entry per unit.
    pub fn ap_for_counts(
        &self,
        counts: &[u32],
    ) -> Result<BTreeMap<String, BTreeMap<String, ApValues>>, BootstrapError> {
        if counts.len() != self.n_units {
            return Err(BootstrapError::FrameCount {
                what: "the unit counts have",
                expected: self.n_units,
                found: counts.len(),
            });
        }
        let flat = self.flat(counts);
        let mut out = BTreeMap::new();
        for (ci, class) in self.classes.iter().enumerate() {
            let mut per = BTreeMap::new();
            for (mi, name) in METRIC_NAMES.iter().enumerate() {
                if mi == 3 && !self.aos {
                    continue;
                }
                let v = |r: usize| [0, 1, 2].map(|d| flat[flat_index(ci, mi, r, d)]);
                per.insert(
                    (*name).to_string(),
                    ApValues {
                        r11: v(0),
                        r40: v(1),
                    },
                );
            }
            out.insert(class.name().to_string(), per);
        }
        Ok(out)
    }

    /// The flat APs of `cfg.resamples` resamples, in resample order.
    pub(super) fn resampled(&self, cfg: &BootstrapConfig) -> Vec<Vec<f64>> {
        (0..cfg.resamples)
            .into_par_iter()
            .map(|b| self.flat(&resample_counts(self.n_units, cfg.seed, b)))
            .collect()
    }
}
