//! KITTI labels of the simulated objects: the tight box in the camera rect frame, its 2D
//! box, truncation, ray-traced occlusion, DontCare regions and optional annotation noise.

use crate::actors::gauss;
use crate::error::SimError;
use crate::math as m;
use crate::scene::{Actor, Scene};
use crate::sensor::{RayCaster, SceneCaster, direction};
use cu_core::box3::{Box3, Vec3, wrap_angle};
use cu_core::calib::{Calib, KITTI_IMAGE_SIZE, NEAR_DEPTH, Rect};
use cu_core::kitti::{Object, ObjectType};
use rand::Rng;
use serde::{Deserialize, Serialize};

/// Annotator-like noise added to the labelled boxes of the **train** split (val labels stay
/// exact; all zero by default: exact labels). Sources and which values are estimates: the
/// crate README, "Label noise".
///
/// Per labelled box, independently (Gaussian unless said otherwise), with `r` its ground range
/// from the camera, metres:
/// - the bottom centre moves along the line of sight (horizontal, camera -> box) by
///   `radial * (1 + growth * r)` and across it by `lateral * (1 + growth * r)`, and vertically
///   by `vertical`: an annotator sees the near side of a car, and fewer points farther away;
/// - height, width and length change by `height`, `width`, `length`;
/// - `ry` changes by `heading * (1 + growth * r)` radians;
/// - with probability `gross_rate`, a gross error on top: with probability `flip_share` the
///   heading is flipped by pi, otherwise the box moves by `gross_shift` metres (uniform in
///   [0.5, 1.5] times it) in a uniformly random horizontal direction.
///
/// The 2D box, alpha and truncation are recomputed from the noisy box, as an annotator's tool
/// would; the scan is unchanged.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct LabelNoise {
    /// Centre error along the line of sight at range 0, metres (standard deviation).
    pub radial: f64,
    /// Centre error across the line of sight (horizontal) at range 0, metres.
    pub lateral: f64,
    /// Centre height error, metres.
    pub vertical: f64,
    /// Relative growth of the centre and heading errors per metre of range.
    pub growth: f64,
    /// Height error, metres.
    pub height: f64,
    /// Width error, metres.
    pub width: f64,
    /// Length error, metres.
    pub length: f64,
    /// Heading error at range 0, radians.
    pub heading: f64,
    /// Probability of a gross error per box, in [0, 1].
    pub gross_rate: f64,
    /// Size of a gross shift, metres.
    pub gross_shift: f64,
    /// Share of the gross errors that are heading flips, in [0, 1].
    pub flip_share: f64,
}

impl LabelNoise {
    /// The default annotator model, `cu synth --label-noise kitti` (values and sources: the
    /// crate README): centre 0.08 m along and 0.05 m across the line of sight near the
    /// sensor, growing by 4 % per metre (0.24 / 0.15 m at 50 m), height 0.03 m; h / w / l
    /// 0.05 / 0.05 / 0.10 m; heading 0.03 rad growing alike; 2 % gross errors, a third of them
    /// heading flips, the others 0.4 m shifts.
    pub const KITTI: Self = Self {
        radial: 0.08,
        lateral: 0.05,
        vertical: 0.03,
        growth: 0.04,
        height: 0.05,
        width: 0.05,
        length: 0.10,
        heading: 0.03,
        gross_rate: 0.02,
        gross_shift: 0.4,
        flip_share: 1.0 / 3.0,
    };

    /// Every magnitude (not the growth and the shares) multiplied by `k`, the gross-error
    /// rate too (capped at 1).
    pub fn scaled(&self, k: f64) -> Self {
        Self {
            radial: self.radial * k,
            lateral: self.lateral * k,
            vertical: self.vertical * k,
            growth: self.growth,
            height: self.height * k,
            width: self.width * k,
            length: self.length * k,
            heading: self.heading * k,
            gross_rate: (self.gross_rate * k).min(1.0),
            gross_shift: self.gross_shift * k,
            flip_share: self.flip_share,
        }
    }

    /// Parses `--label-noise`: `none` (exact labels), `kitti` (the default model, [`Self::KITTI`])
    /// or `kitti:K` (its magnitudes times K >= 0).
    ///
    /// # Errors
    /// A message naming what is wrong.
    pub fn parse(text: &str) -> Result<Self, String> {
        let t = text.trim();
        if t.eq_ignore_ascii_case("none") || t == "0" {
            return Ok(Self::default());
        }
        let (name, k) = match t.split_once(':') {
            Some((n, k)) => (n, Some(k)),
            None => (t, None),
        };
        if !name.eq_ignore_ascii_case("kitti") {
            return Err(format!(
                "unknown label-noise model {t:?} (known: none, kitti, kitti:SCALE)"
            ));
        }
        let k = match k {
            None => 1.0,
            Some(k) => match k.trim().parse::<f64>() {
                Ok(v) if v.is_finite() && v >= 0.0 => v,
                _ => return Err(format!("label-noise scale {k:?} is not a number >= 0")),
            },
        };
        Ok(Self::KITTI.scaled(k))
    }

    /// True if no box is changed.
    pub fn is_zero(&self) -> bool {
        [
            self.radial,
            self.lateral,
            self.vertical,
            self.height,
            self.width,
            self.length,
            self.heading,
            self.gross_rate,
        ]
        .iter()
        .all(|v| *v == 0.0)
    }

    /// Checks the documented ranges (finite, >= 0; the rate and the share <= 1).
    ///
    /// # Errors
    /// A message naming the field.
    pub fn validate(&self) -> Result<(), String> {
        let fields = [
            ("radial", self.radial),
            ("lateral", self.lateral),
            ("vertical", self.vertical),
            ("growth", self.growth),
            ("height", self.height),
            ("width", self.width),
            ("length", self.length),
            ("heading", self.heading),
            ("gross_rate", self.gross_rate),
            ("gross_shift", self.gross_shift),
            ("flip_share", self.flip_share),
        ];
        for (name, v) in fields {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!(
                    "label noise {name} must be finite and >= 0, got {v}"
                ));
            }
        }
        for (name, v) in [
            ("gross_rate", self.gross_rate),
            ("flip_share", self.flip_share),
        ] {
            if v > 1.0 {
                return Err(format!("label noise {name} must be <= 1, got {v}"));
            }
        }
        Ok(())
    }
}

/// How objects become label lines.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LabelConfig {
    /// Image size (width, height) px for 2D boxes and truncation.
    pub image_size: (f64, f64),
    /// Objects farther than this (ground range from the camera, metres) become DontCare.
    pub max_range: f64,
    /// Objects whose 2D box is lower than this (px) become DontCare.
    pub min_height_px: f64,
    /// Objects with fewer LiDAR returns than this become DontCare.
    pub min_points: usize,
    /// Objects truncated more than this become DontCare.
    pub max_truncation: f64,
    /// Visible share of the surface at or above which the occlusion level is 0.
    pub visible_fully: f64,
    /// Visible share at or above which the level is 1 (below it: 2).
    pub visible_partly: f64,
    /// Occlusion rays per object: azimuth x elevation samples over its angular extent.
    pub occlusion_grid: (usize, usize),
    /// Annotation noise.
    pub noise: LabelNoise,
    /// How far a Car's label box reaches above its roof, metres (0: the box is the mesh's
    /// tight box). KITTI's boxes reach above a car's highest return: on the 100 real train
    /// frames that return lies a median 0.05-0.085 m below the box's top at 0-30 m
    /// (crates/cu-sim/README.md, "Vertical extent of a car's returns"). The car's roof is
    /// built this much below the label's top and the rest of the body keeps its proportions,
    /// so the label sizes keep KITTI's statistics ([`crate::actors::sample_dims`]).
    #[serde(default)]
    pub car_roof_gap: f64,
}

impl Default for LabelConfig {
    fn default() -> Self {
        Self {
            image_size: KITTI_IMAGE_SIZE,
            max_range: 70.0,
            min_height_px: 18.0,
            min_points: 3,
            max_truncation: 0.9,
            visible_fully: 0.8,
            visible_partly: 0.4,
            occlusion_grid: (24, 12),
            noise: LabelNoise::default(),
            car_roof_gap: 0.0,
        }
    }
}

impl LabelConfig {
    /// KITTI occlusion level of an object of which `visible` (share in [0, 1]) is seen.
    pub fn occlusion_level(&self, visible: f64) -> i32 {
        if visible >= self.visible_fully {
            0
        } else if visible >= self.visible_partly {
            1
        } else {
            2
        }
    }
}

/// What became of an actor in the label file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum LabelStatus {
    /// Labelled with its class; the index of its line in the label file.
    Labelled(usize),
    /// Its 2D box is a DontCare region (too far, too small, too few points, hidden or too
    /// truncated); the index of its line.
    DontCare(usize),
    /// Outside the camera's view or behind it: not in the label file.
    OutOfView,
}

/// The ground truth of one actor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ActorTruth {
    /// The exact tight box in the camera rect frame (no rounding, no annotation noise).
    pub box3: Box3,
    /// LiDAR returns on the actor in the written scan.
    pub returns: usize,
    /// Occlusion rays that hit the actor when it is alone in the scene.
    pub unoccluded_rays: usize,
    /// Of those, the rays whose first hit in the full scene is the actor.
    pub visible_rays: usize,
    /// `visible_rays / unoccluded_rays` (0 when no ray hits it).
    pub visible_fraction: f64,
    /// Truncation of the exact box (share of its projected 2D box outside the image).
    pub truncation: f64,
    /// What became of it.
    pub status: LabelStatus,
}

/// The tight box of an actor in the camera rect frame.
///
/// The bottom centre is mapped with `calib.velo_to_rect`, and `ry` from the heading vector
/// `(cos yaw, sin yaw, 0)` mapped by the rotation of velo -> rect (`ry = atan2(-d_z, d_x)`,
/// since KITTI's heading at `ry` is `(cos ry, 0, -sin ry)`).
pub fn actor_box(actor: &Actor, calib: &Calib) -> Box3 {
    let [x, y, z] = actor.bottom_center;
    let loc = calib.velo_to_rect(&Vec3::new(x, y, z));
    let m = calib
        .velo_to_rect_matrix()
        .fixed_view::<3, 3>(0, 0)
        .into_owned();
    let d = m * Vec3::new(m::cos(actor.yaw), m::sin(actor.yaw), 0.0);
    let [h, w, l] = actor.dims;
    Box3::from_kitti(
        h,
        w,
        l,
        loc.x,
        loc.y,
        loc.z,
        wrap_angle(m::atan2(-d.z, d.x)),
    )
}

/// Corners of an actor's tight box in the LiDAR frame (bottom four, then top four).
pub fn actor_corners_velo(actor: &Actor) -> [[f64; 3]; 8] {
    let [h, w, l] = actor.dims;
    let (s, c) = m::sin_cos(actor.yaw);
    let [x, y, z] = actor.bottom_center;
    let mut out = [[0.0; 3]; 8];
    for (k, o) in out.iter_mut().enumerate() {
        let lx = if k & 1 == 0 { l / 2.0 } else { -l / 2.0 };
        let ly = if k & 2 == 0 { w / 2.0 } else { -w / 2.0 };
        let lz = if k & 4 == 0 { 0.0 } else { h };
        *o = [x + c * lx - s * ly, y + s * lx + c * ly, z + lz];
    }
    out
}

/// Rounds every field of a box to 2 decimals, as KITTI's label files hold them.
pub fn round_box(b: &Box3) -> Box3 {
    let r = |v: f64| (v * 100.0).round() / 100.0;
    Box3::from_kitti(r(b.h), r(b.w), r(b.l), r(b.x), r(b.y), r(b.z), r(b.ry))
}

/// 2D box (clipped) and truncation of a box; `None` when it is not in the image at all.
pub fn image_box(calib: &Calib, b: &Box3, image_size: (f64, f64)) -> Option<(Rect, f64)> {
    let full = calib.visible_rect(b, NEAR_DEPTH)?;
    let (w, h) = image_size;
    if full.x2 < 0.0 || full.y2 < 0.0 || full.x1 > w - 1.0 || full.y1 > h - 1.0 {
        return None;
    }
    let clipped = full.clip(image_size);
    if clipped.area() <= 0.0 {
        return None;
    }
    let trunc = if full.area() > 0.0 {
        (1.0 - clipped.area() / full.area()).clamp(0.0, 1.0)
    } else {
        0.0
    };
    Some((clipped, trunc))
}

/// Ray-traced visibility of actor `k`: rays from the sensor on an azimuth x elevation grid
/// over the actor's angular extent; returns `(visible, unoccluded)` where `unoccluded`
/// counts the rays that hit the actor alone and `visible` those whose first hit in the full
/// scene is the actor.
pub fn visibility(
    scene: &Scene,
    scene_caster: &SceneCaster,
    k: usize,
    grid: (usize, usize),
    max_range: f64,
) -> Result<(usize, usize), SimError> {
    let Some(actor) = scene.actors.get(k) else {
        return Ok((0, 0));
    };
    let alone = RayCaster::new(&actor_mesh(scene, actor))?;
    let corners = actor_corners_velo(actor);
    let az0 = m::atan2(actor.bottom_center[1], actor.bottom_center[0]);
    let (mut a_lo, mut a_hi, mut e_lo, mut e_hi) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for p in &corners {
        let a = wrap_angle(m::atan2(p[1], p[0]) - az0);
        let e = m::atan2(p[2], m::hypot(p[0], p[1]));
        a_lo = a_lo.min(a);
        a_hi = a_hi.max(a);
        e_lo = e_lo.min(e);
        e_hi = e_hi.max(e);
    }
    let (na, ne) = (grid.0.max(1), grid.1.max(1));
    let (mut visible, mut total) = (0, 0);
    for i in 0..na {
        let a = az0 + a_lo + (a_hi - a_lo) * (i as f64 + 0.5) / na as f64;
        for j in 0..ne {
            let e = e_lo + (e_hi - e_lo) * (j as f64 + 0.5) / ne as f64;
            let dir = direction(a, e);
            if alone.cast(dir, max_range).is_none() {
                continue;
            }
            total += 1;
            if let Some(hit) = scene_caster.cast(dir, max_range)
                && scene.owner.get(hit.tri as usize) == Some(&(k as u32))
            {
                visible += 1;
            }
        }
    }
    Ok((visible, total))
}

/// The triangles of one actor as a mesh of their own.
pub fn actor_mesh(scene: &Scene, actor: &Actor) -> crate::mesh::MeshBuilder {
    scene.mesh.submesh(actor.tri_start..actor.tri_end)
}

/// A DontCare line for the 2D region `bbox`.
pub fn dont_care(bbox: Rect) -> Object {
    Object {
        kind: ObjectType::DontCare,
        truncated: -1.0,
        occluded: -1,
        alpha: -10.0,
        bbox,
        box3: Box3::from_kitti(-1.0, -1.0, -1.0, -1000.0, -1000.0, -1000.0, -10.0),
        score: None,
    }
}

/// Adds annotation noise to a box ([`LabelNoise`] says how).
pub fn jitter<R: Rng>(b: &Box3, noise: &LabelNoise, rng: &mut R) -> Box3 {
    let mut o = *b;
    let r = m::hypot(b.x, b.z);
    let grow = 1.0 + noise.growth * r;
    // The horizontal line of sight from the camera (x right, z forward in rect).
    let (ux, uz) = if r > 1e-9 {
        (b.x / r, b.z / r)
    } else {
        (0.0, 1.0)
    };
    let along = noise.radial * grow * gauss(rng);
    let across = noise.lateral * grow * gauss(rng);
    o.x += along * ux - across * uz;
    o.z += along * uz + across * ux;
    o.y += noise.vertical * gauss(rng);
    o.h = (o.h + noise.height * gauss(rng)).max(0.1);
    o.w = (o.w + noise.width * gauss(rng)).max(0.1);
    o.l = (o.l + noise.length * gauss(rng)).max(0.1);
    o.ry += noise.heading * grow * gauss(rng);
    if noise.gross_rate > 0.0 && rng.random::<f64>() < noise.gross_rate {
        if rng.random::<f64>() < noise.flip_share {
            o.ry += std::f64::consts::PI;
        } else {
            let d = noise.gross_shift * (0.5 + rng.random::<f64>());
            let a = std::f64::consts::TAU * rng.random::<f64>();
            o.x += d * m::cos(a);
            o.z += d * m::sin(a);
        }
    }
    o.ry = wrap_angle(o.ry);
    o
}

/// The label line of a box that is labelled: 2D box, truncation and alpha from the rounded
/// box, so that the file is self-consistent. `None` if the rounded box left the image.
pub fn object_line(
    kind: ObjectType,
    b: &Box3,
    occluded: i32,
    calib: &Calib,
    image_size: (f64, f64),
) -> Option<Object> {
    let b = round_box(b);
    let (bbox, trunc) = image_box(calib, &b, image_size)?;
    Some(Object {
        kind,
        truncated: (trunc * 100.0).round() / 100.0,
        occluded,
        alpha: b.alpha(),
        bbox,
        box3: b,
        score: None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    fn calib() -> Calib {
        Calib::parse(crate::KITTI_CALIB, Path::new("embedded")).unwrap()
    }

    #[test]
    fn projected_rect_matches_cu_core_in_front_and_clips_behind() {
        let c = calib();
        let b = Box3::from_kitti(1.5, 1.6, 3.9, 2.0, 1.7, 15.0, 0.3);
        assert_eq!(c.visible_rect(&b, 0.1), c.box_to_rect_unclipped(&b));
        let (r, t) = image_box(&c, &b, KITTI_IMAGE_SIZE).unwrap();
        assert_eq!(Some(r), c.box_to_rect(&b, KITTI_IMAGE_SIZE));
        assert!(t.abs() < 1e-12);
        // A car beside the camera, half behind it: heavily truncated but in view.
        let side = Box3::from_kitti(1.5, 1.6, 3.9, -3.0, 1.7, 0.8, 0.0);
        assert!(c.box_to_rect_unclipped(&side).is_none());
        let (_, t) = image_box(&c, &side, KITTI_IMAGE_SIZE).unwrap();
        assert!(t > 0.5, "{t}");
        let behind = Box3::from_kitti(1.5, 1.6, 3.9, 0.0, 1.7, -10.0, 0.0);
        assert!(image_box(&c, &behind, KITTI_IMAGE_SIZE).is_none());
    }

    #[test]
    fn occlusion_levels_follow_thresholds() {
        let cfg = LabelConfig::default();
        assert_eq!(cfg.occlusion_level(1.0), 0);
        assert_eq!(cfg.occlusion_level(0.5), 1);
        assert_eq!(cfg.occlusion_level(0.1), 2);
    }
}
