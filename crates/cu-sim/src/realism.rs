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

/// The crop of KITTI's `velodyne_reduced` and of `kitti-real-train`: a point is kept if it
/// lies in front of camera 2 and projects into the image grown by this margin (px).
pub const FOV_MARGIN_PX: f64 = 60.0;

/// Reflectance at or below which a return counts as "dark" in [`ObjectStats::dark_points`].
pub const DARK_REFLECTANCE: f32 = 0.05;

/// True if a rect point is in the camera-FOV crop (image grown by [`FOV_MARGIN_PX`]).
pub fn in_fov_crop(calib: &Calib, p: &Vec3, image_size: (f64, f64)) -> bool {
    let (u, v, d) = calib.project(p);
    let m = FOV_MARGIN_PX;
    d > 0.0 && u >= -m && u < image_size.0 + m && v >= -m && v < image_size.1 + m
}

/// Rays of the HDL-64E pattern ([`crate::SensorConfig::hdl64`]) that hit a box (camera rect
/// frame) when it stands alone: what a car-sized object would return with no occlusion,
/// no dropout and a body that filled its box.
pub fn expected_rays(b: &cu_core::box3::Box3, calib: &Calib) -> usize {
    let sensor = crate::SensorConfig::hdl64();
    let elev = sensor.elevations();
    // The box in the LiDAR frame: centre, heading axes and half sizes.
    let bottom = calib.rect_to_velo(&b.location());
    let (s, c) = crate::math::sin_cos(b.ry);
    let ahead = calib.rect_to_velo(&(b.location() + Vec3::new(c, 0.0, -s)));
    let yaw = crate::math::atan2(ahead.y - bottom.y, ahead.x - bottom.x);
    let (sy, cy) = crate::math::sin_cos(yaw);
    let centre = [bottom.x, bottom.y, bottom.z + b.h / 2.0];
    let half = [b.l / 2.0, b.w / 2.0, b.h / 2.0];
    // Azimuth extent of the corners.
    let mut az = Vec::with_capacity(4);
    for (dx, dy) in [(1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)] {
        let x = centre[0] + cy * dx * half[0] - sy * dy * half[1];
        let y = centre[1] + sy * dx * half[0] + cy * dy * half[1];
        az.push(crate::math::atan2(y, x));
    }
    let a0 = az.iter().copied().fold(f64::INFINITY, f64::min);
    let a1 = az.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if a1 - a0 > std::f64::consts::PI {
        return 0; // straddles the rear seam: never a camera object
    }
    let step = std::f64::consts::TAU / sensor.columns as f64;
    let c0 = ((a0 + std::f64::consts::PI) / step).floor().max(0.0) as usize;
    let c1 = (((a1 + std::f64::consts::PI) / step).ceil() as usize).min(sensor.columns);
    let mut n = 0;
    for col in c0..c1 {
        let (sa, ca) = crate::math::sin_cos(sensor.azimuth(col));
        for &el in &elev {
            let (se, ce) = crate::math::sin_cos(el);
            let d = [ce * ca, ce * sa, se];
            // Ray in box coordinates (origin at the sensor).
            let o = [-centre[0], -centre[1], -centre[2]];
            let lo = [cy * o[0] + sy * o[1], -sy * o[0] + cy * o[1], o[2]];
            let ld = [cy * d[0] + sy * d[1], -sy * d[0] + cy * d[1], d[2]];
            let (mut t0, mut t1) = (0.0f64, sensor.max_range);
            let mut hit = true;
            for k in 0..3 {
                if ld[k].abs() < 1e-12 {
                    if lo[k].abs() > half[k] {
                        hit = false;
                        break;
                    }
                    continue;
                }
                let (ta, tb) = ((-half[k] - lo[k]) / ld[k], (half[k] - lo[k]) / ld[k]);
                t0 = t0.max(ta.min(tb));
                t1 = t1.min(ta.max(tb));
            }
            if hit && t0 <= t1 && t0 >= sensor.min_range {
                n += 1;
            }
        }
    }
    n
}

/// One labelled (non-DontCare) object's statistics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObjectStats {
    /// Type.
    pub kind: String,
    /// Ground range of the box from the camera, metres.
    pub range: f64,
    /// LiDAR points inside its 3D box.
    pub points: usize,
    /// Rays of the sensor pattern that would hit the box alone ([`expected_rays`]).
    pub expected_rays: usize,
    /// Points in the upper 45 % of the box (windows and roof of a car).
    pub upper_points: usize,
    /// Height of its lowest return above the box's bottom face, metres (`None`: no point).
    #[serde(default)]
    pub bottom_gap: Option<f64>,
    /// Depth of its highest return below the box's top face, metres (`None`: no point).
    #[serde(default)]
    pub top_gap: Option<f64>,
    /// Points with reflectance <= [`DARK_REFLECTANCE`].
    pub dark_points: usize,
    /// Sum of the reflectance of its points.
    pub reflectance_sum: f64,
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
    /// Points in the camera-FOV crop ([`in_fov_crop`]).
    pub crop_points: usize,
    /// Crop points on the ground (within 0.25 m of the lowest point of their 2 m cell),
    /// outside every labelled box.
    pub ground_points: usize,
    /// Sum of the reflectance of those ground points.
    pub ground_reflectance_sum: f64,
    /// Crop points 0.3-3 m above the ground of their cell, outside every labelled box (grown
    /// by 0.3 m), by ground range: 0-20, 20-40, 40-70 m. What a detector sees besides the
    /// labelled objects (buildings, walls, vegetation, poles, unlabelled vehicles).
    pub clutter_points: [usize; 3],
    /// Sum of the reflectance of all crop points.
    pub crop_reflectance_sum: f64,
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
    let mut grown = Vec::new();
    for o in objects {
        if o.kind == ObjectType::DontCare {
            dont_care += 1;
            continue;
        }
        let t = BoxTest::new(&o.box3, 0.0);
        grown.push(BoxTest::new(&o.box3, 0.3));
        let top = o.box3.y - 0.55 * o.box3.h;
        let (mut n, mut upper, mut dark, mut refl) = (0, 0, 0, 0.0);
        let (mut y_min, mut y_max) = (f64::INFINITY, f64::NEG_INFINITY);
        for (p, v) in rect.iter().zip(points) {
            if t.contains(p) {
                n += 1;
                upper += usize::from(p.y < top);
                y_min = y_min.min(p.y);
                y_max = y_max.max(p.y);
                dark += usize::from(v[3] <= DARK_REFLECTANCE);
                refl += v[3] as f64;
            }
        }
        out.push(ObjectStats {
            kind: o.kind.as_str().to_string(),
            range: o.box3.ground_range(),
            points: n,
            expected_rays: expected_rays(&o.box3, calib),
            upper_points: upper,
            // Camera rect y points down: the bottom face is at y, the top at y - h.
            bottom_gap: (n > 0).then_some(o.box3.y - y_max),
            top_gap: (n > 0).then_some(y_min - (o.box3.y - o.box3.h)),
            dark_points: dark,
            reflectance_sum: refl,
            occluded: o.occluded,
            truncated: o.truncated,
        });
    }
    // The crop, its ground (lowest point per 2 m cell) and what stands on it.
    let crop: Vec<usize> = (0..rect.len())
        .filter(|&i| in_fov_crop(calib, &rect[i], image_size))
        .collect();
    let cell = |p: &VeloPoint| ((p[0] / 2.0).floor() as i64, (p[1] / 2.0).floor() as i64);
    let mut lowest = std::collections::HashMap::new();
    for &i in &crop {
        let p = &points[i];
        let e = lowest.entry(cell(p)).or_insert(f32::INFINITY);
        *e = e.min(p[2]);
    }
    let (mut ground_points, mut ground_refl, mut clutter, mut crop_refl) = (0, 0.0, [0; 3], 0.0);
    for &i in &crop {
        let p = &points[i];
        crop_refl += p[3] as f64;
        let base = lowest.get(&cell(p)).copied().unwrap_or(p[2]);
        let above = p[2] - base;
        if above <= 0.25 {
            if !grown.iter().any(|t| t.contains(&rect[i])) {
                ground_points += 1;
                ground_refl += p[3] as f64;
            }
        } else if (0.3..3.0).contains(&above) && !grown.iter().any(|t| t.contains(&rect[i])) {
            let r = (p[0] as f64).hypot(p[1] as f64);
            let bin = if r < 20.0 {
                0
            } else if r < 40.0 {
                1
            } else if r < 70.0 {
                2
            } else {
                3
            };
            if let Some(c) = clutter.get_mut(bin) {
                *c += 1;
            }
        }
    }
    FrameStats {
        crop_points: crop.len(),
        ground_points,
        ground_reflectance_sum: ground_refl,
        clutter_points: clutter,
        crop_reflectance_sum: crop_refl,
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

/// The sensor statistics of the cars in one distance bin.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CarBin {
    /// Lower edge, metres.
    pub from: f64,
    /// Upper edge, metres (infinite for the last bin).
    pub to: f64,
    /// Cars in the bin.
    pub cars: usize,
    /// Median points per car.
    pub median_points: f64,
    /// Median share of the rays that would hit the box alone that came back from it
    /// (`points / expected_rays`, cars with at least one expected ray).
    pub median_return_share: f64,
    /// Share of the cars' points in the upper 45 % of their boxes (windows and roof).
    pub upper_share: f64,
    /// Median height of a car's lowest return above its box's bottom face, metres (cars
    /// with a point; 0 if none): how far the returns stop short of the bottom.
    pub median_bottom_gap: f64,
    /// Median depth of a car's highest return below its box's top face, metres.
    pub median_top_gap: f64,
    /// Share of the cars' points with reflectance <= [`DARK_REFLECTANCE`].
    pub dark_share: f64,
    /// Mean reflectance of the cars' points.
    pub mean_reflectance: f64,
}

/// A dataset's summary.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Sensor statistics of the Car boxes by distance ([`RANGE_BINS`]).
    pub car_bins: Vec<CarBin>,
    /// Mean points per frame in the camera-FOV crop.
    pub crop_points_per_frame: f64,
    /// Share of the crop's points on the ground (outside labelled boxes).
    pub ground_share: f64,
    /// Mean reflectance of those ground points.
    pub ground_reflectance: f64,
    /// Mean reflectance of the crop's points.
    pub crop_reflectance: f64,
    /// Clutter points per frame ([`FrameStats::clutter_points`]): 0-20, 20-40, 40-70 m.
    pub clutter_per_frame: [f64; 3],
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

/// Median of sorted values (0 if none).
fn median_f(v: &[f64]) -> f64 {
    let n = v.len();
    match n {
        0 => 0.0,
        _ if n % 2 == 1 => v[n / 2],
        _ => (v[n / 2 - 1] + v[n / 2]) / 2.0,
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
    let mut car_bins = Vec::new();
    let mut lo = 0.0;
    for hi in RANGE_BINS.iter().copied().chain([f64::INFINITY]) {
        let cars: Vec<&&ObjectStats> = objs
            .iter()
            .filter(|o| o.kind == "Car" && o.range >= lo && o.range < hi)
            .collect();
        let mut pts: Vec<usize> = cars.iter().map(|o| o.points).collect();
        let mut share: Vec<f64> = cars
            .iter()
            .filter(|o| o.expected_rays > 0)
            .map(|o| o.points as f64 / o.expected_rays as f64)
            .collect();
        share.sort_by(f64::total_cmp);
        let n_pts = cars.iter().map(|o| o.points).sum::<usize>().max(1) as f64;
        let gaps = |f: fn(&ObjectStats) -> Option<f64>| {
            let mut g: Vec<f64> = cars.iter().filter_map(|o| f(o)).collect();
            g.sort_by(f64::total_cmp);
            median_f(&g)
        };
        car_bins.push(CarBin {
            from: lo,
            to: hi,
            cars: cars.len(),
            median_points: median(&mut pts),
            median_return_share: median_f(&share),
            upper_share: cars.iter().map(|o| o.upper_points).sum::<usize>() as f64 / n_pts,
            median_bottom_gap: gaps(|o| o.bottom_gap),
            median_top_gap: gaps(|o| o.top_gap),
            dark_share: cars.iter().map(|o| o.dark_points).sum::<usize>() as f64 / n_pts,
            mean_reflectance: cars.iter().map(|o| o.reflectance_sum).sum::<f64>() / n_pts,
        });
        lo = hi;
    }
    let crop: usize = frames.iter().map(|f| f.crop_points).sum();
    let ground: usize = frames.iter().map(|f| f.ground_points).sum();
    let mut clutter_per_frame = [0.0; 3];
    for (k, c) in clutter_per_frame.iter_mut().enumerate() {
        *c = frames.iter().map(|f| f.clutter_points[k]).sum::<usize>() as f64 / n;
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
        car_bins,
        crop_points_per_frame: crop as f64 / n,
        ground_share: ground as f64 / crop.max(1) as f64,
        ground_reflectance: frames.iter().map(|f| f.ground_reflectance_sum).sum::<f64>()
            / ground.max(1) as f64,
        crop_reflectance: frames.iter().map(|f| f.crop_reflectance_sum).sum::<f64>()
            / crop.max(1) as f64,
        clutter_per_frame,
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
            expected_rays: 2 * points,
            upper_points: points / 4,
            bottom_gap: Some(points as f64 / 100.0),
            top_gap: (points > 700).then_some(0.2),
            dark_points: 0,
            reflectance_sum: 0.1 * points as f64,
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
            crop_points: 20,
            ground_points: 10,
            ground_reflectance_sum: 3.0,
            clutter_points: [4, 2, 0],
            crop_reflectance_sum: 5.0,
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
        let b = &s.car_bins[0];
        assert_eq!(b.cars, 4);
        assert!((b.median_return_share - 0.5).abs() < 1e-12);
        assert!((b.upper_share - 0.25).abs() < 1e-12);
        // 0-10 m: gaps 10, 5 in each frame -> median 7.5; the top gap of the big car only.
        assert!((b.median_bottom_gap - 7.5).abs() < 1e-12);
        assert!((b.median_top_gap - 0.2).abs() < 1e-12);
        assert!((b.mean_reflectance - 0.1).abs() < 1e-12);
        assert!((s.ground_share - 0.5).abs() < 1e-12);
        assert!((s.ground_reflectance - 0.3).abs() < 1e-12);
        assert_eq!(s.clutter_per_frame, [4.0, 2.0, 0.0]);
    }

    /// A car-sized box 10 m ahead meets about as many rays as the sensor's angular grid
    /// puts on its silhouette; one behind the seam meets none.
    #[test]
    fn expected_rays_follow_the_sensor_grid() {
        let calib = crate::default_calib().unwrap();
        let b = cu_core::box3::Box3::from_kitti(1.5, 1.6, 3.9, 0.0, 1.65, 10.0, 0.0);
        let n = expected_rays(&b, &calib);
        // Side view 3.9 m x 1.5 m at ~10 m: ~22 deg x ~8.6 deg; 0.173 deg columns, and the
        // beams 1/3 to 1/2 deg apart: 130 columns x ~20 beams.
        assert!((1800..4500).contains(&n), "{n}");
        let far = cu_core::box3::Box3::from_kitti(1.5, 1.6, 3.9, 0.0, 1.65, 40.0, 0.0);
        let m = expected_rays(&far, &calib);
        assert!(m > 30 && m < n / 8, "{m} {n}");
    }
}
