//! Pre-processing, as `cumodels` does it at inference (pure functions, no ONNX Runtime):
//! velodyne points to the camera rect frame and the field-of-view crop (through cu-core's
//! [`Calib`], the one velo -> rect and projection), the deterministic point
//! budget and every index input of the RPN ([`crate::index_ops`]).

use crate::contract::{NetConfig, PointsConfig};
use crate::index_ops::{self, P3};
use cu_core::kitti::VeloPoint;
use cu_core::{Calib, Vec3};

/// Whether a rect point is kept by the crop of `cumodels.data.fov_mask`: in front of the
/// camera and projecting into the image ([`Calib::in_image`], cu-core's one projection), and
/// inside the configured `area_x/y/z` (inclusive).
pub fn in_fov(cfg: &PointsConfig, calib: &Calib, p: &Vec3, image_size: (f64, f64)) -> bool {
    let inside = |x: f64, r: &[f64; 2]| x >= r[0] && x <= r[1];
    // the area first: it is cheaper than the projection and rejects the points behind
    inside(p.z, &cfg.area_z)
        && inside(p.x, &cfg.area_x)
        && inside(p.y, &cfg.area_y)
        && calib.in_image(p, image_size)
}

/// The frame's points in the field of view, in file order: rect coordinates as `f32` and
/// the intensities.
pub fn fov_points(
    cfg: &PointsConfig,
    calib: &Calib,
    scan: &[VeloPoint],
    image_size: (f64, f64),
) -> (Vec<P3>, Vec<f32>) {
    let mut pts = Vec::new();
    let mut inten = Vec::new();
    for p in scan {
        let r = calib.velo_to_rect(&Vec3::new(
            f64::from(p[0]),
            f64::from(p[1]),
            f64::from(p[2]),
        ));
        if in_fov(cfg, calib, &r, image_size) {
            pts.push([r.x as f32, r.y as f32, r.z as f32]);
            inten.push(p[3]);
        }
    }
    (pts, inten)
}

/// One RPN set-abstraction level's indices: centres and one group matrix per scale
/// (row-major `[M, K]`).
#[derive(Debug, Clone, PartialEq)]
pub struct SaIndices {
    /// FPS centres `[M]` into the previous level.
    pub centers: Vec<i64>,
    /// Ball-query groups, one `[M * K]` per scale.
    pub groups: Vec<Vec<i64>>,
}

/// One FP step's three-NN indices and weights.
#[derive(Debug, Clone, PartialEq)]
pub struct FpIndices {
    /// `[N_k, 3]` indices into level `k + 1`.
    pub idx: Vec<[i64; 3]>,
    /// `[N_k, 3]` weights.
    pub weight: Vec<[f32; 3]>,
}

/// Everything the RPN graph takes for one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct RpnInput {
    /// The sampled points `[N, 3]`, camera rect.
    pub points: Vec<P3>,
    /// Their intensities `[N]`.
    pub intensity: Vec<f32>,
    /// Per SA level.
    pub sa: Vec<SaIndices>,
    /// Per FP step `k` (level `k + 1` -> level `k`).
    pub fp: Vec<FpIndices>,
}

/// The point budget and the RPN index inputs of a frame's FOV points (`cumodels.train.
/// rpn_sample` with no RNG, then `pipeline.rpn_indices`). `None` when there is no point.
///
/// One thread: spreading these ops over the cores (the first FP step's three-NN, half the ROIs,
/// half the crop on a second thread) made them about 0.5 ms faster but the ONNX graphs that
/// follow slower, and the frame no faster (crates/cu-infer/README.md, "Speed").
pub fn rpn_input(cfg: &NetConfig, fov: &[P3], intensity: &[f32]) -> Option<RpnInput> {
    if fov.is_empty() {
        return None;
    }
    let sel = match cfg.points.keep_beyond {
        None => index_ops::subsample_points(fov.len(), cfg.points.num_points),
        Some(d) => {
            let depth: Vec<f64> = fov.iter().map(|p| f64::from(p[2])).collect();
            index_ops::subsample_points_range(&depth, cfg.points.num_points, d)
        }
    };
    let points: Vec<P3> = sel.iter().map(|&i| fov[i as usize]).collect();
    let intensity: Vec<f32> = sel
        .iter()
        .map(|&i| intensity.get(i as usize).copied().unwrap_or(0.0))
        .collect();
    let Some(first) = cfg.rpn.sa.first() else {
        // no SA level: nothing to index (and no level for an FP step)
        return cfg.rpn.fp.is_empty().then(|| RpnInput {
            points,
            intensity,
            sa: Vec::new(),
            fp: Vec::new(),
        });
    };
    let centers0 = index_ops::fps(&points, first.npoint);
    let level1: Vec<P3> = centers0.iter().map(|&c| points[c as usize]).collect();
    let (sa, levels) = levels_after_first(cfg, &points, centers0, &level1)?;
    let mut fp = Vec::with_capacity(cfg.rpn.fp.len());
    for k in 0..cfg.rpn.fp.len() {
        let (idx, weight) = index_ops::three_nn_grid(levels.get(k)?, levels.get(k + 1)?)?;
        fp.push(FpIndices { idx, weight });
    }
    Some(RpnInput {
        points,
        intensity,
        sa,
        fp,
    })
}

/// The SA indices of every level given the first level's centres, and the points of every
/// level (level 0 = `points`).
fn levels_after_first(
    cfg: &NetConfig,
    points: &[P3],
    centers0: Vec<i64>,
    level1: &[P3],
) -> Option<(Vec<SaIndices>, Vec<Vec<P3>>)> {
    let mut levels: Vec<Vec<P3>> = vec![points.to_vec(), level1.to_vec()];
    let mut centers = vec![centers0];
    for l in cfg.rpn.sa.iter().skip(1) {
        let cur = levels.last()?;
        let c = index_ops::fps(cur, l.npoint);
        let new: Vec<P3> = c.iter().map(|&i| cur[i as usize]).collect();
        centers.push(c);
        levels.push(new);
    }
    let sa = cfg
        .rpn
        .sa
        .iter()
        .zip(centers)
        .zip(levels.windows(2))
        .map(|((l, centers), w)| SaIndices {
            centers,
            groups: l
                .radius
                .iter()
                .zip(&l.nsample)
                .map(|(&r, &k)| index_ops::ball_query_grid(&w[0], &w[1], r, k))
                .collect(),
        })
        .collect();
    Some((sa, levels))
}

/// Width and height of a PNG from its header (`None` if not a PNG).
///
/// ```
/// use cu_infer::pre::png_size;
///
/// // The signature, the IHDR chunk's length and type, then width and height (big-endian).
/// let mut head = b"\x89PNG\r\n\x1a\n\0\0\0\x0dIHDR".to_vec();
/// head.extend(1242u32.to_be_bytes());
/// head.extend(375u32.to_be_bytes());
/// assert_eq!(png_size(&head), Some((1242.0, 375.0)));
/// assert_eq!(png_size(b"GIF89a"), None);
/// ```
pub fn png_size(head: &[u8]) -> Option<(f64, f64)> {
    if head.len() < 24 || &head[..8] != b"\x89PNG\r\n\x1a\n" {
        return None;
    }
    let w = u32::from_be_bytes([head[16], head[17], head[18], head[19]]);
    let h = u32::from_be_bytes([head[20], head[21], head[22], head[23]]);
    Some((f64::from(w), f64::from(h)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    fn calib() -> Calib {
        let text = "P2: 721.5 0 609.6 44.9 0 721.5 172.9 0.2 0 0 1 0.003\nR0_rect: 1 0 0 0 1 0 0 0 1\nTr_velo_to_cam: 0 -1 0 0 0 0 -1 -0.08 1 0 0 -0.27\n";
        Calib::parse(text, Path::new("toy.txt")).unwrap()
    }

    #[test]
    fn the_crop_keeps_points_ahead_in_the_image_and_the_area() {
        let c = calib();
        let p = [10.0f32, 1.0, -1.0, 0.5];
        let cfg: PointsConfig = serde_json::from_str(
            r#"{"num_points": 4, "use_intensity": false, "area_x": [-40, 40], "area_y": [-1, 3], "area_z": [0, 70.4], "image_size": [1242, 375]}"#,
        )
        .unwrap();
        let scan = [
            p,
            [-10.0, 0.0, 0.0, 0.1],
            [10.0, 0.0, 5.0, 0.2],
            [100.0, 0.0, -1.0, 0.3],
        ];
        let (pts, inten) = fov_points(&cfg, &c, &scan, (1242.0, 375.0));
        assert_eq!(pts.len(), 1, "behind, too high and too far are cropped");
        assert_eq!(inten, vec![0.5]);
    }

    #[test]
    fn png_size_reads_the_header() {
        let mut h = b"\x89PNG\r\n\x1a\n\0\0\0\rIHDR".to_vec();
        h.extend_from_slice(&1242u32.to_be_bytes());
        h.extend_from_slice(&375u32.to_be_bytes());
        assert_eq!(png_size(&h), Some((1242.0, 375.0)));
        assert_eq!(png_size(b"GIF89a"), None);
    }
}
