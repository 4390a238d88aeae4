//! Statistics that compare a synthetic dataset with real KITTI frames: points per scan,
//! share of points in the camera's view, points on a car by distance, objects per frame,
//! occlusion and truncation levels.

use cu_core::box3::Vec3;
use cu_core::calib::Calib;
use cu_core::kitti::{Object, ObjectType, VeloPoint};
use cu_core::points::BoxTest;
use serde::{Deserialize, Serialize};

/// Upper edges (metres, exclusive) of the distance bins of [`Summary::car_points`]; the
/// last bin is open.
pub const RANGE_BINS: [f64; 6] = [10.0, 20.0, 30.0, 40.0, 50.0, 70.0];

/// Upper edges of the truncation bins of [`Summary::truncation`]: `0`, `(0, 0.15]`,
/// `(0.15, 0.5]`, `> 0.5`.
pub const TRUNCATION_BINS: [f64; 3] = [0.0, 0.15, 0.5];

/// One labelled (non-DontCare) object's statistics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObjectStats {
    /// Type.
    pub kind: String,
    /// Ground range of the box from the camera, metres.
    pub range: f64,
    /// LiDAR points inside its 3D box.
    pub points: usize,
    /// Occlusion level as labelled.
    pub occluded: i32,
    /// Truncation as labelled.
    pub truncated: f64,
}

/// One frame's statistics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameStats {
    /// Points in the scan.
    pub points: usize,
    /// Points that project into the image (in front of the camera).
    pub fov_points: usize,
    /// Points behind the sensor (x < 0).
    pub rear_points: usize,
    /// Sum of the reflectance values.
    pub reflectance_sum: f64,
    /// Labelled objects.
    pub objects: Vec<ObjectStats>,
    /// DontCare lines.
    pub dont_care: usize,
}

/// Statistics of one frame: its scan, its labels and its calibration, with an image of
/// `image_size` px.
pub fn frame_stats(
    points: &[VeloPoint],
    objects: &[Object],
    calib: &Calib,
    image_size: (f64, f64),
) -> FrameStats {
    let rect: Vec<Vec3> = points
        .iter()
        .map(|p| calib.velo_to_rect(&Vec3::new(p[0] as f64, p[1] as f64, p[2] as f64)))
        .collect();
    let fov_points = rect
        .iter()
        .filter(|p| calib.in_image(p, image_size))
        .count();
    let mut out = Vec::new();
    let mut dont_care = 0;
    for o in objects {
        if o.kind == ObjectType::DontCare {
            dont_care += 1;
            continue;
        }
        let t = BoxTest::new(&o.box3, 0.0);
        out.push(ObjectStats {
            kind: o.kind.as_str().to_string(),
            range: o.box3.ground_range(),
            points: rect.iter().filter(|p| t.contains(p)).count(),
            occluded: o.occluded,
            truncated: o.truncated,
        });
    }
    FrameStats {
        points: points.len(),
        fov_points,
        rear_points: points.iter().filter(|p| p[0] < 0.0).count(),
        reflectance_sum: points.iter().map(|p| p[3] as f64).sum(),
        objects: out,
        dont_care,
    }
}

/// Points on cars in one distance bin.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RangeBin {
    /// Lower edge, metres.
    pub from: f64,
    /// Upper edge, metres (infinite for the last bin).
    pub to: f64,
    /// Cars in the bin.
    pub cars: usize,
    /// Mean points per car (0 if none).
    pub mean: f64,
    /// Median points per car (0 if none).
    pub median: f64,
}

/// A dataset's summary.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Frames.
    pub frames: usize,
    /// Mean points per scan.
    pub points_per_scan: f64,
    /// Share of all points that fall in the camera's view.
    pub fov_share: f64,
    /// Share of all points behind the sensor (x < 0).
    pub rear_share: f64,
    /// Mean reflectance of all points.
    pub mean_reflectance: f64,
    /// Points on Car boxes by distance ([`RANGE_BINS`]).
    pub car_points: Vec<RangeBin>,
    /// Labelled objects per frame, by type (sorted by name).
    pub objects_per_frame: Vec<(String, f64)>,
    /// DontCare lines per frame.
    pub dont_care_per_frame: f64,
    /// Share of labelled objects at occlusion levels 0, 1, 2, 3.
    pub occlusion: [f64; 4],
    /// Share of labelled objects per truncation bin ([`TRUNCATION_BINS`]).
    pub truncation: [f64; 4],
}

fn median(v: &mut [usize]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_unstable();
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2] as f64
    } else {
        (v[n / 2 - 1] + v[n / 2]) as f64 / 2.0
    }
}

/// Summarises frames.
pub fn summarize(frames: &[FrameStats]) -> Summary {
    let n = frames.len().max(1) as f64;
    let total: usize = frames.iter().map(|f| f.points).sum();
    let fov: usize = frames.iter().map(|f| f.fov_points).sum();
    let objs: Vec<&ObjectStats> = frames.iter().flat_map(|f| &f.objects).collect();
    let mut car_points = Vec::new();
    let mut lo = 0.0;
    for hi in RANGE_BINS.iter().copied().chain([f64::INFINITY]) {
        let mut v: Vec<usize> = objs
            .iter()
            .filter(|o| o.kind == "Car" && o.range >= lo && o.range < hi)
            .map(|o| o.points)
            .collect();
        let mean = if v.is_empty() {
            0.0
        } else {
            v.iter().sum::<usize>() as f64 / v.len() as f64
        };
        car_points.push(RangeBin {
            from: lo,
            to: hi,
            cars: v.len(),
            mean,
            median: median(&mut v),
        });
        lo = hi;
    }
    let mut per_type = std::collections::BTreeMap::new();
    for o in &objs {
        *per_type.entry(o.kind.clone()).or_insert(0usize) += 1;
    }
    let m = objs.len().max(1) as f64;
    let mut occlusion = [0.0; 4];
    let mut truncation = [0.0; 4];
    for o in &objs {
        if let Some(s) = occlusion.get_mut(o.occluded.clamp(0, 3) as usize) {
            *s += 1.0 / m;
        }
        let bin = TRUNCATION_BINS
            .iter()
            .position(|&e| o.truncated <= e)
            .unwrap_or(TRUNCATION_BINS.len());
        truncation[bin] += 1.0 / m;
    }
    Summary {
        frames: frames.len(),
        points_per_scan: total as f64 / n,
        fov_share: fov as f64 / total.max(1) as f64,
        rear_share: frames.iter().map(|f| f.rear_points).sum::<usize>() as f64
            / total.max(1) as f64,
        mean_reflectance: frames.iter().map(|f| f.reflectance_sum).sum::<f64>()
            / total.max(1) as f64,
        car_points,
        objects_per_frame: per_type
            .into_iter()
            .map(|(k, c)| (k, c as f64 / n))
            .collect(),
        dont_care_per_frame: frames.iter().map(|f| f.dont_care).sum::<usize>() as f64 / n,
        occlusion,
        truncation,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn summary_bins_and_shares() {
        let o = |kind: &str, range, points, occluded, truncated| ObjectStats {
            kind: kind.into(),
            range,
            points,
            occluded,
            truncated,
        };
        let f = FrameStats {
            points: 100,
            fov_points: 20,
            rear_points: 50,
            reflectance_sum: 25.0,
            objects: vec![
                o("Car", 5.0, 1000, 0, 0.0),
                o("Car", 8.0, 500, 1, 0.3),
                o("Car", 45.0, 30, 2, 0.0),
                o("Pedestrian", 12.0, 80, 0, 0.0),
            ],
            dont_care: 2,
        };
        let s = summarize(&[f.clone(), f]);
        assert!((s.points_per_scan - 100.0).abs() < 1e-12);
        assert!((s.fov_share - 0.2).abs() < 1e-12);
        assert!((s.rear_share - 0.5).abs() < 1e-12);
        assert!((s.mean_reflectance - 0.25).abs() < 1e-12);
        assert_eq!(s.car_points[0].cars, 4);
        assert!((s.car_points[0].mean - 750.0).abs() < 1e-12);
        assert!((s.car_points[4].median - 30.0).abs() < 1e-12);
        assert_eq!(
            s.objects_per_frame,
            vec![("Car".into(), 3.0), ("Pedestrian".into(), 1.0)]
        );
        assert!((s.occlusion[0] - 0.5).abs() < 1e-12);
        assert!((s.truncation[2] - 0.25).abs() < 1e-12);
        assert!((s.dont_care_per_frame - 2.0).abs() < 1e-12);
    }
}
