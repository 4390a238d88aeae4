//! The index operations of PointNet++ and PointRCNN, bit-for-bit the rules of the Python
//! reference (`models/src/cumodels/index_ops.py`), pinned by the shared test vectors
//! `models/testdata/index_ops.json` that both sides test against.
//!
//! Arithmetic: coordinates are `f32`; every squared distance is computed in `f64` as
//! `dx*dx + dy*dy + dz*dz` (left to right, `d = p - q`), so that both sides make the same
//! comparisons. Indices are `i64` as the ONNX graphs take them.

use cu_core::Box3;
use cu_core::points::BoxTest;

/// A point as the network sees it: camera rect frame, metres, `f32`.
pub type P3 = [f32; 3];

/// The per-axis minimum and maximum of `pts` (infinite when there is none).
fn bounds(pts: impl IntoIterator<Item = [f64; 3]>) -> ([f64; 3], [f64; 3]) {
    let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for q in pts {
        for a in 0..3 {
            lo[a] = lo[a].min(q[a]);
            hi[a] = hi[a].max(q[a]);
        }
    }
    (lo, hi)
}

/// The bounds of `pts` in the x-z (ground) plane.
fn bounds_xz(pts: &[P3]) -> ([f64; 2], [f64; 2]) {
    let (lo, hi) = bounds(pts.iter().map(|p| p.map(f64::from)));
    ([lo[0], lo[2]], [hi[0], hi[2]])
}

#[inline]
fn d2(p: &P3, q: &P3) -> f64 {
    let dx = p[0] as f64 - q[0] as f64;
    let dy = p[1] as f64 - q[1] as f64;
    let dz = p[2] as f64 - q[2] as f64;
    dx * dx + dy * dy + dz * dz
}

/// Farthest point sampling of `m` indices of `xyz`: the first is 0, each next maximises the
/// squared distance to the nearest chosen point, ties to the lowest index. With `m > N` (or
/// once all remaining distances are 0) the rule goes on and indices repeat (0 first). Empty
/// `xyz` gives no index.
///
/// ```
/// use cu_infer::index_ops::fps;
///
/// // Points on a line at x = 0, 1, 2, 3, 10: from point 0, the farthest is x = 10 (index
/// // 4), then the one farthest from both chosen points, x = 3 (3 m from the nearer one).
/// let xyz: Vec<[f32; 3]> = [0.0, 1.0, 2.0, 3.0, 10.0].iter().map(|&x| [x, 0.0, 0.0]).collect();
/// assert_eq!(fps(&xyz, 3), [0, 4, 3]);
/// // Asking for more than there are repeats indices.
/// assert_eq!(fps(&xyz[..2], 3), [0, 1, 0]);
/// assert!(fps(&[], 2).is_empty());
/// ```
pub fn fps(xyz: &[P3], m: usize) -> Vec<i64> {
    let n = xyz.len();
    if n == 0 {
        return Vec::new();
    }
    let mut out = Vec::with_capacity(m);
    if m == 0 {
        return out;
    }
    out.push(0);
    if n <= FPS_SCAN_MAX {
        fps_scan(xyz, m, &mut out);
        return out;
    }
    let mut s = FpsBlocks::new(xyz);
    let mut last = 0usize;
    for _ in 1..m {
        last = s.step(last);
        out.push(last as i64);
    }
    out
}

/// The rule of [`fps`] as written, the reference its fast forms are tested against: one
/// sequential scan of every point per step, a strictly greater distance replaces (`O(N M)`).
///
/// ```
/// use cu_infer::index_ops::{fps, fps_reference};
///
/// let xyz: Vec<[f32; 3]> = (0..700).map(|i| [(i % 37) as f32, (i % 5) as f32, (i / 37) as f32]).collect();
/// assert_eq!(fps(&xyz, 64), fps_reference(&xyz, 64));
/// ```
pub fn fps_reference(xyz: &[P3], m: usize) -> Vec<i64> {
    if xyz.is_empty() {
        return Vec::new();
    }
    let mut nearest = vec![f64::INFINITY; xyz.len()];
    let (mut out, mut cur) = (Vec::new(), 0usize);
    for _ in 0..m {
        out.push(cur as i64);
        let (mut best, mut best_d) = (0usize, f64::NEG_INFINITY);
        for (i, p) in xyz.iter().enumerate() {
            let d = d2(p, &xyz[cur]);
            if d < nearest[i] {
                nearest[i] = d;
            }
            if nearest[i] > best_d {
                (best, best_d) = (i, nearest[i]);
            }
        }
        cur = best;
    }
    out
}

/// Up to this many points [`fps`] scans every point at each step: the blocks' set-up (a sort
/// and the bounding boxes) costs more than it saves on an ROI's 128 points.
const FPS_SCAN_MAX: usize = 512;

/// [`fps`]'s rule by the plain scan of every point at each step, after the first index
/// (already in `out`).
#[allow(clippy::float_cmp)] // the rule's ties are exact
fn fps_scan(xyz: &[P3], m: usize, out: &mut Vec<i64>) {
    let axis = |a: usize| -> Vec<f64> { xyz.iter().map(|q| f64::from(q[a])).collect() };
    let (x, y, z) = (axis(0), axis(1), axis(2));
    let mut dist = vec![f64::INFINITY; xyz.len()];
    let mut last = 0usize;
    for _ in 1..m {
        let c = [x[last], y[last], z[last]];
        let best = lower_distances(&x, &y, &z, &mut dist, &c);
        // the lowest index on a tie
        last = dist.iter().position(|&v| v == best).unwrap_or(0);
        out.push(last as i64);
    }
}

/// Lowers each `dist[i]` to the squared distance from point `i` (`x`, `y`, `z`, the same
/// lengths) to `c` where that is smaller; returns the largest `dist` afterwards (negative
/// infinity when empty).
#[inline]
fn lower_distances(x: &[f64], y: &[f64], z: &[f64], dist: &mut [f64], c: &[f64; 3]) -> f64 {
    let n = dist.len();
    let (x, y, z) = (&x[..n], &y[..n], &z[..n]);
    // four running maxima: independent lanes the compiler keeps in vector registers
    let mut m = [f64::NEG_INFINITY; 4];
    let mut i = 0;
    while i + 4 <= n {
        for l in 0..4 {
            let (dx, dy, dz) = (x[i + l] - c[0], y[i + l] - c[1], z[i + l] - c[2]);
            let d = dx * dx + dy * dy + dz * dz;
            let v = if d < dist[i + l] { d } else { dist[i + l] };
            dist[i + l] = v;
            m[l] = if v > m[l] { v } else { m[l] };
        }
        i += 4;
    }
    while i < n {
        let (dx, dy, dz) = (x[i] - c[0], y[i] - c[1], z[i] - c[2]);
        let d = dx * dx + dy * dy + dz * dz;
        let v = if d < dist[i] { d } else { dist[i] };
        dist[i] = v;
        m[0] = if v > m[0] { v } else { m[0] };
        i += 1;
    }
    let a = if m[0] > m[1] { m[0] } else { m[1] };
    let b = if m[2] > m[3] { m[2] } else { m[3] };
    if a > b { a } else { b }
}

/// Points per block of [`FpsBlocks`].
const FPS_BLOCK: usize = 32;

/// Blocks per super-block of [`FpsBlocks`].
const FPS_SUPER: usize = 8;

/// The gap from `c` to the interval `[lo, hi]` (`lo <= hi`): `lo - c` left of it, `c - hi`
/// right of it, 0 inside; written as the larger of the three, the same value.
#[inline]
fn gap(lo: f64, hi: f64, c: f64) -> f64 {
    let a = lo - c;
    let b = c - hi;
    let g = if a > b { a } else { b };
    if g > 0.0 { g } else { 0.0 }
}

/// A box's squared gap to `c` (per axis [`gap`], summed x, y, z).
#[inline]
fn gap2(lo: &[f64; 3], hi: &[f64; 3], c: &[f64; 3]) -> f64 {
    let (gx, gy, gz) = (
        gap(lo[0], hi[0], c[0]),
        gap(lo[1], hi[1], c[1]),
        gap(lo[2], hi[2], c[2]),
    );
    gx * gx + gy * gy + gz * gz
}

/// [`fps`]'s state: the points in spatial order (cells of a coarse grid with about
/// [`FPS_BLOCK`] points each), cut into blocks of [`FPS_BLOCK`], and the blocks into
/// super-blocks of [`FPS_SUPER`]; per point its squared distance to the nearest chosen point
/// (coordinates and distances as separate arrays, so the per-point loop runs in vector lanes),
/// per block and per super-block its bounding box and its largest distance.
///
/// A step skips a super-block, then a block, whose bounding box is at least its largest
/// distance away from the new centre: every squared distance there is at least that bound
/// (computed with the same monotone `f64` rounding; a block's box lies inside its
/// super-block's, so its gap is no smaller), so no distance there can fall. The next centre
/// is the largest distance, on an exact tie the lowest original index: the first maximum of
/// the sequential rule.
struct FpsBlocks {
    /// Coordinates in spatial order, `f64`, one array per axis.
    x: Vec<f64>,
    y: Vec<f64>,
    z: Vec<f64>,
    /// Original index of each sorted point.
    orig: Vec<usize>,
    /// Sorted position of each original index.
    pos: Vec<usize>,
    /// Squared distance to the nearest chosen point, per sorted point.
    dist: Vec<f64>,
    /// Per block: min corner, max corner.
    bbox: Vec<([f64; 3], [f64; 3])>,
    /// Per block: the largest distance.
    bmax: Vec<f64>,
    /// Per super-block: min corner, max corner.
    sbox: Vec<([f64; 3], [f64; 3])>,
    /// Per super-block: the largest distance of its blocks.
    smax: Vec<f64>,
}

impl FpsBlocks {
    fn new(xyz: &[P3]) -> Self {
        let n = xyz.len();
        let (lo, hi) = bounds(xyz.iter().map(|q| q.map(f64::from)));
        let ext = std::array::from_fn::<f64, 3, _>(|a| (hi[a] - lo[a]).max(1e-6));
        let cell = (ext.iter().product::<f64>() * FPS_BLOCK as f64 / n as f64).cbrt();
        let dims = ext.map(|e| ((e / cell).floor() + 1.0).min(1024.0) as i64);
        let mut key: Vec<(i64, usize)> = xyz
            .iter()
            .enumerate()
            .map(|(j, q)| {
                let c: [i64; 3] = std::array::from_fn(|a| {
                    let f = ((f64::from(q[a]) - lo[a]) / cell).floor();
                    (f.max(0.0) as i64).min(dims[a] - 1)
                });
                ((c[0] * dims[2] + c[2]) * dims[1] + c[1], j)
            })
            .collect();
        key.sort_unstable();
        let orig: Vec<usize> = key.iter().map(|&(_, j)| j).collect();
        let mut pos = vec![0usize; n];
        for (t, &j) in orig.iter().enumerate() {
            pos[j] = t;
        }
        let axis = |a: usize| -> Vec<f64> { orig.iter().map(|&j| f64::from(xyz[j][a])).collect() };
        let (x, y, z) = (axis(0), axis(1), axis(2));
        let bbox: Vec<([f64; 3], [f64; 3])> = (0..n.div_ceil(FPS_BLOCK))
            .map(|k| {
                let r = k * FPS_BLOCK..((k + 1) * FPS_BLOCK).min(n);
                bounds(r.map(|t| [x[t], y[t], z[t]]))
            })
            .collect();
        let sbox = bbox
            .chunks(FPS_SUPER)
            .map(|b| {
                let (lo, _) = bounds(b.iter().map(|q| q.0));
                let (_, hi) = bounds(b.iter().map(|q| q.1));
                (lo, hi)
            })
            .collect::<Vec<_>>();
        Self {
            x,
            y,
            z,
            orig,
            pos,
            dist: vec![f64::INFINITY; n],
            bmax: vec![f64::INFINITY; bbox.len()],
            smax: vec![f64::INFINITY; sbox.len()],
            bbox,
            sbox,
        }
    }

    /// Lowers the distances of sorted points `t0..t1` by the distance to `c`; returns their
    /// largest distance.
    #[inline]
    fn update(&mut self, t0: usize, t1: usize, c: &[f64; 3]) -> f64 {
        lower_distances(
            &self.x[t0..t1],
            &self.y[t0..t1],
            &self.z[t0..t1],
            &mut self.dist[t0..t1],
            c,
        )
    }

    /// Lowers every distance by the distance to original point `last`; returns the next
    /// centre's original index.
    #[allow(clippy::float_cmp)] // the rule's ties are exact
    fn step(&mut self, last: usize) -> usize {
        let t = self.pos[last];
        let c = [self.x[t], self.y[t], self.z[t]];
        let n = self.dist.len();
        for s in 0..self.sbox.len() {
            let (lo, hi) = self.sbox[s];
            if gap2(&lo, &hi, &c) >= self.smax[s] {
                continue;
            }
            let b0 = s * FPS_SUPER;
            let b1 = (b0 + FPS_SUPER).min(self.bbox.len());
            let mut sm = f64::NEG_INFINITY;
            for k in b0..b1 {
                let (lo, hi) = self.bbox[k];
                if gap2(&lo, &hi, &c) < self.bmax[k] {
                    let t0 = k * FPS_BLOCK;
                    self.bmax[k] = self.update(t0, (t0 + FPS_BLOCK).min(n), &c);
                }
                sm = if self.bmax[k] > sm { self.bmax[k] } else { sm };
            }
            self.smax[s] = sm;
        }
        // the largest distance, then the lowest original index that has it
        let best = self
            .smax
            .iter()
            .fold(f64::NEG_INFINITY, |a, &v| if v > a { v } else { a });
        let mut arg = usize::MAX;
        for s in 0..self.smax.len() {
            if self.smax[s] != best {
                continue;
            }
            let b0 = s * FPS_SUPER;
            for k in b0..(b0 + FPS_SUPER).min(self.bmax.len()) {
                if self.bmax[k] != best {
                    continue;
                }
                let t0 = k * FPS_BLOCK;
                for t in t0..(t0 + FPS_BLOCK).min(n) {
                    if self.dist[t] == best && self.orig[t] < arg {
                        arg = self.orig[t];
                    }
                }
            }
        }
        arg
    }
}

/// Ball query: for each centre, the first `k` indices of `xyz` in increasing order whose
/// squared distance is `< r * r` (strict); a short row is padded with its first index, and a
/// row with none is all 0. Returns `centres.len() * k` indices, row-major.
///
/// ```
/// use cu_infer::index_ops::ball_query;
///
/// let xyz = [[0.0f32, 0.0, 0.0], [0.5, 0.0, 0.0], [3.0, 0.0, 0.0], [0.9, 0.0, 0.0]];
/// let centres = [[0.0f32, 0.0, 0.0], [3.2, 0.0, 0.0], [9.0, 0.0, 0.0]];
/// // Radius 1 m, 3 per centre: the first centre finds 0, 1, 3; the second only 2 (padded);
/// // the third none (zeros).
/// assert_eq!(ball_query(&xyz, &centres, 1.0, 3), [0, 1, 3, 2, 2, 2, 0, 0, 0]);
/// ```
pub fn ball_query(xyz: &[P3], centres: &[P3], r: f64, k: usize) -> Vec<i64> {
    let r2 = r * r;
    let mut out = vec![0i64; centres.len() * k];
    for (c, row) in centres.iter().zip(out.chunks_exact_mut(k.max(1))) {
        let mut cnt = 0;
        for (i, p) in xyz.iter().enumerate() {
            if cnt == k {
                break;
            }
            if d2(p, c) < r2 {
                row[cnt] = i as i64;
                cnt += 1;
            }
        }
        if cnt > 0 {
            let first = row[0];
            row[cnt..].fill(first);
        }
    }
    out
}

/// The result of [`three_nn`]: per unknown point, the indices of its 3 nearest known points
/// and their interpolation weights.
pub type ThreeNn = (Vec<[i64; 3]>, Vec<[f32; 3]>);

/// Three nearest known points of each unknown point (ascending squared distance, ties to
/// the lower index) and their inverse-distance weights `w_i = 1 / (sqrt(d2_i) + 1e-8)`
/// normalised to sum 1 (in `f64`, returned as `f32`). Requires `known.len() >= 3`; returns
/// `None` otherwise.
pub fn three_nn(unknown: &[P3], known: &[P3]) -> Option<ThreeNn> {
    if known.len() < 3 {
        return None;
    }
    let mut idx = Vec::with_capacity(unknown.len());
    let mut wts = Vec::with_capacity(unknown.len());
    for u in unknown {
        // Keep the 3 smallest (d2, index) in order; a later equal distance never displaces
        // an earlier one (stable).
        let mut best = [(f64::INFINITY, usize::MAX); 3];
        for (j, k) in known.iter().enumerate() {
            let d = d2(u, k);
            if d < best[2].0 {
                let mut s = 2;
                while s > 0 && d < best[s - 1].0 {
                    best[s] = best[s - 1];
                    s -= 1;
                }
                best[s] = (d, j);
            }
        }
        let recip = best.map(|(d, _)| 1.0 / (d.sqrt() + 1e-8));
        let norm: f64 = recip.iter().sum();
        idx.push(best.map(|(_, j)| j as i64));
        wts.push(recip.map(|w| (w / norm) as f32));
    }
    Some((idx, wts))
}

/// ROI point pooling: the indices of `p` points inside `bbox` (`[x, y, z, h, w, l, ry]`,
/// KITTI camera rect) enlarged by `extra` metres on every side, and whether the ROI is
/// empty.
///
/// Which points are inside is cu-core's one rule, [`BoxTest`] (the box enlarged by `extra`,
/// boundaries included, `f64`). With `cnt` inside points (ascending indices) `inside`: `cnt >= p` takes
/// `inside[(k * cnt) / p]`, `0 < cnt < p` takes `inside[k % cnt]`, and `cnt == 0` gives all
/// zeros and `empty = true`.
pub fn roi_pool(xyz: &[P3], bbox: &[f64; 7], extra: f64, p: usize) -> (Vec<i64>, bool) {
    let b = as_box3(bbox);
    let t = BoxTest::new(&b, extra);
    let inside: Vec<usize> = xyz
        .iter()
        .enumerate()
        .filter(|(_, q)| t.contains_xyz(f64::from(q[0]), f64::from(q[1]), f64::from(q[2])))
        .map(|(i, _)| i)
        .collect();
    pooled(&inside, p)
}

fn as_box3(bbox: &[f64; 7]) -> Box3 {
    Box3 {
        x: bbox[0],
        y: bbox[1],
        z: bbox[2],
        h: bbox[3],
        w: bbox[4],
        l: bbox[5],
        ry: bbox[6],
    }
}

/// `p` indices of the ascending `inside` ([`roi_pool`]'s rule) and whether it is empty.
fn pooled(inside: &[usize], p: usize) -> (Vec<i64>, bool) {
    let cnt = inside.len();
    if cnt == 0 {
        return (vec![0; p], true);
    }
    let idx = (0..p)
        .map(|k| {
            let j = if cnt >= p { k * cnt / p } else { k % cnt };
            inside[j] as i64
        })
        .collect();
    (idx, false)
}

/// [`roi_pool`] of many ROIs over one point set, with a grid over the x-z plane built once:
/// the same result (the same [`BoxTest`] of the same points, in index order), testing only
/// the points of the cells that the enlarged box's bird's-eye bounding square touches
/// instead of every point. A box with a non-finite centre, size or heading is tested against
/// every point, as [`roi_pool`] does.
#[derive(Debug)]
pub struct RoiPool<'a> {
    xyz: &'a [P3],
    grid: Cells,
}

impl<'a> RoiPool<'a> {
    /// The grid over `xyz` (cells of 1 m).
    pub fn new(xyz: &'a [P3]) -> Self {
        Self {
            xyz,
            grid: Cells::new(xyz, 1.0),
        }
    }

    /// [`roi_pool`]`(xyz, bbox, extra, p)`. It reads the grid only, so one `RoiPool` serves
    /// many threads.
    pub fn pool(&self, bbox: &[f64; 7], extra: f64, p: usize) -> (Vec<i64>, bool) {
        let b = as_box3(bbox);
        let t = BoxTest::new(&b, extra);
        let e = b.enlarged(extra);
        // An inside point has |local x| <= l/2 and |local z| <= w/2, so it lies within
        // hypot(l/2, w/2) of the centre in x-z; the slack covers the rounding of the rotation.
        let reach = (e.l / 2.0).hypot(e.w / 2.0) * (1.0 + 1e-9) + 1e-6;
        let (cx, cz) = (b.x, b.z);
        if !(reach.is_finite() && cx.is_finite() && cz.is_finite() && b.ry.is_finite()) {
            return roi_pool(self.xyz, bbox, extra, p);
        }
        let g = &self.grid;
        let cell = |v: f64, min: f64, n: i64| (((v - min) * g.inv).floor() as i64).clamp(0, n - 1);
        let (x0, x1) = (
            cell(cx - reach, g.min[0], g.n[0]),
            cell(cx + reach, g.min[0], g.n[0]),
        );
        let (z0, z1) = (
            cell(cz - reach, g.min[1], g.n[1]),
            cell(cz + reach, g.min[1], g.n[1]),
        );
        let mut found = Vec::new();
        for x in x0..=x1 {
            // the cells z0..=z1 of one column are contiguous in the grid's arrays
            for k in g.cell_range(x, z0).start..g.cell_range(x, z1).end {
                if t.contains_xyz(g.x[k], g.y[k], g.z[k]) {
                    found.push(g.id[k] as usize);
                }
            }
        }
        found.sort_unstable();
        pooled(&found, p)
    }
}

/// The deterministic point budget of inference: `n` indices of `n_in` points,
/// `floor(i * n_in / n)` when `n_in >= n`, else `i % n_in` (cyclic). Empty for `n_in == 0`.
///
/// ```
/// use cu_infer::index_ops::subsample_points;
///
/// assert_eq!(subsample_points(10, 4), [0, 2, 5, 7]);
/// assert_eq!(subsample_points(3, 5), [0, 1, 2, 0, 1]);
/// assert!(subsample_points(0, 5).is_empty());
/// ```
pub fn subsample_points(n_in: usize, n: usize) -> Vec<i64> {
    if n_in == 0 {
        return Vec::new();
    }
    (0..n)
        .map(|i| {
            if n_in >= n {
                (i * n_in / n) as i64
            } else {
                (i % n_in) as i64
            }
        })
        .collect()
}

/// The range-aware point budget of inference (`points.keep_beyond`): every point of
/// `depth >= keep_beyond` is kept and the nearer ones are thinned by [`subsample_points`] to
/// fill the rest of the `n`; indices ascending. When the far points alone fill `n`, or there is
/// no near point, [`subsample_points`] runs over the far ones. Empty for no point.
pub fn subsample_points_range(depth: &[f64], n: usize, keep_beyond: f64) -> Vec<i64> {
    let (far, near): (Vec<usize>, Vec<usize>) =
        (0..depth.len()).partition(|&i| depth[i] >= keep_beyond);
    let pick = |from: &[usize], m: usize| -> Vec<i64> {
        subsample_points(from.len(), m)
            .into_iter()
            .map(|j| from[j as usize] as i64)
            .collect()
    };
    let mut sel = if far.len() >= n || near.is_empty() {
        pick(&far, n)
    } else {
        let mut s = pick(&near, n - far.len());
        s.extend(far.iter().map(|&i| i as i64));
        s
    };
    sel.sort_unstable();
    sel
}

/// A uniform grid over the x-z plane of a point set, stored cell by cell: per cell the range
/// of its points in `x`, `y`, `z` and `id` (the points' coordinates copied in cell order, so a
/// cell's points are read contiguously), ascending original index within a cell.
#[derive(Debug)]
struct Cells {
    min: [f64; 2],
    inv: f64,
    cell: f64,
    n: [i64; 2],
    /// `start[k]..start[k + 1]`: cell `k`'s points (`k = cx * n[1] + cz`).
    start: Vec<usize>,
    x: Vec<f64>,
    y: Vec<f64>,
    z: Vec<f64>,
    id: Vec<u32>,
}

impl Cells {
    /// A grid of cells at least `cell` wide (wider if there would be too many cells).
    fn new(xyz: &[P3], cell: f64) -> Self {
        let (mut lo, mut hi) = bounds_xz(xyz);
        if xyz.is_empty() {
            lo = [0.0; 2];
            hi = [0.0; 2];
        }
        let ext = [(hi[0] - lo[0]).max(0.0), (hi[1] - lo[1]).max(0.0)];
        let mut cell = cell.max(1e-6);
        while (ext[0] / cell + 1.0) * (ext[1] / cell + 1.0) > 4.0e6 {
            cell *= 2.0;
        }
        let n = [(ext[0] / cell) as i64 + 1, (ext[1] / cell) as i64 + 1];
        let inv = 1.0 / cell;
        let ncell = (n[0] * n[1]) as usize;
        let key: Vec<usize> = xyz
            .iter()
            .map(|p| {
                let cx = ((f64::from(p[0]) - lo[0]) * inv).floor() as i64;
                let cz = ((f64::from(p[2]) - lo[1]) * inv).floor() as i64;
                (cx.clamp(0, n[0] - 1) * n[1] + cz.clamp(0, n[1] - 1)) as usize
            })
            .collect();
        let mut start = vec![0usize; ncell + 1];
        for &k in &key {
            start[k + 1] += 1;
        }
        for k in 0..ncell {
            start[k + 1] += start[k];
        }
        let mut fill = start[..ncell].to_vec();
        let m = xyz.len();
        let (mut x, mut y, mut z, mut id) =
            (vec![0.0; m], vec![0.0; m], vec![0.0; m], vec![0u32; m]);
        for (i, (p, &k)) in xyz.iter().zip(&key).enumerate() {
            let t = fill[k];
            fill[k] += 1;
            (x[t], y[t], z[t], id[t]) =
                (f64::from(p[0]), f64::from(p[1]), f64::from(p[2]), i as u32);
        }
        Self {
            min: lo,
            inv,
            cell,
            n,
            start,
            x,
            y,
            z,
            id,
        }
    }

    /// The cell of `p` (possibly outside the grid) and its position inside that cell, in
    /// cells (each in `[0, 1)` up to rounding).
    fn locate(&self, p: &P3) -> ([i64; 2], [f64; 2]) {
        let fx = (f64::from(p[0]) - self.min[0]) * self.inv;
        let fz = (f64::from(p[2]) - self.min[1]) * self.inv;
        let c = [fx.floor() as i64, fz.floor() as i64];
        (c, [fx - c[0] as f64, fz - c[1] as f64])
    }

    /// The points of cell `(cx, cz)`, empty outside the grid.
    fn cell_range(&self, cx: i64, cz: i64) -> std::ops::Range<usize> {
        if cx < 0 || cz < 0 || cx >= self.n[0] || cz >= self.n[1] {
            return 0..0;
        }
        let k = (cx * self.n[1] + cz) as usize;
        self.start[k]..self.start[k + 1]
    }
}

/// [`ball_query`] with a grid: the same result (same squared distances and comparisons,
/// candidates taken in index order), in time about proportional to the points near each
/// centre instead of all points.
pub fn ball_query_grid(xyz: &[P3], centres: &[P3], r: f64, k: usize) -> Vec<i64> {
    let r2 = r * r;
    let mut out = vec![0i64; centres.len() * k];
    if k == 0 || xyz.is_empty() {
        return out;
    }
    // |dx| < r for every match (d2 < r2 implies dx*dx < r*r), so with cells a little wider
    // than r every match lies in the 3x3 cells around the centre's.
    let g = Cells::new(xyz, r * (1.0 + 1e-6));
    let mut found: Vec<u32> = Vec::new();
    for (c, row) in centres.iter().zip(out.chunks_exact_mut(k)) {
        found.clear();
        let (cc, _) = g.locate(c);
        let q = c.map(f64::from);
        let (z0, z1) = ((cc[1] - 1).max(0), (cc[1] + 1).min(g.n[1] - 1));
        for dx in -1..=1 {
            if z0 > z1 {
                break;
            }
            // the (up to) three cells of one column are contiguous in `x/y/z/id`
            let cols = g.cell_range(cc[0] + dx, z0).start..g.cell_range(cc[0] + dx, z1).end;
            for t in cols {
                let (ex, ey, ez) = (g.x[t] - q[0], g.y[t] - q[1], g.z[t] - q[2]);
                if ex * ex + ey * ey + ez * ez < r2 {
                    found.push(g.id[t]);
                }
            }
        }
        found.sort_unstable();
        let cnt = found.len().min(k);
        for (o, &i) in row.iter_mut().zip(&found[..cnt]) {
            *o = i64::from(i);
        }
        if cnt > 0 {
            let first = row[0];
            row[cnt..].fill(first);
        }
    }
    out
}

/// [`three_nn`] with a grid: the same result (the three smallest `(d2, index)`), searching
/// rings of cells outwards until no unseen point can be closer than the third found.
pub fn three_nn_grid(unknown: &[P3], known: &[P3]) -> Option<ThreeNn> {
    if known.len() < 3 {
        return None;
    }
    let (lo, hi) = bounds_xz(known);
    let area = ((hi[0] - lo[0]) * (hi[1] - lo[1])).max(1e-6);
    let g = Cells::new(
        known,
        (THREE_NN_PER_CELL * area / known.len() as f64).sqrt(),
    );
    let max_ring = g.n[0].max(g.n[1]) + 1;
    let mut idx = Vec::with_capacity(unknown.len());
    let mut wts = Vec::with_capacity(unknown.len());
    for u in unknown {
        let mut best = [(f64::INFINITY, usize::MAX); 3];
        let (c, f) = g.locate(u);
        let q = u.map(f64::from);
        // How far u is from the sides of its own cell, in cells, less a margin for rounding.
        let near = [f[0], 1.0 - f[0], f[1], 1.0 - f[1]].map(|v| (v - 1e-6).max(0.0));
        let mut s = 0i64;
        loop {
            ring(&g, c, s, |range| {
                for t in range {
                    let (ex, ey, ez) = (q[0] - g.x[t], q[1] - g.y[t], q[2] - g.z[t]);
                    let d = ex * ex + ey * ey + ez * ez;
                    let j = g.id[t] as usize;
                    if (d, j) < best[2] {
                        let mut w = 2;
                        while w > 0 && (d, j) < best[w - 1] {
                            best[w] = best[w - 1];
                            w -= 1;
                        }
                        best[w] = (d, j);
                    }
                }
            });
            // Unseen points lie beyond one of the searched square's sides that still has
            // cells past it: at least (s + near) cells away in x or z.
            let open = [
                c[0] - s > 0,
                c[0] + s < g.n[0] - 1,
                c[1] - s > 0,
                c[1] + s < g.n[1] - 1,
            ];
            let reach = (0..4)
                .filter(|&i| open[i])
                .map(|i| (s as f64 + near[i]) * g.cell)
                .fold(f64::INFINITY, f64::min);
            if best[2].1 != usize::MAX && best[2].0 < reach * reach * (1.0 - 1e-9) {
                break;
            }
            if reach == f64::INFINITY || s > max_ring + c[0].abs().max(c[1].abs()) {
                break;
            }
            s += 1;
        }
        let recip = best.map(|(d, _)| 1.0 / (d.sqrt() + 1e-8));
        let norm: f64 = recip.iter().sum();
        idx.push(best.map(|(_, j)| j as i64));
        wts.push(recip.map(|w| (w / norm) as f32));
    }
    Some((idx, wts))
}

/// Known points per cell that [`three_nn_grid`] aims at.
const THREE_NN_PER_CELL: f64 = 2.0;

/// The cells of `g` at Chebyshev distance exactly `s` from cell `c` that lie in the grid, each
/// as its range of points (a ring's left and right columns as one range each).
fn ring(g: &Cells, c: [i64; 2], s: i64, mut f: impl FnMut(std::ops::Range<usize>)) {
    if s == 0 {
        f(g.cell_range(c[0], c[1]));
        return;
    }
    let (z0, z1) = ((c[1] - s).max(0), (c[1] + s).min(g.n[1] - 1));
    for x in [c[0] - s, c[0] + s] {
        if x >= 0 && x < g.n[0] && z0 <= z1 {
            f(g.cell_range(x, z0).start..g.cell_range(x, z1).end);
        }
    }
    for x in (c[0] - s + 1).max(0)..=(c[0] + s - 1).min(g.n[0] - 1) {
        for z in [c[1] - s, c[1] + s] {
            f(g.cell_range(x, z));
        }
    }
}

#[cfg(test)]
mod grid_tests {
    use super::*;

    /// A seeded cloud with duplicates and points on a few planes (ties in distance).
    fn cloud(n: usize, seed: u64) -> Vec<P3> {
        let mut s = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        let mut next = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 33) as f64 / (1u64 << 31) as f64) as f32
        };
        let mut v: Vec<P3> = (0..n)
            .map(|i| {
                let q = [next() * 60.0 - 30.0, next() * 3.0 - 1.0, next() * 50.0];
                if i % 7 == 0 {
                    [q[0].round(), 1.5, q[2].round()]
                } else {
                    q
                }
            })
            .collect();
        for i in (0..n).step_by(13).skip(1) {
            v[i] = v[i - 1];
        }
        v
    }

    /// Lane-wise [`fps`] equals the sequential scan, ties included: clouds with duplicates and
    /// points on planes, sizes that are and are not a multiple of the lane count, `m > n` (once
    /// every distance is 0 the rule repeats indices from 0).
    #[test]
    fn fps_equals_the_sequential_scan() {
        for seed in 0..6 {
            for n in [1usize, 5, 8, 9, 64, 128, 512, 513, 1500, 1503] {
                let xyz = cloud(n, seed);
                for m in [1usize, 7, n.min(300), n + 3] {
                    let want = fps_reference(&xyz, m);
                    assert_eq!(fps(&xyz, m), want, "seed {seed} n {n} m {m}");
                    // both of fps's paths, whatever the size
                    let mut scan = vec![0];
                    fps_scan(&xyz, m, &mut scan);
                    scan.truncate(m);
                    assert_eq!(scan, want, "scan: seed {seed} n {n} m {m}");
                    let mut s = FpsBlocks::new(&xyz);
                    let mut blocks = vec![0i64];
                    for _ in 1..m {
                        let last = blocks[blocks.len() - 1] as usize;
                        blocks.push(s.step(last) as i64);
                    }
                    assert_eq!(blocks, want, "blocks: seed {seed} n {n} m {m}");
                }
            }
        }
        // All points equal: every distance 0, the first index each time.
        let same = vec![[1.0f32, 2.0, 3.0]; 20];
        assert_eq!(fps(&same, 4), [0, 0, 0, 0]);
    }

    #[test]
    fn roi_pool_with_a_grid_equals_the_scan_of_every_point() {
        for seed in 0..6 {
            let xyz = cloud(3000, seed);
            let pool = RoiPool::new(&xyz);
            let mut boxes: Vec<[f64; 7]> = Vec::new();
            for (n, &c) in fps(&xyz, 40).iter().enumerate() {
                let q = xyz[c as usize];
                let t = n as f64;
                // bottom centre at a point, every heading, sizes from small to large
                boxes.push([
                    f64::from(q[0]),
                    f64::from(q[1]) + 0.8,
                    f64::from(q[2]),
                    1.5,
                    0.3 + 0.1 * t,
                    0.5 + 0.25 * t,
                    t * 0.7 - 3.0,
                ]);
            }
            // on a cell boundary and a point's own coordinate, outside the cloud, not finite
            boxes.push([0.0, 1.5, 10.0, 2.0, 2.0, 2.0, 0.0]);
            boxes.push([500.0, 0.0, -300.0, 1.5, 1.6, 3.9, 1.0]);
            boxes.push([f64::NAN, 0.0, 10.0, 1.5, 1.6, 3.9, 0.0]);
            boxes.push([3.0, 0.0, 10.0, 1.5, 1.6, 3.9, f64::INFINITY]);
            for b in &boxes {
                for (extra, p) in [(1.0, 128), (0.0, 16), (0.2, 5)] {
                    assert_eq!(
                        pool.pool(b, extra, p),
                        roi_pool(&xyz, b, extra, p),
                        "seed {seed} box {b:?} extra {extra}"
                    );
                }
            }
            assert!(boxes[..40].iter().any(|b| !roi_pool(&xyz, b, 1.0, 8).1));
        }
        let empty: Vec<P3> = Vec::new();
        let b = [0.0, 1.0, 5.0, 1.5, 1.6, 3.9, 0.0];
        assert_eq!(RoiPool::new(&empty).pool(&b, 1.0, 4), (vec![0; 4], true));
    }

    #[test]
    fn grid_forms_equal_the_brute_force_ones() {
        for seed in 0..6 {
            let xyz = cloud(1500, seed);
            let centres: Vec<P3> = fps(&xyz, 200).iter().map(|&i| xyz[i as usize]).collect();
            for (r, k) in [(0.8, 16), (1.6, 16), (3.2, 8), (6.4, 32), (0.05, 4)] {
                assert_eq!(
                    ball_query_grid(&xyz, &centres, r, k),
                    ball_query(&xyz, &centres, r, k),
                    "seed {seed} r {r}"
                );
            }
            let a = three_nn_grid(&xyz, &centres).unwrap();
            let b = three_nn(&xyz, &centres).unwrap();
            assert_eq!(a, b, "seed {seed}");
            // queries far outside the known points
            let far: Vec<P3> = xyz
                .iter()
                .map(|p| [p[0] * 3.0, p[1], p[2] - 80.0])
                .collect();
            assert_eq!(
                three_nn_grid(&far, &centres[..5]),
                three_nn(&far, &centres[..5])
            );
        }
    }
}
