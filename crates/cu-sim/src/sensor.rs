//! The simulated Velodyne HDL-64E and the ray caster (parry3d's BVH over a triangle mesh).
//!
//! This module is the one place where the crate's `[f64; 3]` vectors meet parry3d 0.31's
//! glam types.

use crate::error::SimError;
use crate::math as m;
use crate::mesh::{MeshBuilder, triangle_normal};
use crate::scene::{STATIC, Scene};
use cu_core::kitti::VeloPoint;
use parry3d_f64::math::Vector;
use parry3d_f64::query::Ray;
use parry3d_f64::shape::{CompositeShapeRef, TriMesh};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Sensor model: a spinning multi-beam LiDAR at the origin of the LiDAR frame.
///
/// The defaults ([`SensorConfig::hdl64`]) follow the HDL-64E S2 of KITTI: 64 beams from
/// +2.0 to -24.8 degrees elevation in two blocks (the upper 32 lasers 1/3 degree apart down
/// to -8.33 degrees, the lower 32 about 1/2 degree apart), 2080 firings per revolution
/// (0.17 degrees, which gives KITTI's ~120k points per scan at 10 Hz), 1.73 m above the ground, range
/// noise 2 cm (the data sheet's accuracy), 120 m maximum range.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SensorConfig {
    /// Number of beams (lasers), >= 2.
    pub beams: usize,
    /// Firings per revolution per beam (azimuth columns), >= 1.
    pub columns: usize,
    /// Elevation of the top beam, degrees.
    pub elevation_max_deg: f64,
    /// Elevation of the bottom beam, degrees.
    pub elevation_min_deg: f64,
    /// Elevation where the upper (denser) block ends, degrees.
    pub elevation_split_deg: f64,
    /// Height of the sensor above the ground under it, metres.
    pub height: f64,
    /// Maximum range, metres.
    pub max_range: f64,
    /// Minimum range (closer returns are discarded), metres.
    pub min_range: f64,
    /// Standard deviation of the range noise, metres.
    pub range_noise: f64,
    /// Probability of losing any return, in [0, 1].
    pub dropout: f64,
    /// Standard deviation of the reflectance noise.
    pub reflectance_noise: f64,
    /// Received-power detection threshold: a return of a surface of albedo `a` hit at
    /// incidence cosine `c` from `r` metres is detected with probability one half when
    /// `a * (0.3 + 0.7 c) / r^2` equals this (so dark paint, glass and grazing surfaces are
    /// lost first, and more of them the farther they are). 0 disables the model.
    pub detection_threshold: f64,
    /// Steepness `k` of the detection curve `p = 1 / (1 + (threshold / power)^k)`.
    pub detection_steepness: f64,
}

impl Default for SensorConfig {
    fn default() -> Self {
        Self::hdl64()
    }
}

impl SensorConfig {
    /// KITTI's Velodyne HDL-64E (see the type's docs).
    pub fn hdl64() -> Self {
        Self {
            beams: 64,
            columns: 2080,
            elevation_max_deg: 2.0,
            elevation_min_deg: -24.8,
            elevation_split_deg: -8.33,
            height: 1.73,
            max_range: 120.0,
            min_range: 2.5,
            range_noise: 0.02,
            dropout: 0.04,
            reflectance_noise: 0.03,
            detection_threshold: 2.8e-5,
            detection_steepness: 2.0,
        }
    }

    /// Number of rays per scan (`beams * columns`).
    pub fn rays(&self) -> usize {
        self.beams * self.columns
    }

    /// Beam elevations in radians, top beam first: the upper half evenly spaced from
    /// `elevation_max_deg` to `elevation_split_deg`, the lower half from half a gap below
    /// the split to `elevation_min_deg`.
    pub fn elevations(&self) -> Vec<f64> {
        let n = self.beams.max(2);
        let upper = n / 2;
        let lower = n - upper;
        let mut out = Vec::with_capacity(n);
        let lin = |a: f64, b: f64, k: usize, m: usize| {
            if m <= 1 {
                a
            } else {
                a + (b - a) * k as f64 / (m - 1) as f64
            }
        };
        for k in 0..upper {
            out.push(lin(
                self.elevation_max_deg,
                self.elevation_split_deg,
                k,
                upper,
            ));
        }
        let upper_gap = if upper > 1 {
            (self.elevation_max_deg - self.elevation_split_deg) / (upper - 1) as f64
        } else {
            0.5
        };
        let start = self.elevation_split_deg - 1.5 * upper_gap;
        for k in 0..lower {
            out.push(lin(start, self.elevation_min_deg, k, lower));
        }
        out.into_iter().map(f64::to_radians).collect()
    }

    /// Azimuth of column `c` in radians, in (-pi, pi): the scan starts behind the sensor.
    pub fn azimuth(&self, c: usize) -> f64 {
        -std::f64::consts::PI + std::f64::consts::TAU * (c as f64 + 0.5) / self.columns as f64
    }

    /// Validates the configuration.
    pub fn validate(&self) -> Result<(), SimError> {
        let ok = self.beams >= 2
            && self.columns >= 1
            && self.elevation_max_deg > self.elevation_split_deg
            && self.elevation_split_deg > self.elevation_min_deg
            && self.height > 0.0
            && self.max_range > self.min_range
            && self.min_range >= 0.0
            && self.range_noise >= 0.0
            && (0.0..=1.0).contains(&self.dropout)
            && self.reflectance_noise >= 0.0
            && self.detection_threshold.is_finite()
            && self.detection_threshold >= 0.0
            && self.detection_steepness.is_finite()
            && self.detection_steepness > 0.0;
        if ok {
            Ok(())
        } else {
            Err(SimError::Config(format!(
                "invalid sensor configuration {self:?}"
            )))
        }
    }
}

/// Unit direction of a ray at azimuth `az` and elevation `el` (radians), LiDAR frame.
pub fn direction(az: f64, el: f64) -> [f64; 3] {
    let (se, ce) = m::sin_cos(el);
    let (sa, ca) = m::sin_cos(az);
    [ce * ca, ce * sa, se]
}

fn v(p: [f64; 3]) -> Vector {
    Vector::new(p[0], p[1], p[2])
}

/// A bounding-volume hierarchy (parry3d's [`TriMesh`] BVH) over a triangle mesh.
///
/// Traversal uses parry's best-first [`parry3d_f64::partitioning::Bvh::find_best`] with
/// a slab test on a precomputed inverse direction and a Moller-Trumbore triangle test
/// (both about twice as fast in f64 as parry's generic ray casts, which
/// [`Self::cast_reference`] keeps for checking).
pub struct RayCaster {
    mesh: TriMesh,
    normals: Vec<[f64; 3]>,
    corners: Vec<[[f64; 3]; 3]>,
}

impl std::fmt::Debug for RayCaster {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RayCaster")
            .field("triangles", &self.normals.len())
            .finish()
    }
}

/// A ray hit: the triangle index in the mesh given to [`RayCaster::new`], the distance and
/// the triangle's unit normal.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    /// Triangle index.
    pub tri: u32,
    /// Distance from the origin along the (unit) ray, metres.
    pub range: f64,
    /// Unit normal of the triangle (either orientation).
    pub normal: [f64; 3],
}

struct FastRay {
    o: [f64; 3],
    d: [f64; 3],
    inv: [f64; 3],
}

impl FastRay {
    fn new(o: [f64; 3], d: [f64; 3]) -> Self {
        Self {
            o,
            d,
            inv: [1.0 / d[0], 1.0 / d[1], 1.0 / d[2]],
        }
    }

    /// Entry distance into a node's box, or `f64::MAX` if the ray misses it before `best`.
    #[inline(always)]
    fn slab(&self, node: &parry3d_f64::partitioning::BvhNode, best: f64) -> f64 {
        let (mn, mx) = (node.mins(), node.maxs());
        let t1 = [
            (mn.x - self.o[0]) * self.inv[0],
            (mn.y - self.o[1]) * self.inv[1],
            (mn.z - self.o[2]) * self.inv[2],
        ];
        let t2 = [
            (mx.x - self.o[0]) * self.inv[0],
            (mx.y - self.o[1]) * self.inv[1],
            (mx.z - self.o[2]) * self.inv[2],
        ];
        let tmin = t1[0]
            .min(t2[0])
            .max(t1[1].min(t2[1]))
            .max(t1[2].min(t2[2]))
            .max(0.0);
        let tmax = t1[0]
            .max(t2[0])
            .min(t1[1].max(t2[1]))
            .min(t1[2].max(t2[2]))
            .min(best);
        if tmin <= tmax { tmin } else { f64::MAX }
    }

    /// Moller-Trumbore, two-sided: the distance to the triangle if in (0, best).
    #[inline(always)]
    fn triangle(&self, t: &[[f64; 3]; 3], best: f64) -> Option<f64> {
        let e1 = [t[1][0] - t[0][0], t[1][1] - t[0][1], t[1][2] - t[0][2]];
        let e2 = [t[2][0] - t[0][0], t[2][1] - t[0][1], t[2][2] - t[0][2]];
        let d = self.d;
        let p = [
            d[1] * e2[2] - d[2] * e2[1],
            d[2] * e2[0] - d[0] * e2[2],
            d[0] * e2[1] - d[1] * e2[0],
        ];
        let det = e1[0] * p[0] + e1[1] * p[1] + e1[2] * p[2];
        if det.abs() < 1e-14 {
            return None;
        }
        let inv = 1.0 / det;
        let s = [
            self.o[0] - t[0][0],
            self.o[1] - t[0][1],
            self.o[2] - t[0][2],
        ];
        let u = (s[0] * p[0] + s[1] * p[1] + s[2] * p[2]) * inv;
        if !(0.0..=1.0).contains(&u) {
            return None;
        }
        let q = [
            s[1] * e1[2] - s[2] * e1[1],
            s[2] * e1[0] - s[0] * e1[2],
            s[0] * e1[1] - s[1] * e1[0],
        ];
        let v = (d[0] * q[0] + d[1] * q[1] + d[2] * q[2]) * inv;
        if v < 0.0 || u + v > 1.0 {
            return None;
        }
        let toi = (e2[0] * q[0] + e2[1] * q[1] + e2[2] * q[2]) * inv;
        (toi > 0.0 && toi < best).then_some(toi)
    }
}

impl RayCaster {
    /// Builds the BVH over the triangles of `m` (which must not be empty).
    pub fn new(m: &MeshBuilder) -> Result<Self, SimError> {
        let verts: Vec<Vector> = m.verts.iter().map(|p| v(*p)).collect();
        let corners: Vec<[[f64; 3]; 3]> = m
            .tris
            .iter()
            .map(|t| t.map(|i| m.verts[i as usize]))
            .collect();
        let normals = corners
            .iter()
            .map(|c| triangle_normal(c[0], c[1], c[2]))
            .collect();
        let mesh =
            TriMesh::new(verts, m.tris.clone()).map_err(|e| SimError::Mesh(format!("{e:?}")))?;
        Ok(Self {
            mesh,
            normals,
            corners,
        })
    }

    fn hit(&self, tri: u32, range: f64) -> Hit {
        Hit {
            tri,
            range,
            normal: self
                .normals
                .get(tri as usize)
                .copied()
                .unwrap_or([0.0, 0.0, 1.0]),
        }
    }

    /// First hit of the ray from `origin` along the unit direction `dir` within
    /// `max_range`, by parry's own `TriMesh` ray cast (slower; the reference that the fast
    /// traversal is tested against).
    pub fn cast_reference(&self, origin: [f64; 3], dir: [f64; 3], max_range: f64) -> Option<Hit> {
        let ray = Ray::new(v(origin), v(dir));
        let (tri, range) = CompositeShapeRef(&self.mesh).cast_local_ray(&ray, max_range, true)?;
        Some(self.hit(tri, range))
    }

    /// First hit of the ray from `origin` along the unit direction `dir` within `max_range`.
    #[inline]
    pub fn cast_from(&self, origin: [f64; 3], dir: [f64; 3], max_range: f64) -> Option<Hit> {
        self.cast_fast(&FastRay::new(origin, dir), max_range, None)
    }

    #[inline]
    fn cast_fast(&self, ray: &FastRay, max_range: f64, hint: Option<u32>) -> Option<Hit> {
        let guess = hint.and_then(|t| {
            let c = self.corners.get(t as usize)?;
            ray.triangle(c, max_range).map(|toi| (t, toi))
        });
        let bound = guess.map_or(max_range, |(_, toi)| toi);
        let best = self
            .mesh
            .bvh()
            .find_best(
                bound,
                |node, best| ray.slab(node, best),
                |prim, best| {
                    self.corners
                        .get(prim as usize)
                        .and_then(|c| ray.triangle(c, best))
                },
            )
            .or(guess)?;
        Some(self.hit(best.0, best.1))
    }

    /// First hit of the ray from the sensor (the origin) along the unit direction `dir`.
    #[inline]
    pub fn cast(&self, dir: [f64; 3], max_range: f64) -> Option<Hit> {
        self.cast_from([0.0; 3], dir, max_range)
    }

    /// Like [`Self::cast`], with a guess of the triangle hit (the previous ray's, in a scan
    /// line): if the ray hits it at `t`, the BVH only has to look for a closer hit, which
    /// prunes most of the tree. The result is the first hit either way.
    #[inline]
    pub fn cast_with_hint(&self, dir: [f64; 3], max_range: f64, hint: Option<u32>) -> Option<Hit> {
        self.cast_fast(&FastRay::new([0.0; 3], dir), max_range, hint)
    }
}

/// The ray caster of a scene: one BVH for the ground and one for everything on it.
///
/// Two trees are faster than one: the ground's boxes stay flat, so a ray skims over them
/// until it comes down, and the bound given by the ground hit prunes most of the other
/// tree. Hits are reported with triangle indices of [`Scene::mesh`].
#[derive(Debug)]
pub struct SceneCaster {
    ground: Option<RayCaster>,
    rest: Option<RayCaster>,
    split: u32,
}

/// Per-scan-line guesses of the triangles hit, for [`SceneCaster::cast_with_hints`].
#[derive(Debug, Clone, Copy, Default)]
pub struct Hints {
    ground: Option<u32>,
    rest: Option<u32>,
}

impl SceneCaster {
    /// Builds the two trees of `scene`.
    pub fn new(scene: &Scene) -> Result<Self, SimError> {
        let n = scene.mesh.len();
        let split = scene.ground_tris.min(n);
        let build = |r: std::ops::Range<usize>| -> Result<Option<RayCaster>, SimError> {
            if r.is_empty() {
                Ok(None)
            } else {
                RayCaster::new(&scene.mesh.submesh(r)).map(Some)
            }
        };
        Ok(Self {
            ground: build(0..split)?,
            rest: build(split..n)?,
            split: split as u32,
        })
    }

    /// First hit of the ray from the sensor along the unit direction `dir`.
    pub fn cast(&self, dir: [f64; 3], max_range: f64) -> Option<Hit> {
        self.cast_with_hints(dir, max_range, &mut Hints::default())
    }

    /// First hit, using and updating the previous ray's triangles as guesses.
    #[inline]
    pub fn cast_with_hints(&self, dir: [f64; 3], max_range: f64, hints: &mut Hints) -> Option<Hit> {
        let g = self
            .ground
            .as_ref()
            .and_then(|c| c.cast_with_hint(dir, max_range, hints.ground));
        hints.ground = g.map(|h| h.tri);
        let bound = g.map_or(max_range, |h| h.range);
        let r = self
            .rest
            .as_ref()
            .and_then(|c| c.cast_with_hint(dir, bound, hints.rest))
            .filter(|h| h.range < bound);
        if let Some(h) = r {
            hints.rest = Some(h.tri);
            return Some(Hit {
                tri: h.tri + self.split,
                ..h
            });
        }
        g
    }
}

/// A counter-based random generator: the numbers of a ray depend only on the frame seed and
/// the ray's index, never on the thread that casts it.
#[derive(Debug, Clone, Copy)]
pub struct RayRng(u64);

impl RayRng {
    /// The generator of ray `index` in the frame with seed `seed`.
    pub fn new(seed: u64, index: u64) -> Self {
        Self(splitmix(
            seed ^ splitmix(index.wrapping_add(0x9e37_79b9_7f4a_7c15)),
        ))
    }
    /// Next uniform number in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        (splitmix(self.0) >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }
    /// Next approximately standard normal number: the centred sum of four uniforms scaled
    /// to unit variance (Irwin-Hall; bounded at +-3.46, no transcendental function, so
    /// fast and bit-identical everywhere).
    pub fn gauss(&mut self) -> f64 {
        let s = self.uniform() + self.uniform() + self.uniform() + self.uniform();
        (s - 2.0) * 3.0f64.sqrt()
    }
}

/// SplitMix64's output function.
pub fn splitmix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// One scan: points in the LiDAR frame and, for each, the actor it hit ([`STATIC`] for the
/// static scene).
#[derive(Debug, Clone, Default)]
pub struct Scan {
    /// Returns: x, y, z (metres, LiDAR frame) and reflectance in [0, 1].
    pub points: Vec<VeloPoint>,
    /// Per point: index of the actor hit, or [`STATIC`].
    pub owners: Vec<u32>,
}

/// Casts every ray of `sensor` into `scene` (beams in parallel) and applies the noise,
/// dropout and reflectance models with per-ray generators derived from `seed`.
///
/// Points come out beam by beam, top beam first, each beam in azimuth order, whatever the
/// thread count.
pub fn scan(sensor: &SensorConfig, scene: &Scene, caster: &SceneCaster, seed: u64) -> Scan {
    let elev = sensor.elevations();
    let azimuths: Vec<(f64, f64)> = (0..sensor.columns)
        .map(|c| m::sin_cos(sensor.azimuth(c)))
        .collect();
    let beams: Vec<(Vec<VeloPoint>, Vec<u32>)> = elev
        .par_iter()
        .enumerate()
        .map(|(b, &el)| {
            // A fixed per-laser gain, as real lasers differ in power (calibration, not noise).
            let gain = 0.85 + 0.3 * RayRng::new(0x5eed, b as u64).uniform();
            let mut pts = Vec::with_capacity(sensor.columns);
            let mut own = Vec::with_capacity(sensor.columns);
            let (se, ce) = m::sin_cos(el);
            let mut hints = Hints::default();
            for (c, &(sa, ca)) in azimuths.iter().enumerate() {
                let dir = [ce * ca, ce * sa, se];
                let Some(hit) = caster.cast_with_hints(dir, sensor.max_range, &mut hints) else {
                    continue;
                };
                let mut rng = RayRng::new(seed, (b * sensor.columns + c) as u64);
                if let Some((p, r)) = shade(sensor, scene, &hit, dir, gain, &mut rng) {
                    pts.push(p);
                    own.push(scene.owner.get(hit.tri as usize).copied().unwrap_or(STATIC));
                    let _ = r;
                }
            }
            (pts, own)
        })
        .collect();
    let mut out = Scan::default();
    for (p, o) in beams {
        out.points.extend(p);
        out.owners.extend(o);
    }
    out
}

/// Noise, dropout and reflectance of one hit; `None` if the return is lost.
fn shade(
    sensor: &SensorConfig,
    scene: &Scene,
    hit: &Hit,
    dir: [f64; 3],
    gain: f64,
    rng: &mut RayRng,
) -> Option<(VeloPoint, f64)> {
    let mat_id = scene.mesh.mats.get(hit.tri as usize).copied().unwrap_or(0);
    let mat = scene
        .materials
        .get(mat_id as usize)
        .copied()
        .unwrap_or(crate::scene::Material {
            albedo: 0.2,
            dropout: 0.0,
            range_noise: 0.0,
            diffuse_floor: crate::scene::ROUGH,
        });
    let cos = (hit.normal[0] * dir[0] + hit.normal[1] * dir[1] + hit.normal[2] * dir[2]).abs();
    let ideal = [dir[0] * hit.range, dir[1] * hit.range, dir[2] * hit.range];
    let albedo = scene.albedo_at(mat_id, ideal);
    let shading = albedo * (mat.diffuse_floor + (1.0 - mat.diffuse_floor) * cos);
    let mut refl = gain * shading * (1.0 - 0.002 * hit.range).max(0.5);
    refl += sensor.reflectance_noise * rng.gauss();
    let refl = (refl.clamp(0.0, 0.99) * 100.0).round() / 100.0;
    let mut p_drop = sensor.dropout + mat.dropout;
    if cos < 0.08 {
        p_drop += 0.4;
    }
    if refl < 0.015 {
        p_drop += 0.3;
    }
    if rng.uniform() < p_drop {
        return None;
    }
    if sensor.detection_threshold > 0.0 {
        // Received power against the detector's threshold (a smooth step in log power).
        let power = gain * shading / (hit.range * hit.range).max(1e-6);
        let q = m::pow(
            sensor.detection_threshold / power.max(1e-300),
            sensor.detection_steepness,
        );
        if rng.uniform() * (1.0 + q) > 1.0 {
            return None;
        }
    }
    let sigma =
        (sensor.range_noise * sensor.range_noise + mat.range_noise * mat.range_noise).sqrt();
    let range = hit.range + sigma * rng.gauss();
    if range < sensor.min_range || range > sensor.max_range {
        return None;
    }
    let p = [
        (dir[0] * range) as f32,
        (dir[1] * range) as f32,
        (dir[2] * range) as f32,
        refl as f32,
    ];
    Some((p, range))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hdl64_elevations_span_kitti_and_are_denser_near_the_horizon() {
        let s = SensorConfig::hdl64();
        let e: Vec<f64> = s.elevations().iter().map(|r| r.to_degrees()).collect();
        assert_eq!(e.len(), 64);
        assert!((e[0] - 2.0).abs() < 1e-9 && (e[63] + 24.8).abs() < 1e-9);
        assert!(e.windows(2).all(|w| w[0] > w[1]));
        let upper_gap = e[0] - e[1];
        let lower_gap = e[40] - e[41];
        assert!(
            upper_gap < 0.36 && lower_gap > 0.45,
            "{upper_gap} {lower_gap}"
        );
        s.validate().unwrap();
    }

    #[test]
    fn ray_rng_is_a_function_of_seed_and_index() {
        let a: Vec<f64> = (0..4).map(|_| RayRng::new(1, 2).uniform()).collect();
        assert!(a.windows(2).all(|w| w[0].to_bits() == w[1].to_bits()));
        let mut r = RayRng::new(1, 2);
        let (x, y) = (r.uniform(), r.uniform());
        assert!(x.to_bits() != y.to_bits() && (0.0..1.0).contains(&x));
        let mean: f64 = (0..20000).map(|i| RayRng::new(9, i).gauss()).sum::<f64>() / 20000.0;
        assert!(mean.abs() < 0.03);
    }

    #[test]
    fn caster_hits_a_wall_at_its_distance() {
        let mut m = MeshBuilder::new();
        m.add_box([10.0, -5.0, -2.0], [11.0, 5.0, 3.0], 0);
        let c = RayCaster::new(&m).unwrap();
        let h = c.cast(direction(0.0, 0.0), 100.0).unwrap();
        assert!((h.range - 10.0).abs() < 1e-9);
        assert!((h.normal[0].abs() - 1.0).abs() < 1e-9);
        assert!(
            c.cast(direction(std::f64::consts::PI, 0.0), 100.0)
                .is_none()
        );
        assert!(c.cast(direction(0.0, 0.0), 9.0).is_none());
    }

    /// The fast traversal finds the same first hit as parry's own ray cast, on a scene.
    #[test]
    fn fast_traversal_matches_parry_on_a_scene() {
        use rand::SeedableRng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let scene = crate::scene::build_scene(&mut rng, 1.73, 100.0);
        let c = RayCaster::new(&scene.mesh).unwrap();
        let split = SceneCaster::new(&scene).unwrap();
        let mut hits = 0;
        for i in 0..3000u64 {
            let mut r = RayRng::new(1, i);
            let dir = direction(
                std::f64::consts::TAU * r.uniform(),
                (2.0 - 27.0 * r.uniform()).to_radians(),
            );
            let a = c.cast_reference([0.0; 3], dir, 120.0);
            let b = c.cast(dir, 120.0);
            let s = split.cast(dir, 120.0);
            match (a, b, s) {
                (None, None, None) => {}
                (Some(a), Some(b), Some(s)) => {
                    assert!((a.range - b.range).abs() < 1e-9, "{a:?} {b:?}");
                    assert!((a.range - s.range).abs() < 1e-9, "{a:?} {s:?}");
                    hits += 1;
                }
                other => panic!("ray {i}: {other:?}"),
            }
        }
        assert!(hits > 2000);
    }
}
