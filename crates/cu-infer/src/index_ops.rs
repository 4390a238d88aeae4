//! The index operations of PointNet++ and PointRCNN, bit-for-bit the rules of the Python
//! reference (`models/src/cumodels/index_ops.py`), pinned by the shared test vectors
//! `models/testdata/index_ops.json` that both sides test against.
//!
//! Arithmetic: coordinates are `f32`; every squared distance is computed in `f64` as
//! `dx*dx + dy*dy + dz*dz` (left to right, `d = p - q`), so that both sides make the same
//! comparisons. Indices are `i64` as the ONNX graphs take them.

/// A point as the network sees it: camera rect frame, metres, `f32`.
pub type P3 = [f32; 3];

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
pub fn fps(xyz: &[P3], m: usize) -> Vec<i64> {
    let n = xyz.len();
    if n == 0 {
        return Vec::new();
    }
    let mut out = Vec::with_capacity(m);
    let mut nearest = vec![f64::INFINITY; n];
    let mut cur = 0usize;
    for _ in 0..m {
        out.push(cur as i64);
        let c = xyz[cur];
        let mut best = 0usize;
        let mut best_d = f64::NEG_INFINITY;
        for (i, (p, nd)) in xyz.iter().zip(nearest.iter_mut()).enumerate() {
            let d = d2(p, &c);
            if d < *nd {
                *nd = d;
            }
            // Strictly greater: ties keep the lowest index.
            if *nd > best_d {
                best_d = *nd;
                best = i;
            }
        }
        cur = best;
    }
    out
}

/// Ball query: for each centre, the first `k` indices of `xyz` in increasing order whose
/// squared distance is `< r * r` (strict); a short row is padded with its first index, and a
/// row with none is all 0. Returns `centres.len() * k` indices, row-major.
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
/// Enlarging adds `2 * extra` to `h, w, l` and moves the bottom down (`y += extra`); a point
/// is inside when, in the enlarged box's local frame (f64), `|lx| <= l/2`, `|lz| <= w/2` and
/// `-h <= ly <= 0`. With `cnt` inside points (ascending indices) `inside`: `cnt >= p` takes
/// `inside[(k * cnt) / p]`, `0 < cnt < p` takes `inside[k % cnt]`, and `cnt == 0` gives all
/// zeros and `empty = true`.
pub fn roi_pool(xyz: &[P3], bbox: &[f64; 7], extra: f64, p: usize) -> (Vec<i64>, bool) {
    let (x, y, z) = (bbox[0], bbox[1] + extra, bbox[2]);
    let (h, w, l) = (
        bbox[3] + 2.0 * extra,
        bbox[4] + 2.0 * extra,
        bbox[5] + 2.0 * extra,
    );
    let (s, c) = bbox[6].sin_cos();
    let inside: Vec<usize> = xyz
        .iter()
        .enumerate()
        .filter(|(_, q)| {
            let dx = q[0] as f64 - x;
            let dy = q[1] as f64 - y;
            let dz = q[2] as f64 - z;
            let lx = c * dx - s * dz;
            let lz = s * dx + c * dz;
            lx.abs() <= l / 2.0 && lz.abs() <= w / 2.0 && dy <= 0.0 && dy >= -h
        })
        .map(|(i, _)| i)
        .collect();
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

/// The deterministic point budget of inference: `n` indices of `n_in` points,
/// `floor(i * n_in / n)` when `n_in >= n`, else `i % n_in` (cyclic). Empty for `n_in == 0`.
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
