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

/// Up to this many points [`fps`] scans every point at each step: the blocks' set-up (a sort
/// and the bounding boxes) costs more than it saves on an ROI's 128 points.
const FPS_SCAN_MAX: usize = 512;

/// [`fps`]'s rule by the plain scan of every point at each step, after the first index
/// (already in `out`).
fn fps_scan(xyz: &[P3], m: usize, out: &mut Vec<i64>) {
    let p: Vec<[f64; 3]> = xyz.iter().map(|q| q.map(f64::from)).collect();
    let mut dist = vec![f64::INFINITY; p.len()];
    let mut last = 0usize;
    for _ in 1..m {
        let c = p[last];
        let (mut best, mut arg) = (f64::NEG_INFINITY, 0usize);
        for (i, (q, d_old)) in p.iter().zip(dist.iter_mut()).enumerate() {
            let (dx, dy, dz) = (q[0] - c[0], q[1] - c[1], q[2] - c[2]);
            let d = dx * dx + dy * dy + dz * dz;
            if d < *d_old {
                *d_old = d;
            }
            // strictly greater: the lowest index on a tie
            if *d_old > best {
                (best, arg) = (*d_old, i);
            }
        }
        last = arg;
        out.push(last as i64);
    }
}

/// Whether `(v, i)` comes before `(best, arg)` in FPS's order: the larger distance, on an exact
/// tie the lower original index (distances are never NaN: finite points, or infinity).
fn beats(v: f64, i: usize, best: f64, arg: usize) -> bool {
    match v.total_cmp(&best) {
        std::cmp::Ordering::Greater => true,
        std::cmp::Ordering::Equal => i < arg,
        std::cmp::Ordering::Less => false,
    }
}

/// Points per block of [`FpsBlocks`].
const FPS_BLOCK: usize = 32;

/// [`fps`]'s state: the points in spatial order (cells of a coarse grid with about
/// [`FPS_BLOCK`] points each), cut into blocks of [`FPS_BLOCK`]; per point its squared distance
/// to the nearest chosen point, per block its bounding box, its largest distance and the lowest
/// original index reaching it.
///
/// A step skips a block whose bounding box is at least the block's largest distance away from
/// the new centre: every squared distance there is at least that bound (computed with the same
/// monotone `f64` rounding), so no distance of the block can fall. The argmax over the blocks'
/// maxima, lowest original index on a tie, is the first maximum of the sequential rule.
struct FpsBlocks {
    /// Coordinates in spatial order, `f64`.
    p: Vec<[f64; 3]>,
    /// Original index of each sorted point.
    orig: Vec<usize>,
    /// Sorted position of each original index.
    pos: Vec<usize>,
    /// Squared distance to the nearest chosen point, per sorted point.
    dist: Vec<f64>,
    /// Per block: min corner, max corner, largest distance, its lowest original index.
    blocks: Vec<([f64; 3], [f64; 3], f64, usize)>,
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
        let p: Vec<[f64; 3]> = orig.iter().map(|&j| xyz[j].map(f64::from)).collect();
        let blocks = p
            .chunks(FPS_BLOCK)
            .map(|b| {
                let (lo, hi) = bounds(b.iter().copied());
                (lo, hi, f64::INFINITY, 0)
            })
            .collect();
        Self {
            p,
            orig,
            pos,
            dist: vec![f64::INFINITY; n],
            blocks,
        }
    }

    /// Lowers every distance by the distance to original point `last`; returns the next
    /// centre's original index.
    fn step(&mut self, last: usize) -> usize {
        let c = self.p[self.pos[last]];
        for (k, (lo, hi, bmax, barg)) in self.blocks.iter_mut().enumerate() {
            let gap = |a: usize| {
                if lo[a] - c[a] > 0.0 {
                    lo[a] - c[a]
                } else if c[a] - hi[a] > 0.0 {
                    c[a] - hi[a]
                } else {
                    0.0
                }
            };
            let (gx, gy, gz) = (gap(0), gap(1), gap(2));
            if gx * gx + gy * gy + gz * gz >= *bmax {
                continue;
            }
            let (mut best, mut arg) = (f64::NEG_INFINITY, usize::MAX);
            let t0 = k * FPS_BLOCK;
            let t1 = (t0 + FPS_BLOCK).min(self.p.len());
            for t in t0..t1 {
                let q = self.p[t];
                let (dx, dy, dz) = (q[0] - c[0], q[1] - c[1], q[2] - c[2]);
                let d = dx * dx + dy * dy + dz * dz;
                if d < self.dist[t] {
                    self.dist[t] = d;
                }
                let v = self.dist[t];
                if beats(v, self.orig[t], best, arg) {
                    (best, arg) = (v, self.orig[t]);
                }
            }
            (*bmax, *barg) = (best, arg);
        }
        let (mut best, mut arg) = (f64::NEG_INFINITY, usize::MAX);
        for &(_, _, v, i) in &self.blocks {
            if beats(v, i, best, arg) {
                (best, arg) = (v, i);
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
    grid: Grid2,
    found: Vec<usize>,
}

impl<'a> RoiPool<'a> {
    /// The grid over `xyz` (cells of 1 m).
    pub fn new(xyz: &'a [P3]) -> Self {
        Self {
            xyz,
            grid: Grid2::new(xyz, 1.0),
            found: Vec::new(),
        }
    }

    /// [`roi_pool`]`(xyz, bbox, extra, p)`.
    pub fn pool(&mut self, bbox: &[f64; 7], extra: f64, p: usize) -> (Vec<i64>, bool) {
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
        self.found.clear();
        for x in x0..=x1 {
            for z in z0..=z1 {
                for &i in &g.cells[(x * g.n[1] + z) as usize] {
                    let q = &self.xyz[i as usize];
                    if t.contains_xyz(f64::from(q[0]), f64::from(q[1]), f64::from(q[2])) {
                        self.found.push(i as usize);
                    }
                }
            }
        }
        self.found.sort_unstable();
        pooled(&self.found, p)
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

/// A uniform grid over the x-z plane (camera rect: the ground plane) of a point set, for
/// the fast forms of [`ball_query`] and [`three_nn`]. Cells hold point indices ascending.
#[derive(Debug)]
struct Grid2 {
    min: [f64; 2],
    inv: f64,
    cell: f64,
    n: [i64; 2],
    cells: Vec<Vec<u32>>,
}

impl Grid2 {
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
        let mut g = Self {
            min: lo,
            inv: 1.0 / cell,
            cell,
            n,
            cells: vec![Vec::new(); (n[0] * n[1]) as usize],
        };
        for (i, p) in xyz.iter().enumerate() {
            let c = g.coord(p);
            let k = g.index(c[0], c[1]);
            g.cells[k].push(i as u32);
        }
        g
    }
    fn coord(&self, p: &P3) -> [i64; 2] {
        let cx = ((f64::from(p[0]) - self.min[0]) * self.inv).floor() as i64;
        let cz = ((f64::from(p[2]) - self.min[1]) * self.inv).floor() as i64;
        [cx, cz]
    }
    fn index(&self, cx: i64, cz: i64) -> usize {
        (cx.clamp(0, self.n[0] - 1) * self.n[1] + cz.clamp(0, self.n[1] - 1)) as usize
    }
    /// Cells at Chebyshev distance exactly `s` from cell `c` that lie in the grid.
    fn ring(&self, c: [i64; 2], s: i64, mut f: impl FnMut(&[u32])) {
        let inside = |x: i64, z: i64| x >= 0 && z >= 0 && x < self.n[0] && z < self.n[1];
        for dx in -s..=s {
            let edge = dx == -s || dx == s;
            let mut dz = -s;
            while dz <= s {
                let (x, z) = (c[0] + dx, c[1] + dz);
                if inside(x, z) {
                    f(&self.cells[(x * self.n[1] + z) as usize]);
                }
                dz += if edge || s == 0 { 1 } else { 2 * s };
            }
        }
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
    let g = Grid2::new(xyz, r * (1.0 + 1e-6));
    let mut found: Vec<u32> = Vec::new();
    for (c, row) in centres.iter().zip(out.chunks_exact_mut(k)) {
        found.clear();
        let cc = g.coord(c);
        for dx in -1..=1 {
            for dz in -1..=1 {
                let (x, z) = (cc[0] + dx, cc[1] + dz);
                if x < 0 || z < 0 || x >= g.n[0] || z >= g.n[1] {
                    continue;
                }
                for &i in &g.cells[(x * g.n[1] + z) as usize] {
                    if d2(&xyz[i as usize], c) < r2 {
                        found.push(i);
                    }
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
    let g = Grid2::new(known, (2.0 * area / known.len() as f64).sqrt());
    let max_ring = g.n[0].max(g.n[1]) + 1;
    let mut idx = Vec::with_capacity(unknown.len());
    let mut wts = Vec::with_capacity(unknown.len());
    for u in unknown {
        let mut best = [(f64::INFINITY, usize::MAX); 3];
        let c = g.coord(u);
        // The query may lie outside the known points' grid: unseen points are then at
        // least (s - off) cells away after ring s, `off` = how far outside it is.
        let off = (-c[0])
            .max(c[0] - (g.n[0] - 1))
            .max(-c[1])
            .max(c[1] - (g.n[1] - 1))
            .max(0);
        let mut s = 0;
        loop {
            g.ring(c, s, |cell| {
                for &j in cell {
                    let j = j as usize;
                    let d = d2(u, &known[j]);
                    if (d, j) < best[2] {
                        let mut t = 2;
                        while t > 0 && (d, j) < best[t - 1] {
                            best[t] = best[t - 1];
                            t -= 1;
                        }
                        best[t] = (d, j);
                    }
                }
            });
            let reach = (s - off).max(0) as f64 * g.cell;
            if best[2].1 != usize::MAX && best[2].0 < reach * reach * (1.0 - 1e-9) {
                break;
            }
            if s > max_ring + off {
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

    /// The rule of [`fps`] as written: one sequential scan, strictly greater replaces.
    fn fps_sequential(xyz: &[P3], m: usize) -> Vec<i64> {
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

    /// Lane-wise [`fps`] equals the sequential scan, ties included: clouds with duplicates and
    /// points on planes, sizes that are and are not a multiple of the lane count, `m > n` (once
    /// every distance is 0 the rule repeats indices from 0).
    #[test]
    fn fps_equals_the_sequential_scan() {
        for seed in 0..6 {
            for n in [1usize, 5, 8, 9, 64, 128, 512, 513, 1500, 1503] {
                let xyz = cloud(n, seed);
                for m in [1usize, 7, n.min(300), n + 3] {
                    let want = fps_sequential(&xyz, m);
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
            let mut pool = RoiPool::new(&xyz);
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
